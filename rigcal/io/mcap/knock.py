"""A knocked camera: its pose after the knock, and the depth it sees from there.

:func:`knock_pose` turns a camera by a yaw about world +Y through its centre and
slides it along its horizontal right axis. Without a scene rendered at the
knocked pose, its frames are re-projected (:func:`reproject_depth`): every valid
pixel is unprojected, moved into the knocked camera, splatted with a z-buffer to
the nearest pixel, and single-pixel sampling gaps (>= 6 of 8 neighbours valid)
are filled with the nearest neighbour depth. That is exact for the surfaces both
poses see, but leaves disoccluded regions empty and keeps the old noise; good for
testing that a knock is detected, not for judging accuracy.
"""

from __future__ import annotations

import numpy as np

from ... import poses
from ...rig import Intrinsics


def knock_pose(world_from_camera: np.ndarray, yaw_deg: float, translation_m: float) -> np.ndarray:
    """The pose after a knock: turned ``yaw_deg`` about world +Y through the camera centre, then
    moved ``translation_m`` along the camera's horizontal right axis (its x axis projected on XZ)."""
    pose = np.asarray(world_from_camera, dtype=float)
    turn = poses.so3_exp(poses.UP * np.radians(yaw_deg))
    right = pose[:3, 0] - np.dot(pose[:3, 0], poses.UP) * poses.UP
    right /= np.linalg.norm(right)
    return poses.make_pose(turn @ pose[:3, :3], pose[:3, 3] + translation_m * right)


def _neighbour_fill(out: np.ndarray, extra: np.ndarray | None) -> None:
    """Fill single-pixel splatting gaps in place: empty pixels with >= 6 of 8 valid neighbours."""
    h, w = out.shape
    pad = np.pad(out, 1, constant_values=np.nan)
    shifts = [pad[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w] for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]
    stack = np.stack(shifts)
    count = np.sum(np.isfinite(stack), axis=0)
    hole = ~np.isfinite(out) & (count >= 6)
    if not np.any(hole):
        return
    filled = np.where(np.isfinite(stack), stack, np.inf)
    pick = np.argmin(filled, axis=0)
    vals = np.take_along_axis(filled, pick[None], axis=0)[0]
    out[hole] = vals[hole]
    if extra is not None:
        epad = np.pad(extra, 1, constant_values=np.nan)
        estack = np.stack([epad[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w] for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx])
        evals = np.take_along_axis(estack, pick[None], axis=0)[0]
        extra[hole] = evals[hole]


def reproject_depth(
    depth: np.ndarray, intr: Intrinsics, new_from_old: np.ndarray, confidence: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray | None]:
    """Depth (and confidence) seen from a moved camera, by z-buffered forward splatting (see module doc)."""
    h, w = depth.shape
    u = (np.arange(w, dtype=float) - intr.cx) / intr.fx
    v = (np.arange(h, dtype=float) - intr.cy) / intr.fy
    valid = np.isfinite(depth) & (depth > 0)
    z = depth[valid].astype(float)
    vv, uu = np.nonzero(valid)
    pts = np.column_stack([u[uu] * z, v[vv] * z, z])
    moved = poses.transform_points(new_from_old, pts)
    zn = moved[:, 2]
    front = zn > 1e-6
    with np.errstate(divide="ignore", invalid="ignore"):
        un = np.rint(intr.fx * moved[:, 0] / zn + intr.cx)
        vn = np.rint(intr.fy * moved[:, 1] / zn + intr.cy)
    inside = front & (un >= 0) & (un < w) & (vn >= 0) & (vn < h)
    lin = (vn[inside] * w + un[inside]).astype(np.int64)
    zin = zn[inside]
    order = np.lexsort((zin, lin))  # by pixel, nearest first
    first = np.ones(order.size, dtype=bool)
    first[1:] = lin[order][1:] != lin[order][:-1]
    sel = order[first]
    out = np.full(h * w, np.nan, dtype=np.float32)
    out[lin[sel]] = zin[sel]
    out = out.reshape(h, w)
    conf_out = None
    if confidence is not None:
        cvals = confidence[valid][inside]
        conf_out = np.full(h * w, 100.0, dtype=np.float32)
        conf_out[lin[sel]] = cvals[sel]
        conf_out = conf_out.reshape(h, w)
        conf_nan = np.where(np.isfinite(out), conf_out, np.nan).astype(np.float32)
        _neighbour_fill(out, conf_nan)
        conf_out = np.where(np.isfinite(out), conf_nan, np.float32(100.0)).astype(np.float32)
    else:
        _neighbour_fill(out, None)
    return out, conf_out


def knocked_frames(scene, name, knock, depth_frames, conf, knocked_scene, after):
    """Camera ``name``'s depth (and confidence) frames with those from the knock on seen from pose ``after``."""
    first = knock["first_frame"]
    depth_frames = np.array(depth_frames, copy=True)
    conf = None if conf is None else np.array(conf, copy=True)
    if knocked_scene is not None:
        other = knocked_scene.raw_frames[name]
        if other["depth_map"].shape != depth_frames.shape:
            raise ValueError(f"knocked_scene's frames for {name} have shape {other['depth_map'].shape}, expected {depth_frames.shape}")
        depth_frames[first:] = other["depth_map"][first:]
        if conf is not None and "confidence_map" in other:
            conf[first:] = other["confidence_map"][first:]
        return depth_frames, conf
    before = scene.truth.world_from_camera[name]
    new_from_old = poses.invert(after) @ before
    intr = scene.truth.sensors[name].intrinsics
    for k in range(first, depth_frames.shape[0]):
        d, c = reproject_depth(depth_frames[k], intr, new_from_old, None if conf is None else conf[k])
        depth_frames[k] = d
        if conf is not None:
            conf[k] = c
    return depth_frames, conf
