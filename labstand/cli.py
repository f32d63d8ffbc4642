"""The ``labstand`` command line.

Each feature registers its own sub-commands: a module listed in ``COMMAND_MODULES`` exposes
``register(subparsers)`` that adds parsers whose ``func(args) -> int`` does the work. Keeping the
commands beside the code they drive keeps this file free of feature logic.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from labstand import __version__
from labstand.errors import LabstandError

COMMAND_MODULES: tuple[str, ...] = (
    "labstand.model.commands",
    "labstand.archive_commands",
    "labstand.hal_commands",
    "labstand.control_commands",
    "labstand.report_commands",
    "labstand.fit_commands",
    "labstand.run_commands",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="labstand",
        description="Modal tests of a tensioned membrane strip, its FE model and its LQR controller.",
    )
    parser.add_argument("--version", action="version", version=f"labstand {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more logging (-v info, -vv debug incl. instrument traffic)")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = {0: logging.WARNING, 1: logging.INFO}.get(args.verbose, logging.DEBUG)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except LabstandError as exc:
        print(f"labstand {args.command}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
