"""describe_mcap: what an MCAP file holds and what rigcal can use of it (``rigcal inspect``)."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import NamedTuple

from .cameras import camera_names
from .checks import DEPTH_TYPES, is_ros1, ros1_error
from .collect import Pass
from .container import open_mcap
from .text import natural_key
from .tf import TfGraph, unreachable
from .window import Window


def recording_seconds(path: str | Path) -> float:
    """How long the recording is, from its statistics (or its chunks' time spans), without reading its messages."""
    with open_mcap(path) as box:
        return box.duration_s or 0.0


class DepthSpan(NamedTuple):
    """When a recording's depth frames were logged, in seconds from its start (its earliest message of any topic)."""

    start_s: float  # the first depth frame
    end_s: float  # the last, or the end of a damaged chunk after it (frames may have been lost there)
    frames: int  # the fewest depth frames of a depth topic (of those with any that can be decoded; at least 1)


def recording_depth_span(path: str | Path) -> DepthSpan | None:
    """The log-time span of the recording's depth frames (None: it has none). Read like :func:`describe_mcap`:
    from the index where it can be trusted, else by one pass over the messages decoding the first of each topic."""
    with open_mcap(path) as box:
        p = Pass(box, Window(None, None, "all"), "first").run()
        depth = [t for t in p.depth_topics() if t.first_log is not None]
        if not depth or box.start_ns is None:
            return None
        end = max([t.last_log for t in depth] + [e for _, e in box.bad_spans])
        usable = [t.count - t.bad_messages for t in depth if t.count > t.bad_messages]
        return DepthSpan((min(t.first_log for t in depth) - box.start_ns) / 1e9, (end - box.start_ns) / 1e9, min(usable, default=1))


def describe_mcap(path: str | Path, *, world_frame: str = "map", read_all: bool = False) -> dict:
    """What an MCAP file holds and what rigcal can use of it (for ``rigcal inspect``); never raises on content.

    Decodes only the first message of each image and camera-info topic (and the
    transforms), so it is quick on long recordings; in a file whose index can be
    trusted the chunks after those are counted from the index, not read (unless
    ``read_all``: damage in a chunk shows only when it is read). Keys: path, size_bytes,
    profile, library, dialect, summary, health (warnings about the container),
    start_ns, end_ns, duration_s, messages, topics (topic, schema, message_encoding,
    count, role, encoding, frame_id, note), cameras (name, frame_id, depth_topic,
    encoding, width, height, frames, camera_info_topic, confidence_topic,
    tf_path), tf_frames, world_frame, missing (what stops read_mcap or limits
    it), usable (bool).
    """
    path = Path(path)
    world_frame = world_frame.lstrip("/")
    with open_mcap(path) as box:
        p = Pass(box, Window(None, None, "all"), "first", skip=not read_all).run()
        health = box.health_notes() + box.warnings
        if box.chunks_skipped:
            health.append(f"{box.chunks_skipped} of {box.chunks_total} chunks were counted from the index, not read: damage in "
                          "them does not show here (read them all with `rigcal inspect --read-all`)")
        topics = [
            {
                "topic": t.topic,
                "schema": t.schema,
                "schema_encoding": t.schema_encoding,
                "message_encoding": t.message_encoding,
                "count": t.count,
                "role": t.role,
                "encoding": t.encoding,
                "frame_id": t.frame_id,
                "note": t.note,
            }
            for t in sorted(p.topics.values(), key=lambda x: x.topic)
        ]
        encodings = {t.message_encoding for t in p.topics.values()}
        dialect = (
            "ros1" if is_ros1(box, p)
            else "ros2+foxglove" if {"cdr", "protobuf"} <= encodings
            else "ros2" if "cdr" in encodings
            else "foxglove" if "protobuf" in encodings
            else "unknown"
        )
        missing: list[str] = []
        cameras = []
        if dialect == "ros1":
            missing.append(ros1_error(box, p).message)
        depth = p.depth_topics()
        if dialect != "ros1" and not depth:
            missing.append(f"no depth image topics ({DEPTH_TYPES})")
        if dialect != "ros1":
            missing += [f"topic {t.topic} cannot be read: {t.note}" for t in p.topics.values() if t.role == "unsupported" and t.note]
        graph = TfGraph(p, None, None)
        names = camera_names(sorted({t.frame_id.lstrip("/") for t in depth if t.frame_id}))
        info_by_frame = defaultdict(list)
        for i in p.infos:
            info_by_frame[i.frame_id.lstrip("/")].append(i.topic)
        conf_by_frame = {t.frame_id.lstrip("/"): t.topic for t in p.topics.values() if t.role == "confidence" and t.frame_id}
        for t in sorted(depth, key=lambda x: natural_key(names.get((x.frame_id or "").lstrip("/"), x.topic))):
            fid = (t.frame_id or "").lstrip("/")
            name = names.get(fid, fid)
            infos = sorted(set(info_by_frame.get(fid, [])))
            reach = graph.lookup(world_frame, fid) is not None
            if not infos:
                missing.append(f"camera '{name}': no CameraInfo with frame_id '{fid}'")
            if not reach:
                missing.append(f"camera '{name}': {unreachable(graph, world_frame, fid, name, path).message}")
            cameras.append(
                {
                    "name": name,
                    "frame_id": fid,
                    "depth_topic": t.topic,
                    "encoding": t.encoding,
                    "width": t.width,
                    "height": t.height,
                    "frames": t.count,
                    "camera_info_topic": infos[0] if infos else None,
                    "confidence_topic": conf_by_frame.get(fid),
                    "tf_path": reach,
                }
            )
        return {
            "path": str(path),
            "size_bytes": box.layout.size,
            "profile": box.profile,
            "library": box.header.library,
            "dialect": dialect,
            "summary": bool(box.layout.summary_start),
            "health": health,
            "start_ns": box.start_ns,
            "end_ns": box.end_ns,
            "duration_s": box.duration_s,
            "messages": sum(t.count for t in {id(t): t for t in p.by_channel.values()}.values()),  # read, or counted from the index
            "chunks": {"read": box.chunks_read, "unreadable": box.chunks_bad},
            "topics": topics,
            "cameras": cameras,
            "tf_frames": graph.frames,
            "world_frame": world_frame,
            "missing": missing,
            "usable": not missing and bool(cameras),
        }
