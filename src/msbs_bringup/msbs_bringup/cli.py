"""`msbs`: the project's command line (sim, run, report, bench). One module per command."""

from __future__ import annotations

import argparse
import importlib
import sys

from msbs_plant.params import ParamError

# Subcommand name -> module with add_arguments(parser) and run(args) -> exit code.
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
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="msbs", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    modules = {}
    for name, path in COMMANDS.items():
        mod = importlib.import_module(path)
        modules[name] = mod
        mod.add_arguments(sub.add_parser(name, help=mod.HELP, description=mod.__doc__))
    args = parser.parse_args(argv)
    try:
        return int(modules[args.command].run(args))
    except ParamError as exc:
        print(f"msbs {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
