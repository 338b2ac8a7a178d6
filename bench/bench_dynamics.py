"""Benchmark (not a test): one simulation step, forward dynamics + RK4 at dt = 1 ms.

For n = 2, 10, 100 joints it times, in the same run and on the same chain,

* our numpy reference model  (``DynamicsModel.rk4_step``),
* our compiled model         (``CompiledDynamics.rk4_step``: numba ABA, the whole RK4 step
  in one compiled call; the default backend when numba imports),
* our Pinocchio-backed model (``PinocchioDynamics.rk4_step``, fused RK4 around C++ ABA),
* our closed-form two-link model (n = 2 only, ``TwoLinkDynamics.rk4_step``),
* a whole ``Plant.step`` with its default backend (saturation, checks, snapshot),
* MuJoCo's ``mj_step`` with ``integrator="RK4"`` on the same chain built as MJCF,

and prints µs per step (median over repeats of ``time.perf_counter`` blocks) and
ratios ours / MuJoCo ("best ours" is the fastest of our backends; the numba kernels are
compiled or loaded from their cache before timing, and that first-use time is printed). It also runs 100 steps from the same state and torque in MuJoCo
and in each of our models and prints the largest differences in q and qd.

Run::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_dynamics.py
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import numpy as np

from redlink.dynamics import Plant, compiled_available, make_dynamics, pinocchio_available, resolve_backend
from redlink.mechanisms import make_mechanism

DT = 1e-3


def bench_chain(n: int):
    """The chain timed at n joints (gravity 0, as in the MJCF): the report's arm for n = 2,
    else a uniform arm of reach 1 m with a 0.1 kg tip mass."""
    if n == 2:
        return make_mechanism("two_link_report", mu=0.5)
    return make_mechanism("uniform", n=n, reach=1.0, tip_mass=0.1)


def _num(x) -> str:
    return repr(float(x))  # full precision, no "np.float64(...)"


def mjcf(chain) -> str:
    """The chain as MJCF: hinge joints about z, one inertial per link, tip mass as a body."""
    out = [f'<mujoco model="{chain.name}">',
           f'<option timestep="{DT}" integrator="RK4" gravity="0 0 0"/>',
           "<worldbody>"]
    for i in range(chain.n):
        pos = f"{_num(chain.base[0])} {_num(chain.base[1])} 0" if i == 0 else f"{_num(chain.lengths[i - 1])} 0 0"
        izz = float(chain.inertias[i])
        out.append(f'<body name="link{i}" pos="{pos}">'
                   f'<joint name="joint{i}" type="hinge" axis="0 0 1" damping="0" armature="{_num(chain.armature[i])}"/>'
                   f'<inertial pos="{_num(chain.com[i])} 0 0" mass="{_num(chain.masses[i])}" '
                   f'diaginertia="{_num(izz / 2)} {_num(izz / 2)} {_num(izz)}"/>')
    out.append(f'<body name="tip" pos="{_num(chain.lengths[-1])} 0 0"><site name="tip"/>'
               f'<inertial pos="0 0 0" mass="{_num(chain.tip_mass)}" diaginertia="0 0 0"/></body>')
    out.append("</body>" * chain.n + "</worldbody></mujoco>")
    return "".join(out)


def median_us(fn, n_steps: int, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(n_steps)
        times.append((time.perf_counter() - t0) / n_steps * 1e6)
    return statistics.median(times)


def initial_state(chain):
    """A gentle random state: long uniform arms whip their light distal links, so the
    angles and rates shrink with n (bounded over an episode of EPISODE steps)."""
    n = chain.n
    rng = np.random.default_rng(42)
    q0 = rng.uniform(-0.5, 0.5, n) / np.sqrt(n)
    qd0 = rng.uniform(-0.5, 0.5, n) / n
    tau = rng.uniform(-0.01, 0.01, n) * float(np.sum(chain.masses)) / n
    return q0, qd0, tau


#: Steps per episode: every timed loop restarts from the initial state this often, so all
#: implementations time the same part of the same trajectory (MuJoCo resets itself when a
#: state blows up, which would change what is timed).
EPISODE = 500


def run(ns, repeats: int, target_s: float):
    import mujoco

    rows = []
    for n in ns:
        chain = bench_chain(n)
        q0, qd0, tau = initial_state(chain)
        models = {"numpy": make_dynamics(chain, "numpy")}
        if compiled_available():
            models["compiled"] = make_dynamics(chain, "compiled")
        if pinocchio_available():
            models["pinocchio"] = make_dynamics(chain, "pinocchio")
        if n == 2:
            models["two_link"] = make_dynamics(chain, "two_link")
        mj_model = mujoco.MjModel.from_xml_string(mjcf(chain))
        mj_data = mujoco.MjData(mj_model)

        def mj_reset():
            mujoco.mj_resetData(mj_model, mj_data)
            mj_data.qpos[:] = q0
            mj_data.qvel[:] = qd0
            mj_data.qfrc_applied[:] = tau

        def mj_loop(k):
            step, m, d = mujoco.mj_step, mj_model, mj_data
            for j in range(k):
                if j % EPISODE == 0:
                    mj_reset()
                step(m, d)

        def our_loop(model):
            def loop(k):
                step = model.rk4_step
                for j in range(k):
                    if j % EPISODE == 0:
                        q, qd = q0, qd0
                    q, qd = step(q, qd, tau, DT)
            return loop

        plant = Plant(chain, dt=DT)

        def plant_loop(k):
            step = plant.step
            for j in range(k):
                if j % EPISODE == 0:
                    plant.reset(q0, qd0)
                step(tau)

        # Cross-check: 100 steps from the same state.
        mj_reset()
        mj_loop(100)
        diffs = {}
        for name, model in models.items():
            q, qd = q0, qd0
            for _ in range(100):
                q, qd = model.rk4_step(q, qd, tau, DT)
            diffs[name] = (float(np.max(np.abs(q - mj_data.qpos))), float(np.max(np.abs(qd - mj_data.qvel))))

        # Timing: size the blocks to ~target_s each from a short probe.
        timings = {}
        loops = {name: our_loop(m) for name, m in models.items()}
        loops["plant"] = plant_loop
        loops["mujoco"] = mj_loop
        for name, loop in loops.items():
            t0 = time.perf_counter()
            loop(50)
            per = max((time.perf_counter() - t0) / 50, 1e-7)
            k = max(EPISODE, int(target_s / per))
            timings[name] = median_us(loop, k, repeats)
        rows.append((n, chain, timings, diffs, plant.model.backend))
    return rows


def fmt(rows) -> str:
    lines = ["| n | numpy | compiled | pinocchio | two_link | best ours (backend) | Plant.step (default backend) "
             "| MuJoCo mj_step | best ours / MuJoCo | compiled / MuJoCo | Plant.step / MuJoCo "
             "| max abs dq, dqd vs MuJoCo after 100 steps |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for n, chain, t, diffs, plant_backend in rows:
        ours = {k: v for k, v in t.items() if k not in ("plant", "mujoco")}
        best = min(ours, key=ours.get)
        cell = lambda k: f"{t[k]:.1f}" if k in t else "–"  # noqa: E731
        ratio = lambda k: f"{t[k] / t['mujoco']:.2f}" if k in t else "–"  # noqa: E731
        dq = max(d[0] for d in diffs.values())
        dqd = max(d[1] for d in diffs.values())
        lines.append(f"| {n} | {cell('numpy')} | {cell('compiled')} | {cell('pinocchio')} | {cell('two_link')} | "
                     f"{t[best]:.1f} ({best}) | {t['plant']:.1f} ({plant_backend}) | {t['mujoco']:.1f} | "
                     f"{t[best] / t['mujoco']:.2f} | {ratio('compiled')} | {t['plant'] / t['mujoco']:.2f} | "
                     f"{dq:.1e}, {dqd:.1e} |")
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, nargs="+", default=[2, 10, 100], help="joint counts")
    parser.add_argument("--repeats", type=int, default=9, help="timed blocks per case (median reported)")
    parser.add_argument("--block", type=float, default=0.05, help="seconds per timed block")
    args = parser.parse_args(argv)
    import mujoco
    try:
        import pinocchio
        pin_version = pinocchio.__version__
    except ImportError:
        pin_version = "not installed"
    t0 = time.perf_counter()
    if compiled_available():  # imports numba and compiles the kernels, or loads them from the cache
        import numba
        numba_version = f"{numba.__version__} (kernels ready in {time.perf_counter() - t0:.2f} s)"
    else:
        numba_version = "not installed"
    print(f"python {platform.python_version()}, numpy {np.__version__}, numba {numba_version}, "
          f"pinocchio {pin_version}, mujoco {mujoco.__version__}, {platform.machine()}; dt = {DT} s; "
          f"µs per step, median of {args.repeats} blocks")
    print()
    rows = run(args.n, args.repeats, args.block)
    print(fmt(rows))
    for n, chain, _, diffs, _ in rows:
        detail = ", ".join(f"{k}: dq {v[0]:.1e} dqd {v[1]:.1e}" for k, v in diffs.items())
        print(f"n = {n} ({chain.name}): Plant default backend = {resolve_backend('auto', n)}; vs MuJoCo: {detail}")


if __name__ == "__main__":
    main()
