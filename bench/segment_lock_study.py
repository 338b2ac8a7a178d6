"""Study (not a test): where along the path a segment's joints may lock and the rest of the
arm still tracks (issue 16, part 2; the setting of tests/ros/test_segment_nodes.py's kill).

A uniform 20-link arm (reach 0.5 m) on the lecture's trajectory B over 2 s (quintic,
``trajectory.hold`` 0), gradient projection maximising w with gain 5, computed torque
ω_n = 30 rad/s, dt = 1 ms. Segment 1 of 3 (joints 7..13) is locked by the plant at step P
(``sim.failures``, as the simulator locks a dead segment node's joints), through the core
runner, once with the central gradient projection and once with the segmented method
(K = 3, ``resolver.segment_delay`` d = 1, the kill test's settings), all from the same start
configuration (searched once, passed as ``sim.q0``).

Per run it prints the largest end-effector tracking error of the simulated arm from
0.2 s after the lock to the end (m, the test's recovery window), the number of periods the
resolver reported a joint at its limit (status AT_LIMIT) and the range of joint 14 (the
first joint after the locked block; rad).

Run::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/segment_lock_study.py [--steps 300 500 ...] [--limit-margin-weight 5]
"""

from __future__ import annotations

import argparse

import numpy as np

from redlink import scenario as sc
from redlink.config import load_scenario
from redlink.redundancy.segmented import segment_blocks
from redlink.runner import run

ARM = {"mechanism.preset": "uniform", "mechanism.n": 20, "mechanism.reach": 0.5,
       "trajectory.kind": "lecture", "trajectory.name": "B", "trajectory.duration": 2.0, "trajectory.hold": 0.0,
       "resolver.objective": "manipulability", "resolver.gain": 5.0, "controller.omega_n": 30.0}
METHODS = {"central GP": {"resolver.method": "gradient_projection"},
           "segmented K=3 d=1": {"resolver.method": "segmented", "resolver.segments": 3, "resolver.segment_delay": 1}}
#: The recovery window of the kill test (s).
RECOVERY = 0.2
AT_LIMIT = 3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, nargs="+",
                        default=[300, 500, 600, 620, 650, 680, 700, 800, 900, 1000, 1200, 1400])
    parser.add_argument("--limit-margin-weight", type=float, default=None, metavar="B",
                        help="also run the central gradient projection on Φ = w + B·joint_limit_margin")
    args = parser.parse_args()
    methods = dict(METHODS)
    if args.limit_margin_weight is not None:
        methods[f"central w+{args.limit_margin_weight:g}·margin"] = {
            "resolver.method": "gradient_projection", "resolver.objective": "weighted_sum",
            "resolver.objective_terms": ["manipulability", "joint_limit_margin"],
            "resolver.objective_weights": [1.0, args.limit_margin_weight]}
    base = load_scenario("lecture_4r_B", {**ARM, **METHODS["central GP"]})
    mech, traj = sc.build_mechanism(base), sc.build_trajectory(base)
    q0, _ = sc.initial_state(base, mech, traj)
    block = segment_blocks(mech.n, 3)[1]
    print(f"{'lock step':>9} {'method':>24} {'track max after (m)':>20} {'AT_LIMIT periods':>17} {'joint 14 range (rad)':>22}")
    for step in args.steps:
        failures = [f"{j}:locked@{step * base['sim.dt']:.6f}" for j in block]
        for name, method in methods.items():
            cfg = load_scenario("lecture_4r_B", {**ARM, **method, "sim.q0": q0.tolist(), "sim.failures": failures})
            res = run(cfg)
            after = res.t >= step * cfg["sim.dt"] + RECOVERY
            error = res.tracking_error()[after].max()
            q14 = res.q_des[:, block.stop]
            print(f"{step:>9} {name:>24} {error:>20.3g} {int((res.status == AT_LIMIT).sum()):>17} "
                  f"{q14.min():>10.3f}..{q14.max():.3f}", flush=True)


if __name__ == "__main__":
    main()
