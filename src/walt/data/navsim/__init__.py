"""NAVSIM / OpenScene log I/O and scene cutting (navsim's conventions, restated)."""

from walt.data.navsim.errors import LogFormatError
from walt.data.navsim.parse import LogArrays, parse_frames
from walt.data.navsim.pickle_io import RestrictedUnpickler, read_log, write_log
from walt.data.navsim.scene import CutLog, LogReport, ReadPolicy, Scene, cut_log, scenes_from_log

__all__ = [
    "CutLog",
    "LogArrays",
    "LogFormatError",
    "LogReport",
    "ReadPolicy",
    "RestrictedUnpickler",
    "Scene",
    "cut_log",
    "parse_frames",
    "read_log",
    "scenes_from_log",
    "write_log",
]
