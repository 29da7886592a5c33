"""Trim against the reference values of DESIGN §2, in internal and in SI units."""

import json
import math
import subprocess
import sys

import pytest

from hil import dynamics, trim, units
from hil.parameters import nominal
from hil.state import S, U

H0, V0 = 85_000.0, 7702.08


def test_nominal_trim_matches_design_brief():
    r = trim.trim(H0, V0, nominal())
    assert r.success
    assert math.degrees(r.state[S.ALPHA]) == pytest.approx(1.644, abs=0.001)
    assert r.inputs[U.PHI] == pytest.approx(0.268, abs=0.0005)
    assert math.degrees(r.inputs[U.ELEVATOR]) == pytest.approx(12.54, abs=0.005)
    assert r.thrust == pytest.approx(1801, abs=1)
    assert r.state[S.THETA] == pytest.approx(r.state[S.ALPHA])  # level: γ = 0


def test_table1_fault_trim_matches_design_brief():
    v = nominal()
    r = trim.trim(H0, V0, v.with_aero(v.aero.scaled(0.6)))
    assert r.success
    assert math.degrees(r.state[S.ALPHA]) == pytest.approx(3.23, abs=0.005)
    assert r.inputs[U.PHI] == pytest.approx(0.270, abs=0.0005)
    assert math.degrees(r.inputs[U.ELEVATOR]) == pytest.approx(16.8, abs=0.05)


def test_trim_in_si_units_balances_forces():
    """Redo the force balance of the trim in SI: a slug/kg slip in mass or thrust shows here.

    Per unit span: mass kg/m, area m²/m, forces N/m, moment N·m/m.
    """
    v = nominal()
    r = trim.trim(H0, V0, v)
    ld = dynamics.loads(r.state, r.inputs, v)
    per_span = 1.0 / units.M_PER_FT
    mass_si = v.mass.mass * units.KG_PER_SLUG * per_span  # kg/m
    g_si = v.atmosphere.gravity * units.M_PER_FT  # m/s²
    rho_si = 6.7429e-5 * units.KG_PER_SLUG / units.M_PER_FT**3  # kg/m³ at 85 000 ft
    speed_si = V0 * units.M_PER_FT
    qbar_si = 0.5 * rho_si * speed_si**2
    assert qbar_si == pytest.approx(float(ld.qbar) * units.PA_PER_PSF, rel=1e-12)
    area_si = v.geometry.reference_area * units.M_PER_FT**2 * per_span  # m²/m
    chord_si = v.geometry.mean_chord * units.M_PER_FT
    thrust_si = r.thrust * units.N_PER_LBF * per_span  # N/m
    alpha = r.state[S.ALPHA]
    lift_si = qbar_si * area_si * float(ld.cl)
    drag_si = qbar_si * area_si * float(ld.cd)
    # level trim: T sin α + L = m g and T cos α = D
    assert thrust_si * math.sin(alpha) + lift_si == pytest.approx(mass_si * g_si, rel=1e-9)
    assert thrust_si * math.cos(alpha) == pytest.approx(drag_si, rel=1e-9)
    moment_si = (v.geometry.thrust_moment_arm * units.M_PER_FT * thrust_si
                 + qbar_si * area_si * chord_si * float(ld.cm))
    assert abs(moment_si) < 1e-6 * qbar_si * area_si * chord_si
    assert mass_si == pytest.approx(14_364.08, rel=1e-5)  # 300 slug/ft in kg/m


def test_hfv_trim_command_prints_json():
    out = subprocess.run([sys.executable, "-m", "hfv.cli", "trim", "--altitude-ft", "85000",
                          "--speed-fps", "7702.08", "--json"], capture_output=True, text=True,
                         check=True)
    result = json.loads(out.stdout)
    assert result["alpha_deg"] == pytest.approx(1.644, abs=0.001)
    assert result["phi"] == pytest.approx(0.268, abs=0.0005)
    assert result["elevator_deg"] == pytest.approx(12.54, abs=0.005)
    assert result["thrust_lbf_per_ft"] == pytest.approx(1801, abs=1)
    faulted = subprocess.run([sys.executable, "-m", "hfv.cli", "trim", "--aero-scale", "0.6",
                              "--json"], capture_output=True, text=True, check=True)
    assert json.loads(faulted.stdout)["alpha_deg"] == pytest.approx(3.23, abs=0.005)


def test_hfv_trim_rejects_bad_arguments():
    out = subprocess.run([sys.executable, "-m", "hfv.cli", "trim", "--speed-fps", "nan"],
                         capture_output=True, text=True)
    assert out.returncode == 2
    assert "speed" in out.stderr
