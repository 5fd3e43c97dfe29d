"""Procedural map pieces: multi-lane corridors (straights, curves, lane drops) and junctions.

Traffic drives on the right. A corridor is built around a reference line (the median): forward
lanes lie to its right, numbered 0 (next to the median) outwards, backward lanes to its left.
Junction arms are corridors leaving the junction; their backward lanes are the approaches.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
from shapely.geometry import LineString, MultiPoint, Polygon
from shapely.ops import unary_union

from walt.data.synth.polyline import Polyline, bezier, reference_line, wrap
from walt.data.synth.roadmap import Intersection, Lane, Roadblock, RoadMap, SignalPlan, TrafficLight

# A paved strip beyond the outermost lane of every road (ours): drivable area that no lane covers. The
# scorer's tracker starts each plan at zero steering and lags the expert through tight junction turns,
# so without it the tracked expert's front corner crossed the kerb of a one-lane exit road in ~2.6%
# of the test scenes (by up to 0.77 m; experiments/diagnostics/human_dac.py).
SHOULDER = 1.0  # m


class Ids:
    """Map-wide integer ids."""

    def __init__(self, start: int = 1000):
        self._it = itertools.count(start)

    def __call__(self) -> int:
        return next(self._it)


@dataclass
class MapParts:
    lanes: list[Lane] = field(default_factory=list)
    roadblocks: list[Roadblock] = field(default_factory=list)
    intersections: list[Intersection] = field(default_factory=list)
    lights: list[TrafficLight] = field(default_factory=list)

    def extend(self, other: MapParts) -> None:
        self.lanes += other.lanes
        self.roadblocks += other.roadblocks
        self.intersections += other.intersections
        self.lights += other.lights

    def build(self, name: str, tolerance: float = 0.02) -> RoadMap:
        """The map, with every polyline simplified to within ``tolerance`` metres (Douglas-Peucker).

        Neighbouring lanes hold equal copies of their shared boundary, which simplify identically,
        and roadblock polygons are rebuilt from the simplified boundaries, so lanes still tile them.
        """
        for lane in self.lanes:
            lane.centerline = Polyline(_simplify(lane.centerline.points, tolerance))
            lane.left_boundary = _simplify(lane.left_boundary, tolerance)
            lane.right_boundary = _simplify(lane.right_boundary, tolerance)
            lane.__dict__.pop("polygon", None)  # drop a polygon cached from the dense boundaries
        lanes = {ln.id: ln for ln in self.lanes}
        for rb in self.roadblocks:
            if not rb.connector:
                rb.kerb = _simplify(rb.kerb, tolerance)
                rb.polygon = np.concatenate([lanes[rb.lanes[0]].left_boundary, rb.kerb[::-1]])
        return RoadMap(name, self.lanes, self.roadblocks, self.intersections, self.lights)


def _simplify(points: np.ndarray, tolerance: float) -> np.ndarray:
    return np.asarray(LineString(points).simplify(tolerance, preserve_topology=False).coords)


@dataclass
class Corridor:
    parts: MapParts
    forward: list[list[int | None]]  # per roadblock piece along the reference: lane id per lateral index
    backward: list[list[int | None]]  # per piece in driving order of the backward lanes
    forward_roadblocks: list[int]
    backward_roadblocks: list[int]


def _lane_piece(ids, ref: Polyline, span: tuple[int, int], indices: list[int], width: float, speed: float, side: int):
    """Lanes at lateral indices over ref vertices ``span`` (inclusive); side -1: right of the ref, +1: left.

    Offsets are taken on the whole reference line and then cut, so consecutive pieces share their
    boundary vertices exactly. The roadblock reaches ``SHOULDER`` beyond its outermost lane.
    """
    lo, hi = span
    cut = lambda line: line.points[lo : hi + 1]  # noqa: E731
    boundaries = {k: cut(ref.offset(side * k * width)) for k in range(min(indices), max(indices) + 2)}
    rb_id = ids()
    lanes = {}
    for i in indices:
        center = cut(ref.offset(side * (i + 0.5) * width))
        left, right = boundaries[i], boundaries[i + 1]
        if side > 0:  # backward lanes drive against the reference direction
            center, left, right = center[::-1], left[::-1], right[::-1]
        lanes[i] = Lane(ids(), rb_id, Polyline(center), left, right, width, speed)
    for i in indices:  # lateral index grows away from the median = to the right of the driving direction
        lanes[i].left = lanes[i - 1].id if i - 1 in lanes else None
        lanes[i].right = lanes[i + 1].id if i + 1 in lanes else None
    ordered = [lanes[i].id for i in sorted(indices)]
    kerb = cut(ref.offset(side * ((max(indices) + 1) * width + SHOULDER)))
    if side > 0:
        kerb = kerb[::-1]
    polygon = np.concatenate([lanes[min(indices)].left_boundary, kerb[::-1]])
    return Roadblock(rb_id, ordered, polygon, kerb=kerb), lanes


def corridor(
    ids: Ids,
    ref: Polyline,
    n_forward: int,
    n_backward: int,
    width: float,
    speed: float,
    drop: tuple[str, float] | None = None,
) -> Corridor:
    """A two-way road along ``ref``; ``drop=("left"|"right", s)`` ends that forward lane at arc length s."""
    if n_forward < 1 or n_backward < 0 or width <= 0 or speed <= 0:
        raise ValueError(
            f"impossible road: {n_forward} forward / {n_backward} backward lanes, width {width} m, "
            f"speed limit {speed} m/s"
        )
    if drop is not None and (n_forward < 2 or drop[0] not in ("left", "right") or not 0 < drop[1] < ref.length):
        raise ValueError(f"impossible lane drop {drop} on a road of {n_forward} forward lanes and {ref.length:.0f} m")
    spans = [(0, len(ref.points) - 1)]
    if drop is not None:
        k = int(np.searchsorted(ref.s, drop[1]))
        if not np.isclose(ref.s[k], drop[1]):
            ref = Polyline(np.insert(ref.points, k, ref.xy(drop[1]), axis=0))
        spans = [(0, k), (k, len(ref.points) - 1)]
    parts = MapParts()
    forward, fwd_rbs, fwd_lanes = [], [], []
    for p, span in enumerate(spans):
        indices = list(range(n_forward))
        if drop is not None and p == 1:
            indices.remove(0 if drop[0] == "left" else n_forward - 1)
        rb, lanes = _lane_piece(ids, ref, span, indices, width, speed, side=-1)
        parts.roadblocks.append(rb)
        parts.lanes += lanes.values()
        forward.append([lanes[i].id if i in lanes else None for i in range(n_forward)])
        fwd_rbs.append(rb.id)
        fwd_lanes.append(lanes)
    for a, b in itertools.pairwise(fwd_lanes):
        for i, lane in a.items():
            if i in b:
                lane.successors.append(b[i].id)
                b[i].predecessors.append(lane.id)
    backward, bwd_rbs = [], []
    if n_backward > 0:
        whole = (0, len(ref.points) - 1)
        rb, lanes = _lane_piece(ids, ref, whole, list(range(n_backward)), width, speed, side=+1)
        parts.roadblocks.append(rb)
        parts.lanes += lanes.values()
        backward.append([lanes[i].id for i in range(n_backward)])
        bwd_rbs.append(rb.id)
    return Corridor(parts, forward, backward, fwd_rbs, bwd_rbs)


@dataclass
class Arm:
    """One junction arm: ``angle`` points from the junction centre outwards along the arm."""

    angle: float
    n_through: int  # approach lanes going straight (also turning when no dedicated turn lane)
    n_out: int
    left_lane: bool = False  # a dedicated left-turn lane next to the median
    right_lane: bool = False  # a dedicated right-turn lane at the kerb
    length: float = 140.0


@dataclass
class Junction:
    parts: MapParts
    arms: list[Arm]
    approach: list[list[int]]  # per arm: approach lane ids from the median outwards
    exits: list[list[int]]  # per arm: exit lane ids from the median outwards
    approach_roadblocks: list[int]
    exit_roadblocks: list[int]
    connectors: dict[tuple[int, int], list[int]]  # (from arm, to arm) -> connector lane ids
    connector_roadblocks: dict[tuple[int, int], int]
    lights: list[int]  # per arm
    mouth: float  # distance from the centre to the stop lines


def movement(arms: list[Arm], a: int, b: int) -> str:
    """'left', 'straight' or 'right' for driving in from arm a and out along arm b."""
    turn = wrap(arms[b].angle - (arms[a].angle + np.pi))
    if abs(turn) < np.pi / 4:
        return "straight"
    return "left" if turn > 0 else "right"


def junction(
    ids: Ids,
    arms: list[Arm],
    width: float,
    speed: float,
    plan: tuple[float, float, float],
    offset: float = 0.0,
    corner: float = 7.0,
) -> Junction:
    """A signalised junction with split phasing: each approach in turn gets ``green``, ``yellow``, ``clearance``."""
    green, yellow, clearance = plan
    if len(arms) < 3 or any(a.n_through < 1 or a.n_out < 1 for a in arms):
        raise ValueError(
            f"impossible junction: {len(arms)} arms with through/exit lanes "
            f"{[(a.n_through, a.n_out) for a in arms]} (needs >= 3 arms, >= 1 lane each way)"
        )
    if min(green, yellow) <= 0 or clearance < 0:
        raise ValueError(f"impossible signal plan green={green}, yellow={yellow}, clearance={clearance}")
    widest = max(max(a.n_through + a.left_lane + a.right_lane, a.n_out) for a in arms)
    mouth = widest * width + corner
    parts = MapParts()
    approach, exits, app_rbs, exit_rbs = [], [], [], []
    for arm in arms:
        d = np.array([np.cos(arm.angle), np.sin(arm.angle)])
        ref = reference_line(np.array([*(mouth * d), arm.angle]), [("straight", arm.length)])
        n_app = arm.n_through + arm.left_lane + arm.right_lane
        c = corridor(ids, ref, arm.n_out, n_app, width, speed)
        parts.extend(c.parts)
        exits.append(c.forward[0])
        approach.append(c.backward[0])
        exit_rbs.append(c.forward_roadblocks[0])
        app_rbs.append(c.backward_roadblocks[0])
    lanes = {ln.id: ln for ln in parts.lanes}
    cycle = len(arms) * (green + yellow + clearance)
    light_ids = []
    for k in range(len(arms)):
        light_ids.append(ids())
        parts.lights.append(
            TrafficLight(light_ids[-1], [], SignalPlan(cycle, offset + k * (green + yellow + clearance), green, yellow))
        )
    connectors, connector_rbs = {}, {}
    for a in range(len(arms)):
        for b in range(len(arms)):
            if b == a:
                continue
            kind, pairs = _lane_pairs(arms, a, b, approach, exits)
            rb_id = ids()
            conn_ids = [
                _connect(ids, parts, lanes, src, dst, rb_id, width, speed, light_ids[a], kind) for src, dst in pairs
            ]
            parts.lights[a].connectors.extend(conn_ids)
            connectors[(a, b)] = conn_ids
            connector_rbs[(a, b)] = rb_id
    inter_id = ids()
    conn_lanes = [ln for ln in parts.lanes if ln.connector]
    for (_, _), rb_id in connector_rbs.items():
        members = [ln.id for ln in conn_lanes if ln.roadblock == rb_id]
        poly = unary_union([lanes_poly(ln) for ln in conn_lanes if ln.roadblock == rb_id]).convex_hull
        parts.roadblocks.append(Roadblock(rb_id, members, np.asarray(poly.exterior.coords), True, inter_id))
    mouths = [np.asarray(Polygon(rb.polygon).exterior.coords) for rb in parts.roadblocks if rb.id in app_rbs + exit_rbs]
    pts = np.concatenate(mouths)
    mouth_pts = pts[np.sqrt(np.vecdot(pts, pts)) < mouth + 0.5]  # np.linalg.norm of each point, bit for bit
    hull = unary_union([MultiPoint(mouth_pts).convex_hull, *[lanes_poly(ln) for ln in conn_lanes]])
    inter = hull.convex_hull.buffer(1.0, join_style="mitre")  # covers the kerb corners a turning footprint sweeps
    parts.intersections.append(Intersection(inter_id, np.asarray(inter.exterior.coords)))
    return Junction(parts, arms, approach, exits, app_rbs, exit_rbs, connectors, connector_rbs, light_ids, mouth)


def _lane_pairs(arms: list[Arm], a: int, b: int, approach, exits) -> tuple[str, list[tuple[int, int]]]:
    """The movement from arm ``a`` to arm ``b`` and the (approach lane, exit lane) pairs it connects."""
    arm, app, out = arms[a], approach[a], exits[b]
    first_through = int(arm.left_lane)
    through = app[first_through : first_through + arm.n_through]
    kind = movement(arms, a, b)
    if kind == "straight":  # through lanes line up with the exits beyond the opposite left-turn bay
        shift = int(arm.left_lane)
        if len(through) > len(out) - shift:
            raise ValueError(
                f"junction arm {a} has {len(through)} through lane(s) but arm {b} only {len(out) - shift} "
                "exit lane(s) in line with them"
            )
        return kind, list(zip(through, out[shift:], strict=False))
    if kind == "left":
        return kind, [(app[0] if arm.left_lane else through[0], out[0])]
    return kind, [(app[-1] if arm.right_lane else through[-1], out[-1])]


def _connect(ids: Ids, parts: MapParts, lanes: dict, src: int, dst: int, rb_id: int, width, speed, light, kind) -> int:
    """Add the lane connector from the end of lane ``src`` to the start of lane ``dst``; its id."""
    a_in, b_out = lanes[src], lanes[dst]
    h0 = a_in.centerline.at(a_in.centerline.length)[2]
    h1 = b_out.centerline.at(0.0)[2]

    def join(p, q):  # a curve from the end of one lane edge to the start of the next
        return bezier(np.array([*p, h0]), np.array([*q, h1])).points

    center = Polyline(join(a_in.centerline.points[-1], b_out.centerline.points[0]))
    conn = Lane(
        ids(),
        rb_id,
        center,
        join(a_in.left_boundary[-1], b_out.left_boundary[0]),
        join(a_in.right_boundary[-1], b_out.right_boundary[0]),
        width,
        speed,
        connector=True,
        light=light,
        turn=kind,
    )
    conn.predecessors.append(src)
    conn.successors.append(dst)
    lanes[src].successors.append(conn.id)
    lanes[dst].predecessors.append(conn.id)
    parts.lanes.append(conn)
    return conn.id


def lanes_poly(lane: Lane) -> Polygon:
    return lane.polygon
