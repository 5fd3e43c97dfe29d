"""Other vehicles: lane-following with the Intelligent Driver Model, lights, queues and scripts.

IDM (Treiber, Hennecke & Helbing, "Congested traffic states in empirical observations and
microscopic simulations", Phys. Rev. E 62, 2000): ``a = a_max [1 - (v/v0)^4 - (s*/gap)^2]`` with
``s* = s0 + v T + v dv / (2 sqrt(a_max b))``. Vehicles stop for red lights and for yellow ones
they can still stop for, and start again after a reaction time once the way is clear.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass, field

import numpy as np

from walt.data.synth.polyline import Polyline, clamp
from walt.data.synth.roadmap import RoadMap

STOP_MARGIN = 1.0  # metres between the front bumper and the stop line when stopped
YELLOW_DECEL = 3.0  # stop for a yellow light when that deceleration suffices
LOOKAHEAD = 120.0  # metres searched for leaders and lights


@dataclass
class IDM:
    a_max: float = 1.5
    b: float = 2.0
    s0: float = 2.5
    headway: float = 1.5
    delta: float = 4.0

    def free(self, v: float, v0: float, b_free: float = 2.0) -> float:
        if v0 <= 0.05:
            return -b_free if v > 0 else 0.0
        return max(self.a_max * (1.0 - (v / v0) ** self.delta), -b_free)

    def interaction(self, v: float, gap: float, dv: float) -> float:
        s_star = self.s0 + max(0.0, v * self.headway + v * dv / (2.0 * math.sqrt(self.a_max * self.b)))
        return -self.a_max * (s_star / max(gap, 0.1)) ** 2


@dataclass
class Schedule:
    """Desired speed over time: ``(t_start, v_target, decel)`` entries, the latest started one applies."""

    entries: list[tuple[float, float, float]] = field(default_factory=list)

    def at(self, t: float, default: float) -> tuple[float, float]:
        v, decel = default, 2.0
        for t0, v_target, d in self.entries:
            if t >= t0:
                v, decel = v_target, d
        return v, decel


class PathFollower:
    """Something that moves along a fixed lane sequence: position is arc length on its path."""

    def __init__(self, road: RoadMap, lanes: list[int]):
        self.lanes = list(lanes)
        self.path: Polyline = road.path(self.lanes)
        starts, acc = [], 0.0
        for lane in self.lanes:
            starts.append(acc)
            acc += road.lanes[lane].centerline.length
        self.lane_starts = np.array(starts)
        self._starts = starts  # the same as a list, for bisect
        self.road = road

    def lane_at(self, s: float) -> tuple[int, float]:
        k = min(max(bisect_right(self._starts, s) - 1, 0), len(self.lanes) - 1)
        return self.lanes[k], s - self._starts[k]


@dataclass
class Agent:
    """A non-ego vehicle; (x, y) is the box centre, which follows the lane centerline."""

    token: str
    follower: PathFollower
    length: float
    width: float
    s: float
    v: float
    v_desired: float
    parked: bool = False
    schedule: Schedule = field(default_factory=Schedule)
    idm: IDM = field(default_factory=IDM)
    reaction: float = 0.8
    a: float = 0.0
    held: float = 0.0  # seconds the agent has been free to go while standing
    yellow_go: set = field(default_factory=set)  # connectors it decided to cross on yellow

    def pose(self) -> tuple[float, float, float]:
        return self.follower.path.pose(self.s)


class Occupancy:
    """Which vehicles are on which lane, at which arc length of that lane (their centres)."""

    def __init__(self):
        self.by_lane: dict[int, list[tuple[float, float, float, object]]] = {}

    def add(self, lane: int, s_lane: float, half_length: float, v: float, who: object) -> None:
        self.by_lane.setdefault(lane, []).append((s_lane, half_length, v, who))


def leader_gap(
    road: RoadMap, follower: PathFollower, s_center: float, half_length: float, occ: Occupancy, me: object
) -> tuple[float, float]:
    """(bumper-to-bumper gap, leader speed) to the nearest vehicle ahead on the path (inf, 0 if none)."""
    best, speed = np.inf, 0.0
    starts = follower._starts
    for k in range(max(bisect_right(starts, s_center) - 1, 0), len(follower.lanes)):
        start = starts[k]
        if start - s_center > LOOKAHEAD:
            break
        for s_lane, half, v, who in occ.by_lane.get(follower.lanes[k], ()):
            ahead = start + s_lane - s_center
            if who is me or ahead <= 0.0:
                continue
            gap = ahead - half - half_length
            if gap < best:
                best, speed = gap, v
        if math.isfinite(best):
            break
    return best, speed


def light_gap(road: RoadMap, follower: PathFollower, s_front: float, v: float, t: float, committed: set) -> float:
    """Distance from the front bumper to the next stop line it must stop at (inf if none)."""
    for k, lane in enumerate(follower.lanes):
        conn = road.lanes[lane]
        start = follower.lane_starts[k]
        if not conn.connector or conn.light is None or start < s_front - 0.5:
            continue
        dist = start - s_front - STOP_MARGIN
        if dist > LOOKAHEAD:
            return np.inf
        state = road.light_state(lane, t)
        if state == "green" or lane in committed:
            continue
        if state == "yellow" and v * v / (2.0 * max(dist, 0.1)) > YELLOW_DECEL:
            committed.add(lane)  # too close to stop comfortably: go
            continue
        return dist
    return np.inf


def agent_accel(road: RoadMap, agent: Agent, t: float, occ: Occupancy, dt: float) -> float:
    if agent.parked:
        return 0.0
    v0, decel = agent.schedule.at(t, agent.v_desired)
    a = agent.idm.free(agent.v, v0, decel)
    gap, v_lead = leader_gap(road, agent.follower, agent.s, agent.length / 2, occ, agent)
    stop = light_gap(road, agent.follower, agent.s + agent.length / 2, agent.v, t, agent.yellow_go)
    if stop < gap:
        gap, v_lead = stop, 0.0
    if math.isfinite(gap):
        a += agent.idm.interaction(agent.v, gap, agent.v - v_lead)
    a = clamp(a, -8.0, agent.idm.a_max)
    if agent.v < 0.05 and a > 0.0:  # standing: move off only after the reaction time
        agent.held += dt
        if agent.held < agent.reaction:
            a = 0.0
    else:
        agent.held = 0.0
    return a


def step_agent(agent: Agent, a: float, dt: float) -> None:
    agent.a = a
    v_new = max(0.0, agent.v + a * dt)
    agent.s += 0.5 * (agent.v + v_new) * dt
    agent.v = v_new
