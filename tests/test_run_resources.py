"""benchmarks/run_resources.py: a run's learner memory and CPU split by curriculum stage, read
from the run's own metrics.jsonl."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SPEC = importlib.util.spec_from_file_location("run_resources",
                                              ROOT / "benchmarks" / "run_resources.py")
rr = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(rr)


def row(update: int, stage: int, rss: float, user: float = 3.0, sys_: float = 0.1,
        faults: float = 10.0) -> dict:
    return {"update": update, "curriculum/stage": stage, "proc/rss_mb": rss,
            "proc/cpu_user_s": user, "proc/cpu_sys_s": sys_, "proc/page_faults": faults}


def write(run: Path, rows: list) -> Path:
    run.mkdir()
    (run / "metrics.jsonl").write_text(
        "\n".join(r if isinstance(r, str) else json.dumps(r) for r in rows) + "\n")
    return run


def test_stages_split_rss_falls_and_the_system_share(tmp_path):
    run = write(tmp_path / "r", [
        row(1, 0, 100.0), row(2, 0, 102.0, faults=30.0), row(3, 0, 101.0),
        {"update": 3, "eval_only": True, "proc/rss_mb": 999.0},  # not a training row
        '{"update": 4, "trunc',  # a torn last line of a killed run
        {"update": 4, "curriculum/stage": 1},  # no proc/*: not counted
        row(5, 1, 101.0, user=1.0, sys_=1.0), row(6, 1, 150.0), row(7, 1, 90.0),
        row(8, 1, 120.0, faults=50.0),
    ])
    s0, s1 = rr.stages(run)
    assert (s0["stage"], s0["updates"], s0["first"], s0["min"], s0["max"], s0["last"]) == \
        (0, 3, 100.0, 100.0, 102.0, 101.0)
    assert s0["fall"] == (1.0, 3) and s0["faults"] == 10.0
    assert (s1["stage"], s1["updates"], s1["max"], s1["last"]) == (1, 4, 150.0, 120.0)
    assert s1["fall"] == (60.0, 7)
    assert s1["sys_pct"] == pytest.approx(100 * 1.3 / (10.0 + 1.3))
    assert s1["faults"] == 10.0  # the median of 10, 10, 10, 50


def test_main_prints_the_later_stages_against_the_first(tmp_path, capsys):
    run = write(tmp_path / "r", [row(1, 0, 100.0), row(2, 1, 130.0)])
    assert rr.main([str(run), "--no-append"]) == 0
    out = capsys.readouterr().out
    assert "first stage's max 100 MiB, later stages' max 130 MiB (+30)" in out


def test_a_run_without_proc_metrics_says_what_is_missing(tmp_path):
    run = write(tmp_path / "r", [{"update": 1, "curriculum/stage": 0}])
    with pytest.raises(SystemExit, match="no training row has proc/rss_mb"):
        rr.stages(run)
