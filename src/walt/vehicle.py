"""The ego vehicle: nuPlan's Chrysler Pacifica, NAVSIM's ego (``get_pacifica_parameters``), in metres,
with the rear axle as the reference point. The world, its expert, the rasteriser and the scorer
all take its dimensions from here."""

from __future__ import annotations

WIDTH = 2.297
FRONT_LENGTH = 4.049  # rear axle to the front bumper
REAR_LENGTH = 1.127  # rear axle to the rear bumper
LENGTH = FRONT_LENGTH + REAR_LENGTH  # 5.176
HALF_LENGTH = LENGTH / 2
REAR_TO_CENTER = HALF_LENGTH - REAR_LENGTH  # 1.461: rear axle to the box centre
WHEEL_BASE = 3.089
