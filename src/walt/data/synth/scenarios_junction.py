"""Scenario templates at signalised junctions: turns, red lights, starts at the line and in a queue.

Signals run split phasing (each approach gets its own green, then yellow, then an all-red
clearance), so movements of different approaches never meet in the junction.
"""

from __future__ import annotations

import numpy as np

from walt.data.synth.builders import Arm, Ids, junction, movement
from walt.data.synth.expert import Expert
from walt.data.synth.scenario_common import AgentFactory, first_time
from walt.data.synth.simulate import Episode
from walt.data.synth.traffic import STOP_MARGIN
from walt.vehicle import FRONT_LENGTH

DURATION = 22.0
YELLOW, CLEARANCE = 3.0, 2.0


def _layout(rng, kind):
    if kind == "T":  # bar east-west, the ego comes up the stem from the south
        angles, opposite = [0.0, np.pi, -np.pi / 2], {0: 1, 1: 0}
    else:
        angles, opposite = [0.0, np.pi / 2, np.pi, -np.pi / 2], {0: 2, 2: 0, 1: 3, 3: 1}
    angles = [a + float(rng.uniform(-0.12, 0.12)) for a in angles]
    probe = [Arm(a, 1, 1) for a in angles]
    moves = [{movement(probe, k, b) for b in range(len(angles)) if b != k} for k in range(len(angles))]
    n_through = [int(rng.choice([1, 2])) for _ in angles]
    # a dedicated turn lane only beside through lanes that go straight, and only for a movement that exists
    left = [bool(rng.random() < 0.6) and {"left", "straight"} <= m for m in moves]
    right = [bool(rng.random() < 0.25) and {"right", "straight"} <= m for m in moves]
    n_out = [
        n_through[opposite[k]] + left[opposite[k]] if k in opposite else int(rng.choice([1, 2]))
        for k in range(len(angles))
    ]
    return angles, n_through, left, right, n_out


def _junction(rng, kind, ego_arm, ego_green_start, green, speed):
    angles, n_through, left, right, n_out = _layout(rng, kind)
    width = float(rng.uniform(3.3, 3.7))
    arms = [Arm(a, n_through[k], n_out[k], left[k], right[k], 200.0) for k, a in enumerate(angles)]
    period = green + YELLOW + CLEARANCE
    j = junction(Ids(), arms, width, speed, (green, YELLOW, CLEARANCE), ego_green_start - ego_arm * period)
    return j, j.parts.build("junction")


def _lane_for(j, arm, kind, rng):
    a = j.arms[arm]
    app = j.approach[arm]
    through = app[int(a.left_lane) : int(a.left_lane) + a.n_through]
    if kind == "left":
        return app[0] if a.left_lane else through[0]
    if kind == "right":
        return app[-1] if a.right_lane else through[-1]
    return through[int(rng.integers(len(through)))]


def _route(j, road, arm, kind, rng):
    """(lane sequence, roadblock route) for the ego from ``arm`` making movement ``kind``."""
    target = next(b for b in range(len(j.arms)) if b != arm and movement(j.arms, arm, b) == kind)
    lane = _lane_for(j, arm, kind, rng)
    conn = next(c for c in j.connectors[(arm, target)] if road.lanes[c].predecessors[0] == lane)
    exit_lane = road.lanes[conn].successors[0]
    route = [j.approach_roadblocks[arm], j.connector_roadblocks[(arm, target)], j.exit_roadblocks[target]]
    return [lane, conn, exit_lane], route


def _s_for_distance(road, lane, distance):
    """Rear-axle arc length on ``lane`` putting the front bumper ``distance`` before its end."""
    return road.lanes[lane].centerline.length - distance - FRONT_LENGTH


def _cross_traffic(make, j, road, rng, ego_arm, skip_lanes=()):
    agents = []
    for arm in range(len(j.arms)):
        for lane in j.approach[arm]:
            if lane in skip_lanes or rng.random() < 0.45:
                continue
            options = list(road.lanes[lane].successors)
            conn = options[int(rng.integers(len(options)))]
            path = [lane, conn, road.lanes[conn].successors[0]]
            length = road.lanes[lane].centerline.length
            s = length - float(rng.uniform(10, 40) if arm == ego_arm else rng.uniform(4, 60))
            agents.append(make(path, s, road.lanes[lane].speed_limit * float(rng.uniform(0.3, 0.8))))
        for lane in j.exits[arm]:
            if rng.random() < 0.4:
                agents.append(make([lane], float(rng.uniform(20, 90)), road.lanes[lane].speed_limit * 0.9))
    return agents


def _distance_to_line(road, lane, trace):
    s, _ = road.lanes[lane].centerline.project(trace.ego[:, :2])
    return road.lanes[lane].centerline.length - s - FRONT_LENGTH


class _Driver:
    """The ego's speed choice, made before the map so that light timings can be planned around it."""

    def __init__(self, rng):
        self.limit = float(rng.uniform(10.0, 15.0))
        self.factor = float(rng.uniform(0.88, 1.0))
        self.cruise = self.factor * self.limit

    def ego(self, road, lanes, route, s, moving, rng, reaction=(0.6, 1.1)):
        return Expert(
            road,
            route,
            lanes,
            s,
            self.cruise if moving else 0.0,
            speed_factor=self.factor,
            reaction=float(rng.uniform(*reaction)),
            lane_changes=False,
        )


def turn(rng, prefix, kind=None, red=False, t_junction=False):
    """Ego in a turn lane with a left/right command: turns on green; twin: stops at the red."""
    layout = "T" if t_junction else "4way"
    ego_arm = 2 if t_junction else 3
    kind = kind or str(rng.choice(["left", "right"]))
    driver = _Driver(rng)
    d0 = float(rng.uniform(70, 100))
    t_arrive = d0 / driver.cruise
    green = float(rng.uniform(t_arrive + 8.0, t_arrive + 14.0)) if not red else float(rng.uniform(8.0, 14.0))
    start = -float(rng.uniform(0.0, 2.0)) if not red else DURATION + 1.0
    j, road = _junction(rng, layout, ego_arm, start, green, driver.limit)
    lanes, route = _route(j, road, ego_arm, kind, rng)
    ego = driver.ego(road, lanes, route, _s_for_distance(road, lanes[0], d0), True, rng)
    make = AgentFactory(road, rng, prefix)
    agents = _cross_traffic(make, j, road, rng, ego_arm, skip_lanes=[lanes[0]])
    template = "t_junction" if t_junction else "turn"
    place = "T-junction" if t_junction else "junction"
    cause = f"{place} ahead, {kind} command, light {'red' if red else 'green'}"
    ep = Episode(road, ego, agents, DURATION, template, red, cause)
    direction = 1 if kind == "left" else -1

    def anchor(trace):
        if red:  # near the line, where the command already says left or right, as in the green case
            t = first_time(trace.t, _distance_to_line(road, lanes[0], trace) < 8.0)
            return None if t is None else t - float(rng.uniform(0.0, 1.0))
        events = [e for e in trace.turn_events if e[0] == direction]
        return None if not events else events[0][2] - float(rng.uniform(2.5, 3.8))

    return ep, anchor


def red_light(rng, prefix, green=False):
    """Approaching a light that turns yellow then red (stop); twin: it stays green (go straight)."""
    ego_arm = 3
    driver = _Driver(rng)
    d0 = float(rng.uniform(80, 110))
    d_yellow = float(rng.uniform(40.0, 55.0))
    t_yellow = (d0 - d_yellow) / driver.cruise
    if green:
        g, start = float(rng.uniform(d0 / driver.cruise + 8.0, d0 / driver.cruise + 14.0)), -float(rng.uniform(0, 2))
    else:
        g = float(rng.uniform(8.0, 14.0))
        start = t_yellow - g
    j, road = _junction(rng, "4way", ego_arm, start, g, driver.limit)
    lanes, route = _route(j, road, ego_arm, "straight", rng)
    ego = driver.ego(road, lanes, route, _s_for_distance(road, lanes[0], d0), True, rng)
    make = AgentFactory(road, rng, prefix)
    agents = _cross_traffic(make, j, road, rng, ego_arm, skip_lanes=[lanes[0]])
    cause = "light green" if green else "light turns yellow, then red"
    ep = Episode(road, ego, agents, DURATION, "red_light", green, cause)
    late = float(rng.choice([0.8, YELLOW + 0.8])) + float(rng.uniform(0.0, 0.5))  # yellow or red visible

    def anchor(trace):
        if green:
            t = first_time(trace.t, _distance_to_line(road, lanes[0], trace) < d_yellow)
            return None if t is None else t + late
        return t_yellow + late

    return ep, anchor


def start_at_light(rng, prefix, stays_red=False, queue=False):
    """Ego stopped at the line (or behind a queue); the light turns green in the history -> start."""
    ego_arm = 3
    driver = _Driver(rng)
    t_green = float(rng.uniform(1.5, 3.0) if queue else rng.uniform(3.0, 5.0))
    start = DURATION + 1.0 if stays_red else t_green
    j, road = _junction(rng, "4way", ego_arm, start, float(rng.uniform(12.0, 18.0)), driver.limit)
    kind = "straight" if rng.random() < 0.8 else str(rng.choice(["left", "right"]))
    lanes, route = _route(j, road, ego_arm, kind, rng)
    make = AgentFactory(road, rng, prefix)
    agents, distance = [], STOP_MARGIN + float(rng.uniform(0.2, 0.8))
    if queue:
        front = distance
        for _ in range(int(rng.integers(1, 3))):
            agent = make(lanes, 0.0, 0.0)
            agent.s = road.lanes[lanes[0]].centerline.length - front - agent.length / 2
            agents.append(agent)
            front += agent.length + float(rng.uniform(2.0, 2.8))  # closer than the ego's standstill gap
        distance = front
    leader = len(agents) - 1  # the queue vehicle right ahead of the ego
    # at the line a driver takes a moment after green; in a queue the gap to the leader has to open first
    ego = driver.ego(
        road,
        lanes,
        route,
        _s_for_distance(road, lanes[0], distance),
        False,
        rng,
        reaction=(0.6, 1.1) if queue else (1.2, 2.0),
    )
    agents += _cross_traffic(make, j, road, rng, ego_arm, skip_lanes=[lanes[0]])
    template = "start_queue" if queue else "start_light"
    if queue:
        cause = "leader stays stopped" if stays_red else "leader moves off"
    else:
        cause = "light stays red" if stays_red else "light turns green"
    ep = Episode(road, ego, agents, DURATION, template, stays_red, cause)
    lag = float(rng.uniform(0.7, 1.0))

    def anchor(trace):
        if stays_red:
            return t_green + lag + (1.0 if queue else 0.0)
        if queue:
            t = first_time(trace.t, trace.agent_v[:, leader] > 0.3)
            return None if t is None else t + lag
        return t_green + lag

    return ep, anchor
