"""Nearest-neighbour search over a fixed point set (small_gicp's k-d tree, on every core).

small_gicp rather than Open3D's ``core.nns``: the same exact neighbours,
about twice as fast on the band's 1–20k points, and it keeps Open3D's import
(0.5 s on a quick day, 2.4 s on a slow one, a tenth of a 4-camera run) out of
``rigcal refine``.
"""

from __future__ import annotations

import os

import numpy as np
import small_gicp

THREADS = os.cpu_count() or 1
NOT_FOUND = np.iinfo(np.uint64).max  # small_gicp's index where fewer than k points exist


class NeighbourIndex:
    """Exact nearest neighbours among ``points`` (an empty set finds nothing)."""

    def __init__(self, points: np.ndarray):
        points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        # small_gicp's tree crashes the interpreter when built on no points.
        self._tree = small_gicp.KdTree(points, num_threads=THREADS) if len(points) else None

    def nearest(self, query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Index of and distance to each query point's nearest point (index 0, distance inf if none)."""
        idx, d2 = self.k_nearest(query, 1)
        return idx[:, 0], np.sqrt(d2[:, 0])

    def k_nearest(self, query: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` nearest points of each query point, nearest first: indices and squared distances.

        Where fewer than ``k`` points exist the index is 0 and the squared distance inf.
        """
        query = np.ascontiguousarray(query, dtype=np.float64).reshape(-1, 3)
        if self._tree is None or len(query) == 0:
            return np.zeros((len(query), k), dtype=np.int64), np.full((len(query), k), np.inf)
        idx, d2 = self._tree.batch_knn_search(query, k, num_threads=THREADS)
        missing = idx == NOT_FOUND
        idx = idx.astype(np.int64)
        if missing.any():
            idx[missing], d2[missing] = 0, np.inf
        return idx, d2
