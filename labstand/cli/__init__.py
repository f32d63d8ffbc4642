"""The ``labstand`` command line.

One module per command group in this package; each exposes ``register(subparsers)``, which adds its
commands (through :func:`labstand.cli.common.add_command`, so every command takes the common options)
with a ``func(args) -> int``. Only the module of the command being run is imported: ``labstand
--version`` or ``labstand table2`` never pay for scipy.signal, h5py or matplotlib they do not use.
A command module imports its room (``labstand.fit``, ``labstand.report`` …) inside the function that
runs the command.

Exit codes: 0 done, 1 error (one line on stderr; under ``--json`` also a JSON error object on stdout),
2 the command line itself is wrong, 130 interrupted (Ctrl-C, SIGTERM, SIGHUP), 141 stdout closed early.
Tracebacks are shown only with ``-vv``.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import logging
import os
import signal
import sys
import traceback
from collections.abc import Iterator, Sequence

from labstand import __version__, progress
from labstand.blas import one_thread_by_default
from labstand.cli.common import (EXIT_BROKEN_PIPE, EXIT_ERROR, EXIT_INTERRUPTED, EXIT_USAGE, Parser, UsageError,
                                 error_document, global_options, merge_global_options, normalise_band_syntax,
                                 one_line)
from labstand.errors import LabstandError

log = logging.getLogger("labstand.cli")

#: command → (module that registers it, one-line help shown by ``labstand --help``)
COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("labstand.cli.run", "run a session file: scan every point, H1 at each, archive every sample"),
    "reprocess": ("labstand.cli.run", "recompute FRFs from an archive's raw bursts or from external time data"),
    "export": ("labstand.cli.archive", "export a session archive's FRFs to UFF 58 (with geometry) or CSV"),
    "identify": ("labstand.cli.identify", "modal parameters of an archive, UFF/CSV/npz FRFs or time data"),
    "fit": ("labstand.cli.fit", "fit the FE model to FRFs (archive, UFF, CSV, npz) or to a frequency table"),
    "campaign": ("labstand.cli.campaign", "one analysis over many archives or data files, in parallel (Dask)"),
    "study": ("labstand.cli.campaign", "Monte-Carlo robustness of the LQR design or sensor choice to fitted parameters"),
    "report": ("labstand.cli.report", "write the HTML report of an archive, external FRFs or time data"),
    "lqr": ("labstand.cli.control", "LQR design for the bimorph, closed-loop simulation, LQG, sensors"),
    "model": ("labstand.cli.model", "natural frequencies and damping of the strip model"),
    "table2": ("labstand.cli.model", "reproduce the paper's Table 2"),
    "convergence": ("labstand.cli.model", "first modes for 32 ... 1024 elements"),
    "resources": ("labstand.cli.rig", "list VISA resources and serial ports"),
    "preflight": ("labstand.cli.rig", "identify every instrument of a rig file; nothing moves"),
    "jog": ("labstand.cli.commission", "move the scan stage: home, to a position or by a step"),
    "tare": ("labstand.cli.commission", "zero the load cell and optionally write the zero to the rig file"),
    "burst": ("labstand.cli.commission", "one test measurement through the whole chain, with its traces"),
    "init": ("labstand.cli.examples", "write the example sessions and rig files into a lab folder"),
}


def _command_in(argv: Sequence[str]) -> str | None:
    """The sub-command named on the command line (the first token that is not an option)."""
    for token in argv:
        if not token.startswith("-"):
            return token if token in COMMANDS else None
    return None


def build_parser(argv: Sequence[str] | None = None, *, full: bool = False) -> Parser:
    """The parser. Only the named command's module is imported (``full=True``: every module, for
    documentation and tests); the other commands are listed by name and help only."""
    parser = Parser(prog="labstand", parents=[global_options(for_subcommand=False)],
                    description="Modal tests of a tensioned membrane strip, its FE model and its LQR controller.",
                    epilog="labstand COMMAND --help shows a command's options.")
    parser.add_argument("--version", action="version", version=f"labstand {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    wanted = None if full else _command_in(argv or ())
    modules = sorted({m for m, _ in COMMANDS.values()}) if full else ([COMMANDS[wanted][0]] if wanted else [])
    for module in modules:
        importlib.import_module(module).register(subparsers)
    for name, (module, help_text) in COMMANDS.items():
        if module not in modules:
            subparsers.add_parser(name, help=help_text)
    return parser


def _configure_logging(verbose: int) -> None:
    level = {0: logging.WARNING, 1: logging.INFO}.get(verbose, logging.DEBUG)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")


def _report(exc: BaseException, *, command: str | None, as_json: bool, verbose: int, internal: bool) -> None:
    prefix = f"labstand {command}" if command else "labstand"
    kind = f"internal error ({type(exc).__name__}, please report it)" if internal else "error"
    hint = "" if verbose >= 2 or not internal else " (run with -vv for the traceback)"
    if verbose >= 2:
        traceback.print_exception(type(exc), exc, exc.__traceback__, file=sys.stderr)
    print(f"{prefix}: {kind}: {one_line(exc)}{hint}", file=sys.stderr)
    if as_json:
        sys.stdout.write(json.dumps(error_document(exc, command=command), allow_nan=False) + "\n")


def _silence_stdout() -> None:
    """stdout was closed by the reader (``| head``): point it at /dev/null so that the interpreter's
    final flush does not print a BrokenPipeError."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):  # stdout has no file descriptor (captured in tests)
        pass


def main(argv: Sequence[str] | None = None) -> int:
    tokens = normalise_band_syntax(sys.argv[1:] if argv is None else argv)
    wants_json = "--json" in tokens
    verbose_guess = sum(t.count("v") for t in tokens if t.startswith("-v") and set(t[1:]) == {"v"})
    command = _command_in(tokens)
    try:
        parser = build_parser(tokens)
        args = merge_global_options(parser.parse_args(tokens))
    except UsageError as exc:
        _report(exc, command=command, as_json=wants_json, verbose=0, internal=False)
        print(f"see: {exc.prog} --help", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:             # --help into a closed pipe
        _silence_stdout()
        return EXIT_BROKEN_PIPE
    except Exception as exc:  # noqa: BLE001 - a broken command module must still not print a raw traceback
        _report(exc, command=command, as_json=wants_json, verbose=verbose_guess, internal=True)
        return EXIT_ERROR
    _configure_logging(args.verbose)
    one_thread_by_default()  # before any command imports numpy
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USAGE
    with _stop_signals_interrupt():
        return _run(args)


#: Commands that only read, and have written and closed everything of their own before they return: the
#: process running one may skip the interpreter's teardown (0.09 s here of freeing numpy, scipy and h5py,
#: 6 % of a dry-run fit), as mypy does.
FAST_EXIT_COMMANDS = frozenset({"fit", "identify", "report"})


def entry() -> None:
    """The ``labstand`` console script and ``python -m labstand.cli``: :func:`main` on this process's command
    line, then exit with its code. After a command of :data:`FAST_EXIT_COMMANDS`, with only daemon threads
    and no child processes left, the exit skips the teardown (logs and both streams flushed first)."""
    code = main()
    if _command_in(normalise_band_syntax(sys.argv[1:])) in FAST_EXIT_COMMANDS and _nothing_left_running():
        logging.shutdown()
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):  # a closed pipe was already reported by main
                stream.flush()
        os._exit(code)
    sys.exit(code)


def _nothing_left_running() -> bool:
    """No thread but daemons and this one, and no child process: nothing a skipped teardown would cut off."""
    import threading

    if any(t.is_alive() and not t.daemon and t is not threading.current_thread() for t in threading.enumerate()):
        return False
    multiprocessing = sys.modules.get("multiprocessing")
    return not (multiprocessing is not None and multiprocessing.active_children())


@contextlib.contextmanager
def _stop_signals_interrupt() -> Iterator[None]:
    """SIGTERM and SIGHUP end any command like Ctrl-C: exit 130 and one line, never a traceback or a
    silent death. A scan installs its own handlers on top (drive to 0 V first, journal, resume hint)."""
    def stop(signum, frame):  # noqa: ARG001 - the signal module's handler signature
        raise KeyboardInterrupt(signal.Signals(signum).name)

    signals = [getattr(signal, n) for n in ("SIGTERM", "SIGHUP") if hasattr(signal, n)]
    try:
        previous = {sig: signal.signal(sig, stop) for sig in signals}
    except ValueError:  # not the main thread: signals stay as they are
        previous = {}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _run(args: argparse.Namespace) -> int:
    try:
        with progress.enabled(not args.quiet):
            code = int(args.func(args) or 0)
        sys.stdout.flush()              # a closed pipe shows here, inside the handler, not at exit
        return code
    except BrokenPipeError:
        _silence_stdout()
        return EXIT_BROKEN_PIPE
    except KeyboardInterrupt:
        print(f"labstand {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except LabstandError as exc:
        _report(exc, command=args.command, as_json=args.json, verbose=args.verbose, internal=False)
        return EXIT_ERROR
    except Exception as exc:  # noqa: BLE001 - no command shows a raw traceback (only -vv does)
        _report(exc, command=args.command, as_json=args.json, verbose=args.verbose, internal=True)
        return EXIT_ERROR


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
