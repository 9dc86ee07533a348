"""Surface normals of camera points, from their neighbours on the depth image grid.

The points of :func:`rigcal.unproject.unproject` sit on the pixel grid (every
``stride``-th pixel), so each point's grid cell is recovered exactly from
``u = fx·x/z + cx``. The normal is the cross product of the central
differences ``±step`` cells along u and v: cheap, and good enough to tell a
floor (normal up) from the vertical faces standing on it (normal sideways),
whose lowest centimetres are within the depth noise of the floor.
"""

from __future__ import annotations

import numpy as np

from rigcal.rig import Intrinsics


def grid_normals(points: np.ndarray, intrinsics: Intrinsics, stride: int, step: int, one_sided: bool = False) -> np.ndarray:
    """(N, 3) unit normals (float32) pointing toward the camera; NaN where a neighbour is missing.

    ``one_sided``: where one of the two neighbours along an axis is missing, the difference between the point
    and the other (NaN only where both are).
    """
    rows, cols = -(-intrinsics.height // stride) + 2 * step, -(-intrinsics.width // stride) + 2 * step
    z = points[:, 2]
    iu = np.rint((points[:, 0] / z * intrinsics.fx + intrinsics.cx) / stride).astype(np.int64) + step
    iv = np.rint((points[:, 1] / z * intrinsics.fy + intrinsics.cy) / stride).astype(np.int64) + step
    cell = iv * cols + iu
    grid = np.full((3, rows * cols), np.nan, dtype=np.float32)
    grid[:, cell] = points.T
    grid = grid.reshape(3, rows, cols)
    inner = (slice(step, rows - step), slice(step, cols - step))
    centre = grid[(slice(None), *inner)]
    du = _difference(grid[:, step:-step, 2 * step :], centre, grid[:, step:-step, : -2 * step], one_sided)  # ±step along u
    dv = _difference(grid[:, 2 * step :, step:-step], centre, grid[:, : -2 * step, step:-step], one_sided)  # ±step along v
    normal = np.stack(
        [du[1] * dv[2] - du[2] * dv[1], du[2] * dv[0] - du[0] * dv[2], du[0] * dv[1] - du[1] * dv[0]]
    )
    toward = np.sign(-np.einsum("kij,kij->ij", normal, centre))  # normals face the camera at the origin
    with np.errstate(invalid="ignore", divide="ignore"):
        normal *= toward / np.sqrt(np.einsum("kij,kij->ij", normal, normal))
    full = np.full((3, rows, cols), np.nan, dtype=np.float32)
    full[(slice(None), *inner)] = normal
    return full.reshape(3, -1)[:, cell].T


def _difference(after: np.ndarray, centre: np.ndarray, before: np.ndarray, one_sided: bool) -> np.ndarray:
    """``after − before``; with ``one_sided``, ``after − centre`` or ``centre − before`` where the other is missing."""
    central = after - before
    if not one_sided:
        return central
    return np.where(np.isnan(after), centre - before, np.where(np.isnan(before), after - centre, central))
