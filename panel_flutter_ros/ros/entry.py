"""Console-script entry points of the nodes, with SIGINT/SIGTERM handled from the first instruction.

A console script imports its module before it runs ``main``; the node modules pull in numpy,
scipy and rclpy (about a second), and a Ctrl-C in that second used to end in a
``KeyboardInterrupt`` traceback and exit code -2 (or, interrupting rclpy's C-extension import,
in an ImportError or a process that never exits). These entry points are light: they install
the shutdown handlers first and *defer* a signal that arrives during the import (the import
finishes, then the process exits 0), then run the node module's ``main``.

:func:`install_shutdown_signals` makes the *first* SIGINT or SIGTERM raise KeyboardInterrupt in
the main thread (rclpy's own handlers, installed later by ``rclpy.init``, chain to it: they
also shut the context down so a blocked ``spin`` wakes). Start-up work (model building, LQR
design, boundary searches) is plain Python between numpy calls, so it ends within one numpy
call of the signal. Later signals are ignored: ``ros2 launch`` sends SIGINT again (the terminal
signals the process group, then launch signals each child), and the clean-up must finish
instead of dying with a second traceback.
"""

from __future__ import annotations

import importlib
import signal
import sys
import threading
from collections.abc import Callable
from typing import Any

__all__ = ["NODE_MODULES", "controller", "foxglove_bridge", "ignore_further_signals", "install_shutdown_signals",
           "monitor", "plant", "plant_controller", "recorder", "shutdown_requested"]

#: console script -> the module whose ``main`` runs it
NODE_MODULES = {name: f"panel_flutter_ros.ros.{name}"
                for name in ("plant", "monitor", "controller", "plant_controller", "recorder", "foxglove_bridge")}

_received: list[int] = []  # signals received
_state = {"installed": False, "armed": False, "raised": False}


def _on_signal(signum: int, frame: Any) -> None:
    _received.append(signum)
    if _state["armed"] and not _state["raised"]:
        _state["raised"] = True
        raise KeyboardInterrupt(f"signal {signal.Signals(signum).name}")


def install_shutdown_signals(*, armed: bool = True) -> bool:
    """SIGINT/SIGTERM -> KeyboardInterrupt once (main thread only; idempotent). True if installed.

    ``armed=False`` only records signals (:func:`shutdown_requested`) until a later call arms
    the handler; arming after a signal arrived raises KeyboardInterrupt at once.
    """
    if threading.current_thread() is not threading.main_thread():
        return False
    if not _state["installed"]:
        for s in (signal.SIGINT, signal.SIGTERM):
            signal.signal(s, _on_signal)
        _state["installed"] = True
    if armed and not _state["armed"]:
        _state["armed"] = True
        if _received and not _state["raised"]:
            _state["raised"] = True
            raise KeyboardInterrupt("signal received before start-up")
    return True


def ignore_further_signals() -> None:
    """From here to the process exit SIGINT/SIGTERM are ignored (main thread only). Python's
    finalization restores the default action of every signal it handled — a second Ctrl-C then
    killed the process (exit -2) while it was already exiting cleanly; an ignored signal stays so."""
    _state["raised"] = True
    if threading.current_thread() is threading.main_thread():
        for s in (signal.SIGINT, signal.SIGTERM):
            signal.signal(s, signal.SIG_IGN)


def shutdown_requested() -> bool:
    """A SIGINT/SIGTERM arrived (through :func:`install_shutdown_signals`)."""
    return bool(_received)


def _run(module: str, argv: list[str] | None = None) -> int:
    install_shutdown_signals(armed=False)
    try:
        main: Callable[..., int] = importlib.import_module(module).main
        if _received:
            return 0  # asked to stop while importing
        return int(main(argv) or 0)
    except KeyboardInterrupt:
        return 0
    finally:
        ignore_further_signals()


def plant(argv: list[str] | None = None) -> int:
    """``plant`` console script."""
    return _run(NODE_MODULES["plant"], argv)


def monitor(argv: list[str] | None = None) -> int:
    """``monitor`` console script."""
    return _run(NODE_MODULES["monitor"], argv)


def controller(argv: list[str] | None = None) -> int:
    """``controller`` console script."""
    return _run(NODE_MODULES["controller"], argv)


def plant_controller(argv: list[str] | None = None) -> int:
    """``plant_controller`` console script (plant and controller in one process)."""
    return _run(NODE_MODULES["plant_controller"], argv)


def recorder(argv: list[str] | None = None) -> int:
    """``recorder`` console script."""
    return _run(NODE_MODULES["recorder"], argv)


def foxglove_bridge(argv: list[str] | None = None) -> int:
    """``foxglove_bridge`` console script."""
    return _run(NODE_MODULES["foxglove_bridge"], argv)


if __name__ == "__main__":  # python -m panel_flutter_ros.ros.entry NODE [ROS args]
    name = sys.argv[1] if len(sys.argv) > 1 else ""
    if name not in NODE_MODULES:
        print(f"usage: python -m panel_flutter_ros.ros.entry {{{','.join(NODE_MODULES)}}} [--ros-args ...]",
              file=sys.stderr)
        raise SystemExit(2)
    raise SystemExit(_run(NODE_MODULES[name], [name, *sys.argv[2:]]))
