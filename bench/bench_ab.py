"""Benchmark (not a test): lockstep throughput of two source trees, in one run.

``redlink run SCENARIO`` (lockstep, multi-process, recorded, like the README's main job)
from tree A and from tree B in turn, ABBA... (a trend in the machine's load cancels),
``--pairs`` times; each run's real-time factor of the control loop, as the simulator
measured it (its last status in the bag: simulated time over the loop's wall time), and
the launcher's wall time. Printed per tree: every run, the median, and B's median over
A's. Each tree runs with its own ``.venv`` (``bash scripts/setup.sh`` in it first), so a
checkout of an older commit (``git worktree add DIR REV``) is the "before".

Run::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_ab.py /work/wt/before . [--scenario lecture_4r_B_posture]
        [--pairs 3] [--set trajectory.duration=5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def one_run(tree: Path, scenario: str, sets: list[str], bags: Path) -> tuple[float, float]:
    """(loop real-time factor, launcher wall time s) of one `redlink run` from ``tree``."""
    from redlink.analysis.run_summary import bag_run_summary
    before = set(bags.iterdir()) if bags.exists() else set()
    started = time.monotonic()
    p = subprocess.run([str(tree / ".venv" / "bin" / "redlink"), "run", scenario, "--bags", str(bags),
                        *[a for kv in sets for a in ("--set", kv)]], capture_output=True, text=True,
                       env=dict(os.environ, OPENBLAS_NUM_THREADS="1"), cwd=str(tree))
    wall = time.monotonic() - started
    if p.returncode != 0:
        raise SystemExit(f"{tree}: redlink run exited {p.returncode}\n{p.stderr[-2000:]}")
    (bag,) = [b for b in bags.iterdir() if b not in before and not b.name.startswith(".")]
    values = bag_run_summary(bag).get("sim_values", {})
    return float(values["real_time_factor"]), wall


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path, help="tree A (the reference, e.g. a worktree of the commit before)")
    ap.add_argument("b", type=Path, help="tree B")
    ap.add_argument("--scenario", default="lecture_4r_B_posture")
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    trees = {"A": args.a.resolve(), "B": args.b.resolve()}
    for name, tree in trees.items():
        rev = subprocess.run(["git", "-C", str(tree), "log", "--oneline", "-1"], capture_output=True,
                             text=True).stdout.strip()
        print(f"{name}: {tree} ({rev})")
    work = Path(tempfile.mkdtemp(prefix="bench_ab_"))
    results: dict[str, list[tuple[float, float]]] = {"A": [], "B": []}
    for i in range(args.pairs):
        for name in ("AB" if i % 2 == 0 else "BA"):
            rtf, wall = one_run(trees[name], args.scenario, args.set, work / name)
            results[name].append((rtf, wall))
            print(f"  run {len(results['A']) + len(results['B'])}: {name} loop RTF {rtf:.3f}, wall {wall:.1f} s "
                  f"(load {os.getloadavg()[0]:.1f})", flush=True)
    med = {n: statistics.median(r for r, _ in v) for n, v in results.items()}
    for n, v in results.items():
        print(f"{n}: loop RTF " + ", ".join(f"{r:.3f}" for r, _ in v) + f"; median {med[n]:.3f}; wall median "
              f"{statistics.median(w for _, w in v):.1f} s")
    print(f"B / A (median loop RTF): {med['B'] / med['A']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
