"""Atomic file output: a failed run never leaves something that looks like a result."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from ..errors import InputError


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it over ``path`` on success only.

    A file system error (no space, no permission) is an :class:`InputError` naming ``path``: one line, not a traceback.
    """
    with atomic_paths([path]) as (tmp,):
        yield tmp


@contextlib.contextmanager
def atomic_paths(paths: list[str | Path]) -> Iterator[list[Path]]:
    """Temporary paths beside ``paths``, renamed over them only when every one was written: a run that fails
    half-way through its outputs leaves the earlier set whole, not half old and half new."""
    paths = [Path(p) for p in paths]
    temporaries: list[Path] = []
    current = paths[0] if paths else None
    try:
        for path in paths:
            current = path
            if path.is_dir():
                raise IsADirectoryError(21, "Is a directory")
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
            os.close(fd)
            temporaries.append(Path(tmp))
            os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give results the usual permissions
        yield list(temporaries)
        _replace_all(temporaries, paths)
    except OSError as exc:
        failed = next((p for p in paths if str(p) in (exc.filename, exc.filename2)), current)  # os.replace names it
        raise InputError(f"cannot be written ({exc.strerror or exc})", file=failed) from None
    finally:
        for tmp in temporaries:
            if tmp.exists():
                tmp.unlink()


def _replace_all(temporaries: list[Path], paths: list[Path]) -> None:
    """Rename every temporary over its path; if one cannot be, put back what the others replaced (raises it)."""
    if len(paths) == 1:
        os.replace(temporaries[0], paths[0])
        return
    kept: list[tuple[Path, Path | None]] = []  # (path, its earlier file moved aside, or None: there was none)
    try:
        for tmp, path in zip(temporaries, paths):
            aside = None
            if path.exists():
                aside = path.with_name(f".{path.name}.{os.getpid()}.old")
                os.replace(path, aside)
            kept.append((path, aside))
            os.replace(tmp, path)
    except OSError:
        for path, aside in reversed(kept):
            with contextlib.suppress(OSError):
                if aside is not None:
                    os.replace(aside, path)
                elif path.exists():
                    path.unlink()
        raise
    for _, aside in kept:
        if aside is not None:
            with contextlib.suppress(OSError):
                aside.unlink()


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


def write_text(path: str | Path, text: str) -> Path:
    return write_texts({path: text})[0]


def write_texts(files: dict[str | Path, str]) -> list[Path]:
    """Write every file (path -> text, UTF-8) atomically as one set."""
    with atomic_paths(list(files)) as temporaries:
        for tmp, (path, text) in zip(temporaries, files.items()):
            try:
                tmp.write_text(text, encoding="utf-8")
            except OSError as exc:  # named here: the set's other files are fine
                raise InputError(f"cannot be written ({exc.strerror or exc})", file=path) from None
    return [Path(p) for p in files]
