"""``panel-flutter``: the suite's command line for people with or without a ROS install."""

from __future__ import annotations

import argparse
import importlib
import sys

from ..config import ConfigError

# subcommand -> module implementing add_parser(subparsers) and run(args) -> int
SUBCOMMANDS = {
    "analyze": "panel_flutter_ros.cli.analyze",
    "control-study": "panel_flutter_ros.cli.control_study",
    "reproduce-paper": "panel_flutter_ros.cli.reproduce_paper",
    "demo": "panel_flutter_ros.cli.demo",
    "record": "panel_flutter_ros.cli.record",
    "replay": "panel_flutter_ros.cli.replay",
    "evaluate": "panel_flutter_ros.cli.evaluate",
    "dashboard": "panel_flutter_ros.cli.dashboard",
    "foxglove": "panel_flutter_ros.cli.foxglove",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="panel-flutter", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in SUBCOMMANDS.values():
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name and exc.name.startswith("panel_flutter_ros"):
                continue  # subcommand not part of this build
            raise
        mod.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except ConfigError as exc:
        print(f"panel-flutter: configuration error: {exc}", file=sys.stderr)
        return 2
    except (FileNotFoundError, ValueError) as exc:
        print(f"panel-flutter {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("panel-flutter: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
