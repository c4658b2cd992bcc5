"""Compare two reproduction reports on every number except timings and the environment.

``uccd check-report COMMITTED FRESH`` is CI's guard that the committed
``docs/reproduction.md`` is what ``uccd reproduce all`` prints: every line is compared as text
after masking what legitimately changes between runs —

* the sections ``## Timings`` and ``## Environment`` (wall-clock times, the versions and the
  machine);
* table columns whose header names a time (``time``, ``[s]``, ``[ms]``) and table rows whose
  first cell is ``time_s``;
* durations in prose (``353.0 s``, ``0.13 s here``) and speed-ups (``13× faster``);
* the provenance line (the one starting ``Computed by``, with the run's time and the
  studies a ``--resume`` kept);
* what the report itself declares not determined: a table cell marked † (a closed loop
  whose optimum moves with where the search evaluates and with the solver's tolerance) is
  compared to the digits it prints (``n.d.``: none, it agrees with anything), and the note
  that starts with a † (their measured spreads) is skipped.

Everything else — every objective, design, spread, count and explanation — must be equal,
a number up to one unit in its last printed digit (:func:`lines_agree`: a value that lies
within rounding of a printing boundary may print either way; a different optimum cannot).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = [
    "MASK",
    "UNDETERMINED",
    "ReportDifference",
    "lines_agree",
    "masked_lines",
    "report_differences",
]

#: The report's provenance line (run time, resumed studies, the paper's machine): skipped.
PROVENANCE = "Computed by `uccd reproduce all"

#: What a masked value is replaced by.
MASK = "<t>"
#: What a table cell marked † that determines no digit (``n.d. †``) becomes.
UNDETERMINED = "<†>"

#: Sections skipped as a whole (their heading starts the section, the next ``## `` ends it).
SKIPPED_SECTIONS = ("## Timings", "## Environment")

_TIME_HEADER = re.compile(r"time|\[s\]|\[ms\]", re.IGNORECASE)
_DURATION = re.compile(r"\d+(?:\.\d+)?(?:e[+-]?\d+)?\s?(?:ms|s|min)\b")
_NUMBER = re.compile(r"(?<![\w.])-?\d+(?:\.\d+)?(?:e[+-]?\d+)?(?![\w])")
_CELL_SEPARATOR = re.compile(r"(?<!\\)\|")
_SPEED_UP = re.compile(r"\d+(?:\.\d+)?× faster")


@dataclass(frozen=True)
class ReportDifference:
    """One line that differs after masking (1-based line numbers; 0 = missing line)."""

    committed_line: int
    fresh_line: int
    committed: str
    fresh: str

    def __str__(self) -> str:
        return (
            f"committed line {self.committed_line}: {self.committed!r}\n"
            f"    fresh line {self.fresh_line}: {self.fresh!r}"
        )


def _cells(line: str) -> list[str]:
    """Return the cells of a Markdown table row (an escaped pipe stays inside its cell)."""
    inner = line.strip().removeprefix("|").removesuffix("|")
    return [c.strip() for c in _CELL_SEPARATOR.split(inner)]


def _mask_prose(line: str) -> str:
    return _SPEED_UP.sub(MASK, _DURATION.sub(MASK, line))


def _mask_row(line: str, timed: list[bool]) -> str:
    cells = _cells(line)
    if cells and cells[0] == "time_s":
        return "| time_s | " + MASK
    out = [
        MASK if i < len(timed) and timed[i] else _undetermined_cell(c) if "†" in c
        else _mask_prose(c)
        for i, c in enumerate(cells)
    ]  # fmt: skip
    return "| " + " | ".join(out) + " |"


def _undetermined_cell(cell: str) -> str:
    """Return a † cell's value to the digits it claims (``n.d.``: :data:`UNDETERMINED`)."""
    value = cell.replace("†", "").strip()
    return UNDETERMINED if value in ("n.d.", "") else value


def masked_lines(text: str) -> list[tuple[int, str]]:
    """``(line number, masked line)`` of every compared line of a report (blank lines dropped)."""
    out: list[tuple[int, str]] = []
    skipping = False
    timed: list[bool] = []
    in_table = False
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.rstrip()
        if line.startswith("## "):
            skipping = line.startswith(SKIPPED_SECTIONS)
        if skipping or not line.strip() or line.startswith((PROVENANCE, "† ")):
            in_table = False
            continue
        if line.lstrip().startswith("|"):
            if not in_table:  # the header row: which columns are times
                timed = [bool(_TIME_HEADER.search(c)) for c in _cells(line)]
                in_table = True
                out.append((number, line))
                continue
            out.append((number, _mask_row(line, timed)))
            continue
        in_table = False
        out.append((number, _mask_prose(line)))
    return out


def _numbers_agree(a: str, b: str) -> bool:
    """Whether two printed numbers agree up to one unit of the coarser one's last digit.

    Integers (counts, horizons, steps) must be equal.
    """
    if not any(c in t for t in (a, b) for c in ".e"):
        return a == b
    try:
        x, y = float(a), float(b)
    except ValueError:
        return a == b

    def unit(t: str) -> float:
        mantissa, _, exponent = t.lower().partition("e")
        decimals = len(mantissa.split(".")[1]) if "." in mantissa else 0
        return 10.0 ** (int(exponent or 0) - decimals)

    return abs(x - y) <= 1.000001 * max(unit(a), unit(b))


def lines_agree(a: str, b: str) -> bool:
    """Whether two masked lines have the same text and the same numbers to their digits.

    A number with decimals may differ by one unit in the last printed digit of the coarser
    of the two (a value within rounding of a printing boundary, or a † cell that claims
    fewer digits than the other run determined); integers and the text must be equal; a
    table cell that determines nothing (:data:`UNDETERMINED`) agrees with any cell.
    """
    if a.startswith("|") and b.startswith("|"):
        ca, cb = _cells(a), _cells(b)
        return len(ca) == len(cb) and all(
            UNDETERMINED in (x, y) or _text_agrees(x, y) for x, y in zip(ca, cb, strict=True)
        )
    return _text_agrees(a, b)


def _text_agrees(a: str, b: str) -> bool:
    ta, tb = _NUMBER.split(a), _NUMBER.split(b)
    na, nb = _NUMBER.findall(a), _NUMBER.findall(b)
    return ta == tb and len(na) == len(nb) and all(map(_numbers_agree, na, nb))


def report_differences(committed: str, fresh: str) -> list[ReportDifference]:
    """Every line on which two reports differ after masking, in order.

    Lines are aligned by :class:`difflib.SequenceMatcher` on their text with the numbers
    blanked, so a line added or removed shows as one difference (line number 0 on the side
    that lacks it); aligned lines must agree by :func:`lines_agree`.
    """
    import difflib

    a, b = masked_lines(committed), masked_lines(fresh)
    shape_a = [_NUMBER.sub("#", t).replace(UNDETERMINED, "#") for _, t in a]
    shape_b = [_NUMBER.sub("#", t).replace(UNDETERMINED, "#") for _, t in b]
    diffs = []
    matcher = difflib.SequenceMatcher(a=shape_a, b=shape_b, autojunk=False)
    for op, i1, i2, j1, j2 in matcher.get_opcodes():
        if op == "equal" or (op == "replace" and i2 - i1 == j2 - j1):
            for i, j in zip(range(i1, i2), range(j1, j2), strict=True):
                if not lines_agree(a[i][1], b[j][1]):
                    diffs.append(ReportDifference(a[i][0], b[j][0], a[i][1], b[j][1]))
            continue
        for i in range(i1, i2):
            diffs.append(ReportDifference(a[i][0], 0, a[i][1], ""))
        for j in range(j1, j2):
            diffs.append(ReportDifference(0, b[j][0], "", b[j][1]))
    return diffs
