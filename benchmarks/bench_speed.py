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
#: training epochs of each variant (the baseline recipe's optimiser, 1 thread); the seeds each trains with
EPOCHS = 25
SEEDS = (0, 1, 2)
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
    from eventpose.simulate import (
        EventSimulatorConfig,
        build_scene,
        default_calibration,
        make_trajectory,
    )
    from eventpose.simulate.sequence import (
        ground_truth_times,
        simulate_scene_events,
        simulation_streams,
    )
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
    """A variant's overrides on the baseline recipe: the small sensor, ``epochs``, one thread, and
    ``data.window_events`` for count windows."""
    height, width = SENSOR
    out = [f"model.options.input_size=[{height}, {width}]", f"optim.epochs={epochs}", "threads=1"] + list(overrides)
    if any(o.startswith("data.window=") for o in overrides):
        out.append(f"data.window_events={window_events}")
    return out


def shifted_windows(seq, test: np.ndarray, *, window_s: float, window_events: int | None):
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
    from eventpose.runs.checkpoint import (
        checkpoint_window_events,
        checkpoint_window_s,
        pipeline_from_checkpoint,
    )

    pipeline = pipeline_from_checkpoint(ckpt)
    windows = shifted_windows(seq, test, window_s=checkpoint_window_s(ckpt), window_events=checkpoint_window_events(ckpt))
    ds = EventWindowDataset(seq, windows, representation=pipeline.representation,
                            representation_options=pipeline.representation_options, input_size=pipeline.input_size,
                            normalizer=pipeline.normalizer, channels=pipeline.channels)
    predicted = predict_poses(pipeline.model, ds, batch_size=64).poses
    pos, ori = pose_errors(predicted, ds.poses)
    return {"position_m": float(np.median(pos)), "orientation_deg": float(np.median(ori)),
            "events_per_window": float(np.median(windows.num_events))}


def bench_speed(*, duration_s: float = DURATION_S, epochs: int = EPOCHS, variants=VARIANTS, seeds=SEEDS,
                say=lambda s: None) -> tuple[list[Row], str, dict]:
    """Rows, the section's table and the figures {variant: {seed: {speed: {...}}}} of the check:
    one training per variant and seed (the model's seed and the split's)."""
    import torch

    from eventpose.config import load_config
    from eventpose.data.windows import sequence_windows
    from eventpose.evaluation.motion import lagged_speeds
    from eventpose.runs.checkpoint import load_checkpoint
    from eventpose.training.train import train

    torch.set_num_threads(1)
    played = {s: simulate_played(s, duration_s=duration_s) for s in SPEEDS}
    speeds = {s: float(np.median(lagged_speeds(q.poses)[1])) for s, q in played.items()}
    say(f"speed: simulated {', '.join(f'{len(q.events)} events at {s:g}x' for s, q in played.items())}")
    slow = played[SPEEDS[0]]
    window_events = int(np.median(sequence_windows(slow).num_events))
    figures: dict = {}
    with tempfile.TemporaryDirectory(prefix="eventpose-speed-") as tmp:
        for i, (name, overrides) in enumerate(variants):
            for seed in seeds:
                extra = [f"seed={seed}", f"split_seed={seed}"]
                # the baseline recipe: the random one without its view rotation, so a variant changes
                # only the windows (the check's figures were measured so)
                config = load_config("baseline", variant_overrides(overrides, window_events, epochs) + extra)
                out = Path(tmp) / f"run{i}-{seed}"
                train(config, [slow], out, progress=False)
                ckpt = load_checkpoint(out / "checkpoints" / "best.pt")
                test = np.asarray(ckpt.sequences[0].split.test, dtype=np.int64)
                got = figures.setdefault(name, {})[seed] = {s: score(ckpt, played[s], test) for s in SPEEDS}
                say(f"speed: {name}, seed {seed}: " + "; ".join(
                    f"{s:g}x {f['position_m']:.4f} m {f['orientation_deg']:.2f} deg" for s, f in got.items()))
    return speed_rows(figures), speed_table(figures, window_events, speeds), figures


def _ratios(by_seed: dict, key: str) -> list[float]:
    one, fast = SPEEDS[0], SPEEDS[-1]
    return [f[fast][key] / f[one][key] for f in by_seed.values()]


def _median(by_seed: dict, speed: float, key: str) -> float:
    return float(np.median([f[speed][key] for f in by_seed.values()]))


def speed_rows(figures: dict) -> list[Row]:
    """Per variant and error: the median over seeds of the median error at the fast speed, against
    the same at 1x; the ratio is the median of the seeds' ratios."""
    one, fast = SPEEDS[0], SPEEDS[-1]
    rows = []
    for name, by_seed in figures.items():
        for key, unit in (("orientation_deg", "deg"), ("position_m", "m")):
            ratios = _ratios(by_seed, key)
            ratio = float(np.median(ratios))
            rows.append(Row(f"speed shift, {name}: median {key.split('_')[0]} error at {fast:g}x",
                            _median(by_seed, fast, key), unit, _median(by_seed, one, key),
                            f"the same test poses at {one:g}x", ratio=ratio,
                            note=f"ratio: median over {len(ratios)} seeds ({', '.join(f'{r:.2f}' for r in ratios)}); "
                                 f"target <= {TARGET_RATIO:g}: {'met' if ratio <= TARGET_RATIO else 'missed'}"))
    return rows


def speed_table(figures: dict, window_events: int, speeds: dict) -> str:
    """The section's table: medians over seeds at each speed, the ratios, events a window."""
    one, fast = SPEEDS[0], SPEEDS[-1]
    lines = [f"| variant | {one:g}x position (m) | {one:g}x orientation (deg) | {fast:g}x position (m) | "
             f"{fast:g}x orientation (deg) | ratio position | ratio orientation | events a window {one:g}x / "
             f"{fast:g}x |", "|---|---|---|---|---|---|---|---|"]
    for name, by_seed in figures.items():
        cells = [f"{_median(by_seed, s, k):{fmt}}" for s in (one, fast)
                 for k, fmt in (("position_m", ".4f"), ("orientation_deg", ".2f"))]
        cells += [f"{np.median(_ratios(by_seed, k)):.2f}" for k in ("position_m", "orientation_deg")]
        cells.append(f"{_median(by_seed, one, 'events_per_window'):.0f} / {_median(by_seed, fast, 'events_per_window'):.0f}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    motion = ", ".join(f"{v:.0f} deg/s at {s:g}x" for s, v in speeds.items())
    return "\n".join(lines) + (f"\n\nMedians over the seeds; each ratio is the median of the seeds' ratios (2x over 1x, "
                               f"the same test poses). The path's median angular speed (over 50 ms): {motion}. "
                               f"Count windows: N = {window_events} events, the median of the 1x stream's windows "
                               "between stamps.\n")


__all__ = ["PlayedTrajectory", "SENSOR", "SPEEDS", "TARGET_RATIO", "VARIANTS", "SEEDS", "bench_speed", "score", "speed_rows", "speed_table",
           "simulate_played", "shifted_windows", "variant_overrides"]
