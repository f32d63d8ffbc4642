"""The NI-DAQ closed loop (hardware-timed single point) against the nidaqmx fake: call order, one clock,
the watchdog's two stops, 0 V on every path."""

import ctypes

import nidaqmx.errors
import numpy as np
import pytest
from nidaqmx.constants import AcquisitionType

from fakes.fake_nidaqmx import FakeNi
from labstand.drivers import nidaq
from labstand.drivers.nidaq import NiDaqAcquisition, NiDaqDevice
from labstand.errors import InstrumentError, SafetyLimitError
from labstand.hal import ClosedLoopAcquisition, LoopLimits, VoltageBudget

FS = 2000.0
LIMITS = LoopLimits(fs_Hz=FS, max_command_V=1.0)
HWTSP = AcquisitionType.HW_TIMED_SINGLE_POINT


def make(**kw):
    ni = FakeNi()
    dev = NiDaqDevice("Dev1", task_factory=ni.task_factory, device_info=ni.device_info, clock=lambda: 5.0, **kw)
    return ni, NiDaqAcquisition(dev)


def proportional(gain=-0.1):
    """u[k] = gain x velocity[k] + 0.05: a feedback that reads what the previous command produced."""
    return lambda k, inputs: gain * inputs["velocity"] + 0.05


def test_single_point_loop_call_sequence_and_feedback():
    ni, daq = make()
    assert isinstance(daq, ClosedLoopAcquisition)
    rec = daq.run_loop(proportional(), 6, FS, limits=LIMITS)
    calls = ni.calls
    assert ("labstand_loop_ai", "cfg_samp_clk_timing", FS, "", HWTSP, 1000) in calls
    assert ("labstand_loop_ao", "cfg_samp_clk_timing", FS, "/Dev1/ai/SampleClock", HWTSP, 1000) in calls
    # AO holds its first value and is armed before the AI clock starts
    ao = ni.methods("labstand_loop_ao")
    assert ao[:5] == ["create", "add_ao_voltage_chan", "cfg_samp_clk_timing", "write", "start"]
    assert calls.index(("labstand_loop_ao", "start")) < calls.index(("labstand_loop_ai", "start"))
    ai = ni.methods("labstand_loop_ai")
    assert ai.count("wait_for_next_sample_clock") == 6 and ai.count("read") == 6
    # per clock: wait, read, write (the command goes out at the next clock)
    assert rec.completed and rec.n_done == 6 and rec.late_samples == 0
    # feedback through the fake plant (velocity = 2 x AO level out at that clock): u0 = 0.05 (level 0),
    # u1 = -0.1 * 2 * 0.05 + 0.05 = 0.04, ...
    expected = [0.05]
    for _ in range(5):
        expected.append(-0.1 * 2.0 * expected[-1] + 0.05)
    np.testing.assert_allclose(rec.command_V, expected)
    np.testing.assert_allclose(rec.inputs["velocity"].samples, [0.0] + [2.0 * u for u in expected[:-1]])
    assert ni.ao_written[1:7] == pytest.approx(expected)
    assert ni.ao_level["Dev1/ao0"] == 0.0 and all(t.closed for t in ni.tasks)
    assert ni.methods("labstand_ao_zero")[-2:] == ["stop", "close"]


def test_missed_deadline_writes_zero_and_stops():
    ni, daq = make()
    ni.late_at_clock = {4}
    rec = daq.run_loop(proportional(), 10, FS, limits=LIMITS)
    assert not rec.completed and rec.stop.kind == "deadline" and rec.stop.sample == 4
    assert "late" in rec.stop.reason and rec.late_samples == 1 and rec.n_done == 4
    assert ni.ao_written[-1] == 0.0          # 0 V on the loop task first, then on an on-demand task
    assert ni.methods("labstand_loop_ai").count("read") == 4
    assert ni.ao_level["Dev1/ao0"] == 0.0 and all(t.closed for t in ni.tasks)


def test_tolerated_late_clocks_then_stop():
    ni, daq = make()
    ni.late_at_clock = {2, 5}
    rec = daq.run_loop(proportional(), 10, FS, limits=LoopLimits(fs_Hz=FS, max_command_V=1.0, max_late_samples=1))
    assert rec.stop.kind == "deadline" and rec.stop.sample == 5 and rec.late_samples == 2


def test_daqmx_late_error_is_a_missed_deadline():
    ni, daq = make()
    ni.late_error_at_clock = {3}
    rec = daq.run_loop(proportional(), 10, FS, limits=LIMITS)
    assert rec.stop.kind == "deadline" and rec.stop.sample == 3 and "-209802" in rec.stop.reason
    assert ni.ao_level["Dev1/ao0"] == 0.0


def test_over_limit_command_is_never_written():
    ni, daq = make()
    ramp = lambda k, inputs: 0.3 * k  # noqa: E731 - 0, 0.3, 0.6, 0.9, 1.2 (over the 1 V limit)
    rec = daq.run_loop(ramp, 10, FS, limits=LIMITS)
    assert rec.stop.kind == "limit" and rec.stop.sample == 4 and "exceeds the limit" in rec.stop.reason
    assert rec.command_V[-1] == pytest.approx(1.2)   # recorded as asked ...
    assert max(ni.ao_written) == pytest.approx(0.9)   # ... never written
    assert ni.ao_written[-1] == 0.0 and ni.ao_level["Dev1/ao0"] == 0.0


def test_step_limit_from_the_current_budget():
    budget = VoltageBudget(gain=50.0, amplifier_output_limit_V=750.0, rated_voltage_V=60.0, input_limit_V=15.0,
                           capacitance_F=1e-6, current_limit_A=0.05)
    limits = LoopLimits.from_budget(budget, FS)
    assert limits.max_command_V == pytest.approx(1.2)            # 60 V rating / gain 50
    assert limits.max_step_V == pytest.approx(0.05 / (1e-6 * 50 * FS))   # 0.5 V per sample
    ni, daq = make()
    jump = lambda k, inputs: 0.0 if k < 3 else 0.9  # noqa: E731 - a 0.9 V jump in one sample: 90 mA into 1 uF
    rec = daq.run_loop(jump, 10, FS, limits=limits)
    assert rec.stop.kind == "limit" and rec.stop.sample == 3 and "current limit" in rec.stop.reason
    with pytest.raises(SafetyLimitError, match="exceeds the voltage budget"):
        LoopLimits.from_budget(budget, FS, max_command_V=2.0)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(SafetyLimitError):
            LoopLimits.from_budget(budget, FS, max_command_V=bad)
        with pytest.raises(SafetyLimitError):
            LoopLimits(fs_Hz=FS, max_command_V=bad)


@pytest.mark.parametrize("failure", ["step", "interrupt", "daq"])
def test_zero_written_when_the_loop_fails(failure):
    ni, daq = make()

    def step(k, inputs):
        if k == 3 and failure == "step":
            raise ZeroDivisionError("controller bug")
        if k == 3 and failure == "interrupt":
            raise KeyboardInterrupt
        return 0.1

    if failure == "daq":
        ni.fail_on_read = nidaqmx.errors.DaqError("device removed", -50405)
    expected = {"step": ZeroDivisionError, "interrupt": KeyboardInterrupt, "daq": InstrumentError}[failure]
    with pytest.raises(expected):
        daq.run_loop(step, 10, FS, limits=LIMITS)
    assert ni.ao_level["Dev1/ao0"] == 0.0 and all(t.closed for t in ni.tasks)


def test_wait_for_next_sample_clock_calls_the_daqmx_function(monkeypatch):
    """The C call nidaqmx-python does not wrap: handle, timeout and the is-late flag, error check."""
    seen = {}

    class CFunc:
        argtypes = None
        arg_lock = __import__("threading").Lock()

        def __call__(self, handle, timeout, is_late):
            seen["args"] = (handle, timeout)
            ctypes.cast(is_late, ctypes.POINTER(ctypes.c_uint)).contents.value = 1
            return 0

    class Lib:
        windll = type("W", (), {"DAQmxWaitForNextSampleClock": CFunc()})()
        task_handle = ctypes.c_void_p

    class Interp:
        def check_for_error(self, code):
            seen["code"] = code

    class Task:
        _handle = 1234
        _interpreter = Interp()

    import nidaqmx._lib

    monkeypatch.setattr(nidaqmx._lib, "lib_importer", Lib())
    assert nidaq.daqmx_wait_for_next_sample_clock(Task(), 0.5) is True
    assert seen == {"args": (1234, 0.5), "code": 0}
