"""The one exception type for bad NAVSIM-format input: it always names the file and, when known, the scene."""

from __future__ import annotations

import os


class LogFormatError(ValueError):
    """A log file (or one of its scenes) cannot be used as it is.

    The message is ``"<path>: scene <token>: <problem>"`` (``scene`` omitted when the problem
    concerns the whole file), so a user can find the offending data directly.
    """

    def __init__(self, path: str | os.PathLike | None, token: str | None, problem: str):
        self.path = None if path is None else str(path)
        self.token = token
        self.problem = problem
        where = self.path if self.path is not None else "<frames>"
        scene = f": scene {token}" if token else ""
        super().__init__(f"{where}{scene}: {problem}")

    def __reduce__(self):  # keep the fields when the error crosses a process boundary
        return (type(self), (self.path, self.token, self.problem))
