"""Benchmark: the event simulator's speed and event rates, per scene.

For each scene, simulates ``duration_s`` seconds (full DAVIS240C sensor, default config) along a
motion and reports simulated seconds per wall second, the wall time, the renderer samples per
simulated second, and the mean and peak event rates (the peak over 0.1 s bins; speed rises over
a sequence, so the peak is near its end). Texture building is timed apart from the simulation.

    python benchmarks/bench_simulate.py --duration 10 --scenes shapes poster boxes dynamic hdr

``bench_simulate()`` returns rows ``{"name", "value", "unit"}``.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from eventpose.simulate import (
    SCENES,
    EventSimulatorConfig,
    build_scene,
    default_calibration,
    make_trajectory,
)
from eventpose.simulate.esim import sample_contrast_thresholds, simulate_events
from eventpose.simulate.render import SceneRenderer

#: the motion each scene is benchmarked with (the paper's sequences where they exist)
DEFAULT_MOTIONS = {"shapes": "6dof", "poster": "translation", "boxes": "translation", "dynamic": "6dof",
                   "hdr": "6dof"}


def bench_scene(scene_name: str, motion: str, duration_s: float, seed: int = 0) -> list[dict]:
    """Rows for one scene x motion."""
    t0 = time.perf_counter()
    scene = build_scene(scene_name, np.random.default_rng(seed))
    build_s = time.perf_counter() - t0
    trajectory = make_trajectory(motion, duration_s, np.random.default_rng(seed + 1))
    config = EventSimulatorConfig()
    calibration = default_calibration()
    renderer = SceneRenderer(scene, calibration, 240, 180)
    samples = 0

    def render_log(t):
        nonlocal samples
        samples += 1
        rotation, position = trajectory.pose_matrix(t)
        return renderer.render_log(rotation, position, t, config.log_eps)

    rng = np.random.default_rng(seed + 2)
    c_pos, c_neg = sample_contrast_thresholds((180, 240), config, rng)
    t0 = time.perf_counter()
    events = simulate_events(render_log, 0.0, duration_s, c_pos, c_neg, config, rng)
    wall_s = time.perf_counter() - t0
    bins = np.histogram(events.t, bins=max(int(duration_s * 10), 1), range=(0.0, duration_s))[0] * 10.0
    tag = f"simulate {scene_name}/{motion} {duration_s:g} s"
    return [
        {"name": f"{tag}: speed", "value": duration_s / wall_s, "unit": "simulated s per wall s"},
        {"name": f"{tag}: wall time", "value": wall_s, "unit": "s"},
        {"name": f"{tag}: texture build", "value": build_s, "unit": "s"},
        {"name": f"{tag}: render samples", "value": samples / duration_s, "unit": "samples per simulated s"},
        {"name": f"{tag}: mean event rate", "value": len(events) / duration_s / 1e6, "unit": "M events/s"},
        {"name": f"{tag}: peak event rate (0.1 s bins)", "value": float(bins.max()) / 1e6, "unit": "M events/s"},
        {"name": f"{tag}: first-10 % event rate", "value": float(bins[:max(len(bins) // 10, 1)].mean()) / 1e6,
         "unit": "M events/s"},
    ]


def bench_simulate(duration_s: float = 10.0, scenes: tuple[str, ...] = SCENES,
                   motions: dict[str, str] | None = None, seed: int = 0) -> list[dict]:
    """Rows ``{"name", "value", "unit"}`` for every scene in ``scenes`` (motion from ``motions``,
    default :data:`DEFAULT_MOTIONS`)."""
    motions = {**DEFAULT_MOTIONS, **(motions or {})}
    rows = []
    for name in scenes:
        rows.extend(bench_scene(name, motions[name], duration_s, seed))
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0, help="simulated seconds per scene")
    parser.add_argument("--scenes", nargs="+", default=list(SCENES), choices=SCENES)
    parser.add_argument("--motion", default=None, help="one motion for every scene instead of the defaults")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = parser.parse_args(argv)
    motions = {s: args.motion for s in args.scenes} if args.motion else None
    rows = []
    for scene in args.scenes:
        new = bench_simulate(args.duration, (scene,), motions, args.seed)
        rows.extend(new)
        if not args.json:
            for r in new:
                print(f"{r['name']:<62} {r['value']:10.3f} {r['unit']}", flush=True)
    if args.json:
        print(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
