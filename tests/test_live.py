"""Watching a scan: the run's documents and callbacks, RunControl (pause, stop, re-tension), the live page
(written atomically, read in headless Chromium while the scan is paused and after it), the loopback
server, the notebook view and the example script."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import urllib.error
import urllib.request
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from labstand.archive import SessionArchive
from labstand.cli import main
from labstand.live import LivePage, serve_live
from labstand.live.page import LiveFigures, live_page_path, render_page, write_page
from labstand.live.state import LiveState
from labstand.scan import RunControl, load_session, make_session, run_session

ROOT = Path(__file__).resolve().parents[1]
DRY_RUN = ROOT / "sessions" / "dry_run.toml"
CHROMIUM = Path("/usr/bin/chromium")
BLOCK = "T10p50N"
needs_chromium = pytest.mark.skipif(not CHROMIUM.exists(), reason=f"{CHROMIUM} not installed")


def small_session(points: int = 6, averages: int = 2, seed: int = 7):
    """The dry run's plan on the simulated rig, with fewer points and bursts."""
    session = load_session(DRY_RUN)
    plan = session.plan
    plan = replace(plan, x_m=plan.x_m[:points], acquisition=replace(plan.acquisition, averages=averages))
    return make_session(plan, session.rig_path, name="live_test", seed=seed)


class Recorder:
    """A subscriber keeping every document."""

    def __init__(self) -> None:
        self.docs: list[dict] = []

    def on_start(self, doc):
        self.docs.append(doc)

    on_block = on_attempt = on_point = on_end = on_start

    def kinds(self) -> list[str]:
        return [d["kind"] for d in self.docs]


# --------------------------------------------------------------------------------------- documents & control

@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    recorder = Recorder()
    out = tmp_path_factory.mktemp("docs") / "run"
    result = run_session(small_session(points=4), out=out, subscribers=[recorder], progress=False)
    return recorder, result


def test_documents_come_in_order_with_one_based_numbers_and_read_only_arrays(recorded):
    recorder, result = recorded
    kinds = recorder.kinds()
    assert kinds[0] == "start" and kinds[1] == "block" and kinds[-2] == "block" and kinds[-1] == "end"
    assert kinds.count("point") == 4 and kinds.count("attempt") >= 4
    start, end = recorder.docs[0], recorder.docs[-1]
    assert start["archive"] == str(result.archive) and start["points_total"] == 4 and start["simulated"] is True
    assert end["status"] == "complete" and end["measured"] == 4 and len(end["points"]) == 4
    points = [d for d in recorder.docs if d["kind"] == "point"]
    archive = SessionArchive.open(result.archive)
    for i, doc in enumerate(points):
        assert doc["point_index"] == i and doc["point_number"] == i + 1 and doc["points_done"] == i + 1
        stored = archive.point(BLOCK, i)
        assert doc["status"] == stored.status and doc["attempts"] == len(stored.attempts)
        np.testing.assert_array_equal(doc["H1"], stored.frf.H1)
        assert not doc["H1"].flags.writeable
        assert Path(doc["file"]).is_file()
    attempts = [d for d in recorder.docs if d["kind"] == "attempt"]
    assert [a["attempt_number"] for a in attempts if a["point_index"] == 0][0] == 1
    assert all(a["max_attempts"] == 3 for a in attempts)
    blocks = [d for d in recorder.docs if d["kind"] == "block"]
    assert [b["phase"] for b in blocks] == ["start", "end"] and blocks[0]["points_todo"] == [1, 2, 3, 4]


def test_a_raising_callback_is_detached_and_the_archive_is_complete(tmp_path, caplog):
    calls = {"bad": 0, "mutating": 0, "good": 0}

    def bad(doc):
        calls["bad"] += 1
        if calls["bad"] == 2:
            raise RuntimeError("plotting bug")

    def mutating(doc):  # an in-place change of the data being archived must be refused
        calls["mutating"] += 1
        doc["H1"] *= 2.0

    def good(doc):
        calls["good"] += 1

    class Broken(Recorder):
        def on_attempt(self, doc):
            raise KeyError("no such field")

    broken = Broken()
    out = tmp_path / "run"
    result = run_session(small_session(points=4), out=out, on_attempt=bad, on_point=mutating, on_end=good,
                         subscribers=[broken], progress=False)
    assert result.status == "complete" and result.measured == 4
    assert calls["bad"] == 2 and calls["mutating"] == 1 and calls["good"] == 1
    assert broken.kinds() == ["start", "block"]  # the whole subscriber went at its first raise
    archive = SessionArchive.open(out)
    assert archive.is_complete() and archive.status == "complete"
    notes = [e for e in archive.events() if e["kind"] == "note" and e.get("what") == "callback detached"]
    assert sorted((n["document"], n["error"].split(":")[0]) for n in notes) == [
        ("attempt", "KeyError"), ("attempt", "RuntimeError"), ("point", "ValueError")]
    assert "detached for the rest of the run" in caplog.text
    # the refused in-place change left the archived FRF alone: it matches a fresh reprocessing of the bursts
    from labstand.scan.reprocess import reprocess
    _, frfs = reprocess(out)
    np.testing.assert_allclose(frfs[0].estimate.H1[0], archive.point(BLOCK, 0).frf.H1, rtol=1e-9)


def test_stop_pause_and_retension_act_at_point_boundaries(tmp_path, capsys):
    control = RunControl()
    resumed = threading.Event()

    def on_point(doc):
        if doc["point_number"] == 1:
            control.retension()
            control.pause()
            # another thread resumes once the run is held (the scan thread waits, Ctrl-C still works)
            threading.Thread(target=lambda: (control.wait_until_holding(60), resumed.set(), control.resume()),
                             daemon=True).start()
        if doc["point_number"] == 3:
            control.stop("enough for this test")

    recorder = Recorder()
    out = tmp_path / "run"
    result = run_session(small_session(points=6), out=out, control=control, on_point=on_point,
                         subscribers=[recorder], progress=False)
    assert resumed.is_set()
    assert result.status == "stopped" and result.measured == 3 and len(result.points) == 3
    assert recorder.docs[-1]["status"] == "stopped" and recorder.docs[-1]["message"] == "enough for this test"
    assert "retensioned" in [d.get("phase") for d in recorder.docs if d["kind"] == "block"]
    archive = SessionArchive.open(out)
    events = archive.events()
    whats = [e.get("what") for e in events if e["kind"] == "note"]
    assert whats == ["paused", "resumed", "retensioned"]
    assert [e for e in events if e["kind"] == "interruption"][0]["cause"] == "stopped"
    assert archive.status == "interrupted" and sorted(archive.completed_points(BLOCK)) == [0, 1, 2]
    # a stopped run resumes like an interrupted one; --live shows the earlier run's points too
    assert main(["run", "--resume", str(out), "--live", "--no-report", "--json", "--quiet"]) == 0
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    assert doc["status"] == "complete" and doc["measured"] == 3 and "live view: file://" in captured.err
    assert doc["live"] == str(live_page_path(out))
    page = live_page_path(out).read_text(encoding="utf-8")
    for number, point in enumerate(doc["points"], start=1):
        assert f'data-point="{number}" data-status="{point["status"]}"' in page
    assert 'id="frf-T10p50N-point-1"' in page and 'data-final="yes"' in page and "live-reload" not in page


# --------------------------------------------------------------------------------------- the live page

def _probe(page: Path, tmp_path: Path, script: str) -> dict:
    """Load a copy of ``page`` in headless Chromium with ``script`` (which sets window.result); return it."""
    probe = (f"<script>window.addEventListener('load', () => {{ let result = {{}}; {script}; "
             f"document.body.setAttribute('data-probe', JSON.stringify(result)); }});</script>")
    copy = tmp_path / f"probe_{len(list(tmp_path.glob('probe_*')))}.html"
    copy.write_text(page.read_text(encoding="utf-8").replace("</body>", probe + "</body>"), encoding="utf-8")
    cmd = [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={tmp_path / 'chromium-profile'}", "--virtual-time-budget=1000", "--dump-dom",
           copy.as_uri()]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    marker = done.stdout.split("data-probe=\"", 1)
    assert len(marker) == 2, f"probe did not run; stderr: {done.stderr[-2000:]}"
    import html
    return json.loads(html.unescape(marker[1].split('"', 1)[0]))


_READ_PAGE = """
const fig = document.querySelector('#frf-T10p50N-point-5');
const lines = fig ? [...fig.querySelectorAll('polyline')] : [];
result.point5_figure = !!fig;
result.point5_polyline_points = lines.reduce((n, l) => n + l.points.numberOfItems, 0);
result.point5_width_px = fig ? fig.querySelector('svg').getBoundingClientRect().width : 0;
result.statuses = Object.fromEntries([...document.querySelectorAll('#points-T10p50N tr[data-point]')]
    .map(r => [r.dataset.point, r.dataset.status]));
const last = document.querySelector('#last-frf');
result.last_point = last ? last.dataset.point : null;
result.final = document.body.dataset.final;
result.reloads = !!document.querySelector('#live-reload');
result.report_link = !!document.querySelector('#report-link');
"""


@needs_chromium
def test_live_page_in_chromium_while_paused_after_point_5_and_after_the_end(tmp_path):
    control = RunControl()
    out = tmp_path / "run"

    def pause_after_point_5(doc):
        if doc["point_number"] == 5:
            control.pause()

    outcome: dict = {}
    live = LivePage()
    thread = threading.Thread(target=lambda: outcome.update(result=run_session(
        small_session(points=6), out=out, subscribers=[live], on_point=pause_after_point_5, control=control,
        progress=False)), daemon=True)
    thread.start()
    try:
        assert control.wait_until_holding(timeout_s=300), "the run never paused"
        page = live.sync(timeout_s=300)
        assert page == live_page_path(out) and page.is_file()
        seen = _probe(page, tmp_path, _READ_PAGE)
        archive_now = {int(s["point_index"]) + 1: s["status"] for s in SessionArchive.open(out).point_summaries(BLOCK)}
        assert sorted(archive_now) == [1, 2, 3, 4, 5]
        assert seen["point5_figure"] and seen["point5_polyline_points"] > 100 and seen["point5_width_px"] > 100
        assert {int(k): v for k, v in seen["statuses"].items() if int(k) <= 5} == archive_now
        assert seen["statuses"]["6"] == "pending"
        assert seen["last_point"] == "5" and seen["final"] == "no" and seen["reloads"]
    finally:
        control.resume()
        thread.join(timeout=300)
    assert outcome["result"].status == "complete"
    report = tmp_path / "report" / "index.html"  # stands for the session report the CLI links at the end
    report.parent.mkdir()
    report.write_text("<html><body>report</body></html>")
    assert live.close(report=report) == live_page_path(out)
    seen = _probe(live_page_path(out), tmp_path, _READ_PAGE)
    final = {int(s["point_index"]) + 1: s["status"] for s in SessionArchive.open(out).point_summaries(BLOCK)}
    assert {int(k): v for k, v in seen["statuses"].items()} == final and len(final) == 6
    assert seen["point5_figure"] and seen["point5_polyline_points"] > 100
    assert seen["last_point"] == "6" and seen["final"] == "yes" and not seen["reloads"] and seen["report_link"]
    assert live.errors == []


def _state_with_points(n_points: int) -> LiveState:
    """A LiveState fed with synthetic documents (a resonance at 73 Hz), for page tests without a scan."""
    f = np.arange(0, 400.25, 0.25)
    H = 0.02 / (1 - (f / 73.0) ** 2 + 0.04j * f / 73.0) * 2j * np.pi * f / 500
    state = LiveState()
    x_m = [0.0104 * (i + 1) for i in range(8)]
    state.apply({"kind": "start", "time_utc": "2026-01-01T00:00:00+00:00", "archive": "/nonexistent", "x_m": x_m,
                 "tensions_N": [10.5], "blocks": [BLOCK], "band_Hz": [50.0, 320.0], "f_stop_Hz": 325.0,
                 "session_config": {}, "rig_config": {}, "points_done": 0, "points_total": 8, "eta_s": None})
    for i in range(n_points):
        common = {"block": BLOCK, "point_index": i, "point_number": i + 1, "x_m": x_m[i], "f_Hz": f, "H1": H,
                  "coherence": np.full(f.size, 0.95), "reference": "amplifier_input_V", "min_coherence": 0.9,
                  "tension_before_N": 10.5, "tension_after_N": 10.51, "points_done": i + 1, "points_total": 8,
                  "eta_s": 10.0, "time_utc": f"2026-01-01T00:00:{i + 1:02d}+00:00"}
        state.apply({"kind": "attempt", **common, "attempt_number": 1, "max_attempts": 3, "passed": True,
                     "reason": "", "started_utc": common["time_utc"], "finished_utc": common["time_utc"]})
        state.apply({"kind": "point", **common, "status": "ok", "reason": "", "attempts": 1})
    return state


def test_the_live_page_is_replaced_atomically(tmp_path, monkeypatch):
    path = tmp_path / "live" / "index.html"
    versions = [render_page(_state_with_points(n), LiveFigures()) for n in (1, 4, 8)]
    assert len({len(v) for v in versions}) == 3
    write_page(path, versions[0])
    stop = threading.Event()
    seen: set[int] = set()
    torn: list[int] = []

    def reader():
        while not stop.is_set():
            text = path.read_text(encoding="utf-8")
            if text in versions:
                seen.add(versions.index(text))
            else:
                torn.append(len(text))

    thread = threading.Thread(target=reader)
    thread.start()
    for k in range(60):
        write_page(path, versions[k % 3])
    stop.set()
    thread.join()
    assert torn == [] and len(seen) >= 2
    # a writer that fails half-way leaves the previous page, and no temporary file
    import labstand.archive.atomic as atomic

    def failing_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(atomic.os, "replace", failing_replace)
    with pytest.raises(OSError, match="disk full"):
        write_page(path, versions[2])
    assert path.read_text(encoding="utf-8") == versions[(60 - 1) % 3]
    assert [p.name for p in path.parent.iterdir()] == ["index.html"]


def test_the_page_shows_status_reason_eta_and_model(tmp_path):
    state = _state_with_points(3)
    state.apply({"kind": "attempt", "block": BLOCK, "point_index": 3, "point_number": 4, "x_m": 0.0416,
                 "attempt_number": 2, "max_attempts": 3, "passed": False, "reason": "min coherence 0.41 < 0.7",
                 "f_Hz": None, "H1": None, "coherence": None, "time_utc": "2026-01-01T00:00:09+00:00",
                 "points_done": 3, "points_total": 8, "eta_s": 75.0})
    text = render_page(state, LiveFigures())
    assert 'data-point="4" data-status="measuring"' in text and "min coherence 0.41 &lt; 0.7" in text
    assert 'data-point="8" data-status="pending"' in text and "ETA 0:01:15" in text
    assert "nominal FE model at T = 10.5" not in text  # the last attempt had no FRF: no model figure
    state = _state_with_points(3)
    text = render_page(state, LiveFigures())
    assert "nominal FE model at T = 10.50 N" in text and 'id="modes-T10p50N"' in text


def test_the_measuring_process_loads_no_drawing_library_for_the_live_page():
    code = ("import sys, labstand.live; from labstand.live import LivePage; "
            "print(sorted(m for m in ('numpy', 'matplotlib') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.stdout.strip() == "[]", done.stderr


# --------------------------------------------------------------------------------------- --live-serve

def _non_loopback_ipv4() -> str | None:
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect(("192.0.2.1", 9))  # no packet is sent: this only picks the outgoing interface
            address = s.getsockname()[0]
    except OSError:
        return None
    return None if address.startswith("127.") else address


def test_live_serve_binds_to_loopback_only_and_serves_only_the_live_page_and_report(tmp_path):
    archive = tmp_path / "arch"
    write_page(live_page_path(archive), "<!DOCTYPE html><html><body>live</body></html>\n")
    (archive / "session.json").write_text("{}")
    (archive / "report").mkdir()
    with serve_live(None, 0) as server:  # bound before the archive exists, as labstand run does
        host, port = server.address
        assert host == "127.0.0.1" and server.url == f"http://127.0.0.1:{port}/live/index.html"
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(server.url, timeout=10)
        assert err.value.code == 503
        server.serve(archive)
        with urllib.request.urlopen(server.url, timeout=10) as answer:
            assert b"live" in answer.read() and answer.headers["Cache-Control"] == "no-store"
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as answer:
            assert answer.url.endswith("/live/index.html")
        for path in ("/session.json", "/live/../session.json", "/live/%2e%2e/session.json", "/report/", "/live/"):
            with pytest.raises(urllib.error.HTTPError) as err:
                urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=10)
            assert err.value.code == 404, path
        other = _non_loopback_ipv4()
        if other is not None:  # the same port on this machine's network address is closed
            with pytest.raises(OSError):
                socket.create_connection((other, port), timeout=2).close()


def test_live_serve_port_errors(tmp_path, capsys):
    assert main(["run", str(DRY_RUN), "--live-serve", "70000"]) == 2
    assert "out of range" in capsys.readouterr().err
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        # a busy port stops the command before the rig opens: one line, no archive, no traceback
        assert main(["run", str(DRY_RUN), "--out", str(tmp_path / "never"), "--live-serve", str(port)]) == 1
        err = capsys.readouterr().err
        assert f"cannot serve the live page on 127.0.0.1:{port}" in err and "Traceback" not in err
        assert not (tmp_path / "never").exists()


# --------------------------------------------------------------------------------------- CLI, notebook, example

def test_notebook_view_draws_from_the_documents_and_its_buttons_steer(recorded, monkeypatch):
    widgets = pytest.importorskip("ipywidgets")
    import labstand.scan
    from labstand.live import notebook_view

    recorder, result = recorded
    view = notebook_view(display=False, min_interval_s=1e6)  # attempts never redraw; points and the end do
    view._widgets = view._make_widgets(widgets)

    def replay(session, *, subscribers, control, **kwargs):  # the run, as its documents
        assert control is view.control and kwargs["progress"] is False
        for doc in recorder.docs:
            for subscriber in subscribers:
                getattr(subscriber, "on_" + doc["kind"])(doc)
        return result

    monkeypatch.setattr(labstand.scan, "run_session", replay)
    assert view.start("a session").result(timeout=60) is result
    assert view.flush(timeout_s=300)
    # the callbacks never waited for a picture: documents that came while one was drawn were drawn together
    assert 1 <= view.draws <= len(recorder.docs)
    assert len(view.line_measured.get_xdata()) > 100
    assert len(view._overlay) == sum(p.status != "failed" for p in result.points)
    assert view._widgets["image"].value[:8] == b"\x89PNG\r\n\x1a\n" and view.png()[:4] == b"\x89PNG"
    assert "scan complete" in view._widgets["status"].value
    view._widgets["buttons"]["Pause"].click()
    assert view.control.paused
    view._widgets["buttons"]["Re-tension"].click()
    assert view.control.take_retension()
    view._widgets["buttons"]["Stop"].click()
    assert view.control.stop_reason == "stopped from the notebook" and not view.control.paused


def test_the_example_script_runs_with_its_callbacks(tmp_path, capsys):
    sys.path.insert(0, str(ROOT / "sessions"))
    try:
        import watch_live
    finally:
        sys.path.remove(str(ROOT / "sessions"))
    out = tmp_path / "run"
    assert watch_live.main(["--points", "3", "--averages", "2", "--out", str(out), "--no-page"]) == 0
    text = capsys.readouterr().out
    assert "point  3 of T10p50N" in text and "scan complete" in text
    assert (out / "live" / "notebook_view.png").stat().st_size > 1000
    # its reactions: a drifting tension is re-tensioned, two failed points in a row stop the scan
    control = RunControl()
    hooks = watch_live.reacting_callbacks(control, tolerance_N=0.3, out=open(os.devnull, "w"))
    base = {"block": BLOCK, "x_m": 0.01, "min_coherence": 0.1, "points_done": 1, "points_total": 4, "eta_s": 1.0,
            "tension_nominal_N": 10.5}
    hooks["on_point"]({**base, "point_number": 1, "status": "failed", "tension_after_N": 10.7})
    assert control.take_retension() and control.stop_reason is None
    hooks["on_point"]({**base, "point_number": 2, "status": "failed", "tension_after_N": 10.5})
    assert not control.take_retension() and "2 failed points in a row" in control.stop_reason


def test_svg_lines_keep_every_pixel_columns_extremes_with_fewer_points():
    from labstand.svgchart import _envelope

    rng = np.random.default_rng(3)
    px = np.linspace(10.0, 610.0, 16001)          # a 16 k-line FRF across a 600-pixel panel
    py = rng.normal(size=px.size).cumsum()
    keep = _envelope(px, py)
    assert keep.size < 4 * 602 and keep[0] == 0 and keep[-1] == px.size - 1 and np.all(np.diff(keep) > 0)
    column = np.floor(px).astype(int)
    for c in np.unique(column):
        inside, kept = column == c, keep[column[keep] == c]
        assert py[kept].min() == py[inside].min() and py[kept].max() == py[inside].max()
    few = np.linspace(0.0, 100.0, 50)
    assert np.array_equal(_envelope(few, few), np.arange(50))     # a line with few points is left alone
    # a smooth line keeps one point per pixel column it crosses within a pixel, and stays within a pixel
    smooth = 200.0 + 40.0 * np.sin(px / 100.0)
    keep = _envelope(px, smooth)
    assert keep.size < 1.3 * 602 and keep[-1] == px.size - 1
    assert np.max(np.abs(np.interp(px, px[keep], smooth[keep]) - smooth)) < 1.0


def test_svg_integer_text_is_what_str_writes():
    from labstand.svgchart import int_text

    rng = np.random.default_rng(5)
    values = np.r_[0, -1, 9, 10, -10, 10000, -10001, 99999999, -99999999, rng.integers(-10 ** 8 + 1, 10 ** 8, 2000)]
    assert int_text(values) == " ".join(map(str, values.tolist()))
    assert int_text(np.array([10 ** 9, -3])) == "1000000000 -3" and int_text(np.array([], dtype=int)) == ""
