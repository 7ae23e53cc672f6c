"""eventpose's benchmarks: each writes its own section of BENCHMARKS.md.

``python -m benchmarks [--only NAME ...] [--quick] [--out BENCHMARKS.md]`` (or ``eventpose
bench``, which imports this package from a source checkout) runs the benchmarks named in
:data:`BENCHMARKS` and replaces their sections, leaving the others alone. ``--quick`` runs tiny
sizes (seconds to minutes) and writes only where ``--out`` says, so a smoke run never replaces
real figures.

- ``read``: parsing events.txt (eventpose vs pandas, numpy, evlib), peak memory, the cache
  (:mod:`benchmarks.bench_read`);
- ``formats``: aedat4, Prophesee RAW EVT 2 / 3 and DAT, ROS 2 bags (sqlite3, MCAP), MVSEC and
  M3ED HDF5 read by eventpose against each format's own library, and the streaming reader's peak
  memory on a 20 M-event file (:mod:`benchmarks.bench_formats`);
- ``simulate``: simulated seconds per wall second per scene (:mod:`benchmarks.bench_simulate`);
- ``motion``: the simulated suite's motion statistics against the real recordings'
  (:mod:`benchmarks.bench_motion`);
- ``sensor``: the simulator's sensor figures (polarity runs, same-pixel intervals, isolated
  events) against genuine Event Camera Dataset excerpts, skipped without them
  (:mod:`benchmarks.bench_sensor`);
- ``images``: event images of a whole sequence, each representation vs a per-window loop
  (:mod:`benchmarks.bench_images`);
- ``models``: inference (batch 1 / 8, 1 / 2 threads) and training speed of every model
  (:mod:`benchmarks.bench_models`);
- ``contention``: batch-1 inference with 1 and 2 threads while another process keeps a core busy
  (:func:`benchmarks.bench_models.bench_contention`);
- ``stream``: the streaming relocalizer from an events.txt, torch and ONNX Runtime, against the
  batch path (:mod:`benchmarks.bench_stream`);
- ``speed``: the speed-shift check: a compact model trained on a slow path, scored on the same
  poses at 1x and 2x speed, with time windows, count windows and speed augmentation
  (:mod:`benchmarks.bench_speed`); minutes of training, so it runs only when named;
- ``accuracy``: the paper's Tables I and II on the simulated suite with sanity baselines
  (:mod:`benchmarks.bench_accuracy`); the full plan takes hours of CPU, so it runs only when named.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import time
from pathlib import Path
from typing import Callable

#: name -> (section title, part of the default run)
BENCHMARKS = {
    "read": ("Reading events.txt and the cache", True),
    "formats": ("Reading the cameras' and datasets' own formats", True),
    "simulate": ("Simulation", True),
    "motion": ("The simulated suite's motion against the real recordings", True),
    "sensor": ("The simulator's pixels against genuine excerpts", True),
    "images": ("Event images", True),
    "models": ("Models: inference and training speed", True),
    "contention": ("Models: 1 or 2 threads when the other core is busy", True),
    "stream": ("Streaming relocalization", True),
    "speed": ("Speed shift: trained on a slow path, tested at 1x and 2x", False),
    "accuracy": ("Accuracy: the paper's protocol on the sealed test suite", False),
    "levers": ("Levers on the dev suite's validation parts", False),
}


def _read(quick: bool, options: dict):
    from benchmarks.bench_read import bench_read
    from benchmarks.common import rows_from_dicts

    num, repeats = (200_000, 1) if quick else (options.get("read_events", 20_000_000), 3)
    rows = rows_from_dicts(bench_read(num, repeats), baseline_name="see notes")
    for r in rows:
        if r.baseline is not None:
            r.baseline_name = "pandas.read_csv" if "pandas" in r.note else (
                "the final arrays, 13 bytes/event" if "RSS" in r.name else
                "first read + cache write" if "cache" in r.name else "np.savetxt" if "write" in r.name else "see notes")
    intro = (f"{num / 1e6:g} M generated events (uniform random pixels, sorted times over 60 s), {repeats} round(s) "
             "of every method, each in a fresh process. bench_read reports the best run as the figure and the "
             "medians (and the median within-round ratio) in the notes.")
    return rows, intro


def _formats(quick: bool, options: dict):
    from benchmarks.bench_formats import MEMORY_FORMATS, bench_formats
    from benchmarks.common import Row

    num, bag, memory, repeats = (20_000, 10_000, 50_000, 1) if quick else (2_000_000, 1_000_000, 20_000_000, 3)
    rows = [Row(d["name"], d["value"], d["unit"], d["baseline"], d["baseline_name"], note=d["note"])
            for d in bench_formats(num, bag, memory, repeats, say=options.get("say", lambda s: None))]
    intro = (f"Files written by each format's own writer (faery; rosbags' Writer with dvs_msgs EventArray messages of "
             f"5,000 events; h5py) from generated events: uniform random pixels, sorted microsecond times at "
             f"1 M events/s. Read speed: {num / 1e6:g} M events per camera and HDF5 file, {bag / 1e6:g} M per bag; "
             f"`eventpose.io.read_events` (all checks included) against the format's own library reading into numpy "
             f"in the same run, each read in a fresh process (imports not timed, the file in the page cache), "
             f"{repeats} round(s) round-robin, the best run as the figure. Peak memory (the worker's VmHWM, its own "
             f"high-water RSS): {memory / 1e6:g} M-event files ({', '.join(MEMORY_FORMATS)}), the streaming "
             "`iter_event_chunks` and the whole `read_events`, against the events' arrays (13 bytes an event). ROS "
             "bags are read whole even when streamed (their time origin needs every message): no streaming row.")
    return rows, intro


def _simulate(quick: bool, options: dict):
    from benchmarks.bench_simulate import bench_simulate
    from benchmarks.common import Row, rows_from_dicts

    duration = 0.2 if quick else options.get("simulate_duration", 10.0)
    scenes = ("shapes", "poster") if quick else None
    rows = rows_from_dicts(bench_simulate(duration, scenes) if scenes else bench_simulate(duration))
    for i, r in enumerate(rows):
        if r.name.endswith(": speed"):
            rows[i] = Row(r.name, r.value, r.unit, 1.0, "real time", note="ratio > 1: faster than real time")
    intro = (f"Each scene along its default motion for {duration:g} simulated s, full 240 x 180 sensor, default "
             "config; one run per scene (bench_simulate's figures are single runs, not medians).")
    return rows, intro


def _motion(quick: bool, options: dict):
    from benchmarks.bench_motion import (
        HELD_OUT_SEEDS,
        TOLERANCE,
        TUNED_SEED,
        bench_motion,
    )

    duration = options.get("motion_duration", 20.0 if quick else 60.0)
    names = ("shapes_rotation", "shapes_6dof") if quick else None
    real = options.get("real")
    rows, table = bench_motion(duration, seeds=options.get("motion_seeds"), names=names, real=real,
                               say=options.get("say", lambda s: None))
    held_out = " and ".join(str(s) for s in HELD_OUT_SEEDS)
    intro = (f"The ground truth of `eventpose simulate-suite` ({duration:g} s per sequence: the trajectories "
             "alone, computed as the simulator draws them) against the real recordings' motion statistics, measured "
             "with the same definitions (`eventpose.evaluation.motion`; `eventpose inspect` prints them for any recording). "
             "Rotation archetypes follow shapes_rotation, 6-DoF ones the 6-DoF poster recording, translation ones "
             f"the poster's translation with a few degrees of rotation; target: each within +-{TOLERANCE:.0%}. "
             "The generator calibrates the medians, swings and position spreads of each path to the real figures; "
             "the tails (p95, max) follow from its shape parameters. "
             f"**Suite seed {TUNED_SEED} is the seed the generator was tuned on**; the band check is judged on seeds "
             f"{held_out}, which it was not (the rows below are theirs; seed {TUNED_SEED} is counted beside them). "
             "Apart from the fitted figures, each sequence's novel split (first 70 % in time trains) is held to the "
             "real recording's oracle nearest pose / mean pose ratios (position, and orientation except for the "
             "translation archetypes, whose reference has only a few degrees of rotation), marked "
             "`[novel split, not fitted]`: nothing in the generator aims at them. The real figures are the `REAL` "
             "constants of benchmarks/bench_motion.py; `python -m benchmarks --only motion --real GT.txt ...` "
             "computes them from ground-truth files"
             + (" (this run measured the files listed at the end)" if real else "") + ".\n\n" + table)
    return rows, intro


def _sensor(quick: bool, options: dict):
    from benchmarks.bench_sensor import (
        DEFAULT_DURATION_S,
        WIDE_DURATION_S,
        bench_sensor,
    )

    duration = options.get("sensor_duration", 1.0 if quick else DEFAULT_DURATION_S)
    return bench_sensor(options.get("excerpts"), duration_s=duration,
                        wide_duration_s=options.get("sensor_wide_duration", WIDE_DURATION_S),
                        say=options.get("say", lambda s: None))


def _images(quick: bool, options: dict):
    from benchmarks.bench_images import bench_images

    num, duration, repeats = (200_000, 1.0, 1) if quick else (20_000_000, 60.0, 3)
    rows = bench_images(num, duration, repeats=repeats)
    intro = (f"Synthetic sequence: {num / 1e6:g} M events over {duration:g} s, ground truth at 200 Hz "
             f"({int(duration * 200)} windows), events along 4 moving, rotating edges (+5 % noise). Figures are "
             f"medians of {repeats} run(s); the output's allocation is part of the timed work. Target for the "
             "paper's image: >= 30 M events/s.")
    return rows, intro


def _models(quick: bool, options: dict):
    from benchmarks.bench_models import bench_models

    if quick:
        rows = bench_models(options.get("models"), repeats=1, train_steps=1, batched=2, mc_samples=2,
                            train_batch={"splstm-compact": 4, "posenet-compact": 4, "posenet": 2,
                                         "bayesian-posenet": 2, "splstm-vgg16": 1})
    else:
        rows = bench_models(options.get("models"))
    intro = ("Eager torch on the CPU, eval mode under inference_mode, inputs of each model's own size. Figures "
             "are medians (10 runs; 3 for the models over 20 M parameters). ms/pose at batch 8 is the batch's time "
             "/ 8. The paper's 5 ms per image (SP-LSTM, Tesla P100) is quoted, not measured. The load average "
             "in each note is the 1-minute figure when that configuration started: with the other core busy, "
             "2 threads can be far slower than 1.")
    return rows, intro


def _contention(quick: bool, options: dict):
    from benchmarks.bench_models import bench_contention

    models = options.get("models") or (("posenet-compact",) if quick else None)
    rows = bench_contention(models, repeats=1 if quick else 10)
    intro = ("Batch-1 inference while a second process spins on one of the two cores, as another job on a "
             "shared machine does: 1 thread and 2 threads, against 1 thread on the quiet machine, in the same "
             "run. Medians of 10 forwards (3 for the models over 20 M parameters).")
    return rows, intro


def _stream(quick: bool, options: dict):
    from benchmarks.bench_stream import bench_stream

    if quick:
        rows = bench_stream(duration_s=0.2, repeats=1, cases=(("posenet-compact", "torch"), ("posenet-compact", "onnx")))
    else:
        rows = bench_stream()
    intro = ("`eventpose relocalize`'s library path in one process: an events.txt read and validated in blocks, "
             "5 ms windows closed as events arrive, predicted in batches of 16 on one thread. Baseline: the batch "
             "path over the whole file with the same predictor, in the same run. Untrained weights (speed does not "
             "depend on them).")
    return rows, intro


def _speed(quick: bool, options: dict):
    from benchmarks.bench_speed import (
        DURATION_S,
        EPOCHS,
        MOTION,
        SCENE,
        SEEDS,
        SENSOR,
        SPEEDS,
        TARGET_RATIO,
        bench_speed,
    )

    duration, epochs, seeds = (1.0, 1, SEEDS[:1]) if quick else (DURATION_S, EPOCHS, SEEDS)
    rows, table, _ = bench_speed(duration_s=duration, epochs=epochs, seeds=seeds, say=options.get("say", lambda s: None))
    height, width = SENSOR
    intro = (f"The speed-shift check of issue 27 (benchmarks/bench_speed.py): {SCENE} along a {MOTION} path, "
             f"{duration:g} s at 1x, simulated on a {width} x {height} sensor, and the same path time-scaled to "
             f"{SPEEDS[-1]:g}x (half the time; same scene and thresholds). splstm-compact trains on a random split of "
             f"the 1x stream (the baseline recipe: the random one without its view rotation, {epochs} epochs, 1 thread, input {height} x {width}), one training a "
             f"variant and seed (seeds {', '.join(map(str, seeds))}: the model's and the split's); each is scored on the split's test poses played at 1x and at 2x, every window ending at the "
             "test pose: time windows of the training window length (as the streaming relocalizer cuts them), count "
             "windows of the last N events. Ratio: median error at 2x over median error at 1x; the target is "
             f"<= {TARGET_RATIO:g}.\n\n" + table)
    return rows, intro


def _accuracy(quick: bool, options: dict):
    from benchmarks import bench_accuracy as acc

    plan = acc.QUICK if quick else acc.PLANS[options.get("accuracy_plan", acc.FULL.name)]
    plan = acc.reduce_plan(plan, models=options.get("accuracy_models"), sequences=options.get("accuracy_sequences"),
                           num_seeds=options.get("accuracy_seeds"), duration_s=options.get("accuracy_duration"),
                           splits=options.get("accuracy_splits"), levers=tuple(options.get("accuracy_levers") or ()))
    say = options.get("say", lambda s: None)
    suite = options.get("accuracy_suite", "test")
    acc.check_levers(plan, suite)
    results = options.get("accuracy_results")
    if not options.get("from_results"):
        out = options.get("accuracy_out")
        # a quick run's records stay in its run folder: only the plan's runs go into the committed results
        with contextlib.ExitStack() as stack:
            if out is None:
                out = stack.enter_context(tempfile.TemporaryDirectory(prefix="eventpose-accuracy-"))
            if results is None and (quick or suite == "dev"):
                results = Path(out) / "results"
            acc.run_accuracy(plan, out, say=say, jobs=options.get("accuracy_jobs", 1), suite=suite, results=results)
            if suite == "dev":  # the dev suite's figures are the levers' table, every lever tried in one place
                return _levers(quick, {**options, "accuracy_results": results})
            summary = acc.select_records(plan, results, suite)
    elif suite == "dev":
        return _levers(quick, {**options, "accuracy_results": results})
    else:
        summary = acc.select_records(plan, results, suite, options.get("suite_version"))
        say(f"accuracy: {len(summary['runs'])} recorded runs of plan {plan.name}, {len(summary['missing'])} missing")
    rows = acc.accuracy_rows(summary, plan)
    text = acc.accuracy_section(summary, plan)
    section = "accuracy" if plan.name == "full" else "accuracy-" + plan.name.replace(", ", "-").replace(" ", "-")
    from eventpose.simulate.sequence import GENERATOR_VERSION

    if summary["suite_version"] != GENERATOR_VERSION:  # an earlier simulator's suite keeps its own section
        section += f"-v{summary['suite_version']}"
    return rows, text, section, text


def _levers(quick: bool, options: dict):
    from benchmarks.bench_levers import levers_section

    text = levers_section(options.get("accuracy_results"))
    return [], text, "levers", text


RUNNERS = {"read": _read, "formats": _formats, "simulate": _simulate, "motion": _motion, "sensor": _sensor,
           "images": _images,
           "models": _models, "contention": _contention,
           "stream": _stream, "speed": _speed, "accuracy": _accuracy,
           "levers": _levers}


def run_benchmarks(names: list[str] | None = None, *, quick: bool = False, out: str | os.PathLike | None = "BENCHMARKS.md",
                   command: str | None = None, say: Callable[[str], None] = lambda s: None, **options) -> dict:
    """Run benchmarks ``names`` (default: those of the default run) and, when ``out`` is given,
    replace their sections of that markdown file. Returns {name: [Row, ...]}. ``options``:
    read_events, simulate_duration, motion_duration, motion_seeds, real (motion:
    ground-truth files to measure), excerpts (sensor: the excerpts folder), sensor_duration, sensor_wide_duration (None: never widened), models (names), accuracy_models, accuracy_sequences, accuracy_splits,
    accuracy_seeds, accuracy_duration, accuracy_out, accuracy_jobs."""
    from benchmarks.common import (
        finish_rows,
        load_average,
        machine_label,
        section_text,
        write_section,
    )

    names = list(names or [n for n, (_, default) in BENCHMARKS.items() if default])
    unknown = [n for n in names if n not in BENCHMARKS]
    if unknown:
        raise ValueError(f"unknown benchmark {unknown[0]!r}; known: {', '.join(BENCHMARKS)}")
    machine = machine_label()
    results = {}
    for name in names:
        load = load_average()
        say(f"{name}: running{' (quick)' if quick else ''}, load average {load:.2f}" if load is not None else name)
        t0 = time.perf_counter()
        produced = RUNNERS[name](quick, {**options, "say": say})
        rows, intro = produced[0], produced[1]
        if intro is None:  # nothing to measure here (the sensor section without its excerpts): skipped
            say(f"{name}: skipped, nothing written")
            continue
        section = produced[2] if len(produced) > 2 else name
        whole = produced[3] if len(produced) > 3 else None  # a section that is a pure function of committed records
        finish_rows(rows, machine=machine, command=command)
        results[name] = rows
        if quick:
            quick_note = "**Quick run (tiny sizes): these figures say the code works, not how fast it is.** "
            intro = quick_note + intro
            whole = None if whole is None else quick_note + whole
        if out is not None:
            title = (BENCHMARKS[section][0] if section in BENCHMARKS else BENCHMARKS[name][0] + (
                " (reduced run)" if "reduced" in section else f" ({section.split('-', 1)[1]})"))
            write_section(out, section, whole if whole is not None else section_text(rows, intro=intro, load=load),
                          title=title)
        say(f"{name}: {len(rows)} rows in {time.perf_counter() - t0:.0f} s")
    return results


__all__ = ["BENCHMARKS", "run_benchmarks"]
