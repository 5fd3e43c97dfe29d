"""Scenario templates on multi-lane roads: cruise, follow, overtake, lane drop (and their twins).

Each template returns an :class:`Episode` and an anchor: a function of the simulated trace that
says where the log's first scene should start so that the cause is visible in its history and
the manoeuvre falls in its future (``None`` if the intended situation did not arise).
"""

from __future__ import annotations

import numpy as np

from walt.data.synth.builders import Ids, corridor
from walt.data.synth.expert import Expert
from walt.data.synth.polyline import reference_line
from walt.data.synth.scenario_common import AgentFactory, first_time
from walt.data.synth.simulate import Episode
from walt.data.synth.traffic import Schedule

DURATION = 22.0


def _road(rng, n_forward=None, drop=None, curvy=None):
    n_forward = n_forward or int(rng.choice([2, 3]))
    n_backward = int(rng.choice([1, 2, 3]))
    width = float(rng.uniform(3.3, 3.8))
    speed = float(rng.uniform(11.0, 19.0))
    curvy = rng.random() < 0.55 if curvy is None else curvy
    pieces = [("straight", float(rng.uniform(40, 90)))]
    while sum(p[1] if p[0] == "straight" else p[1] * abs(p[2]) for p in pieces) < 480:
        if curvy and rng.random() < 0.7:
            radius = float(rng.uniform(120, 500))
            angle = float(rng.choice([-1, 1]) * rng.uniform(0.15, 0.55))
            pieces.append(("arc", radius, angle))
        else:
            pieces.append(("straight", float(rng.uniform(40, 120))))
    ref = reference_line(np.zeros(3), pieces)
    road = corridor(Ids(), ref, n_forward, n_backward, width, speed, drop)
    return road, road.parts.build("road"), speed


def _route_lanes(c, lane_index):
    """Forward lane sequence from lateral index ``lane_index`` of the first piece."""
    lanes = [c.forward[0][lane_index]]
    for piece in c.forward[1:]:
        if piece[lane_index] is None:
            break
        lanes.append(piece[lane_index])
    return lanes


def _oncoming(make, c, rng, road_len):
    out = []
    for lanes in c.backward:
        for lane in lanes:
            s = float(rng.uniform(0, 60))
            while s < road_len - 30 and rng.random() < 0.75:
                out.append(make([lane], s, make.road.lanes[lane].speed_limit * rng.uniform(0.8, 1.0)))
                s += float(rng.uniform(35, 120))
    return out


def _ego(road, c, lane_index, s0, speed, rng, **kw):
    lanes = _route_lanes(c, lane_index)
    v0 = speed * float(rng.uniform(0.8, 0.95))
    return Expert(
        road,
        c.forward_roadblocks,
        lanes,
        s0,
        v0,
        speed_factor=float(rng.uniform(0.88, 1.0)),
        reaction=float(rng.uniform(0.6, 1.1)),
        **kw,
    )


def cruise(rng, prefix):
    c, road, speed = _road(rng)
    make = AgentFactory(road, rng, prefix)
    lane_index = int(rng.integers(len(c.forward[0])))
    ego = _ego(road, c, lane_index, 30.0, speed, rng)
    agents = _oncoming(make, c, rng, 480)
    for i in range(len(c.forward[0])):  # distant traffic in the other lanes
        if i != lane_index and rng.random() < 0.6:
            agents.append(make(_route_lanes(c, i), float(rng.uniform(120, 200)), speed * 0.9))
    t0 = float(rng.uniform(3.0, 8.0))
    return Episode(road, ego, agents, DURATION, "cruise", False, "free lane"), lambda trace: t0


def follow(rng, prefix, braking=False):
    c, road, speed = _road(rng)
    make = AgentFactory(road, rng, prefix)
    lane_index = int(rng.integers(len(c.forward[0])))
    ego = _ego(road, c, lane_index, 30.0, speed, rng, lane_changes=False)
    v_lead = ego.v0 * float(rng.uniform(0.9, 1.0))
    t_brake = float(rng.uniform(5.0, 8.0))
    schedule = (
        Schedule([(t_brake, float(rng.uniform(0.0, 0.4)) * v_lead, float(rng.uniform(2.0, 3.0)))])
        if braking
        else Schedule()
    )
    leader = make(
        _route_lanes(c, lane_index),
        30.0 + ego.v0 * float(rng.uniform(1.6, 2.4)) + 4.0,
        v_lead,
        v_lead,
        schedule=schedule,
    )
    agents = [leader, *_oncoming(make, c, rng, 480)]
    if braking:
        anchor = t_brake + float(rng.uniform(0.6, 1.2))
        return Episode(road, ego, agents, DURATION, "follow", True, "leader braking"), lambda trace: anchor
    t0 = float(rng.uniform(3.0, 8.0))
    return Episode(road, ego, agents, DURATION, "follow", False, "leader at similar speed"), lambda trace: t0


def overtake(rng, prefix, direction=None, blocked=False):
    """A slow or stopped leader; the adjacent lane free (overtake) or occupied (twin: follow and brake)."""
    n_forward = int(rng.choice([2, 3]))
    c, road, speed = _road(rng, n_forward=n_forward)
    make = AgentFactory(road, rng, prefix)
    direction = direction or int(rng.choice([-1, 1]))
    # a left change from any lane with a left neighbour (left is tried first); a right one from the leftmost lane
    lane_index = int(rng.integers(1, n_forward)) if direction > 0 else 0
    ego = _ego(road, c, lane_index, 25.0, speed, rng)
    stopped = rng.random() < 0.35
    v_lead = 0.0 if stopped else ego.v0 * float(rng.uniform(0.15, 0.45))
    s_lead = 25.0 + float(rng.uniform(75, 110))
    leader = make(_route_lanes(c, lane_index), s_lead, v_lead, v_lead, parked=stopped)
    agents = [leader, *_oncoming(make, c, rng, 480)]
    for i in range(n_forward):
        if i == lane_index:
            continue
        adjacent = abs(i - lane_index) == 1
        if blocked and adjacent:  # the neighbouring lane is as slow: nothing to gain, no gap to take
            s = s_lead + float(rng.uniform(-15, 10))
            while s > 5.0:
                agents.append(make(_route_lanes(c, i), s, v_lead, v_lead, parked=stopped))
                s -= float(rng.uniform(9, 14))
        elif rng.random() < 0.5:
            agents.append(make(_route_lanes(c, i), s_lead + float(rng.uniform(90, 160)), speed * 0.9))
    cause = "slow leader, adjacent lane occupied" if blocked else "slow leader, adjacent lane free"
    ep = Episode(road, ego, agents, DURATION, "overtake", blocked, cause)

    def anchor(trace):
        if blocked:  # same moment the free case would change lanes: 35 m behind the leader
            gap = np.linalg.norm(trace.agent_pose[:, 0, :2] - trace.ego[:, :2], axis=1)
            t = first_time(trace.t, gap < 40.0)
            return None if t is None else t - float(rng.uniform(0.5, 2.0))
        events = [e for e in trace.lc_events if e[0] == direction]
        return None if not events else events[0][2] - float(rng.uniform(2.5, 3.8))

    return ep, anchor


def lane_drop(rng, prefix, twin=False):
    """The ego's lane ends ahead (change toward the lane that continues); twin: ego already there."""
    n_forward = int(rng.choice([2, 3]))
    side = str(rng.choice(["left", "right"]))
    s_drop = float(rng.uniform(270, 310))
    c, road, speed = _road(rng, n_forward=n_forward, drop=(side, s_drop))
    make = AgentFactory(road, rng, prefix)
    dropping = 0 if side == "left" else n_forward - 1
    lane_index = dropping + (1 if side == "left" else -1) if twin else dropping
    s0 = s_drop - float(rng.uniform(190, 230))
    ego = _ego(road, c, lane_index, s0, speed, rng)
    agents = _oncoming(make, c, rng, 480)
    for i in range(n_forward):
        if i != dropping and i != lane_index and rng.random() < 0.5:
            agents.append(make(_route_lanes(c, i), s0 + float(rng.uniform(80, 150)), speed * 0.9))
    ep = Episode(
        road,
        ego,
        agents,
        DURATION,
        "lane_drop",
        twin,
        "ego lane continues" if twin else f"{side} lane ends ahead",
    )
    direction = 1 if side == "right" else -1

    def anchor(trace):
        if twin:
            s, _ = road.lanes[c.forward[0][lane_index]].centerline.project(trace.ego[:, :2])
            t = first_time(trace.t, s > s_drop - 105.0)
            return None if t is None else t - float(rng.uniform(0.0, 1.5))
        events = [e for e in trace.lc_events if e[0] == direction]
        return None if not events else events[0][2] - float(rng.uniform(2.5, 3.8))

    return ep, anchor
