"""Export a run's policy as a small, self-contained checkpoint for sharing and evaluation.

    python -m learner.export runs/<name> policies/default.pt      # newest good checkpoint
    python -m learner.export runs/<name>/checkpoints/ckpt_000120.pt out.pt

The exported file is a regular checkpoint (same format, loads with
``torch.load(weights_only=True)`` and with ``python -m learner.evaluate --policy FILE``) that
keeps only the policy weights, the update number, the training counters and the resolved
config: no optimizer state, no episode log, so it is about a third of a training checkpoint.
It cannot be resumed from.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from learner import checkpoint as ckpt


def slim_state(state: dict[str, Any]) -> dict[str, Any]:
    """The policy-only checkpoint of a full training ``state``."""
    learner = state["learner"]
    if not isinstance(learner, dict) or not isinstance(learner.get("net"), dict):
        raise ckpt.CheckpointError("checkpoint has no learner.net state dict")
    net = {k: v.detach().clone().float() for k, v in learner["net"].items()}
    counters = state["trainer"].get("counters", {}) if isinstance(state["trainer"], dict) else {}
    return {
        "format": ckpt.FORMAT, "format_version": ckpt.FORMAT_VERSION,
        "update": int(state["update"]),
        "learner": {"net": net, "version": learner.get("version", state["update"]),
                    "agent_steps": learner.get("agent_steps", 0)},
        "trainer": {"counters": dict(counters), "wall_s": state["trainer"].get("wall_s", 0.0),
                    "exported": True},
        "config_toml": state["config_toml"],
    }


def export(src: str | Path, out: str | Path) -> Path:
    """Write the slim checkpoint of ``src`` (a run dir or a checkpoint file) to ``out``."""
    state, _ = ckpt.load_path(src)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    ckpt.atomic_save(slim_state(state), out)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m learner.export", description=__doc__.split("\n")[0])
    p.add_argument("src", help="a run directory or a checkpoint file")
    p.add_argument("out", help="the policy file to write, e.g. policies/default.pt")
    args = p.parse_args(argv)
    try:
        out = export(args.src, args.out)
    except ckpt.CheckpointError as e:
        print(f"python -m learner.export: error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
