"""Nearest-neighbour search over a fixed point set (Open3D's batch k-NN, all cores)."""

from __future__ import annotations

import numpy as np
import open3d.core as o3c  # loaded with the stage (0.4 s), not inside its timed computation


class NeighbourIndex:
    """Nearest-neighbour search over a fixed point set (Open3D, all cores)."""

    def __init__(self, points: np.ndarray):
        self._nns = o3c.nns.NearestNeighborSearch(o3c.Tensor(np.ascontiguousarray(points, dtype=np.float64)))
        self._nns.knn_index()

    def nearest(self, query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if len(query) == 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        idx, d2 = self._nns.knn_search(o3c.Tensor(np.ascontiguousarray(query, dtype=np.float64)), 1)
        return idx.numpy()[:, 0].astype(np.int64), np.sqrt(d2.numpy()[:, 0])
