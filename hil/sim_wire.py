"""The HIL link of the in-process flight (``hfv sim``), without building MAVLink bytes.

Over UDP a sensor frame goes plant → flight computer as ``wire.encode_sensor_frame`` →
``MavCodec.pack`` → datagram → ``MavCodec.unpack`` → ``wire.decode_sensor_frame``, and the
answer comes back as ``wire.encode_actuator_command`` → pack → unpack →
``wire.decode_actuator_command``. What that round trip does to the numbers is: the internal →
SI conversions of :mod:`hil.wire`, every float field rounded to float32 (the messages' C
``float`` fields, packed and unpacked by ``struct``), the SI → internal conversions, the
integer fields carried exactly, and the ``fields_updated`` bits of HIL_SENSOR (a value not
measured goes as 0 and comes back NaN). :class:`SimWire` does exactly that on the domain
objects: the same conversion functions of :mod:`hil.units`, the float32 rounding by the same
``struct`` code (one ``pack``/``unpack`` of all of a frame's floats, ``<f`` as pymavlink's
payload structs), the same checks in the same order, so it hands the flight computer the
same :class:`~hil.measurements.SensorFrame` (and the plant the same
:class:`~hil.measurements.ActuatorCommand`) as the codec, bit for bit
(tests/test_sim_wire.py compares both on whole flights, faults and dropouts included).

Anything outside the common case (a non-finite or float32-overflowing value where a
measurement is announced, a time stamp that is not a uint64 int, a command outside its
channel's range, a non-float64 or non-(3,) vector) is not handled here: it goes through the
real codec path (:meth:`SimWire.sensor_frame_by_codec`), which then does exactly what
``hfv run`` does with it (its value, or its :class:`hil.wire.WireError`).

``hfv sim`` hands it the plant's floats (:meth:`SimWire.sensor_frame_of_readings` of
:meth:`hil.plant.Plant.sense_readings`: the same direct form, without the plant building a
frame for it to take apart). ``hfv sim`` uses it because the codec round trip cost about
200 µs of a 4 ms frame (pack, unpack, message objects), this about 10 µs
(tools/bench_sim.py).
"""

from __future__ import annotations

import math
import struct

import numpy as np

from hil import wire
from hil.link import MavCodec
from hil.measurements import (
    ActuatorCommand,
    ActuatorSample,
    AirDataSample,
    ImuSample,
    NavSample,
    SensorFrame,
)
from hil.sensors import SensorReadings, readings_frame
from hil.units import (
    M_PER_FT,
    celsius_to_rankine,
    ft_to_m,
    hpa_to_psf,
    m_to_ft,
    psf_to_hpa,
    rankine_to_celsius,
)

_NAN = math.nan
_M_PER_FT = M_PER_FT
_NAN3 = (_NAN, _NAN, _NAN)
_NAN4 = (_NAN, _NAN, _NAN, _NAN)
_FLOAT32_MAX = wire.FLOAT32_MAX
_UINT64_LIMIT = 2**64
_ELEVATOR_FULL_SCALE = wire.ELEVATOR_FULL_SCALE
_PHI_FULL_SCALE = wire.PHI_FULL_SCALE
_SLACK = wire._CHANNEL_SLACK  # the encoder's tolerance beyond a channel limit
_pitch_quaternion = wire.pitch_quaternion
_quaternion_pitch = wire.quaternion_pitch

#: float32 round trips of n values, as ``struct`` packs a MAVLink ``float`` field ("<f").
_F32 = {n: struct.Struct(f"<{n}f") for n in range(1, 32)}
_F32_2 = _F32[2]


def float32(values: list[float]) -> tuple[float, ...]:
    """Each value rounded to float32 and back, as a MAVLink float field carries it (the same
    ``struct`` conversion pymavlink's payload structs use; raises ``OverflowError`` beyond the
    float32 range, where the codec raises its WireError)."""
    s = _F32[len(values)]
    return s.unpack(s.pack(*values))


def _built(cls, values: dict):
    """``cls(**values)`` for a frozen dataclass of :mod:`hil.measurements` given every field
    in order: the same object, its ``__dict__`` filled at once (the generated ``__init__``
    sets each field through ``object.__setattr__``, ~0.3 µs a field; a frame is ~25 fields).
    tests/test_sim_wire.py checks the objects equal the constructors' and hold their fields
    exactly."""
    obj = object.__new__(cls)
    object.__setattr__(obj, "__dict__", values)
    return obj


def _plain3(values) -> list[float] | None:
    """A float64 (3,) array as three floats, None for anything else (the wire's
    ``_plain_vector3``)."""
    if type(values) is np.ndarray and values.shape == (3,) and values.dtype == np.float64:
        return values.tolist()
    return None


def _is_time_us(t_us) -> bool:
    return type(t_us) is int and 0 <= t_us < _UINT64_LIMIT


class SimWire:
    """Plant → flight computer and back, as the two :class:`~hil.link.MavCodec` ends would
    deliver it. Keeps a codec pair for what it does not handle itself (see the module
    docstring); ``codec_frames`` counts the frames and commands that went that way."""

    def __init__(self) -> None:
        self._plant_codec = MavCodec(wire.PLANT)
        self._onboard_codec = MavCodec(wire.ONBOARD)
        self.codec_frames = 0

    # ------------------------------------------------------------------ by the codec
    def sensor_frame_by_codec(self, frame: SensorFrame) -> SensorFrame:
        """The frame as the flight computer decodes it after the real codec round trip."""
        self.codec_frames += 1
        pack = self._plant_codec.pack
        datagram = b"".join(pack(m) for m in wire.encode_sensor_frame(frame))
        return wire.decode_sensor_frame(self._onboard_codec.unpack(datagram))

    def actuator_command_by_codec(self, command: ActuatorCommand) -> ActuatorCommand:
        """The command as the plant decodes it after the real codec round trip."""
        self.codec_frames += 1
        answer = self._onboard_codec.pack(wire.encode_actuator_command(command))
        return wire.decode_actuator_command(self._plant_codec.unpack(answer)[0])

    # ------------------------------------------------------------------ direct
    def sensor_frame(self, frame: SensorFrame) -> SensorFrame:
        """The frame as the flight computer decodes it: ``sensor_frame_by_codec``'s result,
        computed without the messages (or by the codec outside the common case)."""
        result = self._sensor_frame(frame)
        return self.sensor_frame_by_codec(frame) if result is None else result

    def actuator_command(self, command: ActuatorCommand) -> ActuatorCommand:
        """The command as the plant decodes it (``actuator_command_by_codec``'s result)."""
        # wire.encode_actuator_command: normalised channels, checked, clipped onto the limit
        t_us = command.t_us
        elevator_norm = float(command.elevator) / _ELEVATOR_FULL_SCALE
        phi_norm = float(command.phi) / _PHI_FULL_SCALE
        if not (_is_time_us(t_us)
                and -1.0 - _SLACK <= elevator_norm <= 1.0 + _SLACK
                and -_SLACK <= phi_norm <= 1.0 + _SLACK):
            return self.actuator_command_by_codec(command)
        elevator, phi = _F32_2.unpack(_F32_2.pack(min(max(elevator_norm, -1.0), 1.0),
                                                  min(max(phi_norm, 0.0), 1.0)))  # float32
        # wire.decode_actuator_command (channels 2..15 are 0: its checks pass)
        return _built(ActuatorCommand, {"t_us": t_us, "phi": phi * _PHI_FULL_SCALE,
                                        "elevator": elevator * _ELEVATOR_FULL_SCALE,
                                        # the LOCKSTEP flag bit
                                        "lockstep": bool(command.lockstep)})

    def sensor_frame_of_readings(self, readings: SensorReadings) -> SensorFrame:
        """``sensor_frame(readings_frame(readings))`` read from the floats, without building
        the plant's frame: the in-process flight's per-frame call
        (:meth:`hil.plant.Plant.sense_readings`; readings as
        :meth:`hil.sensors.SensorModels.sample_readings` makes them, floats)."""
        result = self._direct(*readings)
        return self.sensor_frame(readings_frame(readings)) if result is None else result

    def _sensor_frame(self, frame: SensorFrame) -> SensorFrame | None:
        """The direct form; None where the codec must decide."""
        t_us, imu, air, nav, act = frame.t_us, frame.imu, frame.air, frame.nav, frame.actuators
        if not (_is_time_us(t_us) and (nav is None or nav.t_us == t_us)
                and (act is None or act.t_us == t_us)
                and (imu is None or imu.t_us == t_us) and (air is None or air.t_us == t_us)):
            return None
        gyro = accel = air_values = nav_values = act_values = None
        if imu is not None:
            accel, gyro = _plain3(imu.specific_force_b), _plain3(imu.rate_b)
            if accel is None or gyro is None:
                return None
        if nav is not None:
            position, velocity = _plain3(nav.position_ned), _plain3(nav.velocity_ned)
            rates = _plain3(nav.rate_b)
            if position is None or velocity is None or rates is None:
                return None
        try:  # (what float() refuses, the codec refuses or converts its own way)
            if nav is not None:
                nav_values = position + velocity + [float(nav.pitch)] + rates
            if air is not None:
                air_values = [float(air.static_pressure), float(air.pitot_minus_static),
                              float(air.pressure_altitude), float(air.temperature)]
            if act is not None:
                act_values = (float(act.elevator), float(act.phi), float(act.elevator_command),
                              float(act.phi_command), act.saturation)
        except (TypeError, ValueError):
            return None
        return self._direct(t_us, gyro, accel, air_values, nav_values, act_values)

    @staticmethod
    def _direct(t_us, gyro, accel, air, nav, act) -> SensorFrame | None:
        """The direct form on the streams as floats (the fields of
        :class:`~hil.sensors.SensorReadings`); None where the codec must decide.

        The common frame (gyro and accelerometer both present, every value of the streams
        present finite and within float32, the saturation a small int) by a short path:
        the same conversions, one float32 round trip, no per-field bits (every bit of a
        present stream is set). Anything else by :meth:`_direct_general`, the field-by-field
        form (tests/test_sim_wire.py compares both with the codec)."""
        if gyro is None or accel is None or not _is_time_us(t_us):
            return SimWire._direct_general(t_us, gyro, accel, air, nav, act)
        # the fields as the encoders fill them (SI): HIL_SENSOR x/y/zacc, x/y/zgyro[, abs/diff
        # pressure, pressure altitude, temperature]; ODOMETRY x, y, z, vx, vy, vz,
        # roll/pitch/yawspeed; ACTUATOR_OUTPUT_STATUS actuator[0..3]
        # (hil.units.ft_to_m, m_to_ft written out on this path: x * M_PER_FT, x / M_PER_FT,
        # the same operations; about 20 calls a frame)
        ft = _M_PER_FT
        values = [accel[0] * ft, accel[1] * ft, accel[2] * ft, gyro[0], gyro[1], gyro[2]]
        if air is not None:
            values += (psf_to_hpa(air[0]), psf_to_hpa(air[1]), ft_to_m(air[2]),
                       rankine_to_celsius(air[3]))
        n_sensor = len(values)
        if nav is not None:
            pitch = nav[6]
            if not -_FLOAT32_MAX <= pitch <= _FLOAT32_MAX:
                return SimWire._direct_general(t_us, gyro, accel, air, nav, act)
            values += (nav[0] * ft, nav[1] * ft, nav[2] * ft, nav[3] * ft, nav[4] * ft,
                       nav[5] * ft, nav[7], nav[8], nav[9])
            values += _pitch_quaternion(pitch)  # q (w, x, y, z)
        if act is not None:
            saturation = act[4]
            if type(saturation) is not int or not 0 <= saturation < 2**24:
                return SimWire._direct_general(t_us, gyro, accel, air, nav, act)
            values += act[0:4]
        # every value finite and within float32: no NaN makes the sum NaN (a sum of
        # in-range values may overflow to inf, never to NaN), and the extremes are then exact
        total = sum(values)
        if not (total == total and -_FLOAT32_MAX <= min(values)
                and max(values) <= _FLOAT32_MAX):
            return SimWire._direct_general(t_us, gyro, accel, air, nav, act)
        # the float32 fields as received (finite: each value was within float32)
        v = float32(values)
        # (the samples and the frame as their constructors build them, _built)
        imu_out = _built(ImuSample, {
            "t_us": t_us,
            "specific_force_b": np.array([v[0] / ft, v[1] / ft, v[2] / ft]),
            "rate_b": np.array(v[3:6])})
        air_out = nav_out = act_out = None
        if air is not None:
            air_out = _built(AirDataSample, {
                "t_us": t_us, "static_pressure": hpa_to_psf(v[6]),
                "pitot_minus_static": hpa_to_psf(v[7]), "pressure_altitude": m_to_ft(v[8]),
                "temperature": celsius_to_rankine(v[9])})
        k = n_sensor
        if nav is not None:
            nav_out = _built(NavSample, {
                "t_us": t_us,
                "position_ned": np.array([v[k] / ft, v[k + 1] / ft, v[k + 2] / ft]),
                "velocity_ned": np.array([v[k + 3] / ft, v[k + 4] / ft, v[k + 5] / ft]),
                "pitch": _quaternion_pitch(v[k + 9:k + 13]), "rate_b": np.array(v[k + 6:k + 9])})
            k += 13
        if act is not None:
            act_out = _built(ActuatorSample, {
                "t_us": t_us, "elevator": v[k], "phi": v[k + 1], "elevator_command": v[k + 2],
                "phi_command": v[k + 3], "saturation": saturation})
        return _built(SensorFrame, {"t_us": t_us, "imu": imu_out, "air": air_out,
                                    "nav": nav_out, "actuators": act_out})

    @staticmethod
    def _direct_general(t_us, gyro, accel, air, nav, act) -> SensorFrame | None:
        """:meth:`_direct` field by field, for every frame (streams missing, NaN values
        announced as not measured, values beyond float32); None where the codec must
        decide."""
        if not _is_time_us(t_us):
            return None
        # --- what the encoders put in the float fields (SI), in one list:
        # HIL_SENSOR x/y/zacc, x/y/zgyro, abs/diff pressure, pressure altitude, temperature
        if gyro is not None or accel is not None:  # the IMU sample (NaN: not measured)
            force = accel if accel is not None else _NAN3
            values = [ft_to_m(force[0]), ft_to_m(force[1]), ft_to_m(force[2])]
            values += gyro if gyro is not None else _NAN3
        else:
            values = [_NAN] * 6
        if air is not None:
            values += (psf_to_hpa(air[0]), psf_to_hpa(air[1]), ft_to_m(air[2]),
                       rankine_to_celsius(air[3]))
        else:
            values += _NAN4
        measured = []
        for index, value in enumerate(values):
            if value == value:  # measured: its fields_updated bit is set
                if not -_FLOAT32_MAX <= value <= _FLOAT32_MAX:
                    return None
                measured.append(True)
            else:  # sent as 0, decoded as NaN
                values[index] = 0.0
                measured.append(False)
        n_sensor = 10
        if nav is not None:
            # ODOMETRY x, y, z m; vx, vy, vz m/s; roll/pitch/yawspeed rad/s; q (w, x, y, z)
            nav_values = [ft_to_m(v) for v in nav[0:6]] + nav[7:10]
            pitch = nav[6]
            for value in (*nav_values, pitch):
                if not -_FLOAT32_MAX <= value <= _FLOAT32_MAX:
                    return None
            values += nav_values
            values += _pitch_quaternion(pitch)
        n_nav = len(values)
        if act is not None:
            # ACTUATOR_OUTPUT_STATUS actuator[0..3] (saturation: an exact float32 integer)
            saturation = act[4]
            if type(saturation) is not int or not 0 <= saturation < 2**24:
                return None
            act_values = act[0:4]
            for value in act_values:
                if not -_FLOAT32_MAX <= value <= _FLOAT32_MAX:
                    return None
            values += act_values
        # --- the float32 fields as received
        received = float32(values)
        # --- the decoders
        decoded = []
        for value, bit in zip(received[:n_sensor], measured):  # noqa: B905
            if bit:
                if value - value != 0.0:  # (cannot happen below FLOAT32_MAX: the codec's check)
                    return None
                decoded.append(value)
            else:
                decoded.append(_NAN)
        imu_out = air_out = nav_out = act_out = None
        if any(measured[0:6]):
            imu_out = ImuSample(t_us, np.array([m_to_ft(decoded[0]), m_to_ft(decoded[1]),
                                                m_to_ft(decoded[2])]),
                                np.array(decoded[3:6]))
        if any(measured[6:10]):
            air_out = AirDataSample(t_us, hpa_to_psf(decoded[6]), hpa_to_psf(decoded[7]),
                                    m_to_ft(decoded[8]), celsius_to_rankine(decoded[9]))
        if nav is not None:
            v = received[n_sensor:n_nav]
            nav_out = NavSample(t_us, np.array([m_to_ft(v[0]), m_to_ft(v[1]), m_to_ft(v[2])]),
                                np.array([m_to_ft(v[3]), m_to_ft(v[4]), m_to_ft(v[5])]),
                                _quaternion_pitch(v[9:13]), np.array(v[6:9]))
        if act is not None:
            v = received[n_nav:]
            act_out = ActuatorSample(t_us, v[0], v[1], v[2], v[3], saturation)
        return SensorFrame(t_us, imu_out, air_out, nav_out, act_out)
