"""`eventpose demo`: the whole method on the built-in default, with no data.

Simulate 60 s of the shapes scene under hand-held rotation that moves like the dataset's
shapes_rotation, train ``splstm-compact`` on its first 70 % in time (the novel split, with the
model's default recipe for it, :func:`eventpose.config.default_recipe`: ``novel``, for the demo's 4
epochs of its 16), evaluate on the last 30 %: poses the model has not seen in order,
beside the three floors (mean pose, nearest training image, oracle nearest pose) and the share of
the mean-pose-to-oracle gap the model closes. Returns the results with the paths of the table
and plots.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time
from pathlib import Path
from typing import Callable

from eventpose.config import default_recipe, load_config
from eventpose.device import free_cores
from eventpose.evaluation.evaluate import evaluate_run
from eventpose.io import read_sequence, write_sequence
from eventpose.simulate import GENERATOR_VERSION, simulate_sequence
from eventpose.training.train import train

log = logging.getLogger(__name__)

DEMO_SCENE, DEMO_MOTION = "shapes", "rotation"
DEMO_DURATION_S = 60.0
DEMO_SEED = 0
#: the model the demo trains, on the novel split
DEMO_MODEL, DEMO_SPLIT = "splstm-compact", "novel"
#: the demo's budget: the novel recipe's settings for 4 epochs, not its 16 (the minutes a first run
#: waits; on the dev suite's shapes_rotation 2.9 deg at 4 epochs, 2.4 at 16: BENCHMARKS.md, "Levers");
#: the caller's overrides come after these (``optim.epochs=16`` trains the whole recipe)
DEMO_OVERRIDES = ("optim.epochs=4",)


def run_demo(
    out: str | os.PathLike = "demo-out",
    *,
    duration_s: float = DEMO_DURATION_S,
    seed: int = DEMO_SEED,
    overrides: list[str] | None = None,
    progress: bool = True,
    say: Callable[[str], None] = lambda s: None,
) -> dict:
    """Simulate, train, evaluate. Writes ``out/data/shapes_6dof`` (the simulated sequence, kept
    and reused if it is already there with the same settings), ``out/run`` (the run folder) and
    ``out/run/eval`` (table and plots). Returns evaluate's results plus timings."""

    out = Path(out)
    seq_dir = out / "data" / f"{DEMO_SCENE}_{DEMO_MOTION}"
    stamp = seq_dir / "simulation.txt"
    settings = (f"scene={DEMO_SCENE} motion={DEMO_MOTION} duration_s={duration_s} seed={seed} "
                f"generator={GENERATOR_VERSION}\n")
    timings = {}
    t0 = time.perf_counter()
    if not (stamp.exists() and stamp.read_text() == settings):
        say(f"simulating {duration_s:g} s of {DEMO_SCENE}/{DEMO_MOTION} into {seq_dir}")
        seq = simulate_sequence(DEMO_SCENE, DEMO_MOTION, duration_s, seed, progress=progress)
        write_sequence(seq_dir, seq)
        stamp.write_text(settings)
    else:
        say(f"reusing the simulated sequence in {seq_dir}")
    timings["simulate_s"] = time.perf_counter() - t0
    seq = read_sequence(seq_dir)
    say(f"{len(seq.events):,} events, {len(seq.poses):,} poses")

    t0 = time.perf_counter()
    config = load_config(default_recipe(DEMO_MODEL, DEMO_SPLIT), [*DEMO_OVERRIDES, *(overrides or [])])
    if config.threads is None and config.device == "cpu":
        # torch's threads spin-wait: beside another busy process, as many as the cores are free
        config = dataclasses.replace(config, threads=free_cores())
        say(f"{config.threads} torch thread{'s' if config.threads > 1 else ''} (the free cores; threads=N to choose)")
    recipe_epochs = load_config(default_recipe(DEMO_MODEL, DEMO_SPLIT)).optim.epochs
    budget = "" if config.optim.epochs == recipe_epochs else f": the demo's budget, the recipe trains {recipe_epochs}"
    say(f"training {config.model.name} on the first 70 % in time ({config.split} split, {config.optim.epochs} epochs{budget})")
    train(config, [seq], out / "run", progress=progress, force=True)  # a demo run starts over
    timings["train_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    say("evaluating on the last 30 %, beside the floors")
    results = evaluate_run(out / "run", progress=progress)
    timings["evaluate_s"] = time.perf_counter() - t0
    results["timings"] = timings
    return results
