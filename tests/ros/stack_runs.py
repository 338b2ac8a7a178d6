"""What the stack tests share: one ``redlink run`` to completion in its own folder and
lazily read views of its bag, and reader-independent views of decoded messages.

Used by test_stack.py and test_closed_chain_and_failures.py (pytest puts tests/ros on
sys.path: there is no __init__.py).
"""

from __future__ import annotations

import dataclasses
import functools
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import warnings

import numpy as np
import pytest

from redlink import scenario as sc
from redlink.analysis.bag import BagError, read_bag, read_bag_mcap
from redlink.config import load_scenario
from redlink_nodes.ros_env import lease_domain_id, ros_environment

RUN_TIMEOUT = 180.0          # s of wall time for one short run (they take 3-10 s here)
SIM = "redlink/manipulator_sim"


def set_arg(key, value) -> str:
    """``--set`` text: lists in the YAML flow form the CLI parses."""
    if isinstance(value, list):
        inner = ",".join(f'"{v}"' if isinstance(v, str) else repr(v) for v in value)
        return f"{key}=[{inner}]"
    return f"{key}={value}"


def cli_args(scenario: str, sets: dict, bags: Path, domain_id: int, single: bool = False,
             namespace: str | None = None) -> list[str]:
    args = ["-m", "redlink_nodes.cli", "run", scenario]
    for key, value in sets.items():
        args += ["--set", set_arg(key, value)]
    args += ["--bags", str(bags), "--domain-id", str(domain_id)]
    args += ["--namespace", namespace] if namespace else []
    return args + (["--single-process"] if single else [])


def children(pid: int) -> list[int]:
    """Direct children of ``pid`` from /proc (no psutil needed)."""
    kids = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            kids += [int(x) for x in (task / "children").read_text().split()]
        except OSError:
            pass
    return kids


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def gone(pid: int) -> bool:
    """True when ``pid`` no longer runs (absent, or a zombie awaiting its reaper)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat.rsplit(")", 1)[1].split()[0] in ("Z", "X")


def find_bag(bags: Path) -> Path:
    found = [p for p in bags.iterdir() if p.is_dir() and not p.name.startswith(".")]
    assert len(found) == 1, f"expected one run folder in {bags}, found {found}"
    return found[0]


def mcap_file(bag: Path) -> Path:
    files = sorted(bag.glob("*.mcap"))
    assert len(files) == 1, f"expected one .mcap in {bag}, found {files}"
    return files[0]


def raw_by_topic(bag: Path) -> dict[str, list[bytes]]:
    """The serialized CDR payloads per topic, in the order the recorder wrote them."""
    from mcap.reader import make_reader
    out: dict[str, list[bytes]] = {}
    with mcap_file(bag).open("rb") as fh:
        reader = make_reader(fh)
        for ch in reader.get_summary().channels.values():
            out.setdefault(ch.topic, [])
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            out[channel.topic].append(bytes(message.data))
    return out


def _fields(msg) -> list[str]:
    if dataclasses.is_dataclass(msg):   # rosbags: constants are upper-case fields, plus __msgtype__
        return [f.name for f in dataclasses.fields(msg) if not f.name.isupper() and not f.name.startswith("__")]
    return list(type(msg).__slots__)    # mcap_ros2 dynamic classes


def plain(value):
    """A reader-independent, bit-exact form of a decoded message (floats as their 8 bytes)."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return struct.pack("<d", float(value))
    if isinstance(value, str):
        return value
    if isinstance(value, (bytes, bytearray)):
        return [int(b) for b in value]
    if isinstance(value, np.ndarray):
        return [plain(v) for v in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    return {name: plain(getattr(value, name)) for name in _fields(value)}


def float_leaves(value, path: str = ""):
    """(field path, float) for every floating-point number in a decoded message."""
    if isinstance(value, (bool, np.bool_, int, np.integer, str, bytes, bytearray)):
        return
    if isinstance(value, (float, np.floating)):
        yield path, float(value)
    elif isinstance(value, np.ndarray):
        if value.dtype.kind == "f":
            for i, v in enumerate(value.tolist()):
                yield f"{path}[{i}]", v
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            yield from float_leaves(v, f"{path}[{i}]")
    else:
        for name in _fields(value):
            yield from float_leaves(getattr(value, name), f"{path}.{name}" if path else name)


def final_status(data, name: str = SIM):
    """The last /diagnostics status of node ``name`` (default the simulator), or None."""
    final = None
    for _, m in data.get("/diagnostics", []):
        for st in m.status:
            if st.name == name:
                final = st
    return final


@dataclasses.dataclass
class Run:
    """One finished ``redlink run`` and lazily read views of its bag."""

    scenario: str
    sets: dict
    returncode: int
    stdout: str
    stderr: str
    bags: Path

    @functools.cached_property
    def cfg(self) -> dict:
        return load_scenario(self.scenario, self.sets)

    @property
    def steps(self) -> int:
        return sc.step_count(self.cfg, sc.build_trajectory(self.cfg))

    @functools.cached_property
    def bag(self) -> Path:
        return find_bag(self.bags)

    @functools.cached_property
    def data(self):
        return read_bag(self.bag)

    @functools.cached_property
    def data_mcap(self):
        return read_bag_mcap(self.bag)

    @functools.cached_property
    def raw(self):
        return raw_by_topic(self.bag)

    def counts(self) -> dict[str, int]:
        return {t: len(v) for t, v in self.data.items()}

    def explain(self) -> str:
        logs = ""
        try:
            for f in sorted((self.bag / "logs").glob("*.log")):
                logs += f"\n--- {f.name} ---\n" + "\n".join(f.read_text(errors="replace").splitlines()[-15:])
        except (AssertionError, OSError):
            pass
        return f"exit code {self.returncode}\n--- stdout ---\n{self.stdout}\n--- stderr ---\n{self.stderr}{logs}"

    def final(self, name: str = SIM):
        return final_status(self.data, name)

    def values(self, name: str = SIM) -> dict:
        return {kv.key: kv.value for kv in self.final(name).values}


#: The run key of the tests' runs: runs with one key give bit-identical bags (the MACs in
#: the frame_ids and labels depend on it); ``key=None`` lets the launcher draw one.
TEST_RUN_KEY = "0123456789abcdef" * 4


def run_cli(folder: Path, scenario: str, sets: dict, single: bool = False, timeout: float = RUN_TIMEOUT,
            key: str | None = TEST_RUN_KEY, domain_id: int | None = None, namespace: str | None = None) -> Run:
    """``redlink run`` to completion in ``folder`` with a domain id leased for the run (or
    ``domain_id``, leased by the caller, who shares it with processes of its own)."""
    import contextlib
    from types import SimpleNamespace

    from redlink_nodes.provenance import KEY_ENV
    folder.mkdir(parents=True, exist_ok=True)
    bags = folder / "bags"
    lease_cm = (contextlib.nullcontext(SimpleNamespace(domain_id=domain_id)) if domain_id is not None else
                lease_domain_id(os.getpid() + len(str(folder)) + int(time.monotonic_ns() // 1000) % 89))
    with lease_cm as lease:
        env = ros_environment(folder, domain_id=lease.domain_id)
        env.pop(KEY_ENV, None)
        if key:
            env[KEY_ENV] = key
        proc = subprocess.Popen([sys.executable, *cli_args(scenario, sets, bags, lease.domain_id, single, namespace)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                                cwd=str(folder), stdin=subprocess.DEVNULL, start_new_session=True)
        try:
            out, err = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGINT)   # the launcher stops its nodes itself
            try:
                out, err = proc.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                out, err = proc.communicate()
            pytest.fail(f"redlink run {scenario} did not finish within {timeout} s\n{out}\n{err}")
    return Run(scenario, dict(sets), proc.returncode, out, err, bags)


# ---------------------------------------------- long runs stopped half way
#: A run the test stops itself: 120 s simulated (the 20 s path, then holding). 20 s alone
#: once ran its course in 7 s of wall time (lockstep at a real-time factor of 2.75) while
#: a test still watched it (test_loopback_only's probe, test_lifecycle's transitions).
LONG = {"trajectory.duration": 20.0, "trajectory.hold": 100.0}


def flushed_count(bags: Path, topic: str) -> int:
    """Messages of ``topic`` already on disk in the bag being recorded (the recorder
    flushes a chunk every second); read sequentially like a cut file."""
    files = list(bags.glob("*/*.mcap")) if bags.exists() else []
    if not files:
        return 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return len(read_bag_mcap(files[0].parent, [topic], recover=True).get(topic, []))
        except BagError:
            return 0


def start_long_run(procs, run_dir, domain_id, wait_until, topic: str, scenario="report_two_link", sets=None,
                   processes=4, start=None):
    """Start ``redlink run`` of a 20 s scenario and wait until its bag has ``topic`` on disk;
    returns the launcher, the bags folder and its child processes (pid -> command line)."""
    bags = run_dir / "bags"
    launcher = procs.start_python(cli_args(scenario, dict(LONG, **(sets or {})), bags, domain_id), name="redlink",
                                  **(start or {}))

    def recording():
        if not launcher.alive():
            pytest.fail(f"redlink run ended early\n{launcher.output()}")
        return flushed_count(bags, topic) > 0
    wait_until(recording, timeout=90, interval=0.25, message=f"the bag to have {topic} messages on disk")
    kids = children(launcher.pid)
    names = {pid: cmdline(pid) for pid in kids}
    assert len(kids) == processes, f"expected recorder + {processes - 1} node processes under the launcher, got {names}"
    return launcher, bags, names


def assert_bag_complete(bags: Path) -> dict:
    """The run's bag has its metadata.yaml and reads alike with both readers (no recovery)."""
    bag = find_bag(bags)
    assert (bag / "metadata.yaml").is_file(), sorted(p.name for p in bag.iterdir())
    a, b = read_bag(bag), read_bag_mcap(bag)      # both without recover: the bag closed cleanly
    ca, cb = {t: len(v) for t, v in a.items()}, {t: len(v) for t, v in b.items()}
    assert ca == cb
    assert ca["/joint_states"] > 0, ca
    return a


# ------------------------------------------- two runs with the same payloads
#: Topics whose payload is not a function of the scenario: /diagnostics (several
#: publishers, wall-clock timing values); /resolver_state is compared without solve_time.
NOT_DETERMINISTIC = {"/diagnostics"}


def without_solve_time(msgs) -> list:
    out = []
    for _, m in msgs:
        p = plain(m)
        p.pop("solve_time")
        out.append(p)
    return out


def same_cdr(x: bytes, y: bytes) -> bool:
    """Byte-identical CDR payloads, up to the trailing alignment padding: a message that
    crossed the wire is padded with zeros to a multiple of 4 bytes, one delivered inside
    the process (``--single-process``) is not (e.g. 112 against 109 bytes for /cp_target)."""
    if x == y:
        return True
    short, long_ = sorted((x, y), key=len)
    extra = long_[len(short):]
    return long_.startswith(short) and len(extra) < 4 and not any(extra) and len(long_) % 4 == 0


def assert_same_payloads(a: Run, b: Run) -> None:
    """Identical payloads on every topic, bit for bit (see :func:`same_cdr`), except
    /diagnostics (not compared) and /resolver_state's solve_time (a wall-clock measurement)."""
    assert set(a.raw) == set(b.raw)
    for topic in sorted(set(a.raw) - NOT_DETERMINISTIC):
        assert len(a.raw[topic]) == len(b.raw[topic]), f"{topic}: {len(a.raw[topic])} vs {len(b.raw[topic])} messages"
        if topic == "/resolver_state":
            ra, rb = without_solve_time(a.data[topic]), without_solve_time(b.data[topic])
            bad = [i for i, (x, y) in enumerate(zip(ra, rb)) if x != y]
            assert not bad, f"{topic}: message {bad[0]} differs (besides solve_time):\n{ra[bad[0]]}\n{rb[bad[0]]}"
            continue
        bad = [i for i, (x, y) in enumerate(zip(a.raw[topic], b.raw[topic])) if not same_cdr(x, y)]
        assert not bad, (f"{topic}: {len(bad)} of {len(a.raw[topic])} payloads differ, first at message {bad[0]}:\n"
                         f"{a.data[topic][bad[0]][1]}\n{b.data[topic][bad[0]][1]}")
