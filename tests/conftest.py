"""Shared fixtures. Tests run real MuJoCo with headless EGL rendering (set by envsim)."""

import os

os.environ.setdefault("LP_NUM_THREADS", "1")

import math  # noqa: E402

import pytest  # noqa: E402

import envsim  # noqa: E402,F401  (sets MUJOCO_GL before anything imports mujoco)


@pytest.fixture(scope="session")
def staged_scene() -> envsim.ScenarioSpec:
    """Robots that end at different steps when driven straight ahead at ~1 m/s: robot_0
    reaches its goal (step 4), robot_1 hits the east wall (step 6), robots 2 and 3 run until
    the ``max_steps`` truncation, so a short fragment has every kind of row ending."""
    return envsim.ScenarioSpec("staged", robots=(
        envsim.RobotSpec((0.0, 0.0, 0.0), (0.45, 0.0)),
        envsim.RobotSpec((4.3, 3.0, 0.0), (-3.0, 3.0)),
        envsim.RobotSpec((-3.0, -3.0, math.pi / 2), (-3.0, 3.0)),
        envsim.RobotSpec((3.0, -3.0, math.pi / 2), (3.0, 3.0)),
    ))


@pytest.fixture(scope="session")
def tiny_args() -> list[str]:
    """``learner.main`` flags for a serial run of a few 16-row updates on the square, a
    checkpoint every update and no validation (add ``--run-dir`` and ``--total-steps``)."""
    return ["--actors", "0", "--envs-per-actor", "1", "--fragment-steps", "4",
            "--update-agent-steps", "16", "--quiet", "--checkpoint-every", "1", "--no-release",
            "--set", "ppo.minibatches=2", "--set", "ppo.epochs=1", "--set", "run.eval_every=0",
            "--set", "env.scenario=square"]


@pytest.fixture(scope="session")
def ray_trainer_run():
    """:func:`train_with_ray_collector`, for the tests of live Ray runs."""
    return train_with_ray_collector


def train_with_ray_collector(collector_cls, cfg, fragment_steps: int):
    """A real Trainer run on a local 2-CPU Ray with ``collector_cls`` (a ``RayCollector``
    subclass) and 2 actors of one env each; returns ``(summary, run, collector)``."""
    import ray

    from learner import config as C
    from learner.display import Display
    from learner.learner import Learner
    from learner.main import actor_env_vars
    from learner.rundir import RunDir
    from learner.trainer import Trainer

    env_cfg, spec = C.build_env(cfg.env)
    run = RunDir(cfg.run.run_dir)
    run.create(cfg)
    learner = Learner(env_cfg.camera.spec, cfg.ppo)
    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR")
    try:
        col = collector_cls(2, lambda i: dict(
            actor_id=i, env_config=env_cfg, scenario=spec, n_envs=1,
            fragment_steps=fragment_steps, seed=i, policy_config=C.policy_options(cfg.ppo)),
            actor_env_vars(cfg))
        summary = Trainer(cfg, run, learner, col, 10.0, Display(1, enabled=False)).train()
        col.shutdown()
    finally:
        ray.shutdown()
    return summary, run, col
