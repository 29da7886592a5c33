"""Model Predictive Static Programming (MPSP), §4 of Zhang et al. 2024 (Drones 8:460).

Pure core: numbers in, numbers out. No sockets, no clock, no MAVLink; the caller owns time
(``t`` is an argument) and the model (a :class:`~hil.parameters.VehicleParameters` passed to
every solve, so a new coefficient set from the twin is used by the very next solve; what
depends on the coefficients is kept only while the same parameter object comes again: they are
frozen, so the same object holds the same numbers, and a new set is a new object).

What is predicted
-----------------
The prediction model is the *rigid* published model (states h, V, α, θ, Q of
:mod:`hil.dynamics` with ψ1 = ψ2 = 0, so Q̇ = M/Iyy and the bending modes drop out) closed by
an inner pitch loop: the *stabilised vehicle* of DESIGN §2 (the bare short period has poles
near +1.7 and −1.8 rad/s and a 3 s prediction of it diverges)::

    δe_cmd = w − K·(x − x_K)                                   (inner loop, K on α and Q)
    δe     = ρ_e · δe_cmd               (ρ_e = 1; 0.6 in the LOE-FTC's assumed model)
    ẋ      = f_cl(x, v) = F(x, [Φ, δe]),   v = [Φ, w]                         (eq. (7))

MPSP optimises the *outer* inputs v = [Φ, w] (throttle and elevator feed-forward, rad); the
same law runs in the command path (:meth:`InnerLoop.elevator`, which adds only the ±30° clip
of the servo; the planner keeps the predicted δe inside ±30° itself, see Bounds). K comes from
an LQR on the short-period pair (α, Q) of the published rigid model at the initial trim
(:func:`design_inner_loop`, weights 1/(0.5°)², 1/(1°/s)², 1/(2°)²; at 85 000 ft, 7702.08 ft/s:
K_α = −6.16, K_Q = −3.47 s, closed-loop short period −2.04 and −3.27 rad/s; with the Table 1
damage the same gains give −1.59 ± 1.05j). The flexible modes are left out of the prediction on
purpose: the second one (ω2 = 54 rad/s, ASSUMED) is outside RK4's stability region at the
0.1 s MPSP step (|λΔt| = 5.4 > 2.83), and their coupling into Q̇ is a few per cent
(ψ1²/Iyy = 0.02, ψ2²/Iyy = 0.013).

Discretisation
--------------
Classical RK4 over each step Δt = 0.1 s with v held (zero-order hold) and the inner loop acting
continuously inside the step (it is part of f_cl): x_{k+1} = F_k(x_k, v_k). The discrete
Jacobians follow by the chain rule through the four RK4 stages, from the continuous
closed-loop Jacobians at every stage of the whole horizon, all from ONE batched evaluation
(30 steps × 4 stages) of the rigid rows of :func:`hil.dynamics.jacobians` (its expressions,
restricted to h, V, α, θ, Q: :meth:`StabilisedModel._rigid_jacobian_blocks`, tested bit-equal
to the 9-state call it replaces, which an augmented twin model still uses)::

    A_cl = ∂F/∂x − ρ_e ∂F/∂δe · K,      B_cl = [∂F/∂Φ, ρ_e ∂F/∂δe]       (chain rule, f_cl)
    J1 = [A1 B1],  J2 = (Δt/2) A2 J1 + [A2 B2],  J3 = (Δt/2) A3 J2 + [A3 B3],
    J4 = Δt A4 J3 + [A4 B4],      [∂F_k/∂x_k  ∂F_k/∂v_k] = [I 0] + Δt/6 (J1 + 2J2 + 2J3 + J4)

The nonlinear propagation itself is sequential; it runs on Python floats (a transcription of the
rigid equations of :mod:`hil.dynamics`, tested equal to :func:`hil.dynamics.derivative`),
because numpy's per-call overhead on 5-element arrays is what made the step-by-step version of
DESIGN §2 cost 28 ms. :meth:`StabilisedModel.propagate_numpy` is the same propagation through
:func:`hil.dynamics.derivative`, for cross-checks.

Compiled fast form
------------------
What a solve runs by default (numba, ``cache=True``): :meth:`StabilisedModel.horizon`, ONE
compiled call for the RK4 propagation, the continuous closed-loop Jacobians at every stage
(the rigid rows, plus the partials of an augmented twin model's :class:`onboard.twin.
ModelIncrement` terms) and the chain rule above; then ONE compiled call for the rest of the
update (:func:`_compiled_update`: screening of the path rows, backward recursion, static
update with its active set and relaxation, first-order prediction, re-screen), and the delay
compensation (:func:`predict_through_committed`) compiled too. The formulas above stay the
reference: the float propagation, :meth:`StabilisedModel.discrete_jacobians`,
:func:`sensitivities`, :func:`static_update` and :func:`_numpy_update` run when numba is
absent or the increment has a term the kernels do not know, and tests/test_mpsp.py checks
that both agree (rtol 1e-10 on the horizon, 1e-9 on the plans of whole solves, the same
active sets and flags). Summation orders differ (loops instead of numpy's matmul), so the
plans differ in the last bits (2.6e-12 relative at most on the replayed paper flight; the
flown commands, after the command path, came out bit-identical there). Cost: a replayed
paper-flight update 1.1–1.4 → 0.28 ms median, p99 2.4 → 0.41 ms (tools/bench_mpsp.py
--replay); the kernels compile once (about 15–20 s on the project machine) and are loaded
from numba's cache afterwards (about 0.2 s in the first solve of a process).

MPSP (0-based indices: x_0 given, controls v_0 … v_{N−1}, states x_1 … x_N)
-------------------------------------------------------------------------
Outputs Y = C x = (h, V). Control points n_1 < … < n_M ≤ N (default 20, 30: 2 and 3 s ahead),
each with the target Y*_i = (h_ref, V_ref)(t + n_i Δt): the control-point extension of
eqs. (17)–(32). Sensitivities by the backward recursion of eqs. (12)–(13), written for every
control point at once (:func:`sensitivities`)::

    B⁰_{n_i−1} = ∂Y_i/∂x_{n_i} = C,   B⁰_k = B⁰_{k+1} ∂F_{k+1}/∂x_{k+1},   B^i_k = B⁰_k ∂F_k/∂v_k

(the rows of control point i are zero for k ≥ n_i). Linearised constraints (eqs. (13), (27)):
dY_i = Y*_i − Y_i(v⁰) = Σ_{k<n_i} B^i_k (v_k − v⁰_k). Static optimisation (eqs. (14), (21)):
minimise ½ Σ_k (v_k − v̄_k)ᵀ R (v_k − v̄_k) subject to those constraints, in closed form
(eqs. (28)–(32), :func:`static_update`)::

    A_λ = Σ_k B_k R⁻¹ B_kᵀ   (rows: every control point stacked),    b_λ = Σ_k B_k v̄_k
    λ   = A_λ⁻¹ (dY + Σ_k B_k v⁰_k − b_λ),          v_k = v̄_k + R⁻¹ B_kᵀ λ      (eq. (32))

With v̄ = 0 this is the paper's minimum-control-energy law literally (``preferred="zero"``);
the default (``preferred="trim"``) measures the energy from the design trim input
v̄ = (Φ_trim, δe_trim), a change of variables (at trim with no reference change the solution
then stays at trim, which the literal form would not); ``preferred="guess"`` penalises the
change of the plan (v̄ = v⁰). R = diag(1/0.05², 1/(0.5°)²): 1/(acceptable deviation)².
Control points earlier than 2 s ask for altitude changes the vehicle's pitch authority cannot
deliver in time (w → α → γ → h is a lag and two integrations) and make the hard problem
infeasible during the commanded step; that is why the default starts at 2 s.

Bounds
------
Φ ∈ [0, 1.2] and w ∈ ±30° are box bounds on the controls, handled by *clip and re-solve*:
entries of the update outside their box are fixed at the bound and the static problem is solved
again over the free entries (the output constraints still hold exactly). The elevator itself,
δe_k = w_k − K·(x_k − x_K) ∈ ±30°, is a *path* constraint (an α envelope can be added,
``MpspConfig.alpha_bounds``, off by default): linear in the controls through the state
sensitivities (the same backward recursion, one extra output row per step); a violated row is
added to the equality constraints at its bound and the problem solved again. Rows enter only
at steps where the current plan is within 10° of the limit (screening), and a step that the
update pushes over the limit (seen on the first-order prediction) is added and the problem
solved again. Up to ``max_bound_passes`` passes; fixed entries are never released (an
active-set heuristic, not a full QP). When the bounds make the output constraints unattainable
(they do during the paper's commanded step, where Φ saturates), the output constraints are
softened (σ_h = 1 ft, σ_V = 0.1 ft/s) and the weighted least-squares compromise within the
bounds is flown: ``MpspResult.relaxed`` says so. The command path clips δe to ±30° and Φ to
[0, 1.2] in any case.

Receding horizon
----------------
:class:`Mpsp` keeps the last plan and warm-starts the next solve from it, shifted to the new
time (a shift of exactly one step is the classical one; a 20 ms control period moves the plan
by a fifth of a 0.1 s step, by linear interpolation between step centres). One iteration per
solve (a cold start takes up to five); each iteration is one nonlinear propagation, one batched
Jacobian evaluation, the backward recursion and the static update. With ``verify=False`` (the
default) the result's ``predicted_states`` are the first-order prediction of the update
(:func:`linear_prediction`); ``verify=True`` propagates the new plan once more.

Failure is a value: a solve never returns None and never raises on a numerical failure. A
non-finite state or reference, a prediction that overflows or goes non-finite, or a singular
A_λ (scaled condition number above ``condition_limit``) give ``success=False`` with a message;
the controls returned are then the warm-start guess (the previous plan, shifted), which a caller
may fly as its fallback.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import operator
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from scipy import linalg

from hil import dynamics, mission, trim
from hil.parameters import AeroCoefficients, VehicleParameters, nominal
from hil.state import N_STATES, S, U

#: Rigid states predicted by MPSP, in this order: h, V, α, θ, Q (a prefix of hil.state.S).
RIGID = (S.H, S.V, S.ALPHA, S.THETA, S.Q)
N_RIGID = len(RIGID)
#: Outer (MPSP) inputs: Φ and the elevator feed-forward w.
N_OUTER = 2
#: Outputs tracked at the control points: h (ft) and V (ft/s).
OUTPUTS = (S.H, S.V)
OUTPUT_MATRIX = np.zeros((len(OUTPUTS), N_RIGID))
OUTPUT_MATRIX[0, S.H] = 1.0
OUTPUT_MATRIX[1, S.V] = 1.0
OUTPUT_MATRIX.setflags(write=False)

#: Published actuator ranges (DESIGN §2).
PHI_BOUNDS = (0.0, 1.2)
ELEVATOR_LIMIT = math.radians(30.0)

DEFAULT_STEP_S = 0.1
DEFAULT_STEPS = 30
DEFAULT_CONTROL_POINTS = (20, 30)


# --------------------------------------------------------------------------- inner loop


@dataclass(frozen=True)
class InnerLoop:
    """The pitch loop that stabilises the vehicle: δe_cmd = clip(w − K·(x − x_K), ±limit).

    ``gain`` and ``reference`` are over the rigid states (h, V, α, θ, Q); internal units (a gain
    in rad of elevator per unit of state). The same object is used in the prediction model and
    in the command path.
    """

    gain: tuple[float, float, float, float, float]
    reference: tuple[float, float, float, float, float]
    elevator_limit: float = ELEVATOR_LIMIT

    def __post_init__(self) -> None:
        if len(self.gain) != N_RIGID or len(self.reference) != N_RIGID:
            raise ValueError("InnerLoop gain and reference need 5 values (h, V, α, θ, Q)")

    @property
    def gain_vector(self) -> np.ndarray:
        return np.asarray(self.gain, dtype=float)

    def unsaturated(self, x, w):
        """δe_cmd before the clip: w − K·(x − x_K). ``x`` (..., 5+), ``w`` (...)."""
        x = np.asarray(x, dtype=float)[..., :N_RIGID]
        return np.asarray(w, dtype=float) - (x - np.asarray(self.reference)) @ self.gain_vector

    def elevator(self, x, w):
        """Commanded elevator (rad), clipped to ±``elevator_limit``. Broadcasts."""
        de = np.clip(self.unsaturated(x, w), -self.elevator_limit, self.elevator_limit)
        return float(de) if np.ndim(de) == 0 else de

    @functools.cached_property
    def _arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(x_K, K) as float arrays, built once (the fields are frozen)."""
        return np.asarray(self.reference, dtype=float), self.gain_vector

    def elevator_of_state(self, x: np.ndarray, w: float) -> float:
        """:meth:`elevator` of one state (a float64 array of 5 or more values) and a float w,
        as a float: the same dot product and subtraction, the clip by ``min``/``max`` (equal
        to ``np.clip`` on one value, NaN included; tested), without the broadcasting
        wrappers (the controller's command at every update)."""
        reference, gain = self._arrays
        de = w - (x[:N_RIGID] - reference) @ gain
        limit = self.elevator_limit
        return float(min(max(de, -limit), limit))

    def feedforward(self, x, elevator):
        """The w that gives ``elevator`` at state ``x`` (inverse of the unsaturated law)."""
        x = np.asarray(x, dtype=float)[..., :N_RIGID]
        w = np.asarray(elevator, dtype=float) + (x - np.asarray(self.reference)) @ self.gain_vector
        return float(w) if np.ndim(w) == 0 else w


def rigid_vehicle(vehicle: VehicleParameters) -> VehicleParameters:
    """The same vehicle with the bending modes decoupled (ψ1 = ψ2 = 0): Q̇ = M/Iyy."""
    return dataclasses.replace(vehicle, flex=dataclasses.replace(vehicle.flex, psi1=0.0,
                                                                 psi2=0.0))


def design_inner_loop(vehicle: VehicleParameters | None = None, altitude_ft: float = 85_000.0,
                      speed_fps: float = 7702.08, *, alpha_scale: float = math.radians(0.5),
                      q_scale: float = math.radians(1.0),
                      elevator_scale: float = math.radians(2.0),
                      elevator_effectiveness: float = 1.0) -> InnerLoop:
    """LQR pitch loop on the short-period pair (α, Q) of the rigid model at trim.

    Weights 1/(scale)²: α 0.5°, Q 1°/s, δe 2° (defaults). ``elevator_effectiveness`` ρ_e scales
    the elevator column (the LOE-FTC designs for ρ_e = 0.6). The loop's reference is the trim
    (α_trim, Q = 0), so w = δe_trim holds the trim. Raises ValueError when there is no trim.
    """
    vehicle = vehicle if vehicle is not None else nominal()
    result = trim.trim(altitude_ft, speed_fps, vehicle)
    if not result.success:
        raise ValueError(f"design_inner_loop: no trim at {altitude_ft} ft, {speed_fps} ft/s")
    a, b = dynamics.jacobians(result.state, result.inputs, rigid_vehicle(vehicle))
    pair = [S.ALPHA, S.Q]
    a_sp = a[np.ix_(pair, pair)]
    b_sp = elevator_effectiveness * b[pair, U.ELEVATOR][:, None]
    q = np.diag([1.0 / alpha_scale**2, 1.0 / q_scale**2])
    r = np.array([[1.0 / elevator_scale**2]])
    p = linalg.solve_continuous_are(a_sp, b_sp, q, r)
    k = np.linalg.solve(r, b_sp.T @ p)[0]
    gain = [0.0] * N_RIGID
    gain[S.ALPHA], gain[S.Q] = float(k[0]), float(k[1])
    reference = [float(v) for v in result.state[:N_RIGID]]
    reference[S.H] = reference[S.V] = reference[S.THETA] = 0.0  # no gain on them
    return InnerLoop(gain=tuple(gain), reference=tuple(reference))


# --------------------------------------------------------------------------- the model


class Prediction(NamedTuple):
    """A propagated horizon: states (N+1, n) including x_0, and the RK4 stage states
    (N, 4, n) at which the Jacobians are evaluated."""

    states: np.ndarray
    stages: np.ndarray


def _scalar_rhs(vehicle: VehicleParameters, loop: InnerLoop,
                effectiveness: float, increment=None) -> Callable[..., tuple]:
    """f_cl on Python floats: the rigid equations of hil.dynamics (module docstring there),
    with the inner loop. Returns (ḣ, V̇, α̇, θ̇, Q̇). Tested equal to hil.dynamics.derivative."""
    # Python floats throughout: numpy scalars (a scaled or identified coefficient set holds
    # them) make this arithmetic several times slower
    atm, geo, mp = vehicle.atmosphere, vehicle.geometry, vehicle.mass
    h0, g = float(atm.h0), float(atm.gravity)
    inv_hs = 1.0 / float(atm.hs)
    inv_m, inv_iyy = 1.0 / float(mp.mass), 1.0 / float(mp.pitch_inertia)
    chord, z_t = float(geo.mean_chord), float(geo.thrust_moment_arm)
    (cla, clde, cl0, cda2, cda, cdde2, cdde, cd0,
     cma2, cma, cm0, cmde) = vehicle.aero.as_array().tolist()
    b1, b2, b3, b4, b5, b6, b7, b8 = (float(v) for v in vehicle.thrust.beta)
    eff = float(effectiveness)
    # ρ_e (w − K·(x − x_K)) = ρ_e w − Σ_i e_i x_i + e_ref, e_i = ρ_e K_i, e_ref = ρ_e K·x_K
    e0, e1, e2, e3, e4 = (eff * float(k) for k in loop.gain)
    e_ref = sum(eff * float(k) * float(r) for k, r in zip(loop.gain, loop.reference,
                                                           strict=True))
    half_rho0_s = 0.5 * float(atm.rho0) * float(geo.reference_area)
    exp, sin, cos = math.exp, math.sin, math.cos
    extra = increment.scalar() if increment is not None else None

    def rhs(h, v, alpha, theta, q, phi, w):
        # inner loop: δe = ρ_e (w − K·(x − x_K)) (the planner keeps it within ±30°)
        de = eff * w + e_ref - (e0 * h + e1 * v + e2 * alpha + e3 * theta + e4 * q)
        # q̄S = ½ ρ0 e^{−(h−h0)/hs} V² S
        qs = half_rho0_s * exp((h0 - h) * inv_hs) * v * v
        a2 = alpha * alpha
        # L = q̄S C_L, D = q̄S C_D, T(α, Φ), M = z_T T + q̄S c̄ C_M
        lift = qs * (cla * alpha + clde * de + cl0)
        drag = qs * (cda2 * a2 + cda * alpha + cdde2 * de * de + cdde * de + cd0)
        thrust = ((b1 * phi + b2) * a2 * alpha + (b3 * phi + b4) * a2 + (b5 * phi + b6) * alpha
                  + (b7 * phi + b8))
        moment = z_t * thrust + qs * chord * (cma2 * a2 + cma * alpha + cm0 + cmde * de)
        if extra is not None:  # an augmented twin model's other terms
            dcl, dcd, dcm = extra(h, v, alpha, q, de)
            lift += qs * dcl
            drag += qs * dcd
            moment += qs * chord * dcm
        gamma = theta - alpha
        sg = sin(gamma)
        # ḣ = V sin γ;  V̇ = (T cos α − D)/m − g sin γ;  α̇ = −(T sin α + L)/(mV) + Q + g cos γ/V
        # θ̇ = Q;  Q̇ = M/Iyy
        return (v * sg,
                (thrust * cos(alpha) - drag) * inv_m - g * sg,
                q - ((thrust * sin(alpha) + lift) * inv_m - g * cos(gamma)) / v,
                q,
                moment * inv_iyy)

    return rhs


#: No inner loop (zero gain): δe is the position itself.
_OPEN_LOOP = InnerLoop(gain=(0.0,) * N_RIGID, reference=(0.0,) * N_RIGID)


def predict_through_committed(x0, vehicle: VehicleParameters, step_s: float, elevators,
                              phis, *, elevator_effectiveness: float = 1.0,
                              increment=None) -> np.ndarray:
    """The rigid state (h, V, α, θ, Q) after the inputs already on their way to the
    aerodynamics: one classical RK4 step of ``step_s`` (s) per entry of ``elevators`` (rad, as
    the servo reported them) and ``phis``, each held over its step, open loop (no inner loop:
    these are positions, not commands). The aerodynamics sees ρ_e·δe and the increments of an
    augmented twin model, as in :class:`StabilisedModel`. Used by the flight computer's delay
    compensation (a model with ``elevator_delay_s``): the command computed now reaches the
    aerodynamics τ later, so it is computed for the state predicted τ ahead."""
    if _numba is not None:  # the compiled RK4 (open loop: zero gain), same equations
        kernel = _committed_parameters(vehicle, float(elevator_effectiveness), increment)
        if kernel is not None:
            controls = np.column_stack([np.asarray(phis, dtype=float),
                                        np.asarray(elevators, dtype=float)])
            states = np.empty((controls.shape[0] + 1, N_RIGID))
            x = np.ascontiguousarray(np.asarray(x0, dtype=float).ravel()[:N_RIGID])
            if _horizon(x, controls, kernel[0], kernel[1], float(step_s), False, states,
                        _NO_JACOBIAN, _NO_JACOBIAN):
                return np.full(N_RIGID, np.nan)  # diverged (the float form raises)
            return states[-1].copy()
    return predict_through_committed_floats(x0, vehicle, step_s, elevators, phis,
                                            elevator_effectiveness=elevator_effectiveness,
                                            increment=increment)


#: the kernel parameters of the open loop, kept while the same objects come again
_COMMITTED: list = [None]
_NO_JACOBIAN = np.zeros((0, N_RIGID, N_RIGID))


def _committed_parameters(vehicle, effectiveness: float, increment):
    last = _COMMITTED[0]
    if last is not None and last[0] is vehicle and last[1] == effectiveness \
            and last[2] is increment:
        return last[3]
    kernel = kernel_parameters(vehicle, _OPEN_LOOP, effectiveness, increment)
    _COMMITTED[0] = (vehicle, effectiveness, increment, kernel)
    return kernel


def predict_through_committed_floats(x0, vehicle: VehicleParameters, step_s: float, elevators,
                                     phis, *, elevator_effectiveness: float = 1.0,
                                     increment=None) -> np.ndarray:
    """:func:`predict_through_committed` on Python floats (the clear form)."""
    x = [float(v) for v in np.asarray(x0, dtype=float).ravel()[:N_RIGID]]
    # the rigid equations do not read ψ1, ψ2: the vehicle as given is its rigid model
    rhs = _scalar_rhs(vehicle, _OPEN_LOOP, elevator_effectiveness, increment)
    dt = float(step_s)
    for de, phi in zip(np.asarray(elevators, float).tolist(), np.asarray(phis, float).tolist(),
                       strict=True):
        k1 = rhs(*x, phi, de)
        k2 = rhs(*(a + 0.5 * dt * b for a, b in zip(x, k1, strict=True)), phi, de)
        k3 = rhs(*(a + 0.5 * dt * b for a, b in zip(x, k2, strict=True)), phi, de)
        k4 = rhs(*(a + dt * b for a, b in zip(x, k3, strict=True)), phi, de)
        x = [a + dt / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
             for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True)]
    return np.array(x)


def _rigid_jacobian_constants(vehicle: VehicleParameters) -> tuple[float, ...]:
    """The numbers of ``vehicle`` that :meth:`StabilisedModel._rigid_jacobian_blocks` uses,
    in its order: ρ0, h0, hs, g, m, Iyy, S, c̄, z_T, the 12 aerodynamic coefficients, β1…β8."""
    atm, geo, mp = vehicle.atmosphere, vehicle.geometry, vehicle.mass
    values = [atm.rho0, atm.h0, atm.hs, atm.gravity, mp.mass, mp.pitch_inertia,
              geo.reference_area, geo.mean_chord, geo.thrust_moment_arm]
    values += vehicle.aero.as_array().tolist() + list(vehicle.thrust.beta)
    return tuple(float(v) for v in values)


class StabilisedModel:
    """The rigid HFV closed by the inner loop, discretised by RK4 over ``step_s``.

    ``vehicle`` is the model MPSP predicts with (the twin's coefficients); nothing that depends
    on it is cached across instances: :class:`Mpsp` builds one per new vehicle object (a few
    tens of µs) and keeps it while the same object comes again.
    """

    n_states = N_RIGID
    n_inputs = N_OUTER
    output_matrix = OUTPUT_MATRIX

    def __init__(self, vehicle: VehicleParameters, inner_loop: InnerLoop,
                 step_s: float = DEFAULT_STEP_S, elevator_effectiveness: float = 1.0,
                 increment=None, *, kernel: tuple[np.ndarray, np.ndarray] | None = None):
        """``increment``: coefficient increments of an augmented twin model (an
        :class:`onboard.twin.ModelIncrement`: callable ``(x, u) -> (ΔC_L, ΔC_D, ΔC_M)`` with a
        ``jacobian(x, u)`` and a ``scalar()`` method), or None. ``kernel``: the
        :func:`kernel_parameters` of these, when the caller has them already (:class:`Mpsp`,
        from the last model's by :func:`kernel_with_aero`); computed here otherwise."""
        self.vehicle = vehicle
        self.inner_loop = inner_loop
        self.step_s = float(step_s)
        self.elevator_effectiveness = float(elevator_effectiveness)
        self.increment = increment
        # the compiled fast form (:meth:`horizon`); None: the numpy and float forms
        if _numba is None:
            self._kernel = None
        elif kernel is not None:
            self._kernel = kernel
        else:
            self._kernel = kernel_parameters(vehicle, inner_loop, self.elevator_effectiveness,
                                             increment)

    @functools.cached_property
    def _rhs(self) -> Callable[..., tuple]:
        """f_cl on Python floats (:func:`_scalar_rhs`), built on first use."""
        return _scalar_rhs(self.vehicle, self.inner_loop, self.elevator_effectiveness,
                           self.increment)

    @functools.cached_property
    def _fast_jacobian(self) -> tuple[float, ...] | None:
        """The constants of :meth:`_rigid_jacobian_blocks`; None with an increment."""
        # ψ1, ψ2 do not enter the rigid rows: the published vehicle's numbers are the rigid's
        return _rigid_jacobian_constants(self.vehicle) if self.increment is None else None

    @functools.cached_property
    def rigid(self) -> VehicleParameters:
        """The prediction vehicle with the bending modes decoupled (:func:`rigid_vehicle`)."""
        return rigid_vehicle(self.vehicle)

    # -- numpy path (batched, through hil.dynamics) ----------------------------------
    def _plant_inputs(self, x, v):
        """(x embedded in 9 states, u = [Φ, ρ_e δe] as the aerodynamics sees it)."""
        x = np.asarray(x, dtype=float)
        v = np.asarray(v, dtype=float)
        batch = np.broadcast_shapes(x.shape[:-1], v.shape[:-1])
        x9 = np.zeros(batch + (N_STATES,))
        x9[..., :N_RIGID] = x[..., :N_RIGID]
        u = np.empty(batch + (2,))
        u[..., U.PHI] = v[..., 0]
        u[..., U.ELEVATOR] = self.elevator_effectiveness * self.inner_loop.unsaturated(
            x, v[..., 1])
        return x9, u

    def derivative(self, x, v) -> np.ndarray:
        """f_cl(x, v) through hil.dynamics.derivative; x (..., 5), v (..., 2) → (..., 5)."""
        x9, u = self._plant_inputs(x, v)
        return dynamics.derivative(0.0, x9, u, self.rigid, self.increment)[..., :N_RIGID]

    def jacobians(self, x, v) -> tuple[np.ndarray, np.ndarray]:
        """Continuous ∂f_cl/∂x (..., 5, 5) and ∂f_cl/∂v (..., 5, 2), one batched call of
        hil.dynamics.jacobians; chain rule through the inner loop (module docstring)."""
        ab = self._jacobian_blocks(x, v)
        return ab[..., :N_RIGID], ab[..., N_RIGID:]

    def _jacobian_blocks(self, x, v) -> np.ndarray:
        """[∂f_cl/∂x  ∂f_cl/∂v] as one (..., 5, 7) array."""
        x9, u = self._plant_inputs(x, v)
        inc = self.increment
        a, b = dynamics.jacobians(x9, u, self.rigid, inc,
                                  inc.jacobian if inc is not None else None)
        ab = np.empty(a.shape[:-2] + (N_RIGID, N_RIGID + N_OUTER))
        # ∂f/∂δe_cmd = ρ_e ∂F/∂δe;  A_cl = ∂F/∂x − (∂f/∂δe_cmd) K,  B_cl = [∂F/∂Φ, ∂f/∂δe_cmd]
        b_de = self.elevator_effectiveness * b[..., :N_RIGID, U.ELEVATOR]
        np.subtract(a[..., :N_RIGID, :N_RIGID], b_de[..., :, None] * self.inner_loop.gain_vector,
                    out=ab[..., :N_RIGID])
        ab[..., N_RIGID] = b[..., :N_RIGID, U.PHI]
        ab[..., N_RIGID + 1] = b_de
        return ab

    def _rigid_jacobian_blocks(self, x, v) -> np.ndarray:
        """:meth:`_jacobian_blocks` without an increment, computing only what the rigid model
        needs: the rows and columns of h, V, α, θ, Q of :func:`hil.dynamics.jacobians`, the
        same expressions in the same order (tested bit-equal), without the 9 × 9 matrices,
        the flexible block (ψ1 = ψ2 = 0 makes its contribution to Q̇ exactly zero) and the
        embedding of the state in 9 values. ``x`` (..., 5), ``v`` (..., 2) → (..., 5, 7)."""
        (rho0, h0, hs, g, m, iyy, area, chord, z_t,
         cla, clde, cl0, cda2, cda, cdde2, cdde, cd0, cma2, cma, cm0, cmde,
         b0, b1, b2, b3, b4, b5, b6, b7) = self._fast_jacobian
        x = np.asarray(x, dtype=float)
        v = np.asarray(v, dtype=float)
        h, vel, alpha, theta = x[..., S.H], x[..., S.V], x[..., S.ALPHA], x[..., S.THETA]
        phi = v[..., 0]
        # the aerodynamics sees δe = ρ_e (w − K·(x − x_K))
        de = self.elevator_effectiveness * self.inner_loop.unsaturated(x, v[..., 1])
        # loads (hil.dynamics.loads): q̄ = ½ ρ0 e^{−(h−h0)/hs} V², C_L, C_D, C_M, T
        qbar = 0.5 * (rho0 * np.exp(-(h - h0) / hs)) * vel**2
        a2 = alpha**2
        cl = cla * alpha + clde * de + cl0
        cd = cda2 * a2 + cda * alpha + cdde2 * de**2 + cdde * de + cd0
        cm = cma2 * a2 + cma * alpha + cm0 + cmde * de
        a3 = alpha**3
        thrust = ((b0 * phi + b1) * a3 + (b2 * phi + b3) * a2 + (b4 * phi + b5) * alpha
                  + (b6 * phi + b7))
        qs = qbar * area
        lift = qs * cl
        gamma = theta - alpha
        sg, cg = np.sin(gamma), np.cos(gamma)
        sa, ca = np.sin(alpha), np.cos(alpha)
        qsc = qs * chord
        # partials (hil.aerodynamics.coefficient_partials, hil.propulsion.thrust_partials);
        # ∂C_L/∂α, ∂C_L/∂δe and ∂C_M/∂δe are constants
        dcd_da = 2.0 * cda2 * alpha + cda
        dcm_da = 2.0 * cma2 * alpha + cma
        dcd_dde = 2.0 * cdde2 * de + cdde
        dt_da = (3.0 * (b0 * phi + b1) * a2 + 2.0 * (b2 * phi + b3) * alpha + (b4 * phi + b5))
        dt_dphi = b0 * a3 + b2 * a2 + b4 * alpha + b6
        # ∂q̄/∂h = −q̄/hs, ∂q̄/∂V = 2q̄/V
        dqbar_dh = -qbar / hs
        dqbar_dv = 2.0 * qbar / vel
        dl_dh, dl_dv = dqbar_dh * area * cl, dqbar_dv * area * cl
        dd_dh, dd_dv = dqbar_dh * area * cd, dqbar_dv * area * cd
        dl_da, dl_dde = qs * cla, qs * clde
        dd_da, dd_dde = qs * dcd_da, qs * dcd_dde
        cm_area = area * chord * cm
        dm_dh, dm_dv = dqbar_dh * cm_area, dqbar_dv * cm_area
        dm_da = z_t * dt_da + qsc * dcm_da
        dm_dphi = z_t * dt_dphi
        dm_dde = qsc * cmde
        mv = m * vel
        ab = np.zeros(x.shape[:-1] + (N_RIGID, N_RIGID + N_OUTER))
        a = ab[..., :N_RIGID]
        h_, v_, al_, th_, q_ = S.H, S.V, S.ALPHA, S.THETA, S.Q
        # ḣ = V sin γ
        a[..., h_, v_] = sg
        a[..., h_, al_] = -vel * cg
        a[..., h_, th_] = vel * cg
        # V̇ = (T cos α − D)/m − g sin γ
        a[..., v_, h_] = -dd_dh / m
        a[..., v_, v_] = -dd_dv / m
        a[..., v_, al_] = (dt_da * ca - thrust * sa - dd_da) / m + g * cg
        a[..., v_, th_] = -g * cg
        # α̇ = −(T sin α + L)/(mV) + Q + g cos γ / V
        a[..., al_, h_] = -dl_dh / mv
        a[..., al_, v_] = ((thrust * sa + lift) / (m * vel**2) - dl_dv / mv
                           - g * cg / vel**2)
        a[..., al_, al_] = -(dt_da * sa + thrust * ca + dl_da) / mv + g * sg / vel
        a[..., al_, th_] = -g * sg / vel
        a[..., al_, q_] = 1.0
        # θ̇ = Q
        a[..., th_, q_] = 1.0
        # Q̇ = M/Iyy
        a[..., q_, h_] = dm_dh / iyy
        a[..., q_, v_] = dm_dv / iyy
        a[..., q_, al_] = dm_da / iyy
        # the plant's input columns, then the chain rule through the inner loop (as in
        # _jacobian_blocks): A_cl = ∂F/∂x − (ρ_e ∂F/∂δe) K, B_cl = [∂F/∂Φ, ρ_e ∂F/∂δe]
        b_phi = ab[..., N_RIGID]
        b_phi[..., v_] = dt_dphi * ca / m
        b_phi[..., al_] = -dt_dphi * sa / mv
        b_phi[..., q_] = dm_dphi / iyy
        eff = self.elevator_effectiveness
        b_de = ab[..., N_RIGID + 1]
        b_de[..., v_] = eff * (-dd_dde / m)
        b_de[..., al_] = eff * (-dl_dde / mv)
        b_de[..., q_] = eff * (dm_dde / iyy)
        np.subtract(a, b_de[..., :, None] * self.inner_loop.gain_vector, out=a)
        return ab

    def propagate_numpy(self, x0, controls) -> Prediction:
        """:meth:`propagate` through hil.dynamics.derivative (slow; for cross-checks)."""
        h = self.step_s
        x = np.asarray(x0, dtype=float)[:N_RIGID]
        states, stages = [x], []
        for v in np.asarray(controls, dtype=float):
            k1 = self.derivative(x, v)
            s2 = x + 0.5 * h * k1
            k2 = self.derivative(s2, v)
            s3 = x + 0.5 * h * k2
            k3 = self.derivative(s3, v)
            s4 = x + h * k3
            k4 = self.derivative(s4, v)
            stages.append([x, s2, s3, s4])
            x = x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            states.append(x)
        return Prediction(np.array(states), np.array(stages))

    # -- fast path ---------------------------------------------------------------------
    def propagate(self, x0, controls) -> Prediction:
        """x_{k+1} = F_k(x_k, v_k) by RK4 on floats, k = 0 … N−1. May raise OverflowError,
        ValueError or ZeroDivisionError on a diverging prediction (the solver catches them)."""
        f = self._rhs
        h = self.step_s
        hh = 0.5 * h
        h6 = h / 6.0
        x_h, x_v, x_a, x_t, x_q = np.asarray(x0, dtype=float)[:N_RIGID].tolist()
        flat = []  # per step: x_k, then the stage states s2, s3, s4 (20 floats)
        push = flat.extend
        for phi, w in np.asarray(controls, dtype=float).tolist():
            d1h, d1v, d1a, d1t, d1q = f(x_h, x_v, x_a, x_t, x_q, phi, w)
            s2 = (x_h + hh * d1h, x_v + hh * d1v, x_a + hh * d1a, x_t + hh * d1t,
                  x_q + hh * d1q)
            d2h, d2v, d2a, d2t, d2q = f(*s2, phi, w)
            s3 = (x_h + hh * d2h, x_v + hh * d2v, x_a + hh * d2a, x_t + hh * d2t,
                  x_q + hh * d2q)
            d3h, d3v, d3a, d3t, d3q = f(*s3, phi, w)
            s4 = (x_h + h * d3h, x_v + h * d3v, x_a + h * d3a, x_t + h * d3t, x_q + h * d3q)
            d4h, d4v, d4a, d4t, d4q = f(*s4, phi, w)
            push((x_h, x_v, x_a, x_t, x_q))
            push(s2)
            push(s3)
            push(s4)
            # x_{k+1} = x_k + Δt/6 (k1 + 2k2 + 2k3 + k4)
            x_h += h6 * (d1h + 2.0 * (d2h + d3h) + d4h)
            x_v += h6 * (d1v + 2.0 * (d2v + d3v) + d4v)
            x_a += h6 * (d1a + 2.0 * (d2a + d3a) + d4a)
            x_t += h6 * (d1t + 2.0 * (d2t + d3t) + d4t)
            x_q += h6 * (d1q + 2.0 * (d2q + d3q) + d4q)
        stages = np.array(flat).reshape(-1, 4, N_RIGID)
        states = np.empty((stages.shape[0] + 1, N_RIGID))
        states[:-1] = stages[:, 0]
        states[-1] = (x_h, x_v, x_a, x_t, x_q)
        return Prediction(states, stages)

    def horizon(self, x0, controls, jacobians: bool = True):
        """The compiled fast form of :meth:`propagate` and :meth:`discrete_jacobians` in one
        call: (states (N+1, 5), ∂F_k/∂x_k (N, 5, 5), ∂F_k/∂v_k (N, 5, 2)), the Jacobians None
        without ``jacobians``; None when the prediction goes non-finite (Jacobians that do
        are NaN). Needs numba and a model the kernels cover (``self._kernel`` not None)."""
        par, terms = self._kernel
        controls = np.ascontiguousarray(controls, dtype=float)
        n_steps = controls.shape[0]
        states = np.empty((n_steps + 1, N_RIGID))
        phi = np.empty((n_steps, N_RIGID, N_RIGID))
        gamma = np.empty((n_steps, N_RIGID, N_OUTER))
        x0 = np.ascontiguousarray(np.asarray(x0, dtype=float)[:N_RIGID])
        status = _horizon(x0, controls, par, terms, self.step_s, jacobians, states, phi, gamma)
        if status == 1:
            return None
        if status == 2:
            phi[:] = np.nan
        return (states, phi, gamma) if jacobians else (states, None, None)

    def discrete_jacobians(self, prediction: Prediction,
                           controls) -> tuple[np.ndarray, np.ndarray]:
        """∂F_k/∂x_k (N, 5, 5) and ∂F_k/∂v_k (N, 5, 2) of the RK4 step, chain rule through the
        stages (module docstring), from one batched jacobians call over all N × 4 stages."""
        h = self.step_s
        v = np.asarray(controls, dtype=float)
        if self._fast_jacobian is not None:  # the same numbers, rigid rows only
            ab = self._rigid_jacobian_blocks(prediction.stages, v[:, None, :])
        else:
            ab = self._jacobian_blocks(prediction.stages, v[:, None, :])  # (N, 4, 5, 7)
        n = N_RIGID
        # J1 = [A1 B1], J_{i+1} = c_i A_{i+1} J_i + [A_{i+1} B_{i+1}], c = Δt/2, Δt/2, Δt
        j1 = ab[:, 0]
        j2 = ab[:, 1] + (0.5 * h) * (ab[:, 1, :, :n] @ j1)
        j3 = ab[:, 2] + (0.5 * h) * (ab[:, 2, :, :n] @ j2)
        j4 = ab[:, 3] + h * (ab[:, 3, :, :n] @ j3)
        # [∂F/∂x ∂F/∂v] = [I 0] + Δt/6 (J1 + 2 J2 + 2 J3 + J4)
        total = (h / 6.0) * (j1 + 2.0 * (j2 + j3) + j4)
        total[:, range(n), range(n)] += 1.0
        return total[..., :n], total[..., n:]


class LinearModel:
    """x_{k+1} = A x_k + B u_k, Y = C x: the same interface as :class:`StabilisedModel`, for
    checks against closed forms (MPSP on a linear system is exact in one iteration)."""

    def __init__(self, a, b, c):
        self.a = np.asarray(a, dtype=float)
        self.b = np.asarray(b, dtype=float)
        self.output_matrix = np.asarray(c, dtype=float)
        self.n_states, self.n_inputs = self.b.shape

    def propagate(self, x0, controls) -> Prediction:
        x = np.asarray(x0, dtype=float)
        states = [x]
        for u in np.asarray(controls, dtype=float):
            x = self.a @ x + self.b @ u
            states.append(x)
        states = np.array(states)
        return Prediction(states, states[:-1, None, :])

    def discrete_jacobians(self, prediction: Prediction, controls):
        n = np.asarray(controls).shape[0]
        return (np.broadcast_to(self.a, (n,) + self.a.shape),
                np.broadcast_to(self.b, (n,) + self.b.shape))


# --------------------------------------------------------------------------- MPSP core


def _insertion_plan(n_steps: int, outputs) -> tuple[list, int]:
    """For each step k, the (first row, last row, C_i) of the outputs with n_i − 1 = k."""
    plan: list[list] = [[] for _ in range(n_steps)]
    row = 0
    for n_i, c_i in outputs:
        block = np.asarray(c_i, dtype=float)
        block = block.reshape(-1, block.shape[-1])
        if not 1 <= int(n_i) <= n_steps:
            raise ValueError(f"output point {n_i} is outside 1…{n_steps}")
        plan[int(n_i) - 1].append((row, row + block.shape[0], block))
        row += block.shape[0]
    return plan, row


def _backward(phi: np.ndarray, gamma: np.ndarray, plan: list, rows: int) -> np.ndarray:
    """The backward recursion of :func:`sensitivities` on a plan of :func:`_insertion_plan`:
    (N, P, m)."""
    n_steps, n, _ = phi.shape
    b0 = np.zeros((n_steps, rows, n))
    lam = b0[n_steps - 1]
    for k in range(n_steps - 1, -1, -1):
        lam = b0[k]
        if k < n_steps - 1:
            np.matmul(b0[k + 1], phi[k + 1], out=lam)  # B⁰_k = B⁰_{k+1} ∂F_{k+1}/∂x_{k+1}
        for first, last, block in plan[k]:
            lam[first:last] = block  # B⁰_{n_i−1} = ∂y_i/∂x_{n_i}
    return b0 @ gamma  # B_k = B⁰_k ∂F_k/∂v_k


def sensitivities(phi: np.ndarray, gamma: np.ndarray, outputs) -> np.ndarray:
    """∂y_i/∂v_k for outputs y_i = C_i x_{n_i}: shape (P, N, m), P = Σ rows of the C_i.

    ``outputs`` is a sequence of (n_i, C_i) with 1 ≤ n_i ≤ N and C_i of shape (p_i, n). The
    backward recursion of eqs. (12)–(13)/(19), every output at once: the rows of output i are
    set to C_i at k = n_i − 1 (B⁰_{n_i−1} = ∂y_i/∂x_{n_i}), carried back by
    B⁰_k = B⁰_{k+1} ∂F_{k+1}/∂x_{k+1}, and B_k = B⁰_k ∂F_k/∂v_k. The rows of an output are
    zero for the steps at and after its point (a control cannot act on the past).
    """
    plan, rows = _insertion_plan(phi.shape[0], outputs)
    return _backward(phi, gamma, plan, rows).transpose(1, 0, 2)


@dataclass(frozen=True)
class PathConstraint:
    """A scalar c_k = L·x_k + D·v_k + c0 kept within [lower, upper] at every step k = 0 … N−1.

    For the HFV: the elevator deflection of the inner loop, δe_k = w_k − K·(x_k − x_K)
    (L = −K, D = (0, 1), c0 = K·x_K, bounds ±30°), and the angle of attack (L = e_α).
    """

    name: str
    state_row: np.ndarray  # L, (n,)
    input_row: np.ndarray  # D, (m,)
    offset: float  # c0
    lower: float
    upper: float
    #: rows enter the static problem only at steps where the current plan's value is within
    #: this distance of a bound (constraint screening; inf: every step)
    screen: float = math.inf


@dataclass(frozen=True)
class StaticSolution:
    """Solution of the static optimisation (eqs. (28)–(32)) with bounds."""

    success: bool
    controls: np.ndarray  # flattened (N·m,)
    multipliers: np.ndarray  # λ of the output constraints, (P,)
    fixed: int  # control entries held at a bound
    path_active: int  # path constraints held at a bound
    condition: float  # scaled condition number of A_λ (first pass)
    message: str
    feasible: bool = True  # every bound met, output constraints met as posed
    relaxed: bool = False  # the output constraints had to be softened


def _filled(cls, fields: dict):
    """``cls(**fields)`` for a frozen dataclass given every field in order: the same object,
    its ``__dict__`` filled at once (the generated ``__init__`` sets each field through
    ``object.__setattr__``, ~0.3 µs a field; a solve builds a StaticSolution and an
    MpspResult). tests/test_mpsp.py checks the objects are the constructors'."""
    obj = object.__new__(cls)
    object.__setattr__(obj, "__dict__", fields)
    return obj


def _scaled_condition(a: np.ndarray) -> float:
    """Condition number of D⁻¹ A D⁻¹ with D = sqrt(diag A) (inf if A is not positive)."""
    diag = np.sqrt(np.abs(np.diagonal(a)))
    if not (np.all(np.isfinite(a)) and np.all(diag > 0.0)):
        return math.inf
    eig = np.linalg.eigvalsh(a / np.outer(diag, diag))
    return float(eig[-1] / eig[0]) if eig[0] > 0.0 else math.inf


def _active_set(g, residual, preferred, weights_inverse, lower, upper, path, softness,
                max_bound_passes, condition_limit) -> StaticSolution:
    """One active-set solve of :func:`static_update` (compiled when numba is there)."""
    if _numba is None:
        return _active_set_numpy(g, residual, preferred, weights_inverse, lower, upper, path,
                                 softness, max_bound_passes, condition_limit)
    n_z = preferred.size
    if path is not None:
        h_rows, h0, h_lo, h_hi = (np.ascontiguousarray(a, dtype=float) for a in path)
    else:
        h_rows, h0, h_lo, h_hi = np.zeros((0, n_z)), _EMPTY, _EMPTY, _EMPTY
    soft = softness is not None
    status, z, lam, fixed, n_path, condition, cond, notes = _active_set_kernel(
        np.ascontiguousarray(g, dtype=float), np.ascontiguousarray(residual, dtype=float),
        np.ascontiguousarray(preferred, dtype=float),
        np.ascontiguousarray(weights_inverse, dtype=float),
        np.ascontiguousarray(lower, dtype=float), np.ascontiguousarray(upper, dtype=float),
        h_rows, h0, h_lo, h_hi,
        np.ascontiguousarray(softness, dtype=float) if soft else _EMPTY, soft,
        int(max_bound_passes), float(condition_limit))
    return _static_solution(status, z, lam, fixed, n_path, condition, cond, notes,
                            max_bound_passes)


def _static_solution(status, z, lam, fixed, n_path, condition, cond, notes,
                     max_bound_passes) -> StaticSolution:
    """The :class:`StaticSolution` of :func:`_active_set_kernel`'s codes."""
    if status:
        message = {1: f"A_λ is singular (scaled condition {cond:.3g})", 2: "A_λ is singular",
                   3: "non-finite control update"}[status]
        return StaticSolution(False, z, lam, 0, 0, condition, message, feasible=False)
    messages = []
    if notes & 1:
        messages.append("regularised λ")
    if notes & 2:
        messages.append(f"bounds still violated after {max_bound_passes} re-solves; clipped")
    # StaticSolution(True, z, lam, fixed, n_path, condition, message, feasible=...), _filled
    return _filled(StaticSolution, {
        "success": True, "controls": z, "multipliers": lam, "fixed": fixed,
        "path_active": n_path, "condition": condition,
        "message": "; ".join(messages) if messages else "ok", "feasible": not messages,
        "relaxed": False})


_EMPTY = np.zeros(0)
_EMPTY.setflags(write=False)


def _active_set_numpy(g, residual, preferred, weights_inverse, lower, upper, path, softness,
                      max_bound_passes, condition_limit) -> StaticSolution:
    """The clear form of :func:`_active_set` (numpy)."""
    n_z = preferred.size
    n_out = g.shape[0]
    free = np.ones(n_z, dtype=bool)
    base = preferred.astype(float).copy()
    if path is not None:
        h_rows, h0, h_lo, h_hi = path
        active = np.zeros(h_rows.shape[0], dtype=bool)
        targets = np.zeros(h_rows.shape[0])
    condition = math.nan
    notes: list[str] = []
    z = np.clip(base, lower, upper)
    lam = np.zeros(n_out)
    for attempt in range(max_bound_passes + 1):
        if path is not None and active.any():
            rows = np.vstack([g, h_rows[active]])
            rhs = np.concatenate([residual, targets[active] - h0[active]])
        else:
            rows, rhs = g, residual
        winv = np.where(free, weights_inverse, 0.0)
        a_lam = (rows * winv) @ rows.T  # A_λ = Σ B_k R⁻¹ B_kᵀ
        if softness is not None:
            a_lam[np.arange(n_out), np.arange(n_out)] += softness  # + Σ (soft outputs)
        b_lam = rows @ base  # b_λ = Σ B_k v̄_k
        cond = _scaled_condition(a_lam)
        if attempt == 0:
            condition = cond
            if not cond <= condition_limit:
                return StaticSolution(False, z, lam, 0, 0, condition,
                                      f"A_λ is singular (scaled condition {cond:.3g})",
                                      feasible=False)
        if cond > condition_limit:
            # the bounds took away the authority some constraints need (dependent rows):
            # a ridge of 1e-9 of the mean diagonal keeps λ finite (a least-squares λ)
            ridge = 1e-9 * float(np.mean(np.abs(np.diagonal(a_lam)))) + 1e-300
            a_lam[np.diag_indices_from(a_lam)] += ridge
            if "regularised λ" not in notes:
                notes.append("regularised λ")
        try:
            mult = np.linalg.solve(a_lam, rhs - b_lam)  # λ = A_λ⁻¹ (dY − b_λ)
        except np.linalg.LinAlgError:
            return StaticSolution(False, z, lam, 0, 0, condition, "A_λ is singular",
                                  feasible=False)
        z_new = base + winv * (rows.T @ mult)  # v_k = v̄_k + R⁻¹ B_kᵀ λ
        if not np.all(np.isfinite(z_new)):
            return StaticSolution(False, z, lam, 0, 0, condition, "non-finite control update",
                                  feasible=False)
        lam = mult[:n_out]
        z = np.clip(z_new, lower, upper)
        box_out = (z_new < lower) | (z_new > upper)
        if path is not None:
            c = h_rows @ z_new + h0
            path_out = ((c < h_lo - 1e-9) | (c > h_hi + 1e-9)) & ~active
        else:
            path_out = np.zeros(0, dtype=bool)
        if not box_out.any() and not path_out.any():
            break
        if attempt == max_bound_passes:
            notes.append(f"bounds still violated after {max_bound_passes} re-solves; clipped")
            break
        base[box_out] = z[box_out]
        free &= ~box_out
        if path_out.any():
            targets[path_out] = np.clip(c[path_out], h_lo[path_out], h_hi[path_out])
            active |= path_out
    n_path = int(active.sum()) if path is not None else 0
    return StaticSolution(True, z, lam, int(n_z - free.sum()), n_path, condition,
                          "; ".join(notes) if notes else "ok", feasible=not notes)


def static_update(g: np.ndarray, residual: np.ndarray, preferred: np.ndarray,
                  weights_inverse: np.ndarray, lower: np.ndarray, upper: np.ndarray, *,
                  path: tuple | None = None, softness: np.ndarray | None = None,
                  relaxation: np.ndarray | None = None, max_bound_passes: int = 4,
                  condition_limit: float = 1e12) -> StaticSolution:
    """min ½ (z − z̄)ᵀ W (z − z̄) s.t. G z = r, lower ≤ z ≤ upper and the path bounds.

    ``g`` (P, n_z), ``residual`` r (P,), ``preferred`` z̄, ``weights_inverse`` diag(W)⁻¹, box
    bounds (n_z,). ``path`` = (H (K, n_z), h0 (K,), lo (K,), hi (K,)): linearised path values
    c = H z + h0 to keep within [lo, hi]. ``softness`` σ² (P,) relaxes the output constraints
    (added to the diagonal of A_λ; None: hard, the paper).

    The first pass is eq. (32): A_λ = G W⁻¹ Gᵀ, b_λ = G z̄, λ = A_λ⁻¹ (r − b_λ),
    z = z̄ + W⁻¹ Gᵀ λ. Then, up to ``max_bound_passes`` times: control entries outside their
    box are fixed at the bound (removed from W⁻¹, their value put in z̄), violated path rows
    are added to the equality constraints at their bound, and the problem is solved again.
    A singular A_λ on the first pass is a failure. When the bounds make the output constraints
    unattainable (a singular A_λ on a later pass, or bounds still violated), the problem is
    solved again with the output constraints softened by ``relaxation`` σ² (P,): the weighted
    least-squares compromise ½ Σ e_iᵀ Σ⁻¹ e_i + ½ (z − z̄)ᵀ W (z − z̄) within the bounds.
    """
    hard = _active_set(g, residual, preferred, weights_inverse, lower, upper, path, softness,
                       max_bound_passes, condition_limit)
    if not hard.success or hard.feasible or relaxation is None:
        return hard
    sigma2 = relaxation if softness is None else np.maximum(softness, relaxation)
    soft = _active_set(g, residual, preferred, weights_inverse, lower, upper, path, sigma2,
                       max_bound_passes, condition_limit)
    if not soft.success:
        return hard
    return dataclasses.replace(soft, relaxed=True, condition=hard.condition,
                               message=("output constraints relaxed (bounds)"
                                        + ("" if soft.message == "ok" else
                                           f"; {soft.message}")))


@dataclass(frozen=True)
class MpspResult:
    """Outcome of one MPSP solve. ``success`` False means do not trust the plan: ``controls``
    is then the warm-start guess (a fallback), ``predicted_states`` and ``output_error`` NaN.

    controls (N, m): for the HFV [Φ, w] per step (w the elevator feed-forward of the inner
    loop, rad); predicted_states (N+1, n): the prediction of the returned controls from x_0,
    nonlinear, or first-order when ``linearised`` (no verifying propagation); output_error
    (M, p): Y* − Y at the control points (ft, ft/s) of that prediction.
    """

    success: bool
    controls: np.ndarray
    predicted_states: np.ndarray
    iterations: int
    output_error: np.ndarray
    message: str
    converged: bool = False
    multipliers: np.ndarray = field(default_factory=lambda: np.zeros(0))
    fixed_at_bounds: int = 0
    path_active: int = 0
    relaxed: bool = False  # the bounds made the output constraints soft on the last update
    condition: float = math.nan
    linearised: bool = False  # predicted_states is the first-order prediction (no verify)

    @property
    def first_control(self) -> np.ndarray:
        """The control of the current step."""
        return self.controls[0]


class _Layout(NamedTuple):
    """Everything of a problem that depends on its structure only (not on the model): cached."""

    winv: np.ndarray  # diag(R)⁻¹ tiled over the horizon, (N·m,)
    lower: np.ndarray  # box bounds tiled, (N·m,)
    upper: np.ndarray
    outputs: tuple  # (n_i, C) of the control points
    plan: list  # insertion plan of the control points alone (backward recursion)
    rows: int
    path_l: np.ndarray  # (J, n)
    path_d: np.ndarray  # (J, m)
    path_c0: np.ndarray  # (J,)
    path_lo: np.ndarray  # (J,)
    path_hi: np.ndarray
    path_screen: np.ndarray
    lo_all: np.ndarray  # path bounds and screens tiled over the steps, (N·J,)
    hi_all: np.ndarray
    screen_all: np.ndarray
    row_step: np.ndarray  # the control points' rows for the compiled backward recursion:
    row_vec: np.ndarray  # insertion step n_i − 1 (rows,), B⁰ there (rows, n)


@functools.lru_cache(maxsize=64)
def _layout(n_steps: int, m: int, points: tuple, c_rows: tuple, weights: tuple,
            lower: tuple, upper: tuple, paths: tuple) -> _Layout:
    c = np.array(c_rows, dtype=float)
    n = c.shape[1]
    outputs = tuple((k, c) for k in points)
    plan, rows = _insertion_plan(n_steps, outputs)
    arrays = [np.tile(1.0 / np.array(weights), n_steps), np.tile(np.array(lower), n_steps),
              np.tile(np.array(upper), n_steps)]
    columns = list(zip(*paths, strict=True)) if paths else [()] * 6
    arrays += [np.array(columns[0], dtype=float).reshape(len(paths), n),
               np.array(columns[1], dtype=float).reshape(len(paths), m)]
    arrays += [np.array(col, dtype=float) for col in columns[2:]]
    for a in arrays:
        a.setflags(write=False)  # shared by every solve of this structure
    winv, lo, hi, path_l, path_d, c0, p_lo, p_hi, screen = arrays
    tiled = [np.tile(a, n_steps) for a in (p_lo, p_hi, screen)]
    for a in tiled:
        a.setflags(write=False)
    row_step = np.array([k - 1 for k in points for _ in range(c.shape[0])],
                        dtype=np.int64).reshape(-1)
    row_vec = np.concatenate([c] * len(points)).reshape(-1, n)
    for a in (row_step, row_vec):
        a.setflags(write=False)
    return _Layout(winv, lo, hi, outputs, plan, rows, path_l, path_d, c0, p_lo, p_hi, screen,
                   *tiled, row_step, row_vec)


def linear_prediction(phi: np.ndarray, gamma: np.ndarray, states: np.ndarray,
                      delta: np.ndarray) -> np.ndarray:
    """States after a control change ``delta`` (N, m) to first order:
    x_k + dx_k with dx_0 = 0, dx_{k+1} = ∂F_k/∂x_k dx_k + ∂F_k/∂v_k dv_k (eq. (9))."""
    dx = np.zeros(states.shape)
    push = (gamma @ delta[:, :, None])[:, :, 0]  # ∂F_k/∂v_k dv_k, (N, n)
    for k in range(phi.shape[0]):
        np.add(phi[k] @ dx[k], push[k], out=dx[k + 1])
    return states + dx


def _static_step(lay: _Layout, phi, gamma, states, controls, z0, error, near, n_paths,
                 pref, sigma2, relax2, max_bound_passes, condition_limit):
    """Sensitivities (control points + the path rows ``near``) and the static update; returns
    (solution, first-order states of the new plan)."""
    n_steps, m = controls.shape
    n_out = error.size
    plan, rows = lay.plan, lay.rows
    if _numba is not None:
        # the compiled backward recursion: rows (step of insertion, B⁰ there)
        row_step, row_vec = lay.row_step, lay.row_vec
        if near.size:
            deep = near[near >= n_paths]
            row_step = np.concatenate([row_step, deep // n_paths - 1])
            row_vec = np.concatenate([row_vec, lay.path_l[deep % n_paths]])
        phi = np.ascontiguousarray(phi, dtype=float)
        gamma = np.ascontiguousarray(gamma, dtype=float)
        rows = row_step.size
        sens = np.empty((rows, n_steps * m))
        _backward_rows(phi, gamma, row_step, row_vec, sens)
    else:
        if near.size:
            extra = tuple((int(i) // n_paths, lay.path_l[int(i) % n_paths][None, :])
                          for i in near if i >= n_paths)
            plan, rows = _insertion_plan(n_steps, lay.outputs + extra)
        # B_k^i for every control point (and path row): the backward recursion
        sens = _backward(phi, gamma, plan, rows).transpose(1, 0, 2).reshape(rows, n_steps * m)
    g = sens[:n_out]
    # linearised output constraints (eqs. (13), (27)): G v = dY + G v⁰
    residual = error.ravel() + g @ z0
    path_rows = None
    if near.size and _numba is not None:
        j_idx = near % n_paths
        h_rows, h0 = _path_rows_kernel(near, n_paths, lay.path_l, lay.path_d, lay.path_c0,
                                       states, np.ascontiguousarray(controls), sens, n_out,
                                       np.ascontiguousarray(z0))
        path_rows = (h_rows, h0, lay.path_lo[j_idx], lay.path_hi[j_idx])
    elif near.size:
        # c ≈ H v + h0 about the plan: H = D_j at v_k, plus L_j ∂x_k/∂v (k ≥ 1)
        k_idx, j_idx = np.divmod(near, n_paths)
        h_rows = np.zeros((near.size, n_steps * m))
        for r, (k, j) in enumerate(zip(k_idx.tolist(), j_idx.tolist(), strict=True)):
            h_rows[r, k * m:(k + 1) * m] = lay.path_d[j]
        h_rows[near >= n_paths] += sens[n_out:]
        c_now = (states[k_idx] * lay.path_l[j_idx]).sum(axis=1) \
            + (controls[k_idx] * lay.path_d[j_idx]).sum(axis=1) + lay.path_c0[j_idx]
        path_rows = (h_rows, c_now - h_rows @ z0, lay.path_lo[j_idx], lay.path_hi[j_idx])
    solution = static_update(g, residual, pref, lay.winv, lay.lower, lay.upper,
                             path=path_rows, softness=sigma2, relaxation=relax2,
                             max_bound_passes=max_bound_passes,
                             condition_limit=condition_limit)
    lin_states = None
    if solution.success:
        delta = solution.controls.reshape(n_steps, m) - controls
        if _numba is not None:
            lin_states = np.empty(states.shape)
            _linear_prediction_kernel(phi, gamma, states, delta, lin_states)
        else:
            lin_states = linear_prediction(phi, gamma, states, delta)
    return solution, lin_states


def solve_mpsp(model: Any, x0, guess, targets, control_points, weights, *,
               preferred=None, lower=None, upper=None, paths=(), max_iterations: int = 1,
               tolerance=None, softness=None, relaxation=None, verify: bool = True,
               max_bound_passes: int = 4, condition_limit: float = 1e12) -> MpspResult:
    """MPSP iterations on ``model`` from the control guess (N, m) towards the output targets
    (M, p) at ``control_points`` (M,) (1 ≤ n_1 < … < n_M ≤ N).

    ``model`` provides ``propagate(x0, controls) -> Prediction``,
    ``discrete_jacobians(prediction, controls) -> (∂F/∂x (N,n,n), ∂F/∂u (N,n,m))`` and
    ``output_matrix`` (p, n). ``weights`` R (m,) (diagonal, the same every step);
    ``preferred`` v̄ (N, m) or (m,) (None: zero, the paper's minimum-energy cost); ``lower``,
    ``upper`` (m,) box bounds on the controls; ``paths`` :class:`PathConstraint` s;
    ``softness`` σ (p,) of soft output constraints (None: hard); ``relaxation`` σ (p,) used
    only when the bounds make the hard constraints unattainable (see :func:`static_update`).

    Each iteration propagates the current plan, stops if every |Y* − Y| ≤ ``tolerance`` (p,)
    (converged), else linearises, solves the static problem and takes the new plan; at most
    ``max_iterations`` updates. ``verify`` propagates the final plan once more (nonlinear
    ``predicted_states`` and ``output_error``); without it they are the first-order prediction
    of the last update (:func:`linear_prediction`), and a solve of one iteration costs one
    propagation. Never raises on a numerical failure: returns ``success=False``.
    """
    guess = np.asarray(guess, dtype=float)
    n_steps, m = guess.shape
    targets = np.asarray(targets, dtype=float)
    points = np.asarray(control_points, dtype=int)
    c = np.asarray(model.output_matrix, dtype=float)
    p, n = c.shape
    nan_states = np.full((n_steps + 1, n), np.nan)
    nan_error = np.full(targets.shape, np.nan)

    def failure(message: str, controls=guess, iterations=0) -> MpspResult:
        return MpspResult(False, np.array(controls, dtype=float), nan_states, iterations,
                          nan_error, message)

    if points.ndim != 1 or points.size == 0 or np.any(np.diff(points) <= 0) \
            or points[0] < 1 or points[-1] > n_steps:
        return failure(f"control points {points.tolist()} must increase within 1…{n_steps}")
    if targets.shape != (points.size, p):
        return failure(f"targets must have shape {(points.size, p)}, got {targets.shape}")
    x0 = np.asarray(x0, dtype=float)
    if not (np.all(np.isfinite(x0)) and np.all(np.isfinite(targets))
            and np.all(np.isfinite(guess))):
        return failure("non-finite initial state, target or guess")
    def per_input(values, default: float) -> tuple:
        if values is None:
            return (default,) * m
        flat = tuple(float(v) for v in np.ravel(values))
        return flat * m if len(flat) == 1 else flat

    weights, lower, upper = per_input(weights, 1.0), per_input(lower, -math.inf), \
        per_input(upper, math.inf)
    if len(weights) != m or len(lower) != m or len(upper) != m:
        return failure(f"weights and bounds need {m} values")
    if not all(w > 0.0 for w in weights):
        return failure("control weights R must be positive")
    posed = _pose(n_steps, m, points, c, weights, lower, upper, paths, tolerance, softness,
                  relaxation, max_bound_passes, condition_limit)
    return _iterate(model, posed, x0, guess, targets, _preferred_vector(preferred, n_steps, m),
                    max_iterations, verify)


class _Posed(NamedTuple):
    """What :func:`solve_mpsp` derives from a problem's structure and settings (not from its
    instance: state, guess, targets, model): :class:`Mpsp` keeps it between solves."""

    lay: _Layout
    points: np.ndarray  # control points (M,)
    c: np.ndarray  # output matrix (p, n)
    tol: np.ndarray  # (p,)
    sigma2: np.ndarray | None  # σ² of soft outputs, (M·p,)
    relax2: np.ndarray | None  # σ² of the relaxation, (M·p,)
    n_paths: int
    max_bound_passes: int
    condition_limit: float


def _pose(n_steps: int, m: int, points: np.ndarray, c: np.ndarray, weights: tuple,
          lower: tuple, upper: tuple, paths, tolerance, softness, relaxation,
          max_bound_passes: int, condition_limit: float) -> _Posed:
    """The structure of a problem (``weights``, ``lower``, ``upper`` tuples of m floats)."""
    p = c.shape[0]
    paths = tuple(paths)
    lay = _layout(n_steps, m, tuple(points.tolist()), tuple(map(tuple, c.tolist())), weights,
                  lower, upper, tuple((tuple(np.asarray(q.state_row, dtype=float).tolist()),
                                       tuple(np.asarray(q.input_row, dtype=float).tolist()),
                                       float(q.offset), float(q.lower), float(q.upper),
                                       float(q.screen))
                                      for q in paths))
    tol = np.full(p, np.inf) if tolerance is None else np.asarray(tolerance, float)

    def variances(sigma):
        if sigma is None:
            return None
        return np.tile(np.asarray(sigma, dtype=float) ** 2 * np.ones(p), points.size)

    return _Posed(lay, points, c, tol, variances(softness), variances(relaxation), len(paths),
                  max_bound_passes, condition_limit)


def _preferred_vector(preferred, n_steps: int, m: int) -> np.ndarray:
    """v̄ flattened over the horizon (N·m,): zero for None, tiled for (m,)."""
    if preferred is None:
        return np.zeros(n_steps * m)
    pref = np.asarray(preferred, dtype=float)
    return np.tile(pref, n_steps) if pref.shape == (m,) else pref.reshape(n_steps * m)


def _numpy_update(posed: _Posed, model, prediction, states, controls, error, pref):
    """One MPSP update after the propagation, the clear form: discrete Jacobians, screening
    of the path rows, :func:`_static_step`, and the re-screen of the steps the update pushes
    over a bound. Returns (solution, first-order states of the new plan), (None, None) for
    non-finite Jacobians."""
    lay, _, _, _, sigma2, relax2, n_paths, max_bound_passes, condition_limit = posed
    n_steps, m = controls.shape
    with np.errstate(all="ignore"):
        phi, gamma = model.discrete_jacobians(prediction, controls)
        if not (np.all(np.isfinite(phi)) and np.all(np.isfinite(gamma))):
            return None, None
        z0 = controls.ravel()
        near = np.zeros(0, dtype=int)
        if n_paths:
            # path values of the current plan, c_kj = L_j x_k + D_j v_k + c0_j, rows (k, j).
            # Screening: only steps near a bound enter the problem; a step the update
            # pushes over a bound is added and the problem solved again (below)
            c_now = (states[:-1] @ lay.path_l.T + controls @ lay.path_d.T
                     + lay.path_c0).ravel()
            near = np.flatnonzero((c_now - lay.lo_all < lay.screen_all)
                                  | (lay.hi_all - c_now < lay.screen_all))
        lin_states = None
        for _screen_pass in range(3):
            solution, lin_states = _static_step(
                lay, phi, gamma, states, controls, z0, error, near, n_paths, pref,
                sigma2, relax2, max_bound_passes, condition_limit)
            if not (solution.success and n_paths):
                break
            # linearised path values of the new plan at every step
            new_controls = solution.controls.reshape(n_steps, m)
            c_lin = (lin_states[:-1] @ lay.path_l.T + new_controls @ lay.path_d.T
                     + lay.path_c0).ravel()
            over = (c_lin < lay.lo_all - 1e-6) | (c_lin > lay.hi_all + 1e-6)
            over[near] = False
            if not over.any():
                break
            near = np.union1d(near, np.flatnonzero(over))
    return solution, lin_states


def _compiled_update(posed: _Posed, phi, gamma, states, controls, error, pref):
    """:func:`_numpy_update` in one compiled call (:func:`_update_kernel`), same decisions;
    the Jacobians come from :meth:`StabilisedModel.horizon`."""
    lay, _, _, _, sigma2, relax2, n_paths, max_bound_passes, condition_limit = posed
    (status, z, lam, fixed, n_active, condition, cond, notes, relaxed, soft_notes,
     lin) = _update_kernel(
        phi, gamma, states, np.ascontiguousarray(controls, dtype=float),
        np.ascontiguousarray(error, dtype=float).reshape(-1), lay.row_step, lay.row_vec,
        lay.path_l, lay.path_d, lay.path_c0, lay.path_lo, lay.path_hi, lay.lo_all,
        lay.hi_all, lay.screen_all, np.ascontiguousarray(pref, dtype=float), lay.winv,
        lay.lower, lay.upper, sigma2 if sigma2 is not None else _EMPTY, sigma2 is not None,
        relax2 if relax2 is not None else _EMPTY, relax2 is not None, int(max_bound_passes),
        float(condition_limit))
    if status:
        return _static_solution(status, z, lam, fixed, n_active, condition, cond, notes,
                                max_bound_passes), None
    if relaxed:
        soft = _static_solution(0, z, lam, fixed, n_active, condition, cond, soft_notes,
                                max_bound_passes)
        solution = dataclasses.replace(soft, relaxed=True,
                                       message=("output constraints relaxed (bounds)"
                                                + ("" if soft.message == "ok" else
                                                   f"; {soft.message}")))
    else:
        solution = _static_solution(0, z, lam, fixed, n_active, condition, cond, notes,
                                    max_bound_passes)
    return solution, lin


#: ndarray.sum / .all / .min without their Python wrappers (numpy/_core/_methods.py): the
#: same reductions, ~1 µs less a call on the arrays of a solve
_sum, _all, _min = np.add.reduce, np.logical_and.reduce, np.minimum.reduce


def _iterate(model: Any, posed: _Posed, x0: np.ndarray, guess: np.ndarray,
             targets: np.ndarray, pref: np.ndarray, max_iterations: int,
             verify: bool) -> MpspResult:
    """The MPSP iterations of :func:`solve_mpsp` on a posed problem and checked inputs."""
    lay, points, c, tol, sigma2, relax2, n_paths, max_bound_passes, condition_limit = posed
    n_steps, m = guess.shape

    def failure(message: str, controls=guess, iterations=0) -> MpspResult:
        return MpspResult(False, np.array(controls, dtype=float),
                          np.full((n_steps + 1, c.shape[1]), np.nan), iterations,
                          np.full(targets.shape, np.nan), message)

    # the compiled fast form: propagation and discrete Jacobians in one call
    fast = getattr(model, "_kernel", None) is not None

    def predict(controls):
        """(states, ∂F/∂x, ∂F/∂v) (the Jacobians None on the numpy path), or None and why."""
        if fast:
            out = model.horizon(x0, controls)
            return (out, "") if out is not None else (None, "prediction is not finite")
        try:
            with np.errstate(all="ignore"):
                pred = model.propagate(x0, controls)
        except (OverflowError, ValueError, ZeroDivisionError, FloatingPointError) as exc:
            return None, f"prediction failed: {exc}"
        if not np.all(np.isfinite(pred.states)):
            return None, "prediction is not finite"
        return (pred.states, pred, None), ""

    controls = guess.copy()
    solution = None
    iterations = 0
    states = None
    linearised = False
    while True:
        pred, why = predict(controls)
        if pred is None:
            return failure(why, guess, iterations)
        states = pred[0]
        error = targets - states.take(points, 0) @ c.T  # (take: states[points], a row copy)
        if (iterations and _all(np.abs(error) <= tol, None)) or iterations >= max_iterations:
            break
        if fast:  # the kernel checked the Jacobians (NaN if not finite)
            if math.isnan(pred[1][0, 0, 0]):
                return failure("non-finite Jacobians", controls, iterations)
            solution, lin_states = _compiled_update(posed, pred[1], pred[2], states, controls,
                                                    error, pref)
        else:
            solution, lin_states = _numpy_update(posed, model, pred[1], states, controls,
                                                 error, pref)
            if solution is None:
                return failure("non-finite Jacobians", controls, iterations)
        if not solution.success:
            return failure(solution.message, controls, iterations)
        new_controls = solution.controls.reshape(n_steps, m)
        iterations += 1
        if iterations >= max_iterations and not verify:
            states = lin_states
            controls = new_controls
            error = targets - states.take(points, 0) @ c.T
            linearised = True
            break
        controls = new_controls
    converged = bool(_all(np.abs(error) <= tol, None))
    message = "converged" if converged else f"{iterations} iteration(s), not converged"
    if linearised:
        message += " (linearised prediction)"
    if solution is not None and solution.message != "ok":
        message += f"; {solution.message}"
    # MpspResult(success=True, ...), every field given in order (_filled)
    return _filled(MpspResult, {
        "success": True, "controls": controls, "predicted_states": states,
        "iterations": iterations, "output_error": error, "message": message,
        "converged": converged,
        "multipliers": solution.multipliers if solution is not None else np.zeros(0),
        "fixed_at_bounds": solution.fixed if solution is not None else 0,
        "path_active": solution.path_active if solution is not None else 0,
        "relaxed": solution.relaxed if solution is not None else False,
        "condition": solution.condition if solution is not None else math.nan,
        "linearised": linearised})


# --------------------------------------------------------------------------- compiled fast form
#
# The same equations as the float propagation (:func:`_scalar_rhs`), the rigid-row Jacobian
# (:meth:`StabilisedModel._rigid_jacobian_blocks`, plus the increments' partials as
# hil.dynamics.jacobians adds them), the RK4 chain rule (:meth:`StabilisedModel.
# discrete_jacobians`), the backward recursion (:func:`_backward`) and the first-order
# prediction (:func:`linear_prediction`), compiled by numba over the whole horizon: one call
# per solve instead of some hundred numpy calls on 5-element arrays. Summation orders differ
# from numpy's matmul, so the results agree to rounding (tests/test_mpsp.py: rtol 1e-10), not
# bit for bit. Without numba the numpy forms above run.

try:  # numba is a dependency (pyproject.toml); the numpy forms remain if it cannot load
    import numba as _numba
except ImportError:  # pragma: no cover
    _numba = None

#: The term codes of an augmented twin model's increments (onboard.twin.VOCABULARY names the
#: kernel evaluates); an increment with any other term runs the numpy/float forms.
_TERM_CODES = {"one": 0, "alpha": 1, "alpha2": 2, "alpha3": 3, "de": 4, "de2": 5, "de3": 6,
               "alpha_de": 7, "qhat": 8, "mach": 9, "qbar": 10}
_N_PAR = 51


#: The slots of the 12 aerodynamic coefficients in :func:`kernel_parameters`' par, and the
#: coefficients of an AeroCoefficients in declaration order (its ``as_array`` without the
#: field introspection)
_PAR_AERO = slice(7, 19)
_AERO_VALUES = operator.attrgetter(*AeroCoefficients.names())


def kernel_with_aero(kernel: tuple[np.ndarray, np.ndarray], aero: AeroCoefficients
                     ) -> tuple[np.ndarray, np.ndarray]:
    """``kernel`` (a :func:`kernel_parameters` result) with the coefficients ``aero`` in
    place of its own: :func:`kernel_parameters` of the same vehicle with ``aero``, bit for bit
    (tested), when only the coefficients changed (the twin's estimate at every control
    update: a new coefficient set, the same mass, geometry, atmosphere and thrust)."""
    par, terms = kernel
    par = par.copy()
    par[_PAR_AERO] = _AERO_VALUES(aero)
    return par, terms


def kernel_parameters(vehicle: VehicleParameters, loop: InnerLoop, effectiveness: float,
                      increment=None) -> tuple[np.ndarray, np.ndarray] | None:
    """The numbers of the prediction model as the kernels read them: (par (51,), terms (T, 3)
    rows [channel, term code, coefficient]); None when ``increment`` has a term the kernels do
    not know. par: h0, g, 1/hs, 1/m, 1/Iyy, c̄, z_T, the 12 aerodynamic coefficients, β1…β8,
    ρ_e, ρ_e K (5), ρ_e K·x_K, ½ρ0 S, ρ0, hs, m, Iyy, S, K (5), and the increment's
    c̄/2, 1/a, ½ρ0/1000, h0, 1/hs, hs (published geometry and atmosphere)."""
    atm, geo, mp = vehicle.atmosphere, vehicle.geometry, vehicle.mass
    eff = float(effectiveness)
    gain = [float(k) for k in loop.gain]
    par = [float(atm.h0), float(atm.gravity), 1.0 / float(atm.hs), 1.0 / float(mp.mass),
           1.0 / float(mp.pitch_inertia), float(geo.mean_chord), float(geo.thrust_moment_arm)]
    par += [float(v) for v in vehicle.aero.as_array().tolist()]
    par += [float(v) for v in vehicle.thrust.beta]
    par += [eff] + [eff * k for k in gain]
    par.append(sum(eff * k * float(r) for k, r in zip(gain, loop.reference, strict=True)))
    par += [0.5 * float(atm.rho0) * float(geo.reference_area), float(atm.rho0), float(atm.hs),
            float(mp.mass), float(mp.pitch_inertia), float(geo.reference_area)] + gain
    terms = np.zeros((0, 3))
    if increment is None:
        par += [0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    else:
        try:
            rows = [(float(i), float(_TERM_CODES[t.name]), float(v))
                    for i, t, v in increment.terms]
            par += [float(increment.half_chord), 1.0 / float(increment.sound_speed),
                    float(increment.half_rho0), float(increment.h0), 1.0 / float(increment.hs),
                    float(increment.hs)]
        except (AttributeError, KeyError, TypeError, ValueError):
            return None
        terms = np.array(rows, dtype=float).reshape(-1, 3)
    return np.array(par), terms


if _numba is not None:
    _jit = _numba.njit(cache=True, error_model="numpy", nogil=True)

    @_jit
    def _increment_values(h, v, alpha, q, de, par, terms):
        """(ΔC_L, ΔC_D, ΔC_M) of the increment's terms (onboard.twin.ModelIncrement.scalar)."""
        out = np.zeros(3)
        for r in range(terms.shape[0]):
            code = int(terms[r, 1])
            if code == 0:
                col = 1.0
            elif code == 1:
                col = alpha
            elif code == 2:
                col = alpha * alpha
            elif code == 3:
                col = alpha * alpha * alpha
            elif code == 4:
                col = de
            elif code == 5:
                col = de * de
            elif code == 6:
                col = de * de * de
            elif code == 7:
                col = alpha * de
            elif code == 8:
                col = q * par[45] / v  # q̂ = Q c̄/(2V)
            elif code == 9:
                col = v * par[46]  # Mach = V/a
            else:
                col = par[47] * math.exp((par[48] - h) * par[49]) * v * v  # q̄/1000 psf
            out[int(terms[r, 0])] += terms[r, 2] * col
        return out

    @_jit
    def _closed_loop_rhs(x, phi, w, par, terms, out):
        """f_cl(x, [Φ, w]) into ``out`` (5,): :func:`_scalar_rhs`'s equations and order."""
        h, v, alpha, theta, q = x[0], x[1], x[2], x[3], x[4]
        # inner loop: δe = ρ_e (w − K·(x − x_K))
        de = par[27] * w + par[33] - (par[28] * h + par[29] * v + par[30] * alpha
                                      + par[31] * theta + par[32] * q)
        # q̄S = ½ ρ0 e^{−(h−h0)/hs} V² S
        qs = par[34] * math.exp((par[0] - h) * par[2]) * v * v
        a2 = alpha * alpha
        lift = qs * (par[7] * alpha + par[8] * de + par[9])
        drag = qs * (par[10] * a2 + par[11] * alpha + par[12] * de * de + par[13] * de
                     + par[14])
        thrust = ((par[19] * phi + par[20]) * a2 * alpha + (par[21] * phi + par[22]) * a2
                  + (par[23] * phi + par[24]) * alpha + (par[25] * phi + par[26]))
        moment = par[6] * thrust + qs * par[5] * (par[15] * a2 + par[16] * alpha + par[17]
                                                  + par[18] * de)
        if terms.shape[0]:
            inc = _increment_values(h, v, alpha, q, de, par, terms)
            lift += qs * inc[0]
            drag += qs * inc[1]
            moment += qs * par[5] * inc[2]
        gamma = theta - alpha
        sg = math.sin(gamma)
        # ḣ = V sin γ;  V̇ = (T cos α − D)/m − g sin γ;  α̇ = −(T sin α + L)/(mV) + Q + g cos γ/V
        # θ̇ = Q;  Q̇ = M/Iyy
        out[0] = v * sg
        out[1] = (thrust * math.cos(alpha) - drag) * par[3] - par[1] * sg
        out[2] = q - ((thrust * math.sin(alpha) + lift) * par[3] - par[1] * math.cos(gamma)) / v
        out[3] = q
        out[4] = moment * par[4]

    @_jit
    def _closed_loop_jacobian(x, phi, w, par, terms, ab, dcx, dcu):
        """[∂f_cl/∂x  ∂f_cl/∂v] (5, 7) into ``ab``: the expressions of
        :meth:`StabilisedModel._rigid_jacobian_blocks`, with the increments' partials entering
        as in hil.dynamics.jacobians (q̄S ∂ΔC_L, q̄S ∂ΔC_D, q̄Sc̄ ∂ΔC_M)."""
        h, vel, alpha, theta, q = x[0], x[1], x[2], x[3], x[4]
        (cla, clde, cl0, cda2, cda, cdde2, cdde, cd0,
         cma2, cma, cm0, cmde) = (par[7], par[8], par[9], par[10], par[11], par[12], par[13],
                                  par[14], par[15], par[16], par[17], par[18])
        b0, b1, b2, b3, b4, b5, b6, b7 = (par[19], par[20], par[21], par[22], par[23],
                                          par[24], par[25], par[26])
        eff, rho0, hs, m, iyy, area = par[27], par[35], par[36], par[37], par[38], par[39]
        chord, z_t, g, h0 = par[5], par[6], par[1], par[0]
        de = par[27] * w + par[33] - (par[28] * h + par[29] * vel + par[30] * alpha
                                      + par[31] * theta + par[32] * q)
        qbar = 0.5 * (rho0 * math.exp(-(h - h0) / hs)) * vel * vel
        a2 = alpha * alpha
        cl = cla * alpha + clde * de + cl0
        cd = cda2 * a2 + cda * alpha + cdde2 * de * de + cdde * de + cd0
        cm = cma2 * a2 + cma * alpha + cm0 + cmde * de
        n_terms = terms.shape[0]
        # ∂ΔC/∂(h, V, α, θ, Q) (3, 5) and ∂ΔC/∂δe (3,) of the increments (twin.ModelIncrement),
        # into the scratch arrays ``dcx``, ``dcu``
        if n_terms:
            dcx[:, :] = 0.0
            dcu[:] = 0.0
            inc = _increment_values(h, vel, alpha, q, de, par, terms)
            cl += inc[0]
            cd += inc[1]
            cm += inc[2]
            for r in range(n_terms):
                i, code, val = int(terms[r, 0]), int(terms[r, 1]), terms[r, 2]
                if code == 1:
                    dcx[i, 2] += val
                elif code == 2:
                    dcx[i, 2] += val * 2.0 * alpha
                elif code == 3:
                    dcx[i, 2] += val * 3.0 * (alpha * alpha)
                elif code == 4:
                    dcu[i] += val
                elif code == 5:
                    dcu[i] += val * 2.0 * de
                elif code == 6:
                    dcu[i] += val * 3.0 * (de * de)
                elif code == 7:
                    dcx[i, 2] += val * de
                    dcu[i] += val * alpha
                elif code == 8:  # q̂: ∂/∂Q = c̄/(2V), ∂/∂V = −q̂/V
                    dcx[i, 4] += val * par[45] / vel
                    dcx[i, 1] -= val * (q * par[45] / vel) / vel
                elif code == 9:  # Mach: ∂/∂V = 1/a
                    dcx[i, 1] += val * par[46]
                elif code == 10:  # q̄: ∂/∂h = −q̄/hs, ∂/∂V = 2q̄/V
                    qb = par[47] * math.exp((par[48] - h) * par[49]) * vel * vel
                    dcx[i, 0] -= val * qb / par[50]
                    dcx[i, 1] += val * 2.0 * qb / vel
        a3 = alpha * alpha * alpha
        thrust = ((b0 * phi + b1) * a3 + (b2 * phi + b3) * a2 + (b4 * phi + b5) * alpha
                  + (b6 * phi + b7))
        qs = qbar * area
        lift = qs * cl
        gamma = theta - alpha
        sg, cg = math.sin(gamma), math.cos(gamma)
        sa, ca = math.sin(alpha), math.cos(alpha)
        qsc = qs * chord
        dcd_da = 2.0 * cda2 * alpha + cda
        dcm_da = 2.0 * cma2 * alpha + cma
        dcd_dde = 2.0 * cdde2 * de + cdde
        dt_da = (3.0 * (b0 * phi + b1) * a2 + 2.0 * (b2 * phi + b3) * alpha + (b4 * phi + b5))
        dt_dphi = b0 * a3 + b2 * a2 + b4 * alpha + b6
        dqbar_dh = -qbar / hs
        dqbar_dv = 2.0 * qbar / vel
        dl_dh, dl_dv = dqbar_dh * area * cl, dqbar_dv * area * cl
        dd_dh, dd_dv = dqbar_dh * area * cd, dqbar_dv * area * cd
        dl_da, dl_dde = qs * cla, qs * clde
        dd_da, dd_dde = qs * dcd_da, qs * dcd_dde
        cm_area = area * chord * cm
        dm_dh, dm_dv = dqbar_dh * cm_area, dqbar_dv * cm_area
        dm_da = z_t * dt_da + qsc * dcm_da
        dm_dphi = z_t * dt_dphi
        dm_dde = qsc * cmde
        mv = m * vel
        ab[:, :] = 0.0
        # ḣ = V sin γ
        ab[0, 1] = sg
        ab[0, 2] = -vel * cg
        ab[0, 3] = vel * cg
        # V̇ = (T cos α − D)/m − g sin γ
        ab[1, 0] = -dd_dh / m
        ab[1, 1] = -dd_dv / m
        ab[1, 2] = (dt_da * ca - thrust * sa - dd_da) / m + g * cg
        ab[1, 3] = -g * cg
        # α̇ = −(T sin α + L)/(mV) + Q + g cos γ / V
        ab[2, 0] = -dl_dh / mv
        ab[2, 1] = (thrust * sa + lift) / (m * vel * vel) - dl_dv / mv - g * cg / (vel * vel)
        ab[2, 2] = -(dt_da * sa + thrust * ca + dl_da) / mv + g * sg / vel
        ab[2, 3] = -g * sg / vel
        ab[2, 4] = 1.0
        # θ̇ = Q
        ab[3, 4] = 1.0
        # Q̇ = M/Iyy
        ab[4, 0] = dm_dh
        ab[4, 1] = dm_dv
        ab[4, 2] = dm_da
        b_de1, b_de2, b_de4 = -dd_dde / m, -dl_dde / mv, dm_dde
        if n_terms:
            # V̇ row: −q̄S ∂ΔC_D/m;  α̇ row: −q̄S ∂ΔC_L/(mV);  M: + q̄Sc̄ ∂ΔC_M
            for j in range(5):
                ab[1, j] -= qs / m * dcx[1, j]
                ab[2, j] -= qs / mv * dcx[0, j]
                ab[4, j] += qsc * dcx[2, j]
            b_de1 -= qs / m * dcu[1]
            b_de2 -= qs / mv * dcu[0]
            b_de4 += qsc * dcu[2]
        for j in range(5):
            ab[4, j] /= iyy
        # input columns, then the chain rule through the inner loop:
        # A_cl = ∂F/∂x − (ρ_e ∂F/∂δe) K, B_cl = [∂F/∂Φ, ρ_e ∂F/∂δe]
        ab[1, 5] = dt_dphi * ca / m
        ab[2, 5] = -dt_dphi * sa / mv
        ab[4, 5] = dm_dphi / iyy
        ab[1, 6] = eff * b_de1
        ab[2, 6] = eff * b_de2
        ab[4, 6] = eff * (b_de4 / iyy)
        for i in range(5):
            for j in range(5):
                ab[i, j] -= ab[i, 6] * par[40 + j]

    @_jit
    def _horizon(x0, controls, par, terms, step, jac, states, phi_out, gamma_out):
        """RK4 over the horizon (states (N+1, 5)) and, with ``jac``, the discrete Jacobians
        ∂F_k/∂x_k (N, 5, 5) and ∂F_k/∂v_k (N, 5, 2) by the chain rule through the stages
        (module docstring). Returns 0, or 1 when a state goes non-finite (then stops), or 2
        when a Jacobian does."""
        n_steps = controls.shape[0]
        hh = 0.5 * step
        h6 = step / 6.0
        k1, k2, k3, k4 = np.empty(5), np.empty(5), np.empty(5), np.empty(5)
        s = np.empty((4, 5))
        ab = np.empty((4, 5, 7))
        jj = np.empty((4, 5, 7))
        dcx = np.empty((3, 5))
        dcu = np.empty(3)
        for i in range(5):
            states[0, i] = x0[i]
        for k in range(n_steps):
            phi, w = controls[k, 0], controls[k, 1]
            x = states[k]
            s[0] = x
            _closed_loop_rhs(x, phi, w, par, terms, k1)
            for i in range(5):
                s[1, i] = x[i] + hh * k1[i]
            _closed_loop_rhs(s[1], phi, w, par, terms, k2)
            for i in range(5):
                s[2, i] = x[i] + hh * k2[i]
            _closed_loop_rhs(s[2], phi, w, par, terms, k3)
            for i in range(5):
                s[3, i] = x[i] + step * k3[i]
            _closed_loop_rhs(s[3], phi, w, par, terms, k4)
            finite = True
            for i in range(5):
                # x_{k+1} = x_k + Δt/6 (k1 + 2k2 + 2k3 + k4)
                xi = x[i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])
                states[k + 1, i] = xi
                finite = finite and math.isfinite(xi)
            if not finite:
                return 1
            if not jac:
                continue
            for st in range(4):
                _closed_loop_jacobian(s[st], phi, w, par, terms, ab[st], dcx, dcu)
            # J1 = [A1 B1], J_{i+1} = c_i A_{i+1} J_i + [A_{i+1} B_{i+1}], c = Δt/2, Δt/2, Δt
            jj[0] = ab[0]
            for st in range(1, 4):
                c = step if st == 3 else hh
                for i in range(5):
                    for j in range(7):
                        acc = 0.0
                        for l in range(5):
                            acc += ab[st, i, l] * jj[st - 1, l, j]
                        jj[st, i, j] = ab[st, i, j] + c * acc
            # [∂F/∂x ∂F/∂v] = [I 0] + Δt/6 (J1 + 2 J2 + 2 J3 + J4)
            for i in range(5):
                for j in range(7):
                    tot = h6 * (jj[0, i, j] + 2.0 * (jj[1, i, j] + jj[2, i, j]) + jj[3, i, j])
                    finite = finite and math.isfinite(tot)
                    if j < 5:
                        phi_out[k, i, j] = tot + (1.0 if i == j else 0.0)
                    else:
                        gamma_out[k, i, j - 5] = tot
            if not finite:
                return 2
        return 0

    @_jit
    def _backward_rows(phi, gamma, row_step, row_vec, sens):
        """:func:`_backward` row by row: for row r inserted at step ``row_step[r]``
        (B⁰ = ``row_vec[r]``), B_k = B⁰_k ∂F_k/∂v_k and B⁰_{k−1} = B⁰_k ∂F_k/∂x_k for k ≤ it;
        ``sens`` (R, N·m), zero after the insertion step."""
        n_steps, n, m = gamma.shape
        lam = np.empty(n)
        nxt = np.empty(n)
        sens[:, :] = 0.0
        for r in range(row_step.shape[0]):
            for i in range(n):
                lam[i] = row_vec[r, i]
            for k in range(row_step[r], -1, -1):
                for j in range(m):
                    acc = 0.0
                    for i in range(n):
                        acc += lam[i] * gamma[k, i, j]
                    sens[r, k * m + j] = acc
                if k:
                    for j in range(n):
                        acc = 0.0
                        for i in range(n):
                            acc += lam[i] * phi[k, i, j]
                        nxt[j] = acc
                    for j in range(n):
                        lam[j] = nxt[j]

    @_jit
    def _linear_prediction_kernel(phi, gamma, states, delta, out):
        """:func:`linear_prediction` into ``out``: x_k + dx_k, dx_{k+1} = Φ_k dx_k + Γ_k dv_k."""
        n_steps, n, m = gamma.shape
        dx = np.zeros(n)
        nxt = np.empty(n)
        for i in range(n):
            out[0, i] = states[0, i]
        for k in range(n_steps):
            for i in range(n):
                acc = 0.0
                for j in range(n):
                    acc += phi[k, i, j] * dx[j]
                for j in range(m):
                    acc += gamma[k, i, j] * delta[k, j]
                nxt[i] = acc
            for i in range(n):
                dx[i] = nxt[i]
                out[k + 1, i] = states[k + 1, i] + dx[i]

    @_jit
    def _scaled_condition_kernel(a):
        """:func:`_scaled_condition` compiled."""
        n = a.shape[0]
        diag = np.empty(n)
        for i in range(n):
            diag[i] = math.sqrt(abs(a[i, i]))
            if not diag[i] > 0.0:
                return math.inf
        for i in range(n):
            for j in range(n):
                if not math.isfinite(a[i, j]):
                    return math.inf
        scaled = np.empty((n, n))
        for i in range(n):
            for j in range(n):
                scaled[i, j] = a[i, j] / (diag[i] * diag[j])
        eig = np.linalg.eigvalsh(scaled)
        return eig[-1] / eig[0] if eig[0] > 0.0 else math.inf

    @_jit
    def _solve_kernel(a, b, x):
        """x = a⁻¹ b by Gaussian elimination with partial pivoting (a, b overwritten);
        False if a pivot is exactly zero (singular)."""
        n = a.shape[0]
        for col in range(n):
            piv = col
            for r in range(col + 1, n):
                if abs(a[r, col]) > abs(a[piv, col]):
                    piv = r
            if a[piv, col] == 0.0:
                return False
            if piv != col:
                for j in range(n):
                    a[col, j], a[piv, j] = a[piv, j], a[col, j]
                b[col], b[piv] = b[piv], b[col]
            for r in range(col + 1, n):
                f = a[r, col] / a[col, col]
                if f != 0.0:
                    for j in range(col, n):
                        a[r, j] -= f * a[col, j]
                    b[r] -= f * b[col]
        for r in range(n - 1, -1, -1):
            acc = b[r]
            for j in range(r + 1, n):
                acc -= a[r, j] * x[j]
            x[r] = acc / a[r, r]
        return True

    @_jit
    def _active_set_kernel(g, residual, preferred, weights_inverse, lower, upper, h_rows, h0,
                           h_lo, h_hi, softness, soft, max_bound_passes, condition_limit):
        """:func:`_active_set_numpy` compiled (same passes, same decisions). Returns (status
        0 ok / 1 singular first pass / 2 singular / 3 non-finite update, z, λ, fixed entries,
        active path rows, condition of the first pass, condition of the failing pass, notes:
        bit 0 regularised λ, bit 1 bounds still violated)."""
        n_z = preferred.size
        n_out = g.shape[0]
        n_h = h_rows.shape[0]
        free = np.ones(n_z, dtype=np.bool_)
        base = preferred.copy()
        active = np.zeros(n_h, dtype=np.bool_)
        targets = np.zeros(n_h)
        condition = math.nan
        notes = 0
        z = np.minimum(np.maximum(base, lower), upper)
        lam = np.zeros(n_out)
        winv = np.empty(n_z)
        c = np.empty(n_h)
        box_out = np.zeros(n_z, dtype=np.bool_)
        path_out = np.zeros(n_h, dtype=np.bool_)
        for attempt in range(max_bound_passes + 1):
            n_act = 0
            for r in range(n_h):
                n_act += active[r]
            n_rows = n_out + n_act
            rows = np.empty((n_rows, n_z))
            rhs = np.empty(n_rows)
            rows[:n_out] = g
            rhs[:n_out] = residual
            r2 = n_out
            for r in range(n_h):
                if active[r]:
                    rows[r2] = h_rows[r]
                    rhs[r2] = targets[r] - h0[r]
                    r2 += 1
            for i in range(n_z):
                winv[i] = weights_inverse[i] if free[i] else 0.0
            # A_λ = Σ B_k R⁻¹ B_kᵀ (+ Σ of soft outputs),  b_λ = Σ B_k v̄_k
            a_lam = np.empty((n_rows, n_rows))
            for i in range(n_rows):
                for j in range(i, n_rows):
                    acc = 0.0
                    for k in range(n_z):
                        acc += rows[i, k] * winv[k] * rows[j, k]
                    a_lam[i, j] = acc
                    a_lam[j, i] = acc
            if soft:
                for i in range(n_out):
                    a_lam[i, i] += softness[i]
            cond = _scaled_condition_kernel(a_lam)
            if attempt == 0:
                condition = cond
                if not cond <= condition_limit:
                    return 1, z, lam, 0, 0, condition, cond, notes
            if cond > condition_limit:
                # a ridge of 1e-9 of the mean diagonal keeps λ finite (a least-squares λ)
                mean = 0.0
                for i in range(n_rows):
                    mean += abs(a_lam[i, i])
                ridge = 1e-9 * (mean / n_rows) + 1e-300
                for i in range(n_rows):
                    a_lam[i, i] += ridge
                notes |= 1
            for i in range(n_rows):  # λ = A_λ⁻¹ (dY − b_λ)
                acc = 0.0
                for k in range(n_z):
                    acc += rows[i, k] * base[k]
                rhs[i] -= acc
            mult = np.empty(n_rows)
            if not _solve_kernel(a_lam, rhs, mult):
                return 2, z, lam, 0, 0, condition, cond, notes
            z_new = np.empty(n_z)
            finite = True
            for k in range(n_z):  # v_k = v̄_k + R⁻¹ B_kᵀ λ
                acc = 0.0
                for i in range(n_rows):
                    acc += rows[i, k] * mult[i]
                z_new[k] = base[k] + winv[k] * acc
                finite = finite and math.isfinite(z_new[k])
            if not finite:
                return 3, z, lam, 0, 0, condition, cond, notes
            lam = mult[:n_out].copy()
            any_out = False
            for k in range(n_z):
                z[k] = min(max(z_new[k], lower[k]), upper[k])
                box_out[k] = (z_new[k] < lower[k]) or (z_new[k] > upper[k])
                any_out = any_out or box_out[k]
            for r in range(n_h):
                acc = 0.0
                for k in range(n_z):
                    acc += h_rows[r, k] * z_new[k]
                c[r] = acc + h0[r]
                path_out[r] = ((c[r] < h_lo[r] - 1e-9) or (c[r] > h_hi[r] + 1e-9)) \
                    and not active[r]
                any_out = any_out or path_out[r]
            if not any_out:
                break
            if attempt == max_bound_passes:
                notes |= 2
                break
            for k in range(n_z):
                if box_out[k]:
                    base[k] = z[k]
                    free[k] = False
            for r in range(n_h):
                if path_out[r]:
                    targets[r] = min(max(c[r], h_lo[r]), h_hi[r])
                    active[r] = True
        n_fixed = 0
        for k in range(n_z):
            n_fixed += not free[k]
        n_path = 0
        for r in range(n_h):
            n_path += active[r]
        return 0, z, lam, n_fixed, n_path, condition, math.nan, notes

    @_jit
    def _path_values_kernel(states, controls, path_l, path_d, path_c0):
        """c_kj = L_j x_k + D_j v_k + c0_j, flattened over (k, j): (N·J,)."""
        n_steps, m = controls.shape
        n_paths, n = path_l.shape
        out = np.empty(n_steps * n_paths)
        for k in range(n_steps):
            for j in range(n_paths):
                acc = 0.0
                for i in range(n):
                    acc += path_l[j, i] * states[k, i]
                for i in range(m):
                    acc += path_d[j, i] * controls[k, i]
                out[k * n_paths + j] = acc + path_c0[j]
        return out

    @_jit
    def _path_rows_kernel(near, n_paths, path_l, path_d, path_c0, states, controls, sens,
                          n_out, z0):
        """The linearised path rows of :func:`_static_step` for the screened steps ``near``:
        H (K, N·m) = D_j at v_k plus L_j ∂x_k/∂v (k ≥ 1, the rows of ``sens`` after the
        outputs), and h0 = c(plan) − H v⁰."""
        n_near = near.size
        m = controls.shape[1]
        n_z = sens.shape[1]
        h_rows = np.zeros((n_near, n_z))
        h0 = np.empty(n_near)
        deep = n_out
        for r in range(n_near):
            k, j = near[r] // n_paths, near[r] % n_paths
            for i in range(m):
                h_rows[r, k * m + i] = path_d[j, i]
            if near[r] >= n_paths:
                for i in range(n_z):
                    h_rows[r, i] += sens[deep, i]
                deep += 1
            acc = 0.0
            for i in range(states.shape[1]):
                acc += states[k, i] * path_l[j, i]
            acc2 = 0.0
            for i in range(m):
                acc2 += controls[k, i] * path_d[j, i]
            hz = 0.0
            for i in range(n_z):
                hz += h_rows[r, i] * z0[i]
            h0[r] = (acc + acc2 + path_c0[j]) - hz
        return h_rows, h0

    @_jit
    def _update_kernel(phi, gamma, states, controls, error, row_step0, row_vec0, path_l,
                       path_d, path_c0, path_lo, path_hi, lo_all, hi_all, screen_all, pref,
                       winv, lower, upper, sigma2, soft, relax2, relax, max_bound_passes,
                       condition_limit):
        """One MPSP update after the propagation, compiled: the screening of the path rows,
        :func:`_static_step` (backward recursion, linearised constraints, path rows,
        :func:`static_update` with its relaxation, first-order prediction) and the re-screen
        of the steps the update pushes over a bound, as :func:`_iterate` does them. Returns
        (status as :func:`_active_set_kernel`'s, z, λ, fixed, active path rows, condition of
        the hard problem, condition of a failing pass, notes, relaxed, soft notes,
        first-order states of the new plan)."""
        n_steps, m = controls.shape
        n_z = n_steps * m
        n_paths, n = path_l.shape
        n_out = error.size
        z0 = controls.copy().reshape(n_z)
        near_mask = np.zeros(n_steps * n_paths, dtype=np.bool_)
        if n_paths:
            # path values of the current plan; only steps near a bound enter the problem
            c_now = _path_values_kernel(states, controls, path_l, path_d, path_c0)
            for i in range(c_now.size):
                near_mask[i] = (c_now[i] - lo_all[i] < screen_all[i]) \
                    or (hi_all[i] - c_now[i] < screen_all[i])
        lin = np.empty(states.shape)
        status, z, lam, fixed, n_active = 0, z0.copy(), np.zeros(n_out), 0, 0
        condition, cond_fail, notes, relaxed, soft_notes = math.nan, math.nan, 0, False, 0
        for _screen_pass in range(3):
            near = np.nonzero(near_mask)[0]
            n_deep = 0
            for i in near:
                n_deep += i >= n_paths
            n_rows = row_step0.size + n_deep
            row_step = np.empty(n_rows, dtype=np.int64)
            row_vec = np.empty((n_rows, n))
            row_step[:row_step0.size] = row_step0
            row_vec[:row_step0.size] = row_vec0
            r = row_step0.size
            for i in near:
                if i >= n_paths:
                    row_step[r] = i // n_paths - 1
                    row_vec[r] = path_l[i % n_paths]
                    r += 1
            # B_k^i for every control point (and path row): the backward recursion
            sens = np.empty((n_rows, n_z))
            _backward_rows(phi, gamma, row_step, row_vec, sens)
            g = sens[:n_out].copy()
            # linearised output constraints (eqs. (13), (27)): G v = dY + G v⁰
            residual = error.copy()
            for i in range(n_out):
                acc = 0.0
                for k in range(n_z):
                    acc += g[i, k] * z0[k]
                residual[i] += acc
            h_rows, h0 = _path_rows_kernel(near, max(n_paths, 1), path_l, path_d, path_c0,
                                           states, controls, sens, n_out, z0)
            h_lo = np.empty(near.size)
            h_hi = np.empty(near.size)
            for r in range(near.size):
                h_lo[r] = path_lo[near[r] % n_paths]
                h_hi[r] = path_hi[near[r] % n_paths]
            status, z, lam, fixed, n_active, condition, cond_fail, notes = _active_set_kernel(
                g, residual, pref, winv, lower, upper, h_rows, h0, h_lo, h_hi, sigma2, soft,
                max_bound_passes, condition_limit)
            relaxed, soft_notes = False, 0
            if status == 0 and notes != 0 and relax:
                # the bounds make the output constraints unattainable: soften them
                s2 = relax2.copy()
                if soft:
                    for i in range(s2.size):
                        s2[i] = max(sigma2[i], relax2[i])
                st2, z2, lam2, fixed2, act2, _, _, notes2 = _active_set_kernel(
                    g, residual, pref, winv, lower, upper, h_rows, h0, h_lo, h_hi, s2, True,
                    max_bound_passes, condition_limit)
                if st2 == 0:
                    z, lam, fixed, n_active, soft_notes, relaxed = z2, lam2, fixed2, act2, \
                        notes2, True
            if status != 0:
                break
            delta = (z - z0).reshape(n_steps, m)
            _linear_prediction_kernel(phi, gamma, states, delta, lin)
            if not n_paths:
                break
            # linearised path values of the new plan at every step
            c_lin = _path_values_kernel(lin, z.reshape(n_steps, m), path_l, path_d, path_c0)
            over = False
            for i in range(c_lin.size):
                if not near_mask[i] and (c_lin[i] < lo_all[i] - 1e-6
                                         or c_lin[i] > hi_all[i] + 1e-6):
                    near_mask[i] = True
                    over = True
            if not over:
                break
        return (status, z, lam, fixed, n_active, condition, cond_fail, notes, relaxed,
                soft_notes, lin)


# --------------------------------------------------------------------------- warm start


def _interp_columns_numpy(at: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """Each column of ``fp`` (n, m) linearly interpolated from ``xp`` (n,, increasing) at
    ``at``, held at the ends: ``np.interp`` per column (the clear form)."""
    return np.column_stack([np.interp(at, xp, fp[:, j]) for j in range(fp.shape[1])])


def _interp_columns_loops(at, xp, fp):  # pragma: no cover (compiled below)
    """:func:`_interp_columns_numpy` by numpy's own algorithm (numpy/_core/src/multiarray/
    compiled_base.c, ``arr_interp``): j with xp[j] <= x < xp[j+1]; the left/right value
    outside; y[j] at a knot and at the last one; else slope·(x − xp[j]) + y[j] with
    slope = (y[j+1] − y[j])/(xp[j+1] − xp[j]), from the other end if that is NaN. The same
    IEEE operations, so the same bits (tested); compiled, it replaces two np.interp and a
    column_stack (~10 µs) at every MPSP solve."""
    n, m = fp.shape
    out = np.empty((at.shape[0], m))
    for i in range(at.shape[0]):
        x = at[i]
        if np.isnan(x):
            for c in range(m):
                out[i, c] = x
            continue
        if x > xp[n - 1]:
            j = n
        elif x < xp[0]:
            j = -1
        else:
            lo, hi = 0, n - 1  # xp[lo] <= x, and x < xp[hi] unless x == xp[n − 1]
            if x >= xp[hi]:
                lo = hi
            else:
                while hi - lo > 1:
                    mid = (lo + hi) // 2
                    if x >= xp[mid]:
                        lo = mid
                    else:
                        hi = mid
            j = lo
        for c in range(m):
            if j == -1:
                out[i, c] = fp[0, c]
            elif j >= n - 1:
                out[i, c] = fp[n - 1, c]
            elif xp[j] == x:
                out[i, c] = fp[j, c]
            else:
                slope = (fp[j + 1, c] - fp[j, c]) / (xp[j + 1] - xp[j])
                v = slope * (x - xp[j]) + fp[j, c]
                if np.isnan(v):
                    v = slope * (x - xp[j + 1]) + fp[j + 1, c]
                    if np.isnan(v) and fp[j, c] == fp[j + 1, c]:
                        v = fp[j, c]
                out[i, c] = v
    return out


_interp_columns = (_numba.njit(cache=True)(_interp_columns_loops) if _numba is not None
                   else _interp_columns_numpy)


# --------------------------------------------------------------------------- references


#: A reference is one of: a :class:`hil.mission.Mission` (its commands through
#: :func:`hil.mission.reference_commands`); a callable of time (s, array) returning an (n, 2)
#: array [h_ref, V_ref] or an object with ``altitude_ft`` and ``speed_fps`` (such as
#: :class:`hil.mission.ReferenceCommands`); or a constant [h_ref, V_ref].
Reference = Callable[[np.ndarray], Any] | Any


class _StackedReference(NamedTuple):
    """The reference models of a mission's commands whose step responses are all
    under-damped (ζ < 1, not within 1e-6 of 1), one row per response: the altitude step, each
    extra altitude step, the speed step. What :func:`_mission_reference` evaluates."""

    #: (t_step s, −ζω 1/s, ω_d = ω√(1−ζ²) rad/s, ζ/√(1−ζ²)) per row
    rows: tuple[tuple[float, float, float, float], ...]
    altitude_steps: tuple[float, ...]  # Δh of the altitude rows (the first R − 1), ft
    altitude_ft: float  # h0
    speed_fps: float  # V0
    speed_step_fps: float  # ΔV


def _stacked_reference(scenario) -> _StackedReference | None:
    """The rows of :class:`_StackedReference` for ``scenario`` (a Mission or Scenario), None
    when a reference model is not under-damped or not valid (:func:`hil.mission.step_value`
    then decides, and raises for an invalid one)."""
    c = scenario.commands
    altitude, speed = c.altitude_reference, c.speed_reference
    models = [(c.step_time_s, altitude)] + [(t_i, altitude) for t_i, _ in c.altitude_steps]
    models.append((c.step_time_s, speed))
    rows = []
    for t_step, model in models:
        omega, zeta = float(model.omega_rad_s), float(model.zeta)
        if not (omega > 0.0 and zeta > 0.0 and zeta < 1.0 and not abs(zeta - 1.0) < 1e-6):
            return None
        # the constants of step_value's ζ < 1 branch, computed as it computes them
        root = math.sqrt(1.0 - zeta * zeta)
        rows.append((float(t_step), -zeta * omega, omega * root, zeta / root))
    return _StackedReference(
        rows=tuple(rows),
        altitude_steps=(float(c.altitude_step_ft), *(float(dh) for _, dh in c.altitude_steps)),
        altitude_ft=float(scenario.initial.altitude_ft),
        speed_fps=float(scenario.initial.speed_fps), speed_step_fps=float(c.speed_step_fps))


#: (commands, initial, their _StackedReference or None) of the last mission seen
_STACKED_KEPT: list = [None, None, None]


def _mission_reference(scenario, times: np.ndarray) -> np.ndarray:
    """(h_ref, V_ref) of :func:`hil.mission.reference_altitude_speed` at ``times`` (1-D), as
    an (n, 2) array, in Python floats: the same IEEE operations on the same numbers, in the
    same order, hence the same bits (tested; ``math.exp``/``cos``/``sin`` agree with numpy's
    on this platform, as :func:`onboard.reconstruction.reconstruct_scalar` relies on). The
    MPSP's targets at every solve (a few times, ~40 small numpy calls on broadcast arrays,
    where a few dozen float operations do). Other kinds of reference model, other shapes of
    ``times`` and non-finite times by hil.mission itself."""
    c, initial = scenario.commands, scenario.initial
    kept = _STACKED_KEPT
    if kept[0] is not c or kept[1] is not initial:
        kept[:] = c, initial, _stacked_reference(scenario)
    k = kept[2]
    values = times.tolist() if k is not None and times.ndim == 1 else None
    if values is None or not math.isfinite(sum(values)):
        out = np.empty(times.shape + (2,))
        out[..., 0], out[..., 1] = mission.reference_altitude_speed(scenario, times)
        return out
    exp, cos, sin = math.exp, math.cos, math.sin
    steps, rows = k.altitude_steps, k.rows
    out = []
    for time in values:
        s = []
        for t_step, decay, damped, ratio in rows:
            # step_value: τ = t − t_step; 0 before the step (np.where); max(τ, 0) = τ after
            # it; s = 1 − e^(−ζωτ)(cos ω_dτ + ζ/√(1−ζ²) sin ω_dτ)
            tau = time - t_step
            if tau < 0.0:
                s.append(0.0)
                continue
            wt = damped * tau
            s.append(1.0 - exp(decay * tau) * (cos(wt) + ratio * sin(wt)))
        # h = Δh·s_h + Σ Δh_i·s_i (in that order), V = ΔV·s_V
        h = steps[0] * s[0]
        for i in range(1, len(steps)):
            h = h + steps[i] * s[i]
        out.append((k.altitude_ft + h, k.speed_fps + k.speed_step_fps * s[-1]))
    return np.array(out, dtype=float).reshape(len(values), 2)


def reference_outputs(reference: Reference, times) -> np.ndarray:
    """The reference [h_ref (ft), V_ref (ft/s)] at ``times`` (s), shape (len(times), 2)."""
    times = np.asarray(times, dtype=float)
    if hasattr(reference, "commands") and hasattr(reference, "initial"):
        # (h_ref, V_ref) of mission.reference_commands, without the rates (the same bits)
        return _mission_reference(reference, times)
    value = reference(times) if callable(reference) else reference
    if hasattr(value, "altitude_ft") and hasattr(value, "speed_fps"):
        out = np.empty(times.shape + (2,))
        out[..., 0] = value.altitude_ft
        out[..., 1] = value.speed_fps
    else:
        out = np.asarray(value, dtype=float)
        if out.shape == (2,):
            out = np.broadcast_to(out, times.shape + (2,))
    if out.shape != times.shape + (2,):
        raise ValueError(f"reference must give shape {times.shape + (2,)}, got {out.shape}")
    return np.asarray(out, dtype=float)


# --------------------------------------------------------------------------- receding horizon


@dataclass(frozen=True)
class MpspConfig:
    """Settings of the receding-horizon MPSP (internal units)."""

    step_s: float = DEFAULT_STEP_S
    steps: int = DEFAULT_STEPS
    control_points: tuple[int, ...] = DEFAULT_CONTROL_POINTS
    #: R = diag(1/0.05², 1/(0.5°)²) on [Φ, w]: 1/(acceptable deviation)².
    control_weights: tuple[float, float] = (1.0 / 0.05**2, 1.0 / math.radians(0.5) ** 2)
    #: "trim" (v̄ = design trim input), "guess" (v̄ = v⁰, incremental) or "zero" (the paper).
    preferred: str = "trim"
    max_iterations: int = 1
    #: iterations of a cold start (no plan to warm-start from)
    cold_start_iterations: int = 5
    #: propagate the final plan again (nonlinear prediction in the result); False reports the
    #: first-order prediction instead and saves one propagation per solve
    verify: bool = False
    #: |h* − h| ≤ 0.5 ft and |V* − V| ≤ 0.05 ft/s at every control point: converged.
    tolerance: tuple[float, float] = (0.5, 0.05)
    phi_bounds: tuple[float, float] = PHI_BOUNDS
    #: box bound on the feed-forward w (rad): the elevator the loop holds at x = x_K
    feedforward_limit: float = ELEVATOR_LIMIT
    max_bound_passes: int = 4
    condition_limit: float = 1e12
    #: σ (ft, ft/s) of soft output constraints; 0 = the paper's hard constraints.
    constraint_softness: tuple[float, float] = (0.0, 0.0)
    #: keep the planned inner-loop elevator within ±this at every step (0: no constraint)
    planned_elevator_limit: float = ELEVATOR_LIMIT
    #: keep the planned α within these (rad) at every step (None: no constraint). Off by
    #: default: as a hard path constraint it can conflict with the elevator's when the
    #: reference is out of reach, and the elevator's alone keeps the inner loop unsaturated
    alpha_bounds: tuple[float, float] | None = None
    #: path rows enter the problem only where the current plan is within this of a bound
    elevator_screen: float = math.radians(10.0)
    alpha_screen: float = math.radians(2.0)
    #: σ (ft, ft/s) of the output constraints when the bounds make them unattainable
    relaxation: tuple[float, float] | None = (1.0, 0.1)

    def __post_init__(self) -> None:
        if self.preferred not in ("trim", "guess", "zero"):
            raise ValueError(f"preferred must be 'trim', 'guess' or 'zero', got "
                             f"{self.preferred!r}")
        points = tuple(self.control_points)
        if not points or list(points) != sorted(set(points)) or points[0] < 1 \
                or points[-1] > self.steps:
            raise ValueError(f"control points {points} must increase within 1…{self.steps}")
        if not (self.step_s > 0.0 and self.steps >= 1 and self.max_iterations >= 1):
            raise ValueError("step_s > 0, steps >= 1 and max_iterations >= 1 are required")

    @property
    def horizon_s(self) -> float:
        return self.step_s * self.steps



#: whether :meth:`Mpsp.prepare` has loaded the kernels in this process
_PREPARED = [False]


class Mpsp:
    """Receding-horizon MPSP with a warm start. ``solve`` is the only entry point per period.

    ``trim_inputs`` (Φ, w) is the cold-start guess and, with ``preferred="trim"``, v̄.
    The warm start is the last successful plan shifted to the new time (linear interpolation
    between step centres: a shift of exactly one step is the classical shift, the last value
    held), reset when time goes backwards or the plan is older than the horizon.
    """

    def __init__(self, inner_loop: InnerLoop, trim_inputs, config: MpspConfig | None = None):
        self.inner_loop = inner_loop
        self.config = config if config is not None else MpspConfig()
        self.trim_inputs = np.asarray(trim_inputs, dtype=float).reshape(N_OUTER)
        self._plan: np.ndarray | None = None
        self._plan_t = 0.0
        cfg = self.config
        self._points = np.asarray(cfg.control_points, dtype=int)
        self._lower = np.array([cfg.phi_bounds[0], -cfg.feedforward_limit])
        self._upper = np.array([cfg.phi_bounds[1], cfg.feedforward_limit])
        self._centres = np.arange(cfg.steps) + 0.5
        self._paths: dict[InnerLoop, tuple[PathConstraint, ...]] = {}
        # the posed problem (structure, settings) per inner loop, and the last model
        self._posed: dict[InnerLoop, _Posed | None] = {}
        self._model: tuple | None = None
        self._pref_kept: tuple | None = None
        #: (inner loop, its path constraints, its posed problem) of the last solve
        self._loop_kept: tuple | None = None

    def reset(self) -> None:
        self._plan = None

    def prepare(self, x0, vehicle: VehicleParameters) -> None:
        """Load the compiled kernels now (from numba's cache; compiled the first time), once
        per process: one solve from ``x0`` towards ``x0``'s (h, V) on a scratch solver of the
        same settings (this one's plan is untouched) and one step of the delay compensation.
        The first real solve then costs what the others do (loading takes a few tenths of a
        second: in a 50 Hz loop, a missed frame or ten)."""
        if _numba is None or _PREPARED[0]:
            return
        _PREPARED[0] = True
        x0 = np.asarray(x0, dtype=float).ravel()[:N_RIGID]
        scratch = Mpsp(self.inner_loop, self.trim_inputs, self.config)
        scratch.solve(x0, 0.0, x0[[S.H, S.V]], vehicle)
        scratch.warm_start(scratch.config.step_s)  # the warm start's kernel
        predict_through_committed(x0, vehicle, 0.004, [float(self.trim_inputs[1])],
                                  [float(self.trim_inputs[0])])

    def path_constraints(self, loop: InnerLoop) -> tuple[PathConstraint, ...]:
        """The elevator of the inner loop within ±30° and α within the planning envelope."""
        cfg = self.config
        out = []
        if cfg.planned_elevator_limit > 0.0:
            gain = loop.gain_vector
            limit = min(cfg.planned_elevator_limit, loop.elevator_limit)
            out.append(PathConstraint("elevator", state_row=-gain,
                                      input_row=np.array([0.0, 1.0]),
                                      offset=float(gain @ np.asarray(loop.reference)),
                                      lower=-limit, upper=limit, screen=cfg.elevator_screen))
        if cfg.alpha_bounds is not None:
            row = np.zeros(N_RIGID)
            row[S.ALPHA] = 1.0
            out.append(PathConstraint("alpha", state_row=row, input_row=np.zeros(N_OUTER),
                                      offset=0.0, lower=cfg.alpha_bounds[0],
                                      upper=cfg.alpha_bounds[1], screen=cfg.alpha_screen))
        return tuple(out)

    def _prediction_model(self, vehicle: VehicleParameters, loop: InnerLoop,
                          effectiveness: float, increment) -> StabilisedModel:
        """The :class:`StabilisedModel` of these; the last one is kept while the same objects
        come again (parameters are frozen: the same object, the same numbers; a new
        coefficient set from the twin is a new object and gets a new model)."""
        last = self._model
        if last is not None and last[0] is vehicle and last[1] is loop \
                and last[2] == effectiveness and last[3] is increment:
            return last[4]
        kernel = None
        if last is not None and last[1] is loop and last[2] == effectiveness \
                and last[3] is None and increment is None and last[4]._kernel is not None:
            old = last[0]  # (with_aero keeps the other parameter objects)
            if old.mass is vehicle.mass and old.geometry is vehicle.geometry \
                    and old.atmosphere is vehicle.atmosphere and old.thrust is vehicle.thrust:
                kernel = kernel_with_aero(last[4]._kernel, vehicle.aero)
        model = StabilisedModel(vehicle, loop, self.config.step_s, effectiveness, increment,
                                kernel=kernel)
        self._model = (vehicle, loop, effectiveness, increment, model)
        return model

    def _preferred(self, preferred) -> np.ndarray:
        """v̄ over the horizon (:func:`_preferred_vector`); the last one kept while the same
        constant v̄ (trim or zero, by value) comes again."""
        if self.config.preferred == "guess":
            return _preferred_vector(preferred, self.config.steps, N_OUTER)
        key = None if preferred is None else tuple(preferred.tolist())
        last = self._pref_kept
        if last is None or last[0] != key:
            # (not mutated by the solve; left writable: one signature for the kernels)
            last = self._pref_kept = (key, _preferred_vector(preferred, self.config.steps,
                                                             N_OUTER))
        return last[1]

    def has_plan(self, t: float) -> bool:
        """Whether a solve at ``t`` can warm-start from the last plan."""
        if self._plan is None or not math.isfinite(t):
            return False
        shift = (t - self._plan_t) / self.config.step_s
        return 0.0 <= shift < self.config.steps

    def warm_start(self, t: float) -> np.ndarray:
        """The guess for a solve at ``t``: last plan shifted, or the trim input."""
        cfg = self.config
        if self.has_plan(t):
            # sample the last plan at the centres of the new steps (a shift of exactly one
            # step is the classical shift; the last value is held)
            at = self._centres + (t - self._plan_t) / cfg.step_s
            return _interp_columns(at, self._centres, np.ascontiguousarray(self._plan))
        return np.tile(self.trim_inputs, (cfg.steps, 1))

    def solve(self, x0, t: float, reference: Reference, vehicle: VehicleParameters, *,
              elevator_effectiveness: float = 1.0,
              inner_loop: InnerLoop | None = None, increment=None) -> MpspResult:
        """One receding-horizon update at time ``t`` from state ``x0`` (5 or 9 values), towards
        ``reference`` (see :data:`Reference`), predicting with ``vehicle``."""
        cfg = self.config
        cold = not self.has_plan(t)
        guess = self.warm_start(t)
        x0 = np.asarray(x0, dtype=float).ravel()
        if x0.size not in (N_RIGID, N_STATES):
            raise ValueError(f"x0 must have 5 or 9 values, got {x0.size}")
        x0 = x0[:N_RIGID]
        n_pts = self._points.size
        try:
            targets = reference_outputs(reference, t + cfg.step_s * self._points)
        except (ValueError, TypeError) as exc:
            return MpspResult(False, guess, np.full((cfg.steps + 1, N_RIGID), np.nan), 0,
                              np.full((n_pts, 2), np.nan), f"bad reference: {exc}")
        loop = inner_loop if inner_loop is not None else self.inner_loop
        model = self._prediction_model(vehicle, loop, elevator_effectiveness, increment)
        last = self._loop_kept
        if last is not None and last[0] is loop:
            # (the same loop object as the last solve: its paths and posed problem, without
            # hashing the frozen InnerLoop's fields twice a solve)
            paths, posed = last[1], last[2]
        else:
            paths, posed = self._paths.get(loop), self._posed.get(loop, False)
        if paths is None:  # depends on the loop and the settings only, not on the model
            paths = self._paths[loop] = self.path_constraints(loop)
        if cfg.preferred == "trim":
            preferred = self.trim_inputs
        elif cfg.preferred == "guess":
            preferred = guess
        else:
            preferred = None
        iterations = cfg.cold_start_iterations if cold else cfg.max_iterations
        softness = cfg.constraint_softness if any(cfg.constraint_softness) else None
        if posed is False:  # what solve_mpsp derives from the settings, once per loop
            weights = tuple(float(w) for w in cfg.control_weights)
            posed = self._posed[loop] = _pose(
                cfg.steps, N_OUTER, self._points, OUTPUT_MATRIX, weights,
                tuple(self._lower.tolist()), tuple(self._upper.tolist()), paths,
                cfg.tolerance, softness, cfg.relaxation, cfg.max_bound_passes,
                cfg.condition_limit) if len(weights) == N_OUTER and min(weights) > 0.0 else None
        self._loop_kept = (loop, paths, posed)
        # (np.add.reduce: the sums of ndarray.sum without its Python wrapper)
        if posed is not None and math.isfinite(float(_sum(x0, None) + _sum(targets, None)
                                                     + _sum(guess, None))):
            # the checks of solve_mpsp hold (a NaN or inf anywhere makes the sum non-finite)
            result = _iterate(model, posed, x0, guess, targets,
                              self._preferred(preferred), iterations,
                              cfg.verify)
        else:
            result = solve_mpsp(model, x0, guess, targets, self._points, cfg.control_weights,
                                preferred=preferred, lower=self._lower, upper=self._upper,
                                paths=paths, max_iterations=iterations,
                                tolerance=cfg.tolerance, max_bound_passes=cfg.max_bound_passes,
                                softness=softness, relaxation=cfg.relaxation,
                                verify=cfg.verify, condition_limit=cfg.condition_limit)
        if result.success:
            self._plan = result.controls
            self._plan_t = float(t)
        return result
