"""The levers tried on the dev suite, each figure in one place: a pure function of the committed records.

A lever is a config override tried on every run of a reduced plan on the dev suite
(``python -m benchmarks --only accuracy --accuracy-suite dev --accuracy-lever KEY=VALUE ...
--accuracy-results benchmarks/results``): its runs score the dev suite's validation parts, never
a test part, and their records go to ``benchmarks/results/dev``. This module reads every such
record of the simulator version in use and writes one table a split: a row per (model, recipe
version), the recipe as it stands today marked, each sequence's median validation errors (median
over seeds), the share of the mean-pose-to-oracle gap closed on the average over sequences (the
floors of each run's own windows), the errors on the validation part simulated with the other
sensors (the sensor shift), whether the runs had plateaued, and each lever's paired difference to
today's recipe with its 95 % interval (:func:`benchmarks.evidence.paired_difference`): a lever is
"better" only where the interval excludes 0.

Under each split's table, the ensembles of today's recipes (:func:`ensemble_lines`): where two or
more models' runs of today's recipe recorded their predicted poses, every combination of them,
seed by seed, the mean of their poses (:func:`eventpose.geometry.mean_poses`) scored on the same
validation windows, against each member and against the split's shipped model: the issue's
question whether models that err differently make a better pose together, at the cost of running
each.

    python -m benchmarks --only levers
"""

from __future__ import annotations

from itertools import combinations
from pathlib import Path

import numpy as np

#: the section's title in BENCHMARKS.md
TITLE = "Levers on the dev suite's validation parts"


def _floors_for(record: dict, floors: list[dict]) -> dict | None:
    """The earliest floors record fitted on windows holding the run's, scored on the same windows."""
    from benchmarks.evidence import from_ranges, same_sequence

    train = set(from_ranges(record["train"]))
    fitting = [f for f in floors if f["test"] == record["test"] and same_sequence(f["data"], record["data"])
               and train <= set(from_ranges(f["train"]))]
    return min(fitting, key=lambda f: (f["scored_at"], f["key"])) if fitting else None


def _today(split: str, model: str) -> str | None:
    """The recipe version (hash) the full plan trains ``model`` on ``split`` with today, or None."""
    from benchmarks.bench_accuracy import FULL, recipe_hash, run_config

    budget = FULL.budgets.get(model)
    if budget is None:
        return None
    return recipe_hash(run_config(FULL, model, budget, 0, split))


def collect(root: str | Path | None = None, suite: str = "dev") -> list[dict]:
    """The lever groups of ``suite``'s records under ``root`` (default: the committed
    benchmarks/results) of this simulator version: one dict per (split, model, recipe version),
    ordered by split, model, the recipes before the levers, and first scoring, with its runs and
    each run's floors."""
    from benchmarks.evidence import RESULTS_DIR, read_records, suite_version_of
    from eventpose.simulate.sequence import GENERATOR_VERSION

    folder = Path(root if root is not None else RESULTS_DIR) / suite
    runs = [r for r in read_records(folder / "runs") if suite_version_of(r) == GENERATOR_VERSION]
    floors_of: dict[tuple[str, str], list[dict]] = {}
    groups: dict[tuple[str, str, str], dict] = {}
    for r in sorted(runs, key=lambda r: (r["scored_at"], r["key"])):
        key = (r["split"], r["sequence"])
        if key not in floors_of:
            floors_of[key] = [f for f in read_records(folder / "floors" / r["split"] / r["sequence"])
                              if suite_version_of(f) == GENERATOR_VERSION]
        floors = _floors_for(r, floors_of[key])
        if floors is None:
            continue
        group = groups.setdefault((r["split"], r["model"], r["recipe_hash"]), {
            "split": r["split"], "model": r["model"], "recipe_hash": r["recipe_hash"], "recipe": r["recipe"],
            "levers": list(r.get("levers", [])), "commit": r["commit"], "first": r["scored_at"], "epochs": r["epochs"],
            "runs": [], "predicting": []})
        # one record per (sequence, seed): the earliest; and the earliest that holds its predicted poses
        if not any((o["sequence"], o["seed"]) == (r["sequence"], r["seed"]) for o, _ in group["runs"]):
            group["runs"].append((r, floors))
        if "predicted" in r and not any((o["sequence"], o["seed"]) == (r["sequence"], r["seed"])
                                        for o in group["predicting"]):
            group["predicting"].append(r)
    # within a model: the recipes as they stood first, then the levers, each in the order tried
    out = sorted(groups.values(), key=lambda g: (g["split"] != "random", g["model"], bool(g["levers"]), g["first"],
                                                 g["levers"]))
    for g in out:
        g["today"] = _today(g["split"], g["model"]) == g["recipe_hash"]
    return out


def _per_sequence(group: dict) -> dict[str, dict]:
    """sequence -> the medians over seeds of the run figures and the floors' figures."""
    from benchmarks.evidence import per_window_errors

    out = {}
    for seq in dict.fromkeys(r["sequence"] for r, _ in group["runs"]):
        pairs = [(r, f) for r, f in group["runs"] if r["sequence"] == seq]
        runs = [r for r, _ in pairs]
        floors = pairs[0][1]
        shifts, errors = {}, {"suite": per_window_errors(runs)}
        for shift in sorted({s for r in runs for s in r.get("sensor_shifts", {})}):
            figures = [r["sensor_shifts"][shift] for r in runs if shift in r.get("sensor_shifts", {})]
            shifts[shift] = (float(np.median([f["median_position_m"] for f in figures])),
                             float(np.median([f["median_orientation_deg"] for f in figures])))
            if len(figures) == len(runs):
                errors[shift] = per_window_errors(figures)
        out[seq] = {"position": float(np.median([r["median_position_m"] for r in runs])),
                    "orientation": float(np.median([r["median_orientation_deg"] for r in runs])),
                    "seeds": len(runs), "floors": floors, "shifts": shifts,
                    "late": [r.get("late_gain") for r in runs], "train_s": [r["train_s"] for r in runs],
                    "shared": [r["shared_events"] for r in runs if "shared_events" in r],
                    "errors": errors, "windows": runs[0]["test"]}
    return out


def _gap(group_seqs: dict, sequences: list[str]) -> tuple[float | None, float | None]:
    """The share of the mean-pose-to-oracle gap closed on the average over ``sequences``."""
    from benchmarks.bench_accuracy import gap_closed
    from eventpose.evaluation.floors import ORACLE_FLOOR

    shares = []
    for k, key in (("position", "median_position_m"), ("orientation", "median_orientation_deg")):
        value = np.mean([group_seqs[s][k] for s in sequences])
        mean = np.mean([group_seqs[s]["floors"]["mean pose"][key] for s in sequences])
        oracle = np.mean([group_seqs[s]["floors"][ORACLE_FLOOR][key] for s in sequences])
        shares.append(gap_closed(float(mean), float(oracle), float(value)))
    return shares[0], shares[1]


def _label(group: dict) -> str:
    text = "; ".join(f"`{lever}`" for lever in group["levers"]) or (
        f"configs/{group['recipe']}.toml as of {group['commit'][:7]}, {group['epochs']} epochs")
    return text + (" **(today's recipe)**" if group["today"] else "")


def _share(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f}"


#: the levers that change which windows a run is scored on (its validation part), not how it
#: trains: a lever group with one is compared with the group of that lever alone
PROTOCOL_LEVERS = ("data.validation=",)


def _base(group: dict, groups: list[dict]) -> dict | None:
    """The group ``group`` is compared with: today's recipe of its model, or where its levers
    change the validation part (:data:`PROTOCOL_LEVERS`) the group of those levers alone (today's
    recipe scored on that part); None where there is none."""
    protocol = [lever for lever in group["levers"] if lever.startswith(PROTOCOL_LEVERS)]
    if not protocol:
        return next((b for b in groups if b["model"] == group["model"] and b["today"]), None)
    return next((b for b in groups if b["model"] == group["model"] and b["levers"] == protocol), None)


def _comparison_lines(groups: list[dict], per_group: dict, seqs: list[str], sensors: list[str],
                      paired_difference, verdict) -> list[str]:
    """Each lever against today's recipe of its model (:func:`_base`), on every sensor its runs
    were scored on: the difference of the average median errors over the sequences both ran on
    the same validation windows, with its interval."""
    lines = []
    for g in groups:
        base = _base(g, groups)
        if base is None or base is g:
            continue
        mine, theirs = per_group[id(g)], per_group[id(base)]
        shared = [q for q in seqs if q in mine and q in theirs and mine[q]["windows"] == theirs[q]["windows"]]
        for sensor in sensors:
            both = [q for q in shared if sensor in mine[q]["errors"] and sensor in theirs[q]["errors"]]
            if not both:
                continue
            cells = [g["model"], _label(g), "the suite's" if sensor == "suite" else sensor,
                     f"{len(both)} of {len(seqs)}"]
            for k, fmt in ((0, "{:+.4f}"), (1, "{:+.2f}")):
                d = paired_difference([mine[q]["errors"][sensor][k] for q in both],
                                      [theirs[q]["errors"][sensor][k] for q in both])
                cells.append(f"{fmt.format(d['difference'])} [{fmt.format(d['low'])}, {fmt.format(d['high'])}] {verdict(d)}")
            lines.append("| " + " | ".join(cells) + " |")
    if not lines:
        return []
    return ["Against today's recipe (lever - today's; the average over the sequences of the median validation errors, "
            "95 % interval; a lever on `data.validation` with others: against today's recipe on that validation part, "
            "the row of that lever alone):", "", "| model | lever | sensor | sequences | position Δ m | orientation Δ ° |",
            "|---|---|---|---|---|---|", *lines]


#: the model each split's shipped recipe trains by default (the ensembles are compared with it)
SHIPPED_MODEL = "splstm-compact"


def ensemble_errors(members: list[list[dict]]) -> np.ndarray | None:
    """(2, seeds, windows) per-window errors of the mean pose of ``members`` (one list of run
    records a model, on one sequence), seed by seed over the seeds every member ran, or None where
    a record lacks its predictions or the members were scored on other windows."""
    from eventpose.evaluation.metrics import pose_errors
    from eventpose.geometry import mean_poses

    seeds = sorted(set.intersection(*({r["seed"] for r in runs} for runs in members)))
    if not seeds:
        return None
    position, orientation = [], []
    for seed in seeds:
        records = [next(r for r in runs if r["seed"] == seed) for runs in members]
        if any("predicted" not in r or "labels" not in r for r in records):
            return None
        labels = np.asarray(records[0]["labels"], dtype=np.float64)
        if any(r["test"] != records[0]["test"] or not np.allclose(r["labels"], labels, atol=1e-5) for r in records):
            return None
        mean = mean_poses(np.stack([np.asarray(r["predicted"], dtype=np.float64) for r in records]))
        p, o = pose_errors(mean, labels)
        position.append(p)
        orientation.append(o)
    return np.asarray([position, orientation])


def ensemble_lines(mine: list[dict], seqs: list[str], paired_difference, verdict) -> list[str]:
    """The ensembles of today's recipes of one split's groups (module docstring): a table line per
    combination of two or more models, or [] where fewer than two models recorded predictions.
    Each model's runs are its earliest records that hold their predictions (``predicting``), the
    members' own errors in the comparisons included, so both sides are the same trainings."""
    from benchmarks.bench_accuracy import format_pair
    from benchmarks.evidence import per_window_errors

    today = {g["model"]: g for g in mine if g["today"] and g.get("predicting")}
    models = sorted(today)
    if len(models) < 2:
        return []

    def runs_of(model: str, seq: str) -> list[dict]:
        return sorted((r for r in today[model]["predicting"] if r["sequence"] == seq), key=lambda r: r["seed"])

    lines = []
    for size in range(2, len(models) + 1):
        for combo in combinations(models, size):
            both = [q for q in seqs if all(runs_of(m, q) for m in combo)]
            errors = {q: ensemble_errors([runs_of(m, q) for m in combo]) for q in both}
            if not both or any(e is None for e in errors.values()):
                continue
            cells = [" + ".join(combo)]
            cells += [format_pair(float(np.median(np.median(errors[q][0], axis=1))),
                                  float(np.median(np.median(errors[q][1], axis=1))))
                      + f" ({errors[q].shape[1]} seeds)" if q in errors else "-" for q in seqs]
            against = dict.fromkeys(m for m in (SHIPPED_MODEL, *combo) if m in today)
            for k, fmt in ((0, "{:+.4f}"), (1, "{:+.2f}")):
                parts = []
                for m in against:
                    if not all(runs_of(m, q) for q in both):
                        continue
                    theirs = [per_window_errors(runs_of(m, q))[k] for q in both]
                    d = paired_difference([errors[q][k] for q in both], theirs)
                    parts.append(f"{m}: {fmt.format(d['difference'])} [{fmt.format(d['low'])}, {fmt.format(d['high'])}] "
                                 f"{verdict(d)}")
                cells.append("; ".join(parts))
            lines.append("| " + " | ".join(cells) + " |")
    if not lines:
        return []
    return ["Ensembles of today's recipes (the mean of the members' poses, seed by seed, on the same validation "
            "windows; median errors per sequence, median over seeds; then ensemble - model of the average median "
            "errors over the sequences, 95 % interval, against the shipped model and each member; the floors of "
            "these windows are the table's floor rows above):", "",
            "| ensemble | " + " | ".join(seqs) + " | position Δ m | orientation Δ ° |",
            "|" + "---|" * (len(seqs) + 3), *lines]


#: the distances (m) down the optical axis at which :func:`axis_point_lines` places a point
AXIS_DEPTHS = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0)


def axis_point_errors(record: dict, depths=AXIS_DEPTHS) -> np.ndarray | None:
    """(len(depths),) the median distance (m) between the predicted and the true position of the
    point ``d`` metres down the camera's optical axis (its z axis, the camera looking along +z),
    for each ``d`` of ``depths``, over the record's scored windows; None without its predictions.
    At 0 it is the camera's position error; where it falls with ``d`` the model places the part of
    the scene it looks at better than the camera, and the camera's error is, in part, a rotation
    traded for a translation that shows that part of the scene alike.

    >>> r = {"predicted": [[0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]], "labels": [[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]]}
    >>> axis_point_errors(r, (0.0, 1.0)).round(3).tolist()
    [0.1, 0.1]
    """
    from eventpose.geometry import quaternion_to_matrix

    if "predicted" not in record or "labels" not in record:
        return None
    predicted, labels = (np.asarray(record[k], dtype=np.float64) for k in ("predicted", "labels"))
    axes = [quaternion_to_matrix(p[:, 3:])[:, :, 2] for p in (predicted, labels)]
    return np.asarray([np.median(np.linalg.norm(predicted[:, :3] + d * axes[0] - labels[:, :3] - d * axes[1], axis=1))
                       for d in depths])


def axis_point_lines(mine: list[dict], seqs: list[str]) -> list[str]:
    """Per model of today's recipes that recorded its predictions and sequence: the median error of
    the point each distance of :data:`AXIS_DEPTHS` down the optical axis (:func:`axis_point_errors`,
    median over seeds); [] where no run recorded its predictions."""
    rows = []
    for g in mine:
        if not (g["today"] and g.get("predicting")):
            continue
        for q in seqs:
            errors = [e for e in (axis_point_errors(r) for r in g["predicting"] if r["sequence"] == q) if e is not None]
            if errors:
                median = np.median(np.asarray(errors), axis=0)
                rows.append(f"| {g['model']} | {q} | " + " | ".join(f"{v:.3f}" for v in median)
                            + f" | {AXIS_DEPTHS[int(np.argmin(median))]:g} m |")
    if not rows:
        return []
    return ["Where the position error lies (today's recipes): the median distance (m) between the predicted and the "
            "true point that many metres down the camera's optical axis, median over seeds; at 0 m it is the camera's "
            "position error. Where it falls away from the camera, the model places the scene it looks at better than "
            "itself: part of its position error is a rotation traded for a translation that shows that scene alike "
            "(the narrow field of view's rotation-translation ambiguity), not a pose it cannot tell at all.", "",
            "| model | sequence | " + " | ".join(f"{d:g} m" for d in AXIS_DEPTHS) + " | lowest at |",
            "|" + "---|" * (len(AXIS_DEPTHS) + 3), *rows]


def levers_section(root: str | Path | None = None, suite: str = "dev") -> str:
    """The markdown of the levers section (module docstring)."""
    from benchmarks.bench_accuracy import PLATEAU_GAIN, format_pair
    from benchmarks.evidence import BOOTSTRAP_REPLICATES, paired_difference, verdict
    from eventpose.evaluation.floors import FLOOR_LABELS, ORACLE_FLOOR
    from eventpose.training.train import SHARED_EVENTS_LIMIT

    groups = collect(root, suite)
    where = f"the committed records of benchmarks/results/{suite}" if root is None else f"the records of {Path(root) / suite}"
    parts = [f"Every lever tried on the {suite} suite's validation parts (never a test part), from {where} (simulator "
             "of this version). Regenerate with `python -m benchmarks --only "
             "levers`; a lever is tried with `python -m benchmarks --only accuracy --accuracy-suite dev --accuracy-lever "
             "KEY=VALUE ... --accuracy-results benchmarks/results`. Figures: median validation errors per sequence "
             "(position m, orientation deg; the median over seeds); the share of the mean-pose-to-oracle gap "
             "closed on the average over the sequences (each run against the floors of its own training windows); the "
             "share of the validation windows' events that lie in a training window, on average, in the run where "
             "it is largest (events shared); on "
             "the novel split the average median errors on the same validation poses simulated with the other sensors; "
             f"runs that had plateaued (best validation score improved by less than {PLATEAU_GAIN:.0%} in the last "
             "quarter of the epochs); and against today's recipe of the same model, on the sequences both ran, the "
             f"difference of the average median errors with its 95 % interval (paired block bootstrap, "
             f"{BOOTSTRAP_REPLICATES} replicates, seeds resampled): \"lower\" / \"higher\" only where it excludes 0."]
    if not groups:
        return parts[0] + "\n\nNo lever has been tried on this suite yet."
    for split in ("random", "novel"):
        mine = [g for g in groups if g["split"] == split]
        if not mine:
            continue
        seqs = list(dict.fromkeys(r["sequence"] for g in mine for r, _ in g["runs"]))
        shifts = sorted({s for g in mine for r, _ in g["runs"] for s in r.get("sensor_shifts", {})})
        header = (["model", "lever (recipe version)"] + seqs + ["gap closed (pos / ori)", "events shared"]
                  + [f"on the {s} sensor" for s in shifts] + ["plateaued", "train s"])
        lines = [f"**{split} split**", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        per_group = {id(g): _per_sequence(g) for g in mine}
        flagged = False
        for g in mine:
            s = per_group[id(g)]
            cells = [g["model"], f"{_label(g)} ({g['recipe_hash'][:8]})"]
            cells += [(format_pair(s[q]["position"], s[q]["orientation"]) + (f" ({s[q]['seeds']} seeds)" if s[q]["seeds"] > 1 else ""))
                      if q in s else "-" for q in seqs]
            have = [q for q in seqs if q in s]
            gp, go = _gap(s, have) if len(have) == len(seqs) else (None, None)
            cells.append(f"{_share(gp)} / {_share(go)}" if len(have) == len(seqs) else f"({len(have)} of {len(seqs)} sequences)")
            shared = [v for q in have for v in s[q]["shared"]]
            leaky = bool(shared) and max(shared) > SHARED_EVENTS_LIMIT
            flagged = flagged or leaky
            most = 100 * max(shared) if shared else 0.0
            cells.append((f"{most:.{1 if 0 < most < 10 else 0}f} %" + (" (†)" if leaky else "")) if shared else "-")
            for shift in shifts:
                vals = [s[q]["shifts"][shift] for q in have if shift in s[q]["shifts"]]
                cells.append(format_pair(float(np.mean([v[0] for v in vals])), float(np.mean([v[1] for v in vals])))
                             if len(vals) == len(have) and vals else "-")
            late = [v for q in have for v in s[q]["late"] if v is not None]
            cells.append(f"{sum(v < PLATEAU_GAIN for v in late)} of {len(late)}" if late else "-")
            cells.append(f"{np.median([t for q in have for t in s[q]['train_s']]):.0f}")
            lines.append("| " + " | ".join(cells) + " |")
        # the floors of today's recipe's windows (or of the first row's), for reading the rows
        ref = next((g for g in mine if g["today"]), mine[0])
        s = per_group[id(ref)]
        for method in ("mean pose", "nearest image", ORACLE_FLOOR):
            cells = ["floor", FLOOR_LABELS.get(method, method)]
            cells += [format_pair(s[q]["floors"][method]["median_position_m"], s[q]["floors"][method]["median_orientation_deg"])
                      if q in s else "-" for q in seqs]
            cells += [""] * (len(header) - len(cells))
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
        lines.append(f"The floors' rows are those of {_label(ref)}'s training windows; every row's gap share uses its own.")
        if flagged:
            lines.append("")
            lines.append(f"(†) in at least one run its validation windows share more than {SHARED_EVENTS_LIMIT:.0%} of "
                         "their events (on average over the windows) with the windows it trained on: its figures partly measure "
                         "the recall of training inputs, not relocalization, and the sealed test suite refuses it "
                         "(`refuse_shared_events`). Long count windows do this on the random split, whose validation "
                         "and test windows lie between training windows in time.")
        compared = _comparison_lines(mine, per_group, seqs, ["suite", *shifts], paired_difference, verdict)
        ensembles = ensemble_lines(mine, seqs, paired_difference, verdict)
        axis = axis_point_lines(mine, seqs) if split == "novel" else []
        parts.append("\n".join(lines + ([""] + compared if compared else []) + ([""] + ensembles if ensembles else [])
                               + ([""] + axis if axis else [])))
    return "\n\n".join(parts)
