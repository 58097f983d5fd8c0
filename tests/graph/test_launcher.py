"""ftc-launch and its processes: signals, a node that fails to start or diverges, SIGKILL of a node or of
the recorder, and the shared-memory segments of killed processes."""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import CONFIG, console_script
from hardening import NODES, kill_pids, launcher, level_of, processes_mentioning, wait_until_recorded, write_params
from rosgraph import stop, wait_for_line

from ftc_bringup.processes import participant_segments, remove_stale_shared_memory
from ftc_core.graph import topics
from ftc_core.graph.roles import RECORDER_READY
from ftc_core.recording.codec import deserialize
from ftc_core.recording.reader import BagReader


@pytest.mark.parametrize("signals, when, layout", [
    ((signal.SIGINT,), "running", "separate"),
    ((signal.SIGTERM,), "running", "separate"),
    ((signal.SIGTERM, signal.SIGINT), "running", "separate"),      # a second signal while it cleans up
    ((signal.SIGINT,), "starting", "separate"),                     # while the processes are being started
    ((signal.SIGTERM,), "running", "one"),                          # the recorder hosted with the four
], ids=["SIGINT", "SIGTERM", "SIGTERM+SIGINT", "SIGINT-at-start", "SIGTERM-recorder-hosted"])
def test_launcher_signal_stops_everything_and_finalizes_the_bag(signals, when, layout, tmp_path, domain):
    params = write_params(tmp_path / "long.yaml", duration=30.0)
    out = tmp_path / f"run_{os.getpid()}_{signals[0]}"
    proc = launcher(tmp_path, params, out, domain, None, "--processes", layout)
    try:
        if when == "running":
            wait_until_recorded(out, 1e-9, proc)          # past t = 0
        else:
            # the recorder has its bag open: from that line on the launcher starts the nodes
            assert wait_for_line(out / "logs" / "ftc" / "recorder.log", f"recorder: {RECORDER_READY} ", 60, proc)
        for sig in signals:
            os.kill(proc.pid, sig)
            time.sleep(0.05)
        assert proc.wait(30) == 130
        output = (tmp_path / f"{out.name}.log").read_text()
        assert "stopped every node; the bags so far are kept" in output, output
        assert processes_mentioning(str(out)) == []                             # no orphans
        reader = BagReader(out / "ftc")
        assert not reader.truncated
        assert reader.metadata["ftc_ros_recorder"]["ended_by"] == "SIGINT"
        marked = reader.completeness
        assert not marked.complete and marked.ended == "interrupted (SIGINT)" and marked.expected == 30000
        if when == "running":
            assert reader.counts[topics.COMMAND] > 0 and 0 < marked.recorded < 30000
    finally:
        kill_pids(processes_mentioning(str(out)))
        stop(proc)


def fake_prefix(tmp_path: Path, role: str, script: str) -> Path:
    """An ament prefix, put first on AMENT_PREFIX_PATH, whose `role` executable is `script`."""
    package = f"ftc_{role}"
    prefix = tmp_path / "fake_prefix"
    marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / package
    marker.parent.mkdir(parents=True)
    marker.write_text("")
    exe = prefix / "lib" / package / f"{role}_node"
    exe.parent.mkdir(parents=True)
    exe.write_text(script)
    exe.chmod(0o755)
    return prefix


def test_launcher_stops_the_rest_when_a_node_fails_to_start(tmp_path, domain):
    # the diagnoser executable refuses its command line (as with a bad -p override): exit 2 at start-up
    prefix = fake_prefix(tmp_path, "diagnoser", f'#!/bin/sh\nexec {NODES["diagnoser"]} "$@" -p bogus_key:=1.0\n')
    env = dict(os.environ, AMENT_PREFIX_PATH=f"{prefix}:{os.environ['AMENT_PREFIX_PATH']}")
    params = write_params(tmp_path / "short.yaml", duration=5.0)
    out = tmp_path / f"failed_{os.getpid()}"
    proc = launcher(tmp_path, params, out, domain, env)
    try:
        assert proc.wait(90) == 4
        output = (tmp_path / f"{out.name}.log").read_text()
        assert "diagnoser exited with code 2" in output and "parameter 'bogus_key': unknown key" in output, output
        assert "ftc-launch: run failed: diagnoser exited with code 2" in output
        assert "Traceback" not in output
        assert processes_mentioning(str(out)) == []
    finally:
        kill_pids(processes_mentioning(str(out)))
        stop(proc)


def test_launcher_second_signal_does_not_leave_a_hung_node_behind(tmp_path, domain):
    # a controller that hangs at start-up and ignores SIGINT and SIGTERM: the launcher must escalate to
    # SIGKILL even when a second Ctrl-C arrives while it waits for the node to stop
    prefix = fake_prefix(tmp_path, "controller", "#!/bin/sh\ntrap '' INT TERM\nwhile :; do sleep 0.2; done\n")
    env = dict(os.environ, AMENT_PREFIX_PATH=f"{prefix}:{os.environ['AMENT_PREFIX_PATH']}")
    params = write_params(tmp_path / "short.yaml", duration=5.0)
    out = tmp_path / f"hung_{os.getpid()}"
    proc = launcher(tmp_path, params, out, domain, env)
    try:
        deadline = time.monotonic() + 30
        while not any("fake_prefix/lib/ftc_controller" in c for _, c in processes_mentioning(str(out))):
            assert time.monotonic() < deadline and proc.poll() is None, "the hung controller did not start"
            time.sleep(0.1)
        time.sleep(1.0)
        os.kill(proc.pid, signal.SIGINT)
        time.sleep(0.5)
        os.kill(proc.pid, signal.SIGINT)             # while the launcher waits for the controller to stop
        assert proc.wait(40) == 130
        assert processes_mentioning(str(out)) == []
        assert BagReader(out / "ftc").metadata["ftc_ros_recorder"]["ended_by"] == "SIGINT"
    finally:
        kill_pids(processes_mentioning(str(out)))
        stop(proc)


# --- 3. divergence -----------------------------------------------------------------------------------

def test_divergence_through_the_launcher_keeps_the_bag_with_the_error(tmp_path, domain):
    path = tmp_path / "paper.yaml"
    path.write_text((CONFIG / "paper.yaml").read_text())
    out = tmp_path / f"paper_{os.getpid()}"
    proc = subprocess.run([console_script("ftc-launch"), "--params", path, "--out", out, "--duration", "2",
                           "--domain-id", str(domain), "--quiet", "--no-figures"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 3, proc.stdout + proc.stderr
    line = next(l for l in proc.stderr.splitlines() if l.startswith("ftc-launch: run failed"))
    assert "controller exited with code 3" in line and "diverged at t = 0 s (step 0): command u" in line, line
    assert "Traceback" not in proc.stdout + proc.stderr and "nan" not in proc.stdout.lower()
    assert processes_mentioning(str(out)) == []
    reader = BagReader(out / "ftc")                                 # kept, finalized, readable
    assert not reader.truncated and reader.metadata["ftc_ros_recorder"]["ended_by"] == "SIGINT"
    errors = []
    for _, _, data in reader.messages([topics.DIAGNOSTICS]):
        for s in deserialize("diagnostic_msgs/msg/DiagnosticArray", data).status:
            if s.name == "controller" and level_of(s) == "ERROR":
                errors.append(s.message)
    assert errors and errors[-1].startswith("diverged at t = 0 s (step 0): command u = "), errors
    # the controller published no command for the diverged step, and nothing non-finite anywhere
    assert reader.counts.get(topics.COMMAND, 0) == 0
    for topic in topics.LOOP_TOPICS:
        if reader.counts.get(topic):
            _, _, position, _, effort = reader.joint_states(topic)
            assert np.isfinite(position).all() and (effort.size == 0 or np.isfinite(effort).all()), topic



def run_with_the_recorder_signalled(tmp_path, params, out, domain, signum, recorded_s, exit_within, *options) -> str:
    """ftc-launch with `options`; `signum` to its recorder once it has recorded `recorded_s` of the run; the
    launcher's output, once it has exited 4 within `exit_within` s leaving no process of the run behind."""
    proc = launcher(tmp_path, params, out, domain, None, *options)
    try:
        wait_until_recorded(out, recorded_s, proc)
        (recorder,) = [pid for pid, cmd in processes_mentioning(str(out)) if "recorder_node" in cmd]
        os.kill(recorder, signum)
        assert proc.wait(exit_within) == 4
        output = (tmp_path / f"{out.name}.log").read_text()
        assert processes_mentioning(str(out)) == []
        return output
    finally:
        kill_pids(processes_mentioning(str(out)))
        stop(proc)


def test_sigkill_of_the_recorder_leaves_a_readable_truncated_bag(tmp_path, domain):
    params = write_params(tmp_path / "long.yaml", duration=30.0)
    out = tmp_path / f"reckill_{os.getpid()}"
    output = run_with_the_recorder_signalled(tmp_path, params, out, domain, signal.SIGKILL, 1.0, 60)
    assert "recorder failed (code -9 (SIGKILL))" in output, output
    with pytest.warns(UserWarning, match="unfinished MCAP file"):
        reader = BagReader(out / "ftc")
    assert reader.truncated and reader.counts[topics.COMMAND] > 500
    assert "ftc_ros_recorder" not in reader.metadata and "ftc_ros" in reader.metadata
    tune = subprocess.run([console_script("ftc-tune"), str(out / "ftc"), "--out", str(tmp_path / "tune")],
                          capture_output=True, text=True, timeout=120)
    # no completion mark: refused by name, with the steps it has of the steps expected
    assert tune.returncode == 2 and tune.stderr.count("\n") == 1, tune.stderr
    assert f"{reader.path}: incomplete run" in tune.stderr and "of 30,000 steps" in tune.stderr
    assert "no completion mark" in tune.stderr
    assert "unfinished MCAP file" in output


def test_a_recorder_that_does_not_close_its_bag_when_stopped_fails_the_run(tmp_path, domain):
    """The recorder stops responding (SIGSTOP, as a starved or hung process would) while a realtime run goes
    on to its end: the launcher waits for the last step, stops it, has to kill it, and says the bag is
    unfinished with exit 4, not 0. (A recorder starved of CPU once left such a bag under an exit 0.)"""
    # 5 s: a shorter run could end, on a loaded machine, before the recorder's progress line came out
    params = write_params(tmp_path / "short.yaml", dt=0.005, duration=5.0)
    out = tmp_path / f"recstop_{os.getpid()}"
    output = run_with_the_recorder_signalled(tmp_path, params, out, domain, signal.SIGSTOP, 0.5, 120,
                                             "--mode", "realtime", "--processes", "separate")
    assert "the recorder did not close its bag when stopped and was killed: the bag is unfinished" in output, output
    with pytest.warns(UserWarning, match="unfinished MCAP file"):
        reader = BagReader(out / "ftc")
    assert reader.truncated


def shared_memory_locked_by(pid: int) -> list[Path]:
    """The Fast DDS participant segments (and their lock files) of a live process, from /proc/locks."""
    inodes = {int(f.split()[5].rsplit(":", 1)[1]) for f in Path("/proc/locks").read_text().splitlines()
              if f.split()[1] == "FLOCK" and f.split()[4] == str(pid)}
    found = []
    for lock, segment in participant_segments():
        try:
            if lock.stat().st_ino in inodes:
                found += [lock, segment]
        except FileNotFoundError:
            continue
    return found


@pytest.mark.parametrize("recorder", ["apart", "hosted"])
def test_a_recorder_that_cannot_open_its_bag_fails_the_run_in_one_line(recorder, tmp_path, domain):
    """The bag's path is taken (a file where its directory goes): the recorder refuses it before the loop
    starts, apart or hosted in the process of the four, and the run ends with one line saying so."""
    from ftc_bringup.launcher import run_graph
    from ftc_bringup.processes import graph_environment
    from ftc_core.scheme.parameter_set import load_parameter_file

    out = tmp_path / "run"
    out.mkdir()
    (out / "ftc").write_text("in the way")
    params = load_parameter_file(CONFIG / "practical.yaml").with_overrides(duration=1.0)
    outcome = run_graph(params, label="ftc", out=out, env=graph_environment(domain), show_progress=False,
                        layout="one", recorder=recorder)
    where = " (hosted in recorder+observer+diagnoser+controller+plant_sim)" if recorder == "hosted" else ""
    assert outcome["returncode"] == 4, outcome
    assert outcome["reason"].startswith(f"recorder{where} exited with code 2: recorder: bad parameter output: "), outcome
    assert "\n" not in outcome["reason"] and "exists" in outcome["reason"], outcome
    assert processes_mentioning(str(out)) == []
    assert (out / "ftc").read_text() == "in the way"


def test_stale_shared_memory_segments_are_removed_and_live_ones_kept(tmp_path):
    for name in ("fastrtps_00000000000000aa", "fastrtps_00000000000000bb", "fastrtps_port7000"):
        (tmp_path / name).write_bytes(b"\0" * 64)
        (tmp_path / f"{name}_el").touch()
    live = os.open(tmp_path / "fastrtps_00000000000000bb_el", os.O_RDWR)
    fcntl.flock(live, fcntl.LOCK_EX)                   # as a running participant holds it
    try:
        assert remove_stale_shared_memory(tmp_path) == 1
    finally:
        os.close(live)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "fastrtps_00000000000000bb", "fastrtps_00000000000000bb_el", "fastrtps_port7000", "fastrtps_port7000_el"]


@pytest.mark.parametrize("role", ["observer", "plant_sim"])
def test_launcher_stops_the_run_when_a_node_is_killed(role, tmp_path, domain):
    params = write_params(tmp_path / "long.yaml", duration=30.0)
    out = tmp_path / f"nodekill_{os.getpid()}"
    proc = launcher(tmp_path, params, out, domain)
    try:
        wait_until_recorded(out, 0.5, proc)
        (pid,) = [pid for pid, cmd in processes_mentioning(str(out)) if f"{role}_node" in cmd]
        segments = shared_memory_locked_by(pid)
        assert segments, "the node's shared-memory segment was not found"
        os.kill(pid, signal.SIGKILL)
        assert proc.wait(60) == 4
        output = (tmp_path / f"{out.name}.log").read_text()
        assert f"ftc-launch: run failed: {role} exited with code -9 (SIGKILL)" in output, output
        assert processes_mentioning(str(out)) == []
        assert not any(p.exists() for p in segments), segments      # the launcher removed what it left
    finally:
        kill_pids(processes_mentioning(str(out)))
        stop(proc)
    reader = BagReader(out / "ftc")                 # the recorder was stopped cleanly: finalized
    assert not reader.truncated and reader.counts[topics.COMMAND] > 0




def test_a_node_stuck_in_teardown_after_a_recorded_run_is_killed_and_the_run_counted_complete(tmp_path, domain):
    """The plant finishes its scenario and then hangs, deaf to SIGINT and SIGTERM (as one spinning in its DDS
    participant's teardown did for minutes): ftc-launch kills it a bounded time after the recorder finished
    the bag, counts the run as complete (exit 0, summary read back) and says which process stalled. The hang
    is a real process: the plant's executable, found first on AMENT_PREFIX_PATH, is a wrapper that runs the
    real plant, then ignores both signals and sleeps."""
    from ftc_bringup.graph_runs import TEARDOWN_S
    from ftc_bringup.processes import find_executable
    real = find_executable("ftc_plant_sim", "plant_sim_node", dict(os.environ))
    assert real is not None
    prefix = tmp_path / "stuck_prefix"
    (prefix / "share" / "ament_index" / "resource_index" / "packages").mkdir(parents=True)
    (prefix / "share" / "ament_index" / "resource_index" / "packages" / "ftc_plant_sim").touch()
    wrapper = prefix / "lib" / "ftc_plant_sim" / "plant_sim_node"
    wrapper.parent.mkdir(parents=True)
    wrapper.write_text(f'#!/bin/sh\n"{real}" "$@"\ntrap "" INT TERM\necho "work done; stuck in teardown"\n'
                       'while :; do sleep 1; done\n')
    wrapper.chmod(0o755)
    env = dict(os.environ, AMENT_PREFIX_PATH=f"{prefix}{os.pathsep}{os.environ['AMENT_PREFIX_PATH']}")
    params = write_params(tmp_path / "short.yaml", duration=1.0)
    out = tmp_path / "run"
    proc = launcher(tmp_path, params, out, domain, env)
    try:
        code = proc.wait(timeout=240)
    finally:
        stop(proc)
    log = (tmp_path / "run.log").read_text()
    assert code == 0, log
    assert "stuck in teardown" in (out / "logs" / "ftc" / "plant_sim.log").read_text()
    assert (f"plant_sim did not exit within {TEARDOWN_S:g} s after it (stuck in its teardown): killed; "
            "the run is complete") in log, log
    assert "read back 1000 steps" in log, log
    assert BagReader(out / "ftc").completeness.complete
    assert not processes_mentioning(str(wrapper)), "the stuck wrapper is still running"


def test_a_time_limit_that_runs_out_while_a_child_starts_is_raised_once_the_child_is_listed(monkeypatch):
    """The limit's SIGALRM while a child is being started: raised then, within the fork's handlers, the
    exception would be printed and dropped (a replay once ran to its end past its --timeout so). It is held
    back until the child is in the list that is stopped, then raised."""
    from ftc_bringup import graph_runs

    def start_as_the_time_runs_out(*_args, **_kwargs):
        graph_runs._time_is_up(signal.SIGALRM, None)
        return "the child"

    monkeypatch.setattr(graph_runs, "start", start_as_the_time_runs_out)
    children = []
    disarm = graph_runs.fail_after(600)
    try:
        with pytest.raises(graph_runs.TimedOut):
            graph_runs._start_child(children, "observer")
        assert children == ["the child"]
    finally:
        disarm()


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")     # the dropped one, on purpose
def test_a_time_limit_whose_exception_was_dropped_is_raised_at_the_next_check():
    """Raised where Python drops exceptions (here a finalizer), the TimedOut is lost, but the run's loop
    checks the limit again and raises it; once the limit is taken back, nothing is raised."""
    from ftc_bringup import graph_runs

    class Finalized:
        def __del__(self):
            graph_runs._time_is_up(signal.SIGALRM, None)

    disarm = graph_runs.fail_after(600)
    try:
        Finalized()                           # collected at once: its exception is printed and dropped
        with pytest.raises(graph_runs.TimedOut):
            graph_runs._check_timed_out()
    finally:
        disarm()
    graph_runs._check_timed_out()
