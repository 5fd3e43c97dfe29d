"""What the PDM scorer needs of one scene, prepared from its metric cache as shapely geometry.

``ScoringScene.from_cache`` reads walt's metric-cache dict (``walt.eval.metric_cache``: the
navsim fields restated with builtins and numpy) and builds the drivable-map layers, the on-route
lanes, the PDM-Closed centerline, the objects' boxes at every 0.1 s step and the red-light polygons.
``ScoringScene.for_version("v2")`` restricts the objects to what navsim v2's metric cache sees.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
import shapely
from shapely.geometry import LineString

AGENT_TYPES = frozenset({"vehicle", "pedestrian", "bicycle", "ego"})  # nuPlan's agents; the rest is static
LAYERS = ("ROADBLOCK", "LANE", "LANE_CONNECTOR", "INTERSECTION", "CARPARK_AREA")
# navsim's collision typing calls nuPlan's is_track_stopped without a threshold: its default, 0.05 m/s
TRACK_STOPPED_SPEED = 0.05  # m/s
STEPS_PER_FRAME = 5  # 0.1 s steps per 2 Hz annotated frame
V2_FRAMES = 9  # navsim v2 builds the scoring observation from the frames of t = 0 ... 4 s (v1.1: ... 5 s)


class ScoringError(ValueError):
    """A scene the scorer cannot score: names the scene token and what is wrong."""


def _polygons(rings: list) -> np.ndarray:
    """Map polygons, prepared (GEOS caches their index: the many point-in-polygon and intersection
    tests of scoring run several times faster, with the same results)."""
    out = np.array([shapely.Polygon(np.asarray(r, dtype=np.float64)[:, :2]) for r in rings], dtype=object)
    shapely.prepare(out)
    return out


def _prepared(geometry):
    shapely.prepare(geometry)
    return geometry


def box_corners(poses: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """Corners (..., 4, 2) FL, RL, RR, FR of boxes with centre poses (..., 3) and sizes (..., >= 2) length,
    width; with the arithmetic of nuPlan's ``translate_longitudinally_and_laterally`` (the lateral axis as
    heading + pi / 2), so that equal poses give navsim's boxes and centroids to the last bit."""
    h = poses[..., 2]
    c, s, c_lat, s_lat = np.cos(h), np.sin(h), np.cos(h + np.pi / 2.0), np.sin(h + np.pi / 2.0)
    hl, hw = sizes[..., 0] / 2.0, sizes[..., 1] / 2.0
    out = []
    for lo, la in ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw)):
        out.append(np.stack([poses[..., 0] + (la * c_lat + lo * c), poses[..., 1] + (la * s_lat + lo * s)], -1))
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
    object_stopped: np.ndarray  # (N,) bool: static, or an agent at <= 0.05 m/s at its first sighting
    object_polygons: np.ndarray  # (T_obs, N) shapely or None
    object_centres: np.ndarray  # (T_obs, N, 2)
    object_velocities: np.ndarray  # (T_obs, N, 2) global
    object_headings: np.ndarray  # (T_obs, N)
    object_sizes: np.ndarray  # (N, 3) length, width, height
    red_lights: np.ndarray  # (R,) on-route light polygons
    red_10hz: np.ndarray  # (41, R) bool
    speed_limits: dict = field(default_factory=dict)  # lane id -> m/s, when the map is known
    reference: np.ndarray | None = None  # (41, 3) global PDM-Closed poses at 0.1 s
    object_sighted: np.ndarray | None = None  # (F, N) bool: annotated at the 2 Hz frame f (t = 0.5 f)

    @property
    def lanes(self) -> np.ndarray:
        return np.concatenate([self.layers["LANE"], self.layers["LANE_CONNECTOR"]])

    @property
    def drivable(self) -> np.ndarray:
        return np.concatenate([self.layers["ROADBLOCK"], self.layers["INTERSECTION"], self.layers["CARPARK_AREA"]])

    @cached_property
    def object_discs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per step and object (T, N): present, the centre of its box corners and the radius that holds them.

        Two polygons can only touch when their centres are at most the sum of their radii apart, so the
        exact shapely predicates run only on the pairs this bound lets through (it never drops a pair).
        """
        polys = self.object_polygons
        present = polys != None  # noqa: E711 (elementwise on an object array)
        centre = np.full((*polys.shape, 2), np.nan)
        radius = np.zeros(polys.shape)
        if present.any():
            corners = shapely.get_coordinates(polys[present]).reshape(-1, 5, 2)[:, :4]
            centre[present] = corners.mean(1)
            radius[present] = np.linalg.norm(corners - centre[present][:, None], axis=-1).max(-1)
        return present, centre, radius

    def for_version(self, version: str) -> ScoringScene:
        """The scene as the given evaluator version observes it (``"v2"``: :attr:`v2_observed`)."""
        return self.v2_observed if version == "v2" else self

    @cached_property
    def v2_observed(self) -> ScoringScene:
        """The objects as navsim v2's metric cache holds them: interpolated from the frames of t = 0 ... 4 s only.

        navsim v2 interpolates each track over its sightings up to 4 s (v1.1: 5 s) and copies a track
        seen in a single one of those frames, unchanged, into every step; a track first seen after 4 s
        is absent. So a car first annotated at 4 s stands at that pose for the whole 4 s in v2, and one
        annotated only at 4.5 s does not exist there. Only the steps 0 ... 40 that v2 scores are kept.
        """
        if self.object_sighted is None or not len(self.object_tokens):
            return self
        seen = self.object_sighted[:V2_FRAMES]
        count = seen.sum(0)
        first = STEPS_PER_FRAME * seen.argmax(0)
        last = STEPS_PER_FRAME * (V2_FRAMES - 1 - seen[::-1].argmax(0))
        steps = np.arange(STEPS_PER_FRAME * (V2_FRAMES - 1) + 1)[:, None]
        held = count == 1
        present = held | ((count > 1) & (steps >= first) & (steps <= last))
        source = np.where(held, first, steps)  # the step each v2 box is copied from
        cols = np.arange(len(count))
        centres = np.where(present[..., None], self.object_centres[source, cols], np.nan)
        old = self.object_centres[: len(steps)]
        changed = np.flatnonzero(~((centres == old) | (np.isnan(centres) & np.isnan(old))).all(axis=(0, 2)))
        if not len(changed):
            return self
        headings = np.where(present, self.object_headings[source, cols], np.nan)
        velocities = np.where(present[..., None], self.object_velocities[source, cols], np.nan)
        poses = np.concatenate([centres, headings[..., None]], -1)[:, changed]
        sizes = np.broadcast_to(self.object_sizes[changed][None], (len(steps), len(changed), 3))
        polygons = self.object_polygons[: len(steps)].copy()
        polygons[:, changed] = polygons_from_corners(box_corners(poses, sizes))
        return replace(
            self,
            object_polygons=polygons,
            object_centres=centres,
            object_velocities=velocities,
            object_headings=headings,
            object_sighted=None,
        )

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
            centerline=_prepared(LineString(centerline[:, :2])),
            centerline_poses=centerline,
            object_tokens=np.asarray(obs["tokens"]).astype(str).reshape(n_obj),
            object_is_agent=is_agent,
            object_stopped=~is_agent | (speed <= TRACK_STOPPED_SPEED),
            object_polygons=polygons_from_corners(corners),
            object_centres=poses[..., :2],
            object_velocities=velocities,
            object_headings=poses[..., 2],
            object_sizes=sizes,
            red_lights=_polygons([p for p, o in zip(lights["polygons"], on, strict=True) if o]),
            red_10hz=np.asarray(lights["is_red_10hz"], dtype=bool)[:, on].reshape(41, int(on.sum())),
            reference=None if reference is None else np.asarray(reference["poses"], dtype=np.float64),
            object_sighted=_sighted(obs, poses),
        )


def _sighted(obs: dict, poses: np.ndarray) -> np.ndarray:
    """(F, N) the 2 Hz frames each object was annotated at: the cache's ``sighted`` where it has one,
    else the frames where its 0.1 s track is present (a track with a gap, or a single sighting held at
    every step, then reads as seen at every frame it spans)."""
    if "sighted" in obs:
        return np.asarray(obs["sighted"], dtype=bool).reshape(-1, poses.shape[1])
    return np.isfinite(poses[::STEPS_PER_FRAME, :, 0])
