"""One policy on one scenario: :func:`evaluate` and :func:`resolve_policy`.

A checkpoint brings its own settings: the camera and reward (its goal radius decides success)
come from the config saved in it, and the policy's ``learn_std`` / ``init_log_std`` from its
PPO section, so a policy runs with the camera it was trained with. The scenario defaults to
the one it was trained on; ``jitter`` (envsim's evaluation noise, +-0.3 m and +-0.2 rad) is
on by default for ``square`` and ``circle`` whatever the training used. Episode ``i`` is
seeded from ``(seed, i)``, so a baseline or a deterministic policy scores the same whatever
``envs`` is. The report's numbers are described in :mod:`evaluation.core`; the command line
is ``python -m evaluation`` (:mod:`evaluation.cli`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

import envsim
from actors import PolicyNet
from evaluation.baselines import CONTROLLERS
from evaluation.closed_loop import load_onnx_policy
from evaluation.core import (
    EvaluationError,
    Policy,
    build_report,
    check_net,
    eval_env_config,
    load_policy,
    resolve_scenario,
    run_episodes,
)
from evaluation.plots import write_plots

__all__ = ["evaluate", "resolve_policy"]


def resolve_policy(policy: Any) -> Policy:
    """``"straight"`` / ``"orca"``, a checkpoint path or run directory, an exported ``.onnx``
    policy (run through the robot runtime, :mod:`evaluation.closed_loop`), a ``PolicyNet``, a
    controller object (``reset(env)``, ``act(env)``) or a :class:`Policy`."""
    if isinstance(policy, Policy):
        return policy
    if isinstance(policy, str | Path) and str(policy).endswith(".onnx"):
        return load_onnx_policy(policy)
    if isinstance(policy, PolicyNet):
        return Policy("PolicyNet", net=policy)
    if hasattr(policy, "act") and hasattr(policy, "reset"):
        return Policy(getattr(policy, "name", type(policy).__name__), controller=lambda: policy)
    if isinstance(policy, str | Path):
        if str(policy) in CONTROLLERS:
            return Policy(str(policy), controller=CONTROLLERS[str(policy)])
        if Path(policy).exists():
            return load_policy(policy)
    raise EvaluationError(
        f"--policy {str(policy)!r} is neither a baseline ({' | '.join(CONTROLLERS)}) nor an "
        "existing checkpoint file (e.g. runs/<run>/checkpoints/latest.pt) or run directory")


def evaluate(policy: Any, scenario: Any = None, episodes: int = 100, *,
             n_robots: int | None = None, jitter: bool | None = None, max_steps: int = 1000,
             seed: int = 0, deterministic: bool = True, envs: int = 1,
             env_config: envsim.EnvConfig | None = None, plot_dir: str | Path | None = None,
             plot_episodes: int = 4, gif_episodes: int = 1,
             progress: Callable[[int, int], None] | None = None,
             goal_input: str | None = None) -> dict[str, Any]:
    """Run ``episodes`` episodes of ``policy`` on ``scenario`` and return the report dict.

    Args:
        policy: see :func:`resolve_policy` (a checkpoint brings its camera, reward and policy
            settings; for a bare ``PolicyNet`` or a controller they come from ``env_config``).
        scenario: see :func:`evaluation.core.resolve_scenario` (a fixed scene or a mix,
            which draws each episode's scene from the episode's seed); None = the
            checkpoint's training scenario, or ``square`` for anything else.
        episodes: how many episodes (each counts every robot that was in it once).
        n_robots, jitter: scenario generator options (circle/random, square/circle).
        max_steps: truncation; a robot still driving then times out.
        seed: seeds the episodes (episode ``i`` from ``(seed, i)``) and the action noise.
        deterministic: the learned policy acts with its means (else it samples).
        envs: envs stepped in lockstep; the learned policy runs one forward pass over every
            live robot of all of them.
        plot_dir: write ``trajectories.png`` (the first ``plot_episodes`` episodes) and
            ``episode_NNN.gif`` (the first ``gif_episodes``: top view beside robot_0's newest
            depth frame) there.
        progress: called as ``progress(done, episodes)`` after each episode.
        goal_input: ``"goal"`` or ``"waypoint"`` (see ``envsim.EnvConfig.goal_input``);
            None = the checkpoint's (or ``env_config``'s).
    """
    t0 = time.perf_counter()
    for flag, v, lo in (("--episodes", episodes, 1), ("--envs", envs, 1),
                        ("--max-steps", max_steps, 1)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < lo:
            raise EvaluationError(f"{flag} {v!r} is invalid; allowed: an integer >= {lo}")
    if max_steps > 1_000_000:
        raise EvaluationError(f"--max-steps {max_steps} is invalid; allowed: 1..1000000")
    pol = resolve_policy(policy)
    tc = pol.train_config
    if scenario is None:
        scenario = tc.env.scenario if tc is not None else "square"
        base_kwargs = dict(tc.env.scenario_kwargs) if tc is not None else None
    else:
        base_kwargs = None
    source = resolve_scenario(scenario, n_robots, jitter, base_kwargs)
    cfg = eval_env_config(tc, int(max_steps), env_config, goal_input)
    envs = min(int(envs), int(episodes))
    pool = [envsim.SwarmEnv(source, cfg, seed=seed + k) for k in range(envs)]
    try:
        if pol.net is not None:
            check_net(pol.net, pool[0].depth_spec)
        records = run_episodes(pol, pool, int(episodes), seed, deterministic,
                               plot_episodes if plot_dir else 0,
                               gif_episodes if plot_dir else 0, progress)
        report = build_report(pol, source, cfg, records, seed, deterministic, envs,
                              time.perf_counter() - t0)
        if plot_dir is not None:
            report["plots"] = write_plots(Path(plot_dir), records, cfg)
    finally:
        for env in pool:
            env.close()
    report["wall_s"] = time.perf_counter() - t0
    return report
