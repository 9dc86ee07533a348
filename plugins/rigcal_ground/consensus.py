"""Which plane is the floor: near-horizontal, large, the lowest, and the one the rig agrees on.

Heights are compared in the initial world frame at each camera's own XZ
position, where a tilt error of the initial calibration does not move the
plane: only its height error (a few cm for ArUco) does. A wall is rejected
because it is not horizontal; a table top because it is higher than the floor
this camera or the others see.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rigcal import poses

from .config import FloorChoiceConfig
from .plane import PlaneFit


@dataclass(frozen=True)
class FloorCandidate:
    """A horizontal plane one camera sees, placed in the initial world frame."""

    fit: PlaneFit
    tilt_deg: float  # angle of its normal to +Y in the initial world frame
    height_m: float  # world height of the plane straight below the camera centre


@dataclass
class FloorChoice:
    """The rig's floor: its height and each camera's view of it, or why a camera has none."""

    height_m: float | None  # consensus floor height in the initial world frame
    floors: dict[str, FloorCandidate] = field(default_factory=dict)
    no_floor: list[str] = field(default_factory=list)  # no horizontal, large plane at all
    inconsistent: dict[str, float] = field(default_factory=dict)  # camera → offset (m) of its nearest candidate


def floor_candidates(
    fits: list[PlaneFit], world_from_camera: np.ndarray, config: FloorChoiceConfig
) -> list[FloorCandidate]:
    """The near-horizontal planes below the camera, lowest first, one per surface."""
    rotation, centre = world_from_camera[:3, :3], world_from_camera[:3, 3]
    candidates = []
    for fit in fits:
        normal_world = rotation @ fit.plane.normal  # points toward the camera: +Y for a floor below it
        tilt = poses.angle_between_deg(normal_world, poses.UP)
        if tilt <= config.max_tilt_deg:
            height = centre[1] - fit.plane.offset / normal_world[1]
            candidates.append(FloorCandidate(fit, tilt, float(height)))
    merged: list[FloorCandidate] = []
    for cand in sorted(candidates, key=lambda c: c.height_m):
        if merged and cand.height_m - merged[-1].height_m < config.merge_distance_m:
            if cand.fit.inliers > merged[-1].fit.inliers:
                merged[-1] = cand
            continue
        merged.append(cand)
    return merged


def choose_floor(candidates: dict[str, list[FloorCandidate]], config: FloorChoiceConfig) -> FloorChoice:
    """One floor for the rig: the lowest of the cameras' own floors (their lowest planes) that enough cameras see.

    Each camera proposes its lowest plane. The rig's floor is the lowest
    proposal that at least ``min_support`` of the cameras see a plane at, so a
    camera that sees only a table top (or a spurious plane below the floor)
    cannot move it; then every camera takes its plane nearest that height.
    """
    proposals = [min(c.height_m for c in cands) for cands in candidates.values() if cands]
    if not proposals:
        return FloorChoice(None, no_floor=list(candidates))
    support = {h: len(_supporters(candidates, h, config)) for h in proposals}
    viable = [h for h in proposals if support[h] >= config.min_support * len(proposals)]
    reference = min(viable) if viable else min(proposals, key=lambda h: (-support[h], h))
    chosen = _nearest(candidates, reference, config)
    reference = float(np.median([c.height_m for c in chosen.values()]))
    chosen = _nearest(candidates, reference, config)
    choice = FloorChoice(reference, chosen)
    for name, cands in candidates.items():
        if not cands:
            choice.no_floor.append(name)
        elif name not in chosen:
            nearest = min(cands, key=lambda c: abs(c.height_m - reference))
            choice.inconsistent[name] = nearest.height_m - reference
    return choice


def _supporters(candidates: dict[str, list[FloorCandidate]], height: float, config: FloorChoiceConfig) -> set[str]:
    tolerance = config.height_tolerance_m
    return {name for name, cands in candidates.items() if any(abs(c.height_m - height) <= tolerance for c in cands)}


def _nearest(
    candidates: dict[str, list[FloorCandidate]], height: float, config: FloorChoiceConfig
) -> dict[str, FloorCandidate]:
    chosen = {}
    for name, cands in candidates.items():
        near = [c for c in cands if abs(c.height_m - height) <= config.height_tolerance_m]
        if near:
            chosen[name] = min(near, key=lambda c: abs(c.height_m - height))
    return chosen
