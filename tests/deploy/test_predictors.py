"""Predictors: a checkpoint (torch) or an export (ONNX Runtime) behind one protocol, picked by the
path; the old import paths still hand out the same objects."""

import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import expect_input_error as expect
from conftest import make_sequence

from eventpose.config import load_config
from eventpose.data.datasets import PoseNormalizer, model_input
from eventpose.data.representations import represent
from eventpose.data.windows import windows_fixed_duration
from eventpose.deploy.predictors import (
    OnnxPredictor,
    Predictor,
    TorchPredictor,
    load_predictor,
)
from eventpose.models import create_model
from eventpose.runs.checkpoint import save_checkpoint

SHAPE = (18, 24)  # (height, width) of conftest's sequences
TINY = dict(input_size=[20, 22], channels=[8, 8, 16], feature_dim=64, num_rows=8, hidden_size=16, fc_dim=32)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A run folder whose checkpoint is an untrained tiny splstm-compact (input 20 x 22, not the
    sensor's 18 x 24; 3 replicated channels) with a normaliser that moves positions."""
    torch.manual_seed(0)
    model = create_model("splstm-compact", **TINY, in_channels=3)
    config = load_config().to_dict()
    config["data"]["channels"] = 3
    folder = tmp_path_factory.mktemp("predictors") / "run"
    save_checkpoint({"model_args": model.model_args, "model_state": model.state_dict(), "config": config,
                     "normalizer": PoseNormalizer((1.0, 2.0, 3.0), (0.5, 0.25, 2.0)).to_dict(),
                     "sequences": [{"name": "tiny", "width": SHAPE[1], "height": SHAPE[0], "window_s": 0.004}],
                     "epoch": 0}, folder / "checkpoints" / "best.pt")
    return folder


def _images():
    seq = make_sequence()
    return represent("polarity", seq.events, windows_fixed_duration(seq.events.t, 0.004), SHAPE)


def test_load_predictor_of_a_checkpoint_is_the_torch_pipeline(run):
    predictor = load_predictor(run)
    assert isinstance(predictor, TorchPredictor) and isinstance(predictor, Predictor)
    assert predictor.sensor_shape == SHAPE and predictor.window_s == 0.004  # (H, W), from the checkpoint
    assert predictor.representation == "polarity" and predictor.input_size == (20, 22) and predictor.channels == 3
    images = _images()
    poses = predictor.predict(images)
    # by hand: resize nearest to the model's input, replicate to 3 channels, denormalise
    x = torch.nn.functional.interpolate(torch.from_numpy(images), size=(20, 22), mode="nearest").expand(-1, 3, -1, -1)
    with torch.no_grad():
        raw = predictor.model(x.contiguous()).numpy().astype(np.float64)
    np.testing.assert_allclose(poses[:, :3], raw[:, :3] * [0.5, 0.25, 2.0] + [1.0, 2.0, 3.0], atol=1e-6)
    q = raw[:, 3:] / np.linalg.norm(raw[:, 3:], axis=1, keepdims=True)
    q = np.where(q[:, 3:] < 0, -q, q)
    np.testing.assert_allclose(poses[:, 3:], q, atol=1e-6)
    with pytest.raises(ValueError, match=r"event images of shape \(B, C, 18, 24\) expected"):
        predictor.predict(images[:, :, :10])
    assert predictor.predict(images[:0]).shape == (0, 7)


def test_model_input_resizes_nearest_and_replicates_channels():
    images = torch.tensor([[[[0.0, 0.5], [1.0, 0.5]]]])  # (1, 1, 2, 2)
    x = model_input(images, (4, 4), 3)
    assert x.shape == (1, 3, 4, 4) and x.is_contiguous()
    assert x[0, 2].tolist() == [[0.0, 0.0, 0.5, 0.5], [0.0, 0.0, 0.5, 0.5], [1.0, 1.0, 0.5, 0.5], [1.0, 1.0, 0.5, 0.5]]
    assert model_input(images, None, 1) is images  # nothing to do: the very tensor


@pytest.mark.slow
def test_load_predictor_of_an_export_is_onnx_runtime_and_agrees(run, tmp_path):
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnxscript")
    from eventpose.deploy.export import export_onnx

    path = tmp_path / "tiny.onnx"
    export_onnx(run, path, check=False)
    predictor = load_predictor(path, threads=1)
    assert isinstance(predictor, OnnxPredictor) and isinstance(predictor, Predictor)
    assert predictor.sensor_shape == SHAPE and predictor.window_s == 0.004 and predictor.representation == "polarity"
    images = _images()
    np.testing.assert_allclose(predictor.predict(images), TorchPredictor(run).predict(images), atol=1e-5)
    expect(lambda: load_predictor(path, mc_samples=4), str(path), "Monte-Carlo sampling needs the checkpoint")
    expect(lambda: load_predictor(path, device="cuda"), str(path), "runs on the CPU here (device 'cuda' asked for)")


def test_the_stream_and_the_predictors_import_no_torch():
    # an ONNX export relocalizes without torch: only TorchPredictor and the checkpoint's I/O import it
    code = ("import sys; import eventpose.deploy.stream, eventpose.deploy.predictors, eventpose.runs.checkpoint; "
            "assert 'torch' not in sys.modules, 'torch imported'")
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)


def test_a_sensor_is_a_height_by_width_shape_inside_and_a_width_by_height_size_at_the_edge():
    from eventpose.types import Sequence, shape_to_size, size_to_shape

    assert size_to_shape((240, 180)) == (180, 240) == Sequence("s", None, width=240, height=180).shape
    assert shape_to_size((180, 240)) == (240, 180)
    assert shape_to_size(size_to_shape([346, 260])) == (346, 260)  # a list from the command line too


@pytest.mark.parametrize("name, what", [("config.toml", "config"), ("split.json", "split"),
                                        ("metrics.csv", "metrics")])
def test_a_runs_other_files_are_refused_naming_what_to_give(tmp_path, name, what):
    run = tmp_path / "RUN"
    run.mkdir()
    (run / name).write_text("seed = 0\n")
    expect(lambda: load_predictor(run / name), f"{run / name}: a run's {what}, not a checkpoint: give the run "
                                               f"folder {run} or {run / 'checkpoints' / 'best.pt'}")


# ------------------------------------------------------------------- ONNX files not ours
def _tiny_onnx(path, *, opset=17, ir_version=8, inputs=("x",), outputs=("y",), metadata=None):
    """A one-node graph (Relu) built with onnx.helper: another tool's file, or one that carries
    eventpose's metadata keys (``metadata``: key without the prefix -> its stored text)."""
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper

    graph = helper.make_graph([helper.make_node("Relu", [inputs[0]], [outputs[0]])], "g",
                              [helper.make_tensor_value_info(n, TensorProto.FLOAT, [1, 2]) for n in inputs],
                              [helper.make_tensor_value_info(n, TensorProto.FLOAT, [1, 2]) for n in outputs])
    model = helper.make_model(graph, ir_version=ir_version, opset_imports=[helper.make_opsetid("", opset)])
    if metadata is not None:
        helper.set_model_props(model, {f"eventpose.{k}": v for k, v in metadata.items()})
    onnx.save_model(model, str(path))
    return path


GOOD_METADATA = {"format": '"eventpose-onnx/1"', "model_args": '{"name": "splstm-compact"}',
                 "representation": '"paper"', "representation_options": "{}", "sensor_shape": "[18, 24]",
                 "channels": "1", "window_s": "0.005"}


@pytest.mark.parametrize("case, parts", [
    ("foreign", ["not an eventpose export (no metadata key 'eventpose.format'; the graph's inputs: x)"]),
    ("opset", ["opset 99 is newer than this onnxruntime", "supports ("]),
    ("ir", ["ONNX IR version 99 is newer than this onnxruntime", "supports ("]),
    ("junk", ["not a readable ONNX file (onnxruntime: ", "Protobuf parsing failed"]),
    ("inputs", ["not an eventpose export: the graph's inputs are x and its outputs y (event_images -> poses expected)"]),
    ("format", ["metadata key 'eventpose.format' is not \"eventpose-onnx/1\"", "(\"eventpose-onnx/0\")"]),
    ("json", ["metadata key 'eventpose.window_s' is not JSON (five ms)"]),
    ("missing", ["no metadata key 'eventpose.sensor_shape' ([height, width], positive integers)"]),
    ("type", ["metadata key 'eventpose.channels' must be a positive integer (\"1\")"]),
])
def test_an_onnx_file_that_is_not_an_eventpose_export_says_what_is_wrong(tmp_path, case, parts):
    """Each names the file and what is wrong with it (it was "not a readable ONNX file: Fail",
    or a KeyError / json error for bad metadata)."""
    path = tmp_path / f"{case}.onnx"
    io_names = {"inputs": ("event_images",), "outputs": ("poses",)}
    meta = dict(GOOD_METADATA)
    if case == "foreign":
        _tiny_onnx(path)
    elif case == "opset":
        _tiny_onnx(path, opset=99)
    elif case == "ir":
        _tiny_onnx(path, ir_version=99)
    elif case == "junk":
        path.write_bytes(b"\x08\x07 not a protobuf" * 4)
    elif case == "inputs":
        _tiny_onnx(path, metadata=meta)
    else:
        if case == "format":
            meta["format"] = '"eventpose-onnx/0"'
        elif case == "json":
            meta["window_s"] = "five ms"
        elif case == "missing":
            del meta["sensor_shape"]
        elif case == "type":
            meta["channels"] = '"1"'
        _tiny_onnx(path, metadata=meta, **io_names)
    from eventpose.deploy.predictors import read_onnx_metadata

    for load in (OnnxPredictor, read_onnx_metadata):
        expect(lambda: load(path), f"{path}: ", *parts)


def test_a_tiny_graph_with_good_metadata_loads(tmp_path):
    path = _tiny_onnx(tmp_path / "good.onnx", metadata=GOOD_METADATA, inputs=("event_images",), outputs=("poses",))
    predictor = OnnxPredictor(path)
    assert (predictor.sensor_shape, predictor.channels, predictor.window_s) == ((18, 24), 1, 0.005)
