"""One pass over the recording: topics, depth frames, confidence, camera infos and transforms.

:class:`Pass` feeds on :meth:`.container.Container.messages`; depth frames of the
time window are kept per (frame_id, topic) by a :class:`Decimator`, at most
``max_frames`` spread evenly, with the confidence maps of the kept frames.
"""

from __future__ import annotations

import os
from collections import defaultdict

import numpy as np
from mcap.records import Channel, Message, Schema

from .cameras import camera_name
from .container import Container, Stand
from .images import DEPTH_SCALE, confidence_array, depth_array
from .messages import Decoders, Image, Info, Tf, Topic, make_topic, ros1_image_encoding
from .records import Record
from .schemas import ROS_IMAGE, norm_schema
from .text import list_text
from .window import Window


class Decimator:
    """Keeps at most ``limit`` items spread evenly over everything offered (doubling stride)."""

    def __init__(self, limit: int) -> None:
        self.limit, self.stride, self.seen = max(int(limit), 1), 1, 0
        self.items: list[dict] = []

    def wants(self) -> bool:
        return self.seen % self.stride == 0

    def offer(self, item: dict | None) -> bool:
        """Call once per candidate (``item=None`` when :meth:`wants` said no); True if items were dropped."""
        halved = False
        if item is not None:
            self.items.append(item)
            if len(self.items) > self.limit:
                self.items = self.items[::2]
                self.stride *= 2
                halved = True
        self.seen += 1
        return halved


CACHED_KINDS = ("tf", "info")  # what a ChunkCache keeps of a chunk: small, and needed from outside the window


class ChunkCache:
    """The camera infos and transforms of the chunks one windowed read went through, for the next reads of
    the same file (a replay's windows): a chunk outside a later window is then left unread even where it
    holds them, and its cached ones are fed in its place, so every window sees what a full read would."""

    LIMIT = 100_000  # messages kept (about 60 MB); chunks beyond it are read again, as without a cache

    def __init__(self) -> None:
        self.file: tuple | None = None  # what identifies the file the cache is of
        self.messages: dict[int, list] = {}  # offset of a chunk read whole -> its infos and tf, (schema, channel, message)
        self.held = 0  # messages in ``messages``

    def for_file(self, box: Container) -> "ChunkCache":
        """This cache for ``box``'s file: emptied first if it was of another file, or of this one before it changed."""
        st = os.fstat(box.f.fileno())
        key = (str(box.path), st.st_ino, st.st_size, st.st_mtime_ns)
        if self.file != key:
            self.file, self.messages, self.held = key, {}, 0
        return self

    def keep(self, offset: int, messages: list) -> None:
        """Keep a chunk read whole, with its infos and tf, while the cache has room."""
        if offset not in self.messages and self.held + len(messages) <= self.LIMIT:
            self.messages[offset] = messages
            self.held += len(messages)


class Pass:
    """Walk the messages once and gather topics, depth frames, camera infos and transforms.

    ``pixels``: "all" decodes depth and confidence of the window (read_mcap),
    "stamps" decodes only headers (iter_frame_sets' first pass), "first" decodes the
    first message of each image/info topic only (describe_mcap).
    """

    def __init__(self, box: Container, window: Window, pixels: str = "all", max_frames: int = 30, want=None, skip: bool = True,
                 cache: ChunkCache | None = None) -> None:
        self.box, self.window, self.pixels, self.skip = box, window, pixels, skip
        self.cache = cache.for_file(box) if cache is not None and box.indexed else None  # else it is never used
        self.recorded: dict[int, list] = defaultdict(list)  # this pass's infos and tf per chunk, for the cache
        self.max_frames = max_frames
        self.want = want  # iter_frame_sets: callback(topic, image) for the second pass
        self.decoders = Decoders()
        self.topics: dict[str, Topic] = {}
        self.by_channel: dict[int, Topic] = {}
        # (frame_id, topic) -> decimated depth frames / all stamps of the window
        self.frames: dict[tuple[str, str], Decimator] = {}
        self.stamps: dict[tuple[str, str], list[tuple[int, int]]] = defaultdict(list)  # (stamp, log_time)
        self.all_counts: dict[tuple[str, str], int] = defaultdict(int)
        self.confidence: dict[str, dict[int, np.ndarray]] = defaultdict(dict)  # frame_id -> stamp -> map
        # Confidence is kept only for the depth frames the decimator keeps (or has not seen yet).
        self.depth_seen: dict[str, set[int]] = defaultdict(set)
        self.depth_kept: dict[str, set[int]] = defaultdict(set)
        self.confidence_topics: dict[str, str] = {}
        self.infos: list[Info] = []
        self.tf: list[tuple[Tf, bool, str]] = []  # (transform, static, topic)
        self.ros1_images: dict[str, tuple[str, str]] = {}
        self.warned: set[str] = set()
        self.channels_in_window: set[int] = set()  # channel ids with messages in the window, by the file's index
        self.infos_unread = False  # camera infos were left unread (in chunks outside the window)

    def warn_once(self, key: str, message: str) -> None:
        if key not in self.warned:
            self.warned.add(key)
            self.box.warnings.append(message)

    def run(self) -> "Pass":
        """Feed every message of the recording, leaving unread the chunks :meth:`_leave_unread` may skip.

        Camera infos outside the window are left unread because the window has some of its own; if
        a camera with frames in the window then has none that could be read (undecodable, in a
        damaged chunk, of another frame_id), the reader falls back on the infos outside the window,
        so the pass is made again reading everything.
        """
        if self.pixels == "first" and self.skip and self.want is None and self.box.indexed:
            return self._feed_all(self._seen_enough)
        if not self._may_skip():
            return self._feed_all(None)._remember()
        before = self.box.counters()
        self.channels_in_window = self.box.channels_between(self.window)
        self._feed_all(self._leave_unread)
        if self.infos_unread and not self._window_has_infos():
            self.box.restore(before)
            return Pass(self.box, self.window, self.pixels, self.max_frames, self.want, skip=False, cache=self.cache).run()
        return self._remember()

    def _remember(self) -> "Pass":
        """Keep in the cache the infos and tf of the chunks this pass read whole and the cache did not have."""
        if self.cache is not None:
            for offset in sorted(self.box.chunks_whole):
                self.cache.keep(offset, self.recorded.get(offset, []))
        return self

    def _window_has_infos(self) -> bool:
        """Every camera with depth frames in the window has a camera info read in the window."""
        cameras = {fid for fid, _ in self.stamps}
        covered = {i.frame_id.lstrip("/") for i in self.infos if self.window.contains(i.log_time)}
        return cameras <= covered

    def _feed_all(self, skip) -> "Pass":
        for schema, channel, msg in self.box.messages(skip):
            self.feed(schema, channel, msg)
        return self

    def _may_skip(self) -> bool:
        """A windowed read of the pixels, in a file whose index can be trusted to stand in for chunks."""
        return self.skip and self.pixels == "all" and self.want is None and (self.window.lo, self.window.hi) != (None, None) and self.box.indexed

    def _leave_unread(self, chunk: Record) -> Stand | None:
        """What stands in for ``chunk`` if it is left unread (None: read it). Its images are counted here
        from its index, as :meth:`feed` counts those outside the window. A long recording replayed in
        many windows is then decompressed about once, not once per window.

        That is a chunk whose index logs every message outside the window and lists only
        channels already looked at, of them only images (outside the window their frames
        are counted, not decoded), channels that are not read, and camera infos and
        transforms. Those are fed from the cache where an earlier read of the file went
        through the chunk; else a chunk holding transforms is read (the reader keeps one
        sample of every tf edge, and an edge, a camera mount sent once say, may come only
        outside the window), and one holding camera infos is left unread only if the
        window has infos of the same channel (the reader takes the window's last one).
        """
        index = self.box.chunk_messages(chunk)
        if not index or any(self.window.contains_any(times) for times in index.values()):
            return None
        cached = self.cache is not None and chunk.offset in self.cache.messages
        for channel_id in index:
            t = self.by_channel.get(channel_id)
            if t is None:
                return None  # its role is not known yet
            if t.kind == "image" and t.encoding is None:
                return None  # not looked at yet: it may be depth, whose messages are counted
            if not cached and (t.kind == "tf" or (t.kind == "info" and channel_id not in self.channels_in_window)):
                return None
        for channel_id, times in index.items():
            t = self.by_channel[channel_id]
            if cached and t.kind in CACHED_KINDS:
                continue  # fed from the cache
            t.count += len(times)
            self.infos_unread |= t.kind == "info"
            if len(times):
                self._outside(t, int(times.min()), int(times.max()), len(times))
        return Stand(self.cache.messages[chunk.offset] if cached else ())

    def _seen_enough(self, chunk: Record) -> Stand | None:
        """describe_mcap's pass: a chunk all of whose channels it has looked at as much as it looks (one decoded
        message of an image or info topic, 2000 transforms) is counted from its index instead of read: a
        recording's first chunks describe it (4 HD720 cameras, 1.4 GB: 480 chunks read -> 8)."""
        index = self.box.chunk_messages(chunk)
        if not index:
            return None
        for channel_id in index:
            t = self.by_channel.get(channel_id)
            if t is None or not self._looked_at(t):
                return None
        for channel_id, times in index.items():
            t = self.by_channel[channel_id]
            t.count += len(times)  # all feed() would have done with them
            if len(times) and t.role in ("depth", "confidence"):
                self._span(t, int(times.min()), int(times.max()))
        return Stand()

    def _looked_at(self, t: Topic) -> bool:
        """Whether the "first" pass has all it takes of the topic (what :meth:`feed` would not look at again)."""
        if t.kind is None:
            return t.message_encoding != "ros1" or norm_schema(t.schema) != norm_schema(ROS_IMAGE) or t.topic in self.ros1_images
        if t.kind == "tf":
            return t.count > 2000
        return t.count - t.bad_messages >= 1

    def _outside(self, t: Topic, first: int, last: int, n: int) -> None:
        """Count ``n`` messages of ``t`` logged from ``first`` to ``last`` outside the window (depth and confidence)."""
        if t.role not in ("depth", "confidence"):
            return
        self._span(t, first, last)
        if t.role == "depth":
            self.all_counts[((t.frame_id or "").lstrip("/"), t.topic)] += n

    @staticmethod
    def _span(t: Topic, first: int, last: int) -> None:
        """Widen the log-time span of ``t``'s messages to take in ``first``..``last``."""
        t.first_log = first if t.first_log is None else min(t.first_log, first)
        t.last_log = last if t.last_log is None else max(t.last_log, last)

    def feed(self, schema: Schema | None, channel: Channel, msg: Message) -> None:
        """Take one message into account."""
        t = self.by_channel.get(channel.id)
        if t is None:
            t = self.topics.get(channel.topic)
            if t is None or t.schema != (schema.name if schema else ""):
                t = make_topic(schema, channel, self.decoders)
                self.topics.setdefault(channel.topic, t)
            self.by_channel[channel.id] = t
        t.count += 1
        if t.kind is None:
            if channel.message_encoding == "ros1" and norm_schema(t.schema) == norm_schema(ROS_IMAGE) and t.topic not in self.ros1_images:
                parsed = ros1_image_encoding(msg.data)
                if parsed:
                    self.ros1_images[t.topic] = parsed
                    t.frame_id, t.encoding = parsed
            return
        if self.pixels == "first" and t.role in ("depth", "confidence"):
            self._span(t, msg.log_time, msg.log_time)  # every depth frame's log time counts (recording_depth_span)
        if self.pixels == "first" and t.kind != "tf" and t.count - t.bad_messages > 1:
            return  # one message of the topic was read
        if self.pixels == "first" and t.kind == "tf" and t.count > 2000:
            return
        if t.role == "image" and t.encoding is not None:
            return  # a non-depth image topic: one look was enough (an undecodable message is not a look)
        if t.role in ("depth", "confidence"):
            if self.pixels != "first" and not self.window.contains(msg.log_time):
                self._outside(t, msg.log_time, msg.log_time, 1)
                return  # outside the window: counted, not decoded
            self._span(t, msg.log_time, msg.log_time)
        at = self.box.chunk_reading
        if self.cache is not None and t.kind in CACHED_KINDS and at is not None and at not in self.cache.messages:
            self.recorded[at].append((schema, channel, msg))
        try:
            decoded = t.decode(msg.data)
            item = t.convert(decoded)
        except Exception as exc:  # noqa: BLE001 - a malformed message
            t.bad_messages += 1
            self.warn_once(f"bad:{t.topic}", f"topic {t.topic}: a {t.schema} message cannot be decoded ({exc.__class__.__name__}: {exc}); such messages are skipped")
            return
        if t.kind == "tf":
            for tf in item:
                self.tf.append((tf, t.static, t.topic))
        elif t.kind == "info":
            item.topic, item.log_time = t.topic, msg.log_time
            self.infos.append(item)
            if t.frame_id is None:
                t.frame_id, t.width, t.height = item.frame_id, item.width, item.height
        else:
            self._image(t, item, msg.log_time)

    def _image(self, t: Topic, img: Image, log_time: int) -> None:
        if t.encoding is None:
            t.encoding, t.frame_id, t.width, t.height = img.encoding, img.frame_id, img.width, img.height
            if img.encoding in DEPTH_SCALE:
                is_conf = "confidence" in t.topic.lower()
                if is_conf and img.encoding != "32FC1":
                    t.role = "image"
                    t.note = f"a confidence topic must be 32FC1, found {img.encoding}"
                else:
                    t.role = "confidence" if is_conf else "depth"
            else:
                t.role = "image"
                t.note = f"encoding {img.encoding} is not depth"
        if t.role not in ("depth", "confidence"):
            return
        if img.encoding != t.encoding:
            self.warn_once(f"enc:{t.topic}", f"topic {t.topic}: encoding changes from {t.encoding} to {img.encoding}; those messages are skipped")
            return
        if t.first_log is None:  # the first message of the topic
            t.first_log = t.last_log = log_time
        frame_id = img.frame_id.lstrip("/")
        key = (frame_id, t.topic)
        if t.role == "depth":
            self.all_counts[key] += 1
        if not self.window.contains(log_time) or self.pixels == "first":
            return
        if t.role == "confidence":
            if self.pixels == "all":
                self.confidence_topics.setdefault(frame_id, t.topic)
                if img.stamp_ns in self.depth_seen[frame_id] and img.stamp_ns not in self.depth_kept[frame_id]:
                    return  # its depth frame was not kept
                try:
                    self.confidence[frame_id][img.stamp_ns] = confidence_array(img)
                except ValueError as exc:
                    self.warn_once(f"px:{t.topic}", f"topic {t.topic}: {exc}; confidence ignored for such frames")
            return
        self.stamps[key].append((img.stamp_ns, log_time))
        if self.want is not None:
            self.want(t.topic, frame_id, img)
            return
        if self.pixels != "all":
            return
        dec = self.frames.get(key)
        if dec is None:
            dec = self.frames[key] = Decimator(self.max_frames)
        self.depth_seen[frame_id].add(img.stamp_ns)
        if not dec.wants():
            dec.offer(None)
            self.confidence[frame_id].pop(img.stamp_ns, None)
            return
        try:
            depth = depth_array(img, clean=False)
        except ValueError as exc:
            t.bad_messages += 1
            self.warn_once(f"px:{t.topic}", f"topic {t.topic}: camera '{camera_name(frame_id)}': {exc}; such frames are skipped")
            return
        self.depth_kept[frame_id].add(img.stamp_ns)
        if dec.offer({"stamp": img.stamp_ns, "log_time": log_time, "depth": depth}):
            kept = {it["stamp"] for d in self.frames.values() for it in d.items}
            self.depth_kept[frame_id] &= kept
            conf = self.confidence[frame_id]
            for stamp in [st for st in conf if st in self.depth_seen[frame_id] and st not in self.depth_kept[frame_id]]:
                del conf[stamp]

    # -- views ----------------------------------------------------------------------------

    def depth_topics(self) -> list[Topic]:
        return [t for t in self.topics.values() if t.role == "depth"]

    def found_text(self, limit: int = 10) -> str:
        parts = []
        for t in sorted(self.topics.values(), key=lambda x: -x.count):
            what = t.schema or "no schema"
            if t.encoding:
                what += f" {t.encoding}"
            parts.append(f"{t.topic} ({what}, {t.count})")
        return list_text(parts, limit) if parts else "no messages"
