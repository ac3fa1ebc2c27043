"""Policies the tests build from what the repository keeps: the kept single 60-degree camera
release with its sensor noise off, and checkpoints in the format of releases whose files are
no longer shipped (their saved config text under ``tests/fixtures/``, seeded random weights)."""

from __future__ import annotations

from pathlib import Path

import torch

import envsim
from actors import PolicyConfig
from learner import checkpoint as ckpt
from learner import config as C

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "tests" / "fixtures"
#: release 4: per-frame, one 60-degree camera at the env's 80x64 (the paper's camera)
KEPT_80X64 = ROOT / "policies" / "generalist_v4.pt"
CONFIGS = {1: FIXTURES / "release1_config.toml", 2: FIXTURES / "release2_config.toml"}
NO_NOISE = {"noise_scale": 0.0, "dropout": 0.0, "height_jitter_m": 0.0, "pitch_jitter_deg": 0.0}


def quiet_80x64(path: Path) -> Path:
    """``KEPT_80X64`` with its camera's noise and mount jitter off, so that the env's frames and
    the runtime controller's own renders of a step are the same frames."""
    state = ckpt.load_checkpoint(KEPT_80X64)
    cfg = C.apply(C.loads(state["config_toml"]), {"env": {"camera": NO_NOISE}})
    ckpt.atomic_save({**state, "config_toml": C.dumps(cfg)}, path)
    return path


def random_checkpoint(cfg: C.TrainConfig, path: Path, update: int = 3, seed: int = 0):
    """A current-format checkpoint of ``cfg``'s network with seeded random weights (what an
    export or a runtime parity test needs: any weights agree with themselves); the net."""
    torch.manual_seed(seed)
    net = PolicyConfig(**C.policy_options(cfg.ppo)).build(
        envsim.CameraConfig(**cfg.env.camera).spec)
    ckpt.atomic_save({"format": ckpt.FORMAT, "format_version": ckpt.FORMAT_VERSION,
                      "update": update, "learner": {"net": net.state_dict()}, "trainer": {},
                      "config_toml": C.dumps(cfg)}, path)
    return net


def stacked_checkpoint(path: Path, release: int = 1, seed: int = 0) -> Path:
    """An exported checkpoint as release ``release`` (1 or 2) wrote it: format version 1, its
    saved config verbatim (a stacked network, from before ``ppo.encoder``), seeded weights."""
    text = CONFIGS[release].read_text()
    cfg = C.loads(text)
    torch.manual_seed(seed)
    net = PolicyConfig(**C.policy_options(cfg.ppo)).build(
        envsim.CameraConfig(**cfg.env.camera).spec)
    counters = {"update": 90, "batches": 489, "bad_batches": 0, "stale_batches": 0,
                "actor_restarts": 0, "actor_errors": 0, "wire_bytes": 0, "wire_rows": 0,
                "episodes": 0}
    ckpt.atomic_save({"format": ckpt.FORMAT, "format_version": 1, "update": 90,
                      "learner": {"net": net.state_dict(), "version": 90, "agent_steps": 0},
                      "trainer": {"counters": counters, "wall_s": 0.0, "exported": True},
                      "config_toml": text}, path)
    return path
