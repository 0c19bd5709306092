"""`cuae`: the single command-line entry point.

Each subcommand lives in its own module `cuae_cli/commands/<command>.py` exposing `configure(parser)` and
`run(args) -> int` (the only modules that parse arguments or print JSON); this file only maps names to modules
and imports the chosen one lazily (so `cuae data` never pays for grpc or FastAPI).
Exit codes: 0 success, 1 failure, 2 bad input (with a message naming the flag, file or line).
"""

from __future__ import annotations

import argparse
import importlib
import sys

from cuae_cli.common import UsageError

# name -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "data": ("cuae_cli.commands.data", "build, inspect and simulate trajectory data (build, stats, simulate)"),
    "viz": ("cuae_cli.commands.viz", "render a trajectory sample (and predictions) to PNG"),
    "train": ("cuae_cli.commands.train", "train a model from a named config"),
    "fit-mixture": ("cuae_cli.commands.fit_mixture", "fit the XP/CXP ex-post mixture of a trained bundle"),
    "calibrate": ("cuae_cli.commands.calibrate", "fit the mode-weight temperature of a trajectory bundle"),
    "evaluate": ("cuae_cli.commands.evaluate", "evaluate a bundle (minADE/minFDE/MR/NLL or FID)"),
    "serve": ("cuae_cli.commands.serve", "run the gRPC server and the REST demo"),
    "predict": ("cuae_cli.commands.predict", "call a running server with a scene from a recording"),
    "demo": ("cuae_cli.commands.demo", "the main job: default bundle, server, a real client call, a plot"),
}


def build_parser(selected: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cuae", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        sp = sub.add_parser(name, help=help_text, description=help_text)
        if name == selected:
            importlib.import_module(module_name).configure(sp)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    selected = next((a for a in argv if not a.startswith("-")), None)
    if selected not in SUBCOMMANDS:
        selected = None
    try:
        parser = build_parser(selected)
    except ModuleNotFoundError as exc:
        print(f"error: subcommand '{selected}' is not available: {exc}", file=sys.stderr)
        return 1
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    module = importlib.import_module(SUBCOMMANDS[args.command][0])
    try:
        return int(module.run(args) or 0)
    except UsageError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
