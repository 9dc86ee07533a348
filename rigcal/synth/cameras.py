"""Where the cameras hang, what their lenses are, and how ArUco gets their poses wrong.

Poses are ``world_from_camera`` with OpenCV camera axes (x right, y down,
z forward) in a +Y-up world. The initial (marker-based) pose of a camera is
``marker_from_world @ true_world_from_camera @ perturbation``: the marker
world is tilted by ``marker_tilt_deg`` about a random horizontal axis and
offset by a few centimetres (height included), and every camera, the
reference too, gets its own random perturbation whose rotation angle and
translation length are drawn from N(nominal, (0.2·nominal)²), clipped to
0.5–1.5 × nominal, about / along a uniformly random axis / direction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import poses
from ..rig import Intrinsics
from .scenes import CORRIDOR_X, CORRIDOR_Z

HD720_WIDTH = 1280


@dataclass(frozen=True)
class Mount:
    """Camera centre (world), horizontal viewing heading (unit XZ), downward pitch and roll (degrees)."""

    position: np.ndarray
    heading: np.ndarray
    pitch_deg: float
    roll_deg: float = 0.0

    def world_from_camera(self) -> np.ndarray:
        p = np.radians(self.pitch_deg)
        h = np.array([self.heading[0], 0.0, self.heading[2]])
        forward = np.cos(p) * h / np.linalg.norm(h) - np.sin(p) * poses.UP
        right = np.cross(forward, poses.UP)  # OpenCV x: (forward × up) is "right" in a Y-up world
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        rotation = np.column_stack([right, down, forward]) @ poses.so3_exp([0.0, 0.0, np.radians(self.roll_deg)])
        return poses.make_pose(rotation, self.position)


def _heading(angle_deg: float) -> np.ndarray:
    a = np.radians(angle_deg)
    return np.array([np.sin(a), 0.0, np.cos(a)])


HEIGHTS = (2.2, 1.95, 2.35, 2.05, 2.3, 1.85)


def room_mounts(n: int, half_x: float, half_z: float, rng: np.random.Generator, inset: float = 0.25) -> list[Mount]:
    """``n`` cameras around a room centred at the origin, starting in a corner, each looking at the centre.

    Cameras sit on the wall-inset rectangle at angles 45° + k·360°/n (mapped
    through the square so that four cameras land exactly in the corners),
    1.8–2.4 m high, pitched down 25–40° toward the room centre.
    """
    hx, hz = half_x - inset, half_z - inset
    mounts = []
    for k in range(n):
        a = np.radians(45.0 + 360.0 * k / n)
        c, s = np.cos(a), np.sin(a)
        scale = 1.0 / max(abs(c), abs(s))
        x, z = hx * c * scale, hz * s * scale
        y = HEIGHTS[k % len(HEIGHTS)] + rng.uniform(-0.03, 0.03)
        to_centre = np.degrees(np.arctan2(-x, -z)) + rng.uniform(-4.0, 4.0)
        pitch = np.degrees(np.arctan2(y, np.hypot(x, z))) + rng.uniform(-2.0, 2.0)
        mounts.append(Mount(np.array([x, y, z]), _heading(to_centre), float(np.clip(pitch, 25.0, 40.0)), rng.uniform(-1.5, 1.5)))
    return mounts


def corridor_mounts(n: int, rng: np.random.Generator, inset: float = 0.25, across_deg: float = 66.0) -> list[Mount]:
    """``n`` cameras along the corridor, alternating sides, looking diagonally forward (+z) across it.

    Neighbours share floor and the opposite wall; cameras far apart along the
    corridor see disjoint stretches of it.
    """
    x_side = CORRIDOR_X[1] - inset
    z_values = np.linspace(CORRIDOR_Z[0] + 1.3, CORRIDOR_Z[1] - 1.3, n)
    mounts = []
    for k, z in enumerate(z_values):
        side = -1.0 if k % 2 == 0 else 1.0
        x = side * x_side
        y = HEIGHTS[k % len(HEIGHTS)] + rng.uniform(-0.03, 0.03)
        heading = -side * (across_deg + rng.uniform(-3.0, 3.0))  # toward the opposite wall, forward
        mounts.append(Mount(np.array([x, y, z + rng.uniform(-0.05, 0.05)]), _heading(heading), 36.0 + rng.uniform(-2, 2), rng.uniform(-1.5, 1.5)))
    return mounts


def intrinsics(width: int, height: int, rng: np.random.Generator) -> Intrinsics:
    """ZED-like HD720 lens (fx ≈ 560–640 px) scaled to ``width``; principal point within a few px of the centre."""
    s = width / HD720_WIDTH
    fx = (600.0 + rng.uniform(-40.0, 40.0)) * s
    fy = fx * (1.0 + rng.uniform(-0.002, 0.002))
    cx = (width - 1) / 2.0 + rng.uniform(-8.0, 8.0) * s
    cy = (height - 1) / 2.0 + rng.uniform(-6.0, 6.0) * s
    return Intrinsics(float(fx), float(fy), float(cx), float(cy), int(width), int(height))


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _magnitude(nominal: float, rng: np.random.Generator) -> float:
    return float(nominal * np.clip(rng.normal(1.0, 0.2), 0.5, 1.5))


def perturbation(rotation_deg: float, translation_m: float, rng: np.random.Generator) -> np.ndarray:
    """``true_camera_from_initial_camera``: a random rotation and translation of about the nominal size."""
    rot = poses.so3_exp(_unit(rng) * np.radians(_magnitude(rotation_deg, rng)))
    return poses.make_pose(rot, _unit(rng) * _magnitude(translation_m, rng))


def marker_from_world(tilt_deg: float, rng: np.random.Generator, offset_sigma_m: float = 0.02, yaw_deg: float = 0.0) -> np.ndarray:
    """The ArUco world relative to the true one: tilted about a random horizontal axis, offset a few cm, and
    turned by ``yaw_deg`` about +Y (a marker board laid at an angle to the walls; 0: square to them)."""
    phi = rng.uniform(0.0, 2.0 * np.pi)
    axis = np.array([np.cos(phi), 0.0, np.sin(phi)])
    tilted = poses.make_pose(poses.so3_exp(axis * np.radians(tilt_deg)), rng.normal(0.0, offset_sigma_m, 3))
    return poses.make_pose(poses.so3_exp(poses.UP * np.radians(yaw_deg)), np.zeros(3)) @ tilted
