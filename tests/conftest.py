"""Small hand-made rigs for the format and CLI tests (the stages use rigcal.synth)."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from rigcal import poses
from rigcal.rig import DepthObservation, Intrinsics, Rig, Sensor


def small_rig(n: int = 3, width: int = 32, height: int = 24, seed: int = 0):
    """A rig of ``n`` cameras with random rigid poses and random depth (1..5 m, some holes)."""
    rng = np.random.default_rng(seed)
    sensors, world_from_camera, observations, raw = {}, {}, {}, {}
    for i in range(n):
        name = f"cam{i}"
        sensors[name] = Sensor(name, Intrinsics(50.0 + i, 51.0, width / 2 - 0.5, height / 2 - 0.5, width, height), model="test")
        world_from_camera[name] = poses.make_pose(poses.so3_exp(rng.normal(0, 0.5, 3)), rng.normal(0, 2, 3))
        frames = rng.uniform(1.0, 5.0, (5, height, width)).astype(np.float32)
        frames[rng.random(frames.shape) < 0.1] = np.nan
        conf = rng.uniform(1, 100, frames.shape).astype(np.float32)
        depth = np.nanmedian(frames, axis=0).astype(np.float32)
        observations[name] = DepthObservation(depth, np.median(conf, axis=0).astype(np.float32), 5)
        raw[name] = {"depth_map": frames, "confidence_map": conf, "timestamp_ns": np.arange(5, dtype=np.int64) * 66_000_000 + i}
    return Rig(sensors, world_from_camera, "cam0"), observations, raw


def filter_mcap(source, target, keep) -> None:
    """Copy the MCAP recording ``source`` to ``target`` with only the messages ``keep(topic, log_time)`` accepts."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(source, "rb") as f:
        messages = list(make_reader(f).iter_messages())
    with open(target, "wb") as out:
        writer, schemas, channels = Writer(out), {}, {}
        writer.start(profile="ros2")
        for schema, channel, message in messages:
            if not keep(channel.topic, message.log_time):
                continue
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(channel.topic, channel.message_encoding, schemas[schema.id])
            writer.add_message(channels[channel.id], message.log_time, message.data, message.publish_time)
        writer.finish()


def strip_summary(src, dst) -> None:
    """Copy an MCAP up to its DataEnd record and close it with a footer that has no summary."""
    data = Path(src).read_bytes()
    pos = 8
    while True:
        opcode, length = struct.unpack_from("<BQ", data, pos)
        pos += 9 + length
        if opcode == 0x0F:  # DataEnd
            break
    footer = struct.pack("<BQQQI", 0x02, 20, 0, 0, 0)
    Path(dst).write_bytes(data[:pos] + footer + data[:8])


def damage_chunks(src, dst, from_s: float) -> int:
    """Copy an MCAP with 16 bytes zeroed in the middle of every chunk logged from ``from_s`` (seconds from its
    start) on; the number of chunks damaged."""
    from rigcal.io.mcap.container import Container

    data = bytearray(Path(src).read_bytes())
    with Container(Path(src)) as box:
        late = [r for r in box.chunks if (r.log_start - box.start_ns) / 1e9 >= from_s]
    for r in late:
        data[r.offset + r.length // 2 : r.offset + r.length // 2 + 16] = bytes(16)
    Path(dst).write_bytes(bytes(data))
    return len(late)


def message_span(path) -> tuple[int, int]:
    """First and last log time of an MCAP recording."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        stats = make_reader(f).get_summary().statistics
    return stats.message_start_time, stats.message_end_time


@pytest.fixture
def rig_files(tmp_path):
    """A small HDF5 depth file and the objects it was written from."""
    from rigcal.io.hdf5 import write_depth_file

    rig, observations, raw = small_rig()
    path = write_depth_file(tmp_path / "rig.h5", rig, observations, raw)
    return path, rig, observations, raw


@pytest.fixture
def make_rig():
    """The :func:`small_rig` factory, for tests that need variants."""
    return small_rig
