"""Actor-side policy inference per agent-step: the default (per-frame) network against the
stacked one, each in a real ``RolloutWorker`` on one torch thread, as a Ray actor runs it.

Each worker collects ``--fragments`` fragments of ``--fragment-steps`` steps in ``--envs``
envs of ``--scenario``; the worker's own timers split env stepping (physics + rendering) from
policy inference (everything between the observation and the action: depth conversion, the
per-frame cache, the forward pass, sampling). Both workers see the same episodes (same seed).
The per-frame worker also re-encodes its robots' histories at each fragment start, as it does
after every weight update, so that cost is in its number. The ratio is stacked / default.

Both networks act through the worker's inference path (``actors.acting.ActingNet``);
``--also-module`` measures them a second time acting through the ``nn.Module`` itself (the
path before ActingNet) for the same episodes, so the row shows what that path is worth.

``--trained`` gives each network a trained generalist's weights (``policies/default.pt``,
per-frame, and ``policies/generalist_v2.pt``, stacked) so robots live as long as they do in
training; with random weights robots die within a few steps and calls carry few robots.
The row reports the robots per forward call, which is what the ratio depends on.

    python benchmarks/actor_inference.py [--scenario circle --n-robots 8] [--also-module]
    python benchmarks/actor_inference.py --scenario generalist --trained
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


ROOT = Path(__file__).resolve().parent.parent
TRAINED = {"per_frame": ROOT / "policies" / "default.pt",
           "stacked": ROOT / "policies" / "generalist_v2.pt"}


def infer_ms(encoder: str, args: argparse.Namespace,
             module: bool = False) -> tuple[float, float, float]:
    """(inference ms per agent-step, env ms per agent-step, robots per forward call) of one
    worker; ``module``: act through the PolicyNet module instead of the worker's ActingNet."""
    ppo = C.default().ppo
    options = {**C.policy_options(ppo), "encoder": encoder}
    kwargs = {"n_robots": args.n_robots} if args.n_robots else {}
    w = RolloutWorker(0, None, args.scenario, n_envs=args.envs,
                      fragment_steps=args.fragment_steps, seed=0, policy_config=options,
                      scenario_kwargs=kwargs)
    if args.trained:
        from actors import state_dict_to_numpy
        from learner.evaluate import load_policy
        net = load_policy(TRAINED[encoder]).net
        if net.encoder != encoder:
            raise SystemExit(f"{TRAINED[encoder]} holds a {net.encoder} net, not {encoder}")
        w.set_weights(state_dict_to_numpy(net), 0)
    if module:  # the same API; the worker's inference view swapped for the module itself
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
                   help="trained generalist weights for both networks (policies/)")
    p.add_argument("--also-module", action="store_true",
                   help="also measure both networks acting through the nn.Module")
    p.add_argument("--no-append", action="store_true")
    args = p.parse_args()
    default, env_d, per_call = infer_ms("per_frame", args)
    stacked, env_s, per_call_s = infer_ms("stacked", args)
    ratio = stacked / default
    what = f"{args.scenario}" + (f" ({args.n_robots} robots)" if args.n_robots else "") + (
        ", trained weights" if args.trained else "")
    print(f"{what}, {args.envs} envs x T={args.fragment_steps}: inference "
          f"{default:.3f} ms/agent-step (per_frame) vs {stacked:.3f} (stacked): {ratio:.2f}x; "
          f"env {env_d:.2f} / {env_s:.2f} ms/agent-step; robots per call {per_call:.1f} / "
          f"{per_call_s:.1f}")
    if args.also_module:
        mod_d, _, _ = infer_ms("per_frame", args, module=True)
        mod_s, _, _ = infer_ms("stacked", args, module=True)
        print(f"  through the nn.Module: {mod_d:.3f} (per_frame) vs {mod_s:.3f} (stacked): "
              f"{mod_s / mod_d:.2f}x; ActingNet is {mod_d / default:.2f}x (per_frame) and "
              f"{mod_s / stacked:.2f}x (stacked) faster; stacked module / default ActingNet "
              f"{mod_s / default:.2f}x")
    if not args.no_append:
        append_row(
            "Actor inference per agent-step in a worker: default vs stacked, both through "
            "ActingNet (1 thread)",
            ["scene", "envs x T", "robots per call", "default ms", "stacked ms", "ratio",
             "env ms (for scale)", "machine"],
            [what, f"{args.envs} x {args.fragment_steps}", f"{per_call:.1f}", f"{default:.3f}",
             f"{stacked:.3f}", f"{ratio:.2f}", f"{env_d:.2f}", machine()],
            ("python benchmarks/actor_inference.py " + " ".join(sys.argv[1:])).strip())


if __name__ == "__main__":
    main()
