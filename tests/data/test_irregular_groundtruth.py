"""Ground truth as a motion capture records it (eventpose.simulate.mocap): a dropped pose, a clock
offset. The windows, the splits and the motion statistics take the irregular stamps as they come."""

from __future__ import annotations

import numpy as np
from conftest import make_sequence

from eventpose.data.splits import make_split
from eventpose.data.windows import sequence_windows, window_labels
from eventpose.evaluation.motion import lagged_speeds, motion_statistics
from eventpose.types import PoseArray, Sequence


def _with_poses(seq: Sequence, poses: PoseArray) -> Sequence:
    return Sequence(seq.name, seq.events, poses, seq.calibration, seq.width, seq.height)


def test_a_dropped_pose_makes_one_window_of_two():
    seq = make_sequence(num_poses=41, events_per_window=30, seed=1)
    full = sequence_windows(seq)
    keep = np.ones(41, dtype=bool)
    keep[17] = False  # the pose at 85 ms is missing
    dropped = sequence_windows(_with_poses(seq, seq.poses.take(keep)))
    assert len(dropped) == len(full) - 1
    duration = dropped.t_end - dropped.t_start
    long = np.flatnonzero(duration > 0.0075)
    assert full.label_index[16] == 17 and long.tolist() == [16]  # full windows 16 and 17 (labels 17, 18) are one now
    # it holds both windows' events and is labelled with the pose after the gap
    assert (dropped.start[16], dropped.stop[16]) == (full.start[16], full.stop[17])
    np.testing.assert_array_equal(window_labels(dropped, seq.poses.take(keep)).as_array()[16], seq.poses.as_array()[18])
    assert dropped.num_events.sum() == full.num_events.sum()
    # max_gap_s drops it, when asked
    assert len(sequence_windows(_with_poses(seq, seq.poses.take(keep)), max_gap_s=0.0075)) == len(full) - 2
    # both splits cut the irregular windows like any others
    labels = window_labels(dropped, seq.poses.take(keep)).as_array()
    for kind, validation in (("random", "standard"), ("novel", "matched")):
        split = make_split(len(dropped), kind, validation=validation, poses=labels)
        parts = np.concatenate([split.train, split.val, split.test])
        assert len(np.unique(parts)) == len(parts) and parts.max() < len(dropped)


def test_an_offset_loses_at_most_the_window_past_the_events():
    seq = make_sequence(num_poses=41, events_per_window=30, seed=2)  # events in [0, 0.2] s
    full = sequence_windows(seq)
    late = PoseArray(seq.poses.t + 0.003, seq.poses.position, seq.poses.quaternion)
    windows = sequence_windows(_with_poses(seq, late))
    # the last stamp (0.203 s) is past the last event: that window is gone, the others shifted
    assert len(windows) == len(full) - 1
    np.testing.assert_allclose(windows.t_end, full.t_end[:-1] + 0.003)
    early = PoseArray(seq.poses.t - 0.003, seq.poses.position, seq.poses.quaternion)
    assert len(sequence_windows(_with_poses(seq, early))) == len(full) - 1  # the first starts before the events


def test_motion_statistics_measure_time_not_samples_across_a_drop():
    # constant speeds: 1 m/s along x, 90 deg/s about z, at 200 Hz with every 7th interior pose dropped
    t = np.arange(2001) / 200.0
    half = np.deg2rad(90.0) * t / 2
    poses = PoseArray(t, np.stack([t, np.zeros_like(t), np.zeros_like(t)], 1),
                      np.stack([np.zeros_like(t), np.zeros_like(t), np.sin(half), np.cos(half)], 1))
    keep = np.ones(len(t), dtype=bool)
    keep[1:-1:7] = False
    _, angular, linear = lagged_speeds(poses.take(keep))
    np.testing.assert_allclose(linear, 1.0, rtol=1e-9)
    np.testing.assert_allclose(angular, 90.0, rtol=1e-6)
    stats = motion_statistics(poses.take(keep))
    np.testing.assert_allclose(stats["linear_speed_m_s"]["median"], 1.0, rtol=1e-9)
    np.testing.assert_allclose(stats["angular_speed_deg_s"]["median"], 90.0, rtol=1e-6)
