"""The ``jrider`` command line: the seed's two case studies end to end, and sweeps.

    jrider trot [options]     sitting trot (seed §7.1): torque and angle limits constrained
    jrider stop [options]     sudden stop (seed §7.2): torques left free, checked afterwards
    jrider sweep [options]    a batch of weightings (docs/sweep.md)
    jrider fit TARGET.csv     the cost weights that explain a motion (docs/sensitivity.md)

Each solves on the built-in defaults (or the options given) and writes a results folder:
summary.json, trajectory.csv (30 fps), PNG figures and an animation (see docs/cli.md).
Exit status: 0 a feasible result (for the stop: the position conditions held, except
where the boundary conditions make them impossible; whatever the torque verdict), 1 no
feasible point found (the least-violation result is still written), 2 bad input (nothing
written).
"""
from __future__ import annotations

import argparse
import sys
import textwrap
from typing import Optional, Sequence

from jrider._config import use_fast_cpu_compile
from jrider.cli import fit as _fit
from jrider.cli import solve as _solve
from jrider.cli import sweep as _sweep
from jrider.cli.common import Parser, UsageError


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="jrider", formatter_class=argparse.RawDescriptionHelpFormatter, epilog=_solve.EPILOG,
        description=textwrap.fill(
            "Optimal joint-angle trajectories of a horse rider (11-link planar model on a "
            "moving saddle) that minimise the rider's joint torques and the horse-saddle "
            "load, under joint-angle and torque limits, while the rider's centre of mass "
            "keeps its place over the saddle and the stirrup length stays constant (Arslan "
            "2014, chapters 4-7). Progress goes to stderr, the verdict to stdout.", 88))
    from jrider import __version__
    parser.add_argument("--version", action="version", version=f"jrider {__version__}")
    sub = parser.add_subparsers(dest="case", parser_class=Parser)
    sub.required = True
    helps = {"trot": "sitting trot (seed §7.1): minimise torques and horse load over one "
                     "1.2 s period with torque and angle limits",
             "stop": "sudden stop (seed §7.2): the same cost with angle limits only; the "
                     "torques are checked afterwards and a verdict says whether the rider "
                     "can stay on"}
    for case, text in helps.items():
        sp = sub.add_parser(case, help=text, description=text + ".")
        _solve.add_arguments(sp, case)
    _sweep.register(sub)
    _fit.register(sub)
    sub.metavar = "{trot,stop,sweep,fit}"
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of the ``jrider`` command; returns the exit status (see module doc)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    use_fast_cpu_compile()
    try:
        parser = build_parser()
        try:
            args = parser.parse_args(argv)
        except SystemExit as e:         # --help / --version
            return int(e.code or 0)
        if args.case in ("sweep", "fit"):
            return int(args.handler(args))
        settings = _solve.validate(args)
        return _solve.run(args, settings, "jrider " + " ".join(argv))
    except UsageError as e:
        print(f"jrider: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("jrider: interrupted; nothing written", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
