"""The floor order of the packages (docs/architecture.md): every import of the project points down or
across a floor's own modules, never up, and no module imports itself through others (no cycle).

Read from the source with `ast` (nothing is imported): every import statement counts, also one inside a
function or under `if TYPE_CHECKING:`, since a lazy import is still a dependency. A new floor or package
is added to FLOORS; a module the table does not place fails the test, so nothing escapes it."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from conftest import REPO

#: From the ground up. One floor may import the floors below it; the packages of one floor (a tuple)
#: may not import each other. `ftc_core` alone (its __init__, the version) is the ground of every floor.
FLOORS = (
    ("ftc_core",),
    ("ftc_core.graph",),                                  # topics, QoS, wire layouts: the graph's contract
    ("ftc_core.parameters",),                             # the schema: every node's parameters, no model
    ("ftc_core.scheme", "ftc_core.recording"),            # the paper's maths; bags (no maths)
    ("ftc_core.analysis",),                               # runs read from bags, tuning, figures, reports
    ("ftc_core.cli",),                                    # the console tools: parse, call, print
    ("ftc_common",),                                      # rclpy: the node base, processes, containers
    ("ftc_plant_sim", "ftc_observer", "ftc_diagnoser", "ftc_controller", "ftc_bag"),   # the nodes
    ("ftc_bringup",),                                     # starting the graph: processes, domains, launch
)

#: Modules that must not be imported by ftc_core (the ROS-free package): rclpy and the ROS client side.
ROS = ("rclpy", "rcl_interfaces", "ament_index_python", "launch", "launch_ros", "rosidl_runtime_py", "std_msgs",
       "sensor_msgs", "rosgraph_msgs", "diagnostic_msgs", "builtin_interfaces", "composition_interfaces")


def project_modules(src: Path) -> dict[str, Path]:
    """Every module of the project's packages under src/: dotted name -> file (setup.py files left out).
    A file of a package folder outside its Python package (a launch file) is named under the package."""
    modules = {}
    for path in sorted(src.glob("*/*/**/*.py")):
        folder, *parts = path.relative_to(src).with_suffix("").parts     # src/<package dir>/<package>/...
        if parts[0] != folder:
            parts = [folder, *".".join(parts).split(".")]
        if parts[-1] == "__init__":
            parts = parts[:-1]
        modules[".".join(parts)] = path
    return modules


def imports_of(path: Path, name: str, modules) -> list[tuple[str, int]]:
    """(imported module, line) of every import statement in the file, relative ones resolved;
    `from package import module` is an import of that module."""
    tree = ast.parse(path.read_text(), str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            submodules = [f"{base}.{alias.name}" for alias in node.names if f"{base}.{alias.name}" in modules]
            found += [(module, node.lineno) for module in submodules or [base]]
    return found


def dependency_graph(src: Path) -> tuple[dict[str, set[str]], dict[tuple[str, str], int], list[str]]:
    """module -> the project modules it imports, the line of each arrow, and the non-project ROS imports
    of ftc_core (as 'module:line -> imported')."""
    modules = project_modules(src)
    graph: dict[str, set[str]] = {name: set() for name in modules}
    lines: dict[tuple[str, str], int] = {}
    ros = []
    for name, path in modules.items():
        for target, line in imports_of(path, name, modules):
            if target in modules and target != name:
                graph[name].add(target)
                lines.setdefault((name, target), line)
            if name.split(".")[0] == "ftc_core" and target.split(".")[0] in ROS:
                ros.append(f"{name}:{line} -> {target}")
    return graph, lines, ros


def floor_of(module: str) -> tuple[int, str]:
    """(floor, package) of a module: the longest package prefix of FLOORS that holds it."""
    best = None
    for level, packages in enumerate(FLOORS):
        for package in packages:
            if module == package or module.startswith(package + "."):
                if best is None or len(package) > len(best[1]):
                    best = (level, package)
    if best is None:
        raise LookupError(module)
    return best


def upward_arrows(graph, lines) -> list[str]:
    """Imports to a higher floor, or across to another package of the same floor."""
    bad = []
    for source, targets in graph.items():
        level, package = floor_of(source)
        for target in sorted(targets):
            target_level, target_package = floor_of(target)
            if target_level > level or (target_level == level and target_package != package):
                bad.append(f"{source}:{lines[source, target]} -> {target} "
                           f"({package} on floor {level}, {target_package} on floor {target_level})")
    return bad


def cycles(graph) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index, low, on_stack, stack, found = {}, {}, set(), [], []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


@pytest.fixture(scope="module")
def project():
    return dependency_graph(REPO / "src")


def test_every_module_has_a_floor(project):
    graph, _, _ = project
    unplaced = []
    for module in graph:
        try:
            floor_of(module)
        except LookupError:
            unplaced.append(module)
    assert not unplaced, f"modules on no floor of FLOORS (add their package): {unplaced}"


def test_no_import_points_up(project):
    graph, lines, _ = project
    assert upward_arrows(graph, lines) == []


def test_no_import_cycle(project):
    graph, _, _ = project
    assert cycles(graph) == []


def test_ftc_core_imports_no_ros(project):
    _, _, ros = project
    assert ros == [], "ftc_core is the ROS-free package: " + "; ".join(ros)


def test_the_check_sees_a_cycle_and_an_upward_arrow(tmp_path):
    """The checker itself, on a small tree with one of each (so the tests above can fail)."""
    package = tmp_path / "ftc_core" / "ftc_core"
    for folder, text in {"graph": "from ftc_core.cli import tool\n",       # graph -> cli: up
                         "cli": "",
                         "scheme": ""}.items():
        (package / folder).mkdir(parents=True)
        (package / folder / "__init__.py").write_text("")
        (package / folder / ("topics.py" if folder == "graph" else "tool.py")).write_text(text)
    (package / "__init__.py").write_text("")
    (package / "scheme" / "a.py").write_text("def f():\n    from . import b\n")          # a lazy, relative import
    (package / "scheme" / "b.py").write_text("from ftc_core.scheme.a import f\nimport rclpy\n")
    graph, lines, ros = dependency_graph(tmp_path)
    assert upward_arrows(graph, lines) == [
        "ftc_core.graph.topics:1 -> ftc_core.cli.tool (ftc_core.graph on floor 1, ftc_core.cli on floor 5)"]
    assert cycles(graph) == [["ftc_core.scheme.a", "ftc_core.scheme.b"]]
    assert ros == ["ftc_core.scheme.b:2 -> rclpy"]
