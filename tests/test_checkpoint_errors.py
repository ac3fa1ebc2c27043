"""Checkpoints that load but are wrong: `evaluation` and `learner.export` end in one
clear line and exit 2, never a traceback."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from built_policies import stacked_checkpoint  # tests/built_policies.py

from evaluation import cli
from evaluation import core as E
from learner import checkpoint as ckpt
from learner import export as X


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> dict:
    return ckpt.load_checkpoint(stacked_checkpoint(tmp_path_factory.mktemp("pt") / "r1.pt"))


def crafted(tmp_path, good, name, edit) -> Path:
    state = {**good, "learner": dict(good["learner"]), "trainer": dict(good["trainer"])}
    edit(state)
    p = tmp_path / f"{name}.pt"
    torch.save(state, p)
    return p


CASES = {
    "config_toml not text": (lambda s: s.update(config_toml=b"[ppo]"), "config_toml"),
    "update not an integer": (lambda s: s.update(update="abc"), "update = 'abc'"),
    "negative update": (lambda s: s.update(update=-3), "update = -3"),
    "nan weights": (lambda s: s["learner"].update(net={
        k: torch.full_like(v, float("nan")) if v.is_floating_point() else v
        for k, v in s["learner"]["net"].items()}), "NaN"),
    "no net": (lambda s: s["learner"].pop("net"), "learner.net"),
    "learner not a table": (lambda s: s.update(learner=[1, 2]), "tables"),
    "other architecture": (lambda s: s["learner"].update(net={
        k: v for k, v in s["learner"]["net"].items() if not k.startswith("conv.")}),
        "Missing key(s)"),
}


@pytest.mark.parametrize("name", list(CASES))
def test_evaluate_and_export_refuse_with_one_line(tmp_path, capsys, good, name):
    edit, words = CASES[name]
    path = crafted(tmp_path, good, name.replace(" ", "_"), edit)
    assert cli.main(["--policy", str(path), "--scenario", "square", "--episodes", "1",
                     "--quiet"]) == 2
    err = capsys.readouterr().err
    assert one_error_line(err, "python -m evaluation", words), err
    assert X.main([str(path), str(tmp_path / "out.pt")]) == 2
    err = capsys.readouterr().err
    assert one_error_line(err, "python -m learner.export", str(path)), err
    assert not (tmp_path / "out.pt").exists()


def one_error_line(err: str, prog: str, words: str) -> bool:
    """Whether ``err`` is exactly one line, ``PROG: error: ...`` naming ``words``."""
    lines = err.strip().splitlines()
    return len(lines) == 1 and lines[0].startswith(f"{prog}: error: ") and words in lines[0]


def test_one_error_line_tells_one_line_from_others():
    assert one_error_line("p: error: bad update = -3\n", "p", "update = -3")
    assert not one_error_line("p: error: bad\nTraceback ...\n", "p", "bad")
    assert not one_error_line("q: error: bad\n", "p", "bad")
    assert not one_error_line("p: error: bad\n", "p", "update")


def test_the_wrong_architecture_message_names_the_keys(tmp_path, good):
    path = crafted(tmp_path, good, "arch", CASES["other architecture"][0])
    with pytest.raises(ckpt.CheckpointError) as info:
        E.load_policy(path)
    msg = str(info.value)
    assert "conv.0.weight" in msg and "stacked PolicyNet" in msg
