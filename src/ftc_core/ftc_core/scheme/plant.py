"""The strict-feedback plant (1) with disturbances, measurement noise and the fault (3).

The models (scheme/models.py) give f_i, eta, the fault's onset, the noise d_0 and the disturbances d_i
(by default the plant_sim sinusoids): the one-link robot (52), x1 = p, x2 = pdot, x3 = tau; the
integrator chain, f_i = 0 for any order n; the flexible joint (flexible_joint.py). The compiled kernels
work on one run; the Plant class steps a batch of B independent runs (Monte Carlo calibration), every
array with a leading batch axis.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from ftc_core.scheme.compiled import entry_point
from ftc_core.scheme.integrate import RK4_NODES, rk4_combine, rk4_stage
from ftc_core.scheme.models import Model, drift_function, resolve_model


@drift_function
def one_link_robot_drift(constants, x, out):
    """f_i of (52), constants[2:] = R/T, E/T, Km/W, Q/W."""
    x1, x2, x3 = x[0], x[1], x[2]
    out[0] = 0.1 * np.sin(x1)
    out[1] = -constants[2] * x2 - constants[3] * np.sin(x1)
    out[2] = -constants[4] * x2 - constants[5] * x3 + np.sin(x1 * x2 * x3)


@njit(cache=True, error_model="numpy")
def plant_rate(t, x, u, kernels, constants, amplitude, frequency, phase, since_fault, disturbance, out):
    """xdot of (1) at time t: x_{i+1} + f_i + d_i, the last row u + f_n + beta eta + d_n, with
    since_fault = t - t_x, kernels = the model's (drift, fault, onset, noise, disturbance), the run's
    sinusoid draw (amplitude, frequency, phase) and disturbance (n,) work space."""
    drift, fault, onset, _, disturbances = kernels
    n = x.size
    drift(constants, x, out)
    disturbances(constants, amplitude, frequency, phase, t, x, disturbance)
    for i in range(n):
        out[i] += disturbance[i]
    for i in range(n - 1):
        out[i] += x[i + 1]
    out[n - 1] += u
    if since_fault >= 0.0:                       # beta(t - t_x) of (3)
        out[n - 1] += onset(constants, since_fault) * fault(constants, x)


@njit(cache=True, error_model="numpy")
def plant_measure(t, x, kernels, constants, amplitude, frequency, phase):
    """y = x_1 + d_0(t)."""
    return x[0] + kernels[3](constants, amplitude, frequency, phase, t)


@njit(cache=True, error_model="numpy")
def plant_step(t, h, x, u, kernels, constants, amplitude, frequency, phase, fault_time, rates, stage, disturbance):
    """One RK4 step of x over [t, t + h] with u held; rates (4, n), stage (n,) and disturbance (n,) are
    work space (the disturbances are evaluated at each stage: they may depend on x)."""
    for j in range(4):
        if j == 0:
            stage[:] = x
        else:
            rk4_stage(x, rates[j - 1], RK4_NODES[j], h, stage)
        at = t + RK4_NODES[j] * h
        plant_rate(at, stage, u, kernels, constants, amplitude, frequency, phase, at - fault_time, disturbance,
                   rates[j])
    rk4_combine(x, rates, h, x)


@njit(cache=True, error_model="numpy")
def plant_step_batch(t, h, x, u, kernels, constants, amplitude, frequency, phase, fault_time):
    n = x.shape[1]
    rates, stage, disturbance = np.empty((4, n)), np.empty(n), np.empty(n)
    for b in range(x.shape[0]):
        plant_step(t, h, x[b], u[b], kernels, constants, amplitude[b], frequency, phase[b], fault_time[b],
                   rates, stage, disturbance)


@njit(cache=True, error_model="numpy")
def plant_measure_batch(t, x, kernels, constants, amplitude, frequency, phase, y):
    for b in range(x.shape[0]):
        y[b] = plant_measure(t, x[b], kernels, constants, amplitude[b], frequency, phase[b])


class OneLinkRobot(Model):
    """The one-link robot (52) written in the form (1)."""

    order = 3
    state_names = ("position", "velocity", "torque")
    drift_kernel = one_link_robot_drift

    def model_constants(self, p: dict) -> list[float]:
        return [p["friction"] / p["inertia"], p["gravity"] / p["inertia"], p["back_emf"] / p["inductance"],
                p["resistance"] / p["inductance"]]


class IntegratorChain(Model):
    """f_i = 0 for any order n: a chain of integrators (general-order tests and demos)."""


class PlantRuns(NamedTuple):
    """A batch of plants for the compiled loops: the model's kernels and constants, the runs' draws, the states."""
    kernels: tuple               # the model's (drift, fault, onset, noise, disturbance)
    constants: np.ndarray
    amplitude: np.ndarray        # (B, n+1)
    frequency: np.ndarray        # (n+1,)
    phase: np.ndarray            # (B, n+1)
    fault_time: np.ndarray       # (B,)
    x: np.ndarray                # (B, n)


@dataclass
class Scenario:
    """What varies between runs of one preset: noise/disturbance draws, initial state, fault time.

    Column 0 of the sinusoid arrays is the measurement noise d_0's, columns 1..n those of the d_i
    (the model's noise and disturbance kernels read them, scheme/models.py).
    """
    amplitude: np.ndarray      # (B, n+1)
    frequency: np.ndarray      # (n+1,)
    phase: np.ndarray          # (B, n+1)
    initial_state: np.ndarray  # (B, n)
    fault_time: np.ndarray     # (B,), +inf for no fault

    @property
    def batch(self) -> int:
        return self.initial_state.shape[0]

    @classmethod
    def nominal(cls, plant_params: dict, batch: int = 1, fault: bool | None = None) -> "Scenario":
        p = plant_params
        amp = np.array([p["noise_amplitude"], *p["disturbance_amplitude"]])
        freq = np.array([p["noise_frequency"], *p["disturbance_frequency"]])
        phase = np.array([p["noise_phase"], *p["disturbance_phase"]])
        fault = p["fault_enabled"] if fault is None else fault
        return cls(
            amplitude=np.tile(amp, (batch, 1)),
            frequency=freq,
            phase=np.tile(phase, (batch, 1)),
            initial_state=np.tile(np.array(p["initial_state"], float), (batch, 1)),
            fault_time=np.full(batch, p["fault_time"] if fault else np.inf),
        )

    @classmethod
    def randomized(cls, plant_params: dict, rng: np.random.Generator, batch: int, *, fault: bool | None = None,
                   amplitude_scale=(0.5, 1.5), initial_spread=0.2, fault_time_range=None) -> "Scenario":
        """Random noise and disturbance phases (uniform) and amplitudes (nominal x U[amplitude_scale]),
        initial state nominal + U[-initial_spread, initial_spread], and optionally a random fault time."""
        s = cls.nominal(plant_params, batch, fault)
        s.amplitude = s.amplitude * rng.uniform(*amplitude_scale, size=s.amplitude.shape)
        s.phase = rng.uniform(0.0, 2 * np.pi, size=s.phase.shape)
        s.initial_state = s.initial_state + rng.uniform(-initial_spread, initial_spread, size=s.initial_state.shape)
        if fault_time_range is not None and np.isfinite(s.fault_time).any():
            s.fault_time = rng.uniform(*fault_time_range, size=batch)
        return s

    def select(self, index) -> "Scenario":
        """The runs `index` (a slice or index array) of this scenario."""
        return Scenario(self.amplitude[index], self.frequency, self.phase[index],
                        self.initial_state[index], self.fault_time[index])


class Plant:
    """Plant (1): xdot_i = x_{i+1} + f_i + d_i(x, t), xdot_n = u + f_n + beta(t - t_x) eta + d_n(x, t),
    y = x_1 + d_0(t), with the model's kernels."""

    def __init__(self, plant_params: dict, dt: float, scenario: Scenario):
        p = plant_params
        self.model = resolve_model(p["model"])(p)
        self.dt = dt
        self.scenario = scenario
        self.x = scenario.initial_state.astype(float).copy()
        self.n = self.x.shape[1]
        # numba would type the model's kernels (first-class functions) at every call, about 0.1 ms: a
        # tenth of a step at 1 kHz; the argument types never change, so they are typed once
        self._step, self._measure = entry_point(plant_step_batch), entry_point(plant_measure_batch)
        self._u = np.empty(self.x.shape[0])

    def fault_active(self, t: float) -> np.ndarray:
        """beta(t - t_x) of (3), shape (B,)."""
        return t >= self.scenario.fault_time

    def measure(self, t: float) -> np.ndarray:
        """y = x_1 + d_0(t) at the current state (which is the state at t)."""
        s = self.scenario
        y = np.empty(self.x.shape[0])
        self._measure(float(t), self.x, self.model.kernels, self.model.constants, s.amplitude, s.frequency, s.phase, y)
        return y

    def rate(self, t: float, u) -> np.ndarray:
        """xdot at the current state and time t with input u, shape (B, n)."""
        s = self.scenario
        out, disturbance = np.empty_like(self.x), np.empty(self.n)
        for b in range(self.x.shape[0]):
            plant_rate(t, self.x[b], float(u[b]), self.model.kernels, self.model.constants, s.amplitude[b],
                       s.frequency, s.phase[b], t - s.fault_time[b], disturbance, out[b])
        return out

    def step(self, t: float, u: np.ndarray) -> None:
        """One RK4 step over [t, t + dt] with u held (zero-order hold)."""
        s = self.scenario
        self._u[:] = u
        self._step(float(t), float(self.dt), self.x, self._u, self.model.kernels, self.model.constants, s.amplitude,
                   s.frequency, s.phase, s.fault_time)


def make_plant(plant_params: dict, dt: float, scenario: Scenario):
    """The plant of `plant_params`: its model's own Python plant when it has one (the MuJoCo robot,
    ftc_core/plants), else the compiled Plant."""
    model = resolve_model(plant_params["model"])
    if hasattr(model, "python_plant"):
        return model.python_plant(plant_params, dt, scenario)
    return Plant(plant_params, dt, scenario)
