"""Append one measured row to BENCHMARKS.md (shared by every benchmark)."""

from __future__ import annotations

import contextlib
import datetime as _dt
import os
import platform
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

BENCHMARKS_MD = Path(__file__).resolve().parent.parent / "BENCHMARKS.md"


@contextlib.contextmanager
def commit_worktree(ref: str) -> Iterator[tuple[str, Path]]:
    """``(short hash, path)`` of a temporary git worktree of commit ``ref`` (a baseline that
    runs with this checkout's Python), removed afterwards."""
    root = BENCHMARKS_MD.parent
    rev = subprocess.run(["git", "rev-parse", "--short", ref], cwd=root, check=True,
                         capture_output=True, text=True).stdout.strip()
    tree = Path(tempfile.mkdtemp(prefix="bench_ref_")) / "tree"
    subprocess.run(["git", "worktree", "add", "--detach", str(tree), rev], cwd=root, check=True,
                   capture_output=True)
    try:
        yield rev, tree
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=root,
                       capture_output=True)


def machine() -> str:
    return f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"


def append_row(section: str, header: list[str], row: list[str], command: str) -> None:
    """Append ``row`` under ``## section`` (created with ``header`` if missing)."""
    text = BENCHMARKS_MD.read_text() if BENCHMARKS_MD.exists() else "# Benchmarks\n"
    title = f"## {section}"
    stamp = _dt.datetime.now().strftime("%Y-%m-%d %H:%M")
    line = "| " + " | ".join([stamp, *row]) + " |"
    if title not in text:
        text = text.rstrip() + (
            f"\n\n{title}\n\nCommand: `{command}`\n\n"
            + "| " + " | ".join(["date", *header]) + " |\n"
            + "|" + "---|" * (len(header) + 1) + "\n")
        text += line + "\n"
    else:
        head, rest = text.split(title, 1)
        nxt = rest.find("\n## ")
        body, tail = (rest, "") if nxt < 0 else (rest[:nxt], rest[nxt:])
        # Under the section's last table row, so notes written after the table stay after it.
        lines = body.rstrip().split("\n")
        rows = [i for i, x in enumerate(lines) if x.startswith("|")]
        at = rows[-1] + 1 if rows else len(lines)
        lines.insert(at, line)
        text = head + title + "\n".join(lines) + "\n" + tail
    BENCHMARKS_MD.write_text(text)
