"""Atmosphere and air-data relations, internal units (ft, slug, s, lbf, °R).

Density is the published exponential law of Parker et al. (JGCD 2007), as used in eq. (2) of
Zhang et al. 2024:

    ρ(h) = ρ0 · exp(−(h − h0)/hs)                                  [slug/ft³]

The published model gives density only. For air data we use the isothermal atmosphere that
this law implies (ASSUMED; see :class:`hil.parameters.AtmosphereParameters`): hydrostatic
balance dp/dh = −ρ g together with p = ρ R T gives an exponential density of scale height
hs = R T / g, hence

    T = g · hs / R                      (≈ 400.3 °R, 222.4 K)      [°R]
    p(h) = ρ(h) · R · T = ρ(h) · g · hs (≈ 46.3 psf at h0)         [lbf/ft²]

The 1976 US standard atmosphere gives 2216 Pa (46.28 psf) at 85 000 ft; the isothermal model
is within 0.1 % there and drifts away from it far from h0.

Pitot pressure (total pressure measured by a pitot probe) uses the isentropic relation for
M ≤ 1 and the Rayleigh pitot formula (total pressure behind a normal shock) for M > 1, with
γ = 1.4 (calorically perfect air; NACA Report 1135, eqs. (44) and (100)):

    M ≤ 1:  p_t/p = (1 + (γ−1)/2 · M²)^(γ/(γ−1))
    M > 1:  p_t/p = [(γ+1)² M² / (4γM² − 2(γ−1))]^(γ/(γ−1)) · (2γM² − (γ−1))/(γ+1)

All functions accept floats or numpy arrays (broadcast elementwise) and return a float for
scalar input, an array otherwise.
"""

from __future__ import annotations

import math

import numpy as np

from hil.parameters import GAMMA_AIR, GAS_CONSTANT_AIR, AtmosphereParameters

__all__ = [
    "density",
    "density_derivative",
    "dynamic_pressure",
    "mach",
    "mach_from_pitot",
    "pitot_pressure",
    "pressure_altitude",
    "speed_of_sound",
    "static_pressure",
    "temperature",
]

#: Bisection iterations in :func:`mach_from_pitot`: the bracket [1, 2^k] halves each time,
#: so 80 iterations reach float64 resolution for any M below 1e6.
_BISECTION_ITERATIONS = 80


def _out(value):
    """Return a Python float for 0-d results, the array otherwise."""
    value = np.asarray(value, dtype=float)
    return float(value) if value.ndim == 0 else value


def density(h, atm: AtmosphereParameters):
    """Air density ρ(h) = ρ0·exp(−(h − h0)/hs), slug/ft³; ``h`` in ft. [P07]"""
    h = np.asarray(h, dtype=float)
    return _out(atm.rho0 * np.exp(-(h - atm.h0) / atm.hs))


def density_derivative(h, atm: AtmosphereParameters):
    """dρ/dh = −ρ(h)/hs, slug/ft⁴; ``h`` in ft."""
    return _out(-np.asarray(density(h, atm)) / atm.hs)


def temperature(h, atm: AtmosphereParameters):
    """Static temperature T = g·hs/R of the isothermal atmosphere, °R (ASSUMED model).

    Independent of ``h``; returned with the shape of ``h``.
    """
    h = np.asarray(h, dtype=float)
    return _out(np.full_like(h, atm.temperature))


def static_pressure(h, atm: AtmosphereParameters):
    """Static pressure p(h) = ρ(h)·g·hs, lbf/ft² (psf); ``h`` in ft (isothermal, ASSUMED)."""
    return _out(np.asarray(density(h, atm)) * atm.gravity * atm.hs)


def pressure_altitude(p, atm: AtmosphereParameters):
    """Altitude whose static pressure is ``p`` (psf): h = h0 − hs·ln(p/p0), ft.

    Exact inverse of :func:`static_pressure`, with p0 = ρ0·g·hs. Non-positive ``p`` gives nan.
    """
    p = np.asarray(p, dtype=float)
    p0 = atm.rho0 * atm.gravity * atm.hs
    with np.errstate(divide="ignore", invalid="ignore"):
        h = atm.h0 - atm.hs * np.log(np.where(p > 0.0, p, np.nan) / p0)
    return _out(h)


def speed_of_sound(h, atm: AtmosphereParameters):
    """a = sqrt(γ·R·T), ft/s; with R = GAS_CONSTANT_AIR ft·lbf/(slug·°R), γ = GAMMA_AIR."""
    return _out(np.sqrt(GAMMA_AIR * GAS_CONSTANT_AIR * np.asarray(temperature(h, atm))))


def mach(V, h, atm: AtmosphereParameters):
    """Mach number M = V/a(h); ``V`` in ft/s, ``h`` in ft."""
    return _out(np.asarray(V, dtype=float) / np.asarray(speed_of_sound(h, atm)))


def dynamic_pressure(h, V, atm: AtmosphereParameters):
    """q̄ = ½·ρ(h)·V², lbf/ft²; ``h`` in ft, ``V`` in ft/s. Eq. (2) of [Z24]."""
    V = np.asarray(V, dtype=float)
    return _out(0.5 * np.asarray(density(h, atm)) * V * V)


def _pitot_ratio(M, gamma: float = GAMMA_AIR) -> np.ndarray:
    """p_t/p for Mach ``M`` (array): isentropic below M = 1, Rayleigh pitot above."""
    M = np.asarray(M, dtype=float)
    g = gamma
    e = g / (g - 1.0)
    m2 = M * M
    # Isentropic total pressure (NACA 1135 eq. 44): p0/p = (1 + (γ−1)/2·M²)^(γ/(γ−1)).
    subsonic = (1.0 + 0.5 * (g - 1.0) * m2) ** e
    # Rayleigh pitot formula (NACA 1135 eq. 100), evaluated only where M > 1.
    m2s = np.where(M > 1.0, m2, 1.0)
    supersonic = ((g + 1.0) ** 2 * m2s / (4.0 * g * m2s - 2.0 * (g - 1.0))) ** e * (
        (2.0 * g * m2s - (g - 1.0)) / (g + 1.0)
    )
    return np.where(M > 1.0, supersonic, subsonic)


def pitot_pressure(mach_number, p_static):
    """Pitot (total) pressure p_t, same units as ``p_static`` (psf inside the project).

    Isentropic for M ≤ 1, Rayleigh pitot formula (behind a normal shock) for M > 1, γ = 1.4;
    the two agree at M = 1 (p_t/p = 1.8929). See the module docstring for the equations.
    """
    ratio = _pitot_ratio(mach_number)
    return _out(ratio * np.asarray(p_static, dtype=float))


def mach_from_pitot(p_pitot, p_static):
    """Inverse of :func:`pitot_pressure`: Mach from pitot (total) and static pressure.

    Subsonic branch (p_t/p ≤ 1.8929) in closed form,
    M = sqrt(2/(γ−1)·((p_t/p)^((γ−1)/γ) − 1)); supersonic branch by bisection on M, which is
    robust because p_t/p is strictly increasing in M. A ratio ≤ 1 (for example noise at zero
    airspeed) gives M = 0; non-finite or non-positive static pressure gives nan.
    Works elementwise on arrays.
    """
    p_pitot = np.asarray(p_pitot, dtype=float)
    p_static = np.asarray(p_static, dtype=float)
    g = GAMMA_AIR
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = p_pitot / np.where(p_static > 0.0, p_static, np.nan)
    ratio, _ = np.broadcast_arrays(ratio, p_pitot)
    ratio = np.array(ratio, dtype=float)
    valid = np.isfinite(ratio)
    r = np.where(valid, np.maximum(ratio, 1.0), 1.0)

    ratio_sonic = float(_pitot_ratio(1.0))
    # Subsonic closed form of the isentropic relation.
    m_sub = np.sqrt(2.0 / (g - 1.0) * (r ** ((g - 1.0) / g) - 1.0))

    # Supersonic: bracket [1, hi] with hi doubled until p_t/p(hi) ≥ r, then bisect.
    sup = r > ratio_sonic
    lo = np.ones_like(r)
    hi = np.full_like(r, 2.0)
    for _ in range(64):
        short = sup & (_pitot_ratio(hi) < r)
        if not short.any():
            break
        lo = np.where(short, hi, lo)
        hi = np.where(short, 2.0 * hi, hi)
    for _ in range(_BISECTION_ITERATIONS):
        mid = 0.5 * (lo + hi)
        below = _pitot_ratio(mid) < r
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    m_sup = 0.5 * (lo + hi)

    result = np.where(sup, m_sup, m_sub)
    result = np.where(valid, result, np.nan)
    return _out(result)


# --------------------------------------------------------------------------- scalar fast forms
#
# The plant's sensors evaluate these once per frame on one altitude: the float forms below
# are the same equations with the same IEEE operations in the same order as the array forms
# above (``math.exp``/``log``/``sqrt`` and ``**`` agree with numpy's on this build; checked
# against the array forms in tests/test_atmosphere.py).


def static_pressure_scalar(h: float, atm: AtmosphereParameters) -> float:
    """:func:`static_pressure` for one float altitude (ft): p = ρ0·exp(−(h − h0)/hs)·g·hs."""
    return atm.rho0 * math.exp(-(h - atm.h0) / atm.hs) * atm.gravity * atm.hs


def speed_of_sound_scalar(atm: AtmosphereParameters) -> float:
    """:func:`speed_of_sound` of the isothermal atmosphere, ft/s (independent of h)."""
    return math.sqrt(GAMMA_AIR * GAS_CONSTANT_AIR * atm.temperature)


def pitot_pressure_scalar(mach_number: float, p_static: float) -> float:
    """:func:`pitot_pressure` for one float Mach number and static pressure."""
    g = GAMMA_AIR
    e = g / (g - 1.0)
    m2 = mach_number * mach_number
    if mach_number > 1.0:
        # Rayleigh pitot formula (NACA 1135 eq. 100)
        ratio = ((g + 1.0) ** 2 * m2 / (4.0 * g * m2 - 2.0 * (g - 1.0))) ** e * (
            (2.0 * g * m2 - (g - 1.0)) / (g + 1.0))
    else:
        # isentropic (NACA 1135 eq. 44)
        ratio = (1.0 + 0.5 * (g - 1.0) * m2) ** e
    return ratio * p_static


def pressure_altitude_scalar(p: float, atm: AtmosphereParameters) -> float:
    """:func:`pressure_altitude` for one float pressure (psf); non-positive or nan p → nan."""
    if not p > 0.0:
        return math.nan
    p0 = atm.rho0 * atm.gravity * atm.hs
    return atm.h0 - atm.hs * math.log(p / p0)
