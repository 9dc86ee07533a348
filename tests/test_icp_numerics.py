"""The ICP stage's numerical kernels: when a Gauss-Newton loop stops."""

from __future__ import annotations

import numpy as np

from rigcal_icp.config import FineConfig
from rigcal_icp.correction import exp_about
from rigcal_icp.fine import Settling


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
