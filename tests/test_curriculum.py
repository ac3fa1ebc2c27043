"""Curriculum: stages of scene distributions, their TOML, and a real run that moves on."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

import envsim
from actors import RolloutWorker
from envsim.mix import Curriculum, Stage, load_curriculum
from learner import config as C
from tests.test_main_smoke import cli


def two_stages(tmp_path, until: str = "until_agent_steps = 40") -> str:
    p = tmp_path / "cur.toml"
    p.write_text(f'name = "two"\n[[stage]]\nscenario = "swap"\n{until}\n'
                 '[[stage]]\nscenario = "crossing"\n')
    return str(p)


def test_stage_conditions():
    a, b = envsim.build_source("swap"), envsim.build_source("crossing")
    cur = Curriculum("c", (Stage(a, until_agent_steps=100), Stage(a, until_success=0.8),
                           Stage(b)))
    assert cur.max_robots == 8  # crossing: up to 2 x 4
    assert not cur.ends(0, 99, 1.0) and cur.ends(0, 100, 0.0)
    assert not cur.ends(1, 10**9, 0.79) and cur.ends(1, 0, 0.8)
    assert not cur.ends(1, 0, None)
    assert not cur.ends(2, 10**9, 1.0)  # the last stage never ends
    with pytest.raises(envsim.ScenarioError, match="until_agent_steps or until_success"):
        Curriculum("c", (Stage(a), Stage(b)))


def test_curriculum_toml_and_errors(tmp_path):
    cur = envsim.build_source(two_stages(tmp_path))
    assert isinstance(cur, Curriculum) and len(cur.stages) == 2
    assert cur.stages[0].until_agent_steps == 40 and cur.stages[1].label == "crossing"
    for body, needle in {
        '[[stage]]\nscenario = "spiral"\nuntil_agent_steps = 5\n[[stage]]\nscenario = "swap"':
            "spiral",
        '[[stage]]\nscenario = "swap"\nuntil_agent_steps = 0\n[[stage]]\nscenario = "swap"':
            "until_agent_steps = 0",
        '[[stage]]\nscenario = "swap"\nuntil_success = 2\n[[stage]]\nscenario = "swap"':
            "until_success = 2",
        '[[stage]]\nscenario = "swap"\nspeed = 1': "unknown field",
        '[[stage]]\nuntil_agent_steps = 5': "needs scenario",
    }.items():
        p = tmp_path / "bad.toml"
        p.write_text(body + "\n")
        with pytest.raises(envsim.ScenarioError, match=needle):
            load_curriculum(p)


def test_a_curriculum_extends_another_by_stage_label(tmp_path):
    rig = load_curriculum(envsim.mix.SCENES_DIR / "curriculum_rig.toml")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "one.toml").write_text('name = "one"\n[[scene]]\ngenerator = "swap"\n')
    (tmp_path / "sub" / "base.toml").write_text(
        'name = "base"\n[[stage]]\nscenario = "one.toml"\nuntil_agent_steps = 10\n'
        'reward = { proximity_weight = 0.5, proximity_radius_m = 0.4 }\n'
        '[[stage]]\nlabel = "last"\nscenario = "crossing"\n')
    child = tmp_path / "child.toml"
    child.write_text(
        'name = "child"\nextends = "sub/base.toml"\n'
        '[[stage]]\nlabel = "one.toml"\nreward = { proximity_radius_m = 0.2 }\n'
        '[[stage]]\nlabel = "last"\nuntil_agent_steps = 30\n'
        '[[stage]]\nlabel = "new"\nscenario = "corridor"\n')
    cur = load_curriculum(child)
    assert cur.name == "child" and [st.label for st in cur.stages] == ["one.toml", "last", "new"]
    first, last, new = cur.stages
    # the base's relative scene path is resolved next to the base, not the child
    assert first.source.name == "one" and first.until_agent_steps == 10
    assert dict(first.reward) == {"proximity_weight": 0.5, "proximity_radius_m": 0.2}
    assert last.source.name == "crossing" and last.until_agent_steps == 30
    assert new.source.name == "corridor" and new.reward == ()
    # a built-in base by name; the preset's stages as they are, then the child's
    last = rig.stages[-1].label
    (tmp_path / "rig.toml").write_text(
        f'extends = "curriculum_rig"\n[[stage]]\nlabel = "{last}"\nuntil_agent_steps = 9000000\n'
        'reward = { step_reward = -0.05 }\n'
        '[[stage]]\nlabel = "extra"\nscenario = "generalist_doors"\n')
    ext = load_curriculum(tmp_path / "rig.toml")
    n = len(rig.stages)
    assert ext.name == "rig" and len(ext.stages) == n + 1
    assert ext.stages[:n - 1] == rig.stages[:n - 1]
    assert dict(ext.stages[n - 1].reward) == {**dict(rig.stages[-1].reward), "step_reward": -0.05}
    assert ext.stages[n - 1].until_agent_steps == 9000000
    assert rig.stages[-1].until_agent_steps is None
    assert ext.stages[n].label == "extra" and ext.stages[n].reward == ()
    # errors name the file and what is allowed
    for body, match in (
            ('extends = "nope"\n[[stage]]\nlabel = "x"\nscenario = "swap"\n',
             "extends = 'nope' is not a curriculum; allowed: .*curriculum_rig"),
            ('extends = "generalist"\n[[stage]]\nlabel = "x"\nscenario = "swap"\n',
             "extends = 'generalist' is not a curriculum"),
            ('extends = "curriculum_rig"\n[[stage]]\nscenario = "swap"\n',
             r"stage\[0\] needs a label .* extends"),
            ('extends = 3\n[[stage]]\nlabel = "x"\nscenario = "swap"\n',
             "extends = 3; allowed"),
            ('extends = "bad.toml"\n[[stage]]\nlabel = "x"\nscenario = "swap"\n',
             "in a loop")):
        bad = tmp_path / "bad.toml"
        bad.write_text(body)
        with pytest.raises(envsim.ScenarioError, match=match):
            load_curriculum(bad)
    # a new stage without a scenario is not made up
    bad.write_text('extends = "curriculum_rig"\n[[stage]]\nlabel = "x"\n')
    with pytest.raises(envsim.ScenarioError, match=r"stage\[\d+\] needs scenario"):
        load_curriculum(bad)


def test_worker_moves_to_the_next_stage_at_its_next_episodes(tmp_path):
    cur = envsim.build_source(two_stages(tmp_path))
    w = RolloutWorker(0, envsim.EnvConfig(max_steps=3), cur, n_envs=2, fragment_steps=4,
                      seed=0)
    try:
        assert w.n_agents == 8  # room for the crossing stage from the start
        w.collect()
        assert {env.spec.name for env in w.envs} == {"swap"}
        w.set_stage(1)
        w.collect()
        assert {env.spec.name for env in w.envs} == {"crossing"}
        assert w.stats()["stage"] == 1
        with pytest.raises(ValueError, match="stage=2"):
            w.set_stage(2)
    finally:
        w.close()


def test_a_stage_overrides_the_reward_while_it_lasts(tmp_path):
    p = tmp_path / "cur.toml"
    p.write_text('name = "two"\n[[stage]]\nscenario = "swap"\nuntil_agent_steps = 40\n'
                 '[[stage]]\nscenario = "crossing"\n'
                 'reward = { collision_reward = -25.0, proximity_radius_m = 0.4, '
                 'proximity_weight = 0.3 }\n')
    cur = envsim.build_source(str(p))
    base = envsim.RewardConfig(progress_weight=2.5)
    assert cur.stages[0].reward_config(base) == base
    r = cur.stages[1].reward_config(base)
    assert (r.collision_reward, r.proximity_weight, r.progress_weight) == (-25.0, 0.3, 2.5)
    w = RolloutWorker(0, envsim.EnvConfig(max_steps=3, reward=base), cur, n_envs=2,
                      fragment_steps=4, seed=0)
    try:
        assert {env.config.reward for env in w.envs} == {base}
        w.set_stage(1)
        assert {env.config.reward for env in w.envs} == {r}
        w.collect()
    finally:
        w.close()
    for body, needle in {'reward = { speed = 1 }': "unknown reward field",
                         'reward = { proximity_weight = -1 }': "proximity_weight",
                         'reward = 3': "a table of env.reward"}.items():
        p.write_text(f'[[stage]]\nscenario = "swap"\n{body}\n')
        with pytest.raises(envsim.ScenarioError, match=needle):
            load_curriculum(p)


@pytest.mark.parametrize("name", ["curriculum", "curriculum_rig"])
def test_the_default_curricula_end_in_ever_more_careful_stages(name):
    cur = envsim.build_source(name)
    labels = ["starter", "generalist", "careful", "cautious"]
    assert [st.label for st in cur.stages] == labels + (["doors", "brisk", "patient"]
                                                        if name == "curriculum_rig" else [])
    base = envsim.RewardConfig()
    careful, cautious = (st.reward_config(base) for st in cur.stages[2:4])
    assert careful.uses_proximity and careful.collision_reward < base.collision_reward
    assert cautious.collision_reward < careful.collision_reward
    assert cautious.proximity_radius_m > careful.proximity_radius_m
    assert cur.stages[2].until_agent_steps < C.default().run.total_steps
    assert cur.max_robots == 20
    assert not cautious.uses_static_proximity
    if name == "curriculum_rig":  # the last stage: doors weighted up, walls count as near misses,
        doors = cur.stages[4].reward_config(base)  # robots as near misses in time to collision
        assert doors.uses_static_proximity and doors.proximity_static_radius_m < 0.6
        assert doors.proximity_ttc_s > 0 and doors.proximity_radius_m < cautious.proximity_radius_m
        assert not cautious.proximity_ttc_s
        assert cur.stages[3].until_agent_steps < C.default().run.total_steps
        # then the same with a price on time (release 10), before the run's end
        brisk = cur.stages[5].reward_config(base)
        assert brisk.step_reward < 0 and not doors.step_reward
        assert brisk == replace(doors, step_reward=brisk.step_reward)
        assert cur.stages[4].until_agent_steps < C.default().run.total_steps
        weights = {s.label: s.weight for s in envsim.build_source("generalist_doors").entries}
        crowds = {s.label: s.weight for s in envsim.build_source("generalist_crowds").entries}
        assert weights["bottleneck"] > crowds["bottleneck"]


@pytest.mark.slow
def test_training_run_moves_through_the_stages_and_resumes_in_its_stage(tmp_path):
    run_dir = tmp_path / "run"
    args = ("--actors", "0", "--envs-per-actor", "1", "--fragment-steps", "8",
            "--update-agent-steps", "16", "--run-dir", str(run_dir), "--checkpoint-every", "1",
            "--set", f"env.scenario={two_stages(tmp_path)!r}".replace("'", '"'),
            "--set", "env.max_steps=6")
    out = cli(*args, "--total-steps", "120")
    assert out.returncode == 0, out.stderr[-2000:]
    rows = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]
    stages = [r["curriculum/stage"] for r in rows]
    assert stages[0] == 0 and stages[-1] == 1 and stages == sorted(stages)
    first_1 = stages.index(1)
    assert rows[first_1]["agent_steps"] >= 40 > rows[first_1 - 1]["agent_steps"]
    actors = json.loads((run_dir / "actors.json").read_text())
    assert actors["actors"][0]["stats"]["stage"] == 1
    out = cli("--resume", "--run-dir", str(run_dir), "--total-steps", "160")
    assert out.returncode == 0, out.stderr[-2000:]
    rows = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["agent_steps"] >= 160 and rows[-1]["curriculum/stage"] == 1
    assert np.all(np.diff([r["update"] for r in rows]) == 1)
