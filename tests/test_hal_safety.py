"""The voltage budget, the burst record and the Trek amplifier's checks."""

import numpy as np
import pytest

from labstand.drivers.trek import Trek50750
from labstand.errors import ConfigError, SafetyLimitError
from labstand.hal import Amplifier, BurstRecord, Channel, VoltageBudget, check_source_waveform

FS = 10_000.0
T = np.arange(2000) / FS
CHIRP = 0.5 * np.sin(np.pi * T / T[-1]) ** 2 * np.sin(2 * np.pi * 50 * T)  # 0 V at both ends
#: Every limit the budget holds (the lab rig's values), so each test changes only the one it is about.
LIMITS = dict(gain=50, amplifier_output_limit_V=750, rated_voltage_V=60, input_limit_V=15, capacitance_F=100e-9,
              current_limit_A=0.05)


def budget(**changes) -> VoltageBudget:
    return VoltageBudget(**{**LIMITS, **changes})


def test_paper_chirp_passes_and_reports_use():
    b = budget()
    r = b.check(CHIRP, FS)
    assert r.peak_input_V == pytest.approx(np.max(np.abs(CHIRP)))
    assert r.peak_output_V == pytest.approx(50 * r.peak_input_V)
    assert r.peak_current_A == pytest.approx(100e-9 * 50 * np.max(np.abs(np.diff(CHIRP))) * FS)


def test_bimorph_rating_is_the_real_limit():
    b = budget(rated_voltage_V=20)
    assert b.output_limit_V == 20
    with pytest.raises(SafetyLimitError, match="bimorph rated voltage 20 V.*≤ 0.4 V"):
        b.check(CHIRP, FS)


def test_amplifier_limit_when_lower_than_rating():
    b = budget(amplifier_output_limit_V=10, rated_voltage_V=100)
    with pytest.raises(SafetyLimitError, match="amplifier output limit 10 V"):
        b.check(CHIRP, FS)


def test_capacitive_current_limit():
    b = budget(capacitance_F=1e-6, current_limit_A=0.005)
    with pytest.raises(SafetyLimitError, match="capacitive current"):
        b.check(CHIRP, FS)


@pytest.mark.parametrize("index", [0, -1])
def test_must_start_and_end_at_zero(index):
    u = CHIRP.copy()
    u[index] = 0.1
    with pytest.raises(SafetyLimitError, match="start and end at 0 V"):
        budget().check(u, FS)


@pytest.mark.parametrize("u,match", [(np.array([0.0, np.nan, 0.0]), "NaN"), (np.zeros((2, 2)), "1-D"),
                                     (np.array([0.0]), "at least 2")])
def test_bad_waveforms(u, match):
    with pytest.raises(SafetyLimitError, match=match):
        budget().check(u, FS)


def test_input_limit():
    with pytest.raises(SafetyLimitError, match="input limit"):
        budget(gain=1, input_limit_V=0.1).check(CHIRP, FS)


@pytest.mark.parametrize("name", ["gain", "amplifier_output_limit_V", "rated_voltage_V", "input_limit_V",
                                  "capacitance_F", "current_limit_A"])
@pytest.mark.parametrize("value", [None, 0.0, -1.0, float("nan"), float("inf")])
def test_no_limit_value_switches_its_check_off(name, value):
    # issue 11, findings 1-2: a missing, zero or negative limit is an error, never "unlimited"
    with pytest.raises(ConfigError, match=name):
        budget(**{name: value})


def test_only_an_explicit_waiver_leaves_limits_out():
    waived = VoltageBudget(gain=50, amplifier_output_limit_V=750, allow_missing_limits=True)
    assert waived.check(CHIRP, FS).peak_current_A == 0.0          # the current check is off, openly
    with pytest.raises(ConfigError, match="rated_voltage_V"):
        VoltageBudget(gain=50, amplifier_output_limit_V=750)
    with pytest.raises(ConfigError, match="capacitance_F"):       # a waiver never admits a zero
        VoltageBudget(gain=50, amplifier_output_limit_V=750, capacitance_F=0.0, allow_missing_limits=True)


def test_trek_is_an_amplifier_and_checks_monitor():
    trek = Trek50750(rated_voltage_V=60, capacitance_F=100e-9, monitor_ratio=0.01, monitor_tolerance=0.05)
    assert isinstance(trek, Amplifier)
    trek.check_waveform(CHIRP, FS)
    good = trek.check_monitor(CHIRP, 0.01 * 50 * CHIRP)
    assert good.ok and good.rel_error == pytest.approx(0, abs=1e-12) and good.gain_estimate == pytest.approx(50)
    bad = trek.check_monitor(CHIRP, 0.01 * 40 * CHIRP)
    assert not bad.ok and bad.rel_error == pytest.approx(0.2) and bad.gain_estimate == pytest.approx(40)
    with pytest.raises(SafetyLimitError):
        trek.check_waveform(3 * CHIRP, FS)  # 75 V > the 60 V rating
    with pytest.raises(ValueError, match="equal length"):
        trek.check_monitor(CHIRP, CHIRP[:-1])


def test_burst_record_is_frozen_and_indexed():
    ch = Channel(name="velocity", unit="V", range=(-1, 1), samples=[0.0, 0.5, 0.0], clipped=False)
    rec = BurstRecord(fs_Hz=100.0, channels=(ch,), t_start_s=1.0)
    assert rec["velocity"] is ch and rec.n_samples == 3 and "velocity" in rec
    with pytest.raises(ValueError):
        ch.samples[0] = 1.0
    with pytest.raises(KeyError, match="channels are"):
        rec["nope"]
    other = Channel(name="drive_monitor", unit="V", range=(-1, 1), samples=[0.0], clipped=False)
    with pytest.raises(ValueError, match="differ in length"):
        BurstRecord(fs_Hz=100.0, channels=(ch, other), t_start_s=0.0)
    with pytest.raises(ValueError, match="fs_Hz"):
        BurstRecord(fs_Hz=0.0, channels=(ch,), t_start_s=0.0)


@pytest.mark.parametrize("u,fs,match", [
    (np.array([0.0, 0.5, 0.0]), 0.0, "sample rate"),
    (np.array([0.0, np.nan, 0.0]), 1e3, "finite"),
    (np.array([[0.0, 0.5, 0.0]]), 1e3, "1-D"),
    (np.array([0.0, 1.5, 0.0]), 1e3, "exceeds the AO limit 1 V"),
    (np.array([0.0, 0.5, 0.01]), 1e3, "start and end at 0 V"),
])
def test_source_waveform_checks(u, fs, match):
    with pytest.raises(SafetyLimitError, match=match):
        check_source_waveform(u, fs, max_amplitude_V=1.0, source="AO")


def test_source_waveform_is_a_read_only_copy():
    u = np.array([0.0, 0.5, 0.0])
    out = check_source_waveform(u, 1e3, max_amplitude_V=1.0, source="AO")
    u[1] = 9.0
    assert out[1] == 0.5 and not out.flags.writeable
