"""The tables of docs/experiments.md and where they come from (``scripts/doc_tables.py``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from ..report import format_value
from ._common import ExperimentResult, _plain


@dataclass(frozen=True)
class DocTable:
    """A table of docs/experiments.md and where it comes from: experiment ``experiment``
    (``redlink experiment NAME --no-ros``), its main table (``source`` None) or the extra
    table titled ``source``, the ``columns`` shown (None: all), cells to ``digits``
    significant digits. ``volatile`` columns are wall-clock times: written, never compared.
    ``quick``: cheap enough for the test suite (tests/analysis/test_docs_tables.py); the
    others are compared by ``scripts/doc_tables.py --check`` (its docstring says so)."""

    experiment: str
    source: str | None = None
    columns: tuple | None = None
    digits: int = 4
    volatile: tuple = ()
    quick: bool = False


#: Every table of docs/experiments.md, by the id of its ``<!-- doc-table: ID -->`` marker.
DOC_TABLES: dict[str, DocTable] = {
    "max-manipulability": DocTable("max-manipulability", quick=True),
    "cp-control/summary": DocTable("cp-control", "performance on response: per arm and method over trajectories A-E"),
    "cp-control/all": DocTable("cp-control"),
    "tip-mass": DocTable("tip-mass", quick=True),
    "tip-mass/step-size": DocTable("tip-mass", "step-size study", quick=True,
                                   volatile=("rk4_time_s", "euler_time_s", "runner_time_s")),
    "closed-loop-dexterity": DocTable("closed-loop-dexterity"),
    "actuator-failure": DocTable("actuator-failure", columns=(
        "arm", "case", "mode", "damping", "before_max_m", "after_max_m", "after_rms_m", "settled_max_m",
        "held_steps_after"), digits=3),
}

DOC_TABLE_MARKER = "<!-- doc-table: {} -->"
_ROW_KEYS = ("arm", "trajectory", "method", "case", "mode", "damping", "variant", "mu", "h_s")   # name a row


def doc_table_rows(result: ExperimentResult, spec: DocTable) -> tuple[list, list]:
    """(columns, rows of cell strings) of the docs table ``spec`` from an experiment's result."""
    if spec.source is None:
        cols, rows = result.columns, result.rows
    else:
        cols, rows = result.extra_tables[spec.source]
    cols = list(spec.columns or cols)

    def cell(v):
        if isinstance(v, str):
            return v
        s = format_value(_plain(v), spec.digits)
        return "–" if s == "-" else s   # the docs' dash for "none"

    return cols, [[cell(r.get(c)) for c in cols] for r in rows]


def doc_table_markdown(result: ExperimentResult, spec: DocTable) -> str:
    """The markdown of a docs table (header, rule, rows), as docs/experiments.md has it."""
    cols, rows = doc_table_rows(result, spec)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def doc_table_in(doc: str, table_id: str) -> str:
    """The markdown table that follows the marker of ``table_id`` in ``doc`` (raises
    KeyError without the marker)."""
    marker = DOC_TABLE_MARKER.format(table_id)
    if marker not in doc:
        raise KeyError(f"docs/experiments.md has no {marker}")
    after = doc.split(marker, 1)[1].lstrip("\n").split("\n")
    lines = []
    for line in after:
        if not line.startswith("|"):
            break
        lines.append(line)
    return "\n".join(lines)


def compare_doc_table(doc_table: str, result: ExperimentResult, spec: DocTable) -> list[str]:
    """Differences (one line each) between a committed docs table and what the experiment
    prints, at display precision; empty when equal. ``volatile`` columns are skipped."""
    fresh = doc_table_markdown(result, spec).split("\n")
    old = doc_table.split("\n")
    cols = [c.strip() for c in fresh[0].strip("|").split("|")]
    problems = []
    if old[:1] != fresh[:1]:
        return [f"columns differ: docs {old[:1]} vs now {fresh[:1]}"]
    if len(old) != len(fresh):
        problems.append(f"{len(old) - 2} rows in the docs, {len(fresh) - 2} now")
    skip = {cols.index(c) for c in spec.volatile if c in cols}
    for k, (a, b) in enumerate(zip(old[2:], fresh[2:])):
        ca = [c.strip() for c in a.strip("|").split("|")]
        cb = [c.strip() for c in b.strip("|").split("|")]
        for j, (x, y) in enumerate(zip(ca, cb)):
            if j not in skip and x != y:
                label = " ".join(cb[i] for i, c in enumerate(cols) if c in _ROW_KEYS) or cb[0]
                problems.append(f"row {k + 1} ({label}), {cols[j]}: docs {x}, now {y}")
    return problems


def replace_doc_table(doc: str, table_id: str, markdown: str, keep: Sequence[str] = ()) -> str:
    """``doc`` with the table after ``table_id``'s marker replaced by ``markdown``; the
    cells of the columns ``keep`` (wall-clock times) stay as committed where the rows match."""
    old = doc_table_in(doc, table_id)
    new_lines, old_lines = markdown.split("\n"), old.split("\n")
    cols = [c.strip() for c in new_lines[0].strip("|").split("|")]
    kept = [cols.index(c) for c in keep if c in cols]
    if kept and len(new_lines) == len(old_lines) and new_lines[0] == old_lines[0]:
        for k in range(2, len(new_lines)):
            a = [c.strip() for c in old_lines[k].strip("|").split("|")]
            b = [c.strip() for c in new_lines[k].strip("|").split("|")]
            for j in kept:
                b[j] = a[j]
            new_lines[k] = "| " + " | ".join(b) + " |"
        markdown = "\n".join(new_lines)
    marker = DOC_TABLE_MARKER.format(table_id)
    head, tail = doc.split(marker, 1)
    return head + marker + tail.replace(old, markdown, 1)


def _csv_value(text: str):
    if text == "":
        return None
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def result_from_files(name: str, outdir: str | Path) -> ExperimentResult:
    """The tables of a finished ``redlink experiment NAME --out DIR`` read back from its CSV
    files (full precision, as :meth:`ExperimentResult.write` wrote them), with the figures
    found there: what the docs tables need without running the experiment again."""
    import csv
    outdir = Path(outdir)

    def read(path):
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
        cols = rows[0]
        return cols, [{c: _csv_value(v) for c, v in zip(cols, r)} for r in rows[1:]]

    cols, rows = read(outdir / "table.csv")
    extra = {}
    for spec in DOC_TABLES.values():
        if spec.experiment == name and spec.source is not None:
            slug = spec.source.split(":")[0].strip().replace(" ", "_")
            extra[spec.source] = read(outdir / f"{slug}.csv")
    return ExperimentResult(name, {}, cols, rows, figures=sorted(str(p) for p in outdir.glob("*.png")),
                            outdir=outdir, extra_tables=extra)
