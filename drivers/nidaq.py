"""NI-DAQ over nidaqmx: the synchronized burst (Acquisition), the AO chirp (ChirpSource), the closed loop.

One finite AI task (drive monitor, velocity, optional AO loop-back) runs at ``fs_Hz``; when a drive was
loaded, a finite AO task is clocked from ``/<dev>/ai/SampleClock`` so output and inputs share one clock.
The AO task is written with ``auto_start=False`` and started before the AI task (it then waits for the
first AI clock edge). An AO channel holds its last value, so 0 V is written in ``finally`` on every path.

The closed loop (:meth:`NiDaqDevice.run_loop`) is a hardware-timed single-point loop: AI and AO tasks in
``HW_TIMED_SINGLE_POINT`` mode on one sample clock (the AO clocked from ``/<dev>/ai/SampleClock``). Per
clock: wait for it (``DAQmxWaitForNextSampleClock``, which says whether it was *late*: the program missed
one), read one sample per input, compute, check the command with the watchdog, write it (it goes out at
the next clock). nidaqmx-python does not wrap DAQmxWaitForNextSampleClock; it is called through the
driver library nidaqmx loads (:func:`daqmx_wait_for_next_sample_clock`), as nidaqmx calls its own
functions, unless the task object has a ``wait_for_next_sample_clock`` method (a later nidaqmx, or a
fake). DAQmx's own late-read/late-write errors (-209800 .. -209802) count as missed deadlines too.

Both roles of one device share a :class:`NiDaqDevice` through the rig's ``context.shared``.

Without NI's driver, ``import nidaqmx`` works but creating a Task raises ``nidaqmx.errors.DaqNotFoundError``
(a subclass of ``nidaqmx.errors.Error``); that becomes a :class:`DaqUnavailable` saying what to install.
"""

from __future__ import annotations

import ctypes
import logging
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from labstand.errors import InstrumentError, TransportError
from labstand.hal.base import InstrumentBase
from labstand.hal.loop import LoopLimits, LoopRecord, LoopStep, LoopStop, Watchdog
from labstand.hal.records import BurstRecord, Channel
from labstand.hal.safety import check_source_waveform

log = logging.getLogger(__name__)


class DaqUnavailable(TransportError):
    """NI-DAQmx (the driver) or the device is missing."""


def _nidaqmx() -> Any:
    try:
        import nidaqmx
    except ImportError as exc:
        raise DaqUnavailable(f"the nidaqmx package does not import ({exc}); pip install nidaqmx, then install "
                             "NI-DAQmx from ni.com", role="daq", operation="import nidaqmx") from exc
    return nidaqmx


#: DAQmx errors that mean the program did not keep up with a hardware-timed single-point clock:
#: read late, write late, Wait For Next Sample Clock detected missed clocks.
LATE_ERROR_CODES: frozenset[int] = frozenset({-209800, -209801, -209802})


def daqmx_wait_for_next_sample_clock(task: Any, timeout_s: float) -> bool:
    """``DAQmxWaitForNextSampleClock`` on a nidaqmx Task: True when the clock was late (one was missed).

    Called through the library nidaqmx itself loads, the way nidaqmx calls its own C functions
    (``nidaqmx._lib.lib_importer``); errors go through the task's interpreter, so a late clock that
    DAQmx reports as an error raises the usual DaqError (code -209802).
    """
    from nidaqmx._lib import lib_importer

    c_func = lib_importer.windll.DAQmxWaitForNextSampleClock
    if c_func.argtypes is None:
        with c_func.arg_lock:
            if c_func.argtypes is None:
                c_func.argtypes = [lib_importer.task_handle, ctypes.c_double, ctypes.POINTER(ctypes.c_uint)]
    is_late = ctypes.c_uint(0)
    error_code = c_func(task._handle, float(timeout_s), ctypes.byref(is_late))
    task._interpreter.check_for_error(error_code)
    return bool(is_late.value)


def _wait_for_clock(task: Any, timeout_s: float) -> bool:
    method = getattr(task, "wait_for_next_sample_clock", None)
    if callable(method):
        return bool(method(timeout=timeout_s))
    return daqmx_wait_for_next_sample_clock(task, timeout_s)


def _default_device_info(name: str) -> dict[str, Any]:
    from nidaqmx.system import Device

    dev = Device(name)
    return {"product_type": dev.product_type, "serial_number": dev.serial_num}


class NiDaqDevice:
    """One NI device and its wiring, shared by the Acquisition and ChirpSource roles.

    Parameters
    ----------
    device : str
        NI-MAX device name, e.g. ``"Dev1"``.
    monitor_channel, velocity_channel : str
        AI physical channels (``"ai0"``) for the amplifier monitor and the vibrometer output.
    ao_channel : str or None
        AO physical channel driving the amplifier input, or None if another source drives it.
    loopback_channel : str or None
        AI channel wired to the AO output (recorded as ``"drive_out"``), or None.
    monitor_range_V, velocity_range_V, ao_range_V : float
        Symmetric ranges, V.
    start_trigger : str or None
        Digital edge that starts the AI task (e.g. ``"/Dev1/PFI0"`` from the generator's trigger out).
    task_factory : callable, optional
        Makes a task (default ``nidaqmx.Task``); tests inject a fake.
    device_info : callable, optional
        ``device_info(name) -> {"product_type", "serial_number"}`` (default reads nidaqmx.system).
    clock : callable, optional
        Wall clock for ``t_start_s`` (default ``time.time``).
    """

    def __init__(self, device: str, *, monitor_channel: str = "ai0", velocity_channel: str = "ai1",
                 ao_channel: str | None = "ao0", loopback_channel: str | None = None,
                 monitor_range_V: float = 10.0, velocity_range_V: float = 10.0, ao_range_V: float = 10.0,
                 start_trigger: str | None = None, task_factory: Callable[[str], Any] | None = None,
                 device_info: Callable[[str], dict[str, Any]] | None = None,
                 clock: Callable[[], float] = time.time) -> None:
        self.device = device
        self.monitor_channel, self.velocity_channel = monitor_channel, velocity_channel
        self.ao_channel, self.loopback_channel = ao_channel, loopback_channel
        self.monitor_range_V, self.velocity_range_V, self.ao_range_V = monitor_range_V, velocity_range_V, ao_range_V
        self.start_trigger = start_trigger
        self._task_factory = task_factory
        self._device_info = device_info or _default_device_info
        self._clock = clock
        self.pending_drive: tuple[np.ndarray, float] | None = None
        self.armed = False

    @property
    def name(self) -> str:
        return f"NI-DAQ {self.device}"

    def _errors(self) -> tuple[type[BaseException], ...]:
        return (_nidaqmx().errors.Error,)

    def new_task(self, name: str) -> Any:
        factory = self._task_factory or _nidaqmx().Task
        try:
            return factory(name)
        except self._errors() as exc:
            raise DaqUnavailable(f"cannot create a DAQmx task ({exc}). Install NI-DAQmx from ni.com (the "
                                 "Python package alone is not enough) and check the device in NI MAX, or "
                                 "use backend = \"sim\" for a dry run", role="daq", port=self.device,
                                 operation="create task") from exc

    def info(self) -> dict[str, Any]:
        try:
            return dict(self._device_info(self.device))
        except self._errors() as exc:
            raise DaqUnavailable(f"cannot query device {self.device!r} ({exc}); install NI-DAQmx and check "
                                 "the device name in NI MAX", role="daq", port=self.device,
                                 operation="query device") from exc

    def write_zero(self) -> None:
        """Write 0 V on the AO channel with an on-demand task (an AO channel holds its last value)."""
        if self.ao_channel is None:
            return
        task = self.new_task("labstand_ao_zero")
        try:
            self._add_output(task)
            task.write(0.0, auto_start=True)
            task.stop()
        except self._errors() as exc:
            raise TransportError(f"could not write 0 V to {self.ao_channel}: {exc}; the AO may still hold a "
                                 "drive level, switch the amplifier's HV off", role="daq", port=self.device,
                                 operation="write 0 V") from exc
        finally:
            task.close()

    def _end_burst(self, tasks: tuple[Any, ...], *, in_flight: bool) -> None:
        """Close the burst tasks and write 0 V, each attempted whatever the others do.

        With an exception already in flight (a DAQ fault, Ctrl-C) a failure here is logged and not raised,
        so the original cause reaches the caller; otherwise the first failure is raised.
        """
        first: BaseException | None = None
        for task in tasks:
            if task is None:
                continue
            try:
                task.close()
            except self._errors() as exc:  # the AO task must be released before 0 V can be written
                log.error("%s: closing task failed: %s", self.name, exc)
                first = first or TransportError(f"closing a DAQmx task failed: {exc}", role="daq", port=self.device,
                                                operation="close task")
        try:
            self.write_zero()
        except InstrumentError as exc:
            log.error("%s: %s", self.name, exc)
            first = first or exc
        if first is not None and not in_flight:
            raise first

    def _input_specs(self) -> list[tuple[str, str, float]]:
        specs = [("drive_monitor", self.monitor_channel, self.monitor_range_V),
                 ("velocity", self.velocity_channel, self.velocity_range_V)]
        if self.loopback_channel is not None:
            specs.insert(0, ("drive_out", self.loopback_channel, self.ao_range_V))
        return specs

    def _channels(self, specs: list[tuple[str, str, float]], raw: np.ndarray) -> tuple[Channel, ...]:
        return tuple(Channel(name=name, unit="V", range=(-rng, rng), samples=raw[i],
                             clipped=bool(raw[i].size and np.max(np.abs(raw[i])) >= 0.999 * rng))
                     for i, (name, _, rng) in enumerate(specs))

    def _add_inputs(self, task: Any, specs: list[tuple[str, str, float]]) -> None:
        for name, phys, rng in specs:
            task.ai_channels.add_ai_voltage_chan(f"{self.device}/{phys}", name_to_assign_to_channel=name,
                                                 min_val=-rng, max_val=rng)

    def _add_output(self, task: Any) -> None:
        task.ao_channels.add_ao_voltage_chan(f"{self.device}/{self.ao_channel}", min_val=-self.ao_range_V,
                                             max_val=self.ao_range_V)

    def run_loop(self, step: LoopStep, n_samples: int, fs_Hz: float, *, limits: LoopLimits,
                 timeout_s: float = 10.0, planned: np.ndarray | None = None) -> LoopRecord:
        """Hardware-timed single-point loop: per clock read every input, ``step``, check, write.

        ``planned`` (the commands known in advance) changes nothing here: the hardware runs every sample.

        The command returned for sample k is written for clock k + 1 after the watchdog passed it;
        a late clock (or a DAQmx late error) or an over-limit command writes 0 V and ends the loop
        (:class:`LoopRecord.stop` says why); any other failure writes 0 V and raises. The AO channel
        is at 0 V when this returns or raises (written on the loop task, then on an on-demand task).
        """
        from nidaqmx.constants import AcquisitionType

        if self.ao_channel is None:
            raise InstrumentError("no ao_channel configured: this DAQ cannot drive a closed loop",
                                  instrument=self.name)
        if n_samples < 1 or abs(fs_Hz - limits.fs_Hz) > 1e-9 * fs_Hz:
            raise ValueError(f"need n_samples >= 1 and fs_Hz equal to the limits' {limits.fs_Hz} Hz, got "
                             f"{n_samples}, {fs_Hz}")
        specs = self._input_specs()
        names = [name for name, _, _ in specs]
        watchdog = Watchdog(limits)
        rows: list[list[float]] = []
        commands: list[float] = []
        compute: list[float] = []
        stop: LoopStop | None = None
        ai = ao = None
        u_prev = 0.0
        t_start = self._clock()
        try:
            ai = self.new_task("labstand_loop_ai")
            self._add_inputs(ai, specs)
            ai.timing.cfg_samp_clk_timing(fs_Hz, sample_mode=AcquisitionType.HW_TIMED_SINGLE_POINT)
            ao = self.new_task("labstand_loop_ao")
            self._add_output(ao)
            ao.timing.cfg_samp_clk_timing(fs_Hz, source=f"/{self.device}/ai/SampleClock",
                                          sample_mode=AcquisitionType.HW_TIMED_SINGLE_POINT)
            ao.write(0.0)      # the value out at the first clock
            ao.start()         # armed, waiting for the AI clock
            t_start = self._clock()
            ai.start()
            for k in range(n_samples):
                try:
                    late = _wait_for_clock(ai, timeout_s)
                    stop = watchdog.clock(k, late)
                    if stop is not None:
                        break
                    sample = ai.read(timeout=timeout_s)
                except self._errors() as exc:
                    if getattr(exc, "error_code", None) in LATE_ERROR_CODES:
                        # the code itself, since older nidaqmx leave it out of the message
                        stop = LoopStop("deadline", k, f"DAQmx reported a late sample clock at sample {k} "
                                                       f"(error {exc.error_code}): {exc}")
                        break
                    raise
                values = np.asarray(sample, dtype=float).reshape(-1).tolist()  # one sample per channel
                rows.append(values)
                t0 = time.perf_counter()
                u = float(step(k, dict(zip(names, values))))
                compute.append(time.perf_counter() - t0)
                commands.append(u)
                stop = watchdog.command(k, u, u_prev)
                if stop is not None:
                    break
                try:
                    ao.write(u)
                except self._errors() as exc:
                    if getattr(exc, "error_code", None) in LATE_ERROR_CODES:
                        stop = LoopStop("deadline", k, f"DAQmx reported a late write at sample {k}: {exc}")
                        break
                    raise
                u_prev = u
            if stop is not None:
                log.warning("%s: closed loop stopped (%s): %s", self.name, stop.kind, stop.reason)
                ao.write(0.0)  # out at the next clock, before the tasks are torn down
        except BaseException as exc:
            self._end_burst((ao, ai), in_flight=True)
            if isinstance(exc, self._errors()):
                raise InstrumentError(f"DAQmx error in the closed loop: {exc}", instrument=self.name) from exc
            raise
        self._end_burst((ao, ai), in_flight=False)
        raw = np.array(rows, dtype=float).T.reshape(len(specs), -1)
        inputs = BurstRecord(fs_Hz=float(fs_Hz), channels=self._channels(specs, raw), t_start_s=t_start)
        return LoopRecord(inputs=inputs, command_V=np.asarray(commands, dtype=float), n_requested=int(n_samples),
                          stop=stop, late_samples=watchdog.late_samples,
                          compute_s_max=float(max(compute, default=0.0)),
                          compute_s_mean=float(np.mean(compute)) if compute else 0.0)

    def acquire(self, n_samples: int, fs_Hz: float, fire: Callable[[], None] | None,
                timeout_s: float) -> BurstRecord:
        AcquisitionType = _nidaqmx().constants.AcquisitionType

        if n_samples < 2 or not fs_Hz > 0:
            raise ValueError(f"need n_samples >= 2 and fs_Hz > 0, got {n_samples}, {fs_Hz}")
        drive = None
        if self.pending_drive is not None and self.armed:
            drive, drive_fs = self.pending_drive
            if drive.size != n_samples or drive_fs != fs_Hz:
                raise InstrumentError(f"loaded drive has {drive.size} samples at {drive_fs} Hz but the burst asks "
                                      f"{n_samples} at {fs_Hz} Hz", instrument=self.name)
        specs = self._input_specs()
        ai = ao = None
        try:
            ai = self.new_task("labstand_ai")
            self._add_inputs(ai, specs)
            ai.timing.cfg_samp_clk_timing(fs_Hz, sample_mode=AcquisitionType.FINITE, samps_per_chan=n_samples)
            if self.start_trigger is not None:
                ai.triggers.start_trigger.cfg_dig_edge_start_trig(self.start_trigger)
            if drive is not None:
                ao = self.new_task("labstand_ao")
                self._add_output(ao)
                ao.timing.cfg_samp_clk_timing(fs_Hz, source=f"/{self.device}/ai/SampleClock",
                                              sample_mode=AcquisitionType.FINITE, samps_per_chan=n_samples)
                ao.write(drive.tolist(), auto_start=False)
                ao.start()
            t_start = self._clock()
            ai.start()
            if fire is not None:
                fire()
            raw = np.asarray(ai.read(number_of_samples_per_channel=n_samples, timeout=timeout_s), dtype=float)
            ai.wait_until_done(timeout=timeout_s)
            if ao is not None:
                ao.wait_until_done(timeout=timeout_s)
        except BaseException as exc:
            self._end_burst((ao, ai), in_flight=True)
            if isinstance(exc, self._errors()):
                raise TransportError(f"DAQmx error during the burst: {exc}", role="daq", port=self.device,
                                     operation="burst") from exc
            raise
        self._end_burst((ao, ai), in_flight=False)
        raw = raw.reshape(len(specs), -1)
        return BurstRecord(fs_Hz=fs_Hz, channels=self._channels(specs, raw), t_start_s=t_start)


class NiDaqAcquisition(InstrumentBase):
    """Acquisition role on a :class:`NiDaqDevice`."""

    def __init__(self, device: NiDaqDevice) -> None:
        self.dev = device

    def identify(self) -> str:
        info = self.dev.info()
        return f"National Instruments {info.get('product_type')} {self.dev.device} (serial {info.get('serial_number')})"

    def read_state(self) -> dict[str, Any]:
        return {"device": self.dev.device, "monitor_channel": self.dev.monitor_channel,
                "velocity_channel": self.dev.velocity_channel, "ao_channel": self.dev.ao_channel,
                "start_trigger": self.dev.start_trigger, **self.dev.info()}

    def channel_names(self) -> tuple[str, ...]:
        names = ("drive_monitor", "velocity")
        return ("drive_out", *names) if self.dev.loopback_channel else names

    def acquire(self, n_samples: int, fs_Hz: float, *, fire: Callable[[], None] | None = None,
                timeout_s: float = 10.0) -> BurstRecord:
        return self.dev.acquire(n_samples, fs_Hz, fire, timeout_s)

    def loop_channel_names(self) -> tuple[str, ...]:
        return self.channel_names()

    def run_loop(self, step: LoopStep, n_samples: int, fs_Hz: float, *, limits: LoopLimits,
                 timeout_s: float = 10.0, planned: np.ndarray | None = None) -> LoopRecord:
        return self.dev.run_loop(step, n_samples, fs_Hz, limits=limits, timeout_s=timeout_s)

    def safe_state(self) -> None:
        self.dev.write_zero()

    def close(self) -> None:
        """Tasks live only inside a burst or a loop, so there is nothing to release."""


class NiDaqChirpSource(InstrumentBase):
    """ChirpSource on the DAQ's AO channel.

    The waveform plays inside :meth:`NiDaqAcquisition.acquire`, on the AI sample clock; ``fire`` and
    ``wait_done`` only check that a waveform is armed, because the output starts with the inputs.
    """

    def __init__(self, device: NiDaqDevice, *, max_amplitude_V: float = 10.0) -> None:
        if device.ao_channel is None:
            raise InstrumentError("no ao_channel configured: this DAQ cannot be the chirp source",
                                  instrument=device.name)
        self.dev = device
        self.max_amplitude_V = min(max_amplitude_V, device.ao_range_V)

    def identify(self) -> str:
        return f"{NiDaqAcquisition(self.dev).identify()} AO {self.dev.ao_channel}"

    def read_state(self) -> dict[str, Any]:
        loaded = self.dev.pending_drive
        return {"ao_channel": self.dev.ao_channel, "armed": self.dev.armed,
                "loaded_samples": int(loaded[0].size) if loaded else 0}

    def load(self, samples_V: np.ndarray, fs_Hz: float) -> None:
        u = check_source_waveform(samples_V, fs_Hz, max_amplitude_V=self.max_amplitude_V, source="AO")
        self.dev.pending_drive = (u, float(fs_Hz))
        self.dev.armed = False

    def arm(self) -> None:
        if self.dev.pending_drive is None:
            raise InstrumentError("arm() before load()", instrument=self.dev.name)
        self.dev.armed = True

    def fire(self) -> None:
        if not self.dev.armed:
            raise InstrumentError("fire() before arm()", instrument=self.dev.name)

    def wait_done(self, timeout_s: float) -> None:
        if not self.dev.armed:
            raise InstrumentError("wait_done() before arm()", instrument=self.dev.name)

    def safe_state(self) -> None:
        self.dev.armed = False
        self.dev.write_zero()

    def close(self) -> None:
        self.dev.pending_drive = None
        self.dev.armed = False
