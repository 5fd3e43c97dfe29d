"""NAVSIM's PDM score on walt's metric caches: PDMS (v1.1), EPDMS (v2.2), the PDM-Closed reference.

Public API (names and signatures are stable): ``simulate``, ``comfort``, ``extended_comfort``,
``score``, ``summarize``, ``ScoringScene``, ``pdm_closed``.
"""

from walt.eval.comfort import comfort, extended_comfort
from walt.eval.reference import pdm_closed
from walt.eval.scene import ScoringError, ScoringScene
from walt.eval.score import score, summarize
from walt.eval.simulate import simulate

__all__ = [
    "ScoringError",
    "ScoringScene",
    "comfort",
    "extended_comfort",
    "pdm_closed",
    "score",
    "simulate",
    "summarize",
]
