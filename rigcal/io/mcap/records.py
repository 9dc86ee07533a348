"""MCAP byte layout: the framing of the top-level records, and the content of a chunk.

:func:`scan` walks the records without seeking to the footer, so a truncated file
still yields every complete record before the cut; a file whose framing is damaged
mid-file but whose footer is intact resumes at the chunks its summary index lists.
:func:`unchunk` decompresses a chunk and checks its CRC.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mcap.opcode import Opcode

from ...errors import InputError
from ..signature import MCAP_MAGIC as MAGIC


@dataclass
class Record:
    opcode: int
    offset: int  # of the record content (after opcode and length)
    length: int
    log_start: int | None = None
    log_end: int | None = None


@dataclass
class Layout:
    size: int
    records: list[Record]
    cut: dict | None  # where a truncated file ends: {"opcode", "offset", "declared", "present"}
    footer: bool
    summary_start: int
    data_end: bool
    trailing_magic: bool
    corrupt: dict | None = None  # framing broken mid-file but the footer is intact: {"offset", "resumed"}
    footer_summary_start: int | None = None  # the footer's summary offset where it pointed into the data (ignored)


def _frame(f, pos: int, size: int) -> tuple[list[Record], dict | None, int | None]:
    """Walk records from ``pos``: (records, cut, summary_start from the footer or None)."""
    records, cut, summary_start = [], None, None
    while pos < size:
        if pos + 9 > size:
            return records, {"opcode": None, "offset": pos, "declared": 9, "present": size - pos}, summary_start
        f.seek(pos)
        opcode, length = struct.unpack("<BQ", f.read(9))
        content = pos + 9
        if content + length > size or opcode == 0:  # opcode 0x00 is invalid in MCAP: damage
            return records, {"opcode": opcode, "offset": pos, "declared": length, "present": size - content}, summary_start
        rec = Record(opcode, content, length)
        if opcode == Opcode.CHUNK and length >= 16:
            rec.log_start, rec.log_end = struct.unpack("<QQ", f.read(16))
        elif opcode == Opcode.MESSAGE and length >= 14:
            rec.log_start = rec.log_end = struct.unpack_from("<Q", f.read(14), 6)[0]
        elif opcode == Opcode.FOOTER and length >= 8:
            summary_start = struct.unpack("<Q", f.read(8))[0]
        records.append(rec)
        pos = content + length
        if opcode == Opcode.FOOTER:
            break
    return records, cut, summary_start


def _tail_footer(f, size: int) -> int | None:
    """summary_start of an intact footer + closing magic at the end of the file, else None."""
    if size < 8 + 29 + 8:
        return None
    f.seek(size - 8 - 29)
    tail = f.read(29 + 8)
    opcode, length = struct.unpack_from("<BQ", tail, 0)
    if tail[-8:] != MAGIC or opcode != Opcode.FOOTER or length != 20:
        return None
    return struct.unpack_from("<Q", tail, 9)[0]


def scan(f, size: int, path: Path) -> Layout:
    """Record framing (opcode, offset, length) of the whole file, reading 9-25 bytes per record.

    A file whose framing breaks before its end is truncated, unless it still ends
    with an intact footer: then it is damaged, and the chunks after the damage are
    found again through the summary's chunk index.
    """
    f.seek(0)
    if f.read(8) != MAGIC:
        raise InputError("not an MCAP file (the MCAP magic bytes are missing)", file=path)
    records, cut, summary_start = _frame(f, 8, size)
    corrupt = None
    if cut is not None:
        tail_summary = _tail_footer(f, size)
        if tail_summary is not None and cut["offset"] < size - 37:
            corrupt = {"offset": cut["offset"], "resumed": 0}
            cut, summary_start = None, tail_summary
            if summary_start:
                summary, _, _ = _frame(f, summary_start, size)
                known = {r.offset for r in records}
                for rec in summary:
                    if rec.opcode != Opcode.CHUNK_INDEX:
                        continue
                    f.seek(rec.offset)
                    start, end, chunk_at, chunk_len = struct.unpack("<QQQQ", f.read(32))
                    if chunk_at >= corrupt["offset"] and chunk_at + 9 not in known and chunk_at + chunk_len <= size:
                        records.append(Record(Opcode.CHUNK, chunk_at + 9, chunk_len - 9, start, end))
                        corrupt["resumed"] += 1
                records.sort(key=lambda r: r.offset)
                records += summary
            else:
                records.append(Record(Opcode.FOOTER, size - 8 - 20, 20))
    summary_start, wrong = _checked_summary_start(records, summary_start or 0)
    footer = any(r.opcode == Opcode.FOOTER for r in records)
    trailing = False
    if footer:
        last = [r for r in records if r.opcode == Opcode.FOOTER][-1]
        f.seek(last.offset + last.length)
        trailing = f.read(8) == MAGIC
    data_end = any(r.opcode == Opcode.DATA_END for r in records)
    return Layout(size, records, cut, footer, summary_start, data_end, trailing, corrupt, wrong)


_DATA = (Opcode.CHUNK, Opcode.MESSAGE, Opcode.MESSAGE_INDEX, Opcode.DATA_END)


def _checked_summary_start(records: list[Record], summary_start: int) -> tuple[int, int | None]:
    """The summary section's offset, and the footer's where it points into the data section (where every
    record from it on would be taken for the summary, and the chunks there silently dropped): then the
    summary is taken to start after the Data End record, if there is one."""
    if not summary_start or not any(r.opcode in _DATA and r.offset - 9 >= summary_start for r in records):
        return summary_start, None
    end = next((k for k, r in enumerate(records) if r.opcode == Opcode.DATA_END), None)
    after = records[end + 1] if end is not None and end + 1 < len(records) else None
    return (after.offset - 9 if after is not None and after.opcode != Opcode.FOOTER else 0), summary_start


def message_index(content: bytes) -> tuple[int, np.ndarray]:
    """A Message Index record's channel id and the log times of that channel's messages in its chunk."""
    channel, length = struct.unpack_from("<HI", content, 0)
    if 6 + length > len(content) or length % 16:
        raise ValueError("a message index overruns its record")
    entries = np.frombuffer(content, dtype="<u8", count=length // 8, offset=6)
    return channel, entries[0::2].astype(np.int64)


class CrcError(ValueError):
    """A chunk whose decompressed records fail its CRC check."""


def unchunk(raw: bytes) -> bytes:
    """The records of a Chunk record's content: decompressed and CRC-checked (raises on damage)."""
    view = memoryview(raw)
    _start, _end, size, crc, n = struct.unpack_from("<QQQII", view, 0)
    compression = bytes(view[32 : 32 + n]).decode()
    (length,) = struct.unpack_from("<Q", view, 32 + n)
    data = view[40 + n : 40 + n + length]
    if len(data) != length:
        raise ValueError("chunk data is shorter than its declared length")
    if compression == "zstd":
        import zstandard

        out = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    elif compression == "lz4":
        import lz4.frame

        out = lz4.frame.decompress(data)
    elif compression == "":
        out = bytes(data)
    else:
        raise ValueError(f"unsupported chunk compression {compression!r}")
    if len(out) != size:
        raise ValueError(f"chunk decompresses to {len(out)} bytes, expected {size}")
    if crc and zlib.crc32(out) != crc:
        raise CrcError(f"crc mismatch (expected {crc:#010x})")
    return out
