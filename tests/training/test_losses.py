"""Losses: hand-computed values, sign invariance, gradients, the learned and aux variants."""

import math

import pytest
import torch

from eventpose.training.losses import (
    LearnedPoseLoss,
    PoseLoss,
    build_loss,
    pose_error_terms,
    pose_loss,
)

IDENTITY_TARGET = torch.tensor([[1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0]])


def test_hand_computed_value():
    # sample 1: ||dp|| = ||(3, 4, 0)|| = 5; q^ = (0, 0, 0.6, 0.8), q = (0, 0, 0, 1):
    #   ||q^ - q|| = sqrt(0.36 + 0.04) = sqrt(0.4) < ||q^ + q|| = sqrt(0.36 + 3.24)
    # sample 2: dp = (0, 0, 1) -> 1; q^ = (0, 0, 0, 2) -> ||q^ - q|| = 1
    pred = torch.tensor([[3.0, 4.0, 0.0, 0.0, 0.0, 0.6, 0.8], [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 2.0]])
    target = torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]])
    expected = ((5.0 + math.sqrt(0.4)) + (1.0 + 1.0)) / 2
    assert pose_loss(pred, target).item() == pytest.approx(expected)
    expected_beta = ((5.0 + 10 * math.sqrt(0.4)) + (1.0 + 10 * 1.0)) / 2
    assert pose_loss(pred, target, beta=10.0).item() == pytest.approx(expected_beta)
    # normalised: sample 2's q^ becomes the target exactly
    expected_norm = ((5.0 + math.sqrt(0.4)) + (1.0 + 0.0)) / 2
    assert pose_loss(pred, target, normalize=True).item() == pytest.approx(expected_norm, abs=1e-6)


def test_not_mse():
    pred = torch.tensor([[2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]])
    target = torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]])
    assert pose_loss(pred, target).item() == pytest.approx(2.0)  # a norm, not 4 (squared) or 4/3 (MSE)


def test_q_and_minus_q_give_the_same_loss():
    gen = torch.Generator().manual_seed(0)
    pred = torch.randn(6, 7, generator=gen)
    target = torch.randn(6, 7, generator=gen)
    target[:, 3:] = target[:, 3:] / target[:, 3:].norm(dim=1, keepdim=True)
    flipped = target.clone()
    flipped[:, 3:] *= -1
    assert pose_loss(pred, target).item() == pytest.approx(pose_loss(pred, flipped).item())
    exact = target.clone()
    exact[:, 3:] *= -1
    _, q_term = pose_error_terms(exact, target)
    assert torch.allclose(q_term, torch.zeros(6))


def test_gradient_flows_and_is_finite_at_zero_error():
    gen = torch.Generator().manual_seed(1)
    pred = torch.randn(4, 7, generator=gen, requires_grad=True)
    target = torch.randn(4, 7, generator=gen)
    pose_loss(pred, target).backward()
    assert pred.grad is not None and pred.grad.abs().sum() > 0
    exact = IDENTITY_TARGET.clone().requires_grad_(True)
    pose_loss(exact, IDENTITY_TARGET, normalize=True).backward()
    assert torch.isfinite(exact.grad).all()


def test_aux_tuple_weights():
    target = torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]])
    main = torch.tensor([[1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]])  # loss 1
    aux = torch.tensor([[0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 1.0]])  # loss 2
    assert pose_loss((main, aux, aux), target).item() == pytest.approx(1.0 + 0.3 * 2 + 0.3 * 2)
    assert PoseLoss(aux_weights=(0.5, 0.1))([main, aux, aux], target).item() == pytest.approx(1.0 + 1.0 + 0.2)
    with pytest.raises(ValueError):
        pose_loss((main, aux, aux, aux), target)


def test_learned_loss_value_and_parameters():
    loss = LearnedPoseLoss(init_position_log_weight=0.5, init_orientation_log_weight=-1.0)
    assert len(list(loss.parameters())) == 2
    pred = torch.tensor([[3.0, 4.0, 0.0, 0.0, 0.0, 0.0, 2.0]])
    target = torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]])
    value = loss(pred, target)
    assert value.item() == pytest.approx(5.0 * math.exp(-0.5) + 0.5 + 1.0 * math.exp(1.0) - 1.0)
    value.backward()
    assert loss.position_log_weight.grad is not None and loss.orientation_log_weight.grad is not None


def test_build_loss():
    assert isinstance(build_loss(), PoseLoss) and build_loss().beta == 1.0
    assert build_loss("beta").beta == 500.0
    assert build_loss("beta", beta=250).beta == 250.0
    assert isinstance(build_loss("learned"), LearnedPoseLoss)
    with pytest.raises(ValueError, match="known losses"):
        build_loss("mse")
    with pytest.raises(ValueError):
        build_loss("paper", gamma=2)


def test_shape_mismatch_raises():
    with pytest.raises(ValueError):
        pose_loss(torch.zeros(2, 6), torch.zeros(2, 6))
    with pytest.raises(ValueError):
        pose_loss(torch.zeros(2, 7), torch.zeros(3, 7))
