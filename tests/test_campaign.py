"""Campaigns (issue 17): many archives, one table, on a real LocalCluster (two worker processes).

The archives are tiny simulated sessions with their own truths (sessions/simulated_campaign.py: 6 points,
2 bursts each), and the fits use a cheap model (tension only, no bootstrap, 32 elements) so that the suite
stays fast; what is checked is that a campaign gives what single runs give, not the fit's accuracy (that is
tests/test_acceptance_sim_fit.py). Every cluster started here is closed, and no worker process outlives it.
"""

from __future__ import annotations

import io
import json
import math
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import psutil
import pytest

from labstand.campaign import FitTask, IdentifyTask, ReprocessTask, RUN_COLUMNS, execute, expand_sources, read_table, run
from labstand.campaign.table import ResultStore, frame, options_text, write_table
from labstand.cli import main
from labstand.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "sessions"))
from simulated_campaign import simulated_archives  # noqa: E402

CHEAP_FIT = ["--free", "tension", "--bootstrap", "0", "--elements", "32"]
LABSTAND = [sys.executable, "-m", "labstand.cli"]


def _children() -> set[int]:
    """Child processes, but multiprocessing's resource tracker (one per interpreter, exits with it)."""
    out = set()
    for p in psutil.Process().children(recursive=True):
        try:
            if "resource_tracker" not in " ".join(p.cmdline()):
                out.add(p.pid)
        except psutil.Error:
            pass
    return out


def _assert_no_new_children(before: set[int], timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while _children() - before and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _children() - before, "worker processes outlived their cluster"


@pytest.fixture(scope="module")
def archives(tmp_path_factory) -> list[Path]:
    return simulated_archives(tmp_path_factory.mktemp("campaign") / "runs", 3, seed=5, points=6, averages=2)


@pytest.fixture(scope="module")
def corrupt(archives, tmp_path_factory) -> Path:
    """An archive whose session.json was cut short (a disk that filled up while it was copied): nothing in
    it can be read. (A damaged point file alone is skipped and named: see test_a_damaged_point_...)"""
    bad = tmp_path_factory.mktemp("corrupt") / "corrupt_archive"
    shutil.copytree(archives[0], bad)
    manifest = bad / "session.json"
    manifest.write_bytes(manifest.read_bytes()[:2000])
    return bad


@pytest.fixture(scope="module")
def client():
    """One LocalCluster of 2 processes for the tests that pass a client (the notebook path)."""
    from labstand.campaign.engine import local_cluster

    before = _children()
    with local_cluster(2) as c:
        yield c
    _assert_no_new_children(before)


def _json(capsys, argv: list[str]) -> dict:
    capsys.readouterr()
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def _result(df: pd.DataFrame) -> pd.DataFrame:
    return df[[c for c in df.columns if c not in RUN_COLUMNS]]


def test_the_api_on_a_given_client_equals_the_serial_reference(archives, corrupt, client):
    sources = [archives[0].parent, corrupt]          # a folder of archives, and one archive
    task = IdentifyTask(order=16)
    on_cluster = run(sources, task, client=client)
    serial = run(sources, task, workers=1)
    pd.testing.assert_frame_equal(_result(on_cluster), _result(serial))
    assert list(on_cluster["status"]).count("ok") == 3 and len(on_cluster) == 4
    assert on_cluster["worker"].nunique() >= 1 and (serial["worker"] == serial["worker"][0]).all()
    freqs = on_cluster.loc[on_cluster["status"] == "ok", "mode1_frequency_Hz"]
    assert freqs.between(65, 85).all()                 # mode 1 of 9-12 N strips


def test_every_engine_runs_tasks_with_one_blas_thread(client):
    from labstand.campaign.engine import DaskEngine, SerialEngine

    def blas_threads(_):   # a closure: pickled by value for the workers
        from threadpoolctl import threadpool_info

        import scipy.linalg  # noqa: F401 - scipy's own BLAS too
        return sorted({i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"})

    for engine in (SerialEngine(), DaskEngine(client, "")):
        assert [r for _, r in engine.map_unordered(blas_threads, [0, 1])] == [[1], [1]]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's allocator and its page-fault counts")
def test_local_cluster_workers_allocate_like_the_serial_loop_and_run_no_profiler(client):
    """Dask's default MALLOC_TRIM_THRESHOLD_ made every array above 128 KiB a fresh mmap in the workers
    (257 faults per MiB array, a fit 1.5x its serial CPU time); the campaign's workers keep glibc's own rule."""
    import dask

    from labstand.campaign.engine import DaskEngine, SerialEngine

    def faults_per_mib_array(_) -> float:   # a closure: pickled by value for the workers
        """Minor page faults of allocating and freeing a 1 MiB array, on average over 100 times."""
        import resource

        import numpy as np

        np.ones(1 << 17)                    # once, so the allocator has seen the size
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        for _ in range(100):
            np.ones(1 << 17)
        return (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 100

    serial = [f for _, f in SerialEngine().map_unordered(faults_per_mib_array, [0])]
    workers = [f for _, f in DaskEngine(client, "").map_unordered(faults_per_mib_array, [0, 1])]
    assert max(serial + workers) < 32, (serial, workers)     # a fresh mmap is 256 faults (4 KiB pages)
    assert set(client.run(lambda: dask.config.get("distributed.worker.profile.enabled")).values()) == {False}


def test_scheduler_option_connects_to_a_running_cluster(archives, client, tmp_path, capsys):
    frf_dir = tmp_path / "frfs"
    frf_dir.mkdir()
    doc = _json(capsys, ["campaign", str(archives[1]), str(archives[2]), "--do", "reprocess", "--band", "50", "320",
                         "--frf-dir", str(frf_dir), "--scheduler", client.scheduler.address,
                         "--out", str(tmp_path / "rep.csv"), "--json", "--quiet"])
    assert "Dask cluster at tcp://127.0.0.1" in doc["engine"] and doc["ok_rows"] == 2
    for row in doc["rows"]:
        with np.load(row["frf_file"]) as npz:
            assert npz["H1"].shape == (row["n_frfs"], npz["f_Hz"].size) == (6, npz["f_Hz"].size)
        peaks = json.loads(row["peaks_Hz"])
        assert any(60 < f < 90 for f in peaks) and any(200 < f < 240 for f in peaks) and row["coherence_min"] > 0


def test_a_study_on_the_cluster_equals_the_serial_study(client):
    from labstand.campaign.study import run_study
    from labstand.control.montecarlo import ParameterDistribution, ParameterPrior
    from labstand.control.study import StudyConfig

    prior = ParameterPrior(overrides=(ParameterDistribution("tension_N", "normal", 10.5, 0.3),
                                      ParameterDistribution("patch_position_m", "uniform", 0.015, 0.017)))
    config = StudyConfig(actuator_scale=1e4, n_elements=32, n_modes=6, t_end_s=0.3)
    on_cluster = run_study("lqr", prior, config, samples=4, seed=2, chunk=1, client=client)
    serial = run_study("lqr", prior, config, samples=4, seed=2, workers=1)
    pd.testing.assert_frame_equal(on_cluster.table, serial.table)
    assert on_cluster.table["stable"].all() and "given client" in on_cluster.engine


def test_a_killed_fit_campaign_resumes_with_the_rest_and_gives_the_rows_of_single_fits(archives, corrupt, client,
                                                                                       tmp_path, capsys):
    """The acceptance items in one flow: ``labstand campaign --do fit --workers 2`` is killed (-9) once a source
    is done; its LocalCluster's workers die with it; the re-run finishes only the rest (here on another
    cluster, through --scheduler); every row equals a single ``labstand fit``, the corrupt archive is a row
    with its error."""
    sources = [*map(str, archives), str(corrupt)]
    out = tmp_path / "fits.parquet"
    journal = out.with_name(out.name + ".journal.jsonl")
    proc = subprocess.Popen([*LABSTAND, "campaign", *sources, "--do", "fit", *CHEAP_FIT, "--workers", "2",
                             "--out", str(out), "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 300
        while not (journal.exists() and journal.stat().st_size) and proc.poll() is None:
            assert time.monotonic() < deadline, "no source finished in 300 s"
            time.sleep(0.02)
        workers = psutil.Process(proc.pid).children(recursive=True)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()
    _, alive = psutil.wait_procs(workers, timeout=20)
    assert not alive, f"worker processes outlived the killed campaign: {alive}"
    done_before = {json.loads(line)["source"] for line in journal.read_text().splitlines() if line.strip()}
    assert 1 <= len(done_before) < len(sources), "the kill was meant to land midway"

    doc = _json(capsys, ["campaign", *sources, "--do", "fit", *CHEAP_FIT, "--scheduler", client.scheduler.address,
                         "--out", str(out), "--json", "--quiet"])
    assert (doc["skipped"], doc["ran"]) == (len(done_before), len(sources) - len(done_before))
    assert (doc["ok_rows"], doc["failed_rows"]) == (3, 1) and not journal.exists()
    rows = {r["source"]: r for r in doc["rows"]}
    assert sorted(rows) == sorted(str(Path(s).resolve()) for s in sources)       # each source once
    bad = rows[str(corrupt.resolve())]
    assert bad["status"] == "failed" and bad["error_type"] == "DataFormatError" and "session.json" in bad["error"]
    for archive in archives:
        single = _json(capsys, ["fit", str(archive), *CHEAP_FIT, "--json"])
        row = rows[str(archive.resolve())]
        assert row["status"] == "ok" and row["block"] == single["block"]
        for name, p in single["parameters"].items():
            assert (row[name], row[f"{name}_std"], row[f"{name}_at_bound"]) == (p["value"], p["std"], p["at_bound"])
        assert json.loads(row["modes"]) == single["modes"]
        assert row["residual_rms"] == single["residual"]["rms"] and row["n_points"] == single["n_points"]
        assert row["n_skipped_points"] == len(single["skipped_points"]) == 0
        assert row["tension_N_low95"] < row["tension_N"] < row["tension_N_high95"]
    table = read_table(out)
    assert len(table) == 4 and table["worker"].nunique() >= 2                  # both runs wrote rows
    pd.testing.assert_frame_equal(_result(table), _result(frame(doc["rows"])), check_dtype=False)


def test_resume_retry_and_refusals(archives, corrupt, tmp_path, capsys):
    out = tmp_path / "ident.parquet"
    sources = [str(archives[0]), str(corrupt)]
    first = execute(sources, IdentifyTask(order=16), workers=1, out=out)
    assert len(first.ran) == 2 and first.failed == (str(corrupt.resolve()),)
    again = execute(sources, IdentifyTask(order=16), workers=1, out=out)
    assert again.ran == () and len(again.skipped) == 2
    pd.testing.assert_frame_equal(again.table, first.table)
    retry = execute(sources, IdentifyTask(order=16), workers=1, out=out, retry_failed=True)
    assert retry.ran == (str(corrupt.resolve()),)
    with pytest.raises(ConfigError, match="another analysis"):
        execute(sources, IdentifyTask(order=18), workers=1, out=out)
    with ResultStore(out, task="identify", options=options_text(IdentifyTask(order=16).options())):
        with pytest.raises(ConfigError, match="another campaign is writing"):
            execute(sources, IdentifyTask(order=16), workers=1, out=out)
    assert main(["campaign", str(archives[0]), "--do", "identify", "--free", "tension", "--workers", "1",
                 "--out", str(tmp_path / "x.csv")]) == 1
    assert "--free does not apply to --do identify" in capsys.readouterr().err


def test_a_cut_journal_line_loses_only_that_source(tmp_path):
    out = tmp_path / "t.csv"
    options = options_text({"a": 1})
    row = {"source": "/x/a", "block": "B", "task": "t", "task_options": options, "status": "ok", "value": 0.1}
    with ResultStore(out, task="t", options=options) as store:
        store.add("/x/a", [row])
        store._journal.append({"kind": "source_done", "source": "/x/b", "rows": [{**row, "source": "/x/b"}]})
    out.unlink()                                   # as if the kill came before any table was written
    journal = out.with_name(out.name + ".journal.jsonl")
    journal.write_text(json.dumps({"kind": "source_done", "source": "/x/a", "rows": [row]}) + "\n"
                       + '{"kind": "source_done", "source": "/x/b", "ro')
    with ResultStore(out, task="t", options=options) as store:
        assert store.finished() == {"/x/a"}
    assert read_table(out)["value"].tolist() == [0.1]


def test_csv_and_parquet_tables_hold_the_same_numbers(tmp_path):
    rng = np.random.default_rng(3)
    rows = [{"source": f"/s/{i}", "block": "T10p50N", "status": "ok", "error": "", "x": float(v),
             "flag": bool(v > 0), "n": i, "note": "a,b \"quoted\""} for i, v in enumerate(rng.normal(size=50) * 1e-7)]
    rows.append({"source": "/s/bad", "block": "", "status": "failed", "error": "DataFormatError: x", "x": math.nan})
    df = frame(rows)
    for name in ("t.csv", "t.parquet"):
        write_table(tmp_path / name, df)
        back = read_table(tmp_path / name)
        assert back["x"].iloc[:50].tolist() == df["x"].iloc[:50].tolist()     # bit for bit
        assert math.isnan(back["x"].iloc[50]) and back["error"].iloc[50] == "DataFormatError: x"
        assert back["note"].iloc[0] == 'a,b "quoted"' and back["block"].iloc[50] == ""
        assert [bool(v) for v in back["flag"].iloc[:50]] == [bool(v) for v in df["flag"].iloc[:50]]


def test_sources_expand_globs_and_folders_once_each(archives, corrupt, tmp_path):
    folder = archives[0].parent
    (folder / "extra.uff").write_text("")
    records = tmp_path / "records"
    records.mkdir()
    np.save(records / "r1.npy", np.zeros((3, 8)))
    try:
        found = expand_sources([folder, str(folder / "sim_00*"), corrupt, records])
    finally:
        (folder / "extra.uff").unlink()
    assert found == [(folder / "extra.uff").resolve(), *(a.resolve() for a in archives), corrupt.resolve(),
                     records.resolve()]
    with pytest.raises(ConfigError, match="no such file"):
        expand_sources([tmp_path / "nothing"])
    with pytest.raises(ConfigError, match="matches nothing"):
        expand_sources([str(tmp_path / "nothing*")])
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ConfigError, match="holds no archive"):
        expand_sources([empty])


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_an_unreadable_time_file_is_a_failed_row_and_a_progress_line_is_drawn(tmp_path, monkeypatch):
    bad = tmp_path / "bad.npy"
    np.save(bad, np.zeros(4))
    terminal = _Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    df = run([bad], ReprocessTask(), workers=1, progress=True)
    assert df["status"].tolist() == ["failed"] and df["error_type"][0] == "DataFormatError" and "bad.npy" in df["error"][0]
    drawn = terminal.getvalue()
    assert "campaign" in drawn and "/1" in drawn and "source" in drawn     # tqdm redraws by time: drawn, not how far
    quiet = _Terminal()
    monkeypatch.setattr(sys, "stderr", quiet)
    run([bad], ReprocessTask(), workers=1)                  # the API draws nothing unless asked
    assert quiet.getvalue() == ""


def test_a_damaged_point_file_is_left_out_and_named_in_an_ok_row(archives, tmp_path):
    """As ``labstand fit`` does since the archive checks every point file's SHA-256: the fit runs on the
    other points and the row says which point (1-based) it left out."""
    damaged = tmp_path / "damaged_point"
    shutil.copytree(archives[1], damaged)
    point = sorted(damaged.glob("blocks/*/point_002.h5"))[0]
    point.write_bytes(point.read_bytes()[:4000])
    row = run([damaged], FitTask(free="tension", bootstrap=0, n_elements=32), workers=1).iloc[0]
    assert row["status"] == "ok" and row["n_points"] == 5
    assert (row["n_skipped_points"], json.loads(row["skipped_points"])) == (1, [3])


def test_the_fit_options_of_labstand_fit_reach_every_source_of_a_fit_campaign(archives, tmp_path, capsys):
    """--exclude-points, --tension-model, --loss, --loss-scale, --no-identifiability and --jacobian: the same
    grammar as ``labstand fit``, and a campaign row equals the single fit run with them."""
    given = ["--exclude-points", "2", "--tension-model", "block", "--loss", "soft_l1", "--loss-scale", "2.5",
             "--no-identifiability", "--jacobian", "analytic", "--no-chain-response", "--bootstrap-points-only"]
    doc = _json(capsys, ["campaign", str(archives[2]), "--do", "fit", *CHEAP_FIT, *given, "--workers", "1",
                         "--out", str(tmp_path / "fits.csv"), "--json", "--quiet"])
    single = _json(capsys, ["fit", str(archives[2]), *CHEAP_FIT, *given, "--json"])
    (row,) = doc["rows"]
    assert row["status"] == "ok" and row["n_points"] == single["n_points"] == 5       # 6 points, point 2 left out
    assert row["tension_N"] == single["parameters"]["tension_N"]["value"]
    assert row["residual_rms"] == single["residual"]["rms"] and json.loads(row["modes"]) == single["modes"]
    assert {k: doc["options"][k] for k in ("exclude_points", "tension_model", "loss", "loss_scale",
                                           "identifiability", "jacobian", "chain_response", "resample_bursts")} == \
        {"exclude_points": [2], "tension_model": "block", "loss": "soft_l1", "loss_scale": 2.5,
         "identifiability": False, "jacobian": "analytic", "chain_response": False, "resample_bursts": False}
    plain = run([archives[2]], FitTask(free="tension", bootstrap=0, n_elements=32), workers=1).iloc[0]
    assert plain["n_points"] == 6 and plain["residual_rms"] != row["residual_rms"]   # the options did something


def test_fit_campaign_options_keep_labstand_fits_grammar_and_defaults(archives, tmp_path, capsys):
    import inspect

    from labstand.cli.fit import FRF_FIT_DEFAULTS
    from labstand.fit.archive_fit import fit_archive
    from labstand.fit.update import fit_frfs

    library = {**{k: p.default for k, p in inspect.signature(fit_frfs).parameters.items()},
               **{k: p.default for k, p in inspect.signature(fit_archive).parameters.items()}}
    cli = {**FRF_FIT_DEFAULTS, "identifiability": not FRF_FIT_DEFAULTS["no_identifiability"],
           "chain_response": not FRF_FIT_DEFAULTS["no_chain_response"],
           "resample_bursts": not FRF_FIT_DEFAULTS["bootstrap_points_only"]}
    task = FitTask().options()
    for key in ("exclude_points", "tension_model", "loss", "loss_scale", "bootstrap", "identifiability", "jacobian",
                "chain_response", "resample_bursts"):
        assert cli[key] == library[key], key
        if key != "bootstrap":                                     # the task's None: the fit's own default
            assert task[key] == (list(library[key]) if isinstance(library[key], tuple) else library[key]), key
    out = str(tmp_path / "x.csv")
    for bad in (["--exclude-points", "0"], ["--exclude-points", "2.5"], ["--loss", "l2"], ["--tension-model", "x"]):
        for argv in (["fit", str(archives[0]), *bad], ["campaign", str(archives[0]), "--do", "fit", *bad, "--out", out]):
            capsys.readouterr()
            assert main(argv) == 2, argv
            assert f"argument {bad[0]}" in capsys.readouterr().err
    assert main(["campaign", str(archives[0]), "--do", "identify", "--loss", "linear", "--workers", "1",
                 "--out", out]) == 1
    assert "--loss does not apply to --do identify" in capsys.readouterr().err
    assert main(["campaign", str(archives[0]), "--do", "fit", "--loss-scale", "-1", "--workers", "1",
                 "--out", out]) == 1
    assert "loss_scale" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="1-based point numbers"):
        FitTask(exclude_points=(0, 3))
