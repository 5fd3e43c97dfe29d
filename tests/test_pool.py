"""Worker pools run one compute thread per process and die with the process that started them."""

from __future__ import annotations

import fcntl
import signal
import subprocess
import sys
import time

import pytest
import torch

from walt.utils.pool import THREAD_VARIABLES, process_pool


def _threads() -> tuple[int, list[int]]:
    from threadpoolctl import threadpool_info

    return torch.get_num_threads(), [p["num_threads"] for p in threadpool_info()]


def test_pool_workers_have_one_thread(monkeypatch):
    threads = torch.get_num_threads()
    for variable in THREAD_VARIABLES:  # a parent of two threads, whatever the suite's own processes run
        monkeypatch.setenv(variable, "2")
    torch.set_num_threads(2)
    try:
        _pools_run_one_thread()
    finally:
        torch.set_num_threads(threads)


def _pools_run_one_thread() -> None:
    for spawn in (False, True):
        with process_pool(1, spawn=spawn) as pool:
            torch_threads, pools = pool.submit(_threads).result()
        assert torch_threads == 1
        assert pools and all(n == 1 for n in pools)


HOLDER = r"""
import fcntl, sys, time
from walt.utils.pool import process_pool

lock = open(sys.argv[1], "w")
fcntl.flock(lock, fcntl.LOCK_EX)  # as a stage entry's build holds its lock while its pool works
pool = process_pool(2, spawn=sys.argv[2] == "spawn")
for f in [pool.submit(time.sleep, 0.2) for _ in range(4)]:
    f.result()
print(" ".join(str(p) for p in pool._processes), flush=True)
time.sleep(120)
"""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as f:
            return "\nState:\tZ" not in f.read()  # a zombie has exited, only its parent has not reaped it
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
@pytest.mark.parametrize("start", ["fork", "spawn"])
def test_workers_die_with_a_killed_parent_and_free_its_lock(tmp_path, start):
    lock = tmp_path / "entry.lock"
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(lock), start], stdout=subprocess.PIPE, text=True)
    workers = [int(p) for p in holder.stdout.readline().split()]
    assert len(workers) == 2 and all(_alive(p) for p in workers)
    holder.send_signal(signal.SIGKILL)
    holder.wait(timeout=30)
    deadline = time.monotonic() + 20
    while any(_alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_alive(p) for p in workers), "a worker outlived its killed parent"
    with open(lock, "w") as f:  # nothing holds the entry's lock any more
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
