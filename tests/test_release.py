"""The release step (learner.release) on real tiny runs: the files it writes, the pick by the
rule, the weight average, the cached ORCA reference, and what it refuses."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from evaluation import select as S
from evaluation.suite import fingerprint, load_suite, suite_from_dict
from learner import checkpoint as ckpt
from learner import release as R
from learner.main import main as train
from tests.test_deploy import readme_commands

ROOT = Path(__file__).resolve().parent.parent
TINY = ["--suite", "tiny", "--select-episodes", "1", "--jobs", "1", "--envs", "1", "--quiet"]


@pytest.fixture(autouse=True)
def cache(tmp_path, monkeypatch):
    """A fresh reference cache per test: ORCA is computed, not read from the user's cache."""
    monkeypatch.setenv("DEPTHSWARM_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


@pytest.fixture
def run(tmp_path, tiny_args):
    """A finished serial run of 3 updates (3 numbered checkpoints), without its release."""
    d = tmp_path / "run"
    assert train([*tiny_args, "--run-dir", str(d), "--total-steps", "48"]) == 0
    assert len(ckpt.numbered(d / "checkpoints")) == 3 and not (d / "report.md").exists()
    return d


def test_release_writes_its_files_and_picks_by_the_rule(run, cache):
    assert R.main([str(run), *TINY, "--last", "3"]) == 0
    for name in R.FILES:
        assert (run / name).is_file(), name
    rep = json.loads((run / "report.json").read_text())
    assert rep["format"] == R.FORMAT and rep["test"]["split"] == "test"
    assert rep["select"]["split"] == "validation" and rep["test"]["suite"] == "tiny"
    # the pick is the candidate the bar rule ranks first, recomputed from the scores
    rows = [{**c, "checkpoint_update": c["update"]} for c in rep["select"]["candidates"]]
    best = max(rows, key=lambda c: S.bar_key(c, rep["speed_scenes"], rep["speed_max"]))
    assert rep["pick"]["path"] == best["path"] == rep["select"]["candidates"][0]["path"]
    # every candidate of the procedure was scored: 3 numbered + latest (same update) + SWA
    kinds = [c["kind"] for c in rep["select"]["candidates"]]
    assert sorted(k for k in kinds if k.startswith("ckpt_")) == \
        ["ckpt_000001.pt", "ckpt_000002.pt", "ckpt_000003.pt"]
    assert sum(k.startswith("SWA") for k in kinds) == 1
    # policy.pt holds the pick's weights, and the report says which and opens with the table
    pick = ckpt.net_state(ckpt.load_checkpoint(rep["pick"]["path"]), "pick")
    shipped = ckpt.net_state(ckpt.load_checkpoint(run / "policy.pt"), "policy.pt")
    assert all(torch.equal(pick[k].float(), shipped[k]) for k in pick)
    md = (run / "report.md").read_text().splitlines()
    assert md[0].startswith("# Release of")
    table = next(i for i, x in enumerate(md) if x.startswith("| scene |"))
    assert "ORCA success" in md[table] and table < 6
    assert {x.split(" | ")[0].strip("| ") for x in md[table + 2:table + 4]} == {"square", "swap"}
    assert rep["pick"]["kind"] in (run / "report.md").read_text()
    # ORCA was computed once for this suite version and is reused by the next release
    assert "computed now" in rep["references"]["test"]
    fp = fingerprint("tiny")
    assert (cache / "reference" / R.reference_name("tiny", "test", None, fp)).is_file()
    assert R.main([str(run), *TINY, "--last", "3", "--no-swa"]) == 0
    again = json.loads((run / "report.json").read_text())
    assert "computed now" not in again["references"]["test"]
    assert again["orca_test"]["overall"] == rep["orca_test"]["overall"]
    assert not any(c["kind"].startswith("SWA") for c in again["select"]["candidates"])


def test_swa_is_the_mean_of_the_last_stage_checkpoints(run, tmp_path):
    info = R.swa_checkpoint(run, tmp_path / "swa.pt")
    assert info is not None and info["updates"] == [1, 2, 3]
    nets = [ckpt.net_state(ckpt.load_checkpoint(p), p) for p in ckpt.numbered(run / "checkpoints")]
    swa = ckpt.net_state(ckpt.load_checkpoint(tmp_path / "swa.pt"), "swa")
    for k, v in swa.items():
        if v.is_floating_point():
            assert torch.allclose(v, torch.stack([n[k] for n in nets]).mean(0), atol=1e-7), k
    assert any(not torch.equal(v, nets[-1][k]) for k, v in swa.items() if v.is_floating_point())
    # one checkpoint in the newest stage: no average
    for p in ckpt.numbered(run / "checkpoints")[:-1]:
        p.unlink()
    assert R.swa_checkpoint(run, tmp_path / "swa2.pt") is None


def test_release_refuses_what_is_not_a_run(tmp_path, capsys):
    assert R.main([str(tmp_path), *TINY]) == 2
    assert "is not a run directory" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        R.main([])


def test_a_bad_release_suite_fails_before_training(tmp_path, tiny_args, capsys):
    args = [a for a in tiny_args if a != "--no-release"]
    assert train([*args, "--run-dir", str(tmp_path / "r"), "--total-steps", "16",
                  "--set", 'run.release_suite="nope"']) == 2
    err = capsys.readouterr().err
    assert "run.release_suite = 'nope'" in err and "built-in suite" in err
    assert not (tmp_path / "r").exists()


def test_fingerprint_follows_the_suite_content(tmp_path):
    raw = dict(load_suite("tiny").raw)
    base = fingerprint(suite_from_dict(raw, "a.toml"))
    assert fingerprint(suite_from_dict(dict(raw), "b.toml")) == base  # the content, not a name
    assert fingerprint(suite_from_dict({**raw, "test_seed": 99}, "a.toml")) != base
    assert fingerprint(suite_from_dict({**raw, "version": 2}, "a.toml")) != base
    assert suite_from_dict({**raw, "version": 2}, "a.toml").version == 2


def smoke_command() -> list[str]:
    """The README's first training command (its smoke run), as written."""
    for cmd in readme_commands(ROOT / "README.md"):
        if cmd[:3] == [".venv/bin/python", "-m", "learner.main"] and "--run-dir" in cmd:
            return cmd[3:]
    raise AssertionError("README.md shows no smoke run (a learner.main line with --run-dir)")


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_the_readme_smoke_run_ends_with_its_release(tmp_path):
    args = smoke_command()
    args[args.index("--run-dir") + 1] = str(tmp_path / "smoke")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "RAY_DEDUP_LOGS": "0"}
    out = subprocess.run([sys.executable, "-m", "learner.main", *args], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=560)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "[release]" in out.stdout + out.stderr
    for name in R.FILES:
        assert (tmp_path / "smoke" / name).is_file(), name
    rep = json.loads((tmp_path / "smoke" / "report.json").read_text())
    assert rep["training"]["finished"] and rep["test"]["suite"] == "tiny"


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_a_run_stopped_by_sigterm_is_released_afterwards(tmp_path, tiny_args):
    import signal
    import time

    d = tmp_path / "run"
    args = [a for a in tiny_args if a != "--no-release"]  # the default: release at the end
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "learner.main", *args, "--run-dir", str(d),
                             "--total-steps", "100000"], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300
        while not (d / "checkpoints").is_dir() or len(ckpt.numbered(d / "checkpoints")) < 2:
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
            time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 0, err[-2000:]
    assert "[stopped]" in err and "learner.release" in err
    assert not (d / "report.md").exists()  # a stop is not a finished recipe
    assert R.main([str(d), *TINY]) == 0
    rep = json.loads((d / "report.json").read_text())
    assert not rep["training"]["finished"]
    assert "stopped before run.total_steps" in (d / "report.md").read_text()


def test_shipped_references_are_of_the_current_suites():
    """A suite edit changes its fingerprint; a shipped ORCA result of the old version would
    never be read again, so it must be recomputed (learner.release.orca_reference)."""
    files = sorted(R.SHIPPED.glob("*.json"))
    assert files, "evaluation/reference/ ships no ORCA result"
    for f in files:
        res = json.loads(f.read_text())
        eps = res["settings"]["episodes"]
        assert f.name == R.reference_name(res["suite"], res["split"], eps,
                                          fingerprint(res["suite"])), f.name
        assert res["policy"] == "orca" and res["overall"]["robot_episodes"] > 0
