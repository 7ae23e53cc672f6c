"""Sanity baselines: mean pose and nearest training image."""

from __future__ import annotations

import numpy as np
import pytest

from eventpose.evaluation.baselines import (
    downsample_images,
    mean_pose,
    mean_quaternion,
    nearest_neighbour_poses,
    nearest_neighbours,
    predict_mean_pose,
)
from eventpose.geometry import quaternion_angle_deg


def _about_z(angle_rad):
    return np.array([0.0, 0.0, np.sin(angle_rad / 2), np.cos(angle_rad / 2)])


def test_mean_quaternion_golden_and_sign_invariant():
    # +-30 degrees about z average to the identity, whatever the samples' signs
    q = np.stack([_about_z(np.radians(30)), -_about_z(np.radians(-30))])
    np.testing.assert_allclose(mean_quaternion(q), [0, 0, 0, 1], atol=1e-12)
    # 0 and 60 degrees average to 30 degrees (hand-computed: the bisector)
    q = np.stack([_about_z(0.0), -_about_z(np.radians(60))])
    np.testing.assert_allclose(mean_quaternion(q), _about_z(np.radians(30)), atol=1e-12)


def test_mean_quaternion_is_unit_and_canonical():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(50, 4)) * 3
    m = mean_quaternion(q)
    assert np.isclose(np.linalg.norm(m), 1.0) and m[3] >= 0


def test_mean_pose_and_predict():
    poses = np.array([[0.0, 1, 2, *_about_z(0.2)], [2.0, 3, 4, *(-_about_z(0.4))]])
    m = mean_pose(poses)
    np.testing.assert_allclose(m[:3], [1, 2, 3])
    assert quaternion_angle_deg(m[3:], _about_z(0.3)) < 1e-6
    out = predict_mean_pose(poses, 3)
    assert out.shape == (3, 7) and np.all(out == m)


@pytest.mark.parametrize("bad", [np.zeros((0, 7)), np.zeros((3, 6)), np.zeros(7)])
def test_mean_pose_rejects_bad_shapes(bad):
    with pytest.raises(ValueError):
        mean_pose(bad)


def test_downsample_golden_and_crop():
    images = np.arange(2 * 5 * 4, dtype=np.float64).reshape(2, 5, 4)
    out = downsample_images(images, 2)
    assert out.shape == (2, 2, 2) and out.dtype == np.float32
    # first block of the first image: rows 0-1, columns 0-1 -> (0 + 1 + 4 + 5) / 4
    assert out[0, 0, 0] == 2.5
    np.testing.assert_array_equal(downsample_images(images, 1), images.astype(np.float32))
    with pytest.raises(ValueError):
        downsample_images(images, 0)
    with pytest.raises(ValueError):
        downsample_images(images, 6)


def test_nearest_neighbours_l1_hamming_and_ties():
    train = np.array([[0, 0, 0], [1, 1, 1], [2, 2, 2], [1, 1, 1]], dtype=np.uint8)
    queries = np.array([[1, 1, 2], [2, 2, 1], [0, 0, 1]], dtype=np.uint8)
    # l1: [1,1,2] is 1 from rows 1 and 3 (tie -> 1); [2,2,1] is 1 from row 2; [0,0,1] 1 from row 0
    assert nearest_neighbours(train, queries).tolist() == [1, 2, 0]
    # hamming: [1,1,2] differs from rows 1/3 in one element, from row 2 in two
    assert nearest_neighbours(train, queries, metric="hamming").tolist() == [1, 2, 0]
    # chunking does not change the answer
    assert nearest_neighbours(train, queries, max_elements=1).tolist() == [1, 2, 0]


def test_l1_and_hamming_can_disagree():
    # A differs in 2 elements by 2 each (L1 4, Hamming 2); B in 3 elements by 1 (L1 3, Hamming 3)
    train = np.array([[2, 2, 0, 0], [1, 1, 1, 0]], dtype=np.uint8)
    query = np.zeros((1, 4), dtype=np.uint8)
    assert nearest_neighbours(train, query, metric="l1").tolist() == [1]
    assert nearest_neighbours(train, query, metric="hamming").tolist() == [0]


def test_nearest_neighbour_poses_returns_the_training_pose():
    rng = np.random.default_rng(1)
    images = rng.integers(0, 3, size=(20, 8, 12)).astype(np.float32) / 2
    poses = np.concatenate([rng.normal(size=(20, 3)), np.tile([0, 0, 0, 1.0], (20, 1))], axis=1)
    query = images[[4, 11]] + 0.01
    out, index = nearest_neighbour_poses(images, poses, query, factor=2)
    assert index.tolist() == [4, 11]
    np.testing.assert_array_equal(out, poses[[4, 11]])
    out[0, 0] = 99.0  # a copy, not a view of the training poses
    assert poses[4, 0] != 99.0


def test_nearest_neighbour_poses_errors():
    images = np.zeros((3, 4, 4))
    poses = np.tile([0, 0, 0, 0, 0, 0, 1.0], (3, 1))
    with pytest.raises(ValueError):
        nearest_neighbour_poses(images, poses[:2], images)
    with pytest.raises(ValueError):
        nearest_neighbour_poses(images, poses, images, factor=2, metric="hamming")
    with pytest.raises(ValueError):
        nearest_neighbours(images, images, metric="l2")
    with pytest.raises(ValueError):
        nearest_neighbours(images, np.zeros((1, 3, 3)))


def test_downsample_in_chunks_equals_one_pass():
    rng = np.random.default_rng(2)
    codes = rng.integers(0, 3, size=(700, 40, 60)).astype(np.uint8)  # 700 x 2400 px: several chunks
    blocks = codes.astype(np.float32).reshape(700, 10, 4, 15, 4).mean(axis=(2, 4), dtype=np.float32)
    np.testing.assert_array_equal(downsample_images(codes, 4), blocks)


def test_oracle_nearest_poses_golden():
    from eventpose.evaluation.baselines import oracle_nearest_poses

    deg = np.radians
    train = np.array([[0.0, 0, 0, *_about_z(0.0)],             # 0: the origin, identity
                      [1.0, 0, 0, *_about_z(0.0)],             # 1: 1 m along x, identity
                      [0.3, 0, 0, *_about_z(deg(90))]])        # 2: 0.3 m along x, 90 deg about z
    test = np.array([
        [0.2, 0, 0, *_about_z(deg(30))],     # 0: 0.2 + 0.524 = 0.724; 1: 0.8 + 0.524; 2: 0.1 + 1.047 -> 0
        [0.9, 0, 0, *(-_about_z(0.0))],      # q = -identity is the identity: 1 at 0.1 + 0 -> 1
        [0.05, 0, 0, *(-_about_z(deg(85)))], # nearest in position is 0 (0.05 + 1.484), but 2: 0.25 + 0.087 -> 2
        [0.5, 0, 0, *_about_z(0.0)],         # 0 and 1 both at 0.5 + 0: a tie goes to the lowest index -> 0
    ])
    poses, index = oracle_nearest_poses(train, test)
    assert index.tolist() == [0, 1, 2, 0]
    np.testing.assert_array_equal(poses, train[[0, 1, 2, 0]])
    # chunking (one query at a time) gives the same answer
    assert oracle_nearest_poses(train, test, max_elements=1)[1].tolist() == [0, 1, 2, 0]
    poses[0, 0] = 99.0  # a copy
    assert train[0, 0] == 0.0
    with pytest.raises(ValueError):
        oracle_nearest_poses(train, test[:, :6])
    with pytest.raises(ValueError):
        oracle_nearest_poses(train[:0], test)


@pytest.mark.slow
def test_nearest_neighbours_blocks_agree_with_brute_force_including_ties():
    rng = np.random.default_rng(3)
    # few levels and few elements: many exact ties, which must go to the lowest index
    train = rng.integers(0, 3, size=(300, 2, 3)).astype(np.uint8)
    queries = rng.integers(0, 3, size=(70, 2, 3)).astype(np.uint8)
    a, b = train.reshape(300, -1).astype(np.int64), queries.reshape(70, -1).astype(np.int64)
    l1 = np.abs(b[:, None] - a[None]).sum(axis=2)
    hamming = (b[:, None] != a[None]).sum(axis=2)
    for max_elements in (1, 7, 100, 1 << 24):  # blocks of 1, 1, 4 and 300 rows
        assert nearest_neighbours(train, queries, max_elements=max_elements).tolist() == np.argmin(l1, axis=1).tolist()
        assert nearest_neighbours(train, queries, metric="hamming", max_elements=max_elements).tolist() == \
            np.argmin(hamming, axis=1).tolist()
