"""The ``icp`` stage: near-floor ICP between overlapping cameras and one pose graph.

Registered as ``icp = "rigcal_icp:IcpStage"`` in the ``rigcal.stages``
entry-point group; requires the ``ground`` stage (floor at y = 0, +Y up).
Reuses ``ctx.cache["camera_points"]`` when the ground stage left it, and
unprojects the depth itself otherwise.
"""

from .config import BandConfig, CoarseConfig, EdgeConfig, FineConfig, GraphConfig, IcpConfig, OverlapConfig
from .stage import IcpStage

__all__ = [
    "IcpStage",
    "IcpConfig",
    "BandConfig",
    "OverlapConfig",
    "CoarseConfig",
    "FineConfig",
    "EdgeConfig",
    "GraphConfig",
]
