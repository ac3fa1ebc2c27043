"""Record one measured row (shared by every benchmark): its cells go to BENCHMARKS.csv, which
keeps every row ever recorded, and its section's table in BENCHMARKS.md shows the newest."""

from __future__ import annotations

import argparse
import contextlib
import csv
import datetime as _dt
import os
import platform
import re
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

BENCHMARKS_MD = Path(__file__).resolve().parent.parent / "BENCHMARKS.md"
# Every row ever recorded, one line per cell (long format), beside BENCHMARKS.md.
BENCHMARKS_CSV = BENCHMARKS_MD.with_suffix(".csv")
CSV_HEADER = ["section", "date", "column", "value"]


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


def run_dirs_args(doc: str, argv: list[str] | None) -> argparse.Namespace:
    """The arguments of a benchmark that reads finished runs: run directories, ``--note``
    (said beside the machine) and ``--no-append``."""
    p = argparse.ArgumentParser(description=doc.splitlines()[0])
    p.add_argument("runs", nargs="+", type=Path, help="run directories")
    p.add_argument("--note", default="", help="e.g. 'loaded': the machine was not quiet")
    p.add_argument("--no-append", action="store_true", help="print only")
    return p.parse_args(argv)


def machine() -> str:
    return f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"


def _cells(line: str) -> list[str]:
    """The cells of one Markdown table line, stripped (``\\|`` does not split a cell)."""
    inner = line.strip()
    inner = inner[1:] if inner.startswith("|") else inner
    inner = inner[:-1] if inner.endswith("|") and not inner.endswith("\\|") else inner
    return [c.strip() for c in re.split(r"(?<!\\)\|", inner)]


def _table_line(cells: list[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def _date_table(lines: list[str], start: int, stop: int) -> tuple[int, int] | None:
    """``(header line, end)`` of the first table in ``lines[start:stop]`` whose first column
    is ``date`` (``end``: one past its last row), or None."""
    for i in range(start, stop - 1):
        if (lines[i].startswith("|") and lines[i + 1].startswith("|")
                and _cells(lines[i])[0] == "date"
                and set(lines[i + 1].replace("|", "").strip()) <= set("-: ")):
            end = i + 2
            while end < stop and lines[end].startswith("|"):
                end += 1
            return i, end
    return None


def date_tables(text: str) -> dict[str, tuple[list[str], list[list[str]]]]:
    """``{section: (header, rows)}`` of every ``## section`` of a BENCHMARKS.md text that has
    a table whose first column is ``date`` (cells as written, the date included)."""
    lines = text.split("\n")
    heads = [i for i, x in enumerate(lines) if x.startswith("## ")] + [len(lines)]
    out = {}
    for a, b in zip(heads, heads[1:], strict=False):
        found = _date_table(lines, a + 1, b)
        if found:
            i, end = found
            out[lines[a][3:].strip()] = (_cells(lines[i]), [_cells(x) for x in lines[i + 2:end]])
    return out


def csv_rows(path: Path | None = None) -> list[tuple[str, str, dict[str, str]]]:
    """``(section, date, {column: value})`` of every row in BENCHMARKS.csv, in file order (a
    row ends where the section or date changes or a column comes again)."""
    path = BENCHMARKS_CSV if path is None else path
    out: list[tuple[str, str, dict[str, str]]] = []
    with path.open(newline="") as f:
        for rec in csv.DictReader(f):
            key = (rec["section"], rec["date"])
            if not out or out[-1][:2] != key or rec["column"] in out[-1][2]:
                out.append((*key, {}))
            out[-1][2][rec["column"]] = rec["value"]
    return out


def _append_csv(section: str, stamp: str, header: list[str], row: list[str]) -> None:
    new = not BENCHMARKS_CSV.exists() or BENCHMARKS_CSV.stat().st_size == 0
    with BENCHMARKS_CSV.open("a", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        if new:
            w.writerow(CSV_HEADER)
        w.writerows([section, stamp, c, v] for c, v in zip(header, row, strict=True))


def append_row(section: str, header: list[str], row: list[str], command: str, *,
               when: _dt.datetime | None = None) -> None:
    """Record one measured ``row`` (its ``date`` is ``when``, by default now, to the minute).

    Its cells go to BENCHMARKS.csv (long format, every row ever recorded); the table of
    ``## section`` in BENCHMARKS.md then shows ``header`` and only the newest rows: this one
    and those of the same minute already there (the other rows of this benchmark run). The
    section is created, with its command, if missing; text before and after the table stays."""
    row = [str(x) for x in row]
    if len(row) != len(header):
        raise ValueError(f"{len(row)} cells for {len(header)} columns")
    stamp = (when or _dt.datetime.now()).strftime("%Y-%m-%d %H:%M")
    _append_csv(section, stamp, list(header), row)
    head = ["date", *header]
    table = [_table_line(head), "|" + "---|" * len(head)]
    line = _table_line([stamp, *row])
    text = BENCHMARKS_MD.read_text() if BENCHMARKS_MD.exists() else "# Benchmarks\n"
    lines = text.rstrip("\n").split("\n")
    title = f"## {section}"
    if title not in lines:
        lines += ["", title, "", f"Command: `{command}`", "", *table, line]
    else:
        at = lines.index(title)
        stop = next((i for i in range(at + 1, len(lines)) if lines[i].startswith("## ")),
                    len(lines))
        found = _date_table(lines, at + 1, stop)
        if found:
            i, end = found
            same = [x for x in lines[i + 2:end]
                    if _cells(lines[i]) == head and _cells(x)[0] == stamp]
            lines[i:end] = [*table, *same, line]
        else:  # no table yet: under the command line, else at the section's end
            j = next((k + 1 for k in range(at + 1, stop) if lines[k].startswith("Command: ")),
                     None)
            if j is None:
                j = stop
                while j > at + 1 and not lines[j - 1].strip():
                    j -= 1
            lines[j:j] = ["", *table, line] + ([""] if j < len(lines) and lines[j].strip() else [])
    BENCHMARKS_MD.write_text("\n".join(lines) + "\n")
