"""`python -m ist_addon COMMAND ...`: one subcommand per module, errors without tracebacks."""

import argparse
import importlib
import sys

from .errors import ISTError

# command name -> module (relative to this package) with add_arguments(p) and run(args).
COMMANDS = {
    "inspect": ".inspect_cmd",
    "synth": ".synth.cli",
    "plan": ".acquire.plan_cmd",
    "capture": ".acquire.capture_cmd",
}


def build_parser():
    parser = argparse.ArgumentParser(prog="python -m ist_addon", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, modname in COMMANDS.items():
        mod = importlib.import_module(modname, __package__)
        p = sub.add_parser(name, help=(mod.__doc__ or "").strip().splitlines()[0])
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv=None):
    args = build_parser().parse_args(argv)
    try:
        return args._run(args) or 0
    except ISTError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
