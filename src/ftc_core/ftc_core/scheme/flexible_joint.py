"""A single-link flexible-joint robot (n = 4) in the form (1), with an actuator fault.

Link angle q1 and motor angle q2, joined by a spring of stiffness k:

    I q1'' + M g L sin q1 + k (q1 - q2) = 0,        J q2'' - k (q1 - q2) = tau.

With x1 = q1, x2 = q1', x3 = q1'', x4 = q1''' (the link angle and its derivatives) the system is the
chain (1) with f1 = f2 = f3 = 0 and, writing a = MgL/I, b = k/I, c = k/J and the scaled input
u = k/(I J) tau,

    x4' = u + a x2^2 sin x1 - (a cos x1 + b + c) x3 - a c sin x1.

The actuator fault is a torque offset tau_f(x) = bias + amplitude sin x1 [N m] at the motor, so
eta(x) = k/(I J) tau_f(x), rising as 1 - exp(-(t - t_x)/rise_time) (a sudden fault for rise_time 0).
The motor state follows back from x: q2 = q1 + (x3 + a sin x1)/b.
"""

from __future__ import annotations

import numpy as np

from ftc_core.parameters.schema import Param
from ftc_core.scheme.models import Model, drift_function, fault_function, onset_function

# constants = (fault_bias, fault_amplitude, a, b, c, k/(I J), torque bias, torque amplitude, rise time)
_A, _B, _C, _GAIN, _BIAS, _AMPLITUDE, _RISE = range(2, 9)


@drift_function
def _drift(constants, x, out):
    a, b, c = constants[_A], constants[_B], constants[_C]
    s1 = np.sin(x[0])
    out[0] = 0.0
    out[1] = 0.0
    out[2] = 0.0
    out[3] = a * x[1] * x[1] * s1 - (a * np.cos(x[0]) + b + c) * x[2] - a * c * s1


@fault_function
def _actuator_fault(constants, x):
    return constants[_GAIN] * (constants[_BIAS] + constants[_AMPLITUDE] * np.sin(x[0]))


@onset_function
def _rising_onset(constants, elapsed):
    rise = constants[_RISE]
    return 1.0 if rise <= 0.0 else 1.0 - np.exp(-elapsed / rise)


class FlexibleJointRobot(Model):
    """The single-link flexible-joint robot: x = (q1, q1', q1'', q1''') of the link angle."""

    order = 4
    state_names = ("link_angle", "link_velocity", "link_acceleration", "link_jerk")
    drift_kernel = _drift
    fault_kernel = _actuator_fault
    onset_kernel = _rising_onset
    parameters = (
        Param("link_inertia", "double", 1.0, "flexible joint: link inertia I [kg m^2]", positive=True),
        Param("motor_inertia", "double", 0.5, "flexible joint: motor inertia J [kg m^2]", positive=True),
        Param("joint_stiffness", "double", 4.0, "flexible joint: joint stiffness k [N m/rad]", positive=True),
        Param("link_mgl", "double", 2.0, "flexible joint: gravity torque M g L of the link [N m]", min=0.0),
        Param("torque_fault_bias", "double", 1.0, "flexible joint: actuator fault torque offset [N m]"),
        Param("torque_fault_amplitude", "double", 0.2, "flexible joint: actuator fault torque, amplitude of "
              "its sin(x1) part [N m]"),
        Param("fault_rise_time", "double", 0.2, "flexible joint: the fault rises as 1 - exp(-(t - t_x)/rise) [s]; "
              "0: sudden", min=0.0),
        Param("torque_limit", "double", 100.0, "flexible joint: the motor torque a design should keep to [N m] "
              "(ftc-design --search's |u| limit is k/(I J) times it)", positive=True),
    )

    def model_constants(self, p: dict) -> list[float]:
        inertia, motor, k = p["link_inertia"], p["motor_inertia"], p["joint_stiffness"]
        return [p["link_mgl"] / inertia, k / inertia, k / motor, k / (inertia * motor),
                p["torque_fault_bias"], p["torque_fault_amplitude"], p["fault_rise_time"]]

    def command_limit(self, p: dict) -> float:
        """|u| = k/(I J) |tau| within the motor's torque limit."""
        return p["joint_stiffness"] / (p["link_inertia"] * p["motor_inertia"]) * p["torque_limit"]

    @staticmethod
    def link_state(x: np.ndarray, p: dict) -> np.ndarray:
        """(q1, q1', q2, q2') of the physical robot from x of (1), shape (B, 4)."""
        a, b = p["link_mgl"] / p["link_inertia"], p["joint_stiffness"] / p["link_inertia"]
        x = np.asarray(x, float)
        q2 = x[:, 0] + (x[:, 2] + a * np.sin(x[:, 0])) / b
        q2_dot = x[:, 1] + (x[:, 3] + a * np.cos(x[:, 0]) * x[:, 1]) / b
        return np.stack([x[:, 0], x[:, 1], q2, q2_dot], axis=1)
