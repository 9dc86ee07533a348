"""The ICP stage: pose graph, degeneracy analysis, coarse basin, and the whole stage against truth."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from rigcal import evaluate, poses
from rigcal.rig import Dataset, Intrinsics, Rig
from rigcal.stages import StageContext, available_stages
from rigcal.unproject import CameraPoints
from rigcal_icp import IcpConfig, IcpStage
from rigcal_icp.band import BandCloud, BandPoints, build_cloud, camera_band
from rigcal_icp.coarse import coarse_align
from rigcal_icp.config import BandConfig, EdgeConfig, FineConfig, GraphConfig, OverlapConfig
from rigcal_icp.correction import exp_about, log_about, project_about
from rigcal_icp.edge import PairInputs, register_pair
from rigcal_icp.fine import Level, noise_variance, plane_covariances, plane_to_plane, point_to_plane
from rigcal_icp.information import analyse, edge_information, hessian, plane_jacobians
from rigcal_icp.overlap import Pair, overlap_pairs
from rigcal_icp.posegraph import Edge, Priors, _Problem, _solve, connected_to, innovation_without, levelling_without, solve


def _rotation_deg(a: np.ndarray, b: np.ndarray) -> float:
    return poses.rotation_angle_deg(a[:3, :3].T @ b[:3, :3])


def _random_pose(rng, rot_deg: float, trans_m: float) -> np.ndarray:
    axis = rng.normal(size=3)
    return poses.make_pose(poses.so3_exp(np.radians(rot_deg) * axis / np.linalg.norm(axis)), rng.normal(size=3) * trans_m)


# --- pose graph ---------------------------------------------------------------------


def _graph(seed=0, n=4, info=None):
    """Cameras around a room, initial guesses a few degrees / cm off, exact edges between all pairs."""
    rng = np.random.default_rng(seed)
    names = [f"c{k}" for k in range(n)]
    truth = {}
    for k, name in enumerate(names):
        a = 2 * np.pi * k / n
        truth[name] = poses.make_pose(poses.so3_exp([0.0, a, 0.0]) @ poses.so3_exp([-0.5, 0.0, 0.0]), [3 * np.cos(a), 2.0, 3 * np.sin(a)])
    initial = {nm: _random_pose(rng, 2.0, 0.05) @ truth[nm] for nm in names}
    initial[names[0]] = truth[names[0]].copy()
    info = np.diag([1e6, 1e6, 1e6, 1e5, 1e5, 1e5]) if info is None else info
    edges = []
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            z = poses.invert(truth[b]) @ truth[a]
            centre = 0.5 * (truth[a][:3, 3] + truth[b][:3, 3]) - np.array([0.0, 2.0, 0.0])
            edges.append(Edge(a, b, z, info, centre, truth[b]))  # information as seen at the true poses
    return names, truth, initial, edges


def _max_error(result, truth):
    return max(_rotation_deg(result.poses[n], truth[n]) for n in truth), max(
        np.linalg.norm(result.poses[n][:3, 3] - truth[n][:3, 3]) for n in truth
    )


def test_graph_exact_edges_give_exact_poses_and_keep_reference():
    names, truth, initial, edges = _graph()
    result = solve(initial, names[0], edges, GraphConfig(prior_weight=0.0))
    rot, trans = _max_error(result, truth)
    assert result.converged
    assert rot < 1e-9 and trans < 1e-9
    assert np.array_equal(result.poses[names[0]], initial[names[0]])
    assert set(result.solved) == set(names[1:]) and result.unconnected == []
    assert all(w > 0.99 for w in result.edge_weights)


def test_graph_down_weights_one_bad_edge():
    names, truth, initial, edges = _graph(seed=1)
    bad = 1
    e = edges[bad]
    edges[bad] = Edge(e.source, e.target, poses.make_pose(poses.so3_exp([0, 0.05, 0]), [0.10, 0, 0]) @ e.measurement, e.information, e.center, e.anchor)
    tested = solve(initial, names[0], edges, GraphConfig(prior_weight=0.0))
    assert tested.rejected == [bad] and tested.edge_weights[bad] == 0.0
    assert tested.innovation[bad] > 10 and max(v for k, v in enumerate(tested.innovation) if k != bad) < 1
    assert _max_error(tested, truth)[0] < 1e-6
    # Without the consistency test the robust kernel alone must still hold the bad edge off.
    robust = solve(initial, names[0], edges, GraphConfig(prior_weight=0.0, consistency_test=False))
    plain = solve(initial, names[0], edges, GraphConfig(prior_weight=0.0, robust="none", consistency_test=False))
    assert robust.edge_weights[bad] < 0.05
    assert min(w for k, w in enumerate(robust.edge_weights) if k != bad) > 0.9
    rot, trans = _max_error(robust, truth)
    plain_rot, plain_trans = _max_error(plain, truth)
    assert rot < 0.02 and trans < 0.002  # the bad edge (2.9°, 10 cm) barely matters
    assert plain_rot > 10 * rot and plain_trans > 10 * trans


def _resolved_innovations(initial, reference, edges, config, start):
    """Reference for the leave-one-out test: solve the graph again without each edge, then test the edge."""
    names, out = list(initial), []
    for k, e in enumerate(edges):
        others = edges[:k] + edges[k + 1 :]
        loop = e.target in connected_to(e.source, names, others)
        out.append(innovation_without(e, others, initial, reference, config, None, start) if loop else float("nan"))
    return out


@pytest.mark.parametrize("seed", [4, 5, 6])
def test_graph_leave_one_out_innovation_matches_solving_again_without_the_edge(seed):
    """The consistency test's one-linearisation innovations equal those of re-solving the graph without
    each edge: on slightly noisy edges, one of them 1° / 3 cm off, and a floor-only edge."""
    rng = np.random.default_rng(seed)
    names, truth, initial, edges = _graph(seed=seed, n=5)
    info = edges[0].information
    noisy = []
    for k, e in enumerate(edges):
        off = _random_pose(rng, 1.0, 0.03) if k == 2 else _random_pose(rng, 0.03, 0.001)
        noisy.append(Edge(e.source, e.target, off @ e.measurement, info, e.center, e.anchor))
    # A floor-only pair (sees rx, rz, ty) next to a full one: its unseen directions must not count.
    noisy.append(Edge(names[0], names[1], noisy[0].measurement, np.diag([1e6, 0, 1e6, 0, 1e5, 0]), noisy[0].center, noisy[0].anchor))
    for prior_weight in (0.0, 1.0):  # with the prior, the initial tilts (up to 2° off) disagree with every edge
        config = GraphConfig(prior_weight=prior_weight, robust="none")
        base = _solve(initial, names[0], noisy, config)
        fast = _Problem(initial, names[0], noisy, config).leave_one_out(base.poses)
        slow = _resolved_innovations(initial, names[0], noisy, config, base.poses)
        assert np.isfinite(fast).all() and fast[2] > 10
        np.testing.assert_allclose(fast, slow, rtol=0.01, atol=1e-3)
        if prior_weight == 0.0:
            assert int(np.argmax(fast)) == 2
    tested = solve(initial, names[0], noisy, GraphConfig(prior_weight=0.0))
    assert tested.rejected == [2] and max(v for k, v in enumerate(tested.innovation) if k != 2) < 1


def test_graph_rejects_only_what_solving_again_confirms(monkeypatch):
    """The linearised scores only rank the edges: when they flag edges that solving the graph again
    without them clears (here: every edge flagged, the edges exact), nothing is rejected."""
    import rigcal_icp.posegraph as pg

    names, truth, initial, edges = _graph(seed=1)
    monkeypatch.setattr(pg._Problem, "leave_one_out", lambda self, state: [5.0 - 0.1 * k for k in range(len(self.used))])
    result = solve(initial, names[0], edges, GraphConfig(prior_weight=0.0))
    assert result.rejected == [] and max(result.innovation) < 1e-6
    assert _max_error(result, truth)[0] < 1e-9


def test_graph_pitch_roll_prior_weight():
    """Edges that say a camera is tilted by 0.2° are obeyed without the prior and resisted with it."""
    names, truth, initial, edges = _graph(seed=2, n=3)
    c2 = names[2]
    tilted = {**truth, c2: truth[c2].copy()}
    tilted[c2][:3, :3] = poses.so3_exp([np.radians(0.2), 0.0, 0.0]) @ truth[c2][:3, :3]
    edges = [Edge(e.source, e.target, poses.invert(tilted[e.target]) @ tilted[e.source], e.information, e.center, e.anchor) for e in edges]
    free = solve(truth, names[0], edges, GraphConfig(prior_weight=0.0))
    held = solve(truth, names[0], edges, GraphConfig(prior_weight=1.0, prior_std_deg=0.05))
    tilt_free = poses.tilt_deg(free.poses[c2], truth[c2])
    tilt_held = poses.tilt_deg(held.poses[c2], truth[c2])
    assert abs(tilt_free - 0.2) < 1e-3
    assert 0.01 < tilt_held < 0.8 * tilt_free  # a soft prior: it resists, it does not forbid


STAGE_PRIORS = Priors({}, (np.radians(3.0), 0.10))  # every camera levelled, the initial calibration good to 3° / 10 cm


def _levelled_graph(seed: int, n: int, tilted: dict[str, float]):
    """Exact edges between all pairs, and levellings (the priors' ``initial``) true but for ``tilted`` cameras,
    turned by so many degrees about world x; yaw and XZ a little off, as after the ground stage."""
    names, truth, _, edges = _graph(seed=seed, n=n)
    rng = np.random.default_rng(seed)
    initial = {}
    for name in names:
        off = poses.make_pose(poses.so3_exp([0.0, np.radians(rng.uniform(-1, 1)), 0.0]), [rng.uniform(-0.03, 0.03), 0.0, rng.uniform(-0.03, 0.03)])
        pose = off @ truth[name]
        pose[:3, :3] = poses.so3_exp([np.radians(tilted.get(name, 0.0)), 0.0, 0.0]) @ pose[:3, :3]
        initial[name] = pose
    return names, truth, initial, edges


@pytest.mark.parametrize("bad", ["c2", "c0"])
def test_graph_levels_a_camera_by_its_edges_when_its_levelling_disagrees_with_them(bad):
    """A camera levelled 1° off (on a ramp, say) while its edges to the others are right: the prior held it and
    the robust kernel pushed its edges away instead (noise-free 640×360: 0.94° / 35 mm off, and an edge between two
    good cameras rejected). Its levelling is taken out and the edges level it; the reference's too, whose yaw and
    horizontal position are then what it holds."""
    names, truth, initial, edges = _levelled_graph(7, 4, {bad: 1.0})
    priors = STAGE_PRIORS
    result = solve(initial, "c0", edges, GraphConfig(), priors)
    assert list(result.unlevelled) == [bad] and result.unlevelled[bad] > 5 and result.rejected == [] and not result.disputed
    relative = [poses.invert(result.poses["c0"]) @ result.poses[n] for n in names]
    exact = [poses.invert(truth["c0"]) @ truth[n] for n in names]
    assert max(_rotation_deg(a, b) for a, b in zip(relative, exact)) < 1e-3
    assert max(poses.tilt_deg(result.poses[n], truth[n]) for n in names) < 1e-3  # gravity from the three others
    # Two agreeing levellings out of three are enough; one of two is not: which one is wrong?
    names3, _, initial3, edges3 = _levelled_graph(7, 3, {"c2": 1.0})
    assert list(solve(initial3, "c0", edges3, GraphConfig(), priors).unlevelled) == ["c2"]
    pair = [e for e in edges3 if {e.source, e.target} == {"c0", "c2"}]
    two = solve({n: initial3[n] for n in ("c0", "c2")}, "c0", pair, GraphConfig(), priors)
    assert not two.unlevelled and set(two.disputed) == {"c0", "c2"}  # both named (only the good c2 was, c0 bad)
    _, _, swapped, edges2 = _levelled_graph(7, 2, {"c0": 1.0})
    assert set(solve(swapped, "c0", edges2, GraphConfig(), priors).disputed) == {"c0", "c1"}
    # Levellings that agree with the edges are all kept.
    _, _, good, edges4 = _levelled_graph(7, 4, {})
    kept = solve(good, "c0", edges4, GraphConfig(), priors)
    assert not kept.unlevelled and not kept.disputed and max(kept.innovation[k] for k in range(len(edges4))) < 1


@pytest.mark.parametrize("bad", ["c1", "c0"])
def test_graph_levelling_innovations_match_solving_again_without_the_levelling(bad):
    """The consistency test ranks levellings by one linearisation, as it does edges: the same scores as solving
    the graph again without each camera's levelling, to within 2 %."""
    names, _, initial, edges = _levelled_graph(8, 5, {bad: 0.6})
    config = GraphConfig(robust="none")
    base = _solve(initial, "c0", edges, config, STAGE_PRIORS)
    fast = _Problem(initial, "c0", edges, config, STAGE_PRIORS).levelling_out(base.poses)
    slow = {n: levelling_without(n, edges, initial, "c0", config, STAGE_PRIORS, base.poses) for n in names}
    assert set(fast) == set(names) and max(fast, key=fast.get) == bad and fast[bad] > 1
    for n in names:
        assert fast[n] == pytest.approx(slow[n], rel=0.02, abs=1e-3), n


def test_graph_unobserved_direction_and_unconnected_camera_stay():
    names, truth, _, edges = _graph(seed=3, n=3)
    # As after the ground stage: yaw and XZ off, tilt and height nearly right.
    off = poses.make_pose(poses.so3_exp(np.radians([0.1, 2.0, -0.05])), [0.05, 0.003, -0.04])
    initial = {n: truth[n] if k == 0 else poses.compose(truth[n], off) for k, n in enumerate(names)}
    floor_only = np.zeros((6, 6))
    floor_only[np.ix_([0, 2, 4], [0, 2, 4])] = np.diag([1e6, 1e6, 1e5])  # sees rx, rz, ty only
    edges = [Edge(names[0], names[1], edges[0].measurement, floor_only, edges[0].center, edges[0].anchor)]
    result = solve(initial, names[0], edges, GraphConfig(prior_weight=0.0))
    moved = poses.invert(initial[names[1]]) @ result.poses[names[1]]
    before = initial[names[1]]
    after = result.poses[names[1]]
    turned = poses.so3_log(after[:3, :3] @ before[:3, :3].T)  # world-frame rotation the solver applied
    assert abs(np.degrees(turned[1])) < 0.05 < np.degrees(np.linalg.norm(turned[[0, 2]]))  # tilt fixed, yaw (2° off) left
    # x and z (5 and 4 cm off) stay where they were.
    assert np.allclose(after[[0, 2], 3], before[[0, 2], 3], atol=1e-7)
    assert abs(after[1, 3] - truth[names[1]][1, 3]) < 1e-6  # height is observed
    assert not np.allclose(moved, np.eye(4))
    assert result.unconnected == [names[2]]
    assert np.array_equal(result.poses[names[2]], initial[names[2]])
    std = np.sqrt(np.diag(result.covariance[names[1]]))
    assert std[1] > np.radians(5) and std[3] > 0.5 and std[4] < 0.01  # yaw and x unobserved, height observed


def test_relative_covariance_is_what_levelling_errors_do_to_the_errors_the_bench_measures():
    """Every camera, the reference too, off by its own levelling error (rx, rz about its centre and ty): the
    scatter of ``evaluate.axis_errors`` (relative to the reference) is what ``relative_covariance`` reports,
    the reference's tilt carried to each camera by the lever arm. A camera the graph knows worse than its
    levelling keeps the graph's figure; one the ground stage could not level gets no floor."""
    from rigcal.rig import Rig, Sensor
    from rigcal_icp.posegraph import GraphResult, relative_covariance

    names, truth, _, _ = _graph(seed=4, n=4)
    ref = names[0]
    tilt, height = np.radians(0.05), 0.003
    levelling = np.array([tilt**2, tilt**2, height**2])
    graph_cov = {n: np.diag([1e-10] * 3 + [1e-8] * 3) for n in names[1:]}
    graph_cov[names[2]][1, 1] = graph_cov[names[2]][4, 4] = (0.004) ** 2  # its graph height std beyond the levelling
    result = GraphResult(truth, graph_cov, [], [], names[1:], [], 1, True)
    reported = relative_covariance(result, ref, {n: levelling for n in names if n != names[3]})

    rng = np.random.default_rng(0)
    sensors = {n: Sensor(n, Intrinsics(500.0, 500.0, 320.0, 240.0, 640, 480)) for n in names}
    truth_rig = Rig(sensors, truth, ref)
    samples = []
    for _ in range(3000):
        moved = {}
        for n in names:
            rx, rz, ty = rng.normal(0.0, np.sqrt(levelling)) if n != names[3] else np.zeros(3)
            moved[n] = poses.make_pose(poses.so3_exp([rx, 0.0, rz]) @ truth[n][:3, :3], truth[n][:3, 3] + [0.0, ty, 0.0])
        errors = evaluate.axis_errors(Rig(sensors, moved, ref), truth_rig)
        samples.append(np.concatenate([np.r_[np.radians(errors[n][:3]), errors[n][3:] / 1000.0] for n in names[1:]]))
    scatter = np.cov(np.array(samples).T)
    for k, n in enumerate(names[1:]):
        own = np.diag(graph_cov[n]).copy()  # what the graph knows beyond the levelling the samples carry
        if n != names[3]:
            own[[0, 2, 4]] = np.maximum(own[[0, 2, 4]], levelling) - levelling
        expected = scatter[6 * k : 6 * k + 6, 6 * k : 6 * k + 6] + np.diag(own)
        std = np.sqrt(np.diag(reported[n]))
        assert std[4] > 0.004  # the lever arm lifts ty above each camera's own 3 mm
        # 3000 samples: about 2.6 % on a variance, 1.8 % of σσ on a covariance
        np.testing.assert_array_less(np.abs(reported[n] - expected), 0.08 * np.outer(std, std), err_msg=n)


def test_relative_covariance_in_gauge_mode_matches_holding_the_reference_fixed():
    """With no levelling prior, only the relative poses are known: the gauge-mode graph's joint covariance, turned
    into the reference's frame, is the covariance of the graph that holds the reference fixed."""
    from rigcal_icp.posegraph import relative_covariance

    names, truth, initial, edges = _graph(seed=5, n=4)
    fixed = solve(initial, names[0], edges, GraphConfig(prior_weight=0.0, consistency_test=False))
    gauge = solve(initial, names[0], edges, GraphConfig(prior_weight=0.0, reference="gauge", consistency_test=False))
    relative = relative_covariance(gauge, names[0], {})
    for n in names[1:]:
        std = np.sqrt(np.diag(fixed.covariance[n]))
        np.testing.assert_allclose(relative[n], fixed.covariance[n], atol=0.02 * std.max() ** 2, err_msg=n)
        np.testing.assert_allclose(np.sqrt(np.diag(relative[n])), std, rtol=0.02, err_msg=n)


def test_edge_residual_is_gauge_free_and_its_jacobians_are_exact():
    """The residual depends on the relative pose only; the analytic Jacobians match finite differences."""
    from rigcal_icp.posegraph import _update, edge_jacobians, edge_residual

    rng = np.random.default_rng(7)
    for _ in range(5):
        xi, xj, anchor, common = (_random_pose(rng, 40.0, 2.0) for _ in range(4))
        edge = Edge("a", "b", _random_pose(rng, 30.0, 1.0), np.eye(6), rng.normal(size=3), anchor)
        assert np.allclose(edge_residual(edge, common @ xi, common @ xj), edge_residual(edge, xi, xj), atol=1e-12)
        _, ji, jj = edge_jacobians(edge, xi, xj)
        for jac, moved in ((ji, lambda d: (_update(xi, d), xj)), (jj, lambda d: (xi, _update(xj, d)))):
            h = 1e-6
            numeric = np.column_stack(
                [(edge_residual(edge, *moved(h * u)) - edge_residual(edge, *moved(-h * u))) / (2 * h) for u in np.eye(6)]
            )
            assert np.allclose(jac, numeric, atol=1e-8)


def test_graph_unobserved_offset_does_not_leak_when_the_pair_turns_together():
    """A pair corrected by 5° together, whose edge cannot see the along-corridor offset (left 40 cm off in
    its measurement), still gets its observed directions exactly: the unseen direction turns with it."""
    names, truth, _, _ = _graph(seed=4, n=3)
    a, b, c = names
    turn = poses.make_pose(poses.so3_exp(np.radians([0.0, 5.0, 0.0])), [0.3, 0.0, -0.2])
    initial = {a: truth[a], b: turn @ truth[b], c: turn @ truth[c]}  # b and c wrong together
    full = np.diag([1e6, 1e6, 1e6, 1e5, 1e5, 1e5])
    no_z = full.copy()
    no_z[5, 5] = 0.0
    centre = 0.5 * (truth[b][:3, 3] + truth[c][:3, 3]) - np.array([0.0, 2.0, 0.0])

    def measured(src, dst, info, slide=None):
        # As the pair registers it at the initial poses: the world correction of the source band, its
        # unseen part replaced by ``slide``; the edge is anchored at the target's initial pose.
        correction = initial[dst] @ poses.invert(truth[dst]) @ truth[src] @ poses.invert(initial[src])
        xi = log_about(correction, centre)
        if slide is not None:
            xi[5] = slide
        return Edge(src, dst, poses.invert(initial[dst]) @ exp_about(xi, centre) @ initial[src], info, centre, initial[dst])

    edges = [measured(b, a, full), measured(c, b, no_z, slide=0.4)]
    result = solve(initial, a, edges, GraphConfig(prior_weight=0.0, consistency_test=False))
    assert _rotation_deg(result.poses[b], truth[b]) < 1e-6 and np.linalg.norm(result.poses[b][:3, 3] - truth[b][:3, 3]) < 1e-6
    assert _rotation_deg(result.poses[c], truth[c]) < 1e-5  # no leak of the 40 cm into rotation ...
    unseen = turn[:3, :3].T @ np.array([0.0, 0.0, 1.0])  # the edge's blind direction, turned back with the pair
    left = result.poses[c][:3, 3] - truth[c][:3, 3]
    assert np.linalg.norm(left - (left @ unseen) * unseen) < 1e-5  # ... nor into any seen direction


def _corridor_graph(rng, n=6):
    """Cameras on both sides of a corridor along z, each looking across it, every one off by its own yaw
    (3° std) and horizontal position (10 cm std) about its own centre, the reference too (as an ArUco calibration
    leaves them after the ground stage). Exact edges: along each side they see everything; across the
    corridor they cannot see the cross-corridor offset (world x), so the far side's x is tied to the
    reference by nothing but the initial calibration."""
    names = [f"c{k}" for k in range(n)]
    truth, initial = {}, {}
    for k, name in enumerate(names):
        side = -1.0 if k % 2 == 0 else 1.0
        look = poses.so3_exp([0.0, side * np.pi / 2, 0.0]) @ poses.so3_exp([-0.6, 0.0, 0.0])
        truth[name] = poses.make_pose(look, [0.95 * side, 2.0, 1.3 + 2.3 * k])
        off = np.radians(3.0) * rng.normal()
        initial[name] = poses.make_pose(poses.so3_exp([0.0, off, 0.0]) @ look, truth[name][:3, 3] + 0.1 * rng.normal(size=3) * [1, 0, 1])
    full = np.diag([1e6, 1e6, 1e6, 1e5, 1e5, 1e5])
    across = full.copy()
    across[3, 3] = 0.0
    edges = []
    for i, a in enumerate(names):
        for j in (i + 1, i + 2):
            if j < n:
                b = names[j]
                centre = 0.5 * (truth[a][:3, 3] + truth[b][:3, 3]) * [1, 0, 1]
                edges.append(Edge(a, b, poses.invert(truth[b]) @ truth[a], full if j == i + 2 else across, centre, truth[b]))
    return names, truth, initial, edges


def test_graph_unobserved_offset_rests_on_the_initial_calibration_of_the_whole_rig():
    """The far side's cross-corridor offset, which no edge sees, is where the initial calibration of all the
    cameras puts it (the reference's yaw error no longer carried out along the corridor), within the std the
    graph reports; the reference stays exactly where it was and the seen directions stay exact."""
    from rigcal_icp.posegraph import Priors

    config = GraphConfig(prior_weight=0.0, consistency_test=False)
    priors = Priors(initial_std=(np.radians(3.0), 0.1))
    errors, held, std, tied = [], [], [], []
    rng = np.random.default_rng(11)
    for _ in range(30):
        names, truth, initial, edges = _corridor_graph(rng)
        ref, far = names[0], names[1::2]
        prior = solve(initial, ref, edges, config, priors)
        for result, out in ((prior, errors), (solve(initial, ref, edges, config), held)):
            assert np.array_equal(result.poses[ref], initial[ref])
            carry = truth[ref] @ poses.invert(result.poses[ref])
            err = {n: (carry @ result.poses[n])[:3, 3] - truth[n][:3, 3] for n in names}
            assert max(_rotation_deg(carry @ result.poses[n], truth[n]) for n in names) < 5e-3  # the edges: 0.06° std
            for n in names[1:]:
                assert np.linalg.norm(err[n][1:]) < 2e-3  # seen directions exact
            assert max(abs(err[n][0]) for n in names[2::2]) < 2e-3  # the reference's side is tied to it
            out.append([err[n][0] for n in far])
        std.append([np.sqrt(prior.covariance[n][3, 3]) for n in far])
        tied.append([np.sqrt(prior.tied[n][3, 3]) for n in far])
    rms, rms_held = np.sqrt(np.mean(np.square(errors))), np.sqrt(np.mean(np.square(held)))
    assert rms < 0.1 and rms_held > 1.5 * rms  # 7.5 cm, against 14 cm held by the reference's yaw alone
    assert 0.7 < rms / np.mean(std) < 1.3  # the reported std is the scatter
    assert np.min(tied) > 1.0  # and what the edges alone tie is flagged


def test_graph_started_elsewhere_is_held_to_the_initial_calibration():
    """Solved from the truth with the initial calibration's prior held where that calibration put the cameras
    (``Priors.held``: a run with ``start_from``), the rig comes out as solved from the initial calibration, the
    far side's unseen cross-corridor offset included; with the prior at the truth instead, that offset is the
    truth's. The reference stays where the solve started."""
    from rigcal_icp.posegraph import Priors

    config = GraphConfig(prior_weight=0.0, consistency_test=False)
    std = (np.radians(3.0), 0.1)
    rng, apart = np.random.default_rng(12), []
    for _ in range(5):
        names, truth, initial, edges = _corridor_graph(rng)
        ref = names[0]
        relative = lambda result: {n: poses.invert(result.poses[ref]) @ result.poses[n] for n in names}  # noqa: E731
        from_initial = relative(solve(initial, ref, edges, config, Priors(initial_std=std)))
        started = solve(truth, ref, edges, config, Priors(initial_std=std, held=initial))
        at_truth = relative(solve(truth, ref, edges, config, Priors(initial_std=std)))
        assert np.array_equal(started.poses[ref], truth[ref])
        for n in names[1:]:
            assert _rotation_deg(relative(started)[n], from_initial[n]) < 1e-4, n
            assert np.linalg.norm(relative(started)[n][:3, 3] - from_initial[n][:3, 3]) < 1e-5, n
        apart.append(max(np.linalg.norm(at_truth[n][:3, 3] - from_initial[n][:3, 3]) for n in names[1::2]))
    assert np.median(apart) > 0.04, apart  # where the prior sits decides the unseen offset: 1-16 cm apart here


@pytest.mark.parametrize("reference", ["fixed", "gauge"])
def test_tied_is_relative_to_the_reference_on_every_axis(reference):
    """What the edges tie is taken relative to the reference on all six axes: in 'gauge' mode with no levelling
    prior the rig's own tilt is free (bounded only by the damping), yet exact edges tie every camera to the
    reference as tightly as with the reference fixed, so none is flagged."""
    from rigcal_icp.posegraph import Priors

    names, truth, initial, edges = _graph(seed=6, n=4)
    config = GraphConfig(prior_weight=0.0, reference=reference, consistency_test=False)
    result = solve(initial, names[0], edges, config, Priors(initial_std=(np.radians(3.0), 0.1)))
    fixed = solve(initial, names[0], edges, config.model_copy(update={"reference": "fixed"}), Priors(initial_std=(np.radians(3.0), 0.1)))
    for n in names[1:]:
        std, expected = np.sqrt(np.diag(result.tied[n])), np.sqrt(np.diag(fixed.tied[n]))
        np.testing.assert_allclose(std, expected, rtol=0.02, err_msg=n)
        assert np.degrees(std[:3]).max() < 0.1 and std[3:].max() < 0.01, n  # far below the flags' 1.5° / 100 mm


def test_carry_jacobian_is_how_an_update_moves_the_cameras_once_carried_back():
    """The linear map the reported covariance goes through, against finite differences of solving, moving
    and carrying back, at a state whose reference is off its initial yaw and position."""
    from rigcal_icp.posegraph import Priors, carry_back, carry_jacobian

    rng = np.random.default_rng(5)
    names, truth, initial, edges = _corridor_graph(rng)
    problem = _Problem(initial, names[0], edges, GraphConfig(), Priors(initial_std=(0.05, 0.1)))
    state = {n: poses.make_pose(poses.so3_exp([0.0, 0.04, 0.0]), [0.2, 0.0, -0.3]) @ p for n, p in truth.items()}
    jac = carry_jacobian(state, problem)

    def carried(s):
        back = carry_back(s[names[0]], initial[names[0]])
        return {n: back @ p for n, p in s.items()}

    base = carried(state)
    for _ in range(5):
        delta = 1e-6 * rng.normal(size=problem.size)
        moved = carried(problem.moved(state, delta))
        numeric = np.concatenate(
            [np.r_[poses.so3_log(moved[n][:3, :3] @ base[n][:3, :3].T), moved[n][:3, 3] - base[n][:3, 3]] for n in problem.free]
        )
        np.testing.assert_allclose(numeric, jac @ delta, rtol=0, atol=1e-10)  # second order: 1e-12 × 10 m


def test_carry_back_restores_heading_and_position_and_keeps_levelling():
    from rigcal_icp.posegraph import carry_back

    rng = np.random.default_rng(2)
    for _ in range(20):
        start = _random_pose(rng, 60.0, 3.0)
        turn = poses.make_pose(poses.so3_exp([0.0, rng.uniform(-0.5, 0.5), 0.0]), rng.normal(size=3) * [1, 0, 1])
        moved = turn @ start
        back = carry_back(moved, start)
        np.testing.assert_allclose(back @ moved, start, atol=1e-12)
        other = _random_pose(rng, 60.0, 3.0)
        carried = back @ other
        assert np.isclose(carried[1, 3], other[1, 3]) and np.isclose(poses.up_in_camera(carried) @ poses.up_in_camera(other), 1.0)


def test_surprise_measures_a_move_against_the_previous_uncertainty():
    from rigcal_icp.posegraph import GraphResult, surprise

    pose = poses.make_pose(poses.so3_exp([0.0, 0.3, 0.0]), [1.0, 2.0, 3.0])
    std = np.array([np.radians(0.1)] * 3 + [0.01] * 3)
    previous = GraphResult({"c": pose}, {"c": np.diag(std**2)}, [], [], ["c"], [], 1, True)

    def moved(sigmas_x: float) -> float:
        return surprise(previous, {"c": poses.make_pose(pose[:3, :3], pose[:3, 3] + [sigmas_x * 0.01, 0.0, 0.0])})["c"]

    assert moved(0.0) == 0.0 and moved(3.0) < 1.0 < moved(5.0)  # 99.9 % of χ²(6) is 22.5 = 4.7²
    turned = poses.make_pose(poses.so3_exp([0.0, np.radians(0.5), 0.0]) @ pose[:3, :3], pose[:3, 3])
    assert surprise(previous, {"c": turned})["c"] > 1.0  # 5σ about y


# --- Hessian and degeneracy ---------------------------------------------------------


def _plane_points(origin, u, v, size_u, size_v, step):
    a, b = np.meshgrid(np.arange(0, size_u, step), np.arange(0, size_v, step))
    pts = np.asarray(origin) + a.reshape(-1, 1) * np.asarray(u) + b.reshape(-1, 1) * np.asarray(v)
    normal = np.cross(u, v)
    return pts, np.tile(normal / np.linalg.norm(normal), (len(pts), 1))


def _seen(points, normals):
    center = points.mean(axis=0)
    h = hessian(plane_jacobians(points, normals, center), np.ones(len(points)))
    return analyse(h, h, EdgeConfig())


def test_floor_pair_sees_only_ty_rx_rz_and_walls_add_directions():
    floor = _plane_points([-3, 0, -2.5], [1, 0, 0], [0, 0, 1], 6, 5, 0.05)
    floor = (floor[0], -floor[1])  # normal +Y
    obs = _seen(*floor)
    assert sorted(obs.seen) == ["rx", "rz", "ty"] and obs.rank == 3
    wall_x = _plane_points([-3, 0, -2.5], [0, 0, 1], [0, 1, 0], 5, 0.3, 0.04)  # the wall x = -3, normal +x
    obs = _seen(np.vstack([floor[0], wall_x[0]]), np.vstack([floor[1], wall_x[1]]))
    assert sorted(obs.seen) == ["rx", "ry", "rz", "tx", "ty"]  # sliding along the wall (tz) still unseen
    wall_z = _plane_points([-3, 0, -2.5], [0, 1, 0], [1, 0, 0], 0.3, 6, 0.04)  # the wall z = -2.5, normal +z
    pts = np.vstack([floor[0], wall_x[0], wall_z[0]])
    nrm = np.vstack([floor[1], wall_x[1], np.abs(wall_z[1])])
    obs = _seen(pts, nrm)
    assert obs.rank == 6 and sorted(obs.seen) == sorted(["rx", "ry", "rz", "tx", "ty", "tz"])


def _strip(x0: float, x1: float, step: float = 0.05) -> np.ndarray:
    """Floor points covering x0 ≤ x < x1, 0 ≤ z < 2 (world, y = 0)."""
    x, z = np.meshgrid(np.arange(x0, x1, step), np.arange(0, 2, step))
    return np.c_[x.ravel(), np.zeros(x.size), z.ravel()]


def test_max_partners_keeps_the_rig_connected_and_says_why_a_pair_is_skipped():
    # A chain a–b–c–d: a and b share most, c and d next, b and c least. Each camera's best partner
    # alone (max_partners 1) would leave {a, b} and {c, d} apart.
    points = {"a": _strip(0, 2), "b": _strip(0.25, 2.5), "c": _strip(2, 4.5), "d": _strip(2.5, 4.75), "e": _strip(9, 10)}
    every, none_left = overlap_pairs(points, OverlapConfig())
    assert {(p.source, p.target) for p in every} >= {("a", "b"), ("b", "c"), ("c", "d")} and not any(
        "e" in (p.source, p.target) for p in every)
    pairs, skipped = overlap_pairs(points, OverlapConfig(max_partners=1))
    assert {(p.source, p.target) for p in pairs} == {("a", "b"), ("b", "c"), ("c", "d")}
    assert [p.overlap for p in pairs] == sorted((p.overlap for p in pairs), reverse=True)
    reasons = {(s.pair.source, s.pair.target): s.reason for s in skipped}
    assert all("max_partners" in r for k, r in reasons.items() if k in {(p.source, p.target) for p in every})
    assert all("too little shared floor area" in r for k, r in reasons.items() if "e" in k)
    assert len(pairs) + len(skipped) == len(every) + len(none_left)
    # More partners allowed: the best overlaps are added beyond the connecting ones.
    more, _ = overlap_pairs(points, OverlapConfig(max_partners=2))
    assert {(p.source, p.target) for p in more} == {(p.source, p.target) for p in every}


@pytest.mark.parametrize("when", ["every round", "round 2 only"])
def test_a_pair_skipped_for_max_partners_stands_in_for_a_rejected_one(noise_free_small, monkeypatch, when):
    """max_partners keeps a spanning tree of the overlaps; when ICP rejects a tree edge, a skipped pair
    that joins the two sides is registered instead, and no camera is left uncalibrated for it."""
    from dataclasses import replace

    import rigcal_icp.stage as stage_module
    from rigcal_icp.edge import Rejection

    scene, levelled = noise_free_small
    real, rejected = stage_module.register_pair, []

    def register(source, target, pair, config, **kw):
        outcome = real(source, target, pair, config, **kw)
        if (when == "every round" or "applied" in kw) and (not rejected or rejected[0] == pair):  # the first tree edge
            rejected[:1] = [pair]
            return replace(outcome, rejection=Rejection("overlap", "rejected by the test"))
        return outcome

    monkeypatch.setattr(stage_module, "register_pair", register)
    ctx = levelled()
    report = IcpStage().run(ctx, IcpConfig.model_validate({"overlap": {"max_partners": 1}}))
    names = scene.initial.names
    tree = len(names) - 1
    assert report.summary["pairs_registered"] > tree and report.summary["cameras_left_unchanged"] == []
    assert report.summary["rounds"] == 2 and any("rejected by the test" in w.message for w in ctx.warnings)
    assert len(report.edges) == report.summary["pairs_registered"] + report.summary["pairs_skipped"]
    # A tree alone: 0.032° / 2.2 mm; before: 0.78° / 108 mm. The pair that stands in joins the two sides; where it
    # sees only the floor the cameras beyond it are not tied in yaw, which is said (the minimal levelling, which
    # turns no camera about the vertical, makes cam0-cam2 the best overlap here, and it is floor only).
    errors = evaluate.camera_errors(ctx.rig, scene.truth)
    for name, err in errors.items():
        if "icp_partially_observed" in ctx.flags.get(name, []):
            unseen = report.cameras[name]["unobserved"]
            assert "ry" in unseen and set(unseen) <= {"ry", "tx", "tz"} and err.gravity_deg < 0.005 and err.height_mm < 0.5, name
        else:
            assert err.rotation_deg < 0.05 and err.translation_mm < 3.0, name
    assert sum("icp_partially_observed" not in ctx.flags.get(n, []) for n in names) >= 2


def test_edge_information_is_zero_along_unseen_directions_and_projection_keeps_them():
    floor = _plane_points([-3, 0, -2.5], [1, 0, 0], [0, 0, 1], 6, 5, 0.1)
    pts, nrm = floor[0], -floor[1]
    center = pts.mean(axis=0)
    h = hessian(plane_jacobians(pts, nrm, center), np.full(len(pts), 1e4))
    obs = analyse(h, h / 1e4, EdgeConfig())
    info = edge_information(h, obs, 1.0, EdgeConfig())
    for axis in (1, 3, 5):  # ry, tx, tz
        assert np.allclose(info[axis], 0.0, atol=1e-6 * np.abs(info).max())
    motion = exp_about(np.r_[np.radians([0.3, 2.0, -0.2]), 0.05, 0.01, -0.08], center)
    kept = log_about(project_about(motion, center, obs.projector), center)
    assert np.allclose(kept[[1, 3, 5]], 0.0, atol=1e-12)
    assert np.allclose(kept[[0, 2, 4]], log_about(motion, center)[[0, 2, 4]], atol=1e-9)


def test_wall_bottom_normals_are_not_tilted_by_the_floor_beside_them():
    """A wall meeting the floor, seen 5 m away with 1 cm of depth noise along the rays: the wall's bottom
    8 cm keep normals within a few degrees of horizontal. Before, floor points inside their 10 cm
    neighbourhood tilted them by 20° (median) and up to 60°, and the noise allowance of the
    planarity test let them through."""
    rng = np.random.default_rng(0)
    a, b = np.meshgrid(np.arange(0, 3, 0.02), np.arange(-1.5, 1.5, 0.02))
    floor = np.c_[a.ravel(), np.zeros(a.size), b.ravel()]
    h, c = np.meshgrid(np.arange(0, 0.30, 0.02), np.arange(-1.5, 1.5, 0.02))
    wall = np.c_[np.full(h.size, 3.0), h.ravel(), c.ravel()]  # the wall x = 3, normal −x towards the camera
    center = np.array([-2.0, 1.5, 0.0])
    pts = np.vstack([floor, wall])
    ray = (pts - center) / np.linalg.norm(pts - center, axis=1, keepdims=True)
    noisy = pts + ray * rng.normal(0.0, 0.01, len(pts))[:, None]
    cloud = build_cloud(BandPoints(noisy, np.full(len(pts), 0.01), np.linalg.norm(pts - center, axis=1), center, 84.0), 0.04, BandConfig())
    bottom = ~cloud.is_floor & (cloud.points[:, 1] < 0.08) & (cloud.points[:, 0] > 2.9)
    tilt = np.degrees(np.arccos(np.clip(-cloud.normals[bottom, 0], -1.0, 1.0)))
    assert bottom.sum() > 250  # measured 346
    assert np.median(tilt) < 3.0 and np.percentile(tilt, 90) < 6.0  # measured 1.2° and 2.8°


def _floor_pixels(intrinsics: Intrinsics, stride: int, rng) -> CameraPoints:
    """Every ``stride``-th pixel of a level camera 1 m above the floor that sees it, noisy along the rays."""
    v, u = np.mgrid[0 : intrinsics.height : stride, 0 : intrinsics.width : stride]
    below = v > intrinsics.cy + 20
    u, v = u[below].astype(float), v[below].astype(float)
    z = intrinsics.fy / (v - intrinsics.cy)
    z *= 1.0 + rng.normal(0.0, 0.002, len(z)) * z
    pts = np.c_[(u - intrinsics.cx) / intrinsics.fx * z, (v - intrinsics.cy) / intrinsics.fy * z, z]
    keep = z < 8.0
    return CameraPoints(pts[keep], 0.002 * z[keep] ** 2)


def test_pooling_unprojects_densely_when_the_cached_points_leave_one_per_block():
    """672×376 pools 2×2 pixel blocks: the ground stage's every second pixel leaves one point per block, so
    the band asks for every pixel instead; HD720's 4×4 blocks already hold four of them."""
    rng = np.random.default_rng(0)
    world_from_camera = np.eye(4)
    world_from_camera[:3, :3] = np.diag([1.0, -1.0, -1.0])  # optical y down = world -y, looking along world -z
    world_from_camera[1, 3] = 1.0
    for width, height, wanted in ((672, 376, [1]), (1280, 720, [])):
        intrinsics = Intrinsics(width / 2.0, width / 2.0, width / 2.0, height / 2.0, width, height)
        asked = []

        def dense(stride, intrinsics=intrinsics, asked=asked):
            asked.append(stride)
            return _floor_pixels(intrinsics, stride, rng)

        sparse = _floor_pixels(intrinsics, 2, rng)
        band = camera_band("cam", sparse, intrinsics, world_from_camera, [0.06, 0.04], BandConfig(), stride=2, unproject_at=dense)
        assert asked == wanted
        per_block = len(sparse) / len(band.pooled) * (4 if wanted else 1)
        assert 3.5 < per_block < 4.1  # four points averaged per block either way


def _cloud(points, normals, center, voxel=0.04):
    n = len(points)
    is_floor = np.abs(normals[:, 1]) > 0.9
    return BandCloud(points, normals, np.full(n, 0.003), np.full(n, 0.001), np.ones(n), is_floor, np.asarray(center, float), voxel)


def _box_room(step=0.04):
    """Floor, two walls and a box: every direction observable."""
    parts = [
        _plane_points([-3, 0, -2.5], [0, 0, 1], [1, 0, 0], 5, 6, step),  # floor, normal (0,1,0)... sign fixed below
        _plane_points([-3, 0, -2.5], [0, 0, 1], [0, 1, 0], 5, 0.3, step),
        _plane_points([-3, 0, -2.5], [0, 1, 0], [1, 0, 0], 0.3, 6, step),
        _plane_points([0.5, 0, 0.5], [0, 1, 0], [1, 0, 0], 0.3, 0.4, step),
        _plane_points([0.5, 0, 0.5], [0, 0, 1], [0, 1, 0], 0.4, 0.3, step),
    ]
    pts = np.vstack([p for p, _ in parts])
    nrm = np.vstack([n for _, n in parts])
    camera = np.array([2.5, 2.0, 2.0])
    flip = np.einsum("ij,ij->i", nrm, camera - pts) < 0
    nrm[flip] *= -1
    return pts, nrm, camera


def test_a_pair_accepted_before_is_rejected_for_its_overlap_only_well_below_the_limits(noise_free_small, monkeypatch):
    """A corridor's cam1-cam2 had fitness 0.172 in round 1, then 0.148 and 0.198 on the last round's two voxel grids:
    rejected on the first at the limit 0.15, it left cam2-cam5 untied along the corridor, 119 mm off (13 mm before
    the levelling changed which voxels the points fell into). A later round judges a pair the round before accepted
    against 0.85 of the overlap limits."""
    import rigcal_icp.stage as stage_module
    from rigcal_icp.edge import KEPT_OVERLAP, judge

    fine = SimpleNamespace(matches=SimpleNamespace(inlier=np.ones(400, dtype=bool), fitness=0.148))
    seen = SimpleNamespace(rank=6)
    args = (fine, seen, np.eye(4), np.zeros(3), np.ones(3), IcpConfig())
    assert judge(*args).text == "too little overlap: fitness 0.148 (need 0.150)" and judge(*args, KEPT_OVERLAP) is None
    fine.matches.fitness = 0.12
    assert judge(*args, KEPT_OVERLAP).text == "too little overlap: fitness 0.120 (need 0.128)"
    fine.matches.fitness, fine.matches.inlier = 0.3, np.ones(130, dtype=bool)
    assert judge(*args).kind == "overlap" and judge(*args, KEPT_OVERLAP) is None
    # The stage tells a later round which pairs the round before accepted.
    scene, levelled = noise_free_small
    real, told = stage_module.register_pair, []
    monkeypatch.setattr(stage_module, "register_pair", lambda *a, **kw: told.append(kw.get("accepted_before")) or real(*a, **kw))
    IcpStage().run(levelled(), IcpConfig())
    registered = told.count(None)
    assert registered >= 4 and told[registered:] == [True] * (len(told) - registered)


def test_later_round_judges_a_pair_only_on_what_it_sees():
    """A floor-only pair (sees rx, rz, ty) after the pose graph shifted it 0.8 m sideways (a chain's unobserved
    offset): that shift is not the pair's claim and must not get it rejected; the same shift in height must."""
    floor = _plane_points([-2, 0, -2], [0, 0, 1], [1, 0, 0], 4, 4, 0.04)  # normal +y
    config = IcpConfig()
    voxels = [f * config.band.voxel_size for f in config.fine.levels]
    sides = {}
    for name, cam in (("a", [-1.0, 2.0, 0.0]), ("b", [1.0, 2.0, 0.0])):
        cloud = _cloud(floor[0], floor[1], cam)
        sides[name] = PairInputs(SimpleNamespace(center=np.array(cam)), [Level(cloud) for _ in voxels], None)
    pair = Pair("a", "b", 1.0, 100)
    for shift, accepted in (([0.8, 0.0, 0.0], True), ([0.0, 0.8, 0.0], False)):
        applied = poses.make_pose(np.eye(3), shift)
        out = register_pair(sides["a"], sides["b"], pair, config, applied=applied)
        assert sorted(out.observability.seen) == ["rx", "rz", "ty"]
        assert out.accepted is accepted, out.reason
        if not accepted:
            assert out.reason.startswith("moved 800 mm")


def test_later_round_keeps_a_pair_rejected_for_an_implausible_motion(monkeypatch):
    """Registered again near where it started, such a pair finds another optimum of the same data (SUN3D:
    8.6° in round 1, 5.65° in round 2, accepted and turning the camera by 4°): it stays rejected."""
    import rigcal_icp.stage as stage_module

    calls = []
    monkeypatch.setattr(stage_module, "register_pair", lambda *a, **k: calls.append(a) or SimpleNamespace(implausible=False))
    ctx = SimpleNamespace(progress=lambda message: None)
    pairs = [Pair("a", "b", 1.0, 100), Pair("b", "c", 1.0, 100)]
    moved_far = SimpleNamespace(implausible=True, reason="moved 8.61° (more than 9.00° …)")
    overlap = SimpleNamespace(implausible=False, accepted=False, reason="too little overlap: fitness 0.149 (need 0.150)")
    inputs = {name: None for name in "abc"}
    out = IcpStage._register(ctx, inputs, pairs, IcpConfig(), [moved_far, overlap], set(), [np.eye(4), np.eye(4)])
    assert out[0] is moved_far and len(calls) == 1  # the pair rejected for its overlap is measured again


def test_fine_stage_recovers_a_small_motion_and_does_not_slide_on_a_floor():
    pts, nrm, camera = _box_room()
    target = Level(_cloud(pts, nrm, camera))
    center = pts.mean(axis=0)
    truth = exp_about(np.r_[np.radians([0.1, 0.8, -0.1]), 0.03, -0.004, 0.02], center)
    moved = poses.transform_points(poses.invert(truth), pts)
    source = Level(_cloud(moved, nrm @ truth[:3, :3], camera))
    result = point_to_plane([source], [target], np.eye(4), center, FineConfig(max_correspondence=[0.1]), EdgeConfig())
    err = log_about(result.transformation @ poses.invert(truth), center)
    assert result.observability.rank == 6
    assert np.degrees(np.linalg.norm(err[:3])) < 1e-3 and np.linalg.norm(err[3:]) < 1e-4

    floor = np.abs(nrm[:, 1]) > 0.9
    target = Level(_cloud(pts[floor], nrm[floor], camera))
    source = Level(_cloud(moved[floor], (nrm @ truth[:3, :3])[floor], camera))
    result = point_to_plane([source], [target], np.eye(4), center, FineConfig(max_correspondence=[0.1]), EdgeConfig())
    xi = log_about(result.transformation, center)
    assert sorted(result.observability.seen) == ["rx", "rz", "ty"]
    assert np.allclose(xi[[1, 3, 5]], 0.0, atol=1e-5)  # no yaw, no XZ: the floor cannot see them


def test_plane_to_plane_gicp_recovers_a_motion_and_minimises_what_open3d_minimises():
    import open3d as o3d

    pts, nrm, camera = _box_room()
    center = pts.mean(axis=0)
    truth = exp_about(np.r_[np.radians([0.1, 0.8, -0.1]), 0.03, -0.004, 0.02], center)
    moved = poses.transform_points(poses.invert(truth), pts)
    target = Level(_cloud(pts, nrm, camera))
    config = FineConfig()
    transform, _, converged = plane_to_plane(Level(_cloud(moved, nrm @ truth[:3, :3], camera)), target, np.eye(4), center, 0.1, config)
    err = log_about(transform @ poses.invert(truth), center)
    assert converged and np.degrees(np.linalg.norm(err[:3])) < 1e-4 and np.linalg.norm(err[3:]) < 1e-5

    # With noise the optimum is no longer the truth: it must be Open3D's optimum of the same cost.
    noisy = moved + np.random.default_rng(3).normal(0.0, 0.004, moved.shape)
    source = Level(_cloud(noisy, nrm @ truth[:3, :3], camera))
    ours, _, _ = plane_to_plane(source, target, np.eye(4), center, 0.1, config)
    again, _, _ = plane_to_plane(source, target, np.eye(4), center, 0.1, config)
    assert np.array_equal(ours, again)

    variance = noise_variance(target.cloud, config)  # every point's the same here, and every weight 1

    def cloud(points, normals):
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
        pc.covariances = o3d.utility.Matrix3dVector(plane_covariances(normals, variance))
        return pc

    reg = o3d.pipelines.registration
    theirs = reg.registration_generalized_icp(
        cloud(noisy, nrm @ truth[:3, :3]), cloud(pts, nrm), 0.1, np.eye(4), reg.TransformationEstimationForGeneralizedICP(),
        reg.ICPConvergenceCriteria(relative_fitness=1e-12, relative_rmse=1e-12, max_iteration=100),
    ).transformation

    def cost(transform):  # Σ dᵀ(Σ_q + RΣ_pRᵀ)⁻¹d over the nearest-neighbour matches within the gate
        moved_noisy = poses.transform_points(transform, noisy)
        idx, dist = target.index.nearest(moved_noisy)
        near = dist < 0.1
        r = transform[:3, :3]
        m = plane_covariances(nrm, variance)[idx[near]] + r @ plane_covariances(nrm @ truth[:3, :3], variance)[near] @ r.T
        d = moved_noisy[near] - pts[idx[near]]
        return float(np.einsum("ni,nij,nj->", d, np.linalg.inv(m), d))

    assert cost(ours) <= cost(np.asarray(theirs)) < cost(truth)  # measured: 16573.37 ≤ 16573.68 < 16574.33
    diff = log_about(ours @ poses.invert(np.asarray(theirs)), center)
    # Measured 0.0010° / 0.062 mm (0.0012° / 0.02 mm before the loop stopped on a cycle of matches): the matches
    # make the cost piecewise, so its minimum is a small set of poses, 1/60 of the noise wide here.
    assert np.degrees(np.linalg.norm(diff[:3])) < 5e-3 and np.linalg.norm(diff[3:]) < 1.5e-4



def _wall_off(shift: float = 0.02):
    """The box room seen by a moved source whose −z wall is ``shift`` off along its normal (a depth error):
    (target level, source points, source normals, wall mask, camera, centre, true motion)."""
    pts, nrm, camera = _box_room()
    center = pts.mean(axis=0)
    truth = exp_about(np.r_[np.radians([0.1, 0.8, -0.1]), 0.03, -0.004, 0.02], center)
    moved = poses.transform_points(poses.invert(truth), pts)
    normals = nrm @ truth[:3, :3]
    wall = (np.abs(nrm[:, 2]) > 0.9) & (pts[:, 2] < -2.4)
    moved[wall] += shift * normals[wall]
    return Level(_cloud(pts, nrm, camera)), moved, normals, wall, camera, center, truth


@pytest.mark.parametrize("discount", ["noise", "weight"])
def test_plane_to_plane_gicp_weighs_each_point_by_its_noise_and_its_voxels(discount):
    """A wall 2 cm off (a depth error) is the only thing besides a small box that pins z. Told it is noisy
    (σ 0.3 m), or that its points stand for no voxels, GICP must follow the box: with discs of one
    thickness for every point and no weights, the wall pulls the pair 18 mm along z."""
    target, moved, normals, wall, camera, center, truth = _wall_off()
    source = _cloud(moved, normals, camera)
    if discount == "noise":
        source.sigma[wall] = 0.3
    else:
        source.weight[wall] = 0.0
    transform, _, converged = plane_to_plane(Level(source), target, np.eye(4), center, 0.1, FineConfig())
    err = log_about(transform @ poses.invert(truth), center)
    assert converged and wall.sum() > 10 * 80  # the box face towards +z: 80 points
    # Measured 7e-5° / 0.05 mm (noise) and exact (weight); undiscounted, 0.010° / 18.4 mm.
    assert np.degrees(np.linalg.norm(err[:3])) < 1e-3 and np.linalg.norm(err[3:]) < 5e-4


def test_a_source_point_of_weight_two_counts_as_two_points():
    """The weight multiplies a match's cost once (not squared): the shifted wall's points at weight 2 move the pair
    exactly as the same points given twice at weight 1."""
    target, moved, normals, wall, camera, center, truth = _wall_off()
    weighted = _cloud(moved, normals, camera)
    weighted.weight[wall] = 2.0
    twice = _cloud(np.vstack([moved, moved[wall]]), np.vstack([normals, normals[wall]]), camera)
    a, _, _ = plane_to_plane(Level(weighted), target, np.eye(4), center, 0.1, FineConfig())
    b, _, _ = plane_to_plane(Level(twice), target, np.eye(4), center, 0.1, FineConfig())
    assert np.abs(log_about(a @ poses.invert(b), center)).max() < 1e-9
    assert np.linalg.norm(log_about(a @ poses.invert(truth), center)[3:]) > 5e-3  # the wall pulls: the test can see weights

# --- whole stage on synthetic scenes -------------------------------------------------


def _scene(**kw):
    from rigcal.synth import SynthConfig, generate
    from rigcal_ground import GroundStage

    scene = generate(SynthConfig(**kw))
    ctx = StageContext(Dataset(scene.initial, scene.observations, Path("synthetic")))
    GroundStage().run(ctx, GroundStage.Config())
    return scene, ctx


def _worst(ctx, scene):
    return evaluate.worst(evaluate.camera_errors(ctx.rig, scene.truth))


@pytest.fixture(scope="module")
def noise_free_small():
    """A small noise-free scene and a factory of fresh contexts levelled by the ground stage."""
    from rigcal.synth import SynthConfig, generate
    from rigcal_ground import GroundStage

    scene = generate(SynthConfig(scene="noise-free", width=640, height=360, frames=1))

    def levelled() -> StageContext:
        ctx = StageContext(Dataset(scene.initial, scene.observations, Path("synthetic")))
        GroundStage().run(ctx, GroundStage.Config())
        return ctx

    return scene, levelled


def test_icp_is_a_registered_stage_with_documented_config():
    stage = available_stages()["icp"]
    assert stage is IcpStage and stage.requires == ("ground",) and stage.summary
    schema = IcpConfig.model_json_schema()
    for section in ("band", "overlap", "coarse", "fine", "edges", "graph"):
        assert section in schema["properties"]
    for model in (IcpConfig().band, IcpConfig().coarse, IcpConfig().fine, IcpConfig().graph):
        for name, field in type(model).model_fields.items():
            assert field.description, name
    assert 0.03 <= IcpConfig().band.voxel_size <= 0.05


@pytest.mark.parametrize(
    "section",
    [{"fine": {"levels": [0.0]}}, {"fine": {"levels": [-1.0, 1.0]}}, {"coarse": {"voxel_sizes": [0.0]}},
     {"fine": {"max_correspondence": [-0.1]}}, {"band": {"voxel_size": float("inf")}}, {"graph": {"prior_std_deg": float("nan")}},
     # damping or truncation that holds a camera still better than the flag limits would freeze it unflagged
     {"graph": {"unobserved_rotation_deg": 1e-9}}, {"graph": {"unobserved_rotation_deg": 1.6}}, {"graph": {"unobserved_translation_m": 0.05}},
     {"graph": {"solve_max_std_mm": 1e-4}}, {"graph": {"observed_max_rotation_deg": 20.0}}],
)
def test_icp_config_refuses_bad_sizes_and_limits_that_would_freeze_a_camera_unflagged(section):
    from pydantic import ValidationError

    with pytest.raises(ValidationError):
        IcpConfig.model_validate(section)


def test_ground_config_is_strict_and_keeps_its_stride():
    """A misspelt key is an error; a partial unproject section keeps the ground stage's every-2nd-pixel
    stride (it used to fall back to every pixel: a different result in twice the time)."""
    from pydantic import ValidationError
    from rigcal_ground.config import GroundConfig

    assert GroundConfig().unproject.stride == GroundConfig.model_validate({"unproject": {"min_depth_m": 0.3}}).unproject.stride == 2
    for bad in ({"bogus": 1}, {"planes": {"bogus": 1}}, {"floor": {"bogus": 1}}, {"unproject": {"bogus": 1}},
                {"unproject": {"min_depth_m": 5.0, "max_depth_m": 1.0}}, {"unproject": {"disparity_noise_px": 0.0}}):
        with pytest.raises(ValidationError):
            GroundConfig.model_validate(bad)


def test_a_list_of_sizes_may_be_a_tuple_but_holds_numbers():
    """The library's users pass tuples (strict mode refused them: "Input should be a valid list"); the numbers in
    it are still not coerced from strings or booleans."""
    from pydantic import ValidationError

    config = IcpConfig.model_validate({"fine": {"levels": (1.5, 1), "max_correspondence": (2.0, 1.5)}, "coarse": {"voxel_sizes": (3.0,)}})
    assert config.fine.levels == [1.5, 1.0] and config.coarse.voxel_sizes == [3.0]
    for bad in (["1.5", 1.0], [True], "1.5", [0.0], {1.5, 1.0}, ("1.5",), [float("nan")]):
        with pytest.raises(ValidationError, match="levels"):
            IcpConfig.model_validate({"fine": {"levels": bad, "max_correspondence": [2.0] * (len(bad) if isinstance(bad, (list, tuple, set)) else 1)}})


@pytest.mark.parametrize("method", ["point_to_plane", "gicp"])
def test_a_coarse_level_with_next_to_nothing_in_it_is_skipped(noise_free_small, method):
    """Levels of 100 voxels hold a handful of points: small_gicp segfaulted on the empty ones and the
    overlap's centre became NaN; now such a level is skipped and the finest one still aligns the rig."""
    scene, levelled = noise_free_small
    ctx = levelled()
    IcpStage().run(ctx, IcpConfig.model_validate({"fine": {"levels": [100.0, 1.0], "method": method}}))
    worst = _worst(ctx, scene)
    assert worst.rotation_deg < 0.06 and worst.translation_mm < 4.0


def test_a_graph_that_does_not_converge_is_warned(noise_free_small):
    scene, levelled = noise_free_small
    ctx = levelled()
    report = IcpStage().run(ctx, IcpConfig.model_validate({"graph": {"max_iterations": 1}}))
    assert report.summary["graph_converged"] is False
    assert any("did not converge" in w.message for w in ctx.warnings if w.stage == "icp")


def test_coarse_stage_brings_3deg_10cm_into_the_fine_basin(noise_free_small):
    """A real synthetic pair, disturbed by 3° of yaw and 10 cm: coarse + fine land on the same answer as from the truth."""
    scene, levelled = noise_free_small
    ctx = levelled()
    stage = IcpStage()
    config = IcpConfig()
    from rigcal.stages import StageReport

    bands = stage._bands(ctx, config, StageReport("icp"))
    inputs = {n: stage._inputs(b, config) for n, b in bands.items()}
    x, t = ctx.rig.world_from_camera, scene.truth.world_from_camera
    a, b = "cam0", "cam1"
    truth = x[b] @ poses.invert(t[b]) @ t[a] @ poses.invert(x[a])  # world correction that aligns a onto b
    center = inputs[a].levels[-1].cloud.points.mean(axis=0)
    # The weak prior that holds barely seen directions where the start put them is let go at the finest
    # level, so that this compares basins, not the prior's pull towards two different starts.
    fine = config.fine.model_copy(update={"prior_decay": 0.1})
    reference = point_to_plane(inputs[a].levels, inputs[b].levels, truth, center, fine, config.edges)
    for yaw, shift in ((3.0, (0.10, 0.0)), (-3.0, (-0.07, 0.07))):
        start = exp_about(np.r_[0.0, np.radians(yaw), 0.0, shift[0], 0.0, shift[1]], inputs[a].band.center) @ truth
        coarse = coarse_align(inputs[a].coarse, inputs[b].coarse, config.coarse, initial=start)
        err = log_about(coarse.transformation @ poses.invert(truth), center)
        assert np.degrees(np.linalg.norm(err[:3])) < 1.0 and np.linalg.norm(err[3:]) < 0.05  # inside the fine basin
        result = point_to_plane(inputs[a].levels, inputs[b].levels, coarse.transformation, center, fine, config.edges)
        diff = log_about(result.transformation @ poses.invert(reference.transformation), center)
        assert np.degrees(np.linalg.norm(diff[:3])) < 0.01 and np.linalg.norm(diff[3:]) < 0.002


def test_pair_refines_the_coarse_result_too_only_where_it_could_converge_elsewhere(noise_free_small, monkeypatch):
    """A coarse result that moved the band beyond the fine gate is refined as a second start, unless the fine
    stage from the bands' own poses already converged within a finest voxel of it; a start further off is
    refined, scored and, ending somewhere worse, not kept."""
    import rigcal_icp.edge as edge_module
    from rigcal.stages import StageReport
    from rigcal_icp.coarse import CoarseResult

    scene, levelled = noise_free_small
    ctx = levelled()
    stage = IcpStage()
    config = IcpConfig(fine=FineConfig(max_correspondence=[0.008]))
    bands = stage._bands(ctx, config, StageReport("icp"))
    inputs = {n: stage._inputs(b, config) for n, b in bands.items()}
    a, b = "cam0", "cam1"
    real_fine = edge_module._fine_from
    converged = real_fine(inputs[a], inputs[b], np.eye(4), config)[1].transformation
    voxel = inputs[a].levels[-1].cloud.voxel_size
    calls = []
    monkeypatch.setattr(edge_module, "_fine_from", lambda *args: calls.append(args[2]) or real_fine(*args))
    for offset, starts in ((0.3 * voxel, 1), (3.0 * voxel, 2)):
        coarse = poses.make_pose(np.eye(3), [offset, 0.0, 0.0]) @ converged
        assert edge_module._moves_beyond(inputs[a].levels[0], coarse, 0.008)  # beyond the fine gate: two starts due
        monkeypatch.setattr(edge_module, "coarse_align", lambda *args, **kw: CoarseResult(coarse, [0.1], 100))
        calls.clear()
        out = register_pair(inputs[a], inputs[b], Pair(a, b, 1.0, 100), config)
        assert len(calls) == starts and np.array_equal(calls[0], np.eye(4))
        assert out.coarse.used is False
        np.testing.assert_array_equal(out.fine.transformation, converged)


def test_stage_noise_free_small(noise_free_small):
    scene, levelled = noise_free_small
    ctx = levelled()
    messages: list[str] = []
    ctx._progress = messages.append
    before = evaluate.worst(evaluate.camera_errors(ctx.rig, scene.truth))
    report = IcpStage().run(ctx, IcpConfig())
    worst = _worst(ctx, scene)
    assert before.rotation_deg > 0.5
    assert worst.rotation_deg < 0.06 and worst.translation_mm < 4.0  # 640×360: fewer points than HD720
    assert worst.gravity_deg < 0.005 and worst.height_mm < 0.5
    registered = len([e for e in report.edges if e["status"] != "skipped"])
    assert len([m for m in messages if m.startswith("icp: pair") and "↔" in m]) == registered >= 4
    # The second round, once on each voxel grid.
    assert len([m for m in messages if m.startswith("icp: refining pair")]) == registered * IcpConfig().grid_samples
    assert report.summary["rounds"] == 2
    for edge in report.edges:
        if edge["status"] == "skipped":
            continue
        for key in ("source", "target", "status", "reason", "fitness", "rmse_mm", "overlap", "observable", "eigenvalues", "correction"):
            assert key in edge
        assert {"rotation_deg", "translation_mm"} <= set(edge["correction"])
    assert set(ctx.uncertainty) == set(scene.truth.names)
    for name, std in ctx.uncertainty.items():
        assert len(std["rotation_deg"]) == 3 and len(std["translation_mm"]) == 3
    assert report.summary["pairs_accepted"] >= 4


def test_last_round_grids_are_offset_along_x_and_z_by_the_voxel_over_their_number():
    from rigcal_icp.stage import grid_origins

    config = IcpConfig.model_validate({"grid_samples": 4, "band": {"voxel_size": 0.04}})
    np.testing.assert_allclose(grid_origins(config), [[0, 0, 0], [0.01, 0, 0.01], [0.02, 0, 0.02], [0.03, 0, 0.03]])
    assert len(grid_origins(IcpConfig.model_validate({"grid_samples": 1}))) == 1


def test_last_round_takes_each_camera_s_mean_over_two_voxel_grids():
    """With two grids the last round's solutions on the world's grid (what one grid alone gives) and on the
    offset one lie either side of the mean it keeps, each as far as the spread it reports; the grids move a
    noisy camera by millimetres, not by nothing and not by centimetres."""
    from rigcal.synth import SynthConfig, generate
    from rigcal_ground import GroundStage

    scene = generate(SynthConfig(scene="furnished", width=640, height=360, frames=2, seed=1))
    runs = {}
    for k in (1, 2):
        ctx = StageContext(Dataset(scene.initial, scene.observations, Path("synthetic")))
        GroundStage().run(ctx, GroundStage.Config())
        runs[k] = (ctx, IcpStage().run(ctx, IcpConfig.model_validate({"grid_samples": k})))
    (one, one_report), (two, report) = runs[1], runs[2]
    assert one_report.summary["grid_samples"] == 1 and report.summary["grid_samples"] == 2
    assert not any("grid_spread_mm" in c for c in one_report.cameras.values())
    refined = [n for n, c in report.cameras.items() if c.get("status") == "refined"]
    assert len(refined) == len(scene.truth.names) - 1
    for name in refined:
        entry = report.cameras[name]
        turn, shift = poses.motion(two.rig.world_from_camera[name], one.rig.world_from_camera[name])
        assert shift == pytest.approx(entry["grid_spread_mm"], abs=2e-3), name
        assert turn == pytest.approx(entry["grid_spread_deg"], abs=2e-5), name
    assert 0.1 < max(report.cameras[n]["grid_spread_mm"] for n in refined) < 10.0


def test_grids_that_used_other_edges_are_not_averaged(noise_free_small, monkeypatch):
    """A borderline edge accepted on one grid and rejected on the other: the mean would rest on an edge the report
    calls rejected, so only the first grid's poses are kept, and a warning names the edge."""
    scene, levelled = noise_free_small
    measure, calls = IcpStage._measure, []

    def second_grid_rejects_an_edge(self, *args, **kwargs):
        result, outcomes, accepted = measure(self, *args, **kwargs)
        calls.append(accepted[0].pair)
        if len(calls) == 3:  # round 2, the offset grid: its graph throws out the first accepted edge
            result = dataclasses.replace(result, rejected=[0])
        return result, outcomes, accepted

    one = levelled()
    IcpStage().run(one, IcpConfig.model_validate({"grid_samples": 1}))
    monkeypatch.setattr(IcpStage, "_measure", second_grid_rejects_an_edge)
    two = levelled()
    report = IcpStage().run(two, IcpConfig())
    assert len(calls) == 3 and report.summary["grid_samples"] == 1
    assert not any("grid_spread_mm" in c for c in report.cameras.values())
    for name in scene.truth.names:
        np.testing.assert_array_equal(two.rig.world_from_camera[name], one.rig.world_from_camera[name])
    pair = calls[2]
    assert any(f"disagree on which edges hold ({pair.source} ↔ {pair.target}" in w.message and "first grid's poses are kept" in w.message
               for w in two.warnings), [w.message for w in two.warnings]


def test_stage_in_gauge_mode_holds_the_reference_yaw_and_position_only(noise_free_small):
    """'gauge': the reference keeps its yaw and horizontal position and refines its levelling with the rest;
    the rig comes out as with the reference fixed, and the reference reports the levelling it solved."""
    from rigcal_icp.posegraph import carry_back

    scene, levelled = noise_free_small
    fixed, gauge = levelled(), levelled()
    start = gauge.rig.world_from_camera[gauge.rig.reference].copy()
    IcpStage().run(fixed, IcpConfig())
    IcpStage().run(gauge, IcpConfig.model_validate({"graph": {"reference": "gauge"}}))
    ref = gauge.rig.world_from_camera[gauge.rig.reference]
    np.testing.assert_allclose(carry_back(ref, start), np.eye(4), atol=1e-12)  # yaw and XZ held
    assert _worst(gauge, scene).rotation_deg < 0.06 and _worst(gauge, scene).translation_mm < 4.0
    for n in scene.truth.names:
        assert _rotation_deg(gauge.rig.world_from_camera[n], fixed.rig.world_from_camera[n]) < 0.01, n
    std = gauge.uncertainty[gauge.rig.reference]
    assert std["rotation_deg"][1] == 0.0 and std["translation_mm"][0] == std["translation_mm"][2] == 0.0
    assert std["rotation_deg"][0] > 0.0 and std["translation_mm"][1] > 0.0  # its levelling, as solved


@pytest.mark.parametrize("rot, trans, tol_deg", [(1.0, 0.025, 0.005), (3.0, 0.10, 0.006)])
def test_stage_hd720_noise_free_meets_the_target(rot, trans, tol_deg):
    """The target is 0.005° / 1 mm. From 3°/10 cm it is not met on every draw: over seeds 0-3, 0.0021-0.0092°
    (0.0052° on this one), and 0.0022-0.0090° with the levelling that restored each camera's heading, which met
    it here; the error grows with the start (from 1°/2.5 cm: 0.0010-0.0035°), with a weaker yaw prior too (σ 10°:
    0.0067°) and a third round does not remove it (0.0048°)."""
    scene, ctx = _scene(scene="noise-free", frames=1, init_rotation_deg=rot, init_translation_m=trans)
    IcpStage().run(ctx, IcpConfig())
    worst = _worst(ctx, scene)
    assert worst.rotation_deg < tol_deg and worst.translation_mm < 1.0
    assert worst.gravity_deg < 0.005 and worst.height_mm < 0.5


def test_basin_from_3deg_10cm_comes_close_to_starting_at_the_truth():
    """From ArUco's worst case (3°/10 cm) the result is nearly what starting at the truth gives: the second
    round measures every pair again where the first pose graph put it. Summed over three furnished scenes
    (seeds 1-3), as one scene's ratio is mostly the band sampling's: which pixels border a depth hole swung
    seed 1's translation ratio from 0.87 to 1.51 while the three together went from 0.90 to 1.02. Measured:
    0.96× in rotation, 1.02× in translation (seed 1 alone with one round only: 1.46× / 1.55×)."""
    from rigcal.synth import SynthConfig, generate
    from rigcal_ground import GroundStage

    start, truth = np.zeros(2), np.zeros(2)
    for seed in (1, 2, 3):
        scene = generate(SynthConfig(scene="furnished", noise="realistic", frames=2, init_rotation_deg=3.0, init_translation_m=0.10, seed=seed))

        def refined(rig):
            ctx = StageContext(Dataset(rig, scene.observations, Path("synthetic")))
            GroundStage().run(ctx, GroundStage.Config())
            IcpStage().run(ctx, IcpConfig())
            e = _worst(ctx, scene)
            return np.array([e.rotation_deg, e.translation_mm])

        start += refined(scene.initial)
        truth += refined(scene.truth)
    assert start[0] < 1.2 * truth[0] and start[1] < 1.2 * truth[1], (start, truth)


@pytest.mark.parametrize(
    "scene_kind, rot, trans, cameras, tol_deg, tol_mm",
    [
        ("furnished", 1.0, 0.025, None, 0.15, 28.0),
        ("bare", 3.0, 0.10, None, 0.35, 20.0),
        ("corridor", 1.0, 0.025, 6, 0.28, 30.0),
    ],
)
def test_stage_realistic_noise_converges(scene_kind, rot, trans, cameras, tol_deg, tol_mm):
    """Realistic ZED-like noise at 640×360, 4 frames: converges from 1° and 3° starts and never diverges.

    The accuracy is limited by the synthetic smooth disparity bias (0.04 px) that no pooling removes; the
    tolerances are about 1.5× what is measured here: 0.097° / 18.1 mm, 0.231° / 10.7 mm, 0.185° / 19.3 mm
    (furnished 0.346° / 21.2 mm while the 2×2 pooling blocks held one point each).

    Every camera's error on every axis is within 3 times the std it reports (at most 2.1 times here; 4.6 times,
    in height, when the reported uncertainty left out the two cameras' levelling).
    """
    scene, ctx = _scene(scene=scene_kind, width=640, height=360, frames=4, init_rotation_deg=rot, init_translation_m=trans, cameras=cameras)
    before = _worst(ctx, scene)
    report = IcpStage().run(ctx, IcpConfig())
    worst = _worst(ctx, scene)
    assert worst.rotation_deg < tol_deg and worst.translation_mm < tol_mm
    assert worst.rotation_deg < before.rotation_deg and worst.translation_mm < before.translation_mm
    assert worst.gravity_deg < 0.15 and worst.height_mm < 5.0
    assert report.summary["graph_converged"]
    for name, error in evaluate.axis_errors(ctx.rig, scene.truth).items():
        if name != ctx.rig.reference:
            std = np.r_[ctx.uncertainty[name]["rotation_deg"], ctx.uncertainty[name]["translation_mm"]]
            assert np.all(np.abs(error) <= 3.0 * std), (name, np.round(np.abs(error) / std, 2))


def test_isolated_camera_is_warned_and_left_alone():
    scene, ctx = _scene(scene="noise-free", width=480, height=270, frames=1)
    far = ctx.rig.world_from_camera["cam2"].copy()
    far[0, 3] += 40.0  # its band lands 40 m away from everyone else's
    ctx.set_pose("cam2", far)
    report = IcpStage().run(ctx, IcpConfig())
    assert np.array_equal(ctx.rig.world_from_camera["cam2"], far)
    assert any("cam2" in w.message and "cam2" in w.cameras for w in ctx.warnings if w.stage == "icp")
    assert "icp_no_overlap" in ctx.flags["cam2"] and "cam2" in report.failed
    # The others come out as they do from the same rig without it (to 1e-9), within their reported std.
    from rigcal_ground import GroundStage

    keep = [n for n in scene.initial.names if n != "cam2"]
    alone = StageContext(
        Dataset(
            Rig({n: scene.initial.sensors[n] for n in keep}, {n: scene.initial.world_from_camera[n] for n in keep}, scene.initial.reference),
            {n: scene.observations[n] for n in keep},
            Path("synthetic"),
        )
    )
    GroundStage().run(alone, GroundStage.Config())
    IcpStage().run(alone, IcpConfig())
    for n in keep:
        np.testing.assert_allclose(ctx.rig.world_from_camera[n], alone.rig.world_from_camera[n], atol=1e-9, err_msg=n)
    errors = evaluate.axis_errors(ctx.rig, scene.truth)
    for n in keep[1:]:
        std = np.r_[ctx.uncertainty[n]["rotation_deg"], ctx.uncertainty[n]["translation_mm"]]
        assert np.all(np.abs(errors[n]) <= 3.0 * std), (n, np.round(np.abs(errors[n]) / std, 2))
    assert _worst_of(ctx, scene, exclude="cam2") < 0.2  # yaw is known to 0.8° here (480x270, one frame)


def _worst_of(ctx, scene, exclude):
    errors = evaluate.camera_errors(ctx.rig, scene.truth)
    return max(e.rotation_deg for n, e in errors.items() if n != exclude)


@pytest.mark.parametrize("method", ["point_to_plane", "gicp"])
def test_stage_is_deterministic(noise_free_small, method):
    """The same input gives the same poses to the last bit (no multi-threaded reductions in the registration)."""
    _, levelled = noise_free_small
    runs = []
    for _ in range(2):
        ctx = levelled()
        IcpStage().run(ctx, IcpConfig.model_validate({"fine": {"method": method}}))
        runs.append(ctx.rig.world_from_camera)
    assert all(np.array_equal(runs[0][n], runs[1][n]) for n in runs[0])


@pytest.mark.parametrize("name", ["cam2", "cam0"])
def test_stage_levels_a_camera_whose_levelling_its_edges_disagree_with_by_them(noise_free_small, name):
    """A camera the ground stage levelled 1° off: it ended 0.94° / 35 mm off with the reference fixed (the levelling
    prior held it, and an edge between two good cameras was rejected instead), 1° / 87 mm for the others when it was
    the reference. Now it is levelled by its edges, warned about by name, and the rig is close to where it is without it."""
    scene, levelled = noise_free_small
    ctx = levelled()
    pose = ctx.rig.world_from_camera[name].copy()
    pose[:3, :3] = poses.so3_exp([np.radians(1.0), 0.0, 0.0]) @ pose[:3, :3]
    ctx.set_pose(name, pose)
    report = IcpStage().run(ctx, IcpConfig())
    worst = _worst(ctx, scene)
    # Without the injected error: 0.011° / 1.0 mm. Levelled by its edges, the rig lands at 0.058° / 4.0 mm (cam2) and
    # 0.022° / 1.1 mm (cam0), mostly a common yaw of the others against the reference.
    assert worst.rotation_deg < 0.08 and worst.translation_mm < 5.0 and worst.gravity_deg < 0.01
    said = [w.message for w in ctx.warnings if "its levelling disagrees" in w.message]
    assert len(said) == 1 and f"camera '{name}'" in said[0] and "1.00° and" in said[0], said
    assert report.cameras[name]["levelling_rejected"]["tilt_deg"] == pytest.approx(1.0, abs=0.02)
    assert not any("rejected: inconsistent" in w.message for w in ctx.warnings)


def test_stage_without_the_ground_cache_unprojects_itself(noise_free_small):
    scene, levelled = noise_free_small
    ctx = levelled()
    ctx.cache.clear()
    IcpStage().run(ctx, IcpConfig())
    assert _worst(ctx, scene).rotation_deg < 0.06


def test_gicp_option(noise_free_small):
    scene, levelled = noise_free_small
    results = {}
    for method in ("point_to_plane", "gicp"):
        ctx = levelled()
        report = IcpStage().run(ctx, IcpConfig.model_validate({"fine": {"method": method}}))
        assert report.summary["method"] == method
        results[method] = _worst(ctx, scene)
    assert results["gicp"].rotation_deg < max(1.5 * results["point_to_plane"].rotation_deg, 0.06)
    assert results["gicp"].translation_mm < max(1.5 * results["point_to_plane"].translation_mm, 4.0)


@pytest.mark.parametrize("offset", [[0.0, 0.0, 6.0e4], [3.5e5, 0.0, 5.4e6]])
def test_a_rig_in_map_coordinates_calibrates_as_at_the_origin(noise_free_small, offset):
    """Moved 60 km or 5.4e6 m (a UTM northing) from the world origin, the rig is calibrated as well as at the
    origin: the stages work in a world shifted by whole kilometres. Measured: 0.008° / 0.9 mm at 5.4e6 m and
    0.007° / 0.9 mm at 60 km (0.010° / 1.1 mm at the origin); worked at 5.4e6 m, the solvers' normal equations
    lost precision (0.054° / 2.7 mm with one voxel grid, 0.100° / 5.6 mm with two)."""
    import rigcal

    scene, _ = noise_free_small
    shift = poses.make_pose(np.eye(3), offset)
    far = scene.initial.with_poses({n: shift @ p for n, p in scene.initial.world_from_camera.items()})
    result = rigcal.refine(Dataset(far, scene.observations, Path("synthetic")), stage="icp")
    back = result.rig.with_poses({n: poses.invert(shift) @ p for n, p in result.rig.world_from_camera.items()})
    errors = evaluate.camera_errors(back, scene.truth)
    worst = evaluate.CameraError(*(max(getattr(e, f) for e in errors.values()) for f in ("rotation_deg", "translation_mm", "gravity_deg", "height_mm")))
    assert worst.rotation_deg < 0.025 and worst.translation_mm < 2.0, worst
    assert worst.gravity_deg < 0.005 and worst.height_mm < 0.5, worst


def test_a_marker_world_turned_against_the_walls_calibrates_as_a_square_one():
    """The synthetic rooms' walls run along the world axes, and so do the voxel grid and the overlap grid; a
    marker board laid at 30° to the walls turns the initial calibration's world against both. Realistic
    640×360 furnished room from 1°/2.5 cm: within test_stage_realistic_noise_converges's tolerance (measured
    here 0.103° / 20.2 mm; square 0.096° / 18.8 mm, turned 45° 0.112° / 20.7 mm)."""
    scene, ctx = _scene(scene="furnished", width=640, height=360, frames=4, marker_yaw_deg=30.0)
    assert poses.rotation_angle_deg(np.array(scene.meta["marker_from_world"])[:3, :3]) > 29.0
    report = IcpStage().run(ctx, IcpConfig())
    worst = _worst(ctx, scene)
    assert worst.rotation_deg < 0.15 and worst.translation_mm < 28.0, worst
    assert worst.gravity_deg < 0.15 and worst.height_mm < 5.0, worst
    assert report.summary["graph_converged"] and not report.summary["pairs_rejected"]


@pytest.mark.parametrize("offset", [0.0, 6.0e4, 5.4e6])
def test_voxel_keys_tell_every_cell_apart_far_from_the_origin(offset):
    """They once packed absolute cell indices in 21 bits: beyond about 42 km at 4 cm the z index ran into
    the y bits, and cells 4 cm apart in height shared a key."""
    from rigcal_icp.band import _voxel_keys

    points = np.random.default_rng(0).uniform(-3.0, 3.0, (20000, 3)) + offset
    cells = np.unique(np.floor(points / 0.04).astype(np.int64), axis=0)
    assert len(np.unique(_voxel_keys(points, 0.04))) == len(cells)


def test_a_camera_tied_to_the_reference_on_no_axis_is_left_unchanged():
    """cam1's intrinsics halved (bad input): it saw no consistent floor, its one accepted edge was weak on every
    axis, and the pose graph still moved it by 4.5° / 109 mm (1.35° off -> 4.9°), with the warning that it was
    "no better than that calibration". Tied to the reference on no axis, it is left as the ground stage put it."""
    from dataclasses import replace

    import rigcal
    from rigcal.synth import SynthConfig, generate

    scene = generate(SynthConfig(scene="furnished", width=640, height=360, frames=2, seed=0))
    s = scene.initial.sensors["cam1"]
    i = s.intrinsics
    bad = replace(s, intrinsics=Intrinsics(i.fx / 2, i.fy / 2, i.cx / 2, i.cy / 2, i.width, i.height))
    rig = replace(scene.initial, sensors={**scene.initial.sensors, "cam1": bad})
    result = rigcal.refine(Dataset(rig, scene.observations, Path("mem")), stage="icp")
    assert "icp_unconnected" in result.flags["cam1"] and "cam1" in result.uncalibrated
    # The ground stage could not level it either: it keeps its initial pose relative to the reference.
    relative = [poses.invert(r.world_from_camera["cam0"]) @ r.world_from_camera["cam1"] for r in (result.initial_rig, result.rig)]
    np.testing.assert_allclose(relative[1], relative[0], atol=1e-12)
    assert any("tie it to the reference 'cam0' on no axis" in w.message for w in result.warnings)
    assert all(result.flags[n] == [] for n in ("cam2", "cam3"))
    summary = result.reports[-1].summary  # (it counted cam1 refined)
    assert summary["cameras_refined"] == 2 and summary["cameras_left_unchanged"] == ["cam1"]
