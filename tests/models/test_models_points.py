"""The point models (eventpose.models.points): shapes, the order invariance the encoder claims,
learning, and the whole pipeline: train, evaluate, relocalize, export."""

import csv

import numpy as np
import pytest
import torch
from conftest import make_sequence

from eventpose.config import load_config
from eventpose.data.representations import represent
from eventpose.models import create_model
from eventpose.models.points import (
    PointSetEncoder,
    farthest_point_sample,
    square_distances,
    stride_sample,
)
from eventpose.training.losses import build_loss
from eventpose.training.train import train

#: a model small enough for tests: 64 points, 4 sub-windows of 16
SMALL_MODEL = dict(num_points=64, num_subwindows=4, levels=((8, 4, (8, 16)), (2, 2, (16,))), global_widths=(32,),
                   hidden_size=16, fc_dim=32)
SMALL = ["data.representation=\"points\"", "data.representation_options.num_points=64",
         "model.options.num_points=64", "model.options.num_subwindows=4",
         "model.options.levels=[[8, 4, [8, 16]], [2, 2, [16]]]", "model.options.global_widths=[32]",
         "model.options.hidden_size=16", "model.options.fc_dim=32", "optim.batch_size=8", "optim.lr=3e-3"]


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def points_batch(batch=3, num_points=64, channels=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(batch, channels, num_points, generator=g)
    x[:, 2] = x[:, 2].sort(dim=1).values  # time order, as the representation gives
    if channels == 4:
        x[:, 3] = torch.where(x[:, 3] < 0.5, -1.0, 1.0)
    return x


def config(name, *extra):
    return load_config(None, [f"model.name={name}", *SMALL, *extra])


def test_shapes_and_registry():
    for name in ("pep-compact", "pep-tiny"):
        model = create_model(name).eval()
        assert model.input_size == (1024,) and model.model_args["in_channels"] == 4
        with torch.no_grad():
            assert model(points_batch(2, 1024)).shape == (2, 7)
    model = create_model("pep-compact", **SMALL_MODEL, in_channels=3, branches=2).eval()
    with torch.no_grad():
        assert model(points_batch(2, 64, 3)).shape == (2, 7)
    rebuilt = create_model(**model.model_args)
    assert sum(p.numel() for p in rebuilt.parameters()) == sum(p.numel() for p in model.parameters())
    # local_norm: offsets in units of each set's RMS offset, a learned affine of 6 numbers a level
    normed = create_model("pep-compact", **SMALL_MODEL, local_norm=True).eval()
    plain = create_model("pep-compact", **SMALL_MODEL).eval()
    assert sum(p.numel() for p in normed.parameters()) == sum(p.numel() for p in plain.parameters()) + 2 * 6
    with torch.no_grad():
        assert normed(points_batch(2, 64)).shape == (2, 7)
    with pytest.raises(ValueError, match="multiple of num_subwindows"):
        create_model("pep-tiny", num_points=100, num_subwindows=8)
    with pytest.raises(ValueError, match="sampling"):
        create_model("pep-tiny", sampling="random")
    with pytest.raises(ValueError, match=r"point sets \(B, C, 1024\)"):
        create_model("pep-tiny")(torch.zeros(1, 4, 8, 8))


def test_distances_and_sampling_by_hand():
    a = torch.tensor([[[0.0, 0.0, 0.0], [1.0, 2.0, 2.0]]])
    np.testing.assert_allclose(square_distances(a, a)[0].numpy(), [[0, 9], [9, 0]], atol=1e-6)
    xyz = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [0.1, 0.0], [0.0, 2.0]]])
    assert farthest_point_sample(xyz, 3).tolist() == [[3, 1, 0]]
    assert stride_sample(16, 4).tolist() == [2, 6, 10, 14]


@pytest.mark.parametrize("local_norm", [False, True])
def test_fps_encoder_is_invariant_to_the_order_of_its_points(local_norm):
    torch.manual_seed(0)
    encoder = PointSetEncoder(4, ((8, 4, (8, 16)), (3, 2, (16,))), (32,), "fps", local_norm=local_norm).eval()
    x = points_batch(5, 40).transpose(1, 2)  # (S, P, C)
    shuffled = x[:, torch.randperm(40)]
    with torch.no_grad():
        torch.testing.assert_close(encoder(shuffled), encoder(x), rtol=1e-5, atol=1e-6)
        other = x.clone()
        other[:, :, 0] = other[:, :, 0].flip(1)  # other points: another feature
        assert not torch.allclose(encoder(other), encoder(x))


def test_a_few_steps_lower_the_loss_with_either_loss():
    for loss_name in ("paper", "learned"):
        torch.manual_seed(0)
        model = create_model("pep-tiny", **SMALL_MODEL)
        loss_fn = build_loss(loss_name)
        x = points_batch(16, 64, seed=1)
        y = torch.cat([x[:, 0, :3].mean(1, keepdim=True).expand(-1, 3) * 4, torch.tensor([[0.0, 0.0, 0.0, 1.0]]).expand(16, -1)], 1)
        opt = torch.optim.Adam(list(model.parameters()) + list(loss_fn.parameters()), lr=3e-3)
        losses = []
        for _ in range(30):
            loss = loss_fn(model(x), y)
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.item())
        assert losses[-1] < 0.5 * losses[0], (loss_name, losses[0], losses[-1])


@pytest.fixture(scope="module")
def point_run(tmp_path_factory):
    """pep-compact (fps) trained 2 epochs on conftest's sequence (50 events a window, 64 points)."""
    out = tmp_path_factory.mktemp("points") / "run"
    train(config("pep-compact", "optim.epochs=2"), [make_sequence()], out, progress=False)
    return out


def test_train_and_evaluate_end_to_end(point_run):
    from eventpose.evaluation.evaluate import evaluate_checkpoint, write_evaluation
    from eventpose.runs.checkpoint import load_checkpoint

    rows = list(csv.DictReader(open(point_run / "metrics.csv")))
    assert [int(r["epoch"]) for r in rows] == [1, 2] and float(rows[-1]["val_median_position_m"]) >= 0
    ckpt = load_checkpoint(point_run)
    evaluation = evaluate_checkpoint(ckpt, [make_sequence()], fractions=(0.5, 1.0), time_inference_repeats=2)
    results = evaluation.results.to_dict()
    assert results["model"] == "pep-compact" and results["sequences"][0]["num_test"] > 0
    assert results["inference_ms_batch1"] > 0 and "oracle nearest pose" in results["floors"]
    files = write_evaluation(evaluation, point_run / "eval", plots=False)
    assert (point_run / "eval" / files["table_md"]).exists()
    again = evaluate_checkpoint(ckpt, [make_sequence()], fractions=(), floors=False, time_inference_repeats=1)
    assert again.results.average == results["average"]  # the same points at every evaluation


def test_training_draws_new_points_each_step_and_evaluation_does_not(tiny_sequence):
    from eventpose.data.datasets import EventWindowDataset
    from eventpose.data.windows import sequence_windows

    windows = sequence_windows(make_sequence(events_per_window=200))
    ds = EventWindowDataset(make_sequence(events_per_window=200), windows, representation="points",
                            representation_options={"num_points": 64}, input_size=(64,))
    fixed = ds.images([1, 2])
    assert fixed.shape == (2, 4, 64)
    torch.testing.assert_close(ds.images([1, 2]), fixed)
    rng = np.random.default_rng(0)
    assert not torch.equal(ds.images([1, 2], rng), fixed)
    with pytest.raises(ValueError, match="reads 32 points"):
        EventWindowDataset(tiny_sequence, windows, representation="points", input_size=(32,))
    with pytest.raises(ValueError, match="reads point sets"):
        EventWindowDataset(tiny_sequence, windows, representation="polarity", input_size=(64,))
    with pytest.raises(ValueError, match="reads event images"):
        EventWindowDataset(tiny_sequence, windows, representation="points", input_size=(18, 24))
    with pytest.raises(ValueError, match="cannot make 3"):
        EventWindowDataset(tiny_sequence, windows, representation="points", channels=3)


def test_a_point_model_on_an_image_representation_is_one_line(tiny_sequence, tmp_path, capsys):
    from eventpose.cli import main
    from eventpose.io import write_sequence

    data = write_sequence(tmp_path / "tiny", tiny_sequence)
    # without --config a point model takes the points recipe; an image representation asked for
    # explicitly is refused: with the recipe's point options, when the config loads
    args = ["train", "--data", str(data), "--split", "random", "--model", "pep-tiny", "--out", str(tmp_path / "run"),
            "optim.epochs=1", 'data.representation="polarity"']
    for extra, says in (([], "'data.representation_options.num_points' for the 'polarity' representation"),
                        (["data.representation_options={}"], 'data.representation = "points"')):
        code = main(args + extra)
        lines = capsys.readouterr().err.strip().splitlines()
        errors = [line for line in lines if "error" in line]
        assert code == 2 and len(errors) == 1 and says in errors[0], lines
        assert lines[0].endswith("training with points.toml (give --config to choose another)")


def test_relocalize_streams_the_batch_path(point_run):
    from test_stream import random_chunks, stream

    from eventpose.data.datasets import EventWindowDataset, PoseNormalizer
    from eventpose.data.windows import windows_fixed_duration
    from eventpose.deploy.predictors import load_predictor
    from eventpose.deploy.stream import Relocalizer
    from eventpose.models.inference import predict_poses
    from eventpose.runs.checkpoint import load_checkpoint, model_from_checkpoint

    seq = make_sequence()
    ckpt = load_checkpoint(point_run)
    predictor = load_predictor(point_run)
    assert predictor.representation == "points" and predictor.window_s == 0.005
    windows = windows_fixed_duration(seq.events.t, 0.005)
    dataset = EventWindowDataset(seq, windows, representation="points", representation_options={"num_points": 64},
                                 input_size=(64,), normalizer=PoseNormalizer.from_dict(ckpt.normalizer))
    expected = predict_poses(model_from_checkpoint(ckpt), dataset, batch_size=len(windows)).poses
    images = represent("points", seq.events, windows, seq.shape, num_points=64)
    np.testing.assert_allclose(predictor.predict(images), expected, atol=1e-12)
    for chunking in range(3):
        t, poses = stream(Relocalizer(predictor, batch_size=1 + chunking * 3),
                          random_chunks(seq.events, np.random.default_rng(chunking)))
        np.testing.assert_array_equal(t, windows.t_end)
        np.testing.assert_allclose(poses, expected, atol=1e-5)
    with pytest.raises(ValueError, match=r"\(B, C, 64\) expected"):
        predictor.predict(np.zeros((1, 4, 18, 24), np.float32))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["pep-compact", "pep-tiny", "pep-compact local_norm"])
def test_export_parity_and_onnx_relocalize(point_run, tmp_path, name):
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnxscript")
    from eventpose.deploy.export import export_onnx
    from eventpose.deploy.predictors import OnnxPredictor, load_predictor
    from eventpose.deploy.stream import Relocalizer

    run = point_run
    if name == "pep-tiny":
        run = tmp_path / "tiny"
        train(config("pep-tiny", "optim.epochs=1"), [make_sequence()], run, progress=False)
    elif name.endswith("local_norm"):
        run = tmp_path / "normed"
        train(config("pep-compact", "optim.epochs=1", "model.options.local_norm=true"), [make_sequence()], run,
              progress=False)
    report = export_onnx(run, tmp_path / "m.onnx", check_samples=3)
    assert report.checked and report.input_shape == (4, 64)
    assert report.max_position_diff_m <= 1e-4 and report.max_orientation_diff_deg <= 0.01
    onnx_predictor = OnnxPredictor(tmp_path / "m.onnx")
    assert onnx_predictor.input_shape == (4, 64)
    seq = make_sequence()
    from_onnx = Relocalizer(onnx_predictor).push(seq.events)
    from_torch = Relocalizer(load_predictor(run)).push(seq.events)
    np.testing.assert_array_equal(from_onnx.t, from_torch.t)
    np.testing.assert_allclose(from_onnx.as_array(), from_torch.as_array(), atol=1e-4)


def test_the_points_recipe_builds_its_model():
    recipe = load_config("points-novel")
    assert recipe.data.representation == "points" and recipe.split == "novel"
    model = create_model(recipe.model.name, **recipe.model.options)
    assert model.input_size == (recipe.data.representation_options["num_points"],)


def test_point_draws_rule_and_mean_poses():
    from eventpose.data.representations import draw_options
    from eventpose.geometry import mean_poses

    assert draw_options("points", {"num_points": 64}, 1) == [{"num_points": 64, "seed": 0}]
    assert [o["seed"] for o in draw_options("points", {"seed": 7}, 3)] == [7, 8, 9]
    assert draw_options("polarity", {"x": 1}, 1) == [{"x": 1}]
    with pytest.raises(ValueError, match="point model"):
        draw_options("polarity", {}, 2)
    with pytest.raises(ValueError, match="positive integer"):
        draw_options("points", {}, 0)
    # the mean ignores each estimate's quaternion sign; one estimate is itself, made unit canonical
    half = np.sqrt(0.5)
    poses = np.array([[[0.0, 0, 0, 0, 0, half, half], [1, 1, 1, 0, 0, 0, 2]],
                      [[2.0, 0, 0, 0, 0, -half, -half], [3, 1, 1, 0, 0, 0, -1]]])
    np.testing.assert_allclose(mean_poses(poses), [[1, 0, 0, 0, 0, half, half], [2, 1, 1, 0, 0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(mean_poses(poses[:1]), [[0, 0, 0, 0, 0, half, half], [1, 1, 1, 0, 0, 0, 1]],
                               atol=1e-12)
    # two rotations about z by +-10 deg average to none
    c, s = np.cos(np.radians(5)), np.sin(np.radians(5))
    np.testing.assert_allclose(mean_poses(np.array([[[0.0, 0, 0, 0, 0, s, c]], [[0.0, 0, 0, 0, 0, -s, c]]]))[0, 3:],
                               [0, 0, 0, 1], atol=1e-12)
    with pytest.raises(ValueError, match=r"\(D, K, 7\)"):
        mean_poses(np.zeros((2, 7)))


def test_point_draws_in_evaluate_and_relocalize_agree(point_run):
    from test_stream import random_chunks, stream

    from eventpose.data.windows import windows_fixed_duration
    from eventpose.deploy.predictors import load_predictor
    from eventpose.deploy.stream import Relocalizer
    from eventpose.evaluation.evaluate import evaluate_checkpoint
    from eventpose.geometry import mean_poses
    from eventpose.runs.checkpoint import load_checkpoint

    seq = make_sequence(events_per_window=200)
    ckpt = load_checkpoint(point_run)
    one = evaluate_checkpoint(ckpt, [seq], fractions=(), floors=False, time_inference_repeats=1)
    assert one.results.point_draws == 1
    three = evaluate_checkpoint(ckpt, [seq], fractions=(0.5,), floors=False, time_inference_repeats=1,
                                point_draws=3)
    assert three.results.point_draws == 3
    # 200 events a window, 64 points: the draws differ, and their mean is another pose
    assert not np.allclose(three.sequences[0].predicted, one.sequences[0].predicted, atol=1e-6)
    # the streaming path draws the same points: its mean of 3 draws is evaluate's, and the first draw alone
    # is the one-draw path
    predictor = load_predictor(point_run)
    windows = windows_fixed_duration(seq.events.t, 0.005)
    draws = [predictor.predict(represent("points", seq.events, windows, seq.shape, num_points=64, seed=d))
             for d in range(3)]
    t, poses = stream(Relocalizer(predictor, batch_size=5, point_draws=3), random_chunks(seq.events, np.random.default_rng(1)))
    np.testing.assert_array_equal(t, windows.t_end)
    np.testing.assert_allclose(poses, mean_poses(np.stack(draws)), atol=1e-5)
    t1, poses1 = stream(Relocalizer(predictor, batch_size=5), random_chunks(seq.events, np.random.default_rng(1)))
    np.testing.assert_allclose(poses1, draws[0], atol=1e-5)
    test_t = three.sequences[0].t
    where = np.searchsorted(windows.t_end, test_t)
    np.testing.assert_array_equal(windows.t_end[where], test_t)
    np.testing.assert_allclose(three.sequences[0].predicted, poses[where], atol=1e-5)
    with pytest.raises(ValueError, match="point model"):
        Relocalizer(type("P", (), {"representation": "polarity", "representation_options": {}, "window_s": 0.005,
                                   "sensor_shape": (18, 24)})(), point_draws=2)


def test_point_draws_on_the_command_line(point_run, tmp_path, capsys):
    from eventpose.cli import main
    from eventpose.io import write_sequence

    data = write_sequence(tmp_path / "seq", make_sequence())
    code = main(["evaluate", str(point_run), "--data", str(data), "--point-draws", "2", "--fractions", "none",
                 "--no-plots", "--json"])
    out = capsys.readouterr().out
    assert code == 0 and '"point_draws": 2' in out
    code = main(["relocalize", "--checkpoint", str(point_run), "--events", str(data), "--out",
                 str(tmp_path / "poses.txt"), "--point-draws", "0"])
    err = capsys.readouterr().err
    assert code != 0 and "--point-draws must be a positive integer (at most 64), got 0" in err
    assert not (tmp_path / "poses.txt").exists()
