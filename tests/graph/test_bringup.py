"""ftc_bringup: ftc-launch from a fresh shell (the environment not sourced), the plan the launch file
shares with ftc-launch, and launch/graph.launch.py where launch_ros can be imported."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest
from conftest import CONFIG, REPO
from hardening import launcher, write_params
from rosgraph import stop

from ftc_bringup.graph_plan import (
    PROCESS_LAYOUTS,
    executable,
    file_run_groups,
    group_name,
    hosted_recorder_arguments,
    hosting_the_recorder,
    layout_groups,
    recorder_arguments,
    recorder_host,
    recorder_place,
    run_groups,
    run_timing,
)
from ftc_bringup.processes import repository_root
from ftc_core.graph import topics
from ftc_core.recording.reader import BagReader
from ftc_core.scheme.parameter_set import load_parameter_file


def fresh_shell() -> dict[str, str]:
    """The environment of a new login shell (as `env -i` leaves it), with this test's discovery range:
    nothing of scripts/env.sh (venv, workspace, RMW) nor of the ROS wheels' start-up (LD_LIBRARY_PATH and
    its guard variable) inherited from this process."""
    kept = ("HOME", "USER", "LANG", "TMPDIR", "ROS_AUTOMATIC_DISCOVERY_RANGE")
    return {"PATH": "/usr/local/bin:/usr/bin:/bin", **{k: os.environ[k] for k in kept if k in os.environ}}


def test_ftc_launch_runs_from_a_fresh_shell(tmp_path, domain):
    """.venv/bin/ftc-launch without `source scripts/env.sh`: the workspace is sourced for the children."""
    params = write_params(tmp_path / "short.yaml", duration=0.2)
    out = tmp_path / "run"
    proc = launcher(tmp_path, params, out, domain, fresh_shell())
    try:
        code = proc.wait(180)
    finally:
        stop(proc)
    output = (tmp_path / "run.log").read_text()
    assert code == 0, output
    marked = BagReader(out / "ftc").completeness
    assert marked.complete and marked.recorded == marked.expected == 200, output


def test_repository_root_is_found_from_the_source_and_from_the_colcon_install():
    assert repository_root(REPO / "src" / "ftc_bringup" / "ftc_bringup" / "processes.py") == REPO
    installed = REPO / "ros2_ws" / "install" / "ftc_bringup" / "lib" / "python3.11" / "site-packages"
    assert repository_root(installed / "ftc_bringup" / "processes.py") == REPO
    assert repository_root(Path("/usr/lib/python3/processes.py")) is None


@pytest.mark.parametrize("preset", sorted(p.name for p in CONFIG.glob("*.yaml") if p.name != "diagnostic_aggregator.yaml"))
def test_the_launch_files_timing_is_the_loaders(preset):
    """run_timing (the launch file reads the file without the loader) gives the loader's dt, duration, lockstep."""
    plant = load_parameter_file(CONFIG / preset)["plant_sim"]
    assert run_timing(CONFIG / preset) == {key: plant[key] for key in ("dt", "duration", "lockstep")}


def test_the_plan_of_each_layout():
    assert [executable(group_name(g)) for g in PROCESS_LAYOUTS["plant-apart"]] == [
        ("ftc_common", "container", ("observer", "diagnoser", "controller")), ("ftc_plant_sim", "plant_sim_node", ())]
    args = recorder_arguments("p.yaml", dt=0.001, duration=2.0, lockstep=True)
    assert args[args.index("-p") + 1] == "end_time:=1.999"
    assert f"end_topics:=[{','.join(topics.LOOP_TOPICS + (topics.CLOCK,))}]" in args and "graph_mode:=lockstep" in args
    # hosted: first in the composed process of the observer, its -p arguments addressed to it
    assert hosting_the_recorder(PROCESS_LAYOUTS["one"]) == (("recorder", "observer", "diagnoser", "controller", "plant_sim"),)
    assert hosting_the_recorder(PROCESS_LAYOUTS["plant-apart"]) == (("recorder", "observer", "diagnoser", "controller"),
                                                                      ("plant_sim",))
    assert hosting_the_recorder(PROCESS_LAYOUTS["plant-apart"], "plant_sim")[1] == ("recorder", "plant_sim")
    with pytest.raises(ValueError, match="no process hosts plant_sim"):
        hosting_the_recorder(layout_groups("one", ("mujoco_plant", "robot_adapter", "observer")), "plant_sim")
    hosted = hosted_recorder_arguments(args)
    assert hosted[:2] == ["--params-file", "p.yaml"] and "recorder:end_time:=1.999" in hosted
    assert [a for a in hosted if a != "-p" and not a.startswith("recorder:")] == ["--params-file", "p.yaml"]


def test_the_recorder_is_hosted_in_a_composed_layout_unless_told():
    """recorder_place and run_groups: ftc-launch's --recorder and the launch file's recorder:=."""
    loop_nodes = ("observer", "diagnoser", "controller")
    assert [recorder_place(layout) for layout in ("separate", "plant-apart", "one")] == ["apart", "hosted", "hosted"]
    assert run_groups("separate", loop_nodes) == PROCESS_LAYOUTS["separate"]
    assert recorder_host(run_groups("separate", loop_nodes)) is None
    assert run_groups("plant-apart", loop_nodes) == (("recorder", "observer", "diagnoser", "controller"), ("plant_sim",))
    assert recorder_host(run_groups("plant-apart", loop_nodes)) == "recorder+observer+diagnoser+controller"
    assert recorder_host(run_groups("one", loop_nodes)) == "recorder+observer+diagnoser+controller+plant_sim"
    assert run_groups("one", loop_nodes, "apart") == PROCESS_LAYOUTS["one"]
    assert run_groups("plant-apart", loop_nodes, "hosted", "plant_sim")[-1] == ("recorder", "plant_sim")
    with pytest.raises(ValueError, match="^hosted needs a composed layout"):
        run_groups("separate", loop_nodes, "hosted")
    with pytest.raises(ValueError, match="^aside is not a place of the recorder"):
        recorder_place("one", "aside")


def test_ftc_launch_takes_the_recorders_place_from_the_plan(capsys):
    from ftc_bringup.launcher import parse_arguments

    params = str(CONFIG / "practical.yaml")
    places = [parse_arguments(["--params", params, "--processes", layout]).recorder
              for layout in ("separate", "plant-apart", "one")]
    assert places == ["apart", "hosted", "hosted"]
    assert parse_arguments(["--params", params, "--processes", "one", "--recorder", "apart"]).recorder == "apart"
    with pytest.raises(SystemExit) as exited:
        parse_arguments(["--params", params, "--recorder", "hosted"])
    assert exited.value.code == 2
    assert "--recorder hosted needs a composed layout" in capsys.readouterr().err


@pytest.mark.parametrize("layout", sorted(PROCESS_LAYOUTS))
@pytest.mark.parametrize("preset", ["practical.yaml", "mujoco_robot.yaml"])
def test_the_launch_file_starts_the_processes_ftc_launch_starts_for_a_file(preset, layout):
    """The launch file reads the file's loop_nodes without the loader: the same processes as ftc-launch's
    (run_groups of the loaded plant_sim's loop_nodes), the recorder where ftc-launch puts it; for the
    robot, its plant and the adapter."""
    loop_nodes = load_parameter_file(CONFIG / preset)["plant_sim"]["loop_nodes"]
    for recorder in (None, "apart") + (() if layout == "separate" else ("hosted",)):
        groups = file_run_groups(CONFIG / preset, layout, recorder)
        assert groups == run_groups(layout, loop_nodes, recorder)
        assert (recorder_host(groups) is None) == (recorder_place(layout, recorder) == "apart")
    groups = file_run_groups(CONFIG / preset, layout, "apart")
    roles = [role for group in groups for role in group]
    if preset == "mujoco_robot.yaml":
        assert "plant_sim" not in roles and groups[-1][-1] == "mujoco_plant" and "robot_adapter" in roles
        assert executable("mujoco_plant") == ("ftc_robot", "mujoco_plant_node", ())
    else:
        assert groups == PROCESS_LAYOUTS[layout]
    assert sorted(roles) == sorted({*loop_nodes, "mujoco_plant" if "robot_adapter" in loop_nodes else "plant_sim"})


def test_a_bad_file_is_one_line_for_the_launch_file(tmp_path):
    (tmp_path / "bad.yaml").write_text("plant_sim: {ros__parameters: [1, 2\n")
    with pytest.raises(ValueError, match="not valid YAML"):
        run_timing(tmp_path / "bad.yaml")


@pytest.mark.parametrize("layout", ["separate", "plant-apart", "one"])
def test_graph_launch_file_runs_the_graph(layout, tmp_path, domain, monkeypatch):
    """`ros2 launch ftc_bringup graph.launch.py processes:=LAYOUT`, through the launch API: a short run that
    ends by itself, its bag complete, written by the recorder where ftc-launch puts it (hosted in the
    composed process of the observer, apart in separate)."""
    pytest.importorskip("launch_ros", reason="launch_ros is not on PyPI: this needs a ROS 2 installation")
    from launch import LaunchDescription, LaunchService
    from launch.actions import IncludeLaunchDescription
    from launch.launch_description_sources import PythonLaunchDescriptionSource

    params = write_params(tmp_path / "short.yaml", duration=0.2)
    bag = tmp_path / "bag"
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    service = LaunchService(argv=sys.argv[:1])
    service.include_launch_description(LaunchDescription([IncludeLaunchDescription(
        PythonLaunchDescriptionSource(str(REPO / "src" / "ftc_bringup" / "launch" / "graph.launch.py")),
        launch_arguments={"params_file": str(params), "processes": layout, "output": str(bag)}.items())]))
    assert service.run() == 0
    reader = BagReader(bag)
    marked = reader.completeness
    assert marked.complete and marked.recorded == marked.expected == 200
    recorders_process = Path(reader.metadata["ftc_ros"]["command"].split()[0]).name
    assert recorders_process == ("recorder_node" if layout == "separate" else "container")
