"""evaluation.evaluate: baselines and a real checkpoint on real envs, the report, the CLI."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import envsim
from evaluation.cli import main
from evaluation.core import CONTRACT_KEYS, load_policy
from evaluation.evaluate import evaluate
from learner import config as C
from learner.collect import SerialCollector
from learner.display import Display
from learner.learner import Learner
from learner.rundir import RunDir
from learner.trainer import Trainer

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]


def rates_sum_to_one(r: dict) -> None:
    assert math.isclose(r["success_rate"] + r["collision_rate"] + r["timeout_rate"], 1.0)
    for row in r["per_robot"]:
        assert math.isclose(row["success_rate"] + row["collision_rate"] + row["timeout_rate"],
                            1.0)
    # Only the robots placed in each episode count (a mix may place fewer than its envs hold).
    assert sum(r["counts"].values()) == r["robot_episodes"] == sum(
        e["n_robots"] for e in r["per_episode"])
    if r["source"] == "scene":
        assert r["robot_episodes"] == r["episodes"] * r["n_robots"]


def test_straight_collides_in_the_unjittered_square():
    # All four drive at the centre at 1 m/s and meet there: every robot collides.
    r = evaluate("straight", "square", 2, jitter=False, seed=0)
    rates_sum_to_one(r)
    assert r["collision_rate"] == 1.0
    assert r["success_rate"] == 0.0 and r["extra_time_s"] is None
    assert r["min_separation_m"] == 0.0  # they touched
    assert r["mean_speed"] > 0.95  # full speed, straight at the goal
    assert r["settings"]["collision_ends"] == "agent"
    assert all(e["outcomes"] == ["collision"] * 4 for e in r["per_episode"])


def test_orca_reaches_goals_without_collisions():
    r = evaluate("orca", "square", 3, seed=0)  # jittered by default
    rates_sum_to_one(r)
    assert r["noise"]["start_xy_m"] > 0
    assert r["collision_rate"] == 0.0
    assert r["success_rate"] >= 0.75
    assert r["min_separation_m"] > 0.05  # ORCA keeps its margin
    # Arrival takes at least the straight-line time (the goal radius is 0.1 m).
    assert r["extra_time_s"] > -0.2
    assert 0.2 < r["mean_speed"] <= 1.0


def test_results_do_not_depend_on_how_many_envs_run_them():
    one = evaluate("straight", "square", 3, seed=4)
    three = evaluate("straight", "square", 3, seed=4, envs=3)
    assert three["settings"]["envs"] == 3
    assert one["per_episode"] == three["per_episode"]
    assert one["counts"] == three["counts"]
    assert math.isclose(one["mean_speed"], three["mean_speed"])


def test_cli_writes_contract_json_and_plots(tmp_path, capsys):
    out = tmp_path / "report.json"
    plots = tmp_path / "plots"
    rc = main(["--policy", "straight", "--scenario", "square", "--episodes", "2",
               "--no-jitter", "--json", str(out), "--plot-dir", str(plots)])
    assert rc == 0
    assert "collision rate" in capsys.readouterr().out  # the table
    r = json.loads(out.read_text())
    assert set(CONTRACT_KEYS) <= set(r)
    assert r["episodes"] == 2 and r["collision_rate"] == 1.0
    rates_sum_to_one(r)
    png, gif = plots / "trajectories.png", plots / "episode_000.gif"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert gif.read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames > 5
    assert sorted(r["plots"]) == sorted([str(png), str(gif)])


def test_bad_policy_name_exits_2_with_the_allowed_values():
    p = subprocess.run([sys.executable, "-m", "evaluation", "--policy", "nope",
                        "--episodes", "1"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    assert "'nope'" in p.stderr and "straight | orca" in p.stderr
    assert "Traceback" not in p.stderr


@pytest.mark.parametrize("argv, words", [
    (["--policy", "straight", "--episodes", "0"], ["--episodes 0", ">= 1"]),
    (["--policy", "straight", "--scenario", "hexagon"], ["'hexagon'", "square | circle"]),
    (["--policy", "straight", "--scenario", "square", "--n-robots", "6"], ["--n-robots 6",
                                                                           "circle | random"]),
    (["--policy", "straight", "--scenario", "circle", "--n-robots", "0"], ["n_robots=0"]),
    (["--policy", "missing/latest.pt"], ["'missing/latest.pt'", "checkpoint"]),
])
def test_invalid_values_exit_2_naming_them(argv, words, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err


def test_corrupt_checkpoint_exits_2(tmp_path, capsys):
    bad = tmp_path / "latest.pt"
    bad.write_bytes(b"not a checkpoint")
    assert main(["--policy", str(bad)]) == 2
    assert str(bad) in capsys.readouterr().err


def test_untrained_checkpoint_evaluates_with_its_saved_camera(tmp_path):
    # A checkpoint written by the real Trainer, with a non-default camera range and fixed std.
    cfg = C.apply(C.default(), {"run": {"run_dir": str(tmp_path / "run")},
                                "rollout": {"actors": 0},
                                "ppo": {"learn_std": False, "init_log_std": math.log(0.1)},
                                "env": {"scenario": "square",
                                        "scenario_kwargs": {"jitter": True},
                                        "camera": {"max_range_m": 3.0}}})
    env_cfg, _ = C.build_env(cfg.env)
    run = RunDir(tmp_path / "run")
    run.create(cfg)
    learner = Learner(env_cfg.camera.spec, cfg.ppo, seed=0)
    col = SerialCollector(lambda i: _NoWorker())
    Trainer(cfg, run, learner, col, 10.0, Display(1, enabled=False)).checkpoint()
    latest = run.checkpoints / "latest.pt"
    assert latest.is_file()

    pol = load_policy(latest)
    assert pol.net.learn_std is False and pol.net.max_range_m == 3.0
    for k, v in learner.net.state_dict().items():
        assert torch.equal(pol.net.state_dict()[k], v)

    out = tmp_path / "eval.json"
    # The run directory resolves to its newest checkpoint; two envs batch the forward pass.
    rc = main(["--policy", str(run.path), "--episodes", "2", "--envs", "2", "--max-steps",
               "25", "--json", str(out), "--quiet"])
    assert rc == 0
    r = json.loads(out.read_text())
    assert set(CONTRACT_KEYS) <= set(r)
    rates_sum_to_one(r)
    assert r["policy_kind"] == "network" and r["checkpoint_update"] == 0
    assert r["scenario"] == "square" and r["env"]["camera"]["max_range_m"] == 3.0
    # Untrained: means near the middle of the box (0.5 m/s), too slow to arrive in 2.5 s.
    assert 0.3 < r["mean_speed"] < 0.7
    assert r["timeout_rate"] == 1.0
    assert r["agent_steps"] == 2 * 4 * 25

    # Sampling is reproducible from --seed and differs from the means.
    s1 = evaluate(pol, "square", 1, max_steps=10, deterministic=False, seed=3)
    s2 = evaluate(pol, "square", 1, max_steps=10, deterministic=False, seed=3)
    means = evaluate(pol, "square", 1, max_steps=10, seed=3)
    assert s1["mean_speed"] == s2["mean_speed"] != means["mean_speed"]


def test_exported_policy_is_small_and_evaluates_the_same(tmp_path):
    from learner.export import main as export_main

    cfg = C.apply(C.default(), {"run": {"run_dir": str(tmp_path / "run")},
                                "rollout": {"actors": 0}})
    env_cfg, _ = C.build_env(cfg.env)
    run = RunDir(tmp_path / "run")
    run.create(cfg)
    learner = Learner(env_cfg.camera.spec, cfg.ppo, seed=0)
    Trainer(cfg, run, learner, SerialCollector(lambda i: _NoWorker()), 10.0,
            Display(1, enabled=False)).checkpoint()
    out = tmp_path / "policy.pt"
    assert export_main([str(run.path), str(out)]) == 0
    assert out.stat().st_size < 5e6  # the shipped-policy budget (a trained run's is ~7 MB)
    a = evaluate(load_policy(run.path), "square", 2, max_steps=15, seed=1)
    b = evaluate(load_policy(out), "square", 2, max_steps=15, seed=1)
    assert a["mean_speed"] == b["mean_speed"] and a["agent_steps"] == b["agent_steps"]
    assert export_main([str(tmp_path / "missing"), str(out)]) == 2


class _NoWorker:
    """The Trainer's checkpoint needs a collector, not its envs."""

    def close(self) -> None:
        pass


def test_policy_net_with_mismatched_camera_is_rejected():
    from actors import PolicyNet
    from evaluation.core import EvaluationError

    net = PolicyNet(envsim.CameraConfig(max_range_m=3.0).spec)
    with pytest.raises(EvaluationError, match="camera"):
        evaluate(net, "square", 1, max_steps=2)
