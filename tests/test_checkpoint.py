"""Checkpoints: exact resume, fallback past damaged files, atomic writes, safe loading."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
import torch

import envsim
from actors import RolloutWorker, TrajectoryBatch
from learner import checkpoint as ckpt
from learner import config as C
from learner.collect import SerialCollector
from learner.display import Display
from learner.learner import Learner
from learner.main import main
from learner.rundir import RunDir
from learner.trainer import Trainer

torch.set_num_threads(1)
PPO = replace(C.default().ppo, update_agent_steps=16, minibatches=2, epochs=2)


@pytest.fixture(scope="module")
def batches():
    w = RolloutWorker(0, envsim.EnvConfig(max_steps=5), "square", n_envs=1, fragment_steps=4,
                      seed=1)
    try:
        return [TrajectoryBatch.from_bytes(w.collect_bytes()) for _ in range(3)]
    finally:
        w.close()


def make_trainer(tmp_path, name="run"):
    cfg = C.apply(C.default(), {"run": {"run_dir": str(tmp_path / name)},
                                "rollout": {"actors": 0}})
    run = RunDir(tmp_path / name)
    run.create(cfg)
    learner = Learner(envsim.CameraConfig().spec, PPO, seed=0)
    col = SerialCollector(lambda i: RolloutWorker(0, None, "square", n_envs=1,
                                                  fragment_steps=2, seed=0))
    return Trainer(cfg, run, learner, col, 10.0, Display(1, enabled=False))


def test_resume_restores_counters_and_optimizer_exactly(tmp_path, batches):
    a = make_trainer(tmp_path, "a")
    for b in batches[:2]:
        a.counters["episodes"] += a.episodes.add(b, a.counters["update"] + 1)
        a._update([b])
    a.counters["bad_batches"] = 3
    a.checkpoint()
    state, path, skipped = ckpt.load_latest(a.run.checkpoints)
    assert path.name == ckpt.LATEST and skipped == []

    b = make_trainer(tmp_path, "b")
    b.load_state_dict(state)
    assert b.counters == a.counters and b.learner.version == a.learner.version == 2
    assert b.learner.agent_steps == a.learner.agent_steps
    assert len(b.episodes) == len(a.episodes)
    oa, ob = a.learner.optimizer.state_dict(), b.learner.optimizer.state_dict()
    assert oa["param_groups"] == ob["param_groups"]
    for k, sa in oa["state"].items():
        for name, t in sa.items():
            assert torch.equal(t, ob["state"][k][name]), (k, name)
    # The next update is bit-identical: weights, Adam moments and minibatch order restored.
    a.learner.train([batches[2]])
    b.learner.train([batches[2]])
    for k, v in a.learner.weights()[0].items():
        np.testing.assert_array_equal(v, b.learner.weights()[0][k])
    a.collector.shutdown()
    b.collector.shutdown()


def _state(update: int) -> dict:
    return {"format": ckpt.FORMAT, "format_version": ckpt.FORMAT_VERSION, "update": update,
            "learner": {"w": torch.full((64,), float(update))}, "trainer": {},
            "config_toml": ""}


def test_corrupt_or_truncated_latest_falls_back(tmp_path):
    d = tmp_path / "checkpoints"
    for u in (1, 2, 3):
        ckpt.save_checkpoint(d, _state(u))
    assert ckpt.load_latest(d)[0]["update"] == 3
    latest = d / ckpt.LATEST
    latest.write_bytes(latest.read_bytes()[:100])  # truncated mid-file
    state, path, skipped = ckpt.load_latest(d)
    assert path.name == "ckpt_000003.pt" and state["update"] == 3
    assert len(skipped) == 1 and "truncated or corrupt" in skipped[0]
    (d / "ckpt_000003.pt").write_bytes(b"\x00" * 500)  # garbage
    state, path, skipped = ckpt.load_latest(d)
    assert state["update"] == 2 and len(skipped) == 2
    for p in d.iterdir():
        p.write_bytes(b"junk")
    with pytest.raises(ckpt.CheckpointError, match="no loadable checkpoint"):
        ckpt.load_latest(d)


def test_a_newer_numbered_checkpoint_beats_a_stale_latest(tmp_path):
    # A kill between writing ckpt_N.pt and latest.pt leaves latest at N-1.
    d = tmp_path / "ckpt"
    d.mkdir()
    for u in (1, 2):
        ckpt.save_checkpoint(d, _state(u))
    ckpt.atomic_save(_state(3), d / ckpt.numbered_name(3))
    state, path, skipped = ckpt.load_latest(d)
    assert state["update"] == 3 and path.name == ckpt.numbered_name(3) and not skipped


def test_load_names_the_file_and_rejects_foreign_content(tmp_path):
    p = tmp_path / "x.pt"
    torch.save({"format": "something else"}, p)
    with pytest.raises(ckpt.CheckpointError, match="not a depthswarm.checkpoint"):
        ckpt.load_checkpoint(p)
    torch.save({"obj": np.random.default_rng(0)}, p)  # not allowed by weights_only=True
    with pytest.raises(ckpt.CheckpointError, match=str(p)):
        ckpt.load_checkpoint(p)
    with pytest.raises(ckpt.CheckpointError, match="does not exist"):
        ckpt.load_checkpoint(tmp_path / "missing.pt")


def test_atomic_write_leaves_no_partial_file(tmp_path):
    d = tmp_path / "checkpoints"
    ckpt.save_checkpoint(d, _state(1))
    before = (d / ckpt.LATEST).read_bytes()
    bad = _state(2)
    bad["trainer"] = {"tensor": torch.zeros(10_000), "unpicklable": lambda: None}
    with pytest.raises(Exception):  # noqa: B017  pickling fails after tensors were written
        ckpt.save_checkpoint(d, bad)
    assert (d / ckpt.LATEST).read_bytes() == before  # the old file, whole
    assert sorted(p.name for p in d.iterdir()) == ["ckpt_000001.pt", "latest.pt"]  # no temps
    assert ckpt.load_latest(d)[0]["update"] == 1


def test_keep_prunes_old_numbered_checkpoints(tmp_path):
    d = tmp_path / "checkpoints"
    for u in range(1, 6):
        ckpt.save_checkpoint(d, _state(u), keep=2)
    assert [p.name for p in ckpt.numbered(d)] == ["ckpt_000004.pt", "ckpt_000005.pt"]


@pytest.mark.slow
def test_cli_resume_continues_counters_in_process(tmp_path, capsys):
    """Serial mode (--actors 0) through the real CLI: a run, a damaged latest.pt, a resume."""
    run_dir = tmp_path / "run"
    args = ["--actors", "0", "--envs-per-actor", "1", "--fragment-steps", "4",
            "--update-agent-steps", "16", "--run-dir", str(run_dir), "--quiet",
            "--checkpoint-every", "1", "--no-release", "--set", "ppo.minibatches=2",
            "--set", "ppo.epochs=1"]
    assert main([*args, "--total-steps", "32"]) == 0
    rows = RunDir(run_dir).read_metrics()
    assert [r["update"] for r in rows] == [1, 2]
    # a second plain run into the same directory is refused before anything starts
    assert main([*args, "--total-steps", "32"]) == 2
    assert "--resume" in capsys.readouterr().err
    # damage latest.pt: resume falls back to ckpt_000002.pt (the same update)
    latest = run_dir / "checkpoints" / ckpt.LATEST
    latest.write_bytes(latest.read_bytes()[:64])
    assert main([*args, "--resume", "--total-steps", "64"]) == 0
    err = capsys.readouterr().err
    assert "skipped a damaged checkpoint" in err and "update 2" in err
    rows = RunDir(run_dir).read_metrics()
    assert [r["update"] for r in rows] == [1, 2, 3, 4]
    assert rows[-1]["agent_steps"] == 64 and rows[-1]["wall_s"] > rows[1]["wall_s"]
    state = ckpt.load_checkpoint(latest)
    assert state["update"] == 4 and state["learner"]["version"] == 4
    assert C.load(run_dir / "config.toml").run.total_steps == 64
    assert json.loads((run_dir / "actors.json").read_text())["mode"] == "serial"
    assert math.isfinite(rows[-1]["losses/approx_kl"])


def test_tensorboard_gets_every_number_of_a_row_in_one_summary(tmp_path):
    """Each metrics row goes to TensorBoard as one Summary (one protobuf message an update,
    not one a number: protobuf's upb backend trims glibc's heap every 10,000 frees), with the
    tags and values SummaryWriter.add_scalar would give."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from learner import config as C
    from learner.rundir import REQUIRED_METRICS, RunDir, tb_summary

    run = RunDir(tmp_path / "run")
    run.create(C.default())
    run.open_tensorboard()
    rows = [{**{k: 0.0 for k in REQUIRED_METRICS}, "update": u, "success_rate": 0.25 * u,
             "losses/policy_loss": -u, "eval_note": "text", "stopped": True} for u in (1, 2)]
    for row in rows:
        run.log(row)
    run.close()
    assert len(tb_summary(rows[0]).value) == len(REQUIRED_METRICS)  # no update, str or bool
    acc = EventAccumulator(str(run.tb))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"charts/success_rate", "losses/policy_loss", "charts/wall_s"} <= tags
    assert "charts/update" not in tags and "charts/stopped" not in tags
    got = [(e.step, e.value) for e in acc.Scalars("charts/success_rate")]
    assert got == [(1, 0.25), (2, 0.5)]
    assert [(e.step, e.value) for e in acc.Scalars("losses/policy_loss")] == [(1, -1.0), (2, -2.0)]
