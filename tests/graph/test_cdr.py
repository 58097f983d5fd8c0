"""ftc_core.graph.cdr and ftc_core.recording.codec: CDR as rclpy and Fast DDS produce it, without rclpy; and the
nodes' fast path for a topic's JointStates (cdr.JointStateLayout), which must encode the serializer's bytes and
read what the full decoder reads."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rosgraph import domain_id

from ftc_core.graph import cdr
from ftc_core.recording import bag_writer, codec

JS, BOOL, CLOCK, DIAG = ("sensor_msgs/msg/JointState", "std_msgs/msg/Bool",
                         "rosgraph_msgs/msg/Clock", "diagnostic_msgs/msg/DiagnosticArray")


def _rclpy_cases():
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool, Header

    js = JointState(header=Header(stamp=Time(sec=3, nanosec=250), frame_id="base"),
                    name=["p", "pdot", "tau"], position=[1.0, -2.5, 3.25], velocity=[0.5],
                    effort=[])
    js_dict = {"header": {"stamp": {"sec": 3, "nanosec": 250}, "frame_id": "base"},
               "name": ["p", "pdot", "tau"], "position": np.array([1.0, -2.5, 3.25]),
               "velocity": [0.5], "effort": []}
    status = DiagnosticStatus(level=DiagnosticStatus.ERROR, name="ftc/observer", message="e0 > th",
                              hardware_id="", values=[KeyValue(key="e0", value="1.5"),
                                                      KeyValue(key="n", value="")])
    diag = DiagnosticArray(header=Header(stamp=Time(sec=1, nanosec=7), frame_id="x"),
                           status=[status, DiagnosticStatus(name="ok")])
    diag_dict = {"header": {"stamp": {"sec": 1, "nanosec": 7}, "frame_id": "x"},
                 "status": [{"level": 2, "name": "ftc/observer", "message": "e0 > th",
                             "hardware_id": "", "values": [{"key": "e0", "value": "1.5"},
                                                           {"key": "n", "value": ""}]},
                            {"name": "ok"}]}
    return [(BOOL, Bool(data=True), {"data": True}),
            (BOOL, Bool(data=False), {}),
            (CLOCK, Clock(clock=Time(sec=12, nanosec=345)), {"clock": {"sec": 12, "nanosec": 345}}),
            (CLOCK, Clock(clock=Time(sec=-2, nanosec=3)), {"clock": {"sec": -2, "nanosec": 3}}),
            (JS, js, js_dict),
            (DIAG, diag, diag_dict)]


def _joint_state_shapes():
    """(stamp_ns, names, position, velocity, effort, frame_id) covering alignment cases."""
    return [(0, [], [], [], [], ""),
            (1, ["a"], [1.0], [], [], ""),
            (1_000_000_123, ["ab", "c", "def"], [1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0],
             "odd"),
            (5 * 10**9, ["x0", "xhat_1", "dhat_1", "e0"], np.arange(4.0), [], np.ones(4), "w"),
            (-1_500_000_000, ["q"], [np.pi], [np.e], [-0.0], "abcd"),
            (42, ["u", "law"], [0.25, 1.0], [], [], "")]


def _to_rclpy_joint_state(stamp_ns, names, pos, vel, eff, frame_id):
    from builtin_interfaces.msg import Time
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Header

    sec, nsec = divmod(stamp_ns, 10**9)
    return JointState(header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=frame_id),
                      name=list(names), position=[float(v) for v in pos],
                      velocity=[float(v) for v in vel], effort=[float(v) for v in eff])


def _assert_same_cdr(ours: bytes, theirs: bytes) -> None:
    """rclpy.serialization.serialize_message (rmw_fastrtps) returns a buffer of the *estimated*
    size and leaves alignment padding uninitialized; everything else must be identical."""
    assert len(theirs) >= len(ours)
    assert theirs[:4] == ours[:4] == b"\x00\x01\x00\x00"
    diff = [i for i in range(len(ours)) if ours[i] != theirs[i]]
    assert all(ours[i] == 0 for i in diff), (ours.hex(), theirs.hex())


def test_cdr_matches_rclpy() -> None:
    serialization = pytest.importorskip("rclpy.serialization")
    for type_name, msg, as_dict in _rclpy_cases():
        ours = codec.serialize(type_name, as_dict)
        if type_name == CLOCK:
            c = as_dict["clock"]
            assert cdr.serialize_clock(c["sec"] * 10**9 + c["nanosec"]) == ours
        _assert_same_cdr(ours, serialization.serialize_message(msg))
        assert serialization.deserialize_message(ours, type(msg)) == msg
        ours_back = codec.deserialize(type_name, serialization.serialize_message(msg))
        assert codec.serialize(type_name, ours_back) == ours


def test_fast_joint_state_serializer() -> None:
    serialization = pytest.importorskip("rclpy.serialization")
    from sensor_msgs.msg import JointState

    for stamp, names, pos, vel, eff, frame in _joint_state_shapes():
        fast = cdr.serialize_joint_state(stamp, names, pos, vel, eff, frame_id=frame)
        sec, nsec = divmod(stamp, 10**9)
        generic = codec.serialize(JS, {"header": {"stamp": {"sec": sec, "nanosec": nsec},
                                                "frame_id": frame},
                                     "name": names, "position": pos, "velocity": vel,
                                     "effort": eff})
        assert fast == generic
        msg = _to_rclpy_joint_state(stamp, names, pos, vel, eff, frame)
        _assert_same_cdr(fast, serialization.serialize_message(msg))
        assert serialization.deserialize_message(fast, JointState) == msg
        got = cdr.deserialize_joint_state(serialization.serialize_message(msg))
        assert got[:3] == (stamp, frame, list(names))
        for a, b in zip(got[3:], (pos, vel, eff)):
            np.testing.assert_array_equal(a, np.asarray(b, dtype=float))


def test_cdr_equals_fast_dds_wire_bytes() -> None:
    """What a real publisher sends (and ros2 bag record stores) is byte-identical to ours."""
    rclpy = pytest.importorskip("rclpy")
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile

    cases = [(t, m, codec.serialize(t, d)) for t, m, d in _rclpy_cases()]
    cases += [(JS, _to_rclpy_joint_state(*s), cdr.serialize_joint_state(*s[:5], frame_id=s[5]))
              for s in _joint_state_shapes()]
    old = os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE")
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    context = rclpy.Context()
    # a claimed id (above 101 the ports reach the ephemeral range; 100 and 101 are the hardening tests')
    rclpy.init(context=context, domain_id=domain_id(60, 89))
    try:
        node = rclpy.create_node("ftc_bag_wire_check", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        qos = QoSProfile(depth=len(cases), durability=DurabilityPolicy.TRANSIENT_LOCAL)
        received: dict[int, bytes] = {}
        keep = []
        for i, (_, msg, _) in enumerate(cases):
            topic = f"/ftc_bag_wire/m{i}"
            keep.append(node.create_subscription(
                type(msg), topic, lambda raw, i=i: received.setdefault(i, raw), qos, raw=True))
            node.create_publisher(type(msg), topic, qos).publish(msg)
        deadline = time.monotonic() + 20
        while len(received) < len(cases) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
        if old is None:
            os.environ.pop("ROS_AUTOMATIC_DISCOVERY_RANGE", None)
        else:
            os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = old
    if not received:
        pytest.skip("no DDS delivery on this machine")
    assert len(received) == len(cases)
    for i, (type_name, _, ours) in enumerate(cases):
        assert received[i] == ours, (type_name, received[i].hex(), ours.hex())


def test_bag_module_does_not_import_rclpy() -> None:
    code = ("import sys, ftc_core.recording.codec as b\n"
            "b.deserialize('std_msgs/Bool', b.serialize('std_msgs/Bool', {'data': True}))\n"
            "assert 'rclpy' not in sys.modules, 'rclpy imported'\n")
    src = Path(bag_writer.__file__).resolve().parents[1]
    env = {**os.environ,
           "PYTHONPATH": os.pathsep.join([str(src), os.environ.get("PYTHONPATH", "")])}
    subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=60)


LAYOUT_NAMES = ["x0", "xhat1", "e0"]


@pytest.mark.parametrize("field", ["position", "effort"])
@pytest.mark.parametrize("names, frame_id", [(LAYOUT_NAMES, ""), (["u"], ""), ([f"name{i}" for i in range(22)], "f"),
                                             (["ab", "c", "defgh"], "abcde")])
def test_layout_encodes_the_serializer_bytes_and_reads_what_the_full_decoder_reads(field, names, frame_id):
    values = np.linspace(-2.5, 3.25, len(names))
    stamp = 12 * 10**9 + 345
    data = cdr.serialize_joint_state(stamp, names, values if field == "position" else [],
                                     effort=values if field == "effort" else [], frame_id=frame_id)
    layout = cdr.JointStateLayout(names, field, frame_id)
    assert layout.encode(stamp, values) == data
    layout.values[:] = values                         # the values written in place, then stamped
    assert layout.stamped(stamp) == data
    got_stamp, got = layout.decode(data)
    full = cdr.deserialize_joint_state(data)
    assert got_stamp == full[0] == stamp
    assert np.array_equal(got, full[3] if field == "position" else full[5]) and np.array_equal(got, values)


def test_layout_refuses_to_encode_another_number_of_values():
    with pytest.raises(ValueError, match="expected 3 values"):
        cdr.JointStateLayout(LAYOUT_NAMES).encode(0, [1.0, 2.0])


@pytest.mark.parametrize("case", ["other names", "reordered", "velocity", "effort too", "short", "truncated",
                                  "big endian", "garbage"])
def test_layout_hands_any_other_message_to_the_full_decoder(case):
    data = {
        "other names": cdr.serialize_joint_state(0, ["x0", "xhat1", "e1"], [1.0, 2.0, 3.0]),
        "reordered": cdr.serialize_joint_state(0, ["xhat1", "x0", "e0"], [1.0, 2.0, 3.0]),
        "velocity": cdr.serialize_joint_state(0, LAYOUT_NAMES, [1.0, 2.0, 3.0], velocity=[0.5]),
        "effort too": cdr.serialize_joint_state(0, LAYOUT_NAMES, [1.0, 2.0, 3.0], effort=[0.5]),
        "short": cdr.serialize_joint_state(0, LAYOUT_NAMES, [1.0, 2.0]),
        "truncated": cdr.serialize_joint_state(0, LAYOUT_NAMES, [1.0, 2.0, 3.0])[:-4],
        "big endian": b"\x00\x00" + cdr.serialize_joint_state(0, LAYOUT_NAMES, [1.0, 2.0, 3.0])[2:],
        "garbage": b"\x00\x01\x00\x00" + bytes(range(40)),
    }[case]
    assert cdr.JointStateLayout(LAYOUT_NAMES).decode(data) is None
