"""Sets of recordings that do not belong together (issue 24 item 5), through the console tools on real bags:
ftc-tune refuses runs of different plants or observer constants in one line and counts the same bag
given twice once; ftc-replay refuses a parameter file of another plant than the recording's before it
starts a node. The matching itself: ftc_core.analysis.run_sets."""

from __future__ import annotations

import shutil
import subprocess

import pytest
from conftest import CONFIG, console_script

from ftc_core.analysis.run_sets import SetMismatch, check_one_set, differences
from ftc_core.analysis.runs import RunData, write_run_bag
from ftc_core.scheme.parameter_set import load_parameter_file
from ftc_core.scheme.simulation import simulate


def run_cli(name, *args):
    return subprocess.run([console_script(name), *map(str, args)], capture_output=True, text=True, timeout=300)


def bag(tmp_path, name, params):
    return write_run_bag(tmp_path / f"{name}.mcap", RunData.from_sim(simulate(params), params=params))


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sets")
    one_link = load_parameter_file(CONFIG / "practical.yaml").with_overrides(duration=1.5, arm_time=0.5)
    flexible = load_parameter_file(CONFIG / "flexible_joint.yaml").with_overrides(duration=1.5, arm_time=0.5)
    return {"free": bag(tmp, "free", one_link.with_overrides(node="plant_sim", fault_time=100.0)),
            "faulty": bag(tmp, "faulty", one_link.with_overrides(node="plant_sim", fault_time=1.0)),
            "other_gamma": bag(tmp, "other_gamma", one_link.with_overrides(gamma0=one_link["observer"]["gamma0"] * 2)),
            "flexible": bag(tmp, "flexible", flexible)}


def one_error_line(proc) -> str:
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and len(lines) == 1, proc.stdout + proc.stderr
    return lines[0]


def test_ftc_tune_refuses_runs_of_another_plant_or_other_observer_constants_in_one_line(bags, tmp_path):
    line = one_error_line(run_cli("ftc-tune", bags["free"], bags["flexible"], "--out", tmp_path / "a", "--quiet"))
    assert line.startswith(f"ftc-tune: error: {bags['flexible']} does not belong in one set with {bags['free']}: ")
    assert "model 'one_link_robot' vs 'flexible_joint'" in line and "order 3 vs 4" in line, line
    line = one_error_line(run_cli("ftc-tune", bags["free"], bags["other_gamma"], "--out", tmp_path / "b", "--quiet"))
    assert "observer.gamma0" in line, line
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_ftc_tune_counts_the_same_bag_given_twice_once(bags, tmp_path):
    copy = tmp_path / "copy_of_free.mcap"
    shutil.copy(bags["free"], copy)
    proc = run_cli("ftc-tune", bags["free"], bags["faulty"], copy, bags["free"], "--out", tmp_path / "t",
                   "--quiet", "--no-plots")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert f"ftc-tune: warning: {copy} holds the same recording as {bags['free']}: counted once" in proc.stderr
    assert "ftc-tune: 2 runs (2 bags): 1 fault-free, 1 faulty" in proc.stdout, proc.stdout


def test_ftc_replay_refuses_the_parameters_of_another_plant_before_starting_anything(bags, tmp_path):
    out = tmp_path / "replay"
    line = one_error_line(run_cli("ftc-replay", bags["free"], "--params", CONFIG / "flexible_joint.yaml",
                                  "--out", out, "--quiet"))
    assert line.startswith(f"ftc-replay: error: {CONFIG / 'flexible_joint.yaml'} is not of the plant "
                           f"{bags['free']} recorded: model 'one_link_robot' vs 'flexible_joint'"), line
    assert not out.exists()


def test_differences_are_the_plant_then_the_observer_constants():
    practical = load_parameter_file(CONFIG / "practical.yaml")
    assert differences(practical, practical.with_overrides(duration=3.0, ftc_enabled=False, lockstep=False)) == []
    assert differences(practical, practical.with_overrides(dt=0.005)) == ["dt 0.001 vs 0.005"]
    assert differences(practical, practical.with_overrides(gamma0=0.5), constants=False) == []
    with pytest.raises(SetMismatch, match="b.mcap does not belong in one set with a.mcap: dt 0.001 vs 0.002"):
        check_one_set([("a.mcap", practical), ("none.mcap", None), ("b.mcap", practical.with_overrides(dt=0.002))])
