"""Config: presets, TOML layering, validation with the key named, and the saved round trip."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

import envsim
from learner import config as C


def test_paper_preset_is_table_1():
    p = C.paper()
    assert p.preset == "paper"
    assert p.ppo.clip == 0.2  # Clip, epsilon
    assert p.ppo.lr == 0.0003  # Learning rate, alpha
    assert p.ppo.gamma == 0.99  # Reward discount
    assert math.exp(p.ppo.init_log_std) == pytest.approx(0.1)  # Action std, sigma
    assert p.ppo.learn_std is False  # sigma is fixed
    assert p.ppo.gae_lambda is None  # Monte-Carlo estimate (Algorithm 1)
    assert p.ppo.update_agent_steps == 100 * 4  # Update timesteps M x 4 robots
    assert p.ppo.epochs == 80 and p.ppo.minibatches == 1  # K epochs, full batch
    assert p.ppo.normalize_advantages is False and p.ppo.max_grad_norm is None
    assert p.env.max_steps == 1000  # Max timesteps N
    assert p.env.collision_ends == "episode"
    assert p.env.scenario == "square" and p.env.scenario_kwargs == {}  # no noise
    assert p.env.reward["progress_weight"] == 1.0 and p.env.reward["rotation_weight"] == 1.0
    assert p.env.reward["rotation_threshold"] == 0.0
    assert p.env.reward["goal_reward"] == 15.0 and p.env.reward["collision_reward"] == -15.0
    assert p.env.camera == C.section_class("camera")()  # envsim's defaults: the paper's camera
    assert p.rollout.sync is True and p.rollout.fragment_steps == 100
    assert p.run.total_steps == 250 * 1000 * 4  # E episodes x N steps x 4 robots


def test_paper_env_builds_four_robots_with_paper_reward():
    cfg, spec = C.build_env(C.paper().env)
    assert spec.n_robots == 4 and spec.noise.start_xy_m == 0.0
    assert cfg.max_steps == 1000 and cfg.collision_ends == "episode"
    assert cfg.reward.progress_weight == 1.0 and cfg.reward.rotation_threshold == 0.0


def test_default_preset_differs_where_documented():
    d = C.default()
    assert d.ppo.gae_lambda == 0.95 and d.ppo.learn_std and d.ppo.normalize_advantages
    assert d.ppo.max_grad_norm == 0.5 and d.ppo.minibatches > 1
    assert d.env.reward["progress_weight"] == 2.5 and d.env.reward["rotation_threshold"] > 0
    assert d.env.collision_ends == "agent"
    assert d.ppo.anneal_lr and d.ppo.target_kl is not None
    env_cfg, cur = C.build_env(d.env)
    assert isinstance(cur, envsim.Curriculum)
    assert [s.source.name for s in cur.stages] == ["starter", "generalist", "generalist_crowds",
                                                   "generalist_crowds", "generalist_doors",
                                                   "generalist_doors", "generalist_doors_wide"]
    # the last stage's bottlenecks: twice the weight, half with the door anywhere on the wall
    wide = {e.label: e for e in cur.stages[-1].source.entries}
    assert wide["bottleneck_wide"].params["door_offset_m"] == (-3.5, 3.5)
    doors = sum(e.weight for e in cur.stages[-1].source.entries if e.generator == "bottleneck")
    assert doors == 2 * sum(e.weight for e in cur.stages[-2].source.entries
                            if e.generator == "bottleneck")
    assert env_cfg.camera.noise_scale > 0 and env_cfg.camera.dropout > 0
    paper_cfg, _ = C.build_env(C.paper().env)
    assert paper_cfg.camera.noise_scale == 0 and paper_cfg.camera.dropout == 0
    # the default trains a 2 x 100-degree rig; paper keeps one 60-degree camera at 80x64
    c, pc = env_cfg.camera, paper_cfg.camera
    assert (c.width, c.height, c.hfov_deg, c.views) == (160, 40, 200.0, 2)
    assert (pc.width, pc.height, pc.hfov_deg) == (80, 64, 60.0)
    assert not C.paper().ppo.anneal_lr
    # the paper's square alone stays one --set away
    _, square = C.build_env(C.apply(d, C.parse_assignment("env.scenario=square")).env)
    assert isinstance(square, envsim.ScenarioSpec) and square.n_robots == 4


def test_toml_layering_preset_then_file_then_cli(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('preset = "paper"\n[ppo]\nlr = 1e-3\nepochs = 5\n'
                 '[env.reward]\nprogress_weight = 3.0\n[run]\nseed = 7\n')
    cfg = C.resolve(None, f, C.merge(C.parse_assignment("ppo.epochs=9"),
                                     {"run": {"seed": 11}}))
    assert cfg.preset == "paper"
    assert cfg.ppo.lr == 1e-3  # file over preset
    assert cfg.ppo.epochs == 9  # CLI over file
    assert cfg.run.seed == 11
    assert cfg.ppo.clip == 0.2  # untouched preset value
    # tables merge key by key: the file's progress weight, the preset's goal reward
    assert cfg.env.reward["progress_weight"] == 3.0
    assert cfg.env.reward["goal_reward"] == 15.0
    # an explicit --preset wins over the file's preset key
    assert C.resolve("default", f).preset == "default"


@pytest.mark.parametrize("text, key, allowed", [
    ("ppo.lr=-1", "ppo.lr", "(0, 1]"),
    ("ppo.epochs=0", "ppo.epochs", "[1, 1000]"),
    ("ppo.epochs=2.5", "ppo.epochs", "int"),
    ("ppo.clip=1.5", "ppo.clip", "(0, 1]"),
    ("rollout.actors=-2", "rollout.actors", "[0, 4096]"),
    ("run.device=tpu", "run.device", "auto | cpu | cuda"),
    ("env.collision_ends=all", "env.collision_ends", "episode | agent"),
    ("rollout.sync=1", "rollout.sync", "bool"),
])
def test_bad_values_name_key_value_and_range(text, key, allowed):
    with pytest.raises(C.ConfigError) as e:
        C.resolve("default", None, C.parse_assignment(text))
    msg = str(e.value)
    assert key in msg and allowed in msg
    assert text.split("=")[1] in msg


def test_unknown_keys_are_named(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[ppo]\nlearning_rate = 1e-3\n")
    with pytest.raises(C.ConfigError, match="ppo.learning_rate"):
        C.resolve("default", f)
    f.write_text("[optim]\nlr = 1\n")
    with pytest.raises(C.ConfigError, match="optim"):
        C.resolve("default", f)


def test_env_values_rejected_by_envsim_name_the_key():
    with pytest.raises(C.ConfigError, match=r"env\.reward\.goal_radius_m=50\.0 .*allowed 0\.01"):
        C.apply(C.default(), {"env": {"reward": {"goal_radius_m": 50.0}}})
    with pytest.raises(C.ConfigError, match=r"env\.reward\.not_a_weight; allowed: goal_reward"):
        C.apply(C.default(), {"env": {"reward": {"not_a_weight": 1.0}}})
    with pytest.raises(C.ConfigError, match="env.scenario"):
        C.build_env(replace(C.default().env, scenario="hexagon"))


def test_cross_field_check_minibatches():
    with pytest.raises(C.ConfigError, match="ppo.minibatches"):
        C.apply(C.default(), {"ppo": {"update_agent_steps": 4, "minibatches": 8}})


def test_missing_or_malformed_file(tmp_path):
    with pytest.raises(C.ConfigError, match="does not exist"):
        C.resolve("default", tmp_path / "nope.toml")
    (tmp_path / "bad.toml").write_text("[ppo\n")
    with pytest.raises(C.ConfigError, match="not valid TOML"):
        C.resolve("default", tmp_path / "bad.toml")


@pytest.mark.parametrize("name", ["paper", "default"])
def test_resolved_config_round_trip(tmp_path, name):
    cfg = C.resolve(name, None, {"run": {"run_dir": str(tmp_path), "address": "auto"},
                                 "env": {"scenario_kwargs": {"jitter": False}},
                                 "ppo": {"target_kl": 0.02}})
    C.save(cfg, tmp_path / "config.toml")
    back = C.load(tmp_path / "config.toml")
    assert back == cfg
    # A table in the saved file replaces, not merges: dropping a key must survive the trip.
    cfg2 = replace(cfg, env=replace(cfg.env, reward={"progress_weight": 2.0}))
    C.save(cfg2, tmp_path / "config.toml")
    assert C.load(tmp_path / "config.toml") == cfg2


def test_none_spelling_for_optional_fields():
    cfg = C.apply(C.default(), C.parse_assignment('ppo.gae_lambda="none"'))
    assert cfg.ppo.gae_lambda is None
    cfg = C.apply(C.paper(), C.parse_assignment("ppo.gae_lambda=0.9"))
    assert cfg.ppo.gae_lambda == 0.9
    with pytest.raises(C.ConfigError, match="ppo.gae_lambda"):
        C.apply(C.paper(), C.parse_assignment("ppo.gae_lambda=nothing"))


def test_parse_assignment_shapes():
    assert C.parse_assignment("env.reward.progress_weight=2") == {
        "env": {"reward": {"progress_weight": 2}}}
    assert C.parse_assignment("run.address=127.0.0.1:6379") == {
        "run": {"address": "127.0.0.1:6379"}}
    with pytest.raises(C.ConfigError, match="SECTION.KEY=VALUE"):
        C.parse_assignment("lr=1")


def test_actors_inherit_the_users_mujoco_gl_unless_the_config_names_one(monkeypatch):
    from learner.main import actor_env_vars

    d = C.default()
    assert d.run.mujoco_gl is None and C.paper().run.mujoco_gl is None
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    assert actor_env_vars(d)["MUJOCO_GL"] == "osmesa"  # the user's choice reaches the actors
    explicit = C.apply(d, C.parse_assignment("run.mujoco_gl=egl"))
    assert actor_env_vars(explicit)["MUJOCO_GL"] == "egl"
    again = C.loads(C.dumps(d))  # a saved config keeps it unset ("none")
    assert again.run.mujoco_gl is None
    with pytest.raises(C.ConfigError, match="run.mujoco_gl"):
        C.apply(d, C.parse_assignment("run.mujoco_gl=vulkan"))
