"""CPU tuning of the default PPO update, one change at a time against the default itself.

Every variant runs the same update (the default preset's PPO: per-frame encoder, segment
minibatches, ``--samples`` rows of real batches copied from one collected fragment, as in
``learner_throughput.py``) and reports samples/s (rows x epochs per second, best of
``--repeats``) and its ratio to the untouched default timed right before it:

- ``1 thread``: ``torch.set_num_threads(1)`` for the learner (the default uses torch's
  default, one per core);
- ``channels-last``: the net's conv weights in ``torch.channels_last`` memory format;
- ``oneDNN off``: ``torch.backends.mkldnn`` disabled (on by default in CPU builds);
- ``torch.compile``: the per-frame conv stack compiled (the compile time is reported apart,
  since a run pays it once);
- ``depth mm on device``: frames kept as integer millimetres in the learner's buffer and
  converted to metres per minibatch instead of once per update.

    python benchmarks/cpu_tuning.py [--samples 4096] [--no-append]
"""

from __future__ import annotations

import argparse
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
from learner import config as C  # noqa: E402
from learner.learner import Learner  # noqa: E402
from learner_throughput import make_batches  # noqa: E402
# isort: on


def rate(batches: list, ppo: C.PPOConfig, repeats: int, setup=None) -> tuple[float, float]:
    """(best samples/s, seconds of the first, warm-up update)."""
    learner = Learner(envsim.CameraConfig().spec, ppo, seed=0)
    if setup is not None:
        setup(learner)
    t = time.perf_counter()
    learner.train(batches[:1])  # warm-up: allocator, kernels, compilation
    first = time.perf_counter() - t
    best = 0.0
    for _ in range(repeats):
        t = time.perf_counter()
        m = learner.train(batches)
        best = max(best, m["learner/samples"] * m["policy/epochs_run"] /
                   (time.perf_counter() - t))
    return best, first


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--samples", type=int, default=4096)
    p.add_argument("--epochs", type=int, default=1)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--no-append", action="store_true")
    args = p.parse_args()
    threads = torch.get_num_threads()
    batches = make_batches(args.samples, 128)
    n = sum(b.n_rows for b in batches)
    ppo = replace(C.default().ppo, epochs=args.epochs, update_agent_steps=n)

    def threads_to(k):
        return lambda _learner: torch.set_num_threads(k)

    def channels_last(learner):
        learner.net.to(memory_format=torch.channels_last)

    def compiled(learner):
        learner.net.conv = torch.compile(learner.net.conv)

    def mm_on_device(learner):
        learner.depth_mm_on_device = True

    variants = [("1 thread", threads_to(1)), ("channels-last", channels_last),
                ("depth mm on device", mm_on_device), ("torch.compile (conv)", compiled)]
    # Each variant is timed right after its own baseline run, so a load that drifts on a shared
    # machine moves both; the ratio is variant / that baseline.
    rows = []
    for name, setup in variants:
        base, _ = rate(batches, ppo, args.repeats)
        r, first = rate(batches, ppo, args.repeats, setup)
        torch.set_num_threads(threads)
        rows.append((name, r, first, base))
    base, _ = rate(batches, ppo, args.repeats)
    with torch.backends.mkldnn.flags(enabled=False):
        r, first = rate(batches, ppo, args.repeats)
    rows.append(("oneDNN off", r, first, base))
    for name, r, first, base in rows:
        print(f"{name:>24}: {r:7.0f} samples/s  ratio {r / base:.2f}  "
              f"(first update {first:.1f} s)")
        if not args.no_append:
            append_row(
                "CPU tuning of the default PPO update (one change at a time)",
                ["samples x epochs", "variant", "samples/s", "default samples/s", "ratio",
                 "first update s", "machine"],
                [f"{n} x {args.epochs}", name, f"{r:.0f}", f"{base:.0f}", f"{r / base:.2f}",
                 f"{first:.1f}", machine()],
                ("python benchmarks/cpu_tuning.py " + " ".join(sys.argv[1:])).strip())


if __name__ == "__main__":
    main()
