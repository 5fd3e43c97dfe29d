"""Ego-centric bird's-eye-view rasters of a scene's history (and, for training, its near future).

Channels (``CHANNELS``), all in the current rear-axle frame (x forward = up, y left = left):
static map layers (drivable area = ROADBLOCK ∪ INTERSECTION, lane lines, the stop zones of
signalised connectors), then for each of the 4 history frames (t = -1.5 ... 0 s) the other
vehicles, the ego footprint and the stop zones whose light is red. Future rasters (``FUTURE``)
hold the same three dynamic layers at t = +0.5 ... +2.0 s. No route and no command are drawn.
A privileged world model (ours, a control: ``conf/world_model/privileged.yaml``) is also given
the future of some dynamic layers (``PRIVILEGED``: the other vehicles and the red lights, never
the ego's), i.e. what a perfect world model would predict (:func:`input_channels`).
Polygons are filled with Pillow, so a raster costs a millisecond or two.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from PIL import Image, ImageDraw

from walt.data.navsim.geometry import quaternion_yaw
from walt.data.synth.roadmap import RoadMap
from walt.vehicle import LENGTH, REAR_TO_CENTER, WIDTH

STATIC = ("drivable", "lane_lines", "stop_zones")
DYNAMIC = ("vehicles", "ego", "red_lights")
HISTORY = 4
FUTURE = 4
CHANNELS = STATIC + tuple(f"{d}_t{k - HISTORY + 1}" for k in range(HISTORY) for d in DYNAMIC)
STOP_ZONE = 3.0  # metres of a connector drawn as its stop zone
PRIVILEGED = ("vehicles", "red_lights")  # the layers whose future a privileged world model may see


def privileged_channels(layers: Sequence[str]) -> list[int]:
    """The channels of a future raster (``FUTURE`` frames of ``DYNAMIC``, frame-major) holding
    ``layers``, frame by frame: what a privileged world model gets after its history channels."""
    if bad := [name for name in layers if name not in PRIVILEGED]:
        raise ValueError(
            f"privileged layers {bad}: a world model may see the future of {list(PRIVILEGED)} only "
            "(the ego's future is what the planner predicts)"
        )
    if len(set(layers)) != len(layers):
        raise ValueError(f"privileged layers {list(layers)}: each layer once")
    return [k * len(DYNAMIC) + DYNAMIC.index(name) for k in range(FUTURE) for name in DYNAMIC if name in layers]


def input_channels(privileged: Sequence[str] = ()) -> int:
    """The encoder's input channels: the history raster's and, for a privileged world model, its
    future layers'."""
    return len(CHANNELS) + len(privileged_channels(privileged))


@dataclass(frozen=True)
class Grid:
    """The raster: ``size`` x ``size`` pixels of ``resolution`` metres, from ``x_min`` ahead, centred in y."""

    size: int = 64
    resolution: float = 1.0
    x_min: float = -16.0

    @property
    def x_max(self) -> float:
        return self.x_min + self.size * self.resolution

    @property
    def y_max(self) -> float:
        return self.size * self.resolution / 2

    def pixels(self, xy: np.ndarray) -> np.ndarray:
        """Ego-frame points (..., 2) -> pixel coordinates (col, row) (..., 2)."""
        return np.stack([(self.y_max - xy[..., 1]) / self.resolution, (self.x_max - xy[..., 0]) / self.resolution], -1)


class MapLayers:
    """The static geometry of one map, kept as coordinate arrays for fast drawing."""

    def __init__(self, drivable: list[np.ndarray], lines: list[np.ndarray], stop_zones: dict[int, np.ndarray]):
        self.drivable, self.lines, self.stop_zones = drivable, lines, stop_zones

    @classmethod
    def from_json(cls, data: dict) -> MapLayers:
        """From a walt-map document (see ``walt.data.synth.roadmap``), without building shapely geometry."""
        drivable = [np.asarray(rb["polygon"]) for rb in data["roadblocks"] if not rb["connector"]]
        drivable += [np.asarray(x["polygon"]) for x in data["intersections"]]
        lines, zones = [], {}
        for lane in data["lanes"]:
            left, right = np.asarray(lane["left_boundary"]), np.asarray(lane["right_boundary"])
            if not lane["connector"]:
                lines += [left, right]
            elif lane["light"] is not None:
                zones[int(lane["id"])] = np.concatenate([_head(left, STOP_ZONE), _head(right, STOP_ZONE)[::-1]])
        return cls(drivable, lines, zones)

    @classmethod
    def load(cls, path) -> MapLayers:
        import json
        from pathlib import Path

        return cls.from_json(json.loads(Path(path).read_text()))

    @classmethod
    def from_road(cls, road: RoadMap) -> MapLayers:
        return cls.from_json(road.to_json())


def _head(points: np.ndarray, length: float) -> np.ndarray:
    """The first ``length`` metres of a polyline."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    k = int(np.searchsorted(s, length))
    if k >= len(points):
        return points
    t = (length - s[k - 1]) / max(seg[k - 1], 1e-9)
    return np.vstack([points[:k], points[k - 1] + t * (points[k] - points[k - 1])])


def frame_pose(frame: dict) -> np.ndarray:
    return np.array(
        [
            *np.asarray(frame["ego2global_translation"], dtype=float)[:2],
            quaternion_yaw(np.asarray(frame["ego2global_rotation"], dtype=float)),
        ]
    )


def _boxes(centre: np.ndarray, yaw: np.ndarray, length: np.ndarray, width: np.ndarray) -> np.ndarray:
    """(N, 4, 2) corners of boxes with centres (N, 2)."""
    f = np.stack([np.cos(yaw), np.sin(yaw)], -1)[:, None]
    left = np.stack([-np.sin(yaw), np.cos(yaw)], -1)[:, None]
    signs = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=float)[None]
    return (
        centre[:, None]
        + signs[..., :1] * (length[:, None, None] / 2) * f
        + signs[..., 1:] * (width[:, None, None] / 2) * left
    )


class Rasterizer:
    """Draws scenes of one log (its frames and map) on a :class:`Grid`."""

    def __init__(self, layers: MapLayers, grid: Grid = Grid()):
        self.layers, self.grid = layers, grid
        self._static_sets = [(layers.drivable, False), (layers.lines, True), (list(layers.stop_zones.values()), False)]

    def _pixels(self, points: np.ndarray, origin: np.ndarray) -> np.ndarray:
        """Global points (..., 2) -> pixel coordinates (..., 2) around the global pose ``origin``."""
        c, s = np.cos(origin[2]), np.sin(origin[2])
        d = points - origin[:2]
        local = np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)
        return self.grid.pixels(local)

    def _draw(self, shapes: list[np.ndarray], origin: np.ndarray, line: bool = False) -> np.ndarray:
        img = Image.new("L", (self.grid.size, self.grid.size), 0)
        if shapes:
            draw = ImageDraw.Draw(img)
            px = self._pixels(np.concatenate(shapes), origin).ravel().tolist()
            start = 0
            for shape in shapes:
                end = start + 2 * len(shape)
                if line:
                    draw.line(px[start:end], fill=1, width=1)
                elif len(shape) >= 3:
                    draw.polygon(px[start:end], fill=1)
                start = end
        return np.asarray(img)

    def static(self, origin: np.ndarray) -> np.ndarray:
        """(3, H, W) uint8 map layers around the global pose ``origin``."""
        return np.stack([self._draw(shapes, origin, line) for shapes, line in self._static_sets])

    def dynamic(self, frame: dict, origin: np.ndarray) -> np.ndarray:
        """(3, H, W) uint8: other vehicles, the ego footprint and red stop zones of one frame."""
        pose = frame_pose(frame)
        c, s = np.cos(pose[2]), np.sin(pose[2])
        boxes = np.asarray(frame["anns"]["gt_boxes"], dtype=float).reshape(-1, 7)
        centre = pose[:2] + np.stack([c * boxes[:, 0] - s * boxes[:, 1], s * boxes[:, 0] + c * boxes[:, 1]], -1)
        vehicles = list(_boxes(centre, pose[2] + boxes[:, 6], boxes[:, 3], boxes[:, 4]))
        ego_centre = (pose[:2] + REAR_TO_CENTER * np.array([c, s]))[None]
        ego = list(_boxes(ego_centre, pose[2:3], np.array([LENGTH]), np.array([WIDTH])))
        zones = self.layers.stop_zones
        red = [zones[int(lane)] for lane, is_red in frame["traffic_lights"] if is_red and int(lane) in zones]
        return np.stack([self._draw(vehicles, origin), self._draw(ego, origin), self._draw(red, origin)])

    def history(self, frames: list[dict], current: int) -> np.ndarray:
        """(len(CHANNELS), H, W) uint8 raster of the scene whose current frame is ``frames[current]``."""
        origin = frame_pose(frames[current])
        parts = [self.static(origin)]
        parts += [self.dynamic(frames[k], origin) for k in range(current - HISTORY + 1, current + 1)]
        return np.concatenate(parts)

    def future(self, frames: list[dict], current: int) -> np.ndarray:
        """(3 * FUTURE, H, W) uint8: the dynamic layers at +0.5 ... +2.0 s, in the current frame."""
        origin = frame_pose(frames[current])
        return np.concatenate([self.dynamic(frames[k], origin) for k in range(current + 1, current + 1 + FUTURE)])
