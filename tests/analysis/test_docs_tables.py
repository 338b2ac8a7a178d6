"""The tables of docs/experiments.md equal what the commands beside them print (issue 13:
a committed row did not reproduce). The quick experiments run here; the slow ones
(cp-control, closed-loop-dexterity, actuator-failure) are compared by
``scripts/doc_tables.py --check``, which says so."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from redlink.analysis import experiments as ex

ROOT = Path(__file__).resolve().parents[2]
DOC = (ROOT / "docs" / "experiments.md").read_text()
#: The two tables of docs/experiments.md that no experiment prints: metric definitions, timings.
NOT_EXPERIMENT_TABLES = ("| key | unit | meaning |", "| what | time |")


def test_every_experiment_table_in_the_docs_has_its_source():
    marked = re.findall(r"<!-- doc-table: (\S+) -->", DOC)
    assert sorted(marked) == sorted(ex.DOC_TABLES) and len(set(marked)) == len(marked)
    lines = DOC.split("\n")
    headers = [k for k in range(len(lines) - 1) if lines[k].startswith("|") and lines[k + 1].startswith("|---")]
    unmarked = [lines[k] for k in headers if not lines[k - 1].startswith("<!-- doc-table:")]
    assert len(headers) == len(ex.DOC_TABLES) + len(NOT_EXPERIMENT_TABLES)
    assert sorted(h for h in unmarked if h.startswith(NOT_EXPERIMENT_TABLES)) == sorted(unmarked)
    for spec in ex.DOC_TABLES.values():
        assert spec.experiment in ex.EXPERIMENTS
        assert f"redlink experiment {spec.experiment} --no-ros" in DOC


@pytest.fixture(scope="module")
def quick_results(tmp_path_factory):
    out = tmp_path_factory.mktemp("doc_tables")
    names = dict.fromkeys(s.experiment for s in ex.DOC_TABLES.values() if s.quick)
    return {name: ex.run_experiment(name, out / name, progress=False) for name in names}


@pytest.mark.parametrize("table_id", [i for i, s in ex.DOC_TABLES.items() if s.quick])
def test_quick_tables_equal_what_the_commands_print(quick_results, table_id):
    spec = ex.DOC_TABLES[table_id]
    problems = ex.compare_doc_table(ex.doc_table_in(DOC, table_id), quick_results[spec.experiment], spec)
    assert not problems, "regenerate with: .venv/bin/python scripts/doc_tables.py --write\n" + "\n".join(problems)


def test_a_changed_cell_is_found(quick_results):
    spec = ex.DOC_TABLES["tip-mass"]
    table = ex.doc_table_in(DOC, "tip-mass")
    changed = table.replace("| 308.3 |", "| 308.4 |", 1)
    assert changed != table
    problems = ex.compare_doc_table(changed, quick_results["tip-mass"], spec)
    assert problems == ["row 1 (0), T1_peak_Nm: docs 308.4, now 308.3"]
    # ... but a wall-clock column is not compared.
    step = ex.DOC_TABLES["tip-mass/step-size"]
    cols = ex.doc_table_in(DOC, "tip-mass/step-size").split("\n")
    row = cols[2].split("|")
    row[4] = " 99 "   # rk4_time_s
    cols[2] = "|".join(row)
    assert ex.compare_doc_table("\n".join(cols), quick_results["tip-mass"], step) == []


def test_the_script_refuses_an_unknown_table():
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "doc_tables.py"), "--check", "no-such-table"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "unknown table 'no-such-table'" in r.stderr
