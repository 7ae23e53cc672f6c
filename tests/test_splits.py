import numpy as np
import pytest

from eventpose.splits import Split, make_split, novel_split, random_split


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
