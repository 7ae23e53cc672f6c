"""Progress as a user sees it: bars only on a terminal (never into a log file), one bar for a
suite simulated in worker processes, and a quick `eventpose models`."""

import json
import subprocess
import sys

import pytest

import eventpose.cli as cli
from eventpose.cli import main

LONG = ("simulate", "simulate-suite", "demo", "reproduce", "train", "prepare", "evaluate", "relocalize", "export")


def _captured(monkeypatch, module, name):
    """Replace ``module.name`` by a stub that records its keyword arguments."""
    calls = []

    def stub(*args, **kwargs):
        calls.append(kwargs)
        return []

    monkeypatch.setattr(module, name, stub)
    return calls


@pytest.mark.parametrize("tty", [False, True], ids=["log file", "terminal"])
def test_simulate_draws_a_bar_only_on_a_terminal(tmp_path, monkeypatch, tty, capsys):
    import eventpose.simulate as simulate

    monkeypatch.setattr(sys.stderr, "isatty", lambda: tty, raising=False)
    calls = []
    monkeypatch.setattr(simulate, "write_simulated_sequence", lambda *a, **k: calls.append(k) or tmp_path / "out")
    assert main(["simulate", str(tmp_path / "out")]) == 0
    assert main(["simulate", str(tmp_path / "out"), "--no-progress"]) == 0
    assert [c["progress"] for c in calls] == [tty, False]
    suite = _captured(monkeypatch, simulate, "simulate_suite")
    assert main(["simulate-suite", str(tmp_path / "suite"), "--jobs", "2"]) == 0
    assert suite[0]["progress"] is tty and suite[0]["jobs"] == 2  # a bar with --jobs too


def test_train_draws_no_bar_into_a_log_file(monkeypatch):
    monkeypatch.setattr(sys.stderr, "isatty", lambda: False, raising=False)

    class Args:
        no_progress = False

    assert cli._progress(Args) is False
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    assert cli._progress(Args) is True
    Args.no_progress = True
    assert cli._progress(Args) is False


def test_no_long_command_passes_a_bare_no_progress():
    """Every long command asks _progress (terminal and flag), none `not args.no_progress` alone."""
    import inspect

    for name in LONG:
        source = inspect.getsource(cli.COMMANDS[name][1])
        assert "progress=not args.no_progress" not in source, name
        assert "progress=sys.stderr.isatty()" not in source, name
        flags = {f for a in cli.build_parser()._subparsers._group_actions[0].choices[name]._actions
                 for f in a.option_strings}
        assert "--no-progress" in flags, name


def test_simulate_suite_in_workers_counts_the_sequences_done(tmp_path, monkeypatch, capsys):
    """--jobs 2 used to be silent until the end: one bar, sequences done of N."""
    import eventpose.simulate.sequence as sequence

    bars = []

    class Bar:
        def __init__(self, total, **kwargs):
            self.total, self.n, self.kwargs, self.closed = total, 0, kwargs, False
            bars.append(self)

        def update(self, n):
            self.n += n

        def close(self):
            self.closed = True

    import eventpose.progress as progress

    monkeypatch.setattr(progress, "progress_bar", lambda total, **kw: Bar(total, **kw) if kw.get("enabled") else None)
    names = ("shapes_rotation", "shapes_translation")
    folders = sequence.simulate_suite(tmp_path / "suite", 0.05, 0, progress=True, names=names, jobs=2,
                                      width=24, height=18)
    assert [f.name for f in folders] == list(names)
    assert len(bars) == 1 and bars[0].total == 2 and bars[0].n == 2 and bars[0].closed
    assert bars[0].kwargs["unit"] == "seq"


def test_models_counts_equal_the_built_models(capsys):
    import torch

    from eventpose.models import create_model
    from eventpose.models.registry import count_parameters

    assert main(["models", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    for row in rows:
        if row["name"] == "splstm-vgg16":
            with torch.device("meta"):  # its structure, initialised as torch does (seconds on CPU)
                model = create_model(row["name"])
        else:
            model = create_model(row["name"])  # built for real, on the CPU, initialised
        assert row["num_parameters"] == count_parameters(model), row["name"]
        assert row["input_size"] == list(model.input_size)


@pytest.mark.slow
def test_models_is_quick_and_counts_vgg16_as_built(capsys):
    """`eventpose models` builds nothing for real and imports no torch._dynamo (the initialisers
    on the meta device did: seconds); VGG16's count is the CPU-built model's."""
    code = ("import sys, time; t = time.perf_counter(); from eventpose.models import describe_models; "
            "import torch; t = time.perf_counter(); describe_models(); "
            "assert 'torch._dynamo' not in sys.modules; print(time.perf_counter() - t)")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    assert float(out) < 2.0
    from eventpose.models import create_model, describe_models
    from eventpose.models.registry import count_parameters

    vgg = next(r for r in describe_models() if r["name"] == "splstm-vgg16")
    assert vgg["num_parameters"] == count_parameters(create_model("splstm-vgg16")) == 135_250_631
