"""MCAP depth recordings: ROS 2 (rosbag2, ``cdr`` + ``ros2msg``) and Foxglove (protobuf).

Reading::

    read_mcap(path, *, world_frame="map", start=None, end=None, sync_tolerance_ms=20.0,
              reference=None, max_frames=30, require_tf=True) -> Dataset
    iter_frame_sets(path, *, start=None, end=None, sync_tolerance_ms=20.0, reference=None,
                    complete_only=True) -> Iterator[FrameSet]       # (time_ns, {camera: depth})
    describe_mcap(path, *, world_frame="map") -> dict                # for ``rigcal inspect``
    recording_seconds(path) -> float                                 # its duration, without reading the messages
    recording_depth_span(path) -> DepthSpan | None                   # when its depth frames were logged, how many
    is_mcap(path) -> bool                                            # which reader options apply

Writing: :func:`write_scene_mcap` (a synthetic scene as a ZED-like ROS 2 or
Foxglove recording, optionally with a knocked camera: :func:`knock_pose`,
:func:`reproject_depth`) and :func:`export_mcap` (a refined rig for Foxglove).
Poses in files are REP 103 (Z-up): :func:`rigcal_from_ros` / :func:`ros_from_rigcal`;
camera names and optical frame_ids: :func:`camera_name` / :func:`optical_frame`.

What is read and how bad input is handled: :mod:`.reader`. The modules, bottom up:
``records`` (byte framing, chunks, CRC) -> ``container`` (an open file, its messages
and health) -> ``messages`` (dialects) and ``images`` (pixels) -> ``collect`` (one
pass over the recording) -> ``cameras``, ``tf``, ``checks``, ``window`` ->
``reader``, ``framesets``, ``describe``; and for writing ``schemas``, ``outputs``,
``knock``, ``writer``, ``export``.
"""

from .cameras import camera_name, optical_frame
from .container import is_mcap
from .describe import DepthSpan, describe_mcap, recording_depth_span, recording_seconds
from .export import export_mcap
from .framesets import FrameSet, iter_frame_sets
from .knock import knock_pose, reproject_depth
from .reader import read_mcap
from .tf import rigcal_from_ros, ros_from_rigcal
from .writer import write_scene_mcap

__all__ = [
    "read_mcap",
    "iter_frame_sets",
    "describe_mcap",
    "DepthSpan",
    "recording_depth_span",
    "recording_seconds",
    "is_mcap",
    "FrameSet",
    "rigcal_from_ros",
    "ros_from_rigcal",
    "camera_name",
    "optical_frame",
    "write_scene_mcap",
    "export_mcap",
    "knock_pose",
    "reproject_depth",
]
