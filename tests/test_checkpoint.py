"""Checkpoints: what is refused (code to run, missing keys, weights of another shape) is one line."""

import os

import pytest
import torch

from conftest import expect_input_error as expect
from eventpose.checkpoint import load_checkpoint, model_from_checkpoint, save_checkpoint
from eventpose.config import load_config
from eventpose.models import create_model

TINY = dict(input_size=[18, 24], channels=[8, 8, 16], feature_dim=64, num_rows=8, hidden_size=16, fc_dim=32)


def tiny_state():
    model = create_model("splstm-compact", **TINY)
    return {"model_args": model.model_args, "model_state": model.state_dict(), "config": load_config().to_dict(),
            "normalizer": {"kind": "identity"}, "sequences": [], "epoch": 0, "best_val": 1.0}


class RunsCode:
    def __reduce__(self):
        return (os.system, ("echo this should never run",))


def test_a_pickle_that_asks_to_run_code_is_refused_and_the_global_named(tmp_path, capfd):
    path = tmp_path / "evil.pt"
    torch.save({"format": "eventpose-checkpoint/1", "x": RunsCode()}, path)
    text = expect(lambda: load_checkpoint(path), str(path), "asks to run code", "refused", "system")
    assert "PyTorch 2.6" not in text and "weights_only` set to `False`" not in text
    assert "should never run" not in capfd.readouterr().out


def test_a_checkpoint_that_lacks_keys_is_one_line_naming_them(tmp_path):
    state = tiny_state()
    del state["normalizer"], state["sequences"]
    path = save_checkpoint(state, tmp_path / "old.pt")
    expect(lambda: load_checkpoint(path), str(path), "lacks", "normalizer, sequences")


def test_weights_that_do_not_fit_the_model_are_one_line_saying_what_differs(tmp_path):
    state = tiny_state()
    state["model_args"] = {**state["model_args"], "hidden_size": 32}  # the weights are of hidden_size 16
    path = save_checkpoint(state, tmp_path / "other.pt")
    ckpt = load_checkpoint(path)
    expect(lambda: model_from_checkpoint(ckpt), str(path), "weights do not fit its model splstm-compact",
           "of other shapes")
    state = tiny_state()
    state["model_state"] = {k: v for k, v in state["model_state"].items() if "lstm" not in k}
    ckpt = load_checkpoint(save_checkpoint(state, tmp_path / "cut.pt"))
    expect(lambda: model_from_checkpoint(ckpt), "missing")
    state = tiny_state()
    state["model_args"] = {**state["model_args"], "no_such_option": 3}
    ckpt = load_checkpoint(save_checkpoint(state, tmp_path / "args.pt"))
    expect(lambda: model_from_checkpoint(ckpt), "cannot be built")
