"""Inputs of the walt <-> navsim PDM-score differential harness (experiments/results/pdm_exactness/).

    walt-train stage=world scale=tiny world.logs.train=12 world.logs.val=12 world.logs.test=12 \\
        world.workers=1 paths.root=/work/scratch/walt-outputs
    python experiments/pdm_exactness/make_inputs.py --world /work/scratch/walt-outputs/store/world/<hash>

Writes ``experiments/results/pdm_exactness/inputs.npz`` (``np.load(..., allow_pickle=False)``; the
layout is documented in that folder's README and read back by ``harness.py``):

- seeded 4 s plans with initial states for the simulation check (constant speed, accelerating,
  braking, oscillating speed, curving, lane changes);
- every val and test scene of the world: the metric cache's drivable-map layers, route, centerline,
  traffic lights, ego state and past, the objects both as walt's metric cache holds them (0.1 s) and
  as the 2 Hz sightings the navsim side interpolates itself, walt's PDM-Closed reference; every third
  scene gets an injected object (static obstacles on, beside and at the front corner of the path, a
  crawling car, a crossing pedestrian, cars first seen late, a car running into the ego from behind)
  so that every collision rule and both observation horizons are exercised;
- several proposals per scene (the reference, the human, constant velocity and seeded perturbations
  of the human: lateral offsets, speed scaling, stops, swerves, lane departures, speed oscillation,
  driving on where the human waits);
- pairs of proposals of consecutive scenes of a log for the two-frame extended comfort.

Scenes and plans keep the world's own time stamps: walt's scorer restates navsim's float-seconds
time arithmetic from the scene's start time (``walt.eval.simulate.interpolate_plan``).
"""

from __future__ import annotations

import argparse
import subprocess
from pathlib import Path

import numpy as np

from walt.data.navsim.geometry import absolute_to_relative, quaternion_yaw, relative_to_absolute, wrap_angle
from walt.data.navsim.pickle_io import read_log
from walt.data.synth.metric_cache import observed_objects
from walt.eval import ScoringScene, pdm_closed
from walt.eval.metric_cache import read_metric_cache
from walt.eval.split import lane_speed_limit, map_speed_limits, metric_cache_paths

OUT = Path(__file__).resolve().parents[1] / "results" / "pdm_exactness" / "inputs.npz"
LAYERS = ("ROADBLOCK", "LANE", "LANE_CONNECTOR", "INTERSECTION", "CARPARK_AREA")
FRAMES = 11  # 2 Hz frames t = 0 ... 5 s: the observation window of the metric cache
PLAN_T = 0.5 * np.arange(1, 9)  # s, the 8 plan poses
T0_US = 1_650_000_000_000_000  # the world's first timestamp
PERTURBATIONS = ("offset", "speed", "stop", "swerve", "depart", "oscillate", "go")
INJECTIONS = ("static", "crawler", "pedestrian", "late", "single_late", "rear_ender", "edge", *["front_corner"] * 3)
STATIC_TYPES = ("traffic_cone", "barrier", "generic_object", "czone_sign")


# ----------------------------------------------------------------------------------- plan shapes


def integrate(v0: float, accel, curvature, t: np.ndarray, dt: float = 0.01) -> np.ndarray:
    """Local poses (len(t), 3) of a unicycle from rest at the origin with speed ``v0`` and the
    profiles ``accel(t)``, ``curvature(t)`` (speed clipped at 0), sampled at times ``t``."""
    grid = np.arange(0.0, t[-1] + dt / 2, dt)
    x = y = h = 0.0
    v = v0
    out = np.zeros((len(grid), 3))
    for i, tau in enumerate(grid):
        out[i] = x, y, h
        x += dt * v * np.cos(h)
        y += dt * v * np.sin(h)
        h += dt * v * curvature(tau)
        v = max(0.0, v + dt * accel(tau))
    idx = np.round(t / dt).astype(int)
    return out[idx]


def seeded_plans(rng: np.random.Generator, per_kind: int = 10) -> dict[str, np.ndarray]:
    """Plans (Q, 8, 3) with initial states (Q, 7) and timestamps for the simulation check."""
    kinds, initial, poses = [], [], []
    shapes = {
        "constant": lambda a: (lambda t: 0.0, lambda t: 0.0),
        "accelerate": lambda a: (lambda t: a, lambda t: 0.0),
        "brake": lambda a: (lambda t: -2 * a, lambda t: 0.0),
        "oscillate": lambda a: (lambda t: 2 * a * np.sin(2 * np.pi * t / 2.0), lambda t: 0.0),
        "curve": lambda a: (lambda t: 0.0, lambda t: 0.04 * a * np.sign(a - 1.0 + 1e-9)),
        "lane_change": lambda a: (lambda t: 0.0, lambda t: 0.02 * np.sin(2 * np.pi * t / 4.0) * (1 + a)),
    }
    for kind, shape in shapes.items():
        for _ in range(per_kind):
            a = rng.uniform(0.3, 2.0)
            v0 = rng.uniform(0.5, 18.0) if kind != "accelerate" else rng.uniform(0.0, 12.0)
            accel, curvature = shape(a)
            poses.append(integrate(v0, accel, curvature, PLAN_T))
            state = [
                *rng.uniform(-2000, 2000, 2),
                rng.uniform(-np.pi, np.pi),
                v0 + rng.normal(0, 0.3),
                rng.normal(0, 0.1),
                rng.normal(0, 1.0),
                rng.normal(0, 0.3),
            ]
            initial.append(state)
            kinds.append(kind)
    world = T0_US + 100_000 * rng.integers(0, 10_000, len(kinds))
    return {
        "plan_kind": np.array(kinds),
        "plan_initial": np.array(initial),
        "plan_poses": np.stack(poses),
        "plan_timestamp_us": world,
    }


def path_headings(xy: np.ndarray, human: np.ndarray) -> np.ndarray:
    """Headings of a polyline (T, 2) from the origin: its direction of travel, kept within 1 rad of the
    human's heading (T,) and equal to it where the path moves less than 0.3 m in a step. (Headings that
    swing by about pi between poses, as a sideways shift of a slow ego would give, sit on the +-pi
    branch cut of the heading interpolation: rounding decides the turning direction, a knife edge.)"""
    d = np.diff(np.concatenate([[[0.0, 0.0]], xy]), axis=0)
    moving = np.hypot(d[:, 0], d[:, 1]) > 0.3
    deviation = np.clip(wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - human), -1.0, 1.0)
    return wrap_angle(human + np.where(moving, deviation, 0.0))


def resample(human: np.ndarray, s_new: np.ndarray) -> np.ndarray:
    """Points of the human's path (with the origin prepended, extended straight) at arc lengths."""
    pts = np.concatenate([[[0.0, 0.0, 0.0]], human])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts[:, :2], axis=0), axis=1))])
    end_dir = np.array([np.cos(pts[-1, 2]), np.sin(pts[-1, 2])])
    inside = np.clip(s_new, 0.0, s[-1])
    xy = np.stack([np.interp(inside, s, pts[:, 0]), np.interp(inside, s, pts[:, 1])], -1)
    return xy + np.maximum(s_new - s[-1], 0.0)[:, None] * end_dir


def lateral(human: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """The human's poses shifted ``offset`` (8,) m to their left."""
    n = np.stack([-np.sin(human[:, 2]), np.cos(human[:, 2])], -1)
    return human[:, :2] + offset[:, None] * n


def perturb(human: np.ndarray, kind: str, rng: np.random.Generator) -> np.ndarray:
    """A seeded perturbation (8, 3) of the human's local plan."""
    t = PLAN_T
    s_h = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(np.r_[[[0, 0, 0]], human][:, :2], axis=0), axis=1))])
    s_h = s_h[1:]
    if kind == "offset":
        d = rng.choice([-1, 1]) * rng.uniform(0.3, 3.0)
        xy = lateral(human, d * np.clip(t / 2.0, 0, 1) ** 2)
    elif kind == "speed":
        xy = resample(human, s_h * rng.uniform(0.3, 1.7))
    elif kind == "stop":
        s_stop = rng.uniform(0.0, 1.0) * s_h[-1]
        xy = resample(human, np.minimum(s_h, s_stop))
    elif kind == "swerve":
        amp, period = rng.choice([-1, 1]) * rng.uniform(0.4, 2.5), rng.uniform(1.5, 4.0)
        xy = lateral(human, amp * np.sin(2 * np.pi * t / period))
    elif kind == "depart":
        d = rng.choice([-1, 1]) * rng.uniform(3.0, 9.0)
        xy = lateral(human, d * t / t[-1])
    elif kind == "go":  # drives on (accelerating along the path) where the human waits, e.g. at a red light
        xy = resample(human, np.maximum(s_h, 0.5 * rng.uniform(1.0, 2.5) * t**2))
    elif kind == "oscillate":  # speed oscillating around the human's, never backwards
        period = rng.uniform(1.0, 2.5)
        amp = rng.uniform(0.2, 0.9) * period / (2 * np.pi)  # |d(offset)/dt| < 1 of the human's mean speed
        s_new = s_h + amp * np.sin(2 * np.pi * t / period) * s_h[-1] / t[-1]
        xy = resample(human, np.maximum.accumulate(np.maximum(s_new, 0.0)))
    else:
        raise ValueError(kind)
    if s_h[-1] < 2.0 and kind != "go":  # a standing human: shifted sideways or not, the plan keeps its heading
        return np.concatenate([xy, human[:, 2:3]], axis=-1)
    return np.concatenate([xy, path_headings(xy, human[:, 2])[:, None]], axis=-1)


def constant_velocity(ego_state: np.ndarray) -> np.ndarray:
    """navsim's ConstantVelocityAgent: straight ahead at the current speed."""
    plan = np.zeros((8, 3))
    plan[:, 0] = np.hypot(ego_state[3], ego_state[4]) * PLAN_T
    return plan


# ----------------------------------------------------------------------------------- scenes


def _pose(frame: dict) -> np.ndarray:
    return np.array([*frame["ego2global_translation"][:2], quaternion_yaw(frame["ego2global_rotation"])])


def sightings(frames: list[dict], tokens: list[str]) -> np.ndarray:
    """(11, N, 5) global x, y, heading, vx, vy of each object at each 2 Hz frame; NaN when not annotated."""
    out = np.full((len(frames), len(tokens), 5), np.nan)
    index = {t: n for n, t in enumerate(tokens)}
    for k, frame in enumerate(frames):
        anns = frame["anns"]
        if len(anns["track_tokens"]) == 0:
            continue
        ego = _pose(frame)
        boxes = np.asarray(anns["gt_boxes"], dtype=np.float64)
        centre = relative_to_absolute(np.column_stack([boxes[:, :2], boxes[:, 6]]), ego)
        vel = np.asarray(anns["gt_velocity_3d"], dtype=np.float64)[:, :2]
        c, s = np.cos(ego[2]), np.sin(ego[2])
        vel_g = np.stack([c * vel[:, 0] - s * vel[:, 1], s * vel[:, 0] + c * vel[:, 1]], -1)
        for j, token in enumerate(anns["track_tokens"]):
            out[k, index[token]] = [*centre[j], *vel_g[j]]
    return out


def injected_track(kind: str, cache: dict, rng: np.random.Generator):
    """(annotated type, size, frames it is annotated at, track(t) -> (x, y, heading, vx, vy) global)."""
    ego = np.asarray(cache["ego_state"], dtype=np.float64)
    human = relative_to_absolute(cache["human_trajectory"], ego[:3])
    at = human[int(rng.integers(2, 6))]  # a human pose at 1.5 ... 3 s
    ahead, normal = np.array([np.cos(at[2]), np.sin(at[2])]), np.array([-np.sin(at[2]), np.cos(at[2])])
    base = at[:2] + rng.uniform(-1.0, 1.0) * normal + rng.uniform(1.0, 4.0) * ahead
    car, every = (4.5, 1.9, 1.6), range(FRAMES)

    def moving(start, heading, speed):  # constant velocity; the annotated velocity matches
        d = np.array([np.cos(heading), np.sin(heading)])
        return lambda t: (*(start + speed * t * d), heading, *(speed * d))

    if kind == "static":  # a cone, barrier, ... on the path: NC 0.5
        return str(rng.choice(STATIC_TYPES)), (0.6, 0.6, 1.0), every, moving(base, at[2], 0.0)
    if kind == "edge":  # a cone 0.35 ... 0.95 m clear of the human's side: TTC's 30 deg "ahead" cone
        side = at[:2] + rng.choice([-1.0, 1.0]) * rng.uniform(1.5, 2.1) * normal
        return "traffic_cone", (0.6, 0.6, 1.0), every, moving(side, at[2], 0.0)
    if kind == "front_corner":  # a cone just off the ego's front corner at t = 0: 17 ... 28 deg off its heading
        d, n = np.array([np.cos(ego[2]), np.sin(ego[2])]), np.array([-np.sin(ego[2]), np.cos(ego[2])])
        spot = ego[:2] + rng.uniform(3.6, 4.6) * d + rng.choice([-1.0, 1.0]) * rng.uniform(1.45, 1.9) * n
        return "traffic_cone", (0.6, 0.6, 1.0), every, moving(spot, ego[2], 0.0)
    if kind == "crawler":  # a car at 0.02 m/s: stopped for navsim's collision typing (<= 0.05 m/s)
        return "vehicle", car, every, moving(base, at[2], 0.02)
    if kind == "pedestrian":  # crossing the path around t = 2.6 s
        heading = at[2] + np.pi / 2
        return "pedestrian", (0.7, 0.7, 1.8), every, moving(base - 2.6 * 1.3 * normal, heading, 1.3)
    if kind == "late":  # first annotated at 4 s: navsim v2 holds that box over the whole 4 s
        return "vehicle", car, range(8, FRAMES), moving(base, at[2], 0.5)
    if kind == "single_late":  # annotated once, at 4.5 s: held over 5 s by v1.1, absent from v2
        return "vehicle", car, range(9, 10), moving(base, at[2], 0.0)
    if kind == "rear_ender":  # starts 0.5 ... 1.5 m behind the ego, annotated at 0.03 m/s, then closes in
        d = np.array([np.cos(ego[2]), np.sin(ego[2])])
        start = ego[:2] - (1.127 + rng.uniform(0.5, 1.5) + car[0] / 2) * d
        speed, accel = float(np.hypot(ego[3], ego[4])), rng.uniform(3.0, 5.0)

        def track(t):
            v = 0.03 if t == 0 else speed + accel * t
            return (*(start + (speed * t + accel * t**2 / 2) * d), ego[2], *(v * d))

        return "vehicle", car, every, track
    raise ValueError(kind)


def inject(frames: list[dict], cache: dict, kind: str, name: str, rng: np.random.Generator) -> None:
    """Add one object (``injected_track``) to the frames' annotations, in place, as ego-frame boxes."""
    gt_name, size, visible, track = injected_track(kind, cache, rng)
    for k in visible:
        frame = frames[k]
        x, y, heading, vx, vy = track(0.5 * k)
        ego = _pose(frame)
        local = absolute_to_relative(np.array([[x, y, heading]]), ego)[0]
        c, s = np.cos(ego[2]), np.sin(ego[2])
        v_local = [c * vx + s * vy, -s * vx + c * vy]
        anns = dict(frame["anns"])
        box = np.array([[local[0], local[1], 0.5, *size, local[2]]])
        anns["gt_boxes"] = np.concatenate([np.asarray(anns["gt_boxes"]).reshape(-1, 7), box])
        anns["gt_names"] = np.concatenate([np.asarray(anns["gt_names"], dtype="<U16"), [gt_name]])
        anns["gt_velocity_3d"] = np.concatenate([np.asarray(anns["gt_velocity_3d"]).reshape(-1, 3), [[*v_local, 0.0]]])
        anns["instance_tokens"] = [*anns["instance_tokens"], f"{name}_{k}"]
        anns["track_tokens"] = [*anns["track_tokens"], name]
        frames[k] = {**frame, "anns": anns}


def sameobserved_objects(a: dict, b: dict) -> bool:
    keys = ("tokens", "types", "sizes", "first_velocity", "poses", "velocities")
    return all(np.array_equal(np.asarray(a[k]), np.asarray(b[k]), equal_nan=a[k].dtype.kind == "f") for k in keys)


def world_scenes(world: Path):
    """(split, cache, 11 frames t = 0 ... 5 s) of every val and test scene, by split, log and time."""
    out = []
    for split in ("val", "test"):
        paths = metric_cache_paths(world / "metric_cache" / split)
        caches = sorted(
            (read_metric_cache(p) for p in paths.values()), key=lambda c: (c["log_name"], c["timestamp_us"])
        )
        logs: dict[str, list[dict]] = {}
        for cache in caches:
            if cache["log_name"] not in logs:
                logs[cache["log_name"]] = read_log(world / "navsim_logs" / split / f"{cache['log_name']}.pkl")
            frames = logs[cache["log_name"]]
            current = next(i for i, f in enumerate(frames) if f["token"] == cache["token"])
            out.append((split, cache, list(frames[current : current + FRAMES])))
    return out


# ----------------------------------------------------------------------------------- packing


class Packer:
    """Collects the per-scene pieces into flat arrays (ragged ones as values + start offsets)."""

    def __init__(self):
        self.lists: dict[str, list] = {}

    def add(self, key: str, value) -> None:
        self.lists.setdefault(key, []).append(value)

    def ragged(self, key: str, values: np.ndarray) -> None:
        self.add(key, np.asarray(values))
        self.add(key + "_count", len(values))

    def arrays(self) -> dict[str, np.ndarray]:
        out = {}
        for key, values in self.lists.items():
            if key + "_count" in self.lists:
                out[key] = np.concatenate(values) if values else np.zeros(0)
            elif key.endswith("_count"):
                out[key[: -len("_count")] + "_start"] = np.concatenate([[0], np.cumsum(values)]).astype(np.int64)
            else:
                out[key] = np.asarray(values)
        return out


def pack_scene(p: Packer, s: int, cache: dict, seen: np.ndarray, reference: np.ndarray) -> None:
    p.add("scene_token", cache["token"])
    p.add("scene_log", cache["log_name"])
    p.add("scene_map", cache["map_name"])
    p.add("scene_timestamp_us", int(cache["timestamp_us"]))
    p.add("ego_state", np.asarray(cache["ego_state"], dtype=np.float64))
    p.add("human", np.asarray(cache["human_trajectory"], dtype=np.float64))
    p.add("past_states", np.asarray(cache["past_human_trajectory"]["states"], dtype=np.float64))
    p.add("past_times", np.asarray(cache["past_human_trajectory"]["times_s"], dtype=np.float64))
    p.add("reference", reference)
    p.ragged("centerline", np.asarray(cache["centerline"], dtype=np.float64))
    p.ragged("route", np.array(cache["route_lane_ids"], dtype="<U32"))
    for layer in LAYERS:
        entry = cache["drivable_map"].get(layer, {"ids": [], "polygons": []})
        for rid, ring in zip(entry["ids"], entry["polygons"], strict=True):
            pack_ring(p, s, layer, str(rid), ring)
    lights = cache["traffic_lights"]
    for j, lid in enumerate(lights["ids"]):
        pack_ring(p, s, "LIGHT", str(int(lid)), lights["polygons"][j])
        p.add("light_scene", s)
        p.add("light_id", int(lid))
        p.add("light_on_route", bool(lights["on_route"][j]))
        p.add("light_red", np.asarray(lights["is_red"], dtype=bool)[:, j])  # (9,) 2 Hz, what navsim reads
        p.add("light_red_10hz", np.asarray(lights["is_red_10hz"], dtype=bool)[:, j])  # (41,) walt's cache
    obs = cache["observation"]
    for n, token in enumerate(obs["tokens"]):
        p.add("obj_scene", s)
        p.add("obj_token", str(token))
        p.add("obj_type", str(obs["types"][n]))
        p.add("obj_size", np.asarray(obs["sizes"][n], dtype=np.float64))
        p.add("obj_first_velocity", np.asarray(obs["first_velocity"][n], dtype=np.float64))
        p.add("obj_first_heading", float(obs["first_heading"][n]))
        p.add("obj_poses", np.asarray(obs["poses"][:, n], dtype=np.float64))  # (51, 3)
        p.add("obj_velocities", np.asarray(obs["velocities"][:, n], dtype=np.float64))  # (51, 2)
        p.add("obj_sightings", seen[:, n])  # (11, 5)
        p.add("obj_sighted", np.isfinite(seen[:, n, 0]))  # (11,)


def pack_ring(p: Packer, s: int, layer: str, rid: str, ring) -> None:
    p.ragged("ring_xy", np.asarray(ring, dtype=np.float64)[:, :2])
    p.add("ring_scene", s)
    p.add("ring_layer", layer)
    p.add("ring_id", rid)


def proposals(cache: dict, rng: np.random.Generator, count: int) -> list[tuple[str, np.ndarray]]:
    human = np.asarray(cache["human_trajectory"], dtype=np.float64)
    out = [
        ("reference", np.full((8, 3), np.nan)),
        ("human", human),
        ("constant_velocity", constant_velocity(cache["ego_state"])),
    ]
    kinds = list(rng.choice(PERTURBATIONS, size=count, replace=True))
    lights = cache["traffic_lights"]
    if (np.asarray(lights["is_red"], dtype=bool)[:, np.asarray(lights["on_route"], dtype=bool)]).any():
        kinds[0] = "go"  # every scene with a red light on its route gets a plan that may run it
    for kind in kinds:
        out.append((str(kind), perturb(human, str(kind), rng)))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", required=True, type=Path, help="store/world/<hash> of the world stage")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--perturbations", type=int, default=5, help="seeded perturbations per scene")
    parser.add_argument("--inject-every", type=int, default=3, help="inject an object into every k-th scene")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    p = Packer()
    limits_cache: dict = {}
    slots: list[list[int]] = []
    injected = 0
    for s, (_split, cache, frames) in enumerate(world_scenes(args.world)):
        if not sameobserved_objects(observed_objects(frames, 0.5 * np.arange(FRAMES)), cache["observation"]):
            raise SystemExit(f"{cache['token']}: the cached observation is not what its frames give")
        kind = "none"
        if s % args.inject_every == 1:
            kind = INJECTIONS[injected % len(INJECTIONS)]
            inject(frames, cache, kind, f"injected_{kind}_{s:03d}", rng)
            cache["observation"] = observed_objects(frames, 0.5 * np.arange(FRAMES))
            injected += 1
        p.add("scene_injection", kind)
        scene = ScoringScene.from_cache(cache)
        limit = lane_speed_limit(scene, map_speed_limits(args.world / "maps", scene.map_name, limits_cache))
        reference = pdm_closed(scene, limit)["poses"]
        seen = sightings(frames, list(cache["observation"]["tokens"]))
        pack_scene(p, s, cache, seen, reference)
        slots.append([])
        for kind_p, plan in proposals(cache, rng, args.perturbations):
            slots[-1].append(len(p.lists.get("prop_scene", [])))
            p.add("prop_scene", s)
            p.add("prop_kind", kind_p)
            p.add("prop_plan", plan)
    arrays = p.arrays()
    arrays |= ec_pairs(arrays, slots)
    arrays |= seeded_plans(rng)
    arrays["meta_world"] = np.array(str(args.world.name))
    arrays["meta_seed"] = np.array(args.seed)
    arrays["meta_walt_commit"] = np.array(git_commit())
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, **arrays)
    print(
        f"{args.out}: {len(slots)} scenes, {len(arrays['prop_scene'])} proposals, "
        f"{len(arrays['pair_current'])} EC pairs, {len(arrays['plan_kind'])} plans, "
        f"{args.out.stat().st_size / 1e6:.2f} MB"
    )


def ec_pairs(arrays: dict, slots: list[list[int]]) -> dict[str, np.ndarray]:
    """Proposal pairs (same slot) of consecutive scenes of a log, 0 < dt <= 0.55 s apart."""
    cur, prev = [], []
    logs, times = arrays["scene_log"], arrays["scene_timestamp_us"]
    for s in range(1, len(slots)):
        dt = (times[s] - times[s - 1]) / 1e6
        if logs[s] == logs[s - 1] and 0 < dt <= 0.55:
            cur += slots[s]
            prev += slots[s - 1]
    return {"pair_current": np.array(cur, dtype=np.int64), "pair_previous": np.array(prev, dtype=np.int64)}


def git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


if __name__ == "__main__":
    main()
