"""The paper's regressor loss against hand-computed values."""

from __future__ import annotations

import math

import torch

from latitude_export.regressor.loss import RegressorLoss, pose_loss, quaternion_distance

P_HAT = torch.tensor([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]])
P = torch.tensor([[1.0, 2.0, 7.0], [3.0, 4.0, 0.0]])          # distances 4 and 5 m
Q_HAT = torch.tensor([[1.0, 0.0, 0.0, 0.0], [0.6, 0.8, 0.0, 0.0]])
Q = torch.tensor([[0.0, 0.0, 0.0, 2.0], [-3.0, -4.0, 0.0, 0.0]])  # unit: (0,0,0,1); -(0.6,0.8,0,0)


def test_quaternion_distance_normalises_target_and_ignores_sign():
    d = quaternion_distance(Q_HAT, Q)
    # sample 1: both signs give sqrt(2); sample 2: q = -q_hat, so the distance is 0, not 2.
    torch.testing.assert_close(d, torch.tensor([math.sqrt(2.0), 0.0]))


def test_pose_loss_hand_computed():
    loss = pose_loss(P_HAT, Q_HAT, P, Q, gamma=10.0)
    expected = ((4.0 + 10.0 * math.sqrt(2.0)) + (5.0 + 0.0)) / 2  # 11.5711
    assert abs(float(loss) - expected) < 1e-5


def test_total_is_real_plus_beta_syn_with_paper_defaults():
    weights = RegressorLoss()
    assert (weights.gamma, weights.beta) == (250.0, 0.8)
    loss = RegressorLoss(gamma=10.0, beta=0.5)
    real = (P_HAT, Q_HAT, P, Q)
    syn = (P_HAT.flip(0), Q_HAT, P, Q)  # distances |(0,0,0)-(1,2,7)| and |(1,2,3)-(3,4,0)|
    terms = loss(real, syn)
    syn_expected = ((math.sqrt(54.0) + 10.0 * math.sqrt(2.0)) + math.sqrt(17.0)) / 2
    assert abs(float(terms.syn) - syn_expected) < 1e-5
    assert abs(float(terms.total) - (float(terms.real) + 0.5 * syn_expected)) < 1e-5
    only_real = loss(real)
    assert float(only_real.syn) == 0.0 and float(only_real.total) == float(only_real.real)


def test_gradient_is_finite_at_zero_error():
    p_hat = P.clone().requires_grad_(True)
    q_hat = (Q / Q.norm(dim=-1, keepdim=True)).clone().requires_grad_(True)
    pose_loss(p_hat, q_hat, P, Q).backward()
    assert torch.isfinite(p_hat.grad).all() and torch.isfinite(q_hat.grad).all()
