"""evaluation.select: candidates of a real (tiny) run, scored on the validation split."""

from __future__ import annotations

import json
import shutil

import pytest

from evaluation.core import EvaluationError, load_policy
from evaluation.select import (
    bar_key,
    candidates,
    main,
    misses,
    rank_key,
    select,
    speed_scenes,
    still_running,
)
from learner.main import main as train


@pytest.fixture(scope="module")
def run(tiny_args, tmp_path_factory):
    d = tmp_path_factory.mktemp("select") / "run"
    assert train([*tiny_args, "--run-dir", str(d), "--total-steps", "48"]) == 0
    ck = d / "checkpoints"
    shutil.copy(ck / "ckpt_000002.pt", ck / "best.pt")  # as if validation had picked 2
    return d


def test_candidates_are_best_the_last_numbered_and_latest_one_per_update(run):
    ck = run / "checkpoints"
    assert [p.name for p in candidates(run, last=1)] == ["best.pt", "ckpt_000003.pt"]
    assert [p.name for p in candidates(run, last=2)] == ["ckpt_000002.pt", "ckpt_000003.pt"]
    assert [p.name for p in candidates(run, last=0)] == ["best.pt", "latest.pt"]
    assert (ck / "latest.pt").is_file()
    with pytest.raises(EvaluationError, match="no checkpoints/ directory"):
        candidates(run / "checkpoints")
    with pytest.raises(EvaluationError, match="--last -1"):
        candidates(run, last=-1)


def test_the_best_validated_snapshots_are_kept_and_are_candidates(run, tmp_path):
    """run.keep_best: the K best validated snapshots stay as best_<update>.pt (the newer
    first on a tie, a lower score pruned as soon as K better ones exist) and are candidates
    beside best.pt, the last numbered checkpoints and latest.pt."""
    from learner import checkpoint as ckpt

    d = tmp_path / "run"
    shutil.copytree(run, d)
    ck = d / "checkpoints"
    base = ckpt.load_checkpoint(ck / "ckpt_000001.pt")
    for update, score in [(10, 0.5), (20, 0.9), (30, 0.7), (40, 0.9), (50, 0.6)]:
        state = {**base, "update": update, "validation": {"eval/score": score}}
        wrote = ckpt.keep_top(ck, state, keep=2)
        assert (wrote is not None) == (update != 50)  # 30 ranks second until 40 comes
    assert [(s, u) for s, u, _ in ckpt.kept_top(ck)] == [(0.9, 40), (0.9, 20)]
    assert sorted(p.name for p in ck.glob("best_*.pt")) == ["best_000020.pt", "best_000040.pt"]
    (ck / "best_000060.pt").write_bytes(b"not a checkpoint")  # unreadable: ranked last, pruned
    ckpt.keep_top(ck, {**base, "update": 70, "validation": {"eval/score": 0.1}}, keep=2)
    assert not (ck / "best_000060.pt").exists() and not (ck / "best_000070.pt").exists()
    assert [p.name for p in candidates(d, last=1)] == \
        ["best.pt", "ckpt_000003.pt", "best_000020.pt", "best_000040.pt"]


def fake(update, success, core, collision):
    return {"checkpoint_update": update,
            "overall": {"success_rate": success, "collision_rate": collision},
            "groups": {"core": {"success_rate": core}}}


def test_rank_is_overall_then_core_then_fewer_collisions_then_later():
    rows = [fake(1, 0.90, 0.99, 0.0), fake(2, 0.94, 0.90, 0.05), fake(3, 0.94, 0.95, 0.06),
            fake(4, 0.94, 0.95, 0.04), fake(5, 0.94, 0.95, 0.04)]
    assert [r["checkpoint_update"] for r in sorted(rows, key=rank_key, reverse=True)] == \
        [5, 4, 3, 2, 1]


def scened(update, success, core, collision, **scenes):
    """A row with per-scene (success, collisions, extra time) and a stress group."""
    row = fake(update, success, core, collision)
    row["scenes"] = {k: {"group": "stress" if k == "big" else "core", "success_rate": v[0],
                         "collision_rate": v[1], "extra_time_s": v[2]}
                     for k, v in scenes.items()}
    row["groups"]["stress"] = {"success_rate": scenes["big"][0]} if "big" in scenes else None
    if row["groups"]["stress"] is None:
        del row["groups"]["stress"]
    return row


def test_bar_rule_puts_candidates_meeting_the_bar_first_then_the_faster():
    ok = dict(door=(0.95, 0.03, 1.0), big=(0.85, 0.15, 9.0))
    rows = [
        scened(1, 0.99, 0.99, 0.0, door=(0.94, 0.0, 0.5), big=(1.0, 0.0, 0.5)),  # door < 95 %
        scened(2, 0.90, 0.90, 0.1, **{**ok, "door": (0.95, 0.03, 2.0)}),
        scened(3, 0.90, 0.90, 0.1, **ok),                       # meets it, faster than 2
        scened(4, 0.99, 0.99, 0.0, door=(1.0, 0.04, 0.1), big=(1.0, 0.0, 0.1)),  # 4 % coll.
        scened(5, 0.99, 0.99, 0.0, door=(1.0, 0.0, 0.1), big=(0.84, 0.0, 0.1)),  # stress
        scened(6, 0.99, 0.99, 0.0, door=(1.0, 0.0, None), big=(1.0, 0.0, 0.1)),  # untimed
        scened(7, 0.50, 0.50, 0.5, door=(0.5, 0.5, 0.01), big=(0.5, 0.5, 0.01)),  # fast, bad
    ]
    assert misses(rows[2]) == []
    assert misses(rows[0]) == ["door: success 0.940 < 0.95"]
    assert misses(rows[3]) == ["door: collisions 0.040 > 0.03"]
    assert misses(rows[4]) == ["stress: success 0.840 < 0.85"]
    order = sorted(rows, key=lambda r: bar_key(r, ["door"]), reverse=True)
    assert [r["checkpoint_update"] for r in order][:3] == [3, 2, 6]  # 6: inf extra time
    # missed the bar: the success rule, not speed (7 is the fastest, and the worst)
    assert [r["checkpoint_update"] for r in order][3:] == [5, 4, 1, 7]
    # the speed scenes can be any: timed on the stress scene, 2 and 3 tie, the later wins
    assert [r["checkpoint_update"] for r in sorted(rows[1:3], key=lambda r: bar_key(r, ["big"]),
                                                   reverse=True)] == [3, 2]


def test_a_speed_target_picks_the_safest_fast_enough_candidate_not_the_fastest():
    ok = dict(big=(0.9, 0.1, 3.0))
    rows = [
        scened(1, 0.99, 0.99, 0.00, door=(1.00, 0.00, 2.0), **ok),  # safest, but too slow
        scened(2, 0.97, 0.97, 0.02, door=(0.96, 0.03, 1.0), **ok),  # the fastest, at the edge
        scened(3, 0.98, 0.98, 0.01, door=(0.98, 0.01, 1.4), **ok),  # fast enough, safer
        scened(4, 0.98, 0.98, 0.01, door=(0.98, 0.01, 1.5), **ok),  # at the target, the later
        scened(5, 0.99, 0.99, 0.00, door=(0.94, 0.00, 0.5), **ok),  # misses the bar
    ]
    def order(speed_max):
        return [r["checkpoint_update"] for r in sorted(
            rows, key=lambda r: bar_key(r, ["door"], speed_max), reverse=True)]
    assert order(None) == [2, 3, 4, 1, 5]      # the fastest first
    assert order(1.5) == [4, 3, 2, 1, 5]       # 3 and 4 tie on success: the later update
    assert order(1.45) == [3, 2, 4, 1, 5]      # under the target by success, then by speed
    assert order(0.9) == [2, 3, 4, 1, 5]       # none fast enough: the bar rule's order
    for bad in (0, -1.0, float("nan"), float("inf"), True):
        with pytest.raises(EvaluationError, match="--speed-max .* is invalid"):
            select(["x.pt"], "standard", rule="bar", speed_max=bad)
    with pytest.raises(EvaluationError, match="--speed-max 0 is invalid"):
        select(["x.pt"], "standard", rule="bar", speed_max=0)
    with pytest.raises(EvaluationError, match="add --rule bar"):
        select(["x.pt"], "standard", speed_max=2.0)


def test_select_passes_the_speed_target_to_the_ranking(monkeypatch):
    import evaluation.select as sel
    ok = dict(big=(0.9, 0.1, 3.0))
    rows = {"fast.pt": scened(1, 0.97, 0.97, 0.02, door=(0.96, 0.03, 1.0), **ok),
            "safe.pt": scened(2, 0.99, 0.99, 0.00, door=(0.99, 0.00, 1.4), **ok)}
    def score(path, *a):  # a scored row without evaluating: the ranking is under test
        return {**rows[path], "path": path, "update": rows[path]["checkpoint_update"]}
    monkeypatch.setattr(sel, "_score", score)
    monkeypatch.setattr(sel, "speed_scenes", lambda suite, labels=None: ["door"])
    plain = select(list(rows), "tiny", rule="bar")
    target = select(list(rows), "tiny", rule="bar", speed_max=1.5)
    assert plain["pick"] == "fast.pt" and target["pick"] == "safe.pt"
    assert target["speed_max"] == 1.5 and "speed_max" not in plain
    assert select(list(rows), "tiny", rule="bar", speed_max=0.5)["pick"] == "fast.pt"


def test_speed_scenes_default_to_the_suites_circles_and_refuse_unknown_labels():
    assert speed_scenes("standard") == ["circle6", "circle10", "circle16", "circle20"]
    assert speed_scenes("tiny", ["swap"]) == ["swap"]
    with pytest.raises(EvaluationError, match="no circle scene"):
        speed_scenes("tiny")
    with pytest.raises(EvaluationError, match=r"no scene\(s\) \['circle9'\].*its scenes"):
        speed_scenes("standard", ["circle6", "circle9"])
    with pytest.raises(EvaluationError, match="names no scene; allowed: labels among square"):
        speed_scenes("standard", [])
    with pytest.raises(EvaluationError, match="--rule 'fastest'"):
        select(["x.pt"], "tiny", rule="fastest")


def test_select_scores_on_validation_seeds_and_picks_by_the_rule(run):
    paths = candidates(run, last=2)
    r = select(paths, "tiny", episodes=1, envs=1)
    assert r["split"] == "validation" and r["pick"] == r["candidates"][0]["path"]
    assert sorted(c["update"] for c in r["candidates"]) == [2, 3]
    keys = [rank_key({**c, "checkpoint_update": c["update"]}) for c in r["candidates"]]
    assert keys == sorted(keys, reverse=True)
    assert all(c["seed"] == 1 for c in r["candidates"])  # tiny's validation_seed, not test
    assert all(set(c["scenes"]) == {"square", "swap"} for c in r["candidates"])
    b = select(paths, "tiny", episodes=1, envs=1, rule="bar", speed_labels=["square"])
    assert b["speed_scenes"] == ["square"] and "bar" in b["rule"]
    for c in b["candidates"]:  # the same scores, with the bar's verdict and the speed
        same = next(x for x in r["candidates"] if x["path"] == c["path"])
        assert c["scenes"] == same["scenes"] and c["misses"] == misses(c)
        assert c["speed_s"] == c["scenes"]["square"]["extra_time_s"]  # None if untimed
    keys = [bar_key({**c, "checkpoint_update": c["update"]}, ["square"])
            for c in b["candidates"]]
    assert keys == sorted(keys, reverse=True) and b["pick"] == b["candidates"][0]["path"]


def test_jobs_score_candidates_in_parallel_processes_alike(run):
    paths = candidates(run, last=2)
    serial = select(paths, "tiny", episodes=1, envs=1)
    both = select(paths, "tiny", episodes=1, envs=1, jobs=2)
    def scores(x):  # everything but the clock
        if isinstance(x, dict):
            return {k: scores(v) for k, v in x.items() if "wall_s" not in k and "per_s" not in k}
        return [scores(v) for v in x] if isinstance(x, list) else x

    # deterministic episodes: the same scores, the same order and pick
    assert both["pick"] == serial["pick"] and scores(both) == scores(serial)
    with pytest.raises(EvaluationError, match="--jobs 0"):
        select(paths, "tiny", jobs=0)


def test_cli_writes_json_and_exports_the_pick_and_refuses_bad_input(run, tmp_path, capsys):
    out, pol = tmp_path / "sel.json", tmp_path / "pick.pt"
    assert main([str(run), "--last", "1", "--suite", "tiny", "--episodes", "1", "--envs", "1",
                 "--json", str(out), "--export", str(pol)]) == 0
    cap = capsys.readouterr()
    assert "pick" in cap.out and "rule" in cap.out
    assert "[select] 2/2 candidates scored" in cap.err  # best.pt and the last: progress
    r = json.loads(out.read_text())
    assert load_policy(pol).update == r["candidates"][0]["update"]
    assert main([str(tmp_path), "--suite", "tiny"]) == 2
    assert "no checkpoints/ directory" in capsys.readouterr().err
    assert main(["--candidates", str(tmp_path / "nope.pt"), "--suite", "tiny"]) == 2
    assert "nope.pt" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([str(run), "--candidates", str(pol)])
    for bad in ("square", ""):
        with pytest.raises(SystemExit):
            main([str(run), "--suite", "tiny", "--speed-scenes", bad])
        assert "add --rule bar" in capsys.readouterr().err
    assert main([str(run), "--suite", "tiny", "--rule", "bar", "--speed-scenes", ","]) == 2
    assert "names no scene" in capsys.readouterr().err
    assert main([str(run), "--suite", "tiny", "--rule", "bar"]) == 2
    assert "no circle scene" in capsys.readouterr().err
    assert main(["--candidates", str(pol), str(run / "checkpoints" / "ckpt_000002.pt"),
                 "--suite", "tiny", "--episodes", "1", "--envs", "1", "--rule", "bar",
                 "--speed-scenes", "square,swap", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "speed scenes: square, swap" in text and "checkpoints/ckpt_000002.pt" in text
    r = json.loads(out.read_text())
    assert r["speed_scenes"] == ["square", "swap"] and len(r["candidates"]) == 2
    with pytest.raises(SystemExit):
        main([str(run), "--suite", "tiny", "--speed-max", "2"])
    assert "add --rule bar" in capsys.readouterr().err
    assert main(["--candidates", str(pol), "--suite", "tiny", "--episodes", "1", "--envs", "1",
                 "--rule", "bar", "--speed-scenes", "square", "--speed-max", "50",
                 "--json", str(out)]) == 0
    assert "speed target <= 50 s" in capsys.readouterr().out
    r = json.loads(out.read_text())
    assert r["speed_max"] == 50 and "at most 50 s" in r["rule"]


def test_a_run_still_training_is_named_before_its_last_updates_are_missed(run, tmp_path, capsys):
    assert still_running(run) is None  # finished: its last update has a checkpoint
    live = tmp_path / "live"
    shutil.copytree(run, live)
    rows = (live / "metrics.jsonl").read_text().splitlines()
    last = json.loads(rows[-1])["update"]
    with (live / "metrics.jsonl").open("a") as f:  # two more updates, one half written
        f.write(json.dumps({**json.loads(rows[-1]), "update": last + 2}) + "\n{\"upd")
    msg = still_running(live)
    assert msg and f"update {last + 2}" in msg and f"checkpoint is update {last}" in msg
    assert main([str(live), "--last", "1", "--suite", "tiny", "--episodes", "1",
                 "--envs", "1"]) == 0
    assert "warning:" in capsys.readouterr().err  # and the selection goes on
    assert main(["--candidates", str(tmp_path / "nope.pt"), "--suite", "tiny"]) == 2
    assert "warning" not in capsys.readouterr().err  # --candidates: no run dir to look at
    (live / "checkpoints" / "best.pt").unlink()
    for p in (live / "checkpoints").glob("ckpt_*.pt"):
        p.unlink()
    (live / "checkpoints" / "latest.pt").write_bytes(b"torn")
    assert still_running(live) is None  # nothing readable to compare with


def test_a_run_with_keep_best_keeps_its_best_validations(tiny_args, tmp_path):
    """A real run validating every update keeps its 2 best validations as best_<update>.pt
    (ranked by the score its metrics logged) and they are release candidates."""
    from learner import checkpoint as ckpt

    d = tmp_path / "run"
    args = list(tiny_args)
    at = args.index("run.eval_every=0")
    del args[at - 1:at + 1]
    args += ["--set", "run.eval_every=1", "--set", "run.eval_suite=tiny",
             "--set", "run.eval_episodes=1", "--set", "run.keep_best=2"]
    assert train([*args, "--run-dir", str(d), "--total-steps", "64"]) == 0
    rows = [json.loads(x) for x in (d / "metrics.jsonl").read_text().splitlines()]
    scores = {int(r["eval/update"]): r["eval/score"] for r in rows if "eval/score" in r}
    assert len(scores) == 4
    kept = ckpt.kept_top(d / "checkpoints")
    want = sorted(scores.items(), key=lambda t: (t[1], t[0]), reverse=True)[:2]
    assert [(u, s) for s, u, _ in kept] == want
    assert {p.name for _, _, p in kept} <= {p.name for p in candidates(d, last=0)}
