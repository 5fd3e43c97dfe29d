"""The metric-cache format: what the PDM scorer needs per scored scene.

The embedded world writes it (``walt.data.synth.metric_cache`` builds one from the logged frames);
for real logs, a converter of your own writes the same dict.

A format of our own modelled on navsim's ``MetricCache``, holding only builtins and numpy so the
restricted unpickler reads it. One lzma-compressed pickle per scene at
``metric_cache/<split>/<log_name>/unknown/<token>/metric_cache.pkl`` (navsim's layout) with a
``metadata/metric_cache_metadata_node_0.csv`` index. Fields:

- ``format`` ``"walt-metric-cache"``, ``version``, ``token``, ``log_name``, ``map_name``, ``timestamp_us``
- ``ego_state`` (7,): global rear-axle x, y, heading, vx, vy, ax, ay (body frame) at t = 0
- ``human_trajectory`` (8, 3): the logged future, rear-axle poses at 0.5 ... 4 s in the current frame
- ``past_human_trajectory``: ``states`` (4, 7) global at -1.5 ... 0 s and ``times_s`` (4,)
- ``observation``: the other objects from the 2 Hz logged boxes of t = 0 ... 5 s, with navsim's
  rules — linear interpolation at 0.1 s (heading unwrapped), present between first and last
  sighting, a single sighting held for every step, size/type/velocity/heading of the first
  sighting: ``tokens`` (N,), ``types`` (N,), ``sizes`` (N, 3) l/w/h, ``first_velocity`` (N, 2) global,
  ``first_heading`` (N,), ``times_s`` (51,), ``poses`` (51, N, 3) global centre x, y, heading (NaN when absent),
  ``velocities`` (51, N, 2) global
- ``drivable_map``: per layer (ROADBLOCK, LANE, LANE_CONNECTOR, INTERSECTION) ``ids`` and exterior
  ``polygons`` of the objects within 100 m of the ego centre
- ``route_lane_ids`` [str], ``centerline`` (M, 3) the route centerline (x, y, heading at 0.5 m)
- ``traffic_lights``: on-route and nearby lane connectors with lights: ``ids`` (L,), ``polygons``,
  ``on_route`` (L,), ``is_red`` (9, L) at the 2 Hz frames of 0 ... 4 s, ``is_red_10hz`` (41, L)
  zero-order held (step j uses frame floor(j / 5))
- ``pdm_closed``: ``None``, filled by the reference stage
"""

from __future__ import annotations

import lzma
import pickle
from pathlib import Path

from walt.utils.io import atomic_write_bytes

FORMAT = "walt-metric-cache"
FORMAT_VERSION = 1


def cache_path(root: Path, log_name: str, token: str) -> Path:
    return Path(root) / log_name / "unknown" / token / "metric_cache.pkl"


def write_metric_cache(root: Path, cache: dict) -> Path:
    path = cache_path(root, cache["log_name"], cache["token"])
    atomic_write_bytes(path, lzma.compress(pickle.dumps(cache, protocol=4), preset=0))
    return path


def read_metric_cache(path: str | Path) -> dict:
    from walt.data.navsim.pickle_io import loads

    with lzma.open(path, "rb") as f:
        return loads(f.read())
