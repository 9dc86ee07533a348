"""Do the initial poses follow rigcal's axes, or another convention?

rigcal's world is +Y up and gravity-aligned, its camera axes OpenCV's (x
right, y down, z forward; DESIGN.md). Files written by ROS tools often
follow another convention, and nothing in the depth says so: a room turned
on its side is still a room. A Z-up world had the ground stage level the
cameras on a wall (gravity 90° off, exit 0); a world that is a camera's own
frame (y down) left it no floor at all (exit 3, "no camera sees a usable
floor", no word why).

How the cameras hang gives it away. A rig calibrated on its floor has every
camera looking down at that floor or about level, none up. A convention is
named when reading the poses in it has every camera look down (none up by
more than ``LEVEL_DEG``) and stand, on average, ``MARGIN_DEG`` more upright
than the file's own axes have them, and the file's axes are implausible in
one of two ways:

- a camera looks up by ``LOOKS_UP_DEG`` or more (it could see no floor), or
- every camera hangs ``SIDEWAYS_DEG`` or more from upright, their image-down
  axes at least ``DOWNS_APART_DEG`` apart, while the other reading stands
  each within ``UPRIGHT_DEG`` and has them face ways at least ``SPREAD_DEG``
  apart. (Cameras that really look straight down, or hang portrait on one
  bar, have their image-down axes about parallel, and read in a Z-up world
  as cameras all facing about one way: the spreads keep them from being
  taken for a mistake.)

Where no convention explains it, a run that ends for want of a floor says
which cameras look up (:func:`world_hint`). What it cannot tell: a file in
another convention whose cameras all face about one way and none of which
looks up in the file's axes, which gets no warning.
"""

from __future__ import annotations

import numpy as np

from . import poses
from .rig import Rig

LOOKS_UP_DEG = 15.0  # a camera looking this far above the horizon sees little floor or none
LEVEL_DEG = 10.0  # ... and one looking no further up than this may (a level camera sees the floor below the image centre)
MARGIN_DEG = 30.0  # a reading this much more upright on average than the file's is the likelier one
SIDEWAYS_DEG = 60.0  # every camera this far from upright in the file's axes: on its side, upside down or straight down
UPRIGHT_DEG = 45.0  # ... and each within this in the other reading
SPREAD_DEG = 60.0  # ... facing ways at least this far apart there
DOWNS_APART_DEG = 30.0  # ... and their image-down axes at least this far apart in the file's axes

BODY_FROM_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # ROS camera_link ← OpenCV axes
_Z_UP = poses.RIGCAL_FROM_ROS[:3, :3]  # (x, y, z) → (x, z, −y): a Z-up world to rigcal's, as DESIGN.md maps ROS

Z_UP = "the world were Z-up (ROS, REP 103) rather than +Y up"
Y_UP = "the recording's world frame were Y-up rather than Z-up as REP 103 has it (rigcal turned it as a REP 103 frame)"
BODY = "the poses were of each camera's body frame (x forward, y left, z up, as ROS camera_link) rather than its optical frame"


def readings(mcap: bool) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Each mistake an input can carry: ``(left, right)`` such that the true rotation is ``left · R · right``.

    An HDF5 file's world may be Z-up; an MCAP recording's world is turned from REP 103 already, so the world
    mistake left in it is a frame that was Y-up before that turn.
    """
    world, turn = (Y_UP, _Z_UP.T) if mcap else (Z_UP, _Z_UP)
    return {
        world: (turn, np.eye(3)),
        BODY: (np.eye(3), BODY_FROM_OPTICAL),
        f"{world} and {BODY.replace('the poses were', 'they were')}": (turn, BODY_FROM_OPTICAL),
    }


def tilt_from_upright_deg(rotation: np.ndarray) -> float:
    """Angle between the camera's image-down axis (+y) and world down, degrees."""
    return poses.angle_between_deg(rotation[:, 1], -poses.UP)


def looks_up_deg(rotation: np.ndarray) -> float:
    """How far above the horizon the camera's optical axis (+z) points, degrees (negative: below it)."""
    return float(np.degrees(np.arcsin(np.clip(rotation[:, 2] @ poses.UP, -1.0, 1.0))))


def _looking_up(rig: Rig) -> dict[str, float]:
    up = {name: looks_up_deg(pose[:3, :3]) for name, pose in rig.world_from_camera.items()}
    return {name: deg for name, deg in up.items() if deg >= LOOKS_UP_DEG}


def _named(looking_up: dict[str, float]) -> str:
    """"'cam0' looks 52°" or "'cam0' looks 52°, 'cam2' 47°"."""
    said = [f"'{name}' {deg:.0f}°" for name, deg in looking_up.items()]
    return said[0].replace("' ", "' looks ", 1) + "".join(f", {s}" for s in said[1:])


def convention_warnings(rig: Rig, mcap: bool = False) -> list[str]:
    """A warning when the initial poses look written in another convention: the likeliest one, named."""
    rotations = [pose[:3, :3] for pose in rig.world_from_camera.values()]
    if len(rotations) < 2:
        return []
    looking_up = _looking_up(rig)
    tilts = [tilt_from_upright_deg(r) for r in rotations]
    sideways = min(tilts) >= SIDEWAYS_DEG
    downs_apart = _apart_deg([r[:, 1] for r in rotations]) >= DOWNS_APART_DEG
    if not (looking_up or sideways):
        return []
    fits = {}
    for mistake, (left, right) in readings(mcap).items():
        turned = [left @ r @ right for r in rotations]
        turned_tilts = [tilt_from_upright_deg(r) for r in turned]
        if max(looks_up_deg(r) for r in turned) > LEVEL_DEG or np.mean(tilts) - np.mean(turned_tilts) < MARGIN_DEG:
            continue
        if looking_up or (max(turned_tilts) <= UPRIGHT_DEG and _facing_apart_deg(turned) >= SPREAD_DEG and downs_apart):
            fits[mistake] = float(np.mean(turned_tilts))
    if not fits:
        return []
    mistake = min(fits, key=fits.get)
    evidence = (f"{_named(looking_up)} above the horizon, where it sees little floor or none" if looking_up else
                f"every camera hangs {min(tilts):.0f}° or more from upright (on its side, upside down or looking straight down)")
    return [
        f"in the input's world_from_camera {evidence}; every camera would look down and stand {fits[mistake]:.0f}° from "
        f"upright on average, against {np.mean(tilts):.0f}°, if {mistake}. rigcal's world is +Y up with OpenCV camera "
        "axes (x right, y down, z forward): if the input follows that other convention, convert its poses to rigcal's first"
    ]


def _apart_deg(vectors: list[np.ndarray]) -> float:
    """The largest angle between two of the vectors, degrees."""
    return max(poses.angle_between_deg(a, b) for i, a in enumerate(vectors) for b in vectors[i + 1 :])


def _facing_apart_deg(rotations: list[np.ndarray]) -> float:
    """The largest angle between two cameras' horizontal viewing directions, degrees."""
    return _apart_deg([np.array([r[0, 2], 0.0, r[2, 2]]) for r in rotations])


def world_hint(rig: Rig) -> str | None:
    """For a run that found no floor: the cameras that look up in the input's world, if any."""
    looking_up = _looking_up(rig)
    if not looking_up:
        return None
    return (
        f"in the input's world_from_camera {_named(looking_up)} above the horizon: is that world rigcal's (+Y up, "
        "gravity-aligned)? One that is a camera's own frame (y down) or Z-up must be turned to it first"
    )
