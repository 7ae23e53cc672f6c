"""Metrics against hand-computed values."""

import numpy as np
import pytest

from eventpose.evaluation.metrics import (
    orientation_error_deg,
    pose_errors,
    position_error_m,
    ratio,
    summarize_errors,
)

IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])
S = np.sqrt(0.5)


def test_position_error_is_euclidean():
    pred = np.array([[3.0, 4.0, 0.0], [1.0, 1.0, 1.0]])
    gt = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 3.0]])
    np.testing.assert_allclose(position_error_m(pred, gt), [5.0, 2.0])


def test_orientation_error_golden_values():
    pred = np.array(
        [
            [0.0, 0.0, S, S],  # 90 degrees about z
            [0.0, 0.0, 0.0, -1.0],  # -q: the same rotation
            [1.0, 0.0, 0.0, 0.0],  # 180 degrees about x
            [0.0, 0.0, 3.0, 3.0],  # unnormalised 90 degrees
            [0.0, np.sin(np.pi / 12), 0.0, -np.cos(np.pi / 12)],  # 30 degrees about y, negated
        ]
    )
    gt = np.tile(IDENTITY, (len(pred), 1))
    np.testing.assert_allclose(orientation_error_deg(pred, gt), [90.0, 0.0, 180.0, 90.0, 30.0], atol=1e-6)


def test_orientation_error_is_symmetric_and_relative():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(5, 4))
    b = rng.normal(size=(5, 4))
    np.testing.assert_allclose(orientation_error_deg(a, b), orientation_error_deg(b, a))
    np.testing.assert_allclose(orientation_error_deg(a, a * -2.0), 0.0, atol=1e-5)


def test_pose_errors_splits_the_columns():
    pred = np.array([[0.0, 3.0, 4.0, 0.0, 0.0, 2.0, 2.0]])
    gt = np.array([[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]])
    pos, ori = pose_errors(pred, gt)
    np.testing.assert_allclose(pos, [5.0])
    np.testing.assert_allclose(ori, [90.0], atol=1e-6)


def test_summarize_errors_keys_and_values():
    summary = summarize_errors(np.array([1.0, 2.0, 6.0]), np.array([10.0, 0.0, 5.0]))
    assert summary == {
        "median_position_m": 2.0,
        "median_orientation_deg": 5.0,
        "mean_position_m": 3.0,
        "mean_orientation_deg": 5.0,
    }
    assert all(type(v) is float for v in summary.values())


@pytest.mark.parametrize(
    "call",
    [
        lambda: position_error_m(np.zeros((2, 3)), np.zeros((3, 3))),
        lambda: position_error_m(np.zeros((2, 4)), np.zeros((2, 4))),
        lambda: orientation_error_deg(np.zeros((2, 3)), np.zeros((2, 3))),
        lambda: pose_errors(np.zeros((2, 6)), np.zeros((2, 6))),
        lambda: summarize_errors(np.array([]), np.array([])),
        lambda: summarize_errors(np.ones(2), np.ones(3)),
    ],
)
def test_bad_shapes_raise(call):
    with pytest.raises(ValueError):
        call()


@pytest.mark.parametrize(
    "numerator, denominator, expected",
    [
        (1.0, 4.0, 0.25),
        (0.0, 2.0, 0.0),
        (np.float64(3.0), np.float64(2.0), 1.5),
        (1.0, 0.0, None),  # nothing to compare with: no error, no motion, no gap
        (0.0, 0.0, None),
        (1.0, -2.0, None),  # a negative gap is no gap
        (float("nan"), 2.0, None),
        (1.0, float("nan"), None),
        (float("inf"), 2.0, None),
        (1.0, float("inf"), None),
    ],
)
def test_ratio_edge_cases(numerator, denominator, expected):
    got = ratio(numerator, denominator)
    assert got == expected and (got is None or type(got) is float)
