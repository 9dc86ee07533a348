"""Correct a camera's pitch, roll and height so that its floor is y = 0 with +Y up.

The camera turns about its own centre by the minimal rotation taking its
observed floor normal to +Y: about a horizontal axis, so it does not turn
about the vertical at all (yaw is the ICP stage's). The heading of its optical
axis does swing a little (by about the tilt times the tangent of its pitch),
which an earlier version undid by a turn about +Y: that turn is an error of
its own, 2.7× the tilt for a camera pitched 70° down (a 5.7° floor patch
turned one by 16.5°), and it left the rooms' cameras 0.95° off the truth on
average where the minimal rotation leaves them 0.62° (furnished, seed 1). The
camera centre keeps its X and Z and is lifted to its distance from the floor.

Pitch and roll are the YXZ Euler angles of ``world_from_camera`` relative to
a level camera looking along world +Z (OpenCV axes: x right, y down, z
forward): ``R = Ry(yaw) · Rx(pitch) · Rz(roll) · LEVEL``; pitch > 0 looks down.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rigcal import poses

from .plane import Plane

LEVEL = np.diag([-1.0, -1.0, 1.0])  # world_from_camera rotation of a level camera looking along +Z


@dataclass(frozen=True)
class Correction:
    """What levelling changed: degrees and millimetres, signed."""

    pitch_deg: float
    roll_deg: float
    tilt_deg: float  # total change of the camera's up vector
    height_mm: float  # new minus old height of the camera centre

    def to_json(self) -> dict:
        return {k: round(float(v), 6) for k, v in self.__dict__.items()}


def yaw_pitch_roll_deg(rotation: np.ndarray) -> tuple[float, float, float]:
    """``(yaw, pitch, roll)`` in degrees of a ``world_from_camera`` rotation (see module docstring)."""
    m = rotation @ LEVEL.T
    yaw = np.arctan2(m[0, 2], m[2, 2])
    pitch = np.arcsin(np.clip(-m[1, 2], -1.0, 1.0))
    roll = np.arctan2(m[1, 0], m[1, 1])
    return float(np.degrees(yaw)), float(np.degrees(pitch)), float(np.degrees(roll))


def rotation_taking(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The minimal rotation taking unit vector ``a`` to unit vector ``b``."""
    axis = np.cross(a, b)
    sin, cos = np.linalg.norm(axis), float(np.dot(a, b))
    if sin < 1e-15:
        return np.eye(3)  # already aligned (a floor is never upside down here)
    return poses.so3_exp(axis / sin * np.arctan2(sin, cos))


def level(world_from_camera: np.ndarray, floor: Plane) -> tuple[np.ndarray, Correction]:
    """The levelled ``world_from_camera`` for a floor seen as ``floor`` (camera frame)."""
    rotation, centre = world_from_camera[:3, :3], world_from_camera[:3, 3]
    tilted = rotation_taking(rotation @ floor.normal, poses.UP) @ rotation
    levelled = poses.make_pose(poses.nearest_rotation(tilted), [centre[0], floor.offset, centre[2]])
    _, pitch_old, roll_old = yaw_pitch_roll_deg(rotation)
    _, pitch_new, roll_new = yaw_pitch_roll_deg(levelled[:3, :3])
    correction = Correction(
        pitch_deg=pitch_new - pitch_old,
        roll_deg=(roll_new - roll_old + 180.0) % 360.0 - 180.0,
        tilt_deg=poses.tilt_deg(levelled, world_from_camera),
        height_mm=1000.0 * (floor.offset - centre[1]),
    )
    return levelled, correction
