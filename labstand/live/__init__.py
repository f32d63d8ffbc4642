"""Watching a scan as it happens: a live page in the browser, a live figure in Jupyter.

- :class:`LivePage` (``labstand run SESSION --live``): a run subscriber whose worker process rewrites
  ``ARCHIVE/live/index.html`` atomically after every attempt (last FRF and coherence against the
  model, all FRFs so far, mode shapes so far, the points with status and reason, tension history,
  ETA). The page reloads itself; it needs no server. :func:`serve_live` (``--live-serve``) also
  serves it over HTTP on 127.0.0.1 only.
- :func:`notebook_view`: a matplotlib figure updated in place from the run's documents, with
  pause / resume / re-tension / stop buttons when ipywidgets is installed.

The documents and :class:`labstand.scan.RunControl` are described in :mod:`labstand.scan.hooks`.
Importing this package loads neither numpy nor matplotlib: the measuring process stays lean.
"""

from __future__ import annotations

from typing import Any

#: The live page is ARCHIVE/LIVE_DIR/LIVE_FILE (defined before the imports below, which use them).
LIVE_DIR = "live"
LIVE_FILE = "index.html"

from labstand.live.serve import LiveServer, serve_live  # noqa: E402
from labstand.live.subscriber import LivePage, LiveViewError  # noqa: E402

__all__ = ["LIVE_DIR", "LIVE_FILE", "LivePage", "LiveServer", "LiveViewError", "NotebookView", "notebook_view",
           "serve_live"]


def notebook_view(*args: Any, **kwargs: Any) -> Any:
    """A live matplotlib view for Jupyter (see :class:`labstand.live.notebook.NotebookView`)."""
    from labstand.live.notebook import NotebookView

    return NotebookView(*args, **kwargs)


def __getattr__(name: str) -> Any:
    if name == "NotebookView":
        from labstand.live.notebook import NotebookView

        return NotebookView
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
