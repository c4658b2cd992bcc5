"""Every Markdown table we commit or generate renders: each row has the header's cell count."""

import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
CELL_SPLIT = re.compile(r"(?<!\\)\|")


def tables(text):
    """Yield (first line number, rows) of each table: runs of lines starting with '|'."""
    block, start = [], 0
    in_code = False
    for i, line in enumerate([*text.splitlines(), ""], start=1):
        if line.startswith("```"):
            in_code = not in_code
        if not in_code and line.lstrip().startswith("|"):
            if not block:
                start = i
            block.append(line.strip())
        elif block:
            yield start, block
            block = []


def bad_rows(text):
    out = []
    for start, rows in tables(text):
        counts = [len(CELL_SPLIT.split(r.strip("|"))) for r in rows]
        if len(rows) >= 2 and not re.fullmatch(
            r"\|?\s*:?-{3,}:?\s*(\|\s*:?-{3,}:?\s*)*\|?", rows[1]
        ):
            out.append((start, "second row is not a separator"))
        out += [
            (start + j, f"{c} cells, header has {counts[0]}")
            for j, c in enumerate(counts)
            if c != counts[0]
        ]
    return out


COMMITTED = sorted([ROOT / "README.md", *(ROOT / "docs").glob("*.md")])


@pytest.mark.parametrize("path", COMMITTED, ids=[p.name for p in COMMITTED])
def test_committed_tables_render(path):
    assert bad_rows(path.read_text()) == []


def test_generated_report_tables_render(tmp_path):
    from uccd.cli import main

    out = tmp_path / "rep"
    assert (
        main(["reproduce", "all", "--fast", "--quiet", "--only", "ccd,olmc-wcr", "--out", str(out)])
        == 0
    )
    text = (out / "REPORT.md").read_text()
    assert "|Δ|" not in text.replace("\\|", "")  # escaped where it occurs
    assert bad_rows(text) == []


def test_checker_catches_an_unescaped_pipe():
    assert bad_rows("| a | b |\n|---|---|\n| x | max|y| |\n")


def test_msmpc_table_writer_takes_dicts_or_rows_under_headers_and_refuses_short_rows():
    import msmpc
    from msmpc.experiments.tables import markdown_table

    by_key = markdown_table([{"a": 1.0, "b": "x|y"}, {"a": 2}])
    assert by_key.splitlines() == ["| a | b |", "|---|---|", "| 1 | x\\|y |", "| 2 |  |"]
    text = markdown_table([[0.5, None]], ["h", "k"], fmt=lambda v: "—" if v is None else str(v))
    assert text.splitlines()[-1] == "| 0.5 | — |"
    assert markdown_table([]) == "" and markdown_table([], ["h"]) == "| h |\n|---|"
    with pytest.raises(msmpc.ValidationError, match="row 0 has 1 cells for 2 headers"):
        markdown_table([[1.0]], ["a", "b"])
