"""FRF sources: the one FrfSet from archives, UFF 58, CSV and npz; round trips; malformed input; hypothesis."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from labstand.archive import ArchivePlan, Attempt, BurstData, FrfData, PointRecord, SessionArchive, block_name, utc_now
from labstand.archive.export import export_csv, export_uff
from labstand.cli import main
from labstand.errors import DataFormatError
from labstand.io.csv_frf import read_csv_frfs, write_csv_frfs
from labstand.io.frf_source import read_frf_source, source_kind
from labstand.io.npz_frf import read_npz_frfs
from labstand.io.uff_frf import read_uff_frfs, write_uff_frfs

import modal_data as md

X_M = (0.0103809523809, 0.051904761904762, 0.09342857142857, 0.13495238095238, 0.17647619047619)
F_HZ = np.arange(0.0, 100.0 + 1e-9, 0.25)


def _archive(directory: Path, tensions=(10.5, 8.8)) -> Path:
    rng = np.random.default_rng(4)
    plan = ArchivePlan(x_m=X_M, tensions_N=tensions, details={"averages": 4, "quality": {"band_Hz": [5.0, 90.0]}})
    bursts = BurstData(fs_Hz=200.0, drive_command_V=np.zeros((1, 4)), drive_monitor_V=np.zeros((1, 4)),
                       velocity_m_s=np.zeros((1, 4)))
    now = utc_now()
    with SessionArchive.create(directory, session_config={}, rig_config={"amplifier": {"gain": 50.0}}, seed=1,
                               simulated=True, identities={}, plan=plan) as archive:
        for tension in tensions:
            for i, x in enumerate(X_M):
                H = (rng.standard_normal(F_HZ.size) + 1j * rng.standard_normal(F_HZ.size)) * 1e-3 * (i + 1)
                H[0] = np.nan
                frf = FrfData(f_Hz=F_HZ, H1=H, H2=1.01 * H, coherence=rng.uniform(0.5, 1.0, F_HZ.size),
                              reference="amplifier_input_V")
                attempt = Attempt(bursts=bursts, frf=frf, passed=True, reason="", min_coherence=0.5,
                                  tension_before_N=tension, tension_after_N=tension, vibrometer_range_m_s_per_V=0.005,
                                  started_utc=now, finished_utc=now, quality={"coherence_gate_value": 0.8})
                archive.write_point(PointRecord(block_name(tension), tension, i, float(x), "ok", "", (attempt,)))
    return directory


@pytest.fixture(scope="module")
def archive(tmp_path_factory) -> SessionArchive:
    return SessionArchive.open(_archive(tmp_path_factory.mktemp("a") / "s"))


@pytest.mark.parametrize("binary", [False, True])
def test_export_to_uff_and_back_is_the_same_frfs_and_positions(archive, tmp_path, binary):
    path = export_uff(archive, tmp_path / "frf.uff", binary=binary)
    sets = read_uff_frfs(path)
    assert [s.name for s in sets] == ["T10p50N", "T8p80N"]      # load cases come back as blocks
    for back in sets:
        original = archive.frf_set(back.name)
        assert back.quantity == "mobility" and back.response_unit == "m/s" and back.reference_unit == "V"
        assert back.metadata["reference"] == "amplifier_input_V" and back.estimator == "H1"
        assert back.metadata["tension_nominal_N"] == archive.plan.tension_of(back.name)
        np.testing.assert_array_equal(back.x_m, np.asarray(X_M))                 # 2411: exact
        np.testing.assert_allclose(back.f_Hz, original.f_Hz[1:], rtol=1e-12)    # the NaN 0 Hz line is left out
        rel = np.abs(back.H - original.H[:, :, 1:]) / np.abs(original.H[:, :, 1:])
        assert rel.max() <= (0.0 if binary else 5e-12)   # 58b (the default): exact; ASCII: 12 digits
        np.testing.assert_allclose(back.coherence, original.coherence[:, :, 1:], rtol=1e-11)
        assert [r.node for r in back.responses] == [1, 2, 3, 4, 5]


def test_csv_export_and_frf_set_writers_round_trip(archive, tmp_path):
    files = export_csv(archive, tmp_path / "csv")
    back = read_csv_frfs(files[0])
    original = archive.frf_set("T10p50N")
    assert back.name == "T10p50N" and back.estimator == "H1" and back.unit_text == "(m/s)/V"
    np.testing.assert_array_equal(back.x_m, np.asarray(X_M))    # from points.csv beside it
    # exact with pandas >= 2.1; pandas 2.0's round-trip parser is off by an ulp now and then
    np.testing.assert_allclose(back.H[:, :, 1:], original.H[:, :, 1:], rtol=1e-12, atol=0)
    for writer, reader in ((write_csv_frfs, read_csv_frfs), (write_uff_frfs, lambda p: read_uff_frfs(p)[0])):
        band = original.band(1.0, 90.0)
        path = writer(tmp_path / ("again.csv" if writer is write_csv_frfs else "again.uff"), band)
        again = reader(path)
        np.testing.assert_allclose(again.H, band.H, rtol=1e-12)
        np.testing.assert_allclose(again.x_m, band.x_m, rtol=1e-15)
        assert again.quantity == "mobility" and again.reference_unit == "V"


def test_xarray_and_pandas_views(archive):
    ds = archive.to_xarray()
    assert dict(ds.sizes) == {"block": 2, "point": 5, "frequency": F_HZ.size}
    value = ds.H1.sel(block="T10p50N").sel(x_m=0.0935, f_Hz=50.1, method="nearest").item()
    assert value == archive.frf_set("T10p50N").H[2, 0, 200]
    df = archive.to_dataframe()
    assert list(df["point"][:5]) == [1, 2, 3, 4, 5] and (df["gate_coherence"] == 0.8).all()
    assert {"status", "reason", "retries", "tension_before_N", "x_mm"} <= set(df.columns)


def test_point_files_open_in_xarray_with_f_Hz_as_coordinate(archive):
    import xarray as xr

    path = next((archive.directory / "blocks" / "T10p50N").glob("point_000.h5"))
    ds = xr.open_dataset(path, engine="h5netcdf", group="frf")
    assert "f_Hz" in ds.coords and ds.H1.dims == ("f_Hz",) and ds.H1.dtype.kind == "c"
    raw = xr.open_dataset(path, engine="h5netcdf", group="attempts/000")
    assert raw.velocity_m_s.dims == ("burst", "t_s") and raw.t_s.values[1] == pytest.approx(1 / 200.0)


def test_source_kinds_and_archive_band_default(archive, tmp_path):
    assert source_kind(archive.directory) == "archive"
    src = read_frf_source(archive.directory)
    assert [s.name for s in src.sets] == ["T10p50N", "T8p80N"]
    assert src.sets[0].metadata["default_band_Hz"] == (5.0, 90.0)
    path = md.write_testlab_uff(tmp_path / "tl.uff", md.accelerance())
    assert source_kind(path) == "uff-frf"
    assert source_kind(md.write_csv(tmp_path / "tl.csv", md.accelerance())) == "csv-frf"


# ------------------------------------------------------------------------------------------ malformed input

def _uff_bytes(tmp_path: Path, func_type: int = 4, real: bool = False) -> bytes:
    """A small UFF 58 written by pyuff, of the given function type (real data when ``real``)."""
    import pyuff

    data = np.array([1.0, 2.0, 3.0]) if real else np.array([1 + 1j, 2 - 1j, 3 + 0.5j])
    dset = pyuff.prepare_58(binary=0, id1="x", func_type=func_type, rsp_node=1, rsp_dir=3, ref_node=1, ref_dir=3,
                            abscissa_spacing=1, abscissa_min=1.0, abscissa_inc=1.0,
                            abscissa_spec_data_type=17 if func_type == 1 else 18, ordinate_spec_data_type=12,
                            orddenom_spec_data_type=13, data=data, x=np.array([1.0, 2.0, 3.0]))
    path = tmp_path / "src.uff"
    pyuff.UFF(str(path)).write_sets([dset], mode="overwrite")
    return path.read_bytes()


@pytest.mark.parametrize("make, expected", [
    (lambda t: b"not a universal file at all\n", "expected a Universal File"),
    (lambda t: _uff_bytes(t, func_type=2), r"function types 2 \(auto spectrum\)"),
    (lambda t: _uff_bytes(t, func_type=1, real=True), "this is time data"),
    (lambda t: _uff_bytes(t, real=True), "expected complex FRF values"),
    (lambda t: _uff_bytes(t)[:-60], "bad.uff"),
])
def test_malformed_uff_is_one_clear_line(tmp_path, capsys, make, expected):
    path = tmp_path / "bad.uff"
    path.write_bytes(make(tmp_path))
    assert main(["identify", str(path)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("labstand identify: error: ") and "bad.uff" in err and "Traceback" not in err
    assert len(err.splitlines()) == 1
    if expected != "this is time data":
        with pytest.raises(DataFormatError, match=expected):
            read_uff_frfs(path)


@pytest.mark.parametrize("text, expected", [
    ("f_Hz,a_re\n1,2\n2,3\n", "response 'a' has columns"),
    ("f_Hz,a_re,a_im\n1,2,x\n2,3,4\n", "expected a number in column 'a_im' at data row 1"),
    ("f_Hz,a_re,a_im\n2,2,1\n1,3,4\n", "must increase strictly"),
    ("f_Hz,a_re,a_im,a_coherence\n1,2,1,1.5\n2,3,4,0.5\n", "coherence values outside 0..1"),
    ("f_Hz,a_coherence\n1,0.5\n2,0.5\n", "has no FRF columns"),
    ("f_Hz,b\n1,hello\n2,world\n", "neither a complex number column"),
    ("f_Hz\n", "expected a frequency column and FRF columns"),
    ("# x_mm: 1, 2\nf_Hz,a_re,a_im\n1,2,1\n2,3,4\n", "gives 2 positions for 1 responses"),
])
def test_malformed_csv_is_one_clear_line(tmp_path, capsys, text, expected):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(DataFormatError, match=expected):
        read_csv_frfs(path)
    assert main(["identify", str(path), "--json"]) == 1
    doc = json.loads(capsys.readouterr().out)
    assert doc["error"]["type"] == "DataFormatError" and "bad.csv" in doc["error"]["message"]


def test_malformed_npz_is_one_clear_line(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"PK\x03\x04 not really")
    with pytest.raises(DataFormatError, match="bad.npz: expected a numpy .npz archive"):
        read_npz_frfs(bad)
    np.savez(tmp_path / "nof.npz", H1=np.ones((2, 3)))
    with pytest.raises(DataFormatError, match="expected key 'f_Hz'"):
        read_npz_frfs(tmp_path / "nof.npz")
    np.savez(tmp_path / "shape.npz", f_Hz=np.arange(3.0), H1=np.ones((2, 4)))
    with pytest.raises(DataFormatError, match=r"expected H of shape"):
        read_npz_frfs(tmp_path / "shape.npz")


UFF_SAMPLE = (b"    -1\n    58\nid1\nid2\nid3\nid4\nid5\n    4         0    0         0       NONE         1   3"
              b"       NONE         1   3\n         6         2         1  0.00000e+00  1.00000e+00  0.00000e+00\n")
_cells = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.text("abcj+-.e0123456789()", max_size=8),
                   st.just(""))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(header=st.lists(st.sampled_from(["f_Hz", "freq", "a_re", "a_im", "a_mag", "a_phase", "a_coherence", "b",
                                        "Re(c)", "Im(c)", "x [m/s]", "# c"]), min_size=1, max_size=5),
       rows=st.lists(st.lists(_cells, min_size=1, max_size=5), max_size=5))
def test_csv_reader_never_fails_uncontrolled(tmp_path, header, rows):
    path = tmp_path / "h.csv"
    path.write_text(",".join(header) + "\n" + "\n".join(",".join(r) for r in rows) + "\n")
    try:
        frf_set = read_csv_frfs(path)
    except DataFormatError as exc:
        assert "h.csv" in str(exc)
    else:
        assert frf_set.H.shape[2] == frf_set.f_Hz.size


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=300), cut=st.integers(0, 900))
def test_uff_reader_never_fails_uncontrolled(tmp_path, data, cut):
    path = tmp_path / "h.uff"
    path.write_bytes(UFF_SAMPLE[:cut] + data)
    try:
        read_uff_frfs(path)
    except DataFormatError as exc:
        assert "h.uff" in str(exc)
