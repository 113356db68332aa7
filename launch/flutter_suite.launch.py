"""Start the panel_flutter_ros suite: plant, monitor, controller (and optionally the recorder).

    ros2 launch panel_flutter_ros flutter_suite.launch.py
    ros2 launch panel_flutter_ros flutter_suite.launch.py mode:=lockstep
    ros2 launch panel_flutter_ros flutter_suite.launch.py namespace:=wing2 record:=true
    ros2 launch panel_flutter_ros flutter_suite.launch.py params_file:=suite.yaml,my_panel.yaml

Arguments (``ros2 launch panel_flutter_ros flutter_suite.launch.py --show-args``):
  mode           realtime (default): the plant paced to the wall clock, every stamp ROS time, no clock;
                 lockstep: as fast as possible, the plant waits for the controller's answer to every
                 state (deterministic), everything on the suite's simulated clock;
                 fast: as fast as possible without waiting (open-loop studies), simulated clock.
  params_file    comma-separated ROS parameter files, loaded in order (default: the installed
                 config/params/suite.yaml); the mode's overlay (config/params/<mode>.yaml) comes after
                 them and fixes the time base
  namespace      namespace of all nodes (default panel: /panel/plant, /panel/state, ...)
  clock_topic    where the suite's simulated clock goes (default clock = <namespace>/clock, so two
                 suites never share one; /clock for tools that read the global clock)
  use_sim_time   '' (default: false in realtime, true otherwise); true in realtime runs the plant
                 on sim-time stamps paced to the wall clock and the other nodes on its clock
  record         true: also start the MCAP recorder (bags under its output_dir)
  controller     false: do not start the controller (not with mode lockstep: the plant would wait)
  deployment     combined (default): plant and controller in one process (executable
                 plant_controller), the loop closed in-process: every command meets its slot one
                 state period after its state whatever the load (README "Real time"); separate: each
                 in its own process over DDS (latency p50 2.4 ms / p99 11 ms under load: no design then
                 raises this panel's boundary above the open loop's, docs/control_study.md section 11)
  log_level      ROS log level of the nodes (info)
  sigterm_timeout  seconds a node has to exit after Ctrl-C before launch escalates to SIGTERM (15)

One time base per run, never mixed: realtime -> ROS time everywhere (plant time_base ros);
lockstep / fast (or realtime with use_sim_time:=true) -> the plant's simulation time everywhere,
its clock on clock_topic and use_sim_time on the other nodes.

Each process runs in its SROS2 enclave /panel_flutter_ros/<executable> (config/sros2/policy.xml;
plant_controller: one enclave for both nodes): with ROS_SECURITY_KEYSTORE, ROS_SECURITY_ENABLE=true
and ROS_SECURITY_STRATEGY=Enforce on a ROS 2 installation whose DDS has security, the middleware
enforces who may publish what (docs/safety.md). Protections (command_timeout, divergence_limit,
lambda_max, thresholds ...) are read-only at run time: set them here, in the params_file.
"""

from launch import LaunchDescription  # noqa: I001 (launch/ in the repository is not this package)
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

PACKAGE = "panel_flutter_ros"
MODES = ("realtime", "lockstep", "fast")
DEPLOYMENTS = ("combined", "separate")
TRUE, FALSE = ("true", "1", "yes", "on"), ("false", "0", "no", "off", "")


class SuiteArgumentError(ValueError):
    """A launch argument that cannot start the suite (the message names it)."""


def _flag(context, name: str) -> bool | None:
    """A true/false launch argument (None when empty)."""
    text = LaunchConfiguration(name).perform(context).strip().lower()
    if text in TRUE:
        return True
    if text in FALSE:
        return None if text == "" else False
    raise SuiteArgumentError(f"launch argument {name}:={text!r}: expected true or false")


def _suite(context, *args, **kwargs) -> list[Node]:
    share = FindPackageShare(PACKAGE).perform(context)
    mode = LaunchConfiguration("mode").perform(context).strip()
    if mode not in MODES:
        raise SuiteArgumentError(f"launch argument mode:={mode!r}: expected one of {', '.join(MODES)}")
    files = [f.strip() for f in LaunchConfiguration("params_file").perform(context).split(",") if f.strip()]
    if not files:
        files = [f"{share}/config/params/suite.yaml"]
    overlay = f"{share}/config/params/{mode}.yaml"
    use_sim_time = _flag(context, "use_sim_time")
    if use_sim_time is None:
        use_sim_time = mode != "realtime"
    if not use_sim_time and mode != "realtime":
        raise SuiteArgumentError(f"mode:={mode} runs on the simulated clock: use_sim_time must be true (or empty)")
    with_controller = bool(_flag(context, "controller"))
    deployment = LaunchConfiguration("deployment").perform(context).strip()
    if deployment not in DEPLOYMENTS:
        raise SuiteArgumentError(f"launch argument deployment:={deployment!r}: expected one of "
                                 f"{', '.join(DEPLOYMENTS)}")
    if mode == "lockstep" and not with_controller:
        raise SuiteArgumentError("mode:=lockstep needs the controller: the plant waits for its answer to every state")
    namespace = LaunchConfiguration("namespace").perform(context)
    clock_topic = LaunchConfiguration("clock_topic").perform(context).strip() or "clock"
    log_level = LaunchConfiguration("log_level").perform(context)
    remappings = [("/clock", clock_topic)]  # relative: <namespace>/clock, one clock per suite

    def node(executable: str, time_params: dict | str, name: str | None = "") -> Node:
        return Node(
            package=PACKAGE,
            executable=executable,
            name=executable if name == "" else name,
            namespace=namespace,
            parameters=[*files, overlay, time_params],
            remappings=remappings,
            # SROS2 enclave (config/sros2/policy.xml); ignored unless ROS_SECURITY_ENABLE=true
            arguments=["--ros-args", "--log-level", log_level, "--enclave", f"/{PACKAGE}/{executable}"],
            output="screen",
            emulate_tty=True,
        )

    followers = {"use_sim_time": use_sim_time}
    # the plant owns the simulated clock; its stamps follow the mode
    plant_time = {"use_sim_time": False, "time_base": "sim" if use_sim_time else "ros"}
    if with_controller and deployment == "combined":
        # two nodes in one process keep their own names; their time parameters differ, so per node in a file
        import tempfile

        import yaml

        sections = {"/**/plant": {"ros__parameters": plant_time},
                    "/**/controller": {"ros__parameters": followers}}
        with tempfile.NamedTemporaryFile("w", prefix="panel_flutter_time_", suffix=".yaml", delete=False) as f:
            yaml.safe_dump(sections, f)
        nodes = [node("plant_controller", f.name, name=None)]
    else:
        nodes = [node("plant", plant_time)]
        if with_controller:
            nodes.append(node("controller", followers))
    nodes.append(node("monitor", followers))
    if _flag(context, "record"):
        nodes.append(node("recorder", followers))
    return nodes


def generate_launch_description() -> LaunchDescription:
    default_params = [FindPackageShare(PACKAGE), "/config/params/suite.yaml"]
    arguments = [
        DeclareLaunchArgument("mode", default_value="realtime", choices=list(MODES),
                              description="realtime (ROS time) | lockstep (deterministic, sim time) | fast (sim time)"),
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="comma-separated ROS parameter files for all nodes, loaded in order"),
        DeclareLaunchArgument("namespace", default_value="panel", description="namespace of the suite's nodes"),
        DeclareLaunchArgument("clock_topic", default_value="clock",
                              description="topic of the suite's simulated clock (relative: in the namespace)"),
        DeclareLaunchArgument("use_sim_time", default_value="",
                              description="'' = from the mode; true in realtime: sim-time stamps paced to the wall"),
        DeclareLaunchArgument("record", default_value="false", description="also start the MCAP recorder"),
        DeclareLaunchArgument("controller", default_value="true", description="start the LQR controller"),
        DeclareLaunchArgument("deployment", default_value="combined", choices=list(DEPLOYMENTS),
                              description="combined: plant and controller in one process, the loop closed "
                                          "in-process; separate: each in its own process"),
        DeclareLaunchArgument("log_level", default_value="info", description="ROS log level"),
        # launch's grace period between SIGINT and SIGTERM (default 5 s): a node may be in the middle of a
        # boundary computation of a few seconds on a loaded machine when Ctrl-C comes
        DeclareLaunchArgument("sigterm_timeout", default_value="15",
                              description="seconds a node has to exit after Ctrl-C before launch sends SIGTERM"),
    ]
    return LaunchDescription([*arguments, OpaqueFunction(function=_suite)])
