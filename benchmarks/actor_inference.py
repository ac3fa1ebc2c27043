"""Actor-side policy inference per agent-step: the default (per-frame) network against the
stacked one, each in a real ``RolloutWorker`` on one torch thread, as a Ray actor runs it.

Each worker collects ``--fragments`` fragments of ``--fragment-steps`` steps in ``--envs``
envs of ``--scenario``; the worker's own timers split env stepping (physics + rendering) from
policy inference (everything between the observation and the action: depth conversion, the
per-frame cache, the forward pass, sampling). Both workers see the same episodes (same seed).
The per-frame worker also re-encodes its robots' histories at each fragment start, as it does
after every weight update, so that cost is in its number. The ratio is stacked / default.

    python benchmarks/actor_inference.py [--scenario circle --n-robots 8] [--no-append]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

# isort: off
import envsim  # noqa: E402,F401  (first: sets MUJOCO_GL before mujoco is imported)
from _report import append_row, machine  # noqa: E402
from actors import RolloutWorker  # noqa: E402
from learner import config as C  # noqa: E402
# isort: on


def infer_ms(encoder: str, args: argparse.Namespace) -> tuple[float, float]:
    """(inference ms per agent-step, env ms per agent-step) of one worker."""
    ppo = C.default().ppo
    options = {**C.policy_options(ppo), "encoder": encoder}
    kwargs = {"n_robots": args.n_robots} if args.n_robots else {}
    w = RolloutWorker(0, None, args.scenario, n_envs=args.envs,
                      fragment_steps=args.fragment_steps, seed=0, policy_config=options,
                      scenario_kwargs=kwargs)
    try:
        w.collect()  # warm-up (first resets, allocator)
        before = w.stats()
        for _ in range(args.fragments):
            w.collect()
        after = w.stats()
    finally:
        w.close()
    steps = after["agent_steps"] - before["agent_steps"]
    return (1e3 * (after["inference_s"] - before["inference_s"]) / steps,
            1e3 * (after["env_s"] - before["env_s"]) / steps)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="square")
    p.add_argument("--n-robots", type=int, default=None)
    p.add_argument("--envs", type=int, default=2, help="envs per worker (the default config)")
    p.add_argument("--fragment-steps", type=int, default=128)
    p.add_argument("--fragments", type=int, default=3)
    p.add_argument("--no-append", action="store_true")
    args = p.parse_args()
    default, env_d = infer_ms("per_frame", args)
    stacked, env_s = infer_ms("stacked", args)
    ratio = stacked / default
    what = f"{args.scenario}" + (f" ({args.n_robots} robots)" if args.n_robots else "")
    print(f"{what}, {args.envs} envs x T={args.fragment_steps}: inference "
          f"{default:.3f} ms/agent-step (per_frame) vs {stacked:.3f} (stacked): {ratio:.2f}x; "
          f"env {env_d:.2f} / {env_s:.2f} ms/agent-step")
    if not args.no_append:
        append_row(
            "Actor inference per agent-step: default network vs stacked (1 thread)",
            ["scene", "envs x T", "default ms", "stacked ms", "ratio", "env ms (for scale)",
             "machine"],
            [what, f"{args.envs} x {args.fragment_steps}", f"{default:.3f}", f"{stacked:.3f}",
             f"{ratio:.2f}", f"{env_d:.2f}", machine()],
            ("python benchmarks/actor_inference.py " + " ".join(sys.argv[1:])).strip())


if __name__ == "__main__":
    main()
