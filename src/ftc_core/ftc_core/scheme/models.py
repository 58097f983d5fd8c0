"""Plant models as plug-ins: the drifts f_i of (1), the fault function eta(x) and its onset profile,
the measurement noise d_0(t), the disturbances d_i(x, t) and the bounds of the state and the input.

A model is a subclass of `Model` (docs/models.md has a worked example). Its five kernels are numba
C callbacks (`drift_function`, `fault_function`, `onset_function`, `noise_function`,
`disturbance_function`): the compiled loop receives them as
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
# the noise and the disturbances read one run's draw of the plant_sim sinusoids (amplitude, frequency,
# phase, each n + 1 long, column 0 the noise's), which the Monte Carlo tools randomise per run
noise_function = cfunc(types.float64(_VECTOR, _VECTOR, _VECTOR, _VECTOR, types.float64), cache=True)
disturbance_function = cfunc(types.void(_VECTOR, _VECTOR, _VECTOR, _VECTOR, types.float64, _VECTOR, _VECTOR),
                             cache=True)      # (constants, amplitude, frequency, phase, t, x, out) -> d_1..d_n
DEFAULT_COMMAND_LIMIT = 50.0                   # |u| a design should keep to, unless the model says otherwise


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


@noise_function
def sinusoid_noise(constants, amplitude, frequency, phase, t):
    """d_0(t) = a_0 sin(w_0 t + phi_0): the plant_sim noise_* entries."""
    return amplitude[0] * np.sin(frequency[0] * t + phase[0])


@disturbance_function
def sinusoid_disturbance(constants, amplitude, frequency, phase, t, x, out):
    """d_i(t) = a_i sin(w_i t + phi_i), i = 1..n: the plant_sim disturbance_* entries."""
    for i in range(out.size):
        out[i] = amplitude[i + 1] * np.sin(frequency[i + 1] * t + phase[i + 1])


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


@njit(cache=True)
def _noise_and_disturbance(noise, disturbance, constants, amplitude, frequency, phase, t, x, out):
    disturbance(constants, amplitude, frequency, phase, t, x, out)
    return noise(constants, amplitude, frequency, phase, t)


class Model:
    """One plant of the form (1). Subclasses set the class attributes and, for constants of their own,
    `model_constants`; the kernels read `constants` = (fault_bias, fault_amplitude, *model_constants(p)).

    order: n, or None for any order (the `order` parameter). state_names: what x_1..x_n are.
    parameters: the model's own `plant_sim` entries (validated like the rest, declared by the node).
    state_bounds / command_limit: where the model stops being valid (the divergence guard stops a run
    whose |x_i| passes bound i) and the |u| a design must keep to (ftc-design --search).
    """

    order: int | None = None
    state_names: tuple[str, ...] = ()
    parameters: tuple[Param, ...] = ()
    drift_kernel = no_drift
    fault_kernel = sine_sum_fault
    onset_kernel = sudden_onset
    noise_kernel = sinusoid_noise
    disturbance_kernel = sinusoid_disturbance

    def __init__(self, p: dict):
        self.n = self.order or p["order"]
        self.names = self.state_names or tuple(f"x{i}" for i in range(1, self.n + 1))
        self.constants = np.array([p["fault_bias"], p["fault_amplitude"], *self.model_constants(p)], float)
        self.kernels = (self.drift_kernel, self.fault_kernel, self.onset_kernel, self.noise_kernel,
                        self.disturbance_kernel)
        self.state_bound = np.array(self.state_bounds(p), float)
        if self.state_bound.shape != (self.n,) or not (self.state_bound > 0).all():
            raise ParameterError(f"parameter 'plant_sim.model': {type(self).__name__}.state_bounds must give "
                                 f"{self.n} positive numbers, got {self.state_bound.tolist()}")

    def model_constants(self, p: dict) -> list[float]:
        return []

    def state_bounds(self, p: dict) -> list[float]:
        """|x_i| <= bound_i, i = 1..n (default: the shared state_bound for every state)."""
        return [p["state_bound"]] * self.n

    def command_limit(self, p: dict) -> float:
        """The |u| a design should keep to after arming (ftc-design --search's default --command-limit)."""
        return DEFAULT_COMMAND_LIMIT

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

    def noise_and_disturbance(self, t: float, x, amplitude, frequency, phase) -> tuple[float, np.ndarray]:
        """(d_0(t), (d_1, ..., d_n)(x, t)) of one run with the sinusoid draw (amplitude, frequency, phase)."""
        rows = (np.ascontiguousarray(v, float) for v in (amplitude, frequency, phase))
        x = np.ascontiguousarray(x, float)
        out = np.empty(self.n)
        d0 = _noise_and_disturbance(self.noise_kernel, self.disturbance_kernel, self.constants, *rows, float(t), x,
                                    out)
        return d0, out


#: The built-in models, named like a user's (`module:Class`): they are plug-ins of the same kind, and the
#: modules that define them import this one.
BUILTIN_MODELS = {"one_link_robot": "ftc_core.scheme.plant:OneLinkRobot",
                  "integrator_chain": "ftc_core.scheme.plant:IntegratorChain",
                  "flexible_joint": "ftc_core.scheme.flexible_joint:FlexibleJointRobot",
                  "mujoco_one_link": "ftc_core.plants.mujoco_link:MujocoOneLink"}


def builtin_models() -> dict[str, type[Model]]:
    return {name: resolve_model(name) for name in BUILTIN_MODELS}


@cache
def resolve_model(name: str) -> type[Model]:
    """The Model class `name` names; ParameterError (one line) when it cannot be found or is no Model."""
    where = f"parameter 'plant_sim.model': {name!r}"
    target = BUILTIN_MODELS.get(name)
    if target is None:
        registered = entry_points(group=ENTRY_POINT_GROUP, name=name)
        target = next(iter(registered)).value if registered else name
    if ":" not in target:
        known = ", ".join(sorted([*BUILTIN_MODELS, *(e.name for e in entry_points(group=ENTRY_POINT_GROUP))]))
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
