"""PolicyNet: bounded means, consistent log-probabilities, fixed vs learned std, weights I/O."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch.distributions import Normal

import envsim
from actors import PolicyNet, load_numpy_state_dict, state_dict_to_numpy
from actors.policy import PolicyConfig

torch.set_num_threads(1)
SPEC = envsim.DepthSpec()


def inputs(b: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    depth = SPEC.min_range_m + torch.rand(b, SPEC.history, SPEC.height, SPEC.width, generator=g) * (
        SPEC.max_range_m - SPEC.min_range_m
    )
    vel = torch.stack([torch.rand(b, generator=g), (torch.rand(b, generator=g) - 0.5) * 3], 1)
    goal = torch.stack([torch.rand(b, generator=g) * 10, (torch.rand(b, generator=g) - 0.5) * 6], 1)
    return depth, vel, goal


def test_shapes_and_initial_means():
    torch.manual_seed(0)
    net = PolicyNet(SPEC)
    mean, log_std, value = net(*inputs(5))
    assert mean.shape == (5, 2) and log_std.shape == (5, 2) and value.shape == (5,)
    # policy head gain 0.01: the initial means sit at the middle of the action box
    assert torch.allclose(mean[:, 0], torch.full((5,), 0.5), atol=0.05)
    assert torch.allclose(mean[:, 1], torch.zeros(5), atol=0.1)


@pytest.mark.parametrize("scale", [1.0, 1e3])
def test_means_inside_bounds_for_extreme_inputs(scale):
    torch.manual_seed(1)
    net = PolicyNet(SPEC)
    with torch.no_grad():  # saturate the heads
        for p in net.parameters():
            p.mul_(scale)
    b = 6
    depth = torch.stack([
        torch.zeros(SPEC.history, SPEC.height, SPEC.width),
        torch.full((SPEC.history, SPEC.height, SPEC.width), 1e6),
        torch.full((SPEC.history, SPEC.height, SPEC.width), SPEC.max_range_m),
        torch.full((SPEC.history, SPEC.height, SPEC.width), SPEC.min_range_m),
        torch.full((SPEC.history, SPEC.height, SPEC.width), -1e6),
        torch.rand(SPEC.history, SPEC.height, SPEC.width) * 1e4,
    ])
    vel = torch.tensor([[1e6, -1e6], [-1e6, 1e6], [0, 0], [1, math.pi / 2], [0, -1e9], [1e9, 0]])
    goal = torch.tensor([[1e6, 1e3], [0, -1e3], [1e9, math.pi], [0, 0], [1e-9, -math.pi], [5, 2]])
    mean, _, value = net(depth, vel, goal)
    assert mean.shape == (b, 2)
    assert torch.isfinite(mean).all() and torch.isfinite(value).all()
    assert (mean[:, 0] >= 0).all() and (mean[:, 0] <= 1).all()
    assert (mean[:, 1].abs() <= math.pi / 2).all()
    if scale > 1:  # the bounds are actually reached, not just respected near the middle
        assert (mean[:, 0].min() < 0.01) or (mean[:, 0].max() > 0.99) or \
            (mean[:, 1].abs().max() > 1.5)


def test_logp_consistency_between_act_evaluate_and_distribution():
    torch.manual_seed(2)
    net = PolicyNet(SPEC, learn_std=True, init_log_std=-0.5)
    x = inputs(7, seed=3)
    action, logp, value = net.act(*x, generator=torch.Generator().manual_seed(0))
    logp2, entropy, value2 = net.evaluate_actions(*x, action)
    dist = net.distribution(*x)
    assert isinstance(dist, Normal)
    assert torch.allclose(logp, logp2, atol=1e-5)
    assert torch.allclose(logp, dist.log_prob(action).sum(-1), atol=1e-5)
    assert torch.allclose(value, value2)
    mean, log_std, _ = net(*x)
    manual = (-((action - mean) ** 2) / (2 * torch.exp(2 * log_std)) - log_std
              - 0.5 * math.log(2 * math.pi)).sum(-1)
    assert torch.allclose(logp, manual, atol=1e-4)
    assert torch.allclose(entropy, (0.5 + 0.5 * math.log(2 * math.pi) + log_std).sum(-1))
    # actions are raw samples: not clipped to the box, and not the mean
    assert not torch.allclose(action, mean)
    det, det_logp, _ = net.act(*x, deterministic=True)
    assert torch.equal(det, mean)
    assert torch.allclose(det_logp, dist.log_prob(mean).sum(-1))
    # numpy inputs (float64 included) work the same
    a_np = net.act(*(t.numpy().astype(np.float64) for t in x), deterministic=True)[0]
    assert torch.allclose(a_np, det)


def test_act_generator_makes_sampling_reproducible():
    net = PolicyNet(SPEC)
    x = inputs(4)
    a1 = net.act(*x, generator=torch.Generator().manual_seed(5))[0]
    a2 = net.act(*x, generator=torch.Generator().manual_seed(5))[0]
    a3 = net.act(*x, generator=torch.Generator().manual_seed(6))[0]
    assert torch.equal(a1, a2) and not torch.equal(a1, a3)


def test_fixed_std_is_a_buffer_at_paper_sigma():
    net = PolicyNet(SPEC, learn_std=False, init_log_std=math.log(0.1))
    names = {n for n, _ in net.named_parameters()}
    assert "log_std" not in names and "log_std" in net.state_dict()
    _, log_std, _ = net(*inputs(3))
    assert torch.allclose(log_std.exp(), torch.full((3, 2), 0.1))
    logp, entropy, value = net.evaluate_actions(*inputs(3), torch.zeros(3, 2))
    (logp.sum() + entropy.sum() + value.sum()).backward()
    assert net.log_std.grad is None
    assert net.mean_head.weight.grad is not None


def test_learned_std_gets_gradients():
    net = PolicyNet(SPEC, learn_std=True, init_log_std=-1.0)
    assert "log_std" in {n for n, _ in net.named_parameters()}
    logp, entropy, _ = net.evaluate_actions(*inputs(3), torch.full((3, 2), 0.3))
    (logp.sum() + entropy.sum()).backward()
    assert net.log_std.grad is not None and torch.all(net.log_std.grad != 0)


def test_depth_is_scaled_by_max_range():
    net = PolicyNet(SPEC)
    captured = {}

    def hook(module, args, output):
        captured["x"] = args[0]

    net.conv.register_forward_hook(hook)
    d = torch.full((1, SPEC.history, SPEC.height, SPEC.width), SPEC.max_range_m)
    net(d, torch.zeros(1, 2), torch.zeros(1, 2))
    assert torch.allclose(captured["x"], torch.ones_like(d))


def test_state_dict_numpy_round_trip():
    torch.manual_seed(3)
    a, b = PolicyNet(SPEC, learn_std=False), PolicyNet(SPEC, learn_std=False)
    x = inputs(2)
    assert not torch.allclose(a(*x)[0], b(*x)[0])
    sd = state_dict_to_numpy(a)
    assert all(isinstance(v, np.ndarray) for v in sd.values())
    load_numpy_state_dict(b, sd)
    for ta, tb in zip(a(*x), b(*x), strict=True):
        assert torch.equal(ta, tb)
    sd["mean_head.bias"][:] = 9.0  # the numpy copy does not alias the module
    assert not torch.all(a.mean_head.bias == 9.0)


def test_load_rejects_mismatched_state_dicts():
    net = PolicyNet(SPEC)
    sd = state_dict_to_numpy(net)
    bad = dict(sd)
    bad["mean_head.bias"] = np.zeros(3, np.float32)
    with pytest.raises(ValueError, match="mean_head.bias"):
        load_numpy_state_dict(net, bad)
    with pytest.raises(ValueError, match="missing"):
        load_numpy_state_dict(net, {k: v for k, v in sd.items() if k != "log_std"})
    with pytest.raises(ValueError, match="unexpected"):
        load_numpy_state_dict(net, {**sd, "extra": np.zeros(1)})


def test_bad_shapes_and_configs_rejected():
    with pytest.raises(ValueError, match="too small"):
        PolicyNet(envsim.DepthSpec(width=16, height=16))
    with pytest.raises(ValueError, match="init_log_std"):
        PolicyNet(SPEC, init_log_std=float("nan"))
    net = PolicyNet(SPEC)
    with pytest.raises(ValueError, match="depth_m must have shape"):
        net(torch.zeros(2, 3, SPEC.height, SPEC.width), torch.zeros(2, 2), torch.zeros(2, 2))
    assert PolicyConfig.from_any({"learn_std": False}) == PolicyConfig(learn_std=False)
    with pytest.raises(ValueError, match="unknown policy option"):
        PolicyConfig.from_any({"sigma": 0.1})


def test_other_depth_spec_sizes():
    spec = envsim.DepthSpec(width=48, height=40, history=4, max_range_m=6.0)
    net = PolicyNet(spec)
    d = torch.rand(3, 4, 40, 48) * 6
    mean, log_std, value = net(d, torch.zeros(3, 2), torch.ones(3, 2))
    assert mean.shape == (3, 2) and value.shape == (3,)
