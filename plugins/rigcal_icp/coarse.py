"""Coarse alignment: KISS-ICP point-to-point on a coarse grid, adaptive threshold.

Uses kiss-icp's own ``VoxelHashMap``, ``Registration`` and adaptive threshold
as a library (no KISSConfig), straight from its C++ binding: the Python
wrappers around the same three classes import kiss-icp's configuration and
pydantic-settings, 0.2-0.27 s of every run here. After the ground stage only yaw and XZ can be
badly wrong, and only what stands on the floor can fix them: the band's
vertical structure (wall bottoms, baseboards, legs, box sides) is dropped onto
the floor plane, which turns the band into a 2-D "scan" of outlines, the kind
of data KISS-ICP was made for. The flat point sets keep pitch, roll and height
stiff (any tilt lifts points out of the plane) and leave yaw and XZ to the
matching; the floor itself, which cannot help and whose nearest-point matches
resist sliding, stays out.

The threshold σ starts from the initial uncertainty of the pair, measured the
way KISS measures a model deviation (translation + 2·max_range·sin(θ/2)); each
pass searches correspondences up to 3σ with a Geman-McClure kernel of σ/3,
then feeds its correction back to the adaptive threshold, exactly as KISS does
between scans. KISS finds matches in the 27 voxels around a point, so the map
voxel bounds the reach of a pass: the passes go from a coarse map voxel to a
finer one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .band import voxel_average
from .config import CoarseConfig


@dataclass
class CoarseResult:
    transformation: np.ndarray  # world correction, source band → target band
    thresholds: list[float]  # σ used by each pass, metres
    source_points: int
    rejected_pass: int | None = None  # 1-based pass whose implausible result was undone
    used: bool = True  # False when the fine stage started from the identity instead


def pair_model_error(config: CoarseConfig, max_range: float) -> float:
    """KISS's model error of the pair's initial uncertainty (both cameras uncertain)."""
    theta = np.sqrt(2.0) * np.radians(config.initial_rotation_deg)
    trans = np.sqrt(2.0) * config.initial_translation_m
    return float(trans + 2.0 * max_range * np.sin(theta / 2.0))


def flatten_vertical(points: np.ndarray, floor_y: float, min_height: float) -> np.ndarray:
    """Band points standing above the floor, dropped onto the floor plane (y = floor)."""
    above = points[points[:, 1] > floor_y + min_height].copy()
    above[:, 1] = floor_y
    return above


@dataclass
class CoarseInputs:
    """One camera's points for every coarse pass: as a map (target) and as a source."""

    maps: list[np.ndarray]
    sources: list[np.ndarray]
    center: np.ndarray


def coarse_inputs(points: np.ndarray, center: np.ndarray, config: CoarseConfig, floor_y: float = 0.0) -> CoarseInputs:
    """Flatten and voxelise a camera's band once for all the pairs it takes part in."""
    flat = flatten_vertical(points, floor_y, config.min_height_m)
    maps, sources = [], []
    for voxel in config.voxel_sizes:
        maps.append(voxel_average(flat, np.zeros(len(flat)), min(config.map_spacing_m, 0.5 * voxel))[0])
        sources.append(voxel_average(flat, np.zeros(len(flat)), config.source_voxel_factor * voxel)[0])
    return CoarseInputs(maps, sources, np.asarray(center, dtype=float))


def coarse_align(
    source: CoarseInputs,
    target: CoarseInputs,
    config: CoarseConfig,
    initial: np.ndarray | None = None,
    plausible=None,
) -> CoarseResult:
    """World correction bringing the source camera's band onto the target's.

    ``plausible(transform) -> bool`` says whether a correction is within what
    the initial calibration can be wrong by; a pass that leaves it (KISS
    sliding along a corridor, say) is undone and the passes stop there.
    """
    from kiss_icp.pybind import kiss_icp_pybind as kiss

    estimate = np.eye(4) if initial is None else np.array(initial, dtype=float)
    if not len(source.sources[0]) or not len(target.maps[0]):
        return CoarseResult(estimate, [], 0)
    max_range = float(np.max(np.linalg.norm(source.sources[0] - source.center, axis=1)))
    adaptive = kiss._AdaptiveThreshold(
        initial_threshold=pair_model_error(config, max_range) / 3.0,
        min_motion_th=config.min_motion_m,
        max_range=max_range,
    )
    # One thread: a parallel reduction sums in a different order on every run, and the same input must give
    # the same calibration to the last bit.
    registration = kiss._Registration(
        max_num_iterations=config.max_iterations, convergence_criterion=config.convergence, max_num_threads=1
    )
    thresholds: list[float] = []
    n_source = 0
    for voxel, map_points, src in zip(config.voxel_sizes, target.maps, source.sources):
        local_map = kiss._VoxelHashMap(voxel_size=voxel, max_distance=1e6, max_points_per_voxel=config.max_points_per_voxel)
        local_map._add_points(kiss._Vector3dVector(map_points))
        n_source = len(src)
        # KISS's sigma, never beyond what the 27-voxel neighbourhood can reach.
        sigma = min(float(adaptive._compute_threshold()), voxel)
        thresholds.append(sigma)
        new = registration._align_points_to_map(
            points=kiss._Vector3dVector(src),
            voxel_map=local_map,
            initial_guess=estimate,
            max_correspondance_distance=3.0 * sigma,
            kernel=sigma / 3.0,
        )
        if plausible is not None and not plausible(new):
            return CoarseResult(estimate, thresholds, n_source, rejected_pass=len(thresholds))
        adaptive._update_model_deviation(model_deviation=np.linalg.inv(estimate) @ new)
        estimate = new
    return CoarseResult(estimate, thresholds, n_source)

