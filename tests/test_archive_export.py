"""UFF 58/15/82 and CSV export of an archive, read back with pyuff / csv; `labstand export`."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import pyuff

from labstand.archive import ArchiveError, FrfData, PointRecord, SessionArchive
from labstand.archive.export import export_csv, export_uff
from labstand.cli import main
from labstand.errors import DataFormatError
from test_archive_records import make_attempt, make_plan, make_point

REALDATA = Path(__file__).resolve().parents[1].parent / "shared" / "realdata"


@pytest.fixture
def archive(tmp_path) -> SessionArchive:
    plan = make_plan(4, (10.5, 6.9))
    with SessionArchive.create(tmp_path / "session", session_config={}, rig_config={}, seed=1, simulated=True,
                               identities={}, plan=plan) as writer:
        writer.write_point(make_point(0, plan=plan))
        writer.write_point(make_point(1, plan=plan, status="failed"))
        writer.write_point(make_point(2, plan=plan, status="retried"))
        writer.write_point(make_point(3, plan=plan, tension_N=6.9))
    return SessionArchive.open(tmp_path / "session")


def _by_type(sets, kind):
    return [s for s in sets if s["type"] == kind]


@pytest.mark.parametrize("binary", [False, True])
def test_uff_round_trip(archive, tmp_path, binary):
    path = export_uff(archive, tmp_path / "frf.uff", binary=binary)
    sets = pyuff.UFF(str(path)).read_sets()
    assert [s["type"] for s in sets[:3]] == [164, 2411, 82]

    nodes = _by_type(sets, 2411)[0]
    np.testing.assert_array_equal(nodes["node_nums"], [1, 2, 3, 4])
    np.testing.assert_array_equal(nodes["x"], archive.plan.x_m)  # 2411: double precision
    np.testing.assert_array_equal(nodes["y"], 0.0)
    np.testing.assert_array_equal(_by_type(sets, 82)[0]["nodes"], [1, 2, 3, 4])

    functions = _by_type(sets, 58)
    frfs = [s for s in functions if s["func_type"] == 4]
    cohs = [s for s in functions if s["func_type"] == 6]
    # failed point 1 left out: points 0, 2 of block 1 and point 0... (index 3) of block 2
    assert [(s["load_case_id"], s["rsp_node"]) for s in frfs] == [(1, 1), (1, 3), (2, 4)]
    assert len(cohs) == len(frfs)
    expected = {(1, 1): make_point(0), (1, 3): make_point(2, status="retried"), (2, 4): make_point(3, tension_N=6.9)}
    for frf, coh in zip(frfs, cohs):
        point = expected[(frf["load_case_id"], frf["rsp_node"])]
        assert frf["abscissa_spacing"] == 1 and frf["num_pts"] == point.frf.f_Hz.size
        assert frf["rsp_dir"] == 3 and frf["ordinate_spec_data_type"] == 11 and frf["ordinate_len_unit_exp"] == 1
        assert frf["orddenom_spec_data_type"] == 1 and frf["orddenom_axis_units_lab"] == "V"
        assert frf["abscissa_spec_data_type"] == 18 and frf["abscissa_axis_units_lab"] == "Hz"
        assert frf["ordinate_axis_lab"] == "Velocity" and frf["ordinate_axis_units_lab"] == "m/s"
        assert frf["id1"].strip() == f"H1 velocity per {point.frf.reference}"
        np.testing.assert_allclose(frf["x"], point.frf.f_Hz, rtol=1e-5, atol=1e-12)
        if binary:
            np.testing.assert_array_equal(frf["data"], point.frf.H1)
            np.testing.assert_array_equal(coh["data"], point.frf.coherence)
        else:
            np.testing.assert_allclose(frf["data"], point.frf.H1, rtol=1e-10)
            np.testing.assert_allclose(coh["data"], point.frf.coherence, rtol=1e-10)


def test_uff_h2_band_and_selection(archive, tmp_path):
    path = export_uff(archive, tmp_path / "h2.uff", estimator="H2", blocks=["T10p50N"], include_failed=True,
                      band_Hz=(1.0, 5.0), include_coherence=False)
    frfs = _by_type(pyuff.UFF(str(path)).read_sets(), 58)
    assert [s["rsp_node"] for s in frfs] == [1, 2, 3]
    point = make_point(1, status="failed")
    keep = (point.frf.f_Hz >= 1.0) & (point.frf.f_Hz <= 5.0)
    np.testing.assert_allclose(frfs[1]["x"], point.frf.f_Hz[keep], rtol=1e-6)
    np.testing.assert_allclose(frfs[1]["data"], point.frf.H2[keep], rtol=1e-10)
    with pytest.raises(ArchiveError, match="T99p00N"):
        export_uff(archive, tmp_path / "x.uff", blocks=["T99p00N"])


def _archive_with_h1(tmp_path, H1_of) -> SessionArchive:
    plan = make_plan(2)
    attempt = make_attempt(5)
    bad = FrfData(attempt.frf.f_Hz, H1_of(attempt.frf.H1.copy()), attempt.frf.H2, attempt.frf.coherence)
    with SessionArchive.create(tmp_path / "s", session_config={}, rig_config={}, seed=None, simulated=True,
                               identities={}, plan=plan) as writer:
        writer.write_point(PointRecord("T10p50N", 10.5, 0, plan.x_m[0], "ok", "",
                                       [dataclasses.replace(attempt, frf=bad)]))
    return SessionArchive.open(tmp_path / "s")


def _nan_at(*lines):
    def set_nan(H1):
        H1[list(lines)] = np.nan
        return H1
    return set_nan


def test_uff_refuses_non_finite_values_that_pyuff_would_zero(tmp_path):
    archive = _archive_with_h1(tmp_path, _nan_at(0, 7))
    H1 = archive.point("T10p50N", 0).frf.H1
    with pytest.raises(DataFormatError, match="non-finite"):
        export_uff(archive, tmp_path / "bad.uff")
    assert not (tmp_path / "bad.uff").exists()
    export_uff(archive, tmp_path / "ok.uff", band_Hz=(0.1, 1.5))
    frf = _by_type(pyuff.UFF(str(tmp_path / "ok.uff")).read_sets(), 58)[0]
    np.testing.assert_allclose(frf["data"], H1[1:7], rtol=1e-10)


def test_uff_leaves_out_the_undefined_0_Hz_line_of_every_estimate(tmp_path):
    # estimate_frf gives NaN at 0 Hz for mean-removed records: every `labstand run` archive has it
    archive = _archive_with_h1(tmp_path, _nan_at(0))
    frf_data = archive.point("T10p50N", 0).frf
    export_uff(archive, tmp_path / "a.uff")
    frf, coh = _by_type(pyuff.UFF(str(tmp_path / "a.uff")).read_sets(), 58)
    assert frf["abscissa_min"] == pytest.approx(frf_data.f_Hz[1]) and frf["num_pts"] == frf_data.f_Hz.size - 1
    np.testing.assert_allclose(frf["x"], frf_data.f_Hz[1:], rtol=1e-5)
    np.testing.assert_allclose(frf["data"], frf_data.H1[1:], rtol=1e-10)
    np.testing.assert_allclose(coh["data"], frf_data.coherence[1:], rtol=1e-10)


def test_cli_exports_an_estimated_archive(tmp_path, capsys):
    from labstand.signals.frf import estimate_frf

    rng = np.random.default_rng(2)
    drive = rng.standard_normal((2, 256))
    velocity = 1e-3 * np.roll(drive, 1, axis=-1) + 1e-6 * rng.standard_normal(drive.shape)
    est = estimate_frf(drive, velocity, 1024.0)
    assert np.isnan(est.H1[0, 0])
    archive = _archive_with_h1(tmp_path, lambda _: est.H1[0, :33])
    assert main(["export", str(archive.directory), "--uff", str(tmp_path / "e.uff")]) == 0
    frf = _by_type(pyuff.UFF(str(tmp_path / "e.uff")).read_sets(), 58)[0]
    np.testing.assert_allclose(frf["data"], est.H1[0, 1:33], rtol=1e-10)


@pytest.mark.parametrize("form", ["reim", "magphase"])
def test_csv_export(archive, tmp_path, form):
    files = export_csv(archive, tmp_path / "csv", form=form)
    assert [f.name for f in files] == ["frf_T10p50N.csv", "frf_T6p90N.csv", "points.csv"]
    with open(files[0], newline="") as fh:
        rows = list(csv.reader(fh))
    header, values = rows[0], np.array(rows[1:], dtype=float)
    point = make_point(2, status="retried")
    np.testing.assert_array_equal(values[:, 0], point.frf.f_Hz)
    if form == "reim":
        col = header.index("point_3_H1_re_m_per_s_per_V")
        np.testing.assert_array_equal(values[:, col] + 1j * values[:, col + 1], point.frf.H1)
    else:
        col = header.index("point_3_H1_mag_m_per_s_per_V")
        np.testing.assert_allclose(values[:, col] * np.exp(1j * values[:, col + 1]), point.frf.H1, rtol=1e-14)
    np.testing.assert_array_equal(values[:, header.index("point_3_coherence")], point.frf.coherence)
    assert "point_2_coherence" not in header  # failed point left out of the FRF table (1-based: point 2)
    with open(files[-1], newline="") as fh:
        table = list(csv.DictReader(fh))
    assert [(r["block"], r["point"], r["point_index"], r["status"]) for r in table] == [
        ("T10p50N", "1", "0", "ok"), ("T10p50N", "2", "1", "failed"), ("T10p50N", "3", "2", "retried"),
        ("T6p90N", "4", "3", "ok")]
    assert float(table[2]["tension_after_N"]) == point.tension_after_N
    assert table[2]["retries"] == "1"


def test_reads_testlab_geometry_15_82():
    sets = pyuff.UFF(str(REALDATA / "uff" / "testlab_geometry_15_82.uff")).read_sets()
    assert [s["type"] for s in sets] == [151, 164, 18, 15, 82, 82, 82]
    nodes = _by_type(sets, 15)[0]
    labels = set(int(n) for n in nodes["node_nums"])
    assert labels == set(range(1, 37))
    assert nodes["x"][0] == -2.4 and nodes["z"][6] == 0.1
    lines = _by_type(sets, 82)
    assert [(line["trace_num"], line["id"]) for line in lines] == [(1, "Massif"), (2, "Stator"), (3, "Dalle")]
    for line in lines:
        # n_nodes counts the meaningful entries; the rest of the last record is zero padding.
        used = [int(n) for n in line["nodes"][: line["n_nodes"]]]
        assert not any(line["nodes"][line["n_nodes"]:])
        assert set(used) - {0} <= labels  # 0 = "move to the next node" (pen up), never a node label
    massif = [int(n) for n in lines[0]["nodes"][:9]]
    assert massif == [2, 5, 6, 3, 4, 1, 2, 3, 0]


def test_cli_export(archive, tmp_path, capsys):
    assert main(["export", str(archive.directory), "--uff", str(tmp_path / "a.uff"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["files"] == [str(tmp_path / "a.uff")]
    assert len(_by_type(pyuff.UFF(str(tmp_path / "a.uff")).read_sets(), 58)) == 6
    assert main(["export", str(archive.directory), "--csv", str(tmp_path / "c"), "--block", "T6p90N"]) == 0
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == ["frf_T6p90N.csv", "points.csv"]
    assert main(["export", str(tmp_path / "nowhere"), "--csv", str(tmp_path / "d")]) == 1
    assert "session.json" in capsys.readouterr().err


def test_cli_offers_the_csv_forms_the_exporter_knows():
    import labstand.archive.export as export
    import labstand.cli.archive as commands

    assert commands.CSV_FORMS == export.CSV_FORMS
