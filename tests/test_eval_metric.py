"""PDMScore (torchmetrics): rows de-duplicated by scene_idx, EC after gathering, equal under 2-rank DDP."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

from walt.eval.pdm_metric import COLUMNS, PDMScore
from walt.eval.simulate import AX, NUM_STATES, VX

T = np.arange(41) * 0.1


def _states(accel: float) -> np.ndarray:
    s = np.zeros((41, NUM_STATES))
    s[:, 0] = 10 * T + 0.5 * accel * T**2
    s[:, VX] = 10 + accel * T
    s[:, AX] = accel
    return s


def _rows(ids):
    """Scene k of one log starts 0.5 k s in; PDMS = 0.1 k, EPDMS inputs all 1 except scene 3 (braking)."""
    rows = []
    for k in ids:
        r = dict.fromkeys(COLUMNS, 1.0) | {"log_name": "log_a", "timestamp_us": 500_000 * k}
        r["v1_pdms"] = 0.1 * k
        rows.append(r)
    return rows, np.stack([_states(-3.0 if k == 3 else 0.0) for k in ids])


# scene 0 has no predecessor (EC undefined); 1, 2 compare equal plans (EC 1); 3 and 4 pair with the braking scene (EC 0)
EXPECTED = {"v1_pdms": 0.2, "v2_ec": 0.5, "v2_epdms": (1.0 + 1.0 + 1.0 + 14 / 16 + 14 / 16) / 5, "scenes": 5.0}


def _check(out: dict) -> None:
    for k, v in EXPECTED.items():
        assert float(out[k]) == pytest.approx(v), k


def test_duplicates_count_once_and_ec_pairs_across_updates():
    metric = PDMScore()
    for ids in ([0, 1, 2], [3, 4, 0], [2]):  # repeats, in any order, in separate updates
        rows, states = _rows(ids)
        metric.update(torch.tensor(ids), rows, states)
    _check(metric.compute())
    with pytest.raises(ValueError, match="no scene"), pytest.warns(UserWarning, match="before the ``update``"):
        PDMScore().compute()


def _rank(rank: int, world: int, port: int, out: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    torch.distributed.init_process_group("gloo", rank=rank, world_size=world)
    metric = PDMScore()
    ids = [[0, 1, 2], [3, 4, 0]][rank]  # rank 1's last scene is the sampler's padding
    rows, states = _rows(ids)
    metric.update(torch.tensor(ids), rows, states)
    result = {k: float(v) for k, v in metric.compute().items()}
    with open(f"{out}.{rank}", "w") as f:
        json.dump(result, f)
    torch.distributed.destroy_process_group()


@pytest.mark.slow
def test_two_ranks_give_the_single_process_score(tmp_path):
    from lightning.fabric.plugins.environments.lightning import find_free_network_port

    out = str(tmp_path / "pdm")
    mp.spawn(_rank, args=(2, find_free_network_port(), out), nprocs=2, join=True)
    for rank in (0, 1):
        with open(f"{out}.{rank}") as f:
            _check(json.load(f))
