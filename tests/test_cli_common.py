"""The command line's shared grammar: global options anywhere, one band syntax, the JSON envelope,
one-line errors, a closed pipe, a light start-up, and the packages the wheel must contain."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from labstand import __version__
from labstand.cli import COMMANDS, build_parser, main
from labstand.cli.common import normalise_band_syntax, strict_json

ROOT = Path(__file__).resolve().parents[1]

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib


def test_verbose_before_and_after_the_command_add_up():
    args = build_parser(["-v", "table2", "-v"]).parse_args(["-v", "table2", "-v"])
    from labstand.cli.common import merge_global_options

    merged = merge_global_options(args)
    assert merged.verbose == 2 and merged.json is False
    merged = merge_global_options(build_parser(["--json", "table2"]).parse_args(["--json", "table2"]))
    assert merged.json is True


@pytest.mark.parametrize("argv, expected", [
    (["fit", "A", "--band", "5,325"], ["fit", "A", "--band", "5", "325"]),
    (["fit", "--band=5,325", "A"], ["fit", "--band", "5", "325", "A"]),
    (["fit", "--band", "5", "325"], ["fit", "--band", "5", "325"]),
    (["reprocess", "x,y.csv"], ["reprocess", "x,y.csv"]),      # a comma elsewhere is left alone
])
def test_one_band_syntax(argv, expected):
    assert normalise_band_syntax(argv) == expected


def test_band_is_parsed_the_same_for_fit_reprocess_and_export():
    for command in ("fit", "reprocess", "export"):
        for band in (["--band", "5,325"], ["--band", "5", "325"]):
            tokens = normalise_band_syntax([command, "SOURCE", *band] + (["--uff", "x.uff"] if command == "export"
                                                                         else []))
            args = build_parser(tokens).parse_args(tokens)
            assert args.band == [5.0, 325.0], command


def test_json_envelope_and_strict_values(capsys):
    assert main(["model", "--modes", "2", "--elements", "32", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["labstand_version"] == __version__ and doc["schema"] == "labstand.model/1"
    assert len(doc["frequencies_Hz"]) == 2
    assert strict_json({"a": float("nan"), "b": (1, float("inf")), "c": Path("/x")}) == \
        {"a": None, "b": [1, None], "c": "/x"}


def test_errors_are_one_line_and_json_under_json(capsys, tmp_path):
    missing = tmp_path / "no_such_archive"
    assert main(["fit", str(missing), "--json"]) == 1
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    assert doc["schema"] == "labstand.error/1" and doc["error"]["type"] == "ConfigError"
    assert doc["error"]["key"] == "SOURCE" and "session.json" in doc["error"]["message"]
    assert len(captured.err.strip().splitlines()) == 1 and "Traceback" not in captured.err
    assert main(["fit", "--band", "5", "--json"]) == 2      # a usage error is JSON too
    assert json.loads(capsys.readouterr().out)["error"]["type"] == "UsageError"


@pytest.mark.parametrize("text", ["a\0b", ""])
def test_unusable_paths_are_config_errors(capsys, text):
    assert main(["report", text]) == 1
    assert "SOURCE" in capsys.readouterr().err


def test_output_into_a_missing_folder_is_refused_before_any_work(capsys, tmp_path):
    assert main(["reprocess", str(tmp_path), "--out", str(tmp_path / "no" / "f.npz")]) == 1
    assert "--out" in capsys.readouterr().err


def _run(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "labstand.cli", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=120, **kw)


def test_closed_pipe_prints_no_traceback():
    # `labstand table2 --json | head -c 1`
    proc = subprocess.Popen([sys.executable, "-m", "labstand.cli", "table2", "--json", "--elements", "32"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT)
    first = proc.stdout.read(1)
    proc.stdout.close()
    err = proc.stderr.read().decode()
    proc.wait(timeout=120)
    assert first == b"{" and "Traceback" not in err and "BrokenPipe" not in err, err


def test_building_the_parser_imports_nothing_heavy():
    code = ("import sys; from labstand.cli import build_parser; build_parser(['--version']); "
            "build_parser(['table2']); build_parser(['campaign']); build_parser(['study']); "
            "heavy = [m for m in ('numpy', 'scipy', 'h5py', 'matplotlib', 'pyuff', 'pandas', 'dask', 'distributed') "
            "if m in sys.modules]; print(','.join(heavy))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "", out.stdout + out.stderr


def test_importing_labstand_and_its_campaigns_imports_no_dask():
    code = ("import sys, labstand, labstand.campaign, labstand.campaign.study; "
            "print(','.join(m for m in ('dask', 'distributed') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "", out.stdout + out.stderr


def test_every_command_is_registered_by_its_module():
    parser = build_parser(full=True)
    sub = next(a for a in parser._actions if a.dest == "command")
    assert set(sub.choices) == set(COMMANDS)
    for name, command_parser in sub.choices.items():
        assert command_parser.get_default("func") is not None, name
        options = {o for a in command_parser._actions for o in a.option_strings}
        assert {"-v", "--json", "--quiet"} <= options, name


def test_the_wheel_lists_every_package_folder():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(config["packages"])
    mapped = {v: k for k, v in config["package-dir"].items()}
    found = set()
    inits = [i for folder in ("labstand", *mapped) for i in (ROOT / folder).glob("**/__init__.py")]
    for init in inits:
        rel = init.parent.relative_to(ROOT)
        top = rel.parts[0]
        if top == "labstand":
            found.add(".".join(rel.parts))
        elif top in mapped:
            found.add(".".join((mapped[top], *rel.parts[1:])))
    assert found == listed


def test_commands_run_with_one_blas_thread_unless_the_environment_says_otherwise():
    # the model's matrices are small: a second BLAS thread only contends on a shared machine
    code = ("import os, sys; from labstand.cli import main; main(['model', '--modes', '1', '--elements', '32', "
            "'--json']); from threadpoolctl import threadpool_info; "
            "print('threads', max(i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas'))")
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert out.returncode == 0 and out.stdout.split()[-2:] == ["threads", "1"], out.stdout + out.stderr
    env["OPENBLAS_NUM_THREADS"] = "2"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert out.returncode == 0 and out.stdout.split()[-2:] == ["threads", "2"], out.stdout + out.stderr


def test_a_reading_command_skips_the_teardown_but_loses_no_output():
    # `labstand fit` exits with os._exit after flushing its logs and streams (cli.entry): all of both arrive
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, "-m", "labstand.cli", "fit", "--frequencies", "paper", "--json", "-v"],
                          capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["schema"] == "labstand.fit.frequencies/1"
    assert "INFO labstand.fit.frequencies: frequency fit on" in done.stderr
    failed = subprocess.run([sys.executable, "-m", "labstand.cli", "report", "/no/such/archive"],
                            capture_output=True, text=True, env=env, timeout=60)
    assert failed.returncode == 1 and "no such file or folder" in failed.stderr


def test_the_teardown_is_kept_while_a_thread_or_a_child_still_runs():
    import threading

    from labstand.cli import FAST_EXIT_COMMANDS, _nothing_left_running

    assert {"fit", "identify", "report"} <= FAST_EXIT_COMMANDS and "run" not in FAST_EXIT_COMMANDS
    before = _nothing_left_running()  # other tests of this process may have left threads of their own
    release = threading.Event()
    worker = threading.Thread(target=release.wait)
    worker.start()
    try:
        assert not _nothing_left_running()
    finally:
        release.set()
        worker.join()
    stay = threading.Event()
    daemon = threading.Thread(target=stay.wait, daemon=True)   # a daemon is no reason to keep the teardown
    daemon.start()
    try:
        assert _nothing_left_running() == before
    finally:
        stay.set()
