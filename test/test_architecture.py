"""The architecture contract: imports point one way, and only the ROS layer imports ROS.

Layers, bottom to top (a module may import its own package and lower layers only)::

    0 config, settings, interfaces   1 aero   2 model   3 analysis   4 control
    5 sim | monitoring (siblings: neither imports the other)   6 suite (both, offline)   7 bag   8 ros   9 cli

ROS client libraries and message packages (rclpy, std_msgs, launch ...) are imported only under
``panel_flutter_ros/ros``; the CLI reaches ROS through that package. The check parses every
module (AST: also imports inside functions) — it fails when a rule is broken, as the tests at the
end show on synthetic sources.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "panel_flutter_ros"

RANK = {"config": 0, "settings": 0, "interfaces": 0, "aero": 1, "model": 2, "analysis": 3, "control": 4, "sim": 5,
        "monitoring": 5, "suite": 6, "bag": 7, "ros": 8, "cli": 9}
ROS_MODULES = {"rclpy", "launch", "launch_ros", "std_msgs", "sensor_msgs", "diagnostic_msgs", "rosgraph_msgs",
               "std_srvs", "rcl_interfaces", "builtin_interfaces", "geometry_msgs", "visualization_msgs",
               "ament_index_python", "ros2cli"}


def _layer_of(module: str) -> str | None:
    """``panel_flutter_ros.model.panel`` -> ``model``; the package root itself -> None."""
    parts = module.split(".")
    if parts[0] != "panel_flutter_ros" or len(parts) < 2:
        return None
    return parts[1]


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports_of(source: str, module: str, is_package: bool) -> list[tuple[int, str]]:
    """(line, absolute module) of every import in ``source`` (relative imports resolved)."""
    out = []
    pkg = module if is_package else module.rsplit(".", 1)[0]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if node.module is None and node.level:  # from . import x, y
                out += [(node.lineno, f"{target}.{a.name}") for a in node.names]
            else:
                out.append((node.lineno, target))
    return out


def violations(source: str, module: str, is_package: bool = False) -> list[str]:
    """Rule breaks of one module's imports."""
    me = _layer_of(module)
    out = []
    for line, target in imports_of(source, module, is_package):
        top = target.split(".")[0]
        if top in ROS_MODULES and me != "ros":
            out.append(f"{module}:{line} imports {target} (only panel_flutter_ros.ros may import ROS)")
        layer = _layer_of(target)
        if me is None or layer is None or layer == me:
            continue
        if layer not in RANK:
            out.append(f"{module}:{line} imports {target}: unknown layer {layer!r} (add it to the contract)")
        elif me not in RANK:
            out.append(f"{module}:{line}: module in unknown layer {me!r}")
        elif RANK[layer] >= RANK[me]:
            out.append(f"{module}:{line} ({me}, layer {RANK[me]}) imports {target} ({layer}, layer {RANK[layer]})")
    return out


def test_every_module_follows_the_layer_rules():
    found = []
    for path in sorted(PKG.rglob("*.py")):
        module = _module_name(path)
        found += violations(path.read_text(encoding="utf-8"), module, path.name == "__init__.py")
    assert not found, "architecture violations:\n" + "\n".join(found)


def test_every_folder_is_a_known_layer():
    folders = {p.name for p in PKG.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    modules = {p.stem for p in PKG.glob("*.py") if p.stem != "__init__"}
    assert folders | modules <= set(RANK) | {"data"}, sorted((folders | modules) - set(RANK))


@pytest.mark.parametrize("module, source, words", [
    ("panel_flutter_ros.model.panel", "from ..control import design_lqr\n", "imports panel_flutter_ros.control"),
    ("panel_flutter_ros.analysis.flutter", "def f():\n    import rclpy\n", "only panel_flutter_ros.ros"),
    ("panel_flutter_ros.config", "from .model.elements import ELEMENTS\n", "imports panel_flutter_ros.model"),
    ("panel_flutter_ros.sim.plant", "from ..monitoring import pipeline\n", "imports panel_flutter_ros.monitoring"),
    ("panel_flutter_ros.cli.record", "from std_msgs.msg import String\n", "only panel_flutter_ros.ros"),
    ("panel_flutter_ros.bag.suite", "from panel_flutter_ros.ros import qos\n", "imports panel_flutter_ros.ros"),
])
def test_the_contract_fails_when_a_rule_is_broken(module, source, words):
    found = violations(source, module)
    assert found and words in found[0], found


def test_allowed_imports_pass():
    assert violations("from ..model.panel import PanelModel\nimport numpy\n", "panel_flutter_ros.control.lqr") == []
    assert violations("from . import topics\n", "panel_flutter_ros.interfaces", is_package=True) == []
    assert violations("import rclpy\nfrom ..monitoring.pipeline import MonitorPipeline\n",
                      "panel_flutter_ros.ros.monitor") == []
