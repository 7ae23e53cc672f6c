"""Benchmark: do the simulator's pixels fire like a DAVIS240C's?

For each genuine Event Camera Dataset excerpt (30,000 events each, read with eventpose's own
reader from ``EXCERPTS_DIR/<name>/``; the files stay where they are), the sensor figures of
:mod:`eventpose.evaluation.sensor`, held against those of the built-in simulator's matching scene
and motion at the excerpt's own moment: the simulator's trajectories, like the dataset's
recordings, last :data:`eventpose.simulate.sequence.SUITE_DURATION_S` (60 s) and speed up through
them, so the interval of ``duration_s`` simulated seconds centred on the excerpt's first timestamp
of a 60-s trajectory is simulated alone (the renderer is stateless, the thresholds per pixel; the
pixels start settled), a window of the excerpt's event count slides over it, and the stretch whose
event rate is closest to the excerpt's is measured (most figures move with the rate; the target
is the stretch's rate within +-25 % of the excerpt's). When no stretch comes within it, the
interval is widened once to ``wide_duration_s`` and the better of the two is measured; the rate is
reported either way.

Two excerpts are CALIBRATION excerpts (shapes_rotation, poster_translation: a simulator setting
may be tuned to them) and two are CHECK excerpts (boxes_rotation, dynamic_translation: held
out, never tuned on).

    python -m benchmarks --only sensor [--excerpts DIR]

The excerpts folder is ``--excerpts DIR``, else ``$EVENTPOSE_ECD_EXCERPTS``, else
``../shared/ecd_excerpts`` beside the repository; when it is absent the section is skipped (and
what BENCHMARKS.md holds stays). :func:`compare_to_excerpts` is the comparison as a function, with
the simulator's config and duration as parameters, for tuning the simulator against it.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from benchmarks.common import Row

#: excerpt -> (scene, motion, role) of the simulated stream it is held against
EXCERPTS = {
    "shapes_rotation": ("shapes", "rotation", "calibration"),
    "poster_translation": ("poster", "translation", "calibration"),
    "boxes_rotation": ("boxes", "rotation", "check"),
    "dynamic_translation": ("dynamic", "translation", "check"),
}
#: the environment variable naming the excerpts folder
ENV_VAR = "EVENTPOSE_ECD_EXCERPTS"
#: the excerpts' default folder: ../shared/ecd_excerpts beside the repository
DEFAULT_EXCERPTS_DIR = Path(__file__).resolve().parent.parent.parent / "shared" / "ecd_excerpts"
#: the figures compared, with their units, in the table's order
COMPARED = {"event_rate_m_per_s": "M events/s", "on_share": "share", "interval_p5_ms": "ms",
            "interval_median_ms": "ms", "polarity_run": "events", "isolated_share": "share",
            "hot_pixel_share": "share"}
#: the rate-matched stretch's target: its rate within this share of the excerpt's
RATE_TOLERANCE = 0.25
#: issue 28's targets, figure -> (kind, tolerance): "absolute" |simulated - genuine| <= tolerance,
#: "relative" |simulated / genuine - 1| <= tolerance; the hot-pixel share has none
TARGETS = {"event_rate_m_per_s": ("relative", RATE_TOLERANCE), "on_share": ("absolute", 0.02),
           "interval_p5_ms": ("relative", 0.25), "interval_median_ms": ("relative", 0.25),
           "polarity_run": ("relative", 0.25), "isolated_share": ("relative", 0.40)}
#: the sensor of the excerpts (DAVIS240C) and of the simulated streams, (width, height)
SENSOR_SIZE = (240, 180)
#: simulated seconds around the excerpt's own time (its first timestamp -1 s to +1 s)
DEFAULT_DURATION_S = 2.0
#: the interval's length when the first holds no stretch within the rate target (-3 s to +3 s)
WIDE_DURATION_S = 6.0


def resolve_excerpts_dir(path: str | os.PathLike | None = None) -> Path:
    """The excerpts folder: ``path``, else ``$EVENTPOSE_ECD_EXCERPTS``, else :data:`DEFAULT_EXCERPTS_DIR`."""
    return Path(path if path is not None else os.environ.get(ENV_VAR) or DEFAULT_EXCERPTS_DIR)


def read_excerpt(folder: str | os.PathLike):
    """The events of an excerpt folder (or its events.txt), read by
    :func:`eventpose.io.read_sequence` on a 240 x 180 sensor, ground truth optional, no cache
    written beside the files."""
    from eventpose.io import read_sequence

    return read_sequence(folder, sensor_size=SENSOR_SIZE, require_groundtruth=False, use_cache=False).events


def window_rates(t: np.ndarray, num_events: int) -> np.ndarray:
    """The event rate (M events/s) of every window of ``num_events`` consecutive events of the
    sorted times ``t`` (s): ``num_events`` over its first-to-last span, as
    :func:`eventpose.evaluation.sensor.sensor_figures` counts a rate (inf for a zero span);
    (len(t) - num_events + 1,) float64, empty when there are fewer events."""
    if num_events < 2 or len(t) < num_events:
        return np.zeros(0)
    span = t[num_events - 1:] - t[:len(t) - num_events + 1]
    with np.errstate(divide="ignore"):
        return num_events / span / 1e6


def rate_matched_stretch(t: np.ndarray, num_events: int, target_m_per_s: float) -> tuple[int, int]:
    """``(start, stop)`` of the window of ``num_events`` consecutive events of ``t`` whose rate
    (:func:`window_rates`) is closest to ``target_m_per_s`` (the first such window); all of
    ``t`` when it holds no more events than that.

    >>> rate_matched_stretch(np.array([0.0, 1.0, 1.5, 1.75, 1.875]), 2, 8e-6)  # rates 2, 4, 8, 16 events/s
    (2, 4)
    """
    rates = window_rates(t, num_events)
    if len(rates) == 0:
        return 0, len(t)
    start = int(np.argmin(np.abs(rates - target_m_per_s)))
    return start, start + num_events


def within_target(figure: str, genuine: float | None, simulated: float | None) -> bool | None:
    """Whether ``simulated`` meets :data:`TARGETS`' band around ``genuine`` for ``figure``; None
    for a figure without a target or a value missing.

    >>> within_target("on_share", 0.42, 0.435), within_target("isolated_share", 0.05, 0.071)
    (True, False)
    """
    if figure not in TARGETS or genuine is None or simulated is None:
        return None
    kind, tolerance = TARGETS[figure]
    if kind == "absolute":
        return abs(simulated - genuine) <= tolerance + 1e-12
    return bool(genuine) and abs(simulated / genuine - 1.0) <= tolerance + 1e-12


def target_text(figure: str) -> str:
    """``figure``'s target in words ("" for none): "+-0.02", "+-25 %"."""
    if figure not in TARGETS:
        return ""
    kind, tolerance = TARGETS[figure]
    return f"+-{tolerance:g}" if kind == "absolute" else f"+-{tolerance:.0%}".replace("%", " %")


def excerpt_interval(t0_s: float, duration_s: float, trajectory_duration_s: float) -> tuple[float, float]:
    """``(start, end)`` s: the interval of ``duration_s`` centred on ``t0_s``, shifted to lie in
    [0, trajectory_duration_s] (cut to it when longer).

    >>> excerpt_interval(43.5, 2.0, 60.0), excerpt_interval(0.3, 2.0, 60.0), excerpt_interval(59.5, 2.0, 60.0)
    ((42.5, 44.5), (0.0, 2.0), (58.0, 60.0))
    """
    duration_s = min(duration_s, trajectory_duration_s)
    start = min(max(t0_s - duration_s / 2, 0.0), trajectory_duration_s - duration_s)
    return start, start + duration_s


def simulate_interval(scene: str, motion: str, t_start_s: float, t_end_s: float, seed: int = 0, *,
                      trajectory_duration_s: float, config=None, width: int = SENSOR_SIZE[0],
                      height: int = SENSOR_SIZE[1]):
    """The events (an :class:`~eventpose.types.EventArray`, times in (t_start_s, t_end_s] s) of
    :func:`eventpose.simulate.simulate_sequence`'s ``scene`` / ``motion`` / ``seed`` of
    ``trajectory_duration_s`` s over that interval alone (its textures, trajectory and thresholds;
    the pixels start settled at ``t_start_s``; ``config`` default the simulator's)."""
    from eventpose.simulate.esim import EventSimulatorConfig
    from eventpose.simulate.scene import build_scene
    from eventpose.simulate.sequence import (
        default_calibration,
        simulate_scene_events,
        simulation_streams,
    )
    from eventpose.simulate.trajectory import make_trajectory

    streams = simulation_streams(seed)
    world = build_scene(scene, streams["scene"])
    trajectory = make_trajectory(motion, trajectory_duration_s, streams["trajectory"])
    return simulate_scene_events(world, trajectory, default_calibration(width, height), width, height,
                                 config if config is not None else EventSimulatorConfig(), streams["thresholds"],
                                 streams["noise"], t_start_s=t_start_s, t_end_s=t_end_s)


def compare_to_excerpts(config=None, excerpts_dir: str | os.PathLike | None = None, *,
                        duration_s: float = DEFAULT_DURATION_S, wide_duration_s: float | None = WIDE_DURATION_S,
                        trajectory_duration_s: float | None = None, seed: int = 0,
                        names: tuple[str, ...] | None = None, say=lambda s: None) -> list[dict]:
    """The sensor figures of each excerpt (``names``, default all of :data:`EXCERPTS` found in
    the folder ``excerpts_dir``, :func:`resolve_excerpts_dir`) against the rate-matched stretch of
    the simulator (``config``: an :class:`eventpose.simulate.esim.EventSimulatorConfig`, default
    the simulator's; ``seed``) on its scene and motion: ``duration_s`` s centred on the excerpt's
    first timestamp (:func:`excerpt_interval`) of a ``trajectory_duration_s`` (default
    :data:`eventpose.simulate.sequence.SUITE_DURATION_S`) trajectory, :func:`simulate_interval`;
    widened to ``wide_duration_s`` (None: never) when no stretch meets the rate target.

    Returns one dict per (excerpt, figure of :data:`COMPARED`): ``excerpt``, ``role``
    ("calibration" or "check"), ``scene``, ``motion``, ``figure``, ``unit``, ``genuine``,
    ``simulated``, ``ratio`` (simulated / genuine; None where either is None or genuine is 0),
    and the stretch's ``stretch_start_s`` / ``stretch_end_s`` (simulated s), ``num_events``,
    ``interval_start_s`` / ``interval_end_s`` (the simulated interval), ``excerpt_start_s`` (the
    excerpt's first timestamp), ``longest_interval_s`` (the longest interval simulated), ``rate_within`` (the stretch's rate within :data:`RATE_TOLERANCE` of the excerpt's),
    ``within`` (the figure within its target, :func:`within_target`; None without one) and
    ``simulated_events`` (the simulated interval's count). An excerpt named in ``names`` but
    absent is an InputError."""
    from eventpose.errors import InputError
    from eventpose.evaluation.sensor import sensor_figures
    from eventpose.simulate.sequence import SUITE_DURATION_S

    trajectory_duration_s = SUITE_DURATION_S if trajectory_duration_s is None else trajectory_duration_s
    folder = resolve_excerpts_dir(excerpts_dir)
    wanted = tuple(names) if names is not None else tuple(n for n in EXCERPTS if (folder / n).is_dir())
    width, height = SENSOR_SIZE
    out = []
    for name in wanted:
        if name not in EXCERPTS:
            raise InputError(f"no such excerpt; known: {', '.join(EXCERPTS)}", value=name)
        if not (folder / name).exists():
            raise InputError("excerpt folder not found", path=folder / name)
        scene, motion, role = EXCERPTS[name]
        genuine_events = read_excerpt(folder / name)
        genuine = sensor_figures(genuine_events, width, height)
        t0 = float(genuine_events.t[0]) if len(genuine_events) else 0.0
        target = genuine["event_rate_m_per_s"]
        best, tried = None, []
        for length in (duration_s, wide_duration_s):
            if length is None or (best is not None and (length <= best[0][1] - best[0][0] or best[3])):
                continue
            interval = excerpt_interval(t0, length, trajectory_duration_s)
            tried.append(interval)
            say(f"sensor: {name}: {len(genuine_events):,} genuine events at {target:.3f} M/s from {t0:.3f} s; "
                f"simulating {scene}/{motion} {interval[0]:.3f}-{interval[1]:.3f} s of {trajectory_duration_s:g} s")
            events = simulate_interval(scene, motion, *interval, seed, trajectory_duration_s=trajectory_duration_s,
                                       config=config, width=width, height=height)
            start, stop = rate_matched_stretch(events.t, len(genuine_events), target)
            rate = window_rates(events.t[start:stop], stop - start)
            miss = abs(float(rate[0]) / target - 1.0) if len(rate) and target else np.inf
            if best is None or miss < best[2]:
                best = (interval, events.slice(start, stop), miss, miss <= RATE_TOLERANCE + 1e-12, len(events))
        interval, stretch, _, _, num_simulated = best
        simulated = sensor_figures(stretch, width, height)
        rate_within = within_target("event_rate_m_per_s", genuine["event_rate_m_per_s"],
                                    simulated["event_rate_m_per_s"])
        for figure, unit in COMPARED.items():
            g, s = genuine[figure], simulated[figure]
            out.append({"excerpt": name, "role": role, "scene": scene, "motion": motion, "figure": figure,
                        "unit": unit, "genuine": g, "simulated": s,
                        "ratio": s / g if g and s is not None else None, "within": within_target(figure, g, s),
                        "stretch_start_s": float(stretch.t[0]) if len(stretch) else None,
                        "stretch_end_s": float(stretch.t[-1]) if len(stretch) else None,
                        "interval_start_s": interval[0], "interval_end_s": interval[1], "excerpt_start_s": t0,
                        "longest_interval_s": max(b - a for a, b in tried),
                        "num_events": len(stretch), "rate_within": bool(rate_within),
                        "simulated_events": num_simulated})
    return out


def sensor_rows(comparison: list[dict]) -> list[Row]:
    """A BENCHMARKS.md row per :func:`compare_to_excerpts` entry: the simulated figure against the
    genuine one (the baseline), the role in capitals."""
    rows = []
    for c in comparison:
        note = f"{c['role'].upper()} excerpt; simulated {c['scene']}/{c['motion']}, stretch " + (
            f"{c['stretch_start_s']:.3f}-{c['stretch_end_s']:.3f} s" if c["stretch_start_s"] is not None else "empty")
        if c["within"] is not None:
            note += f"; {'within' if c['within'] else 'OUTSIDE'} the target {target_text(c['figure'])}"
        if c["figure"] == "event_rate_m_per_s" and not c["rate_within"]:
            note += " (the closest stretch of the simulated stream)"
        rows.append(Row(f"{c['excerpt']} [{c['role'].upper()}]: {c['figure']}", c["simulated"], c["unit"],
                        c["genuine"], "genuine excerpt", ratio=c["ratio"], note=note))
    return rows


def stretch_table(comparison: list[dict]) -> str:
    """One line per excerpt: its role, the genuine rate, the simulated stretch's rate and span."""
    lines = ["| excerpt | role | simulated | excerpt from (s) | simulated interval (s) | genuine rate (M events/s) | "
             "simulated stretch rate (M events/s) | stretch (simulated s) | rate within +-25 % | "
             "other figures within their targets |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for c in comparison:
        if c["figure"] != "event_rate_m_per_s":
            continue
        others = [o for o in comparison if o["excerpt"] == c["excerpt"] and o["figure"] != c["figure"]
                  and o["within"] is not None]
        outside = [o["figure"] for o in others if not o["within"]]
        count = f"{len(others) - len(outside)} of {len(others)}" + (f" (outside: {', '.join(outside)})" if outside else "")
        span = "-" if c["stretch_start_s"] is None else f"{c['stretch_start_s']:.3f}-{c['stretch_end_s']:.3f}"
        rate = "-" if c["simulated"] is None else f"{c['simulated']:.3f}"
        lines.append(f"| {c['excerpt']} | {c['role'].upper()} | {c['scene']}/{c['motion']} | "
                     f"{c['excerpt_start_s']:.3f} | {c['interval_start_s']:.3f}-{c['interval_end_s']:.3f} | {c['genuine']:.3f} | "
                     f"{rate} | {span} | {'yes' if c['rate_within'] else 'NO'}"
                     + ("" if c["rate_within"] else f" (none in {c['longest_interval_s']:g} s around the excerpt)")
                     + f" | {count} |")
    return "\n".join(lines)


def bench_sensor(excerpts: str | os.PathLike | None = None, *, duration_s: float = DEFAULT_DURATION_S,
                 wide_duration_s: float | None = WIDE_DURATION_S, config=None, seed: int = 0, say=lambda s: None) -> tuple[list[Row], str | None]:
    """Rows and the intro of the section; ``(rows=[], None)`` when the excerpts folder is absent
    (the section is skipped: nothing to write)."""
    folder = resolve_excerpts_dir(excerpts)
    if not any((folder / n).is_dir() for n in EXCERPTS):
        say(f"sensor: no excerpts in {folder} (--excerpts DIR or ${ENV_VAR} names the folder): skipped")
        return [], None
    from eventpose.simulate.sequence import SUITE_DURATION_S

    comparison = compare_to_excerpts(config, folder, duration_s=duration_s, wide_duration_s=wide_duration_s,
                                     seed=seed, say=say)
    found = sorted({c["excerpt"] for c in comparison}, key=list(EXCERPTS).index)
    intro = (f"The sensor figures (`eventpose.evaluation.sensor`; `eventpose inspect` prints them for any recording) "
             f"of the genuine Event Camera Dataset excerpts ({', '.join(found)}: 30,000 events each, DAVIS240C, "
             "read in place, never copied) against the built-in simulator's matching scene and motion: "
             f"the excerpt's own moment of a {SUITE_DURATION_S:g}-s simulated trajectory (the trajectories, like the "
             "recordings, speed up through them): the interval of "
             f"{duration_s:g} s centred on the excerpt's first timestamp is simulated alone (seed {seed}, "
             f"{'the default' if config is None else 'a given'} EventSimulatorConfig, 240 x 180"
             + ("" if wide_duration_s is None else f"; widened once to {wide_duration_s:g} s when no stretch comes "
                "within the rate target") + "), a window of the excerpt's event "
             "count slides over it, and the stretch whose rate is closest to the excerpt's is measured (target: "
             "within +-25 %). Issue 28's targets: "
             "the ON share within +-0.02 of the excerpt's, the same-pixel interval percentiles and the polarity run "
             "within +-25 %, the isolated share within +-40 % (the hot-pixel share has none). The figure column "
             "is the simulated stretch's, the baseline the genuine excerpt's, the ratio simulated / genuine. "
             "CALIBRATION excerpts (shapes_rotation, poster_translation) may be tuned to; CHECK excerpts "
             "(boxes_rotation, dynamic_translation) are held out. The excerpts last 5-110 ms, so the same-pixel "
             "intervals are those of a short stretch (both sides alike: the stretch has the excerpt's count and "
             "about its rate).\n\n" + stretch_table(comparison))
    return sensor_rows(comparison), intro


__all__ = ["COMPARED", "DEFAULT_EXCERPTS_DIR", "ENV_VAR", "EXCERPTS", "RATE_TOLERANCE", "TARGETS", "WIDE_DURATION_S",
           "bench_sensor", "compare_to_excerpts", "excerpt_interval", "rate_matched_stretch", "read_excerpt", "resolve_excerpts_dir",
           "sensor_rows", "simulate_interval", "stretch_table", "target_text", "window_rates", "within_target"]
