"""Checkpoints: atomic writes, safe loads, and falling back past a damaged file.

Layout under ``<run_dir>/checkpoints/``: numbered ``ckpt_000010.pt`` files (the number is the
update) and ``latest.pt``, a copy of the newest. Every file is written to a temporary file in
the same directory, flushed and fsynced, then moved into place with ``os.replace``, so a reader
sees the old file or the new one, never half of one. Files are read with
``torch.load(weights_only=True)``: a checkpoint holds only tensors, numbers, strings, lists and
dicts, so loading one cannot run code.

:func:`load_latest` tries ``latest.pt`` and then the numbered files newest first, and returns
the first one that loads and has the expected format, with the ones it skipped and why.
"""

from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path
from typing import Any

import torch

FORMAT = "depthswarm.checkpoint"
FORMAT_VERSION = 1
LATEST = "latest.pt"
_NUMBERED = re.compile(r"^ckpt_(\d{6,})\.pt$")
REQUIRED = ("format", "format_version", "update", "learner", "trainer", "config_toml")


class CheckpointError(RuntimeError):
    """A checkpoint could not be read; the message names the file(s) and the reason."""


def numbered_name(update: int) -> str:
    """``ckpt_000010.pt`` for update 10."""
    return f"ckpt_{update:06d}.pt"


def atomic_save(obj: Any, path: str | Path) -> None:
    """``torch.save`` to ``path`` atomically (temp file in the same directory + os.replace)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def _fsync_dir(d: Path) -> None:
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def save_checkpoint(ckpt_dir: str | Path, state: dict[str, Any], keep: int = 0) -> Path:
    """Write ``state`` (with ``state["update"]``) as the numbered file and as ``latest.pt``;
    then delete the oldest numbered files beyond ``keep`` (0 keeps all). Returns the numbered
    path."""
    missing = [k for k in REQUIRED if k not in state]
    if missing:
        raise ValueError(f"checkpoint state lacks {missing}")
    ckpt_dir = Path(ckpt_dir)
    path = ckpt_dir / numbered_name(int(state["update"]))
    atomic_save(state, path)
    atomic_save(state, ckpt_dir / LATEST)
    if keep > 0:
        for old in numbered(ckpt_dir)[:-keep]:
            if old != path:
                old.unlink(missing_ok=True)
    return path


def numbered(ckpt_dir: str | Path) -> list[Path]:
    """Numbered checkpoints, oldest first."""
    d = Path(ckpt_dir)
    if not d.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in d.iterdir() if (m := _NUMBERED.match(p.name))]
    return [p for _, p in sorted(found)]


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load and check one checkpoint; any problem raises :class:`CheckpointError`."""
    path = Path(path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist") from None
    except Exception as e:  # truncated zip, bad pickle, disallowed type, ...
        raise CheckpointError(
            f"checkpoint {str(path)!r} is truncated or corrupt ({type(e).__name__}: "
            f"{str(e).splitlines()[0] if str(e) else ''})") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {str(path)!r} is not a {FORMAT} file")
    if state.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {str(path)!r} has format version {state.get('format_version')!r}; "
            f"this build reads {FORMAT_VERSION}")
    missing = [k for k in REQUIRED if k not in state]
    if missing:
        raise CheckpointError(f"checkpoint {str(path)!r} lacks {missing}")
    update = state["update"]
    if isinstance(update, bool) or not isinstance(update, int) or update < 0:
        raise CheckpointError(f"checkpoint {str(path)!r} has update = {update!r}; it must be "
                              "an integer >= 0")
    if not isinstance(state["config_toml"], str):
        raise CheckpointError(f"checkpoint {str(path)!r} has a config_toml of type "
                              f"{type(state['config_toml']).__name__}; it must be TOML text")
    if not isinstance(state["learner"], dict) or not isinstance(state["trainer"], dict):
        raise CheckpointError(f"checkpoint {str(path)!r}: 'learner' and 'trainer' must be "
                              "tables")
    net = state["learner"].get("net") if isinstance(state["learner"], dict) else None
    if isinstance(net, dict):
        bad = [k for k, v in net.items()
               if isinstance(v, torch.Tensor) and v.is_floating_point()
               and not torch.isfinite(v).all()]
        if bad:
            raise CheckpointError(f"checkpoint {str(path)!r} holds NaN or inf weights in "
                                  f"{bad[:3]}; it cannot be evaluated or resumed from")
    return state


def net_state(state: dict[str, Any], path: str | Path) -> dict[str, torch.Tensor]:
    """The policy weights (``learner.net``) of a loaded checkpoint, or CheckpointError."""
    net = state["learner"].get("net") if isinstance(state.get("learner"), dict) else None
    if not isinstance(net, dict) or not all(isinstance(v, torch.Tensor) for v in net.values()):
        raise CheckpointError(f"checkpoint {str(path)!r} has no learner.net state dict")
    return net


def load_latest(ckpt_dir: str | Path) -> tuple[dict[str, Any], Path, list[str]]:
    """The newest good checkpoint: ``(state, path, skipped)``; ``skipped`` explains each
    damaged file passed over. Raises :class:`CheckpointError` when none loads.

    ``latest.pt`` is tried first, but a numbered file with a higher update wins: a kill
    between writing ``ckpt_N.pt`` and ``latest.pt`` must not lose update N."""
    ckpt_dir = Path(ckpt_dir)
    skipped: list[str] = []
    best: tuple[dict[str, Any], Path] | None = None
    latest = ckpt_dir / LATEST
    if latest.exists():
        try:
            best = load_checkpoint(latest), latest
        except CheckpointError as e:
            skipped.append(str(e))
    for p in reversed(numbered(ckpt_dir)):
        m = _NUMBERED.match(p.name)
        if best is not None and m and int(m.group(1)) <= int(best[0]["update"]):
            break
        try:
            best = load_checkpoint(p), p
            break
        except CheckpointError as e:
            skipped.append(str(e))
    if best is not None:
        return best[0], best[1], skipped
    detail = "; ".join(skipped) if skipped else "no checkpoint files"
    raise CheckpointError(f"no loadable checkpoint in {str(ckpt_dir)!r}: {detail}")


def load_path(path: str | Path) -> tuple[dict[str, Any], Path]:
    """A checkpoint file, or a run directory's (or checkpoints folder's) newest good one."""
    path = Path(path)
    if path.is_dir():
        d = path / "checkpoints" if (path / "checkpoints").is_dir() else path
        state, path, _ = load_latest(d)
        return state, path
    return load_checkpoint(path), path


def validated_score(path: str | Path) -> float | None:
    """``eval/score`` of a validated snapshot (``best.pt``, ``best_<update>.pt``); None when
    the file is missing, unreadable or carries no validation."""
    try:
        saved = torch.load(path, map_location="cpu", weights_only=True)
        return float(saved["validation"]["eval/score"])
    except Exception:
        return None


TOP_PREFIX = "best_"  # best_<update>.pt: one of the run.keep_best best validated snapshots


def top_name(update: int) -> str:
    return f"{TOP_PREFIX}{update:06d}.pt"


def kept_top(ckpt_dir: str | Path) -> list[tuple[float, int, Path]]:
    """``(eval/score, update, path)`` of the kept ``best_<update>.pt`` snapshots, the best
    first (the newer first on a tie); an unreadable one ranks last (and is pruned first)."""
    out = []
    for p in Path(ckpt_dir).glob(f"{TOP_PREFIX}[0-9]*.pt"):
        try:
            update = int(p.stem[len(TOP_PREFIX):])
        except ValueError:
            continue
        score = validated_score(p)
        out.append((float("-inf") if score is None else score, update, p))
    return sorted(out, key=lambda t: (t[0], t[1]), reverse=True)


def keep_top(ckpt_dir: str | Path, state: dict[str, Any], keep: int) -> Path | None:
    """Write ``state`` (a validated snapshot) as ``best_<update>.pt`` when its score ranks
    among the ``keep`` best kept, and delete those that fall out; its path, or None when it
    did not rank."""
    score, update = float(state["validation"]["eval/score"]), int(state["update"])
    kept = [t for t in kept_top(ckpt_dir) if t[1] != update]
    ranked = sorted([*kept, (score, update, None)], key=lambda t: (t[0], t[1]), reverse=True)
    path = None
    if any(t[2] is None for t in ranked[:keep]):
        path = Path(ckpt_dir) / top_name(update)
        atomic_save(state, path)
    for _, _, p in ranked[keep:]:
        if p is not None:
            p.unlink(missing_ok=True)
    return path
