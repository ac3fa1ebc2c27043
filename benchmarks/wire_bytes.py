"""Bytes per agent-step on the wire: the TrajectoryBatch format vs a naive float32 history.

Runs a real RolloutWorker (default: 4 envs x 4 robots, 128-step fragments, the untrained
policy), encodes every fragment with ``TrajectoryBatch.to_bytes()`` and divides by the number
of agent-steps. The first fragment carries no context frames (every episode starts in it), so
the steady-state figure is the mean over the fragments after the first.

The baseline is the same batch with each row's full ``history``-frame depth as float32 metres
(and the same for bootstrap observations, no context frames needed): every non-depth field is
kept, so the ratio isolates the depth encoding. It is computed from the encoded batch's sizes
rather than encoded (a 2048-row naive batch is ~420 MB).

    python benchmarks/wire_bytes.py [--fragments 4] [--envs 4] [--steps 128]

Prints the figures and appends a row to BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "benchmarks")]

from _report import append_row, machine  # noqa: E402

from actors import RolloutWorker, TrajectoryBatch  # noqa: E402

SECTION = "Bytes per agent-step on the wire"
HEADER = ["machine", "envs x robots", "T", "fragments", "bytes/agent-step (steady)",
          "first fragment", "naive float32 history", "ratio", "command"]
LIMIT_BYTES = 12 * 1024


def naive_bytes(b: TrajectoryBatch, wire_len: int) -> int:
    """The encoded size with float32 full-history depth instead of uint16 newest frames."""
    frame_f32 = b.history * b.height * b.width * 4
    depth_now = b.depth_mm.nbytes + b.context_mm.nbytes + b.boot_depth_mm.nbytes
    return wire_len - depth_now + (b.n_rows + len(b.boot_row)) * frame_f32


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--fragments", type=int, default=4, help="fragments to collect (>= 2)")
    p.add_argument("--envs", type=int, default=4, help="envs per worker")
    p.add_argument("--steps", type=int, default=128, help="fragment_steps T")
    p.add_argument("--scenario", default="square")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-append", action="store_true", help="print only")
    args = p.parse_args(argv)
    if args.fragments < 2:
        p.error("--fragments must be >= 2 (the first fragment has no context frames)")

    w = RolloutWorker(0, None, args.scenario, n_envs=args.envs, fragment_steps=args.steps,
                      seed=args.seed)
    per_step, naive_per_step, contexts = [], [], []
    try:
        for i in range(args.fragments):
            b = w.collect()
            raw = b.to_bytes()
            TrajectoryBatch.from_bytes(raw)  # what the learner does; must pass
            per_step.append(len(raw) / b.n_rows)
            naive_per_step.append(naive_bytes(b, len(raw)) / b.n_rows)
            contexts.append(len(b.context_slot))
            print(f"fragment {i}: {b.n_rows} agent-steps, {len(raw)} bytes, "
                  f"{per_step[-1]:.0f} B/agent-step, {contexts[-1]} contexts, "
                  f"{len(b.boot_row)} boots, {len(b.ep_return)} episodes")
    finally:
        w.close()
    steady = float(np.mean(per_step[1:]))
    naive = float(np.mean(naive_per_step[1:]))
    ratio = naive / steady
    robots = w.n_agents
    print(f"steady state: {steady:.0f} B/agent-step (first fragment {per_step[0]:.0f}); "
          f"naive float32 history {naive:.0f} B/agent-step; ratio {ratio:.1f}x")
    print(f"limit {LIMIT_BYTES} B/agent-step: {'OK' if steady <= LIMIT_BYTES else 'OVER'}")
    if not args.no_append:
        cmd = ("python benchmarks/wire_bytes.py " + " ".join(argv or sys.argv[1:])).strip()
        row = [machine(), f"{args.envs} x {robots}", str(args.steps), str(args.fragments),
               f"{steady:.0f}", f"{per_step[0]:.0f}", f"{naive:.0f}", f"{ratio:.1f}x",
               f"`{cmd}`"]
        append_row(SECTION, HEADER, row, "python benchmarks/wire_bytes.py")
        print("appended to BENCHMARKS.md")
    return 0 if steady <= LIMIT_BYTES else 1


if __name__ == "__main__":
    raise SystemExit(main())
