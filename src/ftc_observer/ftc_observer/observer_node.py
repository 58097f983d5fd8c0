"""observer node: output filter (6) + non-fragile NN observer (10), switching to (44) on the fault flag.

Publishes the estimate at t_k. Lockstep: steps [t_k, t_{k+1}] once y_k, u_k and the decision at t_k
(from the diagnoser's evaluation) have all arrived, matched by stamp. Realtime: steps when y_{k+1}
arrives, with y_k and the latest command and decision held.
"""

from __future__ import annotations

import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from ftc_common.inbox import StepInbox
from ftc_common.node import EXIT_DIVERGED, OK, LoopNode, Rejected, run_node
from ftc_core import topics
from ftc_core.observer import Estimate, Observer
from ftc_core.simulation import check_bound

FAULT = topics.EVALUATION_NAMES.index("fault")
LAWS = {False: "(10)", True: "(44)"}


class ObserverNode(LoopNode):
    schema = "observer"

    def __init__(self, argv):
        super().__init__("observer", argv)
        self.observer = Observer(self.p)
        self.names = Estimate.names(self.n)
        self.k = 0
        self.faulty = False
        self.inbox = StepInbox(("y", "u", "fault"))
        self.latest = {"y": None, "u": 0.0, "fault": False}          # realtime holds
        self.estimate_pub = self.create_publisher(JointState, topics.ESTIMATE, self.loop_qos)
        self.mode_pub = self.latched_string(topics.OBSERVER_MODE)
        self.create_subscription(JointState, topics.MEASUREMENT, self.on_measurement, self.loop_qos)
        self.create_subscription(JointState, topics.COMMAND, self.on_command, self.loop_qos)
        self.create_subscription(JointState, topics.EVALUATION, self.on_evaluation, self.loop_qos)
        self.mode_pub.publish(String(data=LAWS[False]))
        self.level, self.message = OK, f"observer {LAWS[False]}"
        self.publish_estimate()

    def publish_estimate(self) -> None:
        self.estimate_pub.publish(self.vector_message(self.k, self.names, self.observer.estimate().to_vector()))

    def step(self, y: float, u: float, fault: bool) -> None:
        """One RK4 step over [t_k, t_{k+1}] in the mode decided at t_k; then publish the estimate at t_{k+1}."""
        faulty = fault and self.p["ftc_enabled"]
        if faulty and not self.faulty:
            self.faulty = True
            self.mode_pub.publish(String(data=LAWS[True]))
            self.message = f"observer {LAWS[True]}"
            self.get_logger().info(f"fault flag at t = {self.k * self.dt:.6f} s: switching observer (10) -> (44)")
        self.observer.step(self.k * self.dt, np.array([y]), np.array([u]), np.array([faulty]))
        self.k += 1
        message = check_bound("observer state", ["observer"], self.observer.state.ravel(), self.p["state_bound"],
                              self.k * self.dt, self.k)
        if message:
            self.stop(EXIT_DIVERGED, message)
            return
        if self.steps is not None and self.k >= self.steps:
            return                        # the scenario's last step was k - 1: nothing more to publish
        self.publish_estimate()

    def receive(self, topic: str, name: str, msg: JointState, decode) -> None:
        try:
            k = self.step_of(msg.header.stamp)
            value = decode(msg)
            if self.lockstep:
                self.inbox.put(name, k, value)
        except Rejected as exc:
            self.reject(topic, exc)
            return
        if self.lockstep:
            for _, inputs in self.inbox.ready():
                if self.stopped:
                    return
                self.step(inputs["y"], inputs["u"], inputs["fault"])
        else:
            self.realtime(name, k, value)

    def realtime(self, name: str, k: int, value) -> None:
        if name != "y":
            self.latest[name] = value
            return
        previous = self.latest["y"]
        self.latest["y"] = (k, value)
        if previous is None:
            self.k = k                                     # join the running plant at its current step
            self.publish_estimate()
            return
        if k != previous[0] + 1:
            self.reject(topics.MEASUREMENT, Rejected("gap", f"measurement step {k} after {previous[0]}"))
        self.k = previous[0]
        self.step(previous[1], self.latest["u"], self.latest["fault"])

    def on_measurement(self, msg):
        self.receive(topics.MEASUREMENT, "y", msg, lambda m: float(self.read_vector(m, topics.MEASUREMENT_NAMES)[0]))

    def on_command(self, msg):
        self.receive(topics.COMMAND, "u", msg, lambda m: float(self.read_vector(m, topics.COMMAND_NAMES, "effort")[0]))

    def on_evaluation(self, msg):
        self.receive(topics.EVALUATION, "fault", msg,
                     lambda m: bool(self.read_vector(m, topics.EVALUATION_NAMES)[FAULT] > 0.5))

    def diagnostic_values(self):
        est = self.observer.estimate()
        return {"step": self.k, "active_law": LAWS[self.faulty], "e0": f"{est.e0[0]:.6g}",
                "pending_steps": len(self.inbox.pending)}


def main(argv=None):
    raise SystemExit(run_node(ObserverNode, argv))


if __name__ == "__main__":
    main()
