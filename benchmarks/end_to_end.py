"""End-to-end training agent-steps/s: 2 Ray actors against a serial single-process loop, or
(``--baseline stacked``) the default network against the stacked one.

Both runs go through the real CLI (``python -m learner.main``) with the same envs in total,
the same fragments, update size, epochs and minibatches; only the collection differs:

- ``ray``: ``--actors 2`` (asynchronous; actors collect while the learner updates);
- ``serial``: ``--actors 0``, one in-process worker with all the envs, collect then update.

The rate is steady state: trained agent-steps between the first and the last update divided
by the wall time between them (Ray start-up and actor construction are left out). The
breakdown sums the actors' own timers (``actors.json``: env step = physics + depth rendering,
policy inference) and the learner's (``metrics.jsonl``: PPO update, waiting for batches,
decoding and weight publishing = transfer).

With ``--baseline stacked`` both runs are the default config with 2 actors (``--actors 2``
and the preset's envs, fragments, update size, epochs and minibatches unless given); the
baseline sets ``ppo.encoder = "stacked"``, ``ppo.segment_steps = 0`` and
``rollout.inference = "torch"``: the network, minibatches and actor inference of release 2
(torch, though through ``ActingNet`` rather than the module). Validation is off in both
(``run.eval_every = 0``).

With ``--baseline 1-thread`` both runs are the default config with 2 actors and the
baseline sets ``run.learner_threads = 1``: what the learner's second intra-op thread buys
(or costs) when the actors share the same cores. ``--scenario`` trains both on one scene or
mix instead of the curriculum (whose first stage is the lightest), and ``--pairs N`` runs N
interleaved pairs (A B A B ...) and reports their mean rates, since a shared machine's speed
drifts over minutes.

    python benchmarks/end_to_end.py [--total-steps 1536] [--no-append]
    python benchmarks/end_to_end.py --baseline stacked --total-steps 20480
    python benchmarks/end_to_end.py --baseline 1-thread --scenario generalist_crowds \
        --total-steps 24576 --pairs 2
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import append_row, commit_worktree, machine  # noqa: E402


def run(tag: str, args: list[str], workdir: Path, root: Path = ROOT,
        env_extra: dict[str, str] | None = None) -> dict:
    """One ``learner.main`` run from the checkout ``root`` (this one, or a baseline commit's
    worktree), with ``env_extra`` in its environment."""
    run_dir = workdir / tag
    cmd = [sys.executable, "-m", "learner.main", *args, "--run-dir", str(run_dir), "--quiet"]
    if "--no-release" in (root / "learner" / "main.py").read_text():
        cmd.append("--no-release")  # a rate, not a policy (commits before it lack the flag)
    env = {**os.environ, "PYTHONPATH": str(root), **(env_extra or {})}
    out = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"{tag} run failed:\n{out.stdout[-2000:]}\n{out.stderr[-4000:]}")
    rows = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]
    actors = json.loads((run_dir / "actors.json").read_text())["actors"]
    # steady state: from the first third's last update (start-up and the allocator's first
    # growth left out) to the last
    first, last = rows[len(rows) // 3], rows[-1]
    steady = (last["agent_steps"] - first["agent_steps"]) / (last["wall_s"] - first["wall_s"])
    tail = rows[len(rows) // 3 + 1:]
    user = sum(r.get("proc/cpu_user_s", 0.0) for r in tail)
    system = sum(r.get("proc/cpu_sys_s", 0.0) for r in tail)
    stats = [a["stats"] for a in actors]
    return {
        "steady": steady,
        "updates": len(rows),
        "wall_s": last["wall_s"],
        "env_s": sum(s["env_s"] for s in stats),
        "render_s": sum(s.get("render_s", 0.0) for s in stats),
        "inference_s": sum(s["inference_s"] for s in stats),
        "agent_steps_actors": sum(s["agent_steps"] for s in stats),
        "collect_s": sum(s["collect_s"] for s in stats),
        "update_s": last["time/update_s"],
        "wait_s": last["time/wait_s"],
        "transfer_s": last["time/decode_s"] + last["time/publish_s"],
        "bytes_per_step": last["batch_bytes_per_agent_step"],
        "lag": sum(r["policy_lag_mean"] for r in rows) / len(rows),
        # the learner process over the steady part (absent from runs before proc/* metrics)
        "learner_sys_frac": system / (user + system) if user + system > 0 else float("nan"),
        "faults_per_update": (sum(r.get("proc/page_faults", 0.0) for r in tail) / len(tail)
                              if tail and "proc/page_faults" in tail[-1] else float("nan")),
        "cmd": " ".join(["python -m learner.main", *args]),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--baseline", choices=("serial", "stacked", "1-thread", "malloc-off", "ref"),
                   default="serial",
                   help="serial: 2 Ray actors vs one in-process loop; stacked: the default "
                   "network vs the stacked one, both on 2 Ray actors; 1-thread: the default "
                   "config vs run.learner_threads = 1, both on 2 Ray actors; malloc-off: the "
                   "default vs DEPTHSWARM_MALLOC=off; ref: this checkout vs the commit --ref")
    p.add_argument("--ref", default="HEAD", help="the baseline commit of --baseline ref (run "
                   "from a temporary git worktree with the same Python environment)")
    p.add_argument("--scenario", default=None, help="env.scenario of both runs (default: the "
                   "config's)")
    p.add_argument("--pairs", type=int, default=1, help="interleaved pairs of runs (stacked, "
                   "1-thread)")
    p.add_argument("--envs-per-actor", type=int, default=None)
    p.add_argument("--fragment-steps", type=int, default=None)
    p.add_argument("--update-agent-steps", type=int, default=None)
    p.add_argument("--total-steps", type=int, default=1536)
    p.add_argument("--epochs", type=int, default=None)
    p.add_argument("--minibatches", type=int, default=None)
    p.add_argument("--no-append", action="store_true", help="do not write BENCHMARKS.md")
    a = p.parse_args()
    if a.baseline in ("stacked", "1-thread", "malloc-off", "ref"):
        return compare_default(a)
    for k, v in (("envs_per_actor", 1), ("fragment_steps", 32), ("update_agent_steps", 256),
                 ("epochs", 2), ("minibatches", 4)):
        if getattr(a, k) is None:
            setattr(a, k, v)
    common = ["--fragment-steps", str(a.fragment_steps),
              "--update-agent-steps", str(a.update_agent_steps),
              "--total-steps", str(a.total_steps), "--checkpoint-every", "1000",
              "--set", f"ppo.epochs={a.epochs}", "--set", f"ppo.minibatches={a.minibatches}"]
    workdir = Path(tempfile.mkdtemp(prefix="e2e_bench_"))
    try:
        ray = run("ray", ["--actors", "2", "--envs-per-actor", str(a.envs_per_actor), *common],
                  workdir)
        serial = run("serial", ["--actors", "0", "--envs-per-actor",
                                str(2 * a.envs_per_actor), *common], workdir)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    ratio = ray["steady"] / serial["steady"]
    for tag, r in (("ray x2", ray), ("serial", serial)):
        print(f"{tag:>7}: {r['steady']:.0f} agent-steps/s steady ({r['updates']} updates, "
              f"{r['wall_s']:.1f} s); actors: env step {r['env_s']:.1f} s (rendering "
              f"{r['render_s']:.1f} s), inference "
              f"{r['inference_s']:.1f} s; learner: update {r['update_s']:.1f} s, waiting "
              f"{r['wait_s']:.1f} s, decode+publish {r['transfer_s']:.2f} s; "
              f"{r['bytes_per_step']:.0f} B/agent-step; mean lag {r['lag']:.2f}")
    print(f"ratio ray/serial: {ratio:.2f}")
    if not a.no_append:
        append_row(
            "End-to-end training agent-steps/s (2 Ray actors vs serial loop)",
            ["setup", "ray agent-steps/s", "serial agent-steps/s", "ratio",
             "ray time s (env (render)/infer/update/wait/transfer)", "serial time s", "machine"],
            [f"{2 * a.envs_per_actor} envs x 4 robots, T={a.fragment_steps}, "
             f"update {a.update_agent_steps} x {a.epochs} epochs",
             f"{ray['steady']:.0f}", f"{serial['steady']:.0f}", f"{ratio:.2f}",
             breakdown(ray), breakdown(serial), machine()],
            ("python benchmarks/end_to_end.py " + " ".join(sys.argv[1:])).strip())


def breakdown(r: dict) -> str:
    return (f"env {r['env_s']:.1f} (render {r['render_s']:.1f}) / infer "
            f"{r['inference_s']:.1f} / update {r['update_s']:.1f} / wait {r['wait_s']:.1f} / "
            f"transfer {r['transfer_s']:.2f}")


def mean_run(runs: list[dict]) -> dict:
    """Pairs of runs -> one row: rates and seconds averaged (the first run's command)."""
    return {k: (sum(r[k] for r in runs) / len(runs) if isinstance(runs[0][k], int | float)
                else runs[0][k]) for k in runs[0]}


def compare_default(a: argparse.Namespace) -> None:
    """The default config against a baseline (the stacked network, or a 1-thread learner),
    both on 2 Ray actors, in ``--pairs`` interleaved pairs."""
    args = ["--actors", "2", "--total-steps", str(a.total_steps), "--checkpoint-every", "1000",
            "--set", "run.eval_every=0"]
    if a.scenario:
        args += ["--set", f"env.scenario={json.dumps(a.scenario)}"]
    for flag, v in (("--envs-per-actor", a.envs_per_actor), ("--fragment-steps",
                    a.fragment_steps), ("--update-agent-steps", a.update_agent_steps)):
        if v is not None:
            args += [flag, str(v)]
    for key, v in (("epochs", a.epochs), ("minibatches", a.minibatches)):
        if v is not None:
            args += ["--set", f"ppo.{key}={v}"]
    if a.baseline == "1-thread":
        return compare_threads(a, args)
    if a.baseline in ("malloc-off", "ref"):
        return compare_baseline(a, args)
    stacked_args = [*args, "--set", 'ppo.encoder="stacked"', "--set", "ppo.segment_steps=0",
                    "--set", 'rollout.inference="torch"']
    default, stacked = run_pairs(a.pairs, ("default", args), ("stacked", stacked_args))
    ratio = default["steady"] / stacked["steady"]
    for tag, r in (("default", default), ("stacked", stacked)):
        steps = r["agent_steps_actors"]
        print(f"{tag:>8}: {r['steady']:.0f} agent-steps/s steady ({r['updates']} updates, "
              f"{r['wall_s']:.1f} s); {breakdown(r)}; actor inference "
              f"{1e3 * r['inference_s'] / max(steps, 1):.3f} ms/agent-step")
    infer = ((stacked["inference_s"] / max(stacked["agent_steps_actors"], 1))
             / (default["inference_s"] / max(default["agent_steps_actors"], 1)))
    print(f"ratio default/stacked: {ratio:.2f} end to end, {infer:.2f} actor inference")
    if not a.no_append:
        append_row(
            "End-to-end: default network vs stacked (2 Ray actors, default config)",
            ["setup", "default agent-steps/s", "stacked agent-steps/s", "ratio",
             "infer ms/agent-step default / stacked (ratio)",
             "default time s (env (render)/infer/update/wait/transfer)", "stacked time s",
             "machine"],
            [f"{a.total_steps} agent-steps", f"{default['steady']:.0f}",
             f"{stacked['steady']:.0f}", f"{ratio:.2f}",
             f"{1e3 * default['inference_s'] / default['agent_steps_actors']:.3f} / "
             f"{1e3 * stacked['inference_s'] / stacked['agent_steps_actors']:.3f} "
             f"({infer:.2f})", breakdown(default), breakdown(stacked), machine()],
            ("python benchmarks/end_to_end.py " + " ".join(sys.argv[1:])).strip())


def run_pairs(pairs: int, a: tuple[str, list[str]], b: tuple[str, list[str]],
              b_root: Path = ROOT, b_env: dict[str, str] | None = None,
              each: list | None = None) -> tuple[dict, dict]:
    """``pairs`` interleaved runs of ``a`` and ``b`` (tag, args; ``b`` from the checkout
    ``b_root`` with ``b_env``); their mean rows. ``each`` receives every pair's two rows."""
    workdir = Path(tempfile.mkdtemp(prefix="e2e_bench_"))
    ra, rb = [], []
    try:
        for i in range(pairs):
            ra.append(run(f"{a[0]}{i}", a[1], workdir))
            rb.append(run(f"{b[0]}{i}", b[1], workdir, b_root, b_env))
            print(f"pair {i + 1}/{pairs}: {a[0]} {ra[-1]['steady']:.0f}, {b[0]} "
                  f"{rb[-1]['steady']:.0f} agent-steps/s", file=sys.stderr, flush=True)
            if each is not None:
                each.append((ra[-1], rb[-1]))
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    return mean_run(ra), mean_run(rb)


def each(pairs: list, side: int) -> str:
    return ", ".join(f"{p[side]['steady']:.0f}" for p in pairs)


def compare_baseline(a: argparse.Namespace, args: list[str]) -> None:
    """The default config against the same config with the allocator settings off
    (``malloc-off``) or against the commit ``--ref`` (``ref``: e.g. the one before a change),
    in ``--pairs`` interleaved pairs; each pair's rates are printed and recorded."""
    pairs: list = []
    if a.baseline == "malloc-off":
        tag, root, env = "malloc-off", ROOT, {"DEPTHSWARM_MALLOC": "off"}
        default, base = run_pairs(a.pairs, ("default", args), (tag, args), root, env, pairs)
    else:
        with commit_worktree(a.ref) as (tag, root):
            default, base = run_pairs(a.pairs, ("default", args), (tag, args), root, None,
                                      pairs)
    ratio = default["steady"] / base["steady"]
    for name, r in (("default", default), (tag, base)):
        print(f"{name:>10}: {r['steady']:.0f} agent-steps/s steady ({r['updates']:.0f} updates, "
              f"{r['wall_s']:.1f} s); {breakdown(r)}; learner system CPU "
              f"{100 * r['learner_sys_frac']:.1f} %, page faults/update "
              f"{r['faults_per_update']:.0f}")
    print(f"ratio default/{tag}: {ratio:.2f} (mean of {a.pairs} interleaved pairs)")
    if not a.no_append:
        append_row(
            f"End-to-end: default vs {a.baseline} (2 Ray actors, default config)",
            ["setup", "baseline", "default agent-steps/s (each pair)",
             "baseline agent-steps/s (each pair)", "ratio of means",
             "learner system CPU % / page faults per update, default",
             "default time s (env (render)/infer/update/wait/transfer)", "machine"],
            [f"{a.total_steps} agent-steps x {a.pairs} pairs, "
             f"{a.scenario or 'the config scenario'}", tag,
             f"{default['steady']:.0f} ({each(pairs, 0)})",
             f"{base['steady']:.0f} ({each(pairs, 1)})",
             f"{ratio:.2f}",
             f"{100 * default['learner_sys_frac']:.1f} / {default['faults_per_update']:.0f}",
             breakdown(default), machine()],
            ("python benchmarks/end_to_end.py " + " ".join(sys.argv[1:])).strip())


def compare_threads(a: argparse.Namespace, args: list[str]) -> None:
    """The default learner's torch threads against one thread, both beside 2 actors."""
    default, one = run_pairs(a.pairs, ("default", args),
                             ("one", [*args, "--set", "run.learner_threads=1"]))
    ratio = default["steady"] / one["steady"]
    for tag, r in (("default", default), ("1 thread", one)):
        print(f"{tag:>8}: {r['steady']:.0f} agent-steps/s steady ({r['updates']:.0f} updates, "
              f"{r['wall_s']:.1f} s); {breakdown(r)}")
    print(f"ratio default/1-thread: {ratio:.2f} (mean of {a.pairs} interleaved pairs)")
    if not a.no_append:
        append_row(
            "End-to-end: learner threads, default vs 1 (2 Ray actors, default config)",
            ["setup", "default agent-steps/s", "1-thread agent-steps/s", "ratio",
             "default time s (env (render)/infer/update/wait/transfer)", "1-thread time s",
             "machine"],
            [f"{a.total_steps} agent-steps x {a.pairs} pairs, "
             f"{a.scenario or 'the config scenario'}", f"{default['steady']:.0f}",
             f"{one['steady']:.0f}", f"{ratio:.2f}", breakdown(default), breakdown(one),
             machine()],
            ("python benchmarks/end_to_end.py " + " ".join(sys.argv[1:])).strip())


if __name__ == "__main__":
    main()
