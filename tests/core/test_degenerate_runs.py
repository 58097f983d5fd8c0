"""Degenerate runs say so (issue 24 item 6): a run shorter than one step is refused in one line before
anything starts; a run shorter than a summary figure's window (the rms of x1 over the last 10 s), or
ending before its fault, prints what was done instead."""

from __future__ import annotations

import subprocess

import pytest
from conftest import CONFIG, console_script


def run_cli(name, *args, cwd=None):
    return subprocess.run([console_script(name), *map(str, args)], capture_output=True, text=True, timeout=300,
                          cwd=cwd)


@pytest.mark.parametrize("tool", ["ftc-sim", "ftc-launch"])
def test_a_run_shorter_than_one_step_is_refused_in_one_line(tool, tmp_path):
    proc = run_cli(tool, "--params", CONFIG / "practical.yaml", "--duration", "0.0004", cwd=tmp_path)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and lines == [
        f"{tool}: error: duration 0.0004 s is shorter than one step (dt = 0.001 s): there would be nothing to run"], \
        proc.stdout + proc.stderr
    assert list(tmp_path.iterdir()) == []          # no run directory, nothing started


def test_a_run_shorter_than_the_summary_window_says_what_the_figures_are_over(tmp_path):
    proc = run_cli("ftc-sim", "--params", CONFIG / "practical.yaml", "--duration", "0.5", "--quiet", cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "rms x1 over the whole run (0.5 s, shorter than the 10 s of the figure):" in proc.stdout, proc.stdout
    assert "rms x1 over the last 10 s" not in proc.stdout
    assert "no fault injected: its time, 20.000 s, is after the run's end (0.5 s)" in proc.stdout, proc.stdout
    assert "fault injected at" not in proc.stdout
