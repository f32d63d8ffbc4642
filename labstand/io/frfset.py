"""The one in-memory form of FRFs that every analysis takes (identify, fit, report, export).

Every FRF reader returns a :class:`FrfSet`: an archive block, a UFF 58 file, a CSV or ``.npz`` of
FRFs, and time data reprocessed into FRFs. A new format is one reader, not five code paths.

What H is per unit of is part of the data, never guessed later: ``quantity`` says whether the
response is a displacement (receptance), a velocity (mobility) or an acceleration (accelerance)
per unit of the reference, and ``response_unit`` / ``reference_unit`` say in which units
(``'m/s'`` per ``'V'`` for the strip, ``'m/s^2'`` per ``'N'`` for an impact test ...).
"""

from __future__ import annotations

import math
import types
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from labstand.errors import ConfigError, DataFormatError

#: What the response of an FRF is, and the power of (i omega) that turns a receptance into it.
QUANTITIES: dict[str, int] = {"receptance": 0, "mobility": 1, "accelerance": 2}
#: Quantities whose kind is not known (a CSV without units, a general UFF ordinate).
UNKNOWN_QUANTITY = "unknown"
#: SI unit of each response quantity (used when a file names the quantity but not its unit).
QUANTITY_UNITS: dict[str, str] = {"receptance": "m", "mobility": "m/s", "accelerance": "m/s^2"}

_UNIT_QUANTITY = {"m": "receptance", "mm": "receptance", "um": "receptance", "µm": "receptance",
                  "m/s": "mobility", "mm/s": "mobility", "um/s": "mobility", "µm/s": "mobility",
                  "m/s^2": "accelerance", "m/s2": "accelerance", "m/s²": "accelerance", "mm/s^2": "accelerance",
                  "g": "accelerance"}


def quantity_from_unit(unit: str) -> str:
    """The response quantity a unit implies (``'m/s'`` -> ``'mobility'``), or ``'unknown'``."""
    return _UNIT_QUANTITY.get(unit.strip().replace(" ", ""), UNKNOWN_QUANTITY)


def _readonly(a: np.ndarray, dtype: type) -> np.ndarray:
    a = np.array(a, dtype=dtype, copy=True)
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class FrfDof:
    """One end of an FRF: a measured response or a reference (drive).

    Attributes
    ----------
    label : str
        How the source names it (``'point 8'``, ``'Point12:+Z'``, ``'velocity'`` ...).
    node : int or None
        Node number in the geometry (UFF), None when the source has none.
    direction : int
        UFF direction code: 0 scalar, 1..3 = +X, +Y, +Z, 4..6 rotations, negative = minus.
    """

    label: str
    node: int | None = None
    direction: int = 0

    @property
    def direction_text(self) -> str:
        names = {0: "", 1: "+X", 2: "+Y", 3: "+Z", 4: "+RX", 5: "+RY", 6: "+RZ"}
        d = names.get(abs(self.direction), f"dir{abs(self.direction)}")
        return d.replace("+", "-") if self.direction < 0 else d


@dataclass(frozen=True)
class FrfSet:
    """FRFs of several responses against one or more references, on one frequency axis.

    Attributes
    ----------
    f_Hz : ndarray, shape (n_f,)
        Frequency lines [Hz], increasing.
    H : ndarray of complex, shape (n_responses, n_references, n_f)
        ``response_unit`` per ``reference_unit``; NaN on lines without a value.
    coherence : ndarray, shape (n_responses, n_references, n_f), or None
        Ordinary coherence [1]; None when the source has none (or it means nothing, 1 average).
    quantity : str
        ``'receptance'``, ``'mobility'``, ``'accelerance'`` (see :data:`QUANTITIES`) or ``'unknown'``.
    response_unit, reference_unit : str
        Units of the response and the reference (``'m/s'``, ``'V'``; '' if unknown).
    responses, references : tuple of FrfDof
        One per row / column of ``H``.
    x_m : ndarray, shape (n_responses,), or None
        Position of each response along the structure [m] (NaN where unknown); None when no
        response has one.
    name : str
        Which part of the source this is (an archive block, a UFF load case, the file name).
    estimator : str
        ``'H1'``, ``'H2'`` or '' when the source does not say.
    source : tuple of Path
        The files read.
    metadata : mapping
        Anything else the reader knows (archive block and tension, n_averages, repairs ...).
    """

    f_Hz: np.ndarray
    H: np.ndarray
    coherence: np.ndarray | None = None
    quantity: str = UNKNOWN_QUANTITY
    response_unit: str = ""
    reference_unit: str = ""
    responses: tuple[FrfDof, ...] = ()
    references: tuple[FrfDof, ...] = ()
    x_m: np.ndarray | None = None
    name: str = ""
    estimator: str = ""
    source: tuple[Path, ...] = ()
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        where = self.where
        f = np.asarray(self.f_Hz, dtype=float)
        H = np.asarray(self.H)
        if H.ndim == 2:
            H = H[:, np.newaxis, :]
        if f.ndim != 1 or f.size < 2:
            raise DataFormatError(f"{where}: expected a frequency axis of at least 2 lines, found shape {f.shape}")
        if not np.all(np.isfinite(f)) or np.any(np.diff(f) <= 0):
            raise DataFormatError(f"{where}: expected finite, strictly increasing frequencies [Hz]")
        if H.ndim != 3 or H.shape[2] != f.size or H.shape[0] < 1 or H.shape[1] < 1:
            raise DataFormatError(f"{where}: expected H of shape (n_responses, n_references, {f.size}), "
                                  f"found {H.shape}")
        object.__setattr__(self, "f_Hz", _readonly(f, float))
        object.__setattr__(self, "H", _readonly(H, complex))
        if self.coherence is not None:
            c = np.asarray(self.coherence, dtype=float)
            if c.ndim == 2:
                c = c[:, np.newaxis, :]
            if c.shape != H.shape:
                raise DataFormatError(f"{where}: coherence has shape {c.shape}, expected {H.shape} like H")
            object.__setattr__(self, "coherence", _readonly(c, float))
        if self.quantity not in QUANTITIES and self.quantity != UNKNOWN_QUANTITY:
            raise ConfigError("unknown FRF quantity", key="quantity", value=self.quantity,
                              allowed=", ".join([*QUANTITIES, UNKNOWN_QUANTITY]))
        n_r, n_ref = H.shape[:2]
        responses = tuple(self.responses) or tuple(FrfDof(f"response{i + 1}") for i in range(n_r))
        references = tuple(self.references) or tuple(FrfDof(f"reference{j + 1}") for j in range(n_ref))
        if len(responses) != n_r or len(references) != n_ref:
            raise DataFormatError(f"{where}: {n_r} x {n_ref} FRFs but {len(responses)} responses and "
                                  f"{len(references)} references named")
        object.__setattr__(self, "responses", responses)
        object.__setattr__(self, "references", references)
        if self.x_m is not None:
            x = np.asarray(self.x_m, dtype=float).ravel()
            if x.size != n_r:
                raise DataFormatError(f"{where}: {x.size} positions for {n_r} responses")
            object.__setattr__(self, "x_m", None if np.all(np.isnan(x)) else _readonly(x, float))
        object.__setattr__(self, "source", tuple(Path(p) for p in self.source))
        object.__setattr__(self, "metadata", types.MappingProxyType(dict(self.metadata)))

    # ------------------------------------------------------------------ facts
    @property
    def where(self) -> str:
        """The source files (for error messages), with the part's name."""
        files = ", ".join(str(p) for p in self.source) or "<memory>"
        return f"{files} ({self.name})" if self.name else files

    @property
    def n_responses(self) -> int:
        return int(self.H.shape[0])

    @property
    def n_references(self) -> int:
        return int(self.H.shape[1])

    @property
    def n_f(self) -> int:
        return int(self.f_Hz.size)

    @property
    def df_Hz(self) -> float:
        """Frequency line spacing [Hz] (the median step, for an axis read from text)."""
        return float(np.median(np.diff(self.f_Hz)))

    @property
    def unit_text(self) -> str:
        """``'(m/s)/V'``: the unit of H."""
        resp = self.response_unit or "response unit"
        ref = self.reference_unit or "reference unit"
        return f"({resp})/{ref}" if "/" in resp else f"{resp}/{ref}"

    def response_labels(self) -> list[str]:
        return [r.label for r in self.responses]

    def matrix(self, reference: int = 0) -> tuple[np.ndarray, np.ndarray | None]:
        """(H, coherence) of one reference, shapes (n_responses, n_f) each (coherence may be None)."""
        if not -self.n_references <= reference < self.n_references:
            raise ConfigError("no such reference", key="reference", value=reference,
                              allowed=f"0 .. {self.n_references - 1}")
        coh = None if self.coherence is None else self.coherence[:, reference, :]
        return self.H[:, reference, :], coh

    # ------------------------------------------------------------------ derived sets
    def band(self, f_lo_Hz: float, f_hi_Hz: float) -> "FrfSet":
        """The same FRFs restricted to f_lo <= f <= f_hi [Hz]."""
        keep = (self.f_Hz >= f_lo_Hz) & (self.f_Hz <= f_hi_Hz)
        if keep.sum() < 2:
            raise ConfigError("the band keeps fewer than 2 frequency lines", key="--band",
                              value=f"{f_lo_Hz:g} {f_hi_Hz:g}",
                              allowed=f"a band inside {self.f_Hz[0]:g} .. {self.f_Hz[-1]:g} Hz")
        return replace(self, f_Hz=self.f_Hz[keep], H=self.H[:, :, keep],
                       coherence=None if self.coherence is None else self.coherence[:, :, keep])

    def with_positions(self, x_m: Sequence[float]) -> "FrfSet":
        """The same FRFs with the response positions [m] given (e.g. from ``--x-mm``)."""
        x = np.asarray(x_m, dtype=float).ravel()
        if x.size != self.n_responses or not np.all(np.isfinite(x)):
            raise ConfigError(f"expected {self.n_responses} finite positions, one per response", key="--x-mm",
                              value=x.size)
        return replace(self, x_m=x)

    def as_quantity(self, quantity: str) -> "FrfSet":
        """The FRFs converted to another response quantity, multiplying by (i 2 pi f)^k.

        Raises
        ------
        DataFormatError
            If this set's quantity is unknown.
        """
        if quantity == self.quantity:
            return self
        if quantity not in QUANTITIES:
            raise ConfigError("unknown FRF quantity", key="quantity", value=quantity, allowed=", ".join(QUANTITIES))
        if self.quantity not in QUANTITIES:
            raise DataFormatError(f"{self.where}: the FRFs do not say what their response is (displacement, "
                                  f"velocity or acceleration), so they cannot be converted to {quantity}")
        k = QUANTITIES[quantity] - QUANTITIES[self.quantity]
        with np.errstate(divide="ignore", invalid="ignore"):
            factor = (2j * np.pi * self.f_Hz) ** k
            H = self.H * factor[np.newaxis, np.newaxis, :]
        H[:, :, ~np.isfinite(factor)] = np.nan
        unit = QUANTITY_UNITS[quantity] if self.response_unit in ("", QUANTITY_UNITS[self.quantity]) else \
            f"{self.response_unit}*(1/s)^{k}" if k > 0 else f"{self.response_unit}*s^{-k}"
        return replace(self, H=H, quantity=quantity, response_unit=unit)

    def summary(self) -> dict[str, Any]:
        """What the set is, for JSON and the report header."""
        return {"name": self.name, "source": [str(p) for p in self.source], "n_responses": self.n_responses,
                "n_references": self.n_references, "n_lines": self.n_f, "f_min_Hz": float(self.f_Hz[0]),
                "f_max_Hz": float(self.f_Hz[-1]), "df_Hz": self.df_Hz, "quantity": self.quantity,
                "response_unit": self.response_unit, "reference_unit": self.reference_unit,
                "estimator": self.estimator or None, "has_coherence": self.coherence is not None,
                "x_mm": None if self.x_m is None else [None if math.isnan(x) else 1e3 * x for x in self.x_m],
                "responses": self.response_labels(), "references": [r.label for r in self.references]}


def check_same_axis(sets: Sequence[FrfSet]) -> None:
    """Raise DataFormatError unless every set has the first one's frequency axis."""
    first = sets[0]
    for other in sets[1:]:
        if other.f_Hz.shape != first.f_Hz.shape or not np.allclose(other.f_Hz, first.f_Hz, rtol=1e-9, atol=0.0):
            raise DataFormatError(f"{other.where}: frequency axis differs from {first.where} "
                                  f"({other.n_f} lines vs {first.n_f})")
