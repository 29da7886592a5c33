"""Unit conversion constants: the one table used at the SI boundary (:mod:`hil.wire`).

Internal units are US customary (ft, slug, s, lbf, rad, °R) per foot of span, as the
published model (Parker et al., JGCD 2007) is written. All factors are exact by definition
(NIST SP 811) except where noted.
"""

from __future__ import annotations

import math

#: metres per foot (exact).
M_PER_FT = 0.3048
#: kilograms per slug (= lbf·s²/ft; 1 lbf = 4.4482216152605 N exactly).
N_PER_LBF = 4.4482216152605
KG_PER_SLUG = N_PER_LBF / M_PER_FT  # 14.593902937...
#: pascals per pound-force per square foot.
PA_PER_PSF = N_PER_LBF / M_PER_FT**2  # 47.880258...
#: pascals per hectopascal (MAVLink pressures are in hPa).
PA_PER_HPA = 100.0
#: kelvin per degree Rankine (exact).
K_PER_RANKINE = 5.0 / 9.0
#: kelvin at 0 °C.
ZERO_CELSIUS_K = 273.15
#: radians per degree.
RAD_PER_DEG = math.pi / 180.0
#: microseconds per second (MAVLink time stamps are uint64 µs).
US_PER_S = 1_000_000


def ft_to_m(value_ft):
    """Length, ft → m."""
    return value_ft * M_PER_FT


def m_to_ft(value_m):
    """Length, m → ft."""
    return value_m / M_PER_FT


def psf_to_hpa(value_psf):
    """Pressure, lbf/ft² → hPa."""
    return value_psf * PA_PER_PSF / PA_PER_HPA


def hpa_to_psf(value_hpa):
    """Pressure, hPa → lbf/ft²."""
    return value_hpa * PA_PER_HPA / PA_PER_PSF


def rankine_to_celsius(value_r):
    """Temperature, °R → °C."""
    return value_r * K_PER_RANKINE - ZERO_CELSIUS_K


def celsius_to_rankine(value_c):
    """Temperature, °C → °R."""
    return (value_c + ZERO_CELSIUS_K) / K_PER_RANKINE


def s_to_us(t_s: float) -> int:
    """Simulation time, s → integer µs (rounded to nearest)."""
    return int(round(t_s * US_PER_S))


def us_to_s(t_us: int) -> float:
    """Simulation time, integer µs → s."""
    return t_us / US_PER_S
