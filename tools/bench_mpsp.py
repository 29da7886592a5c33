"""Benchmark of MPSP (onboard/mpsp.py): the cost of one warm-started update. Not a test.

It measures and prints; it asserts nothing. Times are ``time.perf_counter`` wall-clock
intervals; tables give the median, p90, p99 and max.

1. parts: the pieces of one update on a 30-step horizon, µs per call: the compiled fast
   forms (the horizon in one call; the rest of the update in one call), the float RK4
   propagation, the same propagation through ``hil.dynamics.derivative`` step by step (what
   DESIGN §2 measured at 28 ms for a whole update), the continuous Jacobians of all 30 × 4
   RK4 stages in ONE batched ``hil.dynamics.jacobians`` call, the discrete Jacobians (chain
   rule through RK4), the backward recursion of the sensitivities, the static update; and
   the flight computer's elevator-delay compensation (the state predicted 32 ms ahead).
2. at trim: ``Mpsp.solve`` warm-started from its previous plan shifted by one 20 ms control
   period, constant reference (one iteration, 30 steps, control points at 2 and 3 s), with
   and without the verifying second propagation (``MpspConfig.verify``), and with an
   augmented twin model (the pitch-damping term that ``hfv analyze`` found, as a
   ``ModelIncrement``).
3. in flight: the paper's scenario in-process (true states, sensors off; the 20 s flight with
   the Table 1 damage at 10 s), one ``Controller.command`` every 20 ms for nominal-mpsp and
   oracle-mpsp; the time of each solve, over the whole flight, the commanded step (0–2 s,
   where the bounds make the problem infeasible and the constraints are relaxed), steady
   tracking (3–9.5 s) and around the fault (9.5–12.5 s). The plant's own cost is not counted.

4. against CasADi + IPOPT (``--ipopt``, needs the ``bench`` extra): the paper flight of
   ``hfv sim --controller dt-mpsp`` (sensors, estimator, twin) is flown once and every
   ``Mpsp.solve`` recorded (state, time, reference, model, warm start). On each instance,
   alternately and ``--instance-repeats`` times (median kept): ``Mpsp.solve`` from the warm
   start it had in flight, and IPOPT on the same problem (:class:`IpoptProblem`: same model,
   RK4 discretisation, horizon, control points, cost, box and path bounds, started from the
   same guess); where IPOPT finds the hard problem infeasible, it then solves the relaxed one
   MPSP flies there, and its time is the sum. Printed: p50/p99 of both, their ratio, the cost
   ratio (MPSP's cost / IPOPT's, both plans' outputs from the nonlinear prediction: equal
   tracking at 1.0000), iterations, infeasible instances, the load average before and after.
   ``--compare-with CHECKOUT`` times another checkout's MPSP beside this one (before/after)
   and compares the plans bit for bit.
5. replay (``--replay``): the same recorded instances, MPSP only (no CasADi needed), each
   ``--instance-repeats`` times; with ``--compare-with`` the other checkout's MPSP alternately
   beside it, and how far the plans differ (bit-identical count, largest relative difference,
   solves whose flags differ); and the start-up in a fresh interpreter (import, first solve).

Sections 4 and 5 time with ``time.process_time`` (CPU time of this process: a loaded machine
inflates it less than wall-clock time, and it counts every thread of IPOPT's, which
``thread_time`` would not); sections 1-3 with ``time.perf_counter``. The first solve compiles
MPSP's kernels (numba) unless they are cached.

The control period is 20 ms; DESIGN §2 reports 2.4 ms for a batched numpy MPSP update and
13 ms median / 37 ms worst for CasADi + IPOPT.

    python tools/bench_mpsp.py            # readable tables (sections 1-3)
    python tools/bench_mpsp.py --json     # one JSON object on stdout
    python tools/bench_mpsp.py --ipopt    # section 4 (about 5 minutes)
    python tools/bench_mpsp.py --ipopt --compare-with /tmp/ref   # and an older MPSP beside
    python tools/bench_mpsp.py --replay --compare-with /tmp/ref  # MPSP only, about 2 minutes
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import NamedTuple

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from hil import trim  # noqa: E402
from hil.measurements import ActuatorCommand  # noqa: E402
from hil.mission import Mission  # noqa: E402
from hil.parameters import nominal  # noqa: E402
from hil.plant import Plant  # noqa: E402
from hil.scenario import load_scenario  # noqa: E402
from hil.sensors import SensorConfig  # noqa: E402
from onboard import mpsp  # noqa: E402
from onboard.controllers import make_controller  # noqa: E402
from onboard.twin import ModelIncrement, Term  # noqa: E402
from tools.bench_plant import machine  # noqa: E402

CONTROL_PERIOD_S = 0.02
PLANT_FRAMES_PER_COMMAND = 5
DESIGN_BATCHED_MS = 2.4
DESIGN_STEP_BY_STEP_MS = 28.0


def stats_ms(samples_s) -> dict:
    a = np.asarray(samples_s, dtype=float) * 1e3
    p50, p90, p99 = np.percentile(a, [50, 90, 99])
    return {"median_ms": float(p50), "p90_ms": float(p90), "p99_ms": float(p99),
            "max_ms": float(a.max()), "mean_ms": float(a.mean()), "n": int(a.size)}


def per_call_us(fn, repeats: int) -> dict:
    for _ in range(3):
        fn()
    out = []
    enabled = gc.isenabled()
    gc.disable()
    try:
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            out.append(time.perf_counter() - t0)
    finally:
        if enabled:
            gc.enable()
    s = stats_ms(out)
    return {"median_us": s["median_ms"] * 1e3, "p99_us": s["p99_ms"] * 1e3, "n": s["n"]}


# --------------------------------------------------------------------------- 1. parts


def bench_parts(repeats: int) -> dict:
    vehicle = nominal()
    point = trim.trim(85_000.0, 7702.08, vehicle)
    loop = mpsp.design_inner_loop(vehicle)
    model = mpsp.StabilisedModel(vehicle, loop)
    rng = np.random.default_rng(0)
    controls = np.tile(point.inputs, (mpsp.DEFAULT_STEPS, 1)) \
        + 1e-3 * rng.standard_normal((mpsp.DEFAULT_STEPS, 2))
    x0 = point.state[:5]
    pred = model.propagate(x0, controls)
    phi, gamma = model.discrete_jacobians(pred, controls)
    solver = mpsp.Mpsp(loop, point.inputs)
    paths = solver.path_constraints(loop)
    cfg = solver.config
    posed = mpsp._pose(cfg.steps, 2, np.asarray(cfg.control_points), mpsp.OUTPUT_MATRIX,
                       cfg.control_weights, (0.0, -cfg.feedforward_limit),
                       (cfg.phi_bounds[1], cfg.feedforward_limit), paths, cfg.tolerance, None,
                       cfg.relaxation, cfg.max_bound_passes, cfg.condition_limit)
    outputs = [(k, mpsp.OUTPUT_MATRIX) for k in mpsp.DEFAULT_CONTROL_POINTS]
    outputs += [(k, np.array([p.state_row for p in paths])) for k in range(1, 30)]
    sens = mpsp.sensitivities(phi, gamma, outputs).reshape(-1, 60)
    g = sens[:4]
    residual = g @ controls.ravel()
    winv = np.tile([0.05**2, math.radians(0.5) ** 2], 30)
    lower, upper = np.tile([0.0, -0.52], 30), np.tile([1.2, 0.52], 30)
    rows = {
        "propagate (float RK4, 30 steps)": lambda: model.propagate(x0, controls),
        "propagate through hil.dynamics.derivative, step by step":
            lambda: model.propagate_numpy(x0, controls),
        "continuous Jacobians, 30x4 stages, one batched call":
            lambda: model.jacobians(pred.stages, controls[:, None, :]),
        "the same, rigid rows only (the fast form discrete_jacobians uses)":
            lambda: model._rigid_jacobian_blocks(pred.stages, controls[:, None, :]),
        "discrete Jacobians (incl. the batched call)":
            lambda: model.discrete_jacobians(pred, controls),
        "backward recursion (2 control points + 29 path rows)":
            lambda: mpsp.sensitivities(phi, gamma, outputs),
        "static update (A_lambda, lambda, eq. 32, bounds)":
            lambda: mpsp.static_update(g, residual, np.tile(point.inputs, 30), winv,
                                       lower, upper),
        "horizon: RK4 + Jacobians + chain rule, one compiled call (fast form)":
            lambda: model.horizon(x0, controls),
        "the update after the propagation, one compiled call (fast form)":
            lambda: mpsp._compiled_update(posed, phi, gamma, pred.states, controls,
                                          np.zeros((2, 2)), np.tile(point.inputs, 30)),
        "delay compensation: 32 ms ahead (8 RK4 steps of 4 ms)":
            lambda: mpsp.predict_through_committed(x0, vehicle, 0.004,
                                                   [point.inputs[1]] * 8, [point.inputs[0]] * 8),
    }
    out = {}
    for name, fn in rows.items():
        n = max(20, repeats // 20) if "hil.dynamics.derivative" in name else repeats
        if "compiled" in name and model._kernel is None:
            continue  # numba absent
        out[name] = per_call_us(fn, n)
    return out


# --------------------------------------------------------------------------- 2. at trim


def bench_trim(repeats: int) -> dict:
    vehicle = nominal()
    point = trim.trim(85_000.0, 7702.08, vehicle)
    loop = mpsp.design_inner_loop(vehicle)
    reference = np.array([85_000.0, 7702.08])
    # an augmented twin model: C_M += C_M,q q̂ with the value hfv analyze found on the
    # pitch_damping flight (onboard/models/pitch_damping.toml: −957 from its analysis in session 2,
    # −964 ± 13 now; the benchmark keeps −957)
    damping = ModelIncrement([(2, Term("qhat"), -957.0)], vehicle)
    out = {}
    for label, verify, increment in (("update", False, None), ("verify", True, None),
                                     ("update, augmented model (+ C_M,q q̂)", False, damping)):
        solver = mpsp.Mpsp(loop, point.inputs, mpsp.MpspConfig(verify=verify))
        solver.solve(point.state, 0.0, reference, vehicle, increment=increment)  # cold start
        samples = []
        t = 0.0
        enabled = gc.isenabled()
        gc.disable()
        try:
            for _ in range(repeats):
                t += CONTROL_PERIOD_S
                t0 = time.perf_counter()
                result = solver.solve(point.state, t, reference, vehicle, increment=increment)
                samples.append(time.perf_counter() - t0)
                if not result.success or result.iterations != 1:
                    raise RuntimeError(f"unexpected solve at trim: {result.message}")
        finally:
            if enabled:
                gc.enable()
        out[label] = stats_ms(samples)
    return out


# --------------------------------------------------------------------------- 3. in flight


def bench_flight(duration_s: float) -> dict:
    base = load_scenario("paper")
    scenario = dataclasses.replace(base, sensors=SensorConfig(enabled=False),
                                   duration_s=duration_s)
    mission = Mission.of(scenario)
    fault_s = min((f.time_s for f in scenario.faults), default=None)
    published = nominal()
    damaged = published.with_aero(published.aero.scaled(0.6))
    windows = {"all": (0.0, math.inf), "commanded step 0-2 s": (0.0, 2.0),
               "steady 3-9.5 s": (3.0, 9.5), "around the fault 9.5-12.5 s": (9.5, 12.5)}
    out = {}
    for name in ("nominal-mpsp", "oracle-mpsp"):
        kwargs = {"true_vehicle": damaged, "fault_time_s": fault_s} \
            if name == "oracle-mpsp" else {}
        controller = make_controller(name, **kwargs)
        plant = Plant(scenario)
        times, samples, relaxed, failures, iterations = [], [], 0, 0, []
        while not plant.finished:
            t = plant.t_us * 1e-6
            x = plant.state
            t0 = time.perf_counter()
            phi, elevator, info = controller.command(x, t, mission)
            samples.append(time.perf_counter() - t0)
            times.append(t)
            relaxed += info["relaxed"]
            failures += not info["success"]
            iterations.append(info["iterations"])
            for _ in range(PLANT_FRAMES_PER_COMMAND):
                plant.step(ActuatorCommand(plant.t_us, phi, elevator))
        times, samples = np.array(times), np.array(samples)
        row = {w: stats_ms(samples[(times >= lo) & (times < hi)])
               for w, (lo, hi) in windows.items() if np.any((times >= lo) & (times < hi))}
        row["relaxed_solves"] = int(relaxed)
        row["failed_solves"] = int(failures)
        row["cold_start_ms"] = float(samples[0] * 1e3)
        row["over_control_period"] = int(np.sum(samples > CONTROL_PERIOD_S))
        out[name] = row
    return out


# --------------------------------------------------------------------------- 4. against IPOPT


class Instance(NamedTuple):
    """One MPSP problem of a flight, as the controller posed it: the state and time, the
    reference, the prediction model (vehicle, elevator effectiveness, inner loop, twin
    increment) and the warm start (the solver's previous plan and its time; None: cold)."""

    x0: np.ndarray
    t: float
    reference: object
    vehicle: object
    effectiveness: float
    loop: mpsp.InnerLoop
    increment: object
    plan: np.ndarray | None
    plan_t: float


def record_instances(controller: str = "dt-mpsp", scenario_name: str = "paper") -> tuple:
    """Fly ``scenario_name`` with ``hfv.sim.simulate`` (sensors, estimator, twin, MAVLink
    codec: the flight ``hfv sim`` flies) and record the arguments of every ``Mpsp.solve``.
    Recording wraps the method for the duration of the flight only. Returns (instances,
    flight summary)."""
    from hfv.sim import simulate

    recorded: list[Instance] = []
    original = mpsp.Mpsp.solve

    def recording(self, x0, t, reference, vehicle, *, elevator_effectiveness=1.0,
                  inner_loop=None, increment=None):
        plan = None if self._plan is None else self._plan.copy()  # the warm start it will use
        recorded.append(Instance(np.array(x0, dtype=float), float(t), reference, vehicle,
                                 float(elevator_effectiveness),
                                 inner_loop if inner_loop is not None else self.inner_loop,
                                 increment, plan, float(self._plan_t)))
        return original(self, x0, t, reference, vehicle,
                        elevator_effectiveness=elevator_effectiveness, inner_loop=inner_loop,
                        increment=increment)

    mpsp.Mpsp.solve = recording
    try:
        summary = simulate(load_scenario(scenario_name), controller)
    finally:
        mpsp.Mpsp.solve = original
    return recorded, summary


#: the clock of sections 4 and 5 (CPU seconds of this process)
CPU_CLOCK = time.process_time


def replay_mpsp(solver: mpsp.Mpsp, inst: Instance, new_model: bool = True):
    """``solver.solve`` on a recorded instance, from the warm start it had in flight; returns
    (result, CPU seconds). ``new_model``: the model was new in flight (the solver's kept
    prediction model is dropped, as it was then)."""
    solver._plan = None if inst.plan is None else inst.plan.copy()
    solver._plan_t = inst.plan_t
    if new_model:
        solver._model = None
    t0 = CPU_CLOCK()
    result = solver.solve(inst.x0, inst.t, inst.reference, inst.vehicle,
                          elevator_effectiveness=inst.effectiveness, inner_loop=inst.loop,
                          increment=inst.increment)
    return result, CPU_CLOCK() - t0


#: Order of the model parameters of the CasADi problem (see :func:`model_parameters`).
N_MODEL_PARAMETERS = 9 + 12 + 8 + 1 + 5 + 5


def model_parameters(vehicle, effectiveness: float, loop: mpsp.InnerLoop) -> list[float]:
    """ρ0, h0, hs, g, m, Iyy, S, c̄, z_T, the 12 aerodynamic coefficients, β1…β8, ρ_e, the
    inner-loop gain K (5) and reference x_K (5): every number of the prediction model, so one
    NLP serves every instance (the twin changes the coefficients from solve to solve)."""
    atm, geo, mp = vehicle.atmosphere, vehicle.geometry, vehicle.mass
    values = [atm.rho0, atm.h0, atm.hs, atm.gravity, mp.mass, mp.pitch_inertia,
              geo.reference_area, geo.mean_chord, geo.thrust_moment_arm]
    values += vehicle.aero.as_array().tolist() + list(vehicle.thrust.beta)
    values += [effectiveness, *loop.gain, *loop.reference]
    return [float(v) for v in values]


def casadi_rhs(ca, x, v, par):
    """f_cl(x, v) of :class:`onboard.mpsp.StabilisedModel` (the rigid equations of
    hil.dynamics closed by the inner loop) on CasADi symbols; ``par`` as
    :func:`model_parameters`. Checked against the float form at start-up."""
    h, vel, alpha, theta, q = (x[i] for i in range(5))
    phi, w = v[0], v[1]
    (rho0, h0, hs, g, m, iyy, area, chord, z_t,
     cla, clde, cl0, cda2, cda, cdde2, cdde, cd0, cma2, cma, cm0, cmde,
     b1, b2, b3, b4, b5, b6, b7, b8, eff) = (par[i] for i in range(30))
    gain, ref = [par[30 + i] for i in range(5)], [par[35 + i] for i in range(5)]
    # δe = ρ_e (w − K·(x − x_K))
    de = eff * (w - sum(gain[i] * (x[i] - ref[i]) for i in range(5)))
    qs = 0.5 * rho0 * ca.exp(-(h - h0) / hs) * vel * vel * area
    lift = qs * (cla * alpha + clde * de + cl0)
    drag = qs * (cda2 * alpha**2 + cda * alpha + cdde2 * de**2 + cdde * de + cd0)
    thrust = ((b1 * phi + b2) * alpha**3 + (b3 * phi + b4) * alpha**2 + (b5 * phi + b6) * alpha
              + (b7 * phi + b8))
    moment = z_t * thrust + qs * chord * (cma2 * alpha**2 + cma * alpha + cm0 + cmde * de)
    gamma = theta - alpha
    return ca.vertcat(vel * ca.sin(gamma),
                      (thrust * ca.cos(alpha) - drag) / m - g * ca.sin(gamma),
                      q - ((thrust * ca.sin(alpha) + lift) / m - g * ca.cos(gamma)) / vel,
                      q,
                      moment / iyy)


class IpoptProblem:
    """MPSP's problem for CasADi + IPOPT, on the same RK4 discretisation of f_cl::

        min ½ Σ_k (v_k − v̄)ᵀ R (v_k − v̄)                         (+ ½ Σ_i e_iᵀ Σ⁻¹ e_i, relaxed)
        s.t. C x_{n_i} = Y*_i at the control points               (hard form only)
             Φ ∈ [0, 1.2], w ∈ ±30°,  δe_k = w_k − K·(x_k − x_K) ∈ ±30°,  k = 0 … N−1

    with e_i = Y*_i − C x_{n_i} and Σ = diag(σ²) of ``MpspConfig.relaxation``: the hard
    problem, and the one MPSP flies when the bounds make it infeasible. ``form``:
    ``"multiple"`` shooting (decision variables v_0 … v_{N−1} and x_1 … x_N, the RK4 steps as
    equality constraints: sparse, the usual CasADi formulation) or ``"single"`` shooting (v
    only, states by RK4 of the controls: MPSP's own variables, a dense Hessian). Exact Hessian,
    MUMPS, IPOPT's defaults otherwise (tol 1e-8); warm-started from MPSP's guess (and, in
    multiple shooting, the states of its prediction, computed outside the timing).
    """

    def __init__(self, config: mpsp.MpspConfig, form: str = "multiple", max_iter: int = 3000):
        import casadi as ca

        if form not in ("multiple", "single"):
            raise ValueError(f"form must be 'multiple' or 'single', got {form!r}")
        self.config, self.form = config, form
        n, m, dt = config.steps, mpsp.N_OUTER, config.step_s
        self.n_points = len(config.control_points)
        controls = ca.SX.sym("v", n * m)
        x0 = ca.SX.sym("x0", 5)
        targets = ca.SX.sym("y", self.n_points * 2)
        pref = ca.SX.sym("vbar", m)
        par = ca.SX.sym("model", N_MODEL_PARAMETERS)
        xs, sx = ca.SX.sym("xs", 5), ca.SX.sym("vs", m)
        self._f = ca.Function("f", [xs, sx, par], [casadi_rhs(ca, xs, sx, par)])
        k1 = self._f(xs, sx, par)
        k2 = self._f(xs + 0.5 * dt * k1, sx, par)
        k3 = self._f(xs + 0.5 * dt * k2, sx, par)
        k4 = self._f(xs + dt * k3, sx, par)
        step = ca.Function("F", [xs, sx, par], [xs + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)])
        states = ca.SX.sym("x", 5 * n) if form == "multiple" else None
        x = x0
        path, outputs, shooting, trajectory = [], {}, [], []
        gain, ref = par[30:35], par[35:40]
        for k in range(n):
            v = controls[k * m:(k + 1) * m]
            # the inner loop's elevator at step k (the planner's path constraint)
            path.append(v[1] - ca.dot(gain, x - ref))
            nxt = step(x, v, par)
            if states is not None:
                x = states[5 * k:5 * (k + 1)]
                shooting.append(x - nxt)  # x_{k+1} = F_k(x_k, v_k)
            else:
                x = nxt
            trajectory.append(x)
            if k + 1 in config.control_points:
                outputs[k + 1] = x[:2]
        y = ca.vertcat(*(outputs[k] for k in config.control_points))
        weights = ca.DM(list(config.control_weights))
        dv = ca.reshape(controls, m, n) - ca.repmat(pref, 1, n)
        cost = 0.5 * ca.sum2(ca.sum1(ca.repmat(weights, 1, n) * dv * dv))
        sigma2 = ca.DM([s**2 for s in config.relaxation] * self.n_points)
        error = targets - y
        soft = 0.5 * ca.sum1(error * error / sigma2)
        p = ca.vertcat(x0, targets, pref, par)
        z = ca.vertcat(controls, states) if states is not None else controls
        options = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                   "ipopt.max_iter": max_iter}
        self.hard = ca.nlpsol("hard", "ipopt", {"x": z, "p": p, "f": cost,
                                                "g": ca.vertcat(*shooting, y, *path)}, options)
        self.relaxed = ca.nlpsol("relaxed", "ipopt", {"x": z, "p": p, "f": cost + soft,
                                                      "g": ca.vertcat(*shooting, *path)},
                                 options)
        # the cost of a plan with the nonlinear prediction (single shooting, for both forms)
        along = self._propagate(step, x0, controls, par, n, m)
        yy = ca.vertcat(*(along[k - 1][:2] for k in config.control_points))
        e2 = targets - yy
        self._cost = ca.Function("cost", [controls, p], [cost, 0.5 * ca.sum1(e2 * e2 / sigma2),
                                                         yy])
        self._trajectory = ca.Function("trajectory", [controls, p],
                                       [ca.vertcat(*self._propagate(step, x0, controls, par,
                                                                    n, m))])
        limit = min(config.planned_elevator_limit, mpsp.ELEVATOR_LIMIT)
        self.n_shooting = 5 * n if states is not None else 0
        lbx = np.tile([config.phi_bounds[0], -config.feedforward_limit], n)
        ubx = np.tile([config.phi_bounds[1], config.feedforward_limit], n)
        self.lbx = np.concatenate([lbx, np.full(self.n_shooting, -np.inf)])
        self.ubx = np.concatenate([ubx, np.full(self.n_shooting, np.inf)])
        self.path_bounds = (np.full(n, -limit), np.full(n, limit))

    @staticmethod
    def _propagate(step, x0, controls, par, n, m):
        x, out = x0, []
        for k in range(n):
            x = step(x, controls[k * m:(k + 1) * m], par)
            out.append(x)
        return out

    def parameters(self, inst: Instance, targets: np.ndarray, pref) -> np.ndarray:
        return np.concatenate([inst.x0[:5], np.ravel(targets), np.ravel(pref),
                               model_parameters(inst.vehicle, inst.effectiveness, inst.loop)])

    def initial(self, guess: np.ndarray, p: np.ndarray) -> np.ndarray:
        """The starting point: MPSP's guess, and in multiple shooting its predicted states."""
        if not self.n_shooting:
            return guess.ravel()
        return np.concatenate([guess.ravel(),
                               np.array(self._trajectory(guess.ravel(), p)).ravel()])

    def solve(self, hard: bool, p: np.ndarray, start: np.ndarray) -> dict:
        """One IPOPT solve from ``start`` (:meth:`initial`); returns the controls, success,
        status, iterations and seconds."""
        lo, hi = self.path_bounds
        zero = np.zeros(self.n_shooting)
        if hard:
            solver = self.hard
            y = p[5:5 + 2 * self.n_points]
            lbg, ubg = np.concatenate([zero, y, lo]), np.concatenate([zero, y, hi])
        else:
            solver = self.relaxed
            lbg, ubg = np.concatenate([zero, lo]), np.concatenate([zero, hi])
        t0 = CPU_CLOCK()
        out = solver(x0=start, p=p, lbx=self.lbx, ubx=self.ubx, lbg=lbg, ubg=ubg)
        seconds = CPU_CLOCK() - t0
        stats = solver.stats()
        n_v = self.lbx.size - self.n_shooting
        return {"controls": np.array(out["x"]).ravel()[:n_v].reshape(-1, 2),
                "success": stats["success"], "status": stats["return_status"],
                "iterations": int(stats["iter_count"]), "seconds": seconds}

    def costs(self, controls: np.ndarray, p: np.ndarray) -> tuple[float, float, np.ndarray]:
        """(½ Σ ΔvᵀRΔv, ½ Σ eᵀΣ⁻¹e, outputs at the control points) of a plan, the outputs
        from the nonlinear RK4 prediction."""
        cost, soft, y = self._cost(controls.ravel(), p)
        return float(cost), float(soft), np.array(y).ravel()


def _check_casadi_model(problem: IpoptProblem, inst: Instance, model) -> float:
    """Largest relative difference between the CasADi f_cl and the float one on ``inst``."""
    par = model_parameters(inst.vehicle, inst.effectiveness, inst.loop)
    worst = 0.0
    for w in (-0.05, 0.0, 0.05):
        x = inst.x0[:5]
        v = [0.3, float(inst.loop.reference[2]) * 0 + w]
        ref = np.array(model._rhs(*x.tolist(), *v))
        got = np.array(problem._f(x, v, par)).ravel()
        worst = max(worst, float(np.max(np.abs(got - ref) / (np.abs(ref) + 1e-12))))
    return worst


def load_other_mpsp(checkout: str):
    """``onboard/mpsp.py`` of another checkout (an older commit, say), imported as a separate
    module (it uses this checkout's ``hil``), to time it beside this one."""
    import importlib.util

    path = Path(checkout) / "onboard" / "mpsp.py"
    spec = importlib.util.spec_from_file_location("mpsp_other", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["mpsp_other"] = module  # dataclasses resolve their module by name
    spec.loader.exec_module(module)
    return module


def bench_ipopt(controller: str = "dt-mpsp", every: int = 1, max_iter: int = 3000,
                form: str = "multiple", repeats: int = 3, other: str | None = None) -> dict:
    """MPSP (``Mpsp.solve``, all of it: warm start, reference, model, iteration) and IPOPT (the
    solver call; building the NLP is not counted) on every ``every``-th instance of a flight,
    timed alternately, instance by instance, in this one run: each ``repeats`` times, the
    median kept (a solve preempted by another process on a loaded machine then does not set
    the figure for either). ``other``: a checkout whose MPSP is timed too, alternately on
    the same instances (before/after in one run), and its plans compared bit for bit."""
    instances, summary = record_instances(controller)
    solver = make_controller(controller).mpsp
    cfg = solver.config
    built = time.perf_counter()
    problem = IpoptProblem(cfg, form=form, max_iter=max_iter)
    built = time.perf_counter() - built
    model = mpsp.StabilisedModel(instances[0].vehicle, instances[0].loop, cfg.step_s,
                                 instances[0].effectiveness)
    check = _check_casadi_model(problem, instances[0], model)
    other_solver = None
    if other is not None:
        mod = load_other_mpsp(other)
        other_solver = mod.Mpsp(solver.inner_loop, solver.trim_inputs,
                                mod.MpspConfig(**dataclasses.asdict(cfg)))
    rows, skipped = [], 0
    enabled = gc.isenabled()
    for index in range(0, len(instances), every):
        inst = instances[index]
        before = instances[index - 1] if index else None
        # in flight, was the model the one of the solve before (kept) or a new one?
        new_model = before is None or not (before.vehicle is inst.vehicle
                                           and before.loop is inst.loop
                                           and before.effectiveness == inst.effectiveness)
        if inst.increment is not None:  # an augmented twin model: not in the CasADi model
            skipped += 1
            continue
        targets = mpsp.reference_outputs(inst.reference, inst.t + cfg.step_s
                                         * np.asarray(cfg.control_points))
        pref = solver.trim_inputs if cfg.preferred == "trim" else np.zeros(2)
        p = problem.parameters(inst, targets, pref)
        solver._plan = None if inst.plan is None else inst.plan.copy()
        solver._plan_t = inst.plan_t
        start = problem.initial(solver.warm_start(inst.t), p)  # the guess MPSP starts from
        mpsp_times, ipopt_times, hard_times, other_times = [], [], [], []
        for rep in range(repeats):  # alternately, so that both see the same load
            gc.disable()
            try:
                if other_solver is not None and rep % 2:  # the other MPSP first, every other
                    other_result, other_s = replay_mpsp(other_solver, inst, new_model)
                    other_times.append(other_s)
                result, mpsp_s = replay_mpsp(solver, inst, new_model)
                if other_solver is not None and not rep % 2:
                    other_result, other_s = replay_mpsp(other_solver, inst, new_model)
                    other_times.append(other_s)
                hard = problem.solve(True, p, start)
                relaxed = None if hard["success"] else problem.solve(False, p, start)
            finally:
                if enabled:
                    gc.enable()
            mpsp_times.append(mpsp_s)
            hard_times.append(hard["seconds"])
            ipopt_times.append(hard["seconds"] + (relaxed["seconds"] if relaxed else 0.0))
        mpsp_s = float(np.median(mpsp_times))
        ipopt = relaxed if relaxed is not None else hard
        c_m, s_m, y_m = problem.costs(result.controls, p)
        c_i, s_i, y_i = problem.costs(ipopt["controls"], p)
        soft = relaxed is not None
        # equal tracking: the cost each plan attains in the problem it answers (the relaxed
        # objective where IPOPT found the hard one infeasible or MPSP relaxed it)
        both = (c_m + s_m, c_i + s_i) if soft or result.relaxed else (c_m, c_i)
        if other_solver is not None:
            extra = {"other_mpsp_s": float(np.median(other_times)),
                     "identical_to_other": bool(np.array_equal(result.controls,
                                                               other_result.controls))}
        else:
            extra = {}
        rows.append({
            **extra,
            "t": inst.t, "mpsp_s": mpsp_s, "mpsp_iterations": result.iterations,
            "mpsp_relaxed": bool(result.relaxed), "mpsp_success": bool(result.success),
            "ipopt_s": float(np.median(ipopt_times)),
            "ipopt_hard_s": float(np.median(hard_times)),
            "ipopt_hard_iterations": hard["iterations"],
            "ipopt_hard_status": hard["status"], "infeasible": soft,
            "ipopt_iterations": hard["iterations"] + (relaxed["iterations"] if soft else 0),
            "ipopt_success": bool(ipopt["success"]),
            "cost_ratio": both[0] / both[1] if both[1] > 0.0 else 1.0 + both[0],
            "mpsp_output_error": np.abs(targets.ravel() - y_m).tolist(),
            "ipopt_output_error": np.abs(targets.ravel() - y_i).tolist(),
        })
    return {"controller": controller, "form": form, "repeats": repeats,
            "nlp_build_s": built, "instances": len(instances),
            "compared": len(rows),
            "skipped_augmented": skipped, "casadi_model_check_rel": check,
            "flight": {k: summary[k] for k in ("before_fault", "after_fault", "final_state")},
            "summary": _ipopt_summary(rows), "rows": rows}


def _new_model(instances: list, index: int) -> bool:
    """Whether the model of instance ``index`` was new in flight (not the one before's)."""
    inst = instances[index]
    before = instances[index - 1] if index else None
    return before is None or not (before.vehicle is inst.vehicle and before.loop is inst.loop
                                  and before.effectiveness == inst.effectiveness)


def bench_replay(controller: str = "dt-mpsp", repeats: int = 3, other: str | None = None) -> dict:
    """Section 5: ``Mpsp.solve`` on every recorded instance of the paper flight, ``repeats``
    times (alternately with ``other``'s MPSP when given), CPU time per solve."""
    t0 = time.perf_counter()
    solver = make_controller(controller).mpsp
    instances, _ = record_instances(controller)
    recorded_s = time.perf_counter() - t0
    other_solver = None
    if other is not None:
        mod = load_other_mpsp(other)
        other_solver = mod.Mpsp(solver.inner_loop, solver.trim_inputs,
                                mod.MpspConfig(**dataclasses.asdict(solver.config)))
    mine, theirs = [], []
    identical, worst, flags = 0, 0.0, 0
    enabled = gc.isenabled()
    gc.disable()
    try:
        for rep in range(repeats):
            for index, inst in enumerate(instances):
                new_model = _new_model(instances, index)
                if other_solver is not None and rep % 2:
                    other_result, other_s = replay_mpsp(other_solver, inst, new_model)
                    theirs.append(other_s)
                result, seconds = replay_mpsp(solver, inst, new_model)
                mine.append(seconds)
                if other_solver is not None and not rep % 2:
                    other_result, other_s = replay_mpsp(other_solver, inst, new_model)
                    theirs.append(other_s)
                if other_solver is not None and rep == 0:
                    a, b = result.controls, other_result.controls
                    identical += bool(np.array_equal(a, b))
                    worst = max(worst, float(np.max(np.abs(a - b)
                                                    / np.maximum(np.abs(b), 1e-12))))
                    flags += (result.success, result.relaxed, result.path_active,
                              result.fixed_at_bounds) != (other_result.success,
                                                          other_result.relaxed,
                                                          other_result.path_active,
                                                          other_result.fixed_at_bounds)
    finally:
        if enabled:
            gc.enable()
    out = {"controller": controller, "instances": len(instances), "repeats": repeats,
           "record_flight_s": recorded_s, "mpsp": stats_ms(mine)}
    if other_solver is not None:
        out.update({"other": stats_ms(theirs), "identical_to_other": identical,
                    "max_relative_difference": worst, "flags_differ": flags})
    return out


def bench_startup() -> dict:
    """Import of onboard.mpsp in a fresh interpreter and its first solve, wall-clock seconds:
    with the kernels' numba cache as it is (``cached``: loads them, or compiles and writes
    them the first time) and with an empty cache directory (``compile``: what the first run
    after an install or an edit of onboard/mpsp.py pays)."""
    import tempfile

    with tempfile.TemporaryDirectory() as empty:
        cold = _startup({"NUMBA_CACHE_DIR": empty})
    return {"compile": cold, "cached": _startup({})}


def _startup(extra_env: dict) -> dict:
    import subprocess

    code = ("import time; t0 = time.perf_counter(); from onboard import mpsp; "
            "from hil import trim; from hil.parameters import nominal; "
            "t1 = time.perf_counter(); v = nominal(); p = trim.trim(85000.0, 7702.08, v); "
            "loop = mpsp.design_inner_loop(v); s = mpsp.Mpsp(loop, p.inputs); "
            "t2 = time.perf_counter(); s.solve(p.state, 0.0, [85000.0, 7702.08], v); "
            "t3 = time.perf_counter(); s.solve(p.state, 0.02, [85000.0, 7702.08], v); "
            "t4 = time.perf_counter(); print(t1 - t0, t3 - t2, t4 - t3)")
    env = dict(os.environ, PYTHONPATH=str(ROOT), **extra_env)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, cwd=ROOT, check=True)
    imported, first, second = (float(v) for v in done.stdout.split())
    return {"import_s": imported, "first_solve_s": first, "second_solve_s": second}


def _print_replay(result: dict) -> None:
    m = result["machine"]
    r = result["replay"]
    print(f"MPSP replay of the recorded paper flight  ({m['cpu']}, {m['cpu_count']} CPUs, load "
          f"before {m['load_average']}, after {result['load_after']})")
    for name, st in result["startup"].items():
        label = {"compile": "empty numba cache (compiles)",
                 "cached": "numba cache as it is"}[name]
        print(f"   start-up, {label:30s}: import {st['import_s']:.2f} s, first solve "
              f"{st['first_solve_s']:.2f} s, second {st['second_solve_s'] * 1e3:.2f} ms")
    print(f"   {r['controller']}: {r['instances']} instances x {r['repeats']}, CPU ms per solve")
    rows = [("this checkout", r["mpsp"])]
    if "other" in r:
        rows.append((result["compare_with"], r["other"]))
    for name, s in rows:
        print(f"   {name:28s} median {s['median_ms']:6.3f}  p90 {s['p90_ms']:6.3f}  "
              f"p99 {s['p99_ms']:6.3f}  max {s['max_ms']:7.3f}  (n={s['n']})")
    if "other" in r:
        print(f"   plans bit-identical {r['identical_to_other']} of {r['instances']}, largest "
              f"relative difference {r['max_relative_difference']:.2e}, solves whose flags "
              f"(success, relaxed, active path rows, fixed entries) differ: {r['flags_differ']}")


def _ipopt_summary(rows: list[dict]) -> dict:
    windows = {"all": lambda r: True, "commanded step 0-2 s": lambda r: r["t"] < 2.0,
               "after the step (t >= 2 s)": lambda r: r["t"] >= 2.0,
               "feasible instances": lambda r: not r["infeasible"]}
    out = {}
    for name, keep in windows.items():
        sel = [r for r in rows if keep(r)]
        if not sel:
            continue
        a = np.array([r["mpsp_s"] for r in sel]) * 1e3
        b = np.array([r["ipopt_s"] for r in sel]) * 1e3
        # both solved the hard problem (MPSP did not relax it, IPOPT found it feasible): the
        # cost ratio and MPSP's tracking there; elsewhere the relaxed objective's ratio
        hard = [r for r in sel if not (r["infeasible"] or r["mpsp_relaxed"])]
        soft = [r for r in sel if r["infeasible"]]
        only_mpsp = sum(r["mpsp_relaxed"] and not r["infeasible"] for r in sel)
        ratio = np.array([r["cost_ratio"] for r in hard] or [math.nan])
        soft_ratio = np.array([r["cost_ratio"] for r in soft] or [math.nan])
        infeasible = [r for r in sel if r["infeasible"]]
        err = np.array([r["mpsp_output_error"] for r in hard]) if hard else None
        if "other_mpsp_s" in sel[0]:
            o = np.array([r["other_mpsp_s"] for r in sel]) * 1e3
            other = {"other_mpsp_p50_ms": float(np.percentile(o, 50)),
                     "other_mpsp_p99_ms": float(np.percentile(o, 99)),
                     "identical_to_other": int(sum(r["identical_to_other"] for r in sel))}
        else:
            other = {}
        out[name] = {
            **other,
            "n": len(sel),
            "mpsp_p50_ms": float(np.percentile(a, 50)), "mpsp_p99_ms": float(np.percentile(a, 99)),
            "mpsp_max_ms": float(a.max()),
            "ipopt_p50_ms": float(np.percentile(b, 50)),
            "ipopt_p99_ms": float(np.percentile(b, 99)), "ipopt_max_ms": float(b.max()),
            "ratio_p50": float(np.percentile(b, 50) / np.percentile(a, 50)),
            "ratio_p99": float(np.percentile(b, 99) / np.percentile(a, 99)),
            "hard_instances": len(hard),
            "cost_ratio_median": float(np.median(ratio)),
            "cost_ratio_min": float(ratio.min()), "cost_ratio_max": float(ratio.max()),
            "relaxed_instances": len(soft),
            "mpsp_relaxed_ipopt_feasible": int(only_mpsp),
            "relaxed_cost_ratio_median": float(np.median(soft_ratio)),
            "relaxed_cost_ratio_min": float(soft_ratio.min()),
            "relaxed_cost_ratio_max": float(soft_ratio.max()),
            "mpsp_iterations_max": int(max(r["mpsp_iterations"] for r in sel)),
            "ipopt_iterations_median": float(np.median([r["ipopt_iterations"] for r in sel])),
            "ipopt_iterations_max": int(max(r["ipopt_iterations"] for r in sel)),
            "infeasible": len(infeasible),
            "mpsp_relaxed": int(sum(r["mpsp_relaxed"] for r in sel)),
            "infeasible_hard_iterations_max": int(max((r["ipopt_hard_iterations"]
                                                       for r in infeasible), default=0)),
            "infeasible_hard_ms_max": float(max((r["ipopt_hard_s"] for r in infeasible),
                                                default=0.0) * 1e3),
            "ipopt_failed": int(sum(not r["ipopt_success"] for r in sel)),
            "mpsp_max_output_error_ft_fps": ([float(e) for e in err.reshape(len(hard), -1,
                                                                               2).max(axis=(0, 1))]
                                             if err is not None else None),
        }
    return out


def _print_ipopt(result: dict) -> None:
    m = result["machine"]
    print(f"MPSP against CasADi + IPOPT  ({m['cpu']}, {m['cpu_count']} CPUs, load before "
          f"{m['load_average']}, after {result['load_after']})")
    r = result["ipopt"]
    print(f"   {r['controller']} on the paper flight, IPOPT {r['form']} shooting, median of "
          f"{r['repeats']} solves per instance (NLP built in {r['nlp_build_s']:.1f} s): "
          f"{r['instances']} instances, "
          f"{r['compared']} compared, {r['skipped_augmented']} skipped (augmented model); "
          f"CasADi model vs float model: {r['casadi_model_check_rel']:.1e} relative")
    print(f"   {'window':28s} {'n':>5s} {'MPSP p50':>9s} {'p99':>7s} {'IPOPT p50':>10s} "
          f"{'p99':>8s} {'x p50':>6s} {'x p99':>6s} {'cost ratio':>10s} {'it MPSP':>7s} "
          f"{'it IPOPT':>9s} {'infeas.':>7s}")
    for name, s in r["summary"].items():
        print(f"   {name:28s} {s['n']:5d} {s['mpsp_p50_ms']:9.3f} {s['mpsp_p99_ms']:7.3f} "
              f"{s['ipopt_p50_ms']:10.2f} {s['ipopt_p99_ms']:8.2f} {s['ratio_p50']:6.1f} "
              f"{s['ratio_p99']:6.1f} {s['cost_ratio_median']:10.4f} "
              f"{s['mpsp_iterations_max']:7d} {s['ipopt_iterations_median']:4.0f}/"
              f"{s['ipopt_iterations_max']:<4d} {s['infeasible']:7d}")
    s = r["summary"]["all"]
    err = s["mpsp_max_output_error_ft_fps"] or [math.nan, math.nan]
    print(f"   infeasible (IPOPT, hard form): {s['infeasible']} of {s['n']}, up to "
          f"{s['infeasible_hard_iterations_max']} iterations ({s['infeasible_hard_ms_max']:.0f} "
          f"ms) to say so; MPSP relaxed {s['mpsp_relaxed']}; IPOPT failures {s['ipopt_failed']}")
    print(f"   cost ratio where both solved the hard problem ({s['hard_instances']}): median "
          f"{s['cost_ratio_median']:.4f}, {s['cost_ratio_min']:.4f} … "
          f"{s['cost_ratio_max']:.4f}; MPSP's plan misses the targets there by at most "
          f"{err[0]:.3f} ft, {err[1]:.4f} ft/s (nonlinear prediction, one iteration)")
    print(f"   relaxed objective where IPOPT found the hard problem infeasible "
          f"({s['relaxed_instances']}): median {s['relaxed_cost_ratio_median']:.4f}, "
          f"{s['relaxed_cost_ratio_min']:.4f} … {s['relaxed_cost_ratio_max']:.4f}; MPSP relaxed "
          f"where IPOPT met the hard constraints: {s['mpsp_relaxed_ipopt_feasible']} (not in "
          f"either ratio)")
    if "other_mpsp_p50_ms" in s:
        print(f"   MPSP of {result['compare_with']}: " + "; ".join(
            f"{name} p50 {w['other_mpsp_p50_ms']:.3f} p99 {w['other_mpsp_p99_ms']:.3f} ms "
            f"(this one {w['mpsp_p50_ms']:.3f} / {w['mpsp_p99_ms']:.3f}; plans bit-identical "
            f"{w['identical_to_other']} of {w['n']})"
            for name, w in r["summary"].items() if name in ("all", "commanded step 0-2 s")))
    print("   (ms per solve; x = IPOPT / MPSP; IPOPT time on an infeasible instance is the hard "
          "attempt plus the relaxed solve)")


# --------------------------------------------------------------------------- main


def _print(result: dict) -> None:
    m = result["machine"]
    print(f"MPSP benchmark  ({m['cpu']}, {m['cpu_count']} CPUs, load {m['load_average']}, "
          f"Python {m['python']}, numpy {m['numpy']})")
    print("\n1. parts of one update (30 steps), µs per call")
    for name, s in result["parts"].items():
        print(f"   {name:66s} median {s['median_us']:8.1f}   p99 {s['p99_us']:8.1f}")
    print("\n2. one warm-started update at trim (1 iteration, 30 steps), ms")
    for name, s in result["trim"].items():
        label = {"update": "update (one propagation)",
                 "verify": "update + verifying propagation"}.get(name, name)
        print(f"   {label:40s} median {s['median_ms']:6.3f}  p90 {s['p90_ms']:6.3f}  "
              f"p99 {s['p99_ms']:6.3f}  max {s['max_ms']:6.3f}  (n={s['n']})")
    print("\n3. in flight (paper scenario, true states, 20 ms period), ms per solve")
    for name, row in result["flight"].items():
        print(f"   {name}: cold start {row['cold_start_ms']:.2f} ms, "
              f"{row['relaxed_solves']} relaxed, {row['failed_solves']} failed, "
              f"{row['over_control_period']} over 20 ms")
        for window, s in row.items():
            if isinstance(s, dict):
                print(f"     {window:28s} median {s['median_ms']:6.3f}  p90 {s['p90_ms']:6.3f}"
                      f"  p99 {s['p99_ms']:6.3f}  max {s['max_ms']:6.3f}  (n={s['n']})")
    print(f"\nreference (DESIGN §2): batched numpy MPSP {DESIGN_BATCHED_MS} ms, step-by-step "
          f"{DESIGN_STEP_BY_STEP_MS} ms; control period {CONTROL_PERIOD_S * 1e3:.0f} ms")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python tools/bench_mpsp.py",
                                     description="cost of one warm-started MPSP update")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--repeats", type=int, default=2000,
                        help="samples of each micro-benchmark and of the trim solve")
    parser.add_argument("--duration", type=float, default=20.0,
                        help="flight length, s (the fault is at 10 s)")
    parser.add_argument("--ipopt", action="store_true",
                        help="only section 4: MPSP against CasADi + IPOPT on the instances of "
                             "the paper flight (needs the bench extra: pip install -e .[bench])")
    parser.add_argument("--controller", default="dt-mpsp", help="controller of section 4")
    parser.add_argument("--every", type=int, default=1,
                        help="section 4: compare every n-th instance of the flight")
    parser.add_argument("--form", choices=("multiple", "single"), default="multiple",
                        help="section 4: IPOPT's formulation (shooting)")
    parser.add_argument("--instance-repeats", type=int, default=3,
                        help="section 4: solves of each instance by each solver (median kept)")
    parser.add_argument("--replay", action="store_true",
                        help="only section 5: MPSP alone on the recorded instances of the paper "
                             "flight (CPU time; with --compare-with, another checkout beside)")
    parser.add_argument("--compare-with", metavar="CHECKOUT",
                        help="section 4: also time the MPSP of this checkout (e.g. a git "
                             "worktree of an older commit) on the same instances")
    args = parser.parse_args(argv)
    if args.replay:
        result = {"machine": machine(), "startup": bench_startup(),
                  "replay": bench_replay(args.controller, max(1, args.instance_repeats),
                                         other=args.compare_with)}
        result["load_after"] = [round(x, 2) for x in os.getloadavg()]
        result["compare_with"] = args.compare_with
        if args.json:
            print(json.dumps(result, indent=2))
        else:
            _print_replay(result)
        return 0
    if args.ipopt:
        result = {"machine": machine(),
                  "ipopt": bench_ipopt(args.controller, max(1, args.every),
                                       form=args.form, repeats=max(1, args.instance_repeats),
                                       other=args.compare_with)}
        result["load_after"] = [round(x, 2) for x in os.getloadavg()]
        result["compare_with"] = args.compare_with
        if args.json:
            print(json.dumps(result, indent=2))
        else:
            _print_ipopt(result)
        return 0
    result = {"machine": machine(), "parts": bench_parts(args.repeats),
              "trim": bench_trim(args.repeats), "flight": bench_flight(args.duration),
              "design_reference_ms": {"batched_numpy": DESIGN_BATCHED_MS,
                                      "step_by_step_numpy": DESIGN_STEP_BY_STEP_MS,
                                      "control_period": CONTROL_PERIOD_S * 1e3}}
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        _print(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
