"""A bad parameter file, override or run-time change: one line naming the key, or a refusal with the
reason; nothing started, nothing changed."""

from __future__ import annotations

import subprocess

import pytest
from conftest import CONFIG, console_script
from hardening import NODES, diagnoser_inputs, processes_mentioning
from rosgraph import ros_env

from ftc_core.graph import topics

# --- 4. parameters ------------------------------------------------------------------------------

def _edit(text: str, old: str, new: str) -> str:
    assert text.count(old) == 1, old
    return text.replace(old, new)


PRACTICAL = (CONFIG / "practical.yaml").read_text()
BAD_FILES = {   # case: (file text, the key the line must name, words of the reason)
    "unknown key": (_edit(PRACTICAL, "    window: 1.0\n", "    window: 1.0\n    windw: 2.0\n"),
                    "diagnoser.windw", "unknown key"),
    "wrong type": (_edit(PRACTICAL, "    window: 1.0\n", "    window: fast\n"), "diagnoser.window",
                   "expected a number"),
    "integer for a double": (_edit(PRACTICAL, "    window: 1.0\n", "    window: 1\n"), "diagnoser.window",
                             "expected a double"),
    "out of range": (_edit(PRACTICAL, "    threshold: 0.001962\n", "    threshold: -0.5\n"),
                     "diagnoser.threshold", "must be > 0"),
    "inconsistent": (_edit(PRACTICAL, "    window: 1.0\n", "    window: 20.0\n"), "window",
                     "exceeds max_window"),
    "missing value": (_edit(PRACTICAL, "    window: 1.0\n", "    window:\n"), "diagnoser.window",
                      "expected a number, got None"),
    "wrong array length": (_edit(PRACTICAL, "    kappa: [16.7, 4.9, 2.8, 0.15]\n", "    kappa: [16.7, 4.9]\n"),
                           "kappa", "expected 4 entries"),
    "not YAML": (_edit(PRACTICAL, "    window: 1.0\n", "    window: [1.0\n"), "not valid YAML", "line"),
    "unknown section": (PRACTICAL + "diagnoserr:\n  ros__parameters:\n    window: 1.0\n", "diagnoserr",
                        "unknown node"),
}


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_bad_parameter_file_stops_the_node_with_one_line(case, tmp_path, domain):
    text, key, reason = BAD_FILES[case]
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    env = ros_env(domain)
    proc = subprocess.run([NODES["diagnoser"], "--ros-args", "--params-file", path], env=env,
                          capture_output=True, text=True, timeout=30)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert len(lines) == 1, proc.stderr
    assert key in lines[0] and reason in lines[0], lines[0]
    assert "Traceback" not in proc.stdout + proc.stderr


@pytest.mark.parametrize("role", ["plant_sim", "observer", "controller"])
def test_every_node_refuses_an_unknown_key_in_its_section(role, tmp_path, domain):
    path = tmp_path / "bad.yaml"
    path.write_text(_edit(PRACTICAL, f"{role}:\n  ros__parameters:\n",
                          f"{role}:\n  ros__parameters:\n    not_a_key: 1.0\n"))
    proc = subprocess.run([NODES[role], "--ros-args", "--params-file", path], env=ros_env(domain),
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().count("\n") == 0 and f"'{role}.not_a_key': unknown key" in proc.stderr


@pytest.mark.parametrize("override, words", [
    ("bogus:=1.0", "parameter 'bogus': unknown key for node 'diagnoser'"),
    ("wait_for_recorder:=maybe", "parameter 'wait_for_recorder': expected true or false, got 'maybe'"),
    ("dt:=0.5", "parameter 'dt': must be <= 0.1, got 0.5"),
])
def test_bad_command_line_override_stops_the_node(override, words, tmp_path, domain):
    proc = subprocess.run([NODES["diagnoser"], "--ros-args", "--params-file", CONFIG / "practical.yaml",
                           "-p", override], env=ros_env(domain), capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and words in proc.stderr, proc.stderr
    assert proc.stderr.strip().count("\n") == 0, proc.stderr


def test_recorder_without_output_stops_with_one_line(tmp_path, domain):
    proc = subprocess.run([NODES["recorder"], "--ros-args", "-p", "compression:=zstd"], env=ros_env(domain),
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and "output: required" in proc.stderr, proc.stderr


def test_launcher_refuses_a_bad_file_before_starting_anything(tmp_path, domain):
    text, key, reason = BAD_FILES["out of range"]
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    out = tmp_path / "run"
    proc = subprocess.run([console_script("ftc-launch"), "--params", path, "--out", out, "--domain-id",
                           str(domain), "--quiet", "--no-figures"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert proc.stderr.strip().count("\n") == 0 and key in proc.stderr and reason in proc.stderr
    assert not (out / "ftc").exists() and not processes_mentioning(str(path))



def test_runtime_parameter_changes_are_validated(rig):
    P_TH = topics.EVALUATION_NAMES.index("P_th")
    WINDOW = topics.EVALUATION_NAMES.index("window")
    inputs = diagnoser_inputs(30)
    rig.feed(inputs[:10], 0)
    assert all(v[P_TH] == 0.001962 for _, v in rig.evaluations())

    refused = {
        "threshold": (-1.0, "parameter 'threshold': must be > 0, got -1.0"),
        "window": (20.0, "parameter 'window': 20.0 exceeds max_window 10.0"),
        "arm_time": (-3.0, "Parameter arm_time out of range Min: 0.0"),      # rclpy's range check
        "max_window": (20.0, "read-only"),
    }
    for name, (value, reason) in refused.items():
        (result,) = rig.probe.set_parameters("diagnoser", **{name: value})
        assert not result.successful and reason in result.reason, (name, result.reason)
    (result,) = rig.probe.set_parameters("diagnoser", threshold="high")      # wrong type
    assert not result.successful and "Wrong parameter type" in result.reason, result.reason    # rclpy's
    (result,) = rig.probe.set_parameters("diagnoser", no_such_parameter=1.0)
    assert not result.successful, result.reason
    assert rig.probe.get_parameter("diagnoser", "threshold") == 0.001962
    assert rig.probe.get_parameter("diagnoser", "window") == 1.0
    rig.feed(inputs[10:20], 10)
    assert all(v[P_TH] == 0.001962 and v[WINDOW] == 1.0 for _, v in rig.evaluations()), "a refused value applied"

    (result,) = rig.probe.set_parameters("diagnoser", threshold=0.5)
    assert result.successful, result.reason
    (result,) = rig.probe.set_parameters("diagnoser", window=2.0)
    assert result.successful, result.reason
    rig.feed(inputs[20:21], 20)
    k, values = rig.evaluations()[20]
    assert k == 20 and values[P_TH] == 0.5 and values[WINDOW] == 2.0
    assert rig.probe.get_parameter("diagnoser", "threshold") == 0.5
    assert "applied threshold = 0.5, window = 2.0" in rig.log
    level, message, values = rig.latest_status(lambda s: s[2].get("P_th") == "0.5")
    # WARN only for the probe, a foreign writer of the diagnoser's inputs; nothing rejected
    assert level == "WARN" and message.endswith("; foreign writer on /ftc/observer/estimate, /ftc/plant/measurement")
    assert values["window"] == "2.0" and not any(k.startswith("rejected") for k in values)
    assert rig.proc.poll() is None


