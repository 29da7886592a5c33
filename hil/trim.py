"""Trim of the flexible HFV: steady flight at a given altitude, speed and flight-path angle.

Unknowns α, Φ, δe and the static bending deflections η1, η2; with Q = 0, η̇ = 0 and
θ = α + γ, solve V̇ = α̇ = Q̇ = η̈1 = η̈2 = 0. For the published model the elastic part
decouples (M = 0 at trim, so η_i = N_i/ω_i²); with hidden effects it may not, so all five
are solved together.

Reference (DESIGN §2, rigid model, h = 85 000 ft, V = 7702.08 ft/s, level):
α ≈ 1.644°, Φ ≈ 0.268, δe ≈ 12.54°, T ≈ 1801 lbf/ft; with every aerodynamic coefficient
× 0.6: α ≈ 3.23°, Φ ≈ 0.270, δe ≈ 16.8°. tests/test_trim.py checks these.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import optimize

from hil import dynamics, propulsion
from hil.dynamics import Increments
from hil.parameters import VehicleParameters
from hil.state import N_STATES, S, U


@dataclass(frozen=True)
class TrimResult:
    """Outcome of :func:`trim`. ``success`` is False when the solver did not converge."""

    success: bool
    state: np.ndarray  # (9,), internal units
    inputs: np.ndarray  # (2,): Φ, δe (rad)
    thrust: float  # lbf/ft
    residual: float  # max |ẋ| of the equilibrium equations at the solution
    message: str

    def as_dict(self) -> dict:
        """JSON-ready summary (degrees where the key says so)."""
        return {
            "success": self.success,
            "altitude_ft": float(self.state[S.H]),
            "speed_fps": float(self.state[S.V]),
            "alpha_deg": math.degrees(self.state[S.ALPHA]),
            "theta_deg": math.degrees(self.state[S.THETA]),
            "phi": float(self.inputs[U.PHI]),
            "elevator_deg": math.degrees(self.inputs[U.ELEVATOR]),
            "thrust_lbf_per_ft": self.thrust,
            "eta1": float(self.state[S.ETA1]),
            "eta2": float(self.state[S.ETA2]),
            "residual": self.residual,
            "message": self.message,
        }


def _assemble(z, altitude, speed, gamma):
    alpha, phi, de, eta1, eta2 = z
    x = np.zeros(N_STATES)
    x[S.H], x[S.V], x[S.ALPHA], x[S.THETA] = altitude, speed, alpha, alpha + gamma
    x[S.ETA1], x[S.ETA2] = eta1, eta2
    return x, np.array([phi, de])


def trim(altitude: float, speed: float, vehicle: VehicleParameters,
         flight_path_angle: float = 0.0, increments: Increments | None = None,
         tolerance: float = 1e-9) -> TrimResult:
    """Trim at altitude (ft), speed (ft/s) and flight-path angle γ (rad).

    ``increments`` adds coefficient increments (the plant's hidden effects) to the model.
    Never raises on non-convergence: returns ``success=False`` with the solver's message.
    """
    idx = [S.V, S.ALPHA, S.Q, S.ETA1_DOT, S.ETA2_DOT]
    # Scale each equation so the solver sees residuals of similar size.
    scale = np.array([1.0, 1e-2, 1e-3, 1.0, 1.0])

    def residual(z):
        x, u = _assemble(z, altitude, speed, flight_path_angle)
        return dynamics.derivative(0.0, x, u, vehicle, increments)[idx] / scale

    n1, n2 = dynamics.generalized_forces(math.radians(2.0), math.radians(10.0), vehicle)
    z0 = np.array([math.radians(2.0), 0.3, math.radians(10.0),
                   n1 / vehicle.flex.omega1**2, n2 / vehicle.flex.omega2**2])
    z, info, ier, msg = optimize.fsolve(residual, z0, full_output=True, xtol=1e-13)
    x, u = _assemble(z, altitude, speed, flight_path_angle)
    res = float(np.max(np.abs(dynamics.derivative(0.0, x, u, vehicle, increments)[idx])))
    ok = bool(ier == 1 and res < tolerance * max(1.0, speed))
    thrust = float(propulsion.thrust(x[S.ALPHA], u[U.PHI], vehicle.thrust))
    return TrimResult(ok, x, u, thrust, res, str(msg))


# --------------------------------------------------------------------------- flyable trims


def limits_problem(result: TrimResult, phi_min: float, phi_max: float,
                   elevator_limit: float) -> str | None:
    """Why the trim ``result`` cannot be flown with these actuator limits (Φ in
    [phi_min, phi_max], |δe| <= elevator_limit rad), or None when it can: a trim outside
    them is an equilibrium the actuators cannot hold, and the flight diverges from frame 0."""
    if not result.success:
        return f"no trim: {' '.join(result.message.split())}"
    phi, elevator = float(result.inputs[U.PHI]), float(result.inputs[U.ELEVATOR])
    if not phi_min <= phi <= phi_max:
        return f"the trim needs throttle Φ = {phi:.3g}, outside [{phi_min:g}, {phi_max:g}]"
    if not abs(elevator) <= elevator_limit:
        return (f"the trim needs elevator δe = {math.degrees(elevator):.3g}°, outside "
                f"±{math.degrees(elevator_limit):g}°")
    return None


def flyable_interval(flyable, low: float, high: float, step: float,
                     resolution: float) -> tuple[float, float] | None:
    """The first run of ``flyable(x)`` True on the grid low, low + step, ... high, its ends
    refined by bisection to ``resolution``; None when no grid point is flyable. (The trim
    envelope of this model is one interval in altitude and one in speed; a grid finer than
    ``step`` would be needed to see a narrower one.)"""
    n = int(math.floor((high - low) / step)) + 1
    grid = [low + i * step for i in range(n)]
    ok = [bool(flyable(x)) for x in grid]
    if not any(ok):
        return None
    first = ok.index(True)
    last = first
    while last + 1 < n and ok[last + 1]:
        last += 1

    def edge(good: float, bad: float) -> float:
        while abs(bad - good) > resolution:
            mid = 0.5 * (good + bad)
            good, bad = (mid, bad) if flyable(mid) else (good, mid)
        return good

    lo = grid[first] if first == 0 else edge(grid[first], grid[first - 1])
    hi = grid[last] if last == n - 1 else edge(grid[last], grid[last + 1])
    return lo, hi
