"""The graph of one run: the four loop nodes and the recorder, as ftc-launch starts them.

    ros2 launch ftc_bringup graph.launch.py [params_file:=FILE] [processes:=separate|plant-apart|one]
                                            [output:=BAG_DIRECTORY]

The loop nodes wait for the recorder before their first step, the recorder ends itself once it has
the run's last step, and the launch ends when it and the plant have ended (or when a process fails).
A file whose loop_nodes name robot_adapter (config/mujoco_robot.yaml) starts the MuJoCo robot and the
adapter in the plant's place, in the processes ftc-launch gives them (graph_plan.layout_groups).
Unlike ftc-launch this picks no ROS domain of its own (set ROS_DOMAIN_ID), runs the recorder in a process
of its own in every layout (ftc-launch's `--recorder apart`) and draws no figures (ftc-report reads the bag).
Needs launch and launch_ros (a ROS 2 installation; they are not on PyPI) and, in the launch's Python,
ftc_core's graph tables (the standard library and PyYAML only).
"""

import os
import time

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, LogInfo, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from ftc_bringup.graph_plan import (
    PROCESS_LAYOUTS,
    executable,
    file_layout_groups,
    group_name,
    node_arguments,
    recorder_arguments,
    run_timing,
)

#: Wall seconds a loop process gets to stop after SIGINT before SIGTERM (an idle loop node took 9 s at load 15).
STOP_TIMEOUT_S = '20'


def generate_launch_description():
    default_params = os.path.join(get_package_share_directory('ftc_common'), 'config', 'practical.yaml')
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='ROS 2 parameter file of the nodes (the presets: share/ftc_common/config)'),
        DeclareLaunchArgument('processes', default_value='separate', choices=list(PROCESS_LAYOUTS),
                              description='where the four loop nodes run: a process each, the plant apart '
                                          'from the other three composed in one, or all four in one'),
        DeclareLaunchArgument('output', default_value='',
                              description='the bag directory (must not exist); empty: ftc_graph_<stamp> here'),
        OpaqueFunction(function=graph),
    ])


def graph(context):
    params_file = os.path.abspath(LaunchConfiguration('params_file').perform(context))
    layout = LaunchConfiguration('processes').perform(context)
    output = LaunchConfiguration('output').perform(context) or time.strftime('ftc_graph_%Y%m%d-%H%M%S')
    recorder = Node(package='ftc_bag', executable='recorder_node', output='screen',
                    ros_arguments=recorder_arguments(params_file, **run_timing(params_file))
                    + ['-p', f'output:={os.path.abspath(output)}'])
    loop = []
    for group in file_layout_groups(params_file, layout):     # a robot's file: its plant and the adapter
        package, name, roles = executable(group_name(group))
        loop.append(Node(package=package, executable=name, arguments=list(roles), output='screen',
                         ros_arguments=node_arguments(params_file), sigterm_timeout=STOP_TIMEOUT_S))
    # the run has ended once the plant's process (the last group drives the run) and the recorder (it ends
    # itself after the last step) have; the other loop processes are then stopped. A failure ends it at once.
    awaited = {id(recorder), id(loop[-1])}

    def on_exit(event, _context):
        if not awaited:
            return None                      # the run has ended: the rest are being stopped
        if event.returncode != 0:
            awaited.clear()
            return [EmitEvent(event=Shutdown(reason=f'{event.action.name} exited with code {event.returncode}'))]
        awaited.discard(id(event.action))
        if not awaited:
            return [LogInfo(msg=f'the run has ended: {output}'), EmitEvent(event=Shutdown(reason='run ended'))]
        return None

    actions = [recorder, *loop]
    return actions + [RegisterEventHandler(OnProcessExit(target_action=action, on_exit=on_exit)) for action in actions]
