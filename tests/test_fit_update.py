"""FE model updating on synthetic 20-point FRF sets whose truth differs from the nominal model."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from labstand.archive import ArchivePlan, Attempt, BurstData, FrfData, PointRecord, SessionArchive, block_name, utc_now
from labstand.errors import ConfigError
from labstand.fit.archive_fit import fit_archive
from labstand.fit.parameters import ParameterVector, parse_free
from labstand.fit.update import CHAIN_NAMES, TensionPrior, fit_frfs
from labstand.model import StripDesign, StripModel

X_M = np.linspace(0.01, 0.208, 20)
F_HZ = np.arange(0.0, 400.0001, 0.25)
NOMINAL = StripDesign()  # 10.5 N, patch at 16 mm, KV 1.13e3 / 4.2e4 Pa s, air 1.2 kg/m^3
TRUE = replace(NOMINAL, tension_N=9.4, kv_damping_Pa_s=2 * NOMINAL.kv_damping_Pa_s,
               patch=replace(NOMINAL.patch, leading_edge_m=0.018,
                             kv_damping_Pa_s=2 * NOMINAL.patch.kv_damping_Pa_s))
NOISE_REL = 0.01
N_AVERAGES = 5


def measured(design: StripDesign, *, pzt_volts_per_reference: float = 50.0, seed: int = 3,
             noise_rel: float = NOISE_REL):
    """'Measured' H1 of the true design (256 elements: finer than the fitting model) with noise."""
    H = StripModel(design, 256).frf(X_M, F_HZ[1:], drive="amplifier", amplifier_gain=pzt_volts_per_reference)
    return with_noise(H, noise_rel, np.random.default_rng(seed))


def with_noise(H: np.ndarray, noise_rel: float, rng: np.random.Generator):
    """H with relative complex noise, the H1 coherence that goes with it over N_AVERAGES averages, and an
    empty 0 Hz line in front (as an archived FRF has)."""
    H = H * (1 + noise_rel * (rng.standard_normal(H.shape) + 1j * rng.standard_normal(H.shape)) / np.sqrt(2))
    coh = np.full(H.shape, 1.0 / (1.0 + N_AVERAGES * noise_rel ** 2))
    nan = np.full((H.shape[0], 1), np.nan + 0j)
    return np.hstack([nan, H]), np.hstack([np.zeros((H.shape[0], 1)), coh])


@pytest.fixture(scope="module")
def true_frfs():
    return measured(TRUE)


@pytest.fixture(scope="module")
def fitted(true_frfs):
    H, coh = true_frfs
    return fit_frfs(F_HZ, X_M, H, coherence=coh, n_averages=N_AVERAGES, design=NOMINAL,
                    free=("tension", "patch_position", "kv_damping", "actuator"))


def test_true_tension_position_and_damping_are_recovered(fitted):
    p = {q.name: q for q in fitted.parameters}
    assert p["tension_N"].initial == 10.5 and p["patch_position_m"].initial == pytest.approx(0.016)
    assert p["tension_N"].value == pytest.approx(9.4, rel=0.01)
    assert p["patch_position_m"].value == pytest.approx(0.018, abs=1e-3)
    assert p["kv_scale"].value == pytest.approx(2.0, rel=0.10)
    assert p["actuator_scale"].value == pytest.approx(1.0, rel=0.05)
    assert fitted.design.tension_N == p["tension_N"].value
    assert fitted.design.patch.kv_damping_Pa_s == pytest.approx(p["kv_scale"].value * NOMINAL.patch.kv_damping_Pa_s)
    assert [m.mac for m in fitted.modes] == pytest.approx([1, 1, 1], abs=0.01)
    assert all(m.mac > 0.99 for m in fitted.modes)
    assert all(abs(m.frequency_error_pct) < 0.05 for m in fitted.modes)
    assert [m.model_mode for m in fitted.modes] == [1, 2, 3]
    assert not fitted.polarity_flipped
    assert fitted.residual_rms < fitted.residual_rms_initial


def test_uncertainties_cover_the_truth(fitted):
    p = {q.name: q for q in fitted.parameters}
    assert all(q.std > 0 and np.isfinite(q.std) for q in fitted.parameters)
    # the weights are in noise units, so sigma ~ 1 and the errors are a few standard deviations at
    # most (the 64-element fitting model differs from the 256-element truth by ~1e-4 in frequency)
    assert 0.5 < fitted.sigma < 3.0
    assert abs(p["tension_N"].value - 9.4) < 0.01 * 9.4
    # the four parameters, then the measurement chain's log-gain and delay (fitted too, by default)
    assert fitted.fitted_names[4:] == CHAIN_NAMES and fitted.covariance.shape == (6, 6)
    for q in fitted.chain:  # the synthetic FRFs have a perfect chain
        lo, hi = q.interval_95 if np.isfinite(q.interval_95[0]) else (q.value - 3 * q.std, q.value + 3 * q.std)
        assert lo - 3 * q.std <= 0.0 <= hi + 3 * q.std, q
    table = fitted.as_dict()
    assert set(table["parameters"]["tension_N"]) >= {"value", "std", "unit"}
    assert set(table["modes"][0]) >= {"frequency_Hz", "damping_ratio", "model_frequency_Hz", "mac"}
    assert len(table["residual"]["point_rms"]) == X_M.size


def test_tension_prior_combines_with_the_data(true_frfs):
    """A prior as informative as the data puts the tension halfway between data and prior."""
    H, coh = true_frfs
    kw = dict(coherence=coh, n_averages=N_AVERAGES, design=TRUE.with_tension(10.5), free="tension,actuator",
              max_nfev=20)
    alone = fit_frfs(F_HZ, X_M, H, **kw)
    t_data = alone.parameter("tension_N").value
    # the data's own information on T, in the units of the prior residual (cov = sigma^2 (J^T J)^-1)
    sd = alone.parameter("tension_N").std / alone.sigma
    prior = TensionPrior(t_data + 20 * sd, sd)
    both = fit_frfs(F_HZ, X_M, H, tension_prior=prior, identification=alone.identification, **kw)
    assert t_data == pytest.approx(9.4, rel=0.01)
    assert both.parameter("tension_N").value == pytest.approx(t_data + 10 * sd, abs=2 * sd)
    assert both.parameter("tension_N").std < alone.parameter("tension_N").std


def test_a_prior_on_a_fixed_tension_is_reported_as_ignored(true_frfs, caplog):
    H, coh = true_frfs
    res = fit_frfs(F_HZ, X_M, H, coherence=coh, n_averages=N_AVERAGES, design=TRUE, free="actuator",
                   tension_prior=TensionPrior(9.0, 0.01), max_nfev=5)
    assert "tension prior 9 +- 0.01 N ignored" in caplog.text
    # and it really is not in the residual: the data alone, with the truth's tension, fit to noise level
    assert res.parameter("actuator_scale").value == pytest.approx(1.0, rel=0.01)
    assert res.n_residuals == 2 * X_M.size * res.n_lines


def test_sign_inverted_measurement_is_detected(true_frfs):
    H, coh = true_frfs
    res = fit_frfs(F_HZ, X_M, -H, coherence=coh, n_averages=N_AVERAGES, design=NOMINAL.with_tension(9.4),
                   free="patch_position,actuator", max_nfev=10)
    assert res.polarity_flipped
    assert res.parameter("patch_position_m").value == pytest.approx(0.018, abs=1e-3)


def test_parameter_names_and_bounds_are_checked():
    assert parse_free("tension, patch_position,kv_damping") == ("tension_N", "patch_position_m", "kv_scale")
    with pytest.raises(ConfigError, match="unknown fit parameter") as info:
        parse_free("tension,stiffness")
    assert info.value.key == "free" and "patch_stiffness" in info.value.allowed
    with pytest.raises(ConfigError, match="cannot both be free"):
        parse_free("kv_scale,kv_strip")
    with pytest.raises(ConfigError, match="outside the bounds"):
        ParameterVector(NOMINAL, ("tension_N",), {"tension": (11.0, 12.0)})
    vec = ParameterVector(NOMINAL, ("tension_N", "patch_stiffness_scale"))
    theta = vec.to_vector([9.0, 0.5])
    assert vec.to_values(theta) == pytest.approx([9.0, 0.5])
    assert vec.design(theta).patch.stiffness_scale == pytest.approx(0.5)
    # the patch cannot leave the strip
    assert vec.bounds_phys[0] == (0.5, 60.0)
    assert ParameterVector(NOMINAL, ("patch_position_m",)).bounds_phys[0][1] == pytest.approx(0.218 - 0.038)


def _write_archive(directory, H, coh, tension_N: float, readings_N: tuple[float, float], quality=None,
                   reference="drive_monitor_V"):
    plan = ArchivePlan(x_m=tuple(X_M), tensions_N=(tension_N,), details={"averages": N_AVERAGES})
    block = block_name(tension_N)
    rig = {"amplifier": {"gain": 50.0, "monitor_ratio": 0.01}}
    now = utc_now()
    bursts = BurstData(fs_Hz=1024.0, drive_command_V=np.zeros((1, 4)), drive_monitor_V=np.zeros((1, 4)),
                       velocity_m_s=np.zeros((1, 4)))
    with SessionArchive.create(directory, session_config={"name": "fit test"}, rig_config=rig, seed=1,
                               simulated=True, identities={}, plan=plan) as archive:
        for i, x in enumerate(X_M):
            frf = FrfData(f_Hz=F_HZ, H1=H[i], H2=H[i], coherence=coh[i], reference=reference)
            attempt = Attempt(bursts=bursts, frf=frf, passed=True, reason="", min_coherence=float(coh[i, 1:].min()),
                              tension_before_N=readings_N[0], tension_after_N=readings_N[1],
                              vibrometer_range_m_s_per_V=0.005, started_utc=now, finished_utc=now,
                              quality=quality or {})
            archive.write_point(PointRecord(block, tension_N, i, float(x), "ok", "", (attempt,)))
    return block


def test_archive_block_is_fitted_from_its_nominal_tension(tmp_path):
    # FRFs per monitor volt: the monitor gives 0.01 V per PZT volt, so H = 100 x H per PZT volt
    truth = replace(TRUE, tension_N=9.0)  # 9.5 N nominal block, 9.0 N real
    H, coh = measured(truth, pzt_volts_per_reference=100.0, seed=5)
    block = _write_archive(tmp_path / "s", H, coh, tension_N=9.5, readings_N=(9.02, 8.98))
    fit = fit_archive(tmp_path / "s", free="tension,patch_position,actuator", tension_prior="loadcell",
                      design=replace(truth, tension_N=9.5, patch=replace(truth.patch, leading_edge_m=0.016)))
    assert fit.block == block and fit.tension_nominal_N == 9.5
    assert fit.reference == "drive_monitor_V" and fit.input_scale == pytest.approx(100.0)
    assert fit.n_averages == N_AVERAGES  # from the plan details
    r = fit.result
    assert r.parameter("tension_N").initial == 9.5
    assert r.parameter("tension_N").value == pytest.approx(9.0, rel=0.01)
    assert r.parameter("patch_position_m").value == pytest.approx(0.018, abs=1e-3)
    assert r.parameter("actuator_scale").value == pytest.approx(1.0, rel=0.05)
    assert all(m.mac > 0.99 for m in r.modes)
    assert fit.tension_readings_N == (9.02, 8.98) * X_M.size
    assert fit.as_dict()["block"] == block
    # the default nominal model is StripDesign() at the block's nominal tension
    default = fit_archive(tmp_path / "s", free="actuator", max_nfev=5).result
    scale = default.parameter("actuator_scale").value
    assert default.design == StripDesign(tension_N=9.5, patch=replace(StripDesign().patch, actuator_scale=scale))
    with pytest.raises(ConfigError, match="no such block"):
        fit_archive(tmp_path / "s", block="T1p00N")


def test_archive_frfs_per_amplifier_input_volt(tmp_path):
    """'labstand run' converts the monitor to amplifier-input volts and says so: H per input volt."""
    truth = replace(TRUE, tension_N=9.0)
    H, coh = measured(truth, pzt_volts_per_reference=50.0, seed=6)
    _write_archive(tmp_path / "s", H, coh, tension_N=9.0, readings_N=(9.0, 9.0),
                   quality={"drive_input_V_per_monitor_V": 1.0 / (0.01 * 50.0)}, reference="amplifier_input_V")
    fit = fit_archive(tmp_path / "s", free="actuator", design=truth, max_nfev=5)
    assert fit.reference == "amplifier_input_V" and fit.input_scale == pytest.approx(50.0)
    assert fit.result.parameter("actuator_scale").value == pytest.approx(1.0, rel=0.01)


# -- a day in the lab: points at their own tension, outliers, exclusions, identifiability, error bars ---------

F_SHORT = np.arange(0.0, 330.0001, 0.5)
X_SHORT = np.linspace(0.012, 0.206, 12)


def measured_points(design: StripDesign, tensions_N, *, seed: int, noise_rel: float = NOISE_REL):
    """H1 of 12 points, each measured at its own true tension (128 elements, as the fit)."""
    rows = [StripModel(design.with_tension(t), 128).frf([x], F_SHORT[1:], amplifier_gain=50.0)[0]
            for x, t in zip(X_SHORT, tensions_N)]
    return with_noise(np.array(rows), noise_rel, np.random.default_rng(seed))


@pytest.fixture(scope="module")
def creeping_block():
    """A block that lost 0.12 N to creep over its 12 points; one point slipped 0.3 N for its own burst set."""
    true_T = np.linspace(9.46, 9.34, X_SHORT.size)
    true_T[7] -= 0.3
    H, coh = measured_points(TRUE, true_T, seed=11)
    readings = true_T + np.random.default_rng(12).normal(0.0, 0.014, true_T.size)
    return true_T, readings, H, coh


def _fit(H, coh, **kw):
    kw = {"coherence": coh, "n_averages": N_AVERAGES, "design": NOMINAL, "free": "tension,patch_position,kv_damping,actuator",
          "max_lines": 250, "bootstrap": 0, **kw}
    return fit_frfs(F_SHORT, X_SHORT, H, **kw)


def test_each_point_is_fitted_at_its_own_tension(creeping_block):
    true_T, readings, H, coh = creeping_block
    res = _fit(H, coh, tension_offsets_N=readings - readings.mean(), tension_offset_std_N=0.014, bootstrap=100)
    t = res.parameter("tension_N")
    assert t.value == pytest.approx(true_T.mean(), rel=2e-4)  # the block tension is the mean true tension
    offsets = np.array([p.tension_offset_N for p in res.points])
    assert np.max(np.abs(t.value + offsets - true_T)) < 0.005  # each point's own tension, from its FRF
    assert res.parameter("patch_position_m").value == pytest.approx(0.018, abs=2e-5)
    assert res.parameter("kv_scale").value == pytest.approx(2.0, rel=0.01)
    assert res.downweighted_points == ()
    # one tension for all: the slipped point and the creep leave a residual the per-point model does not
    block = _fit(H, coh)
    assert block.sigma > 2 * res.sigma
    assert abs(block.parameter("kv_scale").value - 2.0) > abs(res.parameter("kv_scale").value - 2.0)
    # the error bars: every interval holds its value; the true values are inside them
    doc = res.as_dict()
    for name, truth in (("tension_N", true_T.mean()), ("patch_position_m", 0.018), ("kv_scale", 2.0),
                        ("actuator_scale", 1.0)):
        lo, hi = doc["parameters"][name]["interval_95"]
        assert lo < doc["parameters"][name]["value"] < hi and lo <= truth <= hi, name
        assert doc["parameters"][name]["std_model_form"] > 0
    corr = doc["identifiability"]["correlation"]
    assert corr["tension_N"]["tension_N"] == pytest.approx(1.0) and corr["tension_N"]["patch_position_m"] == \
        pytest.approx(corr["patch_position_m"]["tension_N"])
    assert doc["identifiability"]["fisher_condition_number"] >= 1.0
    assert res.bootstrap_replicates == 100 and doc["elapsed_s"] > 0


def test_a_slipped_point_is_down_weighted_and_can_be_left_out(creeping_block):
    true_T, _, H, coh = creeping_block
    linear = _fit(H, coh, loss="linear")
    robust = _fit(H, coh)  # huber
    assert robust.downweighted_points == (8,)  # row 7, 1-based
    p8 = [p for p in robust.points if p.number == 8][0]
    # Huber's weight is 3 x median / rms: in air (wider peaks than the old Kelvin-Voigt-only strip) the
    # 0.3 N slip leaves point 8 at ~5x the median point's residual, weight ~0.6
    assert p8.weight < 0.65 and p8.rms > 4.5 * np.median(robust.point_rms)
    assert not any(p.downweighted for p in linear.points)
    excluded = _fit(H, coh, exclude_points=[8])
    assert excluded.excluded_points == (8,) and 8 not in [p.number for p in excluded.points]
    for res in (robust, excluded):  # both are closer to the truth than the plain fit
        assert abs(res.parameter("kv_scale").value - 2.0) < abs(linear.parameter("kv_scale").value - 2.0)
    with pytest.raises(ConfigError, match="no such point") as info:
        _fit(H, coh, exclude_points=[13])
    assert info.value.key == "exclude_points" and "1 .. 12" in info.value.allowed
    with pytest.raises(ConfigError, match="whole numbers"):
        _fit(H, coh, exclude_points=[2.5])
    with pytest.raises(ConfigError, match="at least 3 points"):
        _fit(H, coh, exclude_points=list(range(1, 11)))
    with pytest.raises(ConfigError, match="robust loss"):
        _fit(H, coh, loss="cauchy")


def test_a_parameter_below_the_noise_is_held_at_its_prior():
    """The bare strip's Kelvin-Voigt term moves modal damping by < 0.2 % for a factor 2: with 5 % noise on each
    line (the simulated rig's is about that) it is not identifiable. (With 1 % it is, to ~10 %.)"""
    H, coh = measured(TRUE, seed=4, noise_rel=0.05)
    res = fit_frfs(F_HZ, X_M, H, coherence=coh, n_averages=N_AVERAGES, design=NOMINAL.with_tension(9.4),
                   free="tension,patch_position,kv_patch,kv_strip,actuator", max_lines=250, bootstrap=0)
    strip = res.parameter("kv_strip_Pa_s")
    assert not strip.identifiable and strip.value == NOMINAL.kv_damping_Pa_s and not strip.at_bound
    assert "not identifiable" in strip.note and "factor 2" in strip.note
    assert res.not_identifiable == ("kv_strip_Pa_s",)
    assert "kv_strip_Pa_s" not in res.fitted_names and res.correlation.shape == (6, 6)  # 4 + the chain's 2
    patch = res.parameter("kv_patch_Pa_s")
    assert patch.identifiable and patch.value == pytest.approx(2 * NOMINAL.patch.kv_damping_Pa_s, rel=0.01)
    # holding the strip's term at its prior (truth: twice that) widens the patch's model-form error bar
    assert patch.std_model_form > patch.std
    doc = res.as_dict()["parameters"]["kv_strip_Pa_s"]
    assert doc["identifiable"] is False and doc["std"] is None
    forced = fit_frfs(F_HZ, X_M, H, coherence=coh, n_averages=N_AVERAGES, design=NOMINAL.with_tension(9.4),
                      free="kv_patch,kv_strip", max_lines=250, bootstrap=0, identifiability=False, max_nfev=15)
    assert forced.parameter("kv_strip_Pa_s").identifiable
