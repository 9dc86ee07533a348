"""Does a calibration still hold for this data?

The data is calibrated again, starting at the calibration under test, and
every camera's correction is the verdict: a camera that still fits the
floor and its neighbours is not moved (beyond the noise of the data), a
camera that was knocked is moved back by about the knock. Per camera the
result carries the floor tilt and height in the calibrated world (from the
ground stage) and the motion the ICP stage wanted; per pair the alignment
residual.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, Field

from .errors import InputError
from .io.atomic import write_text
from .io.calibration import Calibration
from .pipeline import refine
from .rig import Dataset


class Tolerances(BaseModel):
    """How far a camera may be from where the data puts it and still "hold".

    The absolute limits allow for what the data itself cannot pin down (a
    stereo camera's static depth bias moves a re-calibration by up to about
    0.2° / 15 mm on the synthetic suite); the change limits apply to a replay,
    where each window is compared with the first one and that bias cancels.
    """

    rotation_deg: float = Field(0.5, description="largest correction of a camera's orientation")
    translation_mm: float = Field(25.0, description="largest correction of a camera's position")
    tilt_deg: float = Field(0.3, description="largest tilt of a camera's floor in the calibrated world")
    height_mm: float = Field(10.0, description="largest height of a camera's floor above or below y = 0")
    change_rotation_deg: float = Field(0.3, description="replay: largest change of the correction since the first window")
    change_translation_mm: float = Field(12.0, description="replay: largest change of the correction since the first window")
    change_median_factor: float = Field(
        2.0,
        ge=0,
        description="replay: a change may also reach this many times the median change of the other cameras on that "
        "axis (what the data barely sees wanders between windows for every camera alike)",
    )
    change_sigma_share: float = Field(
        0.33,
        ge=0,
        description="replay: a change may also reach this share of the camera's reported σ on that axis (the random part "
        "of the σ, which does not cancel between windows as the static bias does)",
    )
    resolution: float = Field(
        2.0,
        gt=0,
        description="a snapshot: a camera whose 3σ (the smallest correction called a move) exceeds this many times the "
        "tolerance is not checked but 'unchecked': the data cannot tell a move of the tolerance's size from its own noise",
    )
    change_resolution: float = Field(
        2.0,
        gt=0,
        description="a replay window: a camera whose rotation σ exceeds this many times the rotation tolerance is "
        "'unchecked' there (σ, not 3σ: its static bias cancels between windows, but beyond this the windows wander "
        "more than a knock moves it)",
    )


@dataclass
class Validation:
    cameras: dict[str, dict[str, Any]]
    pairs: list[dict[str, Any]]
    moved: list[str]
    warnings: list[str] = field(default_factory=list)
    refined: dict[str, np.ndarray] = field(default_factory=dict, repr=False)  # world_from_camera where the data puts it
    unchecked: list[str] = field(default_factory=list)  # cameras the data could not check (no floor, no neighbour…)
    # A replay's window: cameras judged on their floor alone (the rest of their pose too loosely pinned down there),
    # moved or not, whose pose is no measure of a change between windows.
    floor_only: list[str] = field(default_factory=list)

    @property
    def holds(self) -> bool:
        """Every camera was checked and none moved."""
        return not self.moved and not self.unchecked

    def to_json(self) -> dict:
        return validation_document(self.moved, self.unchecked, self.warnings, cameras=self.cameras, pairs=self.pairs)


def validation_document(moved, unchecked, warnings: list[str], **body) -> dict:
    """``validation.json`` (``rigcal.validation`` v1): the verdict first, then the figures.

    The verdict is ``moved`` if a camera moved, else ``unchecked`` if the data could not check
    some camera, else ``holds``.
    """
    verdict = "moved" if moved else "unchecked" if unchecked else "holds"
    return {"format": "rigcal.validation", "version": 1, "verdict": verdict, "moved": moved, "unchecked": unchecked,
            **body, "warnings": warnings}


def validate(
    dataset: Dataset, calibration: Calibration, tolerances: Tolerances | None = None, stage: str = "icp", progress=None,
    snapshot: bool = True,
) -> Validation:
    """Check ``calibration`` against ``dataset``; name the cameras that moved.

    As a ``snapshot`` (not one window of a replay, which compares its windows
    with each other), a camera the data pins down too loosely to resolve the
    tolerance (``Tolerances.resolution``) is unchecked, not "holds": on a
    320×180 scene a calibration knocked by 58 mm (σ 140 mm) held, while 3σ
    excused every correction up to 420 mm. As a replay's window, the same holds
    at a looser limit (``Tolerances.change_resolution``, see :func:`unresolved`).
    """
    tol = tolerances or Tolerances()
    calibration.poses_of(dataset.rig.names, "data")
    if calibration.reference not in dataset.rig.sensors:
        raise InputError(
            f"reference camera '{calibration.reference}' is not in the data (it has {', '.join(dataset.rig.names)})",
            file=calibration.source, field="reference",
        )
    if not dataset.observations[calibration.reference].valid.any():
        raise InputError(f"the calibration's reference camera '{calibration.reference}' has no valid depth in this data: "
                         "every pose is relative to it, so nothing can be checked", file=dataset.source, camera=calibration.reference)
    result = refine(dataset, stage=stage, init=calibration, reference=calibration.reference, progress=progress)
    ground = next((r for r in result.reports if r.name == "ground"), None)
    icp = next((r for r in result.reports if r.name == "icp"), None)
    # A camera a stage could not calibrate was left where the calibration under test put it:
    # its zero correction is no evidence that it holds.
    failed = {n for r in result.reports for n in r.failed}
    cameras, moved, unchecked, floor_only = {}, [], [], []
    for name in result.rig.names:
        rotation_deg, translation_mm = result.correction(name)
        entry: dict[str, Any] = {
            "correction_rotation_deg": round(rotation_deg, 4),
            "correction_translation_mm": round(translation_mm, 2),
            "flags": result.flags.get(name, []),
        }
        unc = result.uncertainty.get(name)
        if unc:
            entry["sigma_rotation_deg"] = round(max(unc["rotation_deg"]), 4)
            entry["sigma_translation_mm"] = round(max(unc["translation_mm"]), 2)
            entry["sigma_axes"] = [round(float(v), 4) for v in (*unc["rotation_deg"], *unc["translation_mm"])]  # rx ry rz (°) tx ty tz (mm)
        if icp:
            unobserved = (icp.cameras.get(name) or {}).get("unobserved") or []
        else:  # the floor alone (--stage ground) sees tilt and height: yaw and horizontal position go unchecked
            unobserved = list(GROUND_UNSEEN) if ground and name != calibration.reference else []
        if unobserved:
            entry["unobserved"] = list(unobserved)  # world axes no accepted edge ties to the reference: this check cannot see them
        floor = (ground.cameras.get(name) or {}).get("correction") if ground else None
        if floor:
            entry["floor_tilt_deg"] = round(float(floor["tilt_deg"]), 4)
            entry["floor_height_mm"] = round(float(floor["height_mm"]), 2)
        coarse = unresolved(entry, tol, snapshot) if unc and name != calibration.reference else None
        # In a replay's window a camera pinned down too loosely is unchecked whatever its correction: there the
        # windows wander more than a knock moves it (320×180, a clean recording: "rotated by 4.82°" at 3.03 σ).
        # Its floor still counts: the ground stage measures tilt and height outright, however loose the rest (a
        # camera pitched 2°, its floor tilted 2.05° at σ 0.07°, was "too loosely pinned down" by its yaw's σ 2.95°).
        floor_alone = bool(coarse) and not snapshot
        reasons = floor_reasons(entry, tol) if floor_alone else moved_reasons(entry, tol)
        entry["holds"] = not reasons
        entry["why"] = reasons
        if reasons and floor_alone:
            floor_only.append(name)
        if reasons:
            moved.append(name)
        elif name in failed or coarse:
            entry["holds"] = None
            entry["why"] = [coarse or f"could not be checked ({', '.join(result.flags.get(name, [])) or 'no usable data'})"]
            unchecked.append(name)
        elif snapshot and unc and (within := checked_to(entry, tol)):
            entry["holds_within"] = {"rotation_deg": round(within[0], 2), "translation_mm": round(within[1])}
            entry["why"] = [f"holds to within {within[0]:.2f}° / {within[1]:.0f} mm, the data's 3σ (the tolerance is "
                            f"{tol.rotation_deg:g}° / {tol.translation_mm:g} mm): a move up to that would not show"]
        cameras[name] = entry
    if snapshot:  # (a replay judges what no window had by itself)
        for name in absent_cameras(calibration, dataset.rig.names):
            cameras[name] = {"holds": None, "why": ["no frames of it in the data"], "flags": []}
            unchecked.append(name)
    pairs = [
        {k: e.get(k) for k in ("source", "target", "accepted", "reason", "rmse_mm", "fitness", "overlap") if k in e}
        for e in (icp.edges if icp else [])
    ]
    warnings = intrinsics_mismatch(calibration, dataset) + [w.message for w in result.warnings]
    if snapshot:  # (a replay says it of the whole recording)
        warnings += reference_warning(calibration.reference, [n for n in cameras if n != calibration.reference],
                                      {n: cameras[n]["why"] for n in moved}, snapshot=True)
    return Validation(cameras, pairs, moved, warnings, dict(result.rig.world_from_camera), unchecked, floor_only)


def reference_warning(reference: str, others: list[str], moved: dict[str, list[str]], snapshot: bool) -> list[str]:
    """What it means when every camera but the reference is named moved (``moved``: each one's reasons): every pose
    is relative to the reference, so a move of the reference shows as all the others moving. One snapshot cannot
    tell the two apart, nor can a replay with one camera besides the reference. Not where a camera was named for
    its floor alone: each camera is levelled on its own floor, which the reference's move does not tilt."""
    by_pose = [n for n, why in moved.items() if n == reference or not all(map(is_floor_reason, why))]
    if not others or not set(others) <= set(by_pose):
        return []
    if reference in moved:
        return [f"every camera, the reference '{reference}' too, appears to have moved: is the calibration of this rig?"]
    if len(others) == 1:
        return [f"with one camera besides the reference the data cannot tell whether '{others[0]}' or the reference "
                f"'{reference}' moved: every pose is relative to the reference"]
    return [f"every camera except the reference '{reference}' appears to have moved: more likely the reference camera itself "
            "moved" + (" (one check cannot tell; a replay of a recording through the move can)" if snapshot else "")]


def absent_cameras(calibration: Calibration, names) -> list[str]:
    """The calibration's cameras the data has no frames of: nothing checks them, so the calibration cannot be
    said to hold for them (a rig's calibration validated on a recording of part of it)."""
    have = set(names)
    return [n for n in calibration.world_from_sensor if n not in have]


INTRINSICS_MISMATCH = 0.02  # relative difference of fx, fy, cx, cy per image size that is no rounding


def intrinsics_mismatch(calibration: Calibration, dataset: Dataset) -> list[str]:
    """A warning per camera whose intrinsics differ from the calibration's, each relative to its image size (the
    same camera at another resolution matches): a calibration of another rig, or of a camera since replaced.
    Extrinsics are checked all the same; it is for the person to say which file belongs to which rig."""
    out = []
    for name, sensor in dataset.rig.sensors.items():
        entry = calibration.extra.get("sensor_entries", {}).get(name) or {}
        k, width, height = entry.get("intrinsics"), entry.get("width"), entry.get("height")
        if not isinstance(k, dict) or not all(isinstance(v, (int, float)) and v > 0 for v in (width, height)):
            continue  # the calibration does not say
        try:
            theirs = np.array([k["fx"] / width, k["fy"] / height, k["cx"] / width, k["cy"] / height], dtype=float)
        except (KeyError, TypeError):
            continue
        i = sensor.intrinsics
        ours = np.array([i.fx / i.width, i.fy / i.height, i.cx / i.width, i.cy / i.height])
        if np.any(np.abs(ours - theirs) > INTRINSICS_MISMATCH * np.maximum(np.abs(theirs), 1e-9)):
            out.append(f"camera '{name}': the data's intrinsics ({_intrinsics_text(i.fx, i.fy, i.cx, i.cy, i.width, i.height)}) "
                       f"are not the calibration's ({_intrinsics_text(k['fx'], k['fy'], k['cx'], k['cy'], width, height)}): is the "
                       "calibration of this rig, with these cameras?")
    return out


def _intrinsics_text(fx, fy, cx, cy, width, height) -> str:
    return f"fx {fx:.4g}, fy {fy:.4g}, cx {cx:.4g}, cy {cy:.4g} at {width}×{height}"


GROUND_UNSEEN = ("ry", "tx", "tz")  # world axes levelling on the floor cannot see


def moved_reasons(entry: dict, tol: Tolerances, correction: tuple[float, float] | None = None) -> list[str]:
    """Why a camera's figures (a ``validation.json`` camera entry) say it moved; ``correction`` (degrees, mm) in
    place of the entry's own."""
    rotation_deg, translation_mm = correction or (entry["correction_rotation_deg"], entry["correction_translation_mm"])
    max_rotation, max_translation = move_limits(entry, tol)
    reasons = []
    if rotation_deg > max_rotation:
        reasons.append(f"rotated by {rotation_deg:.2f}°")
    if translation_mm > max_translation:
        reasons.append(f"shifted by {translation_mm:.1f} mm")
    return reasons + floor_reasons(entry, tol)


def move_limits(entry: dict, tol: Tolerances) -> tuple[float, float]:
    """The largest correction (degrees, mm) that is no move: the tolerance, or what the data cannot pin down
    (the solved graph's 3σ), whichever is larger."""
    return (max(tol.rotation_deg, 3 * entry.get("sigma_rotation_deg", 0.0)),
            max(tol.translation_mm, 3 * entry.get("sigma_translation_mm", 0.0)))


def is_floor_reason(reason: str) -> bool:
    """Is this one of :func:`floor_reasons`' (the camera's own floor), not its pose against the others?"""
    return reason.startswith("floor ")


def floor_reasons(entry: dict, tol: Tolerances) -> list[str]:
    """Why a camera's floor, as the ground stage measured it in the calibrated world, says it moved."""
    reasons = []
    if "floor_tilt_deg" in entry and abs(entry["floor_tilt_deg"]) > tol.tilt_deg:
        reasons.append(f"floor tilted by {entry['floor_tilt_deg']:.2f}°")
    if "floor_height_mm" in entry and abs(entry["floor_height_mm"]) > tol.height_mm:
        reasons.append(f"floor off by {entry['floor_height_mm']:.1f} mm")
    return reasons


def checked_to(entry: dict, tol: Tolerances) -> tuple[float, float] | None:
    """:func:`move_limits` where the data's 3σ makes them more than the tolerance, else None."""
    within = move_limits(entry, tol)
    return within if within[0] > tol.rotation_deg or within[1] > tol.translation_mm else None


def unresolved(entry: dict, tol: Tolerances, snapshot: bool = True) -> str | None:
    """Why the data cannot check the camera to the tolerance, None if it can: as a snapshot, its 3σ beyond
    ``tol.resolution`` times it; in a replay window, its rotation σ beyond ``tol.change_resolution`` times it.

    A replay compares windows, in which the static bias cancels, so it can
    check what a snapshot cannot (HD720 corridor: σ 37-58 mm along it, a
    change between windows of 25 mm at most). Not at any σ: at 320×180 clean
    cameras changed between windows by up to 5.2 times their change limit (1.5
    times with the σ share raised to 1.5) and knocked ones (1° / 20 mm) by 0.2
    times it. The rotation σ tells the two
    resolutions apart (clean replays of the 3 scenes × 3 seeds: 1.26-3.55° at
    320×180, 0.34-0.80° at 672×378, 0.17-0.49° at HD720); the translation σ does
    not (up to 119 mm at 672×378 along a corridor, 75 mm and more at 320×180).
    """
    if not snapshot:
        if entry["sigma_rotation_deg"] > tol.change_resolution * tol.rotation_deg:
            return (f"too loosely pinned down to check between windows: σ {entry['sigma_rotation_deg']:.2f}°, beyond "
                    f"{tol.change_resolution:g} times the tolerance (the windows wander more than a knock moves it)")
        return None
    unseen = []
    if 3 * entry["sigma_rotation_deg"] > tol.resolution * tol.rotation_deg:
        unseen.append(f"{3 * entry['sigma_rotation_deg']:.2f}°")
    if 3 * entry["sigma_translation_mm"] > tol.resolution * tol.translation_mm:
        unseen.append(f"{3 * entry['sigma_translation_mm']:.0f} mm")
    return f"too loosely pinned down to check: a move up to {' / '.join(unseen)} (3σ) would not show" if unseen else None


def write_validation(path: str | Path, validation: Validation) -> Path:
    return write_text(path, json.dumps(validation.to_json(), indent=2) + "\n")
