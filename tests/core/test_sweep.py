"""ftc-sweep: the spec, the rows (a diverging point is a row), and the same table on a local Dask cluster of
2 workers as in this process."""

from __future__ import annotations

import csv
import dataclasses
import subprocess

import pytest
from conftest import CONFIG, console_script

from ftc_core.analysis import sweep
from ftc_core.cli.sweep import run_in_process, run_on_dask
from ftc_core.parameters.schema import ParameterError
from ftc_core.scheme.parameter_set import load_parameter_file

# Short runs: armed at 3.5 s, faults in [4, 4.5] s.
MC = sweep.MonteCarloSet(runs=4, seed=3, duration=5.5, fault_time_range=(4.0, 4.5), batch_size=4)


def short():
    return load_parameter_file(CONFIG / "practical.yaml").with_overrides(node="diagnoser", arm_time=3.5)


def test_grid_and_random_specs():
    mode, points = sweep.parse_spec("sweep:\n  constants:\n    diagnoser.window: [0.25, 1.0]\n    l: [3.0, 4.0, 5.0]\n")
    assert mode == "grid" and len(points) == 6 and points[1] == {"diagnoser.window": 0.25, "l": 4.0}
    text = "sweep:\n  mode: random\n  draws: 5\n  seed: 2\n  constants:\n    fault_bias: {low: 1.0, high: 9.0, log: true}\n"
    mode, points = sweep.parse_spec(text)
    assert mode == "random" and len(points) == 5 and all(1.0 <= p["fault_bias"] <= 9.0 for p in points)
    assert sweep.parse_spec(text)[1] == points                           # the spec's seed fixes the draws
    for bad in ("nothing: 1\n", "sweep:\n  mode: spiral\n  constants: {l: [1.0]}\n",
                "sweep:\n  constants: {l: 3.0}\n", "sweep:\n  mode: random\n  constants: {l: {low: 2.0}}\n"):
        with pytest.raises(ParameterError):
            sweep.parse_spec(bad)


def test_points_are_checked_by_the_schema():
    params = short()
    sweep.validate_points(params, [{"observer.lambda_3": 0.7}])          # a number for an array: every entry
    assert sweep.apply_point(params, {"observer.lambda_3": 0.7})["observer"]["lambda_3"] == [0.7] * 4
    with pytest.raises(ParameterError, match="point 1"):
        sweep.validate_points(params, [{"window": 0.5}, {"diagnoser.no_such_constant": 1.0}])
    with pytest.raises(ParameterError, match="point 0"):
        sweep.validate_points(params, [{"diagnoser.window": -1.0}])


def test_a_diverging_point_is_a_row_and_a_requested_rate_sets_the_threshold():
    params = short()
    points = [{"observer.l": 3.0}, {"observer.l": 400.0}]
    rows = run_in_process(params, points, MC, lambda done, total: None)
    ok, diverged = rows
    assert ok["status"] == "ok" and ok["misses"] == 0 and ok["delay_median"] > 0
    assert diverged["status"] == "diverged" and diverged["diverged_in"] == "fault-free"
    assert "outside" in diverged["divergence"] and diverged["delay_median"] is None
    # with 4 fault-free runs and R = 0.25, a = 1: P_th is the second largest sup, below the sup rule's
    mc = dataclasses.replace(MC, false_alarm_rate=0.25)
    (quantile,) = run_in_process(params, points[:1], mc, lambda done, total: None)
    assert quantile["threshold"] < ok["threshold"]


def test_local_dask_cluster_gives_the_in_process_table():
    params = short()
    _, points = sweep.parse_spec("sweep:\n  constants:\n    diagnoser.window: [0.25, 1.0]\n    observer.l: [3.0, 4.0]\n")
    here = run_in_process(params, points, MC, lambda done, total: None)
    seen = []
    there, where = run_on_dask(params, points, MC, lambda done, total: seen.append(done), scheduler=None, workers=2)
    assert where == "on a local Dask cluster of 2 workers" and sorted(seen) == [1, 2, 3, 4]
    assert there == here
    assert len({r["threshold"] for r in here}) == 4                     # the points differ


def test_cli_table_and_one_line_errors(tmp_path):
    spec = tmp_path / "spec.yaml"
    spec.write_text("sweep:\n  constants:\n    diagnoser.window: [0.25, 1.0]\n")
    base = [console_script("ftc-sweep"), "--params", str(CONFIG / "practical.yaml"), "--sweep", str(spec),
            "--runs", "2", "--duration", "6", "--fault-time-range", "5,5.5", "--in-process", "--out", str(tmp_path / "o")]
    proc = subprocess.run(base, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rows = list(csv.DictReader((tmp_path / "o" / "sweep.csv").open()))
    assert [r["diagnoser.window"] for r in rows] == ["0.25", "1.0"] and {r["status"] for r in rows} == {"ok"}
    assert (tmp_path / "o" / "sweep_diagnoser_window.png").stat().st_size > 0
    spec.write_text("sweep:\n  constants:\n    diagnoser.windoe: [0.25]\n")
    proc = subprocess.run(base, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "windoe" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    spec.write_text("sweep:\n  constants:\n    diagnoser.window: [0.25]\n")
    proc = subprocess.run(base[:-5] + ["--duration", "4", "--in-process"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "before the end of the runs" in proc.stderr
