"""Compile every kernel of the scheme once, with the argument types the nodes and the tools pass, so that
the numba cache holds them before many processes start at once (scripts/setup.sh runs this).

    python -m ftc_core.scheme.warm_up
"""

from __future__ import annotations

import time

import numpy as np

from ftc_core.scheme.parameter_set import ParameterSet, parse_parameters
from ftc_core.scheme.backstepping import BacksteppingController
from ftc_core.scheme.evaluation import Diagnoser
from ftc_core.scheme import node_steps
from ftc_core.scheme.guard import check_bound
from ftc_core.scheme.observer import Observer
from ftc_core.scheme.plant import Plant, Scenario
from ftc_core.scheme.simulation import simulate


def warm_up(params: ParameterSet) -> None:
    """One step of each block class, each node's step (node_steps) and two short simulations: one run
    (ftc-sim's one-run kernels) and a batch (the tools' SIMD lanes)."""
    plant_p = params["plant_sim"]
    plant = Plant(plant_p, plant_p["dt"], Scenario.nominal(plant_p))
    observer, controller = Observer(params["observer"]), BacksteppingController(params["controller"])
    diagnoser = Diagnoser(params["diagnoser"])
    for k in range(2):
        t = k * plant.dt
        y = plant.measure(t)
        est = observer.estimate()
        _, _, flag, _ = diagnoser.update(t, est.e0, y - est.xhat[:, 1])
        u = controller.command(est, flag)
        plant.step(t, u)
        observer.rate(t, y, u, flag)
        observer.step(t, y, u, flag)
        controller.advance()
        check_bound("plant state", ["x1"], plant.x[0], 1.0e6, t, k)      # the nodes' divergence guard
    plant.rate(0.0, np.zeros(1))
    plant.model.drift(plant.x)
    plant.model.fault(plant.x)
    node_steps.warm_up(params)
    simulate(params, duration=10 * plant.dt)
    simulate(params, duration=10 * plant.dt, batch=2)


def main() -> None:
    start = time.perf_counter()
    warm_up(parse_parameters({}))
    print(f"ftc_core kernels compiled or loaded from the cache in {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
