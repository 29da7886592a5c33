"""Actuators: elevator servo (lag, rate limit, position limits) and engine Φ (lag, limits).

Plant hardware, not part of the published model. Values are ASSUMED (no public source gives
the vehicle's servo): a first-order servo with τ_e = 0.02 s, rate limit 100 °/s and the
published travel ±30° (DESIGN §2); engine Φ as a first-order lag τ_Φ = 0.1 s on [0, 1.2]
(the published Φ range). Limits are scenario settings.

Model (continuous, integrated by the plant together with the vehicle states):
    δe_c' = clip(δe_cmd, −δe_max, δe_max)
    dδe/dt = clip((δe_c' − δe)/τ_e, −rate_max, rate_max)
    Φ_c'  = clip(Φ_cmd, Φ_min, Φ_max)
    dΦ/dt = (Φ_c' − Φ)/τ_Φ
Starting inside the limits, the positions stay inside them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hil.measurements import ActuatorSaturation


@dataclass(frozen=True)
class ActuatorParameters:
    elevator_time_constant_s: float = 0.02
    elevator_rate_limit: float = math.radians(100.0)  # rad/s
    elevator_limit: float = math.radians(30.0)  # rad, symmetric
    phi_time_constant_s: float = 0.1
    phi_min: float = 0.0
    phi_max: float = 1.2

    def __post_init__(self) -> None:
        for name in ("elevator_time_constant_s", "elevator_rate_limit", "elevator_limit",
                     "phi_time_constant_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"actuators.{name} must be a positive number, got {value}")
        if not (self.phi_min < self.phi_max):
            raise ValueError(f"actuators.phi_min ({self.phi_min}) must be < "
                             f"phi_max ({self.phi_max})")


def clip(value: float, low: float, high: float) -> float:
    """min(max(value, low), high) for floats, the same result (NaN stays NaN; at a tie the
    first argument, as min/max return it), written as comparisons: the builtins' argument
    handling costs more than the comparison on this hot path."""
    value = low if low > value else value
    return high if high < value else value


def limited_commands(command, params: ActuatorParameters) -> tuple[np.ndarray, int]:
    """Commands after the position limits, and the position-saturation bits.

    ``command`` is (Φ, δe) with δe in rad; returns ((Φ, δe), saturation mask).
    """
    phi_c, de_c, bits = limited_commands_scalar(float(command[0]), float(command[1]), params)
    return np.array([phi_c, de_c]), bits


def limited_commands_scalar(phi_cmd: float, de_cmd: float,
                            params: ActuatorParameters) -> tuple[float, float, int]:
    """:func:`limited_commands` over floats: (Φ_c', δe_c', saturation mask)."""
    phi_c = clip(phi_cmd, params.phi_min, params.phi_max)
    de_c = clip(de_cmd, -params.elevator_limit, params.elevator_limit)
    bits = 0
    if de_c != de_cmd:
        bits |= ActuatorSaturation.ELEVATOR_POSITION
    if phi_c != phi_cmd:
        bits |= ActuatorSaturation.PHI_POSITION
    return phi_c, de_c, bits


def actuator_rates(position, limited_command, params: ActuatorParameters,
                   elevator_stuck: bool = False) -> np.ndarray:
    """d/dt of the actuator positions (Φ, δe), shape (2,). A stuck elevator does not move."""
    phi, de = position
    phi_c, de_c = limited_command
    dphi = (phi_c - phi) / params.phi_time_constant_s
    if elevator_stuck:
        dde = 0.0
    else:
        dde = (de_c - de) / params.elevator_time_constant_s
        dde = min(max(dde, -params.elevator_rate_limit), params.elevator_rate_limit)
    return np.array([dphi, dde])


def rate_saturated(position, limited_command, params: ActuatorParameters) -> bool:
    """True when the elevator servo is moving at its rate limit."""
    demand = (limited_command[1] - position[1]) / params.elevator_time_constant_s
    return abs(demand) > params.elevator_rate_limit
