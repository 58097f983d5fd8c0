"""ftc-design: the design-condition report of a parameter file (Lemma 2.3 and the conditions after (37))."""

from __future__ import annotations

import sys

from ftc_core.cli.common import ArgumentParser, load_or_exit, output_file, write_json, yaml_file
from ftc_core.parameters.schema import ParameterSet
from ftc_core.scheme.design import DesignReport, check_design


def design_report(params: ParameterSet) -> DesignReport:
    """check_design on the observer and controller constants of a parameter set."""
    obs, ctrl = params["observer"], params["controller"]
    return check_design(
        order=obs["order"], l=obs["l"], kappa=obs["kappa"], gamma0=obs["gamma0"],
        theta_amplitude=obs["theta_amplitude"], theta_max=ctrl["theta_max"],
        lambda_1=obs["lambda_1"], lambda_2=obs["lambda_2"], lambda_3=obs["lambda_3"], lambda_4=obs["lambda_4"],
        dsc_lambda=ctrl["dsc_lambda"], rho=ctrl["rho"],
        rbf_centers=obs["rbf_centers"], rbf_width=obs["rbf_width"],
    )


def main(argv=None) -> int:
    ap = ArgumentParser(prog="ftc-design", description=__doc__)
    ap.add_argument("--params", required=True, type=yaml_file, help="ROS 2 parameter file")
    ap.add_argument("--json", type=output_file, help="write the report as JSON here")
    ap.add_argument("--strict", action="store_true", help="exit 1 when a condition fails")
    args = ap.parse_args(argv)
    params = load_or_exit(args.params, "ftc-design")
    report = design_report(params)
    print(f"design check of {args.params}:")
    print(report.format())
    write_json(args.json, report.to_dict())
    return 1 if args.strict and not report.ok else 0


if __name__ == "__main__":
    sys.exit(main())
