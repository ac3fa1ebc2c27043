"""evaluation.suite and evaluate() on scene mixes: real envs, real MuJoCo, few short episodes."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import envsim
from envsim.mix import entry_from_dict
from evaluation.cli import main
from evaluation.core import CONTRACT_KEYS, EvaluationError, episode_ci95
from evaluation.evaluate import evaluate, resolve_policy
from evaluation.suite import aggregate, builtin_suites, load_suite, run_suite

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]

TWO_SCENES = """
name = "two"
validation_seed = 10
test_seed = 20
episodes = 2
max_steps = 60

[[scene]]
label = "square"
generator = "square"

[[scene]]
label = "circle_2_4"
group = "stress"
generator = "circle"
n_robots = [2, 4]
radius_m = 2.0
arena_side_m = 6.0
episodes = 4
"""


@pytest.fixture
def two(tmp_path) -> Path:
    p = tmp_path / "two.toml"
    p.write_text(TWO_SCENES)
    return p


def check_report(r: dict) -> None:
    """A scene report: the contract keys, rates summing to 1, robot-episodes = the robots that
    were in each episode."""
    assert set(CONTRACT_KEYS) <= set(r)
    assert math.isclose(r["success_rate"] + r["collision_rate"] + r["timeout_rate"], 1.0)
    assert sum(r["counts"].values()) == r["robot_episodes"]
    assert r["robot_episodes"] == sum(e["n_robots"] for e in r["per_episode"])
    assert all(len(e["outcomes"]) == e["n_robots"] for e in r["per_episode"])
    assert len(r["per_episode"]) == r["episodes"]
    for key in ("success_rate", "collision_rate"):  # the interval holds the point estimate
        lo, hi = r["ci95"][key]
        assert 0.0 <= lo <= r[key] <= hi <= 1.0


def check_pooled(agg: dict, reports: list[dict]) -> None:
    """An aggregate is the robot-episode-weighted pool of its scenes."""
    n = sum(r["robot_episodes"] for r in reports)
    assert agg["robot_episodes"] == n
    assert agg["episodes"] == sum(r["episodes"] for r in reports)
    for o in ("success", "collision", "timeout"):
        assert agg["counts"][o] == sum(r["counts"][o] for r in reports)
        assert math.isclose(agg[f"{o}_rate"], sum(r[f"{o}_rate"] * r["robot_episodes"]
                                                  for r in reports) / n)
    lo, hi = agg["ci95"]["success_rate"]
    assert lo <= agg["success_rate"] <= hi
    assert agg["ci95"]["success_rate"] == episode_ci95([r["per_episode"] for r in reports])
    steps = sum(r["agent_steps"] for r in reports)
    assert math.isclose(agg["mean_speed"],
                        sum(r["mean_speed"] * r["agent_steps"] for r in reports) / steps)


def test_cli_suite_straight_prints_rows_and_writes_every_scene(two, tmp_path, capsys):
    out = tmp_path / "suite.json"
    assert main(["--suite", str(two), "--policy", "straight", "--json", str(out)]) == 0
    table = capsys.readouterr().out
    for row in ("square", "circle_2_4", "group core", "group stress", "overall"):
        assert row in table
    r = json.loads(out.read_text())
    assert r["suite"] == "two" and r["split"] == "test" and r["seed"] == 20
    assert list(r["scenes"]) == ["square", "circle_2_4"]
    for rep in r["scenes"].values():
        check_report(rep)
        assert rep["settings"]["max_steps"] == 60 and rep["settings"]["seed"] == 20
    sq, circ = r["scenes"]["square"], r["scenes"]["circle_2_4"]
    assert sq["episodes"] == 2 and sq["robot_episodes"] == 8 and sq["group"] == "core"
    assert circ["episodes"] == 4 and circ["group"] == "stress" and circ["source"] == "mix"
    assert circ["scene"]["params"]["n_robots"] == [2, 4]
    check_pooled(r["overall"], [sq, circ])
    check_pooled(r["groups"]["core"], [sq])
    check_pooled(r["groups"]["stress"], [circ])
    assert r["overall"]["scenes"] == ["square", "circle_2_4"]
    assert set(CONTRACT_KEYS) <= set(r["overall"])


def test_a_suite_scored_by_two_processes_is_the_suite_scored_by_one(tmp_path):
    """``jobs=2`` runs each scene in its own spawned process, the shipped checkpoint loaded
    there: every scene's report is the serial one's, in suite order, pooled the same. The
    first scene has fewer robots (so it is submitted second) and more episodes (so it usually
    ends last): the processes finish out of suite order."""
    suite = tmp_path / "uneven.toml"
    suite.write_text("""
name = "uneven"
validation_seed = 10
test_seed = 20
max_steps = 60

[[scene]]
label = "circle_2"
generator = "circle"
n_robots = 2
radius_m = 2.0
arena_side_m = 6.0
episodes = 5

[[scene]]
label = "square"
group = "stress"
generator = "square"
episodes = 1
""")
    assert [s.label for s in load_suite(suite).scenes] == ["circle_2", "square"]
    policy = str(ROOT / "policies" / "default.pt")
    serial = run_suite(policy, suite, envs=2)
    seen: list[tuple[int, int]] = []
    both = run_suite(policy, suite, envs=2, jobs=2, progress=lambda d, n: seen.append((d, n)))
    assert list(both["scenes"]) == ["circle_2", "square"] and both["settings"]["jobs"] == 2
    assert seen[0] == (0, 6) and seen[-1] == (6, 6) and len(seen) == 3
    assert sorted(seen) == seen  # (1, 6) when the square ended first, as it usually does

    def same(r: dict) -> dict:
        return {k: v for k, v in r.items() if not k.endswith(("wall_s", "_ms", "per_s"))}

    for label, r in serial["scenes"].items():
        assert same(both["scenes"][label]) == same(r)
    assert same(both["overall"]) == same(serial["overall"])
    assert list(both["groups"]) == list(serial["groups"])
    for g, agg in serial["groups"].items():
        assert same(both["groups"][g]) == same(agg)
    with pytest.raises(EvaluationError, match="needs the policy by name or path"):
        run_suite(resolve_policy("straight"), suite, jobs=2)


def episodes_of(*outcomes: str) -> list[dict]:
    """Report-style per_episode entries: one string of s/c/t letters per episode."""
    word = {"s": "success", "c": "collision", "t": "timeout"}
    return [{"outcomes": [word[x] for x in o]} for o in outcomes]


def test_episode_bootstrap_interval_resamples_episodes_not_robots():
    assert episode_ci95(episodes_of("ssss", "ssss")) == [1.0, 1.0]
    assert episode_ci95(episodes_of("cc", "cc"), "collision") == [1.0, 1.0]
    # 40 episodes of 10 robots, 80 % success either way: all-or-nothing episodes (a circle
    # whose crush takes everyone) are far less certain than 8 of 10 in every episode.
    lumped = episodes_of(*["ssssssssss"] * 32, *["cccccccccc"] * 8)
    spread = episodes_of(*["sssssssscc"] * 40)
    lo_l, hi_l = episode_ci95(lumped)
    assert lo_l < 0.8 < hi_l and hi_l - lo_l > 0.15
    assert episode_ci95(spread) == [0.8, 0.8]
    assert episode_ci95(lumped) == [lo_l, hi_l]  # seeded: a function of the episodes
    # ... and as wide as the binomial interval over the 40 episodes, not over 400 robots
    assert abs((hi_l - lo_l) / 2 - 1.96 * math.sqrt(0.8 * 0.2 / 40)) < 0.03
    # Stratified: each scene keeps its episode count, so a scene that is always solved
    # narrows the pooled interval but never moves it outside [min, max] of the scenes.
    lo_s, hi_s = episode_ci95([lumped, episodes_of(*["ssssssssss"] * 40)])
    assert 0.9 - (0.8 - lo_l) / 2 - 1e-9 <= lo_s < 0.9 < hi_s <= 1.0
    assert all(math.isnan(v) for v in episode_ci95([]))  # no robot-episodes


def test_orca_suite_counts_only_the_robots_of_each_episode(two):
    r = run_suite("orca", two, split="validation")
    assert r["seed"] == 10 and r["policy"] == "orca"
    circ = r["scenes"]["circle_2_4"]
    for rep in r["scenes"].values():
        check_report(rep)
    drawn = [e["n_robots"] for e in circ["per_episode"]]
    assert len(set(drawn)) > 1 and set(drawn) <= {2, 3, 4}  # envs have room for 4
    assert circ["robot_episodes"] == sum(drawn) < 4 * circ["episodes"]
    assert circ["n_robots_range"] == [min(drawn), max(drawn)]
    # Robot i took part only in the episodes that placed more than i robots.
    assert [p["episodes"] for p in circ["per_robot"]] == \
        [sum(d > i for d in drawn) for i in range(max(drawn))]
    check_pooled(r["overall"], list(r["scenes"].values()))


def test_validation_and_test_seeds_give_different_episodes(two):
    val = run_suite("straight", two, split="validation", episodes=2, max_steps=3)
    test = run_suite("straight", two, split="test", episodes=2, max_steps=3)
    again = run_suite("straight", two, split="test", episodes=2, max_steps=3)
    assert (val["seed"], test["seed"]) == (10, 20)
    for label in ("square", "circle_2_4"):
        v, t = val["scenes"][label]["per_episode"], test["scenes"][label]["per_episode"]
        assert {e["seed"] for e in v}.isdisjoint(e["seed"] for e in t)
        # Three steps barely move the robots: the gaps are the drawn starts'.
        assert [e["min_separation_m"] for e in v] != [e["min_separation_m"] for e in t]
        assert again["scenes"][label]["per_episode"] == t  # and each split is reproducible
    custom = run_suite("straight", two, seed=7, episodes=1, max_steps=2, scenes=["square"])
    assert custom["split"] == "custom" and list(custom["scenes"]) == ["square"]


def test_builtin_suites_cover_the_scene_classes():
    assert {"standard", "validation", "tiny"} <= set(builtin_suites())
    std = load_suite("standard")
    assert std.validation_seed != std.test_seed
    by = {s.label: s for s in std.scenes}
    gens = {s.generator for s in std.scenes}
    assert gens == set(envsim.FAMILIES)
    assert by["square"].source.max_arena_side_m == 10.0
    assert sorted(s.source.max_robots for s in std.scenes if s.generator == "circle") == \
        [6, 10, 16, 20]
    stress = [s for s in std.scenes if s.group == "stress"]
    assert {s.source.max_robots for s in stress} == {20, 14}
    assert any(s.params.get("n_obstacles") == (3, 5) for s in std.scenes if s.params)
    val = load_suite("validation")
    assert 6 <= len(val.scenes) <= 8 and val.validation_seed != val.test_seed
    assert all(s.max_steps == 500 and s.episodes <= 10 for s in val.scenes)
    assert {s.generator for s in val.scenes} == set(envsim.FAMILIES)


@pytest.mark.parametrize("patch, words", [
    ({"scene[1]": 'n_robot = 3'}, ["scene[1]", "'circle_2_4'", "n_robot"]),
    ({"scene[1]": 'episodes = 0'}, ["scene[1]", "episodes = 0", ">= 1"]),
    ({"scene[0]": 'generator = "hexagon"'}, ["scene[0]", "'hexagon'", "bottleneck"]),
    ({"top": 'test_seed = 10'}, ["validation_seed", "test_seed", "differ"]),
    ({"top": 'episods = 3'}, ["episods", "allowed"]),
    ({"scene[1]": 'group = 3'}, ["scene[1]", "group = 3"]),
    ({"scene[1]": 'label = "square"'}, ["scene[1]", "'square'", "unique"]),
])
def test_bad_suite_file_names_the_scene_and_field(tmp_path, patch, words):
    text = TWO_SCENES
    for where, line in patch.items():
        if where == "top":
            key = line.split(" =")[0]
            text = "\n".join(x for x in text.splitlines() if not x.startswith(key + " "))
            text = line + "\n" + text
        else:
            i = int(where[6])
            parts = text.split("[[scene]]\n")
            key = line.split(" =")[0]
            body = "\n".join(x for x in parts[i + 1].splitlines() if not x.startswith(key + " "))
            parts[i + 1] = line + "\n" + body + "\n"
            text = "[[scene]]\n".join(parts)
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(EvaluationError) as e:
        load_suite(p)
    for w in words:
        assert w in str(e.value)
    assert str(p) in str(e.value)


def test_a_suite_extends_another_changing_and_adding_scenes_by_label(tmp_path):
    (tmp_path / "scenes").mkdir()
    (tmp_path / "scenes" / "pair.toml").write_text(
        'name = "pair"\narena_side_m = 10.0\n[[robots]]\nstart = [-3.0, 0.0, 0.0]\n'
        'goal = [3.0, 0.0]\n[[robots]]\nstart = [3.0, 1.0, 3.1]\ngoal = [-3.0, 1.0]\n')
    base = tmp_path / "base.toml"
    base.write_text('name = "base"\ndescription = "b"\nvalidation_seed = 1\ntest_seed = 2\n'
                    'episodes = 7\n[[scene]]\nlabel = "pair"\nfile = "scenes/pair.toml"\n'
                    '[[scene]]\ngenerator = "swap"\n')
    sub = tmp_path / "sub"
    sub.mkdir()
    child = sub / "more.toml"
    child.write_text('extends = "../base.toml"\nepisodes = 3\n[[scene]]\nlabel = "swap"\n'
                     'episodes = 9\n[[scene]]\nlabel = "c6"\ngenerator = "circle"\n'
                     'n_robots = 6\n')
    st = load_suite(child)
    assert st.name == "more" and st.description == "b" and st.validation_seed == 1
    assert [(x.label, x.episodes) for x in st.scenes] == [("pair", 3), ("swap", 9), ("c6", 3)]
    assert st.scenes[0].source.n_robots == 2  # the base's file, relative to the base
    std = load_suite("standard")
    (tmp_path / "all.toml").write_text('extends = "standard"\n')
    assert load_suite(tmp_path / "all.toml").scenes == std.scenes
    for text, words in {'extends = "nope.toml"\n': ["'nope.toml'", "neither a built-in"],
                        'extends = 3\n': ["extends = 3", "standard"],
                        'extends = "standard"\n[[scene]]\ngenerator = "swap"\n':
                            ["scene[0] needs a label", "'square'"],
                        'extends = "loop.toml"\n': ["in a loop"]}.items():
        bad = tmp_path / "loop.toml"
        bad.write_text(text)
        with pytest.raises(EvaluationError) as e:
            load_suite(bad)
        assert all(w in str(e.value) for w in words), str(e.value)


def test_unknown_suite_exits_2_with_one_line_naming_the_suites():
    p = subprocess.run([sys.executable, "-m", "evaluation", "--policy", "straight",
                        "--suite", "nope"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert "'nope'" in lines[0] and "standard" in lines[0] and "validation" in lines[0]


@pytest.mark.parametrize("argv, words", [
    (["--suite", "tiny", "--scenario", "square"], ["--scenario", "--suite"]),
    (["--suite", "tiny", "--split", "test", "--seed", "3"], ["--split", "--seed"]),
    (["--split", "validation"], ["--split", "--suite"]),
    (["--scenario", "swap", "--scenes", "swap"], ["--scenes", "--suite"]),
    (["--suite", "tiny", "--scenes", "square,nope"], ["nope", "square", "swap"]),
    (["--scenario", "swap", "--jobs", "2"], ["--jobs", "--suite", "--envs"]),
    (["--suite", "tiny", "--jobs", "0"], ["--jobs 0", "integer >= 1"]),
    (["--suite", "tiny", "--jobs", "2", "--sensor", "64x48@60"], ["--sensor", "--jobs 2"]),
])
def test_suite_option_conflicts_exit_2(argv, words, capsys):
    assert main(["--policy", "straight", *argv]) == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err


def test_evaluate_takes_a_mix_a_family_name_and_a_mix_file(tmp_path):
    entry = entry_from_dict({"generator": "circle", "n_robots": [2, 4], "radius_m": 2.0,
                             "arena_side_m": 6.0}, "test")
    mix = envsim.SceneMix("circles", (entry,))
    r = evaluate("straight", mix, 3, max_steps=40, seed=1, envs=2, plot_dir=tmp_path / "p",
                 gif_episodes=0)
    check_report(r)
    assert r["scenario"] == "circles" and r["scene_counts"] == {"circle": 3}
    assert (tmp_path / "p" / "trajectories.png").is_file()
    one = evaluate("straight", mix, 3, max_steps=40, seed=1)  # the same episodes with one env
    assert one["per_episode"] == r["per_episode"]

    fam = evaluate("straight", "bottleneck", 1, max_steps=20, seed=0)
    check_report(fam)
    assert fam["scenario"] == "bottleneck" and fam["source"] == "mix"
    with pytest.raises(EvaluationError, match="--n-robots"):
        evaluate("straight", "bottleneck", 1, n_robots=3)

    f = tmp_path / "mix.toml"
    f.write_text('name = "pairs"\n[[scene]]\ngenerator = "swap"\n[[scene]]\n'
                 'generator = "crossing"\nn_per_flow = 1\n')
    m = evaluate("straight", str(f), 2, max_steps=20, seed=0)
    check_report(m)
    assert m["scenario"] == "pairs"
    assert main(["--policy", "straight", "--scenario", str(f), "--episodes", "1",
                 "--max-steps", "5", "--quiet"]) == 0


def test_run_suite_takes_a_policy_net_with_its_env_config(two):
    from actors import PolicyNet

    cfg = envsim.EnvConfig(camera=envsim.CameraConfig(max_range_m=3.0))
    net = PolicyNet(cfg.camera.spec)
    r = run_suite(net, two, episodes=1, max_steps=3, env_config=cfg, details=False)
    assert r["policy_kind"] == "network"
    for rep in r["scenes"].values():
        assert "per_episode" not in rep and set(CONTRACT_KEYS) <= set(rep)
    assert r["overall"] == aggregate(list(r["scenes"].values()))


def test_checkpoint_of_a_mix_run_evaluates_on_its_mix_and_on_a_suite(tmp_path, two):
    # The default preset trains a curriculum ending in the generalist mix: evaluate()
    # defaults to that last stage, and
    # run_suite() loads the checkpoint once and uses its camera on every scene.
    from learner import config as C
    from learner.collect import SerialCollector
    from learner.display import Display
    from learner.learner import Learner
    from learner.rundir import RunDir
    from learner.trainer import Trainer

    cfg = C.apply(C.default(), {"run": {"run_dir": str(tmp_path / "run")},
                                "rollout": {"actors": 0},
                                "env": {"camera": {"max_range_m": 3.0}}})
    env_cfg, source = C.build_env(cfg.env)
    assert isinstance(source, envsim.Curriculum)
    assert isinstance(source.stages[-1].source, envsim.SceneMix)
    run = RunDir(tmp_path / "run")
    run.create(cfg)
    learner = Learner(env_cfg.camera.spec, cfg.ppo, seed=0)
    Trainer(cfg, run, learner, SerialCollector(lambda i: _NoWorker()), 10.0,
            Display(1, enabled=False)).checkpoint()

    r = evaluate(str(run.path), None, 2, max_steps=4, seed=5)
    check_report(r)
    # a curriculum run is scored on its last stage's mix
    assert r["scenario"] == source.stages[-1].source.name == "generalist_doors_wide"
    assert r["source"] == "mix"
    s = run_suite(str(run.path), two, episodes=1, max_steps=3)
    assert s["policy_kind"] == "network" and s["checkpoint_update"] == 0
    for rep in s["scenes"].values():
        check_report(rep)
        assert rep["env"]["camera"]["max_range_m"] == 3.0


class _NoWorker:
    """The Trainer's checkpoint needs a collector, not its envs."""

    def close(self) -> None:
        pass


def test_cli_scenes_picks_labels(tmp_path):
    out = tmp_path / "two.json"
    assert main(["--policy", "straight", "--suite", "tiny", "--scenes", "swap", "--episodes",
                 "1", "--max-steps", "20", "--quiet", "--json", str(out)]) == 0
    assert list(json.loads(out.read_text())["scenes"]) == ["swap"]
