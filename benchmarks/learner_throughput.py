"""Learner samples/s of one PPO update on CPU: the default network against the stacked one
(``--baseline stacked``, the default), or against the same update on one thread.

The batches are real: one fragment is collected from a real in-process ``RolloutWorker`` and
copied until the update holds ``--samples`` rows (each copy is an independent, valid batch;
the content does not change the cost of the update). The update is the default preset's
(minibatches of ``samples / 8``, GAE, clipping, Adam), with ``--epochs`` epochs so the run
stays short; samples/s counts sample passes (rows x epochs) per wall-clock second, best of
``--repeats``.

- ``--baseline stacked``: the same update with ``ppo.encoder = "stacked"`` and random-row
  minibatches (``segment_steps = 0``): release 2's network, so the ratio is what the
  per-frame encoder and segment minibatches buy.
- ``--baseline 1-thread``: the identical update with ``torch.set_num_threads(1)``, so the
  ratio is what the learner's intra-op threads buy on this machine.
- ``--baseline plain-conv``: the identical update with the per-frame encoder's first layer
  trained as the plain ``Conv2d`` instead of its space-to-depth form
  (``actors.policy.SpaceToDepthConv2d``): what that rewrite buys on this CPU.
- ``--baseline memory``: the same update with the recurrent core (``ppo.memory = 128``, the
  ``memory`` preset; its batches come from a worker with that net, so rows carry
  ``memory_in``): the ratio is what the core's truncated BPTT costs.

    python benchmarks/learner_throughput.py [--samples 4096] [--epochs 1] [--no-append]
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

# isort: off
import envsim  # noqa: E402  (first: sets MUJOCO_GL before mujoco is imported)
import torch  # noqa: E402
from _report import append_row, machine  # noqa: E402
from actors import RolloutWorker, TrajectoryBatch  # noqa: E402
from learner import config as C  # noqa: E402
from learner.learner import Learner  # noqa: E402
# isort: on


def make_batches(samples: int, fragment_steps: int, ppo: C.PPOConfig | None = None) -> list:
    threads = torch.get_num_threads()
    w = RolloutWorker(0, None, "square", n_envs=2, fragment_steps=fragment_steps, seed=0,
                      policy_config=None if ppo is None else C.policy_options(ppo))
    torch.set_num_threads(threads)  # the worker pins the process to one thread
    try:
        b = TrajectoryBatch.from_bytes(w.collect_bytes())
    finally:
        w.close()
    out = []
    while sum(x.n_rows for x in out) < samples:
        out.append(copy.deepcopy(b))
    return out


def rate(batches: list, ppo: C.PPOConfig, threads: int, repeats: int,
         plain_conv: bool = False) -> float:
    torch.set_num_threads(threads)
    learner = Learner(envsim.CameraConfig().spec, ppo, seed=0)
    if plain_conv:  # the same parameters (and optimiser), trained as an ordinary Conv2d
        learner.net.conv[0].__class__ = torch.nn.Conv2d
    learner.train(batches[:1])  # warm-up: allocator, kernels
    best = 0.0
    for _ in range(repeats):
        t = time.perf_counter()
        m = learner.train(batches)
        dt = time.perf_counter() - t
        best = max(best, m["learner/samples"] * m["policy/epochs_run"] / dt)
    return best


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--baseline", choices=("stacked", "1-thread", "plain-conv", "memory"),
                   default="stacked")
    p.add_argument("--samples", type=int, default=4096, help="rows per update")
    p.add_argument("--fragment-steps", type=int, default=128,
                   help="steps per copied fragment (the default config's)")
    p.add_argument("--epochs", type=int, default=1, help="epochs per update")
    p.add_argument("--repeats", type=int, default=2, help="updates timed; the best counts")
    p.add_argument("--threads", type=int, default=torch.get_num_threads(),
                   help="learner threads of the measured run")
    p.add_argument("--no-append", action="store_true", help="do not write BENCHMARKS.md")
    args = p.parse_args()

    batches = make_batches(args.samples, args.fragment_steps)
    n = sum(b.n_rows for b in batches)
    ppo = replace(C.default().ppo, epochs=args.epochs, update_agent_steps=n)
    fast = rate(batches, ppo, args.threads, args.repeats)
    if args.baseline == "stacked":
        base = rate(batches, replace(ppo, encoder="stacked", segment_steps=0), args.threads,
                    args.repeats)
    elif args.baseline == "plain-conv":
        base = rate(batches, ppo, args.threads, args.repeats, plain_conv=True)
    elif args.baseline == "memory":
        core = replace(ppo, memory=C.preset("memory").ppo.memory)
        base = rate(make_batches(n, args.fragment_steps, core), core, args.threads,
                    args.repeats)
    else:
        base = rate(batches, ppo, 1, args.repeats)
    ratio = fast / base
    what = {"stacked": "the stacked network", "1-thread": "1 thread",
            "plain-conv": "the plain first convolution",
            "memory": "the recurrent core"}[args.baseline]
    print(f"learner update, {n} samples x {args.epochs} epoch(s), minibatch "
          f"{n // ppo.minibatches}: {fast:.0f} samples/s ({ppo.encoder}, segments "
          f"{ppo.segment_steps}, {args.threads} threads), {base:.0f} samples/s with {what}; "
          f"ratio {ratio:.2f}")
    if not args.no_append:
        cmd = "python benchmarks/learner_throughput.py " + " ".join(sys.argv[1:])
        # section title and the two rate columns, per baseline
        title, cols = {
            "stacked": ("Learner samples/s: default network vs stacked (PPO update, CPU)",
                        ["default samples/s", "stacked samples/s"]),
            "plain-conv": ("First convolution: space-to-depth vs plain (PPO update, CPU)",
                           ["space-to-depth samples/s", "plain samples/s"]),
            "1-thread": ("Learner samples/s (default PPO update, CPU)",
                         ["samples/s", "1-thread samples/s"]),
            "memory": ("Learner samples/s: default network vs the recurrent core (CPU)",
                       ["default samples/s", "memory = 128 samples/s"]),
        }[args.baseline]
        append_row(
            title, ["samples x epochs", "minibatch", "threads", *cols, "ratio", "machine"],
            [f"{n} x {args.epochs}", str(n // ppo.minibatches), str(args.threads),
             f"{fast:.0f}", f"{base:.0f}", f"{ratio:.2f}", machine()],
            cmd.strip())


if __name__ == "__main__":
    main()
