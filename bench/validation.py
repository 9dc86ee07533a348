"""Replay validation on the synthetic suite: a knocked camera must be caught, a clean recording must pass.

    python bench/validation.py [--seeds 3] [--json OUT]

For every scene kind and seed, two ROS 2 recordings (HD720, 6 frames):
clean, and with one camera knocked by 1° of yaw and 2 cm half-way through.
Each is replayed in 2 windows against the true calibration.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from rigcal.io.calibration import Calibration
from rigcal.io.mcap import write_scene_mcap
from rigcal.replay import replay_validate
from rigcal.synth import SynthConfig, generate

SCENES = ("furnished", "bare", "corridor")


def run(seeds: int) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for scene_name in SCENES:
            for seed in range(seeds):
                scene = generate(SynthConfig(scene=scene_name, seed=seed, frames=6))
                truth = Calibration(scene.truth.reference, dict(scene.truth.world_from_camera))
                knocked = scene.truth.names[1 + seed % (len(scene.truth.names) - 1)]
                for label, knock in (("clean", None), ("knocked", knocked)):
                    rec = Path(tmp) / f"{scene_name}{seed}{label}.mcap"
                    write_scene_mcap(scene, rec, knock_camera=knock, knock_at=0.5)
                    began = time.perf_counter()
                    replay = replay_validate(rec, truth, windows=2)
                    correct = (not replay.moved) if knock is None else (list(replay.moved) == [knock])
                    rows.append({"scene": scene_name, "seed": seed, "recording": label, "knocked": knock,
                                 "moved": list(replay.moved), "correct": correct, "seconds": time.perf_counter() - began})
                    print(rows[-1], flush=True)
    return rows


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    rows = run(args.seeds)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
