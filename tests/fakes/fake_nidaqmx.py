"""A fake of the part of the nidaqmx Task API the NI-DAQ driver uses, recording every call in order.

The fake plays the rig's analog physics crudely but deterministically: the AO buffer, if started on the
AI sample clock, reaches the monitor input as ``monitor_gain × drive`` and the velocity input as
``velocity_gain × drive``; the AO channel level is tracked so tests can assert it ends at 0 V.

Hardware-timed single point (the closed loop): ``wait_for_next_sample_clock`` advances the sample clock
(the value written during the previous sample goes out then) and returns True at the clocks listed in
``FakeNi.late_at_clock``; ``FakeNi.late_error_at_clock`` raises DAQmx's late error (-209802) instead.
Each ``read`` returns one value per channel: ``FakeNi.loop_plant(level)`` of the AO level out now.
"""

from __future__ import annotations

from typing import Any

import nidaqmx.errors
import numpy as np
from nidaqmx.constants import AcquisitionType


class _Channels:
    def __init__(self, task: "FakeTask", kind: str) -> None:
        self.task, self.kind = task, kind

    def add_ai_voltage_chan(self, physical_channel: str, name_to_assign_to_channel: str = "",
                            min_val: float = -5.0, max_val: float = 5.0, **kw: Any) -> None:
        self.task.log("add_ai_voltage_chan", physical_channel, name_to_assign_to_channel, min_val, max_val)
        self.task.ai.append((physical_channel, name_to_assign_to_channel, min_val, max_val))

    def add_ao_voltage_chan(self, physical_channel: str, min_val: float = -10.0, max_val: float = 10.0,
                            **kw: Any) -> None:
        self.task.log("add_ao_voltage_chan", physical_channel, min_val, max_val)
        self.task.ao.append(physical_channel)


class _Timing:
    def __init__(self, task: "FakeTask") -> None:
        self.task = task

    def cfg_samp_clk_timing(self, rate: float, source: str = "", sample_mode: Any = None,
                            samps_per_chan: int = 1000, **kw: Any) -> None:
        self.task.log("cfg_samp_clk_timing", rate, source, sample_mode, samps_per_chan)
        self.task.clock = (rate, source, samps_per_chan)
        self.task.sample_mode = sample_mode


class _StartTrigger:
    def __init__(self, task: "FakeTask") -> None:
        self.task = task

    def cfg_dig_edge_start_trig(self, trigger_source: str, **kw: Any) -> None:
        self.task.log("cfg_dig_edge_start_trig", trigger_source)


class _Triggers:
    def __init__(self, task: "FakeTask") -> None:
        self.start_trigger = _StartTrigger(task)


class FakeTask:
    def __init__(self, ni: "FakeNi", name: str) -> None:
        self.ni, self.name = ni, name
        self.ai: list[tuple[str, str, float, float]] = []
        self.ao: list[str] = []
        self.clock: tuple[float, str, int] | None = None
        self.sample_mode: Any = None
        self.buffer: np.ndarray | None = None
        self.started = False
        self.closed = False
        self.ai_channels = _Channels(self, "ai")
        self.ao_channels = _Channels(self, "ao")
        self.timing = _Timing(self)
        self.triggers = _Triggers(self)

    def log(self, method: str, *args: Any) -> None:
        self.ni.calls.append((self.name, method, *args))

    @property
    def single_point(self) -> bool:
        return self.sample_mode is AcquisitionType.HW_TIMED_SINGLE_POINT

    def write(self, data: Any, auto_start: bool = False, **kw: Any) -> None:
        self.log("write", "scalar" if np.isscalar(data) else len(data), auto_start)
        arr = np.atleast_1d(np.asarray(data, dtype=float))
        if self.single_point:
            # one value per channel, out at the next sample clock
            self.ni.ao_written.append(float(arr[-1]))
            self.ni.ao_pending = {ch: float(arr[-1]) for ch in self.ao}
            return
        if auto_start:
            for ch in self.ao:
                self.ni.ao_level[ch] = float(arr[-1])
        else:
            self.buffer = arr

    def start(self) -> None:
        self.log("start")
        self.started = True
        if self.ai and not self.single_point:
            for other in self.ni.tasks:
                # AO clocked from the AI sample clock starts playing with the AI task.
                if other.ao and other.started and other.clock and other.clock[1].endswith("/ai/SampleClock"):
                    self.ni.played = other.buffer
                    for ch in other.ao:
                        self.ni.ao_level[ch] = float(other.buffer[-1])

    def wait_for_next_sample_clock(self, timeout: float = 10.0) -> bool:
        self.log("wait_for_next_sample_clock")
        k = self.ni.clock_count
        self.ni.clock_count += 1
        self.ni.ao_level.update(self.ni.ao_pending)
        self.ni.ao_pending = {}
        if k in self.ni.late_error_at_clock:
            raise nidaqmx.errors.DaqError("Wait for Next Sample Clock detected one or more missed sample clocks "
                                          "since the last call to Wait for Next Sample Clock", -209802)
        return k in self.ni.late_at_clock

    def read(self, number_of_samples_per_channel: Any = None, timeout: float = 10.0) -> Any:
        self.log("read", number_of_samples_per_channel)
        if self.ni.fail_on_read is not None:
            raise self.ni.fail_on_read
        if self.single_point:
            level = next(iter(self.ni.ao_level.values()), 0.0)  # the one AO channel of these tests
            values = self.ni.loop_plant(level)
            return [float(values.get(name, 0.0)) for _, name, _, _ in self.ai]
        n = number_of_samples_per_channel
        drive = self.ni.played if self.ni.played is not None else self.ni.external_drive(n)
        out = []
        for _, name, lo, hi in self.ai:
            gain = {"drive_monitor": self.ni.monitor_gain, "velocity": self.ni.velocity_gain}.get(name, 1.0)
            out.append(np.clip(gain * drive[:n], lo, hi).tolist())
        return out

    def wait_until_done(self, timeout: float = 10.0) -> None:
        self.log("wait_until_done")

    def stop(self) -> None:
        self.log("stop")

    def close(self) -> None:
        self.log("close")
        self.closed = True
        if self.name in self.ni.fail_on_close:
            raise self.ni.fail_on_close[self.name]


class FakeNi:
    """The fake driver: ``task_factory`` and ``device_info`` to inject into :class:`drivers.nidaq.NiDaqDevice`."""

    def __init__(self, *, monitor_gain: float = 0.5, velocity_gain: float = 2.0) -> None:
        self.calls: list[tuple[Any, ...]] = []
        self.tasks: list[FakeTask] = []
        self.ao_level: dict[str, float] = {}
        self.played: np.ndarray | None = None
        self.fail_on_read: BaseException | None = None
        #: task name -> error raised by that task's close() (after it is released) or by creating it
        self.fail_on_close: dict[str, BaseException] = {}
        self.fail_on_create: dict[str, BaseException] = {}
        self.monitor_gain, self.velocity_gain = monitor_gain, velocity_gain
        # hardware-timed single point
        self.clock_count = 0
        self.ao_pending: dict[str, float] = {}
        self.ao_written: list[float] = []
        self.late_at_clock: set[int] = set()
        self.late_error_at_clock: set[int] = set()

    def task_factory(self, name: str) -> FakeTask:
        if name in self.fail_on_create:
            self.calls.append((name, "create failed"))
            raise self.fail_on_create[name]
        task = FakeTask(self, name)
        self.tasks.append(task)
        self.calls.append((name, "create"))
        return task

    def device_info(self, name: str) -> dict[str, Any]:
        return {"product_type": "USB-6361", "serial_number": 0x1A2B}

    def loop_plant(self, level: float) -> dict[str, float]:
        """What the inputs read while the AO is at ``level`` (override for another plant)."""
        return {"drive_monitor": self.monitor_gain * level, "velocity": self.velocity_gain * level}

    @staticmethod
    def external_drive(n: int) -> np.ndarray:
        # An external source's chirp as the DAQ would see it: a tapered sine, 0 V at both ends.
        t = np.arange(n)
        return 0.4 * np.sin(np.pi * t / max(n - 1, 1)) * np.sin(0.3 * t)

    def methods(self, task: str) -> list[str]:
        return [c[1] for c in self.calls if c[0] == task]
