"""Actor-side policy inference per agent-step: the default (per-frame) network against the
stacked one, each in a real ``RolloutWorker`` on one torch thread, as a Ray actor runs it.

Each worker collects ``--fragments`` fragments of ``--fragment-steps`` steps in ``--envs``
envs of ``--scenario``; the worker's own timers split env stepping (physics + rendering) from
policy inference (everything between the observation and the action: depth conversion, the
per-frame cache, the forward pass, sampling). Both workers see the same episodes (same seed).
The per-frame worker also re-encodes its robots' histories at each fragment start, as it does
after every weight update, so that cost is in its number. The ratio is stacked / default, of
the medians of ``--repeats`` interleaved measurements.

Both networks act through each of ``--backends`` in turn (``rollout.inference``: ``onnxruntime``,
the default, and ``torch``, the ``actors.acting.ActingNet`` path; ``module`` is the
``nn.Module`` itself, the path before ActingNet), for the same episodes. The ratio that the
row leads with is stacked / default on the first backend; every backend's pair is printed and
recorded, and ``stacked torch / default`` compares against the stacked network as the actors
ran it before onnxruntime.

``--trained`` gives each network a trained generalist's weights, both for the paper's 80x64
camera, which the worker here renders: ``policies/generalist_v4.pt`` (per-frame) and the
stacked checkpoint ``--stacked-policy`` names (no stacked release is kept in ``policies/``;
release 2's ``policies/generalist_v2.pt`` is at the commit CHANGELOG.md names), so robots live
as long as they do in training; with random weights robots die within a few steps and calls
carry few robots. The row reports the robots per forward call, which is what the ratio
depends on.

    python benchmarks/actor_inference.py [--scenario circle --n-robots 8]
    python benchmarks/actor_inference.py --backends onnxruntime,torch,module
    python benchmarks/actor_inference.py --scenario generalist --trained --stacked-policy V2.pt
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

# isort: off
import envsim  # noqa: E402,F401  (first: sets MUJOCO_GL before mujoco is imported)
from _report import append_row, machine  # noqa: E402
from actors import RolloutWorker  # noqa: E402
from learner import config as C  # noqa: E402
# isort: on


ROOT = Path(__file__).resolve().parent.parent
PER_FRAME_TRAINED = ROOT / "policies" / "generalist_v4.pt"


BACKENDS = ("onnxruntime", "torch", "module")


def infer_ms(encoder: str, args: argparse.Namespace,
             backend: str = "onnxruntime") -> tuple[float, float, float]:
    """(inference ms per agent-step, env ms per agent-step, robots per forward call) of one
    worker acting through ``backend`` (``module``: the PolicyNet module itself)."""
    ppo = C.default().ppo
    options = {**C.policy_options(ppo), "encoder": encoder}
    kwargs = {"n_robots": args.n_robots} if args.n_robots else {}
    w = RolloutWorker(0, None, args.scenario, n_envs=args.envs,
                      fragment_steps=args.fragment_steps, seed=0, policy_config=options,
                      scenario_kwargs=kwargs,
                      inference="torch" if backend == "module" else backend)
    if args.trained:
        from actors import state_dict_to_numpy
        from evaluation.core import load_policy
        path = PER_FRAME_TRAINED if encoder == "per_frame" else Path(args.stacked_policy)
        net = load_policy(path).net
        if net.encoder != encoder:
            raise SystemExit(f"{path} holds a {net.encoder} net, not {encoder}")
        w.set_weights(state_dict_to_numpy(net), 0)
    if backend == "module":  # the same API; the worker's inference view swapped for the module
        w._acting = w.policy
        if w._features is not None:
            w._features.net = w.policy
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
            1e3 * (after["env_s"] - before["env_s"]) / steps,
            steps / (args.fragments * args.fragment_steps))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="square")
    p.add_argument("--n-robots", type=int, default=None)
    p.add_argument("--envs", type=int, default=2, help="envs per worker (the default config)")
    p.add_argument("--fragment-steps", type=int, default=128)
    p.add_argument("--fragments", type=int, default=3)
    p.add_argument("--trained", action="store_true",
                   help="trained generalist weights for both networks (needs --stacked-policy)")
    p.add_argument("--stacked-policy", metavar="CHECKPOINT", default=None,
                   help="with --trained: a stacked network's checkpoint for the paper's camera")
    p.add_argument("--backends", default="onnxruntime,torch",
                   help=f"comma-separated, first one leads the row: {' | '.join(BACKENDS)}")
    p.add_argument("--repeats", type=int, default=3,
                   help="measure every pair this many times, interleaved; report medians")
    p.add_argument("--no-append", action="store_true")
    args = p.parse_args()
    if args.trained and not args.stacked_policy:
        p.error("--trained needs --stacked-policy CHECKPOINT (a stacked network, 80x64 camera)")
    backends = args.backends.split(",")
    bad = [b for b in backends if b not in BACKENDS]
    if bad or not backends:
        raise SystemExit(f"--backends {args.backends!r}; allowed: {' | '.join(BACKENDS)}")
    # --repeats rounds, each measuring every (backend, network) pair once, interleaved so that
    # a slow spell of this shared VM hits both networks; the medians are reported.
    runs: dict[tuple[str, str], list] = {}
    for _ in range(args.repeats):
        for b in backends:
            for enc in ("per_frame", "stacked"):
                runs.setdefault((b, enc), []).append(infer_ms(enc, args, b))
    res = {b: tuple(tuple(float(np.median(x)) for x in zip(*runs[(b, enc)], strict=True))
                    for enc in ("per_frame", "stacked")) for b in backends}
    (default, env_d, per_call), (stacked, env_s, per_call_s) = res[backends[0]]
    ratio = stacked / default
    what = f"{args.scenario}" + (f" ({args.n_robots} robots)" if args.n_robots else "") + (
        ", trained weights" if args.trained else "")
    print(f"{what}, {args.envs} envs x T={args.fragment_steps}, robots per call {per_call:.1f}"
          f" / {per_call_s:.1f}; env {env_d:.2f} / {env_s:.2f} ms/agent-step")
    for b, ((d, _, _), (st, _, _)) in res.items():
        print(f"  {b:12s} inference {d:.3f} ms/agent-step (per_frame) vs {st:.3f} (stacked): "
              f"{st / d:.2f}x")
    others = "; ".join(f"{b} {d:.3f} / {st:.3f} ({st / d:.2f}x)"
                       for b, ((d, _, _), (st, _, _)) in list(res.items())[1:]) or "-"
    vs_torch = (f"{res['torch'][1][0] / default:.2f}" if "torch" in res else "-")
    print(f"  stacked torch / default {backends[0]}: {vs_torch}x")
    if not args.no_append:
        append_row(
            "Actor inference per agent-step in a worker: default vs stacked, same backend "
            "(1 thread)",
            ["scene", "envs x T", "robots per call", "backend", "default ms", "stacked ms",
             "ratio", "other backends: default / stacked ms (ratio)",
             "stacked torch / default", "env ms (for scale)", "machine"],
            [what, f"{args.envs} x {args.fragment_steps}", f"{per_call:.1f}", backends[0],
             f"{default:.3f}", f"{stacked:.3f}", f"{ratio:.2f}", others, vs_torch,
             f"{env_d:.2f}", machine()],
            ("python benchmarks/actor_inference.py " + " ".join(sys.argv[1:])).strip())


if __name__ == "__main__":
    main()
