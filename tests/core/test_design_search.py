"""ftc-design --search (scheme/design_search.py): candidates around a file's constants, judged by the design
check, fault-free and faulty runs and a latency margin; the best set written as a ready parameter file."""

from __future__ import annotations

import subprocess
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import CONFIG, console_script

from ftc_core.scheme.parameter_set import load_parameter_file
from ftc_core.scheme.design_search import (
    DSC_LAMBDA_MAX,
    FTC_CONSTANT,
    LAMBDA_1_MIN,
    PATTERN,
    REGULATION_SHARE,
    SEARCHED,
    Candidate,
    _key,
    _pattern,
    _pattern_constant,
    _perturbed,
    design_report,
    evaluate,
    regulation_bound,
    search,
)
from ftc_core.scheme.plant import Scenario
from ftc_core.scheme.simulation import simulate


def test_perturbed_constants_stay_admissible():
    start = {"l": 1.0, "kappa": [1.0, 2.0], "dsc_lambda": [0.7, 0.1], "lambda_1": [0.6667, 2.0]}
    rng = np.random.default_rng(0)
    draws = [_perturbed(start, rng, 1.0) for _ in range(200)]
    assert min(d["l"] for d in draws) >= 1.0
    assert max(max(d["dsc_lambda"]) for d in draws) < DSC_LAMBDA_MAX
    assert min(min(d["lambda_1"]) for d in draws) >= LAMBDA_1_MIN > 1.0          # (18)
    assert len({d["kappa"][0] for d in draws}) == 200                     # they do vary
    again = np.random.default_rng(0)
    assert _perturbed(start, again, 1.0) == draws[0]                      # and reproducibly


def test_pattern_moves_one_constant_by_up_to_a_decade():
    start = {"l": 1.0, "kappa": [1.0, 2.0], "fault_rbf_width": 0.1}
    moves = _pattern(start, "fault_rbf_width")
    assert [m["fault_rbf_width"] for m in moves] == pytest.approx([0.1 * f for f in PATTERN])
    assert all(m["l"] == 1.0 and m["kappa"] == [1.0, 2.0] for m in moves)
    assert [m["kappa"] for m in _pattern(start, "kappa")][-1] == pytest.approx([10.0, 20.0])


def test_pattern_moves_the_psi_width_when_the_fault_is_detected_but_ftc_does_not_help():
    values = {"l": 1.0, "kappa": [1.0, 2.0], FTC_CONSTANT: 0.1}
    names = [name for _, name in SEARCHED]
    stuck = Candidate(values, None, None, checks={"detects_fault": True, "ftc_helps": False})
    assert _pattern_constant(stuck, set(), 0) == FTC_CONSTANT
    # once moved from this set, the constants in turn again, skipping the ones already moved from it
    tried = {(_key(values), FTC_CONSTANT), (_key(values), names[2])}
    assert _pattern_constant(stuck, tried, 2) == names[3]
    undetected = Candidate(values, None, None, checks={"detects_fault": False, "ftc_helps": False})
    assert _pattern_constant(undetected, set(), 2) == names[2]
    working = Candidate(values, None, None, checks={"detects_fault": True, "ftc_helps": True})
    assert _pattern_constant(working, set(), 1) == names[1]


def test_ranking_of_sets_that_diverge_and_of_sets_that_fail_a_claim():
    def candidate(largest_gain=1.0, **run):
        report = SimpleNamespace(failures=[], largest_gain=largest_gain)
        return Candidate({}, None, report, command_limit=50.0, **run)
    # two that diverge at step 0: the smaller largest gain first (it is nearer to taking a step)
    assert candidate(1e3, survived=0.0).score < candidate(1e8, survived=0.0).score
    assert candidate(1e8, survived=0.5).score < candidate(1e3, survived=0.0).score
    run = {"diverged": False, "survived": 20.0, "faulty_rms_x1": 0.1, "uncorrected_rms_x1": 0.4,
           "rms_x1": 0.01, "regulation_bound": 0.05}
    claims = {"regulates": True, "detects_fault": True, "ftc_helps": True, "latency_2_samples": True}
    bounded = candidate(max_abs_u=40.0, checks={**claims, "bounded_u": True}, **run)
    near = candidate(max_abs_u=55.0, checks={**claims, "bounded_u": False}, **run)
    far = candidate(max_abs_u=500.0, checks={**claims, "bounded_u": False}, **run)
    assert bounded.score < near.score < far.score
    # a claim's shortfall counts before the other conditions: far over |u| loses to one that is late too
    near_but_late = candidate(max_abs_u=55.0, checks={**claims, "bounded_u": False, "latency_2_samples": False},
                              **run)
    assert near_but_late.score < far.score


def test_a_set_that_runs_but_does_not_regulate_ranks_below_one_that_does():
    def candidate(rms_x1, regulates, ftc_ratio):
        report = SimpleNamespace(failures=[], largest_gain=1.0)
        checks = {"regulates": regulates, "detects_fault": regulates, "ftc_helps": regulates and ftc_ratio < 0.5,
                  "bounded_u": True, "latency_2_samples": True}
        faulty = {"faulty_rms_x1": ftc_ratio, "uncorrected_rms_x1": 1.0} if regulates else {}
        return Candidate({}, None, report, command_limit=100.0, regulation_bound=0.05, max_abs_u=90.0,
                         diverged=False, survived=24.0, rms_x1=rms_x1, checks=checks, **faulty)
    # what the draft's search found before the claim: x1 wandering 2 rad (docs/design-search.md)
    wanders = candidate(2.0, False, None)
    regulates_but_ftc_weak = candidate(0.001, True, 0.9)
    assert "regulates" in wanders.failures and "regulates" not in regulates_but_ftc_weak.failures
    assert regulates_but_ftc_weak.score < wanders.score
    # nearer to regulating ranks first among sets that do not
    assert candidate(0.2, False, None).score < wanders.score


# a set the draft's search found before the regulation claim (seed 1, 150 candidates, 24 s): it runs,
# with x1 wandering about 0.7 rad fault-free, and x1 drifting away was taken for a detected fault
WANDERS = {"l": 1.032, "kappa": [13.06, 0.6495, 1.836, 1.029, 0.02178],
           "rho": [0.9279, 0.5811, 1.687, 7.045, 0.6903], "dsc_lambda": [0.4052, 0.1447, 0.1154, 0.05972],
           "lambda_1": [2.152, 2.711, 1.254, 1.592], "lambda_3": [0.4472, 0.5266, 0.5011, 0.09813, 0.1694],
           "lambda_4": [39.15, 14.0, 5.767, 6.665, 19.94], "fault_rbf_width": 74.09}


def test_a_set_that_does_not_regulate_gets_no_faulty_runs_and_no_detection():
    flexible = load_parameter_file(CONFIG / "flexible_joint.yaml")
    wanders = evaluate(flexible, WANDERS, duration=24.0, delay=2)
    assert not wanders.diverged and wanders.rms_x1 > wanders.regulation_bound == pytest.approx(0.05)
    assert {"regulates", "detects_fault", "ftc_helps"} <= set(wanders.failures)
    assert np.isinf(wanders.faulty_rms_x1) and "no faulty runs" in wanders.format()
    preset = evaluate(flexible, searched_values(flexible), duration=24.0, delay=2)
    assert preset.checks["regulates"] and preset.score < wanders.score


def test_the_regulation_bound_is_a_share_of_the_start(paper, practical):
    flexible = load_parameter_file(CONFIG / "flexible_joint.yaml")
    assert regulation_bound(paper) == pytest.approx(REGULATION_SHARE * 2.0)          # x1(0) = 2
    assert regulation_bound(flexible) == pytest.approx(REGULATION_SHARE * 0.5)       # q1(0) = 0.5 rad
    at_origin = flexible.with_overrides(initial_state=[0.0, 0.0, 0.0, 0.0])
    assert regulation_bound(at_origin) == pytest.approx(REGULATION_SHARE * 0.1)      # the noise amplitude


def searched_values(params) -> dict:
    return {name: params[node][name] for node, name in SEARCHED}


def test_a_set_that_diverges_ranks_below_one_that_runs(paper, practical):
    kwargs = {"duration": 12.0, "delay": 2, "command_limit": 50.0}
    runs = evaluate(practical, searched_values(practical), **kwargs)
    diverges = evaluate(paper, searched_values(paper), **kwargs)
    assert diverges.diverged and diverges.survived == 0.0
    assert not runs.diverged and runs.checks["detects_fault"] and runs.checks["latency_2_samples"]
    assert runs.checks["regulates"] and runs.rms_x1 < runs.regulation_bound
    assert runs.score < diverges.score
    assert "ineq_37" in runs.failures and "observer_hurwitz" not in runs.failures   # docs/presets.md


def test_search_improves_on_its_start_and_writes_a_file_that_loads(tmp_path):
    out = tmp_path / "found.yaml"
    proc = subprocess.run([console_script("ftc-design"), "--params", str(CONFIG / "paper.yaml"), "--search",
                           "--trials", "12", "--seed", "4", "--duration", "12", "--keep", "3", "--out", str(out)],
                          check=False, capture_output=True, text=True, timeout=600)
    text = proc.stdout
    assert proc.returncode in (0, 1), proc.stderr
    assert "design search from" in text and "12 candidates" in text
    assert text.count("    meets: ") == 3 and text.count("    fails: ") == 3
    found = load_parameter_file(out)
    header = out.read_text().splitlines()[:2]
    assert header[0].startswith("# found by: ftc-design --params") and header[1].startswith("# fails: ")
    # the file holds the best set: evaluating it again gives the first line's verdict
    paper = load_parameter_file(CONFIG / "paper.yaml")
    best = evaluate(paper, searched_values(found), duration=12.0, delay=2,
                    command_limit=50.0)
    first = text.split("#1 ", 1)[1].split("\n#2", 1)[0]
    assert ("diverged at" in first) == best.diverged
    assert first.split("fails: ")[1].strip() == (", ".join(best.failures) or "-")


def test_search_returns_the_best_first():
    practical = load_parameter_file(CONFIG / "practical.yaml")
    found = search(practical, trials=6, seed=1, duration=12.0, keep=3)
    scores = [c.score for c in found["best"]]
    assert scores == sorted(scores) and found["evaluated"] == 6 and len(scores) == 3


def test_a_reduced_search_from_the_paper_constants_is_reproducible(paper):
    def best_sets(seed):
        found = search(paper, trials=24, seed=seed, duration=8.0, keep=3)
        return [(c.values, c.score) for c in found["best"]]
    first = best_sets(3)
    assert best_sets(3) == first
    assert best_sets(4) != first                                            # the seed does matter
    assert not all(score[0] for _, score in first), first                   # and something runs


# config/paper_searched.yaml: what the search found from the paper's printed constants (docs/design-search.md)
FRESH_SEED = 20261212        # not the seed that calibrated the file's threshold (1)


def test_the_searched_paper_preset_detects_and_recovers_with_ftc():
    searched = load_parameter_file(CONFIG / "paper_searched.yaml")
    assert [c.key for c in design_report(searched).failures] == ["lambda_3_4", "ineq_37"]  # docs/design-search.md
    scenario = Scenario.nominal(searched["plant_sim"], batch=2)
    scenario.fault_time[0] = np.inf                                      # run 0 fault-free, run 1 faulty
    with_ftc, without_ftc = simulate(searched, scenario=scenario), simulate(searched, ftc=False)
    fresh = simulate(searched, scenario=Scenario.randomized(searched["plant_sim"], np.random.default_rng(FRESH_SEED),
                                                            8, fault=False), record=False)
    assert not (with_ftc.diverged or without_ftc.diverged or fresh.diverged)
    assert np.isnan(with_ftc.detection_time[0]) and np.isnan(fresh.detection_time).all(), fresh.sup_P_after_arm
    faulty = with_ftc.summary(1)
    assert faulty["fault_time"] == 20.0 and not faulty["false_alarm"]
    assert 20.0 <= faulty["detection_time"] <= 21.5                   # the practical preset's claim
    uncorrected = without_ftc.summary()
    assert faulty["rms_x1_last_10s"] < 0.2 * uncorrected["rms_x1_last_10s"], (faulty, uncorrected)
    for run in (0, 1):
        assert with_ftc.summary(run)["max_abs_u_after_arm"] < 50.0          # the search's |u| limit
