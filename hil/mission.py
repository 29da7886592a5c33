"""The mission: where the flight starts and what it is commanded to do. No plant truth.

This is the part of a scenario that a flight computer may know (DESIGN §1): the initial
condition and the altitude/speed commands with their second-order reference models. The
scenario file (:mod:`hil.scenario`) also holds faults and hidden effects, which the flight
computer must never see; the launcher hands the flight computer a :class:`Mission` only
(as JSON, :meth:`Mission.to_dict` / :meth:`Mission.from_dict`).

Units: ft, ft/s, s, rad/s.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np


@dataclass(frozen=True)
class InitialCondition:
    """Start point: trimmed, level flight at this altitude (ft) and speed (ft/s).

    ``latitude_deg``, ``longitude_deg`` (WGS-84, degrees) and ``heading_deg`` (true heading
    of the flight path, degrees from north) place the longitudinal flight on a map for a
    ground station only (onboard/gcs.py: GLOBAL_POSITION_INT); the dynamics never use
    them. Default: Edwards Air Force Base, California (34.9054 N, 117.8839 W), heading
    north; our choice, a test range with no meaning for the model.
    """

    altitude_ft: float = 85_000.0
    speed_fps: float = 7702.08
    trimmed: bool = True
    latitude_deg: float = 34.9054
    longitude_deg: float = -117.8839
    heading_deg: float = 0.0


@dataclass(frozen=True)
class ReferenceModel:
    """Second-order reference model ω²/(s² + 2ζωs + ω²): ω in rad/s, ζ dimensionless."""

    omega_rad_s: float
    zeta: float


@dataclass(frozen=True)
class Commands:
    """Altitude and speed steps at ``step_time_s``, each smoothed by its reference model.

    ``altitude_steps``: further altitude steps ((time s, Δh ft), …), each smoothed by the same
    altitude reference model and added to the main step (the reference model is linear, so
    h_ref is the sum of the step responses). An identification manoeuvre: alternating steps
    ±Δh every few seconds (pull-up/push-over doublets) swing α by degrees while the altitude
    moves by tens of feet (ḧ_ref jumps by ω²·Δh at each step; Δα ≈ m·ḧ/(q̄·S·C_L^α)). Empty
    by default: the reference is then exactly the single step's.

    Default reference models (our choice, DESIGN §4 leaves them open): altitude ω = 0.2 rad/s,
    ζ = 0.9, within 1 % of the step 25.6 s after it, peak climb rate 0.079·Δh/s (79 ft/s for
    1000 ft), initial vertical acceleration ω²·Δh = 40 ft/s²; speed ω = 0.3 rad/s, ζ = 0.9,
    within 1 % after 17.1 s, initial acceleration ω²·ΔV = 9 ft/s² (0.28 g).
    """

    altitude_step_ft: float = 1000.0
    speed_step_fps: float = 100.0
    step_time_s: float = 0.0
    altitude_reference: ReferenceModel = field(
        default_factory=lambda: ReferenceModel(omega_rad_s=0.2, zeta=0.9))
    speed_reference: ReferenceModel = field(
        default_factory=lambda: ReferenceModel(omega_rad_s=0.3, zeta=0.9))
    altitude_steps: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        steps = self.altitude_steps
        if not isinstance(steps, tuple) or not all(
                isinstance(p, tuple) and len(p) == 2
                and all(isinstance(v, int | float) and not isinstance(v, bool)
                        and math.isfinite(v) for v in p) for p in steps):
            raise ValueError("commands.altitude_steps must be a tuple of (time s, step ft) "
                             f"pairs of finite numbers, got {steps!r}")
        if any(t < 0.0 for t, _ in steps):
            raise ValueError(f"commands.altitude_steps times must be >= 0, got {steps!r}")


@dataclass(frozen=True)
class Mission:
    """What the flight computer is told: start, commands and how long the flight lasts."""

    name: str
    duration_s: float
    initial: InitialCondition = field(default_factory=InitialCondition)
    commands: Commands = field(default_factory=Commands)

    @classmethod
    def of(cls, scenario) -> Mission:
        """The mission part of a :class:`hil.scenario.Scenario`."""
        return cls(scenario.name, scenario.duration_s, scenario.initial, scenario.commands)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> Mission:
        """Inverse of :meth:`to_dict`; raises ValueError naming a missing or bad field."""
        try:
            c = dict(data["commands"])
            c["altitude_reference"] = ReferenceModel(**c["altitude_reference"])
            c["speed_reference"] = ReferenceModel(**c["speed_reference"])
            if "altitude_steps" in c:
                c["altitude_steps"] = tuple(tuple(p) for p in c["altitude_steps"])
            mission = cls(str(data["name"]), float(data["duration_s"]),
                          InitialCondition(**data["initial"]), Commands(**c))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"mission: missing or unknown field {exc}") from None
        except ValueError as exc:
            raise ValueError(f"mission: {exc}") from None
        values = (mission.duration_s, mission.initial.altitude_ft, mission.initial.speed_fps,
                  mission.commands.altitude_step_ft, mission.commands.speed_step_fps)
        if not all(isinstance(v, int | float) and math.isfinite(v) for v in values):
            raise ValueError("mission: every number must be finite")
        return mission


# --------------------------------------------------------------------------- reference model


def step_response(omega: float, zeta: float, tau):
    """Unit-step response of ω²/(s² + 2ζωs + ω²) at ``tau`` s after the step (zero before).

    Returns (s, ṡ, s̈), closed forms:

    * ζ < 1, ω_d = ω√(1−ζ²):  s = 1 − e^(−ζωτ)(cos ω_dτ + ζ/√(1−ζ²) sin ω_dτ),
      ṡ = ω/√(1−ζ²) · e^(−ζωτ) sin ω_dτ
    * ζ = 1:  s = 1 − e^(−ωτ)(1 + ωτ),  ṡ = ω²τ e^(−ωτ)
    * ζ > 1, roots r₁,₂ = −ω(ζ ∓ √(ζ²−1)):  s = 1 + (r₂e^(r₁τ) − r₁e^(r₂τ))/(r₁ − r₂),
      ṡ = r₁r₂(e^(r₁τ) − e^(r₂τ))/(r₁ − r₂)
    * all:  s̈ = ω²(1 − s) − 2ζω ṡ   (the ODE itself)

    s(0) = ṡ(0) = 0. ``tau`` may be an array.
    """
    if not (omega > 0.0 and zeta > 0.0):
        raise ValueError(f"reference model needs ω > 0 and ζ > 0, got ω={omega}, ζ={zeta}")
    tau = np.asarray(tau, dtype=float)
    t = np.maximum(tau, 0.0)
    if abs(zeta - 1.0) < 1e-6:
        e = np.exp(-omega * t)
        s = 1.0 - e * (1.0 + omega * t)
        sd = omega * omega * t * e
    elif zeta < 1.0:
        root = math.sqrt(1.0 - zeta * zeta)
        wd = omega * root
        e = np.exp(-zeta * omega * t)
        s = 1.0 - e * (np.cos(wd * t) + zeta / root * np.sin(wd * t))
        sd = omega / root * e * np.sin(wd * t)
    else:
        root = math.sqrt(zeta * zeta - 1.0)
        r1, r2 = -omega * (zeta - root), -omega * (zeta + root)
        e1, e2 = np.exp(r1 * t), np.exp(r2 * t)
        s = 1.0 + (r2 * e1 - r1 * e2) / (r1 - r2)
        sd = r1 * r2 * (e1 - e2) / (r1 - r2)
    sdd = omega * omega * (1.0 - s) - 2.0 * zeta * omega * sd
    before = tau < 0.0
    s, sd, sdd = (np.where(before, 0.0, v) for v in (s, sd, sdd))
    if tau.ndim == 0:
        return float(s), float(sd), float(sdd)
    return s, sd, sdd


def step_value(omega: float, zeta: float, tau):
    """s of :func:`step_response` alone (the same operations, so the same bits: tested),
    without the rates: what the MPSP's targets need at every solve (h_ref, V_ref)."""
    if not (omega > 0.0 and zeta > 0.0):
        raise ValueError(f"reference model needs ω > 0 and ζ > 0, got ω={omega}, ζ={zeta}")
    tau = np.asarray(tau, dtype=float)
    t = np.maximum(tau, 0.0)
    if abs(zeta - 1.0) < 1e-6:
        s = 1.0 - np.exp(-omega * t) * (1.0 + omega * t)
    elif zeta < 1.0:
        root = math.sqrt(1.0 - zeta * zeta)
        wd = omega * root
        e = np.exp(-zeta * omega * t)
        s = 1.0 - e * (np.cos(wd * t) + zeta / root * np.sin(wd * t))
    else:
        root = math.sqrt(zeta * zeta - 1.0)
        r1, r2 = -omega * (zeta - root), -omega * (zeta + root)
        s = 1.0 + (r2 * np.exp(r1 * t) - r1 * np.exp(r2 * t)) / (r1 - r2)
    s = np.where(tau < 0.0, 0.0, s)
    return float(s) if tau.ndim == 0 else s


@dataclass(frozen=True)
class ReferenceCommands:
    """Reference at one time: altitude (ft) and its rates, speed (ft/s) and its rates."""

    altitude_ft: float
    altitude_rate_fps: float
    altitude_accel_fps2: float
    speed_fps: float
    speed_rate_fps2: float
    speed_accel_fps3: float


def reference_commands(scenario, t) -> ReferenceCommands:
    """Altitude and speed references at time ``t`` (s; float or array).

    ``scenario`` is anything with ``initial`` and ``commands``: a :class:`Mission` or a
    :class:`hil.scenario.Scenario`.

    h_ref(t) = h0 + Δh·s_h(t − t_step) + Σ_i Δh_i·s_h(t − t_i) (the ``altitude_steps``),
    V_ref(t) = V0 + ΔV·s_V(t − t_step), with s the unit step response of each reference model
    (:func:`step_response`); h0, V0 are the initial condition. Pure: the same (scenario, t)
    always gives the same answer.
    """
    c = scenario.commands
    tau = np.asarray(t, dtype=float) - c.step_time_s
    sh, shd, shdd = step_response(c.altitude_reference.omega_rad_s,
                                  c.altitude_reference.zeta, tau)
    sv, svd, svdd = step_response(c.speed_reference.omega_rad_s, c.speed_reference.zeta, tau)
    dh, dv = c.altitude_step_ft, c.speed_step_fps
    h, hd, hdd = dh * sh, dh * shd, dh * shdd
    for t_i, dh_i in c.altitude_steps:
        si, sid, sidd = step_response(c.altitude_reference.omega_rad_s,
                                      c.altitude_reference.zeta,
                                      np.asarray(t, dtype=float) - t_i)
        h, hd, hdd = h + dh_i * si, hd + dh_i * sid, hdd + dh_i * sidd
    return ReferenceCommands(
        altitude_ft=scenario.initial.altitude_ft + h,
        altitude_rate_fps=hd,
        altitude_accel_fps2=hdd,
        speed_fps=scenario.initial.speed_fps + dv * sv,
        speed_rate_fps2=dv * svd,
        speed_accel_fps3=dv * svdd,
    )


def reference_altitude_speed(scenario, t):
    """(h_ref ft, V_ref ft/s) at ``t`` (s; float or array): the ``altitude_ft`` and
    ``speed_fps`` of :func:`reference_commands` (the same operations, so the same bits:
    tested), without the rates and the object (:func:`step_value`)."""
    c = scenario.commands
    t = np.asarray(t, dtype=float)
    tau = t - c.step_time_s
    altitude, speed = c.altitude_reference, c.speed_reference
    h = c.altitude_step_ft * step_value(altitude.omega_rad_s, altitude.zeta, tau)
    for t_i, dh_i in c.altitude_steps:
        h = h + dh_i * step_value(altitude.omega_rad_s, altitude.zeta, t - t_i)
    sv = step_value(speed.omega_rad_s, speed.zeta, tau)
    return (scenario.initial.altitude_ft + h,
            scenario.initial.speed_fps + c.speed_step_fps * sv)
