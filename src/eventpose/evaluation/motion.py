"""Motion statistics of a camera trajectory: how far, how fast and how often it moves, and how
much of a novel split's test part revisits poses of its training part.

They let a user hold any recording (real, simulated, their own) against the Event Camera
Dataset's: a simulated suite is a fair proxy for the real recordings only where these agree, and
a novel split can test relocalization (rather than extrapolation) only where the test poses
revisit training poses. ``eventpose inspect`` prints them; :func:`motion_statistics` computes
them from a :class:`~eventpose.types.PoseArray` (numpy only).

Definitions (all times in s, positions in m, angles in degrees):

- ``position_std_m``: standard deviation of each world axis of the position, (3,).
- ``angle_to_mean_deg``: the angle between each orientation and the mean rotation of all of them
  (:func:`eventpose.geometry.mean_quaternion`): median, 95th percentile, max.
- ``angular_speed_deg_s`` / ``linear_speed_m_s``: rotation angle and distance between poses
  ``lag_s`` apart (50 ms: mocap jitter averages out), over that time: median, p95, max.
- ``speed_ratio_rotation`` / ``speed_ratio_position``: median speed of the last
  ``1 - train_fraction`` of the recording in time over that of the first ``train_fraction``.
- ``swings_per_s_rotation`` / ``swings_per_s_position``: over the first ``train_fraction`` in
  time, the sign changes per second of the first principal component of the rotation vectors
  (relative to the mean rotation) and of the positions, counted with a dead band of
  +-``dead_band`` standard deviations (hysteresis: a change counts when the signal crosses to the
  far side of the band). A hand swinging the camera back and forth once a second makes 2.
- ``revisit_share``: the share of the novel split's test poses (the last ``1 - train_fraction``)
  that have a training pose (the first ``train_fraction``) within ``revisit_position_m`` AND
  ``revisit_orientation_deg``.
- ``oracle_to_mean_position`` / ``oracle_to_mean_orientation``: on that split, the median error
  of the oracle nearest training pose (for each test pose, the training pose minimising
  position error in m + orientation error in rad: it reads the test labels) over the median error
  of the mean training pose. Near 0: the test part revisits training poses (relocalization can
  be learnt); near 1: it leaves them (the split asks for extrapolation).

>>> import numpy as np
>>> from eventpose.types import PoseArray
>>> t = np.arange(0, 10, 0.005)
>>> x = 0.1 * np.sin(2 * np.pi * 1.0 * t)          # 1 Hz swing along x: about 2 sign changes per s
>>> position = np.stack([x, 0 * t, 0 * t], axis=1)
>>> q = np.tile([0.0, 0.0, 0.0, 1.0], (len(t), 1))
>>> stats = motion_statistics(PoseArray(t, position, q))
>>> round(stats["swings_per_s_position"], 1), round(stats["position_std_m"][0], 4)
(1.9, 0.0707)
"""

from __future__ import annotations

import numpy as np

from eventpose.evaluation.baselines import mean_pose, oracle_nearest_poses
from eventpose.evaluation.metrics import ratio
from eventpose.geometry import (
    mean_quaternion,
    quaternion_angle_deg,
    quaternion_conjugate,
    quaternion_multiply,
    quaternion_to_axis_angle,
)
from eventpose.types import PoseArray

#: the statistics' keys, in the order `eventpose inspect` prints them
STATISTICS = ("position_std_m", "angle_to_mean_deg", "angular_speed_deg_s", "linear_speed_m_s",
              "speed_ratio_rotation", "speed_ratio_position", "swings_per_s_rotation", "swings_per_s_position",
              "revisit_share", "oracle_to_mean_position", "oracle_to_mean_orientation")


def spread(values: np.ndarray) -> dict[str, float]:
    """{"median", "p95", "max"} of ``values`` (N,) (None for no values)."""
    values = np.asarray(values, dtype=np.float64)
    if len(values) == 0:
        return {"median": None, "p95": None, "max": None}
    return {"median": float(np.median(values)), "p95": float(np.percentile(values, 95)), "max": float(values.max())}


def lagged_speeds(poses: PoseArray, lag_s: float = 0.05) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t_mid (K,), angular speed (K,) deg/s, linear speed (K,) m/s)`` between poses ``lag_s``
    apart (in samples: ``lag_s`` over the median stamp interval, at least 1), stamped at the
    midpoint of each pair."""
    if len(poses) < 2:
        empty = np.empty(0)
        return empty, empty, empty
    samples = lag_s / float(np.median(np.diff(poses.t)))  # infinite for stamps a subnormal step apart
    lag = max(1, int(round(min(samples, len(poses) - 1))))
    dt = poses.t[lag:] - poses.t[:-lag]
    dt = np.where(dt > 0, dt, np.nan)
    with np.errstate(over="ignore", invalid="ignore"):  # speeds past float64 are not finite: dropped
        angular = quaternion_angle_deg(poses.quaternion[lag:], poses.quaternion[:-lag]) / dt
        linear = np.linalg.norm(poses.position[lag:] - poses.position[:-lag], axis=1) / dt
    keep = np.isfinite(angular) & np.isfinite(linear)
    return 0.5 * (poses.t[lag:] + poses.t[:-lag])[keep], angular[keep], linear[keep]


def count_swings(signal: np.ndarray, dead_band: float = 0.5) -> int:
    """Sign changes of ``signal`` (N,) about its mean with hysteresis: the state flips when the
    signal passes beyond +-``dead_band`` standard deviations on the other side.

    >>> count_swings(np.array([1.0, -1.0, 0.1, -0.1, 1.0, -1.0]))  # the wiggle inside the band: no swing
    3
    """
    s = np.asarray(signal, dtype=np.float64)
    if len(s) == 0:
        return 0
    s = s - s.mean()
    band = dead_band * s.std()
    if band == 0:
        return 0
    state = np.where(s > band, 1, np.where(s < -band, -1, 0))
    state = state[state != 0]
    return int(np.count_nonzero(np.diff(state)))


def first_component(vectors: np.ndarray) -> np.ndarray:
    """(N,) projection of ``vectors`` (N, D) on their first principal component (centred)."""
    v = np.asarray(vectors, dtype=np.float64)
    v = v - v.mean(axis=0)
    if len(v) < 2 or not np.any(v):
        return np.zeros(len(v))
    _, _, vt = np.linalg.svd(v, full_matrices=False)
    return v @ vt[0]


def rotation_vectors(quaternion: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(N, 3) rad: rotation vectors of ``quaternion`` (N, 4) relative to ``reference`` (4,)."""
    relative = quaternion_multiply(quaternion_conjugate(reference)[None], quaternion)
    return quaternion_to_axis_angle(relative)


def novel_split_solvability(poses: PoseArray, *, train_fraction: float = 0.7, revisit_position_m: float = 0.05,
                            revisit_orientation_deg: float = 5.0) -> dict[str, float]:
    """``revisit_share``, ``oracle_to_mean_position``, ``oracle_to_mean_orientation`` of the novel
    split of ``poses`` (the first ``train_fraction`` of the poses in time train); see the module
    docstring. None when either part is empty."""

    num_train = int(round(train_fraction * len(poses)))
    if num_train == 0 or num_train == len(poses):
        return {"revisit_share": None, "oracle_to_mean_position": None, "oracle_to_mean_orientation": None}
    train, test = poses.take(slice(0, num_train)), poses.take(slice(num_train, None))
    _, index = oracle_nearest_poses(train.as_array(), test.as_array())
    nearest = train.take(index)
    d_pos = np.linalg.norm(nearest.position - test.position, axis=1)
    d_ori = quaternion_angle_deg(nearest.quaternion, test.quaternion)
    mean = mean_pose(train.as_array())
    m_pos = np.linalg.norm(test.position - mean[:3], axis=1)
    m_ori = quaternion_angle_deg(np.broadcast_to(mean[3:], test.quaternion.shape), test.quaternion)
    return {
        "revisit_share": float(np.mean((d_pos <= revisit_position_m) & (d_ori <= revisit_orientation_deg))),
        "oracle_to_mean_position": ratio(np.median(d_pos), np.median(m_pos)),
        "oracle_to_mean_orientation": ratio(np.median(d_ori), np.median(m_ori)),
    }


def motion_statistics(poses: PoseArray, *, lag_s: float = 0.05, train_fraction: float = 0.7,
                      dead_band: float = 0.5, revisit_position_m: float = 0.05,
                      revisit_orientation_deg: float = 5.0) -> dict:
    """The statistics of the module docstring for ``poses`` (M,) in time order: a dict keyed by
    :data:`STATISTICS`; spreads are {"median", "p95", "max"}, ``position_std_m`` a list of 3.
    A figure that cannot be computed (fewer than 2 poses, an empty part, no motion) is None, so
    the dict is plain JSON."""

    if len(poses) < 2:
        empty = spread(np.empty(0))
        return {"position_std_m": [None] * 3, "angle_to_mean_deg": empty, "angular_speed_deg_s": empty,
                "linear_speed_m_s": empty, "speed_ratio_rotation": None, "speed_ratio_position": None,
                "swings_per_s_rotation": None, "swings_per_s_position": None, "revisit_share": None,
                "oracle_to_mean_position": None, "oracle_to_mean_orientation": None}
    q_mean = mean_quaternion(poses.quaternion)
    angle = quaternion_angle_deg(poses.quaternion, np.broadcast_to(q_mean, poses.quaternion.shape))
    t_mid, angular, linear = lagged_speeds(poses, lag_s)
    t0, t1 = float(poses.t[0]), float(poses.t[-1])
    t_split = t0 + train_fraction * (t1 - t0)
    early, late = t_mid <= t_split, t_mid > t_split
    first = poses.take(poses.t <= t_split)
    duration = float(first.t[-1] - first.t[0]) if len(first) > 1 else 0.0

    def per_second(count: int) -> float:
        return count / duration if duration > 0 else None

    def late_over_early(speed: np.ndarray) -> float:
        if not early.any() or not late.any():
            return None
        return ratio(np.median(speed[late]), np.median(speed[early]))

    return {
        "position_std_m": [float(v) for v in poses.position.std(axis=0)],
        "angle_to_mean_deg": spread(angle),
        "angular_speed_deg_s": spread(angular),
        "linear_speed_m_s": spread(linear),
        "speed_ratio_rotation": late_over_early(angular),
        "speed_ratio_position": late_over_early(linear),
        "swings_per_s_rotation": per_second(count_swings(first_component(rotation_vectors(first.quaternion, q_mean)),
                                                         dead_band)),
        "swings_per_s_position": per_second(count_swings(first_component(first.position), dead_band)),
        **novel_split_solvability(poses, train_fraction=train_fraction, revisit_position_m=revisit_position_m,
                                  revisit_orientation_deg=revisit_orientation_deg),
    }


def format_statistics(stats: dict) -> list[tuple[str, str]]:
    """``(label, text)`` lines of :func:`motion_statistics` for a terminal."""
    def num(v, digits: int) -> str:
        return "-" if v is None else f"{v:.{digits}f}"

    def trio(d: dict, digits: int) -> str:
        return "/".join(num(d[k], digits) for k in ("median", "p95", "max"))

    share = stats["revisit_share"]

    return [
        ("position std x/y/z (m)", "/".join(f"{v:.3f}" for v in stats["position_std_m"])),
        ("angle to mean rotation med/p95/max (deg)", trio(stats["angle_to_mean_deg"], 1)),
        ("angular speed med/p95/max (deg/s)", trio(stats["angular_speed_deg_s"], 0)),
        ("linear speed med/p95/max (m/s)", trio(stats["linear_speed_m_s"], 2)),
        ("median speed, last 30 % / first 70 % (rotation, position)",
         f"{num(stats['speed_ratio_rotation'], 2)}, {num(stats['speed_ratio_position'], 2)}"),
        ("swings/s in the first 70 % (rotation, position)",
         f"{num(stats['swings_per_s_rotation'], 2)}, {num(stats['swings_per_s_position'], 2)}"),
        ("novel split: test poses within 5 cm and 5 deg of a training pose", "-" if share is None else f"{100 * share:.0f} %"),
        ("novel split: oracle nearest pose / mean pose, median (position, orientation)",
         f"{num(stats['oracle_to_mean_position'], 2)}, {num(stats['oracle_to_mean_orientation'], 2)}"),
    ]
