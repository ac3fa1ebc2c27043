"""docs/results.md is what docs/make_results.py writes from the kept JSON, and the files the page
and the model cards name are in the tree."""

from __future__ import annotations

import hashlib
import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def make_results():
    spec = importlib.util.spec_from_file_location("make_results", ROOT / "docs" / "make_results.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def page(make_results) -> str:
    return make_results.render()


def test_the_committed_page_is_what_the_generator_writes(make_results, page, tmp_path):
    assert (ROOT / "docs" / "results.md").read_text() == page, \
        "docs/results.md is stale: run python docs/make_results.py"
    out = tmp_path / "results.md"
    assert make_results.main(["--out", str(out)]) == 0 and out.read_text() == page
    assert make_results.main(["--check", "--out", str(out)]) == 0
    out.write_text(page.replace("99.1", "99.2"))
    assert make_results.main(["--check", "--out", str(out)]) == 1


def test_the_page_shows_the_release_against_orca_from_its_json(page):
    assert "| scene | group | release 11 success / collision / extra s | ORCA success" in page
    assert "| circle16 | core | 100.0 % / 0.0 % / 3.41 | 100.0 % / 0.0 % / 3.37 |" in page
    assert "2.197 s against ORCA's 2.351" in page
    assert "| policies/default.pt | square (4 robots) | 100 | 1.000 | 0.000 |" in page
    assert "seed 777" in page and "circles 2.21 s against ORCA's 2.37" in page


def test_the_files_the_page_names_exist_and_no_local_run_path(page, make_results):
    named = set(re.findall(r"`((?:docs|configs|policies)/[^`\s]+)`", page))
    named |= {f"docs/{m}" for m in re.findall(r"\]\((figures/[^)]+)\)", page)}
    named |= set(re.findall(r"(?<![\w/])((?:docs|configs|policies)/[\w./-]+\.\w+)", page))
    named |= set(make_results.FILES.values())
    assert len(named) >= 15
    missing = sorted(p for p in named if not (ROOT / p).is_file())
    assert not missing, missing
    for bad in ("/work/", "runs1"):
        assert bad not in page


def test_every_kept_policy_has_a_model_card_with_its_sha256():
    cards = (ROOT / "policies" / "README.md").read_text()
    kept = sorted(p.name for p in (ROOT / "policies").glob("*.pt"))
    assert kept == ["default.pt", "generalist_v4.pt", "generalist_v6.pt"]
    for name in kept:
        section = cards.split(f"## {name}")[1].split("\n## ")[0]
        sha = hashlib.sha256((ROOT / "policies" / name).read_bytes()).hexdigest()
        assert f"**SHA-256**: `{sha}`" in section, name
        assert "**Sensor**" in section and "**Training**" in section and "**Suite**" in section
