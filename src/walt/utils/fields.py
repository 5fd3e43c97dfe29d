"""Dataclass fields with bounds a config check reads (``walt.schema``): a config class of a network or a loss
term declares its ranges here, next to its defaults, and the start-up check reports a value out of range
with the full key. Plain ``dataclasses.field`` objects: nothing is checked when the class is built directly."""

from __future__ import annotations

from dataclasses import MISSING, field
from typing import Any


def count(default: Any = MISSING, *, least: int = 1) -> Any:
    """An integer field ``>= least`` (``default`` as for ``dataclasses.field``)."""
    return field(default=default, metadata={"ge": least})


def nonneg(default: Any = MISSING) -> Any:
    """A number field ``>= 0``."""
    return field(default=default, metadata={"ge": 0})


def positive(default: Any = MISSING) -> Any:
    """A number field ``> 0``."""
    return field(default=default, metadata={"gt": 0})


def matching(default: Any, pattern: str, expected: str) -> Any:
    """A string field matching ``pattern`` (in full); ``expected`` says what it may be in messages."""
    return field(default=default, metadata={"pattern": pattern, "expected": expected})


def class_path(default: Any = MISSING) -> Any:
    """A string field naming an importable class (``package.module.Class``)."""
    return field(default=default, metadata={"importable": True})
