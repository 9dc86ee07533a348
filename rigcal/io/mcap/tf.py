"""tf: REP 103 world mapping, transforms as poses, and the tf graph of a recording.

The ROS world is Z-up (REP 103) and maps to rigcal's Y-up world with ``x = x_ros,
y = z_ros, z = -y_ros``: ``world_from_camera = RIGCAL_FROM_ROS @ ros_world_from_camera``.
A camera frame is taken as an OpenCV optical frame. :class:`TfGraph` chains
``parent_from_child`` edges from the world frame to a camera frame through any
path (edges are walked in either direction).
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ... import poses
from ...errors import InputError
from .messages import Tf
from .text import list_text, natural_key

if TYPE_CHECKING:
    from .collect import Pass

RIGCAL_FROM_ROS = poses.RIGCAL_FROM_ROS


def rigcal_from_ros(ros_world_from_camera: np.ndarray) -> np.ndarray:
    """``world_from_camera`` in rigcal's Y-up world from a REP 103 (Z-up) world pose."""
    return RIGCAL_FROM_ROS @ np.asarray(ros_world_from_camera, dtype=float)


def ros_from_rigcal(world_from_camera: np.ndarray) -> np.ndarray:
    """The inverse mapping: a rigcal pose as a pose in a REP 103 (Z-up) world."""
    return RIGCAL_FROM_ROS.T @ np.asarray(world_from_camera, dtype=float)


def _tf_pose(tf: Tf) -> np.ndarray | None:
    """``parent_from_child`` of a transform, or None when it is not finite or its quaternion is zero."""
    q = np.asarray(tf.rotation_xyzw, dtype=float)
    t = np.asarray(tf.translation, dtype=float)
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(t))) or np.linalg.norm(q) < 1e-6:
        return None
    return poses.make_pose(poses.matrix_from_quat_xyzw(q), t)


def tf_parts(parent_from_child: np.ndarray) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """(translation, rotation quaternion x, y, z, w) of a pose, as written in tf (inverse of :func:`_tf_pose`)."""
    q = poses.quat_xyzw_from_matrix(parent_from_child[:3, :3])
    t = parent_from_child[:3, 3]
    return (float(t[0]), float(t[1]), float(t[2])), (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


class TfGraph:
    """parent_from_child edges at one time; path search in either direction."""

    def __init__(self, p: Pass, at_ns: int | None, span: tuple[int, int] | None) -> None:
        self.box = p.box
        static: dict[tuple[str, str], np.ndarray] = {}
        dynamic: dict[tuple[str, str], list[tuple[int, np.ndarray]]] = defaultdict(list)
        for tf, is_static, topic in p.tf:
            parent, child = tf.parent.lstrip("/"), tf.child.lstrip("/")
            pose = _tf_pose(tf)
            if pose is None:
                p.warn_once(f"tfbad:{parent}:{child}", f"{topic}: transform '{parent}' → '{child}' has a zero or non-finite rotation/translation: ignored")
                continue
            if not parent or not child or parent == child:
                continue
            (static.__setitem__((parent, child), pose) if is_static else dynamic[(parent, child)].append((tf.stamp_ns, pose)))
        self.edges: dict[tuple[str, str], np.ndarray] = dict(static)
        for key, samples in dynamic.items():
            if key in static:
                p.warn_once(f"tfdup:{key}", f"tf '{key[0]}' → '{key[1]}' is on both /tf_static and /tf: using the static one")
                continue
            stamps = np.array([s for s, _ in samples])
            i = int(np.argmin(np.abs(stamps - at_ns))) if at_ns is not None else len(samples) - 1
            self.edges[key] = samples[i][1]
            if span is not None:
                inside = [pose for s, pose in samples if span[0] <= s <= span[1]] or [samples[i][1]]
                ref = samples[i][1]
                rot = max(poses.rotation_angle_deg(ref[:3, :3].T @ q[:3, :3]) for q in inside)
                trans = max(np.linalg.norm(q[:3, 3] - ref[:3, 3]) for q in inside)
                if rot > 0.05 or trans > 0.002:
                    p.box.warnings.append(
                        f"tf '{key[0]}' → '{key[1]}' moves during the window (up to {rot:.2f}° / {1000 * trans:.1f} mm): "
                        "using the sample nearest the middle of the window"
                    )
        parents: dict[str, set[str]] = defaultdict(set)
        for parent, child in self.edges:
            parents[child].add(parent)
        for child, ps in parents.items():
            if len(ps) > 1:
                p.warn_once(f"tfparents:{child}", f"tf frame '{child}' has {len(ps)} parents ({', '.join(sorted(ps))}): the tree is ambiguous")
        self.adj: dict[str, list[tuple[str, np.ndarray]]] = defaultdict(list)
        for (parent, child), pose in self.edges.items():
            self.adj[parent].append((child, pose))  # parent_from_child
            self.adj[child].append((parent, poses.invert(pose)))  # child_from_parent

    @property
    def frames(self) -> list[str]:
        return sorted(self.adj, key=natural_key)

    def component(self, frame: str) -> set[str]:
        seen, todo = {frame}, [frame]
        while todo:
            for nxt, _ in self.adj.get(todo.pop(), []):
                if nxt not in seen:
                    seen.add(nxt)
                    todo.append(nxt)
        return seen

    def lookup(self, target: str, source: str) -> np.ndarray | None:
        """``target_from_source`` by breadth-first search, or None when not connected."""
        if target == source:
            return np.eye(4)
        best = {target: np.eye(4)}
        todo = [target]
        while todo:
            nxt_todo = []
            for frame in todo:
                for nxt, frame_from_nxt in self.adj.get(frame, []):
                    if nxt not in best:
                        best[nxt] = best[frame] @ frame_from_nxt
                        if nxt == source:
                            return best[nxt]
                        nxt_todo.append(nxt)
            todo = nxt_todo
        return None


def unreachable(graph: TfGraph, world: str, fid: str, name: str, path: Path) -> InputError:
    """The one-line error for a camera frame that tf cannot place in the world frame."""
    if not graph.adj:
        return InputError(
            f"no tf in the recording (/tf_static, /tf or foxglove.FrameTransform): no extrinsic from '{world}' to '{fid}' "
            "(pass the initial calibration with --init)",
            file=path, camera=name, field="tf",
        )
    if world not in graph.adj:
        roots = sorted({f for f in graph.frames if fid in graph.component(f)} - {fid}, key=natural_key)
        hint = f"; frames connected to '{fid}': {list_text(roots)} (choose the world with --world-frame)" if roots else ""
        return InputError(f"world frame '{world}' is not in tf (tf knows: {list_text(graph.frames)}){hint}", file=path, field="tf")
    return InputError(
        f"no path from world frame '{world}' to camera frame '{fid}'; '{world}' connects to "
        f"{list_text(sorted(graph.component(world) - {world}, key=natural_key)) or 'nothing'}; tf knows: {list_text(graph.frames)}",
        file=path, camera=name, field="tf",
    )
