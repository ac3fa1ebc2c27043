"""The README stays short and starts with the set-up commands, its results table is what the kept
JSON says, docs/config-reference.md is what docs/make_config_reference.py writes, and the MkDocs
site builds with --strict."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
SETUP_LINES = ("bash setup.sh && .venv/bin/python -m learner.main --actors 2",
               "bash setup.sh && .venv/bin/python -m pytest")
# The README's results table: its scene classes and the standard suite's scenes in each.
CLASSES = {
    "square (the paper's)": ["square"],
    "circles of 6, 10, 16": ["circle6", "circle10", "circle16"],
    "swaps and crossings": ["swap", "crossing"],
    "random layouts": ["random6", "random10"],
    "random layouts with obstacles": ["obstacles6"],
    "corridor and bottleneck": ["corridor", "bottleneck"],
    "large arena (14 m)": ["large_arena"],
    "stress: circle of 20, crowd of 14": ["circle20", "crowd14"],
}


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "docs" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_committed_config_reference_is_what_the_generator_writes():
    gen = _load("make_config_reference")
    assert (ROOT / "docs" / "config-reference.md").read_text() == gen.render(), \
        "docs/config-reference.md is stale: run python docs/make_config_reference.py"
    assert gen.main(["--check"]) == 0


def test_the_config_reference_names_every_key():
    from learner import config

    text = (ROOT / "docs" / "config-reference.md").read_text()
    for key, _ in config.all_keys():
        assert f"| `{key}` |" in text, key


def test_the_readme_is_short_and_starts_with_the_setup_commands():
    lines = README.read_text().splitlines()
    assert len(lines) <= 150, f"README.md has {len(lines)} lines"
    head = lines[:40]
    for cmd in SETUP_LINES:
        assert any(ln.startswith(cmd + " ") or ln == cmd for ln in head), cmd


def test_the_readme_links_resolve():
    import re

    text = README.read_text()
    for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text):
        if "://" not in target:
            assert (ROOT / target).exists(), target


def _class_row(scenes: dict, labels: list[str]) -> str:
    n = sum(scenes[k]["robot_episodes"] for k in labels)
    succ = [scenes[k]["success_rate"] * scenes[k]["robot_episodes"] for k in labels]
    coll = sum(scenes[k]["collision_rate"] * scenes[k]["robot_episodes"] for k in labels)
    extra = sum(scenes[k]["extra_time_s"] * s
                for k, s in zip(labels, succ, strict=True)) / sum(succ)
    return f"{100 * sum(succ) / n:.1f} % / {100 * coll / n:.1f} % / {extra:.2f}"


def test_the_readme_results_table_is_the_kept_json():
    policy = json.loads((ROOT / "docs/eval/suite_d5patientb17.json").read_text())["scenes"]
    orca = json.loads((ROOT / "docs/eval/suite_orca.json").read_text())["scenes"]
    assert sorted(sum(CLASSES.values(), [])) == sorted(policy), "a scene has no class"
    text = README.read_text()
    for name, labels in CLASSES.items():
        row = f"| {name} | {_class_row(policy, labels)} | {_class_row(orca, labels)} |"
        assert row in text, row


def test_the_site_builds_strict(tmp_path):
    pytest.importorskip("mkdocs", reason="mkdocs is not installed (the docs extra)")
    pytest.importorskip("material", reason="mkdocs-material is not installed (the docs extra)")
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir",
                        str(tmp_path / "site")], cwd=ROOT, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (tmp_path / "site" / "config-reference" / "index.html").exists()
