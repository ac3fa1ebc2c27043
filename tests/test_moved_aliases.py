"""learner.evaluate, learner.select and learner.compare: deprecated aliases of evaluation for one
release, as commands (a note on stderr, then the new command, its exit code) and as imports."""

from __future__ import annotations

import importlib
import json
import subprocess
import sys
from pathlib import Path

import pytest

import evaluation.cli
import evaluation.compare
import evaluation.core
import evaluation.evaluate
import evaluation.select

ROOT = Path(__file__).resolve().parents[1]


def run(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *argv], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)


def test_learner_evaluate_says_where_it_moved_and_runs_the_new_command():
    p = run("learner.evaluate", "--policy", "nope", "--episodes", "1")
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert lines[0] == ("learner.evaluate moved to evaluation (python -m evaluation); this alias "
                        "goes in the next release")
    assert len(lines) == 2 and lines[1].startswith("python -m evaluation: error:")
    assert "'nope'" in lines[1] and "straight | orca" in lines[1]
    assert "Traceback" not in p.stderr and "DeprecationWarning" not in p.stderr


def test_learner_evaluate_runs_an_evaluation(tmp_path):
    out = tmp_path / "r.json"
    p = run("learner.evaluate", "--policy", "straight", "--scenario", "square", "--episodes",
            "1", "--max-steps", "5", "--quiet", "--json", str(out))
    assert p.returncode == 0, p.stderr
    assert p.stderr.startswith("learner.evaluate moved to evaluation")
    r = json.loads(out.read_text())
    assert r["policy"] == "straight" and r["episodes"] == 1


def test_learner_select_and_compare_say_where_they_moved(tmp_path):
    p = run("learner.select", "--help")
    assert p.returncode == 0
    assert p.stderr.strip() == ("learner.select moved to evaluation.select; this alias goes in "
                                "the next release")
    assert "usage: python -m evaluation.select" in p.stdout
    bad = tmp_path / "a.json"
    bad.write_text("{}")
    p = run("learner.compare", str(bad), str(bad))
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert lines[0] == ("learner.compare moved to evaluation.compare; this alias goes in the "
                        "next release")
    assert str(bad) in p.stderr and "Traceback" not in p.stderr


@pytest.mark.parametrize("old, new", [
    ("learner.evaluate", (evaluation.cli, evaluation.core, evaluation.evaluate)),
    ("learner.select", (evaluation.select,)),
    ("learner.compare", (evaluation.compare,)),
])
def test_importing_an_alias_warns_and_gives_the_public_names(monkeypatch, old, new):
    monkeypatch.delitem(sys.modules, old, raising=False)
    with pytest.warns(DeprecationWarning, match=f"{old} moved to evaluation"):
        mod = importlib.import_module(old)
    assert mod.__all__ and all(not n.startswith("_") for n in mod.__all__)
    for name in mod.__all__:
        assert any(getattr(m, name, None) is getattr(mod, name) for m in new), name


def test_the_alias_of_learner_evaluate_keeps_the_old_names(monkeypatch):
    monkeypatch.delitem(sys.modules, "learner.evaluate", raising=False)
    with pytest.warns(DeprecationWarning):
        E = importlib.import_module("learner.evaluate")
    assert E.evaluate is evaluation.evaluate.evaluate and E.main is evaluation.cli.main
    assert {"CONTRACT_KEYS", "EvaluationError", "Policy", "load_policy", "resolve_policy",
            "resolve_scenario", "episode_seed", "episode_ci95", "ci", "print_report",
            "build_parser"} <= set(E.__all__)
