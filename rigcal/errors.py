"""The two ways rigcal refuses to go on.

``InputError`` is bad input: it names the file, the camera and the field so
that the CLI can print one line and exit with status 2. ``CalibrationError``
means the data was read but cannot be calibrated at all (exit status 3).
"""

from __future__ import annotations

from pathlib import Path


class InputError(Exception):
    """Bad input, reported as one line: ``file: camera 'x': field: message``."""

    exit_code = 2

    def __init__(
        self,
        message: str,
        *,
        file: str | Path | None = None,
        camera: str | None = None,
        field: str | None = None,
    ) -> None:
        self.message = message
        self.file = None if file is None else str(file)
        self.camera = camera
        self.field = field
        super().__init__(str(self))

    def __str__(self) -> str:
        parts = []
        if self.file:
            parts.append(self.file)
        if self.camera is not None:
            parts.append(f"camera '{self.camera}'")
        if self.field:
            parts.append(self.field)
        parts.append(self.message)
        return ": ".join(parts)

    @classmethod
    def from_validation(cls, exc, *, file: str | Path | None = None, prefix: str | None = None) -> "InputError":
        """The first error of a pydantic ``ValidationError``, its location as the field (under ``prefix``)."""
        first = exc.errors()[0]
        where = ".".join(str(x) for x in [*([prefix] if prefix else []), *first["loc"]])
        message = first["msg"].removeprefix("Value error, ")  # a validator's own sentence, as it wrote it
        return cls(message, file=file, field=where or None)


class NoDepthInWindow(InputError):
    """A time window of a recording holds no depth frame of any camera: nothing was recorded there to check."""


class CalibrationError(Exception):
    """The input was valid but no calibration can be made from it."""

    exit_code = 3


def told(exc: BaseException) -> str:
    """An error as one line: its message, then the notes added on its way up (``add_note``)."""
    return " ".join([str(exc), *getattr(exc, "__notes__", [])])
