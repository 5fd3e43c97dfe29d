"""The embedded world's road map: lanes, lane connectors, roadblocks, intersections and lights.

Layers follow NAVSIM's drivable map (ROADBLOCK, LANE, LANE_CONNECTOR, INTERSECTION): lanes tile
their roadblock except for a kerb-side shoulder (``SHOULDER`` m beyond the outermost lane: drivable,
in no lane); lane connectors join lanes through an intersection and lie inside its polygon;
ROADBLOCK ∪ INTERSECTION is the drivable area. Every map is stored as JSON::

    {"format": "walt-map", "version": 1, "name": str,
     "lanes": [{"id": int, "roadblock": int, "connector": bool, "width": m, "speed_limit": m/s,
                "centerline": [[x, y], ...], "left_boundary": [[x, y], ...], "right_boundary": [...],
                "left": id|null, "right": id|null, "successors": [id], "predecessors": [id],
                "light": id|null, "turn": "left"|"straight"|"right"|null}],
     "roadblocks": [{"id": int, "lanes": [ids, left to right], "connector": bool,
                     "intersection": id|null, "polygon": [[x, y], ...]}],
     "intersections": [{"id": int, "polygon": [[x, y], ...]}],
     "lights": [{"id": int, "connectors": [ids], "plan": {"cycle": s, "start": s, "green": s, "yellow": s}}]}

Boundaries are stored explicitly so neighbouring lanes share their boundary points exactly.
Ids are integers, unique within a map; NAVSIM-format logs carry them as strings
(``roadblock_ids``) and lane-connector ids as integers (``traffic_lights``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
from shapely import STRtree
from shapely.geometry import Point, Polygon

from walt.data.synth.polyline import Polyline
from walt.utils.io import atomic_write_text

FORMAT_VERSION = 1
LAYERS = ("ROADBLOCK", "LANE", "LANE_CONNECTOR", "INTERSECTION")


@dataclass
class SignalPlan:
    """A fixed-time signal: green, then yellow, then red for the rest of the cycle."""

    cycle: float
    start: float  # time at which green begins (mod cycle)
    green: float
    yellow: float

    def state(self, t: float) -> str:
        u = (t - self.start) % self.cycle
        if u < self.green:
            return "green"
        return "yellow" if u < self.green + self.yellow else "red"

    @property
    def red(self) -> float:
        return self.cycle - self.green - self.yellow


@dataclass
class Lane:
    id: int
    roadblock: int
    centerline: Polyline
    left_boundary: np.ndarray
    right_boundary: np.ndarray
    width: float
    speed_limit: float
    left: int | None = None
    right: int | None = None
    successors: list[int] = field(default_factory=list)
    predecessors: list[int] = field(default_factory=list)
    connector: bool = False
    light: int | None = None
    turn: str | None = None

    @cached_property
    def polygon(self) -> Polygon:
        return Polygon(np.concatenate([self.left_boundary, self.right_boundary[::-1]]))


@dataclass
class Roadblock:
    id: int
    lanes: list[int]
    polygon: np.ndarray
    connector: bool = False
    intersection: int | None = None
    kerb: np.ndarray | None = None  # outer edge of the shoulder, while a map is built (not stored)


@dataclass
class Intersection:
    id: int
    polygon: np.ndarray


@dataclass
class TrafficLight:
    id: int
    connectors: list[int]
    plan: SignalPlan


class RoadMap:
    """All map objects of one embedded-world map, with shapely geometry on demand."""

    def __init__(self, name: str, lanes, roadblocks, intersections=(), lights=()):
        self.name = name
        self.lanes: dict[int, Lane] = {ln.id: ln for ln in lanes}
        self.roadblocks: dict[int, Roadblock] = {rb.id: rb for rb in roadblocks}
        self.intersections: dict[int, Intersection] = {i.id: i for i in intersections}
        self.lights: dict[int, TrafficLight] = {t.id: t for t in lights}

    # ------------------------------------------------------------------ geometry

    @cached_property
    def layers(self) -> dict[str, dict[int, Polygon]]:
        return {
            "ROADBLOCK": {i: Polygon(rb.polygon) for i, rb in self.roadblocks.items() if not rb.connector},
            "LANE": {i: ln.polygon for i, ln in self.lanes.items() if not ln.connector},
            "LANE_CONNECTOR": {i: ln.polygon for i, ln in self.lanes.items() if ln.connector},
            "INTERSECTION": {i: Polygon(x.polygon) for i, x in self.intersections.items()},
        }

    @cached_property
    def drivable_area(self):
        """ROADBLOCK ∪ INTERSECTION, the area NAVSIM's DAC asks the ego footprint to stay in."""
        from shapely.ops import unary_union

        return unary_union([*self.layers["ROADBLOCK"].values(), *self.layers["INTERSECTION"].values()])

    @cached_property
    def _lane_tree(self) -> tuple[STRtree, list[int]]:
        ids = list(self.lanes)
        return STRtree([self.lanes[i].polygon for i in ids]), ids

    def lanes_at(self, xy) -> list[int]:
        """Ids of the lanes and connectors whose polygon contains the point."""
        tree, ids = self._lane_tree
        return [ids[k] for k in tree.query(Point(float(xy[0]), float(xy[1])), predicate="intersects")]

    def light_state(self, connector: int, t: float) -> str:
        light = self.lanes[connector].light
        return "green" if light is None else self.lights[light].plan.state(t)

    # ------------------------------------------------------------------ routes

    def route_lane_ids(self, route: list[int]) -> list[int]:
        """Every lane and lane connector of the route's roadblocks (what NAVSIM's ONCOMING check uses)."""
        return [lane for rb in route for lane in self.roadblocks[rb].lanes]

    def route_centerline(self, start_lane: int, route: list[int], max_roadblocks: int = 30) -> list[int]:
        """Lane sequence from ``start_lane`` along successors that stay on the route."""
        on_route = set(route)
        seq = [start_lane]
        for _ in range(max_roadblocks):
            nxt = [s for s in self.lanes[seq[-1]].successors if self.lanes[s].roadblock in on_route]
            if not nxt:
                break
            seq.append(nxt[0])
        return seq

    def path(self, lane_ids: list[int]) -> Polyline:
        """The concatenated centerline of consecutive lanes."""
        pts = [self.lanes[lane_ids[0]].centerline.points]
        for lane in lane_ids[1:]:
            pts.append(self.lanes[lane].centerline.points[1:])
        return Polyline(np.concatenate(pts))

    # ------------------------------------------------------------------ I/O

    def transformed(self, pose: np.ndarray) -> RoadMap:
        """The map moved by the SE(2) transform ``pose`` = (x, y, yaw) (rotate, then translate)."""
        c, s = np.cos(pose[2]), np.sin(pose[2])
        rot = np.array([[c, -s], [s, c]])

        def tf(p):
            return np.asarray(p) @ rot.T + np.asarray(pose[:2])

        lanes = [
            Lane(
                ln.id,
                ln.roadblock,
                Polyline(tf(ln.centerline.points)),
                tf(ln.left_boundary),
                tf(ln.right_boundary),
                ln.width,
                ln.speed_limit,
                ln.left,
                ln.right,
                list(ln.successors),
                list(ln.predecessors),
                ln.connector,
                ln.light,
                ln.turn,
            )
            for ln in self.lanes.values()
        ]
        rbs = [
            Roadblock(r.id, list(r.lanes), tf(r.polygon), r.connector, r.intersection) for r in self.roadblocks.values()
        ]
        xs = [Intersection(i.id, tf(i.polygon)) for i in self.intersections.values()]
        return RoadMap(self.name, lanes, rbs, xs, list(self.lights.values()))

    def to_json(self) -> dict:
        r = lambda a: np.round(np.asarray(a), 4).tolist()  # noqa: E731
        return {
            "format": "walt-map",
            "version": FORMAT_VERSION,
            "name": self.name,
            "lanes": [
                {
                    "id": ln.id,
                    "roadblock": ln.roadblock,
                    "connector": ln.connector,
                    "width": ln.width,
                    "speed_limit": ln.speed_limit,
                    "centerline": r(ln.centerline.points),
                    "left_boundary": r(ln.left_boundary),
                    "right_boundary": r(ln.right_boundary),
                    "left": ln.left,
                    "right": ln.right,
                    "successors": ln.successors,
                    "predecessors": ln.predecessors,
                    "light": ln.light,
                    "turn": ln.turn,
                }
                for ln in self.lanes.values()
            ],
            "roadblocks": [
                {
                    "id": rb.id,
                    "lanes": rb.lanes,
                    "connector": rb.connector,
                    "intersection": rb.intersection,
                    "polygon": r(rb.polygon),
                }
                for rb in self.roadblocks.values()
            ],
            "intersections": [{"id": x.id, "polygon": r(x.polygon)} for x in self.intersections.values()],
            "lights": [
                {
                    "id": t.id,
                    "connectors": t.connectors,
                    "plan": {
                        "cycle": t.plan.cycle,
                        "start": t.plan.start,
                        "green": t.plan.green,
                        "yellow": t.plan.yellow,
                    },
                }
                for t in self.lights.values()
            ],
        }

    @classmethod
    def from_json(cls, data: dict) -> RoadMap:
        if data.get("format") != "walt-map" or data.get("version") != FORMAT_VERSION:
            raise ValueError(f"not a walt-map v{FORMAT_VERSION} document")
        lanes = [
            Lane(
                d["id"],
                d["roadblock"],
                Polyline(np.array(d["centerline"])),
                np.array(d["left_boundary"]),
                np.array(d["right_boundary"]),
                d["width"],
                d["speed_limit"],
                d["left"],
                d["right"],
                list(d["successors"]),
                list(d["predecessors"]),
                d["connector"],
                d["light"],
                d["turn"],
            )
            for d in data["lanes"]
        ]
        rbs = [
            Roadblock(d["id"], list(d["lanes"]), np.array(d["polygon"]), d["connector"], d["intersection"])
            for d in data["roadblocks"]
        ]
        xs = [Intersection(d["id"], np.array(d["polygon"])) for d in data["intersections"]]
        lights = [TrafficLight(d["id"], list(d["connectors"]), SignalPlan(**d["plan"])) for d in data["lights"]]
        return cls(data["name"], lanes, rbs, xs, lights)

    def save(self, path: str | Path) -> None:
        atomic_write_text(path, json.dumps(self.to_json(), separators=(",", ":")))

    @classmethod
    def load(cls, path: str | Path) -> RoadMap:
        path = Path(path)
        try:
            return cls.from_json(json.loads(path.read_text()))
        except (ValueError, KeyError, TypeError) as e:
            raise ValueError(f"{path}: {e}") from None
