"""Benchmark: the speed-shift check (issue 27): train on a path played slowly, test on the same
poses with the path played twice as fast.

One path (:data:`SCENE` along :data:`MOTION`, :data:`DURATION_S` s at 1x, a small
:data:`SENSOR`) is simulated twice from the same seeds (scene, contrast thresholds): at 1x, and
at 2x, where the trajectory is time-scaled (the camera is at path time u at stream time u / 2, so
the 2x stream covers the path in half the time). A compact model trains on a random split of the
1x stream (its training and validation parts); both streams are then scored on the SAME test
poses (the split's test stamps; at 2x their stamps fall at half the time), each window ending at
the test pose: a time-window model gets the events of its training window length (the ground
truth interval, as the streaming relocalizer gives it), so at 2x a window holds twice the path;
a count-window model gets the last N events before the pose, as it trained. The figure per
variant is the median error at 2x over the median error at 1x (target: within 1.3x).

    python -m benchmarks --only speed            # a few minutes of one CPU thread per variant
    python -m benchmarks --only speed --quick    # seconds: says it runs

Nothing of the simulator is changed: the 2x stream is rendered through a time-scaled view of
the same :class:`~eventpose.simulate.trajectory.Trajectory` (:class:`PlayedTrajectory`).
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmarks.common import Row

#: the path: a rotation archetype (shapes_rotation-like), which a compact model fits at 1x in minutes
SCENE, MOTION = "shapes", "rotation"
#: (height, width) of the small sensor; seconds of path at 1x; ground-truth rate at 1x
SENSOR = (72, 96)
DURATION_S = 8.0
RATE_HZ = 200.0
SEED = 3
#: the speeds the test poses are played at
SPEEDS = (1.0, 2.0)
#: issue 27's target: the error at 2x within this factor of the error at 1x
TARGET_RATIO = 1.3
#: training epochs of each variant (the random recipe's optimiser, 1 thread)
EPOCHS = 30
#: the variants: (name, config overrides); "count" windows get N = the median events per
#: training window at 1x (filled in by :func:`variant_overrides`)
VARIANTS = (
    ("time windows", []),
    ("time windows + speed augmentation [1/3, 3]", ["data.speed_min=0.3333333333333333", "data.speed_max=3.0"]),
    ("count windows", ["data.window=\"count\""]),
)


@dataclass(frozen=True)
class PlayedTrajectory:
    """``base`` played ``speed`` times as fast: the pose at stream time t is ``base``'s at path
    time t * speed; what the simulator reads of a trajectory (``duration_s``, ``pose_matrix``)."""

    base: object
    speed: float

    @property
    def duration_s(self) -> float:
        return self.base.duration_s / self.speed

    def pose_matrix(self, t: float):
        return self.base.pose_matrix(t * self.speed)


def simulate_played(speed: float, *, duration_s: float = DURATION_S, seed: int = SEED, sensor=SENSOR,
                    rate_hz: float = RATE_HZ):
    """The path played at ``speed``: a Sequence whose ground truth has the 1x stamps' poses (the
    same poses, index for index) stamped at path time / speed."""
    from eventpose.simulate import EventSimulatorConfig, build_scene, default_calibration, make_trajectory
    from eventpose.simulate.sequence import ground_truth_times, simulate_scene_events, simulation_streams
    from eventpose.types import PoseArray, Sequence

    height, width = sensor
    streams = simulation_streams(seed)
    world = build_scene(SCENE, streams["scene"])
    base = make_trajectory(MOTION, duration_s, streams["trajectory"])
    calibration = default_calibration(width, height)
    events = simulate_scene_events(world, PlayedTrajectory(base, speed), calibration, width, height,
                                   EventSimulatorConfig(), streams["thresholds"], streams["noise"])
    stamps = ground_truth_times(duration_s, rate_hz)
    poses = base.poses(stamps)
    poses = PoseArray(stamps / speed, poses.position, poses.quaternion)
    return Sequence(f"{SCENE}_{MOTION}_x{speed:g}", events, poses, calibration, width, height)


def variant_overrides(overrides: list[str], window_events: int, epochs: int) -> list[str]:
    """A variant's overrides on the random recipe: the small sensor, ``epochs``, one thread, and
    ``data.window_events`` for count windows."""
    height, width = SENSOR
    out = [f"model.options.input_size=[{height}, {width}]", f"optim.epochs={epochs}", "threads=1"] + list(overrides)
    if any(o.startswith("data.window=") for o in overrides):
        out.append(f"data.window_events={window_events}")
    return out


def test_windows(seq, test: np.ndarray, *, window_s: float, window_events: int | None):
    """The windows ending at the test stamps ``test`` (indices of ``seq``'s ground truth): the
    last ``window_events`` events before each, or the ``window_s`` before each."""
    from eventpose.data.windows import windows_ending_at

    ends = seq.poses.t[test]
    if window_events:
        return windows_ending_at(seq.events.t, ends, count=window_events, label_index=test)
    return windows_ending_at(seq.events.t, ends, duration_s=window_s, label_index=test)


def score(ckpt, seq, test: np.ndarray) -> dict:
    """Median position (m) and orientation (deg) errors of the checkpoint on ``seq``'s test stamps."""
    from eventpose.data.datasets import EventWindowDataset
    from eventpose.evaluation.metrics import pose_errors
    from eventpose.models.inference import predict_poses
    from eventpose.runs.checkpoint import checkpoint_window_events, checkpoint_window_s, pipeline_from_checkpoint

    pipeline = pipeline_from_checkpoint(ckpt)
    windows = test_windows(seq, test, window_s=checkpoint_window_s(ckpt), window_events=checkpoint_window_events(ckpt))
    ds = EventWindowDataset(seq, windows, representation=pipeline.representation,
                            representation_options=pipeline.representation_options, input_size=pipeline.input_size,
                            normalizer=pipeline.normalizer, channels=pipeline.channels)
    predicted = predict_poses(pipeline.model, ds, batch_size=64).poses
    pos, ori = pose_errors(predicted, ds.poses)
    return {"position_m": float(np.median(pos)), "orientation_deg": float(np.median(ori)),
            "events_per_window": float(np.median(windows.num_events))}


def bench_speed(*, duration_s: float = DURATION_S, epochs: int = EPOCHS, variants=VARIANTS,
                say=lambda s: None) -> tuple[list[Row], str, dict]:
    """Rows, the section's table and the figures {variant: {speed: {...}}} of the check."""
    import torch

    from eventpose.config import load_config
    from eventpose.data.windows import sequence_windows
    from eventpose.runs.checkpoint import load_checkpoint
    from eventpose.training.train import train

    torch.set_num_threads(1)
    played = {s: simulate_played(s, duration_s=duration_s) for s in SPEEDS}
    say(f"speed: simulated {', '.join(f'{len(q.events)} events at {s:g}x' for s, q in played.items())}")
    slow = played[SPEEDS[0]]
    window_events = int(np.median(sequence_windows(slow).num_events))
    figures, rows = {}, []
    with tempfile.TemporaryDirectory(prefix="eventpose-speed-") as tmp:
        for i, (name, overrides) in enumerate(variants):
            config = load_config("random", variant_overrides(overrides, window_events, epochs))
            out = Path(tmp) / f"run{i}"
            train(config, [slow], out, progress=False)
            ckpt = load_checkpoint(out / "checkpoints" / "best.pt")
            test = np.asarray(ckpt.sequences[0].split.test, dtype=np.int64)
            figures[name] = {s: score(ckpt, played[s], test) for s in SPEEDS}
            say(f"speed: {name}: " + "; ".join(f"{s:g}x {f['position_m']:.4f} m {f['orientation_deg']:.2f} deg"
                                                for s, f in figures[name].items()))
    fast = SPEEDS[-1]
    for name, by_speed in figures.items():
        for key, unit in (("orientation_deg", "deg"), ("position_m", "m")):
            one, two = by_speed[SPEEDS[0]][key], by_speed[fast][key]
            rows.append(Row(f"speed shift, {name}: median {key.split('_')[0]} error at {fast:g}x", two, unit, one,
                            f"the same test poses at {SPEEDS[0]:g}x",
                            note=f"target: ratio <= {TARGET_RATIO:g}; {'met' if two <= TARGET_RATIO * one else 'missed'}"))
    lines = [f"| variant | {SPEEDS[0]:g}x position (m) | {SPEEDS[0]:g}x orientation (deg) | {fast:g}x position (m) | "
             f"{fast:g}x orientation (deg) | ratio position | ratio orientation | events a window {SPEEDS[0]:g}x / "
             f"{fast:g}x |", "|---|---|---|---|---|---|---|---|"]
    for name, by_speed in figures.items():
        a, b = by_speed[SPEEDS[0]], by_speed[fast]
        lines.append(f"| {name} | {a['position_m']:.4f} | {a['orientation_deg']:.2f} | {b['position_m']:.4f} | "
                     f"{b['orientation_deg']:.2f} | {b['position_m'] / a['position_m']:.2f} | "
                     f"{b['orientation_deg'] / a['orientation_deg']:.2f} | {a['events_per_window']:.0f} / "
                     f"{b['events_per_window']:.0f} |")
    text = "\n".join(lines) + (f"\n\nCount windows: N = {window_events} events, the median of the 1x stream's "
                               "windows between stamps.\n")
    return rows, text, figures


__all__ = ["PlayedTrajectory", "SENSOR", "SPEEDS", "TARGET_RATIO", "VARIANTS", "bench_speed", "score",
           "simulate_played", "test_windows", "variant_overrides"]
