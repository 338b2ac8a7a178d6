"""Benchmark (not a test): hyper-redundant arms through the ROS 2 stack.

``uniform`` arms of n = 5, 10, 20, 50, 100 equal links (reach 0.5 m) on the lecture's
trajectory B (4 s, quintic), gradient projection maximizing the manipulability w (gain 5),
computed torque ω_n = 30 rad/s, dt = 1 ms. For each n:

* in process, the core objects the nodes build (``redlink.scenario``): the resolver's
  ``step`` and the controller's ``compute`` per control period (median over the first
  ``--steps`` targets of the path, fed through the same loop as the runner: resolver →
  controller → plant), and the plant step for reference;
* through the stack, a short real multi-process lockstep run (``redlink.launcher.launch``,
  recorded like any ``redlink run``), once per ``--lockstep-loop`` layout (default both:
  ``sim.lockstep_loop`` separate, five processes, and composed, the simulator and the
  controller in one of four): the median of ``/resolver_state`` ``solve_time`` (the
  resolver's own measurement inside its process) and the simulator's final
  ``real_time_factor`` (simulated time over the wall time of its control loop).

Every node would otherwise search the start configuration itself (``initial_state``: the
optimum resolver's global search refined by SLSQP, or for n = 100, where the global search
finds no feasible start, damped least squares and SLSQP; up to ~1 s), so the start is
computed once here and passed as ``sim.q0``.

The growth with n is the slope p of a least-squares fit t ∝ n^p over the five sizes.

Hundreds of links (issue 16), ``--sizes 200 500 1000``: the same columns, plus per n

* the dynamics against a reference measured in the same run: ``controller.compute`` and
  ``plant.step`` with ``sim.backend: pinocchio`` over the same states, and the ratios
  (ours / reference; below 1 is faster). Pinocchio's ``Data`` grows as n³ (0.1, 0.55,
  1.7 GB at n = 100, 200, 300 here; ~8 GB at 500), so from n = 1000 (~60 GB) the
  reference is the numpy backend (:data:`PINOCCHIO_MAX_N`);
* the bag's size on disk and the wall time of ``redlink analyze --json`` on it (a new
  process);
* the start-up: the start configuration (``initial_state``, in this process, as the
  launcher computes it), and the stack's wall time outside the control loop (process
  start-ups to the first period, and the shutdown: the launcher's wall time minus the
  simulated time over the loop's real-time factor).

Per-size parameters (:data:`SIZE_OVERRIDES`) where the defaults cannot work, each with its
reason: the 1000-link arm takes ``resolver.gain`` 2.5 (with 5 the resolver's own
null-space step is unstable: the period map of its setpoint has an eigenvalue −2.49 at the
path start, so the reference itself diverges in 15 periods; ``bench/hyper_stability.py``).

Run::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_hyper.py [--duration 1.0] [--steps 500]
    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_hyper.py --sizes 200 500 1000
    # the stack without recording its per-period topics (what the recorder costs):
    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_hyper.py --sizes 1000 --topics /diagnostics
"""

from __future__ import annotations

import argparse
import math
import pathlib
import platform
import subprocess
import sys
import time

import numpy as np

from redlink import scenario as sc
from redlink.analysis.bag import read_bag
from redlink.analysis.run_summary import bag_run_summary
from redlink.config import load_scenario
from redlink_nodes.launcher import launch

SIZES = (5, 10, 20, 50, 100)
#: Sizes from which the table gets the Pinocchio, bag, analysis and start-up columns.
HUNDREDS = 200
#: Largest n with Pinocchio as the dynamics reference (its Data needs ~8 GB at 500).
PINOCCHIO_MAX_N = 500
#: Parameters a size needs that the defaults do not give (module docstring).
SIZE_OVERRIDES = {1000: {"resolver.gain": 2.5}}


#: The path's duration (s) and the rotor inertia per joint (kg·m², none by default); set
#: from the command line (``--path-duration``, ``--armature``).
PATH = {"duration": 4.0, "armature": []}


def scenario(n: int, duration: float, q0=None) -> dict:
    over = {"mechanism.preset": "uniform", "mechanism.n": n, "mechanism.reach": 0.5,
            "mechanism.armature": PATH["armature"],
            "trajectory.kind": "lecture", "trajectory.name": "B", "trajectory.duration": PATH["duration"],
            "trajectory.hold": 0.0, "resolver.method": "gradient_projection", "resolver.objective": "manipulability",
            "resolver.gain": 5.0, "controller.omega_n": 30.0, "sim.duration": duration,
            "scenario.name": f"hyper_uniform{n}", **SIZE_OVERRIDES.get(n, {})}
    if q0 is not None:
        over["sim.q0"] = [float(v) for v in q0]
    return load_scenario("lecture_4r_B", over)


def start_configurations(sizes, duration) -> tuple[dict, dict]:
    """The start configuration per n and the seconds its search took."""
    out, seconds = {}, {}
    for n in sorted(sizes):
        cfg = scenario(n, duration)
        t0 = time.perf_counter()
        out[n] = sc.initial_state(cfg, sc.build_mechanism(cfg), sc.build_trajectory(cfg))[0]
        seconds[n] = time.perf_counter() - t0
    return out, seconds


def in_process(cfg: dict, steps: int, reference_backend: str | None = None) -> dict:
    """Median µs per call of resolver.step, controller.compute and plant.step over the path;
    with ``reference_backend``, also controller.compute and plant.step of a controller and a
    plant on that backend, on the same states and setpoints (keys ``controller_ref``,
    ``plant_ref``)."""
    mech = sc.build_mechanism(cfg)
    traj = sc.build_trajectory(cfg)
    resolver = sc.build_resolver(cfg, mech)
    controller = sc.build_controller(cfg, mech)
    plant = sc.build_plant(cfg, mech)
    ref_cfg = dict(cfg, **{"sim.backend": reference_backend}) if reference_backend else None
    ref_controller = sc.build_controller(ref_cfg, mech) if ref_cfg else None
    ref_plant = sc.build_plant(ref_cfg, mech) if ref_cfg else None
    q0, qd0 = sc.initial_state(cfg, mech, traj)
    plant.reset(q0, qd0)
    resolver.reset(q0)
    dt = cfg["sim.dt"]
    times = {"resolver": [], "controller": [], "plant": [], "controller_ref": [], "plant_ref": []}
    clock = time.perf_counter
    for k in range(steps):
        target = traj.sample(k * dt, index=k)
        t0 = clock()
        rs = resolver.step(target, dt)
        t1 = clock()
        s = plant.state
        out = controller.compute(s.q, s.qd, rs.q, rs.qd, rs.qdd)
        t2 = clock()
        if ref_plant is not None:    # the reference from the same state, before the step
            ref_plant.reset(s.q, s.qd)
            t4 = clock()
            ref_controller.compute(s.q, s.qd, rs.q, rs.qd, rs.qdd)
            t5 = clock()
            ref_plant.step(out.tau)
            t6 = clock()
            times["controller_ref"].append(t5 - t4)
            times["plant_ref"].append(t6 - t5)
        t2b = clock()
        plant.step(out.tau)
        t3 = clock()
        times["resolver"].append(t1 - t0)
        times["controller"].append(t2 - t1)
        times["plant"].append(t3 - t2b)
    return {k: 1e6 * float(np.median(v)) if v else math.nan for k, v in times.items()}


def through_stack(cfg: dict, bags: pathlib.Path, topics: list[str] | None = None) -> dict:
    """One recorded lockstep run through the stack; ``topics``: what the recorder records
    (default every topic of the run; without ``/resolver_state`` the solve time is nan)."""
    result = launch(cfg, bags_dir=bags, log=lambda s: None, **({"topics": topics} if topics else {}))
    if not result.ok:
        raise SystemExit(f"bench_hyper: stack run of {cfg['scenario.name']} failed: {result.message}")
    summary = bag_run_summary(result.bag)
    values = summary.get("sim_values", {})
    recorded = not topics or "/resolver_state" in topics
    solve = [m.solve_time for _, m in read_bag(result.bag, ["/resolver_state"])["/resolver_state"]] if recorded else []
    rtf = float(values.get("real_time_factor", "nan"))
    bag_bytes = sum(f.stat().st_size for f in pathlib.Path(result.bag).rglob("*") if f.is_file())
    analyze_s = math.nan        # redlink analyze needs the run's topics
    if not topics:
        t0 = time.perf_counter()
        analyze = subprocess.run([sys.executable, "-m", "redlink_nodes.cli", "analyze", str(result.bag), "--json"],
                                 capture_output=True, text=True)
        analyze_s = time.perf_counter() - t0
        if analyze.returncode != 0:
            raise SystemExit(f"bench_hyper: redlink analyze {result.bag} failed: {analyze.stderr[-500:]}")
    return {"rtf": rtf, "solve_us": 1e6 * float(np.median(solve)) if solve else math.nan,
            "rtf_total": result.real_time_factor, "bag": result.bag, "steps": len(solve),
            "tracking_error_max_m": summary.get("tracking_error_max_m", math.nan),
            "latency_median_ms": values.get("latency_median_ms", "–"),
            "outside_loop_s": result.wall_time - result.simulated_time / rtf, "wall_s": result.wall_time,
            "bag_mb": bag_bytes / 1e6, "analyze_s": analyze_s}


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
    parser.add_argument("--path-duration", type=float, default=4.0, help="trajectory B's duration (s)")
    parser.add_argument("--armature", type=float, default=None,
                        help="rotor inertia of every joint (kg·m², mechanism.armature; default none)")
    parser.add_argument("--lockstep-loop", nargs="+", default=["separate", "composed"],
                        choices=("separate", "composed"),
                        help="sim.lockstep_loop of the stack runs, each n run once per layout, in turn "
                             "(default both: the simulator and the controller as two processes, and as one)")
    parser.add_argument("--topics", nargs="+", default=None,
                        help="what the stack runs record (default every topic; e.g. /diagnostics: the stack "
                             "without a recorder on its per-period topics, its real-time factor still in the bag)")
    args = parser.parse_args(argv)
    PATH.update(duration=args.path_duration, armature=[] if args.armature is None else [args.armature])
    bags = pathlib.Path(args.bags).resolve()
    starts, start_seconds = start_configurations(args.sizes, args.duration)
    rows = []
    for n in args.sizes:
        cfg = scenario(n, args.duration, starts[n])
        reference = None if n < HUNDREDS else ("pinocchio" if n <= PINOCCHIO_MAX_N else "numpy")
        core = in_process(cfg, args.steps, reference)
        core["reference"] = reference
        per_loop = {}
        for loop in args.lockstep_loop:
            per_loop[loop] = through_stack(dict(cfg, **{"sim.lockstep_loop": loop}), bags, args.topics)
            print(f"n = {n}, {loop}: done ({per_loop[loop]['bag']}); stack "
                  f"{ {k: v for k, v in per_loop[loop].items() if k != 'bag'} }", flush=True)
        stack = dict(per_loop[args.lockstep_loop[0]], loops=per_loop)
        rows.append((n, core, stack))
        print(f"n = {n}: in process {core}", flush=True)
    import numpy, pinocchio  # noqa: E401  (versions for the record)
    print()
    print(f"python {platform.python_version()}, numpy {numpy.__version__}, pinocchio {pinocchio.__version__}, "
          f"{platform.machine()}; in process: median of {args.steps} control periods; stack: "
          f"{args.duration:g} s simulated ({int(round(args.duration / 1e-3))} periods) of B over {args.path_duration:g} s, "
          f"armature {args.armature if args.armature is not None else 'none'}, lockstep, sim.lockstep_loop "
          f"{' and '.join(args.lockstep_loop)} (5 and 4 processes); the other stack columns from the "
          f"{args.lockstep_loop[0]} run; recorded: {' '.join(args.topics) if args.topics else 'every topic'}")
    print()
    loops = args.lockstep_loop
    print("| n | resolver step, in process (µs) | resolver solve_time in the stack, median (µs) | "
          "controller compute, in process (µs) | plant step, in process (µs) | "
          + " | ".join(f"real-time factor, lockstep multi-process, {loop}" for loop in loops)
          + " | latency /joint_states → /effort_command, median (ms) |")
    print("| --- | --- | --- | --- | --- | " + "--- | " * len(loops) + "--- |")
    for n, core, stack in rows:
        rtfs = " | ".join(f"{stack['loops'][loop]['rtf']:.3f}" for loop in loops)
        latency = " / ".join(str(stack['loops'][loop]['latency_median_ms']) for loop in loops)
        print(f"| {n} | {core['resolver']:.0f} | {stack['solve_us']:.0f} | {core['controller']:.0f} | "
              f"{core['plant']:.0f} | {rtfs} | {latency} |")
    ns = [n for n, _, _ in rows]
    print(f"| growth: t ∝ n^p, p = | {slope(ns, [c['resolver'] for _, c, _ in rows]):.2f} | "
          f"{slope(ns, [s['solve_us'] for _, _, s in rows]):.2f} | "
          f"{slope(ns, [c['controller'] for _, c, _ in rows]):.2f} | "
          f"{slope(ns, [c['plant'] for _, c, _ in rows]):.2f} | "
          + " | ".join(f"{slope(ns, [1.0 / s['loops'][loop]['rtf'] for _, _, s in rows]):.2f} (of 1/RTF)"
                       for loop in loops) + " | |")
    big = [(n, c, s) for n, c, s in rows if n >= HUNDREDS]
    if big:
        print()
        print("| n | reference | controller compute: ours / reference (µs) | plant step: ours / reference (µs) | bag (MB) | "
              "redlink analyze --json (s) | start configuration (s) | stack outside the control loop: start-ups "
              "+ shutdown (s) | stack wall time (s) |")
        print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        for n, core, stack in big:
            print(f"| {n} | {core['reference']} | {core['controller']:.0f} / {core['controller_ref']:.0f} = "
                  f"{core['controller'] / core['controller_ref']:.2g} | {core['plant']:.0f} / {core['plant_ref']:.0f} = "
                  f"{core['plant'] / core['plant_ref']:.2g} | {stack['bag_mb']:.1f} | {stack['analyze_s']:.2f} | "
                  f"{start_seconds[n]:.1f} | {stack['outside_loop_s']:.1f} | {stack['wall_s']:.1f} |")
    print()
    for n, _, stack in rows:
        extra = f", overrides {SIZE_OVERRIDES[n]}" if n in SIZE_OVERRIDES else ""
        print(f"n = {n}: bag {stack['bag']} ({stack['steps']} /resolver_state messages, tracking error max "
              f"{stack['tracking_error_max_m']:.3g} m, RTF with start-up {stack['rtf_total']:.3f}{extra})")


if __name__ == "__main__":
    main()
