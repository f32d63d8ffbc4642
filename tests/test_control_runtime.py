"""The controller as run sample by sample equals its state-space form (scipy's dlsim side by side)."""

from dataclasses import replace

import numpy as np
import pytest
from scipy import signal

from labstand.control.chain import SignalChain
from labstand.control.discrete import LqgSpec, design_discrete_lqg
from labstand.control.lqr import LqrWeights
from labstand.control.runtime import LqgRuntime
from labstand.model import StripDesign, StripModel


@pytest.fixture(scope="module")
def lqg():
    d = StripDesign()
    model = StripModel(replace(d, patch=replace(d.patch, actuator_scale=1383.0)), 24)
    return design_discrete_lqg(model, SignalChain(2000.0), LqgSpec(weights=LqrWeights(r=1e-5), sensor_x_m=0.1142))


def test_runtime_equals_the_controller_state_space(lqg):
    y = np.random.default_rng(0).standard_normal(400) * 1e-2
    rt = LqgRuntime(lqg)
    u = np.array([rt.step(v) for v in y])
    Ac, Bc, Cc, Dc = lqg.state_space()
    _, u_ref, _ = signal.dlsim((Ac, Bc, Cc, Dc, lqg.chain.dt_s), y)
    np.testing.assert_allclose(u, u_ref[:, 0], rtol=1e-9, atol=1e-12 * np.abs(u_ref).max())


def test_open_loop_excitation_keeps_the_estimator_on_what_was_written(lqg):
    """With the loop open the command is the excitation, and the estimate is propagated with it."""
    rt = LqgRuntime(lqg)
    burst = np.sin(np.arange(50) * 0.7) * 0.1
    out = [rt.step(0.0, closed=False, excitation_V=b) for b in burst]
    np.testing.assert_allclose(out, burst)
    # the delay state of the estimate holds the last command written
    assert rt.x_pred[-1] == pytest.approx(burst[-1])
    assert rt.last_control_V != 0.0          # the controller computed something all along
    rt.reset()
    assert not rt.x_pred.any() and rt.step(0.0) == 0.0
