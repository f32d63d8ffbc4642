"""Test-session settings.

The matrices here are small (a few hundred unknowns): on a 2-core machine OpenBLAS's threads only
contend with each other (a model fit ran 3.5x slower with two threads than with one). Set before
numpy loads; an explicit setting in the environment wins.
"""

import os
import sys

from labstand.blas import one_thread_by_default  # light: imports no numpy

one_thread_by_default()
os.environ.setdefault("MPLBACKEND", "Agg")

if "numpy" in sys.modules:  # pragma: no cover - a plugin imported numpy first; the setting came too late
    import warnings

    warnings.warn("numpy was imported before tests/conftest.py: BLAS thread limits not applied", stacklevel=1)
