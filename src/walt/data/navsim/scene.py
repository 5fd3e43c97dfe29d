"""Cut NAVSIM scenes out of a log, with navsim's ``SceneFilter`` semantics and target conventions.

A scene is a window of ``num_history_frames + num_future_frames`` consecutive 2 Hz frames; its id
is the token of the *current* frame (index ``num_history_frames - 1``). Poses are expressed in the
current rear-axle frame: ``history`` covers t = -1.5 ... 0 s (last row zero), ``future`` 0.5 ... 5 s
and ``trajectory`` (the planning target, navsim's ``TrajectoryTargetBuilder``) 0.5 ... 4 s, t = 0
excluded. ``ego_status`` is navsim's ``EgoStatusFeatureBuilder`` vector: current velocity (2),
acceleration (2) and driving command (left, straight, right, unknown).

Problems are never silent: short logs, dropped windows without route and irregular frame spacing
are counted in a :class:`LogReport`; bad frames raise :class:`LogFormatError` (or are skipped and
counted with ``ReadPolicy(skip_bad=True)``); ``strict`` turns every irregularity into an error.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Collection
from dataclasses import dataclass, field

import numpy as np

from walt.data.navsim.errors import LogFormatError
from walt.data.navsim.geometry import absolute_to_relative
from walt.data.navsim.parse import LogArrays, parse_frames

log = logging.getLogger(__name__)

FRAME_INTERVAL_US = 500_000  # key frames are 0.5 s apart
NUM_TRAJECTORY_POSES = 8  # the 4 s planning target
EGO_STATUS_CHANNELS = 8  # velocity (2), acceleration (2), driving command one-hot (4)


@dataclass(frozen=True)
class ReadPolicy:
    """What to do with imperfect logs (navsim's own behaviour is the default)."""

    strict: bool = False  # every reported irregularity (short log, irregular spacing) raises
    skip_bad: bool = False  # scenes touching a malformed frame are skipped and counted instead of raising
    skip_irregular: bool = False  # scenes spanning an irregular frame gap are skipped and counted
    spacing_tolerance_s: float = 0.1  # |dt - 0.5 s| above this is an irregular gap

    def __post_init__(self) -> None:
        if self.strict and self.skip_irregular:
            raise ValueError("ReadPolicy: strict=true makes irregular spacing an error; do not also set skip_irregular")
        if self.spacing_tolerance_s < 0:
            raise ValueError("ReadPolicy: spacing_tolerance_s must be >= 0")


@dataclass(frozen=True, eq=False)
class Scene:
    """One NAVSIM scene: arrays in the current rear-axle frame (float64, like navsim)."""

    token: str  # token of the current frame = the scene id
    log_name: str
    trajectory: np.ndarray  # (8, 3) x, y, heading at t = 0.5 ... 4.0 s
    future: np.ndarray  # (num_future_frames, 3) at t = 0.5 ... 5.0 s
    history: np.ndarray  # (num_history_frames, 3) at t = -1.5 ... 0 s, last row zero
    ego_status: np.ndarray  # (8,) vx, vy, ax, ay, command one-hot (left, straight, right, unknown)
    timestamp: int  # microseconds of the current frame
    global_pose: np.ndarray  # (3,) current rear-axle pose in the map frame
    scene_token: str = ""  # nuPlan scene token of the current frame
    map_location: str = ""
    frame_tokens: tuple[str, ...] = ()
    irregular: bool = False  # the window spans an irregular frame gap
    recorded: dict | None = None  # the embedded world's record of what the expert did (``frame["walt"]``)

    @property
    def velocity(self) -> np.ndarray:
        return self.ego_status[0:2]

    @property
    def acceleration(self) -> np.ndarray:
        return self.ego_status[2:4]

    @property
    def driving_command(self) -> np.ndarray:
        return self.ego_status[4:8]


@dataclass
class LogReport:
    """What reading one log found: counts of everything that was dropped, skipped or odd."""

    path: str | None
    log_name: str
    n_frames: int
    num_frames: int  # frames per scene
    n_windows: int = 0  # candidate windows before filtering
    n_scenes: int = 0  # scenes kept
    no_route: int = 0  # windows dropped because the current frame has no route (navsim's has_route)
    not_in_tokens: int = 0  # windows dropped by a token filter
    irregular_gaps: int = 0  # frame gaps whose spacing is not 0.5 s
    irregular_scenes: int = 0  # kept scenes spanning an irregular gap
    skipped_irregular: int = 0
    skipped_bad: list[tuple[str, str]] = field(default_factory=list)  # (scene token, problem)
    bad_frames_outside: int = 0  # malformed frames that no kept scene uses

    @property
    def short(self) -> bool:
        return self.n_frames < self.num_frames

    def messages(self) -> list[str]:
        where = self.path or self.log_name
        out = []
        if self.short:
            out.append(f"{where}: {self.n_frames} frames, fewer than the {self.num_frames} a scene needs: no scenes")
        if self.irregular_gaps:
            out.append(
                f"{where}: {self.irregular_gaps} frame gap(s) not 0.5 s apart; {self.irregular_scenes} scene(s) "
                f"kept across them, {self.skipped_irregular} skipped"
            )
        for token, problem in self.skipped_bad:
            out.append(f"{where}: scene {token}: skipped: {problem}")
        if self.bad_frames_outside:
            out.append(f"{where}: {self.bad_frames_outside} malformed frame(s) outside every kept scene")
        return out


@dataclass
class CutLog:
    """All scenes of one log as stacked arrays (what the scene index stores)."""

    report: LogReport
    current: np.ndarray  # (N,) index of the current frame in the log
    tokens: list[str]
    trajectory: np.ndarray  # (N, 8, 3)
    future: np.ndarray  # (N, F, 3)
    history: np.ndarray  # (N, H, 3)
    ego_status: np.ndarray  # (N, 8)
    global_pose: np.ndarray  # (N, 3)
    timestamp: np.ndarray  # (N,)
    irregular: np.ndarray  # (N,) bool
    recorded: list[dict | None]  # (N,) recorded labels, where the log has them


def cut_log(
    arrays: LogArrays,
    num_history_frames: int = 4,
    num_future_frames: int = 10,
    frame_interval: int | None = None,
    has_route: bool = True,
    tokens: Collection[str] | None = None,
    policy: ReadPolicy | None = None,
) -> CutLog:
    """Cut a parsed log into scenes (vectorised); see the module docstring for the rules."""
    policy = policy or ReadPolicy()
    nh, nf = num_history_frames, num_future_frames
    if nh < 1 or nf < NUM_TRAJECTORY_POSES:
        raise ValueError(f"need num_history_frames >= 1 and num_future_frames >= {NUM_TRAJECTORY_POSES}")
    num_frames = nh + nf
    interval = num_frames if frame_interval is None else int(frame_interval)
    if interval < 1:
        raise ValueError("frame_interval must be >= 1")
    n = len(arrays.tokens)
    report = LogReport(arrays.path, arrays.log_name, n, num_frames)
    path = arrays.path

    gaps = np.diff(arrays.timestamps)
    bad_gap = np.abs(gaps - FRAME_INTERVAL_US) > policy.spacing_tolerance_s * 1e6
    backwards = gaps <= 0
    for i in arrays.problems:  # gaps next to a malformed frame are not spacing problems
        bad_gap[max(i - 1, 0) : i + 1] = False
        backwards[max(i - 1, 0) : i + 1] = False
    if backwards.any():  # not an irregular gap: the frames are out of time order
        k = int(np.flatnonzero(backwards)[0])
        t = arrays.timestamps
        raise LogFormatError(
            path,
            None,
            f"frame {arrays.tokens[k + 1]} has time stamp {t[k + 1]}, not after the frame before it ({t[k]})",
        )
    report.irregular_gaps = int(bad_gap.sum())

    if n < num_frames:
        if policy.strict:
            raise LogFormatError(path, None, f"has {n} frames, fewer than the {num_frames} a scene needs")
        report.bad_frames_outside = len(arrays.problems)
        return _empty_cut(report, nh, nf)

    starts = np.arange(0, n - num_frames + 1, interval)
    report.n_windows = len(starts)
    current = starts + nh - 1
    cur_ok = np.array([c not in arrays.problems for c in current], dtype=bool)
    keep = ~(cur_ok & ~arrays.has_route[current]) if has_route else np.ones(len(starts), dtype=bool)
    report.no_route = int((~keep).sum())
    if tokens is not None:
        in_tokens = np.array([arrays.tokens[c] in tokens for c in current], dtype=bool)
        report.not_in_tokens = int((keep & ~in_tokens).sum())
        keep &= in_tokens

    windows = starts[:, None] + np.arange(num_frames)  # (W, T)
    _drop_bad_frames(arrays, windows, current, keep, policy, report)
    irregular = _check_spacing(arrays, windows, current, keep, gaps, bad_gap, policy, report)

    sel = np.flatnonzero(keep)
    report.n_scenes = len(sel)
    if len(sel) == 0:
        return _empty_cut(report, nh, nf)
    win, cur = windows[sel], current[sel]
    origin = arrays.poses[cur]  # (N, 3)
    rel = absolute_to_relative(arrays.poses[win], origin)  # (N, T, 3)
    ego_status = np.concatenate([arrays.dynamics[cur], arrays.commands[cur]], axis=1)  # (N, 8)
    return CutLog(
        report=report,
        current=cur,
        tokens=[arrays.tokens[c] for c in cur],
        trajectory=rel[:, nh : nh + NUM_TRAJECTORY_POSES],
        future=rel[:, nh:],
        history=rel[:, :nh],
        ego_status=ego_status,
        global_pose=origin,
        timestamp=arrays.timestamps[cur],
        irregular=irregular[sel],
        recorded=[arrays.recorded[c] for c in cur],
    )


def _drop_bad_frames(arrays: LogArrays, windows, current, keep, policy: ReadPolicy, report: LogReport) -> None:
    """A kept window that uses a malformed frame raises (or, with ``skip_bad``, is dropped and counted)."""
    n = len(arrays.tokens)
    bad_frames = np.zeros(n, dtype=bool)
    bad_frames[list(arrays.problems)] = True
    starts = windows[:, 0]
    for w in np.flatnonzero(keep & bad_frames[windows].any(axis=1)):
        j = int(windows[w][bad_frames[windows[w]]][0])
        scene_token = arrays.tokens[current[w]]
        problem = f"frame {j - starts[w]} of the scene ({arrays.tokens[j]}): {arrays.problems[j]}"
        if not policy.skip_bad:
            raise LogFormatError(arrays.path, scene_token, problem)
        report.skipped_bad.append((scene_token, problem))
        keep[w] = False
    used = np.zeros(n, dtype=bool)
    used[windows[keep].ravel()] = True
    report.bad_frames_outside = int((bad_frames & ~used).sum())


def _check_spacing(arrays: LogArrays, windows, current, keep, gaps, bad_gap, policy, report) -> np.ndarray:
    """Which windows span a frame gap that is not 0.5 s: an error under ``strict``, dropped under
    ``skip_irregular``, else counted; returns the per-window flag (``keep`` is updated in place)."""
    irregular = bad_gap[windows[:, :-1]].any(axis=1) if len(arrays.tokens) > 1 else np.zeros(len(windows), bool)
    if policy.strict and report.irregular_gaps:
        g = int(np.flatnonzero(bad_gap)[0])
        hit = np.flatnonzero(keep & irregular)
        who = arrays.tokens[current[hit[0]]] if len(hit) else None
        problem = f"frames {g} and {g + 1} are {gaps[g] / 1e6:.3f} s apart, not 0.5 s"
        raise LogFormatError(arrays.path, who, f"{problem} ({report.irregular_gaps} such gaps)")
    if policy.skip_irregular:
        report.skipped_irregular = int((keep & irregular).sum())
        keep &= ~irregular
    report.irregular_scenes = int((keep & irregular).sum())
    return irregular


def _empty_cut(report: LogReport, nh: int, nf: int) -> CutLog:
    return CutLog(
        report=report,
        current=np.zeros(0, dtype=np.int64),
        tokens=[],
        trajectory=np.zeros((0, NUM_TRAJECTORY_POSES, 3)),
        future=np.zeros((0, nf, 3)),
        history=np.zeros((0, nh, 3)),
        ego_status=np.zeros((0, 8)),
        global_pose=np.zeros((0, 3)),
        timestamp=np.zeros(0, dtype=np.int64),
        irregular=np.zeros(0, dtype=bool),
        recorded=[],
    )


def scenes_from_log(
    frames: list[dict],
    num_history_frames: int = 4,
    num_future_frames: int = 10,
    frame_interval: int | None = None,
    has_route: bool = True,
    *,
    tokens: Collection[str] | None = None,
    policy: ReadPolicy | None = None,
    path: str | os.PathLike | None = None,
) -> list[Scene]:
    """navsim's scene cutting (``SceneFilter``) on one log's frames -> scenes in time order.

    ``frame_interval=None`` means non-overlapping windows (navsim's default); the standard splits
    use 1. ``has_route`` keeps only windows whose current frame has route roadblocks. Irregularities
    are logged as warnings; use :func:`cut_log` to get the :class:`LogReport` itself.
    """
    arrays = parse_frames(frames, path)
    cut = cut_log(arrays, num_history_frames, num_future_frames, frame_interval, has_route, tokens, policy)
    for message in cut.report.messages():
        log.warning("%s", message)
    nh = num_history_frames
    scenes = []
    for k, c in enumerate(cut.current):
        first = c - nh + 1
        scenes.append(
            Scene(
                token=cut.tokens[k],
                log_name=arrays.log_name,
                trajectory=cut.trajectory[k],
                future=cut.future[k],
                history=cut.history[k],
                ego_status=cut.ego_status[k],
                timestamp=int(cut.timestamp[k]),
                global_pose=cut.global_pose[k],
                scene_token=arrays.scene_tokens[c],
                map_location=arrays.map_location,
                frame_tokens=tuple(arrays.tokens[first : first + nh + num_future_frames]),
                irregular=bool(cut.irregular[k]),
                recorded=cut.recorded[k],
            )
        )
    return scenes
