"""Session files abused (issue 11, findings 5, 6, 10): every bad value is a ConfigError naming the file and
the key, before anything is allocated or created; nothing raw (UnicodeDecodeError, ValueError, OSError,
MemoryError) comes out and nothing takes long."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from labstand.cli import main
from labstand.errors import ConfigError
from labstand.scan import load_session
from labstand.scan.plan import MAX_POINTS, MAX_RECORD_SAMPLES, AcquisitionSettings, ScanPlan

ROOT = Path(__file__).resolve().parents[1]
SIM_RIG = ROOT / "sessions" / "rigs" / "sim.toml"


def session_file(tmp_path: Path, body: str, *, rig: str | None = None, name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(f'[session]\nrig = "{rig if rig is not None else SIM_RIG.as_posix()}"\n{body}')
    return path


def expect(path: Path, *fragments: str) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        load_session(path)
    text = str(info.value)
    assert str(path) in text, text
    for fragment in fragments:
        assert fragment in text, text
    return info.value


def test_non_utf8_session_file(tmp_path):
    # finding 5: a non-UTF-8 byte was a raw UnicodeDecodeError
    path = tmp_path / "s.toml"
    path.write_bytes(b'[session]\nrig = "r\xff.toml"\n')
    expect(path, "not UTF-8", "0xff", "line 2")


@pytest.mark.parametrize("key,value,fragment", [
    ("rig", "ri\\u0000g.toml", "NUL"),                  # finding 6: ValueError
    ("rig", "r" * 256 + ".toml", "longer than 255"),     # finding 6: OSError (file name too long)
    ("output_dir", "ru\\u0000ns", "NUL"),
    ("output_dir", "x" * 300, "longer than 255"),
])
def test_unusable_paths_are_config_errors(tmp_path, key, value, fragment):
    body = f'{key} = "{value}"\n' if key != "rig" else ""
    rig = value if key == "rig" else None
    expect(session_file(tmp_path, body, rig=rig), f"session.{key}", fragment)


def test_an_output_dir_that_cannot_be_created_is_refused_at_load(tmp_path):
    # finding 6: FileNotFoundError after the rig was opened
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    expect(session_file(tmp_path, f'output_dir = "{blocker.as_posix()}/runs"\n'), "session.output_dir",
           "is a file, not a folder")
    if os.geteuid() != 0:  # root can write anywhere
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        expect(session_file(tmp_path, f'output_dir = "{locked.as_posix()}/runs"\n'), "not writable")


def test_a_long_unicode_session_name_still_gives_a_creatable_archive_folder(tmp_path, capsys):
    path = session_file(tmp_path, 'name = "' + "é" * 199 + f'"\noutput_dir = "{(tmp_path / "runs").as_posix()}"\n'
                        "[points]\ncount = 1\n[acquisition]\nrecord_s = 0.5\naverages = 1\n")
    assert main(["run", str(path), "--plan"]) == 0
    from labstand.scan.runner import default_archive_dir

    folder = default_archive_dir(load_session(path))
    folder.mkdir(parents=True)           # 100 ASCII characters at most: every file system takes it
    assert len(folder.name.encode()) < 128


@pytest.mark.parametrize("body,key", [
    ("[points]\ncount = 100000000\n", "points.count"),              # finding 10: MemoryError after 11 s
    ("[points]\ncount = 20000000000\n", "points.count"),            # finding 10: ran for over 10 s
    ("[acquisition]\nfs_Hz = 1e6\nrecord_s = 600.0\n", "acquisition.record_s"),   # MemoryError in the check
    ("[acquisition]\nfs_Hz = 1e6\nrecord_s = 4.0\naverages = 10000\n", "acquisition.averages"),
    ("[points]\nx_m = [" + ", ".join(f"{0.01 + 1e-6 * i}" for i in range(MAX_POINTS + 1)) + "]\n", "points.x_m"),
    ("[tension]\nnominal_N = [" + ", ".join(f"{1 + 0.1 * i:.1f}" for i in range(101)) + "]\n", "tension.nominal_N"),
])
def test_plan_sizes_are_bounded_before_allocation(tmp_path, body, key):
    start = time.process_time()
    expect(session_file(tmp_path, body), key)
    assert time.process_time() - start < 5.0  # generous; the point is "not minutes"


@pytest.mark.parametrize("table,key", [("excitation", "amplitude_V"), ("acquisition", "fs_Hz"),
                                       ("tension", "settle_s"), ("quality", "min_coherence")])
@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_non_finite_numbers_are_refused(tmp_path, table, key, value):
    expect(session_file(tmp_path, f"[{table}]\n{key} = {value}\n"), f"{table}.{key}")


def test_plan_objects_carry_the_same_bounds():
    with pytest.raises(ConfigError, match="points.x_m"):
        ScanPlan(x_m=tuple(0.01 + 1e-6 * i for i in range(MAX_POINTS + 1)))
    with pytest.raises(ConfigError, match="acquisition.record_s"):
        AcquisitionSettings(fs_Hz=1e6, record_s=1.01 * MAX_RECORD_SAMPLES / 1e6)
    plan = ScanPlan()
    assert plan.memory_estimate_bytes() < 10 * 2 ** 20   # the paper's plan: a few MB per point
