"""`msbs`: the project's command line. One module per command (COMMANDS); `msbs <command>
--help` gives each one's options with their defaults."""

from __future__ import annotations

import argparse
import importlib
import sys

from msbs.params import ParamError
from msbs_report.verdict import EXIT_INTERRUPTED, EXIT_REFUSED

# Subcommand name -> module with HELP, add_arguments(parser) and run(args) -> exit code
# (and optionally EPILOG, the help's closing text).
COMMANDS = {
    "sim": "msbs_bringup.sim_cmd",
    "run": "msbs_bringup.run_cmd",
    "report": "msbs_bringup.report_cmd",
    "demo": "msbs_bringup.demo_cmd",
    "analyze": "msbs_bringup.analyze_cmd",
    "replay": "msbs_bringup.replay_cmd",
    "balance-accuracy": "msbs_bringup.balance_cmd",
    "calibrate": "msbs_bringup.calibrate_cmd",
    "identify": "msbs_bringup.identify_cmd",
    # Operator commands for a running graph: one module, an object per command.
    "estop": "msbs_bringup.operator_cmd:ESTOP",
    "rearm": "msbs_bringup.operator_cmd:REARM",
    "status": "msbs_bringup.operator_cmd:STATUS",
    "param": "msbs_bringup.operator_cmd:PARAM",
}


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the docstrings' line breaks and appends each option's default (when it has
    one worth saying, not None, False or empty, and its help does not already name it)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        d = action.default
        if (
            "default" in text.lower()
            or d in (None, False, [], argparse.SUPPRESS)
            or not action.option_strings
        ):
            return text
        return f"{text} (default: %(default)s)".lstrip()


def main(argv: list[str] | None = None) -> int:
    """The `msbs` command: parse `argv` and run the chosen sub-command; its exit code (2
    with a one-line message for a refused parameter, 130 on Ctrl-C; `msbs run` also 1
    and 3: msbs_report.verdict)."""
    parser = argparse.ArgumentParser(
        prog="msbs", description=__doc__, formatter_class=HelpFormatter
    )
    sub = parser.add_subparsers(
        dest="command", required=True, metavar="{" + ",".join(COMMANDS) + "}"
    )
    if argv is None:
        argv = sys.argv[1:]
    # Only the named command's module is imported (the others' imports, the bag reader's
    # among them, were 0.07-0.08 s of CPU, 5 % of a 10 s `msbs sim --dof 6`); without one
    # (`msbs --help`, a typo) all are, for the list and argparse's message.
    named = [argv[0]] if argv and argv[0] in COMMANDS else list(COMMANDS)
    modules = {}
    for name in named:
        path = COMMANDS[name]
        module, _, attr = path.partition(":")
        mod = importlib.import_module(module)
        mod = getattr(mod, attr) if attr else mod
        modules[name] = mod
        mod.add_arguments(
            sub.add_parser(
                name,
                help=mod.HELP,
                description=mod.__doc__,
                epilog=getattr(mod, "EPILOG", None),
                formatter_class=HelpFormatter,
            )
        )
    args = parser.parse_args(argv)
    try:
        return int(modules[args.command].run(args))
    except ParamError as exc:
        print(f"msbs {args.command}: {exc}", file=sys.stderr)
        return EXIT_REFUSED
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
