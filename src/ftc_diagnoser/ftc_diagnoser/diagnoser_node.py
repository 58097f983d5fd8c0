"""diagnoser node: the evaluation function (40) of e_0 against P_th, armed and latched, plus the
comparison detector on the raw output error y - xhat_1.

For each step k (estimate_k and y_k matched by stamp in lockstep) it publishes the evaluation vector,
and the latched /ftc/fault_detected when the flag rises. `threshold`, `raw_threshold`, `window` and
`arm_time` can be changed with `ros2 param set`; they take effect at the next step, as does a reset
after repair (the `~/reset` Trigger service, refused while P > P_th). Realtime: the steps
between two estimates it got (one lost in between) enter the evaluation window with the earlier
estimate's errors held, so that the window still spans `window` steps of time.
"""

from __future__ import annotations

import numpy as np
from std_msgs.msg import Bool
from std_srvs.srv import Trigger

from ftc_common import process
from ftc_common.inbox import StepInbox
from ftc_common.node import OK, LoopNode, Rejected
from ftc_core.graph import topics
from ftc_core.scheme.node_steps import DiagnoserStep
from ftc_core.scheme.evaluation import Diagnoser
from ftc_core.scheme.observer import Estimate

FAULT, EVALUATION_E0 = topics.EVALUATION_NAMES.index("fault"), topics.EVALUATION_NAMES.index("e0")


class DiagnoserNode(LoopNode):
    schema = "diagnoser"
    runtime_parameters = ("threshold", "raw_threshold", "window", "arm_time")

    def __init__(self, argv):
        super().__init__("diagnoser", argv)
        self.diagnoser = Diagnoser(self.p)
        self.estimate_names = Estimate.names(self.n)
        self.inbox = StepInbox(("estimate", "y"))
        self.latest_y = None
        self.pending_changes: set[str] = set()
        self.flag = False
        self.last = {"P": float("nan"), "P_raw": float("nan")}
        self.evaluation_pub = self.vector_publisher(topics.EVALUATION, topics.EVALUATION_NAMES)
        self.stepper = DiagnoserStep(self.diagnoser, len(self.estimate_names), self.vector_values(self.evaluation_pub))
        self.flag_pub = self.latched_bool(topics.FAULT_DETECTED)
        self.subscribe_vector(topics.ESTIMATE, self.estimate_names, self.on_estimate)
        self.subscribe_vector(topics.MEASUREMENT, topics.MEASUREMENT_NAMES, self.on_measurement)
        self.level, self.message = OK, "no fault"
        self.last_step = -1                  # realtime: the last estimate evaluated
        self.held_errors = None              # realtime: its (e0, y - xhat_1), held over steps not seen
        self.skipped_steps = 0
        for topic in (topics.ESTIMATE, topics.MEASUREMENT):                     # realtime only
            self.watch_input(topic, self.p["input_timeout"])
        # reset after repair: `ros2 service call /diagnoser/reset std_srvs/srv/Trigger`
        self.history: list[str] = []         # every detection and reset, on /diagnostics (and so in the bag)
        self.reset_pending = False           # accepted; applied at the next step, as parameter changes are
        self.last_t = None                   # the time of the last step evaluated
        self.create_service(Trigger, "~/reset", self.on_reset)

    def on_parameters_changed(self, names):
        self.pending_changes |= names

    def apply_changes(self) -> None:
        names, self.pending_changes = self.pending_changes, set()
        if "window" in names:
            self.diagnoser.set_window(self.p["window"])
        if "arm_time" in names:
            self.diagnoser.set_arm_time(self.p["arm_time"])
        self.diagnoser.set_threshold(self.p["threshold"] if "threshold" in names else None,
                                     self.p["raw_threshold"] if "raw_threshold" in names else None)
        self.stepper.prepare()
        self.get_logger().info("applied " + ", ".join(f"{n} = {self.p[n]}" for n in sorted(names)))

    def on_reset(self, request, response):
        """Clear the latched flag (the controller and the observer go back to (30) and (10)); detection
        re-arms arm_time after the reset. Refused while P is still above P_th: the fault is still there."""
        P, threshold = self.last["P"], float(self.diagnoser.detector.threshold[0])
        if not self.flag:
            response.success, response.message = False, "refused: no fault is latched"
        elif self.reset_pending:
            response.success, response.message = False, "refused: a reset is already waiting for the next step"
        elif not P <= threshold:
            response.success, response.message = False, (f"refused: the evaluation P = {P:.6g} is still above "
                                                         f"P_th = {threshold:.6g}")
        else:
            self.reset_pending = True
            response.success, response.message = True, (f"reset at the next step after t = {self.last_t:.6f} s "
                                                        f"(P = {P:.6g} <= P_th = {threshold:.6g}); detection re-arms "
                                                        f"{self.p['arm_time']:g} s later")
        self.get_logger().info(f"reset requested: {response.message}")
        return response

    def apply_reset(self, t: float) -> None:
        self.reset_pending, self.flag = False, False
        self.diagnoser.clear_fault()
        self.diagnoser.set_arm_time(t + self.p["arm_time"])
        self.stepper.prepare()
        self.flag_pub.publish(Bool(data=False))
        self.history.append(f"reset at t = {t:.6f} s")
        self.message = f"no fault (reset at t = {t:.6f} s; armed from t = {t + self.p['arm_time']:.6f} s)"
        self.get_logger().info(self.message)
        self.publish_diagnostics()

    def step(self, k: int, estimate: np.ndarray, y: float) -> None:
        self.start_outputs(self.evaluation_pub, topics.EVALUATION, k)
        if self.pending_changes:
            self.apply_changes()
        t = k * self.dt
        if self.reset_pending:
            self.apply_reset(t)
        self.last_t = t
        self.stepper.estimate[:] = estimate
        raw_residual = self.stepper.advance(t, y)
        evaluation = self.stepper.evaluation              # topics.EVALUATION_NAMES
        self.held_errors = (evaluation[EVALUATION_E0], raw_residual)
        self.publish_values(self.evaluation_pub, k)
        self.last = {"P": evaluation[0], "P_raw": evaluation[3]}
        if evaluation[FAULT] and not self.flag:
            self.flag = True
            self.flag_pub.publish(Bool(data=True))
            self.message = f"fault detected at t = {t:.6f} s"
            self.history.append(f"detected at t = {t:.6f} s")
            self.get_logger().info(f"fault detected at t = {t:.6f} s: P = {evaluation[0]:.6g} > P_th = "
                                   f"{evaluation[1]:.6g}")
            self.publish_diagnostics()

    def on_start(self) -> None:
        self.flag_pub.publish(Bool(data=False))

    def restart(self, k: int) -> None:
        self.diagnoser, self.flag, self.message = Diagnoser(self.p), False, "no fault"
        self.stepper = DiagnoserStep(self.diagnoser, len(self.estimate_names), self.vector_values(self.evaluation_pub))
        self.reset_pending = False
        self.held_errors = None
        self.on_start()

    def on_estimate(self, k: int, estimate) -> None:
        if not self.lockstep:
            if self.latest_y is None:
                raise Rejected("early", "estimate before any measurement")
            if k <= self.last_step:          # a second evaluation of a step would change P
                self.refuse_unless_plant_restarted(k, self.last_step, "estimate")
            elif self.held_errors is not None:
                self.hold_over(range(self.last_step + 1, k))
            self.last_step = k
            self.step(k, estimate, self.latest_y)
            return
        self.inbox.put("estimate", k, estimate)
        self.drain()

    def hold_over(self, skipped: range) -> None:
        """Realtime: the steps between two estimates, with the earlier one's errors held."""
        self.skipped_steps += len(skipped)
        for j in skipped:
            self.diagnoser.update(j * self.dt, *self.held_errors)

    def on_measurement(self, k: int, values) -> None:
        if not self.lockstep:
            self.latest_y = float(values[0])
            return
        self.inbox.put("y", k, float(values[0]))
        self.drain()

    def drain(self) -> None:
        for k, inputs in self.inbox.ready():
            self.step(k, inputs["estimate"], inputs["y"])

    def diagnostic_values(self):
        return {"P": f"{self.last['P']:.6g}", "P_th": self.p["threshold"], "P_raw": f"{self.last['P_raw']:.6g}",
                "P_raw_th": self.p["raw_threshold"], "window": self.p["window"], "arm_time": self.p["arm_time"],
                "fault_detected": self.flag, "next_step": self.inbox.next,
                "skipped_steps": self.skipped_steps, "detections": sum(e.startswith("detected") for e in self.history),
                "resets": sum(e.startswith("reset") for e in self.history), "fault_history": "; ".join(self.history)}


def main(argv=None):
    raise SystemExit(process.run([DiagnoserNode], argv))


if __name__ == "__main__":
    main()
