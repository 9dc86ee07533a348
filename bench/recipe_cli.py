"""Run the Open3D multiway recipe on a depth file and write its calibration.json.

    python bench/recipe_cli.py scene.h5 OUT.json [--voxel 0.02]

Input: the near-floor band of every camera after rigcal's ground stage
(``RefineResult.band_points``: floor − 5 cm … floor + 0.30 m).
"""

from __future__ import annotations

import argparse
import json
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
    band = {name: levelled.band_points(name) for name in rig.names}
    corrections = multiway(band, rig.reference, args.voxel)
    sensors = {n: {"world_from_sensor": (corrections[n] @ rig.world_from_camera[n]).tolist()} for n in rig.names}
    Path(args.output).write_text(json.dumps({"format": "rigcal.calibration", "version": 1, "reference": rig.reference, "sensors": sensors}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
