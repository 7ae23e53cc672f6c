"""``python -m benchmarks``: run benchmarks and write their sections of BENCHMARKS.md."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from benchmarks import BENCHMARKS, run_benchmarks
from benchmarks.bench_accuracy import PLANS
from eventpose.data.splits import SPLIT_KINDS

#: the repository's BENCHMARKS.md, wherever the command runs from
DEFAULT_OUT = Path(__file__).resolve().parent.parent / "BENCHMARKS.md"


def build_parser(prog: str = "python -m benchmarks") -> argparse.ArgumentParser:
    """The options shared by ``python -m benchmarks`` and ``eventpose bench``."""
    parser = argparse.ArgumentParser(prog=prog, description="Run eventpose's benchmarks and write BENCHMARKS.md rows.")
    add_arguments(parser)
    return parser


def add_arguments(parser: argparse.ArgumentParser) -> None:
    default = ", ".join(n for n, (_, d) in BENCHMARKS.items() if d)
    parser.add_argument("--only", nargs="+", action="extend", metavar="NAME", choices=list(BENCHMARKS),
                        help=f"benchmarks to run: {', '.join(BENCHMARKS)} (default: {default}; accuracy, up to "
                             "2 h, only when named)")
    parser.add_argument("--quick", action="store_true",
                        help="tiny sizes, to check that it runs; writes only where --out says")
    parser.add_argument("--out", default=None, metavar="FILE",
                        help="markdown file whose sections are replaced (default: the repository's BENCHMARKS.md; none with --quick)")
    parser.add_argument("--models", nargs="+", action="extend", metavar="MODEL", help="models benchmark: only these models")
    parser.add_argument("--accuracy-out", metavar="DIR",
                        help="accuracy: keep the simulated suite and the runs here (and resume from them)")
    parser.add_argument("--accuracy-models", nargs="+", action="extend", metavar="MODEL", help="accuracy: only these models")
    parser.add_argument("--accuracy-sequences", nargs="+", action="extend", metavar="SEQ", help="accuracy: only these sequences")
    parser.add_argument("--accuracy-splits", nargs="+", action="extend", choices=SPLIT_KINDS, metavar="SPLIT",
                        help="accuracy: only these splits (random, novel)")
    parser.add_argument("--accuracy-seeds", type=int, metavar="N", help="accuracy: only the first N seeds")
    parser.add_argument("--accuracy-duration", type=float, metavar="S", help="accuracy: seconds per sequence")
    parser.add_argument("--accuracy-suite", choices=("test", "dev"), metavar="SUITE",
                        help="accuracy: the sealed test suite (default; every scoring goes into "
                             "benchmarks/results/ledger.jsonl) or the dev suite, scored on its validation parts, where "
                             "recipes and levers are chosen")
    parser.add_argument("--accuracy-plan", choices=tuple(PLANS), metavar="PLAN",
                        help="accuracy: the plan (full, the default; full-random-192: the random recipe at 192 "
                             "epochs, validated every epoch, as scored until 2026-12-25; full-random-384: the full "
                             "plan by the name it was scored under; full-24: the image models' random split at "
                             "24 epochs; full-count: the image models' random split on "
                             "count windows of 4000 events, scored once and not kept; full-8: the plan until "
                             "2026-12-24, 8 random-split epochs; full-no-rotation: the random recipe before the view "
                             "rotation; their sections rebuild with --from-results)")
    parser.add_argument("--accuracy-lever", nargs="+", action="extend", metavar="KEY=VALUE",
                        help="accuracy, on the dev suite only: try these config overrides on every run (a lever; "
                             "the records carry them, `--only levers` tables them); given more than once, every "
                             "one of them")
    parser.add_argument("--accuracy-results", metavar="DIR",
                        help="accuracy: keep the result records here (default: the committed benchmarks/results for "
                             "the test suite, DIR/results of --accuracy-out for the dev suite and --quick)")
    parser.add_argument("--from-results", action="store_true",
                        help="accuracy: no training: rebuild the accuracy section from the committed records alone")
    parser.add_argument("--suite-version", type=int, metavar="N",
                        help="accuracy, with --from-results: the suite simulated by version N of the simulator "
                             "(default: this one; each version's records and section are its own)")
    parser.add_argument("--accuracy-jobs", type=int, metavar="N",
                        help="accuracy: run the trainings in N worker processes (1 torch thread each; 2 on 2 cores)")
    parser.add_argument("--real", nargs="+", action="extend", metavar="GT.txt",
                        help="motion: also measure these real ground-truth files (t px py pz qx qy qz qw a line)")
    parser.add_argument("--excerpts", metavar="DIR",
                        help="sensor: the folder of the genuine Event Camera Dataset excerpts (default: "
                             "$EVENTPOSE_ECD_EXCERPTS, else ../shared/ecd_excerpts beside the repository; the section "
                             "is skipped without them)")


def run_from_args(args, *, command: str | None = None) -> int:
    if args.suite_version is not None and not args.from_results:
        raise SystemExit("error: --suite-version N picks an earlier suite's records: it needs --from-results (a plan "
                         "always runs on the suite this simulator makes)")
    out = args.out if args.out is not None else (None if args.quick else DEFAULT_OUT)
    options = {k: v for k, v in {
        "models": args.models, "accuracy_out": args.accuracy_out,
        "accuracy_models": tuple(args.accuracy_models) if args.accuracy_models else None,
        "accuracy_sequences": tuple(args.accuracy_sequences) if args.accuracy_sequences else None,
        "accuracy_splits": tuple(args.accuracy_splits) if args.accuracy_splits else None,
        "accuracy_seeds": args.accuracy_seeds, "accuracy_duration": args.accuracy_duration,
        "accuracy_jobs": args.accuracy_jobs, "accuracy_suite": args.accuracy_suite,
        "accuracy_results": args.accuracy_results,
        "accuracy_plan": args.accuracy_plan,
        "accuracy_levers": tuple(args.accuracy_lever) if args.accuracy_lever else None, "real": args.real, "excerpts": args.excerpts,
        "from_results": args.from_results or None, "suite_version": args.suite_version}.items() if v is not None}
    results = run_benchmarks(args.only, quick=args.quick, out=out, command=command,
                             say=lambda s: print(s, file=sys.stderr, flush=True), **options)
    from benchmarks.common import format_rows

    for name, rows in results.items():
        print(f"\n## {name}\n")
        print(format_rows(rows))
    if out is not None and results:
        print(f"wrote {', '.join(results)} into {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_from_args(args)


if __name__ == "__main__":
    raise SystemExit(main())
