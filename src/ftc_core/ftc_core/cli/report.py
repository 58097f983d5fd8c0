"""ftc-report: the paper's Fig. 1-16 analogues and a Markdown summary beside the paper's numbers.

Reads a run directory as ftc-launch writes it (``ftc/`` bag, optionally ``no_ftc/`` and
``summary.json``), or with --simulate makes one with the offline simulator first. Every number in the
summary is computed from the recordings (and, for the comparison detector's noise-free threshold, from
one extra fault-free simulation without measurement noise); only the paper's stated values are quoted.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ftc_core.cli.common import (
    ArgumentParser,
    add_allow_model_option,
    add_incomplete_option,
    allow_models,
    limits_are_one_line,
    load_or_exit,
    one_line_warnings,
    output_directory,
    positive_float,
    refuse_existing_outputs,
    undone_on_failure,
    warnings_if_it_succeeds,
    write_text_aside,
    yaml_file,
)
from ftc_core.graph.exit_codes import EXIT_BAD_INPUT, EXIT_DIVERGED
from ftc_core.parameters.schema import ParameterError


#: What --simulate writes into the run directory (as ftc-launch lays it out).
SIMULATED = ("ftc", "no_ftc", "summary.json")


def simulate_run_dir(run_dir: Path, params_path: str, duration: float | None) -> int:
    """The ftc-launch layout from the offline simulator: ftc/ and no_ftc/ bags and summary.json. Refused before
    anything is made when the two runs cannot be held in memory; on a failure nothing of it is left."""
    # the scheme (numba) only now: a bad option is answered without loading it
    from ftc_core.scheme.simulation import recording_bytes, refuse_what_memory_cannot_hold

    params = load_or_exit(params_path, "ftc-report", **({"duration": duration} if duration is not None else {}))
    plant_p = params["plant_sim"]
    steps = int(round(plant_p["duration"] / params["observer"]["dt"]))
    # one run recorded and its copy for the bag at a time
    refuse_what_memory_cannot_hold(2 * recording_bytes(steps, 1, plant_p["order"]),
                                   f"recording {steps:,} steps ({plant_p['duration']:g} s) twice (FTC and no FTC)")
    print(f"ftc-report: simulating {params_path} into {run_dir}", flush=True)
    return undone_on_failure(lambda: _simulate_into(run_dir, params, params_path), directories=[run_dir],
                             outputs=[run_dir / name for name in SIMULATED])


def _simulate_into(run_dir: Path, params, params_path: str) -> int:
    from ftc_core.analysis.runs import RunData, write_run_bag
    from ftc_core.scheme.simulation import simulate

    run_dir.mkdir(parents=True, exist_ok=True)
    docs = {}
    for label, ftc in (("ftc", True), ("no_ftc", False)):
        p = params.with_overrides(ftc_enabled=ftc)
        print(f"  simulating '{label}' ({p['plant_sim']['duration']:g} s) ...", flush=True)
        result = simulate(p, ftc=ftc)
        if result.diverged:
            print(f"ftc-report: the '{label}' run diverged: {result.divergence}", file=sys.stderr)
            return EXIT_DIVERGED
        run = RunData.from_sim(result, 0, p)
        write_run_bag(run_dir / label, run)
        docs[label] = dict(result.summary(), params=params_path, mode="offline simulator", ftc=ftc,
                           bag=str(run_dir / label))
    main_doc = dict(docs["ftc"], no_ftc=docs["no_ftc"])
    write_text_aside(run_dir / "summary.json", json.dumps(main_doc, indent=2, allow_nan=False) + "\n", replace=False)
    return 0


def _design_numbers(path: Path | None) -> dict | None:
    if path is None or not path.exists():
        return None
    import numpy as np

    from ftc_core.scheme.design_search import design_report
    from ftc_core.scheme.parameter_set import load_parameter_file
    try:
        report = design_report(load_parameter_file(path))
    except ParameterError:
        return None
    return {"path": str(path), "max_re_error": float(np.max(np.real(report.eig_error_nominal))),
            "largest_gain": float(report.largest_gain), "explicit_step": float(report.explicit_step_estimate)}


@limits_are_one_line("ftc-report")
def main(argv=None) -> int:
    ap = ArgumentParser(prog="ftc-report", description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir", type=output_directory, help="run directory (ftc/ bag, optionally no_ftc/ and summary.json)")
    ap.add_argument("--out", type=output_directory, help="report directory (default RUN_DIR/report)")
    ap.add_argument("--simulate", action="store_true", help="make the run directory with the offline simulator first")
    ap.add_argument("--params", type=yaml_file, help="--simulate: the parameter file")
    ap.add_argument("--duration", type=positive_float, help="--simulate: run length [s] (default: the file's)")
    ap.add_argument("--paper-params", type=yaml_file, help="the paper preset, for its design-check numbers "
                                           "(default: paper.yaml beside the run's parameter file, if any)")
    add_allow_model_option(ap)
    add_incomplete_option(ap)
    args = ap.parse_args(argv)
    if args.simulate and not args.params:
        ap.error("--simulate needs --params")
    return run(args)


def run(args) -> int:
    # the recording and analysis modules (numba, matplotlib) only now: a bad option is answered without them
    from ftc_core.analysis.report import write_report
    from ftc_core.analysis.runs import load_run

    one_line_warnings("ftc-report")
    allow_models(args.allow_model)
    run_dir = Path(args.run_dir)
    out = Path(args.out) if args.out else run_dir / "report"
    refuse_existing_outputs("ftc-report", out / "report.md", out / "report.json",
                            *((run_dir / n for n in SIMULATED) if args.simulate else ()))
    if args.simulate:
        code = simulate_run_dir(run_dir, args.params, args.duration)
        if code:
            return code
    try:
        with warnings_if_it_succeeds():
            ftc = load_run(run_dir / "ftc", args.allow_incomplete)
            no_ftc = load_run(run_dir / "no_ftc", args.allow_incomplete) if (run_dir / "no_ftc").exists() else None
    except (FileNotFoundError, ValueError) as exc:
        print(f"ftc-report: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if ftc.params is None:
        print(f"ftc-report: error: {ftc.path} records no parameters", file=sys.stderr)
        return EXIT_BAD_INPUT
    doc = json.loads((run_dir / "summary.json").read_text()) if (run_dir / "summary.json").exists() else {}
    print(f"ftc-report: {run_dir} -> {out}", flush=True)
    print("  noise-free fault-free run for the comparison thresholds ...", flush=True)
    paper_params = Path(args.paper_params) if args.paper_params else (
        Path(doc["params"]).with_name("paper.yaml") if doc.get("params") else None)
    figures = write_report(out, run_dir, doc, ftc, no_ftc, _design_numbers(paper_params))
    print(f"  figures: {', '.join(p.name for p in figures)}")
    print(f"  summary: {out / 'report.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
