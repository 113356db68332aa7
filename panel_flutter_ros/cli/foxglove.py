"""``panel-flutter foxglove``: watch a running suite live in the Foxglove app, or convert a bag for it.

Live (default): runs the ``foxglove_bridge`` node (:mod:`panel_flutter_ros.ros.foxglove_bridge`)
in this process — a Foxglove WebSocket server on ``ws://127.0.0.1:8765`` (loopback only unless
``--host`` says otherwise) serving the suite in ``--namespace``: every suite topic as it is
(``ros2msg``/``cdr``, the same bytes ``ros2 topic echo`` decodes), the deflected panel surface as a 3D
mesh coloured by ``|w|`` (``<ns>/foxglove/surface``) and a JSON summary for plots
(``<ns>/foxglove/monitor``: angles in degrees, lambda, boundaries, margins, lead times, warning
level, patch voltages). In the Foxglove app: *Open connection* -> *Foxglove WebSocket* ->
``ws://localhost:8765``, then *Layouts* -> *Import from file* -> ``config/foxglove/panel_flutter.json``.

    panel-flutter foxglove                                   # the suite in /panel
    panel-flutter foxglove --namespace /wing2 --port 8766 --use-sim-time
    panel-flutter foxglove --bag bags/samples/open_loop --out out/open_loop_foxglove.mcap

``--bag`` writes one MCAP file with the bag's topics unchanged plus the same surface and summary
channels, so a recorded run opens in Foxglove with the same layout. ``--write-layout FILE``
writes the layout (for another namespace with ``--namespace``).
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("foxglove", help="serve a running suite to the Foxglove app (or convert a bag for it)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--namespace", default=None,
                   help="namespace of the suite (default /panel; with --bag: the bag's only suite)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8765, help="WebSocket port (default 8765; 0: any free port)")
    p.add_argument("--scene-rate", type=float, default=20.0, help="surface redraws per second of stamp time")
    p.add_argument("--panel", default="", help="panel YAML or embedded name of the suite (default: ss_square)")
    p.add_argument("--mesh", default="", help="mesh override NXxNY of the suite (default: the panel file's)")
    p.add_argument("--use-sim-time", action="store_true", help="log times from the suite's clock (lockstep/fast)")
    p.add_argument("--bag", metavar="BAG", help="do not serve: convert this bag to an MCAP file for Foxglove")
    p.add_argument("--out", metavar="FILE", help="with --bag: output file (default BAG_foxglove.mcap next to it)")
    p.add_argument("--write-layout", metavar="FILE", help="do not serve: write the Foxglove layout for --namespace")
    p.set_defaults(run=run)


def run(args: Any) -> int:
    if args.write_layout:
        from panel_flutter_ros.bag.foxglove_layout import layout_json

        with open(args.write_layout, "w", encoding="utf-8") as f:
            f.write(layout_json(args.namespace or "/panel"))
        print(args.write_layout)
        return 0
    from panel_flutter_ros.bag.foxglove import foxglove_available

    missing = foxglove_available()
    if missing:
        print(f"panel-flutter foxglove: error: {missing}", file=sys.stderr)
        return 2
    if args.bag:
        return _convert(args)
    from panel_flutter_ros.ros.foxglove_bridge import serve

    params: dict[str, Any] = {"host": args.host, "port": int(args.port), "scene_rate": float(args.scene_rate)}
    if args.panel:
        params["panel"] = args.panel
    if args.mesh:
        params["mesh"] = args.mesh
    ns = args.namespace or "/panel"
    return serve(ns, params, use_sim_time=args.use_sim_time,
                 on_start=lambda url: print(f"serving {ns} on {url} (Ctrl-C stops)", flush=True))


def _convert(args: Any) -> int:
    from pathlib import Path

    from panel_flutter_ros.bag.foxglove import convert_bag
    from panel_flutter_ros.model.factory import build_model

    bag = Path(args.bag)
    out = Path(args.out) if args.out else bag.parent / f"{bag.name.removesuffix('.mcap')}_foxglove.mcap"
    model = build_model(args.panel or "ss_square", mesh=args.mesh or None) if (args.panel or args.mesh) else None
    report = convert_bag(bag, out, model=model, namespace=args.namespace, scene_period_s=1.0 / args.scene_rate)
    print(json.dumps(report, indent=1))
    return 0 if not report["problems"] else 1
