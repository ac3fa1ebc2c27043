"""Every command the README and the docs pages show runs as written: each ``python -m`` module
or ``python SCRIPT`` of the project exists and knows every flag the line uses (its ``--help``
lists it), and ``learner.main`` lines parse with its own parser."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from functools import cache
from pathlib import Path

import pytest

from tests.test_deploy import check_learner_args, flags_of, readme_commands

REPO = Path(__file__).resolve().parent.parent
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]


def python_commands() -> list[tuple[str, list[str]]]:
    """(page: line, words after the interpreter) of every project Python command."""
    out = []
    for page in PAGES:
        for cmd in readme_commands(page):
            if cmd and re.fullmatch(r"(\.venv/bin/)?python(3(\.11)?)?", cmd[0]):
                where = f"{page.relative_to(REPO)}: {' '.join(cmd)}"
                out.append((where, cmd[1:]))
    return out


@cache
def help_of(argv: tuple[str, ...]) -> str:
    res = subprocess.run([sys.executable, *argv, "--help"], cwd=REPO, capture_output=True,
                         text=True, timeout=300, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert res.returncode == 0, f"{' '.join(argv)} --help: {res.stderr[-2000:]}"
    return res.stdout


def test_the_pages_show_python_commands():
    mods = {w[1] for _, w in python_commands() if w[:1] == ["-m"]}
    assert {"learner.main", "evaluation"} <= mods


@pytest.mark.parametrize("where,words", python_commands(), ids=lambda x: str(x)[:60])
def test_every_python_command_runs_as_written(where: str, words: list[str]):
    if words[:1] == ["-m"]:
        module, args = words[1], words[2:]
        if module in ("pytest", "pip", "venv"):
            return  # other tools
        if module == "learner.main":
            check_learner_args(args, where)
            return
        text = help_of(("-m", module))
    elif words and words[0].endswith(".py"):
        assert (REPO / words[0]).is_file(), f"{where}: no {words[0]}"
        args = words[1:]
        text = help_of((words[0],))
    else:
        return  # python -c and the like
    for flag in flags_of(args):
        assert re.search(rf"{re.escape(flag)}\b", text), f"{where}: no {flag} in its --help"
