"""The graph of one run: the four loop nodes and the recorder, as ftc-launch starts them.

    ros2 launch ftc_bringup graph.launch.py [params_file:=FILE] [processes:=separate|plant-apart|one]
                                            [recorder:=hosted|apart] [output:=BAG_DIRECTORY]

The processes and their arguments are ftc-launch's (ftc_bringup.graph_plan.run_groups): in plant-apart
and one the recorder is hosted in the observer's composed process by default, reading the loop from the
process's hand-over (recorder:=apart gives it a process of its own, as separate always does). The loop
nodes wait for the recorder before their first step, the recorder ends itself once it has the run's last
step, and the launch ends when the recorder's process (its own or its host) and the plant's have ended (or
when a process fails). A file whose loop_nodes name robot_adapter (config/mujoco_robot.yaml) starts the
MuJoCo robot and the adapter in the plant's place, in the processes ftc-launch gives them.
Unlike ftc-launch this picks no ROS domain of its own (set ROS_DOMAIN_ID), leaves FTC_HANDOVER as it finds
it and draws no figures (ftc-report reads the bag).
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
from launch.substitution import Substitution
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from ftc_bringup.graph_plan import (
    PROCESS_LAYOUTS,
    RECORDER_PLACES,
    executable,
    file_run_groups,
    group_name,
    hosted_recorder_arguments,
    node_arguments,
    recorder_arguments,
    recorder_place,
    run_timing,
    text_parameter,
)

#: Wall seconds a loop process gets to stop after SIGINT before SIGTERM (an idle loop node took 9 s at load 15).
STOP_TIMEOUT_S = '20'


class LayoutsRecorderPlace(Substitution):
    """The recorder argument's default: graph_plan.recorder_place of the processes argument."""

    def describe(self):
        return 'hosted, or apart with processes:=separate'

    def perform(self, context):
        return recorder_place(LaunchConfiguration('processes').perform(context))


def generate_launch_description():
    default_params = os.path.join(get_package_share_directory('ftc_common'), 'config', 'practical.yaml')
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='ROS 2 parameter file of the nodes (the presets: share/ftc_common/config)'),
        DeclareLaunchArgument('processes', default_value='separate', choices=list(PROCESS_LAYOUTS),
                              description='where the four loop nodes run: a process each, the plant apart '
                                          'from the other three composed in one, or all four in one'),
        DeclareLaunchArgument('recorder', default_value=LayoutsRecorderPlace(), choices=list(RECORDER_PLACES),
                              description='where the recorder runs: in the composed process of the observer, '
                                          'reading the loop from the hand-over (hosted, the default of plant-apart '
                                          'and one), or in a process of its own (apart, the only place in separate)'),
        DeclareLaunchArgument('output', default_value='',
                              description='the bag directory (must not exist); empty: ftc_graph_<stamp> here'),
        OpaqueFunction(function=graph),
    ])


def graph(context):
    params_file = os.path.abspath(LaunchConfiguration('params_file').perform(context))
    layout = LaunchConfiguration('processes').perform(context)
    try:
        place = recorder_place(layout, LaunchConfiguration('recorder').perform(context))
    except ValueError as exc:
        raise ValueError(f'recorder:={exc}') from None
    output = LaunchConfiguration('output').perform(context) or time.strftime('ftc_graph_%Y%m%d-%H%M%S')
    recorder_args = (recorder_arguments(params_file, **run_timing(params_file))
                     + text_parameter('output', os.path.abspath(output)))
    recorder = None                 # the recorder's process: its own, or the loop process hosting it
    if place == 'apart':            # started first, as ftc-launch does (the loop nodes wait for it all the same)
        package, name, _ = executable('recorder')
        recorder = Node(package=package, executable=name, output='screen', ros_arguments=recorder_args)
    loop = []
    for group in file_run_groups(params_file, layout, place):    # a robot's file: its plant and the adapter
        package, name, roles = executable(group_name(group))
        hosting = 'recorder' in group
        loop.append(Node(package=package, executable=name, arguments=list(roles), output='screen',
                         ros_arguments=node_arguments(params_file)
                         + (hosted_recorder_arguments(recorder_args) if hosting else []),
                         sigterm_timeout=STOP_TIMEOUT_S))
        recorder = loop[-1] if hosting else recorder
    # the run has ended once the plant's process (the last group drives the run) and the recorder's (it ends
    # itself after the last step; its host, once the plant has ended too) have; the other loop processes are
    # then stopped. A failure ends it at once.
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

    actions = ([recorder] if place == 'apart' else []) + loop
    return actions + [RegisterEventHandler(OnProcessExit(target_action=action, on_exit=on_exit)) for action in actions]
