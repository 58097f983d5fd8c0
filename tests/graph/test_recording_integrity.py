"""Recordings that are complete or say they are not (issue 12, items 3 and 4), against real processes and real
files: Ctrl-C during ftc-montecarlo, SIGKILL of ftc-launch, a damaged chunk, a full disk; and tools' outputs
that appear only when complete, never over an existing one."""

from __future__ import annotations

import contextlib
import json
import os
import resource
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import CONFIG, console_script

from ftc_core.graph import topics as T
from ftc_core.scheme.parameter_set import load_parameter_file
from ftc_core.recording.aside import written_aside
from ftc_core.recording.completion import FINISHED, IncompleteRunError
from ftc_core.recording.reader import BagReader
from ftc_core.analysis.runs import LOOP, RunData, load_run, parameters_text, write_run_bag
from ftc_core.recording.bag_writer import BagWriter
from ftc_core.scheme.simulation import simulate

DT_NS = 1_000_000


def run_cli(name, *args, timeout=300, **kwargs):
    return subprocess.run([console_script(name), *map(str, args)], capture_output=True, text=True, timeout=timeout,
                          check=False, **kwargs)


def params_file(tmp_path: Path, duration: float, **plant) -> Path:
    params = load_parameter_file(CONFIG / "practical.yaml").with_overrides(duration=duration)
    if plant:
        params = params.with_overrides(node="plant_sim", **plant)
    path = tmp_path / f"practical_{duration:g}s.yaml"
    path.write_text(parameters_text(params))
    return path


def loop_stamps(path: Path) -> dict[str, np.ndarray]:
    """The stamps of each loop topic that can be read from a bag, quietly."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reader = BagReader(path)
        return {topic: stamps for topic, (stamps, _) in reader.topic_messages(LOOP).items()}


def step_stamps(path: Path) -> np.ndarray:
    """The plant-state stamps that can be read from a bag, quietly."""
    return loop_stamps(path)[T.PLANT_STATE]


def assert_every_written_step_readable(path: Path, recorded: int) -> None:
    """Steps 0, dt, ..., (recorded - 1) dt of the plant state, none missing; every other loop topic a
    gapless run of steps from 0 too; and every step that all of them hold is a step of the run read back.
    (Where the recording stopped, the last few steps may lack the topics downstream of the plant: the
    recorder takes each topic's messages from its own queue.)"""
    stamps = loop_stamps(path)
    np.testing.assert_array_equal(stamps[T.PLANT_STATE], np.arange(recorded) * DT_NS)
    for topic, topic_stamps in stamps.items():
        np.testing.assert_array_equal(topic_stamps, np.arange(len(topic_stamps)) * DT_NS, err_msg=topic)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run = load_run(path)
    assert run.steps == min(map(len, stamps.values())) > 0 and np.isfinite(run.x).all()


# --- the completion mark ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def short_run():
    params = load_parameter_file(CONFIG / "practical.yaml").with_overrides(duration=3.0)
    return RunData.from_sim(simulate(params, ftc=True), 0, params)


def test_a_finished_bag_is_marked_complete_and_appears_only_then(tmp_path, short_run):
    path = write_run_bag(tmp_path / "run.mcap", short_run)
    c = BagReader(path).completeness
    assert c.complete and c.marked and c.ended == FINISHED
    assert (c.expected, c.recorded, c.first_ns, c.last_ns) == (3000, 3000, 0, 2999 * DT_NS)
    assert c.describe(path) == ""
    assert not (tmp_path / "run.partial.mcap").exists()
    with pytest.raises(FileExistsError):                         # never over an existing bag
        write_run_bag(path, short_run)
    bag_dir = write_run_bag(tmp_path / "ftc", short_run)         # a bag directory, renamed whole
    assert bag_dir == tmp_path / "ftc" / "ftc_0.mcap" and BagReader(tmp_path / "ftc").completeness.complete
    assert not (tmp_path / "ftc.partial").exists()


def test_an_exception_while_writing_leaves_a_partial_bag_marked_with_its_steps(tmp_path, short_run, monkeypatch):
    stopped_at = 1234
    cut = short_run.select(slice(0, stopped_at))

    class Stop(Exception):
        pass

    from ftc_core.analysis import runs
    real = BagWriter.write_steps
    calls = [0]

    def failing(*args, **kwargs):   # a Ctrl-C of the tool, as it writes the second block of steps
        calls[0] += 1
        if calls[0] > 1:
            raise Stop
        return real(*args, **kwargs)

    monkeypatch.setattr(runs, "_BLOCK_STEPS", stopped_at)
    monkeypatch.setattr(BagWriter, "write_steps", failing)
    with pytest.raises(Stop):
        write_run_bag(tmp_path / "run.mcap", short_run)
    monkeypatch.undo()
    assert not (tmp_path / "run.mcap").exists()
    partial = tmp_path / "run.partial.mcap"
    reader = BagReader(partial)
    c = reader.completeness
    assert not c.complete and c.marked and c.ended == "interrupted (Stop)"
    assert (c.expected, c.recorded, c.first_ns, c.last_ns) == (3000, stopped_at, 0, (stopped_at - 1) * DT_NS)
    assert c.describe(partial).startswith(f"{partial}: incomplete run, {stopped_at:,} of 3,000 steps (t = 0.000-1.233 s)")
    with pytest.raises(IncompleteRunError, match="interrupted"):
        load_run(partial, allow_incomplete=False)
    with pytest.warns(UserWarning, match="incomplete run"):
        run = load_run(partial)
    np.testing.assert_array_equal(run.x, cut.x)                  # every step written before is there
    assert run.incomplete


def test_a_killed_writer_leaves_no_mark_and_the_expected_steps(tmp_path, short_run):
    path = write_run_bag(tmp_path / "run.mcap", short_run, chunk_size=1 << 14)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:len(data) // 2])
    with pytest.warns(UserWarning, match="unfinished"):
        reader = BagReader(cut)
    c = reader.completeness
    assert not c.complete and not c.marked and c.expected == 3000 and 0 < c.recorded < 3000
    assert "no completion mark" in c.describe(cut)
    assert_every_written_step_readable(cut, c.recorded)


def rewritten(source: Path, target: Path, keep) -> Path:
    """`source` written again as a finished MCAP file with the messages `keep(channel topic, log time)` takes
    and every metadata record as it was (its completion mark among them): what a tool that cuts a bag
    and copies its metadata leaves."""
    from mcap.reader import make_reader
    from mcap.writer import Writer
    with open(source, "rb") as f, open(target, "wb") as out:
        reader = make_reader(f)
        writer = Writer(out)
        writer.start(profile="ros2", library="test")
        summary = reader.get_summary()
        schema_ids = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
        channel_ids = {cid: writer.register_channel(c.topic, c.message_encoding, schema_ids[c.schema_id], c.metadata)
                       for cid, c in summary.channels.items()}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            if keep(channel.topic, message.log_time):
                writer.add_message(channel_ids[channel.id], message.log_time, message.data, message.publish_time)
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, record.metadata)
        writer.finish()
    return target


def test_a_mark_kept_on_a_cut_bag_is_checked_against_what_the_file_holds(tmp_path, short_run):
    """The second half of the steps removed, the completion mark kept: the reader checks the mark's steps,
    range and per-topic counts against the file, says which are wrong, and the tools refuse the bag."""
    path = write_run_bag(tmp_path / "run.mcap", short_run)
    assert BagReader(path).completeness.complete
    half = rewritten(path, tmp_path / "half.mcap", lambda topic, t: t < 1_500 * DT_NS)
    c = BagReader(half).completeness
    assert c.marked and not c.complete and c.recorded == 1500
    line = c.describe(half)
    assert line.startswith(f"{half}: incomplete run, 1,500 of 3,000 steps (t = 0.000-1.499 s)"), line
    assert "its completion mark does not match the file (steps: the mark says 3,000, the file holds 1,500; " \
           "range: the mark says t = 0.000-2.999 s, the file holds t = 0.000-1.499 s; " in line
    assert f"{T.MEASUREMENT}: the mark says 3,000 messages, the file holds 1,500" in line
    with pytest.raises(IncompleteRunError, match="does not match the file"):
        load_run(half, allow_incomplete=False)
    # one topic's messages thinned out, the steps all there: the per-topic counts say which topic
    thinned = rewritten(path, tmp_path / "thinned.mcap", lambda topic, t: topic != T.COMMAND or t % (2 * DT_NS) == 0)
    c = BagReader(thinned).completeness
    assert not c.complete and c.recorded == 3000
    assert c.contradictions == [f"{T.COMMAND}: the mark says 3,000 messages, the file holds 1,500"]
    proc = run_cli("ftc-tune", thinned, thinned, "--out", tmp_path / "tuning")
    assert proc.returncode == 2 and "does not match the file" in proc.stderr, proc.stderr
    assert not (tmp_path / "tuning").exists()


def test_written_aside_removes_a_failed_output_and_refuses_an_existing_one(tmp_path):
    target = tmp_path / "tuning.json"
    with pytest.raises(ZeroDivisionError), written_aside(target) as aside:
        aside.write_text("{")
        raise ZeroDivisionError
    assert list(tmp_path.iterdir()) == []
    with written_aside(target) as aside:
        aside.write_text("{}")
    assert target.read_text() == "{}"
    with pytest.raises(FileExistsError), written_aside(target):
        raise AssertionError("the block must not run")


# --- a damaged chunk ---------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def damaged_run(tmp_path_factory):
    """A run directory as ftc-report --simulate writes it, 4 KiB of random bytes written into the middle of
    its ftc bag. Fault-free, so that ftc-tune can set a threshold from it."""
    tmp = tmp_path_factory.mktemp("damaged")
    params = load_parameter_file(CONFIG / "practical.yaml").with_overrides(duration=5.0).with_overrides(
        node="plant_sim", fault_time=100.0).with_overrides(node="diagnoser", arm_time=1.0)
    run = RunData.from_sim(simulate(params, ftc=True), 0, params)
    run_dir = tmp / "run"
    write_run_bag(run_dir / "ftc", run, chunk_size=1 << 16)
    mcap = run_dir / "ftc" / "ftc_0.mcap"
    data = bytearray(mcap.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 4096] = np.random.default_rng(7).integers(0, 256, 4096, dtype=np.uint8).tobytes()
    mcap.write_bytes(bytes(data))
    return run_dir, mcap, run


def test_a_damaged_chunk_is_reported_with_the_steps_lost(damaged_run):
    _, mcap, run = damaged_run
    reader = BagReader(mcap)
    with pytest.warns(UserWarning, match="is damaged"):    # once, when the chunks are first read
        readable = reader.topic_messages([T.PLANT_STATE])[T.PLANT_STATE][0]
    assert len(reader.damaged) >= 1
    lost = np.setdiff1d(run.stamp_ns, readable)               # what the file held and no longer gives
    first, last = reader.damaged[0].first_step, reader.damaged[-1].last_step
    np.testing.assert_array_equal(lost, run.stamp_ns[first - 1:last])
    assert all(d.first_step is not None for d in reader.damaged)
    # the counts do not lie: what iteration gives, on every topic
    for topic in (T.CLOCK, T.PLANT_STATE, T.COMMAND):
        assert reader.counts[topic] == sum(1 for _ in reader.messages([topic])) == run.steps - lost.size
    c = reader.completeness
    assert not c.complete and c.marked and c.ended == FINISHED and c.steps_lost == lost.size
    with pytest.warns(UserWarning, match="is damaged"):    # found without a read too
        assert BagReader(mcap).counts[T.PLANT_STATE] == run.steps - lost.size
    line = c.describe(mcap)
    d = reader.damaged[0]
    assert f"chunk {d.index} of {d.chunks} of {mcap} is damaged" in line
    assert f"steps {first:,}-{d.last_step:,} lost" in line


def test_a_damaged_chunk_of_an_unfinished_file_is_skipped_and_the_rest_read(damaged_run, tmp_path):
    _, mcap, run = damaged_run
    data = mcap.read_bytes()
    cut = tmp_path / "cut.mcap"                                # no summary: read record by record
    cut.write_bytes(data[:len(data) * 3 // 4])
    with pytest.warns(UserWarning, match="unfinished"):
        reader = BagReader(cut)
    assert reader.truncated and len(reader.damaged) >= 1
    d = reader.damaged[0]
    readable = reader.topic_messages([T.PLANT_STATE])[T.PLANT_STATE][0]
    assert readable[-1] > d.end_ns                             # the chunks after the damaged one are read
    lost = np.setdiff1d(run.stamp_ns[:np.searchsorted(run.stamp_ns, readable[-1])], readable)
    np.testing.assert_array_equal(lost, run.stamp_ns[d.first_step - 1:reader.damaged[-1].last_step])
    line = reader.completeness.describe(cut)
    assert "no completion mark" in line and f"steps {d.first_step:,}-" in line


def test_report_and_tune_refuse_a_damaged_bag_by_name(damaged_run, tmp_path):
    run_dir, mcap, _ = damaged_run
    report = run_cli("ftc-report", run_dir, "--out", tmp_path / "report")
    assert report.returncode == 2, report.stdout + report.stderr
    assert report.stderr.count("\n") == 1 and report.stderr.startswith(f"ftc-report: error: {mcap}: incomplete run")
    assert "is damaged" in report.stderr and not (tmp_path / "report").exists()
    tune = run_cli("ftc-tune", run_dir / "ftc", "--out", tmp_path / "tuning", "--quiet", "--no-plots")
    assert tune.returncode == 2 and tune.stderr.count("\n") == 1, tune.stderr
    assert tune.stderr.startswith(f"ftc-tune: error: {mcap}: incomplete run") and "is damaged" in tune.stderr
    assert not (tmp_path / "tuning" / "tuning.json").exists()
    allowed = run_cli("ftc-tune", run_dir / "ftc", "--out", tmp_path / "tuning", "--quiet", "--no-plots",
                      "--allow-incomplete")
    assert allowed.returncode == 0, allowed.stderr
    assert f"ftc-tune: warning: {mcap}: incomplete run" in allowed.stderr
    assert "1 incomplete runs, tuned on the steps they have" in allowed.stdout
    again = run_cli("ftc-tune", run_dir / "ftc", "--out", tmp_path / "tuning", "--quiet", "--no-plots",
                    "--allow-incomplete")
    assert again.returncode == 2 and "exists: an output is never overwritten" in again.stderr


# --- Ctrl-C during ftc-montecarlo ---------------------------------------------------------------------

# ftc-montecarlo with a SIGINT to itself as it writes the second block of steps of its second bag
# (a bag of 10 s is five blocks), which a user's Ctrl-C would hit at any time
CTRL_C_WHILE_WRITING = """
import os, signal, sys
from ftc_core.cli import montecarlo
# Ctrl-C as in a terminal: a test run started in the background (`&`, nohup) passes SIGINT on ignored
signal.signal(signal.SIGINT, signal.default_int_handler)
from ftc_core.recording.bag_writer import BagWriter
real, calls = BagWriter.write_steps, [0]
def write_steps(self, *args, **kwargs):
    calls[0] += 1
    if calls[0] == 7:
        os.kill(os.getpid(), signal.SIGINT)
    return real(self, *args, **kwargs)
BagWriter.write_steps = write_steps
sys.exit(montecarlo.main(sys.argv[1:]))
"""


def test_ctrl_c_during_montecarlo_leaves_the_bag_being_written_marked(tmp_path):
    params = params_file(tmp_path, 10.0)
    out = tmp_path / "set"
    proc = subprocess.run([sys.executable, "-c", CTRL_C_WHILE_WRITING, "--params", params, "--runs", "30",
                           "--out", out, "--batch-size", "2", "--jobs", "0", "--quiet"], capture_output=True,
                          text=True, timeout=300, check=False)
    err = proc.stderr
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1].startswith("ftc-montecarlo: interrupted; the bags written so far are kept")
    assert "Traceback" not in err
    partial = list(out.glob("fault_free/*.partial.mcap"))
    assert len(partial) == 1, partial
    reader = BagReader(partial[0])
    c = reader.completeness
    assert c.marked and c.ended == "interrupted (KeyboardInterrupt)" and not c.complete
    assert (c.expected, c.recorded, c.first_ns, c.last_ns) == (10000, 4000, 0, 3999 * DT_NS)
    assert_every_written_step_readable(partial[0], c.recorded)
    finished = list(out.glob("fault_free/run_*[0-9].mcap"))
    assert len(finished) == 1 and BagReader(finished[0]).completeness.complete
    assert not (out / "montecarlo.json").exists()
    tune = run_cli("ftc-tune", out, "--out", tmp_path / "t", "--quiet", "--no-plots")
    assert tune.returncode == 2 and f"{partial[0]}: incomplete run" in tune.stderr, tune.stderr


# --- a full disk -------------------------------------------------------------------------------------

@contextlib.contextmanager
def small_disk(tmp_path: Path, size: str = "2m"):
    """A small tmpfs (as root), else None: then the caller limits the file size (RLIMIT_FSIZE) instead."""
    mount = tmp_path / "disk"
    mount.mkdir()
    mounted = os.geteuid() == 0 and subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", mount],
                                                   capture_output=True, check=False).returncode == 0
    try:
        yield mount, mounted
    finally:
        if mounted:
            subprocess.run(["umount", "-l", mount], capture_output=True, check=False)


def limited_file_size(limit: int):
    def preexec():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)     # a write past the limit fails (EFBIG) instead
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return preexec


def test_a_full_disk_during_montecarlo_is_one_line_and_leaves_nothing_that_reads_as_finished(tmp_path):
    params = params_file(tmp_path, 5.0)                       # bags of about 1.5 MB
    with small_disk(tmp_path, "4m") as (disk, mounted):
        out = disk / "set"
        proc = run_cli("ftc-montecarlo", "--params", params, "--runs", "20", "--out", out, "--batch-size", "2",
                       "--jobs", "0", "--quiet", timeout=300,
                       preexec_fn=None if mounted else limited_file_size(1_000_000))
        reason = "no space left on the device" if mounted else "the file size limit was reached"
        assert proc.returncode == 4, proc.stderr
        assert proc.stderr.strip().splitlines()[-1].startswith(f"ftc-montecarlo: error: {reason} while writing")
        assert "Traceback" not in proc.stderr
        finished = sorted(out.glob("*/run_*[0-9].mcap"))
        partial = sorted(out.glob("*/*.partial.mcap"))
        assert len(partial) == 1 and (finished or not mounted), (finished, partial)
        for bag in finished:
            assert BagReader(bag).completeness.complete
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            c = BagReader(partial[0]).completeness
        assert not c.complete and not c.marked and c.expected == 5000 and c.recorded < 5000
        assert_every_written_step_readable(partial[0], c.recorded)
        assert not (out / "montecarlo.json").exists()


# --- the graph: SIGKILL of ftc-launch, a full disk under the recorder, ftc-replay of a damaged bag ----------

def graph_env() -> dict:
    return dict(os.environ, PYTHONUNBUFFERED="1", ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")


def test_sigkill_of_the_launcher_leaves_a_marked_bag_with_every_step_written_before(tmp_path, domain):
    from hardening import kill_pids, processes_mentioning, wait_until_recorded
    params = params_file(tmp_path, 60.0)
    out = tmp_path / "killed"
    proc = subprocess.Popen([console_script("ftc-launch"), "--params", params, "--out", out, "--quiet", "--no-figures",
                             "--domain-id", str(domain)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env=graph_env(), start_new_session=True)
    try:
        wait_until_recorded(out, 1.0, proc, timeout=90)
        proc.kill()
        proc.wait(10)
        deadline = time.monotonic() + 20              # the recorder finishes on the SIGTERM of PDEATHSIG
        while processes_mentioning(str(out)) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert processes_mentioning(str(out)) == []
    finally:
        kill_pids(processes_mentioning(str(out)))
    reader = BagReader(out / "ftc")
    c = reader.completeness
    assert c.marked and c.ended == "interrupted (SIGTERM)" and not c.complete, c
    assert c.expected == 60000 and 1000 <= c.recorded < 60000 and c.first_ns == 0
    assert c.last_ns == (c.recorded - 1) * DT_NS
    assert_every_written_step_readable(out / "ftc", c.recorded)
    report = run_cli("ftc-report", out)
    assert report.returncode == 2 and "interrupted (SIGTERM)" in report.stderr, report.stderr
    assert f"{c.recorded:,} of 60,000 steps" in report.stderr


@pytest.mark.parametrize("layout", ["separate", "one"])     # one: the recorder hosted with the four
def test_a_full_disk_under_the_recorder_is_one_line_and_the_bag_reads_as_incomplete(layout, tmp_path, domain):
    params = params_file(tmp_path, 60.0)
    with small_disk(tmp_path, "1m") as (disk, mounted):
        if not mounted:
            pytest.skip("needs root to mount a small tmpfs (the recorder is a ROS node: no RLIMIT through the launcher)")
        out = disk / "run"
        proc = run_cli("ftc-launch", "--params", params, "--out", out, "--quiet", "--no-figures",
                       "--domain-id", domain, "--processes", layout, timeout=240, env=graph_env())
        assert proc.returncode == 4, proc.stdout + proc.stderr
        lines = proc.stderr.splitlines()
        assert any(line.startswith("  [ftc] recorder failed (code 4): recorder: error: cannot write") and
                   "No space left on device; recording stopped at t = " in line and "reads as incomplete" in line
                   for line in lines), proc.stderr
        # the launcher's own summary then finds no room either
        assert lines[-1].startswith("ftc-launch: error: no space left on the device while writing"), proc.stderr
        assert "Traceback" not in proc.stdout + proc.stderr
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            c = BagReader(out / "ftc").completeness
        assert not c.marked and not c.complete and c.expected == 60000 and 0 < c.recorded < 60000
        assert_every_written_step_readable(out / "ftc", c.recorded)


def test_replay_of_a_damaged_bag_finishes_and_says_what_it_played(damaged_run, tmp_path, domain):
    _, mcap, _ = damaged_run
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gap = BagReader(mcap).damaged[0]
    proc = run_cli("ftc-replay", mcap.parent, "--out", tmp_path / "replay", "--domain-id", domain, "--quiet",
                   timeout=240, env=graph_env())
    assert proc.returncode == 0, proc.stdout + proc.stderr
    warned = [line for line in proc.stderr.splitlines() if line.startswith("ftc-replay: warning:")]
    assert warned and "is damaged" in warned[0] and "after the first damaged chunk" in warned[0], proc.stderr
    played = gap.start_ns // DT_NS                  # the steps stamped before the damaged chunk begins
    assert played in (gap.first_step - 1, gap.first_step - 2)    # (its first may hold the last command before)
    assert f"playing its {played} steps" in warned[0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        replayed = BagReader(tmp_path / "replay" / "replay")
    assert replayed.completeness.complete, replayed.completeness
    assert replayed.counts[T.EVALUATION] == played
    summary = json.loads((tmp_path / "replay" / "summary.json").read_text())
    assert summary["steps_compared"] == summary["steps_replayed"] == played


def test_replay_gives_up_after_its_timeout_with_one_line(damaged_run, tmp_path, domain):
    _, mcap, _ = damaged_run
    proc = run_cli("ftc-replay", mcap.parent, "--out", tmp_path / "replay", "--domain-id", domain, "--quiet",
                   "--timeout", "1", timeout=120, env=graph_env())     # less than the graph takes to start
    assert proc.returncode == 4, proc.stdout + proc.stderr
    assert "ftc-replay: error: the replay did not finish within --timeout 1 s" in proc.stderr
    assert "Traceback" not in proc.stderr


def snapshot(directory: Path) -> dict[str, tuple[bytes, int]]:
    return {str(p.relative_to(directory)): (p.read_bytes(), p.stat().st_mtime_ns)
            for p in sorted(directory.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("tool, existing", [
    ("ftc-montecarlo", "set/montecarlo.json"),
    ("ftc-montecarlo", "set/fault_free/run_0000.mcap"),
    ("ftc-tune", "tuning/tuning.json"),
    ("ftc-tune", "tuning/diagnoser.yaml"),
    ("ftc-calibrate", "calibration.json"),
    ("ftc-report", "run/report/report.md"),
])
def test_an_existing_output_of_a_tool_is_refused_before_anything_is_written(tool, existing, tmp_path, damaged_run):
    params = params_file(tmp_path, 2.0)
    work = tmp_path / "work"
    (work / existing).parent.mkdir(parents=True)
    (work / existing).write_text("earlier\n")
    before = snapshot(work)
    args = {"ftc-montecarlo": ["--params", params, "--runs", "2", "--out", work / "set", "--quiet"],
            "ftc-tune": [damaged_run[0] / "ftc", "--out", work / "tuning", "--quiet", "--allow-incomplete"],
            "ftc-calibrate": ["--params", params, "--runs", "2", "--json", work / "calibration.json"],
            "ftc-report": [work / "run", "--simulate", "--params", params]}[tool]
    proc = run_cli(tool, *args)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    named = work / ("set/fault_free" if existing.endswith(".mcap") else existing)   # a bag set: its directory
    assert proc.stderr == f"{tool}: error: {named} exists: an output is never overwritten\n"
    assert snapshot(work) == before
