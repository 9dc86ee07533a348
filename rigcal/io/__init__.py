"""Readers and writers. Readers return a :class:`rigcal.rig.Dataset`; they never do geometry."""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError
from ..rig import Dataset


HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"


def read_dataset(path: str | Path, **options) -> Dataset:
    """Read any supported input, told apart by its first bytes: an HDF5 depth file or an MCAP recording."""
    from .mcap import is_mcap

    path = Path(path)
    if not path.exists():
        raise InputError("no such file", file=path)
    if path.is_dir():
        raise InputError("is a directory, expected an HDF5 depth file or an MCAP recording", file=path)
    with open(path, "rb") as f:
        magic = f.read(8)
    if magic == HDF5_MAGIC:
        from .hdf5 import read_depth_file

        return read_depth_file(path, **options)
    if is_mcap(path):
        # Options: world_frame, start, end, sync_tolerance_ms, reference, max_frames, require_tf
        # (see rigcal.io.mcap.read_mcap); the dataset carries .warnings and .meta["mcap"].
        from .mcap import read_mcap

        return read_mcap(path, **options)
    raise InputError("neither an HDF5 depth file nor an MCAP recording (unknown file signature)", file=path)
