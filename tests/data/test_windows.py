import numpy as np
import pytest
from conftest import make_sequence

from eventpose.data.windows import (
    Gap,
    Windows,
    fixed_duration_range,
    groundtruth_gaps,
    max_gap_s,
    num_fixed_duration_windows,
    select_fraction,
    sequence_windows,
    window_labels,
    windows_between_stamps,
    windows_fixed_count,
    windows_fixed_duration,
)
from eventpose.types import PoseArray


def test_between_stamps_half_open_on_the_left():
    # events exactly on a stamp belong to the window that ends there
    t = np.array([0.0, 0.005, 0.005, 0.007, 0.010, 0.0150])
    stamps = np.array([0.0, 0.005, 0.010, 0.015, 0.020])
    w = windows_between_stamps(t, stamps)
    assert w.start.tolist() == [1, 3, 5]
    assert w.stop.tolist() == [3, 5, 6]
    assert w.label_index.tolist() == [1, 2, 3]
    np.testing.assert_array_equal(w.t_start, [0.0, 0.005, 0.010])
    np.testing.assert_array_equal(w.t_end, [0.005, 0.010, 0.015])


def test_only_windows_inside_the_event_span():
    t = np.array([0.012, 0.013, 0.021])
    stamps = np.arange(0, 0.031, 0.005)  # 0, 5, ..., 30 ms
    w = windows_between_stamps(t, stamps)
    # first stamp >= 0.012 is 0.015; last end <= 0.021 is 0.020
    np.testing.assert_allclose(w.t_start, [0.015])
    np.testing.assert_allclose(w.t_end, [0.020])
    assert w.num_events.tolist() == [0]  # empty windows are kept


def test_gap_dropping_is_an_option():
    t = np.linspace(0, 0.1, 101)
    stamps = np.array([0.0, 0.005, 0.010, 0.050, 0.055])
    assert len(windows_between_stamps(t, stamps)) == 4
    w = windows_between_stamps(t, stamps, max_gap_s=0.02)
    assert w.label_index.tolist() == [1, 2, 4]


def test_fixed_duration_and_count():
    t = np.array([1.0, 1.05, 1.1, 1.15, 1.25, 1.31])
    w = windows_fixed_duration(t, 0.1)
    np.testing.assert_allclose(w.t_end, [1.1, 1.2, 1.3])
    assert w.start.tolist() == [1, 3, 4] and w.stop.tolist() == [3, 4, 5]
    c = windows_fixed_count(t, 4)
    assert c.start.tolist() == [0] and c.stop.tolist() == [4] and c.t_end.tolist() == [1.15]
    with pytest.raises(ValueError):
        windows_fixed_duration(t, 0.0)


def test_select_fraction_keeps_the_last_events():
    w = Windows(np.array([0, 10, 20]), np.array([10, 20, 20]), np.zeros(3), np.ones(3), np.arange(3))
    f = select_fraction(w, 0.3)
    assert f.start.tolist() == [7, 17, 20] and f.stop.tolist() == [10, 20, 20]
    assert select_fraction(w, 1.0) is w
    assert select_fraction(w, 0.0).num_events.tolist() == [0, 0, 0]
    with pytest.raises(ValueError):
        select_fraction(w, 1.5)


def test_labels_from_stamps_or_interpolated():
    poses = PoseArray(np.array([0.0, 1.0]), np.array([[0.0, 0, 0], [2.0, 0, 0]]),
                      np.array([[0, 0, 0, 1.0], [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)]]))
    w = windows_fixed_duration(np.array([0.0, 0.5, 1.0]), 0.5)
    labels = window_labels(w, poses)
    np.testing.assert_allclose(labels.position[:, 0], [1.0, 2.0])
    # half of a 90 degree turn about z
    np.testing.assert_allclose(labels.quaternion[0], [0, 0, np.sin(np.pi / 8), np.cos(np.pi / 8)], atol=1e-12)


def test_fixed_duration_in_pieces_is_the_whole_bit_for_bit():
    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(1000.0, 1000.5, 4000))  # large times: the edges carry float noise
    d = 0.0037
    whole = windows_fixed_duration(t, d)
    assert len(whole) == num_fixed_duration_windows(t[0], t[-1], d) == int((t[-1] - t[0]) // d)
    cuts = [0, 1, 17, 60, len(whole)]
    for a, b in zip(cuts[:-1], cuts[1:]):
        # any run of events that holds windows a .. b - 1, indexed from that run's own start
        lo = int(whole.start[a])
        piece = fixed_duration_range(t[lo:], float(t[0]), d, a, b)
        np.testing.assert_array_equal(piece.t_end, whole.t_end[a:b])  # not approx: the same floats
        np.testing.assert_array_equal(piece.t_start, whole.t_start[a:b])
        np.testing.assert_array_equal(piece.start + lo, whole.start[a:b])
        np.testing.assert_array_equal(piece.stop + lo, whole.stop[a:b])
    assert len(fixed_duration_range(t, float(t[0]), d, 5, 5)) == len(fixed_duration_range(t, float(t[0]), d, 5, 2)) == 0


def test_a_window_whose_end_is_the_last_event_exists_despite_float_noise():
    # 0.3 / 0.1 is 2.9999999999999996: the window (0.2, 0.3] still ends at the last event
    assert num_fixed_duration_windows(0.0, 0.3, 0.1) == 3
    assert num_fixed_duration_windows(0.0, 0.3 - 1e-6, 0.1) == 2
    assert len(windows_fixed_duration(np.array([0.0, 0.3]), 0.1)) == 3


def test_sequence_windows_are_the_papers_and_need_ground_truth():
    seq = make_sequence(num_poses=11)
    w = sequence_windows(seq)
    reference = windows_between_stamps(seq.events.t, seq.poses.t)
    assert len(w) == 10 and w.label_index.tolist() == list(range(1, 11))
    np.testing.assert_array_equal(w.start, reference.start)
    np.testing.assert_array_equal(w.stop, reference.stop)
    from dataclasses import replace

    with pytest.raises(ValueError, match="tiny: no ground truth to cut windows"):
        sequence_windows(replace(seq, poses=None))


def test_groundtruth_gaps_and_the_longest_interval():
    t = np.concatenate([np.arange(0.0, 1.0, 0.005), np.arange(1.5, 2.0, 0.005)])
    gaps = groundtruth_gaps(t)
    assert len(gaps) == 1 and isinstance(gaps[0], Gap)
    assert gaps[0].start_s == pytest.approx(0.995) and gaps[0].end_s == pytest.approx(1.5)
    assert gaps[0].duration_s == pytest.approx(0.505) and max_gap_s(t) == pytest.approx(0.505)
    poses = PoseArray(t, np.zeros((len(t), 3)), np.tile([0.0, 0.0, 0.0, 1.0], (len(t), 1)))
    assert groundtruth_gaps(poses) == gaps and max_gap_s(poses) == max_gap_s(t)
    assert groundtruth_gaps(np.arange(0, 1, 0.005)) == [] and groundtruth_gaps(np.array([1.0])) == []
    assert max_gap_s(np.array([1.0])) == 0.0
    # a window across the gap is what sequence_windows(max_gap_s=...) drops
    w = windows_between_stamps(np.linspace(0.0, 1.995, 1000), t, max_gap_s=0.01)
    assert len(w) == len(t) - 2 and 0.995 not in w.t_start.tolist()
