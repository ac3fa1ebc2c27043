"""Resume safety: an incompatible --resume ends in one clear line and exit 2 before anything
in the run dir is written, and the run can still be resumed."""

from __future__ import annotations

import pytest
import torch

import envsim
from learner import checkpoint as ckpt
from learner import config as C
from learner.export import slim_state
from learner.learner import Learner
from learner.main import main


@pytest.fixture(scope="module")
def run_dir(tiny_args, tmp_path_factory):
    d = tmp_path_factory.mktemp("resume") / "run"
    assert main([*tiny_args, "--run-dir", str(d), "--total-steps", "16"]) == 0
    return d


def refused(tiny_args, run_dir, capsys, *extra) -> str:
    config = (run_dir / "config.toml").read_bytes()
    metrics = (run_dir / "metrics.jsonl").read_bytes()
    assert main([*tiny_args, "--run-dir", str(run_dir), "--resume", "--total-steps", "32",
                 *extra]) == 2
    # nothing in the run dir was rewritten
    assert (run_dir / "config.toml").read_bytes() == config
    assert (run_dir / "metrics.jsonl").read_bytes() == metrics
    err = capsys.readouterr().err
    # one error line, last; before it only the resume's own notes
    *notes, last = err.strip().splitlines()
    assert last.startswith("error: ") and "--resume" in last, err
    assert all(line.startswith(("[resume] ", "[warn] ")) for line in notes), err
    return last


@pytest.mark.parametrize("change,key", [("env.camera.width=40", "width"),
                                        ("env.camera.history=4", "history"),
                                        ('ppo.encoder="stacked"', "encoder"),
                                        ("ppo.frame_features=32", "frame_features")])
def test_network_changes_are_refused_before_writing(tiny_args, run_dir, capsys, change,
                                                    key):
    err = refused(tiny_args, run_dir, capsys, "--set", change)
    assert key in err and "--resume" in err


def swap_latest(run_dir, state) -> dict:
    """Replace every checkpoint with ``state``; returns the originals to put back."""
    d = run_dir / "checkpoints"
    saved = {p: p.read_bytes() for p in d.glob("*.pt")}
    for p in saved:
        p.unlink()
    ckpt.atomic_save(state, d / ckpt.LATEST)
    return saved


def restore(run_dir, saved) -> None:
    (run_dir / "checkpoints" / ckpt.LATEST).unlink()
    for p, b in saved.items():
        p.write_bytes(b)


def test_exported_policies_and_other_states_are_refused(tiny_args, run_dir, capsys):
    good = ckpt.load_checkpoint(run_dir / "checkpoints" / ckpt.LATEST)
    other = Learner(envsim.CameraConfig().spec,
                    C.PPOConfig(encoder="stacked")).state_dict()  # another architecture
    cases = {
        "exported": slim_state(good),
        "empty trainer": {**good, "trainer": {}},
        "other architecture": {**good, "learner": other},
        "bad counters": {**good, "trainer": {**good["trainer"], "counters": {"update": "abc"}}},
    }
    for name, state in cases.items():
        saved = swap_latest(run_dir, state)
        try:
            err = refused(tiny_args, run_dir, capsys)
            assert "checkpoint" in err, name
        finally:
            restore(run_dir, saved)


def test_the_run_still_resumes_after_refusals(tiny_args, run_dir, capsys):
    assert main([*tiny_args, "--run-dir", str(run_dir), "--resume", "--total-steps", "32"]) == 0
    state = ckpt.load_checkpoint(run_dir / "checkpoints" / ckpt.LATEST)
    assert state["learner"]["agent_steps"] >= 32
    assert all(torch.isfinite(v).all() for v in state["learner"]["net"].values()
               if v.is_floating_point())


def test_resume_says_when_the_learning_rate_steps_and_the_rate_follows_the_config(
        tiny_args, tmp_path, capsys):
    """A longer run.total_steps on --resume under anneal_lr makes the rate step up at the
    resume; the resume says so with both rates and what changed, says nothing where the rate
    stays, and the optimizer then runs at the new config's rate."""
    from learner.main import lr_schedule_change

    run_dir = tmp_path / "run"
    args = [*tiny_args, "--run-dir", str(run_dir), "--set", "ppo.anneal_lr=true",
            "--set", "ppo.lr_final_frac=0.1"]
    assert main([*args, "--total-steps", "16"]) == 0
    state, _, _ = ckpt.load_latest(run_dir / "checkpoints")
    run = C.loads(state["config_toml"])
    assert state["learner"]["agent_steps"] == run.run.total_steps == 16
    lr = run.ppo.lr
    longer = C.apply(run, {"run": {"total_steps": 64}})
    note = lr_schedule_change(run, longer, state)
    # at the end of its budget the rate is at its floor (0.1 lr); with 64 a quarter is
    # trained, so it is at 0.1 + 0.9 * 0.75 of lr
    assert f"from {0.1 * lr:.3g} to {(0.1 + 0.9 * 0.75) * lr:.3g} at 16 agent-steps" in note
    assert "run.total_steps 16 -> 64" in note and "ppo.lr " not in note
    # nothing to say: the same config; past the end of both budgets; no annealing either way
    assert lr_schedule_change(run, run, state) is None
    past = C.apply(run, {"run": {"total_steps": 8}})
    assert lr_schedule_change(run, past, state) is None
    flat = C.apply(run, {"ppo": {"anneal_lr": False}})
    assert lr_schedule_change(flat, C.apply(flat, {"run": {"total_steps": 64}}), state) is None
    # annealing switched off: the rate goes to ppo.lr
    assert f"to {lr:.3g}" in lr_schedule_change(run, flat, state)
    # through the CLI: the resume prints it, and the resumed optimizer runs at the new rate
    assert main([*args, "--resume", "--total-steps", "32", "--set", "ppo.anneal_lr=false",
                 "--set", "ppo.lr=0.0001"]) == 0
    err = capsys.readouterr().err
    assert "[resume] the learning rate steps from" in err and "to 0.0001 " in err
    state, _, _ = ckpt.load_latest(run_dir / "checkpoints")
    assert state["learner"]["agent_steps"] == 32
    assert all(g["lr"] == 1e-4 for g in state["learner"]["optimizer"]["param_groups"])
