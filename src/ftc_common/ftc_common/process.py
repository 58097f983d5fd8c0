"""How every process of the graph runs: the loop nodes (one per process, or several composed in one, as a
ROS component container hosts them), the recorder and the player.

One rclpy start-up without rclpy's signal handlers (they would shut the context down under a running
callback), one events executor for every node of the process, a spin loop that ends when a node finishes
or a signal arrives, then each node's own clean-up and a meaningful exit code (ftc_core.graph.exit_codes).

A hosted node is an rclpy Node with the hooks of :class:`Hosted`, constructed with the process's argv.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from typing import Sequence

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from ftc_core.graph.exit_codes import EXIT_BAD_INPUT, EXIT_OK
from ftc_core.parameters.schema import ParameterError
from ftc_core.scheme.parameter_set import parse_parameters
from ftc_core.scheme.warm_up import warm_up

from . import handover, realtime

#: After a node finished by itself, how long its last messages and diagnostics get to leave the process.
LINGER_S = 0.2
#: How often the spin loop asks its nodes whether they finished (and lets the player check for a stall).
CHECK_PERIOD_S = 0.01
#: While a hand-over drain is paused: how many ready callbacks the executor may serve before the next slice
#: (spin_once serves one; a call with nothing ready returns at once).
EXECUTOR_TURN = 8
#: In a process of several nodes that end by themselves (the plant and a hosted recorder), how long the
#: first to finish waits for the others: the recorder for the loop's last messages, the plant for the
#: recorder's last progress (its closing line). The launcher's wait for a recorder apart is as long.
END_TOGETHER_S = 30.0


class Hosted:
    """The hooks :func:`run` calls on each node it hosts (mixed into the node classes)."""

    #: how the node's one-line parameter errors start
    error_prefix = "error: "
    #: set on SIGINT/SIGTERM: ends the node's own waits and threads
    closing = False

    @classmethod
    def check_command_line(cls, argv: list[str]) -> None:
        """Before rclpy.init: raise ParameterError for what rcl would answer with a traceback."""

    def exit_code(self) -> int | None:
        """None while running, else the code the node finished with (ends the process)."""
        return None

    def ends_by_itself(self) -> bool:
        """Whether the node finishes by itself at the end of a run (then a process's other nodes that end
        by themselves wait for it, for END_TOGETHER_S, before an exit 0 ends the process)."""
        return False

    def on_spin(self) -> None:
        """Called every CHECK_PERIOD_S while the process spins."""

    def on_process_end(self) -> None:
        """The process ends while this node still runs (a node beside it has finished): its last word."""

    def finish(self, signal_name: str | None) -> None:
        """Clean-up before the node is destroyed; `signal_name` when a signal ended the process."""

    # the node's endpoints join the process's hand-over while it is on (ftc_common.handover)
    def create_publisher(self, msg_type, topic, qos_profile, **kwargs):
        publisher = super().create_publisher(msg_type, topic, qos_profile, **kwargs)
        bus = handover.BUS
        return publisher if bus is None else bus.publisher(publisher, publisher.qos_profile)

    def create_subscription(self, msg_type, topic, callback, qos_profile, *, raw: bool = False, **kwargs):
        subscription = super().create_subscription(msg_type, topic, callback, qos_profile, raw=raw, **kwargs)
        if handover.BUS is not None:
            handover.BUS.subscribe(self, subscription, msg_type, callback, subscription.qos_profile, raw)
        return subscription

    def destroy_subscription(self, subscription) -> bool:
        if handover.BUS is not None:
            handover.BUS.unsubscribe(subscription)
        return super().destroy_subscription(subscription)


def make_executor():
    """rclpy's C++ EventsExecutor where there is one (Jazzy: rclpy.experimental): it delivers about 35k raw
    messages/s here against about 4k/s for the SingleThreadedExecutor, whose Python wait-set costs about
    200 us per message. FTC_EXECUTOR=single chooses the latter (for comparisons)."""
    try:
        if os.environ.get("FTC_EXECUTOR") == "single":
            raise ImportError
        from rclpy.experimental import EventsExecutor
    except ImportError:
        return SingleThreadedExecutor()
    return EventsExecutor()


def _one_line(node_class, exc) -> None:
    """A parameter error as one stderr line (a YAML parser's message spans several)."""
    print(f"{node_class.error_prefix}{' '.join(str(exc).split())}", file=sys.stderr, flush=True)


def _start_rclpy(node_classes: Sequence[type], argv: list[str]) -> int | None:
    """rclpy.init after each class has checked the command line; an exit code if that failed."""
    try:
        for node_class in node_classes:
            node_class.check_command_line(argv)
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    except ParameterError as exc:
        _one_line(node_classes[0], exc)
        return EXIT_BAD_INPUT
    except Exception as exc:          # rcl refused the command line (a malformed --ros-args, -p ...)
        _one_line(node_classes[0], f"command line refused by rcl: {exc}")
        return EXIT_BAD_INPUT
    return None


def _spin(nodes: list, ended_by: list[int], loop_threads: realtime.LoopThreads | None = None) -> int:
    """Spin every node on one executor until one finishes or a signal arrives; the process's exit code."""
    executor = make_executor()
    for node in nodes:
        executor.add_node(node)
    # spin_once (one callback a call), the nodes asked how they are every CHECK_PERIOD_S. Not
    # spin_until_future_complete on a future that never completes, CHECK_PERIOD_S at a time: every call of
    # it keeps memory for good, 24 bytes in the Jazzy wheels' EventsExecutor whatever the future, a
    # done-callback on the future in rclpy's Python executors (the resident set of every process grew by
    # ~0.18 MB a minute). spin_once costs 3-7 us more CPU per callback than the executor's own loop; both
    # in bench/executor_ring.py. EventsExecutor.spin() of these wheels never dispatches (seen here).
    bus = handover.BUS
    ending_at = None                       # once a node has finished (0): how long the others ending by themselves get
    next_check = time.monotonic()
    while not ended_by:
        if bus is not None and bus.has_work():
            # a hand-over drain ran out of its budget (a lockstep loop runs on by itself): what is ready in
            # the executor first (timers, services, DDS callbacks), then the next slice of the drain
            for _ in range(EXECUTOR_TURN):
                executor.spin_once(timeout_sec=0.0)
            bus.drain()
        else:
            executor.spin_once(timeout_sec=max(next_check - time.monotonic(), 0.0))
        now = time.monotonic()
        if now < next_check:
            continue
        next_check = now + CHECK_PERIOD_S
        if not rclpy.ok():
            break
        for node in nodes:
            node.on_spin()
        changed = loop_threads.check() if loop_threads is not None else None
        if changed:
            nodes[0].get_logger().warning(changed)
        codes = [node.exit_code() for node in nodes]
        if any(code not in (None, EXIT_OK) for code in codes):
            return _end(bus, next(code for code in codes if code not in (None, EXIT_OK)), nodes, codes)
        if EXIT_OK in codes:
            ending_at = ending_at or now + END_TOGETHER_S
            # every node that ends by itself has (or the wait is over): a recorder hosted here has then
            # every message of the run's last step, and the plant has its closing line out
            if all(code is not None for node, code in zip(nodes, codes) if node.ends_by_itself()) \
                    or now > ending_at:
                return _end(bus, EXIT_OK, nodes, codes)
    return EXIT_OK


def _end(bus, code: int, nodes: list, codes: list) -> int:
    """The process's exit code, once the nodes still running have had their last word (their final
    diagnostics: a run may end before a reader's first periodic one), what was handed over is delivered
    (to a recorder hosted here) and the last messages had LINGER_S to leave the process."""
    for node, node_code in zip(nodes, codes):
        if node_code is None:
            node.on_process_end()
    deadline = time.monotonic() + LINGER_S
    while bus is not None and bus.has_work() and time.monotonic() < deadline:
        bus.drain()
    time.sleep(LINGER_S)
    return code


def share_clock(nodes: list) -> None:
    """Composed nodes on simulated time read one /clock subscription instead of one each: the first node's
    time source drives the others' clocks (get_clock() and the logs stay in simulated time). The others'
    own time sources are detached, so `use_sim_time` is fixed for them at start-up."""
    simulated = [node for node in nodes if node.get_parameter("use_sim_time").value]
    for node in simulated[1:]:
        node._time_source.detach_node()          # rclpy keeps the time source private; no public handle
        simulated[0]._time_source.attach_clock(node.get_clock())


def prepare_if_realtime(nodes: list, priority: int) -> realtime.LoopThreads | None:
    """A process hosting realtime loop nodes loads every compiled kernel before the loop starts (numba
    loads each from its cache at its first call: a stall of a tenth of a second in the first steps,
    seen here as stale inputs) and runs ahead of the machine's other work (ftc_common.realtime). The plant's
    process and a composed one, unless it hosts the whole loop with the plant's ticker, get their inputs
    from other processes: they put their loop threads in SCHED_FIFO under their budget (returned, for the
    spin loop to check)."""
    loop_nodes = [node for node in nodes if getattr(node, "lockstep", True) is False]
    if not loop_nodes:
        return None
    warm_up(parse_parameters({}))
    realtime.hand_over_quickly()
    granted = realtime.prioritize_process(priority)
    graph_loop_nodes = len(loop_nodes[0].p["loop_nodes"])
    loop_threads = None
    ticker_here = any(node.ticks for node in loop_nodes)
    whole_loop = ticker_here and len(loop_nodes) >= graph_loop_nodes
    if (ticker_here or len(loop_nodes) > 1) and not whole_loop:
        # inputs from other processes come through the executor and DDS. With the plant's ticker and every
        # other loop node here, every step runs in the ticker's thread, and the other threads can wait; a
        # lone observer, diagnoser or controller (`separate`) is left alone too: four processes in
        # SCHED_FIFO at 1 kHz starved the recorder apart (its bag stopped after 14 messages)
        loop_threads = realtime.LoopThreads(priority, realtime.LoopThreads.budget_for(len(loop_nodes), graph_loop_nodes))
        granted = f"{granted}, {loop_threads.raise_to_fifo()}"
    nodes[0].get_logger().info(f"realtime process: {granted}, switch interval {sys.getswitchinterval() * 1e6:.0f} us")
    return loop_threads


def run(node_classes: Sequence[type], argv: list[str] | None = None) -> int:
    """main() of a process hosting `node_classes` (each constructed with argv): init, spin, clean up."""
    argv = sys.argv if argv is None else argv
    try:
        priority = realtime.requested_priority()
        handing_over, handover_state = handover.requested() if len(node_classes) > 1 else (False, "")
    except ValueError as exc:
        _one_line(node_classes[0], exc)
        return EXIT_BAD_INPUT
    if handing_over:
        handover.enable()
    failed = _start_rclpy(node_classes, argv)
    if failed is not None:
        handover.profile_read()           # no node will read it
        return failed
    nodes: list = []
    ended_by: list[int] = []

    # a signal during construction is kept, not raised: a node half made (the recorder with its bag open
    # and no mark yet) is still finished and cleaned up; construction waits for nothing, so it is short
    def on_signal(signum, _frame):
        ended_by.append(signum)
        for node in nodes:
            node.closing = True

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    code = EXIT_OK
    try:
        for node_class in node_classes:
            try:
                nodes.append(node_class(argv))
            except ParameterError as exc:
                _one_line(node_class, exc)
                return EXIT_BAD_INPUT
        handover.profile_read()           # read by the first node's participant
        if handover_state:
            nodes[0].get_logger().info(f"intra-process hand-over {handover_state}")
        for node in nodes if ended_by else ():
            node.closing = True
        share_clock(nodes)
        loop_threads = prepare_if_realtime(nodes, priority)
        code = _spin(nodes, ended_by, loop_threads)
    except (KeyboardInterrupt, ExternalShutdownException):
        code = EXIT_OK
    finally:
        handover.profile_read()           # also when a node could not be made
        signal_name = signal.Signals(ended_by[0]).name if ended_by else None
        for node in nodes:
            node.finish(signal_name)
            node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return code
