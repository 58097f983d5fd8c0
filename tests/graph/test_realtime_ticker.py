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
