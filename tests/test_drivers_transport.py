"""Transport failures and bad readings on real links (issue 11, findings 7 and 8): a pty stands in for a
serial device that is unplugged mid-run; every failure is a typed error naming the role and the port, and
the scan journals it with its type after the drive was made safe."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest

from fakes.bench import FakeBench
from fakes.devices import FakeMeter, FakeOfv5000
from labstand.cli import main
from labstand.drivers.loadcell import Calibration, Dpm3, OmegaISeries
from labstand.drivers.polytec import Ofv5000
from labstand.drivers.transport import SerialTransport, VisaTransport
from labstand.errors import InstrumentError, TransportError
from labstand.rig import Rig

ROOT = Path(__file__).resolve().parents[1]
LAB = ROOT / "sessions" / "rigs" / "lab.toml"
posix_only = pytest.mark.skipif(os.name != "posix", reason="needs a pty")


@posix_only
def test_a_serial_device_unplugged_mid_run_is_a_transport_error_naming_role_and_port():
    import pty

    master, slave = pty.openpty()
    port = os.ttyname(slave)
    link = SerialTransport(port, role="load_cell", timeout_s=0.05)
    link.write(b"*1B1\r")
    assert os.read(master, 16) == b"*1B1\r"
    os.close(master)                                   # the USB adapter is pulled out
    with pytest.raises(TransportError) as info:
        link.write(b"*1B1\r")
        link.read_until(b"\r")
    err = info.value
    assert err.role == "load_cell" and err.port == port and isinstance(err, InstrumentError)
    assert f"load_cell on {port}" in str(err) and "Input/output error" in str(err)
    os.close(slave)


def test_a_missing_serial_device_names_role_and_port():
    with pytest.raises(TransportError, match=r"vibrometer on /dev/ttyLABSTAND9: open failed.*labstand resources"):
        SerialTransport("/dev/ttyLABSTAND9", role="vibrometer")


@posix_only
def test_unsupported_framing_from_termios_is_typed(monkeypatch):
    # finding 7: termios.error is not an OSError, so it escaped as a raw traceback
    import termios

    import serial

    def refuse(*args, **kwargs):
        raise termios.error(22, "Invalid argument")

    monkeypatch.setattr(serial, "serial_for_url", refuse)
    with pytest.raises(TransportError, match=r"scan_stage on /dev/ttyUSB2: open failed.*Invalid argument"):
        SerialTransport("/dev/ttyUSB2", role="scan_stage", stopbits=1.5)


def test_missing_visa_is_a_transport_error():
    # finding 7: a missing VISA library was a raw ValueError
    try:
        import pyvisa

        pyvisa.ResourceManager("").close()
        pytest.skip("this machine has a system VISA library")
    except (ValueError, OSError):
        pass
    with pytest.raises(TransportError, match=r"chirp_source on USB0::.*INSTR: open failed.*install NI-VISA"):
        VisaTransport("USB0::0x0957::0x2807::MY1::INSTR", visa_library="", role="chirp_source")


def test_preflight_names_the_transport_error_of_each_role(tmp_path, capsys):
    rig = tmp_path / "rig.toml"
    rig.write_text(LAB.read_text().replace('"/dev/ttyUSB0"', '"/dev/ttyLABSTAND7"'))
    bench = FakeBench()
    backends = bench.backends()
    from labstand.drivers.backends import BACKENDS

    backends["polytec_ofv3001"] = BACKENDS["polytec_ofv3001"]   # the real serial link, on a missing port
    from labstand.rig import preflight

    entries = {e.role: e for e in preflight(rig, backends=backends)}
    assert not entries["vibrometer"].ok
    assert entries["vibrometer"].error.startswith("TransportError: vibrometer on /dev/ttyLABSTAND7")
    assert all(e.ok for r, e in entries.items() if r != "vibrometer")


@pytest.mark.parametrize("reply", ["     nan", "infinity", "-inf    ", "  1e999 "])
def test_dpm3_refuses_non_finite_readings(reply):
    # finding 8: float() took 'nan' and 'infinity'
    meter = FakeMeter(kind="dpm3")
    meter.respond = lambda line: None if line == "*1A1" else reply
    with pytest.raises(InstrumentError, match="not"):
        Dpm3(meter, Calibration()).read_tension_N()


def test_omega_refuses_a_reading_that_overflows():
    meter = FakeMeter(kind="omega")
    meter.respond = lambda line: "X01" + "9" * 400
    with pytest.raises(InstrumentError, match="not a finite number"):
        OmegaISeries(meter, Calibration()).read_tension_N()


def test_ofv5000_refuses_a_nan_signal_level():
    device = FakeOfv5000()
    real = device.respond
    device.respond = lambda line: "nan" if line.startswith("Get,SignalLevel") else real(line)
    with pytest.raises(InstrumentError, match="signal level is not a finite number"):
        Ofv5000(device).signal_level()


def test_preflight_json_with_a_nan_meter_is_strict_json_and_names_the_error(tmp_path, capsys, monkeypatch):
    # finding 8: `preflight --json` printed NaN, which is not JSON
    bench = FakeBench()
    bench.dpm3.respond = lambda line: None if line == "*1A1" else "     nan"
    preflight_module = sys.modules["labstand.rig.preflight"]   # the package re-exports the function's name
    real = preflight_module.preflight
    monkeypatch.setattr(preflight_module, "preflight",
                        lambda rig, **kw: real(rig, backends=bench.backends(), **kw))
    alt = ROOT / "tests" / "conformance" / "alt_rig.toml"
    assert main(["preflight", str(alt), "--json"]) == 1
    out = capsys.readouterr().out
    doc = json.loads(out)                        # strict JSON: json.loads rejects nothing, so also check:
    assert "NaN" not in out and "Infinity" not in out
    load_cell = [e for e in doc["entries"] if e["role"] == "load_cell"][0]
    assert not load_cell["ok"] and "GarbledReplyError" in load_cell["error"] and "nan" in load_cell["error"]


def test_a_nan_tension_from_any_backend_stops_the_scan_typed():
    # finding 8: `run --json` crashed after a finished run when a tension was NaN
    from labstand.hal.records import finite_reading

    with pytest.raises(InstrumentError, match="load_cell: tension reading is not finite"):
        finite_reading(float("nan"), role="load_cell", quantity="tension reading")
    with pytest.raises(InstrumentError, match="not a positive finite number"):
        finite_reading(0.0, role="vibrometer", quantity="velocity range", positive=True)
    from labstand.hal import Channel

    with pytest.raises(InstrumentError, match="1 of 3 samples are NaN or inf"):
        Channel("velocity", "V", (-10.0, 10.0), [0.0, float("nan"), 0.0], False)
