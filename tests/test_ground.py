"""The ground stage, judged against the truth of synthetic rooms.

Targets (issue): gravity within 0.05° and height within 3 mm with realistic
noise, 0.005° / 0.5 mm noise-free; no turn about the vertical, XZ untouched. The synthetic ZED
noise has a static, smooth disparity bias that pooling cannot remove and that
tilts every plane a camera sees, the floor included: no floor fit can undo it
(it is a plane again). So the realistic-noise tests are split in two: with the
bias taken out of the observations the stage must meet the targets by a wide
margin, and with the bias in it must stay within a small margin of the best
any floor fit can do (the plane through the exact floor pixels plus the bias).
Scenes are 640×360 with 3 frames: small enough for the whole file to run in
seconds, large enough to keep the point of each test.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from rigcal import poses
from rigcal.errors import CalibrationError
from rigcal.evaluate import camera_errors
from rigcal.rig import Dataset, DepthObservation, Intrinsics, Rig, Sensor
from rigcal.stages import StageContext, available_stages
from rigcal.synth import SCENES, SceneSpec, SynthConfig, generate
from rigcal.synth import cameras as synth_cameras
from rigcal.synth import scenes as synth_scenes
from rigcal.unproject import CameraPoints, UnprojectConfig
from rigcal_ground import GroundConfig, GroundStage, Plane
from rigcal_ground.config import FloorChoiceConfig, PlaneSearchConfig
from rigcal_ground.consensus import FloorCandidate, choose_floor
from rigcal_ground.levelling import level, rotation_taking, yaw_pitch_roll_deg
from rigcal_ground.normals import grid_normals
from rigcal_ground.plane import PlaneFit, PlanePoints, ransac_plane, refit_plane

SMALL = dict(width=640, height=360, frames=3)
KINDS = ["furnished", "bare", "corridor"]
REALDATA = Path(__file__).resolve().parents[1].parent / "shared" / "realdata"


@lru_cache(maxsize=None)
def scene(kind: str = "furnished", noise: str = "realistic", seed: int = 0, **size):
    return generate(SynthConfig(scene=kind, noise=noise, seed=seed, **(size or SMALL)))


def run(rig: Rig, observations: dict, config: GroundConfig | None = None):
    ctx = StageContext(Dataset(rig, dict(observations), Path("synthetic")))
    report = GroundStage().run(ctx, config or GroundConfig())
    return ctx, report


def floor_id(s) -> int:
    return [o["label"] for o in s.meta["objects"]].index("floor")


def without_bias(s) -> dict[str, DepthObservation]:
    """The observations with the static disparity bias taken out (median pooling commutes with it)."""
    out = {}
    for name, obs in s.observations.items():
        fb = s.truth.sensors[name].intrinsics.fx * s.truth.sensors[name].baseline_m
        out[name] = DepthObservation(fb / (fb / obs.depth - s.disparity_bias[name]), obs.confidence, obs.frame_count)
    return out


def bias_limited_errors(s, name: str) -> tuple[float, float]:
    """(gravity °, height mm) of the plane through the exact floor pixels plus the static bias.

    That is the best any floor fit can do: the bias is smooth and static, so its
    affine part over the floor is indistinguishable from a tilt.
    """
    sensor, truth = s.truth.sensors[name], s.truth.world_from_camera[name]
    intr, fb = sensor.intrinsics, sensor.intrinsics.fx * sensor.baseline_m
    v, u = np.nonzero((s.surface[name] == floor_id(s)) & np.isfinite(s.true_depth[name]))
    inverse = 1.0 / s.true_depth[name][v, u] + s.disparity_bias[name][v, u] / fb  # inverse depth is linear in a plane
    rays = np.column_stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones(len(u))])
    q = np.linalg.lstsq(rays, inverse, rcond=None)[0]
    normal, height = -q / np.linalg.norm(q), 1.0 / np.linalg.norm(q)
    return poses.angle_between_deg(normal, poses.up_in_camera(truth)), 1000.0 * abs(height - truth[1, 3])


def wall_only_depth(s, name: str, distance: float = 1.5) -> np.ndarray:
    """What the camera would see pointed at a wall: a vertical plane ``distance`` ahead, nothing else."""
    intr, pose = s.truth.sensors[name].intrinsics, s.truth.world_from_camera[name]
    ahead = pose[:3, 2] * [1.0, 0.0, 1.0]
    wall_normal = pose[:3, :3].T @ (ahead / np.linalg.norm(ahead))  # camera frame, pointing away
    v, u = np.mgrid[0 : intr.height, 0 : intr.width]
    denom = ((u - intr.cx) / intr.fx) * wall_normal[0] + ((v - intr.cy) / intr.fy) * wall_normal[1] + wall_normal[2]
    with np.errstate(divide="ignore"):
        return np.where(denom > 0.05, distance / denom, np.nan).astype(np.float32)


# --- the stage as a plugin ------------------------------------------------------------


def test_ransac_finds_the_plane_among_outliers_and_repeats_itself():
    rng = np.random.default_rng(3)
    floor = np.column_stack([rng.uniform(-2, 2, 3000), np.full(3000, 1.5), rng.uniform(1, 5, 3000)])  # y = 1.5 (down)
    clutter = rng.uniform([-2, -1, 1], [2, 1.4, 5], size=(2000, 3))
    points = rng.permutation(np.vstack([floor + rng.normal(0, 0.002, floor.shape), clutter]))
    config = PlaneSearchConfig()
    plane, inliers = ransac_plane(points, config, seed=7)
    assert abs(abs(plane.normal[1]) - 1.0) < 1e-3 and plane.offset == pytest.approx(1.5, abs=0.01)
    assert len(inliers) > 2900 and np.all(np.abs(plane.distance(points[inliers])) < config.ransac_distance_m)
    again, same = ransac_plane(points, config, seed=7)
    assert np.array_equal(again.normal, plane.normal) and again.offset == plane.offset and np.array_equal(same, inliers)
    assert ransac_plane(points[:2], config, seed=7) is None


def test_stage_is_registered_and_declared():
    assert available_stages()["ground"] is GroundStage
    assert GroundStage.name == "ground" and GroundStage.requires == ()
    assert GroundStage.summary and "\n" not in GroundStage.summary
    config = GroundStage.Config()
    assert isinstance(config.unproject, UnprojectConfig)

    def undocumented(model) -> list[str]:
        missing = [name for name, f in type(model).model_fields.items() if not f.description]
        for name in type(model).model_fields:
            value = getattr(model, name)
            if hasattr(type(value), "model_fields"):
                missing += [f"{name}.{m}" for m in undocumented(value)]
        return missing

    assert undocumented(config) == []
    assert GroundStage.Config(**{"planes": {"max_planes": 3}, "seed": 4}).planes.max_planes == 3


# --- accuracy against the truth ---------------------------------------------------------


@pytest.mark.parametrize("kind", [*KINDS, "noise-free"])
def test_noise_free_scenes_are_levelled_exactly(kind):
    s = scene(kind, "none")
    ctx, report = run(s.initial, s.observations)
    assert report.failed == []
    for name, err in camera_errors(ctx.rig, s.truth).items():
        assert err.gravity_deg < 0.005, (name, err)
        assert err.height_mm < 0.5, (name, err)


@pytest.mark.parametrize("kind", KINDS)
def test_realistic_noise_without_static_bias_beats_the_target(kind):
    """Random disparity noise, flying pixels, drop-outs, clutter on the floor: well inside 0.05° / 3 mm."""
    s = scene(kind)
    ctx, report = run(s.initial, without_bias(s))
    assert report.failed == []
    for name, err in camera_errors(ctx.rig, s.truth).items():
        assert err.gravity_deg < 0.03, (name, err)
        assert err.height_mm < 1.5, (name, err)


@pytest.mark.parametrize("kind", KINDS)
def test_realistic_noise_is_limited_only_by_the_static_bias(kind):
    s = scene(kind)
    initial = camera_errors(s.initial, s.truth)
    ctx, report = run(s.initial, s.observations)
    assert report.failed == []
    for name, err in camera_errors(ctx.rig, s.truth).items():
        best_gravity, best_height = bias_limited_errors(s, name)
        assert err.gravity_deg < best_gravity + 0.025, (name, err, best_gravity)
        assert err.height_mm < best_height + 1.5, (name, err, best_height)
        assert err.gravity_deg < 0.12 and err.height_mm < 5.0, (name, err)
        assert err.gravity_deg < initial[name].gravity_deg / 3, (name, err, initial[name])


def test_strong_noise_still_levels():
    s = scene("furnished", "strong")
    ctx, report = run(s.initial, s.observations)
    assert report.failed == []
    for name, err in camera_errors(ctx.rig, s.truth).items():
        best_gravity, best_height = bias_limited_errors(s, name)
        assert err.gravity_deg < best_gravity + 0.05, (name, err, best_gravity)
        assert err.height_mm < best_height + 3.0, (name, err, best_height)


def test_no_turn_about_the_vertical_and_horizontal_position_untouched():
    s = scene("furnished")
    ctx, _ = run(s.initial, s.observations)
    for name in s.initial.names:
        before, after = s.initial.world_from_camera[name], ctx.rig.world_from_camera[name]
        assert poses.is_rigid(after, 1e-12)
        np.testing.assert_allclose(after[[0, 2], 3], before[[0, 2], 3], rtol=0, atol=1e-12)
        assert abs(poses.so3_log(after[:3, :3] @ before[:3, :3].T)[1]) < 1e-12  # no turn about the vertical
        assert not np.allclose(after, before)  # pitch, roll and height did change


def test_results_are_reproducible():
    s = scene("furnished")
    first, _ = run(s.initial, s.observations)
    second, _ = run(s.initial, s.observations)
    for name in s.initial.names:
        np.testing.assert_array_equal(first.rig.world_from_camera[name], second.rig.world_from_camera[name])


# --- the floor, not a table top or a wall ----------------------------------------------------


@pytest.fixture
def big_table(monkeypatch):
    """A room whose middle is filled by a 3 × 2.4 m table top at 0.75 m: the largest plane most cameras see."""
    spec = SceneSpec(
        "big-table",
        "6 x 5 m room with a 3 x 2.4 m table",
        lambda rng: synth_scenes.shell(-3.0, 3.0, -2.5, 2.5) + synth_scenes.table(0.0, 0.0, sx=3.0, sz=2.4),
        lambda n, rng: synth_cameras.room_mounts(n, 3.0, 2.5, rng),
    )
    monkeypatch.setitem(SCENES, "big-table", spec)
    return generate(SynthConfig(scene="big-table", noise="realistic", **SMALL))


def test_a_large_table_top_is_not_taken_for_the_floor(big_table):
    s = big_table
    ctx, report = run(s.initial, s.observations)
    assert report.failed == []
    assert all(report.cameras[n]["candidates"] >= 2 for n in s.initial.names)  # the table was a candidate
    for name, err in camera_errors(ctx.rig, s.truth).items():
        assert err.height_mm < 5.0 and err.gravity_deg < 0.15, (name, err)


def test_a_camera_that_sees_only_the_table_is_flagged(big_table):
    s = big_table
    observations = dict(s.observations)
    floor = s.surface["cam0"] == floor_id(s)
    observations["cam0"] = DepthObservation(np.where(floor, np.nan, s.observations["cam0"].depth), None)
    ctx, report = run(s.initial, observations)
    assert report.failed == ["cam0"]
    assert ctx.flags["cam0"] == ["floor_inconsistent"]
    assert report.cameras["cam0"]["offset_from_consensus_m"] == pytest.approx(0.75, abs=0.05)
    np.testing.assert_array_equal(ctx.rig.world_from_camera["cam0"], s.initial.world_from_camera["cam0"])
    errors = camera_errors(ctx.rig, s.truth)
    assert all(errors[n].height_mm < 5.0 for n in s.initial.names if n != "cam0")


def test_cameras_without_a_floor_are_reported_and_left_alone():
    """... where the initial calibration puts them relative to the reference: left in the marker world beside the
    levelled reference, a camera with no floor came out 0.41° / 51 mm from its initial pose relative to the rig."""
    s = scene("furnished")
    observations = dict(s.observations)
    observations["cam1"] = DepthObservation(wall_only_depth(s, "cam1"), None)
    observations["cam2"] = DepthObservation(np.full_like(s.observations["cam2"].depth, np.nan), None)
    ctx, report = run(s.initial, observations)
    assert sorted(report.failed) == ["cam1", "cam2"]
    for name in ("cam1", "cam2"):
        assert "no_floor" in ctx.flags[name]
        assert report.cameras[name]["status"] == "no_floor"
        relative = [poses.invert(r.world_from_camera["cam0"]) @ r.world_from_camera[name] for r in (s.initial, ctx.rig)]
        np.testing.assert_allclose(relative[1], relative[0], atol=1e-12)
        assert not np.allclose(ctx.rig.world_from_camera[name], s.initial.world_from_camera[name])  # carried along
        warning = next(w for w in ctx.warnings if name in w.cameras)
        assert warning.stage == "ground" and f"'{name}'" in warning.message and "floor" in warning.message
        assert name not in ctx.cache["floor"]
    errors = camera_errors(ctx.rig, s.truth)
    for name in ("cam0", "cam3"):
        assert errors[name].gravity_deg < 0.12 and errors[name].height_mm < 5.0


def test_a_camera_without_a_floor_keeps_its_initial_pose_relative_to_the_reference_in_a_run_started_elsewhere():
    """Started from an earlier refinement (here the truth) with --stage ground: a camera with no floor was left at
    that start, 0.83° / 127 mm from where the initial calibration puts it relative to the reference, while its
    warning said it kept its initial pose there (the ICP stage puts such a camera back; now so does this one)."""
    import rigcal
    from rigcal.io.calibration import Calibration

    s = scene("furnished")
    observations = dict(s.observations)
    observations["cam2"] = DepthObservation(np.full_like(s.observations["cam2"].depth, np.nan), None)
    result = rigcal.refine(Dataset(s.initial, observations, Path("synthetic.h5")), stage="ground",
                           start_from=Calibration("cam0", dict(s.truth.world_from_camera)))
    relative = [poses.invert(r.world_from_camera["cam0"]) @ r.world_from_camera["cam2"] for r in (s.initial, result.rig)]
    np.testing.assert_allclose(relative[1], relative[0], atol=1e-9)
    assert any("keeps its initial pose relative to the reference" in w.message for w in result.warnings if "cam2" in w.cameras)


def test_no_camera_with_a_floor_is_a_calibration_error():
    s = scene("furnished")
    observations = {n: DepthObservation(wall_only_depth(s, n), None) for n in s.initial.names}
    observations["cam3"] = DepthObservation(np.full_like(s.observations["cam3"].depth, np.nan), None)
    with pytest.raises(CalibrationError, match="no camera sees a usable floor") as caught:
        run(s.initial, observations)
    assert all(f"'{n}'" in str(caught.value) for n in s.initial.names)
    assert caught.value.exit_code == 3


# --- what later stages get ----------------------------------------------------------------


def test_cache_holds_points_and_floors_for_later_stages():
    s = scene("furnished")
    ctx, _ = run(s.initial, s.observations)
    clouds = ctx.cache["camera_points"]
    assert set(clouds) == set(s.initial.names) and all(isinstance(c, CameraPoints) for c in clouds.values())
    assert ctx.cache["camera_points_config"] == GroundConfig().unproject.model_dump()
    for name, floor in ctx.cache["floor"].items():
        pose = ctx.rig.world_from_camera[name]
        assert isinstance(floor, Plane) and abs(np.linalg.norm(floor.normal) - 1) < 1e-12
        np.testing.assert_allclose(pose[:3, :3] @ floor.normal, poses.UP, atol=1e-12)  # up, in the camera frame
        assert floor.offset == pytest.approx(pose[1, 3], abs=1e-12)  # the camera's height above y = 0

    # Same settings: the points are reused as they are; other settings: made afresh.
    kept = dict(clouds)
    GroundStage().run(ctx, GroundConfig())
    assert all(ctx.cache["camera_points"][n] is kept[n] for n in kept)
    GroundStage().run(ctx, GroundConfig(unproject=UnprojectConfig(stride=3)))
    assert all(ctx.cache["camera_points"][n] is not kept[n] for n in kept)
    assert ctx.cache["camera_points_config"]["stride"] == 3


def test_report_has_corrections_fits_and_a_summary():
    s = scene("furnished")
    ctx, report = run(s.initial, s.observations)
    assert report.name == "ground" and report.failed == [] and report.seconds > 0
    for name in s.initial.names:
        cam = report.cameras[name]
        before, after = s.initial.world_from_camera[name], ctx.rig.world_from_camera[name]
        assert cam["status"] == "levelled"
        assert cam["correction"]["tilt_deg"] == pytest.approx(poses.tilt_deg(after, before), abs=1e-5)
        assert cam["correction"]["height_mm"] == pytest.approx(1000 * (after[1, 3] - before[1, 3]), abs=1e-3)
        pitch = np.radians(yaw_pitch_roll_deg(after[:3, :3])[1])  # roll turns the up vector by cos(pitch) of itself
        small_angles = np.hypot(cam["correction"]["pitch_deg"], np.cos(pitch) * cam["correction"]["roll_deg"])
        assert small_angles == pytest.approx(cam["correction"]["tilt_deg"], rel=0.02)
        floor = cam["floor"]
        assert floor["inliers"] > 5000 and 0 < floor["rms_mm"] < 100 and 0 < floor["normal_sigma_deg"] < 0.05
    summary = report.summary
    assert summary["levelled"] == 4 and summary["failed"] == []
    assert summary["max_tilt_correction_deg"] == pytest.approx(
        max(c["correction"]["tilt_deg"] for c in report.cameras.values()), abs=1e-4
    )


def floor_and_wall_depth(intr: Intrinsics, world_from_camera: np.ndarray, wall_z: float) -> np.ndarray:
    """Exact depth of the floor y = 0 and a wall z = ``wall_z`` (world), whichever a ray meets first."""
    v, u = np.mgrid[0 : intr.height, 0 : intr.width]
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones(u.shape)], axis=-1)
    world = rays @ world_from_camera[:3, :3].T  # per unit of depth
    centre = world_from_camera[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        to_floor = np.where(world[..., 1] < 0, -centre[1] / world[..., 1], np.inf)
        to_wall = np.where(world[..., 2] > 0, (wall_z - centre[2]) / world[..., 2], np.inf)
    depth = np.minimum(to_floor, to_wall)
    return np.where(np.isfinite(depth), depth, np.nan).astype(np.float32)


def test_one_camera_looking_at_floor_and_wall():
    """The analytic case: one camera, exact floor and wall; also checks the normals the fit relies on."""
    intr = Intrinsics(300.0, 300.0, 159.5, 119.5, 320, 240)
    truth = synth_cameras.Mount(np.array([0.2, 1.9, 0.0]), np.array([0.1, 0.0, 1.0]), 30.0, 2.0).world_from_camera()
    initial = truth @ poses.make_pose(poses.so3_exp(np.radians([1.0, -0.7, 0.6])), [0.02, -0.03, 0.01])
    depth = floor_and_wall_depth(intr, truth, wall_z=4.0)
    rig = Rig({"solo": Sensor("solo", intr, baseline_m=0.12)}, {"solo": initial}, "solo")
    ctx, report = run(rig, {"solo": DepthObservation(depth)})
    err = camera_errors(ctx.rig, Rig(rig.sensors, {"solo": truth}, "solo"))["solo"]
    assert err.gravity_deg < 1e-4 and err.height_mm < 0.01
    assert report.cameras["solo"]["candidates"] == 1  # the wall is never a floor candidate

    cloud = ctx.cache["camera_points"]["solo"]
    normals = grid_normals(cloud.points, intr, GroundConfig().unproject.stride, 3)
    world_normals = normals @ truth[:3, :3].T
    on_floor = np.abs(poses.transform_points(truth, cloud.points)[:, 1]) < 1e-4
    known = np.isfinite(normals[:, 0])
    assert np.abs(world_normals[on_floor & known & (cloud.points[:, 2] < 3.0)] - [0, 1, 0]).max() < 1e-3
    wall = ~on_floor & known & (poses.transform_points(truth, cloud.points)[:, 1] > 0.1)
    assert wall.sum() > 1000 and np.abs(world_normals[wall] - [0, 0, -1]).max() < 1e-3


def _sun3d_rig(root: Path):
    import open3d as o3d

    k = np.loadtxt(root / "camera-intrinsics.txt")
    sensors, world_from_camera, observations = {}, {}, {}
    for pose_file in sorted((root / "seq-01").glob("frame-*.pose.txt")):
        name = pose_file.name.split(".")[0]
        depth = np.asarray(o3d.io.read_image(str(pose_file.with_name(f"{name}.depth.png")))).astype(np.float32) / 1000
        sensors[name] = Sensor(name, Intrinsics.from_matrix(k, depth.shape[1], depth.shape[0]), baseline_m=0.075)
        world_from_camera[name] = np.loadtxt(pose_file)
        observations[name] = DepthObservation(np.where(depth > 0, depth, np.nan))
    return sensors, world_from_camera, observations


@pytest.mark.skipif(not (REALDATA / "sun3d_studyroom_nvblox").is_dir(), reason="shared/realdata not present")
def test_real_rgbd_frames_find_the_carpet_floor():
    """SUN3D study room (Asus Xtion, carpet): every view finds its floor, at heights the dataset's poses agree on.

    The dataset's world is not gravity-aligned. A first run with a wide tilt tolerance, in a world where the
    first view is taken as level, finds that view's floor; the world turned to make that floor level (and then
    tilted 2° on purpose, like an ArUco world) is the initial calibration of the real run.
    """
    sensors, world_from_camera, observations = _sun3d_rig(REALDATA / "sun3d_studyroom_nvblox")
    first = next(iter(sensors))
    level_first = poses.make_pose(np.diag([-1.0, -1.0, 1.0]), [0, 0, 0]) @ poses.invert(world_from_camera[first])
    rough = {n: level_first @ p for n, p in world_from_camera.items()}
    probe, _ = run(Rig(sensors, rough, first), observations, GroundConfig(floor={"max_tilt_deg": 44.0}))
    up = rough[first][:3, :3] @ probe.cache["floor"][first].normal
    aruco_like = poses.make_pose(poses.so3_exp(np.radians([2.0, 0.0, 0.0])) @ rotation_taking(up, poses.UP), [0, 0, 0])
    _, report = run(Rig(sensors, {n: aruco_like @ p for n, p in rough.items()}, first), observations)

    assert report.failed == [] and report.summary["levelled"] == len(sensors) == 5
    heights = [report.cameras[n]["floor"]["initial_height_m"] for n in sensors]
    assert max(heights) - min(heights) < 0.05  # the dataset's poses agree to about 1.4–3 cm
    for name in sensors:
        assert report.cameras[name]["floor"]["inliers"] > 2000
        assert 1.0 < report.cameras[name]["correction"]["tilt_deg"] < 5.0  # the 2° tilt plus the dataset's errors


# --- the parts on their own ---------------------------------------------------------------------


def test_levelling_is_the_minimal_rotation_and_does_not_turn_about_the_vertical():
    # A camera pitched 40° down and rolled 1°, slightly off: levelled with the true floor it has the truth's up
    # vector, its XZ, and it turned about a horizontal axis only, by the tilt. Restoring its optical axis's heading
    # instead turned it about the vertical too: by 2.7× the tilt at 70° pitch.
    for pitch in (40.0, 70.0):
        mount = synth_cameras.Mount(np.array([1.0, 2.2, -0.5]), np.array([0.6, 0.0, 0.8]), pitch, 1.0)
        true_pose = mount.world_from_camera()
        wrong = true_pose @ poses.make_pose(poses.so3_exp(np.radians([0.8, 0.5, -1.2])), [0.01, -0.02, 0.015])
        floor_in_camera = Plane(poses.up_in_camera(true_pose), float(true_pose[1, 3]))
        levelled, correction = level(wrong, floor_in_camera)
        np.testing.assert_allclose(poses.up_in_camera(levelled), floor_in_camera.normal, atol=1e-12)
        assert levelled[1, 3] == pytest.approx(2.2, abs=1e-12)
        np.testing.assert_allclose(levelled[[0, 2], 3], wrong[[0, 2], 3], atol=1e-12)
        turn = poses.so3_log(levelled[:3, :3] @ wrong[:3, :3].T)  # world axes
        assert abs(turn[1]) < 1e-12 and np.degrees(np.linalg.norm(turn)) == pytest.approx(correction.tilt_deg, abs=1e-9)
        assert correction.tilt_deg == pytest.approx(poses.tilt_deg(wrong, true_pose), abs=1e-9)
        yaw, pitch_, roll = yaw_pitch_roll_deg(true_pose[:3, :3])
        assert (pitch_, roll) == (pytest.approx(pitch), pytest.approx(1.0))


def test_weighted_refit_is_exact_on_a_plane_with_clutter_standing_on_it():
    rng = np.random.default_rng(1)
    plane = Plane(np.array([0.0, -0.8, -0.6]), 2.0)  # camera 2 m above a floor it looks down on
    basis = np.linalg.svd(plane.normal[None])[2][1:]
    on = -plane.offset * plane.normal + rng.uniform(-3, 3, (5000, 2)) @ basis
    on = on[on[:, 2] > 0.5]
    post = -plane.offset * plane.normal + 0.3 * basis[0] + rng.uniform(0.0, 0.05, (400, 1)) * plane.normal
    points = np.vstack([on, post])
    normals = np.vstack([np.tile(plane.normal, (len(on), 1)), np.tile(basis[1], (len(post), 1))])
    cloud = PlanePoints(points, 0.01 * points[:, 2] ** 2, normals)
    start = Plane(poses.so3_exp([0.01, 0.0, 0.0]) @ plane.normal, 2.01)
    fit = refit_plane(start, cloud, PlaneSearchConfig())
    assert poses.angle_between_deg(fit.plane.normal, plane.normal) < 1e-7
    assert fit.plane.offset == pytest.approx(2.0, abs=1e-9)
    assert fit.inliers == len(on)


def _candidate(height: float) -> FloorCandidate:
    fit = PlaneFit(Plane(np.array([0.0, -1.0, 0.0]), 2.0), 5000, 20000, 5.0, 0.01, 0.1, 1.0)
    return FloorCandidate(fit, 0.5, height)


def test_consensus_takes_the_floor_most_cameras_see_and_rejects_the_odd_one():
    config = FloorChoiceConfig()
    choice = choose_floor(
        {
            "a": [_candidate(0.01), _candidate(0.76)],  # floor and table
            "b": [_candidate(-0.02)],
            "c": [_candidate(0.75)],  # sees only the table
            "d": [],
        },
        config,
    )
    assert choice.floors["a"].height_m == 0.01 and choice.floors["b"].height_m == -0.02
    assert choice.inconsistent == {"c": pytest.approx(0.75 - choice.height_m)}
    assert choice.no_floor == ["d"]
    # One camera alone: the lowest of its horizontal planes; a tie between floor and table: the lower.
    assert choose_floor({"a": [_candidate(0.02), _candidate(0.8)]}, config).floors["a"].height_m == 0.02
    tie = choose_floor({"a": [_candidate(0.0), _candidate(0.7)], "b": [_candidate(0.01), _candidate(0.72)]}, config)
    assert tie.height_m == pytest.approx(0.005)
    assert choose_floor({"a": [], "b": []}, config).floors == {}
    # Every camera sees the table, one sees nothing else: the floor still wins (it is lower).
    table = choose_floor({"a": [_candidate(0.0), _candidate(0.75)], "b": [_candidate(0.76)]}, config)
    assert table.floors["a"].height_m == 0.0 and set(table.inconsistent) == {"b"}
    # A spurious plane below the floor in one camera of three does not become the floor.
    low = choose_floor(
        {"a": [_candidate(-0.4), _candidate(0.0)], "b": [_candidate(0.01)], "c": [_candidate(0.02)]}, config
    )
    assert low.floors["a"].height_m == 0.0 and low.inconsistent == {}


@pytest.mark.parametrize("scene_name", ["furnished", "bare", "corridor"])
def test_worst_case_aruco_errors_are_still_levelled(scene_name):
    """From 3° / 10 cm initial errors (the ArUco worst case) every camera finds the rig's floor."""
    from pathlib import Path

    import rigcal
    from rigcal.evaluate import camera_errors
    from rigcal.rig import Dataset
    from rigcal.synth import SynthConfig, generate

    scene = generate(SynthConfig(scene=scene_name, seed=1, width=640, height=360, frames=2, init_rotation_deg=3, init_translation_m=0.1))
    result = rigcal.refine(Dataset(scene.initial, scene.observations, Path("synthetic")), stage="ground")
    assert result.reports[0].failed == []
    errors = camera_errors(result.rig, scene.truth)
    assert max(e.gravity_deg for e in errors.values()) < 0.15
    assert max(e.height_mm for e in errors.values()) < 5


def test_refit_uncertainty_matches_the_spread_over_noise_draws():
    """The refit's 1-σ normal and offset figures are what repeated noisy views of the same floor scatter by."""
    plane = Plane(np.array([0.0, -0.8, -0.6]), 2.0)
    basis = np.linalg.svd(plane.normal[None])[2][1:]
    rng = np.random.default_rng(7)
    on = -plane.offset * plane.normal + rng.uniform(-2, 2, (4000, 2)) @ basis
    on = on[on[:, 2] > 0.5]
    sigma = 0.003 * on[:, 2] ** 2  # stereo-like: along the ray, growing with z²
    normals = np.tile(plane.normal, (len(on), 1))
    tilts, offsets, reported = [], [], []
    for _ in range(60):
        z = on[:, 2] + rng.normal(0.0, sigma)
        points = on * (z / on[:, 2])[:, None]  # the noise moves each point along its ray
        fit = refit_plane(plane, PlanePoints(points, sigma, normals), PlaneSearchConfig())
        tilts.append([fit.plane.normal @ b for b in basis])
        offsets.append(fit.plane.offset)
        reported.append((fit.normal_sigma_deg, fit.offset_sigma_mm))
    normal_spread = np.degrees(np.max(np.std(np.array(tilts), axis=0)))
    offset_spread = 1000.0 * np.std(offsets)
    normal_sigma, offset_sigma = np.median(np.array(reported), axis=0)
    assert 0.75 < normal_sigma / normal_spread < 1.35
    assert 0.75 < offset_sigma / offset_spread < 1.35


def test_a_hole_one_pixel_deep_makes_no_flying_pixels_around_it():
    """A single-pixel hole beside a good pixel is no depth jump: taken as depth 0, every pixel around a hole was a
    flying pixel, and 10 % of scattered holes cost a 640×360 camera its floor (0.46° / 57 mm), 30 % every camera's.
    A hole's border stays unsure ground where the hole is deeper (occlusions, grazing incidence)."""
    from rigcal.unproject import flying_pixel_mask

    v, u = np.mgrid[0:90, 0:160]
    depth = (2.0 + 0.002 * u + 0.004 * v).astype(np.float32)  # a smooth slope: no jump anywhere
    holes = (v % 2 == 1) & (u % 2 == 1) & (v < 89) & (u < 159) & (np.random.default_rng(0).random(depth.shape) < 0.8)  # none touching
    for hole in (np.nan, 0.0, np.inf, -np.inf):
        holed = np.where(holes, np.float32(hole), depth)
        assert not flying_pixel_mask(holed, 0.03).any()
    edges = depth.copy()
    edges[:, 0] = np.nan  # a stereo camera's invalid first column: the hole runs on outside the image, as far as is known
    edges[5, -1] = np.nan
    mask = flying_pixel_mask(edges, 0.03)
    # (np.roll made the far edge a neighbour: column 1 was dropped only where column W-1 was a hole too)
    assert mask[:, 1].all() and mask[5, -2] and mask.sum() == len(depth) + 1
    blob = depth.copy()
    blob[40:44, 60:64] = np.nan  # four pixels deep
    mask = flying_pixel_mask(blob, 0.03)
    assert mask[39, 60:64].all() and mask[44, 60:64].all() and mask[40:44, 59].all() and mask.sum() == 16
    step = depth.copy()
    step[:, 80:] += 1.0  # a real jump between two valid pixels still is one
    assert flying_pixel_mask(np.where(holes, np.nan, step), 0.03)[:, 79:81].any()


def test_a_camera_with_scattered_holes_is_levelled_on_one_sided_normals():
    """30 % random single-pixel holes (stereo depth thresholded on its confidence) left 96 % of the points without
    both grid neighbours, so without a normal, and no camera a floor (exit 3). Past three quarters, a camera's
    normals are taken one-sided, and it is levelled about as well as without the holes; a camera without such holes
    keeps central normals."""
    import dataclasses

    s = scene()
    rng = np.random.default_rng(0)
    holed = {n: dataclasses.replace(o, depth=np.where(rng.random(o.depth.shape) < 0.3, np.nan, o.depth).astype(np.float32))
             for n, o in s.observations.items()}
    holed["cam2"] = s.observations["cam2"]  # one camera without holes
    ctx, report = run(s.initial, holed)
    assert report.failed == [] and len(report.cameras) == len(s.initial.names)
    assert {n: c["normals"] for n, c in report.cameras.items()} == {"cam0": "one-sided", "cam1": "one-sided", "cam2": "central", "cam3": "one-sided"}
    clean, clean_report = run(s.initial, s.observations)
    assert {c["normals"] for c in clean_report.cameras.values()} == {"central"}
    for name in s.initial.names:
        holed_tilt = poses.tilt_deg(ctx.rig.world_from_camera[name], s.truth.world_from_camera[name])
        clean_tilt = poses.tilt_deg(clean.rig.world_from_camera[name], s.truth.world_from_camera[name])
        assert holed_tilt < clean_tilt + 0.05, (name, holed_tilt, clean_tilt)


def test_one_sided_normals_are_the_central_ones_where_both_neighbours_are_there():
    """On a tilted plane with a few holes: one-sided normals equal the central ones wherever both exist, and are
    the plane's normal where only one-sided ones exist."""
    intr = Intrinsics(100.0, 100.0, 39.5, 29.5, 80, 60)
    v, u = np.mgrid[0:60, 0:80]
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u, float)], axis=-1).reshape(-1, 3)
    normal = np.array([0.2, -0.9, -0.3]) / np.linalg.norm([0.2, -0.9, -0.3])
    points = rays * (2.0 / -(rays @ normal))[:, None]  # the plane normal·p = -2, the camera on its normal's side
    keep = np.random.default_rng(1).random(len(points)) > 0.2
    central = grid_normals(points[keep], intr, 1, 2)
    sided = grid_normals(points[keep], intr, 1, 2, one_sided=True)
    both = ~np.isnan(central[:, 0])
    assert both.mean() < 0.6 and (~np.isnan(sided[:, 0])).mean() > 0.85  # measured 0.35 and 0.90
    np.testing.assert_allclose(sided[both], central[both], atol=1e-6)
    only = ~both & ~np.isnan(sided[:, 0])
    np.testing.assert_allclose(np.abs(sided[only] @ normal), 1.0, atol=1e-4)
