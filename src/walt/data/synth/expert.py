"""The expert ego: route following, lane changes with gap acceptance, IDM-style speed control.

The ego is a kinematic bicycle with the Pacifica dimensions the PDM scorer uses (rear-axle
reference, wheelbase 3.089 m). Its rear axle tracks a reference path (lane centerlines, blended
smoothly across a lane change) with pure pursuit; its speed follows IDM toward the lane's limit,
slowed for curvature, leaders, stop lines at red (and stoppable yellow) lights and lane ends.
"""

from __future__ import annotations

import math
from bisect import bisect_left, bisect_right
from dataclasses import dataclass, field

import numpy as np
from shapely.geometry import LineString

from walt.data.synth.polyline import Polyline, clamp, wrap
from walt.data.synth.roadmap import RoadMap
from walt.data.synth.traffic import IDM, LOOKAHEAD, STOP_MARGIN, Occupancy, PathFollower, leader_gap, light_gap
from walt.vehicle import HALF_LENGTH, REAR_TO_CENTER, WHEEL_BASE, WIDTH

A_LAT = 2.0  # m/s^2 allowed on curves
YAW_RATE = 0.7  # rad/s allowed on curves
CURVE_DECEL = 1.5  # m/s^2 used to slow down ahead of a curve
JERK = 2.5  # m/s^3, normal rate of change of acceleration
MAX_STEER, STEER_RATE = 0.6, 0.6  # rad, rad/s


def quintic(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10 - 15 * u + 6 * u**2)


@dataclass
class LaneChange:
    direction: int  # +1 left, -1 right
    target: PathFollower
    s_start: float  # arc lengths on the reference path
    s_end: float
    t_start: float
    t_mid: float | None = None


@dataclass
class Expert:
    road: RoadMap
    route: list[int]  # roadblock ids
    lanes: list[int]  # lane sequence the ego starts on
    s0: float  # rear-axle arc length on that sequence
    v0: float
    speed_factor: float = 0.95
    reaction: float = 0.8
    lane_changes: bool = True
    idm: IDM = field(default_factory=lambda: IDM(a_max=1.4, b=2.0, s0=3.0, headway=1.4))

    def __post_init__(self):
        self.seq = PathFollower(self.road, self.lanes)
        self._set_ref(self.seq.path)
        x, y, h = self.seq.path.at(self.s0)
        self.x, self.y, self.heading, self.v = float(x), float(y), float(h), float(self.v0)
        self.a = self.steer = self.yaw_rate = 0.0
        self.s_ref = self.s0
        self.lc: LaneChange | None = None
        self.held = 0.0
        self.yellow_go: set[int] = set()
        self.lc_events: list[tuple[int, float, float, float]] = []  # direction, start, middle, end
        self._s_hint: dict = {}  # last arc lengths, to search near them
        self._memo: dict = {}  # arc lengths of this step (cleared when the ego moves)

    # ------------------------------------------------------------------ geometry

    def _set_ref(self, ref: Polyline) -> None:
        self.ref = ref
        kappa = np.abs(ref.curvature())
        self._v_curve = np.minimum(np.sqrt(A_LAT / np.maximum(kappa, 1e-6)), YAW_RATE / np.maximum(kappa, 1e-6))

    def center_xy(self) -> tuple[float, float]:
        h = self.heading
        return self.x + REAR_TO_CENTER * math.cos(h), self.y + REAR_TO_CENTER * math.sin(h)

    def _s_on(self, follower: PathFollower) -> float:
        """Arc length of the ego centre on a lane sequence (tracked: searched near the last value)."""
        key = id(follower)
        if key in self._memo:
            return self._memo[key]
        s = follower.path.project_point(*self.center_xy(), near=self._s_hint.get(key))[0]
        self._s_hint[key] = self._memo[key] = s
        return s

    def current_lane(self) -> int:
        return self.seq.lane_at(self._s_on(self.seq))[0]

    def register(self, occ: Occupancy) -> None:
        """Occupy every lane the footprint's front half overlaps (both lanes during a lane change)."""
        (cx, cy), fx, fy = self.center_xy(), math.cos(self.heading), math.sin(self.heading)
        hl, hw = HALF_LENGTH, WIDTH / 2  # the front corners as in ``corners``, in floats
        front_left = (cx + hl * fx + hw * -fy, cy + hl * fy + hw * fx)
        front_right = (cx + hl * fx - hw * -fy, cy + hl * fy - hw * fx)
        tree, ids = self.road._lane_tree
        hits = tree.query(LineString([front_left, (cx, cy), front_right]), predicate="intersects")
        for lane in (ids[k] for k in hits):
            key = ("lane", lane)
            s_lane = self.road.lanes[lane].centerline.project_point(cx, cy, near=self._s_hint.get(key))[0]
            self._s_hint[key] = s_lane
            occ.add(lane, s_lane, HALF_LENGTH, self.v, self)

    # ------------------------------------------------------------------ decisions

    def _continuation(self, lane: int) -> list[int]:
        return self.road.route_centerline(lane, self.route)

    def _route_end_rb(self) -> int:
        return self.route[-1]

    def _lane_end_distance(self) -> float:
        """Distance from the front bumper to the end of the current lane sequence if it leaves the route."""
        if self.road.lanes[self.seq.lanes[-1]].roadblock == self._route_end_rb():
            return np.inf
        return self.seq.path.length - (self._s_on(self.seq) + HALF_LENGTH)

    def _gap_ok(self, target: int, occ: Occupancy) -> bool:
        center_s = self.road.lanes[target].centerline.project_point(*self.center_xy())[0]
        for s_lane, half, v, who in occ.by_lane.get(target, ()):
            if who is self:
                continue
            d = s_lane - center_s
            if d >= 0 and d - half - HALF_LENGTH < max(10.0, 0.8 * self.v):
                return False
            if d < 0 and -d - half - HALF_LENGTH < max(10.0, 1.2 * v + 2.0 * max(0.0, v - self.v)):
                return False
        return True

    def _start_lane_change(self, direction: int, target_lane: int, t: float) -> None:
        target = PathFollower(self.road, self._continuation(target_lane))
        length = clamp(self.v * 4.0, 20.0, 55.0)
        s_a = self.s_ref
        s_start = max(s_a - 15.0, 0.0)
        s_grid = np.arange(s_start, min(s_a + length, self.ref.length), 0.5)
        a_pts = self.ref.xy(s_grid)
        b_s, _ = target.path.project(a_pts)
        w = quintic((s_grid - s_a) / length)[:, None]
        blend = (1 - w) * a_pts + w * target.path.xy(b_s)
        b_end = float(b_s[-1]) + 0.5
        rest = target.path.xy(np.arange(b_end, target.path.length, 0.5))
        ref = Polyline(np.concatenate([blend, rest]))
        self._set_ref(ref)
        self.s_ref = ref.project_point(self.x, self.y)[0]
        self.lc = LaneChange(direction, target, self.s_ref, self.s_ref + length, t)

    def _decide(self, t: float, occ: Occupancy, v_des: float) -> None:
        lane = self.road.lanes[self.current_lane()]
        if lane.connector or not self.lane_changes:
            return
        length = clamp(self.v * 4.0, 20.0, 55.0)
        room = self.seq.lane_starts[self.seq.lanes.index(lane.id)] + lane.centerline.length - self._s_on(self.seq)
        candidates = []
        end = self._lane_end_distance()
        if end < length + 60.0:  # mandatory: the lane ends before the route does
            candidates = [
                (d, n)
                for d, n in ((1, lane.left), (-1, lane.right))
                if n is not None
                and self.road.lanes[self.road.route_centerline(n, self.route)[-1]].roadblock == self._route_end_rb()
            ]
        elif room > length + 15.0 and self.v > 3.0:
            gap, v_lead = leader_gap(self.road, self.seq, self._s_on(self.seq), HALF_LENGTH, occ, self)
            if gap < 45.0 and v_lead < min(0.7 * v_des, v_des - 3.0):
                for d, n in ((1, lane.left), (-1, lane.right)):
                    if n is None:
                        continue
                    g2, v2 = leader_gap(
                        self.road,
                        PathFollower(self.road, self._continuation(n)),
                        self.road.lanes[n].centerline.project_point(*self.center_xy())[0],
                        HALF_LENGTH,
                        occ,
                        self,
                    )
                    if g2 > gap + 20.0 or v2 > v_lead + 3.0:
                        candidates.append((d, n))
        for d, n in candidates:
            if self._gap_ok(n, occ):
                self._start_lane_change(d, n, t)
                return

    # ------------------------------------------------------------------ control

    def plan(self, t: float, occ: Occupancy, dt: float) -> tuple[float, float]:
        """(acceleration, steering angle) for this step."""
        self.s_ref = self.ref.project_point(self.x, self.y, near=self.s_ref)[0]
        lane = self.road.lanes[self.current_lane()]
        v_des = self.speed_factor * lane.speed_limit
        if self.lc is None and round(t / dt) % 5 == 0:
            self._decide(t, occ, v_des)
        if self.lc is not None:
            if self.lc.t_mid is None and self.s_ref >= 0.5 * (self.lc.s_start + self.lc.s_end):
                self.lc.t_mid = t
            if self.s_ref >= self.lc.s_end:
                self.lc_events.append((self.lc.direction, self.lc.t_start, self.lc.t_mid or t, t))
                self.seq = self.lc.target
                self._set_ref(self.seq.path)
                self.s_ref = self.ref.project_point(self.x, self.y)[0]
                self.lc = None

        # longitudinal: curvature-limited desired speed, then leaders, lights and lane ends
        arc = self.ref.arc_list
        ahead = slice(bisect_left(arc, self.s_ref), bisect_right(arc, self.s_ref + 100.0))  # the vertices within 100 m
        if ahead.start < ahead.stop:
            reach = np.sqrt(self._v_curve[ahead] ** 2 + 2 * CURVE_DECEL * (self.ref.s[ahead] - self.s_ref))
            v_des = min(v_des, float(reach.min()))
        a = self.idm.free(self.v, v_des, 2.0)
        followers = [self.seq] + ([self.lc.target] if self.lc is not None else [])
        gap, v_lead = np.inf, 0.0
        for f in followers:
            g, vl = leader_gap(self.road, f, self._s_on(f), HALF_LENGTH, occ, self)
            if g < gap:
                gap, v_lead = g, vl
        if np.isfinite(gap):
            a += self.idm.interaction(self.v, gap, self.v - v_lead)
        # stop lines and lane ends: the constant deceleration that stops the front bumper at the line
        s_front = self._s_on(self.seq) + HALF_LENGTH
        stop = light_gap(self.road, self.seq, s_front, self.v, t, self.yellow_go)
        end = self._lane_end_distance() - STOP_MARGIN if self.lc is None else np.inf
        barrier = min(stop, end)
        if barrier < LOOKAHEAD:
            need = -(self.v**2) / (2.0 * max(barrier, 0.3)) - 0.3 * max(0.0, 1.0 - barrier)
            if need < -0.6 or barrier < 3.0:
                a = min(a, need)
        a = clamp(a, -6.0, self.idm.a_max)
        if self.v < 0.05 and a > 0.0:
            self.held += dt
            if self.held < self.reaction:
                a = 0.0
        else:
            self.held = 0.0
        jerk = JERK if a > self.a - 1.5 else 8.0
        a = clamp(a, self.a - jerk * dt, self.a + jerk * dt)

        # lateral: pure pursuit of a point ahead on the reference path
        look = clamp(0.5 * self.v + 3.0, 3.5, 12.0)
        tx, ty = self.ref.point(self.s_ref + look)
        alpha = wrap(np.arctan2(ty - self.y, tx - self.x) - self.heading)
        steer = float(np.arctan2(2.0 * WHEEL_BASE * np.sin(alpha), look))
        steer = clamp(steer, self.steer - STEER_RATE * dt, self.steer + STEER_RATE * dt)
        return a, clamp(steer, -MAX_STEER, MAX_STEER)

    def step(self, a: float, steer: float, dt: float) -> None:
        """Kinematic bicycle at the rear axle (explicit Euler, speed never negative)."""
        self._memo.clear()
        if self.v <= 0.0 and a < 0.0:
            a = 0.0
        self.x += self.v * np.cos(self.heading) * dt
        self.y += self.v * np.sin(self.heading) * dt
        self.heading = float(wrap(self.heading + self.v * np.tan(steer) / WHEEL_BASE * dt))
        v_new = max(0.0, self.v + a * dt)
        self.a = (v_new - self.v) / dt
        self.v = v_new
        self.steer = steer
        self.yaw_rate = self.v * np.tan(steer) / WHEEL_BASE
