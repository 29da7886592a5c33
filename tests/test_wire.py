"""The wire schema (hil.wire): pinned enums, codec round trips through real bytes, units,
rejection of bad input. Round trips go msg.pack(mav) → bytes → a fresh parser's parse_buffer.
"""

from __future__ import annotations

import math
import os
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil import link, units, wire
from hil.measurements import (
    ActuatorCommand,
    ActuatorSample,
    AirDataSample,
    ImuSample,
    NavSample,
    SensorFrame,
    TruthSample,
)
from hil.parameters import AeroCoefficients
from hil.wire import mavlink

G0_FT_S2 = 32.174  # standard gravity, ft/s² (for the ±20 g envelope)
RTOL = 1e-6  # float32 carries ~7 significant digits (2⁻²⁴ ≈ 6e-8 relative)
ATOL = 1e-30  # below the float32 normal range values may flush to 0


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------


def through_bytes(*messages, sender: wire.Identity = wire.PLANT):
    """Pack messages with a MAVLink 2 codec, concatenate, parse with a fresh parser."""
    packer = wire.new_mavlink(sender)
    data = b"".join(msg.pack(packer) for msg in messages)
    assert data[0] == mavlink.PROTOCOL_MARKER_V2  # MAVLink 2 framing
    parsed = wire.new_mavlink(wire.ONBOARD).parse_buffer(data) or []
    assert len(parsed) == len(messages)
    for original, received in zip(messages, parsed, strict=True):
        assert received.get_type() == original.get_type()
    return parsed[0] if len(parsed) == 1 else parsed


def close(actual, expected):
    np.testing.assert_allclose(actual, expected, rtol=RTOL, atol=ATOL)


def f32(value: float) -> float:
    """What a float32 field holds for ``value``."""
    return float(np.float32(value))


def finite(lo: float, hi: float):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def vec3(lo: float, hi: float):
    return st.tuples(finite(lo, hi), finite(lo, hi), finite(lo, hi)).map(np.array)


times_us = st.integers(0, 10_000 * units.US_PER_S)  # up to 1e4 s of simulation
deg = units.RAD_PER_DEG

imu_samples = st.builds(
    lambda t, f, w: ImuSample(t, f, w),
    st.just(0), vec3(-20 * G0_FT_S2, 20 * G0_FT_S2), vec3(-5.0, 5.0),
)
air_samples = st.builds(
    lambda t, p, dp, h, temp: AirDataSample(t, p, dp, h, temp),
    st.just(0), finite(0.0, 5000.0), finite(0.0, 60_000.0), finite(0.0, 150_000.0),
    finite(300.0, 900.0),
)
nav_samples = st.builds(
    lambda t, n, e, d, v, theta, w: NavSample(t, np.array([n, e, d]), v, theta, w),
    st.just(0), finite(0.0, 2.0e6), finite(-1.0e4, 1.0e4), finite(-150_000.0, 0.0),
    vec3(-15_000.0, 15_000.0), finite(-90 * deg, 90 * deg), vec3(-5.0, 5.0),
)
actuator_samples = st.builds(
    lambda t, de, phi, dec, phic, sat: ActuatorSample(t, de, phi, dec, phic, sat),
    st.just(0), finite(-30 * deg, 30 * deg), finite(0.0, 1.2), finite(-30 * deg, 30 * deg),
    finite(0.0, 1.2), st.integers(0, 7),
)


def stamped(sample, t_us):
    if sample is None:
        return None
    values = dict(vars(sample))
    values["t_us"] = t_us
    return type(sample)(**values)


# ---------------------------------------------------------------------------------------------
# pinned protocol facts
# ---------------------------------------------------------------------------------------------


def test_pinned_pymavlink_and_mavlink2():
    import pymavlink

    assert pymavlink.__version__ == "2.4.50"
    assert mavlink.WIRE_PROTOCOL_VERSION == "2.0"
    assert "MAVLINK20" in os.environ


def test_pinned_message_ids():
    assert mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS == 93
    assert mavlink.MAVLINK_MSG_ID_HIL_SENSOR == 107
    assert mavlink.MAVLINK_MSG_ID_ODOMETRY == 331
    assert mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY == 350
    assert mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS == 375
    assert mavlink.MAVLINK_MSG_ID_COMMAND_LONG == 76
    assert mavlink.MAVLINK_MSG_ID_COMMAND_ACK == 77
    assert mavlink.MAVLINK_MSG_ID_HEARTBEAT == 0
    assert mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT == 251
    assert mavlink.MAVLINK_MSG_ID_NAMED_VALUE_INT == 252
    assert mavlink.MAVLINK_MSG_ID_STATUSTEXT == 253


def test_pinned_enum_values():
    assert mavlink.MAV_CMD_INJECT_FAILURE == 420
    units_ = {
        "SENSOR_GYRO": 0, "SENSOR_ACCEL": 1, "SENSOR_MAG": 2, "SENSOR_BARO": 3,
        "SENSOR_GPS": 4, "SENSOR_AIRSPEED": 8, "SYSTEM_MOTOR": 101, "SYSTEM_SERVO": 102,
    }
    for name, value in units_.items():
        assert getattr(mavlink, f"FAILURE_UNIT_{name}") == value
    types_ = ["OK", "OFF", "STUCK", "GARBAGE", "WRONG", "SLOW", "DELAYED", "INTERMITTENT"]
    for value, name in enumerate(types_):
        assert getattr(mavlink, f"FAILURE_TYPE_{name}") == value
    bits = ["XACC", "YACC", "ZACC", "XGYRO", "YGYRO", "ZGYRO", "XMAG", "YMAG", "ZMAG",
            "ABS_PRESSURE", "DIFF_PRESSURE", "PRESSURE_ALT", "TEMPERATURE"]
    for shift, name in enumerate(bits):
        assert getattr(mavlink, f"HIL_SENSOR_UPDATED_{name}") == 1 << shift
    assert mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP == 1
    assert (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED,
            mavlink.MAV_RESULT_UNSUPPORTED) == (0, 2, 3)
    assert mavlink.MAV_FRAME_LOCAL_NED == 1
    assert mavlink.MAV_ESTIMATOR_TYPE_GPS_INS == 5
    assert (mavlink.MAV_MODE_FLAG_SAFETY_ARMED, mavlink.MAV_MODE_FLAG_HIL_ENABLED) == (128, 32)
    assert (mavlink.MAV_COMP_ID_AUTOPILOT1, mavlink.MAV_COMP_ID_USER1, mavlink.MAV_COMP_ID_USER2,
            mavlink.MAV_COMP_ID_MISSIONPLANNER) == (1, 25, 26, 190)


def test_pinned_field_types():
    """The fields the contract relies on are floats (no int16 saturation) of the right size."""
    sensor = mavlink.MAVLink_hil_sensor_message
    for name in ("xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "abs_pressure",
                 "diff_pressure", "pressure_alt", "temperature"):
        assert sensor.fieldtypes[sensor.fieldnames.index(name)] == "float", name
    assert sensor.fieldtypes[sensor.fieldnames.index("fields_updated")] == "uint32_t"
    odometry = mavlink.MAVLink_odometry_message
    for name in ("x", "y", "z", "q", "vx", "vy", "vz", "rollspeed", "pitchspeed", "yawspeed"):
        assert odometry.fieldtypes[odometry.fieldnames.index(name)] == "float", name
    controls = mavlink.MAVLink_hil_actuator_controls_message
    assert controls.unpacker.format == "<QQ16fB"  # time_usec, flags, controls[16], mode
    assert mavlink.MAVLink_actuator_output_status_message.unpacker.format == "<QI32f"
    assert mavlink.MAVLink_debug_float_array_message.unpacker.format == "<QH10s58f"
    for kind in ("HIL_SENSOR", "ODOMETRY", "HIL_ACTUATOR_CONTROLS", "ACTUATOR_OUTPUT_STATUS",
                 "DEBUG_FLOAT_ARRAY"):
        cls = mavlink.mavlink_map[getattr(mavlink, f"MAVLINK_MSG_ID_{kind}")]
        assert cls.fieldunits_by_name.get("time_usec") == "us"


def test_identities_and_ports():
    assert (wire.PLANT.system_id, wire.PLANT.component_id) == (1, 25)
    assert (wire.PLANT_COMMAND.system_id, wire.PLANT_COMMAND.component_id) == (1, 27)
    assert (wire.PLANT_TRUTH.system_id, wire.PLANT_TRUTH.component_id) == (1, 26)
    assert (wire.ONBOARD.system_id, wire.ONBOARD.component_id) == (1, 1)
    assert (wire.GROUND.system_id, wire.GROUND.component_id) == (255, 190)
    assert (wire.HIL_PORT, wire.TELEMETRY_PORT, wire.COMMAND_PORT) == (14560, 14550, 14580)
    assert len({wire.HIL_LINK_ID, wire.TELEMETRY_LINK_ID, wire.COMMAND_LINK_ID}) == 3


# ---------------------------------------------------------------------------------------------
# units
# ---------------------------------------------------------------------------------------------


def test_unit_reference_values():
    assert units.ft_to_m(1.0) == 0.3048
    assert units.psf_to_hpa(1.0) == pytest.approx(0.47880259, rel=1e-8)
    assert units.rankine_to_celsius(491.67) == pytest.approx(0.0, abs=1e-12)
    assert units.rankine_to_celsius(0.0) == pytest.approx(-273.15, abs=1e-12)
    assert units.s_to_us(1.5) == 1_500_000 and units.us_to_s(250) == 0.00025


@given(finite(-1e7, 1e7))
def test_length_round_trip(x):
    assert units.m_to_ft(units.ft_to_m(x)) == pytest.approx(x, rel=1e-14, abs=1e-300)


@given(finite(0.0, 1e6))
def test_pressure_round_trip(p):
    assert units.hpa_to_psf(units.psf_to_hpa(p)) == pytest.approx(p, rel=1e-14, abs=1e-300)


@given(finite(0.0, 5000.0))
def test_temperature_round_trip(t_r):
    assert units.celsius_to_rankine(units.rankine_to_celsius(t_r)) == pytest.approx(
        t_r, rel=1e-13, abs=1e-10
    )


# ---------------------------------------------------------------------------------------------
# HIL_SENSOR
# ---------------------------------------------------------------------------------------------


@settings(max_examples=300)
@given(times_us, st.none() | imu_samples, st.none() | air_samples)
def test_hil_sensor_round_trip_over_envelope(t_us, imu, air):
    imu, air = stamped(imu, t_us), stamped(air, t_us)
    msg = through_bytes(wire.encode_hil_sensor(t_us, imu, air))
    assert msg.time_usec == t_us and msg.id == 0
    assert (msg.xmag, msg.ymag, msg.zmag) == (0.0, 0.0, 0.0)
    mag_bits = (mavlink.HIL_SENSOR_UPDATED_XMAG | mavlink.HIL_SENSOR_UPDATED_YMAG
                | mavlink.HIL_SENSOR_UPDATED_ZMAG)
    assert msg.fields_updated & mag_bits == 0
    assert bool(msg.fields_updated & wire.IMU_BITS == wire.IMU_BITS) == (imu is not None)
    assert bool(msg.fields_updated & wire.AIR_DATA_BITS == wire.AIR_DATA_BITS) == (air is not None)
    assert msg.fields_updated & ~(wire.IMU_BITS | wire.AIR_DATA_BITS) == 0
    got_imu, got_air = wire.decode_hil_sensor(msg)
    if imu is None:
        assert got_imu is None
    else:
        # the SI field is exactly the float32 of the converted input: nothing saturates or wraps
        assert msg.zacc == f32(units.ft_to_m(imu.specific_force_b[2]))
        assert msg.ygyro == f32(imu.rate_b[1])
        assert got_imu.t_us == t_us
        close(got_imu.specific_force_b, imu.specific_force_b)
        close(got_imu.rate_b, imu.rate_b)
    if air is None:
        assert got_air is None
    else:
        assert msg.abs_pressure == f32(units.psf_to_hpa(air.static_pressure))
        assert msg.diff_pressure == f32(units.psf_to_hpa(air.pitot_minus_static))
        assert msg.pressure_alt == f32(units.ft_to_m(air.pressure_altitude))
        assert msg.temperature == f32(units.rankine_to_celsius(air.temperature))
        assert got_air.t_us == t_us
        close(got_air.static_pressure, air.static_pressure)
        close(got_air.pitot_minus_static, air.pitot_minus_static)
        close(got_air.pressure_altitude, air.pressure_altitude)
        close(got_air.temperature, air.temperature)


def test_hil_sensor_units_and_frame():
    imu = ImuSample(7, np.array([10.0, 0.0, -32.17]), np.array([0.0, 0.02, 0.0]))
    air = AirDataSample(7, 46.3, 1900.0, 85_000.0, 400.3)
    msg = wire.encode_hil_sensor(7, imu, air)
    assert msg.xacc == pytest.approx(3.048) and msg.zacc == pytest.approx(-9.805416)
    assert msg.abs_pressure == pytest.approx(46.3 * 0.478802589, rel=1e-7)  # hPa
    assert msg.pressure_alt == pytest.approx(25_908.0)  # m
    assert msg.temperature == pytest.approx(400.3 * 5 / 9 - 273.15)  # °C
    assert msg.fields_updated == wire.IMU_BITS | wire.AIR_DATA_BITS == 0x1E3F


def test_hil_sensor_nan_means_not_measured():
    """A NaN component is "not measured this frame": its bit is clear, it decodes as NaN."""
    imu = ImuSample(5, np.array([1.0, 2.0, 3.0]), np.array([math.nan] * 3))  # gyro OFF
    air = AirDataSample(5, 40.0, math.nan, 80_000.0, 400.0)  # airspeed sensor OFF
    msg = through_bytes(wire.encode_hil_sensor(5, imu, air))
    assert not msg.fields_updated & (mavlink.HIL_SENSOR_UPDATED_XGYRO
                                     | mavlink.HIL_SENSOR_UPDATED_DIFF_PRESSURE)
    assert msg.fields_updated & mavlink.HIL_SENSOR_UPDATED_XACC
    got_imu, got_air = wire.decode_hil_sensor(msg)
    assert np.isnan(got_imu.rate_b).all() and not np.isnan(got_imu.specific_force_b).any()
    assert math.isnan(got_air.pitot_minus_static) and got_air.static_pressure == pytest.approx(40)
    assert wire.decode_hil_sensor(through_bytes(wire.encode_hil_sensor(9, None, None))) == (
        None, None)


def test_hil_sensor_rejects_bad_values():
    with pytest.raises(wire.NonFiniteError):
        wire.encode_hil_sensor(1, ImuSample(1, np.array([math.inf, 0, 0]), np.zeros(3)), None)
    with pytest.raises(wire.OutOfRangeError):
        wire.encode_hil_sensor(1, ImuSample(1, np.array([2e39, 0, 0]), np.zeros(3)), None)
    with pytest.raises(wire.InconsistentFrameError):
        wire.encode_hil_sensor(2, ImuSample(1, np.zeros(3), np.zeros(3)), None)
    with pytest.raises(wire.OutOfRangeError):
        wire.encode_hil_sensor(-1, None, None)
    # a flagged field that is not finite is refused on receipt
    bad = mavlink.MAVLink_hil_sensor_message(1, math.nan, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
                                             wire.IMU_BITS)
    with pytest.raises(wire.NonFiniteError, match="xacc"):
        wire.decode_hil_sensor(through_bytes(bad))
    with pytest.raises(wire.WrongMessageError):
        wire.decode_hil_sensor(wire.encode_heartbeat(wire.PLANT))


# ---------------------------------------------------------------------------------------------
# ODOMETRY and why not HIL_GPS
# ---------------------------------------------------------------------------------------------


@settings(max_examples=300)
@given(times_us, nav_samples)
def test_odometry_round_trip_over_envelope(t_us, nav):
    nav = stamped(nav, t_us)
    msg = through_bytes(wire.encode_odometry(nav))
    assert msg.frame_id == msg.child_frame_id == mavlink.MAV_FRAME_LOCAL_NED
    assert msg.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_GPS_INS
    assert math.isnan(msg.pose_covariance[0]) and math.isnan(msg.velocity_covariance[0])
    assert msg.vx == f32(units.ft_to_m(nav.velocity_ned[0]))
    assert msg.z == f32(units.ft_to_m(nav.position_ned[2]))
    assert msg.q[1] == 0.0 and msg.q[3] == 0.0
    got = wire.decode_odometry(msg)
    assert got.t_us == t_us
    close(got.position_ned, nav.position_ned)
    close(got.velocity_ned, nav.velocity_ned)
    close(got.rate_b, nav.rate_b)
    assert got.pitch == pytest.approx(nav.pitch, rel=RTOL, abs=1e-7)


def test_odometry_rejects_wrong_frame_and_nan():
    nav = NavSample(0, np.zeros(3), np.array([7702.0, 0, 0]), 0.03, np.zeros(3))
    msg = wire.encode_odometry(nav)
    msg.child_frame_id = mavlink.MAV_FRAME_BODY_FRD
    with pytest.raises(wire.WrongMessageError):
        wire.decode_odometry(through_bytes(msg))
    with pytest.raises(wire.NonFiniteError):
        wire.encode_odometry(NavSample(0, np.zeros(3), np.array([math.nan, 0, 0]), 0, np.zeros(3)))


def test_hil_gps_int16_velocity_would_saturate_at_hypersonic_speed():
    """The reason for ODOMETRY: HIL_GPS (and HIL_STATE_QUATERNION) carry velocity as int16
    cm/s, at most 327.67 m/s. The vehicle flies at ~2350 m/s (7702 ft/s)."""
    speed_cm_s = round(units.ft_to_m(7702.08) * 100)  # 234 759 cm/s
    assert speed_cm_s > np.iinfo(np.int16).max
    mav = wire.new_mavlink(wire.PLANT)
    gps = mavlink.MAVLink_hil_gps_message(0, 3, 0, 0, 0, 0, 0, 0, speed_cm_s, 0, 0, 0, 10)
    with pytest.raises(struct.error):
        gps.pack(mav)
    state = mavlink.MAVLink_hil_state_quaternion_message(
        time_usec=0, attitude_quaternion=[1, 0, 0, 0], rollspeed=0, pitchspeed=0, yawspeed=0,
        lat=0, lon=0, alt=0, vx=speed_cm_s, vy=0, vz=0, ind_airspeed=0, true_airspeed=0,
        xacc=0, yacc=0, zacc=0,
    )
    with pytest.raises(struct.error):
        state.pack(mav)
    # a C implementation would wrap instead: 2347.59 m/s becomes −273.85 m/s
    wrapped = int(np.array(speed_cm_s, dtype=np.int64).astype(np.int16))
    assert wrapped == speed_cm_s - 4 * 65536 == -27385  # cm/s
    # ODOMETRY's float velocity carries it
    nav = NavSample(0, np.zeros(3), np.array([7702.08, 0, 0]), 0.0, np.zeros(3))
    assert through_bytes(wire.encode_odometry(nav)).vx == pytest.approx(2347.594, rel=1e-6)


# ---------------------------------------------------------------------------------------------
# ACTUATOR_OUTPUT_STATUS
# ---------------------------------------------------------------------------------------------


@settings(max_examples=200)
@given(times_us, actuator_samples)
def test_actuator_status_round_trip(t_us, sample):
    sample = stamped(sample, t_us)
    msg = through_bytes(wire.encode_actuator_status(sample))
    assert msg.active == 0b11111
    assert msg.actuator[wire.ACTUATOR_ELEVATOR] == f32(sample.elevator)
    assert msg.actuator[wire.ACTUATOR_SATURATION] == float(sample.saturation)
    assert all(v == 0.0 for v in msg.actuator[5:])
    got = wire.decode_actuator_status(msg)
    assert got.t_us == t_us and got.saturation == sample.saturation
    for name in ("elevator", "phi", "elevator_command", "phi_command"):
        close(getattr(got, name), getattr(sample, name))


def test_actuator_status_layout_and_rejects():
    msg = wire.encode_actuator_status(ActuatorSample(3, 0.1, 0.2, 0.3, 0.4, 5))
    assert list(msg.actuator[:5]) == [0.1, 0.2, 0.3, 0.4, 5.0]
    msg.active = 0b00011
    with pytest.raises(wire.WrongMessageError):
        wire.decode_actuator_status(msg)
    with pytest.raises(wire.OutOfRangeError):
        wire.encode_actuator_status(ActuatorSample(3, 0.1, 0.2, 0.3, 0.4, -1))


# ---------------------------------------------------------------------------------------------
# HIL_ACTUATOR_CONTROLS
# ---------------------------------------------------------------------------------------------


@settings(max_examples=300)
@given(times_us, finite(-30 * deg, 30 * deg), finite(0.0, 1.2), st.booleans())
def test_actuator_command_round_trip(t_us, elevator, phi, lockstep):
    command = ActuatorCommand(t_us, phi=phi, elevator=elevator, lockstep=lockstep)
    msg = through_bytes(wire.encode_actuator_command(command), sender=wire.ONBOARD)
    assert msg.controls[0] == f32(elevator / wire.ELEVATOR_FULL_SCALE)
    assert msg.controls[1] == f32(phi / 1.2)
    assert all(c == 0.0 for c in msg.controls[2:])
    assert msg.mode == mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_HIL_ENABLED
    assert msg.flags == (1 if lockstep else 0)
    got = wire.decode_actuator_command(msg)
    assert got.t_us == t_us and got.lockstep == lockstep
    close(got.elevator, elevator)
    close(got.phi, phi)


def test_actuator_command_limits_are_accepted_exactly():
    for elevator in (math.radians(30.0), -math.radians(30.0), 30 * deg):
        msg = through_bytes(wire.encode_actuator_command(ActuatorCommand(0, 1.2, elevator)))
        assert abs(msg.controls[0]) == 1.0 and msg.controls[1] == 1.0
        assert abs(wire.decode_actuator_command(msg).elevator) == pytest.approx(math.radians(30))


@pytest.mark.parametrize(
    "channel, value",
    [(0, math.nan), (0, math.inf), (1, math.nan), (1, -math.inf), (7, math.nan),
     (0, 1.0001), (0, -1.0001), (1, -0.001), (1, 1.001), (3, 2.0)],
)
def test_actuator_command_rejects_bad_controls(channel, value):
    controls = [0.0] * 16
    controls[1] = 0.25
    controls[channel] = value
    msg = mavlink.MAVLink_hil_actuator_controls_message(100, controls, wire.CONTROL_MODE, 1)
    with pytest.raises(wire.WireError, match=f"controls\\[{channel}\\]"):
        wire.decode_actuator_command(through_bytes(msg, sender=wire.ONBOARD))


def test_actuator_command_encoder_refuses_what_it_cannot_carry():
    for phi, elevator in ((0.5, math.radians(31)), (1.3, 0.0), (-0.1, 0.0), (math.nan, 0.0),
                          (0.5, math.inf)):
        with pytest.raises(wire.WireError):
            wire.encode_actuator_command(ActuatorCommand(0, phi, elevator))


# ---------------------------------------------------------------------------------------------
# a whole frame
# ---------------------------------------------------------------------------------------------


@settings(max_examples=100)
@given(times_us, st.none() | imu_samples, st.none() | air_samples, st.none() | nav_samples,
       st.none() | actuator_samples)
def test_sensor_frame_round_trip(t_us, imu, air, nav, actuators):
    frame = SensorFrame(t_us, *(stamped(s, t_us) for s in (imu, air, nav, actuators)))
    messages = wire.encode_sensor_frame(frame)
    assert messages[-1].get_type() == "HIL_SENSOR"  # the lockstep tick comes last
    parsed = through_bytes(*messages)
    parsed = parsed if isinstance(parsed, list) else [parsed]
    got = wire.decode_sensor_frame(parsed)
    assert got.t_us == t_us
    for name in ("imu", "air", "nav", "actuators"):
        assert (getattr(got, name) is None) == (getattr(frame, name) is None), name


def test_sensor_frame_rejects_mixed_times():
    a = wire.encode_hil_sensor(1, None, None)
    b = wire.encode_odometry(NavSample(2, np.zeros(3), np.zeros(3), 0.0, np.zeros(3)))
    with pytest.raises(wire.InconsistentFrameError):
        wire.decode_sensor_frame([b, a])
    with pytest.raises(wire.InconsistentFrameError):
        wire.decode_sensor_frame([b])


# ---------------------------------------------------------------------------------------------
# truth
# ---------------------------------------------------------------------------------------------


@settings(max_examples=200)
@given(
    times_us,
    st.tuples(finite(0, 150_000), finite(0, 15_000), finite(-30 * deg, 30 * deg),
              finite(-90 * deg, 90 * deg), finite(-5, 5), finite(-100, 100), finite(-1e3, 1e3),
              finite(-100, 100), finite(-1e3, 1e3)).map(np.array),
    st.tuples(finite(0, 1.2), finite(-30 * deg, 30 * deg)).map(np.array),
    st.lists(finite(-20, 20), min_size=12, max_size=12).map(np.array),
    st.lists(finite(-1e3, 1e3), max_size=wire.TRUTH_MAX_EXTRA).map(np.array),
)
def test_truth_round_trip(t_us, state, inputs, aero, extra):
    sample = TruthSample(t_us, state, inputs, aero, extra)
    msg = through_bytes(wire.encode_truth(sample), sender=wire.PLANT_TRUTH)
    assert msg.name == "truth" and msg.array_id == 1
    assert msg.data[0] == f32(units.ft_to_m(state[0]))  # h in m
    assert msg.data[1] == f32(units.ft_to_m(state[1]))  # V in m/s
    assert msg.data[wire.TRUTH_N_EXTRA] == len(extra)
    got = wire.decode_truth(msg)
    assert got.t_us == t_us and got.extra.shape == extra.shape
    close(got.state, state)
    close(got.inputs, inputs)
    close(got.aero, aero)
    close(got.extra, extra)


def test_truth_layout_and_limits():
    aero = AeroCoefficients().as_array()
    sample = TruthSample(1, np.arange(9.0), np.array([0.27, 0.22]), aero)
    data = wire.encode_truth(sample).data
    assert data[9] == 0.27 and data[10] == 0.22 and data[11] == aero[0] and data[22] == aero[11]
    assert data[23] == 0.0
    with pytest.raises(wire.OutOfRangeError):
        wire.encode_truth(TruthSample(1, np.zeros(9), np.zeros(2), aero, np.zeros(35)))
    bad_count = wire.encode_truth(sample)
    bad_count.data[wire.TRUTH_N_EXTRA] = math.nan
    with pytest.raises(wire.OutOfRangeError):
        wire.decode_truth(through_bytes(bad_count))
    other = mavlink.MAVLink_debug_float_array_message(1, b"twin", 1, [0.0] * 58)
    with pytest.raises(wire.WrongMessageError):
        wire.decode_truth(other)


# ---------------------------------------------------------------------------------------------
# faults and acks
# ---------------------------------------------------------------------------------------------


def _severity_in_range(spec: wire.FaultSpec):
    if spec.severity_unit == "ignored":
        return st.just(0.0)
    lo = max(spec.severity_min, -1e4)
    hi = min(spec.severity_max, 1e4)
    if spec.integer:
        return st.integers(math.ceil(lo), math.floor(hi)).map(float)
    return st.floats(lo, hi, exclude_min=not spec.min_inclusive, allow_nan=False, width=32)


@settings(max_examples=400)
@given(st.sampled_from(sorted(wire.FAULT_TABLE)).flatmap(
    lambda key: st.tuples(st.just(key), _severity_in_range(wire.FAULT_TABLE[key]))))
def test_fault_command_round_trip_for_every_table_entry(key_and_severity):
    (unit, instance, kind), severity_si = key_and_severity
    spec = wire.FAULT_TABLE[(unit, instance, kind)]
    command = wire.FaultCommand(unit, kind, instance, spec.severity_to_internal(severity_si))
    msg = through_bytes(wire.encode_fault_command(command), sender=wire.GROUND)
    assert msg.command == 420 and msg.target_system == 1 and msg.target_component == 27
    assert (msg.param1, msg.param2, msg.param3) == (unit, kind, instance)
    assert msg.param4 == pytest.approx(severity_si, rel=RTOL, abs=1e-30)
    assert (msg.param5, msg.param6, msg.param7) == (0.0, 0.0, 0.0)
    got = wire.decode_fault_command(msg)
    assert (got.unit, got.type, got.instance) == (unit, kind, instance)
    assert got.severity == pytest.approx(command.severity, rel=RTOL, abs=1e-30)
    assert wire.fault_spec(got) is spec


def test_fault_mapping_of_the_paper():
    damage = wire.encode_fault_command(wire.airframe_damage(0.6))
    assert (damage.param1, damage.param2, damage.param3) == (
        mavlink.FAILURE_UNIT_SYSTEM_SERVO, mavlink.FAILURE_TYPE_WRONG, 0)
    assert damage.param4 == pytest.approx(0.6)
    loe = wire.encode_fault_command(wire.elevator_loss_of_effectiveness(0.6))
    assert (loe.param1, loe.param2) == (mavlink.FAILURE_UNIT_SYSTEM_SERVO,
                                        mavlink.FAILURE_TYPE_SLOW)
    clear = wire.encode_fault_command(wire.clear_faults())
    assert (clear.param1, clear.param2) == (mavlink.FAILURE_UNIT_SYSTEM_SERVO,
                                            mavlink.FAILURE_TYPE_OK)
    assert wire.fault_name(wire.airframe_damage(0.6)) == "SYSTEM_SERVO/WRONG#0 0.6"


def test_fault_encoder_checks_the_value_float32_will_carry():
    with pytest.raises(wire.OutOfRangeError):  # 5e-324 > 0, but float32 carries 0
        wire.encode_fault_command(wire.airframe_damage(5e-324))


def test_fault_mapping_onto_the_plant_vocabulary():
    assert wire.plant_fault_actions(wire.airframe_damage(0.6)) == [("airframe", "damage", 0.6)]
    assert wire.plant_fault_actions(wire.elevator_loss_of_effectiveness(0.5)) == [
        ("elevator", "loss_of_effectiveness", 0.5)]
    assert wire.plant_fault_actions(wire.clear_faults()) == [
        ("airframe", "ok", 0.0), ("elevator", "ok", 0.0)]
    nav_bias = wire.decode_fault_command(_inject(mavlink.FAILURE_UNIT_SENSOR_GPS, 4, 0, 30.48))
    ((unit, kind, severity),) = wire.plant_fault_actions(nav_bias)
    assert (unit, kind) == ("navigation", "wrong") and severity == pytest.approx(100.0)  # ft


def test_every_mapped_fault_is_one_the_plant_implements():
    faults = pytest.importorskip("hil.faults")
    for spec in wire.FAULT_TABLE.values():
        for pair in spec.plant_actions:
            assert pair in faults.SUPPORTED, (wire.fault_name(wire.FaultCommand(
                spec.unit, spec.type)), pair)


def test_fault_severity_is_converted_at_the_boundary():
    accel = wire.FaultCommand(mavlink.FAILURE_UNIT_SENSOR_ACCEL, mavlink.FAILURE_TYPE_WRONG, 0,
                              1.0)  # 1 ft/s² bias
    assert wire.encode_fault_command(accel).param4 == pytest.approx(0.3048)
    baro = wire.FaultCommand(mavlink.FAILURE_UNIT_SENSOR_BARO, mavlink.FAILURE_TYPE_WRONG, 0,
                             1.0)  # 1 psf bias
    msg = wire.encode_fault_command(baro)
    assert msg.param4 == pytest.approx(units.psf_to_hpa(1.0))
    assert wire.decode_fault_command(through_bytes(msg)).severity == pytest.approx(1.0)


def _inject(p1, p2, p3, p4, command=420):
    return mavlink.MAVLink_command_long_message(1, 25, command, 0, p1, p2, p3, p4, 0, 0, 0)


@pytest.mark.parametrize(
    "params, error",
    [((math.nan, 4, 0, 0.6), wire.NonFiniteError), ((102, math.nan, 0, 0.6), wire.NonFiniteError),
     ((102, 4, math.nan, 0.6), wire.NonFiniteError), ((102, 4, 0, math.nan), wire.NonFiniteError),
     ((102, 4, 0, math.inf), wire.NonFiniteError), ((102.5, 4, 0, 0.6), wire.WireError),
     ((50, 4, 0, 0.6), wire.OutOfRangeError), ((102, 9, 0, 0.6), wire.OutOfRangeError),
     ((102, 4, 300, 0.6), wire.OutOfRangeError), ((102, 5, 0, 1.5), wire.OutOfRangeError),
     ((102, 4, 0, -0.1), wire.OutOfRangeError), ((102, 4, 0, 0.0), wire.OutOfRangeError),
     ((0, 5, 0, 2.5), wire.OutOfRangeError), ((0, 5, 0, 0.0), wire.OutOfRangeError),
     ((4, 7, 0, 1.5), wire.OutOfRangeError)],
)
def test_fault_command_rejects_bad_params(params, error):
    with pytest.raises(error):
        wire.decode_fault_command(through_bytes(_inject(*params), sender=wire.GROUND))


def test_fault_command_unsupported_and_wrong_command():
    mag = wire.decode_fault_command(_inject(mavlink.FAILURE_UNIT_SENSOR_MAG, 1, 0, 0))
    assert wire.fault_spec(mag) is None  # valid, but not in the contract → UNSUPPORTED
    other_instance = wire.decode_fault_command(_inject(102, 4, 3, 0.6))
    assert wire.fault_spec(other_instance) is None
    for unit, kind in ((mavlink.FAILURE_UNIT_SENSOR_AIRSPEED, 1),
                       (mavlink.FAILURE_UNIT_SYSTEM_MOTOR, 1), (102, 1)):
        command = wire.decode_fault_command(_inject(unit, kind, 0, 0))
        assert wire.fault_spec(command) is None
        with pytest.raises(wire.WireError):
            wire.plant_fault_actions(command)
    with pytest.raises(wire.WrongMessageError):
        wire.decode_fault_command(_inject(102, 4, 0, 0.6, command=400))


def test_command_ack_round_trip():
    msg = through_bytes(wire.encode_command_ack(420, mavlink.MAV_RESULT_UNSUPPORTED, 255, 190))
    assert wire.decode_command_ack(msg) == (420, 3)
    assert (msg.target_system, msg.target_component) == (255, 190)


# ---------------------------------------------------------------------------------------------
# heartbeat, counters, text
# ---------------------------------------------------------------------------------------------


def test_heartbeat():
    msg = through_bytes(wire.encode_heartbeat(wire.GROUND), sender=wire.GROUND)
    assert msg.type == mavlink.MAV_TYPE_GCS and msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID
    assert msg.get_srcSystem() == 255 and msg.get_srcComponent() == 190
    assert through_bytes(wire.encode_heartbeat(wire.ONBOARD)).type == mavlink.MAV_TYPE_FIXED_WING


def test_named_values_and_counter_names():
    for name in wire.PLANT_COUNTERS:
        assert 1 <= len(name) <= 10 and name.isascii()
        assert wire.decode_named_value(through_bytes(wire.encode_named_int(name, 12, 5))) == (
            name, 12)
    name, value = wire.decode_named_value(through_bytes(wire.encode_named_float("cl_alpha", 4.5)))
    assert (name, value) == ("cl_alpha", 4.5)
    with pytest.raises(wire.WireError):
        wire.encode_named_int("eleven_char", 1)
    with pytest.raises(wire.OutOfRangeError):
        wire.encode_named_int("big", 2**31)


def test_statustext_single_and_chunked():
    (one,) = wire.encode_statustext("fault injected")
    assert through_bytes(one).text == "fault injected" and one.id == 0
    long_text = "x" * 120
    with pytest.raises(wire.WireError):
        wire.encode_statustext(long_text)
    chunks = wire.encode_statustext(long_text, mavlink.MAV_SEVERITY_WARNING, text_id=7)
    assert [c.chunk_seq for c in chunks] == [0, 1, 2] and {c.id for c in chunks} == {7}
    assert "".join(through_bytes(c).text for c in chunks) == long_text
    # a multiple of 50 bytes: an empty chunk ends it (a chunk with a null is the last one)
    chunks = wire.encode_statustext("y" * 100, text_id=8)
    assert [c.chunk_seq for c in chunks] == [0, 1, 2] and through_bytes(chunks[2]).text == ""


def test_the_ground_puts_a_chunked_statustext_back_together():
    from ground.status import StationStatus, StatusTextAssembler

    text = ("invalid parameters: MAV_CMD_INJECT_FAILURE unit (param1) 99 is not one of "
            "the failure units the plant knows")
    def received(messages):
        return [through_bytes(m, sender=wire.PLANT_COMMAND) for m in messages]

    chunks = received(wire.encode_statustext(text, text_id=3))
    assert len(chunks) == 3
    status = StationStatus()
    for chunk in chunks:
        status.on_received("command", chunk, now_s=1.0)
    assert status.plant_text == text  # before: only the last chunk, "the plant knows"
    assembler = StatusTextAssembler()  # a chunk lost: the gap is shown, the rest kept
    assert assembler.add(chunks[0]) is None
    assert assembler.add(chunks[2]) == text[:50] + "…" + text[100:]
    for n in (50, 100):  # exactly 50 × k bytes: the empty last chunk ends it
        whole = "z" * n
        parts = received(wire.encode_statustext(whole, text_id=4))
        assert [assembler.add(p) for p in parts][-1] == whole
    for text_id in range(1, 20):  # never finished: the oldest is given out, memory bounded
        assembler.add(received(wire.encode_statustext("w" * 60, text_id=text_id)[:1])[0])
    assert len(assembler._parts) <= StatusTextAssembler.PENDING


def test_onboard_telemetry_round_trip_through_bytes():
    from hil.measurements import OnboardTelemetry
    from hil.parameters import nominal

    rng = np.random.default_rng(1)
    t = OnboardTelemetry(
        t_us=12_345_678, estimate=np.array([85_000.0, 7702.08, 0.03, 0.031, 0.001, 0.01, 0.001]),
        estimate_sigma=np.array([3.0, 0.3, 1e-4, 1e-4, 2e-4, 1e-3, 1e-4]),
        estimate_flags=(1 << 18) | 5, twin=nominal().aero.as_array() * 0.6,
        twin_sigma=rng.uniform(0, 0.1, 12), informative=7, change_detected=True,
        solve_ms=1.25, iterations=1, status=3)
    back = wire.decode_onboard(through_bytes(wire.encode_onboard(t), sender=wire.ONBOARD))
    assert back.t_us == t.t_us and back.estimate_flags == t.estimate_flags
    np.testing.assert_allclose(back.estimate, t.estimate, rtol=1e-6)
    np.testing.assert_allclose(back.twin, t.twin, rtol=1e-6)
    assert back.informative == 7 and back.change_detected and back.status == 3
    names = [m.name for m in wire.encode_onboard_named_values(t)]
    assert all(len(n) <= 10 for n in names) and len(set(names)) == len(names) == 14


# ---------------------------------------------------------------------------------------------
# the per-frame codec: fast forms against the reference (clear) forms
# ---------------------------------------------------------------------------------------------


def exact(value):
    """A comparable, bit-exact picture of a codec result: floats by their bytes (so -0.0 and
    NaN payloads count), arrays by dtype, shape and bytes, messages by all their fields."""
    import dataclasses

    if isinstance(value, BaseException):
        return ("raised", type(value).__name__, str(value))
    if isinstance(value, np.ndarray):
        return ("array", value.dtype.str, value.shape, value.tobytes())
    if isinstance(value, np.generic):
        return ("numpy", type(value).__name__, np.asarray(value).tobytes())
    if isinstance(value, float):
        return ("float", struct.pack("<d", value))
    if isinstance(value, bool | int | str | bytes | bytearray | type(None)):
        return (type(value).__name__, value)
    if dataclasses.is_dataclass(value):
        return (type(value).__name__,
                tuple(exact(getattr(value, f.name)) for f in dataclasses.fields(value)))
    if isinstance(value, list | tuple):
        return (type(value).__name__, tuple(exact(v) for v in value))
    if isinstance(value, mavlink.MAVLink_message):
        state = {k: v for k, v in vars(value).items() if k != "_header"}
        return ("message", value.get_type(), exact(sorted(state.items())),
                exact(sorted(vars(value.get_header()).items())))
    raise TypeError(f"exact: {type(value)}")


def outcome(function, *args):
    try:
        return exact(function(*args))
    except Exception as error:  # the fast and the reference form must raise alike
        return exact(error)


def assert_same(fast, reference, *args):
    assert outcome(fast, *args) == outcome(reference, *args)


any_float = st.one_of(finite(-1e4, 1e4), st.floats(), st.floats(width=32),
                      st.sampled_from([0.0, -0.0, math.nan, math.inf, -math.inf, 3.5e38]))
def _float32_array(values) -> np.ndarray:
    with np.errstate(over="ignore"):  # beyond the float32 range: inf, as a sender would
        return np.array(values, dtype=np.float32)


odd_vectors = st.one_of(
    st.tuples(any_float, any_float, any_float).map(np.array),
    st.tuples(any_float, any_float, any_float).map(list),
    st.tuples(any_float, any_float, any_float).map(_float32_array),
    st.just(np.zeros(4)),
)
odd_times = st.one_of(times_us, st.sampled_from([-1, 2**64, 2**64 - 1]), st.just(np.int64(7)))


@st.composite
def odd_frames(draw):
    """Sensor frames near and beyond the envelope: NaN/inf/huge values, odd types, times."""
    t_us = draw(odd_times)

    def sample_time():
        return t_us if draw(st.integers(0, 9)) else draw(odd_times)

    imu = draw(st.one_of(st.none(), st.builds(ImuSample, st.builds(sample_time), odd_vectors,
                                              odd_vectors), imu_samples.map(
        lambda s: stamped(s, t_us))))
    air = draw(st.one_of(st.none(), st.builds(
        AirDataSample, st.builds(sample_time), any_float, any_float, any_float, any_float),
        air_samples.map(lambda s: stamped(s, t_us))))
    nav = draw(st.one_of(st.none(), st.builds(
        NavSample, st.builds(sample_time), odd_vectors, odd_vectors, any_float, odd_vectors),
        nav_samples.map(lambda s: stamped(s, t_us))))
    actuators = draw(st.one_of(st.none(), actuator_samples.map(lambda s: stamped(s, t_us))))
    return SensorFrame(t_us, imu, air, nav, actuators)


@settings(max_examples=200, deadline=None)
@given(odd_frames())
def test_fast_sensor_frame_encoder_gives_the_reference_messages_or_error(frame):
    assert_same(wire.encode_sensor_frame, wire.REFERENCE.encode_sensor_frame, frame)
    assert_same(wire.encode_hil_sensor, wire.encode_hil_sensor_reference,
                frame.t_us, frame.imu, frame.air)
    if frame.nav is not None:
        assert_same(wire.encode_odometry, wire.encode_odometry_reference, frame.nav)


@settings(max_examples=150, deadline=None)
@given(odd_frames(), st.booleans())
def test_fast_sensor_frame_decoder_gives_the_reference_frame_or_error(frame, through_codec):
    try:
        messages = wire.REFERENCE.encode_sensor_frame(frame)
    except wire.WireError:
        return
    if through_codec:  # float32 values, as they arrive
        packets = b"".join(link.MavCodec(wire.PLANT).pack(m) for m in messages)
        messages = link.MavCodec(wire.ONBOARD).unpack(packets)
    assert_same(wire.decode_sensor_frame, wire.REFERENCE.decode_sensor_frame, messages)


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_fast_message_decoders_give_the_reference_result_or_error(data):
    """Messages as a damaged or foreign sender could make them: any value in any field."""
    floats = st.lists(any_float, min_size=40, max_size=40).map(iter)
    values = data.draw(floats)
    sensor = mavlink.MAVLink_hil_sensor_message(
        data.draw(odd_times), *[next(values) for _ in range(13)],
        data.draw(st.integers(0, 2**13 - 1)), 0)
    assert_same(wire.decode_hil_sensor, wire.decode_hil_sensor_reference, sensor)
    odometry = mavlink.MAVLink_odometry_message(
        data.draw(times_us), data.draw(st.sampled_from([wire.NAV_FRAME, 0, 8])),
        data.draw(st.sampled_from([wire.NAV_VELOCITY_FRAME, 12])),
        *[next(values) for _ in range(3)], [next(values) for _ in range(4)],
        *[next(values) for _ in range(6)], [0.0] * 21, [0.0] * 21)
    assert_same(wire.decode_odometry, wire.decode_odometry_reference, odometry)
    actuator = [data.draw(st.one_of(any_float, st.sampled_from([0.0, 1.0, 3.0, 2.0**24])))
                for _ in range(5)] + [0.0] * 27
    status = mavlink.MAVLink_actuator_output_status_message(
        data.draw(times_us), data.draw(st.sampled_from([wire.ACTUATOR_ACTIVE, 0b111, 2**32 - 1])),
        actuator)
    assert_same(wire.decode_actuator_status, wire.decode_actuator_status_reference, status)
    controls = [data.draw(st.one_of(finite(-1.0, 1.0), any_float)) for _ in range(16)]
    command = mavlink.MAVLink_hil_actuator_controls_message(
        data.draw(times_us), controls, 0, data.draw(st.sampled_from([0, wire.LOCKSTEP_FLAG])))
    assert_same(wire.decode_actuator_command, wire.decode_actuator_command_reference, command)
    for msg in (sensor, odometry, status, command):  # a message of another type
        for fast in (wire.decode_hil_sensor, wire.decode_odometry,
                     wire.decode_actuator_status, wire.decode_actuator_command):
            assert_same(fast, fast.reference, msg)


@settings(max_examples=150, deadline=None)
@given(odd_times, any_float, any_float, st.booleans())
def test_fast_actuator_command_encoder_gives_the_reference_message_or_error(
        t_us, phi, elevator, lockstep):
    for phi_value, elevator_value in ((phi, elevator), (phi % 1.2, elevator % 0.5),
                                      (1.2, wire.ELEVATOR_FULL_SCALE), (0.0, -0.0)):
        command = ActuatorCommand(t_us, phi_value, elevator_value, lockstep)
        assert_same(wire.encode_actuator_command, wire.REFERENCE.encode_actuator_command,
                    command)
        try:
            msg = wire.REFERENCE.encode_actuator_command(command)
        except wire.WireError:
            continue
        assert_same(wire.decode_actuator_command, wire.REFERENCE.decode_actuator_command, msg)


def test_fast_forms_agree_on_recorded_flight_frames():
    """Frames of a real flight (the plant, trim-hold control) through both forms."""
    import dataclasses as dc

    from hfv.responder import TrimHoldController
    from hil.plant import Plant
    from hil.scenario import load_scenario

    scenario = dc.replace(load_scenario("paper"), duration_s=0.4)
    plant = Plant(scenario)
    controller = TrimHoldController(scenario)
    codec_plant, codec_fc = link.MavCodec(wire.PLANT), link.MavCodec(wire.ONBOARD)
    while not plant.finished:
        frame = plant.sense()
        command = controller.command(frame)
        # the fast forms take the frame themselves (no silent fallback to the slow form)
        assert wire.encode_hil_sensor.__wrapped__(frame.t_us, frame.imu, frame.air) is not None
        assert frame.nav is None or wire.encode_odometry.__wrapped__(frame.nav) is not None
        assert wire.encode_actuator_command.__wrapped__(command) is not None
        messages = wire.encode_sensor_frame(frame)
        assert exact(messages) == exact(wire.REFERENCE.encode_sensor_frame(frame))
        received = codec_fc.unpack(b"".join(codec_plant.pack(m) for m in messages))
        assert exact(wire.decode_sensor_frame(received)) == exact(
            wire.REFERENCE.decode_sensor_frame(received))
        for msg in received:
            fast = {"HIL_SENSOR": wire.decode_hil_sensor, "ODOMETRY": wire.decode_odometry,
                    "ACTUATOR_OUTPUT_STATUS": wire.decode_actuator_status}[msg.get_type()]
            assert fast.__wrapped__(msg) is not None
        answer = wire.encode_actuator_command(command)
        assert exact(answer) == exact(wire.REFERENCE.encode_actuator_command(command))
        (back,) = codec_plant.unpack(codec_fc.pack(answer))
        assert wire.decode_actuator_command.__wrapped__(back) is not None
        assert exact(wire.decode_actuator_command(back)) == exact(
            wire.REFERENCE.decode_actuator_command(back))
        plant.step(command)
