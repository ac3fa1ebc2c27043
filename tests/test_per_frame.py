"""The per-frame depth encoder: the actors' feature cache, the learner's recomputation, the
segment minibatches, the kept per-frame policies, and the stacked network still loading
checkpoints in the format of releases 1 and 2."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from built_policies import stacked_checkpoint  # tests/built_policies.py

import envsim
from actors import (
    FrameFeatureCache,
    PolicyNet,
    RolloutWorker,
    TrajectoryBatch,
    load_numpy_state_dict,
)
from actors.batch import blank_batch
from evaluation.core import load_policy
from evaluation.evaluate import evaluate
from learner import config as C
from learner.learner import Learner
from learner.samples import flatten, minibatch_rows

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parent.parent
PER_FRAME = {"learn_std": True, "init_log_std": -1.0, "encoder": "per_frame",
             "frame_features": 16}


def per_frame_ppo(**kw) -> C.PPOConfig:
    base = dict(update_agent_steps=32, minibatches=2, epochs=1, encoder="per_frame",
                frame_features=16, segment_steps=8)
    return C.PPOConfig(**{**base, **kw})


@pytest.fixture(scope="module")
def rollout(staged_scene):
    """A per-frame worker over episodes of 9 steps against fragments of 7 (so resets fall
    inside fragments and histories continue across fragment boundaries), with new weights
    before each fragment, as the learner sends them."""
    cfg = envsim.EnvConfig(max_steps=9, collision_ends="agent")
    w = RolloutWorker(0, cfg, staged_scene, n_envs=2, fragment_steps=7, seed=3,
                      policy_config=PER_FRAME, keep_full_history=True)
    learner = Learner(w.depth_spec, per_frame_ppo(), seed=5)
    out = []
    try:
        for version in range(1, 4):
            with torch.no_grad():  # other weights every fragment: the cache must not go stale
                for p in learner.net.parameters():
                    p.add_(0.05 * torch.randn_like(p))
            sd, _ = learner.weights()
            w.set_weights(sd, version)
            b = TrajectoryBatch.from_bytes(w.collect_bytes())
            out.append((b, w.last_full_history, learner.weights()[0], cache_check(w)))
    finally:
        w.close()
    return out


def cache_check(w: RolloutWorker) -> float:
    """Largest gap between the worker's cached features of its alive robots and their env
    depth histories encoded from scratch. The cache holds the window the robots last acted
    on; the env has stepped once since, so the cache's newest 9 are the env's oldest 9."""
    gap = 0.0
    for e, env in enumerate(w.envs):
        alive = np.flatnonzero(env.alive & ~w._ep_start[e])
        if len(alive) == 0:
            continue
        hist = torch.from_numpy(envsim.depth_mm_to_m(w._obs[e].depth_mm[alive]))
        with torch.no_grad():
            fresh = w.policy.encode_frames(hist.reshape(-1, *hist.shape[2:]))
        fresh = fresh.reshape(len(alive), w.depth_spec.history, -1)
        cached = w._features.features[torch.from_numpy(e * w.n_agents + alive)]
        gap = max(gap, float((cached[:, 1:] - fresh[:, :-1]).abs().max()))
    return gap


def test_rollout_features_equal_the_learners_recomputation(rollout):
    starts = contexts = 0
    for batch, (full_rows, _), weights, gap in rollout:
        assert gap < 1e-5
        starts += int(batch.episode_start.sum())
        contexts += len(batch.context_slot)
        learner = Learner(envsim.CameraConfig().spec, per_frame_ppo(), seed=0)
        load_numpy_state_dict(learner.net, weights)
        s = flatten([batch], 0.99, 0.95)
        d = learner._to_device(s)
        # the learner's histories are the env's own (through the frame table and index)
        np.testing.assert_array_equal(s.histories_mm(), full_rows)
        rows = torch.arange(s.n)
        with torch.no_grad():
            logp, _, value, frames_per_sample = learner.evaluate_rows(d, rows)
            # and the whole-history forward pass agrees with the shared-frame one
            ref_logp, _, ref_value = learner.net.evaluate_actions(
                torch.from_numpy(envsim.depth_mm_to_m(full_rows)), s.velocity, s.goal,
                s.action)
        np.testing.assert_allclose(logp.numpy(), batch.logp, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(value.numpy(), batch.value, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(logp.numpy(), ref_logp.numpy(), rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(value.numpy(), ref_value.numpy(), rtol=1e-4, atol=1e-4)
        assert frames_per_sample < batch.history  # frames are shared between samples
    assert starts > 0 and contexts > 0  # resets inside fragments and histories across them


def test_the_frame_bucket_pads_the_encoding_and_changes_no_output(rollout):
    """Distinct frames are encoded in multiples of Learner.frame_bucket (copies of the last
    one, whose features are never read): outputs and the frames-per-sample count are those
    of the unpadded encoding, and the padding gets no gradient."""
    batch, _, weights, _ = rollout[0]
    s = flatten([batch], 0.99, 0.95)
    rows = torch.arange(s.n)
    out = {}
    for bucket in (1, 256):
        learner = Learner(envsim.CameraConfig().spec, per_frame_ppo(), seed=0)
        load_numpy_state_dict(learner.net, weights)
        learner.frame_bucket = bucket
        d = learner._to_device(s)
        encoded: list[int] = []
        hook = learner.net.conv.register_forward_hook(
            lambda m, i, o, seen=encoded: seen.append(len(o)))
        logp, _, value, fps = learner.evaluate_rows(d, rows)
        hook.remove()
        (logp.sum() + value.sum()).backward()
        grad = learner.net.conv[0].weight.grad.clone()
        out[bucket] = (logp.detach(), value.detach(), fps, encoded[0], grad)
    distinct = len(np.unique(s.history_index))
    assert out[1][3] == distinct and out[256][3] == -(-distinct // 256) * 256 > distinct
    assert out[1][2] == out[256][2] == distinct / s.n
    for k in (0, 1, 4):  # logp, value and the first layer's gradient
        torch.testing.assert_close(out[256][k], out[1][k], rtol=1e-5, atol=1e-5)


def test_cache_restarts_like_the_env_history():
    net = PolicyNet(envsim.CameraConfig().spec, encoder="per_frame", frame_features=8)
    cache = FrameFeatureCache(net, 3)
    frames = torch.rand(4, 64, 80) * 4.0
    with torch.no_grad():
        enc = net.encode_frames(frames)
    cache.push(np.array([0, 1]), frames[:2], np.array([True, True]))
    out = cache.push(np.array([0, 1]), frames[2:], np.array([False, True]))
    torch.testing.assert_close(out[0, :-1], enc[0].expand(9, -1))  # the reset frame, repeated
    torch.testing.assert_close(out[0, -1], enc[2])
    torch.testing.assert_close(out[1], enc[3].expand(10, -1))  # a new episode refills
    assert float(cache.features[2].abs().max()) == 0.0  # other slots untouched
    # refilled from a history ending in the frame about to be pushed: push completes it
    hist = torch.rand(1, 10, 64, 80) * 4.0
    cache.refill(np.array([2]), hist)
    out = cache.push(np.array([2]), hist[:, -1], np.array([False]))
    with torch.no_grad():
        torch.testing.assert_close(out[0], net.encode_frames(hist[0]))


@pytest.mark.parametrize("n,parts,segment", [(100, 4, 32), (4096, 4, 32), (37, 8, 64),
                                              (10, 10, 3), (129, 3, 0)])
def test_segment_minibatches_cover_every_row_once(n, parts, segment):
    g = torch.Generator().manual_seed(0)
    for _epoch in range(3):
        mbs = minibatch_rows(n, parts, g, segment)
        assert len(mbs) == parts
        rows = torch.cat(mbs).sort().values
        assert torch.equal(rows, torch.arange(n))
        assert max(len(m) for m in mbs) - min(len(m) for m in mbs) <= 1
        steps = torch.cat([torch.diff(m) for m in mbs])
        if segment and len(steps):  # contiguous stretches: most neighbours are consecutive
            assert (steps == 1).float().mean() >= 1 - 2 / segment


def test_per_frame_update_learns_from_real_batches(rollout):
    learner = Learner(envsim.CameraConfig().spec, per_frame_ppo(epochs=2), seed=0)
    before = {k: v.clone() for k, v in learner.net.state_dict().items()}
    m = learner.train([b for b, *_ in rollout])
    assert "skipped" not in m and learner.version == 1
    assert 1.0 <= m["learner/frames_per_sample"] < 10.0
    assert m["learner/epoch_samples_per_s"] > 0
    changed = [k for k, v in learner.net.state_dict().items() if not torch.equal(v, before[k])]
    assert any(k.startswith("conv.") for k in changed)  # gradients reach the frame encoder
    assert any(k.startswith("conv_fc.") for k in changed)


@pytest.mark.parametrize("memory", [0, 8])
def test_warm_up_changes_no_later_update(rollout, memory):
    """Learner.warm_up trains on a blank batch and undoes it: the next updates' losses and
    weights are bit-identical to a learner that never warmed up, and the blank batch
    survives the wire."""
    batches = [b for b, *_ in rollout]
    if memory:
        for b in batches:
            b.memory_in = np.zeros((b.n_rows, memory), dtype=np.float32)
    results = []
    for warm in (False, True):
        learner = Learner(envsim.CameraConfig().spec, per_frame_ppo(epochs=2, memory=memory),
                          seed=0)
        if warm:
            m = learner.warm_up(300, 7)
            assert m["learner/samples"] == 300 and learner.version == 0
            assert learner.agent_steps == 0 and not learner.optimizer.state
        results.append([learner.train(batches[:2]), learner.train(batches[2:])])
        results[-1].append(learner.net.state_dict())
    for cold, warm in zip(results[0][:2], results[1][:2], strict=True):
        assert {k: v for k, v in cold.items() if k.startswith("losses/")} == \
            {k: v for k, v in warm.items() if k.startswith("losses/")}
    for k, v in results[0][2].items():
        assert torch.equal(v, results[1][2][k]), k
    spec = envsim.CameraConfig().spec
    blank = blank_batch(20, 7, spec.height, spec.width, spec.history, 5000, memory=memory)
    again = TrajectoryBatch.from_bytes(blank.to_bytes())
    assert again.n_rows == 20 and len(again.context_slot) == 3 and not again.episode_start.any()


def test_no_update_is_larger_than_the_bound(tmp_path):
    """max_update_rows bounds every update of a real run (batches of 2 envs x 4 robots x
    9 steps = 72 rows against 100 agent-steps per update), and the run warms its heap up to
    that bound before the first update."""
    import json
    import subprocess
    import sys

    from learner.trainer import max_update_rows

    flags = {"rollout.actors": 0, "rollout.envs_per_actor": 2, "rollout.fragment_steps": 9,
             "ppo.update_agent_steps": 100, "ppo.minibatches": 2}
    nested: dict = {}
    for k, v in flags.items():
        section, key = k.split(".")
        nested.setdefault(section, {})[key] = v
    bound = max_update_rows(C.resolve("default", overrides=nested), 4)
    assert bound == 99 + 72
    run = tmp_path / "run"
    out = subprocess.run(
        [sys.executable, "-m", "learner.main", "--quiet", "--no-release", "--run-dir", str(run),
         "--total-steps", "500", "--set", 'env.scenario="square"', "--set", "run.eval_every=0",
         *[a for k, v in flags.items() for a in ("--set", f"{k}={v}")]],
        check=True, cwd=ROOT, timeout=600, capture_output=True, text=True)
    assert f"heap reserved for the largest update ({bound} rows)" in out.stderr
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) >= 3 and all(r["learner/samples"] <= bound for r in rows)
    assert max(r["learner/samples"] for r in rows) > 100  # the overshoot is real


def test_default_preset_is_per_frame_and_the_paper_stays_stacked():
    d, p = C.default(), C.paper()
    assert d.ppo.encoder == "per_frame" and d.ppo.segment_steps > 0
    assert p.ppo.encoder == "stacked" and p.ppo.segment_steps == 0
    # a config saved before the encoder existed is the stacked network it trained
    text = C.dumps(d).replace('encoder = "per_frame"\n', "").replace("segment_steps = 32\n", "")
    old = C.loads(text)
    assert old.ppo.encoder == "stacked" and old.ppo.segment_steps == 0


@pytest.mark.parametrize("release", [1, 2])
def test_stacked_network_loads_checkpoints_of_releases_1_and_2(release, tmp_path):
    pol = load_policy(stacked_checkpoint(tmp_path / f"release{release}.pt", release))
    assert pol.net.encoder == "stacked" and pol.train_config.ppo.encoder == "stacked"
    r = evaluate(pol, "square", episodes=1, max_steps=60)
    assert r["episodes"] == 1


def test_evaluation_cache_acts_as_the_full_history_would():
    """Evaluation steps a per-frame net through its feature cache (restarted at each reset);
    its actions equal those of the full-history forward pass, step by step."""
    from evaluation.core import act_batched

    net = PolicyNet(envsim.CameraConfig().spec, encoder="per_frame", frame_features=16).eval()
    env = envsim.SwarmEnv("square", config=envsim.EnvConfig(max_steps=12,
                                                            collision_ends="agent"), seed=0)
    cache = FrameFeatureCache(net, env.n_agents)
    restart = np.ones((1, env.n_agents), bool)
    gen = torch.Generator().manual_seed(0)
    try:
        for episode in range(2):
            obs = env.reset(seed=episode)
            restart[0] = True
            while not env.done:
                full = act_batched(net, [env], [obs], True, gen)[0]
                fast = act_batched(net, [env], [obs], True, gen,
                                   (cache, [0], env.n_agents, restart))[0]
                np.testing.assert_allclose(fast, full, rtol=1e-5, atol=1e-5)
                obs = env.step(fast).obs
    finally:
        env.close()


@pytest.mark.parametrize("name, camera", [("default.pt", (160, 40, 200.0)),
                                          ("generalist_v6.pt", (120, 40, 120.0)),
                                          ("generalist_v4.pt", (80, 64, 60.0))])
def test_the_shipped_per_frame_policies_load_and_act_with_their_own_camera(name, camera):
    pol = load_policy(ROOT / "policies" / name)
    assert pol.net.encoder == "per_frame" and pol.train_config.ppo.segment_steps > 0
    cam = envsim.CameraConfig(**pol.train_config.env.camera)
    assert (cam.width, cam.height, cam.hfov_deg) == camera
    assert (pol.net.width, pol.net.height) == camera[:2]
    r = evaluate(pol, "swap", episodes=1, max_steps=60)
    assert r["episodes"] == 1


@pytest.mark.parametrize("size", [(40, 120), (42, 123)])
def test_space_to_depth_conv_equals_the_plain_convolution_and_its_gradients(size):
    # The per-frame encoder's first layer trains as a space-to-depth convolution: the same
    # outputs and the same gradients as the plain Conv2d with the same parameters, also for
    # images whose sides are not multiples of the stride.
    from actors.policy import SpaceToDepthConv2d

    torch.manual_seed(0)
    fast = SpaceToDepthConv2d(1, 16, 8, stride=4)
    plain = torch.nn.Conv2d(1, 16, 8, stride=4)
    plain.load_state_dict(fast.state_dict())
    x = torch.rand(5, 1, *size)
    xf, xp = x.clone().requires_grad_(), x.clone().requires_grad_()
    yf, yp = fast(xf), plain(xp)
    assert yf.shape == yp.shape
    torch.testing.assert_close(yf, yp, rtol=1e-5, atol=1e-5)
    g = torch.randn_like(yp)
    (yf * g).sum().backward()
    (yp * g).sum().backward()
    torch.testing.assert_close(fast.weight.grad, plain.weight.grad, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(fast.bias.grad, plain.bias.grad, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(xf.grad, xp.grad, rtol=1e-5, atol=1e-5)
    with torch.no_grad():  # acting and export run the plain convolution itself
        torch.testing.assert_close(fast(x), plain(x), rtol=0, atol=0)
    with pytest.raises(ValueError, match="multiple of stride"):
        SpaceToDepthConv2d(1, 16, 6, stride=4)


def test_per_frame_net_trains_its_first_layer_as_space_to_depth():
    from actors.policy import SpaceToDepthConv2d

    spec = envsim.CameraConfig().spec
    net = PolicyNet(spec, encoder="per_frame")
    assert isinstance(net.conv[0], SpaceToDepthConv2d)
    # an ordinary Conv2d's parameters under the same names: the shipped policies load
    assert tuple(net.state_dict()["conv.0.weight"].shape) == (16, 1, 8, 8)
    assert type(PolicyNet(spec, encoder="stacked").conv[0]) is torch.nn.Conv2d
