"""Synthetic scenes: exact geometry, the noise model, initial errors, determinism and file round trip."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pydantic
import pytest

from rigcal import evaluate, poses
from rigcal.io.calibration import read_calibration
from rigcal.io.hdf5 import read_depth_file
from rigcal.synth import SCENES, SynthConfig, generate, truth_json, write_scene
from rigcal.synth.noise import edge_band
from rigcal.synth.raycast import Hit

SMALL = dict(width=320, height=180)
PX = 320 / 1280  # noise figures are HD720 pixels: in 320-px images they shrink by this
SIGMA_D = 0.15 * PX  # realistic white disparity noise in SMALL images


# --- helpers (independent of the generator's own code) -------------------------------------


def pixel_rays(intr) -> np.ndarray:
    """(H, W, 3) camera rays (u', v', 1) of a pinhole K: depth z maps to the point z·ray."""
    v, u = np.mgrid[0 : intr.height, 0 : intr.width].astype(float)
    return np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], axis=-1)


def world_points(scene, name: str, depth: np.ndarray) -> np.ndarray:
    """(H, W, 3) world points of a depth map under the TRUE pose (NaN where no depth)."""
    cam = pixel_rays(scene.truth.sensors[name].intrinsics) * depth[..., None].astype(float)
    pose = scene.truth.world_from_camera[name]
    return cam @ pose[:3, :3].T + pose[:3, 3]


def label_mask(scene, name: str, *labels: str) -> np.ndarray:
    ids = [i for i, o in enumerate(scene.meta["objects"]) if o["label"] in labels]
    return np.isin(scene.surface[name], ids)


def erode(mask: np.ndarray, r: int) -> np.ndarray:
    out = mask.copy()
    for dv in range(-r, r + 1):
        for du in range(-r, r + 1):
            out &= np.roll(np.roll(mask, dv, 0), du, 1)
    return out


def band_bbox(scene, name: str) -> tuple[np.ndarray, np.ndarray]:
    """XZ bounding box of the true near-floor band (y < 0.30 m) a camera sees."""
    p = world_points(scene, name, scene.true_depth[name]).reshape(-1, 3)
    p = p[np.isfinite(p[:, 1]) & (p[:, 1] < 0.30)][:, [0, 2]]
    return p.min(axis=0), p.max(axis=0)


def boxes_overlap(a, b) -> bool:
    return bool(np.all(a[0] <= b[1]) and np.all(b[0] <= a[1]))


# --- fixtures ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def exact():
    return generate(scene="noise-free", frames=2, **SMALL)


@pytest.fixture(scope="module")
def noisy():
    return generate(scene="furnished", frames=8, seed=1, **SMALL)


# --- geometry ------------------------------------------------------------------------------


def test_noise_free_floor_depth_is_the_ray_plane_depth(exact):
    assert exact.config.noise == "none"
    for name in exact.truth.names:
        pose = exact.truth.world_from_camera[name]
        rays_world = pixel_rays(exact.truth.sensors[name].intrinsics) @ pose[:3, :3].T
        analytic = -pose[1, 3] / rays_world[..., 1]  # camera-z of the ray hitting y = 0
        floor = label_mask(exact, name, "floor")
        assert floor.mean() > 0.15
        np.testing.assert_allclose(exact.observations[name].depth[floor], analytic[floor], atol=1e-5, rtol=0)
        np.testing.assert_allclose(exact.raw_frames[name]["depth_map"][1][floor], analytic[floor], atol=1e-5, rtol=0)


def test_noise_free_points_lie_on_the_floor_and_inside_the_room(exact):
    for name in exact.truth.names:
        obs = exact.observations[name]
        assert obs.valid.all(), "a closed room leaves no pixel without depth"
        assert np.all(obs.confidence == 1.0)
        assert np.all(exact.raw_frames[name]["confidence_map"] == 1.0)
        p = world_points(exact, name, obs.depth)
        floor = label_mask(exact, name, "floor")
        assert np.abs(p[floor][:, 1]).max() < 1e-5
        assert p[..., 1].min() > -1e-5 and p[..., 1].max() < 2.6 + 1e-4
        assert np.abs(p[..., 0]).max() < 3.0 + 1e-4 and np.abs(p[..., 2]).max() < 2.5 + 1e-4


def test_true_rig_is_rigid_and_cameras_are_mounted_as_specified(exact):
    truth = exact.truth
    assert truth.names == ["cam0", "cam1", "cam2", "cam3"] and truth.reference == "cam0"
    assert exact.initial.reference == "cam0" and exact.initial.names == truth.names
    for name, pose in truth.world_from_camera.items():
        assert poses.is_rigid(pose, tol=1e-9)
        centre, forward = pose[:3, 3], pose[:3, 2]
        assert 1.8 <= centre[1] <= 2.4
        assert 25.0 <= np.degrees(np.arcsin(-forward[1])) <= 40.0
        to_centre = -centre[[0, 2]] / np.linalg.norm(centre[[0, 2]])
        assert forward[[0, 2]] @ to_centre / np.linalg.norm(forward[[0, 2]]) > np.cos(np.radians(10))
        intr = truth.sensors[name].intrinsics
        assert 500 <= intr.fx * 1280 / intr.width <= 700
        assert abs(intr.cx - (intr.width - 1) / 2) < 0.02 * intr.width
        assert truth.sensors[name].baseline_m == 0.12 and "ZED" in truth.sensors[name].model
    assert len({s.intrinsics.fx for s in truth.sensors.values()}) == 4  # varies per camera


def test_neighbouring_room_cameras_share_the_near_floor_band(exact):
    cells = {}
    for name in exact.truth.names:
        p = world_points(exact, name, exact.true_depth[name]).reshape(-1, 3)
        band = p[p[:, 1] < 0.30]
        cells[name] = set(map(tuple, np.floor(band[:, [0, 2]] / 0.25).astype(int)))
    names = exact.truth.names
    for a, b in zip(names, names[1:] + names[:1]):
        assert len(cells[a] & cells[b]) > 0.5 * min(len(cells[a]), len(cells[b]))


def test_scene_contents():
    assert {"furnished", "bare", "corridor", "noise-free"} <= set(SCENES)
    bare = generate(scene="bare", frames=1, noise="none", **SMALL)
    assert set(bare.meta["object_counts"]) == {"floor", "ceiling", "wall", "baseboard"}
    for o in bare.meta["objects"]:
        if o["label"] == "baseboard":
            size = np.subtract(o["max"], o["min"])
            assert size[1] == pytest.approx(0.08) and min(size[0], size[2]) == pytest.approx(0.015)
    counts = generate(frames=1, noise="none", **SMALL).meta["object_counts"]
    assert counts["table-leg"] == 4 and counts["chair-leg"] >= 8 and counts["pillar"] == 1
    assert counts["floor-box"] >= 2 and ("sofa" in counts or "cabinet" in counts)


def test_corridor_neighbours_overlap_but_distant_cameras_do_not():
    scene = generate(scene="corridor", frames=1, noise="none", **SMALL)
    names = scene.truth.names
    assert len(names) == 6
    boxes = {n: band_bbox(scene, n) for n in names}
    for i, name in enumerate(names):
        neighbours = [names[j] for j in (i - 1, i + 1) if 0 <= j < len(names)]
        assert any(boxes_overlap(boxes[name], boxes[m]) for m in neighbours), name
    assert not boxes_overlap(boxes["cam0"], boxes["cam5"])


def test_camera_count_resolution_and_validation():
    scene = generate(cameras=7, frames=1, noise="none", width=200, height=120)
    assert scene.truth.names == [f"cam{k}" for k in range(7)]
    assert scene.observations["cam6"].depth.shape == (120, 200)
    assert 500 <= scene.truth.sensors["cam3"].intrinsics.fx * 1280 / 200 <= 700
    for bad in (dict(cameras=1), dict(cameras=13), dict(scene="attic"), dict(noise="loud"), dict(colour=1)):
        with pytest.raises(pydantic.ValidationError):
            SynthConfig(**bad)
    cfg = generate(SynthConfig(seed=3, **SMALL), frames=1, noise="none").config
    assert (cfg.seed, cfg.frames, cfg.width) == (3, 1, 320)


# --- initial extrinsics ----------------------------------------------------------------------


def test_initial_poses_are_marker_world_times_truth_times_perturbation():
    scene = generate(frames=1, noise="none", init_rotation_deg=2.0, init_translation_m=0.04, seed=4, **SMALL)
    marker = np.array(scene.meta["marker_from_world"])
    assert poses.rotation_angle_deg(marker[:3, :3]) == pytest.approx(0.3, abs=1e-9)
    assert abs(poses.so3_log(marker[:3, :3])[1]) < 1e-12  # tilt axis is horizontal
    for name in scene.truth.names:  # the reference camera is perturbed too
        delta = poses.invert(marker @ scene.truth.world_from_camera[name]) @ scene.initial.world_from_camera[name]
        assert 1.0 <= poses.rotation_angle_deg(delta[:3, :3]) <= 3.0
        assert 0.02 <= np.linalg.norm(delta[:3, 3]) <= 0.06
        assert scene.meta["perturbation"][name]["rotation_deg"] == pytest.approx(poses.rotation_angle_deg(delta[:3, :3]), abs=1e-5)


def test_a_turned_marker_world_turns_only_the_initial_calibration():
    """``marker_yaw_deg`` lays the marker board at an angle to the walls: the initial calibration turns about
    +Y by exactly that, with the same errors; the truth and the depth do not change."""
    square = generate(frames=1, noise="none", seed=4, **SMALL)
    turned = generate(frames=1, noise="none", seed=4, marker_yaw_deg=30.0, **SMALL)
    turn = poses.make_pose(poses.so3_exp(poses.UP * np.radians(30.0)), np.zeros(3))
    for name in square.truth.names:
        np.testing.assert_allclose(turned.initial.world_from_camera[name], turn @ square.initial.world_from_camera[name], atol=1e-12)
        np.testing.assert_array_equal(turned.truth.world_from_camera[name], square.truth.world_from_camera[name])
        np.testing.assert_array_equal(turned.observations[name].depth, square.observations[name].depth)
    with pytest.raises(pydantic.ValidationError):
        SynthConfig(marker_yaw_deg=float("nan"))


def test_initial_errors_have_the_expected_size():
    scene = generate(frames=1, noise="none", seed=2, **SMALL)  # 1°, 25 mm, 0.3° marker tilt
    errors = evaluate.camera_errors(scene.initial, scene.truth)
    ref = scene.truth.world_from_camera["cam0"]
    for name, e in errors.items():
        if name == "cam0":
            assert e.rotation_deg < 1e-6 and e.translation_mm < 1e-6
            continue
        lever = np.linalg.norm(scene.truth.world_from_camera[name][:3, 3] - ref[:3, 3])
        assert 0.2 <= e.rotation_deg <= 3.0  # two independent ~1° perturbations
        # two ~25 mm offsets plus the reference's ~1° rotation acting on the lever arm
        assert 5.0 <= e.translation_mm <= 2 * 37.5 + 1000 * lever * np.radians(1.5)
        assert e.gravity_deg <= 0.3 + 1.5 + 1e-9
    clean = generate(frames=1, noise="none", init_rotation_deg=0, init_translation_m=0, **SMALL)
    for e in evaluate.camera_errors(clean.initial, clean.truth).values():
        assert e.rotation_deg < 1e-6 and e.translation_mm < 1e-6  # the marker world cancels in relative poses
        assert e.gravity_deg == pytest.approx(0.3, abs=1e-6)  # ... but not in gravity
    assert max(e.height_mm for e in evaluate.camera_errors(clean.initial, clean.truth).values()) > 0.1


# --- noise ---------------------------------------------------------------------------------


def floor_interior(scene, name: str) -> np.ndarray:
    return erode(label_mask(scene, name, "floor"), 3)


def per_pixel_depth_std(scene, name: str) -> tuple[np.ndarray, np.ndarray]:
    frames = scene.raw_frames[name]["depth_map"]
    keep = floor_interior(scene, name) & (np.sum(np.isfinite(frames), axis=0) >= 6)
    return scene.true_depth[name][keep], np.nanstd(frames[:, keep], axis=0, ddof=1)


def test_realistic_depth_noise_grows_with_z_squared(noisy):
    near_far = []
    for name in noisy.truth.names:
        z, std = per_pixel_depth_std(noisy, name)
        intr = noisy.truth.sensors[name].intrinsics
        expected = z**2 * SIGMA_D / (intr.fx * 0.12)
        assert np.median(std / expected) == pytest.approx(1.0, rel=0.25)
        near, far = (z > 2.0) & (z < 3.0), (z > 4.5) & (z < 6.0)
        near_far.append((np.mean(std[near] ** 2) ** 0.5, np.mean(z[near] ** 2), np.mean(std[far] ** 2) ** 0.5, np.mean(z[far] ** 2)))
    sn, zn, sf, zf = np.mean(near_far, axis=0)
    assert sf / sn == pytest.approx(zf / zn, rel=0.2)  # ratio of std = ratio of z², not of z
    assert sf / sn > 1.5 * np.sqrt(zf / zn)


def test_strong_noise_is_about_twice_realistic():
    kw = dict(frames=8, seed=1, **SMALL)
    realistic, strong = generate(noise="realistic", **kw), generate(noise="strong", **kw)
    ratios = []
    for name in realistic.truth.names:
        z1, s1 = per_pixel_depth_std(realistic, name)
        z2, s2 = per_pixel_depth_std(strong, name)
        ratios.append(np.median(s2[z2 < 4]) / np.median(s1[z1 < 4]))
    assert 1.6 <= np.mean(ratios) <= 2.5


def test_unbiased_noise_is_realistic_without_the_static_bias():
    kw = dict(frames=8, seed=1, **SMALL)
    realistic, unbiased = generate(noise="realistic", **kw), generate(noise="unbiased", **kw)
    scale = SMALL["width"] / 1280  # bias figures are HD720 pixels
    for name in realistic.truth.names:
        assert 0.5 * 0.04 * scale < np.abs(realistic.disparity_bias[name]).max() <= 1.25 * 0.04 * scale + 1e-6
        assert not unbiased.disparity_bias[name].any()
        _, s1 = per_pixel_depth_std(realistic, name)
        _, s2 = per_pixel_depth_std(unbiased, name)
        assert np.median(s2) == pytest.approx(np.median(s1), rel=0.1)  # the same random noise


def test_bending_noise_keeps_only_the_part_of_the_static_bias_that_bends_planes():
    kw = dict(frames=4, seed=1, **SMALL)
    realistic, bending = generate(noise="realistic", **kw), generate(noise="bending", **kw)
    h, w = SMALL["height"], SMALL["width"]
    v, u = np.mgrid[0:h, 0:w]
    design = np.stack([np.ones(h * w), u.ravel(), v.ravel()], axis=1)
    for name in realistic.truth.names:
        full, bent = realistic.disparity_bias[name].astype(float), bending.disparity_bias[name].astype(float)
        removed = (full - bent).ravel()  # an affine image: a plane in (u, v, value)
        coeffs, *_ = np.linalg.lstsq(design, removed, rcond=None)
        assert np.abs(design @ coeffs - removed).max() < 1e-6
        assert np.abs(design.T @ bent.ravel()).max() < 1e-3 * h * w * np.abs(full).max()  # nothing affine left
        assert np.abs(removed).max() > 0.1 * np.abs(full).max()  # and there was some


def test_metric_noise_does_not_depend_on_the_resolution():
    def std_over_z2(width, height):
        scene = generate(frames=6, seed=1, width=width, height=height)
        return np.median(np.concatenate([std / z**2 for z, std in (per_pixel_depth_std(scene, n) for n in scene.truth.names)]))

    assert std_over_z2(640, 360) == pytest.approx(std_over_z2(320, 180), rel=0.15)


def test_disparity_bias_is_smooth_static_and_survives_pooling(noisy):
    residuals, biases = [], []
    for name in noisy.truth.names:
        bias = noisy.disparity_bias[name]
        assert 0.03 * PX <= np.abs(bias).max() <= 0.05 * PX
        assert np.abs(np.diff(bias, axis=1)).max() < 0.05 * np.abs(bias).max()  # smooth
        fb = noisy.truth.sensors[name].intrinsics.fx * 0.12
        keep = floor_interior(noisy, name) & noisy.observations[name].valid
        residual = np.where(keep, fb / noisy.observations[name].depth - fb / noisy.true_depth[name], np.nan)
        # 16×16-pixel block means: the white noise averages away, the bias does not
        blocks = lambda a: a[:176, :320].reshape(11, 16, 20, 16).transpose(0, 2, 1, 3).reshape(220, -1)  # noqa: E731
        rb, bb = blocks(residual), blocks(bias)
        good = np.sum(np.isfinite(rb), axis=1) > 100
        residuals += list(np.nanmean(rb[good], axis=1))
        biases += [np.mean(b[np.isfinite(r)]) for b, r in zip(bb[good], rb[good])]
    r, b = np.array(residuals), np.array(biases)
    assert len(r) > 100
    rms = lambda a: float(np.sqrt(np.mean(a**2)))  # noqa: E731
    assert rms(r) > 0.01 * PX  # pooled minus truth is not zero-mean ...
    assert rms(r - b) < 0.4 * rms(r) and np.abs(r - b).max() < 0.02 * PX  # ... it is the bias field


def test_flying_pixels_dropouts_and_confidence(noisy):
    for name in noisy.truth.names:
        frames = noisy.raw_frames[name]["depth_map"]
        conf = noisy.raw_frames[name]["confidence_map"]
        true = noisy.true_depth[name]
        assert frames.dtype == np.float32 and conf.dtype == np.float32 and frames.shape == (8, 180, 320)
        lost = ~np.isfinite(frames)
        assert 0.02 <= lost.mean() <= 0.25
        assert np.isfinite(noisy.observations[name].depth).mean() > 0.85
        edge = edge_band(Hit(true, noisy.surface[name], np.ones_like(true)), 0.03)
        fb = noisy.truth.sensors[name].intrinsics.fx * 0.12
        outlier = np.abs(fb / frames - fb / true) > 10 * SIGMA_D  # 10 σ in disparity: flying pixels only
        assert outlier.sum() > 50 and outlier[:, edge].sum() == outlier.sum()
        assert conf.min() >= 1.0 and conf.max() <= 100.0 and np.all(conf[lost] == 100.0)
        clean = floor_interior(noisy, name) & (true < 4.0) & ~edge
        assert np.median(conf[:, clean]) < 15
        assert np.median(conf[:, edge & ~lost.all(axis=0)]) > np.median(conf[:, clean]) + 25
        pooled = noisy.observations[name].confidence
        assert pooled.shape == true.shape and np.median(pooled[clean]) < 15


def test_timestamps_are_15_fps_with_per_camera_offsets(noisy):
    starts = []
    for name in noisy.truth.names:
        ts = noisy.raw_frames[name]["timestamp_ns"]
        assert ts.dtype == np.int64 and ts.shape == (8,)
        np.testing.assert_allclose(np.diff(ts), 1e9 / 15, atol=1e6)
        starts.append(ts[0])
        assert np.array_equal(noisy.observations[name].timestamps_ns, ts)
    spread = (max(starts) - min(starts)) / 1e6
    assert 0.5 < spread < 15.0  # a few ms apart: not hardware-synchronised


# --- determinism and files -------------------------------------------------------------------


def test_same_seed_same_scene_other_seed_other_scene():
    kw = dict(frames=2, width=160, height=90)
    a, b, c = generate(seed=7, **kw), generate(seed=7, **kw), generate(seed=8, **kw)
    for name in a.truth.names:
        np.testing.assert_array_equal(a.raw_frames[name]["depth_map"], b.raw_frames[name]["depth_map"])
        np.testing.assert_array_equal(a.observations[name].confidence, b.observations[name].confidence)
        np.testing.assert_array_equal(a.initial.world_from_camera[name], b.initial.world_from_camera[name])
        assert not np.allclose(a.truth.world_from_camera[name], c.truth.world_from_camera[name])
        assert not np.array_equal(a.observations[name].depth, c.observations[name].depth, equal_nan=True)
    quiet = generate(seed=7, noise="none", **kw)  # the noise level does not move the cameras
    for name in a.truth.names:
        np.testing.assert_array_equal(a.truth.world_from_camera[name], quiet.truth.world_from_camera[name])
        np.testing.assert_array_equal(a.initial.world_from_camera[name], quiet.initial.world_from_camera[name])


def test_write_scene_round_trips(tmp_path, noisy):
    paths = write_scene(noisy, tmp_path / "out")
    assert paths["depth"].name == "scene.h5" and paths["truth"].name == "truth.json"
    data = read_depth_file(paths["depth"])
    assert data.rig.names == noisy.truth.names and data.rig.reference == "cam0"
    for name in noisy.truth.names:
        want, got = noisy.truth.sensors[name], data.rig.sensors[name]
        np.testing.assert_allclose(got.intrinsics.matrix, want.intrinsics.matrix, rtol=0, atol=1e-12)
        assert (got.intrinsics.width, got.intrinsics.height, got.baseline_m) == (320, 180, 0.12)
        np.testing.assert_allclose(data.rig.world_from_camera[name], noisy.initial.world_from_camera[name], atol=1e-9)
        np.testing.assert_array_equal(data.observations[name].depth, noisy.observations[name].depth)
        assert data.observations[name].frame_count == 8
    truth = json.loads(paths["truth"].read_text())
    schema = json.loads((Path(__file__).parents[1] / "data_schemas" / "calibration.schema.json").read_text())
    pytest.importorskip("jsonschema").validate(truth, schema)
    calibration = read_calibration(paths["truth"])  # what `rigcal refine --truth` reads
    assert calibration.reference == "cam0" and list(calibration.world_from_sensor) == noisy.truth.names
    assert truth["format"] == "rigcal.calibration" and truth["version"] == 1 and truth["reference"] == "cam0"
    for name in noisy.truth.names:
        np.testing.assert_allclose(truth["sensors"][name]["world_from_sensor"], noisy.truth.world_from_camera[name], atol=1e-12)
    errors = evaluate.camera_errors(noisy.initial, noisy.truth)
    assert truth["initial_error"]["cam2"]["rotation_deg"] == pytest.approx(errors["cam2"].rotation_deg, abs=1e-5)
    assert truth["scene"]["scene"] == "furnished" and truth["scene"]["seed"] == 1
    assert truth["scene"]["noise"]["disparity_sigma_px"] == 0.15
    assert truth == json.loads(json.dumps(truth_json(noisy)))


def test_hd720_default_smoke():
    scene = generate(frames=2)
    assert scene.config.width == 1280 and scene.config.height == 720 and scene.config.noise == "realistic"
    for name, obs in scene.observations.items():
        assert obs.depth.shape == (720, 1280) and obs.depth.dtype == np.float32
        assert 500 <= scene.truth.sensors[name].intrinsics.fx <= 700
        assert np.isfinite(obs.depth).mean() > 0.85
