"""Replaying recordings onto topics: the playback schedule (no ROS), and the player node driving live
nodes as separate processes over real DDS (ftc-replay, and by hand with a parameter changed during
the playback). The recording is the session's short graph run made by ftc-launch (conftest.snapshot_run)."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
from conftest import console_script
from rosgraph import domain_id, executable, ros_env, start, stop

from ftc_core.graph import topics
from ftc_core.graph.lockstep import RECORDER_LAG
from ftc_core.parameters.schema import ParameterError
from ftc_core.recording.playback import Playback, PlaybackError
from ftc_core.recording.reader import BagReader
from ftc_core.analysis.runs import RunData, parameters_text, write_run_bag
from ftc_core.scheme.simulation import simulate

DOMAINS = (40, 59)         # shared with the tuning tests (ids are claimed with a lock)
FAULT, P, P_TH, ARMED = (topics.EVALUATION_NAMES.index(n) for n in ("fault", "P", "P_th", "armed"))


# --- the schedule, without ROS -------------------------------------------------------------------

@pytest.fixture(scope="module")
def sim_bag(tmp_path_factory, practical):
    params = practical.with_overrides(duration=0.05)
    run = RunData.from_sim(simulate(params), params=params)
    return write_run_bag(tmp_path_factory.mktemp("sim") / "run.mcap", run, chunk_size=2048)


def test_playback_groups_the_recording_by_step(sim_bag):
    pb = Playback.from_bag(sim_bag)
    assert len(pb) == 50 and pb.times == [k * 1_000_000 for k in range(50)]
    assert pb.counts == {topics.MEASUREMENT: 50, topics.COMMAND: 50}
    assert all(sorted(t for t, _ in group) == [topics.COMMAND, topics.MEASUREMENT] for group in pb.groups)
    reader = BagReader(sim_bag)
    recorded = [d for _, _, d in reader.messages([topics.MEASUREMENT])]
    assert [g[0][1] for g in pb.groups] == recorded                       # the bytes as recorded
    assert pb.qos[topics.MEASUREMENT] == reader.topics[topics.MEASUREMENT][1]
    # pacing: by the wall clock at a rate, and by the followed topic's newest stamp
    assert pb.due_by_rate(0.0, 1.0) == 1 and pb.due_by_rate(0.0105, 1.0) == 11 and pb.due_by_rate(0.0105, 2.0) == 22
    assert pb.due_by_rate(10.0, 1.0) == 50
    assert pb.due_by_follow(None, 16) == 16 and pb.due_by_follow(9_000_000, 16) == 26
    assert pb.due_by_follow(49_000_000, 16) == 50


def test_playback_refuses_what_it_cannot_play(sim_bag, tmp_path):
    with pytest.raises(PlaybackError, match="no topic /ftc/nope .*it has /clock"):
        Playback.from_bag(sim_bag, [topics.MEASUREMENT, "/ftc/nope"])
    with pytest.raises(PlaybackError, match="/clock: not replayed"):
        Playback.from_bag(sim_bag, [topics.CLOCK])
    with pytest.raises(FileNotFoundError):
        Playback.from_bag(tmp_path / "missing.mcap")
    # an unfinished file (a recorder killed hard): its complete chunks are played, and it says so
    cut = tmp_path / "cut.mcap"
    data = sim_bag.read_bytes()
    cut.write_bytes(data[:len(data) // 2])
    with pytest.warns(UserWarning, match="unfinished MCAP file"):
        pb = Playback.from_bag(cut)
    assert pb.truncated and 0 < len(pb) < 50 and pb.times == [k * 1_000_000 for k in range(len(pb))]


def test_loop_nodes_parameter_is_checked(practical):
    assert practical["observer"]["loop_nodes"] == ["plant_sim", "observer", "diagnoser", "controller"]
    assert practical.with_overrides(loop_nodes=["observer", "diagnoser"])["diagnoser"]["loop_nodes"] == [
        "observer", "diagnoser"]
    with pytest.raises(ParameterError, match="'diagnoser.loop_nodes': entries must be among .* got 'planner'"):
        practical.with_overrides(node="diagnoser", loop_nodes=["planner"])


# --- live nodes on a recording -------------------------------------------------------------------

@pytest.fixture(scope="module")
def recording(snapshot_run):
    """The session's short graph run through ftc-launch (conftest.snapshot_run: fault at 2 s, detected
    shortly after); the snapshot node beside the loop only adds its status to the bag's /diagnostics."""
    out, doc, params = snapshot_run
    return out / "ftc", doc, params


def replay(tmp_path, bag, *args, name="replay"):
    out = tmp_path / name
    proc = subprocess.run([console_script("ftc-replay"), str(bag), "--out", str(out), "--quiet",
                           "--domain-id", str(domain_id(*DOMAINS)), *args],
                          capture_output=True, text=True, timeout=180)
    summary = out / "summary.json"
    return proc, (json.loads(summary.read_text()) if summary.exists() else None), out / "replay"


def joint_states(bag, topic):
    t, _, values, _, _ = BagReader(bag).joint_states(topic)
    return t, values


def test_player_drives_a_live_diagnoser_to_the_recorded_decisions(recording, tmp_path):
    bag, doc, _ = recording
    proc, result, replayed = replay(tmp_path, bag, "--live", "diagnoser")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    t_rec, rec = joint_states(bag, topics.EVALUATION)
    t_new, new = joint_states(replayed, topics.EVALUATION)
    assert t_new.size == t_rec.size == 3500 and (t_new == t_rec).all()
    assert (new == rec).all()                      # P, P_th, the decision ...: bit for bit
    assert result["detection_time"] == result["recorded_detection_time"] == doc["detection_time"]
    assert result["decisions_differ"] == 0 and result["max_abs_diff_P"] == 0.0
    assert f"detected at {doc['detection_time']:.3f} s" in proc.stdout


def test_replay_through_observer_and_diagnoser_reproduces_the_recording(recording, tmp_path):
    bag, doc, _ = recording
    proc, result, replayed = replay(tmp_path, bag)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for topic in (topics.ESTIMATE, topics.EVALUATION):
        t_rec, rec = joint_states(bag, topic)
        t_new, new = joint_states(replayed, topic)
        assert (t_new == t_rec).all() and (new == rec).all(), topic
    assert result["detection_time"] == doc["detection_time"] and result["live"] == ["observer", "diagnoser"]


def first_alarm(t, P, threshold, arm_time):
    """The first k dt at or after the arming time with P > threshold (None: never)."""
    hits = np.flatnonzero((t >= round(arm_time * 1e9)) & (P > threshold))
    return hits[0] * 1e-3 if hits.size else None


def test_replay_with_another_threshold_detects_where_the_recorded_P_crosses_it(recording, tmp_path):
    bag, doc, params = recording
    proc, result, replayed = replay(tmp_path, bag, "--live", "diagnoser", "--set", "diagnoser.threshold=0.004")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    t, rec = joint_states(bag, topics.EVALUATION)
    _, new = joint_states(replayed, topics.EVALUATION)
    assert (new[:, P] == rec[:, P]).all() and (new[:, P_TH] == 0.004).all()
    expected = first_alarm(t, rec[:, P], 0.004, params["diagnoser"]["arm_time"])
    assert expected is not None and expected < doc["detection_time"]
    assert result["detection_time"] == expected and result["threshold"] == 0.004


def test_threshold_set_during_playback_takes_effect_at_the_next_step(recording, tmp_path, monkeypatch):
    """Player (following the diagnoser) -> a lockstep diagnoser -> recorder, and `ros2 param set`'s
    service call from a probe node while it plays. (Paced by `rate` instead, a lockstep node that falls
    64 steps behind refuses the steps further ahead: rate is for realtime nodes.)"""
    pytest.importorskip("rclpy")
    from probe import Probe
    bag, doc, params = recording
    domain = domain_id(*DOMAINS)
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")   # read by rclpy.init of the probe
    monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
    env = ros_env(domain)
    live = params.with_overrides(loop_nodes=["diagnoser"])
    params_file = tmp_path / "live.yaml"
    params_file.write_text(parameters_text(live))
    out = tmp_path / "bag"
    recorder = start([executable("ftc_bag", "recorder_node"), "--ros-args", "--params-file", params_file,
                      "-p", f"output:={out}", "-p", "graph_mode:=lockstep", "-p", "end_time:=3.499",
                      "-p", f"end_topics:=[{topics.EVALUATION}]",        # it reports progress on those
                      "-p", f"topics:=[{topics.EVALUATION},{topics.CLOCK}]"], env, log=tmp_path / "recorder.log")
    diagnoser = start([executable("ftc_diagnoser", "diagnoser_node"), "--ros-args", "--params-file", params_file,
                       "-p", "wait_for_recorder:=true"], env, log=tmp_path / "diagnoser.log")
    probe = Probe(domain)
    player = None
    try:
        probe.record(topics.EVALUATION)          # matched with the diagnoser before the playback starts
        probe.wait(lambda: probe.subs[-1].get_publisher_count() > 0, 30, "the diagnoser's evaluation")
        player = start([executable("ftc_bag", "player_node"), "--ros-args", "-p", f"bag:={bag}",
                        "-p", f"topics:=[{topics.ESTIMATE},{topics.MEASUREMENT}]", "-p", "wait_for_recorder:=true",
                        "-p", f"follow:={topics.EVALUATION}"], env, log=tmp_path / "player.log")
        steps = lambda: len(probe.messages(topics.EVALUATION))   # noqa: E731
        # well before arming (step 1900), so that the change shows in the decision
        probe.wait(lambda: steps() >= 200, 60, "0.2 s of playback", procs=(diagnoser, player))
        before = steps()                     # evaluated before the call: with the old threshold
        (result,) = probe.set_parameters("diagnoser", threshold=0.004)
        assert result.successful, result.reason
        assert player.wait(timeout=60) == 0
        assert recorder.wait(timeout=30) == 0                  # it saw the last step and finalized
    finally:
        probe.close()
        stop(*(p for p in (player, diagnoser, recorder) if p is not None))
    t, rec = joint_states(bag, topics.EVALUATION)
    t_new, new = joint_states(out, topics.EVALUATION)
    assert (t_new == t).all() and (new[:, P] == rec[:, P]).all()
    changed = int(np.flatnonzero(new[:, P_TH] == 0.004)[0])
    assert (new[:changed, P_TH] == 0.005).all() and (new[changed:, P_TH] == 0.004).all()
    arm_step = int(np.flatnonzero(new[:, ARMED] > 0)[0])
    assert before <= changed < arm_step, (before, changed, arm_step)
    detected = np.flatnonzero(new[:, FAULT] > 0)[0] * 1e-3
    assert detected == first_alarm(t, rec[:, P], 0.004, params["diagnoser"]["arm_time"]) < doc["detection_time"]
    assert "applied threshold = 0.004" in (tmp_path / "diagnoser.log").read_text()


def test_player_replays_the_recorded_bytes_with_the_recorded_qos(recording, tmp_path):
    """Played at the recorded speed to a recorder that only discovers topics (as `ros2 bag record` would):
    the same messages, and the offered QoS of the recording (the latched flag replays latched). (At 4x,
    under load 9, the copy once lost 347 measurements: most likely the recorder stalled for longer than
    its reliable history covers, 1,000 samples or a quarter of a second at that rate; paced by the wall
    clock, the player does not wait for a recorder without end topics.)"""
    bag, _, _ = recording
    env = ros_env(domain_id(*DOMAINS))
    out = tmp_path / "copy"
    played = [topics.MEASUREMENT, topics.FAULT_DETECTED]
    recorder = start([executable("ftc_bag", "recorder_node"), "--ros-args", "-p", f"output:={out}",
                      "-p", f"topics:=[{','.join(played)},{topics.CLOCK}]"], env, log=tmp_path / "recorder.log")
    player = start([executable("ftc_bag", "player_node"), "--ros-args", "-p", f"bag:={bag}",
                    "-p", f"topics:=[{','.join(played)}]", "-p", "rate:=1.0", "-p", "wait_for_recorder:=true"],
                   env, log=tmp_path / "player.log")
    try:
        assert player.wait(timeout=120) == 0, (tmp_path / "player.log").read_text()
    finally:
        stop(player, recorder)
    original, copy = BagReader(bag), BagReader(out)
    for topic in played:
        assert [d for _, _, d in copy.messages([topic])] == [d for _, _, d in original.messages([topic])], topic
        (offered,) = copy.topics[topic][1]
        recorded = original.topics[topic][1][0]
        assert (offered.reliability, offered.durability) == (recorded.reliability, recorded.durability), topic
    assert copy.topics[topics.FAULT_DETECTED][1][0].durability == "transient_local"
    clock = [t for _, t, _ in copy.messages([topics.CLOCK])]
    assert clock == [t for _, t, _ in original.messages([topics.CLOCK])]     # one per recorded step
    log = (tmp_path / "player.log").read_text()
    assert "played 3500 steps (3502 messages)" in log


@pytest.mark.parametrize("args, words", [
    (["-p", "bag:=/nonexistent/run"], "player: error: bag: no recording at /nonexistent/run"),
    (["-p", "topics:=[/ftc/nope]"], "player: error: bag: "),
    (["-p", "rate:=0.0"], "player: error: rate: must be > 0, got 0.0"),
    (["-p", "lead:=64"], "player: error: lead: must be <= 63, got 64"),
    (["-p", "follow:=/ftc/elsewhere"], "player: error: follow: /ftc/elsewhere is not a topic of the ftc_ros graph"),
], ids=["no bag", "no such topic", "rate", "lead", "follow"])
def test_player_refuses_bad_parameters_with_one_line(recording, tmp_path, args, words):
    bag, _, _ = recording
    cmd = [executable("ftc_bag", "player_node"), "--ros-args", "-p", f"bag:={bag}", *args]
    proc = subprocess.run([str(c) for c in cmd], env=ros_env(domain_id(*DOMAINS)), capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith(words), proc.stderr
    if "nope" in args[-1]:
        assert "no topic /ftc/nope" in lines[0] and "/ftc/plant/measurement" in lines[0]


def test_player_gives_up_when_the_followed_topic_stalls(recording, tmp_path):
    bag, _, _ = recording
    log = tmp_path / "player.log"
    player = start([executable("ftc_bag", "player_node"), "--ros-args", "-p", f"bag:={bag}",
                    "-p", f"follow:={topics.EVALUATION}", "-p", "wait_timeout:=1.0", "-p", "delay:=0.0"],
                   ros_env(domain_id(*DOMAINS)), log=log)
    try:
        assert player.wait(timeout=30) == 4
    finally:
        stop(player)
    text = log.read_text()
    assert "playing anyway" in text and "stalled at nothing" in text
    assert "played 16 steps" in text       # the lead, and not one step more


def test_a_player_held_back_by_a_recorder_without_end_topics_says_so_when_it_gives_up(recording, tmp_path):
    """Following a live diagnoser and waiting for a recorder that has no end_topics (so reports no
    progress): the player stops RECORDER_LAG steps ahead of the recorder's count, the diagnoser with it,
    and the stall it gives up on names the recorder, not only the followed topic."""
    bag, _, params = recording
    env = ros_env(domain_id(*DOMAINS))
    params_file = tmp_path / "live.yaml"
    params_file.write_text(parameters_text(params.with_overrides(loop_nodes=["diagnoser"])))
    recorder = start([executable("ftc_bag", "recorder_node"), "--ros-args", "-p", f"output:={tmp_path / 'bag'}",
                      "-p", f"topics:=[{topics.EVALUATION},{topics.CLOCK}]"], env, log=tmp_path / "recorder.log")
    diagnoser = start([executable("ftc_diagnoser", "diagnoser_node"), "--ros-args", "--params-file", params_file],
                      env, log=tmp_path / "diagnoser.log")
    log = tmp_path / "player.log"
    player = start([executable("ftc_bag", "player_node"), "--ros-args", "-p", f"bag:={bag}",
                    "-p", f"topics:=[{topics.ESTIMATE},{topics.MEASUREMENT}]", "-p", "wait_for_recorder:=true",
                    "-p", f"follow:={topics.EVALUATION}", "-p", "wait_timeout:=5.0"], env, log=log)
    try:
        assert player.wait(timeout=90) == 4, log.read_text()
    finally:
        stop(player, diagnoser, recorder)
    text = log.read_text()
    assert f"({RECORDER_LAG} of " in text, text
    assert "stalled at t = " in text and "held back by the recorder, which has reported no progress" in text, text


def test_player_warns_when_a_subscriber_cannot_match_the_recorded_qos(tmp_path, practical):
    """A realtime recording (volatile) played to a lockstep node (transient_local): DDS matches nothing,
    and the player says why instead of playing into the void in silence."""
    params = practical.with_overrides(duration=0.05, lockstep=False)
    run = RunData.from_sim(simulate(params), params=params)
    bag = write_run_bag(tmp_path / "realtime.mcap", run, lockstep=False)
    assert BagReader(bag).topics[topics.MEASUREMENT][1][0].durability == "volatile"
    lockstep_file = tmp_path / "lockstep.yaml"
    lockstep_file.write_text(parameters_text(practical.with_overrides(loop_nodes=["diagnoser"])))
    env = ros_env(domain_id(*DOMAINS))
    diagnoser = start([executable("ftc_diagnoser", "diagnoser_node"), "--ros-args", "--params-file", lockstep_file],
                      env, log=tmp_path / "diagnoser.log")
    log = tmp_path / "player.log"
    player = start([executable("ftc_bag", "player_node"), "--ros-args", "-p", f"bag:={bag}",
                    "-p", f"topics:=[{topics.MEASUREMENT}]", "-p", "wait_timeout:=3.0", "-p", "rate:=10.0"], env, log=log)
    try:
        assert player.wait(timeout=60) == 0
    finally:
        stop(player, diagnoser)
    text = log.read_text()
    assert f"{topics.MEASUREMENT}: the QoS of diagnoser is incompatible" in text and "DURABILITY" in text, text
    assert "playing anyway" in text


def realtime_recording(tmp_path, practical, duration=0.5):
    """A recording of a realtime run as the recorder writes one: its loop topics offered volatile."""
    params = practical.with_overrides(duration=duration, lockstep=False)
    run = RunData.from_sim(simulate(params), params=params)
    bag = write_run_bag(tmp_path / "realtime.mcap", run)
    assert BagReader(bag).topics[topics.MEASUREMENT][1][0].durability == "volatile"
    return bag


def test_a_realtime_recording_replays_in_lockstep_to_its_recorded_decisions(tmp_path, practical):
    """The player offers the live nodes' own QoS (lockstep: transient_local), not the recorded volatile one
    that no lockstep node matches (before: a handful of steps, then a wait until --timeout)."""
    bag = realtime_recording(tmp_path, practical)
    proc, result, replayed = replay(tmp_path, bag, "--timeout", "120")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for topic in (topics.ESTIMATE, topics.EVALUATION):
        t_rec, rec = joint_states(bag, topic)
        t_new, new = joint_states(replayed, topic)
        assert t_new.size == t_rec.size == 500 and (t_new == t_rec).all() and (new == rec).all(), topic
    assert result["steps_compared"] == 500 and result["decisions_differ"] == 0


def test_a_subscriber_that_cannot_match_the_replay_ends_it_at_once_in_one_line(recording, tmp_path):
    """A lockstep diagnoser (transient_local) on the domain of a realtime replay (volatile offer): the replay
    stops within seconds, not at --timeout, and says which subscriber and which policy, in one line."""
    bag, _, params = recording
    domain = domain_id(*DOMAINS)
    lockstep_file = tmp_path / "lockstep.yaml"
    lockstep_file.write_text(parameters_text(params.with_overrides(loop_nodes=["diagnoser"])))
    stranger = start([executable("ftc_diagnoser", "diagnoser_node"), "--ros-args", "--params-file", lockstep_file,
                      "-r", "__node:=stranger"], ros_env(domain), log=tmp_path / "stranger.log")
    try:
        out = tmp_path / "replay"
        proc = subprocess.run([console_script("ftc-replay"), str(bag), "--out", str(out), "--quiet", "--rate", "1",
                               "--live", "diagnoser", "--domain-id", str(domain), "--share-domain",
                               "--timeout", "120"], capture_output=True, text=True, timeout=180)
    finally:
        stop(stranger)
    assert proc.returncode == 4, proc.stdout + proc.stderr
    failed = [line for line in proc.stderr.splitlines() if line.startswith("ftc-replay: replay failed:")]
    assert len(failed) == 1, proc.stderr
    assert "player exited with code 4" in failed[0], failed
    # named once discovery knows the subscriber's node name (a loaded machine may take longer than that)
    assert "the QoS of stranger is incompatible" in failed[0] or "the QoS of a subscriber is" in failed[0], failed
    assert "DURABILITY" in failed[0]
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}
    assert summary.get("wall_s", 0) < 60
