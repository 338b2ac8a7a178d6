"""Process and disk faults leave a clean state; every ending has its own exit code (issue 12).

Trials against main: SIGKILL to ``redlink run`` left four nodes running for minutes
(PPID 1) with the bag open and no metadata.yaml; a full disk or a read-only bags directory
gave a Python traceback and a bag without metadata; ``--set scenario.name=../../etc/x``
wrote outside the bags directory; ``redlink run`` exited 1 for every failure.

The disk tests mount a small tmpfs (or a read-only one) themselves; where mounting is
refused (no root / CAP_SYS_ADMIN) they are skipped with the reason printed.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from redlink.analysis.bag import read_bag, read_bag_mcap
from stack_runs import (assert_bag_complete, cli_args, final_status, find_bag, flushed_count, gone, run_cli,
                        start_long_run)

#: Wall time within which every child of a killed launcher must be gone (s): the nodes wait
#: at most 5 s for their last acknowledgements, the recorder drains for at most 2 s.
CHILD_EXIT_BOUND = 30.0


def test_sigkill_to_the_launcher_takes_every_node_and_keeps_the_bag(procs, run_dir, domain_id, wait_until):
    launcher, bags, names = start_long_run(procs, run_dir, domain_id, wait_until, "/joint_states")
    try:
        os.kill(launcher.pid, signal.SIGKILL)      # the launcher alone, not its children's groups
        for pid, name in names.items():
            wait_until(lambda: gone(pid), timeout=CHILD_EXIT_BOUND,
                       message=f"child {pid} ({name}) to exit after the launcher was killed")
    finally:
        for pid in names:                          # never leave a node behind, pass or fail
            with contextlib.suppress(ProcessLookupError):
                if not gone(pid):
                    os.killpg(pid, signal.SIGKILL)
    data = assert_bag_complete(bags)               # metadata.yaml, both readers, no recovery
    final = final_status(data)
    assert final is not None and final.message.startswith("stopped at step"), final


# --------------------------------------------------------------------- disks
@contextlib.contextmanager
def mounted_tmpfs(where: Path, options: str):
    """A tmpfs mounted at ``where`` for the block (root); skips the test where refused."""
    where.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(where)], capture_output=True, text=True)
    if done.returncode != 0:
        reason = f"cannot mount a tmpfs ({done.stderr.strip() or done.returncode}); needs root / CAP_SYS_ADMIN"
        print(reason, file=sys.stderr)
        pytest.skip(reason)
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], capture_output=True)


def _run(run_dir, ros_env, args, timeout=180):
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, env=ros_env, cwd=run_dir,
                          timeout=timeout, stdin=subprocess.DEVNULL)


def _full(where: Path) -> None:
    with contextlib.suppress(OSError), (where / "filler").open("wb") as fh:
        while True:
            fh.write(b"\0" * 65536)


@pytest.mark.parametrize("disk", ["read-only", "full"])
def test_an_unusable_bags_directory_is_one_line_and_exit_2(run_dir, ros_env, domain_id, disk):
    with mounted_tmpfs(run_dir / "disk", "ro,size=1m" if disk == "read-only" else "size=1m") as mount:
        if disk == "full":
            _full(mount)
        bags = mount / "bags" if disk == "full" else mount
        done = _run(run_dir, ros_env, cli_args("report_two_link", {}, bags, domain_id))
    assert done.returncode == 2, (done.stdout, done.stderr)
    err = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(err) == 1, err
    assert str(bags) in err[0] and "--bags" in err[0], err
    assert ("Read-only" in err[0]) if disk == "read-only" else ("No space" in err[0]), err
    assert "started" not in done.stdout, done.stdout          # nothing was started


@pytest.mark.parametrize("single", [False, True], ids=["multi-process", "single-process"])
def test_a_disk_that_fills_during_the_run_stops_it_cleanly(run_dir, ros_env, domain_id, single):
    """A 10 MiB tmpfs (4 MiB of it the recorder's margin) fills in seconds with a 20 s
    lockstep run: the recorder stops while the bag can still be closed, the run stops with code 5 and says why, the bag reads."""
    with mounted_tmpfs(run_dir / "disk", "size=10m") as mount:
        bags = mount / "bags"
        done = _run(run_dir, ros_env, cli_args("report_two_link", {"trajectory.duration": 20.0}, bags, domain_id,
                                               single=single))
        assert done.returncode == 5, (done.stdout, done.stderr)
        assert "the disk filled, the run stopped early: recorder: the disk of" in done.stdout, done.stdout
        assert "--bags DIR" in done.stdout and "Traceback" not in done.stdout + done.stderr, (done.stdout,
                                                                                               done.stderr)
        bag = find_bag(bags)
        assert (bag / "metadata.yaml").is_file(), sorted(p.name for p in bag.iterdir())
        a, b = read_bag(bag), read_bag_mcap(bag)
        counts = {t: len(v) for t, v in a.items()}
        assert counts == {t: len(v) for t, v in b.items()}
        assert 0 < counts["/joint_states"] < 20_000, counts     # it stopped before the end


def test_a_scenario_name_stays_one_folder_inside_the_bags_directory(run_dir):
    r = run_cli(run_dir / "names", "report_two_link",
                {"trajectory.duration": 0.2, "trajectory.hold": 0.0, "scenario.name": "../../etc/x"})
    assert r.returncode == 0, r.explain()
    bag = find_bag(r.bags)
    assert bag.parent == r.bags and bag.name.endswith("__.._etc_x"), bag
    assert (bag / "metadata.yaml").is_file() and read_bag(bag)["/joint_states"]
    outside = [p for p in (run_dir / "names").rglob("*") if r.bags not in p.parents and p != r.bags
               and p.name in ("x", "etc")]
    assert not outside, outside


# ---------------------------------------------------------------- exit codes
def test_a_stalled_pipeline_exits_4(procs, run_dir, domain_id, wait_until):
    """The controller stopped (SIGSTOP) answers nothing: after sim.command_timeout the
    simulator reports the stall, and ``redlink run`` exits 4, not 3 (diverged)."""
    launcher, bags, names = start_long_run(procs, run_dir, domain_id, wait_until, "/effort_command",
                                           sets={"sim.command_timeout": 2.0})
    [controller] = [pid for pid, c in names.items() if "redlink_nodes.computed_torque_controller" in c]
    [sim] = [pid for pid, c in names.items() if "redlink_sim.manipulator_sim" in c]
    os.kill(controller, signal.SIGSTOP)
    try:
        wait_until(lambda: gone(sim), timeout=60, message="the simulator to report the stall")
    finally:
        os.kill(controller, signal.SIGCONT)
    assert launcher.wait(timeout=60) == 4, launcher.output()
    assert "manipulator_sim exited with code 4" in launcher.stdout() and "stalled" in launcher.stdout()
    final = final_status(assert_bag_complete(bags))
    assert final is not None and "the pipeline stalled" in final.message, final


def test_a_divergence_in_one_process_exits_3(run_dir):
    r = run_cli(run_dir / "single", "report_two_link",
                # Within the gains' stability bound (omega_n*dt = 0.5) but with a controller model
                # whose tip mass is 100 kg, as test_stack's divergence test: NaN after 3 steps.
                {"trajectory.duration": 0.5, "trajectory.hold": 0.1, "sim.dt": 0.05, "controller.omega_n": 10.0,
                 "controller.model_tip_mass": 100.0},
                single=True)
    assert r.returncode == 3, r.explain()
    final = final_status(r.data)
    assert final is not None and "diverged" in final.message, final


def test_a_sigterm_to_a_one_process_run_exits_130(procs, run_dir, domain_id, wait_until):
    bags = run_dir / "bags"
    launcher = procs.start_python(cli_args("report_two_link", {"trajectory.duration": 20.0}, bags, domain_id,
                                           single=True), name="redlink")
    wait_until(lambda: flushed_count(bags, "/joint_states") > 0 or not launcher.alive(), timeout=90,
               interval=0.25, message="the one-process run to record")
    launcher.signal_group(signal.SIGTERM)
    assert launcher.wait(timeout=60) == 130, launcher.output()
    assert (find_bag(bags) / "metadata.yaml").is_file()


def test_run_codes_pass_a_nodes_reason_through():
    from redlink_nodes.launcher import run_code
    assert [run_code(c) for c in (0, 2, 3, 4, 6)] == [0, 2, 3, 4, 6]
    assert [run_code(c) for c in (1, -9, -11, 102)] == [5, 5, 5, 5]     # a traceback, a signal, rcl's 102


def test_a_child_whose_launcher_died_before_it_armed_stops_at_once(run_dir, ros_env):
    """The race: the launcher died while the child was still importing. The child sees that
    its parent is no longer the launcher and takes the SIGTERM path by itself."""
    script = run_dir / "late_child.py"
    script.write_text("import signal, sys, time\n"
                      "signal.signal(signal.SIGTERM, lambda *a: sys.exit(42))\n"
                      "from redlink_nodes.ros_env import die_with_parent\n"
                      "die_with_parent(signal.SIGTERM)\n"
                      "time.sleep(30)\n"
                      "print('still running', flush=True)\n")
    # The 'launcher' named in the environment is a process that is already gone.
    dead = subprocess.Popen(["true"])
    dead.wait()
    env = dict(ros_env, REDLINK_PARENT_PID=str(dead.pid))
    done = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 42 and "still running" not in done.stdout, (done.returncode, done.stdout, done.stderr)
