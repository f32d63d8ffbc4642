"""Reading .npy records: the real impact-hammer files and malformed inputs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from labstand.errors import DataFormatError
from labstand.io import TimeData, read_npy_records

REALDATA = Path(__file__).resolve().parents[1].parent / "shared" / "realdata"
IMPACT = REALDATA / "impact_hammer"
needs_impact = pytest.mark.skipif(not IMPACT.is_dir(), reason=f"real data not present at {IMPACT}")


@needs_impact
def test_reads_the_impact_hammer_directory_in_record_order():
    data = read_npy_records(IMPACT, drive_unit="N", response_units=("m/s^2",))
    assert isinstance(data, TimeData)
    assert data.fs_Hz == 25600.0
    assert data.drive.shape == (5, 25600) and data.responses.shape == (5, 1, 25600)
    assert [p.name for p in data.source] == [f"measurements_{i}.npy" for i in range(1, 6)]
    raw = np.load(IMPACT / "measurements_3.npy")
    assert np.array_equal(data.drive[2], raw[1]) and np.array_equal(data.responses[2, 0], raw[2])
    assert data.drive_unit == "N" and data.response_units == ("m/s^2",)
    assert data.duration_s == pytest.approx(1.0)
    with pytest.raises(ValueError):
        data.drive[0, 0] = 1.0


@needs_impact
def test_a_list_of_files_keeps_the_given_order():
    files = [IMPACT / "measurements_5.npy", IMPACT / "measurements_1.npy"]
    data = read_npy_records(files)
    assert data.n_records == 2
    assert np.array_equal(data.drive[0], np.load(files[0])[1])


def _write(path: Path, arr: np.ndarray) -> Path:
    np.save(path, arr)
    return path


def test_output_only_and_explicit_rate(tmp_path):
    arr = np.random.default_rng(0).standard_normal((2, 100))
    data = read_npy_records(_write(tmp_path / "a.npy", arr), time_row=None, drive_row=None, fs_Hz=500.0)
    assert data.drive is None and data.responses.shape == (1, 2, 100) and data.fs_Hz == 500.0


def test_errors_name_the_file_and_what_was_expected(tmp_path):
    t = np.arange(100) / 1000.0
    good = np.stack([t, np.sin(t), np.cos(t)])
    jittered = good.copy(); jittered[0, 50] += 0.5e-3
    short = good[:, :80]
    p_jit = _write(tmp_path / "jitter.npy", jittered)
    with pytest.raises(DataFormatError, match=r"jitter\.npy.*uniform sampling"):
        read_npy_records(p_jit)
    p_good, p_short = _write(tmp_path / "r1.npy", good), _write(tmp_path / "r2.npy", short)
    with pytest.raises(DataFormatError, match=r"r2\.npy: expected 3 rows x 100 samples"):
        read_npy_records([p_good, p_short])
    with pytest.raises(DataFormatError, match=r"r1\.npy: drive_row 5 not present"):
        read_npy_records(p_good, drive_row=5)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataFormatError, match=r"empty: expected \.npy files in this directory, found none"):
        read_npy_records(tmp_path / "empty")
    bad = tmp_path / "text.npy"; bad.write_text("not numpy")
    with pytest.raises(DataFormatError, match=r"text\.npy: expected a numpy \.npy array"):
        read_npy_records(bad)
    with pytest.raises(DataFormatError, match="no such file"):
        read_npy_records(tmp_path / "missing.npy")
