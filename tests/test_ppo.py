"""PPO math on tiny cases computed by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from learner import ppo

G = 0.9  # gamma
L = 0.5  # lambda


def arr(*x, dtype=np.float32):
    return np.array(x, dtype=dtype)


def test_gae_single_episode_to_terminal():
    # One slot, 3 steps, terminal at the end: next value after the last row is 0.
    r, v = arr(1, 2, 3), arr(0.5, 1.0, 1.5)
    term, cut, boot = arr(0, 0, 1, dtype=bool), arr(0, 0, 0, dtype=bool), arr(0, 0, 99)
    adv, ret = ppo.gae(r, v, term, cut, boot, G, L)
    d2 = 3 - 1.5
    d1 = 2 + G * 1.5 - 1.0
    d0 = 1 + G * 1.0 - 0.5
    a2 = d2
    a1 = d1 + G * L * a2
    a0 = d0 + G * L * a1
    np.testing.assert_allclose(adv, [a0, a1, a2], rtol=1e-6)
    np.testing.assert_allclose(ret, adv + v, rtol=1e-6)


def test_gae_truncation_bootstraps_and_stops_the_recursion():
    # Row 1 truncated (time limit): its next value is boot[1]; row 2 starts a new episode and
    # is the last row of the fragment (cut): next value boot[2].
    r, v = arr(1, 1, 1), arr(0, 0, 0)
    term = arr(0, 0, 0, dtype=bool)
    cut = arr(0, 1, 1, dtype=bool)
    boot = arr(0, 10, 20)
    adv, _ = ppo.gae(r, v, term, cut, boot, G, L)
    a2 = 1 + G * 20
    a1 = 1 + G * 10  # no G*L*a2: the episode was cut at row 1
    a0 = 1 + G * 0 + G * L * a1  # next value of row 0 is values[1] = 0
    np.testing.assert_allclose(adv, [a0, a1, a2], rtol=1e-6)


def test_gae_terminal_ignores_bootstrap_even_when_also_truncated():
    r, v = arr(2.0), arr(0.5)
    adv, _ = ppo.gae(r, v, arr(1, dtype=bool), arr(1, dtype=bool), arr(100.0), G, L)
    np.testing.assert_allclose(adv, [2.0 - 0.5])


def test_gae_two_slots_do_not_leak_into_each_other():
    # Slot 0: rows 0-1 (fragment end at 1), slot 1: rows 2-3 (terminal at 3).
    r, v = arr(1, 1, 5, 5), arr(1, 1, 2, 2)
    term = arr(0, 0, 0, 1, dtype=bool)
    cut = arr(0, 1, 0, 0, dtype=bool)
    boot = arr(0, 3, 0, 0)
    adv, _ = ppo.gae(r, v, term, cut, boot, G, L)
    a1 = 1 + G * 3 - 1
    a0 = (1 + G * 1 - 1) + G * L * a1
    a3 = 5 - 2
    a2 = (5 + G * 2 - 2) + G * L * a3
    np.testing.assert_allclose(adv, [a0, a1, a2, a3], rtol=1e-6)


def test_monte_carlo_with_episode_end_and_truncation_bootstrap():
    # Slot rows: ep A = rows 0-1 (terminal at 1), ep B = rows 2-3 (fragment end at 3).
    r = arr(1, 2, 3, 4)
    term = arr(0, 1, 0, 0, dtype=bool)
    cut = arr(0, 0, 0, 1, dtype=bool)
    boot = arr(0, 0, 0, 10)
    g = ppo.monte_carlo_returns(r, term, cut, boot, G)
    g3 = 4 + G * 10
    g2 = 3 + G * g3
    g1 = 2.0
    g0 = 1 + G * g1
    np.testing.assert_allclose(g, [g0, g1, g2, g3], rtol=1e-6)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.integers(0, 2)),
                min_size=1, max_size=12))
def test_monte_carlo_equals_gae_with_lambda_one(rows):
    r = np.array([x[0] for x in rows], np.float32)
    v = np.array([x[1] for x in rows], np.float32)
    kind = np.array([x[2] for x in rows])
    kind[-1] = max(kind[-1], 1)
    term, cut = kind == 2, kind == 1
    boot = np.where(cut, 1.5, 0).astype(np.float32)
    adv, _ = ppo.gae(r, v, term, cut, boot, G, 1.0)
    g = ppo.monte_carlo_returns(r, term, cut, boot, G)
    np.testing.assert_allclose(adv, g - v, rtol=1e-5, atol=1e-4)


def test_last_row_must_end_its_run():
    with pytest.raises(ValueError, match="last row"):
        ppo.gae(arr(1), arr(0), arr(0, dtype=bool), arr(0, dtype=bool), arr(0), G, L)


def test_clipped_surrogate_positive_advantage_clips_above():
    old = torch.zeros(2)
    new = torch.log(torch.tensor([1.5, 0.9]))  # ratios 1.5 (clipped to 1.2) and 0.9
    adv = torch.tensor([1.0, 1.0])
    loss, ratio, _ = ppo.clipped_surrogate(new, old, adv, 0.2)
    # max(-A r, -A clip(r)): row 0 -> max(-1.5, -1.2) = -1.2; row 1 -> max(-0.9, -0.9)
    assert loss.item() == pytest.approx((-1.2 - 0.9) / 2)
    np.testing.assert_allclose(ratio.numpy(), [1.5, 0.9], rtol=1e-6)


def test_clipped_surrogate_negative_advantage_clips_below():
    old = torch.zeros(2)
    new = torch.log(torch.tensor([0.5, 1.5]))
    adv = torch.tensor([-2.0, -2.0])
    loss, _, _ = ppo.clipped_surrogate(new, old, adv, 0.2)
    # row 0: max(1.0, 2*0.8=1.6) = 1.6 (clipped); row 1: max(3.0, 2.4) = 3.0 (pessimistic)
    assert loss.item() == pytest.approx((1.6 + 3.0) / 2)


def test_clipped_surrogate_has_no_gradient_where_clipped():
    new = torch.log(torch.tensor([1.5])).requires_grad_()
    loss, _, _ = ppo.clipped_surrogate(new, torch.zeros(1), torch.ones(1), 0.2)
    loss.backward()
    assert new.grad.item() == 0.0
    new2 = torch.log(torch.tensor([1.1])).requires_grad_()
    loss2, _, _ = ppo.clipped_surrogate(new2, torch.zeros(1), torch.ones(1), 0.2)
    loss2.backward()
    assert new2.grad.item() == pytest.approx(-1.1)  # d(-r)/dlogp = -r


def test_approx_kl_and_clipfrac():
    logratio = torch.log(torch.tensor([1.0, 1.5, 0.7]))
    kl = ppo.approx_kl(logratio).item()
    expect = np.mean([(r - 1) - math.log(r) for r in (1.0, 1.5, 0.7)])
    assert kl == pytest.approx(expect, rel=1e-6)
    assert kl >= 0
    assert ppo.clipfrac(logratio.exp(), 0.2).item() == pytest.approx(2 / 3)


def test_value_loss_and_explained_variance():
    assert ppo.value_loss(torch.tensor([1.0, 3.0]), torch.tensor([0.0, 0.0])).item() == 2.5
    y = np.array([1.0, 2.0, 3.0])
    assert ppo.explained_variance(y, y) == 1.0
    assert ppo.explained_variance(np.full(3, 2.0), y) == pytest.approx(0.0)
    assert math.isnan(ppo.explained_variance(y, np.ones(3)))


def test_advantage_normalisation():
    x = torch.tensor([1.0, 2.0, 3.0, 6.0])
    n = ppo.normalize(x)
    assert n.mean().item() == pytest.approx(0.0, abs=1e-6)
    assert n.std().item() == pytest.approx(1.0, rel=1e-5)
    np.testing.assert_allclose(n.numpy(), ((x - 3) / x.std()).numpy(), rtol=1e-5)
    assert ppo.normalize(torch.tensor([4.0])).item() == 0.0


def test_entropy_sums_dimensions():
    dist = torch.distributions.Normal(torch.zeros(3, 2), torch.full((3, 2), 0.1))
    per_dim = 0.5 * math.log(2 * math.pi * math.e * 0.01)
    assert ppo.entropy(dist).item() == pytest.approx(2 * per_dim, rel=1e-6)
