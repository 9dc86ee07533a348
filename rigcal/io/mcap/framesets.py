"""Frames of the cameras taken at about the same time, grouped by nearest header stamp.

The cameras are not hardware-synchronised: a set is anchored on a frame of the
reference camera and another camera joins with its frame nearest in stamp, within
a tolerance. :func:`iter_frame_sets` yields the sets; :func:`sync_report` tells
``read_mcap`` how well the streams overlap.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ...errors import InputError, NoDepthInWindow
from .cameras import camera_names, choose_depth_topics
from .checks import check_usable
from .collect import Pass
from .container import open_mcap
from .images import depth_array
from .messages import Image
from .text import natural_key
from .window import make_window, span_text


class FrameSet(NamedTuple):
    """Depth frames of the cameras taken at about the same time (header stamps within the tolerance)."""

    time_ns: int  # the reference camera's stamp
    depth: dict[str, np.ndarray]  # camera -> (H, W) float32 metres, NaN = no data


def _group(stamps: dict[str, np.ndarray], ref: str, tol_ns: float, complete_only: bool) -> list[dict[str, int]]:
    """Frame sets anchored on the reference camera; each frame is used at most once."""
    sets = [{ref: int(s)} for s in stamps[ref]]
    for name, s in stamps.items():
        if name == ref or s.size == 0:
            continue
        anchor = stamps[ref]
        claims: dict[int, tuple[int, int]] = {}  # frame index -> (|dt|, set index)
        for i, t in enumerate(anchor):
            j = int(np.searchsorted(s, t))
            cands = [k for k in (j - 1, j) if 0 <= k < s.size]
            k = min(cands, key=lambda c: abs(int(s[c]) - int(t)))
            dt = abs(int(s[k]) - int(t))
            if dt <= tol_ns and (k not in claims or dt < claims[k][0]):
                claims[k] = (dt, i)
        for k, (_, i) in claims.items():
            sets[i][name] = int(s[k])
    if complete_only:
        sets = [g for g in sets if len(g) == len(stamps)]
    return sets


def sync_report(stamps: dict[str, np.ndarray], ref: str, tol_ns: float) -> tuple[dict, list[str]]:
    """How many reference frames have a partner within the tolerance, per camera."""
    out, notes = {}, []
    base = stamps.get(ref)
    if base is None or base.size == 0:
        return out, notes
    for name, s in stamps.items():
        if name == ref or s.size == 0:
            continue
        idx = np.clip(np.searchsorted(s, base), 1, max(s.size - 1, 1))
        lo = s[np.clip(idx - 1, 0, s.size - 1)]
        hi = s[np.clip(idx, 0, s.size - 1)]
        dt = np.where(np.abs(base - lo) <= np.abs(hi - base), lo - base, hi - base)
        matched = int(np.sum(np.abs(dt) <= tol_ns))
        out[name] = {"matched": matched, "of": int(base.size), "median_offset_ms": float(np.median(dt) / 1e6)}
        if matched < 0.5 * base.size:
            notes.append(
                f"camera '{name}': only {matched} of {base.size} frames of '{ref}' have a '{name}' frame within "
                f"±{tol_ns / 1e6:g} ms (median offset {np.median(dt) / 1e6:.1f} ms); pooled anyway (a static rig needs no sync)"
            )
    return out, notes


def iter_frame_sets(
    path: str | Path,
    *,
    start: float | int | None = None,
    end: float | int | None = None,
    sync_tolerance_ms: float = 20.0,
    reference: str | None = None,
    complete_only: bool = True,
) -> Iterator[FrameSet]:
    """Yield ``FrameSet(time_ns, {camera: depth})`` in time order, grouped by nearest header stamp.

    Each set is anchored on a frame of the reference camera (default: the first
    camera); another camera joins with its frame nearest in stamp, if within
    ``sync_tolerance_ms`` (a frame joins one set at most). ``complete_only`` keeps
    only sets in which every camera has a frame. Two passes over the file: stamps
    first, then the pixels of the frames that were grouped; memory holds only the
    sets not yet complete (a frame whose pixels cannot be decoded leaves its set
    incomplete without holding up the later ones).
    """
    path = Path(path)
    with open_mcap(path) as box:
        window = make_window(start, end, box.start_ns, path)
        p = Pass(box, window, "stamps").run()
        check_usable(box, p)
        chosen = choose_depth_topics(p)
        names = camera_names(list(chosen))
        stamps = {
            names[fid]: np.unique(np.array([s for s, _ in p.stamps[(fid, chosen[fid])]], dtype=np.int64)) for fid in chosen
        }
        stamps = {n: stamps[n] for n in sorted(stamps, key=natural_key) if stamps[n].size}
        if not stamps:
            raise NoDepthInWindow(f"no depth frames in the time window {window.text} ({span_text(box)})", file=path)
        ref = reference or next(iter(stamps))
        if ref not in stamps:
            raise InputError(f"unknown reference camera (cameras with frames: {', '.join(stamps)})", file=path, camera=ref)
        sets = _group(stamps, ref, sync_tolerance_ms * 1e6, complete_only)
    if not sets:
        return
    wanted = {(name, stamp): i for i, g in enumerate(sets) for name, stamp in g.items()}
    topic_of = {chosen[fid]: names[fid] for fid in chosen}
    filled: dict[int, dict[str, np.ndarray]] = defaultdict(dict)
    unreadable: dict[int, set[str]] = defaultdict(set)  # cameras of the set whose pixels could not be decoded
    ready: list[FrameSet] = []
    state = {"next": 0}

    def settled(i: int) -> bool:
        return len(filled.get(i, {})) + len(unreadable.get(i, ())) == len(sets[i])

    def want(topic: str, fid: str, img: Image) -> None:
        name = topic_of.get(topic)
        if name is None or names.get(fid) != name:
            return
        i = wanted.get((name, img.stamp_ns))
        if i is None or i < state["next"] or name in filled[i] or name in unreadable[i]:
            return
        try:
            filled[i][name] = depth_array(img)
        except ValueError:
            unreadable[i].add(name)  # the set is settled without it: later sets must not wait for it
        while state["next"] < len(sets) and settled(state["next"]):
            k = state["next"]
            got, bad = filled.pop(k, {}), unreadable.pop(k, set())
            if got and not (complete_only and bad):
                ready.append(FrameSet(sets[k][ref], got))
            state["next"] += 1

    with open_mcap(path) as box:
        p2 = Pass(box, window, "stamps", want=want)
        for item in box.messages():
            p2.feed(*item)
            while ready:
                yield ready.pop(0)
    # Sets left incomplete (a frame missing from the second pass) are yielded as they are.
    for k in range(state["next"], len(sets)):
        got = filled.pop(k, {})
        if got and (not complete_only or len(got) == len(sets[k])):
            yield FrameSet(sets[k][ref], got)
