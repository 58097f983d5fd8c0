"""The flexible-joint model (scheme/flexible_joint.py) is the physical robot written in the form (1)."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
import scipy.integrate
from conftest import CONFIG, console_script
from rosgraph import domain_id

from ftc_core.parameters.schema import ParameterError, parse_yaml
from ftc_core.scheme.parameter_set import load_parameter_file, parse_parameters
from ftc_core.analysis.runs import RunData, compare, load_run, parameters_text
from ftc_core.scheme.flexible_joint import FlexibleJointRobot
from ftc_core.scheme.plant import Plant, Scenario
from ftc_core.scheme.simulation import simulate

CONSTANTS = {"link_inertia": 0.8, "motor_inertia": 0.4, "joint_stiffness": 6.0, "link_mgl": 3.0,
             "torque_fault_bias": 0.7, "torque_fault_amplitude": 0.3, "fault_rise_time": 0.25}


def robot_params(**plant):
    """config/flexible_joint.yaml without noise or disturbances, the fault at 1 s, the constants above."""
    document = parse_yaml((CONFIG / "flexible_joint.yaml").read_text())
    document["plant_sim"]["ros__parameters"].update(
        noise_amplitude=0.0, disturbance_amplitude=[0.0] * 4, fault_time=1.0, **{**CONSTANTS, **plant})
    return parse_parameters(document)


def physical_rate(t, q, torque):
    """(q1, q1', q2, q2')' of I q1'' + MgL sin q1 + k (q1 - q2) = 0, J q2'' - k (q1 - q2) = tau + tau_f."""
    c = CONSTANTS
    q1, w1, q2, w2 = q
    fault = 0.0
    if t >= 1.0:
        fault = (1 - np.exp(-(t - 1.0) / c["fault_rise_time"])) * (
            c["torque_fault_bias"] + c["torque_fault_amplitude"] * np.sin(q1))
    spring = c["joint_stiffness"] * (q1 - q2)
    return [w1, (-c["link_mgl"] * np.sin(q1) - spring) / c["link_inertia"],
            w2, (spring + torque + fault) / c["motor_inertia"]]


def test_form_1_reproduces_the_physical_robot():
    params = robot_params()["plant_sim"]
    q0 = np.array([0.4, -0.3, 0.9, 0.2])
    # x of (1) at t = 0 from the physical state: x3 = q1'', x4 = q1'''
    c = CONSTANTS
    a, b = c["link_mgl"] / c["link_inertia"], c["joint_stiffness"] / c["link_inertia"]
    x3 = -a * np.sin(q0[0]) - b * (q0[0] - q0[2])
    x4 = -a * np.cos(q0[0]) * q0[1] - b * (q0[1] - q0[3])
    x0 = np.array([q0[0], q0[1], x3, x4])
    np.testing.assert_allclose(FlexibleJointRobot.link_state(x0[None], params)[0], q0, rtol=1e-12)
    torque, dt, steps = 0.5, 1e-3, 2500
    scenario = Scenario.nominal(params)
    scenario.initial_state = x0[None].copy()
    plant = Plant(params, dt, scenario)
    u = np.array([torque * c["joint_stiffness"] / (c["link_inertia"] * c["motor_inertia"])])   # u = k/(I J) tau
    for k in range(steps):
        plant.step(k * dt, u)
    exact = scipy.integrate.solve_ivp(physical_rate, (0.0, steps * dt), q0, args=(torque,), rtol=1e-11,
                                      atol=1e-12, max_step=1e-3).y[:, -1]
    np.testing.assert_allclose(FlexibleJointRobot.link_state(plant.x, params)[0], exact, atol=2e-7)
    assert plant.x[0, 0] == pytest.approx(exact[0], abs=2e-7)
    assert abs(exact[0] - q0[0]) > 0.1           # it moved: the comparison is not of two resting states


def test_the_fault_rises_with_its_time_constant():
    model = FlexibleJointRobot(robot_params()["plant_sim"])
    tau = CONSTANTS["fault_rise_time"]
    assert model.onset(tau) == pytest.approx(1 - np.exp(-1.0))
    sudden = FlexibleJointRobot(robot_params(fault_rise_time=0.0)["plant_sim"])
    assert sudden.onset(0.0) == 1.0
    x = np.array([[0.5, 0.0, 0.0, 0.0]])
    gain = CONSTANTS["joint_stiffness"] / (CONSTANTS["link_inertia"] * CONSTANTS["motor_inertia"])
    assert model.fault(x)[0] == pytest.approx(gain * (0.7 + 0.3 * np.sin(0.5)))


def test_the_flexible_joint_has_order_4_and_its_own_parameters():
    with pytest.raises(ParameterError, match="the flexible_joint model has order 4, got 3"):
        parse_parameters({"plant_sim": {"ros__parameters": {"model": "flexible_joint"}}})
    with pytest.raises(ParameterError, match="'plant_sim.joint_stiffness': must be > 0"):
        robot_params(joint_stiffness=0.0)
    with pytest.raises(ParameterError, match="'plant_sim.joint_stiffness': unknown key"):
        parse_parameters({"plant_sim": {"ros__parameters": {"joint_stiffness": 1.0}}})


def test_lockstep_graph_runs_the_flexible_joint_like_the_offline_simulator(tmp_path):
    params = load_parameter_file(CONFIG / "flexible_joint.yaml").with_overrides(duration=2.0)
    path = tmp_path / "flexible.yaml"
    path.write_text(parameters_text(params))
    out = tmp_path / "run"
    # composed: one process start instead of five (test_composed: every layout records the same bytes)
    proc = subprocess.run([console_script("ftc-launch"), "--params", str(path), "--out", str(out), "--domain-id",
                           str(domain_id(10, 39)), "--quiet", "--no-figures", "--processes", "one"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    graph = load_run(out / "ftc")
    diff = compare(graph, RunData.from_sim(simulate(params), params=params))
    assert diff["same_steps"] and graph.steps == 2000, diff
    assert diff["max"] <= 1e-9, diff
