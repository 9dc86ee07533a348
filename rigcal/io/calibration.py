"""``calibration.json`` (``rigcal.calibration`` version 1; data_schemas/calibration.schema.json).

The full form records the reference camera, the world convention, every
sensor's ``world_from_sensor`` with intrinsics and uncertainty, the stages
run, every pose-graph edge and all warnings. The reader also accepts the
minimal form ``{format, version, reference, sensors: {name: {world_from_sensor}}}``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__, poses
from ..errors import InputError
from .atomic import write_text

FORMAT = "rigcal.calibration"
VERSION = 1
WORLD_CONVENTION = {
    "up": "+Y",
    "floor": "y = 0 after the ground stage",
    "units": "meters",
    "camera_axes": "OpenCV (x right, y down, z forward)",
    "pose_naming": "a_from_b maps points in frame b into frame a",
}


@dataclass
class Calibration:
    """A calibration as read back: poses, reference, and whatever else the file held."""

    reference: str
    world_from_sensor: dict[str, np.ndarray]
    extra: dict[str, Any] = field(default_factory=dict)
    source: Path | None = None
    reference_stated: bool = True  # the file names its reference (else ``reference`` is its first sensor)

    def poses_of(self, names: list[str], whose: str, option: str | None = None) -> dict[str, np.ndarray]:
        """The poses of cameras ``names`` (of the ``whose`` being compared with), or one error naming those it lacks."""
        missing = [n for n in names if n not in self.world_from_sensor]
        if missing:
            raise InputError(f"has no pose for camera(s) {', '.join(missing)} of the {whose}", file=self.source, field=option)
        return {n: self.world_from_sensor[n] for n in names}


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _matrix(value, file: Path, camera: str, key: str) -> np.ndarray:
    if not (isinstance(value, list) and all(isinstance(row, list) and all(_is_number(x) for x in row) for row in value)):
        raise InputError("expected a 4×4 array of numbers", file=file, camera=camera, field=key)
    try:
        m = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise InputError("expected a 4×4 array of numbers", file=file, camera=camera, field=key) from None
    if m.shape != (4, 4):
        raise InputError(f"expected a 4×4 matrix, found shape {m.shape}", file=file, camera=camera, field=key)
    if not poses.is_rigid(m, tol=1e-4):
        raise InputError("is not a rigid transform", file=file, camera=camera, field=key)
    far = poses.far_position(m)
    if far:
        raise InputError(far, file=file, camera=camera, field=key)
    return poses.make_pose(poses.nearest_rotation(m[:3, :3]), m[:3, 3])


def read_calibration(path: str | Path) -> Calibration:
    """Read a full or minimal ``calibration.json``."""
    path = Path(path)
    if path.is_dir():
        raise InputError("is a directory, expected a calibration.json file", file=path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError("no such file", file=path) from None
    except OSError as exc:
        raise InputError(f"cannot be read ({exc.strerror or exc.__class__.__name__})", file=path) from None
    except (UnicodeDecodeError, ValueError) as exc:  # json.JSONDecodeError, or an integer of too many digits
        raise InputError(f"not valid JSON ({exc})", file=path) from None
    except RecursionError:
        raise InputError("not valid JSON (nested too deeply)", file=path) from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise InputError(f"field 'format' must be {FORMAT!r}", file=path, field="format")
    version = doc.get("version")
    if not (isinstance(version, int) and not isinstance(version, bool)) or version != VERSION:
        raise InputError(f"unsupported version {version!r} (expected {VERSION})", file=path, field="version")
    sensors = doc.get("sensors")
    if not isinstance(sensors, dict) or not sensors:
        raise InputError("expected an object of sensors", file=path, field="sensors")
    world_from_sensor = {}
    for name, entry in sensors.items():
        if not isinstance(entry, dict) or "world_from_sensor" not in entry:
            raise InputError("missing", file=path, camera=name, field="world_from_sensor")
        world_from_sensor[name] = _matrix(entry["world_from_sensor"], path, name, "world_from_sensor")
    reference = doc.get("reference", next(iter(sensors)))
    if not isinstance(reference, str) or reference not in sensors:
        raise InputError(f"reference {reference!r} is not one of the sensors", file=path, field="reference")
    extra = {k: v for k, v in doc.items() if k not in ("format", "version", "reference", "sensors")}
    extra["sensor_entries"] = sensors
    return Calibration(reference, world_from_sensor, extra, path, reference_stated="reference" in doc)


def _rounded(matrix: np.ndarray) -> list[list[float]]:
    return [[round(float(x), 12) for x in row] for row in matrix]


def calibration_document(result) -> dict[str, Any]:
    """The full ``calibration.json`` document of a :class:`rigcal.pipeline.RefineResult`."""
    rig = result.rig
    sensors = {}
    for name, sensor in rig.sensors.items():
        intr = sensor.intrinsics
        rotation_deg, translation_mm = result.correction(name)
        sensors[name] = {
            "world_from_sensor": _rounded(rig.world_from_camera[name]),
            "cam_from_rig": _rounded(rig.cam_from_rig(name)),
            "intrinsics": {"fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy},
            "width": intr.width,
            "height": intr.height,
            "model": sensor.model,
            "uncertainty": result.uncertainty.get(name),
            "correction": {"rotation_deg": round(rotation_deg, 6), "translation_mm": round(translation_mm, 3)},
            "flags": result.flags.get(name, []),
        }
    return {
        "format": FORMAT,
        "version": VERSION,
        "rigcal_version": __version__,
        "reference": rig.reference,
        "world": WORLD_CONVENTION,
        "input": str(result.source),
        **_started(result),
        "sensors": sensors,
        "stages": [
            {
                "name": r.name,
                "seconds": round(r.seconds, 3),
                "config": r.config,
                "summary": r.summary,
                "cameras": r.cameras,
                "failed": r.failed,
            }
            for r in result.reports
        ],
        "edges": [e for r in result.reports for e in r.edges],
        "warnings": [w.to_json() for w in result.warnings],
        "timing": _timing(result),
    }


def _started(result) -> dict[str, str]:
    """The calibration files the run took its initial poses from (``init``) and started from (``start_from``), if any."""
    files = {"init": result.init_source, "start_from": result.start_source}
    return {key: str(path) for key, path in files.items() if path is not None}


def _timing(result) -> dict[str, float]:
    """Seconds spent reading the input and in the stages (interpreter start, imports and writing excluded)."""
    return {
        "read_s": round(result.read_seconds, 3),
        "stages_s": round(result.compute_seconds - result.read_seconds, 3),
        "compute_s": round(result.compute_seconds, 3),
    }


def write_calibration(path: str | Path, result) -> Path:
    """Write the full ``calibration.json`` atomically (:func:`calibration_text`)."""
    return write_text(path, calibration_text(result))


def calibration_text(result) -> str:
    """The full ``calibration.json``: strict JSON, a figure that could not be computed (an edge with no inlier
    has no RMS) written as null, never as NaN."""
    doc = _finite(json.loads(json.dumps(calibration_document(result), default=_json_default)))
    return json.dumps(doc, indent=2, allow_nan=False) + "\n"


def _finite(value):
    """``value`` with every NaN or infinite number replaced by None."""
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite(v) for v in value]
    return value


def _json_default(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot write {type(value).__name__} to JSON")
