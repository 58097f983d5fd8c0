"""Helpers for tests that start real ROS 2 processes: an isolated DDS domain per test and
process-group clean-up.

    env = ros_env(domain_id(60, 89))
    proc = start([exe, '--ros-args', ...], env, log=tmp_path / 'node.log')
    try: ...
    finally: stop(proc)

Each process is the leader of its own session (process group), so ``stop`` also ends whatever
it started. ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST keeps the graph on this machine; a domain id
from a range of your own keeps parallel tests (other files, other pytest workers) apart.
"""

from __future__ import annotations

import atexit
import fcntl
import itertools
import os
import signal
import subprocess
import tempfile
import time
from pathlib import Path
from typing import IO, Sequence

ROOT = Path(__file__).resolve().parents[2]
INSTALL = ROOT / "ros2_ws" / "install"

_counter = itertools.count()


_held: dict[int, IO] = {}       # domain id -> its lock file, kept open while this process lives
_handed_out: dict[int, int] = {}  # domain id -> when this process last gave it to a caller (a count)
_LOCK_DIR = Path(tempfile.gettempdir())


@atexit.register
def _release() -> None:
    for f in _held.values():
        f.close()
    _held.clear()


def domain_id(lo: int, hi: int) -> int:
    """A ROS_DOMAIN_ID in lo..hi (inclusive, within 1..101) that no other process using this
    helper holds: each id is claimed with an flock on ``$TMPDIR/ros_domain_<id>.lock`` until this
    process exits. Successive calls give different ids. A process claims at most a third of the
    range (at least 2 ids), then gives out again the one of its own it gave out longest ago (its
    earlier tests are over): one claiming the whole range left no id to another process testing at
    the same time (a pytest-xdist worker, another checkout's run), which then shared one."""
    span = hi - lo + 1
    first = (os.getpid() * 7 + next(_counter)) % span
    own = sorted(d for d in _held if lo <= d <= hi)
    if len(own) < max(2, span // 3):
        for i in range(span):
            d = lo + (first + i) % span
            if d in _held:
                continue
            f = open(_LOCK_DIR / f"ros_domain_{d}.lock", "w")
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                f.close()
                continue
            _held[d] = f
            _handed_out[d] = next(_counter)
            return d
    if own:
        d = min(own, key=_handed_out.__getitem__)     # the one given out longest ago
        _handed_out[d] = next(_counter)
        return d
    return lo + first   # every id held by others: share one (tests may then see each other)


def ros_env(domain: int, **extra: str) -> dict[str, str]:
    """os.environ with an isolated, localhost-only ROS graph and unbuffered Python output."""
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    env.pop("ROS_LOCALHOST_ONLY", None)   # deprecated; conflicts with the discovery range
    env.update(extra)
    return env


def executable(package: str, name: str) -> Path:
    """An installed node executable of the colcon workspace (ros2_ws/install/<pkg>/lib/<pkg>/)."""
    path = INSTALL / package / "lib" / package / name
    if not path.is_file():
        raise FileNotFoundError(f"{path} is not built: run scripts/setup.sh")
    return path


def start(cmd: Sequence[str | os.PathLike], env: dict[str, str], *,
          log: str | os.PathLike | None = None, stdout: int | IO | None = None,
          cwd: str | os.PathLike | None = None) -> subprocess.Popen:
    """Start ``cmd`` in a new session (its own process group). ``log``: a file taking stdout and
    stderr (the default: both go to /dev/null unless ``stdout`` is given)."""
    out: int | IO | None = stdout if stdout is not None else subprocess.DEVNULL
    err: int | IO | None = subprocess.STDOUT if stdout is not None else subprocess.DEVNULL
    handle = None
    if log is not None:
        handle = open(log, "wb")
        out, err = handle, subprocess.STDOUT
    try:
        return subprocess.Popen([str(c) for c in cmd], env=env, cwd=cwd, stdout=out, stderr=err,
                                stdin=subprocess.DEVNULL, start_new_session=True)
    finally:
        if handle is not None:
            handle.close()   # the child has its own descriptor


def signal_group(proc: subprocess.Popen, sig: int) -> None:
    """Send ``sig`` to the process group led by ``proc`` (no error if it is gone)."""
    try:
        os.killpg(proc.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def stop(*procs: subprocess.Popen, timeout: float = 3.0) -> None:
    """SIGINT each process group, then SIGKILL whatever is left after ``timeout`` seconds; reap."""
    for p in procs:
        if p.poll() is None:
            signal_group(p, signal.SIGINT)
    deadline = time.monotonic() + timeout
    for p in procs:
        try:
            p.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
        signal_group(p, signal.SIGKILL)   # also any child left behind in the group
        try:
            p.wait(2.0)
        except subprocess.TimeoutExpired:
            pass


def wait_for_line(path: str | os.PathLike, text: str, timeout: float,
                  proc: subprocess.Popen | None = None) -> bool:
    """Poll a log file until a line containing ``text`` appears (False on timeout or if ``proc``
    exits first)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if text in Path(path).read_text(errors="replace"):
                return True
        except FileNotFoundError:
            pass
        if proc is not None and proc.poll() is not None:
            return text in Path(path).read_text(errors="replace") if Path(path).exists() else False
        time.sleep(0.05)
    return False
