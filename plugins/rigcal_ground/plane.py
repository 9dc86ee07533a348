"""Planes a camera sees: RANSAC, then a noise-weighted robust refit of each.

A plane is ``n·p + d = 0`` in the camera frame with ``|n| = 1`` and ``n``
pointing toward the camera (``d > 0`` is the camera's distance to it).

Stereo noise is Gaussian in disparity, not in depth: depth ``z = f·b/disparity``
has a skewed error (``σ_z ∝ z²`` and a positive tail) that a fit in depth
turns into a range-dependent bias, i.e. a tilt. In inverse depth a plane is
linear, ``1/z = q·(x/z, y/z, 1)`` with ``q = −n/d``, and the noise is symmetric
with ``σ_{1/z} = σ_z/z²`` (``σ_z`` from :class:`CameraPoints`). So the refit is
a weighted linear least squares in ``q`` with weights ``tukey(eᵢ/s)/σ_{1/z,i}²``,
``eᵢ`` the normalised residual and ``s`` its robust (MAD) scale re-estimated
every round: the cutoff adapts to the actual noise, wide for noisy depth and a
hair's width for noise-free depth. Only points whose local normal faces like
the plane take part, so the lowest centimetres of walls, furniture fronts and
legs (within the noise of a distant floor, but facing sideways) do not pull
the floor up.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .config import PlaneSearchConfig

MIN_SCALE = 1e-4  # floor of the robust scale, in units of the modelled σ (noise-free depth)
RANSAC_BATCH = 64  # hypotheses scored at once (a points × batch matrix)


@dataclass(frozen=True)
class Plane:
    """``normal·p + offset = 0`` in the camera frame; ``normal`` points toward the camera."""

    normal: np.ndarray  # (3,) unit
    offset: float  # metres, > 0: the camera's distance to the plane

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of (N, 3) camera-frame points (positive on the camera's side)."""
        return points @ self.normal + self.offset


@dataclass(frozen=True)
class PlanePoints:
    """Camera-frame points with their depth noise and local normals (NaN = unknown)."""

    points: np.ndarray  # (N, 3)
    sigma: np.ndarray  # (N,) depth noise, metres
    normals: np.ndarray  # (N, 3) unit, toward the camera

    def __len__(self) -> int:
        return len(self.points)

    def take(self, index: np.ndarray) -> "PlanePoints":
        return PlanePoints(self.points[index], self.sigma[index], self.normals[index])


@dataclass(frozen=True)
class PlaneFit:
    """How well a plane is determined by the points fitted to it."""

    plane: Plane
    inliers: int  # points with non-zero weight
    points: int  # points the plane was searched among
    rms_mm: float  # RMS distance of the inliers to the plane
    normal_sigma_deg: float  # 1-σ uncertainty of the normal's direction (worst axis)
    offset_sigma_mm: float  # 1-σ uncertainty of the camera's distance to the plane
    scale: float  # robust residual scale in units of the modelled noise (≈ 1 if the model is right)

    @property
    def fraction(self) -> float:
        return self.inliers / max(self.points, 1)


def ransac_plane(points: np.ndarray, config: PlaneSearchConfig, seed: int) -> tuple[Plane, np.ndarray] | None:
    """The plane with the most points within ``ransac_distance_m``, and its inlier indices.

    Plain RANSAC over ``ransac_iterations`` hypotheses from three random points,
    with numpy's seeded generator: the same points and seed give the same plane.
    (Open3D's ``segment_plane`` draws its hypotheses on several threads from one
    shared generator, so even seeded it is not reproducible; a plane 1e-8 off
    then turned the ICP stage's result in its fourth digit from run to run.)
    """
    n = len(points)
    if n < 3:
        return None
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, n, size=(config.ransac_iterations, 3))
    a, b, c = points[picks[:, 0]], points[picks[:, 1]], points[picks[:, 2]]
    normals = np.cross(b - a, c - a)
    length = np.linalg.norm(normals, axis=1)
    ok = length > 1e-12
    normals = np.where(ok[:, None], normals / np.where(ok, length, 1.0)[:, None], 0.0)
    offsets = -np.einsum("ij,ij->i", normals, a)
    counts = np.zeros(len(normals), dtype=np.int64)
    for lo in range(0, len(normals), RANSAC_BATCH):
        hi = lo + RANSAC_BATCH
        counts[lo:hi] = np.count_nonzero(np.abs(points @ normals[lo:hi].T + offsets[lo:hi]) < config.ransac_distance_m, axis=0)
    counts[~ok] = -1
    best = int(np.argmax(counts))  # the first of equals: deterministic
    if counts[best] < 3:
        return None
    normal, offset = normals[best], float(offsets[best])
    if abs(offset) < 1e-6:
        return None  # a plane through the camera: not a surface it looks at
    if offset < 0:
        normal, offset = -normal, -offset
    inliers = np.flatnonzero(np.abs(points @ normal + offset) < config.ransac_distance_m)
    return Plane(normal, offset), inliers.astype(np.int64)


@dataclass(frozen=True)
class _Candidates:
    """The points a plane may be refitted to, column by column, with their viewing rays ``(x/z, y/z, 1)``,
    inverse depth and its noise: computed once per plane, read by every reweighted step (whole-column
    arithmetic is several times faster than (N, 3) products and boolean row gathers on 50k points)."""

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    normals: tuple[np.ndarray, np.ndarray, np.ndarray]  # local normals' columns (NaN = unknown)
    sigma: np.ndarray  # depth noise
    ray_x: np.ndarray
    ray_y: np.ndarray
    inverse: np.ndarray  # 1/z
    sigma_inverse: np.ndarray  # noise of 1/z: σ_z/z²

    @classmethod
    def of(cls, cloud: PlanePoints, index: np.ndarray | None = None) -> "_Candidates":
        """The points of ``cloud`` (those at ``index`` only, if given), gathered column by column."""
        rows = np.arange(len(cloud)) if index is None else index
        x, y, z = (cloud.points[rows, k] for k in range(3))
        normals = tuple(cloud.normals[rows, k] for k in range(3))
        sigma = cloud.sigma[rows]
        inverse = 1.0 / z
        return cls(x, y, z, normals, sigma, x * inverse, y * inverse, inverse, sigma * inverse * inverse)

    def __len__(self) -> int:
        return len(self.z)


def _gate(plane: Plane, c: _Candidates, config: PlaneSearchConfig) -> np.ndarray:
    """Which candidates are near enough to ``plane``, and face like it, to be fitted to it: within the RANSAC
    distance or ``gate_sigmas`` of their noise along the normal, ``σ_z·d/z``."""
    n, d = plane.normal, plane.offset
    reach = np.maximum(config.ransac_distance_m, (config.gate_sigmas * max(d, 1e-6)) * c.sigma / c.z)
    with np.errstate(invalid="ignore"):
        facing = c.normals[0] * n[0] + c.normals[1] * n[1] + c.normals[2] * n[2] >= np.cos(np.radians(config.max_normal_deg))
    return facing & (np.abs(c.x * n[0] + c.y * n[1] + c.z * n[2] + d) < reach)


def refit_plane(plane: Plane, cloud: PlanePoints, config: PlaneSearchConfig) -> PlaneFit:
    """Iteratively reweighted least squares in inverse depth (Tukey × 1/σ²), starting from ``plane``."""
    return _refit(plane, _Candidates.of(cloud), config)


def _refit(plane: Plane, candidates: _Candidates, config: PlaneSearchConfig) -> PlaneFit:
    """:func:`refit_plane` on prepared candidates.

    The iterates are snapped to a 1e-7 grid (0.1 µm, 6e-6°) until they stop
    moving, and the result is one more step from there: the fit then does not
    depend on which of two near-identical hypotheses RANSAC returned (Open3D's
    parallel RANSAC is not bit-reproducible on several threads, even seeded).
    """
    current = _snap(plane)
    for _ in range(config.refit_iterations):
        step = _irls_step(current, candidates, config)
        if step is None:
            break
        snapped = _snap(step.plane)
        if np.array_equal(snapped.normal, current.normal) and snapped.offset == current.offset:
            break
        current = snapped
    step = _irls_step(current, candidates, config)
    if step is None:
        return PlaneFit(current, 0, len(candidates), float("nan"), float("nan"), float("nan"), float("nan"))
    return _fit_quality(step, candidates)


def _snap(plane: Plane) -> Plane:
    normal = np.round(plane.normal, 7)
    return Plane(normal / np.linalg.norm(normal), round(float(plane.offset), 7))


@dataclass(frozen=True)
class _Step:
    """One reweighted solve: the new plane, the candidates it was fitted to, their weights, the robust
    scale and the weighted normal matrix ``Σ w r rᵀ`` of the rays."""

    plane: Plane
    near: np.ndarray  # candidate indices
    weights: np.ndarray
    scale: float
    normal_matrix: np.ndarray  # (3, 3)


def _irls_step(plane: Plane, c: _Candidates, config: PlaneSearchConfig) -> _Step | None:
    """One reweighted solve from ``plane`` (None if nothing is left to fit)."""
    near = np.flatnonzero(_gate(plane, c, config))
    rx, ry, inverse, sigma_inverse = c.ray_x[near], c.ray_y[near], c.inverse[near], c.sigma_inverse[near]
    g = -plane.normal / plane.offset  # q: 1/z = q·ray
    e = (rx * g[0] + ry * g[1] + g[2] - inverse) / sigma_inverse
    scale = max(1.4826 * float(np.median(np.abs(e))) if len(e) else 0.0, MIN_SCALE)
    u = e / (config.tukey_c * scale)
    weights = np.where(np.abs(u) < 1.0, (1.0 - u * u) ** 2, 0.0) / sigma_inverse**2
    if np.count_nonzero(weights) < 3:
        return None
    wx, wy = weights * rx, weights * ry
    sxy, sx, sy = float(wx @ ry), float(wx.sum()), float(wy.sum())
    normal_matrix = np.array([[float(wx @ rx), sxy, sx], [sxy, float(wy @ ry), sy], [sx, sy, float(weights.sum())]])
    q = np.linalg.solve(normal_matrix, np.array([float(wx @ inverse), float(wy @ inverse), float(weights @ inverse)]))
    return _Step(Plane(-q / np.linalg.norm(q), 1.0 / float(np.linalg.norm(q))), near, weights, scale, normal_matrix)


def _fit_quality(step: _Step, c: _Candidates) -> PlaneFit:
    plane, scale = step.plane, step.scale
    inlier = step.near[step.weights > 0]
    count = len(inlier)
    n = plane.normal
    residual = c.x[inlier] * n[0] + c.y[inlier] * n[1] + c.z[inlier] * n[2] + plane.offset
    rms_mm = 1000.0 * float(np.sqrt(np.mean(residual**2))) if count else float("nan")
    normal_sigma_deg = offset_sigma_mm = float("nan")
    if count >= 3:
        # cov(q) = s²·(Σ w r rᵀ)⁻¹ (weights are 1/σ², rescaled by the observed scale²);
        # n = −q/|q| and d = 1/|q| give cov(n) = d²·P·cov(q)·P (P = I − nnᵀ), var(d) = d⁴·nᵀcov(q)n.
        cov_q = np.linalg.inv(step.normal_matrix) * scale**2
        project = np.eye(3) - np.outer(n, n)
        cov_n = plane.offset**2 * project @ cov_q @ project
        normal_sigma_deg = float(np.degrees(np.sqrt(max(np.linalg.eigvalsh(cov_n)[-1], 0.0))))
        offset_sigma_mm = 1000.0 * plane.offset**2 * float(np.sqrt(max(n @ cov_q @ n, 0.0)))
    return PlaneFit(plane, count, len(c), rms_mm, normal_sigma_deg, offset_sigma_mm, scale)


def find_planes(
    cloud: PlanePoints, up: np.ndarray, config: PlaneSearchConfig, rng: np.random.Generator, seed: int
) -> list[PlaneFit]:
    """The largest planes facing about ``up``, each refitted; its points are removed before the next search."""
    fits: list[PlaneFit] = []
    with np.errstate(invalid="ignore"):
        remaining = np.flatnonzero(cloud.normals @ up >= np.cos(np.radians(config.search_up_deg)))
    for round_ in range(config.max_planes):
        if len(remaining) < 3:
            break
        sample = remaining[rng.choice(len(remaining), min(config.ransac_points, len(remaining)), replace=False)]
        found = ransac_plane(cloud.points[sample], config, seed + round_)
        if found is None or len(found[1]) < 3:
            break
        if len(found[1]) * len(remaining) / len(sample) < _min_inliers(len(cloud), config):
            break  # RANSAC finds the largest plane first: every later one is smaller still
        candidates = _Candidates.of(cloud, remaining)
        fit = _refit(found[0], candidates, config)
        if fit.inliers < _min_inliers(len(cloud), config):
            break
        fits.append(replace(fit, points=len(cloud)))
        taken = _gate(fit.plane, candidates, config)
        if np.count_nonzero(taken) < len(found[1]):  # make progress whatever the refit took
            taken[np.searchsorted(remaining, sample[found[1]])] = True
        remaining = remaining[~taken]
    return fits


def _min_inliers(total: int, config: PlaneSearchConfig) -> float:
    return max(config.min_points, config.min_fraction * total)
