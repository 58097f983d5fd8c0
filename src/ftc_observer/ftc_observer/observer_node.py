"""observer node: output filter (6) + non-fragile NN observer (10), switching to (44) on the fault flag.

Publishes the estimate at t_k. Lockstep: steps [t_k, t_{k+1}] once y_k, u_k and the decision at t_k
(from the diagnoser's evaluation) have all arrived, matched by stamp. Realtime: steps when y_{k+1}
arrives, with y_k and the latest command and decision held; after measurements it did not get (lost:
a node more than its queue behind) it integrates up to the new one with the last one held.
"""

from __future__ import annotations

from std_msgs.msg import String

from ftc_common import process
from ftc_common.inbox import StepInbox
from ftc_common.node import OK, LoopNode
from ftc_core.graph import topics
from ftc_core.graph.exit_codes import EXIT_DIVERGED
from ftc_core.scheme.node_steps import ObserverStep
from ftc_core.scheme.guard import check_bound
from ftc_core.scheme.observer import Estimate, Observer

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
        self.skipped_steps = 0                                       # realtime: steps bridged with y held
        self.inbox = StepInbox(("y", "u", "fault"))
        self.latest = {"y": None, "u": 0.0, "fault": False}          # realtime holds
        self.estimate_pub = self.vector_publisher(topics.ESTIMATE, self.names)
        self.stepper = ObserverStep(self.observer, self.p["state_bound"], self.vector_values(self.estimate_pub))
        self.mode_pub = self.latched_string(topics.OBSERVER_MODE)
        self.subscribe_vector(topics.MEASUREMENT, topics.MEASUREMENT_NAMES, lambda k, v: self.receive("y", k, v[0]))
        self.subscribe_vector(topics.COMMAND, topics.COMMAND_NAMES, lambda k, v: self.receive("u", k, v[0]), "effort")
        self.subscribe_vector(topics.EVALUATION, topics.EVALUATION_NAMES,
                              lambda k, v: self.receive("fault", k, bool(v[FAULT] > 0.5)))
        self.level, self.message = OK, f"observer {LAWS[False]}"
        for topic in (topics.MEASUREMENT, topics.COMMAND, topics.EVALUATION):   # realtime only
            self.watch_input(topic, self.p["input_timeout"])

    def on_start(self) -> None:
        """The first estimate goes out when the first measurement shows the loop is running."""
        self.mode_pub.publish(String(data=LAWS[False]))
        self.step(0.0, 0.0, False, steps=0)

    def restart(self, k: int) -> None:
        self.observer, self.faulty, self.k = Observer(self.p), False, k
        self.stepper = ObserverStep(self.observer, self.p["state_bound"], self.vector_values(self.estimate_pub))
        self.latest.update(u=0.0, fault=False)
        self.message = f"observer {LAWS[False]}"
        self.on_start()

    def step(self, y: float, u: float, fault: bool, steps: int = 1) -> None:
        """`steps` RK4 steps from t_k (one in lockstep; none for the first estimate) with y, u and the mode
        decided at t_k held; then publish the estimate at the step reached."""
        faulty = fault and self.p["ftc_enabled"]
        if faulty != self.faulty:              # the flag rose, or was reset after repair (the diagnoser's ~/reset)
            self.faulty = faulty
            self.mode_pub.publish(String(data=LAWS[faulty]))
            self.message = f"observer {LAWS[faulty]}"
            self.get_logger().info(f"fault flag {'up' if faulty else 'reset'} at t = {self.k * self.dt:.6f} s: "
                                   f"switching observer {LAWS[not faulty]} -> {LAWS[faulty]}")
        within = self.stepper.advance(self.k, steps, float(y), float(u), faulty)
        self.k += steps
        if not within:
            self.stop(EXIT_DIVERGED, check_bound("observer state", ["observer"], self.observer.state.ravel(),
                                                 self.p["state_bound"], self.k * self.dt, self.k))
            return
        if self.steps is not None and self.k >= self.steps:
            return                        # the scenario's last step was k - 1: nothing more to publish
        self.publish_values(self.estimate_pub, self.k)

    def receive(self, name: str, k: int, value) -> None:
        if not self.lockstep:
            if not self.started and name == "y":
                self.k = k                                 # join the running plant at its current step
                self.start_outputs(self.estimate_pub, topics.ESTIMATE, k)
            self.realtime(name, k, value)
            return
        self.inbox.put(name, k, value)                     # first: a rejected input changes nothing
        if not self.started and name == "y":
            self.start_outputs(self.estimate_pub, topics.ESTIMATE, k)
        for _, inputs in self.inbox.ready():
            if self.stopped:
                return
            self.step(inputs["y"], inputs["u"], inputs["fault"])

    def realtime(self, name: str, k: int, value) -> None:
        if name != "y":
            self.latest[name] = value
            return
        previous = self.latest["y"]
        self.latest["y"] = (k, value)
        if previous is None:
            return
        if k <= previous[0]:
            self.latest["y"] = previous                    # an old measurement changes nothing
            self.refuse_unless_plant_restarted(k, previous[0], "measurement")
            self.latest["y"] = (k, value)
            return
        self.k = previous[0]
        self.skipped_steps += k - previous[0] - 1
        self.step(previous[1], self.latest["u"], self.latest["fault"], steps=k - previous[0])

    def diagnostic_values(self):
        est = self.observer.estimate()
        return {"step": self.k, "active_law": LAWS[self.faulty], "e0": f"{est.e0[0]:.6g}",
                "pending_steps": len(self.inbox.pending), "skipped_steps": self.skipped_steps}


def main(argv=None):
    raise SystemExit(process.run([ObserverNode], argv))


if __name__ == "__main__":
    main()
