"""Periodic validation during training: eval/* metrics, best.pt by validation score."""

from __future__ import annotations

import json

import pytest
import torch

from evaluation.evaluate import evaluate
from learner import checkpoint as ckpt
from learner import config as C
from learner.validation import BEST, Validator
from tests.test_main_smoke import cli


def tiny_suite(tmp_path) -> str:
    p = tmp_path / "val.toml"
    p.write_text('name = "val"\nvalidation_seed = 5\ntest_seed = 6\nepisodes = 2\n'
                 'max_steps = 30\n'
                 '[[scene]]\nlabel = "swap"\ngenerator = "swap"\n'
                 '[[scene]]\nlabel = "circle3"\ngenerator = "circle"\nn_robots = 3\n'
                 'radius_m = 2.0\n')
    return str(p)


def test_best_checkpoint_is_the_best_score_not_the_latest(tmp_path):
    cfg = C.apply(C.default(), {"run": {"eval_every": 2, "eval_suite": tiny_suite(tmp_path)}})
    v = Validator(cfg, tmp_path, env_vars=None)
    assert v.due(4) and not v.due(3)
    state = {"update": 2, "config_toml": C.dumps(cfg), "learner": {"net": {}}}
    first = v._finish(2, state, {"eval/score": 0.5})
    assert first["eval/best"] == 1.0 and first["eval/best_score"] == 0.5
    assert torch.load(tmp_path / BEST, weights_only=True)["update"] == 2
    worse = v._finish(4, {**state, "update": 4}, {"eval/score": 0.25})
    assert "eval/best" not in worse and worse["eval/best_score"] == 0.5
    assert torch.load(tmp_path / BEST, weights_only=True)["update"] == 2  # kept
    tie = v._finish(6, {**state, "update": 6}, {"eval/score": 0.5})
    assert "eval/best" not in tie  # only a strictly better score replaces it
    better = v._finish(8, {**state, "update": 8}, {"eval/score": 0.75})
    assert better["eval/best"] == 1.0
    saved = torch.load(tmp_path / BEST, weights_only=True)
    assert saved["update"] == 8 and saved["validation"]["eval/score"] == 0.75
    v2 = Validator(cfg, tmp_path, env_vars=None)
    v2.load_state_dict(v.state_dict())
    assert "eval/best" not in v2._finish(9, state, {"eval/score": 0.7})


def test_a_resume_keeps_best_pt_when_its_score_is_newer_than_the_checkpoint(tmp_path):
    """A validation finished (best.pt written) after the last checkpoint, then the run
    crashed: the resumed run's bar is best.pt's score, so a worse one cannot replace it."""
    cfg = C.apply(C.default(), {"run": {"eval_every": 2, "eval_suite": tiny_suite(tmp_path)}})
    state = {"update": 2, "config_toml": C.dumps(cfg), "learner": {"net": {}}}
    v = Validator(cfg, tmp_path, env_vars=None)
    v._finish(2, state, {"eval/score": 0.5})
    at_checkpoint = v.state_dict()  # the checkpoint of update 2: best 0.5
    assert v._finish(4, {**state, "update": 4}, {"eval/score": 0.75})["eval/best"] == 1.0
    # crash before the next checkpoint; --resume loads update 2's validation state
    resumed = Validator(cfg, tmp_path, env_vars=None)
    resumed.load_state_dict(at_checkpoint)
    worse = resumed._finish(6, {**state, "update": 6}, {"eval/score": 0.6})
    assert "eval/best" not in worse and worse["eval/best_score"] == 0.75
    saved = torch.load(tmp_path / BEST, weights_only=True)
    assert saved["update"] == 4 and saved["validation"]["eval/score"] == 0.75
    better = resumed._finish(8, {**state, "update": 8}, {"eval/score": 0.8})
    assert better["eval/best"] == 1.0
    assert torch.load(tmp_path / BEST, weights_only=True)["update"] == 8


@pytest.mark.slow
def test_training_logs_validation_and_keeps_best_pt(tmp_path):
    run_dir = tmp_path / "run"
    suite = tiny_suite(tmp_path)
    out = cli("--actors", "2", "--envs-per-actor", "1", "--fragment-steps", "8",
              "--update-agent-steps", "32", "--total-steps", "200", "--run-dir", str(run_dir),
              "--set", "env.scenario=\"swap\"", "--set", "run.eval_every=2",
              "--set", f"run.eval_suite=\"{suite}\"", timeout=400)
    assert out.returncode == 0, out.stderr[-3000:]
    rows = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]
    evals = [r for r in rows if "eval/score" in r]
    assert evals, "no validation result was logged"
    last = rows[-1]["update"]
    for r in evals:
        # every eval_every updates, and the run's last update (always validated), whichever
        # update the agent-step budget ends on
        assert r["eval/update"] % 2 == 0 or r["eval/update"] == last
        assert r["eval/update"] <= r["update"]
        assert 0.0 <= r["eval/success_rate"] <= 1.0
        assert {"eval/swap/success_rate", "eval/circle3/success_rate"} <= set(r)
    best_state, _ = ckpt.load_path(run_dir / "checkpoints" / BEST)
    scores = [r["eval/score"] for r in evals]
    assert best_state["validation"]["eval/score"] == max(scores)
    # best.pt is an ordinary checkpoint: evaluate reads it, and its weights are the ones
    # scored at its update (the validation seeds replay the same episodes)
    rep = evaluate(str(run_dir / "checkpoints" / BEST), "swap", 2, max_steps=30, seed=5)
    assert rep["episodes"] == 2
    assert best_state["update"] == best_state["validation"]["eval/update"]
    assert not any(p.name == BEST for p in ckpt.numbered(run_dir / "checkpoints"))


def test_bad_eval_suite_is_rejected_before_ray_starts(tmp_path):
    out = cli("--set", "run.eval_every=5", "--set", "run.eval_suite=\"nope\"",
              "--run-dir", str(tmp_path / "r"), timeout=60)
    assert out.returncode == 2 and "run.eval_suite" in out.stderr
    assert not (tmp_path / "r").exists()
