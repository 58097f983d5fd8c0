"""What a run of the graph is made of: the processes of a layout, each with its package, executable
and arguments, and the recorder's arguments with its end criterion. ftc-launch and
launch/graph.launch.py start the graph from this one plan.

Light on purpose (the standard library, PyYAML and ftc_core's graph and schema tables): a launch file
runs it in the launch system's own Python, without numpy or numba."""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import yaml

from ftc_core.graph import topics
from ftc_core.graph.roles import CONTAINER, ROLES
from ftc_core.parameters.schema import SCHEMA, SHARED, parse_yaml

#: How the loop nodes are placed in processes (each group one process; the plant's group last, since
#: it drives the run). `separate`: one process per node, as on a robot where each runs on its own;
#: `plant-apart`: the plant in one process (as real hardware would be), the scheme's three nodes composed in
#: another; `one`: all four composed in one process (fastest, one message hop costs 10-13 us instead of
#: 140-180 us between processes).
PROCESS_LAYOUTS = {
    "separate": (("observer",), ("diagnoser",), ("controller",), ("plant_sim",)),
    "plant-apart": (("observer", "diagnoser", "controller"), ("plant_sim",)),
    "one": (("observer", "diagnoser", "controller", "plant_sim"),),
}


class Executable(NamedTuple):
    package: str
    executable: str
    arguments: tuple[str, ...]    # before --ros-args: the roles a container hosts


def layout_groups(layout: str, loop_nodes) -> tuple[tuple[str, ...], ...]:
    """The processes of `layout`; with robot_adapter among the loop nodes, the plant's place is taken by
    the MuJoCo robot on ros2_control topics (still last: it drives the run), and the adapter runs beside
    the observer, diagnoser and controller, as on a robot (docs/robot.md)."""
    groups = PROCESS_LAYOUTS[layout]
    if "robot_adapter" not in loop_nodes:
        return groups
    groups = [tuple("mujoco_plant" if role == "plant_sim" else role for role in group) for group in groups]
    beside = next((i for i, group in enumerate(groups) if len(group) > 1 and "observer" in group), None)
    if beside is None:                   # the adapter in a process of its own, started before the robot's
        return tuple(groups[:-1]) + (("robot_adapter",), groups[-1])
    groups[beside] = tuple(role for role in groups[beside] if role != "mujoco_plant") + ("robot_adapter",) + (
        ("mujoco_plant",) if "mujoco_plant" in groups[beside] else ())
    return tuple(groups)


def hosting_the_recorder(groups: tuple[tuple[str, ...], ...], beside: str = "observer") -> tuple[tuple[str, ...], ...]:
    """`groups` with the recorder in the process of `beside` (`--recorder hosted`): composed with the loop
    nodes there, it reads the loop from the process's hand-over instead of DDS. It comes first, so that its
    bag is open before the process makes its loop nodes."""
    if not any(beside in group for group in groups):
        raise ValueError(f"no process hosts {beside}")
    return tuple(("recorder", *group) if beside in group else group for group in groups)


#: Where the recorder runs: in the composed process of the observer (`hosted`, reading the loop from the
#: process's hand-over), or in a process of its own (`apart`, the only place in `separate`).
RECORDER_PLACES = ("hosted", "apart")


def recorder_place(layout: str, recorder: str | None = None) -> str:
    """`recorder` checked against `layout`, or the layout's default when None: hosted in a composed layout,
    apart in `separate`. ValueError, its text starting with `recorder`, for a place that is not one, or
    hosted in `separate`."""
    if recorder is None:
        return "apart" if layout == "separate" else "hosted"
    if recorder not in RECORDER_PLACES:
        raise ValueError(f"{recorder} is not a place of the recorder ({' or '.join(RECORDER_PLACES)})")
    if recorder == "hosted" and layout == "separate":
        raise ValueError("hosted needs a composed layout (plant-apart or one), not separate")
    return recorder


def run_groups(layout: str, loop_nodes, recorder: str | None = None, beside: str = "observer"
               ) -> tuple[tuple[str, ...], ...]:
    """The node processes of a run, as ftc-launch and the launch file start them: layout_groups, and with
    the recorder hosted (recorder_place) the recorder first in the process of `beside`; apart, the recorder
    is in none of them (it gets a process of its own)."""
    groups = layout_groups(layout, loop_nodes)
    return hosting_the_recorder(groups, beside) if recorder_place(layout, recorder) == "hosted" else groups


def recorder_host(groups: tuple[tuple[str, ...], ...]) -> str | None:
    """The group_name of the process of `groups` that hosts the recorder, None when it runs apart."""
    return next((group_name(group) for group in groups if "recorder" in group), None)


def group_name(roles: tuple[str, ...]) -> str:
    """A process's name in logs and messages: its role, or its roles joined by '+' when composed."""
    return "+".join(roles)


def executable(name: str) -> Executable:
    """The executable of one role, or of the container hosting the roles `name` joins with '+'."""
    roles = tuple(name.split("+"))
    if len(roles) > 1:
        return Executable(CONTAINER.package, CONTAINER.executable, roles)
    return Executable(ROLES[name].package, ROLES[name].executable, ())


def node_arguments(params_file: str | Path, snapshots: bool = False) -> list[str]:
    """ROS arguments of every loop node: the parameter file, and wait for the recorder (and the
    snapshot node) before the first step, so that the bag holds the run from its start."""
    return (["--params-file", str(params_file), "-p", "wait_for_recorder:=true"]
            + (["-p", "wait_for_snapshot:=true"] if snapshots else []))


def text_parameter(name: str, value) -> list[str]:
    """`-p name:="value"`: rcl reads a -p value as YAML, so a path with ': ', ' #', brackets or a word like
    'yes' would become a mapping, a comment, a list or a bool; a double-quoted YAML scalar is the text."""
    return ["-p", f"{name}:={json.dumps(str(value), ensure_ascii=False)}"]


def recorder_end_args(end_topics, end_time: float) -> list[str]:
    """Recorder arguments: finish once every one of `end_topics` has a message stamped >= end_time."""
    return ["-p", f"end_time:={end_time!r}", "-p", f"end_topics:=[{','.join(end_topics)}]"]


def recorder_arguments(params_file: str | Path, *, dt: float, duration: float, lockstep: bool) -> list[str]:
    """ROS arguments of the recorder of a run (its `output` aside): every loop topic and /clock until the
    run's last step, the graph's QoS from the start, the parameter file in the bag's metadata."""
    steps = int(round(duration / dt))
    return (["--params-file", str(params_file)]
            + recorder_end_args(topics.LOOP_TOPICS + (topics.CLOCK,), (steps - 1) * dt)
            + ["-p", f"graph_mode:={'lockstep' if lockstep else 'realtime'}", *text_parameter("metadata_file", params_file)])


def hosted_recorder_arguments(recorder_args: list[str]) -> list[str]:
    """The recorder's arguments for a process it shares with loop nodes: each `-p` addressed to the
    recorder node (a plain one would set the parameter of every node there)."""
    args, rest = [], iter(recorder_args)
    for arg in rest:
        args += [arg, f"recorder:{next(rest)}" if arg == "-p" else next(rest)]
    return args


def run_timing(params_file: str | Path) -> dict:
    """dt, duration and lockstep of plant_sim as the file gives them (else the schema's defaults), for
    a launch file that has not loaded it. Not a check of the file: the nodes check it when they start
    (and exit 2 with one line on a bad one). ValueError names the file when it is not a mapping."""
    return _plant_values(params_file, ("dt", "duration", "lockstep"))


def file_run_groups(params_file: str | Path, layout: str, recorder: str | None = None
                    ) -> tuple[tuple[str, ...], ...]:
    """run_groups for the loop nodes the file names (the robot's when robot_adapter is among them), read as
    run_timing reads the file: the processes ftc-launch starts for it."""
    return run_groups(layout, _plant_values(params_file, ("loop_nodes",))["loop_nodes"], recorder)


def _plant_values(params_file: str | Path, keys) -> dict:
    """The shared parameters `keys` of plant_sim: its own section, else the file's /** section, else the
    schema's default."""
    text = Path(params_file).read_text()
    try:
        document = parse_yaml(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"parameter file '{params_file}': not valid YAML ({exc})") from None
    if not isinstance(document, dict):
        raise ValueError(f"parameter file '{params_file}': expected a mapping of node names to 'ros__parameters'")

    def section(name):
        body = document.get(name) or document.get(name.lstrip("/")) or {}
        return body.get("ros__parameters", {}) if isinstance(body, dict) else {}

    shared, plant = section(SHARED), section("plant_sim")
    defaults = {p.name: p.default for p in SCHEMA[SHARED]}
    return {key: plant.get(key, shared.get(key, defaults[key])) for key in keys}
