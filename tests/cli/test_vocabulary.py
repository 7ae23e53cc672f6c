"""One flag vocabulary: the same names across subcommands, old spellings as hidden aliases, every
number checked as the command line is parsed, with its flag named."""

import pytest

from eventpose.cli import build_parser, main


def _parse(argv):
    return build_parser().parse_args(argv)


@pytest.mark.parametrize("argv, message", [
    (["train", "--data", "x", "--out", "r", "--seed", "-1"], "--seed must be an integer from 0 to 4294967295"),
    (["train", "--data", "x", "--out", "r", "--seed", "1e23"], "--seed must be an integer from 0"),
    (["train", "--data", "x", "--out", "r", "--seed", "99999999999999999999999"], "--seed must be"),
    (["train", "--data", "x", "--out", "r", "--split-seed", "-3"], "--split-seed must be"),
    (["train", "--data", "x", "--out", "r", "--lr", "1e308"], "--lr must be a positive number, at most 10"),
    (["train", "--data", "x", "--out", "r", "--lr", "nan"], "--lr must be"),
    (["train", "--data", "x", "--out", "r", "--epochs", "0"], "--epochs must be a positive integer"),
    (["train", "--data", "x", "--out", "r", "--batch-size", "0"], "--batch-size must be a positive integer"),
    (["evaluate", "r", "--max-test", "0"], "--max-test must be a positive integer"),
    (["evaluate", "r", "--mc-samples", "-1"], "--mc-samples must be a non-negative integer"),
    (["evaluate", "r", "--point-draws", "65"], "--point-draws must be a positive integer (at most 64)"),
    (["evaluate", "r", "--batch-size", "two"], "--batch-size must be a positive integer"),
    (["relocalize", "--checkpoint", "c", "--events", "e", "--out", "o", "--batch-size", "0"], "--batch-size must be"),
    (["relocalize", "--checkpoint", "c", "--events", "e", "--out", "o", "--batch", "0"], "--batch must be"),
    (["relocalize", "--checkpoint", "c", "--events", "e", "--out", "o", "--window-ms", "inf"], "--window-ms must be"),
    (["relocalize", "--checkpoint", "c", "--events", "e", "--out", "o", "--max-gap-s", "-1"], "--max-gap-s must be"),
    (["export", "c", "--out", "m.onnx", "--check-samples", "0"], "--check-samples must be a positive integer (at most 256)"),
    (["export", "c", "--out", "m.onnx", "--check-samples", "257"], "--check-samples must be"),
    (["simulate", "o", "--duration", "1e308"], "--duration must be a positive number of seconds, at most 3600"),
    (["simulate", "o", "--rate", "0"], "--rate must be a finite positive number"),
    (["simulate-suite", "o", "--jobs", "0"], "--jobs must be a positive integer"),
    (["images", "s", "--out", "x.npz", "--fraction", "1.5"], "--fraction must be a fraction in (0, 1]"),
    (["inspect", "s", "--sensor-size", "0", "180"], "--sensor-size must be a positive integer (at most 65535)"),
])
def test_a_bad_number_is_refused_at_parse_time_naming_its_flag(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"eventpose: error: {message}") and err.count("\n") == 1, err  # one line, as bad input


def test_relocalize_batch_size_and_its_old_spelling():
    base = ["relocalize", "--checkpoint", "c", "--events", "e", "--out", "o"]
    assert _parse(base).batch_size == 16
    assert _parse([*base, "--batch-size", "4"]).batch_size == 4
    assert _parse([*base, "--batch", "3"]).batch_size == 3


def test_export_out_and_its_old_spelling(capsys):
    assert _parse(["export", "c", "--out", "m.onnx"]).out == "m.onnx"
    assert _parse(["export", "c", "--onnx", "old.onnx"]).out == "old.onnx"
    assert "--onnx is deprecated: use --out" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        _parse(["export", "c"])
    assert "required: --out" in capsys.readouterr().err


def test_the_old_spellings_are_hidden_from_help(capsys):
    for command, old, new in (("relocalize", "--batch ", "--batch-size"), ("export", "--onnx", "--out")):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        text = capsys.readouterr().out
        assert new in text and old not in text


@pytest.mark.parametrize("argv, verbose", [
    (["models"], False), (["-v", "models"], True), (["models", "-v"], True), (["models", "--verbose"], True),
    (["evaluate", "r", "-v"], True), (["relocalize", "--checkpoint", "c", "--events", "e", "--out", "o", "-v"], True),
])
def test_verbose_before_or_after_the_subcommand(argv, verbose):
    assert _parse(argv).verbose is verbose


def test_help_states_the_bounds_and_each_mc_samples_default(capsys):
    texts = {}
    for command in ("evaluate", "relocalize", "export"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        texts[command] = " ".join(capsys.readouterr().out.split())
    assert "1 to 64" in texts["evaluate"] and "1 to 64" in texts["relocalize"]
    assert "1 to 256" in texts["export"]
    assert "default 40" in texts["evaluate"] and "default 0" in texts["relocalize"]


def test_the_simulator_names_are_the_libraries_and_refused_at_parse_time(capsys):
    from eventpose.cli import MOTION_NAMES, SCENE_NAMES
    from eventpose.simulate.scene import SCENES
    from eventpose.simulate.trajectory import MOTIONS

    assert SCENE_NAMES == tuple(SCENES) and MOTION_NAMES == tuple(MOTIONS)
    assert main(["simulate", "/nonexistent/out", "--scene", "forest"]) == 2
    assert "forest" in capsys.readouterr().err


def test_fractions_are_space_separated_like_every_list_and_commas_still_read():
    from eventpose.cli import _parse_fractions
    from eventpose.errors import InputError

    assert _parse_fractions(["0.1", "0.5", "1"]) == _parse_fractions(["0.1,0.5,1"]) == (0.1, 0.5, 1.0)
    assert _parse_fractions(["none"]) == ()
    with pytest.raises(InputError, match="run folders go before it"):
        _parse_fractions(["0.5", "runs/a"])


def test_the_gpu_options_are_flags_of_train_too(tmp_path, monkeypatch):
    """--amp, --channels-last, --compile and --num-workers set the config keys of the same names."""
    import eventpose.training.train as train_module

    seen = {}

    def fake_train(config, sequences, out, **kwargs):
        seen.update(amp=config.amp, channels_last=config.channels_last, compile=config.compile,
                    num_workers=config.num_workers)
        raise SystemExit(0)

    monkeypatch.setattr(train_module, "train", fake_train)
    monkeypatch.setattr(train_module, "check_model", lambda *a, **k: None)
    seq = tmp_path / "seq"
    from eventpose.io import write_sequence
    from eventpose.simulate import simulate_sequence

    write_sequence(seq, simulate_sequence("shapes", "rotation", 0.1, 0))
    with pytest.raises(SystemExit):
        main(["train", "--data", str(seq), "--out", str(tmp_path / "run"), "--amp", "--channels-last",
              "--num-workers", "2", "--no-progress"])
    assert seen == {"amp": True, "channels_last": True, "compile": False, "num_workers": 2}
