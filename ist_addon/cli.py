"""`python -m ist_addon COMMAND ...`: one subcommand per module, errors without tracebacks.

Only the chosen command's module is imported, so a slow or broken module never
delays or breaks the others.
"""

import argparse
import importlib
import sys

from .errors import ISTError

# command name -> (module relative to this package with add_arguments(p) and run(args), help)
COMMANDS = {
    "inspect": (".inspect_cmd", "summarize a capture: images, coverage, saturation, confidence"),
    "synth": (".synth.cli", "write a synthetic capture with ground truth"),
    "decompose": (".decompose_cmd", "decompose a capture into a shade tree (.ist)"),
    "relight": (".relight_cmd", "render a shade tree for every entry of a capture"),
    "report": (".report", "write an HTML report with figures of a shade tree"),
    "plan": (".acquire.plan_cmd", "generate a capture plan of light and view directions"),
    "capture": (".acquire.capture_cmd", "run a capture plan on a GRBL gantry over a serial port"),
}


def build_parser(command=None):
    """The parser; with `command`, that subcommand's full arguments are loaded."""
    parser = argparse.ArgumentParser(prog="python -m ist_addon", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (modname, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == command:
            mod = importlib.import_module(modname, __package__)
            mod.add_arguments(p)
            p.set_defaults(_run=mod.run)
    return parser


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    args = build_parser(command if command in COMMANDS else None).parse_args(argv)
    try:
        return args._run(args) or 0
    except ISTError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
