"""Read and write NAVSIM / OpenScene log pickles (``navsim_logs/<split>/<log>.pkl``).

A log is a pickled list of frame dicts holding only builtins and numpy arrays. Pickle can run
arbitrary code, so logs are read with an unpickler that resolves only an allow-list of globals:
the few builtins pickle itself needs and numpy's array/scalar/dtype reconstruction, under both
the numpy 1.x (``numpy.core``) and numpy 2.x (``numpy._core``) module names, because the released
logs were written with numpy 1.
"""

from __future__ import annotations

import builtins
import codecs
import importlib
import io
import os
import pickle
from pathlib import Path
from typing import Any

import numpy as np

from walt.data.navsim.errors import LogFormatError
from walt.utils.io import atomic_open

_SAFE_BUILTINS = frozenset({"set", "frozenset", "bytes", "bytearray", "complex", "slice", "range"})
_CODECS = frozenset({("_codecs", "encode"), ("codecs", "encode")})  # protocol 2 writes bytes as encode(str)


class UnsafePickleError(pickle.UnpicklingError):
    """The pickle references a global outside the allow-list, or a forged numpy dtype."""


def _numpy_module(canonical: str):
    try:
        return importlib.import_module(canonical)
    except ImportError:  # numpy < 2 has numpy.core only
        return importlib.import_module("numpy.core" + canonical[len("numpy._core") :])


_multiarray = _numpy_module("numpy._core.multiarray")
_numeric = _numpy_module("numpy._core.numeric")


def _check_dtype(dtype: Any) -> None:
    """Refuse dtypes a pickle could use to make numpy read raw bytes as object pointers.

    A dtype's pickled state sets its flags; an object dtype stripped of its reference-counting
    flags would turn attacker bytes into pointers. Only plain (unstructured) dtypes whose flags
    equal those numpy gives the same type are accepted.
    """
    if not isinstance(dtype, np.dtype):
        raise UnsafePickleError(f"expected a numpy dtype, got {type(dtype).__name__}")
    if dtype.fields is not None or dtype.subdtype is not None:
        raise UnsafePickleError(f"structured dtype {dtype} is not allowed in logs")
    if dtype.flags != np.dtype(dtype.str).flags:
        raise UnsafePickleError(f"dtype {dtype} carries forged flags {dtype.flags}")


class _CheckedArray(np.ndarray):
    """Arrays are rebuilt as this subclass so their dtype is checked before numpy reads the data."""

    def __setstate__(self, state):
        if not isinstance(state, tuple) or len(state) not in (4, 5):
            raise UnsafePickleError("malformed ndarray state")
        _check_dtype(state[-3])  # (version,) shape, dtype, is_fortran, data
        super().__setstate__(state)


def _reconstruct(subtype, shape, dtype):
    if subtype is not np.ndarray:
        raise UnsafePickleError(f"refusing ndarray subclass {subtype!r}")
    return _multiarray._reconstruct(_CheckedArray, shape, dtype)


def _scalar(dtype, *args):
    _check_dtype(dtype)
    return _multiarray.scalar(dtype, *args)


def _frombuffer(buffer, dtype, shape, order):
    _check_dtype(dtype)
    return _numeric._frombuffer(buffer, dtype, shape, order)


_NUMPY_GLOBALS = {
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): np.dtype,
    ("numpy._core.multiarray", "_reconstruct"): _reconstruct,
    ("numpy._core.multiarray", "scalar"): _scalar,
    ("numpy._core.numeric", "_frombuffer"): _frombuffer,  # protocol 5
}


class RestrictedUnpickler(pickle.Unpickler):
    """An unpickler that refuses every global outside builtins' data types and numpy arrays.

    Use :func:`read_log` (or :func:`loads`), which also turns the checked arrays back into plain
    ``numpy.ndarray``.
    """

    def find_class(self, module: str, name: str) -> Any:
        if module == "__builtin__":  # protocol-2 pickles written by Python 2 or with fix_imports
            module = "builtins"
        if module == "builtins" and name in _SAFE_BUILTINS:
            return getattr(builtins, name)
        if (module, name) in _CODECS:
            return codecs.encode
        canonical = "numpy._core" + module[len("numpy.core") :] if module.startswith("numpy.core") else module
        if (canonical, name) in _NUMPY_GLOBALS:
            return _NUMPY_GLOBALS[canonical, name]
        raise UnsafePickleError(f"refusing to load global {module}.{name}: logs may contain only builtins and numpy")


def plain_arrays(obj: Any) -> Any:
    """Replace the checked arrays inside containers by plain ndarray views."""
    if isinstance(obj, _CheckedArray):
        arr = obj.view(np.ndarray)
        if arr.dtype == object:  # elements were unpickled by the same restricted unpickler
            out = np.empty(arr.shape, dtype=object)
            for i, x in enumerate(arr.flat):
                out.flat[i] = plain_arrays(x)
            return out
        return arr
    if isinstance(obj, dict):
        return {k: plain_arrays(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [plain_arrays(v) for v in obj]
    if isinstance(obj, tuple):
        return tuple(plain_arrays(v) for v in obj)
    return obj


def loads(data: bytes) -> Any:
    """Unpickle ``data`` with the restricted unpickler."""
    return plain_arrays(RestrictedUnpickler(io.BytesIO(data)).load())


def read_log(path: str | os.PathLike) -> list[dict]:
    """Read a log pickle into its list of frame dicts (time order, one per 2 Hz key frame).

    Raises :class:`LogFormatError` naming the file if it cannot be read, references a disallowed
    global, or is not a list of dicts.
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            frames = plain_arrays(RestrictedUnpickler(f).load())
    except UnsafePickleError as e:
        raise LogFormatError(path, None, f"unsafe pickle: {e}") from None
    except MemoryError:
        raise LogFormatError(path, None, "corrupt pickle: it asks for more memory than there is") from None
    except (
        pickle.UnpicklingError,
        EOFError,
        ValueError,
        TypeError,
        AttributeError,
        IndexError,
        KeyError,
        OverflowError,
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
