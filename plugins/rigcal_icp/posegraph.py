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
keeps each camera's levelling where the ground stage put it. Each camera's
yaw and horizontal position, the reference's too, have the initial
calibration's accuracy as a prior (:class:`Priors`): the graph is solved for
the whole rig and then carried back onto the reference (:func:`carry_back`),
so the reference stays where it was and a direction no edge observes rests on
the initial calibration of all the cameras rather than on the reference's
alone (whose own yaw error, held, reaches a camera 10 m away as half a metre).
Directions the whole graph knows worse than ``solve_max_std_mm`` are not moved
at all (truncated eigen-solve), and a fixed weak damping bounds their reported
uncertainty; what the edges alone tie to the reference (``GraphResult.tied``)
decides which directions are flagged.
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
ANCHOR_INFO = 1e12  # what the reference holds: all of it ('fixed'), or its yaw and XZ with no initial prior ('gauge')
LEVELLED_AXES = np.array([0, 2, 4])  # rx, rz, ty of the [r, t] tangent: what the ground stage levels
YAW_XZ = np.array([1, 3, 5])  # ry, tx, tz: what only the edges and the initial calibration know


@dataclass(frozen=True)
class Priors:
    """What the graph knows of each camera besides the edges.

    ``levelling_scale`` scales the pitch/roll/height prior per camera (default
    1; 0 for a camera the ground stage could not level). ``initial_std``
    (radians, metres) is the initial calibration's per-camera accuracy in yaw
    and horizontal position, the reference's too: every camera gets that prior
    and the solved rig is carried back onto the reference afterwards. ``None``
    holds the reference's yaw and position exactly instead, and leaves a
    direction no edge observes where each camera's own initial pose put it in
    the world, which carries the reference's own initial yaw error out to every
    camera whose position along it no edge ties (6-camera corridor from
    3°/10 cm: 640 mm at 8 m).
    """

    levelling_scale: dict[str, float] = field(default_factory=dict)
    initial_std: tuple[float, float] | None = None
    # Where that prior holds a camera's yaw and horizontal position when it is not the pose the graph refers to
    # (a run started elsewhere than the initial calibration): the initial calibration, levelled like the rest.
    held: dict[str, np.ndarray] = field(default_factory=dict)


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
    tied: dict = field(default_factory=dict, repr=False)  # per solved node: ``covariance`` without the initial calibration's prior
    # Cameras whose levelling the consistency test took out (levelled by their edges instead), with its innovation
    # (χ² over the 99.9 % quantile); and those inconsistent that too few others were left to judge (kept).
    unlevelled: dict[str, float] = field(default_factory=dict)
    disputed: dict[str, float] = field(default_factory=dict)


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


def _yaw_xz(pose: np.ndarray, start: np.ndarray) -> np.ndarray:
    """A camera's yaw and horizontal position against ``start``."""
    rot = poses.so3_log(pose[:3, :3] @ start[:3, :3].T)
    return np.array([rot[1], pose[0, 3] - start[0, 3], pose[2, 3] - start[2, 3]])


def carry_back(moved: np.ndarray, start: np.ndarray) -> np.ndarray:
    """The turn about world +Y and horizontal shift (``world_from_world``) that brings ``moved``'s heading and
    horizontal position back to ``start``'s; it keeps every camera's levelling and height."""
    m = start[:3, :3] @ moved[:3, :3].T
    psi = np.arctan2(m[0, 2] - m[2, 0], m[0, 0] + m[2, 2])
    out = np.eye(4)
    out[:3, :3] = poses.so3_exp(np.array([0.0, psi, 0.0]))
    shift = start[:3, 3] - out[:3, :3] @ moved[:3, 3]
    out[[0, 2], 3] = shift[[0, 2]]
    return out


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

    def __init__(self, initial, reference, edges, config: GraphConfig, priors: Priors | None = None):
        names = list(initial)
        reach = connected_to(reference, names, edges)
        self.initial, self.reference, self.config = initial, reference, config
        self.names = names
        self.free = [n for n in names if n in reach]  # the reference too: held by its priors, carried back after
        self.unconnected = [n for n in names if n not in reach]
        self.used_index = [k for k, e in enumerate(edges) if e.source in reach and e.target in reach]
        self.used = [edges[k] for k in self.used_index]
        self.col = {n: 6 * k for k, n in enumerate(self.free)}
        self.size = 6 * len(self.free)
        self.dofs = [max(e.dof, 1) for e in self.used]
        tilt_var, _, height_var = config.levelling_variance
        self.prior_info = config.prior_weight / tilt_var
        self.height_info = config.prior_weight / height_var
        priors = priors or Priors()
        self.prior_scale = priors.levelling_scale
        std = priors.initial_std
        self.initial_info = None if std is None else np.array([std[0] ** -2, std[1] ** -2, std[1] ** -2])
        self.held = priors.held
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

    def system(self, state, weights, terms=None, initial_prior=True):
        """``(A, g, cost)`` at ``state``; ``terms`` from :meth:`linearise` (computed when not given).
        ``initial_prior=False``: what the edges and the levelling alone know, the reference's yaw and XZ held."""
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
            for info, r, jac in self._priors(n, state[n], initial_prior):
                cost += float(np.sum(info * r * r))
                g[c : c + 6] += jac.T @ (info * r)
                a[c : c + 6, c : c + 6] += jac.T @ (np.reshape(info, (-1, 1)) * jac)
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
            total += sum(float(np.sum(info * r * r)) for info, r, _ in self._priors(n, state[n]))
        return total

    def _priors(self, name: str, pose: np.ndarray, initial_prior: bool = True) -> list[tuple[np.ndarray | float, np.ndarray, np.ndarray]]:
        """(information, residual, Jacobian w.r.t. the node update) of each prior on one camera: its
        pitch/roll and height (scaled per camera; held exactly for a 'fixed' reference), and its yaw and
        horizontal position (the initial calibration's accuracy; held exactly for the reference without one)."""
        out = []
        start = self.initial[name]
        tilt, tilt_jac = tilt_residual(pose, start)
        height, height_jac = np.array([pose[1, 3] - start[1, 3]]), _AXES[[4]]
        if name == self.reference and self.config.reference == "fixed":
            out += [(ANCHOR_INFO, tilt, tilt_jac), (ANCHOR_INFO, height, height_jac)]
        else:
            scale = self.prior_scale.get(name, 1.0)
            if self.prior_info * scale > 0:
                out += [(self.prior_info * scale, tilt, tilt_jac), (self.height_info * scale, height, height_jac)]
        if self.initial_info is not None and initial_prior:
            out.append((self.initial_info, _yaw_xz(pose, self.held.get(name, start)), _AXES[YAW_XZ]))
        elif name == self.reference:
            out.append((ANCHOR_INFO, _yaw_xz(pose, start), _AXES[YAW_XZ]))
        return out

    def levelled(self) -> list[str]:
        """The free cameras whose levelling the graph holds (the reference's too, when 'fixed')."""
        if not self.prior_info > 0:
            return []
        fixed = self.config.reference == "fixed"
        return [n for n in self.free if (n == self.reference and fixed) or self.prior_scale.get(n, 1.0) > 0]

    def levelling_information(self, name: str) -> np.ndarray:
        """The camera's levelling prior as information on [rx, rz, ty] (a 'fixed' reference's: as if it were a prior)."""
        scale = 1.0 if name == self.reference else self.prior_scale.get(name, 1.0)
        return np.diag([self.prior_info, self.prior_info, self.height_info]) * scale

    def levelling_terms(self, name: str, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The camera's levelling in the normal equations: (information per row, residual [rx, rz, ty], Jacobian 3×6)."""
        (t_info, tilt, tilt_jac), (h_info, height, height_jac) = self._priors(name, pose)[:2]
        return np.array([t_info, t_info, h_info], dtype=float), np.r_[tilt, height], np.vstack([tilt_jac, height_jac])

    def levelling_out(self, state: dict[str, np.ndarray]) -> dict[str, float]:
        """Each levelled camera's levelling (its pitch, roll and height prior) against what the rest of the graph
        predicts, from one linearisation at ``state``, as :meth:`leave_one_out` does for the edges: the innovation
        (:func:`innovation_ratio`) of the levelling, with the prior's own accuracy, against the rest's solution. The
        reference, when 'fixed', is scored as if its levelling were a prior like the others'."""
        a, g, _ = self.system(state, [1.0] * len(self.used))
        out = {}
        for name in self.levelled():
            c = self.col[name]
            info, r, jac = self.levelling_terms(name, state[name])
            a_rest, g_rest = a.copy(), g.copy()
            g_rest[c : c + 6] -= jac.T @ (info * r)
            a_rest[c : c + 6, c : c + 6] -= jac.T @ (info[:, None] * jac)
            dx = self.step(a_rest, g_rest)
            cov = np.linalg.inv(a_rest)[c : c + 6, c : c + 6]
            out[name] = innovation_ratio(self.levelling_information(name), r + jac @ dx[c : c + 6], jac @ cov @ jac.T)
        return out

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
    priors: Priors | None = None,
    start: dict[str, np.ndarray] | None = None,
) -> GraphResult:
    """One robust solve. The priors refer to ``initial``; iterations start from ``start`` (default: ``initial``)."""
    problem = _Problem(initial, reference, edges, config, priors)
    free, col = problem.free, problem.col
    x = {n: np.array(p, dtype=float) for n, p in (start or initial).items()}
    if not problem.used:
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
    edge_weights = [0.0] * len(edges)
    edge_chi = [float("nan")] * len(edges)
    for k, w, c in zip(problem.used_index, weights, problem.chis(x)):
        edge_weights[k], edge_chi[k] = w, c
    cov = _held_by_reference(np.linalg.inv(a), x, problem)
    carry = carry_back(x[reference], initial[reference])
    x = {n: carry @ p if n in col else p for n, p in x.items()}
    solved = free
    if config.reference == "fixed":
        x[reference] = np.array(initial[reference], dtype=float)
        solved = [n for n in free if n != reference]
    covariance = {n: cov[col[n] : col[n] + 6, col[n] : col[n] + 6] for n in solved}
    joint = {(m, n): cov[col[m] : col[m] + 6, col[n] : col[n] + 6] for m in solved for n in solved}
    return GraphResult(x, covariance, edge_weights, edge_chi, solved, problem.unconnected, it, converged, cost, history, joint)


def _tied(problem: _Problem, result: GraphResult) -> dict[str, np.ndarray]:
    """Per solved camera, its covariance from the edges and the levelling alone, the reference's yaw and
    horizontal position held: how well the edges tie it to the reference, without the initial calibration."""
    if not result.solved:
        return {}
    weights = [result.edge_weights[k] for k in problem.used_index]
    a, _, _ = problem.system(result.poses, weights, initial_prior=False)
    inverse = np.linalg.inv(a)
    # Relative to the reference on every axis (x - L·x_ref): in 'gauge' mode the rig's levelling is solved
    # too, and with no levelling prior only the damping bounds it, which is no camera's tie to the
    # reference; the reference itself ('gauge') keeps its own levelling as solved.
    cov = _held_by_reference(inverse, result.poses, problem, axes=np.arange(6))
    block = lambda c, n: c[problem.col[n] : problem.col[n] + 6, problem.col[n] : problem.col[n] + 6]  # noqa: E731
    out = {n: block(cov, n) for n in result.solved if n != problem.reference}
    if problem.reference in result.solved:
        out[problem.reference] = block(_held_by_reference(inverse, result.poses, problem), problem.reference)
    return out


def _lever(d: np.ndarray) -> np.ndarray:
    """``L = [[I, 0], [-[d]×, I]]``: a turn ``r`` of the rig about a point moves a camera ``d`` from it by ``r × d``."""
    lever = np.eye(6)
    lever[3:, :3] = -poses.hat(d)
    return lever


def _held_by_reference(cov: np.ndarray, state: dict[str, np.ndarray], problem: _Problem, axes: np.ndarray = YAW_XZ) -> np.ndarray:
    """The solved rig's covariance once it is carried back onto the reference (:func:`carry_jacobian`)."""
    t = carry_jacobian(state, problem, axes)
    return t @ cov @ t.T


def carry_jacobian(state: dict[str, np.ndarray], problem: _Problem, axes: np.ndarray = YAW_XZ) -> np.ndarray:
    """How the free cameras' updates at ``state`` move them once the rig is carried back onto the
    reference (:func:`carry_back`): each camera's update less the turn about world +Y and horizontal shift
    that undo the reference's, applied about the reference's centre (``x - L·P·x_ref``,
    ``L = [[I, 0], [-[d]×, I]]``, ``P`` selecting the reference's ``axes``, its yaw and XZ), in the world
    axes after the turn."""
    ref, col = problem.reference, problem.col
    held = np.zeros((6, 6))
    held[axes, axes] = 1.0  # P
    turn = np.kron(np.eye(2), carry_back(state[ref], problem.initial[ref])[:3, :3])
    t = np.zeros((problem.size, problem.size))
    origin = state[ref][:3, 3]
    for n in problem.free:
        c, r = col[n], col[ref]
        t[c : c + 6, c : c + 6] = turn
        t[c : c + 6, r : r + 6] -= turn @ _lever(state[n][:3, 3] - origin) @ held
    return t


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
        lever = _lever(result.poses[name][:3, 3] - origin)
        cross = result.joint[(name, reference)] @ lever.T if gauge else np.zeros((6, 6))
        out[name] = floored(result.covariance[name], name) + lever @ ref_cov @ lever.T - cross - cross.T
    return out


# 99.9 % quantiles of χ² with 1..6 degrees of freedom.
CHI2_999 = {1: 10.83, 2: 13.82, 3: 16.27, 4: 18.47, 5: 20.52, 6: 22.46}


def surprise(previous: GraphResult, poses_now: dict[str, np.ndarray]) -> dict[str, float]:
    """Per camera solved in ``previous``: how far ``poses_now`` moved it, as χ² against ``previous``'s
    covariance over the 99.9 % quantile (> 1: beyond what ``previous`` left uncertain). Directions the
    covariance holds exactly (a 'gauge' reference's yaw and XZ, which the carry back restores) are left out."""
    out = {}
    for name in previous.solved:
        before, after = previous.poses[name], poses_now[name]
        delta = np.r_[poses.so3_log(after[:3, :3] @ before[:3, :3].T), after[:3, 3] - before[:3, 3]]
        w, v = np.linalg.eigh(previous.covariance[name])
        kept = w > 1e-12 * max(w.max(), 1e-300)
        along = v[:, kept].T @ delta
        out[name] = float(np.sum(along * along / w[kept])) / CHI2_999[int(kept.sum())]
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
    priors: Priors | None,
    start: dict[str, np.ndarray],
) -> float:
    """The edge's innovation (:func:`innovation_ratio`) against the graph of ``others`` solved from ``start``."""
    rest = _solve(initial, reference, others, config, priors, start)
    r, ji, jj = edge_jacobians(edge, rest.poses[edge.source], rest.poses[edge.target])
    ends = [(n, j) for n, j in ((edge.source, ji), (edge.target, jj)) if n in rest.solved]
    spread = sum((ja @ rest.joint[(m, n)] @ jb.T for m, ja in ends for n, jb in ends), np.zeros((6, 6)))
    return innovation_ratio(edge.information, r, spread)


def levelling_without(name: str, edges: list[Edge], initial: dict[str, np.ndarray], reference: str, config: GraphConfig,
                      priors: Priors, start: dict[str, np.ndarray]) -> float:
    """The camera's levelling against the graph solved from ``start`` without it (the reference's: with only its
    yaw and horizontal position held), as :meth:`_Problem.levelling_out` scores it by linearisation."""
    problem = _Problem(initial, reference, edges, config, priors)
    without = replace(priors, levelling_scale={**priors.levelling_scale, name: 0.0})
    rest = _solve(initial, reference, edges, config.model_copy(update={"reference": "gauge"}) if name == reference else config,
                  without, start)
    if name not in rest.solved:
        return float("nan")
    _, r, jac = problem.levelling_terms(name, rest.poses[name])
    return innovation_ratio(problem.levelling_information(name), r, jac @ rest.covariance[name] @ jac.T)


def _worst_edge(active: list[int], scores: list[float], problem: _Problem, base: GraphResult, solve_without) -> int | None:
    """The most inconsistent of the ``active`` edges (scores updated in place), or None if none is."""
    for m, score in zip(problem.used_index, problem.leave_one_out(base.poses)):
        scores[active[m]] = score
    flagged = sorted((k for k in active if scores[k] > 1.0), key=lambda k: -scores[k])
    if not flagged:
        return None
    # The linearisation ranks the edges; the worst and its near-ties (real rooms
    # have them) are decided by solving the graph again without each of them,
    # all flagged edges when none of those is inconsistent after all.
    near = [k for k in flagged if scores[k] >= NEAR_TIE * scores[flagged[0]]]
    for group in (near, flagged[len(near) :]):
        for k in group:
            scores[k] = solve_without(k)
        if any(scores[k] > 1.0 for k in group):
            break
    worst = max(flagged, key=lambda k: scores[k])
    return worst if scores[worst] > 1.0 else None


def solve(
    initial: dict[str, np.ndarray],
    reference: str,
    edges: list[Edge],
    config: GraphConfig,
    priors: Priors | None = None,
    start: dict[str, np.ndarray] | None = None,
) -> GraphResult:
    """Solve the graph; cameras not connected to ``reference`` stay as they were.

    With ``config.consistency_test`` every edge that closes a loop is checked
    against the poses the other edges predict (an innovation test at 99.9 %,
    :meth:`_Problem.leave_one_out`), and so is every camera's levelling
    (:meth:`_Problem.levelling_out`); the most inconsistent of them is removed and
    the test repeated, so a bad edge is cut out before it is averaged in, and a
    camera levelled on a surface that is not level with the others' floor (a ramp,
    a rug) is levelled by its edges instead of pulling them; the reference too,
    whose yaw and horizontal position are then all it holds (as 'gauge'). A
    levelling is taken out only while half of the rig's levellings stay, and two at
    least: one that could not be (two cameras: which is wrong?) is reported
    (``GraphResult.disputed``) and kept. Then one robust (IRLS) solve.
    ``priors`` (:class:`Priors`) scale the pitch/roll prior per camera and
    give the initial calibration's accuracy. The priors refer to ``initial``; the iterations start from ``start`` (default
    ``initial``), e.g. the previous round's solution.
    """
    edges = [e if e.anchor is not None else replace(e, anchor=initial[e.target]) for e in edges]
    priors = priors or Priors()
    active = list(range(len(edges)))
    rejected: list[int] = []
    scores = [float("nan")] * len(edges)
    unlevelled: dict[str, float] = {}  # camera -> the innovation its levelling was taken out at
    disputed: dict[str, float] = {}
    quick = config.model_copy(update={"robust": "none", "max_iterations": 15})
    n_levelled = None
    while config.consistency_test:
        kept = [edges[k] for k in active]
        base = _solve(initial, reference, kept, quick, priors, start)
        problem = _Problem(initial, reference, kept, quick, priors)
        n_levelled = len(problem.levelled()) if n_levelled is None else n_levelled
        camera, camera_score = None, 0.0
        if not disputed:
            ranked = problem.levelling_out(base.poses)
            camera = max(ranked, key=ranked.get, default=None)
            if camera is not None and ranked[camera] > 1.0:
                camera_score = levelling_without(camera, kept, initial, reference, quick, priors, base.poses)
        worst = None
        if len(active) > 1:
            worst = _worst_edge(active, scores, problem, base, lambda k: innovation_without(
                edges[k], [edges[m] for m in active if m != k], initial, reference, quick, priors, base.poses))
        if camera_score > 1.0 and (worst is None or camera_score > scores[worst]):
            if n_levelled - len(unlevelled) - 1 < max(2.0, n_levelled / 2):
                # Too few levellings would be left to tell which is wrong: every one the rest disagrees with is named
                # (of two cameras, the worst score went to the good one as often as to the bad).
                disputed.update({n: v for n, v in ranked.items() if v > 1.0})
                continue
            unlevelled[camera] = camera_score
            priors = replace(priors, levelling_scale={**priors.levelling_scale, camera: 0.0})
            if camera == reference:  # levelled by its edges too: only its yaw and horizontal position are held
                config, quick = (c.model_copy(update={"reference": "gauge"}) for c in (config, quick))
            continue
        if worst is None:
            break
        active.remove(worst)
        rejected.append(worst)
    kept = [edges[k] for k in active]
    result = _solve(initial, reference, kept, config, priors, start)
    result.tied = _tied(_Problem(initial, reference, kept, config, priors), result)
    weights = [0.0] * len(edges)
    chis = [float("nan")] * len(edges)
    for k, w, c in zip(active, result.edge_weights, result.edge_chi2):
        weights[k], chis[k] = w, c
    result.edge_weights, result.edge_chi2 = weights, chis
    result.rejected, result.innovation = rejected, scores
    result.unlevelled, result.disputed = unlevelled, disputed
    return result
