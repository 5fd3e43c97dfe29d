"""The vectorised sub-metrics equal navsim's loops (``oracles/pdm_loops.py``) on the tiny world's scenes:
the agent-like plans of every val and test scene in v1 and v2, and PDM-Closed's 15 proposals in its
forecast view of the scene. (Against navsim's own code: ``test_pdm_exactness.py``.)"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from oracles import pdm_loops as oracle
from walt.eval import metrics as m
from walt.eval.reference import OFFSETS, locate_on_line, offset_path, path_obstacles, proposals
from walt.eval.score import kept_objects
from walt.eval.simulate import simulate, simulate_plans
from walt.eval.split import metric_cache_paths, read_scene


@pytest.fixture(scope="module")
def scenes(pipeline) -> list:
    _, record = pipeline
    world = Path(record["stages"]["world"]["path"])
    paths = {
        **metric_cache_paths(world / "metric_cache" / "val"),
        **metric_cache_paths(world / "metric_cache" / "test"),
    }
    return [read_scene(p) for p in paths.values()]


def _plans(scene, n: int = 6) -> np.ndarray:
    """The human's plan and seeded perturbations of it (faster, slower, swerving), (n, 8, 3) relative poses."""
    rng = np.random.default_rng(abs(hash(scene.token)) % 2**32)
    human = scene.human_trajectory
    out = [human]
    for _ in range(n - 1):
        scale = rng.uniform(0.3, 1.8)
        lateral = rng.normal(0, 1.5) * np.linspace(0, 1, 8) ** 2
        plan = human * np.array([scale, 1.0, 1.0])
        plan[:, 1] += lateral
        out.append(plan)
    return np.stack(out)


def _compare(scene, states, keep, version):
    area = m.ego_area(scene, states)
    np.testing.assert_array_equal(
        m.no_at_fault_collisions(scene, states, area, keep), oracle.no_at_fault_collisions(scene, states, area, keep)
    )
    np.testing.assert_array_equal(
        m.time_to_collision(scene, states, area, keep, version),
        oracle.time_to_collision(scene, states, area, keep, version),
    )
    np.testing.assert_array_equal(m.lane_keeping(scene, area), oracle.lane_keeping(scene, area))


def test_vectorised_metrics_equal_the_loops_on_the_tiny_world(scenes):
    hit = 0
    for scene in scenes:
        for version in ("v1", "v2"):
            seen = scene.for_version(version)
            plans = _plans(seen)
            states = simulate_plans(np.broadcast_to(seen.ego_state, (len(plans), 7)), plans)
            keep = kept_objects(seen, version)
            _compare(seen, states, keep, version)
            hit += int((oracle.no_at_fault_collisions(seen, states, m.ego_area(seen, states), keep) < 1).sum())
    assert hit > 0  # the perturbed plans do collide somewhere, so NC's judging is exercised


def test_vectorised_metrics_equal_the_loops_on_pdm_closed_proposals(scenes):
    for scene in scenes[::3]:
        seen, refs, _ = proposals(scene)
        for offset in OFFSETS:  # PDM-Closed's obstacles along each path, step by step
            path = offset_path(scene.centerline_poses, offset)
            pairs = zip(path_obstacles(seen, path), oracle.path_obstacles(seen, path), strict=True)
            for (s_new, v_new), (s_old, v_old) in pairs:
                np.testing.assert_array_equal(s_new, s_old)
                np.testing.assert_array_equal(v_new, v_old)
        states = simulate(np.broadcast_to(scene.ego_state, (len(refs), 7)), refs)
        _compare(seen, states, np.ones(len(seen.object_tokens), dtype=bool), "v1")


def test_locating_points_on_a_line_equals_geos_to_the_last_bit():
    import shapely

    rng = np.random.default_rng(0)
    for trial in range(40):
        t = np.linspace(0, rng.uniform(5, 150), rng.integers(3, 400))
        curv = rng.uniform(-0.08, 0.08)
        vertices = np.stack([np.sin(curv * t) / curv, (1 - np.cos(curv * t)) / curv], 1)
        if trial % 5 == 0:
            vertices = np.insert(vertices, 1, vertices[1], axis=0)  # a zero-length segment
        near = vertices[rng.integers(0, len(vertices), 600)] + rng.normal(0, 0.6, (600, 2))
        points = np.concatenate([near, vertices[::7], rng.normal(0, 300, (5, 2))])  # + vertices, + far away
        geos = shapely.line_locate_point(shapely.LineString(vertices), shapely.points(points))
        np.testing.assert_array_equal(locate_on_line(vertices, points, 1.2), geos)
