"""The ROS 2 and Foxglove message vocabulary that reading and writing share.

Schema names, the full ``ros2msg`` definitions rigcal writes (rosbag2 style: the
type, then each dependency after a separator line) and the conversion between
nanoseconds and the ``sec``/``nanosec`` (ROS 2) or ``seconds``/``nanos``
(protobuf) split of a timestamp.
"""

from __future__ import annotations

ROS_IMAGE = "sensor_msgs/msg/Image"
ROS_INFO = "sensor_msgs/msg/CameraInfo"
ROS_TF = "tf2_msgs/msg/TFMessage"
ROS_CLOUD = "sensor_msgs/msg/PointCloud2"
FOX_IMAGE, FOX_INFO = "foxglove.RawImage", "foxglove.CameraCalibration"
FOX_TF, FOX_TFS = "foxglove.FrameTransform", "foxglove.FrameTransforms"

NS_PER_S = 1_000_000_000


def norm_schema(name: str) -> str:
    """A schema name without the ROS 2 ``/msg/`` part (``pkg/msg/Type`` -> ``pkg/Type``, as in ROS 1)."""
    return name.replace("/msg/", "/")


def join_stamp(sec, nanosec) -> int:
    """Nanoseconds of a timestamp given as whole seconds and nanoseconds."""
    return int(sec) * NS_PER_S + int(nanosec)


def split_stamp(ns: int) -> tuple[int, int]:
    """(seconds, nanoseconds) of a timestamp in nanoseconds."""
    return int(ns // NS_PER_S), int(ns % NS_PER_S)


_SEP = "\n" + "=" * 80 + "\n"
_HEADER = """MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id"""
_TIME = """MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec"""

#: Full ros2msg definitions (rosbag2 style: the type, then each dependency after a separator).
MSGDEFS = {
    ROS_IMAGE: _SEP.join(
        [
            """std_msgs/Header header
uint32 height
uint32 width
string encoding
uint8 is_bigendian
uint32 step
uint8[] data""",
            _HEADER,
            _TIME,
        ]
    ),
    ROS_INFO: _SEP.join(
        [
            """std_msgs/Header header
uint32 height
uint32 width
string distortion_model
float64[] d
float64[9] k
float64[9] r
float64[12] p
uint32 binning_x
uint32 binning_y
sensor_msgs/RegionOfInterest roi""",
            _HEADER,
            _TIME,
            """MSG: sensor_msgs/RegionOfInterest
uint32 x_offset
uint32 y_offset
uint32 height
uint32 width
bool do_rectify""",
        ]
    ),
    ROS_TF: _SEP.join(
        [
            "geometry_msgs/TransformStamped[] transforms",
            """MSG: geometry_msgs/TransformStamped
std_msgs/Header header
string child_frame_id
geometry_msgs/Transform transform""",
            _HEADER,
            _TIME,
            """MSG: geometry_msgs/Transform
geometry_msgs/Vector3 translation
geometry_msgs/Quaternion rotation""",
            """MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z""",
            """MSG: geometry_msgs/Quaternion
float64 x 0
float64 y 0
float64 z 0
float64 w 1""",
        ]
    ),
    ROS_CLOUD: _SEP.join(
        [
            """std_msgs/Header header
uint32 height
uint32 width
sensor_msgs/PointField[] fields
bool is_bigendian
uint32 point_step
uint32 row_step
uint8[] data
bool is_dense""",
            _HEADER,
            _TIME,
            """MSG: sensor_msgs/PointField
uint8 INT8    = 1
uint8 UINT8   = 2
uint8 INT16   = 3
uint8 UINT16  = 4
uint8 INT32   = 5
uint8 UINT32  = 6
uint8 FLOAT32 = 7
uint8 FLOAT64 = 8
string name
uint32 offset
uint8 datatype
uint32 count""",
        ]
    ),
}
