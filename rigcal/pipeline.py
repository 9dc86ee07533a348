"""``refine()``: read → rig model → stages → result, as in DESIGN.md.

    result = rigcal.refine("scene.h5", stage="icp")
    rigcal.pipeline.write_outputs(result, "out/")

Stages run in dependency order up to and including ``stage``; each gets its
own validated config section (``config={"icp": {...}}``).
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from . import __version__, poses
from .errors import CalibrationError, InputError
from .io import reader_for
from .io.atomic import write_texts
from .io.calibration import Calibration, calibration_text, read_calibration
from .io.colmap import ColmapModel, apply_colmap_update, plan_colmap_update, rig_config_text
from .rig import Dataset, Rig, check_dataset
from .stages import StageContext, StageReport, Warning_, available_stages, stage_chain, stage_defects
from .unproject import UnprojectConfig, unproject
from .upright import convention_warnings, initial_pose_warnings

BAND_Y = (-0.05, 0.30)  # the near-floor band for figures and exports, metres above the floor


@dataclass
class RefineResult:
    """Everything a run produced; writers turn it into files."""

    source: Path
    initial_rig: Rig
    rig: Rig
    reports: list[StageReport]
    warnings: list[Warning_]
    uncertainty: dict[str, dict[str, list[float]]]
    flags: dict[str, list[str]]
    dataset: Dataset
    cache: dict[str, Any] = field(default_factory=dict, repr=False)
    version: str = __version__
    read_seconds: float = 0.0  # reading the input (0 when refine() was given a Dataset)
    init_source: Path | str | None = None  # the --init calibration's file (None: none, or one given as an object)
    start_source: Path | str | None = None  # the --start-from calibration's file

    @property
    def stages(self) -> list[str]:
        return [r.name for r in self.reports]

    @property
    def compute_seconds(self) -> float:
        """Input read to refined rig: reading plus the stages, without imports, plugin loading or writing."""
        return self.read_seconds + sum(r.seconds for r in self.reports)

    @property
    def uncalibrated(self) -> list[str]:
        """The cameras the last stage could not calibrate (reported and left unchanged)."""
        return list(self.reports[-1].failed) if self.reports else []

    def correction(self, name: str) -> tuple[float, float]:
        """How far a camera moved from its initial pose: rotation (degrees), camera centre (millimetres)."""
        return poses.motion(self.initial_rig.world_from_camera[name], self.rig.world_from_camera[name])

    def band_points(self, name: str, rig: Rig | None = None, max_points: int | None = None) -> np.ndarray:
        """World points of a camera's near-floor band (``BAND_Y``) under ``rig`` (default: the refined rig).

        Taken from the camera points the stages cached (unprojected here if
        none were), thinned to about ``max_points`` before the transform.
        """
        cloud = self.cache.get("camera_points", {}).get(name)
        if cloud is None:
            sensor = self.dataset.rig.sensors[name]
            cloud = unproject(sensor, self.dataset.observations[name], UnprojectConfig(stride=max(1, sensor.intrinsics.width // 320)))
        step = 1 if max_points is None else max(1, len(cloud) // (10 * max_points))
        pts = poses.transform_points((rig or self.rig).world_from_camera[name], cloud.points[::step])
        return pts[(pts[:, 1] >= BAND_Y[0]) & (pts[:, 1] <= BAND_Y[1])]


def load_config(path: str | Path | None) -> dict[str, dict]:
    """A ``--config`` file: JSON ``{"ground": {...}, "icp": {...}}`` (one section per stage)."""
    if path is None:
        return {}
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError("no such file", file=path) from None
    except IsADirectoryError:
        raise InputError("is a directory, expected a JSON file", file=path) from None
    except UnicodeDecodeError:
        raise InputError("not a text (UTF-8) file", file=path) from None
    except OSError as exc:
        raise InputError(f"cannot be read ({exc.strerror or exc})", file=path) from None
    except json.JSONDecodeError as exc:
        raise InputError(f"not valid JSON ({exc})", file=path) from None
    except (ValueError, RecursionError) as exc:  # an integer of thousands of digits; nesting deeper than Python's stack
        raise InputError(f"not JSON rigcal can read ({type(exc).__name__}: {str(exc)[:120]})", file=path) from None
    if not isinstance(doc, dict) or not all(isinstance(v, dict) for v in doc.values()):
        raise InputError("expected an object with one object per stage name", file=path)
    return doc


def initial_rig(dataset: Dataset, init: Calibration | None, reference: str | None) -> Rig:
    """The rig to start from: the file's poses, overridden by ``--init``, with the chosen reference (if none is
    chosen, the reference ``--init`` names where the input has that camera, else the input's first camera)."""
    rig = dataset.rig if init is None else _with_poses_of(dataset.rig, init)
    has_pose = {n: dataset.has_initial_pose.get(n, True) or (init is not None and n in init.world_from_sensor) for n in rig.names}
    missing = [n for n, ok in has_pose.items() if not ok]
    if missing:
        raise InputError(
            "no initial extrinsic (add world_from_camera to the file or pass --init calibration.json)",
            file=dataset.source,
            camera=missing[0],
            field="world_from_camera",
        )
    if reference is None and _reference_of(init, rig):
        rig = rig.with_reference(init.reference)  # a run from an earlier calibration keeps its reference
    elif reference is not None:
        if reference not in rig.sensors:
            raise InputError(
                f"unknown reference camera (cameras: {', '.join(rig.names)})", file=dataset.source, camera=reference
            )
        rig = rig.with_reference(reference)
    return rig


def stage_configs(chain: list[str], stages: dict[str, type], config: dict[str, dict], source: Path | None) -> dict:
    unknown = sorted(set(config) - set(stages))
    if unknown:
        raise InputError(f"config names unknown stage(s) {', '.join(unknown)}", file=source)
    out = {}
    # Every section given is checked, also of a stage this run stops before (a misspelt key in the icp
    # section must not pass unnoticed under --stage ground); the run gets the configs of its chain.
    for name in dict.fromkeys([*chain, *config]):
        given = config.get(name, {})
        if isinstance(given, stages[name].Config):
            given = given.model_dump(by_alias=True)  # a stage's own Config object, checked again like a dict
        try:
            validated = stages[name].Config.model_validate(given)
        except ValidationError as exc:
            raise InputError.from_validation(exc, file=source, prefix=name) from None
        if name in chain:
            out[name] = validated
    return out


def _reference_of(init: Calibration | None, rig: Rig) -> bool:
    """Does ``init`` name a reference camera of ``rig``?"""
    return init is not None and init.reference_stated and init.reference in rig.sensors


def refine(
    data: Dataset | str | Path,
    stage: str = "icp",
    config: dict[str, dict] | None = None,
    *,
    reference: str | None = None,
    init: Calibration | str | Path | None = None,
    start_from: Calibration | str | Path | None = None,
    progress: Callable[[str], None] | None = None,
    config_source: Path | None = None,
    read_options: dict[str, Any] | None = None,
    stages: dict[str, type] | None = None,
    on_read: Callable[[Dataset], None] | None = None,
) -> RefineResult:
    """Run every stage up to and including ``stage`` and return the refined rig.

    ``config`` holds one section per stage: a dict, or the stage's own ``Config``.
    ``read_options`` go to the reader (for MCAP: ``world_frame``, ``start``,
    ``end``, ``sync_tolerance_ms``, ``max_frames``; see :func:`rigcal.io.reader_for`).
    ``stages`` adds stage classes by name to the installed ones, for a flow that
    defines its own without packaging them (they may not take an installed name).
    ``on_read`` is called with the dataset once it is read, before any stage: a caller's own check of the input
    (the command line's ``--truth`` must have every camera), so that a refusal costs no refinement.
    ``start_from`` (a calibration in the same world) is where the registration starts instead of the initial
    calibration (the file's poses or ``init``), which still sets the pose graph's prior on every camera's yaw
    and horizontal position and what the report counts changes from (the reference keeps its yaw and position
    from ``start_from``, levelled): a run started from an earlier refinement, or at the truth with the same
    prior as a run from the initial calibration. Without ``reference`` or a reference named by ``init``, the
    reference ``start_from`` names is kept. A camera no edge ties stays where its initial calibration puts it
    relative to the reference, and the ICP stage refuses a start further from it than a refinement can move a
    camera (another world frame).
    """
    dataset, read_seconds = _read(data, read_options or {})
    if on_read is not None:
        on_read(dataset)
    if init is not None and not isinstance(init, Calibration):
        init = read_calibration(init)
    if start_from is not None and not isinstance(start_from, Calibration):
        start_from = read_calibration(start_from)
    by_init = reference is None and _reference_of(init, dataset.rig)
    by_start = reference is None and not by_init and _reference_of(start_from, dataset.rig)
    if by_start:  # a run from an earlier refinement keeps its rig frame, as with --init
        reference = start_from.reference
    start = initial_rig(dataset, init, reference)
    begin = start if start_from is None else _with_poses_of(start, start_from)  # where the registration starts
    chosen = "--init" if by_init else "--start-from" if by_start else "--reference" if reference is not None else None
    _check_depth(dataset, start.reference, chosen=chosen)
    stages = _with_stages(available_stages(), stages or {})
    try:
        chain = stage_chain(stage, stages)
    except (KeyError, ValueError) as exc:  # unknown, or requirements in a cycle
        raise InputError(str(exc.args[0]), field="--stage") from None
    configs = stage_configs(chain, stages, config or {}, config_source)

    start_file = None if start_from is None else start_from.source
    # The stages work near the world origin: a rig in map coordinates (a UTM northing of 5.4e6 m) lost its
    # registration's precision in the solvers' normal equations (noise-free 0.8 -> 2.6 mm), so the world is
    # shifted by whole kilometres in x and z for the stages (each voxel grid's cuts stay where they are) and back.
    origin = local_origin(begin)
    ctx = StageContext(dataset, shifted(begin, -origin), progress,
                       initial=shifted(start, -origin) if begin is not start else None, start_source=start_file)
    conventions = initial_pose_warnings(dataset, start.world_from_camera, init)
    if start_from is not None:
        conventions += convention_warnings({n: p for n, p in begin.world_from_camera.items() if n in start_from.world_from_sensor},
                                           source=f"the starting calibration {start_from.source or ''}".rstrip())
    for message in dataset.warnings + conventions:
        ctx.warn("input", message, *named_cameras(message, dataset.rig.names))
    # (A camera --init has and the input does not is no concern: a calibration of the whole rig, a recording of part.)
    for given, unnamed, then in (
        (init, "the initial calibration", "from the input's own poses, which must be in the same world frame as the others'"),
        (start_from, "the starting calibration", "from the initial calibration"),
    ):
        if given is not None and (own := [n for n in start.names if n not in given.world_from_sensor]):
            ctx.warn("input", f"{given.source or unnamed} has no pose for camera(s) {', '.join(own)}: they start {then}", *own)
    reports = []
    for name in chain:
        ctx.progress(f"stage {name}: {stages[name].summary}")
        began = time.perf_counter()
        try:
            report = stages[name]().run(ctx, configs[name])
        except CalibrationError as exc:  # the run ends here, and its warnings with it: the likeliest cause goes along
            for message in conventions:  # a note, not the message: a stage's error class may build its own text
                exc.add_note(f"Perhaps why: {message}")
            raise
        report.seconds = time.perf_counter() - began
        report.config = configs[name].model_dump(mode="json")
        reports.append(report)
    return RefineResult(
        source=dataset.source,
        initial_rig=start,
        rig=shifted(ctx.rig, origin),
        reports=reports,
        warnings=ctx.warnings,
        uncertainty=ctx.uncertainty,
        flags=ctx.flags,
        dataset=dataset,
        cache=ctx.cache,
        read_seconds=read_seconds,
        init_source=None if init is None else init.source,
        start_source=start_file,
    )


def named_cameras(message: str, names: list[str]) -> list[str]:
    """The cameras of the rig a reader's warning names ("camera 'cam1': ..."), for calibration.json's warnings: a
    reader's warnings are text, and a machine reader could not tell which camera one was about."""
    said = set(re.findall(r"camera '([^']+)'", message))
    return [n for n in names if n in said]


LOCAL_ORIGIN_STEP_M = 1000.0  # a multiple of every voxel size: the grids cut the world where they did


def local_origin(rig: Rig) -> np.ndarray:
    """Where the stages put the world's origin: the reference camera's x and z, to whole kilometres (height kept)."""
    x, _, z = rig.world_from_camera[rig.reference][:3, 3]
    return np.array([np.round(x / LOCAL_ORIGIN_STEP_M), 0.0, np.round(z / LOCAL_ORIGIN_STEP_M)]) * LOCAL_ORIGIN_STEP_M


def shifted(rig: Rig, offset: np.ndarray) -> Rig:
    """``rig`` with every camera moved by ``offset`` (world frame); the same rig when the offset is zero."""
    if not np.any(offset):
        return rig
    move = poses.make_pose(np.eye(3), offset)
    return rig.with_poses({n: move @ p for n, p in rig.world_from_camera.items()})


def _with_poses_of(rig: Rig, calibration: Calibration) -> Rig:
    """``rig`` with the poses ``calibration`` has for its cameras; one that names none of them is refused."""
    known = {n: p for n, p in calibration.world_from_sensor.items() if n in rig.sensors}
    if not known:
        raise InputError(f"names no camera of the input (it has {', '.join(sorted(calibration.world_from_sensor)) or 'none'}; the input has "
                         f"{', '.join(rig.names)})", file=calibration.source, field="sensors")
    return rig.with_poses(known)


def _check_depth(dataset: Dataset, reference: str, chosen: str | None) -> None:
    """Some camera has depth, the reference among them: every pose is relative to it, so without depth nothing
    could be tied to it (the run ended "OK" with every other camera unconnected). ``chosen``: the option that chose
    the reference (None: the input's first camera, the default)."""
    blind = [n for n, obs in dataset.observations.items() if not obs.valid.any()]
    if len(blind) == len(dataset.observations):
        raise CalibrationError(f"no camera has valid depth ({', '.join(blind)}): nothing to calibrate")
    if reference in blind:
        lead = {"--reference": "choose", "--init": "it is the --init calibration's reference: choose",
                "--start-from": "it is the --start-from calibration's reference: choose"}.get(
            chosen, "the first camera is the default: choose")
        others = ", ".join(n for n in dataset.rig.names if n not in blind)
        raise InputError(
            f"the reference camera has no valid depth; {lead} another with --reference ({others})",
            file=dataset.source, camera=reference, field=chosen or "reference",
        )


def _with_stages(installed: dict[str, type], given: dict[str, type]) -> dict[str, type]:
    """The installed stages and the caller's own, each checked as a stage."""
    for name, cls in given.items():
        lacking = stage_defects(cls)
        if lacking or name in installed or getattr(cls, "name", name) != name:
            why = lacking or (f"'{name}' is an installed stage" if name in installed else f"its name is '{cls.name}'")
            raise InputError(f"stage '{name}' cannot be used: {why}", field="stages")
    return {**installed, **given}


def _read(data: Dataset | str | Path, options: dict[str, Any]) -> tuple[Dataset, float]:
    """The dataset, and the seconds it took to read (the reader's import is not counted)."""
    if isinstance(data, Dataset):
        check_dataset(data)  # built in memory: nothing has checked it yet
        return data, 0.0
    read = reader_for(data)
    began = time.perf_counter()
    dataset = read(Path(data), **options)
    return dataset, time.perf_counter() - began


OUTPUT_FILES = {"calibration": "calibration.json", "rig_config": "rig_config.json", "report": "report.html"}  # in the output directory


def write_outputs(
    result: RefineResult,
    outdir: str | Path,
    colmap_model: str | Path | ColmapModel | None = None,
    export_mcap: str | Path | None = None,
    world_frame: str = "map",
) -> dict[str, Path]:
    """Write calibration.json, rig_config.json and report.html as one set (and export the rig as MCAP, and
    update a COLMAP model in place, last: a user's model is changed only once everything else is written)."""
    from .report import render_report

    colmap = None
    if colmap_model is not None:  # its errors first; what it leaves as it was goes into the warnings, so into every file
        colmap = plan_colmap_update(colmap_model, result.rig, result.uncalibrated)
        for note, cameras in colmap.notes():
            if all(w.message != note for w in result.warnings):
                result.warnings.append(Warning_("colmap", note, cameras))
    outdir = Path(outdir)
    texts = {
        "calibration": calibration_text(result),
        "rig_config": rig_config_text(result.rig),
        "report": render_report(result),
    }
    paths = write_texts({outdir / OUTPUT_FILES[kind]: text for kind, text in texts.items()})
    written = dict(zip(texts, paths))
    if export_mcap is not None:
        written["mcap"] = _export_mcap(Path(export_mcap), result, world_frame)
    if colmap is not None:
        written["colmap_backup"] = Path(apply_colmap_update(colmap)["backup"])
    return written


def _export_mcap(path: Path, result: RefineResult, world_frame: str) -> Path:
    """The refined rig as ``/tf_static`` and its band cloud, in the recording's own frame names where it had them."""
    from .io.mcap import export_mcap

    band = {name: result.band_points(name, max_points=2000) for name in result.rig.names}
    frame_ids = result.dataset.meta.get("mcap", {}).get("frame_ids")
    return export_mcap(path, result.rig, band_points=band, world_frame=world_frame, frame_ids=frame_ids)  # atomically
