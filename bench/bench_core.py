"""Benchmark (not a test): the kinematic core against references measured in the same run.

* Jacobian + manipulability: ``SerialChain.jacobian`` + ``manipulability_from_jacobian``
  against (a) a textbook numpy implementation (columns summed link by link,
  ``sqrt(det(J Jᵀ))`` with ``numpy.linalg.det``) and (b) Pinocchio
  (``computeFrameJacobian`` of the tip frame, same determinant).
* Gradient-projection step (``GradientProjectionResolver.step``, the whole step with its
  report) against a textbook step ``q̇ = pinv(J) ẋ + k (I − pinv(J) J) ∇w`` with
  ``numpy.linalg.pinv`` and the same analytic gradient.
* Optimum configuration, warm-started (``OptimumConfigurationResolver``, continuation
  mode, per CP point of trajectory B) against a plain SciPy Nelder–Mead on the numpy IK
  and objective from the previous optimum with the same tolerances.

Run::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_core.py

Prints µs per call (best of repeated blocks of ``time.perf_counter``) and ratios ours /
reference. The machine is shared: compare ratios, not absolute numbers.
"""

from __future__ import annotations

import argparse
import math
import platform
import timeit

import numpy as np
from scipy.optimize import minimize

from redlink.mechanisms import make_mechanism
from redlink.objectives import make_objective, manipulability_from_jacobian
from redlink.redundancy import make_resolver
from redlink.trajectory import CartesianSample, trajectory_from_config

SIZES = (2, 3, 4, 5, 10, 20, 50, 100)


def best_us(fn, number=2000, repeat=7) -> float:
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6


def textbook_jacobian(lengths, q):
    n = len(q)
    phi = np.cumsum(q)
    J = np.zeros((2, n))
    for j in range(n):
        for i in range(j, n):
            J[0, j] -= lengths[i] * math.sin(phi[i])
            J[1, j] += lengths[i] * math.cos(phi[i])
    return J


def bench_jacobian(rows):
    try:
        import pinocchio as pin
        from redlink.dynamics.serial_dynamics import build_pinocchio_model
    except ImportError:  # pragma: no cover
        pin = None
    for n in SIZES:
        m = make_mechanism("uniform", n=n)
        q = np.random.default_rng(n).uniform(-1, 1, n)
        ours = best_us(lambda: manipulability_from_jacobian(m.jacobian(q)))
        L = m.lengths
        plain = best_us(lambda: math.sqrt(np.linalg.det((J := textbook_jacobian(L, q)) @ J.T)),
                        number=200 if n >= 50 else 2000)
        pin_us = float("nan")
        if pin is not None:
            model = build_pinocchio_model(m)
            data = model.createData()
            fid = model.getFrameId("tip")

            def pin_w():
                Jp = pin.computeFrameJacobian(model, data, q, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:2]
                return math.sqrt(np.linalg.det(Jp @ Jp.T))
            np.testing.assert_allclose(pin_w(), manipulability_from_jacobian(m.jacobian(q)), rtol=1e-9)
            pin_us = best_us(pin_w)
        rows.append(("J + w", n, ours, plain, ours / plain, pin_us, ours / pin_us))


def bench_gradient_projection(rows):
    for posture in (False, True):
        for n in SIZES[2:]:
            m = make_mechanism("uniform", n=n)
            # Without a posture task: w; with the posture specified (lecture §4.5): w_p and a
            # 3-row task with J_p = [J; 1ᵀ].
            obj = make_objective("posture_manipulability" if posture else "manipulability")
            q0 = np.full(n, 0.5 * math.pi / n) + 0.02
            res = make_resolver("gradient_projection", m, obj, gain=1.0)
            res.reset(q0)
            x, y, phi = m.forward_kinematics(q0)
            s = CartesianSample(t=0.0, x=np.array([x, y]), xd=np.array([0.01, 0.0]), xdd=np.zeros(2),
                                phi=phi, phid=0.0, phidd=0.0, phi_specified=posture)
            ours = best_us(lambda: res.step(s, 1e-3))
            q = q0.copy()
            rows_task = 3 if posture else 2

            def textbook():
                J = m.jacobian(q)
                if posture:
                    J = np.vstack([J, np.ones((1, n))])
                Jp = np.linalg.pinv(J)
                g = obj.gradient(m, q)
                return Jp @ np.array([0.01, 0.0, 0.0][:rows_task]) + 1.0 * (np.eye(n) - Jp @ J) @ g
            plain = best_us(textbook)
            what = "gradient-projection step" + (", posture specified" if posture else "")
            rows.append((what, n, ours, plain, ours / plain, float("nan"), float("nan")))


def bench_optimum(rows, points=600, passes=3, notes=None):
    """µs per CP point, best of ``passes`` passes over the same 600 points of trajectory B
    (each pass a fresh resolver, its first point solved globally and not timed); the
    mean Nelder–Mead iterations per point go to ``notes``."""
    import time
    traj = trajectory_from_config({"kind": "lecture", "name": "B", "duration": 4.0})
    samples = list(traj.samples(1e-3))[1000:1000 + points]
    for arm in ("2R", "3R", "4R", "5R"):
        m = make_mechanism(arm)
        obj = make_objective("posture_manipulability")
        ours, iterations = math.inf, []
        for _ in range(passes):
            res = make_resolver("optimum", m, obj)
            res.step(samples[0], 1e-3)
            iterations = []
            t0 = time.perf_counter()
            for s in samples[1:]:
                iterations.append(res.step(s, 1e-3).iterations)
            ours = min(ours, (time.perf_counter() - t0) / (len(samples) - 1) * 1e6)
        # Plain: SciPy Nelder–Mead on numpy IK + objective, warm-started at the last optimum.
        k = m.n - 2
        plain, plain_it = float("nan"), []
        if k > 0:
            p0 = m.redundant_parameters(res.q) if k else np.zeros(0)
            for _ in range(passes):
                p, plain_it = p0, []
                t0 = time.perf_counter()
                for s in samples[1:]:
                    x, y = s.x

                    def cost(par):
                        r = m.ik_from_redundant(x, y, par, q_ref=np.zeros(m.n))
                        return 1e3 if not r.ok else -obj.value(m, r.q)
                    r = minimize(cost, p, method="Nelder-Mead", options={
                        "xatol": 1e-9, "fatol": 1e-14, "initial_simplex": np.vstack([p] + [p + 1e-3 * e for e in np.eye(k)])})
                    p = r.x
                    plain_it.append(r.nit)
                t = (time.perf_counter() - t0) / (len(samples) - 1) * 1e6
                plain = t if not math.isfinite(plain) else min(plain, t)
        rows.append(("optimum configuration (warm)", m.n, ours, plain, ours / plain, float("nan"), float("nan")))
        if notes is not None:
            notes.append(f"optimum configuration (warm), n = {m.n}: {np.mean(iterations):.1f} Nelder–Mead iterations "
                         f"per point (textbook {f'{np.mean(plain_it):.1f}' if plain_it else '–'})")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--only", choices=("jacobian", "gradient", "optimum"))
    args = parser.parse_args(argv)
    rows, notes = [], []
    if args.only in (None, "jacobian"):
        bench_jacobian(rows)
    if args.only in (None, "gradient"):
        bench_gradient_projection(rows)
    if args.only in (None, "optimum"):
        bench_optimum(rows, notes=notes)
    print(f"python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}")
    print("| what | n | ours (µs) | textbook numpy/scipy (µs) | ours / textbook | Pinocchio (µs) | ours / Pinocchio |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for what, n, ours, plain, r1, pin_us, r2 in rows:
        f = lambda v, d=1: "–" if not math.isfinite(v) else f"{v:.{d}f}"  # noqa: E731
        print(f"| {what} | {n} | {f(ours)} | {f(plain)} | {f(r1, 2)} | {f(pin_us)} | {f(r2, 2)} |")
    for line in notes:
        print(line)


if __name__ == "__main__":
    main()
