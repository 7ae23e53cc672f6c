"""The speed-shift check's pieces (a time-scaled trajectory, the test windows, the rows), and the
accuracy records' hashes, which the new data settings leave alone at their defaults."""

import numpy as np
from conftest import make_sequence

from benchmarks import bench_accuracy as acc
from benchmarks.bench_speed import (
    PlayedTrajectory,
    shifted_windows,
    speed_rows,
    variant_overrides,
)
from eventpose.config import load_config


class Line:
    """A trajectory whose pose matrix is (identity, [t, 0, 0])."""

    duration_s = 4.0

    def pose_matrix(self, t):
        return np.eye(3), np.array([t, 0.0, 0.0])


def test_a_played_trajectory_is_the_path_at_speed_times_the_time():
    fast = PlayedTrajectory(Line(), 2.0)
    assert fast.duration_s == 2.0
    np.testing.assert_array_equal(fast.pose_matrix(0.75)[1], [1.5, 0.0, 0.0])


def test_the_test_windows_end_at_the_test_stamps():
    seq = make_sequence()
    test = np.array([3, 10, 20])
    count = shifted_windows(seq, test, window_s=0.005, window_events=30)
    assert count.num_events.tolist() == [30, 30, 30] and count.label_index.tolist() == [3, 10, 20]
    np.testing.assert_array_equal(count.t_end, seq.poses.t[test])
    time = shifted_windows(seq, test, window_s=0.005, window_events=None)
    np.testing.assert_allclose(time.t_end - time.t_start, 0.005)


def test_the_variants_and_rows():
    assert "data.window_events=250" in variant_overrides(['data.window="count"'], 250, 3)
    assert not any("window_events" in o for o in variant_overrides([], 250, 3))
    figures = {"v": {0: {1.0: {"position_m": 1.0, "orientation_deg": 2.0}, 2.0: {"position_m": 1.6, "orientation_deg": 2.0}},
                     1: {1.0: {"position_m": 1.0, "orientation_deg": 2.0}, 2.0: {"position_m": 1.2, "orientation_deg": 3.0}}}}
    rows = {r.name: r for r in speed_rows(figures)}
    position = rows["speed shift, v: median position error at 2x"]
    assert position.ratio == np.median([1.6, 1.2]) and "missed" in position.note  # 1.4 > 1.3
    assert position.value == np.median([1.6, 1.2]) and position.baseline == 1.0
    orientation = rows["speed shift, v: median orientation error at 2x"]
    assert orientation.ratio == 1.25 and "met" in orientation.note


def test_the_new_data_settings_at_their_defaults_keep_the_recipe_versions():
    plain = load_config("random")
    assert "window" not in acc.hashed_config(plain)["data"] and "speed_min" not in acc.hashed_config(plain)["data"]
    count = load_config("random", ['data.window="count"', "data.window_events=100"])
    faster = load_config("random", ["data.speed_max=3.0"])
    assert len({acc.recipe_hash(plain), acc.recipe_hash(count), acc.recipe_hash(faster)}) == 3
