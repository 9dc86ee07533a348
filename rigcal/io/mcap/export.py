"""export_mcap: a refined rig for viewing in Foxglove.

``/tf_static`` from ``map`` (REP 103) to each camera's optical frame, and the
fused near-floor band as ``sensor_msgs/msg/PointCloud2`` on ``/rigcal/band``
(frame ``map``, Z-up, fields x, y, z and ``camera`` = camera index). The file is
written atomically.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from ...rig import Rig
from ..atomic import atomic_path
from .cameras import optical_frame
from .outputs import Ros2Out, ros_header
from .schemas import ROS_CLOUD
from .tf import ros_from_rigcal


def export_mcap(
    path: str | Path,
    rig: Rig,
    band_points: dict[str, np.ndarray] | None = None,
    *,
    world_frame: str = "map",
    frame_ids: dict[str, str] | None = None,
    stamp_ns: int | None = None,
) -> Path:
    """Write the refined rig as ``/tf_static`` and the fused band cloud on ``/rigcal/band`` (ROS 2 MCAP).

    ``band_points[name]`` are (N, 3) rigcal world points (Y-up); they are written
    in the REP 103 ``map`` frame (Z-up) with a ``camera`` field (index into
    ``rig.names``). ``frame_ids`` maps camera names to the tf frames to write
    (default ``<name>_optical_frame``; pass ``dataset.meta["mcap"]["frame_ids"]`` to reuse
    a recording's frames).
    """
    stamp_ns = time.time_ns() if stamp_ns is None else int(stamp_ns)
    frame_ids = frame_ids or {}
    edges = [
        (world_frame, frame_ids.get(name, optical_frame(name)), ros_from_rigcal(rig.world_from_camera[name])) for name in rig.names
    ]
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        out = Ros2Out(f)
        out.transforms("/tf_static", edges, stamp_ns, stamp_ns)
        if band_points:
            out.message("/rigcal/band", ROS_CLOUD, _cloud(band_points, rig.names, world_frame, stamp_ns), stamp_ns)
        out.metadata("rigcal", {"reference": rig.reference, "world": "REP 103 (Z-up) map; rigcal Y-up maps as x=x_ros, y=z_ros, z=-y_ros", "cameras": json.dumps(rig.names)})
        out.finish()
    return path


def _cloud(band_points: dict[str, np.ndarray], names: list[str], frame: str, stamp_ns: int) -> dict:
    # Coordinates as float64: the world may be a map's (UTM-like: 5e6 m), where float32 steps by 0.5 m.
    dtype = np.dtype([("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("camera", "<f4")])
    parts = []
    for name, pts in band_points.items():
        pts = np.asarray(pts, dtype=float).reshape(-1, 3)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        ros = pts @ ros_from_rigcal(np.eye(4))[:3, :3].T
        rec = np.empty(len(ros), dtype=dtype)
        rec["x"], rec["y"], rec["z"] = ros[:, 0], ros[:, 1], ros[:, 2]
        rec["camera"] = float(names.index(name)) if name in names else -1.0
        parts.append(rec)
    cloud = np.concatenate(parts) if parts else np.empty(0, dtype=dtype)
    kinds = {"<f8": 8, "<f4": 7}  # sensor_msgs/PointField FLOAT64, FLOAT32
    fields = [{"name": n, "offset": dtype.fields[n][1], "datatype": kinds[dtype.fields[n][0].str], "count": 1} for n in dtype.names]
    return {
        "header": ros_header(frame, stamp_ns),
        "height": 1,
        "width": int(cloud.size),
        "fields": fields,
        "is_bigendian": False,
        "point_step": dtype.itemsize,
        "row_step": dtype.itemsize * int(cloud.size),
        "data": cloud.tobytes(),
        "is_dense": True,
    }
