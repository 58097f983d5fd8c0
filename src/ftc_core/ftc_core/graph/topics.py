"""The node graph's topics: names, message types, QoS and the entry names of each named vector.

The nodes, the recorder, the player and the bag readers all take their names from here.
sensor_msgs/JointState serves as the stamped named vector: `name[i]` labels `position[i]`
(the command carries u in `effort`, as a joint effort).
"""

from __future__ import annotations

from dataclasses import dataclass

from ftc_core.graph.qos import CLOCK_QOS, DIAGNOSTICS_QOS, LATCHED_QOS, QosProfile

CLOCK = "/clock"
PLANT_STATE = "/ftc/plant/state"
MEASUREMENT = "/ftc/plant/measurement"
PLANT_FAULT = "/ftc/plant/fault"
ESTIMATE = "/ftc/observer/estimate"
OBSERVER_MODE = "/ftc/observer/mode"
EVALUATION = "/ftc/diagnoser/evaluation"
FAULT_DETECTED = "/ftc/fault_detected"
COMMAND = "/ftc/controller/command"
CONTROLLER_LAW = "/ftc/controller/law"
DIAGNOSTICS = "/diagnostics"
RECORDER_PROGRESS = "/ftc/recorder/progress"

JOINT_STATE = "sensor_msgs/msg/JointState"
BOOL = "std_msgs/msg/Bool"
STRING = "std_msgs/msg/String"

# Lockstep: reliable, deep, and transient_local so that a node (or the recorder) that starts late
# still receives every step so far: the loop starts whatever order the processes come up in.
LOCKSTEP_LOOP_QOS = QosProfile(depth=1000, durability="transient_local")
# /clock, lockstep: as deep as the loop topics, so that a recorder catching up loses none (rclpy's
# TimeSource subscribes best effort, depth 1, which matches any reliable offer).
LOCKSTEP_CLOCK_QOS = QosProfile(depth=1000)
# Realtime: volatile (a restarted node must not be fed old history); 100 deep so that a Python node
# descheduled for a few tens of milliseconds on a busy machine does not lose samples.
REALTIME_LOOP_QOS = QosProfile(depth=100)
# What a loop node reads its realtime inputs with. Depth 1 (the newest sample; a node that falls behind
# bridges the steps it skipped) bounds the latency of a loop slower than the plant, but was measured
# worse at dt = 5 ms on a loaded machine (samples lost in every short stall): docs/modes.md.
REALTIME_INPUT_QOS = REALTIME_LOOP_QOS

# Entry names of the evaluation vector (diagnoser output at each step).
EVALUATION_NAMES = ("P", "P_th", "fault", "P_raw", "P_raw_th", "raw_fault", "e0", "window", "armed")
MEASUREMENT_NAMES = ("y",)
COMMAND_NAMES = ("u",)


def state_names(order: int) -> list[str]:
    return [f"x{i}" for i in range(1, order + 1)]


def estimate_names(order: int) -> list[str]:
    """Entry names of the estimate vector (its JointState `name`): the layout scheme/observer.py's
    Estimate writes and reads."""
    n = order
    return (["x0"] + [f"xhat{i}" for i in range(n + 1)] + [f"dhat{i}" for i in range(n + 1)]
            + [f"nn{i}" for i in range(1, n + 1)] + ["fault_nn", "e0"]
            + [f"weight_norm{i}" for i in range(1, n + 1)] + ["fault_weight_norm"])


@dataclass(frozen=True)
class Topic:
    name: str
    type: str
    qos: str                  # 'loop', 'latched', 'clock', 'diagnostics'
    publisher: str            # node that publishes it
    description: str
    subscribers: tuple = ()   # loop nodes that subscribe to it (the lockstep start waits for them)


GRAPH = (
    Topic(CLOCK, "rosgraph_msgs/msg/Clock", "clock", "plant_sim", "simulated time t_k = k dt"),
    Topic(PLANT_STATE, JOINT_STATE, "loop", "plant_sim", "true state x1..xn (monitoring only)"),
    Topic(MEASUREMENT, JOINT_STATE, "loop", "plant_sim", "noisy output y = x1 + d_sigma0", ("observer", "diagnoser")),
    Topic(PLANT_FAULT, BOOL, "latched", "plant_sim", "ground truth: injected fault active (evaluation only)"),
    Topic(ESTIMATE, JOINT_STATE, "loop", "observer", "x0, xhat, dhat, network outputs, e0, weight norms",
          ("diagnoser", "controller")),
    Topic(OBSERVER_MODE, STRING, "latched", "observer", "active observer: (10) or (44)"),
    Topic(EVALUATION, JOINT_STATE, "loop", "diagnoser", "P, P_th, decision, comparison detector",
          ("observer", "controller")),
    Topic(FAULT_DETECTED, BOOL, "latched", "diagnoser", "the latched fault flag, published on change"),
    Topic(COMMAND, JOINT_STATE, "loop", "controller", "control input u (effort)",
          ("plant_sim", "observer", "robot_adapter")),
    Topic(CONTROLLER_LAW, STRING, "latched", "controller", "active law: (30) or (51)"),
    Topic(DIAGNOSTICS, "diagnostic_msgs/msg/DiagnosticArray", "diagnostics", "every node", "node health"),
    Topic(RECORDER_PROGRESS, "std_msgs/msg/UInt64", "clock", "recorder",
          "steps recorded on the slowest loop topic (lockstep back-pressure)"),
)
LOOP_TOPICS = tuple(t.name for t in GRAPH if t.qos == "loop")
#: What the player plays unless told otherwise: the recorded inputs of the observer and the diagnoser.
PLAYED_TOPICS = (MEASUREMENT, COMMAND)


def qos_for(kind: str, lockstep: bool) -> QosProfile:
    return {"loop": LOCKSTEP_LOOP_QOS if lockstep else REALTIME_LOOP_QOS,
            "input": LOCKSTEP_LOOP_QOS if lockstep else REALTIME_INPUT_QOS, "latched": LATCHED_QOS,
            "clock": LOCKSTEP_CLOCK_QOS if lockstep else CLOCK_QOS, "diagnostics": DIAGNOSTICS_QOS}[kind]


def topic(name: str) -> Topic:
    return next(t for t in GRAPH if t.name == name)


#: The node that writes the recorded inputs in a replay (ftc_bag's player).
PLAYER = "player"
#: The node that writes the measurement from a ros2_control robot's /joint_states (src/ftc_robot).
ROBOT_ADAPTER = "robot_adapter"


def expected_writer(name: str, live_nodes) -> str:
    """The one node that may write loop topic `name`: its publisher in GRAPH when that node is live,
    else the player (a replay plays the recorded messages of the nodes that are not running)."""
    publisher = topic(name).publisher
    if publisher == "plant_sim" and ROBOT_ADAPTER in live_nodes:
        # the adapter to a ros2_control robot stands in the plant's place; the rest is a simulated robot's
        return ROBOT_ADAPTER if name == MEASUREMENT else publisher
    return publisher if publisher in live_nodes else PLAYER
