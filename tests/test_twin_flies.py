"""An augmented twin model flies: its extra terms enter the MPSP prediction (issue 5 step 5).

The terms beyond the published ones become coefficient increments of the rigid dynamics
(:class:`onboard.twin.ModelIncrement`); their partials enter hil.dynamics.jacobians. Checked
against central differences of hil.dynamics.derivative with the same increments.
"""

import numpy as np
import pytest

from hil import dynamics
from hil.mission import Mission
from hil.parameters import nominal
from hil.state import N_STATES, S
from onboard.twin import ModelIncrement, ModelStructure, TwinEstimate

VEHICLE = nominal()
AUGMENTED = ModelStructure.from_dict({
    "CL": ["alpha", "de", "one", "alpha3", "qbar"],
    "CD": ["alpha2", "alpha", "de2", "de", "one", "mach"],
    "CM": ["alpha2", "alpha", "de", "one", "qhat", "alpha_de"]})
EXTRA = {"CL_alpha3": 40.0, "CL_qbar": 2e-3, "CD_mach": 1e-3, "CM_qhat": -1000.0,
         "CM_alpha_de": 0.5}


def _estimate(structure=AUGMENTED, extra=EXTRA):
    values = dict(zip(VEHICLE.aero.names(), VEHICLE.aero.as_array().tolist(), strict=True))
    values.update(extra)
    names = structure.coefficient_names()
    return TwinEstimate(
        t=0.0, structure=structure, values={n: values[n] for n in names},
        sigmas={n: 0.0 for n in names}, ls_sigmas={n: 0.0 for n in names}, covariances={},
        informative={}, reasons={}, variance_ratio={}, min_information={}, condition={},
        noise_sigma={}, prior_relaxed={}, samples_used=0, change_detected=False,
        last_change=None)


def _states(n=25, seed=3):
    rng = np.random.default_rng(seed)
    x = np.zeros((n, N_STATES))
    x[:, S.H] = rng.uniform(80_000, 90_000, n)
    x[:, S.V] = rng.uniform(7_000, 8_500, n)
    x[:, S.ALPHA] = np.radians(rng.uniform(-2, 6, n))
    x[:, S.THETA] = np.radians(rng.uniform(-5, 5, n))
    x[:, S.Q] = rng.uniform(-0.1, 0.1, n)
    u = np.column_stack([rng.uniform(0.1, 1.0, n), np.radians(rng.uniform(-10, 25, n))])
    return x, u


def test_increment_values_are_the_extra_terms_and_none_for_the_published_structure():
    inc = ModelIncrement.of(_estimate(), VEHICLE)
    x, u = _states(5)
    dcl, dcd, dcm = inc(x, u)
    a, de, q, v = x[:, S.ALPHA], u[:, 1], x[:, S.Q], x[:, S.V]
    h = x[:, S.H]
    # q̄/1000 psf = ½ρ0 e^{−(h−h0)/hs} V²/1000 (hil.atmosphere, closed form)
    rho = VEHICLE.atmosphere.rho0 * np.exp(-(h - VEHICLE.atmosphere.h0) / VEHICLE.atmosphere.hs)
    np.testing.assert_allclose(dcl, 40.0 * a**3 + 2e-3 * 0.5 * rho * v**2 / 1000.0, rtol=1e-12)
    np.testing.assert_allclose(dcm, -1000.0 * q * 8.5 / v + 0.5 * a * de, rtol=1e-12)
    assert np.all((dcd > 1e-3 * 5) & (dcd < 1e-3 * 12))  # Mach 7–8.5 here
    assert ModelIncrement.of(_estimate(ModelStructure.published(), {}), VEHICLE) is None


def test_increment_takes_each_estimates_values_for_one_structure():
    """ModelIncrement.of plans the extra terms once per structure (cached) and takes the
    coefficients from each estimate; a term the rigid state cannot fly is refused each time."""
    first = ModelIncrement.of(_estimate(), VEHICLE)
    second = ModelIncrement.of(_estimate(extra={**EXTRA, "CM_qhat": -500.0}), VEHICLE)
    assert [(i, t.name, v) for i, t, v in first.terms] == [
        (0, "alpha3", 40.0), (0, "qbar", 2e-3), (1, "mach", 1e-3), (2, "qhat", -1000.0),
        (2, "alpha_de", 0.5)]
    assert [v for _, _, v in second.terms] == [40.0, 2e-3, 1e-3, -500.0, 0.5]
    unflyable = ModelStructure.from_dict({"CL": ["alpha", "de", "one"],
                                          "CD": ["alpha2", "alpha", "de2", "de", "one"],
                                          "CM": ["alpha2", "alpha", "de", "one", "eta1"]})
    for _ in range(2):
        with pytest.raises(ValueError, match="prediction model cannot compute"):
            ModelIncrement.of(_estimate(unflyable, {"CM_eta1": 1.0}), VEHICLE)


def test_jacobians_with_the_increment_match_finite_differences():
    inc = ModelIncrement.of(_estimate(), VEHICLE)
    xs, us = _states()
    a, b = dynamics.jacobians(xs, us, VEHICLE, inc, inc.jacobian)
    for i in range(len(xs)):
        x, u = xs[i], us[i]
        a_fd = np.zeros((N_STATES, N_STATES))
        b_fd = np.zeros((N_STATES, 2))
        for j in range(N_STATES):
            e = np.zeros(N_STATES)
            e[j] = 1e-6 * max(1.0, abs(x[j]))
            a_fd[:, j] = (dynamics.derivative(0, x + e, u, VEHICLE, inc)
                          - dynamics.derivative(0, x - e, u, VEHICLE, inc)) / (2 * e[j])
        for j in range(2):
            e = np.zeros(2)
            e[j] = 1e-7
            b_fd[:, j] = (dynamics.derivative(0, x, u + e, VEHICLE, inc)
                          - dynamics.derivative(0, x, u - e, VEHICLE, inc)) / 2e-7
        row_a = np.maximum(np.abs(a_fd).max(axis=1, keepdims=True), 1e-12)
        row_b = np.maximum(np.abs(b_fd).max(axis=1, keepdims=True), 1e-12)
        np.testing.assert_allclose(a[i] / row_a, a_fd / row_a, atol=2e-6)
        np.testing.assert_allclose(b[i] / row_b, b_fd / row_b, atol=2e-6)
    # and the increment matters: without it the Q̇ row's ∂/∂Q differs by q̄Sc̄·C_M,q·c̄/(2V)/Iyy
    a0, _ = dynamics.jacobians(xs, us, VEHICLE)
    assert np.all(np.abs(a[:, S.Q, S.Q] - a0[:, S.Q, S.Q]) > 0.01)


def test_increments_need_their_partials():
    inc = ModelIncrement.of(_estimate(), VEHICLE)
    x, u = _states(2)
    with pytest.raises(ValueError, match="together"):
        dynamics.jacobians(x, u, VEHICLE, inc)


def test_dt_mpsp_predicts_with_the_augmented_model():
    from onboard.controllers import make_controller
    from onboard.mpsp import StabilisedModel

    ctrl = make_controller("dt-mpsp", VEHICLE)
    est = _estimate()
    ctrl.update_model(VEHICLE.with_aero(est.base_aero), ModelIncrement.of(est, VEHICLE))
    assert ctrl.increment is not None
    # the prediction with the pitch-damping term differs from the published one
    x0 = np.array([85_000.0, 7702.08, np.radians(1.6443), np.radians(1.6443), 0.02])
    controls = np.tile(ctrl.trim_inputs, (30, 1))
    with_inc = StabilisedModel(VEHICLE, ctrl.inner_loop, increment=ctrl.increment)
    plain = StabilisedModel(VEHICLE, ctrl.inner_loop)
    p1, p0 = with_inc.propagate(x0, controls), plain.propagate(x0, controls)
    assert np.max(np.abs(p1.states[:, S.Q] - p0.states[:, S.Q])) > 1e-4
    # the fast rollout (Python floats) equals the numpy path through hil.dynamics
    pn = with_inc.propagate_numpy(x0, controls)
    np.testing.assert_allclose(p1.states, pn.states, rtol=1e-10, atol=1e-9)
    phi, elevator, info = ctrl.command(x0, 0.0, Mission("m", 10.0))
    assert info["success"] and 0.0 <= phi <= 1.2 and abs(elevator) <= np.radians(30.0)


def test_the_flight_computer_feeds_every_flyable_signal():
    """A structure with q̂, Mach and q̄ terms: the flight computer supplies each signal, q̄ as
    ½ρ(h)V²/1000 psf of its estimate (the analysis's unit), and the twin fits them."""
    from hil import atmosphere
    from hil.plant import Plant
    from hil.scenario import load_scenario
    from onboard.flight_computer import FlightComputer, FlightComputerConfig

    scenario = load_scenario("paper")
    plant = Plant(scenario, apply_scheduled_faults=False)
    computer = FlightComputer(Mission.of(scenario), FlightComputerConfig(structure=AUGMENTED),
                              vehicle=plant.published)
    for _ in range(300):
        plant.step(computer.step(plant.sense()))
    est = computer.estimate
    values = computer._twin_samples(est)
    rho = float(atmosphere.density(est.h, VEHICLE.atmosphere))
    assert values["qbar"] == pytest.approx(0.5 * rho * est.V**2 / 1000.0, rel=1e-12)
    assert 1.5 < values["qbar"] < 2.5  # about 2000 psf at 85 000 ft, Mach 8
    assert values["mach"] == pytest.approx(
        est.V / float(atmosphere.speed_of_sound(est.h, VEHICLE.atmosphere)), rel=1e-12)
    assert "CL_qbar" in computer.twin.solve(est.t_us * 1e-6).values
