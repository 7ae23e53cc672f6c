"""The command line as a user meets it: contracts of DESIGN.md, errors, start-up cost."""

import json
import subprocess
import sys

import numpy as np
import pytest

from eventpose.cli import COMMANDS, main
from eventpose.io import write_sequence


@pytest.fixture
def seq_dir(tiny_sequence, tmp_path):
    folder = tmp_path / "tiny"
    write_sequence(folder, tiny_sequence, write_header=True)
    return folder


def test_inspect_json_has_the_contract_keys(seq_dir, capsys):
    assert main(["inspect", str(seq_dir), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    for key in ("num_events", "num_poses", "t_start", "t_end", "width", "height", "num_windows", "max_gap_s"):
        assert key in info
    assert info["num_poses"] == 41 and info["num_windows"] == 40 and (info["width"], info["height"]) == (24, 18)
    assert info["max_gap_s"] == pytest.approx(0.005)


def test_inspect_gives_the_events_a_window_a_count_window_starts_from(seq_dir, capsys, tiny_sequence):
    from eventpose.data.windows import sequence_windows

    w = sequence_windows(tiny_sequence)
    counts = np.asarray(w.stop) - np.asarray(w.start)
    assert main(["inspect", str(seq_dir), "--json"]) == 0
    per_window = json.loads(capsys.readouterr().out)["events_per_window"]
    assert per_window == {"median": float(np.median(counts)), "p10": float(np.percentile(counts, 10)),
                          "p90": float(np.percentile(counts, 90))}
    assert main(["inspect", str(seq_dir)]) == 0
    assert f"events a window: median {np.median(counts):.0f} (10th-90th percentile" in capsys.readouterr().out


def test_inspect_reports_motion_statistics(seq_dir, capsys):
    from eventpose.evaluation.motion import STATISTICS, motion_statistics
    from eventpose.io import read_groundtruth

    assert main(["inspect", str(seq_dir), "--json"]) == 0
    motion = json.loads(capsys.readouterr().out)["motion"]
    assert set(motion) == set(STATISTICS)
    expected = motion_statistics(read_groundtruth(seq_dir / "groundtruth.txt"))
    assert motion["linear_speed_m_s"]["median"] == pytest.approx(expected["linear_speed_m_s"]["median"])
    assert motion["position_std_m"] == pytest.approx(expected["position_std_m"])
    assert main(["inspect", str(seq_dir)]) == 0
    text = capsys.readouterr().out
    assert "angular speed med/p95/max (deg/s)" in text and "swings/s" in text and "oracle nearest pose" in text


def test_inspect_reports_sensor_figures(seq_dir, capsys, tiny_sequence):
    from eventpose.evaluation.sensor import FIGURES, sensor_figures

    assert main(["inspect", str(seq_dir), "--json"]) == 0
    sensor = json.loads(capsys.readouterr().out)["sensor"]
    assert set(sensor) == {*FIGURES, "sample", "sample_start", "sample_stop"}
    assert sensor["sample"] == "all 2,000 events" and (sensor["sample_start"], sensor["sample_stop"]) == (0, 2000)
    expected = sensor_figures(tiny_sequence.events, 24, 18)
    assert sensor["isolated_share"] == pytest.approx(expected["isolated_share"])
    assert sensor["polarity_run"] == pytest.approx(expected["polarity_run"])
    assert main(["inspect", str(seq_dir)]) == 0
    text = capsys.readouterr().out
    assert "sensor (all 2,000 events):" in text and "mean polarity run (events)" in text
    assert "same-pixel interval p5/median (ms)" in text and "isolated events (none in 3x3, +-2 ms)" in text


def test_inspect_png(seq_dir, tmp_path):
    assert main(["inspect", str(seq_dir), "--png", str(tmp_path / "v.png")]) == 0
    assert (tmp_path / "v.png").read_bytes()[:4] == b"\x89PNG"


def test_images_npz_contract(seq_dir, tmp_path, tiny_sequence):
    out = tmp_path / "im.npz"
    assert main(["images", str(seq_dir), "--out", str(out), "--fraction", "0.5"]) == 0
    z = np.load(out)
    assert z["images"].dtype == np.float32 and z["images"].shape == (40, 18, 24)
    assert set(np.unique(z["images"])) <= {0.0, 0.5, 1.0}
    assert z["poses"].shape == (40, 7) and (z["poses"][:, 6] >= 0).all()
    np.testing.assert_allclose(z["t"], tiny_sequence.poses.t[1:])
    assert main(["images", str(seq_dir), "--out", str(out), "--representation", "voxel", "--force"]) == 0
    assert np.load(out)["images"].shape == (40, 5, 18, 24)
    assert main(["images", str(seq_dir), "--out", str(out), "--representation", "points", "--force"]) == 0
    assert np.load(out)["images"].shape == (40, 4, 1024)


def test_bad_input_is_one_line_and_exit_2(seq_dir, capsys):
    lines = (seq_dir / "events.txt").read_text().splitlines()
    lines[3] = "0.001 3 4 7"
    (seq_dir / "events.txt").write_text("\n".join(lines) + "\n")
    assert main(["inspect", str(seq_dir), "--no-cache"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("eventpose: error: ") and "events.txt:4" in err[0] and "(7)" in err[0]


def test_missing_sequence_is_exit_2(tmp_path, capsys):
    assert main(["inspect", str(tmp_path / "nothing")]) == 2
    assert "eventpose: error:" in capsys.readouterr().err


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_subcommand_has_help(command, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main([command, "--help"])
    assert exit_info.value.code == 0
    assert "usage: eventpose" in capsys.readouterr().out


@pytest.mark.slow
def test_help_inspect_and_images_do_not_import_torch(seq_dir):
    code = ("import sys; from eventpose.cli import main; "
            f"main(['inspect', {str(seq_dir)!r}, '--json']); "
            "assert 'torch' not in sys.modules, 'torch imported'")
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)
    code = "import sys; from eventpose.cli import build_parser; build_parser(); assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)


def test_a_value_the_library_refuses_is_one_line_and_exit_2(seq_dir, tmp_path, capsys):
    assert main(["images", str(seq_dir), "--out", str(tmp_path / "x.npz"), "--fraction", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()  # refused as the command line is parsed, flag named
    assert err == ["eventpose: error: --fraction must be a fraction in (0, 1], got 2"]
    assert not (tmp_path / "x.npz").exists()
    assert main(["train", "--data", str(seq_dir), "--model", "nosuch", "--out", str(tmp_path / "r")]) == 2
    assert "unknown model 'nosuch'" in capsys.readouterr().err


GOOD_EVENTS = "0.001 1 2 1\n0.006 3 2 0\n0.012 1 2 0\n"
GOOD_GROUNDTRUTH = "".join(f"{0.005 * k:.3f} 0.1 0.2 0.3 0 0 0 1\n" for k in range(4))


@pytest.mark.slow
@pytest.mark.parametrize("events, groundtruth, line", [
    # was a traceback (OverflowError: Python int too large to convert to C long)
    ("0.001 1 2 1\n0.006 99999999999999999999999 2 0\n", None,
     "events.txt:2: x is an integer out of range (99999999999999999999999)"),
    # were numpy "overflow encountered" warnings from the motion statistics, then figures of inf
    (None, "0.0 1e308 0 0 0 0 0 1\n0.005 -1e308 0 0 0 0 0 1\n", "groundtruth.txt:1: px is past +-1e+09 m"),
    (None, "-1e308 0 0 0 0 0 0 1\n1e308 0 0 0 0 0 0 1\n", "groundtruth.txt:1: t is past +-1e+12 s"),
    # was a warning before its line
    (None, "0.0 0 0 0 0 0 0 1\n0.005 0 0 0 0 0 1e200 1\n", "groundtruth.txt:2: quaternion norm inf is off"),
    # stamps a subnormal step apart: was a traceback (cannot convert float infinity to integer)
    (None, "0.0 0 0 0 0 0 0 1\n5e-324 0 0 0 0 0 0 1\n1e-323 0 0 0 0 0 0 1\n", None),
])
def test_absurd_numbers_are_one_line_on_stderr_and_never_a_numpy_warning(tmp_path, events, groundtruth, line):
    """Run as a user runs it (a process of its own, warnings shown as Python shows them): stderr
    is exactly the one error line, or nothing when the input is valid."""
    import os

    seq = tmp_path / "seq"
    seq.mkdir()
    (seq / "events.txt").write_text(events or GOOD_EVENTS)
    (seq / "groundtruth.txt").write_text(groundtruth or GOOD_GROUNDTRUTH)
    env = {**os.environ, "PYTHONWARNINGS": "default"}
    for args in (["inspect", str(seq)], ["inspect", str(seq), "--json"]):
        proc = subprocess.run([sys.executable, "-m", "eventpose", *args], capture_output=True, text=True, env=env)
        if line is None:
            assert proc.returncode == 0 and proc.stderr == "", proc.stderr
            continue
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.count("\n") == 1 and proc.stderr.startswith(f"eventpose: error: {seq}/{line}"), proc.stderr


# ------------------------------------------------------------------------------- recipes by name
def test_configs_lists_the_recipes_and_prints_one(tmp_path, monkeypatch, capsys):
    from eventpose.config import list_recipes

    monkeypatch.chdir(tmp_path)
    assert main(["configs"]) == 0
    out = capsys.readouterr().out
    for recipe in list_recipes():
        assert f"{recipe.name}  " in out and recipe.summary in out and str(recipe.path) in out
    assert main(["configs", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert {r["name"] for r in rows} == {"random", "novel", "points", "points-novel", "paper", "baseline"}
    assert main(["configs", "novel"]) == 0
    assert 'split = "novel"' in capsys.readouterr().out
    assert main(["configs", "nvel"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no recipe 'nvel'" in err[0] and "points-novel" in err[0]


@pytest.fixture
def trained(monkeypatch):
    """What `train` would train with: the config of each call to training.train.train (none runs)."""
    from eventpose.training import train as module

    calls = []

    def record(config, sequences, out, **kwargs):
        calls.append(config)
        return {"changes": [], "best": str(out), "epoch": 0}

    monkeypatch.setattr(module, "train", record)
    return calls


def test_train_takes_a_recipe_by_name_from_any_folder(seq_dir, tmp_path, monkeypatch, trained, capsys):
    from eventpose.config import load_config

    monkeypatch.chdir(tmp_path)
    assert main(["train", "--data", str(seq_dir), "--config", "novel", "--out", "run", "--epochs", "2"]) == 0
    assert trained[-1] == load_config("novel", ["optim.epochs=2"])
    assert main(["train", "--data", str(seq_dir), "--config", "nvel", "--out", "run"]) == 2
    assert "no recipe 'nvel'" in capsys.readouterr().err


@pytest.mark.parametrize("model, split, recipe", [
    ("splstm-vgg16", None, "paper"), ("splstm-vgg16", "novel", "paper"), (None, None, "random"),
    (None, "novel", "novel"), ("pep-tiny", "random", "points"), ("pep-compact", "novel", "points-novel"),
    ("posenet", "novel", "baseline"),
])
def test_train_without_a_config_takes_the_recipe_reproduce_takes(seq_dir, tmp_path, trained, capsys, model, split,
                                                                  recipe):
    from eventpose.config import load_config

    args = ["train", "--data", str(seq_dir), "--out", str(tmp_path / "run")]
    args += ["--model", model] if model else []
    args += ["--split", split] if split else []
    assert main(args) == 0
    assert f"training with {recipe}.toml" in capsys.readouterr().err
    flags = ([f'model.name="{model}"'] if model else []) + ([f'split="{split}"'] if split else [])
    assert trained[-1] == load_config(recipe, flags)
    if model == "splstm-vgg16":  # the paper's optimiser and epochs, as under reproduce
        assert (trained[-1].optim.optimizer, trained[-1].optim.epochs) == ("sgd", 1400)


@pytest.mark.parametrize("override, message", [
    ('optim.optimizer="adam"', "command line: optim.optimizer must be one of adamw, sgd"),
    ('model.name="nope"', "command line: model.name: unknown model 'nope'"),
    ("model.options.zzz=1", "command line: model.options:"),
])
def test_a_bad_optimiser_or_model_is_refused_before_any_data_is_read(tmp_path, trained, capsys, override, message):
    missing = tmp_path / "no-such-sequence"
    assert main(["train", "--data", str(missing), "--out", str(tmp_path / "run"), "--config", "novel", override]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"eventpose: error: {message}") and str(missing) not in err[-1], err
    assert not trained


def test_a_bad_value_in_a_config_file_names_the_file(seq_dir, tmp_path, trained, capsys):
    path = tmp_path / "mine.toml"
    path.write_text("threads = \"x\"\n")
    assert main(["train", "--data", str(seq_dir), "--out", str(tmp_path / "run"), "--config", str(path)]) == 2
    assert capsys.readouterr().err.strip() == f'eventpose: error: {path}: threads must be an integer or left out ("x")'


# ----------------------------------------------------------------------- outputs that are there
def _one_error_line(capsys) -> str:
    """The one error line on stderr, the last (train says its recipe first)."""
    err = capsys.readouterr().err.strip().splitlines()
    assert [line for line in err if "error" in line] == err[-1:] and err[-1].startswith("eventpose: error: "), err
    return err[-1]


def test_simulate_onto_a_recording_is_refused_and_leaves_it_as_it_was(seq_dir, capsys):
    before = {p.name: p.read_bytes() for p in seq_dir.iterdir()}
    assert main(["simulate", str(seq_dir), "--duration", "0.03", "--no-progress"]) == 2
    line = _one_error_line(capsys)
    assert f"{seq_dir}: holds " in line and "events.txt" in line and "groundtruth.txt" in line and "--force" in line
    assert {p.name: p.read_bytes() for p in seq_dir.iterdir()} == before


def test_simulate_suite_onto_an_existing_suite_is_refused_before_simulating(tmp_path, capsys):
    member = tmp_path / "suite" / "shapes_6dof"
    member.mkdir(parents=True)
    (member / "events.txt").write_text("0.001 1 2 1\n")
    assert main(["simulate-suite", str(tmp_path / "suite"), "--duration", "0.03", "--no-progress"]) == 2
    line = _one_error_line(capsys)
    assert f"{member}: holds events.txt" in line and "--force" in line
    assert sorted(p.name for p in (tmp_path / "suite").iterdir()) == ["shapes_6dof"]  # none simulated


@pytest.mark.slow
def test_simulate_force_replaces_the_folder_whole(seq_dir, capsys):
    (seq_dir / "notes.txt").write_text("mine")
    assert main(["simulate", str(seq_dir), "--duration", "0.03", "--no-progress", "--force"]) == 0
    assert sorted(p.name for p in seq_dir.iterdir()) == ["calib.txt", "events.txt", "groundtruth.txt",
                                                          "simulation.json"]
    assert not [p for p in seq_dir.parent.iterdir() if p.name.startswith(".")]  # no temporary folder left


def test_inspect_png_over_a_file_is_refused_before_reading(seq_dir, tmp_path, capsys):
    png = tmp_path / "mine.png"
    png.write_bytes(b"mine")
    assert main(["inspect", str(seq_dir), "--png", str(png)]) == 2
    assert f"{png}: exists already: give --force to replace it" in _one_error_line(capsys)
    assert png.read_bytes() == b"mine"
    assert main(["inspect", str(seq_dir), "--png", str(png), "--force"]) == 0
    assert png.read_bytes().startswith(b"\x89PNG")


def test_images_into_a_folder_or_over_a_file_is_refused(seq_dir, tmp_path, capsys):
    folder = tmp_path / "out"
    assert main(["images", str(seq_dir), "--out", f"{folder}/"]) == 2  # was a file named like the folder
    assert f"{folder}/: is a folder: name the file to write" in _one_error_line(capsys)
    assert not folder.exists()
    folder.mkdir()
    assert main(["images", str(seq_dir), "--out", str(folder)]) == 2
    assert "is a folder" in _one_error_line(capsys)
    out = tmp_path / "im.npz"
    out.write_bytes(b"mine")
    assert main(["images", str(seq_dir), "--out", str(out)]) == 2
    assert f"{out}: exists already: give --force to replace it" in _one_error_line(capsys)
    assert out.read_bytes() == b"mine"
    assert main(["images", str(seq_dir), "--out", str(out), "--force"]) == 0
    assert np.load(out)["images"].shape == (40, 18, 24)


def test_convert_into_a_folder_that_holds_files_is_refused(seq_dir, tmp_path, capsys):
    out = tmp_path / "text"
    out.mkdir()
    (out / "groundtruth.txt").write_text("0 0 0 0 0 0 0 1\n")
    events_only = tmp_path / "events.txt"
    events_only.write_text((seq_dir / "events.txt").read_text())
    assert main(["convert", str(events_only), "--out", str(out), "--no-progress"]) == 2
    assert f"{out}: holds groundtruth.txt already" in _one_error_line(capsys)
    assert main(["convert", str(events_only), "--out", str(out), "--no-progress", "--force"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["events.txt"]  # the old ground truth went with the folder


def test_zero_epochs_is_one_line(seq_dir, tmp_path, capsys):
    assert main(["train", "--data", str(seq_dir), "--out", str(tmp_path / "run"), "--epochs", "0"]) == 2
    assert _one_error_line(capsys).endswith("--epochs must be a positive integer (at most 2147483647), got 0")
    assert main(["train", "--data", str(seq_dir), "--out", str(tmp_path / "run"), "optim.epochs=0"]) == 2
    assert _one_error_line(capsys).endswith("command line: optim.epochs must be at least 1 (0)")
    assert not (tmp_path / "run").exists()


# ----------------------------------------------------------------------------- events alone
@pytest.fixture
def events_only(seq_dir):
    """The tiny sequence's folder without its ground truth (a camera's recording)."""
    (seq_dir / "groundtruth.txt").unlink()
    return seq_dir


@pytest.mark.parametrize("bare", [False, True], ids=["folder", "events.txt"])
def test_inspect_reads_events_alone(events_only, capsys, bare):
    source = events_only / "events.txt" if bare else events_only
    assert main(["inspect", str(source), "--json", "--no-cache"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["num_events"] == 40 * 50 and info["num_poses"] == 0 and info["motion"] is None
    assert (info["width"], info["height"]) == (24, 18)
    assert main(["inspect", str(source), "--no-cache"]) == 0
    assert "ground truth: none (events only; --groundtruth FILE pairs a trajectory" in capsys.readouterr().out


def test_inspect_png_of_events_alone(events_only, tmp_path):
    assert main(["inspect", str(events_only), "--png", str(tmp_path / "v.png")]) == 0
    assert (tmp_path / "v.png").read_bytes()[:4] == b"\x89PNG"


def test_images_of_events_alone_take_a_window_duration(events_only, tmp_path, capsys, tiny_sequence):
    out = tmp_path / "im.npz"
    assert main(["images", str(events_only), "--out", str(out)]) == 2
    line = _one_error_line(capsys)
    assert "no ground truth" in line and "--window-ms MS" in line and "--groundtruth FILE" in line
    assert main(["images", str(events_only), "--out", str(out), "--window-ms", "10"]) == 0
    z = np.load(out)
    assert sorted(z.files) == ["images", "t"] and z["images"].shape == (20, 18, 24)  # 0.2 s of events, 10 ms each
    np.testing.assert_allclose(z["t"], 0.01 * np.arange(1, 21))
    assert main(["images", str(events_only), "--out", str(out), "--window-ms", "0", "--force"]) == 2
    assert "--window-ms must be a finite positive number, got 0" in _one_error_line(capsys)
    (events_only / "groundtruth.txt").write_text("".join(
        f"{float(t)!r} 0 0 0 0 0 0 1\n" for t in tiny_sequence.poses.t))
    assert main(["images", str(events_only), "--out", str(out), "--window-ms", "10", "--force"]) == 2
    assert "--window-ms cuts the windows of a sequence without ground truth" in _one_error_line(capsys)


def test_train_on_events_alone_names_the_flag(events_only, tmp_path, trained, capsys):
    assert main(["train", "--data", str(events_only), "--out", str(tmp_path / "run")]) == 2
    line = _one_error_line(capsys)
    assert "missing groundtruth.txt (--groundtruth FILE pairs a trajectory recorded apart)" in line
    assert "require_groundtruth" not in line


# ------------------------------------------------------------------------ internal errors
def test_an_internal_error_says_it_is_one_and_v_shows_the_traceback(seq_dir, monkeypatch, capsys):
    from eventpose.evaluation import summary

    def broken(seq, **kwargs):
        raise ValueError("not enough values to unpack (expected 3, got 2)")

    monkeypatch.setattr(summary, "summarize_sequence", broken)
    assert main(["inspect", str(seq_dir)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["eventpose: internal error (a bug, not bad input): ValueError: not enough values to unpack "
                   "(expected 3, got 2) (-v shows the traceback)"]
    with pytest.raises(ValueError, match="not enough values"):
        main(["-v", "inspect", str(seq_dir)])


def test_version_and_one_progress_flag(capsys):
    import eventpose

    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0 and capsys.readouterr().out.strip() == f"eventpose {eventpose.__version__}"
    # every long command turns its bar off the same way: --no-progress (a bar is drawn on a terminal)
    from eventpose.cli import build_parser

    commands = build_parser()._subparsers._group_actions[0].choices
    for name in ("simulate", "simulate-suite", "demo", "train", "evaluate", "relocalize", "convert"):
        flags = {flag for action in commands[name]._actions for flag in action.option_strings}
        assert "--no-progress" in flags and "--progress" not in flags, name


# ------------------------------------------------------------------------- a full stdout
def test_a_full_stdout_is_named_on_one_line(seq_dir, monkeypatch, capsys):
    """/dev/full (as a full disk or ``ulimit -f``): the OSError has no file name of its own."""
    for argv in (["configs"], ["inspect", str(seq_dir), "--json"]):
        with open("/dev/full", "w") as full:  # main points it at /dev/null once it failed
            monkeypatch.setattr(sys, "stdout", full)
            assert main(argv) == 2
            assert capsys.readouterr().err == "eventpose: error: no space left on device while writing <stdout>\n"
            assert sys.stdout is full  # put back


@pytest.mark.slow
def test_a_full_stdout_is_named_in_a_process(seq_dir):
    with open("/dev/full", "w") as full:
        p = subprocess.run([sys.executable, "-m", "eventpose", "inspect", str(seq_dir)], stdout=full,
                           stderr=subprocess.PIPE, text=True)
    assert (p.returncode, p.stderr) == (2, "eventpose: error: no space left on device while writing <stdout>\n")


def test_a_repeated_list_option_keeps_every_value():
    """``--data a --data b`` names both sequences (argparse's default keeps the last alone: a
    training on fewer sequences than asked, silently); so do --groundtruth and --fractions."""
    from eventpose.cli import build_parser

    parser = build_parser()
    args = parser.parse_args(["train", "--data", "a", "--data", "b", "c", "--out", "r",
                              "--groundtruth", "ga", "--groundtruth", "gb", "gc"])
    assert args.data == ["a", "b", "c"] and args.groundtruth == ["ga", "gb", "gc"]
    args = parser.parse_args(["evaluate", "run", "--fractions", "0.5", "--fractions", "1.0"])
    assert args.fractions == ["0.5", "1.0"]
    assert parser.parse_args(["evaluate", "run"]).fractions is None
