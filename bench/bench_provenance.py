"""Benchmark (not a test): what authenticating the control path costs (issue 12).

* per message: encoding a per-period message with and without its MAC
  (:func:`redlink_nodes.provenance.seal`), and verifying one; and the sum on the 1 kHz
  simulator <-> controller round trip (the state and the command are each sealed once and
  verified once; the setpoint and the target are off that path, the generator and the
  resolver run ahead);
* the lockstep real-time factor of the 4R stack (multi-process, gradient projection) with
  the run key and without (``REDLINK_RUN_KEY=none``), alternating runs (ABBA...) in one
  bench run so that both see the same machine.

Run::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_provenance.py [--duration 3] [--pairs 2]
"""

from __future__ import annotations

import argparse
import os
import pathlib
import statistics
import tempfile
import time

import numpy as np

from redlink.analysis.run_summary import bag_run_summary
from redlink.config import load_scenario
from redlink.trajectory import CartesianSample
from redlink_nodes import provenance as pv
from redlink_nodes import wire
from redlink_nodes.launcher import launch


def per_call(f, n: int = 20000) -> float:
    """Median over 5 batches of the time per call (µs)."""
    out = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n):
            f()
        out.append((time.perf_counter() - t0) / n * 1e6)
    return statistics.median(out)


def message_costs() -> list[tuple[str, float, float, float]]:
    key = bytes.fromhex(pv.new_key())
    names = [f"joint_{i}" for i in range(4)]
    q = np.array([0.1, 0.2, 0.3, 0.4])
    target = CartesianSample(t=1.0, x=np.array([0.1, 0.2]), xd=np.zeros(2), xdd=np.zeros(2), index=1000)
    cases = {
        "/joint_states": (lambda tag: wire.encode_joint_state(10**9, tag, names, q, q, q), ""),
        "/effort_command": (lambda tag: wire.encode_effort(q, dim_label=tag), "step:1000"),
        "/joint_setpoint": (lambda tag: wire.encode_setpoint(q, q, q, 10**9, names, 1000, frame_id=tag), "step:1000"),
        "/cp_target": (lambda tag: wire.encode_target(target, 10**9, tag), "base"),
    }
    rows = []
    for topic, (encode, prefix) in cases.items():
        plain = per_call(lambda: encode(prefix))
        tagged = pv.tag_text(prefix, True)
        sealed = per_call(lambda: pv.seal(encode(tagged), key, topic))
        buf = pv.seal(encode(tagged), key, topic)
        assert pv.verify(buf, key, topic) is None
        verify = per_call(lambda: pv.verify(buf, key, topic))
        rows.append((topic, plain, sealed, verify))
    return rows


def stack_rtf(cfg, bags, keyed: bool) -> float:
    old = os.environ.get(pv.KEY_ENV)
    os.environ[pv.KEY_ENV] = pv.new_key() if keyed else pv.NO_KEY
    try:
        result = launch(cfg, bags_dir=bags, log=lambda s: None)
    finally:
        if old is None:
            os.environ.pop(pv.KEY_ENV, None)
        else:
            os.environ[pv.KEY_ENV] = old
    values = bag_run_summary(result.bag).get("sim_values", {})
    auth = values.get("authentication", "")
    assert ("HMAC" in auth) == keyed, auth
    return float(values.get("real_time_factor", "nan"))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration", type=float, default=3.0, help="simulated seconds per run")
    parser.add_argument("--pairs", type=int, default=2, help="(with key, without) pairs of lockstep runs")
    args = parser.parse_args(argv)
    rows = message_costs()
    print("| topic | encode (µs) | encode + seal (µs) | verify (µs) |")
    print("| --- | --- | --- | --- |")
    for topic, plain, sealed, verify in rows:
        print(f"| {topic} | {plain:.2f} | {sealed:.2f} | {verify:.2f} |")
    by = {t: (p, s, v) for t, p, s, v in rows}
    loop = sum(by[t][1] - by[t][0] + by[t][2] for t in ("/joint_states", "/effort_command"))
    print(f"\nadded per 1 ms period on the simulator <-> controller path: {loop:.1f} µs "
          f"(state and command each sealed and verified once)\n")
    cfg = load_scenario("lecture_4r_B", {"trajectory.duration": args.duration, "trajectory.hold": 0.0,
                                         "resolver.method": "gradient_projection"})
    bags = pathlib.Path(tempfile.mkdtemp(prefix="redlink-bench-provenance-"))
    keyed, plain = [], []
    for i in range(args.pairs):          # the order alternates: a trend in the machine's load cancels
        for with_key in ((True, False) if i % 2 == 0 else (False, True)):
            (keyed if with_key else plain).append(stack_rtf(cfg, bags, with_key))
    print("| 4R lockstep, gradient projection, multi-process | real-time factor of the loop (each run) | median |")
    print("| --- | --- | --- |")
    print(f"| with the run key (MACs) | {', '.join(f'{v:.2f}' for v in keyed)} | {statistics.median(keyed):.2f} |")
    print(f"| REDLINK_RUN_KEY=none | {', '.join(f'{v:.2f}' for v in plain)} | {statistics.median(plain):.2f} |")


if __name__ == "__main__":
    main()
