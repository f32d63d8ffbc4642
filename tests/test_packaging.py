"""What a pip user gets: tested lower bounds, a licence, type information, and the example sessions
that ``labstand init`` writes (the wheel itself is built and run by .ci/run)."""

from __future__ import annotations

import json
import re
from pathlib import Path

from packaging.version import Version

from labstand.cli import main
from labstand.cli.examples import example_files, examples_folder
from labstand.scan import load_session

ROOT = Path(__file__).resolve().parents[1]
CONSTRAINTS = ROOT / "ci" / "minimum-constraints.txt"

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def _name(text: str) -> str:
    return re.sub(r"[-_.]+", "-", text).lower()


def _lower_bounds() -> dict[str, str]:
    project = PYPROJECT["project"]
    out = {}
    for requirement in [*project["dependencies"], *project["optional-dependencies"]["dev"]]:
        m = re.fullmatch(r"\s*([A-Za-z0-9_.-]+)\s*>=\s*([0-9][0-9A-Za-z.]*)\s*(;.*)?", requirement)
        assert m, f"every dependency needs a lower bound (name>=version): {requirement!r}"
        out[_name(m.group(1))] = m.group(2)
    return out


def test_the_minimum_constraints_pin_exactly_the_declared_lower_bounds():
    pins = {}
    for line in CONSTRAINTS.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, _, version = line.partition("==")
            pins[_name(name)] = Version(version)
    assert pins == {name: Version(v) for name, v in _lower_bounds().items()}


def test_licence_and_type_information_are_shipped():
    assert PYPROJECT["project"]["license"] == "MIT"
    assert (ROOT / "LICENSE").read_text().startswith("MIT License")
    assert (ROOT / "labstand" / "py.typed").is_file()
    assert "py.typed" in PYPROJECT["tool"]["setuptools"]["package-data"]["labstand"]


def test_init_writes_every_example_and_overwrites_nothing(tmp_path, capsys):
    assert examples_folder().resolve() == (ROOT / "sessions").resolve()     # the editable install
    shipped = {str(p) for p in example_files()}
    assert {"dry_run.toml", "lab_10p5N.toml", "tension_sweep.toml", "tension_sweep.py", "rigs/sim.toml",
            "rigs/lab.toml"} <= shipped and "__init__.py" not in shipped
    lab = tmp_path / "lab"
    assert main(["init", str(lab), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert sorted(doc["files"]) == sorted(str(lab / "sessions" / p) for p in shipped)
    for rel in shipped:
        assert (lab / "sessions" / rel).read_bytes() == (ROOT / "sessions" / rel).read_bytes()
    session = load_session(lab / "sessions" / "dry_run.toml")           # its rig resolves inside the lab folder
    assert session.rig_path == (lab / "sessions" / "rigs" / "sim.toml").resolve()
    (lab / "sessions" / "dry_run.toml").write_text("# my own edits\n")
    assert main(["init", str(lab)]) == 1
    assert "nothing was written" in capsys.readouterr().err
    assert (lab / "sessions" / "dry_run.toml").read_text() == "# my own edits\n"
