"""Memory churn of the PPO update: samples/s, CPU split and page faults per update, the
default against ``DEPTHSWARM_MALLOC=off`` (``--baseline malloc-off``) or against a commit
(``--baseline ref --ref REV``, run from a temporary git worktree with the same Python).

Each variant runs in its own process (glibc's settings are per process): one fragment of the
default preset's camera rig is collected from a real in-process ``RolloutWorker`` and decoded
again and again until the update holds ``--samples`` rows; the learner is restored to the same
state before every update, so each update does the same work. The numbers are the means over
the last half of ``--updates`` updates (the first ones grow the heap), from ``getrusage``
(user and system CPU, minor + major page faults) and ``/proc/self/statm`` (resident memory).
``--rounds`` interleaves the variants (A B A B ...), since a shared machine's speed drifts.

    python benchmarks/memory_churn.py [--baseline malloc-off] [--updates 16] [--rounds 2]
    python benchmarks/memory_churn.py --baseline ref --ref HEAD~1 --no-append
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import append_row, commit_worktree, machine  # noqa: E402

# What the child process runs (``ROOT`` on its path: this checkout or the baseline worktree).
CHILD = r"""
import copy, json, os, resource, sys, time
try:
    from actors.memory import tune_allocator
    tune_allocator()
except ImportError:  # a commit before actors.memory: glibc as it is
    pass
import envsim, torch
from actors import RolloutWorker, TrajectoryBatch
from learner import config as C
from learner.learner import Learner

samples, updates = int(sys.argv[1]), int(sys.argv[2])
cfg = C.default()
env_cfg, _ = C.build_env(cfg.env)
threads = torch.get_num_threads()
w = RolloutWorker(0, env_cfg, "square", n_envs=2, fragment_steps=128, seed=0,
                  policy_config=C.policy_options(cfg.ppo))
torch.set_num_threads(threads)  # the worker pins its process to one thread
raw = w.collect_bytes()
w.close()
batches = []
while sum(b.n_rows for b in batches) < samples:
    batches.append(TrajectoryBatch.from_bytes(raw))
learner = Learner(env_cfg.camera.spec, cfg.ppo, seed=0)
learner.train(batches[:1])
state = copy.deepcopy(learner.state_dict())
rows = []
for i in range(updates):
    learner.load_state_dict(state)
    # a run's updates differ a little in size (whole fragments, some with context frames):
    # every third update drops one and the next one adds it back
    part = batches[:-1] if i % 3 == 1 else batches + batches[:1] if i % 3 == 2 else batches
    r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
    m = learner.train(part)
    r1, t1 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
    rows.append({"wall_s": t1 - t0, "user_s": r1.ru_utime - r0.ru_utime,
                 "sys_s": r1.ru_stime - r0.ru_stime,
                 "faults": (r1.ru_minflt + r1.ru_majflt) - (r0.ru_minflt + r0.ru_majflt),
                 "samples": m["learner/samples"] * m["policy/epochs_run"],
                 "loss": m["losses/total"]})
with open("/proc/self/statm") as f:
    rss = int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
print(json.dumps({"rows": rows, "rss_mb": rss, "threads": threads}))
"""


def measure(root: Path, env_extra: dict[str, str], samples: int, updates: int) -> dict:
    env = {**os.environ, "PYTHONPATH": str(root), **env_extra}
    out = subprocess.run([sys.executable, "-c", CHILD, str(samples), str(updates)], cwd=root,
                         env=env, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"measurement failed in {root}:\n{out.stderr[-4000:]}")
    res = json.loads(out.stdout.strip().splitlines()[-1])
    rows = res["rows"][len(res["rows"]) // 2:]
    mean = {k: sum(r[k] for r in rows) / len(rows) for k in rows[0]}
    return {"samples_per_s": sum(r["samples"] for r in rows) / sum(r["wall_s"] for r in rows),
            "user_s": mean["user_s"], "sys_s": mean["sys_s"], "faults": mean["faults"],
            "rss_mb": res["rss_mb"], "threads": res["threads"]}


def average(runs: list[dict]) -> dict:
    return {k: sum(r[k] for r in runs) / len(runs) for k in runs[0]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--baseline", choices=("malloc-off", "ref"), default="malloc-off")
    p.add_argument("--ref", default="HEAD", help="the baseline commit of --baseline ref")
    p.add_argument("--samples", type=int, default=4096, help="rows per update (the default's)")
    p.add_argument("--updates", type=int, default=16, help="updates per process")
    p.add_argument("--rounds", type=int, default=2, help="interleaved rounds of the variants")
    p.add_argument("--no-append", action="store_true", help="do not write BENCHMARKS.md")
    a = p.parse_args()
    with contextlib.ExitStack() as stack:
        if a.baseline == "malloc-off":
            tag, base_root, base_env = ("DEPTHSWARM_MALLOC=off", ROOT,
                                        {"DEPTHSWARM_MALLOC": "off"})
        else:
            tag, base_root = stack.enter_context(commit_worktree(a.ref))
            base_env = {}
        new, base = [], []
        for i in range(a.rounds):
            new.append(measure(ROOT, {}, a.samples, a.updates))
            base.append(measure(base_root, base_env, a.samples, a.updates))
            print(f"round {i + 1}/{a.rounds}: default {new[-1]['samples_per_s']:.0f}, {tag} "
                  f"{base[-1]['samples_per_s']:.0f} samples/s", file=sys.stderr, flush=True)
    n, b = average(new), average(base)
    ratio = n["samples_per_s"] / b["samples_per_s"]
    for name, r in (("default", n), (tag, b)):
        total = r["user_s"] + r["sys_s"]
        print(f"{name:>22}: {r['samples_per_s']:.0f} samples/s; per update user "
              f"{r['user_s']:.2f} s, system {r['sys_s']:.2f} s ({100 * r['sys_s'] / total:.1f} "
              f"%), {r['faults']:.0f} page faults; resident {r['rss_mb']:.0f} MiB")
    print(f"ratio default/{tag}: {ratio:.2f} ({a.rounds} interleaved rounds)")
    if not a.no_append:
        def cell(r: dict) -> str:
            frac = 100 * r["sys_s"] / (r["user_s"] + r["sys_s"])
            return (f"{r['samples_per_s']:.0f} / {frac:.1f} % / {r['faults']:.0f} / "
                    f"{r['rss_mb']:.0f}")

        append_row(
            "Memory churn of the PPO update (learner, CPU)",
            ["samples x updates x rounds", "baseline", "threads",
             "default: samples/s / system CPU / faults per update / RSS MiB",
             "baseline: samples/s / system CPU / faults per update / RSS MiB", "ratio",
             "machine"],
            [f"{a.samples} x {a.updates} x {a.rounds}", tag, str(n["threads"]), cell(n),
             cell(b), f"{ratio:.2f}", machine()],
            ("python benchmarks/memory_churn.py " + " ".join(sys.argv[1:])).strip())


if __name__ == "__main__":
    main()
