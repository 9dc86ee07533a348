"""``make bench``: rigcal against truth and against Open3D's multiway recipe, on the same data.

    python bench/run.py [--quick] [--realdata ../shared/realdata] [--out docs/BENCHMARKS.md]

Every measured run is a whole process (``rigcal refine`` on the command line,
or ``bench/recipe_cli.py``), timed from start to exit with its peak resident
memory; each also reports its own compute time (``timing.compute_s`` in the
calibration it writes: reading the input to the result, without interpreter
start, imports or writing outputs). Errors are against the scene's truth (synthetic) or the data set's
own poses (real frames). Writes docs/BENCHMARKS.md and bench/out/results.json.
"""

from __future__ import annotations

import argparse
import compileall
import json
import os
import platform
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

from rigcal.evaluate import AXES, axis_errors, camera_errors  # noqa: E402
from rigcal.io.calibration import read_calibration  # noqa: E402
from rigcal.io.hdf5 import read_depth_file  # noqa: E402
from rigcal.rig import Rig  # noqa: E402

RIGCAL = [sys.executable, "-m", "rigcal.cli"]


@dataclass
class Case:
    name: str
    scene: str = "furnished"
    noise: str = "realistic"
    init_rotation: float = 1.0
    init_translation: float = 0.025
    method: str = "point_to_plane"
    cameras: int | None = None
    width: int = 1280
    height: int = 720
    frames: int = 10
    seed: int = 1
    from_truth: bool = False
    recipe: bool = False
    real: str | None = None  # name of a real data set
    stated: bool = False  # tell rigcal the initial calibration's accuracy (--initial-rotation/--initial-translation)
    marker_yaw: float = 0.0  # the initial calibration's world turned about +Y against the walls (synth --marker-yaw)
    group: str = "accuracy"
    results: dict = field(default_factory=dict)


GICP_SEEDS = (1, 2, 3)  # the draws of each scene kind on which GICP is compared with point-to-plane


def accuracy_cases(quick: bool) -> list[Case]:
    cases = [
        Case("furnished, realistic, 1°/2.5 cm", from_truth=True, recipe=True),
        Case("furnished, realistic, 1°/2.5 cm, GICP", method="gicp"),
        Case("furnished, realistic, 3°/10 cm", init_rotation=3.0, init_translation=0.10, recipe=True),
        Case("furnished, realistic without the static bias, 1°/2.5 cm", noise="unbiased", from_truth=True),
        Case("furnished, realistic, only the bending part of the static bias, 1°/2.5 cm", noise="bending", from_truth=True),
        Case("bare room, realistic, only the bending part of the static bias, 1°/2.5 cm", scene="bare", noise="bending", from_truth=True),
        Case("noise-free, 1°/2.5 cm", scene="noise-free", noise="none", from_truth=True),
        Case("bare room, realistic, 1°/2.5 cm", scene="bare", from_truth=True, recipe=True),
        Case("corridor (6 cameras), realistic, 1°/2.5 cm", scene="corridor", from_truth=True, recipe=True),
    ]
    if not quick:
        cases += [
            Case("furnished, strong noise, 1°/2.5 cm", noise="strong", from_truth=True),
            Case("furnished, strong noise, 3°/10 cm", noise="strong", init_rotation=3.0, init_translation=0.10),
            Case("bare room, realistic, 3°/10 cm", scene="bare", init_rotation=3.0, init_translation=0.10),
            Case("bare room, realistic, GICP", scene="bare", method="gicp"),
            Case("corridor, realistic, 3°/10 cm", scene="corridor", init_rotation=3.0, init_translation=0.10),
            *(Case(f"corridor, realistic, 3°/10 cm, seed {seed}", scene="corridor", init_rotation=3.0, init_translation=0.10,
                   seed=seed, from_truth=True) for seed in (2, 3, 4)),
            *(Case(f"{label}, realistic, 1°/2.5 cm, seed {seed}", scene=scene, seed=seed, from_truth=True)
              for scene, label in (("furnished", "furnished"), ("bare", "bare room")) for seed in (2, 3)),
            Case("corridor, realistic, GICP", scene="corridor", method="gicp"),
            # GICP against point-to-plane on two more draws of each scene kind: one draw's ratio is mostly its noise
            *(Case(f"corridor, realistic, 1°/2.5 cm, seed {seed}", scene="corridor", seed=seed) for seed in GICP_SEEDS[1:]),
            *(Case(f"{label}, realistic, GICP, seed {seed}", scene=scene, method="gicp", seed=seed)
              for scene, label in (("furnished", "furnished"), ("bare", "bare room"), ("corridor", "corridor")) for seed in GICP_SEEDS[1:]),
            Case("noise-free, 3°/10 cm", scene="noise-free", noise="none", init_rotation=3.0, init_translation=0.10),
            # ... on more draws: from 3°/10 cm the noise-free error depends on the draw (0.002-0.009°)
            *(Case(f"noise-free, 3°/10 cm, seed {seed}", scene="noise-free", noise="none", init_rotation=3.0,
                   init_translation=0.10, seed=seed) for seed in (2, 3)),
            # The user tells rigcal how good the initial calibration is (the default is ArUco's worst case, 3°/10 cm).
            Case("furnished, realistic, 1°/2.5 cm, accuracy stated", from_truth=True, stated=True),
            Case("bare room, realistic, 1°/2.5 cm, accuracy stated", scene="bare", from_truth=True, stated=True),
            Case("corridor (6 cameras), realistic, 1°/2.5 cm, accuracy stated", scene="corridor", from_truth=True, stated=True),
            # The synthetic walls run along the world axes, as the voxel and overlap grids do; a marker board laid
            # at an angle to the walls turns the world against them, as in most real rooms.
            *(Case(f"{label}, realistic, 1°/2.5 cm, marker world turned 30°", scene=scene, marker_yaw=30.0)
              for scene, label in (("furnished", "furnished"), ("bare", "bare room"), ("corridor", "corridor (6 cameras)"))),
        ]
    return cases


def real_cases() -> list[Case]:
    return [Case(f"real: {n}", real=n, recipe=True, from_truth=True, width=640, height=480) for n in ("sun3d_studyroom", "nyu_diningroom")]


def scaling_cases(quick: bool) -> list[Case]:
    counts = (2, 4, 8) if quick else (2, 4, 6, 8, 12)
    sizes = ((640, 360), (1280, 720)) if quick else ((672, 376), (1280, 720), (1920, 1080))
    cases = [Case(f"{n} cameras, HD720", cameras=n, frames=2, group="scaling") for n in counts]
    cases += [Case(f"4 cameras, {w}×{h}", width=w, height=h, frames=2, group="scaling") for w, h in sizes if (w, h) != (1280, 720)]
    return cases


def measured(cmd: list[str]) -> dict:
    line = subprocess.run([sys.executable, str(HERE / "measure.py"), "--", *cmd], capture_output=True, text=True, check=True).stdout
    return json.loads(line.strip().splitlines()[-1])


def errors_of(calibration: Path, truth: Path, depth: Path) -> dict:
    sensors = read_depth_file(depth).rig.sensors
    truth_cal = read_calibration(truth)
    est = read_calibration(calibration)
    truth_rig = Rig(sensors, truth_cal.world_from_sensor, truth_cal.reference)
    est_rig = Rig(sensors, est.world_from_sensor, truth_cal.reference)
    errs = camera_errors(est_rig, truth_rig)
    others = [e for n, e in errs.items() if n != truth_cal.reference] or list(errs.values())
    out = {
        "rotation_deg": max(e.rotation_deg for e in others),
        "translation_mm": max(e.translation_mm for e in others),
        "gravity_deg": max(e.gravity_deg for e in errs.values()),
        "height_mm": max(e.height_mm for e in errs.values()),
    }
    # Every camera's own levelling error, the reference's too: what prior_std_deg / height_prior_std_mm claim.
    out["levelling"] = {"tilt_deg": [round(e.gravity_deg, 5) for e in errs.values()],
                        "height_mm": [round(e.height_mm, 3) for e in errs.values()]}
    # The cameras the ICP stage tied to the reference (no icp_* flag): what registration did, apart from
    # the cameras it could not reach and left as the ground stage put them.
    entries = est.extra.get("sensor_entries", {})
    tied = [e for n, e in errs.items() if n != truth_cal.reference
            and not any(str(f).startswith("icp_") for f in entries.get(n, {}).get("flags", []))]
    if tied and len(tied) < len(others):
        out["tied"] = {"cameras": len(tied), "rotation_deg": max(e.rotation_deg for e in tied),
                       "translation_mm": max(e.translation_mm for e in tied)}
    ratios = uncertainty_ratios(est.extra["sensor_entries"], axis_errors(est_rig, truth_rig), truth_cal.reference)
    if ratios:
        out["error_over_std"] = ratios
    return out


def uncertainty_ratios(sensors: dict, errors: dict[str, np.ndarray], reference: str) -> dict[str, list[float]]:
    """Per axis (rx … tz), each camera's |error| over the std its calibration.json reports (cameras without one,
    and the reference, left out): about 68 % below 1 and 95 % below 2 if the reported uncertainty is honest."""
    out: dict[str, list[float]] = {a: [] for a in AXES}
    for name, error in errors.items():
        reported = sensors.get(name, {}).get("uncertainty")
        if name == reference or not reported:
            continue
        std = np.r_[reported["rotation_deg"], reported["translation_mm"]]
        for axis, e, s in zip(AXES, error, std):
            if s > 0:
                out[axis].append(round(float(abs(e) / s), 3))
    return {a: v for a, v in out.items() if v}


def own_times(calibration: Path) -> dict[str, float | None]:
    """The run's own compute time (``timing.compute_s``), its ground and ICP stages' times and the recipe's
    registration time, where the file records them (rigcal's has stages, the recipe's ``registration_s``)."""
    doc = json.loads(calibration.read_text())
    stage = {s.get("name"): s.get("seconds") for s in doc.get("stages", [])}
    timing = doc.get("timing", {})
    return {"compute_s": timing.get("compute_s"), "ground_s": stage.get("ground"), "icp_s": stage.get("icp"),
            "registration_s": timing.get("registration_s")}


def prepare(case: Case, workdir: Path, realdata: Path | None) -> dict[str, Path]:
    workdir.mkdir(parents=True, exist_ok=True)
    if case.real:
        import realdata as rd

        return rd.build(realdata, case.real, workdir)
    cmd = RIGCAL + ["synth", str(workdir), "--scene", case.scene, "--noise", case.noise, "--seed", str(case.seed),
                    "--frames", str(case.frames), "--width", str(case.width), "--height", str(case.height),
                    "--init-rotation", str(case.init_rotation), "--init-translation", str(case.init_translation)]
    if case.marker_yaw:
        cmd += ["--marker-yaw", str(case.marker_yaw)]
    if case.cameras:
        cmd += ["--cameras", str(case.cameras)]
    subprocess.run(cmd, check=True, capture_output=True)
    return {"depth": workdir / "scene.h5", "truth": workdir / "truth.json"}


REPEATS = 3  # timed runs of each program per case; the median is reported (the results are deterministic)


def timed(cmd: list[str], output: Path) -> dict:
    """``REPEATS`` whole-process runs of ``cmd`` writing ``output``: median wall and compute time, largest peak memory."""
    runs = []
    for _ in range(REPEATS):
        run = measured(cmd)
        if run["returncode"] != 0:
            return run
        runs.append({**run, **own_times(output)})

    def median(key: str) -> float | None:
        values = [r[key] for r in runs]
        return None if None in values else float(np.median(values))

    return {
        "returncode": 0,
        **{key: median(key) for key in ("wall_s", "compute_s", "ground_s", "icp_s", "registration_s")},
        "peak_mb": max(r["peak_mb"] for r in runs),
    }


def run_case(case: Case, workdir: Path, realdata: Path | None) -> None:
    files = prepare(case, workdir, realdata)
    base = RIGCAL + ["refine", str(files["depth"]), "--icp-method", case.method, "-q"]
    if case.stated:
        base += ["--initial-rotation", str(case.init_rotation), "--initial-translation", str(case.init_translation)]
    calibration = workdir / "rigcal" / "calibration.json"
    run = timed(base + ["-o", str(workdir / "rigcal")], calibration)
    if run["returncode"] != 0:
        case.results["rigcal"] = {"failed": run["stderr"].strip().splitlines()[-1:]}
        return
    case.results["rigcal"] = {**errors_of(calibration, files["truth"], files["depth"]), "wall_s": run["wall_s"],
                              "compute_s": run["compute_s"], "ground_s": run["ground_s"], "icp_s": run["icp_s"], "peak_mb": run["peak_mb"]}
    if case.from_truth:
        run = measured(base + ["-o", str(workdir / "from_truth"), "--init", str(files["truth"])])
        if run["returncode"] == 0:
            case.results["from_truth"] = errors_of(workdir / "from_truth" / "calibration.json", files["truth"], files["depth"])
    if case.real is None and (case.from_truth or case.init_rotation > 1.0):
        # The basin alone: started at the truth, the initial calibration still sets the prior (--start-from).
        run = measured(base + ["-o", str(workdir / "from_truth_held"), "--start-from", str(files["truth"])])
        if run["returncode"] == 0:
            case.results["from_truth_held"] = errors_of(workdir / "from_truth_held" / "calibration.json", files["truth"], files["depth"])
    if case.real:
        # How level are the data set's own poses? The ground stage started at them says.
        run = measured(RIGCAL + ["refine", str(files["depth"]), "--stage", "ground", "--init", str(files["truth"]), "-q", "-o", str(workdir / "truth_floor")])
        if run["returncode"] == 0:
            ground = json.loads((workdir / "truth_floor" / "calibration.json").read_text())["stages"][0]["cameras"]
            case.results["truth_floor_tilt_deg"] = max(c["correction"]["tilt_deg"] for c in ground.values() if "correction" in c)
    if case.recipe:
        out = workdir / "recipe.json"
        run = timed([sys.executable, str(HERE / "recipe_cli.py"), str(files["depth"]), str(out)], out)
        if run["returncode"] == 0:
            case.results["recipe"] = {**errors_of(out, files["truth"], files["depth"]), "wall_s": run["wall_s"],
                                      "compute_s": run["compute_s"], "registration_s": run["registration_s"], "peak_mb": run["peak_mb"]}
        else:
            case.results["recipe"] = {"failed": run["stderr"].strip().splitlines()[-1:]}


def machine(started_index: float | None = None, ended_index: float | None = None) -> str:
    """The machine's description, with the run's speed index at its start and end where the run recorded them."""
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    import open3d
    import pycolmap

    indexes = [f"{v:.2f} s at the {when}" for v, when in ((started_index, "start"), (ended_index, "end")) if v is not None]
    return (f"{cpu}, {os.cpu_count()} cores, {mem:.0f} GiB RAM, {platform.system()} {platform.release()}, "
            f"Python {platform.python_version()}, numpy {np.__version__}, open3d {open3d.__version__}, pycolmap {pycolmap.__version__}"
            + (f"; speed index {', '.join(indexes)}" if indexes else ""))


def speed_index() -> float:
    """Seconds for a fixed single-core Python workload (best of 3): the same VM type is not equally fast every day.

    Times from runs on different days compare only after dividing by it.
    """
    import time

    best = float("inf")
    for _ in range(3):
        began = time.perf_counter()
        sum(i * i for i in range(10**7))
        best = min(best, time.perf_counter() - began)
    return best


def _f(value, digits=3):
    return "–" if value is None else f"{value:.{digits}f}"


def _ratio(recipe: dict, rigcal: dict, key: str) -> str:
    """How many times longer the recipe took than rigcal by ``key`` (``wall_s`` or ``compute_s``)."""
    a, b = recipe.get(key), rigcal.get(key)
    return "–" if a is None or not b else f"{a / b:.1f}×"


def accuracy_svg(cases: list[Case], width: int = 760) -> str:
    """Worst relative translation error per case, rigcal vs the Open3D recipe (log scale, mm)."""
    rows = [c for c in cases if c.group == "accuracy" and "failed" not in c.results.get("rigcal", {"failed": 1})]
    bar_h, left, top = 16, 300, 30
    height = top + len(rows) * (2 * bar_h + 8) + 30
    x = lambda mm: left + (width - left - 20) * np.log10(max(mm, 0.1) / 0.1) / 5.0  # noqa: E731  0.1 mm … 10 m
    parts = [f"<svg xmlns='http://www.w3.org/2000/svg' width='{width}' height='{height}' font-family='sans-serif' font-size='11'>",
             f"<text x='{left}' y='14'>worst relative translation error (mm, log scale)</text>",
             f"<rect x='{width - 200}' y='4' width='10' height='10' fill='#1f77b4'/><text x='{width - 185}' y='13'>rigcal</text>",
             f"<rect x='{width - 130}' y='4' width='10' height='10' fill='#bbb'/><text x='{width - 115}' y='13'>Open3D recipe</text>"]
    for tick in (1, 10, 100, 1000):
        parts.append(f"<line x1='{x(tick):.1f}' y1='{top - 4}' x2='{x(tick):.1f}' y2='{height - 24}' stroke='#eee'/>"
                     f"<text x='{x(tick) - 8:.1f}' y='{height - 10}'>{tick}</text>")
    y = top
    for c in rows:
        parts.append(f"<text x='4' y='{y + bar_h + 4}'>{c.name}</text>")
        for key, colour in (("rigcal", "#1f77b4"), ("recipe", "#bbb")):
            r = c.results.get(key)
            if r and "translation_mm" in r:
                parts.append(f"<rect x='{left}' y='{y}' width='{x(r['translation_mm']) - left:.1f}' height='{bar_h - 2}' fill='{colour}'/>"
                             f"<text x='{x(r['translation_mm']) + 4:.1f}' y='{y + bar_h - 4}'>{r['translation_mm']:.1f}</text>")
            y += bar_h
        y += 8
    parts.append("</svg>")
    return "".join(parts)


def render_validation(rows: list[dict], vga: list[dict] | None = None, low: list[dict] | None = None) -> list[str]:
    if not rows:
        return []
    from validation import REFERENCE_SHIFT_M, honest

    knocked = [r for r in rows if r["recording"] == "knocked"]
    clean = [r for r in rows if not r["knocked"]]
    below = []

    def shifted(sweep: list[dict]) -> str:
        rs = [r for r in sweep if r["recording"] == "reference shifted"]
        wrong = [r for r in rs if any(m != r["knocked"] for m in r["moved"])]
        return (f"; reference shifted {REFERENCE_SHIFT_M * 100:.0f} cm sideways (not turned) named **{sum(r['correct'] for r in rs)} "
                f"of {len(rs)}**, another camera named instead **{len(wrong)} of {len(rs)}**") if rs else ""

    if vga:
        vk, vc = [r for r in vga if r["recording"] == "knocked"], [r for r in vga if not r["knocked"]]
        below = [f"- the same sweep at 672×378 (about the ZED's VGA mode, 672×376): knocked camera named correctly "
                 f"**{sum(r['correct'] for r in vk)} of {len(vk)}**, clean recordings passed **{sum(r['correct'] for r in vc)} of {len(vc)}**"
                 + "".join(f"; missed: {r['scene']} seed {r['seed']}, {r['knocked']}" for r in vk if not r["correct"]) + shifted(vga)]
    if low:
        unchecked = [r for r in low if not r["moved"] and r.get("unchecked")]
        wrong = [r for r in low if not honest(r)]
        below.append(f"- the same sweep at 320×180, below what a replay can resolve there (its windows wander more than a knock "
                     f"moves a camera): **{len(unchecked)} of {len(low)}** recordings say \"unchecked\" and name no camera; "
                     f"a verdict that names a camera that did not move, or says a knocked camera holds: **{len(wrong)} of {len(low)}**"
                     + "".join(f" ({r['scene']} seed {r['seed']} {r['recording']}: moved {', '.join(r['moved']) or '–'})" for r in wrong))
    lines = ["", "## Replay validation (`rigcal validate rec.mcap`)", "",
             "ROS 2 recordings of every scene kind (HD720, 6 frames), clean or with one camera knocked by 1° of yaw and",
             "2 cm half-way through (and at HD720 and 672×378 one with the reference shifted sideways instead), replayed",
             "in 2 windows against the true calibration (`bench/validation.py`).", "",
             f"- knocked camera named correctly: **{sum(r['correct'] for r in knocked)} of {len(knocked)}**",
             f"- clean recordings passed (no false alarm): **{sum(r['correct'] for r in clean)} of {len(clean)}**",
             *([f"- {shifted(rows)[2:]}"] if shifted(rows) else []),
             f"- time per replay: {min(r['seconds'] for r in rows):.0f}–{max(r['seconds'] for r in rows):.0f} s", *below, "",
             "| scene | seed | recording | knocked | reported moved | correct |", "|---|---|---|---|---|---|"]
    lines += [f"| {r['scene']} | {r['seed']} | {r['recording']} | {r['knocked'] or '–'} | {', '.join(r['moved']) or '–'} | {'yes' if r['correct'] else '**no**'} |" for r in rows]
    return lines


def render_long_replay(long: dict | None) -> list[str]:
    if not long:
        return []
    lines = ["", f"How a replay's cost grows with its windows: one clean recording of {long['cameras']} HD720 cameras, {long['frames']} frames",
             f"({long['duration_s']:.1f} s, {long['size_gb']:.2f} GB, zstd), whole processes (`bench/validation.py --long-frames`). A window",
             "reads only the chunks logged in it (and what it needs of the rest: the index counts the others), so",
             "what each window adds is mostly its own refine.", "",
             "| command | time (s) | peak MB | verdict |", "|---|---|---|---|"]
    lines += [f"| `rigcal {r['command']}` | {r['wall_s']:.1f} | {r['peak_mb']:.0f} | {r['verdict']} |" for r in long["runs"]]
    return lines


def render(cases: list[Case], quick: bool, validation: list[dict] | None = None, started_index: float | None = None,
           reran: list[str] | None = None, ended_index: float | None = None, long_replay: dict | None = None,
           validation_vga: list[dict] | None = None, validation_low: list[dict] | None = None,
           reran_at: dict[str, str] | None = None) -> str:
    import datetime

    lines = [
        "# Benchmarks",
        "",
        f"Measured by `make bench` ({'quick' if quick else 'full'} run) on {datetime.date.today().isoformat()}.",
        "",
        f"**Machine:** {machine(started_index, ended_index)}.",
        "",
        *([f"Run again after the full run (`bench/run.py --from-results … --rerun …`): {_reran_text(reran, reran_at or {})}.", ""]
          if reran else []),
        "The *speed index* is the best of 3 runs of a fixed single-core Python loop on the machine that day: the",
        "same virtual machine type is not equally fast every day, so times from different runs compare only relative to it.",
        "",
        f"Every *time* is the median of {REPEATS} runs of the wall time of a whole process (`rigcal refine … --stage icp` from the command line, or the",
        "recipe script), interpreter start, imports, file reading and writing the outputs included; memory is that",
        "process's peak resident set. *Compute* is each program's own timer from reading the input to the result",
        "(`timing.compute_s` in the calibration it writes): reading, the ground stage and the registration with its",
        "pose graph, without interpreter start, imports or writing. *Speed ratio* is recipe ÷ rigcal of the whole",
        "process, *speed ratio (compute)* of the compute times.",
        "Errors are the worst camera: rotation and translation relative to the reference camera, gravity (tilt of the",
        "camera's up vector) and height against the truth. *From truth* is rigcal started at the true poses (the floor",
        "of what the data allows), given them as its initial calibration (`--init`), so the pose graph's prior on what",
        "the edges see little of sits at the truth too; *from truth, same prior* starts the registration at the true",
        "poses with the prior left at the initial calibration (`--start-from`): the same cost from another start, which",
        "is what the basin rows ask. The *Open3D recipe* is the multiway-registration tutorial applied to the same",
        "near-floor band after rigcal's ground stage (`bench/o3d_recipe.py`).",
        "",
        "**Reading the numbers.** The synthetic scenes carry a ZED-like stereo noise model whose smooth, static",
        "disparity bias (0.03–0.05 px at HD720, different per camera) bends every camera's view of the room a",
        "little; pooling frames cannot remove it, and no rigid registration can either. It is the larger part of",
        "what limits the realistic-noise rows (the *without the static bias* row shows the rest, the *only the",
        "bending part* rows what the bias's affine part costs, which turns and shifts each plane a camera sees):",
        "compare each with its *from truth* column (rigcal started at the exact poses), which is the error the data",
        "itself allows.",
        "The noise-free rows show the method without either limit.",
        "",
        "## Accuracy and speed against the Open3D recipe",
        "",
        "![worst translation error per case, rigcal and the Open3D recipe](bench_accuracy.svg)",
        "",
        "| case | rigcal rot (°) | trans (mm) | gravity (°) | height (mm) | time (s) | compute (s) | peak MB | from truth rot / trans | from truth, same prior | recipe rot / trans | recipe time (s) | recipe compute (s) | error ratio (trans) | speed ratio | speed ratio (compute) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in cases:
        if c.group != "accuracy":
            continue
        r, t, o = c.results.get("rigcal", {}), c.results.get("from_truth"), c.results.get("recipe")
        if "failed" in r:
            lines.append(f"| {c.name} | failed: {' '.join(r['failed'])} |" + " |" * 14)  # 16 columns
            continue
        truth_cell = f"{_f(t['rotation_deg'])} / {_f(t['translation_mm'], 1)}" if t else "–"
        held = c.results.get("from_truth_held")
        held_cell = f"{_f(held['rotation_deg'])} / {_f(held['translation_mm'], 1)}" if held else "–"
        if o and "failed" not in o:
            recipe_cell = f"{_f(o['rotation_deg'])} / {_f(o['translation_mm'], 1)}"
            ratio = f"{o['translation_mm'] / max(r['translation_mm'], 1e-3):.0f}×"
            speed, speed_compute = _ratio(o, r, "wall_s"), _ratio(o, r, "compute_s")
            recipe_time, recipe_compute = _f(o["wall_s"], 1), _f(o.get("compute_s"), 2)
        else:
            recipe_cell = "failed" if o else "–"
            ratio = speed = speed_compute = recipe_time = recipe_compute = "–"
        lines.append(
            f"| {c.name} | {_f(r['rotation_deg'])} | {_f(r['translation_mm'], 1)} | {_f(r['gravity_deg'])} | {_f(r['height_mm'], 1)} | "
            f"{_f(r['wall_s'], 1)} | {_f(r.get('compute_s'), 2)} | {_f(r['peak_mb'], 0)} | {truth_cell} | {held_cell} | {recipe_cell} | "
            f"{recipe_time} | {recipe_compute} | {ratio} | {speed} | {speed_compute} |"
        )
    real = [c for c in cases if c.real and "truth_floor_tilt_deg" in c.results]
    if real:
        lines += ["", "## How good are the real data sets' own poses?", "",
                  "The real frames' poses are the data sets' own estimates. Transformed by them, each camera's floor should be",
                  "level; the largest tilt of a camera's floor in the data set's (levelled) world is:", ""]
        lines += [f"- {c.name}: {c.results['truth_floor_tilt_deg']:.2f}°" for c in real]
        lines += ["", "A calibration that levels every camera on its floor therefore differs from those poses by up to that",
                  "much in relative rotation, whichever is right; errors against them are capped from below by it. Three",
                  "independent measurements side with the depth, not with the poses: full-frame point-to-plane ICP on everything",
                  "nearer than 4 m (walls, furniture), started at the data sets' poses, turns the cameras by the same tilts as",
                  "their floors (SUN3D f0→f2 0.68° against 0.59°; NYU f1→f4 about 2.6° against 2.28°), and so do rigcal's band",
                  "edges; the disagreement grows along each sequence (NYU f1–f2 0.58°, f1–f3 1.84°, f1–f4 2.28°), as drift in the",
                  "data sets' reconstructions would. The *from truth* column (rigcal started at the data sets' poses) is",
                  "therefore about the best any calibration that agrees with the depth can show against them."]
    lines += ["", "## Scaling (4 cameras unless stated; 2 raw frames each)", "", "| case | time (s) | compute (s) | ground stage (s) | peak MB | rot (°) | trans (mm) |", "|---|---|---|---|---|---|---|"]
    for c in cases:
        if c.group == "scaling":
            r = c.results.get("rigcal", {})
            if "failed" in r:
                lines.append(f"| {c.name} | failed | | | | | |")
            else:
                lines.append(f"| {c.name} | {_f(r['wall_s'], 1)} | {_f(r.get('compute_s'), 2)} | {_f(r.get('ground_s'), 2)} | {_f(r['peak_mb'], 0)} | "
                             f"{_f(r['rotation_deg'])} | {_f(r['translation_mm'], 1)} |")
    lines += render_validation(validation or [], validation_vga, validation_low)
    lines += render_long_replay(long_replay)
    lines += render_uncertainty(cases)
    lines += render_targets(cases)
    return "\n".join(lines) + "\n"


def render_uncertainty(cases: list[Case]) -> list[str]:
    """How often each axis's error is within 1, 2 and 3 times the std calibration.json reports, over the synthetic
    cases (the real frames' poses are themselves off by more than rigcal's uncertainty)."""
    synthetic = [c for c in cases if c.real is None and "error_over_std" in c.results.get("rigcal", {})]
    if not synthetic:
        return []
    lines = ["", "## Do the reported uncertainties cover the errors?", "",
             "Each camera's |error| against the truth over the std its `calibration.json` reports for that axis (world axes,",
             f"relative to the reference), over every camera of the {len(synthetic)} synthetic cases above. An honest Gaussian",
             "uncertainty has 68 % / 95 % / 99.7 % of them within 1 / 2 / 3 and a median of 0.67.", "",
             "| axis | cameras | within 1 | within 2 | within 3 | median | largest |", "|---|---|---|---|---|---|---|"]
    for axis in AXES:
        r = np.array([v for c in synthetic for v in c.results["rigcal"]["error_over_std"].get(axis, [])])
        if len(r):
            lines.append(f"| {axis} | {len(r)} | {np.mean(r <= 1):.0%} | {np.mean(r <= 2):.0%} | {np.mean(r <= 3):.0%} | "
                         f"{np.median(r):.2f} | {r.max():.1f} |")
    return lines + render_levelling(synthetic)


def render_levelling(synthetic: list[Case]) -> list[str]:
    """The levelling accuracy rx, rz and ty count for both cameras, against the levelling errors the cases had."""
    from rigcal_icp.config import GraphConfig

    graph = GraphConfig()
    lines = ["", "rx, rz and ty count both cameras' levelling error, at the ground stage's claimed accuracy",
             f"(`prior_std_deg` {graph.prior_std_deg}°, `height_prior_std_mm` {graph.height_prior_std_mm} mm): the edges compare the floors",
             "the cameras were levelled on, so they cannot see it. The levelling errors every camera (the reference too) had:", "",
             "| noise | cameras | tilt rms per axis | height rms |", "|---|---|---|---|"]
    for noise in dict.fromkeys(c.noise for c in synthetic):
        # (the figures are of the final calibration, and a scene refined again, from another initial error, with GICP
        # or with the accuracy stated, differs from its first run by a little: each scene counts once, its first
        # default-settings row)
        first: dict[tuple, dict] = {}
        for c in synthetic:
            if c.noise == noise and c.method == "point_to_plane" and not c.stated and "levelling" in c.results["rigcal"]:
                first.setdefault((c.scene, c.seed, c.cameras, c.width, c.height, c.frames), c.results["rigcal"]["levelling"])
        runs = list(first.values())
        tilt = np.array([v for r in runs for v in r["tilt_deg"]])
        height = np.array([v for r in runs for v in r["height_mm"]])
        if len(tilt):  # a tilt's two axes share its square
            lines.append(f"| {noise} | {len(tilt)} | {np.sqrt(np.mean(tilt**2) / 2):.3f}° | {np.sqrt(np.mean(height**2)):.2f} mm |")
    return lines


def _find(cases: list[Case], **attrs) -> Case | None:
    """The accuracy case with these attributes that ran (None if it did not); at the default accuracy unless told."""
    attrs.setdefault("stated", False)
    attrs.setdefault("marker_yaw", 0.0)
    for c in cases:
        if c.group == "accuracy" and all(getattr(c, k) == v for k, v in attrs.items()) and "translation_mm" in c.results.get("rigcal", {}):
            return c
    return None


def render_targets(cases: list[Case]) -> list[str]:
    """Issue #4's targets, each against the rows above that measure it: met or not, with the numbers."""
    rows: list[tuple[str, str, bool]] = []

    def add(target: str, measured: str, met: bool) -> None:
        rows.append((target, measured, met))

    def err(c: Case, key: str = "rigcal") -> tuple[float, float]:
        return c.results[key]["rotation_deg"], c.results[key]["translation_mm"]

    near_misses: list[tuple[str, float]] = []  # basin rows missed by a few millimetres / hundredths of a degree
    basins: list[tuple[str, float, float]] = []  # (row, ratio to the start at the truth, ... under the same prior)

    def basin(label: str, case: Case, truth: dict) -> None:
        rr, tt = err(case)
        ratio = max(rr / truth["rotation_deg"], tt / truth["translation_mm"])
        if 1.2 < ratio < 2.0:
            near_misses.append((label.rstrip(": ").replace(": ", " "), ratio))
        add(f"{label} within 1.2× of starting at the truth",
            f"{rr:.3f}° / {tt:.1f} mm against {truth['rotation_deg']:.3f}° / {truth['translation_mm']:.1f} mm: {ratio:.2f}×", ratio <= 1.2)
        if held := case.results.get("from_truth_held"):
            same = max(rr / held["rotation_deg"], tt / held["translation_mm"])
            basins.append((label.rstrip(": ").replace(": ", " "), ratio, same))
            add(f"{label} within 1.2× of starting at the truth, same prior",
                f"against {held['rotation_deg']:.3f}° / {held['translation_mm']:.1f} mm: {same:.2f}×", same <= 1.2)

    free = [c for c in cases if c.group == "accuracy" and c.noise == "none" and "rigcal" in c.results and "failed" not in c.results["rigcal"]]
    if free:
        rot = max(c.results["rigcal"]["rotation_deg"] for c in free)
        trans = max(c.results["rigcal"]["translation_mm"] for c in free)
        grav = max(c.results["rigcal"]["gravity_deg"] for c in free)
        height = max(c.results["rigcal"]["height_mm"] for c in free)
        add("noise-free: 0.005° / 1 mm relative, 0.005° gravity, 0.5 mm height", f"{rot:.4f}° / {trans:.2f} mm, {grav:.4f}°, {height:.2f} mm",
            rot <= 0.005 and trans <= 1.0 and grav <= 0.005 and height <= 0.5)

    def realistic(label: str, r: dict) -> None:
        add(f"{label}: 0.05° / 6 mm relative, 0.05° gravity, 3 mm height",
            f"{r['rotation_deg']:.3f}° / {r['translation_mm']:.1f} mm, {r['gravity_deg']:.3f}°, {r['height_mm']:.1f} mm",
            r["rotation_deg"] <= 0.05 and r["translation_mm"] <= 6 and r["gravity_deg"] <= 0.05 and r["height_mm"] <= 3)

    for scene in ("furnished", "bare", "corridor"):
        one = _find(cases, scene=scene, noise="realistic", init_rotation=1.0, method="point_to_plane", seed=1)
        three = _find(cases, scene=scene, noise="realistic", init_rotation=3.0, method="point_to_plane", seed=1)
        turned = _find(cases, scene=scene, noise="realistic", init_rotation=1.0, method="point_to_plane", seed=1, marker_yaw=30.0)
        if one:
            r = one.results["rigcal"]
            realistic(f"{scene}, realistic", r)
            if turned:
                realistic(f"{scene}, realistic, marker world turned 30°", turned.results["rigcal"])
            truth = one.results.get("from_truth")
            for label, case in (("1°/2.5 cm", one), ("3°/10 cm", three)):
                if truth and case:  # same data: the scene's noise does not depend on the initial error
                    basin(f"{scene}: from {label}", case, truth)
            recipe = one.results.get("recipe")
            if recipe and "failed" not in recipe:
                ratio = recipe["translation_mm"] / max(r["translation_mm"], 1e-3)
                add(f"{scene}: at least 3× lower error than the Open3D recipe", f"{ratio:.1f}× (translation)", ratio >= 3)
            if target := _gicp_target(cases, scene):
                add(*target)
    for c in cases:  # the same scene kind drawn again: the basin must not depend on the draw
        truth = c.results.get("from_truth")
        if c.group == "accuracy" and c.seed != 1 and truth and "translation_mm" in c.results.get("rigcal", {}):
            basin(f"{c.name}:", c, truth)
    for c in cases:
        if c.real and "translation_mm" in c.results.get("rigcal", {}):
            rr, tt = err(c)
            tied = c.results["rigcal"].get("tied")
            also = (f" (the {tied['cameras']} cameras the edges tie to the reference: {tied['rotation_deg']:.2f}° / "
                    f"{tied['translation_mm']:.1f} mm)") if tied else ""
            add(f"{c.name}: within 1° / 40 mm of the data set's poses", f"{rr:.2f}° / {tt:.1f} mm{also}", rr <= 1.0 and tt <= 40)
    four = [c for c in cases if c.group == "accuracy" and c.scene != "corridor" and c.real is None and "wall_s" in c.results.get("rigcal", {})]
    if four:
        add("4 HD720 cameras: whole process within 5 s", f"{max(c.results['rigcal']['wall_s'] for c in four):.1f} s at most",
            max(c.results["rigcal"]["wall_s"] for c in four) <= 5.0)
        add("peak memory under 2 GB", f"{max(c.results['rigcal']['peak_mb'] for c in four):.0f} MB at most", max(c.results["rigcal"]["peak_mb"] for c in four) < 2048)
    with_recipe = [c for c in four if c.results.get("recipe", {}).get("wall_s")]
    for key, label in (("wall_s", "whole process"), ("compute_s", "compute")):
        ratios = [c.results["recipe"][key] / c.results["rigcal"][key] for c in with_recipe if c.results["recipe"].get(key) and c.results["rigcal"].get(key)]
        if ratios:
            add(f"at least 8× faster than the Open3D recipe ({label})", f"{min(ratios):.1f}–{max(ratios):.1f}×", min(ratios) >= 8)
    if not rows:
        return []
    lines = ["", "## Issue #4's targets against these measurements", "", "| target | measured | met |", "|---|---|---|"]
    lines += [f"| {t} | {m} | {'yes' if ok else '**no**'} |" for t, m, ok in rows]
    lines += _gicp_method(cases)
    unbiased = _find(cases, scene="furnished", noise="unbiased", init_rotation=1.0)
    without_bias = []
    realistic = _find(cases, scene="furnished", noise="realistic", init_rotation=1.0, method="point_to_plane", seed=1)
    if unbiased and realistic:
        r, full = unbiased.results["rigcal"], realistic.results["rigcal"]
        share = 1.0 - r["translation_mm"] / full["translation_mm"]
        without_bias = [f"  The same furnished scene with the same noise but no static bias gives {r['rotation_deg']:.3f}° /",
                        f"  {r['translation_mm']:.1f} mm, gravity {r['gravity_deg']:.3f}°, height {r['height_mm']:.1f} mm (the *realistic without the static",
                        f"  bias* row): the bias accounts for the gravity and height errors and {share:.0%} of the relative translation",
                        "  error; the rest comes from the other parts of the noise model."]
    bent = []
    for scene, label in (("furnished", "furnished"), ("bare", "bare-room")):
        case = _find(cases, scene=scene, noise="bending", init_rotation=1.0)
        full = _find(cases, scene=scene, noise="realistic", init_rotation=1.0, method="point_to_plane", seed=1)
        if case and full:
            b, f = case.results["rigcal"], full.results["rigcal"]
            bent.append(f"the {label} scene gives {b['rotation_deg']:.3f}° / {b['translation_mm']:.1f} mm, gravity {b['gravity_deg']:.3f}°, height "
                        f"{b['height_mm']:.1f} mm (against {f['rotation_deg']:.3f}° / {f['translation_mm']:.1f} mm, {f['gravity_deg']:.3f}°, "
                        f"{f['height_mm']:.1f} mm)")
    if bent:
        without_bias += [
            "  With only the part of the same bias fields that bends planes (the *only the bending part* rows: each field's",
            "  affine part a + b·u + c·v, fitted over the image, removed), " + " and ".join(bent) + ".",
            "  Most of the translation, gravity and height errors therefore come from the affine part. An affine disparity",
            "  bias maps every plane to a plane, turned and shifted by amounts that grow with its distance, so a camera's",
            "  view of the floor, or of one wall, cannot tell it from a pose change; only the angles between surfaces at",
            "  different distances can. rigcal does not estimate this bias (three more unknowns per camera); these rows",
            "  show what estimating it exactly would give."]
    drawn = [c for c in cases if c.group == "accuracy" and c.noise == "realistic" and c.init_rotation == 1.0 and c.real is None and not c.stated
             and c.scene in ("furnished", "bare") and c.method == "point_to_plane" and "translation_mm" in c.results.get("rigcal", {})
             and c.results.get("from_truth")]
    if len(drawn) > 2:
        ours = [c.results["rigcal"] for c in drawn]
        truths = [c.results["from_truth"] for c in drawn]
        without_bias += [
            f"  Each seed draws other bias fields: over {len(drawn)} furnished and bare-room draws rigcal lands at",
            f"  {min(r['rotation_deg'] for r in ours):.3f}–{max(r['rotation_deg'] for r in ours):.3f}° / "
            f"{min(r['translation_mm'] for r in ours):.1f}–{max(r['translation_mm'] for r in ours):.1f} mm, and started at the truth at "
            f"{min(r['rotation_deg'] for r in truths):.3f}–{max(r['rotation_deg'] for r in truths):.3f}° / "
            f"{min(r['translation_mm'] for r in truths):.1f}–{max(r['translation_mm'] for r in truths):.1f} mm."]
    nyu = next((c for c in cases if c.real == "nyu_diningroom" and "translation_mm" in c.results.get("rigcal", {})), None)
    by_name = {c.name: c for c in cases}
    stated = []
    for c in cases:
        plain = by_name.get(c.name.replace(", accuracy stated", ""))  # the same scene, the default accuracy
        if c.stated and plain and "translation_mm" in c.results.get("rigcal", {}) and "translation_mm" in plain.results.get("rigcal", {}):
            stated.append(f"{plain.name}: {plain.results['rigcal']['rotation_deg']:.3f}° / {plain.results['rigcal']['translation_mm']:.1f} mm → "
                          f"{c.results['rigcal']['rotation_deg']:.3f}° / {c.results['rigcal']['translation_mm']:.1f} mm")
    told = ["- **Telling rigcal how good the initial calibration is** (the *accuracy stated* rows pass",
            "  `--initial-rotation 1 --initial-translation 0.025` for the 1°/2.5 cm scenes instead of the default, ArUco's",
            "  worst case of 3° / 0.10 m): the pose graph's prior on every camera's yaw and horizontal position is then",
            "  as tight as the calibration really is, which matters where the edges see little. "
            + "; ".join(stated) + "."] if stated else []
    nyu_now = f", {nyu.results['rigcal']['rotation_deg']:.1f}° / {nyu.results['rigcal']['translation_mm']:.0f} mm now" if nyu else ""
    lines += ["", "What limits the targets that are not met:", "",
              "- **Realistic-noise accuracy (0.05° / 6 mm, gravity 0.05°)**: the synthetic stereo model's static disparity",
              "  bias, which no rigid registration removes; rigcal started at the exact poses lands at the same level (the",
              "  *from truth* column), and the noise-free rows show the method itself reaching"
              f" {max(c.results['rigcal']['rotation_deg'] for c in free):.3f}° / {max(c.results['rigcal']['translation_mm'] for c in free):.1f} mm."
              if free else "  *from truth* column).",
              *without_bias,
              *([f"- **Basin (1.2×) on {', '.join(f'{label} ({ratio:.2f}×)' for label, ratio in near_misses)}**: started at the"]
                if near_misses else ["- **Basin (1.2×)**: started at the"]),
              "  truth and from the initial guess, the result differs by a few millimetres or hundredths of a degree, in",
              "  either direction from one scene to the next, so a row near 1.2× can pass in one run and fail in the next.",
              "  Where the cameras are decides which world voxels their band points fall into: shifting the voxel grid by",
              "  up to 2.7 cm moved the white-noise-only furnished result between 1.3 and 2.9 mm, and a 1e-13 change of the",
              "  ground stage's floor planes moved the furnished GICP row from 15.0 to 17.6 mm (a near tie between two",
              "  fine-stage starts flipped, and the second round's bands fell into other voxels). Started at the truth,",
              "  the pose graph's initial-calibration prior sits at the truth too, which helps where the edges see little:",
              "  the corridor from 1°/2.5 cm started at the truth went from 58.6 to 38.1 mm when that prior came in",
              "  (b7ce880), from the initial guess from 42.9 to 45.8 mm. Voxel grids fixed to each camera instead of the",
              "  world (tried after b7ce880, not kept) make the two starts sample the same band points: the furnished and",
              "  bare-room ratios all came within 0.99–1.04× (bare from 1°/2.5 cm 1.27× → 1.00×), but the corridor got",
              "  worse from both starts (1°/2.5 cm 45.8 → 59.9 mm, 3°/10 cm 37.5 → 54.4 mm, seed 4 from 1°/2.5 cm",
              "  24.6 → 35.3 mm) and furnished from 1°/2.5 cm went 0.102° → 0.149°: which points are sampled moves",
              "  these results by as much as where the registration starts. Since 2eca1aa the last round registers on",
              "  two world grids half a voxel apart and keeps each camera's mean pose (`grid_samples`, the spread is",
              "  reported per camera): over 11 of these scenes the worst ratio of the two starts (same prior) went from",
              "  1.95× to 1.43× (bare seed 1 1.22× → 1.02×, corridor seed 1 1.33× → 0.96×), the errors unchanged on",
              "  average (the sum of the worst translations 315.6 → 312.9 mm). Since 3851646 only the grids whose pose",
              "  graphs used the same edges are averaged: the corridor's two grids disagree on one (seed 1, 1.14×), and",
              "  so did NYU's.",
              "- **Levelling by the minimal rotation (532c4ec)**: the ground stage no longer turns a camera about the",
              "  vertical to keep its optical axis's heading (a turn 2.7× the tilt at 70° pitch: a camera over a 5.7°",
              "  ramp was turned 16.5° and left so). Its cameras start 40 % closer to the truth in yaw relative to the",
              "  reference (rms 0.28–1.01° against 0.59–1.65° over 8 furnished and corridor draws), yet the ICP results",
              "  came out 0.00–0.03° worse in rotation on 14 of 20 realistic draws (furnished, bare, corridor from",
              "  1°/2.5 cm and 3°/10 cm, white noise alone; measured back to back, not understood), and the corridor",
              "  from 3°/10 cm, seed 2, lost its cam1–cam2 edge at fitness 0.148 against the limit 0.15 (0.172 in round",
              "  1, 0.198 on the other grid), which left cam2–cam5 untied along the corridor (warned: 119 mm against",
              "  13 mm before). Since e145b50 a later round rejects a pair the round before accepted for its overlap only",
              "  below 0.85 of the limits: 59.4 mm, where starting at the truth with the same prior lands (60.1 mm).",
              "  The noise-free rows from 3°/10 cm, seeds 2 and 3, are new: the noise-free target is not met on every",
              "  draw from there (with the heading kept too: 0.0022–0.0090° over seeds 0–3).",
              "- **Corridor basin (1.2×)**: the cameras near the reference share only the floor and one box face, so the",
              "  along-corridor offset is barely observed, and cameras on opposite sides see opposite walls, so the offset",
              "  across the corridor between the two sides can be unobserved altogether (seeds 2 and 4) and the far side's",
              "  yaw is known to only about 0.5° (seed 3). rigcal warns which directions of which camera the edges do not",
              "  tie to the reference; there the pose graph leans on the initial calibration of all the cameras (each",
              "  camera's yaw and horizontal position have the prior `coarse.initial_rotation_deg` /",
              "  `initial_translation_m`, the reference's too). Started at the truth, that prior sits at the truth as",
              "  well, so those directions start and stay right; from 3°/10 cm they keep about the cameras' own initial",
              "  error (at b7ce880: seed 2 118 mm along the corridor against a reported std of 87 mm, seed 3 the far",
              "  side's yaw 0.56° off against 0.47°). Holding the reference's initial pose alone instead, as before",
              "  b7ce880, carried its 3° out to 0.17 and 0.67 m at the far end of the 12 m corridor (seeds 2 and 4).",
              *_same_prior(basins),
              *told,
              "- **Real frames (1° / 40 mm)**: the data sets' own poses disagree with their depth by 1.1° / 2.1° (see",
              "  above); SUN3D's frames 116 and 422 overlap the first three too little (fitness below 0.15) to be tied to",
              "  the reference, and are reported and left as the ground stage put them. NYU's result depends on which",
              "  pairs are rejected for moving implausibly far (its edges move by 1–7°), which small changes flip: 2.4° /",
              "  119 mm before the bands pooled every pixel of its 2×2 blocks, 2.4–2.5° / 101–123 mm with the voxel",
              f"  size nudged by ±1 mm{nyu_now}. NYU's error is the other frames against f1, the reference: full-frame",
              "  point-to-plane ICP on all depth nearer than 4 m, started at the data set's poses, moves f3, f4 and f5",
              "  against f2 by 0.5–1.1° / 14–22 mm, but f2–f5 against f1 by 1.5–4.2° / 22–139 mm (to 8 m:",
              "  2.1–3.4° / 106–323 mm), the same direction as rigcal's edges: the data set's pose of f1 is the one its",
              "  depth disagrees with.",
              "- **8× faster than the recipe**: the recipe here shares rigcal's own reading, ground stage and band",
              "  extraction, and a whole process spends 0.5–1 s outside the computation (interpreter, imports, the",
              "  report); rigcal's own computation is two registration rounds (the second measures every pair again",
              "  where the first pose graph put it, on two voxel grids), which buys the basin rows above.",
              *_speed_budget(cases),
              "- **Times** depend on how fast the machine is that day (the speed index in the Machine line): compare runs",
              "  only relative to it, and even then only roughly. The 5 s target was met at 5ac62c6 (speed index 0.71, the",
              "  whole process at 3.6 s at most), not at b7ce880 (1.32, up to 6.4 s) and not at e868ed0 (0.69–0.78, up to",
              "  5.4 s, the bare room from 3°/10 cm): that day the recipe too took 16.7 s on the bare room against 10.1 s at",
              "  5ac62c6, and 5a57a80's code timed back to back with e868ed0's took the same (2.57–2.92 s against 2.57–2.69 s",
              "  of compute on the furnished room), so the machine was slower than its index says, not the code. Nor at",
              "  fd2fc04 (1.24–1.32, up to 6.8 s): the machine was 1.7× slower by the index, the recipe took 21.3 s on the bare",
              "  room, and every accuracy figure is the same as at e868ed0. At f449dbf (0.50–0.52) it was met again, 3.0 s at",
              "  most, with the same accuracy figures, and at 1f92319 (0.50), 3.2 s at most: on this VM type the 5 s target",
              "  holds on a fast day, not on a slow one.",
              *_gicp_note(cases)]
    return lines


def _same_prior(basins: list[tuple[str, float, float]]) -> list[str]:
    """The basin rows judged both ways: against the start at the truth, and against it under the same prior."""
    if not basins:
        return []
    both = [label for label, old, same in basins if old > 1.2 and same > 1.2]
    only_same = [label for label, old, same in basins if old <= 1.2 < same]
    return ["- **The basin alone** (*from truth, same prior*: started at the truth with `--start-from`, the prior left",
            "  at the initial calibration, so both runs minimise the same cost and only the start differs): "
            f"{sum(same <= 1.2 for _, _, same in basins)} of {len(basins)} rows",
            f"  within 1.2×, against {sum(old <= 1.2 for _, old, _ in basins)} of {len(basins)} when the prior sits at the truth too "
            f"({'; '.join(f'{label} {old:.2f}× → {same:.2f}×' for label, old, same in basins)}).",
            *([f"  Missed both ways: {', '.join(both)}."] if both else []),
            *([f"  Missed only under the same prior: {', '.join(only_same)} (there, starting at the truth with the prior at the truth",
               "  did worse than with the prior at the initial calibration: which points are sampled, above)."] if only_same else [])]


def _gicp_draws(cases: list[Case], scene: str) -> list[tuple[Case, Case]]:
    """(point-to-plane, GICP) on each draw of ``GICP_SEEDS`` where both ran and point-to-plane has an error to divide by."""
    out = []
    for seed in GICP_SEEDS:
        p = _find(cases, scene=scene, noise="realistic", init_rotation=1.0, method="point_to_plane", seed=seed)
        g = _find(cases, scene=scene, noise="realistic", init_rotation=1.0, method="gicp", seed=seed)
        if p and g and p.results["rigcal"]["rotation_deg"] > 0 and p.results["rigcal"]["translation_mm"] > 0:
            out.append((p, g))
    return out


def _gicp_failed(cases: list[Case], scene: str) -> list[int]:
    """The draws on which the GICP case was run and gave no result (a miss, not a draw to leave out)."""
    return [c.seed for c in cases if c.group == "accuracy" and c.scene == scene and c.method == "gicp" and c.noise == "realistic"
            and c.init_rotation == 1.0 and not c.stated and c.results and "translation_mm" not in c.results.get("rigcal", {})]


def _gicp_ratio(p2p: Case, gicp: Case) -> tuple[float, float]:
    """GICP's worst-camera error over point-to-plane's on one draw: (rotation, translation)."""
    a, b = p2p.results["rigcal"], gicp.results["rigcal"]
    return b["rotation_deg"] / a["rotation_deg"], b["translation_mm"] / a["translation_mm"]


def _gicp_target(cases: list[Case], scene: str) -> tuple[str, str, bool] | None:
    """GICP within 1.5× of point-to-plane: each draw's ratio, averaged over the draws of ``GICP_SEEDS`` that ran.

    One draw's ratio is mostly that draw's noise: at 1f92319 the same code gave the corridor 1.71×, 0.96× and
    1.01× by rotation on seeds 1, 2 and 3, the furnished room 0.88×, 1.61× and 1.05× (measured beside the bench).
    """
    draws, failed = _gicp_draws(cases, scene), _gicp_failed(cases, scene)
    target = f"{scene}: GICP within 1.5× of point-to-plane"
    if failed:
        return target, f"GICP gave no result on seed(s) {', '.join(map(str, failed))}", False
    if not draws:
        return None
    ratios = np.array([_gicp_ratio(p, g) for p, g in draws])
    rot, trans = ratios.mean(axis=0)
    first_p, first_g = draws[0]
    a, b = first_p.results["rigcal"], first_g.results["rigcal"]
    first = (f"seed {first_p.seed}: {b['rotation_deg']:.3f}° / {b['translation_mm']:.1f} mm against "
             f"{a['rotation_deg']:.3f}° / {a['translation_mm']:.1f} mm")
    if len(draws) == 1:
        measured = f"{first}: {max(rot, trans):.2f}×"
    else:
        per_draw = ", ".join(f"{r.max():.2f}×" for r in ratios)
        measured = (f"mean over seeds {', '.join(str(p.seed) for p, _ in draws)}: {rot:.2f}× rotation, {trans:.2f}× "
                    f"translation (each draw, the worse of the two: {per_draw}; {first})")
    return target, measured, max(rot, trans) <= 1.5


def _gicp_method(cases: list[Case]) -> list[str]:
    """How GICP is compared with point-to-plane, where more than one draw of a scene ran."""
    draws = [d for scene in ("furnished", "bare", "corridor") if (d := _gicp_draws(cases, scene))]
    if not draws or max(len(d) for d in draws) < 2:
        return []
    each = [max(_gicp_ratio(p, g)) for d in draws for p, g in d]
    counts = "–".join(str(n) for n in sorted({len(d) for d in draws}))
    return ["", f"GICP is judged against point-to-plane on the mean of each draw's ratio, over {counts} draws of each scene kind:",
            f"one draw's ratio is mostly that draw's noise (here each draw's worse ratio runs from {min(each):.2f}× to {max(each):.2f}×)."]


def _gicp_note(cases: list[Case]) -> list[str]:
    """The scenes where GICP misses 1.5× of point-to-plane, with the figures."""
    out = []
    for scene in ("furnished", "bare", "corridor"):
        target = _gicp_target(cases, scene)
        if target and not target[2]:
            out.append(f"- **GICP within 1.5× of point-to-plane ({scene})**: {target[1]}.")
    return out


def _speed_budget(cases: list[Case]) -> list[str]:
    """What 8× would ask of rigcal's ICP stage, from the cases where both programs timed their parts."""
    timed_parts = [c for c in cases if c.group == "accuracy"
                   and all(c.results.get("rigcal", {}).get(k) for k in ("icp_s", "compute_s"))
                   and all(c.results.get("recipe", {}).get(k) for k in ("registration_s", "compute_s"))]
    if not timed_parts:
        return []
    lines = ["  Compute, by part (rigcal's ICP stage includes its bands; the recipe's registration its band cut):"]
    for c in timed_parts:
        ours, recipe = c.results["rigcal"], c.results["recipe"]
        shared = ours["compute_s"] - ours["icp_s"]  # reading and the ground stage, which the recipe runs too
        need = recipe["compute_s"] / 8 - shared
        lines.append(f"  - {c.name}: reading and ground stage {shared:.2f} s; ICP stage {ours['icp_s']:.2f} s against the recipe's"
                     f" registration {recipe['registration_s']:.2f} s ({recipe['registration_s'] / ours['icp_s']:.1f}×); 8× of the"
                     + (f" whole would need the ICP stage in {need:.2f} s." if need > 0.005 else
                        " whole is out of reach: the shared part alone is more than an eighth of the recipe's compute."))
    return lines


def _reran_text(reran: list[str], reran_at: dict[str, str]) -> str:
    """The cases run again, grouped by the commit they ran at (where it was recorded)."""
    by_commit: dict[str, list[str]] = {}
    for name in reran:
        by_commit.setdefault(reran_at.get(name, ""), []).append(f"*{name}*")
    return "; ".join(", ".join(names) + (f" (at `{commit}`)" if commit else "") for commit, names in by_commit.items())


def _head_commit() -> str:
    """The commit of the code being measured, ``-dirty`` if the tree has changes outside docs/ (which the bench
    writes itself: a rerun after a full run is of the same code), empty outside a git checkout."""
    out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=HERE, capture_output=True, text=True)
    if out.returncode != 0:
        return ""
    changed = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".", ":!docs"], cwd=ROOT,
                             capture_output=True, text=True).stdout.strip()
    return out.stdout.strip() + ("-dirty" if changed else "")


def save_results(path: Path, cases: list[Case], results: dict) -> None:
    """``results.json``: every case's results plus the run's other records (validation, speed indexes, reran)."""
    path.mkdir(parents=True, exist_ok=True)
    cases_json = [{"name": c.name, "group": c.group, **c.results} for c in cases]
    (path / "results.json").write_text(json.dumps({**results, "cases": cases_json}, indent=2))


def write_document(out: Path, cases: list[Case], quick: bool, results: dict) -> None:
    """BENCHMARKS.md and its figure, from the cases and the run's records."""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(render(cases, quick, results.get("validation"), results.get("speed_index"), results.get("reran"),
                          results.get("speed_index_end"), results.get("long_replay"), results.get("validation_vga"),
                          results.get("validation_low"), results.get("reran_at")))
    (out.parent / "bench_accuracy.svg").write_text(accuracy_svg(cases))
    print(f"wrote {out}")


def precompile() -> None:
    """Byte-compile rigcal, as an installed package is: where PYTHONDONTWRITEBYTECODE is set (as it is on the
    machine docs/BENCHMARKS.md was measured on) every timed run would otherwise compile the package's ~40
    modules again (0.2 s)."""
    for package in (ROOT / "rigcal", ROOT / "plugins"):
        compileall.compile_dir(package, quiet=1)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="fewer cases (a few minutes)")
    ap.add_argument("--realdata", type=Path, default=ROOT.parent / "shared" / "realdata", help="folder of real recordings (skipped if absent)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "BENCHMARKS.md")
    ap.add_argument("--work", type=Path, default=HERE / "out")
    ap.add_argument("--from-results", type=Path, help="only render the document from a results.json of an earlier run")
    ap.add_argument("--rerun", nargs="+", metavar="CASE", default=[],
                    help="with --from-results: run these cases (by name) again with the current code, merge them in and "
                    "write the merged results.json to --work")
    args = ap.parse_args()
    if args.rerun and not args.from_results:
        ap.error("--rerun needs --from-results")
    precompile()
    if args.from_results:
        saved = json.loads(args.from_results.read_text())
        known = {c.name: c for c in accuracy_cases(False) + real_cases() + scaling_cases(False)}
        unknown = [n for n in args.rerun if n not in known]
        if unknown:
            ap.error(f"unknown case(s) {unknown}; known: {sorted(known)}")
        cases = []
        for c in saved["cases"]:
            case = known.get(c["name"]) or Case(c["name"], group=c["group"])
            case.results = {k: v for k, v in c.items() if k not in ("name", "group")}
            cases.append(case)
        for name in args.rerun:  # a case added since: after the last case of its group
            if name not in {c.name for c in cases}:
                group = [k for k, c in enumerate(cases) if c.group == known[name].group]
                cases.insert(group[-1] + 1 if group else len(cases), known[name])
        for i, case in enumerate(c for c in cases if c.name in args.rerun):
            print(f"[rerun {i + 1}/{len(args.rerun)}] {case.name} …", flush=True)
            case.results = {}
            run_case(case, args.work / f"rerun{i:02d}", args.realdata if case.real else None)
            print("    ", json.dumps(case.results), flush=True)
        if args.rerun:
            saved["reran"] = list(dict.fromkeys(saved.get("reran", []) + args.rerun))
            saved["reran_at"] = {**saved.get("reran_at", {}), **dict.fromkeys(args.rerun, _head_commit())}
            save_results(args.work, cases, saved)
        write_document(args.out, cases, False, saved)
        return 0

    started_index = speed_index()
    cases = accuracy_cases(args.quick)
    if args.realdata.is_dir():
        cases += real_cases()
    else:
        print(f"real data not found at {args.realdata}: skipping the real-data cases")
    cases += scaling_cases(args.quick)
    for i, case in enumerate(cases):
        print(f"[{i + 1}/{len(cases)}] {case.name} …", flush=True)
        run_case(case, args.work / f"case{i:02d}", args.realdata if case.real else None)
        print("    ", json.dumps(case.results), flush=True)
    print("replay validation sweep …", flush=True)
    import validation

    sweep = validation.run(1 if args.quick else 3, shift_reference=True)
    print("replay validation sweep at 672×376 …", flush=True)
    vga = validation.run(1 if args.quick else 3, width=672, shift_reference=True)
    print("replay validation sweep at 320×180 …", flush=True)
    low = validation.run(1 if args.quick else 3, width=320)
    print("long replay …", flush=True)
    long = validation.long_replay(12 if args.quick else 40)
    results = {"validation": sweep, "validation_vga": vga, "validation_low": low, "long_replay": long, "speed_index": started_index, "speed_index_end": speed_index()}
    save_results(args.work, cases, results)
    write_document(args.out, cases, args.quick, results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
