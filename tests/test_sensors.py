"""Sensor models: ideal outputs, noise statistics, multi-rate sampling, faults, determinism."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hil import atmosphere
from hil import sensors as sensors_mod
from hil.parameters import AtmosphereParameters
from hil.sensors import (
    FULL_SCALE,
    AirDataConfig,
    ImuConfig,
    NavigationConfig,
    SensorConfig,
    SensorFault,
    SensorFaultType,
    SensorModels,
    SensorTruth,
    SensorUnit,
    decimation,
    is_due,
)
from hil.state import S
from tests.test_sim_wire import _same as _same_bits

ATM = AtmosphereParameters()
FRAME_US = 4000
F = SensorFaultType
U = SensorUnit


def truth_at(k: int) -> SensorTruth:
    """A smooth, time-varying truth so that held or delayed values are distinguishable."""
    t = k * FRAME_US / 1e6
    x = np.zeros(9)
    x[S.H] = 85_000.0 + 50.0 * t
    x[S.V] = 7702.08 + 2.0 * t
    x[S.ALPHA] = math.radians(1.644) + 0.002 * math.sin(t)
    x[S.THETA] = x[S.ALPHA] + 0.0065 + 0.001 * t
    x[S.Q] = 0.01 * math.sin(2.0 * t)
    return SensorTruth(
        t_us=k * FRAME_US,
        frame_index=k,
        state=x,
        specific_force_b=np.array([0.5 + 0.1 * t, 0.0, -32.0 - 0.2 * t]),
        north_position=7702.08 * t,
        phi=0.268 + 0.001 * t,
        elevator=math.radians(12.54) + 0.001 * t,
        phi_command=0.27,
        elevator_command=math.radians(12.6),
        saturation=0,
    )


def run(models: SensorModels, frames, faults_at=lambda k: {}):
    return [models.sample(truth_at(k), faults_at(k)) for k in frames]


def models(seed: int = 1, **config) -> SensorModels:
    return SensorModels(SensorConfig(**config), ATM, np.random.default_rng(seed))


def fast_config(**overrides) -> dict:
    """Every stream at the frame rate, for statistics over many samples."""
    cfg = dict(
        air_data=AirDataConfig(rate_hz=250),
        navigation=NavigationConfig(rate_hz=250),
    )
    cfg.update(overrides)
    return cfg


# ------------------------------------------------------------------ ideal sensors


def test_noise_off_outputs_equal_truth():
    m = models(enabled=False)
    for k in (0, 5, 10, 125):
        truth = truth_at(k)
        frame = m.sample(truth, {})
        x = truth.state
        h, V, alpha, theta, q = x[S.H], x[S.V], x[S.ALPHA], x[S.THETA], x[S.Q]
        assert frame.t_us == truth.t_us
        np.testing.assert_array_equal(frame.imu.rate_b, [0.0, q, 0.0])
        np.testing.assert_array_equal(frame.imu.specific_force_b, truth.specific_force_b)
        # Air data: pressure altitude is h, Mach from the pitot is the true Mach.
        air = frame.air
        assert air.pressure_altitude == pytest.approx(h, abs=1e-6)
        assert air.static_pressure == pytest.approx(atmosphere.static_pressure(h, ATM))
        mach = atmosphere.mach_from_pitot(air.pitot_minus_static + air.static_pressure,
                                          air.static_pressure)
        assert mach == pytest.approx(atmosphere.mach(V, h, ATM), rel=1e-10)
        assert air.temperature == pytest.approx(ATM.temperature)
        # Navigation: z = −h, v = V(cos γ, 0, −sin γ), γ = θ − α.
        nav = frame.nav
        gamma = theta - alpha
        np.testing.assert_allclose(nav.position_ned, [truth.north_position, 0.0, -h])
        np.testing.assert_allclose(nav.velocity_ned,
                                   [V * math.cos(gamma), 0.0, -V * math.sin(gamma)])
        assert nav.pitch == theta
        np.testing.assert_array_equal(nav.rate_b, [0.0, q, 0.0])
        act = frame.actuators
        assert (act.elevator, act.phi) == (truth.elevator, truth.phi)
        assert (act.elevator_command, act.phi_command) == (truth.elevator_command,
                                                           truth.phi_command)
        assert act.saturation == truth.saturation
    assert all(np.all(b == 0.0) for b in m.biases.values())


# ------------------------------------------------------------------ noise


def test_noise_std_matches_configured_sigma():
    n = 20_000
    m = models(seed=7, **fast_config())
    truth = truth_at(0)
    cfg = m.config
    rows = {"gyro": [], "accel": [], "p": [], "qc": [], "T": [], "pos": [], "vel": [],
            "pitch": [], "nrate": [], "de": [], "phi": []}
    ideal = sensors_mod.ideal_measurements(truth, ATM)
    for k in range(n):
        f = m.sample(dataclasses.replace(truth, frame_index=k, t_us=k * FRAME_US), {})
        rows["gyro"].append(f.imu.rate_b)
        rows["accel"].append(f.imu.specific_force_b)
        rows["p"].append(f.air.static_pressure)
        rows["qc"].append(f.air.pitot_minus_static)
        rows["T"].append(f.air.temperature)
        rows["pos"].append(f.nav.position_ned)
        rows["vel"].append(f.nav.velocity_ned)
        rows["pitch"].append(f.nav.pitch)
        rows["nrate"].append(f.nav.rate_b)
        rows["de"].append(f.actuators.elevator)
        rows["phi"].append(f.actuators.phi)
    p, qc = ideal[U.AIR_DATA][0], ideal[U.AIR_DATA][1]
    expected = {
        "gyro": cfg.imu.gyro_noise,
        "accel": cfg.imu.accel_noise,
        "p": cfg.air_data.static_pressure_noise_rel * p,
        "qc": cfg.air_data.pitot_noise_rel * qc,
        "T": cfg.air_data.temperature_noise,
        "pos": cfg.navigation.position_noise,
        "vel": cfg.navigation.velocity_noise,
        "pitch": cfg.navigation.pitch_noise,
        "nrate": cfg.navigation.rate_noise,
        "de": cfg.actuators.elevator_noise,
        "phi": cfg.actuators.phi_noise,
    }
    for name, sigma in expected.items():
        std = np.std(np.asarray(rows[name]), axis=0, ddof=1)
        np.testing.assert_allclose(std, sigma, rtol=0.03, err_msg=name)
    # Constant bias: the mean is truth + bias (to within σ/√n).
    bias = m.biases
    mean_gyro = np.mean(rows["gyro"], axis=0)
    np.testing.assert_allclose(mean_gyro - ideal[U.GYRO], bias[U.GYRO],
                               atol=4 * cfg.imu.gyro_noise / math.sqrt(n))


def test_configured_bias_is_applied():
    m = models(enabled=True, imu=ImuConfig(gyro_bias=(0.0, 1e-3, 0.0), gyro_bias_sigma=0.0,
                                           gyro_noise=0.0))
    frame = m.sample(truth_at(0), {})
    assert frame.imu.rate_b[1] == pytest.approx(truth_at(0).state[S.Q] + 1e-3)


def test_same_seed_same_frames_different_seed_differs():
    a = run(models(seed=3), range(300))
    b = run(models(seed=3), range(300))
    c = run(models(seed=4), range(300))
    for fa, fb in zip(a, b, strict=True):
        assert fa.t_us == fb.t_us
        for name in ("imu", "air", "nav", "actuators"):
            sa, sb = getattr(fa, name), getattr(fb, name)
            assert (sa is None) == (sb is None)
            for field in dataclasses.fields(sa) if sa is not None else ():
                np.testing.assert_array_equal(getattr(sa, field.name), getattr(sb, field.name))
    assert any(repr(fa) != repr(fc) for fa, fc in zip(a, c, strict=True))


# ------------------------------------------------------------------ rates


def test_rates_over_one_second():
    frames = run(models(), range(250))
    assert sum(f.imu is not None for f in frames) == 250
    assert sum(f.air is not None for f in frames) == 50
    assert sum(f.nav is not None for f in frames) == 50
    assert sum(f.actuators is not None for f in frames) == 250
    # Due on frames 0, 5, 10, …
    assert [k for k, f in enumerate(frames) if f.air is not None][:3] == [0, 5, 10]
    assert SensorConfig().frame_period_us == 4000


def test_rate_must_divide_frame_rate():
    with pytest.raises(ValueError, match="divide"):
        SensorConfig(air_data=AirDataConfig(rate_hz=60))
    with pytest.raises(ValueError, match="positive integer"):
        SensorConfig(imu=ImuConfig(rate_hz=0))
    assert decimation(50, 250) == 5
    assert is_due(10, 50) and not is_due(11, 50)


def test_negative_sigma_rejected():
    with pytest.raises(ValueError, match="gyro_noise"):
        SensorConfig(imu=ImuConfig(gyro_noise=-1.0))


# ------------------------------------------------------------------ faults


def faults_between(unit, fault, start, stop=None):
    return lambda k: {unit: fault} if k >= start and (stop is None or k < stop) else {}


def test_stuck_holds_last_output_then_clear_restores():
    healthy = run(models(), range(500))
    faulty = run(models(), range(500), faults_between(U.NAVIGATION, SensorFault(F.STUCK), 100,
                                                      300))
    held = healthy[95].nav  # last nav output before frame 100
    for f in faulty[100:300]:
        if f.nav is not None:
            np.testing.assert_array_equal(f.nav.position_ned, held.position_ned)
            assert f.nav.pitch == held.pitch
    assert faulty[150].nav.t_us == faulty[150].t_us  # fresh time stamp, stale value
    # After clearing, the output is exactly the fault-free output (independent noise streams).
    for fh, ff in zip(healthy[300:], faulty[300:], strict=True):
        assert repr(fh) == repr(ff)


def test_off_gives_none_and_shared_imu_uses_nan():
    m = models()
    f = m.sample(truth_at(0), {U.AIR_DATA: SensorFault(F.OFF)})
    assert f.air is None and f.nav is not None
    f = m.sample(truth_at(1), {U.GYRO: SensorFault(F.OFF)})
    assert np.all(np.isnan(f.imu.rate_b)) and np.all(np.isfinite(f.imu.specific_force_b))
    f = m.sample(truth_at(2), {U.GYRO: SensorFault(F.OFF), U.ACCEL: SensorFault(F.OFF)})
    assert f.imu is None
    f = m.sample(truth_at(3), {U.ACTUATOR_POSITION: SensorFault(F.OFF)})
    assert f.actuators is None
    f = m.sample(truth_at(5), {U.GYRO: SensorFault(F.OK)})
    assert np.all(np.isfinite(f.imu.rate_b)) and f.air is not None


@pytest.mark.parametrize(
    "unit, severity, extract",
    [
        (U.GYRO, 2e-3, lambda f: f.imu.rate_b),
        (U.ACCEL, 1.5, lambda f: f.imu.specific_force_b),
        (U.AIR_DATA, 0.5, lambda f: np.array([f.air.static_pressure])),
        (U.NAVIGATION, 30.0, lambda f: f.nav.position_ned),
        (U.ACTUATOR_POSITION, 0.01, lambda f: np.array([f.actuators.elevator])),
    ],
)
def test_wrong_shifts_output_by_severity(unit, severity, extract):
    healthy = run(models(), range(250))
    faulty = run(models(), range(250), faults_between(unit, SensorFault(F.WRONG, severity), 0))
    pairs = [(extract(h), extract(f)) for h, f in zip(healthy, faulty, strict=True)
             if extract_ok(h, unit)]
    diffs = np.array([f - h for h, f in pairs])
    np.testing.assert_allclose(diffs.mean(axis=0), severity, rtol=1e-9)


def extract_ok(frame, unit) -> bool:
    return {U.GYRO: frame.imu, U.ACCEL: frame.imu, U.AIR_DATA: frame.air,
            U.NAVIGATION: frame.nav, U.ACTUATOR_POSITION: frame.actuators}[unit] is not None


def test_wrong_static_pressure_moves_pressure_altitude_consistently():
    m = models(enabled=False)
    f = m.sample(truth_at(0), {U.AIR_DATA: SensorFault(F.WRONG, 1.0)})
    assert f.air.pressure_altitude == pytest.approx(
        atmosphere.pressure_altitude(f.air.static_pressure, ATM))
    assert f.air.pressure_altitude < truth_at(0).state[S.H] - 100.0


def test_wrong_mean_shift_with_noise():
    n = 5000
    m = models(seed=11)
    out = run(m, range(n), faults_between(U.GYRO, SensorFault(F.WRONG, 1e-3), 0))
    q_err = np.array([f.imu.rate_b[1] - truth_at(k).state[S.Q] for k, f in enumerate(out)])
    bias = m.biases[U.GYRO][1]
    sigma = m.config.imu.gyro_noise
    assert q_err.mean() == pytest.approx(1e-3 + bias, abs=4 * sigma / math.sqrt(n))


def test_delayed_output_equals_earlier_truth():
    delay_s = 0.1  # 5 nav samples, 25 frames
    m = models(enabled=False)
    out = run(m, range(400), faults_between(U.NAVIGATION, SensorFault(F.DELAYED, delay_s), 200))
    lag = int(round(delay_s * 250))
    for k in range(200, 400, 5):
        earlier = truth_at(k - lag)
        np.testing.assert_allclose(out[k].nav.position_ned,
                                   [earlier.north_position, 0.0, -earlier.state[S.H]])
        assert out[k].nav.t_us == k * FRAME_US
    # IMU delayed by 3 frames.
    m = models(enabled=False)
    out = run(m, range(50), faults_between(U.GYRO, SensorFault(F.DELAYED, 0.012), 10))
    for k in range(10, 50):
        assert out[k].imu.rate_b[1] == truth_at(k - 3).state[S.Q]


def test_delayed_before_history_gives_none_and_limit_enforced():
    m = models(enabled=False)
    f = m.sample(truth_at(0), {U.NAVIGATION: SensorFault(F.DELAYED, 0.1)})
    assert f.nav is None
    with pytest.raises(ValueError, match="max_delay_s"):
        m.sample(truth_at(5), {U.NAVIGATION: SensorFault(F.DELAYED, 5.0)})


def test_slow_reduces_rate():
    out = run(models(), range(250), faults_between(U.GYRO, SensorFault(F.SLOW, 5), 0))
    assert sum(np.all(np.isfinite(f.imu.rate_b)) for f in out) == 50
    out = run(models(), range(250), faults_between(U.AIR_DATA, SensorFault(F.SLOW, 2), 0))
    assert sum(f.air is not None for f in out) == 25


def test_intermittent_drops_configured_fraction():
    out = run(models(), range(5000),
              faults_between(U.ACTUATOR_POSITION, SensorFault(F.INTERMITTENT, 0.3), 0))
    dropped = sum(f.actuators is None for f in out) / len(out)
    assert dropped == pytest.approx(0.3, abs=0.03)


def test_garbage_is_far_from_truth_and_within_full_scale():
    out = run(models(), range(500), faults_between(U.ACCEL, SensorFault(F.GARBAGE), 0))
    err = np.array([f.imu.specific_force_b - truth_at(k).specific_force_b
                    for k, f in enumerate(out)])
    assert np.mean(np.abs(err)) > 100 * SensorConfig().imu.accel_noise
    lo, hi = FULL_SCALE[U.ACCEL]
    values = np.array([f.imu.specific_force_b for f in out])
    assert np.all(values >= lo) and np.all(values <= hi)


def test_every_fault_clears_back_to_healthy_output():
    severities = {F.OFF: 0.0, F.STUCK: 0.0, F.GARBAGE: 1.0, F.WRONG: 1.0, F.SLOW: 3.0,
                  F.DELAYED: 0.04, F.INTERMITTENT: 0.5}
    healthy = run(models(seed=5), range(200))
    for unit in SensorUnit:
        for kind, sev in severities.items():
            faulty = run(models(seed=5), range(200),
                         faults_between(unit, SensorFault(kind, sev), 50, 100))
            assert any(repr(h) != repr(f) for h, f in zip(healthy[50:100], faulty[50:100],
                                                          strict=True)), (unit, kind)
            for h, f in zip(healthy[100:], faulty[100:], strict=True):
                assert repr(h) == repr(f), (unit, kind)


def test_fault_randomness_is_reproducible():
    fault = faults_between(U.AIR_DATA, SensorFault(F.INTERMITTENT, 0.5), 0)
    a = run(models(seed=9), range(500), fault)
    b = run(models(seed=9), range(500), fault)
    assert [f.air is None for f in a] == [f.air is None for f in b]


def test_sensor_fault_validation():
    with pytest.raises(ValueError, match="integer"):
        SensorFault(F.SLOW, 2.5)
    with pytest.raises(ValueError, match="probability"):
        SensorFault(F.INTERMITTENT, 1.5)
    with pytest.raises(ValueError, match="delay"):
        SensorFault(F.DELAYED, -1.0)
    with pytest.raises(ValueError, match="finite"):
        SensorFault(F.WRONG, math.inf)
    assert SensorFault("wrong", 1).type is F.WRONG
    assert SensorUnit("air_data") is U.AIR_DATA


def test_truth_shapes_checked():
    with pytest.raises(ValueError, match="state"):
        dataclasses.replace(truth_at(0), state=np.zeros(8))
    with pytest.raises(ValueError, match="specific_force_b"):
        dataclasses.replace(truth_at(0), specific_force_b=np.zeros(2))


def test_core_module_imports_no_wall_clock_or_sockets():
    source = open(sensors_mod.__file__, encoding="utf-8").read()
    for forbidden in ("import time", "import socket", "pymavlink", "random.seed",
                      "np.random.rand("):
        assert forbidden not in source


# ----------------------------------------------------------------------------- fast forms


def _random_truth(rng, k: int) -> SensorTruth:
    x = np.zeros(9)
    x[S.H] = rng.uniform(60_000.0, 110_000.0)
    x[S.V] = rng.uniform(300.0, 9_000.0)  # subsonic to Mach 9: both pitot branches
    x[S.ALPHA], x[S.THETA] = rng.uniform(-0.2, 0.2, 2)
    x[S.Q:] = rng.normal(0.0, 0.05, 5)
    return SensorTruth(t_us=k * FRAME_US, frame_index=k, state=x,
                       specific_force_b=rng.normal(0.0, 30.0, 3),
                       north_position=rng.uniform(0.0, 3e5), phi=rng.uniform(0.0, 1.2),
                       elevator=rng.uniform(-0.5, 0.5), phi_command=0.3, elevator_command=0.1)


def test_ideal_channels_equal_ideal_measurements():
    rng = np.random.default_rng(5)
    for k in range(500):
        truth = _random_truth(rng, k)
        ideal = sensors_mod.ideal_measurements(truth, ATM)
        for unit in SensorUnit:
            fast = sensors_mod.ideal_channels(unit, truth.state.tolist(),
                                              truth.specific_force_b.tolist(),
                                              truth.north_position, truth.phi, truth.elevator,
                                              ATM)
            assert fast == ideal[unit].tolist(), unit


def test_measurement_is_ideal_plus_bias_plus_sigma_times_the_same_draws():
    """The float form of the noise equals the clear array formula, with the generator's
    draws in the same order: N(0, 1) per channel from the unit's noise stream, then one
    uniform for the drop and one per channel for garbage from its fault stream."""
    import copy

    m = models(seed=3)
    twin = copy.deepcopy(m)  # the same generator states
    rng = np.random.default_rng(2)
    for k in range(50):
        truth = dataclasses.replace(_random_truth(rng, k), frame_index=0)  # all units due
        frame = m.sample(truth, {})
        ideal = sensors_mod.ideal_measurements(truth, ATM)
        expected = {}
        for unit in SensorUnit:
            state = twin._units[unit]
            white = state.noise_rng.standard_normal(ideal[unit].shape)
            state.fault_rng.random()
            state.fault_rng.random(ideal[unit].shape)
            sigma = sensors_mod._noise_sigma(m.config, unit, ideal[unit])
            expected[unit] = ideal[unit] + state.bias + sigma * white
        np.testing.assert_array_equal(frame.imu.rate_b, expected[U.GYRO])
        np.testing.assert_array_equal(frame.imu.specific_force_b, expected[U.ACCEL])
        a = expected[U.AIR_DATA]
        assert (frame.air.static_pressure, frame.air.pitot_minus_static,
                frame.air.temperature) == tuple(a.tolist())
        assert frame.air.pressure_altitude == atmosphere.pressure_altitude(a[0], ATM)
        n = expected[U.NAVIGATION]
        np.testing.assert_array_equal(frame.nav.position_ned, n[0:3])
        np.testing.assert_array_equal(frame.nav.velocity_ned, n[3:6])
        assert frame.nav.pitch == n[6]
        np.testing.assert_array_equal(frame.nav.rate_b, n[7:10])
        p = expected[U.ACTUATOR_POSITION]
        assert (frame.actuators.elevator, frame.actuators.phi) == tuple(p.tolist())


def test_sample_values_equals_sample():
    a, b = models(seed=4), models(seed=4)
    faults = {U.GYRO: SensorFault(F.WRONG, 0.01), U.NAVIGATION: SensorFault(F.DELAYED, 0.04)}
    for k in range(120):
        truth = truth_at(k)
        fa = a.sample(truth, faults if k > 30 else {})
        fb = b.sample_values(truth.t_us, truth.frame_index, truth.state.tolist(),
                             truth.specific_force_b.tolist(), truth.north_position, truth.phi,
                             truth.elevator, truth.phi_command, truth.elevator_command,
                             truth.saturation, faults if k > 30 else {})
        assert fa.t_us == fb.t_us
        for name in ("imu", "air", "nav", "actuators"):
            sa, sb = getattr(fa, name), getattr(fb, name)
            assert (sa is None) == (sb is None)
            for field in dataclasses.fields(sa) if sa is not None else ():
                np.testing.assert_array_equal(getattr(sa, field.name), getattr(sb, field.name))


ALL_FAULTS = [SensorFault(F.OFF), SensorFault(F.STUCK), SensorFault(F.GARBAGE, 0.3),
              SensorFault(F.WRONG, 0.01), SensorFault(F.SLOW, 3.0),
              SensorFault(F.DELAYED, 0.05), SensorFault(F.INTERMITTENT, 0.5),
              SensorFault(F.OK)]


@pytest.mark.parametrize("enabled", [True, False])
def test_readings_give_the_frames_of_sample_values_bit_for_bit(enabled):
    """sample_readings (floats, the plant's per-frame form) + readings_frame equals
    sample_values (the frame form) on the same seed: every fault type on every unit in turn,
    onset and clear, the 50 Hz streams due one frame in five."""
    a, b = models(seed=7, enabled=enabled), models(seed=7, enabled=enabled)
    units = list(SensorUnit)
    for k in range(40 * len(ALL_FAULTS) * 2):
        phase, unit = divmod(k // 40, 2)
        fault = ALL_FAULTS[phase % len(ALL_FAULTS)] if k % 40 >= 8 else None
        faults = {units[(k // 40) % len(units)]: fault} if fault is not None else {}
        t = truth_at(k)
        args = (t.t_us, t.frame_index, t.state.tolist(), t.specific_force_b.tolist(),
                t.north_position, t.phi, t.elevator, t.phi_command, t.elevator_command,
                k % 8)
        frame = a.sample_values(*args, faults)
        readings = b.sample_readings(*args, faults)
        assert isinstance(readings, sensors_mod.SensorReadings)
        _same_bits(sensors_mod.readings_frame(readings), frame, f"frame {k}")
