"""Aerodynamic coefficients and forces of the published model, eqs. (2)-(3) of Zhang et al. 2024.

α, δe in rad; q̄ in lbf/ft²; forces in lbf per ft of span, moment in lbf·ft per ft.
All functions broadcast over leading array axes.
"""

from __future__ import annotations

from hil.parameters import AeroCoefficients, Geometry


def lift_coefficient(alpha, elevator, c: AeroCoefficients):
    """C_L = C_L^α α + C_L^δe δe + C_L^0."""
    return c.CL_alpha * alpha + c.CL_de * elevator + c.CL_0


def drag_coefficient(alpha, elevator, c: AeroCoefficients):
    """C_D = C_D^α² α² + C_D^α α + C_D^δe² δe² + C_D^δe δe + C_D^0."""
    return (c.CD_alpha2 * alpha**2 + c.CD_alpha * alpha + c.CD_de2 * elevator**2
            + c.CD_de * elevator + c.CD_0)


def moment_coefficient(alpha, elevator, c: AeroCoefficients):
    """C_M = C_M,α(α) + C_M,δe(δe) = C_M^α² α² + C_M^α α + C_M^0 + c_e δe."""
    return c.CM_alpha2 * alpha**2 + c.CM_alpha * alpha + c.CM_0 + c.CM_de * elevator


def coefficients(alpha, elevator, c: AeroCoefficients):
    """(C_L, C_D, C_M) at (α, δe)."""
    return (lift_coefficient(alpha, elevator, c), drag_coefficient(alpha, elevator, c),
            moment_coefficient(alpha, elevator, c))


def coefficient_partials(alpha, elevator, c: AeroCoefficients):
    """∂/∂α and ∂/∂δe of (C_L, C_D, C_M): returns ((dCL_da, dCD_da, dCM_da), (…_dde))."""
    dcl_da = c.CL_alpha + 0.0 * alpha
    dcd_da = 2.0 * c.CD_alpha2 * alpha + c.CD_alpha
    dcm_da = 2.0 * c.CM_alpha2 * alpha + c.CM_alpha
    dcl_dde = c.CL_de + 0.0 * elevator
    dcd_dde = 2.0 * c.CD_de2 * elevator + c.CD_de
    dcm_dde = c.CM_de + 0.0 * elevator
    return (dcl_da, dcd_da, dcm_da), (dcl_dde, dcd_dde, dcm_dde)


def forces(qbar, cl, cd, cm, geometry: Geometry):
    """Lift L = q̄ S C_L, drag D = q̄ S C_D and aerodynamic moment q̄ S c̄ C_M."""
    qs = qbar * geometry.reference_area
    return qs * cl, qs * cd, qs * geometry.mean_chord * cm
