"""The parameter schema: the table of every node's parameters and the checks that need no model.

One table (`SCHEMA`) says, for every parameter of every node, its type, default, range and whether
it may change while running. The rclpy nodes declare their parameters from it (with descriptors),
and the offline tools load the same ``ros__parameters`` YAML file; the loader, which adds the
parameters and checks of the plant model a file names, is ftc_core.scheme.parameter_set (the models
use this table, so it knows none of them).

File layout (ROS 2 form)::

    /**:            # shared by every node
      ros__parameters: {dt: 0.001, order: 3, ...}
    observer:
      ros__parameters: {kappa: [...], ...}
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import yaml

SHARED = "/**"
NODES = ("plant_sim", "observer", "diagnoser", "controller")
# A node that may stand in the plant's place: the adapter to a ros2_control robot (src/ftc_robot). Its
# section is optional and checked when present; the offline tools do not use it.
ROBOT_ADAPTER = "robot_adapter"
# Sections a parameter file may hold besides the loop nodes (tools with parameters of their own).
TOOL_SECTIONS = ("recorder", "player", "snapshot")

N = "n"        # array of length order
N1 = "n+1"     # array of length order + 1


class ParameterError(ValueError):
    """A parameter file or value is invalid. The message names the key and the reason."""

    def __init__(self, message: str, reason: str | None = None):
        super().__init__(message)
        self.reason = message if reason is None else reason   # the message without its key


@dataclass(frozen=True)
class Param:
    name: str
    type: str                      # 'double', 'integer', 'bool', 'string', 'double_array', 'string_array'
    default: Any
    description: str
    min: float | None = None       # inclusive bounds; for arrays, bounds of every entry
    max: float | None = None
    length: str | None = None      # N, N1 or None (free) for arrays
    choices: tuple[str, ...] = ()  # for strings (every entry, for string arrays)
    read_only: bool = True         # False: may be changed at run time with `ros2 param set`
    positive: bool = False         # strictly > 0 (every entry, for arrays)


def _p(*args, **kw) -> Param:
    return Param(*args, **kw)


PI_2 = math.pi / 2

# --- shared by all nodes (the /** section) -------------------------------------------------------
_SHARED = [
    # dt > 0 on a grid of whole nanoseconds is dt >= 1 ns: a closed bound, exact as a FloatingPointRange
    _p("dt", "double", 1e-3, "sampling period of the loop [s]; every node steps at t_k = k dt", min=1e-9, max=0.1),
    _p("order", "integer", 3, "system order n of (1)", min=1, max=10),
    _p("lockstep", "bool", True, "lockstep (deterministic) or realtime loop"),
    _p("duration", "double", 40.0, "scenario length [s]; the plant stops after duration/dt steps", positive=True),
    _p("ftc_enabled", "bool", True, "switch observer (44) and controller (51) when the fault flag rises"),
    _p("gamma0", "double", 1.0, "output filter constant gamma_0 of (6)", positive=True),
    _p("l", "double", 1.0, "observer high gain l of (9)", min=1.0),
    _p("kappa", "double_array", [16.7, 4.9, 2.8, 0.15], "observer gains kappa_0..kappa_n of (9)", length=N1, positive=True),
    _p("theta_max", "double", 1.1, "bound theta_max of the gain perturbations used in (25), (30)", positive=True),
    _p("faulty_l", "double", -1.0, "high gain l_c of (44); -1 keeps l", min=-1.0),
    _p("faulty_kappa", "double_array", [], "gains kappa_c of (44); empty keeps kappa", length=None, positive=True),
    _p("wait_for_recorder", "bool", False, "lockstep: publish the first step only once a recorder is matched too"),
    _p("wait_for_snapshot", "bool", False, "lockstep: ... and a snapshot node too (each subscription it "
       "adds could otherwise stand in for an expected reader still being matched, which loses the first step)"),
    _p("loop_nodes", "string_array", list(NODES), "lockstep: the loop nodes running in this graph (a replay runs "
       "some of them); a node holds its first output until those that read it are matched",
       choices=NODES + (ROBOT_ADAPTER,)),
    _p("end_with_plant", "bool", True, "end the node once the plant has ended (the scenario's last step came on "
       "/clock and /clock has no publisher left); false: stay up (a realtime robot has no end)"),
    _p("state_bound", "double", 1e6, "divergence guard: |state| beyond this stops the node", positive=True),
]

_PLANT = [
    _p("model", "string", "one_link_robot", "plant model of (1): one_link_robot, integrator_chain, flexible_joint, "
       "mujoco_one_link (MuJoCo, docs/robot.md), "
       "a name registered in the entry point group ftc_ros.models, or module:Class (docs/models.md)"),
    _p("inertia", "double", 1.0, "one-link robot T [kg m^2] of (52)", positive=True),
    _p("friction", "double", 0.1, "one-link robot R [N m s/rad] of (52)", min=0.0),
    _p("gravity", "double", 10.0, "one-link robot E of (52)"),
    _p("inductance", "double", 1.0, "one-link robot W [H] of (52)", positive=True),
    _p("resistance", "double", 1.0, "one-link robot Q [Ohm] of (52)", min=0.0),
    _p("back_emf", "double", 0.2, "one-link robot K_m [N m/A] of (52)", min=0.0),
    _p("initial_state", "double_array", [2.0, -0.2, 0.3], "x(0) of the plant", length=N),
    _p("noise_amplitude", "double", 0.5, "measurement noise d_sigma0(t) = a sin(w t + phase) on y", min=0.0),
    _p("noise_frequency", "double", 500.0, "measurement noise frequency w [rad/s]", min=0.0),
    _p("noise_phase", "double", 0.0, "measurement noise phase [rad]"),
    _p("disturbance_amplitude", "double_array", [1.0, 1.0, 0.5], "d_sigma_i(t) amplitudes", length=N, min=0.0),
    _p("disturbance_frequency", "double_array", [500.0, 450.0, 450.0], "d_sigma_i(t) frequencies [rad/s]", length=N, min=0.0),
    _p("disturbance_phase", "double_array", [PI_2, 0.0, 0.0], "d_sigma_i(t) phases [rad] (pi/2: cosine)", length=N),
    _p("fault_enabled", "bool", True, "inject the fault (3)"),
    _p("fault_time", "double", 20.0, "fault time t_x of (3) [s]", min=0.0),
    _p("fault_bias", "double", 5.0, "fault eta = bias + amplitude sin(x1 + ... + xn)"),
    _p("fault_amplitude", "double", 0.3, "fault eta = bias + amplitude sin(x1 + ... + xn)"),
    _p("command_timeout", "double", 0.05, "realtime: a command older than this is replaced by safe_command [s]", positive=True),
    _p("safe_command", "double", 0.0, "command applied when the controller's command is stale"),
]

_OBSERVER = [
    _p("initial_filter", "double", 0.0, "x_0(0) of the output filter (6)"),
    _p("initial_estimate", "double_array", [0.5, 0.5, -0.2, 0.3], "xhat_0(0)..xhat_n(0)", length=N1),
    _p("theta_amplitude", "double_array", [0.1, 0.1, 0.05], "gain perturbation theta_i(t) = 1 + a sin(w t + phase)", length=N, min=0.0, max=0.99),
    _p("theta_frequency", "double_array", [1.0, 1.0, 1.0], "theta_i(t) frequencies [rad/s]", length=N, min=0.0),
    _p("theta_phase", "double_array", [PI_2, 0.0, PI_2], "theta_i(t) phases [rad]", length=N),
    _p("lambda_1", "double_array", [1.5, 1.5, 1.5], "weight law rates lambda_1i of (18)", length=N, positive=True),
    _p("lambda_2", "double_array", [3.0, 3.0, 3.0], "weight law gains lambda_2i of (18)", length=N),
    _p("lambda_3", "double_array", [0.5, 0.5, 0.5, 0.5], "d-hat law rates lambda_3i of (12)", length=N1, positive=True),
    _p("lambda_4", "double_array", [10.0, 10.0, 10.0, 10.0], "d-hat law leakages lambda_4i of (12)", length=N1, positive=True),
    _p("chi_1", "double", 0.01, "fault-network law rate chi_1 of (48)", positive=True),
    _p("chi_2", "double", 1000.0, "fault-network law gain chi_2 of (48)"),
    _p("rbf_centers", "double_array", [4.0, 3.0, 2.0, 1.0, 0.0, -1.0, -2.0, -3.0, -4.0, -5.0],
       "Gaussian centres c_m (every network uses (c_m, ..., c_m))", length=None),
    _p("rbf_width", "double_array", [0.1, 0.1, 0.1], "Gaussian denominators of phi_1..phi_n", length=N, positive=True),
    _p("fault_rbf_width", "double", 3.0, "Gaussian denominator of the fault network psi of (48)", positive=True),
    _p("input_timeout", "double", 0.1, "realtime: an input silent for longer than this (wall clock) is reported STALE [s]", positive=True),
]

_DIAGNOSER = [
    _p("window", "double", 1.0, "evaluation window T of (40) [s]", positive=True, read_only=False),
    _p("max_window", "double", 10.0, "longest window that can be set at run time [s]", positive=True),
    _p("arm_time", "double", 5.0, "decision logic armed from this time [s]", min=0.0, read_only=False),
    _p("threshold", "double", 0.04, "P_th: fault when P > P_th", positive=True, read_only=False),
    _p("raw_threshold", "double", 0.04, "threshold of the comparison detector on y - xhat_1", positive=True, read_only=False),
    _p("input_timeout", "double", 0.1, "realtime: an input silent for longer than this (wall clock) is reported STALE [s]", positive=True),
]

_CONTROLLER = [
    _p("rho", "double_array", [1.05, 0.4, 55.0, 0.1], "design constants rho_0..rho_n of (21), (25), (30)", length=N1, positive=True),
    _p("dsc_lambda", "double_array", [0.25, 0.15, 0.075], "first-order filter constants lambda_1..lambda_n of (16)", length=N, positive=True),
    _p("faulty_rho", "double_array", [], "rho_c of (49)-(51); empty keeps rho", length=None, positive=True),
    _p("faulty_dsc_lambda", "double_array", [], "lambda_c of the FTC filters; empty keeps dsc_lambda", length=None, positive=True),
    _p("command_bound", "double", 1e6, "divergence guard on |u|", positive=True),
    _p("input_timeout", "double", 0.1, "realtime: estimate older than this (wall clock) gives the safe command [s]", positive=True),
    _p("safe_command", "double", 0.0, "command published while the estimate is stale"),
]

_ROBOT_ADAPTER = [
    _p("joint_states_topic", "string", "/joint_states", "the robot's sensor_msgs/JointState (joint_state_broadcaster)"),
    _p("joint", "string", "joint1", "the joint whose measurement is the scheme's output y (by name)"),
    _p("measurement_field", "string", "position", "which field of that joint is y", choices=("position", "velocity")),
    _p("measurement_scale", "double", 1.0, "y = measurement_scale * the joint's value (units of the model's x1)"),
    _p("command_topic", "string", "/effort_controller/commands",
       "the forward command controller's std_msgs/Float64MultiArray topic"),
    _p("command_joints", "string_array", ["joint1"], "the controller's joints, in its order; `joint` gets "
       "command_scale * u, the others 0"),
    _p("command_scale", "double", 1.0, "the robot's command per unit of the scheme's u (e.g. N m or V per unit)"),
    _p("publish_clock", "bool", False, "publish /clock (t_k = k dt, k counted from the first joint state's stamp): "
       "for a robot without a simulator's /clock"),
]

SCHEMA: dict[str, list[Param]] = {
    SHARED: _SHARED,
    "plant_sim": _PLANT,
    "observer": _OBSERVER,
    "diagnoser": _DIAGNOSER,
    "controller": _CONTROLLER,
    ROBOT_ADAPTER: _ROBOT_ADAPTER,
}

# Which shared parameters each node uses (the others are ignored by it, not errors).
SHARED_USE = {
    "plant_sim": ("dt", "order", "lockstep", "loop_nodes", "duration", "wait_for_recorder", "wait_for_snapshot", "state_bound"),
    "observer": ("dt", "order", "lockstep", "loop_nodes", "duration", "wait_for_recorder", "wait_for_snapshot", "ftc_enabled", "gamma0", "l", "kappa", "faulty_l", "faulty_kappa", "state_bound", "end_with_plant"),
    "diagnoser": ("dt", "order", "lockstep", "loop_nodes", "duration", "wait_for_recorder", "wait_for_snapshot", "end_with_plant"),
    "controller": ("dt", "order", "lockstep", "loop_nodes", "duration", "wait_for_recorder", "wait_for_snapshot", "ftc_enabled", "gamma0", "l", "kappa", "theta_max", "faulty_l",
                   "faulty_kappa", "state_bound", "end_with_plant"),
    ROBOT_ADAPTER: ("dt", "order", "lockstep", "loop_nodes", "duration", "wait_for_recorder", "wait_for_snapshot",
                    "end_with_plant"),
}


# Arrays of free length in the table that are either empty (keep the healthy values) or of this length.
OVERRIDE_LENGTHS = {"faulty_kappa": N1, "faulty_rho": N1, "faulty_dsc_lambda": N}


def model_name(section: Mapping[str, Any]) -> str:
    """The `model` a plant_sim section gives (checked as a string), or the default."""
    param = next(p for p in _PLANT if p.name == "model")
    return check_value(param, section.get("model", param.default), 1, "plant_sim.")


def _expected_length(param: Param, order: int) -> int | None:
    return {N: order, N1: order + 1}.get(param.length)


def check_value(param: Param, value: Any, order: int, where: str = "", integer_doubles: bool = False) -> Any:
    """Check one value against its schema entry; return it normalised (floats, lists); raise ParameterError.

    A parameter file writes a double as a double (`1` is refused); a value typed on a command line
    or at run time (`--set`, `-p`, `ros2 param set`) may be an integer literal: `integer_doubles`
    takes it as that double."""
    key = f"{where}{param.name}"

    def fail(reason: str):
        raise ParameterError(f"parameter '{key}': {reason}", reason)

    def number(v, label=""):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            fail(f"{label}expected a number, got {v!r}")
        if param.type in ("double", "double_array") and isinstance(v, int) and not integer_doubles:
            fail(f"{label}expected a double, got the integer {v!r} (write {v}.0)")
        v = float(v) if param.type != "integer" else int(v)
        if not math.isfinite(v):
            fail(f"{label}must be finite, got {v!r}")
        if param.positive and v <= 0:
            fail(f"{label}must be > 0, got {v!r}")
        if param.min is not None and v < param.min:
            fail(f"{label}must be >= {param.min}, got {v!r}")
        if param.max is not None and v > param.max:
            fail(f"{label}must be <= {param.max}, got {v!r}")
        return v

    if param.type == "bool":
        if not isinstance(value, bool):
            fail(f"expected true or false, got {value!r}")
        return value
    if param.type == "string":
        if not isinstance(value, str):
            fail(f"expected a string, got {value!r}")
        if param.choices and value not in param.choices:
            fail(f"must be one of {', '.join(param.choices)}, got {value!r}")
        return value
    if param.type == "integer":
        if isinstance(value, bool) or not isinstance(value, int):
            fail(f"expected an integer, got {value!r}")
        return number(value)
    if param.type == "double":
        return number(value)
    if param.type == "string_array":
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            fail(f"expected a list of strings, got {value!r}")
        bad = [v for v in value if param.choices and v not in param.choices]
        if bad:
            fail(f"entries must be among {', '.join(param.choices)}, got {bad[0]!r}")
        return list(value)
    if param.type == "double_array":
        if not isinstance(value, (list, tuple)):
            fail(f"expected a list of doubles, got {value!r}")
        values = [number(v, f"entry {i}: ") for i, v in enumerate(value)]
        want = _expected_length(param, order)
        if want is not None and len(values) != want:
            fail(f"expected {want} entries (order {order}), got {len(values)}")
        return values
    raise AssertionError(param.type)


# The rules of check_consistency in words, per (node, key); node '*': every node.
RELATIONS = {
    ("*", "dt"): "a whole number of nanoseconds",
    ("diagnoser", "window"): "<= max_window and >= dt",
    ("observer", "rbf_centers"): "at least one entry",
    ("plant_sim", "order"): "the model's order (3: one_link_robot, 4: flexible_joint)",
    ("plant_sim", "model"): "a Model subclass that can be imported",
}


def check_relations(node: str, values: Mapping[str, Any]) -> None:
    """Conditions that involve several parameters of one node (empty override arrays mean 'same'), but
    not the model plant_sim names (ftc_core.scheme.parameter_set.check_consistency adds those)."""
    order = values["order"]
    for key, length in OVERRIDE_LENGTHS.items():
        want = {N: order, N1: order + 1}[length]
        if key in values and values[key] and len(values[key]) != want:
            raise ParameterError(f"parameter '{key}': expected {want} entries or none, got {len(values[key])}")
    if node == "diagnoser" and values["window"] > values["max_window"]:
        raise ParameterError(f"parameter 'window': {values['window']} exceeds max_window {values['max_window']}")
    if node == "diagnoser" and values["window"] < values["dt"]:
        raise ParameterError(f"parameter 'window': {values['window']} is shorter than dt {values['dt']}")
    if node == ROBOT_ADAPTER and values["command_scale"] == 0.0:
        raise ParameterError("parameter 'command_scale': must not be 0")
    if node == ROBOT_ADAPTER and values["joint"] not in values["command_joints"]:
        raise ParameterError(f"parameter 'command_joints': must name the joint {values['joint']!r}")
    if node == "observer" and len(values["rbf_centers"]) == 0:
        raise ParameterError("parameter 'rbf_centers': needs at least one centre")
    dt_ns = values["dt"] * 1e9
    if abs(dt_ns - round(dt_ns)) > 1e-6:
        raise ParameterError(f"parameter 'dt': must be a whole number of nanoseconds, got {values['dt']}")


class _RosYamlLoader(yaml.SafeLoader):
    """YAML as rcl reads parameter files: '1e-3' is a double (PyYAML alone would make it a string)."""


_RosYamlLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*\.[0-9_]*|\.[0-9_]+|[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)?$"
               r"|^[-+]?\.(?:inf|Inf|INF)$|^\.(?:nan|NaN|NAN)$"),
    list("-+0123456789."),
)


def parse_yaml(text: str) -> Any:
    return yaml.load(text, Loader=_RosYamlLoader)
