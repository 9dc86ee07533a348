"""Which cameras see the same part of the floor band: shared XZ occupancy.

Each camera's band points occupy cells of a horizontal (XZ) grid. Two cameras
are worth registering when they share enough cells: an occupancy overlap is
stricter than intersecting bounding boxes (two cameras looking along opposite
walls have overlapping boxes and nothing in common). One cell of dilation
absorbs the initial error of the calibration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import OverlapConfig


@dataclass(frozen=True)
class Pair:
    source: str
    target: str
    overlap: float  # shared cells / cells of the smaller camera
    common_cells: int


_SHIFT = 1 << 31  # cell indices within ±2^31 cells


def occupancy(points: np.ndarray, cell: float, dilate: bool = False) -> np.ndarray:
    """Sorted keys of the XZ grid cells holding at least one point (optionally grown by one cell)."""
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    cells = np.floor(points[:, [0, 2]] / cell).astype(np.int64)
    keys = np.unique(cells[:, 0] * _SHIFT + cells[:, 1])
    if dilate:
        keys = np.unique(np.concatenate([keys + dx * _SHIFT + dz for dx in (-1, 0, 1) for dz in (-1, 0, 1)]))
    return keys


def _shared(a: np.ndarray, b: np.ndarray) -> int:
    return len(np.intersect1d(a, b, assume_unique=True))


def overlap_pairs(points: dict[str, np.ndarray], config: OverlapConfig) -> tuple[list[Pair], list[Pair]]:
    """Pairs to register and pairs considered but skipped, best overlap first.

    ``points`` maps camera name → (N, 3) world band points; names keep the
    rig order and a pair is (earlier, later) camera.
    """
    names = list(points)
    occ = {n: occupancy(points[n], config.cell_size) for n in names}
    grown = {n: occupancy(points[n], config.cell_size, dilate=True) for n in names}
    candidates: list[Pair] = []
    for a_i, a in enumerate(names):
        for b in names[a_i + 1 :]:
            if not len(occ[a]) or not len(occ[b]):
                continue
            common = min(_shared(occ[a], grown[b]), _shared(occ[b], grown[a]))
            overlap = common / min(len(occ[a]), len(occ[b]))
            candidates.append(Pair(a, b, float(overlap), int(common)))
    candidates.sort(key=lambda p: -p.overlap)
    enough = [p for p in candidates if p.overlap >= config.min_overlap and p.common_cells >= config.min_common_cells]
    skipped = [p for p in candidates if p not in enough]
    if config.max_partners is not None:
        kept: list[Pair] = []
        degree = {n: 0 for n in names}
        for p in enough:
            if degree[p.source] < config.max_partners or degree[p.target] < config.max_partners:
                kept.append(p)
                degree[p.source] += 1
                degree[p.target] += 1
            else:
                skipped.append(p)
        enough = kept
    return enough, skipped


def partners(pairs: list[Pair], names: list[str]) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {n: [] for n in names}
    for p in pairs:
        out[p.source].append(p.target)
        out[p.target].append(p.source)
    return out
