"""Exact depth images of box scenes: one Embree ray cast per camera (Open3D RaycastingScene).

Rays are built with a camera-frame z component of 1, so the returned hit
distance *is* depth along the optical axis. The hit is then re-intersected
in float64 with the plane of the triangle Embree found, so noise-free depth
is exact to float32 storage precision.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from ..rig import Intrinsics
from .scenes import Box


@dataclass
class Hit:
    """What every pixel sees: depth (metres, NaN = nothing), which box, and how obliquely."""

    depth: np.ndarray  # (H, W) float32
    surface: np.ndarray  # (H, W) int32 index into the box list, -1 = nothing
    cos_incidence: np.ndarray  # (H, W) float32 |cos| of the angle between ray and surface normal


def box_mesh(b: Box) -> o3d.geometry.TriangleMesh:
    lo, hi = np.asarray(b.lo, dtype=float), np.asarray(b.hi, dtype=float)
    size = hi - lo
    mesh = o3d.geometry.TriangleMesh.create_box(float(size[0]), float(size[1]), float(size[2]))
    mesh.translate(lo)
    if b.yaw_deg:
        a = np.radians(b.yaw_deg)
        rot = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
        mesh.rotate(rot, center=(lo + hi) / 2.0)
    return mesh


class BoxScene:
    """The static geometry, built once and cast into from every camera."""

    def __init__(self, boxes: list[Box]) -> None:
        self.boxes = boxes
        self.scene = o3d.t.geometry.RaycastingScene()
        planes = []  # per geometry id: (T, 4) plane [n, -n·p0] of each triangle, float64
        for b in boxes:
            mesh = box_mesh(b)
            gid = self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
            assert gid == len(planes)
            v, t = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
            n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
            n /= np.linalg.norm(n, axis=1, keepdims=True)
            planes.append(np.column_stack([n, -np.sum(n * v[t[:, 0]], axis=1)]))
        self.offsets = np.cumsum([0] + [len(p) for p in planes])
        self.planes = np.concatenate(planes)

    def cast(self, intr: Intrinsics, world_from_camera: np.ndarray) -> Hit:
        u = (np.arange(intr.width, dtype=float) - intr.cx) / intr.fx  # camera ray (u', v', 1)
        v = (np.arange(intr.height, dtype=float) - intr.cy) / intr.fy
        rot, centre = world_from_camera[:3, :3], world_from_camera[:3, 3]
        rays = np.empty((intr.height, intr.width, 6), dtype=np.float32)
        rays[..., :3] = centre
        for i in range(3):  # world direction = R @ (u', v', 1)
            rays[..., 3 + i] = rot[i, 0] * u[None, :] + (rot[i, 1] * v + rot[i, 2])[:, None]
        out = self.scene.cast_rays(o3d.core.Tensor(rays))
        hit = np.isfinite(out["t_hit"].numpy())
        gid = out["geometry_ids"].numpy().astype(np.int64)
        tri = np.where(hit, self.offsets[np.where(hit, gid, 0)] + out["primitive_ids"].numpy(), 0)

        # Per triangle, in this camera's frame: normal n_c and signed distance of the centre to the plane.
        n_cam = self.planes[:, :3] @ rot
        dist = self.planes[:, :3] @ centre + self.planes[:, 3]
        n_dot_d = n_cam[tri, 0] * u[None, :] + n_cam[tri, 1] * v[:, None] + n_cam[tri, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.where(hit, -dist[tri] / n_dot_d, np.nan).astype(np.float32)
        ray_len = np.sqrt(u[None, :] ** 2 + v[:, None] ** 2 + 1.0)
        cos_inc = np.where(hit, np.abs(n_dot_d) / ray_len, 0.0).astype(np.float32)
        surface = np.where(hit, gid, -1).astype(np.int32)
        return Hit(depth, surface, cos_inc)
