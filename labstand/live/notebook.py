"""A live view for Jupyter: one matplotlib figure updated in place from the run's documents.

    from labstand.live import notebook_view
    from labstand.scan import load_session

    view = notebook_view()                                # shows the figure (and buttons with ipywidgets)
    run = view.start(load_session("sessions/dry_run.toml"))   # the scan runs in a thread: the kernel stays free
    ...                                                   # Pause / Resume / Re-tension / Stop, or view.control
    result = run.result()                                 # RunResult, once the scan is over

or, without a thread, ``run_session(session, subscribers=[view], control=view.control)``.

The figure's artists are made once and only their data change (incremental artists). The callbacks
only record the document and wake a drawing thread, so the scan never waits for a picture: the thread
draws the newest state (documents that arrive meanwhile are drawn together), at most every
``min_interval_s`` for attempts and always after a point and at the end; :meth:`NotebookView.flush`
waits for it. With ipywidgets the figure is an ``Image`` widget beside the
buttons; with IPython alone a display handle is updated; with neither, ``view.figure`` and
:meth:`NotebookView.png` still work (a script can save it).
"""

from __future__ import annotations

import concurrent.futures
import io
import logging
import math
import threading
import time
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from labstand.live.state import STATUS_COLORS, LiveState
from labstand.svgchart import TAB10, colors, db
from labstand.scan.hooks import RunControl

log = logging.getLogger(__name__)



def _optional(module: str) -> Any:
    try:
        return __import__(module, fromlist=["_"])
    except ImportError:
        return None


class NotebookView:
    """Subscriber drawing a run live in a notebook (see the module docstring).

    Parameters
    ----------
    control : RunControl, optional
        What the buttons steer (default a new one: :attr:`control`).
    min_interval_s : float
        Least time between two redraws for attempt documents [s] (points and the end always redraw).
    display : bool
        Show the figure in the notebook now (when running under IPython; a plain script shows nothing and
        pays no drawing, :meth:`png` draws when asked).
    """

    def __init__(self, control: RunControl | None = None, *, min_interval_s: float = 0.5,
                 display: bool = True) -> None:
        self.control = control if control is not None else RunControl()
        self.min_interval_s = float(min_interval_s)
        self.state = LiveState()
        self.draws = 0
        self._last_draw = -math.inf
        self._lock = threading.Lock()            # the state and the artists
        self._wake = threading.Condition()
        self._applied = self._drawn = 0          # documents applied / drawn
        self._pending_kinds: set[str] = set()
        self._forced = False
        self._drawer: threading.Thread | None = None
        self.figure = Figure(figsize=(11.0, 7.5), dpi=80)
        FigureCanvasAgg(self.figure)
        self.figure.subplots_adjust(left=0.07, right=0.98, top=0.94, bottom=0.07, hspace=0.45, wspace=0.2)
        grid = self.figure.add_gridspec(3, 2, height_ratios=[2, 1, 1.2])
        self.ax_last = self.figure.add_subplot(grid[0, 0])
        self.ax_all = self.figure.add_subplot(grid[0, 1])
        self.ax_coh = self.figure.add_subplot(grid[1, 0], sharex=self.ax_last)
        self.ax_points = self.figure.add_subplot(grid[1, 1])
        self.ax_tension = self.figure.add_subplot(grid[2, 0])
        self.ax_modes = self.figure.add_subplot(grid[2, 1])
        self._setup_axes()
        self._widgets = None
        self._handle = None
        if display:
            self._show()

    # ------------------------------------------------------------------ artists, made once
    def _setup_axes(self) -> None:
        (self.line_measured,) = self.ax_last.plot([], [], color="C0", lw=0.8, label="measured H1")
        (self.line_model,) = self.ax_last.plot([], [], color="C3", lw=1.0, ls="--", label="model")
        (self.line_coherence,) = self.ax_coh.plot([], [], color="C0", lw=0.7)
        self.ax_last.set_ylabel("|H1| [dB re 1 (m/s)/V]")
        self.ax_last.legend(fontsize=7, loc="lower right")
        self.ax_coh.set_ylabel("coherence [1]")
        self.ax_coh.set_xlabel("frequency [Hz]")
        self.ax_coh.set_ylim(0, 1.05)
        self.ax_all.set_title("H1 of the points so far", fontsize=9)
        self.ax_all.set_xlabel("frequency [Hz]")
        self.ax_all.set_ylabel("|H1| [dB]")
        self.ax_points.set_title("points: status along the strip", fontsize=9)
        self.ax_points.set_xlabel("x from the left grip [mm]")
        self.ax_points.set_yticks([])
        self.points_scatter = self.ax_points.scatter([], [], s=60)
        self.ax_tension.set_title("load-cell tension [N]", fontsize=9)
        self.ax_tension.set_xlabel("time since the session started [min]")
        self.ax_tension.set_ylabel("tension [N]")
        (self.line_tension,) = self.ax_tension.plot([], [], ".", color="C0")
        self.ax_modes.set_title("mode shapes so far (markers) and FE (lines)", fontsize=9)
        self.ax_modes.set_xlabel("x from the left grip [mm]")
        self.ax_modes.set_ylabel("shape [1]")
        self.ax_modes.set_ylim(-1.2, 1.2)
        self.mode_fe = [self.ax_modes.plot([], [], color=TAB10[k], lw=1.0)[0] for k in range(3)]
        self.mode_measured = [self.ax_modes.plot([], [], "o", color=TAB10[k], ms=4)[0] for k in range(3)]
        self._overlay: dict[tuple[str, int], Any] = {}
        for ax in (self.ax_last, self.ax_coh, self.ax_all, self.ax_tension, self.ax_modes):
            ax.grid(True, alpha=0.3)

    # ------------------------------------------------------------------ subscriber
    def on_start(self, doc: dict[str, Any]) -> None:
        self._apply(doc, force=True)

    def on_block(self, doc: dict[str, Any]) -> None:
        self._apply(doc, force=True)

    def on_attempt(self, doc: dict[str, Any]) -> None:
        self._apply(doc, force=False)

    def on_point(self, doc: dict[str, Any]) -> None:
        self._apply(doc, force=True)

    def on_end(self, doc: dict[str, Any]) -> None:
        self._apply(doc, force=True)

    def _apply(self, doc: dict[str, Any], *, force: bool) -> None:
        with self._lock:
            self.state.apply(doc)
        with self._wake:
            self._applied += 1
            self._pending_kinds.add(doc["kind"])
            self._forced = self._forced or force
            if self._drawer is None:
                self._drawer = threading.Thread(target=self._draw_loop, name="labstand-notebook-view", daemon=True)
                self._drawer.start()
            self._wake.notify_all()

    def _draw_loop(self) -> None:
        while True:
            with self._wake:
                while self._applied == self._drawn:
                    self._wake.wait()
                wait_s = 0.0 if self._forced else self.min_interval_s - (time.monotonic() - self._last_draw)
                if wait_s > 0:
                    self._wake.wait(min(wait_s, 1.0))  # a forcing document may come meanwhile
                    continue
                target, kinds = self._applied, self._pending_kinds
                self._pending_kinds, self._forced = set(), False
            try:
                with self._lock:
                    self._update_artists(kinds)
                    self._publish()
            except Exception:  # noqa: BLE001 - a drawing bug must not stop the view for good
                log.exception("notebook view: drawing failed")
            with self._wake:
                self._drawn = target
                self._wake.notify_all()

    def flush(self, timeout_s: float | None = 60.0) -> bool:
        """Wait until every document so far is drawn (True), or ``timeout_s`` passed (False)."""
        with self._wake:
            if self._applied == self._drawn:
                return True
            self._forced = True
            self._wake.notify_all()
            return self._wake.wait_for(lambda: self._applied == self._drawn, timeout_s)

    # ------------------------------------------------------------------ drawing
    def _update_artists(self, kinds: set[str]) -> None:
        state = self.state
        a = state.last_attempt
        if a is not None and a.get("H1") is not None:
            f = a["f_Hz"]
            band = (f > 0) & (f <= state.plot_top_Hz(f))
            label, H_model = state.model_frf(a["block"], a["x_m"], f[band], a.get("reference"))
            self.line_measured.set_data(f[band], db(a["H1"][band]))
            self.line_model.set_data(f[band], db(H_model))
            self.line_model.set_label(label)
            self.line_coherence.set_data(f[band], a["coherence"][band])
            self.ax_last.set_title(f"{a['block']} point {a['point_number']}, x = {1e3 * a['x_m']:.1f} mm, attempt "
                                   f"{a['attempt_number']}: {'passed' if a['passed'] else 'rejected'}", fontsize=9)
            self.ax_last.legend(fontsize=7, loc="lower right")
            self.ax_last.relim()
            self.ax_last.autoscale_view()
            finite = db(a["H1"][band])
            finite = finite[np.isfinite(finite)]
            if finite.size:
                self.ax_last.set_ylim(max(finite.min(), finite.max() - 100) - 3, finite.max() + 5)
            self.ax_coh.set_xlim(0, float(f[band][-1]))
        block = state.current_block
        if block is not None and kinds & {"point", "end", "start", "block"}:
            self._update_block(block)
        self._update_points(block)
        series = state.tension_series()
        if series:
            self.line_tension.set_data(np.concatenate([t for _, t, _, _ in series]),
                                       np.concatenate([v for _, _, v, _ in series]))
            self.ax_tension.relim()
            self.ax_tension.autoscale_view()
        status = "measuring" if state.end is None else f"scan {state.end['status']}"
        self.figure.suptitle(f"{state.session_name}: {status}, {state.points_done} of {state.points_total} points "
                             f"of this run done" + (f", ETA {state.eta_s / 60:.1f} min" if state.eta_s else ""),
                             fontsize=10)

    def _update_block(self, block: str) -> None:
        usable = self.state.usable(block)
        palette = colors(max(len(self.state.x_m), 1))
        for p in usable:
            key = (block, p.point_index)
            if key not in self._overlay:
                band = (p.f_Hz > 0) & (p.f_Hz <= self.state.plot_top_Hz(p.f_Hz))
                (self._overlay[key],) = self.ax_all.plot(p.f_Hz[band], db(p.H1[band]), lw=0.6,
                                                         color=palette[p.point_index % len(palette)])
        if usable:
            self.ax_all.relim()
            self.ax_all.autoscale_view()
            self.ax_all.set_title(f"{block}: H1 of the {len(usable)} usable points so far", fontsize=9)
        shapes = self.state.mode_shapes(block)
        for k in range(3):
            if shapes is not None and k < shapes.measured.shape[1]:
                self.mode_fe[k].set_data(1e3 * shapes.fe_x_m, shapes.fe_dense[:, k])
                self.mode_measured[k].set_data(1e3 * shapes.x_m, shapes.measured[:, k])
            else:
                self.mode_fe[k].set_data([], [])
                self.mode_measured[k].set_data([], [])
        if shapes is not None:
            self.ax_modes.set_xlim(0, 1e3 * shapes.length_m)

    def _update_points(self, block: str | None) -> None:
        if block is None:
            return
        points = self.state.block_points(block)
        if not points:
            return
        xy = np.column_stack([[1e3 * p.x_m for p in points], np.zeros(len(points))])
        self.points_scatter.set_offsets(xy)
        self.points_scatter.set_facecolors([STATUS_COLORS.get(p.status, "grey") for p in points])
        self.ax_points.set_xlim(0, 1e3 * self.state.strip_length_m)
        self.ax_points.set_ylim(-1, 1)
        for text in list(self.ax_points.texts):
            text.remove()
        for p in points:
            self.ax_points.text(1e3 * p.x_m, -0.45, str(p.point_number), ha="center", fontsize=6)
        counts = ", ".join(f"{n} {s}" for s, n in sorted(self.state.status_counts(block).items()))
        self.ax_points.set_title(f"{block} points: {counts}", fontsize=9)

    def png(self) -> bytes:
        """The figure with every document so far drawn, as PNG bytes."""
        self.flush()
        with self._lock:
            return self._png()

    def _png(self) -> bytes:
        buffer = io.BytesIO()
        self.figure.savefig(buffer, format="png")
        return buffer.getvalue()

    # ------------------------------------------------------------------ showing
    def _show(self) -> None:
        ipython = _optional("IPython")
        if ipython is None or ipython.get_ipython() is None:
            return  # a plain script: nothing to show on; png() draws when asked
        display_module = _optional("IPython.display")
        widgets = _optional("ipywidgets")
        if widgets is not None:
            self._widgets = self._make_widgets(widgets)
        if display_module is None:
            return
        if self._widgets is not None:
            display_module.display(self._widgets["box"])
        else:
            self._handle = display_module.display(display_module.Image(data=self._png()), display_id=True)

    def _make_widgets(self, widgets: Any) -> dict[str, Any]:
        image = widgets.Image(value=self._png(), format="png")
        status = widgets.HTML(value="waiting for the run")
        buttons = {name: widgets.Button(description=name) for name in ("Pause", "Resume", "Re-tension", "Stop")}
        buttons["Pause"].on_click(lambda _: self.control.pause())
        buttons["Resume"].on_click(lambda _: self.control.resume())
        buttons["Re-tension"].on_click(lambda _: self.control.retension())
        buttons["Stop"].on_click(lambda _: self.control.stop("stopped from the notebook"))
        box = widgets.VBox([widgets.HBox(list(buttons.values()) + [status]), image])
        return {"box": box, "image": image, "status": status, "buttons": buttons}

    def _publish(self) -> None:
        self.draws += 1
        self._last_draw = time.monotonic()
        if self._widgets is not None:
            self._widgets["image"].value = self._png()
            state = self.state
            held = " (paused)" if self.control.paused else ""
            self._widgets["status"].value = (f"{state.points_done}/{state.points_total} points{held}"
                                             if state.end is None else f"scan {state.end['status']}")
        elif self._handle is not None:
            display_module = _optional("IPython.display")
            self._handle.update(display_module.Image(data=self._png()))
        # with nothing to show on, the artists are up to date and png() draws when asked

    # ------------------------------------------------------------------ running
    def start(self, session: Any = None, **run_kwargs: Any) -> concurrent.futures.Future:
        """Run :func:`labstand.scan.run_session` in a thread with this view subscribed and :attr:`control`
        steering it; returns a Future of the RunResult. The kernel stays free for the buttons."""
        from labstand.scan import run_session

        subscribers = [self, *run_kwargs.pop("subscribers", ())]
        run_kwargs.setdefault("progress", False)
        future: concurrent.futures.Future = concurrent.futures.Future()

        def target() -> None:
            try:
                future.set_result(run_session(session, subscribers=subscribers, control=self.control, **run_kwargs))
            except BaseException as exc:  # noqa: BLE001 - handed to whoever waits on the future
                future.set_exception(exc)

        threading.Thread(target=target, name="labstand-run", daemon=True).start()
        return future
