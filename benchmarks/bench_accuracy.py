"""Benchmark: accuracy with the paper's protocol on the simulated suite, with sanity baselines.

Table I: one model per sequence on the random split of the six random-split archetypes; Table
II: one model per sequence on the novel split of the three shapes archetypes (the paper's
experiments, :data:`eventpose.data.splits.PAPER_RANDOM_SPLIT` / ``PAPER_NOVEL_SPLIT``), simulated by
:func:`eventpose.simulate.simulate_suite`. For each of ``splstm-compact``, ``posenet-compact``,
the learned retrieval ``retrieval-compact`` (:mod:`eventpose.models.retrieval`), the point models ``pep-compact`` and ``pep-tiny``, ``posenet`` and ``bayesian-posenet`` under one
fixed training budget per model (epochs, batch; the random recipe otherwise: AdamW, one-cycle,
positions normalised on the training split; configs/points.toml, the same on 1024-event point
sets, for a point model), each
model is trained with :func:`eventpose.training.train.train` and scored on the test split with
:func:`eventpose.evaluation.evaluate.evaluate_checkpoint`: median and mean errors, and the robustness curve
(median errors when only the last fraction of each window's events is used).

Three floors, on the same test windows and fitted on the windows the models trained on
(:mod:`eventpose.evaluation.floors`: validation excluded, the thinning applied; where models thin
differently, the union, of which each model's windows are a subset): the mean training
pose, the pose of the nearest training image (L1 on the paper's image block-averaged 4 x 4), and
the oracle nearest training pose (an oracle: it reads the test labels; it says how solvable the
split is), with the ratio oracle / mean pose and, on a novel split above 0.25, the sentence that
the split tests extrapolation. A model that does not beat the mean pose or the nearest image is
marked so; each model's share of the mean-pose-to-oracle gap is given. Every model seed of a
sequence trains on one split (split seed ``plan.split_seed``, 0), so the floors are computed once
per (split, sequence) and the models with several seeds (the compact ones: 3) report the median
over seeds and the range of initialisation (and shuffling) only.

Every run's figures go to ``OUT/runs/<split>/<sequence>/<model>/seed<N>/result.json`` and a run
whose result exists is not redone, so an interrupted run resumes. ``--accuracy-jobs N`` runs the
trainings in N spawned worker processes (each with the plan's one torch thread; each ends when the
bench is killed). The full plan (:data:`FULL`, 60 s sequences: every 15th training window, 300
test windows per sequence; the compact models train the novel split with configs/novel.toml as it
stands, the point models with configs/points-novel.toml) no longer fits one sitting on a 2-core
CPU: with ``--accuracy-jobs 2`` the random split's 36 image-model runs alone took about 2.8 h at
384 epochs (2026-12-25), so a new random recipe is scored one model at a time
(``--accuracy-models``); BENCHMARKS.md states what each invocation took. ``--quick``
(:data:`QUICK`) runs in a few minutes.

    python -m benchmarks --only accuracy --accuracy-out runs/bench-accuracy --accuracy-jobs 2
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from benchmarks.common import Row, numpy_simd
from eventpose.data.splits import PAPER_NOVEL_SPLIT, PAPER_RANDOM_SPLIT, SPEED_KEYS, SPEED_SPAN_S, SPLIT_KINDS
from eventpose.evaluation.floors import FLOOR_LABELS, FLOORS, LEARNED_FLOOR, ORACLE_FLOOR, RATIO_KEYS
from eventpose.evaluation.metrics import MEDIAN_KEYS, SUMMARY_KEYS

#: the floors a model's verdict lines are against
SANITY = ("nearest image", "mean pose")


@dataclass(frozen=True)
class Budget:
    """One model's fixed training budget for every sequence."""

    epochs: int
    batch_size: int
    seeds: tuple[int, ...] = (0,)
    #: the robustness study's fractions for this model (None: the plan's); fewer for the slow models
    fractions: tuple[float, ...] | None = None
    #: the (split, sequence) experiments this model runs (None: all of the plan's); fewer for the slow models
    experiments: tuple[tuple[str, str], ...] | None = None
    #: on the novel split, train with configs/novel.toml as it stands (its epochs, batch, window
    #: stride, augmentations and loss); ``epochs`` and ``batch_size`` are then the random split's
    novel_recipe: bool = False
    #: a point model: score the mean pose of this many draws of each window's points
    #: (``evaluate --point-draws``); 1 for every other model
    point_draws: int = 1
    #: with ``novel_recipe``: train the novel recipe for this many epochs instead of its own (the
    #: plan's equal budget: as many optimiser steps as the image models' novel recipe)
    novel_epochs: int | None = None
    #: the registered model this budget trains, when its key in the plan is another name (a
    #: variant of a model: "splstm-compact@v2-sensor")
    model: str | None = None
    #: train on the sequence simulated with this sensor shift (:data:`SENSOR_SHIFTS`; it must be
    #: one of the plan's), scored on the suite's own sensor: is a model trained on another sensor
    #: worse on this one?
    train_sensor: str | None = None

    def runs(self, split: str, sequence: str) -> bool:
        return self.experiments is None or (split, sequence) in self.experiments


@dataclass(frozen=True)
class AccuracyPlan:
    """What the accuracy benchmark runs; every figure in its section says under which plan."""

    name: str
    duration_s: float
    random_sequences: tuple[str, ...]
    novel_sequences: tuple[str, ...]
    budgets: dict[str, Budget]
    fractions: tuple[float, ...] = tuple(round(0.1 * k, 1) for k in range(1, 11))
    mc_samples: int = 8
    nn_factor: int = 4
    threads: int | None = 1
    #: the sealed test suite's seed; the dev suite (:data:`DEV_SUITE_SEED`) is for choosing levers
    suite_seed: int = 0
    #: the one split seed of every run (model seeds vary the initialisation only)
    split_seed: int = 0
    #: train on every K-th training window / at most N of them (the run's data.train_stride,
    #: max_train_images), except where a model takes the novel recipe (its own stride)
    train_stride: int = 1
    max_train_images: int | None = None
    #: score at most this many test windows per sequence, evenly spaced (models and floors alike)
    max_test_windows: int | None = None
    notes: tuple[str, ...] = field(default_factory=tuple)
    #: the other sensors (:data:`SENSOR_SHIFTS`) the novel split's sequences are also simulated
    #: with (the same trajectories, scenes and ground truth): every novel run is also scored on
    #: their test parts, for the sensor-shift table
    sensor_shifts: tuple[str, ...] = ()
    #: config overrides ("optim.epochs=24") applied to every run after the plan's own: a lever tried
    #: on the dev suite (never on the test suite, which scores the recipes as they stand)
    levers: tuple[str, ...] = ()
    #: the plan's own overrides of a recipe, {recipe name: ("key=value", ...)}, applied to every run
    #: that trains with that recipe (an earlier plan that keeps a recipe as it was then)
    recipe_overrides: dict[str, tuple[str, ...]] = field(default_factory=dict)
    #: the recipe an image model (not a point model, nor one with a recipe of its own) trains the
    #: random split with (None: its default, :func:`eventpose.config.default_recipe`): an earlier
    #: plan keeps the recipe it was scored with ("baseline", the random recipe until 2026-12-24)
    random_recipe: str | None = None
    #: overrides of the image models' random-split runs alone (those :attr:`random_recipe`
    #: applies to), after :attr:`recipe_overrides`: a recipe version scored once and kept as a plan
    random_overrides: tuple[str, ...] = ()

    def fractions_of(self, model: str) -> tuple[float, ...]:
        return self.budgets[model].fractions or self.fractions

    def all_fractions(self) -> tuple[float, ...]:
        return tuple(sorted({f for m in self.budgets for f in self.fractions_of(m)}))

    def experiments(self) -> list[tuple[str, str]]:
        return [("random", s) for s in self.random_sequences] + [("novel", s) for s in self.novel_sequences]

    def describe(self) -> str:
        budgets = "; ".join(f"{m}: {b.epochs} epoch{'s' if b.epochs > 1 else ''}, batch {b.batch_size}, "
                            f"seed{'s' if len(b.seeds) > 1 else ''} {', '.join(map(str, b.seeds))}"
                            + (f", robustness at {', '.join(f'{f:g}' for f in b.fractions)}" if b.fractions else "")
                            + (f", only on {', '.join(f'{n} ({sp})' for sp, n in b.experiments)}" if b.experiments else "")
                            + (f" (random split; the novel split with configs/{_recipe(b, 'novel', m, self.random_recipe)}.toml"
                               + (f" for {b.novel_epochs} epochs" if b.novel_epochs else " as it stands") + ")"
                               if b.novel_recipe else "")
                            + (f", scored as the mean of {b.point_draws} draws of each window's points"
                               if b.point_draws > 1 else "")
                            + (f", {b.model} trained on the sequences simulated with the {b.train_sensor} sensor "
                               "and scored on the suite's" if b.train_sensor else "")
                            for m, b in self.budgets.items())
        thinning = "".join([f", data.train_stride {self.train_stride}" if self.train_stride > 1 else "",
                            f", data.max_train_images {self.max_train_images}" if self.max_train_images else ""])
        testing = (f" (scored on {self.max_test_windows} of them, evenly spaced)" if self.max_test_windows else "")
        return (f"plan **{self.name}**: simulated suite (seed {self.suite_seed}), {self.duration_s:g} s per sequence "
                f"(ground truth at 200 Hz: {int(self.duration_s * 200)} windows, 70 % train of which 10 % "
                f"validation{thinning}, 30 % test{testing}; split seed {self.split_seed} for every model seed; on the novel split "
                f"the validation block matched to the test part's solvability, data.validation \"matched\"); {budgets}; "
                f"{_random_recipe_text(self.random_recipe, self.random_overrides)}; {self.threads or 'default'} torch thread(s); bayesian-posenet scored "
                f"with {self.mc_samples} MC samples{'' if self.mc_samples == 40 else ' (the paper: 40)'}; robustness otherwise at fractions "
                f"{', '.join(f'{f:g}' for f in self.fractions)}; nearest image: L1 on the paper's image "
                f"averaged over {self.nn_factor} x {self.nn_factor} blocks"
                + (f"; every novel run also scored on its test poses simulated with the "
                   f"{' and the '.join(self.sensor_shifts)} sensors (Sensor shift)" if self.sensor_shifts else "")
                + "".join(f"; configs/{name}.toml with {', '.join(values)}"
                          for name, values in self.recipe_overrides.items())
                + (f"; the image models' random split with {', '.join(self.random_overrides)}"
                   if self.random_overrides else "")
                + (f"; levers: {', '.join(self.levers)}" if self.levers else ""))


#: the sensors of the sensor-shift table, each the default DAVIS240C-like sensor changed so
#: (:func:`shifted_sensor`): "v2-sensor" the simulator's version 2 pixel (symmetric thresholds
#: of 0.6 drawn once per pixel, 3 ms refractory period, 0.1 Hz noise, nothing else, an ideal
#: pinhole of f = 200 px: the sensor the earlier suite was simulated with), "sensitive" a more
#: sensitive bias setting of a noisier unit (thresholds 0.7 times the default's, ten times the
#: shot noise, 30 hot pixels)
SENSOR_SHIFTS = ("v2-sensor", "sensitive")
#: how the tables describe each sensor shift
SHIFT_LABELS = {"v2-sensor": "the simulator's version 2 pixel (symmetric thresholds 0.6 drawn once, 3 ms refractory, "
                             "0.1 Hz noise, no lens distortion)",
                "sensitive": "thresholds 0.7 times the default's, ten times the shot noise, 30 hot pixels"}


def shifted_sensor(name: str, width: int, height: int):
    """(EventSimulatorConfig, Calibration or None: the default) of sensor-shift ``name``
    (:data:`SENSOR_SHIFTS`) for a ``width`` x ``height`` sensor."""
    from eventpose.simulate.esim import EventSimulatorConfig
    from eventpose.types import Calibration

    default = EventSimulatorConfig()
    if name == "v2-sensor":
        f = 200.0 * width / 240
        return (EventSimulatorConfig.ideal(contrast_threshold_pos=0.6, contrast_threshold_neg=0.6,
                                           contrast_threshold_sigma_pos=0.06, contrast_threshold_sigma_neg=0.06,
                                           refractory_s=3e-3, shot_noise_rate_hz=0.1, shot_noise_dark_gain=1.0,
                                           max_step_fraction=1.0),
                Calibration(f, f, width / 2.0, height / 2.0))
    if name == "sensitive":
        return (replace(default, contrast_threshold_pos=0.7 * default.contrast_threshold_pos,
                        contrast_threshold_neg=0.7 * default.contrast_threshold_neg,
                        shot_noise_rate_hz=10 * default.shot_noise_rate_hz, hot_pixel_count=30), None)
    raise ValueError(f"sensor shifts are {', '.join(SENSOR_SHIFTS)}, not {name!r}")


def _shift_data(out: Path, shift: str) -> Path:
    return Path(out) / f"data-{shift}"


#: where the full plan runs the PoseNets (VGG16: about 25 times a compact model's time per window):
#: the novel split, where the paper compares them
SLOW_EXPERIMENTS = tuple(("novel", s) for s in PAPER_NOVEL_SPLIT)
def _full_plan(name: str, random_epochs: int, recipe_overrides: dict | None = None,
               random_recipe: str | None = None, random_overrides: tuple[str, ...] = (),
               point_random_epochs: int | None = None) -> AccuracyPlan:
    """The full plan with ``random_epochs`` epochs of every compact image model on the random split
    (with ``random_recipe`` there, None: its default) and ``point_random_epochs`` of the point
    model (None: as many)."""
    return AccuracyPlan(
        name, 60.0, PAPER_RANDOM_SPLIT, PAPER_NOVEL_SPLIT,
        {"splstm-compact": Budget(random_epochs, 32, (0, 1), novel_recipe=True),
         "posenet-compact": Budget(random_epochs, 32, (0, 1), novel_recipe=True),
         "pep-compact": Budget(point_random_epochs or random_epochs, 32, (0, 1), novel_recipe=True, novel_epochs=4),
         "retrieval-compact": Budget(random_epochs, 32, (0, 1), novel_recipe=True),
         # the suite's splstm-compact recipe trained on the version 2 pixel's sequences, scored on
         # the suite's sensor: how much a model trained on a less realistic sensor loses on this one
         "splstm-compact@v2-sensor": Budget(random_epochs, 32, (0, 1), novel_recipe=True,
                                            experiments=SLOW_EXPERIMENTS, model="splstm-compact",
                                            train_sensor="v2-sensor"),
         "posenet": Budget(2, 16, fractions=(0.1, 1.0), experiments=SLOW_EXPERIMENTS),
         "bayesian-posenet": Budget(2, 16, fractions=(1.0,), experiments=SLOW_EXPERIMENTS)},
        fractions=(0.1, 0.2, 0.3, 0.5, 0.7, 1.0), mc_samples=40, train_stride=15, max_test_windows=300,
        sensor_shifts=SENSOR_SHIFTS, recipe_overrides=recipe_overrides or {}, random_recipe=random_recipe,
        random_overrides=random_overrides)


#: the random recipe before 2026-12-25 (twentieth session) validated every epoch: the plans that
#: scored it then add it, so their runs are the recipe versions they scored
EVERY_EPOCH = ("eval_every=1",)
#: the full plan: every compact image model gets the same optimiser steps on a split (the random
#: split: 384 epochs of every 15th training window at batch 32, 6144 steps, with configs/random.toml
#: at 90 x 120, validated every 4th epoch, chosen on the dev suite's validation parts against 192
#: (until 2026-12-25, twentieth session; 192 against 96 until 2026-12-24, eighteenth; 96 epochs
#: at 90 x 120 against 48 at 180 x 240 until its seventeenth, 8 epochs left the position
#: under-trained, 24 both figures with the view rotation: BENCHMARKS.md "Levers"), windows between
#: the stamps; the point model keeps its 24 epochs there, not tried at more; the novel split: the
#: novel recipe's 16 epochs of every window, chosen there on the dev suite (4 until 2026-12-24,
#: fifth session), the point model's recipe cut from its 12 epochs to 4, not tried at more:
#: budget-limited), two seeds each; the PoseNets a labelled smaller budget.
FULL = _full_plan("full", 384, point_random_epochs=24)
#: the plan of 2026-12-25 (twentieth session) that scored the random recipe's 384 epochs before
#: they became the full plan's (``--accuracy-plan full-random-384``): today's full plan by another
#: name, kept so that the commands and ledger lines of that scoring still resolve
FULL_RANDOM_384 = _full_plan("full-random-384", 384, point_random_epochs=24)
#: the full plan with the random recipe's 192 epochs, validated every epoch, as it was scored
#: until 2026-12-25 (twentieth session; ``--accuracy-plan full-random-192``): the scoring that
#: today's random recipe is compared with, whose section it rebuilds. 384 epochs validated every
#: 4th (``eval_every``: validation draws no random number, so the weights are those of a run
#: validated every epoch, and best.pt is chosen among every 4th: on the dev runs a validation
#: score at most 1.1 % above the best of every epoch) cost 1.7x, not 2x, its training time
FULL_RANDOM_192 = _full_plan("full-random-192", 192, random_overrides=EVERY_EPOCH, point_random_epochs=24)
#: the full plan with the random recipe's 96 epochs at 90 x 120, as it was scored until
#: 2026-12-24 (eighteenth session; ``--accuracy-plan full-random-96``): the scoring that today's
#: random recipe is compared with, whose section it rebuilds
FULL_RANDOM_96 = _full_plan("full-random-96", 96, random_overrides=EVERY_EPOCH, point_random_epochs=24)
#: the random recipe as it was scored until 2026-12-24 (seventeenth session): 48 epochs at the
#: built-in 180 x 240 (``model.options={}`` takes the 90 x 120 off; the epochs are the plan's)
RANDOM_180 = ("model.options={}", *EVERY_EPOCH)
#: the full plan with that random recipe (``--accuracy-plan full-random-48``): the scoring that
#: the random recipe's 96 epochs at 90 x 120 were compared with, whose section it rebuilds
FULL_RANDOM_48 = _full_plan("full-random-48", 48, random_overrides=RANDOM_180, point_random_epochs=24)
#: the novel recipe as it was scored until 2026-12-24 (fifth session): 4 epochs
NOVEL_4 = {"novel": ("optim.epochs=4",)}
#: the full plan with the novel recipe's 4 epochs and the random recipe of then
#: (``--accuracy-plan full-novel-4``): the scoring the novel recipe's 16 epochs were compared
#: with, whose section it rebuilds
FULL_NOVEL_4 = _full_plan("full-novel-4", 48, NOVEL_4, random_overrides=RANDOM_180, point_random_epochs=24)
#: the random recipe of two networks at 90 x 120 on count windows of the last 4000 events (the
#: learned loss weighting, the novel recipe's augmentations), chosen on the dev suite on
#: 2026-12-24 and scored once (36 runs); not kept: with the plan's thinned training part a test
#: window still shares up to a quarter of its events with training windows on average, and with
#: every training window most of them (BENCHMARKS.md, "Levers")
COUNT_4000 = ("model.options.branches=2", "model.options.input_size=[90, 120]", 'loss.name="learned"',
              "data.augment.fraction_min=0.3", "data.augment.drop_max=0.5", "data.augment.duration_jitter=0.3",
              "data.augment.noise_events=[0.0, 80.0]", "data.augment.hot_pixels=[0, 6]", 'data.window="count"',
              "data.window_events=4000")
#: today's plan with the image models' random split on that recipe (``--accuracy-plan full-count``),
#: whose section it rebuilds
FULL_COUNT = _full_plan("full-count", 24, NOVEL_4, random_recipe="baseline", random_overrides=COUNT_4000)
#: the full plan as it was until 2026-12-24 (8 random-split epochs, 128 steps, and the novel
#: recipe's fixed noise and hot-pixel strengths of then): the plan the version 2 suite and the
#: first scoring of the version 3 suite were scored under, whose sections it rebuilds
#: (``--accuracy-plan full-8``)
FULL_8 = _full_plan("full-8", 8, {"novel": ("data.augment.noise_events=20.0", "data.augment.hot_pixels=2", "optim.epochs=4"),
                                   "points-novel": ("data.augment.noise_events=20.0", "data.augment.hot_pixels=2")},
                    random_recipe="baseline")
#: today's plan with the image models' random split on the recipe before the view rotation
#: (configs/baseline.toml: configs/random.toml until 2026-12-24, third session): the scoring
#: that today's random recipe is compared with (``--accuracy-plan full-no-rotation``)
FULL_NO_ROTATION = _full_plan("full-no-rotation", 24, NOVEL_4, random_recipe="baseline")
#: today's plan with the image models' random split on the random recipe of the first scoring of
#: the view rotation (2026-12-24, third session: configs/baseline.toml turned by up to 2 deg, the
#: paper's orientation weight, 24 epochs), that today's recipe is compared with
#: (``--accuracy-plan full-24``)
FULL_24 = _full_plan("full-24", 24, NOVEL_4, random_recipe="baseline", random_overrides=("data.augment.rotate_deg=2.0",))
PLANS = {plan.name: plan for plan in (FULL, FULL_RANDOM_384, FULL_RANDOM_192, FULL_RANDOM_96, FULL_RANDOM_48, FULL_NOVEL_4, FULL_24, FULL_COUNT, FULL_8, FULL_NO_ROTATION)}
QUICK = AccuracyPlan(
    "quick", 1.0, ("shapes_rotation",), ("shapes_6dof",),
    {"splstm-compact": Budget(1, 32), "posenet-compact": Budget(1, 32), "retrieval-compact": Budget(1, 32),
     "posenet": Budget(1, 8), "bayesian-posenet": Budget(1, 8)},
    fractions=(0.5, 1.0), mc_samples=2)


def reduce_plan(plan: AccuracyPlan, *, models: tuple[str, ...] | None = None, sequences: tuple[str, ...] | None = None,
                num_seeds: int | None = None, duration_s: float | None = None,
                splits: tuple[str, ...] | None = None, levers: tuple[str, ...] = ()) -> AccuracyPlan:
    """``plan`` restricted to some models / sequences / splits ("random", "novel") / the first
    seeds, or shorter sequences, with ``levers`` (config overrides, :attr:`AccuracyPlan.levers`)
    added; named "<plan> reduced" when anything changed."""
    if splits is not None and not set(splits) <= set(SPLIT_KINDS):
        raise ValueError(f"splits are {' and '.join(SPLIT_KINDS)}, not {', '.join(sorted(set(splits) - set(SPLIT_KINDS)))}")
    budgets = {m: b for m, b in plan.budgets.items() if models is None or m in models}
    unknown = set(models or ()) - set(plan.budgets)
    if unknown:
        raise ValueError(f"no budget for {', '.join(sorted(unknown))}; known: {', '.join(plan.budgets)}")
    if num_seeds is not None:
        budgets = {m: replace(b, seeds=b.seeds[:max(1, num_seeds)]) for m, b in budgets.items()}
    def keep(names: tuple[str, ...], split: str) -> tuple[str, ...]:
        if splits is not None and split not in splits:
            return ()
        return tuple(n for n in names if sequences is None or n in sequences)

    new = replace(plan, budgets=budgets, random_sequences=keep(plan.random_sequences, "random"),
                  novel_sequences=keep(plan.novel_sequences, "novel"),
                  duration_s=plan.duration_s if duration_s is None else duration_s,
                  levers=plan.levers + tuple(levers))
    if new != plan:
        new = replace(new, name=f"{plan.name}, reduced")
    if not new.experiments() or not new.budgets:
        raise ValueError("the reduced plan has no experiment left")
    return new


# ------------------------------------------------------------------------------------ the runs
#: the suites: "test" is sealed (scored by the plan alone, every scoring in the ledger); "dev" is
#: where recipes and levers are chosen, on its validation parts (its runs score those, not its test
#: parts). The dev suite's seed is the one the generator and the recipes were tuned on.
SUITE_SEEDS = {"dev": 0, "test": 7}
SUITES = tuple(SUITE_SEEDS)


def _recipe(budget: Budget, split: str, model: str, random_recipe: str | None = None) -> str:
    """The packaged config a run of ``model`` under ``budget`` trains ``split`` with: on the novel
    split with ``novel_recipe`` the model's novel recipe ("novel", "points-novel"), otherwise the
    model's random-split recipe ("random", "points" for a point model, "baseline" for a PoseNet)
    under the plan's budget, ``random_recipe`` (the plan's) in place of "random"."""
    from eventpose.config import default_recipe

    model = budget.model or model
    if budget.novel_recipe and split == "novel":
        return default_recipe(model, "novel")
    recipe = default_recipe(model, "random")
    return random_recipe if random_recipe and recipe == "random" else recipe


def _random_recipe_text(random_recipe: str | None, overrides: tuple[str, ...] = ()) -> str:
    """How the plan's description names the random-split recipes (the image models' from its file
    with the plan's ``overrides`` of it)."""
    from eventpose.config import load_config

    name = random_recipe or "random"
    config = load_config(name, list(overrides))
    options, data = config.model.options, config.data
    height, width = options.get("input_size") or (180, 240)
    networks = "two networks" if options.get("branches", 1) == 2 else "one network"
    window = (f"windows of the last {data.window_events} events" if data.window == "count"
              else "windows between the stamps")
    loss = "the learned loss weighting" if config.loss.name == "learned" else "the paper's loss on normalised positions"
    if config.loss.name != "learned" and config.loss.beta not in (None, 1.0):
        loss += f", the orientation term weighted {config.loss.beta:g} (loss.beta)"
    rotation = data.augment.get("rotate_deg", 0.0)
    turned = f", views turned by up to {rotation:g} deg (data.augment.rotate_deg)" if rotation else ""
    source = f"configs/{name}.toml" + (f" with {', '.join(overrides)}" if overrides else "")
    cadence = f", validated every {config.eval_every} epochs (eval_every)" if config.eval_every > 1 else ""
    return (f"random recipe otherwise ({source} for an image model: {networks} at {height} x {width} on "
            f"{window}{turned}, {loss}{cadence}, {config.optim.optimizer} at lr {config.optim.lr:g}, {config.optim.schedule}; "
            "configs/points.toml for a point model: the same optimiser and loss with 1024 events a window; "
            "configs/baseline.toml for a PoseNet)")


def run_config(plan: AccuracyPlan, model: str, budget: Budget, seed: int, split: str):
    """The training config of one run: the random-split recipe with the model's budget and the
    plan's protocol, or on the novel split for a budget with ``novel_recipe`` the model's novel
    recipe (its epochs ``budget.novel_epochs`` where set); the seeds, split, model and threads
    always from the plan, and on the novel split the matched validation
    (:func:`eventpose.data.splits.matched_validation`) for every model."""
    from eventpose.config import load_config

    model = budget.model or model
    recipe = _recipe(budget, split, model, plan.random_recipe)
    common = [f"seed={seed}", f"split_seed={plan.split_seed}", f'split="{split}"', f'model.name="{model}"']
    if split == "novel":
        common.append('data.validation="matched"')
    if plan.threads:
        common.append(f"threads={plan.threads}")
    if budget.novel_recipe and split == "novel":
        if budget.novel_epochs is not None:
            common.append(f"optim.epochs={budget.novel_epochs}")
        return load_config(recipe, common + list(plan.recipe_overrides.get(recipe, ())) + list(plan.levers))
    overrides = [f"optim.epochs={budget.epochs}", f"optim.batch_size={budget.batch_size}",
                 f"data.train_stride={plan.train_stride}"] + common
    if plan.max_train_images is not None:
        overrides.append(f"data.max_train_images={plan.max_train_images}")
    overrides += list(plan.recipe_overrides.get(recipe, ()))
    if _recipe(budget, split, model) == "random":  # an image model's random-split recipe
        overrides += list(plan.random_overrides)
    return load_config(recipe, overrides + list(plan.levers))


#: config keys added after records were written, with the value that does what a config without
#: them did: left out of the hashes at that value, so that adding a setting (off by default) keeps
#: every recorded run's recipe version and key; set to anything else, they count
LATER_DEFAULTS = {"data": {"window": "time", "window_events": None, "speed_min": 1.0, "speed_max": 1.0}}


def hashed_config(config) -> dict:
    """The config's values as the hashes see them: :data:`LATER_DEFAULTS` at their value left out."""
    values = config.to_dict()
    for section, defaults in LATER_DEFAULTS.items():
        table = values.get(section)
        if isinstance(table, dict):
            values[section] = {k: v for k, v in table.items() if not (k in defaults and v == defaults[k])}
    return values


def recipe_hash(config) -> str:
    """A recipe version: the content hash of a run's resolved config without the model's seed (the
    seeds of one recipe share it). A changed value is a new version; a changed comment is not."""
    from benchmarks.evidence import content_hash

    values = hashed_config(config)
    values.pop("seed", None)
    return content_hash(values)


def _protocol(plan: AccuracyPlan, model: str, suite: str) -> dict:
    """How a run is scored, beyond its config: part of its key."""
    budget = plan.budgets[model]
    return {"suite": suite, "scored_part": "val" if suite == "dev" else "test",
            "max_test_windows": plan.max_test_windows, "fractions": list(plan.fractions_of(model)),
            "mc_samples": plan.mc_samples, "point_draws": budget.point_draws,
            **({"train_sensor": budget.train_sensor} if budget.train_sensor else {})}


def run_key(config, protocol: dict, data: dict, code: str) -> str:
    """The key of a run: everything that changes its outcome (config, scoring protocol, data
    fingerprint, code hash, torch's version)."""
    import torch

    from benchmarks.evidence import content_hash

    return content_hash({"config": hashed_config(config), "protocol": protocol, "data": data, "code": code,
                         "torch": torch.__version__})


#: a run whose best validation score improved by less than this share in the last quarter of its
#: epochs (against the best before) had plateaued when its budget ran out
PLATEAU_GAIN = 0.02


def late_gain(val_scores: list[float]) -> float | None:
    """The relative improvement of the best validation score of the last quarter of the epochs
    (at least one) over the best before it; None with fewer than 2 validated epochs.

    >>> late_gain([1.0, 0.5, 0.4, 0.39])
    0.025
    """
    scores = [float(v) for v in val_scores if v == v]  # NaN: an epoch without validation
    if len(scores) < 2:
        return None
    last = max(1, len(scores) // 4)
    before, after = min(scores[:-last]), min(scores[-last:])
    return round((before - after) / before, 6) if before > 0 else None


def _val_scores(run: Path) -> list[float]:
    from eventpose.runs.folder import RunFolder, read_metrics_csv

    return [float(v) for v in read_metrics_csv(RunFolder.of(run).metrics)["val_score"]]


def _scored_part(split, suite: str):
    """The split a run is scored on: the test suite's test part, the dev suite's validation part
    (levers are chosen there: the dev suite's test parts are not looked at either)."""
    return split if suite != "dev" else replace(split, test=split.val)


def _train_and_score(plan: AccuracyPlan, model: str, budget: Budget, seed: int, split: str, seq, run: Path,
                     suite: str, shifts: dict | None = None, trained_on=None) -> dict:
    """Train one run and score it; ``shifts``: {sensor shift: the same sequence simulated with that
    sensor}, whose scored windows (the same ground truth, so the same windows) it is also scored on;
    ``trained_on``: the sequence it trains on instead of ``seq`` (another sensor's, the same ground
    truth)."""
    from benchmarks.common import machine_info
    from benchmarks.evidence import (
        code_hash,
        data_fingerprint,
        git_commit,
        imported_modules,
        ranges,
        round_list,
        utc_now,
    )
    from eventpose.config import window_options
    from eventpose.data.windows import sequence_windows
    from eventpose.evaluation.evaluate import evaluate_checkpoint
    from eventpose.evaluation.metrics import summarize_errors
    from eventpose.runs.checkpoint import load_checkpoint
    from eventpose.runs.folder import find_checkpoint
    from eventpose.training.batches import num_batches
    from eventpose.training.train import shared_with_training, train

    config = run_config(plan, model, budget, seed, split)
    t0 = time.perf_counter()
    if trained_on is not None and not np.array_equal(trained_on.poses.t, seq.poses.t):
        raise RuntimeError(f"{trained_on.path}: another sensor's sequence with other ground truth than {seq.path}")
    train(config, [trained_on or seq], run, progress=False, force=True)  # one without its record starts over
    train_s = time.perf_counter() - t0
    val_scores = _val_scores(run)
    ckpt = load_checkpoint(find_checkpoint(run)[1])
    recorded = ckpt.sequences[0].split
    shared = shared_with_training(config, seq, sequence_windows(seq, **window_options(config.data)), recorded)
    scored = replace(ckpt, sequences=[replace(ckpt.sequences[0], split=_scored_part(recorded, suite))])
    t0 = time.perf_counter()
    # the floors are computed once per (split, sequence) by run_accuracy, not per seed
    evaluation = evaluate_checkpoint(scored, [seq], fractions=plan.fractions_of(model), mc_samples=plan.mc_samples,
                                     time_inference_repeats=3, floors=False, max_test_windows=plan.max_test_windows,
                                     point_draws=budget.point_draws)
    shifted = {}
    for shift, other in (shifts or {}).items():
        if other.name != seq.name or len(other.poses) != len(seq.poses) or not np.array_equal(other.poses.t, seq.poses.t):
            raise RuntimeError(f"{other.path}: the {shift} sensor's sequence has other ground truth than {seq.path}")
        moved = evaluate_checkpoint(scored, [other], fractions=(), mc_samples=plan.mc_samples, time_inference_repeats=1,
                                    floors=False, max_test_windows=plan.max_test_windows,
                                    point_draws=budget.point_draws)
        shifted[shift] = {"data": data_fingerprint(other.path),
                          **{k: moved.results.sequences[0][k] for k in SUMMARY_KEYS},
                          "errors": {"position_m": round_list(moved.sequences[0].position_error_m),
                                     "orientation_deg": round_list(moved.sequences[0].orientation_error_deg)}}
    eval_s = time.perf_counter() - t0
    evaluated = evaluation.sequences[0]
    modules = imported_modules()
    code = code_hash(modules)
    protocol = _protocol(plan, model, suite)
    data = data_fingerprint(seq.path)
    return {
        "key": run_key(config, protocol, data, code), "recipe_hash": recipe_hash(config),
        "model": model, "seed": seed, "split": split, "sequence": seq.name, "recipe": _recipe(budget, split, model, plan.random_recipe),
        "suite": suite, "config": config.to_dict(), "protocol": protocol, "data": data, "code_hash": code,
        "modules": modules, "commit": git_commit(), "machine": machine_info(), "scored_at": utc_now(),
        "epochs": config.optim.epochs, "batch_size": config.optim.batch_size, "point_draws": budget.point_draws,
        "steps": config.optim.epochs * num_batches(len(recorded.train), config.optim.batch_size),
        "train_s": round(train_s, 1), "eval_s": round(eval_s, 1),
        "inference_ms_per_pose": round(float(evaluation.results.inference_ms_batch1), 3),
        "val_scores": round_list(val_scores), "late_gain": late_gain(val_scores),
        "num_train": int(len(recorded.train)), "train": ranges(recorded.train),
        "test": _scored_test(plan, _scored_part(recorded, suite).test),
        # the share of the scored windows' events that lie in training windows, on average (0: the paper's)
        "shared_events": round(shared["val" if suite == "dev" else "test"], 4),
        "errors": {"position_m": round_list(evaluated.position_error_m),
                   "orientation_deg": round_list(evaluated.orientation_error_deg)},
        # the poses it predicted on those windows and their labels (p m, q x y z w), so that runs can
        # be combined afterwards (an ensemble of models) on exactly the windows they were scored on
        "predicted": [round_list(row, 5) for row in evaluated.predicted],
        "labels": [round_list(row, 6) for row in evaluated.groundtruth],
        **{k: evaluation.results.sequences[0][k] for k in SUMMARY_KEYS},
        "robustness": {str(r["fraction"]): {k: r["sequences"][0][k] for k in SUMMARY_KEYS}
                       for r in evaluation.results.robustness},
        **({"sensor_shifts": shifted} if shifted else {}),
        **({"train_data": data_fingerprint(trained_on.path)} if trained_on is not None else {}),
        **({"levers": list(plan.levers)} if plan.levers else {}),
        # a retrieval run's own descriptor's nearest training window, k = 1, on the same windows
        **({"learned_floor": {**summarize_errors(*evaluated.learned_errors),
                              "errors": {"position_m": round_list(evaluated.learned_errors[0]),
                                         "orientation_deg": round_list(evaluated.learned_errors[1])}}}
           if evaluated.learned_errors is not None else {}),
    }


def _floor_configs(plan: AccuracyPlan, name: str, split_kind: str) -> list:
    return [run_config(plan, model, budget, 0, split_kind) for model, budget in plan.budgets.items()
            if budget.runs(split_kind, name)] or [run_config(plan, *next(iter(plan.budgets.items())), 0, split_kind)]


def _floors(plan: AccuracyPlan, seq, windows, split_kind: str, suite: str) -> dict:
    """The three floors of one (split, sequence), fitted on every window its models train on:
    the union of the splits train() makes from each model's config (the model seed plays no
    part; with a plan's stride and the novel recipe's, each model's windows are a subset of the
    union, so no model saw a window the floors did not), with the robustness fractions (only the
    nearest image depends on them), the per-window errors at every event, the ratios oracle / mean
    pose of the scored part and of the validation part."""
    from benchmarks.evidence import ranges, round_list
    from eventpose.data.splits import part_speeds, solvability
    from eventpose.data.windows import window_labels
    from eventpose.evaluation.floors import oracle_to_mean, sequence_floor_errors
    from eventpose.evaluation.metrics import summarize_errors
    from eventpose.training.train import run_split

    configs = _floor_configs(plan, seq.name, split_kind)
    labels = window_labels(windows, seq.poses).as_array()
    splits = [run_split(config, len(windows), poses=labels, times=windows.t_end) for config in configs]
    train = np.unique(np.concatenate([s.train for s in splits]))
    strides = {c.data.train_stride for c in configs}
    caps = {c.data.max_train_images for c in configs}
    fractions = sorted({*plan.all_fractions(), 1.0})
    scored_part = _scored_part(splits[0], suite)
    test = np.asarray(_scored_test(plan, scored_part.test), dtype=np.int64)
    errors = sequence_floor_errors(seq, windows, train, test, fractions=fractions,
                                   train_fraction=configs[0].data.fraction, factor=plan.nn_factor)
    scored = {f: {name: summarize_errors(*e[name]) for name in FLOORS} for f, e in errors.items()}
    out = {name: {**scored[1.0][name], "robustness": {str(f): scored[f][name] for f in fractions},
                  "errors": {"position_m": round_list(errors[1.0][name][0]),
                             "orientation_deg": round_list(errors[1.0][name][1])}} for name in FLOORS}
    parts = {"test": splits[0].test, "validation": splits[0].val}
    ratios = {f"{part}_{key}": value for part, index in parts.items() if len(index)
              for key, value in zip(RATIO_KEYS, solvability(labels[train], labels[index]))}
    ratios.update(part_speeds(labels, windows.t_end, parts))
    return {**out, **oracle_to_mean(scored[1.0]), **ratios, "validation": splits[0].validation,
            "split_seed": plan.split_seed, "train_stride": min(strides),
            "max_train_images": None if None in caps else max(caps), "max_test_windows": plan.max_test_windows,
            "num_train": int(len(train)), "train": ranges(train), "test": test.tolist()}


def _scored_test(plan: AccuracyPlan, test) -> list[int]:
    """The windows a run is scored on: all, or the plan's evenly spaced subset."""
    from eventpose.data.splits import thin_training

    test = np.asarray(test, dtype=np.int64)
    if plan.max_test_windows is not None:
        test = thin_training(test, max_images=plan.max_test_windows)
    return [int(i) for i in test]


def _run_dir(out: Path, task: tuple[str, str, str, int]) -> Path:
    split, name, model, seed = task
    return out / "runs" / split / name / model / f"seed{seed}"


def _record_dir(results: Path, task) -> Path:
    split, name, model, seed = task
    return results / "runs" / split / name / model / f"seed{seed}"


def other_bytes(results: Path, names, data: Path) -> list[str]:
    """The sequences of ``names`` (folders under ``data``) that a suite's committed floors records
    under ``results`` know by their simulation stamp, but never by these bytes: simulated here by
    a machine whose floating point differs (:func:`benchmarks.evidence.same_sequence`)."""
    from benchmarks.evidence import data_fingerprint, read_records, same_sequence

    other = []
    for name in names:
        here = data_fingerprint(data / name)
        known = [f["data"] for split in SPLIT_KINDS for f in read_records(results / "floors" / split / name)]
        if here not in known and any(same_sequence(d, here) for d in known):
            other.append(name)
    return other


def _done(plan: AccuracyPlan, out: Path, task, results: Path | None = None, suite: str = "test") -> dict | None:
    """The committed record of ``task`` whose key is the key the run would have now (its config
    under this plan, the scoring protocol, the data, the code of the modules it imported), else
    None. The earliest such record when several (a record is never overwritten). On the test
    suite also a record of the same recipe version (the config without the seed), protocol and
    sequence under other code, or on the same sequence simulated by a machine whose floating point
    gave other bytes (:func:`benchmarks.evidence.same_sequence`): the tables quote a recipe
    version's first scoring, so scoring it again would only look at the test suite once more."""
    from benchmarks.evidence import code_hash, data_fingerprint, same_sequence

    results = _results_dir(results, out, suite, plan)
    folder = _record_dir(results, task)
    if not folder.exists():
        return None
    split, name, model, seed = task
    config = run_config(plan, model, plan.budgets[model], seed, split)
    protocol = _protocol(plan, model, suite)
    data = data_fingerprint(out / "data" / name)
    version = recipe_hash(config)
    found = []
    for path in sorted(folder.glob("*.json")):
        record = json.loads(path.read_text())
        wanted = set(plan.sensor_shifts) if split == "novel" else set()
        same_version = suite == "test" and (record.get("recipe_hash"), record.get("protocol")) == (
            version, protocol) and same_sequence(record.get("data"), data)
        if ((same_version or record.get("key") == run_key(config, protocol, data, code_hash(record.get("modules", []))))
                and wanted <= set(record.get("sensor_shifts", {}))):
            found.append(record)
    return min(found, key=lambda r: r["scored_at"]) if found else None


def _results_dir(results: Path | None, out: Path, suite: str, plan: AccuracyPlan | None = None) -> Path:
    """Where a suite's records go: ``results``/suite when given; else the committed
    benchmarks/results/test for the full plan (or a reduction of it) on the test suite, and the run
    folder's results/<suite> for anything else (the dev suite, where levers are chosen, and the
    quick plan are not committed)."""
    from benchmarks.evidence import RESULTS_DIR

    if results is not None:
        return Path(results) / suite
    committed = suite == "test" and (plan is None or plan.name.split(",")[0] in PLANS)
    return RESULTS_DIR / suite if committed else Path(out) / "results" / suite


def _run_task(plan: AccuracyPlan, out: Path, task, results: Path, suite: str) -> dict:
    """Train and score one (split, sequence, model, seed); writes its record (also in a worker)."""
    from benchmarks.evidence import write_json
    from eventpose.io import read_sequence

    split, name, model, seed = task
    run = _run_dir(out, task)
    shifts = {shift: read_sequence(_shift_data(out, shift) / name)
              for shift in (plan.sensor_shifts if split == "novel" else ())}
    budget = plan.budgets[model]
    trained_on = None if budget.train_sensor is None else (
        shifts.get(budget.train_sensor) or read_sequence(_shift_data(out, budget.train_sensor) / name))  # read once
    record = _train_and_score(plan, model, budget, seed, split, read_sequence(out / "data" / name), run,
                              suite, shifts, trained_on)
    write_json(_record_dir(results, task) / f"{record['key']}.json", record)
    return record


def _eta(done: int, total: int, elapsed_s: float, done_cost: float = 0.0, left_cost: float = 0.0) -> str:
    """ "k of N runs done, about M min left" from the pace so far: the time per unit of
    :func:`_cost` of the runs done times the cost of those left (the runs differ 50-fold), or per
    run when no costs are given."""
    if not done:
        return f"0 of {total} runs done"
    left = elapsed_s * left_cost / done_cost if done_cost > 0 else elapsed_s / done * (total - done)
    return f"{done} of {total} runs done, {elapsed_s / 60:.0f} min so far, about {left / 60:.0f} min left"


def exit_with_parent(parent: int, every_s: float = 1.0) -> None:
    """A worker process's initializer: a daemon thread ends the worker once its parent ``parent``
    is gone (a killed bench's workers would otherwise train on and write records beside the next
    invocation, with no ledger line; issue 27's posenet-compact scoring of 2026-12-25)."""
    import threading

    def watch():
        while os.getppid() == parent:
            time.sleep(every_s)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _run_tasks(plan: AccuracyPlan, out: Path, tasks: list, jobs: int, say: Callable[[str], None],
               results: Path, suite: str) -> list[dict]:
    """Run ``tasks``: in this process, or in ``jobs`` worker processes (spawned, one torch thread
    each with the plan's ``threads``, each ending when this process is killed), the slowest models
    first so the workers finish together; each finished run says how many are done and an estimate
    of the time left."""
    from benchmarks.evidence import LEDGER_NAME, append_ledger, utc_now

    t0 = time.perf_counter()
    finished: list[dict] = []

    invocation = f"{utc_now()} pid {os.getpid()}"

    costs = {t: _cost(plan, t) for t in tasks}
    completed: set = set()

    def report(task, result):
        finished.append(result)
        completed.add(task)
        if suite == "test":  # every scoring of the test suite, as it happens
            append_ledger(results.parent / LEDGER_NAME, ledger_line(result, plan, invocation, jobs))
        split, name, model, seed = task
        say(f"[{split}] {name} {model} seed {seed}: median {result['median_position_m']:.3f} m, "
            f"{result['median_orientation_deg']:.2f} deg (train {result['train_s']:.0f} s, eval {result['eval_s']:.0f} s); "
            + _eta(len(finished), len(tasks), time.perf_counter() - t0, sum(costs[t] for t in completed),
                   sum(costs[t] for t in tasks if t not in completed)))

    if jobs <= 1 or len(tasks) <= 1:
        for task in tasks:
            split, name, model, seed = task
            say(f"[{split}] {name} {model} seed {seed}: training ({_recipe(plan.budgets[model], split, model, plan.random_recipe)} recipe)")
            report(task, _run_task(plan, out, task, results, suite))
        return finished
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    slow_first = sorted(tasks, key=lambda t: -_cost(plan, t))
    say(f"running {len(tasks)} runs in {jobs} worker processes")
    with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"),
                             initializer=exit_with_parent, initargs=(os.getpid(),)) as pool:
        futures = {pool.submit(_run_task, plan, out, task, results, suite): task for task in slow_first}
        for future in as_completed(futures):
            report(futures[future], future.result())
    return finished


def ledger_line(record: dict, plan: AccuracyPlan, invocation: str, jobs: int) -> dict:
    """The ledger's line for one scored run: when, which code, which plan and invocation, the
    model's recipe version on its split, the run's key, its median errors and the simulator
    version of the suite it was scored on."""
    from benchmarks.evidence import suite_version_of

    return {"time": record["scored_at"], "invocation": invocation, "commit": record["commit"], "plan": plan.name,
            "suite": record["suite"], "suite_seed": plan.suite_seed, "jobs": jobs, "split": record["split"],
            "sequence": record["sequence"], "model": record["model"], "seed": record["seed"],
            "recipe": record["recipe"], "recipe_hash": record["recipe_hash"], "key": record["key"],
            "median_position_m": round(record["median_position_m"], 5),
            "median_orientation_deg": round(record["median_orientation_deg"], 4),
            "suite_version": suite_version_of(record)}


def _cost(plan: AccuracyPlan, task) -> float:
    """A run's relative cost, for ordering the workers' queue: epochs times training windows times
    the model's slowness."""
    split, _, model, seed = task
    config = run_config(plan, model, plan.budgets[model], seed, split)
    return config.optim.epochs * (0.63 / config.data.train_stride) * SLOWNESS.get(config.model.name, 1.0)


#: relative time per epoch and training window, for ordering the work of parallel workers and the
#: time left: measured in the full plan of 2026-12-21 (novel split, seconds per unit of cost:
#: splstm-compact 52, pep-compact 60, posenet 220: a thinned VGG16 run's time goes to validating
#: its unthinned validation part, which the cost does not count, hence 100 rather than 25);
#: retrieval-compact's 1.4 is an estimate, not a measurement (the compact backbone, plus a pass over
#: the training windows to index them before each validation)
SLOWNESS = {"splstm-compact": 1.0, "posenet-compact": 1.0, "pep-compact": 2.3, "pep-tiny": 1.0, "posenet": 100.0,
            "bayesian-posenet": 100.0, "splstm-vgg16": 300.0, "retrieval-compact": 1.4}


def _floors_record(plan: AccuracyPlan, out: Path, results: Path, split: str, name: str, suite: str, seq) -> dict:
    """The floors of (split, sequence): the committed record keyed by what they depend on (the
    models' configs, which make the union of training windows, the protocol, the data, the code),
    computed and written when there is none."""
    from benchmarks.evidence import (
        code_hash,
        content_hash,
        data_fingerprint,
        imported_modules,
        utc_now,
        write_json,
    )
    from eventpose.data.windows import sequence_windows

    folder = results / "floors" / split / name
    data = data_fingerprint(out / "data" / name)
    basis = {"configs": [hashed_config(c) for c in _floor_configs(plan, name, split)], "fractions": list(plan.all_fractions()),
             "nn_factor": plan.nn_factor, "max_test_windows": plan.max_test_windows, "suite": suite, "data": data}
    for path in sorted(folder.glob("*.json")) if folder.exists() else ():
        record = json.loads(path.read_text())
        if record.get("key") == content_hash({**basis, "code": code_hash(record.get("modules", []))}):
            return record
    floors = _floors(plan, seq, sequence_windows(seq), split, suite)
    modules = imported_modules()
    record = {"key": content_hash({**basis, "code": code_hash(modules)}), "modules": modules, "split": split,
              "sequence": name, "suite": suite, "data": data, "scored_at": utc_now(), **floors}
    write_json(folder / f"{record['key']}.json", record)
    return record


def check_levers(plan: AccuracyPlan, suite: str) -> None:
    """ValueError for a plan with levers on another suite than the dev suite."""
    if plan.levers and suite != "dev":
        raise ValueError(f"levers ({', '.join(plan.levers)}) are tried on the dev suite (--accuracy-suite dev); the "
                         "test suite scores the recipes as they stand: put a lever kept into its recipe file")


def shared_events_of(config, seq) -> dict[str, float]:
    """{"val", "test"}: the share of the events of a run's validation and test windows that lie in
    its training windows, on average (:func:`eventpose.training.train.shared_with_training`), from its
    ``config`` and the sequence alone: nothing trains."""
    from eventpose.config import window_options
    from eventpose.data.windows import sequence_windows, window_labels
    from eventpose.training.train import run_split, shared_with_training

    windows = sequence_windows(seq, **window_options(config.data))
    recorded = run_split(config, len(windows), 0, window_labels(windows, seq.poses).as_array(), windows.t_end)
    return shared_with_training(config, seq, windows, recorded)


def refuse_shared_events(plan: AccuracyPlan, model: str, budget: Budget, split: str, seq) -> None:
    """RuntimeError, before anything trains, where a run's test windows share more than
    :data:`~eventpose.training.train.SHARED_EVENTS_LIMIT` of their events (on average) with its
    training windows: the sealed suite would score recall of training inputs, not relocalization."""
    from eventpose.training.train import SHARED_EVENTS_LIMIT

    config = run_config(plan, model, budget, budget.seeds[0], split)
    shared = shared_events_of(config, seq)["test"]
    if shared > SHARED_EVENTS_LIMIT:
        window = config.data
        raise RuntimeError(f"{seq.path or seq.name}: {model}'s test windows on the {split} split share "
                           f"{100 * shared:.0f} % of their events with its training windows on average ({window.window} windows"
                           f"{f' of {window.window_events} events' if window.window == 'count' else ''}): the sealed "
                           "suite would score recall of training inputs, not relocalization; refused")


def run_accuracy(plan: AccuracyPlan, out: str | Path, *, say: Callable[[str], None] = lambda s: None,
                 jobs: int = 1, suite: str = "test", results: str | Path | None = None) -> dict:
    """Simulate (or reuse) ``suite``'s sequences in ``out/data`` (suite seed :data:`SUITE_SEEDS`),
    run every experiment of ``plan`` whose record is not there yet (in ``jobs`` worker processes
    when > 1; records under ``results``/``suite``, by default the committed benchmarks/results for
    the test suite), append the invocation to the ledger when it scored the test suite, and return
    ``{"plan", "plan_text", "suite", "runs": [records], "sanity": [floors records], "wall_s",
    "runs_s"}`` (also written to ``out/accuracy.json``). RuntimeError when a run did not train or
    test on the windows its floors were fitted on."""
    import torch

    from benchmarks.evidence import from_ranges
    from eventpose.io import read_sequence
    from eventpose.simulate import GENERATOR_VERSION, simulate_suite, simulation_stamp

    if suite not in SUITE_SEEDS:
        raise ValueError(f"suites are {' and '.join(SUITES)}, not {suite!r}")
    check_levers(plan, suite)
    for key, budget in plan.budgets.items():
        if budget.train_sensor is not None and (budget.train_sensor not in plan.sensor_shifts or any(
                sp != "novel" for sp, n in plan.experiments() if budget.runs(sp, n))):
            raise ValueError(f"{key} trains on the {budget.train_sensor} sensor: the plan must simulate it "
                             "(sensor_shifts) and the budget run the novel split only")
    plan = replace(plan, suite_seed=SUITE_SEEDS[suite])
    from benchmarks.common import load_average
    from benchmarks.evidence import utc_now

    out = Path(out)
    results_dir = _results_dir(None if results is None else Path(results), out, suite, plan)
    t_start, started, load = time.perf_counter(), utc_now(), load_average()
    names = tuple(dict.fromkeys(s for _, s in plan.experiments()))
    data = out / "data"
    missing = tuple(n for n in names if not (data / n / "events.txt").exists())
    if missing:
        say(f"simulating {', '.join(missing)} ({plan.duration_s:g} s each, the {suite} suite: seed "
            f"{plan.suite_seed}) into {data}")
        simulate_suite(data, plan.duration_s, seed=plan.suite_seed, names=missing, jobs=max(1, jobs))
    shifted = tuple(dict.fromkeys(s for sp, s in plan.experiments() if sp == "novel")) if plan.sensor_shifts else ()
    for shift in plan.sensor_shifts:
        folder = _shift_data(out, shift)
        missing = tuple(n for n in shifted if not (folder / n / "events.txt").exists())
        if missing:
            say(f"simulating {', '.join(missing)} with the {shift} sensor into {folder}")
            config, calibration = shifted_sensor(shift, 240, 180)
            simulate_suite(folder, plan.duration_s, seed=plan.suite_seed, names=missing, jobs=max(1, jobs),
                           config=config, calibration=calibration)
    for name in names:
        stamp = simulation_stamp(data / name)
        version = 1 if stamp is None else stamp["generator_version"]
        if version != GENERATOR_VERSION or (stamp or {}).get("scene_seed", plan.suite_seed) != plan.suite_seed:
            raise RuntimeError(f"{data / name} was simulated by version {version} of the simulator with suite seed "
                               f"{(stamp or {}).get('scene_seed')}; this is version {GENERATOR_VERSION} and the {suite} "
                               f"suite's seed is {plan.suite_seed}: remove {out} or choose another --accuracy-out")
    other = other_bytes(results_dir, names, data)
    if other:
        say(f"the {suite} suite's {', '.join(other)} simulated here {'differ' if len(other) > 1 else 'differs'} in "
            "bytes from what its committed records "
            f"were scored on (the same simulation stamp; this machine's floating point, numpy's SIMD "
            f"{numpy_simd() or 'unknown'}): "
            + ("a recipe version scored already is not scored again; a new run trains on these bytes"
               if suite == "test" else "their runs are scored anew (a run's key holds the bytes)"))
    threads_before = torch.get_num_threads()
    sanity, pending, order, found = [], [], [], {}
    try:
        for split, name in plan.experiments():
            seq = read_sequence(data / name)
            if abs(float(seq.poses.t[-1] - seq.poses.t[0]) - plan.duration_s) > 0.01:
                raise RuntimeError(f"{data / name} is {seq.poses.t[-1] - seq.poses.t[0]:.2f} s long, the plan wants "
                                   f"{plan.duration_s:g} s: remove {data} or choose another --accuracy-out")
            say(f"[{split}] {name}: floors")
            sanity.append(_floors_record(plan, out, results_dir, split, name, suite, seq))
            for model, budget in plan.budgets.items():
                if not budget.runs(split, name):
                    continue
                for seed in budget.seeds:
                    task = (split, name, model, seed)
                    order.append(task)
                    record = _done(plan, out, task, results_dir.parent, suite)
                    if record is not None:
                        say(f"[{split}] {name} {model} seed {seed}: recorded already")
                        found[task] = record
                    else:
                        if suite == "test" and seed == budget.seeds[0]:
                            refuse_shared_events(plan, model, budget, split, seq)
                        pending.append(task)
        new = _run_tasks(plan, out, pending, jobs, say, results_dir, suite)
    finally:
        torch.set_num_threads(threads_before)
    found.update({(r["split"], r["sequence"], r["model"], r["seed"]): r for r in new})
    runs = []
    for task in order:
        result = found[task]
        split, name, _, _ = task
        floors = next(s for s in sanity if (s["split"], s["sequence"]) == (split, name))
        if not set(from_ranges(result["train"])) <= set(from_ranges(floors["train"])) or floors["test"] != result["test"]:
            raise RuntimeError(f"{_run_dir(out, task)}: the model trained on a window the floors were not fitted on, "
                               "or was scored on other windows")
        runs.append(result)
    wall_s = time.perf_counter() - t_start
    if new:
        write_invocation(results_dir, plan=plan, started=started, wall_s=wall_s, jobs=jobs,
                         keys=[r["key"] for r in new], reused=len(found) - len(new), load=load)
    summary = {"plan": plan.name, "plan_text": plan.describe(), "suite": suite, "runs": runs, "sanity": sanity,
               "wall_s": wall_s,
               # what the runs took when they ran (a resumed invocation reuses them)
               "runs_s": float(sum(r["train_s"] + r["eval_s"] for r in runs))}
    (out / "accuracy.json").write_text(json.dumps(summary))
    return summary


# ---------------------------------------------------------------------------------- the tables
@dataclass(frozen=True)
class Cell:
    """A method's figures on one sequence: median over seeds, and the range when several."""

    values: dict[str, float]
    low: dict[str, float]
    high: dict[str, float]
    num_seeds: int


def _cells(summary: dict, plan: AccuracyPlan) -> dict[tuple[str, str, str], Cell]:
    """(split, sequence, method) -> Cell; methods are the models and the three floors (one split
    per sequence: a floor is one figure, a model the median over its seeds)."""
    groups: dict[tuple[str, str, str], list[dict]] = {}
    for r in summary["runs"]:
        groups.setdefault((r["split"], r["sequence"], r["model"]), []).append(r)
    for s in summary["sanity"]:
        for method in FLOORS:
            groups.setdefault((s["split"], s["sequence"], method), []).append(s[method])
    cells = {}
    for key, items in groups.items():
        stats = {k: [it[k] for it in items] for k in SUMMARY_KEYS}
        for f in items[0]["robustness"]:
            for fig in MEDIAN_KEYS:
                stats[f"r{float(f)}:{fig}"] = [it["robustness"][f][fig] for it in items]
        cells[key] = Cell({k: float(np.median(v)) for k, v in stats.items()}, {k: float(np.min(v)) for k, v in stats.items()},
                          {k: float(np.max(v)) for k, v in stats.items()}, len(items))
    return cells


def _num(v: float) -> str:
    """3 decimals, or 3 significant digits below 0.01 (millimetre errors on a rotation sequence)."""
    return f"{v:.3f}" if abs(v) >= 0.01 or v == 0 else f"{v:.3g}"


def format_pair(p: float, o: float) -> str:
    return f"{_num(p)} m, {o:.2f}°" if o >= 0.01 else f"{_num(p)} m, {o:.3g}°"


def _fmt_cell(cell: Cell | None, pos: str, ori: str) -> str:
    if cell is None:
        return "-"
    text = format_pair(cell.values[pos], cell.values[ori])
    if cell.num_seeds > 1:
        text += (f" [{_num(cell.low[pos])}–{_num(cell.high[pos])} m, "
                 f"{cell.low[ori]:.2f}–{cell.high[ori]:.2f}°]")
    return text


def _average(cells, split: str, sequences, method: str, key: str) -> float | None:
    """Mean over ``sequences`` of a method's figure; None unless every sequence has it."""
    vals = [cells[(split, s, method)].values.get(key) if (split, s, method) in cells else None for s in sequences]
    return float(np.mean(vals)) if vals and None not in vals else None


def accuracy_tables(summary: dict, plan: AccuracyPlan) -> str:
    """The markdown tables of a :func:`run_accuracy` summary."""
    cells = _cells(summary, plan)
    methods = list(plan.budgets) + list(FLOORS)
    parts = []
    for split, title, sequences in (("random", "Table I: random split", plan.random_sequences),
                                    ("novel", "Table II: novel split", plan.novel_sequences)):
        if not sequences:
            continue
        labels = budget_labels(summary, plan, split)
        header = "| " + " | ".join(labels.get(m) or FLOOR_LABELS.get(m, m) for m in methods) + " |"
        for kind in ("median", "mean"):
            pos, ori = f"{kind}_position_m", f"{kind}_orientation_deg"
            lines = [f"**{title}, {kind} errors** (position m, orientation °; models with several seeds: median "
                     f"over seeds [range]; every seed trains on the one split of split seed {plan.split_seed}, so the "
                     "range is that of initialisation and shuffling only)", "",
                     "| sequence " + header, "|---|" + "---|" * len(methods)]
            for s in sequences:
                lines.append(f"| {s} | " + " | ".join(_fmt_cell(cells.get((split, s, m)), pos, ori) for m in methods) + " |")
            avg = []
            for m in methods:
                p, o = _average(cells, split, sequences, m, pos), _average(cells, split, sequences, m, ori)
                avg.append("-" if p is None else format_pair(p, o))
            lines.append("| **average** | " + " | ".join(avg) + " |")
            parts.append("\n".join(lines))
        compared = comparisons(summary, plan, split, sequences)
        verdicts = _verdict_lines(compared, plan, sequences)
        parts.append("\n".join(verdicts + _learned_floor_lines(summary, split, sequences)
                                + learned_floor_verdict(compared)
                                + _convergence_lines(summary, plan, split)
                                + _floor_lines(summary, cells, plan, split, sequences)))
        ratios = []
        for ours, theirs in (("splstm-compact", "posenet"), ("splstm-compact", "posenet-compact")):
            if ours in plan.budgets and theirs in plan.budgets:
                rp = _ratio(cells, split, sequences, theirs, ours, "median_position_m")
                ro = _ratio(cells, split, sequences, theirs, ours, "median_orientation_deg")
                if rp is not None:
                    ratios.append(f"- {theirs} : {ours} (average median errors): position x{rp:.2f}, orientation "
                                  f"x{ro:.2f}" + ("  (the paper, PoseNet : SP-LSTM: about x6 and x3)" if theirs == "posenet" else
                                                  "  (the LSTM's ablation)"))
        ratios += _point_lines(cells, plan, split, sequences)
        if ratios:
            parts.append("\n".join(ratios))
        parts.append(interval_table(compared, plan, split))
        parts.append("\n".join(_cost_lines(summary, plan, split) + _ledger_lines(summary, plan, split)))
        rob = [f"**Robustness ({split} split)**: average over sequences of the median errors when only the last "
               "fraction of each window's events is used", "",
               "| fraction " + header, "|---|" + "---|" * len(methods)]
        for f in plan.all_fractions():
            row = []
            for m in methods:
                p = _average(cells, split, sequences, m, f"r{f}:median_position_m")
                o = _average(cells, split, sequences, m, f"r{f}:median_orientation_deg")
                row.append("-" if p is None else format_pair(p, o))
            rob.append(f"| {f:g} | " + " | ".join(row) + " |")
        parts.append("\n".join(rob))
        if split == "novel":
            parts += shift_table(summary, cells, plan, sequences)
    return "\n\n".join(parts) + "\n"


def _learned_floor_lines(summary: dict, split: str, sequences) -> list[str]:
    """The learned nearest image's figures on ``split`` (the retrieval runs' own descriptors, k = 1:
    per sequence the median over seeds, then the average), where the plan has retrieval runs."""
    per = []
    for seq in sequences:
        runs = [r for r in summary["runs"] if r["split"] == split and r["sequence"] == seq and "learned_floor" in r]
        if runs:
            per.append((float(np.median([r["learned_floor"]["median_position_m"] for r in runs])),
                        float(np.median([r["learned_floor"]["median_orientation_deg"] for r in runs]))))
    if not per:
        return []
    p, o = (float(np.mean(v)) for v in zip(*per))
    note = "" if len(per) == len(sequences) else f" on {len(per)} of {len(sequences)} sequences"
    return [f"- {FLOOR_LABELS[LEARNED_FLOOR]}: average median errors {format_pair(p, o)}{note} (the retrieval runs' "
            "descriptors, median over their seeds; its intervals are in Comparisons below)"]


def learned_floor_verdict(compared: list[dict]) -> list[str]:
    """The plain answer to "does any model beat the lookup?": the models whose 95 % intervals
    against the learned nearest image (:func:`comparisons`) lie below 0 on both median errors, or,
    where none does, the sentence that retrieval is as good as the models on this split, with each
    figure's verdicts."""
    from benchmarks.evidence import verdict

    rows = [c for c in compared if c["b"] == LEARNED_FLOOR]
    if not rows:
        return []
    verdicts = {c["a"]: {k: verdict(c[k]) for k in ("position", "orientation")} for c in rows}
    beaters = [m for m, v in verdicts.items() if set(v.values()) == {"lower"}]
    if beaters:
        return [f"- {', '.join(beaters)} {'beats' if len(beaters) == 1 else 'beat'} the learned nearest image on "
                "both median errors (95 % intervals, Comparisons below)"]
    figures = []
    for k in ("position", "orientation"):
        by = {}
        for m, v in verdicts.items():
            by.setdefault(v[k], []).append(m)
        figures.append(f"{k}: " + "; ".join(f"{', '.join(ms)} {word}" for word, ms in
                                             ((w, by[w]) for w in ("lower", "not distinguishable", "higher") if w in by)))
    better = any(v[k] == "higher" for v in verdicts.values() for k in v) and not any(
        v[k] == "lower" for v in verdicts.values() for k in v)
    return ["- **retrieval is as good" + (" or better" if better else "") + "**: no model beats the learned nearest "
            "image (the nearest training window by retrieval-compact's descriptor, its pose returned as it is) on both "
            "median errors (against it, " + "; ".join(figures) + "; Comparisons below)"]


#: a model that closes less of the gap than this on its own sensor has no share to keep elsewhere
MIN_GAP_KEPT = 0.05


def gap_closed(mean: float, oracle: float, value: float) -> float | None:
    """The share of the mean-pose-to-oracle gap a figure closes (None where there is no gap)."""
    return None if mean - oracle <= 0 else (mean - value) / (mean - oracle)


def shift_table(summary: dict, cells, plan: AccuracyPlan, sequences) -> list[str]:
    """The sensor-shift table: each model's median errors on the novel test parts simulated with
    its training sensor and with each of :attr:`AccuracyPlan.sensor_shifts` (the same poses, so the
    same mean-pose and oracle floors), averaged over the sequences, with the share of the
    mean-pose-to-oracle gap each closes and how much of its own gap a model keeps under the shift."""
    runs = [r for r in summary["runs"] if r["split"] == "novel" and r.get("sensor_shifts")]
    if not plan.sensor_shifts or not runs:
        return []
    lines = ["**Sensor shift (novel split)**: trained on the suite's sensor (the DAVIS240C-like default), scored on "
             "the same test poses simulated with another sensor (" + "; ".join(
                 f"{name}: {SHIFT_LABELS[name]}" for name in plan.sensor_shifts) + "). Average over the sequences of "
             "the median errors (median over seeds), the share of the mean-pose-to-oracle gap closed on those averages "
             "(position / orientation), and the share of the gap it closes on the sensor it trained on that it keeps on another.", "",
             "| model | sensor | average median errors | gap closed (pos / ori) | own gap kept (pos / ori) |",
             "|---|---|---|---|---|"]
    for model in plan.budgets:
        mine = [r for r in runs if r["model"] == model]
        if not mine:
            continue
        per_sensor = {}
        for sensor in ("suite", *plan.sensor_shifts):
            rows = []  # (model position, orientation, mean pose's, oracle's) per sequence
            for seq in sequences:
                seq_runs = [r for r in mine if r["sequence"] == seq and (sensor == "suite" or sensor in r["sensor_shifts"])]
                mean, oracle = cells.get(("novel", seq, "mean pose")), cells.get(("novel", seq, ORACLE_FLOOR))
                if not seq_runs or mean is None or oracle is None:
                    continue
                figures = [r if sensor == "suite" else r["sensor_shifts"][sensor] for r in seq_runs]
                rows.append((float(np.median([f["median_position_m"] for f in figures])),
                             float(np.median([f["median_orientation_deg"] for f in figures])),
                             mean.values["median_position_m"], mean.values["median_orientation_deg"],
                             oracle.values["median_position_m"], oracle.values["median_orientation_deg"]))
            if rows:
                p, o, mp, mo, op, oo = (float(np.mean(v)) for v in zip(*rows))
                # as the tables' share of the gap: on the average median errors
                per_sensor[sensor] = (p, o, gap_closed(mp, op, p), gap_closed(mo, oo, o), len(rows))
        trained = plan.budgets[model].train_sensor
        home = trained or "suite"  # the sensor the model trained on: what it keeps is measured from there
        base = per_sensor.get(home)
        for sensor, (p, o, cp, co, n) in per_sensor.items():
            kept = "-"
            if sensor != home and base is not None:
                kept = " / ".join("n/a" if c is None or b is None or b < MIN_GAP_KEPT else f"{c / b:.2f}"
                                  for c, b in ((cp, base[2]), (co, base[3])))
            note = "" if n == len(sequences) else f" ({n} of {len(sequences)} sequences)"
            label = "suite" if sensor == "suite" else sensor
            if sensor == home:
                label += " (trained on)"
            lines.append(f"| {model} | {label}{note} | {format_pair(p, o)} | "
                         f"{_share(cp)} / {_share(co)} | {kept} |")
    return ["\n".join(lines)]


def _point_lines(cells, plan: AccuracyPlan, split: str, sequences, image: str = "splstm-compact") -> list[str]:
    """For each point model of the plan, how it stands against the image model ``image``: the
    ratios of the average median errors and the sequences where it is lower on both."""
    from eventpose.models.points import POINT_MODELS

    lines = []
    for m in (m for m in plan.budgets if m in POINT_MODELS and image in plan.budgets):
        rp = _ratio(cells, split, sequences, m, image, "median_position_m")
        ro = _ratio(cells, split, sequences, m, image, "median_orientation_deg")
        if rp is None:
            continue
        both = [s for s in sequences if all(cells[(split, s, m)].values[k] < cells[(split, s, image)].values[k]
                                            for k in MEDIAN_KEYS)]
        lines.append(f"- {m} : {image} (average median errors): position x{rp:.2f}, orientation x{ro:.2f}; "
                     f"lower on both on {len(both)} of {len(sequences)} sequences"
                     + (f" ({', '.join(both)})" if both else "") + "  (events as points against the event image; "
                     f"PEPNet : SP-LSTM on the real dataset, quoted: {PEPNET_RATIOS[split]}; whether the difference "
                     "is real: Comparisons below)")
    return lines


#: PEPNet's figures against SP-LSTM's on the real dataset (Ren et al., CVPR 2024, Tables 1 and 2;
#: quoted, not measured): average median errors 0.013 m / 0.90 deg against 0.036 / 2.34 (random),
#: 0.029 / 2.13 against 0.065 / 5.01 (novel)
PEPNET_RATIOS = {"random": "position x0.36, orientation x0.38", "novel": "position x0.45, orientation x0.43"}


def _convergence_lines(summary: dict, plan: AccuracyPlan, split: str) -> list[str]:
    """Per model: whether its validation score had plateaued when the budget ran out
    (:func:`late_gain` below :data:`PLATEAU_GAIN`), over its runs on ``split``."""
    lines = []
    for m in plan.budgets:
        runs = [r for r in summary["runs"] if r["split"] == split and r["model"] == m]
        gains = [r["late_gain"] for r in runs if r.get("late_gain") is not None]
        if not gains:
            if runs:
                lines.append(f"- convergence, {m}: not measured (fewer than 2 validated epochs, or run before it was "
                             "recorded)")
            continue
        flat = sum(g < PLATEAU_GAIN for g in gains)
        verdict = ("plateaued in every run" if flat == len(gains) else "still improving in every run" if not flat
                   else f"plateaued in {flat} of {len(gains)} runs")
        lines.append(f"- convergence, {m}: the best validation score of the last quarter of the epochs improved on the "
                     f"best before by a median {100 * float(np.median(gains)):.1f} % [{100 * min(gains):.1f}–"
                     f"{100 * max(gains):.1f} %] over {len(gains)} runs: {verdict} (plateau: under "
                     f"{100 * PLATEAU_GAIN:g} %)")
    return lines


def _floor_lines(summary: dict, cells, plan: AccuracyPlan, split: str, sequences) -> list[str]:
    """The lines under a split's verdicts: what the floors were fitted on, the ratio oracle / mean
    pose (per sequence and on average), the extrapolation sentence where it applies, and each
    model's share of the mean-pose-to-oracle gap (average median errors)."""
    from eventpose.evaluation.floors import (
        extrapolation_note,
        fitted_on_text,
        gap_closed,
        oracle_to_mean,
    )

    floors = {s["sequence"]: s for s in summary["sanity"] if s["split"] == split and s["sequence"] in sequences}
    if not floors:
        return []
    strides = {floors[s].get("train_stride", plan.train_stride) for s in floors}
    caps = {floors[s].get("max_train_images", plan.max_train_images) for s in floors}
    exact = all(r["num_train"] == floors[r["sequence"]]["num_train"] for r in summary["runs"]
                if r["split"] == split and r["sequence"] in floors)
    fitted = fitted_on_text([floors[s]["num_train"] for s in sequences if s in floors],
                            train_stride=strides.pop() if len(strides) == 1 else None,
                            max_train_images=caps.pop() if len(caps) == 1 else None,
                            who="every model" if exact else "the models")
    if not exact:
        fitted += ("; where models thin the training part differently, the union of their windows: a model with a "
                   "coarser stride trained on a subset of them")
    ratios = {s: {k: floors[s][k] for k in RATIO_KEYS} for s in sequences if s in floors}
    average = oracle_to_mean({m: {k: _average(cells, split, sequences, m, k) for k in SUMMARY_KEYS}
                              for m in ("mean pose", ORACLE_FLOOR)})
    per_sequence = "; ".join(f"{s} {r['oracle_to_mean_position']:.2f}, {r['oracle_to_mean_orientation']:.2f}"
                             for s, r in ratios.items())
    lines = [f"- {fitted}",
             f"- oracle / mean pose (median errors, position, orientation): {per_sequence}; average "
             f"{average['oracle_to_mean_position']:.2f}, {average['oracle_to_mean_orientation']:.2f} (the oracle "
             "reads the test labels: it says how solvable the split is)"]
    validation = {floors[s].get("validation", "standard") for s in floors}
    if all("validation_oracle_to_mean_position" in floors[s] for s in floors):
        def both(entry: dict, part: str) -> str:
            return ", ".join("n/a" if entry.get(f"{part}_{k}") is None else f"{entry[f'{part}_{k}']:.2f}" for k in RATIO_KEYS)

        lines.append("- validation as hard as the test? oracle / mean pose of the poses alone (position, orientation), "
                     f"validation part ({' and '.join(sorted(validation))} choice) against test part: "
                     + "; ".join(f"{s} {both(floors[s], 'validation')} against {both(floors[s], 'test')}"
                                 for s in sequences if s in floors))
    if all(f"{part}_{k}" in floors[s] for s in floors for part in ("validation", "test") for k in SPEED_KEYS):
        def pace(entry: dict, part: str) -> str:
            return f"{entry[f'{part}_speed_m_s']:.2f} m/s, {entry[f'{part}_speed_deg_s']:.0f} deg/s"

        lines.append("- validation as fast as the test? the camera's median speed (over "
                     f"{1000 * SPEED_SPAN_S:g} ms), validation part against test part: "
                     + "; ".join(f"{s} {pace(floors[s], 'validation')} against {pace(floors[s], 'test')}"
                                 for s in sequences if s in floors))
    note = extrapolation_note(split, ratios, {s: floors[s]["mean pose"] for s in ratios})
    if note is not None:
        lines.append(f"- {note}")
    shares = []
    for m in plan.budgets:
        figures = [[_average(cells, split, sequences, method, key) for method in ("mean pose", m, ORACLE_FLOOR)]
                   for key in MEDIAN_KEYS]
        if any(None in f for f in figures):
            continue  # the model lacks a sequence
        position, orientation = (gap_closed(*f) for f in figures)
        shares.append(f"{m} {_share(position)} in position, {_share(orientation)} in orientation")
    if shares:
        lines.append("- share of the mean-pose-to-oracle gap closed, (mean - model) / (mean - oracle) on the average "
                     "median errors (1: as good as the oracle, 0: no better than the mean pose): " + "; ".join(shares))
    return lines


def _share(value: float | None) -> str:
    return "n/a (no gap)" if value is None else f"{value:.2f}"


def _beats(cells, split: str, sequence: str, model: str, sanity: str) -> bool:
    """Both median errors of ``model`` below the sanity row's on ``sequence``."""
    if (split, sequence, model) not in cells:
        return False
    a, b = cells[(split, sequence, model)].values, cells[(split, sequence, sanity)].values
    return a["median_position_m"] < b["median_position_m"] and a["median_orientation_deg"] < b["median_orientation_deg"]


def _misses(cells, split: str, sequence: str, model: str, sanity: str) -> str:
    """The median errors where ``model`` is not below the sanity row on ``sequence``, with the
    sanity row's figure and the ratio, e.g. "orientation 4.05° against 3.14° (x1.29)"."""
    a, b = cells[(split, sequence, model)].values, cells[(split, sequence, sanity)].values
    parts = []
    for key, label, fmt in (("median_position_m", "position", lambda v: f"{_num(v)} m"),
                            ("median_orientation_deg", "orientation", lambda v: f"{v:.2f}°")):
        if not a[key] < b[key]:
            parts.append(f"{label} {fmt(a[key])} against {fmt(b[key])} (x{a[key] / b[key]:.2f})" if b[key]
                         else f"{label} {fmt(a[key])} against {fmt(b[key])}")
    return ", ".join(parts)


def _ratio(cells, split, sequences, num, den, key) -> float | None:
    a, b = _average(cells, split, sequences, num, key), _average(cells, split, sequences, den, key)
    return a / b if a is not None and b else None


def _runs_of(summary: dict, split: str, model: str | None = None) -> list[dict]:
    return [r for r in summary["runs"] if r["split"] == split and (model is None or r["model"] == model)]


def budget_labels(summary: dict, plan: AccuracyPlan, split: str) -> dict[str, str]:
    """Each model's column header on ``split``: its name, and where its optimiser steps (the
    median over its runs) fall short of the most any model of the table had, "budget-limited: N
    steps against M"."""
    steps = {m: float(np.median([r["steps"] for r in _runs_of(summary, split, m)]))
             for m in plan.budgets if _runs_of(summary, split, m) and all("steps" in r for r in _runs_of(summary, split, m))}
    most = max(steps.values(), default=0)
    return {m: m + (f" (budget-limited: {steps[m]:.0f} steps against {most:.0f})" if steps.get(m, most) < most else "")
            for m in plan.budgets}


#: the model pairs each table holds against each other (A, B: the interval is of A - B), beside
#: every model against the two floors that are methods
PAIRS = (("posenet-compact", "splstm-compact", "the LSTM's ablation"),
         ("pep-compact", "splstm-compact", "events as points against the event image"),
         ("retrieval-compact", "splstm-compact", "learned retrieval with a relative head against regression"),
         ("splstm-compact@v2-sensor", "splstm-compact", "trained on the version 2 pixel against on the suite's"),
         ("posenet", "splstm-compact", "the paper's comparison"),
         ("bayesian-posenet", "splstm-compact", "the paper's comparison"),
         ("bayesian-posenet", "posenet", "MC dropout"))


def _errors(summary: dict, split: str, sequence: str, method: str) -> np.ndarray | None:
    """(seeds, windows) per-window errors of a model's runs or a floor on one sequence, position
    then orientation stacked on a first axis of 2; None when missing."""
    from benchmarks.evidence import per_window_errors

    if method == LEARNED_FLOOR:  # the retrieval runs' own descriptors, k = 1 (a seed each)
        runs = sorted((r for r in summary["runs"] if r["split"] == split and r["sequence"] == sequence
                       and "learned_floor" in r), key=lambda r: r["seed"])
        return per_window_errors([r["learned_floor"] for r in runs]) if runs else None
    if method in FLOORS:
        floors = [f for f in summary["sanity"] if f["split"] == split and f["sequence"] == sequence]
        if not floors or "errors" not in floors[0][method]:
            return None
        return per_window_errors([floors[0][method]])
    runs = sorted((r for r in _runs_of(summary, split, method) if r["sequence"] == sequence), key=lambda r: r["seed"])
    if not runs or any("errors" not in r for r in runs):
        return None
    return per_window_errors(runs)


def comparisons(summary: dict, plan: AccuracyPlan, split: str, sequences) -> list[dict]:
    """Every comparison of ``split``: each model against the mean pose and the nearest image, and
    the :data:`PAIRS` the plan has, on the sequences both ran (A - B of the average median errors,
    95 % intervals of :func:`benchmarks.evidence.paired_difference`)."""
    from benchmarks.evidence import paired_difference

    pairs = [(m, floor, "against a floor") for m in plan.budgets for floor in SANITY[::-1]]
    pairs += [(a, b, why) for a, b, why in PAIRS if a in plan.budgets and b in plan.budgets]
    if any("learned_floor" in r for r in summary["runs"] if r["split"] == split):
        pairs += [(m, LEARNED_FLOOR, "against the learned floor (retrieval-compact's descriptor, k = 1)")
                  for m in plan.budgets]
    out = []
    for a, b, why in pairs:
        shared = [s for s in sequences if _errors(summary, split, s, a) is not None
                  and _errors(summary, split, s, b) is not None]
        if not shared:
            continue
        ea = [_errors(summary, split, s, a) for s in shared]
        eb = [_errors(summary, split, s, b) for s in shared]
        figures = {label: paired_difference([e[k] for e in ea], [e[k] for e in eb])
                   for k, label in enumerate(("position", "orientation"))}
        out.append({"a": a, "b": b, "why": why, "sequences": shared, **figures})
    return out


def _verdict_lines(compared: list[dict], plan: AccuracyPlan, sequences) -> list[str]:
    """Each model against the mean pose and the nearest image, as its intervals say: "beats" on a
    figure only where the 95 % interval of model - floor lies below 0."""
    from benchmarks.evidence import verdict

    lines = []
    for c in compared:
        if c["b"] not in SANITY:
            continue
        what = "the nearest training image" if c["b"] == "nearest image" else "the mean training pose"
        v = {k: verdict(c[k]) for k in ("position", "orientation")}
        lower = [k for k in v if v[k] == "lower"]
        higher = [k for k in v if v[k] == "higher"]
        if len(lower) == 2:
            text = f"beats {what} on both median errors"
        elif lower:
            text = f"beats {what} in {lower[0]} only"
        else:
            text = f"does NOT beat {what}"
        rest = [f"{k} {'higher' if k in higher else 'not distinguishable'}" for k in v if k not in lower]
        ran = "" if len(c["sequences"]) == len(sequences) else f"; run on {', '.join(c['sequences'])}"
        lines.append(f"- {c['a']} {text}" + (f" ({'; '.join(rest)}{ran})" if rest or ran else "")
                     + " (95 % intervals of the average median errors, Comparisons below)")
    return lines


def interval_table(rows: list[dict], plan: AccuracyPlan, split: str) -> str:
    """:func:`comparisons` of ``split`` as a table with their intervals and verdicts: "lower" or
    "higher" only where the 95 % interval excludes 0, otherwise "not distinguishable"."""
    from benchmarks.evidence import BLOCK_ACF, BOOTSTRAP_REPLICATES, verdict

    if not rows:
        return ""
    blocks = [b for r in rows for k in ("position", "orientation") for b in r[k]["blocks"]]
    seeds = sorted({len(plan.budgets[m].seeds) for m in plan.budgets})
    lines = [f"**Comparisons ({split} split)**: A - B of the average over sequences of the median errors, with 95 % "
             f"intervals from a paired block bootstrap over the test windows ({BOOTSTRAP_REPLICATES} replicates; per "
             f"sequence the same blocks of windows for both, of the length at which the paired differences' "
             f"autocorrelation falls below {BLOCK_ACF:g}: here {min(blocks)}-{max(blocks)} windows) combined with a "
             f"resampling of each model's seeds ({' or '.join(map(str, seeds))} a model). \"lower\" / \"higher\" only "
             "where the interval excludes 0.", "",
             "| A - B | sequences | position Δ m [95 %] | orientation Δ ° [95 %] | A against B |", "|---|---|---|---|---|"]
    for r in rows:
        cells = []
        verdicts = []
        for k, unit in (("position", "m"), ("orientation", "°")):
            c = r[k]
            fmt = (lambda v: f"{v:+.4f}") if k == "position" else (lambda v: f"{v:+.2f}")
            cells.append(f"{fmt(c['difference'])} [{fmt(c['low'])}, {fmt(c['high'])}]")
            verdicts.append(f"{k} {verdict(c)}")
        name_b = FLOOR_LABELS.get(r["b"], r["b"])
        lines.append(f"| {r['a']} - {name_b} | {len(r['sequences'])} | {cells[0]} | {cells[1]} | {'; '.join(verdicts)} |")
    return "\n".join(lines)


def _cost_lines(summary: dict, plan: AccuracyPlan, split: str) -> list[str]:
    """Each model's cost per pose beside its error: the median forward pass at batch 1 on one
    thread (a point model scored with several draws: a batch of that many), and the draws or MC
    samples its scoring used."""
    parts = []
    for m, budget in plan.budgets.items():
        runs = [r for r in _runs_of(summary, split, m) if r.get("inference_ms_per_pose") is not None]
        if not runs:
            continue
        ms = float(np.median([r["inference_ms_per_pose"] for r in runs]))
        extra = (f", {budget.point_draws} draws a pose" if budget.point_draws > 1 else
                 f", {plan.mc_samples} MC samples of its head after one pass of its backbone" if m == "bayesian-posenet"
                 else "")
        parts.append(f"{m} {ms:.1f} ms{extra}")
    return ["- cost per pose (one forward pass, batch 1, one thread; median over runs): " + "; ".join(parts)] if parts else []


def _ledger_lines(summary: dict, plan: AccuracyPlan, split: str) -> list[str]:
    """How many scorings of each model's recipe version on ``split`` the ledger holds (a table
    quotes the first)."""
    from benchmarks.evidence import scorings_of

    entries = summary.get("ledger") or []
    if not entries:
        return []
    parts = []
    for m in plan.budgets:
        runs = _runs_of(summary, split, m)
        if not runs:
            continue
        version = runs[0]["recipe_hash"]
        scorings = scorings_of(entries, m, split, version, summary.get("suite_version"))
        parts.append(f"{m} {version[:8]} ({len(scorings)} scoring{'s' if len(scorings) != 1 else ''}"
                     f"{', first ' + runs[0]['scored_at'][:10] if scorings else ''})")
    return ["- test-suite ledger, recipe versions (content hash) and their scorings; the figures are each version's "
            "first: " + "; ".join(parts)]


def select_records(plan: AccuracyPlan, results: str | Path | None = None, suite: str = "test",
                   suite_version: int | None = None) -> dict:
    """The summary of ``plan`` from committed records alone (no training): for each run, the
    earliest record of the recipe version the plan's config has now (its resolved values without
    the model seed) under the plan's scoring protocol, on the suite simulated by version
    ``suite_version`` of the simulator (default: this one, ``GENERATOR_VERSION``: a new simulator is
    a new suite, whose tables start empty); for each (split, sequence) the earliest floors record
    of that suite fitted on windows that hold every selected run's, scored on the same windows.
    Runs without a record are listed under "missing"."""
    from benchmarks.evidence import (
        LEDGER_NAME,
        RESULTS_DIR,
        from_ranges,
        ledger_entries,
        read_records,
        same_sequence,
        suite_version_of,
    )
    from eventpose.simulate.sequence import GENERATOR_VERSION

    suite_version = GENERATOR_VERSION if suite_version is None else int(suite_version)

    plan = replace(plan, suite_seed=SUITE_SEEDS[suite])
    root = Path(results) if results is not None else RESULTS_DIR
    folder = root / suite
    runs, sanity, missing = [], [], []
    for split, name in plan.experiments():
        chosen = []
        for model, budget in plan.budgets.items():
            if not budget.runs(split, name):
                continue
            for seed in budget.seeds:
                task = (split, name, model, seed)
                want = recipe_hash(run_config(plan, model, budget, seed, split))
                protocol = _protocol(plan, model, suite)
                candidates = [r for r in read_records(_record_dir(folder, task))
                              if r.get("recipe_hash") == want and r.get("protocol") == protocol
                              and suite_version_of(r) == suite_version]
                if candidates:
                    chosen.append(min(candidates, key=lambda r: (r["scored_at"], r["key"])))
                else:
                    missing.append(task)
        fitting = []
        for f in read_records(folder / "floors" / split / name):
            if suite_version_of(f) != suite_version:
                continue
            train = set(from_ranges(f["train"]))
            if all(r["test"] == f["test"] and set(from_ranges(r["train"])) <= train and same_sequence(r["data"], f["data"])
                   for r in chosen):
                fitting.append(f)
        if fitting:
            sanity.append(min(fitting, key=lambda f: (f["scored_at"], f["key"])))
            runs += chosen
        else:
            missing += [(r["split"], r["sequence"], r["model"], r["seed"]) for r in chosen]
    invocations = sorted(read_records(folder / "invocations"), key=lambda i: i["started"])
    used = {r["key"] for r in runs}
    invocations = [i for i in invocations if used & set(i.get("keys", []))]
    return {"plan": plan.name, "plan_text": plan.describe(), "suite": suite, "suite_version": suite_version,
            "runs": runs, "sanity": sanity, "missing": missing, "invocations": invocations,
            "ledger": ledger_entries(root / LEDGER_NAME) if suite == "test" else [],
            "runs_s": float(sum(r["train_s"] + r["eval_s"] for r in runs))}


def write_invocation(results: Path, *, plan: AccuracyPlan, started: str, wall_s: float, jobs: int, keys: list[str],
                     reused: int, load: float | None) -> Path:
    """The record of one invocation of the plan (its timing line): when it started, its wall
    time, its jobs, the keys of the runs it scored, how many it reused, the machine."""
    from benchmarks.common import machine_label
    from benchmarks.evidence import content_hash, write_json

    record = {"plan": plan.name, "started": started, "wall_s": round(wall_s, 1), "jobs": jobs, "keys": sorted(keys),
              "runs_scored": len(keys), "runs_reused": reused, "load_at_start": load, "machine": machine_label()}
    path = Path(results) / "invocations" / f"{started[:16].replace(' ', 'T').replace(':', '')}-{content_hash(record, 8)}.json"
    write_json(path, record)
    return path


def timing_lines(summary: dict) -> list[str]:
    """The plan's timing: each invocation that scored the runs shown, and the runs' own time."""
    lines = []
    for inv in summary.get("invocations", []):
        load = "" if inv.get("load_at_start") is None else f", load {inv['load_at_start']:.2f} at the start"
        lines.append(f"- invocation of {inv['started']}: {inv['runs_scored']} runs scored, {inv['runs_reused']} reused, "
                     f"{inv['wall_s'] / 60:.1f} min wall with {inv['jobs']} job{'s' if inv['jobs'] != 1 else ''}{load} "
                     f"({inv['machine']})")
    lines.append(f"- the runs shown took {summary['runs_s'] / 60:.1f} min of training and scoring (summed over runs)")
    from eventpose.simulate.sequence import GENERATOR_VERSION

    if summary.get("missing") and summary.get("suite_version", GENERATOR_VERSION) != GENERATOR_VERSION:
        lines.append(f"- {len(summary['missing'])} runs of today's plan were never scored on this earlier suite "
                     f"(shown as -): " + ", ".join(f"{sp}/{n}/{m}/seed{k}" for sp, n, m, k in summary["missing"]))
    elif summary.get("missing"):
        lines.append(f"- **{len(summary['missing'])} runs of the plan have no record yet** (shown as -): "
                     + ", ".join(f"{sp}/{n}/{m}/seed{k}" for sp, n, m, k in summary["missing"]))
    return lines


def accuracy_section(summary: dict, plan: AccuracyPlan) -> str:
    """The whole accuracy section of BENCHMARKS.md from a :func:`select_records` summary: a pure
    function of the committed records and the ledger (``--from-results`` rebuilds it byte for
    byte)."""
    from eventpose.simulate.sequence import GENERATOR_VERSION as current

    machines = sorted({r["machine"]["cpu"] if isinstance(r.get("machine"), dict) else str(r.get("machine"))
                       for r in summary["runs"]})
    commits = sorted({r["commit"] for r in summary["runs"]})
    head = [replace(plan, suite_seed=SUITE_SEEDS[summary["suite"]]).describe() + ".",
            f"Suite: **{summary['suite']}** (seed {SUITE_SEEDS[summary['suite']]}, simulator version "
            f"{summary.get('suite_version', '-')}); records: benchmarks/results/"
            f"{summary['suite']} ({len(summary['runs'])} runs, code {', '.join(c[:12] for c in commits) or '-'}; "
            f"{'; '.join(machines) or '-'}). Regenerate with `python -m benchmarks --only accuracy --from-results"
            f"{'' if plan.name in (FULL.name, QUICK.name) or plan.name not in PLANS else ' --accuracy-plan ' + plan.name}"
            f"{'' if summary.get('suite_version') in (None, current) else ' --suite-version ' + str(summary['suite_version'])}`.",
            "\n".join(timing_lines(summary))]
    return "\n\n".join(head) + "\n\n" + accuracy_tables(summary, plan)


def accuracy_rows(summary: dict, plan: AccuracyPlan) -> list[Row]:
    """Rows: each model's average median errors per split against the nearest training image."""
    cells = _cells(summary, plan)
    rows = []
    for split, sequences, table in (("random", plan.random_sequences, "Table I"), ("novel", plan.novel_sequences, "Table II")):
        if not sequences:
            continue
        for m in plan.budgets:
            for key, unit, label in (("median_position_m", "m", "position"), ("median_orientation_deg", "°", "orientation")):
                value = _average(cells, split, sequences, m, key)
                base = _average(cells, split, sequences, "nearest image", key)
                seeds = len(plan.budgets[m].seeds)
                verdict = ("" if value is None or base is None else
                           ("; beats the nearest image" if value < base else "; does NOT beat the nearest image"))
                rows.append(Row(f"{table} ({split}, {len(sequences)} seq.) {m}: average median {label} error",
                                value, unit, base, "nearest training image, same splits",
                                note=f"{'median over ' + str(seeds) + ' seeds, ' if seeds > 1 else ''}plan "
                                     f"{plan.name}{verdict}; ratio < 1: better than the baseline"))
    return rows


def estimate_seconds(plan: AccuracyPlan, train_images_per_s: dict[str, float], eval_ms_per_image: dict[str, float],
                     simulate_speed: float = 0.5) -> float:
    """A rough wall-time estimate of ``plan`` from measured training rates (images/s) and
    inference times (ms per image, MC included) per model, and the simulator's speed."""
    windows = int(plan.duration_s * 200)
    test_images = 0.3 * windows
    if plan.max_test_windows is not None:
        test_images = min(test_images, plan.max_test_windows)
    total = len(dict.fromkeys(s for _, s in plan.experiments())) * plan.duration_s / simulate_speed
    for model, budget in plan.budgets.items():
        for split, name in plan.experiments():
            if not budget.runs(split, name):
                continue
            config = run_config(plan, model, budget, 0, split)
            train_images = math.ceil(0.63 * windows / config.data.train_stride)
            if config.data.max_train_images is not None:
                train_images = min(train_images, config.data.max_train_images)
            epochs = config.optim.epochs
            per_run = (epochs * train_images / train_images_per_s[model]
                       + epochs * 0.07 * windows * eval_ms_per_image[model] / 1e3   # validation each epoch
                       + len(plan.fractions_of(model)) * test_images * eval_ms_per_image[model] / 1e3)
            total += per_run * len(budget.seeds)
    return math.ceil(total)
