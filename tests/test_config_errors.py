"""Config, scene and CLI mistakes (issue 10, item 6): each ends in one clear line naming the
value and what is allowed, and exit 2, before Ray or MuJoCo start."""

from __future__ import annotations

import pytest

import envsim
from learner import config as C
from learner.main import main


def cli_error(capsys, *args) -> str:
    assert main(["--print-config", *args]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


def test_python_booleans_on_the_command_line_are_booleans():
    assert C.parse_assignment("env.scenario_kwargs.jitter=False") == {
        "env": {"scenario_kwargs": {"jitter": False}}}
    assert C.parse_assignment("env.scenario_kwargs.jitter=TRUE")["env"]["scenario_kwargs"][
        "jitter"] is True
    assert C.parse_assignment("run.eval_suite=Falsehood")["run"]["eval_suite"] == "Falsehood"


@pytest.mark.parametrize("source,kwargs", [("circle", {"n_robots": True}),
                                           ("random", {"n_robots": False}),
                                           ("bottleneck", {"n_per_side": True}),
                                           ("circle", {"n_robots": [2, True]})])
def test_a_boolean_is_not_a_robot_count(source, kwargs):
    with pytest.raises(envsim.ScenarioError, match="boolean|single value"):
        envsim.build_source(source, **kwargs)


def test_a_string_is_not_a_boolean():
    with pytest.raises(envsim.ScenarioError, match="true or false"):
        envsim.build_source("square", jitter="False")


def test_absurd_reward_weights_are_refused(capsys):
    err = cli_error(capsys, "--set", "env.reward.progress_weight=1e300")
    assert "progress_weight" in err and "allowed" in err
    envsim.RewardConfig(progress_weight=2.5)  # sane values still load


def test_unknown_reward_and_camera_keys_name_the_allowed_ones(capsys):
    err = cli_error(capsys, "--set", "env.reward.foo=1")
    assert "env.reward.foo" in err and "progress_weight" in err
    err = cli_error(capsys, "--set", "env.camera.fov=60")
    assert "env.camera.fov" in err and "hfov_deg" in err


def test_oversized_renders_are_refused(capsys):
    err = cli_error(capsys, "--set", "env.camera.width=1024", "--set", "env.camera.height=1024",
                    "--set", "env.camera.render_scale=16")
    assert "16384x16384" in err and "4096" in err


def test_config_files_that_are_not_toml_text(tmp_path, capsys):
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(b'[run]\nrun_dir = "caf\xe9"\n')
    err = cli_error(capsys, "--config", str(bad))
    assert "UTF-8" in err and "latin1.toml" in err
    err = cli_error(capsys, "--config", str(tmp_path))
    assert "directory" in err


def test_the_default_preset_trains_a_toml_scene(tmp_path, capsys):
    scene = tmp_path / "pair.toml"
    scene.write_text('name = "pair"\narena_side_m = 8.0\n'
                     '[[robots]]\nstart = [-3.0, 0.0, 0.0]\ngoal = [3.0, 0.0]\n'
                     '[[robots]]\nstart = [3.0, 0.0, 3.14159]\ngoal = [-3.0, 0.0]\n')
    assert main(["--print-config", "--set", f'env.scenario="{scene}"']) == 0
    assert str(scene) in capsys.readouterr().out
