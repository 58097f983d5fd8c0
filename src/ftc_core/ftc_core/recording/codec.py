"""CDR (de)serialization of any ROS 2 message type from its .msg definition (mcap_ros2 dynamic types),
without rclpy: what the recorder, the readers and the tests use off the hot path."""

from __future__ import annotations

import functools
from types import SimpleNamespace
from typing import Any, Mapping

import numpy as np

from ftc_core.recording.msgdefs import message_definition, normalize_type


def full_type(type_name: str) -> str:
    pkg, ns, name = normalize_type(type_name)
    return f"{pkg}/{ns}/{name}"


@functools.lru_cache(maxsize=None)
def _encoder(type_name: str):
    from mcap_ros2._dynamic import serialize_dynamic

    return serialize_dynamic(type_name, message_definition(type_name))[type_name]


@functools.lru_cache(maxsize=None)
def _decoder(type_name: str):
    from mcap_ros2._dynamic import generate_dynamic

    return generate_dynamic(type_name, message_definition(type_name))[type_name]


def _plain(v: Any) -> Any:
    """dicts -> namespaces, numpy arrays/scalars and tuples -> lists/Python scalars: what
    mcap_ros2's encoder takes (it looks a missing field up with getattr, so a dict would yield
    e.g. dict.values for a missing field named ``values``)."""
    if isinstance(v, dict):
        return SimpleNamespace(**{k: _plain(x) for k, x in v.items()})
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def serialize(type_name: str, msg: Mapping[str, Any] | Any) -> bytes:
    """CDR (little endian, with the 4-byte encapsulation header) of ``msg``, a dict of fields
    (nested dicts/lists; numpy arrays allowed) or an object with those attributes; missing fields
    take their defaults. Same bytes a Fast DDS publisher puts on the wire."""
    return _encoder(full_type(type_name))(_plain(msg) if isinstance(msg, dict) else msg)


def deserialize(type_name: str, data: bytes) -> Any:
    """Decode CDR bytes into an object with one attribute per field (mcap_ros2 dynamic types)."""
    return _decoder(full_type(type_name))(data)


