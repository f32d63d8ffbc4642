"""FRFs in numpy ``.npz`` files, as ``labstand reprocess --out FILE.npz`` writes them.

Keys: ``f_Hz`` (n_f,) [Hz]; ``H1`` and/or ``H2`` (n_responses, n_f) complex (or ``H`` for one
estimator); ``coherence`` (n_responses, n_f), optional; ``labels`` (n_responses,) text; ``x_m``
(n_responses,) [m], NaN where unknown; ``estimator`` ('H1' or 'H2', the one a reader takes by
default); ``window``; ``quantity``, ``response_unit``, ``reference_unit``, ``name`` (written since
labstand 0.1; older files read with the units unknown). ``n_averages`` (n_responses,): averages
behind each FRF, optional.
"""

from __future__ import annotations

import logging
import zipfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from labstand.errors import DataFormatError
from labstand.io.frfset import UNKNOWN_QUANTITY, FrfDof, FrfSet, quantity_from_unit
from labstand.io.sources import PathLike

logger = logging.getLogger(__name__)


def _text(files: Mapping[str, np.ndarray], key: str, default: str = "") -> str:
    if key not in files:
        return default
    return str(np.asarray(files[key]).reshape(-1)[0]) if np.asarray(files[key]).size else default


def read_npz_frfs(source: PathLike, *, estimator: str | None = None) -> FrfSet:
    """Read the FRFs of an ``.npz`` file (layout in the module docstring).

    Parameters
    ----------
    estimator
        ``'H1'`` or ``'H2'``; default the file's ``estimator`` (else H1, else ``H``).

    Raises
    ------
    DataFormatError
        Naming the file: not an npz archive, missing ``f_Hz`` or FRF key, shapes that disagree.
    """
    path = Path(source)
    if not path.is_file():
        raise DataFormatError(f"{path}: no such file")
    try:
        with np.load(path, allow_pickle=False) as npz:
            files = {k: npz[k] for k in npz.files}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
        raise DataFormatError(f"{path}: expected a numpy .npz archive, could not read it: {exc}") from exc
    if "f_Hz" not in files:
        raise DataFormatError(f"{path}: expected key 'f_Hz' (frequency lines [Hz]), found keys {sorted(files)}")
    wanted = estimator or _text(files, "estimator", "H1")
    key = wanted if wanted in files else ("H" if "H" in files else None)
    if key is None:
        raise DataFormatError(f"{path}: expected FRFs under key '{wanted}' (or 'H'), found keys {sorted(files)}")
    H = np.asarray(files[key])
    if H.dtype.kind not in "cf" or H.ndim not in (1, 2):
        raise DataFormatError(f"{path}: '{key}' must be a (n_responses, n_f) numeric array, found {H.dtype} {H.shape}")
    H = np.atleast_2d(H)
    n = H.shape[0]
    labels = [str(v) for v in np.asarray(files.get("labels", [f"response{i + 1}" for i in range(n)])).ravel()]
    if len(labels) != n:
        raise DataFormatError(f"{path}: {len(labels)} labels for {n} FRFs")
    coherence = files.get("coherence")
    x_m = files.get("x_m")
    response_unit = _text(files, "response_unit")
    metadata = {"format": "npz", "window": _text(files, "window"), "keys": tuple(sorted(files))}
    if "n_averages" in files:
        metadata["n_averages"] = tuple(int(v) for v in np.asarray(files["n_averages"]).ravel())
    logger.info("read %s: %d FRFs (%s)", path, n, key)
    return FrfSet(f_Hz=files["f_Hz"], H=H, coherence=None if coherence is None else np.atleast_2d(coherence),
                  quantity=_text(files, "quantity") or quantity_from_unit(response_unit) or UNKNOWN_QUANTITY,
                  response_unit=response_unit, reference_unit=_text(files, "reference_unit"),
                  responses=tuple(FrfDof(label) for label in labels), references=(FrfDof("reference"),),
                  x_m=None if x_m is None else np.asarray(x_m, dtype=float), name=_text(files, "name") or path.stem,
                  estimator=key if key in ("H1", "H2") else "", source=(path,), metadata=metadata)


def write_npz_frfs(path: PathLike, frf_set: FrfSet, *, other_estimates: Mapping[str, np.ndarray] | None = None,
                   window: str = "", n_averages: np.ndarray | None = None) -> Path:
    """Write the first reference of ``frf_set`` (and e.g. the other estimator's H) in the layout above."""
    H, coh = frf_set.matrix(0)
    arrays: dict[str, np.ndarray] = {
        "f_Hz": frf_set.f_Hz, frf_set.estimator or "H": H, "labels": np.array(frf_set.response_labels()),
        "x_m": np.full(frf_set.n_responses, np.nan) if frf_set.x_m is None else frf_set.x_m,
        "estimator": np.array(frf_set.estimator or "H"), "window": np.array(window),
        "quantity": np.array(frf_set.quantity), "response_unit": np.array(frf_set.response_unit),
        "reference_unit": np.array(frf_set.reference_unit), "name": np.array(frf_set.name)}
    if coh is not None:
        arrays["coherence"] = coh
    if n_averages is not None:
        arrays["n_averages"] = np.asarray(n_averages, dtype=int)
    for key, value in (other_estimates or {}).items():
        arrays[key] = np.asarray(value)
    path = Path(path)
    np.savez(path, **arrays)  # type: ignore[arg-type]
    return path
