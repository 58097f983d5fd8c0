"""Several nodes of the graph in one process, as a ROS component container hosts them:

    ros2 run ftc_common container observer diagnoser controller --ros-args --params-file config/practical.yaml

Each role stays a ROS node of its own (`ros2 node list` shows it, with its own parameters and
/diagnostics) and talks over the same topics with the same QoS; only the process and the executor are
shared, so a message between two of them is an in-process hop instead of a trip between processes.
The node classes are imported by role at start-up: the node packages depend on ftc_common, not the
reverse.
"""

from __future__ import annotations

import importlib
import sys

from ftc_core.graph.exit_codes import EXIT_BAD_INPUT
from ftc_core.graph.roles import COMPOSABLE, ROLES

from . import process

USAGE = f"usage: container ROLE [ROLE ...] [--ros-args ...]   (roles: {' '.join(COMPOSABLE)})"


def roles_and_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """(the roles before --ros-args, argv without them); ValueError for an unknown or repeated role."""
    end = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    roles = argv[1:end]
    unknown = [role for role in roles if role not in COMPOSABLE]
    if not roles or unknown:
        raise ValueError(f"unknown role(s) {unknown}" if unknown else "no role given")
    if len(set(roles)) != len(roles):
        raise ValueError(f"a role is given twice: {roles}")
    return roles, [argv[0], *argv[end:]]


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv if argv is None else argv)
    try:
        roles, ros_argv = roles_and_ros_args(argv)
    except ValueError as exc:
        print(f"container: error: {exc}\n{USAGE}", file=sys.stderr, flush=True)
        return EXIT_BAD_INPUT
    classes = [getattr(importlib.import_module(ROLES[r].module), ROLES[r].node_class) for r in roles]
    return process.run(classes, ros_argv)


if __name__ == "__main__":
    sys.exit(main())
