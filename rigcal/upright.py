"""Do the initial poses follow rigcal's axes, or another convention?

rigcal's world is +Y up and its camera axes are OpenCV's (x right, y down,
z forward; DESIGN.md). Two mistakes are common in files written by ROS
tools, and both are silent: the ground stage takes whatever faces world +Y
for the floor, so a Z-up world has the cameras levelled on a wall (gravity
90° off, exit 0). Neither can be told from the depth alone: a room turned
on its side is still a room. What gives them away is how the cameras hang.
A rig's cameras stand about upright, their image-down axis some 20–45°
from world down (looking down into the room, hardly rolled); under either
mistake that axis points about sideways. So the warning is given when,
for a rig of two cameras or more, the other reading leaves every camera
within ``UPRIGHT_DEG`` of upright and the cameras on average at least
``MARGIN_DEG`` more upright than the file's own axes do. What it cannot
tell apart: cameras that really look straight down with every image's down
one way, and a Z-up file whose cameras all face one horizontal axis (they
stand as upright one way as the other). The first gets a warning it does
not need, the second none.
"""

from __future__ import annotations

import numpy as np

from . import poses
from .rig import Rig

UPRIGHT_DEG = 60.0  # a camera whose image-down axis is within this of world down stands upright
MARGIN_DEG = 30.0  # ... and a reading this much more upright on average than the file's is the likelier one

Y_UP_FROM_Z_UP = poses.RIGCAL_FROM_ROS[:3, :3]  # (x, y, z) → (x, z, −y), as DESIGN.md maps ROS to rigcal
BODY_FROM_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # ROS camera_link ← OpenCV axes

Z_UP = "the world were Z-up (ROS, REP 103) rather than +Y up"
BODY = "the poses were of each camera's body frame (x forward, y left, z up, as ROS camera_link) rather than its optical frame (x right, y down, z forward)"
MISTAKES = {  # what the file's rotation R would really be under each mistake: (left, right) so that R' = left · R · right
    Z_UP: (Y_UP_FROM_Z_UP, np.eye(3)),
    BODY: (np.eye(3), BODY_FROM_OPTICAL),
    f"{Z_UP} and {BODY.replace('the poses were', 'they were')}": (Y_UP_FROM_Z_UP, BODY_FROM_OPTICAL),
}


def tilt_from_upright_deg(world_from_camera_rotation: np.ndarray) -> float:
    """Angle between the camera's image-down axis (+y) and world down, degrees."""
    return poses.angle_between_deg(world_from_camera_rotation[:, 1], -poses.UP)


def convention_warnings(rig: Rig) -> list[str]:
    """A warning when the initial poses look written in another convention (at most one applies)."""
    rotations = [pose[:3, :3] for pose in rig.world_from_camera.values()]
    if len(rotations) < 2:
        return []
    given = np.mean([tilt_from_upright_deg(r) for r in rotations])
    for mistake, (left, right) in MISTAKES.items():
        tilts = [tilt_from_upright_deg(left @ r @ right) for r in rotations]
        if max(tilts) <= UPRIGHT_DEG and given - np.mean(tilts) >= MARGIN_DEG:
            return [
                f"the cameras hang oddly in the input's world_from_camera (their image-down axes {given:.0f}° from world "
                f"down on average: on their side, upside down or looking straight up or down), and would stand upright "
                f"({np.mean(tilts):.0f}° on average, {max(tilts):.0f}° at most) if {mistake}. rigcal's world is +Y up with "
                "OpenCV camera axes, and the ground stage takes what faces +Y for the floor: if the file follows that other "
                "convention, convert its poses, or the result is wrong"
            ]
    return []
