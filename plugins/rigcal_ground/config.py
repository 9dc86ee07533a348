"""Parameters of the ground stage, one small model per concern, each default written once."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, field_validator

from rigcal.unproject import UnprojectConfig


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)  # a misspelt key is an error, not silently ignored; nor is "1" taken for 1, nor Infinity for a number


GROUND_STRIDE = 2  # every 2nd pixel: HD720 gives ~200k points a camera, plenty for a plane and for ICP


class PlaneSearchConfig(_Strict):
    """Finding the planes a camera sees: sequential RANSAC, then a weighted refit of each."""

    fit_points: int = Field(
        100_000, ge=1000, description="random subset of a camera's points that planes are searched and refitted on"
    )
    ransac_points: int = Field(5_000, ge=100, description="random points each RANSAC round samples from")
    ransac_distance_m: float = Field(0.03, gt=0, description="RANSAC inlier distance to the plane")
    ransac_iterations: int = Field(500, ge=10, description="RANSAC hypotheses per plane")
    max_planes: int = Field(6, ge=1, description="planes extracted per camera, largest first")
    min_fraction: float = Field(
        0.02,
        ge=0,
        le=1,
        description="a plane holds at least this fraction of the fitted points (the search stops at a smaller one)",
    )
    min_points: int = Field(1000, ge=3, description="a plane holds at least this many fitted points (ditto)")
    normal_step: int = Field(
        3, ge=1, description="local normals are taken from the neighbours this many grid cells away along u and v"
    )
    one_sided_above: float = Field(
        0.75,
        ge=0,
        le=1,
        description="where scattered depth holes leave more than this share of a camera's points without both "
        "neighbours (so without a central-difference normal), its normals are taken one-sided: the difference to the "
        "one neighbour there (640×360 with 30 % random holes: 96 % without, and no floor; one-sided 0.111° / 23.7 mm "
        "against 0.101° / 21.2 mm without holes). Not always: one-sided everywhere moved the corridor 0.185° -> 0.208°. "
        "The bench's scenes leave 3-35 % without, real NYU frames 30 %",
    )
    search_up_deg: float = Field(
        45.0,
        gt=0,
        le=90,
        description="planes are searched among points whose local normal is within this angle of the initial up",
    )
    max_normal_deg: float = Field(
        40.0,
        gt=0,
        le=90,
        description="a point joins a plane only if its local normal is within this angle of the plane's",
    )
    refit_iterations: int = Field(20, ge=1, description="iteratively reweighted least-squares rounds per plane")
    gate_sigmas: float = Field(
        5.0, gt=0, description="points within this many noise σ (or the RANSAC distance) of a plane are fitted to it"
    )
    tukey_c: float = Field(
        4.685, gt=0, description="Tukey biweight cutoff, in robust residual scales (weights are Tukey · 1/σ²)"
    )


class FloorChoiceConfig(_Strict):
    """Which of a camera's (large) planes is the floor, and whether the cameras agree on it."""

    max_tilt_deg: float = Field(
        10.0, gt=0, lt=45, description="a floor's normal is within this angle of +Y in the initial world frame"
    )
    merge_distance_m: float = Field(
        0.05, gt=0, description="horizontal planes of one camera closer than this in height are the same surface"
    )
    height_tolerance_m: float = Field(
        0.25,
        gt=0,
        description="a camera's floor must lie within this height of the rig's consensus floor (initial world frame); "
        "covers initial height errors of up to ~15 cm (ArUco at its worst) and stays below seats and table tops",
    )
    min_support: float = Field(
        0.5,
        ge=0,
        le=1,
        description="the rig's floor is the lowest camera floor that at least this fraction of the cameras "
        "see a plane at",
    )


class GroundConfig(_Strict):
    """Ground stage: level every camera on the floor (pitch, roll, height); no turn about the vertical, XZ untouched."""

    unproject: UnprojectConfig = Field(
        default_factory=lambda: UnprojectConfig(stride=GROUND_STRIDE),
        description=f"depth → points (stride {GROUND_STRIDE} unless given); shared with later stages through the cache",
    )
    planes: PlaneSearchConfig = Field(default_factory=PlaneSearchConfig, description="plane search per camera")
    floor: FloorChoiceConfig = Field(default_factory=FloorChoiceConfig, description="floor choice and consensus")
    seed: int = Field(0, description="seed of the point subsets and of the RANSAC hypotheses (the same input gives the same result)")

    @field_validator("unproject", mode="before")
    @classmethod
    def _ground_stride(cls, value):
        """An ``unproject`` section given without a stride keeps the ground stage's, not UnprojectConfig's 1
        (which gave a different result in twice the time)."""
        if isinstance(value, dict) and "stride" not in value:
            return {**value, "stride": GROUND_STRIDE}
        return value
