"""Damaged and half-created archives (issue 11, findings 11 and 12): every read error is a DataFormatError
naming the file; fit, report and export skip a damaged point with a warning and list it; a folder left by a
run killed before session.json is started again in place."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import pytest

from labstand.archive import SessionArchive
from labstand.archive.pointfile import read_point_frf, read_point_summary
from labstand.archive.session import HalfCreatedArchiveError, is_half_created
from labstand.cli import main
from labstand.errors import DataFormatError
from labstand.filedigest import hash_archive_ahead
from test_archive_records import make_plan, make_point
from test_archive_session import create
from test_run_cli import small_session

ROOT = Path(__file__).resolve().parents[1]


def archive_with_points(directory: Path, n: int = 3) -> Path:
    with create(directory, make_plan(5)) as archive:
        for i in range(n):
            archive.write_point(make_point(i))
    return directory


def flip_bytes(path: Path, offsets=(600, 601, 1500)) -> None:
    data = bytearray(path.read_bytes())
    for k in offsets:
        data[k] ^= 0xFF
    path.write_bytes(bytes(data))


def test_flipped_bytes_are_named_and_the_point_is_skipped(tmp_path, caplog):
    # finding 11: flipped bytes in a point file gave a raw OSError (and HDF5 can hang or crash on them)
    root = archive_with_points(tmp_path / "s")
    bad = root / "blocks" / "T10p50N" / "point_001.h5"
    flip_bytes(bad)
    archive = SessionArchive.open(root)
    assert [(d.point_index, d.path) for d in archive.damaged_points()] == [(1, bad)]
    assert "damaged: its SHA-256" in archive.damaged_points()[0].reason
    assert [a["point_index"] for a, _ in archive.point_frfs("T10p50N")] == [0, 2]
    assert archive.frf_matrix("T10p50N").H.shape[0] == 2
    assert "skipping damaged point 2 of T10p50N" in caplog.text
    with pytest.raises(DataFormatError, match="point_001.h5"):
        archive.point("T10p50N", 1)


def test_a_point_damaged_after_it_was_hashed_ahead_is_still_found(tmp_path):
    # the command line hashes an archive on threads while it imports: a later change to a file is a new file
    root = archive_with_points(tmp_path / "s")
    hash_archive_ahead(root)
    assert SessionArchive.open(root).damaged_points() == []
    bad = root / "blocks" / "T10p50N" / "point_002.h5"
    flip_bytes(bad)
    hash_archive_ahead(root)
    damaged = SessionArchive.open(root).damaged_points()
    assert [(d.point_index, d.path) for d in damaged] == [(2, bad)] and "damaged: its SHA-256" in damaged[0].reason


def test_a_missing_status_attribute_is_a_data_format_error_everywhere(tmp_path):
    # finding 11: a missing `status` was a KeyError in export, resume, report and fit
    root = archive_with_points(tmp_path / "s")
    bad = root / "blocks" / "T10p50N" / "point_002.h5"
    with h5py.File(bad, "r+") as f:
        del f.attrs["status"]
    for read in (read_point_summary, read_point_frf):
        with pytest.raises(DataFormatError, match=r"point_002.h5: has no root attribute 'status'"):
            read(bad)
    # an archive written before point digests were journalled still names the attribute
    events = root / "events.jsonl"
    lines = [json.loads(line) for line in events.read_text().splitlines()]
    events.write_text("".join(json.dumps({k: v for k, v in e.items() if k != "sha256"}) + "\n" for e in lines))
    archive = SessionArchive.open(root)
    assert "has no root attribute 'status'" in archive.damaged_points()[0].reason
    with pytest.raises(DataFormatError, match=r"point_002.h5.*mv .*point_002.h5.damaged"):
        SessionArchive.resume(root)


def test_export_skips_and_lists_a_damaged_point(tmp_path, capsys):
    root = archive_with_points(tmp_path / "s")
    flip_bytes(root / "blocks" / "T10p50N" / "point_000.h5")
    assert main(["export", str(root), "--csv", str(tmp_path / "csv"), "--json"]) == 0
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    assert [d["point"] for d in doc["skipped_points"]] == [1] and "point_000.h5" in doc["skipped_points"][0]["file"]
    assert "skipped damaged point 1 of T10p50N" in captured.err
    header = (tmp_path / "csv" / "frf_T10p50N.csv").read_text().splitlines()[0]
    assert "point_1_" not in header and "point_2_H1_re_m_per_s_per_V" in header


def test_fit_skips_and_lists_a_damaged_point(tmp_path, capsys, monkeypatch):
    # finding 11: one corrupt point file blocked `fit` for the whole archive. The model update itself is
    # tested in test_fit_update; here it only records which points it was given.
    from types import SimpleNamespace

    import numpy as np

    from labstand.fit import archive_fit

    given = {}

    def no_parameter(name):
        raise KeyError(name)

    def update(f_Hz, x_m, H, **kwargs):
        given["x_m"] = np.asarray(x_m)
        return SimpleNamespace(as_dict=lambda: {"parameters": []}, point_rms=np.zeros(len(x_m)), excluded_points=(),
                               points=(), drift=None, elapsed_s=0.0, parameter=no_parameter,
                               design=kwargs["design"])

    monkeypatch.setattr(archive_fit, "fit_frfs", update)
    root = archive_with_points(tmp_path / "s", n=4)
    flip_bytes(root / "blocks" / "T10p50N" / "point_002.h5")
    assert main(["fit", str(root), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [d["point"] for d in doc["skipped_points"]] == [3] and doc["n_points"] == 3
    plan = make_plan(5)
    assert list(given["x_m"]) == [plan.x_m[0], plan.x_m[1], plan.x_m[3]]


def test_a_half_created_folder_says_the_one_command_and_is_restarted_in_place(tmp_path, capsys):
    # finding 12: killed between creating the folder and writing session.json: --resume said "not an
    # archive", --out said "not empty; use --resume"
    session = small_session(tmp_path, count=2, averages=1, record_s=0.5)
    out = tmp_path / "arch"
    out.mkdir()
    (out / ".lock").touch()
    (out / "blocks").mkdir()
    (out / ".session.json.4242-deadbeef.tmp").write_bytes(b'{"format": "labstand-arch')   # cut by the kill
    assert is_half_created(out)
    with pytest.raises(HalfCreatedArchiveError, match=rf"labstand run SESSION --resume {out}"):
        SessionArchive.open(out)
    assert main(["run", "--resume", str(out), "--quiet"]) == 1
    assert f"labstand run SESSION --resume {out}" in capsys.readouterr().err
    assert main(["run", str(session), "--resume", str(out), "--quiet", "--no-report", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["status"] == "complete" and doc["measured"] == 2
    start = SessionArchive.open(out).events()[0]
    assert start["kind"] == "session_start" and start["repaired_half_created_folder"] is True
    assert not list(out.glob(".session.json.*.tmp"))
    # --out into such a folder works too
    again = tmp_path / "again"
    shutil.copytree(out, again)
    for p in again.iterdir():
        if p.name not in (".lock",):
            shutil.rmtree(p) if p.is_dir() else p.unlink()
    (again / "blocks").mkdir()
    assert main(["run", str(session), "--out", str(again), "--quiet", "--no-report"]) == 0


def test_a_journal_never_created_reads_as_no_events_and_resumes(tmp_path):
    # killed right after session.json, before events.jsonl existed
    root = tmp_path / "s"
    create(root, make_plan(5)).close()
    (root / "events.jsonl").unlink()
    archive = SessionArchive.open(root)
    assert archive.events() == [] and archive.status == "unfinished"
    SessionArchive.resume(root).close()
    assert [e["kind"] for e in SessionArchive.open(root).events()] == ["resume", "session_end"]
