"""ament_python package panel_flutter_ros (also pip-installable)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "panel_flutter_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "bench"]),
    package_data={PACKAGE: ["data/*.yaml", "data/panels/*.yaml", "data/params/*.yaml", "data/sensors/*.yaml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config/panels", glob("config/panels/*.yaml")),
        (f"share/{PACKAGE}/config/params", glob("config/params/*.yaml")),
        (f"share/{PACKAGE}/config/sros2", glob("config/sros2/*.xml")),
        (f"share/{PACKAGE}/config/sensors", glob("config/sensors/*.yaml")),
        (f"share/{PACKAGE}/config/foxglove", glob("config/foxglove/*.json")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
    ],
    python_requires=">=3.10",
    # panelaero: DLR's VLM/DLM influence coefficients (doublet-lattice flutter of lifting plates)
    install_requires=["numpy>=1.24", "scipy>=1.10", "pyyaml>=6", "matplotlib>=3.6", "control>=0.10", "mcap>=1.1",
                      "rosbags>=0.10", "threadpoolctl>=3", "panelaero>=2024.1"],
    extras_require={
        "ros": [
            "ros-rclpy",
            "ros-std-msgs",
            "ros-sensor-msgs",
            "ros-diagnostic-msgs",
            "ros-rosgraph-msgs",
            "ros-std-srvs",
            "ros-service-msgs",  # service introspection events (ros/authority.py: callers logged)
            "ros-rmw-fastrtps-cpp",
        ],
        "test": ["pytest>=7", "pytest-timeout>=2", "ruff", "slycot", "websockets>=12", "protobuf>=4"],
        # live view and bag conversion for the Foxglove app (panel-flutter foxglove, foxglove_bridge)
        "foxglove": ["foxglove-sdk>=0.30"],
        "build": ["colcon-core", "colcon-ros", "colcon-python-setup-py", "ros-ament-package"],
        # independent identification libraries compared in bench/identification.py (`make bench`)
        "bench": ["pydmd>=2025.8", "pyema>=0.31", "koma-python>=1.3"],
    },
    zip_safe=True,
    maintainer="panel_flutter_ros developers",
    maintainer_email="maintainers@panel-flutter-ros.org",
    description="Real-time panel-flutter monitoring and suppression: FE aeroelastic panel, "
    "eigenvector-orientation monitor, LQR piezo controller, MCAP recording.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "panel-flutter = panel_flutter_ros.cli.main:main",
            "plant = panel_flutter_ros.ros.entry:plant",
            "monitor = panel_flutter_ros.ros.entry:monitor",
            "controller = panel_flutter_ros.ros.entry:controller",
            "plant_controller = panel_flutter_ros.ros.entry:plant_controller",
            "recorder = panel_flutter_ros.ros.entry:recorder",
            "foxglove_bridge = panel_flutter_ros.ros.entry:foxglove_bridge",
        ],
    },
)
