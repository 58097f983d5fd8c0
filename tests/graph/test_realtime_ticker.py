"""The realtime plant's waiting and scheduling (ftc_common.realtime): deadlines are never left early, the
priority asked for in FTC_REALTIME_PRIORITY is checked, and what the machine grants is reported as it is.
No speed is asserted here (bench/bench_graph.py prints the late-step figures)."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import pytest
from conftest import CONFIG
from rosgraph import executable, ros_env

from ftc_common import realtime


def test_sleep_until_never_returns_before_the_deadline():
    deadline = time.monotonic()
    for _ in range(50):
        deadline += 0.0005
        realtime.sleep_until(deadline)
        assert time.monotonic() >= deadline


@pytest.mark.parametrize("text, expected", [("", realtime.DEFAULT_PRIORITY), ("0", 0), (" 55 ", 55), ("99", 99)])
def test_requested_priority_reads_the_environment(monkeypatch, text, expected):
    monkeypatch.setenv("FTC_REALTIME_PRIORITY", text)
    assert realtime.requested_priority() == expected


@pytest.mark.parametrize("text", ["100", "-1", "high", "4.5"])
def test_requested_priority_refuses_a_value_out_of_range(monkeypatch, text):
    monkeypatch.setenv("FTC_REALTIME_PRIORITY", text)
    with pytest.raises(ValueError, match="FTC_REALTIME_PRIORITY"):
        realtime.requested_priority()


def in_a_thread(function, *args):
    """function(*args) and the thread's scheduling policy afterwards, in a thread of its own (the test
    process keeps its own scheduling)."""
    result = {}

    def body():
        result["said"] = function(*args)
        result["policy"] = os.sched_getscheduler(0)

    thread = threading.Thread(target=body)
    thread.start()
    thread.join()
    return result["said"], result["policy"]


def test_raise_priority_says_what_the_thread_got():
    said, policy = in_a_thread(realtime.raise_priority, 7)
    if policy == os.SCHED_FIFO:
        assert said == "SCHED_FIFO 7"
    else:
        assert said.startswith("SCHED_OTHER (SCHED_FIFO 7 refused: ")


def test_raise_priority_zero_leaves_the_thread_alone():
    said, policy = in_a_thread(realtime.raise_priority, 0)
    assert (said, policy) == ("SCHED_OTHER", os.SCHED_OTHER)


def test_prioritize_process_sets_every_thread_or_says_why_not():
    """In a child process, with a second thread already running: both threads get the loop's nice value
    (or the answer names the refusal), and a thread started afterwards inherits it."""
    code = """
import os, threading
from ftc_common import realtime
stop = threading.Event()
early = threading.Thread(target=stop.wait); early.start()
said = realtime.prioritize_process(40)
late = []
t = threading.Thread(target=lambda: late.append(os.getpriority(os.PRIO_PROCESS, threading.get_native_id()))); t.start(); t.join()
print(said, os.getpriority(os.PRIO_PROCESS, 0), os.getpriority(os.PRIO_PROCESS, early.native_id), late[0])
stop.set()
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60).stdout.split()
    if out[:2] == ["nice", str(realtime.LOOP_NICE)]:
        assert out[2:] == [str(realtime.LOOP_NICE)] * 3
    else:
        assert "refused" in " ".join(out)


def test_a_bad_priority_in_the_environment_is_one_line_and_exit_2(tmp_path):
    env = ros_env(45, FTC_REALTIME_PRIORITY="urgent")
    proc = subprocess.run([executable("ftc_plant_sim", "plant_sim_node"), "--ros-args", "--params-file",
                           str(CONFIG / "practical.yaml")], env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "PlantSimNode: error: FTC_REALTIME_PRIORITY='urgent': expected an integer from 0 (none) to 99"]


LOOP_THREADS_CHILD = """
import os, threading, time
from ftc_common import realtime
realtime.BUDGET_WINDOW_S = 0.2
def policy(thread_id=0):
    return "FIFO" if os.sched_getscheduler(thread_id) == os.SCHED_FIFO else "OTHER"
loop = realtime.LoopThreads(40, budget=0.05)
print("raised:", loop.raise_to_fifo())
if loop.in_fifo:
    ticker_ready, stop = threading.Event(), threading.Event()
    def ticker():                     # started by a loop thread, sets its own priority like the plant's ticker
        realtime.raise_priority(40)
        ticker_ready.set()
        stop.wait()
    worker = threading.Thread(target=stop.wait)       # inherits the loop threads' class
    worker.start()
    started = threading.Thread(target=ticker)
    started.start()
    ticker_ready.wait()
    time.sleep(0.25)
    print("idle:", loop.check(), policy(), policy(worker.native_id))
    end = time.monotonic() + 0.25
    while time.monotonic() < end:     # busy: a loop slower than its inputs
        pass
    print("busy:", loop.check(), policy(), policy(worker.native_id), os.sched_getparam(started.native_id).sched_priority)
    time.sleep(0.25)
    print("rested:", loop.check(), policy(), policy(worker.native_id))
    stop.set()
"""


def test_loop_threads_leave_sched_fifo_while_busy_and_come_back_once_idle():
    """LoopThreads in a child process with a tiny budget: SCHED_FIFO one below the ticker for the calling
    thread and the threads it starts, SCHED_OTHER while they take more than the budget, SCHED_FIFO again
    once they rest; a thread that chose its own priority (the ticker) keeps it. Without the privilege,
    the refusal is said and nothing changes."""
    out = subprocess.run([sys.executable, "-c", LOOP_THREADS_CHILD], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    lines = dict(line.split(": ", 1) for line in out.stdout.splitlines())
    if "refused" in lines["raised"]:
        assert lines["raised"].startswith("loop threads SCHED_OTHER (SCHED_FIFO 39 refused: ") and len(lines) == 1
        return
    assert lines["raised"].startswith("loop threads SCHED_FIFO 39 (the executor and 0 DDS receive threads)"), lines
    assert lines["idle"] == "None FIFO FIFO", lines
    assert lines["busy"].startswith("loop threads back in SCHED_OTHER: they took "), lines
    assert lines["busy"].endswith(" OTHER OTHER 40"), lines
    assert lines["rested"].startswith("loop threads in SCHED_FIFO 39 again (") and lines["rested"].endswith(" FIFO FIFO"), lines


def test_loop_threads_budget_is_the_process_share_of_the_graph_at_most_most_of_a_core():
    cores = os.cpu_count() or 1
    assert realtime.LoopThreads.budget_for(1, 4) == min(realtime.LOOP_THREADS_SHARE * cores / 4, realtime.MAX_BUDGET)
    assert realtime.LoopThreads.budget_for(4, 4) == min(realtime.LOOP_THREADS_SHARE * cores, realtime.MAX_BUDGET)
    assert realtime.LoopThreads.budget_for(2, 0) == min(realtime.LOOP_THREADS_SHARE * cores, realtime.MAX_BUDGET)
    assert realtime.LoopThreads(0, 0.5).raise_to_fifo() == "loop threads SCHED_OTHER (FTC_REALTIME_PRIORITY=0)"
