"""Test-session settings.

The matrices here are small (a few hundred unknowns): on a 2-core machine OpenBLAS's threads only
contend with each other (a model fit ran 3.5x slower with two threads than with one). Set before
numpy loads; an explicit setting in the environment wins.
"""

import os
import sys

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
os.environ.setdefault("MPLBACKEND", "Agg")

if "numpy" in sys.modules:  # pragma: no cover - a plugin imported numpy first; the setting came too late
    import warnings

    warnings.warn("numpy was imported before tests/conftest.py: BLAS thread limits not applied", stacklevel=1)
