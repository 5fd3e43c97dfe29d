"""What the before/after benchmarks share: this tree's and an earlier revision's sources, and the
one-thread environment their timed children run in (so the numbers are per core)."""

from __future__ import annotations

import contextlib
import os
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

from walt.utils.pool import THREAD_VARIABLES

ROOT = Path(__file__).resolve().parents[2]


@contextlib.contextmanager
def walt_sources(against: str | None) -> Iterator[dict[str, Path]]:
    """``{label: src folder}``: this tree's, and with ``against`` that git revision's, checked out into a
    temporary worktree that is removed afterwards."""
    sources = {"walt (this tree)": ROOT / "src"}
    worktree = None
    if against:
        worktree = Path(tempfile.mkdtemp(prefix="walt-against-"))
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(worktree), against], check=True)
        sources[f"walt {against}"] = worktree / "src"
    try:
        yield sources
    finally:
        if worktree is not None:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(worktree)], check=False)


def one_thread_env(src: Path) -> dict[str, str]:
    """The environment of a timed child: one compute thread, walt imported from ``src``."""
    return os.environ | dict.fromkeys(THREAD_VARIABLES, "1") | {"PYTHONPATH": str(src)}
