"""env.reward and env.camera: typed sections made from envsim's own dataclasses, checked field
by field, with help, and the TOML of older runs and checkpoints still loading."""

from __future__ import annotations

import pickle
from dataclasses import MISSING, fields

import pytest

import envsim
from learner import config as C
from learner.main import build_parser, main

TARGETS = {"reward": envsim.RewardConfig, "camera": envsim.CameraConfig}


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_a_section_has_envsims_fields_defaults_and_help(name):
    cls, target = C.section_class(name), TARGETS[name]
    assert [f.name for f in fields(cls)] == [f.name for f in fields(target)]
    assert cls() == cls(**{f.name: f.default for f in fields(target)})
    assert cls().to_envsim() == target()
    for f in fields(target):
        assert f.default is not MISSING, f.name
        assert f.metadata.get("help"), f"envsim.{target.__name__}.{f.name} has no help"
        text = C.help_text(f"env.{name}", f.name)
        assert f.metadata["help"] in text and f"env.{name}.{f.name}" in dict(C.all_keys())


def test_presets_hold_typed_sections_that_are_also_mappings():
    d = C.default()
    assert isinstance(d.env.reward, C.RewardSection)
    assert isinstance(d.env.camera, C.CameraSection)
    assert d.env.reward.progress_weight == d.env.reward["progress_weight"] == 2.5
    assert d.env.camera.views == 2 and dict(d.env.camera)["hfov_deg"] == 200.0
    # ``**section`` builds envsim's dataclass, as older call sites do
    assert envsim.CameraConfig(**d.env.camera) == C.build_camera(d.env)
    assert C.build_env(d.env)[0].reward == envsim.RewardConfig(**d.env.reward)
    with pytest.raises(KeyError):
        d.env.reward["fov"]
    assert pickle.loads(pickle.dumps(d)) == d  # Ray ships configs to the validator by pickle


@pytest.mark.parametrize("text, key, allowed", [
    ("env.reward.step_reward=0.5", "env.reward.step_reward=0.5", "allowed -1..0"),
    ("env.reward.step_reward=fast", "env.reward.step_reward = 'fast'", "allowed: float"),
    ("env.reward.collision_reward=true", "env.reward.collision_reward = True", "allowed: float"),
    ("env.reward.progress_distance=geodesic", "env.reward.progress_distance='geodesic'",
     "allowed: 'auto', 'straight', 'route'"),
    ("env.reward.progress_distance=2", "env.reward.progress_distance = 2", "allowed: auto | "),
    ("env.camera.width=80.5", "env.camera.width = 80.5", "allowed: int"),
    ("env.camera.views=9", "env.camera.views=9", "allowed integers 1..4"),
    ("env.camera.hfov_deg=5", "env.camera.hfov_deg=5", "10..170 per view"),
    ("env.camera.fov=60", "env.camera.fov", "allowed: width, height, hfov_deg"),
    ("env.reward=3", "env.reward = 3", "a table of env.reward.KEY"),
])
def test_bad_section_values_name_the_key_the_value_and_what_is_allowed(text, key, allowed):
    with pytest.raises(C.ConfigError) as e:
        C.apply(C.default(), C.parse_assignment(text), "command line")
    assert key in str(e.value) and allowed in str(e.value), str(e.value)


def test_set_flags_on_section_keys_round_trip():
    cfg = C.resolve("default", None, C.merge(C.parse_assignment("env.camera.hfov_deg=87"),
                                             C.parse_assignment("env.reward.step_reward=-0.03")))
    assert cfg.env.camera.hfov_deg == 87.0 and isinstance(cfg.env.camera.hfov_deg, float)
    assert cfg.env.reward.step_reward == -0.03
    assert cfg.env.reward.progress_weight == 2.5  # merged into the preset's, key by key
    assert cfg.env.camera.views == 2
    assert C.loads(C.dumps(cfg)) == cfg


# How run_config / checkpoint TOML wrote these tables before they were typed: only the keys
# a preset or the user set. A saved table replaces the preset's; envsim's defaults fill it.
OLD_ENV = """
[env.reward]
progress_weight = 2.5
rotation_weight = 0.1
rotation_threshold = 0.7

[env.camera]
width = 120
height = 40
hfov_deg = 120
noise_scale = 1.0
"""


def test_older_partial_tables_load_with_envsims_defaults():
    text = C.dumps(C.default())
    start = text.index("[env.reward]")
    end = text.index("[run]")
    old = text[:start] + OLD_ENV.lstrip() + "\n" + text[end:]
    cfg = C.loads(old)
    assert cfg.env.reward.progress_weight == 2.5
    assert cfg.env.reward.progress_distance == envsim.RewardConfig().progress_distance
    assert cfg.env.camera.hfov_deg == 120.0 and cfg.env.camera.views == 1  # not the preset's 2
    assert C.build_camera(cfg.env) == envsim.CameraConfig(width=120, height=40, hfov_deg=120,
                                                          noise_scale=1.0)
    assert C.loads(C.dumps(cfg)) == cfg


def test_a_curriculum_stage_overrides_the_typed_reward():
    env_cfg, cur = C.build_env(C.default().env)
    brisk = next(st for st in cur.stages if st.reward and dict(st.reward).get("step_reward"))
    staged = brisk.reward_config(env_cfg.reward)
    assert staged.step_reward == dict(brisk.reward)["step_reward"] < 0
    assert staged.progress_weight == env_cfg.reward.progress_weight == 2.5


def test_list_keys_prints_every_section_key_with_help(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--list-keys"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for f in fields(envsim.CameraConfig):
        assert f"env.camera.{f.name}\n    {f.metadata['help']}" in out
    assert "env.reward.step_reward" in out and "run.total_steps" in out


def test_mujoco_gl_flag_choices_and_help_agree():
    parser = build_parser()
    action = next(a for a in parser._actions if "--mujoco-gl" in a.option_strings)
    for choice in action.choices:
        assert choice in action.help
    assert C.resolve("default", None, {"run": {"mujoco_gl": "none"}}).run.mujoco_gl is None
    args = parser.parse_args(["--mujoco-gl", "none"])  # documented, so accepted
    assert args.mujoco_gl == "none"
    with pytest.raises(SystemExit):
        parser.parse_args(["--mujoco-gl", "vulkan"])


def test_total_steps_and_address_help_say_what_happens():
    helps = {a.dest: a.help for a in build_parser()._actions}
    assert "update boundary at or after" in helps["total_steps"]
    assert "420k" not in helps["total_steps"]
    assert "never joins" in helps["address"] and "'auto'" in helps["address"]
