"""How long the analysis takes (prints figures; asserts nothing).

1. ``redlink analyze`` on a one-minute 1 kHz run of the lecture's 5R arm (trajectory C,
   gradient projection, 60 000 control steps). The bag is made from the runner's data
   written with rosbags (:func:`redlink.analysis.loaders.write_run_bag`: the topics and
   message types of a real run, 9 topics, ~480 000 messages) and kept in
   ``bags/bench/`` (git-ignored) for the next time.

   ``load_bag`` decodes the topics column-wise (:mod:`redlink.analysis.fastcdr`);
   ``--compare`` also times the message-by-message path (``load_bag(..., fast=False)``,
   what ``redlink analyze`` did before) and checks that both give the same data.
2. ``redlink experiment cp-control --no-ros`` (the whole table: 4 arms × 5 trajectories ×
   3 methods).
3. ``--hyper N``: instead of 1., a 10 s run of the ``uniform`` N-link arm of
   bench/bench_hyper.py (issue 16: "analysis of its 10 s bag in < 10 s"), on trajectory B
   stretched to 400 s (its first 10 s: the 1000-link arm diverges on B over 4 s, see
   docs/performance.md), made by the runner and written with rosbags into
   ``bags/bench/hyper<N>_10s``, then the same timings.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_analysis.py [--skip-cp] [--rebuild] [--compare] [--hyper 1000]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BAG = ROOT / "bags" / "bench" / "bench_5r_C_60s"


def make_bag(path: Path, hyper: int | None = None) -> dict:
    from redlink.analysis.loaders import from_run_result, write_run_bag
    from redlink.config import load_scenario
    from redlink.runner import run

    if hyper:
        sys.path.insert(0, str(ROOT / "bench"))
        from bench_hyper import scenario
        cfg = dict(scenario(hyper, 10.0), **{"trajectory.duration": 400.0, "scenario.name": path.name})
    else:
        cfg = load_scenario("lecture_5r_C_gradient", {"trajectory.duration": 59.5, "trajectory.hold": 0.5,
                                                      "scenario.name": "bench_5r_C_60s"})
    t0 = time.perf_counter()
    result = run(cfg)
    t_run = time.perf_counter() - t0
    data = from_run_result(result)
    if path.exists():
        shutil.rmtree(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    write_run_bag(data, path, sim_values={"commands": result.steps})
    t_write = time.perf_counter() - t0
    return {"steps": result.steps, "runner_s": t_run, "write_s": t_write}


def timed(argv: list[str]) -> tuple[float, subprocess.CompletedProcess]:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "redlink_nodes.cli", *argv], capture_output=True, text=True, env=env)
    return time.perf_counter() - t0, out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip-cp", action="store_true", help="do not time cp-control")
    parser.add_argument("--rebuild", action="store_true", help="make the bench bag again")
    parser.add_argument("--hyper", type=int, default=None, metavar="N",
                        help="a 10 s bag of the uniform N-link arm instead of the 5R minute")
    parser.add_argument("--compare", action="store_true",
                        help="also time load_bag(fast=False) (message by message) and compare")
    args = parser.parse_args()
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    bag = BAG if not args.hyper else BAG.parent / f"hyper{args.hyper}_10s"
    if args.rebuild or not (bag / "metadata.yaml").exists():
        info = make_bag(bag, args.hyper)
        print(f"bag: {info['steps']} steps; runner {info['runner_s']:.1f} s, bag written in {info['write_s']:.1f} s")
    size = sum(f.stat().st_size for f in bag.glob("*.mcap")) / 1e6
    print(f"bag: {bag} ({size:.0f} MB)")

    from redlink.analysis.loaders import load_bag
    from redlink.analysis.metrics import compute_metrics
    t0 = time.perf_counter()
    data = load_bag(bag)
    t_load = time.perf_counter() - t0
    t0 = time.perf_counter()
    m = compute_metrics(data)
    t_metrics = time.perf_counter() - t0
    print(f"in process: load_bag {t_load:.2f} s, compute_metrics {t_metrics:.3f} s "
          f"({m.values['control_steps']} control steps)")
    if args.compare:
        import dataclasses

        import numpy as np

        t0 = time.perf_counter()
        slow = load_bag(bag, fast=False)
        t_slow = time.perf_counter() - t0

        def same(name, a, b):
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                return (isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.dtype == b.dtype
                        and a.shape == b.shape and a.tobytes() == b.tobytes())
            if isinstance(a, dict):          # RunData.resolver: one array per ResolverState field
                return a.keys() == b.keys() and all(same(k, a[k], b[k]) for k in a)
            return type(a) is type(b) if name == "mechanism" else a == b

        diff = [f.name for f in dataclasses.fields(data)
                if not same(f.name, getattr(data, f.name), getattr(slow, f.name))]
        print(f"in process: load_bag(fast=False) (message by message) {t_slow:.2f} s; "
              + (f"DIFFERENT: {', '.join(diff)}" if diff else "same RunData, bit for bit"))
    wall, out = timed(["analyze", str(bag), "--json"])
    print(f"redlink analyze (whole command, new process): {wall:.2f} s, exit {out.returncode}")
    with tempfile.TemporaryDirectory() as tmp:
        wall, out = timed(["analyze", str(bag), "--plots", tmp, "--report", str(Path(tmp) / "r.html")])
        print(f"redlink analyze --plots --report: {wall:.2f} s, exit {out.returncode}")
    if not args.skip_cp:
        with tempfile.TemporaryDirectory() as tmp:
            wall, out = timed(["experiment", "cp-control", "--no-ros", "--quiet", "--out", tmp])
            print(f"redlink experiment cp-control --no-ros: {wall:.1f} s, exit {out.returncode}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
