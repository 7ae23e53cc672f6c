"""The retrieval relocalizer (models/retrieval.py): pose algebra, fusion, the index as buffers
(checkpoint and ONNX), the training hooks, and a tiny run that streams and exports."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from eventpose import geometry
from eventpose.data.datasets import PoseNormalizer
from eventpose.models import create_model
from eventpose.models.retrieval import (
    compose_poses,
    fuse_poses,
    pose_distances,
    quaternion_multiply,
    relative_poses,
    rotate_vectors,
)
from eventpose.training.losses import build_loss

SIZE = (24, 32)
SMALL = dict(input_size=SIZE, channels=(8, 8, 16), feature_dim=32, descriptor_dim=8, embedding_dim=8, fc_dim=16)


def _unit(q):
    q = np.asarray(q, dtype=np.float64)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _random_poses(rng, n, dtype=torch.float32):
    q = _unit(rng.normal(size=(n, 4)))
    q[q[:, 3] < 0] *= -1
    return torch.tensor(np.concatenate([rng.normal(size=(n, 3)), q], axis=1), dtype=dtype)


def _model(**options):
    torch.manual_seed(0)
    return create_model("retrieval-compact", **{**SMALL, **options})


# ------------------------------------------------------------------------------------ pose algebra
def test_composition_matches_a_hand_computed_pose():
    """Neighbour at (1, 0, 0) turned 90 deg about z; one metre ahead along its own x and another
    90 deg about z: the world's (1, 1, 0), 180 deg about z."""
    s = math.sin(math.pi / 4)
    neighbour = torch.tensor([1.0, 0.0, 0.0, 0.0, 0.0, s, s])
    relative = torch.tensor([1.0, 0.0, 0.0, 0.0, 0.0, s, s])
    np.testing.assert_allclose(compose_poses(neighbour, relative).numpy(), [1, 1, 0, 0, 0, 1, 0], atol=1e-6)
    # the translation is in the neighbour's frame: its y is the world's -x
    relative = torch.tensor([0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 1.0])
    np.testing.assert_allclose(compose_poses(neighbour, relative).numpy(), [-1, 0, 0, 0, 0, s, s], atol=1e-6)


def test_rotation_and_product_agree_with_numpy_geometry():
    rng = np.random.default_rng(1)
    a, b = _unit(rng.normal(size=(5, 4))), _unit(rng.normal(size=(5, 4)))
    v = rng.normal(size=(5, 3))
    got = rotate_vectors(torch.tensor(a), torch.tensor(v)).numpy()
    np.testing.assert_allclose(got, np.einsum("nij,nj->ni", geometry.quaternion_to_matrix(a), v), atol=1e-12)
    np.testing.assert_allclose(quaternion_multiply(torch.tensor(a), torch.tensor(b)).numpy(),
                               geometry.quaternion_multiply(a, b), atol=1e-12)


def test_relative_then_compose_is_the_identity():
    rng = np.random.default_rng(2)
    reference, poses = _random_poses(rng, 6, torch.float64), _random_poses(rng, 6, torch.float64)
    back = compose_poses(reference, relative_poses(reference, poses))
    np.testing.assert_allclose(back[:, :3].numpy(), poses[:, :3].numpy(), atol=1e-9)
    dots = (back[:, 3:] * poses[:, 3:]).sum(dim=1).abs().numpy()
    np.testing.assert_allclose(dots, 1.0, atol=1e-9)


# ------------------------------------------------------------------------------------ fusion
def test_fusion_of_identical_and_opposite_sign_quaternions():
    q = _unit([0.1, -0.2, 0.3, 0.9])
    same = torch.tensor([[[0, 0, 0, *q], [2, 0, 0, *q]]], dtype=torch.float64)
    weights = torch.tensor([[0.25, 0.75]], dtype=torch.float64)
    fused = fuse_poses(same, weights)[0].numpy()
    np.testing.assert_allclose(fused, [1.5, 0, 0, *q], atol=1e-12)
    opposite = torch.tensor([[[0, 0, 0, *q], [0, 0, 0, *(-q)]]], dtype=torch.float64)  # one rotation, two signs
    fused = fuse_poses(opposite, torch.tensor([[0.5, 0.5]], dtype=torch.float64))[0].numpy()
    np.testing.assert_allclose(fused[3:], q, atol=1e-12)  # not the zero a plain sum gives
    # the answer is canonical (qw >= 0) even when the first candidate is not
    fused = fuse_poses(-opposite, torch.tensor([[0.9, 0.1]], dtype=torch.float64))[0].numpy()
    np.testing.assert_allclose(fused[3:], q, atol=1e-12)


def test_fusion_of_two_rotations_lies_between_them():
    half = [0, 0, math.sin(math.radians(10)), math.cos(math.radians(10))]  # 20 deg about z
    candidates = torch.tensor([[[0, 0, 0, 0, 0, 0, 1], [0, 0, 0, *half]]], dtype=torch.float64)
    fused = fuse_poses(candidates, torch.tensor([[0.5, 0.5]], dtype=torch.float64))[0].numpy()
    np.testing.assert_allclose(fused[3:], [0, 0, math.sin(math.radians(5)), math.cos(math.radians(5))], atol=1e-12)


def test_pose_distances_are_sign_invariant():
    a = torch.tensor([[0.0, 0, 0, 0, 0, 0, 1], [3.0, 4, 0, 0, 0, 0, 1]])
    b = torch.tensor([[0.0, 0, 0, 0, 0, 0, -1]])
    np.testing.assert_allclose(pose_distances(a, b).numpy(), [[0.0], [5.0]], atol=1e-6)


# ------------------------------------------------------------------------------------ the model
@pytest.mark.parametrize("fusion", ["relative", "mean"])
def test_shapes_and_a_fresh_model_runs(fusion):
    model = _model(fusion=fusion).eval()
    x = torch.rand(3, 1, *SIZE)
    out = model(x)
    assert out.shape == (3, 7)
    np.testing.assert_allclose(torch.linalg.vector_norm(out[:, 3:], dim=1).detach().numpy(), 1.0, atol=1e-6)
    descriptors, embeddings = model.describe(x)
    assert descriptors.shape == (3, 8) and embeddings.shape == (3, 8 if fusion == "relative" else 0)
    np.testing.assert_allclose(torch.linalg.vector_norm(descriptors, dim=1).detach().numpy(), 1.0, atol=1e-6)
    assert model.num_indexed == 4  # the placeholder
    assert (model.relative_head is None) == (fusion == "mean")


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match="fusion"):
        _model(fusion="median")
    with pytest.raises(ValueError, match="num_neighbours"):
        _model(num_neighbours=0)


def _indexed(fusion="relative", n=12, seed=3, **options):
    """A model with an index of ``n`` random images and poses, and the images."""
    rng = np.random.default_rng(seed)
    model = _model(fusion=fusion, **options).eval()
    images = torch.tensor(rng.integers(0, 3, size=(n, 1, *SIZE)) / 2.0, dtype=torch.float32)
    poses = _random_poses(rng, n)
    with torch.no_grad():
        descriptors, embeddings = model.describe(images)
    model.set_index(descriptors, embeddings, poses)
    return model, images, poses


@pytest.mark.parametrize("fusion", ["relative", "mean"])
def test_a_training_window_returns_its_own_training_pose(fusion):
    model, images, poses = _indexed(fusion)
    with torch.no_grad():
        out = model(images)
        nearest = model.nearest_poses(images)
    np.testing.assert_allclose(out.numpy(), poses.numpy(), atol=1e-6)
    np.testing.assert_allclose(nearest.numpy(), poses.numpy(), atol=1e-6)


def test_mean_fusion_is_the_similarity_weighted_mean_of_the_neighbours():
    model, images, poses = _indexed("mean", num_neighbours=3)
    query = torch.rand(2, 1, *SIZE)
    with torch.no_grad():
        out = model(query)
        d, _ = model.describe(query)
    similarity = d @ model.index_descriptors.T
    top, index = similarity.topk(3, dim=1)
    weights = torch.softmax(top / model.log_temperature.exp(), dim=1)
    expected_position = (poses[index][..., :3] * weights[..., None]).sum(dim=1)
    np.testing.assert_allclose(out[:, :3].numpy(), expected_position.detach().numpy(), atol=1e-5)
    np.testing.assert_allclose(out.numpy(), fuse_poses(poses[index], weights).detach().numpy(), atol=1e-5)


def test_the_relative_answer_composes_the_neighbours_metric_poses():
    """With a head that always says "1 m along the neighbour's x", every candidate is its
    neighbour moved so, in metres: the per-axis std is undone and redone around the rotation."""
    model, images, poses = _indexed("relative", num_neighbours=1)
    model.set_target_normalizer(PoseNormalizer((0.0, 0.0, 0.0), (2.0, 1.0, 4.0)))
    head = model.relative_head.mlp[-1]
    with torch.no_grad():
        head.weight.zero_()
        head.bias.copy_(torch.tensor([1.0 / model.position_std.mean().item(), 0, 0, 0, 0, 0, 0]))
        query = torch.rand(2, 1, *SIZE)
        out = model(query)
        index = model._search(model.describe(query)[0], 1)[1][:, 0]
    neighbour = poses[index].double()
    metric = torch.cat([neighbour[:, :3] * torch.tensor([2.0, 1.0, 4.0], dtype=torch.float64), neighbour[:, 3:]], 1)
    expected = compose_poses(metric, torch.tensor([[1.0, 0, 0, 0, 0, 0, 1]], dtype=torch.float64).expand(2, -1))
    np.testing.assert_allclose(out[:, :3].numpy() * [2.0, 1.0, 4.0], expected[:, :3].numpy(), atol=1e-5)


@pytest.mark.parametrize("fusion,pairs", [("relative", "batch"), ("mean", "batch"), ("relative", "index")])
def test_training_loss_trains_every_parameter(fusion, pairs):
    model, images, poses = _indexed(fusion, train_pairs=pairs)
    assert bool(model.index_ready)
    model.train()
    rng = np.random.default_rng(4)
    x = torch.rand(6, 1, *SIZE)
    y = _random_poses(rng, 6)
    loss = model.training_loss(x, y, build_loss("paper"))
    assert loss.dim() == 0 and torch.isfinite(loss)
    loss.backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None]
    assert not missing
    single = model.training_loss(x[:1], y[:1], build_loss("paper"))  # a batch of one has no pairs
    assert float(single.detach()) == 0.0


def test_index_pairs_are_the_nearest_indexed_poses_but_itself():
    """With pairs from the index, a training window's own entry is never its pair: its loss with a
    head that answers the neighbour's pose is that of its nearest other indexed pose."""
    model, images, poses = _indexed("relative", n=5, train_neighbours=1)
    model.train()
    y = poses[:1]
    loss = model._indexed_pairs_loss(*model.describe(images[:1]), y, build_loss("paper"))
    distance = pose_distances(y, poses)[0]
    nearest_other = distance[1:].min()
    assert float(loss.detach()) == pytest.approx(2 * float(nearest_other), rel=0.05)


def test_metric_loss_is_lower_when_descriptors_order_like_poses():
    model = _model()
    y = torch.tensor([[0.0, 0, 0, 0, 0, 0, 1], [0.1, 0, 0, 0, 0, 0, 1], [5.0, 0, 0, 0, 0, 0, 1]])
    good = torch.nn.functional.normalize(torch.tensor([[1.0, 0.0], [0.95, 0.3], [-1.0, 0.2]]), dim=1)
    bad = good[[0, 2, 1]]  # the near pose gets the far descriptor
    with torch.no_grad():
        assert float(model.metric_loss(good, y)) < float(model.metric_loss(bad, y))


def test_two_branches_give_the_relative_head_its_own_backbone():
    two, one = _model(branches=2), _model()
    assert two.embedding_backbone is not None and one.embedding_backbone is None
    assert _model(branches=2, fusion="mean").embedding_backbone is None  # no embedding to branch
    with pytest.raises(ValueError, match="branches"):
        _model(branches=3)


# ------------------------------------------------------------------------------------ the index as state
def test_the_index_survives_a_state_dict_round_trip():
    model, images, poses = _indexed("relative", n=9)
    state = model.state_dict()
    assert state["index_poses"].shape == (9, 7)
    fresh = create_model("retrieval-compact", **SMALL)
    fresh.load_state_dict(state)
    fresh.eval()
    assert fresh.num_indexed == 9
    with torch.no_grad():
        np.testing.assert_allclose(fresh(images).numpy(), poses.numpy(), atol=1e-6)
        query = torch.rand(2, 1, *SIZE)
        np.testing.assert_allclose(fresh(query).numpy(), model(query).numpy(), atol=1e-6)


# ------------------------------------------------------------------------------------ a tiny run
def _train_tiny(out, *extra, epochs=2):
    from conftest import make_sequence

    from eventpose.config import load_config
    from eventpose.training.train import train

    torch.set_num_threads(1)
    config = load_config(None, ['model.name="retrieval-compact"', "model.options.channels=[8, 8, 16]",
                                "model.options.feature_dim=32", "model.options.descriptor_dim=8",
                                "model.options.embedding_dim=8", "model.options.fc_dim=16",
                                "optim.batch_size=8", f"optim.epochs={epochs}", "optim.lr=3e-3", *extra])
    sequence = make_sequence()
    train(config, [sequence], out, progress=False)
    return out, sequence


@pytest.fixture(scope="module")
def retrieval_run(tmp_path_factory):
    return _train_tiny(tmp_path_factory.mktemp("retrieval") / "run")


def _training_part(run, sequence):
    from eventpose.runs.checkpoint import load_checkpoint, pipeline_from_checkpoint

    ckpt = load_checkpoint(run)
    pipeline = pipeline_from_checkpoint(ckpt)
    from eventpose.data.datasets import EventWindowDataset
    from eventpose.data.windows import sequence_windows

    split = ckpt.sequences[0].recorded_split(ckpt.path)
    windows = sequence_windows(sequence)
    ds = EventWindowDataset(sequence, windows, split.train, input_size=pipeline.input_size,
                            normalizer=pipeline.normalizer, channels=pipeline.channels)
    return ckpt, pipeline, ds


def test_the_trained_checkpoint_holds_the_index_of_its_training_windows(retrieval_run):
    from eventpose.models.inference import predict_poses

    run, sequence = retrieval_run
    for name in ("best.pt", "last.pt"):
        ckpt, pipeline, ds = _training_part(run / "checkpoints" / name, sequence)
        model = pipeline.model
        assert model.num_indexed == len(ds)
        np.testing.assert_allclose(model.position_std.numpy(), pipeline.normalizer.position_std, rtol=1e-6)
        predicted = predict_poses(model, ds).poses  # metres, as the evaluation gets them
        np.testing.assert_allclose(predicted[:, :3], ds.poses[:, :3], atol=1e-5)
        assert np.abs(np.abs((predicted[:, 3:] * ds.poses[:, 3:]).sum(axis=1)) - 1).max() < 1e-5


def test_the_run_exports_and_onnx_runtime_agrees(retrieval_run, tmp_path):
    pytest.importorskip("onnxruntime")
    from eventpose.deploy.export import export_onnx
    from eventpose.deploy.predictors import OnnxPredictor

    run, sequence = retrieval_run
    ckpt, pipeline, ds = _training_part(run, sequence)
    report = export_onnx(run, tmp_path / "m.onnx", check=True, check_samples=4)
    assert report.max_position_diff_m < 1e-4 and report.max_orientation_diff_deg < 1e-2
    # the index went with the graph: ONNX Runtime gives the training windows their own poses
    from eventpose.data.datasets import EventWindowDataset

    sensor = EventWindowDataset(sequence, ds.windows)
    got = OnnxPredictor(tmp_path / "m.onnx").predict(sensor.images(np.arange(len(sensor))).numpy())
    np.testing.assert_allclose(got[:, :3], ds.poses[:, :3], atol=1e-4)


def test_the_run_streams_as_the_batch_path_predicts(retrieval_run):
    from eventpose.deploy.predictors import load_predictor
    from eventpose.deploy.stream import Relocalizer

    run, sequence = retrieval_run
    predictor = load_predictor(run)
    relocalizer = Relocalizer(predictor)
    events = sequence.events
    cuts = [0, len(events) // 3, len(events) // 2, len(events)]
    parts = [relocalizer.push(events.slice(a, b)) for a, b in zip(cuts[:-1], cuts[1:])] + [relocalizer.flush()]
    poses = np.concatenate([p.as_array() for p in parts])
    assert len(poses) > 10 and np.isfinite(poses).all()
    np.testing.assert_allclose(np.linalg.norm(poses[:, 3:], axis=1), 1.0, atol=1e-5)


def test_a_retrieval_runs_evaluation_reports_the_learned_floor(retrieval_run):
    from eventpose.evaluation.evaluate import evaluate_checkpoint
    from eventpose.evaluation.floors import FLOOR_LABELS, FLOORS, LEARNED_FLOOR
    from eventpose.evaluation.report import floors_table
    from eventpose.models.inference import predict_nearest_poses
    from eventpose.runs.checkpoint import load_checkpoint

    run, sequence = retrieval_run
    results = evaluate_checkpoint(load_checkpoint(run), [sequence], fractions=(), time_inference_repeats=1).results
    record = results.to_dict()
    assert list(record["floors"]) == ["mean pose", "nearest image", LEARNED_FLOOR, "oracle nearest pose"]
    assert set(FLOORS) < set(record["floors"])
    learned = record["floors"][LEARNED_FLOOR]
    assert learned["oracle"] is False and learned["sequences"][0]["num_test"] == record["sequences"][0]["num_test"]
    assert learned["average"]["median_position_m"] >= 0
    labels = [row[0] for row in floors_table([record]).rows]
    assert f"tiny: {FLOOR_LABELS[LEARNED_FLOOR]}" in labels
    # the floor is the nearest indexed window's pose: on the training windows, their own poses
    ckpt, pipeline, ds = _training_part(run, sequence)
    np.testing.assert_allclose(predict_nearest_poses(pipeline.model, ds)[:, :3], ds.poses[:, :3], atol=1e-5)
    assert predict_nearest_poses(torch.nn.Linear(2, 2), ds) is None  # not a retrieval model


def test_a_resumed_run_loads_the_index_and_goes_on(retrieval_run, tmp_path):
    import shutil

    from eventpose.config import load_config
    from eventpose.runs.checkpoint import load_checkpoint
    from eventpose.training.train import train

    run, sequence = retrieval_run
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    config = load_config(copy / "config.toml", ["optim.epochs=3"])
    result = train(config, [sequence], copy, resume=True, resume_keys=["optim.epochs"], progress=False)
    assert result["epoch"] == 3
    ckpt = load_checkpoint(copy / "checkpoints" / "last.pt")
    assert ckpt.model_state["index_poses"].shape == load_checkpoint(run).model_state["index_poses"].shape


def test_the_mean_fusion_run_exports_too(tmp_path):
    pytest.importorskip("onnxruntime")
    from eventpose.deploy.export import export_onnx

    run, sequence = _train_tiny(tmp_path / "run", 'model.options.fusion="mean"', epochs=1)
    ckpt, pipeline, ds = _training_part(run, sequence)
    assert pipeline.model.relative_head is None and pipeline.model.num_indexed == len(ds)
    report = export_onnx(run, tmp_path / "m.onnx", check=True, check_samples=4)
    assert report.max_position_diff_m < 1e-4 and report.max_orientation_diff_deg < 1e-2
