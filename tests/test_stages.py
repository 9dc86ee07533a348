"""The stage registry: entry points, requirement chains, a third-party stage run by refine()."""

import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import rigcal
from rigcal import poses
from rigcal.errors import InputError
from rigcal.rig import Dataset
from rigcal.stages import available_stages, broken_stages, stage_chain


class _S:
    def __init__(self, name, requires=()):
        self.name, self.requires = name, requires


def test_chain_runs_requirements_first_once():
    stages = {"a": _S("a"), "b": _S("b", ("a",)), "c": _S("c", ("a", "b"))}
    assert stage_chain("c", stages) == ["a", "b", "c"]
    assert stage_chain("a", stages) == ["a"]
    with pytest.raises(KeyError, match="unknown stage"):
        stage_chain("zzz", stages)
    with pytest.raises(ValueError, match="cycle"):
        stage_chain("x", {"x": _S("x", ("y",)), "y": _S("y", ("x",))})


def test_builtin_stages_are_entry_points():
    stages = available_stages()
    assert {"ground", "icp"} <= set(stages)
    assert stage_chain("icp", stages) == ["ground", "icp"]
    assert stages["ground"].__module__.startswith("rigcal_ground")


@pytest.fixture
def third_party(tmp_path, monkeypatch):
    """Install a stage the way a user's package would: a distribution with an entry point."""
    pkg = tmp_path / "site"
    (pkg / "shift_stage").mkdir(parents=True)
    (pkg / "shift_stage" / "__init__.py").write_text(textwrap.dedent('''
        import numpy as np
        from pydantic import BaseModel
        from rigcal.stages import StageReport

        class ShiftStage:
            name = "shift"
            requires = ()
            summary = "moves every non-reference camera up by dy"

            class Config(BaseModel):
                dy: float = 0.5

            def run(self, ctx, config):
                for name in ctx.rig.names:
                    if name != ctx.rig.reference:
                        pose = ctx.rig.world_from_camera[name].copy()
                        pose[1, 3] += config.dy
                        ctx.set_pose(name, pose)
                ctx.warn("shift", "moved everything", "cam1")
                return StageReport("shift", summary={"dy": config.dy})

        class Broken:
            pass
        raise_me = None

        class NotGround(ShiftStage):
            name = "ground"  # taken by rigcal's own

        class CycleA(ShiftStage):
            name, requires = "cycle_a", ("cycle_b",)

        class CycleB(ShiftStage):
            name, requires = "cycle_b", ("cycle_a",)
    '''))
    dist = pkg / "shift_stage-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: shift-stage\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(
        "[rigcal.stages]\nshift = shift_stage:ShiftStage\nbroken = shift_stage_missing:Nothing\nhollow = shift_stage:Broken\n"
        "aground = shift_stage:NotGround\ncycle_a = shift_stage:CycleA\ncycle_b = shift_stage:CycleB\n"
    )
    monkeypatch.syspath_prepend(str(pkg))
    yield
    sys.modules.pop("shift_stage", None)


def test_third_party_stage_runs_through_refine(third_party, make_rig):
    rig, observations, _ = make_rig(3)
    assert "shift" in available_stages()
    assert "broken" in broken_stages()  # a broken plugin is reported, not fatal
    result = rigcal.refine(Dataset(rig, observations, Path("mem")), stage="shift", config={"shift": {"dy": 0.25}})
    assert result.stages == ["shift"]
    np.testing.assert_allclose(result.rig.world_from_camera["cam0"], rig.world_from_camera["cam0"])
    assert result.rig.world_from_camera["cam1"][1, 3] == pytest.approx(rig.world_from_camera["cam1"][1, 3] + 0.25)
    assert result.reports[0].config == {"dy": 0.25}
    assert [w.cameras for w in result.warnings if w.stage == "shift"] == [("cam1",)]  # (random poses: "input" may warn too)


def test_bad_stage_config_names_the_field(third_party, make_rig, tmp_path):
    rig, observations, _ = make_rig(2)
    with pytest.raises(InputError, match=r"shift\.dy"):
        rigcal.refine(Dataset(rig, observations, Path("mem")), stage="shift", config={"shift": {"dy": "up"}})
    with pytest.raises(InputError, match="unknown stage"):
        rigcal.refine(Dataset(rig, observations, Path("mem")), stage="shift", config={"nosuch": {}})
    # A section of a stage the run stops before is checked too (a misspelt icp key under --stage ground).
    with pytest.raises(InputError, match=r"icp\.bogus"):
        rigcal.refine(Dataset(rig, observations, Path("mem")), stage="shift", config={"icp": {"bogus": 1}})
    # A value of the wrong JSON type is not coerced: true is no band height, "no" no switch, "1" no count.
    for section, field in (({"band": {"band_height": True}}, "band_height"), ({"coarse": {"enabled": "no"}}, "enabled"),
                           ({"rounds": "1"}, "rounds"), ({"band": {"voxel_size": 1e-9}}, "voxel_size")):  # (a traceback)
        with pytest.raises(InputError, match=field):
            rigcal.refine(Dataset(rig, observations, Path("mem")), stage="shift", config={"icp": section})
    with pytest.raises(InputError, match=r"ground\.seed"):
        rigcal.refine(Dataset(rig, observations, Path("mem")), stage="shift", config={"ground": {"seed": "7"}})


def test_init_file_overrides_poses_and_names_unknown_cameras(third_party, make_rig, tmp_path):
    import json

    rig, observations, _ = make_rig(2)
    pose = poses.se3_exp([0, 0.3, 0, 1, 2, 3])
    init = tmp_path / "init.json"
    init.write_text(json.dumps({"format": "rigcal.calibration", "version": 1, "sensors": {"cam1": {"world_from_sensor": pose.tolist()}}}))
    result = rigcal.refine(Dataset(rig, observations, Path("mem")), stage="shift", init=init, config={"shift": {"dy": 0.0}})
    np.testing.assert_allclose(result.initial_rig.world_from_camera["cam1"], pose, atol=1e-12)
    # cam0 keeps the input's own pose: said, since the two sources must share a world frame.
    assert any("init.json has no pose for camera(s) cam0" in w.message and w.cameras == ("cam0",) for w in result.warnings)
    init.write_text(json.dumps({"format": "rigcal.calibration", "version": 1, "sensors": {"zed9": {"world_from_sensor": pose.tolist()}}}))
    with pytest.raises(InputError, match="zed9"):
        rigcal.refine(Dataset(rig, observations, Path("mem")), stage="shift", init=init)


def test_a_run_from_an_earlier_calibration_keeps_its_reference(third_party, make_rig, tmp_path):
    """--init from a run made with --reference cam2 switched back to the first camera (and rig_config.json's
    ref_sensor with it); a file that names no reference, or one the input lacks, leaves the default."""
    import json

    rig, observations, _ = make_rig(3)
    sensors = {n: {"world_from_sensor": p.tolist()} for n, p in rig.world_from_camera.items()}
    init = tmp_path / "init.json"
    for stated, expected in (({"reference": "cam2"}, "cam2"), ({}, "cam0"), ({"reference": "cam1"}, "cam1")):
        init.write_text(json.dumps({"format": "rigcal.calibration", "version": 1, **stated, "sensors": sensors}))
        result = rigcal.refine(Dataset(rig, observations, Path("mem")), stage="shift", init=init, config={"shift": {"dy": 0.0}})
        assert result.rig.reference == expected
    result = rigcal.refine(Dataset(rig, observations, Path("mem")), stage="shift", init=init, reference="cam0", config={"shift": {"dy": 0.0}})
    assert result.rig.reference == "cam0"  # --reference wins
    # A calibration of a larger rig whose reference this recording does not have.
    init.write_text(json.dumps({"format": "rigcal.calibration", "version": 1, "reference": "zed9",
                                "sensors": {**sensors, "zed9": sensors["cam1"]}}))
    result = rigcal.refine(Dataset(rig, observations, Path("mem")), stage="shift", init=init, config={"shift": {"dy": 0.0}})
    assert result.rig.reference == "cam0"


def test_a_class_that_is_not_a_stage_is_reported_not_fatal(third_party, make_rig):
    """A plugin lacking the interface, or taking a built-in stage's name, is listed as broken; the rest still work."""
    stages, broken = available_stages(), broken_stages()
    assert "no name, requires, summary, Config, run" in broken["hollow"]
    assert "'ground' is taken by rigcal_ground:GroundStage" in broken["aground"]
    assert stages["ground"].__module__.startswith("rigcal_ground") and "shift" in stages


def test_stages_requiring_each_other_are_one_line_error(third_party, make_rig):
    rig, observations, _ = make_rig(2)
    with pytest.raises(InputError, match="cycle"):
        rigcal.refine(Dataset(rig, observations, Path("mem")), stage="cycle_a")


@pytest.mark.parametrize("spoil, field", [
    (lambda rig, obs: obs["cam1"].__setattr__("depth", obs["cam1"].depth.T.copy()), "depth"),
    (lambda rig, obs: obs.pop("cam1"), "observations"),
    (lambda rig, obs: rig.world_from_camera.pop("cam1"), "world_from_camera"),
    (lambda rig, obs: rig.world_from_camera.__setitem__("cam1", rig.world_from_camera["cam1"].tolist()), "world_from_camera"),
    (lambda rig, obs: rig.world_from_camera["cam1"].__setitem__((0, 3), np.nan), "world_from_camera"),
])
def test_a_dataset_built_in_memory_is_checked_like_a_file(make_rig, spoil, field):
    """A user's Dataset with one bad field: one InputError naming the camera and the field (it crashed deep inside,
    or ran and wrote NaN into rig_config.json)."""
    rig, observations, _ = make_rig(3)
    spoil(rig, observations)
    with pytest.raises(InputError, match=rf"camera 'cam1'.*{field}"):
        rigcal.refine(Dataset(rig, observations, Path("mem")), stage="ground")


def test_a_flow_can_pass_its_own_stage_and_config_objects(make_rig):
    """Inside an existing flow: a stage class that is not installed, and a stage's own Config object."""
    from pydantic import BaseModel

    from rigcal.stages import StageReport

    class Lift:
        name, requires, summary = "lift", (), "raises every camera by dy"

        class Config(BaseModel):
            dy: float = 0.1

        def run(self, ctx, config):
            for n in ctx.rig.names:
                pose = ctx.rig.world_from_camera[n].copy()
                pose[1, 3] += config.dy
                ctx.set_pose(n, pose)
            return StageReport("lift")

    rig, observations, _ = make_rig(2)
    result = rigcal.refine(Dataset(rig, observations, Path("mem")), stage="lift", stages={"lift": Lift}, config={"lift": Lift.Config(dy=0.5)})
    assert result.stages == ["lift"] and result.reports[0].config == {"dy": 0.5}
    assert result.rig.world_from_camera["cam1"][1, 3] == pytest.approx(rig.world_from_camera["cam1"][1, 3] + 0.5)
    with pytest.raises(InputError, match="'ground' is an installed stage"):
        rigcal.refine(Dataset(rig, observations, Path("mem")), stage="lift", stages={"ground": Lift})
    with pytest.raises(InputError, match="no name"):
        rigcal.refine(Dataset(rig, observations, Path("mem")), stage="lift", stages={"lift": object})


def test_a_config_object_with_aliases_reaches_its_stage(make_rig):
    from pydantic import BaseModel, ConfigDict, Field

    from rigcal.stages import StageReport

    class Probe:
        name, requires, summary = "probe", (), "records its config"

        class Config(BaseModel):
            model_config = ConfigDict(extra="forbid")
            threshold_m: float = Field(0.1, alias="threshold")

        def run(self, ctx, config):
            return StageReport("probe", summary={"threshold_m": config.threshold_m})

    rig, observations, _ = make_rig(2)
    result = rigcal.refine(Dataset(rig, observations, Path("mem")), stage="probe", stages={"probe": Probe},
                           config={"probe": Probe.Config(threshold=0.5)})
    assert result.reports[0].summary == {"threshold_m": 0.5}
