"""Room layouts as lists of boxes (world +Y up, floor top face at y = 0, metres).

A layout is pure geometry plus where cameras go; :mod:`.raycast` turns the
boxes into meshes and :mod:`.cameras` turns the mounts into poses. Seeded
jitter moves the furniture by a few centimetres so seeds differ.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

WALL_HEIGHT = 2.6
WALL_THICKNESS = 0.1
BASEBOARD_HEIGHT = 0.08
BASEBOARD_DEPTH = 0.015


@dataclass(frozen=True)
class Box:
    """Axis-aligned box ``lo..hi``, optionally turned by ``yaw_deg`` about +Y around its centre."""

    label: str
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    yaw_deg: float = 0.0

    def to_json(self) -> dict:
        out = {"label": self.label, "min": [round(v, 4) for v in self.lo], "max": [round(v, 4) for v in self.hi]}
        if self.yaw_deg:
            out["yaw_deg"] = round(self.yaw_deg, 3)
        return out


def box(label: str, x: tuple[float, float], y: tuple[float, float], z: tuple[float, float], yaw_deg: float = 0.0) -> Box:
    return Box(label, (x[0], y[0], z[0]), (x[1], y[1], z[1]), yaw_deg)


def shell(x0: float, x1: float, z0: float, z1: float) -> list[Box]:
    """Floor, ceiling, four walls (outside ``x0..x1 × z0..z1``) and a baseboard along every wall."""
    t, h, bh, bd = WALL_THICKNESS, WALL_HEIGHT, BASEBOARD_HEIGHT, BASEBOARD_DEPTH
    return [
        box("floor", (x0 - t, x1 + t), (-0.05, 0.0), (z0 - t, z1 + t)),
        box("ceiling", (x0 - t, x1 + t), (h, h + 0.05), (z0 - t, z1 + t)),
        box("wall", (x0 - t, x0), (0.0, h), (z0 - t, z1 + t)),
        box("wall", (x1, x1 + t), (0.0, h), (z0 - t, z1 + t)),
        box("wall", (x0, x1), (0.0, h), (z0 - t, z0)),
        box("wall", (x0, x1), (0.0, h), (z1, z1 + t)),
        box("baseboard", (x0, x0 + bd), (0.0, bh), (z0, z1)),
        box("baseboard", (x1 - bd, x1), (0.0, bh), (z0, z1)),
        box("baseboard", (x0 + bd, x1 - bd), (0.0, bh), (z0, z0 + bd)),
        box("baseboard", (x0 + bd, x1 - bd), (0.0, bh), (z1 - bd, z1)),
    ]


def table(cx: float, cz: float, sx: float = 1.4, sz: float = 0.8, height: float = 0.75, label: str = "table") -> list[Box]:
    """A top and four legs (5 cm square, inset 5 cm)."""
    top = box(label, (cx - sx / 2, cx + sx / 2), (height - 0.04, height), (cz - sz / 2, cz + sz / 2))
    legs = []
    for dx in (-1, 1):
        for dz in (-1, 1):
            lx, lz = cx + dx * (sx / 2 - 0.075), cz + dz * (sz / 2 - 0.075)
            legs.append(box(f"{label}-leg", (lx - 0.025, lx + 0.025), (0.0, height - 0.04), (lz - 0.025, lz + 0.025)))
    return [top, *legs]


def chair(cx: float, cz: float, back: str) -> list[Box]:
    """A 0.45 m square chair (seat at 0.47 m, four legs) with a backrest on side ``back`` ("+x", "-z", ...)."""
    parts = table(cx, cz, 0.45, 0.45, 0.47, label="chair")
    sign, axis = (1 if back[0] == "+" else -1), back[1]
    off = sign * 0.205
    if axis == "x":
        parts.append(box("chair-back", (cx + off - 0.02, cx + off + 0.02), (0.47, 0.9), (cz - 0.225, cz + 0.225)))
    else:
        parts.append(box("chair-back", (cx - 0.225, cx + 0.225), (0.47, 0.9), (cz + off - 0.02, cz + off + 0.02)))
    return parts


def sofa(x0: float, x1: float, z_wall: float, depth: float = 0.9) -> list[Box]:
    """Sofa against a wall at ``z_wall`` (facing -z): plinth on the floor, seat, back and arms."""
    zb, zf = z_wall - 0.03 - depth, z_wall - 0.03
    return [
        box("sofa", (x0, x1), (0.0, 0.42), (zb, zf)),
        box("sofa-back", (x0, x1), (0.42, 0.85), (zf - 0.22, zf)),
        box("sofa-arm", (x0, x0 + 0.2), (0.42, 0.62), (zb, zf - 0.22)),
        box("sofa-arm", (x1 - 0.2, x1), (0.42, 0.62), (zb, zf - 0.22)),
    ]


def furnished_room(rng: np.random.Generator) -> list[Box]:
    """6 × 5 m room: table, two chairs, sofa, cabinet, floor boxes and a pillar."""
    j = lambda s=0.08: float(rng.uniform(-s, s))  # noqa: E731 - seeded jitter in metres
    tx, tz = -0.3 + j(), 0.2 + j()
    boxes = shell(-3.0, 3.0, -2.5, 2.5)
    boxes += table(tx, tz)
    boxes += chair(tx - 0.35 + j(0.03), tz - 0.75 + j(0.03), back="-z")
    boxes += chair(tx + 1.05 + j(0.03), tz + 0.05 + j(0.03), back="+x")
    boxes += sofa(-1.1 + j(), 0.9 + j(), 2.5)
    cz = -0.2 + j()
    boxes.append(box("cabinet", (2.52, 2.97), (0.0, 0.9), (cz - 0.5, cz + 0.5)))
    boxes.append(box("pillar", (1.55, 1.9), (0.0, WALL_HEIGHT), (-0.2, 0.15)))
    for cx, cz, sx, sy, sz in ((-1.6, -1.3, 0.5, 0.3, 0.4), (0.3, -1.6, 0.4, 0.35, 0.3), (-2.2, 0.9, 0.35, 0.25, 0.35)):
        cx, cz = cx + j(), cz + j()
        boxes.append(box("floor-box", (cx - sx / 2, cx + sx / 2), (0.0, sy), (cz - sz / 2, cz + sz / 2), yaw_deg=float(rng.uniform(-40, 40))))
    return boxes


def bare_room(rng: np.random.Generator) -> list[Box]:  # noqa: ARG001 - same signature as the others
    """6 × 5 m room with only floor, ceiling, walls and baseboards."""
    return shell(-3.0, 3.0, -2.5, 2.5)


CORRIDOR_X = (-1.2, 1.2)
CORRIDOR_Z = (0.0, 14.0)


def corridor(rng: np.random.Generator) -> list[Box]:
    """2.4 × 14 m corridor with a bench, a radiator, a cabinet, a planter and two boxes."""
    j = lambda s=0.1: float(rng.uniform(-s, s))  # noqa: E731
    boxes = shell(*CORRIDOR_X, *CORRIDOR_Z)
    bz = 3.0 + j()
    boxes += table(-0.98 + j(0.02), bz, sx=0.4, sz=1.6, height=0.45, label="bench")
    rz = 6.8 + j()
    boxes.append(box("radiator", (1.1, 1.185), (0.15, 0.75), (rz - 0.6, rz + 0.6)))
    cz = 10.2 + j()
    boxes.append(box("cabinet", (-1.185, -0.8), (0.0, 1.1), (cz - 0.45, cz + 0.45)))
    pz = 12.4 + j()
    boxes.append(box("planter", (0.75, 1.1), (0.0, 0.5), (pz - 0.17, pz + 0.17)))
    for x, z, s in ((0.5, 4.9, 0.4), (-0.6, 8.4, 0.35)):
        x, z = x + j(), z + j()
        boxes.append(box("floor-box", (x - s / 2, x + s / 2), (0.0, s * 0.8), (z - s / 2, z + s / 2), yaw_deg=float(rng.uniform(-40, 40))))
    return boxes
