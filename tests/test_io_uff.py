"""Reading UFF 58/58b time histories from files real acquisition systems wrote."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from labstand.errors import DataFormatError
from labstand.io import read_uff_time

UFF = Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "uff"
pytestmark = pytest.mark.skipif(not UFF.is_dir(), reason=f"real data not present at {UFF}")


def test_binary_58b_accelerations():
    data = read_uff_time(UFF / "accel_time_58b.uff")
    assert data.fs_Hz == 3200.0
    assert data.responses.shape == (1, 4, 222400)
    assert data.drive is None
    assert data.channel_names == ("1+Z", "2+Z", "3+Z", "1+Z")
    assert data.response_units == ("m/s2",) * 4
    assert data.duration_s == pytest.approx(69.5)
    assert data.metadata["repairs"] == ()


def test_malformed_header_file_is_repaired_to_the_same_data():
    good = read_uff_time(UFF / "accel_time_58b.uff")
    fixed = read_uff_time(UFF / "accel_time_58b_malformed_header.uff")
    assert np.array_equal(good.responses, fixed.responses)
    assert len(fixed.metadata["repairs"]) == 4
    assert all("between the binary data and the end tag" in r for r in fixed.metadata["repairs"])


def test_ascii_and_binary_versions_of_one_record_agree():
    ascii_ = read_uff_time(UFF / "mic_time_58_ascii.uff")
    binary = read_uff_time(UFF / "mic_time_58b_binary.uff")
    assert ascii_.responses.shape == binary.responses.shape == (1, 1, 79292)
    assert ascii_.response_units == ("Pa",)
    assert ascii_.fs_Hz == pytest.approx(65536.0, rel=1e-5)
    # ASCII holds 6 significant digits, the binary file single precision
    assert np.allclose(ascii_.responses, binary.responses, rtol=1e-5, atol=1e-7)


def test_catman_file_with_short_last_line():
    data = read_uff_time(UFF / "catman_time_short.uff")
    assert data.responses.shape == (1, 1, 13)
    assert data.fs_Hz == 20000.0
    assert data.responses[0, 0, 0] == pytest.approx(-3.81956)
    assert data.responses[0, 0, -1] == pytest.approx(-5.84096)


def test_geometry_only_file_is_rejected_by_name():
    with pytest.raises(DataFormatError, match=r"testlab_geometry_15_82\.uff: expected at least one dataset 58"):
        read_uff_time(UFF / "testlab_geometry_15_82.uff")


def test_binary_block_longer_than_its_header_is_rejected(tmp_path):
    raw = (UFF / "mic_time_58b_binary.uff").read_bytes()
    # declare 4 bytes fewer than the block holds: the end tag is then not where the header says
    broken = raw.replace(b"317168", b"317164", 1)
    path = tmp_path / "broken.uff"
    path.write_bytes(broken)
    with pytest.raises(DataFormatError, match=r"broken\.uff: 58b dataset #1: expected the end tag"):
        read_uff_time(path)


def test_truncated_binary_file_is_rejected(tmp_path):
    raw = (UFF / "mic_time_58b_binary.uff").read_bytes()
    path = tmp_path / "cut.uff"
    path.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(DataFormatError, match=r"cut\.uff: 58b dataset #1: header declares 317168 data bytes"):
        read_uff_time(path)
