"""robot_adapter node: the FD/FTC loop on a ros2_control robot, in the plant's place.

From the robot's sensor_msgs/JointState (`joint_states_topic`, as joint_state_broadcaster publishes it)
it takes one joint, by name, and publishes its position (or velocity) times `measurement_scale` as the
loop's measurement y; the controller's u it sends, times `command_scale`, to a forward command
controller (`command_topic`, std_msgs/Float64MultiArray, one entry per `command_joints`, the others 0).
The loop's step is the joint state's stamp on the grid t_k = k dt: the simulator's time (it publishes
/clock) or, with `publish_clock`, the robot's time since its first joint state (then this node
publishes /clock, and rounds the stamps to the nearest step).

Lockstep: one joint state per step; the command of step k is sent once u_k has come, and the plant
must wait for it (the MuJoCo plant does). Realtime: each new step's joint state is forwarded, a
joint state of a step already forwarded is refused (`old`), and every command is sent on arrival.
"""

from __future__ import annotations

import math
import time

from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from ftc_common import process
from ftc_common.node import OK, LoopNode, Rejected
from ftc_common.qos import graph_qos
from ftc_core.graph import topics
from ftc_core.graph.cdr import serialize_clock


class RobotAdapterNode(LoopNode):
    schema = "robot_adapter"

    def __init__(self, argv):
        super().__init__("robot_adapter", argv)
        p = self.p
        self.joint, self.field = p["joint"], p["measurement_field"]
        self.command = [0.0] * len(p["command_joints"])
        self.command_index = p["command_joints"].index(self.joint)
        self.origin_ns = None                # publish_clock: the stamp of the first joint state
        self.k = -1                          # the last step forwarded
        self.commands_sent = 0
        self.measurement_pub = self.vector_publisher(topics.MEASUREMENT, topics.MEASUREMENT_NAMES)
        self.command_pub = self.create_publisher(Float64MultiArray, p["command_topic"], self.loop_qos)
        self.clock_pub = (self.create_publisher(ClockMsg, topics.CLOCK, graph_qos("clock", self.lockstep))
                          if p["publish_clock"] else None)
        self.create_subscription(JointState, p["joint_states_topic"], self.on_joint_state, self.input_qos)
        self.subscribe_vector(topics.COMMAND, topics.COMMAND_NAMES, self.on_command, "effort")
        self.level, self.message = OK, f"{p['joint_states_topic']} [{self.joint}] -> y; u -> {p['command_topic']}"

    def current_step(self) -> int | None:
        return self.k if self.clock_pub is not None else super().current_step()

    def step_of(self, msg: JointState) -> int:
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if self.clock_pub is None:
            k, rest = divmod(stamp_ns, self.dt_ns)
            if rest:
                raise Rejected("stamp", f"stamp {stamp_ns} ns is not a multiple of dt = {self.dt_ns} ns "
                                        f"(set publish_clock for a robot's own time)")
            return k
        if self.origin_ns is None:
            self.origin_ns = stamp_ns
        return round((stamp_ns - self.origin_ns) / self.dt_ns)

    def on_joint_state(self, msg: JointState) -> None:
        topic = self.p["joint_states_topic"]
        try:
            if self.joint not in msg.name:
                raise Rejected("names", f"no joint {self.joint!r} in {list(msg.name)}")
            values = getattr(msg, self.field)
            i = list(msg.name).index(self.joint)
            if i >= len(values):
                raise Rejected("size", f"{len(msg.name)} names but {len(values)} values in {self.field}")
            y = self.p["measurement_scale"] * float(values[i])
            if not math.isfinite(y):
                raise Rejected("nonfinite", f"non-finite {self.field} of {self.joint}")
            k = self.step_of(msg)
            if k <= self.k:
                raise Rejected("old", f"joint state for step {k} after step {self.k}")
            if self.lockstep and k != self.k + 1:
                raise Rejected("future", f"joint state for step {k}, waiting for step {self.k + 1}")
        except Rejected as exc:
            self.reject(topic, exc)
            return
        self.k = k
        self.start_outputs(self.measurement_pub, topics.MEASUREMENT, k)
        if self.clock_pub is not None:
            self.clock_pub.publish(serialize_clock(k * self.dt_ns))
        self.publish_vector(self.measurement_pub, k, [y])

    def on_command(self, k: int, values) -> None:
        if self.lockstep and k != self.k:
            raise Rejected("old" if k < self.k else "future", f"command for step {k} at step {self.k}")
        if self.lockstep and not self.commands_sent:
            self.wait_for_command_reader()
        self.command[self.command_index] = self.p["command_scale"] * float(values[0])
        self.command_pub.publish(Float64MultiArray(data=self.command))
        self.commands_sent += 1

    def wait_for_command_reader(self, timeout: float = 30.0) -> None:
        """Lockstep: hold the first command until the robot's controller is matched (a sample written while
        a reader is being matched can be lost, see LoopNode.wait_for_subscribers)."""
        start = time.monotonic()
        while not self.command_pub.get_subscription_count() and not self.closing:
            if time.monotonic() - start > timeout:
                self.get_logger().warning(f"{self.p['command_topic']}: no reader after {timeout:g} s; sending anyway")
                return
            time.sleep(0.005)

    def diagnostic_values(self):
        return {"step": self.k, "joint": self.joint, "commands_sent": self.commands_sent,
                "command": f"{self.command[self.command_index]:.6g}"}


def main(argv=None):
    raise SystemExit(process.run([RobotAdapterNode], argv))


if __name__ == "__main__":
    main()
