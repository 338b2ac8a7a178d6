"""Benchmark (not a test): a standing stack left idle, holding, in real time.

Brings up a standing stack of SCENARIO (what ``redlink up`` starts: real time, holding) on a
leased domain, recording only ``/diagnostics``, ``/ee_pose`` and ``/path_events`` (so that
the recorder's own cost stays small), and leaves it idle for ``--minutes``. Printed per
node process: CPU (% of one core) over the first minute and over the whole idle time,
and the resident set size (RSS, MiB) at 1 minute and at the end (steady memory: no
growth); then the simulator's periods in time and missed (its last status), and how far
the measured end effector moved from 1 minute to the end (the hold's drift, m).
The reference in the same run: the machine's load average while it ran (a busy machine
shows in the CPU and the periods).

Run::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_idle.py [--scenario lecture_4r_B_posture] [--minutes 10]
        [--set sim.dt=0.002 ...]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TOPICS = ["/diagnostics", "/ee_pose", "/path_events"]
TICK = os.sysconf("SC_CLK_TCK")


def _stack(scenario: str, domain_id: int, bags: str, sets: list[str]) -> int:
    """(child) The standing stack, as redlink up, recording TOPICS only."""
    from redlink.config import load_scenario
    from redlink_nodes.cli import _overrides
    from redlink_nodes.launcher import launch
    cfg = load_scenario(scenario, {**_overrides(sets), "sim.mode": "realtime", "sim.standing": True})
    result = launch(cfg, bags_dir=bags, domain_id=domain_id, record=True, topics=TOPICS,
                    log=lambda s: print(s, file=sys.stderr, flush=True), ready=lambda line: print(line, flush=True))
    return result.code


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _sample(pids: dict[str, int]) -> dict[str, tuple[float, float]]:
    """Per node process: (CPU seconds so far, RSS MiB)."""
    out = {}
    for name, pid in pids.items():
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            cpu = (int(fields[11]) + int(fields[12])) / TICK
            rss = next(int(line.split()[1]) for line in Path(f"/proc/{pid}/status").read_text().splitlines()
                       if line.startswith("VmRSS:")) / 1024
            out[name] = (cpu, rss)
        except (OSError, StopIteration):
            pass
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="lecture_4r_B_posture")
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a parameter (repeatable)")
    ap.add_argument("--stack", nargs=3, metavar=("SCENARIO", "DOMAIN", "BAGS"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.stack:
        return _stack(args.stack[0], int(args.stack[1]), args.stack[2], args.set)
    from redlink.analysis.bag import read_bag
    from redlink_nodes.ros_env import lease_domain_id
    work = Path(tempfile.mkdtemp(prefix="bench_idle_"))
    with lease_domain_id() as lease:
        up = subprocess.Popen([sys.executable, __file__, "--stack", args.scenario, str(lease.domain_id),
                               str(work / "bags"), *[a for kv in args.set for a in ("--set", kv)]],
                              stdout=subprocess.PIPE, stderr=(work / "stack.err").open("w"),
                              text=True, start_new_session=True, env=dict(os.environ, OPENBLAS_NUM_THREADS="1"))
        try:
            line = up.stdout.readline().strip()
            print(f"stack: {line}")
            pids = {}
            for c in _children(up.pid):
                cmd = Path(f"/proc/{c}/cmdline").read_text(errors="replace").split("\0")
                module = next((a for a in cmd if a.startswith(("redlink_nodes.", "redlink_sim."))), str(c))
                pids[module.split(".")[-1]] = c
            t0, s0, load0 = time.monotonic(), _sample(pids), os.getloadavg()[0]
            time.sleep(60.0)
            t1, s1 = time.monotonic(), _sample(pids)
            time.sleep(max(0.0, args.minutes * 60.0 - 60.0))
            t2, s2, load2 = time.monotonic(), _sample(pids), os.getloadavg()
        finally:
            os.killpg(up.pid, signal.SIGINT)
            code = up.wait(timeout=120)
    print(f"idle {args.scenario} {' '.join(args.set)} for {(t2 - t0) / 60:.1f} min (load average at start {load0:.2f}, at the end "
          f"{load2[0]:.2f} / {load2[1]:.2f} / {load2[2]:.2f} over 1 / 5 / 15 min); stack exit {code}")
    print(f"{'process':<26} {'CPU 1st min %':>14} {'CPU all %':>10} {'RSS 1 min MiB':>14} {'RSS end MiB':>12}")
    for name in pids:
        if name in s0 and name in s1 and name in s2:
            first = 100 * (s1[name][0] - s0[name][0]) / (t1 - t0)
            whole = 100 * (s2[name][0] - s0[name][0]) / (t2 - t0)
            print(f"{name:<26} {first:>14.1f} {whole:>10.1f} {s1[name][1]:>14.1f} {s2[name][1]:>12.1f}")
    bags = sorted(p for p in (work / "bags").iterdir() if not p.name.startswith("."))
    data = read_bag(bags[-1], TOPICS)
    final = {}
    for _, m in data["/diagnostics"]:
        for st in m.status:
            if st.name.endswith("manipulator_sim"):
                final = {kv.key: kv.value for kv in st.values}
    print("simulator: " + ", ".join(f"{k} {final[k]}" for k in ("step", "commands_in_time", "missed_periods",
                                                                 "late_commands", "brakes") if k in final))
    poses = [(m.header.stamp.sec + m.header.stamp.nanosec * 1e-9, m.pose.position.x, m.pose.position.y)
             for _, m in data["/ee_pose"]]
    start = poses[0][0]
    later = [p for p in poses if p[0] >= start + 60.0]
    if later:
        ref = later[0]
        drift = max(math.hypot(p[1] - ref[1], p[2] - ref[2]) for p in later)
        print(f"end effector from 1 min to the end: largest distance {drift:.3g} m over {len(later)} poses")
    print(json.dumps({"bag": str(bags[-1])}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
