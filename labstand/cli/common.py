"""What every ``labstand`` command shares: the global options, the JSON envelope, argument checks
and the one error path.

The global options (``-v``/``-vv``, ``--json``, ``--quiet``) are accepted before and after the
sub-command. Everything a command prints under ``--json`` is one JSON object carrying
``labstand_version`` and ``schema`` (see docs/JSON.md); an error under ``--json`` is such an object
too, ``{"error": {"type", "message", "file", "key"}}``, with the same exit code as without.

This module is imported while the parser is built, so it imports nothing heavy (no numpy).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from labstand import __version__
from labstand.errors import ConfigError, LabstandError

#: Version of every command's JSON document; bumped when a key changes meaning or disappears.
JSON_SCHEMA_VERSION = 1

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_INTERRUPTED, EXIT_BROKEN_PIPE = 0, 1, 2, 130, 141


class UsageError(LabstandError):
    """The command line itself is wrong (unknown option, missing argument): raised by the parser
    instead of argparse's print-usage-and-exit, so that ``--json`` can report it as JSON."""

    def __init__(self, message: str, *, prog: str) -> None:
        super().__init__(message)
        self.prog = prog


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are exceptions (see :class:`UsageError`)."""

    def error(self, message: str):  # type: ignore[override]
        raise UsageError(message, prog=self.prog)


def global_options(*, for_subcommand: bool) -> Parser:
    """The options every command takes. On the main parser they land in ``_g_*`` attributes and are
    merged with the sub-command's by :func:`merge_global_options`, so ``labstand -v table2 -v`` is -vv."""
    prefix = "" if for_subcommand else "_g_"
    parent = Parser(add_help=False)
    group = parent.add_argument_group("common options")
    group.add_argument("-v", "--verbose", action="count", default=0, dest=f"{prefix}verbose",
                       help="more logging: -v info, -vv debug (every byte sent to an instrument, and the "
                            "traceback of an error)")
    group.add_argument("--json", action="store_true", dest=f"{prefix}json",
                       help="machine-readable output: one JSON object on stdout (docs/JSON.md)")
    group.add_argument("--quiet", action="store_true", dest=f"{prefix}quiet",
                       help="no progress output on stderr")
    return parent


def merge_global_options(args: argparse.Namespace) -> argparse.Namespace:
    args.verbose = getattr(args, "verbose", 0) + getattr(args, "_g_verbose", 0)
    args.json = bool(getattr(args, "json", False) or getattr(args, "_g_json", False))
    args.quiet = bool(getattr(args, "quiet", False) or getattr(args, "_g_quiet", False))
    return args


def add_command(subparsers: argparse._SubParsersAction, name: str, *, help: str,
                description: str | None = None) -> Parser:
    """A sub-command parser with the common options."""
    return subparsers.add_parser(name, help=help, description=description or help,
                                 parents=[global_options(for_subcommand=True)])


# ----------------------------------------------------------------------------------------------- JSON

def strict_json(value: Any) -> Any:
    """``value`` as plain JSON data: non-finite floats become None (strict JSON has no NaN), numpy
    scalars and arrays become Python numbers and lists, paths become strings."""
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, int):
        return value
    if isinstance(value, Mapping):
        return {str(k): strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    tolist = getattr(value, "tolist", None)     # numpy scalars and arrays, without importing numpy
    if callable(tolist):
        return strict_json(tolist())
    if hasattr(value, "__float__"):
        return strict_json(float(value))
    return str(value)


def envelope(command: str, document: Mapping[str, Any]) -> dict[str, Any]:
    """The JSON document of ``command``: version and schema first, then the command's keys."""
    return {"labstand_version": __version__, "schema": f"labstand.{command}/{JSON_SCHEMA_VERSION}",
            **document}


def emit_json(args: argparse.Namespace, document: Mapping[str, Any], *, command: str | None = None) -> None:
    """Print ``document`` (wrapped in :func:`envelope`) as strict JSON on stdout."""
    text = json.dumps(strict_json(envelope(command or args.command, document)), indent=2, allow_nan=False)
    sys.stdout.write(text + "\n")


def error_document(exc: BaseException, *, command: str | None) -> dict[str, Any]:
    return {"labstand_version": __version__, "schema": f"labstand.error/{JSON_SCHEMA_VERSION}",
            "command": command,
            "error": {"type": type(exc).__name__, "message": one_line(exc),
                      "file": _opt_str(getattr(exc, "file", None)), "key": _opt_str(getattr(exc, "key", None))}}


def _opt_str(value: Any) -> str | None:
    return None if value is None else str(value)


def one_line(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    return "; ".join(part.strip() for part in text.splitlines() if part.strip())


# -------------------------------------------------------------------------------------- arguments

BAND_OPTIONS = ("--band",)


def normalise_band_syntax(argv: Sequence[str]) -> list[str]:
    """Accept ``--band LO,HI`` and ``--band=LO,HI`` beside ``--band LO HI`` (one band syntax for every
    command): the comma form is split into the two tokens argparse expects."""
    out: list[str] = []
    tokens = list(argv)
    i = 0
    while i < len(tokens):
        token = tokens[i]
        name, eq, value = token.partition("=")
        if name in BAND_OPTIONS and eq and "," in value:
            out += [name, *[v.strip() for v in value.split(",", 1)]]
        elif token in BAND_OPTIONS and i + 1 < len(tokens) and "," in tokens[i + 1]:
            out += [token, *[v.strip() for v in tokens[i + 1].split(",", 1)]]
            i += 1
        else:
            out.append(token)
        i += 1
    return out


def add_band_option(parser: argparse.ArgumentParser, help: str) -> None:
    parser.add_argument("--band", nargs=2, type=float, metavar=("F_LO_HZ", "F_HI_HZ"), default=None,
                        help=f"{help}; also written LO,HI")


def check_band(band: Sequence[float] | None, *, key: str = "--band") -> tuple[float, float] | None:
    """The band as a tuple, or a ConfigError saying what is allowed."""
    if band is None:
        return None
    lo, hi = float(band[0]), float(band[1])
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo < hi):
        raise ConfigError("band must be two finite frequencies 0 <= LO < HI", key=key, value=f"{lo:g} {hi:g}",
                          allowed="e.g. --band 5 325 (Hz)")
    return lo, hi


ARCHIVE_WHAT = "a labstand session archive (a folder with session.json)"


def checked_path(text: str, *, key: str, must_exist: bool = True, kind: str = "any",
                 what: str | None = None) -> Path:
    """A path given on the command line, checked so that a bad one is a one-line ConfigError.

    ``kind`` is ``"file"``, ``"dir"`` or ``"any"``. With ``must_exist=False`` the path is an output:
    its parent folder must exist (nothing is created outside what the user named). ``what`` says in
    the error what was expected there.
    """
    if "\0" in text or not text.strip():
        raise ConfigError("not a usable path", key=key, value=text, allowed="a file or folder name")
    path = Path(text).expanduser()
    try:
        exists = path.exists()
        parent_ok = path.parent.is_dir()
    except OSError as exc:              # name too long, permission denied on a parent …
        raise ConfigError(f"path cannot be used: {exc.strerror or exc}", key=key, value=text) from None
    if must_exist:
        if not exists:
            raise ConfigError("no such file or folder", key=key, value=text, allowed=what)
        if kind == "file" and not path.is_file():
            raise ConfigError("is a folder, expected a file", key=key, value=text, allowed=what)
        if kind == "dir" and not path.is_dir():
            raise ConfigError("is a file, expected a folder", key=key, value=text, allowed=what)
    else:
        if not parent_ok:
            raise ConfigError("its folder does not exist", key=key, value=text,
                              allowed=f"a path inside an existing folder (create {path.parent} first)")
        if exists and kind == "file" and path.is_dir():
            raise ConfigError("is a folder, expected a file name", key=key, value=text)
        if exists and kind == "dir" and not path.is_dir():
            raise ConfigError("is a file, expected a folder", key=key, value=text)
    return path


def add_visa_library_option(parser: argparse.ArgumentParser) -> None:
    """``--allow-visa-library PATH`` (repeatable): a VISA library the rig file may name besides the known
    implementations. Only the operator, never a rig file or an archive, can make pyvisa load native code."""
    parser.add_argument("--allow-visa-library", action="append", default=[], metavar="PATH",
                        help="allow the rig file's visa_library to be this library (besides '', '@ivi', '@py', "
                             "'@sim'); repeatable")


def _int_at_least(text: str, lowest: int, what: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if value < lowest:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text}")
    return value


def positive_int(text: str) -> int:
    return _int_at_least(text, 1, "a positive integer")


def nonnegative_int(text: str) -> int:
    return _int_at_least(text, 0, "a whole number >= 0")


def finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text}")
    return value
