"""Rigid-transform algebra on 4x4 homogeneous matrices.

Every pose is named ``a_from_b``: it maps points expressed in frame ``b``
into frame ``a`` (``p_a = a_from_b @ p_b``), so ``a_from_b @ b_from_c`` is
``a_from_c`` and a wrong composition is visible by reading it.

Quaternions: COLMAP files (rig_config.json, rigs.txt, images.txt) write
``[w, x, y, z]``; ``pycolmap.Rotation3d`` takes ``[x, y, z, w]``. Both orders
have their own helper so that no call site reorders by hand.

Tangent vectors are ordered ``[rx, ry, rz, tx, ty, tz]`` (rotation first), the
order Open3D uses for its 6x6 information matrices.
"""

from __future__ import annotations

import numpy as np

UP = np.array([0.0, 1.0, 0.0])  # world +Y (DESIGN.md conventions)
#: Maps REP 103 (Z-up) world coordinates to rigcal's Y-up world: x = x_ros, y = z_ros, z = -y_ros.
RIGCAL_FROM_ROS = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def make_pose(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """4x4 pose from a 3x3 rotation and a 3-vector translation."""
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = np.asarray(translation, dtype=float).reshape(3)
    return pose


def invert(a_from_b: np.ndarray) -> np.ndarray:
    """``b_from_a`` for a rigid ``a_from_b`` (exact, no general matrix inverse)."""
    rotation = a_from_b[:3, :3]
    return make_pose(rotation.T, -rotation.T @ a_from_b[:3, 3])


def compose(*poses: np.ndarray) -> np.ndarray:
    """``compose(a_from_b, b_from_c, ...)`` → ``a_from_...``."""
    out = np.eye(4)
    for pose in poses:
        out = out @ pose
    return out


def transform_points(a_from_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Map an (N, 3) array of points from frame b into frame a."""
    return points_b @ a_from_b[:3, :3].T + a_from_b[:3, 3]


def cam_from_rig(world_from_cam: np.ndarray, world_from_ref: np.ndarray) -> np.ndarray:
    """COLMAP's ``sensor_from_rig``: the rig frame is the reference camera's frame."""
    return invert(world_from_cam) @ world_from_ref


def is_rigid(pose: np.ndarray, tol: float = 1e-6) -> bool:
    pose = np.asarray(pose, dtype=float)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        return False
    rotation = pose[:3, :3]
    return (
        np.allclose(rotation.T @ rotation, np.eye(3), atol=tol)
        and abs(np.linalg.det(rotation) - 1.0) < tol
        and np.allclose(pose[3], [0, 0, 0, 1], atol=tol)
    )


MAX_POSITION_M = 1.0e7  # map coordinates reach this (UTM northings); further out a position is no camera's


def far_position(pose: np.ndarray) -> str | None:
    """Why ``pose`` cannot place a camera of a rig (its position is absurdly far out), or None."""
    distance = float(np.max(np.abs(np.asarray(pose)[:3, 3])))  # not the norm: it overflows at 1e300
    if distance > MAX_POSITION_M:
        return f"its position is {distance:.3g} m from the world origin along an axis (more than {MAX_POSITION_M:g} m)"
    return None


def nearest_rotation(matrix: np.ndarray) -> np.ndarray:
    """The rotation closest to ``matrix`` in the Frobenius norm (SVD projection)."""
    u, _, vt = np.linalg.svd(matrix)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def mean_pose(samples: list[np.ndarray]) -> np.ndarray:
    """The mean of nearby poses: the chordal mean of their rotations (the rotation nearest the sum of the
    matrices) and the mean of their centres."""
    if not samples:
        raise ValueError("the mean of no poses")
    rotation = nearest_rotation(np.sum([p[:3, :3] for p in samples], axis=0))
    return make_pose(rotation, np.mean([p[:3, 3] for p in samples], axis=0))


# --- SO(3) / SE(3) exponential maps -------------------------------------------------


def hat(w: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix with ``hat(w) @ v == cross(w, v)``."""
    wx, wy, wz = w
    return np.array([[0.0, -wz, wy], [wz, 0.0, -wx], [-wy, wx, 0.0]])


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector ``w`` (axis * angle, radians)."""
    w = np.asarray(w, dtype=float)
    theta = float(np.linalg.norm(w))
    k = hat(w)
    if theta < 1e-8:
        return np.eye(3) + k + 0.5 * k @ k
    return np.eye(3) + np.sin(theta) / theta * k + (1.0 - np.cos(theta)) / theta**2 * k @ k


def so3_log(rotation: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix (inverse of :func:`so3_exp`)."""
    cos_theta = np.clip((np.trace(rotation) - 1.0) / 2.0, -1.0, 1.0)
    theta = float(np.arccos(cos_theta))
    skew = np.array(
        [rotation[2, 1] - rotation[1, 2], rotation[0, 2] - rotation[2, 0], rotation[1, 0] - rotation[0, 1]]
    )
    if theta < 1e-8:
        return 0.5 * skew
    if np.pi - theta < 1e-4:
        # Near pi the skew part vanishes: take the axis from the symmetric part.
        sym = (rotation + np.eye(3)) / 2.0
        axis = sym[int(np.argmax(np.diag(sym)))]
        axis = axis / np.linalg.norm(axis)
        if np.dot(axis, skew) < 0:
            axis = -axis
        return axis * theta
    return theta / (2.0 * np.sin(theta)) * skew


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """Pose of the twist ``[rx, ry, rz, tx, ty, tz]`` (rotation and translation decoupled).

    The decoupled form (``R = exp(r)``, ``t`` as given) is what the pose-graph
    and ICP updates use: a translation step is a translation, whatever the
    rotation, which keeps per-axis uncertainties readable.
    """
    xi = np.asarray(xi, dtype=float)
    return make_pose(so3_exp(xi[:3]), xi[3:])


def se3_log(pose: np.ndarray) -> np.ndarray:
    """Inverse of :func:`se3_exp`."""
    return np.concatenate([so3_log(pose[:3, :3]), pose[:3, 3]])


# --- Quaternions ---------------------------------------------------------------------


def quat_wxyz_from_matrix(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternion ``[w, x, y, z]`` with ``w >= 0`` (COLMAP file order)."""
    r = np.asarray(rotation, dtype=float)
    trace = np.trace(r)
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def matrix_from_quat_wxyz(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion ``[w, x, y, z]`` (normalised here)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_xyzw_from_matrix(rotation: np.ndarray) -> np.ndarray:
    """Quaternion in pycolmap's ``Rotation3d`` order ``[x, y, z, w]``."""
    w, x, y, z = quat_wxyz_from_matrix(rotation)
    return np.array([x, y, z, w])


def matrix_from_quat_xyzw(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q
    return matrix_from_quat_wxyz([w, x, y, z])


# --- Errors between poses ------------------------------------------------------------


def rotation_angle_deg(rotation: np.ndarray) -> float:
    """Angle of a rotation matrix in degrees (robust near 0)."""
    return float(np.degrees(np.linalg.norm(so3_log(rotation))))


def motion(before: np.ndarray, after: np.ndarray) -> tuple[float, float]:
    """How far a camera moved from pose ``before`` to ``after``: its turn (degrees) and its centre's displacement
    (millimetres), not the translation of ``after · before⁻¹`` (which adds the turn's lever arm about the origin)."""
    return rotation_angle_deg(before[:3, :3].T @ after[:3, :3]), 1000.0 * float(np.linalg.norm(after[:3, 3] - before[:3, 3]))


def up_in_camera(world_from_cam: np.ndarray) -> np.ndarray:
    """World +Y expressed in the camera frame: what gravity alignment fixes."""
    return world_from_cam[:3, :3].T @ UP


def angle_between_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two vectors in degrees, accurate for tiny angles."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b)), np.dot(a, b))))


def tilt_deg(world_from_cam: np.ndarray, true_world_from_cam: np.ndarray) -> float:
    """Gravity error: angle between the estimated and true up vector in the camera."""
    return angle_between_deg(up_in_camera(world_from_cam), up_in_camera(true_world_from_cam))


def yaw_deg(rotation: np.ndarray) -> float:
    """Heading of a rotation about world +Y: the angle of its forward (z) axis in XZ."""
    forward = rotation[:, 2]
    return float(np.degrees(np.arctan2(forward[0], forward[2])))
