"""Force, moment and coefficient reconstruction (Zhang et al. 2024 §3.1) against the model.

Exact (noise-free) inputs are taken from hil.dynamics at random states: the reconstruction
must give back the model's L, D, M and C_L, C_D, C_M to round-off.
"""

import dataclasses
import math

import numpy as np
import pytest

from hil import dynamics, trim
from hil.parameters import nominal
from hil.state import N_STATES, S, U
from onboard.estimator import E, Estimate, EstimateFlag
from onboard.flight_computer import FlightComputer
from onboard.reconstruction import reconstruct, reconstruct_estimate, reconstruct_scalar

RTOL = 1e-9


def _random_states(rng, n):
    """n states and inputs spread over (and beyond) the flight envelope."""
    x = np.zeros((n, N_STATES))
    x[:, S.H] = rng.uniform(60_000.0, 110_000.0, n)
    x[:, S.V] = rng.uniform(5_000.0, 10_000.0, n)
    x[:, S.ALPHA] = rng.uniform(math.radians(-5.0), math.radians(10.0), n)
    x[:, S.THETA] = x[:, S.ALPHA] + rng.uniform(-0.1, 0.1, n)
    x[:, S.Q] = rng.uniform(-0.1, 0.1, n)
    x[:, S.ETA1:] = rng.uniform(-0.5, 0.5, (n, 4))
    u = np.column_stack([rng.uniform(0.05, 1.2, n),
                         rng.uniform(math.radians(-30.0), math.radians(30.0), n)])
    return x, u


def _rigid(vehicle):
    """The vehicle with the ψ couplings set to zero: Iyy Q̇ = M exactly."""
    return dataclasses.replace(vehicle, flex=dataclasses.replace(vehicle.flex, psi1=0.0,
                                                                 psi2=0.0))


def _pitch_damping(x, u):
    """A coefficient increment the published model lacks (the twin must see it in C_M)."""
    return 0.01 * x[..., S.ALPHA], 0.002 + 0.0 * x[..., S.V], -0.5 * x[..., S.Q]


@pytest.mark.parametrize("case", ["nominal", "table1_damage", "undeclared_increments"])
def test_lift_drag_moment_and_coefficients_match_the_model_at_random_states(case):
    rng = np.random.default_rng(7)
    x, u = _random_states(rng, 500)
    published = nominal()
    truth = _rigid(published.with_aero(published.aero.scaled(0.6)) if case == "table1_damage"
                   else published)
    increments = _pitch_damping if case == "undeclared_increments" else None
    f = dynamics.specific_force_body(x, u, truth, increments)
    qdot = dynamics.derivative(0.0, x, u, truth, increments)[:, S.Q]
    ld = dynamics.loads(x, u, truth, increments)

    # the flight computer knows only the published model (mass, geometry, ρ(h), thrust fit)
    rec = reconstruct(x[:, S.ALPHA], x[:, S.H], x[:, S.V], qdot, f, u[:, U.PHI], published)

    qs = ld.qbar * published.geometry.reference_area
    aero_moment = ld.moment - published.geometry.thrust_moment_arm * ld.thrust
    np.testing.assert_allclose(rec.qbar, ld.qbar, rtol=RTOL)
    np.testing.assert_allclose(rec.thrust, ld.thrust, rtol=RTOL)
    # forces can cross zero: relative to the force scale q̄S
    np.testing.assert_allclose(rec.lift / qs, ld.lift / qs, rtol=RTOL, atol=RTOL)
    np.testing.assert_allclose(rec.drag / qs, ld.drag / qs, rtol=RTOL, atol=RTOL)
    qsc = qs * published.geometry.mean_chord
    np.testing.assert_allclose(rec.moment / qsc, ld.moment / qsc, rtol=RTOL, atol=RTOL)
    np.testing.assert_allclose(rec.aero_moment / qsc, aero_moment / qsc, rtol=RTOL, atol=RTOL)
    # the coefficient "measurements" are the model's coefficients (damage and increments in)
    np.testing.assert_allclose(rec.cl, ld.cl, rtol=RTOL, atol=RTOL)
    np.testing.assert_allclose(rec.cd, ld.cd, rtol=RTOL, atol=RTOL)
    np.testing.assert_allclose(rec.cm, ld.cm, rtol=RTOL, atol=RTOL)


def test_dropped_flexible_term_is_exactly_the_psi_eta_ddot_moment():
    rng = np.random.default_rng(3)
    x, u = _random_states(rng, 200)
    vehicle = nominal()  # ψ1, ψ2 as assumed: the plant's flexible vehicle
    xdot = dynamics.derivative(0.0, x, u, vehicle)
    f = dynamics.specific_force_body(x, u, vehicle)
    ld = dynamics.loads(x, u, vehicle)
    rec = reconstruct(x[:, S.ALPHA], x[:, S.H], x[:, S.V], xdot[:, S.Q], f, u[:, U.PHI], vehicle)
    # Iyy Q̇ = M + ψ1 η̈1 + ψ2 η̈2: the reconstruction's moment error is the elastic term
    flex = vehicle.flex.psi1 * xdot[:, S.ETA1_DOT] + vehicle.flex.psi2 * xdot[:, S.ETA2_DOT]
    np.testing.assert_allclose(rec.moment - ld.moment, flex, rtol=1e-8,
                               atol=1e-9 * np.abs(ld.moment).max())


def test_published_trim_reconstructs_zero_total_moment_and_the_trim_coefficients():
    vehicle = nominal()
    result = trim.trim(85_000.0, 7702.08, vehicle)
    x, u = result.state, result.inputs
    f = dynamics.specific_force_body(x, u, vehicle)
    rec = reconstruct(x[S.ALPHA], x[S.H], x[S.V], 0.0, f, u[U.PHI], vehicle)
    ld = dynamics.loads(x, u, vehicle)
    assert float(rec.qbar) == pytest.approx(2000.0, rel=1e-4)
    assert float(rec.thrust) == pytest.approx(1801.0, rel=1e-3)  # DESIGN §2 trim thrust
    # level trim: L + T sin α = m g cos γ, M_aero = −z_T T
    assert float(rec.lift + rec.thrust * math.sin(x[S.ALPHA])) == pytest.approx(
        300.0 * 32.17, rel=1e-9)
    assert float(rec.aero_moment) == pytest.approx(-8.36 * float(ld.thrust), rel=1e-9)
    assert float(rec.cm) == pytest.approx(float(ld.cm), rel=1e-9)


def test_vectorised_call_equals_elementwise_calls_and_keeps_shapes():
    rng = np.random.default_rng(11)
    x, u = _random_states(rng, 12)
    v = nominal()
    f = dynamics.specific_force_body(x, u, v)
    qdot = dynamics.derivative(0.0, x, u, v)[:, S.Q]
    batch = reconstruct(x[:, S.ALPHA].reshape(3, 4), x[:, S.H].reshape(3, 4),
                        x[:, S.V].reshape(3, 4), qdot.reshape(3, 4), f.reshape(3, 4, 3),
                        u[:, U.PHI].reshape(3, 4))
    assert batch.cl.shape == (3, 4)
    for k in range(12):
        one = reconstruct(x[k, S.ALPHA], x[k, S.H], x[k, S.V], qdot[k], f[k], u[k, U.PHI])
        for name in ("lift", "drag", "aero_moment", "cl", "cd", "cm"):
            assert float(getattr(one, name)) == pytest.approx(
                float(getattr(batch, name).reshape(-1)[k]), rel=1e-14, abs=1e-14)
    with pytest.raises(ValueError, match="last axis of 3"):
        reconstruct(0.03, 85_000.0, 7700.0, 0.0, np.zeros(2), 0.3)


def test_reconstruct_estimate_uses_the_estimate_and_allows_a_raw_specific_force():
    v = nominal()
    result = trim.trim(85_000.0, 7702.08, v)
    x, u = result.state, result.inputs
    f = dynamics.specific_force_body(x, u, v)
    est = Estimate(t_us=0, h=x[S.H], V=x[S.V], alpha=x[S.ALPHA], theta=x[S.THETA], q=0.0,
                   qdot=0.0, gamma=0.0, hdot=0.0, specific_force_b=f, elevator=u[U.ELEVATOR],
                   phi=u[U.PHI], covariance=np.zeros((len(E), len(E))),
                   flags=EstimateFlag.NONE)
    rec = reconstruct_estimate(est, v)
    ld = dynamics.loads(x, u, v)
    assert float(rec.cl) == pytest.approx(float(ld.cl), rel=1e-9)
    assert float(rec.cd) == pytest.approx(float(ld.cd), rel=1e-9)
    biased = reconstruct_estimate(est, v, specific_force_b=f + np.array([0.0, 0.0, -1.0]))
    # f_z 1 ft/s² more negative (more upward force, z is down): ΔL = −m Δf_z cos α
    assert float(biased.lift - rec.lift) == pytest.approx(300.0 * math.cos(x[S.ALPHA]), rel=1e-9)


# ---------------------------------------------------------------- the twin's centred Q̇


def test_centred_qdot_is_exact_for_a_polynomial_rate_and_has_no_lag():
    from onboard.reconstruction import CentredPitchAcceleration, centred_qdot_weights

    dt = 0.004
    # a quadratic q(t) is differentiated exactly at the centre, by the (2,·) fit
    w = centred_qdot_weights(dt, 5, 2)
    tt = np.arange(-5, 6) * dt
    q = 0.01 + 0.3 * tt - 2.0 * tt**2
    assert w @ q == pytest.approx(0.3, abs=1e-12)
    # a sine: centred means no phase lag, only the small amplitude loss of the fit
    c = CentredPitchAcceleration(5, 2)
    f = 0.5  # Hz, inside the band the twin fits
    out = []
    for k in range(100):
        t_us = 4000 * k
        r = c.push(t_us, math.sin(2 * math.pi * f * t_us * 1e-6), t_us)
        if r is not None:
            out.append(r)
    assert len(out) == 100 - 10
    for centre_us, qdot, _ in out:
        exact = 2 * math.pi * f * math.cos(2 * math.pi * f * centre_us * 1e-6)
        assert qdot == pytest.approx(exact, abs=2e-3 * 2 * math.pi * f)


def test_centred_qdot_restarts_on_a_gap_and_refuses_bad_settings():
    from onboard.reconstruction import CentredPitchAcceleration, centred_qdot_weights

    c = CentredPitchAcceleration(2, 1)
    results = [c.push(4000 * k, 0.0) for k in range(5)]
    assert results[:4] == [None] * 4 and results[4] is not None
    assert c.push(4000 * 7, 0.0) is None  # a gap of two frames: the window starts again
    assert [c.push(4000 * k, 0.0) for k in range(8, 12)][-1] is not None
    with pytest.raises(ValueError, match="half_window"):
        centred_qdot_weights(0.004, 0, 1)
    with pytest.raises(ValueError, match="frame_s"):
        centred_qdot_weights(0.0, 3, 2)


def test_streaming_qdot_is_the_weights_dot_the_window_bit_for_bit():
    """Q̇ of the streaming form (its window kept in a doubled ring buffer) is w · (the
    window's rates, oldest first) on a freshly built array, bit for bit, across resets by
    gaps and spacing changes and far past the ring's length."""
    from onboard.reconstruction import CentredPitchAcceleration, centred_qdot_weights

    rng = np.random.default_rng(4)
    c = CentredPitchAcceleration(5, 2)
    t, window, spacing, checked = 0, [], None, 0
    for k in range(3000):
        t += 8000 if k % 700 == 699 else (4000 if k < 1500 else 4004)
        q = float(rng.normal(0.0, 0.01) * 10.0 ** rng.integers(-3, 3))
        r = c.push(t, q, k)
        if window:  # the class's rule: a gap or a spacing change restarts the window
            step = t - window[-1][0]
            if step <= 0 or (spacing is not None and abs(step - spacing) > 1):
                window, spacing = [], None
            elif spacing is None:
                spacing = step
        window = (window + [(t, q)])[-11:]
        assert (r is None) == (len(window) < 11)
        if r is not None:
            w = centred_qdot_weights(spacing * 1e-6, 5, 2)
            assert r[1] == float(w @ np.array([v for _, v in window]))
            assert r[0] == k - 5
            checked += 1
    assert checked > 2900


def test_batch_centred_qdot_equals_the_streaming_form_and_skips_gaps():
    from onboard.reconstruction import CentredPitchAcceleration, centred_qdot

    rng = np.random.default_rng(2)
    t_us = np.concatenate([np.arange(40) * 4000, 200_000 + np.arange(30) * 4000])  # one gap
    q = rng.normal(0.0, 0.01, t_us.size)
    batch = centred_qdot(t_us, q, 5, 2)
    c = CentredPitchAcceleration(5, 2)
    streamed = {}
    for i, (t, v) in enumerate(zip(t_us, q, strict=True)):
        r = c.push(int(t), float(v), i)
        if r is not None:
            streamed[r[0]] = r[1]
    assert set(np.flatnonzero(np.isfinite(batch))) == set(streamed)
    assert len(streamed) == (40 - 10) + (30 - 10)
    for i, v in streamed.items():
        assert batch[i] == v


def test_the_float_reconstruction_is_the_array_one_bit_for_bit():
    """reconstruct_scalar (the flight computer's 250 Hz feed) gives exactly reconstruct's
    C_L, C_D, C_M, sample by sample, over and beyond the envelope."""
    rng = np.random.default_rng(11)
    vehicle = nominal()
    x, u = _random_states(rng, 3000)
    qdot = rng.uniform(-0.2, 0.2, 3000)
    f = rng.uniform(-100.0, 100.0, (3000, 3))
    batch = reconstruct(x[:, S.ALPHA], x[:, S.H], x[:, S.V], qdot, f, u[:, U.PHI], vehicle)
    for i in range(3000):
        one = reconstruct(x[i, S.ALPHA], x[i, S.H], x[i, S.V], qdot[i], f[i], u[i, U.PHI],
                          vehicle)
        fast = reconstruct_scalar(float(x[i, S.ALPHA]), float(x[i, S.H]), float(x[i, S.V]),
                                  float(qdot[i]), float(f[i, 0]), float(f[i, 2]),
                                  float(u[i, U.PHI]), vehicle)
        assert fast == (float(one.cl), float(one.cd), float(one.cm))
        assert fast == (batch.cl[i], batch.cd[i], batch.cm[i])


@pytest.mark.parametrize("n", [1, 2, 5, 7, 8, 13])
def test_the_feed_block_mean_is_numpys_mean_bit_for_bit(n):
    rng = np.random.default_rng(n)
    for _ in range(2000):
        values = (rng.standard_normal(n) * 10.0 ** rng.integers(-8, 4)).tolist()
        assert FlightComputer._mean(values) == float(np.mean(values))
    assert math.copysign(1.0, FlightComputer._mean([-0.0] * n)) == 1.0  # as np.mean
