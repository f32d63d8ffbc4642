"""Session archive: create/write/reopen, provenance, crash safety (incl. a real kill -9), resume."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from labstand.archive import ArchiveError, ArchiveLockedError, PointRecord, SessionArchive
from labstand.archive import pointfile
from labstand.errors import ConfigError, DataFormatError
from test_archive_records import assert_points_equal, make_plan, make_point

TESTS_DIR = Path(__file__).resolve().parent

SESSION_CONFIG = {"name": "dry run", "excitation": {"f_start_Hz": 0.1, "f_stop_Hz": 325.0, "amplitude_V": 0.5},
                  "out": Path("/tmp/x"), "averages": np.int64(5)}
RIG_CONFIG = {"daq": {"backend": "sim", "fs_Hz": 1024.0}, "limits": {"pzt_V_max": 150.0}}


def create(directory: Path, plan=None) -> SessionArchive:
    return SessionArchive.create(directory, session_config=SESSION_CONFIG, rig_config=RIG_CONFIG, seed=1234,
                                 simulated=True, identities={"daq": "SIM-DAQ 1.0", "vibrometer": "SIM-OFV"},
                                 plan=plan or make_plan(5, (10.5, 6.9)))


def test_round_trip_every_field(tmp_path):
    plan = make_plan(5, (10.5, 6.9))
    written = [make_point(0, plan=plan), make_point(1, plan=plan, status="retried"),
               make_point(3, plan=plan, status="failed"), make_point(0, plan=plan, tension_N=6.9)]
    with create(tmp_path / "s", plan) as archive:
        for point in written:
            archive.write_point(point)
        assert archive.status == "open"
    reopened = SessionArchive.open(tmp_path / "s")
    assert reopened.completed_points("T10p50N") == {0, 1, 3}
    assert reopened.completed_points("T6p90N") == {0}
    loaded = reopened.points("T10p50N") + reopened.points("T6p90N")
    for a, b in zip(written, loaded):
        assert_points_equal(a, b)
    assert reopened.status == "incomplete"  # closed cleanly with points left
    kinds = [e["kind"] for e in reopened.events()]
    assert kinds == ["session_start"] + ["point_done"] * 4 + ["session_end"]


def test_frf_matrix_stacks_points_and_skips_failed(tmp_path):
    plan = make_plan(5)
    points = [make_point(i, plan=plan, status=s) for i, s in enumerate(["ok", "failed", "retried"])]
    with create(tmp_path / "s", plan) as archive:
        for point in points:
            archive.write_point(point)
    archive = SessionArchive.open(tmp_path / "s")
    f_Hz, x_m, H, coh = archive.frf_matrix("T10p50N")
    np.testing.assert_array_equal(x_m, [plan.x_m[0], plan.x_m[2]])
    np.testing.assert_array_equal(H[1], points[2].frf.H1)
    np.testing.assert_array_equal(coh[0], points[0].frf.coherence)
    H2 = archive.frf_matrix("T10p50N", estimator="H2", include_failed=True).H
    assert H2.shape == (3, f_Hz.size)
    np.testing.assert_array_equal(H2[1], points[1].frf.H2)
    with pytest.raises(ArchiveError, match="estimator"):
        archive.frf_matrix("T10p50N", estimator="H3")


def test_session_json_records_configs_versions_and_plan(tmp_path):
    create(tmp_path / "s").close()
    data = json.loads((tmp_path / "s" / "session.json").read_text())
    assert data["format"] == "labstand-archive/1"
    assert data["session_config"]["excitation"]["f_stop_Hz"] == 325.0
    assert data["session_config"]["out"] == "/tmp/x" and data["session_config"]["averages"] == 5
    assert data["rig_config"] == RIG_CONFIG
    assert data["seed"] == 1234 and data["simulated"] is True
    assert data["identities"]["daq"] == "SIM-DAQ 1.0"
    dists = data["software"]["distributions"]
    assert dists["numpy"] == np.__version__ and dists["h5py"] == h5py.__version__
    assert "nidaqmx" in dists and "pyvisa" in dists and "pyserial" in dists
    assert data["software"]["python"] == sys.version
    assert data["plan"]["blocks"] == ["T10p50N", "T6p90N"] and len(data["plan"]["x_m"]) == 5
    assert data["created_utc"].endswith("+00:00")
    meta = SessionArchive.open(tmp_path / "s").metadata
    assert meta.seed == 1234 and meta.plan.tensions_N == (10.5, 6.9)
    assert meta.created_utc.tzinfo is not None


def test_unarchivable_config_is_refused_naming_the_key(tmp_path):
    with pytest.raises(ConfigError, match=r"session_config\.excitation\.f_stop_Hz"):
        SessionArchive.create(tmp_path / "s", session_config={"excitation": {"f_stop_Hz": float("nan")}},
                              rig_config={}, seed=None, simulated=True, identities={}, plan=make_plan())


def test_never_overwrites(tmp_path):
    with create(tmp_path / "s") as archive:
        archive.write_point(make_point(0))
        with pytest.raises(ArchiveError, match="never overwritten"):
            archive.write_point(make_point(0, status="retried"))
        with pytest.raises(ArchiveError, match="out of range"):
            archive.write_point(PointRecord("T10p50N", 10.5, 7, 0.1, "ok", "", make_point(0).attempts))
        with pytest.raises(ArchiveError, match="not in the plan"):
            archive.write_point(make_point(1, tension_N=8.8))
    with pytest.raises(ArchiveError, match="not empty"):
        create(tmp_path / "s")
    with pytest.raises(ArchiveError, match="read-only"):
        SessionArchive.open(tmp_path / "s").write_point(make_point(1))


def test_one_writer_at_a_time(tmp_path):
    archive = create(tmp_path / "s")
    with pytest.raises(ArchiveLockedError):
        SessionArchive.resume(tmp_path / "s")
    archive.close()
    SessionArchive.resume(tmp_path / "s").close()


def test_failure_mid_write_leaves_no_trace(tmp_path, monkeypatch):
    archive = create(tmp_path / "s")
    archive.write_point(make_point(0))
    real = pointfile._write_attempt
    calls = []

    def interrupted(group, attempt):
        calls.append(1)
        if len(calls) == 2:  # second attempt of the retried point: Ctrl-C mid-file
            raise KeyboardInterrupt
        real(group, attempt)

    monkeypatch.setattr(pointfile, "_write_attempt", interrupted)
    with pytest.raises(KeyboardInterrupt):
        archive.write_point(make_point(1, status="retried"))
    block_dir = tmp_path / "s" / "blocks" / "T10p50N"
    assert sorted(p.name for p in block_dir.iterdir()) == ["point_000.h5"]
    assert archive.completed_points("T10p50N") == {0}
    archive.close("interrupted")


def test_leftover_tmp_and_truncated_journal_lose_nothing(tmp_path):
    with create(tmp_path / "s") as archive:
        for i in range(3):
            archive.write_point(make_point(i))
    root = tmp_path / "s"
    leftover = root / "blocks" / "T10p50N" / ".point_003.h5.999-deadbeef.tmp"
    leftover.write_bytes(b"\x89HDF\r\n half a file")
    with open(root / "events.jsonl", "ab") as fh:
        fh.write(b'{"kind":"point_done","block":"T10p5')
    reader = SessionArchive.open(root)
    assert reader.completed_points("T10p50N") == {0, 1, 2}
    assert [e["kind"] for e in reader.events()][-1] == "session_end"
    assert leftover.exists()  # reading changes nothing
    resumed = SessionArchive.resume(root, reason="test")
    assert not leftover.exists()
    resume_event = resumed.events()[-1]
    assert resume_event["kind"] == "resume" and resume_event["reason"] == "test"
    assert resume_event["removed_tmp_files"] == ["blocks/T10p50N/.point_003.h5.999-deadbeef.tmp"]
    resumed.write_point(make_point(3))
    resumed.close()
    lines = (root / "events.jsonl").read_text().splitlines()
    assert all(json.loads(line) for line in lines)  # the cut line was dropped, not glued to the next
    for i in range(4):
        assert_points_equal(SessionArchive.open(root).point("T10p50N", i), make_point(i))


def test_unreadable_point_file_is_named_and_kept(tmp_path):
    with create(tmp_path / "s") as archive:
        archive.write_point(make_point(0))
    bad = tmp_path / "s" / "blocks" / "T10p50N" / "point_002.h5"
    bad.write_bytes(b"not hdf5 at all")
    reader = SessionArchive.open(tmp_path / "s")         # readers go on without it, and name it
    assert [(d.block, d.point_index, d.path) for d in reader.damaged_points()] == [("T10p50N", 2, bad)]
    assert [s["point_index"] for s in reader.point_summaries("T10p50N")] == [0]
    with pytest.raises(DataFormatError, match="point_002.h5"):
        reader.point("T10p50N", 2)
    with pytest.raises(DataFormatError, match=r"point_002.h5.*mv .*point_002.h5 .*point_002.h5.damaged"):
        SessionArchive.resume(tmp_path / "s")
    assert bad.read_bytes() == b"not hdf5 at all"
    (tmp_path / "s" / "session.json").write_text("{")
    with pytest.raises(DataFormatError, match="session.json"):
        SessionArchive.open(tmp_path / "s")


def test_exception_inside_with_records_interruption(tmp_path):
    with pytest.raises(RuntimeError):
        with create(tmp_path / "s") as archive:
            archive.write_point(make_point(0))
            raise RuntimeError("DAQ fault: buffer overflow")
    events = SessionArchive.open(tmp_path / "s").events()
    assert events[-2]["kind"] == "interruption" and "buffer overflow" in events[-2]["message"]
    assert events[-1] == {**events[-1], "kind": "session_end", "status": "interrupted"}
    assert SessionArchive.open(tmp_path / "s").status == "interrupted"


CHILD = textwrap.dedent("""
    import sys
    sys.path.insert(0, {tests!r})
    from pathlib import Path
    from labstand.archive import SessionArchive, pointfile
    from test_archive_records import make_plan, make_point

    real_write_attempt = pointfile._write_attempt
    def write_attempt(group, attempt):
        real_write_attempt(group, attempt)
        if group.file.attrs["point_index"] == {hang_at}:
            # Half of this point's HDF5 file is written: tell the parent, then wait to be killed.
            print("writing", {hang_at}, flush=True)
            sys.stdin.read()
    pointfile._write_attempt = write_attempt

    plan = make_plan(400)
    archive = SessionArchive.create(Path({out!r}), session_config={{}}, rig_config={{}}, seed=7,
                                    simulated=True, identities={{}}, plan=plan)
    for i in range(400):
        archive.write_point(make_point(i, plan=plan, status="retried", n_samples=4000))
        print("done", i, flush=True)
""")


def _run_and_kill(out: Path, *, hang_at: int, kill_after_done: int) -> list[int]:
    """Start the writer child; SIGKILL it once it reports ``kill_after_done`` points or hangs mid-write."""
    child = subprocess.Popen([sys.executable, "-c", CHILD.format(tests=str(TESTS_DIR), out=str(out), hang_at=hang_at)],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    reported: list[int] = []
    buffer = b""
    deadline = time.monotonic() + 60.0
    try:
        while len(reported) < kill_after_done:
            remaining = deadline - time.monotonic()
            assert remaining > 0, "child did not report in time"
            ready, _, _ = select.select([child.stdout], [], [], remaining)
            if not ready:
                continue
            chunk = os.read(child.stdout.fileno(), 4096)
            assert chunk, f"child exited early: {child.stderr.read().decode()}"
            buffer += chunk
            *lines, buffer = buffer.split(b"\n")
            reported += [int(line.split()[1]) for line in lines if line.startswith(b"done")]
            if any(line.startswith(b"writing") for line in lines):
                break
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=30)
        for stream in (child.stdin, child.stdout, child.stderr):
            stream.close()
    assert child.returncode == -signal.SIGKILL
    return reported


def _check_survivors(out: Path, reported: list[int]) -> set[int]:
    archive = SessionArchive.open(out)
    done = archive.completed_points("T10p50N")
    assert set(reported) <= done and done == set(range(len(done)))
    plan = make_plan(400)
    for i in sorted(done):
        assert_points_equal(archive.point("T10p50N", i), make_point(i, plan=plan, status="retried", n_samples=4000))
    assert archive.status == "unfinished"
    resumed = SessionArchive.resume(out)
    assert resumed.completed_points("T10p50N") == done
    assert not list((out / "blocks").rglob("*.tmp"))
    resumed.write_point(make_point(len(done), plan=plan))
    resumed.close("interrupted")
    assert SessionArchive.open(out).completed_points("T10p50N") == done | {len(done)}
    return done


def test_kill_9_inside_a_point_write_keeps_every_finished_point(tmp_path):
    out = tmp_path / "killed"
    reported = _run_and_kill(out, hang_at=3, kill_after_done=10)
    assert reported == [0, 1, 2]
    tmp_files = list((out / "blocks").rglob("*.tmp"))
    assert len(tmp_files) == 1 and tmp_files[0].name.startswith(".point_003.h5.")
    assert _check_survivors(out, reported) == {0, 1, 2}


def test_kill_9_at_an_arbitrary_moment_keeps_every_finished_point(tmp_path):
    out = tmp_path / "killed"
    reported = _run_and_kill(out, hang_at=-1, kill_after_done=3)
    assert len(reported) >= 3
    _check_survivors(out, reported)
