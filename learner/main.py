"""``python -m learner.main``: train the shared depth policy with PPO on Ray.

Everything is validated before Ray starts: the config layers (``--preset < --config FILE <
flags``), the env settings (by envsim itself), the device and the run directory. Then it
starts a private local Ray (no ``--address``: never one already running, whatever
``RAY_ADDRESS`` says) or joins the cluster ``--address`` names (``auto`` or ``HOST:PORT``),
launches the rollout actors and runs :class:`learner.trainer.Trainer`.
``--actors 0`` runs one in-process worker and no Ray at all (tests, debugging, profiling).

Examples::

    python -m learner.main --actors 2 --total-steps 200000
    python -m learner.main --preset paper --actors 1
    python -m learner.main --config my.toml --set ppo.lr=1e-4 --run-dir runs/lr1e-4
    python -m learner.main --run-dir runs/lr1e-4 --resume --total-steps 400000
    python -m learner.main --init-from policies/default.pt --set env.scenario='"my_mix.toml"'
    python -m learner.main --address auto --actors 32 --envs-per-actor 4
"""

from __future__ import annotations

import argparse
import datetime as _dt
import math
import os
import signal
import sys
from pathlib import Path
from typing import Any

from learner import checkpoint as ckpt
from learner import config as C

# flag -> (section, key) of the config it sets
FLAG_KEYS = {
    "actors": ("rollout", "actors"),
    "envs_per_actor": ("rollout", "envs_per_actor"),
    "fragment_steps": ("rollout", "fragment_steps"),
    "sync": ("rollout", "sync"),
    "update_agent_steps": ("ppo", "update_agent_steps"),
    "total_steps": ("run", "total_steps"),
    "run_dir": ("run", "run_dir"),
    "seed": ("run", "seed"),
    "device": ("run", "device"),
    "address": ("run", "address"),
    "checkpoint_every": ("run", "checkpoint_every"),
    "mujoco_gl": ("run", "mujoco_gl"),
    "init_from": ("run", "init_from"),
}


def build_parser() -> argparse.ArgumentParser:
    h = C.help_text
    p = argparse.ArgumentParser(
        prog="python -m learner.main",
        description="Train robots to avoid each other from depth cameras: PPO on Ray with "
                    "MuJoCo rollout actors. Options layer as --preset < --config FILE < flags; "
                    "every flag is also a key of the TOML config (see --print-config).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__.split("Examples::", 1)[1])
    g = p.add_argument_group("what to run")
    g.add_argument("--preset", choices=sorted(C.PRESETS), default=None,
                   help="base settings: 'paper' = the paper's Table 1 and reward, 'default' = "
                        "the settings that learn best (default: the --config file's preset "
                        "key, else 'default')")
    g.add_argument("--config", metavar="FILE", default=None,
                   help="TOML file with [ppo] [rollout] [env] [run] tables, layered over the "
                        "preset")
    g.add_argument("--set", metavar="SECTION.KEY=VALUE", action="append", default=[],
                   help="any config key, e.g. --set ppo.lr=1e-4 --set env.reward."
                        "progress_weight=2 (repeatable; applied after the other flags)")
    g.add_argument("--print-config", action="store_true",
                   help="print the resolved config as TOML and exit without training")
    g.add_argument("--list-keys", action="store_true",
                   help="print every config key (env.reward.* and env.camera.* included) with "
                        "its help and allowed values, and exit")
    g = p.add_argument_group("collection")
    g.add_argument("--actors", type=int, help=h("rollout", "actors"))
    g.add_argument("--envs-per-actor", type=int, help=h("rollout", "envs_per_actor"))
    g.add_argument("--fragment-steps", type=int, help=h("rollout", "fragment_steps"))
    g.add_argument("--sync", action=argparse.BooleanOptionalAction, default=None,
                   help=h("rollout", "sync") + "; --no-sync = asynchronous")
    g.add_argument("--update-agent-steps", type=int, help=h("ppo", "update_agent_steps"))
    g = p.add_argument_group("run")
    g.add_argument("--total-steps", type=int, help=h("run", "total_steps"))
    g.add_argument("--run-dir", help=h("run", "run_dir"))
    g.add_argument("--resume", action="store_true",
                   help="continue the run in --run-dir from its newest good checkpoint, with "
                        "its saved config.toml as the base (flags may still change e.g. "
                        "--total-steps)")
    g.add_argument("--init-from", metavar="POLICY", help=h("run", "init_from"))
    g.add_argument("--seed", type=int, help=h("run", "seed"))
    g.add_argument("--device", choices=C.DEVICES, help=h("run", "device"))
    g.add_argument("--checkpoint-every", type=int, help=h("run", "checkpoint_every"))
    g.add_argument("--quiet", action="store_true", help="no progress output")
    g.add_argument("--no-release", action="store_true",
                   help="end without the release step (python -m learner.release RUN_DIR "
                        "makes it later)")
    g = p.add_argument_group("cluster")
    g.add_argument("--address", metavar="auto|HOST:PORT", help=h("run", "address"))
    g.add_argument("--mujoco-gl", choices=(*C.GL_BACKENDS, C.NONE), help=h("run", "mujoco_gl"))
    return p


def resolve_args(args: argparse.Namespace) -> C.TrainConfig:
    """The config the flags describe (raises ConfigError naming any bad key)."""
    overrides: dict[str, Any] = {}
    for flag, (section, key) in FLAG_KEYS.items():
        v = getattr(args, flag)
        if v is not None:
            overrides.setdefault(section, {})[key] = v
    for item in args.set:
        overrides = C.merge(overrides, C.parse_assignment(item))
    _early_mujoco_gl(args, overrides)
    if args.resume:
        if args.preset is not None:
            raise C.ConfigError("--preset cannot be combined with --resume: a resumed run "
                                "keeps the config saved in its run directory")
        if not args.run_dir:
            raise C.ConfigError("--resume needs --run-dir: the directory of the run to continue")
        saved = Path(args.run_dir) / "config.toml"
        if not saved.is_file():
            raise C.ConfigError(f"--resume: {str(saved)!r} does not exist; is "
                                f"{args.run_dir!r} a run directory?")
        return C.resolve(None, args.config, overrides, base=C.load(saved))
    cfg = C.resolve(args.preset, args.config, overrides)
    if not cfg.run.run_dir:
        stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%d-%H%M%S")
        cfg = C.apply(cfg, {"run": {"run_dir": str(Path("runs") / stamp)}})
    return cfg


def _early_mujoco_gl(args: argparse.Namespace, overrides: dict[str, Any]) -> None:
    """Set ``MUJOCO_GL`` from the layer that names ``run.mujoco_gl`` before the config is
    built: building its env section imports envsim, and MuJoCo binds its GL backend then."""
    layers = [overrides]
    if args.config is not None:
        layers.append(C.load_toml(args.config))
    if args.resume and args.run_dir and (Path(args.run_dir) / "config.toml").is_file():
        layers.append(C.load_toml(Path(args.run_dir) / "config.toml"))
    for raw in layers:
        run = raw.get("run")
        if isinstance(run, dict) and "mujoco_gl" in run:
            if run["mujoco_gl"] in C.GL_BACKENDS:  # anything else is refused by the config
                os.environ["MUJOCO_GL"] = run["mujoco_gl"]
            return


def check_run_dir(cfg: C.TrainConfig, resume: bool) -> dict[str, Any] | None:
    """Refuse to overwrite a run; on resume, load the newest good checkpoint."""
    path = Path(cfg.run.run_dir)
    if resume:
        try:
            state, where, skipped = ckpt.load_latest(path / "checkpoints")
        except ckpt.CheckpointError as e:
            raise C.ConfigError(f"--resume: {e}") from None
        for s in skipped:
            print(f"[warn] skipped a damaged checkpoint: {s}", file=sys.stderr)
        print(f"[resume] from {where} (update {state['update']})", file=sys.stderr)
        return state
    if (path / "config.toml").exists() or (path / "checkpoints").exists():
        raise C.ConfigError(f"run.run_dir = {str(path)!r} already holds a run; pass --resume "
                            "to continue it, or choose another --run-dir")
    return None


def validate(argv: list[str] | None = None):
    """Parse and check everything that can be checked without Ray.

    Returns ``(args, cfg, env_config, scenario_spec, device, resume_state, init)``, ``init``
    the checked ``(weights, path)`` of ``run.init_from`` for a new run, else None."""
    args = build_parser().parse_args(argv)
    if args.list_keys:
        for key, text in C.all_keys():
            print(f"{key}\n    {text}")
        raise SystemExit(0)
    cfg = resolve_args(args)
    if cfg.rollout.sync and cfg.rollout.inflight_per_actor != 1:
        raise C.ConfigError("rollout.inflight_per_actor must be 1 with rollout.sync = true "
                            f"(got {cfg.rollout.inflight_per_actor})")
    if cfg.run.mujoco_gl is not None:  # an explicit choice wins; else the user's or envsim's
        os.environ["MUJOCO_GL"] = cfg.run.mujoco_gl  # (before envsim imports mujoco)
    env_cfg, spec = C.build_env(cfg.env)
    suites = ([("eval_suite", cfg.run.eval_suite)] if cfg.run.eval_every else []) + \
        ([] if args.no_release else [("release_suite", cfg.run.release_suite)])
    if suites:  # a bad suite fails now, not after hours of training
        from evaluation.core import EvaluationError
        from evaluation.suite import load_suite

        for key, name in suites:
            try:
                load_suite(name)
            except EvaluationError as e:
                raise C.ConfigError(f"run.{key} = {name!r}: {e}") from None
    from learner.trainer import resolve_device

    device = resolve_device(cfg.run.device)
    state = None if args.print_config else check_run_dir(cfg, args.resume)
    init = None
    if state is not None:
        check_resume(cfg, env_cfg, state)
    elif cfg.run.init_from and not args.print_config:
        init = init_weights(cfg, env_cfg)
    return args, cfg, env_cfg, spec, device, state, init


def check_network(saved: C.TrainConfig, cfg: C.TrainConfig, env_cfg: Any, what: str,
                  theirs: str) -> None:
    """ConfigError unless ``cfg`` builds the network ``saved`` trained: same PPO network
    options and the same depth input. ``what`` names the operation, ``theirs`` the source."""
    for key in ("learn_std", "encoder", "frame_features", "memory"):
        if getattr(saved.ppo, key) != getattr(cfg.ppo, key):
            raise C.ConfigError(
                f"ppo.{key} cannot change on {what} (the network differs): {theirs} has "
                f"{getattr(saved.ppo, key)!r}, the command line asks for "
                f"{getattr(cfg.ppo, key)!r}")
    was, now = C.build_camera(saved.env).spec, env_cfg.camera.spec
    for key in ("width", "height", "history", "max_range_m", "views"):
        if getattr(was, key) != getattr(now, key):
            raise C.ConfigError(
                f"env.camera cannot change {key} on {what} (the network's input differs): "
                f"{theirs} has {getattr(was, key)!r}, the command line asks for "
                f"{getattr(now, key)!r}")


def init_weights(cfg: C.TrainConfig, env_cfg: Any) -> tuple[dict[str, Any], Path]:
    """The policy weights ``run.init_from`` names, checked against this run's network:
    ``(net state dict, path)``; ConfigError naming the file and the mismatch otherwise."""
    from learner.learner import Learner

    src = cfg.run.init_from
    try:
        state, where = ckpt.load_path(src)
        net = ckpt.net_state(state, where)
        trained = C.loads(state["config_toml"], source=f"{where}: config_toml")
    except (ckpt.CheckpointError, C.ConfigError) as e:
        raise C.ConfigError(f"run.init_from = {src!r}: {e}") from None
    check_network(trained, cfg, env_cfg, "--init-from", str(where))
    try:
        Learner(env_cfg.camera.spec, cfg.ppo).net.load_state_dict(net, strict=True)
    except RuntimeError as e:
        raise C.ConfigError(f"run.init_from = {src!r}: its weights do not fit this run's "
                            f"network ({str(e).splitlines()[0]})") from None
    return net, where


def check_resume(cfg: C.TrainConfig, env_cfg: Any, state: dict[str, Any]) -> None:
    """Everything a resume needs, checked before anything in the run dir is written: the
    network is the saved run's, the checkpoint is a training checkpoint (not an exported
    policy) and its learner state loads into this config's learner."""
    from learner.learner import Learner

    saved = C.load(Path(cfg.run.run_dir) / "config.toml")
    check_network(saved, cfg, env_cfg, "--resume", "the run")
    trainer = state.get("trainer")
    if not isinstance(trainer, dict) or trainer.get("exported") or not {
            "counters", "wall_s", "episodes"} <= set(trainer):
        raise C.ConfigError(
            "--resume: the checkpoint has no training state (an exported policy, or an empty "
            "'trainer' table); it can be evaluated, not resumed. Start a new --run-dir")
    try:
        Learner(env_cfg.camera.spec, cfg.ppo).load_state_dict(state["learner"])
        [int(v) for v in trainer["counters"].values()]
        float(trainer["wall_s"])
    except (ValueError, RuntimeError, KeyError, TypeError, AttributeError) as e:
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise C.ConfigError(f"--resume: the checkpoint does not fit this run ({first})") from None
    try:
        trained_under = C.loads(state["config_toml"])
    except C.ConfigError:
        trained_under = saved
    note = lr_schedule_change(trained_under, cfg, state)
    if note:
        print(f"[resume] {note}", file=sys.stderr)


def lr_schedule_change(saved: C.TrainConfig, cfg: C.TrainConfig,
                       state: dict[str, Any]) -> str | None:
    """What a resume does to the learning rate, or None where it keeps it.

    ``saved`` is the config the checkpoint was trained under. Under ``ppo.anneal_lr`` the rate
    is a function of ``run.total_steps``, so a longer budget on ``--resume`` (or a changed
    ``ppo.lr``, ``ppo.lr_final_frac`` or ``ppo.anneal_lr``) makes it step at the resume where
    a from-scratch run of the new config would have followed its own schedule throughout."""
    from learner.ppo import linear_lr

    learner = state.get("learner")
    steps = learner.get("agent_steps") if isinstance(learner, dict) else None
    if not isinstance(steps, int):
        return None

    def rate(c: C.TrainConfig) -> float:
        p = c.ppo
        return linear_lr(p.lr, steps, c.run.total_steps, p.lr_final_frac) if p.anneal_lr \
            else p.lr

    was, now = rate(saved), rate(cfg)
    if math.isclose(was, now, rel_tol=1e-6):
        return None
    keys = [("run", "total_steps"), ("ppo", "lr"), ("ppo", "lr_final_frac"), ("ppo", "anneal_lr")]
    changed = [f"{sec}.{key} {getattr(getattr(saved, sec), key)} -> "
               f"{getattr(getattr(cfg, sec), key)}" for sec, key in keys
               if getattr(getattr(saved, sec), key) != getattr(getattr(cfg, sec), key)]
    return (f"the learning rate steps from {was:.3g} to {now:.3g} at {steps} agent-steps "
            f"({', '.join(changed)}); a run of this config from scratch would not have "
            "this step")


def _start_ray(cfg: C.TrainConfig) -> Any:
    """A private local Ray when ``run.address`` is unset (``address="local"``: Ray then joins
    no running cluster, not even the one ``RAY_ADDRESS`` names), else the cluster it names;
    says on stderr which one it is."""
    import ray

    if cfg.run.address is None:
        info = ray.init(address="local", num_cpus=max(1, cfg.rollout.actors),
                        include_dashboard=False, log_to_driver=True, configure_logging=True,
                        logging_level="WARNING",
                        _system_config={"worker_niceness": cfg.run.actor_niceness})
        print(f"[ray] started a private local Ray ({max(1, cfg.rollout.actors)} CPUs, GCS "
              f"{info.address_info['gcs_address']}); --address auto or HOST:PORT joins a "
              "cluster instead", file=sys.stderr)
    else:
        info = ray.init(address=cfg.run.address, logging_level="WARNING")
        nodes = [n for n in ray.nodes() if n.get("Alive")]
        cpus = ray.cluster_resources().get("CPU", 0)
        print(f"[ray] joined the cluster at {info.address_info['gcs_address']} (--address "
              f"{cfg.run.address}): {len(nodes)} nodes, {cpus:g} CPUs", file=sys.stderr)
    return ray


def actor_env_vars(cfg: C.TrainConfig) -> dict[str, str]:
    """Environment of the rollout actor processes."""
    root = str(Path(__file__).resolve().parent.parent)
    path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH", "")) if p)
    import envsim  # noqa: F401  (has chosen MUJOCO_GL when neither the user nor cfg did)
    from actors.memory import allocator_env

    gl = cfg.run.mujoco_gl or os.environ.get("MUJOCO_GL") or "egl"
    return {"MUJOCO_GL": gl, "LP_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
            "MKL_NUM_THREADS": "1", "PYTHONPATH": path, **allocator_env()}


NARROW_VIEW_DEG = 60.0


def rig_note(camera) -> str | None:
    """A warning for a rig whose views are narrower than one ordinary depth camera: what
    ``--set env.camera.hfov_deg=87`` on the default preset's two-view rig gives, when one
    87-degree camera was meant."""
    if camera.views > 1 and camera.view_hfov_deg < NARROW_VIEW_DEG:
        return (f"env.camera.hfov_deg={camera.hfov_deg:g} with views={camera.views} trains a rig "
                f"of {camera.views} views of {camera.view_hfov_deg:g} deg each (hfov_deg is the "
                "whole rig's); for one camera of that FOV add --set env.camera.views=1")
    return None


def main(argv: list[str] | None = None) -> int:
    try:
        args, cfg, env_cfg, spec, device, state, init = validate(argv)
    except C.ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    note = rig_note(env_cfg.camera)
    if note:
        print(f"[warn] {note}", file=sys.stderr)
    if args.print_config:
        print(C.dumps(cfg), end="")
        return 0

    from actors.memory import rss_mb, tune_allocator

    # before the first large allocation; DEPTHSWARM_MALLOC=off skips it
    allocator = bool(tune_allocator())

    import torch

    import envsim
    from envsim.mix import capacity
    from learner.collect import RayCollector, SerialCollector
    from learner.display import Display
    from learner.learner import Learner
    from learner.rundir import RunDir
    from learner.trainer import Trainer, max_update_rows, worker_seed
    from learner.validation import Validator

    if cfg.run.learner_threads:
        torch.set_num_threads(cfg.run.learner_threads)
    run = RunDir(cfg.run.run_dir)
    run.create(cfg)
    learner = Learner(env_cfg.camera.spec, cfg.ppo, device=device, seed=cfg.run.seed)
    if init is not None:
        net, where = init
        learner.net.load_state_dict(net, strict=True)
        print(f"[init] policy weights from {where}; optimizer, counters, learning-rate "
              "schedule and curriculum start fresh", file=sys.stderr)
    start_update = int(state["update"]) if state is not None else 0
    seed = worker_seed(cfg.run.seed, start_update)
    policy_config = C.policy_options(cfg.ppo)
    r = cfg.rollout

    def worker_kwargs(i: int) -> dict[str, Any]:
        return dict(actor_id=i, env_config=env_cfg, scenario=spec, n_envs=r.envs_per_actor,
                    fragment_steps=r.fragment_steps, seed=seed, policy_config=policy_config,
                    inference=r.inference)

    ray = None
    if r.actors == 0:
        from actors import RolloutWorker

        collector: Any = SerialCollector(lambda i: RolloutWorker(**worker_kwargs(i)))
    else:
        ray = _start_ray(cfg)
        collector = RayCollector(r.actors, worker_kwargs, actor_env_vars(cfg),
                                 hung_after_s=r.hung_after_s)
    done_steps = int(state["learner"]["agent_steps"]) if state is not None else 0
    display = Display(cfg.run.total_steps, done_steps, enabled=not args.quiet)
    arena = getattr(spec, "max_arena_side_m", None) or spec.arena_side_m
    curriculum = spec if isinstance(spec, envsim.Curriculum) else None
    validator = None
    if cfg.run.eval_every:
        validator = Validator(cfg, run.checkpoints,
                              None if r.actors == 0 else actor_env_vars(cfg))
    if allocator:  # the heap reaches its peak now, not when a later stage's updates grow
        rows = max_update_rows(cfg, capacity(spec))
        learner.warm_up(rows, r.fragment_steps)
        print(f"[memory] heap reserved for the largest update ({rows} rows): "
              f"{rss_mb():.0f} MiB resident", file=sys.stderr)
    trainer = Trainer(cfg, run, learner, collector, arena, display, curriculum=curriculum,
                      validator=validator)
    # SIGTERM (a scheduler, `kill`) and Ctrl-C stop cleanly at the next update boundary.
    signal.signal(signal.SIGTERM, trainer.request_stop)
    signal.signal(signal.SIGINT, trainer.request_stop)
    if state is not None:
        trainer.load_state_dict(state)
        run.truncate_metrics(start_update)
    run.open_tensorboard(purge_step=start_update + 1 if state is not None else None)
    run.write_actors(collector.info(), collector.mode)
    try:
        summary = trainer.train()
    except KeyboardInterrupt:
        print("\n[interrupted] checkpoint written; continue with --resume", file=sys.stderr)
        return 130
    finally:
        display.close()
        run.close()
        collector.shutdown()
        if ray is not None:
            ray.shutdown()
    print(f"[done] {summary['update']} updates, {summary['agent_steps']} agent-steps, "
          f"{summary['wall_s']:.1f} s; bad batches {summary['bad_batches']}, stale "
          f"{summary['stale_batches']}, actor restarts {summary['actor_restarts']}; "
          f"run dir {cfg.run.run_dir}", flush=True)
    if trainer.stop_requested:
        print(f"[stopped] continue with --resume --run-dir {cfg.run.run_dir}, or release "
              f"what it has with python -m learner.release {cfg.run.run_dir}", file=sys.stderr)
        return 0
    if args.no_release:
        return 0
    return release_step(cfg.run.run_dir)


def release_step(run_dir: str) -> int:
    """The run's release, in a fresh interpreter: the trainer's memory and Ray are gone by then."""
    import subprocess

    print(f"[release] python -m learner.release {run_dir}", file=sys.stderr, flush=True)
    rc = subprocess.call([sys.executable, "-m", "learner.release", run_dir])
    if rc != 0:
        print(f"[release] failed (exit {rc}); the training is complete and kept: run python -m "
              f"learner.release {run_dir} again once the cause above is fixed", file=sys.stderr)
    return rc


if __name__ == "__main__":
    sys.exit(main())
