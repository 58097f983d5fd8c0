"""The compiled scheme against its numpy form (tests/core/oracle): every recorded signal to 1e-12 of the signal's
scale, and the same detection step, for the presets, batches, delays, divergence and any order n."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import CONFIG
from oracle.simulation import simulate as oracle_simulate

from ftc_core.parameters.schema import parse_yaml
from ftc_core.scheme.parameter_set import parse_parameters
from ftc_core.scheme.backstepping import BacksteppingController
from ftc_core.scheme.evaluation import Diagnoser
from ftc_core.scheme.observer import Observer
from ftc_core.scheme.plant import Plant, Scenario
from ftc_core.scheme.simulation import SERIES, simulate

TOLERANCE = 1e-12


def assert_same_run(compiled, oracle):
    """Same steps, divergence and detections; every series within TOLERANCE * max(1, max |oracle|)."""
    assert compiled.steps == oracle.steps
    assert (compiled.diverged, compiled.diverged_at, compiled.divergence) == \
        (oracle.diverged, oracle.diverged_at, oracle.divergence)
    np.testing.assert_array_equal(compiled.detection_time, oracle.detection_time)
    np.testing.assert_array_equal(compiled.raw_detection_time, oracle.raw_detection_time)
    for name in ("sup_P_after_arm", "sup_P_raw_after_arm"):
        np.testing.assert_allclose(getattr(compiled, name), getattr(oracle, name), rtol=TOLERANCE, atol=0)
    assert compiled.series.keys() == oracle.series.keys()
    for name in compiled.series:
        got, want = compiled.series[name], oracle.series[name]
        assert got.shape == want.shape, name
        if want.dtype == bool:
            np.testing.assert_array_equal(got, want, err_msg=name)
        else:
            scale = max(1.0, float(np.abs(want).max(initial=0.0)))
            np.testing.assert_allclose(got, want, rtol=0, atol=TOLERANCE * scale, err_msg=name)


def test_practical_run_through_detection_and_ftc(practical):
    # the fault moved from 20 s to 6 s (past arm_time, 5 s) to compare a third of the steps: it is
    # detected at 6.604 s (raw detector 7.332 s); 8 s covers both laws and both detections
    params = practical.with_overrides(node="plant_sim", fault_time=6.0)
    compiled, oracle = simulate(params, duration=8.0), oracle_simulate(params, duration=8.0)
    assert_same_run(compiled, oracle)
    assert np.isfinite(oracle.detection_time[0]) and oracle.detection_time[0] > 6.0
    assert np.isfinite(oracle.raw_detection_time[0])


def test_randomized_batch_with_fault_times_and_command_delay(practical):
    params = practical.with_overrides(node="diagnoser", arm_time=1.0)
    scenario = Scenario.randomized(params["plant_sim"], np.random.default_rng(11), 5, fault=True,
                                   fault_time_range=(1.5, 3.0))
    for delay in (0, 3):                # 3 s: past the last fault time (2.38 s) and the detections
        compiled = simulate(params, duration=3.0, scenario=scenario, command_delay=delay, threshold=0.02)
        oracle = oracle_simulate(params, duration=3.0, scenario=scenario, command_delay=delay, threshold=0.02)
        assert_same_run(compiled, oracle)
        assert np.isfinite(oracle.detection_time).sum() >= 2       # the comparison includes detections


def test_unrecorded_batch_gives_the_same_detections_and_sups(practical):
    scenario = Scenario.randomized(practical["plant_sim"], np.random.default_rng(5), 7, fault=False)
    compiled = simulate(practical, duration=3.0, scenario=scenario, record=False)
    assert_same_run(compiled, oracle_simulate(practical, duration=3.0, scenario=scenario, record=False))
    assert compiled.series == {}


def test_divergence_stops_every_run_at_the_first_diverging_step(practical):
    # a tight state bound: one run of the batch leaves it first, the batch stops there
    params = practical.with_overrides(node="plant_sim", state_bound=2.3)
    scenario = Scenario.randomized(params["plant_sim"], np.random.default_rng(3), 4, fault=False)
    compiled = simulate(params, duration=3.0, scenario=scenario)
    oracle = oracle_simulate(params, duration=3.0, scenario=scenario)
    assert oracle.diverged and 0 < oracle.steps < 3000
    assert_same_run(compiled, oracle)


def order_n_parameters(n: int):
    """The practical preset as an integrator chain of order n: every per-state list cut or padded with its
    last entry to n (or n + 1) entries."""
    document = parse_yaml((CONFIG / "practical.yaml").read_text())
    for section in document.values():
        values = section["ros__parameters"]
        for key, value in values.items():
            if isinstance(value, list) and key != "rbf_centers" and len(value) in (3, 4):
                size = n + len(value) - 3
                values[key] = (value + [value[-1]] * size)[:size]
        if "model" in values:
            values["model"] = "integrator_chain"
    document["/**"]["ros__parameters"]["order"] = n
    return parse_parameters(document)


@pytest.mark.parametrize("n", [1, 2, 5])
def test_any_order_integrator_chain(n):
    params = order_n_parameters(n)
    compiled, oracle = simulate(params, duration=2.0), oracle_simulate(params, duration=2.0)
    assert compiled.series["x"].shape[2] == n
    assert_same_run(compiled, oracle)


def test_block_classes_stepped_as_the_nodes_do_reproduce_the_compiled_loop(practical):
    """The node path: each block's class called once per step (here in one process), against simulate()."""
    p = practical
    dt, steps = p["observer"]["dt"], 1500
    plant = Plant(p["plant_sim"], dt, Scenario.nominal(p["plant_sim"]))
    observer, controller = Observer(p["observer"]), BacksteppingController(p["controller"])
    diagnoser = Diagnoser(p["diagnoser"])
    recorded = {name: [] for name in ("x", "y", "e0", "P", "u")}
    for k in range(steps):
        t = k * dt
        y = plant.measure(t)
        est = observer.estimate()
        P, _, flag, _ = diagnoser.update(t, est.e0, y - est.xhat[:, 1])
        u = controller.command(est, flag)
        for name, value in (("x", plant.x.copy()), ("y", y), ("e0", est.e0), ("P", P), ("u", u)):
            recorded[name].append(value)
        plant.step(t, u)
        observer.step(t, y, u, flag)
        controller.advance()
    compiled = simulate(p, duration=steps * dt)
    for name, values in recorded.items():
        np.testing.assert_array_equal(np.array(values), compiled.series[name], err_msg=name)
    assert set(recorded) < set(SERIES)
