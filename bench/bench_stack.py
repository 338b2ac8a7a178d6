"""Benchmark (not a test): the ROS 2 stack's speed, measured in one run.

* lockstep at 1 kHz, 4R arm: real-time factor multi-process and single-process, for the
  gradient-projection and the optimum-configuration resolvers, next to ``redlink.runner``
  (the same loop in one process without ROS, timed after a short warm-up run) as the
  reference;
* real time at 1 kHz, 4R arm: share of control periods whose command came before the
  period's deadline, latency from ``/joint_states`` to the answering ``/effort_command``
  (median, p99), CPU seconds per node. The references first: simulator and controller in
  separate processes with normal scheduling (``sim.realtime_priority = 0``) and under
  SCHED_FIFO; then ``--realtime-runs`` times the default (composed in one process, under
  SCHED_FIFO), once composed with the recorder on ``/diagnostics`` only (the recorder's
  share). Every real-time run has a bare SCHED_FIFO sleeper alongside, from before its
  start to its end (:func:`start_sleeper`): the floor this host allows in that same
  minute. The target of issue 12: the loop misses at most twice as many periods as the
  sleeper wakes more than a period late (compared per period, since the sleeper also
  covers the start-up); the table says for each run whether it holds. The floor alone
  (no stack) is measured too;
* a 20-link arm in lockstep, multi-process;
* the physical floor (issue 17): a bare two-process rclpy ping-pong in lockstep
  (:mod:`pingpong`: same executor, QoS and Fast DDS profile, no work), measured right
  before and right after the 4R lockstep runs; the stack's lockstep rate (periods per
  second of the loop) is printed as a fraction of it.

The real-time factor is the simulated time over the wall time of the control loop, as the
simulator measures it (start-up and shutdown excluded; the launcher's total is printed
too). Every run is recorded, like any `redlink run`.

Run::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_stack.py [--duration 5] [--realtime-runs 3]
        [--only-realtime]
"""

from __future__ import annotations

import argparse
import pathlib
import tempfile
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import pingpong  # noqa: E402  (bench/pingpong.py, beside this file)

from redlink.analysis.run_summary import bag_run_summary
from redlink.config import load_scenario
from redlink.runner import run
from redlink_nodes.launcher import launch


def stack_run(cfg, single, bags, topics=None):
    result = launch(cfg, bags_dir=bags, single_process=single, log=lambda s: None, topics=topics)
    s = bag_run_summary(result.bag)
    values = s.get("sim_values", {})
    return result, s, values


def start_sleeper(periods: int | None, fifo: bool, period: float = 1e-3):
    """The machine's own floor for real time: a child process whose one thread only sleeps
    to absolute 1 ms deadlines (SCHED_FIFO 51 if ``fifo`` and permitted; this process keeps
    normal scheduling), for ``periods`` periods or, None, until :func:`sleeper_result`
    stops it (SIGTERM). Returns the Popen; :func:`sleeper_result` reads it."""
    import subprocess
    import sys
    code = f"""
import json, os, signal, time
sched = "normal"
if {fifo!r}:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(51)); sched = "SCHED_FIFO 51"
    except PermissionError:
        sched = "normal (SCHED_FIFO not permitted)"
stop = []
signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
late, d, left = [], time.monotonic(), {periods if periods is not None else -1}
while left != 0 and not stop:
    left -= 1
    d += {period}
    dl = d - time.monotonic()
    if dl > 0:
        time.sleep(dl)
    late.append(time.monotonic() - d)
print(json.dumps([sched, late]))
"""
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)


def sleeper_result(proc, period: float = 1e-3, stop: bool = False) -> tuple[str, float, int, float, int, int]:
    """(scheduling, % of wake-ups within the period, wake-ups more than half a period
    late, p99.9 lateness in ms, wake-ups more than a period late, periods) of a
    :func:`start_sleeper` process (``stop``: end an open-ended one first)."""
    import json
    import signal
    if stop:
        proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate()
    sched, late = json.loads(out)
    late.sort()
    within = 100.0 * sum(1 for v in late if v < period) / len(late)
    half = sum(1 for v in late if v > 0.5 * period)
    over = sum(1 for v in late if v > period)
    return sched, within, half, 1e3 * late[min(len(late) - 1, int(0.999 * len(late)))], over, len(late)


def bare_sleeper(periods: int, fifo: bool) -> tuple[str, float, int, float, int, int]:
    return sleeper_result(start_sleeper(periods, fifo))


def meets_floor(missed: int, periods: int, sleeper_late: int, sleeper_periods: int) -> bool:
    """The loop missed at most twice as many periods as the sleeper woke more than a
    period late, per period (the sleeper's window is longer: it covers the start-up)."""
    return missed / max(periods, 1) <= 2.0 * sleeper_late / max(sleeper_periods, 1)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration", type=float, default=5.0, help="simulated seconds per run")
    parser.add_argument("--realtime-runs", type=int, default=3,
                        help="real-time runs of the default (composed, SCHED_FIFO), after the references")
    parser.add_argument("--only-realtime", action="store_true",
                        help="skip the lockstep runs (the real-time table and the floor only)")
    args = parser.parse_args(argv)
    short = {"trajectory.duration": args.duration, "trajectory.hold": 0.0}
    bags = pathlib.Path(tempfile.mkdtemp(prefix="redlink-bench-"))
    rows = []
    floors = []     # bare ping-pong round trips per second, before and after the lockstep runs
    if not args.only_realtime:
        floors.append(pingpong.measure(args.duration)["rate"])
    for method in () if args.only_realtime else ("gradient_projection", "optimum"):
        cfg = load_scenario("lecture_4r_B", dict(short, **{"resolver.method": method}))
        # A short run first, so that the timed one pays no one-time costs (lazy imports,
        # loading the compiled kernels), which the first method's run used to carry.
        run(dict(cfg, **{"trajectory.duration": 0.05}))
        t0 = time.perf_counter()
        run(cfg)
        runner_wall = time.perf_counter() - t0
        runner_rtf = args.duration / runner_wall
        for single in (False, True):
            result, s, values = stack_run(cfg, single, bags)
            rtf = float(values.get("real_time_factor", "nan"))
            rows.append((f"4R lockstep, {method}", "single" if single else "multi", rtf,
                         result.real_time_factor, runner_rtf, rtf / runner_rtf, values, result))
    if not args.only_realtime:
        floors.append(pingpong.measure(args.duration)["rate"])
    cfg = load_scenario("lecture_4r_B", dict(short, **{"resolver.method": "gradient_projection",
                                                       "sim.mode": "realtime"}))
    realtime = []   # (label, result, values): the references first
    plans = [("separate, sim.realtime_priority = 0", {"sim.realtime_loop": "separate", "sim.realtime_priority": 0},
              None),
             ("separate", {"sim.realtime_loop": "separate"}, None)]
    plans += [("composed (default)", {}, None)] * args.realtime_runs
    plans += [("composed, recorder on /diagnostics only", {}, ["/diagnostics"])]
    for label, sets, topics in plans:
        # The floor in the same minute: a bare SCHED_FIFO sleeper from before the start to the end.
        sleeper = start_sleeper(None, True)
        try:
            rt_result, _, rt_values = stack_run(dict(cfg, **sets), False, bags, topics)
        finally:
            floor = sleeper_result(sleeper, stop=True)
        realtime.append((label, rt_result, rt_values, floor))
    if not args.only_realtime:
        cfg20 = load_scenario("lecture_4r_B", dict(short, **{
            "mechanism.preset": "uniform", "mechanism.n": 20, "resolver.method": "gradient_projection",
            "resolver.objective": "manipulability", "resolver.gain": 5.0}))
        run(dict(cfg20, **{"trajectory.duration": 0.05}))
        t0 = time.perf_counter()
        run(cfg20)
        runner20 = args.duration / (time.perf_counter() - t0)
        result, s, values = stack_run(cfg20, False, bags)
        rtf20 = float(values.get("real_time_factor", "nan"))
        rows.append(("20-link lockstep, gradient_projection", "multi", rtf20, result.real_time_factor, runner20,
                     rtf20 / runner20, values, result))

    print(f"{args.duration:g} s simulated per run, dt = 1 ms; bags in {bags}")
    print("| run | processes | real-time factor (loop) | real-time factor (with start-up) | redlink.runner RTF | "
          "stack / runner | latency median / p99 (ms) | CPU s per node |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for what, procs, rtf, total, rrtf, ratio, values, result in rows:
        lat = f"{values.get('latency_median_ms', '–')} / {values.get('latency_p99_ms', '–')}"
        cpu = ", ".join(f"{k} {v:.2f}" for k, v in getattr(result, "cpu_seconds", {}).items()) or "–"
        print(f"| {what} | {procs} | {rtf:.2f} | {total:.2f} | {rrtf:.2f} | {ratio:.2f} | {lat} | {cpu} |")
    if floors:
        print()
        lo, hi = min(floors), max(floors)
        print(f"Physical floor: bare two-process rclpy ping-pong in lockstep, {lo:,.0f}–{hi:,.0f} round trips/s "
              f"(before and after the lockstep runs)")
        print("| lockstep run | processes | periods/s | fraction of the ping-pong |")
        print("| --- | --- | --- | --- |")
        for what, procs, rtf, *_ in rows:
            if what.startswith("4R"):
                print(f"| {what} | {procs} | {1000 * rtf:,.0f} | {1000 * rtf / hi:.2f}–{1000 * rtf / lo:.2f} |")
    print()
    print("The machine's floor alone (no stack): a bare thread sleeping to 1 ms deadlines")
    print("| scheduling | wake-ups within the period | more than 0.5 ms late | more than a period late | "
          "lateness p99.9 (ms) |")
    print("| --- | --- | --- | --- | --- |")
    n_periods = int(args.duration * 1000)
    for fifo in (False, True):
        sched, within, half, p999, over, count = bare_sleeper(n_periods, fifo)
        print(f"| {sched}, {count} periods, alone | {within:.2f} % | {half} | {over} | {p999:.3f} |")
    print()
    print("Each real-time run with a bare SCHED_FIFO sleeper alongside (the same minute). Target: missed "
          "periods <= 2 x the sleeper's wake-ups more than a period late, per period")
    print("| real time, 4R, gradient_projection | scheduling | periods | in time | missed (late) | overruns | "
          "latency median / p99 / largest (ms) | sleeper: late > 1 period / periods | missed <= 2 x sleeper | "
          "CPU s per process |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for label, rt_result, rt_values, floor in realtime:
        in_time = int(rt_values.get("commands_in_time", 0))
        missed = int(rt_values.get("missed_periods", 0))
        share = 100.0 * in_time / max(in_time + missed, 1)
        _, _, _, _, over, count = floor
        ok = meets_floor(missed, in_time + missed, over, count)
        cpu = ", ".join(f"{k} {v:.2f}" for k, v in getattr(rt_result, "cpu_seconds", {}).items()) or "–"
        print(f"| {label} | {rt_values.get('realtime_scheduling', '–')} | "
              f"{in_time + missed} | {in_time} ({share:.2f} %) | {missed} ({rt_values.get('late_commands', 0)}) | "
              f"{rt_values.get('overruns', 0)} | "
              f"{rt_values.get('latency_median_ms', '–')} / {rt_values.get('latency_p99_ms', '–')} / "
              f"{rt_values.get('latency_max_ms', '–')} | {over} / {count} | {'yes' if ok else 'no'} | {cpu} |")

if __name__ == "__main__":
    main()
