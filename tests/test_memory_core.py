"""The opt-in recurrent core (``ppo.memory``): acting views equal the net step by step, the
worker's rows carry the state they acted from, the wire checks it, the learner's BPTT replay
reproduces acting, training moves the core, and the export and the robot runtime carry it.

Real parts only: MuJoCo rollouts of the ``square`` scenario, onnxruntime, torch's ONNX
exporter and ``runtime.Policy``.
"""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
import torch
from built_policies import NO_NOISE, random_checkpoint  # tests/built_policies.py

import envsim
import runtime
from actors import BatchFormatError, FrameFeatureCache, PolicyNet, RolloutWorker, TrajectoryBatch
from actors import batch as batch_mod
from actors.acting import act_on_new_frames, make_acting
from actors.history import rebuild_history
from learner import checkpoint as ckpt
from learner import config as C
from learner.export import export_onnx
from learner.learner import Learner
from learner.samples import flatten, minibatch_rows

torch.set_num_threads(1)
M = 8
SPEC = type("Spec", (), dict(width=48, height=40, history=10, max_range_m=4.5))
BACKENDS = ["torch", "onnxruntime"]
POLICY = {"encoder": "per_frame", "frame_features": 16, "memory": M}


def memory_net(spec=SPEC, memory: int = M, seed: int = 0) -> PolicyNet:
    torch.manual_seed(seed)
    net = PolicyNet(spec, encoder="per_frame", frame_features=16, memory=memory).eval()
    with torch.no_grad():  # past the zero biases and near-zero heads, so everything varies
        for p in net.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return net


# --------------------------------------------------------------------------- the net
def test_memory_needs_the_per_frame_encoder_and_a_sane_size():
    with pytest.raises(ValueError, match=r"memory=8 needs encoder='per_frame'.*'stacked'"):
        PolicyNet(SPEC, encoder="stacked", memory=8)
    for bad in (-1, 1025, True, 2.0):
        with pytest.raises(ValueError, match=r"memory=.*allowed integers 0\.\.1024"):
            PolicyNet(SPEC, encoder="per_frame", memory=bad)


def test_memory_zero_is_the_net_without_a_core():
    torch.manual_seed(0)
    plain = PolicyNet(SPEC, encoder="per_frame")
    torch.manual_seed(0)
    zero = PolicyNet(SPEC, encoder="per_frame", memory=0)
    assert plain.memory == 0 and not any(k.startswith("gru.") for k in plain.state_dict())
    for k, v in plain.state_dict().items():  # the same keys and the same initial draws
        assert torch.equal(v, zero.state_dict()[k]), k
    assert memory_net().state_dict()["gru.weight_hh"].shape == (3 * M, M)
    assert memory_net().mean_head.in_features == M
    with pytest.raises(ValueError, match="memory > 0"):
        plain.act(torch.zeros(1, 10, 40, 48), torch.zeros(1, 2), torch.zeros(1, 2),
                  memory=torch.zeros(1, M))


def test_zeros_is_the_default_state():
    net = memory_net()
    d, v, g = torch.rand(3, 10, 40, 48) * 4, torch.rand(3, 2), torch.rand(3, 2)
    with torch.no_grad():
        a = net.forward_memory(d, v, g)
        b = net.forward_memory(d, v, g, memory=torch.zeros(3, M))
    for x, y in zip(a, b, strict=True):
        assert torch.equal(x, y)
    assert a[3].shape == (3, M) and a[3].abs().max() < 1


def _frames(rng, n):
    return (0.4 + 4.0 * rng.random((n, SPEC.height, SPEC.width))).astype(np.float32)


@pytest.mark.parametrize("backend", BACKENDS)
def test_acting_equals_the_net_step_by_step_with_a_restart(backend):
    """Robots act through a view and its FrameFeatureCache; the reference is the net's
    whole-history forward fed the state by hand (zeros at each robot's restart)."""
    net = memory_net()
    view = make_acting(net, backend)
    cache = FrameFeatureCache(view, n_slots=5)
    slots = np.array([0, 2, 4])
    rng = np.random.default_rng(0)
    hist = np.zeros((3, 10, SPEC.height, SPEC.width), np.float32)
    ref_mem = np.zeros((3, M), np.float32)
    for t in range(6):
        restart = np.array([t == 0, t in (0, 3), t == 0])  # slot 2's episode restarts at 3
        frames = _frames(rng, 3)
        hist[:, :-1] = hist[:, 1:]
        hist[:, -1] = frames
        hist[restart] = frames[restart, None]
        ref_mem[restart] = 0.0
        vel = rng.random((3, 2)).astype(np.float32)
        goal = (rng.random((3, 2)) * [5.0, 6.0] - [0.0, 3.0]).astype(np.float32)
        a, lp, v = act_on_new_frames(view, cache, slots, frames, restart, vel, goal,
                                     generator=torch.Generator().manual_seed(t))
        ra, rlp, rv, rm = net.act_memory(hist, vel, goal, memory=ref_mem,
                                         generator=torch.Generator().manual_seed(t))
        for got, want in ((a, ra), (lp, rlp), (v, rv)):
            np.testing.assert_allclose(got.numpy(), want.numpy(), rtol=0, atol=1e-5)
        np.testing.assert_allclose(cache.stored_memory(slots), rm.numpy(), rtol=0, atol=1e-5)
        ref_mem = rm.numpy()
        assert np.abs(ref_mem).max() > 1e-3
    assert not cache.stored_memory([1, 3]).any()  # slots never acted keep zeros


@pytest.mark.parametrize("backend", BACKENDS)
def test_views_take_and_give_the_state_as_the_net(backend):
    net = memory_net()
    view = make_acting(net, backend)
    d, v, g = torch.rand(4, 10, 40, 48) * 4, torch.rand(4, 2), torch.rand(4, 2)
    m = torch.rand(4, M) * 2 - 1
    want = net.act_memory(d, v, g, deterministic=True, memory=m)
    got = view.act_memory(d, v, g, deterministic=True, memory=m)
    for x, y in zip(got, want, strict=True):
        np.testing.assert_allclose(x.numpy(), y.numpy(), rtol=0, atol=1e-5)
    np.testing.assert_allclose(view.value(d, v, g, memory=m).numpy(), want[2].numpy(),
                               rtol=0, atol=1e-5)
    with pytest.raises(ValueError, match=r"memory must have shape \(B, 8\)"):
        view.act(d, v, g, memory=torch.zeros(4, M + 1))


# --------------------------------------------------------------------------- the worker
@pytest.fixture(scope="module")
def worker_batches():
    """Three fragments of 5 steps of 2 square envs whose episodes last 4 steps: episode
    starts inside fragments and episodes running on across fragment ends."""
    w = RolloutWorker(0, envsim.EnvConfig(max_steps=4), "square", n_envs=2, fragment_steps=5,
                      seed=3, policy_config=POLICY, inference="onnxruntime")
    try:
        net = memory_net(w.depth_spec)
        weights = {k: v.numpy() for k, v in net.state_dict().items()}
        w.set_weights(weights, 0)
        return net, [w.collect() for _ in range(3)]
    finally:
        w.close()


def _step(net, hist_mm, batch, rows, memory):
    with torch.no_grad():
        return net.forward_memory(*(torch.from_numpy(x) for x in (
            envsim.depth_mm_to_m(hist_mm), batch.velocity[rows], batch.goal[rows])),
            memory=torch.from_numpy(memory))


def test_worker_rows_carry_the_state_they_acted_from(worker_batches):
    net, batches = worker_batches
    carried = {}  # slot -> the state after its last row of the previous fragment
    for b in batches:
        assert b.memory == M and b.memory_in.dtype == np.float32
        assert b.episode_start.any() and not b.episode_start.all()
        hist, boot_hist = rebuild_history(b)
        _, _, value, after = _step(net, hist, b, slice(None), b.memory_in)
        after = after.numpy()
        # the acting values: from the stored state (ONNX Runtime vs torch: float rounding)
        np.testing.assert_allclose(value.numpy(), b.value, rtol=0, atol=1e-5)
        assert not b.memory_in[b.episode_start].any()
        ended = b.terminated | b.truncated
        for r in range(b.n_rows):
            s = int(b.slot[r])
            if b.episode_start[r]:
                continue
            if r > 0 and b.slot[r - 1] == s:
                assert not ended[r - 1]
                want = after[r - 1]
            else:
                want = carried[s]
            np.testing.assert_allclose(b.memory_in[r], want, rtol=0, atol=1e-5)
        last = np.flatnonzero(np.r_[b.slot[1:] != b.slot[:-1], True])
        carried = {int(b.slot[r]): after[r] for r in last}
        # bootstraps read the state after their row's step
        rows = b.boot_row.astype(np.int64)
        bv = net.value(envsim.depth_mm_to_m(boot_hist), b.boot_velocity, b.boot_goal,
                       memory=after[rows])
        np.testing.assert_allclose(bv.numpy(), b.boot_value, rtol=0, atol=1e-5)


def test_memory_batches_round_trip_and_zero_memory_stays_the_old_wire(worker_batches):
    _, batches = worker_batches
    b = batches[1]
    raw = b.to_bytes()
    back = TrajectoryBatch.from_bytes(raw)
    assert back == b and back.memory == M
    np.testing.assert_array_equal(back.memory_in, b.memory_in)
    obj = msgpack.unpackb(raw, raw=False)
    assert obj["header"]["memory"] == M and obj["arrays"]["memory_in"][1] == [b.n_rows, M]
    # without a core: no header key, no array, the version of the format from before
    plain = TrajectoryBatch(**{k: getattr(b, k) for k in batch_mod.batch_field_names()
                               if k != "memory_in"})
    assert plain.memory == 0 and plain.memory_in.shape == (b.n_rows, 0)
    p = msgpack.unpackb(plain.to_bytes(), raw=False)
    assert set(p["header"]) == set(batch_mod.HEADER_KEYS) and set(p["arrays"]) == set(
        batch_mod.ARRAYS) and p["header"]["version"] == 1
    assert len(raw) - len(plain.to_bytes()) < b.n_rows * M * 4 + 64


def _repack(raw: bytes, edit) -> bytes:
    obj = msgpack.unpackb(raw, raw=False)
    edit(obj)
    return msgpack.packb(obj, use_bin_type=True)


def _with_memory(obj, fn):
    dtype, shape, data = obj["arrays"]["memory_in"]
    arr = np.frombuffer(data, dtype=dtype).reshape(shape).copy()
    fn(arr)
    obj["arrays"]["memory_in"][2] = arr.tobytes()


@pytest.mark.parametrize("edit, words", [
    (lambda o: o["arrays"]["memory_in"].__setitem__(0, "<f8"), ["memory_in", "dtype"]),
    (lambda o: o["arrays"]["memory_in"][1].__setitem__(1, M + 1), ["memory_in", "shape"]),
    (lambda o: o["arrays"]["memory_in"].__setitem__(2, b"\0" * 4), ["memory_in", "bytes"]),
    (lambda o: _with_memory(o, lambda a: a.__setitem__((1, 0), np.nan)), ["memory_in", "NaN"]),
    (lambda o: _with_memory(o, lambda a: a.__setitem__((1, 0), 1.5)),
     ["memory_in", "allowed [-1, 1]"]),
    (lambda o: o["arrays"].pop("memory_in"), ["missing", "memory_in"]),
    (lambda o: o["header"].pop("memory"), ["memory_in", "header key 'memory'"]),
    (lambda o: o["header"].__setitem__("memory", 0), ["memory", "[1, 1024]"]),
    (lambda o: o["header"].__setitem__("memory", 2000), ["memory", "[1, 1024]"]),
    (lambda o: o["header"].__setitem__("memory", "8"), ["memory", "integer"]),
])
def test_malformed_memory_is_refused(worker_batches, edit, words):
    raw = worker_batches[1][1].to_bytes()
    with pytest.raises(BatchFormatError) as info:
        TrajectoryBatch.from_bytes(_repack(raw, edit))
    for w in words:
        assert w in str(info.value), (w, str(info.value))


def test_memory_must_be_zero_at_episode_starts(worker_batches):
    b = worker_batches[1][1]
    r = int(np.flatnonzero(b.episode_start)[0])

    def edit(o):
        _with_memory(o, lambda a: a.__setitem__((r, 0), 0.5))
    with pytest.raises(BatchFormatError, match="memory_in.*zero on episode_start"):
        TrajectoryBatch.from_bytes(_repack(b.to_bytes(), edit))
    bad = TrajectoryBatch(**{**{k: getattr(b, k) for k in batch_mod.batch_field_names()},
                             "memory_in": b.memory_in[:, :, None]})
    with pytest.raises(BatchFormatError, match=r"'memory_in' has shape .*\(N, M\)"):
        bad.to_bytes()


# --------------------------------------------------------------------------- the learner
def _learner(net, segment_steps: int = 4) -> Learner:
    cfg = C.PPOConfig(encoder="per_frame", frame_features=16, memory=M,
                      segment_steps=segment_steps, update_agent_steps=16, minibatches=3)
    spec = type("Spec", (), dict(width=net.width, height=net.height, history=net.history,
                                 max_range_m=net.max_range_m))
    learner = Learner(spec, cfg)
    learner.net.load_state_dict(net.state_dict())
    return learner


@pytest.mark.parametrize("segment_steps", [3, 4, 64])
def test_bptt_replay_reproduces_the_acting_logp_and_value(worker_batches, segment_steps):
    """With the acting weights, every minibatch of segments (any order, slots and episodes
    starting inside them) gives back the acting policy's logp and value: the replay starts
    and restarts the core where acting did."""
    net, batches = worker_batches
    learner = _learner(net, segment_steps)
    s = flatten(batches, 0.99, 0.95)
    assert s.chain_start.sum() > len(batches) * 4  # slots and episode starts inside batches
    d = learner.device_data(s)
    mbs = [torch.arange(s.n), *minibatch_rows(s.n, 3, torch.Generator().manual_seed(0),
                                              segment_steps)]
    with torch.no_grad():
        for mb in mbs:
            logp, _, value, _ = learner.evaluate_rows(d, mb)
            np.testing.assert_allclose(logp.numpy(), s.logp[mb.numpy()], rtol=0, atol=1e-5)
            np.testing.assert_allclose(value.numpy(), s.value[mb.numpy()], rtol=0, atol=1e-5)


def test_replay_carries_gradient_through_the_segment(worker_batches):
    net, batches = worker_batches
    learner = _learner(net, segment_steps=64)
    s = flatten(batches[:1], 0.99, 0.95)
    d = learner.device_data(s)
    rows = torch.arange(s.n)
    later = int(np.flatnonzero(~s.chain_start)[-1])  # a row whose state came from row - 1
    h = learner.net.features(None, d["velocity"], d["goal"], frame_features=torch.zeros(
        s.n, 10, 16)).detach().requires_grad_(True)
    learner.replay_memory(h, d, rows)[later].sum().backward()
    assert h.grad[later - 1].abs().sum() > 0  # through the recurrence
    assert h.grad[later + 1:].abs().sum() == 0


def test_one_update_trains_the_core(worker_batches):
    net, batches = worker_batches
    learner = _learner(net)
    before = {k: v.clone() for k, v in learner.net.gru.state_dict().items()}
    out = learner.train(batches)
    assert "skipped" not in out and learner.version == 1
    for k, v in learner.net.gru.state_dict().items():
        assert not torch.equal(v, before[k]), k
    assert np.isfinite(out["losses/total"])


def test_learner_refuses_samples_without_the_state(worker_batches):
    net, batches = worker_batches
    learner = _learner(net)
    plain = [TrajectoryBatch(**{k: getattr(b, k) for k in batch_mod.batch_field_names()
                                if k != "memory_in"}) for b in batches]
    with pytest.raises(ValueError, match=r"memory_in of shape \(\d+, 0\).*\(N, 8\)"):
        learner.train(plain)
    with pytest.raises(ValueError, match="one recurrent state size"):
        flatten([batches[0], plain[1]], 0.99, 0.95)


# --------------------------------------------------------------------------- config
@pytest.mark.parametrize("overrides, words", [
    ({"memory": 8, "encoder": "stacked"}, ["ppo.memory = 8", "ppo.encoder = 'per_frame'"]),
    ({"memory": 8, "segment_steps": 0}, ["ppo.memory = 8", "ppo.segment_steps > 0"]),
    ({"memory": 1025}, ["ppo.memory", "[0, 1024]"]),
    ({"memory": -1}, ["ppo.memory", "[0, 1024]"]),
    ({"memory": 8.0}, ["ppo.memory", "int"]),
    ({"memory": True}, ["ppo.memory", "int"]),
])
def test_config_errors_name_the_keys(overrides, words):
    with pytest.raises(C.ConfigError) as info:
        C.apply(C.preset("default"), {"ppo": overrides})
    for w in words:
        assert w in str(info.value), (w, str(info.value))


def test_the_waypoint_preset_is_the_default_fed_waypoints():
    way, default = C.preset("waypoint"), C.preset("default")
    assert way.env.goal_input == "waypoint" and default.env.goal_input == "goal"
    assert C.to_dict(way)["env"] == {**C.to_dict(default)["env"], "goal_input": "waypoint"}
    assert {s: C.to_dict(way)[s] for s in ("ppo", "rollout", "run")} == {
        s: C.to_dict(default)[s] for s in ("ppo", "rollout", "run")}
    assert C.loads(C.dumps(way)) == way
    env_cfg, _ = C.build_env(way.env)
    assert env_cfg.goal_input == "waypoint"


def test_the_memory_preset_is_the_default_with_a_core():
    mem, default = C.preset("memory"), C.preset("default")
    assert mem.ppo.memory == 128 and default.ppo.memory == 0
    assert C.to_dict(mem)["ppo"] == {**C.to_dict(default)["ppo"], "memory": 128}
    assert {s: C.to_dict(mem)[s] for s in ("rollout", "env", "run")} == {
        s: C.to_dict(default)[s] for s in ("rollout", "env", "run")}
    assert C.loads(C.dumps(mem)) == mem
    assert C.policy_options(mem.ppo)["memory"] == 128
    # a config saved before the key trained without a core
    text = C.dumps(default).replace("memory = 0\n", "")
    assert "memory" not in text.split("[rollout]")[0] and C.loads(text).ppo.memory == 0


# --------------------------------------------------------------------------- export / runtime
@pytest.fixture(scope="module")
def memory_onnx(tmp_path_factory):
    cfg = C.apply(C.preset("default"), {
        "env": {"camera": {"width": 48, "height": 40, "hfov_deg": 60.0, "views": 1,
                           **NO_NOISE}},
        "ppo": {"memory": M, "frame_features": 16}})
    tmp = tmp_path_factory.mktemp("memory_onnx")
    net = random_checkpoint(cfg, tmp / "m.pt")
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.05 * torch.randn_like(p))
    state = ckpt.load_checkpoint(tmp / "m.pt")
    ckpt.atomic_save({**state, "learner": {"net": net.state_dict()}}, tmp / "m.pt")
    return net.eval(), export_onnx(tmp / "m.pt", tmp / "m.onnx"), tmp / "m.pt"


def test_export_carries_the_state_and_its_contract(memory_onnx):
    net, r, _ = memory_onnx
    c = r["contract"]
    assert r["max_abs_diff"] < 1e-4
    assert c["memory"]["size"] == M and c["policy"]["memory"] == M
    assert c["inputs"]["memory_in"] == ["batch", M] and "memory_out" in c["outputs"]
    model = runtime.Model(r["path"])
    assert model.contract.memory == M
    d = torch.rand(3, 10, 40, 48) * 4
    v, g, m = torch.rand(3, 2), torch.rand(3, 2) * 3, torch.rand(3, M) * 2 - 1
    out = model.run(d.numpy(), v.numpy(), g.numpy(), m.numpy())
    with torch.no_grad():
        mean, _, _, mem = net.forward_memory(d, v, g, memory=m)
    np.testing.assert_allclose(out["action"], mean.numpy(), rtol=0, atol=1e-5)
    np.testing.assert_allclose(out["memory_out"], mem.numpy(), rtol=0, atol=1e-5)
    with pytest.raises(ValueError, match=r"memory_in must have shape \(batch, 8\)"):
        model.run(d.numpy(), v.numpy(), g.numpy(), np.zeros((3, M + 1), np.float32))


def test_runtime_policy_steps_and_resets_the_state(memory_onnx):
    net, r, _ = memory_onnx
    pol = runtime.Policy(runtime.Model(r["path"]), stop_at_goal=False)
    rng = np.random.default_rng(4)
    hist = np.zeros((1, 10, 40, 48), np.float32)
    mem = torch.zeros(1, M)

    def step(t: float, first: bool):
        nonlocal mem
        frame = (rng.integers(500, 4000, (40, 48))).astype(np.uint16)
        f = envsim.depth_mm_to_m(frame)
        hist[0, :-1] = hist[0, 1:]
        hist[0, -1] = f
        if first:
            hist[0] = f
            mem = torch.zeros(1, M)
        cmd = pol.act(frame, velocity=(0.3, 0.1), goal=(3.0, 0.4), stamp_s=t, now_s=t)
        with torch.no_grad():
            mean, _, _, mem = net.forward_memory(torch.from_numpy(hist), torch.tensor(
                [[0.3, 0.1]]), torch.tensor([[3.0, 0.4]]), memory=mem)
        np.testing.assert_allclose(cmd, np.clip(mean[0].numpy(), [0, -np.pi / 2],
                                                [1, np.pi / 2]), rtol=0, atol=1e-5)
        np.testing.assert_allclose(pol.memory, mem[0].numpy(), rtol=0, atol=1e-5)

    for k in range(4):
        step(0.1 * k, k == 0)
    assert np.abs(pol.memory).max() > 1e-3
    held = pol.memory
    pol.act(None, goal=(3.0, 0.4), now_s=0.35)  # no new frame: held, the state unchanged
    assert pol.status == "held" and np.array_equal(pol.memory, held)
    pol.reset()
    assert not pol.memory.any()
    for k in range(3):
        step(1.0 + 0.1 * k, k == 0)
    # a frame pushed ahead of the clock: the history is dropped, and the state with it
    pol.push(np.full((40, 48), 2000, np.uint16), stamp_s=5.0)
    pol.act(None, goal=(3.0, 0.4), now_s=1.3)
    assert pol.status == "future_stamp" and not pol.memory.any()


def test_a_repeated_or_older_frame_acts_again_without_stepping_the_state(memory_onnx):
    """The core steps once per new frame, as in training: an old or repeated frame gives the
    command of its frame again and leaves the state where it was."""
    pol = runtime.Policy(runtime.Model(memory_onnx[1]["path"]), stop_at_goal=False)
    frame = np.full((40, 48), 1500, np.uint16)
    first = pol.act(frame, (0.3, 0.0), (3.0, 0.4), stamp_s=0.0, now_s=0.0)
    state = pol.memory
    assert np.abs(state).max() > 1e-4
    for stamp in (0.0, -0.5):  # the same stamp again, then an older one
        again = pol.act(frame, (0.3, 0.0), (3.0, 0.4), stamp_s=stamp, now_s=0.1)
        assert pol.frames == 1 and pol.status == "ok"
        assert np.array_equal(pol.memory, state)
        np.testing.assert_allclose(again, first, rtol=0, atol=1e-6)
    pol.act(frame, (0.3, 0.0), (3.0, 0.4), stamp_s=0.2, now_s=0.2)  # a new frame steps it
    assert pol.frames == 2 and not np.array_equal(pol.memory, state)


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_saturated_state_stays_on_the_wire(backend):
    """A GRU driven to saturation (n gate tanh(8.26), z ~ 0): onnxruntime's float32 Tanh
    gives 1 + 1 ulp there; the state kept, and sent as memory_in, stays within [-1, 1], so
    the worker's own batch passes the wire's bound."""
    w = RolloutWorker(0, envsim.EnvConfig(max_steps=50), "square", n_envs=1, fragment_steps=3,
                      seed=3, policy_config=POLICY, inference=backend)
    sd = {k: v.detach().clone() for k, v in w.policy.state_dict().items()}
    sd["gru.weight_ih"].zero_()
    sd["gru.weight_hh"].zero_()
    sd["gru.bias_ih"][M:2 * M] = -30.0  # z = sigmoid(-30): the state is the n gate
    sd["gru.bias_ih"][2 * M:] = 8.25765  # where onnxruntime's Tanh rounds above 1
    w.set_weights({k: v.numpy() for k, v in sd.items()}, 0)
    try:
        b = w.collect()
        TrajectoryBatch.from_bytes(b.to_bytes())
    finally:
        w.close()
    assert 0.999 < b.memory_in.max() <= 1.0


def test_stream_controller_starts_the_state_afresh_at_a_new_goal(memory_onnx):
    _, r, _ = memory_onnx
    ctl = runtime.StreamController(runtime.Policy(runtime.Model(r["path"]), stop_at_goal=False))
    ctl.on_goal(3.0, 1.0)
    for k in range(3):
        t = 0.1 * k
        ctl.on_odometry(0.0, 0.0, 0.0, 0.2, 0.0, t)
        ctl.on_depth(np.full((40, 48), 1500 + 300 * k, np.uint16), t)
        assert ctl.tick(t).status == "ok"
    assert ctl.policy.memory.any()
    ctl.on_goal(3.0, 1.0)  # the same goal again (republished): the state goes on
    assert ctl.policy.memory.any()
    ctl.on_goal(3.0 + 1e-4, 1.0 - 1e-4)  # ... also with a planner's rounding in it
    assert ctl.policy.memory.any()
    ctl.on_path([(0.0, 0.0), (3.0, 1.0 + 1e-4)])  # a path to the same goal
    assert ctl.policy.memory.any()
    ctl.on_goal(-2.0, 1.0)
    assert not ctl.policy.memory.any()
    ctl.on_depth(np.full((40, 48), 2500, np.uint16), 0.3)
    ctl.on_odometry(0.0, 0.0, 0.0, 0.2, 0.0, 0.3)
    assert ctl.tick(0.3).status == "ok" and ctl.policy.memory.any()
    ctl.reset()
    assert not ctl.policy.memory.any()


def test_evaluation_drives_the_sim_alike_from_the_checkpoint_and_the_onnx(memory_onnx):
    """The checkpoint acts through the frame cache (its state in it), the ONNX file through
    one runtime.Policy per robot (its own state): the same episodes."""
    from evaluation.evaluate import evaluate

    _, r, pt = memory_onnx
    onnx_r = evaluate(str(r["path"]), "square", 2, seed=4, max_steps=25)
    pt_r = evaluate(pt, "square", 2, seed=4, max_steps=25)
    assert onnx_r["policy"].endswith("(runtime)")
    assert [e["steps"] for e in onnx_r["per_episode"]] == [e["steps"] for e in
                                                           pt_r["per_episode"]]
    assert onnx_r["mean_speed"] == pytest.approx(pt_r["mean_speed"], abs=1e-4)
