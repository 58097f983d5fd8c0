"""The scheme on a robot (docs/robot.md): the MuJoCo one-link robot against the built-in model, its
actuator fault and bad models; the graph on ros2_control-shaped topics (mujoco_plant, robot_adapter)
in lockstep equal to the offline loop, and in realtime."""

from __future__ import annotations

import time

import numpy as np
import pytest
from conftest import CONFIG
from test_graph import launch

from ftc_core.parameters.schema import ParameterError
from ftc_core.scheme.parameter_set import load_parameter_file, parse_parameters
from ftc_core.analysis.runs import RunData, compare, load_run, parameters_text
from ftc_core.scheme.plant import Plant, Scenario

pytest.importorskip("mujoco", reason="the MuJoCo robot needs mujoco (requirements.txt)")

from ftc_core.plants.mujoco_link import MujocoOneLinkPlant  # noqa: E402

# the paper's artificial terms, the disturbances and the noise off; no fault
PHYSICAL = {"noise_amplitude": 0.0, "disturbance_amplitude": [0.0, 0.0, 0.0], "fault_enabled": False}


def plant_params(**values) -> dict:
    return parse_parameters({"plant_sim": {"ros__parameters": values}})["plant_sim"]


def open_loop(plant, dt: float, duration: float) -> np.ndarray:
    """x over [0, duration] under u(t) = 1 + 2 sin(1.3 t), held over each step."""
    xs = [plant.x[0].copy()]
    for k in range(int(round(duration / dt))):
        t = k * dt
        plant.step(t, np.array([1.0 + 2.0 * np.sin(1.3 * t)]))
        xs.append(plant.x[0].copy())
    return np.array(xs)


def test_mujoco_one_link_agrees_with_the_builtin_model_open_loop():
    """10 s open loop, dt = 5 ms: MuJoCo's RK4 of mjcf/one_link.xml and the compiled RK4 of (52) without
    its artificial terms integrate the same ODE with the same scheme, so they differ by round-off only
    (measured 1e-14); 1e-9 leaves room for other BLAS or compilers, a modelling error would be >> 1e-3."""
    dt = 0.005
    builtin = plant_params(model="ftc_core.plants.physical_one_link:PhysicalOneLink", **PHYSICAL)
    mujoco = plant_params(model="mujoco_one_link", **PHYSICAL)
    a = open_loop(Plant(builtin, dt, Scenario.nominal(builtin)), dt, 10.0)
    b = open_loop(MujocoOneLinkPlant(mujoco, dt, Scenario.nominal(mujoco)), dt, 10.0)
    assert np.abs(a[:, 0]).max() > 0.5                  # the link moves: the comparison means something
    assert np.abs(a[:, 0] - b[:, 0]).max() < 1e-9
    assert np.abs(a - b).max() < 1e-9                    # rate and torque too


def test_actuator_fault_from_fault_time():
    """A torque bias and a loss of effectiveness change nothing before fault_time and the motion after it."""
    dt = 0.005
    healthy = plant_params(model="mujoco_one_link", **{**PHYSICAL, "fault_enabled": True}, fault_time=1.0,
                           actuator_bias=0.0, actuator_loss=0.0)
    runs = {}
    for name, fault in {"healthy": {}, "bias": {"actuator_bias": 2.0}, "loss": {"actuator_loss": 1.0}}.items():
        p = {**healthy, **fault}
        runs[name] = open_loop(MujocoOneLinkPlant(p, dt, Scenario.nominal(p)), dt, 2.0)
    before = int(round(1.0 / dt))                       # x at 1.0 s is the last one before the fault acts
    for name in ("bias", "loss"):
        assert np.array_equal(runs[name][: before + 1], runs["healthy"][: before + 1]), name
        assert np.abs(runs[name][-1, 0] - runs["healthy"][-1, 0]) > 1e-3, name


def test_bad_mujoco_models_are_one_line(tmp_path):
    with pytest.raises(ParameterError, match="plant_sim.mjcf.*no such file"):
        plant_params(model="mujoco_one_link", mjcf=str(tmp_path / "missing.xml"))
    (tmp_path / "broken.xml").write_text("<mujoco><worldbody><body></mujoco>")
    p = plant_params(model="mujoco_one_link", mjcf=str(tmp_path / "broken.xml"))
    with pytest.raises(ParameterError, match="plant_sim.mjcf") as caught:
        MujocoOneLinkPlant(p, 0.001, Scenario.nominal(p))
    assert "\n" not in str(caught.value)
    (tmp_path / "no_motor.xml").write_text('<mujoco><worldbody><body><joint name="joint1" type="hinge"/>'
                                           '<geom size="0.1"/></body></worldbody></mujoco>')
    p = plant_params(model="mujoco_one_link", mjcf=str(tmp_path / "no_motor.xml"))
    with pytest.raises(ParameterError, match="one actuator of dyntype 'user'"):
        MujocoOneLinkPlant(p, 0.001, Scenario.nominal(p))


def test_robot_adapter_section_is_checked():
    base = {"/**": {"ros__parameters": {}}}
    with pytest.raises(ParameterError, match="robot_adapter.joints"):
        parse_parameters({**base, "robot_adapter": {"ros__parameters": {"joints": ["a"]}}})
    with pytest.raises(ParameterError, match="command_joints.*must name the joint 'joint2'"):
        parse_parameters({**base, "robot_adapter": {"ros__parameters": {"joint": "joint2"}}})
    with pytest.raises(ParameterError, match="command_scale.*must not be 0"):
        parse_parameters({**base, "robot_adapter": {"ros__parameters": {"command_scale": 0.0}}})


def robot_params(tmp_path, duration: float, **shared):
    """config/mujoco_robot.yaml, shortened: the MuJoCo robot on ros2_control topics."""
    params = load_parameter_file(CONFIG / "mujoco_robot.yaml").with_overrides(duration=duration, **shared)
    path = tmp_path / "robot.yaml"
    path.write_text(parameters_text(params))
    assert "robot_adapter" in load_parameter_file(path).extra
    return path, params


def test_lockstep_robot_graph_equals_the_offline_loop(tmp_path):
    """mujoco_plant + robot_adapter + observer, diagnoser, controller (composed: one process start instead
    of five) and the recorder, 1 s at dt = 1 ms: the bag is the offline loop of the same robot to 1e-9."""
    path, params = robot_params(tmp_path, 1.0)
    proc, out, doc = launch(tmp_path, path, "--processes", "one")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    graph = load_run(out / "ftc")
    from ftc_core.scheme.simulation import simulate
    offline = RunData.from_sim(simulate(params), params=params)
    diff = compare(graph, offline)
    assert diff["same_steps"] and graph.steps == 1000, diff
    assert diff["max"] <= 1e-9, diff
    logs = "".join(log.read_text() for log in (out / "logs" / "ftc").glob("*.log"))
    assert "rejected" not in logs and "foreign" not in logs


def realtime_robot_run(tmp_path, duration: float, layout: str = "plant-apart"):
    """ftc-launch --mode realtime at dt = 5 ms on the robot graph (by default the robot apart), a stale
    command after 0.2 s (as test_graph's realtime test); the last status of each node from the bag, and the run."""
    path, params = robot_params(tmp_path, duration, dt=0.005)
    params = params.with_overrides(node="plant_sim", command_timeout=0.2)
    path.write_text(parameters_text(params))
    proc, out, doc = launch(tmp_path, path, "--mode", "realtime", "--processes", layout, name="rt")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    from ftc_core.graph import topics
    from ftc_core.recording.codec import deserialize
    from ftc_core.recording.reader import BagReader
    last = {}
    for _, _, data in BagReader(out / "ftc").messages([topics.DIAGNOSTICS]):
        for status in deserialize("diagnostic_msgs/msg/DiagnosticArray", data).status:
            last[status.name] = {kv.key: kv.value for kv in status.values}
    return last, load_run(out / "ftc")


@pytest.mark.realtime
@pytest.mark.parametrize("duration", [3.0, 40.0])
def test_realtime_robot_graph_keeps_up(tmp_path, duration):
    """dt = 5 ms on the wall clock through the ros2_control-shaped topics, without a stale command. Opt-in
    (-m realtime) as the other closed-loop realtime tests: at dt = 5 ms this loop (built-in plant or MuJoCo)
    diverges with 3 steps of command latency (simulate(..., command_delay=3)), which a loaded 2-core
    machine gives it (seen here at load 15-28: u beyond command_bound after 0.75-1.04 s)."""
    last, run = realtime_robot_run(tmp_path, duration)
    assert last["plant_sim"]["mode"] == "realtime" and int(last["robot_adapter"]["commands_sent"]) > 0
    assert int(last["plant_sim"]["stale_steps"]) == 0, last["plant_sim"]
    assert run.steps > 0.9 * duration / 0.005


def test_realtime_robot_graph_composed_applies_fresh_commands(tmp_path):
    """The same closed loop at dt = 5 ms on the wall clock, the robot, the adapter and the three nodes in one
    process: each tick runs the loop through the hand-over in the ticker's thread, so the command the robot
    applies is that of its own step (or one or two behind when a drain is cut short) however loaded the
    machine: a stall delays the tick, it does not age the command. Hence in the default suite, unlike the
    robot apart (above), where a loaded machine gives the loop the 3 steps of latency that diverge it."""
    last, run = realtime_robot_run(tmp_path, 3.0, layout="one")
    plant = last["plant_sim"]
    assert plant["mode"] == "realtime" and int(last["robot_adapter"]["commands_sent"]) > 0, last
    assert int(plant["stale_steps"]) == 0 and int(plant["command_lag_p99_steps"]) <= 2, plant
    assert run.steps == 600, run.steps            # every step on every loop topic: nothing lost in a stall
    assert np.isfinite(run.u).all() and np.abs(run.x[:, 0]).max() < 10.0


def test_realtime_adapter_on_a_robot_of_its_own_time(tmp_path):
    """The adapter alone in realtime with publish_clock (a robot without a simulator's /clock), the probe
    as the robot and its controllers: joint states stamped on the robot's own clock, 5 ms apart with
    jitter, become measurements of steps 0, 1, 2, ... (and /clock t_k = k dt), the named joint's position
    scaled; a command u of step k reaches the forward command controller as command_scale * u at the
    joint's place among command_joints; a joint state without the joint, or of a step already sent,
    is refused and counted. No closed loop, so nothing depends on the machine's load."""
    import rclpy
    from probe import Probe
    from rosgraph import domain_id, executable, ros_env, start, stop
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from ftc_common.qos import graph_qos
    from ftc_core.graph import topics
    from ftc_core.graph.cdr import serialize_joint_state

    params = load_parameter_file(CONFIG / "mujoco_robot.yaml").with_overrides(dt=0.005, lockstep=False)
    params.extra["robot_adapter"] = {"joint": "elbow", "command_joints": ["shoulder", "elbow"],
                                     "command_scale": 2.5, "measurement_scale": -1.0, "publish_clock": True,
                                     "command_topic": "/arm_controller/commands"}
    path = tmp_path / "robot.yaml"
    path.write_text(parameters_text(params))
    domain = domain_id(60, 89)
    adapter = start([executable("ftc_robot", "robot_adapter_node"), "--ros-args", "--params-file", path],
                    ros_env(domain), log=tmp_path / "adapter.log")
    probe = Probe(domain, lockstep=False)
    received: dict[str, list] = {"commands": [], "clock": []}
    try:
        node = probe.node
        joints = node.create_publisher(JointState, "/joint_states", 10)
        node.create_subscription(Float64MultiArray, "/arm_controller/commands",
                                 lambda m: received["commands"].append(list(m.data)), 10)
        node.create_subscription(Clock, topics.CLOCK, lambda m: received["clock"].append(
            m.clock.sec * 10**9 + m.clock.nanosec), graph_qos("clock", False))
        probe.record(topics.MEASUREMENT)
        probe.watch_diagnostics()
        probe.wait(lambda: joints.get_subscription_count() and probe.matched(topics.COMMAND)
                   and node.count_publishers(topics.MEASUREMENT) and node.count_publishers(topics.CLOCK)
                   and node.count_publishers("/arm_controller/commands"), 60, "the adapter", [adapter])
        time.sleep(1.0)                                    # the adapter's side of the matching, too
        origin = 1_700_000_000 * 10**9 + 123_456_789      # the robot's own clock
        jitter = [0, 400_000, -300_000, 100_000]           # within half a step
        for i in range(4):
            msg = JointState(name=["shoulder", "elbow"], position=[9.0, 0.1 * (i + 1)], velocity=[0.0, 0.0])
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(origin + i * 5_000_000 + jitter[i], 10**9)
            joints.publish(msg)
            time.sleep(0.05)
        joints.publish(JointState(name=["shoulder"], position=[1.0]))      # no elbow: refused
        probe.wait(lambda: len(probe.messages(topics.MEASUREMENT)) >= 4, 30, "4 measurements", [adapter])
        probe.dt_ns = 5_000_000
        steps = probe.vectors(topics.MEASUREMENT)
        assert [k for k, _ in steps] == [0, 1, 2, 3]
        assert np.allclose([v[0] for _, v in steps], [-0.1, -0.2, -0.3, -0.4], rtol=0, atol=1e-15)
        probe.publish(topics.COMMAND, serialize_joint_state(3 * 5_000_000, ["u"], [], effort=[0.8]))
        probe.wait(lambda: received["commands"], 30, "the forwarded command", [adapter])
        assert received["commands"][0] == [0.0, 2.0]
        probe.wait(lambda: received["clock"] and received["clock"][-1] == 3 * 5_000_000, 30, "/clock", [adapter])
        status = probe.wait(lambda: next((s for s in reversed(probe.status("robot_adapter"))
                                          if any(k.startswith("rejected") for k in s[2])), None), 30,
                            "a rejection on /diagnostics", [adapter])
        assert status[2]["rejected /joint_states:names"] == "1"
    finally:
        probe.close()
        stop(adapter)
