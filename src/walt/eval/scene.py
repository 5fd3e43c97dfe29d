"""What the PDM scorer needs of one scene, prepared from its metric cache as shapely geometry.

``ScoringScene.from_cache`` reads walt's metric-cache dict (``walt.data.synth.metric_cache``: the
navsim fields restated with builtins and numpy) and builds the drivable-map layers, the on-route
lanes, the PDM-Closed centerline, the objects' boxes at every 0.1 s step and the red-light polygons.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry import LineString

AGENT_TYPES = frozenset({"vehicle", "pedestrian", "bicycle", "ego"})  # nuPlan's agents; the rest is static
LAYERS = ("ROADBLOCK", "LANE", "LANE_CONNECTOR", "INTERSECTION", "CARPARK_AREA")


class ScoringError(ValueError):
    """A scene the scorer cannot score: names the scene token and what is wrong."""


def _polygons(rings: list) -> np.ndarray:
    return np.array([shapely.Polygon(np.asarray(r, dtype=np.float64)[:, :2]) for r in rings], dtype=object)


def box_corners(poses: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """Corners (..., 4, 2) of boxes with centre poses (..., 3) and sizes (..., >= 2) length, width."""
    c, s = np.cos(poses[..., 2]), np.sin(poses[..., 2])
    hl, hw = sizes[..., 0] / 2, sizes[..., 1] / 2
    out = []
    for lo, la in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
        out.append(np.stack([poses[..., 0] + lo * hl * c - la * hw * s, poses[..., 1] + lo * hl * s + la * hw * c], -1))
    return np.stack(out, -2)


def polygons_from_corners(corners: np.ndarray) -> np.ndarray:
    """shapely polygons (...) from corners (..., 4, 2); NaN corners give ``None``."""
    flat = corners.reshape(-1, 4, 2)
    ok = np.isfinite(flat).all(axis=(1, 2))
    out = np.full(len(flat), None, dtype=object)
    if ok.any():
        out[ok] = shapely.polygons(np.concatenate([flat[ok], flat[ok, :1]], axis=1))
    return out.reshape(corners.shape[:-2])


@dataclass
class ScoringScene:
    token: str
    log_name: str
    map_name: str
    timestamp_us: int
    ego_state: np.ndarray  # (7,) global rear axle: x, y, heading, vx, vy, ax, ay (body frame)
    human_trajectory: np.ndarray  # (8, 3) local
    past_states: np.ndarray  # (S, 7) global, logged, oldest first
    past_times: np.ndarray  # (S,) s relative to now
    layers: dict[str, np.ndarray]  # layer -> shapely polygons
    lane_ids: np.ndarray  # ids of LANE + LANE_CONNECTOR polygons, in ``lanes`` order
    on_route: np.ndarray  # (L,) bool
    centerline: LineString
    centerline_poses: np.ndarray  # (M, 3)
    object_tokens: np.ndarray  # (N,)
    object_is_agent: np.ndarray  # (N,) bool
    object_stopped: np.ndarray  # (N,) bool: static, or an agent at <= 0.005 m/s at its first sighting
    object_polygons: np.ndarray  # (T_obs, N) shapely or None
    object_centres: np.ndarray  # (T_obs, N, 2)
    object_velocities: np.ndarray  # (T_obs, N, 2) global
    object_headings: np.ndarray  # (T_obs, N)
    object_sizes: np.ndarray  # (N, 3) length, width, height
    red_lights: np.ndarray  # (R,) on-route light polygons
    red_10hz: np.ndarray  # (41, R) bool
    speed_limits: dict = field(default_factory=dict)  # lane id -> m/s, when the map is known
    reference: np.ndarray | None = None  # (41, 3) global PDM-Closed poses at 0.1 s

    @property
    def lanes(self) -> np.ndarray:
        return np.concatenate([self.layers["LANE"], self.layers["LANE_CONNECTOR"]])

    @property
    def drivable(self) -> np.ndarray:
        return np.concatenate([self.layers["ROADBLOCK"], self.layers["INTERSECTION"], self.layers["CARPARK_AREA"]])

    @classmethod
    def from_cache(cls, cache: dict, source: str = "") -> ScoringScene:
        token = cache.get("token", "?")
        where = f"metric cache {source or '(in memory)'}, scene {token}"
        if cache.get("format") != "walt-metric-cache":
            raise ScoringError(f"{where}: not a walt metric cache (format {cache.get('format')!r})")
        try:
            dm = cache["drivable_map"]
            layers = {
                name: _polygons(dm[name]["polygons"]) if name in dm else np.array([], dtype=object) for name in LAYERS
            }
            lane_ids = np.array(
                [str(i) for name in ("LANE", "LANE_CONNECTOR") for i in (dm[name]["ids"] if name in dm else [])]
            )
            route = set(cache["route_lane_ids"])
            obs = cache["observation"]
            poses = np.asarray(obs["poses"], dtype=np.float64)  # (T, N, 3) centre poses, NaN when absent
            sizes = np.asarray(obs["sizes"], dtype=np.float64)
            types = np.asarray(obs["types"]).astype(str)
            is_agent = np.isin(types, list(AGENT_TYPES))
            velocities = np.asarray(obs["velocities"], dtype=np.float64).reshape(*poses.shape[:2], 2)
            speed = np.hypot(*np.asarray(obs["first_velocity"], dtype=np.float64).reshape(-1, 2).T)
            lights = cache["traffic_lights"]
            on = np.asarray(lights["on_route"], dtype=bool)
            centerline = np.asarray(cache["centerline"], dtype=np.float64)
            past = cache["past_human_trajectory"]
        except (KeyError, TypeError, ValueError) as err:
            raise ScoringError(f"{where}: malformed metric cache ({type(err).__name__}: {err})") from err
        if len(centerline) < 2:
            raise ScoringError(f"{where}: the route centerline has fewer than 2 points")
        if poses.ndim != 3 or poses.shape[0] < 41 or poses.shape[1] != len(sizes):
            raise ScoringError(f"{where}: observation poses {poses.shape} do not cover 4 s for {len(sizes)} objects")
        n_obj = len(sizes)
        corners = box_corners(poses, np.broadcast_to(sizes[None], (*poses.shape[:2], sizes.shape[-1])))
        reference = cache.get("pdm_closed")
        return cls(
            token=str(token),
            log_name=str(cache["log_name"]),
            map_name=str(cache.get("map_name", "")),
            timestamp_us=int(cache["timestamp_us"]),
            ego_state=np.asarray(cache["ego_state"], dtype=np.float64),
            human_trajectory=np.asarray(cache["human_trajectory"], dtype=np.float64),
            past_states=np.asarray(past["states"], dtype=np.float64),
            past_times=np.asarray(past["times_s"], dtype=np.float64),
            layers=layers,
            lane_ids=lane_ids,
            on_route=np.isin(lane_ids, list(route)),
            centerline=LineString(centerline[:, :2]),
            centerline_poses=centerline,
            object_tokens=np.asarray(obs["tokens"]).astype(str).reshape(n_obj),
            object_is_agent=is_agent,
            object_stopped=~is_agent | (speed <= 0.005),
            object_polygons=polygons_from_corners(corners),
            object_centres=poses[..., :2],
            object_velocities=velocities,
            object_headings=poses[..., 2],
            object_sizes=sizes,
            red_lights=_polygons([p for p, o in zip(lights["polygons"], on, strict=True) if o]),
            red_10hz=np.asarray(lights["is_red_10hz"], dtype=bool)[:, on].reshape(41, int(on.sum())),
            reference=None if reference is None else np.asarray(reference["poses"], dtype=np.float64),
        )
