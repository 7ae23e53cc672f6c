"""Ground truth from a separate file (``--groundtruth``): a TUM trajectory paired with an
events-only source, wherever a sequence goes."""

import json
import logging

import numpy as np
import pytest
from conftest import expect_input_error, make_sequence

from eventpose.cli import main
from eventpose.io import read_sequence, write_sequence
from eventpose.io.sources import pair_groundtruth
from eventpose.types import Sequence


def _tum_text(poses, *, comment=True) -> str:
    """A TUM trajectory file written by hand (not by our writer): a comment header, then
    ``t px py pz qx qy qz qw`` with repr floats."""
    lines = ["# timestamp tx ty tz qx qy qz qw"] if comment else []
    for t, p, q in zip(poses.t, poses.position, poses.quaternion):
        lines.append(" ".join(repr(float(v)) for v in (t, *p, *q)))
    return "\n".join(lines) + "\n"


@pytest.fixture
def events_only(tmp_path):
    """A sequence folder with events.txt alone, and the TUM file of its poses beside it."""
    seq = make_sequence()
    folder = tmp_path / "events_only"
    write_sequence(folder, Sequence("events_only", seq.events, None, None, 24, 18), write_header=True)
    tum = tmp_path / "mocap.tum"
    tum.write_text(_tum_text(seq.poses))
    return folder, tum, seq


def test_an_events_only_folder_reads_its_poses_from_the_tum_file(events_only):
    folder, tum, want = events_only
    expect_input_error(lambda: read_sequence(folder, use_cache=False), "missing groundtruth.txt")
    seq = read_sequence(folder, groundtruth=tum, use_cache=False)
    np.testing.assert_array_equal(seq.poses.t, want.poses.t)
    np.testing.assert_allclose(seq.poses.position, want.poses.position, rtol=0, atol=0)
    np.testing.assert_allclose(seq.poses.quaternion, want.poses.quaternion, rtol=0, atol=1e-15)
    assert seq.groundtruth_path == tum and len(seq.events) == len(want.events)


def test_the_file_replaces_the_sources_own_poses_with_a_warning(tmp_path, caplog):
    seq = make_sequence()
    write_sequence(tmp_path / "both", seq)
    other = make_sequence(num_poses=21, rate_hz=100.0, seed=3)
    tum = tmp_path / "other.txt"
    tum.write_text(_tum_text(other.poses, comment=False))
    with caplog.at_level(logging.WARNING):
        paired = read_sequence(tmp_path / "both", groundtruth=tum, use_cache=False)
    assert len(paired.poses) == 21 and "replaced by" in caplog.text


@pytest.mark.parametrize("line, value, message", [
    ("0.01 0 0 0 0 0 0", "0.01 0 0 0 0 0 0", "expected 8 fields"),
    ("0.01 0 0 zero 0 0 0 1", "zero", "pz is not a number"),
    ("0.01 0 0 0 0 0 0 2", "0 0 0 2", "quaternion norm 2 is off"),
])
def test_a_bad_line_names_the_file_line_and_value(events_only, line, value, message):
    folder, tum, _ = events_only
    lines = tum.read_text().splitlines()
    lines[3] = line  # the third pose (after the comment)
    tum.write_text("\n".join(lines) + "\n")
    expect_input_error(lambda: read_sequence(folder, groundtruth=tum, use_cache=False), f"{tum}:4: {message}",
                       f"({value})")


def test_poses_on_another_clock_are_an_error_not_a_silent_empty_sequence(events_only):
    folder, tum, want = events_only
    shifted = want.poses.__class__(want.poses.t + 1.7e9, want.poses.position, want.poses.quaternion)
    tum.write_text(_tum_text(shifted))
    expect_input_error(lambda: read_sequence(folder, groundtruth=tum, use_cache=False), str(tum), "no overlap",
                       "one clock")
    expect_input_error(lambda: read_sequence(folder, groundtruth=tum.with_name("nothing.txt")), "no such file")


def test_pair_groundtruth_keeps_the_events_and_the_rest(events_only):
    folder, tum, _ = events_only
    seq = read_sequence(folder, require_groundtruth=False, use_cache=False)
    paired = pair_groundtruth(seq, tum)
    assert paired.events is seq.events and paired.path == seq.path and seq.poses is None


# ------------------------------------------------------------------------------------- CLI
def test_cli_inspect_images_and_convert_take_groundtruth(events_only, tmp_path, capsys):
    folder, tum, want = events_only
    assert main(["inspect", str(folder), "--groundtruth", str(tum), "--json", "--no-cache"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["num_poses"] == 41 and info["num_windows"] == 40
    out = tmp_path / "im.npz"
    assert main(["images", str(folder), "--groundtruth", str(tum), "--out", str(out)]) == 0
    assert np.load(out)["poses"].shape == (40, 7)
    pytest.importorskip("h5py")
    h5 = tmp_path / "paired.h5"
    assert main(["convert", str(folder), "--groundtruth", str(tum), "--out", str(h5), "--no-progress"]) == 0
    converted = read_sequence(h5, use_cache=False)
    np.testing.assert_array_equal(converted.poses.t, want.poses.t)


def test_cli_error_is_one_line_exit_2(events_only, capsys):
    folder, tum, _ = events_only
    tum.write_text("0.0 0 0 0 0 0 0 1\nnot a pose line at all\n")
    assert main(["inspect", str(folder), "--groundtruth", str(tum)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"eventpose: error: {tum}:2: expected 8 fields"), err


TINY = ["model.options.input_size=[18, 24]", "model.options.channels=[8, 8, 16]", "model.options.feature_dim=64",
        "model.options.num_rows=8", "model.options.hidden_size=16", "model.options.fc_dim=32", "optim.batch_size=8"]


def test_train_records_the_file_and_evaluate_reads_it_again(events_only, tmp_path, capsys):
    folder, tum, _ = events_only
    run = tmp_path / "run"
    assert main(["train", "--data", str(folder), "--groundtruth", str(tum), "--out", str(run), "--epochs", "1",
                 "--no-progress", *TINY]) == 0
    from eventpose.runs.checkpoint import load_checkpoint

    entry = load_checkpoint(run / "checkpoints" / "best.pt").sequences[0]
    assert entry.groundtruth == str(tum.resolve())
    capsys.readouterr()
    assert main(["evaluate", str(run), "--json", "--no-plots", "--fractions", "none"]) == 0
    first = json.loads(capsys.readouterr().out)["sequences"][0]
    # named again explicitly: the same figures
    assert main(["evaluate", str(run), "--data", str(folder), "--groundtruth", str(tum), "--json", "--no-plots",
                 "--fractions", "none"]) == 0
    again = json.loads(capsys.readouterr().out)["sequences"][0]
    assert again["median_position_m"] == first["median_position_m"] and first["num_test"] > 0
    # one file per --data path
    assert main(["train", "--data", str(folder), str(folder), "--groundtruth", str(tum), "--out",
                 str(tmp_path / "r2"), "--epochs", "1", "--no-progress", *TINY]) == 2
    assert "--groundtruth needs one file per --data path (2), got 1" in capsys.readouterr().err


def test_the_no_overlap_message_quotes_plain_numbers(events_only):
    folder, tum, want = events_only
    shifted = want.poses.__class__(want.poses.t + 1.7e9, want.poses.position, want.poses.quaternion)
    tum.write_text(_tum_text(shifted))
    text = expect_input_error(lambda: read_sequence(folder, groundtruth=tum, use_cache=False), "no overlap")
    assert "np." not in text and f"spans {float(shifted.t[0])!r} to" in text
