"""Segment nodes against the segments inside the resolver, through the lockstep stack.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_segment_nodes.py            # --arms 20:3 100:5 --duration 2

For each arm (uniform n links, K segments, one period per hop, trajectory B) three runs of
``redlink run`` in one go: central gradient projection, the segmented method with its K
segments inside the resolver node (``resolver.segment_nodes: false``), and with one process
per segment (``true``). Printed: the control loop's real-time factor of each (the
simulator's figure: simulated time over the wall time of its periods), the segment nodes'
as a fraction of the in-process segments', and whether the two segmented runs' final
configurations are identical (they must be: the same generator runs either way). Not a
test: the machine is shared and two cores carry 6 + K processes.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
LINE = re.compile(r"finished; ([\d.]+) s simulated in ([\d.]+) s \(real-time factor ([\d.]+) with start-up, "
                  r"([\d.]+) for the control loop\)")
FINAL_Q = re.compile(r"'final_q': '(\[[^']*\])'")


def run(n: int, segments: int, duration: float, method: str, nodes: bool, bags: Path) -> dict:
    sets = {"mechanism.preset": "uniform", "mechanism.n": n, "mechanism.reach": 0.5, "trajectory.kind": "lecture",
            "trajectory.name": "B", "trajectory.duration": duration, "trajectory.hold": 0.0,
            "resolver.method": method, "resolver.objective": "manipulability", "resolver.gain": 5.0,
            "controller.omega_n": 30.0, "scenario.name": f"bench_n{n}_{method}_{'nodes' if nodes else 'inproc'}"}
    if method == "segmented":
        sets.update({"resolver.segments": segments, "resolver.segment_delay": 1, "resolver.segment_nodes": nodes})
    args = [sys.executable, "-m", "redlink_nodes.cli", "run", "lecture_4r_B", "--bags", str(bags)]
    for key, value in sets.items():
        args += ["--set", f"{key}={str(value).lower() if isinstance(value, bool) else value}"]
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    out = subprocess.run(args, capture_output=True, text=True, env=env, cwd=REPO, timeout=1800).stdout
    m = LINE.search(out)
    if m is None:
        raise RuntimeError(f"no 'finished' line:\n{out[-2000:]}")
    q = FINAL_Q.search(out)
    return {"wall": float(m.group(2)), "rtf_startup": float(m.group(3)), "rtf_loop": float(m.group(4)),
            "final_q": q.group(1) if q else None}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arms", nargs="+", default=["20:3", "100:5"], help="n:K pairs")
    ap.add_argument("--duration", type=float, default=2.0, help="trajectory B's duration (s, simulated)")
    args = ap.parse_args(argv)
    print("| n | K | central RTF | segments in the resolver RTF | segment nodes RTF | nodes / in-process | "
          "same final q |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    with tempfile.TemporaryDirectory(prefix="bench_segment_nodes_") as tmp:
        for arm in args.arms:
            n, k = (int(v) for v in arm.split(":"))
            central = run(n, k, args.duration, "gradient_projection", False, Path(tmp))
            inproc = run(n, k, args.duration, "segmented", False, Path(tmp))
            nodes = run(n, k, args.duration, "segmented", True, Path(tmp))
            print(f"| {n} | {k} | {central['rtf_loop']:.3f} | {inproc['rtf_loop']:.3f} | {nodes['rtf_loop']:.3f} | "
                  f"{nodes['rtf_loop'] / inproc['rtf_loop']:.2f} | "
                  f"{'yes' if inproc['final_q'] == nodes['final_q'] else 'NO'} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
