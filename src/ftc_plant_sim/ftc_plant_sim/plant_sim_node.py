"""plant_sim node: the plant (1) with its noise, disturbances and fault; the source of /clock.

Lockstep: publishes step k (y_k, x_k, /clock t_k) and advances only when command u_k has arrived.
Realtime: advances on a wall-clock timer at 1/dt with the latest command held; a command older than
`command_timeout` is replaced by `safe_command` and the node reports STALE.
"""

from __future__ import annotations

import threading
import time

import numpy as np
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from ftc_common.node import EXIT_DIVERGED, OK, STALE, LoopNode, Rejected, run_node
from ftc_common.qos import graph_qos
from ftc_core import topics
from ftc_core.plant import Plant, Scenario
from ftc_core.simulation import check_bound

LATE_FRACTION = 0.2      # realtime: a step later than 0.2 dt counts as late


class PlantSimNode(LoopNode):
    schema = "plant_sim"

    def __init__(self, argv):
        super().__init__("plant_sim", argv)
        self.plant = Plant(self.p, self.dt, Scenario.nominal(self.p))
        self.names = topics.state_names(self.n)
        self.k = 0
        self.fault_published = None
        self.clock_pub = self.create_publisher(ClockMsg, topics.CLOCK, graph_qos("clock", self.lockstep))
        self.state_pub = self.create_publisher(JointState, topics.PLANT_STATE, self.loop_qos)
        self.measurement_pub = self.create_publisher(JointState, topics.MEASUREMENT, self.loop_qos)
        self.fault_pub = self.latched_bool(topics.PLANT_FAULT)
        self.create_subscription(JointState, topics.COMMAND, self.on_command, self.loop_qos)
        self.latest_command = None           # realtime: (u, wall time of arrival)
        self.late_steps = 0
        self.max_lateness = 0.0
        self.stale_steps = 0
        self.level, self.message = OK, "running"
        self.publish_step()
        if not self.lockstep:
            self.lock = threading.Lock()
            self.ticker = threading.Thread(target=self.run_realtime, daemon=True)
            self.ticker.start()

    def publish_step(self) -> None:
        """Publish /clock, the true state, the measurement and (on change) the fault ground truth at t_k."""
        t = self.k * self.dt
        stamp = self.stamp(self.k)
        self.clock_pub.publish(ClockMsg(clock=stamp))
        active = bool(self.plant.fault_active(t)[0])
        if active != self.fault_published:
            self.fault_pub.publish(Bool(data=active))
            self.fault_published = active
            if active:
                self.get_logger().info(f"fault injected at t = {t:.6f} s")
        self.state_pub.publish(self.vector_message(self.k, self.names, self.plant.x[0]))
        self.measurement_pub.publish(self.vector_message(self.k, topics.MEASUREMENT_NAMES, self.plant.measure(t)))

    def advance(self, u: float) -> None:
        """Apply u_k over [t_k, t_{k+1}]; stop on divergence or at the end of the scenario."""
        self.plant.step(self.k * self.dt, np.array([u]))
        self.k += 1
        message = check_bound("plant state", self.names, self.plant.x[0], self.p["state_bound"], self.k * self.dt,
                              self.k)
        if message:
            self.stop(EXIT_DIVERGED, message)
        elif self.k >= self.steps:
            self.stop(0, f"scenario complete: {self.steps} steps, t = {self.k * self.dt:g} s", level=OK)
        else:
            self.publish_step()

    def on_command(self, msg: JointState) -> None:
        try:
            k = self.step_of(msg.header.stamp)
            u = float(self.read_vector(msg, topics.COMMAND_NAMES, "effort")[0])
            if self.lockstep:
                if k != self.k:
                    raise Rejected("old" if k < self.k else "future", f"command for step {k} at step {self.k}")
            elif self.latest_command is not None and k <= self.latest_command[2]:
                raise Rejected("old", f"command for step {k} after step {self.latest_command[2]}")
        except Rejected as exc:
            self.reject(topics.COMMAND, exc)
            return
        if self.lockstep:
            self.advance(u)
        else:
            with self.lock:
                self.latest_command = (u, time.monotonic(), k)

    # --- realtime ------------------------------------------------------------------------------------
    def run_realtime(self) -> None:
        """Tick at 1/dt on the monotonic clock; count steps that start later than 0.2 dt."""
        start = time.monotonic()
        try:
            while self.stopped is None:
                deadline = start + self.k * self.dt
                now = time.monotonic()
                if deadline - now > 2e-4:
                    time.sleep(deadline - now - 2e-4)
                while time.monotonic() < deadline:
                    pass
                lateness = time.monotonic() - deadline
                self.max_lateness = max(self.max_lateness, lateness)
                if lateness > LATE_FRACTION * self.dt:
                    self.late_steps += 1
                with self.lock:
                    latest = self.latest_command
                fresh = latest is not None and time.monotonic() - latest[1] <= self.p["command_timeout"]
                if fresh:
                    u = latest[0]
                    if self.level == STALE:
                        self.level, self.message = OK, "running"
                        self.get_logger().info(f"command stream back at t = {self.k * self.dt:.3f} s")
                else:
                    u = self.p["safe_command"]
                    self.stale_steps += 1
                    if self.level == OK and latest is not None:
                        self.level, self.message = STALE, "command stale: applying safe_command"
                        self.get_logger().warning(f"command stale at t = {self.k * self.dt:.3f} s: "
                                                  f"applying safe_command {u}")
                self.advance(u)
        except Exception as exc:
            self.stop(1, f"realtime loop failed: {exc!r}")

    def diagnostic_values(self):
        return {"step": self.k, "t": f"{self.k * self.dt:.6f}", "late_steps": self.late_steps,
                "max_lateness_s": f"{self.max_lateness:.6f}", "stale_steps": self.stale_steps}


def main(argv=None):
    raise SystemExit(run_node(PlantSimNode, argv))


if __name__ == "__main__":
    main()
