"""Dynamics: Jacobians against finite differences, closed-form limits, measured poles."""

import dataclasses
import math

import numpy as np
import pytest

from hil import dynamics, integrator, trim
from hil.parameters import AeroCoefficients, ThrustFit, nominal
from hil.state import N_STATES, S, U

VEHICLE = nominal()


def _random_states(rng, n):
    """States around the flight envelope of the paper (h 70–100 kft, V 6–9 kft/s, α ±8°)."""
    x = np.zeros((n, N_STATES))
    x[:, S.H] = rng.uniform(70_000, 100_000, n)
    x[:, S.V] = rng.uniform(6_000, 9_000, n)
    x[:, S.ALPHA] = np.radians(rng.uniform(-8, 8, n))
    x[:, S.THETA] = np.radians(rng.uniform(-10, 10, n))
    x[:, S.Q] = rng.uniform(-0.2, 0.2, n)
    x[:, S.ETA1:] = rng.uniform(-0.05, 0.05, (n, 4))
    u = np.column_stack([rng.uniform(0.05, 1.2, n), np.radians(rng.uniform(-25, 25, n))])
    return x, u


def _central_difference(x, u):
    a = np.zeros((N_STATES, N_STATES))
    b = np.zeros((N_STATES, 2))
    for j in range(N_STATES):
        step = 1e-6 * max(1.0, abs(x[j]))
        e = np.zeros(N_STATES)
        e[j] = step
        a[:, j] = (dynamics.derivative(0, x + e, u, VEHICLE)
                   - dynamics.derivative(0, x - e, u, VEHICLE)) / (2 * step)
    for j in range(2):
        e = np.zeros(2)
        e[j] = 1e-7
        b[:, j] = (dynamics.derivative(0, x, u + e, VEHICLE)
                   - dynamics.derivative(0, x, u - e, VEHICLE)) / 2e-7
    return a, b


def test_jacobians_match_finite_differences_at_random_states():
    rng = np.random.default_rng(7)
    xs, us = _random_states(rng, 40)
    a_batch, b_batch = dynamics.jacobians(xs, us, VEHICLE)
    assert a_batch.shape == (40, 9, 9) and b_batch.shape == (40, 9, 2)
    for i in range(40):
        a_fd, b_fd = _central_difference(xs[i], us[i])
        # scale each row by its largest entry so tiny entries are compared fairly
        row_a = np.maximum(np.abs(a_fd).max(axis=1, keepdims=True), 1e-12)
        row_b = np.maximum(np.abs(b_fd).max(axis=1, keepdims=True), 1e-12)
        np.testing.assert_allclose(a_batch[i] / row_a, a_fd / row_a, atol=1e-6)
        np.testing.assert_allclose(b_batch[i] / row_b, b_fd / row_b, atol=1e-6)
        a1, b1 = dynamics.jacobians(xs[i], us[i], VEHICLE)
        np.testing.assert_array_equal(a1, a_batch[i])
        np.testing.assert_array_equal(b1, b_batch[i])


def test_batched_derivative_equals_loop_and_does_not_mutate_inputs():
    rng = np.random.default_rng(3)
    xs, us = _random_states(rng, 10)
    xs0, us0 = xs.copy(), us.copy()
    batch = dynamics.derivative(0, xs, us, VEHICLE)
    for i in range(10):
        np.testing.assert_allclose(batch[i], dynamics.derivative(0, xs[i], us[i], VEHICLE),
                                   rtol=1e-14, atol=0)
    np.testing.assert_array_equal(xs, xs0)
    np.testing.assert_array_equal(us, us0)


def _no_loads_vehicle():
    zero_aero = AeroCoefficients(*([0.0] * 12))
    flex = dataclasses.replace(VEHICLE.flex, N1_alpha2=0, N1_alpha=0, N1_0=0, N2_alpha2=0,
                               N2_alpha=0, N2_de=0, N2_0=0)
    return dataclasses.replace(VEHICLE, aero=zero_aero, thrust=ThrustFit((0.0,) * 8), flex=flex)


def test_no_aero_no_thrust_is_exact_ballistic_flight():
    """With L = D = T = M = 0 the point mass follows a parabola exactly (RK4 is exact on it)."""
    vehicle = _no_loads_vehicle()
    g = vehicle.atmosphere.gravity
    v0, gamma0, h0 = 7000.0, math.radians(10.0), 85_000.0
    x = np.zeros(N_STATES)
    x[S.H], x[S.V], x[S.ALPHA], x[S.THETA] = h0, v0, math.radians(2.0), gamma0 + math.radians(2.0)
    u = np.array([0.3, 0.1])
    # α is not an inertial quantity: the velocity turns, the body does not (Q = 0), so
    # γ = θ − α changes while θ stays. Track horizontal and vertical velocity instead.
    t, dt = 0.0, 0.002
    x_horizontal = 0.0
    for _ in range(5000):
        x = integrator.rk4_step(lambda t_, y: dynamics.derivative(t_, y, u, vehicle), t, x, dt)
        t += dt
    gamma = x[S.THETA] - x[S.ALPHA]
    vx, vz = x[S.V] * math.cos(gamma), x[S.V] * math.sin(gamma)
    assert vx == pytest.approx(v0 * math.cos(gamma0), rel=1e-9)
    assert vz == pytest.approx(v0 * math.sin(gamma0) - g * t, rel=1e-9)
    assert x[S.H] == pytest.approx(h0 + v0 * math.sin(gamma0) * t - 0.5 * g * t**2, rel=1e-9)
    assert x[S.THETA] == pytest.approx(gamma0 + math.radians(2.0), abs=1e-15)
    del x_horizontal


@pytest.mark.parametrize("mode", [1, 2])
def test_free_elastic_mode_rings_at_its_frequency_and_damping(mode):
    """No loads and no ψ coupling: η̈ + 2ζω η̇ + ω² η = 0, whose solution is closed form."""
    vehicle = _no_loads_vehicle()
    vehicle = dataclasses.replace(vehicle, flex=dataclasses.replace(vehicle.flex, psi1=0.0,
                                                                    psi2=0.0))
    fl = vehicle.flex
    omega, zeta = (fl.omega1, fl.zeta1) if mode == 1 else (fl.omega2, fl.zeta2)
    eta, eta_dot = (S.ETA1, S.ETA1_DOT) if mode == 1 else (S.ETA2, S.ETA2_DOT)
    x = np.zeros(N_STATES)
    x[S.H], x[S.V], x[eta] = 85_000.0, 7702.08, 0.01
    u = np.zeros(2)
    dt, n = 0.002, 2500
    trace = np.empty(n)
    for k in range(n):
        x = integrator.rk4_step(lambda t_, y: dynamics.derivative(t_, y, u, vehicle), 0, x, dt)
        trace[k] = x[eta]
    t = dt * np.arange(1, n + 1)
    wd = omega * math.sqrt(1 - zeta**2)
    exact = 0.01 * np.exp(-zeta * omega * t) * (np.cos(wd * t)
                                                + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))
    # RK4 at ωh ≤ 0.108: phase error ≈ (ωh)⁴/120 per radian, < 1e-4 of the amplitude here
    np.testing.assert_allclose(trace, exact, rtol=0, atol=1e-4 * 0.01)
    # and the measured frequency and damping from the zero crossings / log decrement
    peaks = [k for k in range(1, n - 1) if trace[k] > trace[k - 1] and trace[k] > trace[k + 1]]
    period = (t[peaks[-1]] - t[peaks[0]]) / (len(peaks) - 1)
    assert 2 * math.pi / period == pytest.approx(wd, rel=2e-3)
    decrement = math.log(trace[peaks[0]] / trace[peaks[-1]]) / (len(peaks) - 1)
    assert decrement / (2 * math.pi) == pytest.approx(zeta, rel=2e-2)
    assert x[eta_dot] != 0.0


def test_short_period_poles_at_trim_match_design_brief():
    """DESIGN §2: the rigid short period is unstable, poles near +1.7 and −1.8 rad/s."""
    result = trim.trim(85_000.0, 7702.08, VEHICLE)
    a, _ = dynamics.jacobians(result.state, result.inputs, VEHICLE)
    rigid = [S.H, S.V, S.ALPHA, S.THETA, S.Q]
    eig = np.linalg.eigvals(a[np.ix_(rigid, rigid)])
    real = sorted(e.real for e in eig if abs(e.imag) < 1e-9 and abs(e.real) > 0.5)
    assert real[-1] == pytest.approx(1.7, abs=0.15)
    assert real[0] == pytest.approx(-1.8, abs=0.15)


def test_specific_force_at_level_trim_balances_gravity():
    """In steady level flight the accelerometer reads 1 g 'up' rotated by α into the body."""
    result = trim.trim(85_000.0, 7702.08, VEHICLE)
    f = dynamics.specific_force_body(result.state, result.inputs, VEHICLE)
    g = VEHICLE.atmosphere.gravity
    theta = result.state[S.THETA]
    assert f[0] == pytest.approx(g * math.sin(theta), rel=1e-9)
    assert f[2] == pytest.approx(-g * math.cos(theta), rel=1e-9)
    assert f[1] == 0.0
    assert result.inputs[U.PHI] > 0


# ----------------------------------------------------------------------------- scalar form

_HIDDEN = (40.0, -20.0, 0.002, -0.003)  # (CL_alpha3, CM_q, CM_eta1, CM_eta2)


def _clear_increments(coefficients):
    """The clear (array) increments of hil.effects for these coefficients."""
    from hil import effects

    cl_alpha3, cm_q, cm_eta1, cm_eta2 = coefficients
    return effects.increments(effects.HiddenEffects(CM_q=cm_q, CL_alpha3=cl_alpha3,
                                                    CM_eta1=cm_eta1, CM_eta2=cm_eta2),
                              VEHICLE.geometry)


def test_math_functions_agree_with_numpys_on_this_build():
    """The scalar form's bit-for-bit claim rests on math.exp/sin/cos/log/sqrt and float ** n
    giving numpy's float64 results on the flight range (true of glibc and numpy's AVX2 loops;
    this test says so if a build differs)."""
    rng = np.random.default_rng(7)
    angles = rng.uniform(-0.6, 0.6, 100_000)
    exponents = -(rng.uniform(60_000, 110_000, 100_000) - 85_000.0) / 21_358.8
    ratios = rng.uniform(1.0, 100.0, 20_000)
    for fn, np_fn, values in ((math.sin, np.sin, angles), (math.cos, np.cos, angles),
                              (math.exp, np.exp, exponents),
                              (math.log, np.log, ratios), (math.sqrt, np.sqrt, ratios),
                              (lambda a: a**3, lambda a: a**3, angles),
                              (lambda a: a * a, lambda a: a**2, angles),
                              (lambda r: r**3.5, lambda r: r**3.5, ratios)):
        expected = np_fn(values)
        assert [fn(v) for v in values.tolist()] == expected.tolist()
        # 0-d arrays (what the clear form computes on one state) take the same loop
        assert float(np_fn(np.asarray(values[0]))) == expected[0]


@pytest.mark.parametrize("case", ["published", "table1_damage", "hidden_effects"])
def test_scalar_derivative_equals_the_clear_form_bit_for_bit(case):
    vehicle = VEHICLE.with_aero(VEHICLE.aero.scaled(0.6)) if case == "table1_damage" \
        else VEHICLE
    coefficients = _HIDDEN if case == "hidden_effects" else None
    increments = _clear_increments(coefficients) if coefficients else None
    model = dynamics.scalar_model(vehicle, coefficients)
    x, u = _random_states(np.random.default_rng(3), 3000)
    clear = dynamics.derivative(0.0, x, u, vehicle, increments)
    force = dynamics.specific_force_body(x, u, vehicle, increments)
    for i in range(len(x)):
        xi, phi, de = x[i].tolist(), float(u[i, 0]), float(u[i, 1])
        # one state at a time, as the plant calls the clear form
        one = dynamics.derivative(0.0, x[i], u[i], vehicle, increments)
        np.testing.assert_array_equal(one, clear[i])
        assert dynamics.derivative_scalar(xi, phi, de, model) == tuple(one.tolist())
        one_force = dynamics.specific_force_body(x[i], u[i], vehicle, increments)
        np.testing.assert_array_equal(one_force, force[i])
        assert dynamics.specific_force_scalar(xi, phi, de, model) == tuple(one_force.tolist())
        ld = dynamics.loads(x[i], u[i], vehicle, increments)
        assert dynamics.loads_scalar(xi, phi, de, model) == (
            float(ld.thrust), float(ld.lift), float(ld.drag), float(ld.moment))


def test_scalar_model_reads_the_vehicle():
    model = dynamics.scalar_model(VEHICLE)
    assert not model.increments and model.mass == VEHICLE.mass.mass
    assert model.coupling == pytest.approx(100.0 * 80.0 / 5.0e5)
    damaged = dynamics.scalar_model(VEHICLE.with_aero(VEHICLE.aero.scaled(0.6)))
    assert damaged.cm_de == 0.6 * VEHICLE.aero.CM_de


@pytest.mark.parametrize("case", ["published", "table1_damage", "hidden_effects"])
def test_compiled_derivative_equals_the_scalar_form_bit_for_bit(case):
    """The numba kernel the plant integrates with gives the scalar form's floats exactly
    (same operations in the same order; libm pow for α³, no fastmath), on random states and
    on the edges a flight can meet (α = 0, negative α, tiny and huge values)."""
    vehicle = VEHICLE.with_aero(VEHICLE.aero.scaled(0.6)) if case == "table1_damage" \
        else VEHICLE
    coefficients = _HIDDEN if case == "hidden_effects" else None
    model = dynamics.scalar_model(vehicle, coefficients)
    k = dynamics.scalar_model_array(model)
    x, u = _random_states(np.random.default_rng(5), 20_000)
    x[:50, S.ALPHA] = 0.0
    x[50:100, S.ALPHA] = -np.abs(x[50:100, S.ALPHA])
    x[100:150, S.ALPHA] = 1e-160  # α³ underflows
    out = np.empty(9)
    for i in range(len(x)):
        xi, phi, de = x[i].tolist(), float(u[i, 0]), float(u[i, 1])
        dynamics.derivative_compiled(x[i], phi, de, k, out)
        assert tuple(out.tolist()) == dynamics.derivative_scalar(xi, phi, de, model), i


def test_scalar_model_array_follows_the_field_order_the_kernel_reads():
    """derivative_compiled reads the model by index: the layout is pinned here."""
    model = dynamics.scalar_model(VEHICLE, _HIDDEN)
    k = dynamics.scalar_model_array(model)
    assert dynamics.SCALAR_MODEL_FIELDS[44] == "increments" and k[44] == 1.0
    assert [dynamics.SCALAR_MODEL_FIELDS[i] for i in (0, 4, 21, 29, 42, 45, 49)] == [
        "rho0", "mass", "beta1", "psi1", "coupling", "cl_alpha3", "cm_eta2"]
    assert k.tolist() == [float(v) for v in model] and not k.flags.writeable
