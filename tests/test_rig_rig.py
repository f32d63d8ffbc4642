"""The opened Rig on fakes: a whole burst, the budget before output, and 0 V on every exit path."""

from pathlib import Path

import numpy as np
import pytest

from fakes.bench import FakeBench
from labstand.errors import InstrumentError, SafetyLimitError
from labstand.hal import ROLE_PROTOCOLS
from labstand.errors import ConfigError
from labstand.rig import Rig, TableSchema

ROOT = Path(__file__).resolve().parents[1]
LAB = ROOT / "sessions" / "rigs" / "lab.toml"
ALT = ROOT / "tests" / "conformance" / "alt_rig.toml"
N, FS = 400, 4000.0
T = np.arange(N) / FS
CHIRP = 0.5 * np.sin(np.pi * T / T[-1]) ** 2 * np.sin(2 * np.pi * 80 * T)


def test_lab_rig_opens_every_role_on_fakes():
    bench = FakeBench()
    with Rig.open(LAB, backends=bench.backends()) as rig:
        for role, protocol in ROLE_PROTOCOLS.items():
            assert isinstance(rig.get(role), protocol)


def test_one_burst_through_the_rig():
    bench = FakeBench()
    with Rig.open(LAB, backends=bench.backends()) as rig:
        rig.check_drive(CHIRP, FS)
        rig.chirp_source.load(CHIRP, FS)
        rig.chirp_source.arm()
        rec = rig.daq.acquire(N, FS, fire=rig.chirp_source.fire)
        rig.chirp_source.wait_done(1.0)
        check = rig.amplifier.check_monitor(CHIRP, rec["drive_monitor"].samples)
    assert check.ok and check.gain_estimate == pytest.approx(50.0)
    assert bench.drive_level_V() == 0.0


def test_budget_refuses_before_anything_is_energized():
    bench = FakeBench()
    with Rig.open(LAB, backends=bench.backends()) as rig:
        with pytest.raises(SafetyLimitError, match="bimorph rated voltage 60 V"):
            rig.check_drive(3 * CHIRP, FS)  # 75 V at the PZT
        assert bench.ni.calls == []


def _leave(rig_path, how, bench):
    with Rig.open(rig_path, backends=bench.backends()) as rig:
        # Something left the drive up (a burst in flight when the block is left).
        bench.ni.ao_level["Dev1/ao0"] = 0.4
        bench.generator.state.update(out=True, offs=0.4)
        if how == "exception":
            raise RuntimeError("orchestrator bug")
        if how == "interrupt":
            raise KeyboardInterrupt
    return rig


@pytest.mark.parametrize("rig_path", [LAB, ALT], ids=["lab", "alt"])
@pytest.mark.parametrize("how", ["normal", "exception", "interrupt"])
def test_drive_at_zero_on_every_exit_path(rig_path, how):
    bench = FakeBench()
    if how == "normal":
        _leave(rig_path, how, bench)
    else:
        with pytest.raises(RuntimeError if how == "exception" else KeyboardInterrupt):
            _leave(rig_path, how, bench)
    if rig_path == LAB:
        assert bench.ni.ao_level["Dev1/ao0"] == 0.0
        assert bench.ofv3001.closed and bench.omega.closed
    else:
        assert bench.generator.state["out"] is False and bench.generator.state["offs"] == 0.0
        assert bench.generator.closed and bench.dpm3.closed
    assert bench.zaber.lines[-1].startswith("/1 1 stop") and bench.zaber.closed


def test_failed_open_makes_already_opened_instruments_safe():
    bench = FakeBench()
    backends = bench.backends()

    def broken(role, config, context):
        raise InstrumentError("port busy", instrument="stage")

    broken.schema = backends["zaber"].schema
    backends["zaber"] = broken
    bench.ni.ao_level["Dev1/ao0"] = 0.2
    with pytest.raises(InstrumentError, match="port busy"):
        Rig.open(LAB, backends=backends)
    assert bench.ni.ao_level["Dev1/ao0"] == 0.0 and bench.ofv3001.closed


def test_safe_state_failure_does_not_stop_the_others():
    bench = FakeBench()
    rig = Rig.open(LAB, backends=bench.backends())
    bench.ni.ao_level["Dev1/ao0"] = 0.2

    def fail():
        raise InstrumentError("cable pulled", instrument="zaber")

    rig.scan_stage.safe_state = fail
    with pytest.raises(InstrumentError, match="cable pulled"):
        with rig:
            pass
    assert bench.ni.ao_level["Dev1/ao0"] == 0.0 and bench.zaber.closed


def test_original_exception_wins_over_shutdown_errors():
    bench = FakeBench()
    rig = Rig.open(LAB, backends=bench.backends())
    rig.scan_stage.safe_state = lambda: (_ for _ in ()).throw(InstrumentError("also broken"))
    with pytest.raises(KeyboardInterrupt):
        with rig:
            raise KeyboardInterrupt


def test_subset_of_roles_and_missing_role():
    bench = FakeBench()
    with Rig.open(LAB, roles=["scan_stage"], backends=bench.backends()) as rig:
        assert rig.roles == ("scan_stage",)
        with pytest.raises(ConfigError, match="no instrument for the role"):
            rig.vibrometer


def test_backend_returning_the_wrong_thing_is_rejected(tmp_path):
    def wrong(role, config, context):
        return object()

    wrong.schema = {"scan_stage": TableSchema({})}
    p = tmp_path / "rig.toml"
    p.write_text('[scan_stage]\nbackend = "wrong"\n')
    with pytest.raises(ConfigError, match="does not implement ScanStage"):
        Rig.open(p, backends={"wrong": wrong})


def test_nidaq_chirp_source_without_an_ao_channel_names_the_key(tmp_path):
    text = LAB.read_text().replace('ao_channel = "ao0"', "")
    assert "ao_channel" not in text.split("[daq]")[1]
    p = tmp_path / "rig.toml"
    p.write_text(text)
    bench = FakeBench()
    with pytest.raises(ConfigError) as info:
        Rig.open(p, backends=bench.backends())
    assert info.value.key == "daq.ao_channel" and str(p) in str(info.value) and "ao0" in str(info.value)
    assert bench.ni.calls == []


@pytest.mark.parametrize("rig_path", [LAB, ALT], ids=["lab", "alt"])
def test_every_load_through_the_rig_passes_the_budget_first(rig_path):
    bench = FakeBench()
    # 0.5 V peak at 4 kHz: within both sources' 1 V limit and the 60 V rating, but 100 nF x 50 x 12.6 kV/s
    # = 63 mA is over the Trek's 50 mA, which only the budget knows.
    fs = 40_000.0
    t = np.arange(400) / fs
    fast = 0.5 * np.sin(np.pi * t / t[-1]) ** 2 * np.sin(2 * np.pi * 4000 * t)
    with Rig.open(rig_path, roles=["chirp_source"], backends=bench.backends()) as rig:
        assert "amplifier" in rig.roles  # opened with the source: it holds the budget
        sent_before = list(bench.generator.lines)
        with pytest.raises(SafetyLimitError, match="current limit"):
            rig.chirp_source.load(fast, fs)
        with pytest.raises(SafetyLimitError, match="bimorph rated voltage"):
            rig.chirp_source.load(3 * CHIRP, FS)  # checked before the source's own 1 V limit
        assert bench.generator.lines == sent_before and bench.ni.calls == []
        assert rig.chirp_source.read_state()["loaded_samples" if rig_path == LAB else "output_on"] in (0, False)
        rig.chirp_source.load(CHIRP, FS)
    assert bench.drive_level_V() == 0.0
