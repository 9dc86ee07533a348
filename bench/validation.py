"""Replay validation on the synthetic suite: a knocked camera must be caught, a clean recording must pass.

    python bench/validation.py [--seeds 3] [--width 1280] [--json OUT] [--long-frames 40]

For every scene kind and seed, two ROS 2 recordings (HD720, 6 frames):
clean, and with one camera knocked by 1° of yaw and 2 cm half-way through.
Each is replayed in 2 windows against the true calibration.

:func:`long_replay` times whole ``rigcal validate`` (and ``refine``) processes
on one longer recording: what a replay costs as the windows multiply.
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
from rigcal.synth import SynthConfig, generate, truth_json

SCENES = ("furnished", "bare", "corridor")


REFERENCE_SHIFT_M = 0.03  # the reference camera shifted sideways, not turned: only the others' common shift shows it


def run(seeds: int, width: int = 1280, shift_reference: bool = False) -> list[dict]:
    """The sweep at ``width`` pixels (16:9): HD720 by default; 672 is the ZED's VGA mode; at 320 the windows
    wander more than a knock moves a camera, and an honest replay says "unchecked" (:func:`honest`).
    ``shift_reference``: a third recording of each, the reference shifted by ``REFERENCE_SHIFT_M`` half-way."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for scene_name in SCENES:
            for seed in range(seeds):
                scene = generate(SynthConfig(scene=scene_name, seed=seed, frames=6, width=width, height=round(width * 9 / 16)))
                truth = Calibration(scene.truth.reference, dict(scene.truth.world_from_camera))
                knocked = scene.truth.names[1 + seed % (len(scene.truth.names) - 1)]
                recordings = [("clean", None, {}), ("knocked", knocked, {})]
                if shift_reference:
                    recordings.append(("reference shifted", scene.truth.reference,
                                       {"knock_yaw_deg": 0.0, "knock_translation_m": REFERENCE_SHIFT_M}))
                for label, knock, how in recordings:
                    rec = Path(tmp) / f"{scene_name}{seed}{label}.mcap"
                    write_scene_mcap(scene, rec, knock_camera=knock, knock_at=0.5, **how)
                    began = time.perf_counter()
                    replay = replay_validate(rec, truth, windows=2)
                    correct = (not replay.moved) if knock is None else (list(replay.moved) == [knock])
                    rows.append({"scene": scene_name, "seed": seed, "recording": label, "knocked": knock,
                                 "moved": list(replay.moved), "unchecked": list(replay.unchecked), "correct": correct,
                                 "seconds": time.perf_counter() - began})
                    print(rows[-1], flush=True)
    return rows


def honest(row: dict) -> bool:
    """A verdict that is not wrong: it names no camera that did not move, and the knocked camera is named or
    said to be unchecked (what a replay below the resolution it can judge should say)."""
    named_wrongly = [m for m in row["moved"] if m != row["knocked"]]
    return not named_wrongly and (row["knocked"] is None or row["knocked"] in row["moved"] + row.get("unchecked", []))


def long_replay(frames: int = 40, windows: tuple[int, ...] = (1, 4, 8)) -> dict:
    """A clean 4-camera HD720 ROS 2 recording of ``frames`` frames: its size, and the wall time, peak memory
    and verdict of whole ``rigcal validate --windows N`` processes, and of one ``rigcal refine``."""
    from run import RIGCAL, measured

    out: dict = {"frames": frames, "cameras": 4, "runs": []}
    with tempfile.TemporaryDirectory() as tmp:
        scene = generate(SynthConfig(scene="furnished", seed=0, frames=frames))
        rec, truth = Path(tmp) / "long.mcap", Path(tmp) / "truth.json"
        write_scene_mcap(scene, rec)
        truth.write_text(json.dumps(truth_json(scene), default=str))
        out["size_gb"] = rec.stat().st_size / 1e9
        out["duration_s"] = (frames - 1) * scene.meta["frame_period_ns"] / 1e9
        for n in windows:
            run = measured(RIGCAL + ["validate", str(rec), "--calibration", str(truth), "--windows", str(n), "-q", "-o", str(Path(tmp) / f"v{n}")])
            verdict = {0: "holds", 1: "moved or unchecked"}.get(run["returncode"], f"exit {run['returncode']}")
            out["runs"].append({"command": f"validate --windows {n}", "wall_s": run["wall_s"], "peak_mb": run["peak_mb"], "verdict": verdict})
            print(out["runs"][-1], flush=True)
        run = measured(RIGCAL + ["refine", str(rec), "-q", "-o", str(Path(tmp) / "refined")])
        out["runs"].append({"command": "refine", "wall_s": run["wall_s"], "peak_mb": run["peak_mb"],
                            "verdict": "ok" if run["returncode"] == 0 else f"exit {run['returncode']}"})
        print(out["runs"][-1], flush=True)
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--width", type=int, default=1280, help="image width of the recordings (16:9)")
    ap.add_argument("--long-frames", type=int, help="only time replays of one recording this many frames long")
    args = ap.parse_args()
    rows = long_replay(args.long_frames) if args.long_frames else run(args.seeds, args.width)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
