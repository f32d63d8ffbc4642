"""The [control] table: validated key by key, no value switches a limit off, round trip through the archive's
tables, and the tests in running order."""

import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from labstand.errors import ConfigError, SafetyLimitError
from labstand.hal import LoopLimits, VoltageBudget
from labstand.scan.control_plan import ControlPlan
from labstand.scan.session import plan_tables, session_from_mapping

ROOT = Path(__file__).resolve().parents[1]
RIG = str(ROOT / "sessions" / "rigs" / "sim.toml")
BUDGET = VoltageBudget(gain=50.0, amplifier_output_limit_V=750.0, rated_voltage_V=60.0, input_limit_V=15.0,
                       capacitance_F=100e-9, current_limit_A=0.05)


def load(control, **tables):
    return session_from_mapping({"session": {"rig": RIG}, "control": control, **tables}, file="s.toml")


def test_minimal_table_runs_every_design_mode_off_then_on():
    s = load({"sensor_x_m": 0.1142})
    c = s.control
    assert s.plan.x_m == (0.1142,) and c.fs_Hz == 2000.0 and c.max_command_V is None
    assert [t.label for t in c.tests()] == [
        "ring-down burst at mode 1, controller off", "ring-down burst at mode 1, controller on",
        "ring-down burst at mode 2, controller off", "ring-down burst at mode 2, controller on",
        "ring-down burst at mode 3, controller off", "ring-down burst at mode 3, controller on"]
    s2 = load({"sensor_x_m": 0.1, "controller": ["on"], "ring_down": {"modes": [2], "initial_condition": True},
               "frf": {"enabled": True, "averages": 2}})
    assert [(t.kind, t.excitation, t.mode, t.controller_on) for t in s2.control.tests()] == [
        ("ring_down", "initial", None, True), ("ring_down", "burst", 2, True), ("frf", "chirp", None, True)]


def test_tables_round_trip():
    s = load({"sensor_x_m": 0.1, "r": 1e-5, "actuator_scale": 1383.0, "max_command_V": 0.8,
              "ring_down": {"modes": [1, 3], "cycles": 10}, "frf": {"enabled": True}})
    again = session_from_mapping({"session": {"rig": RIG}, **plan_tables(s.plan, s.control)}, file="s.toml")
    assert again.control == s.control and again.plan == s.plan


@pytest.mark.parametrize("control, key", [
    ({}, "control.sensor_x_m"),
    ({"sensor_x_m": 0.5}, "control.sensor_x_m"),
    ({"sensor_x_m": 0.1, "fs_Hz": 50.0}, "control.fs_Hz"),
    ({"sensor_x_m": 0.1, "r": 0.0}, "control.r"),
    ({"sensor_x_m": 0.1, "max_command_V": -1.0}, "control.max_command_V"),
    ({"sensor_x_m": 0.1, "max_command_V": float("nan")}, "control.max_command_V"),
    ({"sensor_x_m": 0.1, "controller": ["maybe"]}, "control.controller"),
    ({"sensor_x_m": 0.1, "controller": []}, "control.controller"),
    ({"sensor_x_m": 0.1, "ring_down": {"modes": [4]}}, "control.ring_down.modes"),
    ({"sensor_x_m": 0.1, "ring_down": {"modes": []}}, "control.ring_down.modes"),
    ({"sensor_x_m": 0.1, "ring_down": {"modes": [1.5]}}, "control.ring_down.modes[0]"),
    ({"sensor_x_m": 0.1, "ring_down": {"amplitude_V": 0}}, "control.ring_down.amplitude_V"),
    ({"sensor_x_m": 0.1, "frf": {"averages": 0}}, "control.frf.averages"),
    ({"sensor_x_m": 0.1, "frf": {"colour": "red"}}, "control.frf.colour"),
    ({"sensor_x_m": 0.1, "ring_down": 3}, "control.ring_down"),
    ({"sensor_x_m": "0.1"}, "control.sensor_x_m"),
])
def test_bad_values_name_file_and_key(control, key):
    with pytest.raises(ConfigError) as err:
        load(control)
    assert err.value.key == key and err.value.file == "s.toml"


def test_no_points_table_in_a_closed_loop_session():
    with pytest.raises(ConfigError, match="sensor point only") as err:
        load({"sensor_x_m": 0.1}, points={"count": 3})
    assert err.value.key == "points"


NUMBERS = st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True), st.integers(-10, 10**6),
                    st.booleans(), st.text(max_size=3))


@settings(max_examples=200, deadline=None)
@given(max_command=NUMBERS, late=NUMBERS, fs=NUMBERS)
def test_no_value_switches_the_command_limit_off(max_command, late, fs):
    """Whatever [control] says, the loop limit is positive, finite and within the voltage budget (or the
    file is refused)."""
    control = {"sensor_x_m": 0.1}
    for key, value in (("max_command_V", max_command), ("max_late_samples", late), ("fs_Hz", fs)):
        if value is not None:
            control[key] = value
    try:
        plan = load(control).control
    except ConfigError:
        return
    try:
        limits = LoopLimits.from_budget(BUDGET, plan.fs_Hz, plan.max_command_V, max_late_samples=plan.max_late_samples)
    except SafetyLimitError:
        assert plan.max_command_V is not None and plan.max_command_V > 60.0 / 50.0
        return
    assert math.isfinite(limits.max_command_V) and 0 < limits.max_command_V <= 60.0 / 50.0
    assert limits.max_step_V is not None and 0 < limits.max_step_V
    assert isinstance(limits.max_late_samples, int) and limits.max_late_samples >= 0


def test_plan_objects_check_themselves():
    with pytest.raises(ConfigError, match="no test"):
        ControlPlan(sensor_x_m=0.1, controller=("on",), ring_down=__import__(
            "labstand.scan.control_plan", fromlist=["RingDownTests"]).RingDownTests(modes=()))
