"""Message dialects: ROS 2 (``cdr``) and Foxglove (``protobuf``) messages as rigcal's small records.

A channel becomes a :class:`Topic` (:func:`make_topic`): which schema it has,
which role it can play (depth, confidence, camera_info, tf, ...), and how its
messages decode into :class:`Image`, :class:`Info` or a list of :class:`Tf`.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

from mcap.records import Channel, Schema

from .schemas import FOX_IMAGE, FOX_INFO, FOX_TF, FOX_TFS, ROS_IMAGE, ROS_INFO, ROS_TF, join_stamp, norm_schema


@dataclass
class Image:
    """A ``sensor_msgs/msg/Image`` or ``foxglove.RawImage``."""

    frame_id: str
    stamp_ns: int
    width: int
    height: int
    encoding: str
    step: int
    bigendian: bool
    data: bytes


@dataclass
class Info:
    """A ``sensor_msgs/msg/CameraInfo`` or ``foxglove.CameraCalibration`` (with its topic and log time)."""

    frame_id: str
    stamp_ns: int
    width: int
    height: int
    k: list[float]
    d: list[float]
    model: str
    topic: str = ""
    log_time: int = 0


@dataclass
class Tf:
    """One ``parent_from_child`` transform of a TFMessage or FrameTransform(s)."""

    parent: str
    child: str
    stamp_ns: int
    translation: tuple[float, float, float]
    rotation_xyzw: tuple[float, float, float, float]


def _ros_stamp(header) -> int:
    return join_stamp(header.stamp.sec, header.stamp.nanosec)


def _pb_stamp(ts) -> int:
    return join_stamp(ts.seconds, ts.nanos)


def _ros_image(m) -> Image:
    return Image(m.header.frame_id, _ros_stamp(m.header), int(m.width), int(m.height), str(m.encoding), int(m.step), bool(m.is_bigendian), m.data)


def _fox_image(m) -> Image:
    return Image(m.frame_id, _pb_stamp(m.timestamp), int(m.width), int(m.height), str(m.encoding), int(m.step), False, m.data)


def _ros_info(m) -> Info:
    return Info(m.header.frame_id, _ros_stamp(m.header), int(m.width), int(m.height), list(m.k), list(m.d), str(m.distortion_model))


def _fox_info(m) -> Info:
    return Info(m.frame_id, _pb_stamp(m.timestamp), int(m.width), int(m.height), list(m.K), list(m.D), str(m.distortion_model))


def _ros_tf(m) -> list[Tf]:
    out = []
    for t in m.transforms:
        tr, q = t.transform.translation, t.transform.rotation
        out.append(Tf(t.header.frame_id, t.child_frame_id, _ros_stamp(t.header), (tr.x, tr.y, tr.z), (q.x, q.y, q.z, q.w)))
    return out


def _fox_one_tf(t) -> Tf:
    tr, q = t.translation, t.rotation  # foxglove.Quaternion is x, y, z, w
    rotation = (q.x, q.y, q.z, q.w) if t.HasField("rotation") else (0.0, 0.0, 0.0, 1.0)  # unset = identity
    return Tf(t.parent_frame_id, t.child_frame_id, _pb_stamp(t.timestamp), (tr.x, tr.y, tr.z), rotation)


def _fox_tf(m) -> list[Tf]:
    return [_fox_one_tf(m)]


def _fox_tfs(m) -> list[Tf]:
    return [_fox_one_tf(t) for t in m.transforms]


# Keyed by normalised schema name (see :func:`.schemas.norm_schema`).
_ROS2 = {norm_schema(ROS_IMAGE): ("image", _ros_image), norm_schema(ROS_INFO): ("info", _ros_info), norm_schema(ROS_TF): ("tf", _ros_tf)}
_FOXGLOVE = {
    FOX_IMAGE: ("image", _fox_image),
    FOX_INFO: ("info", _fox_info),
    FOX_TF: ("tf", _fox_tf),
    FOX_TFS: ("tf", _fox_tfs),
}


def ros1_image_encoding(data: bytes) -> tuple[str, str] | None:
    """(frame_id, encoding) of a ROS 1 ``sensor_msgs/Image``, for saying what a ROS 1 file holds."""
    try:
        off = 12  # seq, stamp.secs, stamp.nsecs
        (n,) = struct.unpack_from("<I", data, off)
        frame_id = data[off + 4 : off + 4 + n].decode()
        off += 4 + n + 8  # frame_id, height, width
        (n,) = struct.unpack_from("<I", data, off)
        return frame_id, data[off + 4 : off + 4 + n].decode()
    except (struct.error, UnicodeDecodeError):
        return None


@dataclass
class Topic:
    """What one channel is and how much of it there is."""

    topic: str
    schema: str
    schema_encoding: str
    message_encoding: str
    count: int = 0
    role: str = "other"  # depth | confidence | image | camera_info | tf | other | unsupported
    kind: str | None = None  # image | info | tf for decodable channels
    decode: Any = None
    convert: Any = None
    encoding: str | None = None  # image encoding of the first message
    frame_id: str | None = None
    width: int | None = None
    height: int | None = None
    static: bool = False
    note: str | None = None  # why it cannot be used
    bad_messages: int = 0
    first_log: int | None = None  # log-time span of its messages
    last_log: int | None = None


class Decoders:
    """One decoder factory per encoding, created on first use (protobuf only when needed)."""

    def __init__(self) -> None:
        self._ros2 = self._pb = None

    def ros2(self):
        if self._ros2 is None:
            from mcap_ros2.decoder import DecoderFactory

            self._ros2 = DecoderFactory()
        return self._ros2

    def protobuf(self):
        if self._pb is None:
            from mcap_protobuf.decoder import DecoderFactory  # ImportError handled by the caller

            self._pb = DecoderFactory()
        return self._pb


def make_topic(schema: Schema | None, channel: Channel, decoders: Decoders) -> Topic:
    """The :class:`Topic` of a channel: role and decoder, or role ``unsupported`` with a note."""
    sname = schema.name if schema is not None else ""
    senc = schema.encoding if schema is not None else ""
    t = Topic(channel.topic, sname, senc, channel.message_encoding)
    norm = norm_schema(sname)
    table = None
    if channel.message_encoding == "cdr":
        table = _ROS2
    elif channel.message_encoding == "protobuf":
        table = _FOXGLOVE
    if table is None or norm not in table:
        if norm in _ROS2 or norm in _FOXGLOVE or sname.startswith("foxglove."):
            t.role, t.note = "unsupported", f"message encoding {channel.message_encoding!r} is not read"
        return t
    t.kind, t.convert = table[norm]
    t.role = {"image": "image", "info": "camera_info", "tf": "tf"}[t.kind]
    t.static = "tf_static" in channel.topic
    try:
        factory = decoders.ros2() if table is _ROS2 else decoders.protobuf()
        t.decode = factory.decoder_for(channel.message_encoding, schema)
    except ImportError:
        t.role, t.kind = "unsupported", None
        t.note = "Foxglove protobuf messages need the package mcap-protobuf-support"
    except Exception as exc:  # noqa: BLE001 - a schema the decoder cannot parse
        t.role, t.kind = "unsupported", None
        t.note = f"schema {sname} ({senc}) cannot be parsed: {exc}"
    if t.kind is not None and t.decode is None:
        t.role, t.kind = "unsupported", None
        t.note = f"schema encoding {senc!r} is not supported (expected ros2msg or protobuf)"
    return t
