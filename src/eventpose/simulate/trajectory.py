"""Hand-held-like camera trajectories that move like the Event Camera Dataset's recordings.

Each of the six pose offsets (rotation about the camera's x, y, z axes, translation along them, all
in the home camera frame: x right, y down, z forward towards the wall) is a smooth random signal:

    offset_a(t) = A_a * e_a(t) * (main_a(phi(t)) + j * jitter_a(phi(t)))

- ``main_a`` is a sum of :data:`NUM_MAIN` sinusoids with random frequencies around 1 cycle per
  phase unit, random weights and phases (incommensurate: the path never repeats exactly, so a
  lookup of the nearest training image is never trivially exact), scaled to unit variance: the
  back-and-forth swings of a hand;
- ``jitter_a`` is the same at 2.5-5 times the frequency (the shake that makes a hand-held path
  fast without making it swing more often), weighted by ``j``;
- ``e_a`` is a slow log-normal envelope per axis (a few cycles per minute): for a while the hand
  swings mostly about one axis, then about another, as in the dataset's ``*_rotation`` sequences;
  it gives the angle distribution the heavy tail the real recordings have;
- ``phi(t)`` is a phase whose rate grows linearly from :data:`START_RATE_FRACTION` of its final
  value to its final value (the dataset's sequences start slowly and end fast: the median speed of
  their last 30 % is about twice that of their first 70 %); per archetype it is paced further
  (:class:`MotionSpec`): by the path's own speed (``speed_evenness``: a hand moves more evenly
  than a sum of sinusoids at a steady rate, so the speeds' tails are thinner) and by the envelope
  (``envelope_pacing``: the wide swings are the quick ones), through tabulated warps.

A hand rotating about the wrist also translates the camera: the rotation turns about a pivot a
``lever_arm_m`` behind the camera, so the camera centre moves by ``R_home (R(r) - I) L``, plus the
translation offsets.

Each trajectory is calibrated on its own path (:func:`make_trajectory`): amplitudes, phase rates
and jitter weights are solved so that the median angle to the mean rotation, the rotation swings
per second, the median angular speed, the position standard deviation per world axis, the
position swings per second and the median linear speed equal the targets of its
:class:`MotionSpec`, which are those of a real recording (:data:`MOTION_SPECS`, with the
recording each one follows). The tails (95th percentiles, maxima) follow from the shape
parameters, chosen so that they fall near the real ones (BENCHMARKS.md, "The simulated suite's
motion", lists both). A smooth clamp keeps the camera at least :data:`MIN_WALL_DISTANCE_M`
from the wall.

No clamp to the training part's range: over a 60 s sequence the process is stationary up to its
speed, so the novel split's last 30 % revisits the poses of the first 70 % as the real recordings
do (``eventpose inspect`` reports the share).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from eventpose.errors import InputError
from eventpose.evaluation.motion import (
    count_swings,
    first_component,
    lagged_speeds,
    rotation_vectors,
)
from eventpose.geometry import (
    axis_angle_to_quaternion,
    canonicalize_quaternion,
    matrix_to_quaternion,
    mean_quaternion,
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
#: the share of the sequence (in time) the novel split trains on; swings are counted over it
TRAIN_FRACTION = 0.7
#: sinusoids per axis in the main band and in the jitter band, and in each envelope
NUM_MAIN = 8
NUM_JITTER = 8
NUM_ENVELOPE = 4
#: frequency bands, in cycles per phase unit (main, jitter) and in Hz (envelope, times envelope_hz)
MAIN_BAND = (0.6, 1.4)
JITTER_BAND = (2.5, 5.0)
ENVELOPE_BAND = (0.5, 1.5)
#: the camera never comes closer to the wall (m); a smooth clamp of this width (m) gets it there
MIN_WALL_DISTANCE_M = 0.35
WALL_CLAMP_WIDTH_M = 0.15
#: the shortest path a trajectory is calibrated on (s)
MIN_CALIBRATION_S = 20.0
#: calibration: fixed-point iterations, and the sample rate (Hz) of the path it measures
CALIBRATION_STEPS = 8
CALIBRATION_RATE_HZ = 100.0
#: the exponent of each swing-rate step (swing counts are integers: a full step chatters)
SWING_DAMPING = 0.7
#: what the generator measures speeds over (s), as motion_statistics does
SPEED_LAG_S = 0.05
#: the phase step of the speed-evenness tables (phase units; the jitter band's shortest cycle is 0.2)
EVEN_STEP = 1.0 / 128.0
#: the time step of the envelope-pacing tables (s; the envelopes change over seconds)
PACE_STEP_S = 0.005


@dataclass(frozen=True)
class MotionSpec:
    """One archetype: the targets each path is calibrated to, and the shape of the path.

    Targets (from a real recording, ``reference``): ``angle_median_deg`` (median angle to the
    mean rotation), ``rotation_swings_per_s``, ``angular_speed_median_deg_s``,
    ``position_std_m`` (world x, y, z), ``position_swings_per_s`` and
    ``linear_speed_median_m_s`` (``position_swings_per_s`` None: the translation's phase rate
    alone is solved for the median speed, with no jitter band).

    Shape: ``rotation_weights`` (camera x = tilt, y = pan, z = roll), relative amplitudes;
    ``envelope_sigma``, the standard deviation of the log envelope (rotation axes,
    translation axes); ``envelope_hz``, its typical
    frequency; ``lever_arm_m`` (camera frame) from the pivot to the camera centre;
    ``gaze``, how much the camera keeps looking at the point the home view looks at (the wall's
    point straight ahead): 0 not at all, 1 fully (a person filming a poster re-aims the camera at
    it while moving; the rotation offsets come on top); ``speed_evenness`` (rotation,
    translation), how evenly a hand paces its motion: 0, the phase advances at the ramp's rate
    whatever the path; a, it slows where the path is fast per unit phase, so the speed goes as
    (path speed per unit phase) ** (1 - a) (1: constant speed along the path, up to the ramp
    and the envelope). The real recordings' speeds have thinner tails than a sum of sinusoids
    run at a steady rate (95th percentile about 2.2 times the median, maximum about 3);
    ``envelope_pacing`` (rotation, translation), b: each group's phase rate goes as its
    envelope's gain ** b (the geometric mean over its axes, normalised to a mean rate of 1), so
    with b > 0 the wide swings are also the quick ones and the small ones slow (the 6-DoF
    recording's angular speed: median 72 deg/s, 95th percentile 520); ``envelope_limit``, L:
    each log envelope is softly limited to L of its standard deviations (L tanh(x / L)); None,
    not at all (a log-normal envelope's rare peaks spin a 6-DoF camera round).
    """

    reference: str
    angle_median_deg: float
    rotation_swings_per_s: float
    angular_speed_median_deg_s: float
    position_std_m: tuple[float, float, float]
    position_swings_per_s: float | None
    linear_speed_median_m_s: float
    rotation_weights: tuple[float, float, float] = (1.0, 1.0, 0.6)
    envelope_sigma: tuple[float, float] = (0.5, 0.5)
    envelope_hz: float = 0.05
    lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gaze: float = 0.0
    speed_evenness: tuple[float, float] = (0.0, 0.0)
    envelope_pacing: tuple[float, float] = (0.0, 0.0)
    envelope_limit: float | None = None


#: the archetypes, each calibrated to the real recording it names (motion statistics of the
#: Event Camera Dataset, measured as eventpose.evaluation.motion does: see BENCHMARKS.md)
MOTION_SPECS = {
    # shapes_rotation (hand-held, rotating about the wrist; the camera centre moves a few cm)
    "rotation": MotionSpec("shapes_rotation", 17.8, 2.2, 196.0, (0.035, 0.031, 0.024), None, 0.17,
                           rotation_weights=(1.0, 1.0, 0.7), envelope_sigma=(0.35, 0.35), envelope_hz=0.1,
                           lever_arm_m=(0.0, 0.02, 0.05)),
    # the 6-DoF poster recording's translation with a few degrees of rotation (poster_translation-like)
    "translation": MotionSpec("poster_6dof (translation only)", 3.0, 0.6, 20.0, (0.175, 0.223, 0.159), 0.6, 0.90,
                              rotation_weights=(1.0, 1.0, 0.6), envelope_sigma=(0.4, 0.3), envelope_hz=0.1,
                              speed_evenness=(0.0, 0.5)),
    # the 6-DoF poster recording: the camera keeps aiming at the poster while it moves; its
    # rotation is slow most of the time and quick in its wide swings (envelope pacing), with a
    # heavy but bounded tail (a wide, limited envelope)
    "6dof": MotionSpec("poster_6dof", 15.1, 1.1, 72.0, (0.175, 0.223, 0.159), 0.6, 0.90,
                       rotation_weights=(1.0, 1.0, 0.6), envelope_sigma=(1.1, 0.3), envelope_hz=0.1,
                       lever_arm_m=(0.0, 0.02, 0.05), gaze=1.0, speed_evenness=(0.7, 0.5),
                       envelope_pacing=(1.0, 0.0), envelope_limit=2.0),
}


@dataclass(frozen=True)
class _Band:
    """Sinusoids of six axes: ``frequency``, ``weight``, ``phase`` each (6, K)."""

    frequency: np.ndarray
    weight: np.ndarray
    phase: np.ndarray

    def at(self, x: np.ndarray) -> np.ndarray:
        """(N, 6) sums at arguments ``x`` (N, 6) (phase units or seconds)."""
        return np.einsum("nak,ak->na", np.sin(2 * np.pi * self.frequency[None] * x[:, :, None] + self.phase[None]),
                         self.weight)

    def terms(self, a: int) -> tuple[tuple[float, float, float], ...]:
        return tuple(zip((2 * math.pi * self.frequency[a]).tolist(), self.weight[a].tolist(), self.phase[a].tolist()))


def _draw_band(rng: np.random.Generator, k: int, band: tuple[float, float]) -> _Band:
    """Random sinusoids of six axes, their sum of unit variance per axis (sum of w^2 / 2 = 1)."""
    frequency = rng.uniform(*band, (6, k))
    weight = rng.uniform(0.5, 1.0, (6, k))
    weight = weight / np.sqrt((weight**2).sum(axis=1, keepdims=True) / 2.0)
    return _Band(frequency, weight, rng.uniform(0.0, 2 * np.pi, (6, k)))


def _wall_clamp(distance: np.ndarray | float):
    """C2 lower clamp of the distance to the wall (m): the identity beyond MIN + WIDTH, flat at
    MIN + WIDTH / 2 below MIN."""
    lo, w = MIN_WALL_DISTANCE_M, WALL_CLAMP_WIDTH_M
    s = np.clip((lo + w - np.asarray(distance, dtype=np.float64)) / w, 0.0, 1.0)
    ramp = s - s**3 + 0.5 * s**4
    return np.where(distance < lo + w, lo + w - w * ramp, distance)


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A smooth camera path on [0, duration_s] s; build one with :func:`make_trajectory`.

    ``amplitude`` (6,) [rad x 3, m x 3] per axis; ``jitter`` (6,) the jitter band's weight per
    axis; ``rate`` (6,) the final phase rate per axis (phase units per second); ``lever_arm_m``
    (3,) camera frame; the bands hold the random sinusoids; ``envelope_sigma`` (6,) and the envelope
    band the slow envelopes (their arguments are seconds); ``ramp_s`` the time over which the
    speed ramps up (None: ``duration_s``; a short trajectory is the start of a longer one);
    ``evenness`` (2,) the speed evenness and ``pacing`` (2,) the envelope pacing of the
    rotation and the translation axes (:class:`MotionSpec`; each group's phase goes through
    tabulated warps); ``envelope_limit`` the soft limit of the log envelopes, in standard
    deviations (None: none).
    """

    duration_s: float
    amplitude: np.ndarray
    jitter: np.ndarray
    rate: np.ndarray
    lever_arm_m: np.ndarray
    main: _Band
    shake: _Band
    envelope: _Band
    envelope_sigma: np.ndarray
    gaze: float = 0.0
    ramp_s: float | None = None
    evenness: np.ndarray = field(default_factory=lambda: np.zeros(2))
    pacing: np.ndarray = field(default_factory=lambda: np.zeros(2))
    envelope_limit: float | None = None
    home_position: np.ndarray = field(default_factory=HOME_POSITION.copy)
    home_rotation: np.ndarray = field(default_factory=HOME_ROTATION.copy)

    def warp(self, t):
        """The phase per unit final rate at ``t`` s: its derivative grows linearly from
        START_RATE_FRACTION to 1 over the sequence."""
        ramp_s = self.duration_s if self.ramp_s is None else self.ramp_s
        return START_RATE_FRACTION * t + (1.0 - START_RATE_FRACTION) * t * t / (2.0 * ramp_s)

    def offsets(self, t) -> np.ndarray:
        """(N, 6): rotation vector (rad, home camera frame) then translation (m, home camera frame)."""
        t = np.asarray(t, dtype=np.float64).reshape(-1, 1)
        phi = self.warp(t) * self.rate
        for group, (paced, table) in enumerate(zip(self._paced, self._tables)):
            axes = slice(3 * group, 3 * group + 3)
            if paced is not None:
                phi[:, axes] = _interp_extended(t, *paced) * self.rate[axes]
            if table is not None:
                phi[:, axes] = _interp_extended(phi[:, axes], *table)
        gain = np.exp(self.log_envelope(np.broadcast_to(t, (len(t), 6))) - 0.5 * self.envelope_sigma**2)
        return self.amplitude * gain * (self.main.at(phi) + self.jitter * self.shake.at(phi))

    def log_envelope(self, t: np.ndarray) -> np.ndarray:
        """(N, 6) each axis's log envelope (before the -sigma^2 / 2 that makes its mean gain 1) at
        times ``t`` (N, 6) s, softly limited to ``envelope_limit`` standard deviations."""
        x = self.envelope_sigma * self.envelope.at(t)
        if self.envelope_limit is None:
            return x
        limit = self.envelope_limit * self.envelope_sigma
        return limit * np.tanh(x / np.where(limit > 0, limit, 1.0))

    def poses(self, t) -> PoseArray:
        """Camera poses in the world at times ``t`` (N,) s; canonical quaternions."""
        t = np.asarray(t, dtype=np.float64).reshape(-1)
        off = self.offsets(t)
        r_own = _rotation_matrices(off[:, :3])
        lever = (r_own @ self.lever_arm_m) - self.lever_arm_m
        position = self.home_position + (off[:, 3:] + lever) @ self.home_rotation.T
        position[:, 1] = -_wall_clamp(-position[:, 1])
        q = quaternion_multiply(matrix_to_quaternion(self.home_rotation),
                                quaternion_multiply(axis_angle_to_quaternion(self.gaze_rotvec(position)),
                                                    axis_angle_to_quaternion(off[:, :3])))
        return PoseArray(t.copy(), position, canonicalize_quaternion(q))

    def gaze_rotvec(self, position: np.ndarray) -> np.ndarray:
        """(N, 3) rad, home camera frame: ``gaze`` times the smallest rotation that turns the home
        view's optical axis towards its fixation point from camera centres ``position`` (N, 3)."""
        position = np.asarray(position, dtype=np.float64).reshape(-1, 3)
        if self.gaze == 0.0:
            return np.zeros_like(position)
        fixation = self.home_position + self.home_rotation[:, 2] * (-self.home_position[1])
        d = (fixation - position) @ self.home_rotation  # R_home^T (F - c), home camera frame
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        axis = np.stack([-d[:, 1], d[:, 0], np.zeros(len(d))], axis=1)  # z x d
        sin = np.linalg.norm(axis, axis=1)
        angle = np.arctan2(sin, d[:, 2])
        return self.gaze * axis * (angle / np.where(sin > 1e-15, sin, 1.0))[:, None]

    def __post_init__(self) -> None:
        # plain-float copies for pose_matrix, per axis: (rate, amplitude, jitter, main, shake, envelope terms)
        axes = tuple((float(self.rate[a]), float(self.amplitude[a]), float(self.jitter[a]),
                      float(self.envelope_sigma[a]), self.main.terms(a),
                      self.shake.terms(a), self.envelope.terms(a)) for a in range(6))
        object.__setattr__(self, "_axes", axes)
        object.__setattr__(self, "_paced", tuple(self._paced_warp(g) for g in range(2)))
        object.__setattr__(self, "_tables", tuple(self._even_table(g) for g in range(2)))

    def _paced_warp(self, group: int) -> tuple[np.ndarray, np.ndarray] | None:
        """(t (K,), warp (K,)) of one group with envelope pacing b: the integral of the ramp's
        rate times G ** b / mean(G ** b), G the geometric mean of the group's envelope gains;
        None where b is 0 (the plain :meth:`warp`)."""
        pacing = float(np.asarray(self.pacing, dtype=np.float64)[group])
        if pacing == 0.0:
            return None
        ramp_s = self.duration_s if self.ramp_s is None else self.ramp_s
        t = np.arange(0.0, max(self.duration_s, ramp_s) + PACE_STEP_S, PACE_STEP_S)
        axes = slice(3 * group, 3 * group + 3)
        log_gain = self.log_envelope(np.broadcast_to(t[:, None], (len(t), 6)))[:, axes]
        # saturated beyond one standard deviation of the log gain: the widest swings are quick,
        # not without bound
        width = max(float(self.envelope_sigma[axes].mean()), 1e-6)
        factor = np.exp(pacing * width * np.tanh(log_gain.mean(axis=1) / width))
        rate = (START_RATE_FRACTION + (1.0 - START_RATE_FRACTION) * t / ramp_s) * factor / factor.mean()
        return t, np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * PACE_STEP_S)])

    def _even_table(self, group: int) -> tuple[np.ndarray, np.ndarray] | None:
        """(paced phase T (K,), phase u (K,)) of one group (0: rotation, 1: translation) for its
        speed evenness a: T(u) = int_0^u rho / mean(rho), rho = (s + eps) ** a with s the group's
        path speed per unit phase (the envelope left out; it is slow); the phase at paced phase
        T is u. None where a is 0 (no warp)."""
        evenness = float(np.asarray(self.evenness, dtype=np.float64)[group])
        if evenness == 0.0:
            return None
        axes = slice(3 * group, 3 * group + 3)
        ramp_s = self.duration_s if self.ramp_s is None else self.ramp_s
        end = max(self.duration_s, ramp_s)
        paced = self._paced[group]
        top = float(np.max(self.rate[axes])) * float(self.warp(end) if paced is None else paced[1][-1])
        u = np.arange(0.0, 1.5 * top + 20.0, EVEN_STEP)
        speed = np.zeros(len(u))
        for a in range(3 * group, 3 * group + 3):
            derivative = (_band_derivative(self.main, a, u) + self.jitter[a] * _band_derivative(self.shake, a, u))
            speed += (self.amplitude[a] * derivative) ** 2
        speed = np.sqrt(speed)
        rho = (speed + 1e-3 * max(float(speed.mean()), 1e-12)) ** evenness
        rho = rho / rho.mean()
        paced = np.concatenate([[0.0], np.cumsum(0.5 * (rho[1:] + rho[:-1]) * EVEN_STEP)])
        return paced, u

    def pose_matrix(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(R (3, 3) camera-to-world, c (3,) m) at one time ``t`` s; the renderer's fast path
        (the same pose as :meth:`poses`, in plain floats: numpy is slow on arrays of six)."""
        warp = self.warp(t)
        # the paced clock of each group of three axes (one lookup a group, not one an axis)
        clocks = [warp if paced is None else float(_interp_extended(np.array([t]), *paced)[0])
                  for paced in self._paced]
        off = []
        for a, (rate, amplitude, jitter, sigma, main, shake, envelope) in enumerate(self._axes):
            table = self._tables[a // 3]
            phi = clocks[a // 3] * rate
            if table is not None:
                phi = float(_interp_extended(np.array([phi]), *table)[0])
            log_gain = sigma * sum(w * math.sin(f * t + p) for f, w, p in envelope)
            if self.envelope_limit is not None and sigma > 0:
                log_gain = self.envelope_limit * sigma * math.tanh(log_gain / (self.envelope_limit * sigma))
            gain = math.exp(log_gain - 0.5 * sigma * sigma)
            value = sum(w * math.sin(f * phi + p) for f, w, p in main)
            value += jitter * sum(w * math.sin(f * phi + p) for f, w, p in shake)
            off.append(amplitude * gain * value)
        rot, _ = cv2.Rodrigues(np.array(off[:3]))
        lever = rot @ self.lever_arm_m - self.lever_arm_m
        position = self.home_position + self.home_rotation @ (np.array(off[3:]) + lever)
        position[1] = -float(_wall_clamp(-position[1]))
        if self.gaze != 0.0:
            gaze, _ = cv2.Rodrigues(self.gaze_rotvec(position[None])[0])
            rot = gaze @ rot
        return self.home_rotation @ rot, position


def _band_derivative(band: _Band, axis: int, u: np.ndarray) -> np.ndarray:
    """d/du of one axis's sum of sinusoids at phases ``u`` (K,)."""
    omega = 2 * np.pi * band.frequency[axis]
    return (np.cos(omega[None] * u[:, None] + band.phase[axis][None]) * (omega * band.weight[axis])[None]).sum(axis=1)


def _interp_extended(x: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """np.interp, continued beyond the table's end with its last slope."""
    out = np.interp(x, xp, fp)
    beyond = x > xp[-1]
    if np.any(beyond):
        slope = (fp[-1] - fp[-2]) / max(xp[-1] - xp[-2], 1e-12)
        out = np.where(beyond, fp[-1] + (x - xp[-1]) * slope, out)
    return out


def _rotation_matrices(rotvec: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices of rotation vectors (N, 3) rad (Rodrigues' formula)."""
    angle = np.linalg.norm(rotvec, axis=1)
    safe = np.where(angle > 1e-12, angle, 1.0)
    k = rotvec / safe[:, None]
    kx = np.zeros((len(rotvec), 3, 3))
    kx[:, 0, 1], kx[:, 0, 2], kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    kx[:, 1, 0], kx[:, 2, 0], kx[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3)[None] + s * kx + (1.0 - c) * (kx @ kx)


def make_trajectory(motion: str, duration_s: float, rng: np.random.Generator, *,
                    spec: MotionSpec | None = None) -> Trajectory:
    """A random :class:`Trajectory` of kind ``motion`` (one of :data:`MOTIONS`) lasting
    ``duration_s`` s, drawn from ``rng`` and calibrated to the targets of its
    :class:`MotionSpec` (``spec`` overrides :data:`MOTION_SPECS`).

    A trajectory shorter than :data:`MIN_CALIBRATION_S` is the start of one that long, calibrated
    over its whole length (swings and speeds cannot be measured on a second of motion).

    Raises :class:`~eventpose.errors.InputError` for an unknown motion or a non-positive duration.
    """
    if motion not in MOTIONS and spec is None:
        raise InputError(f"unknown motion; choose one of {', '.join(MOTIONS)}", value=motion)
    if not duration_s > 0:
        raise InputError("duration must be positive seconds", value=duration_s)
    spec = spec if spec is not None else MOTION_SPECS[motion]
    main = _draw_band(rng, NUM_MAIN, MAIN_BAND)
    shake = _draw_band(rng, NUM_JITTER, JITTER_BAND)
    envelope = _draw_band(rng, NUM_ENVELOPE, tuple(spec.envelope_hz * np.array(ENVELOPE_BAND)))
    horizon_s = max(float(duration_s), MIN_CALIBRATION_S)
    return replace(_calibrate(spec, horizon_s, main, shake, envelope), duration_s=float(duration_s), ramp_s=horizon_s)


def _calibrate(spec: MotionSpec, duration_s: float, main: _Band, shake: _Band, envelope: _Band) -> Trajectory:
    """Solve amplitudes, phase rates and jitter weights so the path's statistics meet ``spec``'s
    targets (fixed-point steps; each target moves mostly with one unknown)."""

    t = np.linspace(0.0, duration_s, max(int(duration_s * CALIBRATION_RATE_HZ), 400) + 1)
    first = t <= TRAIN_FRACTION * duration_s
    train_s = float(t[first][-1])
    lever = np.asarray(spec.lever_arm_m, dtype=np.float64)
    # the home camera's axes in the world: world x = cam x, world y = cam z, world z = -cam y
    world_axis = (0, 2, 1)
    rot_scale = math.radians(spec.angle_median_deg) / 1.5
    weights = np.asarray(spec.rotation_weights, dtype=np.float64)
    translation = np.zeros(3)
    rate = np.ones(6)
    jitter = np.full(6, 0.3)
    if spec.position_swings_per_s is None:
        jitter[3:] = 0.0

    def build() -> Trajectory:
        amplitude = np.concatenate([rot_scale * weights, translation])
        return Trajectory(duration_s, amplitude, jitter.copy(), rate.copy(), lever, main, shake, envelope,
                          np.repeat(np.asarray(spec.envelope_sigma, dtype=np.float64), 3), spec.gaze,
                          evenness=np.asarray(spec.speed_evenness, dtype=np.float64),
                          pacing=np.asarray(spec.envelope_pacing, dtype=np.float64),
                          envelope_limit=spec.envelope_limit)

    def measure(traj: Trajectory) -> dict:
        poses = traj.poses(t)
        q_mean = mean_quaternion(poses.quaternion)
        _, angular, linear = lagged_speeds(poses, SPEED_LAG_S)
        return {
            "poses": poses,
            "angle": float(np.median(quaternion_angle_deg(poses.quaternion,
                                                          np.broadcast_to(q_mean, poses.quaternion.shape)))),
            "swings_r": count_swings(first_component(rotation_vectors(poses.quaternion[first], q_mean))) / train_s,
            "swings_p": count_swings(first_component(poses.position[first])) / train_s,
            "angular": float(np.median(angular)), "linear": float(np.median(linear)),
        }

    # one unknown at a time, each step measured on the path as it stands (updating all at once
    # from one measurement overshoots: the speeds move with every unknown)
    for _ in range(CALIBRATION_STEPS):
        rot_scale *= spec.angle_median_deg / max(measure(build())["angle"], 1e-9)
        m = measure(build())
        if m["swings_r"] > 0:
            rate[:3] *= (spec.rotation_swings_per_s / m["swings_r"]) ** SWING_DAMPING
        jitter[:3] = _jitter_step(jitter[0], spec.angular_speed_median_deg_s / max(measure(build())["angular"], 1e-12))
        traj = build()
        std = traj.poses(t).position.std(axis=0)
        lever_std = replace(traj, amplitude=np.concatenate([traj.amplitude[:3], np.zeros(3)])).poses(t).position.std(axis=0)
        for cam, world in enumerate(world_axis):
            # the lever arm's part (measured without the translation) plus the translation's,
            # taken as independent
            own = math.sqrt(max(std[world] ** 2 - lever_std[world] ** 2, 0.0))
            need = math.sqrt(max(spec.position_std_m[world] ** 2 - lever_std[world] ** 2, 0.0))
            if own > 1e-9:
                translation[cam] *= need / own
            else:
                translation[cam] = need / max(_unit_std(traj, 3 + cam, t), 1e-12)
        m = measure(build())
        speed_factor = spec.linear_speed_median_m_s / max(m["linear"], 1e-12)
        if spec.position_swings_per_s is None:  # no swing target: the phase rate alone sets the speed
            rate[3:] *= speed_factor ** SWING_DAMPING
        else:
            if m["swings_p"] > 0:
                rate[3:] *= (spec.position_swings_per_s / m["swings_p"]) ** SWING_DAMPING
            jitter[3:] = _jitter_step(jitter[3], spec.linear_speed_median_m_s / max(measure(build())["linear"], 1e-12))
    return build()


def _jitter_step(jitter: float, speed_factor: float) -> float:
    """One step of the jitter weight towards a median speed ``speed_factor`` times the current:
    the jitter band is about 3.5 times faster than the main band, so speed ~ 1 + 3.5 j."""
    return float(np.clip(((1.0 + 3.5 * jitter) * speed_factor - 1.0) / 3.5, 0.0, 1.5))


def _unit_std(traj: Trajectory, axis: int, t: np.ndarray) -> float:
    """Standard deviation of ``traj``'s offset on ``axis`` per unit amplitude."""
    return float(replace(traj, amplitude=np.eye(6)[axis]).offsets(t)[:, axis].std())
