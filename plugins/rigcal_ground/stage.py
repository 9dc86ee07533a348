"""The ground stage: level every camera on the floor it sees.

unproject → RANSAC planes per camera → weighted refit → floor candidates →
consensus floor → correct pitch, roll and height (no turn about the vertical, XZ untouched).
"""

from __future__ import annotations

import time
from typing import ClassVar

import numpy as np

from rigcal import poses
from rigcal.errors import CalibrationError
from rigcal.stages import StageContext, StageReport
from rigcal.unproject import CameraPoints

from .config import GroundConfig
from .consensus import FloorCandidate, FloorChoice, choose_floor, floor_candidates
from .levelling import level
from .normals import grid_normals
from .plane import Plane, PlaneFit, PlanePoints, find_planes
from .points import camera_points, camera_seed, subsample

FLOOR_CACHE_KEY = "floor"  # {name: Plane}: the floor in the camera frame, normal toward the camera


class GroundStage:
    """Fix each camera's pitch, roll and height from the floor; leave yaw and XZ to the ICP stage."""

    name: ClassVar[str] = "ground"
    requires: ClassVar[tuple[str, ...]] = ()
    summary: ClassVar[str] = "level every camera on the floor: pitch, roll and height (no turn about the vertical, XZ untouched)"
    Config: ClassVar[type[GroundConfig]] = GroundConfig

    def run(self, ctx: StageContext, config: GroundConfig | None = None) -> StageReport:
        started = time.perf_counter()
        config = GroundConfig.model_validate(config or {}) if not isinstance(config, GroundConfig) else config

        ctx.progress("ground: unprojecting depth")
        clouds = camera_points(ctx, config.unproject)

        ctx.progress("ground: finding planes")
        found = {name: self._planes(ctx, name, clouds.get(name), config) for name in ctx.rig.names}
        planes = {name: fits for name, (fits, _) in found.items()}
        normals = {name: kind for name, (_, kind) in found.items()}

        # Floor candidates are judged in the initial world frame (horizontal, lowest, agreed).
        candidates = {
            name: floor_candidates(fits, ctx.rig.world_from_camera[name], config.floor) for name, fits in planes.items()
        }
        choice = choose_floor(candidates, config.floor)

        report = StageReport(self.name, config=config.model_dump(mode="json"))
        self._report_failures(ctx, report, choice, candidates, normals, config)
        if not choice.floors:
            raise CalibrationError(
                "no camera sees a usable floor: " + "; ".join(_failure_reason(n, choice) for n in ctx.rig.names)
            )

        ctx.progress("ground: levelling cameras")
        ref = ctx.rig.reference
        ref_before = (ctx.rig.world_from_camera[ref], None if ctx.initial is None else ctx.initial.world_from_camera[ref])
        floors: dict[str, Plane] = {}
        for name, floor in choice.floors.items():
            levelled, correction = level(ctx.rig.world_from_camera[name], floor.fit.plane)
            ctx.set_pose(name, levelled)
            ctx.correct_initial(name, lambda pose: level(pose, floor.fit.plane)[0])
            floors[name] = floor.fit.plane
            report.cameras[name] = {
                "status": "levelled",
                "correction": correction.to_json(),
                "height_above_floor_m": round(floor.fit.plane.offset, 6),
                "floor": _fit_json(floor.fit, floor),
                "candidates": len(candidates[name]),
                "normals": normals[name],
            }
        ctx.cache[FLOOR_CACHE_KEY] = floors
        if ref in floors or ctx.initial is not None:
            _keep_relative_to_the_reference(ctx, report.failed, ref_before)

        report.summary = _summary(report, choice)
        report.seconds = time.perf_counter() - started
        return report

    @staticmethod
    def _planes(ctx: StageContext, name: str, cloud: CameraPoints | None, config: GroundConfig) -> tuple[list[PlaneFit], str]:
        """The planes one camera sees that face about the initial up, largest first; and how its normals were
        taken ("central", or "one-sided" where holes left too few points both neighbours)."""
        if cloud is None or len(cloud) < 3:
            return [], "central"
        seed = camera_seed(config.seed, name)
        rng = np.random.default_rng(seed)
        intrinsics = ctx.rig.sensors[name].intrinsics
        normals, kind = grid_normals(cloud.points, intrinsics, config.unproject.stride, config.planes.normal_step), "central"
        if np.isnan(normals[:, 0]).mean() > config.planes.one_sided_above:  # scattered holes: most points lack a neighbour
            normals = grid_normals(cloud.points, intrinsics, config.unproject.stride, config.planes.normal_step, one_sided=True)
            kind = "one-sided"
        fitted = subsample(PlanePoints(cloud.points, cloud.sigma, normals), config.planes.fit_points, rng)
        up = poses.up_in_camera(ctx.rig.world_from_camera[name])
        return find_planes(fitted, up, config.planes, rng, seed), kind

    @staticmethod
    def _report_failures(
        ctx: StageContext, report: StageReport, choice: FloorChoice, candidates: dict[str, list[FloorCandidate]],
        normals: dict[str, str], config: GroundConfig,
    ) -> None:
        for name in choice.no_floor:
            _leave_unchanged(
                ctx, report, name, "no_floor",
                f"camera '{name}' sees no usable floor ({_no_floor_reason(ctx, name, config)}); "
                "it is not levelled and keeps its initial pose relative to the reference",
                candidates=0,
                normals=normals[name],
            )
        for name, offset in choice.inconsistent.items():
            _leave_unchanged(
                ctx, report, name, "floor_inconsistent",
                f"camera '{name}' sees a horizontal surface {offset * 100:+.0f} cm from the floor the other "
                "cameras agree on (a table top or a step?) and no floor; it is not levelled and keeps its initial pose "
                "relative to the reference",
                offset_from_consensus_m=round(offset, 4),
                candidates=len(candidates[name]),
                normals=normals[name],
            )


def _keep_relative_to_the_reference(ctx: StageContext, names: list[str], ref_before: tuple[np.ndarray, np.ndarray | None]) -> None:
    """Put the cameras the stage could not level where their initial calibration puts them relative to the reference:
    moved as the reference's levelling moved the reference. Left in the marker world beside a levelled reference, a
    camera with no floor came out 0.41° / 51 mm from its initial pose relative to the rig, 'left unchanged'. In a run
    started elsewhere (``ctx.initial``), that is relative to where the reference starts, as the ICP stage leaves
    such a camera (a start from an earlier refinement left one at that start, 0.83° / 127 mm from it)."""
    ref = ctx.rig.reference
    if ctx.initial is None:
        held = {**ctx.rig.world_from_camera, ref: ref_before[0]}  # (the unlevelled cameras are where they were)
    else:
        carry_initial = ctx.initial.world_from_camera[ref] @ poses.invert(ref_before[1])
        for name in names:
            ctx.correct_initial(name, lambda pose: carry_initial @ pose)
        held = ctx.initial.world_from_camera
    for name in names:
        ctx.set_pose(name, ctx.rig.world_from_camera[ref] @ poses.invert(held[ref]) @ held[name])


def _leave_unchanged(ctx: StageContext, report: StageReport, name: str, status: str, why: str, **figures) -> None:
    """A camera the stage cannot level: warned about by name, flagged, listed as failed, not moved."""
    ctx.warn("ground", why, name)
    ctx.flag(name, status)
    report.failed.append(name)
    report.cameras[name] = {"status": status, **figures}


def _fit_json(fit: PlaneFit, candidate: FloorCandidate) -> dict:
    return {
        "normal": [round(float(v), 9) for v in fit.plane.normal],
        "offset_m": round(fit.plane.offset, 6),
        "inliers": fit.inliers,
        "points": fit.points,
        "rms_mm": round(fit.rms_mm, 3),
        "normal_sigma_deg": round(fit.normal_sigma_deg, 6),
        "offset_sigma_mm": round(fit.offset_sigma_mm, 4),
        "noise_scale": round(fit.scale, 4),
        "initial_tilt_deg": round(candidate.tilt_deg, 4),
        "initial_height_m": round(candidate.height_m, 4),
    }


def _summary(report: StageReport, choice: FloorChoice) -> dict:
    levelled = [c for c in report.cameras.values() if c["status"] == "levelled"]
    return {
        "levelled": len(levelled),
        "failed": list(report.failed),
        "initial_floor_height_m": round(choice.height_m, 4),
        "max_tilt_correction_deg": round(max(c["correction"]["tilt_deg"] for c in levelled), 4),
        "max_height_correction_mm": round(max(abs(c["correction"]["height_mm"]) for c in levelled), 2),
        "max_floor_rms_mm": round(max(c["floor"]["rms_mm"] for c in levelled), 3),
        "max_normal_sigma_deg": round(max(c["floor"]["normal_sigma_deg"] for c in levelled), 6),
    }


def _no_floor_reason(ctx: StageContext, name: str, config: GroundConfig) -> str:
    """Why a camera has no floor: no depth it may use (its confidence, most often), or no floor in what it uses."""
    obs = ctx.observations.get(name)
    if obs is None or not obs.valid.any():
        return "it has no valid depth"
    limit = config.unproject.max_confidence
    if obs.confidence is not None and not (obs.confidence[obs.valid] <= limit).any():
        return (f"every pixel with depth has a confidence above max_confidence {limit:g} (ZED: lower is more trustworthy), "
                "so none is used")
    return "no large, near-horizontal surface below it"


def _failure_reason(name: str, choice: FloorChoice) -> str:
    if name in choice.inconsistent:
        return f"'{name}' (its horizontal surface disagrees with the others)"
    return f"'{name}' (no large near-horizontal surface below it)"
