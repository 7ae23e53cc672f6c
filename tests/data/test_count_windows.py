"""Count windows (the last N events before each stamp) and speed augmentation (time compressed or
stretched about the window's end), on hand-made streams with hand-computed answers."""

import numpy as np
import pytest
from conftest import expect_input_error, make_sequence

from eventpose.config import (
    TrainConfig,
    load_config,
    save_config,
    speed_augmentation,
    window_options,
)
from eventpose.data.augment import SpeedAugmentation, speed_windows
from eventpose.data.datasets import EventWindowDataset
from eventpose.data.windows import (
    Windows,
    sequence_windows,
    window_labels,
    windows_ending_at,
)
from eventpose.errors import InputError
from eventpose.runs.records import upgrade_checkpoint
from eventpose.types import EventArray, PoseArray, Sequence

# ten events at 0.01, 0.02, ..., 0.10 s (exact decimals: k / 100)
T = np.arange(1, 11) / 100


def events(t=T):
    n = len(t)
    return EventArray.from_columns(np.asarray(t, dtype=np.float64), np.arange(n) % 4, np.zeros(n), np.ones(n))


# ------------------------------------------------------------------------------- count windows
def test_a_count_window_holds_exactly_n_events_ending_at_its_time():
    w = windows_ending_at(T, np.array([0.05, 0.085, 0.10]), count=3, label_index=np.array([4, 7, 9]))
    assert w.start.tolist() == [2, 5, 7] and w.stop.tolist() == [5, 8, 10]
    assert w.num_events.tolist() == [3, 3, 3]
    # the last event is at or before the end, the next one after it
    assert np.all(T[w.stop - 1] <= w.t_end) and T[w.stop[0]] > w.t_end[0]
    np.testing.assert_array_equal(w.t_end, [0.05, 0.085, 0.10])
    np.testing.assert_array_equal(w.t_start, [0.02, 0.05, 0.07])  # the event just before each window
    assert w.label_index.tolist() == [4, 7, 9]


def test_an_event_on_the_end_time_belongs_to_the_window():
    w = windows_ending_at(T, np.array([0.04]), count=2)
    assert (w.start.tolist(), w.stop.tolist()) == ([2], [4])  # 0.03 and 0.04


def test_a_short_stream_takes_what_there_is_and_nothing_after_the_end():
    w = windows_ending_at(T, np.array([0.005, 0.02, 0.03]), count=5)
    assert w.start.tolist() == [0, 0, 0] and w.stop.tolist() == [0, 2, 3]
    assert w.num_events.tolist() == [0, 2, 3]
    np.testing.assert_array_equal(w.t_start, [0.005, 0.01, 0.01])  # empty: its own end; else the first event
    empty = windows_ending_at(np.zeros(0), np.array([1.0]), count=5)
    assert empty.num_events.tolist() == [0] and empty.t_start.tolist() == [1.0]


def test_a_duration_window_ending_at_a_time():
    w = windows_ending_at(T, np.array([0.05, 0.1]), duration_s=0.025)
    assert w.start.tolist() == [2, 7] and w.stop.tolist() == [5, 10]  # (0.025, 0.05] and (0.075, 0.1]
    np.testing.assert_allclose(w.t_start, [0.025, 0.075])
    with pytest.raises(ValueError):
        windows_ending_at(T, np.array([0.05]), duration_s=0.01, count=3)
    with pytest.raises(InputError):
        windows_ending_at(T, np.array([0.05]), count=0)


def hand_sequence():
    """Events at 0.01 .. 0.10 s, stamps at 0.01, 0.04, 0.07, 0.10 s."""
    stamps = np.array([0.01, 0.04, 0.07, 0.10])
    gt = PoseArray(stamps, np.arange(12.0).reshape(4, 3), np.tile([0.0, 0.0, 0.0, 1.0], (4, 1)))
    return Sequence("hand", events(), gt, None, 4, 4)


def test_sequence_count_windows_keep_the_stamps_labels_and_indices():
    seq = hand_sequence()
    time = sequence_windows(seq)
    count = sequence_windows(seq, window="count", window_events=4)
    assert time.label_index.tolist() == count.label_index.tolist() == [1, 2, 3]
    np.testing.assert_array_equal(time.t_end, count.t_end)
    assert time.num_events.tolist() == [3, 3, 3]
    assert count.start.tolist() == [0, 3, 6] and count.stop.tolist() == [4, 7, 10]
    assert count.num_events.tolist() == [4, 4, 4]
    np.testing.assert_array_equal(window_labels(count, seq.poses).position, seq.poses.position[1:])
    short = sequence_windows(seq, window="count", window_events=6)
    assert short.num_events.tolist() == [4, 6, 6]  # the first takes the 4 events before its stamp


def test_sequence_windows_refuse_a_count_without_its_number_and_an_unknown_kind():
    seq = hand_sequence()
    expect_input_error(lambda: sequence_windows(seq, window="count"), "data.window_events")
    expect_input_error(lambda: sequence_windows(seq, window="count", window_events=0), "data.window_events")
    expect_input_error(lambda: sequence_windows(seq, window="events"), "data.window")


# -------------------------------------------------------------------------------- speed
def one_window(t_start=0.064, t_end=0.10, start=6, stop=10):
    return Windows(np.array([start]), np.array([stop]), np.array([t_start]), np.array([t_end]), np.array([3]))


def test_time_compression_reaches_back_s_times_and_scales_times_exactly():
    # window (0.064, 0.10], s = 2: the events of (0.028, 0.10] (0.03 .. 0.10), t' = 0.10 - (0.10 - t) / 2
    # (no edge on an event: float rounding decides nothing here)
    out, w = speed_windows(events(), one_window(), np.array([2.0]))
    np.testing.assert_allclose(out.t, [0.065, 0.07, 0.075, 0.08, 0.085, 0.09, 0.095, 0.10], rtol=0, atol=1e-15)
    assert out.x.tolist() == (np.arange(2, 10) % 4).tolist()  # the events of 0.03 .. 0.10, in order
    assert (w.start.tolist(), w.stop.tolist()) == ([0], [8])
    assert w.t_start.tolist() == [0.064] and w.t_end.tolist() == [0.10] and w.label_index.tolist() == [3]
    assert np.all(out.t > w.t_start[0]) and np.all(out.t <= w.t_end[0])


def test_time_stretching_keeps_fewer_events_and_the_stream_start_clips():
    # s = 0.5: the events of (0.082, 0.10] (0.09, 0.10) stretched to t' = 0.10 - (0.10 - t) * 2
    out, w = speed_windows(events(), one_window(), np.array([0.5]))
    np.testing.assert_allclose(out.t, [0.08, 0.10], rtol=0, atol=1e-15)
    assert w.num_events.tolist() == [2]
    # s = 3 from (0.064, 0.10] reaches back to -0.008: clipped to the stream's first event
    out, w = speed_windows(events(), one_window(), np.array([3.0]))
    assert w.num_events.tolist() == [10]
    np.testing.assert_allclose(out.t[0], 0.10 - 0.09 / 3, rtol=0, atol=1e-15)


def test_count_windows_scale_only_the_times():
    w = one_window(t_start=0.06, t_end=0.10, start=6, stop=10)  # 0.07 .. 0.10
    out, ow = speed_windows(events(), w, np.array([2.0]), window="count")
    np.testing.assert_allclose(out.t, [0.085, 0.09, 0.095, 0.10], rtol=0, atol=1e-15)
    np.testing.assert_allclose(ow.t_start, [0.08], rtol=0, atol=1e-15)  # 0.10 - 0.04 / 2
    assert ow.t_end.tolist() == [0.10] and ow.label_index.tolist() == [3] and ow.num_events.tolist() == [4]


def test_speed_windows_leave_their_inputs_alone_and_check_factors():
    ev, w = events(), one_window()
    before = ev.t.copy()
    speed_windows(ev, w, np.array([2.0]))
    np.testing.assert_array_equal(ev.t, before)
    assert w.start.tolist() == [6]
    with pytest.raises(ValueError):
        speed_windows(ev, w, np.array([0.0]))
    with pytest.raises(ValueError):
        speed_windows(ev, w, np.array([1.0, 2.0]))


def test_speed_factors_are_log_uniform_in_the_range():
    aug = SpeedAugmentation(1 / 3, 3.0)
    s = aug.draw(20000, np.random.default_rng(0))
    assert s.min() >= 1 / 3 and s.max() <= 3.0
    # log-uniform: log s uniform on [-log 3, log 3], so a quarter of the draws lie below 3^-0.5
    assert abs(np.mean(s < 3 ** -0.5) - 0.25) < 0.02 and abs(np.median(np.log(s))) < 0.03
    assert not SpeedAugmentation().active and aug.active
    np.testing.assert_array_equal(SpeedAugmentation(2.0, 2.0).draw(3, np.random.default_rng(0)), [2.0, 2.0, 2.0])
    expect_input_error(lambda: SpeedAugmentation(2.0, 1.0), "speed_min")
    expect_input_error(lambda: SpeedAugmentation(0.0, 1.0), "positive")


def test_the_dataset_augments_speed_and_keeps_the_labels():
    seq = make_sequence(num_poses=21, events_per_window=60)
    windows = sequence_windows(seq)
    plain = EventWindowDataset(seq, windows, np.arange(5, 15), representation="counts")
    fast = EventWindowDataset(seq, windows, np.arange(5, 15), representation="counts",
                              speed=SpeedAugmentation(2.0, 2.0))
    np.testing.assert_array_equal(plain.targets(range(10)), fast.targets(range(10)))
    x_plain = plain.images(range(10), np.random.default_rng(0))
    x_fast = fast.images(range(10), np.random.default_rng(0))
    # twice the span: about twice the events in every window (counts sums them)
    ratio = x_fast.sum(dim=(1, 2, 3)) / x_plain.sum(dim=(1, 2, 3))
    assert np.all((ratio.numpy() > 1.5) & (ratio.numpy() < 2.6))
    # without a generator (validation, evaluation): no augmentation
    np.testing.assert_array_equal(fast.images(range(10)).numpy(), plain.images(range(10)).numpy())
    # data.fraction applies to the events of the longer span: half of twice the span, about one window's
    half = EventWindowDataset(seq, windows, np.arange(5, 15), representation="counts", fraction=0.5,
                              speed=SpeedAugmentation(2.0, 2.0))
    ratio = half.images(range(10), np.random.default_rng(0)).sum(dim=(1, 2, 3)) / x_plain.sum(dim=(1, 2, 3))
    assert np.all((ratio.numpy() > 0.75) & (ratio.numpy() < 1.3))


def test_count_windows_speed_changes_no_image_that_ignores_time():
    seq = make_sequence(num_poses=21, events_per_window=60)
    windows = sequence_windows(seq, window="count", window_events=40)
    plain = EventWindowDataset(seq, windows, representation="polarity")
    fast = EventWindowDataset(seq, windows, representation="polarity",
                              speed=SpeedAugmentation(0.5, 3.0, window="count"))
    np.testing.assert_array_equal(fast.images(range(8), np.random.default_rng(1)).numpy(),
                                  plain.images(range(8)).numpy())


# ------------------------------------------------------------------------------- config
def test_window_and_speed_settings_round_trip(tmp_path):
    config = load_config(None, ['data.window="count"', "data.window_events=500", "data.speed_min=0.5",
                                "data.speed_max=2.0"])
    path = save_config(config, tmp_path / "config.toml")
    again = load_config(path)
    assert again.to_dict() == config.to_dict()
    assert (again.data.window, again.data.window_events) == ("count", 500)
    assert window_options(again.data) == {"max_gap_s": None, "window": "count", "window_events": 500}
    assert speed_augmentation(again.data) == SpeedAugmentation(0.5, 2.0, window="count")
    assert TrainConfig.from_dict(config.to_dict()).to_dict() == config.to_dict()
    defaults = load_config(None)
    assert defaults.data.window == "time" and not speed_augmentation(defaults.data).active


def test_window_settings_are_checked():
    expect_input_error(lambda: load_config(None, ['data.window="count"']), "command line", "data.window_events")
    expect_input_error(lambda: load_config(None, ["data.window_events=100"]), "command line", "data.window_events")
    expect_input_error(lambda: load_config(None, ['data.window="events"']), "data.window must be one of")
    expect_input_error(lambda: load_config(None, ["data.speed_min=2.0"]), "data.speed_min must be at most")
    expect_input_error(lambda: load_config(None, ["data.speed_max=0"]), "data.speed_max must be greater than 0")


def test_a_config_of_before_count_windows_reads_as_time_windows():
    old = {"format": "eventpose-checkpoint/1", "model_args": {"name": "posenet-compact"}, "model_state": {},
           "config": {"data": {"representation": "polarity", "fraction": 1.0}}, "normalizer": {"kind": "identity"},
           "sequences": [{"name": "a"}]}
    config = TrainConfig.from_dict(upgrade_checkpoint(old)["config"])
    assert config.data.window == "time" and config.data.window_events is None
    assert config.data.speed_min == config.data.speed_max == 1.0
