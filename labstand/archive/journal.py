"""The append-only event journal ``events.jsonl``: one JSON object per line, each line fsynced.

A kill can only ever cut the *last* line short; :func:`read_events` drops such a tail (and says so
in the log) while any other unreadable line is a :class:`DataFormatError`, because that is not what
a crash produces.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Any, Mapping

from labstand.errors import DataFormatError

log = logging.getLogger(__name__)

#: Event kinds the journal accepts, so a typo cannot silently create a new kind.
EVENT_KINDS: tuple[str, ...] = (
    "session_start",  # the archive was created
    "block_start",    # a tension block begins (operator set the tension, or the sim world did)
    "point_done",     # a point file was written (written by SessionArchive.write_point)
    "interruption",   # Ctrl-C, instrument fault or other stop; fields say which and the message
    "resume",         # the archive was reopened to continue
    "session_end",    # the archive was closed with a status
    "note",           # anything else an operator or program wants on the record
    "control_design", # a closed-loop session's controller for a block was designed and stored
    "control_test",   # a closed-loop test file was written
    "watchdog",       # the closed loop's watchdog stopped a test (0 V written); fields say why
)


class Journal:
    """Appends events to ``path``; each :meth:`append` is durable when it returns."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._repair_tail()
        # Unbuffered binary append: each line goes out in one write() and is fsynced.
        self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)

    def _repair_tail(self) -> None:
        # A line cut by a kill would otherwise glue itself to the next event we append.
        if not self.path.exists():
            return
        data = self.path.read_bytes()
        if data and not data.endswith(b"\n"):
            cut = data.rfind(b"\n") + 1
            try:
                json.loads(data[cut:])
            except (json.JSONDecodeError, UnicodeDecodeError):
                pass
            else:  # complete event, only its newline was lost: keep it
                with open(self.path, "ab") as fh:
                    fh.write(b"\n")
                    fh.flush()
                    os.fsync(fh.fileno())
                return
            log.warning("%s: dropping a truncated last line (%d bytes) left by an interrupted writer",
                        self.path, len(data) - cut)
            with open(self.path, "r+b") as fh:
                fh.truncate(cut)
                fh.flush()
                os.fsync(fh.fileno())

    def append(self, event: Mapping[str, Any]) -> None:
        line = json.dumps(dict(event), allow_nan=False, separators=(",", ":")) + "\n"
        os.write(self._fd, line.encode("utf-8"))
        os.fsync(self._fd)

    def truncate(self) -> None:
        """Empty the journal (for a journal whose events are now safely recorded elsewhere)."""
        os.ftruncate(self._fd, 0)
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


def read_events(path: Path) -> list[dict[str, Any]]:
    """All events of a journal, oldest first, tolerating a truncated last line."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise DataFormatError(f"{path}: the event journal is missing; this is not a complete labstand "
                              f"archive (expected events.jsonl beside session.json)") from None
    except OSError as exc:
        raise DataFormatError(f"{path}: the event journal cannot be read ({exc})") from exc
    lines = data.split(b"\n")
    events = []
    for number, raw in enumerate(lines, start=1):
        if not raw.strip():
            continue
        last = number == len(lines)  # no newline after it: the writer was cut off mid-line
        try:
            event = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as exc:
            if last:
                log.warning("%s: ignoring truncated last line %d", path, number)
                continue
            raise DataFormatError(f"{path}: line {number} is not a JSON event ({exc}); the journal is "
                                  f"damaged (a crash can only truncate the last line)") from exc
        if not isinstance(event, dict) or "kind" not in event:
            raise DataFormatError(f"{path}: line {number} is not an event object with a 'kind' key")
        events.append(event)
    return events
