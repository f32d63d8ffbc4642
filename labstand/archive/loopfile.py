"""Closed-loop sessions in the archive: the controller of each block and one HDF5 file per test.

Layout (format ``labstand-loop/1``; every dataset carries a ``units`` attribute)::

    control/<block>/controller.h5   attrs: format, block, tension_N, fs_Hz, design_json (the design, its check
                                    on the full model, today's design and the verdict), labstand_version
                                    datasets: A, B, C, K, L (the law run: see labstand.control.runtime),
                                    regulator_eigenvalues, estimator_eigenvalues, omega_rad_s
    control/<block>/test_<iii>.h5   attrs: format, block, test_json (what the test was), fs_Hz,
                                    vibrometer_range_m_s_per_V, amplifier_gain, status ('complete' or
                                    'stopped'), stop_json, started_utc, finished_utc, analysis_json
        runs/000 …                  one group per loop (an FRF test has one per average; a test repeated one
                                    vibrometer range coarser after an over-range keeps its first attempt's
                                    loops too); attrs attempt, vibrometer_range_m_s_per_V, stop_json,
                                    late_samples, compute_s_max, compute_s_mean
            velocity_V, drive_monitor_V   (n,) float64, V: the DAQ inputs as sampled
            command_V                     (n,) float64, V: the command computed at each sample (written for
                                          the next clock; a stopped loop's last one was not written)
            excitation_V                  (n,) float64, V: the excitation part of it
            closed                        (n,) bool: whether the controller acted at that sample

Files are written atomically (:func:`labstand.archive.atomic.write_atomic`) and never overwritten; the
journal records each one's SHA-256 (events ``control_design``, ``control_test``), checked before it is read.
"""

from __future__ import annotations

import datetime as _dt
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from labstand import __version__
from labstand.archive.atomic import write_atomic
from labstand.archive.provenance import to_jsonable
from labstand.errors import DataFormatError

LOOP_FORMAT = "labstand-loop/1"
CONTROL_DIR = "control"
CONTROLLER_FILE = "controller.h5"

_RUN_UNITS = {"velocity_V": "V", "drive_monitor_V": "V", "command_V": "V", "excitation_V": "V", "closed": "1"}


def loop_test_filename(index: int) -> str:
    return f"test_{index:03d}.h5"


@dataclass(frozen=True)
class LoopRun:
    """One loop as run: the inputs sampled, what was commanded, and how it ended.

    ``attempt`` counts the test's tries (0 first; a later one after an over-range, one vibrometer range
    coarser: ``vibrometer_range_m_s_per_V`` is this run's).
    """

    velocity_V: np.ndarray
    drive_monitor_V: np.ndarray
    command_V: np.ndarray
    excitation_V: np.ndarray
    closed: np.ndarray
    stop: Mapping[str, Any] | None = None
    late_samples: int = 0
    compute_s_max: float = 0.0
    compute_s_mean: float = 0.0
    attempt: int = 0
    vibrometer_range_m_s_per_V: float = float("nan")


@dataclass(frozen=True)
class LoopTestRecord:
    """One closed-loop test, ready for :meth:`SessionArchive.write_loop_test`.

    ``test`` is :meth:`labstand.scan.control_plan.LoopTest.as_dict`; ``analysis`` the fitted damping,
    voltages and FRFs summary (JSON-able).
    """

    block: str
    test: Mapping[str, Any]
    fs_Hz: float
    vibrometer_range_m_s_per_V: float
    amplifier_gain: float
    runs: tuple[LoopRun, ...]
    started_utc: _dt.datetime
    finished_utc: _dt.datetime
    analysis: Mapping[str, Any] = field(default_factory=dict)

    @property
    def index(self) -> int:
        return int(self.test["index"])

    @property
    def final_runs(self) -> tuple[LoopRun, ...]:
        """The loops of the last attempt (the ones analysed; earlier attempts over-ranged)."""
        last = max((r.attempt for r in self.runs), default=0)
        return tuple(r for r in self.runs if r.attempt == last)

    @property
    def stop(self) -> Mapping[str, Any] | None:
        return next((r.stop for r in self.runs if r.stop is not None), None)

    @property
    def status(self) -> str:
        return "complete" if self.stop is None else "stopped"


def _iso(value: _dt.datetime) -> str:
    return value.astimezone(_dt.timezone.utc).isoformat()


def _json(value: Any, key: str) -> str:
    return json.dumps(to_jsonable(value, key=key, nonfinite_as_null=True), sort_keys=True)


def write_controller_file(path: Path, *, block: str, tension_N: float, fs_Hz: float,
                          arrays: Mapping[str, np.ndarray], design: Mapping[str, Any]) -> None:
    """The controller of ``block`` (its matrices and the design's record), written atomically."""

    def writer(tmp: Path) -> None:
        with h5py.File(tmp, "w-") as f:
            f.attrs["format"] = LOOP_FORMAT
            f.attrs["labstand_version"] = __version__
            f.attrs["block"] = block
            f.attrs["tension_N"] = float(tension_N)
            f.attrs["fs_Hz"] = float(fs_Hz)
            f.attrs["design_json"] = _json(design, "design")
            for name, value in arrays.items():
                f.create_dataset(name, data=np.asarray(value))

    write_atomic(path, writer)


def read_controller_file(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """(matrices by name, root attributes with ``design`` parsed)."""
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("format") != LOOP_FORMAT:
                raise DataFormatError(f"{path}: not a {LOOP_FORMAT} controller file")
            arrays = {name: np.asarray(f[name]) for name in f}
            attrs = {k: (v.item() if hasattr(v, "item") else v) for k, v in f.attrs.items()}
    except OSError as exc:
        raise DataFormatError(f"{path}: unreadable HDF5 ({exc})") from exc
    attrs["design"] = json.loads(attrs.pop("design_json"))
    return arrays, attrs


def write_loop_test_file(path: Path, record: LoopTestRecord) -> None:
    """One test with every loop's raw samples, written atomically."""

    def writer(tmp: Path) -> None:
        with h5py.File(tmp, "w-") as f:
            a = f.attrs
            a["format"] = LOOP_FORMAT
            a["labstand_version"] = __version__
            a["block"] = record.block
            a["test_index"] = record.index
            a["test_json"] = _json(record.test, "test")
            a["fs_Hz"] = float(record.fs_Hz)
            a["vibrometer_range_m_s_per_V"] = float(record.vibrometer_range_m_s_per_V)
            a["amplifier_gain"] = float(record.amplifier_gain)
            a["status"] = record.status
            a["stop_json"] = _json(record.stop, "stop")
            a["started_utc"] = _iso(record.started_utc)
            a["finished_utc"] = _iso(record.finished_utc)
            a["analysis_json"] = _json(record.analysis, "analysis")
            runs = f.create_group("runs")
            for number, run in enumerate(record.runs):
                g = runs.create_group(f"{number:03d}")
                for name, unit in _RUN_UNITS.items():
                    data = np.asarray(getattr(run, name), dtype=bool if name == "closed" else np.float64)
                    ds = g.create_dataset(name, data=data)
                    ds.attrs["units"] = unit
                    ds.attrs["fs_Hz"] = float(record.fs_Hz)
                g.attrs["stop_json"] = _json(run.stop, "stop")
                g.attrs["attempt"] = int(run.attempt)
                g.attrs["vibrometer_range_m_s_per_V"] = float(run.vibrometer_range_m_s_per_V)
                g.attrs["late_samples"] = int(run.late_samples)
                g.attrs["compute_s_max"] = float(run.compute_s_max)
                g.attrs["compute_s_mean"] = float(run.compute_s_mean)

    write_atomic(path, writer)


def read_loop_test_file(path: Path) -> LoopTestRecord:
    """The test stored in ``path``, raw samples included."""
    try:
        with h5py.File(path, "r") as f:
            a = f.attrs
            if a.get("format") != LOOP_FORMAT:
                raise DataFormatError(f"{path}: not a {LOOP_FORMAT} test file (format {a.get('format')!r})")
            runs = []
            for name in sorted(f["runs"]):
                g = f["runs"][name]
                runs.append(LoopRun(**{k: np.asarray(g[k]) for k in _RUN_UNITS},
                                    stop=json.loads(g.attrs["stop_json"]), late_samples=int(g.attrs["late_samples"]),
                                    compute_s_max=float(g.attrs["compute_s_max"]),
                                    compute_s_mean=float(g.attrs["compute_s_mean"]), attempt=int(g.attrs["attempt"]),
                                    vibrometer_range_m_s_per_V=float(g.attrs["vibrometer_range_m_s_per_V"])))
            return LoopTestRecord(
                block=str(a["block"]), test=json.loads(a["test_json"]), fs_Hz=float(a["fs_Hz"]),
                vibrometer_range_m_s_per_V=float(a["vibrometer_range_m_s_per_V"]),
                amplifier_gain=float(a["amplifier_gain"]), runs=tuple(runs),
                started_utc=_dt.datetime.fromisoformat(str(a["started_utc"])),
                finished_utc=_dt.datetime.fromisoformat(str(a["finished_utc"])),
                analysis=json.loads(a["analysis_json"]))
    except (OSError, KeyError) as exc:
        raise DataFormatError(f"{path}: not a readable {LOOP_FORMAT} test file ({exc})") from exc
