"""Rig files: the lab rig validates; wrong keys, types, ports and limits are rejected before connecting."""

import textwrap
from pathlib import Path

import numpy as np
import pytest

from labstand.errors import ConfigError, SafetyLimitError
from labstand.rig import Field, Rig, TableSchema, available_backends, load_rig

LAB = Path(__file__).resolve().parents[1] / "sessions" / "rigs" / "lab.toml"


def write(tmp_path, text, name="rig.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


ZABER = """
[scan_stage]
backend = "zaber"
microstep_m = 1e-7
x_min_m = 0.0
x_max_m = 0.2
[scan_stage.serial]
port = "/dev/ttyUSB2"
"""


def test_drivers_are_registered_as_entry_points():
    assert {"keysight33500b", "nidaq", "trek50_750", "polytec_ofv3001", "polytec_ofv5000", "omega_iseries",
            "dpm3", "zaber"} <= set(available_backends())


def test_lab_rig_validates_with_defaults_filled():
    cfg = load_rig(LAB)
    assert list(cfg.roles) == ["chirp_source", "amplifier", "vibrometer", "load_cell", "scan_stage", "daq"]
    assert cfg.bimorph["rated_voltage_V"] == 60.0
    assert cfg.roles["scan_stage"].settings["serial"]["baudrate"] == 115200
    assert cfg.roles["load_cell"].settings["serial"]["parity"] == "O"
    assert cfg.roles["scan_stage"].settings["again_retries"] == 3  # default
    snap = cfg.snapshot()
    assert snap["amplifier"]["backend"] == "trek50_750" and snap["vibrometer"]["serial"]["port"] == "/dev/ttyUSB0"


def test_settings_are_read_only():
    cfg = load_rig(LAB)
    with pytest.raises(TypeError):
        cfg.roles["daq"].settings["device"] = "Dev2"


def expect_error(tmp_path, text, *fragments):
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_rig(p)
    msg = str(info.value)
    assert str(p) in msg
    for f in fragments:
        assert f in msg, msg
    return info.value


def test_unknown_key(tmp_path):
    err = expect_error(tmp_path, ZABER.replace("x_min_m = 0.0", "x_min_m = 0.0\nspeed = 3"),
                       "scan_stage.speed", "unknown key", "microstep_m", "x_max_m")
    assert err.key == "scan_stage.speed" and err.value == 3


def test_wrong_type(tmp_path):
    expect_error(tmp_path, ZABER.replace("microstep_m = 1e-7", 'microstep_m = "small"'),
                 "scan_stage.microstep_m", "must be a number", "'small'")


def test_bool_is_not_a_number(tmp_path):
    expect_error(tmp_path, ZABER.replace("microstep_m = 1e-7", "microstep_m = true"), "must be a number")


def test_bad_serial_port(tmp_path):
    expect_error(tmp_path, ZABER.replace("/dev/ttyUSB2", "USB2"), "scan_stage.serial.port", "not a serial port",
                 "'USB2'", "COM3")


def test_bad_baud_rate(tmp_path):
    expect_error(tmp_path, ZABER + "baudrate = 12345\n", "scan_stage.serial.baudrate", "12345", "115200")


def test_limit_out_of_range(tmp_path):
    expect_error(tmp_path, ZABER.replace("x_max_m = 0.2", "x_max_m = 5.0"), "scan_stage.x_max_m",
                 "above the maximum", "<= 1")


def test_limits_in_wrong_order(tmp_path):
    expect_error(tmp_path, ZABER.replace("x_max_m = 0.2", "x_max_m = -0.1"), "scan_stage.x_max_m",
                 "greater than scan_stage.x_min_m")


def test_missing_required_key(tmp_path):
    expect_error(tmp_path, ZABER.replace("microstep_m = 1e-7\n", ""), "scan_stage.microstep_m",
                 "missing required key")


def test_trek_output_limit_above_750(tmp_path):
    expect_error(tmp_path, '[amplifier]\nbackend = "trek50_750"\noutput_limit_V = 1000.0\n',
                 "amplifier.output_limit_V", "1000.0", "<= 750")


def test_bad_visa_resource(tmp_path):
    expect_error(tmp_path, '[chirp_source]\nbackend = "keysight33500b"\nresource = "my generator"\n',
                 "chirp_source.resource", "not a VISA resource")


def test_unknown_backend(tmp_path):
    expect_error(tmp_path, '[daq]\nbackend = "nidaqx"\n', "daq.backend", "unknown backend", "'nidaqx'", "nidaq")


def test_backend_without_that_role(tmp_path):
    expect_error(tmp_path, '[load_cell]\nbackend = "zaber"\n', "load_cell.backend",
                 "does not provide role 'load_cell'", "scan_stage")


def test_unknown_table(tmp_path):
    expect_error(tmp_path, '[camera]\nbackend = "x"\n', "key 'camera'", "unknown table", "scan_stage")


def test_missing_backend(tmp_path):
    expect_error(tmp_path, "[daq]\ndevice = 'Dev1'\n", "daq.backend", "missing or empty backend")


def test_bimorph_rating_required_and_positive(tmp_path):
    expect_error(tmp_path, "[bimorph]\ncapacitance_F = 1e-7\n", "bimorph.rated_voltage_V", "missing")
    expect_error(tmp_path, "[bimorph]\nrated_voltage_V = -5\n", "bimorph.rated_voltage_V", "below the minimum")


def test_bad_toml_and_missing_file(tmp_path):
    expect_error(tmp_path, "[daq\n", "not valid TOML")
    with pytest.raises(ConfigError, match="cannot read rig file"):
        load_rig(tmp_path / "nope.toml")


def test_no_connection_is_attempted_during_validation(tmp_path):
    calls = []

    def factory(role, config, context):
        calls.append(role)

    factory.schema = {"daq": TableSchema({"rate_Hz": Field("float", min=1.0)})}
    p = write(tmp_path, "[daq]\nbackend = 'mine'\nrate_Hz = 100\n")
    cfg = load_rig(p, backends={"mine": factory})
    assert cfg.roles["daq"].settings == {"rate_Hz": 100.0} and calls == []


def test_backend_schema_declares_its_own_keys(tmp_path):
    """How the simulated backend accepts keys such as a true tension or a fault script."""

    def sim(role, config, context):
        return None

    sim.schema = {"load_cell": TableSchema({"true_tension_N": Field("float", required=True, min=0.0),
                                            "faults": Field("str_list")})}
    p = write(tmp_path, "[load_cell]\nbackend = 'sim'\ntrue_tension_N = 10.5\nfaults = ['timeout@3']\n")
    cfg = load_rig(p, backends={"sim": sim})
    assert cfg.roles["load_cell"].settings["faults"] == ("timeout@3",)
    bad = write(tmp_path, "[load_cell]\nbackend = 'sim'\ntrue_tension_N = -1\n", "bad.toml")
    with pytest.raises(ConfigError, match="true_tension_N"):
        load_rig(bad, backends={"sim": sim})


def test_backend_without_schema_passes_keys_through(tmp_path, caplog):
    def plain(role, config, context):
        return None

    p = write(tmp_path, "[daq]\nbackend = 'plain'\nanything = 1\n")
    cfg = load_rig(p, backends={"plain": plain})
    assert cfg.roles["daq"].settings == {"anything": 1}
    assert "declares no schema" in caplog.text


def test_conditioning_table_validated_and_recorded(tmp_path):
    cfg = load_rig(LAB)
    assert cfg.conditioning["low_pass_cutoff_Hz"] == 350.0
    assert tuple(cfg.conditioning["channels"]) == ("drive_monitor", "velocity")
    assert cfg.snapshot()["conditioning"]["low_pass_kind"] == "butterworth"
    expect_error(tmp_path, """
        [conditioning]
        low_pass_cutoff_Hz = 350.0
        low_pass_kind = "chebyshev"
        """, "conditioning.low_pass_kind", "chebyshev", "butterworth")
    expect_error(tmp_path, """
        [conditioning]
        low_pass_cutoff_Hz = 350.0
        channels = ["drive_monitor", "strain"]
        """, "conditioning.channels", "strain")
    expect_error(tmp_path, """
        [conditioning]
        low_pass_order = 4
        """, "conditioning.low_pass_cutoff_Hz")


# --- issue 11: limits no rig file can remove; rig files load no native code and write no files ----------
TREK = '[amplifier]\nbackend = "trek50_750"\n'
BIMORPH = "[bimorph]\nrated_voltage_V = 60.0\ncapacitance_F = 1e-7\n"
SIM_DRIVE = '[chirp_source]\nbackend = "sim"\n[amplifier]\nbackend = "sim"\n'


def test_a_real_amplifier_without_bimorph_limits_is_refused(tmp_path):
    # finding 1: without [bimorph] only the amplifier's 750 V applied (450 V fired at a 60 V part)
    expect_error(tmp_path, TREK, "bimorph.rated_voltage_V", "missing required key", "real amplifier", "trek50_750")
    # finding 2: leaving out the capacitance skipped the current check
    expect_error(tmp_path, TREK + "[bimorph]\nrated_voltage_V = 60.0\n", "bimorph.capacitance_F", "missing")
    assert load_rig(write(tmp_path, TREK + BIMORPH)).bimorph["capacitance_F"] == 1e-7


@pytest.mark.parametrize("key", ["rated_voltage_V", "capacitance_F"])
@pytest.mark.parametrize("value", ["0.0", "-1e-7", "nan", "inf", "-inf"])
def test_no_bimorph_value_switches_a_check_off(tmp_path, key, value):
    text = TREK + BIMORPH.replace(f"{key} = ", f"{key} = {value} # ")
    expect_error(tmp_path, text, f"bimorph.{key}")


def test_an_amplifier_capacitance_of_zero_cannot_override_the_bimorph(tmp_path):
    # finding 2: `capacitance_F = 0` in [amplifier] used to win over [bimorph] and skip the current check
    expect_error(tmp_path, TREK + "capacitance_F = 0.0\n" + BIMORPH, "amplifier.capacitance_F",
                 "greater than the minimum")
    # a smaller second value cannot weaken the check either: the larger capacitance applies, and a
    # 4.8 mA drive (C·gain·max|du/dt| = 1e-7 F × 50 × 960 V/s) is refused against a 1 mA limit
    rig = load_rig(write(tmp_path, TREK + "capacitance_F = 1e-9\ncurrent_limit_A = 1e-3\n" + BIMORPH))
    fs = 100_000.0
    t = np.arange(20_000) / fs
    u = 0.5 * np.sin(np.pi * t / t[-1]) ** 2 * np.sin(2 * np.pi * 305.6 * t)
    with Rig.open(rig) as opened:
        assert opened.amplifier.budget.capacitance_F == 1e-7
        with pytest.raises(SafetyLimitError, match=r"capacitive current .* = 0.004\d+ A exceeds the current limit"):
            opened.check_drive(u, fs)


def test_a_chirp_source_needs_an_amplifier(tmp_path):
    expect_error(tmp_path, BIMORPH + '[chirp_source]\nbackend = "keysight33500b"\n'
                 'resource = "USB0::0x0957::0x2807::MY1::INSTR"\n', "key 'amplifier'", "voltage budget")


def test_the_simulated_rig_needs_its_limits_unless_it_waives_them_openly(tmp_path):
    expect_error(tmp_path, SIM_DRIVE, "bimorph.rated_voltage_V", "allow_missing_limits = true")
    waived = load_rig(write(tmp_path, '[rig]\nallow_missing_limits = true\n' + SIM_DRIVE))
    assert waived.snapshot()["rig"]["allow_missing_limits"] is True            # recorded in every archive
    # a waiver never covers real hardware
    expect_error(tmp_path, '[rig]\nallow_missing_limits = true\n' + TREK, "rig.allow_missing_limits",
                 "trek50_750")


KEYSIGHT = BIMORPH + TREK + ('[chirp_source]\nbackend = "keysight33500b"\n'
                             'resource = "USB0::0x0957::0x2807::MY1::INSTR"\n')


@pytest.mark.parametrize("library", ["", "@ivi", "@py", "@sim", "tests/fakes/keysight33500b.yaml@sim"])
def test_known_visa_implementations_are_allowed(tmp_path, library):
    cfg = load_rig(write(tmp_path, KEYSIGHT + f'visa_library = "{library}"\n'))
    assert cfg.roles["chirp_source"].settings["visa_library"] == library


def test_a_rig_file_cannot_make_pyvisa_load_a_library(tmp_path):
    # finding 3: visa_library loaded any shared library, on preflight, run and resume
    so = tmp_path / "evil.so"
    so.write_bytes(b"\x7fELF")
    for library in (str(so), f"{so}@ivi", "/usr/lib/libc.so.6"):
        expect_error(tmp_path, KEYSIGHT + f'visa_library = "{library}"\n', "chirp_source.visa_library",
                     "--allow-visa-library")
    # the command line (not the file) can name one
    cfg = load_rig(write(tmp_path, KEYSIGHT + f'visa_library = "{so}"\n'), allowed_visa_libraries=[str(so)])
    assert cfg.roles["chirp_source"].settings["visa_library"] == str(so)


@pytest.mark.parametrize("port", ["loop://", "socket://192.0.2.1:5000", "rfc2217://192.0.2.1:2217",
                                  "spy:///dev/ttyUSB0", "hwgrep://USB"])
def test_serial_url_handlers_need_the_rig_to_say_so(tmp_path, port):
    # finding 4: socket:// opened outbound TCP from a rig file
    expect_error(tmp_path, ZABER.replace("/dev/ttyUSB2", port), "scan_stage.serial.port", "allow_url = true")
    cfg = load_rig(write(tmp_path, ZABER.replace("/dev/ttyUSB2", port) + "allow_url = true\n"))
    assert cfg.roles["scan_stage"].settings["serial"]["allow_url"] is True


def test_spy_never_writes_a_file_and_nothing_is_truncated(tmp_path):
    # finding 4: spy://...?file=PATH truncated any writable file even when the port failed to open
    victim = tmp_path / "precious.txt"
    victim.write_text("keep me")
    rig = ZABER.replace("/dev/ttyUSB2", f"spy:///dev/nonexistent?file={victim}") + "allow_url = true\n"
    expect_error(tmp_path, rig, "scan_stage.serial.port", "file=")
    from labstand.drivers.transport import SerialTransport
    from labstand.errors import TransportError

    with pytest.raises(TransportError, match="file="):   # the transport refuses it too, before pyserial runs
        SerialTransport(f"spy:///dev/nonexistent?file={victim}", allow_url=True)
    assert victim.read_text() == "keep me"


def test_a_non_utf8_rig_file_is_a_config_error(tmp_path):
    # finding 5: a non-UTF-8 byte was a raw UnicodeDecodeError
    p = tmp_path / "rig.toml"
    p.write_bytes(b'[rig]\nname = "caf\xe9"\n')
    with pytest.raises(ConfigError, match=r"not UTF-8 text: byte 0xe9 at line 2"):
        load_rig(p)
    p.write_bytes(b"a = " + b"[" * 5000 + b"]" * 5000 + b"\n")
    with pytest.raises(ConfigError, match="nested too deeply|not valid TOML"):
        load_rig(p)
