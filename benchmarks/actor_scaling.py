"""Actor scaling: aggregate agent-steps/s of A Ray rollout actors vs one actor.

Each actor is ``ray.remote(num_cpus=1)(RolloutWorker)`` on an embedded local Ray with
``num_cpus = max(A)``; every round asks every actor for one fragment (``collect_bytes``) and
waits for all of them, the way a synchronous learner does. The first round of each actor
count is a warm-up (GL context, first allocations) and is not timed. The ratio is the
aggregate rate with A actors over the rate with one, measured in the same run; with one core per
actor the ideal is A.

    python benchmarks/actor_scaling.py [--actors 1,2] [--envs 4] [--steps 32] [--rounds 3]

Prints the figures and appends a row per actor count to BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "benchmarks")]

from _report import append_row, machine  # noqa: E402

from actors import RolloutWorker, TrajectoryBatch  # noqa: E402

SECTION = "Actor scaling"
HEADER = ["machine", "actors", "envs x robots", "T", "rounds", "agent-steps/s", "ratio vs 1",
          "command"]


def measure(ray, n_actors: int, args) -> float:
    """Aggregate agent-steps/s over ``args.rounds`` timed rounds."""
    remote = ray.remote(num_cpus=1)(RolloutWorker)
    actors = [
        remote.remote(i, None, args.scenario, args.envs, args.steps, args.seed + i)
        for i in range(n_actors)
    ]
    try:
        ray.get([a.collect_bytes.remote() for a in actors])  # warm-up
        rows = 0
        t0 = time.perf_counter()
        for _ in range(args.rounds):
            for raw in ray.get([a.collect_bytes.remote() for a in actors]):
                rows += TrajectoryBatch.from_bytes(raw).n_rows
        return rows / (time.perf_counter() - t0)
    finally:
        for a in actors:
            ray.kill(a)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--actors", default="1,2", help="comma-separated actor counts (include 1)")
    p.add_argument("--envs", type=int, default=4, help="envs per actor")
    p.add_argument("--steps", type=int, default=32, help="fragment_steps T")
    p.add_argument("--rounds", type=int, default=3, help="timed rounds per actor count")
    p.add_argument("--scenario", default="square")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-append", action="store_true", help="print only")
    args = p.parse_args(argv)
    counts = sorted({int(x) for x in args.actors.split(",")})
    if counts[0] != 1:
        counts.insert(0, 1)

    import ray

    import envsim

    robots = envsim.build_scenario(args.scenario).n_robots
    ray.init(num_cpus=max(counts), include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": str(ROOT)}})
    results = {}
    try:
        for n in counts:
            rate = measure(ray, n, args)
            results[n] = rate
            print(f"{n} actor(s): {rate:.0f} agent-steps/s ({rate / results[1]:.2f}x of 1)")
    finally:
        ray.shutdown()
    if not args.no_append:
        cmd = ("python benchmarks/actor_scaling.py " + " ".join(argv or sys.argv[1:])).strip()
        for n, rate in results.items():
            row = [machine(), str(n), f"{args.envs} x {robots}", str(args.steps),
                   str(args.rounds), f"{rate:.0f}", f"{rate / results[1]:.2f}x", f"`{cmd}`"]
            append_row(SECTION, HEADER, row, "python benchmarks/actor_scaling.py")
        print("appended to BENCHMARKS.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
