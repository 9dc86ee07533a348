"""write_scene_mcap: a synthetic scene as the MCAP recording a ZED ROS 2 wrapper would make.

``write_scene_mcap(scene, path, ...)`` writes a :class:`rigcal.synth.SyntheticScene`
the way a ZED ROS 2 wrapper recorded by ``ros2 bag record -s mcap`` would look to
rigcal: profile ``ros2``, ``cdr`` messages, ``ros2msg`` schemas with their full
(rosbag2-style concatenated) message definitions, per camera ``<cam>`` a depth
image ``/<cam>/depth/depth_registered`` (32FC1 metres, or 16UC1 millimetres), its
``/<cam>/depth/camera_info`` and a ``/<cam>/confidence/confidence_map``, all with
frame_id ``<cam>_optical_frame`` and the scene's per-camera stamps (a few ms apart:
no hardware sync), and ``/tf_static`` with the initial extrinsics from ``map``
(REP 103, i.e. mapped back to Z-up). With ``dialect="foxglove"`` the same content
is written as ``foxglove.RawImage`` / ``foxglove.CameraCalibration`` /
``foxglove.FrameTransforms`` (protobuf; needs ``mcap-protobuf-support`` and
``foxglove-schemas-protobuf``).

The knock (``knock_camera``): from ``knock_at`` (fraction of the recording's stamp
span) on, the named camera has physically moved: it turned by ``knock_yaw_deg``
about world +Y through its centre and slid ``knock_translation_m`` along its
horizontal right axis (:func:`.knock.knock_pose`). Its depth frames from then on
are taken from ``knocked_scene`` when given (``method: "knocked_scene"``);
otherwise the camera is ray-cast again from the knocked pose with the same noise
and static bias (``method: "rendered"``, :func:`rigcal.synth.generate` with
``true_poses``); a scene that cannot be generated again (no ``config``) has its
frames re-projected from the unknocked ones (``method: "reprojection"``,
:func:`.knock.reproject_depth`; new surfaces coming into view stay empty).
``tf_static`` keeps the pre-knock extrinsics. The returned metadata (also stored
in the file as MCAP metadata ``rigcal.synthetic``) records the knock's time,
camera, amount and true poses.

The file is written atomically.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ... import poses
from ..atomic import atomic_path
from .cameras import optical_frame
from .images import image_bytes
from .knock import knock_pose, knocked_frames
from .outputs import FoxgloveOut, Ros2Out
from .tf import ros_from_rigcal

LATENCY_NS = 2_000_000  # log time = header stamp + 2 ms, as a recorder sees it
FALLBACK_PERIOD_NS = 66_666_667
FALLBACK_START_NS = 1_700_000_000_000_000_000
#: map -> base_link of the "chain" and "inverted" tf layouts (any fixed rigid pose would do).
BASE_LINK_IN_MAP = poses.make_pose(poses.so3_exp([0.0, 0.0, np.radians(30.0)]), [0.5, -0.3, 0.1])


def _tf_edges(layout: str, world: str, cams: dict[str, np.ndarray]) -> list[tuple[str, str, np.ndarray]]:
    """(parent, child, parent_from_child) edges placing each optical frame (REP 103 world poses)."""
    if layout == "direct":
        return [(world, frame, pose) for frame, pose in cams.items()]
    base = BASE_LINK_IN_MAP
    below = [("base_link", frame, poses.invert(base) @ pose) for frame, pose in cams.items()]
    if layout == "chain":
        return [(world, "base_link", base)] + below
    if layout == "inverted":  # base_link is the root and the world hangs below it: walked backwards
        return [("base_link", world, poses.invert(base))] + below
    raise ValueError(f"unknown tf_layout {layout!r} (direct, chain, inverted)")


def write_scene_mcap(
    scene,
    path: str | Path,
    *,
    knock_camera: str | None = None,
    knock_at: float = 0.5,
    knock_yaw_deg: float = 1.0,
    knock_translation_m: float = 0.02,
    dialect: Literal["ros2", "foxglove"] = "ros2",
    knocked_scene=None,
    depth_encoding: Literal["32FC1", "16UC1"] = "32FC1",
    world_frame: str = "map",
    tf_layout: Literal["direct", "chain", "inverted"] = "direct",
    tf_topic: str | None = None,
    confidence: bool = True,
    skip_camera_info: Iterable[str] = (),
    skip_tf: Iterable[str] = (),
    compression: Literal["zstd", "lz4", ""] = "zstd",
    chunk_size: int = 1024 * 1024,
    tf_lead_s: float = 0.0,
) -> dict[str, Any]:
    """Write ``scene`` (a :class:`rigcal.synth.SyntheticScene`) as an MCAP recording; return its metadata.

    ``tf_topic`` defaults to ``/tf_static`` (ROS 2) or ``/tf`` (Foxglove); on a
    topic without ``tf_static`` in its name the transforms are repeated at 10 Hz.
    ``skip_camera_info`` / ``skip_tf`` leave out those cameras' CameraInfo or tf
    (to make broken recordings for tests). ``tf_lead_s`` logs the first transforms that long before the
    first depth frame (a recorder that sent /tf_static early), so the recording starts there.
    """
    if dialect not in ("ros2", "foxglove"):
        raise ValueError(f"unknown dialect {dialect!r} (ros2 or foxglove)")
    if not 0.0 <= knock_at <= 1.0:
        raise ValueError(f"knock_at must be a fraction of the recording in [0, 1], got {knock_at}")
    if knock_camera is not None and knock_camera not in scene.truth.sensors:
        raise ValueError(f"unknown knock camera {knock_camera!r} (cameras: {', '.join(scene.truth.names)})")
    tf_topic = tf_topic or ("/tf_static" if dialect == "ros2" else "/tf")
    skip_camera_info, skip_tf = set(skip_camera_info), set(skip_tf)
    names = list(scene.initial.names)

    stamps = {}
    for i, name in enumerate(names):
        raw = scene.raw_frames[name]
        n = raw["depth_map"].shape[0]
        ts = raw.get("timestamp_ns")
        stamps[name] = (
            np.asarray(ts, dtype=np.int64) if ts is not None
            else FALLBACK_START_NS + np.arange(n, dtype=np.int64) * FALLBACK_PERIOD_NS + 3_000_000 * i
        )
    t_first = int(min(s.min() for s in stamps.values()))
    t_last = int(max(s.max() for s in stamps.values()))

    knock = None
    if knock_camera is not None:
        t_knock = t_first + int(round(knock_at * (t_last - t_first)))
        before = scene.truth.world_from_camera[knock_camera]
        after = knock_pose(before, knock_yaw_deg, knock_translation_m)
        method = "knocked_scene" if knocked_scene is not None else "reprojection"
        config = getattr(scene, "config", None)
        if knocked_scene is None and config is not None:
            from ...synth import generate  # the writer serves synthetic scenes; synth does not import it

            knocked_scene = generate(config, true_poses={knock_camera: after}, only=[knock_camera])
            method = "rendered"
        idx = np.nonzero(stamps[knock_camera] >= t_knock)[0]
        first = int(idx[0]) if idx.size else None
        knock = {
            "camera": knock_camera,
            "frame_id": optical_frame(knock_camera),
            "at_fraction": knock_at,
            "time_ns": int(stamps[knock_camera][first]) if first is not None else t_knock,
            "log_time_ns": (int(stamps[knock_camera][first]) if first is not None else t_knock) + LATENCY_NS,
            "first_frame": first,
            "frames_knocked": int(idx.size),
            "frames_before": int(stamps[knock_camera].size - idx.size),
            "yaw_deg": knock_yaw_deg,
            "translation_m": knock_translation_m,
            "true_world_from_camera_before": before.tolist(),
            "true_world_from_camera_after": after.tolist(),
            "method": method,
        }

    events: list[tuple[int, int, str, tuple]] = []  # (log_time, order, kind, args)
    rec_start = t_first - int(round(tf_lead_s * 1e9))  # the tf message carries the earliest log time: recording start
    cams_meta = {}
    for name in names:
        raw = scene.raw_frames[name]
        intr = scene.initial.sensors[name].intrinsics
        frame = optical_frame(name)
        depth_topic, info_topic, conf_topic = f"/{name}/depth/depth_registered", f"/{name}/depth/camera_info", f"/{name}/confidence/confidence_map"
        conf = raw.get("confidence_map") if confidence else None
        depth_frames = raw["depth_map"]
        if knock is not None and name == knock_camera and knock["first_frame"] is not None:
            depth_frames, conf = knocked_frames(scene, name, knock, depth_frames, conf, knocked_scene, after)
        for k, stamp in enumerate(stamps[name]):
            log_time = int(stamp) + LATENCY_NS
            events.append((log_time, 1, "depth", (depth_topic, frame, int(stamp), depth_frames[k])))
            if name not in skip_camera_info:
                events.append((log_time, 2, "info", (info_topic, intr, frame, int(stamp))))
            if conf is not None:
                events.append((log_time, 3, "conf", (conf_topic, frame, int(stamp), conf[k])))
        cams_meta[name] = {
            "frame_id": frame,
            "depth_topic": depth_topic,
            "camera_info_topic": None if name in skip_camera_info else info_topic,
            "confidence_topic": conf_topic if conf is not None else None,
            "stamps_ns": [int(s) for s in stamps[name]],
        }

    ros_poses = {optical_frame(n): ros_from_rigcal(scene.initial.world_from_camera[n]) for n in names if n not in skip_tf}
    edges = _tf_edges(tf_layout, world_frame, ros_poses)
    if "tf_static" in tf_topic:
        events.append((rec_start, 0, "tf", (tf_topic, edges, rec_start)))
    else:
        for t in range(rec_start, t_last + LATENCY_NS + 1, 100_000_000):
            events.append((t, 0, "tf", (tf_topic, edges, t)))
    events.sort(key=lambda e: (e[0], e[1]))

    path = Path(path)
    meta = {
        "path": str(path),
        "dialect": dialect,
        "world_frame": world_frame,
        "tf_topic": tf_topic,
        "tf_layout": tf_layout,
        "depth_encoding": depth_encoding,
        "recording_start_ns": rec_start,
        "cameras": cams_meta,
        "knock": knock,
    }
    if knock is not None:
        knock["time_s"] = (knock["log_time_ns"] - rec_start) / 1e9  # on read_mcap's clock (start/end)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        out = (Ros2Out if dialect == "ros2" else FoxgloveOut)(f, compression, chunk_size)
        for log_time, _, kind, args in events:
            if kind == "depth":
                topic, frame, stamp, depth = args
                data, step = image_bytes(depth, depth_encoding)
                out.image(topic, frame, stamp, log_time, depth.shape[0], depth.shape[1], depth_encoding, step, data)
            elif kind == "conf":
                topic, frame, stamp, c = args
                data, step = image_bytes(c, "32FC1")
                out.image(topic, frame, stamp, log_time, c.shape[0], c.shape[1], "32FC1", step, data)
            elif kind == "info":
                out.camera_info(*args, log_time)
            else:
                topic, tf_edges, stamp = args
                out.transforms(topic, tf_edges, stamp, log_time)
        out.metadata("rigcal.synthetic", {"knock": json.dumps(knock), "world_frame": world_frame, "dialect": dialect})
        out.finish()
    return meta
