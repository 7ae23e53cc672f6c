"""Benchmark: event images for a whole sequence, every representation, against a per-window loop.

The sequence is synthetic but shaped like a real one: ``num_events`` events (20 M) over
``duration_s`` (60 s) with ground truth at 200 Hz (12,000 windows of about 1,700 events), the
events clustered along a few moving, rotating lines (edges), about a pixel either side, the
leading side positive, plus 5 % uniform noise: so a window touches a few thousand pixels, many
of them several times, as a real one does (uniform random pixels would flatter neither method).

Each representation of :mod:`eventpose.data.representations` (``polarity_codes``, the stored uint8 form
of the paper's image, ``polarity_image``, ``event_counts``, ``time_surface``, ``voxel_grid``) is
timed against the straightforward reference: a Python loop over windows that slices each
window's events and makes its image with numpy fancy assignment (``np.add.at`` for sums). Both
make the whole sequence's images, in calls of ``batch_windows`` windows (float images of all
12,000 windows would be 2-10 GB; the uint8 codes of the whole sequence, 0.5 GB, are made in one
call, as the training data set does); allocating the output is part of the timed work. Both
results are checked equal on the first windows before anything is timed.

The view rotation row times the training step that turns each window's events by its own
rotation (:func:`eventpose.data.augment.rotate_pixels`, DAVIS240C lens, 2 deg, batches of 32
windows as a training step draws them) with one rotation matrix a window gathered onto its
events, against one matrix made for every event (the code before 81a3e24); both are checked
equal pixel for pixel first.

    python -m benchmarks --only images
"""

from __future__ import annotations

import numpy as np

from benchmarks.common import Row, time_call
from eventpose.data import representations as rep
from eventpose.data.augment import draw_view_rotations, rotate_pixels, window_events
from eventpose.data.windows import Windows, windows_between_stamps
from eventpose.types import EventArray

SHAPE = (180, 240)
#: the issue's target for the paper's image
TARGET_EVENTS_PER_S = 30e6


# ------------------------------------------------------------------------------ the sequence
def synthetic_events(num_events: int = 20_000_000, duration_s: float = 60.0, *, shape: tuple[int, int] = SHAPE,
                     num_lines: int = 4, noise_fraction: float = 0.05, seed: int = 0,
                     chunk_events: int = 1 << 20) -> EventArray:
    """Events along ``num_lines`` moving, rotating line segments (edges) over (0, duration_s].

    Times lie in [0, duration_s], the first at 0 and the last at duration_s. Each event picks a line, a point along it (half-length 50 px) and a Gaussian offset across it
    (1 px); its polarity is the side of the line it fell on (10 % flipped); ``noise_fraction`` of
    the events fall anywhere. Times are sorted; made in chunks so the peak stays near the result.
    """
    height, width = shape
    rng = np.random.default_rng(seed)
    cx0 = rng.uniform(0.35, 0.65, num_lines) * width
    cy0 = rng.uniform(0.35, 0.65, num_lines) * height
    amp_x, amp_y = rng.uniform(0.05, 0.12, num_lines) * width, rng.uniform(0.05, 0.12, num_lines) * height
    freq = rng.uniform(0.2, 1.5, (2, num_lines))
    phase = rng.uniform(0, 2 * np.pi, (3, num_lines))
    spin = rng.uniform(-1.0, 1.0, num_lines)
    half_length = 0.21 * width
    t_out = np.empty(num_events)
    x_out = np.empty(num_events, dtype=np.uint16)
    y_out = np.empty(num_events, dtype=np.uint16)
    p_out = np.empty(num_events, dtype=np.int8)
    num_chunks = max(1, -(-num_events // chunk_events))
    bounds = np.linspace(0, num_events, num_chunks + 1).astype(np.int64)
    for c in range(num_chunks):
        a, b = int(bounds[c]), int(bounds[c + 1])
        n = b - a
        t = np.sort(rng.uniform(c * duration_s / num_chunks, (c + 1) * duration_s / num_chunks, n))
        line = rng.integers(0, num_lines, n)
        cx = cx0[line] + amp_x[line] * np.sin(freq[0, line] * t + phase[0, line])
        cy = cy0[line] + amp_y[line] * np.cos(freq[1, line] * t + phase[1, line])
        angle = phase[2, line] + spin[line] * t
        along = rng.uniform(-half_length, half_length, n)
        across = rng.normal(0.0, 1.0, n)
        cos, sin = np.cos(angle), np.sin(angle)
        x = cx + along * cos - across * sin
        y = cy + along * sin + across * cos
        p = np.where(across > 0, 1, -1) * np.where(rng.random(n) < 0.1, -1, 1)
        noise = rng.random(n) < noise_fraction
        x[noise] = rng.uniform(0, width, int(noise.sum()))
        y[noise] = rng.uniform(0, height, int(noise.sum()))
        t_out[a:b] = t
        x_out[a:b] = np.clip(np.rint(x), 0, width - 1)
        y_out[a:b] = np.clip(np.rint(y), 0, height - 1)
        p_out[a:b] = p
    # the first and last events at the ends, so all duration * rate windows exist (the first event,
    # at t = 0, belongs to none of them: windows are open on the left)
    t_out[0], t_out[-1] = 0.0, duration_s
    return EventArray(t_out, x_out, y_out, p_out)


def synthetic_windows(events: EventArray, duration_s: float, rate_hz: float = 200.0) -> Windows:
    """The paper's windows between ground-truth stamps k / rate_hz over [0, duration_s]."""
    stamps = np.arange(int(round(duration_s * rate_hz)) + 1) / rate_hz
    return windows_between_stamps(events.t, stamps)


# ------------------------------------------------------------------------- the reference loops
def _loop(events: EventArray, windows: Windows, shape, channels: int, dtype, fill, draw) -> np.ndarray:
    """out (K, channels, H, W) filled with ``fill``; ``draw(image (C, H, W), k, a, b)`` per window."""
    out = np.full((len(windows), channels, *shape), fill, dtype=dtype)
    for k in range(len(windows)):
        draw(out[k], k, int(windows.start[k]), int(windows.stop[k]))
    return out


def loop_polarity_codes(events: EventArray, windows: Windows, shape) -> np.ndarray:
    """(K, H, W) uint8 codes, one window at a time: ``image[y, x] = code`` (last event wins)."""
    x, y, p = events.x, events.y, events.p

    def draw(image, k, a, b):
        image[0][y[a:b], x[a:b]] = np.where(p[a:b] > 0, rep.CODE_POSITIVE, rep.CODE_NEGATIVE).astype(np.uint8)

    return _loop(events, windows, shape, 1, np.uint8, rep.CODE_NONE, draw)[:, 0]


def loop_polarity_image(events: EventArray, windows: Windows, shape) -> np.ndarray:
    """(K, H, W) float32 paper's image, one window at a time."""
    x, y, p = events.x, events.y, events.p

    def draw(image, k, a, b):
        image[0][y[a:b], x[a:b]] = (p[a:b] > 0).astype(np.float32)

    return _loop(events, windows, shape, 1, np.float32, 0.5, draw)[:, 0]


def loop_event_counts(events: EventArray, windows: Windows, shape) -> np.ndarray:
    """(K, 2, H, W) float32 counts (0 positive, 1 negative), one window at a time."""
    x, y, p = events.x, events.y, events.p

    def draw(image, k, a, b):
        np.add.at(image, ((p[a:b] < 0).astype(np.intp), y[a:b], x[a:b]), np.float32(1))

    return _loop(events, windows, shape, 2, np.float32, 0.0, draw)


def loop_time_surface(events: EventArray, windows: Windows, shape) -> np.ndarray:
    """(K, 2, H, W) float32 time surface with tau = the window's duration, one window at a time."""
    t, x, y, p = events.t, events.x, events.y, events.p

    def draw(image, k, a, b):
        t_end = windows.t_end[k]
        tau = max(t_end - windows.t_start[k], 1e-9)
        image[(p[a:b] < 0).astype(np.intp), y[a:b], x[a:b]] = np.exp(-(t_end - t[a:b]) / tau).astype(np.float32)

    return _loop(events, windows, shape, 2, np.float32, 0.0, draw)


def loop_voxel_grid(events: EventArray, windows: Windows, shape, num_bins: int = 5) -> np.ndarray:
    """(K, B, H, W) float32 voxel grid, one window at a time."""
    t, x, y, p = events.t, events.x, events.y, events.p

    def draw(image, k, a, b):
        span = max(windows.t_end[k] - windows.t_start[k], 1e-12)
        tn = np.clip((t[a:b] - windows.t_start[k]) / span * (num_bins - 1), 0, num_bins - 1)
        lower = tn.astype(np.intp)
        frac = (tn - lower).astype(np.float32)
        upper = np.minimum(lower + 1, num_bins - 1)
        pol = p[a:b].astype(np.float32)
        np.add.at(image, (lower, y[a:b], x[a:b]), pol * (1 - frac))
        np.add.at(image, (upper, y[a:b], x[a:b]), pol * frac)

    return _loop(events, windows, shape, num_bins, np.float32, 0.0, draw)


#: name -> (eventpose function, reference loop, whole sequence in one call?)
CASES = {
    "polarity_codes": (rep.polarity_codes, loop_polarity_codes, True),
    "polarity_image": (rep.polarity_image, loop_polarity_image, False),
    "event_counts": (rep.event_counts, loop_event_counts, False),
    "time_surface": (rep.time_surface, loop_time_surface, False),
    "voxel_grid": (rep.voxel_grid, loop_voxel_grid, False),
}


def _batches(windows: Windows, batch_windows: int, whole: bool) -> list[Windows]:
    if whole:
        return [windows]
    return [windows.take(slice(i, i + batch_windows)) for i in range(0, len(windows), batch_windows)]


def check_equal(events: EventArray, windows: Windows, shape=SHAPE, num_windows: int = 64) -> None:
    """RuntimeError if eventpose and the reference loop disagree on the first ``num_windows`` windows."""
    sub = windows.take(slice(0, num_windows))
    for name, (fast, slow, _) in CASES.items():
        a, b = fast(events, sub, shape), slow(events, sub, shape)
        same = np.array_equal(a, b) if a.dtype == np.uint8 else np.allclose(a, b, atol=1e-5)
        if a.shape != b.shape or not same:
            raise RuntimeError(f"{name}: eventpose and the reference loop disagree on the first {num_windows} windows")


def bench_images(num_events: int = 20_000_000, duration_s: float = 60.0, *, repeats: int = 3,
                 batch_windows: int = 256, cases: tuple[str, ...] | None = None, seed: int = 0) -> list[Row]:
    """Rows: events/s of each representation against the per-window loop (see the module doc)."""
    events = synthetic_events(num_events, duration_s, seed=seed)
    windows = synthetic_windows(events, duration_s)
    check_equal(events, windows)
    total = int(windows.num_events.sum())
    touched = np.mean([len(np.unique(events.y[a:b].astype(np.int32) * SHAPE[1] + events.x[a:b]))
                       for a, b in zip(windows.start[:200], windows.stop[:200])])
    setup = (f"{total / 1e6:.1f} M events in {len(windows)} windows ({total / len(windows):.0f} events, "
             f"{touched:.0f} distinct pixels a window)")
    rows = []
    for name in cases or tuple(CASES):
        fast, slow, whole = CASES[name]
        batches = _batches(windows, batch_windows, whole)

        def run(fn):
            for w in batches:
                fn(events, w, SHAPE)

        ours = time_call(lambda: run(fast), repeats=repeats, warmup=1)
        loop = time_call(lambda: run(slow), repeats=repeats, warmup=0)
        ours_rate, loop_rate = total / ours.median_s, total / loop.median_s
        how = "the whole sequence in one call" if whole else f"calls of {batch_windows} windows"
        note = f"{setup}; {how}; eventpose {ours.spread()}, loop {loop.spread()}"
        if name in ("polarity_codes", "polarity_image"):
            gap = ours_rate / TARGET_EVENTS_PER_S
            note += (f"; target 30 M events/s {'met' if gap >= 1 else 'missed'} (x{gap:.2f} of it)")
        rows.append(Row(f"event images: {name}", ours_rate, "events/s", loop_rate, "per-window numpy loop",
                        note=note, extra={"windows_per_s": len(windows) / ours.median_s}))
    if cases is None:
        rows.append(bench_view_rotation(events, windows, repeats=repeats))
    return rows


def bench_view_rotation(events: EventArray, windows: Windows, *, batch_windows: int = 32, num_batches: int = 40,
                        repeats: int = 3, max_deg: float = 2.0, seed: int = 0) -> Row:
    """Events/s of the view rotation of ``num_batches`` training batches of ``batch_windows``
    windows drawn at random: one matrix a window (eventpose) against one an event (see the module doc)."""
    from eventpose.simulate.sequence import DAVIS240C_CALIBRATION

    rng = np.random.default_rng(seed)
    batches = []
    for _ in range(num_batches):
        w = windows.take(np.sort(rng.choice(len(windows), batch_windows, replace=False)))
        index, owner = window_events(w.start, w.stop)
        batches.append((events.x[index], events.y[index], owner, draw_view_rotations(batch_windows, max_deg, rng)))
    total = sum(len(b[2]) for b in batches)

    def per_window():
        return [rotate_pixels(x, y, q, DAVIS240C_CALIBRATION, SHAPE, owner) for x, y, owner, q in batches]

    def per_event():
        return [rotate_pixels(x, y, q[owner], DAVIS240C_CALIBRATION, SHAPE) for x, y, owner, q in batches]

    if not all(np.array_equal(a, b) for got, want in zip(per_window()[:4], per_event()[:4]) for a, b in zip(got, want)):
        raise RuntimeError("view rotation: one matrix a window and one an event disagree")
    ours = time_call(per_window, repeats=repeats, warmup=1)
    base = time_call(per_event, repeats=repeats, warmup=0)
    note = (f"{num_batches} batches of {batch_windows} windows drawn at random ({total / num_batches:.0f} events a "
            f"batch), rotations up to {max_deg:g} deg, DAVIS240C lens; one matrix a window {ours.spread()}, "
            f"one an event {base.spread()}; the same pixels")
    return Row("view rotation (augment, rotate_pixels)", total / ours.median_s, "events/s", total / base.median_s,
               "one rotation matrix an event (before 81a3e24)", note=note,
               extra={"batches_per_s": num_batches / ours.median_s})
