"""Equations of motion of the flexible HFV, eq. (1) of Zhang et al. 2024 (Drones 8:460).

State x = [h, V, α, θ, Q, η1, η̇1, η2, η̇2] (index map :class:`hil.state.S`), input
u = [Φ, δe]. Internal units: ft, ft/s, rad, rad/s, lbf per ft of span, slug per ft.

    γ  = θ − α                                    (flight-path angle)
    ḣ  = V sin γ
    V̇  = (T cos α − D)/m − g sin γ
    α̇  = −(T sin α + L)/(m V) + Q + g cos γ / V
    θ̇  = Q
    Iyy Q̇ = M + ψ1 η̈1 + ψ2 η̈2
    η̈1 = −2ζ1ω1 η̇1 − ω1² η1 + N1 − ψ1 M/Iyy − ψ1ψ2 η̈2/Iyy
    η̈2 = −2ζ2ω2 η̇2 − ω2² η2 + N2 − ψ2 M/Iyy − ψ1ψ2 η̈1/Iyy
    M  = z_T T + q̄ S c̄ C_M(α, δe)

The last three are solved together (the ψ-coupled form). The η̈ pair is a constant 2×2
system [[1, c], [c, 1]] with c = ψ1ψ2/Iyy; then Q̇ follows. (Fiorentini et al. 2009 write
k_i = 1 + ψ_i²/Iyy in front of η̈_i; we keep the paper's form, a 2% difference with our
assumed ψ.)

The model is a pure function ``derivative(t, x, u, vehicle)``: simulation, trim,
linearisation and MPSP all reuse it. Every function broadcasts over leading axes, so the
whole MPSP horizon can be evaluated in one call (x of shape (N, 9), u of shape (N, 2)).
The plant's truth may add coefficient increments (hidden effects) through ``increments``, a
callable ``(x, u) -> (ΔC_L, ΔC_D, ΔC_M)``; the analytic Jacobians are those of the published
model, plus the increments' partials when a caller supplies them (an augmented twin model).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from hil import aerodynamics, atmosphere, propulsion
from hil.parameters import VehicleParameters
from hil.state import N_INPUTS, N_STATES, S, U

Increments = Callable[[np.ndarray, np.ndarray], tuple]


class Loads(NamedTuple):
    """Forces and moment at a state (lbf/ft, lbf·ft/ft) and what they were made from."""

    qbar: np.ndarray  # dynamic pressure, lbf/ft²
    thrust: np.ndarray  # T
    lift: np.ndarray  # L
    drag: np.ndarray  # D
    moment: np.ndarray  # M = z_T T + q̄ S c̄ C_M (total pitching moment)
    cl: np.ndarray
    cd: np.ndarray
    cm: np.ndarray


def loads(x, u, vehicle: VehicleParameters, increments: Increments | None = None) -> Loads:
    """Thrust, lift, drag and pitching moment, eqs. (2)-(3)."""
    h, v, alpha = x[..., S.H], x[..., S.V], x[..., S.ALPHA]
    phi, de = u[..., U.PHI], u[..., U.ELEVATOR]
    qbar = 0.5 * atmosphere.density(h, vehicle.atmosphere) * v**2
    cl, cd, cm = aerodynamics.coefficients(alpha, de, vehicle.aero)
    if increments is not None:
        dcl, dcd, dcm = increments(x, u)
        cl, cd, cm = cl + dcl, cd + dcd, cm + dcm
    lift, drag, aero_moment = aerodynamics.forces(qbar, cl, cd, cm, vehicle.geometry)
    thrust = propulsion.thrust(alpha, phi, vehicle.thrust)
    moment = vehicle.geometry.thrust_moment_arm * thrust + aero_moment
    return Loads(qbar, thrust, lift, drag, moment, cl, cd, cm)


def _coupling(vehicle: VehicleParameters) -> float:
    f = vehicle.flex
    return f.psi1 * f.psi2 / vehicle.mass.pitch_inertia


def generalized_forces(alpha, elevator, vehicle: VehicleParameters):
    """N1(α) and N2(α, δe) of eq. (2) (ASSUMED coefficients, see FlexibleModes)."""
    f = vehicle.flex
    n1 = f.N1_alpha2 * alpha**2 + f.N1_alpha * alpha + f.N1_0
    n2 = f.N2_alpha2 * alpha**2 + f.N2_alpha * alpha + f.N2_de * elevator + f.N2_0
    return n1, n2


def derivative(t, x, u, vehicle: VehicleParameters,
               increments: Increments | None = None) -> np.ndarray:
    """ẋ = F(x, u), eq. (1). ``t`` is unused (time-invariant) but kept for the f(t, x, u) form.

    Does not modify its inputs. Shapes: x (..., 9), u (..., 2) → (..., 9).
    """
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    ld = loads(x, u, vehicle, increments)
    m, iyy, g = vehicle.mass.mass, vehicle.mass.pitch_inertia, vehicle.atmosphere.gravity
    fl = vehicle.flex
    v, alpha, theta, q = x[..., S.V], x[..., S.ALPHA], x[..., S.THETA], x[..., S.Q]
    gamma = theta - alpha
    sin_a, cos_a = np.sin(alpha), np.cos(alpha)
    xdot = np.empty(np.broadcast_shapes(x.shape, u.shape[:-1] + (N_STATES,)))
    # ḣ = V sin γ
    xdot[..., S.H] = v * np.sin(gamma)
    # V̇ = (T cos α − D)/m − g sin γ
    xdot[..., S.V] = (ld.thrust * cos_a - ld.drag) / m - g * np.sin(gamma)
    # α̇ = −(T sin α + L)/(mV) + Q + g cos γ / V
    xdot[..., S.ALPHA] = -(ld.thrust * sin_a + ld.lift) / (m * v) + q + g * np.cos(gamma) / v
    # θ̇ = Q
    xdot[..., S.THETA] = q
    n1, n2 = generalized_forces(alpha, u[..., U.ELEVATOR], vehicle)
    # right-hand sides of the η̈ equations before the η̈–η̈ coupling
    r1 = (-2.0 * fl.zeta1 * fl.omega1 * x[..., S.ETA1_DOT] - fl.omega1**2 * x[..., S.ETA1]
          + n1 - fl.psi1 * ld.moment / iyy)
    r2 = (-2.0 * fl.zeta2 * fl.omega2 * x[..., S.ETA2_DOT] - fl.omega2**2 * x[..., S.ETA2]
          + n2 - fl.psi2 * ld.moment / iyy)
    c = _coupling(vehicle)
    # [[1, c], [c, 1]] [η̈1, η̈2] = [r1, r2]
    eta1_dd = (r1 - c * r2) / (1.0 - c * c)
    eta2_dd = (r2 - c * r1) / (1.0 - c * c)
    # Iyy Q̇ = M + ψ1 η̈1 + ψ2 η̈2
    xdot[..., S.Q] = (ld.moment + fl.psi1 * eta1_dd + fl.psi2 * eta2_dd) / iyy
    xdot[..., S.ETA1] = x[..., S.ETA1_DOT]
    xdot[..., S.ETA1_DOT] = eta1_dd
    xdot[..., S.ETA2] = x[..., S.ETA2_DOT]
    xdot[..., S.ETA2_DOT] = eta2_dd
    return xdot


def specific_force_body(x, u, vehicle: VehicleParameters,
                        increments: Increments | None = None) -> np.ndarray:
    """What an accelerometer at the centre of mass reads, ft/s², body FRD (x fwd, z down).

    Thrust acts along body x; lift is normal to the velocity, drag opposite it:
        f_x = (T + L sin α − D cos α)/m,   f_y = 0,   f_z = −(L cos α + D sin α)/m.
    """
    ld = loads(x, u, vehicle, increments)
    alpha = x[..., S.ALPHA]
    m = vehicle.mass.mass
    sin_a, cos_a = np.sin(alpha), np.cos(alpha)
    fx = (ld.thrust + ld.lift * sin_a - ld.drag * cos_a) / m
    fz = -(ld.lift * cos_a + ld.drag * sin_a) / m
    return np.stack([fx, np.zeros_like(fx), fz], axis=-1)


def jacobians(x, u, vehicle: VehicleParameters, increments: Increments | None = None,
              increments_jacobian: Callable | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Analytic ∂F/∂x (..., 9, 9) and ∂F/∂u (..., 9, 2) of the published model.

    Derived by hand from the equations in the module docstring; checked against finite
    differences in tests/test_dynamics.py. With coefficient ``increments`` (as for
    :func:`derivative`), ``increments_jacobian(x, u)`` must give their partials
    (∂ΔC/∂x (..., 3, 9), ∂ΔC/∂u (..., 3, 2), rows ΔC_L, ΔC_D, ΔC_M); they enter L, D, M
    as q̄S ∂ΔC_L, q̄S ∂ΔC_D, q̄Sc̄ ∂ΔC_M (the q̄ partials already use the full C).
    """
    if (increments is None) != (increments_jacobian is None):
        raise ValueError("increments and increments_jacobian go together")
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    batch = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
    x = np.broadcast_to(x, batch + (N_STATES,))
    u = np.broadcast_to(u, batch + (N_INPUTS,))
    ld = loads(x, u, vehicle, increments)
    m, iyy, g = vehicle.mass.mass, vehicle.mass.pitch_inertia, vehicle.atmosphere.gravity
    geo, fl, hs = vehicle.geometry, vehicle.flex, vehicle.atmosphere.hs
    v, alpha, theta = x[..., S.V], x[..., S.ALPHA], x[..., S.THETA]
    phi, de = u[..., U.PHI], u[..., U.ELEVATOR]
    gamma = theta - alpha
    sg, cg = np.sin(gamma), np.cos(gamma)
    sa, ca = np.sin(alpha), np.cos(alpha)
    qs = ld.qbar * geo.reference_area
    qsc = qs * geo.mean_chord
    (dcl_da, dcd_da, dcm_da), (dcl_dde, dcd_dde, dcm_dde) = aerodynamics.coefficient_partials(
        alpha, de, vehicle.aero)
    dt_da, dt_dphi = propulsion.thrust_partials(alpha, phi, vehicle.thrust)
    # q̄ = ½ ρ0 e^{−(h−h0)/hs} V²  ⇒  ∂q̄/∂h = −q̄/hs, ∂q̄/∂V = 2q̄/V
    dqbar_dh = -ld.qbar / hs
    dqbar_dv = 2.0 * ld.qbar / v
    # L = q̄ S C_L, D = q̄ S C_D, M = z_T T + q̄ S c̄ C_M
    dl_dh, dl_dv = dqbar_dh * geo.reference_area * ld.cl, dqbar_dv * geo.reference_area * ld.cl
    dd_dh, dd_dv = dqbar_dh * geo.reference_area * ld.cd, dqbar_dv * geo.reference_area * ld.cd
    dl_da, dl_dde = qs * dcl_da, qs * dcl_dde
    dd_da, dd_dde = qs * dcd_da, qs * dcd_dde
    cm_area = geo.reference_area * geo.mean_chord * ld.cm
    dm_dh, dm_dv = dqbar_dh * cm_area, dqbar_dv * cm_area
    dm_da = geo.thrust_moment_arm * dt_da + qsc * dcm_da
    dm_dphi = geo.thrust_moment_arm * dt_dphi
    dm_dde = qsc * dcm_dde

    a = np.zeros(batch + (N_STATES, N_STATES))
    b = np.zeros(batch + (N_STATES, N_INPUTS))
    h_, v_, al_, th_, q_ = S.H, S.V, S.ALPHA, S.THETA, S.Q
    # ḣ = V sin γ
    a[..., h_, v_] = sg
    a[..., h_, al_] = -v * cg
    a[..., h_, th_] = v * cg
    # V̇ = (T cos α − D)/m − g sin γ
    a[..., v_, h_] = -dd_dh / m
    a[..., v_, v_] = -dd_dv / m
    a[..., v_, al_] = (dt_da * ca - ld.thrust * sa - dd_da) / m + g * cg
    a[..., v_, th_] = -g * cg
    b[..., v_, U.PHI] = dt_dphi * ca / m
    b[..., v_, U.ELEVATOR] = -dd_dde / m
    # α̇ = −(T sin α + L)/(mV) + Q + g cos γ / V
    a[..., al_, h_] = -dl_dh / (m * v)
    a[..., al_, v_] = ((ld.thrust * sa + ld.lift) / (m * v**2) - dl_dv / (m * v)
                       - g * cg / v**2)
    a[..., al_, al_] = -(dt_da * sa + ld.thrust * ca + dl_da) / (m * v) + g * sg / v
    a[..., al_, th_] = -g * sg / v
    a[..., al_, q_] = 1.0
    b[..., al_, U.PHI] = -dt_dphi * sa / (m * v)
    b[..., al_, U.ELEVATOR] = -dl_dde / (m * v)
    # θ̇ = Q
    a[..., th_, q_] = 1.0
    # Second-order block. ∂M/∂x and ∂M/∂u as rows:
    dm_x = np.zeros(batch + (N_STATES,))
    dm_x[..., h_], dm_x[..., v_], dm_x[..., al_] = dm_dh, dm_dv, dm_da
    dm_u = np.stack([dm_dphi, dm_dde], axis=-1)
    if increments_jacobian is not None:
        dc_x, dc_u = increments_jacobian(x, u)
        # V̇ row: −q̄S ∂ΔC_D/m;  α̇ row: −q̄S ∂ΔC_L/(mV);  M: + q̄Sc̄ ∂ΔC_M
        a[..., v_, :] -= (qs / m)[..., None] * dc_x[..., 1, :]
        b[..., v_, :] -= (qs / m)[..., None] * dc_u[..., 1, :]
        a[..., al_, :] -= (qs / (m * v))[..., None] * dc_x[..., 0, :]
        b[..., al_, :] -= (qs / (m * v))[..., None] * dc_u[..., 0, :]
        dm_x = dm_x + qsc[..., None] * dc_x[..., 2, :]
        dm_u = dm_u + qsc[..., None] * dc_u[..., 2, :]
    # r_i = −2ζ_iω_i η̇_i − ω_i² η_i + N_i − ψ_i M/Iyy
    r1_x = -fl.psi1 / iyy * dm_x
    r2_x = -fl.psi2 / iyy * dm_x
    r1_x[..., S.ETA1_DOT] += -2.0 * fl.zeta1 * fl.omega1
    r1_x[..., S.ETA1] += -fl.omega1**2
    r2_x[..., S.ETA2_DOT] += -2.0 * fl.zeta2 * fl.omega2
    r2_x[..., S.ETA2] += -fl.omega2**2
    r1_x[..., al_] += 2.0 * fl.N1_alpha2 * alpha + fl.N1_alpha
    r2_x[..., al_] += 2.0 * fl.N2_alpha2 * alpha + fl.N2_alpha
    r1_u = -fl.psi1 / iyy * dm_u
    r2_u = -fl.psi2 / iyy * dm_u
    r2_u[..., U.ELEVATOR] += fl.N2_de
    c = _coupling(vehicle)
    e1_x, e2_x = (r1_x - c * r2_x) / (1.0 - c * c), (r2_x - c * r1_x) / (1.0 - c * c)
    e1_u, e2_u = (r1_u - c * r2_u) / (1.0 - c * c), (r2_u - c * r1_u) / (1.0 - c * c)
    a[..., q_, :] = (dm_x + fl.psi1 * e1_x + fl.psi2 * e2_x) / iyy
    b[..., q_, :] = (dm_u + fl.psi1 * e1_u + fl.psi2 * e2_u) / iyy
    a[..., S.ETA1, S.ETA1_DOT] = 1.0
    a[..., S.ETA1_DOT, :] = e1_x
    b[..., S.ETA1_DOT, :] = e1_u
    a[..., S.ETA2, S.ETA2_DOT] = 1.0
    a[..., S.ETA2_DOT, :] = e2_x
    b[..., S.ETA2_DOT, :] = e2_u
    return a, b


# --------------------------------------------------------------------------- scalar fast form
#
# The plant integrates one 9-state vehicle at 500 Hz, four derivative evaluations per step:
# there a 9-element numpy array costs more in call overhead than in arithmetic. The functions
# below are the same equations over Python floats, written with the same IEEE operations in
# the same order as :func:`loads` / :func:`derivative` / :func:`specific_force_body`
# (Python float + − × ÷ equal numpy float64's; ``a**2`` is written ``a*a`` as numpy's
# ``power`` does it; ``math.exp``/``sin``/``cos`` and ``a**3`` agree with numpy's on this
# build, checked in tests/test_dynamics.py), so the plant's flight is bit-for-bit the one
# the clear form gives. The clear form stays the reference (trim, MPSP and tests use it).


class ScalarModel(NamedTuple):
    """A vehicle's constants as plain floats, computed once per vehicle (and hidden-effect
    set) for :func:`derivative_scalar`. Build it with :func:`scalar_model`.

    The optional increments are the hidden effects of :mod:`hil.effects` in their closed
    form ΔC_L = ``cl_alpha3``·α³, ΔC_D = 0, ΔC_M = ``cm_q``·Q·c̄/(2V) + ``cm_eta1``·η1 +
    ``cm_eta2``·η2 (``increments`` False: no increment is added, as ``increments=None``).
    """

    rho0: float
    h0: float
    hs: float
    gravity: float
    mass: float
    iyy: float
    area: float
    mean_chord: float  # c̄ (q̄S·c̄·C_M is formed in the clear form's order)
    z_t: float
    cl_alpha: float
    cl_de: float
    cl_0: float
    cd_alpha2: float
    cd_alpha: float
    cd_de2: float
    cd_de: float
    cd_0: float
    cm_alpha2: float
    cm_alpha: float
    cm_0: float
    cm_de: float
    beta1: float  # thrust fit β1…β8 (ThrustFit.beta)
    beta2: float
    beta3: float
    beta4: float
    beta5: float
    beta6: float
    beta7: float
    beta8: float
    psi1: float
    psi2: float
    damping1: float  # −2ζ1ω1
    stiffness1: float  # ω1²
    damping2: float  # −2ζ2ω2
    stiffness2: float  # ω2²
    n1_alpha2: float
    n1_alpha: float
    n1_0: float
    n2_alpha2: float
    n2_alpha: float
    n2_de: float
    n2_0: float
    coupling: float  # c = ψ1ψ2/Iyy
    one_minus_c2: float  # 1 − c²
    increments: bool = False
    cl_alpha3: float = 0.0
    cm_q: float = 0.0
    half_chord: float = 0.0
    cm_eta1: float = 0.0
    cm_eta2: float = 0.0


def scalar_model(vehicle: VehicleParameters, increment_coefficients=None) -> ScalarModel:
    """The :class:`ScalarModel` of ``vehicle``. ``increment_coefficients``, if given, is
    (CL_alpha3, CM_q, CM_eta1, CM_eta2) of the hidden effects (see :class:`ScalarModel`);
    None means no increments."""
    a, g, fl, at = vehicle.aero, vehicle.geometry, vehicle.flex, vehicle.atmosphere
    c = _coupling(vehicle)
    extra = {}
    if increment_coefficients is not None:
        cl_alpha3, cm_q, cm_eta1, cm_eta2 = increment_coefficients
        extra = dict(increments=True, cl_alpha3=float(cl_alpha3), cm_q=float(cm_q),
                     half_chord=0.5 * g.mean_chord, cm_eta1=float(cm_eta1),
                     cm_eta2=float(cm_eta2))
    return ScalarModel(
        rho0=at.rho0, h0=at.h0, hs=at.hs, gravity=at.gravity,
        mass=vehicle.mass.mass, iyy=vehicle.mass.pitch_inertia,
        area=g.reference_area, mean_chord=g.mean_chord, z_t=g.thrust_moment_arm,
        cl_alpha=a.CL_alpha, cl_de=a.CL_de, cl_0=a.CL_0,
        cd_alpha2=a.CD_alpha2, cd_alpha=a.CD_alpha, cd_de2=a.CD_de2, cd_de=a.CD_de,
        cd_0=a.CD_0, cm_alpha2=a.CM_alpha2, cm_alpha=a.CM_alpha, cm_0=a.CM_0, cm_de=a.CM_de,
        **{f"beta{i}": float(b) for i, b in enumerate(vehicle.thrust.beta, start=1)},
        psi1=fl.psi1, psi2=fl.psi2,
        damping1=-2.0 * fl.zeta1 * fl.omega1, stiffness1=fl.omega1**2,
        damping2=-2.0 * fl.zeta2 * fl.omega2, stiffness2=fl.omega2**2,
        n1_alpha2=fl.N1_alpha2, n1_alpha=fl.N1_alpha, n1_0=fl.N1_0,
        n2_alpha2=fl.N2_alpha2, n2_alpha=fl.N2_alpha, n2_de=fl.N2_de, n2_0=fl.N2_0,
        coupling=c, one_minus_c2=1.0 - c * c, **extra)


def loads_scalar(x, phi: float, de: float, k: ScalarModel):
    """(T, L, D, M) of :func:`loads` for one state: ``x`` a sequence of (at least) 9 floats in
    S order, Φ and δe floats. Same operations in the same order as the clear form."""
    (rho0, h0, hs, _, _, _, area, mean_chord, z_t, cl_alpha, cl_de, cl_0, cd_alpha2, cd_alpha,
     cd_de2, cd_de, cd_0, cm_alpha2, cm_alpha, cm_0, cm_de, b1, b2, b3, b4, b5, b6, b7, b8,
     _, _, _, _, _, _, _, _, _, _, _, _, _, _, _, increments, cl_alpha3, cm_q, half_chord,
     cm_eta1, cm_eta2) = k
    h, v, alpha = x[0], x[1], x[2]
    # q̄ = ½ ρ(h) V²,  ρ = ρ0 exp(−(h − h0)/hs)
    qbar = 0.5 * (rho0 * math.exp(-(h - h0) / hs)) * (v * v)
    a2 = alpha * alpha
    a3 = alpha**3
    # C_L, C_D, C_M of eq. (3)
    cl = cl_alpha * alpha + cl_de * de + cl_0
    cd = cd_alpha2 * a2 + cd_alpha * alpha + cd_de2 * (de * de) + cd_de * de + cd_0
    cm = cm_alpha2 * a2 + cm_alpha * alpha + cm_0 + cm_de * de
    if increments:
        # ΔC_L = C_L^α³ α³,  ΔC_D = 0,  ΔC_M = C_M,q Q c̄/(2V) + C_M^η1 η1 + C_M^η2 η2
        cl = cl + cl_alpha3 * a3
        cd = cd + 0.0 * alpha
        cm = cm + (cm_q * x[4] * half_chord / v + cm_eta1 * x[5] + cm_eta2 * x[7])
    # L = q̄ S C_L, D = q̄ S C_D, M_aero = q̄ S c̄ C_M
    qs = qbar * area
    # T = (β1Φ+β2)α³ + (β3Φ+β4)α² + (β5Φ+β6)α + (β7Φ+β8)
    thrust = ((b1 * phi + b2) * a3 + (b3 * phi + b4) * a2
              + (b5 * phi + b6) * alpha + (b7 * phi + b8))
    # M = z_T T + q̄ S c̄ C_M
    return thrust, qs * cl, qs * cd, z_t * thrust + qs * mean_chord * cm


def derivative_scalar(x, phi: float, de: float, k: ScalarModel) -> tuple:
    """ẋ of :func:`derivative` for one state, over Python floats: ``x`` a sequence of (at
    least) 9 floats in S order, inputs Φ and δe (as the aerodynamics sees them); returns a
    tuple of 9 floats. Bit-for-bit equal to the clear form (tests/test_dynamics.py).

    The loads are those of :func:`loads_scalar`, written out here (one call less: the
    plant evaluates this 2000 times per simulated second)."""
    (rho0, h0, hs, g, m, iyy, area, mean_chord, z_t, cl_alpha, cl_de, cl_0, cd_alpha2,
     cd_alpha, cd_de2, cd_de, cd_0, cm_alpha2, cm_alpha, cm_0, cm_de, b1, b2, b3, b4, b5, b6,
     b7, b8, psi1, psi2, damping1,
     stiffness1, damping2, stiffness2, n1_alpha2, n1_alpha, n1_0, n2_alpha2, n2_alpha, n2_de,
     n2_0, c, one_minus_c2, increments, cl_alpha3, cm_q, half_chord, cm_eta1, cm_eta2) = k
    h, v, alpha, theta, q = x[0], x[1], x[2], x[3], x[4]
    # --- loads, eqs. (2)-(3), as loads_scalar
    qbar = 0.5 * (rho0 * math.exp(-(h - h0) / hs)) * (v * v)
    a2 = alpha * alpha
    a3 = alpha**3
    cl = cl_alpha * alpha + cl_de * de + cl_0
    cd = cd_alpha2 * a2 + cd_alpha * alpha + cd_de2 * (de * de) + cd_de * de + cd_0
    cm = cm_alpha2 * a2 + cm_alpha * alpha + cm_0 + cm_de * de
    if increments:
        cl = cl + cl_alpha3 * a3
        cd = cd + 0.0 * alpha
        cm = cm + (cm_q * q * half_chord / v + cm_eta1 * x[5] + cm_eta2 * x[7])
    qs = qbar * area
    lift, drag = qs * cl, qs * cd
    thrust = ((b1 * phi + b2) * a3 + (b3 * phi + b4) * a2
              + (b5 * phi + b6) * alpha + (b7 * phi + b8))
    moment = z_t * thrust + qs * mean_chord * cm
    # --- equations of motion, eq. (1)
    gamma = theta - alpha
    sin_a, cos_a = math.sin(alpha), math.cos(alpha)
    sin_g = math.sin(gamma)
    # N1(α), N2(α, δe) of eq. (2)
    n1 = n1_alpha2 * a2 + n1_alpha * alpha + n1_0
    n2 = n2_alpha2 * a2 + n2_alpha * alpha + n2_de * de + n2_0
    # r_i = −2ζ_iω_i η̇_i − ω_i² η_i + N_i − ψ_i M/Iyy
    r1 = damping1 * x[6] - stiffness1 * x[5] + n1 - psi1 * moment / iyy
    r2 = damping2 * x[8] - stiffness2 * x[7] + n2 - psi2 * moment / iyy
    # [[1, c], [c, 1]] [η̈1, η̈2] = [r1, r2]
    eta1_dd = (r1 - c * r2) / one_minus_c2
    eta2_dd = (r2 - c * r1) / one_minus_c2
    return (
        v * sin_g,  # ḣ = V sin γ
        (thrust * cos_a - drag) / m - g * sin_g,  # V̇ = (T cos α − D)/m − g sin γ
        # α̇ = −(T sin α + L)/(mV) + Q + g cos γ / V
        -(thrust * sin_a + lift) / (m * v) + q + g * math.cos(gamma) / v,
        q,  # θ̇ = Q
        (moment + psi1 * eta1_dd + psi2 * eta2_dd) / iyy,  # Iyy Q̇ = M + ψ1η̈1 + ψ2η̈2
        x[6],  # η̇1
        eta1_dd,
        x[8],  # η̇2
        eta2_dd,
    )


def specific_force_scalar(x, phi: float, de: float, k: ScalarModel) -> tuple:
    """(f_x, f_y, f_z) of :func:`specific_force_body` for one state, over Python floats."""
    thrust, lift, drag, _ = loads_scalar(x, phi, de, k)
    alpha, m = x[2], k[4]  # k.mass
    sin_a, cos_a = math.sin(alpha), math.cos(alpha)
    return ((thrust + lift * sin_a - drag * cos_a) / m, 0.0, -(lift * cos_a + drag * sin_a) / m)


# --------------------------------------------------------------------------- compiled form
#
# The same scalar equations once more, compiled by numba (``cache=True``: compiled once per
# machine, loaded from the on-disk cache in later processes). :func:`derivative_scalar` is the
# reference; :func:`derivative_compiled` writes the same IEEE operations in the same order,
# so it gives the same floats, bit for bit (tests/test_dynamics.py). Two traps of numba are
# avoided by construction: ``alpha ** 3.0`` (a float exponent calls libm's ``pow``, as
# CPython's ``alpha**3`` does; numba's integer power multiplies instead and differs in the
# last bit on about a quarter of inputs), and no ``fastmath`` (no re-association, no fused
# multiply-add). ``math.exp``/``sin``/``cos`` call the same libm as CPython's ``math``.

from numba import njit  # noqa: E402  (a dependency; onboard/estimator.py uses it the same way)

#: The :class:`ScalarModel` fields in order, for :func:`scalar_model_array`.
SCALAR_MODEL_FIELDS = ScalarModel._fields


def scalar_model_array(model: ScalarModel) -> np.ndarray:
    """``model`` as a float64 array in :class:`ScalarModel` field order (``increments`` as
    1.0 / 0.0), the form :func:`derivative_compiled` reads. Read-only."""
    k = np.array([float(v) for v in model])
    k.flags.writeable = False
    return k


@njit(cache=True)
def derivative_compiled(x, phi, de, k, out):
    """:func:`derivative_scalar` compiled: ẋ of state ``x`` (a float64 array of at least 9
    elements in S order) at inputs Φ, δe (as the aerodynamics sees them) into ``out[0:9]``;
    ``k`` is :func:`scalar_model_array`. Same operations in the same order as the reference."""
    rho0, h0, hs, g, m, iyy, area, mean_chord, z_t = k[0], k[1], k[2], k[3], k[4], k[5], \
        k[6], k[7], k[8]
    cl_alpha, cl_de, cl_0, cd_alpha2, cd_alpha, cd_de2, cd_de, cd_0 = k[9], k[10], k[11], \
        k[12], k[13], k[14], k[15], k[16]
    cm_alpha2, cm_alpha, cm_0, cm_de = k[17], k[18], k[19], k[20]
    b1, b2, b3, b4, b5, b6, b7, b8 = k[21], k[22], k[23], k[24], k[25], k[26], k[27], k[28]
    psi1, psi2, damping1, stiffness1, damping2, stiffness2 = k[29], k[30], k[31], k[32], \
        k[33], k[34]
    n1_alpha2, n1_alpha, n1_0, n2_alpha2, n2_alpha, n2_de, n2_0 = k[35], k[36], k[37], \
        k[38], k[39], k[40], k[41]
    c, one_minus_c2 = k[42], k[43]
    h, v, alpha, theta, q = x[0], x[1], x[2], x[3], x[4]
    # --- loads, eqs. (2)-(3), as loads_scalar
    qbar = 0.5 * (rho0 * math.exp(-(h - h0) / hs)) * (v * v)
    a2 = alpha * alpha
    a3 = alpha ** 3.0  # libm pow, as CPython's alpha**3 (not numba's integer power)
    cl = cl_alpha * alpha + cl_de * de + cl_0
    cd = cd_alpha2 * a2 + cd_alpha * alpha + cd_de2 * (de * de) + cd_de * de + cd_0
    cm = cm_alpha2 * a2 + cm_alpha * alpha + cm_0 + cm_de * de
    if k[44] != 0.0:  # increments
        cl = cl + k[45] * a3
        cd = cd + 0.0 * alpha
        cm = cm + (k[46] * q * k[47] / v + k[48] * x[5] + k[49] * x[7])
    qs = qbar * area
    lift, drag = qs * cl, qs * cd
    thrust = ((b1 * phi + b2) * a3 + (b3 * phi + b4) * a2
              + (b5 * phi + b6) * alpha + (b7 * phi + b8))
    moment = z_t * thrust + qs * mean_chord * cm
    # --- equations of motion, eq. (1)
    gamma = theta - alpha
    sin_a, cos_a = math.sin(alpha), math.cos(alpha)
    sin_g = math.sin(gamma)
    n1 = n1_alpha2 * a2 + n1_alpha * alpha + n1_0
    n2 = n2_alpha2 * a2 + n2_alpha * alpha + n2_de * de + n2_0
    r1 = damping1 * x[6] - stiffness1 * x[5] + n1 - psi1 * moment / iyy
    r2 = damping2 * x[8] - stiffness2 * x[7] + n2 - psi2 * moment / iyy
    eta1_dd = (r1 - c * r2) / one_minus_c2
    eta2_dd = (r2 - c * r1) / one_minus_c2
    out[0] = v * sin_g
    out[1] = (thrust * cos_a - drag) / m - g * sin_g
    out[2] = -(thrust * sin_a + lift) / (m * v) + q + g * math.cos(gamma) / v
    out[3] = q
    out[4] = (moment + psi1 * eta1_dd + psi2 * eta2_dd) / iyy
    out[5] = x[6]
    out[6] = eta1_dd
    out[7] = x[8]
    out[8] = eta2_dd
