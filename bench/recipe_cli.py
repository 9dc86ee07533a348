"""Run the Open3D multiway recipe on a depth file and write its calibration.json.

    python bench/recipe_cli.py scene.h5 OUT.json [--voxel 0.05]

Input: the same as rigcal's ICP stage, i.e. the near-floor band of every
camera after rigcal's ground stage (floor … floor + 0.30 m).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


import rigcal
from rigcal import poses
from rigcal.unproject import UnprojectConfig, unproject

from o3d_recipe import multiway


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("input")
    ap.add_argument("output")
    ap.add_argument("--voxel", type=float, default=0.02, help="the tutorial's voxel_size")
    ap.add_argument("--band-height", type=float, default=0.30)
    ap.add_argument("--init", default=None)
    args = ap.parse_args()

    levelled = rigcal.refine(args.input, stage="ground", init=args.init)
    rig = levelled.rig
    band = {}
    for name, sensor in rig.sensors.items():
        cached = levelled.cache.get("camera_points", {}).get(name)
        if cached is None:
            cached = unproject(sensor, levelled.dataset.observations[name], UnprojectConfig(stride=2))
        pts = poses.transform_points(rig.world_from_camera[name], cached.points)
        band[name] = pts[(pts[:, 1] >= -0.05) & (pts[:, 1] <= args.band_height)]
    corrections = multiway(band, rig.reference, args.voxel)
    sensors = {n: {"world_from_sensor": (corrections[n] @ rig.world_from_camera[n]).tolist()} for n in rig.names}
    Path(args.output).write_text(json.dumps({"format": "rigcal.calibration", "version": 1, "reference": rig.reference, "sensors": sensors}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
