"""Shared fixtures of both wings (tests/core: ftc_core without a ROS graph; tests/graph: nodes, processes,
DDS): the repository paths, the presets, a ROS domain of a test's own and the diagnoser rig."""

from __future__ import annotations

import fcntl
import json
import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"
BIN = Path(sys.executable).parent          # the venv's bin (console scripts live there)

# the graph wing's helpers (hardening, rosgraph, probe, test_graph's launch), which the fixtures below
# import, are importable from a test of any wing
sys.path.insert(0, str(Path(__file__).resolve().parent / "graph"))

try:
    import ftc_core  # noqa: F401
except ImportError:                         # running from a checkout without the editable install
    sys.path.insert(0, str(REPO / "src" / "ftc_core"))


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels():
    """The scheme's kernels compiled (or loaded from numba's cache) once, before any test starts nodes:
    after a source edit, every node process would otherwise compile them itself at its first step."""
    from ftc_core.scheme.parameter_set import parse_parameters
    from ftc_core.scheme.warm_up import warm_up
    warm_up(parse_parameters({}))


@pytest.fixture(scope="session")
def snapshot_run(tmp_path_factory):
    """One short lockstep run through ftc-launch with the recorder and the snapshot node (1 s before the
    detection, 0.5 s after): (out directory, summary, parameters). The graph, layout, aggregator and
    snapshot tests read this one run rather than each starting a graph of its own. Under pytest-xdist
    the workers share it too: the first to ask makes it, under a lock in the directory above the workers'
    own temporary directories (this run's), and leaves its outcome there; the others wait and read that."""
    from test_graph import launch, short_params
    path, params = short_params(tmp_path_factory.mktemp("snapshot_params"))
    shared = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        shared = shared.parent
    outcome = shared / "snapshot_run.json"
    with open(shared / "snapshot_run.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)           # released when the file is closed
        if not outcome.exists():
            tmp = tmp_path_factory.mktemp("snapshot_run")
            path.write_text(path.read_text() + "snapshot:\n  ros__parameters:\n    before: 1.0\n    after: 0.5\n")
            proc, out, doc = launch(tmp, path, "--snapshots")
            outcome.write_text(json.dumps({"returncode": proc.returncode, "output": proc.stdout + proc.stderr,
                                           "out": str(out), "summary": doc}))
    made = json.loads(outcome.read_text())
    assert made["returncode"] == 0, made["output"]
    return Path(made["out"]), made["summary"], params


@pytest.fixture(scope="session")
def practical():
    from ftc_core.scheme.parameter_set import load_parameter_file
    return load_parameter_file(CONFIG / "practical.yaml")


@pytest.fixture(scope="session")
def paper():
    from ftc_core.scheme.parameter_set import load_parameter_file
    return load_parameter_file(CONFIG / "paper.yaml")


@pytest.fixture
def domain(monkeypatch):
    """A ROS domain of the hardening tests' range (90..101) for this test, localhost only."""
    from hardening import DOMAINS
    from rosgraph import domain_id
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")   # read by rclpy.init of a probe
    monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
    return domain_id(*DOMAINS)


@pytest.fixture
def rig(tmp_path, domain):
    """The diagnoser alone in lockstep, fed by a probe (tests/graph/hardening.py)."""
    from hardening import DiagnoserRig
    rig = DiagnoserRig(tmp_path, domain)
    try:
        yield rig
    finally:
        rig.close()


def console_script(name: str) -> str:
    """Path of an installed console script (ftc-sim, ...), falling back to PATH."""
    candidate = BIN / name
    return str(candidate) if candidate.exists() else name


os.environ.setdefault("PYTHONHASHSEED", "0")


def pytest_sessionfinish(session, exitstatus):
    """The tests SIGKILL nodes on purpose; remove the shared-memory segments those left behind."""
    from ftc_bringup.processes import remove_stale_shared_memory
    remove_stale_shared_memory()
