"""Which observer constants ftc-tune --reobserve reruns the recorded runs with (analysis.observer_replay)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import CONFIG

from ftc_core.analysis.observer_replay import replay_constants
from ftc_core.analysis.tuning import TuningRun
from ftc_core.scheme.parameter_set import load_parameter_file


def recorded(path: str, params) -> TuningRun:
    empty = np.zeros(0)
    return TuningRun(path=path, t=empty, dt=0.001, e0=empty, raw_residual=empty, y=empty, u=empty,
                     flag=np.zeros(0, bool), params=params)


def test_the_replay_takes_the_users_constants_else_the_ones_every_run_recorded():
    practical = load_parameter_file(CONFIG / "practical.yaml")
    other = practical.with_overrides(gamma0=0.8)
    same = [recorded("a.mcap", practical), recorded("b.mcap", practical)]
    assert replay_constants(same) is practical
    assert replay_constants(same, other) is other
    mixed = [recorded("a.mcap", practical), recorded("b.mcap", other)]
    assert replay_constants(mixed, other) is other
    for runs in (mixed, [recorded("a.mcap", practical), recorded("b.mcap", None)]):
        with pytest.raises(ValueError, match="needs every bag to record the same observer constants"):
            replay_constants(runs)
