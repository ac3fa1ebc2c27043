"""End-to-end training agent-steps/s: 2 Ray actors against a serial single-process loop.

Both runs go through the real CLI (``python -m learner.main``) with the same envs in total,
the same fragments, update size, epochs and minibatches; only the collection differs:

- ``ray``: ``--actors 2`` (asynchronous; actors collect while the learner updates);
- ``serial``: ``--actors 0``, one in-process worker with all the envs, collect then update.

The rate is steady state: trained agent-steps between the first and the last update divided
by the wall time between them (Ray start-up and actor construction are left out). The
breakdown sums the actors' own timers (``actors.json``: env step = physics + depth rendering,
policy inference) and the learner's (``metrics.jsonl``: PPO update, waiting for batches,
decoding and weight publishing = transfer).

    python benchmarks/end_to_end.py [--total-steps 1536] [--no-append]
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

from _report import append_row, machine  # noqa: E402


def run(tag: str, args: list[str], workdir: Path) -> dict:
    run_dir = workdir / tag
    cmd = [sys.executable, "-m", "learner.main", *args, "--run-dir", str(run_dir), "--quiet"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"{tag} run failed:\n{out.stdout[-2000:]}\n{out.stderr[-4000:]}")
    rows = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]
    actors = json.loads((run_dir / "actors.json").read_text())["actors"]
    first, last = rows[0], rows[-1]
    steady = (last["agent_steps"] - first["agent_steps"]) / (last["wall_s"] - first["wall_s"])
    stats = [a["stats"] for a in actors]
    return {
        "steady": steady,
        "updates": len(rows),
        "wall_s": last["wall_s"],
        "env_s": sum(s["env_s"] for s in stats),
        "render_s": sum(s.get("render_s", 0.0) for s in stats),
        "inference_s": sum(s["inference_s"] for s in stats),
        "collect_s": sum(s["collect_s"] for s in stats),
        "update_s": last["time/update_s"],
        "wait_s": last["time/wait_s"],
        "transfer_s": last["time/decode_s"] + last["time/publish_s"],
        "bytes_per_step": last["batch_bytes_per_agent_step"],
        "lag": sum(r["policy_lag_mean"] for r in rows) / len(rows),
        "cmd": " ".join(["python -m learner.main", *args]),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs-per-actor", type=int, default=1)
    p.add_argument("--fragment-steps", type=int, default=32)
    p.add_argument("--update-agent-steps", type=int, default=256)
    p.add_argument("--total-steps", type=int, default=1536)
    p.add_argument("--epochs", type=int, default=2)
    p.add_argument("--minibatches", type=int, default=4)
    p.add_argument("--no-append", action="store_true", help="do not write BENCHMARKS.md")
    a = p.parse_args()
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
        def breakdown(r: dict) -> str:
            return (f"env {r['env_s']:.1f} (render {r['render_s']:.1f}) / infer "
                    f"{r['inference_s']:.1f} / update "
                    f"{r['update_s']:.1f} / wait {r['wait_s']:.1f} / transfer "
                    f"{r['transfer_s']:.2f}")

        append_row(
            "End-to-end training agent-steps/s (2 Ray actors vs serial loop)",
            ["setup", "ray agent-steps/s", "serial agent-steps/s", "ratio",
             "ray time s (env (render)/infer/update/wait/transfer)", "serial time s", "machine"],
            [f"{2 * a.envs_per_actor} envs x 4 robots, T={a.fragment_steps}, "
             f"update {a.update_agent_steps} x {a.epochs} epochs",
             f"{ray['steady']:.0f}", f"{serial['steady']:.0f}", f"{ratio:.2f}",
             breakdown(ray), breakdown(serial), machine()],
            ("python benchmarks/end_to_end.py " + " ".join(sys.argv[1:])).strip())


if __name__ == "__main__":
    main()
