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
cameras and asks whether the world is rigcal's. Guessing which convention
the file follows instead went wrong too often to be worth it (an earlier
version named camera body frames for OpenGL axes, whose "fix" left the
cameras 120° off). A convention is named only when it alone among the common
mistakes (:func:`readings`), or with the twin the poses cannot tell from it
(:func:`_twins`), has every camera look down into the room, ``DOWN_DEG`` to
90° below the horizon, and stand within ``UPRIGHT_DEG`` of upright. The true
reading of a rig with a camera steeper than that fails the test, so such a
rig gets the fact alone, or (rarely) a wrong name.

What it cannot see: a file in another convention in which no camera looks
up, such as a Z-up file whose cameras all face the way that becomes rigcal's
+z, or a corridor whose cameras face across it (they look down or level,
rolled on their side, as cameras that really hang so would).
"""

from __future__ import annotations

import numpy as np

from . import poses
from .rig import Dataset, Rig

LOOKS_UP_DEG = 20.0  # a camera looking this far above the horizon sees little floor or none
DOWN_DEG = 5.0  # under a named convention, every camera looks at least this far down ...
UPRIGHT_DEG = 60.0  # ... and its image-down axis is within this of world down (a camera pitched up to 60°, hardly rolled)

BODY_FROM_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # ROS camera_link ← OpenCV axes
_Z_UP = poses.RIGCAL_FROM_ROS[:3, :3]  # (x, y, z) → (x, z, −y): a Z-up world to rigcal's, as DESIGN.md maps ROS

_TO_RIGCAL = "x = x_ros, y = z_ros, z = −y_ros"
Z_UP = f"the world is Z-up (ROS, REP 103): rigcal's world from it is {_TO_RIGCAL}"
Y_UP = ("the recording's world frame was Y-up already, not Z-up as REP 103 has it: rigcal turned it once too often "
        "(choose a REP 103 world frame with --world-frame)")
Y_DOWN = "the world's y points down (a camera's or a wall marker's frame): rigcal's world from it is x, −y, −z"
BODY = ("the poses are of each camera's body frame (x forward, y left, z up, as ROS camera_link), not its optical "
        "frame: world_from_optical = world_from_body · [[0,0,1],[−1,0,0],[0,−1,0]]")
OPENGL = "the camera axes are OpenGL's (x right, y up, z back): OpenCV's are x, −y, −z"
_FLIP = np.diag([1.0, -1.0, -1.0])  # a half turn about x: y and z reversed


def readings(mcap: bool) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The common mistakes, alone and a world one with a camera one: ``(left, right)`` such that the true rotation
    is ``left · R · right``. More readings make a wrong name less likely: one is named only if it alone (with its
    twin) explains the cameras.

    An HDF5 file's (or an initial calibration's) world may be Z-up; an MCAP recording's world is turned from
    REP 103 by the reader already, so the world mistake left in it is a frame that was Y-up before that turn.
    """
    worlds = {"": np.eye(3), (Y_UP if mcap else Z_UP): _Z_UP.T if mcap else _Z_UP,
              Y_DOWN: _FLIP @ _Z_UP.T if mcap else _FLIP}
    cameras = {"": np.eye(3), BODY: BODY_FROM_OPTICAL, OPENGL: _FLIP}
    return {"; and ".join(t for t in (w, c) if t): (left, right)
            for w, left in worlds.items() for c, right in cameras.items() if w or c}


def _twins(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> bool:
    """Do two readings differ by a half turn about x of both the world and the cameras? Such twins turn every
    camera alike as far as looking down and standing upright go, so the poses cannot tell them apart."""
    return bool(np.allclose(_FLIP @ a[0], b[0]) and np.allclose(a[1] @ _FLIP, b[1]))


def tilt_from_upright_deg(rotation: np.ndarray) -> float:
    """Angle between the camera's image-down axis (+y) and world down, degrees."""
    return poses.angle_between_deg(rotation[:, 1], -poses.UP)


def looks_up_deg(rotation: np.ndarray) -> float:
    """How far above the horizon the camera's optical axis (+z) points, degrees (negative: below it)."""
    return float(np.degrees(np.arcsin(np.clip(rotation[:, 2] @ poses.UP, -1.0, 1.0))))


def _plausible(rotation: np.ndarray) -> bool:
    """Does a camera so turned look down into a room, standing about upright?"""
    return looks_up_deg(rotation) <= -DOWN_DEG and tilt_from_upright_deg(rotation) <= UPRIGHT_DEG


def convention_warnings(rig: Rig, mcap: bool = False, source: str = "the input's world_from_camera") -> list[str]:
    """A warning naming the cameras that look up in ``source``'s world, and the convention that explains them
    if exactly one of :func:`readings` does. ``mcap``: the poses came through the MCAP reader's REP 103 turn."""
    up = {name: looks_up_deg(pose[:3, :3]) for name, pose in rig.world_from_camera.items()}
    looking_up = {name: deg for name, deg in up.items() if deg >= LOOKS_UP_DEG}
    if not looking_up:
        return []
    names = ", ".join(f"'{name}'" for name in looking_up)
    degrees = ", ".join(f"{deg:.0f}°" for deg in looking_up.values())
    which = f"camera {names} looks" if len(looking_up) == 1 else f"cameras {names} look"
    fact = (f"in {source} {which} {degrees} above the horizon, where little floor or none is in view, and a rig is "
            "levelled on the floor it looks down at")
    rotations = [pose[:3, :3] for pose in rig.world_from_camera.values()]
    candidates = readings(mcap)
    explained = [m for m, (left, right) in candidates.items() if all(_plausible(left @ r @ right) for r in rotations)]
    if explained and all(m == explained[0] or _twins(candidates[m], candidates[explained[0]]) for m in explained):
        named = " — or, which the poses cannot tell from it, if ".join(explained)
        return [f"{fact}. Every camera would look down into the room, upright, if {named}. Convert the poses to "
                "rigcal's (+Y up, OpenCV camera axes) first"]
    if mcap:
        ask = ("Is the recording's world frame (--world-frame) gravity-aligned and Z-up, as REP 103 has it, and each "
               "depth image's frame_id its camera's optical frame (x right, y down, z forward)?")
    else:
        ask = ("Is that world rigcal's (+Y up, gravity-aligned) with OpenCV camera axes (x right, y down, z forward)? "
               f"A Z-up world ({_TO_RIGCAL}), a camera's own frame taken for the world, and camera body or OpenGL "
               "axes all look like this.")
    return [f"{fact}. {ask} If the poses follow another convention, convert them to rigcal's first"]


def pose_source(dataset: Dataset, init=None) -> dict:
    """Where the initial poses came from, as :func:`convention_warnings` takes it: an initial calibration
    (``--init``, rigcal's own axes), an MCAP recording's TF (turned from REP 103 by the reader) or a file."""
    if init is not None:
        return {"mcap": False, "source": f"the initial calibration {init.source or ''}".rstrip()}
    if "mcap" in dataset.meta:
        return {"mcap": True, "source": "the poses the recording's transforms give"}
    return {"mcap": False, "source": "the input's world_from_camera"}
