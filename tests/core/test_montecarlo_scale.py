"""ftc-montecarlo without bags records only what the tuner takes of a run: the same runs for the tuner as
through a full recording, and the same series bit for bit."""

import math

import numpy as np
import pytest
from conftest import CONFIG

from ftc_core.analysis import tuning
from ftc_core.analysis.montecarlo import TUNING_SERIES, draws, refuse_a_set_memory_cannot_hold, set_memory, tuning_run
from ftc_core.scheme.parameter_set import load_parameter_file
from ftc_core.analysis.runs import RunData
from ftc_core.scheme.lanes import exp_into
from ftc_core.scheme.plant import Scenario
from ftc_core.scheme.simulation import SERIES, RunTooLarge, available_memory, simulate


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


@pytest.fixture(scope="module")
def lanes_batch():
    """11 runs (one group of 8 lanes and a short group) with faults, detections and a command delay."""
    params = load_parameter_file(CONFIG / "practical.yaml").with_overrides(node="diagnoser", arm_time=1.0)
    scenario = Scenario.randomized(params["plant_sim"], draws(7, True), 11, fault=True, fault_time_range=(1.2, 1.8))
    options = {"duration": 2.5, "threshold": 2e-3, "command_delay": 1}
    return params, scenario, options, simulate(params, scenario=scenario, **options)


def test_a_run_in_lanes_does_not_depend_on_the_other_runs_of_its_batch(lanes_batch):
    params, scenario, options, whole = lanes_batch
    part = simulate(params, scenario=scenario.select(slice(5, 8)), **options)      # other lanes, other neighbours
    for name in SERIES:
        np.testing.assert_array_equal(part.series[name], whole.series[name][:, 5:8] if name != "t"
                                      else whole.series[name], err_msg=name)
    np.testing.assert_array_equal(part.detection_time, whole.detection_time[5:8])
    assert np.isfinite(whole.detection_time).sum() >= 5


def test_lanes_agree_with_the_one_run_kernels(lanes_batch):
    """The batch through the SIMD lanes against the same batch run by run through the nodes' kernels."""
    params, scenario, options, lanes = lanes_batch
    one_by_one = simulate(params, scenario=scenario, lanes=False, **options)
    np.testing.assert_array_equal(lanes.detection_time, one_by_one.detection_time)
    assert not np.array_equal(lanes.series["xhat"], one_by_one.series["xhat"])     # two computations, not one
    for name in SERIES:
        want = one_by_one.series[name]
        if want.dtype == bool:
            np.testing.assert_array_equal(lanes.series[name], want, err_msg=name)
        else:
            scale = max(1.0, float(np.abs(want).max()))
            np.testing.assert_allclose(lanes.series[name], want, rtol=0, atol=1e-12 * scale, err_msg=name)


def test_the_lanes_exp_is_within_2_ulp_of_numpys():
    x = np.concatenate([np.linspace(-708.0, 709.0, 100_001), np.random.default_rng(1).uniform(-40.0, 0.0, 50_000),
                        [0.0, -1e-300, 1e-300, np.log(2.0), -np.log(2.0) / 2]])
    out = np.empty_like(x)
    exp_into(x, out, np.empty_like(x), np.empty(x.size, np.int64))
    want = np.exp(x)
    assert (np.abs(out - want) <= 2 * np.spacing(want)).all()
    assert out[-5] == 1.0
    below = np.array([-708.0, -708.5, -750.0, -1e5])           # clamped: exp(-708) instead of underflowing
    exp_into(below, out[:4], np.empty(4), np.empty(4, np.int64))
    assert (out[:4] == out[0]).all() and abs(out[0] - np.exp(-708.0)) <= 2 * np.spacing(np.exp(-708.0))


def test_the_memory_of_a_set_counts_what_it_holds_and_a_set_too_large_is_refused(batch):
    params, full, lean = batch
    kept = [tuning_run(lean, i, params) for i in range(4)]
    held = sum(a.nbytes for r in kept for a in (r.e0, r.raw_residual, r.y, r.u, r.flag))
    lean_batch = sum(a.nbytes for name, a in lean.series.items() if name != "t")
    # a set of 2 x 2 such runs in batches of 4 (no bags), and the same written as bags
    assert set_memory(params, runs=2, batch_size=4, bags=False, fresh_runs=0) >= held + lean_batch // 2
    with_bags = [tuning.TuningRun.from_run(RunData.from_sim(full, i, params)) for i in range(4)]
    held_bags = sum(a.nbytes for r in with_bags for a in (r.t, r.e0, r.raw_residual, r.y, r.u, r.flag))
    full_batch = sum(a.nbytes for name, a in full.series.items() if name != "t")
    assert set_memory(params, runs=2, batch_size=4, bags=True, fresh_runs=0) >= held_bags + full_batch // 2
    refuse_a_set_memory_cannot_hold(params, runs=2, batch_size=4, bags=True, fresh_runs=2)
    runs = available_memory() // (held // 4) + 1        # their tuning series alone: twice the memory available
    with pytest.raises(RunTooLarge, match=r"needs [\d,.]+ GiB of memory, [\d,.]+ GiB are available"):
        refuse_a_set_memory_cannot_hold(params, runs=runs, batch_size=32, bags=False, fresh_runs=runs)
