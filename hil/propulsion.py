"""Scramjet thrust fit of the published model, eq. (2) of Zhang et al. 2024 [P07].

T = C_T^α³ α³ + C_T^α² α² + C_T^α α + C_T^0, with C_T^α³ = β1Φ+β2, C_T^α² = β3Φ+β4,
C_T^α = β5Φ+β6, C_T^0 = β7Φ+β8. T in lbf per ft of span, α in rad, Φ dimensionless.
Broadcasts over leading axes.
"""

from __future__ import annotations

from hil.parameters import ThrustFit


def thrust(alpha, phi, fit: ThrustFit):
    """Thrust T(α, Φ), lbf/ft."""
    b = fit.beta
    return ((b[0] * phi + b[1]) * alpha**3 + (b[2] * phi + b[3]) * alpha**2
            + (b[4] * phi + b[5]) * alpha + (b[6] * phi + b[7]))


def thrust_partials(alpha, phi, fit: ThrustFit):
    """(∂T/∂α, ∂T/∂Φ), lbf/ft per rad and per unit Φ."""
    b = fit.beta
    dt_da = (3.0 * (b[0] * phi + b[1]) * alpha**2 + 2.0 * (b[2] * phi + b[3]) * alpha
             + (b[4] * phi + b[5]))
    dt_dphi = b[0] * alpha**3 + b[2] * alpha**2 + b[4] * alpha + b[6]
    return dt_da, dt_dphi
