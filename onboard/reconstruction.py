"""Forces, moment and coefficient "measurements" from flight data (Zhang et al. 2024, §3.1).

The paper's Figure 1: the accelerometer gives the resultant (non-gravitational) force, the
attitude gives its direction relative to the velocity, the engine model gives the thrust, and
together they give lift, drag and pitching moment; dividing by q̄S (q̄Sc̄) gives the
coefficient values that the twin's least squares fits (§3.3, ϝ_L = 2L/(ρV²S) etc.).

Inputs (internal units: ft, slug, s, lbf, rad, per foot of span): α, h, V and Q̇ from the
estimator, the measured specific force f_b (body FRD, ft/s²) and the measured engine Φ. The
published model supplies m, Iyy, S, c̄, z_T, ρ(h) and the thrust fit T(α, Φ)
(:func:`hil.propulsion.thrust`): what a flight computer knows. The aerodynamic coefficients
of the model are *not* used: they are what is being measured.

Inverting the accelerometer model of :func:`hil.dynamics.specific_force_body`,

    m f_x = T + L sin α − D cos α,      m f_z = −(L cos α + D sin α),

(thrust along body x, lift normal to the velocity, drag against it) gives

    L = m (f_x sin α − f_z cos α) − T sin α,
    D = −m (f_x cos α + f_z sin α) + T cos α,

and the pitch equation Iyy Q̇ = z_T T + M_aero + ψ1 η̈1 + ψ2 η̈2 of eq. (1) gives

    M_aero = Iyy Q̇ − z_T T.

The flexible term ψ1η̈1 + ψ2η̈2 is unknown to the flight computer (the modal states are not
measured and the modal data are not public) and is dropped. It is small: on the paper scenario
flown by ``tools.responder`` its share of Q̇ is 2.1e-4 rad/s² RMS (5.7e-4 at most), 0.3 % of the
RMS aerodynamic moment, below the Q̇ estimation error (6.5e-3 rad/s² RMS). Then, with
q̄ = ½ ρ(h) V²,

    C_L = L/(q̄ S),   C_D = D/(q̄ S),   C_M = M_aero/(q̄ S c̄).

Everything broadcasts over leading array axes (a whole data window in one call).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil import atmosphere, propulsion
from hil.parameters import VehicleParameters, nominal

__all__ = ["AeroReconstruction", "reconstruct", "reconstruct_estimate"]


@dataclass(frozen=True)
class AeroReconstruction:
    """Reconstructed loads and coefficients (arrays of the broadcast shape, or floats).

    Units: q̄ lbf/ft²; T, L, D lbf/ft; moments lbf·ft/ft; coefficients dimensionless.
    ``moment`` is the total rigid pitching moment Iyy·Q̇ = z_T T + M_aero.
    """

    qbar: np.ndarray
    thrust: np.ndarray
    lift: np.ndarray
    drag: np.ndarray
    moment: np.ndarray
    aero_moment: np.ndarray
    cl: np.ndarray
    cd: np.ndarray
    cm: np.ndarray


def reconstruct(alpha, h, V, qdot, specific_force_b, phi,
                vehicle: VehicleParameters | None = None) -> AeroReconstruction:
    """L, D, M_aero and C_L, C_D, C_M from α (rad), h (ft), V (ft/s), Q̇ (rad/s²), the
    specific force f_b (..., 3) ft/s² (body FRD; f_y unused) and the engine Φ.

    ``vehicle`` defaults to the published model :func:`hil.parameters.nominal`; only its
    mass, geometry, atmosphere and thrust fit are used.
    """
    vehicle = vehicle if vehicle is not None else nominal()
    alpha = np.asarray(alpha, dtype=float)
    f = np.asarray(specific_force_b, dtype=float)
    if f.shape[-1:] != (3,):
        raise ValueError(f"specific_force_b must have a last axis of 3, got shape {f.shape}")
    fx, fz = f[..., 0], f[..., 2]
    m, iyy = vehicle.mass.mass, vehicle.mass.pitch_inertia
    geo = vehicle.geometry
    sin_a, cos_a = np.sin(alpha), np.cos(alpha)
    # q̄ = ½ ρ(h) V²
    qbar = 0.5 * np.asarray(atmosphere.density(h, vehicle.atmosphere)) * np.asarray(V, float)**2
    # T = T(α, Φ), published thrust fit
    thrust = np.asarray(propulsion.thrust(alpha, np.asarray(phi, dtype=float), vehicle.thrust))
    # L = m (f_x sin α − f_z cos α) − T sin α
    lift = m * (fx * sin_a - fz * cos_a) - thrust * sin_a
    # D = −m (f_x cos α + f_z sin α) + T cos α
    drag = -m * (fx * cos_a + fz * sin_a) + thrust * cos_a
    # Iyy Q̇ = z_T T + M_aero   (flexible ψ η̈ terms dropped)
    moment = iyy * np.asarray(qdot, dtype=float)
    aero_moment = moment - geo.thrust_moment_arm * thrust
    qs = qbar * geo.reference_area
    # C_L = L/(q̄S), C_D = D/(q̄S), C_M = M_aero/(q̄Sc̄)
    return AeroReconstruction(qbar=qbar, thrust=thrust, lift=lift, drag=drag, moment=moment,
                              aero_moment=aero_moment, cl=lift / qs, cd=drag / qs,
                              cm=aero_moment / (qs * geo.mean_chord))


def reconstruct_estimate(estimate, vehicle: VehicleParameters | None = None,
                         specific_force_b=None, phi=None) -> AeroReconstruction:
    """:func:`reconstruct` at an :class:`onboard.estimator.Estimate`.

    By default the estimate's (smoothed, bias-corrected) specific force and its last accepted
    Φ are used; pass ``specific_force_b`` (e.g. the raw accelerometer sample) or ``phi`` to
    override them.
    """
    f = estimate.specific_force_b if specific_force_b is None else specific_force_b
    p = estimate.phi if phi is None else phi
    return reconstruct(estimate.alpha, estimate.h, estimate.V, estimate.qdot, f, p, vehicle)
