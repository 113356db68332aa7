"""Process plumbing for the nodes: the entry point with clean shutdown, executors, a background worker."""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from ..analysis.search import SearchError
from ..config import ConfigError
from ..settings import SettingsError
from .authority import needs_message_info, set_attribution
from .entry import ignore_further_signals, install_shutdown_signals, shutdown_requested
from .params import ParameterError

__all__ = ["BackgroundWorker", "StartupError", "log_startup", "log_startup_error", "make_executor", "run_node",
           "spin"]

#: errors that mean "this configuration cannot run" (one line on /rosout and stderr, exit code 2): bad
#: settings or panel files, and panels no boundary search can handle (e.g. unrestrained)
StartupError = (ConfigError, ParameterError, SettingsError, SearchError)
#: [s] a node that failed to start keeps its /rosout writer this long at most, so that a /rosout
#: reader (rqt_console, ``ros2 topic echo /rosout``) matches it and gets the FATAL message
ROSOUT_LINGER_S = 3.0
_LOGGED = "_panel_flutter_logged"
_linger = {"s": 0.0}  # run_node (a node's own process) sets it; nodes built in-process do not wait


def log_startup_error(node: Node, exc: BaseException) -> None:
    """Log why ``node`` cannot start (FATAL, so it reaches ``/rosout`` and stderr) before it is destroyed.

    ``/rosout`` is transient-local: a reader that matches the node's writer while it still exists
    receives the message. A new participant is discovered within a fraction of a second on
    loopback, so this waits until the graph shows a ``/rosout`` reader that is not this node's own
    (then a little longer for the delivery), or :data:`ROSOUT_LINGER_S` without one — only in a
    node's own process (:func:`run_node`), not when a program builds nodes in-process.
    """
    node.get_logger().fatal(f"cannot start: {exc}")
    try:
        setattr(exc, _LOGGED, True)
    except AttributeError:  # pragma: no cover - exceptions without a __dict__
        pass
    deadline = time.monotonic() + _linger["s"]
    try:
        while time.monotonic() < deadline and node.context.ok():
            if node.count_subscribers("/rosout") > 0:
                time.sleep(0.5)
                return
            time.sleep(0.05)
    except Exception:  # context shut down (Ctrl-C during start-up): nothing to wait for
        return


def log_startup(node: Node, panel: Any) -> None:
    """One line before the (possibly long) model building and design: what is being built."""
    mesh = panel["mesh"] or "from the panel file"
    node.get_logger().info(f"starting: building the model of panel {panel['panel']} (mesh {mesh})")


def make_executor(kind: str = "single", context: Any = None) -> Any:
    """``single`` (SingleThreadedExecutor, the nodes' default), ``events`` (rclpy's EventsExecutor:
    fastest when several nodes share a process) or ``multi`` (MultiThreadedExecutor)."""
    if kind == "events":
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:  # older rclpy
            return SingleThreadedExecutor(context=context)
        return EventsExecutor(context=context)
    if kind == "multi":
        from rclpy.executors import MultiThreadedExecutor

        return MultiThreadedExecutor(context=context)
    if kind != "single":
        raise ValueError(f"executor must be single, events or multi, got {kind!r}")
    return SingleThreadedExecutor(context=context)


class BackgroundWorker:
    """A daemon thread running submitted callables in order (slow computations off the executor).

    Unlike ``concurrent.futures.ThreadPoolExecutor`` its thread does not delay interpreter exit
    (a node stopped with SIGINT exits at once even while a long computation runs). Exceptions
    are passed to ``on_error`` (default: ignored).
    """

    def __init__(self, name: str = "worker", on_error: Callable[[BaseException], None] | None = None):
        import queue

        self._q: Any = queue.Queue()
        self._on_error = on_error
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> None:
        if not self._closed:
            self._q.put((fn, args, kwargs))

    def pending(self) -> int:
        return self._q.qsize()

    def _run(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            fn, args, kwargs = item
            try:
                fn(*args, **kwargs)
            except BaseException as exc:
                if self._on_error is not None:
                    try:
                        self._on_error(exc)
                    except Exception:
                        pass

    def shutdown(self, wait: float = 0.0) -> None:
        """Stop after the running item (queued items are dropped); wait up to ``wait`` seconds."""
        self._closed = True
        try:
            while True:
                self._q.get_nowait()
        except Exception:
            pass
        self._q.put(None)
        if wait > 0:
            self._thread.join(wait)



def spin(ex: Any) -> None:
    """Spin until the context shuts down (SIGINT/SIGTERM, ``rclpy.shutdown``).

    rclpy's EventsExecutor does not return from ``spin()`` when the signal handler shuts the
    context down (the process kept running after SIGINT, ``ros2 launch`` could not stop it), so
    it is spun in short ``spin_once`` slices that re-check the context.
    """
    if type(ex).__name__ != "EventsExecutor":
        ex.spin()
        return
    context = ex.context
    while context.ok():
        ex.spin_once(timeout_sec=0.1)
    raise ExternalShutdownException()


def _executor_for(kind: str, nodes: Sequence[Node], name: str) -> str:
    """``kind``, except ``events`` for nodes with publisher-checked inputs: rclpy's EventsExecutor cannot pass
    the ``MessageInfo`` a check needs (:func:`~panel_flutter_ros.ros.authority.needs_message_info`), so they
    run on the SingleThreadedExecutor (set the node's ``*_source`` parameters to ``'*'`` for the
    EventsExecutor, without the checks)."""
    if kind == "events" and any(needs_message_info(n) for n in nodes):
        nodes[0].get_logger().info(f"{name}: inputs checked by publisher: SingleThreadedExecutor (the "
                                   "EventsExecutor cannot pass message info)")
        return "single"
    return kind


def run_node(node_cls: Callable[[], Node | Sequence[Node]] | Sequence[Callable[[], Node]],
             args: Sequence[str] | None = None, *, description: str = "", executor: str = "single") -> int:
    """Console-script entry point of a node (or of several nodes sharing one process and executor: a
    list of node classes, or one factory returning a list of nodes): ``--help``, then spin until
    SIGINT/SIGTERM; the exit code.

    The ros2/demos pattern: ``rclpy.init`` installs the signal handlers that shut the context
    down, chained to :func:`~panel_flutter_ros.ros.entry.install_shutdown_signals` (the first
    SIGINT/SIGTERM raises KeyboardInterrupt, later ones are ignored), so Ctrl-C or SIGTERM — also
    during start-up: model building, design — ends spin or construction with KeyboardInterrupt /
    ExternalShutdownException: the normal way out, exit code 0, no traceback. An invalid
    configuration (:data:`StartupError`) is logged FATAL by the node's logger
    (:func:`log_startup_error`: it reaches ``/rosout`` and stderr) and exits with code 2.
    """
    classes = list(node_cls) if isinstance(node_cls, Sequence) else [node_cls]
    name = "+".join(getattr(c, "__name__", "node") for c in classes)
    argv = list(sys.argv if args is None else args)
    user = rclpy.utilities.remove_ros_args(argv)[1:]
    if any(a in ("-h", "--help") for a in user):
        parser = argparse.ArgumentParser(
            prog=argv[0].rsplit("/", 1)[-1] if argv else name, description=description,
            formatter_class=argparse.RawDescriptionHelpFormatter,
            epilog="ROS arguments: --ros-args -p name:=value, --params-file FILE, -r __ns:=/wing2, "
                   "--log-level debug. `ros2 param describe <node> <name>` explains each parameter.")
        parser.parse_args(user)
        return 0
    if user:
        print(f"error: unrecognized arguments: {' '.join(user)} (node options go after --ros-args)",
              file=sys.stderr)
        return 2
    install_shutdown_signals()  # before rclpy.init: its handlers chain to these (start-up is interruptible)
    _linger["s"] = ROSOUT_LINGER_S
    try:
        with rclpy.init(args=argv):
            nodes: list[Node] = []
            ex = None
            try:
                try:
                    # the EventsExecutor cannot pass message info: its nodes' inputs are checked per topic
                    set_attribution("topic" if executor == "events" else "message")
                    for cls in classes:
                        made = cls()
                        nodes.extend([made] if isinstance(made, Node) else made)
                    ex = make_executor(_executor_for(executor, nodes, name))
                    for node in nodes:
                        ex.add_node(node)
                    spin(ex)
                finally:
                    for node in reversed(nodes):
                        if ex is not None:
                            ex.remove_node(node)
                        node.destroy_node()
            except (KeyboardInterrupt, ExternalShutdownException):
                return 0
            except StartupError as exc:
                if shutdown_requested():
                    return 0  # a signal shut the context down under the start-up (e.g. declaring parameters)
                if not getattr(exc, _LOGGED, False):  # raised before the node could log it
                    print(f"[{name}] error: {exc}", file=sys.stderr)
                return 2
            except Exception:
                if rclpy.ok():  # checked before the with-block shuts the context down
                    raise
                return 0  # the context was shut down under a callback (signal during take/publish)
    except KeyboardInterrupt:  # during the shutdown itself
        return 0
    finally:
        ignore_further_signals()
        set_attribution("message")
    return 0
