"""What a wall-clock loop thread needs to keep a 1 kHz period in Python: deadlines met to tens of
microseconds, the interpreter lock handed over quickly, and a real-time scheduling class where the
machine allows it.

- `sleep_until`: time.sleep wakes up to tens of microseconds late (more on a loaded machine); sleeping
  to SPIN_S before the deadline and then polling the clock meets it. The poll yields the interpreter
  lock at every turn (time.sleep(0)), so the other threads of the process keep running meanwhile.
- `hand_over_quickly`: a thread waking for its deadline waits for the interpreter lock until the thread
  holding it reaches the switch interval, 5 ms by default: five periods at 1 kHz.
- `prioritize_process`: a process that runs realtime loop nodes gets a larger share of the cores
  than the machine's ordinary work (nice LOOP_NICE, every thread: Linux keeps the nice value per
  thread), so that neither its executor nor its DDS threads wait behind other processes.
- `raise_priority`: SCHED_FIFO for the plant's ticker thread alone, so that the kernel wakes it at its
  deadline ahead of everything else. Not the whole process: tried here with every thread of the loop
  processes in SCHED_FIFO, the recorder stopped getting any time and the loop itself fell to a quarter
  of real time; the ticker sleeps most of each period and cannot starve anything that way.
FTC_REALTIME_PRIORITY sets the ticker's SCHED_FIFO priority; 0 leaves the scheduling alone (for comparisons).
"""

from __future__ import annotations

import os
import sys
import time

#: how long before its deadline the loop stops sleeping and polls the clock
SPIN_S = 100e-6
#: the interpreter's switch interval while a realtime loop runs (default 5 ms)
SWITCH_INTERVAL_S = 50e-6
#: SCHED_FIFO priority of the ticker thread: above ordinary threads, below the kernel's own (50)
DEFAULT_PRIORITY = 40
#: the nice value of a realtime loop process (ordinary processes: 0; test runs here: 10)
LOOP_NICE = -10


def sleep_until(deadline: float, spin: float = SPIN_S) -> None:
    """Return at `deadline` (time.monotonic()) or just after it; at once if it has passed."""
    delay = deadline - time.monotonic() - spin
    if delay > 0:
        time.sleep(delay)
    while time.monotonic() < deadline:
        time.sleep(0)                 # releases the interpreter lock for the other threads


def hand_over_quickly() -> None:
    """A short switch interval for the whole process (it is per interpreter)."""
    sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL_S))


def requested_priority() -> int:
    """FTC_REALTIME_PRIORITY (0: none), else DEFAULT_PRIORITY; ValueError for a value out of 0..99."""
    text = os.environ.get("FTC_REALTIME_PRIORITY", "").strip()
    if not text:
        return DEFAULT_PRIORITY
    if not text.isdigit() or not 0 <= int(text) <= 99:
        raise ValueError(f"FTC_REALTIME_PRIORITY={text!r}: expected an integer from 0 (none) to 99")
    return int(text)


def prioritize_process(priority: int) -> str:
    """Every thread of this process at nice LOOP_NICE (threads started later inherit it); in words."""
    if priority == 0:
        return "nice unchanged (FTC_REALTIME_PRIORITY=0)"
    try:
        for thread_id in os.listdir("/proc/self/task"):
            os.setpriority(os.PRIO_PROCESS, int(thread_id), LOOP_NICE)
    except OSError as exc:
        return f"nice {os.getpriority(os.PRIO_PROCESS, 0)} (nice {LOOP_NICE} refused: {exc.strerror})"
    return f"nice {LOOP_NICE}"


def raise_priority(priority: int) -> str:
    """The calling thread in SCHED_FIFO at `priority` (0: left alone); what it runs in, in words."""
    if priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))   # 0: this thread (Linux)
        except (OSError, AttributeError) as exc:
            reason = exc.strerror if isinstance(exc, OSError) else "not supported here"
            return f"{scheduling()} (SCHED_FIFO {priority} refused: {reason})"
    return scheduling()


def scheduling() -> str:
    """The calling thread's scheduling class, in words."""
    try:
        policy = os.sched_getscheduler(0)
    except (OSError, AttributeError):
        return "unknown"
    if policy == os.SCHED_FIFO:
        return f"SCHED_FIFO {os.sched_getparam(0).sched_priority}"
    return "SCHED_OTHER"
