"""The ICP stage: fix what the floor cannot (yaw, horizontal position) and polish the rest.

near-floor band per camera → overlap graph → per pair: coarse KISS-ICP,
fine robust point-to-plane (or GICP), information and observability →
pose graph with the reference fixed and a soft pitch/roll prior.
"""

from __future__ import annotations

import dataclasses
import os
import time
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from typing import ClassVar

import numpy as np

from rigcal import poses
from rigcal.errors import InputError
from rigcal.stages import StageContext, StageReport
from rigcal.unproject import ZED_BASELINE_M, CameraPoints, UnprojectConfig, unproject

from . import posegraph
from .band import CameraBand, band_at, camera_band
from .coarse import coarse_inputs
from .config import IcpConfig
from .edge import PairInputs, PairOutcome, motion_bound, register_pair
from .fine import Level
from .information import AXES
from .overlap import Components, Pair, Skipped, overlap_pairs, partners

STAGE = "icp"
POINTS_CACHE_KEY = "camera_points"  # written by the ground stage: {name: CameraPoints}
POINTS_CONFIG_KEY = "camera_points_config"  # ... with the UnprojectConfig (as a dict) they were made with
GROUND_FAILURE_FLAGS = ("no_floor", "floor_inconsistent")


def _applied(pair: Pair, ground: dict[str, np.ndarray], solved: dict[str, np.ndarray]) -> np.ndarray:
    """The pair's correction since the ground stage, source → target, where ``solved`` put the cameras."""
    return solved[pair.source] @ poses.invert(ground[pair.source]) @ ground[pair.target] @ poses.invert(solved[pair.target])


def in_parallel(fn, items: list) -> list:
    """``[fn(x) for x in items]`` on every core, in order. Worth it for the bands, where one camera's numpy
    gathers and eigen-solves overlap another's k-d tree search (small_gicp holds the GIL while it searches):
    4 HD720 cameras, both rounds, 1.42-1.52 s -> 1.07-1.24 s. Not for the pairs, whose short Python-level
    steps hold the GIL (1.67-1.77 s against 1.74 s serial), nor for the ground stage's planes."""
    if len(items) < 2:
        return [fn(x) for x in items]
    with ThreadPoolExecutor(max_workers=min(len(items), os.cpu_count() or 1)) as pool:
        return list(pool.map(fn, items))


def left_as(ctx: StageContext, name: str) -> str:
    """Where a camera the stage cannot calibrate is left: as the ground stage put it; in a run started elsewhere,
    where its initial calibration puts it relative to the reference (levelled where the ground stage could), as
    the pose graph's prior holds what no edge sees (:func:`_leave_at_initial`); the reference keeps its start."""
    if ctx.initial is None:
        return "it was left as the ground stage put it"
    if name == ctx.rig.reference:
        return "as the reference it keeps its yaw and position from the starting calibration"
    return "it was left where its initial calibration puts it relative to the reference (levelled, where the ground stage could level it)"


def _leave_at_initial(ctx: StageContext, names: list[str]) -> None:
    """In a run started elsewhere, put the cameras no edge ties where the initial calibration puts them relative
    to the reference: the pose graph's prior holds each camera's yaw and position at the initial calibration, and
    the solved rig is carried onto the reference's start (:func:`posegraph.carry_back`); so are these. Left at the
    start instead, a camera took the start file's pose without a word (the truth, as 'moved by 2.18° / 81 mm'),
    and left at its initial world pose beside a reference at its start, the rig mixed the two calibrations."""
    ref = ctx.rig.reference
    carry = posegraph.carry_back(ctx.initial.world_from_camera[ref], ctx.rig.world_from_camera[ref])
    for name in names:
        ctx.set_pose(name, carry @ ctx.initial.world_from_camera[name])


def grid_origins(config: IcpConfig) -> list[np.ndarray]:
    """The corners of the last round's voxel grids: the world's, then each offset by the finest voxel over their
    number along x and z (the floor's height in its cells stays as it is; a grid with the floor at a cell centre
    was worse)."""
    k = config.grid_samples
    return [np.array([1.0, 0.0, 1.0]) * config.band.voxel_size * j / k for j in range(k)]


def _graph_used(result: posegraph.GraphResult, accepted: list[PairOutcome]) -> frozenset[tuple[str, ...]]:
    """What a pose graph used: the pairs whose edges it kept, ``(source, target)`` (accepted by their registration,
    kept by its consistency test), and the cameras whose levelling its consistency test took out, ``(name,)``."""
    edges = {(o.pair.source, o.pair.target) for k, o in enumerate(accepted) if k not in result.rejected}
    return frozenset(edges | {(name,) for name in result.unlevelled})


def _mean_result(results: list[posegraph.GraphResult]) -> tuple[posegraph.GraphResult, dict[str, tuple[float, float]]]:
    """The first grid's result with every camera it solved at its mean pose over the grids that solved it too, and
    how far the farthest of those lay from that mean (degrees, millimetres). The uncertainties stay the first
    grid's: the grids sample the same data."""
    first = results[0]
    mean, spread = dict(first.poses), {}
    for name in first.solved:
        each = [r.poses[name] for r in results if name in r.solved]
        mean[name] = poses.mean_pose(each)
        turns, shifts = zip(*(poses.motion(mean[name], p) for p in each))
        spread[name] = (max(turns), max(shifts))
    return dataclasses.replace(first, poses=mean), spread


def _check_start(ctx: StageContext, config: IcpConfig) -> None:
    """A run started elsewhere must start in the initial calibration's world: each camera within what a refinement
    of it can move a camera (:func:`motion_bound`, the reference's lever arm included), both levelled. A start in
    another world frame (turned, or shifted by metres) was refined into that world without a word. Under
    ``--initial-rotation 1 --initial-translation 0.025``, a 6-camera corridor's own refinement, started from
    with another camera as the reference, moved cam4 171 mm from the initial calibration: the lever arm is
    that of the farthest camera, as the earlier run's reference may have been any."""
    centres = [p[:3, 3] for p in ctx.initial.world_from_camera.values()]
    for name in ctx.rig.names:
        start, initial = ctx.rig.world_from_camera[name], ctx.initial.world_from_camera[name]
        rot_deg, moved_mm = poses.motion(initial, start)
        # The earlier run may have held another camera as its reference: the lever arm of the farthest one.
        farthest = max(centres, key=lambda c: float(np.linalg.norm(c - initial[:3, 3])))
        max_rot, max_disp = motion_bound(config, initial[:3, 3], farthest)
        if rot_deg > max_rot or moved_mm > 1000.0 * max_disp:
            raise InputError(
                f"is {rot_deg:.1f}° / {moved_mm:.0f} mm from the initial calibration, more than the {max_rot:.1f}° / "
                f"{1000 * max_disp:.0f} mm a refinement of it can move this camera (--initial-rotation, --initial-translation): "
                "a calibration in another world frame?",
                file=ctx.start_source or "the starting calibration", camera=name, field="world_from_sensor",
            )


class IcpStage:
    """Register overlapping cameras on the near-floor band and solve one pose graph."""

    name: ClassVar[str] = STAGE
    requires: ClassVar[tuple[str, ...]] = ("ground",)
    summary: ClassVar[str] = (
        "near-floor ICP between overlapping cameras and one pose graph: fixes yaw and horizontal position, "
        "polishes pitch, roll and height; reference camera fixed"
    )
    Config: ClassVar[type[IcpConfig]] = IcpConfig

    def run(self, ctx: StageContext, config: IcpConfig | dict | None = None) -> StageReport:
        started = time.perf_counter()
        config = config if isinstance(config, IcpConfig) else IcpConfig.model_validate(config or {})
        report = StageReport(self.name, config=config.model_dump())
        if ctx.initial is not None:
            _check_start(ctx, config)

        ctx.progress("icp: near-floor bands")
        bands = self._bands(ctx, config, report)
        inputs = {n: self._inputs(b, config) for n, b in bands.items()}

        pairs, skipped = overlap_pairs({n: b.raw.points for n, b in bands.items()}, config.overlap)
        self._warn_isolated(ctx, report, pairs, list(bands))

        rig = ctx.rig
        ground = dict(rig.world_from_camera)
        prior = {n: 0.0 if any(f in ctx.flags.get(n, []) for f in GROUND_FAILURE_FLAGS) else 1.0 for n in rig.names}
        initial = {} if ctx.initial is None else dict(ctx.initial.world_from_camera)  # a run started elsewhere: held to it
        priors = posegraph.Priors(prior, (np.radians(config.coarse.initial_rotation_deg), config.coarse.initial_translation_m), initial)
        # Round 1 registers the bands where the ground stage put the cameras; each later round builds
        # them again where the last pose graph put them and registers every pair once more, fine stage
        # only, so each pair is measured close to where it ends up (its sampling and unseen directions too).
        # The last of several rounds does so on `grid_samples` voxel grids and takes each camera's mean pose.
        solved, outcomes, unmoved, last, spread = ground, [], set(), None, {}  # spread: over the last round's grids
        grids = (1, 1, [])  # grids averaged, grids registered, the edges (and levellings) on which they differ
        for round_ in range(1, config.rounds + 1):
            origins = grid_origins(config) if round_ > 1 and round_ == config.rounds else [None]
            measured_at, previous, before = solved, outcomes, (list(pairs), list(skipped))
            samples = []
            for k, origin in enumerate(origins):
                if round_ > 1:
                    grid = f" (voxel grid {k + 1} of {len(origins)})" if len(origins) > 1 else ""
                    ctx.progress(f"icp: near-floor bands where round {round_ - 1} put the cameras{grid}")
                    voxels = [f * config.band.voxel_size for f in config.fine.levels]
                    moved = in_parallel(lambda b: band_at(b, solved[b.name], voxels, config.band, origin), list(bands.values()))
                    inputs = {b.name: self._inputs(b, config, coarse=False) for b in moved}
                # Each grid from the same pairs: a pair one of them joins in place of a rejected one is its own.
                on_pairs, on_skipped = (pairs, skipped) if k == 0 else (list(before[0]), list(before[1]))
                samples.append(self._measure(ctx, inputs, on_pairs, on_skipped, config, previous, unmoved, ground, solved, priors, round_))
            result, outcomes, accepted = samples[0]
            # Only the grids whose pose graph used the same edges as the first's are averaged: the first grid's
            # edges are the ones reported (a corridor's cam1-cam2 at fitness 0.106 on one grid, 0.133 on the other,
            # against a limit of 0.12, moved cam1 by 5.5 mm while the report called the edge rejected).
            used = _graph_used(result, accepted)
            agreeing = [r for r, _, acc in samples if _graph_used(r, acc) == used]
            differ = sorted({d for r, _, acc in samples for d in _graph_used(r, acc) ^ used})
            result, sampled = _mean_result(agreeing) if len(agreeing) > 1 else (result, {})
            if last is not None and self._unsettled(ctx, last[0], result, round_):
                result, outcomes, accepted, skipped = last
                break
            last, spread, grids = (result, outcomes, accepted, list(skipped)), sampled, (len(agreeing), len(samples), differ)
            rounds_used = round_
            solved = result.poses
            unmoved = {n for n in rig.names if np.array_equal(solved[n], measured_at[n])}

        if result.solved and not result.converged:
            ctx.warn(
                STAGE,
                f"the pose graph did not converge in {config.graph.max_iterations} iterations: its poses and "
                "uncertainties may be off (check extreme graph settings such as very small prior stds)",
                *result.solved,
            )
        for o in outcomes:
            if not o.accepted:
                ctx.warn(STAGE, f"edge {o.pair.source} ↔ {o.pair.target} rejected: {o.reason}", o.pair.source, o.pair.target)
        for k in result.rejected:
            o = accepted[k]
            ctx.warn(
                STAGE,
                f"edge {o.pair.source} ↔ {o.pair.target} rejected: inconsistent with the other edges "
                f"(innovation {result.innovation[k]:.1f}× its 99.9 % bound)",
                o.pair.source,
                o.pair.target,
            )
        if grids[2]:
            pairs_text = ", ".join(" ↔ ".join(d) if len(d) == 2 else f"camera '{d[0]}''s levelling" for d in grids[2])
            kept = ("the first grid's poses are kept" if grids[0] == 1 else
                    f"the poses are the mean of the {grids[0]} of {grids[1]} grids that used the same edges as the first")
            ctx.warn(STAGE, f"the voxel grids of the last round disagree on which edges hold ({pairs_text}: accepted on some "
                     f"grids, rejected on others, a borderline edge); {kept}, whose edges are reported",
                     *sorted({n for d in grids[2] for n in d}))
        self._warn_levelling(ctx, report, result, ground)
        self._apply(ctx, report, result, config, bands, levelled={n for n, scale in prior.items() if scale > 0 and n not in result.unlevelled})
        for name, (turn, shift) in spread.items():
            if report.cameras.get(name, {}).get("status") == "refined":
                # How far the farthest grid's pose lay from the mean: what the voxel sampling alone moves it by.
                report.cameras[name].update({"grid_spread_deg": round(turn, 5), "grid_spread_mm": round(shift, 3)})
        if ctx.initial is not None:  # started elsewhere: what no edge ties stays where the prior holds it
            _leave_at_initial(ctx, report.failed)
        self._report_edges(report, outcomes, accepted, result, skipped)
        refined = [n for n in result.solved if report.cameras.get(n, {}).get("status") == "refined"]  # (not one tied on no axis)
        report.summary = {
            "cameras_refined": len(refined),
            "cameras_left_unchanged": [n for n in rig.names if n not in refined and n != rig.reference],
            "pairs_registered": len(outcomes),
            "pairs_accepted": len(accepted) - len(result.rejected),
            "pairs_rejected": [f"{o.pair.source}-{o.pair.target}" for o in outcomes if not o.accepted]
            + [f"{accepted[k].pair.source}-{accepted[k].pair.target}" for k in result.rejected],
            "pairs_skipped": len(skipped),
            "method": config.fine.method,
            "rounds": rounds_used,
            "grid_samples": grids[0] if spread else 1,
            "graph_iterations": result.iterations,
            "graph_converged": result.converged,
            "pair_seconds": round(sum(o.seconds for o in outcomes), 3),
        }
        report.seconds = time.perf_counter() - started
        return report

    # --- pipeline steps -----------------------------------------------------------------

    @staticmethod
    def _warn_levelling(ctx: StageContext, report: StageReport, result: posegraph.GraphResult, ground: dict[str, np.ndarray]) -> None:
        """Name each camera whose levelling the pose graph's consistency test took out, with how far its edges
        re-levelled it; and those it found inconsistent but could not judge."""
        why = ("the floor it was levelled on may not be level with theirs (a ramp, a rug, a step?), or its depth is biased")
        for name, score in result.unlevelled.items():
            tilt, _ = posegraph.tilt_residual(result.poses[name], ground[name])
            tilt_deg, height_mm = float(np.degrees(np.linalg.norm(tilt))), 1000.0 * float(result.poses[name][1, 3] - ground[name][1, 3])
            report.cameras.setdefault(name, {})["levelling_rejected"] = {
                "innovation": round(score, 2), "tilt_deg": round(tilt_deg, 4), "height_mm": round(height_mm, 2)}
            held = " (the reference: its yaw and horizontal position are held)" if name == ctx.rig.reference else ""
            ctx.warn(
                STAGE,
                f"camera '{name}': its levelling disagrees with its edges to the other cameras ({score:.1f}× the 99.9 % "
                f"bound of its pitch/roll/height prior): {why}. It is levelled by its edges instead{held}, "
                f"{tilt_deg:.2f}° and {height_mm:+.1f} mm from the ground stage's levelling",
                name,
            )
        if result.disputed:
            names = sorted(result.disputed, key=ctx.rig.names.index)
            scores = ", ".join(f"'{n}' {result.disputed[n]:.1f}×" for n in names)
            ctx.warn(
                STAGE,
                f"the levellings of {' and '.join(repr(n) for n in names)} disagree with their edges ({scores} the 99.9 % "
                f"bound of the pitch/roll/height prior): the floor one of them was levelled on may not be level with the "
                "others' (a ramp, a rug, a step?), or its depth is biased; too few cameras are levelled to tell which is "
                "wrong, so every levelling was kept and the edges between them are strained",
                *names,
            )

    @staticmethod
    def _unsettled(ctx: StageContext, previous: posegraph.GraphResult, result: posegraph.GraphResult, round_: int) -> bool:
        """Did round ``round_`` move a camera beyond what the round before left uncertain? Then it is not
        a refinement of that round but a different answer (pairs with no stable minimum), and the round
        before is kept, with a warning."""
        ratio = posegraph.surprise(previous, result.poses)
        worst = max(ratio, key=ratio.get, default=None)
        if worst is None or ratio[worst] <= 1.0:
            return False
        delta = result.poses[worst] @ poses.invert(previous.poses[worst])
        ctx.warn(
            STAGE,
            f"round {round_} moved camera '{worst}' by {poses.rotation_angle_deg(delta[:3, :3]):.2f}° / "
            f"{1000 * np.linalg.norm(result.poses[worst][:3, 3] - previous.poses[worst][:3, 3]):.0f} mm, far beyond what "
            f"round {round_ - 1} left uncertain ({ratio[worst]:.1f}× its 99.9 % bound); round {round_ - 1}'s solution was kept",
            worst,
        )
        return True

    def _measure(self, ctx: StageContext, inputs: dict[str, PairInputs], pairs: list[Pair], skipped: list[Skipped],
                 config: IcpConfig, previous: list[PairOutcome], unmoved: set[str], ground: dict[str, np.ndarray],
                 solved: dict[str, np.ndarray], priors: posegraph.Priors, round_: int):
        """Register every pair on ``inputs`` (the bands where ``solved`` puts the cameras) and solve the pose graph:
        the graph's result, every pair's outcome and the accepted ones."""
        applied_to = partial(_applied, ground=ground, solved=solved)
        outcomes = self._register(ctx, inputs, pairs, config, previous, unmoved, [applied_to(p) for p in pairs])
        self._reconnect(ctx, inputs, pairs, outcomes, skipped, config, applied_to if round_ > 1 else None)
        ctx.progress(f"icp: pose graph, round {round_} of {config.rounds}")
        accepted = [o for o in outcomes if o.accepted]
        edges = [o.edge(solved[o.pair.source], solved[o.pair.target]) for o in accepted]
        return posegraph.solve(ground, ctx.rig.reference, edges, config.graph, priors, start=solved), outcomes, accepted

    @staticmethod
    def _register(
        ctx: StageContext,
        inputs: dict[str, PairInputs],
        pairs: list[Pair],
        config: IcpConfig,
        previous: list[PairOutcome],
        unmoved: set[str],
        applied: list[np.ndarray],
    ) -> list[PairOutcome]:
        """Register every pair: the first time coarse to fine, later from where the bands are, fine only.

        A pair neither of whose cameras moved since ``previous`` keeps its
        outcome; a later round judges a pair's plausibility on the whole
        correction since the ground stage (``applied`` plus its own).

        A pair ``previous`` rejected for moving implausibly far keeps that
        outcome too: its data prefer an alignment the initial calibration
        rules out, and the fine stage started again nearby only finds another
        optimum of the same data. SUN3D's f000002 ↔ f000116 moved 8.6° / 811 mm
        in round 1; registered again it moved 5.65° / 151 mm, within the
        bound, and as f000116's only tie to the reference it turned that
        camera by 4° (1.9° → 4.3° worst error).
        """
        outcomes = []
        for k, pair in enumerate(pairs, 1):
            s, t = pair.source, pair.target
            if previous and ((s in unmoved and t in unmoved) or previous[k - 1].implausible):
                outcomes.append(previous[k - 1])
                continue
            ctx.progress(f"icp: {'refining ' if previous else ''}pair {k}/{len(pairs)}: {s} ↔ {t}")
            if previous:
                outcomes.append(register_pair(inputs[s], inputs[t], pair, config, applied=applied[k - 1],
                                              accepted_before=previous[k - 1].accepted))
            else:
                outcomes.append(register_pair(inputs[s], inputs[t], pair, config))
        return outcomes

    @staticmethod
    def _reconnect(ctx: StageContext, inputs, pairs: list[Pair], outcomes: list[PairOutcome], skipped: list[Skipped], config: IcpConfig,
                   applied_to=None) -> None:
        """Where a rejected pair left cameras apart that a pair skipped for ``max_partners`` could join, register
        those, best overlap first, until they join or none is left (in place: they move from ``skipped`` to
        ``pairs`` and ``outcomes``). ``max_partners`` saves time; it must not cost a camera its calibration.
        In a later round (``applied_to``: a pair's correction since the ground stage) fine stage only, as
        the others. A pair the pose graph's consistency test rejects is not made up for."""
        joined = Components(list(inputs), [o.pair for o in outcomes if o.accepted])
        for spare in [s for s in skipped if s.spare]:
            p = spare.pair
            if joined.root(p.source) == joined.root(p.target):
                continue
            ctx.progress(f"icp: pair {p.source} ↔ {p.target}, in place of a rejected one")
            extra = {} if applied_to is None else {"applied": applied_to(p)}
            outcome = register_pair(inputs[p.source], inputs[p.target], p, config, **extra)
            skipped.remove(spare)
            pairs.append(p)
            outcomes.append(outcome)
            if outcome.accepted:
                joined.join(p)

    @staticmethod
    def _points(ctx: StageContext, config: IcpConfig) -> dict[str, tuple[CameraPoints, UnprojectConfig | None]]:
        """Camera-frame points, the ground stage's when cached, else unprojected here, and how they were made
        (None: cached without their settings)."""
        cached = ctx.cache.get(POINTS_CACHE_KEY) or {}
        settings = ctx.cache.get(POINTS_CONFIG_KEY)
        cached_config = UnprojectConfig.model_validate(settings) if settings else None
        out: dict[str, tuple[CameraPoints, UnprojectConfig | None]] = {}
        unproject_config = UnprojectConfig(stride=config.band.stride)
        for name in ctx.rig.names:
            if name in cached:
                out[name] = (cached[name], cached_config)
            elif name in ctx.observations:
                out[name] = (unproject(ctx.rig.sensors[name], ctx.observations[name], unproject_config), unproject_config)
        return out

    def _bands(self, ctx: StageContext, config: IcpConfig, report: StageReport) -> dict[str, CameraBand]:
        """Every camera's band where the ground stage put it, judged and recorded."""
        voxels = [f * config.band.voxel_size for f in config.fine.levels]

        def again(name: str, made_with: UnprojectConfig | None):
            """The camera's points made again at another pixel stride (None: it is not known how they were made)."""
            if made_with is None or name not in ctx.observations:
                return None
            sensor, observations = ctx.rig.sensors[name], ctx.observations[name]
            return lambda stride: unproject(sensor, observations, made_with.model_copy(update={"stride": stride}))

        def build(item: tuple[str, tuple[CameraPoints, UnprojectConfig | None]]) -> CameraBand:
            name, (cam, made_with) = item
            sensor = ctx.rig.sensors[name]
            return camera_band(
                name, cam, sensor.intrinsics, ctx.rig.world_from_camera[name], voxels, config.band, sensor.baseline_m or ZED_BASELINE_M,
                stride=made_with.stride if made_with is not None else 1, unproject_at=again(name, made_with),
            )

        bands: dict[str, CameraBand] = {}
        for band in in_parallel(build, list(self._points(ctx, config).items())):
            name = band.name
            finest = band.levels[-1]
            report.cameras[name] = {
                "band_points": int(len(band.raw.points)),
                "voxels": int(len(finest)),
                "vertical_voxels": int((~finest.is_floor).sum()),
                "floor_voxels_kept": int(finest.is_floor.sum()),
            }
            if len(finest) < config.band.min_points:
                ctx.warn(
                    STAGE,
                    f"camera '{name}' has only {len(finest)} usable points in the near-floor band "
                    f"(need {config.band.min_points}); {left_as(ctx, name)}",
                    name,
                )
                ctx.flag(name, "icp_no_band")
                report.cameras[name]["status"] = "no_band"
                continue
            bands[name] = band
        missing = [n for n in ctx.rig.names if n not in report.cameras]
        for name in missing:
            ctx.warn(STAGE, f"camera '{name}' has no depth; {left_as(ctx, name)}", name)
            report.cameras[name] = {"status": "no_depth"}
        return bands

    @staticmethod
    def _inputs(band: CameraBand, config: IcpConfig, coarse: bool = True) -> PairInputs:
        return PairInputs(band, [Level(c) for c in band.levels], coarse_inputs(band.raw.points, band.center, config.coarse) if coarse else None)

    @staticmethod
    def _warn_isolated(ctx: StageContext, report: StageReport, pairs: list[Pair], names: list[str]) -> None:
        for name, others in partners(pairs, names).items():
            if not others:
                ctx.warn(
                    STAGE,
                    f"camera '{name}' shares no near-floor area with any other camera; {left_as(ctx, name)}",
                    name,
                )
                ctx.flag(name, "icp_no_overlap")
                report.cameras[name]["status"] = "no_overlap"

    @staticmethod
    def _apply(ctx: StageContext, report: StageReport, result: posegraph.GraphResult, config: IcpConfig, bands, levelled) -> None:
        g = config.graph
        ref = ctx.rig.reference
        levelling = np.array(g.levelling_variance)
        relative = posegraph.relative_covariance(result, ref, {n: levelling for n in levelled})
        ctx.uncertainty[ref] = {"rotation_deg": [0.0, 0.0, 0.0], "translation_mm": [0.0, 0.0, 0.0]}
        report.cameras.setdefault(ref, {})["status"] = "reference"
        for name in result.solved:
            tied = np.sqrt(np.clip(np.diag(result.tied[name]), 0.0, None))  # what the edges alone tie to the reference
            weak = [a for a, s in zip(("rx", "ry", "rz"), np.degrees(tied[:3])) if s > g.observed_max_rotation_deg]
            weak += [a for a, s in zip(("tx", "ty", "tz"), 1000.0 * tied[3:]) if s > g.observed_max_translation_mm]
            if len(weak) == len(AXES):
                # Tied on no axis, a camera is only pulled about by weak edges (a camera with wrong intrinsics moved
                # 4.4° / 97 mm by one, from 1.35° off to 4.9°, and was called "no better than that calibration").
                ctx.flag(name, "icp_unconnected")
                report.failed.append(name)
                report.cameras.setdefault(name, {})["status"] = "unconnected"
                ctx.warn(
                    STAGE,
                    f"camera '{name}': the accepted edges tie it to the reference '{ref}' on no axis (every std beyond "
                    f"{g.observed_max_rotation_deg:g}° / {g.observed_max_translation_mm:g} mm); {left_as(ctx, name)}",
                    name,
                )
                continue
            before = ctx.rig.world_from_camera[name]
            after = result.poses[name]
            ctx.set_pose(name, after)
            std = np.sqrt(np.clip(np.diag(relative[name]), 0.0, None))
            rot_std = np.degrees(std[:3])
            trans_std = 1000.0 * std[3:]
            ctx.uncertainty[name] = {
                "rotation_deg": [float(f"{v:.4g}") for v in rot_std],
                "translation_mm": [float(f"{v:.4g}") for v in trans_std],
            }
            delta = after @ poses.invert(before)
            entry = report.cameras.setdefault(name, {})
            entry.update(
                {
                    "status": "refined",
                    "correction_deg": round(poses.rotation_angle_deg(delta[:3, :3]), 5),
                    "yaw_correction_deg": round(poses.yaw_deg(after[:3, :3]) - poses.yaw_deg(before[:3, :3]), 5),
                    "centre_moved_mm": [round(float(v), 3) for v in 1000.0 * (after[:3, 3] - before[:3, 3])],
                    "std_rotation_deg": ctx.uncertainty[name]["rotation_deg"],
                    "std_translation_mm": ctx.uncertainty[name]["translation_mm"],
                }
            )
            if weak:
                entry["unobserved"] = weak
                ctx.flag(name, "icp_partially_observed")
                std = dict(zip(AXES, [*ctx.uncertainty[name]["rotation_deg"], *ctx.uncertainty[name]["translation_mm"]]))
                stated = ", ".join(f"{a} {std[a]:.2f}°" if a[0] == "r" else f"{a} {std[a]:.0f} mm" for a in weak)
                ctx.warn(
                    STAGE,
                    f"camera '{name}': no accepted edge ties its {', '.join(weak)} (world axes) to the reference "
                    f"'{ctx.rig.reference}'; along these only the initial calibration's prior holds it, so it is no "
                    f"better than that calibration (σ {stated})",
                    name,
                )
        for name in result.unconnected:
            if name not in bands or report.cameras.get(name, {}).get("status") in ("no_band", "no_depth", "no_overlap"):
                if name in bands:
                    ctx.flag(name, "icp_unconnected")
                continue
            ctx.flag(name, "icp_unconnected")
            report.failed.append(name)
            report.cameras[name]["status"] = "unconnected"
            ctx.warn(
                STAGE,
                f"camera '{name}' is not connected to the reference '{ref}' through accepted edges; {left_as(ctx, name)}",
                name,
            )
        for name, entry in report.cameras.items():
            if entry.get("status") in ("no_band", "no_depth", "no_overlap") and name not in report.failed and name != ref:
                report.failed.append(name)

    @staticmethod
    def _report_edges(report: StageReport, outcomes: list[PairOutcome], accepted, result, skipped: list[Skipped]) -> None:
        graph = {id(o): k for k, o in enumerate(accepted)}
        for o in outcomes:
            entry = o.to_json()
            if id(o) in graph:
                k = graph[id(o)]
                entry["graph_weight"] = round(float(result.edge_weights[k]), 4)
                entry["graph_chi"] = None if np.isnan(result.edge_chi2[k]) else round(float(result.edge_chi2[k]), 4)
                entry["innovation"] = None if np.isnan(result.innovation[k]) else round(float(result.innovation[k]), 4)
                if k in result.rejected:
                    entry["status"] = "rejected"
                    entry["reason"] = "inconsistent with the other edges (pose-graph innovation test)"
            report.edges.append(entry)
        for p, reason, _ in skipped:
            report.edges.append(
                {"source": p.source, "target": p.target, "status": "skipped", "reason": reason, "overlap": round(p.overlap, 4)}
            )
