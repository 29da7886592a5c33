"""Domain values that cross the wire, in internal units (ft, slug, s, lbf, rad, °R).

These are what :mod:`hil.sensors` produces and :mod:`hil.wire` encodes into MAVLink (SI).
Vectors are numpy arrays of shape (3,): body frame ``_b`` is x forward, y right, z down;
``_ned`` is the local north-east-down frame (north = the initial heading). Time is the
plant's simulation time in integer microseconds ``t_us`` (uint64 on the wire).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class ImuSample:
    """Accelerometer and gyro (the fastest stream)."""

    t_us: int
    specific_force_b: np.ndarray  # ft/s², body FRD: (non-gravitational force)/mass
    rate_b: np.ndarray  # rad/s, body FRD (p, q, r)


@dataclass(frozen=True)
class AirDataSample:
    """Air data (static and pitot pressures, pressure altitude, static temperature)."""

    t_us: int
    static_pressure: float  # lbf/ft²
    pitot_minus_static: float  # lbf/ft²: pitot (behind the normal shock) minus static
    pressure_altitude: float  # ft, from the isothermal model of hil.atmosphere
    temperature: float  # °R, static


@dataclass(frozen=True)
class NavSample:
    """Navigation solution (position, velocity, attitude, body rates)."""

    t_us: int
    position_ned: np.ndarray  # ft; origin below the start point at h = 0, so z = −h
    velocity_ned: np.ndarray  # ft/s
    pitch: float  # θ, rad (roll = yaw = 0: longitudinal model)
    rate_b: np.ndarray  # rad/s, body FRD


@dataclass(frozen=True)
class ActuatorSample:
    """Measured actuator positions and the commands the plant actually applied."""

    t_us: int
    elevator: float  # δe measured at the servo, rad
    phi: float  # engine Φ measured, dimensionless
    elevator_command: float  # δe command after the plant's position limits, rad
    phi_command: float  # Φ command after the plant's limits
    saturation: int | None = 0  # bit mask of ActuatorSaturation; None: not reported


class ActuatorSaturation:
    """Bits of :attr:`ActuatorSample.saturation`."""

    ELEVATOR_POSITION = 1  # command clipped at the elevator position limit
    ELEVATOR_RATE = 2  # servo moving at its rate limit
    PHI_POSITION = 4  # Φ command clipped at its limits


@dataclass(frozen=True)
class SensorFrame:
    """Everything the plant sends for one lockstep frame. Streams not due are None."""

    t_us: int
    imu: ImuSample | None = None
    air: AirDataSample | None = None
    nav: NavSample | None = None
    actuators: ActuatorSample | None = None


@dataclass(frozen=True)
class ActuatorCommand:
    """What the flight computer asks for (HIL_ACTUATOR_CONTROLS), internal units."""

    t_us: int
    phi: float  # Φ
    elevator: float  # δe, rad
    lockstep: bool = True


@dataclass(frozen=True)
class TruthSample:
    """Plant truth for evaluation only (never sent to the flight computer)."""

    t_us: int
    state: np.ndarray  # (9,), internal units, index map hil.state.S
    inputs: np.ndarray  # (2,), Φ and δe as the aerodynamics sees them
    aero: np.ndarray  # (12,), AeroCoefficients.as_array() in force
    extra: np.ndarray = field(default_factory=lambda: np.zeros(0))  # hidden-effect values


@dataclass(frozen=True)
class OnboardTelemetry:
    """What the flight computer reports towards the ground at its control rate.

    Internal units. ``estimate`` is [h ft, V ft/s, α rad, θ rad, Q rad/s, Q̇ rad/s², γ rad]
    and ``estimate_sigma`` its 1σ; ``twin`` the 12 coefficients in AeroCoefficients order
    and ``twin_sigma`` their 1σ; ``informative`` one bit per channel (1 CL, 2 CD, 4 CM);
    ``status`` bits of the flight computer (documented in docs/protocol.md §7).
    """

    t_us: int
    estimate: np.ndarray  # (7,)
    estimate_sigma: np.ndarray  # (7,)
    estimate_flags: int
    twin: np.ndarray  # (12,)
    twin_sigma: np.ndarray  # (12,)
    informative: int
    change_detected: bool
    solve_ms: float  # MPSP solve time of the last update, ms (NaN if not measured)
    iterations: int
    status: int
