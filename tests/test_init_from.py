"""``--init-from POLICY`` (``run.init_from``): a new run starts from a policy's weights, with a
fresh optimizer, counters, learning-rate schedule and curriculum (fine-tuning the shipped
policy on one's own scenes); a policy that does not fit the run's network is refused in one
line before anything is written."""

from __future__ import annotations

import pytest
import torch

from learner import checkpoint as ckpt
from learner import config as C
from learner.export import export
from learner.main import main


@pytest.fixture(scope="module")
def policy(tiny_args, tmp_path_factory):
    """An exported policy of a short run with 48 agent-steps behind it."""
    d = tmp_path_factory.mktemp("source")
    assert main([*tiny_args, "--run-dir", str(d / "run"), "--total-steps", "48"]) == 0
    return export(d / "run", d / "policy.pt")


def net_of(path) -> dict[str, torch.Tensor]:
    state = ckpt.load_checkpoint(path)
    return ckpt.net_state(state, path)


def test_a_new_run_starts_from_the_weights_and_counts_from_zero(tiny_args, policy, tmp_path,
                                                               capsys):
    src = net_of(policy)
    run = tmp_path / "ft"
    # a learning rate too small to move the weights: the first update's checkpoint still
    # holds the source's weights (a random initialisation differs everywhere)
    assert main([*tiny_args, "--run-dir", str(run), "--total-steps", "16", "--init-from",
                 str(policy), "--set", "ppo.lr=1e-12", "--set", "ppo.anneal_lr=false"]) == 0
    assert "[init] policy weights from" in capsys.readouterr().err
    state = ckpt.load_checkpoint(run / "checkpoints" / ckpt.LATEST)
    assert state["update"] == 1  # counters start fresh, not at the source's update 3
    assert state["learner"]["agent_steps"] < 48
    got = ckpt.net_state(state, "ft")
    assert got.keys() == src.keys()
    for k in src:
        torch.testing.assert_close(got[k], src[k], atol=1e-6, rtol=0)
    assert C.load(run / "config.toml").run.init_from == str(policy)
    # without --init-from the same run starts elsewhere
    fresh = tmp_path / "fresh"
    assert main([*tiny_args, "--run-dir", str(fresh), "--total-steps", "16",
                 "--set", "ppo.lr=1e-12", "--set", "ppo.anneal_lr=false",
                 "--set", "run.seed=7"]) == 0
    other = net_of(fresh / "checkpoints" / ckpt.LATEST)
    assert any(not torch.allclose(other[k], src[k]) for k in src if src[k].numel() > 4)


def test_a_run_dir_or_checkpoint_works_as_the_source_too(tiny_args, policy, tmp_path):
    source_run = policy.parent / "run"
    for i, src in enumerate((source_run, source_run / "checkpoints" / ckpt.LATEST)):
        assert main([*tiny_args, "--run-dir", str(tmp_path / f"r{i}"), "--total-steps", "16",
                     "--init-from", str(src)]) == 0


@pytest.mark.parametrize("change,key", [('ppo.encoder="stacked"', "ppo.encoder"),
                                        ("ppo.frame_features=32", "ppo.frame_features"),
                                        ("env.camera.width=40", "env.camera cannot change width")])
def test_a_policy_that_does_not_fit_is_refused_before_writing(tiny_args, policy, tmp_path,
                                                               capsys, change, key):
    run = tmp_path / "bad"
    assert main([*tiny_args, "--run-dir", str(run), "--total-steps", "16", "--init-from",
                 str(policy), "--set", change]) == 2
    err = capsys.readouterr().err
    assert key in err and "--init-from" in err and "Traceback" not in err
    assert not run.exists()


def test_a_missing_or_corrupt_source_is_named(tiny_args, policy, tmp_path, capsys):
    bad = tmp_path / "corrupt.pt"
    bad.write_bytes(policy.read_bytes()[:1000])
    for src, why in ((tmp_path / "nope.pt", "does not exist"), (bad, "truncated or corrupt")):
        assert main([*tiny_args, "--run-dir", str(tmp_path / "r"), "--total-steps", "16",
                     "--init-from", str(src)]) == 2
        err = capsys.readouterr().err
        assert f"run.init_from = {str(src)!r}" in err and why in err
    assert not (tmp_path / "r").exists()


def test_a_policy_whose_training_scene_file_is_gone_still_starts_a_run(tiny_args, policy,
                                                                       tmp_path):
    # A policy remembers the scene its run trained on; a fine-tune's scene file may have been
    # moved or deleted since (release 8's config names docs/experiments/generalist_doors.toml,
    # moved to envsim/scenes/). Only the network's input matters to --init-from.
    state = ckpt.load_checkpoint(policy)
    cfg = C.loads(state["config_toml"])
    gone = tmp_path / "gone.toml"
    cfg = C.apply(cfg, {"env": {"scenario": str(gone)}})
    state["config_toml"] = C.dumps(cfg)
    moved = tmp_path / "moved.pt"
    ckpt.atomic_save(state, moved)
    with pytest.raises(C.ConfigError, match="gone.toml"):
        C.build_env(C.loads(state["config_toml"]).env)  # the old check built the whole env
    assert main([*tiny_args, "--run-dir", str(tmp_path / "ft"), "--total-steps", "16",
                 "--init-from", str(moved)]) == 0
