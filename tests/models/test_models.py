"""Models: registry, shapes, parameter counts against the papers' layer tables, training, MC dropout."""

import io

import pytest
import torch

from eventpose.models import (
    count_parameters,
    create_model,
    list_models,
    predict_mc,
    register_model,
)
from eventpose.models.posenet import INCEPTION_V1
from eventpose.training.losses import pose_loss

PAPER_MODELS = ("splstm-vgg16", "posenet", "bayesian-posenet")
COMPACT_MODELS = ("splstm-compact", "posenet-compact")


# ------------------------------------------------------------------- parameter formulas by hand
def conv(cin, cout, k, bias=True):
    return k * k * cin * cout + (cout if bias else 0)


def fc(cin, cout):
    return cin * cout + cout


def lstm(cin, hidden):
    # four gates, each with input and recurrent weights; PyTorch keeps two bias vectors per gate
    # (Keras keeps one: 4 * hidden fewer per layer)
    return 4 * hidden * (cin + hidden) + 2 * 4 * hidden


def bn(c):
    return 2 * c


@pytest.fixture(scope="module")
def vgg():
    with torch.device("meta"):  # structure and counts without allocating 135 M parameters
        return create_model("splstm-vgg16")


def test_splstm_vgg16_matches_the_paper_layer_list(vgg):
    convs = [(1, 64), (64, 64), (64, 128), (128, 128), (128, 256), (256, 256), (256, 256),
             (256, 512), (512, 512), (512, 512), (512, 512), (512, 512), (512, 512)]
    expected = sum(conv(a, b, 3) for a, b in convs)
    expected += fc(512 * 7 * 7, 4096) + fc(4096, 4096)  # fc6 (25088 -> 4096), fc7
    expected += lstm(64, 256) + lstm(256, 256)  # 64 sentences of 64 words, 2 stacked LSTMs
    expected += fc(256, 512) + fc(512, 7)
    assert count_parameters(vgg) == expected == 135_250_631
    assert vgg.input_size == (224, 224)
    assert sum(isinstance(m, torch.nn.Conv2d) for m in vgg.modules()) == 13
    assert sum(isinstance(m, torch.nn.MaxPool2d) for m in vgg.modules()) == 5
    assert vgg.head.lstm.num_layers == 2 and vgg.head.lstm.hidden_size == 256
    assert vgg.head.dropout.p == 0.5


@pytest.mark.slow
def test_splstm_vgg16_forward_once():
    torch.manual_seed(0)
    vgg = create_model("splstm-vgg16").eval()
    with torch.no_grad():
        out = vgg(torch.rand(1, 1, 224, 224))
    assert out.shape == (1, 7) and torch.isfinite(out).all()


def inception(cin, n1, n3r, n3, n5r, n5, npool):
    return (conv(cin, n1, 1) + conv(cin, n3r, 1) + conv(n3r, n3, 3) + conv(cin, n5r, 1)
            + conv(n5r, n5, 5) + conv(cin, npool, 1))


def test_posenet_matches_googlenet_table():
    table = {  # Szegedy et al. 2015, Table 1, typed in again
        "3a": (192, 64, 96, 128, 16, 32, 32), "3b": (256, 128, 128, 192, 32, 96, 64),
        "4a": (480, 192, 96, 208, 16, 48, 64), "4b": (512, 160, 112, 224, 24, 64, 64),
        "4c": (512, 128, 128, 256, 24, 64, 64), "4d": (512, 112, 144, 288, 32, 64, 64),
        "4e": (528, 256, 160, 320, 32, 128, 128), "5a": (832, 256, 160, 320, 32, 128, 128),
        "5b": (832, 384, 192, 384, 48, 128, 128),
    }
    assert dict(INCEPTION_V1) == table
    backbone = conv(1, 64, 7) + conv(64, 64, 1) + conv(64, 192, 3) + sum(inception(*s) for s in table.values())
    head = fc(1024, 2048) + fc(2048, 3) + fc(2048, 4)
    assert count_parameters(create_model("posenet")) == backbone + head
    assert count_parameters(create_model("bayesian-posenet")) == backbone + head  # dropout adds none
    # PoseNet's aux regressors at 14 x 14: avg-pool 5/3 -> 4 x 4, conv 1x1 128, FC 2048 -> 1024, FC 3 and FC 4
    aux = sum(conv(c, 128, 1) + fc(128 * 4 * 4, 1024) + fc(1024, 3) + fc(1024, 4) for c in (512, 528))
    assert count_parameters(create_model("posenet", aux_heads=True)) == backbone + head + aux


def test_compact_parameter_counts():
    channels = (16, 32, 64, 64, 128)
    backbone = sum(conv(a, b, 3, bias=False) + bn(b) for a, b in zip((1,) + channels[:-1], channels))
    backbone += fc(128 * 6 * 8, 512)  # 180 x 240 -> 90 x 120 -> 45 x 60 -> 23 x 30 -> 12 x 15 -> 6 x 8
    splstm = backbone + lstm(32, 128) + lstm(128, 128) + fc(128, 256) + fc(256, 7)
    plain = backbone + fc(512, 256) + fc(256, 7)
    assert count_parameters(create_model("splstm-compact")) == splstm
    assert count_parameters(create_model("posenet-compact")) == plain
    assert create_model("splstm-compact").input_size == (180, 240)


@pytest.mark.parametrize("name", COMPACT_MODELS)
def test_two_branches_share_nothing(name):
    """branches=2: twice the parameters; the position comes from the first network only and the
    orientation from the second only (a loss on one output leaves the other network's gradients zero)."""
    one, two = create_model(name), create_model(name, branches=2)
    assert count_parameters(two) == 2 * count_parameters(one) and two.input_size == one.input_size
    out = two.train()(torch.rand(3, 1, *two.input_size))
    assert out.shape == (3, 7)
    out[:, :3].sum().backward()
    assert all(p.grad is None or not p.grad.any() for p in two.orientation.parameters())
    assert any(p.grad is not None and p.grad.any() for p in two.position.parameters())
    with pytest.raises(ValueError, match="branches must be 1 or 2"):
        create_model(name, branches=3)


# -------------------------------------------------------------------------------------- shapes
SMALL = {  # sizes that keep the paper models cheap to build and run here
    "splstm-vgg16": {"input_size": (32, 32), "feature_dim": 256, "num_rows": 16},
    "posenet": {"input_size": (64, 64)},
    "bayesian-posenet": {"input_size": (64, 64)},
}


@pytest.mark.parametrize("name", PAPER_MODELS + COMPACT_MODELS)
@pytest.mark.parametrize("in_channels", [1, 2, 5])
def test_output_shape_for_each_in_channels(name, in_channels):
    torch.manual_seed(0)
    model = create_model(name, in_channels=in_channels, **SMALL.get(name, {})).eval()
    assert model.model_args["in_channels"] == in_channels
    with torch.no_grad():
        out = model(torch.rand(2, in_channels, *model.input_size))
    assert out.shape == (2, 7) and out.dtype == torch.float32 and torch.isfinite(out).all()


# ------------------------------------------------------------------------------------ registry
def test_list_models():
    assert set(PAPER_MODELS + COMPACT_MODELS) <= set(list_models())
    assert list_models() == sorted(list_models())


def test_unknown_model_lists_the_known_ones():
    with pytest.raises(ValueError, match="known models: .*splstm-compact"):
        create_model("resnet-9000")


def test_unknown_keyword_raises():
    with pytest.raises(ValueError, match="takes"):
        create_model("splstm-compact", hiden_size=3)


def test_duplicate_registration_raises():
    with pytest.raises(ValueError, match="already registered"):
        register_model("posenet")(lambda: None)


def test_model_args_rebuild_the_model_through_a_checkpoint():
    torch.manual_seed(0)
    model = create_model("splstm-compact", hidden_size=64, width=0.5, input_size=[90, 120])
    args = model.model_args
    assert args["name"] == "splstm-compact" and args["hidden_size"] == 64
    assert args["input_size"] == (90, 120) == model.input_size
    assert args["dropout"] == 0.2  # defaults are filled in
    buffer = io.BytesIO()
    torch.save({"model_args": args, "model": model.state_dict()}, buffer)
    buffer.seek(0)
    ckpt = torch.load(buffer, weights_only=True)
    rebuilt = create_model(**ckpt["model_args"])
    rebuilt.load_state_dict(ckpt["model"])
    x = torch.rand(2, 1, 90, 120)
    model.eval(), rebuilt.eval()
    with torch.no_grad():
        assert torch.equal(model(x), rebuilt(x))


# ------------------------------------------------------------------------------------ training
@pytest.mark.parametrize("name", COMPACT_MODELS)
def test_a_few_steps_lower_the_loss(name):
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    model = create_model(name, dropout=0.0, input_size=(90, 120))  # half size keeps the test fast
    x = torch.randint(0, 3, (8, 1, 90, 120), generator=gen).float() / 2
    y = torch.randn(8, 7, generator=gen)
    y[:, 3:] = y[:, 3:] / y[:, 3:].norm(dim=1, keepdim=True)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(15):
        loss = pose_loss(model(x), y)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert losses[-1] < 0.7 * losses[0]


def test_posenet_aux_heads_tuple_only_in_training():
    torch.manual_seed(0)
    model = create_model("posenet", aux_heads=True, input_size=(112, 112))
    x = torch.rand(2, 1, 112, 112)
    outputs = model.train()(x)
    assert isinstance(outputs, tuple) and len(outputs) == 3
    assert all(o.shape == (2, 7) for o in outputs)
    loss = pose_loss(outputs, torch.rand(2, 7))
    loss.backward()
    assert model.aux1.regression.position.weight.grad is not None
    assert model.eval()(x).shape == (2, 7)


# ---------------------------------------------------------------------------------- MC dropout
@pytest.fixture(scope="module")
def bayesian():
    torch.manual_seed(0)
    return create_model("bayesian-posenet", input_size=(64, 64))


def test_bayesian_eval_forward_is_deterministic(bayesian):
    bayesian.eval()
    x = torch.rand(2, 1, 64, 64)
    with torch.no_grad():
        assert torch.equal(bayesian(x), bayesian(x))
        assert torch.allclose(bayesian.mc_suffix(bayesian.mc_prefix(x)), bayesian(x), atol=1e-6)


def test_predict_mc_uncertainty_and_seed(bayesian):
    bayesian.train()
    x = torch.rand(3, 1, 64, 64, generator=torch.Generator().manual_seed(0))
    first = predict_mc(bayesian, x, num_samples=8, seed=1, max_batch=6)
    again = predict_mc(bayesian, x, num_samples=8, seed=1, max_batch=6)
    other = predict_mc(bayesian, x, num_samples=8, seed=2, max_batch=6)
    assert bayesian.training  # the mode is restored
    assert first.pose.shape == (3, 7) and first.samples.shape == (8, 3, 7)
    assert first.position_std_m.shape == (3,) and first.orientation_std_deg.shape == (3,)
    assert (first.position_std_m > 0).all() and (first.orientation_std_deg > 0).all()
    torch.testing.assert_close(first.pose[:, 3:].norm(dim=1), torch.ones(3))
    assert (first.pose[:, 6] >= 0).all()
    assert torch.equal(first.samples, again.samples)
    assert not torch.equal(first.samples, other.samples)
    assert torch.allclose(first.pose[:, :3], first.samples[..., :3].mean(0))


def test_predict_mc_needs_mc_dropout():
    with pytest.raises(ValueError, match="MCDropout"):
        predict_mc(create_model("posenet-compact"), torch.rand(1, 1, 180, 240))


def test_a_variant_is_its_base_builder_with_other_defaults():
    from eventpose.models.registry import get_model_entry, register_variant, resolve_model_args

    tiny, compact = resolve_model_args("pep-tiny"), resolve_model_args("pep-compact")
    assert set(tiny) == set(compact) and tiny["sampling"] == "stride" and compact["sampling"] == "fps"
    bayesian, plain = resolve_model_args("bayesian-posenet"), resolve_model_args("posenet")
    assert bayesian["mc_dropout_after"] == ("4c", "5b") and plain["mc_dropout_after"] == ()
    assert {k: v for k, v in bayesian.items() if k not in ("name", "mc_dropout_after")} == \
        {k: v for k, v in plain.items() if k not in ("name", "mc_dropout_after")}
    with pytest.raises(ValueError, match="takes no depth"):
        register_variant("posenet-deep", get_model_entry("posenet").builder, "x", depth=2)


def test_the_compact_models_share_the_backbone_and_its_defaults():
    """Equal footing: splstm-compact and posenet-compact differ in the head alone."""
    from eventpose.models.registry import resolve_model_args

    lstm, plain = resolve_model_args("splstm-compact"), resolve_model_args("posenet-compact")
    shared = (set(lstm) & set(plain)) - {"name"}
    assert shared == {"in_channels", "input_size", "channels", "width", "depth", "feature_dim", "fc_dim", "dropout",
                      "branches", "norm"} == set(plain) - {"name"}
    assert {k: lstm[k] for k in shared} == {k: plain[k] for k in shared}


@pytest.mark.parametrize("name", ["splstm-compact", "pep-tiny"])
def test_the_lstms_run_in_float32_under_bf16_autocast(name):
    """Every model's LSTM runs outside autocast, in float32 (cuDNN's RNN autocast has cast to fp16
    whatever dtype was asked), and its weights still get gradients; the model's output is finite."""
    torch.manual_seed(0)
    model = create_model(name)
    lstms = [m for m in model.modules() if isinstance(m, torch.nn.LSTM)]
    seen = []
    hooks = [m.register_forward_hook(lambda mod, inp, out: seen.append(out[0].dtype)) for m in lstms]
    x = torch.rand(2, model.model_args["in_channels"], *model.input_size)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = model(x)
    for hook in hooks:
        hook.remove()
    assert lstms and seen == [torch.float32] * len(lstms)
    out.float().sum().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for m in lstms for p in m.parameters())
