import numpy as np
import pytest

from eventpose.types import PoseArray
from eventpose.windows import (
    Windows,
    select_fraction,
    window_labels,
    windows_between_stamps,
    windows_fixed_count,
    windows_fixed_duration,
)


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
