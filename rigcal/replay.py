"""Replay a recording in time windows and check that a calibration holds in each.

Each window's depth is pooled on its own and validated (:mod:`rigcal.validate`):
per camera and window, the floor tilt and height in the calibrated world and
the correction the data asks for. A camera has moved when the correction
exceeds the tolerance from some window on; the first such window gives when,
the last gives by how much.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from .errors import CalibrationError, InputError, NoDepthInWindow, told
from .evaluate import AXES
from .io.atomic import write_texts
from .io.calibration import Calibration
from .io.mcap import DepthSpan, read_mcap, recording_depth_span, recording_seconds
from .io.mcap.collect import ChunkCache
import numpy as np

from . import poses
from .validate import Tolerances, absent_cameras, moved_reasons, reference_warning, unresolved, validate, validation_document


@dataclass
class Replay:
    windows: list[dict[str, Any]]  # per window: start_s, end_s, cameras {name: figures}
    moved: dict[str, dict[str, Any]]  # camera -> {"since_s", "rotation_deg", "translation_mm", "why"}
    warnings: list[str]
    unchecked: list[str] = field(default_factory=list)  # cameras no window could check
    tolerances: Tolerances = field(default_factory=Tolerances)  # what it was judged by
    # Cameras that hold, with the world axes no accepted edge tied to the reference in the last window that checked
    # them: there only the initial calibration's prior held them, and a move is named only if it shows in every
    # window from some window to the last, so a move along those axes would not show.
    blind: dict[str, list[str]] = field(default_factory=dict)
    # Every camera was checked up to here, the middle of the window each was last checked in: a move after it would not
    # show (a window's pooled frames show a move that covers most of it).
    checked_to_s: float | None = None
    duration_s: float | None = None  # the recording's
    # Cameras checked and holding up to here (the end of the last window that checked them, s), and not after.
    not_checked_after: dict[str, float] = field(default_factory=dict)

    @property
    def holds(self) -> bool:
        """Every camera was checked in some window and none moved."""
        return not self.moved and not self.unchecked

    def to_json(self) -> dict:
        return validation_document(self.moved, self.unchecked, self.warnings, not_checked_along=self.blind,
                                   not_checked_after=self.not_checked_after, checked_to_s=self.checked_to_s,
                                   duration_s=self.duration_s, windows=self.windows)


class FirstSeen(NamedTuple):
    """A camera in the first window that checked it."""

    pose: np.ndarray  # world_from_camera where that window's data put it
    start_s: float
    sigma: np.ndarray  # its reported σ per axis [rx, ry, rz (°), tx, ty, tz (mm)]
    unobserved: frozenset[str] = frozenset()  # world axes no accepted edge tied to the reference there


class Change(NamedTuple):
    moved: bool
    change: np.ndarray  # [rx, ry, rz (°), tx, ty, tz (mm)] since the first window
    why: str | None = None  # why it moved, where the change itself does not say (the reference)
    undo: np.ndarray | None = None  # the reference: the world transform that takes its move out of the others' poses


def _first_seen(check, name: str, start_s: float) -> FirstSeen:
    return FirstSeen(check.refined[name], start_s, _sigma(check, name), _unobserved(check, name))


def _moved_since_first(first: dict[str, FirstSeen], now, tol: Tolerances, reference: str) -> dict[str, Change]:
    """Per camera checked in ``now``, whether it moved since the first window that checked it, and its change.

    The change is the turn ``R_now · R_firstᵀ`` (world axes) and the camera
    centre's displacement, axis by axis, as ``correction`` measures a camera's
    move (not the translation of ``now · inverse(first)``, which adds the turn's
    lever arm about the world origin: a camera 3 m from it turned by 0.9° would
    read 45 mm more or less than it moved). The static depth bias cancels in it,
    but a direction the data barely sees (along a corridor) still wanders between
    windows, for every camera alike, and more for a camera that sees it less; so a
    camera has moved when an axis changed by more than the tolerance plus
    ``change_median_factor`` times the median change of the other cameras on
    that axis plus ``change_sigma_share`` of its own σ there (the larger of the
    two windows'). Without the σ term a far-side corridor camera's unseen x
    wandered 25 mm against a limit of 23 (σ 57 mm) and was reported as moved.
    With it, the median term matters most at low resolution, where a factor of
    4 let a 1° knock pass at 672×378 (1.106° against 1.11°): over the bench's
    sweep (3 scenes, clean and knocked; HD720 seeds 0-2, 672×378 seeds 0-5)
    the clean cameras' changes reach at most 0.69 / 0.71 of the limit with a
    factor of 2 (0.60 / 0.64 with 4), the knocked ones at least 1.88 / 1.43
    times it (1.73 / 0.99 with 4).

    The reference cannot move by construction (every pose is relative to it); it
    moved when the other cameras all turned or shifted the same way, by :func:`_common_turn` and :func:`_common_shift`.
    """
    sigma, blind, checked = {}, {}, [n for n in now.refined if n in first and n not in _not_compared(now)]
    for name in checked:
        sigma[name] = np.maximum(first[name].sigma, _sigma(now, name))
        blind[name] = first[name].unobserved | _unobserved(now, name)
    change = {n: _change(first[n].pose, now.refined[n]) for n in checked}
    floor = _change_floor(tol)

    def judged(changes: dict[str, np.ndarray]) -> dict[str, Change]:
        out = {}
        for name, c in changes.items():
            others = np.abs([changes[m] for m in changes if m != name])
            limit = floor + tol.change_median_factor * (np.median(others, axis=0) if len(others) else 0.0) + tol.change_sigma_share * sigma[name]
            out[name] = Change(bool(np.any(np.abs(c) > limit)), c)
        return out

    moved = judged(change)
    if reference in change:
        # The cameras first checked with the reference estimate its move (one first checked later is judged by the
        # caller against the window that first checked it: replay_validate).
        along = {m: c for m, c in change.items() if m != reference and first[m].start_s <= first[reference].start_s}
        own = {m: floor + tol.change_sigma_share * sigma[m] for m in along}
        turned, shifted = _common_turn(along, own, blind), _common_shift(along, own, blind)
        if turned is not None or shifted is not None:
            turned = np.zeros(3) if turned is None else turned
            # The others moved with the reference: each is judged on what is left with the reference's move taken
            # out (their common turn about its centre, then their common shift), else the far ones' lever arm named
            # them moved too (640×360, a 1° / 2 cm knock of the reference: cam2 and cam3 "shifted by 114 mm").
            centre = now.refined[reference][:3, 3]
            undo = _turn_about(poses.so3_exp(-np.radians(turned)), centre)
            shift = np.median([(undo @ now.refined[m])[:3, 3] - first[m].pose[:3, 3] for m in along], axis=0)
            undo[:3, 3] -= shift
            left = {m: _change(first[m].pose, undo @ now.refined[m]) for m in along}
            # Which explains the changes with fewer cameras moved: the reference (and whatever is left moved with
            # its move taken out), or the cameras that changed? Of three besides the reference, two knocked alike
            # (on one mount, say) had been taken for its move: the untouched third named "rotated by 0.88°,
            # shifted by 81.6 mm", a knocked one said to hold. Equally few: the data cannot tell which.
            # Counted as _common_turn counts: a camera no edge ties to the reference about an axis the others turned
            # about cannot say whether the reference turned (its lever arm under the turn is no evidence either).
            seen = {m: np.array([a not in blind[m] for a in AXES]) for m in along}
            counted = [m for m in along if not any(ROTATION_AXES[k] in blind[m] for k in np.flatnonzero(turned))]

            def beyond(c: dict[str, np.ndarray], m: str) -> bool:
                flat = seen[m][3] and seen[m][5] and np.hypot(*(c[m][[3, 5]] / own[m][[3, 5]])) > 1.0  # (a shift's limit ellipse)
                return bool(np.any((np.abs(c[m]) > own[m]) & seen[m]) or flat)

            changed = [m for m in counted if beyond(along, m)]
            left_moved = [m for m in counted if beyond(left, m)]
            if len(left) > 2 and len(changed) < 1 + len(left_moved):
                return moved
            if len(left) > 2 and len(changed) == 1 + len(left_moved):
                why = (f"either {', '.join(changed)} moved since {first[reference].start_s:.1f} s, or the reference "
                       f"{reference}{''.join(', ' + m for m in left_moved)} did: {TIE}")
                moved.update({m: Change(True, change[m], why) for m in {*changed, *left_moved}})
                moved[reference] = Change(True, np.r_[-turned, np.zeros(3)], why)
                return moved
            moved.update(judged(left) if len(left) > 2 else _judged_as_a_pair(left, floor, sigma, tol))
            axis = int(np.argmax(np.abs(turned)))
            how = [f"turned by about {turned[axis]:+.2f}° about {ROTATION_AXES[axis]}"] if turned.any() else []
            if shifted is not None:
                how.append(f"shifted by about {np.hypot(*shifted):.0f} mm (x {shifted[0]:+.0f}, z {shifted[1]:+.0f} mm)")
            moved[reference] = Change(
                True, np.r_[-turned, -1000.0 * shift],
                f"the other cameras all {' and '.join(how)} since {first[reference].start_s:.1f} s: the reference moved"
                + (" (the mean of two cameras that disagree: how far it moved is uncertain)" if len(left) == 2 and any(moved[m].moved for m in left) else ""),
                undo,
            )
    return moved


def _judged_as_a_pair(left: dict[str, np.ndarray], floor: np.ndarray, sigma: dict[str, np.ndarray], tol: Tolerances) -> dict[str, Change]:
    """The reference moved and two other cameras are left: with its move (their mean) taken out, each is the other's
    mirror, so the median rule's multiple of the other's change always excused it (the reference and cam2 knocked,
    cam2 was not named). What two cameras can tell is whether they still disagree: then one of them moved too, and
    which one is not in the data (either explains it with one camera moved besides the reference), so both are
    named, saying so. Their wanders add in quadrature: the gap may reach √2 times the change floor (a trade-off:
    two cameras that each moved 10 mm the opposite way, within the 12 mm floor, are named where their σ is 3 mm;
    two floors missed one knocked by 25 mm)."""
    (a, ca), (b, cb) = left.items()
    gap = ca - cb
    if not np.any(np.abs(gap) > np.sqrt(2) * floor + tol.change_sigma_share * (sigma[a] + sigma[b])):
        return {a: Change(False, ca), b: Change(False, cb)}
    why = (f"with the reference's move taken out, {a} and {b} still differ by {np.linalg.norm(gap[:3]):.2f}° / "
           f"{np.linalg.norm(gap[3:]):.1f} mm: one of them moved too (with two cameras besides the reference {TIE})")
    return {a: Change(True, ca, why), b: Change(True, cb, why)}


def _judge_the_late(changes: dict[str, Change], first: dict[str, FirstSeen], snapshots: dict[float, dict[str, FirstSeen]],
                    undos: dict[float, np.ndarray | None], now, tol: Tolerances, reference: str) -> None:
    """Re-judge (in ``changes``) each camera first checked after the reference's first window: by the same rule
    against the window that first checked it (``snapshots``), the reference's move since then found from that
    window's cameras. Where that window cannot find it (the reference, or all but one other camera, unchecked
    there), its change is taken with the reference's moves found in both windows (``undos``) taken out and held
    to the floor plus its σ share."""
    if reference not in first:  # the reference unchecked in every window so far (e.g. it saw no floor)
        return
    now_undo = changes[reference].undo if reference in changes else None
    floor = _change_floor(tol)
    for name in list(changes):
        if name == reference or first[name].start_s <= first[reference].start_s:
            continue
        snap = snapshots[first[name].start_s]
        if reference in snap and reference in changes and sum(m in snap for m in changes if m not in (reference, name)) >= 2:
            changes[name] = _moved_since_first(snap, now, tol, reference)[name]
            continue
        then = undos.get(first[name].start_s)
        c = _change(first[name].pose if then is None else then @ first[name].pose,
                    (np.eye(4) if now_undo is None else now_undo) @ now.refined[name])
        limit = floor + tol.change_sigma_share * np.maximum(first[name].sigma, _sigma(now, name))
        changes[name] = Change(bool(np.any(np.abs(c) > limit)), c)


def _judge_without_the_reference_move(check, calibration: Calibration, undo: np.ndarray, tol: Tolerances) -> None:
    """The reference moved: the others' corrections against the calibration carry its move (and, for a far camera,
    its lever arm: 114 mm at 6 m for 1°), so each is judged on what is left with ``undo`` applied (in place)."""
    loose = _not_compared(check)
    for name, entry in check.cameras.items():
        if name == calibration.reference or name in loose or entry.get("holds") is None:
            continue
        left = poses.motion(calibration.world_from_sensor[name], undo @ check.refined[name])
        entry["correction_without_reference_move"] = {"rotation_deg": round(left[0], 4), "translation_mm": round(left[1], 2)}
        entry["why"] = moved_reasons(entry, tol, left)
        entry["holds"] = not entry["why"]


def _change_floor(tol: Tolerances) -> np.ndarray:
    """The change any camera may show between windows, per axis [rx, ry, rz (°), tx, ty, tz (mm)]."""
    return np.r_[np.full(3, tol.change_rotation_deg), np.full(3, tol.change_translation_mm)]


def _change(before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """A camera's change ``[rx, ry, rz (°), tx, ty, tz (mm)]``: its turn in world axes and its centre's displacement."""
    turn = after[:3, :3] @ before[:3, :3].T
    return np.concatenate([np.degrees(poses.so3_log(turn)), 1000.0 * (after[:3, 3] - before[:3, 3])])


def _turn_about(rotation: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """The world transform that turns by ``rotation`` (world axes) about the point ``centre``."""
    return poses.make_pose(rotation, centre - rotation @ centre)


ROTATION_AXES = AXES[:3]
TIE = "the data cannot tell which"  # how a verdict says two explanations need as many cameras moved


def _common_turn(change: dict[str, np.ndarray], limit: dict[str, np.ndarray], blind: dict[str, frozenset[str]]) -> np.ndarray | None:
    """Did the cameras (all but the reference) turn together? Then the reference did, the other way: their common
    turn (degrees per world axis; 0 on an axis they did not turn about together), else None.

    Rotation only, axis by axis (a shift is :func:`_common_shift`'s, judged as one
    horizontal vector: a weakly seen translation, e.g. along a corridor, drifts for
    a whole chain of cameras at once, so it needs their σ in its limit). Per axis, only the cameras an accepted edge
    ties to the reference on it count (a group of cameras the edges join to each
    other but not to the reference turns as one where the data lets it: on a
    320×180 replay three such cameras turned by 0.9-1.5° of yaw between windows,
    σ 1.2-1.6°, and the reference was called moved), and all of them but one must
    have turned the same way beyond their own change limit (the tolerance plus
    ``change_sigma_share`` of their σ), so that neither one knocked camera of
    three nor random wander of the rest is taken for a common turn.
    """
    turned = np.zeros(3)
    for k, axis in enumerate(ROTATION_AXES):
        seen = [m for m in change if axis not in blind.get(m, frozenset())]
        if len(seen) < 2:
            continue
        common = float(np.median([change[m][k] for m in seen]))
        beyond = [m for m in seen if np.sign(change[m][k]) == np.sign(common) and abs(change[m][k]) > limit[m][k]]
        if len(beyond) >= max(2, len(seen) - 1):
            turned[k] = common
    return turned if turned.any() else None


def _common_shift(change: dict[str, np.ndarray], limit: dict[str, np.ndarray], blind: dict[str, frozenset[str]]) -> np.ndarray | None:
    """Did the cameras (all but the reference) shift together horizontally? Then the reference did, the other way:
    their common shift ([x, z], mm), else None. :func:`_common_turn`'s rule for the horizontal shift as one vector:
    among the cameras an accepted edge ties to the reference on x and z, all but one (at least two) must have moved
    along the median shift by more than their own change limit in that direction.

    A reference shifted by 2 cm had each other camera change by 16-36 mm, against a change limit of 12 mm plus
    the median term, 2 times about the same, so every camera held and the replay said so (at 3 cm it named one
    of them instead). Over the sweep of replays (3 scenes × 3 seeds, HD720 and 672×378), the others' common
    shift reached at most 0.53 of their limit in the clean ones; with the reference shifted by 2 cm 0.68-1.41
    (five of eighteen below 1), by 3 cm 1.11-2.08 (corridor seed 2 is not judged: no edge ties its cameras'
    positions along it to the reference). A shift along a corridor's weakly seen length, which the whole chain
    of cameras makes at once, comes with a σ, and so a limit, to match: clean, 13-14 mm of it gave 0.30-0.53.
    """
    seen = [m for m in change if not {"tx", "tz"} & set(blind.get(m, frozenset()))]
    if len(seen) < 2:
        return None
    common = np.median([change[m][[3, 5]] for m in seen], axis=0)
    size = np.hypot(*common)
    if not size > 0:
        return None
    u = common / size
    ratios = sorted((float(change[m][[3, 5]] @ u) / float(np.hypot(*(u * limit[m][[3, 5]]))) for m in seen), reverse=True)
    return common if ratios[max(2, len(seen) - 1) - 1] > 1.0 else None


def _not_compared(check) -> set[str]:
    """The cameras of one window's check whose pose is no measure of a change: unchecked, or judged on their floor
    alone (a camera pitched 0.6° at 320×180, its yaw σ 2°, had "changed by 0.78° / 111 mm" between clean windows)."""
    return set(check.unchecked) | set(check.floor_only)


def _sigma(check, name: str) -> np.ndarray:
    """A camera's reported σ per axis in one window's check (zeros where none was estimated)."""
    return np.asarray(check.cameras[name].get("sigma_axes") or np.zeros(6), dtype=float)


def _unobserved(check, name: str) -> frozenset[str]:
    """The world axes of a camera no accepted edge tied to the reference in one window's check."""
    return frozenset(check.cameras[name].get("unobserved") or ())


def time_windows(duration_s: float, window_s: float | None, count: int) -> list[tuple[float, float]]:
    """Consecutive windows covering the recording: ``count`` of them, or as few as are at most ``window_s`` long
    (to 0.01 %: a 0.48 s span asked for in 0.3 s windows was one window, and a knock in it went unnamed)."""
    if window_s:
        count = math.ceil(duration_s / window_s * (1.0 - 1e-4))
    count = max(1, count)
    step = duration_s / count
    return [(i * step, duration_s if i == count - 1 else (i + 1) * step) for i in range(count)]


MAX_WINDOWS = 1000  # each window is a calibration of its own: a few seconds


def replay_validate(
    path: str | Path,
    calibration: Calibration,
    *,
    windows: int = 4,
    window_s: float | None = None,
    world_frame: str = "map",
    tolerances: Tolerances | None = None,
    stage: str = "icp",
    progress=None,
) -> Replay:
    """Validate ``calibration`` in every time window of the recording ``path``.

    A window that cannot be checked (no depth frames in it, its reference camera
    missing) is skipped with a warning; a camera missing from a window is
    judged on the others. If no window can be checked, the first window's
    error is raised.
    """
    tol = tolerances or Tolerances()
    if windows < 1:
        raise InputError(f"must be at least 1, got {windows}", file=path, field="--windows")
    if window_s is not None and not window_s > 0:
        raise InputError(f"must be a positive number of seconds, got {window_s}", file=path, field="--window-s")
    duration = recording_seconds(path)
    # The windows cover the depth frames, not every topic: a /tf_static logged long before them (or a topic
    # recorded on after them) would make windows with nothing to check and leave all the frames to a few.
    depth = recording_depth_span(path) or DepthSpan(0.0, duration, MAX_WINDOWS)
    if window_s is not None and (depth.end_s - depth.start_s) / window_s > MAX_WINDOWS:
        raise InputError(f"{window_s} s makes {(depth.end_s - depth.start_s) / window_s:.0f} windows of the "
                         f"{depth.end_s - depth.start_s:.1f} s of depth frames (at most {MAX_WINDOWS})", file=path, field="--window-s")
    if windows > MAX_WINDOWS:
        raise InputError(f"at most {MAX_WINDOWS}, got {windows}", file=path, field="--windows")
    # Small margins so the first and last frames fall inside the windows.
    lo = max(depth.start_s - 1e-6, 0.0)
    spans = time_windows(depth.end_s + 1e-6 - lo, window_s, windows)
    warnings = []
    if len(spans) > depth.frames:
        # Shorter windows than a frame apart part one set of frames: a camera a few ms after the others alone in a
        # window of 2 ms is never checked (the reference is not in that window).
        warnings.append(f"{len(spans)} windows would hold less than one depth frame of each camera each (a camera has "
                        f"{depth.frames}): the recording is replayed in {depth.frames}")
        spans = time_windows(depth.end_s + 1e-6 - lo, None, depth.frames)
    spans = [(lo + a, lo + b) for a, b in spans]
    results, first, errors, snapshots, undos = [], {}, [], {}, {}
    cache = ChunkCache()  # the transforms and camera infos of the chunks earlier windows read
    for i, (start, end) in enumerate(spans):
        if progress:
            progress(f"window {i + 1}/{len(spans)}: {start:.2f}–{end:.2f} s")
        try:
            dataset = read_mcap(path, world_frame=world_frame, start=start, end=end, require_tf=False, cache=cache)
            v = validate(dataset, calibration, tol, stage=stage, snapshot=False)  # judged on its change between windows
        except (InputError, CalibrationError) as exc:  # e.g. no camera has depth in it
            errors.append(exc)
            warnings.append(f"window {start:.2f}–{end:.2f} s cannot be checked and is skipped: {told(exc)}")
            continue
        for w in dataset.warnings + v.warnings:
            if w not in warnings:
                warnings.append(w)
        compared = [n for n in v.refined if n not in _not_compared(v)]
        for name in compared:
            if name not in first:
                first[name] = _first_seen(v, name, start)
        snapshots[start] = {n: _first_seen(v, n, start) for n in compared}
        changes = _moved_since_first(first, v, tol, calibration.reference)
        undo = changes[calibration.reference].undo if calibration.reference in changes else None
        _judge_the_late(changes, first, snapshots, undos, v, tol, calibration.reference)
        undos[start] = undo
        if undo is not None:
            _judge_without_the_reference_move(v, calibration, undo, tol)
        for name, (moved_now, change, why, _) in changes.items():
            entry = v.cameras[name]
            entry["change_rotation_deg"] = round(float(np.linalg.norm(change[:3])), 4)
            entry["change_translation_mm"] = round(float(np.linalg.norm(change[3:])), 2)
            if moved_now:
                entry["holds"] = False
                entry["why"] = entry["why"] + [
                    why or f"changed by {entry['change_rotation_deg']:.2f}° / {entry['change_translation_mm']:.1f} mm since {first[name].start_s:.1f} s"
                ]
        results.append({"start_s": round(start, 3), "end_s": round(end, 3), "cameras": v.cameras, "pairs": v.pairs})
    if not results:  # the most telling reason: a window with frames that could not be checked says more than one without
        raise next((e for e in errors if not isinstance(e, NoDepthInWindow)), errors[0])
    # The recording's cameras (a calibration may hold more), in the calibration's order.
    seen = {n for w in results for n in w["cameras"]}
    names = [n for n in calibration.world_from_sensor if n in seen]
    for w in results:
        absent = [n for n in names if n not in w["cameras"]]
        if absent:
            warnings.append(f"window {w['start_s']:.2f}–{w['end_s']:.2f} s has no frames of camera(s) {', '.join(absent)}")

    moved: dict[str, dict[str, Any]] = {}
    for name in names:
        # The windows that checked the camera; a knock shows in every one from some window on.
        checked = [w for w in results if _checked_in(w, name)]
        flags = [w["cameras"][name]["holds"] is False for w in checked]
        since = next((k for k in range(len(flags)) if all(flags[k:])), None)
        if since is not None:
            last = checked[-1]["cameras"][name]
            moved[name] = {
                "since_s": checked[since]["start_s"],
                # A window's pooled frames show a move that covers most of it: it came after the middle of the last
                # window that held (None: it was off in the first) and before the middle of the first that did not.
                "between_s": [None if since == 0 else _middle(checked[since - 1]), _middle(checked[since])],
                # By how much: the change since the first window, or the correction if it was off from the start;
                # and how far off the calibration it is in the last window.
                "rotation_deg": last["change_rotation_deg"] if since > 0 else last["correction_rotation_deg"],
                "translation_mm": last["change_translation_mm"] if since > 0 else last["correction_translation_mm"],
                "correction_rotation_deg": last["correction_rotation_deg"],
                "correction_translation_mm": last["correction_translation_mm"],
                "why": last["why"],
            }
    unchecked = [n for n in names if n not in first and n not in moved]
    if missing := absent_cameras(calibration, seen):
        warnings.append(f"no window of the recording that could be checked has frames of camera(s) {', '.join(missing)} of the "
                        "calibration: they are unchecked")
        unchecked += missing
    # A move shows in every window after it, so a camera the last window with depth checked was checked over the
    # whole recording; one it did not check (the window skipped, or the camera not in it, or unchecked there) may
    # have moved after the last window that did, unseen. It held up to there, and is unchecked after: the reference
    # unplugged at 0.3 s of 0.6 s hid a 1° knock of cam1 at 0.3 s, and the replay said the calibration holds.
    # The windows end at the last depth frame the file lists (or a damaged chunk after it), so a last window
    # without depth lost its frames: damaged chunks at the end hid a knock there, and the replay said "holds".
    final = results[-1] if results[-1]["start_s"] == round(spans[-1][0], 3) else None
    not_checked_after = {}
    for name in (n for n in names if n in first and n not in moved and n not in unchecked):
        if final is None or not _checked_in(final, name):
            not_checked_after[name] = max(w["end_s"] for w in results if _checked_in(w, name))
    if not_checked_after:
        warnings.append("the recording after " + ", ".join(f"{t:.2f} s for {n}" for n, t in not_checked_after.items())
                        + f" (of {duration:.2f} s) could not be checked: a move there would not show")
        unchecked += list(not_checked_after)
    blind = {}
    for name in (n for n in names if n in first and n not in moved and n not in unchecked):
        checks = [w["cameras"][name] for w in results if _checked_in(w, name)]
        # Checked in one window only (or --windows 1), a camera was compared with no other window: it is judged as
        # a snapshot is (a σ of 0.8°, knocked by 2° in the calibration, held where a snapshot says unchecked).
        coarse = unresolved(checks[0], tol) if len(checks) == 1 and name != calibration.reference and "sigma_rotation_deg" in checks[0] else None
        if coarse:
            checks[0]["holds"], checks[0]["why"] = None, [coarse]
            unchecked.append(name)
            continue
        axes = set(checks[-1].get("unobserved") or ()) if checks else set()  # a move is named only if the last window sees it
        if axes:
            blind[name] = sorted(axes, key=AXES.index)
    if not any(TIE in w for m in moved.values() for w in m["why"]):  # (a tie says so itself)
        warnings += reference_warning(calibration.reference, [n for n in names if n != calibration.reference],
                                      {n: m["why"] for n, m in moved.items()}, snapshot=False)
    # Up to when every camera was checked: the earliest of their last checked windows' middles.
    last_checked = [max(_middle(w) for w in results if _checked_in(w, n)) for n in names
                    if n not in unchecked and any(_checked_in(w, n) for w in results)]
    return Replay(results, moved, warnings, unchecked, tol, blind, checked_to_s=min(last_checked, default=None),
                  duration_s=round(duration, 3), not_checked_after=not_checked_after)


def _checked_in(window: dict, name: str) -> bool:
    """Did this window check the camera (it holds or moved there, not "unchecked" or absent)?"""
    return window["cameras"].get(name, {}).get("holds") is not None


def _middle(window: dict) -> float:
    """The middle of a window (seconds): a move after it does not show in the window's pooled frames."""
    return round((window["start_s"] + window["end_s"]) / 2, 3)


def replay_svg(replay: Replay, width: int = 640, height: int = 260) -> str:
    """Correction (mm) of every camera over time: flat near zero while the calibration holds.

    A window where a camera did not hold is ringed in red, one it could not check in grey; the dashed line
    is the correction limit the replay was judged by (``Tolerances.translation_mm``).
    """
    from .report import PALETTE

    limit_mm = replay.tolerances.translation_mm
    names = list(dict.fromkeys(n for w in replay.windows for n in w["cameras"]))
    t_min = min((w["start_s"] for w in replay.windows), default=0.0)  # the first depth frame: a /tf_static may be long before
    t_max = max((w["end_s"] for w in replay.windows), default=1.0)
    t_max = t_max if t_max > t_min else t_min + 1.0
    y_max = max([10.0, 1.2 * limit_mm] + [c["correction_translation_mm"] for w in replay.windows for c in w["cameras"].values()])
    x = lambda t: 50 + (width - 130) * (t - t_min) / (t_max - t_min)  # noqa: E731
    y = lambda v: height - 30 - (height - 50) * v / y_max  # noqa: E731
    parts = [f"<svg xmlns='http://www.w3.org/2000/svg' width='{width}' height='{height}' font-family='sans-serif' font-size='11'>",
             f"<line x1='50' y1='{y(0)}' x2='{width - 80}' y2='{y(0)}' stroke='#999'/>",
             f"<line x1='50' y1='{y(limit_mm):.1f}' x2='{width - 80}' y2='{y(limit_mm):.1f}' stroke='#b42318' stroke-dasharray='4 3'/>",
             f"<text x='52' y='{y(limit_mm) - 3:.1f}' fill='#b42318'>correction limit {limit_mm:g} mm</text>",
             f"<text x='5' y='{y(y_max) + 4}'>{y_max:.0f} mm</text><text x='5' y='{y(0) + 4}'>0</text>",
             f"<text x='5' y='14'>correction (mm) per window</text>",
             f"<text x='{width / 2 - 60}' y='{height - 8}'>time (s), {t_min:.2f} → {t_max:.2f}</text>"]
    for i, name in enumerate(names):
        colour = PALETTE[i % len(PALETTE)]
        seen = [w for w in replay.windows if name in w["cameras"]]
        xy = [(x((w["start_s"] + w["end_s"]) / 2), y(w["cameras"][name]["correction_translation_mm"])) for w in seen]
        parts.append(f"<polyline points='{' '.join(f'{a:.1f},{b:.1f}' for a, b in xy)}' fill='none' stroke='{colour}' stroke-width='2'/>")
        for (a, b), w in zip(xy, seen):
            holds = w["cameras"][name]["holds"]
            if not holds:
                ring = "#b42318" if holds is False else "#888"
                parts.append(f"<circle cx='{a:.1f}' cy='{b:.1f}' r='5' fill='none' stroke='{ring}' stroke-width='2'/>")
        moved = " (moved)" if name in replay.moved else ""
        parts.append(f"<text x='{width - 75}' y='{20 + 14 * i}' fill='{colour}'>{name}{moved}</text>")
    parts.append("</svg>")
    return "".join(parts)


REPLAY_FILES = {"validation": "validation.json", "plot": "validation.svg"}  # in the output directory (a snapshot: the first)


def write_replay(outdir: str | Path, replay: Replay) -> dict[str, Path]:
    """validation.json and validation.svg, written as one set (a failed write leaves neither half of a new pair)."""
    outdir = Path(outdir)
    texts = {"validation": json.dumps(replay.to_json(), indent=2) + "\n", "plot": replay_svg(replay)}
    return dict(zip(texts, write_texts({outdir / REPLAY_FILES[kind]: text for kind, text in texts.items()})))
