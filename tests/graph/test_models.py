"""Plant models as plug-ins (scheme/models.py): a model from a module outside the package, found by
`module:Class` and through the entry point group, validated, run by ftc-sim and by a lockstep graph."""

from __future__ import annotations

import json
import os
import subprocess

import numpy as np
import pytest
from conftest import CONFIG, REPO, console_script
from rosgraph import domain_id

from ftc_core.parameters.schema import ParameterError, parse_yaml
from ftc_core.scheme.parameter_set import load_parameter_file, parse_parameters
from ftc_core.analysis.runs import RunData, compare, load_run, parameters_text
from ftc_core.scheme.design_search import model_command_limit
from ftc_core.scheme.models import ENTRY_POINT_GROUP, resolve_model
from ftc_core.scheme.simulation import simulate

# The worked example of docs/models.md (a one-link robot with Coulomb friction and a ramped fault): a
# plant the package does not know, in the user's own module.
PLANT_MODULE = (REPO / "docs" / "models.md").read_text().split("```python\n", 1)[1].split("```", 1)[0]

@pytest.fixture(scope="module")
def user_plants(tmp_path_factory):
    """A package `user_plants` in a tmp dir on the path, registered in the entry point group as `coulomb`.
    One for the module: numba caches the model's kernels beside its source, so the graph's processes load
    what the earlier tests compiled instead of each compiling them."""
    root = tmp_path_factory.mktemp("user_site")
    (root / "user_plants").mkdir(parents=True)
    (root / "user_plants" / "__init__.py").write_text("")
    (root / "user_plants" / "coulomb.py").write_text(PLANT_MODULE + "\n\nclass NotAModel:\n    pass\n")
    info = root / "user_plants-0.1.dist-info"
    info.mkdir()
    info.joinpath("METADATA").write_text("Metadata-Version: 2.1\nName: user_plants\nVersion: 0.1\n")
    info.joinpath("entry_points.txt").write_text(f"[{ENTRY_POINT_GROUP}]\ncoulomb = user_plants.coulomb:CoulombRobot\n")
    with pytest.MonkeyPatch.context() as monkeypatch:
        monkeypatch.syspath_prepend(str(root))
        monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(root), os.environ.get("PYTHONPATH")])))
        resolve_model.cache_clear()
        yield root
        resolve_model.cache_clear()


def user_params(tmp_path, model="user_plants.coulomb:CoulombRobot", duration=4.0, **plant):
    """config/practical.yaml with the user's model, a fault at 2 s and a detector for it, as one file."""
    base = load_parameter_file(CONFIG / "practical.yaml")
    text = parameters_text(base.with_overrides(duration=duration).with_overrides(
        node="diagnoser", arm_time=1.9, threshold=0.012, raw_threshold=0.5))
    document = parse_yaml(text)
    document["plant_sim"]["ros__parameters"].update(model=model, fault_time=2.0, fault_bias=8.0, coulomb_friction=0.4,
                                                   **plant)
    params = parse_parameters(document)
    path = tmp_path / "user.yaml"
    path.write_text(parameters_text(params))
    return path, params


def test_model_found_by_module_path_and_by_entry_point(user_plants):
    by_path = resolve_model("user_plants.coulomb:CoulombRobot")
    assert resolve_model("coulomb") is by_path and by_path.__name__ == "CoulombRobot"
    params = parse_parameters({"plant_sim": {"ros__parameters": {"model": "coulomb", "coulomb_friction": 0.25}}})
    model = by_path(params["plant_sim"])
    x = np.array([[0.3, 0.2, -0.1]])
    f2 = -0.1 * 0.2 - 10.0 * np.sin(0.3) - 0.25 * np.tanh(50.0 * 0.2)
    assert model.drift(x)[0, 1] == pytest.approx(f2, rel=1e-14)
    assert model.fault(x)[0] == params["plant_sim"]["fault_bias"]
    assert model.onset(0.25) == pytest.approx(0.5) and model.onset(2.0) == 1.0
    assert model.names == ("angle", "rate", "torque")


def test_a_model_owns_its_noise_disturbances_and_bounds(user_plants, practical):
    params = parse_parameters({"plant_sim": {"ros__parameters": {"model": "coulomb", "rate_bound": 7.0}}})
    p = params["plant_sim"]
    model = resolve_model("coulomb")(p)
    amplitude, frequency, phase = np.array([0.5, 1.0, 2.0, 0.5]), np.array([500.0, 3.0, 4.0, 5.0]), np.zeros(4)
    t, x = 0.01, np.array([0.7, 0.1, 0.2])
    d0, d = model.noise_and_disturbance(t, x, amplitude, frequency, phase)
    assert d0 == 0.5 * np.sign(np.sin(5.0))
    assert d == pytest.approx([np.sin(0.03), 2.0 * np.sin(0.04) * np.cos(0.7), 0.5 * np.sin(0.05)], rel=1e-14)
    assert model.state_bound.tolist() == [np.pi, 7.0, p["state_bound"]]
    # a built-in model keeps the plant_sim sinusoids and the shared bound
    robot = resolve_model("one_link_robot")(practical["plant_sim"])
    d0, d = robot.noise_and_disturbance(t, x, amplitude, frequency, phase)
    assert d0 == 0.5 * np.sin(5.0) and d.tolist() == (amplitude * np.sin(frequency * t))[1:].tolist()
    assert robot.state_bound.tolist() == [practical["plant_sim"]["state_bound"]] * 3


def test_the_guard_and_the_design_search_use_the_model_bounds(user_plants, tmp_path):
    _, params = user_params(tmp_path, rate_bound=0.5)
    result = simulate(params)
    assert result.diverged and "plant state x2 = " in result.divergence and "outside |.| <= 0.5" in result.divergence
    rates = result.series["x"][:, 0, 1]
    assert np.abs(rates[:-1]).max() <= 0.5 < abs(rates[-1])          # it stopped at the first step beyond
    assert not simulate(params.with_overrides(node="plant_sim", rate_bound=100.0)).diverged
    assert model_command_limit(params) == 200.0
    assert model_command_limit(load_parameter_file(CONFIG / "practical.yaml")) == 50.0


def test_a_model_whose_bounds_are_wrong_is_refused(user_plants):
    coulomb = resolve_model("coulomb")

    class TwoBounds(coulomb):
        def state_bounds(self, p):
            return [1.0, 2.0]

    p = parse_parameters({"plant_sim": {"ros__parameters": {"model": "coulomb"}}})["plant_sim"]
    with pytest.raises(ParameterError, match=r"TwoBounds.state_bounds must give 3 positive numbers, got \[1.0, 2.0\]"):
        TwoBounds(p)


@pytest.mark.parametrize("plant, message", [
    ({"coulomb_friction": "much"}, "parameter 'plant_sim.coulomb_friction': expected a number"),
    ({"coulomb_friction": -1.0}, "must be >= 0.0"),
    ({"coulomb_friction": 6.0}, "above 5.0 the link sticks"),
    ({"inertia_typo": 1.0}, "parameter 'plant_sim.inertia_typo': unknown key"),
    ({"model": "no_such_plant"}, "is no known model (known: coulomb, flexible_joint, integrator_chain, mujoco_one_link, one_link_robot;"),
    ({"model": "user_plants.missing:Plant"}, "cannot import user_plants.missing (ModuleNotFoundError"),
    ({"model": "user_plants.coulomb:Missing"}, "user_plants.coulomb has no Missing"),
    ({"model": "user_plants.coulomb:NotAModel"}, "is not a subclass of ftc_core.scheme.models.Model"),
])
def test_model_parameters_validated_like_the_rest(user_plants, plant, message):
    section = {"model": "coulomb", **plant}
    with pytest.raises(ParameterError) as caught:
        parse_parameters({"plant_sim": {"ros__parameters": section}})
    assert message in str(caught.value) and "\n" not in str(caught.value)


def test_model_order_must_match(user_plants):
    with pytest.raises(ParameterError, match="the coulomb model has order 3, got 4"):
        parse_parameters({"/**": {"ros__parameters": {"order": 4}},
                          "plant_sim": {"ros__parameters": {"model": "coulomb"}}})


def test_ftc_sim_runs_a_user_model_and_refuses_a_bad_one(user_plants, tmp_path):
    path, params = user_params(tmp_path)
    assert load_parameter_file(path)["plant_sim"]["coulomb_friction"] == 0.4     # the model's own, written
    summary = tmp_path / "summary.json"
    proc = subprocess.run([console_script("ftc-sim"), "--params", str(path), "--summary-json", str(summary)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(summary.read_text())
    here = simulate(params).summary()
    assert doc["rms_x1_last_10s"] == here["rms_x1_last_10s"] and doc["detection_time"] == here["detection_time"]
    assert doc["detection_time"] is not None and 2.0 < doc["detection_time"] < 4.0
    # the model is what ran: the package's own robot gives another trajectory
    robot = simulate(params.with_overrides(node="plant_sim", model="one_link_robot")).summary()
    assert robot["rms_x1_last_10s"] != here["rms_x1_last_10s"]
    bad = tmp_path / "bad.yaml"
    bad.write_text(path.read_text().replace("user_plants.coulomb:CoulombRobot", "user_plants.coulomb:Missing"))
    proc = subprocess.run([console_script("ftc-sim"), "--params", str(bad)], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2 and "user_plants.coulomb has no Missing" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr


def test_lockstep_graph_runs_a_user_model_like_the_offline_simulator(user_plants, tmp_path):
    path, params = user_params(tmp_path, model="coulomb")
    out, summary = tmp_path / "run", tmp_path / "run.json"
    # composed: one process start instead of five (test_composed: every layout records the same bytes)
    proc = subprocess.run([console_script("ftc-launch"), "--params", str(path), "--out", str(out),
                           "--summary-json", str(summary), "--domain-id", str(domain_id(10, 39)), "--quiet",
                           "--no-figures", "--processes", "one"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    graph = load_run(out / "ftc")
    diff = compare(graph, RunData.from_sim(simulate(params), params=params))
    assert diff["same_steps"] and diff["detection_agrees"], diff
    assert diff["max"] <= 1e-9, diff
    assert json.loads(summary.read_text())["detection_time"] is not None



def test_the_plant_node_stops_at_the_model_bound_like_the_offline_simulator(user_plants, tmp_path, domain):
    path, params = user_params(tmp_path, model="coulomb", rate_bound=0.5)
    offline = simulate(params)
    proc = subprocess.run([console_script("ftc-launch"), "--params", str(path), "--out", str(tmp_path / "run"),
                           "--domain-id", str(domain), "--quiet", "--no-figures"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 3, proc.stdout + proc.stderr
    line = next(l for l in proc.stderr.splitlines() if l.startswith("ftc-launch: run failed"))
    # the node checks after its step: the state the offline guard saw at step k is the node's after step k
    step = offline.steps
    assert "plant_sim exited with code 3" in line and f"(step {step}): plant state x2 = " in line, line
    assert "outside |.| <= 0.5" in line and "Traceback" not in proc.stderr
