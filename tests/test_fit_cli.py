"""'labstand fit' on a frequency table and on an archive."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from labstand.cli import main
from test_fit_update import TRUE, _write_archive, measured


def strict_json(text: str) -> dict:
    """Parse as strict JSON: NaN and Infinity are not JSON (jq and browsers reject them)."""
    def reject(constant: str):
        raise ValueError(f"non-JSON constant {constant} in the output")
    return json.loads(text, parse_constant=reject)


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_table2_json_says_which_rows_calibrate(capsys):
    code, out, _ = run(capsys, "fit", "--frequencies", "paper", "--free", "patch_position,patch_mass,patch_stiffness",
                       "--calibrate-on", "10.5", "--json")
    assert code == 0
    doc = strict_json(out)
    assert set(doc["parameters"]) == {"patch_position_m", "patch_mass_scale", "patch_stiffness_scale"}
    # three parameters on three rows fit exactly: no scatter to estimate a std from
    assert all(p["std"] is None for p in doc["parameters"].values())
    assert doc["parameters"]["patch_position_m"]["unit"] == "m"
    used = {(m["tension_N"], m["used_for"]) for m in doc["modes"]}
    assert (10.5, "calibration") in used and (6.9, "prediction") in used and (10.5, "prediction") not in used
    assert doc["worst_error_pct"]["prediction"] <= 6.5
    code, out, _ = run(capsys, "fit", "--frequencies", "paper", "--json")  # every row calibrates
    assert code == 0 and strict_json(out)["worst_error_pct"]["prediction"] is None


def test_table2_text_prints_both_tables(capsys, tmp_path):
    csv = tmp_path / "t.csv"
    rows = ["tension_N,mode,frequency_Hz", "6.9,1,62", "6.9,2,175", "6.9,3,225",
            "10.5,1,73.0", "10.5,2,214.4", "10.5,3,282.0"]
    csv.write_text("\n".join(rows) + "\n")
    code, out, _ = run(capsys, "fit", "--frequencies", str(csv), "--calibrate-on", "10.5")
    assert code == 0
    assert "calibrated on 10.5 N" in out and "calibrated on all tensions" in out
    assert out.count("prediction") >= 3 and "worst error" in out


def test_bad_arguments_are_reported(capsys, tmp_path):
    code, _, err = run(capsys, "fit", "--frequencies", "paper", "--free", "bogus")
    assert code == 1 and "unknown fit parameter" in err and "patch_position" in err
    code, _, err = run(capsys, "fit")
    assert code == 1 and "SOURCE" in err
    code, _, err = run(capsys, "fit", str(tmp_path / "missing"))
    assert code == 1 and "labstand session archive" in err


def test_archive_fit_json(capsys, tmp_path):
    truth = replace(TRUE, tension_N=10.2)
    H, coh = measured(truth, pzt_volts_per_reference=100.0, seed=9)
    _write_archive(tmp_path / "s", H, coh, tension_N=10.5, readings_N=(10.2, 10.2))
    code, out, _ = run(capsys, "fit", str(tmp_path / "s"), "--free", "tension,patch_position,kv_damping,actuator",
                       "--band", "5,325", "--tension-prior", "10.2,0.1", "--json")
    assert code == 0
    doc = strict_json(out)
    assert set(doc["parameters"]) == {"tension_N", "patch_position_m", "kv_scale", "actuator_scale",
                                      "chain_log_gain_at_top_Np", "chain_delay_s"}
    t = doc["parameters"]["tension_N"]
    assert t["unit"] == "N" and t["value"] == pytest.approx(10.2, rel=0.01) and t["std"] > 0
    assert doc["parameters"]["kv_scale"]["value"] == pytest.approx(2.0, rel=0.1)
    assert len(doc["modes"]) == 3
    assert all(m["mac"] > 0.99 and {"frequency_Hz", "damping_ratio", "model_frequency_Hz"} <= set(m)
               for m in doc["modes"])
    assert doc["residual"]["rms"] > 0 and doc["block"] == "T10p50N"
    code, out, _ = run(capsys, "fit", str(tmp_path / "s"), "--free", "actuator")
    assert code == 0 and "actuator_scale" in out and "MAC" in out


def test_archive_fit_options_and_json_interface(capsys, tmp_path):
    truth = replace(TRUE, tension_N=10.2)
    H, coh = measured(truth, pzt_volts_per_reference=100.0, seed=9)
    _write_archive(tmp_path / "s", H, coh, tension_N=10.5, readings_N=(10.2, 10.2))
    code, out, _ = run(capsys, "fit", str(tmp_path / "s"), "--free", "tension,actuator", "--exclude-points", "3,20",
                       "--tension-model", "block", "--bootstrap", "40", "--json")
    assert code == 0
    doc = strict_json(out)
    assert doc["excluded_points"] == [3, 20] and doc["n_points"] == 18
    assert [p["number"] for p in doc["points"]] == [n for n in range(1, 21) if n not in (3, 20)]
    assert doc["elapsed_s"] >= doc["fit_elapsed_s"] > 0
    assert doc["tension"]["model"] == "block" and doc["tension"]["loadcell_offset_N"] == pytest.approx(
        10.2 - doc["parameters"]["tension_N"]["value"])
    lo, hi = doc["parameters"]["tension_N"]["interval_95"]
    assert lo < doc["parameters"]["tension_N"]["value"] < hi
    assert doc["uncertainty"]["bootstrap_replicates"] == 40
    assert set(doc["identifiability"]) == {"not_identifiable", "correlation", "fisher_condition_number"}
    # position and damping fixed off the truth: a poor model, some point stands out
    assert doc["robust"]["loss"] == "huber" and doc["robust"]["scale"] == 3.0
    assert set(doc["robust"]["downweighted"]) <= {p["number"] for p in doc["points"] if p["downweighted"]}
    code, out, _ = run(capsys, "fit", str(tmp_path / "s"), "--free", "actuator", "--bootstrap", "0")
    assert code == 0 and "95 % interval" in out and "(no bootstrap)" in out
    for bad in ("0", "2,x", "-1"):
        code, _, err = run(capsys, "fit", str(tmp_path / "s"), "--exclude-points", bad)
        assert code == 2 and "point numbers" in err
    code, _, err = run(capsys, "fit", str(tmp_path / "s"), "--exclude-points", "21")
    assert code == 1 and "no such point" in err and "exclude_points" in err
