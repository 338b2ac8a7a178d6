"""Benchmark (not a test): hyper-redundant arms through the ROS 2 stack.

``uniform`` arms of n = 5, 10, 20, 50, 100 equal links (reach 0.5 m) on the lecture's
trajectory B (4 s, quintic), gradient projection maximizing the manipulability w (gain 5),
computed torque ω_n = 30 rad/s, dt = 1 ms. For each n:

* in process, the core objects the nodes build (``redlink.scenario``): the resolver's
  ``step`` and the controller's ``compute`` per control period (median over the first
  ``--steps`` targets of the path, fed through the same loop as the runner: resolver →
  controller → plant), and the plant step for reference;
* through the stack, a short real multi-process lockstep run (``redlink.launcher.launch``,
  recorded like any ``redlink run``): the median of ``/resolver_state`` ``solve_time`` (the
  resolver's own measurement inside its process) and the simulator's final
  ``real_time_factor`` (simulated time over the wall time of its control loop).

Every node would otherwise search the start configuration itself (``initial_state``: the
optimum resolver's global search refined by SLSQP, or for n = 100, where the global search
finds no feasible start, damped least squares and SLSQP; up to ~1 s), so the start is
computed once here and passed as ``sim.q0``.

The growth with n is the slope p of a least-squares fit t ∝ n^p over the five sizes.

Run::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_hyper.py [--duration 1.0] [--steps 500]
"""

from __future__ import annotations

import argparse
import math
import pathlib
import platform
import time

import numpy as np

from redlink import scenario as sc
from redlink.analysis.bag import read_bag
from redlink.analysis.run_summary import bag_run_summary
from redlink.config import load_scenario
from redlink_nodes.launcher import launch

SIZES = (5, 10, 20, 50, 100)


def scenario(n: int, duration: float, q0=None) -> dict:
    over = {"mechanism.preset": "uniform", "mechanism.n": n, "mechanism.reach": 0.5,
            "trajectory.kind": "lecture", "trajectory.name": "B", "trajectory.duration": 4.0,
            "trajectory.hold": 0.0, "resolver.method": "gradient_projection", "resolver.objective": "manipulability",
            "resolver.gain": 5.0, "controller.omega_n": 30.0, "sim.duration": duration,
            "scenario.name": f"hyper_uniform{n}"}
    if q0 is not None:
        over["sim.q0"] = [float(v) for v in q0]
    return load_scenario("lecture_4r_B", over)


def start_configurations(sizes, duration) -> dict:
    out = {}
    for n in sorted(sizes):
        cfg = scenario(n, duration)
        out[n] = sc.initial_state(cfg, sc.build_mechanism(cfg), sc.build_trajectory(cfg))[0]
    return out


def in_process(cfg: dict, steps: int) -> dict:
    """Median µs per call of resolver.step, controller.compute and plant.step over the path."""
    mech = sc.build_mechanism(cfg)
    traj = sc.build_trajectory(cfg)
    resolver = sc.build_resolver(cfg, mech)
    controller = sc.build_controller(cfg, mech)
    plant = sc.build_plant(cfg, mech)
    q0, qd0 = sc.initial_state(cfg, mech, traj)
    plant.reset(q0, qd0)
    resolver.reset(q0)
    dt = cfg["sim.dt"]
    times = {"resolver": [], "controller": [], "plant": []}
    clock = time.perf_counter
    for k in range(steps):
        target = traj.sample(k * dt, index=k)
        t0 = clock()
        rs = resolver.step(target, dt)
        t1 = clock()
        s = plant.state
        out = controller.compute(s.q, s.qd, rs.q, rs.qd, rs.qdd)
        t2 = clock()
        plant.step(out.tau)
        t3 = clock()
        times["resolver"].append(t1 - t0)
        times["controller"].append(t2 - t1)
        times["plant"].append(t3 - t2)
    return {k: 1e6 * float(np.median(v)) for k, v in times.items()}


def through_stack(cfg: dict, bags: pathlib.Path) -> dict:
    result = launch(cfg, bags_dir=bags, log=lambda s: None)
    if not result.ok:
        raise SystemExit(f"bench_hyper: stack run of {cfg['scenario.name']} failed: {result.message}")
    summary = bag_run_summary(result.bag)
    values = summary.get("sim_values", {})
    solve = [m.solve_time for _, m in read_bag(result.bag, ["/resolver_state"])["/resolver_state"]]
    return {"rtf": float(values.get("real_time_factor", "nan")), "solve_us": 1e6 * float(np.median(solve)),
            "rtf_total": result.real_time_factor, "bag": result.bag, "steps": len(solve),
            "tracking_error_max_m": summary.get("tracking_error_max_m", math.nan),
            "latency_median_ms": values.get("latency_median_ms", "–")}


def slope(ns, ts) -> float:
    ok = [(n, t) for n, t in zip(ns, ts) if t > 0 and math.isfinite(t)]
    if len(ok) < 2:
        return math.nan
    x, y = np.log([n for n, _ in ok]), np.log([t for _, t in ok])
    return float(np.polyfit(x, y, 1)[0])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration", type=float, default=1.0, help="simulated seconds per stack run")
    parser.add_argument("--steps", type=int, default=500, help="control periods timed in process")
    parser.add_argument("--sizes", type=int, nargs="*", default=list(SIZES))
    parser.add_argument("--bags", default="bags/bench_hyper", help="where the stack runs are recorded")
    args = parser.parse_args(argv)
    bags = pathlib.Path(args.bags).resolve()
    starts = start_configurations(args.sizes, args.duration)
    rows = []
    for n in args.sizes:
        cfg = scenario(n, args.duration, starts[n])
        core = in_process(cfg, args.steps)
        stack = through_stack(cfg, bags)
        rows.append((n, core, stack))
        print(f"n = {n}: done ({stack['bag']})", flush=True)
    import numpy, pinocchio  # noqa: E401  (versions for the record)
    print()
    print(f"python {platform.python_version()}, numpy {numpy.__version__}, pinocchio {pinocchio.__version__}, "
          f"{platform.machine()}; in process: median of {args.steps} control periods; stack: "
          f"{args.duration:g} s simulated ({int(round(args.duration / 1e-3))} periods), lockstep, 5 processes")
    print()
    print("| n | resolver step, in process (µs) | resolver solve_time in the stack, median (µs) | "
          "controller compute, in process (µs) | plant step, in process (µs) | real-time factor, lockstep "
          "multi-process | latency /joint_states → /effort_command, median (ms) |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for n, core, stack in rows:
        print(f"| {n} | {core['resolver']:.0f} | {stack['solve_us']:.0f} | {core['controller']:.0f} | "
              f"{core['plant']:.0f} | {stack['rtf']:.3f} | {stack['latency_median_ms']} |")
    ns = [n for n, _, _ in rows]
    print(f"| growth: t ∝ n^p, p = | {slope(ns, [c['resolver'] for _, c, _ in rows]):.2f} | "
          f"{slope(ns, [s['solve_us'] for _, _, s in rows]):.2f} | "
          f"{slope(ns, [c['controller'] for _, c, _ in rows]):.2f} | "
          f"{slope(ns, [c['plant'] for _, c, _ in rows]):.2f} | "
          f"{slope(ns, [1.0 / s['rtf'] for _, _, s in rows]):.2f} (of 1/RTF) | |")
    print()
    for n, _, stack in rows:
        print(f"n = {n}: bag {stack['bag']} ({stack['steps']} /resolver_state messages, tracking error max "
              f"{stack['tracking_error_max_m']:.3g} m, RTF with start-up {stack['rtf_total']:.3f})")


if __name__ == "__main__":
    main()
