"""plant_sim node: the plant (1) with its noise, disturbances and fault; the source of /clock.

Lockstep: publishes step k (y_k, x_k, /clock t_k) and advances only when command u_k has arrived.
Realtime: advances on a wall-clock timer at 1/dt with the latest command held; a command older than
`command_timeout` is replaced by `safe_command` and the node reports STALE: one that arrived that long ago,
or one stamped that many steps back (a loop that falls behind delivers old commands on time). Like an
rcl timer, the ticker skips the periods it missed instead of making them up in a burst, so simulated
time falls behind the wall clock after a stall (counted, with the real-time factor) and the loop never
sees a catch-up burst.
"""

from __future__ import annotations

import threading
import time
from collections import Counter

import numpy as np
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Bool, UInt64

from ftc_common import process, realtime
from ftc_common.node import OK, STALE, LoopNode, Rejected
from ftc_common.qos import graph_qos
from ftc_core.graph import topics
from ftc_core.graph.cdr import serialize_clock
from ftc_core.graph.exit_codes import EXIT_DIVERGED
from ftc_core.graph.lockstep import RECORDER_LAG
from ftc_core.scheme.node_steps import PlantStep
from ftc_core.scheme.guard import check_bound
from ftc_core.scheme.plant import Plant, Scenario, make_plant

MAX_COUNTED_LAG = 1000   # realtime: command lags above this are counted as this (the p99 needs no more)
LATE_FRACTION = 0.2      # realtime: a step later than 0.2 dt counts as late
RECORDER_WAIT_S = 30.0    # after the last step: how long a lockstep plant waits for the recorder to have it all


class PlantSimNode(LoopNode):
    schema = "plant_sim"
    ticks = True

    def __init__(self, argv):
        super().__init__("plant_sim", argv)
        self.plant = make_plant(self.p, self.dt, Scenario.nominal(self.p))
        # the compiled plant's step and next measurement in one call (a model's Python plant: its own calls)
        self.stepper = PlantStep(self.plant) if isinstance(self.plant, Plant) else None
        self.names = topics.state_names(self.n)
        self.k = 0
        self.fault_published = None
        self.clock_pub = self.create_publisher(ClockMsg, topics.CLOCK, graph_qos("clock", self.lockstep))
        self.state_pub = self.vector_publisher(topics.PLANT_STATE, self.names)
        self.fault_pub = self.latched_bool(topics.PLANT_FAULT)
        self.connect_loop()
        self.latest_command = None           # realtime: (u, wall time of arrival)
        self.recorded = 0                    # lockstep: steps the recorder has on every loop topic
        self.finish_timer = None             # lockstep with a recorder: waiting for it after the last step
        self.recorder_ready = False          # its first progress message: it reads every loop topic
        self.held_command = None             # a command waiting for the recorder to catch up
        if self.p["wait_for_recorder"]:
            self.create_subscription(UInt64, topics.RECORDER_PROGRESS, self.on_recorder_progress,
                                     graph_qos("clock", True))
        self.late_steps = 0
        self.skipped_periods = 0             # realtime: wall-clock periods without a step (stalls)
        self.ticker_started = None           # realtime: time.monotonic() of the first tick
        self.max_lateness = 0.0
        self.ticked_steps = 0                # realtime: the ticker's steps, and the CPU its thread spent in them
        self.tick_cpu_ns = 0
        self.stale_steps = 0
        self.command_lag = self.max_command_lag = 0   # realtime: steps between a command's stamp and its use
        self.lag_counts: Counter[int] = Counter()      # realtime: steps of each command lag (its distribution)
        self.level, self.message = OK, "running"
        # start once the loop is connected (both modes), so that even the volatile /clock of step 0 is
        # recorded and a realtime run does not tick through its first seconds alone
        self.start_timer = self.create_timer(0.02, self.start_when_matched, clock=self.wall)
        self.waiting_logged = time.monotonic()
        self.scheduling = "lockstep (no ticker)"
        if not self.lockstep:
            self.lock = threading.Lock()

    def connect_loop(self) -> None:
        """The loop's side of the plant: the measurement it publishes and the command it takes."""
        self.measurement_pub = self.vector_publisher(topics.MEASUREMENT, topics.MEASUREMENT_NAMES)
        self.subscribe_vector(topics.COMMAND, topics.COMMAND_NAMES, self.on_command, "effort")

    def loop_waiting(self) -> list[str]:
        """What the start still waits for on the loop's side (readers of the measurement, the command)."""
        waiting = [f"{name} ({missing} reader(s))"
                   for name, pub in ((topics.MEASUREMENT, self.measurement_pub), (topics.PLANT_STATE, self.state_pub))
                   if (missing := self.readers_missing(pub, name))]
        if "controller" in self.p["loop_nodes"] and self.count_publishers(topics.COMMAND) == 0:
            waiting.append(topics.COMMAND)
        return waiting

    def publish_measurement(self, t: float) -> None:
        measured = self.stepper is not None and self.k > 0          # y_k came with the step to t_k
        self.publish_vector(self.measurement_pub, self.k, self.stepper.y if measured else self.plant.measure(t))

    def start_when_matched(self) -> None:
        """Start once the controller's command reaches us and our measurement and state publishers are
        matched with their readers: lockstep publishes step 0 (the other nodes hold their first outputs
        the same way; see LoopNode.wait_for_subscribers), realtime starts the wall-clock ticker. Once only:
        the events executor may have queued another call of this timer before it was destroyed (seen: two
        realtime tickers, the plant at twice real time)."""
        if self.start_timer is None:
            return
        waiting = self.loop_waiting()
        if not self.lockstep and self.p["wait_for_recorder"] and not self.recorder_ready:
            waiting.append("the recorder (matched with every loop topic)")   # realtime outputs are volatile
        now = time.monotonic()
        if waiting:
            if now - self.waiting_logged > 5.0:
                self.waiting_logged = now
                self.get_logger().info(f"start: waiting for {', '.join(waiting)}")
            return
        self.destroy_timer(self.start_timer)
        self.start_timer = None
        self.publish_step()
        if not self.lockstep:
            self.ticker = threading.Thread(target=self.run_realtime, daemon=True)
            self.ticker.start()

    def close(self) -> None:
        super().close()
        ticker = getattr(self, "ticker", None)
        if ticker is not None:
            ticker.join(timeout=1.0)

    def current_step(self) -> int:
        return self.k                        # the plant is the clock

    def publish_step(self) -> None:
        """Publish /clock, the true state, the measurement and (on change) the fault ground truth at t_k."""
        if self.k == 0:
            self.loop_started = time.monotonic()
        t = self.k * self.dt
        self.clock_pub.publish(serialize_clock(self.k * self.dt_ns))
        active = self.stepper.fault_active(t) if self.stepper is not None else bool(self.plant.fault_active(t)[0])
        if active != self.fault_published:
            self.fault_pub.publish(Bool(data=active))
            self.fault_published = active
            if active:
                self.get_logger().info(f"fault injected at t = {t:.6f} s")
        self.publish_vector(self.state_pub, self.k, self.plant.x[0])
        self.publish_measurement(t)

    def advance(self, u: float) -> None:
        """Apply u_k over [t_k, t_{k+1}]; stop on divergence or at the end of the scenario."""
        t = self.k * self.dt
        self.k += 1
        if self.stepper is not None:
            within = self.stepper.advance(t, self.k * self.dt, u)
        else:
            self.plant.step(t, np.array([u]))
            within = False                    # checked below
        message = None if within else check_bound("plant state", self.names, self.plant.x[0],
                                                  self.plant.model.state_bound, self.k * self.dt, self.k)
        if message:
            self.stop(EXIT_DIVERGED, message)
        elif self.k >= self.steps:
            self.loop_wall = time.monotonic() - self.loop_started
            self.finish_scenario()
        else:
            self.publish_step()

    def on_command(self, k: int, values) -> None:
        u = float(values[0])
        if self.lockstep:
            if k != self.k:
                raise Rejected("old" if k < self.k else "future", f"command for step {k} at step {self.k}")
            if self.p["wait_for_recorder"] and self.k - self.recorded > RECORDER_LAG:
                self.held_command = u          # the recorder is behind: wait for its progress
                return
            self.advance(u)
            return
        with self.lock:
            if self.latest_command is not None and k <= self.latest_command[2]:
                raise Rejected("old", f"command for step {k} after step {self.latest_command[2]}")
            self.latest_command = (u, time.monotonic(), k)

    def finish_scenario(self) -> None:
        """The last step is done. With a lockstep recorder, end only once it has every step (or has gone,
        or after RECORDER_WAIT_S): the loop's last samples, ours and those of nodes composed in our
        process, live in their writers until the recorder has them, and die with the process."""
        if self.stopped is not None:
            return
        if self.lockstep and self.p["wait_for_recorder"] and self.recorded < self.steps:
            if self.finish_timer is None:
                self.finish_requested = time.monotonic()
                self.finish_timer = self.create_timer(0.02, self.finish_scenario, clock=self.wall)
            recorder_there = self.count_publishers(topics.RECORDER_PROGRESS) > 0
            if recorder_there and time.monotonic() - self.finish_requested < RECORDER_WAIT_S:
                return
        self.stop(0, f"scenario complete: {self.steps} steps, t = {self.k * self.dt:g} s, "
                     f"{self.loop_wall:.2f} s wall ({self.steps / self.loop_wall:.0f} steps/s)", level=OK)

    def ends_by_itself(self) -> bool:
        return True                          # at the scenario's end (a recorder hosted beside it waits for that)

    def on_recorder_progress(self, msg: UInt64) -> None:
        self.recorded, self.recorder_ready = msg.data, True
        if self.finish_timer is not None and self.recorded >= self.steps:
            self.finish_scenario()
        if self.held_command is not None and self.k - self.recorded <= RECORDER_LAG:
            u, self.held_command = self.held_command, None
            self.advance(u)

    # --- realtime ------------------------------------------------------------------------------------
    def run_realtime(self) -> None:
        """Tick at 1/dt on the monotonic clock; count ticks that start later than 0.2 dt, and skip the
        periods missed by a stall (an rcl timer does the same): a burst of catch-up steps would reach
        the other nodes faster than they can follow and add its length to the loop's latency."""
        self.scheduling = realtime.raise_priority(realtime.requested_priority())
        self.get_logger().info(f"realtime ticker at {1 / self.dt:g} Hz: {self.scheduling}")
        self.ticker_started = tick = time.monotonic()
        try:
            while self.stopped is None and not self.closing:
                realtime.sleep_until(tick)
                lateness = time.monotonic() - tick
                self.max_lateness = max(self.max_lateness, lateness)
                if lateness > LATE_FRACTION * self.dt:
                    self.late_steps += 1
                missed = int(lateness // self.dt)
                self.skipped_periods += missed
                tick += (missed + 1) * self.dt
                # the step's own CPU, apart from the sleep and the clock poll before it (composed, the
                # hand-over runs the other loop nodes' steps in this thread: theirs too)
                cpu_at = time.thread_time_ns()
                self.advance(self.command_now())
                self.tick_cpu_ns += time.thread_time_ns() - cpu_at
                self.ticked_steps += 1
        except Exception as exc:
            if not self.closing:              # else: shutting down (Ctrl-C), not a failure
                self.stop(1, f"realtime loop failed: {exc!r}")

    def command_now(self) -> float:
        """Realtime: the latest command, or safe_command (reported STALE) when it arrived more than
        `command_timeout` ago or is stamped more than that many steps back: a loop that falls behind
        delivers old commands on time, and each step of such lag is a step of latency for the control."""
        with self.lock:
            latest = self.latest_command
        if latest is not None:
            self.command_lag = self.k - latest[2]
            self.max_command_lag = max(self.max_command_lag, self.command_lag)
            self.lag_counts[min(self.command_lag, MAX_COUNTED_LAG)] += 1
        timeout = self.p["command_timeout"]
        if latest is not None and time.monotonic() - latest[1] <= timeout and self.command_lag * self.dt <= timeout:
            if self.level == STALE:
                self.level, self.message = OK, "running"
                self.get_logger().info(f"command stream back at t = {self.k * self.dt:.3f} s")
                self.publish_diagnostics()
            return latest[0]
        if latest is None:                  # before the first command the loop is starting up
            return self.p["safe_command"]
        self.stale_steps += 1
        if self.level == OK:
            self.level, self.message = STALE, "command stale: applying safe_command"
            self.get_logger().warning(f"command stale at t = {self.k * self.dt:.3f} s (the latest, for step "
                                      f"{latest[2]}, arrived {time.monotonic() - latest[1]:.3f} s ago): "
                                      f"applying safe_command {self.p['safe_command']}")
            self.publish_diagnostics()
        return self.p["safe_command"]

    def diagnostic_values(self):
        elapsed = time.monotonic() - self.ticker_started if self.ticker_started is not None else 0.0
        real_time_factor = self.k * self.dt / elapsed if elapsed > 0 else 1.0   # simulated / wall time
        return {"step": self.k, "t": f"{self.k * self.dt:.6f}", "late_steps": self.late_steps,
                "max_lateness_s": f"{self.max_lateness:.6f}", "skipped_periods": self.skipped_periods,
                "real_time_factor": f"{real_time_factor:.4f}", "stale_steps": self.stale_steps,
                "command_lag_steps": self.command_lag, "max_command_lag_steps": self.max_command_lag,
                "command_lag_p99_steps": self.lag_quantile(0.99),
                "step_cpu_us": f"{self.tick_cpu_ns / 1e3 / max(self.ticked_steps, 1):.0f}",
                "scheduling": self.scheduling}


    def lag_quantile(self, q: float) -> int:
        """The q-quantile of the command lag over the steps so far (0 before any command)."""
        total, seen = sum(self.lag_counts.values()), 0
        for lag in sorted(self.lag_counts):
            seen += self.lag_counts[lag]
            if seen >= q * total:
                return lag
        return 0


def main(argv=None):
    raise SystemExit(process.run([PlantSimNode], argv))


if __name__ == "__main__":
    main()
