"""``report.html``: what a person checks before trusting a calibration.

Self-contained (inline SVG, no scripts, no external files): the verdict and
warnings first, then per camera the correction and uncertainty, per stage its
figures and pose-graph edges, a top-down view of the near-floor points before
and after, and the inputs, parameters and rigcal version.
"""

from __future__ import annotations

import html
import json
import os

import numpy as np

from . import poses

PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f"]
CSS = """
body{font-family:system-ui,sans-serif;margin:2em;max-width:1100px;color:#222}
h1{margin-bottom:0} .sub{color:#666;margin-top:.2em}
table{border-collapse:collapse;margin:.6em 0 1.4em} td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}
th{background:#f3f3f3} td.l,th.l{text-align:left}
.ok{color:#1a7f37;font-weight:600} .bad{color:#b42318;font-weight:600}
.warn{background:#fff4e5;border-left:4px solid #f79009;padding:.4em .8em;margin:.3em 0}
.figs{display:flex;gap:1em;flex-wrap:wrap} figure{margin:0} figcaption{text-align:center;color:#555}
pre{background:#f6f6f6;padding:.6em;overflow:auto;font-size:85%}
"""


def _e(value) -> str:
    return html.escape(str(value))


def _fmt(value, digits: int = 3) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    if isinstance(value, (list, tuple)):
        return ", ".join(_fmt(v, digits) for v in value) if value else "none"
    return _e(value)


def _worst(edge: dict, key: str) -> float | None:
    """The largest σ on the axes the pair sees (an unseen axis has none)."""
    values = [v for v in (edge.get("information_std") or {}).get(key) or [] if v is not None]
    return max(values) if values else None


# A pose-graph edge's figures as the report shows them: (header with its unit, how to read it from the entry).
EDGE_COLUMNS = [
    ("source", lambda e: e.get("source")),
    ("target", lambda e: e.get("target")),
    ("status", lambda e: e.get("status")),
    ("reason", lambda e: e.get("reason")),
    ("fitness", lambda e: e.get("fitness")),
    ("inlier RMS (mm)", lambda e: e.get("rmse_mm")),
    ("overlap", lambda e: e.get("overlap")),
    ("sees", lambda e: e.get("observable")),
    ("σ worst rotation (°)", lambda e: _worst(e, "rotation_deg")),
    ("σ worst translation (mm)", lambda e: _worst(e, "translation_mm")),
    ("correction (°)", lambda e: (e.get("correction") or {}).get("rotation_deg")),
    ("correction (mm)", lambda e: (e.get("correction") or {}).get("translation_mm")),
    ("graph weight", lambda e: e.get("graph_weight")),
    ("innovation", lambda e: e.get("innovation")),
]
EDGE_LEGEND = (
    "<p class='legend'>fitness: share of the source's band points that are inliers; overlap: shared floor area over the "
    "smaller camera's; sees: the directions the pair's geometry determines (world axes); σ: the pair's own "
    "uncertainty on its worst seen axis; correction: how far the pair moved the source camera; graph weight: the "
    "robust kernel's weight (1 = fully trusted); innovation: the edge's disagreement with the rest of the graph, "
    "as a fraction of its 99.9 % bound (above 1 it is rejected). Every figure is in calibration.json.</p>"
)


def edge_table(edges: list[dict], stage: str = "icp") -> str:
    """The icp stage's pose-graph edges with units; another stage's edges get a table of their own keys."""
    if stage != "icp":
        keys: list[str] = []
        for edge in edges:
            keys += [k for k, v in edge.items() if k not in keys and not isinstance(v, dict)]
        return _table(keys, [[e.get(k) for k in keys] for e in edges], left=2)
    return _table([h for h, _ in EDGE_COLUMNS], [[get(e) for _, get in EDGE_COLUMNS] for e in edges], left=4) + EDGE_LEGEND


def _table(headers: list[str], rows: list[list], left: int = 1) -> str:
    head = "".join(f"<th class='{'l' if i < left else ''}'>{_e(h)}</th>" for i, h in enumerate(headers))
    body = "".join(
        "<tr>" + "".join(f"<td class='{'l' if i < left else ''}'>{_fmt(c)}</td>" for i, c in enumerate(row)) + "</tr>"
        for row in rows
    )
    return f"<table><tr>{head}</tr>{body}</table>"


def _band_points(result, rig, name: str, max_points: int = 1500) -> np.ndarray:
    """World XZ of near-floor points of one camera (subsampled), for the top-down view."""
    pts = result.band_points(name, rig, max_points=2 * max_points)
    if len(pts) > max_points:
        pts = pts[np.random.default_rng(0).choice(len(pts), max_points, replace=False)]
    return pts[:, [0, 2]]


def topdown_svg(result, rig, title: str, size: int = 480) -> str:
    """Top-down (XZ) scatter of every camera's near-floor points, coloured by camera."""
    clouds = {n: _band_points(result, rig, n) for n in rig.names}
    centres = {n: rig.world_from_camera[n][[0, 2], 3] for n in rig.names}
    allpts = np.vstack([c for c in clouds.values() if len(c)] + [np.array(list(centres.values()))])
    lo, hi = allpts.min(axis=0) - 0.2, allpts.max(axis=0) + 0.2
    scale = (size - 20) / max(float(np.max(hi - lo)), 1e-6)

    def xy(p):  # seen from above (+Y towards the viewer, right-handed): X right, Z down the page
        return 10 + (p[..., 0] - lo[0]) * scale, 10 + (p[..., 1] - lo[1]) * scale

    parts = [f"<svg xmlns='http://www.w3.org/2000/svg' width='{size}' height='{size}' style='background:#fafafa;border:1px solid #ddd'>"]
    for i, (name, pts) in enumerate(clouds.items()):
        colour = PALETTE[i % len(PALETTE)]
        x, y = xy(pts)
        parts.append("".join(f"<circle cx='{a:.1f}' cy='{b:.1f}' r='1' fill='{colour}' fill-opacity='0.5'/>" for a, b in zip(x, y)))
        cx, cy = xy(centres[name])
        parts.append(f"<rect x='{cx-4:.1f}' y='{cy-4:.1f}' width='8' height='8' fill='{colour}'/>")
        parts.append(f"<text x='{cx+6:.1f}' y='{cy-6:.1f}' font-size='12' fill='{colour}'>{_e(name)}</text>")
    parts.append("</svg>")
    return f"<figure>{''.join(parts)}<figcaption>{_e(title)}</figcaption></figure>"


def _band_cloud(result, rig, name: str, voxel: float = 0.04, normals: bool = True):
    """A camera's near-floor band, voxel-downsampled, with its k-d tree; with normals only if it is a target
    (they are costly). small_gicp does the geometry, which keeps Open3D's import out of ``rigcal refine``."""
    import small_gicp  # only for the residual figures

    if "camera_points" not in result.cache:
        return None
    pts = result.band_points(name, rig, max_points=1000)  # a few thousand points: plenty for a histogram
    if not len(pts):
        return None
    # About the reference camera, the same origin for every camera of the rig: small_gicp's voxel keys cover about
    # ±40 km of world coordinates, and a rig in a map's (50 km out) lost its residual figures to a stream of warnings.
    pts = pts - rig.world_from_camera[rig.reference][:3, 3]
    cloud = small_gicp.voxelgrid_sampling(small_gicp.PointCloud(pts), voxel)  # one thread: the same points every run
    threads = os.cpu_count() or 1  # the tree and the normals are the same on any number
    tree = small_gicp.KdTree(cloud, num_threads=threads)
    if normals:
        small_gicp.estimate_normals(cloud, tree, num_neighbors=20, num_threads=threads)
    return cloud, tree


def pair_distances(bands: dict, source: str, target: str, gate: float = 0.10) -> np.ndarray:
    """Point-to-plane distances (mm) of ``source``'s near-floor points to ``target``'s surfaces (its normals)."""
    if bands.get(source) is None or bands.get(target) is None:
        return np.empty(0)
    (source_cloud, _), (target_cloud, target_tree) = bands[source], bands[target]
    p = source_cloud.points()[:, :3]
    idx, d2 = target_tree.batch_knn_search(p, 1)
    near = np.flatnonzero(d2[:, 0] < gate * gate)
    nearest = idx[near, 0].astype(np.int64)
    q, n = target_cloud.points()[nearest, :3], target_cloud.normals()[nearest, :3]
    known = np.any(n != 0, axis=1)  # small_gicp gives no normal where it found fewer than 5 neighbours
    return 1000.0 * np.abs(np.sum((p[near[known]] - q[known]) * n[known], axis=1))


def histogram_svg(before: np.ndarray, after: np.ndarray, title: str, width: int = 300, height: int = 150) -> str:
    """Outline histograms of residuals before (grey) and after (blue), 0–50 mm."""
    bins = np.linspace(0, 50, 26)
    hb = np.histogram(np.clip(before, 0, 49.9), bins)[0] / max(len(before), 1)
    ha = np.histogram(np.clip(after, 0, 49.9), bins)[0] / max(len(after), 1)
    top = max(hb.max(initial=0), ha.max(initial=0), 1e-6)

    def outline(h):
        xs = 30 + (width - 40) * np.arange(len(bins)) / (len(bins) - 1)
        ys = height - 25 - (height - 45) * h / top
        pts = [f"{xs[0]:.1f},{height - 25}"] + [f"{xs[i]:.1f},{ys[i]:.1f} {xs[i + 1]:.1f},{ys[i]:.1f}" for i in range(len(h))]
        return " ".join(pts + [f"{xs[-1]:.1f},{height - 25}"])

    med = lambda v: f"{np.median(v):.1f}" if len(v) else "–"  # noqa: E731
    return (
        f"<figure><svg xmlns='http://www.w3.org/2000/svg' width='{width}' height='{height}' font-size='10' font-family='sans-serif'>"
        f"<polyline points='{outline(hb)}' fill='none' stroke='#999' stroke-width='1.5'/>"
        f"<polyline points='{outline(ha)}' fill='none' stroke='#1f77b4' stroke-width='2'/>"
        f"<line x1='30' y1='{height - 25}' x2='{width - 10}' y2='{height - 25}' stroke='#444'/>"
        f"<text x='30' y='{height - 10}'>0</text><text x='{width - 40}' y='{height - 10}'>50 mm</text>"
        f"<text x='35' y='14'>median: {med(before)} → {med(after)} mm</text></svg>"
        f"<figcaption>{_e(title)}</figcaption></figure>"
    )


def residual_histograms(result, max_pairs: int = 12) -> str:
    """Per registered pair, the point-to-plane residuals at the initial and the refined poses."""
    # The last stage that registered pairs (a plugin stage after icp may register none).
    registered = [[e for e in r.edges if "source" in e and "target" in e] for r in result.reports]
    edges = next((found for found in reversed(registered) if found), [])[:max_pairs]
    names = {n for e in edges for n in (e["source"], e["target"])}
    targets = {e["target"] for e in edges}  # pair_distances reads the normals of the target only
    initial = {n: _band_cloud(result, result.initial_rig, n, normals=n in targets) for n in names}
    refined = {n: _band_cloud(result, result.rig, n, normals=n in targets) for n in names}
    figs = []
    for e in edges:
        before = pair_distances(initial, e["source"], e["target"])
        after = pair_distances(refined, e["source"], e["target"])
        if len(before) or len(after):
            figs.append(histogram_svg(before, after, f"{e['source']} → {e['target']}"))
    if not figs:
        return "<p>No camera pairs were registered.</p>"
    return ("<p>Near-floor point-to-plane distances between overlapping cameras, grey at the initial poses, blue at the "
            "refined poses: a calibration that fits moves the mass to the left.</p><div class='figs'>" + "".join(figs) + "</div>")


def _calibrated(result) -> str:
    """What 'calibrated' means for the stages that ran: the ground stage alone levels, it does not align."""
    if "icp" in result.stages:
        return "Every camera was calibrated."
    return ("Every camera was levelled on the floor (tilt and height). Yaw and horizontal position are the "
            "initial calibration's: the icp stage aligns them.")


def _what_became_of(result, name: str) -> str:
    """A camera a stage could not calibrate: its flags, and whether an earlier stage moved it (the ground stage levels
    a camera the icp stage then cannot tie to the others)."""
    rotation_deg, translation_mm = result.correction(name)
    flags = ", ".join(result.flags.get(name, []))
    ref = result.rig.reference
    relative = poses.motion(*(poses.invert(r.world_from_camera[ref]) @ r.world_from_camera[name] for r in (result.initial_rig, result.rig)))
    if rotation_deg == 0 and translation_mm == 0:
        moved = "left unchanged"
    elif relative[0] < 1e-6 and relative[1] < 1e-3:  # carried along with the reference's levelling
        moved = "kept at its initial pose relative to the reference"
    else:
        moved = f"moved by {rotation_deg:.2f}° / {translation_mm:.1f} mm"
    return f"{name} ({flags + ', ' if flags else ''}{moved})"


def _started(result) -> str:
    """The calibration files the run took its initial poses from and started from, for the subtitle."""
    out = ""
    if result.init_source is not None:
        out += f" · initial poses from {_e(result.init_source)}"
    if result.start_source is not None:
        out += f" · started from {_e(result.start_source)} (each stage's own figures count from there)"
    return out


def render_report(result) -> str:
    failed = sorted({n for r in result.reports for n in r.failed})
    partial = sorted(n for n, flags in result.flags.items() if flags and n not in failed)
    verdict = (
        f"<p class='bad'>{len(failed)} camera(s) could not be calibrated: {_e('; '.join(_what_became_of(result, n) for n in failed))}</p>"
        if failed
        else ("<p class='ok'>" + _calibrated(result) + "</p>" if not partial else "")
    )
    if partial:
        verdict += (
            f"<p class='bad'>{len(partial)} camera(s) are only partly determined by the data: "
            + ", ".join(f"{_e(n)} ({_e(', '.join(result.flags[n]))})" for n in partial)
            + ". Their poses along the directions named in the warnings are not to be trusted; see the σ columns.</p>"
        )
    warnings = "".join(
        f"<div class='warn'><b>{_e(w.stage)}</b>: {_e(w.message)}</div>" for w in result.warnings
    ) or "<p>No warnings.</p>"

    cam_rows = []
    for name in result.rig.names:
        before, after = result.initial_rig.world_from_camera[name], result.rig.world_from_camera[name]
        unc = result.uncertainty.get(name) or {}
        cam_rows.append(
            [
                name + (" (reference)" if name == result.rig.reference else ""),
                *result.correction(name),
                poses.yaw_deg(after[:3, :3]) - poses.yaw_deg(before[:3, :3]),
                1000 * float(after[1, 3] - before[1, 3]),
                unc.get("rotation_deg"),
                unc.get("translation_mm"),
                ", ".join(result.flags.get(name, [])) or "–",
            ]
        )
    cameras = _table(
        ["camera", "rotation Δ (°)", "translation Δ (mm)", "yaw Δ (°)", "height Δ (mm)", "σ rotation x,y,z (°)", "σ translation x,y,z (mm)", "flags"],
        cam_rows,
    )

    stage_parts = []
    for report in result.reports:
        rows = []
        keys: list[str] = []
        for figs in report.cameras.values():
            keys += [k for k, v in figs.items() if k not in keys and not isinstance(v, (dict, list))]
        for name, figs in report.cameras.items():
            rows.append([name] + [figs.get(k) for k in keys])
        section = f"<h3>Stage {_e(report.name)} ({report.seconds:.2f} s)</h3>"
        if report.summary:
            section += "<p>" + "; ".join(f"{_e(k)}: {_fmt(v)}" for k, v in report.summary.items() if not isinstance(v, dict)) + "</p>"
        if rows:
            section += _table(["camera"] + keys, rows)
        if report.edges:
            section += "<h4>Pose-graph edges</h4>" + edge_table(report.edges, report.name)
        stage_parts.append(section)

    figures = "<div class='figs'>" + topdown_svg(result, result.initial_rig, "near-floor points, initial poses") + topdown_svg(
        result, result.rig, "near-floor points, refined poses"
    ) + "</div>"
    params = json.dumps({r.name: r.config for r in result.reports}, indent=2)
    return f"""<!doctype html><html><head><meta charset='utf-8'><title>rigcal report</title><style>{CSS}</style></head><body>
<h1>rigcal calibration report</h1>
<p class='sub'>input {_e(result.source)}{_started(result)} · stages {_e(' → '.join(result.stages))} · reference camera {_e(result.rig.reference)} · rigcal {_e(result.version)}</p>
<h2>Verdict</h2>{verdict}
<h2>Warnings</h2>{warnings}
<h2>Cameras</h2><p>Corrections are from the initial pose to the refined pose, in the world frame (+Y up, floor at y = 0).</p>{cameras}
<h2>Rig at a glance (seen from above: X right, Z down the page)</h2>{figures}
<h2>Residuals per camera pair</h2>{residual_histograms(result)}
<h2>Stages</h2>{''.join(stage_parts)}
<h2>Parameters</h2><pre>{_e(params)}</pre>
</body></html>
"""

