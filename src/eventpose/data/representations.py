"""Event representations: pure functions from (events, windows) to arrays, vectorised over windows.

Every representation takes the same input — an :class:`~eventpose.types.EventArray`, a
:class:`~eventpose.data.windows.Windows` and the sensor ``(height, width)`` — and returns float32
``(K, C, H, W)`` (``(K, H, W)`` for the paper's one-channel image via :func:`polarity_image`),
or, for the point representation (:func:`event_points`, kind "points"), ``(K, C, N)``: N events
of each window as a point set. :func:`sample_size` says which: ``(H, W)`` or ``(N,)``.
No Python loop runs per window: the events of all windows are gathered with one index
computation and scattered into the output at once.

"Last event wins" relies on numpy's sequential order of integer-array assignment for a
one-dimensional contiguous target (``out[idx] = v`` with repeated ``idx`` keeps the last ``v``);
the test suite checks this against a per-event reference loop.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from eventpose.data.windows import Windows
from eventpose.errors import InputError
from eventpose.types import EventArray

#: codes of :func:`polarity_codes`; the paper's image is code / 2
CODE_NEGATIVE, CODE_NONE, CODE_POSITIVE = 0, 1, 2


#: a chunk of windows holds at most this many events / windows, so temporaries stay in cache
CHUNK_EVENTS = 1 << 20
CHUNK_WINDOWS = 256


def _window_chunks(windows: Windows):
    """Slices of consecutive windows, each with at most CHUNK_EVENTS events and CHUNK_WINDOWS
    windows (a single window may exceed CHUNK_EVENTS on its own)."""
    lengths = windows.stop - windows.start
    ends = np.cumsum(lengths)
    i, num = 0, len(windows)
    while i < num:
        base = ends[i - 1] if i else 0
        j = int(np.searchsorted(ends, base + CHUNK_EVENTS, side="right"))
        j = min(max(j, i + 1), i + CHUNK_WINDOWS, num)
        yield slice(i, j)
        i = j


@dataclass(frozen=True)
class _Gathered:
    """The events of a chunk of windows: columns, the window of each event (0-based within the
    chunk, int32), and each event's pixel index y * W + x (int32)."""

    t: np.ndarray
    p: np.ndarray
    window: np.ndarray
    pixel: np.ndarray


def _gather(events: EventArray, windows: Windows, shape: tuple[int, int]) -> _Gathered:
    """The events of ``windows`` in window order; views when the windows are back to back."""
    height, width = shape
    lengths = windows.stop - windows.start
    window = np.repeat(np.arange(len(windows), dtype=np.int32), lengths)
    if len(windows) and np.array_equal(windows.start[1:], windows.stop[:-1]):
        index = slice(int(windows.start[0]), int(windows.stop[-1]))
    else:
        offsets = np.cumsum(lengths) - lengths
        index = np.arange(int(lengths.sum()), dtype=np.int64) + np.repeat(windows.start - offsets, lengths)
    x, y = events.x[index], events.y[index]
    if len(x) and (int(x.max()) >= width or int(y.max()) >= height):
        raise ValueError(f"events fall outside the {width} x {height} sensor (x max {int(x.max())}, y max {int(y.max())})")
    pixel = y.astype(np.int32) * np.int32(width)
    pixel += x
    return _Gathered(events.t[index], events.p[index], window, pixel)


def _per_chunk(kernel, events, windows, shape, channels, dtype, fill, **options) -> np.ndarray:
    """Run ``kernel(gathered, chunk_windows, out_chunk_flat, shape, **options)`` over window
    chunks, filling a (K, channels, H, W) output initialised to ``fill``."""
    height, width = shape
    out = np.full((len(windows), channels, height, width), fill, dtype=dtype)
    for chunk in _window_chunks(windows):
        sub = windows.take(chunk)
        kernel(_gather(events, sub, shape), sub, out[chunk].reshape(-1), shape, **options)
    return out


def _codes_kernel(g: _Gathered, windows: Windows, out: np.ndarray, shape) -> None:
    hw = shape[0] * shape[1]
    flat = g.window * np.int32(hw)
    flat += g.pixel
    # polarity -1 / +1 as uint8 is 255 / 1; adding 1 (mod 256) gives the codes 0 / 2
    out[flat] = g.p.view(np.uint8) + np.uint8(1)


def polarity_codes(events: EventArray, windows: Windows, shape: tuple[int, int]) -> np.ndarray:
    """The paper's event image as uint8 codes (K, H, W): 0 negative, 1 no event, 2 positive,
    decided by the last event (greatest index) at each pixel. A compact store: 1 byte a pixel."""
    out = _per_chunk(_codes_kernel, events, windows, shape, 1, np.uint8, CODE_NONE)
    return out[:, 0]


def codes_to_image(codes: np.ndarray) -> np.ndarray:
    """uint8 codes (*) -> float32 image values in {0, 0.5, 1}."""
    return codes.astype(np.float32) * np.float32(0.5)


def _image_kernel(g: _Gathered, windows: Windows, out: np.ndarray, shape) -> None:
    hw = shape[0] * shape[1]
    flat = g.window * np.int32(hw)
    flat += g.pixel
    out[flat] = _POLARITY_VALUE[g.p.view(np.uint8)]  # -1 (255 as uint8) -> 0, +1 -> 1


#: the image value of a polarity, indexed by the polarity's byte (+1 -> 1, -1 -> 255)
_POLARITY_VALUE = np.zeros(256, dtype=np.float32)
_POLARITY_VALUE[1] = 1.0


def polarity_image(events: EventArray, windows: Windows, shape: tuple[int, int]) -> np.ndarray:
    """The paper's event image (K, H, W) float32: 1 where the last event at a pixel was positive,
    0 where it was negative, 0.5 where no event fell. Written directly (not through the codes),
    so the float output is filled and scattered once.

    >>> from eventpose.data.windows import Windows
    >>> ev = EventArray.from_columns([0.1, 0.2, 0.3], [0, 0, 1], [0, 0, 0], [1, 0, 1])
    >>> polarity_image(ev, Windows(np.array([0]), np.array([3]), np.zeros(1), np.ones(1), np.array([1])), (1, 3)).tolist()
    [[[0.0, 1.0, 0.5]]]
    """
    return _per_chunk(_image_kernel, events, windows, shape, 1, np.float32, 0.5)[:, 0]


def _two_channel_index(g: _Gathered, shape) -> np.ndarray:
    """Flat index into a chunk's (k, 2, H, W) output: channel 0 positive, 1 negative."""
    hw = shape[0] * shape[1]
    flat = g.window * np.int32(2 * hw)
    flat += g.pixel
    flat += (g.p < 0).astype(np.int32) * np.int32(hw)
    return flat


def _counts_kernel(g: _Gathered, windows: Windows, out: np.ndarray, shape) -> None:
    # np.add.at with an array of weights is fast in numpy 2 and touches only the events' pixels
    np.add.at(out, _two_channel_index(g, shape), np.ones(len(g.t), dtype=np.float32))


def event_counts(events: EventArray, windows: Windows, shape: tuple[int, int]) -> np.ndarray:
    """Two-channel event counts (K, 2, H, W) float32: channel 0 positive, channel 1 negative."""
    return _per_chunk(_counts_kernel, events, windows, shape, 2, np.float32, 0.0)


def _time_surface_kernel(g: _Gathered, windows: Windows, out: np.ndarray, shape, tau_s) -> None:
    t_end = windows.t_end[g.window]
    tau = np.maximum(windows.t_end - windows.t_start, 1e-9)[g.window] if tau_s is None else tau_s
    # times are non-decreasing, so the last write at a pixel is its latest event
    out[_two_channel_index(g, shape)] = np.exp(-(t_end - g.t) / tau).astype(np.float32)


def time_surface(events: EventArray, windows: Windows, shape: tuple[int, int], *, tau_s: float | None = None) -> np.ndarray:
    """Exponentially decaying time surface (K, 2, H, W) float32 per polarity (0 positive, 1
    negative): exp(-(t_end - t_last) / tau) at pixels with an event, 0 elsewhere. ``tau_s``
    defaults to each window's own duration, so the surface does not depend on the window length."""
    if tau_s is not None and tau_s <= 0:
        raise ValueError(f"tau_s must be positive ({tau_s})")
    return _per_chunk(_time_surface_kernel, events, windows, shape, 2, np.float32, 0.0, tau_s=tau_s)


def _voxel_kernel(g: _Gathered, windows: Windows, out: np.ndarray, shape, num_bins) -> None:
    hw = shape[0] * shape[1]
    span = np.maximum(windows.t_end - windows.t_start, 1e-12)
    tn = (g.t - windows.t_start[g.window]) / span[g.window] * (num_bins - 1)
    np.clip(tn, 0.0, num_bins - 1, out=tn)
    lower = tn.astype(np.int32)
    frac = tn - lower
    upper = np.minimum(lower + 1, num_bins - 1)
    p = g.p.astype(np.float32)
    frac = frac.astype(np.float32)
    base = g.window * np.int32(num_bins * hw) + g.pixel
    np.add.at(out, base + lower * np.int32(hw), p * (1.0 - frac))
    np.add.at(out, base + upper * np.int32(hw), p * frac)


def voxel_grid(events: EventArray, windows: Windows, shape: tuple[int, int], *, num_bins: int = 5) -> np.ndarray:
    """Voxel grid (K, B, H, W) float32: each event adds its polarity (+-1) to the two time bins
    nearest its normalised time (B - 1) (t - t_start) / (t_end - t_start), linearly weighted."""
    if num_bins < 1:
        raise ValueError(f"num_bins must be >= 1 ({num_bins})")
    return _per_chunk(_voxel_kernel, events, windows, shape, num_bins, np.float32, 0.0, num_bins=num_bins)


#: the feature rows of :func:`event_points`, in order (the last only with ``polarity``)
POINT_FEATURES = ("x", "y", "t", "p")
#: points per window of :func:`event_points` unless told
DEFAULT_NUM_POINTS = 1024


def _mix64(v: np.ndarray) -> np.ndarray:
    """splitmix64's finaliser on uint64 (wrapping arithmetic): a fast, well-mixed hash."""
    v = (v ^ (v >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    v = (v ^ (v >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return v ^ (v >> np.uint64(31))


def _points_kernel(g: _Gathered, windows: Windows, out: np.ndarray, shape, num_points, polarity, seed) -> None:
    """Fill ``out`` (k, C, N) with the sampled points of a chunk of windows (see event_points)."""
    height, width = shape
    lengths = (windows.stop - windows.start).astype(np.int64)
    first = np.cumsum(lengths) - lengths  # each window's first event in the chunk
    index = np.zeros((len(windows), num_points), dtype=np.int64)
    many = lengths >= num_points
    if many.any():
        # the N events of least key, the key hashed from the seed, the window's end and the offset
        offset = np.arange(len(g.t), dtype=np.int64) - first[g.window]
        salt = _mix64(windows.t_end.astype(np.float64).view(np.uint64) ^ _mix64(np.array([seed % 2**64], dtype=np.uint64)))
        with np.errstate(over="ignore"):
            key = _mix64(salt[g.window] + offset.astype(np.uint64))
        # by window, then by key (its top 40 bits; a tie keeps the offsets' order): one stable sort
        order = np.argsort((g.window.astype(np.uint64) << np.uint64(40)) | (key >> np.uint64(24)), kind="stable")
        rank = np.arange(len(order), dtype=np.int64) - first[g.window[order]]
        chosen = order[(rank < num_points) & many[g.window[order]]]
        index[many] = np.sort(chosen.reshape(-1, num_points), axis=1)  # back in time order
    few = (lengths > 0) & ~many
    if few.any():  # every event, each floor(N / n) or ceil(N / n) times, in time order
        j = np.arange(num_points, dtype=np.int64)
        index[few] = first[few, None] + (j[None] * lengths[few, None]) // num_points
    has = lengths > 0
    pick = index[has]
    w = np.flatnonzero(has)
    span = np.maximum(windows.t_end - windows.t_start, 1e-12)
    pixel = g.pixel[pick]
    out[has, 0] = (pixel % width) / np.float32(width)
    out[has, 1] = (pixel // width) / np.float32(height)
    out[has, 2] = np.clip((g.t[pick] - windows.t_start[w, None]) / span[w, None], 0.0, 1.0)
    if polarity:
        out[has, 3] = g.p[pick]


def event_points(events: EventArray, windows: Windows, shape: tuple[int, int], *, num_points: int = DEFAULT_NUM_POINTS,
                 polarity: bool = True, seed: int = 0) -> np.ndarray:
    """Each window's events as a point set: float32 (K, C, N), N = ``num_points``, channels
    first (a Conv1d's layout) with the rows x / W, y / H (in [0, 1)), (t - t_start) /
    (t_end - t_start) (in [0, 1]) and, with ``polarity``, the polarity (-1 or +1): C = 4, else 3.

    The rule, the same in every path (dataset, streaming, export check):

    - a window of n >= N events keeps N of them drawn uniformly without replacement: the N whose
      hash of (``seed``, the window's ``t_end`` bits, the event's offset in the window) is least,
      so a window gives the same points however the stream was chunked or batched, and another
      ``seed`` gives another draw;
    - a window of 0 < n < N events repeats them: point j is event floor(j n / N), so each event
      appears floor(N / n) or ceil(N / n) times;
    - an empty window gives N points at the sensor's centre (x = y = 0.5), t = 0.5, polarity 0;
    - the points keep the events' time order (so the first N / M points are the window's first
      M-th in time).

    >>> from eventpose.data.windows import Windows
    >>> ev = EventArray.from_columns([0.25, 0.5], [1, 3], [0, 1], [1, 0])
    >>> w = Windows(np.array([0, 2]), np.array([2, 2]), np.zeros(2), np.ones(2), np.array([1, 2]))
    >>> event_points(ev, w, (2, 4), num_points=4)[0].tolist()
    [[0.25, 0.25, 0.75, 0.75], [0.0, 0.0, 0.5, 0.5], [0.25, 0.25, 0.5, 0.5], [1.0, 1.0, -1.0, -1.0]]
    >>> event_points(ev, w, (2, 4), num_points=2)[1, :, 0].tolist()
    [0.5, 0.5, 0.5, 0.0]
    """
    num_points = int(num_points)
    if num_points < 1:
        raise ValueError(f"num_points must be >= 1 ({num_points})")
    channels = 4 if polarity else 3
    out = np.full((len(windows), channels, num_points), 0.5, dtype=np.float32)
    if polarity:
        out[:, 3] = 0.0
    for chunk in _window_chunks(windows):
        sub = windows.take(chunk)
        _points_kernel(_gather(events, sub, shape), sub, out[chunk], shape, num_points, polarity, int(seed))
    return out


@dataclass(frozen=True)
class Representation:
    """A named representation: the function, how many channels it yields for given options, and
    its kind: "image" ((K, C, H, W) at the sensor's size) or "points" ((K, C, N))."""

    name: str
    function: Callable[..., np.ndarray]
    channels: Callable[..., int]
    description: str
    kind: str = "image"


def _polarity_nchw(events, windows, shape):
    return polarity_image(events, windows, shape)[:, None]


REPRESENTATIONS: dict[str, Representation] = {
    "polarity": Representation("polarity", _polarity_nchw, lambda **kw: 1,
                               "the paper's image: last polarity per pixel, 0 / 0.5 / 1"),
    "counts": Representation("counts", event_counts, lambda **kw: 2, "positive and negative event counts"),
    "time-surface": Representation("time-surface", time_surface, lambda **kw: 2,
                                   "exponentially decaying time of the last event, per polarity"),
    "voxel": Representation("voxel", voxel_grid, lambda num_bins=5, **kw: int(num_bins),
                            "polarity summed into B time bins, bilinear in time"),
    "points": Representation("points", event_points, lambda polarity=True, **kw: 4 if polarity else 3,
                             "N events per window as a point set (x, y, t[, p]), sampled reproducibly",
                             kind="points"),
}


def get_representation(name: str) -> Representation:
    try:
        return REPRESENTATIONS[name]
    except KeyError:
        raise ValueError(f"unknown representation {name!r}; known: {', '.join(sorted(REPRESENTATIONS))}") from None


def represent(name: str, events: EventArray, windows: Windows, shape: tuple[int, int], **options) -> np.ndarray:
    """Representation ``name`` of ``windows`` as float32 (K, C, *sample_size(name, shape, ...)):
    (K, C, H, W) for an image, (K, C, N) for a point set."""
    return get_representation(name).function(events, windows, shape, **options)


def is_point_representation(name: str) -> bool:
    """Whether ``name`` yields point sets (K, C, N) rather than images (K, C, H, W)."""
    return get_representation(name).kind == "points"


def draw_options(name: str, options: dict, draws: int) -> list[dict]:
    """The representation options of ``draws`` independent point draws of each window: draw d
    samples with ``seed`` = the options' seed (0 when unset) + d, so the first draw is the
    single-draw path's points. ValueError for ``draws`` < 1, or > 1 with an image
    representation (an image uses every event: there is nothing to redraw).

    >>> [o["seed"] for o in draw_options("points", {"num_points": 64, "seed": 5}, 3)]
    [5, 6, 7]
    """
    if int(draws) != draws or draws < 1:
        raise InputError("point draws must be a positive integer", value=draws)
    if draws > 1 and not is_point_representation(name):
        raise InputError(f"point draws are for a point model; the {name!r} representation is an image of every event")
    seed = int(options.get("seed", 0))
    return [{**options, "seed": seed + d} for d in range(int(draws))] if is_point_representation(name) else [options]


def sample_size(name: str, shape: tuple[int, int], **options) -> tuple[int, ...]:
    """The trailing shape of one sample of ``name`` for a sensor of ``shape`` (H, W): ``(H, W)``
    for an image, ``(num_points,)`` for a point set.

    >>> sample_size("polarity", (180, 240)), sample_size("points", (180, 240), num_points=512)
    ((180, 240), (512,))
    """
    if is_point_representation(name):
        return (int(options.get("num_points", DEFAULT_NUM_POINTS)),)
    return tuple(int(v) for v in shape)


def num_channels(name: str, **options) -> int:
    """Channels C of representation ``name`` with these options."""
    return get_representation(name).channels(**options)
