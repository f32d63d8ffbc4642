"""``labstand lqr`` from the command line."""

import json

import pytest

from labstand.cli import main

FAST = ["--elements", "32", "--modes", "6", "--record", "1.5"]


def test_lqr_json_keys(capsys):
    assert main(["lqr", *FAST, "--no-sweeps", "--json"]) == 0
    def reject(constant: str):
        raise ValueError(f"non-JSON constant {constant} in the output")
    out = json.loads(capsys.readouterr().out, parse_constant=reject)
    for key in ("settling_time_s", "peak_voltage_V", "open_loop_settling_time_s",
                "closed_loop_damping_ratios", "sensor_ranking", "settling_time_envelope_s",
                "actuator_moment_per_volt_Nm_per_V", "paper", "full_order", "lqg", "riccati_residual_rel"):
        assert key in out, key
    assert len(out["closed_loop_damping_ratios"]) == 6
    assert len(out["sensor_ranking"]) == 20
    assert out["actuator_moment_per_volt_Nm_per_V"] == pytest.approx(3.04e-8, rel=1e-2)
    paper = out["paper"]
    assert (paper["settling_time_s"], paper["peak_voltage_V"]) == (0.15, 40.0)
    assert paper["weights"] == {"q1": 100.0, "q2": 1.0, "r": 0.01}
    # the verdict is computed from this run: Table 1's kappa is nowhere near the paper's 40 V
    assert paper["reproduced"] is False
    assert paper["peak_voltage_ratio"] == pytest.approx(out["peak_voltage_V"] / 40.0)
    if out["settling_time_s"] is None:  # not settled inside this short record
        assert paper["settling_time_ratio"] is None
    else:
        assert paper["settling_time_ratio"] == pytest.approx(out["settling_time_s"] / 0.15)
    assert out["full_order"]["stable"] is True
    # Table 1's kappa: the paper's weights ask for millivolts and change nothing
    assert out["peak_voltage_V"] < 0.1
    assert out["sweep_r"] == [] and out["sweep_actuator_scale"] == []


def test_lqr_table_with_sweeps(capsys):
    assert main(["lqr", *FAST, "--actuator-scale", "10", "--seed", "1"]) == 0
    text = capsys.readouterr().out
    assert "NOT reproduced" in text and "3.043e-07" in text
    assert "sweep over actuator scale" in text and "sweep over r" in text
    assert "sensor ranking" in text and text.count("\n") > 40


def test_lqr_rejects_bad_input(capsys):
    assert main(["lqr", "--r", "0", "--no-sweeps"]) == 1
    assert "'r'" in capsys.readouterr().err
    assert main(["lqr", "--actuator-scale", "0", "--no-sweeps"]) == 1


def test_lqr_verdict_follows_the_numbers_when_the_actuator_is_strong(capsys):
    # 1e4 x Table 1's kappa settles in about the paper's time (0.17 s) at a quarter of its 40 V
    assert main(["lqr", *FAST, "--no-sweeps", "--actuator-scale", "10000", "--json"]) == 0
    paper = json.loads(capsys.readouterr().out)["paper"]
    assert 0.5 <= paper["settling_time_ratio"] <= 2.0
    assert paper["reproduced"] is (0.5 <= paper["peak_voltage_ratio"] <= 2.0)


def test_lqr_loop_rate_judges_the_design_on_the_stand(capsys):
    """--loop-rate: the LQG at the DAQ rate with the stand's chain, today's design beside it, the verdict."""
    args = ["lqr", *FAST, "--no-sweeps", "--actuator-scale", "1383", "--r", "1e-5", "--sensor-x", "0.1142",
            "--loop-rate", "2000"]
    assert main([*args, "--json"]) == 0
    stand = json.loads(capsys.readouterr().out)["stand"]
    assert "350 Hz" in stand["chain"] and "1 sample of computation delay" in stand["chain"]
    assert stand["chosen"]["stable"] is True and stand["controlled_modes"] == [1, 2, 3]
    assert stand["today"]["stable"] is True and "Today's design" in stand["verdict"]
    assert {"predicted", "actual"} <= set(stand["ideal"]) and "chosen_without_chain" in stand
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "the controller on the stand" in text and stand["chosen"]["label"] in text
    assert main(["lqr", *FAST, "--loop-rate", "500"]) == 1          # below twice the 350 Hz cutoff
    assert "anti-alias" in capsys.readouterr().err
