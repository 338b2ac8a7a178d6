"""Study (not a test): segmented resolution against the central gradient projection
(issue 16, part 2).

For uniform arms of n = 20, 100, 1000 equal links (reach 0.5 m) on the lecture's
trajectory B, configured as ``bench/bench_hyper.py`` configures its arms (4 s quintic,
gradient projection maximising w with gain 5, 2.5 at n = 1000; computed torque
ω_n = 30 rad/s; dt = 1 ms), the same closed loop (``redlink.runner.run``: resolver →
controller → plant) runs once with the central gradient projection and once per
K = 2, 5, 10 (K <= n) and ``resolver.segment_delay`` d = 0, 1 with the segmented method,
all from the same start configuration (searched once per n and passed as ``sim.q0``).

Per run it prints: the largest end-effector tracking error of the simulated arm (m), the
largest distance of the resolver's setpoint from the path (m), the mean and the smallest
w = sqrt(det J Jᵀ) (m²) of the setpoint (computed here from q_des, the same way for every
run), the ratio of the segmented run's mean and smallest w to the central run's, and the
median resolver time per step (µs; ``ResolverStep.solve_time``: the K segments run in
this one process, one after another, so this is the sum of their work, not a node's).

n = 1000 runs only the first ``--duration-1000`` s (default 1.0) of the 4 s path: the
segments are plain numpy (~8 ms per step at K = 10 here) and the machine is shared.

Run::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/segmented_study.py [--sizes 20 100 1000] [--segments 2 5 10] [--delays 0 1]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from redlink import scenario as sc
from redlink.config import load_scenario
from redlink.runner import run

#: Parameters a size needs (bench/bench_hyper.py's SIZE_OVERRIDES: at n = 1000 gain 5 makes
#: the central resolver's own null-space step unstable).
SIZE_OVERRIDES = {1000: {"resolver.gain": 2.5}}


def scenario(n: int, duration: float, q0=None, **overrides) -> dict:
    over = {"mechanism.preset": "uniform", "mechanism.n": n, "mechanism.reach": 0.5,
            "trajectory.kind": "lecture", "trajectory.name": "B", "trajectory.duration": 4.0,
            "trajectory.hold": 0.0, "resolver.method": "gradient_projection", "resolver.objective": "manipulability",
            "resolver.gain": 5.0, "controller.omega_n": 30.0, "sim.duration": duration,
            "scenario.name": f"segmented_study_uniform{n}", **SIZE_OVERRIDES.get(n, {}), **overrides}
    if q0 is not None:
        over["sim.q0"] = [float(v) for v in q0]
    return load_scenario("lecture_4r_B", over)


def measure(cfg: dict) -> dict:
    """One run through the core runner and its numbers (module docstring)."""
    result = run(cfg)
    mech = result.mechanism
    w = np.empty(result.steps)
    path_error = np.empty(result.steps)
    for i, q in enumerate(result.q_des):
        J = mech.jacobian(q)
        G = J @ J.T
        w[i] = np.sqrt(max(np.linalg.det(G), 0.0))
        path_error[i] = np.hypot(*(mech.forward_kinematics(q)[:2] - result.x_des[i]))
    return {"ok": result.ok, "tracking": float(result.tracking_error().max()), "path": float(path_error.max()),
            "w_mean": float(w.mean()), "w_min": float(w.min()),
            "step_us": 1e6 * float(np.median(result.solve_time)), "steps": result.steps}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[20, 100, 1000])
    ap.add_argument("--segments", type=int, nargs="+", default=[2, 5, 10])
    ap.add_argument("--delays", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--duration", type=float, default=4.0, help="simulated time (s) for n < 1000")
    ap.add_argument("--duration-1000", type=float, default=1.0, help="simulated time (s) for n >= 1000")
    args = ap.parse_args(argv)
    header = (f"{'n':>5} {'method':>14} {'K':>3} {'d':>2} {'steps':>5} {'track max m':>11} {'path max m':>10} "
              f"{'w mean':>8} {'w min':>8} {'mean ratio':>10} {'min ratio':>9} {'µs/step':>8}")
    print(header)
    for n in args.sizes:
        duration = args.duration_1000 if n >= 1000 else args.duration
        cfg = scenario(n, duration)
        t0 = time.perf_counter()
        q0, _ = sc.initial_state(cfg, sc.build_mechanism(cfg), sc.build_trajectory(cfg))
        print(f"# n = {n}: start configuration in {time.perf_counter() - t0:.1f} s; {duration:g} s simulated",
              flush=True)
        central = measure(scenario(n, duration, q0))
        rows = [("central GP", "-", "-", central)]
        print(_row(n, *rows[0], central), flush=True)
        for K in args.segments:
            if K > n:
                continue
            for d in args.delays:
                out = measure(scenario(n, duration, q0, **{"resolver.method": "segmented", "resolver.segments": K,
                                                          "resolver.segment_delay": d}))
                print(_row(n, "segmented", K, d, out, central), flush=True)


def _row(n, method, K, d, out, central) -> str:
    ok = "" if out["ok"] else "  (run not ok)"
    return (f"{n:>5} {method:>14} {K!s:>3} {d!s:>2} {out['steps']:>5} {out['tracking']:>11.3g} {out['path']:>10.3g} "
            f"{out['w_mean']:>8.5f} {out['w_min']:>8.5f} {out['w_mean'] / central['w_mean']:>10.6f} "
            f"{out['w_min'] / central['w_min']:>9.6f} {out['step_us']:>8.0f}{ok}")


if __name__ == "__main__":
    main()
