"""Whether a recording is usable at all: ROS 1 detection and the errors that say what a file holds."""

from __future__ import annotations

from typing import TYPE_CHECKING

from ...errors import InputError
from .container import Container
from .images import DEPTH_SCALE
from .schemas import FOX_IMAGE, ROS_IMAGE
from .text import list_text

if TYPE_CHECKING:
    from .collect import Pass

DEPTH_TYPES = f"{ROS_IMAGE} {'/'.join(DEPTH_SCALE)} or {FOX_IMAGE}"
ROS1_HINT = (
    "convert it to ROS 2 first (from the original .bag: `rosbags-convert --src in.bag --dst out --dst-storage mcap`, "
    "pip install rosbags; from a ROS 1 MCAP: `kappe in.mcap out`, pip install kappe)"
)


def is_ros1(box: Container, p: Pass) -> bool:
    """A ROS 1 recording: profile ``ros1``, or only ``ros1`` message encodings."""
    if box.profile == "ros1":
        return True
    encodings = {t.message_encoding for t in p.topics.values()}
    return bool(encodings) and encodings <= {"ros1"}


def ros1_error(box: Container, p: Pass) -> InputError:
    """ROS 1 is not read: say how to convert the file, and what it holds."""
    images = [f"{topic} ({enc})" for topic, (_, enc) in p.ros1_images.items()]
    depth = [i for i in images if any(e in i for e in DEPTH_SCALE)]
    if images and not depth:
        holds = f"it has no depth camera anyway (its images are {', '.join(images)}); found: "
    else:
        holds = "found: "
    return InputError(
        f"ROS 1 recording (profile {box.profile or 'none'}, ros1msg schemas) is not supported: rigcal reads "
        f"ROS 2 (cdr) and Foxglove (protobuf) MCAP; {ROS1_HINT}; {holds}{p.found_text(8)}",
        file=box.path,
    )


def with_health(box: Container, message: str) -> str:
    """``message`` with the file's truncation or damage, when that may explain it."""
    notes = [n for n in box.health_notes() if n.startswith(("truncated", "damaged"))]
    if notes:
        return message + f" (the file is {notes[0].replace(': the file ', ': it ', 1)})"
    if box.chunks_bad:
        return message + f" ({box.chunks_bad} damaged chunk(s) of the file were skipped, which may have held it)"
    return message


def check_usable(box: Container, p: Pass) -> None:
    """Raise the one-line InputError of a ROS 1 file or one without depth image topics."""
    if is_ros1(box, p):
        raise ros1_error(box, p)
    if not p.depth_topics():
        unsupported = [f"{t.topic}: {t.note}" for t in p.topics.values() if t.role == "unsupported" and t.note]
        extra = f"; not readable: {list_text(unsupported, 4)}" if unsupported else ""
        raise InputError(with_health(box, f"no depth image topics ({DEPTH_TYPES}); found: {p.found_text()}{extra}"), file=box.path)
