"""Pose graph over the rig: every camera a node, the reference fixed.

Why not Open3D's ``PoseGraph``: it cannot carry a per-node pitch/roll prior
(the ground stage's gravity alignment would be free to drift), its
information matrices are taken as given in a camera frame with no notion of a
direction an edge does not observe, and its line process only down-weights
edges marked uncertain and *deletes* pruned edges from the result. This is a
small Levenberg-Marquardt solver of its own, in numpy, over the 6-DOF tangent.

Node update (decoupled, world axes, about the camera centre)::

    R ← exp(r)·R,   o ← o + t          (o = camera centre)

so a node's covariance reads directly as rotation about world x/y/z and
displacement of the camera centre along world x/y/z.

Edge ``i → j`` carries the measured ``j_from_i`` (``Z``), a world point ``c``
(the overlap's centroid) and its information ``Λ`` in the world tangent about
``c``, all as they were when the pair was registered with the target at
``A = world_from_target`` then. Its residual is the misalignment that is left
between the two bands, carried along with the target camera::

    D = A · Z · X_i⁻¹ X_j · A⁻¹,   e = log_c(D)   (zero when the poses agree with Z)

so ``eᵀΛe`` is the quadratic model of the pair's own point-to-plane cost. It
depends only on the relative pose ``X_j⁻¹ X_i``: when both cameras turn
together (a 5° yaw correction of the pair) the directions the pair cannot see
turn with them, instead of staying put in the world and letting a large
unobserved offset (half a metre along a corridor) leak into the observed
directions. Directions an edge cannot see have zero information and exert no
pull.

Robustness: first an innovation test (each edge that closes a loop against
the poses the other edges predict, 99.9 %; the worst offender is cut out and
the test repeated), then least squares and IRLS with a Cauchy (or Huber)
weight on each edge's whitened residual per observable degree of freedom, so
one bad edge in a loop is removed or down-weighted rather than shared out.
The pitch/roll prior (and a height prior, both scaled by ``prior_weight``)
keeps each camera's levelling where the ground stage put it. Directions the
whole graph knows worse than ``solve_max_std_mm`` are not moved at all
(truncated eigen-solve), and a fixed weak damping bounds their reported
uncertainty, so they are flagged rather than invented.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from rigcal import poses

from .config import GraphConfig
from .correction import log_about

UP = np.array([0.0, 1.0, 0.0])
LENGTH_SCALE_M = 1.0  # metres per radian when comparing rotation and translation directions


@dataclass
class Edge:
    source: str
    target: str
    measurement: np.ndarray  # target_from_source (camera j from camera i), 4×4
    information: np.ndarray  # 6×6, world tangent [r, t] about ``center``
    center: np.ndarray  # world point the tangent is taken about
    anchor: np.ndarray | None = None  # world_from_target when measured (None: the target's initial pose in the solve)

    @property
    def dof(self) -> int:
        return int(np.linalg.matrix_rank(self.information, tol=1e-9 * max(np.abs(self.information).max(), 1e-300)))


@dataclass
class GraphResult:
    poses: dict[str, np.ndarray]
    covariance: dict[str, np.ndarray]  # per solved node, 6×6 in [r, t] (rad, m)
    edge_weights: list[float]  # robust weight of each edge at the solution (1 = fully trusted)
    edge_chi2: list[float]  # whitened residual per observable dof at the solution
    solved: list[str]
    unconnected: list[str]
    iterations: int
    converged: bool
    cost: float = 0.0
    history: list[float] = field(default_factory=list)
    joint: dict = field(default_factory=dict, repr=False)  # (m, n) → 6×6 cross-covariance of solved nodes
    rejected: list[int] = field(default_factory=list)  # edges the consistency test removed (indices into ``edges``)
    innovation: list[float] = field(default_factory=list)  # per edge: χ² against the rest of the graph / its 99.9 % quantile


def connected_to(reference: str, names: list[str], edges: list[Edge]) -> set[str]:
    """Cameras reachable from ``reference`` through ``edges``."""
    adjacency: dict[str, set[str]] = {n: set() for n in names}
    for e in edges:
        adjacency[e.source].add(e.target)
        adjacency[e.target].add(e.source)
    seen = {reference}
    queue = deque([reference])
    while queue:
        for nxt in adjacency[queue.popleft()]:
            if nxt not in seen:
                seen.add(nxt)
                queue.append(nxt)
    return seen


def _jl_inv(phi: np.ndarray) -> np.ndarray:
    """Inverse left Jacobian of SO(3)."""
    theta = float(np.linalg.norm(phi))
    k = poses.hat(phi)
    if theta < 1e-6:
        return np.eye(3) - 0.5 * k + k @ k / 12.0
    coef = 1.0 / theta**2 - (1.0 + np.cos(theta)) / (2.0 * theta * np.sin(theta))
    return np.eye(3) - 0.5 * k + coef * k @ k


def _update(pose: np.ndarray, xi: np.ndarray) -> np.ndarray:
    out = pose.copy()
    out[:3, :3] = poses.so3_exp(xi[:3]) @ pose[:3, :3]
    out[:3, 3] = pose[:3, 3] + xi[3:]
    return out


def _misalignment(edge: Edge, xi: np.ndarray, xj: np.ndarray) -> np.ndarray:
    """``D = A·Z·X_i⁻¹·X_j·A⁻¹``: what is left between the two bands, in the frame the edge was measured in."""
    return edge.anchor @ edge.measurement @ poses.invert(xi) @ xj @ poses.invert(edge.anchor)


def edge_residual(edge: Edge, xi: np.ndarray, xj: np.ndarray) -> np.ndarray:
    return log_about(_misalignment(edge, xi, xj), edge.center)


def edge_jacobians(edge: Edge, xi: np.ndarray, xj: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Residual and its Jacobians w.r.t. the updates of node i and node j.

    A node update ``U`` (rotation ``r`` about the camera centre ``o``, then
    ``t``) enters as ``D·V_i⁻¹·V_j`` with ``V = Q·U·Q⁻¹``, ``Q = A·X_j⁻¹``: a
    rotation ``R_Q·r`` about ``Q·o`` and a shift ``R_Q·t``.
    """
    d = _misalignment(edge, xi, xj)
    e = log_about(d, edge.center)
    q = edge.anchor @ poses.invert(xj)
    rq, rd = q[:3, :3], d[:3, :3]
    jr = _jl_inv(-e[:3])  # inverse right Jacobian of SO(3)
    oi = rq @ xi[:3, 3] + q[:3, 3]
    oj = edge.anchor[:3, 3]
    ji = np.zeros((6, 6))
    jj = np.zeros((6, 6))
    ji[:3, :3] = -jr @ rq
    ji[3:, :3] = rd @ poses.hat(edge.center - oi) @ rq
    ji[3:, 3:] = -rd @ rq
    jj[:3, :3] = jr @ rq
    jj[3:, :3] = -rd @ poses.hat(edge.center - oj) @ rq
    jj[3:, 3:] = rd @ rq
    return e, ji, jj


def tilt_residual(pose: np.ndarray, initial: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """How far the camera's original up vector has tipped in the world (≈ [rx, rz]), and its Jacobian."""
    w = pose[:3, :3] @ initial[:3, :3].T @ UP
    e = np.array([w[2], -w[0]])
    dw = -poses.hat(w)  # d w / d r
    jac = np.zeros((2, 6))
    jac[0, :3] = dw[2]
    jac[1, :3] = -dw[0]
    return e, jac


def _robust_weight(kind: str, chi: float, scale: float) -> float:
    if kind == "cauchy":
        return 1.0 / (1.0 + (chi / scale) ** 2)
    if kind == "huber":
        return 1.0 if chi <= scale else scale / chi
    return 1.0


def _solve(
    initial: dict[str, np.ndarray],
    reference: str,
    edges: list[Edge],
    config: GraphConfig,
    prior_scale: dict[str, float] | None = None,
    start: dict[str, np.ndarray] | None = None,
) -> GraphResult:
    """One robust solve. The priors refer to ``initial``; iterations start from ``start`` (default: ``initial``)."""
    names = list(initial)
    reach = connected_to(reference, names, edges)
    gauge = config.reference == "gauge"
    free = [n for n in names if n in reach and (gauge or n != reference)]
    unconnected = [n for n in names if n not in reach]
    used = [e for e in edges if e.source in reach and e.target in reach]
    col = {n: 6 * k for k, n in enumerate(free)}
    size = 6 * len(free)
    x = {n: np.array(p, dtype=float) for n, p in (start or initial).items()}
    if not free:
        return GraphResult(x, {}, [1.0] * len(edges), [0.0] * len(edges), [], unconnected, 0, True)

    prior_info = config.prior_weight / np.radians(config.prior_std_deg) ** 2
    height_info = config.prior_weight / (config.height_prior_std_mm / 1000.0) ** 2
    anchor_info = 1e12  # the reference's yaw and horizontal position: the gauge of the problem
    stay = np.r_[np.full(3, 1.0 / np.radians(config.unobserved_rotation_deg) ** 2), np.full(3, 1.0 / config.unobserved_translation_m**2)]
    dofs = [max(e.dof, 1) for e in used]

    def chis(state: dict[str, np.ndarray]) -> list[float]:
        out = []
        for e, dof in zip(used, dofs):
            r = edge_residual(e, state[e.source], state[e.target])
            out.append(float(np.sqrt(max(r @ e.information @ r, 0.0) / dof)))
        return out

    def system(state: dict[str, np.ndarray], weights: list[float], linearise: bool = True):
        a = np.zeros((size, size))
        g = np.zeros(size)
        cost = 0.0
        for e, w in zip(used, weights):
            if not linearise:  # the cost alone (trial steps): no Jacobians
                r = edge_residual(e, state[e.source], state[e.target])
                cost += w * float(r @ e.information @ r)
                continue
            r, ji, jj = edge_jacobians(e, state[e.source], state[e.target])
            info = w * e.information
            cost += float(r @ info @ r)
            blocks = []
            if e.source in col:
                blocks.append((col[e.source], ji))
            if e.target in col:
                blocks.append((col[e.target], jj))
            for ca, ja in blocks:
                g[ca : ca + 6] += ja.T @ info @ r
                for cb, jb in blocks:
                    a[ca : ca + 6, cb : cb + 6] += ja.T @ info @ jb
        for n in free:
            c = col[n]
            p_info = prior_info * (1.0 if prior_scale is None else prior_scale.get(n, 1.0))
            if p_info > 0:
                r, jac = tilt_residual(state[n], initial[n])
                cost += p_info * float(r @ r)
                g[c : c + 6] += p_info * jac.T @ r
                a[c : c + 6, c : c + 6] += p_info * jac.T @ jac
            if p_info > 0:
                dy = state[n][1, 3] - initial[n][1, 3]
                h_info = height_info * p_info / prior_info
                cost += h_info * dy * dy
                g[c + 4] += h_info * dy
                a[c + 4, c + 4] += h_info
            if n == reference:
                rot = poses.so3_log(state[n][:3, :3] @ initial[n][:3, :3].T)
                anchor = np.array([rot[1], state[n][0, 3] - initial[n][0, 3], state[n][2, 3] - initial[n][2, 3]])
                cost += anchor_info * float(anchor @ anchor)
                for k, idx in enumerate((1, 3, 5)):
                    g[c + idx] += anchor_info * anchor[k]
                    a[c + idx, c + idx] += anchor_info
            # Fixed damping, not a cost term: it stops steps along directions no
            # edge observes (their gradient is exactly zero) without biasing the
            # solution along the observed ones, and bounds their covariance.
            a[c : c + 6, c : c + 6] += np.diag(stay)
        return a, g, cost

    def cost_of(state, weights) -> float:
        return system(state, weights, linearise=False)[2]

    weights = [1.0] * len(used)
    unit = np.tile([LENGTH_SCALE_M] * 3 + [1.0] * 3, len(free))  # radians → metres at 1 m, for comparing directions
    min_information = 1.0 / (config.solve_max_std_mm / 1000.0) ** 2
    lam = 1e-4
    converged = False
    robust_phase = config.robust == "none"
    history: list[float] = []
    it = 0
    for it in range(1, config.max_iterations + 1):
        if robust_phase and config.robust != "none":
            weights = [_robust_weight(config.robust, c, config.robust_scale) for c in chis(x)]
        a, g, cost = system(x, weights)
        history.append(cost)
        step = None
        # Directions the whole graph knows worse than ``solve_max_std_mm`` are not moved at all
        # (truncated eigen-solve): a tiny inconsistency elsewhere must not push a camera a metre
        # along a corridor that no edge can see.
        eigval, eigvec = np.linalg.eigh(a / unit[:, None] / unit[None, :])
        kept = eigval >= min_information
        vk, wk = eigvec[:, kept], eigval[kept]
        gk = vk.T @ (g / unit)
        for _ in range(10):
            trial_step = -(vk @ (gk / (wk * (1.0 + lam)))) / unit
            trial = dict(x)
            for n in free:
                trial[n] = _update(x[n], trial_step[col[n] : col[n] + 6])
            if cost_of(trial, weights) <= cost * (1.0 + 1e-12):
                x = trial
                step = trial_step
                lam = max(lam / 10.0, 1e-9)
                break
            lam *= 10.0
        small = step is None or (np.max(np.abs(step.reshape(-1, 6)[:, :3])) < 1e-10 and np.max(np.abs(step.reshape(-1, 6)[:, 3:])) < 1e-9)
        if small:
            if robust_phase:
                converged = True
                break
            robust_phase = True
    if config.robust != "none":
        weights = [_robust_weight(config.robust, c, config.robust_scale) for c in chis(x)]
    a, _, cost = system(x, weights)
    cov_all = np.linalg.inv(a)
    covariance = {n: cov_all[col[n] : col[n] + 6, col[n] : col[n] + 6] for n in free}
    joint = {(m, n): cov_all[col[m] : col[m] + 6, col[n] : col[n] + 6] for m in free for n in free}
    final_chi = chis(x)
    by_edge = {id(e): (w, c) for e, w, c in zip(used, weights, final_chi)}
    edge_weights = [by_edge.get(id(e), (0.0, float("nan")))[0] for e in edges]
    edge_chi = [by_edge.get(id(e), (0.0, float("nan")))[1] for e in edges]
    return GraphResult(x, covariance, edge_weights, edge_chi, free, unconnected, it, converged, cost, history, joint)


# 99.9 % quantiles of χ² with 1..6 degrees of freedom.
CHI2_999 = {1: 10.83, 2: 13.82, 3: 16.27, 4: 18.47, 5: 20.52, 6: 22.46}


def surprise(previous: GraphResult, poses_now: dict[str, np.ndarray]) -> dict[str, float]:
    """Per camera solved in ``previous``: how far ``poses_now`` moved it, as χ² against ``previous``'s
    covariance over the 99.9 % quantile (> 1: beyond what ``previous`` left uncertain)."""
    out = {}
    for name in previous.solved:
        before, after = previous.poses[name], poses_now[name]
        delta = np.r_[poses.so3_log(after[:3, :3] @ before[:3, :3].T), after[:3, 3] - before[:3, 3]]
        out[name] = float(delta @ np.linalg.solve(previous.covariance[name], delta)) / CHI2_999[6]
    return out


def innovation(edge: Edge, rest: GraphResult) -> float:
    """χ² of an edge against the poses the other edges predict, over its 99.9 % quantile (> 1: inconsistent).

    The residual's covariance is the edge's own plus what the rest of the graph
    leaves uncertain in the relative pose, both restricted to the directions
    the edge observes.
    """
    xi, xj = rest.poses[edge.source], rest.poses[edge.target]
    r, ji, jj = edge_jacobians(edge, xi, xj)
    zero = np.zeros((6, 6))

    def block(m, n):
        return rest.joint.get((m, n), zero)

    pred = ji @ block(edge.source, edge.source) @ ji.T + jj @ block(edge.target, edge.target) @ jj.T
    pred += ji @ block(edge.source, edge.target) @ jj.T + jj @ block(edge.target, edge.source) @ ji.T
    w, v = np.linalg.eigh(edge.information)
    seen = w > 1e-9 * max(w.max(), 1e-300)
    v = v[:, seen]
    cov = np.diag(1.0 / w[seen]) + v.T @ pred @ v
    rr = v.T @ r
    chi2 = float(rr @ np.linalg.solve(cov, rr))
    return chi2 / CHI2_999[int(seen.sum())]


def solve(
    initial: dict[str, np.ndarray],
    reference: str,
    edges: list[Edge],
    config: GraphConfig,
    prior_scale: dict[str, float] | None = None,
    start: dict[str, np.ndarray] | None = None,
) -> GraphResult:
    """Solve the graph; cameras not connected to ``reference`` stay as they were.

    With ``config.consistency_test`` every edge that closes a loop is checked
    against the poses the other edges predict (an innovation test at 99.9 %);
    the most inconsistent one is removed and the test repeated, so a bad edge
    is cut out before it is averaged in. Then one robust (IRLS) solve.
    ``prior_scale`` (default 1 for every camera) scales the pitch/roll prior
    per camera, e.g. 0 for a camera the ground stage could not level. The
    priors refer to ``initial``; the iterations start from ``start`` (default
    ``initial``), e.g. the previous round's solution.
    """
    edges = [e if e.anchor is not None else replace(e, anchor=initial[e.target]) for e in edges]
    active = list(range(len(edges)))
    rejected: list[int] = []
    scores = [float("nan")] * len(edges)
    names = list(initial)
    quick = config.model_copy(update={"robust": "none", "max_iterations": 15})
    while config.consistency_test and len(active) > 1:
        base = _solve(initial, reference, [edges[k] for k in active], quick, prior_scale, start)
        worst, worst_score = None, 1.0
        for k in active:
            others = [edges[m] for m in active if m != k]
            e = edges[k]
            reach = connected_to(e.source, names, others)
            if e.target not in reach:
                continue  # no loop through this edge: nothing to test it against
            rest = _solve(initial, reference, others, quick, prior_scale, start=base.poses)
            scores[k] = innovation(e, rest)
            if scores[k] > worst_score:
                worst, worst_score = k, scores[k]
        if worst is None:
            break
        active.remove(worst)
        rejected.append(worst)
    result = _solve(initial, reference, [edges[k] for k in active], config, prior_scale, start)
    weights = [0.0] * len(edges)
    chis = [float("nan")] * len(edges)
    for k, w, c in zip(active, result.edge_weights, result.edge_chi2):
        weights[k], chis[k] = w, c
    result.edge_weights, result.edge_chi2 = weights, chis
    result.rejected, result.innovation = rejected, scores
    return result
