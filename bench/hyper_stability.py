"""Why a uniform 200-link arm diverged on trajectory B over 1 s, and why it no longer does
(issue 16). Not a test: prints the numbers of docs/performance.md, "Hundreds of links".

For one arm (``uniform``, reach 0.5 m, 2 kg/m; gradient projection maximising w, gain 5;
computed torque ω_n = 30 rad/s; dt = 1 ms; ``trajectory.hold`` 0):

1. ``redlink.runner.run`` with the controller's model evaluated at the sample
   (``controller.hold_point: sample``, the law before issue 16) and at the middle of the
   hold (``midpoint``, the default): where each run ends, its tracking.
2. Along the ``sample`` run, at the given steps: the eigenvalues of ``∂q̈/∂q`` at the held
   torque (:func:`redlink.control.stability.held_torque_modes`; the largest real part is the
   buckling mode, the largest magnitude the fastest tension wave), the largest eigenvalue
   of ``∂q̈/∂q̇`` times dt (the lead of the issue: small), the period radius the mode map
   predicts for either hold point (:func:`~redlink.control.stability.held_torque_radius`)
   and the radius measured on the whole loop (controller + RK4 plant) by central
   differences of one period: above 1 the loop diverges.
   ``--along midpoint`` analyses the states of the ``midpoint`` run instead; ``--armature J``
   gives every joint the rotor inertia J (``mechanism.armature``).
3. With ``--resolver-gains``: the largest |eigenvalue| of the gradient-projection
   resolver's own setpoint map ``q_k -> q_{k+1}`` at the path start (central differences of
   one ``step`` from ``reset(q)``), per gain: above 1 the reference itself diverges (the
   1000-link arm at gain 5; :mod:`redlink.redundancy.gradient_projection`).

Run::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/hyper_stability.py [--n 200] [--duration 1.0] \\
        [--steps 100,200,300,350,380]
    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/hyper_stability.py --n 1000 --duration 4 --steps "" \
        --resolver-gains 5,3,2.5
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from redlink import scenario as sc
from redlink.config import load_scenario
from redlink.control.stability import held_torque_modes, held_torque_radius, spectral_radius
from redlink.dynamics.backends import make_dynamics
from redlink.runner import run, summary


def scenario(n: int, duration: float, hold_point: str, q0=None, dt: float = 1e-3, armature=None) -> dict:
    over = {"mechanism.preset": "uniform", "mechanism.n": n, "mechanism.reach": 0.5,
            "mechanism.armature": [] if armature is None else [armature],
            "trajectory.kind": "lecture", "trajectory.name": "B", "trajectory.duration": duration,
            "trajectory.hold": 0.0, "resolver.method": "gradient_projection",
            "resolver.objective": "manipulability", "resolver.gain": 5.0, "controller.omega_n": 30.0,
            "controller.hold_point": hold_point, "sim.dt": dt, "scenario.name": f"hyper_uniform{n}"}
    if q0 is not None:
        over["sim.q0"] = [float(v) for v in q0]
    return load_scenario("lecture_4r_B", over)


def period_radius(cfg: dict, mechanism, q, qd, setpoint, eps: float = 1e-8) -> float:
    """Spectral radius of ∂x_{k+1}/∂x_k, x = (q, q̇), over one period of the scenario's
    controller and plant (central differences, 4n periods)."""
    controller = sc.build_controller(cfg, mechanism)
    model = make_dynamics(mechanism, cfg["sim.backend"])
    dt, sub = cfg["sim.dt"], cfg["sim.substeps"]
    n = mechanism.n

    def period(x):
        qq, vv = x[:n], x[n:]
        tau = controller.compute(qq, vv, *setpoint).tau
        for _ in range(sub):
            qq, vv = model.rk4_step(qq, vv, tau, dt / sub)
        return np.concatenate((qq, vv))

    return spectral_radius(period, np.concatenate((q, qd)), eps)


def velocity_modes_dt(model, q, qd, tau, dt: float, eps: float = 1e-6) -> float:
    """dt · the largest |eigenvalue| of ∂q̈/∂q̇ at the held torque (central differences)."""
    return spectral_radius(lambda v: model.forward_dynamics(q, v, tau), qd, eps) * dt


def resolver_map_radius(cfg: dict, mechanism, q0, gain: float, eps: float = 1e-7) -> float:
    """Largest |eigenvalue| of ∂q_{k+1}/∂q_k of the resolver's step at the path's first
    target (central differences; the resolver reset to each perturbed q)."""
    resolver = sc.build_resolver(dict(cfg, **{"resolver.gain": gain}), mechanism)
    target = sc.build_trajectory(cfg).sample(0.0, index=0)
    dt = cfg["sim.dt"]

    def step(q):
        resolver.reset(q)
        return resolver.step(target, dt).q

    return spectral_radius(step, q0, eps)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n", type=int, default=200, help="links of the uniform arm")
    parser.add_argument("--duration", type=float, default=1.0, help="trajectory B's duration (s)")
    parser.add_argument("--dt", type=float, default=1e-3, help="control period sim.dt (s)")
    parser.add_argument("--steps", default="100,200,300,350,380", help="steps of the sample run to analyse")
    parser.add_argument("--resolver-gains", default="", help="gains at which to measure the resolver's setpoint map")
    parser.add_argument("--armature", type=float, default=None,
                        help="rotor inertia of every joint (kg·m², mechanism.armature; default none)")
    parser.add_argument("--along", choices=("sample", "midpoint"), default="sample",
                        help="the run whose states the table analyses")
    args = parser.parse_args(argv)
    base = scenario(args.n, args.duration, "midpoint", dt=args.dt, armature=args.armature)
    mech = sc.build_mechanism(base)
    t0 = time.perf_counter()
    q0, _ = sc.initial_state(base, mech, sc.build_trajectory(base))
    print(f"uniform{args.n}: start configuration in {time.perf_counter() - t0:.1f} s; trajectory B over "
          f"{args.duration:g} s, dt = {args.dt:g} s, omega_n = 30 rad/s, armature "
          f"{'none' if args.armature is None else f'{args.armature:g} kg·m²'}")
    for gain in (float(v) for v in args.resolver_gains.split(",") if v):
        print(f"  resolver.gain {gain:g}: setpoint map at the path start, largest |eigenvalue| "
              f"{resolver_map_radius(base, mech, q0, gain):.4f}", flush=True)
    if not args.steps:
        return
    runs = {}
    for hold_point in ("sample", "midpoint"):
        cfg = scenario(args.n, args.duration, hold_point, q0, args.dt, args.armature)
        result = run(cfg)
        s = summary(result)
        runs[hold_point] = (cfg, result)
        end = "finished" if result.ok else f"diverged: {result.reason}"
        print(f"  hold_point {hold_point:8s}: {s['steps']} steps, {end}; tracking error max "
              f"{s['tracking_error_max_m']:.3g} m, joint error max {s['joint_error_max_rad']:.3g} rad, "
              f"|qd| max {np.abs(result.qd).max():.3g} rad/s (reference {np.abs(result.qd_des).max():.3g})")
    cfg, result = runs[args.along]
    print(f"  the table: states of the {args.along} run")
    model = make_dynamics(mech, "numpy")
    kp = kd = None
    wn = cfg["controller.omega_n"]
    kp, kd = wn * wn, 2.0 * wn
    dt = cfg["sim.dt"]
    print()
    print("| step | t (s) | buckling mode: max Re a (1/s²), √a·dt | fastest tension wave: max \\|a\\| (1/s²), ω·dt | "
          "dt·max\\|eig ∂q̈/∂q̇\\| | radius predicted, sample | radius measured, sample | radius predicted, midpoint |"
          " radius measured, midpoint |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for k in (int(v) for v in args.steps.split(",")):
        if k >= result.steps:
            continue
        q, qd, tau = result.q[k], result.qd[k], result.tau[k]
        setpoint = (result.q_des[k], result.qd_des[k], result.qdd_des[k])
        modes = held_torque_modes(model, q, qd, tau)
        buckling = modes[np.argmax(modes.real)]
        wave = modes[np.argmax(np.abs(modes))]
        root = np.sqrt(complex(buckling)).real * dt
        predicted = {hp: held_torque_radius(modes, kp, kd, dt, hp)[0] for hp in ("sample", "midpoint")}
        measured = {hp: period_radius(runs[hp][0], mech, q, qd, setpoint) for hp in ("sample", "midpoint")}
        buckling_text = f"{buckling.real:.3g}, {root:.3f}" if buckling.real > 0 else "–, 0"
        print(f"| {k} | {k * dt:.3f} | {buckling_text} | {abs(wave):.3g}, "
              f"{np.sqrt(abs(wave)) * dt:.2f} | {velocity_modes_dt(model, q, qd, tau, dt):.2g} | "
              f"{predicted['sample']:.4f} | {measured['sample']:.4f} | {predicted['midpoint']:.4f} | "
              f"{measured['midpoint']:.4f} |", flush=True)


if __name__ == "__main__":
    main()
