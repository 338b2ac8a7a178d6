"""Hundreds of links through the stack (issue 16): a uniform 200-link arm on trajectory B
over 1 s, lockstep, five processes, recorded, finishes and equals redlink.runner; and the
1000-link arm, with the rotor inertia a real joint has (``mechanism.armature`` 1e-7
kg·m²: without it its 1 g links' tension waves pass the 1 kHz loop's Nyquist limit,
tests/unit/test_armature.py) and gain 2.5 (at 5 the resolver's own null-space step is
unstable at this size, k·dt·μ > 2: redundancy/gradient_projection.py), the same way.

Before issue 16 the same run diverged at t = 0.504 s (the controller's model evaluated at
the sample: tests/unit/test_held_torque.py). One run of 10.6 s wall time here (the
launcher's start configuration ~2 s, five node start-ups, 1000 periods at a real-time
factor of 0.89); 96 s once with a 1000-link simulation and another engineer's ROS tests
on the same two cores (printed, not asserted: a test never bounds a wall-clock time).
The runner here and the nodes must do their linear algebra alike (OPENBLAS_NUM_THREADS=1,
as scripts/test.sh sets): with OpenBLAS's threads in this process the 200-joint sums
round differently, 6.7e-12 rad apart after 120 periods.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from redlink.analysis.run_summary import bag_run_summary
from redlink.config import load_scenario
from redlink.runner import run

from stack_runs import run_cli

SCENARIO = "lecture_4r_B"
UNIFORM200_B_1S = {"mechanism.preset": "uniform", "mechanism.n": 200, "mechanism.reach": 0.5,
                   "trajectory.kind": "lecture", "trajectory.name": "B", "trajectory.duration": 1.0,
                   "trajectory.hold": 0.0, "resolver.method": "gradient_projection",
                   "resolver.objective": "manipulability", "resolver.gain": 5.0, "controller.omega_n": 30.0,
                   "scenario.name": "uniform200_B_1s"}
# The 1000-link arm with the simulator and the controller in one process (sim.lockstep_loop),
# as bench/bench_hyper.py runs it: its 24 KB states and 8 KB torques stay inside that process.
UNIFORM1000_B_1S = dict(UNIFORM200_B_1S, **{"mechanism.n": 1000, "mechanism.armature": [1e-7], "resolver.gain": 2.5,
                                            "sim.lockstep_loop": "composed", "scenario.name": "uniform1000_B_1s"})


@pytest.mark.parametrize("over", [UNIFORM200_B_1S, UNIFORM1000_B_1S], ids=["n200", "n1000_armature"])
def test_uniform_arm_lockstep_finishes_and_equals_the_runner(tmp_path, over):
    t0 = time.monotonic()
    r = run_cli(tmp_path / over["scenario.name"], SCENARIO, over)
    wall = time.monotonic() - t0
    assert r.returncode == 0, r.explain()
    assert r.steps == 1000
    d = r.data
    assert len(d["/joint_states"]) == 1000 and len(d["/effort_command"]) == 1000, r.counts()
    summary = bag_run_summary(r.bag)
    # Measured 0.14 mm (n = 200) and 0.54 mm (n = 1000, the lower gain).
    assert summary["tracking_error_max_m"] < (5e-4 if over["mechanism.n"] == 200 else 1e-3), summary
    ref = run(load_scenario(SCENARIO, over))
    assert ref.ok and ref.steps == 1000
    q = np.array([m.position for _, m in d["/joint_states"]])
    tau = np.array([m.data for _, m in d["/effort_command"]])
    np.testing.assert_allclose(q, ref.q, rtol=1e-12, atol=1e-12, err_msg="/joint_states position vs runner q")
    np.testing.assert_allclose(tau, ref.tau, rtol=1e-12, atol=1e-12, err_msg="/effort_command vs runner tau")
    print(next((line for line in r.stdout.splitlines() if "finished;" in line), r.stdout[-300:]))
    print(f"{over['scenario.name']} lockstep: {wall:.1f} s wall time, tracking error max "
          f"{summary['tracking_error_max_m']:.3g} m")
