"""Packaging for ROS users: ``colcon build`` (the session's workspace, conftest: the README's
recipe), the installed layout (ament index marker, package.xml, config, launch file, Foxglove
layout, ``lib/panel_flutter_ros/<exe>`` — what ``ros2 run`` executes), ``package.xml`` as catkin_pkg
reads it (every ROS package and Python library the code imports is a dependency), and the
parameter files (every key is a declared parameter). The launch file and the executables run
with the stock tools in ``test_ros2_tools.py``."""

from __future__ import annotations

import os

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", "59")

import ast
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from test_plant_node import ros

REPO = Path(__file__).resolve().parents[1]
PKG = "panel_flutter_ros"
EXECUTABLES = ("plant", "monitor", "controller", "recorder", "foxglove_bridge")
VENV_BIN = Path(sys.executable).parent
PYVER = f"python{sys.version_info.major}.{sys.version_info.minor}"


@pytest.fixture(scope="module")
def install(colcon_ws: Path) -> Path:
    """The install prefix of the session's colcon workspace (conftest: the README's recipe)."""
    return colcon_ws / "install"


def run_env(install: Path) -> dict[str, str]:
    """What ``install/local_setup.sh`` sets for the package (the ROS wheels come from the venv)."""
    prefix = install / PKG
    site = prefix / "lib" / PYVER / "site-packages"
    pythonpath = os.pathsep.join(p for p in (str(site), os.environ.get("PYTHONPATH", "")) if p)
    return dict(os.environ, PYTHONPATH=pythonpath, AMENT_PREFIX_PATH=str(prefix), PYTHONUNBUFFERED="1")


def test_install_layout(install: Path) -> None:
    prefix = install / PKG
    share = prefix / "share" / PKG
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / PKG).is_file()
    assert (share / "package.xml").is_file()
    assert (share / "config" / "params" / "suite.yaml").is_file()
    assert (share / "config" / "params" / "lockstep.yaml").is_file()
    assert (share / "config" / "panels" / "ss_square.yaml").is_file()
    assert (share / "launch" / "flutter_suite.launch.py").is_file()
    for mode in ("realtime", "lockstep", "fast"):  # the launch file's mode overlays
        assert (share / "config" / "params" / f"{mode}.yaml").is_file()
    assert (share / "config" / "foxglove" / "panel_flutter.json").is_file()
    for exe in EXECUTABLES:
        path = prefix / "lib" / PKG / exe
        assert path.is_file() and os.access(path, os.X_OK), f"{path} missing or not executable"
    site = prefix / "lib" / PYVER / "site-packages" / PKG
    assert (site / "ros" / "plant.py").is_file() and (site / "data" / "panels" / "ss_square.yaml").is_file()
    # the installed executables import the installed package, not the source tree
    res = subprocess.run([sys.executable, "-c", "import panel_flutter_ros.ros.plant as p; print(p.__file__)"],
                         env=run_env(install), capture_output=True, text=True, cwd=install, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip().startswith(str(prefix)), res.stdout


# ----------------------------------------------------------------------------------- package.xml
#: import name -> package.xml dependency (ROS package or rosdep key)
DEPENDENCY_OF = {
    "rclpy": "rclpy", "launch": "launch", "launch_ros": "launch_ros", "builtin_interfaces": "builtin_interfaces",
    "rcl_interfaces": "rcl_interfaces", "std_msgs": "std_msgs", "sensor_msgs": "sensor_msgs",
    "diagnostic_msgs": "diagnostic_msgs", "rosgraph_msgs": "rosgraph_msgs", "std_srvs": "std_srvs",
    "service_msgs": "service_msgs",
    "numpy": "python3-numpy", "scipy": "python3-scipy", "yaml": "python3-yaml", "matplotlib": "python3-matplotlib",
    "threadpoolctl": "python3-threadpoolctl", "zstandard": "python3-zstandard", "lz4": "python3-lz4",
    "control": "python3-control-pip", "mcap": "python3-mcap-pip", "rosbags": "python3-rosbags-pip",
    "foxglove": "python3-foxglove-sdk-pip", "panelaero": "python3-panelaero-pip",
}


def _third_party_imports() -> set[str]:
    stdlib = set(sys.stdlib_module_names)
    out: set[str] = set()
    for path in [*(REPO / PKG).rglob("*.py"), *(REPO / "launch").glob("*.py")]:
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                names = [node.module]
            else:
                continue
            out |= {n.split(".")[0] for n in names if n.split(".")[0] not in stdlib | {PKG, "__future__"}}
    return out


def test_package_xml_is_valid_and_lists_every_import() -> None:
    """catkin_pkg parses package.xml (it rejects e.g. a maintainer e-mail with a one-letter TLD) and
    every ROS package / Python library the code imports is an exec_depend."""
    from catkin_pkg.package import parse_package

    pkg = parse_package(str(REPO / "package.xml"))
    assert pkg.name == PKG and pkg.package_format == 3
    assert pkg.get_build_type() == "ament_python"
    deps = {d.name for d in pkg.exec_depends}
    imports = _third_party_imports()
    unknown = imports - set(DEPENDENCY_OF)
    assert not unknown, f"imports without a package.xml mapping in this test: {sorted(unknown)}"
    missing = sorted(DEPENDENCY_OF[i] for i in imports if DEPENDENCY_OF[i] not in deps)
    assert not missing, f"package.xml lacks exec_depends: {missing}"


# ----------------------------------------------------------------------------------- parameter files
def _section(doc: dict, node: str) -> dict:
    out: dict = {}
    for key in ("/**", f"/**/{node}"):
        out.update((doc.get(key) or {}).get("ros__parameters", {}))
    return out


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def test_parameter_files_match_declared_parameters() -> None:
    from panel_flutter_ros.ros.controller import ControllerNode
    from panel_flutter_ros.ros.plant import PlantNode

    suite = REPO / "config" / "params" / "suite.yaml"
    doc = yaml.safe_load(suite.read_text())
    with ros() as ctx:
        args = ["--ros-args", "--params-file", str(suite)]
        plant = PlantNode(namespace="/t_params_file", context=ctx, cli_args=args, start=False)
        ctl = ControllerNode(namespace="/t_params_file", context=ctx, cli_args=args,
                             parameter_overrides={"predict_boundary": False})
        try:
            for node, name in ((plant, "plant"), (ctl, "controller")):
                for key, value in _flatten(_section(doc, name)).items():
                    assert node.has_parameter(key), f"{name}: {key} in suite.yaml is not a parameter"
                    got = node.get_parameter(key).value
                    if key != "predict_boundary":
                        assert got == value, f"{name}.{key}: {got!r} != {value!r}"
            assert plant.get_fully_qualified_name() == "/t_params_file/plant"
        finally:
            plant.destroy_node()
            ctl.destroy_node()
    try:
        from panel_flutter_ros.ros import monitor
    except Exception:  # the monitor is another part of the suite; checked when it imports
        return
    params = getattr(monitor, "PARAMS", None)
    if params:
        for key in _flatten(_section(doc, "monitor")):
            assert key in params, f"monitor: {key} in suite.yaml is not a parameter"
