"""Atmosphere and air-data relations against published values and their own inverses."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil import atmosphere as atm_mod
from hil.atmosphere import (
    density,
    density_derivative,
    dynamic_pressure,
    mach,
    mach_from_pitot,
    pitot_pressure,
    pressure_altitude,
    speed_of_sound,
    static_pressure,
    temperature,
)
from hil.parameters import AtmosphereParameters
from hil.units import PA_PER_PSF

ATM = AtmosphereParameters()
GAMMA = 1.4


def us1976_pressure_pa(h_geopotential_m: float) -> float:
    """1976 US standard atmosphere, layer 20–32 km geopotential (lapse +1 K/km).

    p = p_b (T_b/T)^(g0 M0/(R* L)), p_b = 5474.889 Pa and T_b = 216.65 K at H_b = 20 km
    (U.S. Standard Atmosphere 1976, Table 4 and eq. 33a).
    """
    t_b, p_b, lapse = 216.65, 5474.889, 0.001
    exponent = 9.80665 * 0.0289644 / (8.31432 * lapse)
    t = t_b + lapse * (h_geopotential_m - 20_000.0)
    return p_b * (t_b / t) ** exponent


def test_density_reference_value():
    assert density(85_000.0, ATM) == pytest.approx(6.7429e-5, rel=1e-12)
    # One scale height up, density falls by e.
    assert density(85_000.0 + ATM.hs, ATM) == pytest.approx(6.7429e-5 / math.e, rel=1e-12)


def test_density_derivative_matches_finite_difference():
    h = np.array([60_000.0, 85_000.0, 110_000.0])
    step = 1.0
    fd = (density(h + step, ATM) - density(h - step, ATM)) / (2 * step)
    np.testing.assert_allclose(density_derivative(h, ATM), fd, rtol=1e-7)


def test_dynamic_pressure_at_trim_is_2000_psf():
    assert dynamic_pressure(85_000.0, 7702.08, ATM) == pytest.approx(2000.0, rel=1e-3)


def test_static_pressure_close_to_1976_standard_atmosphere():
    p_psf = static_pressure(85_000.0, ATM)
    assert p_psf == pytest.approx(46.3, abs=0.05)
    z_m = 85_000.0 * 0.3048  # geometric altitude
    earth_radius_m = 6_356_766.0  # 1976 standard, eq. 18: H = r0 z/(r0 + z)
    reference_pa = us1976_pressure_pa(earth_radius_m * z_m / (earth_radius_m + z_m))
    assert reference_pa == pytest.approx(2216.0, rel=5e-3)
    assert p_psf * PA_PER_PSF == pytest.approx(reference_pa, rel=0.02)


def test_isothermal_temperature_and_speed_of_sound():
    t = temperature(85_000.0, ATM)
    assert t == pytest.approx(ATM.gravity * ATM.hs / 1716.49)
    assert t * 5.0 / 9.0 == pytest.approx(222.4, abs=0.1)  # K
    assert speed_of_sound(85_000.0, ATM) == pytest.approx(math.sqrt(1.4 * 1716.49 * t))
    assert mach(7702.08, 85_000.0, ATM) == pytest.approx(7702.08 / math.sqrt(1.4 * 1716.49 * t))
    # Temperature is returned with the shape of h.
    assert np.shape(temperature(np.zeros(4), ATM)) == (4,)


def test_hydrostatic_balance():
    """dp/dh = −ρ g: the pressure law is the one the density law implies."""
    h = np.array([70_000.0, 85_000.0, 100_000.0])
    dp = (static_pressure(h + 0.5, ATM) - static_pressure(h - 0.5, ATM)) / 1.0
    np.testing.assert_allclose(dp, -density(h, ATM) * ATM.gravity, rtol=1e-7)


@given(st.floats(min_value=-10_000.0, max_value=300_000.0, allow_nan=False))
def test_pressure_altitude_inverts_static_pressure(h):
    assert pressure_altitude(static_pressure(h, ATM), ATM) == pytest.approx(h, abs=1e-6)


def test_pressure_altitude_of_non_positive_pressure_is_nan():
    assert math.isnan(pressure_altitude(0.0, ATM))
    assert math.isnan(pressure_altitude(-1.0, ATM))


def test_pitot_known_value_mach_2():
    # Normal-shock tables (NACA 1135, γ = 1.4): p02/p1 = 5.6404 at M1 = 2.
    assert pitot_pressure(2.0, 1.0) == pytest.approx(5.6404, abs=5e-4)


def test_pitot_subsonic_is_isentropic():
    for m in (0.0, 0.3, 0.8):
        assert pitot_pressure(m, 1.0) == pytest.approx((1 + 0.2 * m * m) ** 3.5)


def test_pitot_continuous_at_mach_1():
    isentropic_sonic = 1.2**3.5  # 1.8929
    below = pitot_pressure(1.0 - 1e-9, 1.0)
    above = pitot_pressure(1.0 + 1e-9, 1.0)
    assert below == pytest.approx(isentropic_sonic, rel=1e-7)
    assert above == pytest.approx(isentropic_sonic, rel=1e-7)


def test_pitot_scales_with_static_pressure_and_broadcasts():
    m = np.array([0.5, 2.0, 7.85])
    np.testing.assert_allclose(pitot_pressure(m, 46.3), 46.3 * pitot_pressure(m, 1.0))
    assert isinstance(pitot_pressure(2.0, 1.0), float)


def test_mach_from_pitot_inverts_over_envelope_vectorised():
    m = np.linspace(0.1, 15.0, 1001)
    p_static = 46.3
    np.testing.assert_allclose(mach_from_pitot(pitot_pressure(m, p_static), p_static), m,
                               rtol=1e-10)


@given(st.floats(min_value=0.1, max_value=15.0), st.floats(min_value=1.0, max_value=3000.0))
def test_mach_from_pitot_inverts_scalar(m, p_static):
    assert mach_from_pitot(pitot_pressure(m, p_static), p_static) == pytest.approx(m, rel=1e-9)


def test_mach_from_pitot_degenerate_inputs():
    assert mach_from_pitot(0.9, 1.0) == 0.0  # below static (noise at rest): M = 0
    assert math.isnan(mach_from_pitot(1.0, 0.0))
    assert math.isnan(mach_from_pitot(float("nan"), 1.0))
    assert mach_from_pitot(1e12, 1.0) > 100.0  # huge ratio still bracketed


def test_core_module_imports_no_wall_clock_or_sockets():
    source = open(atm_mod.__file__, encoding="utf-8").read()
    for forbidden in ("import time", "import socket", "pymavlink"):
        assert forbidden not in source


def test_scalar_forms_equal_the_array_forms():
    """The sensors' float forms give the array forms' values bit for bit."""
    atm = AtmosphereParameters()
    rng = np.random.default_rng(11)
    h = rng.uniform(0.0, 200_000.0, 2001)
    m = np.concatenate([rng.uniform(0.0, 1.0, 500), [1.0], rng.uniform(1.0, 20.0, 1500)])
    p = np.concatenate([rng.uniform(1.0, 3000.0, 1990), [0.0, -1.0, math.nan, math.inf] * 2,
                        [1e-300, 1e300]])
    a = atm_mod.speed_of_sound_scalar(atm)
    assert a == atm_mod.speed_of_sound(85_000.0, atm)
    for hi, mi in zip(h.tolist(), m.tolist(), strict=True):
        assert atm_mod.static_pressure_scalar(hi, atm) == static_pressure(hi, atm)
        assert mach(7700.0, hi, atm) == 7700.0 / a
        assert atm_mod.pitot_pressure_scalar(mi, 46.3) == pitot_pressure(mi, 46.3)
    for pi in p.tolist():
        expected = pressure_altitude(pi, atm)
        got = atm_mod.pressure_altitude_scalar(pi, atm)
        assert got == expected or (math.isnan(got) and math.isnan(expected))
