"""Time windows for FRF estimation, with the corrections a modal engineer needs.

- ``rectangular``: no window; right for a burst whose response decays inside the record.
- ``hann``: for continuous (random, periodic-chirp) records; amplitude correction N/sum(w) = 2 and
  energy correction sqrt(N/sum(w^2)) = sqrt(8/3) are reported. Periodic (DFT-even) by default;
  ``symmetric=True`` gives numpy's ``np.hanning`` (what pyFRF uses).
- ``exponential``: w = exp(-sigma t) on drive *and* response. Applying the same exponential to both
  channels is exact: y(t)w(t) = int h(tau) w(tau) f(t - tau) w(t - tau) dtau, so the estimated
  FRF is that of the structure with every pole shifted by -sigma. ``sigma`` [1/s] is reported so
  the added damping can be removed from identified poles (zeta_added = sigma / omega_n).
- ``force``: for impact / short-burst drive: the drive is kept for the first ``force_fraction`` of
  the record and zeroed after it (removing noise recorded while the drive is silent); the
  response is not windowed unless ``exp_end_value`` is also given, in which case the exponential
  multiplies both channels as above.

Text form (for CLI and session files): ``rectangular`` | ``none`` | ``hann`` | ``hann:symmetric``
| ``exponential:END`` | ``force:FRACTION`` | ``force:FRACTION,exponential:END``, where END is the
window value at the last sample of the record (0 < END < 1) and FRACTION is in (0, 1].
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from labstand.errors import ConfigError

logger = logging.getLogger(__name__)

WindowKind = Literal["rectangular", "hann", "exponential", "force"]
WINDOW_KINDS: tuple[str, ...] = ("rectangular", "hann", "exponential", "force")
DEFAULT_EXP_END_VALUE = 0.01
_TEXT_FORMS = ("rectangular, none, hann, hann:symmetric, exponential:END, force:FRACTION, "
               "force:FRACTION,exponential:END")


@dataclass(frozen=True)
class WindowSpec:
    """A window choice for :func:`labstand.signals.frf.estimate_frf`.

    Parameters
    ----------
    kind
        One of ``'rectangular'``, ``'hann'``, ``'exponential'``, ``'force'``.
    exp_end_value
        Exponential window value at the last sample of the record (0 < value < 1). Required
        meaning for ``'exponential'`` (``None`` means 0.01); optional extra for ``'force'``.
    force_fraction
        Part of the record where the drive is kept by the force window, in (0, 1].
    symmetric
        Hann only: symmetric (``np.hanning``) instead of periodic.
    """

    kind: WindowKind = "rectangular"
    exp_end_value: float | None = None
    force_fraction: float = 0.1
    symmetric: bool = False

    def __post_init__(self) -> None:
        if self.kind not in WINDOW_KINDS:
            raise ConfigError("unknown window", key="window", value=self.kind,
                              allowed=", ".join(WINDOW_KINDS))
        if self.exp_end_value is not None and not (0.0 < self.exp_end_value < 1.0):
            raise ConfigError("exponential end value out of range", key="window.exp_end_value",
                              value=self.exp_end_value, allowed="0 < value < 1")
        if self.exp_end_value is not None and self.kind not in ("exponential", "force"):
            raise ConfigError("exp_end_value only applies to exponential and force windows",
                              key="window.exp_end_value", value=self.exp_end_value,
                              allowed="None for rectangular and hann")
        if not (0.0 < self.force_fraction <= 1.0):
            raise ConfigError("force window fraction out of range", key="window.force_fraction",
                              value=self.force_fraction, allowed="0 < fraction <= 1")

    @classmethod
    def parse(cls, text: "str | WindowSpec") -> "WindowSpec":
        """Build a window from its text form (see the module docstring); a WindowSpec passes through."""
        if isinstance(text, WindowSpec):
            return text
        if not isinstance(text, str):
            raise ConfigError("window must be a text form or a WindowSpec", key="window",
                              value=text, allowed=_TEXT_FORMS)
        kind: str | None = None
        exp_end: float | None = None
        fraction = 0.1
        symmetric = False
        for part in [p.strip().lower() for p in text.split(",") if p.strip()]:
            name, _, arg = part.partition(":")
            try:
                if name in ("rectangular", "none", "boxcar") and not arg:
                    kind = kind or "rectangular"
                elif name in ("hann", "hanning"):
                    kind = "hann"
                    if arg and arg != "symmetric":
                        raise ValueError(arg)
                    symmetric = arg == "symmetric"
                elif name == "exponential":
                    kind = kind if kind == "force" else "exponential"
                    exp_end = float(arg) if arg else DEFAULT_EXP_END_VALUE
                elif name == "force":
                    kind = "force"
                    fraction = float(arg) if arg else fraction
                else:
                    raise ValueError(name)
            except ValueError:
                raise ConfigError("cannot understand window", key="window", value=text,
                                  allowed=_TEXT_FORMS) from None
        if kind is None:
            raise ConfigError("empty window", key="window", value=text, allowed=_TEXT_FORMS)
        return cls(kind=kind, exp_end_value=exp_end, force_fraction=fraction,  # type: ignore[arg-type]
                   symmetric=symmetric)

    @property
    def text(self) -> str:
        """The text form that :meth:`parse` turns back into this window."""
        if self.kind == "rectangular":
            return "rectangular"
        if self.kind == "hann":
            return "hann:symmetric" if self.symmetric else "hann"
        if self.kind == "exponential":
            return f"exponential:{self._end_value():g}"
        text = f"force:{self.force_fraction:g}"
        if self.exp_end_value is not None:
            text += f",exponential:{self.exp_end_value:g}"
        return text

    def _end_value(self) -> float:
        return DEFAULT_EXP_END_VALUE if self.exp_end_value is None else self.exp_end_value

    @property
    def has_exponential(self) -> bool:
        """True if an exponential multiplies both channels."""
        return self.kind == "exponential" or (self.kind == "force" and self.exp_end_value is not None)

    def decay_rate_1_per_s(self, n_samples: int, fs_Hz: float) -> float:
        """Decay rate sigma [1/s] the exponential adds to every pole (0 without exponential).

        The window reaches ``exp_end_value`` at sample n_samples - 1, so
        sigma = -ln(end) fs / (n_samples - 1).
        """
        if not self.has_exponential:
            return 0.0
        return -math.log(self._end_value()) * fs_Hz / (n_samples - 1)

    def arrays(self, n_samples: int) -> tuple[np.ndarray, np.ndarray]:
        """The drive window and the response window for a segment of ``n_samples``.

        Returns
        -------
        (drive_window, response_window), each numpy.ndarray of shape (n_samples,)
        """
        n = int(n_samples)
        if self.kind == "rectangular":
            ones = np.ones(n)
            return ones, ones
        if self.kind == "hann":
            w = np.hanning(n) if self.symmetric else 0.5 - 0.5 * np.cos(2.0 * np.pi * np.arange(n) / n)
            return w, w
        exp_w = np.ones(n)
        if self.has_exponential:
            exp_w = np.exp(math.log(self._end_value()) * np.arange(n) / (n - 1))
        if self.kind == "exponential":
            return exp_w, exp_w
        force = np.zeros(n)
        force[: max(1, int(self.force_fraction * n))] = 1.0
        return force * exp_w, exp_w


def amplitude_correction(w: np.ndarray) -> float:
    """Factor N / sum(w) that restores the amplitude of a sine under window ``w``."""
    return float(len(w) / np.sum(w))


def energy_correction(w: np.ndarray) -> float:
    """Factor sqrt(N / sum(w^2)) that restores the energy (RMS) of a broadband signal under ``w``."""
    return float(math.sqrt(len(w) / np.sum(w * w)))
