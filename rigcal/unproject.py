"""Depth map → camera-frame points, with the filters every stage needs.

Drops invalid depth, pixels whose ZED confidence is above a threshold (ZED
convention: lower is more trustworthy), depth outside a range, and flying
pixels at depth discontinuities. Each point carries its expected depth noise
``sigma`` from the stereo model ``σ_z ≈ z²·σ_d/(f·b)``, inflated by confidence.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from .rig import DepthObservation, Sensor

ZED_BASELINE_M = 0.12


class UnprojectConfig(BaseModel):
    """How depth pixels become points. Defaults suit ZED cameras indoors."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)  # as every stage's config: no "4" for 4, no true for 1.0

    min_depth_m: float = Field(0.3, ge=0, allow_inf_nan=False, description="closer depth is discarded")
    max_depth_m: float = Field(12.0, gt=0, allow_inf_nan=False, description="farther depth is discarded")
    max_confidence: float = Field(
        50.0, gt=0, le=100, description="ZED confidence threshold (1..100, lower = more trustworthy); pixels above it are dropped"
    )
    edge_jump: float = Field(
        0.04, gt=0, allow_inf_nan=False, description="relative depth jump to a 4-neighbour that marks a flying pixel (0.04 = 4 %)"
    )
    stride: int = Field(1, ge=1, description="use every n-th pixel in u and v")
    disparity_noise_px: float = Field(
        0.2, gt=0, allow_inf_nan=False, description="stereo matching noise σ_d in pixels for the noise model"
    )

    @model_validator(mode="after")
    def _depth_range(self) -> "UnprojectConfig":
        if self.max_depth_m <= self.min_depth_m:
            raise ValueError(f"max_depth_m ({self.max_depth_m}) must exceed min_depth_m ({self.min_depth_m})")
        return self


@dataclass
class CameraPoints:
    """Points in the camera's optical frame (OpenCV axes), with per-point depth noise."""

    points: np.ndarray  # (N, 3) float64
    sigma: np.ndarray  # (N,) expected depth noise, metres

    def __len__(self) -> int:
        return len(self.points)


def flying_pixel_mask(depth: np.ndarray, relative_jump: float) -> np.ndarray:
    """True where a pixel's depth differs from a 4-neighbour by more than ``relative_jump`` of itself, or where a
    hole (NaN, ±inf, 0) at least two pixels deep lies beside it.

    A hole's border is unsure ground (occlusions, grazing incidence): dropping it helps (furnished and bare, HD720
    from 3°/10 cm, seeds 1-3: up to 0.03° and 6 mm better than keeping it). A single-pixel hole is not (scattered
    holes, as a confidence threshold leaves on a plain floor): taken as depth 0, every pixel around it was
    dropped, and 10 % of scattered holes cost a 640×360 camera its floor, 30 % every camera's.
    """
    valid = np.isfinite(depth) & (depth > 0)
    z = np.where(valid, depth, 0.0).astype(np.float32)
    bad = np.zeros(z.shape, dtype=bool)
    limit = relative_jump * z
    hole = ~valid
    for axis in (0, 1):
        diff = np.abs(np.diff(z, axis=axis))
        lo = [slice(None)] * 2
        hi = [slice(None)] * 2
        lo[axis], hi[axis] = slice(0, -1), slice(1, None)
        jump = diff > limit[tuple(lo)]
        jump_hi = diff > limit[tuple(hi)]
        # A hole one pixel deep along this axis (a valid pixel right beyond it) is no jump; at the image's edge the
        # hole runs on outside it, as far as anyone knows (a stereo camera's invalid first columns).
        thin = hole & ~_shifted(hole, 1, axis) & ~_shifted(hole, -1, axis)
        jump &= ~thin[tuple(hi)]  # the pixel at lo, its neighbour at hi a thin hole
        jump_hi &= ~thin[tuple(lo)]
        bad[tuple(lo)] |= jump
        bad[tuple(hi)] |= jump_hi
    return bad & valid


def _shifted(mask: np.ndarray, by: int, axis: int) -> np.ndarray:
    """``mask`` moved by ``by`` pixels along ``axis``, True where it moved in from outside (no wrap-around)."""
    out = np.ones_like(mask)
    src, dst = [slice(None)] * mask.ndim, [slice(None)] * mask.ndim
    src[axis], dst[axis] = (slice(0, -by), slice(by, None)) if by > 0 else (slice(-by, None), slice(0, by))
    out[tuple(dst)] = mask[tuple(src)]
    return out


def depth_sigma(z: np.ndarray, fx: float, baseline_m: float, disparity_noise_px: float) -> np.ndarray:
    """Stereo depth noise ``σ_z = z²·σ_d/(f·b)``."""
    return z * z * disparity_noise_px / (fx * baseline_m)


def unproject(sensor: Sensor, obs: DepthObservation, config: UnprojectConfig | None = None) -> CameraPoints:
    """Camera-frame points of the usable pixels of ``obs``."""
    config = config or UnprojectConfig()
    intr = sensor.intrinsics
    s = config.stride
    depth = obs.depth
    keep = np.isfinite(depth) & (depth >= config.min_depth_m) & (depth <= config.max_depth_m)
    if config.edge_jump > 0:
        keep &= ~flying_pixel_mask(depth, config.edge_jump)
    if obs.confidence is not None:
        keep &= obs.confidence <= config.max_confidence
    if s > 1:
        keep = keep[::s, ::s]
        depth = depth[::s, ::s]
        conf = None if obs.confidence is None else obs.confidence[::s, ::s]
    else:
        conf = obs.confidence
    v, u = np.nonzero(keep)
    z = depth[v, u].astype(np.float64)
    c = None if conf is None else conf[v, u].astype(np.float64)
    u = u.astype(np.float64) * s
    v = v.astype(np.float64) * s
    points = np.empty((len(z), 3))
    points[:, 0] = (u - intr.cx) / intr.fx * z
    points[:, 1] = (v - intr.cy) / intr.fy * z
    points[:, 2] = z
    sigma = depth_sigma(z, intr.fx, sensor.baseline_m or ZED_BASELINE_M, config.disparity_noise_px)
    if c is not None:
        # ZED confidence 1 (best) .. threshold: inflate noise up to 2x at the threshold.
        sigma *= 1.0 + c / max(config.max_confidence, 1.0)
    return CameraPoints(points, sigma)
