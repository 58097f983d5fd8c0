"""mujoco_plant node: plant_sim with a MuJoCo robot (`model: mujoco_one_link`) that speaks as a
ros2_control robot does: sensor_msgs/JointState on `joint_states_topic` (position with the measurement
noise, velocity, effort: the joint's torque) and the actuator's command, std_msgs/Float64MultiArray
with one entry, from `command_topic` (a forward command controller's). It is still the source of
/clock and of the ground truth (/ftc/plant/state, /ftc/plant/fault), as plant_sim.

The node is named plant_sim and reads the plant_sim section of the parameter file; the loop reaches it
through robot_adapter (`loop_nodes` then names robot_adapter, not plant_sim). Lockstep: a command is
the one for the step last published (the message has no stamp; the adapter sends one per step, in
order). Realtime: the latest command is held, a stale one replaced by `safe_command`, as plant_sim.
"""

from __future__ import annotations

import math
import time

import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from ftc_common import process
from ftc_common.node import Rejected
from ftc_core.graph import topics
from ftc_core.parameters.schema import ParameterError
from ftc_plant_sim.plant_sim_node import PlantSimNode


class MujocoPlantNode(PlantSimNode):

    def connect_loop(self) -> None:
        p = self.p
        if not hasattr(self.plant, "joint_effort"):
            raise ParameterError(f"parameter 'plant_sim.model': mujoco_plant needs the mujoco_one_link model, "
                                 f"got {p['model']!r}")
        self.joint_states_pub = self.create_publisher(JointState, p["joint_states_topic"], self.loop_qos)
        self.create_subscription(Float64MultiArray, p["command_topic"], self.on_commands, self.input_qos)

    def loop_waiting(self) -> list[str]:
        waiting = [] if self.joint_states_pub.get_subscription_count() else [f"{self.p['joint_states_topic']} (a reader)"]
        if missing := self.readers_missing(self.state_pub, topics.PLANT_STATE):      # the recorder's
            waiting.append(f"{topics.PLANT_STATE} ({missing} reader(s))")
        if self.count_publishers(self.p["command_topic"]) == 0:
            waiting.append(self.p["command_topic"])
        return waiting

    def publish_measurement(self, t: float) -> None:
        msg = JointState(name=[self.p["joint"]], position=[float(self.plant.measure(t)[0])],
                         velocity=[float(self.plant.x[0, 1])], effort=[float(self.plant.joint_effort()[0])])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(self.k * self.dt_ns, 1_000_000_000)
        self.joint_states_pub.publish(msg)

    def on_commands(self, msg: Float64MultiArray) -> None:
        topic = self.p["command_topic"]
        try:
            if len(msg.data) != 1:
                raise Rejected("size", f"expected 1 command (one actuator), got {len(msg.data)}")
            if not math.isfinite(msg.data[0]):
                raise Rejected("nonfinite", "non-finite command")
            if self.lockstep and self.start_timer is not None:
                raise Rejected("early", "command before the first step")
            self.on_command(self.k, np.array(msg.data, float))
        except Rejected as exc:
            self.reject(topic, exc)

    def on_command(self, k: int, values) -> None:
        if self.lockstep:
            super().on_command(k, values)
            return
        with self.lock:                    # realtime: unstamped, so held from its arrival
            self.latest_command = (float(values[0]), time.monotonic(), self.k)


def main(argv=None):
    raise SystemExit(process.run([MujocoPlantNode], argv))


if __name__ == "__main__":
    main()
