"""learner.select: candidates of a real (tiny) run, scored on the validation split."""

from __future__ import annotations

import json
import shutil

import pytest

from learner.evaluate import EvaluationError, load_policy
from learner.main import main as train
from learner.select import candidates, main, rank_key, select, still_running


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


def fake(update, success, core, collision):
    return {"checkpoint_update": update,
            "overall": {"success_rate": success, "collision_rate": collision},
            "groups": {"core": {"success_rate": core}}}


def test_rank_is_overall_then_core_then_fewer_collisions_then_later():
    rows = [fake(1, 0.90, 0.99, 0.0), fake(2, 0.94, 0.90, 0.05), fake(3, 0.94, 0.95, 0.06),
            fake(4, 0.94, 0.95, 0.04), fake(5, 0.94, 0.95, 0.04)]
    assert [r["checkpoint_update"] for r in sorted(rows, key=rank_key, reverse=True)] == \
        [5, 4, 3, 2, 1]


def test_select_scores_on_validation_seeds_and_picks_by_the_rule(run):
    paths = candidates(run, last=2)
    r = select(paths, "tiny", episodes=1, envs=1)
    assert r["split"] == "validation" and r["pick"] == r["candidates"][0]["path"]
    assert sorted(c["update"] for c in r["candidates"]) == [2, 3]
    keys = [rank_key({**c, "checkpoint_update": c["update"]}) for c in r["candidates"]]
    assert keys == sorted(keys, reverse=True)
    assert all(c["seed"] == 1 for c in r["candidates"])  # tiny's validation_seed, not test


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
    text = capsys.readouterr().out
    assert "pick" in text and "rule" in text
    r = json.loads(out.read_text())
    assert load_policy(pol).update == r["candidates"][0]["update"]
    assert main([str(tmp_path), "--suite", "tiny"]) == 2
    assert "no checkpoints/ directory" in capsys.readouterr().err
    assert main(["--candidates", str(tmp_path / "nope.pt"), "--suite", "tiny"]) == 2
    assert "nope.pt" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([str(run), "--candidates", str(pol)])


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
