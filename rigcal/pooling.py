"""Pool raw depth frames into one map: per-pixel median of the valid samples."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

BLOCK_PIXELS = 1 << 16  # pixels per frame pooled at a time: the working stack stays a few MB, not frames × image


def valid_depth(depth: np.ndarray) -> np.ndarray:
    """Mask of usable samples: 0, NaN and ±inf mean "no data"."""
    return np.isfinite(depth) & (depth > 0)


def _rows(frames: np.ndarray | Sequence[np.ndarray]) -> tuple[tuple[int, int], list[slice]]:
    """The image shape and the row blocks to pool one at a time."""
    if isinstance(frames, np.ndarray):
        if frames.ndim != 3:
            raise ValueError("expected an (N, H, W) stack of frames")
        shape = frames.shape[1:]
    else:
        shapes = {np.shape(f) for f in frames}
        if not shapes:
            raise ValueError("no frames to pool")
        if len(shapes) != 1 or len(next(iter(shapes))) != 2:
            raise ValueError("expected frames of one (H, W) shape")
        shape = next(iter(shapes))
    step = max(1, BLOCK_PIXELS // max(shape[1], 1))
    return shape, [slice(r, min(r + step, shape[0])) for r in range(0, shape[0], step)]


def _block(frames: np.ndarray | Sequence[np.ndarray], rows: slice) -> np.ndarray:
    """Rows ``rows`` of every frame as one float32 (N, h, W) stack."""
    if isinstance(frames, np.ndarray):
        return np.asarray(frames[:, rows], dtype=np.float32)
    return np.stack([np.asarray(f[rows], dtype=np.float32) for f in frames])


def _median(stack: np.ndarray, min_valid: int) -> np.ndarray:
    """Median over axis 0 of the valid samples; NaN where fewer than ``min_valid``.

    Sorting once (invalid samples pushed to the end as NaN) and picking the
    middle valid element(s) is several times faster than ``np.nanmedian``.
    """
    stack = np.where(valid_depth(stack), stack, np.float32(np.nan))
    count = np.sum(np.isfinite(stack), axis=0)
    stack.sort(axis=0)  # NaN sorts last
    lo = np.clip((count - 1) // 2, 0, None)[None]
    hi = np.clip(count // 2, 0, None)[None]
    lo_val = np.take_along_axis(stack, lo, axis=0)[0]
    hi_val = np.take_along_axis(stack, np.minimum(hi, stack.shape[0] - 1), axis=0)[0]
    median = 0.5 * (lo_val + hi_val)
    median[count < max(min_valid, 1)] = np.nan
    return median.astype(np.float32)


def pool_median(frames: np.ndarray | Sequence[np.ndarray], min_valid: int = 1) -> np.ndarray:
    """Median over the frames of the valid samples of an (N, H, W) stack or N (H, W) frames; NaN where
    fewer than ``min_valid``. Pooled a block of rows at a time: 30 HD720 frames take no second 110 MB."""
    shape, blocks = _rows(frames)
    out = np.empty(shape, dtype=np.float32)
    for rows in blocks:
        out[rows] = _median(_block(frames, rows), min_valid)
    return out


def pool_confidence(frames: np.ndarray | Sequence[np.ndarray], depth_frames: np.ndarray | Sequence[np.ndarray]) -> np.ndarray:
    """Median ZED confidence of the samples that carried depth (lower = better)."""
    shape, blocks = _rows(frames)
    if _rows(depth_frames)[0] != shape or len(frames) != len(depth_frames):
        raise ValueError("confidence and depth frames differ in number or shape")
    out = np.empty(shape, dtype=np.float32)
    for rows in blocks:
        conf = np.where(valid_depth(_block(depth_frames, rows)), _block(frames, rows), np.float32(np.nan))
        pooled = _median(np.where(np.isfinite(conf), conf + 1.0, np.nan), 1) - 1.0  # keep 0-confidence valid
        out[rows] = np.where(np.isfinite(pooled), pooled, np.float32(100.0))
    return out
