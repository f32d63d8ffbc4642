"""Hooks into the parts of labstand the report uses when they are installed: modal identification
(:mod:`labstand.fit`) and the LQR design (:mod:`labstand.control`).

Each hook returns its result or ``None`` with a sentence saying why, so the page can say what is
missing instead of the report failing.
"""

from __future__ import annotations

import importlib
import logging
from typing import Any, Callable

import numpy as np

from labstand.errors import LabstandError

log = logging.getLogger(__name__)


def _function(module_names: tuple[str, ...], name: str) -> tuple[Callable[..., Any] | None, str]:
    reasons = []
    for module_name in module_names:
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:
            reasons.append(f"{module_name} not importable ({exc})")
            continue
        func = getattr(module, name, None)
        if callable(func):
            return func, ""
        reasons.append(f"{module_name} has no {name}()")
    return None, "; ".join(reasons)


def identify(f_Hz: np.ndarray, H: np.ndarray, *, x_m: np.ndarray, coherence: np.ndarray | None,
             near_Hz: np.ndarray, band_Hz: tuple[float, float]) -> tuple[Any | None, str]:
    """LSCF/LSFD identification from :mod:`labstand.fit`, one pole near each of ``near_Hz``.

    Returns ``(ModalIdentification, '')`` or ``(None, reason)``.
    """
    func, why = _function(("labstand.fit", "labstand.fit.modal_id"), "identify_modes")
    if func is None:
        return None, f"modal identification unavailable: {why}"
    try:
        result = func(f_Hz, H, x_m=x_m, band_Hz=band_Hz, coherence=coherence, near_Hz=list(near_Hz))
    except (LabstandError, ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
        log.warning("modal identification failed: %s", exc)
        return None, f"modal identification failed ({type(exc).__name__}: {exc})"
    if getattr(result, "n_modes", 0) == 0:
        return None, "modal identification found no stable pole near the peaks"
    return result, ""


def fit_block(archive_dir: Any, block: str) -> tuple[Any | None, str]:
    """FE model updating of one block by :func:`labstand.fit.archive_fit.fit_archive` (load-cell tension prior).

    Returns ``(ArchiveFit, '')`` or ``(None, reason)``.
    """
    func, why = _function(("labstand.fit", "labstand.fit.archive_fit"), "fit_archive")
    if func is None:
        return None, f"model updating unavailable: {why}"
    try:
        return func(archive_dir, block=block, tension_prior="loadcell"), ""
    except (LabstandError, ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
        log.warning("model updating of %s failed: %s", block, exc)
        return None, f"model updating of {block} failed ({type(exc).__name__}: {exc})"
