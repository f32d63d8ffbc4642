"""A small base class giving every instrument the ``with`` behaviour the roles require."""

from __future__ import annotations

import logging
from types import TracebackType
from typing import TypeVar

log = logging.getLogger(__name__)

_Self = TypeVar("_Self", bound="InstrumentBase")


class InstrumentBase:
    """Context-manager behaviour shared by drivers: leaving ``with`` goes to the safe state, then closes.

    Subclasses implement ``identify``, ``read_state``, ``safe_state`` and ``close``. The safe state is
    entered on every exit path (normal, exception, KeyboardInterrupt); a failure while going safe is
    logged and re-raised only when no other exception is already in flight, so the original cause is
    never masked.
    """

    def safe_state(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def close(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def __enter__(self: _Self) -> _Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        try:
            self.safe_state()
        except Exception:
            log.exception("%s: could not enter the safe state", type(self).__name__)
            if exc_type is None:
                raise
        finally:
            self.close()
