"""Benchmark: does the simulated suite move like the real recordings?

For each sequence of :func:`eventpose.simulate.simulate_suite` (its ground truth: the trajectory
alone, no rendering, so this takes seconds) the motion statistics of :mod:`eventpose.evaluation.motion`,
held against those of the real Event Camera Dataset recording its archetype follows:
``shapes_rotation`` for the rotation archetypes, the 6-DoF ``poster`` recording for the 6-DoF
ones, and the poster's translation (with only a few degrees of rotation) for the translation
ones; the target is each within +-30 %.

The band check runs on suite seeds the generator was not tuned on (:data:`HELD_OUT_SEEDS`; seed 0,
:data:`TUNED_SEED`, is the one its targets were fitted on, reported beside them) and counts, per
seed, the fitted figures and, apart, the novel split's oracle / mean-pose ratios (never fitted).

    python -m benchmarks --only motion
    python -m benchmarks --only motion --real shapes_rotation/groundtruth.txt [poster_6dof/groundtruth.txt ...]

``--real`` measures real ground-truth files (``t px py pz qx qy qz qw`` a line, the dataset's
``groundtruth.txt``) with the same definitions and prints the figures :data:`REAL` holds
(:func:`real_figures`), each beside the constant of the same recording where there is one.
"""

from __future__ import annotations

from benchmarks.common import Row

#: the real recordings' statistics (measured as eventpose.evaluation.motion does, 60 s each; speeds over 50 ms).
#: Recompute them from a recording's ground truth with
#: ``python -m benchmarks --only motion --real RECORDING/groundtruth.txt`` (:func:`real_figures`). They were
#: measured once, off this machine, and the generator's targets were fitted to them on suite seed 0; the
#: command's figures for the genuine shapes_rotation ground truth, and where they differ, are in BENCHMARKS.md
#: ("The simulated suite's motion"): the fitted figures agree, the novel split's figures do not.
REAL = {
    "shapes_rotation": {
        "position_std_m": (0.035, 0.031, 0.024), "angle_to_mean_deg": (17.8, 40.8, 62.4),
        "angular_speed_deg_s": (196.0, 521.0, 798.0), "linear_speed_m_s": (0.17, 0.50, 0.89),
        "swings_per_s_rotation": 2.2, "swings_per_s_position": None, "revisit_share": 0.68,
        "oracle_to_mean_position": 0.12, "oracle_to_mean_orientation": 0.08,
    },
    "poster_6dof": {
        "position_std_m": (0.175, 0.223, 0.159), "angle_to_mean_deg": (15.1, 59.2, 117.0),
        "angular_speed_deg_s": (72.0, 520.0, 1025.0), "linear_speed_m_s": (0.90, 2.01, 2.66),
        "swings_per_s_rotation": 1.1, "swings_per_s_position": 0.6, "revisit_share": None,
        "oracle_to_mean_position": 0.18, "oracle_to_mean_orientation": 0.12,
    },
}
#: which real figures each motion archetype is held against
REFERENCE = {
    "rotation": ("shapes_rotation", ("position_std_m", "angle_to_mean_deg", "angular_speed_deg_s", "linear_speed_m_s",
                                     "swings_per_s_rotation")),
    "6dof": ("poster_6dof", ("position_std_m", "angle_to_mean_deg", "angular_speed_deg_s", "linear_speed_m_s",
                             "swings_per_s_rotation", "swings_per_s_position")),
    "translation": ("poster_6dof", ("position_std_m", "linear_speed_m_s", "swings_per_s_position")),
}
TOLERANCE = 0.3
SPREAD = ("median", "p95", "max")
#: the suite seed the generator's targets were tuned on, and the seeds the band check is judged on
TUNED_SEED = 0
HELD_OUT_SEEDS = (1, 2)
#: the novel split's figures held against the real ones in the band check, apart from the fitted ones
#: (never fitted): per archetype; the translation archetypes follow the poster's translation, whose few
#: degrees of rotation make poster_6dof's orientation ratio no reference for them
RATIO_KEYS = {
    "rotation": ("oracle_to_mean_position", "oracle_to_mean_orientation"),
    "6dof": ("oracle_to_mean_position", "oracle_to_mean_orientation"),
    "translation": ("oracle_to_mean_position",),
}
#: the figures of :data:`REAL`, in its order
REAL_KEYS = ("position_std_m", "angle_to_mean_deg", "angular_speed_deg_s", "linear_speed_m_s", "swings_per_s_rotation",
             "swings_per_s_position", "revisit_share", "oracle_to_mean_position", "oracle_to_mean_orientation")
TRAIN_FRACTION = 0.7


def suite_statistics(duration_s: float = 60.0, seed: int = 0, names: tuple[str, ...] | None = None) -> dict:
    """{name: motion statistics} of the suite's ground truth (``simulate_suite(.., duration_s,
    seed)``: the default mocap model's poses), from the trajectories alone."""
    from eventpose.evaluation.motion import motion_statistics
    from eventpose.simulate.mocap import MocapModel, apply_mocap
    from eventpose.simulate.sequence import (
        SUITE,
        ground_truth_times,
        simulation_streams,
        suite_seed,
    )
    from eventpose.simulate.trajectory import make_trajectory

    out = {}
    for name in names or tuple(SUITE):
        _, motion = SUITE[name]
        streams = simulation_streams(suite_seed(seed, name), seed)
        trajectory = make_trajectory(motion, duration_s, streams["trajectory"])
        poses = apply_mocap(trajectory.poses(ground_truth_times(duration_s, 200.0)), MocapModel(), streams["mocap"])
        out[name] = motion_statistics(poses)
    return out


def _values(stats: dict, key: str) -> list[float | None]:
    v = stats[key]
    if isinstance(v, dict):
        return [v[k] for k in SPREAD]
    if isinstance(v, (list, tuple)):
        return list(v)
    return [v]


def _labels(key: str) -> list[str]:
    if key == "position_std_m":
        return ["x", "y", "z"]
    if key in ("angle_to_mean_deg", "angular_speed_deg_s", "linear_speed_m_s"):
        return list(SPREAD)
    return [""]


UNITS = {"position_std_m": "m", "angle_to_mean_deg": "deg", "angular_speed_deg_s": "deg/s", "linear_speed_m_s": "m/s",
         "swings_per_s_rotation": "1/s", "swings_per_s_position": "1/s", "revisit_share": "share",
         "oracle_to_mean_position": "ratio", "oracle_to_mean_orientation": "ratio"}


def band_check(stats: dict, seed: int | None = None, real: dict | None = None) -> list[dict]:
    """The band check of one suite seed's ``stats`` ({name: motion statistics}) against ``real``
    (default :data:`REAL`): an entry per (sequence, figure), ``{"seed", "sequence", "figure",
    "value", "real", "recording", "kind", "within"}``; ``kind`` is ``"fitted"`` for the figures the
    generator calibrates or shapes (:data:`REFERENCE`) and ``"novel split"`` for the oracle /
    mean-pose ratios (:data:`RATIO_KEYS`, never fitted). A figure either side lacks is left out."""
    from eventpose.simulate.sequence import SUITE

    real = REAL if real is None else real
    out = []
    for name, s in stats.items():
        archetype = SUITE[name][1]
        recording, keys = REFERENCE[archetype]
        for kind, group in (("fitted", keys), ("novel split", RATIO_KEYS[archetype])):
            for key in group:
                for label, value, target in zip(_labels(key), _values(s, key), _values(real[recording], key)):
                    if target is None or value is None:
                        continue
                    out.append({"seed": seed, "sequence": name, "figure": key.replace("_", " ") + (f" {label}" if label else ""),
                                "key": key, "value": value, "real": target, "recording": recording, "kind": kind,
                                "within": abs(value / target - 1.0) <= TOLERANCE})
    return out


def band_counts(entries: list[dict]) -> dict:
    """{seed: {kind: (within, total)}} of :func:`band_check` entries."""
    counts: dict = {}
    for e in entries:
        within, total = counts.setdefault(e["seed"], {}).get(e["kind"], (0, 0))
        counts[e["seed"]][e["kind"]] = (within + int(e["within"]), total + 1)
    return counts


def motion_rows(stats: dict, seed: int | None = None) -> list[Row]:
    """A row per :func:`band_check` entry: suite value against the real one."""
    rows = []
    for e in band_check(stats, seed):
        where = "suite" if seed is None else f"seed {seed} suite"
        mark = "" if e["kind"] == "fitted" else " [novel split, not fitted]"
        rows.append(Row(f"{where} {e['sequence']}: {e['figure']}{mark}", e["value"], UNITS[e["key"]], e["real"],
                        f"real {e['recording']}",
                        note=("within" if e["within"] else "OUTSIDE") + f" +-{TOLERANCE:.0%} of the real figure"))
    return rows


# ------------------------------------------------------------------------------ real recordings
def recording_name(path) -> str:
    """The recording a ground-truth file is of: its folder's name for a ``groundtruth.txt``, else its stem."""
    from pathlib import Path

    path = Path(path)
    return path.resolve().parent.name if path.name == "groundtruth.txt" else path.stem


def novel_split_ratios(poses, train_fraction: float = TRAIN_FRACTION) -> dict:
    """The novel split's ``oracle_to_mean_position`` / ``oracle_to_mean_orientation`` of ``poses``
    (a PoseArray in time order; the first ``train_fraction`` train) from the poses alone: the median
    error of the oracle nearest training pose over that of the mean training pose."""
    import numpy as np

    from eventpose.evaluation.baselines import oracle_nearest_poses, predict_mean_pose
    from eventpose.evaluation.metrics import pose_errors, ratio

    num_train = int(round(train_fraction * len(poses)))
    if num_train == 0 or num_train == len(poses):
        return {"oracle_to_mean_position": None, "oracle_to_mean_orientation": None}
    everything = poses.as_array()
    train, test = everything[:num_train], everything[num_train:]
    oracle_pos, oracle_ori = pose_errors(oracle_nearest_poses(train, test)[0], test)
    mean_pos, mean_ori = pose_errors(predict_mean_pose(train, len(test)), test)
    return {"oracle_to_mean_position": ratio(np.median(oracle_pos), np.median(mean_pos)),
            "oracle_to_mean_orientation": ratio(np.median(oracle_ori), np.median(mean_ori))}


def real_figures(path) -> dict:
    """The figures :data:`REAL` holds (:data:`REAL_KEYS`; tuples for spreads and position stds),
    measured on a ground-truth file (read by :func:`eventpose.io.ecd.read_groundtruth`), plus the
    speed ratios, the duration and the pose count."""
    from eventpose.evaluation.motion import motion_statistics
    from eventpose.io.ecd import read_groundtruth

    poses = read_groundtruth(path)
    stats = {**motion_statistics(poses, train_fraction=TRAIN_FRACTION), **novel_split_ratios(poses)}
    figures = {k: tuple(_values(stats, k)) if k in ("position_std_m", "angle_to_mean_deg", "angular_speed_deg_s",
                                                     "linear_speed_m_s") else stats[k] for k in REAL_KEYS}
    return {**figures, "speed_ratio_rotation": stats["speed_ratio_rotation"],
            "speed_ratio_position": stats["speed_ratio_position"],
            "duration_s": float(poses.t[-1] - poses.t[0]), "num_poses": len(poses)}


def format_real(name: str, figures: dict) -> str:
    """``figures`` as the entry of :data:`REAL` it would be (rounded as REAL is)."""
    digits = {"position_std_m": 3, "angle_to_mean_deg": 1, "angular_speed_deg_s": 0, "linear_speed_m_s": 2}

    def num(v, d: int) -> str:
        return "None" if v is None else f"{v:.{d}f}" if d else f"{v:.0f}.0"

    parts = []
    for key in REAL_KEYS:
        v = figures[key]
        text = ("(" + ", ".join(num(x, digits[key]) for x in v) + ")") if isinstance(v, tuple) else num(v, 2)
        parts.append(f'"{key}": {text}')
    return f'"{name}": {{' + ", ".join(parts) + "},"


def real_rows(measured: dict) -> list[Row]:
    """A row per figure of each measured file ({name: :func:`real_figures`}), beside the
    :data:`REAL` constant of the same recording where there is one."""
    rows = []
    for name, figures in measured.items():
        constant = REAL.get(name)
        for key in REAL_KEYS:
            for label, value, held in zip(_labels(key), _values(figures, key),
                                          _values(constant, key) if constant else [None] * 3):
                if value is None:
                    continue
                if held is None:
                    note = "no REAL constant for this recording" if constant is None else "REAL holds none"
                else:
                    off = abs(value / held - 1.0) if held else float("inf")
                    note = ("agrees with REAL (within 5 %)" if off <= 0.05 else f"DIFFERS from REAL by {off:.0%}")
                rows.append(Row(f"real file {name}: {key.replace('_', ' ')}{' ' + label if label else ''}", value,
                                UNITS[key], held, f"REAL[{name!r}]" if constant else "", note=note))
    return rows


def _fmt(values, digits: int) -> str:
    return "/".join("-" if v is None else f"{v:.{digits}f}" for v in values)


def motion_table(stats: dict, seed: int | None = None, *, real: bool = True) -> str:
    """The markdown table of the suite's statistics beside the real recordings' (the issue's columns)."""
    from eventpose.simulate.sequence import SUITE

    head = ("| recording | position std x/y/z (m) | angle to mean rotation med/p95/max (deg) | angular speed "
            "med/p95/max (deg/s) | linear speed med/p95/max (m/s) | swings/s rotation, position | speed last 30 % / "
            "first 70 % (rot, pos) | novel split: revisited, oracle / mean pose (pos, ori) |")
    lines = [head, "|" + "---|" * 8]

    def line(label: str, s: dict) -> str:
        ratio = (f"{_fmt([s.get('speed_ratio_rotation'), s.get('speed_ratio_position')], 2).replace('/', ', ')}"
                 if "speed_ratio_rotation" in s else "about 2")
        revisit = s.get("revisit_share")
        solv = (("-" if revisit is None else f"{100 * revisit:.0f} %") + ", "
                + _fmt([s["oracle_to_mean_position"], s["oracle_to_mean_orientation"]], 2).replace("/", " / "))
        return (f"| {label} | {_fmt(_values(s, 'position_std_m'), 3)} | {_fmt(_values(s, 'angle_to_mean_deg'), 1)} | "
                f"{_fmt(_values(s, 'angular_speed_deg_s'), 0)} | {_fmt(_values(s, 'linear_speed_m_s'), 2)} | "
                f"{_fmt([s['swings_per_s_rotation'], s['swings_per_s_position']], 2).replace('/', ', ')} | {ratio} | "
                f"{solv} |")

    if real:
        for recording, s in REAL.items():
            lines.append(line(f"real {recording} (60 s)", s))
    for name, s in stats.items():
        lines.append(line(f"suite {name} ({SUITE[name][1]})" + ("" if seed is None else f", seed {seed}"), s))
    return "\n".join(lines)


def _outside(entries: list[dict]) -> str:
    names = [f"{e['figure']} ({e['sequence']})" for e in entries if not e["within"]]
    return f"; outside: {', '.join(names)}" if names else ""


def counts_table(entries: list[dict], seeds: tuple[int, ...]) -> str:
    """Per seed: fitted figures and novel-split ratios within the band."""
    counts = band_counts(entries)
    lines = ["| suite seed | fitted figures within +-30 % | novel split oracle / mean-pose ratios within +-30 % "
             "(not fitted) |", "|---|---|---|"]
    for seed in seeds:
        c = counts.get(seed, {})
        label = f"{seed} (tuned on: the generator's targets were fitted here)" if seed == TUNED_SEED else f"{seed} (held out)"
        cells = [f"{w} of {t}" for w, t in (c.get("fitted", (0, 0)), c.get("novel split", (0, 0)))]
        lines.append(f"| {label} | {cells[0]} | {cells[1]} |")
    return "\n".join(lines)


def bench_motion(duration_s: float = 60.0, seeds: tuple[int, ...] | None = None, names: tuple[str, ...] | None = None,
                 real: tuple | list | None = None, say=lambda s: None) -> tuple[list[Row], str]:
    """Rows and the text of the section: the band check of each suite seed (default
    :data:`TUNED_SEED` and :data:`HELD_OUT_SEEDS`; rows for the held-out ones) and, for each
    ground-truth file of ``real``, its figures beside :data:`REAL`."""
    seeds = tuple(seeds) if seeds is not None else (TUNED_SEED, *HELD_OUT_SEEDS)
    rows: list[Row] = []
    parts = []
    entries = []
    for seed in seeds:
        stats = suite_statistics(duration_s, seed, names)
        seed_entries = band_check(stats, seed)
        entries += seed_entries
        if seed != TUNED_SEED or len(seeds) == 1:
            rows += motion_rows(stats, seed)
        fitted = [e for e in seed_entries if e["kind"] == "fitted"]
        ratios = [e for e in seed_entries if e["kind"] == "novel split"]
        parts.append(f"Seed {seed}{' (the seed the generator was tuned on)' if seed == TUNED_SEED else ' (held out)'}:\n\n"
                     + motion_table(stats, seed, real=not parts) + "\n\n"
                     + f"{sum(e['within'] for e in fitted)} of {len(fitted)} fitted figures within +-{TOLERANCE:.0%} of "
                       f"the real recording's{_outside(fitted)}. Novel split, not fitted: "
                     + f"{sum(e['within'] for e in ratios)} of {len(ratios)} oracle / mean-pose ratios within"
                       f"{_outside(ratios)}.")
    text = counts_table(entries, seeds) + "\n\n" + "\n\n".join(parts) + "\n"
    if real:
        measured = {}
        for path in real:
            name = recording_name(path)
            measured[name] = real_figures(path)
            say(f"motion: {path}: REAL entry {format_real(name, measured[name])}")
        rows += real_rows(measured)
        text += ("\nThe real files, measured by `python -m benchmarks --only motion --real FILE ...` (the figures "
                 "`REAL` holds, as its entry would read; `speed_ratio` late / early and the file's span beside):\n\n"
                 "```\n" + "\n".join(
                     f"{format_real(n, f)}  # speed ratio rot, pos {_fmt([f['speed_ratio_rotation'], f['speed_ratio_position']], 2)}; "
                     f"{f['num_poses']} poses over {f['duration_s']:.1f} s" for n, f in measured.items()) + "\n```\n")
    return rows, text


__all__ = ["HELD_OUT_SEEDS", "REAL", "REAL_KEYS", "REFERENCE", "TUNED_SEED", "band_check", "band_counts",
           "bench_motion", "format_real", "motion_rows", "motion_table", "novel_split_ratios", "real_figures",
           "real_rows", "recording_name", "suite_statistics"]
