"""Run the Open3D multiway recipe on a depth file and write its calibration.json.

    python bench/recipe_cli.py scene.h5 OUT.json [--voxel 0.02]

Input: the near-floor band of every camera after rigcal's ground stage
(``RefineResult.band_points``: floor − 5 cm … floor + 0.30 m).

The output's ``timing`` is the recipe's compute time, measured the way
rigcal's own ``calibration.json`` measures it: reading the input, the ground
stage, and the band extraction with registration and pose graph, without
interpreter start, imports or writing.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import rigcal

from o3d_recipe import multiway


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("input")
    ap.add_argument("output")
    ap.add_argument("--voxel", type=float, default=0.02, help="the tutorial's voxel_size")
    ap.add_argument("--init", default=None)
    args = ap.parse_args()

    levelled = rigcal.refine(args.input, stage="ground", init=args.init)
    rig = levelled.rig
    began = time.perf_counter()
    band = {name: levelled.band_points(name) for name in rig.names}
    corrections = multiway(band, rig.reference, args.voxel)
    registration = time.perf_counter() - began
    sensors = {n: {"world_from_sensor": (corrections[n] @ rig.world_from_camera[n]).tolist()} for n in rig.names}
    timing = {
        "read_s": round(levelled.read_seconds, 3),
        "ground_s": round(levelled.compute_seconds - levelled.read_seconds, 3),
        "registration_s": round(registration, 3),
        "compute_s": round(levelled.compute_seconds + registration, 3),
    }
    doc = {"format": "rigcal.calibration", "version": 1, "reference": rig.reference, "sensors": sensors, "timing": timing}
    Path(args.output).write_text(json.dumps(doc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
