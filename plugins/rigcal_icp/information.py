"""What a registered pair can see: its point-to-plane Hessian and eigen-analysis.

For the residuals the fine stage minimises, ``rᵢ = nᵢ·(C(pᵢ) − qᵢ)`` whitened
by their noise ``σᵢ``, the Gauss-Newton Hessian about the centre ``c`` is

    H = Σ wᵢ JᵢᵀJᵢ / σᵢ²,   Jᵢ = [((pᵢ − c) × nᵢ)ᵀ, nᵢᵀ]

(``wᵢ`` = robust weight × sampling weight). A floor alone has
``n = (0, 1, 0)`` so ``J = [−(z − c_z), 0, x − c_x, 0, 1, 0]``: it sees
``rx, rz, ty`` and nothing of yaw or XZ. Vertical structure adds the rest.

Eigenvalues are compared with rotation scaled by a length (``length_scale_m``
metres per radian). A direction is observable when its eigenvalue is both a
fair fraction of the largest one and worth a minimum number of typical
points; updates and edge information are restricted to the observable
subspace, so a direction the pair cannot see never moves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import EdgeConfig

AXES = ("rx", "ry", "rz", "tx", "ty", "tz")


def plane_jacobians(points: np.ndarray, normals: np.ndarray, center: np.ndarray) -> np.ndarray:
    """(N, 6) Jacobians of point-to-plane residuals w.r.t. the correction about ``center``."""
    return np.hstack([np.cross(points - center, normals), normals])


def hessian(jacobians: np.ndarray, weights: np.ndarray) -> np.ndarray:
    return (jacobians * weights[:, None]).T @ jacobians


def _scale(length: float) -> np.ndarray:
    return np.array([length, length, length, 1.0, 1.0, 1.0])


@dataclass
class Observability:
    """Eigen-analysis of a pair's geometric Hessian (rotation scaled by ``length`` m/rad).

    The geometric Hessian ``Σ wᵢ JᵢᵀJᵢ`` (robust × sampling weights, no noise
    weighting) says what the geometry constrains, whatever the noise: its
    eigenvalues count "points' worth" of constraint per direction. The noise
    floor leaks a little of the floor's information into yaw and XZ (noisy
    normals), about 10⁻⁴ of its points' worth; a wall strip gives percents.
    """

    eigenvalues: np.ndarray  # (6,) points' worth of each direction (geometric Hessian along it)
    eigenvectors: np.ndarray  # (6, 6) columns, scaled coordinates: eigenvectors of the weighted Hessian
    observable: np.ndarray  # (6,) bool per eigenvector
    length: float

    @property
    def rank(self) -> int:
        return int(self.observable.sum())

    @property
    def basis(self) -> np.ndarray:
        """(6, k) orthonormal basis of the observable subspace, scaled coordinates."""
        return self.eigenvectors[:, self.observable]

    @property
    def projector(self) -> np.ndarray:
        """6×6 map of a tangent ``[r, t]`` onto its observable part."""
        s = _scale(self.length)
        v = self.basis
        return (v @ v.T) * (1.0 / s)[:, None] * s[None, :]

    @property
    def axis_visibility(self) -> np.ndarray:
        """Per axis of ``AXES``, the fraction of it inside the observable subspace (0..1)."""
        v = self.basis
        return np.sum(v * v, axis=1)

    @property
    def seen(self) -> list[str]:
        return [axis for axis, f in zip(AXES, self.axis_visibility) if f >= 0.5]

    def solve(self, h: np.ndarray, g: np.ndarray) -> np.ndarray:
        """Gauss-Newton step ``−H⁻¹g`` of the (noise-weighted) ``h`` within the observable subspace."""
        s = _scale(self.length)
        v = self.basis
        hs = h / s[:, None] / s[None, :]
        reduced = v.T @ hs @ v
        step_scaled = -v @ np.linalg.solve(reduced, v.T @ (g / s))
        return step_scaled / s


def analyse(h_weighted: np.ndarray, h_geometric: np.ndarray, config: EdgeConfig) -> Observability:
    """Which directions of the (noise-weighted) Hessian the data constrain.

    The directions are the eigenvectors of the noise-weighted Hessian, so that
    the observable and unobservable parts are uncoupled in the cost actually
    minimised: a restricted solve and the final projection then give the same
    observable answer whatever the unobservable coordinates were (a coarse
    stage that slid along a corridor cannot leak into what the pair reports).
    Each direction is judged by its geometric content (points' worth):
    observable when it is at least ``min_effective_points`` and at least
    ``min_eigen_ratio`` of the best-constrained direction's.
    """
    s = _scale(config.length_scale_m)
    hw = h_weighted / s[:, None] / s[None, :]
    hg = h_geometric / s[:, None] / s[None, :]
    eigval, eigvec = np.linalg.eigh(0.5 * (hw + hw.T))
    order = np.argsort(eigval)[::-1]
    eigvec = eigvec[:, order]
    worth = np.clip(np.einsum("ik,ij,jk->k", eigvec, hg, eigvec), 0.0, None)
    top = worth.max() if len(worth) else 0.0
    observable = (worth >= config.min_eigen_ratio * top) & (worth >= config.min_effective_points) & (worth > 0)
    return Observability(worth, eigvec, observable, config.length_scale_m)


def bias_shift(jacobians: np.ndarray, weights: np.ndarray, bias: np.ndarray, obs: Observability) -> np.ndarray:
    """Per observable direction (scaled units), how far the estimate moves if every point is off by its bias.

    The smooth depth bias of a stereo camera shifts a whole wall or floor
    patch at once, so it does not average down with the number of points:
    ``Σ wᵢ|aᵢ|bᵢ / Σ wᵢaᵢ²`` with ``aᵢ`` the residual's sensitivity to the
    direction. Far structure (bias ∝ z²) gives a large floor, near structure a
    small one.
    """
    s = _scale(obs.length)
    a = (jacobians / s[None, :]) @ obs.basis
    return np.sum(weights[:, None] * np.abs(a) * bias[:, None], axis=0) / np.maximum(np.sum(weights[:, None] * a * a, axis=0), 1e-300)


def edge_information(h: np.ndarray, obs: Observability, chi2_scale: float, config: EdgeConfig, shift: np.ndarray | None = None) -> np.ndarray:
    """Information of an edge for the pose graph, in the unscaled ``[r, t]`` tangent.

    The noise-weighted Hessian, restricted to the observable subspace, is
    inflated by the reduced χ² of the fit when the residuals exceed the noise
    model; its covariance then gets the depth-bias floor of each direction
    (``shift``, see :func:`bias_shift`) and a small fixed floor, so that an
    edge of 20 000 points is not believed to a micrometre and an edge that
    only sees a far wall is believed as little as that wall's bias allows.
    Unobservable directions carry no information.
    """
    s = _scale(obs.length)
    v = obs.basis
    if v.shape[1] == 0:
        return np.zeros((6, 6))
    hs = h / s[:, None] / s[None, :] / max(chi2_scale, 1.0)
    reduced = v.T @ hs @ v
    sys_var = np.r_[
        np.full(3, np.radians(config.systematic_rotation_deg) ** 2), np.full(3, (config.systematic_translation_mm / 1000.0) ** 2)
    ]
    cov = np.linalg.inv(reduced) + (v.T * (sys_var * s * s)) @ v
    if shift is not None:
        cov += np.diag(shift**2)
    info_scaled = v @ np.linalg.inv(cov) @ v.T
    return info_scaled * s[:, None] * s[None, :]

