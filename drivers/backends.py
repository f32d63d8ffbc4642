"""Entry-point factories for the real drivers, each with the schema of its rig-file table.

Every backend is a :class:`DriverBackend`: a schema, a way to open its link (serial port, VISA resource,
NI task factory) from the validated table, and a builder that puts the driver on that link. Tests and
lab scripts swap only the link: ``ZABER.with_link(lambda cfg: fake)`` is the same backend, same schema,
on a fake transport.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any

from labstand.drivers.keysight33500b import Keysight33500B
from labstand.drivers.loadcell import Calibration, Dpm3, OmegaISeries
from labstand.drivers.nidaq import NiDaqAcquisition, NiDaqChirpSource, NiDaqDevice
from labstand.drivers.polytec import OFV3001_DECODERS, Ofv3001, Ofv5000
from labstand.drivers.transport import SerialTransport, VisaTransport
from labstand.drivers.trek import Trek50750
from labstand.drivers.zaber import StageCalibration, ZaberStage
from labstand.errors import ConfigError
from labstand.rig.loader import actuator_capacitance_F
from labstand.rig.registry import BackendContext
from labstand.rig.schema import Field, TableSchema, require_less, serial_schema


@dataclass(frozen=True)
class DriverBackend:
    """A backend factory: ``backend(role, config, context) -> instrument``.

    Attributes
    ----------
    schema : Mapping[str, TableSchema]
        Role → accepted keys (read by the rig loader).
    open_link : callable
        ``open_link(config, role) -> link`` (a Transport, or for NI-DAQ a task factory and device query);
        the role is named in every transport error.
    build : callable
        ``build(role, config, context, link) -> instrument``.
    offline : bool
        The instrument is configuration only (no link, nothing to open): ``run --plan`` may build it to
        check the plan against it without hardware.
    """

    schema: Mapping[str, TableSchema]
    open_link: Callable[[Mapping[str, Any], str], Any]
    build: Callable[[str, Mapping[str, Any], BackendContext, Any], Any]
    offline: bool = False

    @property
    def offline_roles(self) -> tuple[str, ...]:
        """Roles this backend builds without touching hardware (see ``labstand.rig.builds_offline``)."""
        return tuple(self.schema) if self.offline else ()

    def __call__(self, role: str, config: Mapping[str, Any], context: BackendContext) -> Any:
        if role not in self.schema:
            raise ConfigError(f"backend does not provide role '{role}'", key=role,
                              allowed=", ".join(sorted(self.schema)))
        link = self.open_link(config, role)
        try:
            return self.build(role, config, context, link)
        except BaseException:
            close = getattr(link, "close", None)
            if callable(close):
                close()
            raise

    def with_link(self, open_link: Callable[[Mapping[str, Any]], Any]) -> "DriverBackend":
        """The same backend opening its link with ``open_link(config)`` (for fakes)."""
        return replace(self, open_link=lambda config, role: open_link(config))


def _serial(config: Mapping[str, Any], role: str) -> SerialTransport:
    s = config["serial"]
    return SerialTransport(s["port"], baudrate=s["baudrate"], bytesize=s["bytesize"], parity=s["parity"],
                           stopbits=s["stopbits"], timeout_s=s["timeout_s"], role=role,
                           allow_url=s["allow_url"])


CALIBRATION_SCHEMA = TableSchema({
    "newtons_per_unit": Field("float", required=True, min=1e-9, max=1e9, doc="N per displayed meter unit"),
    "zero_units": Field("float", default=0.0, doc="reading taken as zero, meter units"),
    "capacity_N": Field("float", min=0.0, doc="load-cell capacity from its certificate, N"),
    "rated_output_mV_V": Field("float", min=0.0, doc="rated output, mV/V"),
    "excitation_V": Field("float", min=0.0, max=30.0, doc="bridge excitation, V"),
})


def _calibration(config: Mapping[str, Any]) -> Calibration:
    c = config["calibration"]
    return Calibration(newtons_per_unit=c["newtons_per_unit"], zero_units=c["zero_units"],
                       capacity_N=c.get("capacity_N"), rated_output_mV_V=c.get("rated_output_mV_V"),
                       excitation_V=c.get("excitation_V"))


# --- Keysight 33500B -----------------------------------------------------------------------------
keysight33500b = DriverBackend(
    schema={"chirp_source": TableSchema({
        "resource": Field("visa_resource", required=True, doc="VISA resource string"),
        "visa_library": Field("visa_library", default="",
                              doc="pyvisa backend: '' system VISA, '@ivi', '@py' pyvisa-py, 'file.yaml@sim'; "
                                  "any other needs --allow-visa-library on the command line"),
        "channel": Field("int", default=1, choices=(1, 2)),
        "arb_name": Field("str", default="chirp"),
        "max_amplitude_V": Field("float", default=5.0, min=0.001, max=10.0, doc="source peak limit, V"),
        "max_points": Field("int", default=1_000_000, min=8, max=64_000_000, doc="arb length limit (CHECK)"),
        "timeout_s": Field("float", default=5.0, min=0.1, max=120.0),
    })},
    open_link=lambda c, role: VisaTransport(c["resource"], visa_library=c["visa_library"],
                                            timeout_s=c["timeout_s"], role=role),
    build=lambda role, c, ctx, link: Keysight33500B(link, channel=c["channel"], arb_name=c["arb_name"],
                                                    max_amplitude_V=c["max_amplitude_V"],
                                                    max_points=c["max_points"], timeout_s=c["timeout_s"]),
)


# --- NI-DAQ ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class NiDaqLink:
    """What the NI-DAQ driver needs from the outside world (defaults: real nidaqmx)."""

    task_factory: Callable[[str], Any] | None = None
    device_info: Callable[[str], dict[str, Any]] | None = None


def _nidaq_device(context: BackendContext, link: NiDaqLink, file: str) -> NiDaqDevice:
    daq = context.rig.roles.get("daq")
    if daq is None or daq.backend != "nidaq":
        raise ConfigError("the nidaq chirp source needs a [daq] table with backend = \"nidaq\" (it plays the "
                          "drive on that DAQ's clock)", file=file, key="daq.backend",
                          value=daq.backend if daq else None, allowed="nidaq")
    c = daq.settings
    devices = context.shared.setdefault("nidaq", {})
    if c["device"] not in devices:
        devices[c["device"]] = NiDaqDevice(
            c["device"], monitor_channel=c["monitor_channel"], velocity_channel=c["velocity_channel"],
            ao_channel=c.get("ao_channel"), loopback_channel=c.get("loopback_channel"),
            monitor_range_V=c["monitor_range_V"], velocity_range_V=c["velocity_range_V"],
            ao_range_V=c["ao_range_V"], start_trigger=c.get("start_trigger"), task_factory=link.task_factory,
            device_info=link.device_info)
    return devices[c["device"]]


def _build_nidaq(role: str, c: Mapping[str, Any], ctx: BackendContext, link: NiDaqLink) -> Any:
    file = str(ctx.rig_path or "<rig>")
    dev = _nidaq_device(ctx, link, file)
    if role == "daq":
        return NiDaqAcquisition(dev)
    if c["device"] != dev.device:
        raise ConfigError("the chirp source must be the [daq] device", file=file, key="chirp_source.device",
                          value=c["device"], allowed=repr(dev.device))
    if dev.ao_channel is None:
        raise ConfigError("the nidaq chirp source plays on the [daq] AO channel, which is not set", file=file,
                          key="daq.ao_channel", value=None, allowed="an AO channel such as \"ao0\"")
    return NiDaqChirpSource(dev, max_amplitude_V=c["max_amplitude_V"])


_CHANNEL = r"ai0…ai31 / ao0…ao3"
nidaq = DriverBackend(
    schema={
        "daq": TableSchema({
            "device": Field("str", required=True, doc="NI MAX device name, e.g. Dev1"),
            "monitor_channel": Field("str", default="ai0", doc=f"AI for the amplifier monitor ({_CHANNEL})"),
            "velocity_channel": Field("str", default="ai1", doc="AI for the vibrometer output"),
            "ao_channel": Field("str", doc="AO driving the amplifier (only when the DAQ is the chirp source)"),
            "loopback_channel": Field("str", doc="AI wired to the AO output, recorded as drive_out"),
            "monitor_range_V": Field("float", default=10.0, min=0.1, max=10.0),
            "velocity_range_V": Field("float", default=10.0, min=0.1, max=10.0),
            "ao_range_V": Field("float", default=10.0, min=0.1, max=10.0),
            "start_trigger": Field("str", doc="digital edge starting the AI, e.g. /Dev1/PFI0 (external source)"),
        }),
        "chirp_source": TableSchema({
            "device": Field("str", required=True, doc="must equal [daq].device"),
            "max_amplitude_V": Field("float", default=1.0, min=0.001, max=10.0, doc="AO peak limit, V"),
        }),
    },
    open_link=lambda c, role: NiDaqLink(),
    build=_build_nidaq,
)


# --- Trek 50/750 -----------------------------------------------------------------------------------
def _build_trek(role: str, c: Mapping[str, Any], ctx: BackendContext, link: Any) -> Trek50750:
    bimorph = ctx.rig.bimorph or {}
    return Trek50750(gain=c["gain"], output_limit_V=c["output_limit_V"],
                     rated_voltage_V=bimorph.get("rated_voltage_V"), input_limit_V=c["input_limit_V"],
                     current_limit_A=c["current_limit_A"],
                     capacitance_F=actuator_capacitance_F(c, bimorph),
                     monitor_ratio=c["monitor_ratio"], monitor_tolerance=c["monitor_tolerance"],
                     zero_tolerance_V=c["zero_tolerance_V"])


trek50_750 = DriverBackend(
    schema={"amplifier": TableSchema({
        "gain": Field("float", default=50.0, min=0.1, max=1000.0, doc="V/V"),
        "output_limit_V": Field("float", default=750.0, min=1.0, max=750.0, doc="amplifier output limit, V"),
        "input_limit_V": Field("float", default=15.0, min=0.01, max=15.0, doc="input limit, V"),
        "current_limit_A": Field("float", default=0.05, min=1e-6, max=0.2, doc="output current limit, A (CHECK)"),
        "capacitance_F": Field("float", min=0.0, min_exclusive=True, max=1e-3,
                               doc="actuator capacitance, F; the larger of this and [bimorph] applies"),
        "monitor_ratio": Field("float", default=0.01, min=1e-4, max=1.0, doc="monitor V per output V (CHECK)"),
        "monitor_tolerance": Field("float", default=0.05, min=1e-4, max=1.0, doc="relative RMS"),
        "zero_tolerance_V": Field("float", default=1e-3, min=0.0, max=0.1),
    })},
    open_link=lambda c, role: None,
    build=_build_trek,
    offline=True,
)


# --- Polytec -----------------------------------------------------------------------------------------
polytec_ofv3001 = DriverBackend(
    schema={"vibrometer": TableSchema({
        "serial": Field("table", schema=serial_schema(baudrate=9600), doc="baud rate and framing: CHECK"),
        "decoder": Field("str", default="OVD-01", choices=tuple(OFV3001_DECODERS)),
        "low_pass": Field("str", default="unknown", doc="velocity low-pass setting, for the metadata"),
    })},
    open_link=_serial,
    build=lambda role, c, ctx, link: Ofv3001(link, decoder=c["decoder"], low_pass=c["low_pass"]),
)

polytec_ofv5000 = DriverBackend(
    schema={"vibrometer": TableSchema({
        "serial": Field("table", schema=serial_schema(baudrate=115200)),
        "decoder_index": Field("int", default=0, min=0, max=9, doc="velocity decoder (VeloDec) index"),
        "filter_index": Field("int", default=0, min=0, max=9, doc="velocity filter (VeloFilter) index"),
        "list_separators": Field("str", default=",;", doc="GetDevInfo list separators (CHECK)"),
        "error_prefix": Field("str", default="error", doc="how error replies start (CHECK)"),
    })},
    open_link=_serial,
    build=lambda role, c, ctx, link: Ofv5000(link, decoder_index=c["decoder_index"],
                                             filter_index=c["filter_index"],
                                             list_separators=c["list_separators"], error_prefix=c["error_prefix"]),
)


# --- Load-cell meters -----------------------------------------------------------------------------
omega_iseries = DriverBackend(
    schema={"load_cell": TableSchema({
        "serial": Field("table", schema=serial_schema(baudrate=9600, bytesize=7, parity="O"),
                        doc="framing CHECK (9600 or 19200, 7-O-1 common)"),
        "recognition": Field("str", default="*", doc="recognition character (CHECK)"),
        "address": Field("int", min=0, max=99, doc="RS-485 address (omit for RS-232)"),
        "calibration": Field("table", schema=CALIBRATION_SCHEMA, required=True),
    })},
    open_link=_serial,
    build=lambda role, c, ctx, link: OmegaISeries(link, _calibration(c), recognition=c["recognition"],
                                                  address=c.get("address")),
)

dpm3 = DriverBackend(
    schema={"load_cell": TableSchema({
        "serial": Field("table", schema=serial_schema(baudrate=9600)),
        "address": Field("int", default=1, min=0, max=9),
        "overload_letters": Field("str", default="O", doc="reply letters meaning overload (CHECK)"),
        "command_mode": Field("bool", default=True, doc="send *<a>A1 once first (CHECK)"),
        "calibration": Field("table", schema=CALIBRATION_SCHEMA, required=True),
    })},
    open_link=_serial,
    build=lambda role, c, ctx, link: Dpm3(link, _calibration(c), address=c["address"],
                                          overload_letters=c["overload_letters"], command_mode=c["command_mode"]),
)


# --- Zaber --------------------------------------------------------------------------------------------
zaber = DriverBackend(
    schema={"scan_stage": TableSchema({
        "serial": Field("table", schema=serial_schema(baudrate=115200)),
        "device": Field("int", default=1, min=1, max=99),
        "axis": Field("int", default=1, min=1, max=9),
        "microstep_m": Field("float", required=True, min=1e-12, max=1e-3, doc="travel per microstep, m (CHECK)"),
        "x_at_zero_m": Field("float", default=0.0, min=-1.0, max=1.0, doc="strip x at stage position 0, m"),
        "direction": Field("int", default=1, choices=(1, -1)),
        "x_min_m": Field("float", required=True, min=-1.0, max=1.0, doc="lowest allowed strip x, m"),
        "x_max_m": Field("float", required=True, min=-1.0, max=1.0, doc="highest allowed strip x, m"),
        "use_checksum": Field("bool", default=False),
        "use_message_ids": Field("bool", default=False),
        "again_retries": Field("int", default=3, min=0, max=20),
        "poll_interval_s": Field("float", default=0.05, min=0.001, max=5.0),
        "move_timeout_s": Field("float", default=60.0, min=0.1, max=3600.0),
    }, check=require_less("x_min_m", "x_max_m"))},
    open_link=_serial,
    build=lambda role, c, ctx, link: ZaberStage(
        link, StageCalibration(microstep_m=c["microstep_m"], x_at_zero_m=c["x_at_zero_m"], direction=c["direction"]),
        (c["x_min_m"], c["x_max_m"]), device=c["device"], axis=c["axis"], use_checksum=c["use_checksum"],
        use_message_ids=c["use_message_ids"], again_retries=c["again_retries"],
        poll_interval_s=c["poll_interval_s"], move_timeout_s=c["move_timeout_s"],
        timeout_s=c["serial"]["timeout_s"]),
)

BACKENDS: Mapping[str, DriverBackend] = {
    "keysight33500b": keysight33500b, "nidaq": nidaq, "trek50_750": trek50_750,
    "polytec_ofv3001": polytec_ofv3001, "polytec_ofv5000": polytec_ofv5000, "omega_iseries": omega_iseries,
    "dpm3": dpm3, "zaber": zaber,
}
