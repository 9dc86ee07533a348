"""The rig model every reader produces and every stage and writer consumes.

A :class:`Rig` is a set of named depth cameras (:class:`Sensor`), one of them
the reference, each with a ``world_from_camera`` pose. Depth observations live
beside it in :class:`DepthObservation`, always in metres with NaN for "no
data", whatever the file stored. :class:`Dataset` bundles both with the path
they came from.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from . import poses


def natural_key(text: str) -> list:
    """Sort key that orders ``cam2`` before ``cam10``: the order of a rig's cameras, whichever file they came from."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", text)]


# Plausible focal lengths and stereo baselines: a value outside is another unit or another camera's figure (a
# baseline of 120 "m" is millimetres, and was used, 0.08° -> 0.20°; fx 1e300 dropped the camera as "no floor").
MIN_FOCAL_WIDTHS, MAX_FOCAL_WIDTHS = 0.05, 50.0  # fx in image widths: a 168° fisheye to a 1° telephoto
MIN_BASELINE_M, MAX_BASELINE_M = 0.01, 2.0


def implausible_focal(fx: float, fy: float, width: int, height: int) -> str | None:
    """Why fx, fy (pixels) are no focal lengths of a ``width``×``height`` image, or None."""
    if MIN_FOCAL_WIDTHS * width <= fx <= MAX_FOCAL_WIDTHS * width and 0.5 <= fy / fx <= 2.0:
        return None
    return (f"fx {fx:g}, fy {fy:g} px are no focal lengths of a {width}×{height} depth image (expected "
            f"{MIN_FOCAL_WIDTHS:g}..{MAX_FOCAL_WIDTHS:g} image widths, fy within a factor 2 of fx)")


def implausible_baseline(baseline_m: float) -> str | None:
    """Why a stereo baseline (metres) is none, or None."""
    if MIN_BASELINE_M <= baseline_m <= MAX_BASELINE_M:
        return None
    return f"{baseline_m:g} m is no stereo baseline (expected {MIN_BASELINE_M:g}..{MAX_BASELINE_M:g} m; ZED 2i: 0.12 m): millimetres?"


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics; pixel (u, v) has its centre at (u, v)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @classmethod
    def from_matrix(cls, k: np.ndarray, width: int, height: int) -> "Intrinsics":
        k = np.asarray(k, dtype=float)
        return cls(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), int(width), int(height))

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, factor: float) -> "Intrinsics":
        """Intrinsics of the image resized by ``factor`` (pixel centres kept consistent)."""
        return Intrinsics(
            self.fx * factor,
            self.fy * factor,
            (self.cx + 0.5) * factor - 0.5,
            (self.cy + 0.5) * factor - 0.5,
            int(round(self.width * factor)),
            int(round(self.height * factor)),
        )


@dataclass(frozen=True)
class Sensor:
    """One depth camera of the rig, named by a stable id (e.g. its serial)."""

    name: str
    intrinsics: Intrinsics
    model: str | None = None
    baseline_m: float | None = None  # stereo baseline, when known (ZED: 0.12 m)


@dataclass
class DepthObservation:
    """Pooled depth of one camera, in metres along the optical axis, NaN = no data.

    ``confidence`` follows the ZED convention (1..100, lower is more
    trustworthy) or is None. ``frame_count`` is how many raw frames the file
    holds (0 when it only has the pooled map).
    """

    depth: np.ndarray
    confidence: np.ndarray | None = None
    frame_count: int = 0
    timestamps_ns: np.ndarray | None = None

    @property
    def valid(self) -> np.ndarray:
        return np.isfinite(self.depth) & (self.depth > 0)


@dataclass
class Rig:
    """Sensors (in a stable order), their ``world_from_camera`` poses and the reference."""

    sensors: dict[str, Sensor]
    world_from_camera: dict[str, np.ndarray]
    reference: str

    def __post_init__(self) -> None:
        if self.reference not in self.sensors:
            raise KeyError(f"reference camera '{self.reference}' is not in the rig")

    @property
    def names(self) -> list[str]:
        return list(self.sensors)

    def cam_from_rig(self, name: str) -> np.ndarray:
        """COLMAP ``sensor_from_rig`` of a camera: identity for the reference."""
        return poses.cam_from_rig(self.world_from_camera[name], self.world_from_camera[self.reference])

    def with_poses(self, world_from_camera: dict[str, np.ndarray]) -> "Rig":
        merged = {**self.world_from_camera, **{k: np.array(v, dtype=float) for k, v in world_from_camera.items()}}
        return replace(self, world_from_camera=merged)

    def with_reference(self, reference: str) -> "Rig":
        return replace(self, reference=reference)


@dataclass
class Dataset:
    """What a reader returns: the rig, its depth, and where it came from."""

    rig: Rig
    observations: dict[str, DepthObservation]
    source: Path
    has_initial_pose: dict[str, bool] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)  # what the reader salvaged or skipped, in plain words
    meta: dict = field(default_factory=dict)  # reader-specific facts (e.g. MCAP topics, frame ids, time window)


def no_depth_warning(camera: str, where: str) -> str:
    """A reader's note for a camera with no valid depth (lens cap on, unplugged): reported, not fatal, so that
    the other cameras are still calibrated."""
    return f"camera '{camera}': {where} has no valid depth (all zero, negative, NaN or infinite); it cannot be calibrated and is left as it was"


def check_dataset(dataset: "Dataset") -> None:
    """What the readers guarantee, for a :class:`Dataset` built in memory: every camera has an observation whose
    depth is a 2-D float image of its intrinsics' size and a rigid, finite 4×4 ``world_from_camera``. Raises
    :class:`~rigcal.errors.InputError` naming the camera and the field."""
    from . import poses
    from .errors import InputError

    def fail(camera: str, what: str, message: str):
        return InputError(message, file=dataset.source, camera=camera, field=what)

    rig = dataset.rig
    for name, sensor in rig.sensors.items():
        if name not in dataset.observations:
            raise fail(name, "observations", "no depth observation for this camera")
        depth = np.asarray(dataset.observations[name].depth)
        size = (sensor.intrinsics.height, sensor.intrinsics.width)
        if depth.ndim != 2 or depth.shape != size:
            raise fail(name, "depth", f"expected a {size[0]}×{size[1]} image (height × width, as its intrinsics), found shape {depth.shape}")
        if depth.dtype.kind != "f":
            raise fail(name, "depth", f"expected float metres with NaN for no data, found dtype {depth.dtype}")
        pose = rig.world_from_camera.get(name)
        if pose is None:
            raise fail(name, "world_from_camera", "missing")
        if not isinstance(pose, np.ndarray) or not poses.is_rigid(pose, tol=1e-4):
            raise fail(name, "world_from_camera", "expected a finite rigid 4×4 numpy array")
