"""Ground truth that behaves like motion capture: the simulator's exact poses as a mocap system
would have recorded them.

A :class:`MocapModel` holds four named settings, each a measured property of the kind of system
the Event Camera Dataset's ground truth came from (an optical motion-capture system at 200 Hz,
its clock aligned to the camera's after the fact):

- ``position_noise_m``: the standard deviation of a zero-mean Gaussian error on **each axis** of
  every position (isotropic, independent per pose and per axis); the 3-D error's RMS is
  sqrt(3) times it. Default 1 mm: a marker-based system's position jitter on a small rigid body.
- ``orientation_noise_deg``: the standard deviation of **each component** of a rotation vector
  (deg) drawn per pose and composed with the true orientation on the camera's side
  (q_recorded = q_true * q(noise)); the error angle's RMS is sqrt(3) times it. Default 0.1 deg.
- ``time_offset_s``: a fixed offset between the two clocks: the pose the camera had at time t
  is stamped t + ``time_offset_s``. Default 3 ms: aligning a mocap's clock to a camera's without a
  shared trigger (correlating their motion) leaves an offset of a few ms, below one 5 ms
  ground-truth interval; a positive offset stamps poses late, so the last window of a sequence
  (its end stamp past the last event) no longer exists, a negative one drops the first.
- ``drop_rate``: the share of poses missing (a marker occluded for one frame), each interior pose
  dropped with this probability, never the first or the last, and never two in a row: the longest
  interval between stamps is twice the rate's. Default 0.2 %: about 24 of a 60 s recording's
  12,000 poses. A dropped pose joins two windows into one, twice as long (data.windows).

:func:`apply_mocap` applies a model to a :class:`~eventpose.types.PoseArray` with a generator and
returns a new one (time order, unique stamps, qw >= 0); :meth:`MocapModel.exact` (all zero) and
``None`` give the exact poses back unchanged, as the simulator wrote them before this model.
Every draw is made whatever the settings (the noise is scaled, not skipped), so one setting's
draws do not move with another's: the same seed drops the same poses at any noise level.

>>> import numpy as np
>>> from eventpose.types import PoseArray
>>> exact = PoseArray(np.arange(5) / 200, np.zeros((5, 3)), np.tile([0.0, 0.0, 0.0, 1.0], (5, 1)))
>>> out = apply_mocap(exact, MocapModel(drop_rate=0.0), np.random.default_rng(0))
>>> np.round(out.t - exact.t, 12).tolist(), bool(np.all(np.abs(out.position) < 0.01))
([0.003, 0.003, 0.003, 0.003, 0.003], True)
>>> apply_mocap(exact, MocapModel.exact(), np.random.default_rng(0)) is exact
True
"""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass

import numpy as np

from eventpose.errors import InputError
from eventpose.geometry import (
    axis_angle_to_quaternion,
    canonicalize_quaternion,
    normalize_quaternion,
    quaternion_multiply,
)
from eventpose.types import PoseArray

#: the largest value each setting may take (the CLI's options hold the same bounds; a test holds
#: them equal): beyond them a mocap would not be ground truth any more
MAX_POSITION_NOISE_M = 0.1
MAX_ORIENTATION_NOISE_DEG = 10.0
MAX_TIME_OFFSET_S = 1.0
MAX_DROP_RATE = 0.5


@dataclass(frozen=True)
class MocapModel:
    """How recorded ground truth departs from the exact poses (module docstring); the defaults
    are those of an optical mocap at 200 Hz. Bad values are an InputError naming the setting."""

    position_noise_m: float = 0.001
    orientation_noise_deg: float = 0.1
    time_offset_s: float = 0.003
    drop_rate: float = 0.002

    def __post_init__(self) -> None:
        checks = (("position_noise_m", 0.0 <= self.position_noise_m <= MAX_POSITION_NOISE_M,
                   f"from 0 to {MAX_POSITION_NOISE_M:g} m"),
                  ("orientation_noise_deg", 0.0 <= self.orientation_noise_deg <= MAX_ORIENTATION_NOISE_DEG,
                   f"from 0 to {MAX_ORIENTATION_NOISE_DEG:g} deg"),
                  ("time_offset_s", abs(self.time_offset_s) <= MAX_TIME_OFFSET_S,
                   f"from -{MAX_TIME_OFFSET_S:g} to {MAX_TIME_OFFSET_S:g} s"),
                  ("drop_rate", 0.0 <= self.drop_rate <= MAX_DROP_RATE, f"from 0 to {MAX_DROP_RATE:g}"))
        for name, ok, rule in checks:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value) or not ok:
                raise InputError(f"mocap {name} must be a number {rule}", value=value)

    @classmethod
    def exact(cls) -> "MocapModel":
        """The exact poses at their exact stamps: every setting 0."""
        return cls(0.0, 0.0, 0.0, 0.0)

    @property
    def is_exact(self) -> bool:
        """Whether the model leaves the poses as they are."""
        return self == MocapModel.exact()

    def to_dict(self) -> dict:
        """The settings as plain floats (the simulation stamp's ``mocap``)."""
        return {k: float(v) for k, v in asdict(self).items()}


def apply_mocap(poses: PoseArray, model: MocapModel | None, rng: np.random.Generator) -> PoseArray:
    """``poses`` (M,) as ``model`` records them, drawn from ``rng``: positions with Gaussian
    noise (m), orientations composed with a small random rotation, stamps shifted by
    ``time_offset_s`` (s), some interior poses dropped. Returns a new PoseArray of at most M
    poses (float64; time order and unique stamps kept; unit quaternions with qw >= 0); ``poses``
    itself when ``model`` is None or exact. ``rng`` draws (M, 3) normals twice, then (M,)
    uniforms, whatever the settings. ``poses`` is not modified."""
    if model is None or model.is_exact:
        return poses
    m = len(poses)
    position_noise = rng.standard_normal((m, 3))
    rotation_noise = rng.standard_normal((m, 3))
    drop_draw = rng.random(m)
    position = poses.position + model.position_noise_m * position_noise
    turn = axis_angle_to_quaternion(np.deg2rad(model.orientation_noise_deg) * rotation_noise)
    quaternion = canonicalize_quaternion(normalize_quaternion(quaternion_multiply(poses.quaternion, turn)))
    t = poses.t + model.time_offset_s
    keep = ~_dropped(drop_draw, model.drop_rate)
    return PoseArray(np.ascontiguousarray(t[keep]), np.ascontiguousarray(position[keep]),
                     np.ascontiguousarray(quaternion[keep]))


def _dropped(draw: np.ndarray, rate: float) -> np.ndarray:
    """(M,) bool: which poses are dropped, from uniforms ``draw`` (M,) at ``rate``: never the
    first or the last, and a drawn drop right after another drawn one is not made (so no two
    dropped poses are neighbours)."""
    drop = draw < rate
    if len(drop):
        drop[0] = drop[-1] = False
    drop[1:] &= ~(draw[:-1] < rate)
    return drop
