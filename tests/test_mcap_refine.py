"""A scene calibrated from its MCAP recording lands where its HDF5 twin does."""

import rigcal
from rigcal import poses
from rigcal.evaluate import camera_errors
from rigcal.io.mcap import write_scene_mcap
from rigcal.synth import SynthConfig, generate, write_scene


def test_mcap_and_hdf5_twins_give_the_same_calibration(tmp_path):
    scene = generate(SynthConfig(scene="furnished", width=1280, height=720, frames=4, seed=6))
    h5 = write_scene(scene, tmp_path)["depth"]
    rec = tmp_path / "scene.mcap"
    write_scene_mcap(scene, rec)
    from_h5 = rigcal.refine(h5, stage="icp")
    from_mcap = rigcal.refine(rec, stage="icp")
    # The readers agree to float precision (the REP 103 round trip leaves ~1e-15 in the poses) ...
    for name in scene.truth.names:
        delta = poses.invert(from_h5.initial_rig.world_from_camera[name]) @ from_mcap.initial_rig.world_from_camera[name]
        assert poses.rotation_angle_deg(delta[:3, :3]) < 1e-9
    # ... and the calibrations agree to well within their accuracy (0.1–0.3°, 10–30 mm here): a 1e-15
    # difference can flip a point into the next voxel or a match past its gate, which moves a result by a
    # few hundredths of a degree (measured: 0.021°).
    for name in scene.truth.names:
        delta = poses.invert(from_h5.rig.world_from_camera[name]) @ from_mcap.rig.world_from_camera[name]
        assert poses.rotation_angle_deg(delta[:3, :3]) < 0.05
        assert 1000 * abs(delta[:3, 3]).max() < 5.0
    errors = camera_errors(from_mcap.rig, scene.truth)
    assert max(e.rotation_deg for e in errors.values()) < 0.3
    assert max(e.translation_mm for e in errors.values()) < 30
