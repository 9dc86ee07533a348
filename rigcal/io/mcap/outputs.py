"""Dialect back ends of the writers: the same calls write ROS 2 (``cdr``) or Foxglove (protobuf).

Each has ``image``, ``camera_info``, ``transforms``, ``metadata`` and ``finish``;
``transforms`` takes ``(parent, child, parent_from_child)`` edges. The Foxglove
one needs ``mcap-protobuf-support`` and ``foxglove-schemas-protobuf``.
"""

from __future__ import annotations

from ...rig import Intrinsics
from .schemas import MSGDEFS, ROS_IMAGE, ROS_INFO, ROS_TF, split_stamp
from .tf import tf_parts


def _compression(name: str):
    from mcap.writer import CompressionType

    table = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "": CompressionType.NONE, "none": CompressionType.NONE}
    if name not in table:
        raise ValueError(f"unknown compression {name!r} (zstd, lz4 or '')")
    return table[name]


def ros_header(frame_id: str, stamp_ns: int) -> dict:
    """A ``std_msgs/Header`` as the ROS 2 writer takes it."""
    sec, nanosec = split_stamp(stamp_ns)
    return {"stamp": {"sec": sec, "nanosec": nanosec}, "frame_id": frame_id}


def _transform_dict(parent: str, child: str, parent_from_child, stamp_ns: int) -> dict:
    (tx, ty, tz), (qx, qy, qz, qw) = tf_parts(parent_from_child)
    return {
        "header": ros_header(parent, stamp_ns),
        "child_frame_id": child,
        "transform": {
            "translation": {"x": tx, "y": ty, "z": tz},
            "rotation": {"x": qx, "y": qy, "z": qz, "w": qw},
        },
    }


def _camera_info_dict(intr: Intrinsics, frame_id: str, stamp_ns: int) -> dict:
    return {
        "header": ros_header(frame_id, stamp_ns),
        "height": intr.height,
        "width": intr.width,
        "distortion_model": "plumb_bob",
        "d": [0.0] * 5,
        "k": [intr.fx, 0.0, intr.cx, 0.0, intr.fy, intr.cy, 0.0, 0.0, 1.0],
        "r": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "p": [intr.fx, 0.0, intr.cx, 0.0, 0.0, intr.fy, intr.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        "binning_x": 0,
        "binning_y": 0,
        "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
    }


class _Out:
    """What both back ends share: MCAP metadata records and closing the file."""

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self.w.add_metadata(name, data)

    def finish(self) -> None:
        self.w.finish()


class Ros2Out(_Out):
    """ROS 2 messages (``cdr``) with the full ros2msg schemas of :data:`.schemas.MSGDEFS`."""

    def __init__(self, f, compression: str = "zstd", chunk_size: int = 1024 * 1024) -> None:
        from mcap_ros2.writer import Writer

        self.w = Writer(f, chunk_size=chunk_size, compression=_compression(compression))
        self.schemas = {name: self.w.register_msgdef(name, text) for name, text in MSGDEFS.items()}

    def message(self, topic: str, schema: str, msg: dict, log_time: int) -> None:
        self.w.write_message(topic, self.schemas[schema], msg, log_time=log_time, publish_time=log_time)

    def image(self, topic, frame_id, stamp_ns, log_time, h, w, encoding, step, data) -> None:
        msg = {
            "header": ros_header(frame_id, stamp_ns),
            "height": h, "width": w, "encoding": encoding, "is_bigendian": 0, "step": step, "data": data,
        }
        self.message(topic, ROS_IMAGE, msg, log_time)

    def camera_info(self, topic, intr, frame_id, stamp_ns, log_time) -> None:
        self.message(topic, ROS_INFO, _camera_info_dict(intr, frame_id, stamp_ns), log_time)

    def transforms(self, topic, edges, stamp_ns, log_time) -> None:
        self.message(topic, ROS_TF, {"transforms": [_transform_dict(p, c, pose, stamp_ns) for p, c, pose in edges]}, log_time)


class FoxgloveOut(_Out):
    """Foxglove messages (protobuf): RawImage, CameraCalibration, FrameTransforms."""

    def __init__(self, f, compression: str = "zstd", chunk_size: int = 1024 * 1024) -> None:
        from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
        from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
        from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
        from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
        from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
        from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
        from google.protobuf.timestamp_pb2 import Timestamp
        from mcap_protobuf.writer import Writer

        self.t = dict(
            CameraCalibration=CameraCalibration, FrameTransform=FrameTransform, FrameTransforms=FrameTransforms,
            Quaternion=Quaternion, RawImage=RawImage, Vector3=Vector3, Timestamp=Timestamp,
        )
        self.w = Writer(f, chunk_size=chunk_size, compression=_compression(compression))

    def _ts(self, ns: int):
        seconds, nanos = split_stamp(ns)
        return self.t["Timestamp"](seconds=seconds, nanos=nanos)

    def _write(self, topic: str, msg, log_time: int) -> None:
        self.w.write_message(topic, msg, log_time=log_time, publish_time=log_time)

    def image(self, topic, frame_id, stamp_ns, log_time, h, w, encoding, step, data) -> None:
        msg = self.t["RawImage"](timestamp=self._ts(stamp_ns), frame_id=frame_id, width=w, height=h, encoding=encoding, step=step, data=data)
        self._write(topic, msg, log_time)

    def camera_info(self, topic, intr, frame_id, stamp_ns, log_time) -> None:
        d = _camera_info_dict(intr, frame_id, stamp_ns)
        msg = self.t["CameraCalibration"](
            timestamp=self._ts(stamp_ns), frame_id=frame_id, width=intr.width, height=intr.height,
            distortion_model=d["distortion_model"], D=d["d"], K=d["k"], R=d["r"], P=d["p"],
        )
        self._write(topic, msg, log_time)

    def transforms(self, topic, edges, stamp_ns, log_time) -> None:
        items = []
        for parent, child, pose in edges:
            (tx, ty, tz), (qx, qy, qz, qw) = tf_parts(pose)  # foxglove.Quaternion: x, y, z, w
            items.append(
                self.t["FrameTransform"](
                    timestamp=self._ts(stamp_ns), parent_frame_id=parent, child_frame_id=child,
                    translation=self.t["Vector3"](x=tx, y=ty, z=tz),
                    rotation=self.t["Quaternion"](x=qx, y=qy, z=qz, w=qw),
                )
            )
        self._write(topic, self.t["FrameTransforms"](transforms=items), log_time)
