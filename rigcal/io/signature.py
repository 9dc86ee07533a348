"""Which kind of input a file is, told by its first bytes.

Kept free of third-party imports so that telling an HDF5 file from an MCAP
recording does not load the MCAP reader (mcap, protobuf, zstandard, lz4).
"""

from __future__ import annotations

from pathlib import Path

HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
MCAP_MAGIC = b"\x89MCAP0\r\n"


def signature(path: str | Path) -> bytes:
    """The first 8 bytes of ``path`` (empty if it cannot be read)."""
    try:
        with open(path, "rb") as f:
            return f.read(8)
    except OSError:
        return b""


def is_mcap(path: str | Path) -> bool:
    """True if ``path`` is a readable file that starts with the MCAP magic bytes."""
    return signature(path) == MCAP_MAGIC
