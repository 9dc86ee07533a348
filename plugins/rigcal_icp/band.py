"""The near-floor band of one camera: voxelised world points with trustworthy normals.

Stereo depth noise lies along the viewing rays and grows with z²: at 6 m a
pooled ZED pixel is still a few centimetres off, more than a voxel, so a 3-D
voxel grid cannot average it away (the points of one patch scatter over
several voxels along the ray) and far walls look like fuzz. The pixels are
therefore first pooled in image space, in small blocks of neighbouring pixels
(outliers against the block mean dropped), which averages exactly along the
rays; σ of a block point is ``σ_pixel·√(ρ + (1 − ρ)/n)`` for ``n`` pixels
whose noise is correlated by ``ρ``.

After the ground stage the floor is y = 0, so the band ``floor − margin ≤ y ≤
floor + band_height`` holds the floor and the bottoms of everything standing
on it: wall bottoms, baseboards, furniture legs, box sides. Only the vertical
ones among them can fix yaw and horizontal position.

Per voxel the band keeps the mean point and the mean depth noise σ of the
pixels in it. Normals and planarity come from the covariance of a hybrid
radius / k-NN neighbourhood; the points that are not floor then take theirs
again from each other only, so the floor beside a wall bottom does not tilt
it. A point whose neighbourhood is not planar (an edge, a corner, a thin leg
seen as a line) is dropped, since its mixed normal would corrupt the
point-to-plane residuals. Floor points are then thinned on a
coarser grid and the survivors carry the weight of the points they replace:
the floor's information is unchanged, but the few hundred vertical points are
no longer outnumbered a hundred to one when the correspondence search, the
robust scale and the observability analysis look at the pair.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rigcal import poses
from rigcal.rig import Intrinsics
from rigcal.unproject import ZED_BASELINE_M, CameraPoints

from .config import BandConfig
from .eig3 import smallest_eigenpairs
from .neighbours import NeighbourIndex


@dataclass
class BandCloud:
    """Band points of one camera at one voxel size, in world coordinates."""

    points: np.ndarray  # (N, 3) world
    normals: np.ndarray  # (N, 3) unit, oriented towards the camera
    sigma: np.ndarray  # (N,) random depth noise of the voxel's mean, metres
    bias: np.ndarray  # (N,) expected smooth depth bias at this range (does not average away), metres
    weight: np.ndarray  # (N,) how many voxels the point stands for (floor thinning)
    is_floor: np.ndarray  # (N,) bool
    center: np.ndarray  # (3,) camera centre, world
    voxel_size: float

    def __len__(self) -> int:
        return len(self.points)

    def subset(self, mask: np.ndarray) -> "BandCloud":
        return BandCloud(
            self.points[mask],
            self.normals[mask],
            self.sigma[mask],
            self.bias[mask],
            self.weight[mask],
            self.is_floor[mask],
            self.center,
            self.voxel_size,
        )


@dataclass
class BandPoints:
    """Raw (not yet voxelised) band points of one camera, world coordinates."""

    points: np.ndarray  # (N, 3)
    sigma: np.ndarray  # (N,) random depth noise
    depth: np.ndarray  # (N,) depth along the optical axis
    center: np.ndarray  # (3,)
    focal_baseline: float  # f·b of the camera, pixels·metres
    exact: bool = False  # the camera's measured floor noise is below ``pool_min_noise_m``: (nearly) exact depth


def pooled_sigma(sigma: np.ndarray, count: np.ndarray, correlation: float) -> np.ndarray:
    """Noise of the mean of ``count`` samples of noise ``sigma`` correlated by ``correlation``."""
    return sigma * np.sqrt(correlation + (1.0 - correlation) / np.maximum(count, 1))


def floor_noise(cam: CameraPoints, world_from_camera: np.ndarray, floor_y: float = 0.0) -> float:
    """The camera's measured depth noise on the floor, as metres per metre² of depth (σ ≈ a·z²).

    After the ground stage the floor is the plane y = floor: the spread of the
    floor pixels' heights, against depth², is what the camera's noise really
    is (0 for exact depth), whatever the noise model says.
    """
    pts = np.asarray(cam.points)
    y = pts @ world_from_camera[1, :3] + world_from_camera[1, 3] - floor_y
    near = np.abs(y) < 0.05
    if near.sum() < 100:
        return float("inf")
    dev = np.abs(y[near] - np.median(y[near]))
    return 1.4826 * float(np.median(dev / np.maximum(pts[near, 2], 0.1) ** 2))


def block_size(intrinsics: Intrinsics, config: BandConfig, noise_at_range: float = float("inf")) -> int:
    """Pixel block for pooling: the configured one, or about width/320 when the measured noise needs it."""
    if config.pixel_block is not None:
        return config.pixel_block
    if noise_at_range < config.pool_min_noise_m:
        return 1  # (nearly) exact depth: pooling would only mix neighbouring surfaces at creases
    return max(1, int(round(intrinsics.width / 320.0)))


def pool_blocks(cam: CameraPoints, intrinsics: Intrinsics, block: int, config: BandConfig) -> CameraPoints:
    """Mean point of each ``block``×``block`` pixel block (camera frame), outliers to the block mean dropped."""
    pts = np.asarray(cam.points)
    if block <= 1 or len(pts) == 0:
        return cam
    z = pts[:, 2]
    u = np.rint(pts[:, 0] / z * intrinsics.fx + intrinsics.cx).astype(np.int64)
    v = np.rint(pts[:, 1] / z * intrinsics.fy + intrinsics.cy).astype(np.int64)
    np.clip(u, 0, intrinsics.width - 1, out=u)
    np.clip(v, 0, intrinsics.height - 1, out=v)
    columns = intrinsics.width // block + 1
    key = (v // block) * columns + u // block
    size = int(key.max()) + 1
    count = np.bincount(key, minlength=size).astype(float)
    mean_z = np.bincount(key, z, size) / np.maximum(count, 1.0)
    sigma = np.asarray(cam.sigma)
    keep = (np.abs(z - mean_z[key]) <= config.block_reject * np.maximum(sigma, 0.005 * z)).astype(float)
    n = np.bincount(key, keep, size)
    ok = n > 0
    out = np.empty((int(ok.sum()), 3))
    for axis in range(3):
        out[:, axis] = np.bincount(key, pts[:, axis] * keep, size)[ok] / n[ok]
    mean_sigma = np.bincount(key, sigma * keep, size)[ok] / n[ok]
    return CameraPoints(out, pooled_sigma(mean_sigma, n[ok], config.noise_correlation))


def depth_bias(z: np.ndarray, focal_baseline: float, bias_px: float) -> np.ndarray:
    """Depth error of a disparity bias of ``bias_px``: ``z²·bias/(f·b)``."""
    return z * z * bias_px / focal_baseline


def select_band(
    cam: CameraPoints,
    world_from_camera: np.ndarray,
    config: BandConfig,
    floor_y: float = 0.0,
    focal_baseline: float = 72.0,
) -> BandPoints:
    """The camera's points in the near-floor band, mapped into the world."""
    pts = np.asarray(cam.points)
    y = pts @ world_from_camera[1, :3] + world_from_camera[1, 3]
    keep = (y >= floor_y - config.floor_margin) & (y <= floor_y + config.band_height)
    world = poses.transform_points(world_from_camera, pts[keep])
    return BandPoints(world, np.asarray(cam.sigma)[keep], pts[keep, 2], world_from_camera[:3, 3].copy(), focal_baseline)


_BITS = 21  # cell indices per axis, counted from the cloud's own lowest cell: 2^21 cells (84 km at 4 cm) of extent


def _voxel_keys(points: np.ndarray, size: float, origin: np.ndarray | None = None) -> np.ndarray:
    """One int64 per voxel of the grid with a corner at ``origin`` (default the world's), ordered as the (x, y, z)
    cell indices; relative to the lowest cell, so a rig far from its world's origin (map coordinates) packs as
    well as one at it."""
    cells = np.floor((points if origin is None else points - origin) / size).astype(np.int64)
    cells -= cells.min(axis=0)
    if cells.max(initial=0) >= 1 << _BITS:
        raise ValueError(f"a cloud {cells.max() * size:.0f} m across does not fit the voxel keys")
    return (cells[:, 0] << (2 * _BITS)) | (cells[:, 1] << _BITS) | cells[:, 2]


def voxel_average(points: np.ndarray, values: np.ndarray, size: float, origin: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean point and mean values (N,) or (N, k) per occupied voxel (a grid with a corner at ``origin``), and the
    voxel's point count."""
    values = np.asarray(values, dtype=float)
    if len(points) == 0:
        return np.zeros((0, 3)), np.zeros((0, *values.shape[1:])), np.zeros(0, dtype=np.int64)
    _, inverse, counts = np.unique(_voxel_keys(points, size, origin), return_inverse=True, return_counts=True)
    m = len(counts)
    mean = np.empty((m, 3))
    for axis in range(3):
        mean[:, axis] = np.bincount(inverse, points[:, axis], m) / counts
    if values.ndim == 1:
        out = np.bincount(inverse, values, m) / counts
    else:
        out = np.column_stack([np.bincount(inverse, values[:, k], m) / counts for k in range(values.shape[1])])
    return mean, out, counts


def voxel_representatives(points: np.ndarray, size: float, origin: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Index of one point per voxel of ``size`` (a grid with a corner at ``origin``) and how many points that voxel holds."""
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    _, first, counts = np.unique(_voxel_keys(points, size, origin), return_index=True, return_counts=True)
    return first, counts


def local_geometry(points: np.ndarray, radius: float, max_nn: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals, and the covariance's smallest eigenvalue and trace, of hybrid radius/k-NN neighbourhoods.

    Returns ``(normals, spread)``, ``spread`` (N, 2) the smallest eigenvalue
    and the trace: what a planarity test needs. A neighbourhood is a point's
    ``max_nn`` nearest points (itself included) within ``radius``, as in
    Open3D's hybrid search; one with fewer than 3 points gets an isotropic
    unit covariance, which no planarity test accepts.
    """
    n = len(points)
    if n == 0:
        return np.zeros((0, 3)), np.zeros((0, 2))
    idx, d2 = NeighbourIndex(points).k_nearest(points, min(max_nn, n))
    inside = d2 < radius * radius
    count = inside.sum(axis=1)
    # Offsets from the point itself keep the sums well conditioned; a neighbour beyond the radius is
    # replaced by the point itself, whose offset is zero. One coordinate at a time: 3x faster than (N, k, 3).
    idx = np.where(inside, idx, np.arange(n)[:, None])
    rel = [points[:, c][idx] - points[:, c, None] for c in range(3)]
    mean = np.column_stack([r.sum(axis=1) for r in rel]) / count[:, None]
    cov = np.empty((n, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            cov[:, i, j] = cov[:, j, i] = np.einsum("nk,nk->n", rel[i], rel[j]) / count - mean[:, i] * mean[:, j]
    cov[count < 3] = np.eye(3)
    smallest, normals = smallest_eigenpairs(cov)
    return normals, np.column_stack([np.clip(smallest, 0.0, None), np.trace(cov, axis1=1, axis2=2)])


def planar_mask(spread: np.ndarray, depth: np.ndarray, normals: np.ndarray, config: BandConfig, exact: bool = False) -> np.ndarray:
    """Neighbourhoods that are planar: thin for their size, or no thicker than the camera's noise at their range.

    ``spread`` holds each neighbourhood's smallest covariance eigenvalue and
    its trace (:func:`local_geometry`).

    A far wall's points are noisy, so its relative thickness can exceed a
    fixed threshold that near corners already fail; its thickness is still
    what the noise explains, which a corner's is not. The noise is measured,
    not modelled: the floor is a plane, so the thickness of floor
    neighbourhoods against depth² gives this camera's actual noise law
    (≈ 0 for exact depth, where only thin neighbourhoods pass). With exact
    depth, "thin" is judged by ``exact_surface_variation``: there nothing but a
    corner's few stray points can thicken a neighbourhood, and they tilt its
    normal by a degree or two, enough to turn a pair by 0.02°.
    """
    thickness = np.sqrt(spread[:, 0])
    total = np.maximum(spread[:, 1], 1e-18)
    thin = spread[:, 0] / total <= (config.exact_surface_variation if exact else config.max_surface_variation)
    floor = np.abs(normals[:, 1]) >= np.cos(np.radians(10.0))
    if config.noise_planarity <= 0 or floor.sum() < 50:
        return thin
    per_depth2 = float(np.median(thickness[floor] / np.maximum(depth[floor], 0.1) ** 2))
    noisy_plane = thickness <= config.noise_planarity * per_depth2 * depth**2
    return thin | noisy_plane


def snap_normals(normals: np.ndarray, within_deg: float) -> None:
    """Make nearly horizontal surfaces exactly horizontal and nearly vertical ones exactly vertical (in place).

    After the ground stage the world is gravity-aligned to ~0.05°, far better
    than a normal from a 12 cm neighbourhood of noisy points (0.5–3°). A floor
    normal tilted by noise leaks the floor's thousands of residuals into yaw
    and XZ, where they pull with the floor's biases instead of the walls'
    geometry; snapping removes that leak.
    """
    if within_deg <= 0:
        return
    ny = normals[:, 1]
    horizontal = np.abs(ny) >= np.cos(np.radians(within_deg))
    normals[horizontal] = np.outer(np.sign(ny[horizontal]), [0.0, 1.0, 0.0])
    vertical = np.abs(ny) <= np.sin(np.radians(within_deg))
    flat = normals[vertical].copy()
    flat[:, 1] = 0.0
    normals[vertical] = flat / np.linalg.norm(flat, axis=1, keepdims=True)


def build_cloud(band: BandPoints, voxel_size: float, config: BandConfig, with_normals: bool = True,
                origin: np.ndarray | None = None) -> BandCloud:
    """Voxelise a camera's band (a grid with a corner at ``origin``, default the world's); with normals, drop
    non-planar points and thin the floor."""
    points, values, count = voxel_average(band.points, np.column_stack([band.sigma, band.depth]), voxel_size, origin)
    sigma = pooled_sigma(values[:, 0], count, config.noise_correlation)
    depth = values[:, 1]
    bias = depth_bias(depth, band.focal_baseline, config.depth_bias_px)
    n = len(points)
    if not with_normals or n == 0:
        normals = np.zeros((n, 3))
        return BandCloud(points, normals, sigma, bias, np.ones(n), np.zeros(n, dtype=bool), band.center, voxel_size)
    radius = max(config.normal_radius, 2.0 * voxel_size)
    normals, spread = local_geometry(points, radius, config.normal_max_nn)
    is_floor = np.abs(normals[:, 1]) >= np.cos(np.radians(config.floor_normal_deg))
    # The rest (wall bottoms, baseboards, legs, box sides) take their normals and planarity from
    # each other only: floor points within the radius of a wall bottom tilt its normal (12-16° in
    # the bottom 8 cm of a ZED wall at 5 m), and that tilt turns a pair by 0.05-0.2°.
    rest = ~is_floor
    if rest.sum() >= 3:
        normals[rest], spread[rest] = local_geometry(points[rest], radius, config.normal_max_nn)
    # Orient towards the camera: a surface is seen from its front.
    flip = np.einsum("ij,ij->i", normals, band.center - points) < 0
    normals[flip] *= -1.0
    planar = planar_mask(spread, depth, normals, config, band.exact)
    snap_normals(normals, config.snap_normals_deg)
    cloud = BandCloud(points, normals, sigma, bias, np.ones(n), is_floor, band.center, voxel_size)
    cloud = cloud.subset(planar)
    return thin_floor(cloud, config.floor_subsample, origin)


def thin_floor(cloud: BandCloud, factor: float, origin: np.ndarray | None = None) -> BandCloud:
    """Keep one floor point per cell of ``factor`` voxels; it carries the weight of the cell."""
    if factor <= 1.0 or not cloud.is_floor.any():
        return cloud
    floor = np.flatnonzero(cloud.is_floor)
    first, counts = voxel_representatives(cloud.points[floor], factor * cloud.voxel_size, origin)
    keep = np.zeros(len(cloud), dtype=bool)
    keep[~cloud.is_floor] = True
    keep[floor[first]] = True
    weight = cloud.weight.copy()
    weight[floor[first]] = counts
    cloud.weight = weight
    return cloud.subset(keep)


@dataclass
class CameraBand:
    """Everything the registration needs of one camera: raw band points and one cloud per level."""

    name: str
    raw: BandPoints
    levels: list[BandCloud]  # coarse to fine, with normals
    pooled: CameraPoints  # camera frame, pooled: what the band is selected from at any pose
    floor_y: float = 0.0

    @property
    def center(self) -> np.ndarray:
        return self.raw.center


def camera_band(
    name: str,
    cam: CameraPoints,
    intrinsics: Intrinsics,
    world_from_camera: np.ndarray,
    level_voxels: list[float],
    config: BandConfig,
    baseline_m: float = ZED_BASELINE_M,
    floor_y: float = 0.0,
    stride: int = 1,
    unproject_at: Callable[[int], CameraPoints] | None = None,
) -> CameraBand:
    """Pool, select, voxelise and analyse one camera's band at every level voxel size.

    ``cam`` holds every ``stride``-th pixel. A pixel block must hold several of
    them for pooling to average anything: with ``unproject_at`` (the camera's
    points at a given stride), a block narrower than two strides is pooled
    from points unprojected at ``block // 2`` instead. 672×376 pools 2×2
    blocks; from the ground stage's every second pixel each block held one
    point, so nothing was averaged and three pixels in four were never used
    (4 cameras, seed 1: 0.70° / 40.3 mm -> 0.13° / 12.2 mm).
    """
    noise = floor_noise(cam, world_from_camera, floor_y) * config.pool_reference_depth_m**2
    block = block_size(intrinsics, config, noise)
    if unproject_at is not None and 1 < block < 2 * stride:
        cam = unproject_at(max(1, block // 2))
    pooled = pool_blocks(cam, intrinsics, block, config)
    raw = select_band(pooled, world_from_camera, config, floor_y, intrinsics.fx * baseline_m)
    raw.exact = noise < config.pool_min_noise_m
    return CameraBand(name, raw, [build_cloud(raw, v, config) for v in level_voxels], pooled, floor_y)


def band_at(band: CameraBand, world_from_camera: np.ndarray, level_voxels: list[float], config: BandConfig,
            origin: np.ndarray | None = None) -> CameraBand:
    """The same camera's band with the camera at ``world_from_camera``: selected and voxelised again (on the grid
    with a corner at ``origin``), not pooled again."""
    raw = select_band(band.pooled, world_from_camera, config, band.floor_y, band.raw.focal_baseline)
    raw.exact = band.raw.exact
    return CameraBand(band.name, raw, [build_cloud(raw, v, config, origin=origin) for v in level_voxels], band.pooled, band.floor_y)
