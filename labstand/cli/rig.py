"""``labstand resources`` and ``labstand preflight RIG.toml [--json]``."""

from __future__ import annotations

import argparse
import logging
from typing import TYPE_CHECKING, Any

from labstand.cli.common import add_command, add_visa_library_option, checked_path, emit_json

if TYPE_CHECKING:
    from labstand.rig.preflight import PreflightEntry

log = logging.getLogger(__name__)


def list_visa_resources(visa_library: str = "") -> tuple[list[str], str | None]:
    """VISA resources and, if VISA is unusable, why (no exception: a missing VISA is a normal state)."""
    try:
        import pyvisa

        rm = pyvisa.ResourceManager(visa_library)
        try:
            return list(rm.list_resources()), None
        finally:
            rm.close()
    # pyvisa raises ValueError/OSError when no VISA library is installed, VisaIOError for backend faults.
    except (ImportError, ValueError, OSError) as exc:
        return [], f"no VISA library usable ({exc}); install NI-VISA / Keysight IO Libraries or pyvisa-py"
    except Exception as exc:  # pyvisa.errors.Error subclasses; pyvisa may be absent, so not named here
        return [], f"VISA error: {exc}"


def list_serial_ports() -> list[dict[str, str]]:
    """Serial ports with their description and hardware id."""
    from serial.tools import list_ports

    return [{"port": p.device, "description": p.description or "", "hwid": p.hwid or ""}
            for p in sorted(list_ports.comports(), key=lambda p: p.device)]


def _resources(args: argparse.Namespace) -> int:
    visa, visa_error = list_visa_resources(args.visa_library)
    serial_ports = list_serial_ports()
    if args.json:
        emit_json(args, {"visa": visa, "visa_error": visa_error, "serial": serial_ports})
        return 0
    print("VISA resources:")
    if visa_error:
        print(f"  ({visa_error})")
    for r in visa:
        print(f"  {r}")
    if not visa and not visa_error:
        print("  (none)")
    print("Serial ports:")
    for p in serial_ports:
        print(f"  {p['port']:<20} {p['description']}  [{p['hwid']}]")
    if not serial_ports:
        print("  (none)")
    return 0


def format_table(entries: "list[PreflightEntry]") -> str:
    """A plain-text table of preflight results."""
    rows = [("ROLE", "DRIVER", "RESOURCE", "OK", "IDENTITY / ERROR")]
    for e in entries:
        rows.append((e.role, e.driver, e.resource or "-", "ok" if e.ok else "FAIL",
                     e.identity if e.ok else (e.error or "")))
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    lines = ["  ".join(r[i].ljust(widths[i]) for i in range(4)) + "  " + r[4] for r in rows]
    for e in entries:
        if e.ok and e.state:
            lines.append(f"  {e.role}: " + ", ".join(f"{k}={_short(v)}" for k, v in e.state.items()))
    return "\n".join(lines)


def _short(value: Any) -> str:
    return f"{value:.6g}" if isinstance(value, float) else str(value)


def _preflight(args: argparse.Namespace) -> int:
    from labstand.rig.preflight import preflight

    checked_path(args.rig, key="RIG", kind="file")
    entries = preflight(args.rig, allowed_visa_libraries=args.allow_visa_library)
    if args.json:
        emit_json(args, {"rig": str(args.rig), "ok": all(e.ok for e in entries),
                         "entries": [e.as_dict() for e in entries]})
    else:
        print(format_table(entries))
    return 0 if all(e.ok for e in entries) else 1


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(subparsers, "resources", help="list VISA resources and serial ports")
    p.add_argument("--visa-library", default="", help="pyvisa backend ('' system VISA, '@py', 'file.yaml@sim')")
    p.set_defaults(func=_resources)
    p = add_command(subparsers, "preflight", help="identify every instrument of a rig file; nothing moves")
    p.add_argument("rig", metavar="RIG", help="rig file (TOML)")
    add_visa_library_option(p)
    p.set_defaults(func=_preflight)
