"""The wire schema: domain values (internal US units) ↔ MAVLink 2 messages (SI).

Every process (plant, onboard flight computer, ground station, log readers) uses this one
module to turn values into messages and back. It is the only place where units are converted
between the internal system (ft, slug, s, lbf, rad, °R; see :mod:`hil.units`) and the SI units
that the MAVLink message definitions prescribe. ``docs/protocol.md`` is the human-readable
form of the contract written here; the two must agree.

Design rules:

* MAVLink 2 only. ``MAVLINK20=1`` is set before pymavlink is imported and the v2.0 ``common``
  dialect is imported directly (no ``mavutil``, no auto-switching parser).
* Functional: encoders take domain values and return pymavlink message objects; decoders take
  message objects and return domain values. No sockets, no clocks, no hidden state. Packing
  (sequence numbers, ids, signing) is the job of :mod:`hil.link`.
* Decoders validate what arrives and raise a :class:`WireError` subclass with a clear message
  when a value is not finite, out of range, or the message is not the one expected. The caller
  counts rejections; nothing is silently clamped on the receiving side.
* Encoders refuse values that the message could not carry faithfully (non-finite where not
  allowed, outside the float32 range, out of the channel range): no field saturates or wraps.

Message set (ids pinned by ``tests/test_wire.py``):

======================  =======  ===========================================================
HIL_SENSOR              107      IMU + air data, one per lockstep frame (the frame's last)
ODOMETRY                331      navigation solution (float position, velocity, attitude)
ACTUATOR_OUTPUT_STATUS  375      measured actuator positions and the commands applied
HIL_ACTUATOR_CONTROLS   93       flight computer → plant, normalised controls (lockstep)
DEBUG_FLOAT_ARRAY       350      plant truth (evaluation only), on the truth component
COMMAND_LONG            76       MAV_CMD_INJECT_FAILURE (420), ground → plant
COMMAND_ACK             77       answer to a command
HEARTBEAT               0        1 Hz on every link
NAMED_VALUE_INT/FLOAT   252/251  counters and custom values (names ≤ 10 characters)
STATUSTEXT              253      human-readable events
======================  =======  ===========================================================
"""

from __future__ import annotations

import functools
import math
import operator
import os
import types
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402  (MAVLINK20 must be set first)

from hil.measurements import (  # noqa: E402
    ActuatorCommand,
    ActuatorSample,
    AirDataSample,
    ImuSample,
    NavSample,
    OnboardTelemetry,
    SensorFrame,
    TruthSample,
)
from hil.units import (  # noqa: E402
    RAD_PER_DEG,
    celsius_to_rankine,
    ft_to_m,
    hpa_to_psf,
    m_to_ft,
    psf_to_hpa,
    rankine_to_celsius,
)

# ---------------------------------------------------------------------------------------------
# Errors
# ---------------------------------------------------------------------------------------------


class WireError(ValueError):
    """A value cannot be put on, or accepted from, the wire. The caller counts these."""


class NonFiniteError(WireError):
    """A field that must be finite is NaN or ±inf."""


class OutOfRangeError(WireError):
    """A value lies outside the range its field or channel can carry."""


class WrongMessageError(WireError):
    """The message is not of the expected type, frame, name or layout."""


class InconsistentFrameError(WireError):
    """The pieces of one sensor frame do not agree (for example their time stamps differ)."""


# ---------------------------------------------------------------------------------------------
# Identities, ports, links
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Identity:
    """Who sends: MAVLink system and component ids, and what the HEARTBEAT says."""

    system_id: int
    component_id: int
    mav_type: int  # MAV_TYPE of the HEARTBEAT
    autopilot: int  # MAV_AUTOPILOT of the HEARTBEAT


#: The plant's HIL-link side (frames, HEARTBEAT, counters and notices on the HIL link; the
#: flight computer forwards all of it to the ground under these ids).
PLANT = Identity(
    1, mavlink.MAV_COMP_ID_USER1, mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID
)
#: The plant's command-link side (HEARTBEAT, counters, COMMAND_ACK, STATUSTEXT on the command
#: link): a component of its own, so that every (system, component) reaches the ground by one
#: path only and a live observer of either link sees its numbers without gaps (issue 13 §1).
PLANT_COMMAND = Identity(
    1, mavlink.MAV_COMP_ID_USER3, mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID
)
#: The plant's truth stream (DEBUG_FLOAT_ARRAY "truth"), a separate component of system 1.
PLANT_TRUTH = Identity(
    1, mavlink.MAV_COMP_ID_USER2, mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID
)
#: The onboard flight computer: the vehicle's autopilot.
ONBOARD = Identity(
    1, mavlink.MAV_COMP_ID_AUTOPILOT1, mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_GENERIC
)
#: The ground station.
GROUND = Identity(
    255, mavlink.MAV_COMP_ID_MISSIONPLANNER, mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID
)

#: Default host of every link (all three processes on one machine).
DEFAULT_HOST = "127.0.0.1"
#: HIL link: the plant binds this port; the flight computer sends to it first.
HIL_PORT = 14560
#: Telemetry link: the ground station binds this port; the flight computer sends to it.
TELEMETRY_PORT = 14550
#: Command link (signed): the plant binds this port; the ground station sends to it first.
COMMAND_PORT = 14580

#: MAVLink 2 signing link ids (the sender's channel), one per link.
HIL_LINK_ID = 0
TELEMETRY_LINK_ID = 1
COMMAND_LINK_ID = 2

#: Nominal rates of the plant's streams, Hz (the plant schedules; these document the contract).
FRAME_RATE_HZ = 250.0  # lockstep frames: HIL_SENSOR (IMU every frame), ACTUATOR_OUTPUT_STATUS
AIR_DATA_RATE_HZ = 50.0  # air-data bits of HIL_SENSOR
NAV_RATE_HZ = 50.0  # ODOMETRY
TRUTH_RATE_HZ = 50.0  # DEBUG_FLOAT_ARRAY "truth" on the command link
HEARTBEAT_RATE_HZ = 1.0
COUNTER_RATE_HZ = 1.0  # NAMED_VALUE_INT counters

# Message ids this contract relies on.
MSG_ID_HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
MSG_ID_COMMAND_LONG = mavlink.MAVLINK_MSG_ID_COMMAND_LONG
MSG_ID_COMMAND_ACK = mavlink.MAVLINK_MSG_ID_COMMAND_ACK
MSG_ID_HIL_ACTUATOR_CONTROLS = mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
MSG_ID_HIL_SENSOR = mavlink.MAVLINK_MSG_ID_HIL_SENSOR
MSG_ID_NAMED_VALUE_FLOAT = mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT
MSG_ID_NAMED_VALUE_INT = mavlink.MAVLINK_MSG_ID_NAMED_VALUE_INT
MSG_ID_STATUSTEXT = mavlink.MAVLINK_MSG_ID_STATUSTEXT
MSG_ID_ODOMETRY = mavlink.MAVLINK_MSG_ID_ODOMETRY
MSG_ID_DEBUG_FLOAT_ARRAY = mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY
MSG_ID_ACTUATOR_OUTPUT_STATUS = mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS


def new_mavlink(identity: Identity) -> mavlink.MAVLink:
    """A pymavlink codec object for ``identity``: MAVLink 2 from the start, no file, unsigned.

    Use it to pack messages (``msg.pack(mav)``) and to decode them (``mav.decode``/
    ``mav.parse_buffer``). :class:`hil.link.MavEndpoint` owns one and sets up signing on it.
    """
    return mavlink.MAVLink(None, srcSystem=identity.system_id, srcComponent=identity.component_id)


# ---------------------------------------------------------------------------------------------
# Field helpers
# ---------------------------------------------------------------------------------------------

#: Largest finite float32.
FLOAT32_MAX = float(np.finfo(np.float32).max)
_UINT64_LIMIT = 2**64


def _time_us(t_us, what: str) -> int:
    """Check a simulation time stamp: an integer number of µs in [0, 2⁶⁴)."""
    try:
        value = operator.index(t_us)
    except TypeError:
        raise WireError(f"{what}: time must be an integer number of µs, got {t_us!r}") from None
    if not 0 <= value < _UINT64_LIMIT:
        raise OutOfRangeError(f"{what}: time {value} µs does not fit uint64")
    return value


def _float32(value, what: str, allow_non_finite: bool = False) -> float:
    """Check that ``value`` fits a float32 field without overflow (and is finite unless allowed)."""
    value = float(value)
    if math.isnan(value) or math.isinf(value):
        if allow_non_finite:
            return value
        raise NonFiniteError(f"{what} is {value}; it must be finite")
    if abs(value) > FLOAT32_MAX:
        raise OutOfRangeError(f"{what} = {value:g} overflows a float32 field")
    return value


def _vector3(values, what: str) -> np.ndarray:
    """A 3-vector as a float array of shape (3,)."""
    array = np.asarray(values, dtype=float)
    if array.shape != (3,):
        raise WireError(f"{what} must have shape (3,), got {array.shape}")
    return array


def _expect(msg, type_name: str) -> None:
    if msg.get_type() != type_name:
        raise WrongMessageError(f"expected {type_name}, got {msg.get_type()}")


def _finite_received(value, what: str) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise NonFiniteError(f"received {what} = {value}; it must be finite")
    return value


def _name_bytes(name: str, what: str, max_len: int = 10) -> bytes:
    """A MAVLink char[] name: ASCII, 1..max_len characters."""
    try:
        raw = name.encode("ascii")
    except UnicodeEncodeError:
        raise WireError(f"{what} {name!r} must be ASCII") from None
    if not 1 <= len(raw) <= max_len or b"\x00" in raw:
        raise WireError(f"{what} {name!r} must be 1..{max_len} characters without NUL")
    return raw


# ---------------------------------------------------------------------------------------------
# HIL_ACTUATOR_CONTROLS (93): the channel map
# ---------------------------------------------------------------------------------------------

#: controls[0]: elevator, δe = controls[0] · ELEVATOR_FULL_SCALE, controls[0] ∈ [−1, 1].
ELEVATOR_CHANNEL = 0
#: controls[1]: engine Φ in throttle convention, Φ = controls[1] · PHI_FULL_SCALE, ∈ [0, 1].
PHI_CHANNEL = 1
#: Elevator full scale, rad (30°; the published travel is ±30°).
ELEVATOR_FULL_SCALE = 30.0 * RAD_PER_DEG
#: Φ full scale (the published Φ range is [0, 1.2]).
PHI_FULL_SCALE = 1.2
#: HIL_ACTUATOR_CONTROLS carries 16 channels; channels 2..15 are unused and sent as 0.
N_CONTROL_CHANNELS = 16
#: ``mode`` sent by the flight computer: armed, hardware-in-the-loop.
CONTROL_MODE = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_HIL_ENABLED
#: ``flags`` bit set when the flight computer runs in lockstep with the plant.
LOCKSTEP_FLAG = mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
# Normalised commands this close beyond a channel limit are representation noise (for example
# δe = 30° computed another way) and are put exactly on the limit by the encoder.
_CHANNEL_SLACK = 1e-9


def _normalised(value: float, low: float, high: float, what: str) -> float:
    """Encoder side: a normalised control, checked against [low, high] with a tiny slack."""
    value = _float32(value, what)
    if value < low - _CHANNEL_SLACK or value > high + _CHANNEL_SLACK:
        raise OutOfRangeError(f"{what} = {value!r} is outside [{low}, {high}]")
    return min(max(value, low), high)


def encode_actuator_command_reference(
    command: ActuatorCommand,
) -> mavlink.MAVLink_hil_actuator_controls_message:
    """ActuatorCommand (Φ, δe rad) → HIL_ACTUATOR_CONTROLS.

    ``time_usec`` is ``command.t_us``: in lockstep, the time of the sensor frame it answers.
    Raises :class:`OutOfRangeError` when δe is outside ±30° or Φ outside [0, 1.2]: the flight
    computer must saturate its own commands; the wire never clips them silently.
    """
    t_us = _time_us(command.t_us, "HIL_ACTUATOR_CONTROLS")
    controls = [0.0] * N_CONTROL_CHANNELS
    controls[ELEVATOR_CHANNEL] = _normalised(
        float(command.elevator) / ELEVATOR_FULL_SCALE, -1.0, 1.0, "elevator δe/30°"
    )
    controls[PHI_CHANNEL] = _normalised(float(command.phi) / PHI_FULL_SCALE, 0.0, 1.0, "Φ/1.2")
    flags = LOCKSTEP_FLAG if command.lockstep else 0
    return mavlink.MAVLink_hil_actuator_controls_message(t_us, controls, CONTROL_MODE, flags)


def decode_actuator_command_reference(msg) -> ActuatorCommand:
    """HIL_ACTUATOR_CONTROLS → ActuatorCommand (Φ, δe rad).

    Rejects (raises) NaN/inf in any channel, controls[0] outside [−1, 1], controls[1] outside
    [0, 1], and unused channels outside [−1, 1]. ``mode`` is informational and not checked.
    """
    _expect(msg, "HIL_ACTUATOR_CONTROLS")
    controls = list(msg.controls)
    for index, value in enumerate(controls):
        if not math.isfinite(value):
            raise NonFiniteError(f"HIL_ACTUATOR_CONTROLS controls[{index}] is {value}")
    elevator_norm = controls[ELEVATOR_CHANNEL]
    phi_norm = controls[PHI_CHANNEL]
    if not -1.0 <= elevator_norm <= 1.0:
        raise OutOfRangeError(
            f"HIL_ACTUATOR_CONTROLS controls[{ELEVATOR_CHANNEL}] (elevator) = {elevator_norm} "
            "is outside [-1, 1]"
        )
    if not 0.0 <= phi_norm <= 1.0:
        raise OutOfRangeError(
            f"HIL_ACTUATOR_CONTROLS controls[{PHI_CHANNEL}] (Φ) = {phi_norm} is outside [0, 1]"
        )
    for index, value in enumerate(controls):
        if not -1.0 <= value <= 1.0:
            raise OutOfRangeError(
                f"HIL_ACTUATOR_CONTROLS controls[{index}] = {value} is outside [-1, 1]"
            )
    return ActuatorCommand(
        t_us=int(msg.time_usec),
        phi=phi_norm * PHI_FULL_SCALE,
        elevator=elevator_norm * ELEVATOR_FULL_SCALE,
        lockstep=bool(msg.flags & LOCKSTEP_FLAG),
    )


# ---------------------------------------------------------------------------------------------
# HIL_SENSOR (107): IMU and air data
# ---------------------------------------------------------------------------------------------

_ACCEL_FIELDS = (
    ("xacc", mavlink.HIL_SENSOR_UPDATED_XACC),
    ("yacc", mavlink.HIL_SENSOR_UPDATED_YACC),
    ("zacc", mavlink.HIL_SENSOR_UPDATED_ZACC),
)
_GYRO_FIELDS = (
    ("xgyro", mavlink.HIL_SENSOR_UPDATED_XGYRO),
    ("ygyro", mavlink.HIL_SENSOR_UPDATED_YGYRO),
    ("zgyro", mavlink.HIL_SENSOR_UPDATED_ZGYRO),
)
#: fields_updated bits of the IMU (accelerometer and gyro, three axes each).
IMU_BITS = sum(bit for _, bit in _ACCEL_FIELDS + _GYRO_FIELDS)
#: fields_updated bits of the air data.
AIR_DATA_BITS = (
    mavlink.HIL_SENSOR_UPDATED_ABS_PRESSURE
    | mavlink.HIL_SENSOR_UPDATED_DIFF_PRESSURE
    | mavlink.HIL_SENSOR_UPDATED_PRESSURE_ALT
    | mavlink.HIL_SENSOR_UPDATED_TEMPERATURE
)
#: HIL_SENSOR ``id`` (one sensor set).
HIL_SENSOR_ID = 0


def encode_hil_sensor_reference(
    t_us: int, imu: ImuSample | None, air: AirDataSample | None
) -> mavlink.MAVLink_hil_sensor_message:
    """IMU and air data of one frame → HIL_SENSOR (SI).

    * specific force ft/s² → x/y/zacc m/s², body FRD;  rates rad/s → x/y/zgyro rad/s;
    * static pressure psf → ``abs_pressure`` hPa;  pitot − static psf → ``diff_pressure`` hPa;
    * pressure altitude ft → ``pressure_alt`` m;  static temperature °R → ``temperature`` °C.

    A field's ``fields_updated`` bit is set when it carries a measurement of this frame. A NaN
    component of a sample means "not measured in this frame" (for example a sensor that is
    OFF or slowed by a fault): its bit stays clear and the field is sent as 0. Magnetometer
    fields are always 0 with their bits clear. ±inf is refused. Each sample's ``t_us`` must be
    the frame time ``t_us`` (HIL_SENSOR carries one time stamp).
    """
    t_us = _time_us(t_us, "HIL_SENSOR")
    fields = {name: 0.0 for name, _ in _ACCEL_FIELDS + _GYRO_FIELDS}
    fields.update(abs_pressure=0.0, diff_pressure=0.0, pressure_alt=0.0, temperature=0.0)
    bits = 0
    if imu is not None:
        if imu.t_us != t_us:
            raise InconsistentFrameError(f"IMU sample at {imu.t_us} µs in the frame of {t_us} µs")
        specific_force = _vector3(imu.specific_force_b, "imu.specific_force_b")
        rate = _vector3(imu.rate_b, "imu.rate_b")
        for (name, bit), value in zip(_ACCEL_FIELDS, specific_force, strict=True):
            if not math.isnan(value):
                fields[name] = _float32(ft_to_m(value), f"HIL_SENSOR.{name} (m/s²)")
                bits |= bit
        for (name, bit), value in zip(_GYRO_FIELDS, rate, strict=True):
            if not math.isnan(value):
                fields[name] = _float32(value, f"HIL_SENSOR.{name} (rad/s)")
                bits |= bit
    if air is not None:
        if air.t_us != t_us:
            raise InconsistentFrameError(
                f"air-data sample at {air.t_us} µs in the frame of {t_us} µs"
            )
        air_fields = (
            ("abs_pressure", mavlink.HIL_SENSOR_UPDATED_ABS_PRESSURE,
             air.static_pressure, psf_to_hpa, "hPa"),
            ("diff_pressure", mavlink.HIL_SENSOR_UPDATED_DIFF_PRESSURE,
             air.pitot_minus_static, psf_to_hpa, "hPa"),
            ("pressure_alt", mavlink.HIL_SENSOR_UPDATED_PRESSURE_ALT,
             air.pressure_altitude, ft_to_m, "m"),
            ("temperature", mavlink.HIL_SENSOR_UPDATED_TEMPERATURE,
             air.temperature, rankine_to_celsius, "°C"),
        )
        for name, bit, value, to_si, unit in air_fields:
            value = float(value)
            if not math.isnan(value):
                fields[name] = _float32(to_si(value), f"HIL_SENSOR.{name} ({unit})")
                bits |= bit
    return mavlink.MAVLink_hil_sensor_message(
        t_us,
        fields["xacc"], fields["yacc"], fields["zacc"],
        fields["xgyro"], fields["ygyro"], fields["zgyro"],
        0.0, 0.0, 0.0,  # magnetometer: not modelled
        fields["abs_pressure"], fields["diff_pressure"], fields["pressure_alt"],
        fields["temperature"],
        bits,
        HIL_SENSOR_ID,
    )


def _received_field(msg, name: str, bit: int) -> float:
    """A HIL_SENSOR field: its value (must be finite) when its bit is set, else NaN."""
    if not msg.fields_updated & bit:
        return math.nan
    return _finite_received(getattr(msg, name), f"HIL_SENSOR.{name}")


def decode_hil_sensor_reference(msg) -> tuple[ImuSample | None, AirDataSample | None]:
    """HIL_SENSOR → (ImuSample or None, AirDataSample or None), internal units.

    The IMU sample is present when any accelerometer or gyro bit is set, the air-data sample
    when any air-data bit is set; a field whose bit is clear comes back as NaN ("not measured
    in this frame"). A field whose bit is set must be finite, else :class:`NonFiniteError`.
    Magnetometer fields and the RESET bit are ignored. Both samples take ``t_us = time_usec``.
    """
    _expect(msg, "HIL_SENSOR")
    t_us = int(msg.time_usec)
    bits = int(msg.fields_updated)
    imu = None
    if bits & IMU_BITS:
        specific_force = np.array(
            [m_to_ft(_received_field(msg, name, bit)) for name, bit in _ACCEL_FIELDS]
        )
        rate = np.array([_received_field(msg, name, bit) for name, bit in _GYRO_FIELDS])
        imu = ImuSample(t_us=t_us, specific_force_b=specific_force, rate_b=rate)
    air = None
    if bits & AIR_DATA_BITS:
        air = AirDataSample(
            t_us=t_us,
            static_pressure=hpa_to_psf(
                _received_field(msg, "abs_pressure", mavlink.HIL_SENSOR_UPDATED_ABS_PRESSURE)
            ),
            pitot_minus_static=hpa_to_psf(
                _received_field(msg, "diff_pressure", mavlink.HIL_SENSOR_UPDATED_DIFF_PRESSURE)
            ),
            pressure_altitude=m_to_ft(
                _received_field(msg, "pressure_alt", mavlink.HIL_SENSOR_UPDATED_PRESSURE_ALT)
            ),
            temperature=celsius_to_rankine(
                _received_field(msg, "temperature", mavlink.HIL_SENSOR_UPDATED_TEMPERATURE)
            ),
        )
    return imu, air


# ---------------------------------------------------------------------------------------------
# ODOMETRY (331): navigation solution
# ---------------------------------------------------------------------------------------------

#: ODOMETRY ``frame_id`` (pose) and ``child_frame_id`` (velocity): both local NED. The
#: velocity is NED, not body FRD (ROS REP 147 would put the twist in the body frame).
NAV_FRAME = mavlink.MAV_FRAME_LOCAL_NED
NAV_VELOCITY_FRAME = mavlink.MAV_FRAME_LOCAL_NED
#: ODOMETRY ``estimator_type``: the plant emulates an INS/GPS navigation solution.
NAV_ESTIMATOR_TYPE = mavlink.MAV_ESTIMATOR_TYPE_GPS_INS
_UNKNOWN_COVARIANCE = [math.nan] + [0.0] * 20  # "unknown": NaN first element (message spec)


def pitch_quaternion(pitch: float) -> list[float]:
    """Attitude quaternion [w, x, y, z] of body FRD relative to NED for roll = yaw = 0."""
    half = 0.5 * pitch
    return [math.cos(half), 0.0, math.sin(half), 0.0]


def quaternion_pitch(q: Sequence[float]) -> float:
    """Pitch θ, rad, of a quaternion [w, x, y, z] from :func:`pitch_quaternion`.

    θ = 2·atan2(q_y, q_w), wrapped to (−π, π]; accurate to float32 precision at ±90°.
    Roll and yaw components (q_x, q_z) are assumed zero (longitudinal model).
    """
    return math.remainder(2.0 * math.atan2(q[2], q[0]), 2.0 * math.pi)


def encode_odometry_reference(nav: NavSample) -> mavlink.MAVLink_odometry_message:
    """NavSample → ODOMETRY (SI).

    position NED ft → x/y/z m (``frame_id`` LOCAL_NED; origin below the start point at h = 0,
    so z = −h); velocity NED ft/s → vx/vy/vz m/s (``child_frame_id`` LOCAL_NED); attitude from
    θ alone; body rates rad/s → roll/pitch/yawspeed. Covariances unknown (NaN first element).
    Float fields: no saturation at hypersonic speed (unlike HIL_GPS/HIL_STATE_QUATERNION).
    """
    t_us = _time_us(nav.t_us, "ODOMETRY")
    position = [
        _float32(ft_to_m(v), f"ODOMETRY.{n} (m)")
        for n, v in zip("xyz", _vector3(nav.position_ned, "nav.position_ned"), strict=True)
    ]
    velocity = [
        _float32(ft_to_m(v), f"ODOMETRY.v{n} (m/s)")
        for n, v in zip("xyz", _vector3(nav.velocity_ned, "nav.velocity_ned"), strict=True)
    ]
    rates = [
        _float32(v, f"ODOMETRY.{n}speed (rad/s)")
        for n, v in zip(("roll", "pitch", "yaw"), _vector3(nav.rate_b, "nav.rate_b"), strict=True)
    ]
    q = pitch_quaternion(_float32(nav.pitch, "nav.pitch (rad)"))
    return mavlink.MAVLink_odometry_message(
        t_us, NAV_FRAME, NAV_VELOCITY_FRAME,
        *position, q, *velocity, *rates,
        _UNKNOWN_COVARIANCE, _UNKNOWN_COVARIANCE,
        reset_counter=0, estimator_type=NAV_ESTIMATOR_TYPE, quality=0,
    )


def decode_odometry_reference(msg) -> NavSample:
    """ODOMETRY → NavSample (internal units). Frames must be LOCAL_NED; values finite."""
    _expect(msg, "ODOMETRY")
    if msg.frame_id != NAV_FRAME or msg.child_frame_id != NAV_VELOCITY_FRAME:
        raise WrongMessageError(
            f"ODOMETRY frames ({msg.frame_id}, {msg.child_frame_id}) are not "
            f"({NAV_FRAME}, {NAV_VELOCITY_FRAME}) = (LOCAL_NED, LOCAL_NED)"
        )
    position = np.array([m_to_ft(_finite_received(getattr(msg, n), f"ODOMETRY.{n}"))
                         for n in ("x", "y", "z")])
    velocity = np.array([m_to_ft(_finite_received(getattr(msg, n), f"ODOMETRY.{n}"))
                         for n in ("vx", "vy", "vz")])
    rates = np.array([_finite_received(getattr(msg, n), f"ODOMETRY.{n}")
                      for n in ("rollspeed", "pitchspeed", "yawspeed")])
    q = [_finite_received(v, f"ODOMETRY.q[{i}]") for i, v in enumerate(msg.q)]
    return NavSample(
        t_us=int(msg.time_usec),
        position_ned=position,
        velocity_ned=velocity,
        pitch=quaternion_pitch(q),
        rate_b=rates,
    )


# ---------------------------------------------------------------------------------------------
# ACTUATOR_OUTPUT_STATUS (375): actuator feedback
# ---------------------------------------------------------------------------------------------

#: Layout of ACTUATOR_OUTPUT_STATUS.actuator (internal units = SI here: rad and Φ).
ACTUATOR_ELEVATOR = 0  # δe measured at the servo, rad
ACTUATOR_PHI = 1  # Φ measured
ACTUATOR_ELEVATOR_COMMAND = 2  # δe command applied (after the plant's limits), rad
ACTUATOR_PHI_COMMAND = 3  # Φ command applied (after the plant's limits)
ACTUATOR_SATURATION = 4  # ActuatorSaturation bit mask, as a float (exact below 2²⁴)
#: ``active`` bit mask: the five channels above are used (a 0 value there is a real 0).
ACTUATOR_ACTIVE = 0b11111
_N_ACTUATOR_SLOTS = 32
_SATURATION_LIMIT = 2**24  # integers below this are exact in float32


def encode_actuator_status(
    sample: ActuatorSample,
) -> mavlink.MAVLink_actuator_output_status_message:
    """ActuatorSample → ACTUATOR_OUTPUT_STATUS (layout in ``ACTUATOR_*`` constants)."""
    t_us = _time_us(sample.t_us, "ACTUATOR_OUTPUT_STATUS")
    saturation = operator.index(sample.saturation)
    if not 0 <= saturation < _SATURATION_LIMIT:
        raise OutOfRangeError(f"saturation mask {saturation} is outside [0, 2^24)")
    values = [0.0] * _N_ACTUATOR_SLOTS
    values[ACTUATOR_ELEVATOR] = _float32(sample.elevator, "elevator (rad)")
    values[ACTUATOR_PHI] = _float32(sample.phi, "Φ")
    values[ACTUATOR_ELEVATOR_COMMAND] = _float32(sample.elevator_command, "elevator command (rad)")
    values[ACTUATOR_PHI_COMMAND] = _float32(sample.phi_command, "Φ command")
    values[ACTUATOR_SATURATION] = float(saturation)
    return mavlink.MAVLink_actuator_output_status_message(t_us, ACTUATOR_ACTIVE, values)


def decode_actuator_status_reference(msg) -> ActuatorSample:
    """ACTUATOR_OUTPUT_STATUS → ActuatorSample. ``active`` must include the five channels."""
    _expect(msg, "ACTUATOR_OUTPUT_STATUS")
    if msg.active & ACTUATOR_ACTIVE != ACTUATOR_ACTIVE:
        raise WrongMessageError(
            f"ACTUATOR_OUTPUT_STATUS active = {msg.active:#x} lacks channels {ACTUATOR_ACTIVE:#x}"
        )
    values = [_finite_received(v, f"ACTUATOR_OUTPUT_STATUS.actuator[{i}]")
              for i, v in enumerate(msg.actuator[: ACTUATOR_SATURATION + 1])]
    saturation = values[ACTUATOR_SATURATION]
    if saturation != int(saturation) or not 0 <= saturation < _SATURATION_LIMIT:
        raise OutOfRangeError(f"ACTUATOR_OUTPUT_STATUS saturation {saturation} is not a mask")
    return ActuatorSample(
        t_us=int(msg.time_usec),
        elevator=values[ACTUATOR_ELEVATOR],
        phi=values[ACTUATOR_PHI],
        elevator_command=values[ACTUATOR_ELEVATOR_COMMAND],
        phi_command=values[ACTUATOR_PHI_COMMAND],
        saturation=int(saturation),
    )


# ---------------------------------------------------------------------------------------------
# One lockstep frame
# ---------------------------------------------------------------------------------------------


def encode_sensor_frame_reference(frame: SensorFrame) -> list[mavlink.MAVLink_message]:
    """SensorFrame → its messages, in sending order: ODOMETRY (if nav), ACTUATOR_OUTPUT_STATUS
    (if actuators), then HIL_SENSOR, always last and always present (it is the lockstep tick;
    with no IMU or air data its ``fields_updated`` is 0). All carry ``time_usec = frame.t_us``.
    """
    t_us = _time_us(frame.t_us, "sensor frame")
    messages: list[mavlink.MAVLink_message] = []
    for sample, encode in ((frame.nav, encode_odometry_reference),
                           (frame.actuators, encode_actuator_status)):
        if sample is not None:
            if sample.t_us != t_us:
                raise InconsistentFrameError(
                    f"{type(sample).__name__} at {sample.t_us} µs in the frame of {t_us} µs"
                )
            messages.append(encode(sample))
    messages.append(encode_hil_sensor_reference(t_us, frame.imu, frame.air))
    return messages


def decode_sensor_frame_reference(messages: Iterable) -> SensorFrame:
    """The messages of one frame (any order) → SensorFrame.

    Messages of other types are ignored; all frame messages must share one ``time_usec``
    (else :class:`InconsistentFrameError`), and a HIL_SENSOR must be among them.
    """
    return _decode_frame(messages, decode_hil_sensor_reference, decode_odometry_reference,
                         decode_actuator_status_reference)


def _decode_frame(messages: Iterable, decode_hil_sensor, decode_odometry,
                  decode_actuator_status) -> SensorFrame:
    """decode_sensor_frame with the given message decoders (reference or fast forms)."""
    t_us = None
    imu = air = nav = actuators = None
    have_sensor = False
    for msg in messages:
        kind = msg.get_type()
        if kind not in ("HIL_SENSOR", "ODOMETRY", "ACTUATOR_OUTPUT_STATUS"):
            continue
        if t_us is None:
            t_us = int(msg.time_usec)
        elif int(msg.time_usec) != t_us:
            raise InconsistentFrameError(f"{kind} at {msg.time_usec} µs in the frame of {t_us} µs")
        if kind == "HIL_SENSOR":
            imu, air = decode_hil_sensor(msg)
            have_sensor = True
        elif kind == "ODOMETRY":
            nav = decode_odometry(msg)
        else:
            actuators = decode_actuator_status(msg)
    if not have_sensor:
        raise InconsistentFrameError("a sensor frame needs its HIL_SENSOR message")
    return SensorFrame(t_us=t_us, imu=imu, air=air, nav=nav, actuators=actuators)


# ---------------------------------------------------------------------------------------------
# The per-frame codec, fast forms
# ---------------------------------------------------------------------------------------------
#
# Each ``*_reference`` function above is the clear form and the contract (units, checks,
# errors). The functions below are what the processes call 250 times a second: the same
# arithmetic on plain Python floats (the same IEEE operations in the same order, so the same
# values, bit for bit), with one cheap test of the common case ("every value finite and in
# range, every array a float64 (3,) vector"). Anything else (``return None``, or an
# exception) goes to the reference form (:func:`_fast_form_of`), which then raises exactly
# its own error or handles the unusual input its way. tests/test_wire.py checks that both
# give the same messages and the same samples.

_NAN = math.nan
_HIL_SENSOR_VALUE_FIELDS = (
    ("xacc", mavlink.HIL_SENSOR_UPDATED_XACC),
    ("yacc", mavlink.HIL_SENSOR_UPDATED_YACC),
    ("zacc", mavlink.HIL_SENSOR_UPDATED_ZACC),
    ("xgyro", mavlink.HIL_SENSOR_UPDATED_XGYRO),
    ("ygyro", mavlink.HIL_SENSOR_UPDATED_YGYRO),
    ("zgyro", mavlink.HIL_SENSOR_UPDATED_ZGYRO),
    ("abs_pressure", mavlink.HIL_SENSOR_UPDATED_ABS_PRESSURE),
    ("diff_pressure", mavlink.HIL_SENSOR_UPDATED_DIFF_PRESSURE),
    ("pressure_alt", mavlink.HIL_SENSOR_UPDATED_PRESSURE_ALT),
    ("temperature", mavlink.HIL_SENSOR_UPDATED_TEMPERATURE),
)
_HIL_SENSOR_VALUES = operator.attrgetter(*(name for name, _ in _HIL_SENSOR_VALUE_FIELDS))
_HIL_SENSOR_BITS = tuple(bit for _, bit in _HIL_SENSOR_VALUE_FIELDS)
_ODOMETRY_VALUES = operator.attrgetter("x", "y", "z", "vx", "vy", "vz",
                                       "rollspeed", "pitchspeed", "yawspeed")


def _fast_form_of(reference):
    """Make ``fast`` (same arguments as ``reference``; returns None to decline) the fast form
    of ``reference``: its result when it gives one, else the reference's result or error.
    A fast form never raises itself: any exception in it also hands over to the reference."""

    def make(fast):
        @functools.wraps(fast)
        def function(*args, **kwargs):
            try:
                result = fast(*args, **kwargs)
            except Exception:  # unusual input (a type the reference converts or refuses)
                result = None
            return reference(*args, **kwargs) if result is None else result

        function.reference = reference
        return function

    return make


def _plain_vector3(values) -> list[float] | None:
    """A float64 (3,) array as three Python floats; None for anything else."""
    if type(values) is np.ndarray and values.shape == (3,) and values.dtype == np.float64:
        return values.tolist()
    return None


def _is_time_us(t_us) -> bool:
    return type(t_us) is int and 0 <= t_us < _UINT64_LIMIT


@_fast_form_of(encode_actuator_command_reference)
def encode_actuator_command(
    command: ActuatorCommand,
) -> mavlink.MAVLink_hil_actuator_controls_message:
    """ActuatorCommand → HIL_ACTUATOR_CONTROLS: fast form of
    :func:`encode_actuator_command_reference` (the contract)."""
    t_us = command.t_us
    elevator_norm = float(command.elevator) / ELEVATOR_FULL_SCALE
    phi_norm = float(command.phi) / PHI_FULL_SCALE
    if not (_is_time_us(t_us)
            and -1.0 - _CHANNEL_SLACK <= elevator_norm <= 1.0 + _CHANNEL_SLACK
            and -_CHANNEL_SLACK <= phi_norm <= 1.0 + _CHANNEL_SLACK):
        return None  # declined: the reference decides
    controls = [0.0] * N_CONTROL_CHANNELS
    controls[ELEVATOR_CHANNEL] = min(max(elevator_norm, -1.0), 1.0)
    controls[PHI_CHANNEL] = min(max(phi_norm, 0.0), 1.0)
    flags = LOCKSTEP_FLAG if command.lockstep else 0
    return mavlink.MAVLink_hil_actuator_controls_message(t_us, controls, CONTROL_MODE, flags)


@_fast_form_of(decode_actuator_command_reference)
def decode_actuator_command(msg) -> ActuatorCommand:
    """HIL_ACTUATOR_CONTROLS → ActuatorCommand: fast form of
    :func:`decode_actuator_command_reference` (the contract)."""
    if msg.get_type() != "HIL_ACTUATOR_CONTROLS":
        return None  # declined: the reference decides
    controls = msg.controls
    total = sum(controls)  # finite exactly when every channel is (or the reference decides)
    if not (total - total == 0.0 and len(controls) > PHI_CHANNEL
            and min(controls) >= -1.0 and max(controls) <= 1.0
            and controls[PHI_CHANNEL] >= 0.0):
        return None  # declined: the reference decides
    return ActuatorCommand(
        t_us=int(msg.time_usec),
        phi=controls[PHI_CHANNEL] * PHI_FULL_SCALE,
        elevator=controls[ELEVATOR_CHANNEL] * ELEVATOR_FULL_SCALE,
        lockstep=bool(msg.flags & LOCKSTEP_FLAG),
    )


@_fast_form_of(encode_hil_sensor_reference)
def encode_hil_sensor(
    t_us: int, imu: ImuSample | None, air: AirDataSample | None
) -> mavlink.MAVLink_hil_sensor_message:
    """IMU and air data of one frame → HIL_SENSOR: fast form of
    :func:`encode_hil_sensor_reference` (the contract and the units)."""
    if not _is_time_us(t_us):
        return None  # declined: the reference decides
    # values in HIL_SENSOR order: x/y/zacc m/s², x/y/zgyro rad/s, abs/diff pressure hPa,
    # pressure altitude m, temperature °C; NaN = not measured this frame
    values = [_NAN] * 10
    if imu is not None:
        specific_force = _plain_vector3(imu.specific_force_b)
        rate = _plain_vector3(imu.rate_b)
        if imu.t_us != t_us or specific_force is None or rate is None:
            return None  # declined: the reference decides
        values[0:3] = [ft_to_m(value) for value in specific_force]
        values[3:6] = rate
    if air is not None:
        if air.t_us != t_us:
            return None  # declined: the reference decides
        values[6] = psf_to_hpa(float(air.static_pressure))
        values[7] = psf_to_hpa(float(air.pitot_minus_static))
        values[8] = ft_to_m(float(air.pressure_altitude))
        values[9] = rankine_to_celsius(float(air.temperature))
    bits = 0
    for index, value in enumerate(values):
        if value == value:  # measured
            if not -FLOAT32_MAX <= value <= FLOAT32_MAX:  # ±inf or float32 overflow
                return None  # declined: the reference decides
            bits |= _HIL_SENSOR_BITS[index]
        else:
            values[index] = 0.0
    return mavlink.MAVLink_hil_sensor_message(
        t_us, values[0], values[1], values[2], values[3], values[4], values[5],
        0.0, 0.0, 0.0,  # magnetometer: not modelled
        values[6], values[7], values[8], values[9], bits, HIL_SENSOR_ID,
    )


@_fast_form_of(decode_hil_sensor_reference)
def decode_hil_sensor(msg) -> tuple[ImuSample | None, AirDataSample | None]:
    """HIL_SENSOR → (ImuSample or None, AirDataSample or None): fast form of
    :func:`decode_hil_sensor_reference` (the contract and the units)."""
    if msg.get_type() != "HIL_SENSOR":
        return None  # declined: the reference decides
    bits = int(msg.fields_updated)
    values = []
    for value, bit in zip(_HIL_SENSOR_VALUES(msg), _HIL_SENSOR_BITS):  # noqa: B905
        if bits & bit:
            value = float(value)
            if value - value != 0.0:  # NaN or ±inf where a measurement is announced
                return None  # declined: the reference decides
            values.append(value)
        else:
            values.append(_NAN)
    t_us = int(msg.time_usec)
    imu = None
    if bits & IMU_BITS:
        imu = ImuSample(t_us=t_us,
                        specific_force_b=np.array([m_to_ft(v) for v in values[0:3]]),
                        rate_b=np.array(values[3:6]))
    air = None
    if bits & AIR_DATA_BITS:
        air = AirDataSample(
            t_us=t_us,
            static_pressure=hpa_to_psf(values[6]),
            pitot_minus_static=hpa_to_psf(values[7]),
            pressure_altitude=m_to_ft(values[8]),
            temperature=celsius_to_rankine(values[9]),
        )
    return imu, air


@_fast_form_of(encode_odometry_reference)
def encode_odometry(nav: NavSample) -> mavlink.MAVLink_odometry_message:
    """NavSample → ODOMETRY: fast form of :func:`encode_odometry_reference` (the contract
    and the units)."""
    position = _plain_vector3(nav.position_ned)
    velocity = _plain_vector3(nav.velocity_ned)
    rates = _plain_vector3(nav.rate_b)
    t_us = nav.t_us
    if position is None or velocity is None or rates is None or not _is_time_us(t_us):
        return None  # declined: the reference decides
    position = [ft_to_m(v) for v in position]
    velocity = [ft_to_m(v) for v in velocity]
    pitch = float(nav.pitch)
    for value in (*position, *velocity, *rates, pitch):
        if not -FLOAT32_MAX <= value <= FLOAT32_MAX:  # NaN, ±inf or float32 overflow
            return None  # declined: the reference decides
    return mavlink.MAVLink_odometry_message(
        t_us, NAV_FRAME, NAV_VELOCITY_FRAME,
        *position, pitch_quaternion(pitch), *velocity, *rates,
        _UNKNOWN_COVARIANCE, _UNKNOWN_COVARIANCE,
        reset_counter=0, estimator_type=NAV_ESTIMATOR_TYPE, quality=0,
    )


@_fast_form_of(decode_odometry_reference)
def decode_odometry(msg) -> NavSample:
    """ODOMETRY → NavSample: fast form of :func:`decode_odometry_reference` (the contract and
    the units)."""
    if (msg.get_type() != "ODOMETRY" or msg.frame_id != NAV_FRAME
            or msg.child_frame_id != NAV_VELOCITY_FRAME):
        return None  # declined: the reference decides
    values = [float(v) for v in _ODOMETRY_VALUES(msg)]
    q = [float(v) for v in msg.q]
    total = sum(values) + sum(q)  # finite exactly when every value is (else: the reference)
    if total - total != 0.0:
        return None  # declined: the reference decides
    return NavSample(
        t_us=int(msg.time_usec),
        position_ned=np.array([m_to_ft(v) for v in values[0:3]]),
        velocity_ned=np.array([m_to_ft(v) for v in values[3:6]]),
        pitch=quaternion_pitch(q),
        rate_b=np.array(values[6:9]),
    )


@_fast_form_of(decode_actuator_status_reference)
def decode_actuator_status(msg) -> ActuatorSample:
    """ACTUATOR_OUTPUT_STATUS → ActuatorSample: fast form of
    :func:`decode_actuator_status_reference` (the contract)."""
    if (msg.get_type() != "ACTUATOR_OUTPUT_STATUS"
            or msg.active & ACTUATOR_ACTIVE != ACTUATOR_ACTIVE):
        return None  # declined: the reference decides
    values = [float(v) for v in msg.actuator[: ACTUATOR_SATURATION + 1]]
    total = sum(values)
    saturation = values[ACTUATOR_SATURATION] if len(values) > ACTUATOR_SATURATION else _NAN
    if not (total - total == 0.0 and 0 <= saturation < _SATURATION_LIMIT
            and saturation == int(saturation)):
        return None  # declined: the reference decides
    return ActuatorSample(
        t_us=int(msg.time_usec),
        elevator=values[ACTUATOR_ELEVATOR],
        phi=values[ACTUATOR_PHI],
        elevator_command=values[ACTUATOR_ELEVATOR_COMMAND],
        phi_command=values[ACTUATOR_PHI_COMMAND],
        saturation=int(saturation),
    )


def encode_sensor_frame(frame: SensorFrame) -> list[mavlink.MAVLink_message]:
    """SensorFrame → its messages (ODOMETRY if nav, ACTUATOR_OUTPUT_STATUS if actuators,
    HIL_SENSOR last): fast form of :func:`encode_sensor_frame_reference` (the contract)."""
    t_us, nav, actuators = frame.t_us, frame.nav, frame.actuators
    if not (_is_time_us(t_us) and (nav is None or nav.t_us == t_us)
            and (actuators is None or actuators.t_us == t_us)):
        return encode_sensor_frame_reference(frame)  # raises its error
    messages: list[mavlink.MAVLink_message] = []
    if nav is not None:
        messages.append(encode_odometry(nav))
    if actuators is not None:
        messages.append(encode_actuator_status(actuators))
    messages.append(encode_hil_sensor(t_us, frame.imu, frame.air))
    return messages


def decode_sensor_frame(messages: Iterable, measurements_only: bool = False) -> SensorFrame:
    """The messages of one frame (any order) → SensorFrame: fast form of
    :func:`decode_sensor_frame_reference` (the contract).

    ``measurements_only`` (log readers, docs/protocol.md §11 "Readers"; the flight computer
    keeps the default): also accept what a source that sends only measurements sends, see
    :func:`decode_odometry_measured` and :func:`decode_actuator_positions`. A frame this
    project's plant sends decodes to the same SensorFrame either way."""
    if measurements_only:
        return _decode_frame(messages, decode_hil_sensor, decode_odometry_measured,
                             decode_actuator_positions)
    return _decode_frame(messages, decode_hil_sensor, decode_odometry, decode_actuator_status)


# ---------------------------------------------------------------------------------------------
# Readers of other sources' logs: measurements only (decode_sensor_frame(measurements_only=True))
# ---------------------------------------------------------------------------------------------

#: ODOMETRY ``child_frame_id`` values that put the velocity (twist) in the body frame FRD
#: (MAVLink common.xml, MAV_FRAME: BODY_FRD 12; BODY_OFFSET_NED 9 "the same as BODY_FRD";
#: BODY_NED 8 "same as BODY_FRD when used with velocity"). ROS REP 147 and PX4's
#: vehicle_odometry send the twist so.
BODY_VELOCITY_FRAMES = {
    mavlink.MAV_FRAME_BODY_FRD: "BODY_FRD",
    mavlink.MAV_FRAME_BODY_OFFSET_NED: "BODY_OFFSET_NED",
    mavlink.MAV_FRAME_BODY_NED: "BODY_NED",
}
#: ``active`` bits of the measured positions alone (δe, Φ: channels 0, 1).
ACTUATOR_POSITIONS_ACTIVE = (1 << ACTUATOR_ELEVATOR) | (1 << ACTUATOR_PHI)


def _frame_name(frame_id: int) -> str:
    entry = mavlink.enums["MAV_FRAME"].get(int(frame_id))
    return entry.name.removeprefix("MAV_FRAME_") if entry is not None else "unknown"


def body_to_ned(q: Sequence[float], v_b: Sequence[float]) -> np.ndarray:
    """v_ned = R(q)·v_b, R the rotation of the unit quaternion q = [w, x, y, z] (body FRD
    relative to NED, ODOMETRY.q; normalised here). For q = :func:`pitch_quaternion` (θ):
    v_N = cos θ·u + sin θ·w, v_E = v, v_D = −sin θ·u + cos θ·w."""
    w, x, y, z = (float(c) for c in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 0.0:
        raise OutOfRangeError("ODOMETRY.q is not a rotation (norm 0)")
    w, x, y, z = w / n, x / n, y / n, z / n
    rotation = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])
    return rotation @ np.asarray(v_b, float)


def decode_odometry_measured(msg) -> NavSample:
    """ODOMETRY → NavSample, the velocity in LOCAL_NED (then exactly :func:`decode_odometry`)
    or in a body frame (``child_frame_id`` in :data:`BODY_VELOCITY_FRAMES`: rotated to NED by
    ``q``, :func:`body_to_ned`). The pose must be LOCAL_NED. Anything else raises
    :class:`WrongMessageError` naming the field, its value and what is accepted."""
    _expect(msg, "ODOMETRY")
    if msg.frame_id != NAV_FRAME:
        raise WrongMessageError(
            f"ODOMETRY.frame_id = {msg.frame_id} ({_frame_name(msg.frame_id)}): the position "
            f"must be in LOCAL_NED ({NAV_FRAME})")
    if msg.child_frame_id == NAV_VELOCITY_FRAME:
        return decode_odometry(msg)
    if msg.child_frame_id not in BODY_VELOCITY_FRAMES:
        accepted = ", ".join(f"{n} {k}" for k, n in BODY_VELOCITY_FRAMES.items())
        raise WrongMessageError(
            f"ODOMETRY.child_frame_id = {msg.child_frame_id} "
            f"({_frame_name(msg.child_frame_id)}): the velocity must be in LOCAL_NED "
            f"({NAV_VELOCITY_FRAME}) or a body frame ({accepted})")
    finite = {n: _finite_received(getattr(msg, n), f"ODOMETRY.{n}")
              for n in ("x", "y", "z", "vx", "vy", "vz", "rollspeed", "pitchspeed", "yawspeed")}
    q = [_finite_received(v, f"ODOMETRY.q[{i}]") for i, v in enumerate(msg.q)]
    v_ned_m = body_to_ned(q, [finite["vx"], finite["vy"], finite["vz"]])
    return NavSample(
        t_us=int(msg.time_usec),
        position_ned=np.array([m_to_ft(finite[n]) for n in ("x", "y", "z")]),
        velocity_ned=np.array([m_to_ft(float(v)) for v in v_ned_m]),
        pitch=quaternion_pitch(q),
        rate_b=np.array([finite[n] for n in ("rollspeed", "pitchspeed", "yawspeed")]),
    )


def decode_actuator_positions(msg) -> ActuatorSample:
    """ACTUATOR_OUTPUT_STATUS → ActuatorSample. With the five channels active, exactly
    :func:`decode_actuator_status`. With only the measured positions (``active`` has
    channels 0 and 1, :data:`ACTUATOR_POSITIONS_ACTIVE`), the commands are NaN and the
    saturation mask None (not reported: a reader infers it from the positions). Raises
    :class:`WrongMessageError` naming the field when a position channel is missing."""
    _expect(msg, "ACTUATOR_OUTPUT_STATUS")
    if msg.active & ACTUATOR_ACTIVE == ACTUATOR_ACTIVE:
        return decode_actuator_status(msg)
    if msg.active & ACTUATOR_POSITIONS_ACTIVE != ACTUATOR_POSITIONS_ACTIVE:
        raise WrongMessageError(
            f"ACTUATOR_OUTPUT_STATUS.active = {msg.active:#x}: the measured positions "
            f"(channel {ACTUATOR_ELEVATOR} δe, channel {ACTUATOR_PHI} Φ, "
            f"{ACTUATOR_POSITIONS_ACTIVE:#x}) are needed")
    values = [_finite_received(msg.actuator[i], f"ACTUATOR_OUTPUT_STATUS.actuator[{i}]")
              for i in (ACTUATOR_ELEVATOR, ACTUATOR_PHI)]
    return ActuatorSample(t_us=int(msg.time_usec), elevator=values[0], phi=values[1],
                          elevator_command=_NAN, phi_command=_NAN, saturation=None)


#: The frame codec in its clear form, as ``tools/bench_codec.py`` times it against the fast one.
REFERENCE = types.SimpleNamespace(
    encode_sensor_frame=encode_sensor_frame_reference,
    decode_sensor_frame=decode_sensor_frame_reference,
    encode_actuator_command=encode_actuator_command_reference,
    decode_actuator_command=decode_actuator_command_reference,
)


# ---------------------------------------------------------------------------------------------
# DEBUG_FLOAT_ARRAY (350) "truth": plant truth for evaluation
# ---------------------------------------------------------------------------------------------

#: DEBUG_FLOAT_ARRAY name and array id of the truth stream (sent by PLANT_TRUTH).
TRUTH_NAME = "truth"
TRUTH_ARRAY_ID = 1
#: Layout of ``data``: 0 h m, 1 V m/s, 2 α rad, 3 θ rad, 4 Q rad/s, 5 η1, 6 η̇1, 7 η2, 8 η̇2
#: (modal coordinates in model units, unconverted), 9 Φ, 10 δe rad (as the aerodynamics sees
#: them), 11..22 the 12 aerodynamic coefficients in AeroCoefficients order, 23 the number n of
#: extra values, 24..24+n−1 the extras (hidden-effect values, unconverted).
TRUTH_STATE = slice(0, 9)
TRUTH_INPUTS = slice(9, 11)
TRUTH_AERO = slice(11, 23)
TRUTH_N_EXTRA = 23
TRUTH_EXTRA_START = 24
_TRUTH_SLOTS = 58
#: Most extra values the truth message can carry.
TRUTH_MAX_EXTRA = _TRUTH_SLOTS - TRUTH_EXTRA_START


def encode_truth(sample: TruthSample) -> mavlink.MAVLink_debug_float_array_message:
    """TruthSample → DEBUG_FLOAT_ARRAY "truth" (h ft → m, V ft/s → m/s; rest unconverted).

    Non-finite values pass through (a diverged plant must be visible in its truth); values
    beyond the float32 range raise :class:`OutOfRangeError`.
    """
    t_us = _time_us(sample.t_us, "truth")
    state = np.asarray(sample.state, dtype=float)
    inputs = np.asarray(sample.inputs, dtype=float)
    aero = np.asarray(sample.aero, dtype=float)
    extra = np.asarray(sample.extra, dtype=float).reshape(-1)
    if state.shape != (9,) or inputs.shape != (2,) or aero.shape != (12,):
        raise WireError(
            f"truth needs state (9,), inputs (2,), aero (12,); got {state.shape}, "
            f"{inputs.shape}, {aero.shape}"
        )
    if extra.size > TRUTH_MAX_EXTRA:
        raise OutOfRangeError(f"truth carries at most {TRUTH_MAX_EXTRA} extras, got {extra.size}")
    state_si = state.copy()
    state_si[0] = ft_to_m(state[0])  # h
    state_si[1] = ft_to_m(state[1])  # V
    data = [0.0] * _TRUTH_SLOTS
    data[TRUTH_STATE] = state_si
    data[TRUTH_INPUTS] = inputs
    data[TRUTH_AERO] = aero
    data[TRUTH_N_EXTRA] = float(extra.size)
    data[TRUTH_EXTRA_START : TRUTH_EXTRA_START + extra.size] = extra
    data = [_float32(v, f"truth.data[{i}]", allow_non_finite=True) for i, v in enumerate(data)]
    return mavlink.MAVLink_debug_float_array_message(
        t_us, _name_bytes(TRUTH_NAME, "name"), TRUTH_ARRAY_ID, data
    )


def decode_truth(msg) -> TruthSample:
    """DEBUG_FLOAT_ARRAY "truth" → TruthSample (internal units)."""
    _expect(msg, "DEBUG_FLOAT_ARRAY")
    if msg.name != TRUTH_NAME or msg.array_id != TRUTH_ARRAY_ID:
        raise WrongMessageError(
            f"DEBUG_FLOAT_ARRAY {msg.name!r}/{msg.array_id} is not {TRUTH_NAME!r}/{TRUTH_ARRAY_ID}"
        )
    data = np.asarray(msg.data, dtype=float)
    n_extra = data[TRUTH_N_EXTRA]
    if not (math.isfinite(n_extra) and n_extra == int(n_extra) and 0 <= n_extra <= TRUTH_MAX_EXTRA):
        raise OutOfRangeError(f"truth extra count {n_extra} is not in 0..{TRUTH_MAX_EXTRA}")
    state = data[TRUTH_STATE].copy()
    state[0] = m_to_ft(state[0])
    state[1] = m_to_ft(state[1])
    return TruthSample(
        t_us=int(msg.time_usec),
        state=state,
        inputs=data[TRUTH_INPUTS].copy(),
        aero=data[TRUTH_AERO].copy(),
        extra=data[TRUTH_EXTRA_START : TRUTH_EXTRA_START + int(n_extra)].copy(),
    )


# ---------------------------------------------------------------------------------------------
# Faults: COMMAND_LONG / MAV_CMD_INJECT_FAILURE (420) and COMMAND_ACK
# ---------------------------------------------------------------------------------------------

MAV_CMD_INJECT_FAILURE = mavlink.MAV_CMD_INJECT_FAILURE
#: Valid FAILURE_UNIT and FAILURE_TYPE values of the pinned dialect (ENUM_END excluded).
FAILURE_UNITS = frozenset(
    k for k, e in mavlink.enums["FAILURE_UNIT"].items() if not e.name.endswith("ENUM_END")
)
FAILURE_TYPES = frozenset(
    k for k, e in mavlink.enums["FAILURE_TYPE"].items() if not e.name.endswith("ENUM_END")
)
#: The instance every supported fault uses: 0, which MAVLink defines as "all instances"
#: (the vehicle has one of each unit).
FAULT_INSTANCE = 0


@dataclass(frozen=True)
class FaultCommand:
    """A fault to inject (or clear): MAV_CMD_INJECT_FAILURE, internal units.

    ``unit`` is a FAILURE_UNIT, ``type`` a FAILURE_TYPE, ``instance`` 0 (= all). ``severity``
    is the value carried in param4 (a reserved parameter of MAV_CMD_INJECT_FAILURE that this
    contract uses); its meaning and unit depend on (unit, type), see :data:`FAULT_TABLE`. Here it
    is in internal units (ft, psf, rad, s); on the wire in SI.
    """

    unit: int
    type: int
    instance: int = FAULT_INSTANCE
    severity: float = 0.0
    #: param5: simulation time (s) at which the plant applies it; 0 = on arrival. A scheduled
    #: injection names its time so that a run does not depend on when a datagram arrived.
    activation_time_s: float = 0.0


def _identity(x: float) -> float:
    return x


# Severity units: name → (SI → internal, internal → SI).
_SEVERITY_UNITS = {
    "ignored": (_identity, _identity),
    "1": (_identity, _identity),
    "s": (_identity, _identity),
    "rad/s": (_identity, _identity),
    "m/s²": (m_to_ft, ft_to_m),
    "m": (m_to_ft, ft_to_m),
    "hPa": (hpa_to_psf, psf_to_hpa),
}


#: One action on the plant's fault vocabulary (hil.faults / scenario files): (unit, type,
#: severity in internal units). A wire command maps onto one or more of these.
PlantFaultAction = tuple[str, str, float]


@dataclass(frozen=True)
class FaultSpec:
    """One defined (unit, instance, type) of MAV_CMD_INJECT_FAILURE.

    ``severity_unit`` is the SI unit of param4 on the wire ("1" dimensionless, "ignored" when
    param4 carries nothing); ``plant_actions`` are the (unit, type) pairs of the plant's fault
    vocabulary the command stands for (the severity is appended by :func:`plant_fault_actions`).
    """

    unit: int
    type: int
    meaning: str
    severity_unit: str
    plant_actions: tuple[tuple[str, str], ...]
    severity_min: float = -math.inf  # SI
    severity_max: float = math.inf  # SI, inclusive
    min_inclusive: bool = True
    integer: bool = False  # severity must be an integer (a rate divisor)
    instance: int = FAULT_INSTANCE

    def severity_to_internal(self, value_si: float) -> float:
        """param4 (SI) → internal units."""
        return _SEVERITY_UNITS[self.severity_unit][0](value_si)

    def severity_to_si(self, value: float) -> float:
        """Internal units → param4 (SI)."""
        return _SEVERITY_UNITS[self.severity_unit][1](value)

    def severity_range(self) -> str:
        """The accepted param4 range, as text (SI)."""
        if self.severity_unit == "ignored":
            return "ignored"
        low = "[" if self.min_inclusive else "("
        kind = "integer in " if self.integer else ""
        return f"{kind}{low}{self.severity_min:g}, {self.severity_max:g}]"


_SERVO = mavlink.FAILURE_UNIT_SYSTEM_SERVO
_OK = mavlink.FAILURE_TYPE_OK
_OFF = mavlink.FAILURE_TYPE_OFF
_STUCK = mavlink.FAILURE_TYPE_STUCK
_GARBAGE = mavlink.FAILURE_TYPE_GARBAGE
_WRONG = mavlink.FAILURE_TYPE_WRONG
_SLOW = mavlink.FAILURE_TYPE_SLOW
_DELAYED = mavlink.FAILURE_TYPE_DELAYED
_INTERMITTENT = mavlink.FAILURE_TYPE_INTERMITTENT

#: Sensor units: FAILURE_UNIT → (plant unit name, what it is, SI unit of a WRONG bias, where
#: the bias is added).
SENSOR_FAULT_UNITS = {
    mavlink.FAILURE_UNIT_SENSOR_GYRO: (
        "gyro", "gyro (HIL_SENSOR x/y/zgyro)", "rad/s", "each axis"),
    mavlink.FAILURE_UNIT_SENSOR_ACCEL: (
        "accel", "accelerometer (HIL_SENSOR x/y/zacc)", "m/s²", "each axis"),
    mavlink.FAILURE_UNIT_SENSOR_BARO: (
        "air_data", "air-data unit (HIL_SENSOR static and pitot pressures, pressure altitude, "
        "temperature)", "hPa", "the static pressure (pressure altitude follows from it)"),
    mavlink.FAILURE_UNIT_SENSOR_GPS: (
        "navigation", "navigation solution (ODOMETRY)", "m", "each NED position component"),
}

#: Sensor fault types: FAILURE_TYPE → plant type name.
_SENSOR_TYPE_NAMES = {
    _OK: "ok", _OFF: "off", _STUCK: "stuck", _GARBAGE: "garbage", _WRONG: "wrong",
    _SLOW: "slow", _DELAYED: "delayed", _INTERMITTENT: "intermittent",
}


def _build_fault_table() -> dict[tuple[int, int, int], FaultSpec]:
    specs = [
        FaultSpec(_SERVO, _OK, "clear every elevator fault, airframe damage included",
                  "ignored", (("airframe", "ok"), ("elevator", "ok"))),
        FaultSpec(_SERVO, _WRONG, "airframe damage (Table 1 of Zhang et al. 2024): every "
                  "aerodynamic coefficient × severity (0.6 in the paper)", "1",
                  (("airframe", "damage"),), 0.0, 2.0, min_inclusive=False),
        FaultSpec(_SERVO, _SLOW, "loss of elevator effectiveness: the aerodynamics sees "
                  "severity × δe (ρ; 0.6 is the LOE-FTC design assumption), the servo and its "
                  "position sensor still report δe", "1",
                  (("elevator", "loss_of_effectiveness"),), 0.0, 1.0),
        FaultSpec(_SERVO, _STUCK, "elevator servo holds its position at injection", "ignored",
                  (("elevator", "stuck"),)),
    ]
    for unit, (plant_unit, what, bias_unit, where) in SENSOR_FAULT_UNITS.items():
        # (type, meaning, SI unit of param4, FaultSpec options)
        rows = [
            (_OK, "clear its fault", "ignored", {}),
            (_OFF, "no output (HIL_SENSOR bits clear, or no ODOMETRY)", "ignored", {}),
            (_STUCK, "keeps emitting the last value it output", "ignored", {}),
            (_GARBAGE, "uniform random values over severity × its full-scale range "
             "(0 means full scale)", "1", {"severity_min": 0.0, "severity_max": 1.0e3}),
            (_WRONG, f"constant bias of severity added to {where}", bias_unit, {}),
            (_SLOW, "output rate divided by severity", "1",
             {"severity_min": 1.0, "severity_max": 1.0e6, "integer": True}),
            (_DELAYED, "outputs the measurement made severity seconds earlier", "s",
             {"severity_min": 0.0, "severity_max": 60.0}),
            (_INTERMITTENT, "each due sample lost with probability severity", "1",
             {"severity_min": 0.0, "severity_max": 1.0}),
        ]
        for kind, meaning, severity_unit, options in rows:
            specs.append(FaultSpec(
                unit, kind, f"{what}: {meaning}", severity_unit,
                ((plant_unit, _SENSOR_TYPE_NAMES[kind]),), **options,
            ))
    return {(s.unit, s.instance, s.type): s for s in specs}


#: Every (unit, instance, type) the contract defines. The plant answers UNSUPPORTED for any
#: other valid triple, and for a triple here that the running plant refuses.
FAULT_TABLE: dict[tuple[int, int, int], FaultSpec] = _build_fault_table()


def fault_spec(command: FaultCommand) -> FaultSpec | None:
    """The table entry of ``command``, or None when the contract does not define it."""
    return FAULT_TABLE.get((command.unit, command.instance, command.type))


def plant_fault_actions(command: FaultCommand) -> list[PlantFaultAction]:
    """What ``command`` asks of the plant, in the plant's fault vocabulary (internal units):
    a list of (unit, type, severity) for :meth:`hil.faults.FaultState.apply`.

    Raises :class:`WireError` when the contract does not define the command (UNSUPPORTED).
    SYSTEM_SERVO/OK gives two actions (clear the airframe damage and the elevator faults).
    """
    spec = fault_spec(command)
    if spec is None:
        raise WireError(f"fault {fault_name(command)} is not defined by the wire contract")
    return [(unit, kind, float(command.severity)) for unit, kind in spec.plant_actions]


def airframe_damage(factor: float = 0.6) -> FaultCommand:
    """Table 1 of the paper: every aerodynamic coefficient × ``factor``."""
    return FaultCommand(_SERVO, _WRONG, FAULT_INSTANCE, float(factor))


def elevator_loss_of_effectiveness(rho: float = 0.6) -> FaultCommand:
    """Loss of elevator effectiveness: the aerodynamics sees ρ·δe."""
    return FaultCommand(_SERVO, _SLOW, FAULT_INSTANCE, float(rho))


def clear_faults(unit: int = _SERVO) -> FaultCommand:
    """FAILURE_TYPE_OK on ``unit`` (default the elevator: clears airframe damage too)."""
    return FaultCommand(unit, _OK, FAULT_INSTANCE, 0.0)


def _check_severity_si(spec: FaultSpec, value_si: float) -> None:
    if spec.severity_unit == "ignored":
        return
    above_min = (value_si >= spec.severity_min if spec.min_inclusive
                 else value_si > spec.severity_min)
    if not (above_min and value_si <= spec.severity_max) or (
        spec.integer and value_si != int(value_si)
    ):
        raise OutOfRangeError(
            f"fault severity {value_si:g} {spec.severity_unit} is not "
            f"{spec.severity_range()} for: {spec.meaning}"
        )


def encode_fault_command(
    command: FaultCommand,
    target_system: int = PLANT_COMMAND.system_id,
    target_component: int = PLANT_COMMAND.component_id,
) -> mavlink.MAVLink_command_long_message:
    """FaultCommand → COMMAND_LONG(MAV_CMD_INJECT_FAILURE).

    param1 unit, param2 type, param3 instance, param4 severity in SI (converted per
    :data:`FAULT_TABLE`; passed unconverted for triples the table lacks), param5 the
    activation time in simulation seconds (0 = on arrival), params 6–7 zero.
    """
    severity = _float32(command.severity, "fault severity")
    spec = fault_spec(command)
    if spec is not None:
        # check the value the float32 param4 will actually carry
        severity = float(np.float32(spec.severity_to_si(severity)))
        _check_severity_si(spec, severity)
    return mavlink.MAVLink_command_long_message(
        target_system, target_component, MAV_CMD_INJECT_FAILURE, 0,
        float(command.unit), float(command.type), float(command.instance), severity,
        _float32(command.activation_time_s, "activation time"), 0.0, 0.0,
    )


def _integer_param(value: float, what: str, valid=None) -> int:
    if value != int(value):
        raise WireError(f"MAV_CMD_INJECT_FAILURE {what} {value} is not an integer")
    integer = int(value)
    if valid is not None and integer not in valid:
        raise OutOfRangeError(f"MAV_CMD_INJECT_FAILURE {what} {integer} is not a valid value")
    return integer


def decode_fault_command(msg) -> FaultCommand:
    """COMMAND_LONG(MAV_CMD_INJECT_FAILURE) → FaultCommand (severity in internal units).

    Raises :class:`WireError` (the plant answers DENIED) when the command is not 420, a param
    1–4 is NaN/inf, unit/type/instance are not integers of their enums (instance 0..255), or
    a defined triple's severity is out of its range. A valid triple that :data:`FAULT_TABLE`
    does not define decodes fine; :func:`fault_spec` then returns None (answer UNSUPPORTED).
    """
    _expect(msg, "COMMAND_LONG")
    if msg.command != MAV_CMD_INJECT_FAILURE:
        raise WrongMessageError(f"COMMAND_LONG command {msg.command} is not INJECT_FAILURE (420)")
    params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5]
    for index, value in enumerate(params, start=1):
        if not math.isfinite(value):
            raise NonFiniteError(f"MAV_CMD_INJECT_FAILURE param{index} is {value}")
    activation = float(params[4])
    if activation < 0.0:
        raise OutOfRangeError(f"MAV_CMD_INJECT_FAILURE activation time (param5) {activation} "
                              "is negative")
    unit = _integer_param(params[0], "unit (param1)", FAILURE_UNITS)
    kind = _integer_param(params[1], "type (param2)", FAILURE_TYPES)
    instance = _integer_param(params[2], "instance (param3)", range(256))
    severity = float(params[3])
    command = FaultCommand(unit, kind, instance, severity, activation)
    spec = fault_spec(command)
    if spec is not None:
        _check_severity_si(spec, severity)
        command = FaultCommand(unit, kind, instance, spec.severity_to_internal(severity),
                               activation)
    return command


def fault_name(command: FaultCommand) -> str:
    """Readable name, e.g. ``SYSTEM_SERVO/WRONG#0 0.6``."""
    unit = mavlink.enums["FAILURE_UNIT"].get(command.unit)
    kind = mavlink.enums["FAILURE_TYPE"].get(command.type)
    unit_name = unit.name.removeprefix("FAILURE_UNIT_") if unit else str(command.unit)
    kind_name = kind.name.removeprefix("FAILURE_TYPE_") if kind else str(command.type)
    return f"{unit_name}/{kind_name}#{command.instance} {command.severity:g}"


def encode_command_ack(
    command: int, result: int, target_system: int, target_component: int
) -> mavlink.MAVLink_command_ack_message:
    """COMMAND_ACK for ``command`` with a MAV_RESULT (ACCEPTED, DENIED, UNSUPPORTED, ...),
    addressed to the requester."""
    return mavlink.MAVLink_command_ack_message(
        command, result, 0, 0, target_system, target_component
    )


def decode_command_ack(msg) -> tuple[int, int]:
    """COMMAND_ACK → (command, MAV_RESULT)."""
    _expect(msg, "COMMAND_ACK")
    return int(msg.command), int(msg.result)


MAV_RESULT_ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
MAV_RESULT_DENIED = mavlink.MAV_RESULT_DENIED
MAV_RESULT_UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED


# ---------------------------------------------------------------------------------------------
# HEARTBEAT, counters, text
# ---------------------------------------------------------------------------------------------


def encode_heartbeat(
    identity: Identity, system_status: int = mavlink.MAV_STATE_ACTIVE, base_mode: int = 0
) -> mavlink.MAVLink_heartbeat_message:
    """HEARTBEAT of ``identity`` (type and autopilot from the identity)."""
    return mavlink.MAVLink_heartbeat_message(
        identity.mav_type, identity.autopilot, base_mode, 0, system_status, 3
    )


#: The plant's counters, published as NAMED_VALUE_INT at 1 Hz on the command link.
PLANT_COUNTERS = {
    "rx_bad": "packets the plant's links dropped: malformed, bad CRC, unknown, MAVLink 1",
    "rx_reject": "HIL_ACTUATOR_CONTROLS refused by the wire decoder (NaN/inf/out of range)",
    "ls_late": "lockstep answers that came after the wait bound or for an older frame",
    "ls_miss": "lockstep frames that got no answer within the wait bound",
    "sig_rej": "command-link packets rejected by signing (unsigned, bad signature, replayed)",
    "cmd_ok": "fault commands accepted",
    "cmd_deny": "fault commands denied (injection disabled, untrusted, invalid parameters)",
    "cmd_unsup": "fault commands for a unit/type the plant does not implement",
    "tx_drop": "messages the plant could not send (no peer yet, socket error)",
}

_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1
_UINT32_LIMIT = 2**32


def _time_boot_ms(value: int) -> int:
    value = operator.index(value)
    if not 0 <= value < _UINT32_LIMIT:
        raise OutOfRangeError(f"time_boot_ms {value} does not fit uint32")
    return value


def encode_named_int(name: str, value: int, time_boot_ms: int = 0):
    """NAMED_VALUE_INT (name ≤ 10 ASCII characters, int32 value).

    ``time_boot_ms`` is the sender's time base in ms (the plant uses simulation time).
    """
    value = operator.index(value)
    if not _INT32_MIN <= value <= _INT32_MAX:
        raise OutOfRangeError(f"NAMED_VALUE_INT {name!r} = {value} does not fit int32")
    return mavlink.MAVLink_named_value_int_message(
        _time_boot_ms(time_boot_ms), _name_bytes(name, "NAMED_VALUE_INT name"), value
    )


def encode_named_float(name: str, value: float, time_boot_ms: int = 0):
    """NAMED_VALUE_FLOAT (name ≤ 10 ASCII characters, float32 value; NaN allowed)."""
    return mavlink.MAVLink_named_value_float_message(
        _time_boot_ms(time_boot_ms),
        _name_bytes(name, "NAMED_VALUE_FLOAT name"),
        _float32(value, f"NAMED_VALUE_FLOAT {name!r}", allow_non_finite=True),
    )


def decode_named_value(msg) -> tuple[str, int | float]:
    """NAMED_VALUE_INT or NAMED_VALUE_FLOAT → (name, value)."""
    if msg.get_type() == "NAMED_VALUE_INT":
        return msg.name, int(msg.value)
    _expect(msg, "NAMED_VALUE_FLOAT")
    return msg.name, float(msg.value)


STATUSTEXT_LEN = 50


def encode_statustext(
    text: str, severity: int = mavlink.MAV_SEVERITY_INFO, text_id: int = 0
) -> list[mavlink.MAVLink_statustext_message]:
    """STATUSTEXT message(s). Non-ASCII characters become '?'.

    Text of up to 50 bytes is one message with ``id`` 0. Longer text is split into 50-byte
    chunks (``chunk_seq`` 0, 1, ...) sharing ``id = text_id``, which must then be 1..65535.
    A receiver takes a chunk holding a null character for the last one (MAVLink common.xml,
    STATUSTEXT.chunk_seq), so a text whose length is a multiple of 50 gets one more, empty,
    chunk to end it.
    """
    raw = text.encode("ascii", errors="replace")
    if len(raw) <= STATUSTEXT_LEN:
        return [mavlink.MAVLink_statustext_message(severity, raw, 0, 0)]
    if not 1 <= text_id <= 0xFFFF:
        raise WireError("a STATUSTEXT longer than 50 bytes needs text_id in 1..65535")
    chunks = [raw[i : i + STATUSTEXT_LEN] for i in range(0, len(raw), STATUSTEXT_LEN)]
    if len(raw) % STATUSTEXT_LEN == 0:
        chunks.append(b"")  # all nulls: the end
    if len(chunks) > 256:
        raise OutOfRangeError("STATUSTEXT longer than 256 chunks")
    return [
        mavlink.MAVLink_statustext_message(severity, chunk, text_id, seq)
        for seq, chunk in enumerate(chunks)
    ]



# ---------------------------------------------------------------------------------------------
# Telemetry link (onboard → ground): DEBUG_FLOAT_ARRAY "onboard" and NAMED_VALUE_FLOAT
# ---------------------------------------------------------------------------------------------

#: DEBUG_FLOAT_ARRAY name / array id of the flight computer's telemetry.
ONBOARD_NAME = "onboard"
ONBOARD_ARRAY_ID = 2
#: Layout of ``data`` (SI where the unit says so): 0 h m, 1 V m/s, 2 α rad, 3 θ rad,
#: 4 Q rad/s, 5 Q̇ rad/s², 6 γ rad; 7–13 their 1σ (same units); 14–25 the twin's 12
#: coefficients (AeroCoefficients order); 26–37 their 1σ; 38 informative bits (1 CL, 2 CD,
#: 4 CM); 39 change detected (0/1); 40 MPSP solve ms; 41 iterations; 42 status bits;
#: 43 estimator flags (exact below 2²⁴).
ONBOARD_SLOTS = 44
#: NAMED_VALUE_FLOAT names (≤ 10 chars) of the twin's coefficients, for stock ground
#: stations, in AeroCoefficients order; plus "mpsp_ms" and "fc_status".
TWIN_VALUE_NAMES = ("CL_a", "CL_de", "CL_0", "CD_a2", "CD_a", "CD_de2", "CD_de", "CD_0",
                    "CM_a2", "CM_a", "CM_0", "CM_de")


def _si_estimate(values) -> np.ndarray:
    out = np.asarray(values, dtype=float).copy()
    out[0], out[1] = ft_to_m(out[0]), ft_to_m(out[1])
    return out


def encode_onboard(t: OnboardTelemetry) -> mavlink.MAVLink_debug_float_array_message:
    """OnboardTelemetry → DEBUG_FLOAT_ARRAY "onboard" (layout above)."""
    t_us = _time_us(t.t_us, "onboard telemetry")
    data = np.zeros(58)
    data[0:7] = _si_estimate(t.estimate)
    data[7:14] = _si_estimate(t.estimate_sigma)
    data[14:26] = t.twin
    data[26:38] = t.twin_sigma
    data[38] = t.informative
    data[39] = 1.0 if t.change_detected else 0.0
    data[40] = t.solve_ms
    data[41] = t.iterations
    data[42] = t.status
    data[43] = t.estimate_flags
    values = [_float32(v, f"onboard.data[{i}]", allow_non_finite=True)
              for i, v in enumerate(data)]
    return mavlink.MAVLink_debug_float_array_message(
        t_us, _name_bytes(ONBOARD_NAME, "name"), ONBOARD_ARRAY_ID, values)


def decode_onboard(msg) -> OnboardTelemetry:
    """DEBUG_FLOAT_ARRAY "onboard" → OnboardTelemetry (internal units)."""
    _expect(msg, "DEBUG_FLOAT_ARRAY")
    if msg.name != ONBOARD_NAME or msg.array_id != ONBOARD_ARRAY_ID:
        raise WrongMessageError(f"DEBUG_FLOAT_ARRAY {msg.name!r}/{msg.array_id} is not onboard")
    d = np.asarray(msg.data, dtype=float)
    est, sig = d[0:7].copy(), d[7:14].copy()
    for v in (est, sig):
        v[0], v[1] = m_to_ft(v[0]), m_to_ft(v[1])
    return OnboardTelemetry(t_us=int(msg.time_usec), estimate=est, estimate_sigma=sig,
                            estimate_flags=int(d[43]), twin=d[14:26].copy(),
                            twin_sigma=d[26:38].copy(), informative=int(d[38]),
                            change_detected=bool(d[39]), solve_ms=float(d[40]),
                            iterations=int(d[41]), status=int(d[42]))


def encode_onboard_named_values(t: OnboardTelemetry) -> list:
    """The twin's coefficients and the controller's solve time as NAMED_VALUE_FLOAT."""
    boot_ms = t.t_us // 1000
    out = [encode_named_float(n, v, boot_ms) for n, v in zip(TWIN_VALUE_NAMES, t.twin,
                                                              strict=True)]
    out.append(encode_named_float("mpsp_ms", t.solve_ms, boot_ms))
    out.append(encode_named_float("fc_status", float(t.status), boot_ms))
    return out
