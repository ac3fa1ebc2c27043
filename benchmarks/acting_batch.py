"""One acting call (a rollout step's forward + sampling) against the robots per call, for
both networks, through the ``nn.Module``, through ``actors.acting.ActingNet`` (the torch
backend) and through ``actors.acting.OrtActingNet`` (onnxruntime, the default backend).

A per-frame call is one new frame per robot through the frame encoder plus the fusion and
heads over cached features; a stacked call is the whole 10-frame history through the stacked
convs and heads. Each cell is the median of ``--calls`` calls on one torch thread (hot
caches: in a worker, rendering between calls evicts the weights, so its numbers are higher;
``actor_inference.py`` measures that). The ratios are stacked / per-frame on the same backend.

    python benchmarks/acting_batch.py [--batches 4,8,16,32] [--no-append]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

# isort: off
import envsim  # noqa: E402  (first: sets MUJOCO_GL before mujoco is imported)
import numpy as np  # noqa: E402
import torch  # noqa: E402
from _report import append_row, machine  # noqa: E402
from actors import PolicyConfig  # noqa: E402
from actors.acting import ActingNet, OrtActingNet  # noqa: E402
from learner import config as C  # noqa: E402
# isort: on


def median_ms(fn, calls: int) -> float:
    for _ in range(20):
        fn()
    ts = []
    for _ in range(calls):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return 1e3 * float(np.median(ts))


@torch.no_grad()
def time_call(b: int, spec, nets, g: torch.Generator, calls: int) -> dict[str, float]:
    """Median ms of one acting call at ``b`` robots for each network and path."""
    pf, apf, opf, st, ast, ost = nets
    depth = 0.5 + 4.0 * torch.rand(b, spec.history, spec.height, spec.width, generator=g)
    vel, goal = torch.rand(b, 2, generator=g), torch.rand(b, 2, generator=g)
    new = depth[:, -1].contiguous()
    feats = pf.encode_frames(depth.reshape(-1, spec.height, spec.width)).reshape(
        b, spec.history, -1)

    def per_frame(net):
        return lambda: (net.encode_frames(new),
                        net.act(None, vel, goal, generator=g, frame_features=feats))

    def stacked(net):
        return lambda: net.act(depth, vel, goal, generator=g)

    return {"per-frame module": median_ms(per_frame(pf), calls),
            "per-frame ActingNet": median_ms(per_frame(apf), calls),
            "per-frame onnxruntime": median_ms(per_frame(opf), calls),
            "stacked module": median_ms(stacked(st), calls),
            "stacked ActingNet": median_ms(stacked(ast), calls),
            "stacked onnxruntime": median_ms(stacked(ost), calls)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batches", default="4,8,16,32")
    p.add_argument("--calls", type=int, default=300)
    p.add_argument("--no-append", action="store_true")
    args = p.parse_args()
    torch.set_num_threads(1)
    spec = envsim.EnvConfig().camera.spec
    opts = C.policy_options(C.default().ppo)
    pf = PolicyConfig(**{**opts, "encoder": "per_frame"}).build(spec).eval()
    st = PolicyConfig(**{**opts, "encoder": "stacked"}).build(spec).eval()
    views = (pf, ActingNet(pf), OrtActingNet(pf), st, ActingNet(st), OrtActingNet(st))
    g = torch.Generator().manual_seed(0)
    for b in (int(x) for x in args.batches.split(",")):
        cells = time_call(b, spec, views, g, args.calls)
        ratio = cells["stacked ActingNet"] / cells["per-frame ActingNet"]
        ratio_ort = cells["stacked onnxruntime"] / cells["per-frame onnxruntime"]
        print(f"{b:3d} robots: " + ", ".join(f"{k} {v:.3f} ms" for k, v in cells.items())
              + f"; stacked / per-frame {ratio:.2f}x (ActingNet), {ratio_ort:.2f}x "
              "(onnxruntime)")
        if not args.no_append:
            append_row(
                "One acting call against robots per call, three backends (hot caches, "
                "1 thread)",
                ["robots", *(f"{k} ms" for k in cells), "stacked / per-frame (ActingNet)",
                 "stacked / per-frame (onnxruntime)", "machine"],
                [str(b), *(f"{v:.3f}" for v in cells.values()), f"{ratio:.2f}",
                 f"{ratio_ort:.2f}", machine()],
                ("python benchmarks/acting_batch.py " + " ".join(sys.argv[1:])).strip())


if __name__ == "__main__":
    main()
