"""Run an episode at 10 Hz: every vehicle decides from the same snapshot, then all move."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from walt.data.synth.expert import Expert
from walt.data.synth.roadmap import RoadMap
from walt.data.synth.traffic import Agent, Occupancy, agent_accel, step_agent

DT = 0.1


@dataclass
class Episode:
    """A scenario ready to simulate (built by a template in ``walt.data.synth.scenarios``)."""

    road: RoadMap
    ego: Expert
    agents: list[Agent]
    duration: float
    template: str
    twin: bool
    cause: str


@dataclass
class Trace:
    """What the simulation produced, at 10 Hz."""

    t: np.ndarray  # (K,)
    ego: np.ndarray  # (K, 7) rear axle x, y, heading, v, a, steer, yaw_rate
    ego_lane: np.ndarray  # (K,) lane id under the ego centre (on its lane sequence)
    agent_pose: np.ndarray  # (K, N, 3) box centre x, y, heading
    agent_v: np.ndarray  # (K, N)
    lc_events: list[tuple[int, float, float, float]]  # direction, start, middle, end
    turn_events: list[tuple[int, float, float, float]]  # direction, enter, middle, exit


def simulate(ep: Episode) -> Trace:
    steps = int(round(ep.duration / DT)) + 1
    n = len(ep.agents)
    ego_rows = np.zeros((steps, 7))
    lanes = np.zeros(steps, dtype=np.int64)
    poses = np.zeros((steps, n, 3))
    speeds = np.zeros((steps, n))
    ego = ep.ego
    for k in range(steps):
        t = k * DT
        ego_rows[k] = (ego.x, ego.y, ego.heading, ego.v, ego.a, ego.steer, ego.yaw_rate)
        lanes[k] = ego.current_lane()
        if n:
            poses[k] = [agent.pose() for agent in ep.agents]
            speeds[k] = [agent.v for agent in ep.agents]
        if k == steps - 1:
            break
        occ = Occupancy()
        for agent in ep.agents:
            lane, s_lane = agent.follower.lane_at(agent.s)
            occ.add(lane, s_lane, agent.length / 2, agent.v, agent)
        ego.register(occ)
        accels = [agent_accel(ep.road, agent, t, occ, DT) for agent in ep.agents]
        a, steer = ego.plan(t, occ, DT)
        for agent, acc in zip(ep.agents, accels, strict=True):
            step_agent(agent, acc, DT)
        ego.step(a, steer, DT)
    t = np.arange(steps) * DT
    return Trace(t, ego_rows, lanes, poses, speeds, list(ego.lc_events), _turn_events(ep.road, t, lanes))


def _turn_events(road: RoadMap, t: np.ndarray, lanes: np.ndarray) -> list[tuple[int, float, float, float]]:
    events = []
    k = 0
    while k < len(lanes):
        lane = road.lanes[int(lanes[k])]
        if lane.connector and lane.turn in ("left", "right"):
            j = k
            while j + 1 < len(lanes) and lanes[j + 1] == lanes[k]:
                j += 1
            direction = 1 if lane.turn == "left" else -1
            events.append((direction, float(t[k]), float(0.5 * (t[k] + t[j])), float(t[j])))
            k = j + 1
        else:
            k += 1
    return events
