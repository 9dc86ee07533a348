"""One camera pair: coarse → fine → what it can see → accepted or rejected, and why.

The pair's result is a world correction ``C`` moving the source camera's band
onto the target's, restricted to the directions the pair observes, and the
information of that correction for the pose graph. A pair is rejected (with
the reason in words) when it matched too little, sees nothing, or moved far
beyond what the initial calibration could be wrong by.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import numpy as np

from rigcal import poses

from .band import CameraBand
from .coarse import CoarseInputs, CoarseResult, coarse_align
from .config import IcpConfig
from .correction import log_about, motion_of, project_about
from .fine import FineResult, Level, fills, match, refine
from .information import AXES, Observability, bias_shift, edge_information
from .overlap import Pair
from .posegraph import Edge


@dataclass(frozen=True)
class Rejection:
    """Why a pair must not be trusted: ``kind`` for the program, ``text`` for the person reading the warning."""

    kind: Literal["overlap", "unconstrained", "moved"]
    text: str


@dataclass
class PairInputs:
    """A camera prepared once for all of its pairs."""

    band: CameraBand
    levels: list[Level]
    coarse: CoarseInputs | None  # None: no coarse stage (a later round)


@dataclass
class PairOutcome:
    pair: Pair
    rejection: Rejection | None
    correction: np.ndarray  # world correction, source → target, observable part only
    center: np.ndarray
    information: np.ndarray
    observability: Observability
    coarse: CoarseResult | None
    fine: FineResult
    source_center: np.ndarray
    seconds: float

    @property
    def accepted(self) -> bool:
        return self.rejection is None

    @property
    def reason(self) -> str | None:
        return None if self.rejection is None else self.rejection.text

    @property
    def implausible(self) -> bool:
        """Rejected because it moved further than the initial calibration can be wrong by."""
        return self.rejection is not None and self.rejection.kind == "moved"

    def edge(self, world_from_source: np.ndarray, world_from_target: np.ndarray) -> Edge:
        """The pose-graph edge: measured ``target_from_source`` with this pair's information."""
        measurement = poses.invert(world_from_target) @ self.correction @ world_from_source
        return Edge(self.pair.source, self.pair.target, measurement, self.information, self.center, world_from_target)

    def to_json(self) -> dict:
        m = self.fine.matches
        obs = self.observability
        rot_deg, disp_m = motion_of(self.correction, self.source_center)
        xi = log_about(self.correction, self.center)
        return {
            "source": self.pair.source,
            "target": self.pair.target,
            "status": "accepted" if self.accepted else "rejected",
            "reason": self.reason,
            "fitness": round(m.fitness, 4),
            "rmse_mm": round(1000.0 * m.rmse, 3),
            "overlap": round(self.pair.overlap, 4),
            "matched_fraction": round(m.overlap, 4),
            "inliers": int(m.inlier.sum()),
            "chi2": round(m.chi2, 4),
            "observable": obs.seen,
            "unobservable": [a for a in AXES if a not in obs.seen],
            "eigenvalues": [float(f"{v:.4g}") for v in obs.eigenvalues],
            "information_std": _std_json(self.information),
            "axis_visibility": {a: round(float(v), 3) for a, v in zip(AXES, obs.axis_visibility)},
            "correction": {
                "rotation_deg": round(rot_deg, 5),
                "translation_mm": round(1000.0 * disp_m, 3),
                "about_overlap_deg": [round(float(v), 5) for v in np.degrees(xi[:3])],
                "about_overlap_mm": [round(float(v), 3) for v in 1000.0 * xi[3:]],
                "center_m": [round(float(v), 4) for v in self.center],
            },
            "coarse": None
            if self.coarse is None
            else {
                "thresholds_m": [round(t, 4) for t in self.coarse.thresholds],
                "used": self.coarse.used,
                "pass_undone": self.coarse.rejected_pass,
            },
            "fine_iterations": self.fine.iterations,
            "seconds": round(self.seconds, 3),
        }


def _std_json(info: np.ndarray) -> dict:
    """Per-axis std implied by the edge information (None along unobserved axes)."""
    cov = np.linalg.pinv(info, rcond=1e-12, hermitian=True)
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    seen = np.diag(info) > 0
    return {
        "rotation_deg": [round(float(np.degrees(v)), 5) if ok else None for v, ok in zip(std[:3], seen[:3])],
        "translation_mm": [round(float(1000 * v), 3) if ok else None for v, ok in zip(std[3:], seen[3:])],
    }


def overlap_center(source: Level, target: Level, transform: np.ndarray, reach: float) -> np.ndarray:
    """Centroid of the source points that have a target point within ``reach``."""
    pts = poses.transform_points(transform, source.cloud.points)
    _, dist = target.index.nearest(pts)
    near = dist < reach
    return pts[near].mean(axis=0) if near.any() else pts.mean(axis=0)


def register_pair(
    source: PairInputs,
    target: PairInputs,
    pair: Pair,
    config: IcpConfig,
    applied: np.ndarray | None = None,
    accepted_before: bool = False,
) -> PairOutcome:
    """Align ``source`` onto ``target`` and judge the result.

    The coarse stage runs when both inputs carry its data (the first round);
    the fine stage starts from its result or where the bands are, and what the
    pair cannot see does not move. ``applied`` is the correction earlier
    rounds already made to the pair (source band relative to the target's, in
    the bands' frame): the pair is judged on the whole of it. A pair
    ``accepted_before`` (by the round before) is rejected for its overlap only
    below :data:`KEPT_OVERLAP` of the limits.
    """
    started = time.perf_counter()
    max_rot, max_disp = motion_bound(config, source.band.center, target.band.center)

    def plausible(transform: np.ndarray) -> bool:
        rot, disp = motion_of(transform, source.band.center)
        return rot <= max_rot and disp <= max_disp

    initial = np.eye(4)
    coarse = None
    if config.coarse.enabled and source.coarse is not None and target.coarse is not None:
        coarse = coarse_align(source.coarse, target.coarse, config.coarse, plausible=plausible)
    if coarse is not None and not _moves_beyond(source.levels[0], coarse.transformation, config.fine.max_correspondence[0]):
        initial = coarse.transformation  # both starts lie in the fine stage's basin: one refinement will do
    center, fine = _fine_from(source, target, initial, config)
    if coarse is not None and initial is not coarse.transformation:
        # The coarse result is a hypothesis, not a given: on repetitive real structure (chair and table
        # legs) it can slide into a wrong basin that matches better than the start did. As it moved the
        # band further than the fine stage's gate (median point), refine from both and keep the one
        # whose converged alignment agrees better, judged within one and a half finest voxels (a wrong
        # basin a few centimetres off still scores well under the wider matching gate) -- unless the
        # fine stage already converged to within a finest voxel of the coarse result, whose refinement
        # then nearly always ends where this one did (the furnished room's 4 such pairs 0.03-0.65 mm
        # apart; one of the bare room's from 3°/10 cm, 13.8 mm from it, 11 mm apart).
        finest = (source.levels[-1], target.levels[-1])
        coarse.used = False
        if _moves_beyond(finest[0], poses.invert(fine.transformation) @ coarse.transformation, finest[0].cloud.voxel_size):
            coarse_center, coarse_fine = _fine_from(source, target, coarse.transformation, config)
            gate = 1.5 * finest[1].cloud.voxel_size
            coarse.used = alignment_score(*finest, coarse_fine.transformation, gate, config) > alignment_score(
                *finest, fine.transformation, gate, config
            )
            if coarse.used:
                initial, center, fine = coarse.transformation, coarse_center, coarse_fine
    obs = fine.observability
    m = fine.matches
    shift = config.edges.bias_coherence * bias_shift(m.jacobians, m.weights, m.bias, obs)
    info = edge_information(m.hessian, obs, m.chi2, config.edges, shift)
    correction = project_about(fine.transformation, center, obs.projector)  # what the pair cannot see does not move
    overlap = KEPT_OVERLAP if accepted_before else 1.0
    if applied is None:
        rejection = judge(fine, obs, correction, source.band.center, target.band.center, config, overlap)
    else:
        # The whole correction since the first round, as far as this pair sees it: what the pose
        # graph moved along directions the pair cannot see (a chain's unobserved offset) is not its claim.
        first_center = poses.transform_points(poses.invert(applied), source.band.center[None])[0]
        whole = project_about(correction @ applied, center, obs.projector)
        rejection = judge(fine, obs, whole, first_center, target.band.center, config, overlap)

    return PairOutcome(
        pair, rejection, correction, center, info, obs, coarse, fine, source.band.center, time.perf_counter() - started
    )


def _moves_beyond(level: Level, transform: np.ndarray, distance: float) -> bool:
    """Does ``transform`` move the band's points by more than ``distance`` (median)?"""
    pts = level.cloud.points
    return len(pts) > 0 and bool(np.median(np.linalg.norm(poses.transform_points(transform, pts) - pts, axis=1)) > distance)


def _fine_from(source: PairInputs, target: PairInputs, initial: np.ndarray, config: IcpConfig) -> tuple[np.ndarray, FineResult]:
    """The overlap's centre (on the coarsest level both bands fill, the finest if none does) and the fine
    stage's result, started at ``initial``."""
    levels = list(zip(source.levels, target.levels))
    k = next((i for i, pair in enumerate(levels) if fills(*pair)), len(levels) - 1)
    gates = config.fine.max_correspondence
    center = overlap_center(*levels[k], initial, gates[min(k, len(gates) - 1)])
    return center, refine(source.levels, target.levels, initial, center, config.fine, config.edges)


def motion_bound(config: IcpConfig, source_center: np.ndarray, target_center: np.ndarray) -> tuple[float, float]:
    """Largest plausible correction of a pair: rotation (degrees), displacement of the source camera (metres).

    Each camera can be wrong by up to the coarse section's initial uncertainty,
    and the two errors can point opposite ways, so the pair's correction can
    reach twice that; the target's rotation error also moves the source by its
    lever arm.
    """
    c, e = config.coarse, config.edges
    baseline = float(np.linalg.norm(np.asarray(source_center) - np.asarray(target_center)))
    max_rot = e.max_motion_factor * 2.0 * c.initial_rotation_deg
    max_disp = e.max_motion_factor * (2.0 * c.initial_translation_m + np.radians(c.initial_rotation_deg) * baseline)
    return float(max_rot), float(max_disp)


def alignment_score(source: Level, target: Level, transform: np.ndarray, gate: float, config: IcpConfig) -> float:
    """How much vertical structure a correction brings into agreement (the floor agrees almost anyway)."""
    m = match(source.cloud, target, transform, np.zeros(3), gate, config.fine, scale=None)
    vertical = ~target.cloud.is_floor[m.target]
    u = np.abs(m.residuals[vertical]) / gate
    return float(np.sum(np.clip(1.0 - u * u, 0.0, None) ** 2))


# A pair the round before accepted is measured again close to where it agreed, and its overlap figures then move
# with the voxel sampling alone (a corridor's cam1-cam2: fitness 0.172 in round 1, 0.148 and 0.198 on the last
# round's two grids, half a voxel apart; rejected on the first at 0.15, it left four cameras untied along the
# corridor, 119 mm off instead of 13 mm): it is rejected for its overlap only below this share of the limits.
KEPT_OVERLAP = 0.85


def judge(fine: FineResult, obs: Observability, correction: np.ndarray, source_center, target_center, config: IcpConfig,
          overlap: float = 1.0) -> Rejection | None:
    """Why the pair must not be trusted; None when it can be. ``overlap`` scales the overlap limits."""
    m, e = fine.matches, config.edges
    inliers = int(m.inlier.sum())
    if inliers < overlap * e.min_inliers:
        return Rejection("overlap", f"too little overlap: {inliers} inlier matches (need {overlap * e.min_inliers:.0f})")
    if m.fitness < overlap * e.min_fitness:
        return Rejection("overlap", f"too little overlap: fitness {m.fitness:.3f} (need {overlap * e.min_fitness:.3f})")
    if obs.rank == 0:
        return Rejection("unconstrained", "the overlap constrains no direction")
    rot_deg, disp_m = motion_of(correction, source_center)
    max_rot, max_disp = motion_bound(config, source_center, target_center)
    if rot_deg > max_rot:
        return Rejection("moved", f"moved {rot_deg:.2f}° (more than {max_rot:.2f}° the initial calibration can be wrong by)")
    if disp_m > max_disp:
        return Rejection("moved", f"moved {1000 * disp_m:.0f} mm (more than {1000 * max_disp:.0f} mm the initial calibration can be wrong by)")
    return None
