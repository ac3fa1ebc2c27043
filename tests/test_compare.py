"""evaluation.compare: paired differences of two real suite results (straight vs ORCA)."""

from __future__ import annotations

import json

import pytest

from evaluation.compare import compare, main, paired, rate_difference, sign_test_p, significant
from evaluation.suite import run_suite

SUITE = """
name = "pair"
validation_seed = 10
test_seed = 20
episodes = 3
max_steps = 150

[[scene]]
label = "square"
generator = "square"

[[scene]]
label = "circle4"
group = "stress"
generator = "circle"
n_robots = 4
radius_m = 2.0
arena_side_m = 6.0
"""


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    d = tmp_path_factory.mktemp("cmp")
    p = d / "pair.toml"
    p.write_text(SUITE)
    out = {}
    for name, pol, split in (("straight", "straight", "test"), ("orca", "orca", "test"),
                             ("orca_val", "orca", "validation")):
        out[name] = run_suite(pol, p, split=split)
        (d / f"{name}.json").write_text(json.dumps(out[name]))
    return d, out


def test_paired_difference_of_straight_and_orca(results):
    _, r = results
    c = compare(r["orca"], r["straight"])
    assert list(c["rows"]) == ["square", "circle4", "group core", "group stress", "overall"]
    for row in c["rows"].values():
        for o in ("success", "collision"):
            x = row[o]
            assert x["paired"] is True
            assert x["diff"] == pytest.approx(x["a"] - x["b"])
            assert x["ci95"][0] <= x["diff"] <= x["ci95"][1]
    for label in ("square", "circle4"):
        s = c["rows"][label]["success"]
        assert s["a"] == pytest.approx(r["orca"]["scenes"][label]["success_rate"])
        assert s["b"] == pytest.approx(r["straight"]["scenes"][label]["success_rate"])
    assert c["rows"]["overall"]["success"]["a"] == pytest.approx(
        r["orca"]["overall"]["success_rate"])
    assert c["rows"]["circle4"]["collision"]["diff"] < 0  # straight drives into the others
    # A policy against itself on the same episodes: no difference, no interval.
    same = compare(r["orca"], r["orca"])["rows"]["overall"]["success"]
    assert same["diff"] == 0.0 and same["ci95"] == [0.0, 0.0]


def eps(*words, seed0=0):
    """per_episode entries, one string of s/c letters per episode, seeds from seed0."""
    return [{"seed": seed0 + i, "n_robots": len(w), "scene": "x",
             "outcomes": ["success" if ch == "s" else "collision" for ch in w]}
            for i, w in enumerate(words)]


def test_other_seeds_are_resampled_independently(results):
    _, r = results
    a, b = r["orca"]["scenes"]["circle4"], r["orca_val"]["scenes"]["circle4"]
    assert not paired(a["per_episode"], b["per_episode"])
    assert rate_difference([a["per_episode"]], [b["per_episode"]])["paired"] is False
    # The same outcomes under other seeds: paired they would cancel exactly; resampled
    # independently they do not, and the interval shows the episode-to-episode spread.
    words = ["ssss"] * 6 + ["sscc"] * 4
    same = rate_difference([eps(*words)], [eps(*words)])
    other = rate_difference([eps(*words)], [eps(*words, seed0=100)])
    assert same["paired"] is True and same["ci95"] == [0.0, 0.0]
    assert other["paired"] is False and other["sign_test"] is None
    assert other["diff"] == 0.0 and other["ci95"][0] < -0.05 and other["ci95"][1] > 0.05
    # One paired scene and one not: the pooled row says so.
    mixed = rate_difference([eps(*words), eps(*words)], [eps(*words), eps(*words, seed0=100)])
    assert mixed["paired"] == "partly"


def test_lumped_against_spread_episodes_interval_is_wide():
    a = eps(*["ssss"] * 15, *["cccc"] * 5)       # 75 %, all-or-nothing episodes
    b = eps(*["sssc"] * 20)                      # 75 %, the same in every episode
    x = rate_difference([a], [b])
    assert x["diff"] == 0.0 and x["paired"] is True
    assert x["ci95"][0] < -0.1 and x["ci95"][1] > 0.1


def test_few_discordant_episodes_are_not_marked_however_narrow_the_interval():
    assert sign_test_p(0, 0) == 1.0
    assert sign_test_p(5, 0) == pytest.approx(2 / 32)  # 0.0625, as on the suite's crossing
    assert sign_test_p(3, 3) == 1.0 and sign_test_p(10, 0) < 0.01
    # B solves all 50 episodes, A loses one robot in 5 of them: the percentile interval
    # excludes 0, the exact test does not reject, and the row is not marked.
    a = eps(*["sss"] * 45, *["ssc"] * 5)
    b = eps(*["sss"] * 50)
    x = rate_difference([a], [b])
    assert x["ci95"][1] < 0 and x["sign_test"] == {"a_more": 0, "b_more": 5,
                                                    "p": pytest.approx(0.0625)}
    assert not significant(x)
    y = rate_difference([eps(*["sss"] * 38, *["ccc"] * 12)], [b])
    assert significant(y) and y["sign_test"]["b_more"] == 12


def test_scenes_in_one_file_only_are_listed_and_overall_says_common(results):
    _, r = results
    b = {**r["straight"], "scenes": {"square": r["straight"]["scenes"]["square"]}}
    c = compare(r["orca"], b)
    assert c["only_a"] == ["circle4"] and c["only_b"] == []
    assert list(c["rows"]) == ["square", "overall (common scenes)"]
    with pytest.raises(ValueError, match="new.json and old.json have no scene label"):
        compare({"scenes": {"x": {}}}, {"scenes": {"y": {}}}, names=("new.json", "old.json"))


def test_cli_prints_rows_writes_json_and_refuses_bad_input(results, tmp_path, capsys):
    d, _ = results
    out = tmp_path / "diff.json"
    assert main([str(d / "orca.json"), str(d / "straight.json"), "--json", str(out)]) == 0
    table = capsys.readouterr().out
    for row in ("square", "circle4", "group stress", "overall", "A - B"):
        assert row in table
    assert set(json.loads(out.read_text())["rows"]) >= {"square", "overall"}
    bad = tmp_path / "bad.json"
    bad.write_text('{"success_rate": 1.0}')
    assert main([str(bad), str(d / "straight.json")]) == 2
    err = capsys.readouterr().err
    assert "not a suite result" in err and str(bad) in err
    stripped = json.loads((d / "orca.json").read_text())
    for rep in stripped["scenes"].values():
        rep.pop("per_episode")
    (tmp_path / "s.json").write_text(json.dumps(stripped))
    assert main([str(tmp_path / "s.json"), str(d / "straight.json")]) == 2
    err = capsys.readouterr().err
    assert "per_episode" in err and "s.json" in err and "'square'" in err


def test_extra_time_difference_is_the_reports_own_and_pools_scenes(results, tmp_path, capsys):
    d, r = results
    c = compare(r["orca"], r["straight"], pools={"both": ["square", "circle4"]})
    assert list(c["rows"]) == ["square", "circle4", "group core", "group stress", "pool both",
                               "overall"]
    for label in ("square", "circle4"):
        rep = r["orca"]["scenes"][label]
        # each robot's extra time is kept where it succeeded, and averages to the report's
        times = [t for e in rep["per_episode"] for t, o in zip(e["extra_time_s"], e["outcomes"],
                                                              strict=True) if o == "success"]
        assert all(t is None for e in rep["per_episode"]
                   for t, o in zip(e["extra_time_s"], e["outcomes"], strict=True)
                   if o != "success")
        assert sum(times) / len(times) == pytest.approx(rep["extra_time_s"], abs=1e-3)
        x = c["rows"][label]["extra_time"]
        assert x["a"] == pytest.approx(rep["extra_time_s"], abs=1e-3)
        assert x["paired"] is True and x["ci95"][0] <= x["diff"] <= x["ci95"][1]
    # a pool of every scene is the overall row; the overall is the suite's pooled number
    assert c["rows"]["pool both"] == c["rows"]["overall"]
    assert c["rows"]["overall"]["extra_time"]["a"] == pytest.approx(
        r["orca"]["overall"]["extra_time_s"], abs=1e-3)
    # against itself: no difference; shifted by one second: exactly one second, any resample
    same = compare(r["orca"], r["orca"])["rows"]["overall"]["extra_time"]
    assert same["diff"] == 0.0 and same["ci95"] == [0.0, 0.0]
    slow = json.loads(json.dumps(r["orca"]))
    for rep in slow["scenes"].values():
        for e in rep["per_episode"]:
            e["extra_time_s"] = [None if t is None else t + 1.0 for t in e["extra_time_s"]]
    x = compare(slow, r["orca"])["rows"]["overall"]["extra_time"]
    assert x["diff"] == pytest.approx(1.0) and x["ci95"] == pytest.approx([1.0, 1.0])
    # a report from before per-robot times were kept: no extra-time row, the rates still work
    old = json.loads(json.dumps(r["orca"]))
    for rep in old["scenes"].values():
        for e in rep["per_episode"]:
            e.pop("extra_time_s")
    row = compare(old, r["straight"])["rows"]["overall"]
    assert row["extra_time"] is None and row["success"]["paired"] is True
    with pytest.raises(ValueError, match="pool 'p': scenes nope are not in both files"):
        compare(r["orca"], r["straight"], pools={"p": ["square", "nope"]})
    assert main([str(d / "orca.json"), str(d / "straight.json"),
                 "--pool", "both=square,circle4"]) == 0
    out = capsys.readouterr().out
    assert "extra time over the straight line" in out and "pool both" in out
    assert main([str(d / "orca.json"), str(d / "straight.json"), "--pool", "both"]) == 2
    assert "expected NAME=LABEL,LABEL" in capsys.readouterr().err
