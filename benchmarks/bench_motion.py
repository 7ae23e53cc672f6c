"""Benchmark: does the simulated suite move like the real recordings?

For each sequence of :func:`eventpose.simulate.simulate_suite` (its ground truth: the trajectory
alone, no rendering, so this takes seconds) the motion statistics of :mod:`eventpose.evaluation.motion`,
held against those of the real Event Camera Dataset recording its archetype follows:
``shapes_rotation`` for the rotation archetypes, the 6-DoF ``poster`` recording for the 6-DoF
ones, and the poster's translation (with only a few degrees of rotation) for the translation
ones. The real figures were measured once with the same definitions on the real recordings
(they are not on this machine); the target is each within +-30 %.

    python -m benchmarks --only motion
"""

from __future__ import annotations

from benchmarks.common import Row

#: the real recordings' statistics (measured as eventpose.evaluation.motion does, 60 s each; speeds over 50 ms)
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


def suite_statistics(duration_s: float = 60.0, seed: int = 0, names: tuple[str, ...] | None = None) -> dict:
    """{name: motion statistics} of the suite's ground truth (``simulate_suite(.., duration_s,
    seed)``), from the trajectories alone."""
    from eventpose.evaluation.motion import motion_statistics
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
        trajectory = make_trajectory(motion, duration_s, simulation_streams(suite_seed(seed, name), seed)["trajectory"])
        out[name] = motion_statistics(trajectory.poses(ground_truth_times(duration_s, 200.0)))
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
         "swings_per_s_rotation": "1/s", "swings_per_s_position": "1/s"}


def motion_rows(stats: dict) -> list[Row]:
    """A row per (sequence, figure its archetype is held to): suite value against the real one."""
    from eventpose.simulate.sequence import SUITE

    rows = []
    for name, s in stats.items():
        recording, keys = REFERENCE[SUITE[name][1]]
        for key in keys:
            for label, value, real in zip(_labels(key), _values(s, key), _values(REAL[recording], key)):
                if real is None or value is None:
                    continue
                within = abs(value / real - 1.0) <= TOLERANCE
                rows.append(Row(f"suite {name}: {key.replace('_', ' ')}{' ' + label if label else ''}", value,
                                UNITS[key], real, f"real {recording}",
                                note=("within" if within else "OUTSIDE") + f" +-{TOLERANCE:.0%} of the real figure"))
    return rows


def _fmt(values, digits: int) -> str:
    return "/".join("-" if v is None else f"{v:.{digits}f}" for v in values)


def motion_table(stats: dict) -> str:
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

    for recording, s in REAL.items():
        lines.append(line(f"real {recording} (60 s)", s))
    for name, s in stats.items():
        lines.append(line(f"suite {name} ({SUITE[name][1]})", s))
    return "\n".join(lines)


def bench_motion(duration_s: float = 60.0, seed: int = 0, names: tuple[str, ...] | None = None) -> tuple[list[Row], str]:
    """Rows and the side-by-side table."""
    stats = suite_statistics(duration_s, seed, names)
    rows = motion_rows(stats)
    outside = [r.name for r in rows if r.note.startswith("OUTSIDE")]
    summary = (f"{len(rows) - len(outside)} of {len(rows)} figures within +-{TOLERANCE:.0%} of the real recording's"
               + (f"; outside: {', '.join(n.split(': ', 1)[1] + ' (' + n.split(': ')[0][6:] + ')' for n in outside)}"
                  if outside else ""))
    return rows, motion_table(stats) + "\n\n" + summary + ".\n"


__all__ = ["REAL", "REFERENCE", "bench_motion", "motion_rows", "motion_table", "suite_statistics"]
