"""The ``rigcal`` command line: a thin layer over the library.

Bad input is one line on stderr naming the file, camera and field, exit
status 2; "no calibration possible" is exit status 3; never a traceback.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console
from rich.markup import escape as _e  # text from files and names goes into rich markup: '[/x]' must print as it is
from rich.table import Table

from . import __version__
from .errors import CalibrationError, InputError, told

app = typer.Typer(
    name="rigcal",
    help=(
        "Refine the extrinsic calibration of a rig of depth cameras.\n\n"
        "Start from an ArUco-level calibration (1-3 cm, 0.5-1.5 deg) stored in an HDF5 depth file; "
        "rigcal levels every camera on the floor (stage 'ground'), aligns the overlapping near-floor "
        "geometry with ICP and solves one pose graph (stage 'icp'), and writes calibration.json, "
        "COLMAP's rig_config.json and report.html.\n\n"
        "Try it: rigcal demo"
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
console = Console(stderr=True)
out = Console()


class IcpMethod(str, Enum):
    point_to_plane = "point_to_plane"
    gicp = "gicp"


class OutputFormat(str, Enum):
    hdf5 = "hdf5"
    mcap = "mcap"


class Noise(str, Enum):
    none = "none"
    realistic = "realistic"
    unbiased = "unbiased"
    bending = "bending"
    strong = "strong"


# CLI flags that set one field of one stage's config (stage, dotted field path).
STAGE_FLAGS = {
    "icp_method": ("icp", "fine.method"),
    "icp_voxel_size": ("icp", "band.voxel_size"),
    "band_height": ("icp", "band.band_height"),
    "initial_rotation": ("icp", "coarse.initial_rotation_deg"),
    "initial_translation": ("icp", "coarse.initial_translation_m"),
}


def _set(config: dict, stage: str, dotted: str, value, flag: str = "", source: Path | None = None) -> None:
    """Set ``stage.dotted`` of a stage config to a flag's value; a section the ``--config`` file holds as something
    other than an object is an error naming the file and the section (it was a TypeError traceback)."""
    node = config.setdefault(stage, {})
    *parents, leaf = dotted.split(".")
    path = stage
    for key in parents:
        path += f".{key}"
        node = node.setdefault(key, {})
        if not isinstance(node, dict):
            raise InputError(f"is {json.dumps(node)}, not an object of settings, and {flag} sets {stage}.{dotted} inside it",
                             file=source, field=path)
    node[leaf] = value


def _option(flag: str) -> str:
    """The command-line spelling of a ``STAGE_FLAGS`` key: ``band_height`` -> ``--band-height``."""
    return "--" + flag.replace("_", "-")


def _say_warning(message: str, stage: str | None = None) -> None:
    """One warning line; its text (paths, camera names) printed as it is, not read as rich markup."""
    out.print(f"[yellow]warning[/yellow]{f' ({stage})' if stage else ''}: {_e(message)}")


def _progress_printer(enabled: bool):
    def show(message: str) -> None:
        if enabled:
            console.print(f"[dim]·[/dim] {_e(message)}")

    return show


def _print_errors(errors: dict, title: str) -> None:
    table = Table(title=title, caption="rotation and translation relative to the reference; gravity (tilt) and height absolute")
    for col in ("camera", "rotation (°)", "translation (mm)", "gravity (°)", "height (mm)"):
        table.add_column(col, justify="right" if col != "camera" else "left")
    for name, e in errors.items():
        table.add_row(_e(name), f"{e.rotation_deg:.4f}", f"{e.translation_mm:.2f}", f"{e.gravity_deg:.4f}", f"{e.height_mm:.2f}")
    out.print(table)


def _print_result(result, written: dict) -> None:
    table = Table(title=_e(f"rigcal: stages {' → '.join(result.stages)}, reference {result.rig.reference}"))
    for col in ("camera", "rotation Δ (°)", "translation Δ (mm)", "σ rot, worst axis (°)", "σ trans, worst axis (mm)", "flags"):
        table.add_column(col, justify="left" if col in ("camera", "flags") else "right", overflow="fold")  # wrapped, not cut
    for name in result.rig.names:
        rotation_deg, translation_mm = result.correction(name)
        unc = result.uncertainty.get(name) or {}
        fmt = lambda v: "–" if v is None else f"{max(v):.3g}"  # noqa: E731
        table.add_row(
            _e(name),
            f"{rotation_deg:.3f}",
            f"{translation_mm:.1f}",
            fmt(unc.get("rotation_deg")),
            fmt(unc.get("translation_mm")),
            _e(", ".join(result.flags.get(name, []))),
        )
    out.print(table)
    for w in result.warnings:
        _say_warning(w.message, w.stage)
    flagged = {n: f for n, f in result.flags.items() if f}
    if flagged:
        out.print(f"[red]{len(flagged)} camera(s) not fully calibrated: "
                  + _e("; ".join(f"{n} ({', '.join(f)})" for n, f in flagged.items())) + "[/red]")
    for kind, path in written.items():
        out.print(f"{kind:>12}: {_e(str(path))}")


@app.command()
def refine(
    input: Annotated[Path, typer.Argument(help="HDF5 depth file (rigcal.depth v1) or ROS 2 / Foxglove MCAP recording")],
    output: Annotated[Path, typer.Option("-o", "--output", help="directory for calibration.json, rig_config.json, report.html")] = Path("rigcal-out"),
    stage: Annotated[str, typer.Option(help="run every stage up to and including this one (ground, icp)")] = "icp",
    reference: Annotated[Optional[str], typer.Option(help="reference camera: every pose is relative to it and the icp stage keeps its yaw and position (the ground stage levels it like the others); default: the --init calibration's reference, else the --start-from one's, else the first camera")] = None,
    init: Annotated[Optional[Path], typer.Option(help="calibration.json with initial poses (overrides the file's)")] = None,
    start_from: Annotated[Optional[Path], typer.Option(help="calibration.json in the same world to start the registration from (e.g. an earlier refinement); the initial calibration (the file's poses or --init) still holds what the edges do not see, and the changes are counted from it; the reference keeps its yaw and position from this file; it must lie in the initial calibration's world, each camera within what a refinement can move it (checked by the icp stage); a camera no edge ties stays where the initial calibration puts it relative to the reference")] = None,
    config: Annotated[Optional[Path], typer.Option(help="JSON file of stage parameters: {\"ground\": {...}, \"icp\": {...}}")] = None,
    icp_method: Annotated[Optional[IcpMethod], typer.Option(help="fine registration: point-to-plane (default) or GICP")] = None,
    icp_voxel_size: Annotated[Optional[float], typer.Option(help="finest ICP voxel size in metres")] = None,
    band_height: Annotated[Optional[float], typer.Option(help="near-floor band height in metres (default 0.30)")] = None,
    initial_rotation: Annotated[
        Optional[float], typer.Option(help="how far the initial calibration's rotations can be off, degrees (default 3, ArUco's worst case)")
    ] = None,
    initial_translation: Annotated[
        Optional[float], typer.Option(help="how far its positions can be off, metres (default 0.10); a tighter bound rejects wrong matches sooner and holds what no edge sees closer to the initial calibration")
    ] = None,
    colmap_model: Annotated[Optional[Path], typer.Option(help="COLMAP sparse model whose rig sensor poses to update (backed up first)")] = None,
    truth: Annotated[Optional[Path], typer.Option(help="calibration.json with true poses: print the errors against it")] = None,
    world_frame: Annotated[str, typer.Option(help="MCAP: tf frame the camera poses are chained from (REP 103, Z-up)")] = "map",
    start: Annotated[Optional[float], typer.Option(help="MCAP: pool frames from this time (seconds from the recording start)")] = None,
    end: Annotated[Optional[float], typer.Option(help="MCAP: pool frames up to this time (seconds from the recording start)")] = None,
    export_mcap: Annotated[Optional[Path], typer.Option(help="also write the refined extrinsics (/tf_static) and the band cloud as MCAP, for Foxglove")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no progress messages")] = False,
) -> None:
    """Refine a rig's extrinsics and write calibration.json, rig_config.json and report.html."""
    from .io.calibration import read_calibration
    from .pipeline import OUTPUT_FILES, load_config, refine as run_refine, write_outputs

    cfg = load_config(config)
    flags = {
        "icp_method": icp_method and icp_method.value,
        "icp_voxel_size": icp_voxel_size,
        "band_height": band_height,
        "initial_rotation": initial_rotation,
        "initial_translation": initial_translation,
    }
    for flag, value in flags.items():
        if value is not None:
            _set(cfg, *STAGE_FLAGS[flag], value, flag=_option(flag), source=config)
    truth_cal = read_calibration(truth) if truth else None
    _check_dir_path(output, "--output")
    if export_mcap is not None:
        _check_file_path(export_mcap, "--export-mcap")
    outputs = [(output / name, "--output") for name in OUTPUT_FILES.values()]
    _refuse_overwriting_inputs(
        outputs + ([(export_mcap, "--export-mcap")] if export_mcap else []),
        [(input, "INPUT"), (init, "--init"), (start_from, "--start-from"), (truth, "--truth"), (config, "--config")],
    )
    if export_mcap is not None and any(_same_file(export_mcap, path) for path, _ in outputs):
        raise InputError(f"is one of the files written into {output}", file=export_mcap, field="--export-mcap")
    if colmap_model is not None:
        from .io.colmap import read_colmap_model

        colmap_model = read_colmap_model(colmap_model)  # a missing or unreadable model is told before the work
    read_options = _mcap_options(input, world_frame, start, end, init is not None)
    try:
        result = run_refine(
            input, stage, cfg, reference=reference, init=init, start_from=start_from, progress=_progress_printer(not quiet),
            config_source=config, read_options=read_options,
            on_read=None if truth_cal is None else lambda data: truth_cal.poses_of(data.rig.names, "input", "--truth"),
        )
    except InputError as exc:  # a value a flag set is the flag's error, not the config path's ("icp.band.band_height")
        given = [f for f, v in flags.items() if v is not None and exc.field == ".".join(STAGE_FLAGS[f])]
        if given:
            raise InputError(f"{exc.message} (it sets {exc.field})", field=_option(given[0])) from None
        raise
    truth_rig = _truth_rig(result, truth_cal) if truth_cal is not None else None
    written = write_outputs(result, output, colmap_model=colmap_model, export_mcap=export_mcap, world_frame=world_frame)
    _print_result(result, written)
    for flag, value in flags.items():
        if value is not None and STAGE_FLAGS[flag][0] not in result.stages:
            out.print(f"[yellow]note[/yellow]: {_option(flag)} applies to the {STAGE_FLAGS[flag][0]} stage, "
                      f"which this run (--stage {stage}) does not reach: not used")
    if truth_rig is not None:
        _print_truth_errors(result, truth_rig)


def _mcap_options(input: Path, world_frame: str, start, end, have_init: bool) -> dict:
    """Reader options for MCAP input (the HDF5 reader takes none of them)."""
    from .io.signature import is_mcap

    if not is_mcap(input):
        if start is not None or end is not None:
            raise InputError("--start/--end apply to MCAP recordings only", file=input)
        return {}
    return {"world_frame": world_frame, "start": start, "end": end, "require_tf": not have_init}


def _check_dir_path(path: Path, option: str) -> None:
    """A directory can be made (or is) at ``path``: told before the work, not after it."""
    if path.is_symlink() and not path.exists():
        raise InputError("is a symbolic link to nothing", file=path, field=option)
    if path.exists() and not path.is_dir():
        raise InputError("exists and is not a directory", file=path, field=option)
    _check_folder_above(path, option, "made", path if path.exists() else None)


def _refuse_overwriting_inputs(outputs: list[tuple[Path, str]], inputs: list[tuple[Path | None, str]]) -> None:
    """Inputs are never modified: no output may be written over one of them."""
    for target, option in outputs:
        for source, what in inputs:
            if source is not None and source.exists() and _same_file(target, source):
                raise InputError(f"would overwrite the {what} file; write the outputs elsewhere", file=target, field=option)


def _same_file(a: Path, b: Path) -> bool:
    """The same file (links followed), whether or not it exists yet."""
    if a.exists() and b.exists():
        return a.samefile(b)
    return os.path.realpath(a) == os.path.realpath(b)


def _check_file_path(path: Path, option: str) -> None:
    """A file can be written at ``path``: it is not a directory and no folder above it is a file."""
    if path.is_dir():
        raise InputError("is a directory, expected a file name", file=path, field=option)
    _check_folder_above(path, option)


def _check_folder_above(path: Path, option: str, verb: str = "written", writable: Path | None = None) -> None:
    """The nearest existing folder above ``path`` is a directory (else ``path`` cannot be ``verb``), and
    ``writable`` (default: that folder) can be written in."""
    folder = next((p for p in path.parents if p.exists()), None)
    if folder is not None and not folder.is_dir():
        raise InputError(f"cannot be {verb}: '{folder}' is not a directory", file=path, field=option)
    writable = writable or folder
    if writable is not None and not os.access(writable, os.W_OK | os.X_OK):
        raise InputError(f"cannot be written: no permission to write in '{writable}'", file=path, field=option)


def _truth_rig(result, truth_cal):
    """The input's rig at the true poses; an error naming the cameras the truth lacks."""
    from .rig import Rig

    return Rig(result.rig.sensors, truth_cal.poses_of(result.rig.names, "input", "--truth"), result.rig.reference)


def _print_truth_errors(result, truth_rig) -> None:
    from .evaluate import camera_errors

    _print_errors(camera_errors(result.initial_rig, truth_rig), "initial error against truth")
    _print_errors(camera_errors(result.rig, truth_rig), "refined error against truth")


@app.command()
def validate(
    input: Annotated[Path, typer.Argument(help="HDF5 depth file or MCAP recording made with the rig")],
    calibration: Annotated[Path, typer.Option(help="calibration.json to check (full or minimal form)")],
    output: Annotated[Optional[Path], typer.Option("-o", "--output", help="directory for validation.json")] = None,
    stage: Annotated[str, typer.Option(help="check up to this stage: ground (floor only) or icp (floor and neighbours)")] = "icp",
    windows: Annotated[int, typer.Option(help="MCAP: replay in this many consecutive time windows, from the first depth frame to the last")] = 4,
    window_s: Annotated[Optional[float], typer.Option(help="MCAP: or in as few windows as are at most this many seconds long")] = None,
    world_frame: Annotated[str, typer.Option(help="MCAP: tf world frame")] = "map",
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no progress messages")] = False,
) -> None:
    """Check that a calibration still holds: exit 0 if it does, 1 if a camera has moved or could not be checked.

    An MCAP recording is replayed in time windows, and a camera that moved is
    named with the time it moved; an HDF5 file is checked as one snapshot.
    """
    from .io import read_dataset
    from .io.calibration import read_calibration
    from .io.signature import is_mcap
    from .replay import REPLAY_FILES
    from .validate import validate as run_validate, write_validation

    cal = read_calibration(calibration)
    if output is not None:
        _check_dir_path(output, "--output")
        _refuse_overwriting_inputs([(output / name, "--output") for name in REPLAY_FILES.values()],
                                   [(input, "INPUT"), (calibration, "--calibration")])
    if is_mcap(input):
        _validate_replay(input, cal, output, stage, windows, window_s, world_frame, quiet)
        return
    dataset = read_dataset(input)
    result = run_validate(dataset, cal, stage=stage, progress=_progress_printer(not quiet))
    table = Table(title=_e(f"validation of {calibration} on {input}"))
    for col in ("camera", "correction (°)", "correction (mm)", "floor tilt (°)", "floor height (mm)", "verdict"):
        table.add_column(col, justify="left" if col in ("camera", "verdict") else "right", overflow="fold")
    for name, c in result.cameras.items():
        held = "holds" + (f" to within {w['rotation_deg']:.2f}° / {w['translation_mm']:.0f} mm (3σ)" if (w := c.get("holds_within")) else "")
        verdict = _styled(c["holds"], held if c["holds"] else ", ".join(c["why"]) if c["holds"] is None else "moved: " + ", ".join(c["why"]))
        figures = (f"{c['correction_rotation_deg']:.3f}", f"{c['correction_translation_mm']:.1f}") if "correction_rotation_deg" in c else ("–", "–")
        table.add_row(_e(name), *figures, str(c.get("floor_tilt_deg", "–")), str(c.get("floor_height_mm", "–")), verdict)
    out.print(table)
    if output is not None:
        out.print(f"validation: {_e(str(write_validation(Path(output) / REPLAY_FILES['validation'], result)))}")
        (Path(output) / REPLAY_FILES["plot"]).unlink(missing_ok=True)  # an earlier replay's plot: not of this verdict
    for message in result.warnings:
        _say_warning(message)
    if result.holds:
        out.print("[green]the calibration holds[/green]")
    _say_not_checked_along({n: c["unobserved"] for n, c in result.cameras.items() if c["holds"] and c.get("unobserved")})
    if result.holds:
        return
    if result.moved:
        out.print(f"[red]camera(s) moved: {_e(', '.join(result.moved))}[/red]")
    if result.unchecked:
        out.print(f"[yellow]camera(s) the data could not check: {_e(', '.join(result.unchecked))}[/yellow]")
    raise typer.Exit(1)


def _say_not_checked_along(blind: dict[str, list[str]], when: str = "") -> None:
    """The cameras that hold only on some axes: along the others nothing tied them to the reference."""
    for name, axes in blind.items():
        out.print(f"[yellow]camera '{_e(name)}' is not checked along {', '.join(axes)}: nothing in the data ties it to the "
                  f"reference there{when}, so a move along it would not show[/yellow]")


def _styled(holds: bool | None, text: str, plain: bool = False) -> str:
    """``text`` coloured by a camera's verdict: holds (green, or ``plain``), not checked (yellow), moved (red)."""
    colour = ("" if plain else "green") if holds else "yellow" if holds is None else "red"
    return f"[{colour}]{_e(text)}[/{colour}]" if colour else _e(text)


def _validate_replay(input, cal, output, stage, windows, window_s, world_frame, quiet) -> None:
    from .replay import replay_validate, write_replay

    replay = replay_validate(input, cal, windows=windows, window_s=window_s, world_frame=world_frame, stage=stage,
                             progress=_progress_printer(not quiet))
    table = Table(title=f"replay of {_e(str(input))}: correction per window (mm / °)")
    table.add_column("camera")
    for w in replay.windows:
        table.add_column(f"{w['start_s']:.2f}–{w['end_s']:.2f} s", justify="right")  # as the progress lines say
    for name in (n for n in cal.world_from_sensor if any(n in w["cameras"] for w in replay.windows)):  # the recording's
        cells = []
        for w in replay.windows:
            c = w["cameras"].get(name)
            if c is None:
                cells.append("–")  # no frames of the camera in this window
                continue
            text = f"{c['correction_translation_mm']:.1f} / {c['correction_rotation_deg']:.2f}"
            cells.append(_styled(c["holds"], text + (" (not checked)" if c["holds"] is None else ""), plain=True))
        table.add_row(_e(name), *cells)
    out.print(table)
    for message in replay.warnings:
        _say_warning(message)
    if output is not None:
        for kind, path in write_replay(output, replay).items():
            out.print(f"{kind:>12}: {_e(str(path))}")
    if replay.holds:
        out.print(f"[green]the calibration holds over the recording, up to about {replay.checked_to_s:.1f} s of "
                  f"{replay.duration_s:.1f} s[/green] (where each camera was last checked: a move after the middle of "
                  "that window would not show in its pooled frames)")
    _say_not_checked_along(replay.blind, " in the last window")
    if replay.holds:
        return
    # As many decimals as the windows are short: windows of 57 ms said "between about 0.3 and 0.3 s".
    shortest = min((w["end_s"] - w["start_s"] for w in replay.windows), default=1.0)
    digits = 1 if shortest >= 0.5 else 2 if shortest >= 0.05 else 3
    for name, m in replay.moved.items():
        after, by = m["between_s"]
        when = (f"was off from the first window that checked it (by about {by:.{digits}f} s)" if after is None
                else f"moved between about {after:.{digits}f} and {by:.{digits}f} s")
        out.print(f"[red]camera '{_e(name)}' {when}: {_e(', '.join(m['why']))}[/red]")
    for name in replay.unchecked:
        if name in replay.not_checked_after:
            why = [f"checked and holding up to {replay.not_checked_after[name]:.2f} s, not after (the windows after it could not check it)"]
        else:
            why = next((w["cameras"][name]["why"] for w in reversed(replay.windows) if name in w["cameras"]), None) or ["no frames"]
        out.print(f"[yellow]camera '{_e(name)}' could not be checked: {_e(', '.join(why))}[/yellow]")
    raise typer.Exit(1)


@app.command()
def inspect(
    input: Annotated[Path, typer.Argument(help="HDF5 depth file or MCAP recording")],
    world_frame: Annotated[str, typer.Option(help="MCAP: tf world frame")] = "map",
    read_all: Annotated[bool, typer.Option(help="MCAP: read every chunk, to find damage (else the index counts the chunks after the first)")] = False,
) -> None:
    """List every camera: image size, valid pixels, depth range, frames, initial extrinsic."""
    import numpy as np

    from .io import read_dataset
    from .io.signature import is_mcap

    read_options, frames, span, told = {}, {}, "", set()
    if is_mcap(input):
        from .io.mcap.reader import DECIMATED

        info = _describe_recording(input, world_frame, read_all)
        told = set(info["health"])
        counts = {t["topic"]: t["count"] for t in info["topics"]}  # the whole recording's, from its index
        frames = {c["name"]: c["frames"] for c in info["cameras"]}
        start, end = _inspect_window(info["duration_s"] or 0.0)
        read_options = {"world_frame": world_frame, "require_tf": False, "start": start, "end": end, "max_frames": INSPECT_FRAMES}
        span = f"; valid and depth range: up to {INSPECT_FRAMES} frames pooled" + ("" if start is None else f" from {start:.1f}–{end:.1f} s")
    try:
        dataset = read_dataset(input, **read_options)
    except InputError:
        if read_options.get("start") is None:
            raise
        dataset = None
    if read_options.get("start") is not None and (dataset is None or any(n not in dataset.rig.sensors for n in frames)):
        read_options.update(start=None, end=None)  # a camera without depth in that window: the whole recording, then
        dataset, span = read_dataset(input, **read_options), f"; valid and depth range: up to {INSPECT_FRAMES} frames pooled"
    if frames:  # the frames of the depth topic the reader chose, where a camera has several
        frames.update({n: counts.get(t, frames.get(n)) for n, t in dataset.meta.get("mcap", {}).get("depth_topics", {}).items()})
    table = Table(title=f"{_e(str(input))} — {len(dataset.rig.sensors)} camera(s){span}")
    for col in ("camera", "size", "fx", "valid", "depth range (m)", "frames", "initial extrinsic"):
        table.add_column(col, justify="left" if col == "camera" else "right")
    for name, sensor in dataset.rig.sensors.items():
        obs = dataset.observations[name]
        valid = obs.valid
        depth = obs.depth[valid]
        lo, hi = (np.percentile(depth, [1, 99]) if depth.size else (float("nan"),) * 2)
        table.add_row(
            _e(name),
            f"{sensor.intrinsics.width}×{sensor.intrinsics.height}",
            f"{sensor.intrinsics.fx:.1f}",
            f"{100 * valid.mean():.1f} %",
            f"{lo:.2f} – {hi:.2f}",
            str(frames.get(name, obs.frame_count)),
            "yes" if dataset.has_initial_pose.get(name) else "[red]no[/red]",
        )
    out.print(table)
    if missing := [n for n in frames if n not in dataset.rig.sensors]:
        out.print(f"[yellow]camera(s) the reader could not use: {_e(', '.join(missing))} (see the warnings)[/yellow]")
    for message in dataset.warnings:
        if (frames and DECIMATED in message) or message in told:
            continue  # inspect pools a few frames on purpose; the recording's health was told above
        _say_warning(message)
    if all(dataset.has_initial_pose.get(n) for n in dataset.rig.names):
        from .upright import initial_pose_warnings

        for message in initial_pose_warnings(dataset, dataset.rig.world_from_camera):
            _say_warning(message)


INSPECT_FRAMES = 5  # depth frames per camera `rigcal inspect` pools from an MCAP recording ...
INSPECT_SECONDS = 1.0  # ... within this long a window in its middle: decompressing a 1.4 GB recording took 4 s


def _inspect_window(duration_s: float) -> tuple[float | None, float | None]:
    """The middle ``INSPECT_SECONDS`` of a recording (start and end, seconds), or the whole of a short one."""
    if duration_s <= 1.5 * INSPECT_SECONDS:
        return None, None
    start = duration_s / 2 - INSPECT_SECONDS / 2
    return start, start + INSPECT_SECONDS


def _describe_recording(path: Path, world_frame: str, read_all: bool = False) -> dict:
    """What an MCAP recording holds; an unusable one ends here with its reason (exit 2)."""
    from .io.mcap import describe_mcap

    info = describe_mcap(path, world_frame=world_frame, read_all=read_all)
    out.print(
        f"{_e(str(path))}: MCAP, profile {info['profile'] or '–'}, {info['dialect'] or 'unknown'} dialect, "
        f"{info['messages']} messages over {info['duration_s'] or 0:.1f} s, written by {info['library'] or '?'}"
    )
    table = Table(title="topics")
    for col in ("topic", "schema", "messages", "role", "encoding", "frame"):
        table.add_column(col, justify="right" if col == "messages" else "left")
    for t in info["topics"]:
        table.add_row(*(_e(str(v)) for v in (t["topic"], t["schema"] or "–", t["count"], t["role"] or "–", t["encoding"] or "–", t["frame_id"] or "–")))
    out.print(table)
    for line in info["health"]:
        _say_warning(line)
    if not info["usable"]:
        raise InputError("; ".join(info["missing"]) or "no usable depth camera", file=path)
    return info


@app.command()
def synth(
    output: Annotated[Path, typer.Argument(help="directory for scene.h5 and truth.json")],
    scene: Annotated[str, typer.Option(help="furnished, bare, corridor or noise-free")] = "furnished",
    cameras: Annotated[Optional[int], typer.Option(help="number of cameras (default: the scene's)")] = None,
    seed: Annotated[int, typer.Option(help="random seed")] = 0,
    noise: Annotated[Optional[Noise], typer.Option(
        help="stereo noise level (unbiased: realistic without its static disparity bias; bending: with only the part of "
             "that bias that bends planes); default realistic, none for noise-free")] = None,
    frames: Annotated[int, typer.Option(help="raw frames per camera")] = 10,
    width: Annotated[int, typer.Option(help="image width (height keeps 16:9)")] = 1280,
    height: Annotated[Optional[int], typer.Option(help="image height")] = None,
    init_rotation: Annotated[float, typer.Option(help="initial rotation error per camera, degrees")] = 1.0,
    init_translation: Annotated[float, typer.Option(help="initial translation error per camera, metres")] = 0.025,
    marker_yaw: Annotated[float, typer.Option(
        help="turn the initial calibration's (marker) world about +Y by this many degrees against the room's walls")] = 0.0,
    format: Annotated[OutputFormat, typer.Option("--format", help="hdf5 depth file or ROS 2 MCAP recording")] = OutputFormat.hdf5,
    dialect: Annotated[str, typer.Option(help="MCAP: ros2 (sensor_msgs, tf2_msgs) or foxglove (protobuf schemas)")] = "ros2",
    knock_camera: Annotated[Optional[str], typer.Option(help="MCAP: knock this camera part-way through the recording")] = None,
    knock_at: Annotated[float, typer.Option(help="MCAP: when the knock happens, as a fraction of the recording")] = 0.5,
    knock_yaw: Annotated[float, typer.Option(help="MCAP: knock yaw in degrees")] = 1.0,
    knock_translation: Annotated[float, typer.Option(help="MCAP: knock translation in metres")] = 0.02,
) -> None:
    """Ray-cast a synthetic room with ZED-like cameras: a depth file (HDF5 or MCAP) plus its truth."""
    import pydantic

    from .synth import SCENES, SynthConfig, generate, write_scene

    if scene not in SCENES:
        raise InputError(f"unknown scene (choose from {', '.join(SCENES)})", field="--scene")
    if scene == "noise-free" and noise not in (None, Noise.none):
        raise InputError(f"the noise-free scene has no noise; for '{noise.value}' noise use --scene furnished", field="--noise")
    noise = noise or (Noise.none if scene == "noise-free" else Noise.realistic)
    _check_dir_path(output, "OUTPUT")
    if format == OutputFormat.mcap:
        if dialect not in ("ros2", "foxglove"):
            raise InputError(f"unknown dialect '{dialect}' (ros2 or foxglove)", field="--dialect")
        if not 0.0 <= knock_at <= 1.0:
            raise InputError(f"must be a fraction of the recording in [0, 1], got {knock_at}", field="--knock-at")
    elif knock_camera:
        raise InputError("--knock-camera needs --format mcap (a knock happens during a recording)", field="--knock-camera")
    try:
        cfg = SynthConfig(
            scene=scene,
            cameras=cameras,
            seed=seed,
            noise=noise.value,
            frames=frames,
            width=width,
            height=height or round(width * 9 / 16),
            init_rotation_deg=init_rotation,
            init_translation_m=init_translation,
            marker_yaw_deg=marker_yaw,
        )
    except pydantic.ValidationError as exc:
        raise InputError.from_validation(exc) from None
    with console.status(f"ray-casting scene '{scene}'…"):
        generated = generate(cfg)
        if format == OutputFormat.mcap:
            paths = _write_scene_mcap(generated, output, dialect, knock_camera, knock_at, knock_yaw, knock_translation)
        else:
            paths = write_scene(generated, output)
    for kind, path in paths.items():
        out.print(f"{kind:>6}: {_e(str(path))}")


def _write_scene_mcap(generated, output: Path, dialect, knock_camera, knock_at, knock_yaw, knock_translation) -> dict:
    import json

    from .io.atomic import write_text
    from .io.mcap import write_scene_mcap
    from .synth import truth_json

    if knock_camera and knock_camera not in generated.truth.sensors:
        raise InputError(f"unknown camera (cameras: {', '.join(generated.truth.names)})", camera=knock_camera, field="--knock-camera")
    output.mkdir(parents=True, exist_ok=True)
    meta = write_scene_mcap(
        generated, output / "scene.mcap", knock_camera=knock_camera, knock_at=knock_at,
        knock_yaw_deg=knock_yaw, knock_translation_m=knock_translation, dialect=dialect,
    )
    truth = truth_json(generated)
    truth["recording"] = {k: v for k, v in meta.items() if k in ("dialect", "world_frame", "knock", "recording_start_ns")}
    return {"recording": output / "scene.mcap", "truth": write_text(output / "truth.json", json.dumps(truth, indent=2, default=str))}


@app.command()
def demo(
    output: Annotated[Optional[Path], typer.Argument(help="where to write the scene and results (default: a temporary directory)")] = None,
    scene: Annotated[str, typer.Option(help="synthetic scene")] = "furnished",
    stage: Annotated[str, typer.Option(help="last stage to run")] = "icp",
) -> None:
    """Generate the default synthetic rig, refine it, and print the errors against its truth."""
    from .pipeline import refine as run_refine, write_outputs
    from .synth import SynthConfig, generate, write_scene

    output = output or Path(tempfile.mkdtemp(prefix="rigcal-demo-"))
    with console.status(f"ray-casting the '{scene}' scene (4 ZED-like HD720 cameras, 10 frames)…"):
        generated = generate(SynthConfig(scene=scene))
        paths = write_scene(generated, output)
    out.print(f"scene written to {_e(str(paths['depth']))} (truth: {_e(str(paths['truth']))})")
    result = run_refine(paths["depth"], stage, progress=_progress_printer(True))
    written = write_outputs(result, output / "result")
    _print_result(result, written)
    from .io.calibration import read_calibration

    _print_truth_errors(result, _truth_rig(result, read_calibration(paths["truth"])))


@app.command()
def stages() -> None:
    """List the installed calibration stages (entry-point group rigcal.stages)."""
    from .stages import available_stages, broken_stages

    for name, cls in available_stages().items():
        requires = ", ".join(getattr(cls, "requires", ())) or "–"
        out.print(f"[bold]{_e(name)}[/bold] (after: {_e(requires)}) — {_e(cls.summary)}  [dim]{_e(cls.__module__)}[/dim]")
    for name, why in broken_stages().items():
        out.print(f"[red]{_e(name)}[/red] could not be loaded: {_e(str(why))}")


@app.command()
def version() -> None:
    """Print the rigcal version."""
    out.print(__version__)


def main(argv: list[str] | None = None) -> int:
    """Entry point: run the app, turning rigcal's errors into one line and an exit status."""
    try:
        # Without standalone mode click returns typer.Exit's code instead of raising it.
        code = app(args=argv, prog_name="rigcal", standalone_mode=False)
    except (InputError, CalibrationError) as exc:
        console.print(f"[red]error:[/red] {_e(told(exc))}", highlight=False, soft_wrap=True)
        return exc.exit_code
    except typer.Exit as exc:
        return exc.exit_code
    except typer.Abort:
        console.print("aborted")
        return 130
    except Exception as exc:  # click usage errors
        if isinstance(exc, _usage_errors()):
            exc.show()
            return exc.exit_code
        raise
    return code if isinstance(code, int) else 0


def _usage_errors() -> tuple[type[Exception], ...]:
    """Click's usage-error base class, and typer's own copy of it (typer >= 0.25 vendors click as
    ``typer._click``, whose exceptions are not click's: an unknown option or a bad value raised past
    ``isinstance(exc, click.ClickException)`` as a traceback)."""
    import click

    classes: list[type[Exception]] = [click.ClickException]
    try:
        from typer._click.exceptions import ClickException as vendored
    except ImportError:
        pass
    else:
        classes.append(vendored)
    return tuple(classes)


if __name__ == "__main__":
    sys.exit(main())
