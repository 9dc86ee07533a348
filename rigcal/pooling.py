"""Pool raw depth frames into one map: per-pixel median of the valid samples."""

from __future__ import annotations

import numpy as np


def valid_depth(depth: np.ndarray) -> np.ndarray:
    """Mask of usable samples: 0, NaN and ±inf mean "no data"."""
    return np.isfinite(depth) & (depth > 0)


def pool_median(frames: np.ndarray, min_valid: int = 1) -> np.ndarray:
    """Median over axis 0 of the valid samples of an (N, H, W) stack; NaN where fewer than ``min_valid``.

    Sorting once (invalid samples pushed to the end as NaN) and picking the
    middle valid element(s) is several times faster than ``np.nanmedian``.
    """
    frames = np.asarray(frames, dtype=np.float32)
    if frames.ndim != 3:
        raise ValueError("expected an (N, H, W) stack of frames")
    stack = np.where(valid_depth(frames), frames, np.float32(np.nan))
    count = np.sum(np.isfinite(stack), axis=0)
    stack.sort(axis=0)  # NaN sorts last
    lo = np.clip((count - 1) // 2, 0, None)[None]
    hi = np.clip(count // 2, 0, None)[None]
    lo_val = np.take_along_axis(stack, lo, axis=0)[0]
    hi_val = np.take_along_axis(stack, np.minimum(hi, stack.shape[0] - 1), axis=0)[0]
    median = 0.5 * (lo_val + hi_val)
    median[count < max(min_valid, 1)] = np.nan
    return median.astype(np.float32)


def pool_confidence(frames: np.ndarray, depth_frames: np.ndarray) -> np.ndarray:
    """Median ZED confidence of the samples that carried depth (lower = better)."""
    conf = np.where(valid_depth(depth_frames), frames.astype(np.float32), np.float32(np.nan))
    pooled = pool_median(np.where(np.isfinite(conf), conf + 1.0, np.nan)) - 1.0  # keep 0-confidence valid
    return np.where(np.isfinite(pooled), pooled, np.float32(100.0)).astype(np.float32)
