"""The ICP stage's numerical kernels: closed-form 3×3 eigenpairs, neighbour search, neighbourhoods, when a loop stops."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rigcal_icp.band import local_geometry
from rigcal_icp.config import FineConfig
from rigcal_icp.correction import exp_about
from rigcal_icp.eig3 import smallest_eigenpairs
from rigcal_icp.fine import Settling
from rigcal_icp.neighbours import NeighbourIndex


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between unit vectors up to sign."""
    return np.degrees(np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", a, b)), 0.0, 1.0)))


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    spread=st.sampled_from([(1e-12, 1e-3, 3e-3), (1e-6, 2e-3, 2e-3), (1e-4, 1e-3, 5e-3), (0.0, 0.0, 1.0), (0.5, 0.5, 0.5)]),
)
def test_smallest_eigenpair_agrees_with_lapack(seed, spread):
    """Planes (one tiny eigenvalue), discs with a double largest eigenvalue, lines (double smallest) and
    isotropic blobs, in random orientations: the smallest eigenvalue within 1e-12 of the trace, and where it
    is single, its eigenvector within 1e-5° of LAPACK's."""
    rng = np.random.default_rng(seed)
    rotations = np.linalg.qr(rng.normal(size=(50, 3, 3)))[0]
    lam = np.asarray(spread) * rng.uniform(0.5, 2.0, size=(50, 1))
    a = np.einsum("nij,nj,nkj->nik", rotations, lam, rotations)
    values, vectors = smallest_eigenpairs(a)
    expected, expected_vectors = np.linalg.eigh(a)
    trace = np.trace(a, axis1=1, axis2=2)
    assert np.all(np.abs(values - expected[:, 0]) <= 1e-12 * np.maximum(trace, 1e-300))
    assert np.allclose(np.linalg.norm(vectors, axis=1), 1.0)
    # Every returned vector is an eigenvector of the smallest eigenvalue (any of them, where it is multiple).
    residual = np.einsum("nij,nj->ni", a, vectors) - values[:, None] * vectors
    assert np.all(np.linalg.norm(residual, axis=1) <= 1e-9 * np.maximum(trace, 1e-300))
    single = expected[:, 1] - expected[:, 0] > 1e-3 * trace
    assert np.all(_angle_deg(vectors[single], expected_vectors[single, :, 0]) < 1e-5)


def test_smallest_eigenpair_of_degenerate_matrices():
    zero, identity = np.zeros((3, 3)), np.eye(3)
    line = np.outer([1.0, 2.0, 3.0], [1.0, 2.0, 3.0]) / 14.0
    values, vectors = smallest_eigenpairs(np.stack([zero, identity, line]))
    assert np.allclose(values, [0.0, 1.0, 0.0], atol=1e-15)
    assert np.allclose(np.linalg.norm(vectors, axis=1), 1.0)
    assert abs(vectors[2] @ np.array([1.0, 2.0, 3.0])) < 1e-9  # orthogonal to the line
    assert smallest_eigenpairs(np.zeros((0, 3, 3)))[1].shape == (0, 3)


def test_neighbour_index_is_exact_and_survives_edge_cases():
    rng = np.random.default_rng(0)
    points, queries = rng.uniform(-1, 1, (2000, 3)), rng.uniform(-1.2, 1.2, (300, 3))
    brute = np.linalg.norm(queries[:, None] - points[None], axis=2)
    idx, dist = NeighbourIndex(points).nearest(queries)
    assert np.array_equal(idx, brute.argmin(axis=1)) and np.allclose(dist, brute.min(axis=1))
    k_idx, k_d2 = NeighbourIndex(points[:3]).k_nearest(queries[:5], 5)  # fewer points than k
    assert np.all(np.isinf(k_d2[:, 3:])) and np.all(k_idx[:, 3:] == 0) and np.all(np.isfinite(k_d2[:, :3]))
    empty_idx, empty_dist = NeighbourIndex(np.zeros((0, 3))).nearest(queries[:4])  # small_gicp would crash
    assert empty_idx.shape == (4,) and np.all(np.isinf(empty_dist))
    assert NeighbourIndex(points).nearest(np.zeros((0, 3)))[0].shape == (0,)


def test_local_geometry_is_the_hybrid_neighbourhood_covariance():
    """Normals, smallest eigenvalue and trace are those of each point's ``max_nn`` nearest points within the
    radius (brute force here); a point with fewer than 3 such points gets the isotropic unit covariance."""
    rng = np.random.default_rng(1)
    floor = np.column_stack([rng.uniform(0, 1, 600), rng.normal(0, 0.002, 600), rng.uniform(0, 1, 600)])
    wall = np.column_stack([rng.uniform(0, 1, 200), rng.uniform(0, 0.3, 200), 1.0 + rng.normal(0, 0.002, 200)])
    lonely = np.array([[5.0, 5.0, 5.0]])
    points = np.vstack([floor, wall, lonely])
    radius, max_nn = 0.1, 30
    normals, spread = local_geometry(points, radius, max_nn)
    d = np.linalg.norm(points[:, None] - points[None], axis=2)
    for i in rng.choice(len(points) - 1, 40, replace=False):
        order = np.argsort(d[i], kind="stable")[:max_nn]
        near = points[order[d[i, order] < radius]]
        cov = np.cov(near.T, bias=True)
        w, v = np.linalg.eigh(cov)
        assert abs(spread[i, 0] - w[0]) < 1e-12 and abs(spread[i, 1] - w.sum()) < 1e-12
        assert _angle_deg(normals[i : i + 1], v[None, :, 0])[0] < 1e-4
    assert spread[-1, 0] == pytest.approx(1.0) and spread[-1, 1] == pytest.approx(3.0)  # no planarity test passes it


def _pose(deg: float, mm: float, axis: int = 1) -> np.ndarray:
    xi = np.zeros(6)
    xi[axis], xi[3] = np.radians(deg), mm / 1000.0
    return exp_about(xi, np.zeros(3))


def test_settling_stops_on_a_small_step_or_a_cycle_of_matches():
    config, center = FineConfig(), np.zeros(3)
    small = np.r_[np.full(3, 0.1 * np.radians(config.tolerance_deg) / 3), np.zeros(3)]
    assert Settling(config, center).done(small, np.eye(4))

    # Matches flipping between sets: the pose goes a → b → c → a, every step far above the tolerance.
    a, b, c = _pose(0.0, 0.0), _pose(3e-3, 0.07), _pose(-2e-3, 0.05, axis=2)
    step = np.r_[np.full(3, np.radians(2e-3)), np.full(3, 5e-5)]
    s = Settling(config, center)
    assert [s.done(step, t) for t in (a, b, c, a)] == [False, False, False, True]

    # Converging, however slowly, is not a cycle: it stops where its step falls within the tolerance.
    s = Settling(config, center)
    for k in range(1, 100):
        pose = _pose(1.0 - 0.8**k, 10.0 * (1.0 - 0.8**k))
        moved = np.r_[0.0, np.radians(0.2 * 0.8**k), 0.0, 0.002 * 0.8**k, 0.0, 0.0]  # pose ← exp(moved) · previous
        if s.done(moved, pose):
            break
    assert np.radians(0.2 * 0.8**k) < np.radians(config.tolerance_deg) and 0.002 * 0.8**k < config.tolerance_m
    assert not (np.radians(0.2 * 0.8 ** (k - 1)) < np.radians(config.tolerance_deg) and 0.002 * 0.8 ** (k - 1) < config.tolerance_m)


def test_settling_forgets_poses_older_than_its_memory():
    config, center = FineConfig(), np.zeros(3)
    step = np.r_[np.full(3, np.radians(1e-2)), np.zeros(3)]
    s = Settling(config, center)
    start = _pose(0.0, 0.0)
    visits = [start] + [_pose(0.01 * (k + 1), 0.0) for k in range(Settling.MEMORY)] + [start]
    assert not any(s.done(step, t) for t in visits)
