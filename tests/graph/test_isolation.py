"""Runs that cannot be silently wrong: every bad command-line value is one line and exit 2, a run never
overwrites another, the launcher's graph has a ROS domain of its own, dies with the launcher, and a
foreign writer on a loop topic is reported."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from conftest import CONFIG, console_script
from hardening import processes_mentioning
from rosgraph import domain_id

from ftc_bringup import processes
from ftc_core.cli.common import make_run_directory
from ftc_bringup.processes import RTPS_DOMAIN_GAIN, RTPS_PORT_BASE, DomainInUse, claim_domain

PRACTICAL = CONFIG / "practical.yaml"


def run(tool: str, *args, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([console_script(tool), *map(str, args)], capture_output=True, text=True, timeout=timeout,
                          check=False)


@pytest.fixture
def bad_yaml(tmp_path) -> Path:
    path = tmp_path / "broken.yaml"
    path.write_text("plant_sim: {ros__parameters: [1, 2\n")
    return path


def bad_cases(tmp: Path, bad_yaml: Path):
    """(tool, arguments, words the one line must hold)."""
    a_file, a_dir = PRACTICAL, tmp
    cases = []
    for value in ("0", "-1", "nan", "inf", "abc"):
        cases += [("ftc-launch", ["--params", a_file, "--duration", value], "--duration"),
                  ("ftc-sim", ["--params", a_file, "--duration", value], "--duration"),
                  ("ftc-calibrate", ["--params", a_file, "--duration", value], "--duration"),
                  ("ftc-montecarlo", ["--params", a_file, "--runs", "2", "--no-bags", "--duration", value],
                   "--duration")]
    cases += [
        ("ftc-sim", ["--params", a_file, "--dt", "nan"], "--dt"),
        ("ftc-replay", [tmp, "--rate", "0"], "--rate"),
        ("ftc-replay", [tmp, "--rate", "inf"], "--rate"),
        ("ftc-montecarlo", ["--params", a_file, "--runs", "0", "--no-bags"], "--runs"),
        ("ftc-montecarlo", ["--params", a_file, "--runs", "2.5", "--no-bags"], "--runs"),
        ("ftc-montecarlo", ["--params", a_file, "--runs", "2", "--batch-size", "-3", "--no-bags"], "--batch-size"),
        ("ftc-calibrate", ["--params", a_file, "--runs", "-1"], "--runs"),
        ("ftc-sim", ["--params", a_file, "--command-delay", "-1"], "--command-delay"),
        ("ftc-launch", ["--params", a_file, "--domain-id", "-1"], "--domain-id"),
        # a directory where a file goes and the reverse
        ("ftc-launch", ["--params", a_dir], "is a directory"),
        ("ftc-sim", ["--params", a_dir], "is a directory"),
        ("ftc-design", ["--params", a_file, "--json", a_dir], "is a directory"),
        ("ftc-launch", ["--params", a_file, "--out", a_file], "is a file"),
        ("ftc-montecarlo", ["--params", a_file, "--runs", "2", "--out", a_file], "is a file"),
        ("ftc-tune", [tmp, "--out", a_file], "is a file"),
        ("ftc-report", [a_file], "is a file"),
        ("ftc-replay", [tmp / "missing"], "does not exist"),
        ("ftc-tune", [tmp / "missing"], "does not exist"),
        # YAML that is not YAML
        ("ftc-launch", ["--params", bad_yaml], "is not YAML"),
        ("ftc-sim", ["--params", bad_yaml], "is not YAML"),
        ("ftc-design", ["--params", bad_yaml], "is not YAML"),
        ("ftc-calibrate", ["--params", bad_yaml], "is not YAML"),
    ]
    return cases


def test_every_bad_command_line_value_is_one_line_and_exit_2(tmp_path, bad_yaml):
    cases = bad_cases(tmp_path, bad_yaml)
    # the cases are independent one-shot processes, most of their time start-up: three at once
    with ThreadPoolExecutor(max_workers=3) as pool:
        procs = list(pool.map(lambda case: run(case[0], *case[1]), cases))
    for (tool, args, words), proc in zip(cases, procs):
        lines = [line for line in proc.stderr.splitlines() if line.strip()]
        assert proc.returncode == 2, (tool, args, proc.stdout, proc.stderr)
        assert len(lines) == 1 and lines[0].startswith(f"{tool}: error: ") and words in lines[0], (tool, args, lines)
        assert "Traceback" not in proc.stdout + proc.stderr


def test_a_bag_whose_metadata_is_not_yaml_is_one_line(tmp_path):
    bag = tmp_path / "run" / "ftc"
    bag.mkdir(parents=True)
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: [\n")
    proc = run("ftc-replay", bag)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "metadata.yaml is not YAML" in lines[0], proc.stderr


def snapshot(directory: Path) -> dict[str, tuple[bytes, int]]:
    return {str(p.relative_to(directory)): (p.read_bytes(), p.stat().st_mtime_ns)
            for p in sorted(directory.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("tool", ["ftc-launch", "ftc-replay"])
def test_an_existing_out_is_refused_with_nothing_changed_in_it(tool, tmp_path):
    out = tmp_path / "earlier_run"
    (out / "logs").mkdir(parents=True)
    (out / "ftc_params.yaml").write_text("earlier\n")
    (out / "summary.json").write_text("{}\n")
    (out / "logs" / "recorder.log").write_text("earlier log\n")
    before = snapshot(out)
    args = ["--params", PRACTICAL] if tool == "ftc-launch" else [tmp_path]
    proc = run(tool, *args, "--out", out, "--quiet")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert proc.stderr.count("\n") == 1 and "already holds files" in proc.stderr, proc.stderr
    assert snapshot(out) == before


def test_run_directories_are_never_shared(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    made = [make_run_directory(None, "20260101-120000", "ftc-test") for _ in range(3)]
    assert [p.name for p in made] == ["20260101-120000", "20260101-120000-2", "20260101-120000-3"]
    assert all(p.is_dir() for p in made)
    empty = tmp_path / "given"
    empty.mkdir()
    assert make_run_directory(str(empty), "ignored", "ftc-test") == empty


# --- the domain: lock file and the RTPS ports ------------------------------------------------------

def port_table(path: Path, ports) -> Path:
    rows = ["  sl  local_address rem_address   st tx_queue rx_queue tr tm->when retrnsmt   uid  timeout inode"]
    rows += [f"  {i}: 0100007F:{port:04X} 00000000:0000 07 00000000:00000000 00:00000000 00000000  1000 0 1 2"
             for i, port in enumerate(ports)]
    path.write_text("\n".join(rows) + "\n")
    return path


def test_the_ports_of_a_domain_are_read_from_the_udp_table(tmp_path):
    # participant 1 of domain 17 (unicast user traffic, d3 = 11), and a port of no domain
    table = port_table(tmp_path / "udp", [RTPS_PORT_BASE + RTPS_DOMAIN_GAIN * 17 + 11 + 2, 5353])
    ports = processes.bound_udp_ports((str(table),))
    assert ports == {RTPS_PORT_BASE + RTPS_DOMAIN_GAIN * 17 + 13, 5353}
    assert processes.domain_has_participants(17, ports)
    assert not processes.domain_has_participants(16, ports) and not processes.domain_has_participants(18, ports)


def test_an_ephemeral_port_in_the_span_of_domain_101_is_not_a_participant(tmp_path):
    # 32650..32899 is domain 101's span; from 32768 on, any socket bound to port 0 may get one
    low = RTPS_PORT_BASE + RTPS_DOMAIN_GAIN * 101
    ephemeral = range(32768, 61000)
    table = port_table(tmp_path / "udp", [32800])
    assert not processes.domain_has_participants(101, processes.bound_udp_ports((str(table),)), ephemeral)
    table = port_table(tmp_path / "udp", [low + 10, 32800])         # participant 0's metatraffic unicast
    assert processes.domain_has_participants(101, processes.bound_udp_ports((str(table),)), ephemeral)
    assert processes.ephemeral_ports(str(tmp_path / "missing")) == processes.DEFAULT_EPHEMERAL_PORTS
    (tmp_path / "range").write_text("40000\t50000\n")
    assert processes.ephemeral_ports(str(tmp_path / "range")) == range(40000, 50001)


def free_domain() -> int:
    """A domain no participant uses, claimed as every test claims its own (rosgraph.domain_id), so that no test
    running at the same time (another pytest worker) starts a graph on it while this test binds its ports."""
    ports = processes.bound_udp_ports()
    for _ in range(30):
        domain = domain_id(60, 89)
        if not processes.domain_has_participants(domain, ports):
            return domain
    raise AssertionError("every domain this process claimed has participants")


def test_an_explicit_domain_in_use_is_refused_unless_shared(tmp_path, monkeypatch):
    monkeypatch.setattr(processes, "_LOCK_DIR", tmp_path)
    domain = free_domain()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", RTPS_PORT_BASE + RTPS_DOMAIN_GAIN * domain + 10))   # a participant's port
        with pytest.raises(DomainInUse, match=f"ROS_DOMAIN_ID {domain} is in use"):
            claim_domain(domain)
        assert claim_domain(domain, share=True)[0] == domain
        picked, lock = claim_domain(None)
        assert picked != domain and not processes.domain_has_participants(picked)
        again, lock2 = claim_domain(None)           # the first pick is held: another one
        assert again not in (domain, picked)
        lock.close()
        lock2.close()
        proc = run("ftc-launch", "--params", PRACTICAL, "--domain-id", domain, "--out", tmp_path / "run")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert f"ROS_DOMAIN_ID {domain} is in use" in proc.stderr and "--share-domain" in proc.stderr
    assert not (tmp_path / "run").exists()


# --- real graphs ----------------------------------------------------------------------------------

rclpy = pytest.importorskip("rclpy")


def short_params(tmp_path: Path) -> Path:
    from ftc_core.scheme.parameter_set import load_parameter_file
    from ftc_core.analysis.runs import parameters_text
    params = load_parameter_file(PRACTICAL).with_overrides(duration=3.5).with_overrides(node="plant_sim",
                                                                                       fault_time=2.0)
    params = params.with_overrides(node="diagnoser", arm_time=1.9, threshold=0.005, raw_threshold=0.5)
    path = tmp_path / "short.yaml"
    path.write_text(parameters_text(params))
    return path


def launch(tmp_path: Path, params: Path, name: str, *extra) -> subprocess.Popen:
    log = open(tmp_path / f"{name}.log", "w")  # noqa: SIM115 - the child keeps its own descriptor
    try:
        return subprocess.Popen([console_script("ftc-launch"), "--params", params, "--out", tmp_path / name,
                                 "--summary-json", tmp_path / f"{name}.json", "--quiet", "--no-figures", *extra],
                                stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env=dict(os.environ, PYTHONUNBUFFERED="1"), start_new_session=True)
    finally:
        log.close()


def test_two_launches_at_once_each_keep_their_own_graph(tmp_path):
    params = short_params(tmp_path)
    # each graph in one process (two process starts instead of ten), its nodes still talking over DDS
    # (hand-over off), where a graph sharing the other's domain would add its messages to every topic
    procs = {name: launch(tmp_path, params, name, "--processes", "one", "--handover", "off") for name in ("a", "b")}
    try:
        codes = {name: proc.wait(300) for name, proc in procs.items()}
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
                proc.wait(30)
    logs = {name: (tmp_path / f"{name}.log").read_text() for name in procs}
    assert codes == {"a": 0, "b": 0}, logs
    domains = {name: next(line for line in log.splitlines() if "graph on ROS_DOMAIN_ID" in line).split()[4]
               for name, log in logs.items()}
    assert domains["a"] != domains["b"], domains
    from ftc_core.graph import topics
    from ftc_core.recording.reader import BagReader
    steps = 3500
    for name in procs:
        doc = json.loads((tmp_path / f"{name}.json").read_text())
        assert doc["fault_time"] == pytest.approx(2.0) and doc["detection_time"] is not None, doc
        reader = BagReader(tmp_path / name / "ftc")
        for topic in topics.LOOP_TOPICS:           # one graph's messages: one per step, no stamp twice
            t = reader.joint_states(topic)[0]
            assert len(set(t.tolist())) == len(t) == reader.counts[topic], (name, topic)
            assert steps - 1 <= len(t) <= steps + 1, (name, topic, len(t))


def test_sigkill_of_the_launcher_takes_every_child_with_it(tmp_path):
    params = short_params(tmp_path)
    from ftc_core.scheme.parameter_set import load_parameter_file
    from ftc_core.analysis.runs import parameters_text
    long = tmp_path / "long.yaml"
    long.write_text(parameters_text(load_parameter_file(params).with_overrides(duration=60.0)))
    out = tmp_path / "killed"
    proc = subprocess.Popen([console_script("ftc-launch"), "--params", long, "--out", out, "--quiet",
                             "--no-figures"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while not (out / "logs" / "ftc" / "plant_sim.log").exists():
            assert time.monotonic() < deadline and proc.poll() is None, "the graph did not start"
            time.sleep(0.1)
        time.sleep(1.0)
        alive = running_with(str(out))
        assert len(alive) >= 5, alive              # the recorder and four node processes
        proc.kill()
        proc.wait(10)
        deadline = time.monotonic() + 5
        while running_with(str(out)) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert running_with(str(out)) == []
    finally:
        for pid in running_with(str(out)):
            os.kill(pid, signal.SIGKILL)


def running_with(text: str) -> list[int]:
    """Live (not zombie) processes whose command line holds `text`."""
    return [pid for pid, _ in processes_mentioning(text)]


def test_a_foreign_writer_on_a_loop_topic_is_a_warn_before_it_sends(tmp_path, domain):
    from hardening import level_of
    from probe import Probe

    from ftc_core.graph import topics
    from ftc_core.scheme.parameter_set import load_parameter_file
    from ftc_core.recording.codec import deserialize
    from ftc_core.recording.reader import BagReader
    from ftc_core.analysis.runs import load_run, parameters_text
    params = tmp_path / "short.yaml"
    params.write_text(parameters_text(load_parameter_file(PRACTICAL).with_overrides(duration=2.0)))
    # the intruder is on the domain before the graph (which shares it): every node meets it while it
    # matches the others, so a short run is no race between its discovery and the end of the run
    probe = Probe(domain, name="intruder")
    proc = None
    try:
        for topic in (topics.EVALUATION, topics.COMMAND):
            probe.publisher(topic)                     # it never sends anything
        from rosgraph_msgs.msg import Clock
        probe.node.create_publisher(Clock, topics.CLOCK, 10)
        proc = launch(tmp_path, params, "run", "--domain-id", str(domain), "--share-domain")
        assert proc.wait(300) == 0, (tmp_path / "run.log").read_text()
    finally:
        probe.close()
        if proc is not None and proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            proc.wait(30)
    warned = {}
    for _, _, data in BagReader(tmp_path / "run" / "ftc").messages([topics.DIAGNOSTICS]):
        for s in deserialize("diagnostic_msgs/msg/DiagnosticArray", data).status:
            values = {kv.key: kv.value for kv in s.values}
            if level_of(s) == "WARN" and "foreign writer on" in s.message:
                warned.setdefault(s.name, values)
    # the readers of the two topics (controller, observer: evaluation; plant, observer: command)
    assert {"controller", "plant_sim", "observer"} <= warned.keys(), warned
    assert warned["controller"][f"foreign writers {topics.EVALUATION}"] == "/intruder"
    assert warned["plant_sim"][f"foreign writers {topics.COMMAND}"] == "/intruder"
    # /clock is guarded as the loop topics are: every node on simulated time lists its foreign writer
    assert warned["observer"][f"foreign writers {topics.CLOCK}"] == "/intruder"
    assert warned["controller"][f"foreign writers {topics.CLOCK}"] == "/intruder"
    assert not any(k.startswith("rejected") for v in warned.values() for k in v)
    # the bag names it too, and a reader of the run is told
    with pytest.warns(UserWarning, match="written by other nodes"):
        run = load_run(tmp_path / "run" / "ftc")
    assert run.foreign_writers == {topics.COMMAND: ["/intruder"], topics.EVALUATION: ["/intruder"],
                                   topics.CLOCK: ["/intruder"]}


def test_a_full_disk_is_one_line(tmp_path, capsys):
    import errno

    from ftc_core.cli.common import disk_full_is_one_line

    def writes(_argv):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "summary.json"))

    def fails_otherwise(_argv):
        raise OSError(errno.EACCES, "Permission denied")

    assert disk_full_is_one_line("ftc-x")(writes)([]) == 4
    err = capsys.readouterr().err
    assert err == f"ftc-x: error: no space left on the device while writing {tmp_path / 'summary.json'}\n"
    with pytest.raises(PermissionError):               # any other OSError is not disguised as a full disk
        disk_full_is_one_line("ftc-x")(fails_otherwise)([])


def test_an_out_filled_after_the_check_is_still_refused(tmp_path, capsys):
    out = tmp_path / "taken"
    out.mkdir()
    (out / "summary.json").write_text("{}\n")          # another run wrote here since the options were read
    with pytest.raises(SystemExit) as stopped:
        make_run_directory(str(out), "ignored", "ftc-test")
    assert stopped.value.code == 2 and "already holds files" in capsys.readouterr().err
