"""A one-line description of the machine, and of the command and run, for result tables."""

from __future__ import annotations

import datetime
import os
import platform
import shlex


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            return next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


def describe() -> str:
    return f"{cpu_name()}, {os.cpu_count()} cores, Python {platform.python_version()}"


def provenance(script: str, argv: list[str], seconds: float, **settings) -> list[str]:
    """The ``Command:`` and ``Machine:`` lines of a result table made by ``python <script> <argv>``
    (with ``WALT_HOME`` when set), its date, wall time and ``settings`` (e.g. workers, threads)."""
    import torch

    command = f"python {script} {shlex.join(argv)}".rstrip()
    if "WALT_HOME" in os.environ:
        command = f"WALT_HOME={os.environ['WALT_HOME']} {command}"
    extra = f" ({', '.join(f'{k}: {v}' for k, v in settings.items())})" if settings else ""
    return [
        f"Command: `{command}`  ",
        f"Machine: {describe()}, torch {torch.__version__}; {datetime.date.today().isoformat()}; "
        f"{seconds:.0f} s{extra}.",
    ]
