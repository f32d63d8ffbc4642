"""The simulated world: fidelity of H1 against the true model, determinism, clock, load cell, clipping."""

from dataclasses import replace

import numpy as np
import pytest

from labstand.signals import ChirpSpec, burst_chirp, estimate_frf
from labstand.sim.config import (AmplifierConfig, DaqConfig, FilterConfig, LoadCellConfig, VibrometerConfig,
                                 WorldConfig)
from labstand.sim.roles import SimLoadCell
from labstand.sim.world import SimWorld

FS_HZ = 2048.0
N = 8 * 2048
TRUE = WorldConfig(seed=3, tension_N=10.2, leading_edge_m=0.017, actuator_scale=1.2, n_elements=64,
                   laser_x_m=0.06)


def _world(config=TRUE, **parts):
    parts.setdefault("daq", DaqConfig(monitor_range_V=1.0))
    world = SimWorld(config, **parts)
    world.drive = (burst_chirp(ChirpSpec(), FS_HZ, N), FS_HZ)
    world.drive_armed = True
    return world


def _h1(world, n_bursts):
    recs = [world.acquire(N, FS_HZ) for _ in range(n_bursts)]
    pzt = np.array([r["drive_monitor"].samples for r in recs]) / world.amplifier.monitor_ratio
    vel = np.array([r["velocity"].samples for r in recs]) * world.range_m_s_per_V
    est = estimate_frf(pzt, vel, FS_HZ)
    band = (est.f_Hz >= 5.0) & (est.f_Hz <= 320.0)
    f = est.f_Hz[band]
    truth = world.model().frf([world.laser_x_m], f, drive="pzt", method="modal")[0]
    return f, est.H1[0][band] / truth, est.coherence[0][band]


def test_h1_matches_true_model_where_coherent():
    # 40 bursts: at coherence 0.99 the estimator's own scatter is 0.1 dB (1 sigma), so 0.5 dB tests the sim
    ratio, coh = _h1(_world(vibrometer=VibrometerConfig(noise_density_m_s_per_rtHz=1e-7)), 40)[1:]
    ok = coh > 0.99
    assert ok.mean() > 0.5
    assert np.max(np.abs(20 * np.log10(np.abs(ratio[ok])))) < 0.5
    assert np.max(np.abs(np.degrees(np.angle(ratio[ok])))) < 5.0


def test_noise_free_h1_has_no_bias_and_the_filter_cancels():
    quiet = dict(vibrometer=VibrometerConfig(noise_density_m_s_per_rtHz=0.0),
                 amplifier=AmplifierConfig(monitor_noise_V_per_rtHz=0.0), daq=DaqConfig(monitor_range_V=1.0, bits=24))
    f, ratio, _ = _h1(_world(**quiet), 1)
    strong = (f > 20) & (f < 320)
    # at oversample 1 the hold would bias it by -0.7 dB near 320 Hz
    assert np.max(np.abs(20 * np.log10(np.abs(ratio[strong])))) < 0.3
    assert np.max(np.abs(np.degrees(np.angle(ratio[strong])))) < 2.0


def test_same_seed_same_bits_other_seed_differs():
    a, b = _world(), _world()
    ra, rb = a.acquire(N, FS_HZ), b.acquire(N, FS_HZ)
    for name in ra.names:
        assert np.array_equal(ra[name].samples, rb[name].samples)
    c = _world(replace(TRUE, seed=4)).acquire(N, FS_HZ)
    assert not np.array_equal(ra["velocity"].samples, c["velocity"].samples)


def test_virtual_clock_advances_by_burst_time():
    world = _world()
    t0 = world.clock.now_s()
    rec = world.acquire(N, FS_HZ)
    assert rec.t_start_s == pytest.approx(t0 + world.daq.overhead_s)
    assert world.clock.now_s() == pytest.approx(t0 + world.daq.overhead_s + N / FS_HZ)


def test_load_cell_reads_world_tension_within_noise():
    cfg = LoadCellConfig(newtons_per_unit=4.4482216, noise_N=0.03, offset_N=0.0)
    world = SimWorld(TRUE, load_cell=cfg)
    cell = SimLoadCell(world)
    n = 400
    readings = np.array([cell.read_tension_N() for _ in range(n)])
    assert abs(readings.mean() - world.tension_N()) < 4 * cfg.noise_N / np.sqrt(n)
    assert readings.std() == pytest.approx(cfg.noise_N, rel=0.15)
    cell.tare()
    assert abs(cell.read_tension_N()) < 5 * cfg.noise_N * np.sqrt(2)


def test_creep_lowers_tension_and_rebuilds_model_past_threshold():
    world = SimWorld(replace(TRUE, creep_N=0.2, creep_time_constant_s=300.0, tension_rebuild_threshold_N=0.01))
    first = world.model()
    world.clock.advance(1.0)        # ~0.7 mN: below the threshold, same model
    assert world.model() is first
    world.clock.advance(600.0)
    assert world.tension_N() == pytest.approx(10.2 - 0.2 * (1 - np.exp(-601 / 300)))
    assert world.model() is not first
    assert world.model_tension_N == pytest.approx(world.tension_N())


def test_amplifier_clips_at_output_limit():
    world = _world(amplifier=AmplifierConfig(output_limit_V=20.0, monitor_noise_V_per_rtHz=0.0))
    rec = world.acquire(N, FS_HZ)
    monitor_out_V = rec["drive_monitor"].samples / world.amplifier.monitor_ratio
    assert world.last_burst["amplifier_clipped"]
    assert np.max(np.abs(monitor_out_V)) < 20.0 * 1.15  # 25 V wanted, clipped at 20 V (+ filter overshoot)
    assert np.max(np.abs(monitor_out_V)) > 19.0


def test_vibrometer_overrange_clips_and_flags():
    world = _world(vibrometer=VibrometerConfig(initial_range_mm_s_per_V=5.0, full_scale_V=0.05))
    rec = world.acquire(N, FS_HZ)
    assert world.overrange_flag
    assert world.last_burst["vibrometer_overrange"]
    assert np.max(np.abs(rec["velocity"].samples)) < 0.05 * 1.25   # clipped at 0.05 V, then the filter's overshoot
    world.range_m_s_per_V = 1.0
    world.acquire(N, FS_HZ)
    assert not world.overrange_flag


def test_daq_range_clip_sets_channel_flag():
    world = _world(daq=DaqConfig(monitor_range_V=0.1))
    rec = world.acquire(N, FS_HZ)
    assert rec["drive_monitor"].clipped and not rec["velocity"].clipped
    assert rec["drive_monitor"].range == (-0.1, 0.1)
    assert np.max(np.abs(rec["drive_monitor"].samples)) <= 0.1


def test_tensioner_sets_the_true_tension_and_restarts_creep():
    world = SimWorld(replace(TRUE, creep_N=0.2, creep_time_constant_s=300.0))
    world.clock.advance(900.0)
    assert world.tension_N() < 10.2 - 0.15
    world.set_tension_N(6.9)
    assert world.tension_N() == pytest.approx(6.9)
    world.clock.advance(300.0)
    assert world.tension_N() == pytest.approx(6.9 - 0.2 * (1 - np.exp(-1.0)))
    assert world.model_tension_N is None or world.model().design.tension_N == pytest.approx(world.tension_N(), abs=0.01)
    with pytest.raises(ValueError, match="positive"):
        world.set_tension_N(-1.0)


def test_tensioner_sets_by_the_load_cell_so_its_offset_is_a_true_tension_error():
    world = SimWorld(TRUE, load_cell=LoadCellConfig(offset_N=0.2, noise_N=0.0))
    world.set_tension_N(9.6)
    assert world.tension_N() == pytest.approx(9.4)
    assert SimLoadCell(world).read_tension_N() == pytest.approx(9.6, abs=1e-3)


# -- continuous time: the strip is one state from the world's creation ---------------------------------
QUIET = dict(vibrometer=VibrometerConfig(noise_density_m_s_per_rtHz=0.0),
             amplifier=AmplifierConfig(monitor_noise_V_per_rtHz=0.0))


def _velocity_m_s(world, rec):
    return rec["velocity"].samples * world.range_m_s_per_V


def test_the_strip_rings_on_into_the_next_burst_as_its_free_decay():
    # no filter, 24 bits: the sampled velocity is the strip's own, so the silent burst after a chirp must be
    # the free decay of the state the chirp left, by the model's independent free_response
    world = _world(daq=DaqConfig(monitor_range_V=1.0, bits=24, filter=FilterConfig(enabled=False)), **QUIET)
    world.acquire(N, FS_HZ)
    world.daq = DaqConfig(velocity_range_V=1e-3, bits=24, filter=FilterConfig(enabled=False))  # resolve the tail
    t_end = world.read_state()["strip_state_t_s"]
    w0, v0 = world.strip_field()
    world.drive_armed = False
    rec = world.acquire(N, FS_HZ)
    t = rec.t_start_s + np.arange(N) / FS_HZ - t_end
    model = world.model()
    _, v = model.free_response(w0, v0, t, n_modes=world.config.n_modes)
    expected = (model.basis([world.laser_x_m]) @ v)[0]
    measured = _velocity_m_s(world, rec)
    assert np.abs(measured).max() > 1e-3 * np.abs(v0).max()  # it really still rings
    np.testing.assert_allclose(measured, expected, atol=1e-5 * np.abs(expected).max())


def test_moving_the_laser_spot_leaves_the_strip_alone():
    def silent_burst_after(moves):
        world = _world(**QUIET)
        world.acquire(N, FS_HZ)
        for x in moves:
            world.laser_x_m = x
            world.clock.advance(0.3)
        world.laser_x_m = TRUE.laser_x_m
        world.clock.advance(0.3 * (2 - len(moves)))
        world.drive_armed = False
        return world.acquire(N, FS_HZ)["velocity"].samples

    np.testing.assert_array_equal(silent_burst_after([0.15, 0.03]), silent_burst_after([]))


def test_a_second_burst_carries_the_first_ones_tail():
    world = _world(**QUIET)
    first = _velocity_m_s(world, world.acquire(N, FS_HZ))
    second = _velocity_m_s(world, world.acquire(N, FS_HZ))
    fresh = _velocity_m_s(_world(**QUIET), _world(**QUIET).acquire(N, FS_HZ))
    np.testing.assert_array_equal(first, fresh)       # the first burst starts from rest
    carried = np.abs(second - first)[: N // 8].max() / np.abs(first).max()
    assert 1e-4 < carried < 0.1, carried


def test_streaming_sample_blocks_equals_one_block():
    drive = burst_chirp(ChirpSpec(), FS_HZ, 2048)
    one = _world(**QUIET)
    whole = one.stream(drive, FS_HZ)
    many = _world(**QUIET)
    cuts = [0, 1, 2, 3, 500, 501, 1024, 2048]
    parts = np.hstack([many.stream(drive[a:b], FS_HZ) for a, b in zip(cuts[:-1], cuts[1:])])
    for got, want in zip(parts, whole):   # monitor, velocity
        np.testing.assert_allclose(got, want, atol=1e-10 * np.abs(want).max())
    assert many.clock.now_s() == pytest.approx(one.clock.now_s())


def test_same_seed_same_bits_over_bursts_moves_and_pauses():
    def session():
        world = _world()
        world.drive = (burst_chirp(ChirpSpec(), FS_HZ, N // 4), FS_HZ)
        got = []
        for x in (0.06, 0.12, 0.06):
            world.laser_x_m = x
            world.clock.advance(0.5)
            got.append(world.acquire(N // 4, FS_HZ)["velocity"].samples)
        return np.concatenate(got)

    np.testing.assert_array_equal(session(), session())
