"""Smoke tests of the benchmarks on tiny sizes: they run and write well-formed rows (no timing
assertions: the machine is shared)."""

from __future__ import annotations

import math
import re
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import common  # noqa: E402
from benchmarks.common import Row  # noqa: E402


def _table_rows(markdown: str) -> list[list[str]]:
    """Cells of the rows of the first markdown table with the common header."""
    lines = [l for l in markdown.splitlines() if l.startswith("| ")]
    header = "| " + " | ".join(common.ROW_HEADER) + " |"
    start = lines.index(header)
    rows = []
    for line in lines[start + 1:]:
        cells = [c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]]
        if len(cells) != len(common.ROW_HEADER):
            break
        rows.append(cells)
    return rows


def _check_rows(rows: list[Row]) -> None:
    assert rows
    for r in rows:
        assert r.name and r.unit is not None
        assert r.value is None or (isinstance(r.value, float) and math.isfinite(r.value))
        if r.value is not None and r.baseline:
            assert r.ratio == pytest.approx(r.value / r.baseline)
        if r.baseline is not None:
            assert r.baseline_name


# ------------------------------------------------------------------------------------- common
def test_row_ratio_and_format():
    rows = common.finish_rows([Row("a | b", 2.0, "ms", 4.0, "base"), Row("c", None, "ms", None, "not yet")],
                              machine="2 cores, cpu, torch x", command="python -m benchmarks --only x")
    assert rows[0].ratio == 0.5
    table = common.format_rows(rows)
    cells = _table_rows(table)
    assert len(cells) == 2
    assert cells[0][0] == "a \\| b" and cells[0][1] == "2 ms" and cells[0][3] == "x0.5"
    assert cells[0][5] == "2 cores, cpu, torch x" and cells[0][6] == "`python -m benchmarks --only x`"
    assert cells[1][1] == "n/a" and cells[1][2] == "not yet"


def test_format_number():
    assert common.format_number(31_400_000) == "31.4 M"
    assert common.format_number(12_345) == "12.3 k"
    assert common.format_number(0.01234) == "0.0123"
    assert common.format_number(None) == "n/a"


def test_replace_section_keeps_the_others():
    doc = common.replace_section("# Benchmarks\n", "one", "first", title="One")
    doc = common.replace_section(doc, "two", "second", title="Two")
    doc = common.replace_section(doc, "one", "first again")
    assert "first again" in doc and "second" in doc and "first\n" not in doc
    assert doc.count("## One") == 1 and doc.index("## One") < doc.index("## Two")
    with pytest.raises(ValueError):
        common.replace_section(doc.replace("<!-- bench:two:end -->", ""), "two", "x")
    with pytest.raises(ValueError):
        common.replace_section(doc, "bad name", "x")


def test_write_section(tmp_path):
    path = tmp_path / "B.md"
    path.write_text("# Benchmarks\n\nhand-written intro\n")
    common.write_section(path, "x", "rows", title="X")
    common.write_section(path, "x", "new rows", title="X")
    text = path.read_text()
    assert "hand-written intro" in text and "new rows" in text and "rows\n<!--" not in text.replace("new rows", "")


def test_time_call_and_machine():
    calls = []
    timing = common.time_call(lambda: calls.append(1), repeats=3, warmup=2)
    assert len(calls) == 5 and len(timing.seconds) == 3 and timing.min_s <= timing.median_s <= timing.max_s
    with pytest.raises(ValueError):
        common.time_call(lambda: None, repeats=0)
    info = common.machine_info()
    assert info["cores"] >= 1 and info["cpu"] and info["torch"]
    assert info["numpy_simd"] is None or (isinstance(info["numpy_simd"], str) and info["numpy_simd"].strip())
    assert common.machine_label(info).startswith(f"{info['cores']} cores, ")


def test_command_line():
    assert common.command_line(["/x/benchmarks/__main__.py", "--only", "images"]) == "python -m benchmarks --only images"
    assert common.command_line(["/venv/bin/eventpose", "bench", "--quick"]) == "eventpose bench --quick"
    assert common.command_line(["/x/benchmarks/gpu.py", "--quick"]) == "python -m benchmarks.gpu --quick"


# ------------------------------------------------------------------------------------- images
def test_synthetic_events_are_clustered_and_valid():
    from benchmarks.bench_images import synthetic_events, synthetic_windows

    ev = synthetic_events(50_000, 1.0, chunk_events=10_000)
    assert len(ev) == 50_000 and np.all(np.diff(ev.t) >= 0) and ev.t[0] == 0 and ev.t[-1] == 1.0
    assert ev.x.max() < 240 and ev.y.max() < 180 and set(np.unique(ev.p)) == {-1, 1}
    windows = synthetic_windows(ev, 1.0)
    assert len(windows) == 200 and int(windows.num_events.sum()) == len(ev) - 1  # the event at t = 0
    # edges, not uniform noise: at the benchmark's density (about 1,700 events a window) a window's
    # events fall on far fewer distinct pixels than uniform random ones would (~1,640 of 43,200)
    dense = synthetic_events(170_000, 0.5)
    w = synthetic_windows(dense, 0.5)
    a, b = int(w.start[50]), int(w.stop[50])
    distinct = len(np.unique(dense.y[a:b].astype(np.int64) * 240 + dense.x[a:b]))
    uniform = 43_200 * (1 - (1 - 1 / 43_200) ** (b - a))
    assert distinct < 0.8 * uniform


def test_bench_images_rows_and_reference_agrees():
    from benchmarks.bench_images import CASES, bench_images

    rows = bench_images(40_000, 0.5, repeats=1, batch_windows=32)
    _check_rows(rows)
    assert [r.name for r in rows] == [f"event images: {n}" for n in CASES] + ["view rotation (augment, rotate_pixels)"]
    assert all(r.unit == "events/s" and r.value > 0 and r.baseline > 0 for r in rows)
    assert "target 30 M events/s" in rows[0].note and "the same pixels" in rows[-1].note
    assert len(bench_images(40_000, 0.5, repeats=1, cases=("event_counts",))) == 1  # a chosen case alone


# ------------------------------------------------------------------------------------ formats
@pytest.mark.slow
def test_bench_formats_quick_rows(tmp_path):
    """--quick: a speed row per format against its own library, then the peak-memory rows, in
    their own section."""
    for module in ("faery", "rosbags", "h5py"):
        pytest.importorskip(module)
    from benchmarks import run_benchmarks
    from benchmarks.bench_formats import FORMATS, MEMORY_FORMATS

    out = tmp_path / "B.md"
    rows = run_benchmarks(["formats"], quick=True, out=out, command="python -m benchmarks --only formats --quick")["formats"]
    _check_rows(rows)
    speed, memory = rows[:len(FORMATS)], rows[len(FORMATS):]
    assert [r.name for r in speed] == [f"read_events, {label}" for _, label, _ in FORMATS.values()]
    assert [r.baseline_name for r in speed] == [own for _, _, own in FORMATS.values()]
    assert all(r.unit == "events/s" and r.value > 0 and r.baseline > 0 and "errors" not in r.note for r in speed)
    assert "0.02 M events" in speed[0].note and "0.01 M events" in speed[4].note  # the bags are smaller
    assert [r.name for r in memory] == [f"{reader} peak RSS, {FORMATS[fmt][1]}" for fmt in MEMORY_FORMATS
                                        for reader in ("iter_event_chunks", "read_events")]
    assert all(r.unit == "MiB" and r.value > 0 and r.baseline == pytest.approx(50_000 * 13 / 2**20) for r in memory)
    assert all("error" not in r.note and "floor" in r.note for r in memory)
    cells = _table_rows(out.read_text()[out.read_text().index("<!-- bench:formats:start -->"):])
    assert len(cells) == len(rows) and "Quick run" in out.read_text()


# ------------------------------------------------------------------------------------- models
@pytest.mark.slow
def test_bench_models_rows():
    from benchmarks.bench_models import bench_models

    rows = bench_models(("posenet-compact",), repeats=1, train_steps=1, batched=2, threads=(1,),
                        train_batch={"posenet-compact": 2})
    _check_rows(rows)
    names = [r.name for r in rows]
    assert names == ["posenet-compact inference, batch 1, 1 thread", "posenet-compact inference, batch 2, 1 thread",
                     "posenet-compact inference, ONNX Runtime, batch 1, 1 thread",
                     "posenet-compact inference, ONNX Runtime, batch 2, 1 thread",
                     "posenet-compact training, batch 2, 1 thread"]
    assert rows[0].baseline == 5.0 and "P100" in rows[0].baseline_name and "poses/s" in rows[0].note
    # ONNX Runtime rows: against eager torch at the same batch, from the same run
    assert rows[2].baseline == rows[0].value and rows[3].baseline == rows[1].value
    assert rows[2].value > 0 and "export parity" in rows[2].note


@pytest.mark.slow
def test_bench_models_rows_of_a_point_model():
    from benchmarks.bench_models import bench_models

    rows = bench_models(("pep-tiny",), repeats=1, train_steps=1, batched=2, threads=(1,), train_batch={"pep-tiny": 2})
    _check_rows(rows)
    assert [r.name for r in rows][2:4] == ["pep-tiny inference, ONNX Runtime, batch 1, 1 thread",
                                           "pep-tiny inference, ONNX Runtime, batch 2, 1 thread"]
    assert "input 1024" in rows[0].note and "export parity" in rows[2].note
    assert "GFLOPs per pose" in rows[0].note


def test_forward_flops_counts_two_per_multiply_add():
    import torch

    from benchmarks.bench_models import forward_flops

    class Linear(torch.nn.Module):
        input_size = (4, 5)  # a (1, 1, 4, 5) image, flattened to 20 inputs
        model_args = {"in_channels": 1}

        def __init__(self):
            super().__init__()
            self.fc = torch.nn.Linear(20, 7, bias=False)

        def forward(self, x):
            return self.fc(x.flatten(1))

    model = Linear().train()
    assert forward_flops(model) == 2 * 20 * 7
    assert model.training  # left as it was


def test_bench_contention_rows():
    from benchmarks.bench_models import bench_contention

    rows = bench_contention(("posenet-compact",), repeats=1)
    _check_rows(rows)
    assert [r.baseline_name for r in rows] == ["1 thread, quiet machine", "1 thread, other core busy"]


@pytest.mark.slow
def test_bench_stream_rows():
    from benchmarks.bench_stream import bench_stream

    rows = bench_stream(duration_s=0.2, repeats=1, cases=(("posenet-compact", "torch"), ("posenet-compact", "onnx")))
    _check_rows(rows)
    assert [r.name for r in rows] == ["relocalize posenet-compact, torch, 1 thread, events.txt",
                                      "relocalize posenet-compact, ONNX Runtime, 1 thread, events.txt",
                                      "relocalize posenet-compact, ONNX Runtime vs torch"]
    assert all(r.unit == "windows/s" and r.value > 0 and r.baseline > 0 for r in rows)
    assert " windows of 5 ms" in rows[0].note and "real-time factor" in rows[0].note
    assert rows[2].baseline == rows[0].value


@pytest.mark.slow
def test_bench_shards_rows():
    from benchmarks.bench_shards import bench_shards

    rows = bench_shards(duration_s=0.3, processes=2, representations=("polarity",))
    _check_rows(rows)
    assert [r.unit for r in rows] == ["windows/s"] * 2 + ["images/s"] * 3
    assert all(r.value > 0 for r in rows) and rows[1].baseline == rows[0].value
    assert "MB/s" in rows[0].note and "2 processes" in rows[1].name


def test_busy_core_is_ended():
    import os

    with common.busy_core() as pid:
        os.kill(pid, 0)  # alive
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


# ----------------------------------------------------------------------------------- accuracy
@pytest.mark.slow
def test_accuracy_quick(tmp_path):
    """A quick plan end to end: a record per run (under the run folder: only the full plan's go
    into the committed results), a ledger line per test-suite scoring, the section from the records,
    and a second invocation that reuses every record and scores nothing."""
    import json

    from benchmarks import bench_accuracy as acc
    from benchmarks.evidence import ledger_entries

    plan = acc.reduce_plan(acc.QUICK, models=("splstm-compact",), duration_s=0.5)
    assert plan.name == "quick, reduced"
    summary = acc.run_accuracy(plan, tmp_path)
    assert len(summary["runs"]) == 2 and len(summary["sanity"]) == 2
    (record,) = (tmp_path / "results" / "test" / "runs" / "random" / "shapes_rotation" / "splstm-compact"
                 / "seed0").glob("*.json")
    stored = json.loads(record.read_text())
    assert stored["key"] == record.stem and len(stored["errors"]["position_m"]) == len(stored["test"])
    assert stored["suite"] == "test" and stored["config"]["seed"] == 0 and stored["modules"]
    # the predicted poses, window by window: the recorded errors are theirs against the labels
    from eventpose.data.windows import sequence_windows, window_labels
    from eventpose.geometry import quaternion_angle_deg
    from eventpose.io import read_sequence

    seq = read_sequence(tmp_path / "data" / "shapes_rotation")
    labels = window_labels(sequence_windows(seq), seq.poses).as_array()[stored["test"]]
    predicted = np.asarray(stored["predicted"])
    assert predicted.shape == (len(stored["test"]), 7)
    assert np.allclose(stored["labels"], labels, atol=1e-5)
    assert np.allclose(np.linalg.norm(predicted[:, :3] - labels[:, :3], axis=1), stored["errors"]["position_m"],
                       rtol=1e-3, atol=1e-4)
    assert np.allclose(quaternion_angle_deg(predicted[:, 3:], labels[:, 3:]), stored["errors"]["orientation_deg"],
                       atol=0.05)
    ledger = tmp_path / "results" / "ledger.jsonl"
    assert [e["key"] for e in ledger_entries(ledger)] == [r["key"] for r in summary["runs"]][::-1] or \
        sorted(e["key"] for e in ledger_entries(ledger)) == sorted(r["key"] for r in summary["runs"])
    selected = acc.select_records(plan, tmp_path / "results")
    assert not selected["missing"] and [r["key"] for r in selected["runs"]] == [r["key"] for r in summary["runs"]]
    text = acc.accuracy_section(selected, plan)
    for needed in ("Table I: random split, median errors", "Table II: novel split, mean errors", "nearest image",
                   "mean pose", "nearest training image", "Robustness (random split)", "Comparisons (random split)",
                   "test-suite ledger", "1 scoring, first", "invocation of", "cost per pose"):
        assert needed in text, needed
    rows = acc.accuracy_rows(selected, plan)
    _check_rows(rows)
    assert len(rows) == 4 and all(r.baseline_name == "nearest training image, same splits" for r in rows)
    # resuming reuses the records instead of training again, and scores nothing: the ledger stays
    again = acc.run_accuracy(plan, tmp_path)
    assert [r["key"] for r in again["runs"]] == [r["key"] for r in summary["runs"]]
    assert len(ledger_entries(ledger)) == 2


@pytest.mark.slow
def test_accuracy_in_worker_processes_matches_one_process(tmp_path):
    from benchmarks import bench_accuracy as acc

    plan = acc.reduce_plan(acc.QUICK, models=("splstm-compact",), duration_s=0.5)
    one = acc.run_accuracy(plan, tmp_path / "one")
    two = acc.run_accuracy(plan, tmp_path / "two", jobs=2)
    assert [(r["split"], r["sequence"]) for r in two["runs"]] == [(r["split"], r["sequence"]) for r in one["runs"]]
    for a, b in zip(one["runs"], two["runs"]):
        assert a["test"] == b["test"]
        assert b["median_position_m"] == pytest.approx(a["median_position_m"], rel=1e-4)
        assert b["median_orientation_deg"] == pytest.approx(a["median_orientation_deg"], rel=1e-4)


@pytest.mark.slow
def test_accuracy_floors_once_per_split_on_the_models_windows(tmp_path):
    """Two model seeds share split seed 0 and one set of floors, fitted on exactly the windows
    both trained on (here every 2nd); the tables carry the oracle, the ratio and the gap shares."""
    import json
    from dataclasses import replace

    from benchmarks import bench_accuracy as acc
    from benchmarks.evidence import from_ranges
    from eventpose.data.windows import sequence_windows, window_labels
    from eventpose.io import read_sequence
    from eventpose.training.train import run_split

    plan = acc.reduce_plan(acc.QUICK, models=("splstm-compact",), sequences=("shapes_6dof",), duration_s=0.5)
    plan = replace(plan, train_stride=2,
                   budgets={"splstm-compact": replace(plan.budgets["splstm-compact"], seeds=(0, 1))})
    summary = acc.run_accuracy(plan, tmp_path)
    (floors,) = summary["sanity"]  # one (split, sequence), not one per seed
    one, two = summary["runs"]
    assert (one["seed"], two["seed"]) == (0, 1) and one["config"]["split_seed"] == two["config"]["split_seed"] == 0
    assert one["train"] == two["train"] == floors["train"] and one["test"] == two["test"] == floors["test"]
    config = acc.run_config(plan, "splstm-compact", plan.budgets["splstm-compact"], 0, "novel")
    assert config.data.validation == "matched"
    seq = read_sequence(tmp_path / "data" / "shapes_6dof")
    windows = sequence_windows(seq)
    labels = window_labels(windows, seq.poses).as_array()
    unthinned = run_split(replace(config, data=replace(config.data, train_stride=1)), len(windows), poses=labels)
    assert from_ranges(floors["train"]) == run_split(config, len(windows), poses=labels).train.tolist() \
        == unthinned.train[::2].tolist()
    for part in ("test", "validation"):
        assert f"{part}_oracle_to_mean_orientation" in floors
    tables = acc.accuracy_tables(acc.select_records(plan, tmp_path / "results"), plan)
    for needed in ("oracle nearest pose (oracle: reads test labels)", "oracle / mean pose (median errors",
                   "share of the mean-pose-to-oracle gap closed", "splstm-compact ",
                   "validation as hard as the test?",
                   f"floors fitted on exactly the {floors['num_train']} windows every model trained on "
                   "(validation excluded; every 2nd training window)", "split seed 0"):
        assert needed in tables, needed
    moving = {"oracle_to_mean_position": floors["mean pose"]["median_position_m"] >= 0.05,
              "oracle_to_mean_orientation": floors["mean pose"]["median_orientation_deg"] >= 5.0}
    extrapolates = any(moving[k] and floors[k] > 0.25 for k in moving)
    assert ("this split tests extrapolation rather than relocalization" in tables) == extrapolates
    # a record of another protocol or recipe version is redone; on the test suite one whose key no
    # longer matches (other code) but whose recipe version, protocol and data do is not scored again
    task = ("novel", "shapes_6dof", "splstm-compact", 0)
    assert acc._done(plan, tmp_path, task) is not None
    assert acc._done(replace(plan, train_stride=3), tmp_path, task) is None
    assert acc._done(replace(plan, max_test_windows=10), tmp_path, task) is None
    (path,) = (tmp_path / "results" / "test" / "runs" / "novel" / "shapes_6dof" / "splstm-compact" / "seed0").glob("*.json")
    stored = json.loads(path.read_text())
    path.write_text(json.dumps({**stored, "key": "0" * 16}))
    assert acc._done(plan, tmp_path, task)["key"] == "0" * 16
    path.write_text(json.dumps({**stored, "key": "0" * 16, "recipe_hash": "0" * 16}))
    assert acc._done(plan, tmp_path, task) is None


def test_estimate_seconds_falls_with_thinning():
    from dataclasses import replace

    from benchmarks import bench_accuracy as acc

    rates = {m: 100.0 for m in acc.FULL.budgets}
    ms = {m: 10.0 for m in acc.FULL.budgets}
    full = acc.estimate_seconds(acc.FULL, rates, ms)
    assert acc.estimate_seconds(replace(acc.FULL, train_stride=2 * acc.FULL.train_stride), rates, ms) < full
    assert acc.estimate_seconds(replace(acc.FULL, max_train_images=50), rates, ms) < full


def test_reduce_plan_errors():
    from benchmarks import bench_accuracy as acc

    with pytest.raises(ValueError):
        acc.reduce_plan(acc.FULL, models=("nope",))
    with pytest.raises(ValueError):
        acc.reduce_plan(acc.FULL, sequences=("nope",))
    assert acc.reduce_plan(acc.FULL) == acc.FULL
    reduced = acc.reduce_plan(acc.FULL, sequences=("shapes_rotation",), num_seeds=1)
    assert reduced.experiments() == [("random", "shapes_rotation"), ("novel", "shapes_rotation")]
    assert all(len(b.seeds) == 1 for b in reduced.budgets.values())
    novel = acc.reduce_plan(acc.FULL, models=("pep-compact",), splits=("novel",))
    assert novel.experiments() == [("novel", s) for s in acc.FULL.novel_sequences] and "reduced" in novel.name
    assert novel.budgets["pep-compact"].novel_epochs == 4 and "points-novel.toml for 4 epochs" in novel.describe()
    with pytest.raises(ValueError, match="splits are random and novel"):
        acc.reduce_plan(acc.FULL, splits=("test",))


def test_estimate_seconds_grows_with_the_plan():
    from benchmarks import bench_accuracy as acc

    rates = {m: 100.0 for m in acc.FULL.budgets}
    ms = {m: 10.0 for m in acc.FULL.budgets}
    small = acc.reduce_plan(acc.FULL, sequences=("shapes_rotation",))
    assert 0 < acc.estimate_seconds(small, rates, ms) < acc.estimate_seconds(acc.FULL, rates, ms)


# ------------------------------------------------------------------------- runner and the CLI
@pytest.mark.slow
def test_run_benchmarks_writes_its_section_only(tmp_path):
    from benchmarks import run_benchmarks

    out = tmp_path / "BENCHMARKS.md"
    out.write_text("# Benchmarks\n\n<!-- bench:other:start -->\nsomeone else's rows\n<!-- bench:other:end -->\n")
    results = run_benchmarks(["images"], quick=True, out=out, command="python -m benchmarks --only images --quick")
    text = out.read_text()
    assert "someone else's rows" in text and "<!-- bench:images:start -->" in text and "Quick run" in text
    section = text[text.index("<!-- bench:images:start -->"):]
    cells = _table_rows(section)
    assert len(cells) == len(results["images"]) == 6
    assert all(c[6] == "`python -m benchmarks --only images --quick`" and "cores" in c[5] for c in cells)
    with pytest.raises(ValueError):
        run_benchmarks(["nope"], quick=True, out=None)


def test_cli_bench(tmp_path, capsys):
    from eventpose.cli import main

    out = tmp_path / "B.md"
    assert main(["bench", "--only", "images", "--quick", "--out", str(out)]) == 0
    assert "<!-- bench:images:end -->" in out.read_text()
    assert "event images: polarity_codes" in capsys.readouterr().out


# ----------------------------------------------------------------------------------------- gpu
@pytest.mark.slow
def test_gpu_script_quick_on_cpu(tmp_path, monkeypatch):
    """Every part of the prepared GPU run, tiny, on this CPU: its rows, the file they are written
    to, and their merge into a markdown section (the CUDA-only parts say they were skipped)."""
    import json

    import torch

    from benchmarks import gpu

    monkeypatch.delenv("OUT", raising=False)
    before = torch.get_num_threads()
    path = tmp_path / "gpu.json"
    try:
        assert gpu.main(["--quick", "--device", "cpu", "--train-seconds", "0.1", "--repeats", "2", "--threads", "1",
                         "--families", "splstm-compact,pep-tiny", "--json", str(path)]) == 0
    finally:
        torch.set_num_threads(before)
    saved = json.loads(path.read_text())
    assert saved["complete"] and saved["quick"]
    rows = [Row(**d) for d in saved["rows"]]
    _check_rows(rows)
    named = {r.name: r for r in rows}
    assert not [r.name for r in rows if r.note.startswith(("failed", "PROBLEM"))]
    for family in ("splstm-compact", "pep-tiny"):  # the LSTMs ran in float32 under bf16 autocast
        assert named[f"{family} layer dtypes under bf16 autocast"].extra["dtypes"]["lstm"] == ["float32"]
        assert named[f"{family} resume after epoch 1 against 2 epochs, deterministic"].value == 0.0
        assert named[f"{family} DistributedDataParallel, torchrun standalone, 1 process"].note.startswith("ok")
        assert named[f"{family} training epoch: compile and the GPU options"].note == \
            "skipped: compile = true needs CUDA"
    assert "lstm float32" in named["splstm-compact training epoch: amp, channels_last"].note
    assert named["pep-tiny training: channels_last"].note.startswith("ok: refused")
    latency = named["splstm-vgg16 inference latency, batch 1, fp32"]
    assert latency.baseline == 5.0 and "lstm float32" in latency.note
    bf16 = named["splstm-vgg16 training throughput, batch 2, bf16 autocast"]
    assert bf16.baseline_name == "fp32, same batch"
    # the JSON of a run merges into a markdown section
    out = tmp_path / "B.md"
    assert gpu.main(["--merge", str(path), "--out", str(out)]) == 0
    assert len(_table_rows(out.read_text())) == len(rows)


@pytest.mark.slow
def test_a_failing_gpu_part_leaves_a_failure_row_and_the_run_goes_on(tmp_path, monkeypatch):
    """An out-of-memory error in one part: its row says so, the other parts still run, and the
    file holds every row the moment each is made."""
    import json

    from benchmarks import gpu

    real = gpu.family_dtypes
    on_disk = []

    def family_dtypes(family, device, quick):
        on_disk.append(len(json.loads((tmp_path / "gpu.json").read_text())["rows"]) if on_disk else 0)
        if family == "posenet":
            raise RuntimeError("CUDA out of memory. Tried to allocate 2.00 GiB")
        return real(family, device, quick)

    monkeypatch.setattr(gpu, "family_dtypes", family_dtypes)
    rows = gpu.bench_gpu(device="cpu", quick=True, parts=("dtypes",), families=("splstm-compact", "posenet",
                                                                                  "pep-tiny"),
                         json_path=tmp_path / "gpu.json", budget_s=600)
    assert [r.note.split(":")[0] for r in rows] == ["ok", "failed", "ok"]
    assert rows[1].note == "failed: RuntimeError: CUDA out of memory. Tried to allocate 2.00 GiB"
    assert on_disk == [0, 1, 2]  # each row was in the file before the next part started
    saved = json.loads((tmp_path / "gpu.json").read_text())
    assert saved["complete"] and [d["name"] for d in saved["rows"]] == [r.name for r in rows]
    # a part that would start past the budget leaves a skipped row instead
    skipped = gpu.bench_gpu(device="cpu", quick=True, parts=("dtypes",), families=("pep-tiny",), budget_s=1)
    assert skipped[0].value is None and skipped[0].note.startswith("skipped: it needs 10 s")


@pytest.mark.slow
def test_a_killed_gpu_run_keeps_the_rows_it_had_written(tmp_path):
    """The run killed in the middle of a part (as ``timeout`` or the slot's end kills it): the
    rows before it are in gpu.json, which says the run did not complete, and they merge."""
    import json
    import os
    import signal
    import subprocess
    import time

    path = tmp_path / "gpu.json"
    script = ("import time, benchmarks.gpu as g\n"
              "g.inference = lambda *a, **k: time.sleep(600)\n"  # the latency part never ends
              f"g.main(['--quick', '--device', 'cpu', '--threads', '1', '--parts', 'dtypes,latency', "
              f"'--families', 'splstm-compact', '--json', {str(path)!r}])\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), str(ROOT)]), "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-c", script], env=env, cwd=ROOT, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not path.exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
        assert path.exists(), proc.stderr.read() if proc.poll() is not None else "no gpu.json after 120 s"
        time.sleep(0.5)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    saved = json.loads(path.read_text())
    assert not saved["complete"]
    assert [d["name"] for d in saved["rows"]] == ["splstm-compact layer dtypes under bf16 autocast"]
    from benchmarks import gpu

    out = tmp_path / "B.md"
    assert gpu.main(["--merge", str(path), "--out", str(out)]) == 0
    assert "The run stopped before its end" in out.read_text() and len(_table_rows(out.read_text())) == 1


def test_cli_bench_without_a_checkout(monkeypatch, capsys):
    from eventpose import cli
    from eventpose.workflows import bench

    monkeypatch.setattr(bench, "source_checkout", lambda: None)
    assert cli.main(["bench", "--quick"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("eventpose: error: ") and "source checkout" in err[0]


@pytest.mark.slow
def test_motion_bench_holds_the_suite_against_the_real_recordings():
    from benchmarks.bench_motion import REAL, bench_motion, suite_statistics
    from eventpose.evaluation.motion import motion_statistics
    from eventpose.simulate import simulate_sequence
    from eventpose.simulate.sequence import suite_seed

    rows, table = bench_motion(20.0, names=("shapes_rotation",))
    assert "| real shapes_rotation (60 s) |" in table and "| suite shapes_rotation (rotation), seed 1 |" in table
    assert rows and all(r.baseline_name == "real shapes_rotation" for r in rows)
    median = next(r for r in rows if r.name.endswith("angle to mean deg median"))
    assert median.baseline == REAL["shapes_rotation"]["angle_to_mean_deg"][0]
    assert median.note.startswith("within")
    # the statistics are those of the ground truth the suite writes
    seq = simulate_sequence("shapes", "rotation", 0.2, suite_seed(0, "shapes_rotation"), scene_seed=0,
                            width=24, height=18)
    assert seq.poses is not None
    from_bench = suite_statistics(0.2, names=("shapes_rotation",))["shapes_rotation"]
    assert from_bench == motion_statistics(seq.poses)


@pytest.mark.slow
def test_accuracy_novel_recipe_and_floors_on_the_union(tmp_path):
    """A budget with novel_recipe trains the novel split with configs/novel.toml as it stands; the
    floors are fitted on the union of the models' windows (the coarser stride's are a subset), the
    tables say so, and each model's convergence is stated."""
    from dataclasses import replace

    from benchmarks import bench_accuracy as acc
    from benchmarks.evidence import from_ranges
    from eventpose.config import load_config

    plan = acc.reduce_plan(acc.QUICK, models=("splstm-compact", "posenet-compact"), sequences=("shapes_6dof",),
                           duration_s=0.5)
    recipe = load_config("novel")
    plan = replace(plan, train_stride=2 * recipe.data.train_stride, budgets={
        "splstm-compact": replace(plan.budgets["splstm-compact"], novel_recipe=True),
        "posenet-compact": plan.budgets["posenet-compact"]})
    summary = acc.run_accuracy(plan, tmp_path)
    (floors,) = summary["sanity"]
    ours, ablation = summary["runs"]
    assert (ours["model"], ours["recipe"], ablation["recipe"]) == ("splstm-compact", "novel", "random")
    stride = {r["model"]: r["config"]["data"]["train_stride"] for r in (ours, ablation)}
    assert (ours["epochs"], stride["splstm-compact"]) == (recipe.optim.epochs, recipe.data.train_stride)
    assert stride["posenet-compact"] == plan.train_stride and ablation["num_train"] < ours["num_train"]
    assert set(from_ranges(ablation["train"])) <= set(from_ranges(ours["train"])) and floors["train"] == ours["train"]
    assert len(ours["val_scores"]) == recipe.optim.epochs  # stored to 5 digits, its late gain from the full ones
    assert ours["late_gain"] == pytest.approx(acc.late_gain(ours["val_scores"]), abs=1e-3)
    tables = acc.accuracy_tables(summary, plan)
    for needed in ("the union of their windows", "a model with a coarser stride trained on a subset",
                   "convergence, splstm-compact:", "convergence, posenet-compact: not measured", "configs/novel.toml"):
        assert needed in tables + summary["plan_text"], needed
    assert acc._done(plan, tmp_path, ("novel", "shapes_6dof", "splstm-compact", 0)) is not None
    plain = replace(plan, budgets={**plan.budgets, "splstm-compact": replace(plan.budgets["splstm-compact"],
                                                                             novel_recipe=False)})
    assert acc._done(plain, tmp_path, ("novel", "shapes_6dof", "splstm-compact", 0)) is None


@pytest.mark.slow
def test_accuracy_point_models_take_their_recipes(tmp_path):
    """A point model trains the random split with configs/points.toml under the plan's budget and
    the novel split with configs/points-novel.toml as it stands; the tables hold it against
    splstm-compact."""
    from dataclasses import replace

    from benchmarks import bench_accuracy as acc

    plan = acc.reduce_plan(acc.QUICK, models=("splstm-compact",), duration_s=0.5)
    plan = replace(plan, budgets={**plan.budgets, "pep-tiny": acc.Budget(1, 8, novel_recipe=True)})
    summary = acc.run_accuracy(plan, tmp_path)
    recipes = {(r["model"], r["split"]): (r["recipe"], r["epochs"]) for r in summary["runs"]}
    assert recipes[("pep-tiny", "random")] == ("points", 1)
    assert recipes[("pep-tiny", "novel")][0] == "points-novel" and recipes[("splstm-compact", "novel")][0] == "random"
    tables = acc.accuracy_tables(summary, plan)
    assert tables.count("- pep-tiny : splstm-compact (average median errors)") == 2
    assert "configs/points-novel.toml" in summary["plan_text"]


def test_verdict_says_by_how_much_a_floor_was_missed():
    from benchmarks import bench_accuracy as acc

    def cell(p, o):
        values = {"median_position_m": p, "median_orientation_deg": o}
        return acc.Cell(values, values, values, 1)

    cells = {("novel", "a", "m"): cell(0.10, 4.05), ("novel", "a", "mean pose"): cell(0.20, 3.14),
             ("novel", "b", "m"): cell(0.30, 1.0), ("novel", "b", "mean pose"): cell(0.20, 2.0)}
    assert acc._misses(cells, "novel", "a", "m", "mean pose") == "orientation 4.05° against 3.14° (x1.29)"
    assert acc._misses(cells, "novel", "b", "m", "mean pose") == "position 0.300 m against 0.200 m (x1.50)"
    assert not acc._beats(cells, "novel", "a", "m", "mean pose")


@pytest.mark.slow
def test_accuracy_refuses_a_suite_of_another_simulator_version(tmp_path):
    import json

    from benchmarks import bench_accuracy as acc

    plan = acc.reduce_plan(acc.QUICK, models=("splstm-compact",), sequences=("shapes_6dof",), duration_s=0.2)
    plan = acc.replace(plan, budgets={"splstm-compact": acc.Budget(1, 8)})
    acc.run_accuracy(plan, tmp_path)  # simulates and stamps the suite
    stamp = tmp_path / "data" / "shapes_6dof" / "simulation.json"
    old = json.loads(stamp.read_text())
    stamp.write_text(json.dumps({**old, "generator_version": old["generator_version"] - 1}))
    with pytest.raises(RuntimeError, match="simulated by version"):
        acc.run_accuracy(plan, tmp_path)
    stamp.unlink()  # a folder from before the stamps is version 1
    with pytest.raises(RuntimeError, match="version 1 of the simulator"):
        acc.run_accuracy(plan, tmp_path)


def test_the_accuracy_benchs_workers_end_when_their_parent_is_killed(tmp_path):
    """The accuracy bench's worker pool (its initializer, as ``_run_tasks`` starts it): a worker
    in the middle of a task ends soon after its parent is killed, instead of training on."""
    import os
    import signal
    import subprocess
    import time

    script = tmp_path / "parent.py"
    script.write_text(
        "import os, time, multiprocessing\n"
        "from concurrent.futures import ProcessPoolExecutor\n"
        "from benchmarks.bench_accuracy import exit_with_parent\n"
        "if __name__ == '__main__':\n"
        "    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context('spawn'),\n"
        "                             initializer=exit_with_parent, initargs=(os.getpid(), 0.1)) as pool:\n"
        "        print(pool.submit(os.getpid).result(), flush=True)\n"
        "        pool.submit(time.sleep, 300)\n"
        "        time.sleep(300)\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), str(ROOT)]), "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, str(script)], env=env, cwd=ROOT, stdout=subprocess.PIPE, text=True)
    worker = None
    try:
        worker = int(proc.stdout.readline())

        def alive(pid):
            try:
                state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
            except FileNotFoundError:
                return False
            return state not in ("Z", "X")  # a zombie has ended; its new parent may not reap it

        time.sleep(1.0)
        assert alive(worker), "the worker ended before its parent was killed"
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        deadline = time.monotonic() + 30
        while alive(worker) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not alive(worker), "the worker still runs 30 s after its parent was killed"
    finally:
        proc.kill()
        proc.wait()
        if worker is not None:
            try:
                os.kill(worker, signal.SIGKILL)
            except ProcessLookupError:
                pass


def test_every_accuracy_lever_flag_counts():
    """``--accuracy-lever A --accuracy-lever B`` tries both (argparse's default would keep B
    alone, silently: a run recorded under a lever it was not asked for)."""
    from benchmarks.__main__ import build_parser

    args = build_parser().parse_args(["--accuracy-lever", 'data.validation="matched-speed"',
                                      "--accuracy-lever", "data.speed_min=0.5", "data.speed_max=2.0"])
    assert args.accuracy_lever == ['data.validation="matched-speed"', "data.speed_min=0.5", "data.speed_max=2.0"]
    assert build_parser().parse_args([]).accuracy_lever is None
