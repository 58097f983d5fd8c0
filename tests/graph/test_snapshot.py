"""Fault snapshots: the ring's memory bound and window (ftc_core.recording.snapshots, no DDS), then the
snapshot node in a lockstep graph (ftc-launch --snapshots): a bag around the detected fault, named by the
detection time, equal to those steps of the full recording and read back by ftc-tune."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
from conftest import console_script
from rosgraph import executable, ros_env
from test_graph import short_params

from ftc_core.graph import topics
from ftc_core.scheme.parameter_set import load_parameter_file
from ftc_core.recording.reader import BagReader
from ftc_core.analysis.runs import RunData, load_run, parameters_text, write_run_bag
from ftc_core.recording.snapshots import ENTRY_OVERHEAD, SnapshotRing, snapshot_name, write_snapshot
from ftc_core.scheme.simulation import simulate

LATCHED = (topics.PLANT_FAULT, topics.FAULT_DETECTED)
MS = 1_000_000


def test_ring_stays_within_its_bound_and_counts_what_a_window_lost():
    ring = SnapshotRing(before_s=10.0, after_s=0.0, max_bytes=50 * (100 + ENTRY_OVERHEAD), latched=(),
                        end_topics=("/a",))
    for k in range(200):
        ring.add("/a", bytes(100), k * MS)
        assert ring.bytes <= ring.max_bytes
    assert ring.bytes == 50 * (100 + ENTRY_OVERHEAD)
    ring.detect(199 * MS)                       # the window wants 10 s back: the ring holds 50 ms
    ring.add("/a", bytes(100), 200 * MS)
    assert ring.evicted_early == 1 and ring.complete()
    _, messages = ring.take()
    assert [m[0] for m in messages] == [k * MS for k in range(151, 200)] and ring.window is None


def test_ring_window_keeps_latched_values_from_before_it():
    ring = SnapshotRing(before_s=0.010, after_s=0.005, max_bytes=1 << 20, latched=LATCHED,
                        end_topics=("/a",))
    ring.add(topics.PLANT_FAULT, b"off", 0)
    for k in range(300):
        if k == 200:
            ring.add(topics.PLANT_FAULT, b"on", k * MS)
        ring.add("/a", k.to_bytes(2, "little"), k * MS)
        if k == 250:
            assert ring.detect(k * MS) and not ring.detect(k * MS)   # one window at a time
        if k == 254:
            assert not ring.complete()
    assert ring.complete()
    window, messages = ring.take()
    assert (window.start_ns, window.end_ns) == (240 * MS, 255 * MS)
    assert messages[0] == (200 * MS, topics.PLANT_FAULT, b"on")      # the value when the window opened
    stamps = [t for t, topic, _ in messages if topic == "/a"]
    assert stamps == [k * MS for k in range(240, 256)]
    assert snapshot_name(window.detection_ns) == "snapshot_t0000.250000s.mcap"


def test_ring_starts_again_when_the_loop_time_goes_back():
    ring = SnapshotRing(before_s=0.010, after_s=0.0, max_bytes=1 << 20, latched=LATCHED, end_topics=("/a",))
    ring.add(topics.FAULT_DETECTED, b"false", 0)
    for k in range(300):
        ring.add("/a", b"old", k * MS)
    for k in range(20):                          # a restarted plant: its steps from 0 again
        ring.add("/a", b"new", k * MS)
    assert ring.restarts == 1
    ring.detect(15 * MS)
    _, messages = ring.take()
    assert messages[0] == (0, topics.FAULT_DETECTED, b"false")
    assert [(t, d) for t, _, d in messages[1:]] == [(k * MS, b"new") for k in range(5, 16)]


@pytest.fixture(scope="module")
def offline_bag(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("snapshot_offline")
    _, params = short_params(tmp)
    run = RunData.from_sim(simulate(params), params=params)
    return write_run_bag(tmp / "run.mcap", run, params_text=parameters_text(params)), run


def test_a_snapshot_of_a_recorded_run_loads_as_those_steps(offline_bag, tmp_path):
    """Fed the messages of a whole run, the ring writes a bag that load_run reads as the window's steps."""
    bag, run = offline_bag
    reader = BagReader(bag)
    ring = SnapshotRing(before_s=0.5, after_s=0.25, max_bytes=64 << 20, latched=LATCHED,
                        end_topics=topics.LOOP_TOPICS)
    detection_ns = int(run.stamp_ns[np.argmax(run.flag)])
    for topic, log_ns, data in reader.messages():
        ring.add(topic, data, log_ns)
        if ring.window is None and log_ns >= detection_ns:
            ring.detect(detection_ns)
        if ring.complete():
            break
    window, messages = ring.take()
    path = write_snapshot(tmp_path, window, messages, reader.topics, {"ftc_ros": reader.metadata["ftc_ros"]})
    assert path.name == snapshot_name(detection_ns) and not (tmp_path / ".writing").exists()
    snap = load_run(path)
    inside = (run.stamp_ns >= window.start_ns) & (run.stamp_ns <= window.end_ns)
    assert snap.steps == inside.sum() == 751
    assert np.array_equal(snap.x, run.x[inside]) and np.array_equal(snap.P, run.P[inside])
    assert snap.fault_time == run.fault_time and snap.detection_time == run.detection_time
    assert snap.params is not None


def test_graph_snapshot_around_the_detected_fault(snapshot_run):
    out, doc, _ = snapshot_run
    snapshots = sorted((out / "snapshots_ftc").glob("*.mcap"))
    detection_ns = round(doc["detection_time"] * 1e9)
    assert [p.name for p in snapshots] == [snapshot_name(detection_ns)]
    snap, full = load_run(snapshots[0]), load_run(out / "ftc")
    inside = (full.stamp_ns >= detection_ns - 1_000 * MS) & (full.stamp_ns <= detection_ns + 500 * MS)
    assert snap.steps == inside.sum() == 1501
    assert np.array_equal(snap.stamp_ns, full.stamp_ns[inside])
    assert np.array_equal(snap.x, full.x[inside]) and np.array_equal(snap.u, full.u[inside])
    assert snap.detection_time == full.detection_time and snap.fault_time == 2.0
    meta = BagReader(snapshots[0]).metadata
    assert meta["ftc_ros_snapshot"]["detection_time"].startswith(f"{doc['detection_time']:.6f}")
    assert load_parameter_file(out / "ftc_params.yaml")["diagnoser"]["threshold"] == \
        snap.params["diagnoser"]["threshold"]


def test_ftc_tune_reads_a_snapshot(snapshot_run, tmp_path):
    """With a fault-free run (offline) to set the threshold, ftc-tune takes the snapshot as a faulty run."""
    out, _, params = snapshot_run
    fault_free = params.with_overrides(node="plant_sim", fault_time=100.0)
    clean = write_run_bag(tmp_path / "clean.mcap", RunData.from_sim(simulate(fault_free), params=fault_free),
                          params_text=parameters_text(fault_free))
    proc = subprocess.run([console_script("ftc-tune"), str(clean), str(out / "snapshots_ftc"), "--out",
                           str(tmp_path / "tuning"), "--quiet", "--no-plots"], capture_output=True, text=True,
                          timeout=300, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    runs = json.loads((tmp_path / "tuning" / "tuning.json").read_text())["runs"]
    snap = next(r for r in runs if "snapshot_t" in r["path"])
    assert snap["faulty"] and snap["fault_time"] == 2.0 and snap["steps"] == 1501


def test_snapshot_node_refuses_a_bad_parameter_in_one_line(tmp_path, domain):
    proc = subprocess.run([str(executable("ftc_bag", "snapshot_node")), "--ros-args", "-p",
                           f"output_dir:={tmp_path}", "-p", "graph_mode:=sideways"],
                          env=ros_env(domain), capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("snapshot: bad parameter graph_mode"), proc.stderr
