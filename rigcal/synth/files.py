"""Write a synthetic scene as rigcal input (``scene.h5``) plus its ground truth (``truth.json``)."""

from __future__ import annotations

import json
from pathlib import Path

from .. import evaluate
from ..io.atomic import write_text
from ..io.hdf5 import write_depth_file
from .generate import SyntheticScene

WORLD = {
    "up": "+Y",
    "floor": "y = 0 (true, gravity-aligned world)",
    "units": "meters",
    "camera_axes": "OpenCV (x right, y down, z forward)",
    "pose_naming": "a_from_b maps points in frame b into frame a",
}


def truth_json(scene: SyntheticScene) -> dict:
    """The true calibration in the rigcal.calibration layout, plus the scene description and initial errors."""
    errors = evaluate.camera_errors(scene.initial, scene.truth)
    sensors = {}
    for name, sensor in scene.truth.sensors.items():
        intr = sensor.intrinsics
        sensors[name] = {
            "world_from_sensor": scene.truth.world_from_camera[name].tolist(),
            "intrinsics": {"fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy},
            "width": intr.width,
            "height": intr.height,
            "model": sensor.model,
        }
    return {
        "format": "rigcal.calibration",
        "version": 1,
        "reference": scene.truth.reference,
        "world": WORLD,
        "sensors": sensors,
        "scene": scene.meta,
        "initial_error": {name: e.to_json() for name, e in errors.items()},
    }


def write_scene(scene: SyntheticScene, outdir: str | Path) -> dict[str, Path]:
    """Write ``outdir/scene.h5`` (initial poses, pooled and raw depth) and ``outdir/truth.json``.

    Returns ``{"depth": scene.h5, "truth": truth.json}``.
    """
    outdir = Path(outdir)
    depth = write_depth_file(outdir / "scene.h5", scene.initial, scene.observations, scene.raw_frames)
    truth = write_text(outdir / "truth.json", json.dumps(truth_json(scene), indent=1) + "\n")
    return {"depth": depth, "truth": truth}
