"""Plant models as plug-ins: the drifts f_i of (1), the fault function eta(x) and its onset profile.

A model is a subclass of `Model` (docs/models.md has a worked example). Its three kernels are numba
C callbacks (`drift_function`, `fault_function`, `onset_function`): the compiled loop receives them as
first-class function values, so it is compiled (and cached) once for every model, and a model from
any module runs in the nodes, ftc-sim, the Monte Carlo tools and the replay unchanged.

The parameter file names the model (`plant_sim.model`): a built-in name, a name registered in the
entry point group `ftc_ros.models`, or `package.module:ClassName`.
"""

from __future__ import annotations

import importlib
import warnings
from functools import cache
from importlib.metadata import entry_points

import numpy as np
from numba import cfunc, njit, types
from numba.core.errors import NumbaExperimentalFeatureWarning

from ftc_core.parameters.schema import Param, ParameterError

ENTRY_POINT_GROUP = "ftc_ros.models"

# the loop passes its kernels as first-class functions, a feature numba still calls experimental
warnings.filterwarnings("ignore", category=NumbaExperimentalFeatureWarning)

_VECTOR = types.float64[::1]
drift_function = cfunc(types.void(_VECTOR, _VECTOR, _VECTOR), cache=True)     # (constants, x, out)
fault_function = cfunc(types.float64(_VECTOR, _VECTOR), cache=True)           # (constants, x) -> eta
onset_function = cfunc(types.float64(_VECTOR, types.float64), cache=True)     # (constants, t - t_x) -> beta


@fault_function
def sine_sum_fault(constants, x):
    """eta(x) = bias + amplitude sin(x_1 + ... + x_n) of Section 4 (constants[0], constants[1])."""
    return constants[0] + constants[1] * np.sin(np.sum(x))


@onset_function
def sudden_onset(constants, elapsed):
    """beta(t - t_x) = 1 for t >= t_x: the sudden fault of (3)."""
    return 1.0


@drift_function
def no_drift(constants, x, out):
    out[:] = 0.0


@njit(cache=True)
def _drift_rows(drift, constants, x, out):
    for b in range(x.shape[0]):
        drift(constants, x[b], out[b])


@njit(cache=True)
def _fault_rows(fault, constants, x, out):
    for b in range(x.shape[0]):
        out[b] = fault(constants, x[b])


@njit(cache=True)
def _onset(onset, constants, elapsed):
    return onset(constants, elapsed)


class Model:
    """One plant of the form (1). Subclasses set the class attributes and, for constants of their own,
    `model_constants`; the kernels read `constants` = (fault_bias, fault_amplitude, *model_constants(p)).

    order: n, or None for any order (the `order` parameter). state_names: what x_1..x_n are.
    parameters: the model's own `plant_sim` entries (validated like the rest, declared by the node).
    """

    order: int | None = None
    state_names: tuple[str, ...] = ()
    parameters: tuple[Param, ...] = ()
    drift_kernel = no_drift
    fault_kernel = sine_sum_fault
    onset_kernel = sudden_onset

    def __init__(self, p: dict):
        self.n = self.order or p["order"]
        self.names = self.state_names or tuple(f"x{i}" for i in range(1, self.n + 1))
        self.constants = np.array([p["fault_bias"], p["fault_amplitude"], *self.model_constants(p)], float)
        self.kernels = (self.drift_kernel, self.fault_kernel, self.onset_kernel)

    def model_constants(self, p: dict) -> list[float]:
        return []

    @classmethod
    def check(cls, values: dict) -> None:
        """Conditions on the plant_sim values beyond each entry's own (raise ParameterError)."""

    # --- the kernels on a batch (B, n), for tests and tools ------------------------------------------
    def drift(self, x: np.ndarray) -> np.ndarray:
        """(f_1(x1), ..., f_n(x1, ..., xn)) for x of shape (B, n)."""
        x = np.ascontiguousarray(x, float)
        out = np.empty_like(x)
        _drift_rows(self.drift_kernel, self.constants, x, out)
        return out

    def fault(self, x: np.ndarray) -> np.ndarray:
        """eta(x), shape (B,)."""
        x = np.ascontiguousarray(x, float)
        out = np.empty(x.shape[0])
        _fault_rows(self.fault_kernel, self.constants, x, out)
        return out

    def onset(self, elapsed: float) -> float:
        """beta(t - t_x) for t >= t_x."""
        return _onset(self.onset_kernel, self.constants, float(elapsed))


def builtin_models() -> dict[str, type[Model]]:
    from ftc_core.scheme.flexible_joint import FlexibleJointRobot
    from ftc_core.scheme.plant import IntegratorChain, OneLinkRobot
    return {"one_link_robot": OneLinkRobot, "integrator_chain": IntegratorChain,
            "flexible_joint": FlexibleJointRobot}


@cache
def resolve_model(name: str) -> type[Model]:
    """The Model class `name` names; ParameterError (one line) when it cannot be found or is no Model."""
    where = f"parameter 'plant_sim.model': {name!r}"
    found = builtin_models().get(name)
    if found is None:
        registered = entry_points(group=ENTRY_POINT_GROUP, name=name)
        target = next(iter(registered)).value if registered else name
        if ":" not in target:
            known = ", ".join(sorted([*builtin_models(), *(e.name for e in entry_points(group=ENTRY_POINT_GROUP))]))
            raise ParameterError(f"{where} is no known model (known: {known}; or write module:Class)")
        module_name, _, attribute = target.partition(":")
        try:
            module = importlib.import_module(module_name)
        except Exception as exc:  # noqa: BLE001 -- the user's module: any error on import is a bad parameter
            raise ParameterError(f"{where}: cannot import {module_name} ({type(exc).__name__}: {exc})") from None
        found = getattr(module, attribute, None)
        if found is None:
            raise ParameterError(f"{where}: {module_name} has no {attribute}")
    if not (isinstance(found, type) and issubclass(found, Model)):
        raise ParameterError(f"{where} is not a subclass of ftc_core.scheme.models.Model")
    return found
