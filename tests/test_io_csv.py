"""Reading CSV records in the documented layout."""

from __future__ import annotations

import numpy as np
import pytest

from labstand.errors import DataFormatError
from labstand.io import read_csv_records


def _table(n=64, fs=1000.0, records=1, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fs
    return [(t, rng.standard_normal(n), rng.standard_normal(n), rng.standard_normal(n)) for _ in range(records)]


def test_one_record_per_file_with_units_from_headers(tmp_path):
    recs = _table(records=2)
    for i, (t, d, a, b) in enumerate(recs):
        lines = ["# written by a test", "time [s],drive [V],v1 [m/s],v2 [m/s]"]
        lines += [f"{ti:.6f},{di:.17g},{ai:.17g},{bi:.17g}" for ti, di, ai, bi in zip(t, d, a, b)]
        (tmp_path / f"rec_{i + 1}.csv").write_text("\n".join(lines) + "\n")
    data = read_csv_records(tmp_path)
    assert data.fs_Hz == pytest.approx(1000.0, rel=1e-9)
    assert data.drive.shape == (2, 64) and data.responses.shape == (2, 2, 64)
    assert data.drive_unit == "V" and data.response_units == ("m/s", "m/s")
    assert data.channel_names == ("v1", "v2") and data.drive_name == "drive"
    assert np.array_equal(data.responses[1, 1], recs[1][3])


def test_record_column_and_chosen_columns(tmp_path):
    recs = _table(records=3)
    lines = ["time,record,force [N],acc [m/s^2],unused"]
    for k, (t, d, a, _) in enumerate(recs):
        lines += [f"{ti:.17g},{k},{di:.17g},{ai:.17g},0" for ti, di, ai in zip(t, d, a)]
    path = tmp_path / "all.csv"
    path.write_text("\n".join(lines) + "\n")
    data = read_csv_records(path, drive_column="force", response_columns=["acc"])
    assert data.n_records == 3 and data.n_channels == 1
    assert np.array_equal(data.drive[2], recs[2][1])
    assert data.response_units == ("m/s^2",)


def test_errors_name_file_column_and_row(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("time,drive,resp\n0.0,1,2\n0.001,x,3\n0.002,1,2\n")
    with pytest.raises(DataFormatError, match=r"bad\.csv: expected a number in column 'drive' at data row 2"):
        read_csv_records(path)
    path.write_text("t,drive,resp\n0,1,2\n")
    with pytest.raises(DataFormatError, match=r"bad\.csv: expected a time column 'time', found columns"):
        read_csv_records(path)
    path.write_text("time,record,drive,resp\n0,0,1,2\n0.001,0,1,2\n0,1,1,2\n")
    with pytest.raises(DataFormatError, match="equal length"):
        read_csv_records(path)
    path.write_text("time,drive,resp\n0,1,2\n0.001,1,2\n0.003,1,2\n0.004,1,2\n")
    with pytest.raises(DataFormatError, match="uniform sampling"):
        read_csv_records(path)
