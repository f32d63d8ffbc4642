"""Mixed rigs (issue 11, finding 14): real stage or vibrometer beside the simulated DAQ. The archive says
which roles were simulated, and the simulated burst follows the real instruments or the rig is refused."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from fakes.bench import FakeBench
from labstand.archive import SessionArchive
from labstand.errors import ConfigError
from labstand.rig import load_rig
from labstand.scan import load_session, run_session

ROOT = Path(__file__).resolve().parents[1]
SIM_RIG = (ROOT / "sessions" / "rigs" / "sim.toml").read_text()
ZABER = """[scan_stage]
backend = "zaber"
microstep_m = 1e-6
x_min_m = 0.004
x_max_m = 0.214
poll_interval_s = 0.001
[scan_stage.serial]
port = "/dev/ttyUSB2"
"""
OFV3001 = """[vibrometer]
backend = "polytec_ofv3001"
decoder = "OVD-01"
[vibrometer.serial]
port = "/dev/ttyUSB0"
"""


def _replace_table(text: str, table: str, new: str) -> str:
    """``text`` with ``[table]`` and its sub-tables replaced by ``new``."""
    pattern = re.compile(rf"(?ms)^\[{table}(\.[a-z]+)?\]\n.*?(?=^\[(?!{table}[.\]])|\Z)")
    first = pattern.search(text)
    assert first is not None, table
    return text[:first.start()] + new + "\n" + pattern.sub("", text[first.start():])


def mixed_rig(tmp_path: Path, *, stage: bool = False, vibrometer: bool = False, follow: tuple[str, ...] = ()) -> Path:
    text = SIM_RIG
    if stage:
        text = _replace_table(text, "scan_stage", ZABER)
    if vibrometer:
        text = _replace_table(text, "vibrometer", OFV3001)
    if follow:
        text = text.replace("[daq]\nbackend = \"sim\"\n",
                            "[daq]\nbackend = \"sim\"\nfollow_real = [" + ", ".join(f'"{r}"' for r in follow) + "]\n")
    path = tmp_path / "mixed.toml"
    path.write_text(text)
    return path


def session(tmp_path: Path, rig: Path, *, count: int) -> Path:
    path = tmp_path / f"s_{rig.stem}.toml"
    path.write_text(f'[session]\nname = "mixed"\nrig = "{rig.as_posix()}"\nseed = 5\n[points]\ncount = {count}\n'
                    "[tension]\nnominal_N = 10.5\nsettle_s = 1.0\n[acquisition]\nrecord_s = 1.0\naverages = 2\n"
                    "[quality]\nmin_coherence = 0.3\nmax_retries = 0\n[scan]\nhome_stage = true\n")
    return path


def run_all_simulated(tmp_path: Path, *, count: int):
    plain = tmp_path / "plain.toml"
    plain.write_text(SIM_RIG)
    return run_session(load_session(session(tmp_path, plain, count=count)), out=tmp_path / "all_sim", progress=False)


def peak_H1(archive: SessionArchive, index: int) -> float:
    frf = archive.point("T10p50N", index).frf
    band = (frf.f_Hz > 60) & (frf.f_Hz < 85)
    return float(np.max(np.abs(frf.H1[band])))


def test_a_simulated_daq_may_not_ignore_a_real_stage_or_vibrometer(tmp_path):
    bench = FakeBench()
    with pytest.raises(ConfigError, match=r"daq.follow_real.*ignore the real scan_stage.*zaber") as info:
        load_rig(mixed_rig(tmp_path, stage=True), backends=bench.backends())
    assert "['scan_stage']" in str(info.value)
    with pytest.raises(ConfigError, match="ignore the real vibrometer"):
        load_rig(mixed_rig(tmp_path, stage=True, vibrometer=True, follow=("scan_stage",)), backends=bench.backends())
    with pytest.raises(ConfigError, match="not a real instrument of this rig"):
        load_rig(mixed_rig(tmp_path, follow=("scan_stage",)))     # everything simulated: nothing to follow


def test_the_simulated_burst_follows_the_real_stage_and_the_archive_says_mixed(tmp_path):
    bench = FakeBench()
    rig = mixed_rig(tmp_path, stage=True, follow=("scan_stage",))
    result = run_session(load_session(session(tmp_path, rig, count=3)), out=tmp_path / "arch",
                         backends=bench.backends(), progress=False)
    assert result.simulated == "mixed" and "scan_stage" not in result.simulated_roles
    assert set(result.simulated_roles) == {"chirp_source", "amplifier", "vibrometer", "load_cell", "daq"}
    assert "mixed rig: simulated chirp_source" in result.summary()
    archive = SessionArchive.open(result.archive)
    assert archive.metadata.simulated == "mixed" and "scan_stage" not in archive.metadata.simulated_roles
    assert bench.zaber.pos != 0                                  # the real (fake-serial) stage moved
    # the burst was simulated where the real stage put the spot: point by point the same |H1| as the all-
    # simulated rig measures there (ignoring the stage, all three points gave one |H1|)
    reference = SessionArchive.open(run_all_simulated(tmp_path, count=3).archive)
    peaks = [peak_H1(archive, i) for i in range(3)]
    assert max(peaks) > 1.5 * min(peaks), peaks
    for i, peak in enumerate(peaks):
        assert peak == pytest.approx(peak_H1(reference, i), rel=0.1)


def test_the_simulated_burst_takes_the_real_vibrometer_range(tmp_path):
    bench = FakeBench()
    rig = mixed_rig(tmp_path, vibrometer=True, follow=("vibrometer",))
    mixed = run_session(load_session(session(tmp_path, rig, count=1)), out=tmp_path / "mixed",
                        backends=bench.backends(), progress=False)
    simulated = run_all_simulated(tmp_path, count=1)
    assert mixed.simulated == "mixed" and simulated.simulated is True
    # the point was measured on a range of the real controller that is not the world's own (5 mm/s/V), yet
    # the velocity in m/s is the world's, not off by the ratio of the two ranges (the 5x error of finding 14)
    used = SessionArchive.open(mixed.archive).point_summaries("T10p50N")[0]["vibrometer_range_m_s_per_V"]
    assert used != pytest.approx(0.005) and bench.ofv3001.lines.count("VELO?") > 2
    ratio = peak_H1(SessionArchive.open(mixed.archive), 0) / peak_H1(SessionArchive.open(simulated.archive), 0)
    assert ratio == pytest.approx(1.0, abs=0.1)
