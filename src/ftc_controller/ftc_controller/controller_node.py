"""controller node: DSC backstepping, law (30) until the fault flag, then the FTC law (51); back to (30)
when the flag is reset after repair.

For each step k it needs the estimate at t_k and the decision at t_k (the diagnoser's evaluation),
matched by stamp in lockstep; it publishes u_k and then advances its first-order filters (16).
Realtime: acts on each estimate with the latest decision (after estimates it did not get, its
filters first advance over those steps with their inputs held); without a fresh estimate for
`input_timeout` it publishes `safe_command` and reports STALE; when estimates come back, its filters
restart from the current virtual controls (their held states are stale).
"""

from __future__ import annotations

import time

import numpy as np
from std_msgs.msg import String

from ftc_common import process
from ftc_common.inbox import StepInbox
from ftc_common.node import OK, STALE, LoopNode
from ftc_core.graph import topics
from ftc_core.graph.exit_codes import EXIT_DIVERGED
from ftc_core.scheme.node_steps import ControllerStep
from ftc_core.scheme.backstepping import BacksteppingController
from ftc_core.scheme.guard import check_bound
from ftc_core.scheme.observer import Estimate

FAULT = topics.EVALUATION_NAMES.index("fault")
LAWS = {False: "(30)", True: "(51)"}


class ControllerNode(LoopNode):
    schema = "controller"

    def __init__(self, argv):
        super().__init__("controller", argv)
        self.controller = BacksteppingController(self.p)
        self.stepper = ControllerStep(self.controller, self.p["command_bound"])
        self.estimate_names = Estimate.names(self.n)
        self.inbox = StepInbox(("estimate", "fault"))
        self.faulty = False
        self.latest_fault = False
        self.last_estimate_wall = None
        self.last_step = -1
        self.skipped_steps = 0               # realtime: steps without an estimate, filters advanced over them
        self.u = 0.0
        self.command_pub = self.vector_publisher(topics.COMMAND, topics.COMMAND_NAMES, "effort")
        self.law_pub = self.latched_string(topics.CONTROLLER_LAW)
        self.subscribe_vector(topics.ESTIMATE, self.estimate_names, self.on_estimate)
        self.subscribe_vector(topics.EVALUATION, topics.EVALUATION_NAMES, self.on_evaluation)
        self.level, self.message = OK, f"law {LAWS[False]}"
        if not self.lockstep:
            self.create_timer(self.p["input_timeout"] / 2, self.check_stale, clock=self.wall)
        self.watch_input(topics.EVALUATION, self.p["input_timeout"])     # realtime: the decision is held

    def step(self, k: int, estimate: np.ndarray, fault: bool) -> None:
        self.start_outputs(self.command_pub, topics.COMMAND, k)
        faulty = fault and self.p["ftc_enabled"]
        if faulty != self.faulty:              # the flag rose, or was reset after repair (the diagnoser's ~/reset)
            self.faulty = faulty
            self.law_pub.publish(String(data=LAWS[faulty]))
            self.message = f"law {LAWS[faulty]}"
            self.get_logger().info(f"fault flag {'up' if faulty else 'reset'} at t = {k * self.dt:.6f} s: switching "
                                   f"control law {LAWS[not faulty]} -> {LAWS[faulty]}")
        self.stepper.estimate[:] = estimate
        u = self.stepper.command(faulty)              # and the filters (16) advanced, unless u is out of bound
        if not abs(u) <= self.p["command_bound"]:
            self.stop(EXIT_DIVERGED, check_bound("command", ["u"], [u], self.p["command_bound"], k * self.dt, k))
            return
        self.u = u
        self.last_step = k
        self.publish_vector(self.command_pub, k, (u,))

    def on_estimate(self, k: int, estimate) -> None:
        if self.lockstep:
            self.inbox.put("estimate", k, estimate)
            self.drain()
            return
        if self.stopped:
            return                            # diverged: the process is ending
        if k <= self.last_step:
            self.refuse_unless_plant_restarted(k, self.last_step, "estimate")
        self.last_estimate_wall = time.monotonic()
        if self.level == STALE:
            self.level, self.message = OK, f"law {LAWS[self.faulty]}"
            self.controller.restart_filters()
            self.get_logger().info(f"estimate stream back at t = {k * self.dt:.3f} s: filters (16) restart "
                                   f"from the current virtual controls")
            self.publish_diagnostics()
        elif self.controller.initialized and k > self.last_step + 1:
            self.skipped_steps += k - self.last_step - 1
            for _ in range(k - self.last_step - 1):         # (16) over the steps not seen, inputs held
                self.stepper.hold()
        self.step(k, estimate, self.latest_fault)

    def on_start(self) -> None:
        self.law_pub.publish(String(data=LAWS[False]))

    def restart(self, k: int) -> None:
        self.controller, self.faulty, self.latest_fault = BacksteppingController(self.p), False, False
        self.stepper = ControllerStep(self.controller, self.p["command_bound"])
        self.on_start()

    def on_evaluation(self, k: int, values) -> None:
        fault = bool(values[FAULT] > 0.5)
        if self.lockstep:
            self.inbox.put("fault", k, fault)
            self.drain()
        else:
            self.latest_fault = fault            # the diagnoser latches it (and a reset clears it)

    def drain(self) -> None:
        for k, inputs in self.inbox.ready():
            if self.stopped:
                return
            self.step(k, inputs["estimate"], inputs["fault"])

    def check_stale(self) -> None:
        """Realtime: without a fresh estimate, publish the safe command, stamped at the plant's current
        step (from /clock; a count of its own would run ahead of a plant that stalls too, and every
        genuine estimate after it would look old)."""
        if self.last_estimate_wall is None or time.monotonic() - self.last_estimate_wall <= self.p["input_timeout"]:
            return
        if self.scenario_over(self.last_step):
            return                            # the plant has stopped: no more commands to give
        if self.level != STALE:
            self.level, self.message = STALE, "estimate stale: publishing safe_command"
            self.get_logger().warning(f"estimate stale after step {self.last_step}: publishing safe_command")
            self.publish_diagnostics()
        now = self.current_step()
        k = self.last_step + 1 if now is None else now
        if k <= self.last_step:
            return                            # the clock stands still: the plant is not stepping either
        self.last_step = k
        self.publish_vector(self.command_pub, self.last_step, [self.p["safe_command"]])

    def diagnostic_values(self):
        return {"step": self.last_step, "active_law": LAWS[self.faulty], "u": f"{self.u:.6g}",
                "skipped_steps": self.skipped_steps}


def main(argv=None):
    raise SystemExit(process.run([ControllerNode], argv))


if __name__ == "__main__":
    main()
