"""`labstand identify` on FRFs with known modes (as a Test.Lab export), side by side with sdypy-EMA; on the
real impact-hammer data; and the export -> identify / fit round trip on an archive."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import modal_data as md
from labstand.cli import main
from labstand.fit.identify import identify_source

IMPACT = Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "impact_hammer"
#: The peaks PROVENANCE.md documents for the impact-hammer data [Hz].
IMPACT_MODES_HZ = (900.0, 2640.0, 3669.0, 3690.0, 4128.0, 4164.0, 4392.0)


@pytest.fixture(scope="module")
def testlab_files(tmp_path_factory):
    H = md.accelerance()
    d = tmp_path_factory.mktemp("testlab")
    return H, md.write_testlab_uff(d / "beam.uff", H), md.write_csv(d / "beam.csv", H)


@pytest.mark.parametrize("which", ["uff", "csv"])
def test_lightly_damped_modes_on_1Hz_lines_match_truth_and_sdypy(testlab_files, capsys, which):
    H, uff, csv = testlab_files
    assert main(["identify", str(uff if which == "uff" else csv), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    f = np.array([m["frequency_Hz"] for m in doc["modes"]])
    assert f.size == md.TRUE_F_HZ.size
    np.testing.assert_allclose(f, md.TRUE_F_HZ, rtol=5e-5)
    assert doc["df_Hz"] == pytest.approx(1.0) and doc["band_Hz"][1] == pytest.approx(1000.0)
    for m in doc["modes"]:
        # 2 zeta f is 0.05 .. 0.9 Hz here: one 1 Hz line cannot resolve it
        assert m["damping_resolved"] is False and m["damping_ratio"] is None
        assert m["damping_ratio_upper_bound"] == pytest.approx(1.0 / (2 * m["frequency_Hz"]))
        assert m["complexity"] < 0.01 and len(m["shape"]) == md.X_M.size
    peer = md.sdypy_frequencies(H, f)
    np.testing.assert_allclose(f, peer, rtol=5e-4)     # the acceptance: within 0.05 % of sdypy-EMA's LSCF


def test_uff_geometry_in_mm_gives_positions_in_metres(testlab_files):
    _, uff, _ = testlab_files
    result = identify_source(uff, n_modes=2)
    s = result.sets[0].frf_set
    np.testing.assert_allclose(s.x_m, md.X_M, rtol=1e-6)      # dataset 164 says mm
    assert s.quantity == "accelerance" and s.unit_text == "(m/s^2)/N"
    assert [r.node for r in s.responses] == list(md.NODES)
    assert len(result.sets[0].modes) == 2      # the two that stand highest in the mode indicator


def test_resolved_damping_is_reported(tmp_path):
    f = np.arange(0.0, 400.0, 0.25)
    lam = np.array([-2 * np.pi * 100 * 0.01 + 2j * np.pi * 100, -2 * np.pi * 250 * 0.02 + 2j * np.pi * 250])
    from labstand.fit.modal_id import modal_frf
    from labstand.io.frfset import FrfSet
    from labstand.fit.identify import identify_frf_set

    H = modal_frf(f, lam, np.array([[1.0, 0.5], [0.4, -1.0], [0.8, 0.7]]) * 1j, quantity="mobility")
    ident = identify_frf_set(FrfSet(f_Hz=f[1:], H=H[:, 1:], quantity="mobility", response_unit="m/s",
                                    reference_unit="V"))
    assert [m.damping_resolved for m in ident.modes] == [True, True]
    np.testing.assert_allclose([m.damping_ratio for m in ident.modes], [0.01, 0.02], rtol=1e-3)


@pytest.mark.skipif(not IMPACT.is_dir(), reason="real impact data not present")
def test_impact_hammer_time_data_lists_the_seven_modes(capsys):
    assert main(["identify", str(IMPACT), "--band", "0", "5000", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["kind"] == "npy" and "5 averages" in doc["notes"][0]
    f = np.array([m["frequency_Hz"] for m in doc["modes"]])
    for expected in IMPACT_MODES_HZ:
        assert np.min(np.abs(f - expected)) <= 0.002 * expected, (expected, f)
    assert all(m["damping_ratio"] is None or 0 < m["damping_ratio"] < 0.02 for m in doc["modes"])


def _strip_archive(directory: Path) -> Path:
    """A 10-point archive of a strip that is not the nominal one (9.8 N, 17 mm), 0.5 Hz lines, 1 % noise."""
    from dataclasses import replace

    from labstand.archive import ArchivePlan, Attempt, BurstData, FrfData, PointRecord, SessionArchive, utc_now
    from labstand.model import StripDesign, StripModel

    x_m = np.linspace(0.02, 0.2, 10)
    f_Hz = np.arange(0.0, 330.0, 0.5)
    nominal = StripDesign()
    true = replace(nominal, tension_N=9.8, patch=replace(nominal.patch, leading_edge_m=0.017))
    H = np.zeros((x_m.size, f_Hz.size), complex)
    H[:, 1:] = StripModel(true, 48).frf(x_m, f_Hz[1:], drive="amplifier", amplifier_gain=50.0)
    rng = np.random.default_rng(3)
    H *= 1 + 0.01 * (rng.standard_normal(H.shape) + 1j * rng.standard_normal(H.shape))
    H[:, 0] = np.nan
    bursts = BurstData(fs_Hz=660.0, drive_command_V=np.zeros((1, 4)), drive_monitor_V=np.zeros((1, 4)),
                       velocity_m_s=np.zeros((1, 4)))
    now = utc_now()
    plan = ArchivePlan(x_m=tuple(x_m), tensions_N=(10.0,), details={"averages": 5, "quality": {"band_Hz": [5, 320]}})
    with SessionArchive.create(directory, session_config={}, rig_config={"amplifier": {"gain": 50.0}}, seed=0,
                               simulated=True, identities={}, plan=plan) as archive:
        for i, x in enumerate(x_m):
            frf = FrfData(f_Hz=f_Hz, H1=H[i], H2=H[i], coherence=np.full(f_Hz.size, 0.999),
                          reference="amplifier_input_V")
            attempt = Attempt(bursts=bursts, frf=frf, passed=True, reason="", min_coherence=0.999, tension_before_N=9.8,
                              tension_after_N=9.8, vibrometer_range_m_s_per_V=0.005, started_utc=now, finished_utc=now)
            archive.write_point(PointRecord("T10p00N", 10.0, i, float(x), "ok", "", (attempt,)))
    return directory


def test_archive_export_identify_and_fit_round_trip(tmp_path, capsys):
    """An archive and its UFF export give the same modes and the same fitted parameters (within their std)."""
    from labstand.archive import SessionArchive
    from labstand.archive.export import export_uff
    from labstand.fit.archive_fit import fit_archive, fit_frf_set
    from labstand.io.uff_frf import read_uff_frfs

    archive = _strip_archive(tmp_path / "s")
    uff = export_uff(SessionArchive.open(archive), tmp_path / "s.uff")
    a = identify_source(archive).sets[0]
    b = identify_source(uff, band_Hz=a.band_Hz).sets[0]
    assert a.band_Hz == (5.0, 320.0) and a.frequencies_Hz.size == 3
    np.testing.assert_allclose(b.frequencies_Hz, a.frequencies_Hz, rtol=1e-9)
    # the UFF file carries no load-cell reading per point, so both fit one tension for the block
    options = dict(free="tension,actuator", n_elements=32, max_lines=120, tension_model="block")
    direct = fit_archive(archive, **options).result
    via_uff = fit_frf_set(read_uff_frfs(uff)[0], **options).result
    for p, q in zip(direct.parameters, via_uff.parameters):
        assert abs(p.value - q.value) <= 0.1 * p.std, (p, q)
    assert direct.parameter("tension_N").value == pytest.approx(9.8, abs=0.25)   # the patch is off too, and fixed
    # the command line takes the same file, positions from its geometry
    assert main(["fit", str(uff), "--free", "tension", "--elements", "32", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["parameters"]["tension_N"]["value"] == pytest.approx(direct.parameter("tension_N").value, abs=0.1)
