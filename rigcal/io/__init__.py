"""Readers and writers. Readers return a :class:`rigcal.rig.Dataset`; they never do geometry."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from ..errors import InputError
from ..rig import Dataset
from .signature import HDF5_MAGIC, MCAP_MAGIC, is_mcap, signature

__all__ = ["read_dataset", "reader_for", "is_mcap", "HDF5_MAGIC", "MCAP_MAGIC"]


def reader_for(path: str | Path) -> Callable[..., Dataset]:
    """The reader of ``path``, told by its first bytes: an HDF5 depth file or an MCAP recording.

    Each reader is imported only here, for its own kind of file (the MCAP one
    pulls in mcap, protobuf and zstandard), so timing the call of the reader
    times the reading alone.
    """
    path = Path(path)
    if not path.exists():
        raise InputError("no such file", file=path)
    if path.is_dir():
        raise InputError("is a directory, expected an HDF5 depth file or an MCAP recording", file=path)
    magic = signature(path)
    if magic == HDF5_MAGIC:
        from .hdf5 import read_depth_file

        return read_depth_file
    if magic == MCAP_MAGIC:
        # Options: world_frame, start, end, sync_tolerance_ms, reference, max_frames, require_tf
        # (see rigcal.io.mcap.read_mcap); the dataset carries .warnings and .meta["mcap"].
        from .mcap import read_mcap

        return read_mcap
    raise InputError("neither an HDF5 depth file nor an MCAP recording (unknown file signature)", file=path)


def read_dataset(path: str | Path, **options) -> Dataset:
    """Read any supported input (see :func:`reader_for`)."""
    return reader_for(path)(Path(path), **options)
