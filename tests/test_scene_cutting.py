"""navsim's scene cutting: window counts, has_route, tokens, and how bad input is surfaced."""

import numpy as np
import pytest

from walt.data.navsim import LogFormatError, ReadPolicy, cut_log, parse_frames, scenes_from_log

from helpers import T0, straight_frames


@pytest.mark.parametrize(
    ("n", "interval", "expected"),
    [(30, None, 2), (30, 1, 17), (30, 5, 4), (14, None, 1), (27, None, 1), (28, None, 2), (13, 1, 0)],
)
def test_window_counts(n, interval, expected):
    # windows frames[i : i + 14] for i = 0, interval, ...; incomplete windows dropped
    assert len(scenes_from_log(straight_frames(n), frame_interval=interval)) == expected


def test_window_starts_follow_frame_interval():
    frames = straight_frames(30)
    scenes = scenes_from_log(frames, frame_interval=5)
    assert [s.token for s in scenes] == [frames[i + 3]["token"] for i in (0, 5, 10, 15)]


def test_custom_history_and_future_lengths():
    frames = straight_frames(20)
    (scene, *_) = scenes_from_log(frames, num_history_frames=2, num_future_frames=8, frame_interval=1)
    assert scene.token == frames[1]["token"] and scene.history.shape == (2, 3) and scene.future.shape == (8, 3)
    with pytest.raises(ValueError, match="num_future_frames"):
        scenes_from_log(frames, num_future_frames=6)


def test_has_route_filters_on_the_current_frame():
    frames = straight_frames(20)
    for i in (3, 4, 5):  # current frames of windows 0, 1, 2
        frames[i]["roadblock_ids"] = []
    report = cut_log(parse_frames(frames), frame_interval=1).report
    assert report.n_windows == 7 and report.no_route == 3 and report.n_scenes == 4
    assert len(scenes_from_log(frames, frame_interval=1, has_route=False)) == 7


def test_token_filter():
    frames = straight_frames(20)
    wanted = {frames[5]["token"], frames[8]["token"], "not-a-token"}
    scenes = scenes_from_log(frames, frame_interval=1, tokens=wanted)
    assert [s.token for s in scenes] == [frames[5]["token"], frames[8]["token"]]


def test_short_log_yields_nothing_and_is_reported():
    cut = cut_log(parse_frames(straight_frames(10), "short.pkl"))
    assert cut.report.short and cut.report.n_scenes == 0 and len(cut.tokens) == 0
    assert "short.pkl: 10 frames, fewer than the 14" in cut.report.messages()[0]
    with pytest.raises(LogFormatError, match="short.pkl: has 10 frames"):
        cut_log(parse_frames(straight_frames(10), "short.pkl"), policy=ReadPolicy(strict=True))


def _gap_frames():
    frames = straight_frames(30)
    for i in range(20, 30):  # a dropped frame: 1.0 s between frames 19 and 20
        frames[i]["timestamp"] = T0 + (i + 1) * 500_000
    return frames


def test_irregular_spacing_is_counted_flagged_skipped_or_fatal():
    frames = _gap_frames()
    cut = cut_log(parse_frames(frames, "gap.pkl"), frame_interval=1)
    # windows frames[s : s + 14] with s = 7 ... 16 contain the gap between frames 19 and 20
    assert cut.report.irregular_gaps == 1 and cut.report.irregular_scenes == 10
    assert cut.irregular.sum() == 10 and not cut.irregular[:7].any()
    skipped = cut_log(parse_frames(frames), frame_interval=1, policy=ReadPolicy(skip_irregular=True))
    assert skipped.report.skipped_irregular == 10 and skipped.report.n_scenes == 7
    with pytest.raises(LogFormatError, match=r"gap\.pkl: scene .*: frames 19 and 20 are 1\.000 s apart"):
        cut_log(parse_frames(frames, "gap.pkl"), frame_interval=1, policy=ReadPolicy(strict=True))
    with pytest.raises(ValueError, match="strict"):
        ReadPolicy(strict=True, skip_irregular=True)


def test_tolerance_accepts_jitter():
    frames = straight_frames(20)
    for i, f in enumerate(frames):
        f["timestamp"] = T0 + i * 500_000 + (30_000 if i % 2 else 0)  # +-30 ms jitter
    assert cut_log(parse_frames(frames)).report.irregular_gaps == 0


@pytest.mark.parametrize(
    ("corrupt", "message"),
    [
        (lambda f: f.__setitem__("ego2global_translation", np.array([1.0, np.nan, 0.0])), "contains NaN or inf"),
        (lambda f: f.__setitem__("ego_dynamic_state", [1.0, np.inf, 0.0, 0.0]), "contains NaN or inf"),
        (lambda f: f.pop("ego2global_rotation"), "missing key.*ego2global_rotation"),
        (lambda f: f.__setitem__("driving_command", np.zeros(3)), r"driving_command has shape \(3,\)"),
        (lambda f: f.__setitem__("timestamp", 1.5), "timestamp is a float"),
    ],
)
def test_bad_frames_name_file_scene_and_problem(corrupt, message):
    frames = straight_frames(20)
    corrupt(frames[8])
    arrays = parse_frames(frames, "bad.pkl")
    # frame 8 is in windows 0 ... 6 of frame_interval 1; the first of them is the scene of frame 3
    expected = rf"bad\.pkl: scene {frames[3]['token']}: frame 8 of the scene .*{message}"
    with pytest.raises(LogFormatError, match=expected):
        cut_log(arrays, frame_interval=1)
    cut = cut_log(arrays, frame_interval=1, policy=ReadPolicy(skip_bad=True))
    assert len(cut.report.skipped_bad) == 7 and cut.report.n_scenes == 0
    assert all("frame" in p for _, p in cut.report.skipped_bad)


def test_bad_frame_outside_every_scene_is_counted():
    frames = straight_frames(20)
    frames[19]["ego2global_translation"] = np.full(3, np.nan)  # only in windows that are never cut (interval 14)
    cut = cut_log(parse_frames(frames))
    assert cut.report.n_scenes == 1 and cut.report.bad_frames_outside == 1
    assert "1 malformed frame(s) outside" in cut.report.messages()[-1]


def test_frames_of_several_logs_are_refused():
    frames = straight_frames(14)
    frames[5]["log_name"] = "other"
    with pytest.raises(LogFormatError, match="several logs"):
        parse_frames(frames, "x.pkl")


@pytest.mark.parametrize(
    ("corrupt", "message"),
    [
        (lambda f: f.__setitem__("driving_command", np.array([0, 1, 1, 0])), "is not one-hot"),
        (lambda f: f.__setitem__("driving_command", np.zeros(4)), "is not one-hot"),
        (lambda f: f.__setitem__("timestamp", True), "timestamp is a bool"),
        (lambda f: f.__setitem__("timestamp", 2**70), "outside 0"),
        (lambda f: f.__setitem__("log_name", 7), "log_name is a int"),
    ],
)
def test_more_malformed_fields(corrupt, message):
    frames = straight_frames(14)
    corrupt(frames[5])
    with pytest.raises(LogFormatError, match=message):
        cut_log(parse_frames(frames, "x.pkl"))


def test_repeated_frame_tokens_are_malformed():
    frames = straight_frames(14)
    frames[9]["token"] = frames[2]["token"]
    with pytest.raises(LogFormatError, match=rf"frame 9 of the scene .*token {frames[2]['token']} is also frame 2"):
        cut_log(parse_frames(frames, "dup.pkl"))


def test_malformed_frames_of_a_short_log_are_counted():
    frames = straight_frames(10)
    frames[4]["ego2global_translation"] = np.full(3, np.nan)
    report = cut_log(parse_frames(frames)).report
    assert report.short and report.bad_frames_outside == 1


def test_frames_out_of_time_order_are_malformed_not_irregular():
    frames = straight_frames(20)
    frames[12]["timestamp"] = frames[11]["timestamp"] - 500_000  # 0.5 s back in time
    with pytest.raises(LogFormatError, match=rf"back\.pkl: frame {frames[12]['token']} has time stamp .* not after"):
        cut_log(parse_frames(frames, "back.pkl"), frame_interval=1)
    frames[12]["timestamp"] = frames[11]["timestamp"]  # the same time twice
    with pytest.raises(LogFormatError, match="not after the frame before it"):
        cut_log(parse_frames(frames, "back.pkl"), frame_interval=1)
