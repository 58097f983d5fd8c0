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
- `raise_priority`: SCHED_FIFO for the plant's ticker thread, so that the kernel wakes it at its
  deadline ahead of everything else.
- `LoopThreads`: SCHED_FIFO one below the ticker for what a loop step waits on in a process of loop
  nodes, its executor thread and Fast DDS's receive threads, under a CPU budget. Not every thread (the
  hosted recorder's writer and Fast DDS's event thread stay ordinary), and the budget takes SCHED_FIFO
  back from a loop slower than its inputs, which would take every core and starve the recorder (tried
  here before the hand-over, without a budget: the bag stopped at step 1,014 of 10,000).
FTC_REALTIME_PRIORITY sets the ticker's SCHED_FIFO priority; 0 leaves the scheduling alone (for comparisons).
"""

from __future__ import annotations

import os
import re
import sys
import threading
import time

#: how long before its deadline the loop stops sleeping and polls the clock
SPIN_S = 100e-6
#: the interpreter's switch interval while a realtime loop runs (default 5 ms)
SWITCH_INTERVAL_S = 50e-6
#: SCHED_FIFO priority of the ticker thread: above ordinary threads, below the kernel's own (50)
DEFAULT_PRIORITY = 40
#: the nice value of a realtime loop process (ordinary processes: 0; test runs here: 10)
LOOP_NICE = -10
#: Fast DDS's threads that receive samples (shared memory, UDP, by port): a loop node's input waits for them
DDS_RECEIVE_THREAD = re.compile(r"dds\.(shm|udp)\.\d+")
#: the share of the machine's cores that the loop threads of all the graph's processes may take in
#: SCHED_FIFO; a process's part of it is its share of the graph's loop nodes
LOOP_THREADS_SHARE = 0.7
#: how often the loop threads' CPU is measured against their budget (long enough to average out the
#: start-up's discovery and a stall's catching up)
BUDGET_WINDOW_S = 2.0
#: the most of a core any process's loop threads may take in SCHED_FIFO: an executor thread near a whole
#: core never waits for its inputs, it is slower than they come
MAX_BUDGET = 0.9
#: back in SCHED_FIFO below this part of the budget (the same work in SCHED_OTHER takes the same CPU)
BACK_UNDER = 0.8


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


def _threads() -> list[tuple[int, str]]:
    """(native id, name) of this process's threads."""
    found = []
    for entry in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{entry}/comm") as f:
                found.append((int(entry), f.read().strip()))
        except OSError:                   # ended meanwhile
            pass
    return found


def thread_cpu_ns(thread_id: int, pid: int | str = "self") -> int:
    """CPU time a thread (of this process, or of `pid`) has run, in ns (0 once it has ended)."""
    try:
        with open(f"/proc/{pid}/task/{thread_id}/schedstat") as f:
            return int(f.read().split()[0])
    except (OSError, ValueError, IndexError):
        return 0


def fifo_priority(thread_id: int) -> int:
    """A thread's SCHED_FIFO priority; 0 for another class (or a thread that has ended)."""
    try:
        return os.sched_getparam(thread_id).sched_priority if os.sched_getscheduler(thread_id) == os.SCHED_FIFO else 0
    except OSError:
        return 0


class LoopThreads:
    """What a realtime loop step waits on in a process of loop nodes, in SCHED_FIFO one below the ticker:
    the executor's thread (the caller of `raise_to_fifo`) and Fast DDS's receive threads. Without it,
    a loop step that arrives from another process waits for these ordinary threads to get a core, and on
    a busy machine the command grows tens of steps old (plant-apart at 1 kHz diverged in 4 of 10 runs at
    load 2-6, docs/benchmarks.md).

    They sleep between their steps, so they leave the other threads their time, as long as the loop keeps
    up. A loop slower than its inputs would be busy without a pause, and in SCHED_FIFO it would starve the
    machine's ordinary threads (the recorder's writer first). So `check` measures their CPU: above
    `budget` cores over BUDGET_WINDOW_S they go back to SCHED_OTHER, and under BACK_UNDER of it they
    come back."""

    def __init__(self, ticker_priority: int, budget: float):
        self.priority = max(ticker_priority - 1, 1) if ticker_priority else 0
        self.budget = budget
        self.in_fifo = False
        self._cpu_seen: dict[int, int] = {}   # each loop thread's CPU ns at the last check
        self._checked = 0.0                   # time.monotonic() of the last check

    @staticmethod
    def budget_for(hosted_loop_nodes: int, graph_loop_nodes: int) -> float:
        """A process's part of LOOP_THREADS_SHARE of the machine (its share of the graph's loop nodes), at
        most MAX_BUDGET."""
        share = hosted_loop_nodes / max(graph_loop_nodes, hosted_loop_nodes, 1)
        return min(LOOP_THREADS_SHARE * (os.cpu_count() or 1) * share, MAX_BUDGET)

    def raise_to_fifo(self) -> str:
        """The caller's thread and the DDS receive threads in SCHED_FIFO; what they got, in words."""
        if not self.priority:
            return "loop threads SCHED_OTHER (FTC_REALTIME_PRIORITY=0)"
        self._watch([threading.get_native_id()] + [
            thread_id for thread_id, name in _threads() if DDS_RECEIVE_THREAD.fullmatch(name)])
        receivers = len(self._cpu_seen) - 1
        refused = self._set(os.SCHED_FIFO, self.priority)
        if refused:
            self._cpu_seen.clear()
            return f"loop threads SCHED_OTHER (SCHED_FIFO {self.priority} refused: {refused})"
        self._checked = time.monotonic()
        return (f"loop threads SCHED_FIFO {self.priority} (the executor and {receivers} DDS receive threads) "
                f"within {self.budget:.2f} of a core")

    def check(self) -> str | None:
        """At most every BUDGET_WINDOW_S: the threads out of or back into SCHED_FIFO as their CPU asks;
        what changed, in words, or None."""
        now = time.monotonic()
        if not self._cpu_seen or now - self._checked < BUDGET_WINDOW_S:
            return None
        elapsed, self._checked = now - self._checked, now
        if self.in_fifo:                      # threads started since by a loop thread inherit its class
            self._watch([thread_id for thread_id, _ in _threads()
                         if thread_id not in self._cpu_seen and fifo_priority(thread_id) == self.priority])
        used = 0
        for thread_id, seen in self._cpu_seen.items():
            cpu = thread_cpu_ns(thread_id)
            used += max(cpu - seen, 0)
            self._cpu_seen[thread_id] = cpu
        cores = used / 1e9 / elapsed
        if self.in_fifo and cores > self.budget:
            self._set(os.SCHED_OTHER, 0)
            return (f"loop threads back in SCHED_OTHER: they took {cores:.2f} of a core (budget {self.budget:.2f}); "
                    f"the loop is slower than its inputs")
        if not self.in_fifo and cores < BACK_UNDER * self.budget and not self._set(os.SCHED_FIFO, self.priority):
            return f"loop threads in SCHED_FIFO {self.priority} again ({cores:.2f} of a core)"
        return None

    def _watch(self, thread_ids: list[int]) -> None:
        for thread_id in thread_ids:
            self._cpu_seen[thread_id] = thread_cpu_ns(thread_id)

    def _set(self, policy: int, priority: int) -> str:
        """Every loop thread in `policy`; the refusal's reason, or "". Threads that have ended are dropped,
        and so are those that set a priority of their own (the plant's ticker, started by a loop thread)."""
        for thread_id in list(self._cpu_seen):
            if fifo_priority(thread_id) not in (0, self.priority):
                del self._cpu_seen[thread_id]
                continue
            try:
                os.sched_setscheduler(thread_id, policy, os.sched_param(priority))
            except ProcessLookupError:
                del self._cpu_seen[thread_id]
            except OSError as exc:
                return exc.strerror or str(exc)
        self.in_fifo = policy == os.SCHED_FIFO
        return ""
