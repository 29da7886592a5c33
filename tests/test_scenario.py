"""Scenario files: the packaged ones load, bad ones fail naming the field, reference model."""

from __future__ import annotations

import math
import textwrap

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hil import scenario as scenario_mod
from hil.actuators import ActuatorParameters
from hil.effects import HiddenEffects
from hil.scenario import (
    VALID_FAULTS,
    Scenario,
    ScenarioError,
    ScheduledFault,
    available_scenarios,
    load_scenario,
    parse_scenario,
    reference_commands,
    step_response,
)
from hil.sensors import SensorConfig

MINIMAL = 'seed = 1\nduration_s = 30.0\n'


def write(tmp_path, text: str, name: str = "s.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text), encoding="utf-8")
    return path


def fails(tmp_path, text: str, *fragments: str):
    with pytest.raises(ScenarioError) as info:
        load_scenario(write(tmp_path, text))
    message = str(info.value)
    for fragment in fragments:
        assert fragment in message, message
    return message


# ------------------------------------------------------------------ packaged files


def test_paper_scenario_values():
    s = load_scenario("paper")
    assert isinstance(s, Scenario)
    assert s.name == "paper"
    assert s.seed == 1
    assert s.duration_s == 30.0
    assert (s.initial.altitude_ft, s.initial.speed_fps, s.initial.trimmed) == (
        85_000.0, 7702.08, True)
    c = s.commands
    assert (c.altitude_step_ft, c.speed_step_fps, c.step_time_s) == (1000.0, 100.0, 0.0)
    assert (c.altitude_reference.omega_rad_s, c.altitude_reference.zeta) == (0.2, 0.9)
    assert (c.speed_reference.omega_rad_s, c.speed_reference.zeta) == (0.3, 0.9)
    assert s.sensors == SensorConfig()  # noise on, default sensors
    assert s.sensors.enabled
    assert s.actuators == ActuatorParameters()
    assert s.hidden_effects == HiddenEffects() and not s.hidden_effects.any
    assert s.faults == (ScheduledFault(time_s=10.0, unit="airframe", type="damage",
                                       instance=0, severity=0.6, clear_time_s=None),)


def test_packaged_scenarios_all_load():
    names = available_scenarios()
    assert {"paper", "hidden_effects", "sensor_faults"} <= set(names)
    for name in names:
        s = load_scenario(name)
        assert s.name == name
        assert all(0.0 <= f.time_s < s.duration_s for f in s.faults)
        assert [f.time_s for f in s.faults] == sorted(f.time_s for f in s.faults)


def test_hidden_effects_scenario_switches_effects_on():
    s = load_scenario("hidden_effects")
    h = s.hidden_effects
    assert h.any
    assert h.CM_q < 0.0 and h.CL_alpha3 > 0.0 and h.elevator_delay_s == pytest.approx(0.03)
    # Documented magnitudes: ΔC_M from pitch damping ≥ 1e-4 at Q = 0.01 rad/s.
    assert abs(h.CM_q * 0.01 * 17.0 / (2 * 7702.08)) >= 1e-4
    # Cubic lift 1–3 % of C_L at α = 3° (C_L there ≈ 0.45 with δe ≈ 16.8°).
    alpha = math.radians(3.0)
    cl = 4.6773 * alpha + 0.76224 * math.radians(16.8) - 0.018714
    assert 0.01 <= h.CL_alpha3 * alpha**3 / cl <= 0.03
    # The rest is the paper scenario.
    paper = load_scenario("paper")
    assert (s.commands, s.faults, s.seed) == (paper.commands, paper.faults, paper.seed)


def test_sensor_faults_scenario_has_gyro_bias_cleared():
    s = load_scenario("sensor_faults")
    gyro = [f for f in s.faults if f.unit == "gyro" and f.type == "wrong"]
    assert gyro == [ScheduledFault(5.0, "gyro", "wrong", 0, 0.002, 8.0)]


def test_scenario_fault_vocabulary_matches_plant():
    faults = pytest.importorskip("hil.faults")
    assert VALID_FAULTS == faults.SUPPORTED


def test_unknown_scenario_name(tmp_path):
    with pytest.raises(ScenarioError, match="available"):
        load_scenario("no_such_scenario")
    with pytest.raises(ScenarioError, match="not found"):
        load_scenario(tmp_path / "missing.toml")


# ------------------------------------------------------------------ overrides


def test_overrides_convert_degrees(tmp_path):
    s = load_scenario(write(tmp_path, MINIMAL + """
        [sensors]
        noise = false
        [sensors.imu]
        gyro_noise_deg_s = 0.01
        accel_bias = [0.1, 0.0, -0.1]
        [sensors.navigation]
        rate_hz = 25
        pitch_noise_deg = 0.1
        [sensors.actuator_position]
        elevator_noise_deg = 0.05
        [actuators]
        elevator_limit_deg = 25.0
        elevator_rate_limit_deg_s = 60.0
        [hidden_effects]
        CM_q = -1.0
        """))
    assert not s.sensors.enabled
    assert s.sensors.imu.gyro_noise == pytest.approx(math.radians(0.01))
    assert s.sensors.imu.accel_bias == (0.1, 0.0, -0.1)
    assert s.sensors.navigation.rate_hz == 25
    assert s.sensors.navigation.pitch_noise == pytest.approx(math.radians(0.1))
    assert s.sensors.actuators.elevator_noise == pytest.approx(math.radians(0.05))
    assert s.sensors.air_data == SensorConfig().air_data
    assert s.actuators.elevator_limit == pytest.approx(math.radians(25.0))
    assert s.actuators.elevator_rate_limit == pytest.approx(math.radians(60.0))
    assert s.actuators.phi_max == 1.2
    assert s.hidden_effects.CM_q == -1.0
    assert s.name == "s"  # file stem


def test_parse_scenario_from_mapping():
    s = parse_scenario({"seed": 3, "duration_s": 5})
    assert (s.seed, s.duration_s, s.faults) == (3, 5.0, ())


# ------------------------------------------------------------------ bad files


def test_unknown_top_level_key(tmp_path):
    fails(tmp_path, MINIMAL + "comands = 1\n",
          "unknown key 'comands' in [top level]", "expected one of", "commands")


def test_unknown_nested_key(tmp_path):
    fails(tmp_path, MINIMAL + "[commands.altitude_reference]\nomega = 0.3\n",
          "unknown key 'omega' in [commands.altitude_reference]", "omega_rad_s")
    fails(tmp_path, MINIMAL + "[sensors.imu]\ngyro_noise = 0.1\n",
          "unknown key 'gyro_noise' in [sensors.imu]", "gyro_noise_deg_s")
    fails(tmp_path, MINIMAL + "[actuators]\nelevator_limit = 0.5\n",
          "unknown key 'elevator_limit' in [actuators]", "elevator_limit_deg")


def test_missing_required_keys(tmp_path):
    fails(tmp_path, "duration_s = 30.0\n", "missing required key seed")
    fails(tmp_path, "seed = 1\n", "missing required key duration_s")


def test_wrong_types(tmp_path):
    fails(tmp_path, 'seed = "one"\nduration_s = 30.0\n', "seed must be an integer", "str")
    fails(tmp_path, 'seed = 1.5\nduration_s = 30.0\n', "seed must be an integer")
    fails(tmp_path, 'seed = 1\nduration_s = "30"\n', "duration_s must be a number")
    fails(tmp_path, 'seed = 1\nduration_s = true\n', "duration_s must be a number", "bool")
    fails(tmp_path, MINIMAL + "[sensors]\nnoise = 1\n", "[sensors] noise must be true or false")
    fails(tmp_path, MINIMAL + "commands = 3\n", "[commands] must be a table")
    fails(tmp_path, MINIMAL + "[sensors.imu]\naccel_bias = [1, 2]\n",
          "[sensors.imu] accel_bias must be an array of 3 numbers")


def test_non_finite_numbers(tmp_path):
    fails(tmp_path, "seed = 1\nduration_s = inf\n", "duration_s must be finite")
    fails(tmp_path, MINIMAL + "[initial]\naltitude_ft = nan\n",
          "[initial] altitude_ft must be finite")
    fails(tmp_path, MINIMAL + "[hidden_effects]\nCM_q = -inf\n",
          "[hidden_effects] CM_q must be finite")


def test_negative_or_zero_values(tmp_path):
    fails(tmp_path, "seed = 1\nduration_s = -5.0\n", "duration_s must be > 0")
    fails(tmp_path, "seed = -1\nduration_s = 5.0\n", "seed must be >= 0")
    fails(tmp_path, MINIMAL + "[commands.speed_reference]\nzeta = 0.0\n",
          "[commands.speed_reference] zeta must be > 0")
    fails(tmp_path, MINIMAL + "[sensors.air_data]\ntemperature_noise = -1.0\n",
          "[sensors.air_data] temperature_noise must be >= 0")
    fails(tmp_path, MINIMAL + "[hidden_effects]\nelevator_delay_s = -0.1\n",
          "[hidden_effects]", "elevator_delay_s")
    fails(tmp_path, MINIMAL + "[actuators]\nelevator_time_constant_s = 0.0\n",
          "[actuators]", "elevator_time_constant_s")


def test_sensor_rate_must_divide_frame_rate(tmp_path):
    fails(tmp_path, MINIMAL + "[sensors.air_data]\nrate_hz = 60\n", "[sensors]", "divide")


def test_initial_untrimmed_rejected(tmp_path):
    fails(tmp_path, MINIMAL + "[initial]\ntrimmed = false\n", "trimmed")


def test_step_time_outside_flight(tmp_path):
    fails(tmp_path, MINIMAL + "[commands]\nstep_time_s = 40.0\n",
          "step_time_s = 40.0 is outside the flight")


FAULT = '[[faults]]\ntime_s = {time}\nunit = "{unit}"\ntype = "{type}"\n{extra}\n'


def fault_file(time=10.0, unit="airframe", type="damage", extra="severity = 0.6"):
    return MINIMAL + FAULT.format(time=time, unit=unit, type=type, extra=extra)


def test_fault_time_outside_flight(tmp_path):
    fails(tmp_path, fault_file(time=31.0), "[[faults]] #1", "time_s = 31.0",
          "outside the flight")
    fails(tmp_path, fault_file(time=-1.0), "[[faults]] #1", "outside the flight")
    fails(tmp_path, fault_file(extra="severity = 0.6\nclear_time_s = 5.0"),
          "clear_time_s = 5.0 must be in")
    fails(tmp_path, fault_file(extra="severity = 0.6\nclear_time_s = 35.0"), "clear_time_s")


def test_unknown_fault_unit_and_type(tmp_path):
    fails(tmp_path, fault_file(unit="wing"), "unknown unit 'wing'", "airframe")
    fails(tmp_path, fault_file(type="broken"), "unknown type 'broken'", "damage")


def test_fault_pair_that_does_not_exist(tmp_path):
    fails(tmp_path, fault_file(unit="gyro", type="damage"),
          "fault gyro/damage does not exist", "types for gyro")
    fails(tmp_path, fault_file(unit="engine", type="stuck", extra=""),
          "fault engine/stuck does not exist", "none implemented")
    fails(tmp_path, fault_file(unit="airframe", type="loss_of_effectiveness"),
          "airframe/loss_of_effectiveness does not exist")


def test_fault_severity_checks(tmp_path):
    fails(tmp_path, fault_file(extra=""), "severity is required")
    fails(tmp_path, fault_file(extra="severity = 0.0"), "coefficient factor", "(0, 2]")
    fails(tmp_path, fault_file(unit="elevator", type="loss_of_effectiveness",
                               extra="severity = 1.5"), "effectiveness")
    fails(tmp_path, fault_file(unit="gyro", type="slow", extra="severity = 2.5"),
          "[[faults]] #1 severity", "integer")
    fails(tmp_path, fault_file(unit="navigation", type="intermittent", extra="severity = 2"),
          "probability")
    fails(tmp_path, fault_file(unit="air_data", type="delayed", extra="severity = 9.0"),
          "max_delay_s")
    fails(tmp_path, fault_file(unit="gyro", type="ok", extra="clear_time_s = 12.0"),
          "clear_time_s makes no sense")
    fails(tmp_path, fault_file(extra='severity = 0.6\nwhen = 3'),
          "unknown key 'when' in [[faults]] #1")


def test_faults_must_be_array_of_tables(tmp_path):
    fails(tmp_path, MINIMAL + "faults = 3\n", "faults must be an array of tables")


def test_valid_sensor_and_elevator_faults(tmp_path):
    text = (MINIMAL
            + FAULT.format(time=12.0, unit="gyro", type="wrong",
                           extra="severity = 0.001\nclear_time_s = 14.0")
            + FAULT.format(time=3.0, unit="elevator", type="stuck", extra="instance = 1")
            + FAULT.format(time=20.0, unit="elevator", type="ok", extra=""))
    s = load_scenario(write(tmp_path, text))
    assert [(f.time_s, f.unit, f.type) for f in s.faults] == [
        (3.0, "elevator", "stuck"), (12.0, "gyro", "wrong"), (20.0, "elevator", "ok")]
    assert s.faults[0].instance == 1 and s.faults[1].clear_time_s == 14.0


def test_invalid_toml(tmp_path):
    fails(tmp_path, "seed = = 1\n", "not valid TOML")


# Bad files that loaded before and then diverged, crashed or never ended in flight (issue 12
# point 5): each is refused at load, naming the field.
ACCEPTED_BEFORE = {
    # the trim needs Φ = 8.76 > 1.2: the flight diverged with exit 0
    "altitude below the envelope": (MINIMAL + "[initial]\naltitude_ft = -1000.0\n",
                                    ["[initial] altitude_ft = -1000", "Φ = 8.76",
                                     "altitude_ft 41", "to 111"]),
    # no trim at all: a PlantError traceback after `hfv run` made its folder
    "altitude far above": (MINIMAL + "[initial]\naltitude_ft = 1e9\n",
                           ["[initial] altitude_ft = 1e+09", "no trim"]),
    "speed far above": (MINIMAL + "[initial]\nspeed_fps = 1e9\n",
                        ["[initial]", "speed_fps = 1e+09", "Φ ="]),
    "elevator limit below the trim": (MINIMAL + "[actuators]\nelevator_limit_deg = 5.0\n",
                                      ["[initial]", "δe = 12.5°", "±5°"]),
    "throttle limit below the trim": (MINIMAL + "[actuators]\nphi_max = 0.2\n",
                                      ["[initial]", "Φ = 0.268", "[0, 0.2]"]),
    # a flight that never ends
    "duration 1e300": ("seed = 1\nduration_s = 1e300\n", ["duration_s must be <= 86400"]),
    "lockstep timeout 1e300": (MINIMAL + "lockstep_timeout_s = 1e300\n",
                               ["lockstep_timeout_s must be <= 60"]),
    # OverflowError / MemoryError building the plant
    "sensor delay buffer 1e300 s": (MINIMAL + "[sensors]\nmax_delay_s = 1e300\n",
                                    ["[sensors] max_delay_s must be <= 60"]),
    "elevator delay 1e9 s": (MINIMAL + "[hidden_effects]\nelevator_delay_s = 1e9\n",
                             ["[hidden_effects] elevator_delay_s must be <= 1"]),
    # float32 overflow in the sensor encoder or the fault command
    "accelerometer noise 1e300": (MINIMAL + "[sensors.imu]\naccel_noise = 1e300\n",
                                  ["[sensors.imu] accel_noise must be within ±1e+12"]),
    "accelerometer bias 1e300": (MINIMAL + "[sensors.imu]\naccel_bias = [1e300, 0, 0]\n",
                                 ["[sensors.imu] accel_bias must be within ±1e+12"]),
    "bias fault 1e300": (fault_file(unit="accel", type="wrong", extra="severity = 1e300"),
                         ["[[faults]] #1 severity must be within ±1e+12"]),
    "altitude step 1e300": (MINIMAL + "[commands]\naltitude_steps = [[3.0, 1e300]]\n",
                            ["[commands] altitude_steps[0] step_ft must be within"]),
    "fault instance beyond param3": (fault_file(extra="severity = 0.6\ninstance = 256"),
                                     ["[[faults]] #1 instance must be <= 255"]),
    # actuator positions the wire cannot carry
    "throttle limit beyond the wire": (MINIMAL + "[actuators]\nphi_max = 100.0\n",
                                       ["[actuators] phi_max must be <= 1.2"]),
    "negative throttle limit": (MINIMAL + "[actuators]\nphi_min = -5.0\n",
                                ["[actuators] phi_min must be >= 0"]),
    "elevator limit beyond the wire": (MINIMAL + "[actuators]\nelevator_limit_deg = 90.0\n",
                                       ["[actuators] elevator_limit_deg must be <= 30"]),
}


@pytest.mark.parametrize("case", sorted(ACCEPTED_BEFORE))
def test_bad_file_accepted_before_is_refused_naming_the_field(tmp_path, case):
    text, fragments = ACCEPTED_BEFORE[case]
    fails(tmp_path, text, *fragments)


def test_refused_start_gives_the_trimmable_envelope(tmp_path):
    """The message names where this vehicle trims: at 7702.08 ft/s, altitudes between the
    throttle limit (Φ = 1.2) and the elevator limit (30°); both ends are trims within the
    limits and 1 000 ft beyond each is not."""
    import re

    from hil import trim
    from hil.parameters import nominal

    message = fails(tmp_path, MINIMAL + "[initial]\naltitude_ft = -1000.0\n", "span")
    low, high = map(float, re.search(r"altitude_ft (\d+) to (\d+)", message).groups())
    vehicle = nominal()
    limits = (0.0, 1.2, math.radians(30.0))

    def flyable(h):
        return trim.limits_problem(trim.trim(h, 7702.08, vehicle), *limits) is None

    assert 30_000 < low < 60_000 < 85_000 < 100_000 < high < 150_000
    assert flyable(low) and flyable(high)
    assert not flyable(low - 1000.0) and not flyable(high + 1000.0)


def test_bounds_are_inclusive_and_the_wire_limits_match_the_wire(tmp_path):
    wire = pytest.importorskip("hil.wire")
    s = load_scenario(write(tmp_path, "seed = 1\nduration_s = 86400.0\nlockstep_timeout_s = 60\n"
                            "[actuators]\nphi_max = 1.2\nelevator_limit_deg = 30.0\n"))
    assert (s.duration_s, s.lockstep_timeout_s) == (86_400.0, 60.0)
    assert scenario_mod.WIRE_PHI_RANGE == (0.0, wire.PHI_FULL_SCALE)
    assert math.radians(scenario_mod.WIRE_ELEVATOR_LIMIT_DEG) == pytest.approx(
        wire.ELEVATOR_FULL_SCALE)


# ------------------------------------------------------------------ reference model


@pytest.mark.parametrize("zeta", [0.5, 0.9, 1.0, 1.5])
def test_step_response_matches_ode(zeta):
    omega = 0.3

    def rhs(_t, y):
        # ÿ = ω²(1 − y) − 2ζω ẏ: the unit-step response of ω²/(s² + 2ζωs + ω²).
        return [y[1], omega**2 * (1.0 - y[0]) - 2.0 * zeta * omega * y[1]]

    times = np.array([0.5, 2.0, 5.0, 10.0, 25.0])
    sol = solve_ivp(rhs, (0.0, 25.0), [0.0, 0.0], t_eval=times, rtol=1e-11, atol=1e-13)
    s, sd, sdd = step_response(omega, zeta, times)
    np.testing.assert_allclose(s, sol.y[0], atol=1e-9)
    np.testing.assert_allclose(sd, sol.y[1], atol=1e-9)
    np.testing.assert_allclose(sdd, [rhs(0, y)[1] for y in sol.y.T], atol=1e-9)


def test_step_response_near_critical_damping_is_continuous():
    tau = np.linspace(0.0, 30.0, 61)
    for z in (1.0 - 1e-5, 1.0 + 1e-5):
        np.testing.assert_allclose(step_response(0.3, z, tau)[0],
                                   step_response(0.3, 1.0, tau)[0], atol=1e-5)


def test_reference_starts_at_initial_value_with_zero_slope():
    s = load_scenario("paper")
    r0 = reference_commands(s, 0.0)
    assert r0.altitude_ft == 85_000.0 and r0.speed_fps == 7702.08
    assert r0.altitude_rate_fps == 0.0 and r0.speed_rate_fps2 == 0.0
    before = reference_commands(parse_scenario(
        {"seed": 1, "duration_s": 30, "commands": {"step_time_s": 5.0}}), 4.0)
    assert (before.altitude_ft, before.altitude_rate_fps, before.altitude_accel_fps2) == (
        85_000.0, 0.0, 0.0)
    assert isinstance(r0.altitude_ft, float)


def test_reference_reaches_step_by_settling_time():
    s = load_scenario("paper")
    for ref, step, get in (
        (s.commands.altitude_reference, 1000.0, lambda r: r.altitude_ft - 85_000.0),
        (s.commands.speed_reference, 100.0, lambda r: r.speed_fps - 7702.08),
    ):
        # 1 % settling time of the envelope e^(−ζωt)/√(1−ζ²) bounds the error.
        w, z = ref.omega_rad_s, ref.zeta
        t_settle = math.log(100.0 / math.sqrt(1.0 - z * z)) / (z * w)
        t = np.linspace(t_settle, t_settle + 60.0, 200)
        err = np.abs(get(reference_commands(s, t)) - step)
        assert np.all(err <= 0.01 * step)
    # The paper's altitude reference is within 1 % before the end of the flight.
    assert abs(reference_commands(s, 30.0).altitude_ft - 86_000.0) < 10.0


def test_reference_matches_numerical_integration():
    s = load_scenario("paper")
    w, z = s.commands.altitude_reference.omega_rad_s, s.commands.altitude_reference.zeta
    h0, dh = s.initial.altitude_ft, s.commands.altitude_step_ft

    def rhs(_t, y):
        return [y[1], w * w * (h0 + dh - y[0]) - 2.0 * z * w * y[1]]

    times = np.array([1.0, 5.0, 10.0, 20.0, 29.0])
    sol = solve_ivp(rhs, (0.0, 30.0), [h0, 0.0], t_eval=times, rtol=1e-12, atol=1e-9)
    r = reference_commands(s, times)
    np.testing.assert_allclose(r.altitude_ft, sol.y[0], atol=1e-5)
    np.testing.assert_allclose(r.altitude_rate_fps, sol.y[1], atol=1e-6)


def test_step_response_rejects_bad_model():
    with pytest.raises(ValueError):
        step_response(0.0, 0.9, 1.0)


def test_scenario_module_imports_no_clock_or_sockets():
    source = open(scenario_mod.__file__, encoding="utf-8").read()
    for forbidden in ("import time", "import socket", "pymavlink"):
        assert forbidden not in source


def test_mission_round_trips_through_json_and_carries_no_truth():
    import json

    from hil.mission import Mission

    scenario = load_scenario("hidden_effects")
    mission = Mission.of(scenario)
    text = json.dumps(mission.to_dict())
    assert set(mission.to_dict()) == {"name", "duration_s", "initial", "commands"}
    assert "CM_q" not in text and "damage" not in text and "severity" not in text
    back = Mission.from_dict(json.loads(text))
    assert back == mission
    ref_a = reference_commands(scenario, 7.0)
    ref_b = reference_commands(back, 7.0)
    assert ref_a == ref_b
    with pytest.raises(ValueError, match="initial"):
        Mission.from_dict({"name": "x", "duration_s": 1.0,
                           "commands": mission.to_dict()["commands"]})
