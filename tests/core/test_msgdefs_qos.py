"""ftc_core.recording.msgdefs (message definitions in the bag) and the offered-QoS metadata."""

from __future__ import annotations

from pathlib import Path

import pytest

from ftc_core.graph import qos
from ftc_core.graph.qos import (
    CLOCK_QOS,
    DIAGNOSTICS_QOS,
    INFINITE,
    LATCHED_QOS,
    LOOP_QOS,
    QosProfile,
)
from ftc_core.recording import codec, offered_qos
from ftc_core.recording.msgdefs import message_definition, msg_file

JS, BOOL, DIAG = "sensor_msgs/msg/JointState", "std_msgs/msg/Bool", "diagnostic_msgs/msg/DiagnosticArray"
SEP = "=" * 80


def _msg_text(t: str) -> str:
    with open(msg_file(t), encoding="utf-8", newline="") as f:
        return f.read()


def test_message_definition_joint_state() -> None:
    text = message_definition(JS)
    expected = (_msg_text(JS)
                + f"\n{SEP}\nMSG: std_msgs/Header\n" + _msg_text("std_msgs/msg/Header")
                + f"\n{SEP}\nMSG: builtin_interfaces/Time\n" + _msg_text("builtin_interfaces/Time"))
    assert text == expected
    assert message_definition("sensor_msgs/JointState") is text  # cached, both spellings

    diag = message_definition(DIAG)
    heads = [line for line in diag.splitlines() if line.startswith("MSG: ")]
    assert heads == ["MSG: diagnostic_msgs/DiagnosticStatus", "MSG: diagnostic_msgs/KeyValue",
                     "MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"]
    imu = message_definition("sensor_msgs/msg/Imu")
    assert imu.count("MSG: geometry_msgs/Vector3\n") == 1  # used twice, stored once
    assert message_definition(BOOL) == _msg_text(BOOL)  # no dependencies


def test_message_definition_syntax(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    msg_dir = tmp_path / "share" / "ftc_probe_msgs" / "msg"
    msg_dir.mkdir(parents=True)
    (msg_dir / "Sample.msg").write_text(
        "# comment: Fake x\n"
        "std_msgs/Header header   # a comment: Fake y\n"
        "uint8 MODE_A=1\n"
        "string NAME=\"a b\"\n"
        "Part[<=3] parts\n"
        "Part[2] pair\n"
        "int32[5] fixed\n"
        "string<=10 label\n"
        "builtin_interfaces/Duration timeout\n")
    (msg_dir / "Part.msg").write_text("float64 x 0.5\nbuiltin_interfaces/Time t\n")
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path))
    text = message_definition("ftc_probe_msgs/msg/Sample")
    heads = [line for line in text.splitlines() if line.startswith("MSG: ")]
    assert heads == ["MSG: builtin_interfaces/Duration", "MSG: ftc_probe_msgs/Part",
                     "MSG: builtin_interfaces/Time", "MSG: std_msgs/Header"]
    assert text.startswith((msg_dir / "Sample.msg").read_text() + f"\n{SEP}\n")
    # decodable by the dynamic serializer
    data = codec.serialize("ftc_probe_msgs/Sample", {"parts": [{"x": 1.5}], "label": "hi"})
    back = codec.deserialize("ftc_probe_msgs/Sample", data)
    assert back.parts[0].x == 1.5 and back.pair[1].x == 0.5 and back.label == "hi"
    # a bare (ROS 1 style) Header means std_msgs/Header when the package has no Header.msg
    (msg_dir / "Legacy.msg").write_text("Header header\nPart p\nwstring w\n")
    heads = [line for line in message_definition("ftc_probe_msgs/Legacy").splitlines()
             if line.startswith("MSG: ")]
    assert heads == ["MSG: ftc_probe_msgs/Part", "MSG: builtin_interfaces/Time",
                     "MSG: std_msgs/Header"]
    with pytest.raises(LookupError, match="Missing"):
        message_definition("ftc_probe_msgs/msg/Missing")


def test_offered_qos_yaml_text_and_parse() -> None:
    assert offered_qos.offered_qos_yaml([LATCHED_QOS]) == (
        "- history: keep_last\n  depth: 1\n  reliability: reliable\n  durability: transient_local\n"
        "  deadline:\n    sec: 9223372036\n    nsec: 854775807\n"
        "  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n"
        "  liveliness: automatic\n"
        "  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n"
        "  avoid_ros_namespace_conventions: false")
    assert offered_qos.offered_qos_yaml([]) == "[]" and offered_qos.parse_offered_qos("[]") == []
    assert offered_qos.parse_offered_qos("") == []
    profiles = [LOOP_QOS, LATCHED_QOS, CLOCK_QOS, DIAGNOSTICS_QOS, qos.CLOCK_SUBSCRIPTION_QOS,
                QosProfile(history="keep_all", depth=0, deadline=0, lifespan=1_500_000_000,
                           liveliness="manual_by_topic", avoid_ros_namespace_conventions=True)]
    text = offered_qos.offered_qos_yaml(profiles)
    assert offered_qos.parse_offered_qos(text) == profiles
    assert "lifespan:\n    sec: 1\n    nsec: 500000000" in text
    # metadata <= v8 (integers; Foxy's Fast DDS "infinity")
    v8 = ("- history: 3\n  depth: 0\n  reliability: 2\n  durability: 1\n"
          "  deadline:\n    sec: 2147483647\n    nsec: 4294967295\n"
          "  lifespan:\n    sec: 0\n    nsec: 0\n  liveliness: 1\n"
          "  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n"
          "  avoid_ros_namespace_conventions: false")
    assert offered_qos.parse_offered_qos(v8) == [QosProfile(
        history="unknown", depth=0, reliability="best_effort", durability="transient_local",
        deadline=INFINITE, lifespan=0)]
    with pytest.raises(ValueError, match="durability"):
        QosProfile(durability="latched")


