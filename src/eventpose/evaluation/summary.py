"""What `eventpose inspect` and `eventpose images` compute: a sequence's summary, a picture of a
few event images (OpenCV draws it), and all of its event images written to an .npz (numpy, no torch). A
sequence without ground truth (a camera's recording) is summarised and drawn as well: its
images are windows of a fixed duration."""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np

from eventpose.atomic import atomic_path, atomic_write_bytes, check_output
from eventpose.data.representations import num_channels, represent, sample_size
from eventpose.data.windows import (
    Windows,
    max_gap_s,
    select_fraction,
    sequence_windows,
    window_labels,
    windows_fixed_duration,
)
from eventpose.errors import InputError, require_extra
from eventpose.evaluation.motion import motion_statistics
from eventpose.evaluation.sensor import MAX_SAMPLE_EVENTS, middle_sample, sensor_figures
from eventpose.runs.checkpoint import DEFAULT_WINDOW_S
from eventpose.types import Sequence

__all__ = ["draw_event_images", "image_windows", "summarize_sequence", "write_images_npz"]


def summarize_sequence(seq: Sequence, *, motion: bool = True, sensor: bool = True,
                       sensor_max_events: int = MAX_SAMPLE_EVENTS) -> dict:
    """num_events, num_poses, t_start and t_end (of the events, s), width, height, num_windows,
    events_per_window (between the stamps: {"median", "p10", "p90"}, None without ground truth; the
    N a count window, ``data.window_events``, would start from), max_gap_s (largest gap between ground-truth stamps, s), event_rate_m_per_s (mean, millions of
    events per second); with ``motion`` and ground truth, "motion": the ground truth's
    :func:`eventpose.evaluation.motion.motion_statistics` (None without ground truth); with
    ``sensor``, "sensor": :func:`eventpose.evaluation.sensor.sensor_figures` of the events, all of
    them or, past ``sensor_max_events``, the middle ``sensor_max_events``
    (:func:`~eventpose.evaluation.sensor.middle_sample`), beside "sample" (which, in words),
    "sample_start" and "sample_stop" (the stretch's event indices)."""

    events = seq.events
    poses = seq.poses
    span = float(events.t[-1] - events.t[0]) if len(events) > 1 else 0.0
    windows = None if poses is None else sequence_windows(seq)
    counts = None if windows is None or not len(windows) else np.asarray(windows.stop) - np.asarray(windows.start)
    summary = {
        "name": seq.name,
        "num_events": int(len(events)),
        "num_poses": 0 if poses is None else int(len(poses)),
        "t_start": float(events.t[0]) if len(events) else None,
        "t_end": float(events.t[-1]) if len(events) else None,
        "width": int(seq.width),
        "height": int(seq.height),
        "num_windows": 0 if windows is None else int(len(windows)),
        "events_per_window": None if counts is None else {
            "median": float(np.median(counts)), "p10": float(np.percentile(counts, 10)),
            "p90": float(np.percentile(counts, 90))},
        "max_gap_s": max_gap_s(poses) if poses is not None and len(poses) > 1 else None,
        "event_rate_m_per_s": len(events) / span / 1e6 if span > 0 else None,
    }
    if motion:
        summary["motion"] = motion_statistics(poses) if poses is not None and len(poses) > 1 else None
    if sensor:
        start, stop = middle_sample(len(events), sensor_max_events)
        which = (f"all {len(events):,} events" if stop - start == len(events)
                 else f"the middle {stop - start:,} of {len(events):,} events")
        summary["sensor"] = {"sample": which, "sample_start": start, "sample_stop": stop,
                             **sensor_figures(events.slice(start, stop), seq.width, seq.height)}
    return summary


def image_windows(seq: Sequence, window_s: float | None = None, *, flag: str = "--window-ms") -> Windows:
    """The windows of ``seq``'s event images: between its ground-truth stamps
    (:func:`eventpose.data.windows.sequence_windows`), or, for a sequence without ground truth,
    consecutive windows of ``window_s`` seconds from its first event. InputError for a sequence
    without ground truth and no ``window_s`` (``flag``, the option that gives it, named), and for
    ``window_s`` beside ground truth (its windows are the stamps')."""
    if seq.poses is not None:
        if window_s is not None:
            raise InputError(f"{flag} cuts the windows of a sequence without ground truth; this one has ground truth "
                             "(its windows lie between its stamps)", path=seq.path or seq.name)
        return sequence_windows(seq)
    if window_s is None:
        raise InputError(f"no ground truth to cut windows between its stamps: give {flag} MS for windows of a fixed "
                         "duration, or --groundtruth FILE", path=seq.path or seq.name)
    return windows_fixed_duration(seq.events.t, window_s)


def draw_event_images(seq: Sequence, path: str | os.PathLike, *, num_images: int = 6, scale: int = 2,
                      window_s: float = DEFAULT_WINDOW_S) -> Path:
    """Draw ``num_images`` evenly spaced event images of ``seq`` side by side into a PNG
    (white: positive, black: negative, grey: no event), each labelled with its time: windows
    between its ground-truth stamps, or, without ground truth, of ``window_s`` seconds. Draws with
    OpenCV (the ``simulate`` extra, or any OpenCV build): MissingExtraError without one."""
    cv2 = require_extra("cv2", "simulate", "drawing event images", path=path)

    windows = image_windows(seq, window_s if seq.poses is None else None)
    if len(windows) == 0:
        raise InputError("no windows to draw (too few events or stamps)", path=seq.path or seq.name)
    pick = np.unique(np.linspace(0, len(windows) - 1, num_images).round().astype(np.int64))
    images = represent("polarity", seq.events, windows.take(pick), seq.shape)[:, 0]
    tiles = []
    for image, t in zip(images, windows.t_end[pick]):
        tile = (image * 255).astype(np.uint8)
        tile = cv2.resize(tile, (seq.width * scale, seq.height * scale), interpolation=cv2.INTER_NEAREST)
        tile = cv2.cvtColor(tile, cv2.COLOR_GRAY2BGR)
        cv2.putText(tile, f"t = {t:.3f} s", (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (40, 40, 220), 1, cv2.LINE_AA)
        tiles.append(np.pad(tile, ((2, 2), (2, 2), (0, 0)), constant_values=255))
    path = Path(path)
    ok, png = cv2.imencode(".png", np.concatenate(tiles, axis=1))
    if not ok:
        raise ValueError(f"could not encode {path}")
    atomic_write_bytes(path, png.tobytes())
    return path


def write_images_npz(
    seq: Sequence,
    path: str | os.PathLike,
    *,
    fraction: float = 1.0,
    representation: str = "polarity",
    chunk_windows: int = 512,
    force: bool = False,
    window_s: float | None = None,
    **options,
) -> int:
    """Write all event images of ``seq`` to an .npz: ``images`` float32 (N, H, W) for
    one-channel representations, (N, C, H, W) otherwise, (N, C, P) for the point sets of
    "points" (P points a window); ``poses`` (N, 7) float64 canonical (only with ground truth);
    ``t`` (N,) float64 label timestamps (the windows' ends). The windows are
    :func:`image_windows`' (``window_s``: those of a sequence without ground truth). Streams the
    images in chunks, so memory stays bounded whatever the sequence's length; the file appears
    only when complete. Returns N. A ``path`` that exists is an InputError unless ``force``
    (:func:`eventpose.atomic.check_output`), as is one that names a folder."""
    check_output(path, force=force, kind="file")
    windows = select_fraction(image_windows(seq, window_s), fraction)
    labels = None if seq.poses is None else window_labels(windows, seq.poses)
    channels = num_channels(representation, **options)
    size = sample_size(representation, seq.shape, **options)  # (H, W), or (N,) for point sets
    shape = (len(windows), *size) if channels == 1 else (len(windows), channels, *size)
    with atomic_path(path) as tmp:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
            with zf.open("images.npy", "w", force_zip64=True) as f:
                np.lib.format.write_array_header_2_0(f, {"descr": "<f4", "fortran_order": False, "shape": shape})
                for i in range(0, len(windows), chunk_windows):
                    block = represent(representation, seq.events, windows.take(slice(i, i + chunk_windows)), seq.shape, **options)
                    f.write(np.ascontiguousarray(block, dtype="<f4").tobytes())
            arrays = {"t": windows.t_end} if labels is None else {"poses": labels.as_array(), "t": labels.t}
            for name, array in arrays.items():
                with zf.open(f"{name}.npy", "w", force_zip64=True) as f:
                    np.lib.format.write_array(f, np.ascontiguousarray(array, dtype=np.float64))
    return len(windows)
