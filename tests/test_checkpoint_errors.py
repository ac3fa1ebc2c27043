"""Checkpoints that load but are wrong (issue 10, item 5): `learner.evaluate` and
`learner.export` end in one clear line and exit 2, never a traceback."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from learner import checkpoint as ckpt
from learner import evaluate as E
from learner import export as X

SHIPPED = Path(__file__).resolve().parent.parent / "policies" / "square_v1.pt"


@pytest.fixture(scope="module")
def good() -> dict:
    return ckpt.load_checkpoint(SHIPPED)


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
    assert E.main(["--policy", str(path), "--scenario", "square", "--episodes", "1",
                   "--quiet"]) == 2
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err, err
    assert X.main([str(path), str(tmp_path / "out.pt")]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and not (tmp_path / "out.pt").exists()


def test_the_wrong_architecture_message_names_the_keys(tmp_path, good):
    path = crafted(tmp_path, good, "arch", CASES["other architecture"][0])
    with pytest.raises(ckpt.CheckpointError) as info:
        E.load_policy(path)
    msg = str(info.value)
    assert "conv.0.weight" in msg and "stacked PolicyNet" in msg
