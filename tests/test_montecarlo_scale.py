"""ftc-montecarlo without bags records only what the tuner takes of a run: the same runs for the tuner as
through a full recording, and the same series bit for bit."""

import math

import numpy as np
import pytest
from conftest import CONFIG

from ftc_core.analysis import tuning
from ftc_core.cli.montecarlo import TUNING_SERIES, draws, tuning_run
from ftc_core.parameters.schema import load_parameter_file
from ftc_core.recording.runs import RunData
from ftc_core.scheme.plant import Scenario
from ftc_core.scheme.simulation import SERIES, simulate


@pytest.fixture(scope="module")
def batch():
    params = load_parameter_file(CONFIG / "practical.yaml").with_overrides(duration=6.0)
    params = params.with_overrides(node="diagnoser", arm_time=3.0, threshold=1e-3)
    scenario = Scenario.randomized(params["plant_sim"], draws(3, True), 4, fault=True, fault_time_range=(3.5, 4.0))
    full = simulate(params, scenario=scenario, record=True)
    lean = simulate(params, scenario=scenario, record=TUNING_SERIES)
    return params, full, lean


def test_a_recording_of_some_series_holds_them_bit_for_bit(batch):
    _, full, lean = batch
    assert set(lean.series) == {"t", *TUNING_SERIES} and set(full.series) == set(SERIES)
    for name in lean.series:
        np.testing.assert_array_equal(lean.series[name], full.series[name], err_msg=name)
    for name in ("detection_time", "sup_P_after_arm", "sup_P_raw_after_arm", "threshold"):
        np.testing.assert_array_equal(getattr(lean, name), getattr(full, name), err_msg=name)
    assert np.isfinite(full.detection_time).any()          # detections, so that the flags say something


def test_tuning_run_is_the_run_of_a_full_recording(batch):
    params, full, lean = batch
    for i in range(len(full.fault_time)):
        ref = tuning.TuningRun.from_run(RunData.from_sim(full, i, params))
        got = tuning_run(lean, i, params)
        for name in ("t", "e0", "raw_residual", "y", "u", "flag"):
            np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=name)
            assert getattr(got, name).dtype == getattr(ref, name).dtype, name
        for name in ("path", "dt", "fault_time", "arm_time", "recorded_window", "recorded_threshold", "ftc",
                     "truncated", "incomplete"):
            assert getattr(got, name) == getattr(ref, name), name
        assert got.recorded_detection == ref.recorded_detection or (
            math.isnan(got.recorded_detection) and math.isnan(ref.recorded_detection))
        assert got.params is ref.params
