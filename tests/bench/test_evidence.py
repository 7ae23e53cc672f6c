"""The evidence protocol: content hashes and reuse, the ledger and the first-scoring rule, the
paired block bootstrap, and the accuracy section rebuilt from committed records alone."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from benchmarks import bench_accuracy as acc
from benchmarks.evidence import (
    append_ledger,
    block_length,
    content_hash,
    ledger_entries,
    paired_difference,
    scorings_of,
    source_digest,
    verdict,
)
from eventpose.config import load_config

#: records of a quick plan (two models, 0.5 s sequences, the test suite's seed), committed with the
#: section they make. After a change to the recipes or the tables, rebuild both with:
#:   python -m benchmarks --only accuracy --quick --accuracy-models splstm-compact posenet-compact \
#:       --accuracy-duration 0.5 --accuracy-out /tmp/q --out /tmp/q/B.md
#:   then copy /tmp/q/results to FIXTURE/results and run this file with EVENTPOSE_REGENERATE=1
FIXTURE = Path(__file__).parent / "fixtures" / "accuracy"
#: (the image models' random split on configs/baseline.toml, the random recipe when it was scored)
FIXTURE_PLAN = replace(acc.reduce_plan(acc.QUICK, models=("splstm-compact", "posenet-compact"), duration_s=0.5),
                       random_recipe="baseline")
#: the simulator version the fixture's suite was simulated with (its records' stamps)
FIXTURE_VERSION = 2


# ------------------------------------------------------------------------------ hashes
def test_a_recipe_comment_changes_nothing_and_a_value_changes_the_version(tmp_path):
    from eventpose.config import load_config

    base = 'split = "random"\n[optim]\nepochs = 3\n'
    (tmp_path / "a.toml").write_text(base)
    (tmp_path / "b.toml").write_text("# a comment the reader added\n" + base.replace("epochs = 3", "epochs = 3  # why"))
    (tmp_path / "c.toml").write_text(base.replace("epochs = 3", "epochs = 4"))
    a, b, c = (acc.recipe_hash(load_config(str(tmp_path / f"{n}.toml"))) for n in "abc")
    assert a == b != c
    # the model seed is not part of the recipe version; a run's key holds it
    seeded = load_config(str(tmp_path / "a.toml"), ["seed=5"])
    assert acc.recipe_hash(seeded) == a
    assert acc.run_key(seeded, {}, {}, "code") != acc.run_key(load_config(str(tmp_path / "a.toml")), {}, {}, "code")


def test_the_code_hash_ignores_docstrings_and_comments_not_code(tmp_path):
    path = tmp_path / "m.py"
    path.write_text('"""Module."""\n\ndef f(x):\n    """Doc."""\n    return x + 1  # add one\n')
    first = source_digest(path)
    path.write_text('"""Another module text."""\n\n# a new comment\ndef f(x):\n    """Other doc."""\n    return x + 1\n')
    assert source_digest(path) == first
    path.write_text('"""Module."""\n\ndef f(x):\n    """Doc."""\n    return x + 2\n')
    assert source_digest(path) != first
    assert content_hash({"a": 1, "b": [1, 2]}) == content_hash({"b": [1, 2], "a": 1}) != content_hash({"a": 2})


# ------------------------------------------------------------------------------ bootstrap
def test_the_bootstrap_gives_an_exact_shift_exactly():
    base = np.random.default_rng(0).normal(size=(1, 300))
    out = paired_difference([base + 0.5], [base])
    assert (out["difference"], out["low"], out["high"]) == (0.5, 0.5, 0.5) and verdict(out) == "higher"


def test_the_bootstrap_covers_no_difference_with_the_width_of_the_median():
    """Two methods with independent errors from one distribution: the interval holds 0 and is as
    wide as the median's sampling spread says (sd of a median of n normals ~ 1.2533 / sqrt(n); of
    a difference of two, sqrt 2 times that: a 95 % half-width of about 0.2 at n = 300)."""
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(1, 300)), rng.normal(size=(1, 300))
    out = paired_difference([a], [b])
    assert out["low"] < 0 < out["high"] and verdict(out) == "not distinguishable"
    assert 0.12 < (out["high"] - out["low"]) / 2 < 0.3
    assert out["blocks"] == [1]


def test_autocorrelated_errors_get_long_blocks_and_wider_intervals():
    """Errors constant over runs of 15 windows hold a third as much information as independent
    ones: the block length follows, and the interval is wider than one that ignores it."""
    rng = np.random.default_rng(4)
    a = np.repeat(rng.normal(size=(1, 20)), 15, axis=1)
    b = np.repeat(rng.normal(size=(1, 20)), 15, axis=1)
    out = paired_difference([a], [b])
    assert block_length(a[0] - b[0]) >= 10 and out["blocks"][0] >= 10
    iid = paired_difference([rng.normal(size=(1, 300))], [rng.normal(size=(1, 300))])
    assert out["high"] - out["low"] > 1.5 * (iid["high"] - iid["low"])


def test_the_bootstrap_resamples_seeds():
    """Two seeds far apart: the interval spans their spread, not just the windows'."""
    rng = np.random.default_rng(5)
    windows = rng.normal(scale=0.01, size=300)
    a = np.stack([windows + 1.0, windows + 3.0])       # seeds at 1 and 3: median over seeds 2
    out = paired_difference([a], [windows[None]])
    assert out["difference"] == pytest.approx(2.0, abs=0.01)
    assert out["low"] < 1.2 and out["high"] > 2.8
    with pytest.raises(ValueError, match="paired errors"):
        paired_difference([a], [windows[None, :10]])


# ------------------------------------------------------------------------------ ledger and records
def test_the_ledger_appends_and_counts_scorings_per_recipe_version(tmp_path):
    path = tmp_path / "ledger.jsonl"
    line = {"invocation": "one", "model": "m", "split": "novel", "recipe_hash": "v1"}
    append_ledger(path, line)
    append_ledger(path, {**line, "seed": 1})             # the same invocation: one scoring
    append_ledger(path, {**line, "invocation": "two"})
    append_ledger(path, {**line, "invocation": "three", "recipe_hash": "v2"})
    assert len(ledger_entries(path)) == 4
    assert scorings_of(ledger_entries(path), "m", "novel", "v1") == ["one", "two"]
    assert scorings_of(ledger_entries(path), "m", "random", "v1") == []


def test_from_results_rebuilds_the_committed_section_byte_for_byte():
    summary = acc.select_records(FIXTURE_PLAN, FIXTURE / "results", suite_version=FIXTURE_VERSION)
    assert not summary["missing"], "the fixture's records are of other recipe versions: rebuild it (see FIXTURE)"
    text = acc.accuracy_section(summary, FIXTURE_PLAN)
    expected = FIXTURE / "section.md"
    if __import__("os").environ.get("EVENTPOSE_REGENERATE"):
        expected.write_text(text)
    assert text == expected.read_text()


def test_the_tables_quote_a_recipe_versions_first_scoring(tmp_path):
    """A later scoring of the same recipe version (another invocation: a rerun after a code change)
    adds a record and a ledger line; the tables keep the first figures and count two scorings. A
    changed recipe value selects nothing of the old records."""
    results = tmp_path / "results"
    shutil.copytree(FIXTURE / "results", results)
    first = acc.select_records(FIXTURE_PLAN, results, suite_version=FIXTURE_VERSION)
    record = next(r for r in first["runs"] if r["model"] == "splstm-compact" and r["split"] == "novel")
    folder = next((results / "test" / "runs" / "novel").rglob(f"{record['key']}.json")).parent
    later = {**record, "key": "f" * 16, "scored_at": "2099-01-01 00:00 UTC", "median_orientation_deg": 0.001}
    (folder / f"{later['key']}.json").write_text(json.dumps(later))
    append_ledger(results / "ledger.jsonl", {"invocation": "a later one", "model": "splstm-compact", "split": "novel",
                                              "recipe_hash": record["recipe_hash"], "key": later["key"]})
    again = acc.select_records(FIXTURE_PLAN, results, suite_version=FIXTURE_VERSION)
    chosen = next(r for r in again["runs"] if r["model"] == "splstm-compact" and r["split"] == "novel")
    assert chosen["key"] == record["key"] and chosen["median_orientation_deg"] == record["median_orientation_deg"]
    text = acc.accuracy_section(again, FIXTURE_PLAN)
    assert f"splstm-compact {record['recipe_hash'][:8]} (2 scorings" in text
    changed = replace(FIXTURE_PLAN, budgets={**FIXTURE_PLAN.budgets,
                                             "splstm-compact": replace(FIXTURE_PLAN.budgets["splstm-compact"], epochs=2)})
    missing = acc.select_records(changed, results, suite_version=FIXTURE_VERSION)["missing"]
    assert sorted(t[2] for t in missing) == ["splstm-compact", "splstm-compact"]


def test_a_new_simulator_version_is_a_new_suite(tmp_path):
    """Records of the suite simulated by another version of the simulator are not selected (its
    tables start empty, all runs missing), and a ledger line counts as a scoring of its own
    version only; a line from before lines carried the version is of version 2."""
    from benchmarks.evidence import suite_version_of

    results = tmp_path / "results"
    shutil.copytree(FIXTURE / "results", results)
    other = acc.select_records(FIXTURE_PLAN, results, suite_version=FIXTURE_VERSION + 1)
    assert not other["runs"] and not other["sanity"] and other["suite_version"] == FIXTURE_VERSION + 1
    assert len(other["missing"]) == len(acc.select_records(FIXTURE_PLAN, results,
                                                           suite_version=FIXTURE_VERSION)["runs"])
    record = acc.select_records(FIXTURE_PLAN, results, suite_version=FIXTURE_VERSION)["runs"][0]
    assert suite_version_of(record) == FIXTURE_VERSION == record["data"]["stamp"]["generator_version"]
    line = {"invocation": "one", "model": "m", "split": "novel", "recipe_hash": "v1"}
    entries = [line, {**line, "invocation": "two", "suite_version": 3}]
    assert suite_version_of(line) == 2
    assert scorings_of(entries, "m", "novel", "v1", 2) == ["one"]
    assert scorings_of(entries, "m", "novel", "v1", 3) == ["two"]
    assert scorings_of(entries, "m", "novel", "v1") == ["one", "two"]
    text = acc.accuracy_section(acc.select_records(FIXTURE_PLAN, results, suite_version=FIXTURE_VERSION), FIXTURE_PLAN)
    assert f"simulator version {FIXTURE_VERSION})" in text


@pytest.mark.slow
def test_the_dev_suite_is_scored_on_its_validation_parts_and_kept_out_of_the_ledger(tmp_path):
    """The dev suite (seed 0) scores each run and its floors on the validation part, never the
    test part, keeps its records in the run folder, and writes no ledger line."""
    from eventpose.io import read_sequence
    from eventpose.simulate import simulation_stamp

    plan = acc.reduce_plan(acc.QUICK, models=("splstm-compact",), splits=("novel",), duration_s=0.5)
    summary = acc.run_accuracy(plan, tmp_path, suite="dev")
    (run,) = summary["runs"]
    (floors,) = summary["sanity"]
    assert simulation_stamp(tmp_path / "data" / "shapes_6dof")["scene_seed"] == acc.SUITE_SEEDS["dev"]
    from eventpose.runs.checkpoint import load_checkpoint

    split = load_checkpoint(tmp_path / "runs" / "novel" / "shapes_6dof" / "splstm-compact" / "seed0").sequences[0].split
    assert run["test"] == floors["test"] == split.val.tolist() and not set(run["test"]) & set(split.test.tolist())
    assert run["protocol"]["scored_part"] == "val" and split.validation == "matched"
    assert list((tmp_path / "results" / "dev" / "runs").rglob("*.json"))
    assert not (tmp_path / "results" / "ledger.jsonl").exists()
    assert read_sequence(tmp_path / "data" / "shapes_6dof").name == "shapes_6dof"
    with pytest.raises(RuntimeError, match="suite seed"):
        acc.run_accuracy(plan, tmp_path, suite="test")  # the dev suite's sequences are not the test suite's


@pytest.mark.slow
def test_novel_runs_are_also_scored_on_the_shifted_sensors(tmp_path):
    """With sensor shifts, the novel split's sequences are also simulated with each shifted sensor
    (the same ground truth), every novel run is scored on their windows too (its record holds the
    figures and the per-window errors), the tables carry the sensor-shift table, and a second
    invocation reuses the records."""
    from eventpose.io import read_sequence

    base = acc.reduce_plan(acc.QUICK, models=("splstm-compact",), splits=("novel",), duration_s=0.5)
    variant = replace(base.budgets["splstm-compact"], model="splstm-compact", train_sensor="sensitive")
    plan = replace(base, sensor_shifts=("sensitive",),
                   budgets={**base.budgets, "splstm-compact@sensitive": variant})
    summary = acc.run_accuracy(plan, tmp_path, suite="dev")
    run, other_run = sorted(summary["runs"], key=lambda r: r["model"])
    # the variant trained on the shifted sensor's sequence (its record says so) and was scored on the suite's
    assert other_run["model"] == "splstm-compact@sensitive" and other_run["config"]["model"]["name"] == "splstm-compact"
    assert other_run["protocol"]["train_sensor"] == "sensitive" and "train_data" in other_run
    assert other_run["data"] == run["data"] and other_run["test"] == run["test"]
    assert other_run["recipe_hash"] == run["recipe_hash"] and other_run["key"] != run["key"]
    shifted = run["sensor_shifts"]["sensitive"]
    assert len(shifted["errors"]["orientation_deg"]) == len(run["errors"]["orientation_deg"]) == len(run["test"])
    assert shifted["median_orientation_deg"] == pytest.approx(float(np.median(shifted["errors"]["orientation_deg"])),
                                                              rel=1e-3)
    name = run["sequence"]
    main, other = read_sequence(tmp_path / "data" / name), read_sequence(tmp_path / "data-sensitive" / name)
    assert np.array_equal(main.poses.t, other.poses.t) and len(other.events) != len(main.events)
    tables = acc.accuracy_tables(acc.select_records(plan, tmp_path / "results", "dev"), plan)
    assert "**Sensor shift (novel split)**" in tables and "| splstm-compact | sensitive |" in tables
    assert "| splstm-compact@sensitive | sensitive (trained on) |" in tables
    again = acc.run_accuracy(plan, tmp_path, suite="dev")
    assert sorted((r["key"], r["scored_at"]) for r in again["runs"]) == sorted(
        (r["key"], r["scored_at"]) for r in summary["runs"])
    with pytest.raises(ValueError, match="must simulate it"):
        acc.run_accuracy(replace(plan, sensor_shifts=()), tmp_path, suite="dev")


def test_the_shifted_sensors():
    """The version 2 pixel is the earlier simulator's (symmetric 0.6 thresholds, 3 ms, ideal
    pinhole f = 200 px at 240 px); the sensitive one lowers the default's thresholds."""
    from eventpose.simulate.esim import EventSimulatorConfig

    v2, pinhole = acc.shifted_sensor("v2-sensor", 240, 180)
    assert (v2.contrast_threshold_pos, v2.contrast_threshold_neg, v2.refractory_s) == (0.6, 0.6, 3e-3)
    assert v2.hot_pixel_count == 0 and v2.threshold_noise_sigma == 0 and v2.lowpass_cutoff_hz == 0
    assert (pinhole.fx, pinhole.cx, pinhole.cy) == (200.0, 120.0, 90.0) and not any(pinhole.distortion)
    sensitive, calibration = acc.shifted_sensor("sensitive", 240, 180)
    default = EventSimulatorConfig()
    assert calibration is None and sensitive.contrast_threshold_pos == pytest.approx(0.7 * default.contrast_threshold_pos)
    with pytest.raises(ValueError, match="sensor shifts are"):
        acc.shifted_sensor("nope", 240, 180)


def test_a_lever_is_tried_on_the_dev_suite_only_and_tabled_against_todays_recipe(tmp_path):
    """A lever (a config override on every run) is refused on the test suite; on the dev suite its
    runs carry it (a new recipe version, their own key), a second invocation reuses them, and the
    levers section rows it beside the recipe as it stands, with the floors and the paired
    difference to today's recipe."""
    from benchmarks.bench_levers import collect, levers_section

    base = acc.reduce_plan(acc.FULL, models=("splstm-compact",), splits=("novel",), sequences=("shapes_6dof",),
                           num_seeds=1, duration_s=0.5)
    base = replace(base, sensor_shifts=(), budgets={"splstm-compact": replace(base.budgets["splstm-compact"],
                                                                               novel_epochs=1)},
                   max_test_windows=None)
    lever = acc.reduce_plan(base, levers=("data.augment.noise_events=[0.0, 60.0]",))
    assert lever.levers == ("data.augment.noise_events=[0.0, 60.0]",) and "levers: data.augment" in lever.describe()
    with pytest.raises(ValueError, match="dev suite"):
        acc.run_accuracy(lever, tmp_path / "t", suite="test")
    results = tmp_path / "results"
    plain = acc.run_accuracy(base, tmp_path, suite="dev", results=results)
    tried = acc.run_accuracy(lever, tmp_path, suite="dev", results=results)
    (p,), (t,) = plain["runs"], tried["runs"]
    assert t["levers"] == list(lever.levers) and "levers" not in p
    assert p["shared_events"] == t["shared_events"] == 0.0  # the novel split's validation block keeps apart
    assert t["config"]["data"]["augment"]["noise_events"] == [0.0, 60.0]
    assert t["recipe_hash"] != p["recipe_hash"] and t["key"] != p["key"] and t["test"] == p["test"]
    again = acc.run_accuracy(lever, tmp_path, suite="dev", results=results)
    assert again["runs"][0]["scored_at"] == t["scored_at"]
    groups = collect(results)
    assert [g["levers"] for g in groups] == [[], list(lever.levers)]
    # today's recipe: the full plan's config of the model (its own epochs, not this test's one)
    assert not any(g["today"] for g in groups)
    text = levers_section(results)
    assert "`data.augment.noise_events=[0.0, 60.0]`" in text and "configs/novel.toml as of" in text and " epochs" in text
    assert "| floor | mean pose (floor) |" in text and "shapes_6dof" in text
    assert "events shared" in text and "| 0 % |" in text and "(†)" not in text
    from benchmarks.evidence import write_json

    for path in (results / "dev" / "runs").rglob("*.json"):  # as a long count window on the random split would
        record = json.loads(path.read_text())
        if record.get("levers"):
            write_json(path, {**record, "shared_events": 0.5})
    flagged = levers_section(results)
    assert "| 50 % (†) |" in flagged and "the sealed test suite refuses it" in flagged


def test_a_recorded_recipe_version_is_not_scored_again_on_the_test_suite_under_other_code(tmp_path, monkeypatch):
    """On the test suite a record of the run's recipe version, protocol and data is reused though
    its code (so its key) differs: the tables quote a version's first scoring, and scoring it again
    would look at the test suite once more. So is one of the same simulation stamp in other bytes
    (simulated by a machine whose floating point differs). The dev suite reruns it; another recipe
    version, another stamp, or a recording (no stamp) in other bytes is never reused."""
    import benchmarks.evidence as evidence

    data = {"stamp": {"generator_version": 3}, "groundtruth": "g"}
    monkeypatch.setattr(evidence, "data_fingerprint", lambda folder: dict(data))
    plan = acc.reduce_plan(acc.FULL, models=("splstm-compact",), splits=("random",), sequences=("shapes_rotation",),
                           num_seeds=1)
    task = ("random", "shapes_rotation", "splstm-compact", 0)
    config = acc.run_config(plan, "splstm-compact", plan.budgets["splstm-compact"], 0, "random")
    for suite in ("test", "dev"):
        record = {"key": "from-other-code", "recipe_hash": acc.recipe_hash(config), "scored_at": "2026-12-24 00:00 UTC",
                  "protocol": acc._protocol(plan, "splstm-compact", suite), "data": data, "modules": []}
        folder = tmp_path / "results" / suite / "runs" / "random" / "shapes_rotation" / "splstm-compact" / "seed0"
        evidence.write_json(folder / "old.json", record)
    assert acc._done(plan, tmp_path, task, tmp_path / "results", "test")["key"] == "from-other-code"
    assert acc._done(plan, tmp_path, task, tmp_path / "results", "dev") is None
    other = acc.reduce_plan(plan, levers=("optim.epochs=9",))
    assert acc._done(other, tmp_path, task, tmp_path / "results", "test") is None
    data["groundtruth"] = "h"  # the same stamp, other bytes: the same sequence
    assert acc._done(plan, tmp_path, task, tmp_path / "results", "test")["key"] == "from-other-code"
    assert acc._done(plan, tmp_path, task, tmp_path / "results", "dev") is None
    data["stamp"] = {"generator_version": 3, "seed": 1}
    assert acc._done(plan, tmp_path, task, tmp_path / "results", "test") is None


def test_the_same_stamp_in_other_bytes_is_the_same_sequence_and_the_bench_says_so(tmp_path):
    """A sequence simulated with the same stamp on a machine whose floating point gives other
    bytes is the same sequence (its floors pair with the runs of the other bytes); one the
    committed floors know only in other bytes is named, so the bench can say its runs train on
    new bytes. A recording (no stamp) is the same only byte for byte."""
    from benchmarks.evidence import data_fingerprint, same_sequence, write_json

    stamp = {"generator_version": 3, "seed": 5, "sensor": {"contrast_threshold_pos": 0.48}}
    here = {"stamp": stamp, "groundtruth_sha256": "a" * 64, "events_bytes": 100}
    assert same_sequence(here, here) and same_sequence(here, {**here, "groundtruth_sha256": "b" * 64})
    assert not same_sequence(here, {**here, "stamp": {**stamp, "seed": 6}})
    recording = {"stamp": None, "groundtruth_sha256": "a" * 64, "events_bytes": 100}
    assert same_sequence(recording, dict(recording)) and not same_sequence(recording, {**recording, "events_bytes": 99})
    assert not same_sequence(None, here)

    data = tmp_path / "data"
    for name, text in (("shapes_rotation", "0.0 0 0 0 0 0 0 1\n"), ("shapes_6dof", "0.0 1 0 0 0 0 0 1\n"),
                       ("dynamic_6dof", "0.0 2 0 0 0 0 0 1\n")):
        (data / name).mkdir(parents=True)
        (data / name / "groundtruth.txt").write_text(text)
        (data / name / "events.txt").write_text("0.1 1 1 1\n")
        (data / name / "simulation.json").write_text(json.dumps({**stamp, "name": name}))
    results = tmp_path / "results" / "test"
    rotation, six = data_fingerprint(data / "shapes_rotation"), data_fingerprint(data / "shapes_6dof")
    write_json(results / "floors" / "random" / "shapes_rotation" / "a.json", {"data": rotation})
    write_json(results / "floors" / "novel" / "shapes_6dof" / "b.json", {"data": {**six, "events_bytes": 7}})
    assert acc.other_bytes(results, ("shapes_rotation", "shapes_6dof", "dynamic_6dof"), data) == ["shapes_6dof"]
    write_json(results / "floors" / "novel" / "shapes_6dof" / "c.json", {"data": six})
    assert acc.other_bytes(results, ("shapes_rotation", "shapes_6dof"), data) == []


def test_the_plan_of_8_epochs_selects_every_record_of_its_scoring():
    """full-8 (the plan until the levers of 2026-12-24, its novel recipe's strengths of then) is
    the recipe versions of the first scoring of suite version 3: all its 84 committed records."""
    summary = acc.select_records(acc.FULL_8)
    assert not summary["missing"] and len(summary["runs"]) == 84
    assert acc.FULL.budgets["splstm-compact"].epochs == 384 and acc.FULL_8.budgets["splstm-compact"].epochs == 8
    novel = acc.run_config(acc.FULL_8, "splstm-compact", acc.FULL_8.budgets["splstm-compact"], 0, "novel")
    assert novel.data.augment["noise_events"] == 20.0 and novel.data.augment["hot_pixels"] == 2


def test_the_plan_without_the_view_rotation_selects_every_record_of_its_scoring():
    """full-no-rotation (the image models' random split on the baseline recipe: the random recipe
    before the view rotation) selects all 84 records of that scoring; today's plan turns those
    runs' training views by up to 2 deg and trains everything else as it did."""
    summary = acc.select_records(acc.FULL_NO_ROTATION)
    assert not summary["missing"] and len(summary["runs"]) == 84
    budget = acc.FULL.budgets["splstm-compact"]
    today, then = (acc.run_config(plan, "splstm-compact", budget, 0, "random") for plan in (acc.FULL, acc.FULL_NO_ROTATION))
    assert today.data.augment == {"rotate_deg": 2.0} and then.data.augment == {}
    for model, split in (("pep-compact", "random"), ("splstm-compact", "novel"), ("retrieval-compact", "novel")):
        configs = [acc.run_config(plan, model, plan.budgets[model], 0, split)
                   for plan in (acc.FULL_NOVEL_4, acc.FULL_NO_ROTATION)]
        assert acc.recipe_hash(configs[0]) == acc.recipe_hash(configs[1])
    assert "views turned by up to 2 deg" in acc.FULL.describe() and "views turned" not in acc.FULL_NO_ROTATION.describe()


def test_the_plan_of_24_epochs_selects_every_record_of_its_scoring():
    """full-24 (the image models' random split at 24 epochs, the paper's orientation weight: the
    first scoring of the view rotation) selects all 84 records of that scoring; the scoring after
    it (full-random-48) trains those runs twice as long with the orientation term weighted 4, the
    point model and the novel split as they were, and its description says so."""
    summary = acc.select_records(acc.FULL_24)
    assert not summary["missing"] and len(summary["runs"]) == 84
    today, then = (acc.run_config(plan, "splstm-compact", plan.budgets["splstm-compact"], 0, "random")
                   for plan in (acc.FULL_RANDOM_48, acc.FULL_24))
    assert (today.optim.epochs, today.loss.beta, today.data.augment) == (48, 4.0, {"rotate_deg": 2.0})
    assert (then.optim.epochs, then.loss.beta, then.data.augment) == (24, None, {"rotate_deg": 2.0})
    for model, split in (("pep-compact", "random"), ("splstm-compact", "novel"), ("pep-compact", "novel")):
        configs = [acc.run_config(plan, model, plan.budgets[model], 0, split) for plan in (acc.FULL_NOVEL_4, acc.FULL_24)]
        assert acc.recipe_hash(configs[0]) == acc.recipe_hash(configs[1])
    assert "weighted 4 (loss.beta)" in acc.FULL_RANDOM_48.describe() and "(loss.beta)" not in acc.FULL_24.describe()
    assert "configs/baseline.toml with data.augment.rotate_deg=2.0" in acc.FULL_24.describe()


def test_the_plan_of_the_novel_recipes_4_epochs_selects_every_record_of_its_scoring():
    """full-novel-4 (today's plan with the novel recipe's 4 epochs, as it was scored until
    2026-12-24's fifth session) selects all 84 records of that scoring; today's plan trains the
    image models' novel split for the recipe's 16 epochs and everything else as it did (the
    point model's novel split keeps its 4; the random split trains its recipe of then, 48 epochs at
    180 x 240, full-random-48's)."""
    summary = acc.select_records(acc.FULL_NOVEL_4)
    assert not summary["missing"] and len(summary["runs"]) == 84
    for model in ("splstm-compact", "posenet-compact", "retrieval-compact", "splstm-compact@v2-sensor"):
        today, then = (acc.run_config(plan, model, plan.budgets[model], 0, "novel") for plan in (acc.FULL, acc.FULL_NOVEL_4))
        assert (today.optim.epochs, then.optim.epochs) == (16, 4)
        assert acc.recipe_hash(today) != acc.recipe_hash(then)
    for model, split in (("pep-compact", "novel"), ("posenet", "novel"), ("pep-compact", "random")):
        configs = [acc.run_config(plan, model, plan.budgets[model], 0, split) for plan in (acc.FULL, acc.FULL_NOVEL_4)]
        assert acc.recipe_hash(configs[0]) == acc.recipe_hash(configs[1])
    for model in ("splstm-compact", "posenet-compact", "retrieval-compact"):
        configs = [acc.run_config(plan, model, plan.budgets[model], 0, "random") for plan in (acc.FULL_RANDOM_48, acc.FULL_NOVEL_4)]
        assert acc.recipe_hash(configs[0]) == acc.recipe_hash(configs[1])
    assert "configs/novel.toml with optim.epochs=4" in acc.FULL_NOVEL_4.describe()


def test_the_plan_of_the_random_recipes_48_epochs_selects_every_record_of_its_scoring():
    """full-random-48 (the image models' random split at 48 epochs on the built-in 180 x 240, as it
    was scored until 2026-12-24's seventeenth session) selects all 84 records of that scoring;
    the plan after it (full-random-96) trains those runs at 90 x 120 for 96 epochs, twice the
    optimiser steps, and everything else as it did."""
    summary = acc.select_records(acc.FULL_RANDOM_48)
    assert not summary["missing"] and len(summary["runs"]) == 84
    for model in ("splstm-compact", "posenet-compact", "retrieval-compact"):
        after, then = (acc.run_config(plan, model, plan.budgets[model], 0, "random") for plan in (acc.FULL_RANDOM_96, acc.FULL_RANDOM_48))
        assert (after.optim.epochs, after.model.options) == (96, {"input_size": [90, 120]})
        assert (then.optim.epochs, then.model.options) == (48, {})
        assert (after.loss.beta, after.data.augment) == (then.loss.beta, then.data.augment) == (4.0, {"rotate_deg": 2.0})
    for model, split in (("pep-compact", "random"), ("splstm-compact", "novel"), ("retrieval-compact", "novel"),
                         ("posenet", "novel")):
        configs = [acc.run_config(plan, model, plan.budgets[model], 0, split) for plan in (acc.FULL, acc.FULL_RANDOM_48)]
        assert acc.recipe_hash(configs[0]) == acc.recipe_hash(configs[1])
    assert "one network at 90 x 120" in acc.FULL_RANDOM_96.describe()
    assert ("configs/random.toml with model.options={}, eval_every=1 for an image model: one network at 180 x 240"
            in acc.FULL_RANDOM_48.describe())


def test_the_plan_of_the_random_recipes_96_epochs_selects_every_record_of_its_scoring():
    """full-random-96 (the image models' random split at 90 x 120 for 96 epochs, as it was scored
    until 2026-12-24's eighteenth session) selects all 84 records of that scoring; the plan after
    it (full-random-192) trains those runs for 192 epochs, twice the optimiser steps, and
    everything else as it did."""
    summary = acc.select_records(acc.FULL_RANDOM_96)
    assert not summary["missing"] and len(summary["runs"]) == 84
    for model in ("splstm-compact", "posenet-compact", "retrieval-compact"):
        after, then = (acc.run_config(plan, model, plan.budgets[model], 0, "random")
                       for plan in (acc.FULL_RANDOM_192, acc.FULL_RANDOM_96))
        assert (after.optim.epochs, then.optim.epochs) == (192, 96) and after.eval_every == then.eval_every == 1
        assert after.model.options == then.model.options == {"input_size": [90, 120]}
        assert acc.recipe_hash(after) != acc.recipe_hash(then)
    for model, split in (("pep-compact", "random"), ("splstm-compact", "novel"), ("posenet-compact", "novel"),
                         ("retrieval-compact", "novel"), ("posenet", "novel")):
        configs = [acc.run_config(plan, model, plan.budgets[model], 0, split) for plan in (acc.FULL, acc.FULL_RANDOM_96)]
        assert acc.recipe_hash(configs[0]) == acc.recipe_hash(configs[1])
    assert ("splstm-compact: 192 epochs" in acc.FULL_RANDOM_192.describe()
            and "splstm-compact: 96 epochs" in acc.FULL_RANDOM_96.describe())


def test_the_plan_of_the_random_recipes_192_epochs_selects_every_record_of_its_scoring():
    """full-random-192 (the image models' random split for 192 epochs validated every epoch, as it
    was scored until 2026-12-25's twentieth session) selects all 84 records of that scoring;
    today's plan trains those runs for the recipe's 384 epochs validated every 4th, the recipe
    file's own (`train` on the random split gets the same), and everything else as it did; the
    name that scoring ran under (full-random-384) is today's plan."""
    summary = acc.select_records(acc.FULL_RANDOM_192)
    assert not summary["missing"] and len(summary["runs"]) == 84
    recipe = load_config("random")
    assert (recipe.optim.epochs, recipe.eval_every) == (384, 4)
    for model in ("splstm-compact", "posenet-compact", "retrieval-compact"):
        today, then = (acc.run_config(plan, model, plan.budgets[model], 0, "random") for plan in (acc.FULL, acc.FULL_RANDOM_192))
        assert (today.optim.epochs, today.eval_every, then.optim.epochs, then.eval_every) == (384, 4, 192, 1)
        assert today.model.options == then.model.options and today.optim.lr == then.optim.lr
        assert acc.recipe_hash(today) != acc.recipe_hash(then)
    for model, split in (("pep-compact", "random"), ("splstm-compact", "novel"), ("retrieval-compact", "novel"),
                         ("posenet", "novel")):
        configs = [acc.run_config(plan, model, plan.budgets[model], 0, split) for plan in (acc.FULL, acc.FULL_RANDOM_192)]
        assert acc.recipe_hash(configs[0]) == acc.recipe_hash(configs[1])
    for model in acc.FULL.budgets:
        for split in ("random", "novel"):
            configs = [acc.run_config(plan, model, plan.budgets[model], 0, split) for plan in (acc.FULL, acc.FULL_RANDOM_384)]
            assert acc.recipe_hash(configs[0]) == acc.recipe_hash(configs[1]), (model, split)
    assert "splstm-compact: 384 epochs" in acc.FULL.describe() and "validated every 4 epochs (eval_every)" in acc.FULL.describe()
    assert "configs/random.toml with eval_every=1" in acc.FULL_RANDOM_192.describe()


def test_the_plan_of_count_windows_selects_every_record_of_its_scoring():
    """full-count (the image models' random split on count windows of 4000 events, two networks:
    scored once on 2026-12-24, not kept) selects all 84 records of that scoring with the records it
    shares with today's plan; today's plan trains the random split between the stamps, and the
    PoseNets train the same recipe version under every plan."""
    summary = acc.select_records(acc.FULL_COUNT)
    assert not summary["missing"] and len(summary["runs"]) == 84
    assert not acc.select_records(acc.FULL)["missing"]
    budget = acc.FULL.budgets["splstm-compact"]
    today, then = (acc.run_config(plan, "splstm-compact", budget, 0, "random") for plan in (acc.FULL, acc.FULL_COUNT))
    assert (today.data.window, today.model.options) == ("time", {"input_size": [90, 120]})
    assert (then.data.window, then.data.window_events, then.model.options["branches"]) == ("count", 4000, 2)
    pep = [acc.run_config(plan, "pep-compact", plan.budgets["pep-compact"], 0, "random") for plan in (acc.FULL, acc.FULL_COUNT)]
    assert acc.recipe_hash(pep[0]) == acc.recipe_hash(pep[1])  # only the image models' random split differs
    posenet = [acc.recipe_hash(acc.run_config(plan, "posenet", plan.budgets["posenet"], 0, "novel"))
               for plan in (acc.FULL, acc.FULL_COUNT, acc.FULL_8)]
    assert len(set(posenet)) == 1


def test_the_table_says_plainly_whether_a_model_beats_the_learned_lookup():
    def row(model, position, orientation):
        iv = {"lower": (-2.0, -1.0), "higher": (1.0, 2.0), "nd": (-1.0, 1.0)}
        return {"a": model, "b": acc.LEARNED_FLOOR,
                **{k: {"low": iv[v][0], "high": iv[v][1]} for k, v in (("position", position), ("orientation", orientation))}}

    floors = [{"a": "splstm-compact", "b": "mean pose", "position": {"low": -2.0, "high": -1.0},
               "orientation": {"low": -2.0, "high": -1.0}}]
    # the random split of the full plan: every model higher in position, two not distinguishable in orientation
    lines = acc.learned_floor_verdict(floors + [row("splstm-compact", "higher", "nd"), row("pep-compact", "higher", "higher")])
    assert len(lines) == 1 and lines[0].startswith("- **retrieval is as good or better**: no model beats")
    assert "position: splstm-compact, pep-compact higher" in lines[0]
    assert "orientation: splstm-compact not distinguishable; pep-compact higher" in lines[0]
    # lower on one figure, higher on the other: as good, not better
    assert acc.learned_floor_verdict([row("splstm-compact", "lower", "higher")])[0].startswith("- **retrieval is as good**:")
    # a model below it on both is named, and nothing is said of retrieval
    lines = acc.learned_floor_verdict([row("splstm-compact", "lower", "lower"), row("pep-compact", "higher", "lower")])
    assert lines == ["- splstm-compact beats the learned nearest image on both median errors (95 % intervals, "
                     "Comparisons below)"]
    assert acc.learned_floor_verdict(floors) == []


def test_two_plans_are_compared_where_their_records_differ_only():
    """full-novel-4 against full-24: the image models' random split is all that differs (the novel
    split's records are the same runs, so no row); each row pairs the same test windows."""
    from benchmarks.compare_plans import comparison_table

    rows = comparison_table("full-novel-4", "full-24").splitlines()[2:]
    assert [r.split(" | ")[:4] for r in rows] == [[f"| {m}", "random", "the suite", "6"]
                                                  for m in ("splstm-compact", "posenet-compact", "retrieval-compact")]
    assert "-0.0239 [-0.0282, -0.0193] lower" in rows[0]  # BENCHMARKS.md, "Twice the epochs ..."


def test_a_validation_lever_is_compared_with_that_validation_alone_on_the_same_windows():
    """A lever group that changes the validation part is scored on other windows than today's
    recipe: it is compared with the group of that validation lever alone (today's recipe on that
    part), never with today's on other windows; a plain lever still with today's."""
    from benchmarks.bench_levers import _base, _comparison_lines
    from benchmarks.evidence import paired_difference, verdict

    rng = np.random.default_rng(0)
    validation = 'data.validation="matched-speed"'

    def group(levers, today=False):
        return {"model": "m", "levers": levers, "today": today, "recipe": "novel", "commit": "abcdef0", "epochs": 1}

    today, plain, alone, both = group([], True), group(["optim.epochs=2"]), group([validation]), \
        group([validation, "optim.epochs=2"])
    groups = [today, plain, alone, both]
    assert _base(plain, groups) is today and _base(alone, groups) is alone and _base(both, groups) is alone

    def figures(windows, shift=0.0):
        errors = np.abs(rng.normal(size=(2, 1, len(windows)))) + shift
        return {"q": {"errors": {"suite": errors}, "windows": list(windows)}}

    per_group = {id(today): figures(range(40)), id(plain): figures(range(40)),
                 id(alone): figures(range(50, 90)), id(both): figures(range(50, 90), shift=5.0)}
    lines = _comparison_lines(groups, per_group, ["q"], ["suite"], paired_difference, verdict)
    rows = [line for line in lines if line.startswith("| m |")]
    assert len(rows) == 2 and "`optim.epochs=2` |" in rows[0] and f"`{validation}`; `optim.epochs=2`" in rows[1]
    assert "+5." in rows[1] and "higher" in rows[1]
    per_group[id(alone)] = figures(range(40))  # scored on other windows than the lever: not compared
    per_group[id(both)] = figures(range(50, 90))
    assert len([line for line in _comparison_lines(groups, per_group, ["q"], ["suite"], paired_difference, verdict)
                if line.startswith("| m |")]) == 1
