"""The simulated rig's closed loop: the chain it runs equals the design side's exactly sampled chain,
blocks equal samples, seeded runs repeat bit for bit, the DAC holds what the watchdog passed."""

from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from labstand.control.chain import SignalChain, discretise
from labstand.hal import LoopLimits
from labstand.rig import Rig
from labstand.signals.analog import LowPassSpec
from labstand.sim.backends import world_of

ROOT = Path(__file__).resolve().parents[1]
RIG = ROOT / "sessions" / "rigs" / "sim_pzt5h.toml"
FS = 2000.0
LIMITS = LoopLimits(fs_Hz=FS, max_command_V=1.0)


def quiet_rig(tmp_path: Path) -> Path:
    """The PZT-5H rig without noise (so that two ways of computing one thing can agree to round-off)."""
    text = RIG.read_text().replace("noise_density_m_s_per_rtHz = 2e-7", "noise_density_m_s_per_rtHz = 0.0")
    text = text.replace("monitor_ratio = 0.01", "monitor_ratio = 0.01\nmonitor_noise_V_per_rtHz = 0.0")
    text = text.replace("bits = 16", "bits = 24")
    path = tmp_path / "quiet.toml"
    path.write_text(text)
    return path


def sine_program(n: int = 600) -> np.ndarray:
    k = np.arange(n)
    return 0.05 * np.sin(2 * np.pi * 73.0 * k / FS) * np.hanning(n)


def test_the_simulated_loop_runs_the_chain_the_design_samples(tmp_path):
    """Open loop, a staircase drive: the sampled velocity equals the strip's full-order model joined with
    the amplifier and the analog filter, sampled exactly with a zero-order hold (labstand.control.chain),
    computed by scipy's dlsim -- two unrelated integrations of the same chain."""
    drive = sine_program()
    with Rig.open(quiet_rig(tmp_path)) as rig:
        world = world_of(rig)
        sens = rig.vibrometer.set_range(0.125)
        rec = rig.daq.run_loop(lambda k, i: float(drive[k + 1]) if k + 1 < drive.size else 0.0, drive.size - 1, FS,
                               limits=LIMITS)
        model = world.model()
        x = world.laser_x_m
    velocity = rec.inputs["velocity"].samples * sens
    ss = model.state_space([x], kind="full", response="velocity")
    plant = discretise(ss.A, ss.B, ss.C, SignalChain(FS, low_pass=LowPassSpec(), delay_samples=0))
    # the DAC held drive[0] = 0 at the first clock, then each command from the next clock on
    _, y_ref, _ = signal.dlsim((plant.A, plant.B, plant.C, np.zeros((1, 1)), 1 / FS), drive[:-1])
    y_ref = y_ref[:, 0]
    peak = np.abs(y_ref).max()
    assert peak > 1e-3
    np.testing.assert_allclose(velocity, y_ref, atol=2e-3 * peak)


def test_planned_blocks_equal_sample_by_sample(tmp_path):
    drive = sine_program(300)

    def run(planned):
        with Rig.open(quiet_rig(tmp_path)) as rig:
            return rig.daq.run_loop(lambda k, i: float(drive[k]), drive.size, FS, limits=LIMITS, planned=planned)

    one, block = run(None), run(drive)
    np.testing.assert_allclose(block.inputs["velocity"].samples, one.inputs["velocity"].samples, rtol=0,
                               atol=1e-9 * np.abs(one.inputs["velocity"].samples).max())
    np.testing.assert_array_equal(block.command_V, one.command_V)


def test_seeded_loops_repeat_bit_for_bit_and_end_at_zero_volts():
    def run():
        with Rig.open(RIG) as rig:
            rec = rig.daq.run_loop(lambda k, i: 0.01 * np.sin(0.3 * k) - 0.01 * i["velocity"], 200, FS, limits=LIMITS)
            return rec, world_of(rig).drive_output_V

    (a, va), (b, vb) = run(), run()
    np.testing.assert_array_equal(a.inputs["velocity"].samples, b.inputs["velocity"].samples)
    np.testing.assert_array_equal(a.command_V, b.command_V)
    assert va == vb == 0.0 and a.completed


def test_a_step_that_breaks_its_plan_is_an_error(tmp_path):
    from labstand.errors import InstrumentError

    with Rig.open(quiet_rig(tmp_path)) as rig:
        with pytest.raises(InstrumentError, match="planned"):
            rig.daq.run_loop(lambda k, i: 0.2, 10, FS, limits=LIMITS, planned=np.full(10, 0.1))
        assert world_of(rig).drive_output_V == 0.0
