"""The actors' inference-only views of the policy (torch and onnxruntime) compute the same
function as the net."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from actors import PolicyConfig, load_numpy_state_dict, state_dict_to_numpy
from actors.acting import ActingNet, OrtActingNet, make_acting
from actors.policy import gaussian_log_prob

SPEC = type("Spec", (), dict(width=80, height=64, history=10, max_range_m=4.5))


def nets(encoder: str, seed: int = 0, backend: str = "torch"):
    torch.manual_seed(seed)
    net = PolicyConfig(encoder=encoder, frame_features=64).build(SPEC)
    for p in net.parameters():  # past layer_init's near-zero heads, so outputs vary
        p.data.add_(0.05 * torch.randn_like(p))
    return net, make_acting(net, backend)


BACKENDS = ["torch", "onnxruntime"]


def inputs(b: int, seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    depth = 0.5 + 4.0 * torch.rand(b, 10, 64, 80, generator=g)
    vel = torch.rand(b, 2, generator=g) * torch.tensor([1.0, 3.0]) - torch.tensor([0.0, 1.5])
    goal = torch.rand(b, 2, generator=g) * torch.tensor([12.0, 6.2]) - torch.tensor([0.0, 3.1])
    return depth, vel, goal


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("encoder", ["stacked", "per_frame"])
@pytest.mark.parametrize("b", [1, 7, 33])
def test_same_outputs_as_the_net(encoder, b, backend):
    net, acting = nets(encoder, backend=backend)
    depth, vel, goal = inputs(b)
    with torch.no_grad():
        mean, log_std, value = net(depth, vel, goal)
        feats = None
        if encoder == "per_frame":
            f_net = net.encode_frames(depth.reshape(-1, 64, 80))
            f_act = acting.encode_frames(depth.reshape(-1, 64, 80))
            torch.testing.assert_close(f_act, f_net, atol=1e-5, rtol=1e-5)
            feats = f_net.reshape(b, 10, -1)
        for kw in ({"depth_m": depth}, {"depth_m": None, "frame_features": feats}):
            if kw["depth_m"] is None and feats is None:
                continue
            a_mean, _, a_value = acting.act(kw.pop("depth_m"), vel, goal, deterministic=True,
                                            **kw)
            torch.testing.assert_close(a_mean, mean, atol=1e-5, rtol=1e-5)
            torch.testing.assert_close(a_value, value, atol=1e-5, rtol=1e-5)
        # sampled actions: the same noise as the net's act with the same generator, and a
        # log-probability equal to the net's recomputation from the action
        a1, lp1, v1 = net.act(depth, vel, goal, generator=torch.Generator().manual_seed(3))
        a2, lp2, v2 = acting.act(depth, vel, goal, generator=torch.Generator().manual_seed(3))
        torch.testing.assert_close(a2, a1, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(lp2, gaussian_log_prob(a2, mean, log_std).sum(-1),
                                   atol=1e-4, rtol=1e-5)
        torch.testing.assert_close(v2, v1, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("backend", BACKENDS)
def test_follows_new_weights_only_after_refresh(backend):
    net, acting = nets("per_frame", backend=backend)
    other, _ = nets("per_frame", seed=5)
    depth, vel, goal = inputs(4)
    before = acting.act(depth, vel, goal, deterministic=True)[0]
    load_numpy_state_dict(net, state_dict_to_numpy(other))
    assert torch.equal(acting.act(depth, vel, goal, deterministic=True)[0], before)
    acting.refresh()
    with torch.no_grad():
        want = other(depth, vel, goal)[0]
    torch.testing.assert_close(acting.act(depth, vel, goal, deterministic=True)[0], want,
                               atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("backend", BACKENDS)
def test_bad_shapes_are_named(backend):
    net, acting = nets("stacked", backend=backend)
    depth, vel, goal = inputs(2)
    with pytest.raises(ValueError, match="depth_m must have shape"):
        acting.act(depth[:, :9], vel, goal)
    with pytest.raises(ValueError, match="needs encoder='per_frame'"):
        acting.encode_frames(depth[:, 0])
    _, pf = nets("per_frame", backend=backend)
    with pytest.raises(ValueError, match="frame_features must have shape"):
        pf.act(None, vel, goal, frame_features=torch.zeros(2, 9, 64))
    with pytest.raises(TypeError, match="needs a PolicyNet"):
        ActingNet(np.zeros(3))
    with pytest.raises(ValueError, match="inference='tensorrt'; allowed: onnxruntime | torch"):
        make_acting(net, "tensorrt")


def test_onnxruntime_and_torch_views_draw_the_same_actions():
    """The same generator gives both backends the same noise: equal actions, log-probs and
    values to float32 rounding, for a per-frame net acting from cached frame features."""
    net, torch_view = nets("per_frame")
    ort_view = OrtActingNet(net)
    depth, vel, goal = inputs(9)
    feats = torch_view.encode_frames(depth.reshape(-1, 64, 80)).reshape(9, 10, -1)
    torch.testing.assert_close(ort_view.encode_frames(depth.reshape(-1, 64, 80)).reshape(9, 10, -1),
                               feats, atol=1e-5, rtol=1e-5)
    outs = [v.act(None, vel, goal, generator=torch.Generator().manual_seed(11),
                  frame_features=feats) for v in (torch_view, ort_view)]
    for a, b in zip(*outs, strict=True):
        torch.testing.assert_close(b, a, atol=1e-5, rtol=1e-5)
    # no robots alive: empty outputs, not an error
    a, lp, v = ort_view.act(None, vel[:0], goal[:0], frame_features=feats[:0])
    assert a.shape == (0, 2) and lp.shape == (0,) and v.shape == (0,)


def test_one_run_step_equals_push_then_act_across_episode_starts():
    """OrtActingNet.act_step (encode, window update and heads in one onnxruntime run) leaves
    the cache and returns what FrameFeatureCache.push + ActingNet.act do, step after step,
    with robots restarting their episodes in between."""
    from actors.acting import act_on_new_frames
    from actors.policy import FrameFeatureCache

    net, torch_view = nets("per_frame")
    ort_view = OrtActingNet(net)
    caches = [FrameFeatureCache(v, 6) for v in (torch_view, ort_view)]
    depth, vel, goal = inputs(6)
    for c in caches:
        c.refill(np.arange(6), depth)
    g = torch.Generator().manual_seed(2)
    for t in range(4):
        slots = np.array([0, 2, 3, 5]) if t % 2 else np.arange(6)
        restart = (slots + t) % 3 == 0
        frames = 0.5 + 4.0 * torch.rand(len(slots), 64, 80, generator=g)
        outs = [act_on_new_frames(v, c, slots, frames, restart, vel[slots], goal[slots],
                                  generator=torch.Generator().manual_seed(t))
                for v, c in zip((torch_view, ort_view), caches, strict=True)]
        for a, b in zip(*outs, strict=True):
            torch.testing.assert_close(b, a, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(caches[1].features, caches[0].features, atol=1e-5,
                                   rtol=1e-5)
    with pytest.raises(ValueError, match="frames_m must have shape"):
        ort_view.act_step(caches[1], np.arange(2), frames[:1], np.zeros(2, bool), vel[:2],
                          goal[:2])
