"""Poisoned input cannot reach the weights: physical bounds in the decoder, skipped
non-finite updates, and checkpoints with non-finite weights refused."""

from __future__ import annotations

import math

import pytest
import torch

import envsim
from actors import BatchFormatError, RolloutWorker, TrajectoryBatch
from actors.batch import ARRAYS, DEPTH_ARRAYS, FLOAT_BOUNDS, MEMORY_ARRAYS, depth_mm_range
from learner import checkpoint as ckpt
from learner import config as C
from learner.learner import Learner


@pytest.fixture(scope="module")
def good_batch() -> TrajectoryBatch:
    w = RolloutWorker(0, envsim.EnvConfig(max_steps=6), "square", n_envs=1,
                      fragment_steps=8, seed=1)
    learner = Learner(w.depth_spec, C.PPOConfig(minibatches=2, epochs=2), seed=0)
    w.set_weights(*learner.weights())
    b = TrajectoryBatch.from_bytes(w.collect().to_bytes())
    w.close()
    return b


def poisoned(b: TrajectoryBatch, name: str, value: float) -> bytes:
    arr = getattr(b, name).copy()
    arr.reshape(-1)[0] = value
    clone = TrajectoryBatch.from_bytes(b.to_bytes())
    setattr(clone, name, arr)
    # to_bytes() validates too; build the bytes the way a hostile actor would
    from actors import batch as B
    orig = B._check_semantics
    B._check_semantics = lambda _b: None
    try:
        return clone.to_bytes()
    finally:
        B._check_semantics = orig


@pytest.mark.parametrize("name,value", [
    ("logp", -200.0), ("reward", 3.4e38), ("value", 3.4e38), ("velocity", 3.4e38),
    ("goal", 3.4e38), ("action", 1e30), ("boot_value", -1e6), ("ep_return", 1e30),
])
def test_finite_but_absurd_values_are_rejected(good_batch, name, value):
    if getattr(good_batch, name).size == 0:
        pytest.skip(f"this batch has no {name} rows")
    raw = poisoned(good_batch, name, value)
    with pytest.raises(BatchFormatError, match=name):
        TrajectoryBatch.from_bytes(raw)


def test_every_float_array_has_a_bound_and_real_batches_fit(good_batch):
    floats = {name for name, (dtype, _) in {**ARRAYS, **MEMORY_ARRAYS}.items()
              if dtype == "<f4"}
    assert set(FLOAT_BOUNDS) == floats  # a float array without a bound would go unchecked
    for name, (lo, hi) in FLOAT_BOUNDS.items():
        arr = getattr(good_batch, name)
        if arr.size:
            assert lo <= arr.min() and arr.max() <= hi


@pytest.mark.parametrize("name", DEPTH_ARRAYS)
def test_depth_outside_the_sensor_range_is_rejected(good_batch, name):
    """Depth travels as uint16 mm: 65535 is well-formed, but no 0.5-4.5 m sensor writes it
    (the env clips to the range and reads no return as the far clip)."""
    if getattr(good_batch, name).size == 0:
        pytest.skip(f"this batch has no {name} frames")
    cam = envsim.CameraConfig()
    rng = depth_mm_range(cam.min_range_m, cam.max_range_m)
    assert TrajectoryBatch.from_bytes(good_batch.to_bytes(), depth_mm_range=rng) == good_batch
    for value in (65535, 4502, 0, 498):
        raw = poisoned(good_batch, name, value)
        TrajectoryBatch.from_bytes(raw)  # well-formed: only the sensor's range refuses it
        with pytest.raises(BatchFormatError, match=rf"{name}.*depth {value} mm.*499\.\.4501"):
            TrajectoryBatch.from_bytes(raw, depth_mm_range=rng)


def test_forced_non_finite_gradient_restores_everything(good_batch, monkeypatch):
    learner = Learner(envsim.CameraConfig().spec, C.PPOConfig(minibatches=2, epochs=2), seed=0)
    learner.train([good_batch])  # optimiser state exists now
    before = {k: v.clone() for k, v in learner.net.state_dict().items()}
    opt_before = learner.optimizer.state_dict()["state"][0]["exp_avg"].clone()
    calls = {"n": 0}
    real = torch.nn.utils.clip_grad_norm_

    def nan_on_second(params, max_norm):
        calls["n"] += 1
        norm = real(params, max_norm)
        return norm * math.nan if calls["n"] == 2 else norm

    monkeypatch.setattr(torch.nn.utils, "clip_grad_norm_", nan_on_second)
    m = learner.train([good_batch])
    assert "non-finite" in m["skipped"] and learner.version == 1
    for k, v in learner.net.state_dict().items():
        assert torch.equal(v, before[k]), k
    assert torch.equal(learner.optimizer.state_dict()["state"][0]["exp_avg"], opt_before)
    monkeypatch.setattr(torch.nn.utils, "clip_grad_norm_", real)
    assert "skipped" not in learner.train([good_batch]) and learner.version == 2


def test_checkpoint_with_nan_weights_is_refused_and_resume_falls_back(tmp_path, good_batch):
    learner = Learner(envsim.CameraConfig().spec, C.PPOConfig(), seed=0)
    cfg = C.default()
    state = {"format": ckpt.FORMAT, "format_version": ckpt.FORMAT_VERSION, "update": 1,
             "learner": learner.state_dict(), "trainer": {"counters": {}},
             "config_toml": C.dumps(cfg)}
    ckpt.save_checkpoint(tmp_path, state)
    learner.net.mean_head.weight.data[0, 0] = float("nan")
    ckpt.save_checkpoint(tmp_path, {**state, "update": 2, "learner": learner.state_dict()})
    with pytest.raises(ckpt.CheckpointError, match="NaN or inf weights"):
        ckpt.load_checkpoint(tmp_path / ckpt.numbered_name(2))
    got, path, skipped = ckpt.load_latest(tmp_path)
    assert got["update"] == 1 and len(skipped) == 2  # latest.pt and ckpt 2 both refused


POISON = [("logp", -200.0), ("reward", 3.4e38), ("value", 3.4e38), ("velocity", 3.4e38),
          ("action", 1e30)]


@pytest.mark.slow
def test_a_poisoned_actor_in_a_live_two_actor_run(tmp_path, ray_trainer_run):
    """A real 2-actor Ray run where every batch of actor 0 carries one of item 1's values
    (rewritten on the wire, as a compromised actor would send them): training completes, the
    weights stay finite, the bad batches are counted and actor 1's batches are trained on."""
    import json

    import numpy as np

    from learner.collect import OK, RayCollector

    class Poisoning(RayCollector):
        poisoned = 0

        def wait(self, timeout_s=None):
            res = super().wait(timeout_s)
            if res is not None and res.actor == 0 and res.kind == OK:
                name, value = POISON[self.poisoned % len(POISON)]
                res.payload = poisoned(TrajectoryBatch.from_bytes(res.payload), name, value)
                self.poisoned += 1
            return res

    cfg = C.resolve("default", None, {
        # sync: every update waits for both actors, so actor 0's batches always arrive
        "rollout": {"actors": 2, "envs_per_actor": 1, "fragment_steps": 8, "sync": True,
                    "max_policy_lag": 0},
        "ppo": {"update_agent_steps": 32, "minibatches": 2, "epochs": 1},
        "env": {"scenario": "square"},
        "run": {"run_dir": str(tmp_path / "run"), "total_steps": 160, "eval_every": 0}})
    summary, run, col = ray_trainer_run(Poisoning, cfg, fragment_steps=8)
    assert summary["agent_steps"] >= 160 and summary["skipped_updates"] == 0
    assert summary["bad_batches"] == col.poisoned >= len(POISON)  # every poisoned one caught
    rows = run.read_metrics()
    assert rows[-1]["bad_batches"] == summary["bad_batches"]
    state = ckpt.load_checkpoint(run.checkpoints / ckpt.LATEST)  # refuses non-finite weights
    assert all(torch.isfinite(v).all() for v in state["learner"]["net"].values()
               if v.is_floating_point())
    assert all(np.isfinite(r["losses/approx_kl"]) for r in rows)
    actors = json.loads(run.actors.read_text())["actors"]
    assert actors[1]["stats"]["agent_steps"] >= 160  # the good actor's work was trained on
