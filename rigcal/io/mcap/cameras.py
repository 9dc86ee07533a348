"""Cameras of a recording: names from frame_ids, the depth topic of each, and intrinsics.

A camera's name is its frame_id without a leading ``/`` and without a trailing
``_optical_frame`` (``cam0_optical_frame`` -> ``cam0``); if two frames would get
the same name, the full frame_ids are used.
"""

from __future__ import annotations

from collections import defaultdict
from typing import TYPE_CHECKING

import numpy as np

from ...errors import InputError
from ...rig import Intrinsics, implausible_focal
from .schemas import FOX_INFO, ROS_INFO

if TYPE_CHECKING:
    from .collect import Pass

OPTICAL_SUFFIX = "_optical_frame"


def camera_name(frame_id: str) -> str:
    """rigcal's camera name for a frame_id: no leading '/', no trailing '_optical_frame'."""
    name = frame_id.lstrip("/")
    if name.endswith(OPTICAL_SUFFIX) and len(name) > len(OPTICAL_SUFFIX):
        name = name[: -len(OPTICAL_SUFFIX)]
    return name


def optical_frame(name: str) -> str:
    """The optical frame_id rigcal writes for a camera name (inverse of :func:`camera_name`)."""
    return name + OPTICAL_SUFFIX


def camera_names(frame_ids: list[str]) -> dict[str, str]:
    """frame_id -> camera name; full frame_ids when the short names collide."""
    short = {fid: camera_name(fid) for fid in frame_ids}
    if len(set(short.values())) == len(short):
        return short
    return {fid: fid.lstrip("/") for fid in frame_ids}


def choose_depth_topics(p: Pass) -> dict[str, str]:
    """frame_id -> depth topic. Where a frame has several: the one with most frames, then the one whose images
    are the size its camera info gives, then the largest images, then the first by name (a half-resolution
    topic with as many frames had won by name: 0.53° / 39 mm off against 0.10° / 22 mm)."""
    per_frame: dict[str, list[str]] = defaultdict(list)
    for (fid, topic), n in p.all_counts.items():
        per_frame[fid].append(topic)
    sizes: dict[str, set[tuple[int, int]]] = defaultdict(set)
    for info in p.infos:
        sizes[info.frame_id.lstrip("/")].add((info.width, info.height))
    reasons = ("most frames", "the size of its camera info", "the largest images", "the first by name")
    chosen = {}
    for fid, topics in per_frame.items():
        def key(tp: str, fid: str = fid) -> tuple:
            t = p.topics.get(tp)
            w, h = (t.width or 0, t.height or 0) if t is not None else (0, 0)
            return (-p.all_counts[(fid, tp)], (w, h) not in sizes[fid], -w * h, tp)

        topics.sort(key=key)
        chosen[fid] = topics[0]
        if len(topics) > 1:
            first, second = key(topics[0]), key(topics[1])
            why = reasons[next(k for k in range(4) if first[k] != second[k])]
            p.box.warnings.append(
                f"camera '{camera_name(fid)}': depth for frame '{fid}' on {len(topics)} topics ({', '.join(topics)}): "
                f"using {topics[0]} ({why})"
            )
    return chosen


def _namespace(topic: str) -> str:
    """A topic's first name component: the device's namespace in ROS drivers (/zed, /camera, /cam1)."""
    return topic.strip("/").split("/", 1)[0]


def unused_depth(p: Pass, chosen: dict[str, str]) -> list[str]:
    """Warnings for what looks like a depth camera but gives no depth: a topic named depth whose
    encoding is not depth, a depth CameraInfo whose frame has no depth images (that camera is left out).

    Only in a namespace with no depth images at all: a device that gives depth on another topic of
    its own (a RealSense's aligned depth beside /camera/depth/camera_info, an Azure Kinect's
    rgb_to_depth colour image) is a camera of the rig already.
    """
    served = {_namespace(topic) for topic in chosen.values()}
    out = []
    for t in p.topics.values():
        named_depth = "depth" in t.topic.lower() and "confidence" not in t.topic.lower()
        if named_depth and t.role == "image" and t.note and _namespace(t.topic) not in served:
            out.append(f"topic {t.topic} looks like depth but {t.note}: not used")
    for topic, fid in sorted({(i.topic, i.frame_id.lstrip("/")) for i in p.infos}):
        if "depth" in topic.lower() and fid not in chosen and _namespace(topic) not in served:
            out.append(
                f"camera '{camera_name(fid)}': {topic} describes a depth camera (frame '{fid}') but no depth images "
                "with that frame_id were found: the camera is left out"
            )
    return out


def camera_intrinsics(p: Pass, fid: str, name: str, topic: str, width: int, height: int) -> Intrinsics:
    """From the CameraInfo with frame_id ``fid`` (the last of the window, of the depth size if any), scaled to the depth size."""
    path = p.box.path
    infos = [i for i in p.infos if i.frame_id.lstrip("/") == fid]
    if not infos:
        known = sorted({i.frame_id for i in p.infos})
        have = f"CameraInfo found only for frame(s) {', '.join(known)}" if known else f"the recording has no {ROS_INFO} or {FOX_INFO}"
        raise InputError(f"depth images on {topic} (frame '{fid}') but no CameraInfo with that frame_id; {have}", file=path, camera=name)
    in_window = [i for i in infos if p.window.contains(i.log_time)] or infos
    same = [i for i in in_window if (i.width, i.height) == (width, height)]
    info = (same or in_window)[-1]
    k = np.asarray(info.k, dtype=float)
    field_ = f"CameraInfo on {info.topic}"
    if k.size != 9 or not np.all(np.isfinite(k)):
        raise InputError(f"k must be 9 finite numbers, got {info.k}", file=path, camera=name, field=field_)
    k = k.reshape(3, 3)
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    if fx <= 0 or fy <= 0 or cx <= 0 or cy <= 0:
        raise InputError(f"k has fx, fy, cx, cy = {fx}, {fy}, {cx}, {cy} (uncalibrated camera?)", file=path, camera=name, field=field_)
    if why := implausible_focal(fx, fy, info.width or width, info.height or height):
        raise InputError(f"k: {why}", file=path, camera=name, field=field_)
    ks = {tuple(i.k) for i in same}
    if len(ks) > 1:
        p.box.warnings.append(f"camera '{name}': {field_}: k changes during the recording ({len(ks)} versions): using the last")
    if info.d and max(abs(v) for v in info.d) > 1e-6:
        p.box.warnings.append(
            f"camera '{name}': {field_}: non-zero distortion ({info.model}"
            f" d={[round(v, 4) for v in info.d]}); rigcal assumes a rectified depth image and ignores it"
        )
    intr = Intrinsics.from_matrix(k, info.width or width, info.height or height)
    if (intr.width, intr.height) != (width, height):
        sx, sy = width / intr.width, height / intr.height
        if abs(sx - sy) > 1e-9:
            raise InputError(
                f"CameraInfo is {intr.width}×{intr.height} but the depth images on {topic} are {width}×{height}",
                file=path, camera=name, field=field_,
            )
        p.box.warnings.append(f"camera '{name}': CameraInfo is {intr.width}×{intr.height}, depth {width}×{height}: intrinsics scaled by {sx:g}")
        intr = intr.scaled(sx)
        intr = Intrinsics(intr.fx, intr.fy, intr.cx, intr.cy, width, height)
    return intr
