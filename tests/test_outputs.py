"""calibration.json, rig_config.json and COLMAP write-back: round trips through pycolmap."""

import json
from pathlib import Path

import numpy as np
import pycolmap
import pytest

from rigcal import poses
from rigcal.errors import InputError
from rigcal.io.calibration import read_calibration, write_calibration
from rigcal.io.colmap import pose_of_rigid3d, rig_config, update_colmap_model, write_rig_config
from rigcal.pipeline import RefineResult
from rigcal.rig import Dataset, Rig
from rigcal.stages import StageReport, Warning_


def _result(rig, observations):
    moved = rig.with_poses({"cam1": poses.se3_exp([0.01, 0.02, 0, 0.03, 0, -0.01]) @ rig.world_from_camera["cam1"]})
    return RefineResult(
        source=Path("rig.h5"),
        initial_rig=rig,
        rig=moved,
        reports=[StageReport("ground", summary={"floor": 0.0}, cameras={"cam0": {"tilt_deg": 0.1}}, edges=[{"source": "cam0", "target": "cam1", "accepted": True}])],
        warnings=[Warning_("ground", "camera cam2 saw little floor", ("cam2",))],
        uncertainty={"cam1": {"rotation_deg": [0.01, 0.02, 0.03], "translation_mm": [1.0, 2.0, 3.0]}},
        flags={"cam2": ["no_floor"]},
        dataset=Dataset(rig, observations, Path("rig.h5")),
    )


def test_calibration_json_round_trip(tmp_path, make_rig):
    rig, observations, _ = make_rig()
    result = _result(rig, observations)
    path = write_calibration(tmp_path / "calibration.json", result)
    doc = json.loads(path.read_text())
    assert doc["format"] == "rigcal.calibration" and doc["version"] == 1 and doc["reference"] == "cam0"
    assert doc["world"]["up"] == "+Y"
    assert doc["sensors"]["cam1"]["uncertainty"]["translation_mm"] == [1.0, 2.0, 3.0]
    assert doc["sensors"]["cam2"]["flags"] == ["no_floor"]
    assert doc["edges"][0]["target"] == "cam1" and doc["warnings"][0]["cameras"] == ["cam2"]
    back = read_calibration(path)
    assert back.reference == "cam0"
    for name in rig.names:
        np.testing.assert_allclose(back.world_from_sensor[name], result.rig.world_from_camera[name], atol=1e-11)


def test_calibration_json_records_the_compute_time(tmp_path, make_rig):
    rig, observations, _ = make_rig()
    result = _result(rig, observations)
    result.read_seconds, result.reports[0].seconds = 0.25, 1.5
    timing = json.loads(write_calibration(tmp_path / "c.json", result).read_text())["timing"]
    assert timing == {"read_s": 0.25, "stages_s": 1.5, "compute_s": 1.75}


def test_calibration_json_matches_its_schema(tmp_path, make_rig):
    jsonschema = pytest.importorskip("jsonschema")
    schema = json.loads((Path(__file__).parents[1] / "data_schemas" / "calibration.schema.json").read_text())
    rig, observations, _ = make_rig()
    doc = json.loads(write_calibration(tmp_path / "c.json", _result(rig, observations)).read_text())
    jsonschema.validate(doc, schema)
    minimal = {"format": "rigcal.calibration", "version": 1, "reference": "a", "sensors": {"a": {"world_from_sensor": np.eye(4).tolist()}}}
    jsonschema.validate(minimal, schema)


def test_minimal_calibration_form(tmp_path):
    pose = poses.se3_exp([0.1, 0.2, 0.3, 1, 2, 3])
    path = tmp_path / "min.json"
    path.write_text(json.dumps({"format": "rigcal.calibration", "version": 1, "sensors": {"a": {"world_from_sensor": pose.tolist()}}}))
    cal = read_calibration(path)
    assert cal.reference == "a"
    np.testing.assert_allclose(cal.world_from_sensor["a"], pose, atol=1e-12)


@pytest.mark.parametrize(
    "doc, field",
    [
        ({"format": "other", "version": 1, "sensors": {}}, "format"),
        ({"format": "rigcal.calibration", "version": 7, "sensors": {"a": {}}}, "version"),
        ({"format": "rigcal.calibration", "version": 1, "sensors": {"a": {"world_from_sensor": [[1, 0], [0, 1]]}}}, "world_from_sensor"),
        ({"format": "rigcal.calibration", "version": 1, "sensors": {"a": {"world_from_sensor": (2 * np.eye(4)).tolist()}}}, "world_from_sensor"),
        ({"format": "rigcal.calibration", "version": 1, "reference": "zz", "sensors": {"a": {"world_from_sensor": np.eye(4).tolist()}}}, "reference"),
        # Once tracebacks (or taken as numbers): a version or reference of the wrong type, poses as strings or booleans.
        *(({"format": "rigcal.calibration", "version": v, "sensors": {"a": {"world_from_sensor": np.eye(4).tolist()}}}, "version")
          for v in ("abc", None, [1], 1.9, True)),
        ({"format": "rigcal.calibration", "version": 1, "reference": ["a"], "sensors": {"a": {"world_from_sensor": np.eye(4).tolist()}}}, "reference"),
        ({"format": "rigcal.calibration", "version": 1, "sensors": {"a": {"world_from_sensor": [[str(x) for x in r] for r in np.eye(4)]}}}, "world_from_sensor"),
        ({"format": "rigcal.calibration", "version": 1, "sensors": {"a": {"world_from_sensor": [[bool(x) for x in r] for r in np.eye(4)]}}}, "world_from_sensor"),
        ({"format": "rigcal.calibration", "version": 1, "sensors": {"a": {"world_from_sensor": (np.eye(4) + np.pad([[1e300], [0], [0]], ((0, 1), (3, 0)))).tolist()}}}, "world origin"),
    ],
)
def test_bad_calibration_files(tmp_path, doc, field):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=field):
        read_calibration(path)


@pytest.mark.parametrize("text", ["[" * 100_000, '{"format": "rigcal.calibration", "version": ' + "9" * 5000 + "}", None])
def test_calibration_files_json_cannot_hold(tmp_path, text):
    """Nesting too deep for the parser, an integer of too many digits, a directory: one InputError each."""
    path = tmp_path / "bad.json"
    if text is None:
        path.mkdir()
    else:
        path.write_text(text)
    with pytest.raises(InputError, match="JSON|directory"):
        read_calibration(path)


def test_rig_config_loads_in_pycolmap_with_the_right_poses(tmp_path, make_rig):
    rig, _, _ = make_rig(4)
    rig = rig.with_reference("cam2")
    path = write_rig_config(tmp_path / "rig_config.json", rig)
    configs = pycolmap.read_rig_config(str(path))
    assert len(configs) == 1
    cams = {c.image_prefix: c for c in configs[0].cameras}
    assert set(cams) == {f"{n}/" for n in rig.names}
    assert cams["cam2/"].ref_sensor and cams["cam2/"].cam_from_rig is None
    for name in ("cam0", "cam1", "cam3"):
        assert not cams[f"{name}/"].ref_sensor
        np.testing.assert_allclose(pose_of_rigid3d(cams[f"{name}/"].cam_from_rig), rig.cam_from_rig(name), atol=1e-9)
    # The file writes [w, x, y, z]: check one entry by hand.
    entry = next(c for c in rig_config(rig)[0]["cameras"] if c["image_prefix"] == "cam1/")
    np.testing.assert_allclose(poses.matrix_from_quat_wxyz(entry["cam_from_rig_rotation"]), rig.cam_from_rig("cam1")[:3, :3], atol=1e-9)


def _colmap_model(directory: Path, names: list[str], text: bool = False, points: int = 0) -> Path:
    """A tiny COLMAP model: one rig (first camera the reference), one frame, one image per camera, and ``points``
    3-D points each seen by every image."""
    rec = pycolmap.Reconstruction()
    rig = pycolmap.Rig(rig_id=1)
    frame = pycolmap.Frame()
    frame.frame_id, frame.rig_id = 1, 1
    for cid, name in enumerate(names, start=1):
        rec.add_camera(pycolmap.Camera(model="PINHOLE", width=64, height=48, params=[50, 50, 32, 24], camera_id=cid))
        sensor = pycolmap.sensor_t(pycolmap.SensorType.CAMERA, cid)
        if cid == 1:
            rig.add_ref_sensor(sensor)
        else:
            rig.add_sensor(sensor, pycolmap.Rigid3d())
        frame.add_data_id(pycolmap.data_t(sensor, cid))
    rec.add_rig(rig)
    frame.rig_from_world = pycolmap.Rigid3d()
    rec.add_frame(frame)
    for cid, name in enumerate(names, start=1):
        image = pycolmap.Image(name=f"{name}/000001.png", camera_id=cid, image_id=cid,
                               points2D=[pycolmap.Point2D(np.array([1.0 + k, 2.0])) for k in range(points)])
        image.frame_id = 1
        rec.add_image(image)
    for k in range(points):
        track = pycolmap.Track()
        for cid in range(1, len(names) + 1):
            track.add_element(cid, k)
        rec.add_point3D(np.array([k, 1.0, 5.0]), track, np.array([10, 20, 30], dtype=np.uint8))
    directory.mkdir(parents=True)
    (rec.write_text if text else rec.write)(str(directory))
    return directory


def test_a_colmap_model_kept_in_both_formats_is_updated_in_both(tmp_path, make_rig):
    rig, _, _ = make_rig(3)
    model = _colmap_model(tmp_path / "sparse", rig.names)
    pycolmap.Reconstruction(str(model)).write_text(str(model))
    update_colmap_model(model, rig)
    sensor = pycolmap.sensor_t(pycolmap.SensorType.CAMERA, 2)
    for kind in ("bin", "txt"):
        only = tmp_path / kind
        only.mkdir()
        for p in model.glob(f"*.{kind}"):
            (only / p.name).write_bytes(p.read_bytes())
        got = pose_of_rigid3d(pycolmap.Reconstruction(str(only)).rig(1).sensor_from_rig(sensor))
        np.testing.assert_allclose(got, rig.cam_from_rig(rig.names[1]), atol=1e-6)


@pytest.mark.parametrize("text", [False, True])
def test_colmap_model_write_back_with_backup(tmp_path, make_rig, text, monkeypatch):
    import rigcal.io.colmap

    monkeypatch.setattr(rigcal.io.colmap.time, "strftime", lambda fmt: "backup-20261217-101500")  # both runs in one second
    rig, _, _ = make_rig(3)
    model = _colmap_model(tmp_path / "sparse", rig.names, text=text)
    originals = {p.name: p.read_bytes() for p in model.iterdir()}
    summary = update_colmap_model(model, rig)
    backup = Path(summary["backup"])
    assert {p.name: p.read_bytes() for p in backup.iterdir()} == originals
    rec = pycolmap.Reconstruction(str(model))
    for cid, name in enumerate(rig.names, start=1):
        if cid == 1:
            continue
        got = pose_of_rigid3d(rec.rig(1).sensor_from_rig(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, cid)))
        np.testing.assert_allclose(got, rig.cam_from_rig(name), atol=1e-9)
        # cam_from_world = sensor_from_rig · rig_from_world, so images follow the new rig.
        np.testing.assert_allclose(pose_of_rigid3d(rec.image(cid).cam_from_world()), rig.cam_from_rig(name), atol=1e-9)
    assert not any(p.name.startswith(".rigcal-") for p in model.iterdir())
    # Again within the same second: a second backup, the first one untouched.
    updated = {p.name: p.read_bytes() for p in model.iterdir() if p.is_file()}
    again = Path(update_colmap_model(model, rig)["backup"])
    assert again.name == "backup-20261217-101500-2" and {p.name: p.read_bytes() for p in again.iterdir()} == updated
    assert {p.name: p.read_bytes() for p in backup.iterdir()} == originals


def _sensor_pose(model: Path, camera_id: int) -> np.ndarray:
    rec = pycolmap.Reconstruction(str(model))
    return pose_of_rigid3d(rec.rig(1).sensor_from_rig(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, camera_id)))


def test_colmap_write_back_leaves_what_rigcal_did_not_calibrate(tmp_path, make_rig):
    """A camera rigcal could not calibrate keeps the model's pose (it was overwritten with its initial pose set
    against the refined reference, 1.37° / 106 mm off a true model); a calibrated camera the model lacks and a
    sensor no camera's prefix matches are named, not passed over in silence."""
    rig, _, _ = make_rig(4)
    model = _colmap_model(tmp_path / "sparse", ["cam0", "cam1", "cam2", "other"])  # no cam3; "other" is no camera of the rig
    summary = update_colmap_model(model, rig, uncalibrated=["cam2"])
    assert set(summary["sensors"]) == {"cam1"}
    np.testing.assert_allclose(_sensor_pose(model, 2), rig.cam_from_rig("cam1"), atol=1e-9)
    np.testing.assert_array_equal(_sensor_pose(model, 3), np.eye(4))  # cam2: as the model had it
    np.testing.assert_array_equal(_sensor_pose(model, 4), np.eye(4))  # other: as the model had it
    assert "could not calibrate" in summary["left"]["cam2"] and "cam3/" in summary["left"]["cam3"]
    assert summary["unknown"] == {4: 1}


def test_write_outputs_keeps_the_model_pose_of_a_camera_the_run_could_not_calibrate(tmp_path, make_rig):
    """The run's uncalibrated cameras (its last stage's failed list) reach the COLMAP update, and what the update
    leaves as it was is a warning in calibration.json."""
    from rigcal.pipeline import write_outputs

    rig, observations, _ = make_rig(3)
    result = _result(rig, observations)
    result.reports[-1].failed = ["cam2"]
    model = _colmap_model(tmp_path / "sparse", rig.names)
    write_outputs(result, tmp_path / "out", colmap_model=model)
    np.testing.assert_allclose(_sensor_pose(model, 2), result.rig.cam_from_rig("cam1"), atol=1e-9)
    np.testing.assert_array_equal(_sensor_pose(model, 3), np.eye(4))
    doc = json.loads((tmp_path / "out" / "calibration.json").read_text())
    assert [w["cameras"] for w in doc["warnings"] if w["stage"] == "colmap"] == [["cam2"]]


def test_colmap_write_back_names_a_camera_alone_in_its_rig(tmp_path, make_rig):
    """pycolmap gives a camera a rig of its own (every camera of a model without rigs.bin): cam2 alone in rig 2 has
    no pose relative to another camera to set, and it was passed over in silence."""
    from rigcal.io.colmap import plan_colmap_update

    rig, _, _ = make_rig(3)
    rec = pycolmap.Reconstruction()
    rigs = {1: pycolmap.Rig(rig_id=1), 2: pycolmap.Rig(rig_id=2)}
    frames = {}
    for cid, (name, rid, ref) in enumerate((("cam0", 1, True), ("cam1", 1, False), ("cam2", 2, True)), start=1):
        rec.add_camera(pycolmap.Camera(model="PINHOLE", width=64, height=48, params=[50, 50, 32, 24], camera_id=cid))
        sensor = pycolmap.sensor_t(pycolmap.SensorType.CAMERA, cid)
        rigs[rid].add_ref_sensor(sensor) if ref else rigs[rid].add_sensor(sensor, pycolmap.Rigid3d())
        frame = frames.setdefault(rid, pycolmap.Frame())
        frame.frame_id, frame.rig_id = rid, rid
        frame.add_data_id(pycolmap.data_t(sensor, cid))
    for r in rigs.values():
        rec.add_rig(r)
    for frame in frames.values():
        frame.rig_from_world = pycolmap.Rigid3d()
        rec.add_frame(frame)
    for cid, (name, rid) in enumerate((("cam0", 1), ("cam1", 1), ("cam2", 2)), start=1):
        image = pycolmap.Image(name=f"{name}/000001.png", camera_id=cid, image_id=cid)
        image.frame_id = rid
        rec.add_image(image)
    model = tmp_path / "sparse"
    model.mkdir()
    rec.write(str(model))
    update = plan_colmap_update(model, rig)
    assert set(update.sensors) == {"cam1"} and list(update.left) == ["cam2"]
    assert "holds no other calibrated camera" in update.left["cam2"]


def test_colmap_write_back_leaves_a_rig_whose_reference_sensor_was_not_calibrated(tmp_path, make_rig):
    """Poses relative to a reference sensor rigcal could not calibrate would be no better than it: nothing of
    that rig is set, and with nothing else to set the update is refused in one line naming why."""
    rig, _, _ = make_rig(3)
    model = _colmap_model(tmp_path / "sparse", rig.names)
    before = {p.name: p.read_bytes() for p in model.iterdir()}
    with pytest.raises(InputError, match=r"cam1, cam2: the reference sensor of its COLMAP rig 1 is camera 'cam0', which rigcal could not"):
        update_colmap_model(model, rig, uncalibrated=["cam0"])
    assert {p.name: p.read_bytes() for p in model.iterdir()} == before


def test_colmap_write_back_matches_camera_names_holding_slashes(tmp_path, make_rig):
    """MCAP frame ids keep their inner slashes: rig_config.json's prefix 'front/cam0/' matched the images in
    pycolmap, and write-back looked only at the first path component."""
    rig, _, _ = make_rig(3)
    names = {n: f"front/{n}" for n in rig.names}
    rig = Rig({names[n]: s for n, s in rig.sensors.items()}, {names[n]: p for n, p in rig.world_from_camera.items()}, names["cam0"])
    model = _colmap_model(tmp_path / "sparse", rig.names)
    assert set(update_colmap_model(model, rig)["sensors"]) == {"front/cam1", "front/cam2"}
    np.testing.assert_allclose(_sensor_pose(model, 3), rig.cam_from_rig("front/cam2"), atol=1e-9)


def test_a_colmap_model_that_cannot_be_written_is_told_before_the_outputs(tmp_path, make_rig, monkeypatch):
    """A read-only model was found only after calibration.json and the rest had been written."""
    import rigcal.io.colmap
    from rigcal.io.colmap import plan_colmap_update

    rig, _, _ = make_rig(2)
    model = _colmap_model(tmp_path / "sparse", rig.names)

    def read_only(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(rigcal.io.colmap.tempfile, "TemporaryFile", read_only)
    with pytest.raises(InputError, match=r"sparse.*cannot be written \(Permission denied\); it was not changed"):
        plan_colmap_update(model, rig)


def test_colmap_model_without_matching_images(tmp_path, make_rig):
    rig, _, _ = make_rig(2)
    model = _colmap_model(tmp_path / "sparse", ["other0", "other1"])
    with pytest.raises(InputError, match="prefix"):
        update_colmap_model(model, rig)


@pytest.mark.parametrize("model", ["missing", "unmatched"])
def test_a_bad_colmap_model_leaves_no_outputs(tmp_path, capsys, model):
    """A COLMAP model that cannot take the result is told in one line (exit 2) and nothing is written: a
    missing one before the work, one whose images match no camera before the first output file."""
    from rigcal.cli import main

    assert main(["synth", str(tmp_path / "scene"), "--width", "320", "--height", "180", "--frames", "1"]) == 0
    capsys.readouterr()
    path = tmp_path / "sparse"
    if model == "unmatched":
        _colmap_model(path, ["other0", "other1"])
    before = sorted(p.name for p in path.iterdir()) if path.exists() else None
    code = main(["refine", str(tmp_path / "scene" / "scene.h5"), "-q", "-o", str(tmp_path / "out"), "--colmap-model", str(path)])
    err = capsys.readouterr().err
    assert code == 2 and "sparse" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())
    assert (sorted(p.name for p in path.iterdir()) if path.exists() else None) == before


def test_outputs_are_written_as_one_set(tmp_path):
    """A failure while writing the set leaves the earlier set whole (no mix of old and new) and no temporary."""
    from rigcal.io.atomic import write_texts

    names = [tmp_path / n for n in ("a.json", "b.json", "c.html")]
    write_texts({p: "old" for p in names})
    with pytest.raises(UnicodeEncodeError):
        write_texts({names[0]: "new", names[1]: "new", names[2]: "\ud800"})  # the last cannot be written
    assert [p.read_text() for p in names] == ["old"] * 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.json", "c.html"]


def test_a_file_system_error_while_writing_is_one_line(tmp_path, monkeypatch):
    import os

    from rigcal.io.atomic import write_text

    def full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", full)
    with pytest.raises(InputError, match=r"out\.json.*cannot be written \(No space left on device\)"):
        write_text(tmp_path / "out.json", "x")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("cut", [0, 5, 100, 165, 180, 271])  # 165: inside the second image's name
def test_a_truncated_images_bin_is_one_line_not_a_hang(tmp_path, make_rig, cut):
    """Cut inside an image's name, pycolmap's reader ran on with memory growing until it was killed."""
    from rigcal.io.colmap import read_colmap_model

    rig, _, _ = make_rig(3)
    model = _colmap_model(tmp_path / "sparse", rig.names)
    read_colmap_model(model)  # whole: read
    images = model / "images.bin"
    images.write_bytes(images.read_bytes()[:cut])
    with pytest.raises(InputError, match=r"images\.bin.*truncated or damaged"):
        read_colmap_model(model)


@pytest.mark.parametrize("cut", [0, 5, 60, 85, 120, 200])  # 5: in the count; 120: in a track's length; 85, 200: in a track
def test_a_truncated_points3d_bin_is_one_line_not_a_hang(tmp_path, make_rig, cut):
    """Cut inside its count, pycolmap's reader ran on (killed after 20 s, every time); cut inside a track, it read
    the file "whole", the missing track elements made up."""
    from rigcal.io.colmap import read_colmap_model

    rig, _, _ = make_rig(2)
    model = _colmap_model(tmp_path / "sparse", rig.names, points=3)
    points = model / "points3D.bin"
    points.write_bytes(points.read_bytes()[:cut])
    with pytest.raises(InputError, match=r"points3D\.bin: is truncated or damaged \((no point count|point \d of 3 cut short)"):
        read_colmap_model(model)


@pytest.mark.parametrize("name, cut", [("cameras", 70), ("rigs", 60), ("frames", 100)])
def test_a_model_file_cut_short_is_refused_not_read_as_garbage(tmp_path, make_rig, name, cut):
    """pycolmap reads past the end of a cut-short file without a word (the second camera's parameters, a point's
    track), and the update wrote that back as the model."""
    from rigcal.io.colmap import read_colmap_model

    rig, _, _ = make_rig(2)
    model = _colmap_model(tmp_path / "sparse", rig.names, points=3)
    read_colmap_model(model)  # whole: read
    path = model / f"{name}.bin"
    path.write_bytes(path.read_bytes()[:cut])
    with pytest.raises(InputError, match=rf"{name}\.bin: is truncated or damaged \(pycolmap read \d+ bytes' worth from its {cut}\)"):
        read_colmap_model(model)


def test_a_sound_model_is_not_blamed_for_a_temporary_directory_without_room(tmp_path, make_rig, monkeypatch):
    """pycolmap's writer cuts the copy short on a full disk without a word: with too little room the comparison is
    not made (it called a sound model "truncated or damaged"), and a copy found cut short blames nothing."""
    import shutil
    from collections import namedtuple

    import rigcal.io.colmap
    from rigcal.io.colmap import read_colmap_model

    rig, _, _ = make_rig(2)
    model = _colmap_model(tmp_path / "sparse", rig.names, points=3)
    cameras = model / "cameras.bin"
    cameras.write_bytes(cameras.read_bytes()[:70])  # read as garbage; only the comparison finds it
    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(rigcal.io.colmap.shutil, "disk_usage", lambda path: usage(1 << 30, 1 << 30, 1000))
    read_colmap_model(model)  # no room: not compared
    monkeypatch.setattr(rigcal.io.colmap.shutil, "disk_usage", shutil.disk_usage)

    def copy_cut_short(copy):
        raise InputError("is truncated or damaged (image 1 of 2 cut short, 10 bytes): not read", file=Path(copy) / "images.bin")

    monkeypatch.setattr(rigcal.io.colmap, "_check_sized_records", lambda d: copy_cut_short(d) if "rigcal-colmap-" in str(d) else None)
    read_colmap_model(model)  # the copy cut short: not compared


def test_an_update_cut_short_leaves_the_model_as_it_was(tmp_path, make_rig, monkeypatch):
    """A staged cameras.bin cut short (pycolmap's writer on a full disk) replaced the model's."""
    from dataclasses import replace

    from rigcal.io.colmap import apply_colmap_update, plan_colmap_update

    rig, _, _ = make_rig(3)
    model = _colmap_model(tmp_path / "sparse", rig.names)
    before = {p.name: p.read_bytes() for p in model.iterdir()}
    update = plan_colmap_update(model, rig)

    class CutShort:
        def __init__(self, reconstruction):
            self._reconstruction = reconstruction

        def write_binary(self, where):
            self._reconstruction.write_binary(where)
            cameras = Path(where) / "cameras.bin"
            cameras.write_bytes(cameras.read_bytes()[:50])

    update = replace(update, model=replace(update.model, reconstruction=CutShort(update.model.reconstruction)))
    with pytest.raises(InputError, match=r"cameras\.bin: rewritten, came out 50 bytes against \d+.*restored from"):
        apply_colmap_update(update)
    assert {p.name: p.read_bytes() for p in model.iterdir() if p.is_file()} == before


def test_a_model_from_before_rigs_and_frames_is_read(tmp_path, make_rig):
    from rigcal.io.colmap import read_colmap_model

    rig, _, _ = make_rig(2)
    model = _colmap_model(tmp_path / "sparse", rig.names, points=3)
    (model / "rigs.bin").unlink()
    (model / "frames.bin").unlink()
    assert read_colmap_model(model).reconstruction.num_points3D() == 3


def test_a_set_whose_file_cannot_be_replaced_keeps_the_earlier_set(tmp_path, monkeypatch):
    """A target that is a directory is found before any rename; a rename failing half-way puts the others back."""
    import os

    from rigcal.io.atomic import write_texts

    names = [tmp_path / n for n in ("a.json", "b.json", "c.html")]
    write_texts({p: "old" for p in names[:2]})
    names[2].mkdir()
    with pytest.raises(InputError, match=r"c\.html.*Is a directory"):
        write_texts({p: "new" for p in names})
    assert [p.read_text() for p in names[:2]] == ["old", "old"]
    names[2].rmdir()
    write_texts({p: "old" for p in names})
    real = os.replace

    def second_fails(src, dst):
        if str(dst) == str(names[1]) and ".tmp" in str(src):
            raise OSError(28, "No space left on device", str(src), None, str(dst))
        return real(src, dst)

    monkeypatch.setattr(os, "replace", second_fails)
    with pytest.raises(InputError, match=r"b\.json.*No space left"):
        write_texts({p: "new" for p in names})
    assert [p.read_text() for p in names] == ["old"] * 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.json", "c.html"]


def test_a_colmap_model_that_cannot_be_updated_is_restored(tmp_path, make_rig, monkeypatch):
    import os

    import rigcal.io.colmap

    rig, _, _ = make_rig(3)
    model = _colmap_model(tmp_path / "sparse", rig.names)
    before = {p.name: p.read_bytes() for p in model.iterdir()}
    calls = []
    real = os.replace

    def third_fails(src, dst):
        calls.append(dst)
        if len(calls) == 3:
            raise OSError(28, "No space left on device")
        return real(src, dst)

    monkeypatch.setattr(rigcal.io.colmap.os, "replace", third_fails)
    with pytest.raises(InputError, match="could not be updated.*restored from"):
        update_colmap_model(model, rig)
    assert {p.name: p.read_bytes() for p in model.iterdir() if p.is_file()} == before


def test_a_colmap_model_is_not_touched_without_room_to_back_it_up_and_rewrite_it(tmp_path, make_rig, monkeypatch):
    """pycolmap's writer leaves files cut short on a full disk and says nothing: a model was replaced by them, exit 0."""
    import shutil
    from collections import namedtuple

    rig, _, _ = make_rig(3)
    model = _colmap_model(tmp_path / "sparse", rig.names)
    before = {p.name: p.read_bytes() for p in model.iterdir()}
    monkeypatch.setattr(shutil, "disk_usage", lambda where: namedtuple("usage", "total used free")(10**9, 10**9 - 1000, 1000))
    with pytest.raises(InputError, match="not enough free space.*it was not changed"):
        update_colmap_model(model, rig)
    assert {p.name: p.read_bytes() for p in model.iterdir()} == before
