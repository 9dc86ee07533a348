"""An open MCAP file: header, statistics, time span, health, and every readable message.

:class:`Container` reads the records that :func:`.records.scan` located, one pass
in file order, with chunks decompressed and CRC-checked in worker threads ahead
of the decoding. What it cannot read becomes a warning in ``warnings``; what is
wrong with the file as a whole (truncated, damaged, no summary) is told by
:meth:`Container.health_notes`.
"""

from __future__ import annotations

import io
import struct
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from functools import cached_property
from pathlib import Path

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, ChunkIndex, Header, Message, Schema, Statistics

from ...errors import InputError
from ..signature import is_mcap  # noqa: F401  (re-exported by rigcal.io.mcap)
from .records import MAGIC, CrcError, Record, message_index, scan, unchunk
from .text import seconds_text

AHEAD = 4  # chunks being decompressed ahead of the one being decoded


class Stand(list):
    """What stands in for a chunk left unread: the messages to yield in its place (in file order)."""


def open_mcap(path: str | Path) -> "Container":
    """The :class:`Container` of ``path``; one-line :class:`InputError` if it is not an MCAP file."""
    path = Path(path)
    if not path.exists():
        raise InputError("no such file", file=path)
    if path.is_dir():
        raise InputError("is a directory, expected an MCAP file", file=path)
    return Container(path)


class Container:
    """Open MCAP file: header, layout and an iterator over (schema, channel, message)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.warnings: list[str] = []
        try:
            self.f = open(path, "rb")
        except FileNotFoundError:
            raise InputError("no such file", file=path) from None
        except OSError as exc:
            raise InputError(f"cannot be opened ({exc.strerror or exc.__class__.__name__})", file=path) from None
        try:
            self._open()
        except BaseException:
            self.f.close()  # a file refused as not MCAP is not left open
            raise

    def _open(self) -> None:
        """Locate the records, read the header, the statistics and the summary's schemas and channels."""
        path = self.path
        self.f.seek(0, io.SEEK_END)
        self.layout = scan(self.f, self.f.tell(), path)
        recs = self.layout.records
        if not recs or recs[0].opcode != Opcode.HEADER:
            raise InputError("not a valid MCAP file (no header record after the magic bytes)", file=path)
        try:
            self.header = Header.read(self._stream(recs[0]))
        except Exception as exc:  # noqa: BLE001 - mcap raises EndOfFile, struct/Unicode errors on a damaged header
            raise InputError(f"not a valid MCAP file (its header record cannot be read: {exc.__class__.__name__})", file=path) from None
        self.profile = self.header.profile
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.chunks = [r for r in recs if r.opcode == Opcode.CHUNK and not self._after_data(r)]  # of the data section
        self.chunks_total = len(self.chunks)
        self.chunks_read = 0
        self.chunks_bad = 0
        self.bad_spans: set[tuple[int, int]] = set()  # log-time spans of the damaged chunks (where their headers say)
        self.chunks_skipped = 0  # left unread by a caller's ``skip`` (see :meth:`messages`)
        self.chunk_reading: int | None = None  # offset of the chunk whose messages are being yielded
        self.chunks_whole: set[int] = set()  # offsets of the chunks read to their end without damage
        self.messages_read = 0
        self.last_log_time: int | None = None
        self._index: dict[int, dict[int, np.ndarray] | None] | None = None  # chunk offset -> channel -> log times
        self.statistics = self._statistics()
        self.start_ns, self.end_ns = self._time_span()
        # Schemas and channels repeated in the summary: messages stay decodable even when
        # the chunk that first defined their channel is damaged.
        for rec in self.layout.records:
            if self._after_data(rec) and rec.opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                try:
                    self.f.seek(rec.offset)
                    self._parse(rec.opcode, memoryview(self.f.read(rec.length)))
                except Exception:  # noqa: BLE001 - a damaged summary record: the data has its own
                    pass

    def close(self) -> None:
        self.f.close()

    def __enter__(self) -> "Container":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _after_data(self, rec: Record) -> bool:
        return self.layout.summary_start and rec.offset >= self.layout.summary_start

    def _stream(self, rec: Record) -> ReadDataStream:
        self.f.seek(rec.offset)
        return ReadDataStream(io.BytesIO(self.f.read(rec.length)))

    def _statistics(self) -> Statistics | None:
        for rec in self.layout.records:
            if rec.opcode == Opcode.STATISTICS:
                try:
                    return Statistics.read(self._stream(rec))
                except Exception:  # noqa: BLE001 - a damaged summary only costs the statistics
                    return None
        return None

    @property
    def duration_s(self) -> float | None:
        """From the first to the last message's log time (None: no messages)."""
        return None if self.start_ns is None else (self.end_ns - self.start_ns) / 1e9

    def _time_span(self) -> tuple[int | None, int | None]:
        st = self.statistics
        if st is not None and st.message_count:
            return st.message_start_time, st.message_end_time
        spans = [(r.log_start, r.log_end) for r in self.layout.records if r.log_start is not None]
        nonzero = [s for s in spans if s != (0, 0)] or spans
        if not nonzero:
            return None, None
        return min(s[0] for s in nonzero), max(s[1] for s in nonzero)

    # -- health ------------------------------------------------------------------------

    def health_notes(self) -> list[str]:
        """Warnings about the container itself: truncation, no summary, bad trailing magic."""
        lay, notes = self.layout, []
        if lay.corrupt is not None:
            c = lay.corrupt
            resumed = (
                f"resumed at the {c['resumed']} chunk(s) after it that the summary index lists" if lay.summary_start
                else "the rest of the data cannot be located (no summary index)"
            )
            notes.append(f"damaged: the record framing breaks at byte {c['offset']} although the footer is intact; {resumed}")
        elif lay.cut is not None or not lay.footer:
            notes.append(self._truncation_note())
        elif lay.footer_summary_start is not None:
            notes.append(
                f"damaged: the footer says the summary starts at byte {lay.footer_summary_start}, inside the data; "
                + ("the summary after the data end was read instead" if lay.summary_start else "read sequentially, without the index")
            )
        elif lay.summary_start == 0:
            notes.append("has no summary section (no index or statistics): read sequentially")
        elif not lay.trailing_magic:
            notes.append("the closing magic bytes after the footer are missing or damaged (data read completely)")
        return notes

    def _truncation_note(self) -> str:
        lay = self.layout
        if lay.data_end:
            return (
                f"truncated after the data section ({lay.size} bytes; the summary section or footer is cut): "
                f"all {self.chunks_total} chunks read, only the index is lost"
            )
        read = f"read {self.chunks_read} complete chunk(s), {self.messages_read} messages"
        if self.last_log_time is not None and self.start_ns is not None:
            read += f" (up to {seconds_text(self.last_log_time - self.start_ns)} into the recording)"
        cut = lay.cut
        if cut is None:
            where = f"ends after {lay.size} bytes at a record boundary"
        elif cut["opcode"] == Opcode.CHUNK:
            pct = 100.0 * cut["present"] / max(cut["declared"], 1)
            where = (
                f"ends {'<1' if 0 < pct < 1 else f'{pct:.0f}'} % into chunk {self.chunks_total + 1} "
                f"(at byte {lay.size}; at least {cut['declared'] - cut['present']} bytes of it are missing)"
            )
        else:
            where = f"ends inside a record at byte {cut['offset']}"
        return f"truncated: the file {where}, with no footer or summary; salvaged what came before: {read}"

    # -- the index ----------------------------------------------------------------------

    @cached_property
    def indexed(self) -> bool:
        """Whether a chunk's message index may stand in for reading it: a complete, undamaged file whose
        summary defines every channel and its schema (none is defined only inside a chunk left unread), and
        whose indexes count as many messages as its statistics, where it has them."""
        lay = self.layout
        if not (lay.footer and lay.trailing_magic and lay.cut is None and lay.corrupt is None and lay.footer_summary_start is None
                and lay.summary_start and self.channels):
            return False
        if any(c.schema_id and c.schema_id not in self.schemas for c in self.channels.values()):
            return False
        indexed = [self.chunk_messages(r) for r in self.chunks]
        if any(c not in self.channels for index in indexed for c in index):
            return False
        listed = self._summary_chunk_channels()
        if any(listed.get(r.offset - 9, set(index)) != set(index) for r, index in zip(self.chunks, indexed)):
            return False  # a chunk's message indexes and the summary's chunk index disagree on its channels
        st = self.statistics
        return st is None or st.message_count == sum(len(t) for index in indexed for t in index.values())

    def _summary_chunk_channels(self) -> dict[int, set[int]]:
        """Per chunk (record offset), the channels the summary's Chunk Index lists for it."""
        out: dict[int, set[int]] = {}
        for rec in self.layout.records:
            if rec.opcode == Opcode.CHUNK_INDEX and self._after_data(rec):
                try:
                    ci = ChunkIndex.read(self._stream(rec))
                except Exception:  # noqa: BLE001 - a damaged summary record: the data's own indexes stand
                    continue
                out[ci.chunk_start_offset] = set(ci.message_index_offsets)
        return out

    def chunk_messages(self, rec: Record) -> dict[int, np.ndarray]:
        """The log times of the chunk's messages per channel id, from the Message Index records that follow
        it; empty if it has none or one of them cannot be read."""
        if self._index is None:
            self._index = {}
            at = None  # the chunk the Message Index records being walked follow
            for r in self.layout.records:
                if r.opcode == Opcode.CHUNK:
                    at, self._index[r.offset] = r.offset, {}
                elif r.opcode != Opcode.MESSAGE_INDEX or self._after_data(r):
                    at = None
                elif at is not None and self._index[at] is not None:
                    try:
                        self.f.seek(r.offset)
                        channel, times = message_index(self.f.read(r.length))
                    except (ValueError, struct.error):
                        self._index[at] = None  # unreadable: the chunk must be read
                        continue
                    known = self._index[at].get(channel)
                    self._index[at][channel] = times if known is None else np.concatenate([known, times])
        return self._index.get(rec.offset) or {}

    def channels_between(self, window) -> set[int]:
        """The channel ids with an indexed message logged in the :class:`.window.Window` ``window``."""
        return {channel for rec in self.chunks for channel, times in self.chunk_messages(rec).items() if window.contains_any(times)}

    def counters(self) -> tuple:
        """What reading changes of the container, for :meth:`restore`."""
        return len(self.warnings), self.chunks_read, self.chunks_bad, self.chunks_skipped, self.messages_read, self.last_log_time

    def restore(self, counters: tuple) -> None:
        """Undo the reading since :meth:`counters`, before reading again."""
        n, self.chunks_read, self.chunks_bad, self.chunks_skipped, self.messages_read, self.last_log_time = counters
        del self.warnings[n:]

    # -- records ------------------------------------------------------------------------

    def messages(self, skip: Callable[[Record], Stand | None] | None = None) -> Iterator[tuple[Schema | None, Channel, Message]]:
        """Every readable message in file order; chunk failures become warnings.

        Chunks are decompressed and CRC-checked by two worker threads a few chunks
        ahead of the decoding (zstd, lz4 and zlib release the GIL). A chunk for
        which ``skip(chunk)`` gives a :class:`Stand` is not read at all: the Stand's
        messages are yielded in its place (the caller accounts for the rest from
        :meth:`chunk_messages`). ``skip`` is asked when the chunk is queued, up to
        ``AHEAD`` chunks ahead of the message being yielded.
        """
        records = iter(
            r for r in self.layout.records
            if not self._after_data(r) and r.opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE, Opcode.CHUNK, Opcode.DATA_END)
        )
        pending: deque = deque()
        done = False

        with ThreadPoolExecutor(max_workers=2) as pool:

            def fill() -> None:
                nonlocal done
                while not done and len(pending) < AHEAD:
                    rec = next(records, None)
                    if rec is None or rec.opcode == Opcode.DATA_END:
                        done = True
                        return
                    stand = skip(rec) if skip is not None and rec.opcode == Opcode.CHUNK else None
                    if stand is not None:
                        self.chunks_skipped += 1
                        pending.append((rec, stand))
                        continue
                    self.f.seek(rec.offset)
                    raw = self.f.read(rec.length)
                    pending.append((rec, pool.submit(unchunk, raw) if rec.opcode == Opcode.CHUNK else raw))

            fill()
            while pending:
                rec, item = pending.popleft()
                fill()
                self.chunk_reading = None
                if isinstance(item, Stand):
                    yield from item
                    continue
                if rec.opcode != Opcode.CHUNK:
                    try:
                        parsed = self._parse(rec.opcode, memoryview(item))
                    except Exception as exc:  # noqa: BLE001 - a malformed record
                        self.warnings.append(f"record at byte {rec.offset - 9} cannot be read ({exc.__class__.__name__}): skipped")
                        continue
                    if parsed is not None:
                        yield parsed
                    continue
                try:
                    inner = item.result()
                except Exception as exc:  # noqa: BLE001 - CRC mismatch, zstd/lz4 errors, a cut header
                    self._bad_chunk(rec, exc)
                    continue
                self.chunks_read += 1
                self.chunk_reading = rec.offset
                view, pos, end = memoryview(inner), 0, len(inner)
                while pos + 9 <= end:
                    opcode, length = struct.unpack_from("<BQ", view, pos)
                    if pos + 9 + length > end:
                        self._bad_chunk(rec, ValueError("a record inside the chunk overruns it"))
                        break
                    try:
                        parsed = self._parse(opcode, view[pos + 9 : pos + 9 + length])
                    except Exception as exc:  # noqa: BLE001 - a malformed record (chunks without CRC)
                        self._bad_chunk(rec, exc)
                        break
                    if parsed is not None:
                        yield parsed
                    pos += 9 + length
                else:
                    self.chunks_whole.add(rec.offset)
                self.chunk_reading = None

    def _bad_chunk(self, rec: Record, exc: Exception) -> None:
        self.chunks_bad += 1
        span = ""
        if rec.log_start is not None:
            self.bad_spans.add((rec.log_start, rec.log_end))
        if rec.log_start is not None and self.start_ns is not None:
            span = f" (messages {seconds_text(rec.log_start - self.start_ns)}–{seconds_text(rec.log_end - self.start_ns)})"
        reason = "fails its CRC check" if isinstance(exc, CrcError) else f"cannot be read ({exc.__class__.__name__}: {exc})"
        self.warnings.append(f"chunk at byte {rec.offset - 9}{span} {reason}: skipped")

    def _parse(self, opcode: int, content: memoryview) -> tuple[Schema | None, Channel, Message] | None:
        """Take a Schema or Channel into account; return a Message with its schema and channel."""
        if opcode == Opcode.MESSAGE:
            channel_id, sequence, log_time, publish_time = struct.unpack_from("<HIQQ", content, 0)
            channel = self.channels.get(channel_id)
            if channel is None:
                return None
            self.messages_read += 1
            self.last_log_time = log_time if self.last_log_time is None else max(self.last_log_time, log_time)
            msg = Message(channel_id=channel_id, log_time=log_time, data=bytes(content[22:]), publish_time=publish_time, sequence=sequence)
            return self.schemas.get(channel.schema_id), channel, msg
        if opcode == Opcode.SCHEMA:
            schema = Schema.read(ReadDataStream(io.BytesIO(content)))
            self.schemas[schema.id] = schema
        elif opcode == Opcode.CHANNEL:
            channel = Channel.read(ReadDataStream(io.BytesIO(content)))
            self.channels[channel.id] = channel
        return None
