"""read_mcap: a ROS 2 (rosbag2, ``cdr`` + ``ros2msg``) or Foxglove (protobuf) depth recording as a Dataset.

What is read (DESIGN.md, "Input: MCAP recording"):

- every depth image topic is a camera, identified by ``header.frame_id``: ROS 2
  ``sensor_msgs/msg/Image`` or ``foxglove.RawImage`` in ``32FC1`` (metres) or
  ``16UC1`` (millimetres, 0 = no data); 0, NaN and ±inf are "no data";
- intrinsics from ``sensor_msgs/msg/CameraInfo`` (``k``, ``width``, ``height``) or
  ``foxglove.CameraCalibration`` (``K``) with the same frame_id;
- confidence (optional): a ``32FC1`` image with the same frame_id on a topic whose
  name contains ``confidence`` (ZED: ``.../confidence/confidence_map``);
- initial extrinsics: ``tf2_msgs/msg/TFMessage`` (``/tf_static`` and ``/tf``) or
  ``foxglove.FrameTransform(s)``, chained from ``world_frame`` to each camera frame
  through any path of the tf graph (edges are walked in either direction). The
  camera frame is taken as an OpenCV optical frame; the ROS world is Z-up
  (REP 103) and is mapped to rigcal's Y-up world with ``x = x_ros, y = z_ros,
  z = -y_ros``: ``world_from_camera = RIGCAL_FROM_ROS @ ros_world_from_camera``.

A camera's name is its frame_id without a leading ``/`` and without a trailing
``_optical_frame`` (``cam0_optical_frame`` -> ``cam0``; ZED's
``zed_left_camera_optical_frame`` -> ``zed_left_camera``); if two frames would get
the same name, the full frame_ids are used. ``dataset.meta["mcap"]["frame_ids"]``
maps names back to frame_ids (``export_mcap`` needs them to write tf for the same
frames).

Time window: ``start`` / ``end`` select depth frames by MCAP **log time** (the
clock ``ros2 bag info``, ``mcap info`` and Foxglove's timeline show), both ends
inclusive. A float (or an int below 10**15) is seconds from the start of the
recording (its earliest log time); an int >= 10**15 is an absolute time in
nanoseconds since the Unix epoch. Frames are grouped across cameras by their
*header stamps* (nearest stamp within ``sync_tolerance_ms``). The cameras are not
hardware-synchronised, and for a static rig that does not matter to the pooled
map, so ``read_mcap`` pools *every* frame of the window per camera (per-pixel
median, :func:`rigcal.pooling.pool_median`; at most ``max_frames``, spread evenly)
and uses the grouping only to check that the streams overlap (a warning
otherwise); :func:`~.framesets.iter_frame_sets` yields the grouped sets themselves.
A windowed read of a complete, indexed file leaves unread the chunks logged wholly
outside the window that hold only images and camera infos the window also has: their
message index counts them (:meth:`.collect.Pass._leave_unread`). Chunks with
transforms are read, unless an earlier read of the file (a replay's earlier window,
sharing a ``cache``) went through them: then their transforms and infos are fed
from it. What only a chunk left unread that no earlier window
read would have told (an undecodable camera info, a failed CRC) is not warned about.

Bad input: one :class:`~rigcal.errors.InputError` line naming the file (and the
camera, topic or field), or, when the rest is usable, a warning. Warnings are
returned in ``dataset.warnings`` (a list of one-line strings).
A truncated file is salvaged: every complete record before the cut is read
(a non-seeking pass over the top-level records; the seeking reader needs the
footer), and the warning says how much was lost. A file whose record framing is
damaged but whose footer is intact resumes at the chunks its summary index lists.
Chunk CRCs are checked; a chunk that fails is skipped with a warning. Schemas and
channels are also taken from the summary, so a damaged chunk loses only its own
messages.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from ... import poses
from ...errors import InputError, NoDepthInWindow
from ...pooling import pool_confidence, pool_median
from ...rig import Dataset, DepthObservation, Rig, Sensor, no_depth_warning
from .cameras import camera_intrinsics, camera_names, choose_depth_topics, unused_depth
from .checks import check_usable, with_health
from .collect import ChunkCache, Decimator, Pass
from .container import open_mcap
from .framesets import sync_report
from .text import natural_key, seconds_text
from .tf import TfGraph, rigcal_from_ros, unreachable
from .window import make_window, span_text


DECIMATED = "spread evenly over it"  # the note of a camera with more frames in the window than max_frames


def read_mcap(
    path: str | Path,
    *,
    world_frame: str = "map",
    start: float | int | None = None,
    end: float | int | None = None,
    sync_tolerance_ms: float = 20.0,
    reference: str | None = None,
    max_frames: int = 30,
    require_tf: bool = True,
    cache: ChunkCache | None = None,
) -> Dataset:
    """Read a ROS 2 or Foxglove MCAP depth recording into a :class:`Dataset` (see the module doc).

    ``max_frames`` bounds the frames pooled per camera (spread evenly over the
    window). ``cache`` (a :class:`.collect.ChunkCache`, the same for every read
    of one file) lets later windows leave unread the chunks outside them that an
    earlier read went through, transforms and camera infos included.
    ``require_tf=False`` turns a camera that tf cannot place into a warning
    (identity pose, ``has_initial_pose`` False: the caller must supply ``--init``).
    The dataset carries ``warnings`` (list of str) and ``meta["mcap"]`` (frame_ids,
    topics, window and sync figures).
    """
    path = Path(path)
    if sync_tolerance_ms is None or not sync_tolerance_ms > 0:
        raise InputError(f"must be positive, got {sync_tolerance_ms}", file=path, field="sync_tolerance_ms")
    world_frame = world_frame.lstrip("/")
    with open_mcap(path) as box:
        window = make_window(start, end, box.start_ns, path)
        p = Pass(box, window, "all", max_frames, cache=cache).run()
        check_usable(box, p)
        warnings = box.health_notes()
        chosen = choose_depth_topics(p)
        box.warnings.extend(unused_depth(p, chosen))
        names = camera_names(list(chosen))
        order = sorted(chosen, key=lambda fid: natural_key(names[fid]))

        sensors, observations, kept_stamps, all_stamps, jobs, topics_of = {}, {}, {}, {}, {}, {}
        for fid in order:
            name, topic = names[fid], chosen[fid]
            frames = sorted(p.frames.get((fid, topic), Decimator(1)).items, key=lambda it: it["stamp"])
            if not frames:
                rec = box.start_ns or 0
                t = p.topics[topic]
                box.warnings.append(
                    f"camera '{name}' ({topic}): no usable depth frames in the window {window.text} "
                    f"(its frames span {seconds_text((t.first_log or rec) - rec)}–{seconds_text((t.last_log or rec) - rec)}): left out"
                )
                continue
            shapes = {f["depth"].shape for f in frames}
            if len(shapes) > 1:
                raise InputError(f"depth image size changes during the recording ({sorted(shapes)})", file=path, camera=name, field=f"topic {topic}")
            height, width = frames[0]["depth"].shape
            intr = camera_intrinsics(p, fid, name, topic, width, height)
            conf_maps = p.confidence.get(fid, {})
            stamped = [(f["depth"], conf_maps.get(f["stamp"])) for f in frames]
            pairs = [(d, c) for d, c in stamped if c is not None and c.shape == d.shape]
            if conf_maps and not pairs:
                sized = {c.shape for _, c in stamped if c is not None}
                why = (f"is {'/'.join('×'.join(map(str, s[::-1])) for s in sorted(sized))} where the depth is {width}×{height}"
                       if sized else "has no frame with a depth frame's stamp")
                box.warnings.append(f"camera '{name}': confidence on {p.confidence_topics.get(fid)} {why}: ignored")
            elif pairs and len(pairs) < len(frames):
                box.warnings.append(f"camera '{name}': confidence for only {len(pairs)} of {len(frames)} pooled frames (by stamp)")
            jobs[name] = (frames, pairs)
            stamps = np.array([f["stamp"] for f in frames], dtype=np.int64)
            total = len(p.stamps[(fid, topic)])
            if total > len(frames):
                box.warnings.append(f"camera '{name}': {total} depth frames in the window; pooled {len(frames)} {DECIMATED} (max_frames={max_frames})")
            if "optical" not in fid:
                box.warnings.append(f"camera '{name}': frame '{fid}' is not named as an optical frame; rigcal takes it as one (x right, y down, z forward)")
            sensors[name] = Sensor(name, intr)
            kept_stamps[name] = stamps
            topics_of[name] = topic
            all_stamps[name] = np.sort(np.array([s for s, _ in p.stamps[(fid, topic)]], dtype=np.int64))
        if not sensors:
            raise NoDepthInWindow(with_health(box, f"no depth frames in the time window {window.text} ({span_text(box)})"), file=path)
        p.frames.clear()
        p.confidence.clear()
        # numpy's sorts release the GIL: pool two cameras at a time (as rigcal.synth does).
        with ThreadPoolExecutor(max_workers=min(2, len(jobs))) as pool:
            pooled = dict(zip(jobs, pool.map(_pool_camera, jobs.values())))
        for name, (depth, confidence) in pooled.items():
            if not np.any(np.isfinite(depth)):
                box.warnings.append(no_depth_warning(name, f"topic {topics_of[name]} in the window {window.text}"))
            observations[name] = DepthObservation(depth, confidence, len(jobs[name][0]), kept_stamps[name])
        del jobs

        frame_ids = {names[fid]: fid for fid in order if names[fid] in sensors}
        ref = reference or next(iter(sensors))
        if ref not in sensors:
            raise InputError(f"unknown reference camera (cameras: {', '.join(sensors)})", file=path, camera=ref)

        every = np.concatenate(list(kept_stamps.values()))
        graph = TfGraph(p, int(np.median(every)), (int(every.min()), int(every.max())))
        world_from_camera, has_pose = {}, {}
        for name, fid in frame_ids.items():
            ros_pose = graph.lookup(world_frame, fid)
            if ros_pose is None:
                err = unreachable(graph, world_frame, fid, name, path)
                err = InputError(with_health(box, err.message), file=err.file, camera=err.camera, field=err.field)
                if require_tf:
                    raise err
                box.warnings.append(f"{err.message} (camera '{name}': no initial extrinsic)")
                world_from_camera[name], has_pose[name] = np.eye(4), False
                continue
            pose = rigcal_from_ros(ros_pose)
            far = poses.far_position(pose)
            if far:
                raise InputError(f"{far}, chained from '{world_frame}'", file=path, camera=name, field="tf")
            world_from_camera[name] = poses.make_pose(poses.nearest_rotation(pose[:3, :3]), pose[:3, 3])
            has_pose[name] = True

        sync, sync_notes = sync_report(all_stamps, ref, sync_tolerance_ms * 1e6)
        box.warnings.extend(sync_notes)
        warnings += box.warnings
        facts = {
            "profile": box.profile,
            "world_frame": world_frame,
            "frame_ids": frame_ids,
            "depth_topics": {names[fid]: chosen[fid] for fid in frame_ids.values()},
            "window": {"start_ns": window.lo, "end_ns": window.hi, "text": window.text},
            "recording_start_ns": box.start_ns,
            "frames_in_window": {n: int(all_stamps[n].size) for n in sensors},
            "sync": sync,
            "tf_frames": graph.frames,
        }
        return Dataset(Rig(sensors, world_from_camera, ref), observations, path, has_pose, warnings=warnings, meta={"mcap": facts})


def _pool_camera(job: tuple[list[dict], list[tuple[np.ndarray, np.ndarray]]]) -> tuple[np.ndarray, np.ndarray | None]:
    frames, pairs = job
    depth = pool_median([f["depth"] for f in frames])
    confidence = None
    if pairs:
        confidence = pool_confidence([c for _, c in pairs], [d for d, _ in pairs])
    return depth, confidence
