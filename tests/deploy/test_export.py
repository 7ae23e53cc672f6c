"""ONNX export: the exported pipeline gives evaluation's poses, carries its description, fails safe."""

import json

import numpy as np
import pytest

pytest.importorskip("onnxruntime")
pytest.importorskip("onnxscript")

from eventpose.cli import main  # noqa: E402
from eventpose.config import load_config  # noqa: E402
from eventpose.data.datasets import EventWindowDataset, PoseNormalizer  # noqa: E402
from eventpose.data.windows import sequence_windows
from eventpose.deploy import export as export_module  # noqa: E402
from eventpose.deploy.export import export_onnx
from eventpose.deploy.predictors import OnnxPredictor, read_onnx_metadata
from eventpose.errors import InputError  # noqa: E402
from eventpose.geometry import quaternion_angle_deg  # noqa: E402
from eventpose.models.inference import predict_poses  # noqa: E402
from eventpose.runs.checkpoint import load_checkpoint, model_from_checkpoint  # noqa: E402
from eventpose.training.train import train  # noqa: E402

SMALL = ["model.options.channels=[8, 8, 16]", "model.options.feature_dim=64", "optim.batch_size=8",
         "optim.epochs=1", "optim.lr=3e-3"]


def _train(sequence, out, *extra):
    config = load_config(None, SMALL + list(extra))
    train(config, [sequence], out, progress=False)
    return out


@pytest.fixture(scope="module")
def resized_run(tmp_path_factory):
    """splstm-compact whose input (22 x 20) differs from the sensor (18 x 24) both ways, on 3
    replicated channels: the graph must resize and replicate exactly as the Dataset does."""
    from conftest import make_sequence

    out = tmp_path_factory.mktemp("export") / "run"
    return _train(make_sequence(), out, "model.options.input_size=[22, 20]", "model.options.num_rows=8",
                  "model.options.hidden_size=16", "model.options.fc_dim=32", "data.channels=3")


def _dataset_poses(run, sequence):
    """Poses of every window of ``sequence`` the way `eventpose evaluate` computes them."""
    ckpt = load_checkpoint(run)
    model = model_from_checkpoint(ckpt)
    windows = sequence_windows(sequence)
    channels = ckpt.config.data.channels or ckpt.model_args["in_channels"]
    dataset = EventWindowDataset(sequence, windows, input_size=model.input_size, channels=channels,
                                 normalizer=PoseNormalizer.from_dict(ckpt.normalizer))
    return dataset, predict_poses(model, dataset).poses


@pytest.mark.slow
def test_exported_graph_gives_the_evaluation_poses(resized_run, tiny_sequence, tmp_path):
    out = tmp_path / "model.onnx"
    report = export_onnx(resized_run, out)
    assert out.exists() and report.size_bytes == out.stat().st_size
    assert report.input_shape == (1, 18, 24) and report.checked
    assert report.max_position_diff_m <= export_module.POSITION_TOLERANCE_M
    assert report.max_orientation_diff_deg <= export_module.ORIENTATION_TOLERANCE_DEG
    assert report.onnxruntime_ms > 0 and report.torch_ms > 0

    dataset, expected = _dataset_poses(resized_run, tiny_sequence)
    sensor = EventWindowDataset(tiny_sequence, dataset.windows)  # the event images at sensor size, one channel
    raw = sensor.images(np.arange(len(sensor))).numpy()
    predictor = OnnxPredictor(out, threads=1)
    got = predictor.predict(raw[:, 0])  # (B, H, W) is taken as one channel
    np.testing.assert_allclose(got[:, :3], expected[:, :3], atol=1e-5)
    assert quaternion_angle_deg(got[:, 3:], expected[:, 3:]).max() < 1e-2
    assert np.allclose(np.linalg.norm(got[:, 3:], axis=1), 1) and (got[:, 6] >= 0).all()
    # the batch axis is dynamic: one at a time gives the same poses
    np.testing.assert_allclose(predictor.predict(raw[:1]), got[:1], atol=1e-6)


@pytest.mark.slow
def test_metadata_describes_the_pipeline(resized_run, tmp_path):
    out = tmp_path / "m.onnx"
    export_onnx(resized_run, out, check=False)
    meta = read_onnx_metadata(out)
    ckpt = load_checkpoint(resized_run)
    assert meta["format"] == export_module.FORMAT
    assert meta["model_args"]["name"] == "splstm-compact" and meta["model_args"]["input_size"] == [22, 20]
    assert meta["representation"] == "polarity" and meta["sensor_shape"] == [18, 24]
    assert meta["channels"] == 1 and meta["model_channels"] == 3
    assert meta["normalizer"] == ckpt.normalizer and meta["sequences"] == ["tiny"]
    assert meta["window_s"] == pytest.approx(0.005)
    predictor = OnnxPredictor(out)
    assert predictor.sensor_shape == (18, 24) and predictor.input_shape == (1, 18, 24)
    with pytest.raises(ValueError, match=r"\(1, 18, 24\) expected"):
        predictor.predict(np.zeros((2, 1, 24, 18), np.float32))


@pytest.mark.slow
def test_multichannel_representation_and_a_plain_head(tiny_sequence, tmp_path):
    run = _train(tiny_sequence, tmp_path / "run", "model.name=posenet-compact", "model.options.input_size=[18, 24]",
                 "model.options.fc_dim=32", "data.representation=voxel")
    out = tmp_path / "voxel.onnx"
    report = export_onnx(run, out, check_samples=3)
    assert report.model == "posenet-compact" and report.input_shape == (5, 18, 24)
    assert report.max_position_diff_m <= export_module.POSITION_TOLERANCE_M
    dataset, expected = _dataset_poses(run, tiny_sequence)
    got = OnnxPredictor(out).predict(dataset.images(np.arange(len(dataset))).numpy())
    np.testing.assert_allclose(got[:, :3], expected[:, :3], atol=1e-5)


@pytest.mark.slow
def test_a_failed_parity_check_writes_nothing(resized_run, tmp_path, monkeypatch):
    out = tmp_path / "bad.onnx"
    out.write_bytes(b"an older export the user keeps")
    monkeypatch.setattr(export_module, "POSITION_TOLERANCE_M", -1.0)
    with pytest.raises(RuntimeError, match="disagrees with torch"):
        export_onnx(resized_run, out, force=True)  # replacing it, asked for: a failed check still keeps it
    assert out.read_bytes() == b"an older export the user keeps"
    assert [p.name for p in tmp_path.iterdir()] == ["bad.onnx"]  # no temporary file left


@pytest.mark.slow
def test_cli_export_json(resized_run, tmp_path, capsys):
    out = tmp_path / "cli.onnx"
    assert main(["export", str(resized_run), "--out", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["path"] == str(out) and report["model"] == "splstm-compact" and out.exists()
    assert report["max_position_diff_m"] <= export_module.POSITION_TOLERANCE_M


def test_cli_export_onto_an_existing_file_needs_force(resized_run, tmp_path, capsys):
    out = tmp_path / "mine.onnx"
    out.write_bytes(b"mine")
    assert main(["export", str(resized_run), "--out", str(out), "--no-check"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{out}: exists already: give --force" in err[0]
    assert out.read_bytes() == b"mine"  # refused before anything was read or written
    assert main(["export", str(resized_run), "--out", str(out), "--no-check", "--force"]) == 0
    assert out.read_bytes() != b"mine"


def test_cli_export_bad_checkpoint_is_one_line(tmp_path, capsys):
    bad = tmp_path / "broken.pt"
    bad.write_bytes(b"not a checkpoint")
    assert main(["export", str(bad), "--out", str(tmp_path / "x.onnx")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("eventpose: error: ") and "broken.pt" in err[0]
    assert not (tmp_path / "x.onnx").exists()


@pytest.mark.parametrize("opset", ["0", "7", "17", "99"])
def test_cli_export_an_opset_outside_the_exporters_is_one_line(resized_run, tmp_path, capsys, opset):
    """torch's exporter writes opset 18 and up (asked for less, it silently kept 18); the newest
    is onnx's: refused in one line that states the range, before anything is traced or written."""
    import onnx

    newest = onnx.defs.onnx_opset_version()
    out = tmp_path / "x.onnx"
    assert main(["export", str(resized_run), "--out", str(out), "--opset", opset.replace("99", str(newest + 1))]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("eventpose: error: "), err
    assert f"the ONNX opset must be 18 to {newest}" in err, err
    assert not out.exists() and list(tmp_path.iterdir()) == []
    with pytest.raises(InputError, match="opset must be 18 to"):
        export_onnx(resized_run, out, opset=True)


def test_a_foreign_onnx_file_is_an_input_error(tmp_path):
    import onnx
    from onnx import TensorProto, helper

    graph = helper.make_graph([helper.make_node("Identity", ["a"], ["b"])], "g",
                              [helper.make_tensor_value_info("a", TensorProto.FLOAT, [1])],
                              [helper.make_tensor_value_info("b", TensorProto.FLOAT, [1])])
    path = tmp_path / "other.onnx"
    # an opset this onnxruntime reads (onnx's default can be newer than the runtime's newest)
    model = helper.make_model(graph, ir_version=10, opset_imports=[helper.make_opsetid("", 18)])
    onnx.save_model(model, str(path))
    with pytest.raises(InputError, match="not an eventpose export"):
        OnnxPredictor(path)
    (tmp_path / "junk.onnx").write_bytes(b"junk")
    with pytest.raises(InputError, match="junk.onnx"):
        read_onnx_metadata(tmp_path / "junk.onnx")


@pytest.mark.slow
def test_relocalize_with_the_onnx_file_gives_the_checkpoints_poses(resized_run, tmp_path, capsys):
    from conftest import make_sequence

    from eventpose.io import read_groundtruth, write_sequence

    seq = write_sequence(tmp_path / "seq", make_sequence(seed=3), write_header=True)
    onnx_path = tmp_path / "model.onnx"
    export_onnx(resized_run, onnx_path, check=False)
    outs = {}
    for name, checkpoint in (("torch", resized_run), ("onnx", onnx_path)):
        outs[name] = tmp_path / f"{name}.txt"
        assert main(["relocalize", "--checkpoint", str(checkpoint), "--events", str(seq), "--out", str(outs[name]),
                     "--threads", "1"]) == 0
    torch_poses, onnx_poses = read_groundtruth(outs["torch"]), read_groundtruth(outs["onnx"])
    assert len(onnx_poses.t) == 40
    np.testing.assert_array_equal(onnx_poses.t, torch_poses.t)
    np.testing.assert_allclose(onnx_poses.position, torch_poses.position, atol=1e-5)
    assert quaternion_angle_deg(onnx_poses.quaternion, torch_poses.quaternion).max() < 1e-2


def test_training_and_evaluating_on_a_missing_device_is_one_line(resized_run, tiny_sequence, tmp_path, capsys):
    from eventpose.io import write_sequence

    data = write_sequence(tmp_path / "tiny", tiny_sequence)
    assert main(["evaluate", str(resized_run), "--data", str(data), "--device", "nosuch"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["eventpose: error: not a torch device (cpu, cuda, cuda:1, mps, ...) (nosuch)"]
    with pytest.raises(InputError, match="no cuda device here"):
        train(load_config(None, SMALL + ["device=cuda"]), [tiny_sequence], tmp_path / "r", progress=False)


@pytest.mark.slow
def test_the_two_branch_model_of_the_novel_recipe_exports_and_relocalizes(tiny_sequence, tmp_path, capsys):
    """branches=2 (configs/novel.toml): the exported graph gives the checkpoint's poses."""
    run = _train(tiny_sequence, tmp_path / "run", "model.options.branches=2", "model.options.input_size=[9, 12]",
                 "model.options.num_rows=8", "model.options.hidden_size=16", "model.options.fc_dim=32")
    out = tmp_path / "two.onnx"
    report = export_onnx(run, out, check_samples=3)
    assert report.checked and report.max_position_diff_m <= export_module.POSITION_TOLERANCE_M
    assert report.max_orientation_diff_deg <= export_module.ORIENTATION_TOLERANCE_DEG
    dataset, expected = _dataset_poses(run, tiny_sequence)
    sensor = EventWindowDataset(tiny_sequence, dataset.windows)  # sensor size: the graph resizes to 9 x 12
    got = OnnxPredictor(out).predict(sensor.images(np.arange(len(sensor))).numpy())
    np.testing.assert_allclose(got[:, :3], expected[:, :3], atol=1e-5)
    assert quaternion_angle_deg(got[:, 3:], expected[:, 3:]).max() < 1e-2


POINTS = ['data.representation="points"', "data.representation_options.num_points=64", "model.options.num_points=64",
          "model.options.num_subwindows=4", "model.options.levels=[[8, 4, [8, 16]], [2, 2, [16]]]",
          "model.options.global_widths=[32]", "model.options.hidden_size=16", "model.options.fc_dim=32"]
#: small options of every registered model, so that each trains an epoch and exports in seconds
FAMILIES = {
    "splstm-compact": ["model.options.channels=[8, 8, 16]", "model.options.feature_dim=64", "model.options.num_rows=8",
                       "model.options.hidden_size=16", "model.options.fc_dim=32"],
    "splstm-vgg16": ["model.options.input_size=[32, 32]", "model.options.feature_dim=64", "model.options.num_rows=8",
                     "model.options.hidden_size=16", "model.options.fc_dim=32"],
    "posenet-compact": ["model.options.channels=[8, 8, 16]", "model.options.feature_dim=64",
                        "model.options.fc_dim=32"],
    "posenet": ["model.options.input_size=[64, 64]", "model.options.fc_dim=32"],
    "bayesian-posenet": ["model.options.input_size=[64, 64]", "model.options.fc_dim=32"],
    "retrieval-compact": ["model.options.channels=[8, 8, 16]", "model.options.feature_dim=64",
                          "model.options.descriptor_dim=16", "model.options.embedding_dim=16",
                          "model.options.fc_dim=32"],
    "pep-tiny": POINTS,
    "pep-compact": POINTS,
}


def test_the_families_cover_every_registered_model():
    from eventpose.models import describe_models

    assert sorted(FAMILIES) == sorted(row["name"] for row in describe_models())


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(FAMILIES))
def test_every_model_exports_from_the_cli(name, tmp_path, capsys):
    """A point model's export wrote its .onnx, then exited 2 with "not enough values to unpack
    (expected 3, got 2)": the summary took every input for an image."""
    from conftest import make_sequence

    config = load_config(None, [f'model.name="{name}"', *FAMILIES[name], "optim.batch_size=8", "optim.epochs=1",
                                "data.max_train_images=8"])
    train(config, [make_sequence()], tmp_path / "run", progress=False)
    capsys.readouterr()
    out = tmp_path / "m.onnx"
    assert main(["export", str(tmp_path / "run"), "--out", str(out), "--check-samples", "2"]) == 0
    lines = capsys.readouterr().out.splitlines()
    shape = "4, 64" if name.startswith("pep") else None
    assert lines[0].startswith(f"{out}: {name}, ") and "-> poses (batch, 7)" in lines[0], lines
    if shape:
        assert f"input event_images (batch, {shape})" in lines[0] and lines[1].startswith("parity on 2 point sets")
    else:
        assert lines[1].startswith("parity on 2 event images")
    assert read_onnx_metadata(out)["model_args"]["name"] == name
