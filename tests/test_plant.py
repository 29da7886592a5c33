"""The plant core: trim start, determinism, actuators, faults and hidden effects."""

import dataclasses
import math

import numpy as np
import pytest

from hil import aerodynamics
from hil.effects import HiddenEffects
from hil.faults import UnsupportedFault
from hil.measurements import ActuatorCommand, ActuatorSaturation
from hil.parameters import nominal
from hil.plant import Plant
from hil.scenario import load_scenario
from hil.sensors import SensorConfig, readings_frame
from hil.state import S, U


def _scenario(**changes):
    base = load_scenario("paper")
    return dataclasses.replace(base, **changes)


def _quiet(**changes):
    """The paper's scenario without sensor noise and without scheduled faults."""
    return _scenario(sensors=SensorConfig(enabled=False), faults=(), **changes)


def _hold(plant, seconds, phi=None, elevator=None):
    for _ in range(int(round(seconds * 1e6 / plant.frame_period_us))):
        plant.sense()
        cmd = plant.initial_trim.inputs
        plant.step(ActuatorCommand(plant.t_us, cmd[0] if phi is None else phi,
                                   cmd[1] if elevator is None else elevator))


def test_plant_starts_in_trim_and_stays_there_for_a_second():
    plant = Plant(_quiet())
    x0 = plant.state
    assert math.degrees(x0[S.ALPHA]) == pytest.approx(1.644, abs=1e-3)
    _hold(plant, 1.0)
    assert plant.t_us == 1_000_000 and plant.counters.frames == 250
    # the short period is unstable (+1.7 rad/s): only round-off can grow, e^1.7 ≈ 5.5
    assert abs(plant.state[S.ALPHA] - x0[S.ALPHA]) < 1e-9
    assert abs(plant.state[S.H] - x0[S.H]) < 1e-6


def test_same_scenario_same_commands_give_identical_flights():
    def fly():
        plant = Plant(_scenario())
        frames = []
        for k in range(300):
            frames.append(plant.sense())
            de = plant.initial_trim.inputs[1] + math.radians(0.2) * math.sin(0.05 * k)
            plant.step(ActuatorCommand(plant.t_us, plant.initial_trim.inputs[0], de))
        return plant.state, frames

    (xa, fa), (xb, fb) = fly(), fly()
    np.testing.assert_array_equal(xa, xb)
    for a, b in zip(fa, fb, strict=True):
        np.testing.assert_array_equal(a.imu.specific_force_b, b.imu.specific_force_b)


def test_scheduled_table1_damage_applies_at_its_time():
    plant = Plant(_scenario(sensors=SensorConfig(enabled=False)))
    assert any(f.unit == "airframe" and f.time_s == 10.0 for f in plant.scenario.faults)
    _hold(plant, 9.996)
    np.testing.assert_array_equal(plant.truth().aero, nominal().aero.as_array())
    _hold(plant, 0.004)
    assert plant.t_us == 10_000_000
    np.testing.assert_allclose(plant.truth().aero, 0.6 * nominal().aero.as_array(), rtol=1e-15)
    assert plant.fault_log[-1][:3] == (10_000_000, "airframe", "damage")


def test_elevator_servo_lag_rate_limit_and_position_limit():
    plant = Plant(_quiet())
    de0 = plant.actuator_positions[U.ELEVATOR]
    _hold(plant, 0.02, elevator=de0 + math.radians(10.0))
    # at 100 °/s the servo moves at most 2° in 20 ms (its lag alone would move 6.3°)
    moved = math.degrees(plant.actuator_positions[U.ELEVATOR] - de0)
    assert moved == pytest.approx(2.0, abs=0.01)
    assert plant.sense().actuators.saturation & ActuatorSaturation.ELEVATOR_RATE
    plant2 = Plant(_quiet())
    _hold(plant2, 1.0, elevator=math.radians(45.0))
    assert plant2.actuator_positions[U.ELEVATOR] == pytest.approx(math.radians(30.0), abs=1e-9)
    sample = plant2.sense().actuators
    assert sample.saturation & ActuatorSaturation.ELEVATOR_POSITION
    assert sample.elevator_command == pytest.approx(math.radians(30.0))


def test_engine_lag_time_constant():
    plant = Plant(_quiet())
    phi0 = plant.actuator_positions[U.PHI]
    _hold(plant, 0.1, phi=phi0 + 0.1)  # one time constant
    assert plant.actuator_positions[U.PHI] - phi0 == pytest.approx(0.1 * (1 - math.exp(-1)),
                                                                   rel=1e-4)


def test_stuck_elevator_holds_and_loss_of_effectiveness_scales_the_aero_input():
    plant = Plant(_quiet())
    plant.inject("elevator", "stuck")
    de0 = plant.actuator_positions[U.ELEVATOR]
    _hold(plant, 0.2, elevator=de0 + math.radians(5.0))
    assert plant.actuator_positions[U.ELEVATOR] == de0
    plant.inject("elevator", "ok")
    plant.inject("elevator", "loss_of_effectiveness", 0.6)
    truth = plant.truth()
    assert truth.inputs[U.ELEVATOR] == pytest.approx(0.6 * plant.actuator_positions[U.ELEVATOR])
    with pytest.raises(UnsupportedFault):
        plant.inject("engine", "stuck")
    with pytest.raises(UnsupportedFault):
        plant.inject("airframe", "damage", float("nan"))


def test_elevator_delay_hidden_effect_delays_the_aerodynamic_input():
    plant = Plant(_quiet(hidden_effects=HiddenEffects(elevator_delay_s=0.02)))
    de0 = plant.actuator_positions[U.ELEVATOR]
    history = []
    for _ in range(20):
        plant.sense()
        plant.step(ActuatorCommand(plant.t_us, plant.initial_trim.inputs[0],
                                   de0 + math.radians(3.0)))
        history.append((plant.actuator_positions[U.ELEVATOR], plant.truth().inputs[U.ELEVATOR]))
    # 20 ms = 10 integration steps = 5 frames: the aero sees the servo of 5 frames ago
    for k in range(5, 20):
        assert history[k][1] == pytest.approx(history[k - 5][0], abs=1e-12)
    assert history[2][1] == pytest.approx(de0)


def test_hidden_cubic_lift_changes_the_truth_and_the_trim():
    effects = HiddenEffects(CL_alpha3=50.0)
    plant = Plant(_quiet(hidden_effects=effects))
    alpha = plant.state[S.ALPHA]
    published_cl = aerodynamics.lift_coefficient(alpha, plant.actuator_positions[U.ELEVATOR],
                                                 nominal().aero)
    # the truth trims at a lower α because the cubic term adds lift
    assert alpha < math.radians(1.644)
    frame = plant.sense()
    assert frame.imu is not None
    lift_needed = 300.0 * 32.17 - plant.initial_trim.thrust * math.sin(alpha)
    qbar_s = 0.5 * 6.7429e-5 * 7702.08**2 * 17.0
    assert lift_needed / qbar_s == pytest.approx(published_cl + 50.0 * alpha**3, rel=1e-8)


# ----------------------------------------------------------------------------- fast form


def _frames_equal(a, b):
    """Two SensorFrames are equal, field by field, arrays bit for bit (NaN equal to NaN)."""
    assert a.t_us == b.t_us
    for name in ("imu", "air", "nav", "actuators"):
        sa, sb = getattr(a, name), getattr(b, name)
        assert (sa is None) == (sb is None), name
        if sa is None:
            continue
        for field in dataclasses.fields(sa):
            va, vb = getattr(sa, field.name), getattr(sb, field.name)
            np.testing.assert_array_equal(va, vb, err_msg=f"{name}.{field.name}")


def _fly_both(scenario, frames, schedule=(), seed=0):
    """Fly the clear form, the float form and the compiled form of the plant with the same
    commands (trim plus a random walk, elevator to its rate limit now and then) and assert
    every sensor frame, every truth sample and the state are equal, bit for bit."""
    plants = [Plant(scenario, fast=False), Plant(scenario, fast=True, compiled=False),
              Plant(scenario, fast=True),
              Plant(scenario, fast=True)]  # sensed by its readings (the hfv sim form)
    for plant in plants:
        for t_us, unit, type_, severity in schedule:
            plant.schedule(t_us, unit, type_, severity)
    rng = np.random.default_rng(seed)
    phi0, de0 = plants[0].initial_trim.inputs
    phi, de = phi0, de0
    for k in range(frames):
        sensed = [p.sense() for p in plants[:3]] + [readings_frame(plants[3].sense_readings())]
        _frames_equal(sensed[0], sensed[1])
        _frames_equal(sensed[0], sensed[2])
        _frames_equal(sensed[0], sensed[3])
        truths = [p.truth() for p in plants]
        for field in dataclasses.fields(truths[0]):
            for other in truths[1:]:
                np.testing.assert_array_equal(getattr(truths[0], field.name),
                                              getattr(other, field.name))
        phi = min(max(phi + 0.01 * rng.standard_normal(), 0.0), 1.3)
        de = de0 + math.radians(2.0) * math.sin(0.02 * k) + math.radians(0.5) * \
            rng.standard_normal()
        command = None if k % 7 == 3 else ActuatorCommand(plants[0].t_us, phi, de)
        for p in plants:
            p.step(command)
        np.testing.assert_array_equal(plants[0]._y, plants[1]._y)
        np.testing.assert_array_equal(plants[0]._y, plants[2]._y)
        np.testing.assert_array_equal(plants[0]._y, plants[3]._y)
    assert plants[0].fault_log == plants[1].fault_log == plants[2].fault_log \
        == plants[3].fault_log
    return plants


@pytest.mark.parametrize("name", ["paper", "hidden_effects", "elevator_delay", "pitch_damping"])
def test_fast_form_flies_bit_for_bit_as_the_clear_form(name):
    scenario = dataclasses.replace(load_scenario(name), faults=())
    _fly_both(scenario, 300)


@pytest.mark.parametrize("faults", [
    [(200_000, "airframe", "damage", 0.6)],  # Table 1
    [(100_000, "elevator", "loss_of_effectiveness", 0.5)],
    [(150_000, "elevator", "stuck", 0.0), (600_000, "elevator", "ok", 0.0)],
    [(100_000, "airframe", "damage", 0.6), (300_000, "airframe", "ok", 0.0),
     (200_000, "gyro", "garbage", 0.5), (250_000, "air_data", "wrong", 20.0),
     (300_000, "navigation", "delayed", 0.1), (350_000, "accel", "intermittent", 0.5)],
], ids=["table1_damage", "elevator_loe", "elevator_stuck_then_ok", "mixed"])
def test_fast_form_equals_the_clear_form_through_faults(faults):
    scenario = dataclasses.replace(load_scenario("hidden_effects"), faults=())
    plants = _fly_both(scenario, 220, schedule=faults, seed=1)
    assert plants[1].fault_log  # the faults were applied


def test_vehicle_in_force_is_built_once_per_fault_change():
    plant = Plant(_quiet())
    assert plant.vehicle is plant.published
    plant.inject("airframe", "damage", 0.6)
    damaged = plant.vehicle
    assert plant.vehicle is damaged  # not rebuilt on every access
    assert damaged.aero == plant.published.aero.scaled(0.6)
    np.testing.assert_array_equal(plant.truth().aero, damaged.aero.as_array())
    plant.inject("airframe", "ok")
    assert plant.vehicle is plant.published


def test_actuator_clip_is_min_max():
    """actuators.clip (the plant's fast form) gives min(max(v, lo), hi), NaN included."""
    from hil.actuators import clip

    rng = np.random.default_rng(0)
    values = np.concatenate([rng.normal(0.0, 2.0, 1000), [0.0, -0.0, 1.0, -1.0, math.nan,
                                                           math.inf, -math.inf]])
    for v in values.tolist():
        expected, got = min(max(v, -1.0), 1.0), clip(v, -1.0, 1.0)
        assert got == expected or (math.isnan(got) and math.isnan(expected))
        assert math.copysign(1.0, got) == math.copysign(1.0, expected)


def test_loss_of_vehicle_of_the_plants_array_is_that_of_its_values():
    """loss_of_vehicle on the plant's float64 array (its per-frame call, a short path for a
    state inside the envelope) gives the reason of the same values as a list, at and across
    every limit, non-finite and overflowing values included."""
    from hil.plant import (
        LOSS_MAX_ALPHA_RAD,
        LOSS_MIN_ALTITUDE_FT,
        LOSS_SPEED_RANGE_FPS,
        loss_of_vehicle,
    )

    trim = [85_000.0, 7702.08, math.radians(1.6), math.radians(1.6), 0.0, 0.0, 0.0, 0.0, 0.0,
            0.5, 0.01, 1.0e5]  # (the plant's 12: the 9 states, Φ, δe, downrange)
    low, high = LOSS_SPEED_RANGE_FPS
    cases = [(None, None)] + [(i, v) for i, values in (
        (0, (LOSS_MIN_ALTITUDE_FT, np.nextafter(LOSS_MIN_ALTITUDE_FT, -1.0), -5.0)),
        (1, (low, np.nextafter(low, 0.0), high, np.nextafter(high, 1e9), 0.0)),
        (2, (LOSS_MAX_ALPHA_RAD, -LOSS_MAX_ALPHA_RAD, np.nextafter(LOSS_MAX_ALPHA_RAD, 9.0))),
        (4, (math.nan, math.inf, -math.inf, 1.7e308)),
        (5, (1.7e308,)), (8, (math.nan,)), (10, (math.nan,)))
        for v in values]
    lost = 0
    for index, value in cases:
        state = list(trim)
        if index is not None:
            state[index] = float(value)
        if index == 5:
            state[6] = 1.7e308  # a finite state whose sum overflows
        reason = loss_of_vehicle(np.array(state))
        assert reason == loss_of_vehicle(state[:9])
        lost += reason is not None
    assert lost == 10
