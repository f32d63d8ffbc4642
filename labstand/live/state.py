"""What a live view knows about a run, built from its documents (:mod:`labstand.scan.hooks`).

:class:`LiveState` is plain data plus the few model evaluations a view draws against: the FE model at
the block's tension so far (nominal, or the one last fitted to an earlier block) and the mode shapes
peak-picked from the points measured so far. The browser page's worker and the notebook view both
keep one; neither draws here.
"""

from __future__ import annotations

import datetime as _dt
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from labstand.model import StripModel
from labstand import modal_view
from labstand.archive.tension import mean_tension_N

log = logging.getLogger(__name__)

#: Colours of the point statuses, on the page and in the notebook view (the report's, plus the live ones).
STATUS_COLORS = {"ok": "#1a7f37", "retried": "#e0a800", "failed": "#c62828", "measuring": "#1f6feb",
                 "pending": "#9aa4ae"}
#: FE elements of the model curves (converged to plotting accuracy, see the report).
MODEL_ELEMENTS = 128
N_MODES = 3


@dataclass
class PointState:
    """One planned point of one block, as far as the run has got."""

    block: str
    point_index: int
    x_m: float
    status: str = "pending"          # pending | measuring | ok | retried | failed
    reason: str = ""
    attempts: int = 0
    min_coherence: float = math.nan
    tension_before_N: float = math.nan
    tension_after_N: float = math.nan
    f_Hz: np.ndarray | None = None
    H1: np.ndarray | None = None
    coherence: np.ndarray | None = None
    reference: str | None = None

    @property
    def point_number(self) -> int:
        return self.point_index + 1

    @property
    def finished(self) -> bool:
        return self.status in ("ok", "retried", "failed")


@dataclass(frozen=True)
class FittedModel:
    """An FE model updated to an earlier block (``labstand.fit``), used for the blocks after it."""

    block: str
    design: Any
    input_scale: float
    sign: float


@dataclass(frozen=True)
class ModeShapesSoFar:
    """Peak-picked shapes of a block's points so far, paired with the FE modes nearest in frequency."""

    x_m: np.ndarray
    measured: np.ndarray           # (n_points, n_matched), unit max, sign of the FE shape
    measured_f_Hz: np.ndarray      # (n_matched,)
    fe_f_Hz: np.ndarray            # (n_matched,)
    fe_x_m: np.ndarray             # dense x along the strip
    fe_dense: np.ndarray           # (n_dense, n_matched), scaled like the measured shapes
    mac_diagonal: np.ndarray       # (n_matched,)
    length_m: float
    tension_N: float


def _time(text: Any) -> _dt.datetime | None:
    try:
        return _dt.datetime.fromisoformat(str(text))
    except ValueError:
        return None


def _array(value: Any) -> np.ndarray | None:
    return None if value is None else np.array(value)


@dataclass
class LiveState:
    """A run as its documents describe it. Feed every document to :meth:`apply`."""

    archive: Path | None = None
    session_name: str = ""
    simulated: bool | str = False
    x_m: tuple[float, ...] = ()
    blocks: tuple[str, ...] = ()
    tensions_N: tuple[float, ...] = ()
    band_Hz: tuple[float, float] = (0.0, math.inf)
    f_stop_Hz: float = math.inf
    max_attempts: int = 1
    session_config: dict = field(default_factory=dict)
    rig_config: dict = field(default_factory=dict)
    started: _dt.datetime | None = None
    points: dict[tuple[str, int], PointState] = field(default_factory=dict)
    current: tuple[str, int] | None = None
    current_block: str | None = None
    last_attempt: dict[str, Any] | None = None
    #: (time, tension_N, block) of every load-cell reading the documents carried
    tension_readings: list[tuple[_dt.datetime, float, str]] = field(default_factory=list)
    points_done: int = 0
    points_total: int = 0
    eta_s: float | None = None
    updated_utc: str = ""
    end: dict[str, Any] | None = None
    fitted: FittedModel | None = None
    #: counters that change when something drawn from them changes (figure caches key on them)
    n_attempts: int = 0
    n_points: int = 0
    _models: dict[tuple[str, float], StripModel] = field(default_factory=dict, repr=False)

    # ------------------------------------------------------------------ documents
    def apply(self, doc: dict[str, Any]) -> None:
        kind = doc.get("kind")
        handler = getattr(self, f"_on_{kind}", None)
        if handler is None:
            log.debug("live view: ignoring a %r document", kind)
            return
        handler(doc)
        self.updated_utc = str(doc.get("time_utc", ""))
        if "eta_s" in doc:
            self.points_done, self.points_total, self.eta_s = doc["points_done"], doc["points_total"], doc["eta_s"]

    def _on_start(self, doc: dict[str, Any]) -> None:
        self.archive = Path(doc["archive"])
        self.session_name = str(doc.get("session_name", ""))
        self.simulated = doc.get("simulated") if doc.get("simulated") == "mixed" else bool(doc.get("simulated"))
        self.x_m = tuple(float(x) for x in doc["x_m"])
        self.tensions_N = tuple(float(t) for t in doc["tensions_N"])
        self.blocks = tuple(doc["blocks"])
        self.band_Hz = (float(doc["band_Hz"][0]), float(doc["band_Hz"][1]))
        self.f_stop_Hz = float(doc.get("f_stop_Hz", math.inf))
        self.max_attempts = int(doc.get("max_attempts", 1))
        self.session_config = dict(doc.get("session_config") or {})
        self.rig_config = dict(doc.get("rig_config") or {})
        self.started = _time(doc.get("time_utc"))
        for block in self.blocks:
            for i, x in enumerate(self.x_m):
                self.points.setdefault((block, i), PointState(block=block, point_index=i, x_m=x))
        if doc.get("resumed"):
            self.load_finished_points()

    def _on_block(self, doc: dict[str, Any]) -> None:
        self.current_block = doc["block"]
        when, reading = _time(doc.get("time_utc")), doc.get("tension_reading_N")
        if when is not None and isinstance(reading, (int, float)) and math.isfinite(reading):
            self.tension_readings.append((when, float(reading), doc["block"]))

    def _on_attempt(self, doc: dict[str, Any]) -> None:
        key = (doc["block"], int(doc["point_index"]))
        point = self.points.setdefault(key, PointState(block=key[0], point_index=key[1], x_m=float(doc["x_m"])))
        point.status = "measuring"
        point.attempts = int(doc["attempt_number"])
        point.reason = "" if doc["passed"] else str(doc["reason"])
        self.current, self.current_block = key, key[0]
        self.last_attempt = dict(doc, f_Hz=_array(doc.get("f_Hz")), H1=_array(doc.get("H1")),
                                 coherence=_array(doc.get("coherence")))
        for time_key, value_key in (("started_utc", "tension_before_N"), ("finished_utc", "tension_after_N")):
            when, value = _time(doc.get(time_key)), doc.get(value_key)
            if when is not None and isinstance(value, (int, float)) and math.isfinite(value):
                self.tension_readings.append((when, float(value), key[0]))
        self.n_attempts += 1

    def _on_point(self, doc: dict[str, Any]) -> None:
        key = (doc["block"], int(doc["point_index"]))
        point = self.points.setdefault(key, PointState(block=key[0], point_index=key[1], x_m=float(doc["x_m"])))
        point.status, point.reason, point.attempts = str(doc["status"]), str(doc["reason"]), int(doc["attempts"])
        point.min_coherence = float(doc["min_coherence"])
        point.tension_before_N, point.tension_after_N = float(doc["tension_before_N"]), float(doc["tension_after_N"])
        point.f_Hz, point.H1, point.coherence = _array(doc["f_Hz"]), _array(doc["H1"]), _array(doc["coherence"])
        point.reference = doc.get("reference")
        self.n_points += 1

    def _on_end(self, doc: dict[str, Any]) -> None:
        self.end = dict(doc)
        self.current = None
        for point in self.points.values():
            if point.status == "measuring":  # the run stopped inside it: nothing of it was archived
                point.status, point.reason = "pending", "interrupted while measuring; not archived"

    def load_finished_points(self) -> None:
        """Points an earlier run already archived (a resumed run): read their FRFs from the archive."""
        from labstand.archive import SessionArchive

        archive = SessionArchive.open(self.archive)
        for block in archive.blocks():
            frfs = {int(attrs["point_index"]): frf for attrs, frf in archive.point_frfs(block, include_failed=True)}
            for s in archive.point_summaries(block):
                i = int(s["point_index"])
                point = self.points.setdefault((block, i), PointState(block=block, point_index=i, x_m=float(s["x_m"])))
                point.status, point.reason = str(s["status"]), str(s.get("reason", ""))
                point.attempts = int(s["retries"]) + 1
                point.min_coherence = float(s["min_coherence"])
                point.tension_before_N, point.tension_after_N = float(s["tension_before_N"]), float(s["tension_after_N"])
                frf = frfs.get(i)
                if frf is not None:
                    point.f_Hz, point.H1, point.coherence, point.reference = frf.f_Hz, frf.H1, frf.coherence, frf.reference
                for time_key, value_key in (("started_utc", "tension_before_N"), ("finished_utc", "tension_after_N")):
                    when = _time(s.get(time_key))
                    if when is not None and math.isfinite(float(s[value_key])):
                        self.tension_readings.append((when, float(s[value_key]), block))
                self.n_points += 1

    # ------------------------------------------------------------------ what views draw
    def block_points(self, block: str) -> list[PointState]:
        return [self.points[(block, i)] for i in range(len(self.x_m)) if (block, i) in self.points]

    def tension_of(self, block: str) -> float:
        return self.tensions_N[self.blocks.index(block)] if block in self.blocks else math.nan

    def block_tension_N(self, block: str) -> float:
        """Mean load-cell reading of the block so far, else its nominal tension [N]."""
        readings = [{"tension_before_N": v} for _, v, b in self.tension_readings if b == block]
        return mean_tension_N(readings, self.tension_of(block))

    def usable(self, block: str) -> list[PointState]:
        """Finished, not failed points of the block with an FRF, along the strip."""
        return [p for p in self.block_points(block) if p.finished and p.status != "failed" and p.H1 is not None]

    def _model(self, block: str) -> tuple[StripModel, str]:
        # the mean reading settles within a few points; a model per 0.02 N is well inside plotting accuracy
        tension = round(self.block_tension_N(block) / 0.02) * 0.02
        fitted = self.fitted if self.fitted is not None and self.fitted.block != block else None
        key = (f"fit:{fitted.block}" if fitted else "nominal", tension)
        model = self._models.get(key)
        if model is None:
            design = fitted.design.with_tension(tension) if fitted else \
                modal_view.design_for(tension, self.session_config)
            model = self._models[key] = StripModel(design, MODEL_ELEMENTS)
        label = (f"FE model updated on {fitted.block} (labstand.fit), at T = {tension:.2f} N" if fitted
                 else f"nominal FE model at T = {tension:.2f} N")
        return model, label

    def model_frf(self, block: str, x_m: float, f_Hz: np.ndarray, reference: str | None) -> tuple[str, np.ndarray]:
        """(label, model FRF in the measurement's units) at ``x_m``: nominal, or last fitted."""
        model, label = self._model(block)
        fitted = self.fitted if self.fitted is not None and self.fitted.block != block else None
        # the modal FRF (30 complex modes + static residual): milliseconds, against a banded solve per line
        if fitted is not None:
            H = model.frf(np.array([x_m]), f_Hz, drive="pzt", method="modal")[0]
            return label, fitted.sign * fitted.input_scale * H
        scale = modal_view.drive_scale(reference or "amplifier_input_V", self.rig_config)
        H = model.frf(np.array([x_m]), f_Hz, drive=scale.drive, amplifier_gain=scale.amplifier_gain, method="modal")[0]
        return label, scale.factor * H

    def plot_top_Hz(self, f_Hz: np.ndarray) -> float:
        return float(min(self.f_stop_Hz, float(f_Hz[-1])))

    def mode_shapes(self, block: str) -> ModeShapesSoFar | None:
        """Peak-picked shapes at the block's usable points so far (None with fewer than 3 points)."""
        usable = [p for p in self.usable(block) if p.f_Hz is not None]
        if len(usable) < 3 or any(p.H1.shape != usable[0].H1.shape for p in usable):
            return None
        f_Hz = usable[0].f_Hz
        H = np.vstack([p.H1 for p in usable])
        x_m = np.array([p.x_m for p in usable])
        model, _ = self._model(block)
        fe_f = model.modes(N_MODES).frequencies_Hz
        peaks = modal_view.pick_resonances(f_Hz, H, N_MODES, f_max_Hz=self.plot_top_Hz(f_Hz))
        if peaks.size == 0:
            return None
        # pair each peak with the FE mode nearest in frequency: with few points a mode can be missing
        pairs: dict[int, float] = {}
        for f in peaks:
            k = int(np.argmin(np.abs(fe_f - f)))
            if k not in pairs or abs(fe_f[k] - f) < abs(fe_f[k] - pairs[k]):
                pairs[k] = float(f)
        modes = sorted(pairs)
        picked = modal_view.quadrature_shapes(f_Hz, H, x_m, np.array([pairs[k] for k in modes]))
        fe_at_points = model.mode_shapes(x_m, N_MODES)[:, modes]
        aligned = modal_view.align_shapes(picked.shapes, fe_at_points)
        mac = np.diag(modal_view.mac_matrix(aligned, fe_at_points))
        length_m = float(model.design.length_m)
        x_dense = np.linspace(0.0, length_m, 300)
        fe_dense = model.mode_shapes(x_dense, N_MODES)[:, modes]
        peak = np.max(np.abs(fe_at_points), axis=0)
        fe_dense = fe_dense / np.where(peak > 0, peak, 1.0)
        return ModeShapesSoFar(x_m=x_m, measured=aligned, measured_f_Hz=picked.f_Hz, fe_f_Hz=fe_f[modes],
                               fe_x_m=x_dense, fe_dense=fe_dense, mac_diagonal=mac, length_m=length_m,
                               tension_N=self.block_tension_N(block))

    def tension_series(self) -> list[tuple[str, np.ndarray, np.ndarray, float]]:
        """(block, minutes since the session started, readings [N], nominal [N]) per block."""
        if not self.tension_readings:
            return []
        first = min(t for t, _, _ in self.tension_readings)
        start = min(self.started, first) if self.started is not None else first  # a resumed run has older readings
        out = []
        for block in self.blocks:
            rows = [(t, v) for t, v, b in self.tension_readings if b == block]
            if rows:
                out.append((block, np.array([(t - start).total_seconds() / 60.0 for t, _ in rows]),
                            np.array([v for _, v in rows]), self.tension_of(block)))
        return out

    @property
    def strip_length_m(self) -> float:
        """Length between the grips of the strip the session describes [m]."""
        tension_N = self.tensions_N[0] if self.tensions_N else 10.0
        return float(modal_view.design_for(tension_N, self.session_config).length_m)

    def status_counts(self, block: str) -> dict[str, int]:
        counts: dict[str, int] = {}
        for p in self.block_points(block):
            counts[p.status] = counts.get(p.status, 0) + 1
        return counts
