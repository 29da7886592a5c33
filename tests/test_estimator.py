"""The onboard estimator against plant truth (noise on), its gating, and its algebra.

The plant is used in-process. The test reads the plant's truth; the estimator sees only the
sensor frames. Figures (run with ``-s`` to print them): see ``test_paper_flight_figures``.
"""

import dataclasses
import math
import pickle
from pathlib import Path

import numpy as np
import pytest
from filterpy.kalman import predict as filterpy_predict
from filterpy.kalman import update as filterpy_update
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hfv.responder import TrimHoldController
from hil import atmosphere, dynamics
from hil.measurements import (
    ActuatorSample,
    AirDataSample,
    ImuSample,
    NavSample,
    SensorFrame,
)
from hil.parameters import AtmosphereParameters
from hil.plant import Plant
from hil.scenario import load_scenario
from hil.state import S
from onboard import estimator
from onboard.estimator import (
    E,
    EstimateFlag,
    Estimator,
    EstimatorConfig,
    UpdateStatus,
    airspeed_from_air_data,
    flight_path_model,
    gated_update,
    initial_state,
    ned_acceleration,
    raw_alpha,
    raw_altitude,
    raw_gamma,
    raw_qdot,
    raw_speed,
    step,
)

DT_US = 4000
ANY_STREAM_PROBLEM = (EstimateFlag.GYRO_REJECTED | EstimateFlag.ACCEL_REJECTED
                      | EstimateFlag.NAV_REJECTED | EstimateFlag.AIR_DATA_REJECTED
                      | EstimateFlag.ACTUATOR_REJECTED | EstimateFlag.GYRO_STUCK
                      | EstimateFlag.ACCEL_STUCK | EstimateFlag.NAV_STUCK
                      | EstimateFlag.AIR_DATA_STUCK | EstimateFlag.ACTUATOR_STUCK
                      | EstimateFlag.STREAM_STALE_GYRO | EstimateFlag.STREAM_STALE_ACCEL
                      | EstimateFlag.STREAM_STALE_NAV | EstimateFlag.STREAM_STALE_AIR_DATA
                      | EstimateFlag.STREAM_STALE_ACTUATOR)


def _rms(e):
    return float(np.sqrt(np.mean(np.square(e))))


@dataclasses.dataclass
class Flight:
    frames: list
    estimates: list
    x: np.ndarray  # (n, 9) true state
    qdot: np.ndarray  # (n,) true Q̇ (flexible coupling included)
    t: np.ndarray  # (n,) s

    def series(self, name):
        return np.array([getattr(e, name) for e in self.estimates])

    def flagged(self, flag):
        return np.array([bool(e.flags & flag) for e in self.estimates])


def _truth_frame(plant):
    """Ideal nav and gyro from the plant's truth: what the test controller flies on, so that
    a flight is the same whatever sensor fault the estimator is shown."""
    x = plant.state
    gamma = x[S.THETA] - x[S.ALPHA]
    nav = NavSample(plant.t_us, np.array([0.0, 0.0, -x[S.H]]),
                    np.array([x[S.V] * math.cos(gamma), 0.0, -x[S.V] * math.sin(gamma)]),
                    float(x[S.THETA]), np.array([0.0, x[S.Q], 0.0]))
    imu = ImuSample(plant.t_us, np.zeros(3), np.array([0.0, x[S.Q], 0.0]))
    return SensorFrame(plant.t_us, imu=imu, nav=nav)


def _fly(scenario, seconds, events=(), controller_on_truth=False, config=None):
    """Fly ``scenario`` with hfv.responder's LQR; ``events`` = (t_s, unit, type, severity)
    injected into the plant. The estimator sees every sensor frame."""
    plant = Plant(scenario)
    controller = TrimHoldController(scenario)
    estimator = Estimator(config)
    pending = sorted(events)
    frames, estimates, xs, qdots = [], [], [], []
    for _ in range(int(round(seconds * 1e6 / DT_US))):
        while pending and pending[0][0] * 1e6 <= plant.t_us:
            _, unit, kind, severity = pending.pop(0)
            plant.inject(unit, kind, severity)
        frame = plant.sense()
        truth = plant.truth()
        xs.append(truth.state)
        qdots.append(dynamics.derivative(0.0, truth.state, truth.inputs, plant.vehicle)[S.Q])
        frames.append(frame)
        estimates.append(estimator.update(frame))
        plant.step(controller.command(_truth_frame(plant) if controller_on_truth else frame))
    t = np.array([f.t_us for f in frames]) / 1e6
    return Flight(frames, estimates, np.array(xs), np.array(qdots), t)


@pytest.fixture(scope="module")
def paper_flight():
    """The paper scenario (noise on, Table 1 damage at 10 s) for 15 s, flown by the responder
    on the raw sensor frames."""
    return _fly(load_scenario("paper"), 15.0)


def _figures(flight):
    settled = flight.t >= 0.2
    nav = np.array([f.nav is not None for f in flight.frames]) & settled
    raw_a = np.array([raw_alpha(f) for f in flight.frames])
    raw_qd = np.array([raw_qdot(flight.frames[k - 1] if k else None, f)
                       for k, f in enumerate(flight.frames)])
    x = flight.x
    return {
        "alpha_raw": _rms((raw_a - x[:, S.ALPHA])[nav]),
        "alpha_est_nav_frames": _rms((flight.series("alpha") - x[:, S.ALPHA])[nav]),
        "alpha_est": _rms((flight.series("alpha") - x[:, S.ALPHA])[settled]),
        "qdot_raw": _rms((raw_qd - flight.qdot)[settled]),
        "qdot_est": _rms((flight.series("qdot") - flight.qdot)[settled]),
        "theta": _rms((flight.series("theta") - x[:, S.THETA])[settled]),
        "q": _rms((flight.series("q") - x[:, S.Q])[settled]),
        "gamma": _rms((flight.series("gamma") - (x[:, S.THETA] - x[:, S.ALPHA]))[settled]),
        "h_raw": _rms((np.array([raw_altitude(f) for f in flight.frames]) - x[:, S.H])[nav]),
        "h": _rms((flight.series("h") - x[:, S.H])[settled]),
        "h_max": float(np.max(np.abs(flight.series("h") - x[:, S.H])[settled])),
        "V_raw": _rms((np.array([raw_speed(f) for f in flight.frames]) - x[:, S.V])[nav]),
        "V": _rms((flight.series("V") - x[:, S.V])[settled]),
        "V_max": float(np.max(np.abs(flight.series("V") - x[:, S.V])[settled])),
    }


# --------------------------------------------------------------------------- accuracy


def test_paper_flight_figures(paper_flight):
    fig = _figures(paper_flight)
    print("\npaper scenario, 15 s, noise on (RMS unless max):")
    for k, v in fig.items():
        print(f"  {k:22s} {v:.4g}")
    # the targets: 3x better than the raw sensors for α and Q̇
    assert fig["alpha_raw"] / fig["alpha_est_nav_frames"] >= 3.0
    assert fig["qdot_raw"] / fig["qdot_est"] >= 3.0
    # what this design achieves (measured 6.7x and 10.8x), with margin
    assert fig["alpha_est"] < 2.5e-5  # rad (raw: 1.1e-4)
    assert fig["qdot_est"] < 0.01  # rad/s² (raw differenced gyro: 0.07)
    assert fig["theta"] < 3e-5 and fig["gamma"] < 1.5e-5
    assert fig["q"] < 1.5e-4  # rad/s (gyro noise 2e-4 per sample)
    # h and V: stated bounds (raw navigation: 3 ft and 0.3 ft/s)
    assert fig["h"] < 0.5 and fig["h_max"] < 1.5  # ft
    assert fig["V"] < 0.1 and fig["V_max"] < 0.3  # ft/s


def test_qdot_follows_the_table1_damage_step_without_lag_worth_mentioning(paper_flight):
    f = paper_flight
    k = int(np.searchsorted(f.t, 10.0))
    step_size = f.qdot[k] - f.qdot[k - 1]
    assert step_size > 0.02  # the damage steps Q̇ by ~0.025 rad/s²
    err = f.series("qdot") - f.qdot
    # within 20 ms the estimate has taken the step: the error after it is noise-sized
    assert abs(np.mean(err[k + 5:k + 50])) < 0.15 * step_size
    assert _rms(err[k + 5:k + 50]) < 0.01
    # α is not disturbed by the step (the accelerometer step is re-acquired in 12 ms)
    assert np.max(np.abs(f.series("alpha") - f.x[:, S.ALPHA])[k - 10:k + 50]) < 6e-5
    reacquired = f.flagged(EstimateFlag.ACCEL_REACQUIRED)
    assert reacquired[k:k + 4].any() and reacquired.sum() == 1


def test_stated_sigmas_are_honest(paper_flight):
    f = paper_flight
    settled = f.t >= 0.2
    sigma = np.array([e.sigma for e in f.estimates])[settled]
    x = f.x[settled]
    errors = {
        E.H: f.series("h")[settled] - x[:, S.H],
        E.V: f.series("V")[settled] - x[:, S.V],
        E.ALPHA: f.series("alpha")[settled] - x[:, S.ALPHA],
        E.THETA: f.series("theta")[settled] - x[:, S.THETA],
        E.Q: f.series("q")[settled] - x[:, S.Q],
        E.QDOT: f.series("qdot")[settled] - f.qdot[settled],
        E.GAMMA: f.series("gamma")[settled] - (x[:, S.THETA] - x[:, S.ALPHA]),
    }
    for index, error in errors.items():
        ratio = _rms(error) / _rms(sigma[:, index])
        # measured 0.56 (Q̇, conservative) to 1.07 (h)
        assert 0.4 < ratio < 1.5, (index.name, ratio)
        assert np.mean(np.abs(error) > 3.0 * sigma[:, index]) < 0.01, index.name


def test_clean_flight_raises_no_stream_flags(paper_flight):
    flags = np.array([int(e.flags) for e in paper_flight.estimates])
    assert not np.any(flags & int(EstimateFlag.INITIALISING))
    problems = (flags & int(ANY_STREAM_PROBLEM)) != 0
    outside_damage = (paper_flight.t < 10.0) | (paper_flight.t > 10.02)
    # χ² gate at 0.9999: a rare false rejection is allowed, never a stuck or stale stream
    assert np.mean(problems[outside_damage]) < 0.005
    stuck_or_stale = int(EstimateFlag.GYRO_STUCK | EstimateFlag.NAV_STUCK
                         | EstimateFlag.AIR_DATA_STUCK | EstimateFlag.ACCEL_STUCK
                         | EstimateFlag.STREAM_STALE_NAV | EstimateFlag.STREAM_STALE_GYRO
                         | EstimateFlag.STREAM_STALE_AIR_DATA)
    assert not np.any(flags & stuck_or_stale)


def test_covariances_stay_symmetric_psd_along_the_flight(paper_flight):
    for e in paper_flight.estimates[::25]:
        c = e.covariance
        assert c.shape == (7, 7)
        np.testing.assert_allclose(c, c.T, rtol=0, atol=1e-15 * np.abs(c).max())
        assert np.linalg.eigvalsh(c).min() >= -1e-12 * np.abs(c).max()
        assert np.all(np.isfinite(e.specific_force_b)) and e.specific_force_b.shape == (3,)


def test_same_frames_give_identical_estimates_and_class_equals_pure_step(paper_flight):
    frames = paper_flight.frames[:400]
    config = EstimatorConfig()
    state = initial_state(config)
    estimator = Estimator(config)
    for frame, reference in zip(frames, paper_flight.estimates, strict=False):
        state, pure = step(state, frame, config)
        wrapped = estimator.update(frame)
        for e in (pure, wrapped):
            assert e.flags == reference.flags
            np.testing.assert_array_equal(e.rigid_state, reference.rigid_state)
            np.testing.assert_array_equal(e.covariance, reference.covariance)
            assert e.qdot == reference.qdot


def test_nan_channels_never_produce_nan_estimates(paper_flight):
    rng = np.random.default_rng(5)

    def holed(a):
        a = np.array(a, dtype=float)
        a[rng.random(a.shape) < 0.2] = np.nan
        return a

    def maybe(v):
        return math.nan if rng.random() < 0.2 else v

    estimator = Estimator()
    errors = []
    for frame, x in zip(paper_flight.frames[:1500], paper_flight.x, strict=False):
        imu, nav, air, act = frame.imu, frame.nav, frame.air, frame.actuators
        frame = SensorFrame(
            frame.t_us,
            imu=ImuSample(imu.t_us, holed(imu.specific_force_b), holed(imu.rate_b)),
            nav=None if nav is None else NavSample(
                nav.t_us, holed(nav.position_ned), holed(nav.velocity_ned), maybe(nav.pitch),
                holed(nav.rate_b)),
            air=None if air is None else AirDataSample(
                air.t_us, maybe(air.static_pressure), maybe(air.pitot_minus_static),
                maybe(air.pressure_altitude), maybe(air.temperature)),
            actuators=None if act is None else dataclasses.replace(
                act, elevator=maybe(act.elevator), phi=maybe(act.phi)))
        e = estimator.update(frame)
        np.testing.assert_array_equal(e.full_state[:5], e.rigid_state)
        values = np.concatenate([e.rigid_state, [e.qdot, e.gamma, e.hdot, e.elevator, e.phi],
                                 e.specific_force_b, e.covariance.ravel()])
        assert np.all(np.isfinite(values)), e
        errors.append(e.alpha - x[S.ALPHA])
    # a fifth of every channel missing costs little
    assert _rms(errors[50:]) < 3e-5
    # a frame of nothing but NaN streams is coasted through
    e = estimator.update(SensorFrame(paper_flight.frames[1500].t_us,
                                     imu=ImuSample(0, np.full(3, np.nan), np.full(3, np.nan))))
    assert np.all(np.isfinite(e.rigid_state))


def test_frames_through_the_mavlink_wire_give_the_same_quality_and_no_false_stuck(
        paper_flight):
    """float32 on the wire must not create bit-identical repeats (the stuck detector)."""
    from hil import wire

    mav = wire.new_mavlink(wire.ONBOARD)
    estimator = Estimator()
    errors, flags = [], EstimateFlag.NONE
    for frame, x in zip(paper_flight.frames[:750], paper_flight.x, strict=False):
        messages = [mav.parse_char(m.pack(mav)) for m in wire.encode_sensor_frame(frame)]
        e = estimator.update(wire.decode_sensor_frame([m for m in messages if m is not None]))
        flags |= e.flags
        errors.append(e.alpha - x[S.ALPHA])
    assert not flags & ANY_STREAM_PROBLEM
    in_process = paper_flight.series("alpha")[50:750] - paper_flight.x[50:750, S.ALPHA]
    assert _rms(errors[50:]) == pytest.approx(_rms(in_process), rel=0.05)


def test_out_of_order_frame_is_ignored(paper_flight):
    estimator = Estimator()
    for frame in paper_flight.frames[:20]:
        last = estimator.update(frame)
    again = estimator.update(paper_flight.frames[10])
    assert again.has(EstimateFlag.OUT_OF_ORDER)
    assert again.t_us == last.t_us and again.alpha == last.alpha
    assert estimator.state.t_us == paper_flight.frames[19].t_us


# --------------------------------------------------------------------------- gating


ONSET, CLEAR = 1.0, 1.8  # s: during the climb onset, the steepest part of the manoeuvre
END = 2.2


@pytest.fixture(scope="module")
def no_fault_scenario():
    return dataclasses.replace(load_scenario("paper"), faults=())


def _fault_flight(scenario, unit, kind, severity=0.0, clear=CLEAR, seconds=END):
    return _fly(scenario, seconds, [(ONSET, unit, kind, severity), (clear, unit, "ok", 0.0)],
                controller_on_truth=True)


def _first(flight, flag, after=0.0):
    on = flight.flagged(flag) & (flight.t >= after)
    return float(flight.t[on][0]) if on.any() else math.inf


def _last(flight, flag):
    on = flight.flagged(flag)
    return float(flight.t[on][-1]) if on.any() else -math.inf


def _max_error(flight, name, index, window):
    a, b = window
    m = (flight.t >= a) & (flight.t < b)
    return float(np.max(np.abs(flight.series(name) - flight.x[:, index])[m]))


def test_gyro_bias_is_rejected_on_its_first_sample_and_kept_out(no_fault_scenario):
    f = _fault_flight(no_fault_scenario, "gyro", "wrong", 0.002)  # 10 σ of the gyro noise
    assert _first(f, EstimateFlag.GYRO_REJECTED) == pytest.approx(ONSET)
    window = (f.t >= ONSET) & (f.t < CLEAR)
    assert np.all(f.flagged(EstimateFlag.GYRO_REJECTED)[window])
    # the nav pitch and rate keep the filter on the truth: Q error well below the bias
    assert _max_error(f, "q", S.Q, (ONSET, CLEAR)) < 1e-3
    assert _max_error(f, "alpha", S.ALPHA, (ONSET, CLEAR)) < 5e-5
    assert not f.flagged(EstimateFlag.NAV_REJECTED)[window].any()
    # taken back once the consistency window (10 nav samples) has flushed and the probation
    # (5 samples) is passed
    assert _last(f, EstimateFlag.GYRO_REJECTED) < CLEAR + 0.25


def test_garbage_air_data_is_rejected_at_once_and_h_v_stay_on_truth(no_fault_scenario):
    f = _fault_flight(no_fault_scenario, "air_data", "garbage")
    assert _first(f, EstimateFlag.AIR_DATA_REJECTED) == pytest.approx(ONSET)
    air_frames = np.array([fr.air is not None for fr in f.frames])
    window = (f.t >= ONSET) & (f.t < CLEAR)
    assert np.all(f.flagged(EstimateFlag.AIR_DATA_REJECTED)[window & air_frames])
    assert _max_error(f, "h", S.H, (ONSET, CLEAR)) < 1.5
    assert _max_error(f, "V", S.V, (ONSET, CLEAR)) < 0.2
    # back in use after the probation (5 samples at 50 Hz)
    assert _last(f, EstimateFlag.AIR_DATA_REJECTED) < CLEAR + 0.12


def test_stuck_navigation_is_detected_on_its_first_sample(no_fault_scenario):
    f = _fault_flight(no_fault_scenario, "navigation", "stuck")
    # the first stuck sample repeats the last good one bit for bit: flagged at once
    assert _first(f, EstimateFlag.NAV_STUCK) == pytest.approx(ONSET)
    assert _first(f, EstimateFlag.NAV_REJECTED) == pytest.approx(ONSET)
    nav_frames = np.array([fr.nav is not None for fr in f.frames])
    window = (f.t >= ONSET) & (f.t < CLEAR)
    assert np.all(f.flagged(EstimateFlag.NAV_STUCK)[window & nav_frames])
    # 0.8 s coasting on gyro, accelerometer and air data during the climb onset: α stays
    # within the raw sensors' own 1σ (1.1e-4 rad), h and V within a third of theirs
    assert _max_error(f, "alpha", S.ALPHA, (ONSET, CLEAR)) < 1e-4
    assert _max_error(f, "h", S.H, (ONSET, CLEAR)) < 1.0
    assert _max_error(f, "V", S.V, (ONSET, CLEAR)) < 0.1
    assert _last(f, EstimateFlag.NAV_STUCK) < CLEAR
    assert _last(f, EstimateFlag.NAV_REJECTED) < CLEAR + 0.12


def test_stopped_navigation_is_flagged_stale_and_recovered(no_fault_scenario):
    config = EstimatorConfig()
    back = ONSET + 0.5
    f = _fault_flight(no_fault_scenario, "navigation", "off", clear=back)
    last_sample = max(t for t, fr in zip(f.t, f.frames, strict=True)
                      if fr.nav is not None and t < ONSET)
    stale_at = _first(f, EstimateFlag.STREAM_STALE_NAV)
    assert config.nav_stale_s < stale_at - last_sample <= config.nav_stale_s + 0.008
    # cleared on the first sample after the stream returns, and the gate takes it back
    assert _last(f, EstimateFlag.STREAM_STALE_NAV) < back
    assert not f.flagged(EstimateFlag.NAV_REJECTED)[f.t >= back].any()
    assert _max_error(f, "alpha", S.ALPHA, (ONSET, END)) < 1e-4
    assert _max_error(f, "h", S.H, (ONSET, END)) < 1.5
    assert _max_error(f, "V", S.V, (ONSET, END)) < 0.2


def test_garbage_accelerometer_is_rejected_and_the_flight_path_coasts(no_fault_scenario):
    f = _fault_flight(no_fault_scenario, "accel", "garbage")
    assert _first(f, EstimateFlag.ACCEL_REJECTED) == pytest.approx(ONSET)
    assert not f.flagged(EstimateFlag.NAV_REJECTED).any()  # the nav carries the flight path
    assert _max_error(f, "V", S.V, (ONSET, END)) < 0.6
    assert _max_error(f, "alpha", S.ALPHA, (ONSET, END)) < 1.5e-4
    assert np.all(np.isfinite(np.array([e.specific_force_b for e in f.estimates])))


# --------------------------------------------------------------------------- algebra


def test_gated_update_matches_filterpy_and_rejects_outliers():
    rng = np.random.default_rng(2)
    a = rng.normal(size=(3, 3))
    P = a @ a.T + np.eye(3)
    x = rng.normal(size=3)
    H = np.array([[1.0, 0.0, 2.0]])
    R = np.array([[0.5]])
    r = gated_update(x, P, 0.3, H, R)
    xf, Pf = filterpy_update(x, P, 0.3, R, H)
    assert r.status is UpdateStatus.ACCEPTED
    np.testing.assert_allclose(r.x, xf, rtol=1e-14)
    np.testing.assert_allclose(r.P, 0.5 * (Pf + Pf.T), rtol=1e-14)
    s = (H @ P @ H.T + R).item()
    y = 0.3 - (H @ x).item()
    assert r.nis == pytest.approx(y * y / s, rel=1e-12)
    # 5σ off: rejected at p = 0.9999 (gate 15.1), nothing changed
    far = (H @ x).item() + 5.0 * math.sqrt(s)
    r = gated_update(x, P, far, H, R)
    assert r.status is UpdateStatus.REJECTED and r.x is x and r.P is P
    assert gated_update(x, P, math.nan, H, R).status is UpdateStatus.MISSING
    assert gated_update(x, P, 0.3, H, R, probation=True).status is UpdateStatus.PROBATION


#: The fast (compiled) forms sum in loop order where numpy/BLAS fuses multiply-adds: they
#: agree with filterpy's numbers to rounding. A sum's rounding error is bounded by the sizes
#: of its terms, not of its result (the Joseph form cancels: P'_ii of 44 from terms of 600),
#: so the tolerance is rtol 1e-12 of the elementwise term-size bound (|A||P||A|ᵀ for A P Aᵀ,
#: the standard bound of a matrix product) plus atol 1e-15.
RTOL, ATOL = 1e-12, 1e-15


def _assert_close(actual, desired, bound):
    """|actual − desired| ≤ RTOL·bound + ATOL elementwise (bound ≥ |desired|)."""
    actual, desired = np.asarray(actual), np.asarray(desired)
    error = np.abs(actual - desired)
    limit = RTOL * np.maximum(np.asarray(bound), np.abs(desired)) + ATOL
    assert np.all(error <= limit), f"worst error/limit {np.max(error / limit):.3g}"


def _update_bounds(x, P, z, H, R):
    """Term-size bounds of x' = x + Ky and P' = (I − KH)P(I − KH)ᵀ + KRKᵀ (finite channels)."""
    z = np.atleast_1d(np.asarray(z, dtype=float))
    H, R = np.atleast_2d(H), np.atleast_2d(R)
    finite = np.isfinite(z)
    z, H, R = z[finite], H[finite], R[np.ix_(finite, finite)]
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
    A = np.eye(x.size) - K @ H
    y = z - H @ x
    return (np.abs(x) + np.abs(K) @ np.abs(y),
            np.abs(A) @ np.abs(P) @ np.abs(A).T + np.abs(K) @ np.abs(R) @ np.abs(K).T)


def _assert_update_close(reference, fast, x, P, z, H, R):
    assert fast.status is reference.status
    if math.isnan(reference.nis):
        assert math.isnan(fast.nis)
    else:
        assert fast.nis == pytest.approx(reference.nis, rel=1e-9, abs=ATOL)
    np.testing.assert_array_equal(fast.P, fast.P.T)  # exactly symmetric
    if reference.status is not UpdateStatus.ACCEPTED:  # nothing changed
        assert fast.x is reference.x and fast.P is reference.P
        return
    x_bound, P_bound = _update_bounds(x, P, z, H, R)
    _assert_close(fast.x, reference.x, x_bound)
    _assert_close(fast.P, reference.P, P_bound)


def _random_covariance(rng, n):
    a = rng.normal(size=(n, n)) * rng.lognormal(0.0, 2.0, n)
    P = a @ a.T
    return 0.5 * (P + P.T)


@pytest.mark.parametrize("H", [estimator._H_GYRO, estimator._H_NAV_PITCH,
                               estimator._H_NAV_RATE, estimator._H_ALTITUDE,
                               estimator._H_VELOCITY, estimator._H_ACCEL,
                               np.array([[0.0, 0.3, 0.9, 0.0, 0.0]]),  # airspeed-like row
                               np.array([[0.2, -1.0, 0.5], [0.7, 0.1, 0.0]])])  # general
def test_fast_update_agrees_with_gated_update_and_filterpy(H):
    """The hot path's update (the compiled kernel: y, S, S⁻¹ once) gives the numbers of
    :func:`gated_update` (filterpy's ``update`` after the gate) to rounding, accepted,
    rejected, on probation, missing and with missing channels; and filterpy's own update
    where it is accepted."""
    rng = np.random.default_rng(11)
    m, n = H.shape
    seen = set()
    for i in range(400):
        P, x = _random_covariance(rng, n), rng.normal(size=n) * 10.0
        if m > 1 and i % 2:
            a = rng.normal(size=(m, m))
            R = a @ a.T + np.eye(m) * rng.lognormal(0.0, 2.0)  # correlated channels
        else:
            R = np.eye(m) * rng.lognormal(0.0, 2.0) if m > 1 else float(rng.lognormal(0.0, 2.0))
        S = H @ P @ H.T + np.atleast_2d(R)
        z = H @ x + rng.normal(size=m) * np.sqrt(np.diag(S)) * rng.choice([0.5, 2.0, 4.5])
        if m > 1 and i % 7 == 0:
            z[rng.integers(m)] = np.nan
        if i % 31 == 0:
            z[:] = np.nan
        z = z[0] if m == 1 else z
        for probation in (False, True):
            reference = gated_update(x, P, z, H, R, 0.9999, probation)
            fast = estimator._fast_gated_update(x, P, z, H, R, 0.9999, probation)
            _assert_update_close(reference, fast, x, P, z, H, R)
            seen.add(fast.status)
            if fast.status is UpdateStatus.ACCEPTED and np.isfinite(z).all():
                xf, Pf = filterpy_update(x, P, z, np.atleast_2d(R), H)
                x_bound, P_bound = _update_bounds(x, P, z, H, R)
                _assert_close(fast.x, xf, x_bound)
                _assert_close(fast.P, 0.5 * (Pf + Pf.T), P_bound)
    assert seen == set(UpdateStatus)


def test_fast_update_of_the_uncoupled_specific_force_filter():
    """The specific-force filter's S is diagonal (its axes uncoupled); its cross-axis zeros
    stay exact zeros through the compiled update."""
    rng = np.random.default_rng(12)
    for i in range(300):
        P = np.zeros((6, 6))
        for axis in range(3):
            P[np.ix_([axis, axis + 3], [axis, axis + 3])] = _random_covariance(rng, 2)
        x, R = rng.normal(size=6) * 10.0, np.eye(3) * rng.lognormal(0.0, 2.0)
        S = P[:3, :3] + R
        z = x[:3] + rng.normal(size=3) * np.sqrt(np.diag(S)) * rng.choice([0.5, 2.0, 4.5])
        if i % 9 == 0:
            z[rng.integers(3)] = np.nan
        for probation in (False, True):
            fast = estimator._fast_gated_update(x, P, z, estimator._H_ACCEL, R, 0.9999,
                                                probation)
            _assert_update_close(
                gated_update(x, P, z, estimator._H_ACCEL, R, 0.9999, probation), fast,
                x, P, z, estimator._H_ACCEL, R)
            np.testing.assert_array_equal(fast.P[P == 0.0], 0.0)


def _record_kernel_calls(frames):
    """The inputs of every compiled update call of a replay of ``frames``, as
    (kind, args): "update" (x, P, z, H, R), "predict+update" (x, P, F, Q, z, H, R) and
    "two updates" (x, P, z1, H1, R1, z2, H2, R2)."""
    calls = []
    one, fused, two = (estimator._gated_update_kernel, estimator._predict_gated_update_kernel,
                       estimator._two_gated_updates_kernel)

    def record_one(x, P, z, H, R, thresholds, probation):
        calls.append(("update", (x, P, z.copy(), H, R)))
        return one(x, P, z, H, R, thresholds, probation)

    def record_fused(x, P, F, Q, z, H, R, thresholds, probation):
        calls.append(("predict+update", (x, P, F, Q, z.copy(), H, R)))
        return fused(x, P, F, Q, z, H, R, thresholds, probation)

    def record_two(x, P, z1, H1, R1, p1, z2, H2, R2, p2, thresholds):
        calls.append(("two updates", (x, P, z1.copy(), H1, R1, z2.copy(), H2, R2)))
        return two(x, P, z1, H1, R1, p1, z2, H2, R2, p2, thresholds)

    estimator._gated_update_kernel = record_one
    estimator._predict_gated_update_kernel = record_fused
    estimator._two_gated_updates_kernel = record_two
    try:
        state = initial_state()
        for frame in frames:
            state, _ = step(state, frame)
    finally:
        estimator._gated_update_kernel = one
        estimator._predict_gated_update_kernel = fused
        estimator._two_gated_updates_kernel = two
    return calls


def test_fast_update_agrees_with_gated_update_on_the_recorded_flight_inputs(paper_flight):
    """Every compiled update of a replay of the paper flight (its recorded frames; Table 1
    damage, re-acquisitions), as recorded and with the measurement pushed out of the gate,
    a channel made NaN, all channels NaN, and on probation: the kernels' results against
    :func:`gated_update` (filterpy's update) on the same inputs; the fused forms against
    filterpy's predict then :func:`gated_update`, and two :func:`gated_update` in a row."""
    calls = _record_kernel_calls(paper_flight.frames)
    kinds = {kind for kind, _ in calls}
    assert len(calls) > 10000 and kinds == {"update", "predict+update", "two updates"}
    rng = np.random.default_rng(15)
    seen = set()

    def vary(i, x, P, z, H, R):
        if i % 5 == 1:
            return z + 10.0 * np.sqrt(np.diag(H @ P @ H.T + R))  # far outside the gate
        if i % 5 == 2 and z.size > 1:
            z = z.copy()
            z[rng.integers(z.size)] = np.nan
        elif i % 97 == 3:
            z = np.full_like(z, np.nan)
        return z

    for i, (kind, args) in enumerate(calls):
        for p in (False, True):  # applied, and on probation
            if kind == "update":
                x, P, z, H, R = args
                z = vary(i, x, P, z, H, R)
                reference = gated_update(x, P, z, H, R, 0.9999, p)
                fast = estimator._fast_gated_update(x, P, z, H, R, 0.9999, p)
                _assert_update_close(reference, fast, x, P, z, H, R)
                seen.add(fast.status)
            elif kind == "predict+update":
                x0, P0, F, Q, z, H, R = args
                xf, Pf = filterpy_predict(x0, P0, F=F, Q=Q)
                x, P = estimator._compiled_predict(x0, P0, F, Q)
                _assert_close(x, xf, np.abs(F) @ np.abs(x0))
                _assert_close(P, 0.5 * (Pf + Pf.T),
                              np.abs(F) @ np.abs(P0) @ np.abs(F).T + np.abs(Q))
                z = vary(i, x, P, z, H, R)
                code, nis, xs, Ps = estimator._predict_gated_update_kernel(
                    x0, P0, F, Q, z, H, R, estimator._thresholds(0.9999), p)
                reference = gated_update(x, P, z, H, R, 0.9999, p)
                fast = estimator.GatedUpdate(xs, Ps, nis, estimator._STATUS[code])
                if code != 1:  # the prediction returned: the same numbers, new arrays
                    assert np.array_equal(xs, x) and np.array_equal(Ps, P)
                    fast = fast._replace(x=reference.x, P=reference.P)
                _assert_update_close(reference, fast, x, P, z, H, R)
                seen.add(fast.status)
            else:
                x, P, z1, H1, R1, z2, H2, R2 = args
                z1 = vary(i, x, P, z1, H1, R1)
                first = gated_update(x, P, z1, H1, R1, 0.9999, p)
                second = gated_update(first.x, first.P, z2, H2, R2, 0.9999, p)
                code1, code2, xs, Ps = estimator._two_gated_updates_kernel(
                    x, P, z1, H1, R1, p, z2, H2, R2, p, estimator._thresholds(0.9999))
                assert (estimator._STATUS[code1], estimator._STATUS[code2]) == (
                    first.status, second.status)
                x_bound, P_bound = (np.abs(x), np.abs(P))
                if first.status is UpdateStatus.ACCEPTED:
                    x_bound, P_bound = _update_bounds(x, P, z1, H1, R1)
                if second.status is UpdateStatus.ACCEPTED:
                    x_bound, P_bound = _update_bounds(first.x, first.P, z2, H2, R2)
                _assert_close(xs, second.x, x_bound)
                _assert_close(Ps, second.P, P_bound)
                seen.update((first.status, second.status))
    assert seen == set(UpdateStatus)


def test_fast_predict_and_models_equal_filterpy_and_the_documented_models():
    rng = np.random.default_rng(13)
    c = EstimatorConfig()
    k = estimator._constants(c)
    for _ in range(200):
        n = 5
        F, Q = rng.normal(size=(n, n)), np.diag(rng.random(n))
        P, x = _random_covariance(rng, n), rng.normal(size=n)
        B, u = rng.normal(size=(n, 2)), rng.normal(size=2)
        xf, Pf = filterpy_predict(x, P, F=F, Q=Q)
        xs, Ps = estimator._fast_predict(x, P, F, Q)
        assert np.array_equal(xs, xf) and np.array_equal(Ps, 0.5 * (Pf + Pf.T))
        xf, Pf = filterpy_predict(x, P, F=F, Q=Q, u=u, B=B)
        xs, Ps = estimator._fast_predict(x, P, F, Q, u=u, B=B)
        assert np.array_equal(xs, xf) and np.array_equal(Ps, 0.5 * (Pf + Pf.T))
        dt, theta = rng.choice([0.004, 0.008]), rng.normal() * 0.3
        f = rng.normal(size=6) * 30.0
        assert estimator._ned_acceleration(f, theta, c.gravity) == tuple(
            ned_acceleration(f[:3], theta, c.gravity).tolist())
        for psd in (c.acceleration_psd, c.acceleration_psd_coasting):
            for fast, documented in zip(k.flight_path_model(dt, theta, psd),
                                        flight_path_model(dt, theta, c, psd), strict=True):
                assert np.array_equal(fast, documented)


@pytest.mark.parametrize("n", [4, 6])
def test_compiled_predict_agrees_with_filterpy(n):
    """The pitch and specific-force time update (compiled) against filterpy's ``predict``,
    on random states and on the filters' own models."""
    rng = np.random.default_rng(16)
    k = estimator._constants(EstimatorConfig())
    for i in range(300):
        P, x = _random_covariance(rng, n), rng.normal(size=n) * 10.0
        if i % 2:
            F, Q = rng.normal(size=(n, n)), np.diag(rng.random(n))
        else:
            F_pitch, Q_pitch, F_force, Q_force = k.models(float(rng.choice([0.004, 0.008])))
            F, Q = (F_pitch, Q_pitch) if n == 4 else (F_force, Q_force)
        xf, Pf = filterpy_predict(x, P, F=F, Q=Q)
        xs, Ps = estimator._compiled_predict(x, P, F, Q)
        _assert_close(xs, xf, np.abs(F) @ np.abs(x))
        _assert_close(Ps, 0.5 * (Pf + Pf.T), np.abs(F) @ np.abs(P) @ np.abs(F).T + np.abs(Q))
        np.testing.assert_array_equal(Ps, Ps.T)


def test_output_covariance_and_symmetrisation_agree_with_numpy():
    rng = np.random.default_rng(17)
    J0 = estimator._J_CONSTANT
    for _ in range(200):
        pP, hP = _random_covariance(rng, 4), _random_covariance(rng, 5)
        d = rng.normal(size=4)
        J = J0.copy()
        J[1, 5], J[1, 6] = d[0], d[1]
        J[2, 5], J[2, 6] = -d[2], -d[3]
        J[6, 5], J[6, 6] = d[2], d[3]
        P = np.zeros((9, 9))
        P[:4, :4], P[4:, 4:] = pP, hP
        C = J @ P @ J.T
        fast = estimator._output_covariance(J0, pP, hP, *d)
        _assert_close(fast, 0.5 * (C + C.T), np.abs(J) @ np.abs(P) @ np.abs(J).T)
        np.testing.assert_array_equal(fast, fast.T)
        A = rng.normal(size=(6, 6))
        assert np.array_equal(estimator._symmetrised(A), 0.5 * (A + A.T))


def test_frozen_shortcut_builds_the_dataclass_the_constructor_builds():
    state = initial_state()
    values = {f.name: getattr(state, f.name) for f in dataclasses.fields(state)}
    fast = estimator._frozen(estimator.EstimatorState, **values)
    assert type(fast) is estimator.EstimatorState
    assert dataclasses.asdict(fast).keys() == dataclasses.asdict(state).keys()
    for name, value in values.items():
        assert getattr(fast, name) is value
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.t_us = 1
    s = estimator._frozen(estimator.StreamStatus, last_t_us=3, last_value=(1.0,), repeats=2,
                          rejected=True, stuck=False)
    assert s == estimator.StreamStatus(3, (1.0,), 2, True, False)


def test_float_pitot_ratio_equals_the_atmosphere_model_bit_for_bit():
    rng = np.random.default_rng(14)
    machs = np.concatenate([rng.uniform(0.0, 1.2, 2000), rng.uniform(1.0, 12.0, 5000),
                            7.0 + rng.normal(0.0, 0.01, 2000), [1.0, 0.0]])
    for m in machs.tolist():
        assert estimator._pitot_ratio(m) == atmosphere.pitot_pressure(m, 1.0)
        assert estimator._pitot_ratio_compiled(m) == pytest.approx(
            estimator._pitot_ratio(m), rel=1e-14)


def test_stuck_comparison_is_array_equal_with_nan():
    for a, b in [((1.0, 2.0), (1.0, 2.0)), ((1.0, math.nan), (1.0, math.nan)),
                 ((0.0,), (-0.0,)), ((1.0, 2.0), (1.0, 2.5)), ((math.nan,), (1.0,)),
                 ((1.0,), (1.0, 1.0))]:
        expected = len(a) == len(b) and np.array_equal(a, b, equal_nan=True)
        assert estimator._channels_equal(a, b) is bool(expected)
    assert not estimator._channels_equal((1.0,), None)


def test_raw_helpers_and_airspeed_from_noise_free_air_data():
    gamma, theta, v = 0.01, 0.04, 7702.08
    nav = NavSample(0, np.array([0.0, 0.0, -85_000.0]),
                    np.array([v * math.cos(gamma), 0.0, -v * math.sin(gamma)]), theta,
                    np.array([0.0, 0.002, 0.0]))
    frame = SensorFrame(0, nav=nav)
    assert raw_alpha(frame) == pytest.approx(theta - gamma, abs=1e-15)
    assert raw_gamma(frame) == pytest.approx(gamma, abs=1e-15)
    assert raw_speed(frame) == pytest.approx(v, rel=1e-15)
    assert raw_altitude(frame) == 85_000.0
    assert math.isnan(raw_alpha(SensorFrame(0)))
    a = ImuSample(0, np.zeros(3), np.array([0.0, 0.001, 0.0]))
    b = ImuSample(4000, np.zeros(3), np.array([0.0, 0.003, 0.0]))
    assert raw_qdot(SensorFrame(0, imu=a), SensorFrame(4000, imu=b)) == pytest.approx(0.5)
    atm = AtmosphereParameters()
    for h, speed in [(85_000.0, 7702.08), (80_000.0, 6000.0), (95_000.0, 9000.0)]:
        p = atmosphere.static_pressure(h, atm)
        qc = atmosphere.pitot_pressure(atmosphere.mach(speed, h, atm), p) - p
        air = AirDataSample(0, p, qc, atmosphere.pressure_altitude(p, atm), atm.temperature)
        assert airspeed_from_air_data(air, atm) == pytest.approx(speed, rel=1e-10)
    assert math.isnan(airspeed_from_air_data(AirDataSample(0, -1.0, 10.0, 0.0, 400.0), atm))


def test_config_rejects_nonsense():
    with pytest.raises(ValueError, match="gate_probability"):
        EstimatorConfig(gate_probability=1.0)
    with pytest.raises(ValueError, match="pitch_jerk_psd"):
        EstimatorConfig(pitch_jerk_psd=-1.0)
    assert EstimatorConfig().gate(1) == pytest.approx(15.137, rel=1e-4)


# --------------------------------------------------------------------------- property


_value = st.one_of(st.floats(-2.0, 2.0), st.just(math.nan), st.floats(-1e6, 1e6))


@st.composite
def _frames(draw):
    """Random frame sequences: trim-like values with random perturbations, NaN, garbage,
    missing streams, stuck repeats and time gaps."""
    n = draw(st.integers(1, 40))
    t = 0
    frames = []
    previous = None
    for _ in range(n):
        t += DT_US * draw(st.sampled_from([1, 1, 1, 2, 5, 50]))
        if previous is not None and draw(st.booleans()) and draw(st.booleans()):
            frames.append(dataclasses.replace(previous, t_us=t))  # stuck: same values
            continue
        d = [draw(_value) for _ in range(12)]
        imu = None if draw(st.integers(0, 5)) == 0 else ImuSample(
            t, np.array([1.0 + d[0], d[1] * 0.1, -32.0 + d[2]]), np.array([0.0, 1e-3 * d[3],
                                                                            0.0]))
        nav = None if draw(st.booleans()) else NavSample(
            t, np.array([7.7e3 * t * 1e-6, 0.0, -85_000.0 + d[4]]),
            np.array([7702.0 + d[5], 0.0, d[6]]), 0.03 + 1e-3 * d[7], np.array([0.0, d[8], 0.0]))
        air = None if draw(st.booleans()) else AirDataSample(
            t, 46.3 + d[9], 4000.0 * (1.0 + 0.01 * d[10]), 85_000.0 + 10.0 * d[9], 400.0 + d[11])
        act = None if draw(st.booleans()) else ActuatorSample(t, 0.2 + 0.01 * d[0], 0.27, 0.2,
                                                              0.27)
        previous = SensorFrame(t, imu=imu, air=air, nav=nav, actuators=act)
        frames.append(previous)
    return frames


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_frames())
def test_covariance_symmetric_psd_and_estimates_finite_on_random_sequences(frames):
    state = initial_state()
    for frame in frames:
        state, e = step(state, frame)
        values = np.concatenate([e.rigid_state, [e.qdot, e.gamma, e.elevator, e.phi],
                                 e.specific_force_b])
        assert np.all(np.isfinite(values))
        for P in (state.pitch_P, state.path_P, state.force_P, e.covariance):
            assert np.all(np.isfinite(P))
            np.testing.assert_array_equal(P, P.T)
            scale = max(np.abs(P).max(), 1e-300)
            assert np.linalg.eigvalsh(P).min() >= -1e-9 * scale


# --------------------------------------------------------------------------- compiled frame path


def _assert_same_estimate(a, b):
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.shape == y.shape and np.array_equal(x, y, equal_nan=True), f.name
        else:
            assert x == y or (x != x and y != y), (f.name, x, y)
            assert type(x) is type(y), f.name


def _assert_same_state(a, b):
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "accel_candidates":
            assert len(x) == len(y) and all(np.array_equal(u, v, equal_nan=True)
                                            for u, v in zip(x, y, strict=True)), f.name
        elif isinstance(x, np.ndarray):
            assert x.shape == y.shape and np.array_equal(x, y, equal_nan=True), f.name
        else:  # (repr: exact floats, NaN equal to NaN in the streams' last values)
            assert repr(x) == repr(y), (f.name, x, y)


def _class_against_step(frames, config=None, check_state_every=1):
    """Estimator.update (the compiled frame path) against the pure step() on ``frames``:
    every estimate bit for bit, the state snapshot field by field. Returns how many frames
    the class handed to step() (its rare branches)."""
    handed = []
    original = estimator.step

    def counting(state, frame, c=None):
        handed.append(frame.t_us)
        return original(state, frame, c)

    est = Estimator(config)
    state = initial_state(config)
    estimator.step = counting
    try:
        for i, frame in enumerate(frames):
            wrapped = est.update(frame)
            state, pure = original(state, frame, config)
            _assert_same_estimate(wrapped, pure)
            if i % check_state_every == 0:
                _assert_same_state(est.state, state)
    finally:
        estimator.step = original
    return len(handed)


def test_compiled_frame_path_equals_step_bit_for_bit_on_the_paper_flight(paper_flight):
    """Issue 11: Estimator.update runs step()'s logic in two compiled kernels (filterpy's
    predict between them); its estimates and state are step()'s, bit for bit, over the
    paper flight (Table 1 damage, accelerometer re-acquisition), and the kernels take all
    but the rare frames (on the old code every frame went through step())."""
    handed = _class_against_step(paper_flight.frames, check_state_every=7)
    assert handed <= 0.02 * len(paper_flight.frames)


def test_compiled_frame_path_equals_step_on_holed_and_faulted_frames(paper_flight,
                                                                     no_fault_scenario):
    """NaN channels, missing streams, stuck, garbage and stale sensors, actuator jumps, time
    gaps and an out-of-order frame: the compiled path or its hand-over to step() give
    step()'s estimates and state bit for bit."""
    rng = np.random.default_rng(11)
    frames = []
    for k, frame in enumerate(paper_flight.frames[:900]):
        imu, nav, air, act = frame.imu, frame.nav, frame.air, frame.actuators
        if k % 97 == 5:
            imu = ImuSample(imu.t_us, np.where(rng.random(3) < 0.5, np.nan,
                                               imu.specific_force_b), imu.rate_b)
        if k % 61 == 7 and nav is not None:
            nav = dataclasses.replace(nav, pitch=math.nan)
        if 300 <= k < 340:
            act = None  # stale actuators
        if k % 89 == 3 and act is not None:
            act = dataclasses.replace(act, elevator=act.elevator + 0.3)  # faster than a servo
        if 500 <= k < 560:
            imu = None  # stale IMU: the specific force coasts
        frames.append(SensorFrame(frame.t_us + (40_000 if k >= 700 else 0), imu=imu,
                                  nav=nav, air=air, actuators=act))
    frames.insert(650, frames[600])  # out of order
    frames.insert(651, frames[651])  # the same time again
    _class_against_step(frames)
    for unit, kind, severity in (("gyro", "wrong", 2e-3), ("air_data", "garbage", 0.0),
                                 ("navigation", "stuck", 0.0), ("accel", "garbage", 0.0)):
        flight = _fault_flight(no_fault_scenario, unit, kind, severity)
        _class_against_step(flight.frames, check_state_every=3)
    _class_against_step(paper_flight.frames[:600],
                        dataclasses.replace(EstimatorConfig(), stuck_repeats=0,
                                            accel_reacquire_samples=1, probation_samples=1))
    # the frames as the flight computer gets them, through the MAVLink codec (float32)
    from hil import wire

    mav = wire.new_mavlink(wire.ONBOARD)
    decoded = []
    for frame in paper_flight.frames[:400]:
        messages = [mav.parse_char(m.pack(mav)) for m in wire.encode_sensor_frame(frame)]
        decoded.append(wire.decode_sensor_frame([m for m in messages if m is not None]))
    assert _class_against_step(decoded) <= 8


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_frames())
def test_compiled_frame_path_equals_step_on_random_sequences(frames):
    _class_against_step(frames)


def test_compiled_hypot_equals_math_hypot_bit_for_bit():
    """The kernels' hypot is CPython's (libm's hypot differs in the last bit on ~0.5 % of
    these inputs)."""
    rng = np.random.default_rng(3)
    a = rng.normal(size=20_000) * 10.0 ** rng.integers(-6, 6, 20_000)
    b = rng.normal(size=20_000) * 10.0 ** rng.integers(-6, 6, 20_000)
    special = [0.0, -0.0, 5e-324, 1e-310, 2.2250738585072014e-308, 1e308, 1.7e308,
               math.inf, -math.inf, math.nan, 3.0, -4.0, 7702.5]
    pairs = [*zip(a.tolist(), b.tolist(), strict=True), *((x, y) for x in special for y in special)]
    for x, y in pairs:
        expected, got = math.hypot(x, y), estimator._py_hypot(x, y)
        assert got == expected or (math.isnan(got) and math.isnan(expected)), (x, y)


#: The first 3 s of the small-step analysis flight, seed 39 (``hfv.simlog.analysis_flight_toml``,
#: nominal-mpsp, 0.2° multisine, healthy sensors), as flown at e856f27, before the one-frame
#: command latency of issue 11: per frame, the plant's datagram (the bytes the flight computer
#: receives) and the true α. Recorded because that flight locks the pitch filter out; with the
#: latency no seed in 1–120 does in its first 3 s (measured), so the data are replayed here.
SEED39_LOCKOUT = Path(__file__).parent / "data" / "seed39_pitch_lockout.pkl"


def _replay_pitch_lockout(estimator_config):
    """The recorded frames through an estimator (open loop, through the MAVLink codec): the
    largest |α̂ − α| after 0.5 s (rad), the frames with the gyro refused by its gate, and the
    times flagged PITCH_REACQUIRED (s)."""
    from hil import wire
    from hil.link import MavCodec

    records = pickle.loads(SEED39_LOCKOUT.read_bytes())
    estimator, codec = Estimator(estimator_config), MavCodec(wire.ONBOARD)
    worst, refused, reacquired = 0.0, 0, []
    for datagram, alpha in records:
        est = estimator.update(wire.decode_sensor_frame(codec.unpack(datagram)))
        if est.t_us > 0.5e6:  # after the filters' start-up
            worst = max(worst, abs(est.alpha - alpha))
        refused += bool(est.flags & EstimateFlag.GYRO_REJECTED)
        if est.flags & EstimateFlag.PITCH_REACQUIRED:
            reacquired.append(est.t_us * 1e-6)
    return worst, refused, reacquired


def test_pitch_filter_reacquires_after_a_gate_lock_out():
    """Seed 39's start (recorded, above): 24 ms after the start the true Q̇ rises faster than
    the pitch filter predicts, the gyro fails its gate, then the nav pitch and rate do. With
    the re-acquisition rule the gyro and the nav rate agree at the nav samples of 40 and 60 ms,
    the filter is re-initialised at 60 ms (measured: 10 frames refused, |α̂ − α| ≤ 0.0016° in
    0.5–3 s). Without it the lock-out lasts until prediction and measurement happen to agree
    again: 35 frames (140 ms) on these data, flown open loop; in closed loop at e856f27,
    nominal-mpsp flying on that estimate tumbled the vehicle (largest |α̂ − α| 48.8°)."""
    worst, refused, reacquired = _replay_pitch_lockout(EstimatorConfig())
    assert math.degrees(worst) < 0.05
    assert len(reacquired) == 1 and reacquired[0] < 0.1 and refused <= 12
    off = dataclasses.replace(EstimatorConfig(), pitch_reacquire_nav_samples=0)
    _, refused_off, reacquired_off = _replay_pitch_lockout(off)
    assert reacquired_off == [] and refused_off >= 3 * refused
