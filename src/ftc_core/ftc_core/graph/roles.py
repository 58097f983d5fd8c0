"""The graph's processes by role: the ROS package, its executable (`ros2 run PACKAGE EXECUTABLE`), and the
node class that executable runs (module PACKAGE.EXECUTABLE), which a container process hosts directly."""

from __future__ import annotations

from typing import NamedTuple


class Role(NamedTuple):
    package: str
    executable: str
    node_class: str

    @property
    def module(self) -> str:
        return f"{self.package}.{self.executable}"


ROLES = {
    "plant_sim": Role("ftc_plant_sim", "plant_sim_node", "PlantSimNode"),
    "observer": Role("ftc_observer", "observer_node", "ObserverNode"),
    "diagnoser": Role("ftc_diagnoser", "diagnoser_node", "DiagnoserNode"),
    "controller": Role("ftc_controller", "controller_node", "ControllerNode"),
    "recorder": Role("ftc_bag", "recorder_node", "Recorder"),
    "player": Role("ftc_bag", "player_node", "Player"),
    "snapshot": Role("ftc_bag", "snapshot_node", "SnapshotNode"),
    "robot_adapter": Role("ftc_robot", "robot_adapter_node", "RobotAdapterNode"),
    "mujoco_plant": Role("ftc_robot", "mujoco_plant_node", "MujocoPlantNode"),
}
#: Several roles composed in one process.
CONTAINER = Role("ftc_common", "container", "")
#: The roles a container can host (the player paces a replay and runs alone).
COMPOSABLE = ("plant_sim", "observer", "diagnoser", "controller", "recorder", "robot_adapter", "mujoco_plant")
#: What the recorder prints on stdout (then the bag's path) once its bag is open and it subscribes to the
#: graph; ftc-launch starts the loop nodes after it, so that a signal from then on finds a bag to finalize.
RECORDER_READY = "recording to"
