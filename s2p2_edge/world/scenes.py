"""Seeded generators of the scenes a wheelchair meets: rooms, corridors, plazas and sidewalks.

Each generator takes a ``numpy.random.Generator`` and returns a
:class:`~s2p2_edge.world.scene.World`; the same generator state gives an equal
world. Everything is in the world frame, metres and radians; colours are BGR in
[0, 1]. Objects are placed by rejection sampling so that free passages of
wheelchair width remain between them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Sequence, cast

import numpy as np

from .scene import World
from .shapes import Box, Cylinder, FloorRegion, Obstacle

SCENE_KINDS = ("indoor_room", "corridor", "plaza", "sidewalk", "clutter")

WALL_COLOURS = [
    (0.80, 0.86, 0.90),
    (0.88, 0.88, 0.86),
    (0.70, 0.80, 0.85),
    (0.86, 0.80, 0.72),
    (0.78, 0.78, 0.78),
    (0.72, 0.84, 0.80),
]
INDOOR_FLOORS = [
    ("tiles", (0.70, 0.74, 0.76), 0.5),
    ("tiles", (0.62, 0.68, 0.74), 0.3),
    ("wood", (0.30, 0.45, 0.60), 0.15),
    ("wood", (0.40, 0.55, 0.68), 0.12),
    ("carpet", (0.50, 0.42, 0.38), 0.3),
    ("carpet", (0.45, 0.48, 0.50), 0.3),
    ("lino", (0.60, 0.66, 0.62), 0.6),
    ("concrete", (0.62, 0.63, 0.64), 1.2),
]
FURNITURE_COLOURS = [
    (0.25, 0.35, 0.48),
    (0.20, 0.28, 0.38),
    (0.85, 0.85, 0.85),
    (0.35, 0.35, 0.38),
    (0.55, 0.30, 0.20),
    (0.25, 0.25, 0.60),
    (0.30, 0.55, 0.35),
    (0.62, 0.66, 0.70),
]
PAVING = [
    ("paving", (0.55, 0.58, 0.60), 0.24),
    ("paving", (0.35, 0.42, 0.62), 0.2),
    ("concrete", (0.66, 0.68, 0.70), 1.5),
    ("tiles", (0.62, 0.64, 0.66), 0.6),
    ("paving", (0.48, 0.50, 0.52), 0.3),
]
SKIES = [(0.90, 0.72, 0.45), (0.82, 0.80, 0.78), (0.92, 0.82, 0.65), (0.95, 0.70, 0.40)]
BUILDING_COLOURS = [(0.62, 0.68, 0.72), (0.45, 0.52, 0.65), (0.70, 0.70, 0.68), (0.35, 0.40, 0.50), (0.55, 0.60, 0.58)]
GRASS = (0.22, 0.50, 0.32)
ASPHALT = (0.30, 0.31, 0.32)
KERB = (0.70, 0.72, 0.73)

#: Kinds that other objects may stand right against.
WALL_KINDS = ("wall", "building", "kerb", "hedge")

#: Height range in metres of the small ground anomalies that must be labelled obstacle.
ANOMALY_HEIGHT_M = (0.05, 0.20)


@dataclass
class _Builder:
    """Collects a scene's parts and places objects so they keep clear of each other."""

    rng: np.random.Generator
    objects: list = field(default_factory=list)
    regions: list = field(default_factory=list)
    keep_out: list = field(default_factory=list)  # boxes nothing may overlap (door approaches, passages)

    def pick(self, options):
        return options[int(self.rng.integers(len(options)))]

    def add(self, *objs: Obstacle) -> None:
        self.objects.extend(objs)

    def fits(
        self,
        obj: Obstacle,
        gap: float,
        inside: FloorRegion | None = None,
        wall_gap: float | None = None,
        drivable_only: bool = False,
    ) -> bool:
        """Whether ``obj`` lies inside ``inside`` and keeps ``gap`` metres from everything placed.

        Walls, buildings, kerbs and hedges need only ``wall_gap`` (default ``gap``);
        ``drivable_only`` also asks that the whole footprint stands on drivable ground.
        """
        samples = _outline(obj)
        if inside is not None and not inside.contains(samples).all():
            return False
        if drivable_only and not self.drivable(samples).all():
            return False
        if any(_overlap(obj, samples, other, 0.0) for other in self.keep_out):
            return False
        wall_gap = gap if wall_gap is None else wall_gap
        return not any(
            _overlap(obj, samples, other, wall_gap if other.kind in WALL_KINDS else gap) for other in self.objects
        )

    def try_add(self, obj: Obstacle, gap: float, inside: FloorRegion | None = None, **kw) -> bool:
        """Add ``obj`` if it :meth:`fits`; report success."""
        if not self.fits(obj, gap, inside, **kw):
            return False
        self.objects.append(obj)
        return True

    def drivable(self, points: np.ndarray) -> np.ndarray:
        """Drivable flag of the topmost region at each point (the base ground is never drivable here)."""
        out = np.zeros(len(points), dtype=bool)
        for region in self.regions:
            inside = region.contains(points)
            out[inside] = region.drivable
        return out

    def scatter(self, make, count: int, gap: float, inside: FloorRegion, tries: int = 30, **kw) -> int:
        """Place up to ``count`` objects from ``make(x, y)`` at uniform random spots of ``inside``."""
        placed = 0
        for _ in range(count):
            for _ in range(tries):
                lx = self.rng.uniform(-inside.length / 2, inside.length / 2)
                ly = self.rng.uniform(-inside.width / 2, inside.width / 2)
                x, y = _region_point(inside, lx, ly)
                if self.try_add(make(x, y), gap, inside, **kw):
                    placed += 1
                    break
        return placed

    def anomaly(self, x: float, y: float) -> Obstacle:
        """A small object on the ground (5-20 cm high): a brick, a bag, debris, a cable cover."""
        h = float(self.rng.uniform(*ANOMALY_HEIGHT_M))
        col = self.pick(
            [
                (0.25, 0.30, 0.55),
                (0.15, 0.15, 0.15),
                (0.55, 0.55, 0.50),
                (0.20, 0.50, 0.70),
                (0.70, 0.30, 0.25),
                (0.35, 0.60, 0.75),
            ]
        )
        if self.rng.random() < 0.35:
            return Cylinder(x, y, float(self.rng.uniform(0.05, 0.25)), h, col, "anomaly")
        return Box(
            x,
            y,
            float(self.rng.uniform(0.12, 0.6)),
            float(self.rng.uniform(0.08, 0.4)),
            h,
            float(self.rng.uniform(-math.pi, math.pi)),
            col,
            "anomaly",
        )

    def person(self, x: float, y: float) -> Cylinder:
        """A standing person: 0.2-0.3 m radius, 1.5-1.9 m tall, in clothing colours."""
        col = self.pick(
            [
                (0.15, 0.15, 0.18),
                (0.45, 0.25, 0.20),
                (0.20, 0.30, 0.55),
                (0.70, 0.70, 0.72),
                (0.25, 0.45, 0.30),
                (0.15, 0.20, 0.60),
            ]
        )
        return Cylinder(x, y, float(self.rng.uniform(0.2, 0.3)), float(self.rng.uniform(1.5, 1.9)), col, "person")

    def cone(self, x: float, y: float) -> Cylinder:
        """A traffic cone or a bollard cover: 0.3-0.75 m high, orange or red."""
        col = self.pick([(0.10, 0.40, 0.95), (0.15, 0.25, 0.85), (0.10, 0.55, 0.95)])
        return Cylinder(x, y, float(self.rng.uniform(0.12, 0.2)), float(self.rng.uniform(0.3, 0.75)), col, "cone")

    def brick_row(self, x: float, y: float) -> Box:
        """A row of bricks or a low barrier across the way: 0.6-2.5 m long, 6-15 cm high."""
        col = self.pick([(0.25, 0.30, 0.65), (0.30, 0.35, 0.55), (0.55, 0.55, 0.52), (0.20, 0.25, 0.45)])
        return Box(
            x,
            y,
            float(self.rng.uniform(0.6, 2.5)),
            float(self.rng.uniform(0.1, 0.25)),
            float(self.rng.uniform(0.06, 0.15)),
            float(self.rng.uniform(-math.pi, math.pi)),
            col,
            "anomaly",
        )


def _region_point(region: FloorRegion, lx: float, ly: float) -> tuple[float, float]:
    c, s = math.cos(region.yaw), math.sin(region.yaw)
    return region.x + c * lx - s * ly, region.y + s * lx + c * ly


def _outline(obj: Obstacle, step: float = 0.05) -> np.ndarray:
    """Points along a footprint's outline, plus its centre (world frame)."""
    if isinstance(obj, Cylinder):
        n = max(int(2 * math.pi * obj.radius / step), 8)
        a = np.linspace(0, 2 * math.pi, n, endpoint=False)
        return np.concatenate([np.c_[obj.x + obj.radius * np.cos(a), obj.y + obj.radius * np.sin(a)], [[obj.x, obj.y]]])
    fp = obj.footprint()
    pts = [np.array([[obj.x, obj.y]])]
    for i in range(4):
        a, b = fp[i], fp[(i + 1) % 4]
        n = max(int(np.linalg.norm(b - a) / step), 1)
        pts.append(a + np.linspace(0, 1, n, endpoint=False)[:, None] * (b - a))
    return np.concatenate(pts)


def _overlap(obj: Obstacle, samples: np.ndarray, other: Obstacle, gap: float) -> bool:
    """Whether two footprints come nearer than ``gap`` (checked both ways on outline samples)."""
    if math.hypot(obj.x - other.x, obj.y - other.y) > obj.bounding_radius + other.bounding_radius + gap + 0.1:
        return False
    return bool(other.distance(samples).min() < gap or obj.distance(_outline(other)).min() < gap)


def _walls(
    x0: float,
    y0: float,
    x1: float,
    y1: float,
    thickness: float,
    height: float,
    colour,
    doors: Sequence[tuple[float, float]] = (),
    kind: str = "wall",
) -> list[Box]:
    """Wall segments from (x0, y0) to (x1, y1) (centre line), with door openings (distance along, width).

    Segments are extended by half the thickness at the wall's ends so corners close.
    """
    length = math.hypot(x1 - x0, y1 - y0)
    yaw = math.atan2(y1 - y0, x1 - x0)
    ux, uy = (x1 - x0) / length, (y1 - y0) / length
    cuts = sorted((s - w / 2, s + w / 2) for s, w in doors)
    start, segments = -thickness / 2, []
    for a, b in cuts + [(length + thickness / 2, None)]:
        if a - start > 0.02:
            mid = (start + a) / 2
            segments.append(Box(x0 + ux * mid, y0 + uy * mid, a - start, thickness, height, yaw, colour, kind))
        start = b if b is not None else start
    return segments


def _rect_walls(cx, cy, lx, ly, thickness, height, colour, doors_by_side=None) -> list[Box]:
    """Four walls around a rectangle (inner size lx x ly centred at cx, cy); sides 0..3 = +y, -y, +x, -x."""
    doors_by_side = doors_by_side or {}
    hx, hy = lx / 2 + thickness / 2, ly / 2 + thickness / 2
    sides = [
        (cx - hx, cy + hy, cx + hx, cy + hy),
        (cx - hx, cy - hy, cx + hx, cy - hy),
        (cx + hx, cy - hy, cx + hx, cy + hy),
        (cx - hx, cy - hy, cx - hx, cy + hy),
    ]
    out = []
    for i, (a, b, c, d) in enumerate(sides):
        # Door positions are given from the inner corner; the centre line starts half a wall earlier.
        doors = [(s + thickness / 2, w) for s, w in doors_by_side.get(i, [])]
        out += _walls(a, b, c, d, thickness, height, colour, doors)
    return out


def _indoor_light(rng) -> tuple[float, float, float]:
    d = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), 1.0])
    return cast("tuple[float, float, float]", tuple(float(v) for v in d / np.linalg.norm(d)))  # d is (3,)


def _sun(rng) -> tuple[float, float, float]:
    el, az = rng.uniform(math.radians(25), math.radians(70)), rng.uniform(-math.pi, math.pi)
    return (math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el))


def _furniture_against(b: _Builder, room: FloorRegion, count: int, colour_choices) -> None:
    """Cabinets, shelves, sofas and desks placed against the inside of ``room``'s walls."""
    for _ in range(count):
        for _ in range(20):
            kind = b.pick(["cabinet", "shelf", "sofa", "desk", "radiator"])
            length = float(b.rng.uniform(0.6, 2.0))
            depth, height = {
                "cabinet": (0.5, 0.9),
                "shelf": (0.35, 1.9),
                "sofa": (0.85, 0.8),
                "desk": (0.7, 0.75),
                "radiator": (0.12, 0.6),
            }[kind]
            height *= float(b.rng.uniform(0.9, 1.1))
            side = int(b.rng.integers(4))
            along_x = side < 2
            span = room.length if along_x else room.width
            s = float(b.rng.uniform(-span / 2 + length / 2, span / 2 - length / 2)) if span > length else 0.0
            off = (room.width if along_x else room.length) / 2 - depth / 2 - 0.02
            sign = 1.0 if side in (0, 2) else -1.0
            x, y = (room.x + s, room.y + sign * off) if along_x else (room.x + sign * off, room.y + s)
            obj = Box(x, y, length, depth, height, 0.0 if along_x else math.pi / 2, b.pick(colour_choices), "furniture")
            if b.try_add(obj, 0.05, room, wall_gap=0.0):
                break


def _door_approaches(b: _Builder, walls_doors) -> None:
    """Keep-out boxes 1.4 m deep on both sides of each door opening: (x, y, width, yaw)."""
    for x, y, w, yaw in walls_doors:
        b.keep_out.append(Box(x, y, w + 0.3, 2.8, 1.0, yaw, (0, 0, 0), "keep_out"))


# --------------------------------------------------------------------------- indoor


def indoor_room(rng: np.random.Generator) -> World:
    """A furnished room with one to three doors, inside a hall (seen through the doors) with a ceiling."""
    b = _Builder(rng)
    lx, ly = float(rng.uniform(5.0, 10.0)), float(rng.uniform(4.0, 8.0))
    hc, t = float(rng.uniform(2.5, 3.1)), 0.12
    margin = float(rng.uniform(2.0, 3.5))
    wall_col = b.pick(WALL_COLOURS)
    doors_by_side, approaches = {}, []
    for side in rng.choice(4, size=int(rng.integers(1, 4)), replace=False):
        side = int(side)
        span = lx if side < 2 else ly
        w = float(rng.uniform(0.85, 1.2))
        s = float(rng.uniform(0.6 + w / 2, span - 0.6 - w / 2))
        doors_by_side[side] = [(s, w)]
        if side < 2:
            approaches.append((-lx / 2 + s, (1 if side == 0 else -1) * (ly / 2 + t / 2), w, 0.0))
        else:
            approaches.append(((1 if side == 2 else -1) * (lx / 2 + t / 2), -ly / 2 + s, w, math.pi / 2))
    b.add(*_rect_walls(0.0, 0.0, lx, ly, t, hc, wall_col, doors_by_side))
    hall_x, hall_y = lx + 2 * (margin + t), ly + 2 * (margin + t)
    b.add(*_rect_walls(0.0, 0.0, hall_x, hall_y, t, hc, b.pick(WALL_COLOURS)))
    _door_approaches(b, approaches)

    tex, col, scale = b.pick(INDOOR_FLOORS)
    htex, hcol, hscale = b.pick(INDOOR_FLOORS)
    hall = FloorRegion(0.0, 0.0, hall_x, hall_y, True, htex, hcol, hscale)
    room = FloorRegion(0.0, 0.0, lx + t, ly + t, True, tex, col, scale)
    b.regions += [hall, room]
    inner = FloorRegion(0.0, 0.0, lx, ly, True)
    if rng.random() < 0.5:  # a rug: drivable, another texture
        b.regions.append(
            FloorRegion(
                float(rng.uniform(-1, 1)),
                float(rng.uniform(-1, 1)),
                float(rng.uniform(1.5, 3.0)),
                float(rng.uniform(1.2, 2.2)),
                True,
                "carpet",
                b.pick(FURNITURE_COLOURS),
                0.2,
            )
        )

    _furniture_against(b, inner, int(rng.integers(2, 6)), FURNITURE_COLOURS)

    def table(x, y):
        return Box(
            x,
            y,
            float(rng.uniform(0.8, 1.6)),
            float(rng.uniform(0.6, 1.0)),
            float(rng.uniform(0.72, 0.78)),
            float(rng.choice([0.0, math.pi / 2])),
            b.pick(FURNITURE_COLOURS),
            "furniture",
        )

    b.scatter(table, int(rng.integers(0, 3)), 0.9, inner)

    def chair(x, y):
        return Box(
            x,
            y,
            0.45,
            0.45,
            float(rng.uniform(0.45, 0.9)),
            float(rng.uniform(-math.pi, math.pi)),
            b.pick(FURNITURE_COLOURS),
            "furniture",
        )

    b.scatter(chair, int(rng.integers(0, 4)), 0.8, inner)

    def round_thing(x, y):
        return Cylinder(
            x,
            y,
            float(rng.uniform(0.12, 0.3)),
            float(rng.uniform(0.3, 1.1)),
            b.pick(FURNITURE_COLOURS),
            "furniture",
        )

    b.scatter(round_thing, int(rng.integers(1, 4)), 0.8, inner)
    b.scatter(b.anomaly, int(rng.integers(1, 3)), 0.8, inner, drivable_only=True)
    hall_inner = FloorRegion(0.0, 0.0, hall_x, hall_y, True)
    b.scatter(round_thing, int(rng.integers(1, 4)), 0.8, hall_inner)

    base = FloorRegion(0.0, 0.0, math.inf, math.inf, False, "concrete", (0.5, 0.5, 0.5), 1.0)
    return World(
        "indoor_room",
        (-hall_x / 2, -hall_y / 2, hall_x / 2, hall_y / 2),
        base,
        tuple(b.regions),
        tuple(b.objects),
        ceiling_height=hc,
        light_direction=_indoor_light(rng),
        spawn=(inner,),
    )


def corridor(rng: np.random.Generator) -> World:
    """A long corridor with doors on both sides into rooms, benches, bins and the odd trolley."""
    b = _Builder(rng)
    length, w = float(rng.uniform(16.0, 30.0)), float(rng.uniform(1.6, 2.8))
    hc, t, depth = float(rng.uniform(2.4, 3.0)), 0.12, float(rng.uniform(2.5, 4.0))
    wall_col = b.pick(WALL_COLOURS)
    half_w = w / 2
    for sign in (1.0, -1.0):
        doors, s = [], float(rng.uniform(1.0, 3.0))
        while s < length - 1.5:
            dw = float(rng.uniform(0.85, 1.2))
            if rng.random() < 0.65:
                doors.append((s, dw))
                b.keep_out.append(
                    Box(-length / 2 + s, sign * (half_w + t / 2), dw + 0.3, 2.8, 1.0, 0.0, (0, 0, 0), "keep_out")
                )
            s += float(rng.uniform(2.5, 6.0))
        y = sign * (half_w + t / 2)
        b.add(*_walls(-length / 2, y, length / 2, y, t, hc, wall_col, doors))
        # Partition walls between side rooms, midway between neighbouring doors.
        for (s0, w0), (s1, w1) in zip(doors, doors[1:]):
            if rng.random() < 0.7 and s1 - s0 > w0 / 2 + w1 / 2 + 0.6:
                xp = -length / 2 + (s0 + s1) / 2
                y0, y1 = sign * (half_w + t), sign * (half_w + t + depth)
                b.add(Box(xp, (y0 + y1) / 2, t, depth, hc, 0.0, wall_col, "wall"))
    total_w = w + 2 * (t + depth)
    b.add(*_rect_walls(0.0, 0.0, length, total_w, t, hc, b.pick(WALL_COLOURS)))

    tex, col, scale = b.pick(INDOOR_FLOORS)
    rtex, rcol, rscale = b.pick(INDOOR_FLOORS)
    b.regions += [
        FloorRegion(0.0, 0.0, length, total_w, True, rtex, rcol, rscale),
        FloorRegion(0.0, 0.0, length, w + t, True, tex, col, scale),
    ]
    inner = FloorRegion(0.0, 0.0, length, w, True)
    # Along the walls: benches, bins, extinguishers, radiators, plants, leaving >= 0.9 m of passage.
    room_depth = min((w - 0.9) / 2, 0.5)
    if room_depth > 0.1:
        for _ in range(int(rng.integers(2, 7))):
            for _ in range(20):
                sign = 1.0 if rng.random() < 0.5 else -1.0
                x = float(rng.uniform(-length / 2 + 0.5, length / 2 - 0.5))
                if rng.random() < 0.5:
                    dep = float(rng.uniform(0.1, room_depth))
                    obj: Box | Cylinder = Box(
                        x,
                        sign * (half_w - dep / 2 - 0.01),
                        float(rng.uniform(0.5, 1.8)),
                        dep,
                        float(rng.uniform(0.45, 1.2)),
                        0.0,
                        b.pick(FURNITURE_COLOURS),
                        "furniture",
                    )
                else:
                    r = float(rng.uniform(0.08, max(room_depth / 2, 0.09)))
                    obj = Cylinder(
                        x,
                        sign * (half_w - r - 0.01),
                        r,
                        float(rng.uniform(0.4, 1.2)),
                        b.pick(FURNITURE_COLOURS + [(0.1, 0.1, 0.75)]),
                        "furniture",
                    )
                if b.try_add(obj, 0.3, inner, wall_gap=0.0):
                    break
    if w > 2.2 and rng.random() < 0.5:  # a trolley or wet-floor sign in the middle, passable on one side

        def cart(x, y):
            return Box(
                x,
                float(rng.uniform(-0.15, 0.15)) * w,
                float(rng.uniform(0.3, 1.0)),
                float(rng.uniform(0.3, 0.6)),
                float(rng.uniform(0.6, 1.0)),
                0.0,
                b.pick(FURNITURE_COLOURS),
                "furniture",
            )

        b.scatter(cart, 1, 0.85, inner)
    b.scatter(b.anomaly, int(rng.integers(1, 3)), 0.8, inner, drivable_only=True)
    for sign in (1.0, -1.0):  # something in the side rooms, seen through the doors
        side = FloorRegion(0.0, sign * (half_w + t + depth / 2), length, depth, True)
        _furniture_against(b, side, int(rng.integers(1, 4)), FURNITURE_COLOURS)

    base = FloorRegion(0.0, 0.0, math.inf, math.inf, False, "concrete", (0.5, 0.5, 0.5), 1.0)
    return World(
        "corridor",
        (-length / 2, -total_w / 2, length / 2, total_w / 2),
        base,
        tuple(b.regions),
        tuple(b.objects),
        ceiling_height=hc,
        light_direction=_indoor_light(rng),
        spawn=(inner,),
    )


# --------------------------------------------------------------------------- outdoor


def _tree(b: _Builder, x: float, y: float) -> Cylinder:
    return Cylinder(x, y, float(b.rng.uniform(0.1, 0.25)), float(b.rng.uniform(3.0, 5.0)), (0.18, 0.25, 0.32), "tree")


def _buildings_along(b: _Builder, x0: float, y0: float, x1: float, y1: float, outward: tuple[float, float]) -> None:
    """A row of building blocks whose facades stand on the line (x0, y0)-(x1, y1), extending ``outward``."""
    length = math.hypot(x1 - x0, y1 - y0)
    yaw = math.atan2(y1 - y0, x1 - x0)
    s = 0.0
    while s < length:
        bl = min(float(b.rng.uniform(8.0, 20.0)), length - s)
        depth = float(b.rng.uniform(8.0, 14.0))
        mid = s + bl / 2
        cx = x0 + (x1 - x0) * mid / length + outward[0] * depth / 2
        cy = y0 + (y1 - y0) * mid / length + outward[1] * depth / 2
        b.add(Box(cx, cy, bl, depth, float(b.rng.uniform(6.0, 18.0)), yaw, b.pick(BUILDING_COLOURS), "building"))
        s += bl


def plaza(rng: np.random.Generator) -> World:
    """An open paved square with grass, trees, bollards, lamp posts, benches, planters and small anomalies."""
    b = _Builder(rng)
    sx, sy = float(rng.uniform(16.0, 30.0)), float(rng.uniform(16.0, 30.0))
    tex, col, scale = b.pick(PAVING)
    square = FloorRegion(0.0, 0.0, sx, sy, True, tex, col, scale)
    b.regions.append(square)
    road_w = float(rng.uniform(6.0, 9.0))
    sides = [
        ((-sx / 2, sy / 2), (sx / 2, sy / 2), (0, 1)),
        ((-sx / 2, -sy / 2), (sx / 2, -sy / 2), (0, -1)),
        ((sx / 2, -sy / 2), (sx / 2, sy / 2), (1, 0)),
        ((-sx / 2, -sy / 2), (-sx / 2, sy / 2), (-1, 0)),
    ]
    kerb_h = float(rng.uniform(0.1, 0.16))
    for (x0, y0), (x1, y1), out in sides:
        along_x = out[1] != 0
        if rng.random() < 0.5:
            _buildings_along(b, x0, y0, x1, y1, out)
        else:  # a kerb, then a road, then buildings across it
            n = sx if along_x else sy
            kx, ky = (x0 + x1) / 2 + out[0] * 0.075, (y0 + y1) / 2 + out[1] * 0.075
            b.add(Box(kx, ky, n if along_x else 0.15, 0.15 if along_x else n, kerb_h, 0.0, KERB, "kerb"))
            rx, ry = (x0 + x1) / 2 + out[0] * (0.15 + road_w / 2), (y0 + y1) / 2 + out[1] * (0.15 + road_w / 2)
            b.regions.append(
                FloorRegion(
                    rx, ry, n + 2 * road_w, road_w, False, "road", ASPHALT, 1.0, 0.0 if along_x else math.pi / 2
                )
            )
            off = 0.15 + road_w + 2.0
            _buildings_along(b, x0 + out[0] * off, y0 + out[1] * off, x1 + out[0] * off, y1 + out[1] * off, out)
    inner = FloorRegion(0.0, 0.0, sx - 1.0, sy - 1.0, True)
    for _ in range(int(rng.integers(1, 5))):  # grass patches, some with a tree
        gl, gw = float(rng.uniform(2.0, 6.0)), float(rng.uniform(1.5, 4.0))
        gx = float(rng.uniform(-sx / 2 + gl / 2 + 1, sx / 2 - gl / 2 - 1))
        gy = float(rng.uniform(-sy / 2 + gw / 2 + 1, sy / 2 - gw / 2 - 1))
        b.regions.append(FloorRegion(gx, gy, gl, gw, False, "grass", GRASS, 0.3))
        if rng.random() < 0.7:
            b.add(_tree(b, gx, gy))
    if rng.random() < 0.4:  # a fountain basin
        b.scatter(
            lambda x, y: Cylinder(
                x, y, float(rng.uniform(1.2, 2.5)), float(rng.uniform(0.4, 0.7)), (0.7, 0.72, 0.72), "fountain"
            ),
            1,
            1.5,
            inner,
        )
    for _ in range(int(rng.integers(1, 3))):  # a row of bollards
        x, y = float(rng.uniform(-sx / 3, sx / 3)), float(rng.uniform(-sy / 3, sy / 3))
        ang, step = float(rng.uniform(-math.pi, math.pi)), float(rng.uniform(1.2, 2.0))
        h, r = float(rng.uniform(0.8, 1.0)), float(rng.uniform(0.06, 0.12))
        bcol = b.pick([(0.2, 0.2, 0.2), (0.15, 0.6, 0.75), (0.55, 0.55, 0.55)])
        for k in range(int(rng.integers(3, 8))):
            b.try_add(
                Cylinder(x + k * step * math.cos(ang), y + k * step * math.sin(ang), r, h, bcol, "post"), 0.9, inner
            )
    b.scatter(
        lambda x, y: Cylinder(x, y, 0.07, float(rng.uniform(4.0, 5.5)), (0.3, 0.3, 0.3), "post"),
        int(rng.integers(3, 7)),
        1.0,
        inner,
    )
    b.scatter(
        lambda x, y: Box(
            x,
            y,
            float(rng.uniform(1.4, 2.0)),
            0.5,
            0.45,
            float(rng.uniform(-math.pi, math.pi)),
            b.pick([(0.2, 0.35, 0.5), (0.3, 0.3, 0.3)]),
            "furniture",
        ),
        int(rng.integers(1, 5)),
        1.0,
        inner,
    )
    b.scatter(
        lambda x, y: Box(
            x,
            y,
            float(rng.uniform(0.8, 2.0)),
            float(rng.uniform(0.6, 1.2)),
            float(rng.uniform(0.4, 0.8)),
            float(rng.choice([0.0, math.pi / 2])),
            (0.55, 0.58, 0.6),
            "planter",
        ),
        int(rng.integers(1, 4)),
        1.0,
        inner,
    )
    b.scatter(
        lambda x, y: Cylinder(x, y, float(rng.uniform(0.2, 0.3)), float(rng.uniform(0.8, 1.0)), (0.2, 0.4, 0.2), "bin"),
        int(rng.integers(0, 3)),
        1.0,
        inner,
    )
    b.scatter(b.anomaly, int(rng.integers(3, 9)), 0.8, inner, drivable_only=True)
    b.scatter(b.person, int(rng.integers(0, 4)), 0.9, inner)
    b.scatter(b.cone, int(rng.integers(0, 3)), 0.85, inner, drivable_only=True)

    base = FloorRegion(0.0, 0.0, math.inf, math.inf, False, "asphalt", ASPHALT, 1.0)
    m = road_w + 0.5
    return World(
        "plaza",
        (-sx / 2 - m, -sy / 2 - m, sx / 2 + m, sy / 2 + m),
        base,
        tuple(b.regions),
        tuple(b.objects),
        ceiling_height=None,
        sky_colour=b.pick(SKIES),
        light_direction=_sun(rng),
        spawn=(square,),
    )


def sidewalk(rng: np.random.Generator) -> World:
    """A sidewalk along x beside a kerb and a road, with a facade or a verge and hedge on the other side."""
    b = _Builder(rng)
    length, w = float(rng.uniform(30.0, 50.0)), float(rng.uniform(1.8, 4.0))
    road_w, kerb_h = float(rng.uniform(6.0, 9.0)), float(rng.uniform(0.1, 0.16))
    tex, col, scale = b.pick(PAVING)
    walk = FloorRegion(0.0, w / 2, length, w, True, tex, col, scale)
    far_walk = FloorRegion(0.0, -0.3 - road_w - w / 2, length, w, True, tex, col, scale)
    road = FloorRegion(0.0, -0.15 - road_w / 2, length + 40, road_w, False, "road", ASPHALT, 1.0)
    b.regions += [walk, far_walk, road]
    gaps = []
    if rng.random() < 0.4:  # a driveway: a gap in the kerb
        gx = float(rng.uniform(-length / 3, length / 3))
        gaps.append((gx + length / 2, 3.0))
    b.add(*_walls(-length / 2, -0.075, length / 2, -0.075, 0.15, kerb_h, KERB, gaps, kind="kerb"))
    b.add(Box(0.0, -0.15 - road_w - 0.075, length, 0.15, kerb_h, 0.0, KERB, "kerb"))
    _buildings_along(b, length / 2, -0.3 - road_w - w, -length / 2, -0.3 - road_w - w, (0, -1))
    verge = 0.0
    if rng.random() < 0.5:
        _buildings_along(b, -length / 2, w, length / 2, w, (0, 1))
    else:
        verge = float(rng.uniform(1.0, 3.0))
        b.regions.append(FloorRegion(0.0, w + verge / 2, length, verge, False, "grass", GRASS, 0.3))
        b.add(Box(0.0, w + verge + 0.3, length, 0.6, float(rng.uniform(1.0, 1.6)), 0.0, (0.15, 0.38, 0.2), "hedge"))
        _buildings_along(b, -length / 2, w + verge + 4.0, length / 2, w + verge + 4.0, (0, 1))
    # Parked cars along the kerb.
    for _ in range(int(rng.integers(0, 5))):
        b.scatter(
            lambda x, y: Box(
                x,
                -0.15 - 1.1,
                float(rng.uniform(3.8, 4.6)),
                1.8,
                float(rng.uniform(1.4, 1.6)),
                0.0,
                b.pick(FURNITURE_COLOURS),
                "vehicle",
            ),
            1,
            0.5,
            road,
            wall_gap=0.1,
        )
    # Street furniture in a band by the kerb (and by the facade when the sidewalk is wide).
    kerb_band = FloorRegion(0.0, 0.45, length - 1.0, 0.5, True)
    s = float(rng.uniform(-length / 2 + 2, -length / 2 + 10))
    while s < length / 2 - 1:
        b.try_add(Cylinder(s, 0.4, 0.08, float(rng.uniform(4.5, 6.0)), (0.3, 0.3, 0.3), "post"), 0.3, wall_gap=0.1)
        s += float(rng.uniform(12.0, 25.0))
    b.scatter(
        lambda x, y: Cylinder(x, y, 0.04, 2.5, (0.55, 0.55, 0.55), "post"),
        int(rng.integers(1, 4)),
        1.0,
        kerb_band,
        wall_gap=0.1,
    )
    b.scatter(
        lambda x, y: Cylinder(
            x, y, float(rng.uniform(0.06, 0.1)), float(rng.uniform(0.8, 1.0)), (0.2, 0.2, 0.2), "post"
        ),
        int(rng.integers(0, 5)),
        1.0,
        kerb_band,
        wall_gap=0.1,
    )
    for _ in range(int(rng.integers(0, 3))):  # trees in soil pits
        tx = float(rng.uniform(-length / 2 + 2, length / 2 - 2))
        if b.fits(Box(tx, 0.65, 1.0, 1.0, 0.3, 0.0, (0, 0, 0), "keep_out"), 0.8, wall_gap=0.1):
            b.regions.append(FloorRegion(tx, 0.65, 1.0, 1.0, False, "grass", (0.2, 0.3, 0.35), 0.2))
            b.add(_tree(b, tx, 0.65))
    if w > 2.6:
        facade_band = FloorRegion(0.0, w - 0.35, length - 1.0, 0.6, True)
        b.scatter(
            lambda x, y: Box(x, w - 0.3, float(rng.uniform(1.2, 1.8)), 0.5, 0.45, 0.0, (0.25, 0.35, 0.45), "furniture"),
            int(rng.integers(0, 3)),
            1.0,
            facade_band,
            wall_gap=0.0,
        )
        b.scatter(
            lambda x, y: Cylinder(x, y, 0.25, 0.9, (0.2, 0.4, 0.2), "bin"),
            int(rng.integers(0, 3)),
            1.0,
            facade_band,
            wall_gap=0.0,
        )
    inner = FloorRegion(0.0, w / 2, length - 1.0, w - 0.2, True)
    b.scatter(b.anomaly, int(rng.integers(2, 7)), 0.8, inner, drivable_only=True)
    b.scatter(b.person, int(rng.integers(0, 3)), 0.9, inner)
    b.scatter(b.cone, int(rng.integers(0, 2)), 0.85, inner, drivable_only=True)

    base = FloorRegion(0.0, 0.0, math.inf, math.inf, False, "asphalt", ASPHALT, 1.0)
    bounds = (-length / 2, -0.3 - road_w - w - 0.5, length / 2, w + verge + 1.5)
    return World(
        "sidewalk",
        bounds,
        base,
        tuple(b.regions),
        tuple(b.objects),
        ceiling_height=None,
        sky_colour=b.pick(SKIES),
        light_direction=_sun(rng),
        spawn=(walk,),
    )


def clutter(rng: np.random.Generator) -> World:
    """A paved campus walkway like the wheelchair's real frames: pillars, benches and a dense scatter of people,
    cones, bags, boxes, bottles and rows of bricks, spaced so that a wheelchair can always pass between them."""
    b = _Builder(rng)
    sx, sy = float(rng.uniform(14.0, 24.0)), float(rng.uniform(8.0, 16.0))
    tex, col, scale = b.pick(PAVING)
    walk = FloorRegion(0.0, 0.0, sx, sy, True, tex, col, scale)
    b.regions.append(walk)
    side = FloorRegion(0.0, sy / 2 + 2.0, sx, 4.0, False, "grass", GRASS, 0.3)
    b.regions.append(side)
    _buildings_along(b, -sx / 2, -sy / 2 - 0.3, sx / 2, -sy / 2 - 0.3, (0, -1))
    if rng.random() < 0.6:
        b.add(Box(0.0, sy / 2 + 4.3, sx, 0.6, float(rng.uniform(1.0, 1.6)), 0.0, (0.15, 0.38, 0.2), "hedge"))
    else:
        _buildings_along(b, -sx / 2, sy / 2 + 4.0, sx / 2, sy / 2 + 4.0, (0, 1))
    inner = FloorRegion(0.0, 0.0, sx - 1.0, sy - 1.0, True)
    if rng.random() < 0.6:  # a colonnade: square pillars in a row
        px, step = float(rng.uniform(-sx / 2 + 1.5, -sx / 2 + 4.0)), float(rng.uniform(3.0, 5.0))
        py, w = float(rng.uniform(-sy / 4, sy / 4)), float(rng.uniform(0.4, 0.8))
        pcol = b.pick([(0.85, 0.86, 0.86), (0.7, 0.72, 0.74)])
        while px < sx / 2 - 1.5:
            b.try_add(Box(px, py, w, w, float(rng.uniform(3.0, 4.5)), 0.0, pcol, "post"), 1.0, inner)
            px += step
    b.scatter(
        lambda x, y: Box(
            x,
            y,
            float(rng.uniform(1.4, 2.4)),
            float(rng.uniform(0.5, 0.8)),
            0.45,
            float(rng.choice([0.0, math.pi / 2])),
            b.pick([(0.75, 0.76, 0.76), (0.3, 0.3, 0.3)]),
            "furniture",
        ),
        int(rng.integers(0, 3)),
        1.0,
        inner,
    )
    b.scatter(b.person, int(rng.integers(0, 4)), 0.9, inner)
    b.scatter(b.cone, int(rng.integers(1, 6)), 0.85, inner, drivable_only=True)
    b.scatter(b.brick_row, int(rng.integers(1, 4)), 0.9, inner, drivable_only=True)
    b.scatter(b.anomaly, int(rng.integers(4, 12)), 0.85, inner, drivable_only=True)

    base = FloorRegion(0.0, 0.0, math.inf, math.inf, False, "asphalt", ASPHALT, 1.0)
    return World(
        "clutter",
        (-sx / 2 - 1.0, -sy / 2 - 1.0, sx / 2 + 1.0, sy / 2 + 6.0),
        base,
        tuple(b.regions),
        tuple(b.objects),
        ceiling_height=None,
        sky_colour=b.pick(SKIES),
        light_direction=_sun(rng),
        spawn=(walk,),
    )


#: Where :func:`objects_ahead` puts the first object: metres ahead of the robot, and at most this far to the side.
AHEAD_FIRST_M = (1.6, 3.2)
AHEAD_SIDE_M = 0.5


#: :func:`objects_ahead` first clears the walkway ahead of everything but walls: this far ahead and to each side.
AHEAD_CLEARED_M = (6.0, 1.8)
#: The gap (metres, surface to surface) it keeps between the objects it places and the others: room for the
#: chair (its costmap radius is 0.5 m) to pass between.
AHEAD_GAP_M = 1.1


def objects_ahead(world: World, pose, rng: np.random.Generator) -> World:
    """``world`` with one to three small objects in the way of a robot at ``pose`` (world frame), on a walkway
    cleared of the scene's own objects (walls and the like stay) up to 6 m ahead and 1.8 m to each side: the
    first 1.6-3.2 m straight ahead (within 0.5 m of its heading line), the others up to 3.6 m beyond it and
    1.2 m to the side: a cone, a bottle, a bag or brick, a box or a person, each on drivable ground with room
    to pass between. The goal right behind an object is the case a path straight to the goal fails and a path
    that bends passes: a wheelchair meeting something on the walkway (like the real frames' bottle, cones and
    stone)."""
    heading = np.array([math.cos(pose.theta), math.sin(pose.theta)])
    left = np.array([-heading[1], heading[0]])

    def in_the_way(obj: Obstacle) -> bool:
        offset = np.array([obj.x - pose.x, obj.y - pose.y])
        return (
            obj.kind not in WALL_KINDS
            and 0.0 < offset @ heading < AHEAD_CLEARED_M[0]
            and abs(offset @ left) < AHEAD_CLEARED_M[1]
        )

    b = _Builder(rng, objects=[o for o in world.objects if not in_the_way(o)], regions=list(world.regions))

    def bottle(x, y):
        return Cylinder(
            x,
            y,
            float(rng.uniform(0.03, 0.05)),
            float(rng.uniform(0.2, 0.35)),
            b.pick([(0.2, 0.6, 0.3), (0.7, 0.7, 0.75), (0.1, 0.5, 0.8)]),
            "anomaly",
        )

    def box(x, y):
        return Box(
            x,
            y,
            float(rng.uniform(0.3, 0.6)),
            float(rng.uniform(0.3, 0.6)),
            float(rng.uniform(0.25, 0.6)),
            float(rng.uniform(-math.pi, math.pi)),
            b.pick([(0.35, 0.5, 0.65), (0.3, 0.3, 0.3), (0.6, 0.6, 0.55)]),
            "box",
        )

    makers = (b.cone, bottle, b.anomaly, box, b.person)
    placed = 0
    for i in range(int(rng.integers(1, 4))):
        for _ in range(20):
            if i == 0:
                ahead, side = rng.uniform(*AHEAD_FIRST_M), rng.uniform(-AHEAD_SIDE_M, AHEAD_SIDE_M)
            else:
                ahead, side = AHEAD_FIRST_M[0] + rng.uniform(0.0, 3.6), rng.uniform(-1.2, 1.2)
            x, y = np.array([pose.x, pose.y]) + ahead * heading + side * left
            if b.try_add(b.pick(makers)(float(x), float(y)), AHEAD_GAP_M, drivable_only=True):
                placed += 1
                break
    return world if not placed else replace(world, objects=tuple(b.objects))


GENERATORS = {
    "indoor_room": indoor_room,
    "corridor": corridor,
    "plaza": plaza,
    "sidewalk": sidewalk,
    "clutter": clutter,
}


def make_scene(kind: str, rng: np.random.Generator | int) -> World:
    """A world of ``kind`` (one of :data:`SCENE_KINDS`) from ``rng`` (a Generator or a seed)."""
    if kind not in GENERATORS:
        raise ValueError(f"unknown scene kind {kind!r}; expected one of {SCENE_KINDS}")
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(rng)
    return GENERATORS[kind](rng)
