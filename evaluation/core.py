"""What every evaluation shares: policies, the evaluation env, scenarios, the episode loop and
the report with its statistics. :mod:`evaluation.evaluate`, :mod:`evaluation.suite` and the
closed loop through the runtime (:mod:`evaluation.closed_loop`) build on it; it imports none
of them.

Every robot-episode ends in exactly one of three outcomes, so the three rates sum to 1:

- **success**: the robot came within the goal radius of its goal;
- **collision**: it touched another robot, a wall or an obstacle;
- **timeout**: it was still driving after ``max_steps`` steps.

Evaluation always runs with ``collision_ends="agent"``: a collision removes only the robots
that touched, and the others drive on, so every robot gets its own outcome (with the paper's
``"episode"`` one collision would truncate everyone else and hide whether they would have made
it). This is also the default preset's training setting.

Other numbers of the report (:func:`build_report`):

- ``extra_time_s``: over the successful robot-episodes, the mean of arrival time minus the
  straight-line start-to-goal distance at the top speed of 1 m/s (the time a robot alone in the
  arena would need, if it did not have to turn);
- ``mean_speed``: the mean commanded linear speed (after clipping to the action box) over every
  step a robot was in the episode, m/s;
- ``min_separation_m``: the smallest surface gap (centre distance minus two robot radii,
  clipped at 0 = touching) between any two robots still in the arena, over all episodes;
  ``mean_min_separation_m`` averages each episode's minimum;
- ``ci95``: ``{"success_rate": [lo, hi], "collision_rate": [lo, hi]}``, 95 % percentile
  bootstrap intervals over episodes (:func:`episode_ci95`), because the robots of an episode
  are not independent trials;
- ``per_robot``: the three rates per robot index; ``per_episode``: each episode's reset seed,
  scene, robot count, length, outcomes, each robot's extra time (``None`` where it did not
  succeed) and minimum separation; ``wall_s``: the evaluation's wall time.

The scenario may be a fixed scene or a mix (``envsim.build_source``: a family such as
``bottleneck``, the ``generalist`` mix, a mix TOML), which draws every episode's scene from
the episode's seed. An env built from a mix has room for the most robots any of its scenes
places; only the robots placed in an episode count: ``robot_episodes`` is the sum over
episodes of their robot counts, ``n_robots`` the largest (a mix adds ``n_robots_range`` and
``scene_counts``, episodes per drawn scene), and ``per_robot[i]["episodes"]`` counts the
episodes robot ``i`` took part in.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

import envsim
from actors import FrameFeatureCache, PolicyConfig, PolicyNet
from actors.acting import ActingNet, act_on_new_frames, make_acting
from envsim import constants as EC
from learner import checkpoint as ckpt
from learner import config as C

BUILTIN_SCENARIOS = ("square", "circle", "random")
CONTRACT_KEYS = ("episodes", "success_rate", "collision_rate", "timeout_rate", "extra_time_s",
                 "mean_speed")
OUTCOMES = ("success", "collision", "timeout")
GIF_MAX_FRAMES = 120
SUCCESS, COLLISION, TIMEOUT = 0, 1, 2  # outcome codes, the indices of OUTCOMES


class EvaluationError(ValueError):
    """An evaluation option is invalid; the message names the value and what is allowed."""


# --------------------------------------------------------------------------- policies


@dataclass
class Policy:
    """What acts: a baseline controller class, or a network with the settings it needs."""

    name: str
    controller: Callable[[], Any] | None = None  # builds one controller per env
    net: PolicyNet | None = None
    train_config: C.TrainConfig | None = None
    update: int | None = None


def load_policy(path: str | Path) -> Policy:
    """A ``PolicyNet`` and its saved config from a checkpoint file (``latest.pt``,
    ``ckpt_*.pt``) or from a run directory (its newest good checkpoint).

    The learner's checkpoint holds ``learner.net`` (the state dict) and ``config_toml`` (the
    resolved training config); the net is rebuilt with that config's camera and
    ``ppo.learn_std`` / ``ppo.init_log_std``. Raises ``CheckpointError`` naming the file.
    """
    state, path = ckpt.load_path(path)
    cfg = config_from_text(state["config_toml"], str(path))
    net_state = ckpt.net_state(state, path)
    camera = eval_env_config(cfg, max_steps=1).camera
    net = PolicyConfig(**C.policy_options(cfg.ppo)).build(camera.spec)
    try:
        net.load_state_dict(net_state, strict=True)
    except RuntimeError as e:
        # torch's first line is only "Error(s) in loading state_dict"; the keys are below it
        detail = " ".join(line.strip() for line in str(e).splitlines()[1:4])
        raise ckpt.CheckpointError(
            f"checkpoint {str(path)!r}: the weights do not fit the {cfg.ppo.encoder} PolicyNet "
            f"of its saved config (camera {camera.width}x{camera.height}, history "
            f"{camera.history}): {detail}") from None
    net.eval()
    return Policy(str(path), net=net, train_config=cfg, update=int(state["update"]))


def config_from_text(text: str, source: str) -> C.TrainConfig:
    """The TrainConfig of a checkpoint's ``config_toml``, checked exactly as ``--resume``
    checks a saved ``config.toml``."""
    try:
        return C.loads(text, "config_toml")
    except C.ConfigError as e:
        raise ckpt.CheckpointError(
            f"checkpoint {source!r}: its saved config is invalid: {e}") from None


def eval_env_config(cfg: C.TrainConfig | None, max_steps: int,
                    base: envsim.EnvConfig | None = None,
                    goal_input: str | None = None) -> envsim.EnvConfig:
    """The evaluation env: a checkpoint's camera, reward and goal input (or ``base``'s),
    per-agent endings; ``goal_input`` overrides the goal input."""
    if cfg is not None:
        try:
            base = envsim.EnvConfig(camera=envsim.CameraConfig(**cfg.env.camera),
                                    reward=envsim.RewardConfig(**cfg.env.reward),
                                    goal_input=cfg.env.goal_input)
        except (TypeError, ValueError) as e:
            raise ckpt.CheckpointError(f"saved env.camera / env.reward rejected: {e}") from None
    base = base or envsim.EnvConfig()
    if goal_input is not None and goal_input not in C.GOAL_INPUTS:
        raise EvaluationError(f"--goal-input {goal_input!r} is invalid; allowed: "
                              f"{' | '.join(C.GOAL_INPUTS)}")
    return envsim.EnvConfig(camera=base.camera, reward=base.reward, max_steps=max_steps,
                            dt_s=base.dt_s, substeps=base.substeps, collision_ends="agent",
                            goal_input=goal_input or base.goal_input)


# --------------------------------------------------------------------------- scenarios


def resolve_scenario(scenario: Any, n_robots: int | None = None, jitter: bool | None = None,
                     base_kwargs: dict[str, Any] | None = None
                     ) -> envsim.ScenarioSpec | envsim.SceneMix:
    """What the evaluation envs draw their scenes from (see ``envsim.build_source``).

    - a built-in scenario ``square`` | ``circle`` | ``random`` (jitter on by default for square
      and circle; ``n_robots`` for circle and random);
    - a scene family (``swap``, ``bottleneck``, ``corridor``, ``crossing``: drawn anew every
      episode with the family's default parameter ranges) or a built-in mix (``generalist``);
    - a TOML path (a fixed scene, or a mix when it has ``[[scene]]`` entries);
    - a ready :class:`envsim.ScenarioSpec` or :class:`envsim.SceneMix`;
    - a curriculum (name, TOML or :class:`envsim.Curriculum`): its last stage.

    ``base_kwargs`` are the generator options a checkpoint was trained with; ``n_robots`` and
    ``jitter`` override them (built-in scenarios only).
    """
    src = _resolve_source(scenario, n_robots, jitter, base_kwargs)
    # A curriculum is evaluated on its last stage: the distribution training ends in.
    return src.stages[-1].source if isinstance(src, envsim.Curriculum) else src


def _resolve_source(scenario: Any, n_robots: int | None, jitter: bool | None,
                    base_kwargs: dict[str, Any] | None) -> Any:
    if isinstance(scenario, envsim.ScenarioSpec | envsim.SceneMix | envsim.Curriculum):
        if n_robots is not None or jitter is not None:
            raise EvaluationError("--n-robots / --jitter need a built-in scenario name, not a "
                                  f"ready {type(scenario).__name__}")
        return scenario
    name = str(scenario)
    if name in BUILTIN_SCENARIOS:
        kwargs = dict(base_kwargs or {})
        if n_robots is not None:
            if name == "square":
                raise EvaluationError(f"--n-robots {n_robots} does not apply to 'square' (always "
                                      "4 robots); allowed with: circle | random")
            kwargs["n_robots"] = n_robots
        if name in ("square", "circle"):
            kwargs["jitter"] = True if jitter is None else bool(jitter)
        elif jitter is not None:
            raise EvaluationError("--jitter / --no-jitter do not apply to 'random' (a fresh "
                                  "layout every episode); allowed with: square | circle")
        return envsim.build_scenario(name, **kwargs)
    families = [f for f in envsim.ALL_FAMILIES if f not in BUILTIN_SCENARIOS]
    mixes = envsim.builtin_mixes()
    if name in families or name in mixes:
        if n_robots is not None or jitter is not None:
            raise EvaluationError(f"--n-robots / --jitter do not apply to {name!r} (its robot "
                                  "counts and noise are drawn every episode); allowed with: "
                                  "square | circle | random")
        kwargs = dict(base_kwargs or {}) if name in families else {}
        return envsim.build_source(name, **kwargs)
    if n_robots is not None or jitter is not None:
        raise EvaluationError(f"--n-robots / --jitter do not apply to the TOML scene {name!r}: "
                              "the file sets its robots and [noise]")
    if not Path(name).is_file():
        raise EvaluationError(
            f"--scenario {name!r} is neither a built-in scenario "
            f"({' | '.join(BUILTIN_SCENARIOS)}), a scene family ({' | '.join(families)}), a "
            f"mix ({' | '.join(mixes) or 'none built in'}) nor an existing TOML file")
    return envsim.build_source(name)


# --------------------------------------------------------------------------- one episode


class Episode:
    """The books of one episode in one env: outcomes, arrival steps, speeds, gaps, paths.

    Only the robots of this episode are booked: with a mix an env has room for more robots
    than an episode may place (``env.n_agents`` vs ``env.n_robots``); the robots alive at reset
    are the first ``env.n_robots`` and every array here has that length.
    """

    def __init__(self, index: int, env: envsim.SwarmEnv, trace: bool, gif: bool):
        n = self.n = int(env.alive.sum())
        if not env.alive[:n].all():
            raise RuntimeError("internal error: the robots alive at reset are not the first "
                               f"{n} of the env")
        self.index, self.dt = index, env.dt
        self.spec: envsim.ScenarioSpec = env.spec  # this episode's scene (drawn from a mix)
        pose = env.poses()[:n]
        self.starts, self.goals = pose[:, :2].copy(), env.goals[:n].copy()
        self.outcome = np.full(n, -1, dtype=np.int64)
        self.end_step = np.zeros(n, dtype=np.int64)
        self.speed_sum = np.zeros(n)
        self.active_steps = np.zeros(n, dtype=np.int64)
        self.min_gap = _min_gap(self.starts)
        self.path: list[np.ndarray] | None = [self.starts.copy()] if trace else None
        self.frames: list[tuple[np.ndarray, np.ndarray, int]] | None = [] if gif else None
        self.stride = 2  # GIF frame every `stride` steps; doubles when the frame cap is hit

    def observe(self, env: envsim.SwarmEnv, out: envsim.StepOut, actions: np.ndarray) -> None:
        n = self.n
        a = out.active[:n]
        if out.active[n:].any():
            raise RuntimeError("internal error: a robot that was not in the episode acted")
        lin = np.clip(np.nan_to_num(actions[:n, 0]), EC.LINEAR_VEL_MIN, EC.LINEAR_VEL_MAX)
        self.speed_sum[a] += lin[a]
        self.active_steps += a
        for code, mask in ((SUCCESS, out.reached_goal[:n]), (COLLISION, out.collided[:n]),
                           (TIMEOUT, out.truncated[:n])):
            self.outcome[mask & (self.outcome < 0)] = code
        self.end_step[(out.terminated | out.truncated)[:n]] = env.step_count
        pose = env.poses()[:n, :2]  # robots that just left still hold their final pose
        self.min_gap = min(self.min_gap, _min_gap(pose[a]))
        if self.path is not None:
            self.path.append(np.where(a[:, None], pose, np.nan))
        if self.frames is not None and env.step_count % self.stride == 0:
            self.frames.append((env.render()[::2, ::2].copy(), out.obs.depth_mm[0, -1].copy(),
                                env.step_count))
            if len(self.frames) >= GIF_MAX_FRAMES:
                self.frames, self.stride = self.frames[1::2], self.stride * 2


def _min_gap(xy: np.ndarray) -> float:
    """Smallest surface gap between any two robots (inf for fewer than two), clipped at 0."""
    if len(xy) < 2:
        return float("inf")
    d = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
    d = d[np.triu_indices(len(xy), 1)]
    return max(float(d.min()) - 2.0 * EC.ROBOT_RADIUS_M, 0.0)


def episode_seed(seed: int, index: int) -> int:
    """The reset seed of episode ``index``: the same episode whichever env runs it."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


def check_net(net: PolicyNet, ds: Any) -> None:
    """Raise :class:`EvaluationError` when the net's depth input is not the env's."""
    want = (ds.history, ds.height, ds.width)
    got = (net.history, net.height, net.width)
    if got != want or abs(net.max_range_m - ds.max_range_m) > 1e-9:
        raise EvaluationError(
            f"the policy expects depth {got} up to {net.max_range_m} m but the env's camera gives "
            f"{want} up to {ds.max_range_m} m; pass the training camera in env_config")


def run_episodes(pol: Policy, pool: list, episodes: int, seed: int, deterministic: bool,
                 trace_n: int, gif_n: int, progress: Callable | None) -> list[Episode]:
    """Step every env in lockstep, starting the next episode in an env whose one ended;
    the first ``trace_n`` episodes keep their paths, the first ``gif_n`` their frames."""
    ctls = [pol.controller() for _ in pool] if pol.controller is not None else None
    gen = torch.Generator().manual_seed(seed)
    running: list[Episode | None] = [None] * len(pool)
    obs: list[Any] = [None] * len(pool)
    slots = max(env.n_agents for env in pool)
    # The net acts through the actors' inference view (the same function, cheaper per call);
    # a per-frame net encodes each robot's new frame once per step and keeps the last ones.
    acting = make_acting(pol.net) if pol.net is not None else None
    cache = (FrameFeatureCache(acting, len(pool) * slots)
             if acting is not None and acting.per_frame else None)
    restart = np.ones((len(pool), slots), bool)
    done: list[Episode] = []
    started = 0

    def start(k: int) -> None:
        nonlocal started
        if started >= episodes:
            running[k] = None
            return
        env = pool[k]
        obs[k] = env.reset(seed=episode_seed(seed, started))
        restart[k] = True
        if ctls is not None:
            ctls[k].reset(env)
        running[k] = Episode(started, env, started < trace_n, started < gif_n)
        started += 1

    for k in range(len(pool)):
        start(k)
    while any(r is not None for r in running):
        live = [k for k, r in enumerate(running) if r is not None]
        if ctls is not None:
            acts = {k: np.asarray(ctls[k].act(pool[k]), dtype=np.float32) for k in live}
        else:
            acts = act_batched(acting, [pool[k] for k in live], [obs[k] for k in live],
                               deterministic, gen,
                               None if cache is None else (cache, live, slots, restart))
            acts = dict(zip(live, acts, strict=True))
        for k in live:
            env, rec = pool[k], running[k]
            out = env.step(acts[k])
            obs[k] = out.obs
            rec.observe(env, out, acts[k])
            if env.done:
                done.append(rec)
                if progress is not None:
                    progress(len(done), episodes)
                start(k)
    return sorted(done, key=lambda r: r.index)


def act_batched(net: ActingNet | PolicyNet, envs: list, obs: list, deterministic: bool,
                gen: torch.Generator, cached: tuple | None = None) -> list[np.ndarray]:
    """One forward pass over the alive robots of all envs; zero actions for the others.

    ``cached`` = ``(FrameFeatureCache, env indices, slots per env, restart (envs, slots))``
    for a per-frame net: only each robot's newest frame is encoded."""
    alive = [e.alive for e in envs]
    vel = np.concatenate([o.velocity[a] for o, a in zip(obs, alive, strict=True)])
    goal = np.concatenate([o.goal[a] for o, a in zip(obs, alive, strict=True)])
    if cached is None:
        depth = np.concatenate([o.depth_mm[a] for o, a in zip(obs, alive, strict=True)])
        action, _, _ = net.act(envsim.depth_mm_to_m(depth), vel, goal,
                               deterministic=deterministic, generator=gen)
    else:
        cache, ks, n_slots, restart = cached
        idx = [np.flatnonzero(a) for a in alive]
        frames = np.concatenate([o.depth_mm[i, -1] for o, i in zip(obs, idx, strict=True)])
        slot = np.concatenate([k * n_slots + i for k, i in zip(ks, idx, strict=True)])
        fresh = np.concatenate([restart[k, i] for k, i in zip(ks, idx, strict=True)])
        action, _, _ = act_on_new_frames(net, cache, slot, envsim.depth_mm_to_m(frames), fresh,
                                         vel, goal, deterministic=deterministic, generator=gen)
        restart[ks] = False
    action = action.numpy()
    out, i = [], 0
    for e, a in zip(envs, alive, strict=True):
        acts = np.zeros((e.n_agents, 2), dtype=np.float32)
        acts[a] = action[i:i + int(a.sum())]
        i += int(a.sum())
        out.append(acts)
    return out


# --------------------------------------------------------------------------- report


def _mean(x: Any) -> float | None:
    x = np.asarray(x, dtype=np.float64)
    return float(x.mean()) if x.size else None


CI_RESAMPLES = 2000


def episode_counts(per_episode: list[dict[str, Any]], outcome: str
                   ) -> tuple[np.ndarray, np.ndarray]:
    """``(k, n)`` per episode of a report's ``per_episode`` list: the robots with ``outcome``
    and the robots in the episode, float64."""
    n = np.array([len(e["outcomes"]) for e in per_episode], dtype=np.float64)
    k = np.array([sum(o == outcome for o in e["outcomes"]) for e in per_episode],
                 dtype=np.float64)
    return k, n


def episode_ci95(per_episode: list[dict[str, Any]] | list[list[dict[str, Any]]],
                 outcome: str = "success", resamples: int = CI_RESAMPLES,
                 seed: int = 0) -> list[float]:
    """95 % interval of an outcome's rate over robot-episodes, by the percentile bootstrap
    over *episodes* (a cluster bootstrap: the robots of one episode share its scene and
    interact, so they are not independent trials; resampling robots gives intervals too
    narrow on a crowded circle, where one collision takes two robots).

    ``per_episode`` is a report's list (each entry's ``outcomes``), or a list of such lists,
    one per scene, resampled within each scene (a stratified bootstrap, for a suite's pooled
    rate). The fixed ``seed`` makes the interval a function of the episodes alone."""
    strata = per_episode if per_episode and isinstance(per_episode[0], list) else [per_episode]
    rng = np.random.default_rng(seed)
    k_sum = np.zeros(resamples)
    n_sum = np.zeros(resamples)
    for eps in strata:
        if not eps:
            continue
        k, n = episode_counts(eps, outcome)
        idx = rng.integers(0, n.size, (resamples, n.size))
        k_sum += k[idx].sum(1)
        n_sum += n[idx].sum(1)
    if not n_sum.any():
        return [float("nan"), float("nan")]
    lo, hi = np.percentile(k_sum / np.maximum(n_sum, 1.0), [2.5, 97.5])
    return [float(lo), float(hi)]


def _extra_s(r: Episode, dt_s: float) -> np.ndarray:
    """Each robot's time in the episode minus its straight start-to-goal distance at top speed
    (s); ``extra_time_s`` where the robot reached its goal."""
    return r.end_step * dt_s - np.hypot(*(r.goals - r.starts).T) / EC.LINEAR_VEL_MAX


def build_report(pol: Policy, source: envsim.ScenarioSpec | envsim.SceneMix,
                 cfg: envsim.EnvConfig, recs: list[Episode], seed: int, deterministic: bool,
                 envs: int, wall_s: float) -> dict[str, Any]:
    """The report; every count is over robot-episodes, i.e. the robots that were in each
    episode (a mix may place fewer robots than its envs have room for)."""
    if any((r.outcome < 0).any() for r in recs):  # every robot leaves an episode exactly once
        raise RuntimeError("internal error: a robot-episode ended without an outcome")
    outcome = np.concatenate([r.outcome for r in recs])  # one per robot-episode
    end_s = np.concatenate([r.end_step for r in recs]) * cfg.dt_s
    extras = [_extra_s(r, cfg.dt_s) for r in recs]
    extra_s = np.concatenate(extras)
    ok = outcome == SUCCESS
    steps = sum(int(r.active_steps.sum()) for r in recs)
    gaps = [r.min_gap for r in recs if np.isfinite(r.min_gap)]
    rates = {f"{o}_rate": float((outcome == c).mean()) for c, o in enumerate(OUTCOMES)}
    n_max = max(r.n for r in recs)
    per_robot = []
    for i in range(n_max):  # robot i took part in the episodes that placed more than i robots
        oi = np.array([r.outcome[i] for r in recs if r.n > i])
        per_robot.append({"robot": i, "episodes": int(oi.size),
                          **{f"{o}_rate": float((oi == c).mean())
                             for c, o in enumerate(OUTCOMES)}})
    mix = isinstance(source, envsim.SceneMix)
    noises = [asdict(r.spec.noise) for r in recs]
    report = {
        "policy": pol.name,
        "policy_kind": "controller" if pol.controller is not None else "network",
        "checkpoint_update": pol.update,
        "scenario": source.name,
        "source": "mix" if mix else "scene",
        "n_robots": n_max,
        "noise": noises[0] if all(x == noises[0] for x in noises) else None,
        "episodes": len(recs),
        "robot_episodes": int(outcome.size),
        **rates,
        "counts": {o: int((outcome == c).sum()) for c, o in enumerate(OUTCOMES)},
        "all_success_rate": float(np.mean([(r.outcome == SUCCESS).all() for r in recs])),
        "extra_time_s": _mean(extra_s[ok]),
        "arrival_time_s": _mean(end_s[ok]),
        "mean_speed": sum(float(r.speed_sum.sum()) for r in recs) / steps if steps else 0.0,
        "min_separation_m": min(gaps) if gaps else None,
        "mean_min_separation_m": _mean(gaps),
        "per_robot": per_robot,
        "per_episode": [{"episode": r.index, "seed": episode_seed(seed, r.index),
                         "scene": r.spec.name, "n_robots": r.n,
                         "steps": int(r.end_step.max()),
                         "outcomes": [OUTCOMES[int(c)] for c in r.outcome],
                         "extra_time_s": [round(float(t), 4) if c == SUCCESS else None
                                          for t, c in zip(x, r.outcome, strict=True)],
                         "min_separation_m": r.min_gap if np.isfinite(r.min_gap) else None}
                        for r, x in zip(recs, extras, strict=True)],
        "agent_steps": steps,
        "agent_steps_per_s": steps / wall_s if wall_s > 0 else 0.0,
        "settings": {"seed": seed, "max_steps": cfg.max_steps, "deterministic": deterministic,
                     "envs": envs, "collision_ends": cfg.collision_ends, "dt_s": cfg.dt_s,
                     "goal_input": cfg.goal_input},
        "env": {"camera": asdict(cfg.camera), "reward": asdict(cfg.reward)},
    }
    report["ci95"] = {f"{o}_rate": episode_ci95(report["per_episode"], o)
                      for o in ("success", "collision")}
    if mix:
        counts = [r.n for r in recs]
        report["n_robots_range"] = [min(counts), max(counts)]
        report["scene_counts"] = {name: sum(r.spec.name == name for r in recs)
                            for name in dict.fromkeys(r.spec.name for r in recs)}
    return report


def ci(r: dict[str, Any], key: str) -> str:
    """A report's 95 % interval of ``key`` as ``lo-hi`` (``-`` where the report has none)."""
    lo_hi = (r.get("ci95") or {}).get(key)
    return "-" if not lo_hi or any(v != v for v in lo_hi) else f"{lo_hi[0]:.3f}-{lo_hi[1]:.3f}"


def print_report(r: dict[str, Any], console: Any = None) -> None:
    """The report as two rich tables (totals, per robot)."""
    from rich.console import Console
    from rich.table import Table

    console = console or Console()

    def f(v: Any, spec: str = ".3f") -> str:
        return "-" if v is None else format(v, spec)

    if r["noise"] is None:
        noise = "noise varies by scene"
    else:
        noise = "jittered" if any(r["noise"].values()) else "no noise"
    lo, hi = r.get("n_robots_range") or (r["n_robots"], r["n_robots"])
    robots = f"{lo}-{hi} robots" if lo != hi else f"{hi} robots"
    t = Table(title=f"{r['policy']} on {r['scenario']} ({robots}, {noise})")
    t.add_column("metric")
    t.add_column("value", justify="right")
    for label, v in (
        ("episodes", str(r["episodes"])), ("robot-episodes", str(r["robot_episodes"])),
        ("success rate", f(r["success_rate"])),
        ("  95 % interval (episode bootstrap)", ci(r, "success_rate")),
        ("collision rate", f(r["collision_rate"])),
        ("  95 % interval (episode bootstrap)", ci(r, "collision_rate")),
        ("timeout rate", f(r["timeout_rate"])),
        ("all robots reached (episodes)", f(r["all_success_rate"])),
        ("extra time over straight line (s)", f(r["extra_time_s"], ".2f")),
        ("mean speed (m/s)", f(r["mean_speed"])),
        ("min separation (m)", f(r["min_separation_m"])),
        ("mean per-episode min separation (m)", f(r["mean_min_separation_m"])),
        ("agent-steps", str(r["agent_steps"])), ("wall time (s)", f(r["wall_s"], ".1f")),
    ):
        t.add_row(label, v)
    console.print(t)
    p = Table(title="per robot")
    for c in ("robot", "success", "collision", "timeout"):
        p.add_column(c, justify="right")
    for row in r["per_robot"]:
        p.add_row(str(row["robot"]), f(row["success_rate"]), f(row["collision_rate"]),
                  f(row["timeout_rate"]))
    console.print(p)
