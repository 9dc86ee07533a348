"""Real RGB-D frames used as the cameras of a rig (shared/realdata; never copied into the repo).

Each frame of a sequence becomes one camera; the dataset's own poses are the
reference ("truth" to within their agreement, about 1.4–3 cm), the initial
poses are perturbed by about 1° / 2.5 cm. Their world frames are not
gravity-aligned, so only relative poses are compared.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import open3d as o3d

from rigcal import poses
from rigcal.io.atomic import write_text
from rigcal.io.hdf5 import write_depth_file
from rigcal.rig import DepthObservation, Intrinsics, Rig, Sensor


def _read_pgm16(path: Path) -> np.ndarray:
    data = path.read_bytes()
    fields, pos = [], 0
    while len(fields) < 4:  # magic, width, height, maxval (comments skipped)
        while data[pos : pos + 1].isspace():
            pos += 1
        if data[pos : pos + 1] == b"#":
            pos = data.index(b"\n", pos) + 1
            continue
        end = pos
        while not data[end : end + 1].isspace():
            end += 1
        fields.append(data[pos:end])
        pos = end
    width, height = int(fields[1]), int(fields[2])
    return np.frombuffer(data[pos + 1 : pos + 1 + 2 * width * height], dtype=">u2").reshape(height, width)


def _sun3d(root: Path):
    seq = root / "seq-01"
    k = np.array([[570.34, 0, 320], [0, 570.34, 240], [0, 0, 1]], dtype=float)
    for frame in ("000000", "000001", "000002", "000116", "000422"):
        depth = np.asarray(o3d.io.read_image(str(seq / f"frame-{frame}.depth.png")), dtype=np.float32) / 1000.0
        pose = np.loadtxt(seq / f"frame-{frame}.pose.txt")
        yield f"f{frame}", k, depth, pose


def _nyu(root: Path):
    k = np.array([[518.0, 0, 325.5], [0, 519.0, 253.5], [0, 0, 1]])
    lines = [l.split() for l in (root / "pose.txt").read_text().splitlines() if l.strip()]
    for i, fields in enumerate(lines, start=1):
        tx, ty, tz, qx, qy, qz, qw = map(float, fields)
        pose = poses.make_pose(poses.matrix_from_quat_xyzw([qx, qy, qz, qw]), [tx, ty, tz])
        depth = _read_pgm16(root / "depth" / f"{i}.pgm").astype(np.float32) / 1000.0
        yield f"f{i}", k, depth, pose


def _rough_levelling(k: np.ndarray, depth: np.ndarray, world_from_cam: np.ndarray) -> np.ndarray:
    """``levelled_from_world``: turns the dataset's world so its floor is roughly y = 0, +Y up.

    What the marker calibration would give a real rig: the floor plane of one
    camera (largest RANSAC plane facing the camera's -y axis) maps to +Y.
    """
    v, u = np.nonzero(np.isfinite(depth) & (depth > 0))
    z = depth[v, u]
    pts = np.c_[(u - k[0, 2]) / k[0, 0] * z, (v - k[1, 2]) / k[1, 1] * z, z]
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[::7]))
    o3d.utility.random.seed(0)
    best = None
    for _ in range(4):
        plane, inliers = pcd.segment_plane(0.02, 3, 500)
        normal = np.asarray(plane[:3]) / np.linalg.norm(plane[:3])
        if normal @ [0, -1, 0] < 0:
            normal, plane = -normal, -np.asarray(plane)
        if normal @ [0, -1, 0] > np.cos(np.radians(45)) and (best is None or len(inliers) > best[2]):
            best = (normal, plane[3] / np.linalg.norm(plane[:3]), len(inliers))
        pcd = pcd.select_by_index(inliers, invert=True)
    if best is None:
        raise RuntimeError("no floor found to level the real data set")
    up_world = world_from_cam[:3, :3] @ best[0]
    axis = np.cross(up_world, [0.0, 1.0, 0.0])
    angle = np.arctan2(np.linalg.norm(axis), up_world[1])
    rotation = poses.so3_exp(axis / max(np.linalg.norm(axis), 1e-12) * angle)
    levelled = poses.make_pose(rotation, [0, 0, 0]) @ world_from_cam
    floor_point_cam = -best[1] * best[0]  # n·p + d = 0
    height = (levelled[:3, :3] @ floor_point_cam + levelled[:3, 3])[1]
    return poses.make_pose(rotation, [0.0, -height, 0.0])


SETS = {"sun3d_studyroom": ("sun3d_studyroom_nvblox", _sun3d), "nyu_diningroom": ("nyu_diningroom_slambook2", _nyu)}


def build(realdata: Path, name: str, outdir: Path, seed: int = 0, rot_deg: float = 1.0, trans_m: float = 0.025) -> dict[str, Path]:
    """Write ``scene.h5`` (perturbed initial poses) and ``truth.json`` (the dataset's poses)."""
    folder, reader = SETS[name]
    rng = np.random.default_rng(seed)
    sensors, truth, initial, observations = {}, {}, {}, {}
    for cam, k, depth, pose in reader(realdata / folder):
        h, w = depth.shape
        sensors[cam] = Sensor(cam, Intrinsics.from_matrix(k, w, h), model="RGB-D (real)", baseline_m=0.075)
        observations[cam] = DepthObservation(np.where(depth > 0, depth, np.nan).astype(np.float32))
        truth[cam] = pose
        axis = rng.normal(size=3)
        direction = rng.normal(size=3)
        perturb = poses.make_pose(
            poses.so3_exp(np.radians(rot_deg) * axis / np.linalg.norm(axis)), trans_m * direction / np.linalg.norm(direction)
        )
        initial[cam] = pose @ perturb
    reference = next(iter(sensors))
    levelled_from_world = _rough_levelling(sensors[reference].intrinsics.matrix, observations[reference].depth, truth[reference])
    truth = {n: levelled_from_world @ p for n, p in truth.items()}
    initial = {n: levelled_from_world @ p for n, p in initial.items()}
    outdir.mkdir(parents=True, exist_ok=True)
    depth_path = write_depth_file(outdir / "scene.h5", Rig(sensors, initial, reference), observations)
    doc = {"format": "rigcal.calibration", "version": 1, "reference": reference, "sensors": {n: {"world_from_sensor": p.tolist()} for n, p in truth.items()}}
    truth_path = write_text(outdir / "truth.json", json.dumps(doc))
    return {"depth": depth_path, "truth": truth_path}
