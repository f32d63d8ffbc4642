"""Readers of external time data (numpy .npy, CSV, UFF 58/58b), all returning :class:`TimeData`."""

from labstand.io.csv_reader import read_csv_records
from labstand.io.npy_reader import read_npy_records
from labstand.io.timedata import TimeData
from labstand.io.uff_reader import read_uff_time

__all__ = ["TimeData", "read_npy_records", "read_csv_records", "read_uff_time"]
