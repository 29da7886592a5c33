"""onboard/gcs.py: the flight computer as a MAVLink vehicle, message by message (no sockets).

Every number is checked against the estimate it comes from, in the message's SI unit."""

from __future__ import annotations

import math
import struct
import types

import numpy as np
import pytest

from hil import wire
from hil.link import MavCodec
from hil.mission import InitialCondition, Mission
from hil.units import ft_to_m
from onboard import gcs
from onboard.estimator import Estimate, EstimateFlag
from onboard.flight_computer import FlightComputer

mavlink = wire.mavlink


def _estimate(t_us=2_000_000, h=85_500.0, V=7750.0, theta=0.031, gamma=0.004, q=0.002,
              hdot=31.0, flags: int = 0) -> Estimate:
    return Estimate(t_us=t_us, h=h, V=V, alpha=theta - gamma, theta=theta, q=q, qdot=0.0,
                    gamma=gamma, hdot=hdot, specific_force_b=np.zeros(3), elevator=0.01,
                    phi=0.2, covariance=np.eye(7) * 1e-6, flags=EstimateFlag(flags))


@pytest.fixture
def vehicle():
    computer = FlightComputer(Mission("paper", 30.0))
    shell = types.SimpleNamespace(telemetry_every=1)
    return computer, shell, gcs.GcsService(computer, shell)


def _flying(computer, service, est=None, now_s=10.0):
    """As the process does: a frame was worked on (counters, estimate), then due()."""
    computer.counters.frames += 1
    computer.estimate = est if est is not None else _estimate()
    return service.due(now_s)


def _by_type(messages) -> dict:
    return {m.get_type(): m for m in messages}


def _round_trip(messages):
    """Packed and parsed again by our codec: every message is valid MAVLink 2."""
    codec, reader = MavCodec(wire.ONBOARD), MavCodec(wire.GROUND)
    return reader.unpack(b"".join(codec.pack(m) for m in messages))


# ----------------------------------------------------------------------------- HEARTBEAT


def test_heartbeat_mode_follows_the_hil_actuator_controls_mode_and_the_controller(vehicle):
    computer, _, service = vehicle
    idle = _by_type(service.due(0.0))["HEARTBEAT"]
    assert idle.base_mode == (mavlink.MAV_MODE_FLAG_HIL_ENABLED
                              | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                              | mavlink.MAV_MODE_FLAG_AUTO_ENABLED)
    assert idle.system_status == mavlink.MAV_STATE_STANDBY
    assert idle.custom_mode == gcs.CUSTOM_MODES["dt-mpsp"] == 102
    assert (idle.type, idle.autopilot) == (mavlink.MAV_TYPE_FIXED_WING,
                                           mavlink.MAV_AUTOPILOT_GENERIC)
    armed = _by_type(_flying(computer, service, now_s=1.0))["HEARTBEAT"]
    # the HIL_ACTUATOR_CONTROLS mode (SAFETY_ARMED | HIL_ENABLED) is inside base_mode
    assert armed.base_mode & wire.CONTROL_MODE == wire.CONTROL_MODE
    assert armed.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert armed.system_status == mavlink.MAV_STATE_ACTIVE
    # pymavlink (and so MAVProxy) names the mode from it, not as an ArduPlane mode
    from pymavlink import mavutil
    assert mavutil.mode_string_v10(armed) == "Mode(102)"


def test_each_controller_has_its_own_custom_mode():
    assert len(set(gcs.CUSTOM_MODES.values())) == len(gcs.CUSTOM_MODES)
    assert min(gcs.CUSTOM_MODES.values()) > 25  # above every ArduPlane mode number


def test_system_status_goes_critical_then_emergency_when_the_vehicle_is_lost(vehicle):
    computer, _, service = vehicle
    _flying(computer, service, now_s=100.0)
    assert service.system_status() == mavlink.MAV_STATE_ACTIVE
    service.due(100.0 + gcs.NO_FRAME_CRITICAL_S + 0.1)  # no new frame
    assert service.system_status() == mavlink.MAV_STATE_CRITICAL
    service.due(100.0 + gcs.NO_FRAME_EMERGENCY_S + 0.1)
    assert service.system_status() == mavlink.MAV_STATE_EMERGENCY
    _flying(computer, service, now_s=200.0)  # frames again
    assert service.system_status() == mavlink.MAV_STATE_ACTIVE
    _flying(computer, service, _estimate(flags=EstimateFlag.STREAM_STALE_NAV), now_s=201.0)
    assert service.system_status() == mavlink.MAV_STATE_CRITICAL  # holding: not trusted
    _flying(computer, service, _estimate(h=-50.0), now_s=202.0)  # below the ground
    assert service.system_status() == mavlink.MAV_STATE_EMERGENCY
    _flying(computer, service, _estimate(V=math.nan), now_s=203.0)  # diverged
    assert service.system_status() == mavlink.MAV_STATE_EMERGENCY


# ----------------------------------------------------------------------------- streams


def test_streams_carry_the_estimate_in_si_units(vehicle):
    computer, _, service = vehicle
    est = _estimate()
    out = _by_type(_round_trip(_flying(computer, service, est)))
    assert {"HEARTBEAT", "SYS_STATUS", "ATTITUDE", "GLOBAL_POSITION_INT", "VFR_HUD"} <= set(out)
    att = out["ATTITUDE"]
    assert att.pitch == pytest.approx(est.theta, abs=1e-7)  # rad
    assert att.pitchspeed == pytest.approx(est.q, abs=1e-7)
    assert (att.roll, att.yaw, att.rollspeed, att.yawspeed) == (0.0, 0.0, 0.0, 0.0)
    assert att.time_boot_ms == est.t_us // 1000  # simulation time
    hud = out["VFR_HUD"]
    assert hud.alt == pytest.approx(ft_to_m(est.h), rel=1e-6)  # m
    assert hud.airspeed == pytest.approx(ft_to_m(est.V), rel=1e-6)  # m/s
    assert hud.groundspeed == pytest.approx(ft_to_m(est.V * math.cos(est.gamma)), rel=1e-6)
    assert hud.climb == pytest.approx(ft_to_m(est.hdot), rel=1e-6)
    trim_phi = computer.command[0]
    assert hud.throttle == round(100 * trim_phi / wire.PHI_FULL_SCALE)
    pos = out["GLOBAL_POSITION_INT"]
    assert pos.alt == pos.relative_alt == round(ft_to_m(est.h) * 1000)  # mm
    start = computer.mission.initial
    assert (pos.lat, pos.lon) == (round(start.latitude_deg * 1e7), round(start.longitude_deg * 1e7))
    assert pos.vx == 32767  # 2362 m/s does not fit int16 cm/s: saturated (VFR_HUD has it)
    assert pos.vz == round(-100 * ft_to_m(est.hdot))  # cm/s, down
    assert pos.hdg == 0
    sys_status = out["SYS_STATUS"]
    assert sys_status.onboard_control_sensors_health == (
        sys_status.onboard_control_sensors_present | mavlink.MAV_SYS_STATUS_GEOFENCE)


def test_sys_status_marks_a_stale_sensor_unhealthy(vehicle):
    computer, _, service = vehicle
    _flying(computer, service, _estimate(flags=EstimateFlag.STREAM_STALE_NAV))
    status = service.sys_status()
    assert not status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_GPS
    assert status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO


def test_streams_are_at_ground_station_rates_in_wall_clock_time(vehicle):
    computer, _, service = vehicle
    counts: dict[str, int] = {}
    for k in range(2500):  # 10 s of wall clock polled at 250 Hz
        computer.counters.frames += 1
        computer.estimate = _estimate(t_us=k * 4000)
        for m in service.due(k * 0.004):
            counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    assert counts["HEARTBEAT"] == counts["SYS_STATUS"] == 10
    assert counts["ATTITUDE"] == counts["VFR_HUD"] == counts["GLOBAL_POSITION_INT"] == 40


def test_position_is_dead_reckoned_along_the_heading_from_the_mission_start():
    start = InitialCondition(latitude_deg=10.0, longitude_deg=20.0, heading_deg=90.0)
    computer = FlightComputer(Mission("east", 30.0, start))
    service = gcs.GcsService(computer, types.SimpleNamespace(telemetry_every=1))
    V, gamma = 7700.0, 0.0
    for k in range(11):  # 10 s of simulation time seen at 1 s steps
        computer.counters.frames += 1
        computer.estimate = _estimate(t_us=k * 1_000_000, V=V, gamma=gamma)
        service.due(float(k))
    pos = service.global_position_int()
    distance = ft_to_m(V) * 10.0  # m
    lat, lon = gcs.destination(10.0, 20.0, math.pi / 2, distance)
    assert (pos.lat, pos.lon) == (round(lat * 1e7), round(lon * 1e7))
    # east along the equator-ish parallel: Δλ ≈ d / (R cos φ)
    assert lon - 20.0 == pytest.approx(math.degrees(distance / (gcs.EARTH_RADIUS_M
                                                                * math.cos(math.radians(10)))),
                                       rel=1e-3)
    assert pos.hdg == 9000 and service.attitude().yaw == pytest.approx(math.pi / 2)
    assert pos.vy == 32767 and abs(pos.vx) <= 1


def test_destination_is_the_spherical_formula():
    lat, lon = gcs.destination(0.0, 0.0, 0.0, gcs.EARTH_RADIUS_M * math.radians(1.0))
    assert (lat, lon) == (pytest.approx(1.0), pytest.approx(0.0, abs=1e-12))


# ----------------------------------------------------------------------------- parameters


def _param_request_list():
    return mavlink.MAVLink_param_request_list_message(1, 1)


def test_param_request_list_answers_every_setting_with_count_and_index(vehicle):
    computer, _, service = vehicle
    out = _round_trip(service.handle(_param_request_list()))
    assert [m.get_type() for m in out] == ["PARAM_VALUE"] * len(service.parameters)
    assert [m.param_index for m in out] == list(range(len(out)))
    assert {m.param_count for m in out} == {len(out)}
    values = {m.param_id: m.param_value for m in out}
    cfg = computer.config
    assert values["FC_CONTROLLER"] == 1  # dt-mpsp
    assert values["TWIN_MEMORY"] == pytest.approx(cfg.twin.memory)
    assert values["EXC_AMP_DEG"] == cfg.excitation.amplitude_deg == 0.0
    assert values["TELEM_EVERY"] == 1 and values["GCS_RATE_HZ"] == gcs.DEFAULT_STREAM_HZ
    assert values["FC_CTRL_PER_US"] == cfg.control_period_us
    assert values["START_LAT_DEG"] == pytest.approx(computer.mission.initial.latitude_deg)
    assert all(len(name) <= 16 for name in values)


def test_param_request_read_by_name_and_by_index(vehicle):
    _, _, service = vehicle
    by_name = service.handle(mavlink.MAVLink_param_request_read_message(1, 1, b"TWIN_MEMORY", -1))
    index = by_name[0].param_index
    by_index = service.handle(mavlink.MAVLink_param_request_read_message(1, 1, b"", index))
    assert by_name[0].param_id == by_index[0].param_id == "TWIN_MEMORY"
    unknown = service.handle(mavlink.MAVLink_param_request_read_message(1, 1, b"NOPE", -1))
    assert [m.get_type() for m in unknown] == ["STATUSTEXT"]


def _param_set(name: str, value: float):
    return mavlink.MAVLink_param_set_message(1, 1, name.encode(), value,
                                             mavlink.MAV_PARAM_TYPE_REAL32)


def test_param_set_is_honoured_where_safe_in_flight(vehicle):
    computer, shell, service = vehicle
    out = service.handle(_param_set("EXC_AMP_DEG", 0.25))
    assert [m.get_type() for m in out] == ["PARAM_VALUE"] and out[0].param_value == 0.25
    assert computer.config.excitation.amplitude_deg == 0.25  # flown from the next update
    assert service.handle(_param_set("TELEM_EVERY", 5))[0].param_value == 5
    assert shell.telemetry_every == 5
    service.handle(_param_set("GCS_RATE_HZ", 2.0))
    assert service.stream_hz == 2.0


@pytest.mark.parametrize("name, value, why", [
    ("FC_CONTROLLER", 0.0, "cannot change in flight"),
    ("TWIN_MEMORY", 0.5, "fixed for the flight"),
    ("EXC_AMP_DEG", 5.0, "outside"),
    ("EXC_AMP_DEG", math.nan, "outside"),
    ("TELEM_EVERY", 2.5, "whole number"),
    ("NO_SUCH", 1.0, "no such parameter"),
])
def test_param_set_is_refused_with_the_unchanged_value_and_a_reason(vehicle, name, value, why):
    computer, _, service = vehicle
    before = computer.config
    out = service.handle(_param_set(name, value))
    texts = "".join(m.text for m in out if m.get_type() == "STATUSTEXT")
    assert why in texts and "refused" in texts
    values = [m for m in out if m.get_type() == "PARAM_VALUE"]
    if name != "NO_SUCH":
        assert len(values) == 1 and values[0].param_id == name
        assert values[0].param_value == service.parameters[values[0].param_index].get()
    assert computer.config is before
    assert service.counters.param_refused == 1


def test_messages_for_another_component_are_not_answered(vehicle):
    _, _, service = vehicle
    assert service.handle(mavlink.MAVLink_param_request_list_message(1, 25)) == []
    assert service.counters.not_for_us == 1
    assert service.handle(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)) == []


# ----------------------------------------------------------------------------- commands


def _command(command: int, param1: float = 0.0):
    return mavlink.MAVLink_command_long_message(1, 1, command, 0, param1, 0, 0, 0, 0, 0, 0)


def test_request_message_autopilot_version_is_accepted_and_sent(vehicle):
    _, _, service = vehicle
    out = _round_trip(service.handle(_command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                                              mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)))
    assert [m.get_type() for m in out] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    assert out[0].result == mavlink.MAV_RESULT_ACCEPTED
    assert out[0].command == mavlink.MAV_CMD_REQUEST_MESSAGE
    assert out[1].capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2


@pytest.mark.parametrize("name", ["HEARTBEAT", "SYS_STATUS", "ATTITUDE", "GLOBAL_POSITION_INT",
                                  "VFR_HUD"])
def test_request_message_of_each_stream(vehicle, name):
    _, _, service = vehicle
    msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
    out = service.handle(_command(mavlink.MAV_CMD_REQUEST_MESSAGE, msg_id))
    assert [m.get_type() for m in out] == ["COMMAND_ACK", name]


def test_request_message_of_an_unknown_message_is_denied(vehicle):
    _, _, service = vehicle
    out = service.handle(_command(mavlink.MAV_CMD_REQUEST_MESSAGE, 9999))
    assert [(m.get_type(), m.result) for m in out] == [("COMMAND_ACK", mavlink.MAV_RESULT_DENIED)]


def test_other_commands_are_unsupported(vehicle):
    _, _, service = vehicle
    for command in (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_DO_SET_MODE,
                    mavlink.MAV_CMD_INJECT_FAILURE):
        (ack,) = service.handle(_command(command))
        assert (ack.command, ack.result) == (command, mavlink.MAV_RESULT_UNSUPPORTED)


def test_command_ack_is_addressed_to_the_sender(vehicle):
    _, _, service = vehicle
    codec, reader = MavCodec(wire.GROUND), MavCodec(wire.ONBOARD)
    (received,) = reader.unpack(codec.pack(_command(mavlink.MAV_CMD_DO_SET_MODE)))
    (ack,) = service.handle(received)
    assert (ack.target_system, ack.target_component) == (wire.GROUND.system_id,
                                                         wire.GROUND.component_id)


# ----------------------------------------------------------------------------- MAVFTP

_HEADER = struct.Struct("<HBBBBBBI")


def _ftp(opcode: int, seq: int = 7, session: int = 3, data: bytes = b""):
    payload = (_HEADER.pack(seq, session, opcode, len(data), 0, 0, 0, 0) + data).ljust(251, b"\0")
    return mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, list(payload))


@pytest.mark.parametrize("opcode, reply, error", [
    (4, gcs.FTP_OP_NAK, gcs.FTP_ERR_FILE_NOT_FOUND),  # OpenFileRO "@PARAM/param.pck"
    (3, gcs.FTP_OP_NAK, gcs.FTP_ERR_FILE_NOT_FOUND),  # ListDirectory
    (5, gcs.FTP_OP_NAK, gcs.FTP_ERR_INVALID_SESSION),  # ReadFile
    (15, gcs.FTP_OP_NAK, gcs.FTP_ERR_INVALID_SESSION),  # BurstReadFile
    (6, gcs.FTP_OP_NAK, gcs.FTP_ERR_UNKNOWN_COMMAND),  # CreateFile
    (200, gcs.FTP_OP_NAK, gcs.FTP_ERR_UNKNOWN_COMMAND),
    (1, gcs.FTP_OP_ACK, None),  # TerminateSession
    (2, gcs.FTP_OP_ACK, None),  # ResetSessions
])
def test_mavftp_requests_get_an_answer_per_the_spec(vehicle, opcode, reply, error):
    _, _, service = vehicle
    (out,) = _round_trip(service.handle(_ftp(opcode, data=b"@PARAM/param.pck")))
    assert out.get_type() == "FILE_TRANSFER_PROTOCOL"
    seq, session, got, size, req_opcode, _, _, _ = _HEADER.unpack_from(bytes(out.payload))
    assert (seq, session, got, req_opcode) == (8, 3, reply, opcode)
    if error is None:
        assert size == 0
    else:
        assert size == 1 and out.payload[_HEADER.size] == error


# ----------------------------------------------------------------------------- text


def test_statustext_longer_than_50_bytes_is_chunked_with_one_id_per_text(vehicle):
    _, _, service = vehicle
    text = "invalid parameters: MAV_CMD_INJECT_FAILURE unit (param1) 7.5 is not an integer"
    first = service.statustext(text)
    second = service.statustext("short")
    assert len(first) == 2 and {m.id for m in first} == {1}
    assert [m.chunk_seq for m in first] == [0, 1]
    assert "".join(m.text for m in _round_trip(first)) == text
    assert len(second) == 1


# ----------------------------------------------------------------------------- start point


def test_the_start_point_comes_from_the_scenario_with_a_default():
    from hil.scenario import ScenarioError, parse_scenario

    default = Mission.of(parse_scenario({"seed": 1, "duration_s": 5})).initial
    assert (default.latitude_deg, default.longitude_deg, default.heading_deg) == (
        34.9054, -117.8839, 0.0)
    given = parse_scenario({"seed": 1, "duration_s": 5, "initial": {
        "latitude_deg": -31.2, "longitude_deg": 136.8, "heading_deg": 270.0}})
    mission = Mission.from_dict(Mission.of(given).to_dict())  # as the flight computer gets it
    assert (mission.initial.latitude_deg, mission.initial.longitude_deg,
            mission.initial.heading_deg) == (-31.2, 136.8, 270.0)
    with pytest.raises(ScenarioError, match="latitude_deg"):
        parse_scenario({"seed": 1, "duration_s": 5, "initial": {"latitude_deg": 91.0}})
