"""Benchmark (not a test): one run across three hosts, per network condition (issue 16, part 3).

The hosts and the network are tests/ros/netlab.py's (network namespaces joined by an
impairing relay; the kernel here has no ``tc netem``): the simulator and the controller
on one host, the resolver and the generator on a second, the recorder on a third, each
started by its own ``redlink run --nodes ... --dds-interface``. The reference, in the same
run: the same scenario on one host (``redlink run``, loopback and shared memory).

Printed per condition:
- lockstep: the control loop's real-time factor (the simulator's own), as a ratio of the
  one-host run's, and whether the bag equals the one-host bag bit for bit (every payload
  but /diagnostics and ResolverState.solve_time);
- real time: periods in time and missed (the simulator's counts), the periods the
  controller held its last setpoint because the next had not arrived, the targets the
  resolver skipped as late, what the recorder lost (its metadata.yaml, per topic), the
  largest tracking error; and the relay's packets forwarded and dropped.

Run (root: it makes network namespaces)::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_multi_host.py [--duration 2.0] [--only lockstep|realtime]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "ros"))

from netlab import Condition, namespaces_refused, recorded_run_across_hosts  # noqa: E402
from stack_runs import TEST_RUN_KEY, Run, assert_same_payloads, run_cli  # noqa: E402

CONDITIONS = [Condition(), Condition(delay_ms=1.0), Condition(delay_ms=5.0),
              Condition(delay_ms=1.0, jitter_ms=0.5), Condition(delay_ms=1.0, loss=0.01),
              Condition(delay_ms=1.0, loss=0.05), Condition(delay_ms=5.0, jitter_ms=2.0, loss=0.05, reorder=0.1)]
SCENARIO = "lecture_4r_B"


def _summary_value(stdout: str, key: str) -> str:
    line = next((ln for ln in stdout.splitlines() if ln.strip().startswith(key + ":")), "")
    return line.split(":", 1)[1].strip() if line else "?"


def _one(folder: Path, condition: Condition | None, sets: dict, domain_id: int) -> tuple[Run, dict]:
    if condition is None:
        return run_cli(folder, SCENARIO, sets, domain_id=domain_id), {}
    run, stats, results = recorded_run_across_hosts(folder, SCENARIO, sets, condition, domain_id, TEST_RUN_KEY)
    bad = {h: r[:3] for h, r in results.items() if r[0] != 0}
    if bad:
        raise RuntimeError(f"{condition.label()}: a launcher failed: {bad}")
    return run, stats


def lockstep(base: Path, duration: float, domain_id: int) -> None:
    sets = {"trajectory.duration": duration, "trajectory.hold": 0.5}
    ref, _ = _one(base / "lockstep_one_host", None, sets, domain_id)
    rtf_ref = float(ref.values()["real_time_factor"])
    print(f"\nlockstep, {SCENARIO} over {duration:g} s + 0.5 s hold ({ref.steps} periods); one host: control loop "
          f"real-time factor {rtf_ref:.3g}")
    print(f"{'condition':<48} {'RTF':>6} {'ratio':>6}  {'bag == one host':<16} {'forwarded':>9} {'dropped':>8} "
          f"{'relay CPU s':>11}")
    for i, condition in enumerate(CONDITIONS):
        run, stats = _one(base / f"lockstep_{i}", condition, sets, domain_id)
        rtf = float(run.values()["real_time_factor"])
        try:
            assert_same_payloads(ref, run)
            same = "yes, bit for bit"
        except AssertionError as err:
            same = "NO: " + str(err).splitlines()[0][:60]
        print(f"{condition.label():<48} {rtf:6.3g} {rtf / rtf_ref:6.2f}  {same:<16} {stats['forwarded']:9d} "
              f"{stats['dropped']:8d} {stats.get('cpu_seconds', 0):11.2f}", flush=True)


def realtime(base: Path, duration: float, domain_id: int) -> None:
    from redlink.analysis.loaders import recorder_losses
    sets = {"sim.mode": "realtime", "trajectory.duration": duration, "trajectory.hold": 0.5}
    print(f"\nreal time, {SCENARIO} over {duration:g} s + 0.5 s hold")
    print(f"{'condition':<48} {'in time':>8} {'missed':>6} {'held':>5} {'skipped':>7} {'e_max m':>8}  "
          f"{'recorder lost':<30} {'dropped':>8}")
    for i, condition in enumerate([None, *CONDITIONS]):
        run, stats = _one(base / f"realtime_{i}", condition, sets, domain_id)
        sim = run.values()
        controller = run.values("redlink/computed_torque_controller")
        resolver = run.values("redlink/redundancy_resolver")
        lost = {t: v["lost"] for t, v in (recorder_losses(run.bag) or {}).items() if v.get("lost")}
        label = "one host (loopback, shared memory)" if condition is None else condition.label()
        print(f"{label:<48} {sim['commands_in_time']:>8} {sim['missed_periods']:>6} "
              f"{controller.get('held_setpoint_periods', '0'):>5} {resolver.get('skipped_late_targets', '0'):>7} "
              f"{_summary_value(run.stdout, 'tracking_error_max_m'):>8}  {str(lost or 'nothing'):<30} "
              f"{stats.get('dropped', 0):>8}", flush=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=2.0, help="trajectory duration (s)")
    parser.add_argument("--only", choices=["lockstep", "realtime"], default=None)
    args = parser.parse_args()
    refused = namespaces_refused()
    if refused:
        print(f"bench_multi_host: cannot make hosts here: {refused}")
        return 1
    from redlink_nodes.ros_env import lease_domain_id
    print(f"load average at start: {os.getloadavg()[0]:.2f} (2 cores shared; the relay is a process on them too)")
    start = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="bench_multi_host_") as tmp, lease_domain_id() as lease:
        if args.only in (None, "lockstep"):
            lockstep(Path(tmp), args.duration, lease.domain_id)
        if args.only in (None, "realtime"):
            realtime(Path(tmp), args.duration, lease.domain_id)
    print(f"\n{time.monotonic() - start:.0f} s; load average at the end: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
