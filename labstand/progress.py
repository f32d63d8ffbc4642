"""Progress bars with an ETA for work that takes seconds: a line on a terminal, a widget in Jupyter.

Library code opens a bar around its loop and advances it::

    with progress.bar(total=len(blocks), desc="report") as bar:
        for block in blocks:
            ...
            bar.update()

or, deep inside a computation that does not hold the bar, calls :func:`advance` (a no-op when no
bar is open), so a caller's stages can be ticked without passing the bar down.

The bars are ``tqdm.auto``: a text bar on stderr, or the notebook widget under Jupyter. They show
only on a terminal or in a notebook (never in a log file or a pipe), only the outermost bar is
drawn (the fits inside a report do not flash their own), and :func:`enabled` switches them off
(the command line's ``--quiet``). This module imports nothing heavy until a bar is opened.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator
from contextvars import ContextVar
from typing import Any

_enabled: ContextVar[bool] = ContextVar("labstand_progress_enabled", default=True)
_current: ContextVar[Any] = ContextVar("labstand_progress_current", default=None)


@contextlib.contextmanager
def enabled(flag: bool) -> Iterator[None]:
    """Show progress bars (True, the default) or not (False) inside the ``with`` block."""
    token = _enabled.set(bool(flag))
    try:
        yield
    finally:
        _enabled.reset(token)


def _in_notebook(tqdm_class: type) -> bool:
    return tqdm_class.__module__.startswith("tqdm.notebook")


def _in_jupyter_kernel() -> bool:
    """True inside a running Jupyter kernel (where tqdm.auto draws a widget), without importing anything:
    ipykernel merely imported (by a test, a library) is not a kernel running this code."""
    ipython = sys.modules.get("IPython")
    shell = ipython.get_ipython() if ipython is not None and hasattr(ipython, "get_ipython") else None
    return shell is not None and getattr(shell, "kernel", None) is not None


def _is_terminal(stream: Any) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


@contextlib.contextmanager
def bar(total: int | None = None, *, desc: str, unit: str = "step", file: Any = None) -> Iterator[Any]:
    """An open progress bar (a ``tqdm`` object: ``update(n)``, ``set_postfix_str(text)``).

    Parameters
    ----------
    total : int, optional
        Steps expected (gives the ETA); None shows a count and the rate only.
    desc : str
        Label in front of the bar.
    unit : str
        What one step is ("point", "block", "stage").
    file : text stream, optional
        Where to draw (default stderr); a bar is drawn only if it is a terminal (or in Jupyter).
    """
    stream = sys.stderr if file is None else file
    show = _enabled.get() and _current.get() is None and (_in_jupyter_kernel() or _is_terminal(stream))
    if show:
        from tqdm.auto import tqdm  # only when a bar is drawn: tqdm.auto looks for IPython widgets (~0.3 s)
    else:
        from tqdm.std import tqdm
    kwargs: dict[str, Any] = {} if _in_notebook(tqdm) else {"file": stream}
    meter = tqdm(total=total, desc=desc, unit=unit, disable=not show, leave=False, dynamic_ncols=True, **kwargs)
    token = _current.set(meter)  # a nested bar (drawn or not) takes the advance() calls of its own work
    try:
        yield meter
    finally:
        _current.reset(token)
        meter.close()


def advance(stage: str | None = None, n: int = 1) -> None:
    """Advance the open bar by ``n`` steps (nothing if none is open); ``stage`` names the next step."""
    meter = _current.get()
    if meter is None:
        return
    if stage is not None:
        meter.set_postfix_str(stage, refresh=False)
    meter.update(n)


def stages(desc: str, total: int, *, unit: str = "stage") -> Any:
    """Decorator: run the function inside a :func:`bar` of ``total`` stages; the function (or what it
    calls) marks each finished stage with :func:`advance`, and the last is counted on return."""
    import functools

    def wrap(function: Any) -> Any:
        @functools.wraps(function)
        def run(*args: Any, **kwargs: Any) -> Any:
            with bar(total=total, desc=desc, unit=unit) as meter:
                result = function(*args, **kwargs)
                meter.update(max(total - meter.n, 0))
                return result
        return run

    return wrap
