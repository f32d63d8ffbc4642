"""Progress bars: drawn on a terminal (not in a pipe or a log), off with --quiet, only the outermost."""

from __future__ import annotations

import io
import sys
from pathlib import Path

import pytest

from labstand import progress
from labstand.cli import main
from labstand.scan import load_session, run_session

ROOT = Path(__file__).resolve().parents[1]


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_bar_is_drawn_only_on_a_terminal_and_only_when_enabled():
    for stream, enabled, drawn in ((Terminal(), True, True), (io.StringIO(), True, False),
                                   (Terminal(), False, False)):
        with progress.enabled(enabled), progress.bar(total=3, desc="work", file=stream) as meter:
            for _ in range(3):
                meter.update()
        assert ("work" in stream.getvalue()) is drawn, (enabled, type(stream).__name__)


def test_advance_ticks_the_innermost_bar_and_nested_bars_are_not_drawn():
    outer_stream, inner_stream = Terminal(), Terminal()
    with progress.bar(total=2, desc="outer", file=outer_stream) as outer:
        with progress.bar(total=5, desc="inner", file=inner_stream) as inner:
            progress.advance("stage two")
            progress.advance()
            assert outer.n == 0                 # the inner bar took them (a hidden bar does not count)
        progress.advance()
        assert outer.n == 1
    assert inner_stream.getvalue() == "" and "outer" in outer_stream.getvalue()
    progress.advance()                      # no bar open: nothing happens


def test_reprocess_of_an_archive_shows_progress_unless_quiet(tmp_path, monkeypatch, capsys):
    session = tmp_path / "s.toml"
    session.write_text(f'[session]\nrig = "{(ROOT / "sessions" / "rigs" / "sim.toml").as_posix()}"\nseed = 1\n'
                       "[points]\ncount = 2\n[acquisition]\nrecord_s = 0.5\naverages = 2\n"
                       "[excitation]\nf_start_Hz = 60.0\nf_stop_Hz = 325.0\n[quality]\nband_Hz = [60.0, 320.0]\n"
                       "max_retries = 0\n")
    run_session(load_session(session), out=tmp_path / "a", progress=False)
    for quiet, drawn in ((False, True), (True, False)):
        terminal = Terminal()
        monkeypatch.setattr(sys, "stderr", terminal)
        assert main(["reprocess", str(tmp_path / "a"), *(["--quiet"] if quiet else [])]) == 0
        monkeypatch.undo()
        text = terminal.getvalue()
        assert ("reprocess:" in text and "/2 [" in text) is drawn, text   # how far it is drawn depends on time
    capsys.readouterr()


@pytest.mark.parametrize("argv, expected", [
    (["report", "{npz}"], "{npz}: expected a numpy .npz archive"),        # a broken FRF file, named
    (["export", "{archive}", "--uff", "/nonexist/dir/x.uff"], "key '--uff'"),
])
def test_bad_paths_are_one_line_errors(tmp_path, capsys, argv, expected):
    npz = tmp_path / "frf.npz"
    npz.write_bytes(b"PK")
    (tmp_path / "arch").mkdir()
    assert main([a.format(npz=npz, archive=tmp_path / "arch") for a in argv]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expected.format(npz=npz) in err[0] and "Traceback" not in err[0]


def test_ipykernel_imported_without_a_running_kernel_draws_no_bar(monkeypatch):
    # the minimum-versions environment imports ipykernel through ipywidgets: that is not a notebook
    import types

    monkeypatch.setitem(sys.modules, "ipykernel", types.ModuleType("ipykernel"))
    fake_ipython = types.ModuleType("IPython")
    fake_ipython.get_ipython = lambda: None
    monkeypatch.setitem(sys.modules, "IPython", fake_ipython)
    stream = io.StringIO()
    with progress.enabled(True), progress.bar(total=3, desc="work", file=stream) as meter:
        meter.update()
    assert stream.getvalue() == ""
