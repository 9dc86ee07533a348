"""Do the initial poses follow rigcal's axes? Cameras that look up say they may not.

rigcal's world is +Y up and gravity-aligned, its camera axes OpenCV's (x
right, y down, z forward; DESIGN.md). Files written by other tools often
follow another convention, and nothing in the depth says so: a room turned
on its side is still a room. A Z-up world had the ground stage level the
cameras on a wall (gravity 90° off, exit 0); a world that is a camera's own
frame (y down) left it no floor (exit 3, "no camera sees a usable floor",
no word why).

The evidence used is one plain fact: a camera whose optical axis points
``LOOKS_UP_DEG`` or more above the horizon in the input's world. A rig that
is levelled on its floor looks down at it, so the warning names those
cameras, asks whether the world is rigcal's and lists the usual causes with
their conversions. It does not say which cause it is: three versions that
guessed (from which reading of the poses stands every camera upright) named
a wrong one too often, and the "fix" they gave left the rig worse (a z-down
world named "Z-up with OpenGL axes": cameras 166° and 9 m off). Which
conversion is right, only the user who wrote the file knows.

What it cannot see: a file in another convention in which no camera looks
up, such as a Z-up file whose cameras all face the way that becomes rigcal's
+z, a corridor whose cameras face across it (they look down or level,
rolled on their side, as cameras that really hang so would), and inverted
poses (camera_from_world) whose cameras happen not to look up.
"""

from __future__ import annotations

import numpy as np

from . import poses
from .rig import Dataset

LOOKS_UP_DEG = 20.0  # a camera looking this far above the horizon sees little floor or none

FILE_CAUSES = (
    "a Z-up (ROS) world (rigcal's is x = x_ros, y = z_ros, z = -y_ros of it), a board on the floor taken for the "
    "world (z down), a camera's own frame taken for it (y down), poses inverted (camera_from_world), or camera axes "
    "other than OpenCV's (a body frame x forward, z up; OpenGL's y up, z back)"
)
RECORDING_CAUSES = (
    "The world frame (--world-frame) must be gravity-aligned and Z-up, as REP 103 has it (a board's or a camera's "
    "frame is neither), and each depth image's frame_id its camera's optical frame (x right, y down, z forward), not "
    "its body frame"
)


def looks_up_deg(rotation: np.ndarray) -> float:
    """How far above the horizon the camera's optical axis (+z) points, degrees (negative: below it)."""
    return float(np.degrees(np.arcsin(np.clip(rotation[:, 2] @ poses.UP, -1.0, 1.0))))


def convention_warnings(world_from_camera: dict[str, np.ndarray], mcap: bool = False,
                        source: str = "the input's world_from_camera") -> list[str]:
    """A warning naming the cameras that look up in ``source``'s world, with the usual causes.

    ``mcap``: the poses came from a recording's transforms, which the reader turned from REP 103 (Z-up).
    """
    up = {name: looks_up_deg(pose[:3, :3]) for name, pose in world_from_camera.items()}
    looking_up = {name: deg for name, deg in up.items() if deg >= LOOKS_UP_DEG}
    if not looking_up:
        return []
    names = ", ".join(f"'{name}'" for name in looking_up)
    degrees = ", ".join(f"{deg:.0f}°" for deg in looking_up.values())
    which = f"camera {names} looks" if len(looking_up) == 1 else f"cameras {names} look"
    fact = (f"in {source} {which} {degrees} above the horizon, where little floor or none is in view, and a rig is "
            "levelled on the floor it looks down at")
    if mcap:
        return [f"{fact}. Are the recording's transforms REP 103? {RECORDING_CAUSES}; "
                "or give poses in rigcal's axes with --init"]
    return [f"{fact}. Is that world rigcal's (+Y up, gravity-aligned) with OpenCV camera axes (x right, y down, z "
            f"forward)? Usual causes: {FILE_CAUSES}. If the poses follow another convention, convert them to rigcal's first"]


def initial_pose_warnings(dataset: Dataset, world_from_camera: dict[str, np.ndarray], init=None) -> list[str]:
    """:func:`convention_warnings` for each source the initial poses came from: an initial calibration (``--init``,
    read as a file: rigcal's own axes), and for the cameras it has no pose for, the input (an MCAP recording's
    transforms, turned from REP 103 by the reader, or a file's world_from_camera)."""
    from_init = set(init.world_from_sensor) if init is not None else set()
    groups = [
        ({n: p for n, p in world_from_camera.items() if n in from_init}, False,
         f"the initial calibration {getattr(init, 'source', None) or ''}".rstrip()),
        ({n: p for n, p in world_from_camera.items() if n not in from_init}, "mcap" in dataset.meta,
         "the poses the recording's transforms give" if "mcap" in dataset.meta else "the input's world_from_camera"),
    ]
    return [w for poses_, mcap, source in groups if poses_ for w in convention_warnings(poses_, mcap, source)]
