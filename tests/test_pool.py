"""Worker pools run one compute thread per process."""

from __future__ import annotations

import torch

from walt.utils.pool import process_pool


def _threads() -> tuple[int, list[int]]:
    from threadpoolctl import threadpool_info

    return torch.get_num_threads(), [p["num_threads"] for p in threadpool_info()]


def test_pool_workers_have_one_thread():
    for spawn in (False, True):
        with process_pool(1, spawn=spawn) as pool:
            torch_threads, pools = pool.submit(_threads).result()
        assert torch_threads == 1
        assert pools and all(n == 1 for n in pools)
