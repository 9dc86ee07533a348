"""World-frame corrections expressed about a centre point.

A pair's registration result is the rigid correction ``C`` (world → world)
that moves the source camera's band onto the target's. Its tangent is taken
about a centre ``c`` (the centroid of the overlap), in the order
``[rx, ry, rz, tx, ty, tz]`` of :mod:`rigcal.poses`::

    C(p) = exp(r) (p − c) + c + t

so ``t`` is how far the centre moves and ``r`` the rotation about it. About
the overlap's centroid the rotation and translation blocks of the
point-to-plane Hessian are nearly decoupled, which is what makes its
eigenvalues readable ("this pair sees yaw, not x").
"""

from __future__ import annotations

import numpy as np

from rigcal import poses


def exp_about(xi: np.ndarray, center: np.ndarray) -> np.ndarray:
    """4×4 world transform of the tangent ``xi`` taken about ``center``."""
    rotation = poses.so3_exp(np.asarray(xi[:3], dtype=float))
    center = np.asarray(center, dtype=float)
    return poses.make_pose(rotation, center + np.asarray(xi[3:], dtype=float) - rotation @ center)


def log_about(transform: np.ndarray, center: np.ndarray) -> np.ndarray:
    """Inverse of :func:`exp_about`: rotation vector and the motion of ``center``."""
    center = np.asarray(center, dtype=float)
    moved = transform[:3, :3] @ center + transform[:3, 3]
    return np.concatenate([poses.so3_log(transform[:3, :3]), moved - center])


def project_about(transform: np.ndarray, center: np.ndarray, projector: np.ndarray) -> np.ndarray:
    """Keep only the part of ``transform`` that lies in the span of ``projector``."""
    return exp_about(projector @ log_about(transform, center), center)


def motion_of(transform: np.ndarray, point: np.ndarray) -> tuple[float, float]:
    """Rotation angle (degrees) and displacement of ``point`` (metres) under ``transform``."""
    point = np.asarray(point, dtype=float)
    moved = transform[:3, :3] @ point + transform[:3, 3]
    return poses.rotation_angle_deg(transform[:3, :3]), float(np.linalg.norm(moved - point))
