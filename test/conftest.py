"""Shared test setup: loopback-only DDS with a per-run domain, the ``slow`` marker, and one colcon
build of the package per session (the README's recipe) for the tests that run it as a ROS package."""

import os

# Before numpy loads (test modules import it before the package could set this): the
# matrices are small and several processes share two cores, where threaded BLAS is 10x slower.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

# DDS must never leave loopback; a per-run domain keeps concurrent runs apart.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(20 + os.getpid() % 200))
os.environ.setdefault("MPLBACKEND", "Agg")

REPO = Path(__file__).resolve().parents[1]
#: the venv running the tests (it holds the ROS wheels and, with ../shared/ros2-tools, the stock tools)
VENV = Path(sys.prefix)
#: the README's build recipe ("Using the suite from ROS"), run as written with HOME a temporary folder
BUILD_RECIPE = """\
source {venv}/bin/activate
mkdir -p ~/ws/src && ln -s {repo} ~/ws/src/panel_flutter_ros
cd ~/ws && colcon build
"""


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "slow: long-running; excluded from `make test` (run with -m slow)")
    config.addinivalue_line("markers", "ros2cli: drives the suite with the stock ros2 commands from a colcon "
                                       "workspace; `make test-ros2` (and .ci/run) runs them")


@pytest.fixture(scope="session")
def colcon_ws(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A colcon workspace with the package built as the README says (one build per test session):
    its root, ``install/`` inside. Skips when colcon is not installed."""
    if not (VENV / "bin" / "colcon").exists() and shutil.which("colcon") is None:
        pytest.skip("colcon is not installed in this environment (pip install '.[build]')")
    home = tmp_path_factory.mktemp("home")
    env = dict(os.environ, HOME=str(home), PYTHONDONTWRITEBYTECODE="1", COLCON_HOME=str(home / ".colcon"))
    script = BUILD_RECIPE.format(venv=VENV, repo=REPO)
    res = subprocess.run(["bash", "-e", "-c", script], env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, f"colcon build failed:\n{res.stdout[-4000:]}\n{res.stderr[-4000:]}"
    return home / "ws"
