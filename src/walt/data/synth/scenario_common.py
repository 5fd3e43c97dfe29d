"""Helpers shared by the scenario templates: vehicles, speeds, and where a log's scenes start."""

from __future__ import annotations

import numpy as np

from walt.data.synth.roadmap import RoadMap
from walt.data.synth.traffic import IDM, Agent, PathFollower, Schedule


class AgentFactory:
    """Makes other vehicles with realistic sizes and driver parameters, numbered per episode."""

    def __init__(self, road: RoadMap, rng: np.random.Generator, prefix: str):
        self.road, self.rng, self.prefix = road, rng, prefix
        self.count = 0

    def size(self) -> tuple[float, float]:
        if self.rng.random() < 0.1:  # vans and small trucks
            return float(self.rng.uniform(5.5, 7.0)), float(self.rng.uniform(2.1, 2.4))
        return float(self.rng.uniform(4.3, 5.2)), float(self.rng.uniform(1.8, 2.1))

    def __call__(
        self,
        lanes: list[int],
        s: float,
        v: float,
        v_desired: float | None = None,
        parked=False,
        schedule: Schedule | None = None,
    ) -> Agent:
        length, width = self.size()
        follower = PathFollower(self.road, lanes)
        self.count += 1
        lane = self.road.lanes[lanes[0]]
        return Agent(
            token=f"{self.prefix}{self.count:03d}",
            follower=follower,
            length=length,
            width=width,
            s=float(s),
            v=float(v),
            v_desired=float(v_desired if v_desired is not None else lane.speed_limit * self.rng.uniform(0.85, 1.0)),
            parked=parked,
            schedule=schedule or Schedule(),
            idm=IDM(
                a_max=float(self.rng.uniform(1.2, 1.8)),
                b=2.0,
                s0=float(self.rng.uniform(2.0, 3.0)),
                headway=float(self.rng.uniform(1.2, 1.8)),
            ),
            reaction=float(self.rng.uniform(0.6, 1.2)),
        )


def first_time(t: np.ndarray, mask: np.ndarray) -> float | None:
    idx = np.flatnonzero(mask)
    return float(t[idx[0]]) if len(idx) else None
