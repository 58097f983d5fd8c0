"""Untrusted input to the console tools and the nodes: a recording that names code, YAML built to exhaust
the loader, outputs that exist already. Each is refused in one line, before any work, with no traceback."""

from __future__ import annotations

import os
import re
import subprocess
import tomllib
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from conftest import CONFIG, REPO, console_script
from rosgraph import executable

from ftc_core.parameters.safe_yaml import MAX_DEPTH, MAX_NODES, UnsafeYamlError, load_bounded
from ftc_core.analysis.runs import RunData, load_run, parameters_text, write_run_bag
from ftc_core.parameters.schema import ParameterError, parse_yaml
from ftc_core.scheme.models import RecordedModelRefused
from ftc_core.scheme.parameter_set import load_parameter_file, parse_parameters
from ftc_core.scheme.simulation import simulate

# A plug-in model whose import leaves a mark: a recording naming it must never import it.
PLANTED = """
import os, pathlib
pathlib.Path(os.environ["PLANTED_MARK"]).write_text("imported")
from ftc_core.scheme.plant import OneLinkRobot as Plant
"""


def run_cli(name, *args, env=None, timeout=300):
    return subprocess.run([console_script(name), *map(str, args)], capture_output=True, text=True, timeout=timeout,
                          check=False, env=env)


def one_line_refusal(proc, tool: str) -> str:
    """The one stderr line of a refusal (exit 2, no traceback)."""
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and lines[0].startswith(f"{tool}: error: "), \
        (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stdout + proc.stderr
    return lines[0]


def short_params(duration=3.0):
    return load_parameter_file(CONFIG / "practical.yaml").with_overrides(duration=duration).with_overrides(
        node="plant_sim", fault_time=100.0).with_overrides(node="diagnoser", arm_time=1.0)


@pytest.fixture(scope="module")
def short_run():
    params = short_params()
    return RunData.from_sim(simulate(params, ftc=True), 0, params), params


@pytest.fixture(scope="module")
def planted(tmp_path_factory, short_run):
    """A run directory whose bag's recorded parameters name the plug-in model `planted_code:Plant`, the
    module on the children's path, and the file its import would write."""
    run, params = short_run
    tmp = tmp_path_factory.mktemp("planted")
    (tmp / "site").mkdir()
    (tmp / "site" / "planted_code.py").write_text(PLANTED)
    text = parameters_text(params)
    assert "model: one_link_robot" in text
    write_run_bag(tmp / "run" / "ftc", run, params_text=text.replace("model: one_link_robot",
                                                                     "model: planted_code:Plant"))
    mark = tmp / "imported"
    env = dict(os.environ, PLANTED_MARK=str(mark),
               PYTHONPATH=os.pathsep.join(filter(None, [str(tmp / "site"), os.environ.get("PYTHONPATH")])))
    return tmp / "run", mark, env


# --- a recording never runs code --------------------------------------------------------------------

@pytest.mark.parametrize("tool, args", [
    ("ftc-report", ["{run}"]),
    ("ftc-tune", ["{run}/ftc", "--out", "{tmp}/tuning", "--quiet", "--no-plots"]),
    ("ftc-replay", ["{run}/ftc", "--out", "{tmp}/replay", "--quiet"]),
])
def test_a_recording_that_names_a_plug_in_model_is_refused_without_importing_it(planted, tool, args, tmp_path):
    run, mark, env = planted
    proc = run_cli(tool, *(a.format(run=run, tmp=tmp_path) for a in args), env=env)
    line = one_line_refusal(proc, tool)
    assert "names the plug-in model 'planted_code:Plant'" in line and "--allow-model planted_code" in line, line
    assert not mark.exists(), "the recording's module was imported"
    assert not (tmp_path / "tuning").exists() and not (tmp_path / "replay").exists()


def test_a_plug_in_model_the_user_names_is_imported(planted, tmp_path):
    run, mark, env = planted
    with pytest.raises(RecordedModelRefused):               # in process too: load_run refuses it
        load_run(run / "ftc")
    proc = run_cli("ftc-tune", run / "ftc", "--out", tmp_path / "tuning", "--quiet", "--no-plots",
                   "--allow-model", "planted_code", env=env)
    assert "names the plug-in model" not in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert mark.read_text() == "imported" and proc.returncode == 0, proc.stdout + proc.stderr
    mark.unlink()


def test_a_users_own_parameter_file_may_name_a_plug_in():
    document = parse_yaml(parameters_text(short_params()).replace("model: one_link_robot", "model: coulomb_x:Y"))
    with pytest.raises(RecordedModelRefused):
        parse_parameters(document, recorded=True)
    with pytest.raises(ParameterError, match=r"cannot import coulomb_x \(ModuleNotFoundError"):
        parse_parameters(document)                          # the user's file: imported (and here not found)


# --- YAML built to exhaust the loader -----------------------------------------------------------------

def alias_bomb(levels=9, width=9) -> str:
    lines = [f"a0: &a0 [{', '.join(['x'] * width)}]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * width)}]" for i in range(1, levels)]
    return "\n".join(lines) + "\n"


HOSTILE = {
    "alias bomb": ("plant_sim:\n  ros__parameters:\n    state_bound: 10.0\n"
                   + "".join("    " + line + "\n" for line in alias_bomb().splitlines()), "once its aliases are expanded"),
    "deep nesting": ("plant_sim:\n  ros__parameters:\n    state_bound: " + "[" * 5000 + "]" * 5000 + "\n",
                     f"nested deeper than {MAX_DEPTH} levels"),
    "duplicate key": ("diagnoser:\n  ros__parameters:\n    threshold: 0.002\n    threshold: 0.5\n",
                      "duplicate key 'threshold' at line 4"),
    "huge value": ("plant_sim:\n  ros__parameters:\n    model: " + "x" * (5 << 20) + "\n", "characters, more than"),
    "use_sim_time yes": ('/**:\n  ros__parameters:\n    use_sim_time: "yes"\n',
                         "parameter '/**.use_sim_time': expected true or false, got 'yes'"),
}


def test_the_loader_bounds_what_it_builds():
    with pytest.raises(UnsafeYamlError, match="once its aliases are expanded"):
        load_bounded(alias_bomb())
    assert len(load_bounded(alias_bomb(levels=3, width=9))["a2"]) == 9      # a few aliases are fine
    with pytest.raises(UnsafeYamlError, match="nested deeper"):
        load_bounded("[" * (MAX_DEPTH + 1) + "]" * (MAX_DEPTH + 1))
    assert load_bounded("[" * MAX_DEPTH + "]" * MAX_DEPTH) is not None
    with pytest.raises(UnsafeYamlError, match="duplicate key 'b' at line 3"):
        load_bounded("a: 1\nb: 2\nb: 3\n")
    assert load_bounded("base: &b {x: 1, y: 2}\nd: {<<: *b, x: 3}\n")["d"] == {"x": 3, "y": 2}   # a merge key is no duplicate
    assert MAX_NODES >= 100_000 and load_bounded("[" + "1, " * 50_000 + "1]")[-1] == 1


@pytest.mark.parametrize("case", sorted(HOSTILE))
def test_a_hostile_parameter_file_is_one_short_line_for_tools_and_nodes(case, tmp_path):
    text, reason = HOSTILE[case]
    path = tmp_path / "hostile.yaml"
    path.write_text(text)
    for tool in ("ftc-sim", "ftc-design"):
        line = one_line_refusal(run_cli(tool, "--params", path, timeout=120), tool)
        assert reason in line and len(line) < 400, line[:500]
    node = subprocess.run([executable("ftc_diagnoser", "diagnoser_node"), "--ros-args", "--params-file", str(path)],
                          capture_output=True, text=True, timeout=120, check=False)
    lines = node.stderr.strip().splitlines()
    assert node.returncode == 2 and len(lines) == 1 and reason in lines[0] and len(lines[0]) < 400, node.stderr[:500]


@pytest.mark.parametrize("case", ["alias bomb", "deep nesting", "huge value"])
def test_hostile_parameters_in_a_recording_are_one_short_warning(case, short_run, tmp_path):
    run, _ = short_run
    bag = write_run_bag(tmp_path / "run.mcap", run, params_text=HOSTILE[case][0])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        loaded = load_run(bag)
    assert loaded.params is None and loaded.steps == run.steps
    message = next(str(w.message) for w in caught if "ignoring the parameters" in str(w.message))
    assert HOSTILE[case][1] in message and len(message) < 500, message[:600]


# --- no output is overwritten without --force ---------------------------------------------------------

WRITERS = {
    "ftc-sim --summary-json": ("ftc-sim", ["--params", "{params}", "--summary-json", "{existing}", "--quiet"]),
    "ftc-design --json": ("ftc-design", ["--params", "{params}", "--json", "{existing}"]),
    "ftc-design --search --out": ("ftc-design", ["--params", "{params}", "--search", "--trials", "1",
                                                 "--duration", "1", "--quiet", "--out", "{existing}"]),
    "ftc-calibrate --json": ("ftc-calibrate", ["--params", "{params}", "--runs", "2", "--json", "{existing}"]),
    "ftc-launch --summary-json": ("ftc-launch", ["--params", "{params}", "--out", "{tmp}/run", "--summary-json",
                                                 "{existing}", "--quiet"]),
    "ftc-sweep --out (sweep.csv)": ("ftc-sweep", ["--params", "{params}", "--sweep", "{sweep}", "--runs", "2",
                                                  "--in-process", "--fault-time-range", "1,2", "--out", "{tmp}/out", "--quiet"]),
    "ftc-sweep --out (a plot)": ("ftc-sweep", ["--params", "{params}", "--sweep", "{sweep}", "--runs", "2",
                                               "--in-process", "--fault-time-range", "1,2", "--out", "{tmp}/out", "--quiet"]),
    "ftc-replay --summary-json": ("ftc-replay", ["{bag}", "--out", "{tmp}/replay", "--summary-json", "{existing}",
                                                 "--quiet"]),
}
EXISTING = {"ftc-sweep --out (sweep.csv)": "out/sweep.csv", "ftc-sweep --out (a plot)": "out/sweep_diagnoser_window.png"}


@pytest.mark.parametrize("option", sorted(WRITERS))
def test_an_option_that_writes_refuses_an_existing_file_unless_forced(option, tmp_path, short_run):
    tool, args = WRITERS[option]
    run, params = short_run
    params_path = tmp_path / "short.yaml"
    params_path.write_text(parameters_text(params))
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text("sweep:\n  mode: grid\n  constants:\n    diagnoser.window: [0.5, 1.0]\n")
    bag = write_run_bag(tmp_path / "bag", run, params_text=parameters_text(params))
    existing = tmp_path / EXISTING.get(option, "earlier.json")
    existing.parent.mkdir(parents=True, exist_ok=True)
    existing.write_text("earlier\n")
    argv = [a.format(params=params_path, existing=existing, tmp=tmp_path, sweep=sweep, bag=bag) for a in args]
    line = one_line_refusal(run_cli(tool, *argv), tool)
    assert line == f"{tool}: error: {existing} exists: an output is never overwritten", line
    assert existing.read_text() == "earlier\n"
    assert not (tmp_path / "run").exists() and not (tmp_path / "replay").exists()
    if tool in ("ftc-sim", "ftc-design") and "--search" not in args:      # the quick ones: --force replaces it
        proc = run_cli(tool, *argv, "--force")
        assert proc.returncode == 0, proc.stderr
        assert existing.read_text().startswith("{") and not list(tmp_path.glob("*.partial*"))


# --- every path Linux allows; one line for a path that cannot work -------------------------------------

ODD = "odd: #1 [yes] 'q' \"d\" $HOME;&`x` * déjà ✓"      # spaces, shell and YAML syntax, non-ASCII


def test_an_odd_but_legal_path_works_for_the_launcher_its_recorder_and_the_tools(tmp_path, domain, short_run):
    _, params = short_run
    path = tmp_path / f"{ODD}.yaml"
    path.write_text(parameters_text(params.with_overrides(duration=0.5)))
    out, summary = tmp_path / ODD / "run", tmp_path / ODD / "summary.json"
    proc = run_cli("ftc-launch", "--params", path, "--out", out, "--summary-json", summary, "--quiet", "--no-figures",
                   "--domain-id", domain,
                   env=dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1"))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert load_run(out / "ftc").steps == 500 and summary.is_file()
    tuned = tmp_path / ODD / "tuning"
    proc = run_cli("ftc-tune", out / "ftc", "--arm-time", "0.1", "--windows", "0.25", "--out", tuned, "--quiet")
    assert proc.returncode == 0 and (tuned / "diagnoser.yaml").is_file(), proc.stdout + proc.stderr


def impossible_paths(tmp_path) -> dict[str, tuple[Path, str]]:
    (tmp_path / "a_file").write_text("")
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere" / "x")
    return {
        "below a file": (tmp_path / "a_file" / "out.json", "a_file is a file, not a directory"),
        "a dangling symbolic link": (tmp_path / "dangling", "is a symbolic link to nothing"),
        "a name too long": (tmp_path / ("n" * 300 + ".json"), "is 305 bytes long, more than Linux allows (255)"),
        "a path too long": (tmp_path / "/".join(["d" * 200] * 21), "more than Linux allows (4095)"),
    }


@pytest.mark.parametrize("case", ["below a file", "a dangling symbolic link", "a name too long", "a path too long"])
@pytest.mark.parametrize("tool, option", [("ftc-sim", "--summary-json"), ("ftc-launch", "--out"),
                                          ("ftc-tune", "--out")])
def test_a_path_that_cannot_work_is_one_line_before_any_work(case, tool, option, tmp_path):
    path, reason = impossible_paths(tmp_path)[case]
    first = {"ftc-tune": [tmp_path]}.get(tool, ["--params", CONFIG / "practical.yaml"])
    line = one_line_refusal(run_cli(tool, *first, option, path, timeout=120), tool)
    assert line.startswith(f"{tool}: error: argument {option}: ") and reason in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "dangling"]


# --- runs too large for memory; a failed run leaves nothing it made ------------------------------------

TOO_LARGE = {
    "a set of many runs": ("ftc-montecarlo", ["--runs", "1000000000", "--out", "{new}/set"]),
    "a huge batch, no bags": ("ftc-montecarlo", ["--runs", "1000000", "--batch-size", "1000000", "--no-bags"]),
    "a long simulated run": ("ftc-report", ["{new}/run", "--simulate", "--duration", "1e9"]),
}


@pytest.mark.parametrize("case", sorted(TOO_LARGE))
def test_a_run_too_large_for_memory_is_refused_before_anything_is_made(case, tmp_path):
    tool, args = TOO_LARGE[case]
    proc = run_cli(tool, *[a.format(new=tmp_path / "new") for a in args], "--params", CONFIG / "practical.yaml",
                   *(["--quiet"] if tool == "ftc-montecarlo" else []), timeout=120)
    line = one_line_refusal(proc, tool)
    assert re.search(r"needs [\d,.]+ GiB of memory, [\d,.]+ GiB are available", line), line
    assert proc.stdout == "" and not (tmp_path / "new").exists(), proc.stdout   # no header: refused before the work


@pytest.mark.parametrize("tool", ["ftc-montecarlo", "ftc-report --simulate"])
@pytest.mark.parametrize("out_exists", [False, True], ids=["new out", "empty out"])
def test_a_run_that_fails_leaves_nothing_it_made(tool, out_exists, tmp_path):
    """The paper preset diverges at its first step: the tool fails (exit 3) after it began writing."""
    out = tmp_path / "new" / "out"
    if out_exists:
        out.mkdir(parents=True)
    args = ["--runs", "1", "--out", out, "--quiet"] if tool == "ftc-montecarlo" else [out, "--simulate"]
    proc = run_cli(tool.split()[0], *args, "--params", CONFIG / "paper.yaml", "--duration", "0.1")
    assert proc.returncode == 3 and "diverged at t = 0 s" in proc.stderr, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    if out_exists:
        assert out.is_dir() and not any(out.iterdir())
    else:
        assert not (tmp_path / "new").exists()


# --- sweep and search values ---------------------------------------------------------------------------

def spec(mode="random", **constants) -> str:
    head = {"random": "  mode: random\n  draws: 4\n  seed: 1\n", "grid": "  mode: grid\n"}.get(mode, mode)
    body = "".join(f"    {k}: {v}\n" for k, v in constants.items())
    return f"sweep:\n{head}  constants:\n{body}"


@pytest.mark.parametrize("text, reason", [
    (spec(**{"diagnoser.window": "{low: 0.1, high: .inf}"}), "with finite numbers a <= b"),
    (spec(**{"diagnoser.window": "{low: 2.0, high: 1.0}"}), "with finite numbers a <= b"),
    (spec(**{"diagnoser.window": "{low: true, high: 1.0}"}), "with finite numbers a <= b"),
    (spec(**{"diagnoser.window": "{low: '0.1', high: 1.0}"}), "with finite numbers a <= b"),
    (spec("  mode: random\n  draws: true\n", **{"diagnoser.window": "{low: 0.1, high: 1.0}"}), "draws (a positive integer)"),
    (spec("  mode: random\n  draws: 1000000000000\n", **{"diagnoser.window": "{low: 0.1, high: 1.0}"}),
     "1,000,000,000,000 draws, more than 10,000 points"),
    (spec("grid", **{f"observer.kappa_{i}": "[" + ", ".join(["1.0"] * 10) + "]" for i in range(5)}),
     "the grid has 100,000 points (10 x 10 x 10 x 10 x 10), more than 10,000"),
    (spec("grid", **{"diagnoser.window": "[0.5, much]"}), "point 1 (diagnoser.window=much): parameter"),
    (spec("grid", **{"diagnoser.threshold": "[true]"}), "expected a number, got True"),
    (spec("grid", **{"diagnoser.threshold": "[.inf]"}), "must be finite"),
    (spec("grid", **{"diagnoser.window": "[-1.0]"}), "point 0"),
])
def test_bad_sweep_values_are_one_line_before_any_work(text, reason, short_run):
    from ftc_core.analysis.sweep import parse_spec, validate_points
    _, params = short_run
    with pytest.raises(ParameterError) as caught:
        _, points = parse_spec(text, "sweep.yaml")
        validate_points(params, points)
    assert reason in str(caught.value) and "\n" not in str(caught.value), str(caught.value)


def test_a_sweep_grid_too_large_is_refused_by_the_tool_before_it_starts(tmp_path):
    path = tmp_path / "sweep.yaml"
    path.write_text(spec("grid", **{f"diagnoser.k{i}": "[" + ", ".join(["1.0"] * 100) + "]" for i in range(10)}))
    line = one_line_refusal(run_cli("ftc-sweep", "--params", CONFIG / "practical.yaml", "--sweep", path, "--runs", "2",
                                    "--in-process", "--out", tmp_path / "out"), "ftc-sweep")
    assert "the grid has 100,000,000,000,000,000,000 points" in line and not (tmp_path / "out").exists(), line


# --- recorded runs that are not what the tool needs -------------------------------------------------------

def recorded_bag(path: Path, duration: float, forge=lambda text: text) -> Path:
    params = short_params(duration)
    write_run_bag(path, RunData.from_sim(simulate(params, ftc=True), 0, params), params_text=forge(parameters_text(params)))
    return path


@pytest.mark.parametrize("case, reason", [
    ("fault-free run short of t_arm", "short.mcap ends at t = 0.499 s, before t_arm = 1 s: it cannot set P_th"),
    ("dt forged", "its stamps are not on the grid of its recorded dt = 0.002 s (they are 0.001 s apart)"),
    ("arm_time forged", "the parameters it records are not valid (parameter 'diagnoser.arm_time': expected a number"),
])
def test_ftc_tune_refuses_recorded_runs_it_cannot_tune_from_naming_the_file(case, reason, tmp_path):
    runs = tmp_path / "runs"
    runs.mkdir()
    recorded_bag(runs / "long.mcap", 2.0)
    if case == "fault-free run short of t_arm":
        recorded_bag(runs / "short.mcap", 0.5)
    elif case == "dt forged":
        recorded_bag(runs / "forged.mcap", 2.0, lambda text: text.replace("dt: 0.001", "dt: 0.002"))
    else:
        recorded_bag(runs / "forged.mcap", 2.0, lambda text: text.replace("arm_time: 1.0", "arm_time: 'soon'"))
    proc = run_cli("ftc-tune", runs, "--out", tmp_path / "tuning", "--quiet", "--no-plots")
    line = one_line_refusal(proc, "ftc-tune")
    assert reason in line and str(runs) in line, line
    assert "threshold" not in proc.stdout and not (tmp_path / "tuning").exists(), proc.stdout


# --- no console tool answers an error with a traceback ------------------------------------------------------

def error_paths(tmp: Path, planted_run: Path, forged_bag: Path) -> dict[str, list[list]]:
    """Per console tool, command lines that must each end in one error line: hostile files, impossible
    paths, recordings it must refuse, runs too large for memory."""
    practical = CONFIG / "practical.yaml"
    bomb, duplicate = tmp / "bomb.yaml", tmp / "duplicate.yaml"
    bomb.write_text(HOSTILE["alias bomb"][0])
    duplicate.write_text(HOSTILE["duplicate key"][0])
    below_file = tmp / "a_file" / "out"
    (tmp / "a_file").write_text("")
    (tmp / "bomb_run" / "ftc").mkdir(parents=True)
    (tmp / "bomb_run" / "ftc" / "metadata.yaml").write_text(alias_bomb())
    return {
        "ftc-sim": [["--params", bomb], ["--params", practical, "--summary-json", below_file],
                    ["--params", practical, "--duration", "1e9", "--quiet"]],
        "ftc-calibrate": [["--params", duplicate], ["--params", practical, "--json", tmp / ("n" * 300)]],
        "ftc-design": [["--params", bomb], ["--params", practical, "--search", "--out", below_file]],
        "ftc-launch": [["--params", duplicate], ["--params", practical, "--out", below_file]],
        "ftc-replay": [[bag, "--out", tmp / f"replay{i}"] for i, bag in
                       enumerate([planted_run / "ftc", forged_bag, tmp / "bomb_run" / "ftc"])],
        "ftc-tune": [[planted_run / "ftc"], [forged_bag], [tmp / "a_file", "--out", tmp / "tuning"]],
        "ftc-montecarlo": [["--params", bomb, "--runs", "2"], ["--params", practical, "--runs", "2", "--out", below_file]],
        "ftc-report": [[planted_run], [tmp / "bomb_run"], [tmp / "empty_run", "--simulate", "--params", practical,
                                                          "--duration", "1e9"]],
        "ftc-sweep": [["--params", practical, "--sweep", bomb, "--runs", "2", "--in-process"]],
    }


def test_every_console_tool_answers_its_error_paths_in_one_line_without_a_traceback(tmp_path, planted):
    TOOLS = set(tomllib.loads((REPO / "src" / "ftc_core" / "pyproject.toml").read_text())["project"]["scripts"])
    TOOLS |= set(re.findall(r"'(ftc-[a-z-]+) = ftc_bringup\.", (REPO / "src" / "ftc_bringup" / "setup.py").read_text()))
    run, mark, env = planted
    forged = recorded_bag(tmp_path / "forged.mcap", 1.0, lambda text: text.replace("dt: 0.001", "dt: 0.002"))
    cases = error_paths(tmp_path, run, forged)
    assert set(cases) == set(TOOLS)
    flat = [(tool, argv) for tool, argvs in cases.items() for argv in argvs]
    # independent one-shot processes, most of their time start-up: three at once
    with ThreadPoolExecutor(max_workers=3) as pool:
        procs = list(pool.map(lambda case: run_cli(case[0], *case[1], env=env), flat))
    for (tool, argv), proc in zip(flat, procs):
        output = proc.stdout + proc.stderr
        assert "Traceback" not in output and proc.returncode in (2, 4), (tool, argv, output[-2000:])
        last = proc.stderr.strip().splitlines()[-1]
        assert last.startswith(f"{tool}: error: ") and len(last) < 600, (tool, argv, last[:700])
    assert not mark.exists()
