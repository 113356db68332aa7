"""``panel-flutter reproduce-paper``: the reference paper's Tables 4–6 next to this project's numbers.

Designs the paper's 18 LQR controllers (3 patch layouts x 6 (lambda_d, q) settings) on the 4x4
simply supported panel under each stated interpretation of the paper's model and conventions,
evaluates every closed loop on the reduced design model, on the full model and on the full model
with a stability tolerance, each exactly and on the paper's lambda grid (step 40), checks the
paper's qualitative statements one by one and writes the whole comparison as Markdown
(default ``docs/paper_comparison.md``). The paper's q values are used as they are.

Custom interpretation: ``--custom`` with ``--aero-damping``, ``--basis``, ``--units``, ``--modes``.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from ..control.lqr import BASES
from ..control.paper import (
    INTERPRETATIONS,
    PAPER_GRID_STEP,
    PAPER_TOLERANCE,
    Interpretation,
    comparison_json,
    markdown_report,
    run_comparison,
)
from ..control.scaling import UNITS
from .control_study import _modes, _positive  # the same argument checks as control-study


def add_parser(sub: argparse._SubParsersAction) -> None:
    keys = [i.key for i in INTERPRETATIONS]
    p = sub.add_parser("reproduce-paper", help="the reference paper's Tables 4-6 side by side (Markdown report)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="docs/paper_comparison.md",
                   help="Markdown report to write ('-' for stdout; default docs/paper_comparison.md)")
    p.add_argument("--json", metavar="FILE.json", help="also write every number as JSON")
    p.add_argument("--interpretation", nargs="+", choices=keys, metavar="KEY",
                   help=f"run only these built-in interpretations ({', '.join(keys)}; default all)")
    p.add_argument("--custom", action="store_true",
                   help="run one custom interpretation from --aero-damping/--basis/--units/--modes instead")
    p.add_argument("--aero-damping", choices=("on", "off"), default="off",
                   help="custom: piston theory with or without its aerodynamic damping term (default off)")
    p.add_argument("--basis", choices=BASES, default="modal", help="custom: LQR design basis (default modal)")
    p.add_argument("--units", choices=UNITS, default="si", help="custom: units of the design state (default si)")
    p.add_argument("--modes", type=_modes, default=17, help="custom: retained modes or 'all' (default 17)")
    p.add_argument("--grid-step", type=_positive, default=PAPER_GRID_STEP,
                   help=f"lambda step of the grid search (default {PAPER_GRID_STEP:g}, the paper's)")
    p.add_argument("--growth-tol", type=_positive, default=PAPER_TOLERANCE,
                   help=f"stability tolerance of the 'full model, tolerance' evaluation, relative growth "
                        f"max Re(s)/|s| (default {PAPER_TOLERANCE:g})")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(run=run)


def _command(args: argparse.Namespace) -> str:
    """The command line that reproduces this report (options that differ from the defaults)."""
    parts = ["panel-flutter", "reproduce-paper"]
    if args.custom:
        parts += ["--custom", "--aero-damping", args.aero_damping, "--basis", args.basis, "--units", args.units,
                  "--modes", str(args.modes or "all")]
    elif args.interpretation:
        parts += ["--interpretation", *args.interpretation]
    if args.grid_step != PAPER_GRID_STEP:
        parts += ["--grid-step", f"{args.grid_step:g}"]
    if args.growth_tol != PAPER_TOLERANCE:
        parts += ["--growth-tol", f"{args.growth_tol:g}"]
    if args.out != "docs/paper_comparison.md":
        parts += ["--out", args.out]
    return " ".join(shlex.quote(p) for p in parts)


def run(args: argparse.Namespace) -> int:
    if args.custom:
        interps = [Interpretation(
            "custom", f"custom: aerodynamic damping {args.aero_damping}, {args.basis} {args.units} design, "
                      f"{args.modes or 'all'} modes", "Given on the command line.",
            aerodynamic_damping=args.aero_damping == "on", basis=args.basis, units=args.units, modes=args.modes)]
    elif args.interpretation:
        interps = [i for i in INTERPRETATIONS if i.key in args.interpretation]
    else:
        interps = list(INTERPRETATIONS)

    def progress(msg: str) -> None:
        if not args.quiet:
            print(f"  {msg}", file=sys.stderr, flush=True)

    cmp = run_comparison(interps, step=args.grid_step, growth_tol=args.growth_tol, progress=progress)
    text = markdown_report(cmp, _command(args))
    if args.out == "-":
        sys.stdout.write(text)
    else:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
        print(f"wrote {out} ({len(interps)} interpretation(s), {cmp.seconds:.0f} s)", file=sys.stderr)
    if args.json:
        Path(args.json).write_text(json.dumps(comparison_json(cmp), indent=1))
    return 0
