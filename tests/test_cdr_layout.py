"""graph.cdr.JointStateLayout: the nodes' fast path for a topic's JointStates must read exactly what the full
decoder reads, and hand every other message back to it."""

from __future__ import annotations

import numpy as np
import pytest

from ftc_core.graph.cdr import JointStateLayout, deserialize_joint_state, serialize_joint_state

NAMES = ["x0", "xhat1", "e0"]


@pytest.mark.parametrize("position, effort", [([1.5, -2.0, 3.25], []), ([], [7.0]), ([1.0, 2.0, 3.0], [4.0, 5.0])])
def test_layout_reads_what_the_full_decoder_reads(position, effort):
    data = serialize_joint_state(12 * 10**9 + 345, NAMES, position, effort=effort)
    stamp, got_position, got_effort = JointStateLayout(NAMES).values(data)
    full = deserialize_joint_state(data)
    assert stamp == full[0] == 12 * 10**9 + 345
    assert np.array_equal(got_position, full[3]) and np.array_equal(got_effort, full[5])


@pytest.mark.parametrize("case", ["other names", "reordered", "velocity", "truncated", "big endian", "garbage"])
def test_layout_hands_any_other_message_to_the_full_decoder(case):
    data = {
        "other names": serialize_joint_state(0, ["x0", "xhat1", "e1"], [1.0, 2.0, 3.0]),
        "reordered": serialize_joint_state(0, ["xhat1", "x0", "e0"], [1.0, 2.0, 3.0]),
        "velocity": serialize_joint_state(0, NAMES, [1.0, 2.0, 3.0], velocity=[0.5]),
        "truncated": serialize_joint_state(0, NAMES, [1.0, 2.0, 3.0])[:-4],
        "big endian": b"\x00\x00" + serialize_joint_state(0, NAMES, [1.0, 2.0, 3.0])[2:],
        "garbage": b"\x00\x01\x00\x00" + bytes(range(40)),
    }[case]
    assert JointStateLayout(NAMES).values(data) is None
