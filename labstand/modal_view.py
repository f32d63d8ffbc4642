"""Measured modes against the model, as the report and the live view show them: resonance peaks,
peak-picked mode shapes, MAC, and the model's scaling to the FRF's units.

A module of its own, light to import (numpy, the model, the peak finder): the live page's worker
process needs these and nothing else of :mod:`labstand.report` or :mod:`labstand.fit`.

Peak-picked mode shapes (used when :mod:`labstand.fit` has no identification to offer)
-------------------------------------------------------------------------------------
At a lightly damped resonance ``f_r`` the receptance ``X/u = H/(i*omega)`` of every point is
dominated by one mode, ``X/u ~ phi(x) phi_a / (2 i zeta omega_r^2)``: all points share one phase and
the amplitudes are proportional to the mode shape. So the shape is read at the peak line of the
point-averaged |H| as the *quadrature* component of the receptance. Instead of assuming the phase
is exactly -90 deg (the imaginary part), the component is taken along the dominant phase across
points (the first principal direction of the complex values in the plane), which equals the
imaginary part for an ideal chain and stays right when the chain adds a common phase lag
(anti-alias filter, amplifier, vibrometer decoder delay). The sign is arbitrary and is aligned
with the FE shape before plotting.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from labstand.archive.records import FRF_REFERENCES
from labstand.errors import ConfigError, DataFormatError
from labstand.model import DEFAULT_AMPLIFIER_GAIN, StripDesign
from labstand.signals.reprocess import find_frf_peaks

log = logging.getLogger(__name__)

#: Amplifier monitor volts per PZT volt when the rig configuration does not say [V/V].
DEFAULT_MONITOR_RATIO = 0.01


def mac_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """MAC between every column of ``a`` and every column of ``b``.

    MAC_ij = |a_i^H b_j|^2 / ((a_i^H a_i)(b_j^H b_j)), in [0, 1]; insensitive to scale and sign.

    Parameters
    ----------
    a : (n_points, n_a) real or complex shapes at the same points as ``b``
    b : (n_points, n_b)

    Returns
    -------
    (n_a, n_b) real

    One MAC for the fit (:func:`labstand.fit.mac_matrix` is this function) and the views.
    """
    A = np.atleast_2d(np.asarray(a))
    B = np.atleast_2d(np.asarray(b))
    if A.ndim == 2 and A.shape[0] == 1 and B.shape[0] != 1:
        A = A.T
    if B.ndim == 2 and B.shape[0] == 1 and A.shape[0] != 1:
        B = B.T
    if A.shape[0] != B.shape[0]:
        raise ValueError(f"shapes must be given at the same points: {A.shape[0]} vs {B.shape[0]} rows")
    cross = np.abs(A.conj().T @ B) ** 2
    na = np.sum(np.abs(A) ** 2, axis=0)
    nb = np.sum(np.abs(B) ** 2, axis=0)
    den = np.outer(na, nb)
    return np.divide(cross, den, out=np.zeros_like(cross, dtype=float), where=den > 0)




def _amplifier_config(rig: Mapping[str, Any]) -> Mapping[str, Any]:
    amp = rig.get("amplifier") if isinstance(rig, Mapping) else None
    return amp if isinstance(amp, Mapping) else {}


def input_scale_for(reference: str, rig_config: Mapping[str, Any]) -> float:
    """PZT volts per volt of the FRF's reference (labstand.archive.FRF_REFERENCES), from the archived
    rig configuration: 1/monitor_ratio for monitor volts, the gain for amplifier-input volts."""
    amp = _amplifier_config(rig_config)
    if reference == "drive_monitor_V":
        ratio = float(amp.get("monitor_ratio", DEFAULT_MONITOR_RATIO))
        if "monitor_ratio" not in amp:
            log.warning("rig configuration has no amplifier.monitor_ratio; assuming %g", ratio)
        if not ratio > 0:
            raise ConfigError("monitor ratio must be positive", key="rig_config.amplifier.monitor_ratio",
                              value=ratio, allowed="> 0 V/V")
        return 1.0 / ratio
    if reference in ("drive_command_V", "amplifier_input_V"):
        gain = float(amp.get("gain", DEFAULT_AMPLIFIER_GAIN))
        if "gain" not in amp:
            log.warning("rig configuration has no amplifier.gain; assuming %g", gain)
        return gain
    raise DataFormatError(f"unknown FRF reference {reference!r}; expected one of {', '.join(FRF_REFERENCES)}")


@dataclass(frozen=True)
class PickedModes:
    """Resonances picked from a block's FRFs.

    Attributes
    ----------
    f_Hz : ndarray, shape (n_modes,)
        Frequency of each picked peak line [Hz], increasing.
    shapes : ndarray, shape (n_points, n_modes)
        Real mode-shape components per point (arbitrary scale, unit max |.|) [1].
    x_m : ndarray, shape (n_points,)
        Point positions [m].
    method : str
        How the shapes were obtained (shown in the report).
    """

    f_Hz: np.ndarray
    shapes: np.ndarray
    x_m: np.ndarray
    method: str


def pick_resonances(f_Hz: np.ndarray, H: np.ndarray, n_modes: int = 3, *, f_min_Hz: float = 5.0,
                    f_max_Hz: float | None = None, prominence_dB: float = 6.0) -> np.ndarray:
    """The ``n_modes`` most prominent peaks of the point-averaged |H|, returned in increasing frequency [Hz].

    Parameters
    ----------
    f_Hz : ndarray, shape (n_f,)
    H : ndarray, shape (n_points, n_f)
        FRFs of the block [(m/s)/V].
    """
    mag = np.abs(np.asarray(H))
    finite = np.isfinite(mag)
    # mean over the points that have the line (0 Hz is NaN everywhere when the mean was removed)
    mean_mag = np.where(finite, mag, 0.0).sum(axis=0) / np.maximum(finite.sum(axis=0), 1)
    mean_mag[~finite.any(axis=0)] = np.nan
    peaks = find_frf_peaks(f_Hz, mean_mag, prominence_dB=prominence_dB, f_min_Hz=f_min_Hz, f_max_Hz=f_max_Hz)
    strongest = sorted(peaks, key=lambda p: p.prominence_dB, reverse=True)[:n_modes]
    return np.array(sorted(p.f_Hz for p in strongest), dtype=float)


def quadrature_shapes(f_Hz: np.ndarray, H: np.ndarray, x_m: np.ndarray, peak_f_Hz: np.ndarray) -> PickedModes:
    """Peak-picked real mode shapes at the given peak frequencies (see the module docstring).

    Parameters
    ----------
    f_Hz : ndarray, shape (n_f,)
    H : ndarray, shape (n_points, n_f)
        Velocity per drive volt [(m/s)/V].
    x_m : ndarray, shape (n_points,)
    peak_f_Hz : ndarray, shape (n_modes,)
    """
    f = np.asarray(f_Hz, dtype=float)
    H = np.asarray(H)
    shapes = np.zeros((H.shape[0], len(peak_f_Hz)))
    for k, fk in enumerate(peak_f_Hz):
        i = int(np.argmin(np.abs(f - fk)))
        receptance = H[:, i] / (2j * np.pi * f[i])
        receptance = np.where(np.isfinite(receptance), receptance, 0.0)
        plane = np.column_stack([receptance.real, receptance.imag])
        # first right singular vector = dominant phase direction in the complex plane
        _, _, vt = np.linalg.svd(plane, full_matrices=False)
        shape = plane @ vt[0]
        peak = np.max(np.abs(shape))
        shapes[:, k] = shape / peak if peak > 0 else shape
    method = ("peak picking: quadrature component of the receptance H/(i 2 pi f) at the peak line of the "
              "point-averaged |H|, taken along the dominant phase across points")
    return PickedModes(f_Hz=np.asarray(peak_f_Hz, dtype=float), shapes=shapes, x_m=np.asarray(x_m, dtype=float),
                       method=method)


def align_shapes(measured: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Scale each measured column to unit max |.| with the sign that best matches the reference column.

    Both have shape (n_points, n_modes); the reference is sampled at the same points.
    """
    out = np.array(measured, dtype=float, copy=True)
    for k in range(out.shape[1]):
        peak = np.max(np.abs(out[:, k]))
        if peak > 0:
            out[:, k] /= peak
        if np.dot(out[:, k], reference[:, k]) < 0:
            out[:, k] *= -1.0
    return out


@dataclass(frozen=True)
class DriveScale:
    """How to turn the model's FRF into the units of the measured one.

    Attributes
    ----------
    drive : str
        ``'pzt'`` (argument of :meth:`StripModel.frf`): the model is computed per PZT volt.
    amplifier_gain : float
        Amplifier gain [V/V] (passed along; unused with ``drive='pzt'``).
    factor : float
        PZT volts per volt of the FRF's reference [V/V], multiplied onto the model FRF: the same
        number :func:`input_scale_for` gives the fit, so the nominal and
        the updated model of one figure are scaled alike.
    explanation : str
        One sentence for the report.
    """

    drive: str
    amplifier_gain: float
    factor: float
    explanation: str


def drive_scale(reference: str, rig_config: Mapping[str, Any]) -> DriveScale:
    """Match the model's drive to the measured FRF's reference record (labstand.archive.FRF_REFERENCES).

    ``drive_monitor_V`` is the amplifier monitor (``monitor_ratio`` V per PZT volt, from the rig file's
    ``[amplifier]`` table); ``drive_command_V`` and ``amplifier_input_V`` (the monitor converted to
    amplifier-input volts, what ``labstand run`` writes) are per amplifier-input volt (``gain`` V/V).
    A missing ``gain`` or ``monitor_ratio`` takes the fit's default, and the explanation says so.
    """
    amplifier = rig_config.get("amplifier") if isinstance(rig_config, Mapping) else None
    amplifier = amplifier if isinstance(amplifier, Mapping) else {}
    factor = input_scale_for(reference, rig_config)
    gain = float(amplifier.get("gain", DEFAULT_AMPLIFIER_GAIN))
    if reference == "drive_monitor_V":
        source = "rig configuration" if "monitor_ratio" in amplifier else \
            "ASSUMED: the rig configuration gives no amplifier.monitor_ratio"
        return DriveScale("pzt", gain, factor,
                          f"measured FRF is velocity per amplifier-monitor volt; model = velocity per PZT volt "
                          f"/ monitor ratio {1.0 / factor:g} V/V ({source})")
    how = "measured through the amplifier monitor" if reference == "amplifier_input_V" else "commanded"
    source = "" if "gain" in amplifier else "; ASSUMED: the rig configuration gives no amplifier.gain"
    return DriveScale("pzt", gain, factor,
                      f"measured FRF is velocity per amplifier-input volt ({how}); model includes the amplifier "
                      f"gain {factor:g} V/V{source}")


def design_for(tension_N: float, session_config: Mapping[str, Any]) -> StripDesign:
    """The FE design for a block: the default strip at the given tension, with any ``strip`` table of
    the session configuration applied (only keys that are StripDesign fields, numbers only)."""
    design = StripDesign()
    strip = session_config.get("strip") if isinstance(session_config, Mapping) else None
    if isinstance(strip, Mapping):
        names = {f.name for f in dataclasses.fields(StripDesign)}
        overrides = {k: float(v) for k, v in strip.items()
                     if k in names and k != "tension_N" and isinstance(v, (int, float)) and not isinstance(v, bool)}
        if overrides:
            design = dataclasses.replace(design, **overrides)
    return design.with_tension(float(tension_N))
