"""Check (or regenerate) the tables and figures of docs/experiments.md from the commands beside them.

    .venv/bin/python scripts/doc_tables.py --check            # every table; exit 1 on a difference
    .venv/bin/python scripts/doc_tables.py --check --quick    # only the quick ones (what the test suite runs)
    .venv/bin/python scripts/doc_tables.py --write [ID ...]   # rewrite the tables, copy the figures
    .venv/bin/python scripts/doc_tables.py --check --from DIR # the runs in DIR/<experiment>/, not new ones

Each table of docs/experiments.md follows a ``<!-- doc-table: ID -->`` marker; ID names a
:data:`redlink.analysis.experiments.DOC_TABLES` entry: the experiment (``redlink experiment
NAME --no-ros``), which of its tables, which columns, how many digits. ``--check`` runs
each experiment once and compares every cell at display precision, skipping the
wall-clock columns. The test suite (tests/analysis/test_docs_tables.py) checks the quick
tables (max-manipulability, tip-mass: ~30 s); the slow ones (cp-control, closed-loop-
dexterity, actuator-failure: ~1-3 min each on the 2-core machine) only this script
compares: run it with ``--check`` after a change to the core that could move them.

``--write`` also copies the experiment's figures that docs/figures/ shows, reduced to 64
colours (what the docs keep); it keeps the committed wall-clock columns unless ``--times``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "experiments.md"
FIGURES = ROOT / "docs" / "figures"


def reduce_figure(src: Path, dest: Path) -> None:
    """The experiment's PNG as the docs keep it: 64 colours."""
    from PIL import Image
    Image.open(src).convert("RGB").quantize(64).save(dest, optimize=True)


def main(argv=None) -> int:
    from redlink.analysis.experiments import (DOC_TABLES, compare_doc_table, doc_table_in, doc_table_markdown,
                                              replace_doc_table, result_from_files, run_experiment)
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--check", action="store_true", help="compare the committed tables with fresh runs")
    mode.add_argument("--write", action="store_true", help="rewrite the tables and figures from fresh runs")
    ap.add_argument("--quick", action="store_true", help="only the tables the test suite checks")
    ap.add_argument("--times", action="store_true", help="with --write: also the wall-clock columns (kept as "
                    "committed otherwise: they measure the machine's load as much as the code)")
    ap.add_argument("--out", help="folder for the experiments' output (default: a temporary one)")
    ap.add_argument("--from", dest="source", help="use the finished runs in FROM/<experiment>/ (redlink experiment "
                    "NAME --no-ros --out FROM/NAME) instead of running them")
    ap.add_argument("ids", nargs="*", help=f"tables (default all): {', '.join(DOC_TABLES)}")
    args = ap.parse_args(argv)
    unknown = [i for i in args.ids if i not in DOC_TABLES]
    if unknown:
        print(f"doc_tables: unknown table {unknown[0]!r}; one of {', '.join(DOC_TABLES)}", file=sys.stderr)
        return 2
    ids = [i for i in (args.ids or DOC_TABLES) if not args.quick or DOC_TABLES[i].quick]
    doc = DOC.read_text()
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="doc_tables_"))
    results, failed = {}, False
    for exp in dict.fromkeys(DOC_TABLES[i].experiment for i in ids):
        if args.source:
            results[exp] = result_from_files(exp, Path(args.source) / exp)
            continue
        print(f"running redlink experiment {exp} --no-ros ...", flush=True)
        results[exp] = run_experiment(exp, out / exp, progress=False)
        print(f"  {results[exp].elapsed_s:.1f} s", flush=True)
    for i in ids:
        spec = DOC_TABLES[i]
        result = results[spec.experiment]
        if args.write:
            doc = replace_doc_table(doc, i, doc_table_markdown(result, spec), () if args.times else spec.volatile)
            continue
        problems = compare_doc_table(doc_table_in(doc, i), result, spec)
        print(f"{i}: {'as committed' if not problems else f'{len(problems)} difference(s)'}")
        for p in problems:
            print(f"  {p}")
        failed |= bool(problems)
    if args.write:
        DOC.write_text(doc)
        for result in results.values():
            for fig in result.figures:
                if (FIGURES / Path(fig).name).exists():
                    reduce_figure(Path(fig), FIGURES / Path(fig).name)
                    print(f"wrote docs/figures/{Path(fig).name}")
        print(f"wrote {DOC.relative_to(ROOT)} ({len(ids)} table(s))")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
