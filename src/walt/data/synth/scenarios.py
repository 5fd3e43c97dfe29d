"""The scenario templates by name (see the module docstrings of ``scenarios_road`` and ``scenarios_junction``).

Each template has a *twin* that looks the same to the ego state and command but needs another
future, told apart only by what the history frames show (a free or occupied lane, a lane that
ends or continues, a light that is green or red, a leader that moves off or not).
"""

from __future__ import annotations

from functools import partial

from walt.data.synth import scenarios_junction as junction
from walt.data.synth import scenarios_road as road

TEMPLATES = {
    "cruise": road.cruise,
    "follow": road.follow,
    "follow_braking": partial(road.follow, braking=True),
    "overtake_left": partial(road.overtake, direction=1),
    "overtake_right": partial(road.overtake, direction=-1),
    "overtake_blocked": partial(road.overtake, blocked=True),
    "lane_drop": road.lane_drop,
    "lane_drop_twin": partial(road.lane_drop, twin=True),
    "turn_left": partial(junction.turn, kind="left"),
    "turn_right": partial(junction.turn, kind="right"),
    "turn_red": partial(junction.turn, red=True),
    "t_junction": partial(junction.turn, t_junction=True),
    "red_light": junction.red_light,
    "green_light": partial(junction.red_light, green=True),
    "start_light": junction.start_at_light,
    "start_light_red": partial(junction.start_at_light, stays_red=True),
    "start_queue": partial(junction.start_at_light, queue=True),
    "queue_stopped": partial(junction.start_at_light, stays_red=True, queue=True),
}
