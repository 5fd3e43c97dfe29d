"""Read and write NAVSIM / OpenScene log pickles (``navsim_logs/<split>/<log>.pkl``).

A log is a pickled list of frame dicts holding only builtins and numpy arrays. Pickle can run
arbitrary code, so logs are read with an unpickler that resolves only an allow-list of globals:
the few builtins pickle itself needs and numpy's array/scalar/dtype reconstruction, under both
the numpy 1.x (``numpy.core``) and numpy 2.x (``numpy._core``) module names, because the released
logs were written with numpy 1.
"""

from __future__ import annotations

import importlib
import os
import pickle
from pathlib import Path
from typing import Any

from walt.data.navsim.errors import LogFormatError
from walt.utils.io import atomic_open

_SAFE_BUILTINS = frozenset({"set", "frozenset", "bytes", "bytearray", "complex", "slice", "range"})
_SAFE_GLOBALS = frozenset(
    {
        ("_codecs", "encode"),  # protocol-2 pickles encode bytes as codecs.encode(str, "latin1")
        ("codecs", "encode"),
        ("numpy", "ndarray"),
        ("numpy", "dtype"),
        ("numpy._core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "scalar"),
        ("numpy._core.numeric", "_frombuffer"),  # protocol 5
    }
)


class UnsafePickleError(pickle.UnpicklingError):
    """The pickle references a global outside the allow-list."""


class RestrictedUnpickler(pickle.Unpickler):
    """An unpickler that refuses every global outside builtins' data types and numpy arrays."""

    def find_class(self, module: str, name: str) -> Any:
        if module == "__builtin__":  # protocol-2 pickles written by Python 2 or with fix_imports
            module = "builtins"
        if module == "builtins" and name in _SAFE_BUILTINS:
            return getattr(importlib.import_module("builtins"), name)
        canonical = "numpy._core" + module[len("numpy.core") :] if module.startswith("numpy.core") else module
        if (canonical, name) in _SAFE_GLOBALS:
            return getattr(_import_numpy_module(canonical), name)
        raise UnsafePickleError(f"refusing to load global {module}.{name}: logs may contain only builtins and numpy")


def _import_numpy_module(canonical: str):
    try:
        return importlib.import_module(canonical)
    except ImportError:  # numpy < 2 has numpy.core only
        return importlib.import_module("numpy.core" + canonical[len("numpy._core") :])


def read_log(path: str | os.PathLike) -> list[dict]:
    """Read a log pickle into its list of frame dicts (time order, one per 2 Hz key frame).

    Raises :class:`LogFormatError` naming the file if it cannot be read, references a disallowed
    global, or is not a list of dicts.
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            frames = RestrictedUnpickler(f).load()
    except UnsafePickleError as e:
        raise LogFormatError(path, None, f"unsafe pickle: {e}") from None
    except (
        pickle.UnpicklingError,
        EOFError,
        ValueError,
        TypeError,
        AttributeError,
        ImportError,
        IndexError,
        KeyError,
    ) as e:
        raise LogFormatError(path, None, f"corrupt pickle ({type(e).__name__}: {e})") from None
    if not isinstance(frames, list):
        raise LogFormatError(path, None, f"holds a {type(frames).__name__}, expected a list of frame dicts")
    for i, frame in enumerate(frames):
        if not isinstance(frame, dict):
            raise LogFormatError(path, None, f"frame {i} is a {type(frame).__name__}, expected a dict")
    return frames


def write_log(path: str | os.PathLike, frames: list[dict], protocol: int = 4) -> None:
    """Write ``frames`` as a log pickle atomically (temporary file, fsync, rename)."""
    if not isinstance(frames, list) or not all(isinstance(f, dict) for f in frames):
        raise TypeError("write_log expects a list of frame dicts")
    with atomic_open(path, "wb") as f:
        pickle.dump(frames, f, protocol=protocol)
