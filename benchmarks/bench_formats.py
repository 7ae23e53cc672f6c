"""Benchmark: reading the cameras' and datasets' own formats, against each format's own library.

Files are written here by each format's own writer from generated events (uniform random pixels
on a 640 x 480 sensor, sorted microsecond times at 1 M events/s, random polarities):

- aedat4, Prophesee RAW EVT 2.0 and 3.0, Prophesee DAT: faery's writer
  (``faery.events_stream_from_array(...).to_file``);
- ROS 2 bags, sqlite3 and MCAP: rosbags' Writer, ``dvs_msgs/msg/EventArray`` messages of
  :data:`EVENTS_PER_MESSAGE` events serialized by rosbags' typestore (the ROS 2 dvs_msgs port,
  as tests/test_io_rosbag2.py writes them; its sensor 346 x 260);
- MVSEC's HDF5 (``davis/left/events``, an (N, 4) float64 table x y t p, 346 x 260) and M3ED's
  (``prophesee/left/{x,y,t,p}`` lzf-compressed in 40,000-event chunks with ``ms_map_idx``,
  1280 x 720): h5py.

Each read runs in a fresh subprocess (imports not timed; the file is in the page cache, so
these are decode speeds, not disk speeds), methods round-robin, ``repeats`` rounds; a row's
figure is the best run and its note the medians. Read speed: ``eventpose.io.read_events`` (every
check included) against the format's own library in the same run: faery's decoder loop with its
packets concatenated into one numpy array (and, in the note, the loop alone with each packet
dropped: no reader through faery is faster); rosbags' Reader with ``deserialize_cdr`` per message
and the events gathered into numpy arrays; h5py reading the datasets whole. Peak memory
(the worker's VmHWM at its end) of ``eventpose.io.iter_event_chunks`` (the streaming
reader ``relocalize`` uses) and of ``read_events`` on a file of ``memory_events`` events, against
the events' in-memory arrays (13 bytes an event), with the file's size and the floor (a worker
that imports everything and reads a tiny file) in the notes. ROS bags are read whole even when
streamed (their time origin needs every message), so they have no streaming-memory row.

    python -m benchmarks.bench_formats --num-events 2000000 --memory-events 20000000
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

from benchmarks.common import load_average

ROOT = Path(__file__).resolve().parents[1]
BYTES_PER_EVENT = 13  # t float64 + x, y uint16 + p int8
EVENTS_PER_MESSAGE = 5000
WIDTH, HEIGHT = 640, 480
DAVIS = (346, 260)
M3ED_SIZE = (1280, 720)
T0_US = 5_000_000
BAG_BASE_NS = 1_700_000_000 * 10**9
EVENTS_TOPIC = "/dvs/events"

#: format -> (file name, what the row calls it, the baseline's name)
FORMATS = {
    "aedat4": ("rec.aedat4", "aedat4", "faery decoder loop -> numpy"),
    "evt2": ("rec_evt2.raw", "Prophesee RAW EVT 2.0", "faery decoder loop -> numpy"),
    "evt3": ("rec_evt3.raw", "Prophesee RAW EVT 3.0", "faery decoder loop -> numpy"),
    "dat": ("rec.dat", "Prophesee DAT", "faery decoder loop -> numpy"),
    "sqlite3": ("bag_sqlite3", "ROS 2 bag, sqlite3", "rosbags Reader + deserialize_cdr -> numpy"),
    "mcap": ("bag_mcap", "ROS 2 bag, MCAP", "rosbags Reader + deserialize_cdr -> numpy"),
    "mvsec": ("mvsec_data.hdf5", "MVSEC HDF5", "h5py, the dataset read whole"),
    "m3ed": ("m3ed_data.h5", "M3ED HDF5 (lzf)", "h5py, the 4 datasets read whole"),
}
CAMERA = ("aedat4", "evt2", "evt3", "dat")
BAGS = ("sqlite3", "mcap")
#: the formats whose streaming reader's peak memory is measured on the large file
MEMORY_FORMATS = ("evt3", "m3ed")


# ---------------------------------------------------------------------------------- the files
def _events(num_events: int, seed: int = 0, size: tuple[int, int] = (WIDTH, HEIGHT)):
    """Generated events: t µs (int64, sorted, 1 M events/s from T0_US), x, y, p (bool)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    t = T0_US + np.sort(rng.integers(0, max(num_events, 1), num_events))
    x, y = rng.integers(0, size[0], num_events), rng.integers(0, size[1], num_events)
    return t, x, y, rng.integers(0, 2, num_events) > 0


def write_camera_file(path: Path, fmt: str, num_events: int) -> Path:
    """An aedat4 / RAW EVT 2 or 3 / DAT file of ``num_events`` written by faery."""
    import faery
    import numpy as np

    t, x, y, p = _events(num_events)
    ev = np.zeros(num_events, faery.EVENTS_DTYPE)
    ev["t"], ev["x"], ev["y"], ev["p"] = t, x, y, p
    kwargs = {"evt2": {"version": "evt2"}, "evt3": {"version": "evt3"}}.get(fmt, {})
    faery.events_stream_from_array(ev, dimensions=(WIDTH, HEIGHT)).to_file(path, **kwargs)
    return path


def _typestore():
    """rosbags' ROS 2 typestore with the ROS 2 dvs_msgs port's definitions (eventpose's copy)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from eventpose.io.rosbag import DVS_EVENT_ARRAY_MSG_ROS2

    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(DVS_EVENT_ARRAY_MSG_ROS2, "dvs_msgs/msg/EventArray"))
    return store


def write_bags(folder: Path, num_events: int) -> dict[str, Path]:
    """ROS 2 bags (sqlite3 and MCAP) of ``num_events`` in EventArray messages, the messages
    serialized once by rosbags' typestore and written by its Writer into both."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = _typestore()
    g = store.types
    t, x, y, p = _events(num_events, size=DAVIS)
    ns = BAG_BASE_NS + t.astype("int64") * 1000

    def stamp(v):
        return g["builtin_interfaces/msg/Time"](sec=int(v) // 10**9, nanosec=int(v) % 10**9)

    messages = []
    for start in range(0, num_events, EVENTS_PER_MESSAGE):
        part = range(start, min(start + EVENTS_PER_MESSAGE, num_events))
        events = [g["dvs_msgs/msg/Event"](x=int(x[i]), y=int(y[i]), ts=stamp(ns[i]), polarity=bool(p[i])) for i in part]
        header = g["std_msgs/msg/Header"](stamp=stamp(ns[start]), frame_id="davis")
        msg = g["dvs_msgs/msg/EventArray"](header=header, height=DAVIS[1], width=DAVIS[0], events=events)
        messages.append((int(ns[start]), bytes(store.serialize_cdr(msg, "dvs_msgs/msg/EventArray"))))
    paths = {}
    for fmt, plugin in (("sqlite3", StoragePlugin.SQLITE3), ("mcap", StoragePlugin.MCAP)):
        path = folder / FORMATS[fmt][0]
        with Writer(path, version=9, storage_plugin=plugin) as writer:
            connection = writer.add_connection(EVENTS_TOPIC, "dvs_msgs/msg/EventArray", typestore=store)
            for time_ns, raw in messages:
                writer.write(connection, time_ns, raw)
        paths[fmt] = path
    return paths


def write_hdf5_file(path: Path, fmt: str, num_events: int) -> Path:
    """MVSEC's ``davis/left/events`` (N, 4) x y t p float64, or M3ED's ``prophesee/left``
    columns (lzf, 40,000-event chunks, ``ms_map_idx``), written by h5py."""
    import h5py
    import numpy as np

    t, x, y, p = _events(num_events, size=DAVIS if fmt == "mvsec" else M3ED_SIZE)
    with h5py.File(path, "w") as f:
        if fmt == "mvsec":
            f.create_dataset("davis/left/events", data=np.column_stack([x, y, t / 1e6, np.where(p, 1.0, -1.0)]))
            return path
        g = f.create_group("prophesee/left")
        t = t - T0_US  # µs from the sync start, as M3ED's
        for name, values in (("x", x.astype(np.uint16)), ("y", y.astype(np.uint16)), ("t", t.astype(np.int64)),
                             ("p", p.astype(np.int8))):
            g.create_dataset(name, data=values, compression="lzf", chunks=(min(40_000, max(num_events, 1)),),
                             maxshape=(None,))
        edges = np.arange(0, int(t[-1] // 1000)) * 1000
        g.create_dataset("ms_map_idx", data=np.searchsorted(t, edges).astype(np.uint64))
        g.create_group("calib")["resolution"] = np.array(M3ED_SIZE)
    return path


def write_file(folder: Path, fmt: str, num_events: int, suffix: str = "") -> Path:
    """The file of format ``fmt`` (a key of :data:`FORMATS`) in ``folder``."""
    name = FORMATS[fmt][0]
    path = folder / (Path(name).stem + suffix + Path(name).suffix)
    if fmt in CAMERA:
        return write_camera_file(path, fmt, num_events)
    if fmt in BAGS:
        raise ValueError("bags are written together: write_bags")
    return write_hdf5_file(path, fmt, num_events)


# -------------------------------------------------------------------------------- the workers
def _faery_packets(fmt: str, path: Path):
    """faery's decoder loop over a camera file: its packets of events, as numpy records."""
    import faery

    module = {"aedat4": "aedat", "dat": "dat"}.get(fmt, "evt")
    decoder = faery.aedat.Decoder(path) if module == "aedat" else getattr(faery, module).Decoder(path, None, None)
    with decoder:
        for item in decoder:
            packet = item[1] if module == "aedat" else item.get("events") if module == "evt" else item
            if packet is not None:
                yield packet


def _own_library_read(fmt: str, path: Path) -> int:
    """The format's own library reads the file's events into numpy arrays; returns how many."""
    import numpy as np

    if fmt in CAMERA:
        return len(np.concatenate(list(_faery_packets(fmt, path))))
    if fmt in BAGS:
        from rosbags.rosbag2 import Reader

        store = _typestore()
        columns = []
        with Reader(path) as reader:
            connections = [c for c in reader.connections if c.topic == EVENTS_TOPIC]
            for connection, _, raw in reader.messages(connections=connections):
                msg = store.deserialize_cdr(raw, connection.msgtype)
                columns.append(np.array([(e.x, e.y, e.ts.sec * 10**9 + e.ts.nanosec, e.polarity) for e in msg.events],
                                        dtype=np.int64).reshape(-1, 4))
        return len(np.concatenate(columns))
    import h5py

    with h5py.File(path, "r") as f:
        if fmt == "mvsec":
            return len(f["davis/left/events"][:])
        arrays = [f[f"prophesee/left/{name}"][:] for name in ("x", "y", "t", "p")]
        return len(arrays[0])


def _worker(method: str, fmt: str, path: Path) -> dict:
    import numpy as np  # noqa: F401  (imported before the clock starts, as the readers' modules)

    from eventpose.io import iter_event_chunks, read_events

    if fmt in CAMERA:
        import faery  # noqa: F401
    elif fmt in BAGS:
        import rosbags.rosbag2  # noqa: F401
    else:
        import h5py  # noqa: F401
    start = time.perf_counter()
    if method == "eventpose":
        n = len(read_events(path)[0])
    elif method == "own":
        n = _own_library_read(fmt, path)
    elif method == "decode":  # faery's loop alone, each packet dropped: the bound of any reader through it
        n = sum(len(packet) for packet in _faery_packets(fmt, path))
    elif method == "stream":
        n = sum(len(chunk) for chunk, _ in iter_event_chunks(path, use_cache=False))
    else:
        raise ValueError(f"unknown method {method}")
    seconds = time.perf_counter() - start
    return {"seconds": seconds, "num_events": n, "peak_rss_mb": _peak_rss_mb()}


def _peak_rss_mb() -> float:
    """This process's peak resident memory, MiB: Linux's VmHWM, the high-water mark of this
    program's own memory (ru_maxrss keeps, across exec, the forked parent's pages: a bench
    parent holding a 20 M-event array would be counted in every worker); ru_maxrss elsewhere."""
    import resource

    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _run_worker(method: str, fmt: str, path: Path) -> dict:
    env = {**os.environ, "EVENTPOSE_CACHE_DIR": str(path.parent / "cache")}
    proc = subprocess.run([sys.executable, "-m", "benchmarks.bench_formats", "--worker", method, fmt, str(path)],
                          capture_output=True, text=True, env=env, cwd=ROOT)
    if proc.returncode != 0:
        return {"error": (proc.stderr.strip().splitlines() or ["failed"])[-1]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


# ---------------------------------------------------------------------------------- the bench
def bench_formats(num_events: int = 2_000_000, bag_events: int = 1_000_000, memory_events: int = 20_000_000,
                  repeats: int = 3, tmpdir: str | os.PathLike | None = None,
                  say=lambda s: None) -> list[dict]:
    """Run the benchmark (see the module doc) and return its rows as dicts {"name", "value",
    "unit", "baseline", "baseline_name", "note"}: a speed row per format, then the peak-memory
    rows."""
    rows = []
    with tempfile.TemporaryDirectory(dir=tmpdir, prefix="bench-formats-") as scratch:
        folder = Path(scratch)
        t0 = time.perf_counter()
        paths = {fmt: write_file(folder, fmt, num_events) for fmt in FORMATS if fmt not in BAGS}
        paths.update(write_bags(folder, bag_events))
        say(f"formats: speed files written in {time.perf_counter() - t0:.0f} s")
        runs: dict[tuple[str, str], list[dict]] = {}
        for _ in range(repeats):
            for fmt in FORMATS:
                for method in ("eventpose", "own") + (("decode",) if fmt in CAMERA else ()):
                    result = _run_worker(method, fmt, paths[fmt])
                    result["load"] = load_average()
                    runs.setdefault((fmt, method), []).append(result)
        for fmt, (_, label, own_name) in FORMATS.items():
            rows.append(_speed_row(fmt, label, own_name, runs[(fmt, "eventpose")], runs[(fmt, "own")],
                                   os.path.getsize(paths[fmt]) if paths[fmt].is_file() else _folder_size(paths[fmt]),
                                   runs.get((fmt, "decode"), [])))
        for fmt in MEMORY_FORMATS:
            floor = _run_worker("eventpose", fmt, write_file(folder, fmt, 1000, "_tiny"))
            t0 = time.perf_counter()
            path = write_file(folder, fmt, memory_events, "_large")
            say(f"formats: {memory_events / 1e6:g} M-event {fmt} file written in {time.perf_counter() - t0:.0f} s")
            for method, reader in (("stream", "iter_event_chunks"), ("eventpose", "read_events")):
                result = _run_worker(method, fmt, path)
                rows.append(_memory_row(fmt, reader, result, memory_events, os.path.getsize(path), floor))
            path.unlink()
    return rows


def _folder_size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def _speed_row(fmt: str, label: str, own_name: str, ours: list[dict], own: list[dict], size_bytes: int,
               decode: list[dict]) -> dict:
    def rates(runs):
        return [r["num_events"] / r["seconds"] for r in runs if "error" not in r]

    a, b = rates(ours), rates(own)
    errors = [r["error"] for r in ours + own if "error" in r]
    paired = [x["num_events"] / x["seconds"] / (y["num_events"] / y["seconds"]) for x, y in zip(ours, own)
              if "error" not in x and "error" not in y]
    n = next((r["num_events"] for r in ours + own if "error" not in r), 0)
    loads = [r["load"] for r in ours if r.get("load") is not None]
    bound = rates(decode)
    note = (f"{n / 1e6:g} M events, {size_bytes / 2**20:.1f} MiB ({size_bytes / max(n, 1):.1f} bytes/event); "
            f"best of {len(a)}; medians {_fmt(statistics.median(a)) if a else 'n/a'} vs "
            f"{_fmt(statistics.median(b)) if b else 'n/a'} events/s"
            + (f", median ratio within a round x{statistics.median(paired):.3g}" if paired else "")
            + (f"; faery's loop alone (packets dropped, no output) {_fmt(max(bound))} events/s" if bound else "")
            + (f"; 1-min load average {min(loads):.1f}-{max(loads):.1f}" if loads else "")
            + (f"; errors: {errors[0]}" if errors else ""))
    return {"name": f"read_events, {label}", "value": max(a) if a else None, "unit": "events/s",
            "baseline": max(b) if b else None, "baseline_name": own_name, "note": note}


def _memory_row(fmt: str, reader: str, result: dict, num_events: int, size_bytes: int, floor: dict) -> dict:
    arrays_mb = num_events * BYTES_PER_EVENT / 2**20
    what = "streamed chunk by chunk" if reader == "iter_event_chunks" else "the whole result in memory"
    note = (f"whole worker process, {what}; {num_events / 1e6:g} M events, file {size_bytes / 2**20:.0f} MiB; "
            f"baseline: the events' arrays (13 bytes/event); floor (imports + a 1,000-event read) "
            f"{floor.get('peak_rss_mb', float('nan')):.0f} MiB; read in {result.get('seconds', float('nan')):.1f} s"
            + (f" ({num_events / result['seconds'] / 1e6:.1f} M events/s)" if "seconds" in result else "")
            + (f"; 1-min load average {load_average():.1f}" if load_average() is not None else "")
            + (f"; error: {result['error']}" if "error" in result else ""))
    return {"name": f"{reader} peak RSS, {FORMATS[fmt][1]}", "value": result.get("peak_rss_mb"), "unit": "MiB",
            "baseline": arrays_mb, "baseline_name": "the events' arrays", "note": note}


def _fmt(v) -> str:
    if v is None:
        return "n/a"
    return f"{v / 1e6:.2f} M" if abs(v) >= 1e6 else f"{v:.3g}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-events", type=int, default=2_000_000, help="events of the speed rows' files")
    parser.add_argument("--bag-events", type=int, default=1_000_000, help="events of the bags")
    parser.add_argument("--memory-events", type=int, default=20_000_000, help="events of the peak-memory files")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--tmpdir", default=None)
    parser.add_argument("--worker", nargs=3, metavar=("METHOD", "FORMAT", "PATH"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        method, fmt, path = args.worker
        print(json.dumps(_worker(method, fmt, Path(path))))
        return 0
    rows = bench_formats(args.num_events, args.bag_events, args.memory_events, args.repeats, args.tmpdir,
                         say=lambda s: print(s, file=sys.stderr))
    print(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
