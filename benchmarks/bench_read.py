"""Benchmark: reading (and writing) an Event Camera Dataset events.txt.

Generates a realistic events.txt (sorted times over 60 s with 9 decimals, x < 240, y < 180, p 0/1)
and measures, each method in a fresh subprocess (so peak RSS is that method's alone, read with
``resource.getrusage(RUSAGE_SELF).ru_maxrss`` in the child at its end):

- eventpose ``read_events`` (validation included; its C parser, on one thread per core) against
  ``pandas.read_csv`` (C engine, ``sep=' '``, ``header=None``), ``numpy.loadtxt`` (on a subset,
  scaled to events/s: it is far too slow for the whole file) and ``evlib.load_events`` when it
  imports; also ``read_events`` with its C parser on one thread, and with its pyarrow path (the
  fallback when the extension is not built);
- reopening the binary cache (``read_sequence`` with a fresh cache) against parsing the text;
- ``write_sequence`` against ``np.savetxt`` (on a subset).

The file is in the page cache for every method (it was just written): these are parse speeds, not
disk speeds. Methods run round-robin, ``repeats`` times; a row's value is the best run (the
machine may be shared), and its note gives the median and the ratio of the medians.

    python benchmarks/bench_read.py --num-events 20000000

``bench_read()`` returns rows ``{"name", "value", "unit", "baseline", "ratio", "note"}``;
``baseline`` is the value of the comparison named in ``note`` (None when there is none).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SUBSET_EVENTS = 200_000  # numpy.loadtxt and np.savetxt run on this many events
BYTES_PER_EVENT = 13  # t float64 + x, y uint16 + p int8


# ------------------------------------------------------------------------------- the workers
def _random_sequence(num_events: int, seed: int = 0):
    import numpy as np

    from eventpose.types import EventArray, Sequence

    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.exponential(60.0 / num_events, num_events))
    events = EventArray.from_columns(t, rng.integers(0, 240, num_events), rng.integers(0, 180, num_events),
                                     rng.choice(np.array([-1, 1]), num_events))
    return Sequence("bench", events)


def _worker(method: str, folder: Path, num_events: int) -> dict:
    import resource

    import numpy as np

    events_txt = folder / "events.txt"
    subset_txt = folder.parent / "subset.txt"
    n = None
    extra: dict = {}
    if method == "write":
        from eventpose.io import write_sequence

        seq = _random_sequence(num_events)
        start = time.perf_counter()
        write_sequence(folder, seq)
        seconds = time.perf_counter() - start
        with open(events_txt, "rb") as f, open(subset_txt, "wb") as out:
            for _, line in zip(range(SUBSET_EVENTS), f):
                out.write(line)
        n = len(seq.events)
    elif method == "savetxt":
        seq = _random_sequence(SUBSET_EVENTS)
        ev = seq.events
        table = np.column_stack([ev.t, ev.x, ev.y, (ev.p > 0).astype(np.int64)])
        start = time.perf_counter()
        np.savetxt(folder.parent / "savetxt.txt", table, fmt=["%.9f", "%d", "%d", "%d"])
        seconds = time.perf_counter() - start
        n = SUBSET_EVENTS
    elif method in ("eventpose", "eventpose_1thread", "eventpose_pyarrow"):
        from eventpose.io import read_events, text

        if method == "eventpose" and not text.FAST_PARSER_AVAILABLE:
            raise RuntimeError("the C parser eventpose.io._fastparse is not built")
        if method == "eventpose_1thread":
            text.MAX_PARSE_THREADS = 1
        if method == "eventpose_pyarrow":
            text._fastparse = None
        start = time.perf_counter()
        ev, _ = read_events(events_txt)
        seconds = time.perf_counter() - start
        n = len(ev)
    elif method == "pandas":
        import pandas as pd

        start = time.perf_counter()
        df = pd.read_csv(events_txt, sep=" ", header=None)
        seconds = time.perf_counter() - start
        n = len(df)
    elif method == "loadtxt":
        import tracemalloc

        tracemalloc.start()  # numpy reports its allocations to tracemalloc
        start = time.perf_counter()
        a = np.loadtxt(subset_txt)
        seconds = time.perf_counter() - start
        extra["traced_peak_mb"] = tracemalloc.get_traced_memory()[1] / 2**20
        tracemalloc.stop()
        n = len(a)
    elif method == "evlib":
        import evlib

        start = time.perf_counter()
        df = evlib.load_events(str(events_txt)).collect()
        seconds = time.perf_counter() - start
        n = len(df)
    elif method in ("cache_write", "cache_reopen"):
        from eventpose.io import read_sequence

        start = time.perf_counter()
        seq = read_sequence(folder, require_groundtruth=False, cache_dir=folder.parent / "cache")
        seconds = time.perf_counter() - start
        n = len(seq.events)
        if method == "cache_reopen" and not isinstance(seq.events.t, np.memmap):
            raise RuntimeError("the cache was not reused")
    else:
        raise ValueError(f"unknown method {method}")
    return {"seconds": seconds, "num_events": n, "cpu_s": time.process_time(),
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, **extra}


def _run_worker(method: str, folder: Path, num_events: int) -> dict:
    proc = subprocess.run([sys.executable, __file__, "--worker", method, str(folder), str(num_events)],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        return {"error": (proc.stderr.strip().splitlines() or ["failed"])[-1]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _evlib_available() -> str | None:
    """None when evlib imports, else why not."""
    proc = subprocess.run([sys.executable, "-c", "import evlib"], capture_output=True, text=True)
    return None if proc.returncode == 0 else (proc.stderr.strip().splitlines() or ["import failed"])[-1]


# -------------------------------------------------------------------------------- the bench
def bench_read(num_events: int = 20_000_000, repeats: int = 3, tmpdir: str | os.PathLike | None = None) -> list[dict]:
    """Run the benchmark (see the module doc) and return its rows."""
    with tempfile.TemporaryDirectory(dir=tmpdir, prefix="bench-read-") as scratch:
        folder = Path(scratch) / "seq"
        runs: dict[str, list[dict]] = {}

        def run(method):
            result = _run_worker(method, folder, num_events)
            runs.setdefault(method, []).append(result)
            return result

        write = run("write")
        if "error" in write:
            raise RuntimeError(f"could not write the benchmark file: {write['error']}")
        file_mb = (folder / "events.txt").stat().st_size / 2**20
        evlib_missing = _evlib_available()
        readers = (["eventpose", "pandas", "eventpose_1thread", "eventpose_pyarrow", "loadtxt"]
                   + ([] if evlib_missing else ["evlib"]))
        run("cache_write")
        for _ in range(repeats):
            for method in readers + ["cache_reopen", "savetxt"]:
                run(method)
        for _ in range(repeats - 1):
            run("write")

    def best(method, key="seconds"):
        ok = [r for r in runs.get(method, []) if "error" not in r]
        if not ok:
            return None, None, (runs.get(method) or [{"error": "not run"}])[-1].get("error")
        values = [r[key] for r in ok]
        return min(values), statistics.median(values), None

    def rate(method):
        ok = [r for r in runs.get(method, []) if "error" not in r]
        if not ok:
            return None, None
        rates = [r["num_events"] / r["seconds"] for r in ok]
        return max(rates), statistics.median(rates)

    def peak(method):
        ok = [r for r in runs.get(method, []) if "error" not in r]
        return max(r["peak_rss_mb"] for r in ok) if ok else None

    rows = []

    def row(name, value, unit, baseline, note):
        ratio = value / baseline if value is not None and baseline else None
        rows.append({"name": name, "value": value, "unit": unit, "baseline": baseline, "ratio": ratio, "note": note})

    ours, _ = rate("eventpose")
    pandas, pandas_median = rate("pandas")

    def versus_pandas(method):
        """Medians against pandas, and the median of the ratios within a round (the runs of one
        round are seconds apart, so they share the machine's load)."""
        _, median = rate(method)
        paired = [a["num_events"] / a["seconds"] / (b["num_events"] / b["seconds"])
                  for a, b in zip(runs.get(method, []), runs.get("pandas", []))
                  if "error" not in a and "error" not in b]
        return (f"medians {_fmt(median)} vs {_fmt(pandas_median)} events/s"
                + (f", median ratio within a round x{statistics.median(paired):.2f}" if paired else ""))

    row("read_events", ours, "events/s", pandas,
        f"C parser, {_threads()} threads; {num_events} events, {file_mb:.0f} MiB, validation included; "
        f"baseline pandas.read_csv; {versus_pandas('eventpose')}; process CPU s (imports "
        f"included) {_fmt(best('eventpose', 'cpu_s')[0])} vs {_fmt(best('pandas', 'cpu_s')[0])}")
    one, _ = rate("eventpose_1thread")
    row("read_events, C on 1 thread", one, "events/s", pandas,
        f"MAX_PARSE_THREADS = 1; baseline pandas.read_csv; {versus_pandas('eventpose_1thread')}")
    arrow, _ = rate("eventpose_pyarrow")
    row("read_events, pyarrow path", arrow, "events/s", pandas,
        f"the fallback without the extension; baseline pandas.read_csv; {versus_pandas('eventpose_pyarrow')}")
    row("pandas.read_csv", pandas, "events/s", None, "C engine, sep=' ', header=None")
    loadtxt, _ = rate("loadtxt")
    row("numpy.loadtxt", loadtxt, "events/s", None, f"on the first {SUBSET_EVENTS} events, scaled to events/s")
    if evlib_missing:
        row("evlib.load_events", None, "events/s", None, f"unavailable: {evlib_missing}")
    else:
        evlib, _ = rate("evlib")
        row("evlib.load_events", evlib, "events/s", pandas,
            "evlib.load_events(path).collect() (polars; keeps t in microseconds); baseline pandas.read_csv; "
            + versus_pandas("evlib"))
    final_mb = num_events * BYTES_PER_EVENT / 2**20
    row("read_events peak RSS", peak("eventpose"), "MiB", final_mb,
        "whole process; baseline: the final arrays (13 bytes/event)")
    row("read_events peak RSS, pyarrow path", peak("eventpose_pyarrow"), "MiB", final_mb,
        "whole process; baseline: the final arrays")
    row("pandas.read_csv peak RSS", peak("pandas"), "MiB", final_mb, "whole process; baseline: the final arrays")
    if not evlib_missing:
        row("evlib.load_events peak RSS", peak("evlib"), "MiB", final_mb,
            "whole process (polars imported too); baseline: the final arrays")
    baseline_rss = peak("savetxt")
    traced = [r["traced_peak_mb"] for r in runs.get("loadtxt", []) if "traced_peak_mb" in r]
    if traced:
        # loadtxt reads only the subset, so its whole-process RSS says little: its own allocations
        per_event = max(traced) * 2**20 / SUBSET_EVENTS
        row("numpy.loadtxt peak memory per event", per_event, "bytes/event", BYTES_PER_EVENT,
            f"tracemalloc peak of np.loadtxt on the first {SUBSET_EVENTS} events ({max(traced):.1f} MiB); "
            f"baseline: the final arrays (13 bytes/event); for the whole {num_events / 1e6:g} M events that "
            f"would be {per_event * num_events / 2**20:.0f} MiB")
    row("python + numpy + eventpose RSS", baseline_rss, "MiB", None,
        f"a worker holding only {SUBSET_EVENTS} events: the floor under the peaks above")
    reopen, reopen_median, _ = best("cache_reopen")
    first, _, _ = best("cache_write")
    row("cache reopen", reopen, "s", first, f"read_sequence with a fresh cache (memory-mapped); baseline: "
        f"the first read_sequence (parse + cache write); median {_fmt(reopen_median)} s")
    write_rate, write_median = rate("write")
    savetxt, _ = rate("savetxt")
    row("write_sequence", write_rate, "events/s", savetxt,
        f"events.txt of {num_events} events; baseline np.savetxt on {SUBSET_EVENTS}; median {_fmt(write_median)}")
    return rows


def _threads() -> int:
    from eventpose.io import text

    return text._num_threads()


def _fmt(v) -> str:
    if v is None:
        return "n/a"
    if abs(v) >= 1e6:
        return f"{v / 1e6:.2f} M"
    return f"{v:.0f}" if abs(v) >= 100 else f"{v:.3g}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-events", type=int, default=20_000_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--tmpdir", default=None)
    parser.add_argument("--json", action="store_true", help="print the rows as JSON")
    parser.add_argument("--worker", nargs=3, metavar=("METHOD", "FOLDER", "N"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        method, folder, n = args.worker
        print(json.dumps(_worker(method, Path(folder), int(n))))
        return 0
    rows = bench_read(args.num_events, args.repeats, args.tmpdir)
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    for r in rows:
        ratio = "" if r["ratio"] is None else f"  x{r['ratio']:.2f}"
        print(f"{r['name']:<32} {_fmt(r['value']):>10} {r['unit']:<9}{ratio:<9} {r['note']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
