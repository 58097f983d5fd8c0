"""A search for design constants that run and work: l, kappa, rho, the DSC lambdas, lambda_1,
lambda_3/lambda_4 and the fault network's Gaussian width (which decides whether the FTC law (51) can
act, docs/presets.md).

From a parameter file's constants (and optionally other files' as further starting points),
candidates are drawn around the best sets so far: most multiply every constant by a log-normal
factor, the spread shrinking each round; a few (`PATTERN`) are the round's best set with one
constant moved by up to a decade, so that a constant far from its working value (a psi width 30
times too narrow) gets there in a few rounds: the psi width when the best set detects the fault but
FTC does not help, else the constants in turn. A candidate is judged on
- the design check (Lemma 2.3 and the conditions after (37), scheme/design.py): each failure counts;
- a fault-free simulation of `duration`: it must not diverge; it must regulate (rms x1 over its last
  half at most `REGULATION_SHARE` of the initial error |x1(0)|, or of the noise amplitude if larger);
  |u| after arming within `command_limit` (by default the model's, Model.command_limit);
- the latency margin: the same run with every command applied `delay` samples late (ftc-sim
  --command-delay) must not diverge and keep rms x1 within `LATENCY_TOLERANCE` of the prompt run;
- for a set that regulates only, a faulty run (the fault at half the duration, FTC on, P_th
  calibrated as ftc-calibrate does on `THRESHOLD_DRAWS` randomised fault-free runs, plus
  `THRESHOLD_MARGIN`) against the same run without FTC: the fault detected, |u| within
  `command_limit`, and rms x1 over the last quarter of the run (the second half of the time after
  the fault: FTC learns for a while first) below `FTC_GAIN` times that without FTC;
and ranked: a set that diverges by how long it ran, then by its largest controller gain (a start
that cannot take a step has gains the RK4 step cannot follow); a set that runs by the claims it fails
(`CLAIMS`: regulation, detection, FTC better, |u| bounded), how far they are from holding (log of rms
x1 over its bound, the FTC ratio, log of |u| over the limit), the other failures, then the FTC ratio
plus the |u| excess. Pure numpy, no ROS.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ftc_core.parameters.schema import ParameterError
from ftc_core.scheme.parameter_set import ParameterSet
from ftc_core.scheme.design import DesignReport, check_design
from ftc_core.scheme.guard import Divergence
from ftc_core.scheme.models import resolve_model
from ftc_core.scheme.plant import Scenario
from ftc_core.scheme.simulation import calibrate_threshold, simulate

# (node that holds it, name); l and kappa are shared: every node that uses them gets the new value
SEARCHED = (("observer", "l"), ("observer", "kappa"), ("controller", "rho"), ("controller", "dsc_lambda"),
            ("observer", "lambda_1"), ("observer", "lambda_3"), ("observer", "lambda_4"),
            ("observer", "fault_rbf_width"))
CLAIMS = ("regulates", "detects_fault", "ftc_helps", "bounded_u")   # what the presets' claims tests ask
# Fault-free rms x1 over the run's last half at most this share of the start's error: the searched
# presets leave under 1 % of it; a set that runs with x1 wandering at the scale of its start does not regulate
REGULATION_SHARE = 0.1
LATENCY_TOLERANCE = 2.0      # a delayed run may have up to twice the prompt run's rms x1
THRESHOLD_DRAWS = 6          # the faulty run's P_th: sup of P over this many randomised fault-free runs,
THRESHOLD_MARGIN = 0.25      # plus 25 %, as ftc-calibrate sets the presets' (a nominal run's sup is far lower)
FTC_GAIN = 0.5               # FTC must at least halve rms x1 after the fault
RECOVERY_SHARE = 0.25        # the faulty runs' rms x1 over their last quarter: FTC has had time to learn
DSC_LAMBDA_MAX = 0.8         # 1/lambda_i > 5/4 of (37)
LAMBDA_1_MIN = 1.05          # lambda_1i > 1 of (18), with a margin
PATTERN = (0.1, 10 ** -0.5, 10 ** 0.5, 10.0)   # each round: the best set with one constant times these
FTC_CONSTANT = "fault_rbf_width"   # decides whether (51) can act: with too narrow a psi FTC changes nothing


def design_report(params: ParameterSet) -> DesignReport:
    """check_design on the observer and controller constants of a parameter set."""
    obs, ctrl = params["observer"], params["controller"]
    return check_design(
        order=obs["order"], l=obs["l"], kappa=obs["kappa"], gamma0=obs["gamma0"],
        theta_amplitude=obs["theta_amplitude"], theta_max=ctrl["theta_max"],
        lambda_1=obs["lambda_1"], lambda_2=obs["lambda_2"], lambda_3=obs["lambda_3"], lambda_4=obs["lambda_4"],
        dsc_lambda=ctrl["dsc_lambda"], rho=ctrl["rho"],
        rbf_centers=obs["rbf_centers"], rbf_width=obs["rbf_width"],
    )


@dataclass
class Candidate:
    values: dict                      # name -> value of the SEARCHED constants
    params: ParameterSet
    report: DesignReport
    rms_x1: float = np.inf            # fault-free, last half of the run
    faulty_rms_x1: float = np.inf     # with the fault and FTC, last quarter of the run (RECOVERY_SHARE)
    uncorrected_rms_x1: float = np.inf  # the same without FTC
    command_limit: float = np.inf
    regulation_bound: float = np.inf  # on rms_x1 (REGULATION_SHARE)
    max_abs_u: float = np.inf         # after arm_time, the fault-free run and the faulty one if made
    diverged: bool = True
    survived: float = 0.0             # [s] before the guard stopped the prompt run (its duration if none)
    delayed_rms_x1: float = np.inf
    checks: dict = field(default_factory=dict)     # the simulation's checks: name -> holds

    @property
    def failures(self) -> list[str]:
        return [c.key for c in self.report.failures] + [name for name, holds in self.checks.items() if not holds]

    @property
    def ftc_ratio(self) -> float:
        """rms x1 after the fault with FTC over that without (inf when either run diverged)."""
        if not np.isfinite(self.faulty_rms_x1) or not np.isfinite(self.uncorrected_rms_x1):
            return np.inf
        return self.faulty_rms_x1 / max(self.uncorrected_rms_x1, 1e-12)

    @property
    def score(self) -> tuple:
        if self.diverged:
            # a start that cannot take a step has gains the RK4 step cannot follow: smaller ones first
            return (True, -self.survived, float(np.nan_to_num(self.report.largest_gain, nan=np.inf)))
        failures = self.failures
        claims = sum(name in failures for name in CLAIMS)
        excess_u = _log_excess(self.max_abs_u, self.command_limit)
        # how far the failed claims are from holding ranks before the other conditions
        if "regulates" in failures:           # (its faulty runs were not made)
            return (False, -self.survived, claims, _log_excess(self.rms_x1, self.regulation_bound) + excess_u,
                    len(failures) - claims)
        shortfall = (self.ftc_ratio if "ftc_helps" in failures else 0.0) + excess_u
        return (False, -self.survived, claims, shortfall, len(failures) - claims, self.ftc_ratio + excess_u)

    def format(self) -> str:
        constants = "  ".join(f"{k}={_short(v)}" for k, v in self.values.items())
        met = [c.key for c in self.report.conditions if c.holds] + [k for k, v in self.checks.items() if v]
        faults = ("no faulty runs (it does not regulate)" if self.checks.get("regulates") is False else
                  f"after the fault {self.faulty_rms_x1:.4g} with FTC and {self.uncorrected_rms_x1:.4g} without "
                  f"(ratio {self.ftc_ratio:.3g})")
        run = (f"diverged at {self.survived:g} s" if self.diverged else
               f"rms x1 {self.rms_x1:.4g} (bound {self.regulation_bound:.3g}), {faults}, max |u| {self.max_abs_u:.4g}")
        return (f"{constants}\n    {run}; delayed rms x1 {self.delayed_rms_x1:.4g}\n"
                f"    meets: {', '.join(met) or '-'}\n    fails: {', '.join(self.failures) or '-'}")


def _log_excess(value: float, bound: float) -> float:
    """log(value / bound) where value passes bound, else 0."""
    return max(0.0, float(np.log(value / bound))) if value > 0 else 0.0


def regulation_bound(params: ParameterSet) -> float:
    """The fault-free rms x1 a set that regulates stays within: REGULATION_SHARE of the nominal start's
    |x1(0)|, or of the measurement noise's amplitude for a start at (or near) the origin."""
    plant_p = params["plant_sim"]
    return REGULATION_SHARE * max(abs(float(plant_p["initial_state"][0])), float(plant_p["noise_amplitude"]))


def _short(value) -> str:
    if isinstance(value, list):
        return "[" + ", ".join(f"{v:.4g}" for v in value) + "]"
    return f"{value:.4g}"


def _fault_free(params: ParameterSet, duration: float, delay: int):
    scenario = Scenario.nominal(params["plant_sim"], fault=False)
    return simulate(params, duration=duration, scenario=scenario, command_delay=delay, ftc=False)


def _faulty(params: ParameterSet, duration: float, threshold: float, ftc: bool):
    scenario = Scenario.nominal(params["plant_sim"], fault=True)
    scenario.fault_time[:] = duration / 2
    return simulate(params, duration=duration, scenario=scenario, ftc=ftc, threshold=threshold)


def _tail_rms(result, share: float = 0.5) -> float:
    """rms of x1 over the last `share` of the run."""
    x1 = result.series["x"][:, 0, 0]
    return float(np.sqrt(np.mean(x1[x1.size - max(1, int(share * x1.size)):] ** 2)))


def model_command_limit(params: ParameterSet) -> float:
    """The |u| the parameter file's model asks a design to keep to (Model.command_limit)."""
    plant_p = params["plant_sim"]
    return float(resolve_model(plant_p["model"])(plant_p).command_limit(plant_p))


def evaluate(base: ParameterSet, values: dict, *, duration: float, delay: int,
             command_limit: float | None = None) -> Candidate:
    """One candidate: its design report and its fault-free runs, prompt and `delay` samples late, then,
    if it regulates, its faulty runs; |u| judged against `command_limit`, by default the model's."""
    params = base.with_overrides(**values)
    command_limit = model_command_limit(params) if command_limit is None else command_limit
    candidate = Candidate(values, params, design_report(params), command_limit=command_limit,
                          regulation_bound=regulation_bound(params))
    prompt = _fault_free(params, duration, 0)
    candidate.survived = prompt.diverged_at if prompt.diverged else duration
    if prompt.diverged:
        return candidate
    candidate.diverged = False
    candidate.rms_x1 = _tail_rms(prompt)
    candidate.max_abs_u = prompt.summary()["max_abs_u_after_arm"] or 0.0
    late = _fault_free(params, duration, delay)
    candidate.delayed_rms_x1 = np.inf if late.diverged else _tail_rms(late)
    regulates = candidate.rms_x1 <= candidate.regulation_bound
    # where x1 wanders fault-free a "detected" fault is the wandering: the faulty runs are not worth their cost
    detected = regulates and _judge_fault(candidate, params, duration)
    candidate.checks = {
        "regulates": bool(regulates),
        "bounded_u": candidate.max_abs_u <= command_limit,
        f"latency_{delay}_samples": candidate.delayed_rms_x1 <= LATENCY_TOLERANCE * max(candidate.rms_x1, 1e-9),
        "detects_fault": bool(detected),
        "ftc_helps": bool(detected and candidate.ftc_ratio < FTC_GAIN),
    }
    return candidate


def _judge_fault(candidate: Candidate, params: ParameterSet, duration: float) -> bool:
    """The faulty runs with and without FTC, P_th calibrated on fault-free draws: records their rms x1
    and |u| on `candidate`; returns whether the fault was detected."""
    try:
        threshold = calibrate_threshold(params, THRESHOLD_DRAWS, seed=0, duration=duration,
                                        margin=THRESHOLD_MARGIN)["threshold"]
    except Divergence:
        threshold = np.inf                    # a draw diverged: nothing it detects counts
    faulty = _faulty(params, duration, threshold, ftc=True)
    uncorrected = _faulty(params, duration, threshold, ftc=False)
    candidate.uncorrected_rms_x1 = np.inf if uncorrected.diverged else _tail_rms(uncorrected, RECOVERY_SHARE)
    if faulty.diverged:
        candidate.max_abs_u = np.inf
        return False
    candidate.faulty_rms_x1 = _tail_rms(faulty, RECOVERY_SHARE)
    candidate.max_abs_u = max(candidate.max_abs_u, faulty.summary()["max_abs_u_after_arm"] or 0.0)
    return bool(faulty.detection_time[0] >= faulty.fault_time[0])


def _admissible(name: str, value):
    """A drawn constant moved into its admissible range: l >= 1, lambda_1i > 1 (18), DSC lambda_i < 0.8 (37)."""
    if name == "l":
        return max(1.0, float(value))
    if np.ndim(value) == 0:
        return float(value)
    if name == "dsc_lambda":
        return np.minimum(value, 0.95 * DSC_LAMBDA_MAX).tolist()
    if name == "lambda_1":
        return np.maximum(value, LAMBDA_1_MIN).tolist()
    return np.asarray(value, float).tolist()


def _perturbed(values: dict, rng: np.random.Generator, spread: float) -> dict:
    """Every constant times exp(N(0, spread)), kept in its admissible range."""
    return {name: _admissible(name, np.asarray(value, float) * np.exp(rng.normal(0.0, spread, size=np.shape(value))))
            for name, value in values.items()}


def _pattern(values: dict, name: str) -> list[dict]:
    """`values` with constant `name` (all its entries) times each PATTERN factor, the others as they are."""
    return [{**values, name: _admissible(name, np.asarray(values[name], float) * factor)} for factor in PATTERN]


def _key(values: dict) -> str:
    return repr(sorted(values.items()))


def _pattern_constant(best: Candidate, tried: set, r: int) -> str:
    """The constant round r's pattern moves change: the psi width when the best set detects the fault but
    FTC does not help, else the next in turn; never one already moved from this same set."""
    key = _key(best.values)
    if best.checks.get("detects_fault") and not best.checks.get("ftc_helps") and (key, FTC_CONSTANT) not in tried:
        return FTC_CONSTANT
    names = [name for _, name in SEARCHED]
    in_turn = names[r % len(names):] + names[:r % len(names)]
    return next((name for name in in_turn if (key, name) not in tried), in_turn[0])


def search(base: ParameterSet, *, trials: int, seed: int, duration: float, delay: int = 2,
           command_limit: float | None = None, spread: float = 0.5, keep: int = 5, starts=(),
           progress=None) -> dict:
    """Rounds of candidates around the best `keep` so far, starting from `base`'s own constants and those
    of the parameter sets `starts` (each evaluated with base's other parameters).
    Returns {"best": [Candidate, ...] best first, "evaluated": count, "wall_s": seconds}."""
    start = time.perf_counter()
    rng = np.random.default_rng(seed)
    judge = {"duration": duration, "delay": delay, "command_limit": command_limit}
    pool = [evaluate(base, {name: origin[node][name] for node, name in SEARCHED}, **judge)
            for origin in (base, *starts)]
    rounds = max(1, int(np.ceil((trials - len(pool)) / (4 * keep))))
    tried = set()                             # (set, constant) pairs already moved by a pattern
    for r in range(rounds):
        parents = sorted(pool, key=lambda c: c.score)[:keep]
        width = spread * (1.0 - 0.7 * r / rounds)
        constant = _pattern_constant(parents[0], tried, r)
        tried.add((_key(parents[0].values), constant))
        moves = _pattern(parents[0].values, constant)
        for i in range(4 * keep):
            if len(pool) >= trials:
                break
            values = moves[i] if i < len(moves) else _perturbed(parents[i % len(parents)].values, rng, width)
            try:
                pool.append(evaluate(base, values, **judge))
            except ParameterError:
                continue                      # a draw outside the schema's ranges
            if progress is not None:
                progress(len(pool), trials)
    best = sorted(pool, key=lambda c: c.score)[:keep]
    return {"best": best, "evaluated": len(pool), "wall_s": time.perf_counter() - start}
