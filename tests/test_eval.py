"""The PDM score on hand-built scenes with known answers: tracker, NC, DAC, DDC, TLC, LK, TTC, comfort, EP."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from walt.eval import ScoringScene, comfort, extended_comfort, pdm_closed, simulate
from walt.eval import metrics as m
from walt.eval.score import epdms, pdms, score, score_proposals
from walt.eval.simulate import AX, HEADING, NUM_STATES, VX, Y, interpolate_plan, sample_reference, simulate_plans

T = np.arange(41) * 0.1
T51 = np.arange(51) * 0.1
LANE_W = 3.5


def rect(x0, x1, y0, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]], dtype=float)


def make_cache(objects=(), lanes=None, intersections=(), lights=(), speed=10.0, reference=None, human=None, token="s0"):
    """A straight two-lane road along +x: lane ``right`` (y in [-3.5, 0], the ego's, on route) and lane
    ``left`` (y in [0, 3.5], on route unless told otherwise); ego rear axle at (0, -1.75) heading 0."""
    lanes = lanes or {"right": (rect(-100, 400, -LANE_W, 0), True), "left": (rect(-100, 400, 0, LANE_W), True)}
    ego = np.array([0.0, -1.75, 0.0, speed, 0.0, 0.0, 0.0])
    names, kinds, sizes, vel0, head0, poses, vels = [], [], [], [], [], [], []
    for k, o in enumerate(objects):
        names.append(o.get("token", f"obj{k}"))
        kinds.append(o.get("type", "vehicle"))
        sizes.append(o.get("size", (4.5, 2.0, 1.6)))
        v = np.asarray(o.get("velocity", (0.0, 0.0)), dtype=float)
        p0 = np.asarray(o["pose"], dtype=float)
        track = np.stack([p0[0] + v[0] * T51, p0[1] + v[1] * T51, np.full(51, p0[2])], -1)
        vel0.append(v)
        head0.append(p0[2])
        poses.append(track)
        vels.append(np.broadcast_to(v, (51, 2)))
    n = len(objects)
    red = np.array([[bool(light["red"]) for light in lights]] * 9, dtype=bool).reshape(9, len(lights))
    human = human if human is not None else np.stack([speed * 0.5 * np.arange(1, 9), np.zeros(8), np.zeros(8)], -1)
    past_t = np.array([-1.5, -1.0, -0.5, 0.0])
    past = np.stack([np.r_[speed * t, -1.75, 0.0, speed, 0.0, 0.0, 0.0] for t in past_t])
    return {
        "format": "walt-metric-cache",
        "version": 1,
        "token": token,
        "log_name": "log",
        "map_name": "map",
        "timestamp_us": 0,
        "ego_state": ego,
        "human_trajectory": human,
        "past_human_trajectory": {"states": past, "times_s": past_t},
        "observation": {
            "tokens": np.array(names, dtype=str),
            "types": np.array(kinds, dtype=str),
            "sizes": np.array(sizes, dtype=float).reshape(n, 3),
            "first_velocity": np.array(vel0, dtype=float).reshape(n, 2),
            "first_heading": np.array(head0, dtype=float),
            "times_s": T51,
            "poses": np.stack(poses, 1) if n else np.zeros((51, 0, 3)),
            "velocities": np.stack(vels, 1) if n else np.zeros((51, 0, 2)),
        },
        "drivable_map": {
            "ROADBLOCK": {"ids": ["rb"], "polygons": [rect(-100, 400, -LANE_W, LANE_W)]},
            "LANE": {"ids": list(lanes), "polygons": [p for p, _ in lanes.values()]},
            "LANE_CONNECTOR": {
                "ids": [light["id"] for light in lights],
                "polygons": [light["polygon"] for light in lights],
            },
            "INTERSECTION": {"ids": [f"x{i}" for i in range(len(intersections))], "polygons": list(intersections)},
        },
        "route_lane_ids": [k for k, (_, on) in lanes.items() if on] + [light["id"] for light in lights],
        "centerline": np.stack([np.arange(-100, 400, 0.5), np.full(1000, -1.75), np.zeros(1000)], -1),
        "traffic_lights": {
            "ids": np.arange(len(lights)),
            "polygons": [light["polygon"] for light in lights],
            "on_route": np.ones(len(lights), dtype=bool),
            "is_red": red,
            "is_red_10hz": red[np.arange(41) // 5],
        },
        "pdm_closed": None if reference is None else {"poses": reference},
    }


def scene(**kw) -> ScoringScene:
    return ScoringScene.from_cache(make_cache(**kw))


def drive(speed=10.0, y=-1.75, accel=0.0, x0=0.0, heading=0.0, vy=0.0):
    """States (1, 41, 11) of a constant-acceleration straight drive (no tracker)."""
    s = np.zeros((1, 41, NUM_STATES))
    v = np.maximum(speed + accel * T, 0.0)
    dist = np.cumsum(np.r_[0.0, (v[1:] + v[:-1]) / 2 * 0.1])
    s[0, :, 0] = x0 + dist * np.cos(heading)
    s[0, :, 1] = y + dist * np.sin(heading) + vy * T
    s[0, :, HEADING] = heading
    s[0, :, VX] = v
    s[0, :, AX] = accel
    return s


# ------------------------------------------------------------------------------------ simulation


def test_the_tracker_follows_a_straight_constant_speed_reference_exactly_and_a_gentle_curve_closely():
    ref = np.stack([5 + 10 * T * np.cos(0.7), 3 + 10 * T * np.sin(0.7), np.full(41, 0.7)], -1)[None]
    states = simulate(np.array([[5, 3, 0.7, 10, 0, 0, 0.0]]), ref)
    assert states.shape == (1, 41, 11) and np.allclose(states[0, 0, :7], [5, 3, 0.7, 10, 0, 0, 0])
    assert np.abs(states[0, :, :3] - ref[0]).max() < 1e-9
    radius, yaw = 200.0, 10 * T / 200.0
    curve = np.stack([radius * np.sin(yaw), radius * (1 - np.cos(yaw)), yaw], -1)[None]
    states = simulate(np.array([[0, 0, 0, 10, 0, 0, 0.0]]), curve)
    assert np.abs(states[0, :, :2] - curve[0, :, :2]).max() < 0.3
    # 8 local poses at 0.5 s -> the same straight 10 Hz reference
    plan = np.stack([10 * 0.5 * np.arange(1, 9), np.zeros(8), np.zeros(8)], -1)[None]
    assert np.allclose(
        interpolate_plan(np.array([[0, 0, 0, 10, 0, 0, 0.0]]), plan), np.stack([10 * T, 0 * T, 0 * T], -1)
    )


def test_plans_and_the_reference_are_sampled_at_navsims_microseconds():
    """navsim converts stamps through float seconds from the scene's start and truncates to integer
    microseconds: from 1650000003.8 s the samples j = 1, 6, 11, ... land 1 us early (knots exact), from
    1650000004.7 s every plan pose and most samples do."""
    init = np.array([[0, 0, 0, 10, 0, 0, 0.0]])
    plan = np.stack([10 * 0.5 * np.arange(1, 9), np.zeros(8), np.zeros(8)], -1)[None]
    exact = np.stack([10 * T, 0 * T, 0 * T], -1)[None]
    assert np.array_equal(interpolate_plan(init, plan, start_us=0), interpolate_plan(init, plan))
    early = np.isin(np.arange(41), np.arange(1, 41, 5))
    for out in (
        interpolate_plan(init, plan, start_us=1_650_000_003_800_000),
        sample_reference(exact, 1_650_000_003_800_000),
    ):
        assert np.allclose(out[0, early, 0], 10 * T[early] - 1e-5, rtol=0, atol=1e-12)
        assert np.allclose(out[0, ~early, 0], 10 * T[~early], rtol=0, atol=1e-12)
    # every pose at t0 + 0.5 (k + 1) s - 1 us; sample 5 (t0 + 0.5 s exactly) is then 1 us past pose 1
    out = interpolate_plan(init, plan, start_us=1_650_000_004_700_000)[0, :, 0]
    assert out[0] == 0.0 and abs(out[5] - 5.0) < 1e-9
    assert abs(out[1] - (0.1 - 1e-6) * 5.0 / 0.499999) < 1e-9
    assert np.array_equal(sample_reference(exact), exact)


def test_the_speed_fit_penalises_accelerations_with_navsims_matrix():
    """navsim writes +I into columns 1: and then assigns -I into columns :-1 (overwriting the +1s)."""
    from walt.eval.simulate import navsim_jerk_matrix

    expected = np.array([[-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 1.0]])
    assert np.array_equal(navsim_jerk_matrix(3), expected)
    overwritten = np.zeros((3, 4))
    overwritten[:, 1:] = np.eye(3)
    overwritten[:, :-1] = -np.eye(3)
    assert np.array_equal(navsim_jerk_matrix(3), overwritten)
    # so a constant-acceleration reference is not fitted exactly (a difference penalty would be zero there)
    t = T[:, None]
    ref = np.concatenate([5 * t + 0.5 * 1.0 * t**2, 0 * t, 0 * t], -1)[None]
    from walt.eval.simulate import reference_profiles

    speed, curvature = reference_profiles(ref)
    assert np.abs(curvature).max() < 1e-9
    exact = 5 + 1.0 * (T[:-1] + 0.05)  # mean speed over each 0.1 s step
    assert 1e-4 < np.abs(speed[0] - exact).max() < 0.2


# -------------------------------------------------------------------------------------------- NC


def _nc(sc, states):
    area = m.ego_area(sc, states)
    return m.no_at_fault_collisions(sc, states, area, np.ones(len(sc.object_tokens), dtype=bool))[0]


def test_collisions_at_fault_and_not():
    ego = drive(5.0)
    rear_ender = {"pose": (-12.0, -1.75, 0.0), "velocity": (15.0, 0.0)}
    assert _nc(scene(objects=[rear_ender], speed=5.0), ego) == 1.0  # rear-ended by a faster car
    stopped = {"pose": (20.0, -1.75, 0.0)}
    assert _nc(scene(objects=[stopped]), drive(10.0)) == 0.0  # driving into a stopped car ahead
    cone = {"pose": (20.0, -1.75, 0.0), "type": "traffic_cone", "size": (0.5, 0.5, 0.8)}
    assert _nc(scene(objects=[cone]), drive(10.0)) == 0.5  # a static object
    # a car drifting in from the left lane touches the ego's side: not at fault inside one lane ...
    side = {"pose": (1.461, 1.5, 0.0), "velocity": (10.0, -1.0)}  # alongside, 1 m/s to the right
    sc, ego = scene(objects=[side]), drive(10.0)
    area = m.ego_area(sc, ego)
    assert any(shapely.intersects(area.polygons[0, t], sc.object_polygons[t, 0]) for t in range(41))  # they touch
    assert _nc(sc, ego) == 1.0
    # ... at fault while the ego straddles the two lanes
    assert _nc(scene(objects=[side]), drive(10.0, y=-0.6)) == 0.0
    assert _nc(scene(), drive(0.0)) == 1.0


# ---------------------------------------------------------------------------------- DAC, TLC, DDC, LK


def test_drivable_area_one_corner_out():
    sc = scene()
    assert m.drivable_area_compliance(m.ego_area(sc, drive(10.0)))[0] == 1.0
    # 2.297 m wide: at y = -2.25 the right corners reach -3.40 (in); at -2.40 they reach -3.55 (out)
    assert m.drivable_area_compliance(m.ego_area(sc, drive(10.0, y=-2.25)))[0] == 1.0
    states = drive(10.0, y=-2.25)
    states[0, 30:, Y] = -2.40  # only late, only the right side
    assert m.drivable_area_compliance(m.ego_area(sc, states))[0] == 0.0


def test_traffic_light_compliance_on_red_connectors():
    connector = rect(30, 40, -LANE_W, 0)
    red = {"id": "c1", "polygon": connector, "red": True}
    sc = scene(lights=[red])
    assert m.traffic_light_compliance(sc, m.ego_area(sc, drive(10.0)))[0] == 0.0  # crosses x = 30 .. 40 at red
    assert m.traffic_light_compliance(sc, m.ego_area(sc, drive(2.0)))[0] == 1.0  # stops short (front at 12 m)
    green = scene(lights=[red | {"red": False}])
    assert m.traffic_light_compliance(green, m.ego_area(green, drive(10.0)))[0] == 1.0


@pytest.mark.parametrize(("speed", "expected"), [(1.5, 1.0), (2.0, 0.5), (5.4, 0.5), (6.0, 0.0)])
def test_driving_direction_thresholds(speed, expected):
    """In the oncoming lane the 1 s window sums 11 steps of 0.1 v: 1.65 / 2.2 / 5.94 / 6.6 m."""
    lanes = {"right": (rect(-100, 400, -LANE_W, 0), False), "left": (rect(-100, 400, 0, LANE_W), True)}
    sc = scene(lanes=lanes)
    assert m.driving_direction_compliance(m.ego_area(sc, drive(speed)), "v2")[0] == expected


def test_lane_keeping_counts_twenty_steps_outside_intersections():
    sc = scene()
    assert m.lane_keeping(sc, m.ego_area(sc, drive(10.0, y=-1.35)))[0] == 1.0  # 0.4 m off
    assert m.lane_keeping(sc, m.ego_area(sc, drive(10.0, y=-1.15)))[0] == 0.0  # 0.6 m off for 41 steps
    # centres at x = 1.461 + t (1 m/s): an intersection over steps 10 ... 30 leaves 10 + 10 = 20 counted steps
    box = rect(1.461 + 0.95, 1.461 + 3.05, -10, 10)
    slow = drive(1.0, y=-1.15)
    assert m.lane_keeping(scene(intersections=[box]), m.ego_area(scene(intersections=[box]), slow))[0] == 0.0
    box = rect(1.461 + 0.95, 1.461 + 3.15, -10, 10)  # steps 10 ... 31: 10 + 9 = 19 steps
    assert m.lane_keeping(scene(intersections=[box]), m.ego_area(scene(intersections=[box]), slow))[0] == 1.0


# ------------------------------------------------------------------------------------------- TTC


def test_time_to_collision_stationary_car_ahead_and_beside():
    ego = drive(10.0)
    ahead = {"pose": (4.049 + 8.0 + 2.25, -1.75, 0.0)}  # rear bumper 8 m ahead of the ego's front
    beside = {"pose": (4.049 + 8.0 + 2.25, 1.75, 0.0)}
    for version in ("v1", "v2"):
        sc = scene(objects=[ahead])
        area = m.ego_area(sc, ego)
        assert m.time_to_collision(sc, ego, area, np.ones(1, dtype=bool), version)[0] == 0.0
        sc = scene(objects=[beside])
        area = m.ego_area(sc, ego)
        assert m.time_to_collision(sc, ego, area, np.ones(1, dtype=bool), version)[0] == 1.0


# ------------------------------------------------------------------------------------------ comfort


def test_comfort_checks():
    smooth = drive(10.0)
    assert comfort(smooth, "v1").all() and comfort(smooth, "v2").all()
    hard = drive(15.0, accel=-6.0)  # lon. acceleration below -4.05 m/s^2
    c = comfort(hard, "v2")[0]
    assert not c[0] and c[1] and c[4] and c[5]
    jerky = drive(10.0)
    jerky[0, :, AX] = np.where(T < 2.0, 1.5, -3.5)  # a 5 m/s^2 step of the acceleration at 2 s
    c = comfort(jerky, "v2")[0]
    assert c[0] and c[2] and not c[3]  # within the acceleration bounds, not the longitudinal jerk bound
    assert comfort(jerky, "v1")[0][2:4].all()  # v1 fits one quadratic over the 4 s: no jerk left in the step
    # two plans over the same absolute times: identical -> comfortable; one braking, one not -> not
    a = simulate_plans(
        np.array([[0, 0, 0, 10, 0, 0, 0.0]]), np.stack([5 * np.arange(1, 9), 0 * T[:8], 0 * T[:8]], -1)[None]
    )
    assert extended_comfort(a[:, 5:], a[:, 5:])[0]
    assert not extended_comfort(a[:, 5:], hard[:, :-5])[0]


# ------------------------------------------------------------------------------------- EP and scores


def test_progress_normalisation_and_the_v1_halving():
    cone = {"pose": (30.0, -1.75, 0.0), "type": "traffic_cone", "size": (0.5, 0.5, 0.8)}
    sc = scene(objects=[cone])
    both = np.concatenate([drive(10.0, y=1.75), drive(10.0)])  # reference in the left lane, agent hits the cone
    v1 = score_proposals(sc, both, "v1")
    v2 = score_proposals(sc, both, "v2")
    assert v1["nc"][1] == 0.5 and v1["progress"][0] == pytest.approx(v1["progress"][1])
    assert v1["ep"][1] == pytest.approx(0.5) and v2["ep"][1] == pytest.approx(1.0)  # v1 halves EP with NC = 0.5
    slow = np.concatenate([drive(1.0), drive(0.5)])  # best admissible progress 4 m <= 5 m
    assert np.all(score_proposals(scene(), slow, "v2")["ep"] == 1.0)


def test_scores_by_hand_and_the_human_filter():
    row = {"nc": 1.0, "dac": 1.0, "ttc": 1.0, "ep": 0.5, "c": 1.0}
    assert pdms(row) == pytest.approx((5 + 2.5 + 2) / 12)
    row2 = {"nc": 1.0, "dac": 1.0, "ddc": 0.5, "tlc": 1.0, "ep": 1.0, "ttc": 1.0, "lk": 1.0, "hc": 1.0}
    assert epdms(row2 | {"ec": 0.0}) == pytest.approx(0.5 * 14 / 16)
    assert epdms(row2 | {"ec": float("nan")}) == pytest.approx(0.5)
    straight = np.stack([10 * T, -1.75 + 0 * T, 0 * T], -1)
    off_road = np.stack([5 * 0.5 * np.arange(1, 9), -3.0 * np.ones(8), np.zeros(8)], -1)  # leaves the road
    # the human leaves the road too: DAC (exactly 0 for the human) is filtered to 1 for the agent
    sc = ScoringScene.from_cache(make_cache(reference=straight, human=off_road))
    (r,) = score([sc], off_road[None])
    assert r["v1_dac"] == 0.0 and r["v2_dac"] == 1.0
    # a human that stays on the road filters nothing
    sc = ScoringScene.from_cache(make_cache(reference=straight))
    (r,) = score([sc], off_road[None])
    assert r["v2_dac"] == 0.0 and r["v2_epdms"] == 0.0 and math.isnan(r["v2_ec"])


def test_pdm_closed_stops_behind_a_stopped_car_and_ignores_the_future():
    stopped = {"pose": (40.0, -1.75, 0.0)}
    sc = scene(objects=[stopped])
    ref = pdm_closed(sc, speed_limit=12.0)
    states = simulate(sc.ego_state[None], ref["poses"][None])
    assert _nc(sc, states) == 1.0 and ref["poses"][-1, 0] < 40.0 - 2.25 - 4.049
    # objects that appear only later (not detected now) do not change it
    later = dict(make_cache(objects=[stopped]))
    cache = make_cache(objects=[stopped, {"pose": (15.0, 5.0, 0.0), "velocity": (0.0, -2.0)}])
    cache["observation"]["poses"][0, 1] = np.nan  # the second object is not there at t = 0
    assert np.allclose(pdm_closed(ScoringScene.from_cache(cache), 12.0)["poses"], ref["poses"])
    assert later["token"] == "s0"


# ------------------------------------------------------------------------------------ NAVSIM export


def test_export_needs_navsims_devkit(tmp_path):
    from walt.eval.export import devkit_available, write_submission

    plans = {"tok": np.zeros((8, 3), dtype=np.float32)}
    if devkit_available():
        pytest.skip("navsim's devkit is installed: the round trip below covers it")
    with pytest.raises(ImportError, match="not the PyPI package"):
        write_submission(plans, tmp_path / "sub.pkl", "v2", "team", ["a"], "e", "i", "c")


def test_submission_round_trip(tmp_path):
    pytest.importorskip(
        "navsim.common.dataclasses", reason="navsim's devkit (github.com/autonomousvision/navsim) is not installed"
    )
    import pickle

    from walt.eval.export import write_submission

    poses = np.stack([np.arange(1, 9) * 2.0, np.zeros(8), np.zeros(8)], -1).astype(np.float32)
    path = write_submission({"tok": poses}, tmp_path / "sub.pkl", "v2", "team", ["a", "b"], "e@x", "inst", "here")
    sub = pickle.loads(path.read_bytes())
    assert sub["team_name"] == "team" and sub["country / region"] == "here"
    traj = sub["first_stage_predictions"][0]["tok"]
    assert np.allclose(traj.poses, poses) and traj.trajectory_sampling.interval_length == 0.5
