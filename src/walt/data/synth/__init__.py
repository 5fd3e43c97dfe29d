"""The embedded driving world: procedural maps, IDM traffic and an expert ego, written as NAVSIM logs.

``walt-synth`` (or ``walt-train stage=world``) generates it; :func:`generate` is the library entry.
"""

from walt.data.synth.config import WorldConfig
from walt.data.synth.generate import draw_episode, generate, make_log
from walt.data.synth.roadmap import RoadMap

__all__ = ["RoadMap", "WorldConfig", "draw_episode", "generate", "make_log"]
