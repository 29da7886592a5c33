"""MPSP (onboard/mpsp.py) and the controllers built on it (onboard/controllers.py).

Closed forms first (MPSP on a linear system is exact in one iteration), then cross-path
consistency (the float model against hil.dynamics, Jacobians and sensitivities against finite
differences), then the HFV: trim is a fixed point, failures are values, bounds hold, and
closed-loop flights of the paper's scenario in-process (true states, sensors off, 20 ms
control period = 5 plant frames per command).
"""

import ast
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from hfv.responder import TrimHoldController
from hil import dynamics, trim
from hil.measurements import ActuatorCommand
from hil.mission import Mission
from hil.parameters import nominal
from hil.plant import Plant
from hil.scenario import load_scenario, reference_commands
from hil.sensors import SensorConfig
from hil.state import S
from onboard import controllers, mpsp
from onboard.controllers import CONTROLLER_NAMES, make_controller

ROOT = Path(__file__).resolve().parents[1]
VEHICLE = nominal()
DAMAGED = VEHICLE.with_aero(VEHICLE.aero.scaled(0.6))
H0, V0 = 85_000.0, 7702.08
TRIM = trim.trim(H0, V0, VEHICLE)
LOOP = mpsp.design_inner_loop(VEHICLE, H0, V0)


def _random_rigid_states(rng, n):
    x = np.zeros((n, 5))
    x[:, S.H] = rng.uniform(80_000, 90_000, n)
    x[:, S.V] = rng.uniform(7_000, 8_500, n)
    x[:, S.ALPHA] = np.radians(rng.uniform(-2, 6, n))
    x[:, S.THETA] = x[:, S.ALPHA] + np.radians(rng.uniform(-2, 2, n))
    x[:, S.Q] = np.radians(rng.uniform(-3, 3, n))
    v = np.column_stack([rng.uniform(0.1, 1.1, n), np.radians(rng.uniform(0, 25, n))])
    return x, v


# --------------------------------------------------------------------------- closed forms


def _linear_problem(seed=3, n=4, m=2, steps=20):
    rng = np.random.default_rng(seed)
    a = np.eye(n) + 0.1 * rng.standard_normal((n, n))
    b = 0.1 * rng.standard_normal((n, m))
    c = rng.standard_normal((2, n))
    return a, b, c, rng.standard_normal(n), rng.standard_normal(2) * 3.0


def test_linear_terminal_constraint_is_exact_in_one_iteration_and_minimum_energy():
    a, b, c, x0, target = _linear_problem()
    steps, weights = 20, np.array([2.0, 0.5])
    model = mpsp.LinearModel(a, b, c)
    guess = np.random.default_rng(9).standard_normal((steps, 2))  # any guess
    result = mpsp.solve_mpsp(model, x0, guess, target[None, :], [steps], weights,
                             preferred=None, max_iterations=1, verify=True)
    assert result.success and result.iterations == 1
    # closed form: u_k = R⁻¹ Bᵀ (Aᵀ)^{N−1−k} Cᵀ (C W Cᵀ)⁻¹ (y* − C A^N x0),
    # W = Σ_k A^{N−1−k} B R⁻¹ Bᵀ (Aᵀ)^{N−1−k}  (the weighted controllability Gramian)
    r_inv = np.diag(1.0 / weights)
    powers = [np.linalg.matrix_power(a, j) for j in range(steps + 1)]
    gram = sum(powers[steps - 1 - k] @ b @ r_inv @ b.T @ powers[steps - 1 - k].T
               for k in range(steps))
    lam = np.linalg.solve(c @ gram @ c.T, target - c @ powers[steps] @ x0)
    closed = np.array([r_inv @ b.T @ powers[steps - 1 - k].T @ c.T @ lam for k in range(steps)])
    np.testing.assert_allclose(result.controls, closed, rtol=1e-9, atol=1e-12)
    # the constraint is met exactly by the nonlinear (here linear) propagation
    np.testing.assert_allclose(result.output_error, 0.0, atol=1e-9)
    np.testing.assert_allclose(result.multipliers, lam, rtol=1e-9)


def test_linear_control_points_match_the_stacked_closed_form():
    a, b, c, x0, _ = _linear_problem(seed=5)
    steps, points = 20, [7, 14, 20]
    targets = np.array([[1.0, -2.0], [0.5, 0.5], [3.0, 1.0]])
    weights = np.array([1.0, 3.0])
    preferred = np.array([0.2, -0.1])
    result = mpsp.solve_mpsp(mpsp.LinearModel(a, b, c), x0, np.zeros((steps, 2)), targets,
                             points, weights, preferred=preferred, verify=True)
    # G_{i,k} = C A^{n_i−1−k} B for k < n_i (explicit powers, not the recursion)
    g = np.zeros((2 * len(points), 2 * steps))
    free = np.zeros(2 * len(points))
    for i, n_i in enumerate(points):
        for k in range(n_i):
            g[2 * i:2 * i + 2, 2 * k:2 * k + 2] = c @ np.linalg.matrix_power(a, n_i - 1 - k) @ b
        free[2 * i:2 * i + 2] = c @ np.linalg.matrix_power(a, n_i) @ x0
    w_inv = np.tile(1.0 / weights, steps)
    z_bar = np.tile(preferred, steps)
    lam = np.linalg.solve((g * w_inv) @ g.T, targets.ravel() - free - g @ z_bar)
    closed = (z_bar + w_inv * (g.T @ lam)).reshape(steps, 2)
    np.testing.assert_allclose(result.controls, closed, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(result.output_error, 0.0, atol=1e-9)
    # and the backward recursion gives the same G
    phi = np.broadcast_to(a, (steps, 4, 4))
    gam = np.broadcast_to(b, (steps, 4, 2))
    sens = mpsp.sensitivities(phi, gam, [(n_i, c) for n_i in points])
    np.testing.assert_allclose(sens.reshape(len(points) * 2, steps * 2), g, atol=1e-13)


# --------------------------------------------------------------------------- the HFV model


@pytest.mark.parametrize("vehicle, effectiveness", [(VEHICLE, 1.0), (DAMAGED, 1.0),
                                                    (VEHICLE, 0.6)])
def test_float_model_equals_hil_dynamics(vehicle, effectiveness):
    rng = np.random.default_rng(11)
    xs, vs = _random_rigid_states(rng, 25)
    model = mpsp.StabilisedModel(vehicle, LOOP, elevator_effectiveness=effectiveness)
    numpy_path = model.derivative(xs, vs)  # through hil.dynamics.derivative (ψ = 0)
    floats = np.array([model._rhs(*x, *v) for x, v in zip(xs, vs, strict=True)])
    scale = np.maximum(np.abs(numpy_path), 1e-9)
    assert np.max(np.abs(floats - numpy_path) / scale) < 1e-10
    # whole horizons: the float RK4 against the same RK4 through hil.dynamics
    controls = vs[:30] if len(vs) >= 30 else np.resize(vs, (30, 2))
    fast = model.propagate(xs[0], controls)
    slow = model.propagate_numpy(xs[0], controls)
    np.testing.assert_allclose(fast.states, slow.states, rtol=1e-11, atol=1e-9)
    np.testing.assert_allclose(fast.stages, slow.stages, rtol=1e-11, atol=1e-9)


@pytest.mark.parametrize("vehicle, effectiveness", [(VEHICLE, 1.0), (DAMAGED, 1.0),
                                                    (VEHICLE, 0.6)])
def test_fast_rigid_jacobian_is_bit_equal_to_the_one_through_hil_dynamics(vehicle,
                                                                         effectiveness):
    """The fast form (rigid rows only) against the clear one (hil.dynamics.jacobians of the
    9-state model, then the chain rule through the inner loop): the same numbers, bit for
    bit, on a horizon of stage states (N, 4, 5) with controls held per step, as
    discrete_jacobians calls them."""
    rng = np.random.default_rng(21)
    xs, vs = _random_rigid_states(rng, 120)
    loop = mpsp.design_inner_loop(VEHICLE, H0, V0, elevator_effectiveness=effectiveness)
    model = mpsp.StabilisedModel(vehicle, loop, elevator_effectiveness=effectiveness)
    stages, controls = xs.reshape(30, 4, 5), vs[::4][:, None, :]
    fast = model._rigid_jacobian_blocks(stages, controls)
    clear = model._jacobian_blocks(stages, controls)
    assert fast.shape == clear.shape == (30, 4, 5, 7)
    np.testing.assert_array_equal(fast, clear)
    # and the discrete Jacobians (which use the fast form) on a propagated horizon
    pred = model.propagate(xs[0], vs[:30])
    phi, gamma = model.discrete_jacobians(pred, vs[:30])
    ab = model._jacobian_blocks(pred.stages, vs[:30, None, :])
    h = model.step_s
    j1 = ab[:, 0]
    j2 = ab[:, 1] + (0.5 * h) * (ab[:, 1, :, :5] @ j1)
    j3 = ab[:, 2] + (0.5 * h) * (ab[:, 2, :, :5] @ j2)
    j4 = ab[:, 3] + h * (ab[:, 3, :, :5] @ j3)
    total = (h / 6.0) * (j1 + 2.0 * (j2 + j3) + j4)
    total[:, range(5), range(5)] += 1.0
    np.testing.assert_array_equal(phi, total[..., :5])
    np.testing.assert_array_equal(gamma, total[..., 5:])


def test_kept_model_and_posed_problem_give_the_plans_of_a_fresh_solve():
    """Mpsp.solve keeps its prediction model (same vehicle object) and the posed problem
    between solves: along a warm-started sequence (the commanded step, with bounds, path
    rows and relaxation), every plan equals solve_mpsp's on a freshly built model."""
    mission = Mission.of(load_scenario("paper"))
    solver = _solver()
    config = solver.config
    x = TRIM.state[:5].copy()
    active = 0
    for i in range(12):
        t = 0.02 * i
        guess = solver.warm_start(t)
        cold = not solver.has_plan(t)
        vehicle = VEHICLE if i < 6 else DAMAGED  # a new model half-way
        result = solver.solve(x, t, mission, vehicle)
        fresh = mpsp.solve_mpsp(
            mpsp.StabilisedModel(vehicle, LOOP, config.step_s), x, guess,
            mpsp.reference_outputs(mission, t + config.step_s
                                   * np.asarray(config.control_points)),
            config.control_points, config.control_weights, preferred=TRIM.inputs,
            lower=[config.phi_bounds[0], -config.feedforward_limit],
            upper=[config.phi_bounds[1], config.feedforward_limit],
            paths=solver.path_constraints(LOOP),
            max_iterations=config.cold_start_iterations if cold else config.max_iterations,
            tolerance=config.tolerance, max_bound_passes=config.max_bound_passes,
            relaxation=config.relaxation, verify=config.verify,
            condition_limit=config.condition_limit)
        assert result.success and fresh.success
        np.testing.assert_array_equal(result.controls, fresh.controls)
        np.testing.assert_array_equal(result.predicted_states, fresh.predicted_states)
        assert (result.relaxed, result.path_active, result.fixed_at_bounds) == \
            (fresh.relaxed, fresh.path_active, fresh.fixed_at_bounds)
        active += result.path_active + result.fixed_at_bounds
        x = result.predicted_states[1] * 0.2 + x * 0.8  # move along the plan
    assert active > 0  # the bounds took part
    # a non-finite state takes the checked path and fails as a value
    bad = solver.solve(np.full(5, np.nan), 0.3, mission, VEHICLE)
    assert not bad.success and "non-finite" in bad.message


def test_a_new_coefficient_set_reuses_the_last_models_kernel_numbers_bit_for_bit():
    """When only the coefficients change (the twin's estimate, a new AeroCoefficients in the
    same vehicle), Mpsp builds the kernel's numbers from the last model's
    (mpsp.kernel_with_aero): the same as kernel_parameters of the new vehicle, bit for bit."""
    base = mpsp.kernel_parameters(VEHICLE, LOOP, 1.0)
    for aero in (DAMAGED.aero, VEHICLE.aero.scaled(1.1)):
        vehicle = VEHICLE.with_aero(aero)
        par, terms = mpsp.kernel_with_aero(base, aero)
        fresh_par, fresh_terms = mpsp.kernel_parameters(vehicle, LOOP, 1.0)
        assert par.tobytes() == fresh_par.tobytes() and np.array_equal(terms, fresh_terms)
    assert base[0].tobytes() == mpsp.kernel_parameters(VEHICLE, LOOP, 1.0)[0].tobytes()
    solver = _solver()
    solver._prediction_model(VEHICLE, LOOP, 1.0, None)
    twin_vehicle = VEHICLE.with_aero(VEHICLE.aero.scaled(0.9))
    kept = solver._prediction_model(twin_vehicle, LOOP, 1.0, None)
    fresh = mpsp.StabilisedModel(twin_vehicle, LOOP, solver.config.step_s)
    assert kept._kernel[0].tobytes() == fresh._kernel[0].tobytes()
    # another vehicle (not the same mass object): computed afresh
    other = dataclasses.replace(twin_vehicle, mass=dataclasses.replace(VEHICLE.mass))
    assert solver._prediction_model(other, LOOP, 1.0, None)._kernel[0].tobytes() == \
        mpsp.kernel_parameters(other, LOOP, 1.0)[0].tobytes()


def test_inner_loop_elevator_of_one_state_is_the_broadcasting_forms_bit_for_bit():
    """InnerLoop.elevator_of_state (the controller's per-command form) equals
    float(InnerLoop.elevator(x, w)): inside the limits, clipped at each limit, 9-state x,
    NaN."""
    rng = np.random.default_rng(3)
    x_k = np.asarray(LOOP.reference)
    for i in range(300):
        x = x_k + rng.normal(0.0, [50.0, 5.0, 0.02, 0.02, 0.05]) * (1 + 20 * (i % 3 == 0))
        w = float(rng.normal(0.0, 0.3))
        ours, theirs = LOOP.elevator_of_state(x, w), float(LOOP.elevator(x, w))
        assert type(ours) is float and ours.hex() == theirs.hex()
        x9 = np.concatenate([x, rng.normal(size=4)])
        assert LOOP.elevator_of_state(x9, w) == float(LOOP.elevator(x9, w))
    assert math.isnan(LOOP.elevator_of_state(x_k, math.nan))
    assert math.isnan(float(LOOP.elevator(x_k, math.nan)))
    assert abs(LOOP.elevator_of_state(x_k, 5.0)) == LOOP.elevator_limit


def test_a_solves_result_objects_are_their_constructors():
    """Mpsp.solve's MpspResult and StaticSolution, built by filling __dict__
    (mpsp._filled), hold exactly their dataclass fields in order and equal the
    constructors' objects of the same values."""
    mission = Mission.of(load_scenario("paper"))
    solver = _solver()
    x = TRIM.state[:5].copy()
    for i in range(3):
        result = solver.solve(x, 0.02 * i, mission, VEHICLE)
        assert result.success
        names = [f.name for f in dataclasses.fields(mpsp.MpspResult)]
        assert list(vars(result)) == names
        rebuilt = mpsp.MpspResult(**{n: getattr(result, n) for n in names})
        assert repr(rebuilt) == repr(result)
    solution = mpsp._static_solution(0, np.zeros(4), np.zeros(2), 1, 0, 2.0, 3.0, 0, 4)
    names = [f.name for f in dataclasses.fields(mpsp.StaticSolution)]
    assert list(vars(solution)) == names
    assert solution == mpsp.StaticSolution(True, solution.controls, solution.multipliers, 1, 0,
                                           2.0, "ok", feasible=True, relaxed=False)
    clipped = mpsp._static_solution(0, np.zeros(4), np.zeros(2), 1, 0, 2.0, 3.0, 3, 4)
    assert not clipped.feasible and clipped.message.startswith("regularised λ; bounds")


def test_rigid_model_is_the_flexible_one_without_coupling():
    """With ψ1 = ψ2 = 0 the rigid rows of hil.dynamics do not depend on the bending states."""
    x = TRIM.state.copy()
    x[S.ETA1:] = [0.3, -0.2, 0.1, 0.4]
    rigid = mpsp.rigid_vehicle(VEHICLE)
    with_flex = dynamics.derivative(0.0, x, TRIM.inputs, rigid)[:5]
    without = dynamics.derivative(0.0, np.r_[x[:5], np.zeros(4)], TRIM.inputs, rigid)[:5]
    np.testing.assert_array_equal(with_flex, without)


def test_inner_loop_stabilises_the_short_period_nominal_and_damaged():
    for vehicle, worst in ((VEHICLE, -2.0), (DAMAGED, -1.5)):
        point = trim.trim(H0, V0, vehicle)
        model = mpsp.StabilisedModel(vehicle, LOOP)
        w = LOOP.feedforward(point.state[:5], point.inputs[1])
        a_cl, _ = model.jacobians(point.state[:5], np.array([point.inputs[0], w]))
        eig = np.linalg.eigvals(a_cl)
        fast = eig[np.abs(eig) > 0.5]  # the short period (the rest: phugoid, altitude)
        assert len(fast) == 2 and np.all(fast.real < worst), eig
        assert np.all(eig.real < 1e-3), eig  # nothing unstable left
    # the bare vehicle is unstable (DESIGN §2: +1.7 rad/s)
    a, _ = dynamics.jacobians(TRIM.state, TRIM.inputs, mpsp.rigid_vehicle(VEHICLE))
    assert np.max(np.linalg.eigvals(a[:5, :5]).real) == pytest.approx(1.67, abs=0.05)


def _central(f, x, steps):
    cols = []
    for j, h in enumerate(steps):
        e = np.zeros_like(x)
        e[j] = h
        cols.append((f(x + e) - f(x - e)) / (2 * h))
    return np.stack(cols, axis=-1)


def test_closed_loop_jacobians_match_finite_differences():
    """Chain rule through the inner loop (continuous) and through RK4 (discrete)."""
    rng = np.random.default_rng(4)
    xs, vs = _random_rigid_states(rng, 8)
    x_steps = np.array([1e-2, 1e-3, 1e-7, 1e-7, 1e-7])
    v_steps = np.array([1e-6, 1e-7])
    for effectiveness in (1.0, 0.6):
        model = mpsp.StabilisedModel(DAMAGED, LOOP, elevator_effectiveness=effectiveness)
        a_cl, b_cl = model.jacobians(xs, vs)  # one batched call
        for i in range(len(xs)):
            f = model.derivative
            a_fd = _central(lambda x, i=i, f=f: f(x, vs[i]), xs[i], x_steps)
            b_fd = _central(lambda v, i=i, f=f: f(xs[i], v), vs[i], v_steps)
            row_a = np.maximum(np.abs(a_fd).max(axis=1, keepdims=True), 1e-12)
            row_b = np.maximum(np.abs(b_fd).max(axis=1, keepdims=True), 1e-12)
            np.testing.assert_allclose(a_cl[i] / row_a, a_fd / row_a, atol=1e-6)
            np.testing.assert_allclose(b_cl[i] / row_b, b_fd / row_b, atol=1e-6)
    # discrete: ∂F/∂x and ∂F/∂v of the RK4 step, along a horizon
    model = mpsp.StabilisedModel(VEHICLE, LOOP)
    controls = np.tile([0.5, TRIM.inputs[1]], (30, 1)) + 0.01 * rng.standard_normal((30, 2))
    x0 = TRIM.state[:5] + np.array([20.0, 5.0, 0.01, 0.005, 0.01])
    pred = model.propagate(x0, controls)
    phi, gamma = model.discrete_jacobians(pred, controls)
    assert phi.shape == (30, 5, 5) and gamma.shape == (30, 5, 2)

    def step(x, v):
        return model.propagate(x, v[None, :]).states[1]

    for k in (0, 13, 29):
        # larger steps than above: h ≈ 85 000 ft carries round-off of 1e-11 ft
        xk, vk = pred.states[k], controls[k]
        phi_fd = _central(lambda x, vk=vk: step(x, vk), xk, 100 * x_steps)
        gam_fd = _central(lambda v, xk=xk: step(xk, v), vk, 100 * v_steps)
        row = np.maximum(np.abs(phi_fd).max(axis=1, keepdims=True), 1e-12)
        np.testing.assert_allclose(phi[k] / row, phi_fd / row, atol=1e-5)
        row = np.maximum(np.abs(gam_fd).max(axis=1, keepdims=True), 1e-12)
        np.testing.assert_allclose(gamma[k] / row, gam_fd / row, atol=1e-5)


def test_output_sensitivities_match_finite_differences_over_the_horizon():
    model = mpsp.StabilisedModel(VEHICLE, LOOP)
    rng = np.random.default_rng(8)
    controls = np.tile([0.4, TRIM.inputs[1]], (30, 1)) + 0.005 * rng.standard_normal((30, 2))
    x0 = TRIM.state[:5]
    points = [10, 20, 30]
    pred = model.propagate(x0, controls)
    phi, gamma = model.discrete_jacobians(pred, controls)
    sens = mpsp.sensitivities(phi, gamma, [(k, mpsp.OUTPUT_MATRIX) for k in points])
    assert sens.shape == (6, 30, 2)

    def outputs(z):
        return model.propagate(x0, z.reshape(30, 2)).states[points][:, :2].ravel()

    z = controls.ravel()
    for j in (0, 1, 17, 30, 41, 58):  # Φ and w at several steps
        h = 1e-4 if j % 2 == 0 else 1e-5  # h ≈ 85 000 ft: round-off ~1e-11 ft
        e = np.zeros_like(z)
        e[j] = h
        fd = (outputs(z + e) - outputs(z - e)) / (2 * h)
        np.testing.assert_allclose(sens[:, j // 2, j % 2], fd, rtol=1e-5,
                                   atol=1e-6 * np.abs(fd).max())
    assert np.all(sens[0:2, 10:] == 0.0)  # a control cannot move an output before it


# --------------------------------------------------------------------------- solves on the HFV


def _solver(**config):
    return mpsp.Mpsp(LOOP, TRIM.inputs, mpsp.MpspConfig(**config))


def test_trim_with_no_reference_change_stays_at_trim():
    solver = _solver()
    reference = np.array([H0, V0])
    for t in (0.0, 0.02, 0.04, 0.1, 0.2):
        result = solver.solve(TRIM.state, t, reference, VEHICLE)
        assert result.success, result.message
        np.testing.assert_allclose(result.controls, np.tile(TRIM.inputs, (30, 1)), atol=1e-6)
        np.testing.assert_allclose(result.output_error, 0.0, atol=1e-6)
    for name in ("nominal-mpsp", "dt-mpsp", "loe-ftc"):
        phi, elevator, info = make_controller(name).command(TRIM.state[:5], 0.0, reference)
        assert info["success"]
        assert abs(phi - TRIM.inputs[0]) < 1e-6 and abs(elevator - TRIM.inputs[1]) < 1e-6


def test_warm_start_is_the_last_plan_shifted():
    solver = _solver()
    mission = Mission.of(load_scenario("paper"))
    first = solver.solve(TRIM.state, 0.0, mission, VEHICLE)
    assert first.success and first.iterations >= 1
    shifted = solver.warm_start(0.1)  # exactly one step later
    np.testing.assert_array_equal(shifted[:-1], first.controls[1:])
    np.testing.assert_array_equal(shifted[-1], first.controls[-1])
    np.testing.assert_allclose(solver.warm_start(0.05)[0], first.controls[:2].mean(axis=0))
    assert not solver.has_plan(-1.0) and not solver.has_plan(3.0)


def test_each_solve_predicts_with_the_vehicle_it_is_given():
    mission = Mission.of(load_scenario("paper"))
    x = TRIM.state[:5]
    a = _solver().solve(x, 0.0, mission, VEHICLE)
    b = _solver().solve(x, 0.0, mission, DAMAGED)
    assert a.success and b.success
    assert np.max(np.abs(a.controls - b.controls)) > 1e-3
    # one solver, the vehicle changed between two solves at the same time and state
    solver = _solver()
    solver.solve(x, 0.0, mission, VEHICLE)
    solver._plan_t = -0.02  # the same warm start for both
    plan = solver._plan.copy()
    nominal_again = solver.solve(x, 0.0, mission, VEHICLE)
    solver._plan, solver._plan_t = plan, -0.02
    damaged = solver.solve(x, 0.0, mission, DAMAGED)
    assert np.max(np.abs(nominal_again.controls - damaged.controls)) > 1e-3
    # the controllers: dt-mpsp uses update_model at the next command, nominal-mpsp ignores it
    outs = {}
    for name in ("nominal-mpsp", "dt-mpsp"):
        before = make_controller(name).command(x, 0.0, mission)
        updated = make_controller(name)
        updated.update_model(DAMAGED)
        outs[name] = (before, updated.command(x, 0.0, mission))
    (b_phi, b_de, _), (u_phi, u_de, u_info) = outs["dt-mpsp"]
    assert u_info["model"] == "twin" and u_info["model_updates"] == 1
    assert abs(u_de - b_de) > 1e-4 or abs(u_phi - b_phi) > 1e-4
    (b_phi, b_de, _), (u_phi, u_de, u_info) = outs["nominal-mpsp"]
    assert u_info["model"] == "published" and (u_phi, u_de) == (b_phi, b_de)


def test_loe_ftc_assumes_elevator_effectiveness_after_the_declared_fault():
    loe = make_controller("loe-ftc", fault_time_s=10.0)
    vehicle, rho, loop, _ = loe.prediction(9.99)
    assert rho == 1.0 and loop == loe.inner_loop
    vehicle, rho, loop, label = loe.prediction(10.0)
    assert vehicle == VEHICLE and rho == controllers.LOE_EFFECTIVENESS and "LOE" in label
    # the inner loop redesigned for the assumed 0.6 elevator: stronger gains
    assert abs(loop.gain[S.ALPHA]) > 1.2 * abs(loe.inner_loop.gain[S.ALPHA])
    oracle = make_controller("oracle-mpsp", true_vehicle=DAMAGED, fault_time_s=10.0)
    assert oracle.prediction(9.0)[0] == VEHICLE and oracle.prediction(10.0)[0] == DAMAGED


def test_bounds_hold_in_a_demanding_plan():
    """The paper's commanded step from a cold start: Φ saturates and the planned elevator
    reaches its ±30° path constraint; both bounds hold exactly in the returned plan."""
    mission = Mission.of(load_scenario("paper"))
    result = _solver(verify=True).solve(TRIM.state, 0.0, mission, VEHICLE)
    assert result.success and result.converged, result.message
    phi, w = result.controls[:, 0], result.controls[:, 1]
    assert np.all((phi >= 0.0) & (phi <= 1.2)) and np.all(np.abs(w) <= math.radians(30.0))
    assert result.fixed_at_bounds > 0 and np.isclose(phi.max(), 1.2)  # Φ at its bound
    assert result.path_active > 0  # the elevator at its bound on some steps
    # the planned elevator of the inner loop, on the (verified, nonlinear) prediction
    elevator = LOOP.unsaturated(result.predicted_states[:-1], w)
    assert np.max(np.abs(elevator)) <= math.radians(30.0) + math.radians(0.1)
    # an α envelope is available as a path constraint too
    solver = _solver(max_iterations=3, alpha_bounds=(math.radians(-2.0), math.radians(3.0)))
    result = solver.solve(TRIM.state, 0.0, np.array([H0 + 100.0, V0 + 10.0]), VEHICLE)
    assert result.success and result.path_active > 0
    assert np.max(result.predicted_states[:, S.ALPHA]) <= math.radians(3.0) + math.radians(0.1)
    # out of reach (+400 ft in 2 s): the constraints are relaxed, the box bounds still exact,
    # and the command path clips the elevator whatever the plan
    controller = make_controller("nominal-mpsp")
    phi, elevator, info = controller.command(TRIM.state[:5], 0.0, np.array([H0 + 400.0, V0]))
    assert info["success"] and info["relaxed"]
    plan = info["result"].controls
    assert np.all((plan[:, 0] >= 0.0) & (plan[:, 0] <= 1.2))
    assert np.all(np.abs(plan[:, 1]) <= math.radians(30.0))
    assert 0.0 <= phi <= 1.2 and abs(elevator) <= math.radians(30.0)


def test_screening_and_verification_do_not_change_the_plan():
    """Path rows only near the limit give the plan of all rows; the verifying propagation
    only replaces the first-order prediction by the nonlinear one."""
    mission = Mission.of(load_scenario("paper"))

    def second_solve(**config):  # a cold start, then one warm-started iteration 20 ms later
        solver = _solver(**config)
        solver.solve(TRIM.state, 0.0, mission, VEHICLE)
        return solver.solve(TRIM.state, 0.02, mission, VEHICLE)

    screened, every_row = second_solve(), second_solve(elevator_screen=math.inf)
    assert screened.iterations == 1 and screened.path_active > 0
    np.testing.assert_allclose(screened.controls, every_row.controls, atol=1e-9)
    verified = second_solve(verify=True)
    np.testing.assert_array_equal(verified.controls, screened.controls)
    assert screened.linearised and not verified.linearised
    gap = np.abs(screened.predicted_states - verified.predicted_states)
    assert gap[:, S.H].max() < 0.1 and gap[:, S.V].max() < 0.1  # ft, ft/s over 3 s


def test_failures_are_values_not_exceptions():
    solver = _solver()
    reference = np.array([H0, V0])
    bad = TRIM.state[:5].copy()
    bad[S.ALPHA] = math.nan
    result = solver.solve(bad, 0.0, reference, VEHICLE)
    assert not result.success and "non-finite" in result.message
    assert result.controls.shape == (30, 2) and np.all(np.isfinite(result.controls))
    # a prediction that overflows
    wild = TRIM.state[:5].copy()
    wild[S.H] = -1e8
    result = solver.solve(wild, 0.0, reference, VEHICLE)
    assert not result.success and "prediction" in result.message
    # a non-finite reference
    assert not solver.solve(TRIM.state, 0.0, np.array([math.nan, V0]), VEHICLE).success
    # a singular A_λ: controls that cannot move the outputs
    dead = mpsp.LinearModel(np.eye(3), np.zeros((3, 2)), np.eye(2, 3))
    result = mpsp.solve_mpsp(dead, np.zeros(3), np.zeros((10, 2)), np.ones((1, 2)), [10],
                             [1.0, 1.0])
    assert not result.success and "singular" in result.message
    # the controller flies on: last command held, the failure logged
    controller = make_controller("nominal-mpsp")
    good = controller.command(TRIM.state[:5], 0.0, reference)
    phi, elevator, info = controller.command(bad, 0.02, reference)
    assert not info["success"] and info["fallback"]
    assert (phi, elevator) == good[:2]


def test_make_controller_refuses_unknown_names():
    with pytest.raises(ValueError) as err:
        make_controller("mpc")
    for name in CONTROLLER_NAMES:
        assert name in str(err.value)
    with pytest.raises(ValueError, match="true_vehicle"):
        make_controller("oracle-mpsp")
    made = {n: make_controller(n, **({"true_vehicle": DAMAGED} if n == "oracle-mpsp" else {}))
            for n in CONTROLLER_NAMES}
    assert all(c.name == n for n, c in made.items())


def test_core_modules_import_no_io():
    for path in ("onboard/mpsp.py", "onboard/controllers.py"):
        tree = ast.parse((ROOT / path).read_text())
        names = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                names.add((node.module or "").split(".")[0])
        assert not names & {"pymavlink", "socket", "time"}, (path, names)
        assert not any(n in names for n in ("hil.scenario", "hil.plant", "hil.faults"))
        modules = {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
        assert not modules & {"hil.scenario", "hil.plant", "hil.faults", "hil.effects",
                              "hil.sensors", "hil.actuators"}, (path, modules)


# --------------------------------------------------------------------------- compiled fast form

needs_numba = pytest.mark.skipif(mpsp._numba is None, reason="numba is not installed")


def _increments():
    """No increment, the pitch damping hfv analyze finds (onboard/models/pitch_damping.toml), and
    every term code the kernels know, at once."""
    from onboard.twin import ModelIncrement, Term

    every = [(0, "alpha3", 0.3), (1, "de2", 0.02), (2, "alpha_de", -0.01), (0, "mach", 1e-3),
             (2, "qbar", 1e-4), (1, "one", 1e-3), (2, "de3", 0.01), (0, "alpha2", 0.05),
             (1, "alpha", 1e-3), (2, "de", 1e-3), (2, "qhat", -900.0)]
    return [None, ModelIncrement([(2, Term("qhat"), -957.0)], VEHICLE),
            ModelIncrement([(i, Term(name), v) for i, name, v in every], VEHICLE)]


def _assert_close(fast, clear, rtol=1e-10):
    """Agreement to ``rtol`` of the array's scale (entries near zero are cancellations)."""
    clear = np.asarray(clear)
    np.testing.assert_allclose(fast, clear, rtol=rtol, atol=rtol * np.max(np.abs(clear)))


@needs_numba
@pytest.mark.parametrize("increment", _increments(), ids=["rigid", "pitch-damping", "every-term"])
@pytest.mark.parametrize("vehicle, effectiveness", [(VEHICLE, 1.0), (DAMAGED, 0.6)])
def test_compiled_horizon_agrees_with_the_clear_forms(vehicle, effectiveness, increment):
    """StabilisedModel.horizon (one compiled call: RK4, Jacobians, chain rule) against the
    float propagation and the numpy discrete Jacobians (hil.dynamics.jacobians with the
    increment's partials), rtol 1e-10, with and without an augmented twin model."""
    rng = np.random.default_rng(5)
    _, vs = _random_rigid_states(rng, 30)
    x0 = TRIM.state[:5] + np.array([40.0, -6.0, math.radians(0.5), 0.0, math.radians(1.0)])
    loop = mpsp.design_inner_loop(VEHICLE, H0, V0, elevator_effectiveness=effectiveness)
    model = mpsp.StabilisedModel(vehicle, loop, elevator_effectiveness=effectiveness,
                                 increment=increment)
    assert model._kernel is not None
    controls = np.column_stack([TRIM.inputs[0] + 0.1 * (vs[:, 0] - 0.6),
                                TRIM.inputs[1] + 0.05 * (vs[:, 1] - 0.2)])
    states, phi, gamma = model.horizon(x0, controls)
    pred = model.propagate(x0, controls)
    clear_phi, clear_gamma = model.discrete_jacobians(pred, controls)
    _assert_close(states, pred.states)
    _assert_close(phi, clear_phi)
    _assert_close(gamma, clear_gamma)
    # through the numpy propagation (hil.dynamics.derivative with the increment) as well
    _assert_close(states, model.propagate_numpy(x0, controls).states)


@needs_numba
def test_compiled_sensitivities_and_linear_prediction_agree_with_numpy():
    rng = np.random.default_rng(8)
    phi = np.eye(5) + 0.05 * rng.standard_normal((30, 5, 5))
    gamma = 0.1 * rng.standard_normal((30, 5, 2))
    rows = [(20, mpsp.OUTPUT_MATRIX), (30, mpsp.OUTPUT_MATRIX), (7, rng.standard_normal((1, 5)))]
    clear = mpsp.sensitivities(phi, gamma, rows).reshape(5, 60)
    steps = np.array([19, 19, 29, 29, 6])
    vecs = np.concatenate([mpsp.OUTPUT_MATRIX, mpsp.OUTPUT_MATRIX, rows[2][1]])
    fast = np.empty((5, 60))
    mpsp._backward_rows(phi, gamma, steps, vecs, fast)
    _assert_close(fast, clear, 1e-12)
    states = rng.standard_normal((31, 5))
    delta = rng.standard_normal((30, 2))
    out = np.empty((31, 5))
    mpsp._linear_prediction_kernel(phi, gamma, states, delta, out)
    _assert_close(out, mpsp.linear_prediction(phi, gamma, states, delta), 1e-12)


def _solve_sequence(increment, committed):
    """Commands of a dt-mpsp controller along the commanded step (bounds, path rows,
    relaxation), at a state moving along its plans, with the delay compensation."""
    mission = Mission.of(load_scenario("paper"))
    controller = make_controller("dt-mpsp", VEHICLE, altitude_ft=H0, speed_fps=V0)
    controller.update_model(DAMAGED if increment is not None else VEHICLE, increment)
    x = TRIM.state[:5].copy()
    out = []
    for i in range(40):
        phi, elevator, info = controller.command(x, 0.02 * i, mission, committed=committed)
        result = info["result"]
        out.append((phi, elevator, result.controls, result.predicted_states,
                    (result.success, result.relaxed, result.path_active,
                     result.fixed_at_bounds, result.iterations)))
        x = result.predicted_states[1] * 0.2 + x * 0.8
    return out


@needs_numba
@pytest.mark.parametrize("increment", _increments()[:2], ids=["rigid", "pitch-damping"])
def test_compiled_solves_agree_with_the_numpy_forms(monkeypatch, increment):
    """Mpsp.solve with the kernels against the same solves on the numpy and float forms
    (numba switched off): same active sets and flags, plans to 1e-9 (rounding, amplified by
    the static solve), through the commanded step and with the delay compensation."""
    committed = controllers.Committed(step_s=0.004, elevators=(float(TRIM.inputs[1]),) * 8,
                                      phis=(float(TRIM.inputs[0]),) * 8)
    fast = _solve_sequence(increment, committed)
    monkeypatch.setattr(mpsp, "_numba", None)
    clear = _solve_sequence(increment, committed)
    active = 0
    for (phi_f, de_f, c_f, x_f, flags_f), (phi_c, de_c, c_c, x_c, flags_c) in zip(
            fast, clear, strict=True):
        assert flags_f == flags_c
        _assert_close(c_f, c_c, 1e-9)
        _assert_close(x_f, x_c, 1e-9)
        assert phi_f == pytest.approx(phi_c, rel=1e-9, abs=1e-12)
        assert de_f == pytest.approx(de_c, rel=1e-9, abs=1e-12)
        active += flags_f[2] + flags_f[3] + flags_f[1]
    assert active > 0  # the bounds took part
    x0 = TRIM.state[:5] + np.array([30.0, -5.0, math.radians(0.4), 0.0, math.radians(2.0)])
    elevators = np.radians(np.linspace(-3.0, 12.0, 8))
    monkeypatch.undo()
    fast_ahead = mpsp.predict_through_committed(x0, DAMAGED, 0.004, elevators, [0.2] * 8,
                                                elevator_effectiveness=0.6,
                                                increment=increment)
    _assert_close(fast_ahead, mpsp.predict_through_committed_floats(
        x0, DAMAGED, 0.004, elevators, [0.2] * 8, elevator_effectiveness=0.6,
        increment=increment), 1e-12)


def test_prepare_loads_the_kernels_and_leaves_the_solver_as_it_was(monkeypatch):
    """Mpsp.prepare (Controller.__init__ calls it) solves on a scratch solver: no plan kept,
    and the solves after it are the solves without it."""
    monkeypatch.setattr(mpsp, "_PREPARED", [False])
    prepared, plain = _solver(), _solver()
    prepared.prepare(TRIM.state, VEHICLE)
    assert prepared._plan is None and mpsp._PREPARED[0] == (mpsp._numba is not None)
    reference = np.array([H0 + 200.0, V0])
    for t in (0.0, 0.02):
        a = prepared.solve(TRIM.state, t, reference, VEHICLE)
        b = plain.solve(TRIM.state, t, reference, VEHICLE)
        np.testing.assert_array_equal(a.controls, b.controls)


# --------------------------------------------------------------------------- closed loop

CONTROL_FRAMES = 5  # 5 × 4 ms plant frames = the 20 ms control period
DURATION_S = 20.0


def _flight_scenario(fault: bool):
    base = load_scenario("paper")
    return dataclasses.replace(base, sensors=SensorConfig(enabled=False),
                               duration_s=DURATION_S, faults=base.faults if fault else ())


def _fly(controller, fault: bool, twin_update_s: float | None = None) -> dict:
    """Fly the paper's scenario in-process on TRUE states; every control period one command."""
    scenario = _flight_scenario(fault)
    plant = Plant(scenario)
    mission = Mission.of(scenario)
    log = []
    while not plant.finished:
        t = plant.t_us * 1e-6
        if twin_update_s is not None and abs(t - twin_update_s) < 1e-9:
            controller.update_model(DAMAGED)  # an ideal twin, one 1 s window after the fault
        if isinstance(controller, TrimHoldController):
            answer = controller.command(plant.sense())
            phi, elevator, info = answer.phi, answer.elevator, None
        else:
            phi, elevator, info = controller.command(plant.state, t, mission)
        ref = reference_commands(scenario, t)
        x = plant.state
        log.append((t, x[S.H] - ref.altitude_ft, x[S.V] - ref.speed_fps, phi, elevator,
                    info["success"] if info else True,
                    info["result"].controls if info else None))
        for _ in range(CONTROL_FRAMES):
            plant.step(ActuatorCommand(plant.t_us, phi, elevator))
    t = np.array([r[0] for r in log])
    err = np.array([r[1:3] for r in log])
    after = t >= 10.0

    def rms(a):
        return float(np.sqrt(np.mean(a**2)))

    plans = [r[6] for r in log if r[6] is not None]
    return {
        "h_rms": rms(err[:, 0]), "v_rms": rms(err[:, 1]),
        "h_rms_after": rms(err[after, 0]), "v_rms_after": rms(err[after, 1]),
        "commands": np.array([r[3:5] for r in log]),
        "plans": np.array(plans) if plans else None,
        "failures": sum(not r[5] for r in log),
    }


@pytest.fixture(scope="module")
def flights():
    return {
        "nominal": _fly(make_controller("nominal-mpsp"), fault=False),
        "responder": _fly(TrimHoldController(_flight_scenario(False)), fault=False),
        "nominal-fault": _fly(make_controller("nominal-mpsp"), fault=True),
        "oracle-fault": _fly(make_controller("oracle-mpsp", true_vehicle=DAMAGED,
                                             fault_time_s=10.0), fault=True),
        "dt-fault": _fly(make_controller("dt-mpsp"), fault=True, twin_update_s=11.0),
    }


def test_mpsp_tracks_the_paper_commands(flights):
    """+1000 ft / +100 ft/s through the reference models, no fault, 20 s.

    Measured (true states, sensors off): h RMS 3.10 ft, V RMS 4.00 ft/s (max 12.7 ft,
    15.8 ft/s: the transient of the first 2 s, where the reference asks for 40 ft/s² and Φ
    saturates; 0.34 ft, 1.34 ft/s over 10–20 s); the minimal LQR responder: 84.0 ft, 26.5 ft/s.
    """
    mpsp_flight, lqr = flights["nominal"], flights["responder"]
    assert mpsp_flight["failures"] == 0
    assert mpsp_flight["h_rms"] < 4.0 and mpsp_flight["v_rms"] < 5.0
    assert mpsp_flight["h_rms"] < 0.2 * lqr["h_rms"] and mpsp_flight["v_rms"] < 0.3 * lqr["v_rms"]


def test_true_model_tracks_better_after_the_fault(flights):
    """Table 1 damage at 10 s. Measured RMS over 10–20 s: nominal-mpsp 15.70 ft, 11.16 ft/s;
    oracle-mpsp 1.52 ft, 1.24 ft/s; dt-mpsp given the true model at 11 s (an ideal twin with
    the paper's 1 s window) 3.53 ft, 3.20 ft/s."""
    nominal_flight = flights["nominal-fault"]
    oracle, twin = flights["oracle-fault"], flights["dt-fault"]
    for flight in (nominal_flight, oracle, twin):
        assert flight["failures"] == 0
    assert oracle["h_rms_after"] < 2.5 and oracle["v_rms_after"] < 2.0
    assert oracle["h_rms_after"] < 0.25 * nominal_flight["h_rms_after"]
    assert oracle["v_rms_after"] < 0.25 * nominal_flight["v_rms_after"]
    assert twin["h_rms_after"] < 0.5 * nominal_flight["h_rms_after"]
    assert twin["v_rms_after"] < 0.5 * nominal_flight["v_rms_after"]


def test_commands_and_plans_respect_the_bounds(flights):
    for name, flight in flights.items():
        phi, elevator = flight["commands"][:, 0], flight["commands"][:, 1]
        assert np.all((phi >= 0.0) & (phi <= 1.2)), name
        assert np.all(np.abs(elevator) <= math.radians(30.0)), name
        if flight["plans"] is not None:
            plans = flight["plans"]
            assert np.all((plans[..., 0] >= 0.0) & (plans[..., 0] <= 1.2)), name
            assert np.all(np.abs(plans[..., 1]) <= math.radians(30.0)), name


# ------------------------------------------------------------------ delay compensation


def test_prediction_through_committed_inputs_matches_an_adaptive_integration():
    """The delay compensation's prediction (fixed 4 ms RK4 steps, Python floats) against
    scipy's adaptive RK45 of hil.dynamics.derivative on the rigid vehicle, piecewise-constant
    δe, at a state off trim; and zero inputs leave the state as it is."""
    from scipy.integrate import solve_ivp

    x0 = TRIM.state[:mpsp.N_RIGID] + np.array([30.0, -5.0, math.radians(0.4), 0.0,
                                                math.radians(2.0)])
    elevators = np.radians(np.linspace(-3.0, 12.0, 8))
    phis = np.full(8, float(TRIM.inputs[0]))
    step = 0.004
    got = mpsp.predict_through_committed(x0, VEHICLE, step, elevators, phis)
    rigid = mpsp.rigid_vehicle(VEHICLE)
    x = np.zeros(9)
    x[:5] = x0
    for de, phi in zip(elevators, phis, strict=True):
        u = np.array([phi, de])
        sol = solve_ivp(dynamics.derivative, (0.0, step), x, args=(u, rigid), rtol=1e-11,
                        atol=1e-12)
        x = sol.y[:, -1]
    scale = np.array([1.0, 1.0, 1e-3, 1e-3, 1e-3])  # ft, ft/s, rad, rad, rad/s
    np.testing.assert_allclose(got / scale, x[:5] / scale, rtol=0, atol=1e-6)
    assert np.max(np.abs(got - x0)[2:] / scale[2:]) > 1e-3  # the inputs did move the state
    np.testing.assert_array_equal(mpsp.predict_through_committed(x0, VEHICLE, step, [], []),
                                  x0)
    # the published vehicle as given (ψ does not enter the rigid equations) and its rigid
    # copy give the same numbers, bit for bit
    for vehicle, effectiveness in ((VEHICLE, 1.0), (DAMAGED, 0.6)):
        np.testing.assert_array_equal(
            mpsp.predict_through_committed(x0, vehicle, step, elevators, phis,
                                           elevator_effectiveness=effectiveness),
            mpsp.predict_through_committed(x0, mpsp.rigid_vehicle(vehicle), step, elevators,
                                           phis, elevator_effectiveness=effectiveness))


def test_a_command_with_committed_inputs_is_the_command_for_the_predicted_state():
    """Controller.command(x, t, ref, committed=...) = the command at the state predicted
    through the committed inputs, at t + their duration (checked against a second controller
    given that state directly)."""
    committed = controllers.Committed(step_s=0.004, elevators=(float(TRIM.inputs[1]),) * 8,
                                      phis=(float(TRIM.inputs[0]),) * 8)
    x = TRIM.state[:mpsp.N_RIGID] + np.array([0.0, 0.0, math.radians(0.3), 0.0, 0.01])
    reference = np.array([H0 + 100.0, V0])
    a = make_controller("nominal-mpsp", VEHICLE, altitude_ft=H0, speed_fps=V0)
    b = make_controller("nominal-mpsp", VEHICLE, altitude_ft=H0, speed_fps=V0)
    phi_a, de_a, info = a.command(x, 1.0, reference, committed=committed)
    ahead = mpsp.predict_through_committed(x, VEHICLE, 0.004, committed.elevators,
                                           committed.phis)
    phi_b, de_b, _ = b.command(ahead, 1.0 + 0.032, reference)
    assert info["predicted_ahead_s"] == pytest.approx(0.032)
    assert (phi_a, de_a) == (phi_b, de_b)
    # the prediction matters: Q moved by 5.2e-4 rad/s in the 32 ms (measured), and the
    # elevator command with it (inner loop K_Q = −3.47 s: about 1.8e-3 rad)
    assert abs(ahead[S.Q] - x[S.Q]) > 4e-4
    c = make_controller("nominal-mpsp", VEHICLE, altitude_ft=H0, speed_fps=V0)
    _, de_c, _ = c.command(x, 1.0, reference)
    assert abs(de_a - de_c) > 1e-3
    with pytest.raises(ValueError, match="step_s must be > 0"):
        controllers.Committed(step_s=0.0, elevators=(), phis=())


@pytest.mark.parametrize("zeta,speed_zeta", [(0.9, 0.9), (1.0, 1.0), (1.4, 1.4), (0.9, 0.6),
                                             (0.9, 1.4), (1.0 - 1e-7, 0.9)])
def test_reference_outputs_of_a_mission_are_its_reference_commands_bit_for_bit(zeta,
                                                                              speed_zeta):
    """The MPSP's targets of a mission (h_ref, V_ref by hil.mission.reference_altitude_speed,
    without the rates) are reference_commands' altitude and speed, bit for bit, for each kind
    of reference model, with extra altitude steps, before and after the step: the one-pass
    form of the under-damped models (mpsp._mission_reference) and hil.mission's for the
    others."""
    from hil.mission import (
        Commands,
        ReferenceModel,
        reference_altitude_speed,
        step_response,
        step_value,
    )

    commands = Commands(step_time_s=1.0, altitude_reference=ReferenceModel(0.2, zeta),
                        speed_reference=ReferenceModel(0.3, speed_zeta),
                        altitude_steps=((3.0, 150.0), (5.0, -300.0)))
    mission = Mission("m", 30.0, commands=commands)
    times = np.linspace(-0.5, 29.0, 397)
    full = reference_commands(mission, times)
    out = mpsp.reference_outputs(mission, times)
    assert out.shape == (397, 2)
    assert np.array_equal(out[:, 0], full.altitude_ft)
    assert np.array_equal(out[:, 1], full.speed_fps)
    stacked = mpsp._stacked_reference(mission)
    assert (stacked is not None) == (zeta < 1.0 - 1e-6 and speed_zeta < 1.0 - 1e-6)
    for t in (0.5, 1.02, 4.0, 17.3):  # as the MPSP asks: the control points' times
        at = t + 0.1 * np.array([5, 10, 20, 30])
        h, v = reference_altitude_speed(mission, at)
        assert np.array_equal(mpsp.reference_outputs(mission, at), np.stack([h, v], axis=1))
    # the float form, bit for bit, on many times (on and around the steps, -0.0), and
    # hil.mission's for non-finite times
    rng = np.random.default_rng(4)
    at = np.concatenate([rng.uniform(-1.0, 40.0, 3000), [1.0, 3.0, 5.0, -0.0, 0.0],
                         np.nextafter([1.0, 3.0, 5.0], 0.0)])
    ours = mpsp.reference_outputs(mission, at)
    h, v = reference_altitude_speed(mission, at)
    assert ours.tobytes() == np.stack([h, v], axis=1).tobytes()
    for bad in ([math.nan, 2.0], [math.inf, 2.0], [-math.inf, 2.0]):
        with np.errstate(invalid="ignore"):
            h, v = reference_altitude_speed(mission, np.array(bad))
            ours = mpsp.reference_outputs(mission, np.array(bad))
        np.testing.assert_array_equal(ours, np.stack([h, v], axis=1))
    assert mpsp.reference_outputs(mission, np.zeros(0)).shape == (0, 2)
    h, v = reference_altitude_speed(mission, 7.3)
    assert (h, v) == (reference_commands(mission, 7.3).altitude_ft,
                      reference_commands(mission, 7.3).speed_fps)
    assert np.array_equal(step_value(0.2, zeta, times), step_response(0.2, zeta, times)[0])
    assert step_value(0.2, zeta, -1.0) == 0.0
    with pytest.raises(ValueError, match="ω > 0"):
        step_value(0.0, zeta, times)


def test_warm_start_interpolation_is_numpys_bit_for_bit():
    """The compiled warm-start interpolation (numpy's arr_interp algorithm) gives np.interp's
    numbers bit for bit: shifts of whole and fractional steps, off either end, at the knots,
    with NaN and infinite plan values and NaN times."""
    rng = np.random.default_rng(5)
    xp = np.arange(40) + 0.5
    for k in range(400):
        fp = rng.normal(size=(40, 2)) * (1e-3, 1e3)
        if k % 7 == 0:
            fp[rng.integers(40)] = np.nan
        if k % 11 == 0:
            fp[rng.integers(40), 1] = np.inf
        shift = (rng.uniform(-2.0, 42.0), 1.0, 1.0 + 2**-52, 1.0 - 2**-53, 0.0, 39.0)[k % 6]
        at = np.concatenate([xp + shift, [np.nan, xp[0], xp[-1], -1e9, 1e9]])
        fast = mpsp._interp_columns(at, xp, fp)
        clear = mpsp._interp_columns_numpy(at, xp, fp)
        assert np.array_equal(fast, clear, equal_nan=True)
        assert np.array_equal(np.signbit(fast), np.signbit(clear))
