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
the test repeated). What the other edges predict is taken from one
linearisation of the whole graph, with the edge's own terms subtracted from
the normal equations, instead of solving the graph again without each edge
(the same scores to within 1 %, tested; a 12-camera rig's pose graph went from
about 5.5 s to 0.6 s); the worst edge and its near-ties are then scored by
solving again without each, so that the order of near-ties is exact. Then
least squares and IRLS with a Cauchy (or Huber) weight on each edge's
whitened residual per observable degree of freedom, so one bad edge in a loop
is removed or down-weighted rather than shared out.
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
_AXES = np.eye(6)  # rows select components of a node update [r, t]
ANCHOR_INFO = 1e12  # gauge mode: the reference's yaw and horizontal position, held at their initial values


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


class _Problem:
    """The normal equations of one graph: the free nodes' columns, the priors and the edges in use.

    The priors refer to ``initial``; cameras not connected to ``reference`` are left out.
    """

    def __init__(self, initial, reference, edges, config: GraphConfig, prior_scale=None):
        names = list(initial)
        reach = connected_to(reference, names, edges)
        gauge = config.reference == "gauge"
        self.initial, self.reference, self.config = initial, reference, config
        self.names = names
        self.free = [n for n in names if n in reach and (gauge or n != reference)]
        self.unconnected = [n for n in names if n not in reach]
        self.used_index = [k for k, e in enumerate(edges) if e.source in reach and e.target in reach]
        self.used = [edges[k] for k in self.used_index]
        self.col = {n: 6 * k for k, n in enumerate(self.free)}
        self.size = 6 * len(self.free)
        self.dofs = [max(e.dof, 1) for e in self.used]
        tilt_var, _, height_var = config.levelling_variance
        self.prior_info = config.prior_weight / tilt_var
        self.height_info = config.prior_weight / height_var
        self.prior_scale = prior_scale or {}
        self.stay = np.r_[
            np.full(3, 1.0 / np.radians(config.unobserved_rotation_deg) ** 2), np.full(3, 1.0 / config.unobserved_translation_m**2)
        ]
        self.unit = np.tile([LENGTH_SCALE_M] * 3 + [1.0] * 3, len(self.free))  # radians → metres at 1 m, for comparing directions
        self.min_information = 1.0 / (config.solve_max_std_mm / 1000.0) ** 2

    def chis(self, state: dict[str, np.ndarray]) -> list[float]:
        out = []
        for e, dof in zip(self.used, self.dofs):
            r = edge_residual(e, state[e.source], state[e.target])
            out.append(float(np.sqrt(max(r @ e.information @ r, 0.0) / dof)))
        return out

    def blocks(self, edge: Edge, ji: np.ndarray, jj: np.ndarray) -> list[tuple[int, np.ndarray]]:
        """(column, Jacobian) of the edge's ends that are free."""
        return [(self.col[n], j) for n, j in ((edge.source, ji), (edge.target, jj)) if n in self.col]

    def linearise(self, state: dict[str, np.ndarray]) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        return [edge_jacobians(e, state[e.source], state[e.target]) for e in self.used]

    def system(self, state, weights, terms=None):
        """``(A, g, cost)`` at ``state``; ``terms`` from :meth:`linearise` (computed when not given)."""
        a = np.zeros((self.size, self.size))
        g = np.zeros(self.size)
        cost = 0.0
        for e, w, (r, ji, jj) in zip(self.used, weights, terms or self.linearise(state)):
            info = w * e.information
            cost += float(r @ info @ r)
            blocks = self.blocks(e, ji, jj)
            for ca, ja in blocks:
                g[ca : ca + 6] += ja.T @ info @ r
                for cb, jb in blocks:
                    a[ca : ca + 6, cb : cb + 6] += ja.T @ info @ jb
        for n in self.free:
            c = self.col[n]
            for info, r, jac in self._priors(n, state[n]):
                cost += info * float(r @ r)
                g[c : c + 6] += info * jac.T @ r
                a[c : c + 6, c : c + 6] += info * jac.T @ jac
            # Fixed damping, not a cost term: it stops steps along directions no
            # edge observes (their gradient is exactly zero) without biasing the
            # solution along the observed ones, and bounds their covariance.
            a[c : c + 6, c : c + 6] += np.diag(self.stay)
        return a, g, cost

    def cost(self, state, weights) -> float:
        """The cost alone (trial steps): no edge Jacobians."""
        total = 0.0
        for e, w in zip(self.used, weights):
            r = edge_residual(e, state[e.source], state[e.target])
            total += w * float(r @ e.information @ r)
        for n in self.free:
            total += sum(info * float(r @ r) for info, r, _ in self._priors(n, state[n]))
        return total

    def _priors(self, name: str, pose: np.ndarray) -> list[tuple[float, np.ndarray, np.ndarray]]:
        """(information, residual, Jacobian w.r.t. the node update) of each prior on one camera:
        its pitch/roll and height (scaled per camera), and in gauge mode the reference's yaw and XZ."""
        out = []
        p_info = self.prior_info * self.prior_scale.get(name, 1.0)
        if p_info > 0:
            out.append((p_info, *tilt_residual(pose, self.initial[name])))
            out.append((self.height_info * p_info / self.prior_info, np.array([pose[1, 3] - self.initial[name][1, 3]]), _AXES[[4]]))
        if name == self.reference:
            out.append((ANCHOR_INFO, self._anchor(pose), _AXES[[1, 3, 5]]))
        return out

    def _anchor(self, pose: np.ndarray) -> np.ndarray:
        """The reference's yaw and horizontal position against its initial pose (gauge mode)."""
        start = self.initial[self.reference]
        rot = poses.so3_log(pose[:3, :3] @ start[:3, :3].T)
        return np.array([rot[1], pose[0, 3] - start[0, 3], pose[2, 3] - start[2, 3]])

    def step(self, a: np.ndarray, g: np.ndarray, lam: float = 0.0) -> np.ndarray:
        """Damped Gauss-Newton step. Directions the whole graph knows worse than
        ``solve_max_std_mm`` are not moved at all (truncated eigen-solve): a tiny
        inconsistency elsewhere must not push a camera a metre along a corridor
        that no edge can see."""
        unit = self.unit
        eigval, eigvec = np.linalg.eigh(a / unit[:, None] / unit[None, :])
        kept = eigval >= self.min_information
        vk, wk = eigvec[:, kept], eigval[kept]
        return -(vk @ ((vk.T @ (g / unit)) / (wk * (1.0 + lam)))) / unit

    def moved(self, state, step):
        out = dict(state)
        for n in self.free:
            out[n] = _update(state[n], step[self.col[n] : self.col[n] + 6])
        return out

    def leave_one_out(self, state: dict[str, np.ndarray]) -> list[float]:
        """Each edge's innovation (see :func:`innovation_ratio`) against the poses the
        other edges predict, from one linearisation at ``state`` (a solution with
        every edge): the rest's solution is one Gauss-Newton step from ``state``
        without the edge, its covariance the inverse of the rest's normal matrix.
        NaN for an edge that closes no loop."""
        terms = self.linearise(state)
        a, g, _ = self.system(state, [1.0] * len(self.used), terms)
        out = []
        for k, (e, (r, ji, jj)) in enumerate(zip(self.used, terms)):
            others = self.used[:k] + self.used[k + 1 :]
            if e.target not in connected_to(e.source, self.names, others):
                out.append(float("nan"))  # no loop through this edge: nothing to test it against
                continue
            blocks = self.blocks(e, ji, jj)
            a_rest, g_rest = a.copy(), g.copy()
            for ca, ja in blocks:
                g_rest[ca : ca + 6] -= ja.T @ e.information @ r
                for cb, jb in blocks:
                    a_rest[ca : ca + 6, cb : cb + 6] -= ja.T @ e.information @ jb
            dx = self.step(a_rest, g_rest)
            cov = np.linalg.inv(a_rest)
            predicted = r + sum(ja @ dx[ca : ca + 6] for ca, ja in blocks)
            spread = sum(ja @ cov[ca : ca + 6, cb : cb + 6] @ jb.T for ca, ja in blocks for cb, jb in blocks)
            out.append(innovation_ratio(e.information, predicted, spread if blocks else np.zeros((6, 6))))
        return out


def _solve(
    initial: dict[str, np.ndarray],
    reference: str,
    edges: list[Edge],
    config: GraphConfig,
    prior_scale: dict[str, float] | None = None,
    start: dict[str, np.ndarray] | None = None,
) -> GraphResult:
    """One robust solve. The priors refer to ``initial``; iterations start from ``start`` (default: ``initial``)."""
    problem = _Problem(initial, reference, edges, config, prior_scale)
    free, col = problem.free, problem.col
    x = {n: np.array(p, dtype=float) for n, p in (start or initial).items()}
    if not free:
        return GraphResult(x, {}, [1.0] * len(edges), [0.0] * len(edges), [], problem.unconnected, 0, True)

    weights = [1.0] * len(problem.used)
    lam = 1e-4
    converged = False
    robust_phase = config.robust == "none"
    history: list[float] = []
    it = 0
    for it in range(1, config.max_iterations + 1):
        if robust_phase and config.robust != "none":
            weights = [_robust_weight(config.robust, c, config.robust_scale) for c in problem.chis(x)]
        a, g, cost = problem.system(x, weights)
        history.append(cost)
        step = None
        for _ in range(10):
            trial_step = problem.step(a, g, lam)
            trial = problem.moved(x, trial_step)
            if problem.cost(trial, weights) <= cost * (1.0 + 1e-12):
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
        weights = [_robust_weight(config.robust, c, config.robust_scale) for c in problem.chis(x)]
    a, _, cost = problem.system(x, weights)
    cov_all = np.linalg.inv(a)
    covariance = {n: cov_all[col[n] : col[n] + 6, col[n] : col[n] + 6] for n in free}
    joint = {(m, n): cov_all[col[m] : col[m] + 6, col[n] : col[n] + 6] for m in free for n in free}
    edge_weights = [0.0] * len(edges)
    edge_chi = [float("nan")] * len(edges)
    for k, w, c in zip(problem.used_index, weights, problem.chis(x)):
        edge_weights[k], edge_chi[k] = w, c
    return GraphResult(x, covariance, edge_weights, edge_chi, free, problem.unconnected, it, converged, cost, history, joint)


LEVELLED_AXES = np.array([0, 2, 4])  # rx, rz, ty of the [r, t] tangent: what the ground stage levels


def relative_covariance(result: GraphResult, reference: str, levelling: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Each solved camera's covariance relative to the reference, with both cameras' levelling error in it.

    ``levelling[name]`` holds the variances (rad², rad², m²) of rx, rz and ty
    the ground stage levelled the camera to; a camera it could not level has
    none. A camera's depth bias tilts and lifts the floor it sees, so the
    ground stage levels it on a floor that is off by that bias, and the edges,
    which compare the same floors, find the bands in agreement: on the bench's
    108 synthetic cameras, each relative rx/rz error is the difference of the
    two cameras' levelling errors to 0.001°, and each relative ty error that
    difference plus the reference's tilt times the distance to 0.1 mm. The
    graph's own covariance holds the reference fixed and lets the edges
    narrow the tilt below the levelling, so a levelled camera's rx, rz, ty
    variances are floored at its levelling and the reference's levelling is
    added, carried to the camera by the lever arm: the camera's error relative
    to the reference is ``x - L·x_ref`` with ``L = [[I, 0], [-[d]×, I]]`` (a
    tilt ``r`` of the reference about its centre moves the camera, ``d`` away,
    by ``r × d`` relative to it). In 'gauge' mode the graph solved the
    reference's levelling along with the rest: its joint covariance with the
    camera is used, the reference's own block floored the same way.
    """
    def floored(cov: np.ndarray, name: str) -> np.ndarray:
        out = cov.copy()
        if name in levelling:
            out[LEVELLED_AXES, LEVELLED_AXES] = np.maximum(np.diag(cov)[LEVELLED_AXES], levelling[name])
        return out

    gauge = reference in result.solved  # 'gauge' mode: the graph solved the reference's levelling too
    ref_cov = floored(result.covariance[reference] if gauge else np.zeros((6, 6)), reference)
    origin = result.poses[reference][:3, 3]
    out = {}
    for name in result.solved:
        if name == reference:
            out[name] = result.covariance[name]  # gauge mode: its own levelling, as the graph solved it
            continue
        lever = np.eye(6)
        lever[3:, :3] = -poses.hat(result.poses[name][:3, 3] - origin)
        cross = result.joint[(name, reference)] @ lever.T if gauge else np.zeros((6, 6))
        out[name] = floored(result.covariance[name], name) + lever @ ref_cov @ lever.T - cross - cross.T
    return out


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


def innovation_ratio(information: np.ndarray, residual: np.ndarray, spread: np.ndarray) -> float:
    """χ² of an edge's residual over its 99.9 % quantile (> 1: inconsistent).

    The residual's covariance is the edge's own plus ``spread``, what the rest
    of the graph leaves uncertain in the relative pose, both restricted to the
    directions the edge observes.
    """
    w, v = np.linalg.eigh(information)
    seen = w > 1e-9 * max(w.max(), 1e-300)
    v = v[:, seen]
    cov = np.diag(1.0 / w[seen]) + v.T @ spread @ v
    rr = v.T @ residual
    return float(rr @ np.linalg.solve(cov, rr)) / CHI2_999[int(seen.sum())]


NEAR_TIE = 0.8  # linearised innovations within this fraction of the worst are checked by solving again


def innovation_without(
    edge: Edge,
    others: list[Edge],
    initial: dict[str, np.ndarray],
    reference: str,
    config: GraphConfig,
    prior_scale: dict[str, float] | None,
    start: dict[str, np.ndarray],
) -> float:
    """The edge's innovation (:func:`innovation_ratio`) against the graph of ``others`` solved from ``start``."""
    rest = _solve(initial, reference, others, config, prior_scale, start)
    r, ji, jj = edge_jacobians(edge, rest.poses[edge.source], rest.poses[edge.target])
    ends = [(n, j) for n, j in ((edge.source, ji), (edge.target, jj)) if n in rest.solved]
    spread = sum((ja @ rest.joint[(m, n)] @ jb.T for m, ja in ends for n, jb in ends), np.zeros((6, 6)))
    return innovation_ratio(edge.information, r, spread)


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
    against the poses the other edges predict (an innovation test at 99.9 %,
    :meth:`_Problem.leave_one_out`); the most inconsistent one is removed and
    the test repeated, so a bad edge is cut out before it is averaged in. Then one robust (IRLS) solve.
    ``prior_scale`` (default 1 for every camera) scales the pitch/roll prior
    per camera, e.g. 0 for a camera the ground stage could not level. The
    priors refer to ``initial``; the iterations start from ``start`` (default
    ``initial``), e.g. the previous round's solution.
    """
    edges = [e if e.anchor is not None else replace(e, anchor=initial[e.target]) for e in edges]
    active = list(range(len(edges)))
    rejected: list[int] = []
    scores = [float("nan")] * len(edges)
    quick = config.model_copy(update={"robust": "none", "max_iterations": 15})
    while config.consistency_test and len(active) > 1:
        kept = [edges[k] for k in active]
        base = _solve(initial, reference, kept, quick, prior_scale, start)
        problem = _Problem(initial, reference, kept, quick, prior_scale)
        for m, score in zip(problem.used_index, problem.leave_one_out(base.poses)):
            scores[active[m]] = score
        flagged = sorted((k for k in active if scores[k] > 1.0), key=lambda k: -scores[k])
        if not flagged:
            break
        # The linearisation ranks the edges; the worst and its near-ties (real rooms
        # have them) are decided by solving the graph again without each of them,
        # all flagged edges when none of those is inconsistent after all.
        near = [k for k in flagged if scores[k] >= NEAR_TIE * scores[flagged[0]]]
        for group in (near, flagged[len(near) :]):
            for k in group:
                others = [edges[m] for m in active if m != k]
                scores[k] = innovation_without(edges[k], others, initial, reference, quick, prior_scale, base.poses)
            if any(scores[k] > 1.0 for k in group):
                break
        worst = max(flagged, key=lambda k: scores[k])
        if not scores[worst] > 1.0:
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
