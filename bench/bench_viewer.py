"""Benchmark (not a test): what watching the arm costs the control loop (issue 15).

Runs the same scenario through ``redlink run`` in alternating pairs, without and with
``redlink view`` joined to its domain (the Foxglove server subscribed to the stack,
decimating to 30 Hz) and Foxglove's own client (``@foxglove/ws-protocol``, tests/js)
connected and subscribed to every channel, so that the viewer really encodes and sends.
Printed per run: lockstep, the control loop's real-time factor (the simulator's own); real
time, the periods in time and missed. The reference is the same run without the viewer,
in the same pair (the machine is shared: compare within a pair).

Run::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_viewer.py [--pairs 3] [--scenario lecture_4r_B]
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROBE = ROOT / "tests" / "js" / "foxglove_probe.mjs"


def _viewer(domain_id: int, scenario: str, folder: Path, env: dict):
    """``redlink view`` on a free port, and the Node client subscribed to it (or None)."""
    view = subprocess.Popen([sys.executable, "-m", "redlink_nodes.cli", "view", "--domain-id", str(domain_id),
                             "--scenario", scenario, "--port", "0"], stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True, env=env, cwd=folder, start_new_session=True)
    port = None
    deadline = time.monotonic() + 60
    while port is None and time.monotonic() < deadline:
        line = view.stdout.readline()
        if not line:
            break
        if line.startswith("port "):
            port = int(line.split()[1])
    if port is None:
        raise RuntimeError("redlink view did not say its port")
    client = None
    if shutil.which("node") and (PROBE.parent / "node_modules").is_dir():
        client = subprocess.Popen(["node", str(PROBE), f"ws://127.0.0.1:{port}", "--count", "1000000000",
                                   "--timeout", "600"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                  start_new_session=True)
        time.sleep(1.0)
    return view, client


def _stop(*procs) -> None:
    for p in procs:
        if p is not None and p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
    for p in procs:
        if p is not None:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


def _run(scenario: str, sets: dict, folder: Path, domain_id: int, env: dict, with_view: bool) -> dict:
    from redlink.analysis.run_summary import bag_run_summary
    folder.mkdir(parents=True)
    view = client = None
    if with_view:
        view, client = _viewer(domain_id, scenario, folder, env)
    try:
        args = [sys.executable, "-m", "redlink_nodes.cli", "run", scenario, "--bags", str(folder / "bags"),
                "--domain-id", str(domain_id)]
        for k, v in sets.items():
            args += ["--set", f"{k}={v}"]
        done = subprocess.run(args, capture_output=True, text=True, env=env, cwd=folder)
        if done.returncode != 0:
            raise RuntimeError(f"redlink run failed: {done.stdout[-800:]}{done.stderr[-800:]}")
    finally:
        _stop(client, view)
    bag = next((folder / "bags").glob("*/metadata.yaml")).parent
    return bag_run_summary(bag)["sim_values"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=3)
    parser.add_argument("--scenario", default="lecture_4r_B")
    args = parser.parse_args()
    from redlink_nodes.ros_env import lease_domain_id, ros_environment
    print(f"load average at start: {os.getloadavg()[0]:.2f}; Foxglove client: "
          f"{'yes' if shutil.which('node') and (PROBE.parent / 'node_modules').is_dir() else 'no (npm ci in tests/js)'}")
    with tempfile.TemporaryDirectory(prefix="bench_viewer_") as tmp, lease_domain_id() as lease:
        env = ros_environment(tmp, lease.domain_id)
        for mode, sets in (("lockstep", {}), ("realtime", {"sim.mode": "realtime"})):
            figures = {False: [], True: []}
            for i in range(args.pairs):
                order = (False, True) if i % 2 == 0 else (True, False)
                for with_view in order:
                    values = _run(args.scenario, sets, Path(tmp) / f"{mode}_{i}_{int(with_view)}", lease.domain_id,
                                  env, with_view)
                    if mode == "lockstep":
                        figure = float(values["real_time_factor"])
                        text = f"control loop real-time factor {figure:.3g}"
                    else:
                        in_time, missed = int(values["commands_in_time"]), int(values["missed_periods"])
                        figure = 100.0 * in_time / max(in_time + missed, 1)
                        text = f"{in_time} periods in time, {missed} missed ({figure:.2f} %)"
                    figures[with_view].append(figure)
                    print(f"{mode} pair {i}: {'with' if with_view else 'without'} the viewer: {text}", flush=True)
            without, with_ = statistics.median(figures[False]), statistics.median(figures[True])
            unit = "real-time factor" if mode == "lockstep" else "% periods in time"
            print(f"{mode}: median {unit} without {without:.4g}, with {with_:.4g}: ratio with/without "
                  f"{with_ / without:.3f}")
    print(f"load average at the end: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
