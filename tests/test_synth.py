"""The embedded world: determinism, reader round trip, expert quality, labels, maps, caches, CLI."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString
from shapely.ops import unary_union

from walt.data.behavior import CLASS_INDEX, class_name
from walt.data.index import SceneFilter, SceneIndex
from walt.data.navsim import read_log, scenes_from_log
from walt.data.navsim.geometry import absolute_to_relative, quaternion_yaw
from walt.data.synth import RoadMap, WorldConfig, draw_episode, generate
from walt.data.synth.builders import SHOULDER, Arm, Ids, corridor, junction
from walt.data.synth.metric_cache import observed_objects
from walt.data.synth.polyline import reference_line
from walt.eval.metric_cache import read_metric_cache

PACIFICA = {"length": 5.176, "width": 2.297, "rear_to_center": 1.461}


def _world_cfg(**logs):
    return WorldConfig(logs={"train": 0, "val": 0, "test": 0, **logs}, workers=2, progress=False)


@pytest.fixture(scope="session")
def world(tmp_path_factory):
    """A few hundred scenes of the embedded world with the shipped template weights."""
    from omegaconf import OmegaConf

    from walt._conf import config_dir

    shipped = OmegaConf.to_container(OmegaConf.load(Path(config_dir()) / "world" / "embedded.yaml"))
    shipped.pop("kind"), shipped.pop("defaults")  # the file's own scale presets: not world options
    cfg = WorldConfig.from_dict({**shipped, "logs": {"train": 60, "val": 8, "test": 8}, "progress": False})
    root = tmp_path_factory.mktemp("world")
    result = generate(cfg, root)
    return cfg, root, result


def _pose(frame):
    return np.array([*frame["ego2global_translation"][:2], quaternion_yaw(frame["ego2global_rotation"])])


def _footprint(pose):
    c, s = np.cos(pose[2]), np.sin(pose[2])
    f, left = np.array([c, s]), np.array([-s, c])
    centre = pose[:2] + PACIFICA["rear_to_center"] * f
    hl, hw = PACIFICA["length"] / 2, PACIFICA["width"] / 2
    return np.array(
        [
            centre + hl * f + hw * left,
            centre - hl * f + hw * left,
            centre - hl * f - hw * left,
            centre + hl * f - hw * left,
        ]
    )


def _boxes(frame):
    ego = _pose(frame)
    out = []
    for box in frame["anns"]["gt_boxes"]:
        c, s = np.cos(ego[2]), np.sin(ego[2])
        xy = ego[:2] + np.array([c * box[0] - s * box[1], s * box[0] + c * box[1]])
        out.append(shapely.Polygon(_footprint_box(xy, ego[2] + box[6], box[3], box[4])))
    return out


def _footprint_box(xy, yaw, length, width):
    f, left = np.array([np.cos(yaw), np.sin(yaw)]), np.array([-np.sin(yaw), np.cos(yaw)])
    return [xy + a * length / 2 * f + b * width / 2 * left for a, b in ((1, 1), (-1, 1), (-1, -1), (1, -1))]


# ---------------------------------------------------------------------------------------------- determinism


def test_same_seed_gives_byte_identical_worlds_with_1_and_2_workers(tmp_path):
    cfg = _world_cfg(train=3, val=2, test=1)
    one, two = tmp_path / "one", tmp_path / "two"
    generate(WorldConfig(**{**cfg.__dict__, "workers": 1}), one)
    generate(WorldConfig(**{**cfg.__dict__, "workers": 2}), two)
    files = sorted(p.relative_to(one) for p in one.rglob("*") if p.is_file() and p.suffix != ".csv")
    assert len(files) > 10 and files == sorted(
        p.relative_to(two) for p in two.rglob("*") if p.is_file() and p.suffix != ".csv"
    )
    for rel in files:
        assert (one / rel).read_bytes() == (two / rel).read_bytes(), rel


def test_interrupted_generation_resumes(tmp_path):
    cfg = _world_cfg(train=3, val=1, test=0)
    generate(cfg, tmp_path)
    log = tmp_path / "navsim_logs" / "train" / "embedded-train-00001.pkl"
    before = log.read_bytes()
    keep = tmp_path / "navsim_logs" / "train" / "embedded-train-00000.pkl"
    stamp = keep.stat().st_mtime_ns
    log.unlink()  # as if the run died before writing this log (and its marker)
    (tmp_path / "done" / "train" / "embedded-train-00001.json").unlink()
    generate(cfg, tmp_path)
    assert log.read_bytes() == before and keep.stat().st_mtime_ns == stamp


# ---------------------------------------------------------------------------------------------- reader


def test_reader_targets_equal_the_simulators_poses(world):
    cfg, root, _ = world
    drawn = draw_episode(cfg, "val", 3)
    frames = read_log(root / "navsim_logs" / "val" / "embedded-val-00003.pkl")
    scenes = scenes_from_log(frames, frame_interval=1)
    assert len(scenes) == cfg.scenes_per_log["val"]
    c, s = np.cos(drawn.transform[2]), np.sin(drawn.transform[2])

    def glob(t):  # the simulator's rear-axle pose at time t, moved into the global frame by hand
        x, y, h = drawn.trace.ego[int(round(t / 0.1)), :3]
        return np.array(
            [c * x - s * y + drawn.transform[0], s * x + c * y + drawn.transform[1], h + drawn.transform[2]]
        )

    for j, scene in enumerate(scenes):
        t = drawn.t0 + 0.5 * j
        want = absolute_to_relative(np.stack([glob(t + 0.5 * (k + 1)) for k in range(8)]), glob(t))
        np.testing.assert_allclose(scene.trajectory, want, atol=1e-6)
        np.testing.assert_allclose(scene.ego_status[0], drawn.trace.ego[int(round(t / 0.1)), 3], atol=1e-9)
        assert scene.recorded["template"] == drawn.episode.template


def test_index_takes_the_recorded_labels(world):
    _, root, result = world
    logs = sorted((root / "navsim_logs" / "test").glob("*.pkl"))
    index = SceneIndex.build(logs, SceneFilter(frame_interval=1), progress=False)
    recorded = {
        tok: b
        for s in result["logs"]
        if s["split"] == "test"
        for tok, b in zip(s["tokens"], s["behavior"], strict=True)
    }
    assert index.arrays["recorded"].all() and len(index) == len(recorded)
    assert [recorded[t] for t in index.tokens] == index.arrays["behavior"].tolist()
    assert all(index.arrays["template"]) and index.arrays["behavior_rule"].dtype == np.int8


# ---------------------------------------------------------------------------------------------- expert quality


def test_expert_drives_cleanly(world):
    """Scorer-footprint checks on the logged 2 Hz frames of every scene's 4 s future."""
    _, root, result = world
    failures = Counter()
    scenes = 0
    for split in ("train", "val", "test"):
        for log in sorted((root / "navsim_logs" / split).glob("*.pkl")):
            frames = read_log(log)
            road = RoadMap.load(root / "maps" / f"{log.stem}.json")
            route = [int(r) for r in frames[0]["roadblock_ids"]]
            route_lanes = road.route_lane_ids(route)
            lanes_union = unary_union([road.lanes[i].polygon for i in route_lanes])
            for current in range(3, len(frames) - 10):
                scenes += 1
                bad = set()
                for frame in frames[current : current + 9]:
                    corners = _footprint(_pose(frame))
                    ego = shapely.Polygon(corners)
                    if not shapely.contains_xy(road.drivable_area, corners[:, 0], corners[:, 1]).all():
                        bad.add("drivable")
                    if any(ego.intersects(b) for b in _boxes(frame)):
                        bad.add("collision")
                    red = [lane for lane, is_red in frame["traffic_lights"] if is_red and lane in route_lanes]
                    if any(ego.intersects(road.lanes[lane].polygon) for lane in red):
                        bad.add("red_light")
                    if not lanes_union.contains(shapely.Point(corners.mean(axis=0))):
                        bad.add("oncoming")
                failures.update(bad)
    assert scenes > 300
    for check in ("drivable", "collision", "red_light", "oncoming"):
        assert failures[check] / scenes <= 0.01, (check, failures[check], scenes)
    # the generator's own 10 Hz checks agree
    flags = Counter()
    for s in result["logs"]:
        for check, values in s["clean"].items():
            flags[check] += values.count(False)
    assert all(v / scenes <= 0.01 for v in flags.values()), flags


# ---------------------------------------------------------------------------------------------- labels


def test_classes_commands_and_causes(world):
    _, root, result = world
    behavior = [b for s in result["logs"] for b in s["behavior"]]
    command = [c for s in result["logs"] for c in s["command"]]
    counts = Counter(class_name(b) for b in behavior)
    n = len(behavior)
    # every class represented in these 76 logs; at the default size each holds >= 10% of the scenes
    # (experiments/results/embedded_world.md)
    assert all(counts[name] / n >= 0.03 for name in CLASS_INDEX), counts
    pairs = Counter(zip(behavior, command, strict=True))
    left, straight, right = 0, 1, 2
    for turn, same, opposite in ((CLASS_INDEX["left_turn"], left, right), (CLASS_INDEX["right_turn"], right, left)):
        total = sum(v for (b, _), v in pairs.items() if b == turn)
        assert pairs[(turn, opposite)] == 0 and pairs[(turn, same)] >= 0.7 * total
    for lc in (CLASS_INDEX["left_lane_change"], CLASS_INDEX["right_lane_change"]):
        assert pairs[(lc, straight)] == sum(v for (b, _), v in pairs.items() if b == lc)  # NAVSIM's command rule


def _lane_change_cause(frames, current, road):
    """A slow or stopped vehicle ahead in the ego's lane, or the ego's lane ending, in the history frames."""
    route = [int(r) for r in frames[0]["roadblock_ids"]]
    on_route = set(road.route_lane_ids(route))
    for frame in frames[current - 3 : current + 1]:
        ego = _pose(frame)
        lanes = [ln for ln in road.lanes_at(ego[:2]) if ln in on_route]
        if not lanes:
            continue
        lane = road.lanes[lanes[0]]
        if not lane.successors:
            return "lane end"
        v_ego = float(np.hypot(*frame["ego_dynamic_state"][:2]))
        for box, vel in zip(frame["anns"]["gt_boxes"], frame["anns"]["gt_velocity_3d"], strict=True):
            c, s = np.cos(ego[2]), np.sin(ego[2])
            xy = ego[:2] + np.array([c * box[0] - s * box[1], s * box[0] + c * box[1]])
            slow = np.hypot(*vel[:2]) < min(v_ego - 1.5, 0.7 * lane.speed_limit)
            if slow and 0 < box[0] < 70 and lane.polygon.contains(shapely.Point(*xy)):
                return "slow leader"
    return None


def test_every_lane_change_has_a_visible_cause(world):
    _, root, _ = world
    changes = causes = 0
    for split in ("train", "val", "test"):
        for log in sorted((root / "navsim_logs" / split).glob("*.pkl")):
            frames = read_log(log)
            road = None
            for current in range(3, len(frames) - 10):
                label = frames[current]["walt"]["behavior"]
                if label not in (CLASS_INDEX["left_lane_change"], CLASS_INDEX["right_lane_change"]):
                    continue
                road = road or RoadMap.load(root / "maps" / f"{log.stem}.json")
                changes += 1
                causes += _lane_change_cause(frames, current, road) is not None
    assert changes > 20 and causes == changes


# ---------------------------------------------------------------------------------------------- maps


def test_map_geometry(world):
    _, root, _ = world
    maps = sorted((root / "maps").glob("*.json"))
    assert len(maps) == 76
    junctions = 0
    for path in maps:
        road = RoadMap.load(path)
        for rb_id, poly in road.layers["ROADBLOCK"].items():
            # the lanes tile their roadblock but for the kerb-side shoulder beyond the outermost lane
            tiles = unary_union([road.lanes[i].polygon for i in road.roadblocks[rb_id].lanes])
            assert tiles.difference(poly).area < 1e-6 * poly.area, (path.name, rb_id)
            kerb = LineString(road.lanes[road.roadblocks[rb_id].lanes[-1]].right_boundary)
            shoulder = poly.difference(tiles)
            assert shoulder.area == pytest.approx(SHOULDER * kerb.length, rel=0.02), (path.name, rb_id)
            assert shoulder.difference(kerb.buffer(SHOULDER + 0.03)).area < 1e-6 * poly.area, (path.name, rb_id)
        inters = list(road.layers["INTERSECTION"].values())
        for lane_id, poly in road.layers["LANE_CONNECTOR"].items():
            lane = road.lanes[lane_id]
            (pred,), (succ,) = lane.predecessors, lane.successors
            assert not road.lanes[pred].connector and not road.lanes[succ].connector
            for mine, theirs in (
                (lane.centerline.points[0], road.lanes[pred].centerline.points[-1]),
                (lane.centerline.points[-1], road.lanes[succ].centerline.points[0]),
                (lane.left_boundary[0], road.lanes[pred].left_boundary[-1]),
                (lane.right_boundary[-1], road.lanes[succ].right_boundary[0]),
            ):
                np.testing.assert_allclose(mine, theirs, atol=1e-3)
            assert any(i.buffer(1e-6).contains(poly) for i in inters), (path.name, lane_id)
            assert lane.light in road.lights and lane_id in road.lights[lane.light].connectors
        junctions += bool(inters)
    assert junctions > 5


def test_the_tracked_expert_stays_drivable_through_junction_turns(tmp_path):
    """The scorer's tracker (zero initial steering) lags the expert in tight turns; the kerb shoulder
    keeps the tracked human on the drivable area, so the human's DAC is a clean reference."""
    from walt.eval import ScoringScene
    from walt.eval import metrics as m
    from walt.eval.simulate import simulate_plans
    from walt.eval.split import metric_cache_paths

    turns = {"turn_left": 1.0, "turn_right": 1.0, "t_junction": 2.0}
    cfg = WorldConfig(logs={"train": 1, "val": 1, "test": 24}, templates=turns, workers=1, progress=False)
    generate(cfg, tmp_path)
    paths = metric_cache_paths(tmp_path / "metric_cache" / "test").values()
    scenes = [ScoringScene.from_cache(read_metric_cache(p)) for p in paths]
    assert len(scenes) == 120
    initial, human = np.stack([s.ego_state for s in scenes]), np.stack([s.human_trajectory for s in scenes])
    states = simulate_plans(initial, human, start_us=np.array([s.timestamp_us for s in scenes]))
    dac = [m.drivable_area_compliance(m.ego_area(s, st[None]))[0] for s, st in zip(scenes, states, strict=True)]
    assert np.mean(dac) >= 0.99


def test_impossible_maps_and_configs_fail_clearly():
    ref = reference_line(np.zeros(3), [("straight", 100.0)])
    with pytest.raises(ValueError, match="impossible road"):
        corridor(Ids(), ref, 0, 2, 3.5, 12.0)
    with pytest.raises(ValueError, match="impossible lane drop"):
        corridor(Ids(), ref, 1, 1, 3.5, 12.0, drop=("left", 50.0))
    with pytest.raises(ValueError, match="impossible junction"):
        junction(Ids(), [Arm(0.0, 1, 1), Arm(np.pi, 1, 1)], 3.5, 12.0, (10.0, 3.0, 2.0))
    arms = [Arm(0.0, 2, 1), Arm(np.pi / 2, 1, 1), Arm(np.pi, 2, 1), Arm(-np.pi / 2, 1, 1)]
    with pytest.raises(ValueError, match="through lane"):
        junction(Ids(), arms, 3.5, 12.0, (10.0, 3.0, 2.0))
    with pytest.raises(ValueError, match="logs.train must be an integer >= 0"):
        WorldConfig(logs={"train": -1, "val": 1, "test": 1})
    with pytest.raises(ValueError, match="unknown world template"):
        WorldConfig(templates={"drift": 1.0})
    with pytest.raises(ValueError, match="positive sum"):
        WorldConfig(templates={"cruise": 0.0})
    with pytest.raises(ValueError, match="scenes_per_log"):
        WorldConfig(scenes_per_log={"train": 0, "val": 1, "test": 1})


# ---------------------------------------------------------------------------------------------- metric cache


def test_metric_caches(world):
    cfg, root, _ = world
    csv = (root / "metric_cache" / "test" / "metadata" / "metric_cache_metadata_node_0.csv").read_text().splitlines()
    assert csv[0] == "file_name" and len(csv) - 1 == cfg.logs["test"] * cfg.scenes_per_log["test"]
    cache = read_metric_cache(root / "metric_cache" / "test" / csv[1])  # relative to the split's cache folder
    token = Path(csv[1]).parent.name
    frames = read_log(root / "navsim_logs" / "test" / f"{cache['log_name']}.pkl")
    current = next(i for i, f in enumerate(frames) if f["token"] == token)
    scene = next(s for s in scenes_from_log(frames, frame_interval=1) if s.token == token)
    np.testing.assert_allclose(cache["human_trajectory"], scene.trajectory, atol=1e-9)
    np.testing.assert_allclose(cache["ego_state"][:3], _pose(frames[current]))
    assert cache["observation"]["poses"].shape[0] == 51 and cache["traffic_lights"]["is_red_10hz"].shape[0] == 41
    assert set(cache["drivable_map"]) == {"ROADBLOCK", "LANE", "LANE_CONNECTOR", "INTERSECTION"}
    assert cache["pdm_closed"] is None and set(cache["route_lane_ids"]) <= {
        str(i) for i in RoadMap.load(root / "maps" / f"{cache['log_name']}.json").lanes
    }


def _frame_with(boxes, tokens, ego=(0.0, 0.0, 0.0)):
    boxes = np.asarray(boxes, dtype=float).reshape(-1, 7)
    return {
        "ego2global_translation": np.array([ego[0], ego[1], 0.0]),
        "ego2global_rotation": np.array([np.cos(ego[2] / 2), 0, 0, np.sin(ego[2] / 2)]),
        "anns": {
            "gt_boxes": boxes,
            "gt_names": np.array(["vehicle"] * len(tokens)),
            "gt_velocity_3d": np.tile([2.0, 0.0, 0.0], (len(tokens), 1)),
            "track_tokens": list(tokens),
        },
    }


def test_observation_follows_navsims_rules():
    box = lambda x: [x, 5.0, 0.8, 4.5, 2.0, 1.6, 0.1]  # noqa: E731
    frames = [
        _frame_with([box(0.0)], ["a"]),
        _frame_with([box(10.0), box(3.0)], ["a", "b"]),
        _frame_with([box(20.0)], ["a"]),
    ] + [_frame_with([], [])] * 8
    obs = observed_objects(frames, 0.5 * np.arange(11))
    a, b = list(obs["tokens"]).index("a"), list(obs["tokens"]).index("b")
    np.testing.assert_allclose(obs["poses"][2, a], [4.0, 5.0, 0.1])  # linear between sightings at 0 and 0.5 s
    np.testing.assert_allclose(obs["poses"][10, a], [20.0, 5.0, 0.1])
    assert np.isnan(obs["poses"][11:, a]).all()  # gone after its last sighting
    np.testing.assert_allclose(obs["poses"][:, b], np.tile([3.0, 5.0, 0.1], (51, 1)))  # seen once: held
    np.testing.assert_allclose(obs["first_velocity"][a], [2.0, 0.0])


# ---------------------------------------------------------------------------------------------- CLI


@pytest.mark.slow
def test_walt_synth_from_another_folder(tmp_path):
    from helpers import run_cli

    bad = run_cli(tmp_path, "walt-synth", "world.logs.train=-2")
    assert bad.returncode != 0 and "world.logs.train must be an integer >= 0" in bad.stderr
    assert not (tmp_path / "walt-outputs" / "store" / "world").exists()  # failed before any work
    out = run_cli(tmp_path, "walt-synth", "scale=tiny", "preview=2", "world.progress=false")
    assert out.returncode == 0, out.stderr[-3000:]
    (entry,) = [p for p in (tmp_path / "walt-outputs" / "store" / "world").iterdir() if p.is_dir()]
    summary = json.loads((entry / "world.json").read_text())
    assert summary["splits"]["train"]["scenes"] == 12 * 6 and summary["splits"]["val"]["logs"] == 6
    previews = list((tmp_path / "walt-outputs" / "logs" / "world").rglob("preview/*.png"))
    assert len(previews) == 2 and all(p.stat().st_size > 5000 for p in previews)


def test_an_episode_without_other_vehicles_simulates():
    from walt.data.synth.scenarios import TEMPLATES
    from walt.data.synth.simulate import simulate

    episode, _ = TEMPLATES["cruise"](np.random.default_rng(0), "agent")
    episode.agents = []
    trace = simulate(episode)
    assert trace.agent_pose.shape == (len(trace.t), 0, 3) and trace.agent_v.shape == (len(trace.t), 0)
    assert np.isfinite(trace.ego).all() and trace.ego[-1, 3] > 0.0  # it drives
