"""Sensor models: the "IoT" side of Zhang et al. 2024 (§3.2, Fig. 2). Plant truth only.

Pure core: no sockets, no clock. Simulation time and the frame index come in with the
:class:`SensorTruth`; every random draw comes from the ``numpy.random.Generator`` given to
:class:`SensorModels`. Internal units throughout (ft, s, lbf, rad, °R); :mod:`hil.wire`
converts to SI.

Sensor units and the channels each one measures (its *channel vector*):

=====================  ===============================================  ==============
unit                   channels                                         stream
=====================  ===============================================  ==============
``GYRO``               body rates (p, q, r), rad/s                      IMU
``ACCEL``              specific force f_b (x, y, z), ft/s²              IMU
``AIR_DATA``           static p (psf), pitot − static q_c (psf), T (°R) air data
``NAVIGATION``         position NED (ft), velocity NED (ft/s),          navigation
                       pitch θ (rad), body rates (rad/s)
``ACTUATOR_POSITION``  elevator δe (rad), engine Φ                      actuators
=====================  ===============================================  ==============

Truth → ideal measurement (noise off):

* gyro  ω_b = (0, Q, 0);  accel f_b = the plant's true specific force.
* air data  p = p(h) (:func:`hil.atmosphere.static_pressure`),
  q_c = p_t(M, p) − p with the Rayleigh pitot formula (:func:`hil.atmosphere.pitot_pressure`),
  T = isothermal temperature; pressure altitude h_p = :func:`hil.atmosphere.pressure_altitude`
  of the *measured* (noisy, possibly faulty) static pressure, as an air-data computer does.
* navigation  r_ned = (x_north, 0, −h);  v_ned = (V cos γ, 0, −V sin γ) with γ = θ − α;
  pitch θ; body rates (0, Q, 0).
* actuator positions δe and Φ as the servo/engine report them. The applied commands and the
  saturation bits are plant bookkeeping, passed through exactly (no noise, no faults).

Noise model (when ``SensorConfig.enabled``): measurement = ideal + bias + white Gaussian
noise, independent per channel and per sample. Pressures have a noise σ proportional to the
reading (σ_p = k·p). Biases are constant: a configured value plus a draw N(0, σ_bias²) made
once when :class:`SensorModels` is built. ``enabled = False`` gives ideal sensors (no noise and
no bias, configured or drawn): outputs equal truth exactly.

Multi-rate sampling: the plant frame is ``frame_rate_hz`` (250 Hz, 4000 µs). A stream of rate
r is due on frames with ``frame_index % (frame_rate_hz // r) == 0``; r must divide the frame
rate.

Faults (:class:`SensorFault`) act at the sensor output, after noise. A unit that has no fresh
value on a frame (not due, OFF, dropped, SLOW, not yet delayed enough) gives ``None`` for a
stream of its own; in the shared IMU sample a missing gyro or accelerometer is a NaN vector
(the wire clears the matching ``fields_updated`` bits), and the IMU sample is ``None`` when
both are missing.

All values here are ASSUMED, typical of a navigation-grade IMU, a flush air-data system and an
INS/GNSS navigation solution; no public source gives this vehicle's sensors.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import NamedTuple

import numpy as np

from hil import atmosphere
from hil.measurements import (
    ActuatorSample,
    AirDataSample,
    ImuSample,
    NavSample,
    SensorFrame,
)
from hil.parameters import AtmosphereParameters
from hil.state import S, check_state

__all__ = [
    "ActuatorSensorConfig",
    "AirDataConfig",
    "FULL_SCALE",
    "ImuConfig",
    "NavigationConfig",
    "SensorConfig",
    "SensorFault",
    "SensorFaultType",
    "SensorModels",
    "SensorReadings",
    "SensorTruth",
    "SensorUnit",
    "decimation",
    "ideal_channels",
    "ideal_measurements",
    "is_due",
    "readings_frame",
]

#: Standard gravity used to express accelerometer specs in g, ft/s².
_G0_FPS2 = 32.174


# --------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class ImuConfig:
    """Accelerometer and gyro (one stream). ASSUMED navigation-grade values.

    Noise σ are per sample at ``rate_hz`` (1σ, white). Biases: ``*_bias`` is a configured
    constant (body axes x, y, z), ``*_bias_sigma`` the 1σ of a constant drawn at start-up.
    """

    rate_hz: int = 250
    accel_noise: float = 0.01 * _G0_FPS2  # ft/s² (≈ 0.01 g = 0.32 ft/s²)
    accel_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)  # ft/s²
    accel_bias_sigma: float = 1.0e-4 * _G0_FPS2  # ft/s² (≈ 100 µg turn-on bias)
    gyro_noise: float = 2.0e-4  # rad/s (≈ 0.011 °/s)
    gyro_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)  # rad/s
    gyro_bias_sigma: float = 5.0e-6  # rad/s (≈ 1 °/h)


@dataclass(frozen=True)
class AirDataConfig:
    """Flush air data (static and pitot pressures, static temperature). ASSUMED values."""

    rate_hz: int = 50
    static_pressure_noise_rel: float = 5.0e-4  # σ_p / p (0.05 % of reading)
    pitot_noise_rel: float = 5.0e-4  # σ_qc / q_c, on pitot − static (0.05 % of reading)
    temperature_noise: float = 0.9  # °R (0.5 K)


@dataclass(frozen=True)
class NavigationConfig:
    """Navigation solution (INS/GNSS blend). ASSUMED values, 1σ per axis."""

    rate_hz: int = 50
    position_noise: float = 3.0  # ft (≈ 1 m)
    velocity_noise: float = 0.3  # ft/s (≈ 0.1 m/s)
    pitch_noise: float = 1.0e-4  # rad (≈ 0.006°)
    rate_noise: float = 2.0e-4  # rad/s


@dataclass(frozen=True)
class ActuatorSensorConfig:
    """Actuator position sensors (elevator resolver, engine Φ). ASSUMED values."""

    rate_hz: int = 250
    elevator_noise: float = math.radians(0.02)  # rad (0.02°)
    phi_noise: float = 1.0e-3  # dimensionless


@dataclass(frozen=True)
class SensorConfig:
    """The sensor suite. ``enabled = False`` gives ideal sensors (exact truth).

    ``max_delay_s`` bounds the DELAYED fault (the length of each unit's history buffer).
    """

    imu: ImuConfig = field(default_factory=ImuConfig)
    air_data: AirDataConfig = field(default_factory=AirDataConfig)
    navigation: NavigationConfig = field(default_factory=NavigationConfig)
    actuators: ActuatorSensorConfig = field(default_factory=ActuatorSensorConfig)
    enabled: bool = True
    frame_rate_hz: int = 250
    max_delay_s: float = 2.0

    def __post_init__(self) -> None:
        if not (isinstance(self.frame_rate_hz, int) and self.frame_rate_hz > 0):
            raise ValueError(f"sensors.frame_rate_hz must be a positive integer, "
                             f"got {self.frame_rate_hz!r}")
        if 1_000_000 % self.frame_rate_hz != 0:
            raise ValueError(f"sensors.frame_rate_hz = {self.frame_rate_hz} Hz does not give an "
                             f"integer frame period in µs")
        for name in ("imu", "air_data", "navigation", "actuators"):
            decimation(getattr(self, name).rate_hz, self.frame_rate_hz, name=f"sensors.{name}")
        for group in (self.imu, self.air_data, self.navigation, self.actuators):
            for f in group.__dataclass_fields__:
                value = getattr(group, f)
                values = value if isinstance(value, tuple) else (value,)
                for v in values:
                    if not math.isfinite(v) or (f.endswith(("noise", "noise_rel", "sigma"))
                                                and v < 0.0):
                        raise ValueError(f"sensors.{type(group).__name__}.{f} must be finite"
                                         f" (and >= 0 for a σ), got {value!r}")
        if not (math.isfinite(self.max_delay_s) and self.max_delay_s >= 0.0):
            raise ValueError(f"sensors.max_delay_s must be >= 0, got {self.max_delay_s}")

    @property
    def frame_period_us(self) -> int:
        """Plant frame period, µs (4000 at 250 Hz)."""
        return 1_000_000 // self.frame_rate_hz

    def rate_of(self, unit: SensorUnit) -> int:
        """Output rate of a unit's stream, Hz."""
        return {
            SensorUnit.GYRO: self.imu.rate_hz,
            SensorUnit.ACCEL: self.imu.rate_hz,
            SensorUnit.AIR_DATA: self.air_data.rate_hz,
            SensorUnit.NAVIGATION: self.navigation.rate_hz,
            SensorUnit.ACTUATOR_POSITION: self.actuators.rate_hz,
        }[unit]


def decimation(rate_hz: int, frame_rate_hz: int = 250, name: str = "stream") -> int:
    """Frames per sample of a stream of rate ``rate_hz``: ``frame_rate_hz // rate_hz``.

    Raises ValueError when the rate is not a positive integer dividing the frame rate.
    """
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, int) or rate_hz <= 0:
        raise ValueError(f"{name}.rate_hz must be a positive integer, got {rate_hz!r}")
    if frame_rate_hz % rate_hz != 0:
        raise ValueError(f"{name}.rate_hz = {rate_hz} Hz does not divide the plant frame rate "
                         f"{frame_rate_hz} Hz (a stream must be due every whole number of "
                         f"frames)")
    return frame_rate_hz // rate_hz


def is_due(frame_index: int, rate_hz: int, frame_rate_hz: int = 250) -> bool:
    """True when a stream of ``rate_hz`` is due on frame ``frame_index``."""
    return frame_index % decimation(rate_hz, frame_rate_hz) == 0


# --------------------------------------------------------------------------- faults


class SensorUnit(StrEnum):
    """Faultable sensor units (values are the scenario-file names)."""

    GYRO = "gyro"
    ACCEL = "accel"
    AIR_DATA = "air_data"
    NAVIGATION = "navigation"
    ACTUATOR_POSITION = "actuator_position"


class SensorFaultType(StrEnum):
    """Sensor failure modes (after MAVLink FAILURE_TYPE). ``OK`` means no fault."""

    OK = "ok"
    OFF = "off"
    STUCK = "stuck"
    GARBAGE = "garbage"
    WRONG = "wrong"
    SLOW = "slow"
    DELAYED = "delayed"
    INTERMITTENT = "intermittent"


@dataclass(frozen=True)
class SensorFault:
    """A sensor fault; the meaning of ``severity`` depends on ``type``:

    * ``OK``, ``OFF``, ``STUCK``: unused. OFF: no output. STUCK: the unit keeps emitting the
      last value it output before the fault (at its normal rate; nothing if it had never
      output anything).
    * ``WRONG``: a bias added to every channel of the unit's raw measurement, in its internal
      unit: gyro rad/s (p, q, r); accel ft/s² (x, y, z); air data psf on the static pressure
      only (pressure altitude follows from it); navigation ft on each NED position component;
      actuator position rad on the elevator reading only.
    * ``SLOW``: output rate divided by this integer factor (≥ 1).
    * ``DELAYED``: delay in seconds (≥ 0, ≤ ``SensorConfig.max_delay_s``); the unit outputs
      the measurement it made ``severity`` s earlier (rounded down to its sample grid), stamped
      with the current time.
    * ``INTERMITTENT``: probability in [0, 1] that each due sample is dropped.
    * ``GARBAGE``: values drawn uniformly over ``severity`` × the unit's full-scale range
      (:data:`FULL_SCALE`), independent of truth; ``severity = 0`` means 1 (full scale).
    """

    type: SensorFaultType
    severity: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "type", SensorFaultType(self.type))
        s = float(self.severity)
        object.__setattr__(self, "severity", s)
        if not math.isfinite(s):
            raise ValueError(f"sensor fault {self.type}: severity must be finite, got {s}")
        if self.type is SensorFaultType.SLOW and not (s >= 1.0 and s == int(s)):
            raise ValueError(f"sensor fault slow: severity is the rate divisor, an integer >= 1, "
                             f"got {s}")
        if self.type is SensorFaultType.DELAYED and s < 0.0:
            raise ValueError(f"sensor fault delayed: severity is a delay in s, >= 0, got {s}")
        if self.type is SensorFaultType.INTERMITTENT and not 0.0 <= s <= 1.0:
            raise ValueError(f"sensor fault intermittent: severity is a drop probability in "
                             f"[0, 1], got {s}")
        if self.type is SensorFaultType.GARBAGE and s < 0.0:
            raise ValueError(f"sensor fault garbage: severity is a full-scale fraction >= 0, "
                             f"got {s}")


#: Full-scale ranges (low, high) per channel used by GARBAGE. ASSUMED: ±16 g accelerometer,
#: ±2000 °/s gyro, air data and navigation ranges wide enough for the whole envelope.
FULL_SCALE: dict[SensorUnit, tuple[np.ndarray, np.ndarray]] = {
    SensorUnit.GYRO: (np.full(3, -math.radians(2000.0)), np.full(3, math.radians(2000.0))),
    SensorUnit.ACCEL: (np.full(3, -16.0 * _G0_FPS2), np.full(3, 16.0 * _G0_FPS2)),
    # static p (psf), q_c (psf), T (°R)
    SensorUnit.AIR_DATA: (np.array([0.0, 0.0, 300.0]), np.array([2200.0, 20_000.0, 3000.0])),
    # position (3) ft, velocity (3) ft/s, pitch rad, rates (3) rad/s
    SensorUnit.NAVIGATION: (
        np.array([-1e6, -1e6, -2e5, -1e4, -1e4, -1e4, -math.pi, -35.0, -35.0, -35.0]),
        np.array([1e6, 1e6, 0.0, 1e4, 1e4, 1e4, math.pi, 35.0, 35.0, 35.0]),
    ),
    # elevator rad, Φ
    SensorUnit.ACTUATOR_POSITION: (np.array([-math.radians(30.0), 0.0]),
                                   np.array([math.radians(30.0), 1.2])),
}

#: Which channels of a unit's vector a WRONG bias shifts (see :class:`SensorFault`).
_BIAS_MASK: dict[SensorUnit, np.ndarray] = {
    SensorUnit.GYRO: np.ones(3),
    SensorUnit.ACCEL: np.ones(3),
    SensorUnit.AIR_DATA: np.array([1.0, 0.0, 0.0]),
    SensorUnit.NAVIGATION: np.array([1.0, 1.0, 1.0, 0, 0, 0, 0, 0, 0, 0]),
    SensorUnit.ACTUATOR_POSITION: np.array([1.0, 0.0]),
}


# --------------------------------------------------------------------------- truth


@dataclass(frozen=True)
class SensorTruth:
    """What the sensors sense on one plant frame (internal units).

    ``state`` is the (9,) state, index map :class:`hil.state.S`; ``specific_force_b`` the true
    (non-gravitational force)/mass in body FRD, ft/s²; ``north_position`` the downrange
    distance from the start, ft; actuator positions and the applied (limited) commands;
    ``saturation`` bits of :class:`hil.measurements.ActuatorSaturation`.
    """

    t_us: int
    frame_index: int
    state: np.ndarray
    specific_force_b: np.ndarray
    north_position: float
    phi: float
    elevator: float
    phi_command: float
    elevator_command: float
    saturation: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "state", check_state(self.state, "SensorTruth.state"))
        f = np.asarray(self.specific_force_b, dtype=float)
        if f.shape != (3,):
            raise ValueError(f"SensorTruth.specific_force_b must have shape (3,), got {f.shape}")
        object.__setattr__(self, "specific_force_b", f)
        if self.frame_index < 0:
            raise ValueError(f"SensorTruth.frame_index must be >= 0, got {self.frame_index}")


def ideal_measurements(truth: SensorTruth,
                       atm: AtmosphereParameters) -> dict[SensorUnit, np.ndarray]:
    """Noise-free channel vector of every unit (see the module docstring for the layout)."""
    x = truth.state
    h, V, alpha, theta, q = x[S.H], x[S.V], x[S.ALPHA], x[S.THETA], x[S.Q]
    rate_b = np.array([0.0, q, 0.0])
    p_static = atmosphere.static_pressure(h, atm)
    # Pitot behind the normal shock (Rayleigh) minus static.
    q_c = atmosphere.pitot_pressure(atmosphere.mach(V, h, atm), p_static) - p_static
    # Flight-path angle γ = θ − α; velocity in NED, down positive.
    gamma = theta - alpha
    return {
        SensorUnit.GYRO: rate_b,
        SensorUnit.ACCEL: truth.specific_force_b.copy(),
        SensorUnit.AIR_DATA: np.array([p_static, q_c, atmosphere.temperature(h, atm)]),
        SensorUnit.NAVIGATION: np.concatenate([
            [truth.north_position, 0.0, -h],
            [V * math.cos(gamma), 0.0, -V * math.sin(gamma)],
            [theta],
            rate_b,
        ]),
        SensorUnit.ACTUATOR_POSITION: np.array([truth.elevator, truth.phi]),
    }


def _noise_sigma(config: SensorConfig, unit: SensorUnit, ideal: np.ndarray) -> np.ndarray:
    """Per-channel 1σ of the white noise of ``unit`` (pressures relative to the reading)."""
    if unit is SensorUnit.GYRO:
        return np.full(3, config.imu.gyro_noise)
    if unit is SensorUnit.ACCEL:
        return np.full(3, config.imu.accel_noise)
    if unit is SensorUnit.AIR_DATA:
        a = config.air_data
        return np.array([a.static_pressure_noise_rel * abs(ideal[0]),
                         a.pitot_noise_rel * abs(ideal[1]), a.temperature_noise])
    if unit is SensorUnit.NAVIGATION:
        n = config.navigation
        return np.concatenate([np.full(3, n.position_noise), np.full(3, n.velocity_noise),
                               [n.pitch_noise], np.full(3, n.rate_noise)])
    a = config.actuators
    return np.array([a.elevator_noise, a.phi_noise])


def ideal_channels(unit: SensorUnit, state, specific_force_b, north_position: float,
                   phi: float, elevator: float, atm: AtmosphereParameters) -> list[float]:
    """One unit's noise-free channel vector of :func:`ideal_measurements`, over floats.

    The fast form the plant uses every frame (only the units that are due are evaluated):
    ``state`` a sequence of 9 floats (S order), ``specific_force_b`` 3 floats. The same
    operations as :func:`ideal_measurements`, hence the same values (tests/test_sensors.py).
    """
    if unit is SensorUnit.GYRO:
        return [0.0, state[4], 0.0]  # (0, Q, 0)
    if unit is SensorUnit.ACCEL:
        return [specific_force_b[0], specific_force_b[1], specific_force_b[2]]
    if unit is SensorUnit.ACTUATOR_POSITION:
        return [elevator, phi]
    h, V = state[0], state[1]  # S.H, S.V (plain indices: this runs every frame)
    if unit is SensorUnit.AIR_DATA:
        p_static = atmosphere.static_pressure_scalar(h, atm)
        # Pitot behind the normal shock (Rayleigh) minus static.
        mach = V / atmosphere.speed_of_sound_scalar(atm)
        q_c = atmosphere.pitot_pressure_scalar(mach, p_static) - p_static
        return [p_static, q_c, atm.temperature]
    theta = state[3]  # S.THETA
    gamma = theta - state[2]  # γ = θ − α
    return [north_position, 0.0, -h, V * math.cos(gamma), 0.0, -V * math.sin(gamma), theta,
            0.0, state[4], 0.0]


# --------------------------------------------------------------------------- readings


class SensorReadings(NamedTuple):
    """One frame's sensor outputs as plain floats: what :class:`SensorFrame` holds, without
    its objects (the plant's per-frame form; :func:`readings_frame` gives the frame).

    Each stream is None when its unit has no fresh value on this frame, else a list of floats
    in internal units: ``gyro`` (p, q, r) rad/s and ``accel`` f_b (x, y, z) ft/s², body FRD;
    ``air`` [static p psf, q_c psf, pressure altitude ft, T °R] (the fields of
    :class:`~hil.measurements.AirDataSample`); ``nav`` [r_ned (3) ft, v_ned (3) ft/s, θ rad,
    ω_b (3) rad/s]; ``actuators`` (δe rad, Φ, δe_c' rad, Φ_c', saturation bits) (the fields of
    :class:`~hil.measurements.ActuatorSample`).
    """

    t_us: int
    gyro: list | None
    accel: list | None
    air: list | None
    nav: list | None
    actuators: tuple | None


def readings_frame(readings: SensorReadings) -> SensorFrame:
    """The :class:`SensorFrame` of ``readings``: the IMU sample when the gyro or the
    accelerometer has a value (the other a NaN vector), every other stream as it is."""
    t, gyro, accel, a, n, p = readings
    imu = None
    if gyro is not None or accel is not None:
        imu = ImuSample(t_us=t,
                        specific_force_b=np.array(accel if accel is not None else _NAN3),
                        rate_b=np.array(gyro if gyro is not None else _NAN3))
    air = None
    if a is not None:
        air = AirDataSample(t_us=t, static_pressure=a[0], pitot_minus_static=a[1],
                            pressure_altitude=a[2], temperature=a[3])
    nav = None
    if n is not None:
        nav = NavSample(t_us=t, position_ned=np.array(n[0:3]), velocity_ned=np.array(n[3:6]),
                        pitch=n[6], rate_b=np.array(n[7:10]))
    act = None
    if p is not None:
        act = ActuatorSample(t_us=t, elevator=p[0], phi=p[1], elevator_command=p[2],
                             phi_command=p[3], saturation=p[4])
    return SensorFrame(t_us=t, imu=imu, air=air, nav=nav, actuators=act)


_NAN3 = (math.nan, math.nan, math.nan)


# --------------------------------------------------------------------------- the models


#: Samples of random numbers each unit draws from its generators at once. A block of
#: ``standard_normal((k, n))`` (or ``random``) holds, row by row, exactly the numbers that k
#: successive calls ``standard_normal(n)`` would return (numpy's Generator fills in order and
#: keeps no state between calls but the bit generator's), so drawing ahead changes no value,
#: it only saves a numpy call per sample (checked in tests/test_sensors.py).
_DRAW_BLOCK = 256


class _Draws:
    """Rows of ``n`` numbers from one generator, drawn ``_DRAW_BLOCK`` rows at a time:
    ``next()`` gives the list that ``draw(n)`` would give on the same call."""

    __slots__ = ("_draw", "_n", "_rows", "_i")

    def __init__(self, draw, n: int) -> None:
        self._draw, self._n, self._rows, self._i = draw, n, [], 0

    def next(self) -> list[float]:
        if self._i == len(self._rows):
            self._rows, self._i = self._draw((_DRAW_BLOCK, self._n)).tolist(), 0
        row = self._rows[self._i]
        self._i += 1
        return row


@dataclass
class _UnitState:
    """Mutable per-unit state of :class:`SensorModels` (history, last output, fault phase)."""

    noise_rng: np.random.Generator
    fault_rng: np.random.Generator
    bias: np.ndarray
    history: deque  # (t_us, measured vector) of every due sample, newest last
    decimation: int = 1  # frames per sample of the unit's stream
    bias_values: tuple = ()  # ``bias`` as floats
    sigma: tuple | None = None  # constant per-channel noise σ (None: depends on the reading)
    white: _Draws | None = None  # N(0, 1) per channel, from noise_rng
    uniforms: _Draws | None = None  # [drop, garbage per channel] uniforms, from fault_rng
    last_output: np.ndarray | list | None = None  # (a list from sample_readings)
    fault: SensorFault | None = None
    stuck_value: np.ndarray | list | None = None
    slow_count: int = 0


class SensorModels:
    """The plant's sensor suite: truth in, :class:`SensorFrame` out, one call per frame.

    Random streams: the generator given here seeds one independent noise stream and one fault
    stream per unit, so the noise of a unit does not depend on faults anywhere (a cleared fault
    gives back exactly the fault-free output) and the same seed gives the same frames.
    """

    def __init__(self, config: SensorConfig, atmosphere: AtmosphereParameters,
                 rng: np.random.Generator) -> None:
        self.config = config
        self.atmosphere = atmosphere
        seeds = np.random.SeedSequence(rng.integers(0, 2**63, size=4)).spawn(2 * len(SensorUnit))
        self._units: dict[SensorUnit, _UnitState] = {}
        for i, unit in enumerate(SensorUnit):
            noise_rng = np.random.default_rng(seeds[2 * i])
            fault_rng = np.random.default_rng(seeds[2 * i + 1])
            rate = config.rate_of(unit)
            depth = int(math.ceil(config.max_delay_s * rate)) + 2
            bias = self._initial_bias(unit, noise_rng)
            probe = np.ones(len(bias))  # σ of units other than air data does not depend on it
            self._units[unit] = _UnitState(
                noise_rng=noise_rng,
                fault_rng=fault_rng,
                bias=bias,
                history=deque(maxlen=depth),
                decimation=decimation(rate, config.frame_rate_hz),
                bias_values=tuple(bias.tolist()),
                sigma=None if unit is SensorUnit.AIR_DATA
                else tuple(_noise_sigma(config, unit, probe).tolist()),
                white=_Draws(noise_rng.standard_normal, len(bias)),
                uniforms=_Draws(fault_rng.random, 1 + len(bias)),
            )

    def _initial_bias(self, unit: SensorUnit, rng: np.random.Generator) -> np.ndarray:
        """Constant bias: configured + N(0, σ_bias²) drawn once (zero with noise off)."""
        imu = self.config.imu
        if unit is SensorUnit.GYRO:
            configured, sigma = np.asarray(imu.gyro_bias, float), imu.gyro_bias_sigma
        elif unit is SensorUnit.ACCEL:
            configured, sigma = np.asarray(imu.accel_bias, float), imu.accel_bias_sigma
        else:
            return np.zeros_like(FULL_SCALE[unit][0])
        draw = rng.standard_normal(3)  # drawn whatever the switch, so streams stay aligned
        if not self.config.enabled:
            return np.zeros(3)
        return configured + sigma * draw

    @property
    def biases(self) -> dict[SensorUnit, np.ndarray]:
        """The constant biases in force (truth, for evaluation)."""
        return {u: s.bias.copy() for u, s in self._units.items()}

    # ---------------------------------------------------------------- one unit

    def _measure(self, unit: SensorUnit, ideal, state: _UnitState | None = None) -> np.ndarray:
        """ideal + bias + white noise (the noise is drawn even with noise off).

        ``ideal`` is the unit's channel vector (a sequence of floats); per channel
        measured = (ideal + bias) + σ·w, w ~ N(0, 1), σ from :func:`_noise_sigma`.
        ``state`` is the unit's (looked up when not given).
        """
        state = self._units[unit] if state is None else state
        white = state.white.next()  # = noise_rng.standard_normal(n), drawn ahead
        if not self.config.enabled:
            return np.array(ideal, dtype=float)
        sigma = state.sigma
        if sigma is None:  # air data: σ relative to the reading
            a = self.config.air_data
            sigma = (a.static_pressure_noise_rel * abs(ideal[0]),
                     a.pitot_noise_rel * abs(ideal[1]), a.temperature_noise)
        return np.array([v + b + s * w for v, b, s, w
                         in zip(ideal, state.bias_values, sigma, white, strict=True)])

    def _apply_fault(self, unit: SensorUnit, t_us: int, measured: np.ndarray,
                     fault: SensorFault | None,
                     state: _UnitState | None = None) -> np.ndarray | None:
        """The unit's output on a due frame, after its fault (None: no fresh value)."""
        state = self._units[unit] if state is None else state
        # Draw fault randomness every due sample, whatever the fault, so a fault's random
        # pattern depends only on the seed and the sample index.
        # = fault_rng.random() then fault_rng.random(n): the same numbers, drawn ahead
        draws = state.uniforms.next()
        if fault is None:
            return measured
        u_drop, u_garbage = draws[0], np.array(draws[1:])
        kind = fault.type
        if kind is SensorFaultType.OK:
            return measured
        if kind is SensorFaultType.OFF:
            return None
        if kind is SensorFaultType.STUCK:
            return None if state.stuck_value is None else np.array(state.stuck_value, dtype=float)
        if kind is SensorFaultType.WRONG:
            return measured + fault.severity * _BIAS_MASK[unit]
        if kind is SensorFaultType.SLOW:
            keep = state.slow_count % int(fault.severity) == 0
            state.slow_count += 1
            return measured if keep else None
        if kind is SensorFaultType.INTERMITTENT:
            return None if u_drop < fault.severity else measured
        if kind is SensorFaultType.GARBAGE:
            lo, hi = FULL_SCALE[unit]
            scale = fault.severity if fault.severity > 0.0 else 1.0
            mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo) * scale
            return mid + half * (2.0 * u_garbage - 1.0)
        if kind is SensorFaultType.DELAYED:
            if fault.severity > self.config.max_delay_s + 1e-12:
                raise ValueError(f"sensor fault delayed on {unit}: delay {fault.severity} s "
                                 f"exceeds sensors.max_delay_s = {self.config.max_delay_s} s")
            wanted = t_us - int(round(fault.severity * 1_000_000))
            for t_sample, value in reversed(state.history):
                if t_sample <= wanted:
                    return np.array(value, dtype=float)  # (a new array: history keeps its own)
            return None
        raise AssertionError(f"unhandled sensor fault type {kind}")  # pragma: no cover

    def _update_fault(self, unit: SensorUnit, fault: SensorFault | None) -> None:
        """Track fault onset/clear: a new fault resets the unit's fault phase."""
        if fault is not None and fault.type is SensorFaultType.OK:
            fault = None
        state = self._units[unit]
        if fault == state.fault:
            return
        state.fault = fault
        state.slow_count = 0
        # STUCK holds the last output before the fault.
        state.stuck_value = None if state.last_output is None else state.last_output.copy()

    # ---------------------------------------------------------------- public

    def sample(self, truth: SensorTruth,
               faults: Mapping[SensorUnit, SensorFault] | None = None) -> SensorFrame:
        """Sensor outputs for one frame: the streams that are due (IMU every frame).

        ``faults`` maps a unit to its active fault; a unit absent (or ``OK``) is healthy.
        Call once per plant frame, in frame order.
        """
        return self.sample_values(
            truth.t_us, truth.frame_index, truth.state.tolist(),
            truth.specific_force_b.tolist(), float(truth.north_position), float(truth.phi),
            float(truth.elevator), float(truth.phi_command), float(truth.elevator_command),
            int(truth.saturation), faults)

    def sample_values(self, t_us: int, frame_index: int, state, specific_force_b,
                      north_position: float, phi: float, elevator: float, phi_command: float,
                      elevator_command: float, saturation: int = 0,
                      faults: Mapping[SensorUnit, SensorFault] | None = None) -> SensorFrame:
        """:meth:`sample` with the truth given as floats (the fields of
        :class:`SensorTruth`, unchecked; ``state`` 9 floats, ``specific_force_b`` 3 floats):
        the plant's per-frame call, without building and validating a SensorTruth."""
        faults = {} if faults is None else faults
        for unit in faults:
            SensorUnit(unit)  # unknown key → ValueError
        # in SensorUnit order (self._units was filled in it), no enum hashing on this path
        outputs: list[np.ndarray | None] = []
        for unit, unit_state in self._units.items():
            fault = faults.get(unit) if faults else None
            if fault is not unit_state.fault:  # (_update_fault returns early when equal)
                self._update_fault(unit, fault)
            if frame_index % unit_state.decimation:
                outputs.append(None)
                continue
            ideal = ideal_channels(unit, state, specific_force_b, north_position, phi, elevator,
                                   self.atmosphere)
            measured = self._measure(unit, ideal, unit_state)
            unit_state.history.append((t_us, measured))
            out = self._apply_fault(unit, t_us, measured, unit_state.fault, unit_state)
            if out is not None:
                unit_state.last_output = out
            outputs.append(out)
        return self._frame(t_us, phi_command, elevator_command, saturation, *outputs)

    def sample_readings(self, t_us: int, frame_index: int, state, specific_force_b,
                        north_position: float, phi: float, elevator: float,
                        phi_command: float, elevator_command: float, saturation: int = 0,
                        faults: Mapping[SensorUnit, SensorFault] | None = None
                        ) -> SensorReadings:
        """:meth:`sample_values` as :class:`SensorReadings` (plain floats, no frame objects):
        the same draws in the same order and the same arithmetic, hence the same values
        (``readings_frame(sample_readings(...))`` equals ``sample_values(...)``, bit for bit,
        tests/test_sensors.py). The plant's per-frame call."""
        if faults:
            for unit in faults:
                SensorUnit(unit)  # unknown key → ValueError
        enabled = self.config.enabled
        atm = self.atmosphere
        outputs: list[list | None] = []
        for unit, unit_state in self._units.items():  # in SensorUnit order
            fault = faults.get(unit) if faults else None
            if fault is not unit_state.fault:  # (_update_fault returns early when equal)
                self._update_fault(unit, fault)
            if frame_index % unit_state.decimation:
                outputs.append(None)
                continue
            ideal = ideal_channels(unit, state, specific_force_b, north_position, phi, elevator,
                                   atm)
            # _measure: per channel (ideal + bias) + σ·w, w ~ N(0, 1) (drawn even with noise
            # off)
            white = unit_state.white.next()
            if enabled:
                sigma = unit_state.sigma
                if sigma is None:  # air data: σ relative to the reading
                    a = self.config.air_data
                    sigma = (a.static_pressure_noise_rel * abs(ideal[0]),
                             a.pitot_noise_rel * abs(ideal[1]), a.temperature_noise)
                measured = [v + b + s * w for v, b, s, w
                            in zip(ideal, unit_state.bias_values, sigma, white, strict=True)]
            else:
                measured = [float(v) for v in ideal]
            unit_state.history.append((t_us, measured))
            if unit_state.fault is None:
                unit_state.uniforms.next()  # the fault stream's draws of _apply_fault
                out = measured
            else:
                faulty = self._apply_fault(unit, t_us, np.array(measured), unit_state.fault,
                                           unit_state)
                out = None if faulty is None else faulty.tolist()
            if out is not None:
                unit_state.last_output = out
            outputs.append(out)
        gyro, accel, air, nav, act = outputs
        if air is not None:  # + pressure altitude of the measured static pressure
            air = [air[0], air[1], atmosphere.pressure_altitude_scalar(air[0], atm), air[2]]
        if act is not None:  # + the applied commands and the saturation bits (exact)
            act = (act[0], act[1], elevator_command, phi_command, saturation)
        return SensorReadings(t_us, gyro, accel, air, nav, act)

    def _frame(self, t: int, phi_command: float, elevator_command: float, saturation: int,
               gyro, accel, a, n, p) -> SensorFrame:
        """The SensorFrame of the units' outputs (gyro, accel, air data, navigation,
        actuator position; None where a unit has no fresh value)."""
        imu = None
        if gyro is not None or accel is not None:
            imu = ImuSample(t_us=t,
                            specific_force_b=accel if accel is not None else np.full(3, np.nan),
                            rate_b=gyro if gyro is not None else np.full(3, np.nan))
        air = None
        if a is not None:
            air = AirDataSample(
                t_us=t,
                static_pressure=float(a[0]),
                pitot_minus_static=float(a[1]),
                pressure_altitude=atmosphere.pressure_altitude_scalar(float(a[0]),
                                                                      self.atmosphere),
                temperature=float(a[2]),
            )
        nav = None
        if n is not None:
            nav = NavSample(t_us=t, position_ned=n[0:3].copy(), velocity_ned=n[3:6].copy(),
                            pitch=float(n[6]), rate_b=n[7:10].copy())
        act = None
        if p is not None:
            act = ActuatorSample(t_us=t, elevator=float(p[0]), phi=float(p[1]),
                                 elevator_command=elevator_command,
                                 phi_command=phi_command, saturation=saturation)
        return SensorFrame(t_us=t, imu=imu, air=air, nav=nav, actuators=act)
