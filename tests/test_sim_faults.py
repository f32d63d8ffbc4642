"""Scripted faults fire and are logged; the sim rig file loads, merges its world and swaps in one line."""

import re
from pathlib import Path

import numpy as np
import pytest

from labstand.errors import ConfigError, InstrumentError, InstrumentTimeout
from labstand.rig import Rig, load_rig, preflight
from labstand.signals import ChirpSpec, burst_chirp
from labstand.sim.backends import factory, world_of

ROOT = Path(__file__).resolve().parents[1]
SIM = ROOT / "sessions" / "rigs" / "sim.toml"
FS_HZ, N = 2048.0, 2048


def _rig(tmp_path, extra=""):
    text = SIM.read_text() + "\n" + extra
    text = text.replace("n_elements = 128", "n_elements = 48")
    path = tmp_path / "rig.toml"
    path.write_text(text)
    return Rig.open(path, backends={"sim": factory})


def _burst(rig):
    u = burst_chirp(ChirpSpec(), FS_HZ, N)
    rig.chirp_source.load(u, FS_HZ)
    rig.chirp_source.arm()
    return rig.daq.acquire(N, FS_HZ, fire=rig.chirp_source.fire)


def test_stage_stall_at_move(tmp_path):
    text = SIM.read_text().replace("# stall_at_move = 5", "stall_at_move = 2")
    (tmp_path / "s.toml").write_text(text)
    with Rig.open(tmp_path / "s.toml", backends={"sim": factory}) as rig:
        stage = rig.scan_stage
        stage.move_to(0.05)
        with pytest.raises(InstrumentError, match="stalled"):
            stage.move_to(0.15)
        assert stage.position_m() == pytest.approx(0.10, abs=1e-6)
        assert stage.read_state()["flag"] == "FS"
        kinds = [e.kind for e in world_of(rig).fault_log]
        assert kinds == ["stage_stall"]
        assert stage.read_state()["faults"][0]["move"] == 2
        stage.move_to(0.15)
        assert stage.position_m() == pytest.approx(0.15, abs=1e-6)


def test_serial_timeout_at_call(tmp_path):
    text = SIM.read_text().replace("[load_cell.calibration]", "[load_cell.faults]\ntimeout_at_call = 2\n\n[load_cell.calibration]")
    (tmp_path / "t.toml").write_text(text)
    with Rig.open(tmp_path / "t.toml", backends={"sim": factory}) as rig:
        world = world_of(rig)
        rig.load_cell.read_tension_N()
        t0 = world.clock.now_s()
        with pytest.raises(InstrumentTimeout):
            rig.load_cell.read_tension_N()
        assert world.clock.now_s() - t0 >= 1.0
        rig.load_cell.read_tension_N()
        assert [e.kind for e in world.fault_log] == ["timeout"]
        assert rig.load_cell.read_state()["faults"][0]["call"] == 2


def test_forced_overrange_and_dropout_and_tension_jump(tmp_path):
    text = (SIM.read_text().replace("n_elements = 128", "n_elements = 48")
            .replace("# overrange_at_move = 7", "overrange_at_move = 1")
            .replace("# dropout_at_burst = 12", "dropout_at_burst = 3")
            .replace("# tension_jump_N = -0.4", "tension_jump_N = -0.4")
            .replace("# tension_jump_at_move = 10", "tension_jump_at_move = 2")
            .replace("dropout_rate_per_s = 0.002", "dropout_rate_per_s = 0.0"))
    (tmp_path / "f.toml").write_text(text)
    with Rig.open(tmp_path / "f.toml", backends={"sim": factory}) as rig:
        world = world_of(rig)
        rig.scan_stage.move_to(0.1)
        rec = _burst(rig)
        assert rig.vibrometer.overrange() is True
        assert np.max(np.abs(rec["velocity"].samples)) >= 9.9
        _burst(rig)                                  # one burst only: a re-measure is clean
        assert rig.vibrometer.overrange() is False
        clean = _burst(rig)
        assert world.last_burst["dropouts"] == 1
        assert np.std(clean["velocity"].samples) > 0.1
        before = world.tension_N()
        rig.scan_stage.move_to(0.12)
        assert world.tension_N() == pytest.approx(before - 0.4, abs=1e-3)   # creep in sim.toml moves it a little
        kinds = [e.kind for e in world.fault_log]
        assert kinds == ["vibrometer_overrange", "laser_dropout", "tension_jump"]
        assert json_state_ok(rig)


def json_state_ok(rig):
    import json
    for role in rig.roles:
        json.dumps(rig.get(role).read_state())
    json.dumps(world_of(rig).read_state())
    return True


def test_sim_rig_file_preflight_and_identity():
    entries = preflight(SIM, backends={"sim": factory})
    assert all(e.ok for e in entries), [e.error for e in entries]
    assert all(re.search(r"^SIM .*seed=20240611\)$", e.identity) for e in entries)


def test_world_shared_by_roles_and_not_between_rigs(tmp_path):
    with _rig(tmp_path) as a, _rig(tmp_path) as b:
        assert world_of(a) is not world_of(b)
        a.scan_stage.move_to(0.05)
        assert world_of(a).laser_x_m == pytest.approx(0.05)
        assert world_of(b).laser_x_m == pytest.approx(0.1)
        assert a.vibrometer.read_state()["laser_x_m"] == pytest.approx(0.05)


def test_lab_rig_becomes_sim_by_backend_lines(tmp_path):
    text = re.sub(r'(?m)^backend = ".*"$', 'backend = "sim"', (ROOT / "sessions" / "rigs" / "lab.toml").read_text())
    (tmp_path / "lab_sim.toml").write_text(text)
    with Rig.open(tmp_path / "lab_sim.toml", backends={"sim": factory}) as rig:
        assert set(rig.roles) == {"chirp_source", "amplifier", "vibrometer", "load_cell", "scan_stage", "daq"}
        assert world_of(rig).load_cell.newtons_per_unit == pytest.approx(4.4482216)
        assert rig.scan_stage.limits_m == (0.004, 0.214)


def test_world_keys_conflict_and_unknown_keys_rejected(tmp_path):
    text = SIM.read_text().replace("\n[daq.filter]", "\n[load_cell.world]\nseed = 5\n\n[daq.filter]", 1)
    (tmp_path / "c.toml").write_text(text)
    with pytest.raises(ConfigError, match=r"load_cell\.world\.seed|daq\.world\.seed"):
        Rig.open(tmp_path / "c.toml", backends={"sim": factory})
    bad = SIM.read_text().replace("bits = 16", "bits = 16\nbitz = 3")
    (tmp_path / "u.toml").write_text(bad)
    with pytest.raises(ConfigError, match=r"daq\.bitz"):
        load_rig(tmp_path / "u.toml", backends={"sim": factory})


def test_tension_jump_at_a_time_fires_once_on_the_virtual_clock():
    from labstand.sim.config import WorldConfig
    from labstand.sim.world import SimWorld

    world = SimWorld(WorldConfig(tension_N=10.5, tension_jump_N=-0.3, tension_jump_at_s=5.0, n_elements=16))
    world.clock.advance(4.9)
    assert world.tension_N() == pytest.approx(10.5) and world.fault_log == []
    world.clock.advance(0.2)
    world.clock.advance(100.0)
    assert world.tension_N() == pytest.approx(10.2)
    jumps = [e for e in world.fault_log if e.kind == "tension_jump"]
    assert len(jumps) == 1 and jumps[0].t_s == pytest.approx(5.1) and jumps[0].detail["trigger"] == "time 5 s"
    assert world.read_state()["faults"][0]["delta_N"] == -0.3


def test_a_grip_that_slips_and_reseats_recovers_after_its_duration(tmp_path):
    from labstand.sim.config import WorldConfig
    from labstand.sim.world import SimWorld

    world = SimWorld(WorldConfig(tension_N=10.5, tension_jump_N=-0.25, tension_jump_at_move=2,
                                 tension_jump_duration_s=30.0, n_elements=16))
    world.note_move()
    world.clock.advance(10.0)
    world.note_move()                        # the slip
    assert world.tension_N() == pytest.approx(10.25)
    world.clock.advance(29.9)
    assert world.tension_N() == pytest.approx(10.25)
    world.clock.advance(0.2)
    assert world.tension_N() == pytest.approx(10.5)
    jump = [e for e in world.fault_log if e.kind == "tension_jump"][0]
    assert jump.detail["duration_s"] == 30.0
    # the rig-file key is checked like every world key
    with pytest.raises(ConfigError, match="tension_jump_duration_s"):
        load_rig(_written(tmp_path, "tension_jump_duration_s = -1.0"))


def _written(tmp_path, world_line: str):
    path = tmp_path / "jump.toml"
    path.write_text(SIM.read_text().replace("[daq.world]\n", "[daq.world]\n" + world_line + "\n"))
    return path


def test_random_speckle_dropouts_are_logged_like_scripted_ones():
    from labstand.sim.config import VibrometerConfig, WorldConfig
    from labstand.sim.world import SimWorld

    world = SimWorld(WorldConfig(n_elements=16, seed=1), vibrometer=VibrometerConfig(dropout_rate_per_s=5.0))
    world.drive = (burst_chirp(ChirpSpec(), FS_HZ, N), FS_HZ)
    world.drive_armed = True
    world.acquire(N, FS_HZ)
    logged = [e for e in world.fault_log if e.kind == "laser_dropout"]
    assert len(logged) == world.last_burst["dropouts"] > 0
    assert all(e.detail["scripted"] is False and 0 <= e.detail["at_s"] < N / FS_HZ for e in logged)
