"""The ``eventpose`` command line: a thin shell over the library, one library call per subcommand.

Each subcommand has ``add_<name>(subparsers)`` that declares its arguments and a ``run_<name>(args)``
that makes the one library call and prints. Heavy modules (torch, matplotlib) are imported inside
the ``run_`` functions, so ``eventpose --help``, ``inspect`` and ``images`` start fast.

Bad input (:class:`~eventpose.errors.InputError`, an OSError of a file) becomes one line on
stderr, ``eventpose: error: FILE:LINE: what is wrong (value)``, and exit status 2; never a
traceback. Any other exception is a bug and says so, on one line, with exit status 1 (``-v``:
its traceback).
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import logging
import os
import signal
import sys
from pathlib import Path

import eventpose
from eventpose.atomic import FULL_ERRNOS, NoSpaceError
from eventpose.config import (
    default_recipe,
    explicit_keys,
    list_recipes,
    load_config,
    resolve_config,
)
from eventpose.data.representations import REPRESENTATIONS
from eventpose.data.splits import SPLIT_KINDS
from eventpose.errors import InputError, one_line, printable

log = logging.getLogger("eventpose")


# --------------------------------------------------------------------------------------- inspect
def add_inspect(sub) -> None:
    p = sub.add_parser("inspect", help="summarise a sequence (events, ground truth, windows)")
    p.add_argument("seq", help="sequence folder or .zip in the Event Camera Dataset layout, a ROS 1 or 2 bag, an HDF5 "
                                "file (DSEC, Prophesee, MVSEC, ...), or an aedat4, Prophesee RAW or DAT file")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--png", metavar="FILE", help="also draw a few event images into FILE (without ground truth: "
                                                 "windows of 5 ms)")
    _add_force_option(p, "replace the --png FILE when it exists")
    _add_reader_options(p)
    _add_groundtruth_option(p)


def run_inspect(args) -> int:
    from eventpose.atomic import check_output
    from eventpose.evaluation.summary import draw_event_images, summarize_sequence

    if args.png:
        check_output(args.png, force=args.force, kind="file")  # before the sequence is read
    seq = _read_sequence(args)
    summary = summarize_sequence(seq)
    if args.png:
        draw_event_images(seq, args.png)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        from eventpose.evaluation.motion import format_statistics
        from eventpose.evaluation.sensor import format_figures

        motion = summary.pop("motion", None)
        sensor = summary.pop("sensor", None)
        per_window = summary.pop("events_per_window", None)
        for key, value in summary.items():
            print(f"{key:>18}: {value}")
            if key == "num_windows" and per_window is not None:
                print(f"{'events a window':>18}: median {per_window['median']:.0f} (10th-90th percentile "
                      f"{per_window['p10']:.0f}-{per_window['p90']:.0f})")
        if motion is not None:
            print("motion (ground truth):")
            for label, text in format_statistics(motion):
                print(f"  {label}: {text}")
        if sensor is not None:
            print(f"sensor ({sensor['sample']}):")
            for label, text in format_figures(sensor):
                print(f"  {label}: {text}")
        if seq.poses is None:
            print(f"{'ground truth':>18}: none (events only; --groundtruth FILE pairs a trajectory recorded apart)")
        if args.png:
            print(f"{'png':>18}: {args.png}")
    return 0


# ---------------------------------------------------------------------------------------- images
def add_images(sub) -> None:

    p = sub.add_parser("images", help="write a sequence's event images to an .npz")
    p.add_argument("seq", help="sequence folder, .zip, ROS .bag or HDF5 file")
    p.add_argument("--out", required=True, metavar="FILE.npz")
    p.add_argument("--fraction", type=_fraction, default=1.0, metavar="F",
                   help="keep the last F of each window's events (0 < F <= 1; default 1)")
    p.add_argument("--representation", default="polarity", choices=sorted(REPRESENTATIONS))
    p.add_argument("--window-ms", type=_positive_float, metavar="MS",
                   help="a sequence without ground truth (a camera's recording): windows of MS from its first event "
                        "(with ground truth, the windows lie between its stamps)")
    _add_force_option(p, "replace FILE.npz when it exists")
    _add_reader_options(p)
    _add_groundtruth_option(p)


def run_images(args) -> int:
    from eventpose.atomic import check_output
    from eventpose.evaluation.summary import write_images_npz

    check_output(args.out, force=args.force, kind="file")  # before the sequence is read
    seq = _read_sequence(args)
    n = write_images_npz(seq, args.out, fraction=args.fraction, representation=args.representation,
                         force=args.force, window_s=None if args.window_ms is None else args.window_ms / 1e3)
    print(f"wrote {n} images to {args.out}")
    return 0


# ------------------------------------------------------------------------------- the other jobs
def add_simulate(sub) -> None:
    p = sub.add_parser("simulate", help="simulate a sequence in the Event Camera Dataset layout")
    p.add_argument("out", help="output folder")
    p.add_argument("--scene", default="shapes", choices=SCENE_NAMES, help="the scene (default shapes)")
    p.add_argument("--motion", default="6dof", choices=MOTION_NAMES, help="the motion (default 6dof)")
    p.add_argument("--duration", type=_duration, default=10.0, metavar="S", help=f"seconds (default 10; {DURATION_BOUND})")
    _add_seed_option(p)
    p.add_argument("--rate", type=_positive_float, default=200.0, metavar="HZ", help="ground-truth rate in Hz (default 200)")
    p.add_argument("--frames", type=_positive_float, default=None, metavar="HZ",
                   help="also write intensity frames at HZ (images.txt + images/)")
    _add_mocap_options(p)
    _add_force_option(p, "replace OUT whole when it holds anything (a recording, an earlier simulation)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run_simulate(args) -> int:
    from eventpose.simulate import write_simulated_sequence

    out = write_simulated_sequence(args.out, args.scene, args.motion, args.duration, args.seed, args.rate,
                                   frames_hz=args.frames, progress=_progress(args), force=args.force,
                                   mocap=_mocap_model(args))
    print(f"wrote {args.scene}/{args.motion}, {args.duration:g} s: {out}")
    return 0


def add_simulate_suite(sub) -> None:
    p = sub.add_parser("simulate-suite", help="simulate the archetypes of the paper's experiments "
                                              "(OUT/shapes_rotation, OUT/boxes_translation, ...)")
    p.add_argument("out", help="output folder")
    p.add_argument("--duration", type=_duration, default=60.0, metavar="S",
                   help=f"seconds per sequence (default 60, as the dataset; {DURATION_BOUND})")
    _add_seed_option(p)
    p.add_argument("--jobs", type=_positive_int, default=1, metavar="N",
                   help="sequences simulated at once in worker processes (default 1)")
    _add_mocap_options(p)
    _add_force_option(p, "replace each OUT/NAME whole when it holds anything (an earlier suite)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run_simulate_suite(args) -> int:
    from eventpose.simulate import simulate_suite

    for folder in simulate_suite(args.out, args.duration, args.seed, progress=_progress(args),
                                 jobs=args.jobs, force=args.force, mocap=_mocap_model(args)):
        print(f"wrote {folder}")
    return 0


#: the mocap model's bounds and defaults (eventpose.simulate.mocap.MocapModel; a test holds them
#: equal), named here so that --help and the parsing need not import the simulator
POSE_NOISE_MM_MAX, POSE_NOISE_DEG_MAX, POSE_OFFSET_MS_MAX, POSE_DROP_MAX = 100.0, 10.0, 1000.0, 0.5
POSE_NOISE_MM_DEFAULT, POSE_NOISE_DEG_DEFAULT, POSE_OFFSET_MS_DEFAULT, POSE_DROP_DEFAULT = 1.0, 0.1, 3.0, 0.002
#: each mocap option: its flag, its namespace name, the model's setting and the factor from the option's unit
MOCAP_OPTIONS = (("--pose-noise-mm", "pose_noise_mm", "position_noise_m", 1e-3),
                 ("--pose-noise-deg", "pose_noise_deg", "orientation_noise_deg", 1.0),
                 ("--pose-offset-ms", "pose_offset_ms", "time_offset_s", 1e-3),
                 ("--pose-drop", "pose_drop", "drop_rate", 1.0))


def _add_mocap_options(p) -> None:
    """The ground truth's motion-capture model (eventpose.simulate.mocap): each setting, or none."""
    g = p.add_argument_group("ground truth like a motion capture (eventpose.simulate.mocap; each option not given "
                             "keeps the model's default)")
    g.add_argument("--pose-noise-mm", type=_float_between(0.0, POSE_NOISE_MM_MAX, low_open=False,
                                                          what=f"a number of mm from 0 to {POSE_NOISE_MM_MAX:g}"),
                   metavar="MM", help=f"position noise, std per axis (default {POSE_NOISE_MM_DEFAULT:g})")
    g.add_argument("--pose-noise-deg", type=_float_between(0.0, POSE_NOISE_DEG_MAX, low_open=False,
                                                           what=f"a number of degrees from 0 to {POSE_NOISE_DEG_MAX:g}"),
                   metavar="DEG", help=f"orientation noise, std per axis of a rotation vector "
                                       f"(default {POSE_NOISE_DEG_DEFAULT:g})")
    g.add_argument("--pose-offset-ms", type=_float_between(-POSE_OFFSET_MS_MAX, POSE_OFFSET_MS_MAX, low_open=False,
                                                           what=f"a number of ms from -{POSE_OFFSET_MS_MAX:g} to "
                                                                f"{POSE_OFFSET_MS_MAX:g}"),
                   metavar="MS", help=f"the poses' stamps shifted by MS, a mocap/camera clock offset "
                                      f"(default {POSE_OFFSET_MS_DEFAULT:g})")
    g.add_argument("--pose-drop", type=_float_between(0.0, POSE_DROP_MAX, low_open=False,
                                                      what=f"a fraction from 0 to {POSE_DROP_MAX:g}"),
                   metavar="F", help=f"share of poses dropped, never the first, the last or two in a row "
                                     f"(default {POSE_DROP_DEFAULT:g})")
    g.add_argument("--exact-groundtruth", action="store_true",
                   help="the exact poses at exact stamps instead (no noise, offset or drops)")


def _mocap_model(args):
    """The MocapModel the mocap options ask for (None: --exact-groundtruth)."""
    from eventpose.simulate.mocap import MocapModel

    given = {setting: getattr(args, dest) * scale for _, dest, setting, scale in MOCAP_OPTIONS
             if getattr(args, dest) is not None}
    if args.exact_groundtruth:
        if given:
            flags = [flag for flag, dest, _, _ in MOCAP_OPTIONS if getattr(args, dest) is not None]
            raise InputError("--exact-groundtruth takes no mocap settings", value=" ".join(flags))
        return None
    return MocapModel(**given)


def add_demo(sub) -> None:
    p = sub.add_parser("demo", help="the whole method on the built-in simulated default, no data needed")
    p.add_argument("--out", default="demo-out", help="output folder (default demo-out)")
    p.add_argument("--duration", type=_duration, default=None, metavar="S",
                   help=f"simulated seconds (default 60; {DURATION_BOUND})")
    _add_seed_option(p)
    p.add_argument("overrides", nargs="*", metavar="key=value", help="training config overrides, e.g. optim.epochs=5")
    p.add_argument("--no-progress", action="store_true")


def run_demo(args) -> int:
    from eventpose.evaluation.floors import gap_closed_sentence
    from eventpose.evaluation.report import floors_table, format_text, results_table
    from eventpose.workflows.demo import DEMO_DURATION_S
    from eventpose.workflows.demo import run_demo as demo

    results = demo(args.out, duration_s=args.duration or DEMO_DURATION_S, seed=args.seed, overrides=args.overrides,
                   progress=_progress(args), say=_say)
    print()
    print(format_text(results_table(results)))
    _print_floors(floors_table([results]))
    avg = results["average"]
    t = results["timings"]
    print(f"\nmedian error on the last 30 % (the {results['split']} split): {avg['median_position_m']:.4f} m, "
          f"{avg['median_orientation_deg']:.2f} deg  (inference {results['inference_ms_batch1']:.1f} ms per image, batch 1)")
    floors = results.get("floors")
    if floors:
        mean, oracle = floors["mean pose"]["average"], floors["oracle nearest pose"]["average"]
        near = floors["nearest image"]["average"]
        print(f"floors: mean pose {mean['median_position_m']:.4f} m, {mean['median_orientation_deg']:.2f} deg; "
              f"nearest training image {near['median_position_m']:.4f} m, {near['median_orientation_deg']:.2f} deg; "
              f"oracle nearest pose {oracle['median_position_m']:.4f} m, {oracle['median_orientation_deg']:.2f} deg")
        print(gap_closed_sentence("the model", results["solvability"]["average"], mean,
                                  gap="of the mean-pose-to-oracle gap"))
    print(f"time: simulate {t['simulate_s']:.0f} s, train {t['train_s']:.0f} s, evaluate {t['evaluate_s']:.0f} s")
    eval_dir = Path(results["eval_dir"])
    print(f"table:  {eval_dir / 'table.md'}")
    for name in results["files"]["plots"]:
        print(f"plot:   {eval_dir / name}")
    return 0


def add_reproduce(sub) -> None:
    p = sub.add_parser("reproduce", help="the paper's whole protocol (Tables I and II) on a folder of sequences")
    p.add_argument("--data", required=True, metavar="DIR", help="the Event Camera Dataset unpacked, or a simulated suite")
    p.add_argument("--model", default="splstm-compact", help="model name (see 'eventpose models')")
    p.add_argument("--out", default="runs/reproduce", metavar="DIR")
    p.add_argument("--config", metavar="NAME|FILE", help="a shipped recipe's name (see 'eventpose configs') or a TOML "
                                                          "file, for every run (default: the model's recipe for each split)")
    p.add_argument("--split", choices=(*SPLIT_KINDS, "both"), default="both")
    p.add_argument("--quick", action="store_true", help="a few epochs per sequence: runnable on a CPU")
    p.add_argument("--jobs", type=_positive_int, default=1, metavar="N",
                   help="trainings at once, one a worker process (with device=cuda: one a GPU, cuda:0, cuda:1, ...)")
    p.add_argument("overrides", nargs="*", metavar="key=value", help="config overrides")
    p.add_argument("--no-progress", action="store_true")


def run_reproduce(args) -> int:
    from eventpose.evaluation.report import floors_table, format_text, results_table
    from eventpose.workflows.reproduce import reproduce

    splits = SPLIT_KINDS if args.split == "both" else (args.split,)
    tables = reproduce(args.data, args.model, args.out, config=args.config, overrides=args.overrides,
                       quick=args.quick, splits=splits, progress=_progress(args), say=_say, jobs=args.jobs)
    for split, results in tables.items():
        print(f"\n{'Table I' if split == 'random' else 'Table II'}: {args.model}, {split} split")
        print(format_text(results_table(results)))
        _print_floors(floors_table([results]))
        print(f"written: {Path(results['eval_dir']) / 'table.md'} and plots beside it")
    return 0


def _print_floors(table) -> None:
    """The floors table after a blank line, when there is one."""
    if table is not None:
        from eventpose.evaluation.report import format_text

        print("\n" + format_text(table))


def _progress(args) -> bool:
    """Whether a command draws its progress bar: on a terminal (never into a log file or a pipe)
    and without ``--no-progress``."""
    return not args.no_progress and sys.stderr.isatty()


def _say(message: str) -> None:
    if _is_main_process():
        print(f"eventpose: {message}", file=sys.stderr, flush=True)


def add_models(sub) -> None:
    p = sub.add_parser("models", help="list the registered models with parameter counts")
    p.add_argument("--json", action="store_true", help="print the list as JSON")


def run_models(args) -> int:
    from eventpose.models import describe_models

    rows = describe_models()
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        width = max(len(r["name"]) for r in rows)
        for r in rows:
            size = "x".join(str(v) for v in r["input_size"])
            print(f"{r['name']:<{width}}  {r['num_parameters'] / 1e6:8.2f} M  {size:>7}  {r['description']}")
    return 0


def add_configs(sub) -> None:
    p = sub.add_parser("configs", help="list the shipped training recipes (give one to --config by name), or print one")
    p.add_argument("name", nargs="?", help="a recipe to print whole")
    p.add_argument("--json", action="store_true", help="print the list as JSON")


def run_configs(args) -> int:
    if args.name is not None:
        sys.stdout.write(resolve_config(args.name).read_text())
        return 0
    recipes = list_recipes()
    if args.json:
        print(json.dumps([{"name": r.name, "summary": r.summary, "path": str(r.path)} for r in recipes], indent=2))
        return 0
    width = max(len(r.name) for r in recipes)
    for r in recipes:
        print(f"{r.name:<{width}}  {r.summary}\n{'':<{width}}  {r.path}")
    return 0


def add_train(sub) -> None:
    p = sub.add_parser("train", help="train a model on the training split of one or more sequences")
    p.add_argument("--data", nargs="+", action="extend", required=True, metavar="SEQ", help="sequence folders, .zip, ROS .bag or HDF5 files")
    p.add_argument("--split", choices=SPLIT_KINDS, default=None, help="random (default) or novel")
    p.add_argument("--model", default=None, help="model name (see 'eventpose models'); default splstm-compact")
    p.add_argument("--out", required=True, metavar="RUN", help="run folder to write")
    p.add_argument("--config", metavar="NAME|FILE", help="a shipped recipe's name (see 'eventpose configs': novel, "
                                                          "paper, ...) or a TOML file (default: the model's recipe for the split)")
    p.add_argument("overrides", nargs="*", metavar="key=value", help="config overrides, e.g. optim.lr=3e-4")
    p.add_argument("--epochs", type=_positive_int, metavar="N", help="epochs (optim.epochs)")
    p.add_argument("--batch-size", type=_positive_int, metavar="N", help="windows per training batch (optim.batch_size)")
    p.add_argument("--lr", type=_learning_rate, metavar="LR",
                   help="learning rate (optim.lr; 0 < LR <= 10, far above any recipe's 1e-5 to 2e-3)")
    _add_seed_option(p, "the model's seed: initialisation, shuffling, dropout", default=None)
    p.add_argument("--split-seed", type=_seed, metavar="N",
                   help=f"the seed that draws a random split (default 0; {SEED_BOUND})")
    p.add_argument("--train-stride", type=_positive_int, metavar="K",
                   help="train on every K-th training window (after validation is carved out; default 1)")
    p.add_argument("--max-train-images", type=_positive_int, metavar="N",
                   help="train on at most N training windows, evenly spaced (default: all)")
    p.add_argument("--device", help="cpu, cuda, cuda:1, ...")
    gpu = p.add_argument_group("GPU options (each also a config key)")
    gpu.add_argument("--amp", action="store_true", default=None, help="bfloat16 autocast (amp=true)")
    gpu.add_argument("--channels-last", action="store_true", default=None,
                     help="channels-last memory format for the model and its batches (channels_last=true)")
    gpu.add_argument("--compile", action="store_true", default=None, help="torch.compile, CUDA only (compile=true)")
    gpu.add_argument("--num-workers", type=_non_negative_int, metavar="N",
                     help="DataLoader worker processes making the batches (num_workers=N)")
    start = p.add_mutually_exclusive_group()
    start.add_argument("--resume", action="store_true",
                       help="continue RUN from its last checkpoint, with its recorded settings (those given "
                            "explicitly that a resumed run may change, such as --epochs, are changed and said)")
    start.add_argument("--force", action="store_true", help="start RUN over when it holds a run already "
                                                            "(its checkpoints, metrics and eval are removed)")
    p.add_argument("--init", metavar="CKPT", help="start from another checkpoint's weights (fine-tuning)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_reader_options(p)
    _add_groundtruth_option(p, several="--data")


def run_train(args) -> int:
    from eventpose.training.train import check_model, train

    flags = {"split": args.split, "model.name": args.model, "optim.epochs": args.epochs,
             "optim.batch_size": args.batch_size, "optim.lr": args.lr, "seed": args.seed, "split_seed": args.split_seed,
             "data.train_stride": args.train_stride, "data.max_train_images": args.max_train_images,
             "device": args.device, "amp": args.amp, "channels_last": args.channels_last, "compile": args.compile,
             "num_workers": args.num_workers}
    overrides = list(args.overrides) + [f"{k}={_toml_literal(v)}" for k, v in flags.items() if v is not None]
    config_path = args.config
    if config_path is None and not args.resume:  # the recipe reproduce trains this model and split with
        config_path = default_recipe(args.model, args.split)
        _say(f"{args.model or 'splstm-compact'}, {args.split or 'random'} split: training with {config_path}.toml "
             "(give --config to choose another)")
    config = load_config(config_path, overrides)
    if any(o.startswith("model.") for o in overrides):  # the model is checked before any data is read
        source = "command line"
    else:
        source = "config" if config_path is None else os.fspath(resolve_config(config_path))
    check_model(config, source=source)
    sequences = _read_sequences(args)
    result = train(config, sequences, args.out, resume=args.resume, init=args.init, progress=_progress(args),
                   resume_keys=explicit_keys(config_path, overrides), force=args.force)
    if not _is_main_process():
        return 0
    for change in result["changes"]:
        _say(f"resumed with {change}")
    print(f"trained {config.model.name} for {result.get('epoch', 0)} epochs: {args.out}")
    if "val_median_position_m" in result:
        print(f"validation median error: {result['val_median_position_m']:.4f} m, "
              f"{result['val_median_orientation_deg']:.3f} deg")
    print(f"best checkpoint: {result['best']}")
    return 0


def add_prepare(sub) -> None:
    p = sub.add_parser("prepare", help="prepare the memory-mapped image shards a training with data.shards reads")
    p.add_argument("--data", nargs="+", action="extend", required=True, metavar="SEQ", help="sequence folders, .zip, ROS .bag or HDF5 files")
    p.add_argument("--config", metavar="NAME|FILE", help="the training's recipe (see 'eventpose configs') or TOML file "
                                                          "(its data section decides the shards)")
    p.add_argument("overrides", nargs="*", metavar="key=value", help="config overrides, e.g. data.representation=\"voxel\"")
    p.add_argument("--jobs", type=_positive_int, metavar="N", help="processes preparing the shards (default: data.shard_jobs, 1)")
    p.add_argument("--shards-dir", metavar="DIR",
                   help="where (default: data.shards_dir, else $EVENTPOSE_CACHE_DIR/shards, else ~/.cache/eventpose/shards)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_reader_options(p)


def run_prepare(args) -> int:
    from eventpose.training.train import training_shards

    flags = {"data.shard_jobs": args.jobs, "data.shards_dir": args.shards_dir}
    overrides = list(args.overrides) + [f"{k}={_toml_literal(v)}" for k, v in flags.items() if v is not None]
    config = load_config(args.config, overrides)  # data.shard_jobs (--jobs) at least 1, as every key, checked
    train_shards, val_shards = training_shards(config, _read_sequences(args), progress=_progress(args))
    paths = sorted({str(p) for p in [*train_shards, *val_shards] if p is not None})
    print(f"{len(paths)} shards ready for {len(args.data)} sequences in {Path(paths[0]).parent if paths else '-'}"
          " (train with data.shards=true and the same data settings)")
    return 0


def _toml_literal(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return f'"{value}"' if isinstance(value, str) else repr(value)


# -------------------------------------------------------------------------------- evaluate, score
def add_evaluate(sub) -> None:
    p = sub.add_parser("evaluate", help="evaluate runs on their test split: tables, results.json, plots")
    p.add_argument("runs", nargs="+", metavar="RUN", help="run folders (or checkpoint files)")
    p.add_argument("--data", nargs="+", action="extend", metavar="SEQ",
                   help="sequence folders, .zip, .bag or .h5 files instead of the paths the checkpoints recorded "
                        "(matched by name; positionally for a one-sequence run)")
    p.add_argument("--json", action="store_true",
                   help="print results.json's dict (a list of them for several runs)")
    p.add_argument("--fractions", nargs="+", action="extend", default=None, metavar="F",
                   help="robustness study: fractions of each window's events, space-separated like every list "
                        "(commas also read; default 0.1 0.2 ... 1.0; 'none' to skip it)")
    p.add_argument("--device", default="cpu", help="cpu, cuda, cuda:1, ...")
    p.add_argument("--mc-samples", type=_non_negative_int, default=None, metavar="N",
                   help="Monte-Carlo passes for bayesian-posenet (default 40, Bayesian PoseNet's: evaluate measures "
                        "the Bayesian model by the mean of its passes; 0: one deterministic pass)")
    _add_point_draws_option(p)
    p.add_argument("--batch-size", type=_positive_int, default=64, metavar="N",
                   help="windows per forward pass (default 64)")
    p.add_argument("--no-plots", action="store_true", help="write the tables and results.json only")
    p.add_argument("--max-test", type=_positive_int, default=None, metavar="N",
                   help="score at most N test windows per sequence, evenly spaced (model and floors alike)")
    p.add_argument("--out", metavar="DIR", help="also write the side-by-side table as DIR/comparison.md and .csv "
                                                "(each run's evaluation replaces RUN/eval whole)")
    _add_force_option(p, "replace --out DIR whole when it holds anything")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (default: one on a terminal)")
    p.add_argument("--groundtruth", nargs="+", action="extend", metavar="GT.txt",
                   help="separate ground-truth files (TUM: t px py pz qx qy qz qw; an HDF5 file's poses; a ROS bag's "
                        "pose topic), one per --data path in its "
                        "order (without --data: one per sequence of the run); a run trained with --groundtruth "
                        "reads its files again without it")
    _add_groundtruth_topic_option(p, recorded=True)


def _parse_fractions(values: list[str] | str | None):
    """--fractions' numbers: space-separated tokens (each may hold commas), or "none"."""
    from eventpose.evaluation.evaluate import DEFAULT_FRACTIONS

    if values is None:
        return DEFAULT_FRACTIONS
    tokens = [v for text in ([values] if isinstance(values, str) else values) for v in text.split(",") if v.strip()]
    if not tokens or [t.strip().lower() for t in tokens] == ["none"]:
        return ()
    out = []
    for token in tokens:
        try:
            out.append(float(token))
        except ValueError:
            raise InputError("--fractions takes numbers in (0, 1], space- or comma-separated, or none (run folders "
                             "go before it)", path="command line", value=token) from None
    return tuple(out)


def run_evaluate(args) -> int:
    from eventpose.atomic import check_output
    from eventpose.evaluation.evaluate import evaluate_run
    from eventpose.evaluation.report import (
        compare_runs,
        floors_table,
        format_text,
        write_comparison,
    )

    if args.out:
        check_output(args.out, force=args.force)  # before any run is evaluated
    fractions = _parse_fractions(args.fractions)
    results = [evaluate_run(run, data=args.data, fractions=fractions, device=args.device,
                            mc_samples=args.mc_samples, batch_size=args.batch_size, plots=not args.no_plots,
                            progress=_progress(args), max_test_windows=args.max_test, groundtruth=args.groundtruth,
                            groundtruth_topic=args.groundtruth_topic, point_draws=args.point_draws)
               for run in args.runs]
    table = compare_runs(results)
    floors = floors_table(results)
    comparison = write_comparison(results, args.out, force=args.force) if args.out else None
    if args.json:
        print(json.dumps(results[0] if len(results) == 1 else results, indent=2))
        return 0
    print(format_text(table))
    _print_floors(floors)
    for r in results:
        eval_dir = Path(r["eval_dir"])
        print(f"\n{r['run']}: {r['model']}, {r['split']} split, epoch {r['epoch']}, "
              f"{r['inference_ms_batch1']:.2f} ms per image (batch 1)")
        print(f"  {eval_dir / 'results.json'}")
        for name in r["files"]["plots"]:
            print(f"  {eval_dir / name}")
    if comparison is not None:
        print(f"\n{comparison}")
    return 0


def add_score(sub) -> None:
    p = sub.add_parser("score", help="score a poses file against ground truth (interpolated at the pose times)")
    p.add_argument("poses", metavar="POSES.txt", help="poses in groundtruth.txt format (t px py pz qx qy qz qw)")
    p.add_argument("--groundtruth", required=True, metavar="GT.txt", help="the ground truth (groundtruth.txt)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")


def run_score(args) -> int:
    from eventpose.evaluation.evaluate import score_poses

    result = score_poses(args.poses, args.groundtruth)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for key, value in result.items():
            print(f"{key:>22}: {value:.6g}" if isinstance(value, float) else f"{key:>22}: {value}")
    return 0


# ------------------------------------------------------------------------------------ relocalize
def add_relocalize(sub) -> None:
    p = sub.add_parser("relocalize", help="poses from an event stream (a file, a sequence or stdin), "
                                          "written as its windows close")
    p.add_argument("--checkpoint", required=True, metavar="CKPT|RUN|MODEL.onnx",
                   help="a checkpoint (.pt), a run folder (its best.pt) or an exported .onnx")
    p.add_argument("--events", required=True, metavar="FILE|SEQ|-",
                   help="an events.txt, a sequence folder, .zip, ROS .bag or HDF5 file, or - for stdin (read as it arrives)")
    p.add_argument("--out", required=True, metavar="POSES.txt|-",
                   help="poses in groundtruth.txt format (t px py pz qx qy qz qw, t the window's end); "
                        "- for stdout, flushed after every batch")
    window = p.add_mutually_exclusive_group()
    window.add_argument("--window-ms", type=_positive_float, metavar="MS",
                        help="window duration (default: the training data's ground-truth interval; 5 ms if the "
                             "checkpoint does not record it); a model trained on count windows gets the last N "
                             "events at each window's end, no pose before N events")
    window.add_argument("--window-events", type=_positive_int, metavar="N",
                        help="consecutive windows of N events instead")
    p.add_argument("--batch-size", type=_positive_int, default=16, metavar="N",
                   help="windows per forward pass (default 16)")
    _add_deprecated_alias(p, "--batch", "--batch-size", type=_positive_int)
    p.add_argument("--max-gap-s", type=_positive_float, default=None, metavar="S",
                   help="the longest pause between two events (default 60): a larger jump in time is an error, "
                        "not a pause owing S / window empty windows (emitted a batch at a time: the memory a pause "
                        "takes does not grow with its length)")
    p.add_argument("--device", default="cpu", help="cpu, cuda, cuda:1, ... (torch checkpoints)")
    p.add_argument("--threads", type=_positive_int, default=None, metavar="N",
                   help="intra-op threads of torch or ONNX Runtime")
    p.add_argument("--mc-samples", type=_non_negative_int, default=0, metavar="N",
                   help="Monte-Carlo passes for bayesian-posenet (default 0, one deterministic pass: a stream wants "
                        "its poses at once, and N passes cost N times the time; evaluate's default is 40)")
    _add_point_draws_option(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_force_option(p, "replace POSES.txt when it exists")
    _add_reader_options(p)


def run_relocalize(args) -> int:
    from eventpose.deploy.stream import DEFAULT_MAX_GAP_S, relocalize_stream

    report = None
    with _poses_output(args.out) as out:
        report = relocalize_stream(
            args.checkpoint, args.events, out, window_s=None if args.window_ms is None else args.window_ms / 1e3,
            window_events=args.window_events, batch_size=args.batch_size,
            max_gap_s=DEFAULT_MAX_GAP_S if args.max_gap_s is None else args.max_gap_s, device=args.device,
            threads=args.threads, mc_samples=args.mc_samples, point_draws=args.point_draws,
            sensor_size=tuple(args.sensor_size) if args.sensor_size else None, sort=args.sort,
            use_cache=not args.no_cache, progress=_progress(args), force=args.force)
    if report is None:  # the reader of stdout went away (| head): stop quietly
        return 0
    _say(f"{report.num_windows} windows ({report.window}) from {report.num_events} events in {report.wall_s:.2f} s: "
         f"{report.windows_per_s:.1f} windows/s, real-time factor {report.real_time_factor:.2f} "
         f"({report.duration_s:.3f} s of events)")
    return 0


@contextlib.contextmanager
def _poses_output(path: str):
    """Where relocalize writes: stdout's binary stream for "-" (a reader that goes away, as
    ``| head`` does, ends the command quietly), else the path itself (written atomically by the
    library)."""
    if path != "-":
        yield path
        return
    try:
        yield sys.stdout.buffer
        sys.stdout.buffer.flush()
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())


# ---------------------------------------------------------------------------------------- export
def add_export(sub) -> None:
    p = sub.add_parser("export", help="export a trained model to ONNX, checked against torch")
    p.add_argument("checkpoint", metavar="CKPT", help="a checkpoint (.pt) or a run folder (its best.pt)")
    p.add_argument("--out", required=True, metavar="FILE", help="the ONNX file to write")
    _add_deprecated_alias(p, "--onnx", "--out")
    p.add_argument("--opset", type=_int_between(-INT_MAX, INT_MAX, "an integer"), default=None, metavar="N",
                   help="ONNX opset (default 18; 18 up to the newest the installed onnx knows)")
    p.add_argument("--no-check", action="store_true", help="skip the ONNX Runtime vs torch parity check")
    p.add_argument("--check-samples", type=_int_between(1, CHECK_SAMPLES_MAX), default=8, metavar="N",
                   help=f"event images (or point sets) for the parity check (default 8; 1 to {CHECK_SAMPLES_MAX}: "
                        "at least one to compare, and each is one more pass through torch and ONNX Runtime)")
    _add_force_option(p, "replace the ONNX file when it exists")
    p.add_argument("--json", action="store_true", help="print the export report as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run_export(args) -> int:
    from eventpose.deploy.export import DEFAULT_OPSET, export_onnx
    from eventpose.deploy.predictors import INPUT_NAME, OUTPUT_NAME

    opset = DEFAULT_OPSET if args.opset is None else args.opset
    report = export_onnx(args.checkpoint, args.out, opset=opset, check=not args.no_check,
                         check_samples=args.check_samples, progress=_progress(args), force=args.force)
    if args.json:
        print(json.dumps(report.to_dict(), indent=2))
        return 0
    shape = ", ".join(map(str, report.input_shape))  # (C, H, W) of an event image, (C, N) of a point set
    samples = "point sets" if len(report.input_shape) == 2 else "event images"
    print(f"{report.path}: {report.model}, {report.size_bytes / 2**20:.1f} MiB, opset {report.opset}, "
          f"input {INPUT_NAME} (batch, {shape}) -> {OUTPUT_NAME} (batch, 7), {report.export_s:.1f} s")
    if report.checked:
        print(f"parity on {report.check_samples} {samples}: position {report.max_position_diff_m:.2g} m, "
              f"orientation {report.max_orientation_diff_deg:.2g} deg; batch 1: onnxruntime "
              f"{report.onnxruntime_ms:.2f} ms, torch {report.torch_ms:.2f} ms")
    return 0


# --------------------------------------------------------------------------------------- convert
def add_convert(sub) -> None:
    p = sub.add_parser("convert", help="convert events (and a sequence's ground truth and calibration) into an HDF5 "
                                       "file (DSEC's layout) or a folder in the dataset's text layout")
    p.add_argument("source", metavar="SEQ|events.txt",
                   help="a sequence folder, .zip, ROS bag or HDF5 file, or an events.txt")
    p.add_argument("--out", required=True, metavar="FILE.h5|DIR",
                   help="an .h5 file: HDF5 (a sequence folder's events.h5 is read when it has no events.txt); "
                        "anything else: a folder of events.txt (with a 'width height' first line), groundtruth.txt "
                        "and calib.txt")
    p.add_argument("--compression", choices=("lzf", "gzip", "none"), default="lzf",
                   help="HDF5 only: lzf (default: fast, about a third of none's size), gzip (a little smaller, "
                        "slower) or none (largest, fastest to read)")
    p.add_argument("--time-unit", choices=("us", "exact"), default="us",
                   help="HDF5 only: us (default: whole microseconds, DSEC's unit, which its readers assume; finer "
                        "times are rounded) or exact (the times back exactly: microseconds, nanoseconds or float "
                        "seconds, as the units attribute says)")
    _add_force_option(p, "replace --out when it exists (a folder: whole)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_reader_options(p)
    _add_groundtruth_option(p)


def run_convert(args) -> int:
    import time

    from eventpose.io import convert
    from eventpose.io.hdf5 import HDF5_SUFFIXES

    t_start = time.perf_counter()
    result = convert(args.source, args.out, sensor_size=tuple(args.sensor_size) if args.sensor_size else None,
                     sort=args.sort, use_cache=not args.no_cache, compression=args.compression,
                     time_unit=args.time_unit,
                     progress=not args.no_progress and sys.stderr.isatty(), groundtruth=args.groundtruth,
                     groundtruth_topic=_groundtruth_topic(args), force=args.force)
    poses = f", {result.num_poses} poses" if result.num_poses else ""
    form = args.compression if result.path.suffix.lower() in HDF5_SUFFIXES else "text"
    print(f"wrote {result.num_events} events ({result.width} x {result.height}, t in {result.time_unit}){poses} to "
          f"{result.path}: {result.size_bytes / 2**20:.1f} MiB, {form}, {time.perf_counter() - t_start:.1f} s")
    return 0


# ----------------------------------------------------------------------------------------- bench
def add_bench(sub) -> None:
    from eventpose.workflows.bench import benchmarks_main, source_checkout

    help_text = "run the benchmarks and write their BENCHMARKS.md rows (from a source checkout)"
    root = source_checkout()
    if root is None:
        # no benchmarks/ to take the options from: accept anything, and run_bench says why it cannot run
        p = sub.add_parser("bench", help=help_text, prefix_chars="\0", add_help=False)
        p.add_argument("rest", nargs="*", help=argparse.SUPPRESS)
        return
    benchmarks_main(root).add_arguments(sub.add_parser("bench", help=help_text))


def run_bench(args) -> int:
    from eventpose.workflows.bench import benchmarks_main

    return benchmarks_main().run_from_args(args)


COMMANDS = {
    "inspect": (add_inspect, run_inspect),
    "images": (add_images, run_images),
    "simulate": (add_simulate, run_simulate),
    "simulate-suite": (add_simulate_suite, run_simulate_suite),
    "demo": (add_demo, run_demo),
    "models": (add_models, run_models),
    "configs": (add_configs, run_configs),
    "train": (add_train, run_train),
    "prepare": (add_prepare, run_prepare),
    "reproduce": (add_reproduce, run_reproduce),
    "evaluate": (add_evaluate, run_evaluate),
    "score": (add_score, run_score),
    "relocalize": (add_relocalize, run_relocalize),
    "export": (add_export, run_export),
    "convert": (add_convert, run_convert),
    "bench": (add_bench, run_bench),
}


# ------------------------------------------------------------------------------------- plumbing
# The numeric options' types: each checks its value as the command line is parsed, so a bad number
# is one line naming the flag ("eventpose train: error: --seed must be ...") before anything runs.
SEED_MAX = 2**32 - 1  # numpy's seeds
SEED_BOUND = f"0 to {SEED_MAX}, numpy's seed range"
INT_MAX = 2**31 - 1  # torch's and the C libraries' int
DURATION_MAX_S = 3600.0
DURATION_BOUND = ("at most 3600: an hour takes about an hour and some 700 M events, BENCHMARKS.md's "
                  "1 simulated s a wall s at 0.2 M events/s")
LR_MAX = 10.0
#: the simulator's scenes and motions (eventpose.simulate.scene.SCENES, trajectory.MOTIONS; a test
#: holds them equal), named here so that --help lists them without importing the simulator
SCENE_NAMES = ("shapes", "poster", "boxes", "dynamic", "hdr")
MOTION_NAMES = ("rotation", "translation", "6dof")
POINT_DRAWS_MAX = 64
CHECK_SAMPLES_MAX = 256


class _Bad(argparse.ArgumentTypeError):
    """A value a type function refuses: "must be ...", which :meth:`_Parser.error` puts after the flag."""


def _int_between(low: int, high: int, what: str | None = None):
    """A type function: an integer from ``low`` to ``high`` (written in digits: 1e3 is refused)."""
    what = what or (f"a positive integer (at most {high})" if low == 1 else
                    f"an integer from {low} to {high}")

    def parse(text: str) -> int:
        try:
            value = int(text, 10)
        except ValueError:
            raise _Bad(f"must be {what}, got {text!r}") from None
        if not low <= value <= high:
            raise _Bad(f"must be {what}, got {text}")
        return value

    parse.__name__ = "integer"
    return parse


def _float_between(low: float, high: float, *, low_open: bool, what: str):
    """A type function: a finite number in (low, high] (``low_open``) or [low, high]."""

    def parse(text: str) -> float:
        import math

        try:
            value = float(text)
        except ValueError:
            raise _Bad(f"must be {what}, got {text!r}") from None
        if not math.isfinite(value) or not (value > low if low_open else value >= low) or value > high:
            raise _Bad(f"must be {what}, got {text}")
        return value

    parse.__name__ = "number"
    return parse


_positive_int = _int_between(1, INT_MAX)
_non_negative_int = _int_between(0, INT_MAX, f"a non-negative integer (at most {INT_MAX})")
_seed = _int_between(0, SEED_MAX, f"an integer from 0 to {SEED_MAX} (numpy's seed range)")
_positive_float = _float_between(0.0, 1e300, low_open=True, what="a finite positive number")
_fraction = _float_between(0.0, 1.0, low_open=True, what="a fraction in (0, 1]")
_duration = _float_between(0.0, DURATION_MAX_S, low_open=True,
                           what=f"a positive number of seconds, at most {DURATION_MAX_S:g}")
_learning_rate = _float_between(0.0, LR_MAX, low_open=True, what=f"a positive number, at most {LR_MAX:g}")


def _add_seed_option(p, what: str = "the seed", *, default: int | None = 0) -> None:
    p.add_argument("--seed", type=_seed, default=default, metavar="N", help=f"{what} (default 0; {SEED_BOUND})")


def _add_point_draws_option(p) -> None:
    p.add_argument("--point-draws", type=_int_between(1, POINT_DRAWS_MAX), default=1, metavar="D",
                   help="a point model: the mean pose of D independent draws of each window's points (default 1; "
                        f"1 to {POINT_DRAWS_MAX}: each draw is one more forward pass, D times the time, and 8 "
                        f"draws already gain most, see the README)")


class _DeprecatedAlias(argparse.Action):
    """A hidden old spelling of an option: stores into the new one's place and says the new name."""

    def __init__(self, option_strings, dest, *, new: str, **kwargs):
        self.new = new
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"eventpose: {option_string} is deprecated: use {self.new}", file=sys.stderr)
        setattr(namespace, self.dest, values)


def _add_deprecated_alias(p, old: str, new: str, **kwargs) -> None:
    """``old`` as a hidden, deprecated alias of the option ``new`` (same value, same checks)."""
    action = next(a for a in p._actions if new in a.option_strings)
    if action.required:  # either spelling satisfies it: the check moves to _Parser.parse_known_args
        action.required = False
        p._required_either = getattr(p, "_required_either", []) + [(new, old, action.dest)]
    p.add_argument(old, dest=action.dest, action=_DeprecatedAlias, new=new, metavar=action.metavar,
                   help=argparse.SUPPRESS, default=argparse.SUPPRESS, **kwargs)


class _Parser(argparse.ArgumentParser):
    """argparse with the CLI's wording: a value a type function refuses is bad input, one line
    like every other (``eventpose: error: --seed must be ...``, exit 2); a missing or unknown
    argument keeps argparse's usage and message."""

    def parse_known_args(self, args=None, namespace=None):
        namespace, extras = super().parse_known_args(args, namespace)
        for new, _, dest in getattr(self, "_required_either", []):
            if getattr(namespace, dest, None) is None:
                self.error(f"the following arguments are required: {new}")
        return namespace, extras

    def error(self, message: str):
        import re

        match = re.fullmatch(r"argument (\S+?)(?:/\S+)?: (must .*)", message, flags=re.S)
        if match:  # a bad value is bad input: one line, as every other (no usage to scroll past)
            self.exit(2, printable(f"eventpose: error: {match.group(1)} {match.group(2)}") + "\n")
        match = re.fullmatch(r"argument (\S+?)(?:/\S+)?: invalid choice: (.*) \(choose from (.*)\)", message, flags=re.S)
        if match:  # a name outside its set, likewise
            choices = match.group(3).replace("'", "")
            self.exit(2, printable(f"eventpose: error: {match.group(1)} must be one of {choices}, got "
                                   f"{match.group(2)}") + "\n")
        super().error(message)


def _add_force_option(p, what: str) -> None:
    """``--force``: write over an output that is there already (see :func:`eventpose.atomic.check_output`)."""
    p.add_argument("--force", action="store_true", help=what)


def _add_reader_options(p) -> None:
    p.add_argument("--sensor-size", nargs=2, type=_int_between(1, 65535), metavar=("WIDTH", "HEIGHT"), default=None,
                   help="sensor size if events.txt has no 'width height' first line (default 240 180; 1 to 65535, "
                        "as events store x and y in 16 bits)")
    p.add_argument("--sort", action="store_true", help="sort events whose timestamps go backwards instead of failing")
    p.add_argument("--no-cache", action="store_true", help="do not read or write the binary event cache")


def _add_groundtruth_option(p, *, several: str | None = None) -> None:
    """``--groundtruth``: a separate ground-truth file for the sequence, or with ``several`` (the
    option that names the sequences) one per sequence, in its order."""
    what = "separate ground-truth file" + ("s, one per " + several + " path in its order" if several else "")
    p.add_argument("--groundtruth", nargs="+" if several else None, action="extend" if several else "store",
                   metavar="GT.txt", default=None,
                   help=f"{what}: a TUM trajectory 't px py pz qx qy qz qw' (groundtruth.txt's columns), seconds on "
                        "the events' clock; an HDF5 file's poses (MVSEC's *_gt.hdf5, M3ED's *_pose_gt.h5); or a "
                        "ROS 1/2 bag's pose topic (chosen as for a bag's own ground truth; absolute ROS stamps); its "
                        "poses replace the source's own (for event-only recordings: camera files, HDF5, bags "
                        "without poses, events.txt)")
    _add_groundtruth_topic_option(p)


def _add_groundtruth_topic_option(p, *, recorded: bool = False) -> None:
    """``--groundtruth-topic``: the pose topic of the ``--groundtruth`` bag(s)."""
    p.add_argument("--groundtruth-topic", metavar="TOPIC", default=None,
                   help="the pose topic of the --groundtruth ROS bag (of every one, for several), e.g. /vicon/davis "
                        "(default: /optitrack/davis, else the first pose topic, as for a bag's own ground truth); "
                        "recorded in the run, so evaluate reads it again"
                        + ("; without --groundtruth, the topic to read the run's recorded ground-truth bags with"
                           if recorded else ""))


def _groundtruth_topic(args) -> str | None:
    """``--groundtruth-topic`` of a subcommand that reads sequences: InputError without a
    ``--groundtruth`` file for it to name a topic of."""
    topic = getattr(args, "groundtruth_topic", None)
    if topic is not None and not getattr(args, "groundtruth", None):
        raise InputError("--groundtruth-topic names the pose topic of a --groundtruth bag: give the bag with "
                         "--groundtruth", path="command line", value=topic)
    return topic


def _paired_groundtruth(groundtruth: list | None, sources: list, flag: str) -> list:
    """One ground-truth file (or None) per source: ``groundtruth`` must have one per source."""
    if not groundtruth:
        return [None] * len(sources)
    if len(groundtruth) != len(sources):
        raise InputError(f"--groundtruth needs one file per {flag} path ({len(sources)}), got {len(groundtruth)}",
                         path="command line", value=" ".join(groundtruth))
    return list(groundtruth)


def _read_sequences(args) -> list:
    """The sequences of ``args.data``, read with the reader options (a bar on the main process),
    each paired with its ``--groundtruth`` file where the subcommand has that option."""
    from eventpose.io import read_sequence

    truths = _paired_groundtruth(getattr(args, "groundtruth", None), args.data, "--data")
    topic = _groundtruth_topic(args)
    return [read_sequence(path, sensor_size=tuple(args.sensor_size) if args.sensor_size else None, sort=args.sort,
                          use_cache=not args.no_cache, progress=sys.stderr.isatty() and _is_main_process(),
                          groundtruth=gt, groundtruth_topic=topic)
            for path, gt in zip(args.data, truths)]


def _read_sequence(args):
    """``args.seq`` read with the reader options, its ground truth optional (inspect and images
    take a camera's recording or an events.txt alone)."""
    from eventpose.io import read_event_source

    return read_event_source(
        args.seq,
        sensor_size=tuple(args.sensor_size) if args.sensor_size else None,
        sort=args.sort,
        use_cache=not args.no_cache,
        progress=sys.stderr.isatty(),
        groundtruth=args.groundtruth,
        groundtruth_topic=_groundtruth_topic(args),
    )


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="eventpose",
        description="6-DoF pose relocalization for event cameras (SP-LSTM and baselines).",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log more")
    parser.add_argument("--version", action="version", version=f"eventpose {eventpose.__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add, _ in COMMANDS.values():
        add(sub)
    for p in sub.choices.values():  # -v after the subcommand too (SUPPRESS: absent, the top level's stands)
        with contextlib.suppress(argparse.ArgumentError, ValueError):
            p.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS, help="log more")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as done:  # --help and --version (0) end here; a bad argument is exit status 2, returned
        if not done.code:
            raise
        return int(done.code) if isinstance(done.code, int) else 2
    main_process = _is_main_process()
    logging.basicConfig(level=(logging.INFO if args.verbose else logging.WARNING) if main_process else logging.ERROR,
                        format="%(levelname)s: %(message)s")
    if args.command is None:
        parser.print_help()
        return 2
    _, run = COMMANDS[args.command]
    _ignore_file_size_signal()
    stdout, sys.stdout = sys.stdout, _NamedStream(sys.stdout, "<stdout>")
    try:
        status = int(run(args) or 0)
        sys.stdout.flush()  # what is left of the output is written here, where a failure is reported
        return status
    except InputError as err:
        from eventpose.training.distributed import RankZeroError

        if isinstance(err, RankZeroError):
            # rank 0's error, seen by another of torchrun's processes: rank 0 says it. Exit 0, so
            # that torchrun does not stop rank 0 before it has (its exit status is torchrun's)
            return 0
        print(f"eventpose: error: {err}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # the reader of our output went away (| head): stop quietly
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as err:  # a missing file, a folder where a file should be, permissions, a symlink loop, ...
        name = err.filename if getattr(err, "filename", None) else None
        if name == "<stdout>":  # drop what it could not take: the interpreter's flush at exit says nothing more
            with contextlib.suppress(OSError):
                os.dup2(os.open(os.devnull, os.O_WRONLY), stdout.fileno())
        if err.errno in FULL_ERRNOS and name:  # a full disk, ulimit -f (SIGXFSZ ignored), a quota
            what = str(err if isinstance(err, NoSpaceError) else NoSpaceError(err.errno, name))
        elif err.errno == errno.ELOOP:  # where no path check (atomic.refuse_link_loop) came first
            what = f"{f'{name}: ' if name else ''}a symbolic link loop"
        else:
            what = f"{f'{name}: ' if name else ''}{err.strerror or err}"
        print(printable(f"eventpose: error: {what}"), file=sys.stderr)
        return 2
    except KeyboardInterrupt as err:
        if getattr(err, "signal_number", None):  # training.train.StoppedBySignal: SIGTERM, said as such
            print(printable(f"eventpose: {err}"), file=sys.stderr)
            return 128 + int(err.signal_number)
        print("eventpose: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # not bad input: a bug of eventpose's (or of a library beneath it)
        if args.verbose:
            raise
        print(printable(f"eventpose: internal error (a bug, not bad input): {type(err).__name__}: {one_line(err)} "
                        "(-v shows the traceback)"), file=sys.stderr)
        return 1
    finally:
        if isinstance(sys.stdout, _NamedStream):
            sys.stdout = stdout


class _NamedStream:
    """``stream`` (stdout, or its binary buffer) whose write and flush errors name it: an OSError
    of a full disk, /dev/full or ``ulimit -f`` carries no file name of its own."""

    def __init__(self, stream, name: str) -> None:
        self._stream, self._name = stream, name

    def write(self, data):
        try:
            return self._stream.write(data)
        except OSError as err:
            raise _named(err, self._name) from None

    def flush(self) -> None:
        try:
            self._stream.flush()
        except OSError as err:
            raise _named(err, self._name) from None

    @property
    def buffer(self):
        return _NamedStream(self._stream.buffer, self._name)

    def __getattr__(self, name: str):
        return getattr(self._stream, name)


def _named(err: OSError, name: str) -> OSError:
    """``err`` with ``name`` as its file name (the same subclass: BrokenPipeError stays one)."""
    return err if err.filename else type(err)(err.errno, err.strerror, name)


def _ignore_file_size_signal() -> None:
    """Ignore SIGXFSZ, so that a write past ``ulimit -f`` fails with EFBIG (one line naming the
    file, the old one intact) instead of killing the process (exit 153, 135 under a shell)."""
    sigxfsz = getattr(signal, "SIGXFSZ", None)
    if sigxfsz is not None:
        with contextlib.suppress(ValueError, OSError):  # ValueError: not the main thread
            signal.signal(sigxfsz, signal.SIG_IGN)


def _is_main_process() -> bool:
    """False in the processes torchrun starts beside rank 0: they train, and rank 0 speaks."""
    return os.environ.get("RANK", "0") == "0"


if __name__ == "__main__":
    raise SystemExit(main())
