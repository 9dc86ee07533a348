"""Calibration stages and their registry.

A stage is a class registered under the ``rigcal.stages`` entry-point group
(the built-in ``ground`` and ``icp`` stages in ``plugins/`` are registered the
same way a third party's would be)::

    [project.entry-points."rigcal.stages"]
    mystage = "my_package:MyStage"

A stage declares its ``name``, the stages it ``requires`` (run before it) and
a pydantic ``Config`` with its parameters and defaults. ``run(ctx, config)``
reads the observations and the current rig from the :class:`StageContext`,
moves cameras with :meth:`StageContext.set_pose`, and returns a
:class:`StageReport`. Stages never open files.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np
from pydantic import BaseModel

from .rig import Dataset, Rig

ENTRY_POINT_GROUP = "rigcal.stages"


@dataclass
class Warning_:
    """A warning a person must read: plain words, naming the cameras concerned."""

    stage: str
    message: str
    cameras: tuple[str, ...] = ()

    def to_json(self) -> dict:
        return {"stage": self.stage, "message": self.message, "cameras": list(self.cameras)}


@dataclass
class StageReport:
    """What a stage did: a summary, per-camera figures, pose-graph edges, warnings.

    ``failed`` lists the cameras the stage could not calibrate; they were
    left exactly as the stage found them.
    """

    name: str
    summary: dict[str, Any] = field(default_factory=dict)
    cameras: dict[str, dict[str, Any]] = field(default_factory=dict)
    edges: list[dict[str, Any]] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    config: dict[str, Any] = field(default_factory=dict)
    seconds: float = 0.0


class StageContext:
    """What a stage works on: the observations, the current rig, a shared cache.

    ``cache`` lets stages share derived data (for example camera-frame point
    clouds) so that no stage recomputes what another already has.

    ``initial`` is the initial calibration when the run starts elsewhere
    (``refine(start_from=...)``, read from ``start_source``), None when it starts there. A stage that
    measures part of a pose outright (the ground stage: pitch, roll, height)
    corrects it in ``initial`` too; what is left of it is what priors on the
    rest hold the cameras to (the ICP stage's pose graph: yaw and horizontal
    position).
    """

    def __init__(self, dataset: Dataset, rig: Rig | None = None, progress: Callable[[str], None] | None = None,
                 initial: Rig | None = None, start_source: str | Path | None = None):
        self.dataset = dataset
        self.rig = rig or dataset.rig
        self.initial = initial
        self.start_source = start_source
        self.cache: dict[str, Any] = {}
        self.warnings: list[Warning_] = []
        self.uncertainty: dict[str, dict[str, list[float]]] = {}
        self.flags: dict[str, list[str]] = {name: [] for name in self.rig.names}
        self._progress = progress or (lambda message: None)

    @property
    def observations(self):
        return self.dataset.observations

    def set_pose(self, name: str, world_from_camera: np.ndarray) -> None:
        self.rig = self.rig.with_poses({name: world_from_camera})

    def correct_initial(self, name: str, correct: Callable[[np.ndarray], np.ndarray]) -> None:
        """Apply to a camera's initial pose what a stage did to its current one (nothing when they are the same)."""
        if self.initial is not None:
            self.initial = self.initial.with_poses({name: correct(self.initial.world_from_camera[name])})

    def warn(self, stage: str, message: str, *cameras: str) -> None:
        self.warnings.append(Warning_(stage, message, tuple(cameras)))

    def flag(self, name: str, flag: str) -> None:
        if flag not in self.flags.setdefault(name, []):
            self.flags[name].append(flag)

    def progress(self, message: str) -> None:
        self._progress(message)


@runtime_checkable
class Stage(Protocol):
    name: ClassVar[str]
    requires: ClassVar[tuple[str, ...]]
    Config: ClassVar[type[BaseModel]]
    summary: ClassVar[str]

    def run(self, ctx: StageContext, config: BaseModel) -> StageReport: ...


def available_stages() -> dict[str, type]:
    """Every stage installed in this environment that loads, by name.

    A plugin that fails to import is left out (see :func:`broken_stages`)
    rather than taking every other stage down with it.
    """
    stages: dict[str, type] = {}
    source: dict[str, str] = {}
    # rigcal's own stages first, so that a third party's stage of the same name is the one refused.
    for ep in sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.value.split(":")[0].split(".")[0] not in BUILT_IN):
        try:
            cls = ep.load()
        except Exception as exc:  # a third party's import error must not break rigcal
            _BROKEN[ep.name] = f"{ep.value}: {exc.__class__.__name__}: {exc}"
            continue
        lacking = stage_defects(cls)
        name = getattr(cls, "name", ep.name)
        if lacking:
            _BROKEN[ep.name] = f"{ep.value}: not a rigcal stage ({lacking})"
        elif name in stages:
            _BROKEN[ep.name] = f"{ep.value}: its name '{name}' is taken by {source[name]}"
        else:
            stages[name], source[name] = cls, ep.value
    return stages


BUILT_IN = ("rigcal_ground", "rigcal_icp")  # the packages of rigcal's own stages


def stage_defects(cls) -> str:
    """What a class lacks of the :class:`Stage` interface ('' if nothing)."""
    missing = [a for a in ("name", "requires", "summary", "Config") if not hasattr(cls, a)]
    if not callable(getattr(cls, "run", None)):
        missing.append("run")
    if missing:
        return "no " + ", ".join(missing)
    if not isinstance(cls.name, str) or not isinstance(cls.summary, str):
        return "name and summary must be strings"
    if isinstance(cls.requires, str) or not all(isinstance(r, str) for r in cls.requires):
        return "requires must be a tuple of stage names"
    if not (isinstance(cls.Config, type) and issubclass(cls.Config, BaseModel)):
        return "Config must be a pydantic model"
    return ""


_BROKEN: dict[str, str] = {}


def broken_stages() -> dict[str, str]:
    """Entry points of the ``rigcal.stages`` group that could not be loaded, with why."""
    available_stages()
    return dict(_BROKEN)


def stage_chain(target: str, stages: dict[str, type] | None = None) -> list[str]:
    """The stages to run to reach ``target``: its requirements first, each once."""
    stages = available_stages() if stages is None else stages
    if target not in stages:
        raise KeyError(f"unknown stage '{target}' (available: {', '.join(sorted(stages)) or 'none'})")
    order: list[str] = []
    visiting: set[str] = set()

    def visit(name: str) -> None:
        if name in order:
            return
        if name in visiting:
            raise ValueError(f"stage requirements form a cycle through '{name}'")
        if name not in stages:
            raise KeyError(f"stage '{name}' is required but not installed")
        visiting.add(name)
        for dep in getattr(stages[name], "requires", ()):
            visit(dep)
        visiting.discard(name)
        order.append(name)

    visit(target)
    return order
