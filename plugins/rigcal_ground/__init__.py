"""The ``ground`` stage: level every camera on the floor (pitch, roll, height; no turn about the vertical, XZ untouched).

Registered as ``ground = "rigcal_ground:GroundStage"`` in the ``rigcal.stages``
entry-point group. For later stages it leaves in ``ctx.cache``:

- ``"camera_points"``: ``{name: CameraPoints}`` (camera frame), made with the
  settings in ``"camera_points_config"`` (``UnprojectConfig.model_dump()``);
- ``"floor"``: ``{name: Plane}`` for each levelled camera, the floor in the
  camera frame as ``normal·p + offset = 0``, ``normal`` a unit vector pointing
  up (toward the camera), ``offset`` the camera's height above the floor.
"""

from .config import FloorChoiceConfig, GroundConfig, PlaneSearchConfig
from .plane import Plane, PlaneFit
from .stage import GroundStage

__all__ = ["GroundStage", "GroundConfig", "PlaneSearchConfig", "FloorChoiceConfig", "Plane", "PlaneFit"]
