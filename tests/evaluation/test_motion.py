"""Motion statistics on hand-made trajectories with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from eventpose.evaluation.motion import (
    STATISTICS,
    count_swings,
    lagged_speeds,
    motion_statistics,
    novel_split_solvability,
)
from eventpose.geometry import axis_angle_to_quaternion, canonicalize_quaternion
from eventpose.types import PoseArray

RATE_HZ = 200.0


def _poses(t, position, rotvec) -> PoseArray:
    return PoseArray(np.asarray(t, dtype=np.float64), np.asarray(position, dtype=np.float64),
                     canonicalize_quaternion(axis_angle_to_quaternion(np.asarray(rotvec, dtype=np.float64))))


def test_count_swings_hand_counted():
    assert count_swings(np.array([1.0, -1.0, 0.1, -0.1, 1.0, -1.0])) == 3
    assert count_swings(np.linspace(-1.0, 1.0, 50)) == 1
    assert count_swings(np.zeros(10)) == 0
    assert count_swings(np.empty(0)) == 0


def test_constant_speeds_and_spread():
    t = np.arange(0.0, 10.0, 1.0 / RATE_HZ)
    position = np.stack([0.5 * t, 0 * t, 0 * t], axis=1)          # 0.5 m/s along x
    angle = np.radians(30.0) * t                                      # 30 deg/s about z
    rotvec = np.stack([0 * t, 0 * t, angle], axis=1)
    stats = motion_statistics(_poses(t, position, rotvec))
    assert stats["linear_speed_m_s"]["median"] == pytest.approx(0.5, rel=1e-9)
    assert stats["linear_speed_m_s"]["max"] == pytest.approx(0.5, rel=1e-9)
    assert stats["angular_speed_deg_s"]["median"] == pytest.approx(30.0, rel=1e-6)
    assert stats["speed_ratio_rotation"] == pytest.approx(1.0, rel=1e-6)
    # x uniform over [0, 5]: std 5 / sqrt(12)
    assert stats["position_std_m"][0] == pytest.approx(5.0 / math.sqrt(12), rel=1e-3)
    assert stats["position_std_m"][1] == 0.0
    assert set(stats) == set(STATISTICS)


def test_angle_to_mean_and_sign_invariance():
    # half the time +10 deg about z, half -10 deg: the mean rotation is the identity
    t = np.arange(0.0, 4.0, 1.0 / RATE_HZ)
    sign = np.where((t * 2).astype(int) % 2 == 0, 1.0, -1.0)
    rotvec = np.stack([0 * t, 0 * t, np.radians(10.0) * sign], axis=1)
    poses = _poses(t, np.zeros((len(t), 3)), rotvec)
    stats = motion_statistics(poses)
    assert stats["angle_to_mean_deg"]["median"] == pytest.approx(10.0, abs=1e-6)
    assert stats["angle_to_mean_deg"]["max"] == pytest.approx(10.0, abs=1e-6)
    # q and -q are one rotation: flipping the sign of every other sample changes nothing
    flipped = PoseArray(poses.t, poses.position, poses.quaternion * np.where(np.arange(len(t)) % 2, -1.0, 1.0)[:, None])
    _, a, _ = lagged_speeds(poses)
    _, b, _ = lagged_speeds(flipped)
    np.testing.assert_allclose(a, b, atol=1e-9)


def test_swings_of_a_known_sinusoid_and_speed_ramp():
    t = np.arange(0.0, 20.0, 1.0 / RATE_HZ)
    x = 0.1 * np.sin(2 * np.pi * 0.5 * t)            # 0.5 Hz: one sign change a second
    yaw = np.radians(20.0) * np.sin(2 * np.pi * 2.0 * t)   # 2 Hz: four a second
    stats = motion_statistics(_poses(t, np.stack([x, 0 * t, 0 * t], axis=1), np.stack([0 * t, 0 * t, yaw], axis=1)))
    assert stats["swings_per_s_position"] == pytest.approx(1.0, rel=0.1)  # 13 in 14 s
    assert stats["swings_per_s_rotation"] == pytest.approx(4.0, rel=0.1)
    # twice as fast in the last 30 %: the speed ratio is 2
    t2 = np.arange(0.0, 10.0, 1.0 / RATE_HZ)
    speed = np.where(t2 <= 7.0, 0.1, 0.2)
    position = np.stack([np.cumsum(speed) / RATE_HZ, 0 * t2, 0 * t2], axis=1)
    ramp = motion_statistics(_poses(t2, position, np.zeros((len(t2), 3))))
    assert ramp["speed_ratio_position"] == pytest.approx(2.0, rel=0.02)


def test_novel_split_solvability_revisit_and_extrapolation():
    t = np.arange(0.0, 10.0, 1.0 / RATE_HZ)
    x = 0.2 * np.sin(2 * np.pi * 0.7 * t)
    rotvec = np.zeros((len(t), 3))
    # a periodic path: the last 30 % lies on the first 70 %'s
    revisit = novel_split_solvability(_poses(t, np.stack([x, 0 * t, 0 * t], axis=1), rotvec))
    assert revisit["revisit_share"] == 1.0
    assert revisit["oracle_to_mean_position"] < 0.05
    # the last 30 % leaves for 1 m further along x: nothing is revisited, the oracle is no
    # better than the mean pose by much
    away = np.where(t > 7.0, x + 1.0, x)
    leave = novel_split_solvability(_poses(t, np.stack([away, 0 * t, 0 * t], axis=1), rotvec))
    assert leave["revisit_share"] < 0.01  # the few poses at the boundary
    assert leave["oracle_to_mean_position"] > 0.6


def test_too_few_poses_give_none():
    stats = motion_statistics(_poses([0.0], np.zeros((1, 3)), np.zeros((1, 3))))
    assert stats["angular_speed_deg_s"]["median"] is None and stats["revisit_share"] is None
    assert stats["position_std_m"] == [None] * 3
