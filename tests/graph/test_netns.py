"""The graph split across two hosts, made here as two network namespaces joined by a veth pair: plant_sim
and controller on host A, observer, diagnoser and recorder on host B. DDS runs over UDP only
(config/fastdds_udp_only.xml: no shared-memory transport, which could otherwise join processes of one
machine whatever their network namespace; the link byte counters show the samples crossed it) with discovery
the ROS 2 way (ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET, multicast over the link; or LOCALHOST with ROS_STATIC_PEERS).

- lockstep: the two-host recording equals the one-host one (ftc-launch) step for step, and the
  messages crossed the link (its byte counters);
- realtime: the link cut for half a second is reported STALE by the nodes of host B, and the loop
  resumes (a whole second open-loop can drive the scheme out of its bound: see the test).

Group `netns` (pytest.ini), deselected by default: it needs root and iproute2, changes the network
configuration of the machine while it runs (two namespaces, removed afterwards), and its realtime half
is load-sensitive like the `realtime` group. Run it with `bash scripts/test.sh -m netns`.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
import warnings
from pathlib import Path

import pytest
from conftest import CONFIG
from hardening import NODES
from rosgraph import ros_env, start, stop, wait_for_line
from test_graph import launch, short_params

from ftc_core.graph import topics
from ftc_core.scheme.parameter_set import load_parameter_file
from ftc_core.recording.codec import deserialize
from ftc_core.recording.reader import BagReader
from ftc_core.analysis.runs import compare, load_run, parameters_text

pytestmark = pytest.mark.netns

HOSTS = {"a": ("plant_sim", "controller"), "b": ("observer", "diagnoser")}   # the recorder: on b
SUBNET = "10.244.{}.{}/24"
DOMAIN = 44            # each namespace is a network of its own: no other graph can meet this one


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30, check=False)


def _why_not() -> str | None:
    if os.geteuid() != 0:
        return "needs root (ip netns, veth)"
    if shutil.which("ip") is None:
        return "needs iproute2 (ip)"
    probe = f"ftcprobe{os.getpid()}"
    made = _ip("netns", "add", probe)
    _ip("netns", "del", probe)
    return None if made.returncode == 0 else f"ip netns add failed: {made.stderr.strip()}"


class Hosts:
    """Two network namespaces joined by a veth pair, each with a route for DDS's multicast discovery."""

    def __init__(self):
        tag = f"{os.getpid() % 100000}"
        self.ns = {h: f"ftc{h}{tag}" for h in HOSTS}
        self.dev = {h: f"vftc{h}{tag}" for h in HOSTS}
        self.net = os.getpid() % 200 + 20                 # 10.244.<net>.0/24
        try:
            for h, ns in self.ns.items():
                self._check("netns", "add", ns)
            self._check("link", "add", self.dev["a"], "netns", self.ns["a"], "type", "veth",
                        "peer", "name", self.dev["b"], "netns", self.ns["b"])
            for i, h in enumerate(HOSTS, start=1):
                ns, dev = self.ns[h], self.dev[h]
                self._check("-n", ns, "addr", "add", SUBNET.format(self.net, i), "dev", dev)
                self._check("-n", ns, "link", "set", "lo", "up")
                self._check("-n", ns, "link", "set", dev, "up")
                self._check("-n", ns, "route", "add", "224.0.0.0/4", "dev", dev)
        except BaseException:
            self.close()
            raise

    @staticmethod
    def _check(*args: str) -> None:
        done = _ip(*args)
        assert done.returncode == 0, f"ip {' '.join(args)}: {done.stderr.strip()}"

    def command(self, host: str, cmd: list) -> list:
        return ["ip", "netns", "exec", self.ns[host], *map(str, cmd)]

    def address(self, host: str) -> str:
        return SUBNET.format(self.net, list(HOSTS).index(host) + 1).split("/")[0]

    def link(self, up: bool) -> None:
        self._check("-n", self.ns["a"], "link", "set", self.dev["a"], "up" if up else "down")

    def bytes_sent(self, host: str) -> int:
        out = _ip("-n", self.ns[host], "-s", "-j", "link", "show", "dev", self.dev[host])
        return json.loads(out.stdout)[0]["stats64"]["tx"]["bytes"]

    def close(self) -> None:
        for ns in self.ns.values():
            _ip("netns", "del", ns)          # takes the veth pair with it


@pytest.fixture
def hosts():
    reason = _why_not()
    if reason:
        pytest.skip(reason)
    h = Hosts()
    try:
        yield h
    finally:
        h.close()


def host_env(hosts: Hosts, host: str, discovery: str) -> dict[str, str]:
    """`subnet`: multicast discovery over the link; `static_peers`: this host's own nodes and the other host
    only (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, ROS_STATIC_PEERS=its address), no multicast."""
    env = ros_env(DOMAIN, FASTRTPS_DEFAULT_PROFILES_FILE=str(CONFIG / "fastdds_udp_only.xml"))
    env.pop("ROS_STATIC_PEERS", None)
    if discovery == "subnet":
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
    else:
        other = next(h for h in HOSTS if h != host)
        env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_STATIC_PEERS=hosts.address(other))
    return env


def recorded_until(log: Path) -> float:
    """The simulated time of the recorder's last progress line ('recorder: t=1.234 ...'), -1 before one."""
    times = [float(line.split("t=", 1)[1].split()[0]) for line in log.read_text(errors="replace").splitlines()
             if line.startswith("recorder: t=")]
    return max(times, default=-1.0)


def run_split_graph(hosts: Hosts, params_path: Path, out: Path, mode: str, during=None,
                    discovery: str = "subnet") -> Path:
    """Recorder and observer, diagnoser on host b, controller and plant (last: it drives) on host a,
    as ftc-launch starts them; `during(hosts)` runs once the recorder has passed t = 3 s (after the
    start-up transient). The bag."""
    params = load_parameter_file(params_path)
    p = params["plant_sim"]
    end = (round(p["duration"] / p["dt"]) - 1) * p["dt"]
    env = {h: host_env(hosts, h, discovery) for h in HOSTS}
    bag = out / "bag"
    common = ["--ros-args", "--params-file", params_path]
    recorder = [NODES["recorder"], *common, "-p", f"output:={bag}", "-p", f"graph_mode:={mode}",
                "-p", f"metadata_file:={params_path}", "-p", f"end_time:={end!r}",
                "-p", "end_topics:=[" + ",".join(topics.LOOP_TOPICS + (topics.CLOCK,)) + "]"]
    procs = [start(hosts.command("b", recorder), env["b"], log=out / "recorder.log")]
    try:
        assert wait_for_line(out / "recorder.log", f"recording {topics.COMMAND}", 30, procs[0])
        for host in ("b", "a"):
            for role in HOSTS[host][::-1]:
                cmd = [NODES[role], *common, "-p", "wait_for_recorder:=true"]
                procs.append(start(hosts.command(host, cmd), env[host], log=out / f"{role}.log"))
        if during is not None:
            deadline = time.monotonic() + 60
            while recorded_until(out / "recorder.log") < 3.0:   # progress lines come every 2 s of wall time
                assert time.monotonic() < deadline and procs[0].poll() is None, _logs(out)
                time.sleep(0.1)
            during(hosts)
        deadline = time.monotonic() + 180
        while procs[0].poll() is None:           # the recorder ends at the last step; a node must not fail
            assert not [p for p in procs[1:] if p.poll() not in (None, 0)], _logs(out)
            assert time.monotonic() < deadline, _logs(out)
            time.sleep(0.1)
        assert procs[0].returncode == 0, _logs(out)
        assert procs[-1].wait(30) == 0, _logs(out)
    finally:
        stop(*procs)
    return bag


def _logs(out: Path) -> str:
    return "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-1500:]}" for p in sorted(out.glob("*.log")))


@pytest.fixture(scope="module")
def one_host(tmp_path_factory):
    """The short lockstep scenario through ftc-launch on one host: (its parameter file, its bag)."""
    if _why_not():
        pytest.skip(_why_not())
    tmp = tmp_path_factory.mktemp("one_host")
    params_path, _ = short_params(tmp)
    proc, out, _ = launch(tmp, params_path, name="one_host")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return params_path, out / "ftc"


@pytest.mark.parametrize("discovery", ["subnet", "static_peers"])
def test_lockstep_split_across_two_hosts_equals_one_host(one_host, hosts, tmp_path, discovery):
    params_path, one_host_bag = one_host
    sent_before = hosts.bytes_sent("a")
    bag = run_split_graph(hosts, params_path, tmp_path, "lockstep", discovery=discovery)
    a, b = load_run(one_host_bag), load_run(bag)
    diff = compare(a, b)
    assert diff["same_steps"] and a.steps == 3500 and diff["detection_agrees"], diff
    assert diff["max"] == 0.0, diff
    # what host b recorded of host a's topics (clock, state, measurement, command) came over the link
    assert hosts.bytes_sent("a") - sent_before > 2_000_000       # 7.5 MB measured


def realtime_params(tmp_path: Path) -> Path:
    """dt = 5 ms and timeouts of 0.2 s, as the realtime group's tests use on this 2-core machine; no decision."""
    params = load_parameter_file(CONFIG / "practical.yaml").with_overrides(dt=0.005, lockstep=False, duration=8.0)
    params = params.with_overrides(node="plant_sim", command_timeout=0.2)
    params = params.with_overrides(node="diagnoser", arm_time=1000.0)
    for role in ("observer", "diagnoser", "controller"):
        params = params.with_overrides(node=role, input_timeout=0.2)
    path = tmp_path / "realtime.yaml"
    path.write_text(parameters_text(params))
    return path


def test_realtime_link_cut_is_stale_and_the_loop_resumes(hosts, tmp_path):
    def cut_link(h: Hosts) -> None:
        # 0.5 s, not a whole second: that long open-loop (safe_command 0), the plant drifts far enough for
        # the resumed controller to leave its bound in some runs (the divergence guard then stops it, exit 3,
        # as designed; seen here in 1 run of 3), which is the scheme's limit, not the link's
        h.link(False)
        time.sleep(0.5)
        h.link(True)

    params_path = realtime_params(tmp_path)
    bag = run_split_graph(hosts, params_path, tmp_path, "realtime", during=cut_link)   # the recorder saw the end
    reader = BagReader(bag)
    levels = [(status.level, status.message) for _, _, data in reader.messages([topics.DIAGNOSTICS])
              for status in deserialize(topics.topic(topics.DIAGNOSTICS).type, data).status
              if status.name == "observer"]
    stale = [i for i, (level, message) in enumerate(levels) if level == 3 and topics.COMMAND in message]
    assert stale, f"the observer never reported {topics.COMMAND} STALE: {levels}"
    assert any(level == 0 for level, _ in levels[stale[-1] + 1:]), f"the observer stayed STALE: {levels}"
    assert f"{topics.COMMAND} back after" in (tmp_path / "observer.log").read_text()
    with warnings.catch_warnings():      # realtime: the steps a node skipped while its inputs were stale
        warnings.simplefilter("ignore", UserWarning)
        run = load_run(bag)
    # the loop went on to the last step, under the control law again
    assert run.t[-1] == pytest.approx(8.0 - 0.005) and run.u[-1] != 0.0
