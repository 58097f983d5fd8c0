"""What the bag tools (recorder, player, snapshot node) share: their parameters (tables in
ftc_core.parameters.tools, checked before they are declared, so that a bad value stops the tool with
one line naming the key, and declared read-only with the loop nodes' descriptors), the run metadata
their bags carry, header stamps read from CDR bytes and message classes by name."""

from __future__ import annotations

import importlib
import socket
import struct
from pathlib import Path
from typing import Any

from ftc_common.parameters import declare, given_value
from ftc_core.parameters.safe_yaml import load_bounded
from ftc_core.parameters.schema import Param, ParameterError, check_value

try:
    from ftc_core import __version__ as FTC_CORE_VERSION
except ImportError:  # pragma: no cover
    FTC_CORE_VERSION = "unknown"

_STAMP_LE = struct.Struct("<iI")
_STAMP_BE = struct.Struct(">iI")


class ParameterProblem(ParameterError):
    """A bad parameter; the message starts with the key."""


def declare_tool_parameters(node, table: list[Param]) -> dict[str, Any]:
    """Check every entry of ``table`` (the `-p`/file value, else the default; an integer for a double
    is that double) and declare it on ``node``; return the values. Raises ParameterProblem."""
    overrides = getattr(node, "_parameter_overrides", {}) or {}
    values: dict[str, Any] = {}
    for param in table:
        given = given_value(param, overrides.get(param.name))
        value = _check(param, param.default if given is None else given)
        values[param.name] = declare(node, param, value)
        if isinstance(values[param.name], list):
            values[param.name] = list(values[param.name])
    return values


def _check(param: Param, value: Any) -> Any:
    """The schema's own check of one value (an integer for a double is that double), its error keyed
    by the bare parameter name as a tool's `-p` names it."""
    try:
        return check_value(param, value, order=0, integer_doubles=True)
    except ParameterError as exc:
        raise ParameterProblem(f"{param.name}: {exc.reason}") from None


def check_topic_names(values: dict[str, Any], *keys: str) -> None:
    for key in keys:
        names = values[key] if isinstance(values[key], list) else [values[key]] if values[key] else []
        bad = [t for t in names if not t.startswith("/")]
        if bad:
            raise ParameterProblem(f"{key}: {bad} are not absolute topic names")


def header_stamp_ns(data: bytes) -> int | None:
    """The stamp of a serialized message whose first field is a std_msgs/Header or a
    builtin_interfaces/Time (sec: int32, nanosec: uint32 right after the 4-byte CDR encapsulation);
    None for a message too short to hold one."""
    if len(data) < 12:
        return None
    sec, nsec = (_STAMP_LE if data[1] & 1 else _STAMP_BE).unpack_from(data, 4)
    return sec * 1_000_000_000 + nsec


def message_class(type_name: str):
    """'sensor_msgs/msg/JointState' -> sensor_msgs.msg.JointState."""
    pkg, ns, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{ns}"), name)


def params_file_from_argv(argv: list[str]) -> str:
    """The last ``--params-file X`` after ``--ros-args`` (how a launcher hands us the preset)."""
    found = ""
    for i, arg in enumerate(argv[:-1]):
        if arg == "--params-file":
            found = argv[i + 1]
    return found


def mode_of(text: str) -> str:
    """'lockstep' / 'realtime' from the shared section of a parameter file ('' if not said)."""
    try:
        data = load_bounded(text, ros=True)
        lockstep = data["/**"]["ros__parameters"]["lockstep"]
    except Exception:  # noqa: BLE001 - any file we cannot read that way simply says nothing
        return ""
    return "lockstep" if lockstep else "realtime"


def run_metadata(node, metadata_file: str, argv: list[str]) -> dict[str, str]:
    """The ``ftc_ros`` record of a bag the node writes: who wrote it, how it was started, and the
    parameter file's text (``metadata_file``, else the ``--params-file`` of argv). Raises ParameterProblem."""
    meta = {"node": node.get_fully_qualified_name(), "ftc_core_version": FTC_CORE_VERSION,
            "host": socket.gethostname(), "command": " ".join(argv),
            "time_base": "simulated time (header stamps / clock), ns"}
    pfile = metadata_file or params_file_from_argv(argv)
    if pfile:
        try:
            text = Path(pfile).read_text(encoding="utf-8")
        except OSError as e:
            raise ParameterProblem(f"metadata_file: cannot read {pfile}: {e.strerror}") from None
        meta.update(parameters=text, parameter_file=str(Path(pfile).resolve()))
        if mode_of(text):
            meta["mode"] = mode_of(text)
    return meta
