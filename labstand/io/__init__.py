"""Readers of external time data (numpy .npy, CSV, UFF 58/58b), all returning :class:`TimeData`, and the
:class:`labstand.io.frfset.FrfSet` every FRF reader returns.

The readers load on first use: the CSV reader needs pandas and the UFF reader pyuff, which together take
longer to import than a model fit runs, and an archive's FRF set (``labstand.io.frfset``) needs neither.
"""

from importlib import import_module

_LAZY = {"read_csv_records": "labstand.io.csv_reader", "read_npy_records": "labstand.io.npy_reader",
         "TimeData": "labstand.io.timedata", "read_uff_time": "labstand.io.uff_reader"}

__all__ = ["TimeData", "read_npy_records", "read_csv_records", "read_uff_time"]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'labstand.io' has no attribute {name!r}")
