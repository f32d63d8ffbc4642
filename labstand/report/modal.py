"""Modal quantities the report shows: resonance peaks, peak-picked mode shapes, MAC, model scaling.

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

from labstand.model import StripDesign
from labstand.signals.reprocess import find_frf_peaks

log = logging.getLogger(__name__)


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


def mac(phi_a: np.ndarray, phi_b: np.ndarray) -> np.ndarray:
    """Modal assurance criterion between two sets of shapes.

    Parameters
    ----------
    phi_a : ndarray, shape (n_points, n_a)
    phi_b : ndarray, shape (n_points, n_b)

    Returns
    -------
    ndarray, shape (n_a, n_b)
        ``|phi_a^H phi_b|^2 / ((phi_a^H phi_a)(phi_b^H phi_b))``, each in [0, 1].
    """
    a = np.asarray(phi_a)
    b = np.asarray(phi_b)
    if a.ndim != 2 or b.ndim != 2 or a.shape[0] != b.shape[0]:
        raise ValueError(f"mode shapes must be (n_points, n_modes) with one row count, got {a.shape} and {b.shape}")
    cross = np.abs(a.conj().T @ b) ** 2
    norms = np.outer(np.sum(np.abs(a) ** 2, axis=0), np.sum(np.abs(b) ** 2, axis=0))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(norms > 0, cross / norms, 0.0)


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


def _find_key(mapping: Any, key: str) -> Any:
    """First value stored under ``key`` anywhere in a nested mapping (depth first), else None."""
    if isinstance(mapping, Mapping):
        if key in mapping:
            return mapping[key]
        for value in mapping.values():
            found = _find_key(value, key)
            if found is not None:
                return found
    return None


@dataclass(frozen=True)
class DriveScale:
    """How to turn the model's FRF into the units of the measured one.

    Attributes
    ----------
    drive : str
        ``'pzt'`` or ``'amplifier'`` (argument of :meth:`StripModel.frf`).
    amplifier_gain : float
        Amplifier gain [V/V].
    factor : float
        Multiplier applied to the model FRF after :meth:`StripModel.frf` (1 / monitor ratio when the
        measurement is referenced to the amplifier monitor).
    explanation : str
        One sentence for the report.
    """

    drive: str
    amplifier_gain: float
    factor: float
    explanation: str


def drive_scale(reference: str, rig_config: Mapping[str, Any]) -> DriveScale:
    """Match the model's drive to the measured FRF's reference record.

    ``drive_monitor_V`` is the amplifier monitor (``monitor_ratio`` V per PZT volt, from the rig file's
    ``[amplifier]`` table); ``drive_command_V`` and ``amplifier_input_V`` (the monitor converted to
    amplifier-input volts, what ``labstand run`` writes) are per amplifier-input volt (``gain`` V/V).
    """
    amplifier = rig_config.get("amplifier") if isinstance(rig_config.get("amplifier"), Mapping) else None
    gain = _find_key(amplifier, "gain") if amplifier else _find_key(rig_config, "gain")
    gain = float(gain) if isinstance(gain, (int, float)) and gain > 0 else 50.0
    if reference == "drive_monitor_V":
        ratio = _find_key(amplifier, "monitor_ratio") if amplifier else _find_key(rig_config, "monitor_ratio")
        if isinstance(ratio, (int, float)) and ratio > 0:
            return DriveScale("pzt", gain, 1.0 / float(ratio),
                              f"measured FRF is velocity per amplifier-monitor volt; model = velocity per PZT volt "
                              f"/ monitor ratio {float(ratio):g} V/V (rig configuration)")
        return DriveScale("pzt", gain, 1.0,
                          "measured FRF is velocity per amplifier-monitor volt but the rig configuration gives no "
                          "monitor_ratio: model shown per PZT volt, so the levels may differ by that ratio")
    how = "measured through the amplifier monitor" if reference == "amplifier_input_V" else "commanded"
    return DriveScale("amplifier", gain, 1.0,
                      f"measured FRF is velocity per amplifier-input volt ({how}); model includes the amplifier "
                      f"gain {gain:g} V/V")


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
