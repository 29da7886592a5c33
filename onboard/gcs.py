"""The flight computer as a MAVLink vehicle on its telemetry link (docs/protocol.md §7a).

A stock ground station (MAVProxy, QGroundControl, Mission Planner) expects the vehicle it
hears to answer: a HEARTBEAT whose mode says what the vehicle does, the streams a HUD and a
map draw, the parameter protocol, COMMAND_ACKs and a MAVFTP server that at least says no.
:class:`GcsService` is that vehicle interface, with no socket and no clock: the process
hands it what arrived on the telemetry link (:meth:`GcsService.handle`) and asks it, once per
loop turn, what is due at its wall-clock time ``now_s`` (:meth:`GcsService.due`); both
return the messages to send, in order. It reads the flight computer's estimate and settings
and changes only the settings documented as safe in flight (:func:`flight_computer_parameters`).

What it sends (units SI, as the MAVLink message definitions say; converted here from the
internal US units with the exact factors of :mod:`hil.units`):

* HEARTBEAT, 1 Hz: ``MAV_TYPE_FIXED_WING``, ``MAV_AUTOPILOT_GENERIC``; ``base_mode`` =
  ``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_AUTO_ENABLED | MAV_MODE_FLAG_HIL_ENABLED``
  and, from the first sensor frame on (when the flight computer starts answering the plant
  with HIL_ACTUATOR_CONTROLS, whose ``mode`` is ``SAFETY_ARMED | HIL_ENABLED``),
  ``MAV_MODE_FLAG_SAFETY_ARMED``; ``custom_mode`` = :data:`CUSTOM_MODES` of the controller;
  ``system_status`` from :meth:`GcsService.system_status`.
* SYS_STATUS 1 Hz; ATTITUDE, GLOBAL_POSITION_INT, VFR_HUD at ``GCS_RATE_HZ`` (4 Hz by
  default), all in wall-clock time like the HEARTBEAT: a lockstep flight that runs ten times
  faster than real time still gives a ground station 4 messages a second.
* The model is longitudinal: roll = 0, yaw = the mission's heading ψ₀ (0 by default), and the
  vehicle flies along ψ₀. Its position on the map is dead-reckoned from the mission's start
  latitude/longitude: the ground distance grows by V·cos γ of the estimate over simulation
  time (trapezoid between the estimates seen at successive calls of :meth:`due`), and the
  point at that distance along the great circle of initial course ψ₀ on a sphere of radius
  :data:`EARTH_RADIUS_M` is sent.

Unsigned messages: the telemetry link is not signed (docs/protocol.md §9). Everything this
service does on request is a read (parameters, messages, a MAVFTP NAK) except PARAM_SET of
the parameters marked ``settable``, which only change what is sent to the ground or the
excitation amplitude within a bound that keeps the elevator far inside its limits; every
other PARAM_SET is refused. No command changes the flight.
"""

from __future__ import annotations

import dataclasses
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass

from hil import wire
from hil.units import ft_to_m
from onboard.controllers import CONTROLLER_NAMES
from onboard.estimator import EstimateFlag
from onboard.flight_computer import STATUS_HOLD, UNTRUSTED, FlightComputer

mavlink = wire.mavlink

#: HEARTBEAT ``custom_mode`` per controller. Above every ArduPlane mode number (0…25), so a
#: ground station that maps a fixed-wing's custom_mode through ArduPlane's table (MAVProxy,
#: pymavlink's mode_string_v10) shows ``Mode(102)`` rather than a mode we do not fly.
CUSTOM_MODES = {"nominal-mpsp": 101, "dt-mpsp": 102, "loe-ftc": 103, "oracle-mpsp": 104}
assert set(CUSTOM_MODES) == set(CONTROLLER_NAMES)

#: base_mode before the first frame (not yet flying the plant) and once armed.
BASE_MODE_IDLE = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_AUTO_ENABLED
                  | mavlink.MAV_MODE_FLAG_HIL_ENABLED)
BASE_MODE_ARMED = BASE_MODE_IDLE | wire.CONTROL_MODE  # CONTROL_MODE = SAFETY_ARMED | HIL

#: Mean Earth radius, m (IUGG), for the dead-reckoned position.
EARTH_RADIUS_M = 6_371_008.8
#: Wall-clock seconds without a new sensor frame after which the vehicle is CRITICAL (the
#: plant may be slow) and EMERGENCY (lost: the plant stopped or the link is broken).
NO_FRAME_CRITICAL_S = 0.5
NO_FRAME_EMERGENCY_S = 2.0
#: Highest estimated altitude still in the flight envelope, ft (the twin's envelope tops
#: out near 95 000 ft; beyond this the estimate, or the vehicle, is lost).
LOST_ALTITUDE_FT = 200_000.0

HEARTBEAT_PERIOD_S = 1.0
SYS_STATUS_PERIOD_S = 1.0
DEFAULT_STREAM_HZ = 4.0
STREAM_HZ_RANGE = (0.5, 10.0)
#: Largest excitation amplitude a PARAM_SET may ask for, deg per component (four components:
#: at most 2° on δe, against the ±30° channel and the MPSP closing the loop around it).
MAX_EXCITATION_DEG = 0.5

_INT16_MAX = 32767
_INT32_MAX = 2**31 - 1

#: MAVFTP (https://mavlink.io/en/services/ftp.html): opcodes and NAK error codes used.
FTP_OP_TERMINATE_SESSION, FTP_OP_RESET_SESSIONS = 1, 2
FTP_OP_ACK, FTP_OP_NAK = 128, 129
FTP_ERR_INVALID_SESSION, FTP_ERR_UNKNOWN_COMMAND, FTP_ERR_FILE_NOT_FOUND = 4, 7, 10
#: ListDirectory, OpenFileRO, RemoveFile, RemoveDirectory, TruncateFile, Rename,
#: CalcFileCRC32, ListDirectoryWithTime: they name a path, and there is no file.
FTP_PATH_OPS = frozenset({3, 4, 8, 10, 12, 13, 14, 16})
#: ReadFile, WriteFile, BurstReadFile: they need an open session, and none can be opened.
FTP_SESSION_OPS = frozenset({5, 7, 15})
#: seq, session, opcode, size, req_opcode, burst_complete, padding, offset
_FTP_HEADER = struct.Struct("<HBBBBBBI")


@dataclass(frozen=True)
class Parameter:
    """One flight-computer setting on the parameter protocol. ``get`` returns its value as a
    float; ``set`` (None: read-only in flight) applies a value already checked against
    ``low``/``high``; ``why_fixed`` says why a read-only parameter refuses PARAM_SET."""

    name: str  # ≤ 16 characters
    description: str
    get: Callable[[], float]
    set: Callable[[float], None] | None = None
    integer: bool = False
    low: float = -math.inf
    high: float = math.inf
    why_fixed: str = "fixed for the flight"

    @property
    def param_type(self) -> int:
        # integers travel as their float value (MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT, the
        # ArduPilot/MAVProxy convention), exact below 2**24
        return mavlink.MAV_PARAM_TYPE_INT32 if self.integer else mavlink.MAV_PARAM_TYPE_REAL32


def flight_computer_parameters(computer: FlightComputer, shell, service: GcsService
                               ) -> list[Parameter]:
    """The parameter table (docs/protocol.md §7a). ``shell`` has ``telemetry_every`` (the
    process's argparse namespace); ``service`` owns the stream rate."""
    cfg = lambda: computer.config  # noqa: E731  (read at each call: PARAM_SET replaces it)
    initial = computer.mission.initial

    def set_excitation(value: float) -> None:
        computer.config = dataclasses.replace(
            computer.config, excitation=dataclasses.replace(computer.config.excitation,
                                                            amplitude_deg=float(value)))

    def set_telemetry_every(value: float) -> None:
        shell.telemetry_every = int(value)

    def set_stream_rate(value: float) -> None:
        service.stream_hz = float(value)

    fixed_twin = "the twin's settings are fixed for the flight (its posterior depends on them)"
    return [
        Parameter("FC_CONTROLLER", "controller: 0 nominal-mpsp, 1 dt-mpsp, 2 loe-ftc, "
                  "3 oracle-mpsp", lambda: float(CONTROLLER_NAMES.index(cfg().controller)),
                  integer=True, why_fixed="the controller cannot change in flight"),
        Parameter("FC_CTRL_PER_US", "control period, µs",
                  lambda: float(cfg().control_period_us), integer=True),
        Parameter("FC_FRAME_PER_US", "the plant's frame period, µs",
                  lambda: float(cfg().frame_period_us), integer=True),
        Parameter("FC_LAT_COMP", "plan for the one-frame command latency (0/1)",
                  lambda: float(cfg().compensate_latency), integer=True),
        Parameter("EXC_AMP_DEG", "excitation multisine amplitude per component, deg",
                  lambda: float(cfg().excitation.amplitude_deg), set=set_excitation,
                  low=0.0, high=MAX_EXCITATION_DEG),
        Parameter("TWIN_MEMORY", "twin memory λ across windows", lambda: float(cfg().twin.memory),
                  why_fixed=fixed_twin),
        Parameter("TWIN_WINDOW_S", "twin data window, s", lambda: float(cfg().twin.window_s),
                  why_fixed=fixed_twin),
        Parameter("TWIN_CUSUM_H", "twin change alarm threshold",
                  lambda: float(cfg().twin.cusum_h), why_fixed=fixed_twin),
        Parameter("TWIN_HOLDOFF_S", "twin detector hold-off, s",
                  lambda: float(cfg().twin.holdoff_s), why_fixed=fixed_twin),
        Parameter("TWIN_DELAY_S", "elevator delay of the twin's model, s",
                  lambda: float(cfg().structure.elevator_delay_s), why_fixed=fixed_twin),
        Parameter("TELEM_EVERY", "send the onboard telemetry every N control updates",
                  lambda: float(shell.telemetry_every), set=set_telemetry_every,
                  integer=True, low=1, high=1000),
        Parameter("GCS_RATE_HZ", "ATTITUDE, GLOBAL_POSITION_INT, VFR_HUD rate, Hz (wall clock)",
                  lambda: float(service.stream_hz), set=set_stream_rate,
                  low=STREAM_HZ_RANGE[0], high=STREAM_HZ_RANGE[1]),
        Parameter("START_LAT_DEG", "start latitude, deg (mission)",
                  lambda: float(initial.latitude_deg), why_fixed="set by the mission"),
        Parameter("START_LON_DEG", "start longitude, deg (mission)",
                  lambda: float(initial.longitude_deg), why_fixed="set by the mission"),
        Parameter("START_HDG_DEG", "heading of the flight path, deg (mission)",
                  lambda: float(initial.heading_deg), why_fixed="set by the mission"),
    ]


def destination(lat_deg: float, lon_deg: float, course_rad: float, distance_m: float
                ) -> tuple[float, float]:
    """The point ``distance_m`` from (lat, lon) along the great circle of initial course
    ``course_rad`` on a sphere of radius :data:`EARTH_RADIUS_M`, degrees:
    φ₂ = asin(sin φ₁ cos δ + cos φ₁ sin δ cos ψ), λ₂ = λ₁ + atan2(sin ψ sin δ cos φ₁,
    cos δ − sin φ₁ sin φ₂), δ = d/R."""
    phi1, lam1 = math.radians(lat_deg), math.radians(lon_deg)
    delta = distance_m / EARTH_RADIUS_M
    phi2 = math.asin(math.sin(phi1) * math.cos(delta)
                     + math.cos(phi1) * math.sin(delta) * math.cos(course_rad))
    lam2 = lam1 + math.atan2(math.sin(course_rad) * math.sin(delta) * math.cos(phi1),
                             math.cos(delta) - math.sin(phi1) * math.sin(phi2))
    lon = (math.degrees(lam2) + 540.0) % 360.0 - 180.0
    return math.degrees(phi2), lon


def _int16(value: float) -> int:
    """int16 field, saturated: GLOBAL_POSITION_INT's cm/s velocities cannot carry hypersonic
    speed (327.67 m/s at most); VFR_HUD carries the speed as a float."""
    return _int(value, _INT16_MAX)


def _int(value: float, limit: int = _INT32_MAX) -> int:
    """An integer field: saturated at ±``limit``, 0 for a non-finite value (an integer field
    cannot carry NaN; a diverged estimate shows as EMERGENCY in the HEARTBEAT and as NaN in
    the float fields of ATTITUDE and VFR_HUD). Never raises."""
    if not math.isfinite(value):
        return 0
    return max(-limit, min(limit, round(value)))


@dataclass
class GcsCounters:
    """What arrived on the telemetry link, by kind (the process summary's ``gcs``)."""

    received: int = 0
    not_for_us: int = 0  # addressed to another system/component
    param_requests: int = 0
    param_sets: int = 0
    param_refused: int = 0
    commands: int = 0
    commands_unsupported: int = 0
    ftp_requests: int = 0
    ignored: int = 0  # other message types (a GCS's HEARTBEAT, ...)


class GcsService:
    """The flight computer's MAVLink vehicle interface (module docstring).

    ``computer``: the flight computer (its estimate, counters, config and mission are read;
    ``config`` is replaced by a safe PARAM_SET). ``shell``: the process settings object with
    ``telemetry_every``. ``identity``: our MAVLink ids (system 1, component 1).
    """

    def __init__(self, computer: FlightComputer, shell, identity: wire.Identity = wire.ONBOARD):
        self.computer = computer
        self.identity = identity
        self.stream_hz = DEFAULT_STREAM_HZ
        self.counters = GcsCounters()
        self.parameters = flight_computer_parameters(computer, shell, self)
        self._by_name = {p.name: i for i, p in enumerate(self.parameters)}
        self._next = {"HEARTBEAT": -math.inf, "SYS_STATUS": -math.inf, "STREAMS": -math.inf}
        self._text_id = 0
        self._frames_seen = 0
        self._last_frame_s: float | None = None
        self._now_s = 0.0
        # dead reckoning: ground distance flown, m, at the estimate time _dr_t_us
        self._distance_m = 0.0
        self._dr_t_us: int | None = None
        self._dr_speed_mps = 0.0

    # ------------------------------------------------------------------ state
    def _observe(self, now_s: float) -> None:
        """Track when frames last arrived (wall clock) and advance the dead reckoning."""
        self._now_s = now_s
        frames = self.computer.counters.frames
        if frames != self._frames_seen:
            self._frames_seen = frames
            self._last_frame_s = now_s
        est = self.computer.estimate
        if est is None:
            return
        speed = ft_to_m(est.V * math.cos(est.gamma))  # ground speed, m/s (no wind)
        if self._dr_t_us is not None and est.t_us > self._dr_t_us and math.isfinite(speed):
            dt = (est.t_us - self._dr_t_us) * 1e-6
            self._distance_m += 0.5 * (speed + self._dr_speed_mps) * dt
        if est.t_us != self._dr_t_us and math.isfinite(speed):
            self._dr_t_us, self._dr_speed_mps = est.t_us, speed

    @property
    def armed(self) -> bool:
        """True from the first sensor frame on (the flight computer then commands the plant)."""
        return self._last_frame_s is not None

    def system_status(self) -> int:
        """MAV_STATE: STANDBY before the first frame; EMERGENCY when the vehicle is lost (no
        frame for :data:`NO_FRAME_EMERGENCY_S`, or an estimate outside the envelope: h < 0 or
        above :data:`LOST_ALTITUDE_FT`, V ≤ 0, not finite); CRITICAL when the flight computer
        holds its last command (estimate not trusted) or no frame came for
        :data:`NO_FRAME_CRITICAL_S`; ACTIVE otherwise."""
        if self._last_frame_s is None:
            return mavlink.MAV_STATE_STANDBY
        silent_s = self._now_s - self._last_frame_s
        est = self.computer.estimate
        if silent_s > NO_FRAME_EMERGENCY_S:
            return mavlink.MAV_STATE_EMERGENCY
        if est is not None:
            values = (est.h, est.V, est.theta, est.gamma)
            if not all(math.isfinite(v) for v in values) or not (
                    0.0 <= est.h <= LOST_ALTITUDE_FT and est.V > 0.0):
                return mavlink.MAV_STATE_EMERGENCY
        telemetry = self.computer.telemetry
        holding = (est is None or bool(est.flags & UNTRUSTED)
                   or (telemetry is not None and telemetry.status & STATUS_HOLD))
        if holding or silent_s > NO_FRAME_CRITICAL_S:
            return mavlink.MAV_STATE_CRITICAL
        return mavlink.MAV_STATE_ACTIVE

    # ------------------------------------------------------------------ messages
    def heartbeat(self):
        return mavlink.MAVLink_heartbeat_message(
            self.identity.mav_type, self.identity.autopilot,
            BASE_MODE_ARMED if self.armed else BASE_MODE_IDLE,
            CUSTOM_MODES[self.computer.config.controller], self.system_status(), 3)

    def _time_boot_ms(self) -> int:
        """Simulation time of the estimate, ms (as the NAMED_VALUE_FLOATs of §7)."""
        est = self.computer.estimate
        return 0 if est is None else int(est.t_us // 1000) % 2**32

    def sys_status(self):
        """Sensors present/enabled: gyro, accelerometer, static and pitot pressure, the
        navigation unit (GPS bit), attitude/altitude control, motor outputs; a sensor is
        unhealthy while its stream is stale or its last sample was rejected; GEOFENCE is
        healthy (not present: never breached). load = 0
        (not measured), no battery (voltage UINT16_MAX, current −1, remaining −1)."""
        s = mavlink
        bits = {
            s.MAV_SYS_STATUS_SENSOR_3D_GYRO: EstimateFlag.GYRO_REJECTED
            | EstimateFlag.STREAM_STALE_GYRO,
            s.MAV_SYS_STATUS_SENSOR_3D_ACCEL: EstimateFlag.ACCEL_REJECTED
            | EstimateFlag.STREAM_STALE_ACCEL,
            s.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE: EstimateFlag.AIR_DATA_REJECTED
            | EstimateFlag.STREAM_STALE_AIR_DATA,
            s.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE: EstimateFlag.AIR_DATA_REJECTED
            | EstimateFlag.STREAM_STALE_AIR_DATA,
            s.MAV_SYS_STATUS_SENSOR_GPS: EstimateFlag.NAV_REJECTED | EstimateFlag.STREAM_STALE_NAV,
            s.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION: UNTRUSTED,
            s.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL: UNTRUSTED,
            s.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS: EstimateFlag.ACTUATOR_REJECTED
            | EstimateFlag.STREAM_STALE_ACTUATOR,
        }
        present = sum(bits)
        est = self.computer.estimate
        flags = int(est.flags) if est is not None else -1  # nothing healthy before a frame
        health = sum(bit for bit, bad in bits.items() if not flags & int(bad))
        # no geofence, so never breached: a GCS reads a clear GEOFENCE health bit as a breach
        # (MAVProxy says "fence breach") even when the fence is not present
        health |= mavlink.MAV_SYS_STATUS_GEOFENCE
        return mavlink.MAVLink_sys_status_message(present, present, health, 0, 0xFFFF, -1, -1,
                                                  0, 0, 0, 0, 0, 0)

    @property
    def _heading_rad(self) -> float:
        return math.radians(self.computer.mission.initial.heading_deg)

    def attitude(self):
        """roll 0, pitch θ of the estimate (rad), yaw ψ₀ in (−π, π]; rates 0, Q, 0 (rad/s)."""
        est = self.computer.estimate
        theta, q = (est.theta, est.q) if est is not None else (0.0, 0.0)
        yaw = math.atan2(math.sin(self._heading_rad), math.cos(self._heading_rad))
        return mavlink.MAVLink_attitude_message(self._time_boot_ms(), 0.0, theta, yaw,
                                                0.0, q, 0.0)

    def global_position_int(self):
        """lat/lon degE7 (dead-reckoned), alt and relative_alt = h in mm (the ground is at
        h = 0), vx/vy/vz cm/s NED (saturated at ±327.67 m/s, see :func:`_int16`), hdg cdeg."""
        start = self.computer.mission.initial
        lat, lon = destination(start.latitude_deg, start.longitude_deg, self._heading_rad,
                               self._distance_m)
        est = self.computer.estimate
        h_m = ft_to_m(est.h) if est is not None else ft_to_m(start.altitude_ft)
        ground = ft_to_m(est.V * math.cos(est.gamma)) if est is not None else 0.0
        climb = ft_to_m(est.hdot) if est is not None else 0.0
        psi = self._heading_rad
        return mavlink.MAVLink_global_position_int_message(
            self._time_boot_ms(), _int(lat * 1e7), _int(lon * 1e7), _int(h_m * 1e3),
            _int(h_m * 1e3), _int16(100 * ground * math.cos(psi)),
            _int16(100 * ground * math.sin(psi)), _int16(-100 * climb),
            round(start.heading_deg * 100) % 36000)

    def vfr_hud(self):
        """airspeed V (m/s; no wind: the estimate's airspeed), groundspeed V·cos γ (m/s),
        heading ψ₀ (deg), throttle Φ as its channel, 0…100 % of Φ = 1.2, alt h (m),
        climb ḣ (m/s)."""
        est = self.computer.estimate
        heading = round(self.computer.mission.initial.heading_deg) % 360
        if est is None:  # no estimate yet: the mission's start altitude, nothing else known
            return mavlink.MAVLink_vfr_hud_message(
                0.0, 0.0, heading, 0, ft_to_m(self.computer.mission.initial.altitude_ft), 0.0)
        phi = self.computer.command[0]
        throttle = max(0, _int(100 * phi / wire.PHI_FULL_SCALE, 100))
        return mavlink.MAVLink_vfr_hud_message(
            ft_to_m(est.V), ft_to_m(est.V * math.cos(est.gamma)), heading, throttle,
            ft_to_m(est.h), ft_to_m(est.hdot))

    def autopilot_version(self):
        """Capabilities MAVLINK2 and PARAM_FLOAT (parameter values are their float value)."""
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)
        return mavlink.MAVLink_autopilot_version_message(caps, 0, 0, 0, 0, [0] * 8, [0] * 8,
                                                         [0] * 8, 0, 0, 0)

    def statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> list:
        """STATUSTEXT, in 50-byte chunks sharing an id when longer (wire.encode_statustext)."""
        self._text_id = self._text_id % 0xFFFF + 1
        return wire.encode_statustext(text, severity, self._text_id)

    #: messages MAV_CMD_REQUEST_MESSAGE can ask for: id → builder
    def _requestable(self) -> dict[int, Callable]:
        return {mavlink.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat,
                mavlink.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
                mavlink.MAVLINK_MSG_ID_ATTITUDE: self.attitude,
                mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.global_position_int,
                mavlink.MAVLINK_MSG_ID_VFR_HUD: self.vfr_hud,
                mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.autopilot_version}

    # ------------------------------------------------------------------ streams
    def due(self, now_s: float) -> list:
        """The messages due at wall-clock time ``now_s`` (s, any monotonic origin): HEARTBEAT
        and SYS_STATUS at 1 Hz, ATTITUDE, GLOBAL_POSITION_INT and VFR_HUD at
        :attr:`stream_hz`. The first call sends them all."""
        self._observe(now_s)
        out = []
        if now_s >= self._next["HEARTBEAT"]:
            self._next["HEARTBEAT"] = now_s + HEARTBEAT_PERIOD_S
            out.append(self.heartbeat())
        if now_s >= self._next["SYS_STATUS"]:
            self._next["SYS_STATUS"] = now_s + SYS_STATUS_PERIOD_S
            out.append(self.sys_status())
        if now_s >= self._next["STREAMS"]:
            self._next["STREAMS"] = now_s + 1.0 / self.stream_hz
            out += [self.attitude(), self.global_position_int(), self.vfr_hud()]
        return out

    # ------------------------------------------------------------------ requests
    def _for_us(self, msg) -> bool:
        system = getattr(msg, "target_system", 0)
        component = getattr(msg, "target_component", 0)
        return (system in (0, self.identity.system_id)
                and component in (0, self.identity.component_id))

    def handle(self, msg) -> list:
        """The answer to one message received on the telemetry link (possibly none)."""
        self.counters.received += 1
        kind = msg.get_type()
        handler = {"PARAM_REQUEST_LIST": self._param_list, "PARAM_REQUEST_READ": self._param_read,
                   "PARAM_SET": self._param_set, "COMMAND_LONG": self._command,
                   "FILE_TRANSFER_PROTOCOL": self._ftp}.get(kind)
        if handler is None:
            self.counters.ignored += 1
            return []
        if not self._for_us(msg):
            self.counters.not_for_us += 1
            return []
        return handler(msg)

    def param_value(self, index: int):
        p = self.parameters[index]
        return mavlink.MAVLink_param_value_message(p.name.encode("ascii"), p.get(), p.param_type,
                                                   len(self.parameters), index)

    def _param_list(self, msg) -> list:
        self.counters.param_requests += 1
        return [self.param_value(i) for i in range(len(self.parameters))]

    @staticmethod
    def _param_name(raw) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", errors="replace")
        return raw.rstrip("\x00")

    def _param_read(self, msg) -> list:
        self.counters.param_requests += 1
        if msg.param_index >= 0:
            if msg.param_index < len(self.parameters):
                return [self.param_value(msg.param_index)]
            return self.statustext(f"no parameter index {msg.param_index}",
                                   mavlink.MAV_SEVERITY_WARNING)
        name = self._param_name(msg.param_id)
        if name in self._by_name:
            return [self.param_value(self._by_name[name])]
        return self.statustext(f"no parameter {name}", mavlink.MAV_SEVERITY_WARNING)

    def _param_set(self, msg) -> list:
        """Honoured for a settable parameter and a value in its range (integers: whole
        numbers); otherwise refused: the unchanged PARAM_VALUE and a STATUSTEXT why."""
        self.counters.param_sets += 1
        name = self._param_name(msg.param_id)
        if name not in self._by_name:
            self.counters.param_refused += 1
            return self.statustext(f"PARAM_SET {name} refused: no such parameter",
                                   mavlink.MAV_SEVERITY_WARNING)
        index = self._by_name[name]
        p = self.parameters[index]
        value = float(msg.param_value)
        why = None
        if p.set is None:
            why = p.why_fixed
        elif not math.isfinite(value) or not p.low <= value <= p.high:
            why = f"{value:g} is outside [{p.low:g}, {p.high:g}]"
        elif p.integer and value != int(value):
            why = f"{value:g} is not a whole number"
        if why is None:
            p.set(value)
            return [self.param_value(index)]
        self.counters.param_refused += 1
        return [self.param_value(index),
                *self.statustext(f"PARAM_SET {name} refused: {why}", mavlink.MAV_SEVERITY_WARNING)]

    def _command(self, msg) -> list:
        """COMMAND_ACK to every COMMAND_LONG: MAV_CMD_REQUEST_MESSAGE (param1 = message id) of
        a message in :meth:`_requestable` ACCEPTED, then the message; of another id DENIED;
        MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES ACCEPTED, then AUTOPILOT_VERSION; any other
        command UNSUPPORTED."""
        self.counters.commands += 1
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            wanted = int(msg.param1) if math.isfinite(msg.param1) else None
            builder = self._requestable().get(wanted)
            if builder is None:
                return [wire.encode_command_ack(msg.command, wire.MAV_RESULT_DENIED, *src)]
            return [wire.encode_command_ack(msg.command, wire.MAV_RESULT_ACCEPTED, *src),
                    builder()]
        if msg.command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return [wire.encode_command_ack(msg.command, wire.MAV_RESULT_ACCEPTED, *src),
                    self.autopilot_version()]
        self.counters.commands_unsupported += 1
        return [wire.encode_command_ack(msg.command, wire.MAV_RESULT_UNSUPPORTED, *src)]

    def _ftp(self, msg) -> list:
        """MAVFTP: this vehicle has no file system. ACK TerminateSession/ResetSessions (no
        session to end); NAK FileNotFound an operation that names a path, InvalidSession a
        read/write (no session can be open), UnknownCommand anything else (create, write,
        open for writing: not supported). The answer echoes the request's session, has
        seq + 1 and req_opcode = the request's opcode (MAVFTP spec)."""
        self.counters.ftp_requests += 1
        payload = bytes(msg.payload)
        if len(payload) < _FTP_HEADER.size:
            return []
        seq, session, opcode, *_ = _FTP_HEADER.unpack_from(payload)
        if opcode in (FTP_OP_TERMINATE_SESSION, FTP_OP_RESET_SESSIONS):
            reply, data = FTP_OP_ACK, b""
        elif opcode in FTP_PATH_OPS:
            reply, data = FTP_OP_NAK, bytes([FTP_ERR_FILE_NOT_FOUND])
        elif opcode in FTP_SESSION_OPS:
            reply, data = FTP_OP_NAK, bytes([FTP_ERR_INVALID_SESSION])
        else:
            reply, data = FTP_OP_NAK, bytes([FTP_ERR_UNKNOWN_COMMAND])
        header = _FTP_HEADER.pack((seq + 1) % 0x10000, session, reply, len(data), opcode, 0, 0, 0)
        body = (header + data).ljust(251, b"\x00")
        return [mavlink.MAVLink_file_transfer_protocol_message(
            0, msg.get_srcSystem(), msg.get_srcComponent(), list(body))]
