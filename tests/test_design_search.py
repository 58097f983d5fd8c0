"""ftc-design --search (scheme/design_search.py): candidates around a file's constants, judged by the design
check, fault-free and faulty runs and a latency margin; the best set written as a ready parameter file."""

from __future__ import annotations

import subprocess

import numpy as np
from conftest import CONFIG, console_script

from ftc_core.parameters.schema import load_parameter_file
from ftc_core.scheme.design_search import DSC_LAMBDA_MAX, SEARCHED, _perturbed, evaluate, search


def test_perturbed_constants_stay_admissible():
    start = {"l": 1.0, "kappa": [1.0, 2.0], "dsc_lambda": [0.7, 0.1]}
    rng = np.random.default_rng(0)
    draws = [_perturbed(start, rng, 1.0) for _ in range(200)]
    assert min(d["l"] for d in draws) >= 1.0
    assert max(max(d["dsc_lambda"]) for d in draws) < DSC_LAMBDA_MAX
    assert len({d["kappa"][0] for d in draws}) == 200                     # they do vary
    again = np.random.default_rng(0)
    assert _perturbed(start, again, 1.0) == draws[0]                      # and reproducibly


def searched_values(params) -> dict:
    return {name: params[node][name] for node, name in SEARCHED}


def test_a_set_that_diverges_ranks_below_one_that_runs(paper, practical):
    kwargs = {"duration": 12.0, "delay": 2, "command_limit": 50.0}
    runs = evaluate(practical, searched_values(practical), **kwargs)
    diverges = evaluate(paper, searched_values(paper), **kwargs)
    assert diverges.diverged and diverges.survived == 0.0
    assert not runs.diverged and runs.checks["detects_fault"] and runs.checks["latency_2_samples"]
    assert runs.score < diverges.score
    assert "ineq_37" in runs.failures and "observer_hurwitz" not in runs.failures   # docs/presets.md


def test_search_improves_on_its_start_and_writes_a_file_that_loads(tmp_path):
    out = tmp_path / "found.yaml"
    proc = subprocess.run([console_script("ftc-design"), "--params", str(CONFIG / "paper.yaml"), "--search",
                           "--trials", "12", "--seed", "4", "--duration", "12", "--keep", "3", "--out", str(out)],
                          capture_output=True, text=True, timeout=600)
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
