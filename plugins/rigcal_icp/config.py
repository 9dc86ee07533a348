"""Parameters of the ICP stage, one small model per concern.

Every field has a default suited to ZED-like cameras in a furnished room after
the ground stage (floor at y = 0, +Y up, pitch / roll / height right to about
0.05° / 3 mm) and an ArUco initial calibration good to 1–3 cm / 0.5–1.5°.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, model_validator


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)  # no unknown keys, no NaN or infinite numbers, no "1" for 1 or true for 1.0


_Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]  # an element of a list of sizes
# A list of sizes, in order: a tuple is taken as one (a set or a generator is not: no order, or gone once read).
_Sizes = Annotated[list[_Positive], BeforeValidator(lambda v: list(v) if isinstance(v, tuple) else v)]


class BandConfig(_Strict):
    """Which points take part: the near-floor band, its voxel grid, its normals."""

    band_height: float = Field(0.30, gt=0, description="band top above the floor, metres (floor, wall bottoms, baseboards, legs, box sides)")
    floor_margin: float = Field(0.05, ge=0, description="band bottom below the floor, metres (keeps noisy floor points)")
    pixel_block: int | None = Field(
        None,
        ge=1,
        description="pixels are first pooled in blocks of this many pixels square, along their rays (None: image width / 320 "
        "when the measured floor noise calls for it, else no pooling)",
    )
    pool_min_noise_m: float = Field(
        0.002, ge=0, description="with pixel_block None, pool only when the measured floor noise at pool_reference_depth_m exceeds this, metres"
    )
    pool_reference_depth_m: float = Field(4.0, gt=0, description="depth at which the measured noise is judged, metres")
    block_reject: float = Field(2.5, gt=0, description="a pixel further than this many σ from its block's mean depth is dropped")
    noise_correlation: float = Field(
        0.2, ge=0, le=1, description="correlation of neighbouring pixels' depth noise (stereo matching windows): limits what pooling gains"
    )
    depth_bias_px: float = Field(
        0.03, ge=0, description="expected smooth disparity bias of the cameras, pixels (sets each edge's systematic error floor)"
    )
    voxel_size: float = Field(
        0.04, ge=0.005, description="voxel grid of the finest registration level, metres (at least 5 mm: finer is finer than "
        "the pooled pixels, and 1e-9 ended in a traceback)"
    )
    normal_radius: float = Field(0.10, gt=0, description="radius of the neighbourhood used for normals and planarity, metres")
    normal_max_nn: int = Field(30, ge=5, description="at most this many neighbours for a normal (hybrid radius / k-NN search)")
    max_surface_variation: float = Field(
        0.015,
        gt=0,
        le=1.0 / 3.0,
        description="reject points whose neighbourhood is not planar: smallest covariance eigenvalue over their sum "
        "(0 = perfect plane, 1/3 = isotropic); removes edges and corners whose normals are mixed",
    )
    exact_surface_variation: float = Field(
        0.001,
        gt=0,
        le=1.0 / 3.0,
        description="max_surface_variation for a camera with (nearly) exact depth (measured floor noise below pool_min_noise_m), "
        "where only a corner's stray points thicken a neighbourhood",
    )
    noise_planarity: float = Field(
        3.0,
        ge=0,
        description="... or whose thickness is at most this many times the camera's typical floor thickness at that range (0 = size test only)",
    )
    snap_normals_deg: float = Field(
        10.0, ge=0, lt=45, description="normals within this angle of vertical (floor) or horizontal (walls) are snapped to it; 0 = keep as estimated"
    )
    floor_normal_deg: float = Field(30.0, gt=0, lt=90, description="a point whose normal is within this angle of +Y counts as floor")
    floor_subsample: float = Field(
        2.0,
        ge=1.0,
        description="floor points are thinned to one per cell of this many voxels; the kept point carries the weight of "
        "the ones it stands for, so the floor's information is unchanged while vertical structure is no longer "
        "outnumbered (stability-aware sampling). 1 = keep every floor voxel",
    )
    stride: int = Field(2, ge=1, description="pixel stride when the stage must unproject depth itself (no ground-stage cache)")
    min_points: int = Field(200, ge=10, description="a camera with fewer band points than this takes no part")


class OverlapConfig(_Strict):
    """Which camera pairs are registered: shared horizontal occupancy of their bands."""

    cell_size: float = Field(0.25, gt=0, description="XZ occupancy grid cell, metres")
    min_overlap: float = Field(0.10, ge=0, le=1, description="shared cells over the smaller camera's cells needed to register a pair")
    min_common_cells: int = Field(8, ge=1, description="shared cells needed to register a pair")
    max_partners: int | None = Field(
        None, ge=1, description="register each camera with at most this many best-overlapping partners, beyond the pairs that keep the rig connected (None = all)"
    )


class CoarseConfig(_Strict):
    """KISS-ICP point-to-point alignment on a coarse grid, to reach the fine stage's basin."""

    enabled: bool = Field(True, description="run the coarse stage before the fine one")
    initial_rotation_deg: float = Field(
        3.0,
        gt=0,
        description="per-camera rotation uncertainty of the initial calibration, degrees; also the pose graph's prior on "
        "every camera's yaw (the reference's too)",
    )
    initial_translation_m: float = Field(
        0.10,
        gt=0,
        description="per-camera translation uncertainty of the initial calibration, metres; also the pose graph's prior on "
        "every camera's horizontal position",
    )
    voxel_sizes: _Sizes = Field(
        [0.20, 0.10], min_length=1, description="map voxel sizes of the successive coarse passes, metres (KISS searches the 27 neighbouring voxels)"
    )
    source_voxel_factor: float = Field(0.5, gt=0, description="source points are voxelised at this fraction of the map voxel")
    map_spacing_m: float = Field(
        0.02, gt=0, description="target points are voxelised at this spacing before entering the map (a sparse map makes point-to-point stick)"
    )
    max_points_per_voxel: int = Field(50, ge=1, description="KISS VoxelHashMap capacity per voxel")
    max_iterations: int = Field(500, ge=1, description="KISS Registration iteration limit per pass")
    convergence: float = Field(1e-6, gt=0, description="KISS Registration convergence criterion (norm of the last update)")
    min_motion_m: float = Field(0.005, ge=0, description="KISS adaptive threshold: corrections below this do not update the model deviation")
    min_height_m: float = Field(
        0.05, ge=0, description="band points this far above the floor count as vertical structure and are flattened onto it"
    )


class FineConfig(_Strict):
    """Robust, noise-weighted point-to-plane (or GICP) refinement, coarse to fine."""

    method: Literal["point_to_plane", "gicp"] = Field("point_to_plane", description="residual minimised by the fine stage")
    first_level: Literal["gicp", "same"] = Field(
        "gicp",
        description="with point_to_plane: 'gicp' runs one GICP pass on the coarsest level first, which matches every point "
        "(corners and legs too, not only planar patches) and widens the basin, e.g. along a corridor; 'same' = point-to-plane only",
    )
    kernel: Literal["tukey", "huber", "none"] = Field("tukey", description="robust kernel on the noise-whitened point-to-plane residuals")
    kernel_scale: float | None = Field(
        None, gt=0, description="kernel threshold in robust-scale units (None: 4.685 for Tukey, 1.345 for Huber)"
    )
    levels: _Sizes = Field(
        [1.5, 1.0], min_length=1, description="voxel sizes of the levels, as multiples of band.voxel_size, coarse to fine"
    )
    max_correspondence: _Sizes = Field(
        [0.10],
        min_length=1,
        description="correspondence gate per level, metres (the last value repeats); a finer gate at the finest level helps "
        "exact depth only: with ZED-like noise 6 cm instead of 10 cm made most scenes worse (furnished 14 -> 17 mm, bare 18 -> 23 mm)",
    )
    max_normal_angle_deg: float = Field(
        30.0, gt=0, le=90, description="a match joins points whose normals differ by less than this angle (degrees)"
    )
    bias_weighting: float = Field(
        1.0, ge=0, description="how much of the expected depth bias (band.depth_bias_px) enters each residual's variance (0 = random noise only)"
    )
    max_iterations: int = Field(30, ge=1, description="Gauss-Newton iterations per level")
    tolerance_deg: float = Field(
        1e-4,
        gt=0,
        description="a level has converged when the rotation update is below this, degrees (ICP's steps shrink slowly where "
        "matches slide: 1e-3 / 0.1 mm saved a fifth of the matching but stopped such pairs short, the furnished room "
        "without the static bias 0.0245° -> 0.032°)",
    )
    tolerance_m: float = Field(1e-5, gt=0, description="... and the translation update below this, metres")
    prior_rotation_deg: float = Field(
        1.0, gt=0, description="std of a weak prior holding the pair where the coarse stage left it, degrees (keeps barely observed directions from running away)"
    )
    prior_translation_m: float = Field(0.05, gt=0, description="same, for the motion of the overlap's centre, metres")
    prior_decay: float = Field(
        1.0,
        ge=0,
        le=1,
        description="the prior's weight is multiplied by this at each finer level (below 1: the finest levels follow the data "
        "more; 0.1 made weakly seen directions wander: corridor 3°/10 cm 80 -> 245 mm, 672×376 0.43° -> 1.0°)",
    )
    gicp_covariance: Literal["plane", "neighbours"] = Field(
        "plane",
        description="with method gicp, each point's covariance: 'plane' = a thin disc along its band normal, as thick as its "
        "depth noise (plane-to-plane GICP on the planarity-filtered, snapped normals, solved by rigcal: the same result "
        "in every run), 'neighbours' = "
        "estimated from its 20 nearest points by small_gicp or Open3D "
        "(furnished room 0.30°/24 mm against 0.10°/17 mm with 'plane', at b3a7652)",
    )
    gicp_backend: Literal["auto", "small_gicp", "open3d"] = Field(
        "auto",
        description="library running GICP with 'neighbours' covariances (and point-to-plane's GICP first level): "
        "'auto' = small_gicp (about 2x faster than Open3D)",
    )


class EdgeConfig(_Strict):
    """Quality of a registered pair: what it can see, and when it is rejected."""

    min_eigen_ratio: float = Field(
        1e-3, gt=0, lt=1, description="a direction is observable if its geometric Hessian eigenvalue is at least this fraction of the largest"
    )
    min_effective_points: float = Field(
        10.0, gt=0, description="... and worth at least this many points fully aligned with it (rotation: at length_scale_m)"
    )
    length_scale_m: float = Field(1.0, gt=0, description="metres per radian when comparing rotation and translation eigenvalues")
    min_fitness: float = Field(0.15, ge=0, le=1, description="reject a pair when fewer source points than this fraction have an inlier match")
    min_inliers: int = Field(150, ge=6, description="reject a pair with fewer inlier matches")
    max_motion_factor: float = Field(
        1.5, gt=0, description="reject a pair whose correction exceeds this multiple of the initial uncertainty (coarse section) of the pair"
    )
    bias_coherence: float = Field(
        0.3,
        ge=0,
        description="share of the worst case (every point off by its full depth bias, all pushing the same way) taken "
        "as an edge's systematic error per direction; measured on the synthetic rooms, real edges err 3–10× less than the worst case",
    )
    systematic_rotation_deg: float = Field(
        0.005, gt=0, description="fixed floor on an edge's rotation error (on top of the depth-bias floor), degrees"
    )
    systematic_translation_mm: float = Field(
        0.5, gt=0, description="fixed floor on an edge's translation error (on top of the depth-bias floor), millimetres"
    )


DAMPING_MARGIN = 3.0  # the graph's damping at least this many times the flag limits (see GraphConfig)


class GraphConfig(_Strict):
    """The pose graph: reference fixed, edges weighted by information, soft gravity prior."""

    prior_weight: float = Field(
        1.0, ge=0, description="weight of the pitch/roll prior keeping the ground stage's gravity alignment (0 = free 6-DOF)"
    )
    prior_std_deg: float = Field(
        0.05,
        gt=0,
        description="pitch/roll accuracy of the ground stage: the prior encodes it, and each camera's reported uncertainty "
        "relative to the reference counts it for both cameras, degrees",
    )
    height_prior_std_mm: float = Field(
        3.0,
        gt=0,
        description="height accuracy of the ground stage, kept by the same prior (scaled by prior_weight) and counted the "
        "same way, millimetres",
    )
    reference: Literal["fixed", "gauge"] = Field(
        "fixed",
        description="'fixed': the reference camera does not move; 'gauge': only its yaw and horizontal position are held "
        "(the true gauge), its pitch, roll and height are refined under the same priors as every camera; in both, the "
        "rig is solved with every camera's yaw and horizontal position under the initial calibration's prior and then "
        "carried back onto the reference",
    )
    consistency_test: bool = Field(
        True, description="remove edges inconsistent (99.9 % innovation test) with what the other edges predict, worst first"
    )
    robust: Literal["cauchy", "huber", "none"] = Field("cauchy", description="robust kernel on the whitened edge residuals (IRLS)")
    robust_scale: float = Field(2.0, gt=0, description="kernel scale, in whitened units per observable degree of freedom")
    max_iterations: int = Field(50, ge=1, description="Gauss-Newton / IRLS iterations")
    unobserved_rotation_deg: float = Field(
        20.0,
        gt=0,
        description="fixed damping of every camera's update (not a cost term): bounds the std reported along a direction "
        "neither the edges nor the priors observe (std, degrees)",
    )
    unobserved_translation_m: float = Field(2.0, gt=0, description="same, for translation (std, metres)")
    solve_max_std_mm: float = Field(
        300.0,
        gt=0,
        description="a direction of the whole graph known worse than this (std, mm; rotations counted at 1 m) is not moved",
    )
    observed_max_rotation_deg: float = Field(
        1.5, gt=0, description="a camera whose solved rotation std exceeds this on some axis is flagged as not fully observed, degrees"
    )
    observed_max_translation_mm: float = Field(100.0, gt=0, description="same, for translation (std, millimetres)")

    @model_validator(mode="after")
    def _flags_cover_what_is_held(self) -> "GraphConfig":
        """What the damping and the truncated solve hold still must read as worse known than the flag limits,
        or a camera would be frozen where no edge sees it and not flagged.

        The damping D adds 1/D² to every direction's information, so a direction is flagged when what the
        edges give is below 1/L² − 1/D² (L the flag limit): at D = 3 L that hides edges up to 6 % worse than L;
        at D = 1.07 L (1.6° against 1.5°) it hid edges 2.8 times worse, and their cameras went unflagged.
        """
        rotation_mm = 1000.0 * math.radians(self.observed_max_rotation_deg)  # at 1 m, as solve_max_std_mm counts it
        for held, limit, what in (
            (self.unobserved_rotation_deg, DAMPING_MARGIN * self.observed_max_rotation_deg,
             f"unobserved_rotation_deg (°) must be at least {DAMPING_MARGIN:g} × observed_max_rotation_deg"),
            (1000.0 * self.unobserved_translation_m, DAMPING_MARGIN * self.observed_max_translation_mm,
             f"unobserved_translation_m (in mm) must be at least {DAMPING_MARGIN:g} × observed_max_translation_mm"),
            (self.solve_max_std_mm, max(self.observed_max_translation_mm, rotation_mm), "solve_max_std_mm must be at least the flag limits "
             "(observed_max_translation_mm, observed_max_rotation_deg at 1 m)"),
        ):
            if held < limit:
                raise ValueError(f"{what} ({held:g} < {limit:g}): a direction no edge sees would be held and not flagged")
        return self

    @property
    def levelling_variance(self) -> tuple[float, float, float]:
        """Variances (rad², rad², m²) of the rx, rz and ty the ground stage levels a camera to."""
        tilt = math.radians(self.prior_std_deg) ** 2
        return tilt, tilt, (self.height_prior_std_mm / 1000.0) ** 2


class IcpConfig(_Strict):
    """Near-floor ICP between overlapping cameras and one pose graph over the rig."""

    band: BandConfig = Field(default_factory=BandConfig, description="near-floor band, voxel grid, normals, sampling")
    overlap: OverlapConfig = Field(default_factory=OverlapConfig, description="which pairs are registered")
    coarse: CoarseConfig = Field(default_factory=CoarseConfig, description="coarse KISS-ICP stage")
    fine: FineConfig = Field(default_factory=FineConfig, description="fine point-to-plane / GICP stage")
    edges: EdgeConfig = Field(default_factory=EdgeConfig, description="edge information, observability, rejection")
    graph: GraphConfig = Field(default_factory=GraphConfig, description="pose graph")
    rounds: int = Field(
        2,
        ge=1,
        le=5,
        description="registration rounds: each after the first builds the bands again where the previous round's pose graph "
        "put the cameras and registers every pair once more, fine stage only (a pair corrected by several degrees is "
        "measured again where it ends up)",
    )
    grid_samples: int = Field(
        2,
        ge=1,
        le=8,
        description="the last round (of two or more) registers every pair on this many voxel grids, each offset from "
        "the one before by the finest voxel over this number along x and z, solves the pose graph on each and takes "
        "the mean pose of every camera: which voxels a camera's points fall into moves it by a few millimetres "
        "(bare room 14.8-19.3 mm over four grids, corridor 32.6-48.9 mm), so that where a run starts matters less "
        "(1 = the world's grid alone)",
    )
