"""The real CLI on real Ray (2 CPUs, 2 actors, real envs): the run directory contract."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import envsim
from learner import checkpoint as ckpt
from learner import config as C
from learner.learner import Learner
from learner.rundir import REQUIRED_METRICS

ROOT = Path(__file__).resolve().parent.parent


def cli(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "RAY_DEDUP_LOGS": "0"}
    return subprocess.run([sys.executable, "-m", "learner.main", *args, "--no-release"],
                          cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


def test_help_explains_every_option():
    out = cli("--help", timeout=60)
    assert out.returncode == 0
    for flag in ("--actors", "--address", "--envs-per-actor", "--total-steps", "--run-dir",
                 "--resume", "--config", "--preset", "--seed", "--device", "--sync", "--set"):
        assert flag in out.stdout, flag


def test_bad_value_is_rejected_before_ray_starts(tmp_path):
    out = cli("--actors", "2", "--set", "ppo.clip=3", "--run-dir", str(tmp_path / "r"),
              timeout=60)
    assert out.returncode == 2
    assert "ppo.clip = 3" in out.stderr and "(0, 1]" in out.stderr
    assert "Ray" not in out.stderr and not (tmp_path / "r").exists()


def test_print_config_resolves_layers(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('preset = "paper"\n[ppo]\nepochs = 3\n')
    out = cli("--config", str(f), "--seed", "5", "--print-config", timeout=60)
    assert out.returncode == 0, out.stderr
    (tmp_path / "resolved.toml").write_text(out.stdout)
    cfg = C.load(tmp_path / "resolved.toml")
    assert cfg.preset == "paper" and cfg.ppo.epochs == 3 and cfg.run.seed == 5


@pytest.mark.slow
def test_two_ray_actors_train_three_updates(tmp_path):
    run_dir = tmp_path / "run"
    out = cli("--actors", "2", "--envs-per-actor", "1", "--fragment-steps", "8",
              "--update-agent-steps", "32", "--total-steps", "96", "--run-dir", str(run_dir),
              "--checkpoint-every", "2", "--seed", "3",
              "--set", "ppo.minibatches=2", "--set", "ppo.epochs=2",
              # 4 robots x 8 steps = one update per fragment (the default curriculum draws
              # 2-6 robots per episode, so its update count would depend on the draws)
              "--set", 'env.scenario="square"',
              "--set", "run.actor_niceness=3")  # not Ray's default 15: it must reach the actors
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert "[done] 3 updates" in out.stdout

    for name in ("config.toml", "metrics.jsonl", "actors.json", "checkpoints", "tb", "plots"):
        assert (run_dir / name).exists(), name
    assert list((run_dir / "tb").glob("events.out.tfevents.*"))
    pngs = {p.name for p in (run_dir / "plots").glob("*.png")}
    assert {"reward_per_episode.png", "episode_length.png", "speed_distribution.png",
            "trajectories.png"} <= pngs
    cfg = C.load(run_dir / "config.toml")
    assert cfg.rollout.actors == 2 and cfg.run.run_dir == str(run_dir)

    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) >= 3
    for r in rows:
        for k in REQUIRED_METRICS:
            assert k in r, k
        assert r["bad_batches"] == 0 and r["actor_restarts"] == 0
        assert r["batch_bytes_per_agent_step"] > 0 and r["agent_steps_per_s"] > 0
        assert np.isfinite(r["losses/approx_kl"])
        # accepted batches are never from the future nor staler than max_policy_lag
        assert 0 <= r["policy_lag_mean"] <= r["policy_lag_max"] <= cfg.rollout.max_policy_lag
        assert r["learner/frames_per_sample"] < 10  # the default per-frame encoder shares frames
    assert [r["update"] for r in rows] == list(range(1, len(rows) + 1))
    # where the actors' time goes reaches the metrics once they answer a stats call
    assert any(r.get("actors/infer_ms_per_step", 0) > 0 for r in rows)
    assert rows[-1]["agent_steps"] >= 96

    actors = json.loads((run_dir / "actors.json").read_text())
    assert actors["mode"] == "ray" and len(actors["actors"]) == 2
    for a in actors["actors"]:
        assert a["node_id"] and a["restarts"] == 0
        assert a["stats"]["niceness"] == min(19, os.nice(0) + 3)  # added to the learner's
        assert a["stats"]["policy_version"] >= 0  # learner weights, not the worker's own (-1)
    # asynchronous: a slow actor may still be on version 0, but updated weights reached actors
    assert max(a["stats"]["policy_version"] for a in actors["actors"]) > 0

    names = {p.name for p in (run_dir / "checkpoints").iterdir()}
    assert {"latest.pt", "ckpt_000002.pt", "ckpt_000003.pt"} <= names
    state = ckpt.load_checkpoint(run_dir / "checkpoints" / "latest.pt")
    assert state["update"] == 3
    learner = Learner(envsim.CameraConfig(**cfg.env.camera).spec, cfg.ppo)
    learner.load_state_dict(state["learner"])
    assert learner.version == 3 and learner.agent_steps == rows[-1]["agent_steps"]


class KillingCollector:
    """A real RayCollector whose actor 0 is killed (``ray.kill``, Ray restarts it) once the
    loop has had two results: the failure the trainer must survive."""

    def __new__(cls, *args, **kw):
        from learner.collect import RayCollector

        class _Killing(RayCollector):
            results = 0

            def wait(self, timeout_s=None):
                if self.results == 2:
                    self.kill(0)
                res = super().wait(timeout_s)
                if res is not None:  # None: the wait's time slice passed first
                    self.results += 1
                return res

        return _Killing(*args, **kw)


@pytest.mark.slow
def test_sync_mode_survives_an_actor_dying(tmp_path, ray_trainer_run):
    cfg = C.resolve("default", None, {
        "rollout": {"actors": 2, "envs_per_actor": 1, "fragment_steps": 4, "sync": True,
                    "max_policy_lag": 0},
        "ppo": {"update_agent_steps": 32, "minibatches": 2, "epochs": 1},
        "run": {"run_dir": str(tmp_path / "run"), "total_steps": 96}})
    summary, run, _ = ray_trainer_run(KillingCollector, cfg, fragment_steps=4)
    assert summary["actor_restarts"] == 1 and summary["update"] == 3
    rows = run.read_metrics()
    assert all(r["policy_lag_mean"] == 0 for r in rows)  # sync: exactly on-policy
    assert rows[-1]["actor_restarts"] == 1
    actors = json.loads(run.actors.read_text())["actors"]
    assert actors[0]["restarts"] == 1 and actors[1]["restarts"] == 0
    assert actors[0]["stats"]["policy_version"] >= 2  # the restarted actor got weights again


def _first_rollout_process(timeout_s: float = 60.0) -> int:
    """The pid of the first process titled ``ray::RolloutWorker`` (an actor that started
    constructing its worker) among this process's descendants (the embedded cluster's; never
    another Ray's on the machine), polled from /proc."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        parent, comm = {}, {}
        for d in Path("/proc").iterdir():
            if not d.name.isdigit():
                continue
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
                parent[int(d.name)], comm[int(d.name)] = int(fields[1]), (d / "comm").read_text()
            except (OSError, IndexError, ValueError):
                continue
        mine, frontier = set(), {os.getpid()}
        while frontier:
            frontier = {p for p, pp in parent.items() if pp in frontier} - mine
            mine |= frontier
        hits = sorted(p for p in mine if comm[p].startswith("ray::RolloutWor"))
        if hits:
            return hits[0]
        time.sleep(0.01)
    raise AssertionError("no ray::RolloutWorker process appeared under this test")


class KilledAtBirthCollector:
    """A real RayCollector one of whose actor processes is SIGKILLed as soon as it is titled
    ``ray::RolloutWorker``: while it constructs the worker (imports, envs, sessions take
    seconds), before its first call ran."""

    def __new__(cls, *args, **kw):
        from learner.collect import RayCollector

        col = RayCollector(*args, **kw)
        os.kill(_first_rollout_process(), signal.SIGKILL)
        return col


@pytest.mark.slow
def test_an_actor_process_killed_while_it_constructs_does_not_stop_the_run(
        tmp_path, ray_trainer_run):
    """Whether the kill lands before the actor's first call (Ray retries the creation in a
    new process: no call fails, nothing to count) or after it (a failed call: counted), the
    run trains to the end, counts the restart at most once, and actors.json agrees with the
    counters."""
    cfg = C.resolve("default", None, {
        "rollout": {"actors": 2, "envs_per_actor": 1, "fragment_steps": 8},
        "ppo": {"update_agent_steps": 32, "minibatches": 2, "epochs": 1},
        "run": {"run_dir": str(tmp_path / "run"), "total_steps": 320, "eval_every": 0}})
    summary, run, _ = ray_trainer_run(KilledAtBirthCollector, cfg, fragment_steps=8)
    assert summary["agent_steps"] >= 320 and summary["bad_batches"] == 0
    assert summary["actor_restarts"] <= 1
    actors = json.loads(run.actors.read_text())["actors"]
    assert sum(a["restarts"] for a in actors) == summary["actor_restarts"]
    assert run.read_metrics()[-1]["actor_restarts"] <= summary["actor_restarts"]
    # the other actor ran from start to end, in the process actors.json names (the killed
    # one may still be coming back when a run this short ends: its stats are an error)
    assert any(a["stats"].get("fragments", 0) >= 1 and a["pid"] == a["stats"]["pid"]
               for a in actors), actors
