"""PDMS / EPDMS as a torchmetrics ``Metric``: per-scene sub-metrics keyed by ``scene_idx``.

Under DDP, Lightning's distributed sampler repeats scenes to even out the ranks; ``compute()``
gathers every rank's rows and keeps one per ``scene_idx``, so the score is the mean over the split's
scenes exactly once. The two-frame extended comfort (EC) needs each scene's previous scene of the
same log, wherever it was scored: the simulated states travel with the rows and EC is computed
after gathering, from (``log_idx``, ``timestamp_us``).
"""

from __future__ import annotations

import hashlib

import numpy as np
import torch
from torchmetrics import Metric
from torchmetrics.utilities import dim_zero_cat

from walt.eval.score import V1_COLUMNS, V2_COLUMNS, add_extended_comfort

COLUMNS = tuple(f"v1_{c}" for c in V1_COLUMNS) + tuple(f"v2_{c}" for c in V2_COLUMNS if c not in ("ec", "epdms"))


class PDMScore(Metric):
    """``update(scene_idx, rows, states)``; ``compute() -> {column: mean}`` (and ``scenes``)."""

    full_state_update = False
    higher_is_better = True

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for name in ("scene_idx", "log_idx", "timestamp_us", "values", "states"):
            self.add_state(name, default=[], dist_reduce_fx="cat")

    def update(self, scene_idx, rows: list[dict], states) -> None:
        """``rows`` from ``walt.eval.score.score_scenes`` (both versions), ``states`` (B, 41, 11) its plans."""
        values = torch.tensor([[float(r[c]) for c in COLUMNS] for r in rows], dtype=torch.float64)
        logs = [int(hashlib.sha1(r["log_name"].encode()).hexdigest()[:15], 16) for r in rows]
        self.scene_idx.append(torch.as_tensor(scene_idx, dtype=torch.long, device=self.device).reshape(-1))
        self.log_idx.append(torch.tensor(logs, dtype=torch.long, device=self.device))
        self.timestamp_us.append(
            torch.tensor([int(r["timestamp_us"]) for r in rows], dtype=torch.long, device=self.device)
        )
        self.values.append(values.to(self.device))
        self.states.append(torch.as_tensor(np.asarray(states), dtype=torch.float64, device=self.device))

    def compute(self) -> dict[str, torch.Tensor]:
        if isinstance(self.scene_idx, list) and not self.scene_idx:
            raise ValueError("PDMScore.compute() before any update: no scene was scored")
        idx = dim_zero_cat(self.scene_idx).cpu().numpy()
        _, first = np.unique(idx, return_index=True)  # one row per scene (DDP padding repeats some)
        values = dim_zero_cat(self.values).cpu().numpy()[first]
        states = dim_zero_cat(self.states).cpu().numpy()[first]
        logs = dim_zero_cat(self.log_idx).cpu().numpy()[first]
        times = dim_zero_cat(self.timestamp_us).cpu().numpy()[first]
        rows = [
            dict(zip(COLUMNS, v.tolist(), strict=True)) | {"log_name": int(g), "timestamp_us": int(t)}
            for v, g, t in zip(values, logs, times, strict=True)
        ]
        add_extended_comfort(rows, states)
        out = {c: float(np.mean([r[c] for r in rows])) for c in (*COLUMNS, "v2_epdms")}
        ec = [r["v2_ec"] for r in rows if not np.isnan(r["v2_ec"])]
        out["v2_ec"] = float(np.mean(ec)) if ec else float("nan")
        out["scenes"] = float(len(rows))
        return {k: torch.tensor(v, dtype=torch.float64) for k, v in out.items()}
