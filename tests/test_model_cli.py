"""``labstand model``, ``table2`` and ``convergence`` from the command line."""

import json

import pytest

from labstand.cli import main
from labstand.model.paper import PAPER_WORST_ERROR_PCT


def test_model_json(capsys):
    assert main(["model", "--tension", "10.5", "--elements", "256", "--modes", "3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["tension_N"] == 10.5 and out["elements"] == 256
    assert len(out["frequencies_Hz"]) == 3 and len(out["damping_ratios"]) == 3
    # DESIGN.md: about 72.7 / 221 / 287 Hz at 10.5 N with the patch edge at 16 mm
    assert out["frequencies_Hz"] == pytest.approx([72.7, 221.3, 287.5], rel=3e-3)


def test_model_without_patch_is_the_string(capsys):
    assert main(["model", "--no-patch", "--modes", "2"]) == 0
    text = capsys.readouterr().out
    assert "patch none" in text and "201.7" in text


def test_table2_reproduces_the_paper_within_its_worst_error(capsys):
    assert main(["table2", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert {r["tension_N"] for r in rows} == {6.9, 8.8, 10.5, 12.0}
    assert len(rows) == 12
    for r in rows:
        assert set(r) == {"tension_N", "mode", "frequency_Hz", "paper_model_frequency_Hz", "model_frequency_Hz",
                          "error_pct"}
        assert abs(r["error_pct"]) <= PAPER_WORST_ERROR_PCT, r
    assert main(["table2"]) == 0
    table = capsys.readouterr().out
    assert "Table 2" in table and table.count("\n") >= 14 and "12.0" in table


def test_convergence_table(capsys):
    assert main(["convergence", "--tension", "10.5", "--modes", "3", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert [r["elements"] for r in rows] == [32, 64, 128, 256, 512, 1024]


def test_bad_argument_is_rejected(capsys):
    assert main(["model", "--elements", "0"]) == 2
    assert "positive integer" in capsys.readouterr().err
