"""Process environment for every ROS process a launcher or test starts.

ROS 2 Jazzy here comes from PyPI wheels (see ``shared/ros-wheels.md``); the rules that
keep runs isolated and reproducible are collected in one place:

- Loopback only: the Fast DDS profile below binds every socket on 127.0.0.1 (and shared
  memory), with ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` so that rmw leaves its locators
  alone; ``LOCALHOST`` with a profile of the caller's own (discovery announced on
  127.0.0.1 only, faster, no multicast out of the machine).
- ``ROS_DOMAIN_ID``: a distinct id per run so parallel or leftover processes never
  cross-talk. When none is given, one is chosen from the pid and *leased* with a lock
  file, so that two cooperating processes on the machine (two pytest sessions, two
  launchers) never pick the same id.
- ``ROS_LOG_DIR=<run_dir>/ros_log``: logs stay in the run's folder, not ``~/.ros/log``.
- ``OPENBLAS_NUM_THREADS=1``: numpy on 2 cores is faster and far more predictable.
- ``AMENT_PREFIX_PATH`` includes ``sys.prefix`` (the venv is the ROS prefix).
- ``PYTHONUNBUFFERED=1``: child output arrives line by line.
- ``FASTRTPS_DEFAULT_PROFILES_FILE`` = ``redlink_nodes/fastdds_profile.xml`` (unless the
  caller names one): participants announce themselves every 250 ms and reliable writers
  send a heartbeat every 50 ms instead of Fast DDS's 3 s, so processes started together
  discover each other and repair a dropped message while the writer still holds it (with
  the defaults the recorder sometimes lost the first hundreds of messages of a topic);
  and a NACK suppression of 10 ms instead of 0, whose timer otherwise woke Fast DDS's
  event thread after every message to a reader in another process. The profile also
  confines every participant to shared memory and UDP on 127.0.0.1 (no socket on
  0.0.0.0 or an external address; see the file's comment), which is why, with a redlink
  profile, ``ROS_AUTOMATIC_DISCOVERY_RANGE`` is ``SUBNET``: with ``LOCALHOST``
  rmw_fastrtps adds an any-address discovery locator that reopens an unrestricted UDP
  transport. A profile of the caller's own keeps ``LOCALHOST``.
- Multi-host: ``REDLINK_DDS_INTERFACE=<IPv4 address or interface name>`` (or the
  ``dds_interface`` argument, ``redlink run --dds-interface``) writes
  ``<run_dir>/fastdds_profile_open.xml``: the same profile with that interface allowed
  beside loopback and Fast DDS's own multicast discovery on the allowed interfaces. It
  takes precedence over an inherited ``FASTRTPS_DEFAULT_PROFILES_FILE``.

``_ROS_WHEELS_BOOTSTRAP_COMPLETE`` is never set (rclpy then fails to load); it is
removed from the returned environment if the caller's environment has it, so that a
child Python re-runs the wheels' bootstrap itself.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import os
import signal
import socket
import struct
import sys
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Iterable, Mapping

#: Valid domain ids on Linux with Fast DDS default ports (0..101). 0 is the default
#: every unconfigured ROS process uses, so automatic choices avoid it.
DOMAIN_ID_MIN = 0
DOMAIN_ID_MAX = 101
_AUTO_MIN = 1

_BOOTSTRAP_FLAG = "_ROS_WHEELS_BOOTSTRAP_COMPLETE"
#: Fast DDS profile of every redlink process (see the file's comment).
FASTDDS_PROFILE = Path(__file__).resolve().parent / "fastdds_profile.xml"
_LOCK_DIR = Path(tempfile.gettempdir()) / "redlink-ros-domains"
#: Environment variable naming the one extra interface a multi-host run may use.
DDS_INTERFACE_ENV = "REDLINK_DDS_INTERFACE"
#: Set by the launcher in each child's environment: the launcher's pid (see die_with_parent).
PARENT_PID_ENV = "REDLINK_PARENT_PID"
#: Participant profile name of the shipped file (and of profiles generated from it).
_PROFILE_NAME = "redlink_default_participant"
_FASTDDS_NS = "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"


class DomainLease:
    """A ``ROS_DOMAIN_ID`` held with an exclusive lock file until :meth:`release`.

    Use as a context manager or keep the object alive for the lifetime of the run.
    The lock is an ``flock`` on ``<tmp>/redlink-ros-domains/<id>.lock``: it is freed by
    the kernel when the process dies, so a crashed run never leaks an id.
    """

    def __init__(self, domain_id: int, fd: int | None):
        self.domain_id = domain_id
        self._fd = fd

    def release(self) -> None:
        if self._fd is not None:
            try:
                fcntl.flock(self._fd, fcntl.LOCK_UN)
            finally:
                os.close(self._fd)
                self._fd = None

    def __enter__(self) -> "DomainLease":
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            self.release()
        except Exception:
            pass

    def __repr__(self) -> str:
        return f"DomainLease(domain_id={self.domain_id}, held={self._fd is not None})"


@contextlib.contextmanager
def environment(env: Mapping[str, str], keys: Iterable[str]):
    """For the block, ``os.environ[k] = env[k]`` for each of ``keys`` (removed where ``env``
    has no such key), then every one as it was: rcl and Fast DDS read the domain, the
    discovery range, the log folder and the profile when a context or participant is made
    inside this process, so an in-process node of another run must see that run's."""
    keys = tuple(keys)
    saved = {k: os.environ.get(k) for k in keys}
    for k in keys:
        if env.get(k) is not None:
            os.environ[k] = env[k]
        else:
            os.environ.pop(k, None)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def check_domain_id(domain_id: int) -> int:
    """Return ``domain_id`` as int, or raise ValueError naming the allowed range."""
    try:
        value = int(domain_id)
    except (TypeError, ValueError):
        raise ValueError(f"ROS_DOMAIN_ID must be an integer in "
                         f"[{DOMAIN_ID_MIN}, {DOMAIN_ID_MAX}], got {domain_id!r}") from None
    if not DOMAIN_ID_MIN <= value <= DOMAIN_ID_MAX:
        raise ValueError(f"ROS_DOMAIN_ID must be in [{DOMAIN_ID_MIN}, {DOMAIN_ID_MAX}], "
                         f"got {value}")
    return value


def _try_lock(domain_id: int) -> int | None:
    _LOCK_DIR.mkdir(parents=True, exist_ok=True)
    fd = os.open(_LOCK_DIR / f"{domain_id}.lock", os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        os.close(fd)
        if exc.errno in (errno.EWOULDBLOCK, errno.EACCES):
            return None
        raise
    return fd


def lease_domain_id(start: int | None = None) -> DomainLease:
    """Lease a free domain id in [1, 101], trying ids from ``start`` (default: from pid).

    If every id is taken (or the lock directory is unusable) the pid-derived id is
    returned without a lock rather than failing.
    """
    span = DOMAIN_ID_MAX - _AUTO_MIN + 1
    first = (os.getpid() if start is None else int(start)) % span
    for k in range(span):
        candidate = _AUTO_MIN + (first + k) % span
        try:
            fd = _try_lock(candidate)
        except OSError:
            break
        if fd is not None:
            return DomainLease(candidate, fd)
    return DomainLease(_AUTO_MIN + first, None)


# Leases taken implicitly by ros_environment(domain_id=None): held for the process life.
_PROCESS_LEASES: list[DomainLease] = []


def ros_environment(run_dir: str | os.PathLike[str],
                    domain_id: int | None = None,
                    base: Mapping[str, str] | None = None,
                    dds_interface: str | None = None) -> dict[str, str]:
    """Return an environment for a ROS child process of the run in ``run_dir``.

    Parameters
    ----------
    run_dir : path
        The run's folder; logs go to ``<run_dir>/ros_log`` (created).
    domain_id : int, optional
        ``ROS_DOMAIN_ID`` in [0, 101]. Default: chosen from the pid and leased for the
        life of this process (see :func:`lease_domain_id`), so repeated calls in one
        process return the same id.
    base : mapping, optional
        Environment to start from (default ``os.environ``).
    dds_interface : str, optional
        Open the run to this interface (IPv4 address or name) besides loopback, for
        multi-host use; default ``$REDLINK_DDS_INTERFACE``, else loopback only. Raises
        ValueError naming the value and the machine's addresses if it is not one of them.

    Returns
    -------
    dict
        A new dict; ``os.environ`` is not modified.
    """
    env = dict(os.environ if base is None else base)
    if domain_id is None:
        if not _PROCESS_LEASES:
            _PROCESS_LEASES.append(lease_domain_id())
        domain_id = _PROCESS_LEASES[0].domain_id
    domain_id = check_domain_id(domain_id)

    log_dir = Path(run_dir).resolve() / "ros_log"
    log_dir.mkdir(parents=True, exist_ok=True)

    prefixes = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if sys.prefix not in prefixes:
        prefixes.insert(0, sys.prefix)

    interface = dds_interface if dds_interface is not None else env.get(DDS_INTERFACE_ENV, "")
    if interface:
        address = interface_address(interface)
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(write_open_profile(address, log_dir.parent))
        env[DDS_INTERFACE_ENV] = address
    env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(FASTDDS_PROFILE))
    ours = is_redlink_profile(env["FASTRTPS_DEFAULT_PROFILES_FILE"])
    env.update({
        # A redlink profile sets its own discovery locators (loopback only): SUBNET makes
        # rmw_fastrtps leave them alone. A foreign profile keeps LOCALHOST's announcements.
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET" if ours else "LOCALHOST",
        "ROS_DOMAIN_ID": str(domain_id),
        "ROS_LOG_DIR": str(log_dir),
        "OPENBLAS_NUM_THREADS": "1",
        "AMENT_PREFIX_PATH": os.pathsep.join(prefixes),
        "PYTHONUNBUFFERED": "1",
    })
    # Only rmw_fastrtps_cpp ships in the wheels; anything else makes rcl exit with 102.
    if env.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") != "rmw_fastrtps_cpp":
        env.pop("RMW_IMPLEMENTATION")
    env.pop(_BOOTSTRAP_FLAG, None)
    return env


def local_ipv4_addresses() -> dict[str, str]:
    """This machine's IPv4 addresses: interface name -> address (``SIOCGIFADDR``)."""
    out = {}
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for _index, name in socket.if_nameindex():
            try:
                packed = fcntl.ioctl(sock.fileno(), 0x8915,  # SIOCGIFADDR
                                     struct.pack("256s", name.encode()[:15]))
            except OSError:   # no IPv4 address on this interface
                continue
            out[name] = socket.inet_ntoa(packed[20:24])
    return out


def interface_address(interface: str) -> str:
    """The IPv4 address of ``interface`` (an address of this machine, or an interface name);
    ValueError naming the value and what is allowed otherwise."""
    addresses = local_ipv4_addresses()
    value = interface.strip()
    if value in addresses:
        return addresses[value]
    if value in addresses.values():
        return value
    known = ", ".join(f"{n} {a}" for n, a in addresses.items()) or "none"
    raise ValueError(f"{DDS_INTERFACE_ENV} = {interface!r} is not allowed: expected an IPv4 address or the "
                     f"name of one of this machine's interfaces ({known})")


def is_redlink_profile(path: str | os.PathLike[str]) -> bool:
    """True for the shipped profile and profiles generated from it (they name their own
    loopback discovery locators, see ``fastdds_profile.xml``)."""
    try:
        return Path(path).resolve() == FASTDDS_PROFILE or f'"{_PROFILE_NAME}"' in Path(path).read_text()
    except OSError:
        return False


#: The heartbeat period of the multi-host profile (ns): how long a lost sample can stall
#: its topic before the reader learns of it and asks again (the shipped profile: 50 ms).
OPEN_HEARTBEAT_PERIOD_NS = 10_000_000


def write_open_profile(address: str, folder: str | os.PathLike[str]) -> Path:
    """Write ``<folder>/fastdds_profile_open.xml``: the shipped profile with ``address``
    allowed beside 127.0.0.1, Fast DDS's default discovery locators (multicast on the
    allowed interfaces; ``ROS_STATIC_PEERS`` is honoured too) instead of loopback only, and
    a heartbeat every :data:`OPEN_HEARTBEAT_PERIOD_NS` (what repairs a lost sample)."""
    ET.register_namespace("", _FASTDDS_NS)
    tree = ET.parse(FASTDDS_PROFILE)
    ns = {"f": _FASTDDS_NS}
    for allow in tree.getroot().iterfind(".//f:transport_descriptor/f:interfaceWhiteList", ns):
        ET.SubElement(allow, f"{{{_FASTDDS_NS}}}address").text = address
    for builtin in tree.getroot().iterfind(".//f:participant/f:rtps/f:builtin", ns):
        for tag in ("metatrafficUnicastLocatorList", "initialPeersList"):
            for element in builtin.findall(f"f:{tag}", ns):
                builtin.remove(element)
    # Repair sooner across a network: a reliable reader asks for a lost sample only when a
    # heartbeat tells it the sample exists, and the samples behind it on that topic wait
    # (in-order delivery), so the heartbeat period bounds how long a loss stalls a topic.
    # 50 ms (the shipped profile: on loopback nothing is lost) is the trajectory's whole
    # lookahead; 10 ms. Piggybacked heartbeats (one per DATA) repair faster still but
    # doubled the packets between hosts (each DATA then draws an ACKNACK): left off.
    for period in tree.getroot().iterfind(".//f:publisher/f:times/f:heartbeatPeriod/f:nanosec", ns):
        period.text = str(OPEN_HEARTBEAT_PERIOD_NS)
    root = tree.getroot()
    root.insert(0, ET.Comment(f" generated by redlink_nodes.ros_env from {FASTDDS_PROFILE.name}: "
                              f"loopback, shared memory and {address} "))
    ET.indent(tree, "  ")
    path = Path(folder) / "fastdds_profile_open.xml"
    path.parent.mkdir(parents=True, exist_ok=True)
    tree.write(path, encoding="UTF-8", xml_declaration=True)
    return path


def apply_to_current_process(run_dir: str | os.PathLike[str],
                             domain_id: int | None = None) -> dict[str, str]:
    """Put :func:`ros_environment` into ``os.environ`` (call before ``rclpy.init``).

    For in-process use (a launcher composing nodes on one executor). The wheels'
    bootstrap flag already present in this process is kept: this process's rclpy is
    loaded. Returns the variables that were set.
    """
    env = ros_environment(run_dir, domain_id)
    keys = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID", "ROS_LOG_DIR",
            "OPENBLAS_NUM_THREADS", "AMENT_PREFIX_PATH", "PYTHONUNBUFFERED", "FASTRTPS_DEFAULT_PROFILES_FILE")
    changed = {k: env[k] for k in keys}
    os.environ.update(changed)
    return changed


def ignore_stop_signals() -> None:
    """The process's work is done (its bag closed, its last messages acknowledged) and it is
    about to end: SIGINT and SIGTERM are ignored from now on.

    Why: when the interpreter finalizes, Python puts every signal it handles back to the
    default action, and tearing down rclpy and Fast DDS there takes a while; a launcher's
    SIGINT arriving then killed a recorder that had already closed its bag (exit -2
    instead of 0). A signal ignored stays ignored through the finalization; SIGKILL still
    ends a process that hangs there.
    """
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            signal.signal(sig, signal.SIG_IGN)
        except ValueError:    # not the main thread
            pass


def die_with_parent(sig: int = signal.SIGTERM) -> bool:
    """Have the kernel send ``sig`` to this process when the launcher that started it dies
    (``prctl(PR_SET_PDEATHSIG)``), so that a SIGKILLed ``redlink run`` leaves no node behind;
    True when armed.

    Only in a process the launcher started (``$REDLINK_PARENT_PID`` names it): a node a user
    started by hand keeps running on its own. Call it once the handler of ``sig`` is
    installed: the signal then takes the node's normal shutdown path (the recorder closes
    the bag with its metadata). The parent may have died before the call (the child was
    still importing): then ``getppid()`` is no longer the launcher and the process sends
    itself ``sig`` at once, the same path. Linux only; elsewhere it does nothing.
    """
    parent = os.environ.get(PARENT_PID_ENV, "")
    if not parent.isdigit():
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(1, int(sig), 0, 0, 0) != 0:     # 1 = PR_SET_PDEATHSIG, <sys/prctl.h>
            return False
    except (OSError, AttributeError):
        return False
    if os.getppid() != int(parent):
        os.kill(os.getpid(), sig)
    return True


#: What a client of a running stack takes from :func:`ros_environment` into its own process.
CLIENT_KEYS = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID", "ROS_LOG_DIR", "FASTRTPS_DEFAULT_PROFILES_FILE",
               "AMENT_PREFIX_PATH", "OPENBLAS_NUM_THREADS")


def join_stack(domain_id: int | None, namespace: str | None, prefix: str) -> str:
    """Set this process up as a client of a running stack (``redlink goal``, ``redlink
    view``), before it imports rclpy: the stack's domain (``domain_id``, default
    ``$ROS_DOMAIN_ID``) and transport settings, ROS logs in a temporary folder named from
    ``prefix``. Returns the arm's namespace, normalised; raises ValueError for a domain id
    or a namespace that is not allowed."""
    import tempfile
    from .names import normalize_namespace
    domain = domain_id if domain_id is not None else int(os.environ.get("ROS_DOMAIN_ID", "0") or 0)
    namespace = normalize_namespace(namespace)
    env = ros_environment(tempfile.mkdtemp(prefix=prefix), domain)
    for key in CLIENT_KEYS:
        if key in env:
            os.environ[key] = env[key]
    return namespace

