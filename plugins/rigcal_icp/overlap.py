"""Which cameras see the same part of the floor band: shared XZ occupancy.

Each camera's band points occupy cells of a horizontal (XZ) grid. Two cameras
are worth registering when they share enough cells: an occupancy overlap is
stricter than intersecting bounding boxes (two cameras looking along opposite
walls have overlapping boxes and nothing in common). One cell of dilation
absorbs the initial error of the calibration.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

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


class Components:
    """Which cameras the pairs added so far connect (union-find)."""

    def __init__(self, names: list[str], pairs: list[Pair] = ()) -> None:
        self._group = {n: n for n in names}
        for p in pairs:
            self.join(p)

    def root(self, n: str) -> str:
        group = self._group
        while group[n] != n:
            group[n] = group[group[n]]
            n = group[n]
        return n

    def join(self, pair: Pair) -> bool:
        """Connect the pair's cameras; True if they were apart."""
        a, b = self.root(pair.source), self.root(pair.target)
        if a == b:
            return False
        self._group[a] = b
        return True


class Skipped(NamedTuple):
    pair: Pair
    reason: str
    spare: bool = False  # overlapping enough, left out by ``max_partners`` only: a stand-in for a rejected pair


def overlap_pairs(points: dict[str, np.ndarray], config: OverlapConfig) -> tuple[list[Pair], list[Skipped]]:
    """Pairs to register and pairs considered but skipped (with why), best overlap first.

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
    skipped = [Skipped(p, f"too little shared floor area (overlap {p.overlap:.2f}, {p.common_cells} cells)")
               for p in candidates if p not in enough]
    if config.max_partners is None:
        return enough, skipped
    kept = _limit_partners(enough, names, config.max_partners)
    skipped += [Skipped(p, f"both cameras already have {config.max_partners} or more partners (overlap.max_partners)", spare=True)
                for p in enough if p not in kept]
    return kept, skipped


def _limit_partners(pairs: list[Pair], names: list[str], max_partners: int) -> list[Pair]:
    """The best-overlapping pairs that connect what ``pairs`` connects (a maximum spanning forest,
    whatever the degrees it needs), then more of the best while either camera has fewer than
    ``max_partners`` partners. Best overlap first, as ``pairs``."""
    forest = Components(names)
    tree = {k for k, p in enumerate(pairs) if forest.join(p)}
    degree = {n: 0 for n in names}
    for k in tree:
        degree[pairs[k].source] += 1
        degree[pairs[k].target] += 1
    kept = set(tree)
    for k, p in enumerate(pairs):
        if k not in tree and (degree[p.source] < max_partners or degree[p.target] < max_partners):
            kept.add(k)
            degree[p.source] += 1
            degree[p.target] += 1
    return [p for k, p in enumerate(pairs) if k in kept]


def partners(pairs: list[Pair], names: list[str]) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {n: [] for n in names}
    for p in pairs:
        out[p.source].append(p.target)
        out[p.target].append(p.source)
    return out
