"""The session report builds from a small archive and from reprocessed external data; every image exists;
the page renders in headless Chromium with no broken image."""

from __future__ import annotations

import base64
import datetime as _dt
import html.parser
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from labstand.archive import ArchivePlan, Attempt, BurstData, FrfData, PointRecord, SessionArchive, block_name
from labstand.cli import main
from labstand.model import StripDesign, StripModel
from labstand.report import build_frf_report, build_report, optional

IMPACT = Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "impact_hammer"
CHROMIUM = Path("/usr/bin/chromium")
MONITOR_RATIO = 0.01
X_M = tuple(np.round(np.linspace(0.012, 0.206, 10), 4)) + (0.084,)
TENSIONS_N = (8.8, 10.5)
F_HZ = np.arange(0.0, 400.0 + 1e-9, 0.5)


class _Figures(html.parser.HTMLParser):
    """The page's figures (name, kind 'svg'/'png', what is drawn in them) and any external reference."""

    MARKS = ("polyline", "path", "rect", "circle", "line", "text")

    def __init__(self) -> None:
        super().__init__()
        self.figures: list[dict] = []
        self.links: list[str] = []
        self._open = False

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "figure":
            self.figures.append({"name": attrs.get("data-name", ""), "kind": None, "src": "", "marks": {}, "ids": []})
            self._open = True
        elif self._open and tag in ("svg", "img") and self.figures[-1]["kind"] is None:
            self.figures[-1]["kind"] = tag if tag == "svg" else "png"
            self.figures[-1]["src"] = attrs.get("src", "")
        elif self._open and tag in self.MARKS:
            marks = self.figures[-1]["marks"]
            marks[tag] = marks.get(tag, 0) + 1
        if self._open and attrs.get("id"):
            self.figures[-1]["ids"].append(attrs["id"])
        for key in ("href", "src"):
            if tag != "img" and attrs.get(key):
                self.links.append(attrs[key])
            if tag == "img" and key == "src" and not attrs.get(key, "").startswith("data:"):
                self.links.append(attrs.get(key, ""))

    def handle_startendtag(self, tag, attrs):
        self.handle_starttag(tag, attrs)

    def handle_endtag(self, tag):
        if tag == "figure":
            self._open = False

    @property
    def names(self) -> list[str]:
        return [f["name"] for f in self.figures]


def _figures(page: Path) -> _Figures:
    parser = _Figures()
    parser.feed(page.read_text(encoding="utf-8"))
    return parser


def _check_figure(figure: dict) -> None:
    """An inline SVG with data drawn in it (lines or markers, axes, text), or an embedded PNG."""
    if figure["kind"] == "png":
        assert figure["src"].startswith("data:image/png;base64,"), figure["src"][:40]
        data = base64.b64decode(figure["src"].split(",", 1)[1])
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 1000
        return
    assert figure["kind"] == "svg", figure
    marks = figure["marks"]
    assert marks.get("polyline", 0) + marks.get("path", 0) + marks.get("rect", 0) >= 2, (figure["name"], marks)
    assert marks.get("text", 0) >= 3, (figure["name"], marks)  # title, axis labels, ticks


def _check_figures(page: Path, at_least: int = 1) -> _Figures:
    found = _figures(page)
    assert len(found.figures) >= at_least, found.names
    for figure in found.figures:
        _check_figure(figure)
    ids = [i for f in found.figures for i in f["ids"]]
    assert len(ids) == len(set(ids)), "two figures share an element id"
    return found


def _attempt(frf: FrfData | None, t0: _dt.datetime, tension_N: float, passed: bool, reason: str = "",
             min_coherence: float = 0.99) -> Attempt:
    bursts = BurstData(fs_Hz=2000.0, drive_command_V=np.zeros((1, 16)), drive_monitor_V=np.zeros((1, 16)),
                       velocity_m_s=np.zeros((1, 16)))
    return Attempt(bursts=bursts, frf=frf, passed=passed, reason=reason, min_coherence=min_coherence,
                   tension_before_N=tension_N, tension_after_N=tension_N + 0.01, vibrometer_range_m_s_per_V=0.005,
                   started_utc=t0, finished_utc=t0 + _dt.timedelta(seconds=20),
                   quality={"clipped": False, "monitor_error_rel": 0.002})


def make_archive(directory: Path, *, seed: int = 3, tensions_N=TENSIONS_N, skip_block: str | None = None,
                 amplifier_input_point: int | None = None) -> Path:
    """An archive whose FRFs are the FE model's (velocity per monitor volt) with a little noise;
    in the 10.5 N block point 2 needed a retry and point 5 failed. ``amplifier_input_point``: that
    point's FRF is per amplifier-input volt instead (a block mixing references)."""
    rng = np.random.default_rng(seed)
    plan = ArchivePlan(x_m=X_M, tensions_N=tensions_N, details={"averages": 1})
    rig = {"amplifier": {"gain": 50.0, "monitor_ratio": MONITOR_RATIO}}
    with SessionArchive.create(directory, session_config={"note": "report test"}, rig_config=rig, seed=seed,
                               simulated=True, identities={"vibrometer": "sim OFV-3001", "amplifier": "sim Trek"},
                               plan=plan) as archive:
        t0 = _dt.datetime.now(_dt.timezone.utc)
        for tension in tensions_N:
            block = block_name(tension)
            if block == skip_block:
                continue
            archive.record_event("block_start", block=block, tension_N=tension)
            model = StripModel(StripDesign().with_tension(tension), 48)
            H = model.frf(np.array(X_M), F_HZ, drive="pzt") / MONITOR_RATIO
            H[:, 0] = 0.0
            for i, x in enumerate(X_M):
                noise = 1 + 0.01 * (rng.standard_normal(F_HZ.size) + 1j * rng.standard_normal(F_HZ.size))
                coh = np.clip(0.995 - 0.02 * rng.random(F_HZ.size), 0, 1)
                frf = FrfData(f_Hz=F_HZ, H1=H[i] * noise, H2=H[i] * noise, coherence=coh)
                if i == amplifier_input_point:
                    per_input = H[i] * noise * MONITOR_RATIO * 50.0
                    frf = FrfData(f_Hz=F_HZ, H1=per_input, H2=per_input, coherence=coh,
                                  reference="amplifier_input_V")
                t_point = t0 + _dt.timedelta(minutes=len(archive.completed_points(block)) + 30 * tensions_N.index(tension))
                tension_read = tension + 0.05 * rng.standard_normal()
                if tension == 10.5 and i == 2:
                    attempts = [_attempt(frf, t_point, tension_read, False, "min coherence 0.71 < 0.90", 0.71),
                                _attempt(frf, t_point, tension_read, True)]
                    status, reason = "retried", ""
                elif tension == 10.5 and i == 5:
                    attempts = [_attempt(None, t_point, tension_read, False, "vibrometer overrange", float("nan"))]
                    status, reason = "failed", "vibrometer overrange on every burst"
                else:
                    attempts = [_attempt(frf, t_point, tension_read, True)]
                    status, reason = "ok", ""
                archive.write_point(PointRecord(block=block, tension_nominal_N=tension, point_index=i, x_m=float(x),
                                                status=status, reason=reason, attempts=attempts))
    return directory


@pytest.fixture(scope="module")
def archive_dir(tmp_path_factory) -> Path:
    return make_archive(tmp_path_factory.mktemp("session") / "S1")


@pytest.fixture(scope="module")
def report(archive_dir, tmp_path_factory) -> Path:
    return build_report(archive_dir, tmp_path_factory.mktemp("report"), point_x_m=0.15)


def test_every_figure_is_inline_and_nothing_else_is_referenced(report):
    found = _check_figures(report, 14)  # 2 blocks x (FRF, 2 model, modes, MAC, quality) + sweep + tension + LQR
    assert all(f["kind"] == "svg" for f in found.figures)
    assert found.links == []  # no external stylesheet or script: the page is self-contained
    assert list(report.parent.iterdir()) == [report]  # one file that can be mailed


def test_page_content(report, archive_dir):
    text = report.read_text(encoding="utf-8")
    assert "SIMULATED" in text and "sim OFV-3001" in text and "report test" in text
    assert "x = 84.0 mm" in text and "x = 150.0 mm" in text
    assert "vibrometer overrange on every burst" in text
    assert "T10p50N: FE model updated to the measurement (labstand.fit)" in text and "actuator_scale" in text
    assert 'class="status-retried"' in text and 'class="status-failed"' in text
    assert "T10p50N: 9 ok, 1 retried, 1 failed" in text
    for name in ("T8p80N_frf_all.svg", "T10p50N_modes.svg", "T10p50N_mac.svg", "T10p50N_stabilization.svg",
                 "tension_sweep.svg",
                 "tension_history.svg", "T10p50N_quality.svg"):
        assert f'data-name="{name}"' in text
    # the modal-parameter table and the gate's own metric with its threshold
    assert "T10p50N: modal parameters" in text and "updated model f [Hz]" in text
    assert "gate coherence [1]" in text


def test_lqr_section_states_the_paper_comparison(report):
    text = report.read_text(encoding="utf-8")
    for name in ("lqr_uncontrolled.svg", "lqr_controlled.svg", "lqr_voltage.svg", "lqr_sensors.svg"):
        assert f'data-name="{name}"' in text
    assert "q1 = 100, q2 = 1, r = 0.01" in text and "κ = 3.04e-08 N·m/V" in text
    assert "The paper reports the strip damped out after 0.15 s with a 40 V peak" in text
    # Table 1's kappa: millivolts, nothing like the paper's 40 V
    peak_V = float(text.split("This design on this model:")[1].split(" V, with")[0].split("peak ")[-1])
    assert 0 < peak_V < 0.1


def _table_rows(text: str, block: str) -> list[list[str]]:
    rows = []
    for chunk in text.split("<tr>")[1:]:
        cells = [c.split("</td>")[0] for c in chunk.split("<td>")[1:]]
        if cells and cells[0] == block and len(cells) == 10:
            rows.append(cells)
    return rows


def test_table2_rows_recover_the_model_frequencies_and_shapes(report):
    text = report.read_text(encoding="utf-8")
    for tension in TENSIONS_N:
        rows = _table_rows(text, block_name(tension))
        assert [r[2] for r in rows] == ["1", "2", "3"]
        fe = StripModel(StripDesign().with_tension(tension), 128).modes(3).frequencies_Hz
        for row, f_fe in zip(rows, fe):
            assert abs(float(row[3]) - f_fe) <= 1.0  # 0.5 Hz lines, 48- vs 128-element model
            assert float(row[7]) > 0.98  # MAC of measured vs FE shape
            assert abs(float(row[6]) - float(row[3])) <= 1.0  # the updated model fits the measurement
    paper_88 = _table_rows(text, "T8p80N")
    assert [r[8] for r in paper_88] == ["68", "196", "258"]  # paper Table 2 at 8.8 N


def test_peak_picking_fallback_is_said_on_the_page(half_done_dir, tmp_path, monkeypatch):
    monkeypatch.setattr(optional, "identify", lambda *a, **k: (None, "modal identification unavailable: test"))
    page = build_report(half_done_dir, tmp_path, fit_model=False)
    text = page.read_text(encoding="utf-8")
    assert "modal identification unavailable: test; the measured shapes below are peak-picked" in text
    assert "quadrature component of the receptance" in text
    rows = _table_rows(text, "T10p50N")
    assert len(rows) == 3 and all(float(r[7]) > 0.98 for r in rows)
    assert all(r[6] == "—" for r in rows)  # no model updating asked for


@pytest.fixture(scope="module")
def half_done_dir(tmp_path_factory) -> Path:
    """Two blocks planned, the second never measured."""
    return make_archive(tmp_path_factory.mktemp("half") / "S2", tensions_N=(10.5, 12.0), skip_block="T12p00N")


def test_missing_parts_give_notes_not_errors(half_done_dir, tmp_path, monkeypatch):
    directory = tmp_path / "copy"
    shutil.copytree(half_done_dir, directory)
    # issue 11, finding 11: one damaged point file blocked the whole report; now it is skipped and named
    damaged = directory / "blocks" / "T10p50N" / "point_004.h5"
    data = bytearray(damaged.read_bytes())
    data[800] ^= 0xFF
    damaged.write_bytes(bytes(data))
    monkeypatch.setitem(sys.modules, "labstand.control.lqr", None)  # import now raises ImportError
    page = build_report(directory, tmp_path / "out", fit_model=False)
    text = page.read_text(encoding="utf-8")
    assert "Block T12p00N has no finished point yet" in text
    assert "No LQR figures: labstand.control.lqr is not importable" in text
    assert "Damaged point files, left out of every figure and table above: T10p50N point 5 (point_004.h5)" in text
    assert "T10p50N: 8 ok, 1 retried, 1 failed" in text
    _check_figures(page)


def test_a_block_mixing_frf_references_is_said_on_the_page(tmp_path):
    directory = make_archive(tmp_path / "mixed", tensions_N=(10.5,), amplifier_input_point=0)
    text = build_report(directory, tmp_path / "out", fit_model=False).read_text(encoding="utf-8")
    assert ("The FRFs of T10p50N are per volt of different records (amplifier_input_V, drive_monitor_V)"
            in text)
    clean = build_report(make_archive(tmp_path / "one", tensions_N=(10.5,)), tmp_path / "out1", fit_model=False)
    assert "per volt of different records" not in clean.read_text(encoding="utf-8")


def test_cli_report_json(half_done_dir, tmp_path, capsys):
    assert main(["report", str(half_done_dir), "--out", str(tmp_path / "r"), "--json", "--f-max", "300",
                 "--no-fit"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert Path(result["report"]) == tmp_path / "r" / "index.html"
    assert "T10p50N_frf_all.svg" in result["figures"]
    assert main(["report", str(tmp_path / "nothing")]) == 1
    assert "labstand session archive" in capsys.readouterr().err


@pytest.fixture(scope="module")
def impact_report(tmp_path_factory) -> Path:
    if not IMPACT.is_dir():
        pytest.skip(f"real data not present at {IMPACT}")
    from labstand.io import read_npy_records
    from labstand.signals import reprocess_time_data

    data = read_npy_records(IMPACT, drive_unit="N", response_units=("m/s^2",))
    estimate = reprocess_time_data(data)
    return build_frf_report(estimate, tmp_path_factory.mktemp("impact"), "Impact hammer (pyFRF data), H1",
                            sources=sorted(IMPACT.glob("*.npy")), f_max_Hz=5000.0)


def test_external_data_report(impact_report):
    text = impact_report.read_text(encoding="utf-8")
    _check_figures(impact_report)
    # PROVENANCE.md documents peaks at 900, 2640, ... Hz on 1 Hz lines
    assert "<td>900.00</td>" in text and "<td>2640.00</td>" in text
    assert "measurements_1.npy" in text and "rectangular" in text


def _render_missing_figures(page: Path, tmp_path: Path) -> str:
    """Load a copy of the page in headless Chromium; return what the injected probe wrote: the number of
    figures and the names of those the browser drew nothing for (an image not loaded, an SVG with no
    size or nothing in it)."""
    probe = ("<script>window.addEventListener('load', () => { const figs = [...document.querySelectorAll('figure')];"
             "const bad = figs.filter(f => { const img = f.querySelector('img');"
             " if (img) return !img.complete || img.naturalWidth === 0;"
             " const s = f.querySelector('svg'); if (!s) return true; const r = s.getBoundingClientRect();"
             " const drawn = [...s.querySelectorAll('g[clip-path] > *')].filter(e => e.getBBox().width > 0);"
             " return r.width === 0 || r.height === 0 || drawn.length === 0; }).map(f => f.dataset.name);"
             "document.body.setAttribute('data-probe', 'figures=' + figs.length + ';missing=' + "
             "bad.join(',')); });</script>")
    copy = page.parent / "_probe.html"
    copy.write_text(page.read_text(encoding="utf-8").replace("</body>", probe + "</body>"), encoding="utf-8")
    cmd = [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={tmp_path / 'chromium-profile'}", "--allow-file-access-from-files",
           "--virtual-time-budget=5000", "--dump-dom", copy.as_uri()]
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    finally:
        copy.unlink()
    assert done.returncode == 0, done.stderr[-2000:]
    marker = done.stdout.split('data-probe="', 1)
    assert len(marker) == 2, f"probe did not run; stderr: {done.stderr[-2000:]}"
    return marker[1].split('"', 1)[0]


@pytest.mark.skipif(not CHROMIUM.exists(), reason=f"{CHROMIUM} not installed (apt-get install -y chromium)")
def test_pages_render_in_headless_chromium_with_every_figure_drawn(report, impact_report, tmp_path):
    for page in (report, impact_report):
        result = _render_missing_figures(page, tmp_path)
        n = len(_figures(page).figures)
        assert result == f"figures={n};missing=", result


@pytest.mark.skipif(not CHROMIUM.exists(), reason=f"{CHROMIUM} not installed (apt-get install -y chromium)")
def test_probe_sees_a_broken_or_empty_figure(report, tmp_path):
    broken = tmp_path / "broken" / "index.html"
    broken.parent.mkdir()
    text = report.read_text(encoding="utf-8")
    good = text[text.index("<figure "):text.index("</figure>") + len("</figure>")]
    broken.write_text(f'<html><body>{good}<figure data-name="absent.png"><img src="absent.png"></figure>'
                      f'<figure data-name="empty.svg"><svg viewBox="0 0 10 10" width="100"></svg></figure>'
                      f"</body></html>")
    assert _render_missing_figures(broken, tmp_path) == "figures=3;missing=absent.png,empty.svg"


DRY_RUN = Path(__file__).resolve().parents[1] / "sessions" / "dry_run.toml"


@pytest.mark.skipif(not DRY_RUN.is_file(), reason=f"{DRY_RUN} not present")
def test_report_of_a_tiny_simulated_run(tmp_path, capsys):
    text = DRY_RUN.read_text(encoding="utf-8")
    rig = (DRY_RUN.parent / "rigs" / "sim.toml").as_posix()
    text = text.replace('rig = "rigs/sim.toml"', f'rig = "{rig}"').replace("count = 20", "count = 5")
    text = text.replace("averages = 5", "averages = 2")
    session = tmp_path / "tiny.toml"
    session.write_text(text, encoding="utf-8")
    assert main(["run", str(session), "--out", str(tmp_path / "run"), "--yes", "--quiet", "--no-report"]) == 0
    capsys.readouterr()
    page = build_report(tmp_path / "run", tmp_path / "report", fit_model=False)
    html_text = page.read_text(encoding="utf-8")
    assert "SIMULATED" in html_text and "T10p50N" in html_text
    found = _check_figures(page)
    assert "T10p50N_frf_all.svg" in found.names and "T10p50N_quality.svg" in found.names
