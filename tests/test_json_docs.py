"""Every command's ``--json`` document has exactly the keys docs/JSON.md documents for it.

Data-driven: each section of docs/JSON.md names the command line to run (``<!-- json-test: ... -->``,
with placeholders for a small simulated session and its archive) and shows an example document; the
test runs the command and compares the key structure at every level. A command without a section fails.
"""

from __future__ import annotations

import json
import re
import shlex
import shutil
from pathlib import Path
from typing import Any

import pytest

from labstand.cli import COMMANDS, main
from labstand.scan import load_session, run_session

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "JSON.md"
SIM_RIG = ROOT / "sessions" / "rigs" / "sim.toml"
SECTION = re.compile(r"<!-- json-test: (?P<command>[^\n]+?) -->\s*(?:<!-- json-free: (?P<free>[^\n]+?) -->\s*)?"
                     r"```json\n(?P<example>.*?)\n```", re.S)
SMALL_SESSION = """[session]
name = "small"
rig = "{rig}"
seed = 7
output_dir = "{out}"
[points]
count = 4
[excitation]
f_start_Hz = 20.0
[acquisition]
record_s = 1.0
averages = 2
[quality]
max_retries = 0
"""


def _sections() -> list[tuple[str, dict[str, Any], frozenset[str]]]:
    found = []
    for m in SECTION.finditer(DOC.read_text(encoding="utf-8")):
        free = frozenset(p.strip() for p in (m.group("free") or "").split(",") if p.strip())
        found.append((m.group("command"), json.loads(m.group("example")), free))
    return found


SECTIONS = _sections()


def _compare(actual: Any, example: Any, path: str, free: frozenset[str]) -> None:
    """``actual`` has the key structure of ``example`` (lists: every element against the first)."""
    where = path or "the document"
    if isinstance(example, dict):
        assert isinstance(actual, dict), f"{where}: expected an object, got {actual!r}"
        if path in free:
            prototype = next(iter(example.values()))
            for key, value in actual.items():
                _compare(value, prototype, f"{path}.*", free)
            return
        assert set(actual) == set(example), (f"{where}: undocumented keys {sorted(set(actual) - set(example))}, "
                                             f"documented but missing {sorted(set(example) - set(actual))}")
        for key, value in example.items():
            _compare(actual[key], value, f"{path}.{key}" if path else key, free)
    elif isinstance(example, list) and example and isinstance(example[0], (dict, list)):
        assert isinstance(actual, list), f"{where}: expected a list, got {actual!r}"
        for item in actual:
            _compare(item, example[0], f"{path}[]", free)


@pytest.fixture(scope="module")
def places(tmp_path_factory) -> dict[str, str]:
    base = tmp_path_factory.mktemp("json_docs")
    rig = base / "rig.toml"
    shutil.copy(SIM_RIG, rig)
    session = base / "small.toml"
    session.write_text(SMALL_SESSION.format(rig=rig.as_posix(), out=(base / "runs").as_posix()), encoding="utf-8")
    archive = base / "archive"
    run_session(load_session(session), out=archive, progress=False)
    scratch = base / "scratch"
    scratch.mkdir()
    return {"session": str(session), "archive": str(archive), "rig": str(rig), "tmp": str(scratch)}


def test_every_command_has_a_section():
    documented = {example["schema"].split("/")[0].split(".")[1] for _, example, _ in SECTIONS}
    assert set(COMMANDS) - documented == set(), "commands without a section in docs/JSON.md"
    assert "error" in documented


@pytest.mark.parametrize("command, example, free", SECTIONS, ids=[s[1]["schema"] for s in SECTIONS])
def test_json_output_has_exactly_the_documented_keys(command, example, free, places, capsys):
    argv = shlex.split(command.format(**places))
    code = main(argv)
    out = capsys.readouterr().out
    document = json.loads(out)
    assert code == (1 if example["schema"].startswith("labstand.error/") else 0), out
    assert document["schema"] == example["schema"]
    _compare(document, example, "", free)


def test_an_interrupted_run_still_prints_its_document(places, capsys, tmp_path):
    rig = tmp_path / "faulty.toml"
    text = Path(places["rig"]).read_text()
    marker = "# timeout_at_call = 3       # the 3rd burst raises InstrumentTimeout"
    rig.write_text(text.replace(marker, "timeout_at_call = 7"))
    session = tmp_path / "s.toml"
    session.write_text(Path(places["session"]).read_text().replace(places["rig"], rig.as_posix()))
    out = tmp_path / "arch"
    assert main(["run", str(session), "--out", str(out), "--json", "--quiet", "--no-report"]) == 1
    captured = capsys.readouterr()
    document = json.loads(captured.out)             # one document: the run's, with the error in it
    assert document["status"] == "interrupted" and document["error"]["type"] == "InstrumentTimeout"
    assert 0 < len(document["points"]) < 4 and document["measured"] == len(document["points"])
    assert "labstand run: error:" in captured.err and f"--resume {out}" in captured.err
    run_example = next(e for _, e, _ in SECTIONS if e["schema"] == "labstand.run/1")
    _compare({**document, "error": None}, run_example, "", frozenset())
