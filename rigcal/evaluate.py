"""Errors of an estimated rig against a known truth (synthetic scenes, benchmarks).

Relative pose errors compare ``ref_from_cam`` (what a rig calibration
determines); gravity and height are absolute, since after the ground stage the
world is gravity-aligned with the floor at y = 0. The world's yaw and XZ
origin are arbitrary and never counted.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from . import poses
from .rig import Rig


@dataclass
class CameraError:
    rotation_deg: float  # relative to the reference camera
    translation_mm: float  # relative to the reference camera
    gravity_deg: float  # tilt of the camera's up vector
    height_mm: float  # |y_est - y_true| of the camera centre

    def to_json(self) -> dict:
        return {k: round(float(v), 6) for k, v in asdict(self).items()}


def camera_errors(estimate: Rig, truth: Rig, reference: str | None = None) -> dict[str, CameraError]:
    """Per-camera errors of ``estimate`` against ``truth`` (relative to ``reference``)."""
    ref = reference or truth.reference
    out = {}
    for name in truth.names:
        est_ref_from_cam = poses.invert(estimate.world_from_camera[ref]) @ estimate.world_from_camera[name]
        true_ref_from_cam = poses.invert(truth.world_from_camera[ref]) @ truth.world_from_camera[name]
        delta = poses.invert(true_ref_from_cam) @ est_ref_from_cam
        out[name] = CameraError(
            rotation_deg=poses.rotation_angle_deg(delta[:3, :3]),
            translation_mm=1000.0 * float(np.linalg.norm(est_ref_from_cam[:3, 3] - true_ref_from_cam[:3, 3])),
            gravity_deg=poses.tilt_deg(estimate.world_from_camera[name], truth.world_from_camera[name]),
            height_mm=1000.0 * abs(float(estimate.world_from_camera[name][1, 3] - truth.world_from_camera[name][1, 3])),
        )
    return out


def worst(errors: dict[str, CameraError]) -> CameraError:
    """The largest error of each kind over all cameras."""
    return CameraError(
        rotation_deg=max(e.rotation_deg for e in errors.values()),
        translation_mm=max(e.translation_mm for e in errors.values()),
        gravity_deg=max(e.gravity_deg for e in errors.values()),
        height_mm=max(e.height_mm for e in errors.values()),
    )


AXES = ("rx", "ry", "rz", "tx", "ty", "tz")  # the axes calibration.json reports each camera's uncertainty on


def axis_errors(estimate: Rig, truth: Rig, reference: str | None = None) -> dict[str, np.ndarray]:
    """Per camera, its error along the axes its uncertainty is reported on (:data:`AXES`): rotation about
    world x, y, z (degrees) and displacement of the camera centre along them (millimetres), with the
    estimate carried onto the truth by the reference camera's pose (relative to it, like ``rotation_deg``)."""
    ref = reference or truth.reference
    carry = truth.world_from_camera[ref] @ poses.invert(estimate.world_from_camera[ref])
    out = {}
    for name in truth.names:
        moved, true = carry @ estimate.world_from_camera[name], truth.world_from_camera[name]
        out[name] = np.r_[np.degrees(poses.so3_log(moved[:3, :3] @ true[:3, :3].T)), 1000.0 * (moved[:3, 3] - true[:3, 3])]
    return out
