"""Shared fixtures and helpers for every test suite (unit, ros, analysis).

- ``run_dir``: a fresh folder for one test's run (bags, logs, scripts).
- ``ros_env``: the environment for ROS child processes of that test
  (:func:`redlink_nodes.ros_env.ros_environment`) with a domain id leased for this
  test alone, so tests, parallel pytest sessions and leftovers never cross-talk.
- ``procs``: start Python processes in their own process group and stop them by
  signalling the group; whatever a test leaves running is killed at teardown.
- ``wait_until`` (fixture returning :func:`wait_until`): poll a condition with a
  timeout (never a fixed sleep). Test directories are not packages, so helpers are
  handed out as fixtures rather than imported from this file.

Real processes, real DDS, no mocks. Discovery usually takes ~0.1 s but sometimes
~3 s here, so every wait on the ROS graph uses a timeout of at least 5 s.
"""

from __future__ import annotations

import os

# The nodes' linear algebra runs single-threaded (the launcher's processes, scripts/test.sh):
# so does this process's, before numpy loads OpenBLAS, so that a runner run here sums as
# the nodes do (a 200-joint arm's runs differed by 6.7e-12 rad with OpenBLAS's threads).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import pytest

ROOT = Path(__file__).resolve().parents[1]
DISCOVERY_TIMEOUT = 10.0   # s: generous; the typical match takes 0.1 s, the slow one ~3 s


def wait_until(condition: Callable[[], Any], timeout: float = DISCOVERY_TIMEOUT,
               interval: float = 0.02, message: str | Callable[[], str] = "") -> Any:
    """Return the first truthy value of ``condition()``; fail the test after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() >= deadline:
            text = message() if callable(message) else message
            pytest.fail(f"timed out after {timeout} s waiting for "
                        f"{text or getattr(condition, '__name__', 'condition')}")
        time.sleep(interval)


@dataclass
class Proc:
    """A child process running in its own session / process group."""

    name: str
    popen: subprocess.Popen
    stdout_path: Path
    stderr_path: Path

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def signal_group(self, sig: int = signal.SIGINT) -> None:
        """Send ``sig`` to the process group (``ros2 run`` does not forward signals)."""
        try:
            os.killpg(self.popen.pid, sig)
        except ProcessLookupError:
            pass

    def wait(self, timeout: float = 20.0) -> int:
        try:
            return self.popen.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            pytest.fail(f"{self.name} (pid {self.pid}) did not exit within {timeout} s\n"
                        f"{self.output()}")

    def stop(self, sig: int = signal.SIGINT, timeout: float = 20.0) -> int:
        """Signal the group and wait for the exit code."""
        self.signal_group(sig)
        return self.wait(timeout)

    def kill(self) -> None:
        if self.alive():
            self.signal_group(signal.SIGKILL)
            try:
                self.popen.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass

    def stdout(self) -> str:
        return self.stdout_path.read_text(errors="replace") if self.stdout_path.exists() else ""

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace") if self.stderr_path.exists() else ""

    def output(self) -> str:
        return (f"--- {self.name} stdout ---\n{self.stdout()}\n"
                f"--- {self.name} stderr ---\n{self.stderr()}")


@dataclass
class ProcessManager:
    """Starts processes for one test and kills the leftovers at teardown."""

    run_dir: Path
    env: dict[str, str]
    procs: list[Proc] = field(default_factory=list)

    def start_python(self, args: Sequence[str], name: str | None = None,
                     env: dict[str, str] | None = None, cwd: Path | None = None,
                     prefix: Sequence[str] = ()) -> Proc:
        """Start ``sys.executable ARGS`` in a new session; output goes to run_dir files.
        ``prefix``: a command that execs the rest (``ip netns exec NS``): the pid stays Python's."""
        if name is None:
            name = (str(args[1]).rsplit(".", 1)[-1] if args[0] == "-m" and len(args) > 1
                    else Path(str(args[0])).stem)
        out = self.run_dir / f"{name}.{len(self.procs)}.stdout"
        err = self.run_dir / f"{name}.{len(self.procs)}.stderr"
        with out.open("wb") as fo, err.open("wb") as fe:
            popen = subprocess.Popen([*prefix, sys.executable, *map(str, args)], stdout=fo, stderr=fe,
                                     stdin=subprocess.DEVNULL, env=env or self.env,
                                     cwd=str(cwd or self.run_dir), start_new_session=True)
        proc = Proc(name, popen, out, err)
        self.procs.append(proc)
        return proc

    def kill_all(self) -> None:
        for proc in self.procs:
            proc.kill()


@pytest.fixture(name="wait_until")
def wait_until_fixture() -> Callable[..., Any]:
    """The :func:`wait_until` helper: ``wait_until(cond, timeout=10.0, message="...")``."""
    return wait_until


@pytest.fixture
def discovery_timeout() -> float:
    """Timeout (s) for any wait on the ROS graph (matching, services)."""
    return DISCOVERY_TIMEOUT


@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    """A fresh folder for the test's run."""
    path = tmp_path / "run"
    path.mkdir()
    return path


@pytest.fixture
def domain_id() -> int:
    """A ROS_DOMAIN_ID leased for this test only (lock file, released at teardown)."""
    from redlink_nodes.ros_env import lease_domain_id

    start = os.getpid() + int(time.monotonic_ns() // 1000) % 97
    lease = lease_domain_id(start)
    yield lease.domain_id
    lease.release()


@pytest.fixture
def ros_env(run_dir: Path, domain_id: int) -> dict[str, str]:
    """Environment for the test's ROS child processes (LOCALHOST discovery, own domain)."""
    from redlink_nodes.ros_env import ros_environment

    return ros_environment(run_dir, domain_id=domain_id)


@pytest.fixture
def procs(run_dir: Path, ros_env: dict[str, str]) -> ProcessManager:
    """Process starter bound to ``run_dir`` and ``ros_env``; kills leftovers at teardown."""
    manager = ProcessManager(run_dir, ros_env)
    yield manager
    manager.kill_all()
