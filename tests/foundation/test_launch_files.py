"""The launch files (full installs with `launch_ros`) start the same nodes as the graph YAML files.

`launch` has no wheel here, so the launch files are checked statically: every (package, executable)
they name is read from their syntax tree, compared with the YAML graph they mirror, and resolved
through the ament index as `ros2 run` would.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import yaml
from harness import resolve_executable

BRINGUP = Path(__file__).resolve().parents[2] / "src" / "tensegrity_bringup"


def _str(node: ast.AST) -> str | None:
    return node.value if isinstance(node, ast.Constant) and isinstance(node.value, str) else None


def launched_nodes(path: Path) -> set[tuple[str, str]]:
    """(package, executable) of every node a launch file starts."""
    found: set[tuple[str, str]] = set()
    for n in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(n, ast.Call):
            name = n.func.id if isinstance(n.func, ast.Name) else None
            kw = {k.arg: _str(k.value) for k in n.keywords}
            if name == "Node" and kw.get("package") and kw.get("executable"):
                found.add((str(kw["package"]), str(kw["executable"])))
            elif name == "node" and len(n.args) >= 2 and _str(n.args[0]) and _str(n.args[1]):
                found.add((str(_str(n.args[0])), str(_str(n.args[1]))))
        elif isinstance(n, ast.Tuple) and len(n.elts) == 2 and all(_str(e) for e in n.elts):
            pkg, exe = (str(_str(e)) for e in n.elts)
            if pkg.startswith(("tensegrity_", "mocap_")):
                found.add((pkg, exe))
    return found


@pytest.mark.parametrize(("launch", "graph"), [
    ("sim_lab.launch.py", "sim_graph.yaml"), ("lab.launch.py", "lab_graph.yaml"),
    ("navigate.launch.py", "nav_graph.yaml")])  # fmt: skip
def test_launch_file_mirrors_its_graph_yaml(launch: str, graph: str) -> None:
    spec = yaml.safe_load((BRINGUP / "config" / graph).read_text())
    expected = {(n["package"], n["executable"]) for n in spec["nodes"]}
    started = launched_nodes(BRINGUP / "launch" / launch)
    assert started == expected
    for package, executable in started:
        assert resolve_executable(package, executable).exists()
