import numpy as np
import pytest

from eventpose.data.splits import Split, make_split, novel_split, random_split


def test_random_split_is_seeded_disjoint_and_complete():
    a_train, a_test = random_split(100, seed=5)
    b_train, b_test = random_split(100, seed=5)
    np.testing.assert_array_equal(a_train, b_train)
    assert len(a_train) == 70 and len(a_test) == 30
    assert np.intersect1d(a_train, a_test).size == 0
    assert np.union1d(a_train, a_test).tolist() == list(range(100))
    assert not np.array_equal(random_split(100, seed=6)[0], a_train)


def test_novel_split_is_in_time_order():
    train, test = novel_split(10)
    assert train.tolist() == list(range(7)) and test.tolist() == [7, 8, 9]


def test_validation_comes_from_the_training_part_only():
    for kind in ("random", "novel"):
        s = make_split(200, kind, seed=1)
        assert len(s.test) == 60 and len(s.val) == 14 and len(s.train) == 126
        assert np.intersect1d(s.val, s.test).size == 0 and np.intersect1d(s.val, s.train).size == 0
    novel = make_split(200, "novel")
    assert novel.val.max() < novel.test.min() and novel.train.max() < novel.val.min()
    s2 = Split.from_dict(make_split(50, "random", seed=2).to_dict())
    np.testing.assert_array_equal(s2.test, make_split(50, "random", seed=2).test)
    with pytest.raises(ValueError):
        make_split(10, "sideways")


def test_thin_training_golden_and_errors():
    from eventpose.data.splits import thin_training
    from eventpose.errors import InputError

    train = np.array([3, 4, 7, 9, 10, 12, 15], dtype=np.int64)
    assert thin_training(train).tolist() == train.tolist()
    assert thin_training(train, stride=3).tolist() == [3, 9, 15]
    # 7 positions, 3 kept evenly spaced: positions 0, 3, 6
    assert thin_training(train, max_images=3).tolist() == [3, 9, 15]
    assert thin_training(train, max_images=2).tolist() == [3, 15]
    assert thin_training(train, stride=2, max_images=10).tolist() == [3, 7, 10, 15]
    assert thin_training(train, stride=2, max_images=3).tolist() == [3, 10, 15]
    for bad in ({"stride": 0}, {"stride": 1.5}, {"stride": True}, {"max_images": 0}, {"max_images": "5"}):
        with pytest.raises(InputError):
            thin_training(train, **bad)


def test_make_split_thins_the_training_part_only_and_records_it():
    full = make_split(200, "random", seed=3)
    thin = make_split(200, "random", seed=3, train_stride=4, max_train_images=20)
    np.testing.assert_array_equal(thin.val, full.val)
    np.testing.assert_array_equal(thin.test, full.test)
    assert len(thin.train) == 20 and np.isin(thin.train, full.train[::4]).all()
    d = thin.to_dict()
    assert (d["num_windows"], d["seed"], d["train_stride"], d["max_train_images"]) == (200, 3, 4, 20)
    back = Split.from_dict(d)
    np.testing.assert_array_equal(back.train, thin.train)
    assert (back.num_windows, back.train_stride, back.max_train_images) == (200, 4, 20)
    # a split written before the thinning keys existed reads as unthinned
    old = Split.from_dict({"kind": "novel", "train": [0, 1], "val": [2], "test": [3]})
    assert (old.num_windows, old.seed, old.train_stride, old.max_train_images) == (None, None, 1, None)


def _line_poses(x: np.ndarray) -> np.ndarray:
    poses = np.zeros((len(x), 7))
    poses[:, 0] = x
    poses[:, 6] = 1.0
    return poses


def test_matched_validation_avoids_the_revisited_part():
    """A training part whose last half revisits its own poses (a back-and-forth) and whose first
    half moves on; the test part moves on. The standard validation (the last part) is revisited:
    its oracle is near 0 while the test part's is not; the matched one is chosen from the part that
    moves on, and its solvability is the test part's."""
    from eventpose.data.splits import solvability

    t = np.arange(400, dtype=np.float64)
    x = np.where(t < 140, t, 140 + (t - 140) % 20)        # 0-139 moves on, 140-279 swings over 140-159
    x = np.where(t >= 280, 1000 + 3 * (t - 280), x)       # test: new ground, far from the mean
    poses = _line_poses(x)
    standard = make_split(400, "novel", poses=poses)
    matched = make_split(400, "novel", validation="matched", poses=poses)
    assert matched.validation == "matched" and standard.validation == "standard"
    test_ratio = solvability(poses[standard.train], poses[standard.test])[0]
    standard_ratio = solvability(poses[standard.train], poses[standard.val])[0]
    matched_ratio = solvability(poses[matched.train], poses[matched.val])[0]
    assert standard_ratio < 0.05 < test_ratio
    assert matched.val.max() < 140
    assert abs(np.log(matched_ratio / test_ratio)) < abs(np.log(max(standard_ratio, 0.01) / test_ratio))
    # the gaps: half the block on each side belongs to no part, and nothing is in two parts
    parts = [set(matched.train), set(matched.val), set(matched.test)]
    assert all(not (a & b) for i, a in enumerate(parts) for b in parts[i + 1:])
    assert len(set().union(*parts)) == 400 - 2 * 14
    assert Split.from_dict(matched.to_dict()).validation == "matched"


def test_matched_validation_needs_the_poses_and_leaves_a_random_split_alone():
    with pytest.raises(ValueError, match="label poses"):
        make_split(100, "novel", validation="matched")
    poses = _line_poses(np.arange(100.0))
    random = make_split(100, "random", seed=4, validation="matched", poses=poses)
    np.testing.assert_array_equal(random.val, make_split(100, "random", seed=4).val)
    assert random.validation == "standard"


def test_speed_matched_validation_moves_as_fast_as_the_test_part():
    """A recording that speeds up along a line: the training part's first 140 stamps move at
    1 m/s, the rest and the test part at 3 m/s. The solvability-matched block straddles the
    change (a median of 2 m/s: slower than the test part); the speed-matched one moves at the test
    part's 3 m/s, under the gap and part rules of the matched one."""
    from eventpose.data.splits import motion_speeds

    times = np.arange(400) * 0.05                    # a stamp every 50 ms: SPEED_SPAN_S apart
    speed = np.where(np.arange(400) < 140, 1.0, 3.0)
    x = np.concatenate([[0.0], np.cumsum(speed[:-1] * 0.05)])
    poses = _line_poses(x)
    speeds = motion_speeds(poses, times)
    np.testing.assert_allclose(speeds[:139, 0], 1.0)
    np.testing.assert_allclose(speeds[141:, 0], 3.0)
    np.testing.assert_allclose(speeds[:, 1], 0.0)
    fast = make_split(400, "novel", validation="matched-speed", poses=poses, times=times)
    assert fast.validation == "matched-speed"
    assert np.median(speeds[fast.val, 0]) == pytest.approx(np.median(speeds[fast.test, 0]))
    solvable = make_split(400, "novel", validation="matched", poses=poses, times=times)
    np.testing.assert_array_equal(solvable.val, make_split(400, "novel", validation="matched", poses=poses).val)
    assert np.median(speeds[solvable.val, 0]) < 0.7 * np.median(speeds[solvable.test, 0])
    parts = [set(fast.train), set(fast.val), set(fast.test)]
    assert all(not (a & b) for i, a in enumerate(parts) for b in parts[i + 1:])
    assert Split.from_dict(fast.to_dict()).validation == "matched-speed"
    with pytest.raises(ValueError, match="label times"):
        make_split(400, "novel", validation="matched-speed", poses=poses)


def test_motion_speeds_of_a_turn_and_of_too_few_poses():
    from eventpose.data.splits import motion_speeds
    from eventpose.geometry import axis_angle_to_quaternion

    times = np.arange(6) * 0.02
    poses = np.zeros((6, 7))
    poses[:, 3:] = axis_angle_to_quaternion(np.outer(np.radians(90.0) * times, [0.0, 0.0, 1.0]))  # 90 deg/s about z
    np.testing.assert_allclose(motion_speeds(poses, times)[:, 1], 90.0, rtol=1e-6)
    np.testing.assert_allclose(motion_speeds(poses, times)[:, 0], 0.0)
    assert motion_speeds(poses[:1], times[:1]).tolist() == [[0.0, 0.0]]
