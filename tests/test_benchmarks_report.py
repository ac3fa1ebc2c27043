"""benchmarks/_report.py's ``append_row``: BENCHMARKS.csv keeps every measured row (long format:
section, date, column, value), BENCHMARKS.md shows each section's command, header and newest
rows with its notes; and the shipped pair agree."""

from __future__ import annotations

import csv
import datetime as dt
import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SPEC = importlib.util.spec_from_file_location("bench_report", ROOT / "benchmarks" / "_report.py")
report = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(report)

SECTION = "Widget throughput (2 cores)"
HEADER = ["scene", "widgets/s", "ratio"]
CMD = "python benchmarks/widgets.py --steps 10"


@pytest.fixture
def files(tmp_path, monkeypatch):
    md, cs = tmp_path / "BENCHMARKS.md", tmp_path / "BENCHMARKS.csv"
    monkeypatch.setattr(report, "BENCHMARKS_MD", md)
    monkeypatch.setattr(report, "BENCHMARKS_CSV", cs)
    return md, cs


def at(hh: int, mm: int, ss: int = 0) -> dt.datetime:
    return dt.datetime(2027, 1, 2, hh, mm, ss)


def table_rows(md: Path, section: str = SECTION) -> list[list[str]]:
    return report.date_tables(md.read_text())[section][1]


def csv_lines(cs: Path) -> list[list[str]]:
    with cs.open(newline="") as f:
        return list(csv.reader(f))


def test_a_new_section_gets_its_command_header_and_row(files):
    md, cs = files
    md.write_text("# Benchmarks\n\n## Other\n\nCommand: `python x.py`\n\nSome notes.\n")
    report.append_row(SECTION, HEADER, ["square", "1200", "1.10"], CMD, when=at(10, 5))
    text = md.read_text()
    assert text.startswith("# Benchmarks\n\n## Other\n\nCommand: `python x.py`\n\nSome notes.\n")
    assert (f"\n## {SECTION}\n\nCommand: `{CMD}`\n\n| date | scene | widgets/s | ratio |\n"
            "|---|---|---|---|\n| 2027-01-02 10:05 | square | 1200 | 1.10 |\n") in text
    assert csv_lines(cs) == [
        ["section", "date", "column", "value"],
        [SECTION, "2027-01-02 10:05", "scene", "square"],
        [SECTION, "2027-01-02 10:05", "widgets/s", "1200"],
        [SECTION, "2027-01-02 10:05", "ratio", "1.10"],
    ]


def test_missing_files_are_created(files):
    md, cs = files
    report.append_row(SECTION, HEADER, ["square", 7, 0.5], CMD)  # now, numbers as cells
    assert md.read_text().startswith(f"# Benchmarks\n\n## {SECTION}\n\nCommand: `{CMD}`\n")
    [row] = table_rows(md)
    assert re.fullmatch(r"\d{4}-\d\d-\d\d \d\d:\d\d", row[0]) and row[1:] == ["square", "7", "0.5"]
    assert csv_lines(cs)[0] == ["section", "date", "column", "value"]
    assert report.csv_rows(cs) == [(SECTION, row[0], dict(zip(HEADER, row[1:], strict=True)))]


def test_a_second_append_replaces_the_shown_row_and_the_csv_keeps_both(files):
    md, cs = files
    report.append_row(SECTION, HEADER, ["square", "1200", "1.10"], CMD, when=at(10, 5))
    report.append_row(SECTION, HEADER, ["square", "1350", "1.21"], CMD, when=at(11, 40))
    assert table_rows(md) == [["2027-01-02 11:40", "square", "1350", "1.21"]]
    assert md.read_text().count(f"## {SECTION}") == 1
    assert md.read_text().count("| date | scene |") == 1
    assert report.csv_rows(cs) == [
        (SECTION, "2027-01-02 10:05", {"scene": "square", "widgets/s": "1200", "ratio": "1.10"}),
        (SECTION, "2027-01-02 11:40", {"scene": "square", "widgets/s": "1350", "ratio": "1.21"}),
    ]
    assert len(csv_lines(cs)) == 1 + 2 * len(HEADER)


def test_rows_of_the_same_minute_stay_together(files):
    md, cs = files
    report.append_row(SECTION, HEADER, ["square", "1", "1"], CMD, when=at(9, 0))
    report.append_row(SECTION, HEADER, ["square", "2", "2"], CMD, when=at(10, 5, 1))
    report.append_row(SECTION, HEADER, ["circle", "3", "3"], CMD, when=at(10, 5, 59))
    assert table_rows(md) == [["2027-01-02 10:05", "square", "2", "2"],
                              ["2027-01-02 10:05", "circle", "3", "3"]]
    report.append_row(SECTION, HEADER, ["square", "4", "4"], CMD, when=at(10, 6))
    assert table_rows(md) == [["2027-01-02 10:06", "square", "4", "4"]]
    rows = report.csv_rows(cs)
    assert [(d, r["scene"]) for _, d, r in rows] == [
        ("2027-01-02 09:00", "square"), ("2027-01-02 10:05", "square"),
        ("2027-01-02 10:05", "circle"), ("2027-01-02 10:06", "square")]


def test_notes_and_the_other_sections_survive_an_append(files):
    md, cs = files
    md.write_text(
        "# Benchmarks\n\nIntro.\n\n"
        f"## {SECTION}\n\nCommand: `{CMD}`\n\nProse before the table.\n\n"
        "| date | scene | widgets/s | ratio |\n|---|---|---|---|\n"
        "| 2027-01-01 08:00 | square | 900 | 1.00 |\n"
        "| 2027-01-01 08:30 | square | 950 | 1.05 |\n\n"
        "The 08:00 row ran on a loaded machine.\n\nA second paragraph of notes.\n\n"
        f"## {SECTION} (a longer title)\n\n| what | per call |\n|---|---|\n| x | 1 us |\n\n"
        "Its notes.\n")
    report.append_row(SECTION, HEADER, ["square", "1000", "1.10"], CMD, when=at(12, 0))
    assert md.read_text() == (
        "# Benchmarks\n\nIntro.\n\n"
        f"## {SECTION}\n\nCommand: `{CMD}`\n\nProse before the table.\n\n"
        "| date | scene | widgets/s | ratio |\n|---|---|---|---|\n"
        "| 2027-01-02 12:00 | square | 1000 | 1.10 |\n\n"
        "The 08:00 row ran on a loaded machine.\n\nA second paragraph of notes.\n\n"
        f"## {SECTION} (a longer title)\n\n| what | per call |\n|---|---|\n| x | 1 us |\n\n"
        "Its notes.\n")
    assert [d for _, d, _ in report.csv_rows(cs)] == ["2027-01-02 12:00"]


def test_a_section_without_a_table_gets_one_under_its_command(files):
    md, _ = files
    md.write_text(f"# Benchmarks\n\n## {SECTION}\n\nCommand: `{CMD}`\n\nNotes only.\n")
    report.append_row(SECTION, HEADER, ["square", "5", "1"], CMD, when=at(8, 0))
    assert md.read_text() == (
        f"# Benchmarks\n\n## {SECTION}\n\nCommand: `{CMD}`\n\n"
        "| date | scene | widgets/s | ratio |\n|---|---|---|---|\n"
        "| 2027-01-02 08:00 | square | 5 | 1 |\n\nNotes only.\n")


def test_a_changed_header_replaces_the_shown_one_and_the_csv_quotes_cells(files):
    md, cs = files
    report.append_row(SECTION, HEADER, ["square", "1", "1"], CMD, when=at(8, 0))
    wider = [*HEADER, "note"]
    report.append_row(SECTION, wider, ["square", "2", "1", 'loaded, "busy"'], CMD, when=at(8, 0))
    assert report.date_tables(md.read_text())[SECTION] == (
        ["date", *wider], [["2027-01-02 08:00", "square", "2", "1", 'loaded, "busy"']])
    assert report.csv_rows(cs)[-1][2]["note"] == 'loaded, "busy"'
    assert '"loaded, ""busy"""' in cs.read_text()
    with pytest.raises(ValueError):
        report.append_row(SECTION, HEADER, ["too", "few"], CMD)


def test_the_shipped_markdown_and_csv_agree():
    md_path, csv_path = ROOT / "BENCHMARKS.md", ROOT / "BENCHMARKS.csv"
    assert report.BENCHMARKS_CSV == csv_path
    assert csv_lines(csv_path)[0] == ["section", "date", "column", "value"]
    shown = report.date_tables(md_path.read_text())
    kept = report.csv_rows(csv_path)
    assert {sec for sec, _, _ in kept} == set(shown), "a section of one file is not in the other"
    for sec, (head, rows) in shown.items():
        assert head[0] == "date" and rows, sec
        history = [(d, r) for s, d, r in kept if s == sec]
        newest = [(d, r) for d, r in history if d == history[-1][0]]
        # The table shows exactly the rows of the section's newest timestamp in the csv.
        assert [(row[0], dict(zip(head[1:], row[1:], strict=True))) for row in rows] == newest, sec
    text = md_path.read_text()
    assert "BENCHMARKS.csv" in text.split("\n## ", 1)[0], "the top line names the csv"
