"""A one-link robot stepped by MuJoCo: a plant the scheme's equations were not written from.

The MJCF model (mjcf/one_link.xml, or a file of your own) has one hinge joint driven by one actuator
whose activation is the motor torque tau, a first-order motor

    W dtau/dt = v - K_m qdot - Q tau      (dynprm = W, K_m, Q; v the actuator's control)

evaluated by MuJoCo at every Runge-Kutta stage through its user activation callback. The state in the
scheme's coordinates is x = (q, qdot, tau / T), T the link's inertia about the joint: with T = 1 this
is the one-link robot (52) without its artificial terms (0.1 sin x1, sin(x1 x2 x3)) and with u = v / W.

What plant_sim adds, this adds the same way: the measurement noise d_0 of the noise_* entries on the
position (y = q + d_0(t)), the initial state, the fault time. The fault is the actuator's: from
fault_time on the joint gets (1 - actuator_loss) tau + actuator_bias instead of tau. No d_1..d_n
(the engine's own dynamics are what the scheme does not know).

`mujoco` is imported when a plant is built, so the rest of ftc_core runs without it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ftc_core.parameters.schema import Param, ParameterError
from ftc_core.scheme.models import Model

MJCF_DIR = Path(__file__).resolve().parent / "mjcf"


def mjcf_path(name: str) -> Path:
    """A file shipped in ftc_core/plants/mjcf (by its name) or any path."""
    shipped = MJCF_DIR / name
    return shipped if "/" not in name and shipped.is_file() else Path(name).expanduser()


def _import_mujoco():
    try:
        import mujoco
    except ImportError as exc:
        raise ParameterError(f"parameter 'plant_sim.model': the MuJoCo plant needs the mujoco package "
                             f"(pip install -r requirements.txt): {exc}") from None
    return mujoco


def _load(mujoco, path: Path):
    """The MjModel of `path`. The Python activation callback is off while MuJoCo compiles a model (it
    calls it with a model the bindings cannot wrap) and on afterwards, for every model of the process."""
    mujoco.set_mjcb_act_dyn(None)
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except Exception as exc:  # noqa: BLE001 -- MuJoCo's parse errors are ValueErrors of several lines
        raise ParameterError(f"parameter 'plant_sim.mjcf': {path}: {' '.join(str(exc).split())}") from None
    finally:
        mujoco.set_mjcb_act_dyn(_motor_rate)


def _motor_rate(m, d, actuator: int) -> float:
    """dtau/dt of the first-order motor, (v - K_m qdot - Q tau) / W, for a `user` actuator."""
    W, K_m, Q = m.actuator_dynprm[actuator, :3]
    dof = m.jnt_dofadr[m.actuator_trnid[actuator, 0]]
    return (d.ctrl[actuator] - K_m * d.qvel[dof] - Q * d.act[m.actuator_actadr[actuator]]) / W


class MujocoOneLink(Model):
    """plant_sim's `model: mujoco_one_link`: a Model for the parameters and bounds; the physics is
    MujocoOneLinkPlant's (`python_plant`), which the offline loop and the plant nodes step."""

    order = 3
    state_names = ("angle", "rate", "torque")
    parameters = (
        Param("mjcf", "string", "one_link.xml", "MuJoCo model: a file of ftc_core/plants/mjcf (one_link.xml, "
              "one_link_other.xml) or a path; one hinge joint, one `user` actuator (docs/robot.md)"),
        Param("joint", "string", "joint1", "the MJCF joint the scheme controls, its name on /joint_states"),
        Param("actuator_bias", "double", 0.5, "actuator fault: torque added from fault_time [N m]"),
        Param("actuator_loss", "double", 0.0, "actuator fault: loss of effectiveness from fault_time (0: none, "
              "1: no torque)", min=0.0, max=1.0),
        Param("joint_states_topic", "string", "/joint_states", "mujoco_plant: where it publishes the joint state"),
        Param("command_topic", "string", "/effort_controller/commands",
              "mujoco_plant: the forward command controller's topic it takes v from (Float64MultiArray)"),
    )

    @staticmethod
    def python_plant(plant_params: dict, dt: float, scenario):
        return MujocoOneLinkPlant(plant_params, dt, scenario)

    @classmethod
    def check(cls, values: dict) -> None:
        path = mjcf_path(values["mjcf"])
        if not path.is_file():
            raise ParameterError(f"parameter 'plant_sim.mjcf': no such file {str(path)!r}")


class MujocoOneLinkPlant:
    """B independent runs of the MJCF model (one MjModel and MjData each: the fault changes the
    actuator's gain from its own fault time), with the interface of scheme.plant.Plant: x (B, n),
    measure(t), step(t, u), fault_active(t), model."""

    def __init__(self, plant_params: dict, dt: float, scenario):
        mujoco = _import_mujoco()
        p = plant_params
        self.model = MujocoOneLink(p)
        self.dt, self.scenario, self.n = dt, scenario, 3
        path = mjcf_path(p["mjcf"])
        base = _load(mujoco, path)
        self.joint = p["joint"]
        joint = mujoco.mj_name2id(base, mujoco.mjtObj.mjOBJ_JOINT, self.joint)
        if joint < 0 or base.nu != 1 or base.na != 1 or base.actuator_dyntype[0] != mujoco.mjtDyn.mjDYN_USER:
            raise ParameterError(f"parameter 'plant_sim.mjcf': {path}: needs a joint {self.joint!r} and exactly one "
                                 f"actuator of dyntype 'user' with one activation (the motor torque)")
        base.opt.timestep = dt
        base.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
        self.qpos, self.dof = base.jnt_qposadr[joint], base.jnt_dofadr[joint]
        probe = mujoco.MjData(base)
        mujoco.mj_forward(base, probe)
        full = np.zeros((base.nv, base.nv))
        mujoco.mj_fullM(base, probe, full)
        self.inertia = float(full[self.dof, self.dof])       # T: x3 = tau / T
        self.bias, self.loss = p["actuator_bias"], p["actuator_loss"]
        self._mujoco = mujoco
        self.runs = []
        for x0 in scenario.initial_state:
            m = _load(mujoco, path)
            m.opt.timestep, m.opt.integrator = base.opt.timestep, base.opt.integrator
            d = mujoco.MjData(m)
            d.qpos[self.qpos], d.qvel[self.dof], d.act[0] = x0[0], x0[1], x0[2] * self.inertia
            mujoco.mj_forward(m, d)
            self.runs.append((m, d))
        self.faulted = np.zeros(len(self.runs), bool)
        self.x = np.empty((len(self.runs), 3))
        self._read_state()

    def _read_state(self) -> None:
        for b, (_, d) in enumerate(self.runs):
            self.x[b] = d.qpos[self.qpos], d.qvel[self.dof], d.act[0] / self.inertia

    def fault_active(self, t: float) -> np.ndarray:
        return t >= self.scenario.fault_time

    def noise(self, t: float) -> np.ndarray:
        """d_0(t) of each run, as plant_sim's default noise: amplitude sin(frequency t + phase)."""
        s = self.scenario
        return s.amplitude[:, 0] * np.sin(s.frequency[0] * t + s.phase[:, 0])

    def measure(self, t: float) -> np.ndarray:
        """y = q + d_0(t) at the current state (the state at t)."""
        return self.x[:, 0] + self.noise(t)

    def joint_effort(self) -> np.ndarray:
        """The torque the joint gets from the actuator (after a fault, the faulty one) [N m]."""
        return np.array([d.actuator_force[0] for _, d in self.runs])

    def step(self, t: float, u) -> None:
        """One step over [t, t + dt] with the actuator's control v = u held (MuJoCo's RK4); the fault
        takes effect at the first step starting at or after its time."""
        active = self.fault_active(t)
        for b, (m, d) in enumerate(self.runs):
            if active[b] and not self.faulted[b]:
                self.faulted[b] = True
                m.actuator_gainprm[0, 0] *= 1.0 - self.loss
                d.qfrc_applied[self.dof] = self.bias
            d.ctrl[0] = u[b]
            self._mujoco.mj_step(m, d)
        self._read_state()

