"""Optional dependencies: the one message a missing extra gives (require_extra), each feature
that needs one saying it, and pyproject's extras and requirements (no exact torch pin).

A missing package is simulated with ``monkeypatch.setitem(sys.modules, NAME, None)``, which
makes ``import NAME`` raise ImportError as an absent package does."""

from __future__ import annotations

import importlib
import re
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from conftest import expect_input_error, make_sequence

from eventpose.errors import InputError, MissingExtraError, require_extra

ROOT = Path(__file__).resolve().parents[2]
SRC = ROOT / "src" / "eventpose"


def missing(monkeypatch, *names):
    """Make every module in ``names`` (and those below it) look uninstalled."""
    for name in names:
        for loaded in [m for m in sys.modules if m == name or m.startswith(name + ".")]:
            monkeypatch.setitem(sys.modules, loaded, None)
        monkeypatch.setitem(sys.modules, name, None)


# ------------------------------------------------------------------------------------ the helper
def test_require_extra_returns_the_module():
    assert require_extra("json", "plots", "anything") is importlib.import_module("json")


def test_a_missing_module_is_one_line_naming_the_extra(monkeypatch):
    missing(monkeypatch, "onnx")
    with pytest.raises(MissingExtraError) as err:
        require_extra("onnx", "onnx", "ONNX export", path="m.pt")
    assert str(err.value) == "m.pt: ONNX export needs onnx (not installed): pip install 'eventpose[onnx]'"
    # an InputError (the CLI's one line, exit 2) and an ImportError (except ImportError catches it)
    assert isinstance(err.value, InputError) and isinstance(err.value, ImportError)
    assert (err.value.name, err.value.extra) == ("onnx", "onnx")


def test_a_submodule_names_its_package(monkeypatch):
    missing(monkeypatch, "matplotlib")
    expect_input_error(lambda: require_extra("matplotlib.figure", "plots", "drawing plots"),
                       "drawing plots needs matplotlib (not installed): pip install 'eventpose[plots]'")


def test_an_installed_module_that_fails_to_import_says_why(monkeypatch, tmp_path):
    (tmp_path / "broken_optional.py").write_text("import no_such_dependency_here\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    text = expect_input_error(lambda: require_extra("broken_optional", "formats", "reading X"),
                              "reading X needs broken_optional (which fails to import): "
                              "pip install 'eventpose[formats]'", "No module named 'no_such_dependency_here'")
    assert "not installed" not in text


def test_cli_prints_a_missing_extra_as_one_line(monkeypatch, tmp_path, capsys):
    from eventpose.cli import main

    missing(monkeypatch, "onnxruntime")
    code = main(["relocalize", "--checkpoint", str(tmp_path / "m.onnx"), "--events", str(tmp_path / "events.txt"),
                 "--out", str(tmp_path / "poses.txt")])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err == (f"eventpose: error: {tmp_path / 'm.onnx'}: running an ONNX model needs onnxruntime "
                   "(not installed): pip install 'eventpose[onnx]'")


# ------------------------------------------------------------------------------------ each feature
def test_running_an_onnx_model_without_onnxruntime(monkeypatch, tmp_path):
    from eventpose.deploy.predictors import OnnxPredictor, load_predictor, read_onnx_metadata

    missing(monkeypatch, "onnxruntime")
    path = tmp_path / "m.onnx"
    for call in (lambda: load_predictor(path), lambda: OnnxPredictor(path), lambda: read_onnx_metadata(path)):
        expect_input_error(call, str(path), "running an ONNX model needs onnxruntime (not installed): "
                                            "pip install 'eventpose[onnx]'")


@pytest.mark.slow  # imports torch, onnx and onnxscript: seconds
@pytest.mark.parametrize("name", ["onnx", "onnxscript", "onnxruntime"])
def test_export_without_each_onnx_package(monkeypatch, tmp_path, name):
    from eventpose.deploy.export import export_onnx

    missing(monkeypatch, name)
    # named before anything is read (the checkpoint does not exist)
    text = expect_input_error(lambda: export_onnx(tmp_path / "no.pt", tmp_path / "m.onnx"),
                              f"needs {name} (not installed): pip install 'eventpose[onnx]'")
    assert text.startswith("checking an ONNX export" if name == "onnxruntime" else "ONNX export")
    assert not (tmp_path / "m.onnx").exists()


@pytest.mark.slow
def test_export_without_a_check_needs_no_onnxruntime(monkeypatch, tmp_path):
    from eventpose.deploy.export import export_onnx

    missing(monkeypatch, "onnxruntime")
    pytest.importorskip("onnxscript")
    with pytest.raises(FileNotFoundError):  # past the extras: the checkpoint is what is missing
        export_onnx(tmp_path / "no.pt", tmp_path / "m.onnx", check=False)


def test_plots_without_matplotlib(monkeypatch, tmp_path):
    from eventpose.evaluation import plots

    missing(monkeypatch, "matplotlib")
    assert isinstance(plots.missing_matplotlib(), MissingExtraError)
    errors = {"a": (np.ones(3), np.ones(3))}
    expect_input_error(lambda: plots.plot_error_boxplots(errors, tmp_path / "box.png"),
                       "drawing plots needs matplotlib (not installed): pip install 'eventpose[plots]'")
    assert not (tmp_path / "box.png").exists()


def test_the_simulator_without_opencv(monkeypatch):
    missing(monkeypatch, "cv2")
    for loaded in [m for m in sys.modules if m == "eventpose.simulate" or m.startswith("eventpose.simulate.")]:
        monkeypatch.delitem(sys.modules, loaded)  # imported afresh here, put back afterwards
    expect_input_error(lambda: importlib.import_module("eventpose.simulate"),
                       "the event simulator needs cv2 (not installed): pip install 'eventpose[simulate]'")


def test_drawing_event_images_without_opencv(monkeypatch, tiny_sequence, tmp_path):
    from eventpose.evaluation.summary import draw_event_images

    missing(monkeypatch, "cv2")
    expect_input_error(lambda: draw_event_images(tiny_sequence, tmp_path / "view.png"), str(tmp_path / "view.png"),
                       "drawing event images needs cv2 (not installed): pip install 'eventpose[simulate]'")


@pytest.mark.slow
def test_tensorboard_asked_for_without_the_package(monkeypatch, tiny_sequence, tmp_path):
    from test_train import tiny_config

    from eventpose.training.train import train

    missing(monkeypatch, "tensorboard")
    expect_input_error(lambda: train(tiny_config("tensorboard=true", "optim.epochs=1"), [tiny_sequence],
                                     tmp_path / "run", progress=False),
                       "tensorboard = true needs tensorboard (not installed): pip install 'eventpose[tensorboard]'")
    assert not (tmp_path / "run" / "checkpoints").exists()


@pytest.mark.slow
def test_tensorboard_asked_for_logs_each_epoch(tiny_sequence, tmp_path):
    pytest.importorskip("tensorboard")
    from test_train import tiny_config

    from eventpose.training.train import train

    train(tiny_config("tensorboard=true", "optim.epochs=1"), [tiny_sequence], tmp_path / "run", progress=False)
    assert list((tmp_path / "run" / "tensorboard").glob("events.out.tfevents.*"))


@pytest.mark.slow
def test_evaluate_without_matplotlib_writes_the_tables_and_says_so_once(monkeypatch, tmp_path, caplog):
    from test_evaluate import build_run

    from eventpose.evaluation import evaluate
    from eventpose.io import write_sequence

    seq_folder = write_sequence(tmp_path / "tiny", make_sequence(num_poses=61, seed=3))
    runs = [build_run(tmp_path, seq_folder, name=name) for name in ("a", "b")]
    missing(monkeypatch, "matplotlib")
    evaluate._warn_once.cache_clear()
    with caplog.at_level("WARNING", logger=evaluate.__name__):
        results = [evaluate.evaluate_run(run, fractions=(1.0,)) for run in runs]
    for run, result in zip(runs, results):
        assert result["files"]["plots"] == []
        assert (run / "eval" / "table.md").is_file() and (run / "eval" / "results.json").is_file()
        assert not list((run / "eval").glob("*.png"))
    said = [r.getMessage() for r in caplog.records if "matplotlib" in r.getMessage()]
    assert said == ["drawing plots needs matplotlib (not installed): pip install 'eventpose[plots]'; "
                    "the tables are written without the plots"]
    evaluate._warn_once.cache_clear()


# ------------------------------------------------------------------------------------ pyproject
def pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_torch_is_a_range_not_a_pin():
    torch = [r for r in pyproject()["project"]["dependencies"] if re.match(r"torch\b", r)]
    assert len(torch) == 1 and "==" not in torch[0] and ">=" in torch[0], torch


def test_heavy_and_optional_packages_are_extras_only():
    project = pyproject()["project"]
    core = {re.match(r"[\w.-]+", r).group(0).lower() for r in project["dependencies"]}
    assert core == {"numpy", "pyarrow", "tqdm", "torch"}
    extras = project["optional-dependencies"]
    assert set(extras) >= {"formats", "simulate", "plots", "onnx", "tensorboard", "all", "test", "bench"}
    named = {e for group in re.findall(r"eventpose\[([\w,]+)\]", " ".join(extras["all"])) for e in group.split(",")}
    assert named == set(extras) - {"all", "test", "bench"}


def test_every_extra_the_code_names_exists():
    """Each ``require_extra(MODULE, EXTRA, ...)`` in the package names an extra of pyproject, and
    that extra brings MODULE's distribution."""
    extras = pyproject()["project"]["optional-dependencies"]
    distribution = {"cv2": "opencv-python-headless", "torch": "tensorboard"}
    calls = [(m, e) for path in SRC.rglob("*.py") if path.name != "errors.py"  # (its doctest names a made-up module)
             for m, e in re.findall(r'require_extra\(\s*"([\w.]+)"(?: if \w+ else "[\w.]+")?,\s*"(\w+)"',
                                    path.read_text())]
    assert {e for _, e in calls} == {"formats", "simulate", "plots", "onnx", "tensorboard"}
    for module, extra in calls:
        top = module.partition(".")[0]
        wanted = distribution.get(top, top)
        assert any(re.match(rf"{re.escape(wanted)}\b", r) for r in extras[extra]), (module, extra)
