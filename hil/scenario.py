"""Scenarios: TOML files describing one flight of the plant (plant truth: never onboard).

A scenario fixes the seed, the initial trim point, the commanded steps and their reference
model, the sensor and actuator settings, the scheduled faults and the hidden effects. The
packaged files live in ``hil/scenarios/``; ``load_scenario("paper")`` loads the paper's
experiment (Zhang et al. 2024 §5, DESIGN §4).

File schema (every key; all optional unless marked *required*; defaults in brackets).
Units are internal (ft, s, rad...) except that every angle in a file is in degrees, with
a ``_deg`` (angle) or ``_deg_s`` (angular rate) suffix::

    name = "paper"                  # [file stem]
    description = "..."             # [""]
    seed = 1                        # required, integer >= 0: the whole flight's noise
    duration_s = 30.0               # required, in (0, 86 400] (MAX_DURATION_S: one day)
    lockstep_timeout_s = 0.5        # [0.5] in (0, 60] s; accepted for old files, unused:
                                    # lockstep now waits for every answer (hfv plant --watchdog)

    [initial]                       # the plant starts trimmed at this point, which must
                                    # be a trim the [actuators] can hold (below)
    altitude_ft = 85000.0           # [85 000]
    speed_fps = 7702.08             # [7702.08]
    trimmed = true                  # [true]; false is rejected (no other start exists)
    latitude_deg = 34.9054          # [34.9054] start on a ground station's map (WGS-84);
    longitude_deg = -117.8839       # [-117.8839] the dynamics never use these three
    heading_deg = 0.0               # [0] true heading of the flight path, [0, 360)

    [commands]                      # steps filtered by ω²/(s² + 2ζωs + ω²)
    altitude_step_ft = 1000.0       # [1000]
    speed_step_fps = 100.0          # [100]
    step_time_s = 0.0               # [0], in [0, duration_s)
    altitude_steps = [[3.0, 500.0], [5.0, -1000.0]]  # [none] further altitude steps
                                    # [time_s, step_ft], each through the altitude reference
                                    # model and added (an identification manoeuvre);
                                    # time_s in [0, duration_s), at most 64 steps
    [commands.altitude_reference]
    omega_rad_s = 0.2               # [0.2], > 0
    zeta = 0.9                      # [0.9], > 0
    [commands.speed_reference]
    omega_rad_s = 0.3               # [0.3]
    zeta = 0.9                      # [0.9]

    [sensors]                       # hil.sensors.SensorConfig
    noise = true                    # [true]; false: ideal sensors (exact truth)
    max_delay_s = 2.0               # [2.0] longest DELAYED fault, in [0, 60] s
    [sensors.imu]                   # rate_hz, accel_noise, accel_bias (3), accel_bias_sigma
                                    # (ft/s²), gyro_noise_deg_s, gyro_bias_deg_s (3),
                                    # gyro_bias_sigma_deg_s
    [sensors.air_data]              # rate_hz, static_pressure_noise_rel, pitot_noise_rel,
                                    # temperature_noise (°R)
    [sensors.navigation]            # rate_hz, position_noise (ft), velocity_noise (ft/s),
                                    # pitch_noise_deg, rate_noise_deg_s
    [sensors.actuator_position]     # rate_hz, elevator_noise_deg, phi_noise

    [actuators]                     # hil.actuators.ActuatorParameters
    elevator_time_constant_s = 0.02
    elevator_rate_limit_deg_s = 100.0
    elevator_limit_deg = 30.0
    phi_time_constant_s = 0.1
    phi_min = 0.0                   # phi_min >= 0 and phi_max <= 1.2, |elevator_limit|
    phi_max = 1.2                   # <= 30°: what the wire carries (docs/protocol.md §5)

    [hidden_effects]                # hil.effects.HiddenEffects, all [0]
    CM_q = 0.0                      # C_M += CM_q·Q·c̄/(2V)
    CL_alpha3 = 0.0                 # C_L += CL_alpha3·α³ (α in rad: a coefficient, 1/rad³)
    CM_eta1 = 0.0
    CM_eta2 = 0.0
    elevator_delay_s = 0.0          # in [0, 1] s

    [[faults]]                      # any number
    time_s = 10.0                   # required, in [0, duration_s)
    unit = "airframe"               # required, see FAULT_UNITS
    type = "damage"                 # required, see FAULT_TYPES and VALID_FAULTS
    instance = 0                    # [0], integer in [0, 255] (MAV_CMD_INJECT_FAILURE
                                    # param3; the plant implements 0 = all)
    severity = 0.6                  # meaning per type (below); required where it matters
    clear_time_s = 12.0             # [none]: an "ok" is scheduled then; in (time_s, duration]

Fault vocabulary (the plant's, :mod:`hil.faults`):

* ``airframe``/``damage``: severity = factor on every aerodynamic coefficient, (0, 2]
  (Table 1 of [Z24] is 0.6).
* ``elevator``/``loss_of_effectiveness``: severity = ρ in [0, 1], δe_real = ρ·δe_cmd.
* ``elevator``/``stuck``: the servo holds its position (severity unused).
* sensor units ``gyro``, ``accel``, ``air_data``, ``navigation``, ``actuator_position`` with
  ``off``, ``stuck``, ``garbage``, ``wrong``, ``slow``, ``delayed``, ``intermittent``:
  severity as :class:`hil.sensors.SensorFault` documents.
* ``ok`` clears the unit (any unit that has a fault).
* ``engine`` is a known unit with no implemented fault yet: naming it is an error.

Every number in a file must be finite and within ±1e12 (MAX_MAGNITUDE: beyond it a value
overflows the float32 fields of the wire). The start must be flyable: the trim at
``[initial]`` (published model plus the file's hidden effects) must exist and need a throttle
Φ in [phi_min, phi_max] and an elevator within ±elevator_limit_deg; otherwise the error gives
the altitudes that trim at the file's speed and the speeds that trim at its altitude.

Any problem in a file raises :class:`ScenarioError` naming the file and the field.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hil import trim
from hil.actuators import ActuatorParameters
from hil.effects import HiddenEffects, increments
from hil.mission import (  # noqa: F401  (re-exported: the scenario's public API)
    Commands,
    InitialCondition,
    Mission,
    ReferenceCommands,
    ReferenceModel,
    reference_commands,
    step_response,
)
from hil.parameters import nominal
from hil.sensors import (
    ActuatorSensorConfig,
    AirDataConfig,
    ImuConfig,
    NavigationConfig,
    SensorConfig,
    SensorFault,
    SensorFaultType,
    SensorUnit,
)

__all__ = [
    "Commands",
    "FAULT_TYPES",
    "FAULT_UNITS",
    "InitialCondition",
    "ReferenceCommands",
    "ReferenceModel",
    "SCENARIO_DIR",
    "Scenario",
    "ScenarioError",
    "ScheduledFault",
    "VALID_FAULTS",
    "available_scenarios",
    "load_scenario",
    "parse_scenario",
    "reference_commands",
    "step_response",
]

#: Longest flight a scenario (or a ``--duration``) may ask for, s: one simulated day. Beyond
#: it the plant's µs clock and the logs are still exact, but nothing has been tried there.
MAX_DURATION_S = 86_400.0
#: Longest lockstep wait for one answer a scenario may give, s.
MAX_LOCKSTEP_TIMEOUT_S = 60.0
#: Longest sensor delay buffer ([sensors] max_delay_s), s (250 Hz: 15 000 frames).
MAX_SENSOR_DELAY_S = 60.0
#: Longest hidden elevator delay ([hidden_effects] elevator_delay_s), s.
MAX_ELEVATOR_DELAY_S = 1.0
#: Largest magnitude of any number in a file (float32 fields of the wire overflow at 3.4e38,
#: and products of two values must stay inside).
MAX_MAGNITUDE = 1e12
#: Largest MAV_CMD_INJECT_FAILURE instance (param3 is an 8-bit instance on the wire).
MAX_FAULT_INSTANCE = 255
#: What the wire carries (hil.wire: PHI_FULL_SCALE, ELEVATOR_FULL_SCALE): throttle Φ in
#: [0, 1.2], elevator in ±30°. The [actuators] limits must stay inside.
WIRE_PHI_RANGE = (0.0, 1.2)
WIRE_ELEVATOR_LIMIT_DEG = 30.0
#: Where a refused start's message looks for trims: altitudes (ft) and speeds (ft/s).
ENVELOPE_ALTITUDES_FT = (0.0, 200_000.0, 5_000.0)
ENVELOPE_SPEEDS_FPS = (1_000.0, 20_000.0, 500.0)

#: Where the packaged scenario files are.
SCENARIO_DIR = Path(__file__).parent / "scenarios"

_SENSOR_UNIT_NAMES = tuple(u.value for u in SensorUnit)
_SENSOR_TYPE_NAMES = tuple(t.value for t in SensorFaultType if t is not SensorFaultType.OK)

#: Every unit name a scenario may use.
FAULT_UNITS: tuple[str, ...] = ("airframe", "elevator", "engine", *_SENSOR_UNIT_NAMES)
#: Every fault type name a scenario may use.
FAULT_TYPES: tuple[str, ...] = ("damage", "loss_of_effectiveness", *_SENSOR_TYPE_NAMES, "ok")
#: The (unit, type) pairs that exist (the plant implements them, :data:`hil.faults.SUPPORTED`).
VALID_FAULTS: frozenset[tuple[str, str]] = frozenset(
    {("airframe", "damage"), ("elevator", "loss_of_effectiveness"), ("elevator", "stuck")}
    | {(u, t) for u in _SENSOR_UNIT_NAMES for t in _SENSOR_TYPE_NAMES}
    | {(u, "ok") for u in ("airframe", "elevator", *_SENSOR_UNIT_NAMES)}
)
#: Fault types whose severity must be given in the file.
_SEVERITY_REQUIRED = {"damage", "loss_of_effectiveness", "wrong", "slow", "delayed",
                      "intermittent"}


class ScenarioError(ValueError):
    """A scenario file (or mapping) that cannot be flown; the message names the field."""


# --------------------------------------------------------------------------- the tree


@dataclass(frozen=True)
class ScheduledFault:
    """A fault at ``time_s`` (s), optionally cleared (an ``ok``) at ``clear_time_s``."""

    time_s: float
    unit: str
    type: str
    instance: int = 0
    severity: float = 0.0
    clear_time_s: float | None = None


@dataclass(frozen=True)
class Scenario:
    """One flight. ``sensors`` and ``actuators`` are the plant's configs with the file's
    overrides applied; ``faults`` are sorted by time."""

    name: str
    seed: int
    duration_s: float
    initial: InitialCondition = field(default_factory=InitialCondition)
    commands: Commands = field(default_factory=Commands)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    actuators: ActuatorParameters = field(default_factory=ActuatorParameters)
    faults: tuple[ScheduledFault, ...] = ()
    hidden_effects: HiddenEffects = field(default_factory=HiddenEffects)
    lockstep_timeout_s: float = 0.5  # unused since lockstep waits for every answer (protocol §6)
    description: str = ""


# --------------------------------------------------------------------------- parsing helpers


class _Reader:
    """Typed access to one TOML table, with errors naming the source and the field."""

    def __init__(self, source: str, where: str, data: object, allowed: tuple[str, ...]):
        self.source = source
        self.where = where
        if not isinstance(data, Mapping):
            self.fail(f"{where} must be a table, got {type(data).__name__}")
        self.data = data
        unknown = [k for k in data if k not in allowed]
        if unknown:
            self.fail(f"unknown key {unknown[0]!r} in {where}; expected one of: "
                      f"{', '.join(allowed)}")

    def fail(self, message: str):
        raise ScenarioError(f"scenario {self.source}: {message}")

    def _name(self, key: str) -> str:
        return key if self.where == "[top level]" else f"{self.where} {key}"

    def has(self, key: str) -> bool:
        return key in self.data

    def number(self, key: str, default: float | None = None, *, positive: bool = False,
               non_negative: bool = False, maximum: float | None = None) -> float:
        if key not in self.data:
            if default is None:
                self.fail(f"missing required key {self._name(key)}")
            return default
        value = self.data[key]
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.fail(f"{self._name(key)} must be a number, got {type(value).__name__} "
                      f"{value!r}")
        value = float(value)
        if not math.isfinite(value):
            self.fail(f"{self._name(key)} must be finite, got {value}")
        if maximum is not None and value > maximum:
            self.fail(f"{self._name(key)} must be <= {maximum:g}, got {value:g}")
        if abs(value) > MAX_MAGNITUDE:
            self.fail(f"{self._name(key)} must be within ±{MAX_MAGNITUDE:g}, got {value:g}")
        if positive and not value > 0.0:
            self.fail(f"{self._name(key)} must be > 0, got {value}")
        if non_negative and value < 0.0:
            self.fail(f"{self._name(key)} must be >= 0, got {value}")
        return value

    def integer(self, key: str, default: int | None = None, *, minimum: int = 0) -> int:
        if key not in self.data:
            if default is None:
                self.fail(f"missing required key {self._name(key)}")
            return default
        value = self.data[key]
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(f"{self._name(key)} must be an integer, got {type(value).__name__} "
                      f"{value!r}")
        if value < minimum:
            self.fail(f"{self._name(key)} must be >= {minimum}, got {value}")
        return value

    def boolean(self, key: str, default: bool) -> bool:
        value = self.data.get(key, default)
        if not isinstance(value, bool):
            self.fail(f"{self._name(key)} must be true or false, got {type(value).__name__} "
                      f"{value!r}")
        return value

    def string(self, key: str, default: str | None = None) -> str:
        if key not in self.data:
            if default is None:
                self.fail(f"missing required key {self._name(key)}")
            return default
        value = self.data[key]
        if not isinstance(value, str):
            self.fail(f"{self._name(key)} must be a string, got {type(value).__name__} "
                      f"{value!r}")
        return value

    def vector3(self, key: str) -> tuple[float, float, float]:
        value = self.data[key]
        if (not isinstance(value, list) or len(value) != 3
                or any(isinstance(v, bool) or not isinstance(v, int | float) for v in value)):
            self.fail(f"{self._name(key)} must be an array of 3 numbers, got {value!r}")
        if not all(math.isfinite(v) for v in value):
            self.fail(f"{self._name(key)} must be finite, got {value!r}")
        if any(abs(v) > MAX_MAGNITUDE for v in value):
            self.fail(f"{self._name(key)} must be within ±{MAX_MAGNITUDE:g}, got {value!r}")
        return (float(value[0]), float(value[1]), float(value[2]))

    def table(self, key: str, allowed: tuple[str, ...]) -> _Reader:
        where = f"[{key}]" if self.where == "[top level]" else f"[{self.where[1:-1]}.{key}]"
        return _Reader(self.source, where, self.data.get(key, {}), allowed)


#: File key → (dataclass field, factor from file units to internal units, is a 3-vector).
_DEG = math.pi / 180.0
_IMU_KEYS = {
    "rate_hz": ("rate_hz", None, False),
    "accel_noise": ("accel_noise", 1.0, False),
    "accel_bias": ("accel_bias", 1.0, True),
    "accel_bias_sigma": ("accel_bias_sigma", 1.0, False),
    "gyro_noise_deg_s": ("gyro_noise", _DEG, False),
    "gyro_bias_deg_s": ("gyro_bias", _DEG, True),
    "gyro_bias_sigma_deg_s": ("gyro_bias_sigma", _DEG, False),
}
_AIR_KEYS = {
    "rate_hz": ("rate_hz", None, False),
    "static_pressure_noise_rel": ("static_pressure_noise_rel", 1.0, False),
    "pitot_noise_rel": ("pitot_noise_rel", 1.0, False),
    "temperature_noise": ("temperature_noise", 1.0, False),
}
_NAV_KEYS = {
    "rate_hz": ("rate_hz", None, False),
    "position_noise": ("position_noise", 1.0, False),
    "velocity_noise": ("velocity_noise", 1.0, False),
    "pitch_noise_deg": ("pitch_noise", _DEG, False),
    "rate_noise_deg_s": ("rate_noise", _DEG, False),
}
_ACTUATOR_SENSOR_KEYS = {
    "rate_hz": ("rate_hz", None, False),
    "elevator_noise_deg": ("elevator_noise", _DEG, False),
    "phi_noise": ("phi_noise", 1.0, False),
}
_ACTUATOR_KEYS = {
    "elevator_time_constant_s": ("elevator_time_constant_s", 1.0, False),
    "elevator_rate_limit_deg_s": ("elevator_rate_limit", _DEG, False),
    "elevator_limit_deg": ("elevator_limit", _DEG, False),
    "phi_time_constant_s": ("phi_time_constant_s", 1.0, False),
    "phi_min": ("phi_min", 1.0, False),
    "phi_max": ("phi_max", 1.0, False),
}


def _overrides(reader: _Reader, keys: Mapping[str, tuple[str, float | None, bool]]) -> dict:
    """Read the table's keys into dataclass-field overrides (converted to internal units)."""
    out = {}
    for key, (name, factor, is_vector) in keys.items():
        if not reader.has(key):
            continue
        if factor is None:
            out[name] = reader.integer(key, minimum=1)
        elif is_vector:
            out[name] = tuple(factor * v for v in reader.vector3(key))
        else:
            is_sigma = "noise" in key or "sigma" in key
            out[name] = factor * reader.number(key, non_negative=is_sigma)
    return out


def _build(reader: _Reader, cls, **kwargs):
    """Construct a config dataclass, turning its ValueError into a ScenarioError."""
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:
        reader.fail(f"{reader.where}: {exc}")


def _reference_model(reader: _Reader, default: ReferenceModel) -> ReferenceModel:
    return ReferenceModel(
        omega_rad_s=reader.number("omega_rad_s", default.omega_rad_s, positive=True),
        zeta=reader.number("zeta", default.zeta, positive=True),
    )


#: Most further altitude steps a scenario may give (each costs one step response per
#: reference evaluation, and MPSP evaluates the reference over its horizon every update).
MAX_ALTITUDE_STEPS = 64


def _altitude_steps(com: _Reader, duration_s: float) -> tuple[tuple[float, float], ...]:
    """``[commands] altitude_steps``: an array of [time_s, step_ft] pairs."""
    if not com.has("altitude_steps"):
        return ()
    raw = com.data["altitude_steps"]
    if not isinstance(raw, list):
        com.fail(f"[commands] altitude_steps must be an array of [time_s, step_ft] pairs, "
                 f"got {type(raw).__name__} {raw!r}")
    if len(raw) > MAX_ALTITUDE_STEPS:
        com.fail(f"[commands] altitude_steps has {len(raw)} steps; at most "
                 f"{MAX_ALTITUDE_STEPS} are allowed")
    out = []
    for i, pair in enumerate(raw):
        where = f"[commands] altitude_steps[{i}]"
        if (not isinstance(pair, list) or len(pair) != 2
                or any(isinstance(v, bool) or not isinstance(v, int | float) for v in pair)):
            com.fail(f"{where} must be a pair [time_s, step_ft] of numbers, got {pair!r}")
        t, dh = float(pair[0]), float(pair[1])
        if not (math.isfinite(t) and math.isfinite(dh)):
            com.fail(f"{where} must be finite, got {pair!r}")
        if abs(dh) > MAX_MAGNITUDE:
            com.fail(f"{where} step_ft must be within ±{MAX_MAGNITUDE:g}, got {dh}")
        if not 0.0 <= t < duration_s:
            com.fail(f"{where} time_s = {t} is outside the flight [0, {duration_s})")
        out.append((t, dh))
    return tuple(out)


def _sensors(top: _Reader) -> SensorConfig:
    r = top.table("sensors", ("noise", "max_delay_s", "imu", "air_data", "navigation",
                              "actuator_position"))
    defaults = SensorConfig()
    imu = r.table("imu", tuple(_IMU_KEYS))
    air = r.table("air_data", tuple(_AIR_KEYS))
    nav = r.table("navigation", tuple(_NAV_KEYS))
    act = r.table("actuator_position", tuple(_ACTUATOR_SENSOR_KEYS))
    return _build(
        r,
        SensorConfig,
        imu=_build(imu, ImuConfig, **_overrides(imu, _IMU_KEYS)),
        air_data=_build(air, AirDataConfig, **_overrides(air, _AIR_KEYS)),
        navigation=_build(nav, NavigationConfig, **_overrides(nav, _NAV_KEYS)),
        actuators=_build(act, ActuatorSensorConfig, **_overrides(act, _ACTUATOR_SENSOR_KEYS)),
        enabled=r.boolean("noise", True),
        max_delay_s=r.number("max_delay_s", defaults.max_delay_s, non_negative=True,
                             maximum=MAX_SENSOR_DELAY_S),
    )


def _fault(r: _Reader, duration_s: float, sensors: SensorConfig) -> ScheduledFault:
    time_s = r.number("time_s")
    if not 0.0 <= time_s < duration_s:
        r.fail(f"{r.where} time_s = {time_s} is outside the flight [0, {duration_s})")
    unit = r.string("unit")
    if unit not in FAULT_UNITS:
        r.fail(f"{r.where} unknown unit {unit!r}; expected one of: {', '.join(FAULT_UNITS)}")
    kind = r.string("type")
    if kind not in FAULT_TYPES:
        r.fail(f"{r.where} unknown type {kind!r}; expected one of: {', '.join(FAULT_TYPES)}")
    if (unit, kind) not in VALID_FAULTS:
        valid = sorted(t for u, t in VALID_FAULTS if u == unit)
        r.fail(f"{r.where} fault {unit}/{kind} does not exist; types for {unit}: "
               f"{', '.join(valid) if valid else 'none implemented'}")
    if kind in _SEVERITY_REQUIRED and not r.has("severity"):
        r.fail(f"{r.where} severity is required for type {kind!r}")
    severity = r.number("severity", 0.0)
    if kind == "damage" and not 0.0 < severity <= 2.0:
        r.fail(f"{r.where} severity (coefficient factor) must be in (0, 2], got {severity}")
    if kind == "loss_of_effectiveness" and not 0.0 <= severity <= 1.0:
        r.fail(f"{r.where} severity (effectiveness ρ) must be in [0, 1], got {severity}")
    if unit in _SENSOR_UNIT_NAMES and kind != "ok":
        try:
            SensorFault(SensorFaultType(kind), severity)
        except ValueError as exc:
            r.fail(f"{r.where} severity: {exc}")
        if kind == "delayed" and severity > sensors.max_delay_s:
            r.fail(f"{r.where} severity (delay) {severity} s exceeds [sensors] max_delay_s = "
                   f"{sensors.max_delay_s} s")
    clear = None
    if r.has("clear_time_s"):
        if kind == "ok":
            r.fail(f"{r.where} clear_time_s makes no sense for type 'ok'")
        clear = r.number("clear_time_s")
        if not time_s < clear <= duration_s:
            r.fail(f"{r.where} clear_time_s = {clear} must be in (time_s = {time_s}, "
                   f"duration_s = {duration_s}]")
    instance = r.integer("instance", 0)
    if instance > MAX_FAULT_INSTANCE:
        r.fail(f"{r.where} instance must be <= {MAX_FAULT_INSTANCE} (MAV_CMD_INJECT_FAILURE "
               f"param3), got {instance}")
    return ScheduledFault(time_s=time_s, unit=unit, type=kind, instance=instance,
                          severity=severity, clear_time_s=clear)


def _check_wire_limits(act: _Reader, actuators: ActuatorParameters) -> None:
    """The [actuators] limits inside what the wire carries (an actuator position outside
    them could not be sent to the flight computer)."""
    if actuators.phi_min < WIRE_PHI_RANGE[0]:
        act.fail(f"[actuators] phi_min must be >= {WIRE_PHI_RANGE[0]:g}, got "
                 f"{actuators.phi_min:g}")
    if actuators.phi_max > WIRE_PHI_RANGE[1]:
        act.fail(f"[actuators] phi_max must be <= {WIRE_PHI_RANGE[1]:g} (the wire's full "
                 f"scale), got {actuators.phi_max:g}")
    limit_deg = math.degrees(actuators.elevator_limit)
    if limit_deg > WIRE_ELEVATOR_LIMIT_DEG + 1e-9:
        act.fail(f"[actuators] elevator_limit_deg must be <= {WIRE_ELEVATOR_LIMIT_DEG:g} (the "
                 f"wire's full scale), got {limit_deg:g}")


def _check_trimmable(ini: _Reader, initial: InitialCondition, actuators: ActuatorParameters,
                     hidden: HiddenEffects) -> None:
    """Refuse a start the plant cannot hold: no trim at [initial], or one that needs Φ or δe
    beyond the [actuators] limits. The message gives where this vehicle does trim."""
    vehicle = nominal()
    extra = increments(hidden, vehicle.geometry)
    limits = (actuators.phi_min, actuators.phi_max, actuators.elevator_limit)

    def problem(altitude_ft: float, speed_fps: float) -> str | None:
        with np.errstate(all="ignore"):
            result = trim.trim(altitude_ft, speed_fps, vehicle, increments=extra)
        return trim.limits_problem(result, *limits)

    why = problem(initial.altitude_ft, initial.speed_fps)
    if why is None:
        return
    h, v = initial.altitude_ft, initial.speed_fps
    altitudes = trim.flyable_interval(lambda x: problem(x, v) is None, *ENVELOPE_ALTITUDES_FT,
                                      resolution=100.0)
    speeds = trim.flyable_interval(lambda x: problem(h, x) is None, *ENVELOPE_SPEEDS_FPS,
                                   resolution=10.0)
    lo_h, hi_h, _ = ENVELOPE_ALTITUDES_FT
    lo_v, hi_v, _ = ENVELOPE_SPEEDS_FPS
    at_speed = (f"at {v:g} ft/s the trims within the actuator limits span altitude_ft "
                f"{altitudes[0]:.0f} to {altitudes[1]:.0f}" if altitudes else
                f"at {v:g} ft/s no altitude in [{lo_h:g}, {hi_h:g}] ft trims within the "
                "actuator limits")
    at_altitude = (f"at {h:g} ft they span speed_fps {speeds[0]:.0f} to {speeds[1]:.0f}"
                   if speeds else
                   f"at {h:g} ft no speed in [{lo_v:g}, {hi_v:g}] ft/s does")
    ini.fail(f"[initial] altitude_ft = {h:g}, speed_fps = {v:g} cannot be flown: {why} "
             f"(actuator limits Φ in [{limits[0]:g}, {limits[1]:g}], elevator "
             f"±{math.degrees(limits[2]):g}°); {at_speed}; {at_altitude}")


_TOP_KEYS = ("name", "description", "seed", "duration_s", "lockstep_timeout_s", "initial",
             "commands", "sensors", "actuators", "hidden_effects", "faults")


def parse_scenario(data: Mapping, source: str = "<mapping>", name: str | None = None) -> Scenario:
    """Build a :class:`Scenario` from parsed TOML; raises ScenarioError naming the field."""
    top = _Reader(source, "[top level]", data, _TOP_KEYS)
    duration_s = top.number("duration_s", positive=True, maximum=MAX_DURATION_S)

    ini = top.table("initial", ("altitude_ft", "speed_fps", "trimmed", "latitude_deg",
                                "longitude_deg", "heading_deg"))
    d_ini = InitialCondition()
    initial = InitialCondition(
        altitude_ft=ini.number("altitude_ft", d_ini.altitude_ft),
        speed_fps=ini.number("speed_fps", d_ini.speed_fps, positive=True),
        trimmed=ini.boolean("trimmed", True),
        latitude_deg=ini.number("latitude_deg", d_ini.latitude_deg),
        longitude_deg=ini.number("longitude_deg", d_ini.longitude_deg),
        heading_deg=ini.number("heading_deg", d_ini.heading_deg),
    )
    if not (-90.0 <= initial.latitude_deg <= 90.0 and -180.0 <= initial.longitude_deg <= 180.0
            and 0.0 <= initial.heading_deg < 360.0):
        ini.fail("[initial] latitude_deg must be in [-90, 90], longitude_deg in [-180, 180] "
                 "and heading_deg in [0, 360)")
    if not initial.trimmed:
        ini.fail("[initial] trimmed = false is not supported: the plant starts from a trim")

    com = top.table("commands", ("altitude_step_ft", "speed_step_fps", "step_time_s",
                                 "altitude_steps", "altitude_reference", "speed_reference"))
    d_com = Commands()
    step_time_s = com.number("step_time_s", d_com.step_time_s)
    if not 0.0 <= step_time_s < duration_s:
        com.fail(f"[commands] step_time_s = {step_time_s} is outside the flight "
                 f"[0, {duration_s})")
    commands = Commands(
        altitude_step_ft=com.number("altitude_step_ft", d_com.altitude_step_ft),
        speed_step_fps=com.number("speed_step_fps", d_com.speed_step_fps),
        step_time_s=step_time_s,
        altitude_reference=_reference_model(
            com.table("altitude_reference", ("omega_rad_s", "zeta")), d_com.altitude_reference),
        speed_reference=_reference_model(
            com.table("speed_reference", ("omega_rad_s", "zeta")), d_com.speed_reference),
        altitude_steps=_altitude_steps(com, duration_s),
    )

    sensors = _sensors(top)

    act = top.table("actuators", tuple(_ACTUATOR_KEYS))
    actuators = _build(act, ActuatorParameters, **_overrides(act, _ACTUATOR_KEYS))
    _check_wire_limits(act, actuators)

    hid = top.table("hidden_effects", HiddenEffects.names())
    hidden = _build(hid, HiddenEffects, **{k: hid.number(k) for k in HiddenEffects.names()
                                           if hid.has(k)})
    if hidden.elevator_delay_s > MAX_ELEVATOR_DELAY_S:
        hid.fail(f"[hidden_effects] elevator_delay_s must be <= {MAX_ELEVATOR_DELAY_S:g}, got "
                 f"{hidden.elevator_delay_s:g}")
    _check_trimmable(ini, initial, actuators, hidden)

    raw_faults = data.get("faults", [])
    if not isinstance(raw_faults, list):
        top.fail("faults must be an array of tables ([[faults]])")
    fault_keys = ("time_s", "unit", "type", "instance", "severity", "clear_time_s")
    faults = tuple(sorted(
        (_fault(_Reader(source, f"[[faults]] #{i + 1}", f, fault_keys), duration_s, sensors)
         for i, f in enumerate(raw_faults)),
        key=lambda f: f.time_s,
    ))

    return Scenario(
        name=top.string("name", name if name is not None else source),
        description=top.string("description", ""),
        seed=top.integer("seed"),
        duration_s=duration_s,
        initial=initial,
        commands=commands,
        sensors=sensors,
        actuators=actuators,
        faults=faults,
        hidden_effects=hidden,
        lockstep_timeout_s=top.number("lockstep_timeout_s", 0.5, positive=True,
                                      maximum=MAX_LOCKSTEP_TIMEOUT_S),
    )


def available_scenarios() -> tuple[str, ...]:
    """Names of the packaged scenarios (``hil/scenarios/*.toml``)."""
    return tuple(sorted(p.stem for p in SCENARIO_DIR.glob("*.toml")))


def load_scenario(path_or_name: str | Path) -> Scenario:
    """Load a scenario file, or a packaged scenario by name (``"paper"``).

    A ``Path``, or a string containing a path separator or ending in ``.toml``, is a file;
    anything else is the name of a packaged scenario.
    """
    text = str(path_or_name)
    if isinstance(path_or_name, Path) or "/" in text or "\\" in text or text.endswith(".toml"):
        path = Path(path_or_name)
    else:
        path = SCENARIO_DIR / f"{text}.toml"
        if not path.is_file():
            raise ScenarioError(f"scenario {text!r}: no such packaged scenario; available: "
                                f"{', '.join(available_scenarios())}")
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError as exc:
        raise ScenarioError(f"scenario {path}: file not found") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"scenario {path.name}: not valid TOML: {exc}") from exc
    return parse_scenario(data, source=path.name, name=path.stem)


def first_damage(scenario: Scenario):
    """(time s, factor) of the scenario's first airframe damage, or None."""
    for f in scenario.faults:
        if f.unit == "airframe" and f.type == "damage":
            return f.time_s, f.severity
    return None
