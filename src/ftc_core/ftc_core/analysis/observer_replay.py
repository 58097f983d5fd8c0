"""Replaying the observer over recorded runs with other constants: :class:`ftc_core.scheme.observer.Observer`
(the node's code) driven by the recorded y, u and decision. A detection found offline is exact for the
closed loop as long as it is not later than the recorded run's own FTC switch (the loop is causal)."""

from __future__ import annotations

import warnings
from dataclasses import replace
from typing import Sequence

import numpy as np

from ftc_core.analysis.running_maxima import Progress
from ftc_core.analysis.tuning import TuningRun
from ftc_core.scheme.parameter_set import ParameterSet
from ftc_core.scheme.observer import Observer


def replay_observer(runs: Sequence[TuningRun], params: ParameterSet, progress: Progress = None
                    ) -> list[tuple[np.ndarray, np.ndarray]]:
    """(e0, y - xhat_1) per run from the Observer of ``params`` (all runs in one batch) driven by the
    recorded y_k, u_k and the recorded decision at t_k (mode (44) when it is set and ftc_enabled),
    from the parameters' initial estimate: the calls the observer node makes at each step."""
    p = params["observer"]
    dt = p["dt"]
    for r in runs:
        if r.steps and (abs(r.dt - dt) > 1e-15 or r.t[0] != 0.0):
            raise ValueError(f"{r.path}: recorded with dt = {r.dt:g} s from t = {r.t[0]:g} s; the replay needs "
                             f"dt = {dt:g} s from t = 0")
    R, K = len(runs), max(r.steps for r in runs)
    Y, U, F = np.zeros((K, R)), np.zeros((K, R)), np.zeros((K, R), bool)
    for i, r in enumerate(runs):
        Y[:r.steps, i], U[:r.steps, i], F[:r.steps, i] = r.y, r.u, r.flag & p["ftc_enabled"]
    observer = Observer(p, R)
    e0, residual = np.empty((K, R)), np.empty((K, R))
    with np.errstate(all="ignore"):                   # a replay with other constants may diverge: NaN, reported
        for k in range(K):
            est = observer.estimate()
            e0[k] = est.e0
            residual[k] = Y[k] - est.xhat[:, 1]
            observer.step(k * dt, Y[k], U[k], F[k])
            if progress is not None and (k % 2000 == 0 or k == K - 1):
                progress(k + 1, K)
    return [(e0[:r.steps, i].copy(), residual[:r.steps, i].copy()) for i, r in enumerate(runs)]


def replay_constants(runs: Sequence[TuningRun], params: ParameterSet | None = None) -> ParameterSet:
    """The constants to rerun the observer of `runs` with: `params` (the user's file) when given, else the
    ones the runs recorded, which must then be the same in every run (ValueError otherwise)."""
    if params is not None:
        return params
    recorded = [r.params for r in runs]
    if any(p is None for p in recorded) or any(p["observer"] != recorded[0]["observer"] for p in recorded):
        raise ValueError("--reobserve without --params needs every bag to record the same observer constants")
    return recorded[0]


def reobserve(run: TuningRun, params: ParameterSet) -> np.ndarray:
    """e0 of one run replayed with the observer constants of ``params``."""
    return replay_observer([run], params)[0][0]


def reobserved(runs: Sequence[TuningRun], params: ParameterSet, progress: Progress = None) -> list[TuningRun]:
    """The runs with e0 and the raw residual replaced by the replay's (the recorded decision kept)."""
    out = []
    for r, (e0, residual) in zip(runs, replay_observer(runs, params, progress)):
        bad = ~np.isfinite(e0)
        if bad.any():
            warnings.warn(f"{r.path}: the replayed observer diverged at t = {r.t[int(np.argmax(bad))]:g} s",
                          stacklevel=2)
        out.append(replace(r, e0=e0, raw_residual=residual))
    return out
