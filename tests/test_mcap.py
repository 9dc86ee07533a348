"""MCAP recordings: ROS 2 and Foxglove round trips, tf chaining, time windows, knocks, export,
one-line errors for bad files, and the real recordings of the shared real-data folder beside the repository."""

from __future__ import annotations

import struct
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from rigcal import poses
from rigcal.errors import InputError
from rigcal.io import read_dataset
from rigcal.io.hdf5 import read_depth_file, write_depth_file
from rigcal.io.mcap import (
    camera_name,
    describe_mcap,
    export_mcap,
    is_mcap,
    iter_frame_sets,
    knock_pose,
    read_mcap,
    recording_depth_span,
    rigcal_from_ros,
    ros_from_rigcal,
    write_scene_mcap,
)
from rigcal.io.mcap.collect import Pass
from rigcal.io.mcap.container import Container
from rigcal.io.mcap.schemas import MSGDEFS
from rigcal.io.mcap.tf import RIGCAL_FROM_ROS
from rigcal.io.mcap.window import Window
from rigcal.io.mcap.writer import LATENCY_NS
from rigcal.pooling import pool_confidence, pool_median
from rigcal.synth import SynthConfig, generate

from conftest import strip_summary

REALDATA = Path(__file__).parents[1].parent / "shared" / "realdata" / "mcap"
OUSTER = REALDATA / "pointcloudset_ouster_os1" / "ouster_os1_ros1.mcap"
CDR_TEST = REALDATA / "rosbag2_cdr_test" / "cdr_test_0.mcap"


@pytest.fixture(scope="module")
def scene():
    return generate(SynthConfig(scene="furnished", cameras=3, width=320, height=180, frames=4, seed=1))


@pytest.fixture(scope="module")
def scene6():
    return generate(SynthConfig(scene="furnished", cameras=2, width=160, height=90, frames=6, seed=2))


@pytest.fixture(scope="module")
def ros2_file(scene, tmp_path_factory):
    path = tmp_path_factory.mktemp("mcap") / "scene.mcap"
    meta = write_scene_mcap(scene, path)
    return path, meta


def test_a_camera_whose_depth_topic_is_missing_is_named(ros2_file, tmp_path):
    """cam1 keeps its CameraInfo and tf but gives no depth: the recording is read without it, with a warning naming it."""
    from conftest import filter_mcap

    out = tmp_path / "damaged.mcap"
    filter_mcap(ros2_file[0], out, lambda topic, t: topic != "/cam1/depth/depth_registered")
    ds = read_mcap(out)
    assert sorted(ds.rig.names) == ["cam0", "cam2"]
    assert any("cam1" in w and "/cam1/depth/camera_info" in w and "left out" in w for w in ds.warnings), ds.warnings


def test_a_depth_topic_that_is_not_depth_is_named():
    """A topic named depth whose encoding is not a depth encoding (collect notes why) is warned about."""
    from types import SimpleNamespace

    from rigcal.io.mcap.cameras import unused_depth

    topics = {"/cam1/depth/depth_registered": SimpleNamespace(topic="/cam1/depth/depth_registered", role="image",
                                                              note="encoding rgb8 is not depth"),
              "/cam0/rgb": SimpleNamespace(topic="/cam0/rgb", role="image", note="encoding rgb8 is not depth")}
    infos = [SimpleNamespace(topic="/cam1/depth/camera_info", frame_id="cam1_optical_frame")]
    warnings = unused_depth(SimpleNamespace(topics=topics, infos=infos), chosen={"cam0_optical_frame": "/cam0/depth"})
    assert len(warnings) == 2 and "/cam1/depth/depth_registered" in warnings[0] and "rgb8" in warnings[0]
    assert "camera 'cam1'" in warnings[1] and "left out" in warnings[1]
    # A device with depth on a topic of its own is not warned about: an Azure Kinect's colour image registered
    # to depth, a RealSense's depth CameraInfo beside its aligned depth (another frame_id).
    topics = {"/k4a/rgb_to_depth/image_raw": SimpleNamespace(topic="/k4a/rgb_to_depth/image_raw", role="image", note="encoding bgra8 is not depth")}
    infos = [SimpleNamespace(topic="/camera/depth/camera_info", frame_id="camera_depth_optical_frame")]
    chosen = {"depth_camera_link": "/k4a/depth/image_raw", "camera_color_optical_frame": "/camera/aligned_depth_to_color/image_raw"}
    assert unused_depth(SimpleNamespace(topics=topics, infos=infos), chosen) == []


def assert_same_rig(ds, scene, atol=1e-9):
    assert ds.rig.names == scene.initial.names
    for name in scene.initial.names:
        assert ds.rig.sensors[name].intrinsics == scene.initial.sensors[name].intrinsics
        np.testing.assert_allclose(ds.rig.world_from_camera[name], scene.initial.world_from_camera[name], atol=atol, rtol=0)
        assert ds.has_initial_pose[name]


# --- round trips ------------------------------------------------------------------------


def test_ros2_round_trip_matches_hdf5_path(scene, ros2_file, tmp_path):
    path, meta = ros2_file
    ds = read_mcap(path)
    assert ds.warnings == []
    assert ds.rig.reference == "cam0"
    assert_same_rig(ds, scene)
    # The HDF5 path pools the same raw frames: results must be identical.
    h5 = write_depth_file(tmp_path / "scene.h5", scene.initial, scene.observations, scene.raw_frames, write_pooled=False)
    ref = read_depth_file(h5)
    for name in scene.initial.names:
        obs, raw = ds.observations[name], scene.raw_frames[name]
        np.testing.assert_array_equal(obs.depth, ref.observations[name].depth)
        np.testing.assert_array_equal(obs.depth, pool_median(raw["depth_map"]))
        np.testing.assert_array_equal(obs.confidence, ref.observations[name].confidence)
        assert obs.frame_count == 4
        np.testing.assert_array_equal(obs.timestamps_ns, raw["timestamp_ns"])
    assert ds.meta["mcap"]["frame_ids"] == {n: f"{n}_optical_frame" for n in scene.initial.names}
    assert meta["cameras"]["cam1"]["depth_topic"] == "/cam1/depth/depth_registered"


def test_read_dataset_dispatches_mcap_with_options(ros2_file):
    path, _ = ros2_file
    ds = read_dataset(path, reference="cam2", max_frames=2)
    assert ds.rig.reference == "cam2"
    assert all(o.frame_count == 2 for o in ds.observations.values())
    assert any("pooled 2 spread evenly" in w for w in ds.warnings)


def test_max_frames_spreads_frames_and_keeps_their_confidence(scene, ros2_file):
    path, _ = ros2_file
    ds = read_mcap(path, max_frames=2)
    for name in scene.initial.names:
        raw = scene.raw_frames[name]
        pick = [0, 2]  # evenly spread over the 4 frames
        np.testing.assert_array_equal(ds.observations[name].timestamps_ns, raw["timestamp_ns"][pick])
        np.testing.assert_array_equal(ds.observations[name].depth, pool_median(raw["depth_map"][pick]))
        np.testing.assert_array_equal(ds.observations[name].confidence, pool_confidence(raw["confidence_map"][pick], raw["depth_map"][pick]))
    assert ds.meta["mcap"]["frames_in_window"] == {n: 4 for n in scene.initial.names}


def test_rep103_mapping_written_to_tf_is_z_up(scene, ros2_file):
    """The tf in the file is Z-up: ROS z is rigcal's height, ROS y is rigcal's -z."""
    path, _ = ros2_file
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        (msg,) = [m for _, _, _, m in reader.iter_decoded_messages(topics=["/tf_static"])]
    by_child = {t.child_frame_id: t for t in msg.transforms}
    assert set(by_child) == {f"{n}_optical_frame" for n in scene.initial.names}
    for name in scene.initial.names:
        t = by_child[f"{name}_optical_frame"]
        assert t.header.frame_id == "map"
        x, y, z = scene.initial.world_from_camera[name][:3, 3]
        tr = t.transform.translation
        np.testing.assert_allclose([tr.x, tr.y, tr.z], [x, -z, y], atol=1e-12)
        q = t.transform.rotation
        rot = poses.matrix_from_quat_xyzw([q.x, q.y, q.z, q.w])
        assert rot[2, 2] < -0.3  # the optical axis points down in the Z-up world: cameras look at the floor
    assert np.allclose(RIGCAL_FROM_ROS[:3, :3] @ [0, 0, 1], [0, 1, 0])  # ROS up is rigcal up
    pose = scene.initial.world_from_camera["cam1"]
    np.testing.assert_allclose(rigcal_from_ros(ros_from_rigcal(pose)), pose, atol=1e-15)


def test_16uc1_millimetres(scene, tmp_path):
    path = tmp_path / "mm.mcap"
    write_scene_mcap(scene, path, depth_encoding="16UC1", confidence=False)
    ds = read_mcap(path)
    assert_same_rig(ds, scene)
    for name in scene.initial.names:
        frames = scene.raw_frames[name]["depth_map"]
        mm = np.where(np.isfinite(frames), np.rint(frames * 1000.0), 0.0).astype(np.uint16)
        expected = pool_median(np.where(mm > 0, mm.astype(np.float32) * np.float32(1e-3), np.nan))
        np.testing.assert_allclose(ds.observations[name].depth, expected, rtol=1e-6)
        both = np.isfinite(expected)
        assert np.nanmax(np.abs(ds.observations[name].depth - pool_median(frames))[both]) <= 0.5e-3 + 1e-6
        assert ds.observations[name].confidence is None


@pytest.mark.parametrize("layout", ["chain", "inverted"])
def test_tf_chain_through_base_link_both_directions(scene, tmp_path, layout):
    """map → base_link → camera, and base_link as the root with map below it (an edge walked backwards)."""
    path = tmp_path / f"{layout}.mcap"
    write_scene_mcap(scene, path, tf_layout=layout)
    ds = read_mcap(path)
    assert "base_link" in ds.meta["mcap"]["tf_frames"]
    assert_same_rig(ds, scene)


def test_a_tf_that_puts_a_camera_absurdly_far_is_one_error(scene, tmp_path):
    """As in an HDF5 file or calibration.json, a camera 1e300 m out is refused (kiss-icp printed 'voxel coord is
    out of range' for it, over and over)."""
    far = scene.initial.with_poses({"cam1": poses.make_pose(np.eye(3), [1e300, 0.0, 0.0])})
    path = tmp_path / "far.mcap"
    write_scene_mcap(replace(scene, initial=far), path)
    with pytest.raises(InputError, match=r"camera 'cam1': tf: its position is 1e\+300 m"):
        read_mcap(path)


def test_dynamic_tf_topic(scene, tmp_path):
    path = tmp_path / "tf.mcap"
    write_scene_mcap(scene, path, tf_topic="/tf", tf_layout="chain")
    ds = read_mcap(path)
    assert_same_rig(ds, scene)
    assert ds.warnings == []


def test_foxglove_round_trip(scene, tmp_path):
    pytest.importorskip("foxglove_schemas_protobuf")
    path = tmp_path / "fox.mcap"
    write_scene_mcap(scene, path, dialect="foxglove")
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert {s.name for s in summary.schemas.values()} == {"foxglove.RawImage", "foxglove.CameraCalibration", "foxglove.FrameTransforms"}
    ds = read_mcap(path)
    assert ds.warnings == []
    assert_same_rig(ds, scene)
    for name in scene.initial.names:
        raw = scene.raw_frames[name]
        np.testing.assert_array_equal(ds.observations[name].depth, pool_median(raw["depth_map"]))
        np.testing.assert_array_equal(ds.observations[name].confidence, pool_confidence(raw["confidence_map"], raw["depth_map"]))
    assert describe_mcap(path)["dialect"] == "foxglove"


# --- time ---------------------------------------------------------------------------------


def test_time_window_selects_frames(scene6, tmp_path):
    path = tmp_path / "w.mcap"
    meta = write_scene_mcap(scene6, path)
    rec = meta["recording_start_ns"]
    period = scene6.meta["frame_period_ns"]
    ref0 = scene6.raw_frames["cam0"]["timestamp_ns"][0] + LATENCY_NS
    lo, hi = ref0 + 0.5 * period, ref0 + 3.5 * period  # frames 1, 2, 3 of every camera (offsets are a few ms)
    ds = read_mcap(path, start=(lo - rec) / 1e9, end=(hi - rec) / 1e9)
    for name in scene6.initial.names:
        raw = scene6.raw_frames[name]
        assert ds.observations[name].frame_count == 3
        np.testing.assert_array_equal(ds.observations[name].timestamps_ns, raw["timestamp_ns"][1:4])
        np.testing.assert_array_equal(ds.observations[name].depth, pool_median(raw["depth_map"][1:4]))
    absolute = read_mcap(path, start=int(lo), end=int(hi))  # ints >= 1e15 are absolute ns
    for name in scene6.initial.names:
        np.testing.assert_array_equal(absolute.observations[name].timestamps_ns, ds.observations[name].timestamps_ns)
    with pytest.raises(InputError, match=r"no depth frames in the time window 10\.00 s–11\.00 s \(the recording spans 0\.00–0\.3"):
        read_mcap(path, start=10.0, end=11.0)
    with pytest.raises(InputError, match="ends before it starts"):
        read_mcap(path, start=0.3, end=0.1)


def _copy_mcap(src: Path, dst: Path, edit) -> None:
    """Copy a ROS 2 recording message by message, one message per chunk. ``edit(topic, k, count, data, decode)``
    gets the k-th of the ``count`` messages of a topic (``decode()`` decodes it afresh) and returns what to
    write instead: (bytes or message, log_time) pairs (a log time: written after the rest at that time;
    None: here, at its own)."""
    from mcap.writer import Writer
    from mcap_ros2._dynamic import serialize_dynamic

    with open(src, "rb") as f:
        reader = make_reader(f)
        summary, profile = reader.get_summary(), reader.get_header().profile
        messages = list(reader.iter_messages(log_time_order=False))
    counts: dict[str, int] = {}
    for _, channel, _ in messages:
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
    decoders = DecoderFactory()
    with open(dst, "wb") as out:
        writer = Writer(out, chunk_size=1)
        writer.start(profile=profile, library="test")
        schema_ids = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
        channel_ids = {c.id: writer.register_channel(c.topic, c.message_encoding, schema_ids[c.schema_id]) for c in summary.channels.values()}
        seen: dict[str, int] = {}
        tail = []
        for schema, channel, msg in messages:
            k = seen[channel.topic] = seen.get(channel.topic, -1) + 1
            decode = lambda data=msg.data, schema=schema, channel=channel: decoders.decoder_for(channel.message_encoding, schema)(data)  # noqa: E731
            for payload, at in edit(channel.topic, k, counts[channel.topic], msg.data, decode):
                data = payload if isinstance(payload, bytes) else serialize_dynamic(schema.name, schema.data.decode())[schema.name](payload)
                if at is None:
                    writer.add_message(channel_ids[channel.id], msg.log_time, data, msg.publish_time, msg.sequence)
                else:
                    tail.append((channel_ids[channel.id], data, at))
        for channel_id, data, at in tail:
            writer.add_message(channel_id, at, data, at)
        writer.finish()


def _window_read_counts(path: Path, start: float, end: float, cache=None) -> tuple[int, int, int]:
    from rigcal.io.mcap.collect import Pass
    from rigcal.io.mcap.container import open_mcap
    from rigcal.io.mcap.window import make_window

    with open_mcap(path) as box:
        Pass(box, make_window(start, end, box.start_ns, path), "all", cache=cache).run()
        return box.chunks_read, box.chunks_skipped, box.chunks_total


def _same_dataset(a, b) -> None:
    assert a.warnings == b.warnings and a.meta == b.meta and a.rig.names == b.rig.names
    for name in a.rig.names:
        np.testing.assert_array_equal(a.rig.world_from_camera[name], b.rig.world_from_camera[name])
        assert a.rig.sensors[name] == b.rig.sensors[name]
        oa, ob = a.observations[name], b.observations[name]
        np.testing.assert_array_equal(oa.depth, ob.depth)
        np.testing.assert_array_equal(oa.confidence, ob.confidence)
        np.testing.assert_array_equal(oa.timestamps_ns, ob.timestamps_ns)


@pytest.mark.parametrize("case", ["/tf at 10 Hz in every chunk", "camera mounts in one /tf message"])
def test_a_replay_s_later_windows_take_the_transforms_of_chunks_an_earlier_one_read(scene6, tmp_path, monkeypatch, case):
    """With /tf in every chunk (the ZED wrapper publishes odom → camera at the frame rate) no chunk could be
    left unread, and each window of a replay decompressed the whole recording. Windows sharing a cache
    feed the transforms and camera infos of the chunks an earlier window read, and read the same."""
    from rigcal.io.mcap.collect import ChunkCache
    from rigcal.replay import time_windows

    path = tmp_path / "w.mcap"
    if case == "/tf at 10 Hz in every chunk":
        write_scene_mcap(scene6, path, tf_topic="/tf", tf_layout="chain", chunk_size=96 * 1024)
    else:
        written = tmp_path / "written.mcap"
        write_scene_mcap(scene6, written, tf_topic="/tf", tf_layout="chain")

        def edit(topic, k, count, data, decode):
            if topic != "/tf":
                return [(data, None)]
            m = decode()  # map → base_link at 10 Hz, the mounts once, in the first window
            m.transforms = [t for t in m.transforms if (t.child_frame_id == "base_link") == (k != 1)]
            return [(m, None)]

        _copy_mcap(written, path, edit)
    with Container(path) as box:
        duration = box.duration_s
    windows = time_windows(duration + 1e-6, None, 3)
    cache, with_cache = ChunkCache(), []
    for start, end in windows:
        with_cache.append(_window_read_counts(path, start, end, cache))
        assert with_cache[-1][0] + with_cache[-1][1] == with_cache[-1][2]
    cache, datasets = ChunkCache(), [read_mcap(path, start=a, end=b, cache=cache) for a, b in windows]
    without = [_window_read_counts(path, a, b) for a, b in windows]
    assert sum(n for _, n, _ in with_cache[1:]) > sum(n for _, n, _ in without[1:])
    monkeypatch.setattr(ChunkCache, "LIMIT", 3)  # a full cache keeps what it has; the rest is read again
    small = ChunkCache()
    bounded = [read_mcap(path, start=a, end=b, cache=small) for a, b in windows]
    assert 0 < small.held <= 3
    monkeypatch.setattr(Container, "indexed", property(lambda self: False))
    for dataset, other, (a, b) in zip(datasets, bounded, windows):
        full = read_mcap(path, start=a, end=b)
        _same_dataset(dataset, full)
        _same_dataset(other, full)


def test_an_index_that_leaves_out_a_channel_is_not_trusted(scene6, tmp_path):
    """A chunk's message indexes must list what the summary's chunk index does (here without statistics,
    which would otherwise show the missing messages): else a chunk with /tf_static could be left unread."""
    path = tmp_path / "w.mcap"
    write_scene_mcap(scene6, path)
    with Container(path) as box:
        assert box.indexed
        first_index = next(r for r in box.layout.records if r.opcode == 0x07)
        statistics = next(r for r in box.layout.records if r.opcode == 0x0B)
    data = bytearray(path.read_bytes())
    data[first_index.offset - 9] = data[statistics.offset - 9] = 0x80  # unknown opcodes: skipped by readers
    broken = tmp_path / "partial_index.mcap"
    broken.write_bytes(bytes(data))
    with Container(broken) as box:
        assert box.statistics is None and not box.indexed
    assert_same_rig(read_mcap(broken, start=0.1, end=0.3), scene6)


def _damage_info_chunks(path: Path, start: float, end: float) -> int:
    """Break the CRC of every chunk holding a camera info logged in the window (in place); how many."""
    from rigcal.io.mcap.container import open_mcap
    from rigcal.io.mcap.window import make_window

    with open_mcap(path) as box:
        window = make_window(start, end, box.start_ns, path)
        infos = {c.id for c in box.channels.values() if "camera_info" in c.topic}
        chunks = [r for r in box.layout.records if r.opcode == 0x06
                  and any(ch in infos and window.contains_any(t) for ch, t in box.chunk_messages(r).items())]
    data = bytearray(path.read_bytes())
    for r in chunks:
        data[r.offset + r.length - 8 : r.offset + r.length - 4] = b"\0\0\0\0"
    path.write_bytes(bytes(data))
    return len(chunks)


def _ends_only_the_last_changed(k, count, m):
    """Keep a topic's first and last message; the last with fx 1 % larger, or a tf moved 5 cm."""
    if 0 < k < count - 1:
        return []
    if k == count - 1:
        if hasattr(m, "k"):
            m.k[0] *= 1.01
        else:
            m.transforms[0].transform.translation.x += 0.05
    return [(m, None)]


@pytest.mark.parametrize(
    "case", ["as written", "camera infos at the ends", "tf at the ends", "static tf again at the end", "first depth frame undecodable",
             "camera mounts in one /tf message", "the window's camera infos undecodable", "the window's camera infos in damaged chunks",
             "foxglove"],
)
def test_a_window_leaves_the_chunks_outside_it_unread_and_reads_the_same(scene6, tmp_path, monkeypatch, case):
    """A replay reads each window; decompressing the whole recording for each was most of its time
    (a 1.4 GB, 60-frame HD720 recording: 6 s a window). A chunk logged outside the window is left unread
    when it holds only images and camera infos the window has too (never transforms); the same dataset
    comes out, whichever camera info or transform the reader then takes."""
    if case == "foxglove":
        pytest.importorskip("foxglove_schemas_protobuf")
    written = tmp_path / "w.mcap"
    meta = write_scene_mcap(scene6, written, tf_topic="/tf" if case in ("tf at the ends", "camera mounts in one /tf message") else None,
                            tf_layout="chain" if case == "camera mounts in one /tf message" else "direct",
                            dialect="foxglove" if case == "foxglove" else "ros2")
    path = tmp_path / "one_message_per_chunk.mcap"
    period, rec = scene6.meta["frame_period_ns"], meta["recording_start_ns"]
    start = (scene6.raw_frames["cam0"]["timestamp_ns"][2] + LATENCY_NS - rec - period / 2) / 1e9
    end = start + 2 * period / 1e9  # frames 2 and 3 of 6

    def edit(topic, k, count, data, decode):
        if case == "camera infos at the ends" and "camera_info" in topic or case == "tf at the ends" and topic == "/tf":
            return _ends_only_the_last_changed(k, count, decode())
        if case == "static tf again at the end" and topic == "/tf_static":  # and once in the window
            moved = decode()
            for t in moved.transforms:
                t.transform.translation.x += 0.05
            return [(data, None), (data, rec + int(1e9 * (start + end) / 2)), (moved, rec + 10**10)]
        if case == "first depth frame undecodable" and topic.endswith("depth_registered") and k == 0:
            return [(data[:40], None)]
        if case == "the window's camera infos undecodable" and "camera_info" in topic and k in (2, 3):
            return [(data[:30], None)]  # the reader falls back on the others: the last, fx 1 % larger
        if case.startswith("the window's camera infos") and "camera_info" in topic and k == count - 1:
            return _ends_only_the_last_changed(k, count, decode())
        if case == "camera mounts in one /tf message" and topic == "/tf":  # map → base_link at 10 Hz, the mounts once
            m = decode()
            m.transforms = [t for t in m.transforms if (t.child_frame_id == "base_link") == (k != 1)]
            return [(m, None)]
        return [(data, None)]

    _copy_mcap(written, path, edit)
    damaged = _damage_info_chunks(path, start, end) if case.endswith("damaged chunks") else 0
    read, skipped, total = _window_read_counts(path, start, end)
    if case.startswith("the window's camera infos"):  # read again, all of it (but the damaged chunks)
        assert skipped == 0 and read == total - damaged
    else:
        assert skipped > total / 3 and read + skipped == total
    windowed = read_mcap(path, start=start, end=end)
    assert windowed.rig.names == scene6.initial.names and all(o.frame_count == 2 for o in windowed.observations.values())
    described = describe_mcap(path)  # `rigcal inspect`: the chunks after the first looks are counted from the index
    assert described["chunks"]["read"] < total
    monkeypatch.setattr(Container, "indexed", property(lambda self: False))
    assert _window_read_counts(path, start, end)[1:] == (0, total)
    _same_dataset(windowed, read_mcap(path, start=start, end=end))
    everything = describe_mcap(path)
    assert everything["chunks"]["read"] == total - damaged
    # The note on the chunks counted differs; and a damaged chunk shows only when it is read (its messages are
    # counted from the index when it is not).
    differ = {"chunks", "health"} | ({"messages", "topics", "cameras"} if damaged else set())
    assert {k: v for k, v in described.items() if k not in differ} == {k: v for k, v in everything.items() if k not in differ}
    if not damaged:
        assert described["health"][:-1] == everything["health"] and "counted from the index, not read" in described["health"][-1]
    truth = read_mcap(written)
    name = scene6.initial.names[0]
    if case in ("camera infos at the ends", "the window's camera infos undecodable", "the window's camera infos in damaged chunks"):
        assert windowed.rig.sensors[name].intrinsics.fx == pytest.approx(1.01 * truth.rig.sensors[name].intrinsics.fx)
    elif case in ("tf at the ends", "static tf again at the end"):
        moved = np.linalg.norm(windowed.rig.world_from_camera[name][:3, 3] - truth.rig.world_from_camera[name][:3, 3])
        assert moved == pytest.approx(0.05, abs=1e-6)
    elif case == "first depth frame undecodable":  # the camera was dropped, by `rigcal inspect` too
        assert [c["name"] for c in describe_mcap(path)["cameras"]] == scene6.initial.names


def test_iter_frame_sets_groups_by_nearest_stamp(scene, ros2_file):
    path, _ = ros2_file
    sets = list(iter_frame_sets(path))
    stamps = scene.raw_frames["cam0"]["timestamp_ns"]
    assert [s.time_ns for s in sets] == list(stamps)
    for k, (time_ns, depth) in enumerate(sets):
        assert set(depth) == set(scene.initial.names)
        for name, d in depth.items():
            raw = scene.raw_frames[name]["depth_map"][k]
            np.testing.assert_array_equal(d, np.where(np.isfinite(raw) & (raw > 0), raw, np.nan))
    # The cameras are a few ms apart: a 1 µs tolerance groups nothing.
    assert list(iter_frame_sets(path, sync_tolerance_ms=0.001)) == []
    alone = list(iter_frame_sets(path, sync_tolerance_ms=0.001, complete_only=False, reference="cam1"))
    assert len(alone) == 4 and all(set(s.depth) == {"cam1"} for s in alone)


@pytest.mark.parametrize("complete_only", [True, False])
def test_an_undecodable_frame_does_not_hold_up_the_later_sets(scene, ros2_file, monkeypatch, complete_only):
    """One camera's frame of the first set cannot be decoded: that set loses it, and every later set is
    still yielded as soon as its own frames are read (not after the whole file)."""
    import rigcal.io.mcap.framesets as framesets

    path, _ = ros2_file
    first = int(scene.raw_frames["cam1"]["timestamp_ns"][0])
    decoded = []

    def depth_array(img, *args, **kwargs):
        if img.stamp_ns == first:
            raise ValueError("image data is cut short")
        decoded.append(img.stamp_ns)
        return real(img, *args, **kwargs)

    real = framesets.depth_array
    monkeypatch.setattr(framesets, "depth_array", depth_array)
    names = scene.initial.names
    seen = []
    for fs in iter_frame_sets(path, complete_only=complete_only):
        seen.append((fs.time_ns, set(fs.depth), len(decoded)))
    stamps = list(scene.raw_frames["cam0"]["timestamp_ns"])
    expected = stamps if not complete_only else stamps[1:]
    assert [t for t, _, _ in seen] == expected
    assert all(cams == set(names) for t, cams, _ in seen if t != stamps[0])
    if not complete_only:
        assert seen[0][1] == set(names) - {"cam1"}
    # Streaming: when set k is yielded, at most the frames of the sets up to k (plus one in flight) are decoded.
    for k, (_, _, n_decoded) in enumerate(seen):
        sets_up_to = stamps.index(seen[k][0]) + 1
        assert n_decoded <= len(names) * sets_up_to + len(names)


def test_unsynchronised_streams_warn(scene6, tmp_path):
    path = tmp_path / "w.mcap"
    write_scene_mcap(scene6, path)
    ds = read_mcap(path, sync_tolerance_ms=0.001)
    assert any("frames of 'cam0' have a 'cam1' frame within ±0.001 ms" in w for w in ds.warnings)


# --- knocks -------------------------------------------------------------------------------


def test_knocked_camera_is_rendered_from_its_new_pose(tmp_path):
    scene = generate(SynthConfig(scene="noise-free", cameras=2, width=160, height=90, frames=6, seed=4))
    path = tmp_path / "knock.mcap"
    meta = write_scene_mcap(scene, path, knock_camera="cam1", knock_at=0.5, knock_yaw_deg=1.0, knock_translation_m=0.02)
    knock = meta["knock"]
    assert knock["method"] == "rendered" and knock["first_frame"] == 3
    after = np.array(knock["true_world_from_camera_after"])
    seen = generate(scene.config, true_poses={"cam1": after}, only=["cam1"])
    assert set(seen.raw_frames) == {"cam1"} and np.array_equal(seen.initial.world_from_camera["cam1"], scene.initial.world_from_camera["cam1"])
    np.testing.assert_array_equal(seen.truth.world_from_camera["cam1"], after)
    post = read_mcap(path, start=knock["time_s"])
    np.testing.assert_array_equal(post.observations["cam1"].depth, np.where(np.isfinite(seen.true_depth["cam1"]), seen.true_depth["cam1"], np.nan).astype(np.float32))
    pre = read_mcap(path, end=knock["time_s"] - 1e-4)
    np.testing.assert_array_equal(pre.observations["cam1"].depth, pool_median(scene.raw_frames["cam1"]["depth_map"][:3]))
    with pytest.raises(ValueError, match="unknown cameras"):
        generate(scene.config, true_poses={"cam9": after})


def test_knock_is_recorded_and_geometrically_consistent(tmp_path):
    """A scene that cannot be generated again (no config): the knocked frames are re-projected."""
    scene = generate(SynthConfig(scene="noise-free", cameras=2, width=160, height=90, frames=6, seed=4))
    scene = replace(scene, config=None)
    path = tmp_path / "knock.mcap"
    meta = write_scene_mcap(scene, path, knock_camera="cam1", knock_at=0.5, knock_yaw_deg=1.0, knock_translation_m=0.02)
    knock = meta["knock"]
    assert knock["camera"] == "cam1" and knock["method"] == "reprojection"
    assert knock["frames_before"] == 3 and knock["frames_knocked"] == 3 and knock["first_frame"] == 3
    before, after = np.array(knock["true_world_from_camera_before"]), np.array(knock["true_world_from_camera_after"])
    delta = poses.invert(before) @ after
    assert poses.rotation_angle_deg(delta[:3, :3]) == pytest.approx(1.0, abs=1e-9)
    assert np.linalg.norm(after[:3, 3] - before[:3, 3]) == pytest.approx(0.02, abs=1e-12)
    with open(path, "rb") as f:
        stored = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert '"camera": "cam1"' in stored["rigcal.synthetic"]["knock"]

    # Before the knock (read_mcap's clock): exactly the original frames.
    pre = read_mcap(path, end=knock["time_s"] - 1e-4)
    assert pre.observations["cam1"].frame_count == 3
    np.testing.assert_array_equal(pre.observations["cam1"].depth, pool_median(scene.raw_frames["cam1"]["depth_map"][:3]))
    # After: the depth a camera at the knocked pose sees. Its points, placed with the knocked
    # pose, land on the surfaces the unknocked camera saw.
    post = read_mcap(path, start=knock["time_s"])
    assert post.observations["cam1"].frame_count == 3
    intr = scene.truth.sensors["cam1"].intrinsics
    knocked = post.observations["cam1"].depth
    v, u = np.nonzero(np.isfinite(knocked))
    z = knocked[v, u]
    pts = np.column_stack([(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z])
    old = poses.transform_points(poses.invert(before) @ after, pts)
    uo, vo = np.rint(intr.fx * old[:, 0] / old[:, 2] + intr.cx).astype(int), np.rint(intr.fy * old[:, 1] / old[:, 2] + intr.cy).astype(int)
    ok = (uo >= 0) & (uo < intr.width) & (vo >= 0) & (vo < intr.height)
    truth_depth = scene.true_depth["cam1"][vo[ok], uo[ok]]
    good = np.isfinite(truth_depth)
    rel = np.abs(old[ok, 2][good] - truth_depth[good]) / truth_depth[good]
    assert np.median(rel) < 2e-3  # nearest-pixel resampling only
    assert np.mean(np.isfinite(knocked)) > 0.8 * np.mean(np.isfinite(scene.true_depth["cam1"]))
    np.testing.assert_array_equal(post.observations["cam0"].depth, pool_median(scene.raw_frames["cam0"]["depth_map"][3:]))


def test_knock_from_a_knocked_scene_is_taken_as_is(scene6, tmp_path):
    class Knocked:  # stands in for a scene generated with cam0's true pose knocked
        raw_frames = {n: {"depth_map": r["depth_map"] + 1.0} for n, r in scene6.raw_frames.items()}

    meta = write_scene_mcap(scene6, tmp_path / "k.mcap", knock_camera="cam0", knock_at=0.0, knocked_scene=Knocked)
    assert meta["knock"]["method"] == "knocked_scene" and meta["knock"]["frames_knocked"] == 6
    ds = read_mcap(tmp_path / "k.mcap")
    np.testing.assert_allclose(ds.observations["cam0"].depth, pool_median(scene6.raw_frames["cam0"]["depth_map"] + 1.0), rtol=1e-6)


def test_knock_pose_turns_about_world_up():
    pose = poses.make_pose(poses.so3_exp([0.3, 0.2, 0.1]), [1.0, 2.0, 3.0])
    out = knock_pose(pose, 2.0, 0.05)
    turn = out[:3, :3] @ pose[:3, :3].T
    np.testing.assert_allclose(poses.so3_log(turn), poses.UP * np.radians(2.0), atol=1e-12)
    step = out[:3, 3] - pose[:3, 3]
    assert abs(step[1]) < 1e-12 and np.linalg.norm(step) == pytest.approx(0.05)


# --- export -------------------------------------------------------------------------------


def test_export_writes_tf_and_band_cloud_atomically(scene, tmp_path):
    rng = np.random.default_rng(0)
    # cam2 as in a map's coordinates (UTM-like): float32 stepped them by 0.5 m.
    band = {"cam0": rng.uniform(-2, 2, (50, 3)), "cam2": rng.uniform(-2, 2, (20, 3)) + [5e5, 0.0, 5e6]}
    out = export_mcap(tmp_path / "result.mcap", scene.truth, band, stamp_ns=123)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.mcap"]
    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        msgs = {ch.topic: m for _, ch, _, m in reader.iter_decoded_messages()}
    assert set(msgs) == {"/tf_static", "/rigcal/band"}
    for t in msgs["/tf_static"].transforms:
        assert t.header.frame_id == "map"
        name = camera_name(t.child_frame_id)
        tr, q = t.transform.translation, t.transform.rotation
        ros = poses.make_pose(poses.matrix_from_quat_xyzw([q.x, q.y, q.z, q.w]), [tr.x, tr.y, tr.z])
        np.testing.assert_allclose(rigcal_from_ros(ros), scene.truth.world_from_camera[name], atol=1e-12)
    cloud = msgs["/rigcal/band"]
    assert cloud.header.frame_id == "map" and cloud.width == 70
    assert [f.name for f in cloud.fields] == ["x", "y", "z", "camera"]
    assert [(f.offset, f.datatype) for f in cloud.fields] == [(0, 8), (8, 8), (16, 8), (24, 7)]  # FLOAT64 x y z, FLOAT32
    pts = np.frombuffer(cloud.data, dtype=np.dtype([("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("camera", "<f4")]))
    xyz = np.column_stack([pts["x"], pts["y"], pts["z"]]).astype(float)
    back = xyz @ RIGCAL_FROM_ROS[:3, :3].T  # Z-up in the file, rigcal Y-up here
    np.testing.assert_allclose(back, np.concatenate([band["cam0"], band["cam2"]]), atol=1e-6)
    assert sorted(set(pts["camera"])) == [0.0, 2.0]
    # The exported tf reads back as the rig's extrinsics (with a depth-less file, through the tf part only).
    with pytest.raises(InputError, match="no depth image topics"):
        read_mcap(out)


# --- bad or unusable recordings -----------------------------------------------------------


def test_truncated_file_is_salvaged_with_a_warning(scene, tmp_path):
    full = tmp_path / "full.mcap"
    write_scene_mcap(scene, full, chunk_size=256 * 1024, compression="")
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(0.9 * len(data))])
    with pytest.raises(Exception):  # what the mcap seeking reader does with it
        with open(cut, "rb") as f:
            list(make_reader(f).iter_messages())
    ds = read_mcap(cut)
    (note,) = [w for w in ds.warnings if w.startswith("truncated")]
    assert "% into chunk" in note and "salvaged what came before: read" in note and "complete chunk(s)" in note
    assert "no footer or summary" in note
    counts = [ds.observations[n].frame_count for n in ds.rig.names]
    assert sum(counts) < 12 and min(counts) >= 3
    assert_same_rig(ds, scene)  # /tf_static is at the start


def test_inspect_tells_a_truncated_recording_once(ros2_file, tmp_path, capsys):
    """The recording's health was printed with its topics, then again among the reader's warnings."""
    from rigcal.cli import main

    path, _ = ros2_file
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:-30])
    assert main(["inspect", str(cut)]) == 0
    out = " ".join(capsys.readouterr().out.split())
    lines = [w for w in out.split("warning: ")[1:]]
    assert lines and len(lines) == len(set(w[:60] for w in lines)), lines


def test_file_cut_in_the_summary_keeps_all_data(ros2_file, tmp_path):
    path, _ = ros2_file
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:-30])
    ds = read_mcap(cut)
    assert any(w.startswith("truncated after the data section") and "only the index is lost" in w for w in ds.warnings)
    assert all(o.frame_count == 4 for o in ds.observations.values())


def test_truncated_before_any_depth_says_so(scene, tmp_path):
    full = tmp_path / "full.mcap"
    write_scene_mcap(scene, full, chunk_size=64 * 1024 * 1024, compression="")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[:5000])
    with pytest.raises(InputError) as err:
        read_mcap(cut)
    assert "no depth image topics" in str(err.value) and "(the file is truncated: it ends <1 % into chunk 1 (at byte 5000;" in str(err.value)


def test_a_damaged_header_record_is_one_error(ros2_file, tmp_path):
    """The header's profile string claims 2 GB (bytes 17-20, after the magic, opcode and record length)."""
    data = bytearray(ros2_file[0].read_bytes())
    struct.pack_into("<I", data, 17, 2**31)
    bad = tmp_path / "bad_header.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(InputError, match="header record cannot be read"):
        read_mcap(bad)


def _chunk_offsets(path: Path) -> list[int]:
    with Container(path) as box:
        return [r.offset - 9 for r in box.layout.records if r.opcode == 0x06 and not box._after_data(r)]


def test_damaged_record_framing_resumes_from_the_chunk_index(scene, tmp_path):
    path = tmp_path / "full.mcap"
    write_scene_mcap(scene, path, chunk_size=256 * 1024, compression="")
    at = _chunk_offsets(path)[2]
    data = bytearray(path.read_bytes())
    data[at : at + 12] = bytes(12)  # opcode and length of the third chunk
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    ds = read_mcap(bad)
    (note,) = ds.warnings
    assert note.startswith(f"damaged: the record framing breaks at byte {at} although the footer is intact; resumed at the ")
    assert all(o.frame_count == 4 for o in ds.observations.values())  # nothing was lost after all
    assert_same_rig(ds, scene)


def test_a_footer_pointing_into_the_data_does_not_hide_the_chunks_after_it(scene, tmp_path):
    """Every record from the footer's summary offset on was taken for the summary: half the chunks
    were silently dropped (2 of 4 frames per camera, no warning). From a fuzz helper's list."""
    path = tmp_path / "f.mcap"
    write_scene_mcap(scene, path, chunk_size=256 * 1024, compression="")
    offsets = _chunk_offsets(path)
    data = bytearray(path.read_bytes())
    footer = len(data) - 8 - 29
    assert data[footer] == 0x02  # the Footer record: opcode, length, summary_start, ...
    struct.pack_into("<Q", data, footer + 9, offsets[len(offsets) // 2])
    bad = tmp_path / "bad_footer.mcap"
    bad.write_bytes(bytes(data))
    ds = read_mcap(bad)
    assert all(o.frame_count == 4 for o in ds.observations.values())
    assert [w for w in ds.warnings if "the footer says the summary starts" in w] == [
        f"damaged: the footer says the summary starts at byte {offsets[len(offsets) // 2]}, inside the data; "
        "the summary after the data end was read instead"
    ]
    assert_same_rig(ds, scene)


def _with_damaged_chunk(scene, tmp_path: Path, k: int) -> Path:
    """The scene's recording (256 kB uncompressed chunks) with 64 bytes in the middle of chunk ``k`` zeroed."""
    path = tmp_path / "full.mcap"
    write_scene_mcap(scene, path, chunk_size=256 * 1024, compression="")
    with Container(path) as box:
        chunk = [r for r in box.layout.records if r.opcode == 0x06][k]
    data = bytearray(path.read_bytes())
    mid = chunk.offset + chunk.length // 2
    data[mid : mid + 64] = bytes(64)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    return bad


def test_damaged_chunk_that_defined_channels_loses_only_its_own_messages(scene, tmp_path):
    ds = read_mcap(_with_damaged_chunk(scene, tmp_path, 1))
    assert len(ds.warnings) == 1 and "fails its CRC check: skipped" in ds.warnings[0]
    counts = sorted(o.frame_count for o in ds.observations.values())
    assert counts == [3, 4, 4]  # the camera whose channels that chunk introduced keeps its later frames


def test_a_tf_lost_in_a_damaged_chunk_is_told_as_such(scene, tmp_path):
    """/tf_static is written once, at the start: with the first chunk damaged, 'no tf' says the damage may be why."""
    with pytest.raises(InputError) as err:
        read_mcap(_with_damaged_chunk(scene, tmp_path, 0))
    assert "damaged chunk(s) of the file were skipped" in str(err.value), str(err.value)


def test_no_summary_section_is_read_with_a_warning(ros2_file, scene, tmp_path):
    path, _ = ros2_file
    bare = tmp_path / "bare.mcap"
    strip_summary(path, bare)
    ds = read_mcap(bare)
    assert ds.warnings == ["has no summary section (no index or statistics): read sequentially"]
    assert_same_rig(ds, scene)
    assert describe_mcap(bare)["summary"] is False


def test_the_depth_span_is_that_of_every_depth_frame_from_the_index_or_from_a_sequential_read(scene6, tmp_path):
    """Where a replay's windows go: from the first to the last depth frame's log time, not the recording's (here a
    /tf_static 5 s before them), whether the chunks are counted from the index (small chunks: most are not read)
    or the file, without a summary, is read through."""
    path = tmp_path / "lead.mcap"
    meta = write_scene_mcap(scene6, path, tf_lead_s=5.0, chunk_size=20_000)
    stamps = [s for c in meta["cameras"].values() for s in c["stamps_ns"]]
    expected = ((min(stamps) + LATENCY_NS - meta["recording_start_ns"]) / 1e9, (max(stamps) + LATENCY_NS - meta["recording_start_ns"]) / 1e9)
    assert expected[0] == pytest.approx(5.002) and expected[1] > expected[0] + 0.3
    bare = tmp_path / "bare.mcap"
    strip_summary(path, bare)
    for p in (path, bare):
        span = recording_depth_span(p)
        assert span[:2] == pytest.approx(expected, abs=1e-9) and span.frames == 6, p.name
    with Container(path) as box:
        Pass(box, Window(None, None, "all"), "first").run()
        assert box.indexed and box.chunks_read < len(box.chunks) / 2  # the index stood in for most of them
    assert describe_mcap(path)["duration_s"] == pytest.approx(expected[1], abs=1e-9)


def test_corrupt_chunk_is_skipped(scene, tmp_path):
    path = tmp_path / "c.mcap"
    write_scene_mcap(scene, path, chunk_size=256 * 1024, compression="")
    data = bytearray(path.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 64] = bytes(64)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    ds = read_mcap(bad)
    assert any("fails its CRC check: skipped" in w for w in ds.warnings)


def test_no_camera_info(scene, tmp_path):
    path = tmp_path / "noinfo.mcap"
    write_scene_mcap(scene, path, skip_camera_info={"cam1"})
    with pytest.raises(InputError) as err:
        read_mcap(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: camera 'cam1': depth images on /cam1/depth/depth_registered (frame 'cam1_optical_frame')")
    assert "no CameraInfo with that frame_id; CameraInfo found only for frame(s) cam0_optical_frame, cam2_optical_frame" in msg
    assert "camera 'cam1': no CameraInfo with frame_id 'cam1_optical_frame'" in describe_mcap(path)["missing"]


def test_unreachable_camera_frame(scene, tmp_path):
    path = tmp_path / "notf.mcap"
    write_scene_mcap(scene, path, skip_tf={"cam2"}, tf_layout="chain")
    with pytest.raises(InputError) as err:
        read_mcap(path)
    assert str(err.value) == (
        f"{path}: camera 'cam2': tf: no path from world frame 'map' to camera frame 'cam2_optical_frame'; "
        "'map' connects to base_link, cam0_optical_frame, cam1_optical_frame; "
        "tf knows: base_link, cam0_optical_frame, cam1_optical_frame, map"
    )
    ds = read_mcap(path, require_tf=False)  # e.g. with --init: the pose comes from elsewhere
    assert ds.has_initial_pose == {"cam0": True, "cam1": True, "cam2": False}
    assert any("no initial extrinsic" in w for w in ds.warnings)


def test_unknown_world_frame(ros2_file):
    path, _ = ros2_file
    with pytest.raises(InputError) as err:
        read_mcap(path, world_frame="odom")
    assert str(err.value) == (
        f"{path}: tf: world frame 'odom' is not in tf (tf knows: cam0_optical_frame, cam1_optical_frame, cam2_optical_frame, map); "
        "frames connected to 'cam0_optical_frame': cam1_optical_frame, cam2_optical_frame, map (choose the world with --world-frame)"
    )


def test_no_depth_topics(tmp_path):
    from mcap_ros2.writer import Writer

    path = tmp_path / "rgb.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        image = w.register_msgdef("sensor_msgs/msg/Image", MSGDEFS["sensor_msgs/msg/Image"])
        msg = {"header": {"stamp": {"sec": 1, "nanosec": 0}, "frame_id": "cam_optical_frame"}, "height": 2, "width": 2,
               "encoding": "bgra8", "is_bigendian": 0, "step": 8, "data": bytes(16)}
        w.write_message("/cam/rgb", image, msg, log_time=1, publish_time=1)
        w.finish()
    with pytest.raises(InputError) as err:
        read_mcap(path)
    assert str(err.value) == (
        f"{path}: no depth image topics (sensor_msgs/msg/Image 32FC1/16UC1 or foxglove.RawImage); "
        "found: /cam/rgb (sensor_msgs/msg/Image bgra8, 1)"
    )


def _ros1_image(encoding: str, width: int = 2, height: int = 2) -> bytes:
    def string(s: str) -> bytes:
        return struct.pack("<I", len(s)) + s.encode()

    data = bytes(width * height * 2)
    return (struct.pack("<III", 0, 1, 0) + string("cam") + struct.pack("<II", height, width) + string(encoding)
            + struct.pack("<BI", 0, width * 2) + struct.pack("<I", len(data)) + data)


def test_ros1_profile_is_refused(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "ros1.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros1", library="test")
        sid = w.register_schema("sensor_msgs/Image", "ros1msg", b"Header header\nuint32 height\n")
        cid = w.register_channel("/camera/depth/image", "ros1", sid)
        w.add_message(cid, log_time=1, data=_ros1_image("16UC1"), publish_time=1)
        w.finish()
    with pytest.raises(InputError) as err:
        read_mcap(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: ROS 1 recording (profile ros1, ros1msg schemas) is not supported")
    assert "rosbags-convert --src in.bag --dst out --dst-storage mcap" in msg
    assert msg.endswith("found: /camera/depth/image (sensor_msgs/Image 16UC1, 1)")


def test_not_an_mcap_file(tmp_path):
    path = tmp_path / "x.mcap"
    path.write_bytes(b"\x89MCAP0\r\nnot really")
    with pytest.raises(InputError, match="not a valid MCAP file|truncated"):
        read_mcap(path)
    other = tmp_path / "y.mcap"
    other.write_bytes(b"hello world")
    with pytest.raises(InputError, match="not an MCAP file"):
        read_mcap(other)
    with pytest.raises(InputError, match="no such file"):
        read_mcap(tmp_path / "missing.mcap")
    assert is_mcap(path) and not is_mcap(other) and not is_mcap(tmp_path / "missing.mcap")


def test_describe_synthetic(ros2_file):
    path, _ = ros2_file
    d = describe_mcap(path)
    assert d["profile"] == "ros2" and d["dialect"] == "ros2" and d["usable"] and d["missing"] == []
    assert [c["name"] for c in d["cameras"]] == ["cam0", "cam1", "cam2"]
    cam = d["cameras"][0]
    assert cam["encoding"] == "32FC1" and (cam["width"], cam["height"]) == (320, 180) and cam["frames"] == 4
    assert cam["camera_info_topic"] == "/cam0/depth/camera_info" and cam["confidence_topic"] == "/cam0/confidence/confidence_map"
    roles = {t["topic"]: t["role"] for t in d["topics"]}
    assert roles["/tf_static"] == "tf" and roles["/cam0/confidence/confidence_map"] == "confidence"


# --- real recordings ----------------------------------------------------------------------


def _same_messages_as_mcap_reader(path: Path) -> int:
    """rigcal's own non-seeking walk yields exactly what the mcap library's reader yields."""
    with open(path, "rb") as f:
        theirs = [(ch.topic, m.log_time, m.data) for _, ch, m in make_reader(f).iter_messages(log_time_order=False)]
    with Container(path) as box:
        ours = [(ch.topic, m.log_time, m.data) for _, ch, m in box.messages()]
    assert ours == theirs
    return len(ours)


@pytest.mark.skipif(not OUSTER.exists(), reason="../shared/realdata is not available")
def test_real_ros1_ouster_recording():
    with pytest.raises(InputError) as err:
        read_mcap(OUSTER)
    msg = str(err.value)
    assert "ROS 1 recording (profile ros1, ros1msg schemas) is not supported" in msg
    assert "it has no depth camera anyway (its images are /img_node/range_image (mono8)" in msg
    assert "/os1_cloud_node/points (sensor_msgs/PointCloud2, 2)" in msg
    assert "\n" not in msg
    d = describe_mcap(OUSTER)
    assert d["dialect"] == "ros1" and not d["usable"] and d["messages"] == 273
    assert _same_messages_as_mcap_reader(OUSTER) == 273


@pytest.mark.skipif(not CDR_TEST.exists(), reason="../shared/realdata is not available")
def test_real_rosbag2_cdr_recording():
    with pytest.raises(InputError) as err:
        read_mcap(CDR_TEST)
    assert str(err.value).endswith(
        "no depth image topics (sensor_msgs/msg/Image 32FC1/16UC1 or foxglove.RawImage); "
        "found: /array_topic (test_msgs/msg/Arrays, 4), /test_topic (test_msgs/msg/BasicTypes, 3)"
    )
    d = describe_mcap(CDR_TEST)
    assert d["profile"] == "ros2" and d["dialect"] == "ros2" and d["health"] == []
    assert _same_messages_as_mcap_reader(CDR_TEST) == 7
    # The rosbag2 test messages decode with the same factory rigcal uses.
    with open(CDR_TEST, "rb") as f:
        decoded = list(make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages())
    assert len(decoded) == 7


def test_inspect_pools_a_few_frames_from_the_middle_and_counts_them_all(ros2_file, monkeypatch, capsys):
    """`rigcal inspect` of a 1.4 GB recording took 9.1 s and 1.0 GB: it decompressed the file twice, to describe
    it and to pool 30 frames per camera. The index counts the frames; a few from a window in the middle give the
    valid share and the depth range (2.3 s, 0.27 GB)."""
    import rigcal.cli
    from rigcal.cli import main

    path, _ = ros2_file
    monkeypatch.setattr(rigcal.cli, "INSPECT_SECONDS", 0.1)  # the recording is 0.2 s long
    monkeypatch.setattr(rigcal.cli, "INSPECT_FRAMES", 1)
    assert main(["inspect", str(path)]) == 0
    out = " ".join(capsys.readouterr().out.split())  # rich wraps the title
    assert "up to 1 frames pooled from" in out and "spread evenly" not in out
    assert out.count("│ 4 │") >= 3  # every camera's 4 frames in the recording, not the 1 pooled


def test_inspect_lists_a_camera_without_frames_in_the_middle_second(ros2_file, tmp_path, monkeypatch, capsys):
    """cam1 records only the first quarter: the middle window has none of its frames, and inspect left it out."""
    import rigcal.cli
    from conftest import filter_mcap, message_span
    from rigcal.cli import main

    start, end = message_span(ros2_file[0])
    early = tmp_path / "early_cam1.mcap"
    filter_mcap(ros2_file[0], early, lambda topic, t: not (topic.startswith("/cam1/") and "depth" in topic and t > start + (end - start) / 4))
    monkeypatch.setattr(rigcal.cli, "INSPECT_SECONDS", 0.05)
    assert main(["inspect", str(early)]) == 0
    out = " ".join(capsys.readouterr().out.split())  # rich wraps the title where the terminal is narrow
    assert "3 camera(s)" in out and "cam1" in out.split("3 camera(s)")[1]


def test_of_two_depth_topics_with_as_many_frames_the_one_of_the_camera_infos_size_is_used():
    """A half-resolution topic with as many frames won by name (0.53° / 39 mm off against 0.10° / 22 mm), and the
    warning said "(most frames)"."""
    from types import SimpleNamespace

    from rigcal.io.mcap.cameras import choose_depth_topics
    from rigcal.io.mcap.messages import Info, Topic

    def topic(name, w, h):
        return Topic(name, "sensor_msgs/msg/Image", "ros2msg", "cdr", width=w, height=h)

    full, half, other = "/cam0/depth/depth_registered", "/cam0/depth/a_half", "/cam1/depth/b"
    p = SimpleNamespace(
        all_counts={("cam0", full): 6, ("cam0", half): 6, ("cam1", other): 6, ("cam1", "/cam1/depth/a"): 6},
        topics={full: topic(full, 640, 360), half: topic(half, 320, 180), other: topic(other, 640, 360),
                "/cam1/depth/a": topic("/cam1/depth/a", 640, 360)},
        infos=[Info("/cam0", 0, 640, 360, [], [], "plumb_bob")],
        box=SimpleNamespace(warnings=[]),
    )
    assert choose_depth_topics(p) == {"cam0": full, "cam1": "/cam1/depth/a"}
    assert p.box.warnings[0].endswith(f"using {full} (the size of its camera info)")
    assert p.box.warnings[1].endswith("using /cam1/depth/a (the first by name)")  # nothing tells them apart: said so
    p.all_counts[("cam0", half)] = 7
    p.box.warnings.clear()
    assert choose_depth_topics(p)["cam0"] == half and p.box.warnings[0].endswith("(most frames)")


def test_confidence_of_another_size_than_the_depth_says_so(scene, tmp_path):
    """Half-size confidence maps were ignored as having "no frame with a depth frame's stamp"."""
    from dataclasses import replace

    raw = {n: dict(r) for n, r in scene.raw_frames.items()}
    raw["cam1"]["confidence_map"] = raw["cam1"]["confidence_map"][:, ::2, ::2]
    path = tmp_path / "half_confidence.mcap"
    write_scene_mcap(replace(scene, raw_frames=raw), path)
    ds = read_mcap(path)
    assert "camera 'cam1': confidence on /cam1/confidence/confidence_map is 160×90 where the depth is 320×180: ignored" in ds.warnings
    assert ds.observations["cam1"].confidence is None and ds.observations["cam0"].confidence is not None
