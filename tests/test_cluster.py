"""``python -m learner.main`` on real Ray under failure: two nodes, killed processes, memory.

Each test runs the real CLI as a subprocess and reads what it leaves in its run directory:

- two ``ray start`` nodes on loopback (deploy/start-*.sh, token auth, 1 CPU each): the two
  rollout actors land on the two nodes;
- a rollout actor's process SIGKILLed mid-run: Ray restarts it, training goes on, the death
  is counted and nothing from the lost call is trained on;
- the learner process SIGKILLed after some checkpoints, then ``--resume``: counters, metrics
  and the Adam state continue from the checkpoint, no update is trained twice;
- hundreds of small batches with a learner slower than its actors: collect calls in flight
  stay bounded per actor, and the learner's RSS and the object store's shared memory stay
  flat (a leak of one batch per batch is shown to exceed the bound).

Processes are found through ``/proc`` as descendants of the learner process this test started
(its embedded raylet, that raylet's workers), never by name across the machine, and only
processes this test started are signalled or stopped.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import torch
from test_deploy import DEPLOY, free_port_block, live_pids, node_ports, run_script, script_env

from learner import checkpoint as ckpt
from learner.rundir import RunDir

ROOT = Path(__file__).resolve().parent.parent
# Small and cheap everywhere: one env of 4 robots per actor, one short PPO epoch.
SMALL = ("--envs-per-actor", "1", "--quiet", "--set", "ppo.epochs=1", "--set",
         "ppo.minibatches=2")


# --- processes ---------------------------------------------------------------------


def proc_stat(pid: int) -> tuple[str, int, int] | None:
    """``(comm, ppid, start time)`` of a live process, None when it is gone or a zombie.
    The start time (clock ticks since boot) tells a process from a later one with its pid."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    comm = text[text.index("(") + 1 : text.rindex(")")]
    fields = text[text.rindex(")") + 2 :].split()
    return None if fields[0] == "Z" else (comm, int(fields[1]), int(fields[19]))


def children(pid: int) -> list[tuple[int, str]]:
    """Live direct children of ``pid``: ``(pid, comm)``."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit() and (st := proc_stat(int(d.name))) is not None and st[1] == pid:
            out.append((int(d.name), st[0]))
    return out


def descendants(pid: int) -> dict[int, int]:
    """Live descendants of ``pid``: pid -> start time."""
    todo, seen = [pid], {}
    while todo:
        for c, _ in children(todo.pop()):
            if (st := proc_stat(c)) is not None:
                seen[c] = st[2]
            todo.append(c)
    return seen


def raylet_of(learner_pid: int) -> int | None:
    """The raylet the learner's embedded Ray started (its direct child)."""
    return next((p for p, comm in children(learner_pid) if comm == "raylet"), None)


def rollout_workers(learner_pid: int) -> list[int]:
    """OS pids of the embedded cluster's RolloutWorker actor processes (children of its
    raylet, titled ``ray::RolloutWorker``)."""
    raylet = raylet_of(learner_pid)
    if raylet is None:
        return []
    return [p for p, comm in children(raylet) if comm.startswith("ray::RolloutWor")]


def rss_bytes(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError(f"no VmRSS for pid {pid}")


def plasma_bytes(raylet: int) -> int:
    """Bytes the raylet's object store (plasma) has in use: the allocated size of the shared
    memory file it maps. Freed objects' space is reused, so this is the store's high-water
    mark; the raylet's own RSS does not show it (the workers write those pages)."""
    sizes = [0]
    for line in Path(f"/proc/{raylet}/maps").read_text().splitlines():
        addr, *_, name = line.split(maxsplit=5)
        if "/plasma" in name:
            sizes.append(os.stat(f"/proc/{raylet}/map_files/{addr}").st_blocks * 512)
    return max(sizes)


class LearnerRun:
    """``python -m learner.main ARGS`` in the background, its output in ``log``."""

    def __init__(self, args: tuple[str, ...], log: Path, env: dict[str, str] | None):
        self.log = log
        env = {**(env or os.environ), "PYTHONPATH": str(ROOT), "RAY_DEDUP_LOGS": "0"}
        with open(log, "w") as out:
            # a rate or a fault under test, not a policy: no release step
            self.proc = subprocess.Popen([sys.executable, "-m", "learner.main", *args,
                                          "--no-release"], cwd=ROOT, env=env, stdout=out,
                                         stderr=subprocess.STDOUT)
        self.pid = self.proc.pid
        self.spawned: dict[int, int] = {}  # every descendant seen (pid -> start time)

    def wait_for(self, what: str, cond: Callable[[], Any], timeout_s: float = 120.0,
                 every_s: float = 0.2) -> Any:
        """Poll ``cond()`` until it is truthy; fail if the learner exits first or time runs
        out."""
        deadline = time.monotonic() + timeout_s
        while True:
            self.spawned.update(descendants(self.pid))
            got = cond()
            if got:
                return got
            if self.proc.poll() is not None:
                pytest.fail(f"learner exited ({self.proc.returncode}) before {what}:\n"
                            f"{tail(self.log)}")
            if time.monotonic() > deadline:
                pytest.fail(f"no {what} after {timeout_s:.0f} s:\n{tail(self.log)}")
            time.sleep(every_s)

    def finish(self, timeout_s: float = 180.0) -> str:
        """Wait for a clean exit (status 0); the learner's output."""
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            pytest.fail(f"learner still running after {timeout_s:.0f} s:\n{tail(self.log)}")
        assert self.proc.returncode == 0, tail(self.log)
        return self.log.read_text()

    def cleanup(self) -> None:
        """A learner still running gets SIGINT (it checkpoints and shuts its Ray down), then
        SIGKILL; what it started and left behind (a SIGKILLed driver's raylet) is killed by
        pid."""
        if self.proc.poll() is None:
            self.spawned.update(descendants(self.pid))
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        time.sleep(1.0)  # Ray's own processes exit with their driver; give them a moment
        for pid, started in self.spawned.items():
            st = proc_stat(pid)
            if st is not None and st[2] == started:  # the same process, not a reused pid
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)


@contextlib.contextmanager
def learner_cli(*args: str, log: Path, env: dict[str, str] | None = None
                ) -> Iterator[LearnerRun]:
    run = LearnerRun(args, log, env)
    try:
        yield run
    finally:
        run.cleanup()


def tail(log: Path, n: int = 4000) -> str:
    return log.read_text()[-n:] if log.exists() else "(no log)"


def metrics(run_dir: Path) -> list[dict]:
    return RunDir(run_dir).read_metrics()


def actors_json(run_dir: Path) -> list[dict]:
    return json.loads((run_dir / "actors.json").read_text())["actors"]


def check_updates_consecutive(rows: list[dict]) -> None:
    """Every update once, in order, and agent-steps strictly growing: nothing repeated."""
    assert [r["update"] for r in rows] == list(range(1, len(rows) + 1))
    steps = [r["agent_steps"] for r in rows]
    assert all(a < b for a, b in zip(steps, steps[1:], strict=False)), steps


# --- 1. two ray start nodes ---------------------------------------------------------


def raylet_node_id(pgid: int, temp_dir: Path) -> str:
    """The node id a node started by deploy/start-*.sh runs under: its raylet's --node_id."""
    for pid in live_pids(pgid):
        try:
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if argv and argv[0].endswith(b"/raylet") and any(str(temp_dir).encode() in a
                                                         for a in argv):
            for a in argv:
                if a.startswith(b"--node_id="):
                    return a.split(b"=", 1)[1].decode()
    raise AssertionError(f"no raylet with a --node_id in process group {pgid}")


@contextlib.contextmanager
def two_nodes() -> Iterator[dict]:
    """A head and a worker node (1 CPU each) started with deploy/start-*.sh on loopback,
    each in its own temp dir on free ports, token auth on; stopped with deploy/stop-node.sh
    (only these two process groups) on the way out."""
    ray_bin = Path(sys.executable).parent / "ray"
    if not ray_bin.exists() or shutil.which("setsid") is None:
        pytest.skip("needs this venv's ray executable and util-linux setsid")
    root = Path(tempfile.mkdtemp(prefix="dsc", dir="/tmp"))  # short: Ray's socket paths
    base = free_port_block(60)
    head_ports, worker_ports = node_ports(base, head=True), node_ports(base + 30, head=False)
    gcs = f"127.0.0.1:{head_ports['GCS_PORT']}"
    common = dict(HOME=str(root / "home"), RAY_AUTH_TOKEN="",
                  RAY_AUTH_TOKEN_PATH=str(root / "home" / "token"),
                  RAY_BIN=str(ray_bin), NUM_CPUS="1", STOP_TIMEOUT_S="10",
                  INCLUDE_DASHBOARD="false")
    dirs = {"head": root / "h", "worker": root / "w"}
    started: list[Path] = []
    pgids: dict[Path, int] = {}
    try:
        for role, script, ports, extra in (
            ("head", "start-head.sh", head_ports, {}),
            ("worker", "start-worker.sh", worker_ports, {"HEAD_ADDRESS": gcs}),
        ):
            started.append(dirs[role])
            res = run_script(script, "--temp-dir", str(dirs[role]),
                             env=script_env(**common, **ports, **extra), timeout=180)
            assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
            pgids[dirs[role]] = int((dirs[role] / "depthswarm-node.pgid").read_text())
        yield {
            "address": gcs,
            "env": script_env(**common, RAY_AUTH_MODE="token"),
            "node_ids": {role: raylet_node_id(pgids[d], d) for role, d in dirs.items()},
        }
    finally:
        stops = {}
        for temp_dir in reversed(started):
            if (temp_dir / "depthswarm-node.pgid").exists():
                pgids.setdefault(temp_dir, int((temp_dir / "depthswarm-node.pgid").read_text()))
                stop = subprocess.run([str(DEPLOY / "stop-node.sh"), str(temp_dir)],
                                      env=script_env(**common), capture_output=True,
                                      text=True, timeout=60)
                stops[str(temp_dir)] = (stop.returncode, stop.stderr.strip())
        leftover = {str(d): live_pids(g) for d, g in pgids.items() if live_pids(g)}
        for pids in leftover.values():
            for pid in pids:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
        shutil.rmtree(root, ignore_errors=True)
    assert not leftover, f"stop-node.sh left processes running: {leftover}"
    assert all(rc == 0 for rc, _ in stops.values()), stops


@pytest.mark.slow
@pytest.mark.timeout(420)
def test_actors_spread_over_two_ray_start_nodes(tmp_path):
    run_dir, log = tmp_path / "run", tmp_path / "learner.log"
    with two_nodes() as cluster:
        with learner_cli("--address", cluster["address"], "--actors", "2",
                         "--fragment-steps", "16", "--update-agent-steps", "64",
                         "--total-steps", "192", "--run-dir", str(run_dir), *SMALL,
                         # 4 robots every episode: rows per fragment, so updates, are fixed
                         "--set", "env.scenario=square",
                         log=log, env=cluster["env"]) as learner:
            out = learner.finish(timeout_s=240)
        # actors.json is read while the nodes still run: their ids are the raylets' own
        node_ids = cluster["node_ids"]
    assert "[done] 3 updates" in out, tail(log)
    actors = actors_json(run_dir)
    assert len(actors) == 2
    # one actor per node (each node has 1 CPU, each actor takes 1): both nodes collected
    assert sorted(a["node_id"] for a in actors) == sorted(node_ids.values()), (actors, node_ids)
    for a in actors:
        assert a["restarts"] == 0 and a["stats"]["fragments"] >= 1, a
        assert a["stats"]["policy_version"] >= 0
    rows = metrics(run_dir)
    check_updates_consecutive(rows)
    assert len(rows) == 3 and rows[-1]["agent_steps"] >= 192
    assert all(r["bad_batches"] == 0 and r["actor_restarts"] == 0 for r in rows)


# --- 2. a rollout actor's process SIGKILLed -----------------------------------------


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_actor_sigkilled_mid_run_is_restarted_and_training_goes_on(tmp_path):
    run_dir, log = tmp_path / "run", tmp_path / "learner.log"
    with learner_cli("--actors", "2", "--fragment-steps", "16", "--update-agent-steps", "64",
                     "--total-steps", "100000", "--seed", "1", "--checkpoint-every", "1000",
                     "--run-dir", str(run_dir), *SMALL, log=log) as learner:
        learner.wait_for("a first update", lambda: metrics(run_dir))
        victim, survivor = learner.wait_for(
            "two RolloutWorker processes",
            lambda: (p if len(p := rollout_workers(learner.pid)) == 2 else None))
        # Both actors constructed and at work (their first calls ran: actors.json names both
        # processes); a process killed while it still constructs is a retried creation, not
        # a restart (tests/test_main_smoke.py)
        learner.wait_for("both actors' pids in actors.json", lambda: {
            a.get("pid") for a in actors_json(run_dir)} == {victim, survivor}, 120)
        killed_at = metrics(run_dir)[-1]["update"]
        os.kill(victim, signal.SIGKILL)
        # Ray starts a new process for the actor: a third pid under the same raylet
        learner.wait_for("the restarted actor's process",
                         lambda: set(rollout_workers(learner.pid)) - {victim, survivor}, 150)
        # Train on until the restart is counted and the new process is at work (a fixed number
        # of updates ended before that on a loaded machine, where the survivor alone kept
        # training), and then for 10 more updates, with both actors; then stop it cleanly.
        learner.wait_for("the restart counted in metrics.jsonl",
                         lambda: metrics(run_dir)[-1]["actor_restarts"] >= 1, 180)
        # the new process is up: actors.json names it (written when it answered a probe after
        # a failed call, or when the restart was found from its own answer)
        learner.wait_for("the restarted actor's pid in actors.json", lambda: any(
            a.get("pid") not in (None, victim, survivor) for a in actors_json(run_dir)), 180)
        restarted_at = metrics(run_dir)[-1]["update"]
        learner.wait_for("10 more updates", lambda: metrics(run_dir)[-1]["update"]
                         >= restarted_at + 10, 180)
        learner.proc.send_signal(signal.SIGTERM)
        out = learner.finish()
    assert "actor restarts 1" in out, tail(log)

    rows = metrics(run_dir)
    check_updates_consecutive(rows)
    last = rows[-1]
    assert last["actor_restarts"] == 1 and last["update"] >= restarted_at + 10
    assert all(r["bad_batches"] == 0 and r["actor_errors"] == 0 for r in rows)
    after = [r for r in rows if r["actor_restarts"] == 1]
    assert after and after[0]["update"] > killed_at and len(after) >= 2  # updates went on

    actors = {a["stats"]["pid"]: a for a in actors_json(run_dir)}
    assert survivor in actors and actors[survivor]["restarts"] == 0
    (restarted,) = [a for pid, a in actors.items() if pid not in (victim, survivor)]
    assert restarted["restarts"] == 1
    # the new process got the learner's weights again and collected with them
    assert restarted["stats"]["fragments"] >= 1 and restarted["stats"]["policy_version"] > 0

    # The lost call brought nothing: every decoded batch's rows were trained, no more.
    state = ckpt.load_checkpoint(run_dir / "checkpoints" / ckpt.LATEST)
    c = state["trainer"]["counters"]
    assert c["update"] == last["update"] and c["bad_batches"] == 0 and c["actor_restarts"] == 1
    assert state["learner"]["agent_steps"] == last["agent_steps"]
    # SIGTERM stops at an update boundary: batches decoded after the last update are dropped
    # untrained, and they hold less than one update's rows (update-agent-steps 64).
    assert 0 <= c["wire_rows"] - last["agent_steps"] < 64
    assert c["batches"] >= last["batches"]


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_actor_sigkilled_with_two_calls_in_flight_is_one_restart(tmp_path):
    """With rollout.inflight_per_actor = 2 both queued calls fail with the process: one
    death, counted once, and the run trains on with the restarted actor."""
    run_dir, log = tmp_path / "run", tmp_path / "learner.log"
    with learner_cli("--actors", "2", "--fragment-steps", "16", "--update-agent-steps", "64",
                     "--total-steps", "100000", "--seed", "4", "--checkpoint-every", "1000",
                     "--set", "rollout.inflight_per_actor=2",
                     "--run-dir", str(run_dir), *SMALL, log=log) as learner:
        learner.wait_for("a first update", lambda: metrics(run_dir))
        victim, survivor = learner.wait_for(
            "two RolloutWorker processes",
            lambda: (p if len(p := rollout_workers(learner.pid)) == 2 else None))
        learner.wait_for("both actors' pids in actors.json", lambda: {
            a.get("pid") for a in actors_json(run_dir)} == {victim, survivor}, 120)
        os.kill(victim, signal.SIGKILL)
        learner.wait_for("the restarted actor's pid in actors.json", lambda: any(
            a.get("pid") not in (None, victim, survivor) for a in actors_json(run_dir)), 180)
        learner.wait_for("the restart counted in metrics.jsonl",
                         lambda: metrics(run_dir)[-1]["actor_restarts"] >= 1, 180)
        restarted_at = metrics(run_dir)[-1]["update"]
        learner.wait_for("5 more updates", lambda: metrics(run_dir)[-1]["update"]
                         >= restarted_at + 5, 180)
        learner.proc.send_signal(signal.SIGTERM)
        out = learner.finish()
    assert "actor restarts 1;" in out, tail(log)
    rows = metrics(run_dir)
    check_updates_consecutive(rows)
    assert rows[-1]["actor_restarts"] == 1 and rows[-1]["bad_batches"] == 0
    actors = actors_json(run_dir)
    assert sorted(a["restarts"] for a in actors) == [0, 1], actors
    assert [a["max_inflight"] for a in actors] == [2, 2], actors
    (restarted,) = [a for a in actors if a["restarts"] == 1]
    assert restarted["stats"]["pid"] not in (victim, survivor)
    assert restarted["stats"]["fragments"] >= 1


# --- 3. the learner SIGKILLed, then --resume ----------------------------------------


def adam_steps(state: dict) -> list[float]:
    return [float(s["step"]) for s in state["learner"]["optimizer"]["state"].values()]


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_learner_sigkilled_then_resumed_trains_nothing_twice(tmp_path):
    run_dir, log = tmp_path / "run", tmp_path / "first.log"
    args = ("--actors", "0", "--fragment-steps", "4", "--update-agent-steps", "16",
            "--checkpoint-every", "1", "--seed", "2", "--run-dir", str(run_dir), *SMALL)
    with learner_cli(*args, "--total-steps", "100000", log=log) as learner:
        learner.wait_for("3 numbered checkpoints",
                         lambda: len(ckpt.numbered(run_dir / "checkpoints")) >= 3, every_s=0.05)
        learner.proc.kill()  # SIGKILL: no handler runs, no final checkpoint
        learner.proc.wait()
    assert learner.proc.returncode == -signal.SIGKILL

    before = metrics(run_dir)
    state, where, _ = ckpt.load_latest(run_dir / "checkpoints")  # what --resume will load
    u, steps = int(state["update"]), int(state["learner"]["agent_steps"])
    # latest.pt is written after the numbered file: a kill between the two leaves it one
    # update behind, and resume takes it (a whole, valid checkpoint) over the newer file.
    assert u >= 2 and len(before) >= u  # the run may have logged updates past its checkpoint
    assert before[u - 1]["update"] == u and before[u - 1]["agent_steps"] == steps
    adam_before = adam_steps(state)

    log2 = tmp_path / "resume.log"
    with learner_cli(*args, "--resume", "--total-steps", str(steps + 64), log=log2) as learner:
        out = learner.finish()
    assert f"(update {u})" in out, tail(log2)

    rows = metrics(run_dir)
    check_updates_consecutive(rows)  # no update number twice: nothing trained twice
    assert rows[:u] == before[:u]  # the rows up to the checkpoint are kept as they were
    first = rows[u]
    assert first["update"] == u + 1
    assert first["agent_steps"] == steps + first["learner/samples"]  # counter continued
    assert first["wall_s"] > before[u - 1]["wall_s"]
    assert rows[-1]["agent_steps"] >= steps + 64

    final = ckpt.load_checkpoint(run_dir / "checkpoints" / ckpt.LATEST)
    assert final["update"] == rows[-1]["update"] and final["learner"]["version"] == len(rows)
    assert final["learner"]["agent_steps"] == rows[-1]["agent_steps"]
    # Adam continued from the checkpoint's moments: its step count went on from there
    # (a fresh optimiser would count only the resumed run's minibatch steps).
    new_steps = sum(r["policy/epochs_run"] * min(2, r["learner/samples"]) for r in rows[u:])
    assert adam_steps(final) == [s + new_steps for s in adam_before]
    assert all(torch.isfinite(p).all() for p in final["learner"]["net"].values())


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_sigterm_stops_at_an_update_boundary_with_a_checkpoint(tmp_path):
    run_dir, log = tmp_path / "run", tmp_path / "term.log"
    args = ("--actors", "0", "--fragment-steps", "4", "--update-agent-steps", "16",
            "--checkpoint-every", "1000", "--seed", "3", "--run-dir", str(run_dir), *SMALL)
    with learner_cli(*args, "--total-steps", "100000", log=log) as learner:
        learner.wait_for("2 updates", lambda: len(metrics(run_dir)) >= 2, every_s=0.05)
        learner.proc.send_signal(signal.SIGTERM)
        learner.proc.wait(timeout=120)
    assert learner.proc.returncode == 0, tail(log)
    rows = metrics(run_dir)
    check_updates_consecutive(rows)
    final = ckpt.load_checkpoint(run_dir / "checkpoints" / ckpt.LATEST)
    assert final["update"] == rows[-1]["update"]  # the last update is checkpointed
    assert final["learner"]["agent_steps"] == rows[-1]["agent_steps"] < 100000
    assert list((run_dir / "plots").glob("*.png"))


# --- 4. backpressure and flat memory ------------------------------------------------


@pytest.mark.slow
@pytest.mark.timeout(420)
def test_inflight_bounded_and_memory_flat_over_hundreds_of_batches(tmp_path):
    run_dir, log = tmp_path / "run", tmp_path / "learner.log"
    inflight, n_actors, target_batches = 2, 2, 300
    # 4 steps x 4 robots = 16 rows in every batch (a collision resets the whole env, so all
    # 4 robots act every step): 300 batches = 4800 agent-steps, 8 batches per update.
    samples: list[tuple[int, int, int]] = []  # (batches so far, learner RSS, object store)
    with learner_cli("--actors", str(n_actors), "--fragment-steps", "4",
                     "--update-agent-steps", "128", "--total-steps", str(16 * target_batches),
                     "--checkpoint-every", "1000", "--set", "env.collision_ends=episode",
                     # the 4-robot square: the default curriculum's scenes have 2-12 robots,
                     # which would break the 16-rows-per-batch count above
                     "--set", 'env.scenario="square"',
                     "--set", f"rollout.inflight_per_actor={inflight}",
                     "--run-dir", str(run_dir), *SMALL, log=log) as learner:
        raylet = learner.wait_for("the raylet", lambda: raylet_of(learner.pid))
        while learner.proc.poll() is None:
            rows = metrics(run_dir)
            try:
                samples.append((rows[-1]["batches"] if rows else 0, rss_bytes(learner.pid),
                                plasma_bytes(raylet)))
            except (OSError, RuntimeError):
                break  # exiting
            time.sleep(0.05)  # a quiet machine runs the 300 batches in ~6 s: sample often
        learner.finish(timeout_s=120)
    (tmp_path / "memory.json").write_text(json.dumps(samples))  # for a look after a failure

    rows = metrics(run_dir)
    last = rows[-1]
    assert last["batches"] >= target_batches and last["bad_batches"] == 0
    # Bounded in flight: no actor ever had more collect calls queued than configured (and
    # each reached it, so the counter counts).
    actors = actors_json(run_dir)
    assert [a["max_inflight"] for a in actors] == [inflight] * n_actors, actors

    # Memory while training, from the first quarter of the batches to the last update (the
    # final checkpoint and the plots come after and allocate on their own). A leak of one
    # batch per batch (decoded arrays kept by the learner, or object-store copies nobody
    # frees) would grow by batches x bytes per batch; allow half of that. The learner's RSS
    # swings by tens of MB within an update (PPO temporaries), so its level (median) and its
    # peak (max) over the first and the last fifth of the window are compared.
    bytes_per_batch = last["batch_bytes_per_agent_step"] * last["agent_steps"] / last["batches"]
    training = [s for s in samples if s[0] < last["batches"]]
    window = [s for s in training if s[0] >= last["batches"] // 4]
    fifth = len(window) // 5
    first, end = window[:fifth], window[-fifth:]
    span_batches = statistics.median(s[0] for s in end) - statistics.median(s[0] for s in first)
    leak = span_batches * bytes_per_batch
    bound = leak / 2
    growth = {
        "learner level": statistics.median(s[1] for s in end)
        - statistics.median(s[1] for s in first),
        "learner peak": max(s[1] for s in end) - max(s[1] for s in first),
        "object store": max(s[2] for s in end) - max(s[2] for s in first),
    }
    report = (f"bytes/batch {bytes_per_batch / 1e3:.0f} kB; {span_batches:.0f} batches between "
              f"the first and last fifth of {len(window)} samples (a leak: "
              f"{leak / 1e6:.0f} MB), bound {bound / 1e6:.0f} MB; growth: "
              + ", ".join(f"{k} {v / 1e6:.1f} MB" for k, v in growth.items())
              + f"; object store {max(s[2] for s in window) / 1e6:.1f} MB at most")
    print(report)
    assert span_batches >= 120 and fifth >= 5, report
    assert all(g < bound for g in growth.values()), report
