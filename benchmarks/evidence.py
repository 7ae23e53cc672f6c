"""What makes an accuracy figure trustworthy: content hashes, committed result records, the test ledger.

- :func:`content_hash` of anything JSON can hold (sorted keys): the recipe's hash is that of the
  resolved config's values (a comment in the TOML file changes nothing; a value does).
- :func:`code_hash` of the modules a run imported (``eventpose.*``), each module's syntax tree
  with its docstrings removed: a comment or a docstring changes nothing, code does.
- :func:`data_fingerprint` of a simulated sequence: its stamp (generator version, suite seed,
  settings), its ground truth's bytes and its events file's size.
- A run's **key** hashes everything that changes its outcome (config, code, data, the scoring
  protocol, torch's version): a record whose key matches is reused, anything else reruns.
- Records are small JSON files under ``benchmarks/results/<suite>/`` (:data:`RESULTS_DIR`),
  committed with the tables, one per run and key: a rerun adds a record, none is overwritten.
- The **ledger** (``benchmarks/results/ledger.jsonl``) gets one line per run scored on the test
  suite, as it finishes: time, invocation, commit, plan, the model's recipe hash on its split, the
  run's key and figures. A recipe whose content changed is a new recipe version; tables quote
  each version's first scoring and say how many scorings (invocations) the ledger holds for it.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

#: the repository's committed results
RESULTS_DIR = Path(__file__).resolve().parent / "results"
LEDGER_NAME = "ledger.jsonl"
#: the eventpose source tree (code hashes are over paths relative to it)
SOURCE_ROOT = Path(__file__).resolve().parent.parent / "src"


def content_hash(value, length: int = 16) -> str:
    """A hex digest of ``value``'s canonical JSON (sorted keys, no spaces).

    >>> content_hash({"b": 1, "a": [1, 2]}) == content_hash({"a": [1, 2], "b": 1})
    True
    """
    text = json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:length]


def _strip_docstrings(tree: ast.AST) -> ast.AST:
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(getattr(body[0], "value", None), ast.Constant) \
                    and isinstance(body[0].value.value, str):
                node.body = body[1:] or [ast.Pass()]
    return tree


def source_digest(path: str | os.PathLike) -> str:
    """A digest of one module: its syntax tree without docstrings (a .py file), else its bytes;
    parsed once per version of the file in a process (every record's reuse check asks again)."""
    path = Path(path)
    stat = path.stat()
    return _digest(str(path), stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=1024)
def _digest(path: str, mtime_ns: int, size: int) -> str:
    path = Path(path)
    data = path.read_bytes()
    if path.suffix == ".py":
        data = ast.dump(_strip_docstrings(ast.parse(data, filename=str(path)))).encode()
    return hashlib.sha256(data).hexdigest()


def imported_modules() -> list[str]:
    """The eventpose modules this process imported, as paths relative to :data:`SOURCE_ROOT`."""
    out = set()
    for name, module in list(sys.modules.items()):
        path = getattr(module, "__file__", None)
        if (name == "eventpose" or name.startswith("eventpose.")) and path:
            try:
                out.add(Path(path).resolve().relative_to(SOURCE_ROOT).as_posix())
            except ValueError:
                out.add(Path(path).name)  # installed elsewhere: hashed by name, which always differs
    return sorted(out)


def code_hash(modules: list[str]) -> str:
    """The hash of ``modules`` (paths relative to :data:`SOURCE_ROOT`) as they are now; a module
    that no longer exists hashes as missing."""
    digests = {}
    for rel in modules:
        path = SOURCE_ROOT / rel
        digests[rel] = source_digest(path) if path.exists() else "missing"
    return content_hash(digests)


def data_fingerprint(folder: str | os.PathLike) -> dict:
    """A simulated (or any) sequence folder's identity: its simulation stamp, the SHA-256 of its
    groundtruth.txt and the size of its events.txt."""
    folder = Path(folder)
    stamp_path = folder / "simulation.json"
    stamp = json.loads(stamp_path.read_text()) if stamp_path.exists() else None
    gt = folder / "groundtruth.txt"
    events = folder / "events.txt"
    return {"stamp": stamp, "groundtruth_sha256": hashlib.sha256(gt.read_bytes()).hexdigest() if gt.exists() else None,
            "events_bytes": events.stat().st_size if events.exists() else None}


def same_sequence(a: dict | None, b: dict | None) -> bool:
    """Whether two data fingerprints (:func:`data_fingerprint`) name the same sequence: equal, or
    simulated with the same stamp (the simulator's version, seeds, sensor and settings) whatever
    their bytes. The simulator's floating point follows the machine: numpy picks its kernels by the
    SIMD levels it finds (:func:`benchmarks.common.numpy_simd`; on one machine np.tanh differs in
    the last bits between X86_V3 and X86_V2 alone), so the same stamp simulated on another machine
    differs in its poses' last digits and in the few events that cross a threshold by less than
    that. The records of simulator version 3 until 2026-12-25 09:35 ran on AMD EPYC of family 26
    (AVX-512: X86_V4); the dev suite simulated again on family 25 (X86_V3) that day: every
    groundtruth.txt other in bytes, the records' labels equal to their 6 recorded digits,
    boxes_translation's events.txt 0.016 % longer. A recording (no stamp) is the same only byte
    for byte."""
    if a == b:
        return True
    return bool(a and b and a.get("stamp") is not None and a.get("stamp") == b.get("stamp"))


def git_commit() -> str:
    """The checkout's commit, with "+dirty" when the source tree has uncommitted changes; "unknown"
    outside a git checkout."""
    root = SOURCE_ROOT.parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "src", "benchmarks/bench_accuracy.py", "benchmarks/evidence.py"], cwd=root,
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def utc_now() -> str:
    return time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())


def write_json(path: Path, value) -> None:
    """Write ``value`` to ``path`` whole (a temporary file renamed over it)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(value, sort_keys=True, separators=(",", ":")) + "\n")
    os.replace(tmp, path)


def read_records(folder: Path) -> list[dict]:
    """Every record (``*.json``) under ``folder``, sorted by path."""
    return [json.loads(p.read_text()) for p in sorted(Path(folder).rglob("*.json"))] if Path(folder).exists() else []


#: the simulator version of a ledger line written before lines carried one (every scoring before
#: the DAVIS-like sensor, generator version 3, was of version 2)
LEDGER_DEFAULT_SUITE_VERSION = 2


def suite_version_of(record: dict) -> int:
    """The simulator version (``GENERATOR_VERSION``) of the suite a run or floors record was scored
    on: its data fingerprint's stamp (1 for a folder without one); a ledger line's own
    ``suite_version`` (:data:`LEDGER_DEFAULT_SUITE_VERSION` for a line from before the key)."""
    if "suite_version" in record:
        return int(record["suite_version"])
    if "data" not in record:
        return LEDGER_DEFAULT_SUITE_VERSION
    stamp = (record.get("data") or {}).get("stamp")
    return 1 if not stamp else int(stamp.get("generator_version", 1))


def ledger_entries(path: Path) -> list[dict]:
    """The ledger's lines, oldest first ([] when there is none)."""
    if not Path(path).exists():
        return []
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def append_ledger(path: Path, entry: dict) -> None:
    """Append one line to the ledger (created if missing); earlier lines are never rewritten."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        f.write(json.dumps(entry, sort_keys=True, separators=(",", ":")) + "\n")
        f.flush()
        os.fsync(f.fileno())


def scorings_of(entries: list[dict], model: str, split: str, recipe: str, suite_version: int | None = None) -> list[str]:
    """The invocations (oldest first) whose runs scored recipe version ``recipe`` of ``model`` on
    ``split`` (of the suite simulated by ``suite_version``, when given): each is one scoring of that
    version."""
    seen = [e["invocation"] for e in entries
            if e.get("model") == model and e.get("split") == split and e.get("recipe_hash") == recipe
            and (suite_version is None or suite_version_of(e) == suite_version)]
    return list(dict.fromkeys(seen))


def per_window_errors(figures: list[dict]) -> np.ndarray:
    """(2, seeds, windows): the per-window position and orientation errors of runs' records (or of
    their figures on a shifted sensor, or of floors), one row a seed, for :func:`paired_difference`."""
    return np.asarray([[f["errors"]["position_m"] for f in figures], [f["errors"]["orientation_deg"] for f in figures]])


def round_list(values, digits: int = 5) -> list[float]:
    """Floats rounded to ``digits`` significant digits, for compact records."""
    return [float(f"{float(v):.{digits}g}") for v in values]


def ranges(indices) -> list[list[int]]:
    """Sorted integer indices as [start, stop) runs, compactly.

    >>> ranges([1, 2, 3, 7, 9, 10])
    [[1, 4], [7, 8], [9, 11]]
    """
    out: list[list[int]] = []
    for i in sorted(int(v) for v in indices):
        if out and out[-1][1] == i:
            out[-1][1] = i + 1
        else:
            out.append([i, i + 1])
    return out


def from_ranges(runs: list[list[int]]) -> list[int]:
    """The inverse of :func:`ranges`."""
    return [i for start, stop in runs for i in range(start, stop)]


# ------------------------------------------------------------------------------ intervals
#: a block ends where the paired differences' autocorrelation falls below this
BLOCK_ACF = 0.1
BOOTSTRAP_REPLICATES = 2000


def block_length(differences, *, threshold: float = BLOCK_ACF) -> int:
    """The block length for a bootstrap of the series ``differences`` (n,): the first lag at which
    its sample autocorrelation falls below ``threshold``, at least 1 and at most n // 5.

    >>> block_length(np.random.default_rng(0).normal(size=400))
    1
    >>> block_length(np.repeat(np.random.default_rng(0).normal(size=40), 10)) >= 8
    True
    """
    x = np.asarray(differences, dtype=np.float64)
    n = len(x)
    x = x - x.mean()
    var = float(np.dot(x, x))
    most = max(1, n // 5)
    if var == 0 or n < 3:
        return 1
    for lag in range(1, most + 1):
        if float(np.dot(x[:-lag], x[lag:])) / var < threshold:
            return lag
    return most


def _block_indices(n: int, block: int, replicates: int, rng: np.random.Generator) -> np.ndarray:
    """(replicates, n) indices of a circular moving-block bootstrap: blocks of ``block``
    consecutive windows from random starts, wrapped around, cut to n."""
    blocks = -(-n // block)
    starts = rng.integers(0, n, size=(replicates, blocks))
    return ((starts[:, :, None] + np.arange(block)[None, None, :]) % n).reshape(replicates, -1)[:, :n]


def _medians(errors: np.ndarray, index: np.ndarray, seeds: np.ndarray) -> np.ndarray:
    """(R,): per replicate, the median over the drawn seeds of each seed's median error over the
    drawn windows; ``errors`` (S, n), ``index`` (R, n), ``seeds`` (R, S)."""
    per_seed = np.median(errors[:, index], axis=2)                  # (S, R)
    drawn = np.take_along_axis(per_seed.T, seeds, axis=1)           # (R, S)
    return np.median(drawn, axis=1)


def paired_difference(a: list, b: list, *, replicates: int = BOOTSTRAP_REPLICATES, seed: int = 0,
                      level: float = 0.95) -> dict:
    """The difference A - B of the mean over sequences of the median-over-seeds median error,
    with its ``level`` interval from a paired block bootstrap combined with the seeds.

    ``a``, ``b``: one array per sequence, (seeds, windows) per-window errors of the same windows
    (a floor is one "seed"). Each replicate draws, per sequence, the same blocks of windows for
    both methods (paired; :func:`block_length` of the seed-mean differences) and each method's
    seeds with replacement. Returns ``{"difference", "low", "high", "blocks": [block length per
    sequence]}``.

    >>> rng = np.random.default_rng(1)
    >>> base = rng.normal(size=(1, 300))
    >>> out = paired_difference([base + 1.0], [base])
    >>> out["difference"], out["low"], out["high"]
    (1.0, 1.0, 1.0)
    """
    rng = np.random.default_rng(seed)
    point = 0.0
    total = np.zeros(replicates)
    blocks = []
    for ea, eb in zip(a, b):
        ea, eb = np.atleast_2d(np.asarray(ea, dtype=np.float64)), np.atleast_2d(np.asarray(eb, dtype=np.float64))
        if ea.shape[1] != eb.shape[1]:
            raise ValueError(f"paired errors of {ea.shape[1]} and {eb.shape[1]} windows")
        n = ea.shape[1]
        block = block_length(ea.mean(0) - eb.mean(0))
        blocks.append(block)
        index = _block_indices(n, block, replicates, rng)
        seeds_a = rng.integers(0, len(ea), size=(replicates, len(ea)))
        seeds_b = rng.integers(0, len(eb), size=(replicates, len(eb)))
        total += _medians(ea, index, seeds_a) - _medians(eb, index, seeds_b)
        point += float(np.median(np.median(ea, axis=1)) - np.median(np.median(eb, axis=1)))
    k = len(blocks)
    tail = (1 - level) / 2
    low, high = np.quantile(total / k, [tail, 1 - tail])
    return {"difference": round(point / k, 10), "low": round(float(low), 10), "high": round(float(high), 10),
            "blocks": blocks}


def verdict(interval: dict) -> str:
    """"lower" when the interval of A - B lies below 0, "higher" above it, else "not distinguishable"."""
    if interval["high"] < 0:
        return "lower"
    if interval["low"] > 0:
        return "higher"
    return "not distinguishable"
