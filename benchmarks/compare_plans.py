"""Two plans' recipe versions against each other on the sealed test suite, from committed records alone.

The runs of both plans were scored on the same test windows (one split seed, the same data), so
each model's per-window errors pair up: for every model, split and sensor both plans scored, the
difference new - old of the average over sequences of the median errors, with its 95 % interval
(:func:`benchmarks.evidence.paired_difference`; "lower" / "higher" only where it excludes 0). No
training and no scoring: nothing here looks at the test suite again.

    python -m benchmarks.compare_plans                           # full against full-random-192
    python -m benchmarks.compare_plans --new full-random-192 --old full-random-96
    python -m benchmarks.compare_plans --new full-random-96 --old full-random-48
    python -m benchmarks.compare_plans --new full-random-48 --old full-novel-4
    python -m benchmarks.compare_plans --new full-novel-4 --old full-24
    python -m benchmarks.compare_plans --new full-24 --old full-no-rotation
    python -m benchmarks.compare_plans --new full-count --old full-no-rotation
    python -m benchmarks.compare_plans --new full-no-rotation --old full-8
"""

from __future__ import annotations

import argparse

import numpy as np


def _errors(summary: dict, split: str, model: str, sensor: str) -> dict[str, np.ndarray]:
    """sequence -> (2, seeds, windows) errors of ``model``'s runs on ``split`` (a shifted ``sensor``'s)."""
    from benchmarks.evidence import per_window_errors

    out: dict[str, list] = {}
    for r in sorted(summary["runs"], key=lambda r: r["seed"]):
        if r["split"] != split or r["model"] != model:
            continue
        figures = r if sensor == "suite" else r.get("sensor_shifts", {}).get(sensor)
        if figures is not None:
            out.setdefault(r["sequence"], []).append(figures)
    return {s: per_window_errors(v) for s, v in out.items()}


def comparison_table(new: str = "full", old: str = "full-random-192") -> str:
    """The markdown table of plan ``new`` against plan ``old`` (names of :data:`PLANS`)."""
    from benchmarks.bench_accuracy import PLANS, select_records
    from benchmarks.evidence import paired_difference, verdict

    a, b = select_records(PLANS[new]), select_records(PLANS[old])
    lines = [f"| model | split | sensor | sequences | position Δ m ({new} - {old}) | orientation Δ ° |",
             "|---|---|---|---|---|---|"]
    for split in ("random", "novel"):
        for model in PLANS[new].budgets:
            for sensor in ("suite", *PLANS[new].sensor_shifts):
                ea, eb = _errors(a, split, model, sensor), _errors(b, split, model, sensor)
                shared = sorted(set(ea) & set(eb))
                if not shared or all(np.array_equal(ea[s], eb[s]) for s in shared):
                    continue  # not scored by both, or the same records (a recipe version both plans share)
                cells = []
                for k, fmt in ((0, "{:+.4f}"), (1, "{:+.2f}")):
                    d = paired_difference([ea[s][k] for s in shared], [eb[s][k] for s in shared])
                    cells.append(f"{fmt.format(d['difference'])} [{fmt.format(d['low'])}, {fmt.format(d['high'])}] "
                                 f"{verdict(d)}")
                lines.append(f"| {model} | {split} | {'the suite' if sensor == 'suite' else sensor} | {len(shared)} | "
                             + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--new", default="full")
    parser.add_argument("--old", default="full-random-192")
    args = parser.parse_args(argv)
    print(comparison_table(args.new, args.old))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
