"""Hand-held-like camera trajectories: swinging back and forth around a home pose, faster and faster.

Each of the six pose offsets (rotation about the camera's x, y, z axes, translation along them, all
in the home camera frame: x right, y down, z forward towards the wall) is a sum of four sinusoids
with random frequencies, weights and phases, evaluated at a *phase* phi(t) rather than at t. The
phase rate grows linearly from ``START_RATE_FRACTION`` of its final value to its final value, so the
path keeps its amplitude while its speed rises ~5x over the sequence; the final rate is set so the
peak speed is about ``peak_rotation_speed_deg_s`` / ``peak_translation_speed_m_s``.

Each offset is then passed through a smooth (C2) clamp to the range it covers during the first
70 % of the sequence, so the last 30 % (the "novel" split's test part) revisits poses seen before,
only faster; a value outside that range dwells at its edge instead.

Pose range, like the dataset's ``shapes`` sequences: the camera stays within 0.4 m of home
(1.05 m in front of the wall, so 0.8 to 1.3 m from it) and within 35 degrees of the home orientation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from eventpose.errors import InputError
from eventpose.geometry import (
    axis_angle_to_quaternion,
    canonicalize_quaternion,
    matrix_to_quaternion,
    quaternion_angle_deg,
    quaternion_multiply,
)
from eventpose.types import PoseArray

MOTIONS = ("rotation", "translation", "6dof")

#: home camera centre (world, m): 1.05 m in front of the wall y = 0, 1.3 m above the floor
HOME_POSITION = np.array([0.0, -1.05, 1.3])
#: home camera-to-world rotation: camera x -> world +x, camera y (down) -> world -z, camera z -> +y
HOME_ROTATION = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
#: the phase rate starts at this fraction of its final value
START_RATE_FRACTION = 0.2
#: fraction of the sequence (in time) whose range bounds the rest (the novel split's train part)
TRAIN_FRACTION = 0.7
#: sinusoids per axis
NUM_COMPONENTS = 4
#: width of the soft clamp's transition, as a fraction of the range it clamps to
CLAMP_WIDTH_FRACTION = 0.2
#: relative tolerance on the peak speeds
SPEED_TOLERANCE = 0.05


@dataclass(frozen=True)
class MotionSpec:
    """Amplitudes and peak speeds of one motion kind.

    ``rotation_amplitude_deg`` (3,): about camera x (tilt), y (pan), z (roll);
    ``translation_amplitude_m`` (3,): along camera x (right), y (down), z (forward).
    A peak speed of None makes that group share the other group's phase rate (its motion is then
    only a small jitter).
    """

    rotation_amplitude_deg: tuple[float, float, float]
    translation_amplitude_m: tuple[float, float, float]
    peak_rotation_speed_deg_s: float | None
    peak_translation_speed_m_s: float | None


MOTION_SPECS = {
    "rotation": MotionSpec((20.0, 25.0, 12.0), (0.015, 0.015, 0.015), 250.0, None),
    "translation": MotionSpec((2.5, 2.5, 2.0), (0.25, 0.18, 0.25), None, 1.0),
    "6dof": MotionSpec((20.0, 25.0, 12.0), (0.25, 0.18, 0.25), 250.0, 1.0),
}


def _soft_clamp(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """C2 clamp of ``x`` (..., 6) into [lo + w/2, hi - w/2] (each (6,)), w = CLAMP_WIDTH_FRACTION
    (hi - lo): the identity inside [lo + w, hi - w], flat beyond [lo, hi]."""
    w = np.maximum(CLAMP_WIDTH_FRACTION * (hi - lo), 1e-12)

    def ramp(s):  # integral of 1 - smoothstep(s) on [0, 1], then flat
        s = np.clip(s, 0.0, 1.0)
        return s - s**3 + 0.5 * s**4

    upper = hi - w
    lower = lo + w
    y = np.where(x > upper, upper + w * ramp((x - upper) / w), x)
    y = np.where(x < lower, lower - w * ramp((lower - x) / w), y)
    return y


def _soft_clamp_scalar(x: float, lo: float, hi: float) -> float:
    """:func:`_soft_clamp` of one value (the renderer calls it once per axis per sample)."""
    w = max(CLAMP_WIDTH_FRACTION * (hi - lo), 1e-12)
    if x > hi - w:
        s = min((x - hi + w) / w, 1.0)
        return hi - w + w * (s - s**3 + 0.5 * s**4)
    if x < lo + w:
        s = min((lo + w - x) / w, 1.0)
        return lo + w - w * (s - s**3 + 0.5 * s**4)
    return x


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A smooth camera path on [0, duration_s] s; build one with :func:`make_trajectory`.

    Offsets: ``amplitude`` (6,) [rad x 3, m x 3]; ``frequency``, ``weight``, ``phase`` (6, K) of the
    sinusoids (frequency in cycles per phase unit); ``scale`` (6,) normalises each raw sum to a peak
    of 1; ``clamp_lo``, ``clamp_hi`` (6,) the soft clamp's range (normalised units); ``rate`` (6,)
    the final phase rate per axis (phase units per second).
    """

    duration_s: float
    amplitude: np.ndarray
    frequency: np.ndarray
    weight: np.ndarray
    phase: np.ndarray
    scale: np.ndarray
    clamp_lo: np.ndarray
    clamp_hi: np.ndarray
    rate: np.ndarray
    home_position: np.ndarray = field(default_factory=HOME_POSITION.copy)
    home_rotation: np.ndarray = field(default_factory=HOME_ROTATION.copy)

    def phase_at(self, t) -> np.ndarray:
        """Phase (N, 6) at times ``t`` (N,) s; its rate grows linearly by 1/START_RATE_FRACTION."""
        t = np.asarray(t, dtype=np.float64).reshape(-1, 1)
        warp = START_RATE_FRACTION * t + (1.0 - START_RATE_FRACTION) * t * t / (2.0 * self.duration_s)
        return warp * self.rate

    def normalized_offsets(self, t, clamp: bool = True) -> np.ndarray:
        """Offsets (N, 6) in units of the amplitude (within [-1, 1])."""
        phi = self.phase_at(t)
        raw = np.einsum("nak,ak->na", np.sin(2 * np.pi * self.frequency[None] * phi[:, :, None] + self.phase[None]),
                        self.weight) * self.scale
        return _soft_clamp(raw, self.clamp_lo, self.clamp_hi) if clamp else raw

    def offsets(self, t) -> np.ndarray:
        """(N, 6): rotation vector (rad, home camera frame) then translation (m, home camera frame)."""
        return self.normalized_offsets(t) * self.amplitude

    def poses(self, t) -> PoseArray:
        """Camera poses in the world at times ``t`` (N,) s; canonical quaternions."""
        t = np.asarray(t, dtype=np.float64).reshape(-1)
        off = self.offsets(t)
        position = self.home_position + off[:, 3:] @ self.home_rotation.T
        q_home = matrix_to_quaternion(self.home_rotation)
        q = quaternion_multiply(q_home, axis_angle_to_quaternion(off[:, :3]))
        return PoseArray(t.copy(), position, canonicalize_quaternion(q))

    def __post_init__(self) -> None:
        # plain-float copies for pose_matrix: per axis (rate, scale, lo, hi, amplitude, terms)
        axes = tuple(
            (float(self.rate[a]), float(self.scale[a]), float(self.clamp_lo[a]), float(self.clamp_hi[a]),
             float(self.amplitude[a]),
             tuple(zip((2 * math.pi * self.frequency[a]).tolist(), self.weight[a].tolist(), self.phase[a].tolist())))
            for a in range(6))
        object.__setattr__(self, "_axes", axes)

    def pose_matrix(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(R (3, 3) camera-to-world, c (3,) m) at one time ``t`` s; the renderer's fast path
        (the same pose as :meth:`poses`, in plain floats: numpy is slow on arrays of six)."""
        warp = START_RATE_FRACTION * t + (1.0 - START_RATE_FRACTION) * t * t / (2.0 * self.duration_s)
        off = []
        for rate, scale, lo, hi, amplitude, terms in self._axes:
            phi = warp * rate
            raw = sum(w * math.sin(f * phi + p) for f, w, p in terms)
            off.append(_soft_clamp_scalar(raw * scale, lo, hi) * amplitude)
        rot, _ = cv2.Rodrigues(np.array(off[:3]))
        return self.home_rotation @ rot, self.home_position + self.home_rotation @ np.array(off[3:])


def measure_speeds(trajectory: Trajectory, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation speed (deg/s) and translation speed (m/s), each (N-1,), between consecutive
    times ``t`` (N,) s (finite differences)."""
    poses = trajectory.poses(t)
    dt = np.diff(t)
    rot = quaternion_angle_deg(poses.quaternion[1:], poses.quaternion[:-1]) / dt
    trans = np.linalg.norm(np.diff(poses.position, axis=0), axis=1) / dt
    return rot, trans


def make_trajectory(motion: str, duration_s: float, rng: np.random.Generator, *,
                    spec: MotionSpec | None = None) -> Trajectory:
    """A random :class:`Trajectory` of kind ``motion`` (one of :data:`MOTIONS`) lasting
    ``duration_s`` s, drawn from ``rng``; ``spec`` overrides :data:`MOTION_SPECS`.

    Raises :class:`~eventpose.errors.InputError` for an unknown motion or a non-positive duration.
    """
    if motion not in MOTIONS and spec is None:
        raise InputError(f"unknown motion; choose one of {', '.join(MOTIONS)}", value=motion)
    if not duration_s > 0:
        raise InputError("duration must be positive seconds", value=duration_s)
    spec = spec if spec is not None else MOTION_SPECS[motion]
    amplitude = np.concatenate([np.radians(spec.rotation_amplitude_deg), spec.translation_amplitude_m])
    # frequencies spread over ~2 octaves; weights favour the slow ones, so the path is smooth
    frequency = rng.uniform(0.5, 2.0, (6, NUM_COMPONENTS)) * rng.uniform(0.8, 1.25, (6, 1))
    weight = rng.uniform(0.5, 1.0, (6, NUM_COMPONENTS)) / frequency
    phase = rng.uniform(0.0, 2 * np.pi, (6, NUM_COMPONENTS))

    t = np.linspace(0.0, duration_s, max(int(duration_s * 1000), 200) + 1)
    train = t <= TRAIN_FRACTION * duration_s
    # rotation speed depends only on the rotation axes' rate, translation speed only on the
    # translation axes', so each group is calibrated on its own
    rates = {}
    for group, target in (("rot", spec.peak_rotation_speed_deg_s), ("trans", spec.peak_translation_speed_m_s)):
        if target is None:
            continue

        def peak(r, group=group):
            rate = np.full(6, r)
            rot, trans = measure_speeds(_assemble(duration_s, amplitude, frequency, weight, phase, rate, t, train), t)
            return rot.max() if group == "rot" else trans.max()

        rates[group] = _solve_rate(peak, target)
    if not rates:
        raise ValueError("a motion spec needs at least one peak speed")
    rot_rate = rates.get("rot", rates.get("trans"))
    trans_rate = rates.get("trans", rot_rate)
    rate = np.repeat([rot_rate, trans_rate], 3)
    return _assemble(duration_s, amplitude, frequency, weight, phase, rate, t, train)


def _solve_rate(peak, target: float, num_grid: int = 16) -> float:
    """The final phase rate whose peak speed ``peak(rate)`` is closest to ``target``.

    Peak speed is roughly proportional to the rate, but not exactly monotone in it (a faster rate
    also moves where on the path the sequence ends, and the peak is a maximum over that stretch),
    so: a few fixed-point steps, then the best of a geometric grid around the best rate so far,
    then of a finer grid around that one.
    """
    peaks: dict[float, float] = {}

    def error(r: float) -> float:
        if r not in peaks:
            peaks[r] = peak(r)
        return abs(peaks[r] / target - 1.0)

    rate = 1.0
    for _ in range(3):
        if error(rate) < SPEED_TOLERANCE:
            return rate
        rate = rate * target / peaks[rate]
    for span in (2.0, 1.15):
        best = min(peaks, key=error)
        for r in best * np.geomspace(1.0 / span, span, num_grid):
            if error(float(r)) < SPEED_TOLERANCE:
                return float(r)
    return min(peaks, key=error)


def _assemble(duration_s, amplitude, frequency, weight, phase, rate, t, train) -> Trajectory:
    """The trajectory with normalisation and clamp fitted on the sample times ``t``."""
    ones = np.ones(6)
    draft = Trajectory(duration_s, amplitude, frequency, weight, phase, ones, -ones, ones, rate)
    raw = draft.normalized_offsets(t, clamp=False)
    scale = 1.0 / np.maximum(np.abs(raw).max(axis=0), 1e-12)
    raw = raw * scale
    lo, hi = raw[train].min(axis=0), raw[train].max(axis=0)
    return Trajectory(duration_s, amplitude, frequency, weight, phase, scale, lo, hi, rate)
