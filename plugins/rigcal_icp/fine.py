"""Fine alignment: robust, noise-weighted point-to-plane ICP, coarse to fine (or GICP).

The point-to-plane loop is written here rather than taken from Open3D's
``registration_icp`` because the pair needs three things that call cannot
give: per-point weights from the depth noise (σ of both points, from range and
confidence), an update restricted to the directions the pair can observe (a
floor-only pair must not slide), and the exact residuals, weights and Hessian
of the final iteration, from which the edge information is taken. small_gicp's
k-d tree finds the nearest neighbours (:mod:`.neighbours`).

Residuals ``rᵢ = nᵢ·(C(pᵢ) − qᵢ)`` are whitened by
``σᵢ² = σ_p² + σ_q² + b_p² + b_q²`` (random noise and the expected depth
bias); a Tukey (default) or Huber kernel acts on them in units of their
robust scale (1.4826·MAD), estimated separately for floor and vertical
surfaces. Matches must join surfaces facing the same way. Each level has its
own voxel size and correspondence gate; a weak prior keeps barely observed
directions from running away at the coarse levels.

By default the coarsest level is solved by GICP, which matches every point
(corners, legs and box edges as well as planar patches) and so widens the
basin where planar patches alone leave a direction weak (along a corridor);
the finer levels are point-to-plane, whose residuals define the edge.
``method = "gicp"`` runs GICP on every level (plane-to-plane on the band
normals by default, each point's disc as thick as its depth noise, solved
here; or small_gicp / Open3D on neighbourhood
covariances) and keeps only the observable part of its result; its edge
information is the point-to-plane Hessian at the GICP solution (GICP's own
Hessian has the arbitrary scale of its regularised covariances).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rigcal import poses

from .band import BandCloud
from .config import EdgeConfig, FineConfig
from .correction import exp_about, log_about
from .information import Observability, analyse, hessian, plane_jacobians
from .neighbours import NeighbourIndex

MIN_ROBUST_SCALE = 0.3  # whitened units: never reject residuals the noise model calls ordinary
MIN_CLASS_POINTS = 30  # a kind of surface with fewer matches borrows the overall robust scale


def robust_scale(whitened: np.ndarray) -> float:
    """1.4826·MAD of whitened residuals, never below ``MIN_ROBUST_SCALE``."""
    if len(whitened) == 0:
        return 1.0
    return max(1.4826 * float(np.median(np.abs(whitened))), MIN_ROBUST_SCALE)


@dataclass
class Level:
    """One camera's band at one voxel size, with its search index built on demand."""

    cloud: BandCloud
    _index: NeighbourIndex | None = field(default=None, repr=False)
    _gicp: tuple | None = field(default=None, repr=False)

    @property
    def index(self) -> NeighbourIndex:
        if self._index is None:
            self._index = NeighbourIndex(self.cloud.points)
        return self._index


@dataclass
class Matches:
    """Correspondences of one evaluation: source rows, target rows, residuals and weights."""

    source: np.ndarray
    target: np.ndarray
    jacobians: np.ndarray
    residuals: np.ndarray  # metres, point-to-plane
    whitened: np.ndarray
    robust: np.ndarray  # kernel weight
    weights: np.ndarray  # robust × sampling / σ²
    sampling: np.ndarray  # how many voxels each source point stands for
    bias: np.ndarray  # expected depth bias of the match, √(b_p² + b_q²), metres
    inlier: np.ndarray  # bool, inside the kernel
    scale: np.ndarray  # robust scale of each match
    n_source: int

    @property
    def hessian(self) -> np.ndarray:
        return hessian(self.jacobians, self.weights)

    @property
    def geometric_hessian(self) -> np.ndarray:
        """What the geometry constrains, without the noise weighting (see :class:`Observability`)."""
        return hessian(self.jacobians, self.robust * self.sampling)

    @property
    def gradient(self) -> np.ndarray:
        return self.jacobians.T @ (self.weights * self.residuals)

    @property
    def fitness(self) -> float:
        return float(self.inlier.sum()) / max(self.n_source, 1)

    @property
    def overlap(self) -> float:
        return float(len(self.source)) / max(self.n_source, 1)

    @property
    def rmse(self) -> float:
        r = self.residuals[self.inlier]
        return float(np.sqrt(np.mean(r * r))) if len(r) else float("nan")

    @property
    def chi2(self) -> float:
        """Reduced χ² of the inliers against the noise model (1 = noise as predicted)."""
        w = self.robust * self.sampling
        dof = max(float(w.sum()) - 6.0, 1.0)
        return float(np.sum(w * self.whitened**2)) / dof



def kernel_weights(u: np.ndarray, kind: str, c: float) -> tuple[np.ndarray, np.ndarray]:
    """IRLS weights of a robust kernel on scaled residuals ``u``; and the inlier mask."""
    a = np.abs(u)
    if kind == "tukey":
        inlier = a < c
        w = np.where(inlier, (1.0 - (u / c) ** 2) ** 2, 0.0)
    elif kind == "huber":
        inlier = a <= 3.0 * c
        w = np.where(a <= c, 1.0, c / np.maximum(a, 1e-300))
    else:
        inlier = np.ones(len(u), dtype=bool)
        w = np.ones(len(u))
    return w, inlier


def default_kernel_scale(config: FineConfig) -> float:
    if config.kernel_scale is not None:
        return config.kernel_scale
    return 1.345 if config.kernel == "huber" else 4.685


def facing_alike(source_normals: np.ndarray, transform: np.ndarray, target_normals: np.ndarray, config: FineConfig) -> np.ndarray:
    """Which matches join the same side of the same kind of surface (normals within ``max_normal_angle_deg``).

    A floor point next to a wall bottom must not be pulled onto the wall, nor
    the front of a 5 cm table leg onto its back: normals face their own camera,
    so a surface both cameras see from the same side has agreeing normals.
    """
    turned = source_normals @ transform[:3, :3].T
    return np.einsum("ij,ij->i", turned, target_normals) >= np.cos(np.radians(config.max_normal_angle_deg))


def noise_variance(cloud: BandCloud, config: FineConfig) -> np.ndarray:
    """Each point's variance along its normal: random noise and ``bias_weighting`` of the expected depth bias."""
    return cloud.sigma**2 + config.bias_weighting * cloud.bias**2


def match(
    source: BandCloud,
    target: Level,
    transform: np.ndarray,
    center: np.ndarray,
    gate: float,
    config: FineConfig,
    scale: float | None = None,
) -> Matches:
    """Nearest-neighbour correspondences of the moved source in the target, with IRLS weights."""
    moved = poses.transform_points(transform, source.points)
    idx, dist = target.index.nearest(moved)
    tc = target.cloud
    src = np.flatnonzero((dist < gate) & facing_alike(source.normals, transform, tc.normals[idx], config))
    tgt = idx[src]
    normals = tc.normals[tgt]
    p = moved[src]
    r = np.einsum("ij,ij->i", normals, p - tc.points[tgt])
    # Random noise and the smooth depth bias: the bias does not average down
    # with pooling, so it caps how much a densely sampled near patch can count.
    bias2 = source.bias[src] ** 2 + tc.bias[tgt] ** 2
    sigma2 = noise_variance(source, config)[src] + noise_variance(tc, config)[tgt]
    rw = r / np.sqrt(sigma2)
    # The robust scale is estimated per kind of surface: thousands of floor
    # residuals would otherwise set a scale that declares the misaligned wall
    # and leg points (the only ones that can fix yaw and XZ) outliers.
    floor = tc.is_floor[tgt]
    scales = np.empty(len(rw))
    for kind in (floor, ~floor):
        scales[kind] = robust_scale(rw[kind] if kind.sum() >= MIN_CLASS_POINTS else rw)
    if scale is not None:
        scales[:] = scale
    robust, inlier = kernel_weights(rw / scales, config.kernel, default_kernel_scale(config))
    sampling = source.weight[src]
    weights = robust * sampling / sigma2
    return Matches(
        src, tgt, plane_jacobians(p, normals, center), r, rw, robust, weights, sampling, np.sqrt(bias2), inlier, scales, len(source)
    )


@dataclass
class FineResult:
    transformation: np.ndarray  # world correction, source → target
    matches: Matches  # at the solution, finest level
    observability: Observability
    iterations: list[int]
    converged: bool


class Settling:
    """When a Gauss-Newton loop has converged: its last step is within the tolerance, or it has come back
    to a pose it held a few iterations before.

    Near the solution the nearest-neighbour matches can flip between two or three sets, each of which
    moves the pose onto the next: a limit cycle that never takes a small step (furnished room: 3 of 16
    fine runs went round such a cycle of 3e-4° / 0.01 mm or 2e-3° / 0.07 mm steps until the iteration
    limit, a quarter of the stage's matching). Its poses lie within a step of each other, far below what
    the noise resolves, so the loop stops where it stands.
    """

    MEMORY = 8  # cycles of up to this many poses are recognised

    def __init__(self, config: FineConfig, center: np.ndarray):
        self._tol_r, self._tol_m = np.radians(config.tolerance_deg), config.tolerance_m
        self._center = center
        self._visited: list[np.ndarray] = []

    def _within(self, xi: np.ndarray) -> bool:
        return bool(np.linalg.norm(xi[:3]) < self._tol_r and np.linalg.norm(xi[3:]) < self._tol_m)

    def done(self, step: np.ndarray, transform: np.ndarray) -> bool:
        """After ``step`` took the loop to ``transform``."""
        if self._within(step):
            return True
        back = any(self._within(log_about(transform @ poses.invert(seen), self._center)) for seen in self._visited)
        self._visited = (self._visited + [transform])[-self.MEMORY :]
        return back


def _gate(config: FineConfig, level: int) -> float:
    gates = config.max_correspondence
    return gates[min(level, len(gates) - 1)]


def point_to_plane(
    source: list[Level],
    target: list[Level],
    initial: np.ndarray,
    center: np.ndarray,
    config: FineConfig,
    edges: EdgeConfig,
    prior_start: np.ndarray | None = None,
    first_level: int = 0,
) -> FineResult:
    """Multi-level robust point-to-plane, each step restricted to the observable subspace.

    ``first_level`` is the index of ``source[0]`` among the configured levels
    (its gate and prior weight), when earlier levels ran another way.

    A weak prior holds the pair near where the coarse stage left it
    (``prior_rotation_deg`` / ``prior_translation_m``): thousands of matches
    overrule it at once, but a direction held by a dozen points cannot run
    away with them.
    """
    transform = np.array(initial, dtype=float)
    held_at = initial if prior_start is None else prior_start
    prior = np.diag(
        np.r_[np.full(3, 1.0 / np.radians(config.prior_rotation_deg) ** 2), np.full(3, 1.0 / config.prior_translation_m**2)]
    )
    iterations: list[int] = []
    converged = False
    for level, (src, tgt) in enumerate(zip(source, target), start=first_level):
        gate = _gate(config, level)
        converged = False
        if not fills(src, tgt) and level < first_level + len(source) - 1:
            iterations.append(0)
            continue
        settling = Settling(config, center)
        it = 0
        for it in range(1, config.max_iterations + 1):
            m = match(src.cloud, tgt, transform, center, gate, config)
            if len(m.source) < 6:
                break
            obs = analyse(m.hessian, m.geometric_hessian, edges)
            if obs.rank == 0:
                break
            moved = log_about(transform @ poses.invert(held_at), center)
            held = prior * config.prior_decay**level
            step = obs.solve(m.hessian + held, m.gradient + held @ moved)
            transform = exp_about(step, center) @ transform
            if settling.done(step, transform):
                converged = True
                break
        iterations.append(it)
    final = match(source[-1].cloud, target[-1], transform, center, _gate(config, first_level + len(source) - 1), config)
    obs = analyse(final.hessian, final.geometric_hessian, edges)
    return FineResult(transform, final, obs, iterations, converged)


def gicp(
    source: list[Level],
    target: list[Level],
    initial: np.ndarray,
    center: np.ndarray,
    config: FineConfig,
    edges: EdgeConfig,
    covariance: str | None = None,
) -> FineResult:
    """Multi-level GICP; the observable analysis comes from the point-to-plane residuals.

    ``covariance`` (default ``config.gicp_covariance``): "plane" gives every
    point a thin disc along its band normal (planarity-filtered, snapped),
    "neighbours" lets the library estimate it from the nearest points.
    """
    covariance = covariance or config.gicp_covariance
    transform = np.array(initial, dtype=float)
    iterations: list[int] = []
    converged = True
    for level, (src, tgt) in enumerate(zip(source, target)):
        gate = _gate(config, level)
        if not fills(src, tgt):
            iterations.append(0)
            continue
        if covariance == "plane":  # small_gicp takes no covariances; Open3D does, but its sums vary run to run
            transform, its, ok = plane_to_plane(src, tgt, transform, center, gate, config)
        elif _backend(config) == "small_gicp":
            transform, its, ok = _small_gicp(src, tgt, transform, gate, config)
        else:
            transform, its, ok = _open3d_gicp(src, tgt, transform, gate, config)
        iterations.append(its)
        converged = ok
    final = match(source[-1].cloud, target[-1], transform, center, _gate(config, len(source) - 1), config)
    obs = analyse(final.hessian, final.geometric_hessian, edges)
    return FineResult(transform, final, obs, iterations, converged)


MIN_LEVEL_POINTS = 20  # a coarser level with fewer points on either side is skipped


def fills(source: Level, target: Level) -> bool:
    """Do both bands hold enough points at this level to register on it (a very coarse level may hold next to
    nothing; small_gicp crashes on an empty cloud)?"""
    return min(len(source.cloud), len(target.cloud)) >= MIN_LEVEL_POINTS


def _small_gicp_cloud(level: Level):
    if level._gicp is None:
        import small_gicp

        cloud = small_gicp.PointCloud(level.cloud.points)
        tree = small_gicp.KdTree(cloud, num_threads=2)
        small_gicp.estimate_covariances(cloud, tree, num_neighbors=20, num_threads=2)
        level._gicp = (cloud, tree)
    return level._gicp


def _small_gicp(src: Level, tgt: Level, transform: np.ndarray, gate: float, config: FineConfig):
    import small_gicp

    source_cloud, _ = _small_gicp_cloud(src)
    target_cloud, target_tree = _small_gicp_cloud(tgt)
    result = small_gicp.align(
        target_cloud,
        source_cloud,
        target_tree,
        init_T_target_source=transform,
        registration_type="GICP",
        max_correspondence_distance=gate,
        num_threads=1,  # deterministic: see coarse.py
        max_iterations=config.max_iterations,
        rotation_epsilon=np.radians(config.tolerance_deg),
        translation_epsilon=config.tolerance_m,
    )
    return np.array(result.T_target_source), int(result.iterations), bool(result.converged)


PLANE_THICKNESS = 1e-3  # GICP "plane" covariance: variance along the normal, relative to that within the plane


def plane_covariances(normals: np.ndarray, variance: np.ndarray) -> np.ndarray:
    """(N, 3, 3) thin discs along the normals (Segal et al.'s plane-to-plane covariances), ``variance``
    along each normal and ``variance / PLANE_THICKNESS`` within its plane."""
    along = normals[:, :, None] * normals[:, None, :]
    return variance[:, None, None] * (along + (np.eye(3)[None] - along) / PLANE_THICKNESS)


def plane_to_plane(src: Level, tgt: Level, initial: np.ndarray, center: np.ndarray, gate: float, config: FineConfig):
    """Plane-to-plane GICP (Segal et al. 2009) by Gauss-Newton; the same result in every run.

    Each nearest-neighbour match ``d = C(p) − q`` within the gate costs
    ``w_p dᵀ (Σ_q + R Σ_p Rᵀ)⁻¹ d``, every point's covariance a thin disc along
    its band normal (:func:`plane_covariances`) as thick as its depth noise
    (:func:`noise_variance`, the point-to-plane residuals' σ), ``w_p`` the
    voxels the source point stands for (floor thinning). Unweighted discs of
    one thickness for every point gave the 6-camera corridor 0.318° / 49 mm
    against 0.212° / 41 mm; over three draws of each scene kind (furnished,
    bare, corridor) their errors were on average 1.18×, 1.09× and 1.23×
    point-to-plane's in rotation and 1.15×, 1.31× and 1.12× in translation,
    against 1.19×, 1.05×, 1.07× and 1.15×, 0.85×, 1.01× now.

    With every ``w_p`` 1, Open3D's ``registration_generalized_icp`` given
    these covariances minimises the same cost, but sums its
    reductions on several threads in no fixed order, so the same file gave
    0.1485° / 13.57 mm, 0.1553° / 14.12 mm and 0.1563° / 14.02 mm in three
    runs; here every sum is numpy's, fixed by the data. Steps are taken about
    ``center``, and matches must join surfaces facing the same way, like the
    point-to-plane ones: without that check the wall bottoms, whose normals
    the band no longer lets the floor tilt, were pulled onto the floor beside
    them (furnished 0.169° / 17.3 mm against 0.123° / 14.9 mm with it).
    """
    transform = np.array(initial, dtype=float)
    source_cov = plane_covariances(src.cloud.normals, noise_variance(src.cloud, config))
    target_cov = plane_covariances(tgt.cloud.normals, noise_variance(tgt.cloud, config))
    settling = Settling(config, center)
    for it in range(1, config.max_iterations + 1):
        moved = poses.transform_points(transform, src.cloud.points)
        idx, dist = tgt.index.nearest(moved)
        near = np.flatnonzero((dist < gate) & facing_alike(src.cloud.normals, transform, tgt.cloud.normals[idx], config))
        if len(near) < 6:
            return transform, it, False
        rotation = transform[:3, :3]
        info = _inverse_symmetric(target_cov[idx[near]] + rotation @ source_cov[near] @ rotation.T)
        info *= src.cloud.weight[near][:, None, None]
        d = moved[near] - tgt.cloud.points[idx[near]]
        jac = np.zeros((len(near), 3, 6))
        jac[:, :, :3] = -_skew(moved[near] - center)  # C(p) moves by ω × (p − c) = −[p − c]ₓ ω
        jac[:, :, 3:] = np.eye(3)
        stacked = jac.reshape(-1, 6)
        info_jac = (info @ jac).reshape(-1, 6)  # Σ JᵀWJ and Σ JᵀWd as single matrix products
        step = -np.linalg.solve(stacked.T @ info_jac, info_jac.T @ d.reshape(-1))
        transform = exp_about(step, center) @ transform
        if settling.done(step, transform):
            return transform, it, True
    return transform, config.max_iterations, False


def _skew(v: np.ndarray) -> np.ndarray:
    """(N, 3, 3) cross-product matrices ``[v]ₓ`` of the rows of ``v``."""
    out = np.zeros((len(v), 3, 3))
    out[:, 0, 1], out[:, 0, 2], out[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    out[:, 1, 0], out[:, 2, 0], out[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    return out


def _inverse_symmetric(m: np.ndarray) -> np.ndarray:
    """Inverses of (N, 3, 3) symmetric matrices by their cofactors (10× faster than ``np.linalg.inv`` on small stacks)."""
    a, b, c, d, e, f = m[:, 0, 0], m[:, 0, 1], m[:, 0, 2], m[:, 1, 1], m[:, 1, 2], m[:, 2, 2]
    ca, cb, cc = d * f - e * e, c * e - b * f, b * e - c * d
    cd, ce, cf = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * ca + b * cb + c * cc
    out = np.stack([ca, cb, cc, cb, cd, ce, cc, ce, cf], axis=1) / det[:, None]
    return out.reshape(-1, 3, 3)


def _open3d_gicp(src: Level, tgt: Level, transform: np.ndarray, gate: float, config: FineConfig):
    import open3d as o3d

    reg = o3d.pipelines.registration

    def cloud(level: Level):
        return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(level.cloud.points))

    s, t = cloud(src), cloud(tgt)
    result = reg.registration_generalized_icp(
        s,
        t,
        gate,
        transform,
        reg.TransformationEstimationForGeneralizedICP(),
        reg.ICPConvergenceCriteria(max_iteration=config.max_iterations),
    )
    return np.array(result.transformation), config.max_iterations, True


def refine(source: list[Level], target: list[Level], initial: np.ndarray, center: np.ndarray, config: FineConfig, edges: EdgeConfig) -> FineResult:
    """The fine stage: its first (coarsest) level by GICP unless told otherwise, the rest by ``config.method``."""
    if config.method == "gicp":
        return gicp(source, target, initial, center, config, edges)
    if config.first_level == "gicp" and len(source) > 1:
        if not fills(source[0], target[0]):
            start, first_iterations = initial, [0]
        else:
            first = gicp(source[:1], target[:1], initial, center, config, edges, covariance="neighbours")
            start, first_iterations = first.transformation, first.iterations
        result = point_to_plane(source[1:], target[1:], start, center, config, edges, first_level=1)
        result.iterations = first_iterations + result.iterations
        return result
    return point_to_plane(source, target, initial, center, config, edges)


def _backend(config: FineConfig) -> str:
    return "small_gicp" if config.gicp_backend == "auto" else config.gicp_backend
