"""The smallest eigenpair of many symmetric 3×3 matrices at once, in closed form.

A neighbourhood's normal is the eigenvector of its covariance's smallest
eigenvalue. numpy's batched ``eigh`` calls LAPACK once per matrix (0.5 s for
a 4-camera run's 200k neighbourhoods); the closed form is a few array
operations. Eigenvalues by the trigonometric method (Smith 1961), the
eigenvector as the longest cross product of two rows of ``A − λ I``. Where
the smallest eigenvalue is (nearly) double, so that no two rows span a plane,
those few matrices go to ``eigh``.
"""

from __future__ import annotations

import numpy as np

DEGENERATE = 1e-10  # squared cross product, relative to the squared eigenvalue spread²: defer to eigh


def smallest_eigenpairs(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(values, vectors)`` of (N, 3, 3) symmetric ``a``: the smallest eigenvalue (N,) and its unit eigenvector (N, 3)."""
    a = np.asarray(a, dtype=float)
    n = len(a)
    if n == 0:
        return np.zeros(0), np.zeros((0, 3))
    xx, yy, zz = a[:, 0, 0], a[:, 1, 1], a[:, 2, 2]
    xy, xz, yz = a[:, 0, 1], a[:, 0, 2], a[:, 1, 2]
    q = (xx + yy + zz) / 3.0
    dx, dy, dz = xx - q, yy - q, zz - q
    p = np.sqrt((dx * dx + dy * dy + dz * dz + 2.0 * (xy * xy + xz * xz + yz * yz)) / 6.0)
    det = dx * (dy * dz - yz * yz) - xy * (xy * dz - yz * xz) + xz * (xy * yz - dy * xz)
    r = np.clip(det / (2.0 * np.where(p > 0, p, 1.0) ** 3), -1.0, 1.0)
    values = np.where(p > 0, q + 2.0 * p * np.cos(np.arccos(r) / 3.0 + 2.0 * np.pi / 3.0), q)

    # Rows of A − λI: (xx−λ, xy, xz), (xy, yy−λ, yz), (xz, yz, zz−λ); the eigenvector is orthogonal to all three.
    ax, by, cz = xx - values, yy - values, zz - values
    crosses = np.stack(
        [
            np.column_stack([xy * yz - xz * by, xz * xy - ax * yz, ax * by - xy * xy]),  # row 0 × row 1
            np.column_stack([xy * cz - xz * yz, xz * xz - ax * cz, ax * yz - xy * xz]),  # row 0 × row 2
            np.column_stack([by * cz - yz * yz, yz * xz - xy * cz, xy * yz - by * xz]),  # row 1 × row 2
        ]
    )
    norms2 = np.einsum("knj,knj->kn", crosses, crosses)
    best = np.argmax(norms2, axis=0)
    rows = np.arange(n)
    length2 = norms2[best, rows]
    vectors = crosses[best, rows] / np.sqrt(np.where(length2 > 0, length2, 1.0))[:, None]

    hard = length2 <= DEGENERATE * (2.0 * p) ** 4
    if hard.any():
        w, v = np.linalg.eigh(a[hard])
        values[hard], vectors[hard] = w[:, 0], v[:, :, 0]
    return values, vectors
