"""Training augmentations of event windows.

All but one change which events make a window's image, never the camera's geometry: no flip or
crop of the image (each would show another pose than the label). All take the events and a batch
of windows and return a new, small :class:`~eventpose.types.EventArray` with the batch's windows
re-indexed into it, so any representation can be built from them unchanged. The window's end
``t_end`` (the label's time) stays where it is.

- ``fraction_min``: keep the last f of each window's events, f uniform in [fraction_min, 1]
  (the robustness study's cut, drawn at random: fewer events, same end).
- ``drop_max``: drop each event with a probability drawn per window, uniform in [0, drop_max]
  (a sparser sensor, a higher threshold).
- ``duration_jitter``: the window reaches back d * u before t_end, u uniform in
  [1 - duration_jitter, 1 + duration_jitter] (events of the previous window come in, or some of
  this one's stay out), clipped to the stream.
- ``noise_events``: on average that many background-activity events per window (Poisson), at
  uniform pixels and times within the window, random polarity.
- ``hot_pixels``: that many pixels per window firing ``hot_pixel_events`` events of one
  polarity each (a defective pixel).

- ``rotate_deg``: the view rotation, the one augmentation that changes the label. Each window is
  shown as a camera turned by a rotation dR about its own centre would have seen it (rotation
  vector drawn uniform in the ball of that radius, :func:`draw_view_rotations`): every event moves
  to the pixel where the turned camera sees its ray (lens distortion undone and redone,
  :mod:`eventpose.geometry`'s lens model), events leaving the sensor are dropped, and the label becomes
  R' = R dR, the position unchanged. A pure rotation about the centre maps images by a
  homography whatever the scene's depth, so a camera mounted turned by dR on the same path would
  have recorded exactly these events, up to the pixel grid and the band at the sensor's edge that
  it would have seen and this one did not: new orientations between and beyond the training
  poses at no rendering cost. The caller draws the rotations and changes the labels
  (:meth:`eventpose.data.datasets.EventWindowDataset.samples`); noise and hot pixels come after
  it, at sensor pixels.

``noise_events``, ``hot_pixels`` and ``hot_pixel_events`` each take a number (that strength in
every window, as before ranges existed: the same draws, the same events for a seed) or a
``[low, high]`` pair (TOML ``noise_events = [5.0, 60.0]``): the strength is then drawn per window,
uniform in [low, high] for the noise's Poisson mean, a uniform integer from low to high inclusive
for the hot pixels and their events. A range keeps a model from learning one noise level, in
particular the simulator's own (its background rate, 0.1 Hz a pixel, is 20 events a 5 ms window
of a DAVIS240C); which range a recipe uses is chosen on the dev suite's validation parts.
``drop_max`` is the dropout: the share dropped is drawn per window from [0, drop_max].

Randomness comes only from the ``rng`` passed in: the same generator state gives the same
events, so a training run stays reproducible from its seed.

>>> import numpy as np
>>> from eventpose.types import EventArray
>>> from eventpose.data.windows import Windows
>>> ev = EventArray.from_columns(np.arange(10) / 10, np.arange(10), np.zeros(10), np.ones(10))
>>> w = Windows(np.array([0]), np.array([10]), np.array([0.0]), np.array([0.95]), np.array([1]))
>>> out, ow = augment_windows(ev, w, (2, 10), Augmentation(fraction_min=0.5), np.random.default_rng(0))
>>> 5 <= len(out) <= 10 and out.t[-1] == ev.t[-1] and ow.t_end.tolist() == [0.95]
True
"""

from __future__ import annotations

import numbers
from dataclasses import asdict, dataclass, fields

import numpy as np

from eventpose.data.windows import Windows
from eventpose.errors import InputError
from eventpose.geometry import (
    axis_angle_to_quaternion,
    pixel_rays,
    project,
    quaternion_to_matrix,
    sensor_reach,
)
from eventpose.types import Calibration, EventArray

#: the largest view rotation (deg) an augmentation may draw
MAX_ROTATE_DEG = 45.0


#: the strengths that take a number or a [low, high] range drawn per window (module docstring)
RANGED = ("noise_events", "hot_pixels", "hot_pixel_events")


@dataclass(frozen=True)
class Augmentation:
    """The parameters of :func:`augment_windows` (module docstring); the defaults do nothing.
    A ranged strength (:data:`RANGED`) given as a list is held as a tuple ``(low, high)``."""

    fraction_min: float = 1.0
    drop_max: float = 0.0
    duration_jitter: float = 0.0
    noise_events: float | tuple[float, float] = 0.0
    hot_pixels: int | tuple[int, int] = 0
    hot_pixel_events: int | tuple[int, int] = 3
    rotate_deg: float = 0.0

    def __post_init__(self) -> None:
        for name in RANGED:
            value = getattr(self, name)
            if isinstance(value, (list, tuple)):
                object.__setattr__(self, name, tuple(value))
        checks = (("fraction_min", 0.0 < self.fraction_min <= 1.0, "in (0, 1]"),
                  ("drop_max", 0.0 <= self.drop_max < 1.0, "in [0, 1)"),
                  ("duration_jitter", 0.0 <= self.duration_jitter < 1.0, "in [0, 1)"),
                  ("rotate_deg", isinstance(self.rotate_deg, numbers.Real) and not isinstance(self.rotate_deg, bool)
                   and 0.0 <= self.rotate_deg <= MAX_ROTATE_DEG, f"a number in [0, {MAX_ROTATE_DEG:g}] (degrees)"))
        for name, ok, rule in checks:
            if not ok:
                raise InputError(f"augment.{name} must be {rule}", path="config", value=getattr(self, name))
        for name, low, kind in (("noise_events", 0, numbers.Real), ("hot_pixels", 0, numbers.Integral),
                                ("hot_pixel_events", 1, numbers.Integral)):
            _check_strength(name, getattr(self, name), low, kind)

    @property
    def active(self) -> bool:
        """Whether any augmentation is on."""
        return self != Augmentation()

    @classmethod
    def from_dict(cls, d: dict | None) -> "Augmentation":
        """From a config table; an unknown key is an InputError naming the known ones."""
        d = dict(d or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise InputError(f"unknown augmentation {unknown[0]!r}; known: {', '.join(sorted(known))}", path="config")
        return cls(**d)

    def to_dict(self) -> dict:
        return asdict(self)


def _check_strength(name: str, value, low: float, kind: type) -> None:
    """A strength ``value``: a ``kind`` number >= ``low``, or a (low, high) pair of them with low <= high."""
    what = "an integer" if kind is numbers.Integral else "a number"
    pair = value if isinstance(value, tuple) else None
    items = pair if pair is not None else (value,)
    ok = (len(items) == 2 if pair is not None else True) and all(
        isinstance(v, kind) and not isinstance(v, bool) and np.isfinite(v) and v >= low for v in items)
    if ok and pair is not None:
        ok = pair[0] <= pair[1]
    if not ok:
        shown = list(pair) if pair is not None else value
        raise InputError(f"augment.{name} must be {what} >= {low:g}, or a [low, high] pair of them with low <= high",
                         path="config", value=shown)


def _upper(strength) -> float:
    """The largest value a strength (a number or a (low, high) pair) may take."""
    return strength[1] if isinstance(strength, tuple) else strength


def _draw_integers(strength, num: int, rng: np.random.Generator):
    """A ranged integer strength per window: (num,) int64 uniform in low..high, or the fixed int
    itself (no draw)."""
    if isinstance(strength, tuple):
        return rng.integers(strength[0], strength[1] + 1, num)
    return strength


def draw_view_rotations(num: int, max_deg: float, rng: np.random.Generator) -> np.ndarray:
    """(num, 4) unit quaternions (x, y, z, w) of view rotations: rotation vectors uniform in the
    ball of radius ``max_deg`` degrees (direction uniform on the sphere, radius max * u^(1/3))."""
    direction = rng.normal(size=(num, 3))
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12)
    radius = np.deg2rad(max_deg) * np.cbrt(rng.uniform(0.0, 1.0, num))
    return axis_angle_to_quaternion(direction * radius[:, None])


def rotate_pixels(x: np.ndarray, y: np.ndarray, rotations: np.ndarray, calibration: Calibration,
                  shape: tuple[int, int], owner: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where a camera turned by ``rotations`` (N, 4) (one per event, camera frame: R' = R dR)
    sees the rays of pixels (``x``, ``y``) (N,): ``(x', y', inside)``, x', y' the nearest pixels
    (uint16) and ``inside`` (N,) bool those that land on the sensor ``shape`` (height, width).
    With ``owner`` (N,) ``rotations`` is (K, 4), one per window, and event i turns by
    ``rotations[owner[i]]``: the same pixels, with K matrices made in place of N."""
    height, width = shape
    rays = pixel_rays(calibration, shape)
    ray = rays[np.asarray(y, dtype=np.intp), np.asarray(x, dtype=np.intp)]
    matrices = quaternion_to_matrix(rotations)
    if owner is not None:
        matrices = matrices[owner]
    # a world ray seen as r by the camera is dR^T r in the turned one
    turned = np.einsum("nji,nj->ni", matrices, ray)
    u, v = project(turned, calibration)
    # rays beyond the sensor's widest one stay out: a distortion polynomial may fold them back in
    reach = sensor_reach(calibration, shape)
    z = np.where(turned[:, 2] > 0, turned[:, 2], 1.0)
    within = (turned[:, 0] ** 2 + turned[:, 1] ** 2) / (z * z) <= reach * (1.0 + 1e-9)
    xi, yi = np.rint(u), np.rint(v)
    inside = within & (xi >= 0) & (xi < width) & (yi >= 0) & (yi < height)  # NaN compares False
    xi, yi = np.where(inside, xi, 0), np.where(inside, yi, 0)
    return xi.astype(np.uint16), yi.astype(np.uint16), inside


def window_events(start: np.ndarray, stop: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(index, owner)``: the event indices of windows [start, stop) one after another, and for
    each the window it belongs to (int64, both).

    >>> [a.tolist() for a in window_events(np.array([2, 7]), np.array([4, 8]))]
    [[2, 3, 7], [0, 0, 1]]
    """
    counts = np.asarray(stop, dtype=np.int64) - np.asarray(start, dtype=np.int64)
    index = np.repeat(stop - np.cumsum(counts), counts) + np.arange(int(counts.sum()))
    return index.astype(np.int64), np.repeat(np.arange(len(counts)), counts)


def augment_windows(events: EventArray, windows: Windows, shape: tuple[int, int], augmentation: Augmentation,
                    rng: np.random.Generator, *, rotations: np.ndarray | None = None,
                    calibration: Calibration | None = None) -> tuple[EventArray, Windows]:
    """``(events', windows')``: the events that make each of ``windows`` under ``augmentation``,
    drawn from ``rng``; ``windows'`` index ``events'`` and keep ``t_end`` and ``label_index``.
    ``shape`` (height, width) bounds the noise and hot pixels. Neither input is modified.
    With ``augmentation.rotate_deg`` the caller passes the windows' view ``rotations`` (K, 4)
    (:func:`draw_view_rotations`; it changes their labels) and the sensor's ``calibration``."""
    height, width = shape
    if augmentation.rotate_deg > 0 and (rotations is None or calibration is None):
        raise ValueError("augment.rotate_deg needs the windows' rotations and the sensor's calibration")
    num = len(windows)
    start, stop = windows.start.copy(), windows.stop.copy()
    if augmentation.duration_jitter > 0 and num:
        duration = windows.t_end - windows.t_start
        scale = rng.uniform(1.0 - augmentation.duration_jitter, 1.0 + augmentation.duration_jitter, num)
        start = np.searchsorted(events.t, windows.t_end - duration * scale, side="right").astype(np.int64)
        start = np.minimum(start, stop)
    if augmentation.fraction_min < 1.0 and num:
        keep = np.floor(rng.uniform(augmentation.fraction_min, 1.0, num) * (stop - start) + 1e-9).astype(np.int64)
        start = stop - keep
    index, owner = window_events(start, stop)
    if augmentation.drop_max > 0 and len(index):
        p_drop = rng.uniform(0.0, augmentation.drop_max, num)[owner]
        kept = rng.random(len(index)) >= p_drop
        index, owner = index[kept], owner[kept]
    t, x, y, p = events.t[index], events.x[index], events.y[index], events.p[index]
    if rotations is not None and len(index):
        x, y, inside = rotate_pixels(x, y, np.asarray(rotations, dtype=np.float64), calibration, shape, owner)
        t, x, y, p, owner = t[inside], x[inside], y[inside], p[inside], owner[inside]
    extra = _extra_events(windows, (height, width), augmentation, rng)
    if extra is not None:
        et, ex, ey, ep, eo = extra
        t, x, y, p = (np.concatenate([a, b]) for a, b in ((t, et), (x, ex), (y, ey), (p, ep)))
        owner = np.concatenate([owner, eo])
    # window by window, in time order within each (stable: file order breaks ties, last wins)
    order = np.lexsort((t, owner))
    t, x, y, p, owner = t[order], x[order], y[order], p[order], owner[order]
    bounds = np.searchsorted(owner, np.arange(num + 1))
    out = EventArray(np.ascontiguousarray(t), np.ascontiguousarray(x), np.ascontiguousarray(y), np.ascontiguousarray(p))
    return out, Windows(bounds[:-1].astype(np.int64), bounds[1:].astype(np.int64), windows.t_start.copy(),
                        windows.t_end.copy(), windows.label_index.copy())


def _extra_events(windows: Windows, shape: tuple[int, int], augmentation: Augmentation, rng: np.random.Generator):
    """Noise and hot-pixel events (t, x, y, p, owner) inside each window's span, or None."""
    height, width = shape
    num = len(windows)
    parts = []
    if _upper(augmentation.noise_events) > 0 and num:
        if isinstance(augmentation.noise_events, tuple):
            n = rng.poisson(rng.uniform(*augmentation.noise_events, num))
        else:
            n = rng.poisson(augmentation.noise_events, num)
        owner = np.repeat(np.arange(num), n)
        parts.append((owner, rng.integers(0, width, len(owner)), rng.integers(0, height, len(owner)),
                      rng.choice(np.array([-1, 1], dtype=np.int8), len(owner))))
    if _upper(augmentation.hot_pixels) > 0 and num:
        owner = np.repeat(np.arange(num), _draw_integers(augmentation.hot_pixels, num, rng))
        px, py = rng.integers(0, width, len(owner)), rng.integers(0, height, len(owner))
        pol = rng.choice(np.array([-1, 1], dtype=np.int8), len(owner))
        reps = _draw_integers(augmentation.hot_pixel_events, num, rng)
        if not np.isscalar(reps):
            reps = reps[owner]  # a window's count, for each of its hot pixels
        parts.append((np.repeat(owner, reps), np.repeat(px, reps), np.repeat(py, reps), np.repeat(pol, reps)))
    if not parts:
        return None
    owner = np.concatenate([a[0] for a in parts])
    t0, t1 = windows.t_start[owner], windows.t_end[owner]
    t = t0 + (t1 - t0) * rng.uniform(0.0, 1.0, len(owner))
    t = np.where(t > t0, t, t1)  # inside (t_start, t_end]
    return (t.astype(np.float64), np.concatenate([a[1] for a in parts]).astype(np.uint16),
            np.concatenate([a[2] for a in parts]).astype(np.uint16), np.concatenate([a[3] for a in parts]).astype(np.int8),
            owner)


# ------------------------------------------------------------------------------ speed
@dataclass(frozen=True)
class SpeedAugmentation:
    """Speed augmentation (config ``data.speed_min``, ``data.speed_max``, apart from
    :class:`Augmentation`): each window is shown as if the camera moved ``s`` times as fast, ``s``
    drawn per window log-uniform in [speed_min, speed_max] (both 1: off, the default). ``window``
    is the run's window kind (``data.window``), which decides what a factor does
    (:func:`speed_windows`)."""

    speed_min: float = 1.0
    speed_max: float = 1.0
    window: str = "time"

    def __post_init__(self) -> None:
        if not (self.speed_min > 0 and self.speed_max > 0):
            raise InputError("data.speed_min and data.speed_max must be positive", path="config",
                             value=f"{self.speed_min} {self.speed_max}")
        if self.speed_min > self.speed_max:
            raise InputError("data.speed_min must be at most data.speed_max", path="config",
                             value=f"{self.speed_min} > {self.speed_max}")
        if self.window not in ("time", "count"):
            raise InputError("data.window must be time or count", path="config", value=self.window)

    @property
    def active(self) -> bool:
        """Whether any factor other than 1 can be drawn."""
        return not (self.speed_min == 1.0 and self.speed_max == 1.0)

    def draw(self, num: int, rng: np.random.Generator) -> np.ndarray:
        """(num,) float64 factors, log-uniform in [speed_min, speed_max], from ``rng``."""
        lo, hi = np.log(self.speed_min), np.log(self.speed_max)
        return np.exp(rng.uniform(lo, hi, num)) if hi > lo else np.full(num, self.speed_min)


def speed_windows(events: EventArray, windows: Windows, factors: np.ndarray, *,
                  window: str = "time") -> tuple[EventArray, Windows]:
    """``(events', windows')``: each of ``windows`` as motion ``factors`` (K,) times as fast.

    Time windows (``window="time"``, a window spans d = t_end - t_start s): the events of the
    span s d before t_end (clipped to the stream's start), their times compressed by 1/s about
    t_end, t' = t_end - (t_end - t) / s, so they fill the window's own span (t_start, t_end] again:
    s > 1 brings more motion into the window, s < 1 less. Count windows (``window="count"``): the
    same events, only their times (and t_start) compressed, t_start' = t_end - d / s, which
    changes only the representations that use time. In both, ``t_end`` and ``label_index`` are
    kept: the label does not change. ``windows'`` index ``events'``; neither input is modified.

    >>> ev = EventArray.from_columns(np.array([0.2, 0.4, 0.6, 0.8, 1.0]), np.arange(5), np.zeros(5), np.ones(5))
    >>> w = Windows(np.array([3]), np.array([5]), np.array([0.6]), np.array([1.0]), np.array([7]))
    >>> out, ow = speed_windows(ev, w, np.array([2.0]))
    >>> out.t.tolist(), ow.t_start.tolist(), ow.t_end.tolist(), ow.label_index.tolist()
    ([0.6, 0.7, 0.8, 0.9, 1.0], [0.6], [1.0], [7])
    """
    factors = np.asarray(factors, dtype=np.float64).reshape(-1)
    if len(factors) != len(windows):
        raise ValueError(f"{len(factors)} speed factors for {len(windows)} windows")
    if np.any(~(factors > 0)):
        raise ValueError("speed factors must be positive")
    stop = windows.stop.copy()
    span = windows.t_end - windows.t_start
    if window == "time":
        start = np.searchsorted(events.t, windows.t_end - factors * span, side="right").astype(np.int64)
        start = np.minimum(start, stop)
        t_start = windows.t_start.copy()
    elif window == "count":
        start = windows.start.copy()
        t_start = windows.t_end - span / factors
    else:
        raise ValueError(f"window must be time or count ({window!r})")
    counts = stop - start
    index, owner = window_events(start, stop)
    t_end = windows.t_end[owner]
    t = t_end - (t_end - events.t[index]) / factors[owner]
    bounds = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    out = EventArray(np.ascontiguousarray(t), events.x[index], events.y[index], events.p[index])
    return out, Windows(bounds[:-1], bounds[1:], t_start, windows.t_end.copy(), windows.label_index.copy())
