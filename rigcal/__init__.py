"""rigcal: refine the extrinsic calibration of a rig of depth cameras."""

from __future__ import annotations

__version__ = "0.1.0"

from .errors import CalibrationError, InputError  # noqa: E402
from .rig import Dataset, DepthObservation, Intrinsics, Rig, Sensor  # noqa: E402

__all__ = [
    "__version__",
    "CalibrationError",
    "InputError",
    "Dataset",
    "DepthObservation",
    "Intrinsics",
    "Rig",
    "Sensor",
    "refine",
]


def refine(*args, **kwargs):
    """Run the calibration stages; see :func:`rigcal.pipeline.refine`."""
    from .pipeline import refine as _refine

    return _refine(*args, **kwargs)
