"""The HDF5 depth file: round trips, units, pooling, and one-line errors for bad files."""

import warnings

import h5py
import numpy as np
import pytest

from rigcal import pooling
from rigcal.errors import InputError
from rigcal.io.hdf5 import read_depth_file, write_depth_file
from rigcal.pooling import pool_median



def test_round_trip(rig_files):
    path, rig, observations, raw = rig_files
    ds = read_depth_file(path)
    assert ds.rig.names == rig.names and ds.rig.reference == "cam0"
    for name in rig.names:
        assert ds.rig.sensors[name].intrinsics == rig.sensors[name].intrinsics
        np.testing.assert_allclose(ds.rig.world_from_camera[name], rig.world_from_camera[name], atol=1e-12)
        np.testing.assert_array_equal(ds.observations[name].depth, observations[name].depth)
        np.testing.assert_array_equal(ds.observations[name].confidence, observations[name].confidence)
        assert ds.observations[name].frame_count == 5
        np.testing.assert_array_equal(ds.observations[name].timestamps_ns, raw[name]["timestamp_ns"])
        assert ds.has_initial_pose[name]


def test_millimetres_are_read_as_metres(tmp_path, make_rig):
    rig, observations, _ = make_rig(1)
    path = write_depth_file(tmp_path / "mm.h5", rig, observations, depth_units="millimeters")
    with h5py.File(path) as f:
        stored = f["cameras/cam0/pooled_depth"][()]
        assert f["cameras/cam0"].attrs["depth_units"] == "millimeters"
    assert np.nanmax(stored) > 900  # really stored in millimetres
    depth = read_depth_file(path).observations["cam0"].depth
    np.testing.assert_allclose(depth, observations["cam0"].depth, rtol=1e-6)


def test_pooling_when_pooled_depth_is_missing(tmp_path, make_rig):
    rig, observations, raw = make_rig(2)
    path = write_depth_file(tmp_path / "raw.h5", rig, observations, raw, write_pooled=False)
    ds = read_depth_file(path)
    for name in rig.names:
        expected = np.nanmedian(raw[name]["depth_map"], axis=0)
        np.testing.assert_allclose(ds.observations[name].depth, expected, rtol=1e-6)
        assert ds.observations[name].confidence is not None


@pytest.mark.parametrize("block_pixels", [1 << 16, 7 * 30, 1])  # one block; 7 rows a block, the last short; a row a block
def test_pool_median_matches_nanmedian_with_all_invalid_kinds(monkeypatch, block_pixels):
    """The pooling goes a block of rows at a time (memory: 30 HD720 frames of 4 cameras peaked at 2.1 GB)."""
    monkeypatch.setattr(pooling, "BLOCK_PIXELS", block_pixels)
    rng = np.random.default_rng(3)
    frames = rng.uniform(0.5, 4, (7, 20, 30)).astype(np.float32)
    frames[rng.random(frames.shape) < 0.2] = 0.0
    frames[rng.random(frames.shape) < 0.1] = np.nan
    frames[rng.random(frames.shape) < 0.05] = np.inf
    frames[:, 0, 0] = 0  # no valid sample at all
    clean = np.where(np.isfinite(frames) & (frames > 0), frames, np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        expected = np.nanmedian(clean, axis=0)
    np.testing.assert_allclose(pool_median(frames), expected, rtol=1e-6, equal_nan=True)
    np.testing.assert_array_equal(pool_median(list(frames)), pool_median(frames))  # frames one by one, as MCAP gives them
    confidence = rng.integers(0, 100, frames.shape).astype(np.float32)
    pooled = pooling.pool_confidence(confidence, frames)
    np.testing.assert_array_equal(pooling.pool_confidence(list(confidence), list(frames)), pooled)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        expected_confidence = np.nanmedian(np.where(np.isfinite(clean), confidence, np.nan), axis=0)
    np.testing.assert_array_equal(pooled, np.where(np.isnan(expected_confidence), 100.0, expected_confidence))


def test_missing_confidence_is_fine(tmp_path, make_rig):
    rig, observations, _ = make_rig(1)
    observations["cam0"].confidence = None
    ds = read_depth_file(write_depth_file(tmp_path / "noconf.h5", rig, observations))
    assert ds.observations["cam0"].confidence is None


def test_missing_pose_is_reported_as_absent(tmp_path, make_rig):
    rig, observations, _ = make_rig(1)
    ds = read_depth_file(write_depth_file(tmp_path / "nopose.h5", rig, observations, write_poses=False))
    assert ds.has_initial_pose == {"cam0": False}


def _corrupt(path, edit):
    with h5py.File(path, "r+") as f:
        edit(f)


@pytest.mark.parametrize(
    "edit, camera, field",
    [
        (lambda f: f["cameras/cam1"].__delitem__("intrinsics"), "cam1", "intrinsics"),
        (lambda f: (f["cameras/cam1"].__delitem__("intrinsics"), f["cameras/cam1"].create_dataset("intrinsics", data=np.eye(2))), "cam1", "intrinsics"),
        (lambda f: f["cameras/cam2/intrinsics"].__setitem__((0, 0), np.nan), "cam2", "intrinsics"),
        (lambda f: f["cameras/cam0/intrinsics"].__setitem__((1, 1), -3.0), "cam0", "intrinsics"),
        (lambda f: f["cameras/cam1"].attrs.__setitem__("depth_units", "furlongs"), "cam1", "depth_units"),
        # Units that disagree with the values ended in "no camera sees a usable floor" (exit 3).
        (lambda f: f["cameras/cam1"].attrs.__setitem__("depth_units", "millimeters"), "cam1", "depth_units"),
        (lambda f: f["cameras/cam2/pooled_depth"].__setitem__(Ellipsis, 1000.0 * f["cameras/cam2/pooled_depth"][...]), "cam2", "depth_units"),
        (lambda f: f["cameras/cam0"].attrs.__delitem__("width"), "cam0", "width"),
        (lambda f: (f["cameras/cam2"].__delitem__("pooled_depth"), f["cameras/cam2"].create_dataset("pooled_depth", data=np.ones((3, 3)))), "cam2", "pooled_depth"),
        (lambda f: (f["cameras/cam2"].__delitem__("pooled_depth"), f["cameras/cam2"].__delitem__("raw_frames")), "cam2", "pooled_depth"),
        (lambda f: f["cameras/cam1/world_from_camera"].__setitem__((0, 0), 3.0), "cam1", "world_from_camera"),
        # Inside raw_frames the field is named with its group ("confidence_map: expected shape" named no group).
        (lambda f: (f["cameras/cam2/raw_frames"].__delitem__("confidence_map"),
                    f["cameras/cam2/raw_frames"].create_dataset("confidence_map", data=np.ones((2, 24, 32), np.float32))),
         "cam2", "raw_frames/confidence_map: expected shape"),
        (lambda f: (f["cameras/cam2"].__delitem__("raw_frames"), f["cameras/cam2"].create_dataset("raw_frames", data=np.ones(3))),
         "cam2", "raw_frames: expected a group"),
    ],
)
def test_bad_files_name_file_camera_and_field(rig_files, edit, camera, field):
    path = rig_files[0]
    _corrupt(path, edit)
    with pytest.raises(InputError) as info:
        read_depth_file(path)
    message = str(info.value)
    assert str(path) in message and f"camera '{camera}'" in message and field in message
    assert "\n" not in message


def test_a_file_a_writer_still_holds_is_said_to_be_locked(rig_files, monkeypatch):
    """HDF5's file locking refused the read: "cannot be opened as HDF5 (BlockingIOError)" said nothing useful."""
    import h5py

    def locked(*args, **kwargs):
        raise BlockingIOError(11, "Unable to synchronously open file (unable to lock file, errno = 11)")

    monkeypatch.setattr(h5py, "File", locked)
    with pytest.raises(InputError, match=r"rig\.h5: is locked by another process .*HDF5_USE_FILE_LOCKING=FALSE"):
        read_depth_file(rig_files[0])


def test_a_truncated_file_is_said_to_be_cut_short(rig_files, tmp_path):
    """It was said to be "locked by another process": h5py's message holds "sblock", which holds "lock"."""
    data = rig_files[0].read_bytes()
    cut = tmp_path / "cut.h5"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match=r"cut\.h5: is cut short") as info:
        read_depth_file(cut)
    assert "locked" not in str(info.value)


def test_not_hdf5_and_missing(tmp_path):
    junk = tmp_path / "junk.h5"
    junk.write_text("hello")
    with pytest.raises(InputError, match="junk.h5"):
        read_depth_file(junk)
    with pytest.raises(InputError, match="no such file"):
        read_depth_file(tmp_path / "absent.h5")


def test_reader_never_modifies_the_input(rig_files):
    path = rig_files[0]
    before = path.read_bytes()
    read_depth_file(path)
    assert path.read_bytes() == before


def test_a_camera_with_no_valid_depth_is_a_warning_not_the_end(tmp_path):
    """A lens cap on one camera: the file is read, the camera is named, and refine calibrates the others and
    leaves it where the file has it, flagged (before, the whole run stopped with exit 2)."""
    import rigcal
    from rigcal.synth import SynthConfig, generate, write_scene

    scene = generate(SynthConfig(scene="furnished", width=320, height=180, frames=2, seed=3))
    path = write_scene(scene, tmp_path)["depth"]
    with h5py.File(path, "r+") as f:
        f["cameras/cam2/pooled_depth"][...] = 0.0
        f["cameras/cam2/raw_frames/depth_map"][...] = np.nan
    dataset = read_depth_file(path)
    assert not dataset.observations["cam2"].valid.any()
    assert dataset.warnings == ["camera 'cam2': pooled_depth has no valid depth (all zero, negative, NaN or infinite); it cannot be "
                                "calibrated and is left as it was"]
    result = rigcal.refine(dataset)
    relative = [np.linalg.inv(r.world_from_camera["cam0"]) @ r.world_from_camera["cam2"] for r in (dataset.rig, result.rig)]
    np.testing.assert_allclose(relative[1], relative[0], atol=1e-12)  # where the file has it, relative to the reference
    assert "no_floor" in result.flags["cam2"] and any("cam2" in r.failed for r in result.reports)
    assert result.correction("cam1")[0] > 0  # the others were calibrated
    # calibration.json's warning says which camera it is about (its "cameras" list was empty).
    assert [w.cameras for w in result.warnings if w.stage == "input" and "has no valid depth" in w.message] == [("cam2",)]


def test_a_reference_or_a_rig_without_depth_is_said_so(tmp_path):
    """Every pose is relative to the reference: without its depth nothing can be tied to it (the run ended "OK" with
    every other camera unconnected). With no depth at all, the line says that, not "no usable floor"."""
    import rigcal
    from rigcal.errors import CalibrationError
    from rigcal.synth import SynthConfig, generate, write_scene

    scene = generate(SynthConfig(scene="furnished", width=320, height=180, frames=2, seed=3))
    path = write_scene(scene, tmp_path)["depth"]
    with h5py.File(path, "r+") as f:
        f["cameras/cam0/pooled_depth"][...] = np.nan
        del f["cameras/cam0/raw_frames"]
    with pytest.raises(InputError, match=r"camera 'cam0'.*reference camera has no valid depth.*--reference \(cam1, cam2, cam3\)"):
        rigcal.refine(path)
    assert rigcal.refine(path, stage="ground", reference="cam1").rig.reference == "cam1"
    with h5py.File(path, "r+") as f:
        for name in ("cam1", "cam2", "cam3"):
            f[f"cameras/{name}/pooled_depth"][...] = 0.0
            del f[f"cameras/{name}/raw_frames"]
    with pytest.raises(CalibrationError, match="no camera has valid depth"):
        rigcal.refine(path)


def test_cameras_come_in_natural_order_as_from_mcap(tmp_path, make_rig):
    """HDF5 groups iterate by bytes (cam10 before cam9), so the default reference was not the MCAP reader's."""
    from rigcal.rig import Rig

    rig, observations, _ = make_rig(3)
    names = {"cam0": "cam10", "cam1": "cam9", "cam2": "cam1"}
    renamed = Rig({names[n]: s for n, s in rig.sensors.items()}, {names[n]: p for n, p in rig.world_from_camera.items()}, "cam10")
    path = write_depth_file(tmp_path / "names.h5", renamed, {names[n]: o for n, o in observations.items()})
    ds = read_depth_file(path)
    assert ds.rig.names == ["cam1", "cam9", "cam10"] and ds.rig.reference == "cam1"
