"""Starting the graph's node executables as separate processes, the way `ros2 run` would.

An executable is found as `ros2 run` finds it: the first prefix in AMENT_PREFIX_PATH whose ament index
lists the package, then `<prefix>/lib/<package>/<executable>`. When AMENT_PREFIX_PATH does not list our
packages (the environment was not sourced), the repository's colcon install is sourced for the
children. With the ROS 2 CLI on PATH, `ros2 run` itself is used. Each child gets its own process
group, so it and anything it spawned can be signalled together.
"""

from __future__ import annotations

import ctypes
import fcntl
import os
import shutil
import signal
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from ftc_bringup.graph_plan import executable


def repository_root(start: Path | None = None) -> Path | None:
    """The checkout this package runs from, if any: the nearest folder above it that holds ros2_ws/
    (src/ftc_bringup/ftc_bringup/ in the editable install of the venv, or the colcon install under
    ros2_ws/install/)."""
    here = (start or Path(__file__)).resolve()
    return next((folder for folder in here.parents if (folder / "ros2_ws").is_dir()), None)


def find_executable(package: str, executable: str, env: dict[str, str]) -> Path | None:
    for prefix in filter(None, env.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
        marker = Path(prefix, "share", "ament_index", "resource_index", "packages", package)
        candidate = Path(prefix, "lib", package, executable)
        if marker.exists() and candidate.exists():
            return candidate
    return None


def sourced_environment(base: dict[str, str] | None = None) -> dict[str, str]:
    """The environment with the workspace sourced (AMENT_PREFIX_PATH, PYTHONPATH) if it is not already."""
    env = dict(os.environ if base is None else base)
    if find_executable("ftc_plant_sim", "plant_sim_node", env):
        return env
    root = repository_root()
    setup = root / "ros2_ws" / "install" / "setup.bash" if root else None
    if setup is None or not setup.exists():
        raise FileNotFoundError("the ROS packages are not built: run scripts/setup.sh (colcon build in ros2_ws)")
    out = subprocess.run(["bash", "-c", f'set +u; source "{setup}" >/dev/null && env -0'], env=env,
                         capture_output=True, check=True).stdout
    return dict(item.split("=", 1) for item in out.decode().split("\0") if "=" in item)


DISCOVERY_RANGES = {"localhost": "LOCALHOST", "subnet": "SUBNET"}


def graph_environment(domain_id: int | None = None, discovery: str = "localhost") -> dict[str, str]:
    """The children's environment: the workspace sourced, `domain_id` (if given) as ROS_DOMAIN_ID,
    discovery on this machine only unless `discovery` is 'subnet', and Fast DDS unless an RMW is
    chosen. Raises FileNotFoundError when the packages are not built."""
    env = sourced_environment()
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = DISCOVERY_RANGES[discovery]
    env.pop("ROS_LOCALHOST_ONLY", None)       # deprecated, and it conflicts with the discovery range
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    return env


# --- a ROS domain of the run's own ------------------------------------------------------------------

#: The RTPS well-known ports (PB + DG * domain + offsets d0..d3, participant gain PG): every port a
#: participant of `domain` binds is in [PB + DG * domain, PB + DG * (domain + 1)).
RTPS_PORT_BASE, RTPS_DOMAIN_GAIN = 7400, 250
DOMAIN_IDS = range(1, 102)          # 0 is everybody's default; above 101 the ports reach the ephemeral range
#: Linux's default ip_local_port_range, for a machine where it cannot be read
DEFAULT_EPHEMERAL_PORTS = range(32768, 61000)
_LOCK_DIR = Path(tempfile.gettempdir())


class DomainInUse(Exception):
    pass


def bound_udp_ports(tables=("/proc/net/udp", "/proc/net/udp6")) -> set[int]:
    """The local UDP ports bound on this machine (any user), from /proc/net/udp{,6}."""
    ports = set()
    for table in tables:
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local = line.split()[1]
            ports.add(int(local.rsplit(":", 1)[1], 16))
    return ports


def ephemeral_ports(path: str = "/proc/sys/net/ipv4/ip_local_port_range") -> range:
    """The ports the kernel gives a socket bound to port 0."""
    try:
        low, high = map(int, Path(path).read_text().split())
    except (OSError, ValueError):
        return DEFAULT_EPHEMERAL_PORTS
    return range(low, high + 1)


def domain_has_participants(domain: int, ports: set[int] | None = None, ephemeral: range | None = None) -> bool:
    """Whether a DDS participant of `domain` lives on this machine (it binds that domain's RTPS ports).
    Ports of the kernel's ephemeral range do not count: any socket may be given one (every Fast DDS
    participant sends from one), and the span of domain 101, 32650..32899, reaches into 32768.. (a free
    101 was refused now and then while another graph ran)."""
    low = RTPS_PORT_BASE + RTPS_DOMAIN_GAIN * domain
    ephemeral = ephemeral_ports() if ephemeral is None else ephemeral
    return any(low <= port < low + RTPS_DOMAIN_GAIN and port not in ephemeral
               for port in (bound_udp_ports() if ports is None else ports))


def _try_lock(domain: int):
    """The domain's lock file (`$TMPDIR/ros_domain_<id>.lock`, as tests/graph/rosgraph.py takes it), held, or
    None when another process holds it."""
    handle = open(_LOCK_DIR / f"ros_domain_{domain}.lock", "w")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        return None
    return handle


def claim_domain(requested: int | None, share: bool = False):
    """(domain id, its held lock file or None) for a run. Without `requested`: the first id, from a
    pid-dependent start, that no launcher holds and no participant uses. With it: that id, refused
    (DomainInUse) when a participant already uses it, unless `share`. The lock is released when
    the caller's process ends (or the file is closed)."""
    if requested is not None:
        if not share and domain_has_participants(requested):
            raise DomainInUse(f"ROS_DOMAIN_ID {requested} is in use by another graph on this machine "
                              f"(its RTPS ports are bound): pick another, or give --share-domain")
        return requested, _try_lock(requested)
    ports = bound_udp_ports()
    start_at = os.getpid() % len(DOMAIN_IDS)
    for i in range(len(DOMAIN_IDS)):
        domain = DOMAIN_IDS[(start_at + i) % len(DOMAIN_IDS)]
        if domain_has_participants(domain, ports):
            continue
        lock = _try_lock(domain)
        if lock is not None:
            return domain, lock
    raise DomainInUse(f"every ROS_DOMAIN_ID in {DOMAIN_IDS.start}..{DOMAIN_IDS.stop - 1} is in use on this machine")


def node_command(role: str, ros_args: list[str], env: dict[str, str]) -> list[str]:
    """The command line that starts one of the graph's nodes (`ros2 run` when the CLI is installed), or
    several composed in one container process when `role` joins them with '+'."""
    package, name, before = executable(role)
    if shutil.which("ros2", path=env.get("PATH")):
        return ["ros2", "run", package, name, *before, "--ros-args", *ros_args]
    path = find_executable(package, name, env)
    if path is None:
        raise FileNotFoundError(f"{package}/{name} not found in AMENT_PREFIX_PATH: run scripts/setup.sh")
    return [str(path), *before, "--ros-args", *ros_args]


@dataclass
class Child:
    role: str
    process: subprocess.Popen
    log_path: Path
    log: object = field(repr=False, default=None)

    @property
    def returncode(self) -> int | None:
        return self.process.poll()

    def signal(self, sig: int) -> None:
        try:
            os.killpg(self.process.pid, sig)
        except ProcessLookupError:
            pass


PR_SET_PDEATHSIG = 1


def _die_with_parent(parent: int):
    """A preexec_fn: the child gets SIGTERM when the thread that forked it dies (the launcher killed,
    even by SIGKILL), and ends at once if the launcher is already gone."""
    libc = ctypes.CDLL(None, use_errno=True)

    def preexec() -> None:
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        if os.getppid() != parent:
            os._exit(1)
    return preexec


def start(role: str, command: list[str], env: dict[str, str], log_dir: Path, *, pipe: bool = False) -> Child:
    """Start one process in its own group, its output in log_dir/<role>.log (or piped, for progress).
    Call from the main thread: the child is signalled when the thread that started it ends."""
    log_dir.mkdir(parents=True, exist_ok=True)
    log_path = log_dir / f"{role}.log"
    # appending: the progress reader (graph_runs.Progress) adds the piped stdout to the same file, and a
    # write at the child's own offset would overwrite its lines
    log = open(log_path, "a")
    log.truncate(0)
    process = subprocess.Popen(command, env=env, stdin=subprocess.DEVNULL,
                               stdout=subprocess.PIPE if pipe else log, stderr=subprocess.STDOUT if not pipe else log,
                               start_new_session=True, text=True, bufsize=1,
                               preexec_fn=_die_with_parent(os.getpid()))  # noqa: PLW1509 (only prctl, getppid)
    return Child(role, process, log_path, log)


def stop_all(children: list[Child], timeout: float = 10.0) -> None:
    """SIGINT every running child's group, wait, then SIGKILL what is left; no orphans, and no
    shared-memory segments left behind by a child that had to be killed (or died that way)."""
    for child in children:
        if child.returncode is None:
            child.signal(signal.SIGINT)
    deadline = time.monotonic() + timeout
    killed = False
    for child in children:
        remaining = max(0.0, deadline - time.monotonic())
        try:
            child.process.wait(remaining)
        except subprocess.TimeoutExpired:
            child.signal(signal.SIGKILL)
            try:
                child.process.wait(timeout)       # bounded too: a process in uninterruptible sleep stays
            except subprocess.TimeoutExpired:
                pass
        child.signal(signal.SIGKILL)          # anything the child itself left in its group
        killed = killed or child.process.returncode == -signal.SIGKILL
        if child.log is not None:
            child.log.close()
    if killed:
        remove_stale_shared_memory()


def last_lines(path: Path, count: int = 5, contains: str = "") -> list[str]:
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return []
    lines = [line for line in lines if contains in line and "RTPS_TRANSPORT_SHM" not in line]
    return lines[-count:]


def participant_segments(directory: Path = Path("/dev/shm")):
    """(lock file, segment) of each Fast DDS participant's shared-memory segment: a participant holds
    an flock on `fastrtps_<id>_el` while it lives. The shared port segments are not among them."""
    for lock_path in directory.glob("fastrtps_*_el"):
        segment = lock_path.with_name(lock_path.name[: -len("_el")])
        if not segment.name.startswith("fastrtps_port"):
            yield lock_path, segment


def remove_stale_shared_memory(directory: Path = Path("/dev/shm")) -> int:
    """Remove the Fast DDS shared-memory segments of participants whose process is gone; the count.

    A process killed with SIGKILL leaves its segment (about 0.5 MB) behind. Only segments whose lock
    nobody holds are removed, so live graphs (ours or anyone's) are not touched; the shared port
    segments are left to Fast DDS."""
    removed = 0
    for lock_path, segment in participant_segments(directory):
        try:
            fd = os.open(lock_path, os.O_RDWR)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            continue                           # its participant is alive
        else:
            segment.unlink(missing_ok=True)
            lock_path.unlink(missing_ok=True)
            removed += 1
        finally:
            os.close(fd)
    return removed
