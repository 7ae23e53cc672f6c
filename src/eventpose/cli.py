"""The ``eventpose`` command line: a thin shell over the library, one library call per subcommand.

Each subcommand has ``add_<name>(subparsers)`` that declares its arguments and a ``run_<name>(args)``
that makes the one library call and prints. Heavy modules (torch, matplotlib) are imported inside
the ``run_`` functions, so ``eventpose --help``, ``inspect`` and ``images`` start fast.

Bad input becomes one line on stderr, ``eventpose: error: FILE:LINE: what is wrong (value)``, and
exit status 2; never a traceback.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from eventpose.errors import InputError

log = logging.getLogger("eventpose")


class NotBuiltError(RuntimeError):
    """A subcommand whose feature has not landed yet."""


def _not_built(name: str) -> None:
    raise NotBuiltError(f"'eventpose {name}' is not built yet")


# --------------------------------------------------------------------------------------- inspect
def add_inspect(sub) -> None:
    p = sub.add_parser("inspect", help="summarise a sequence (events, ground truth, windows)")
    p.add_argument("seq", help="sequence folder or .zip in the Event Camera Dataset layout")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--png", metavar="FILE", help="also draw a few event images into FILE")
    _add_reader_options(p)


def run_inspect(args) -> int:
    from eventpose.summary import draw_event_images, summarize_sequence

    seq = _read_sequence(args)
    summary = summarize_sequence(seq)
    if args.png:
        draw_event_images(seq, args.png)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        for key, value in summary.items():
            print(f"{key:>14}: {value}")
        if args.png:
            print(f"{'png':>14}: {args.png}")
    return 0


# ---------------------------------------------------------------------------------------- images
def add_images(sub) -> None:
    from eventpose.representations import REPRESENTATIONS

    p = sub.add_parser("images", help="write a sequence's event images to an .npz")
    p.add_argument("seq", help="sequence folder or .zip")
    p.add_argument("--out", required=True, metavar="FILE.npz")
    p.add_argument("--fraction", type=float, default=1.0, help="keep the last F of each window's events")
    p.add_argument("--representation", default="polarity", choices=sorted(REPRESENTATIONS))
    _add_reader_options(p)


def run_images(args) -> int:
    from eventpose.summary import write_images_npz

    seq = _read_sequence(args)
    n = write_images_npz(seq, args.out, fraction=args.fraction, representation=args.representation)
    print(f"wrote {n} images to {args.out}")
    return 0


# ------------------------------------------------------------------------------- the other jobs
def add_simulate(sub) -> None:
    p = sub.add_parser("simulate", help="simulate a sequence in the Event Camera Dataset layout")
    p.add_argument("out", help="output folder")
    p.add_argument("--scene", default="shapes")
    p.add_argument("--motion", default="6dof")
    p.add_argument("--duration", type=float, default=10.0, help="seconds")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rate", type=float, default=200.0, help="ground-truth rate in Hz")


def run_simulate(args) -> int:
    _not_built("simulate")
    return 1


def add_demo(sub) -> None:
    p = sub.add_parser("demo", help="the whole method on the built-in simulated default, no data needed")
    p.add_argument("--out", default="demo-out", help="output folder")


def run_demo(args) -> int:
    _not_built("demo")
    return 1


COMMANDS = {
    "inspect": (add_inspect, run_inspect),
    "images": (add_images, run_images),
    "simulate": (add_simulate, run_simulate),
    "demo": (add_demo, run_demo),
}


# ------------------------------------------------------------------------------------- plumbing
def _add_reader_options(p) -> None:
    p.add_argument("--sensor-size", nargs=2, type=int, metavar=("WIDTH", "HEIGHT"), default=None,
                   help="sensor size if events.txt has no 'width height' first line (default 240 180)")
    p.add_argument("--sort", action="store_true", help="sort events whose timestamps go backwards instead of failing")
    p.add_argument("--no-cache", action="store_true", help="do not read or write the binary event cache")


def _read_sequence(args):
    from eventpose.io import read_sequence

    return read_sequence(
        args.seq,
        sensor_size=tuple(args.sensor_size) if args.sensor_size else None,
        sort=args.sort,
        use_cache=not args.no_cache,
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="eventpose",
        description="6-DoF pose relocalization for event cameras (SP-LSTM and baselines).",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log more")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add, _ in COMMANDS.values():
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s: %(message)s")
    if args.command is None:
        parser.print_help()
        return 2
    _, run = COMMANDS[args.command]
    try:
        return int(run(args) or 0)
    except InputError as err:
        print(f"eventpose: error: {err}", file=sys.stderr)
        return 2
    except NotBuiltError as err:
        print(f"eventpose: {err}", file=sys.stderr)
        return 1
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError) as err:
        name = err.filename if getattr(err, "filename", None) else ""
        print(f"eventpose: error: {name}: {err.strerror or err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("eventpose: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
