"""A test's own rclpy node over real DDS: publishes crafted raw CDR with the graph's QoS, records what
the nodes publish, reads /diagnostics and calls the parameter services. It has its own context and
domain and is spun in a thread."""

from __future__ import annotations

import threading
import time
from collections import defaultdict

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter, parameter_value_to_python
from sensor_msgs.msg import JointState

from ftc_common.qos import graph_qos
from ftc_core.graph import topics
from ftc_core.graph.cdr import deserialize_joint_state

DT_NS = 1_000_000
LEVEL = {DiagnosticStatus.OK: "OK", DiagnosticStatus.WARN: "WARN", DiagnosticStatus.ERROR: "ERROR",
         DiagnosticStatus.STALE: "STALE"}


class Probe:
    """The test's own rclpy node (own context and domain, spun in a thread)."""

    def __init__(self, domain: int, lockstep: bool = True, name: str = "test_probe"):
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node(name, context=self.context)
        self.lockstep = lockstep
        self.dt_ns = DT_NS                       # for the step numbers of vectors()
        self.loop_qos = graph_qos("loop", lockstep)
        self.lock = threading.Lock()
        self.raw: dict[str, list[bytes]] = defaultdict(list)
        self.sequence: dict[str, list[int]] = defaultdict(list)   # each message's publication sequence number
        self.diagnostics: dict[str, list[tuple[str, str, dict]]] = defaultdict(list)
        self.pubs = {}
        self.subs = []
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.running = True
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while self.running:
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - shutting down
                if not self.running:
                    return
                raise

    def close(self) -> None:
        self.running = False
        self.thread.join(timeout=2.0)
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)

    # publishing and recording
    def publisher(self, topic: str):
        if topic not in self.pubs:
            self.pubs[topic] = self.node.create_publisher(JointState, topic, self.loop_qos)
        return self.pubs[topic]

    def publish(self, topic: str, data: bytes) -> None:
        self.publisher(topic).publish(data)

    def record(self, topic: str, copies: int = 1) -> None:
        """Record the raw messages of `topic` (deep queue). `copies` > 1 adds more subscriptions (a
        lockstep node waits for as many subscribers as the graph has readers of its output)."""
        qos = graph_qos("loop", self.lockstep)
        qos.depth = 100_000

        def keep(data: bytes, info: dict) -> None:
            with self.lock:
                self.raw[topic].append(data)
                self.sequence[topic].append(info["publication_sequence_number"])

        self.subs.append(self.node.create_subscription(JointState, topic, keep, qos, raw=True))
        for _ in range(copies - 1):
            self.subs.append(self.node.create_subscription(JointState, topic, lambda _d: None, qos, raw=True))

    def messages(self, topic: str) -> list[bytes]:
        with self.lock:
            return list(self.raw[topic])

    def writer_start(self, topic: str) -> int:
        """The index of the first message recorded from the newest writer of `topic`: a writer numbers
        its messages from 1, so a number not above the one before begins another writer (a node
        restarted; any late message of the one it replaced came before)."""
        with self.lock:
            numbers = self.sequence[topic]
            return max((i for i in range(1, len(numbers)) if numbers[i] <= numbers[i - 1]), default=0)

    def vectors(self, topic: str) -> list[tuple[int, np.ndarray]]:
        """(step, values) of each recorded message (position, or effort for the command)."""
        out = []
        for data in self.messages(topic):
            stamp, _, _, position, _, effort = deserialize_joint_state(data)
            out.append((stamp // self.dt_ns, effort if topic == topics.COMMAND else position))
        return out

    def watch_diagnostics(self) -> None:
        def keep(msg: DiagnosticArray) -> None:
            with self.lock:
                for s in msg.status:
                    self.diagnostics[s.name].append((LEVEL[s.level], s.message,
                                                     {kv.key: kv.value for kv in s.values}))

        self.subs.append(self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, keep,
                                                       graph_qos("diagnostics", True)))

    def status(self, name: str):
        with self.lock:
            return list(self.diagnostics[name])

    def wait(self, predicate, timeout: float, what: str, procs=()):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            value = predicate()
            if value:
                return value
            for p in procs:
                assert p.poll() is None, f"a node exited (code {p.returncode}) while waiting for {what}"
            time.sleep(0.02)
        raise AssertionError(f"timed out after {timeout} s waiting for {what}")

    def matched(self, topic: str, count: int = 1) -> bool:
        return self.publisher(topic).get_subscription_count() >= count

    # parameters
    def _call(self, node: str, service: str, srv_type, request, timeout: float = 10.0):
        client = self.node.create_client(srv_type, f"/{node}/{service}")
        try:
            assert client.wait_for_service(timeout_sec=timeout), f"/{node}/{service} not available"
            # the service is found once its request reader matches; a reply sent before its writer matches
            # our reply reader is lost (Fast DDS), so a request unanswered for a while is sent again
            deadline = time.monotonic() + timeout
            while True:
                future = client.call_async(request)
                try:
                    self.wait(future.done, min(2.0, max(deadline - time.monotonic(), 0.1)), f"/{node}/{service}")
                    return future.result()
                except AssertionError:
                    client.remove_pending_request(future)
                    if time.monotonic() >= deadline:
                        raise
        finally:
            self.node.destroy_client(client)

    def set_parameters(self, node: str, **values):
        request = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg()
                                                    for k, v in values.items()])
        return self._call(node, "set_parameters", SetParameters, request).results

    def get_parameter(self, node: str, name: str):
        response = self._call(node, "get_parameters", GetParameters, GetParameters.Request(names=[name]))
        return parameter_value_to_python(response.values[0])
