"""Every console tool answers a bad command line before loading numba: the parser and its `type=` checks
(files, YAML, numbers) need only light modules, the scheme, recording and analysis come after."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tomllib

import pytest
from conftest import CONFIG, REPO

#: The console tools, as the packages declare them (a new tool is covered without editing this file):
#: ftc_core's offline tools and ftc_bringup's graph tools (setup.py console_scripts).
TOOLS = {name: target.split(":")[0] for name, target in
         tomllib.loads((REPO / "src" / "ftc_core" / "pyproject.toml").read_text())["project"]["scripts"].items()
         if target.startswith("ftc_core.cli.")}
TOOLS |= {name: module for name, module in re.findall(r"'(ftc-[a-z-]+) = (ftc_bringup\.[a-z_.]+):main'",
                                                     (REPO / "src" / "ftc_bringup" / "setup.py").read_text())}

#: What a bad option must not have loaded (numpy, yaml and the parameter schema are allowed).
HEAVY = ("numba", "scipy", "matplotlib", "dask", "ftc_core.scheme", "ftc_core.analysis", "ftc_core.recording.reader",
         "ftc_core.recording.bag_writer")

#: The child: main(argv) of a tool's module, then the exit code, its stderr and the heavy modules it holds.
CHILD = """
import contextlib, io, json, sys
module, argv, heavy = sys.argv[1], json.loads(sys.argv[2]), json.loads(sys.argv[3])
err = io.StringIO()
with contextlib.redirect_stderr(err):
    try:
        code = __import__(module, fromlist=["main"]).main(argv)
    except SystemExit as exc:
        code = exc.code
print(json.dumps({"code": code, "stderr": err.getvalue(),
                  "loaded": sorted(m for m in sys.modules if m in heavy or m.startswith(tuple(h + "." for h in heavy)))}))
"""


def bad_values(tmp) -> dict[str, list[str]]:
    """A value per tool that one of its `type=` checks refuses."""
    practical, broken, missing = str(CONFIG / "practical.yaml"), str(tmp / "broken.yaml"), str(tmp / "missing")
    (tmp / "broken.yaml").write_text("plant_sim: {ros__parameters: [1, 2\n")
    return {
        "ftc-sim": ["--params", broken],
        "ftc-calibrate": ["--params", practical, "--false-alarm-rate", "2"],
        "ftc-design": ["--params", practical, "--json", str(tmp)],
        "ftc-launch": ["--params", practical, "--domain-id", "300"],
        "ftc-replay": [missing],
        "ftc-tune": [str(tmp), "--windows", "x"],
        "ftc-montecarlo": ["--params", practical, "--runs", "2", "--no-bags", "--fault-time-range", "3,1"],
        "ftc-report": [practical],
        "ftc-sweep": ["--params", practical, "--sweep", broken, "--runs", "2"],
    }


def answer(module: str, argv: list[str]) -> dict:
    proc = subprocess.run([sys.executable, "-c", CHILD, module, json.dumps(argv), json.dumps(HEAVY)],
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.splitlines()[-1])


def test_every_console_tool_is_covered(tmp_path):
    assert len(TOOLS) >= 9 and set(bad_values(tmp_path)) == set(TOOLS)


@pytest.mark.parametrize("tool", sorted(TOOLS))
def test_a_bad_option_is_answered_without_loading_numba(tool):
    result = answer(TOOLS[tool], ["--bogus"])
    assert result["code"] == 2 and result["stderr"].startswith(f"{tool}: error: "), result
    assert result["loaded"] == [], result


@pytest.mark.parametrize("tool", sorted(TOOLS))
def test_a_bad_value_is_answered_without_loading_numba(tool, tmp_path):
    result = answer(TOOLS[tool], bad_values(tmp_path)[tool])
    lines = result["stderr"].splitlines()
    assert result["code"] == 2 and len(lines) == 1 and lines[0].startswith(f"{tool}: error: argument "), result
    assert result["loaded"] == [], result
