"""hil.sim_wire: the in-process link gives exactly what the MAVLink codec round trip gives.

Compared bit for bit (floats by their 8 bytes, arrays by dtype, shape and bytes, NaN and −0.0
included) against wire.encode_* → MavCodec.pack → MavCodec.unpack → wire.decode_*: on a whole
flight of the flight computer (sensor faults, dropouts, the 50 Hz streams absent on four
frames of five), on the plant under every sensor fault type, and on unusual values, where
both must give the same value or the same error.
"""

import dataclasses
import math
import struct

import numpy as np
import pytest

from hil.measurements import (
    ActuatorCommand,
    ActuatorSample,
    AirDataSample,
    ImuSample,
    NavSample,
    SensorFrame,
)
from hil.plant import Plant
from hil.scenario import load_scenario
from hil.sensors import SensorReadings, readings_frame
from hil.sim_wire import SimWire


def _same(a, b, where="") -> None:
    """a and b equal in type and bits (recursively through the frame dataclasses)."""
    assert type(a) is type(b), f"{where}: {type(a)} != {type(b)}"
    if a is None:
        return
    if dataclasses.is_dataclass(a):
        for field in dataclasses.fields(a):
            _same(getattr(a, field.name), getattr(b, field.name), f"{where}.{field.name}")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, where
        assert a.tobytes() == b.tobytes(), f"{where}: {a!r} != {b!r}"
    elif isinstance(a, float):
        assert struct.pack("<d", a) == struct.pack("<d", b), f"{where}: {a!r} != {b!r}"
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def _outcome(fn, arg):
    """(result, None) or (None, (error type, message))."""
    try:
        return fn(arg), None
    except Exception as error:  # noqa: BLE001 (the error itself is compared)
        return None, (type(error), str(error))


class CheckingWire(SimWire):
    """A SimWire that also takes every frame and command through the codec and checks that
    both agree; the flight flies on the codec's values."""

    def __init__(self) -> None:
        super().__init__()
        self.frames = self.commands = 0

    def sensor_frame(self, frame):
        by_codec = self.sensor_frame_by_codec(frame)
        _same(super()._sensor_frame(frame), by_codec, "frame")
        self.frames += 1
        return by_codec

    def sensor_frame_of_readings(self, readings):
        frame = readings_frame(readings)
        by_codec = self.sensor_frame_by_codec(frame)
        _same(super()._direct(*readings), by_codec, "frame of the readings")
        _same(super()._sensor_frame(frame), by_codec, "frame")
        self.frames += 1
        return by_codec

    def actuator_command(self, command):
        by_codec = self.actuator_command_by_codec(command)
        before = self.codec_frames
        direct = super().actuator_command(command)
        assert self.codec_frames == before, "a command of the flight left the direct form"
        _same(direct, by_codec, "command")
        self.commands += 1
        return by_codec


@pytest.mark.slow
def test_a_flight_with_sensor_faults_gets_the_codecs_frames_and_commands():
    from hfv.sim import simulate

    link = CheckingWire()
    scenario = dataclasses.replace(load_scenario("sensor_faults"), duration_s=27.0)
    result = simulate(scenario, "dt-mpsp", link=link)
    frames = round(27.0 / 0.004)
    assert link.frames == link.commands == frames
    assert link.codec_frames == 2 * frames  # only CheckingWire's own codec calls
    assert result["twin_changes"]  # the flight went through the damage


SENSOR_FAULTS = [("off", 0.0), ("stuck", 0.0), ("garbage", 0.0), ("garbage", 0.3),
                 ("wrong", 0.01), ("slow", 3.0), ("delayed", 0.05), ("intermittent", 0.5)]


@pytest.mark.parametrize("unit", ["gyro", "accel", "air_data", "navigation",
                                  "actuator_position"])
def test_every_sensor_fault_of_the_plant_gives_the_codecs_frame(unit):
    scenario = dataclasses.replace(load_scenario("paper"), faults=())
    plant, twin = Plant(scenario), Plant(scenario)  # twin: flown by its readings
    for p in (plant, twin):
        for i, (type_, severity) in enumerate(SENSOR_FAULTS):
            p.schedule(40_000 + 60_000 * i, unit, type_, severity)
        p.schedule(40_000 + 60_000 * len(SENSOR_FAULTS), unit, "ok", 0.0)
    link = SimWire()
    rng = np.random.default_rng(2)
    phi0, de0 = plant.initial_trim.inputs
    while plant.t_us < 60_000 * (len(SENSOR_FAULTS) + 1):
        frame = plant.sense()
        by_codec = link.sensor_frame_by_codec(frame)
        _same(link._sensor_frame(frame), by_codec, "frame")
        # the in-process flight's form: the same plant's readings, the same frame
        _same(link.sensor_frame_of_readings(twin.sense_readings()), by_codec, "readings")
        # elevator to its limits now and then (position saturation bits)
        de = de0 + math.radians(40.0) * math.sin(0.05 * plant.frame_index) \
            + math.radians(1.0) * rng.standard_normal()
        command = ActuatorCommand(plant.t_us, float(np.clip(phi0, 0.0, 1.2)),
                                  float(np.clip(de, -math.radians(30), math.radians(30))))
        answer = link.actuator_command(command)
        _same(answer, link.actuator_command_by_codec(command), "command")
        plant.step(answer)
        twin.step(answer)


def _frame(t_us=4000, imu=True, air=True, nav=True, act=True, **values):
    """A frame of ordinary values; ``values`` overrides fields (``imu_rate_b=...``)."""
    def get(name, default):
        return values.get(name, default)

    return SensorFrame(
        t_us=t_us,
        imu=ImuSample(get("imu_t_us", t_us), get("imu_force", np.array([1.5, 0.0, -31.9])),
                      get("imu_rate", np.array([0.0, 1e-3, 0.0]))) if imu else None,
        air=AirDataSample(get("air_t_us", t_us), get("air_p", 47.9), get("air_qc", 2600.0),
                          get("air_h", 85_010.0), get("air_temp", 390.0)) if air else None,
        nav=NavSample(get("nav_t_us", t_us), get("nav_pos", np.array([7702.0, 0.0, -85_000.0])),
                      get("nav_vel", np.array([7702.0, 0.0, -1.0])), get("nav_pitch", 0.02),
                      get("nav_rate", np.array([0.0, 1e-3, 0.0]))) if nav else None,
        actuators=ActuatorSample(get("act_t_us", t_us), get("act_de", 0.1), get("act_phi", 0.2),
                                 get("act_de_c", 0.1), get("act_phi_c", 0.2),
                                 get("act_sat", 0)) if act else None,
    )


NAN3 = np.full(3, np.nan)
BIG = 3.5e38  # beyond float32
UNUSUAL_FRAMES = [
    _frame(),
    _frame(imu=False, air=False, nav=False, act=False),
    _frame(air=False, nav=False),
    _frame(imu_force=NAN3), _frame(imu_rate=NAN3),
    _frame(air_h=math.nan), _frame(air_p=-5.0, air_h=math.nan),
    _frame(imu_force=np.array([-0.0, 1e-45, 1e-39])),  # signed zero, float32 subnormals
    _frame(nav_pitch=-0.0), _frame(nav_pitch=math.pi), _frame(nav_pitch=-3.0),
    _frame(imu_force=np.array([BIG, 0.0, 0.0])), _frame(air_qc=math.inf),
    _frame(nav_pos=np.array([math.nan, 0.0, 0.0])), _frame(nav_pitch=math.nan),
    _frame(nav_vel=np.array([1e40, 0.0, 0.0])),
    _frame(act_de=math.nan), _frame(act_phi_c=BIG),
    _frame(act_sat=np.int64(3)), _frame(act_sat=2**24), _frame(act_sat=-1), _frame(act_sat=7),
    _frame(t_us=2**64), _frame(t_us=-4), _frame(t_us=4000.0),
    _frame(imu_t_us=8000), _frame(air_t_us=8000), _frame(nav_t_us=8000), _frame(act_t_us=0),
    _frame(imu_force=[1.0, 2.0, 3.0]), _frame(imu_rate=np.array([1, 2, 3])),
    _frame(nav_pos=np.zeros(4)), _frame(imu_force=np.zeros(3, dtype=np.float32)),
    _frame(air_p=np.float64(47.9), act_de=np.float32(0.1)),
]


@pytest.mark.parametrize("index", range(len(UNUSUAL_FRAMES)))
def test_unusual_frames_get_the_codecs_value_or_its_error(index):
    frame = UNUSUAL_FRAMES[index]
    link = SimWire()
    direct, direct_error = _outcome(link.sensor_frame, frame)
    by_codec, codec_error = _outcome(link.sensor_frame_by_codec, frame)
    assert direct_error == codec_error
    _same(direct, by_codec, "frame")


FULL_DE = math.radians(30.0)
UNUSUAL_COMMANDS = [
    ActuatorCommand(4000, 0.6, 0.01), ActuatorCommand(4000, 0.0, -0.0),
    ActuatorCommand(4000, 1.2, FULL_DE), ActuatorCommand(4000, 1.2, -FULL_DE),
    ActuatorCommand(4000, 1.2 * (1 + 1e-10), FULL_DE * (1 + 1e-10)),  # within the slack
    ActuatorCommand(4000, -1e-10, -FULL_DE * (1 + 1e-10)),
    ActuatorCommand(4000, 1.3, 0.0), ActuatorCommand(4000, 0.5, 0.6),  # beyond: errors
    ActuatorCommand(4000, math.nan, 0.0), ActuatorCommand(4000, 0.5, math.inf),
    ActuatorCommand(4000, np.float64(0.5), np.float32(0.1)), ActuatorCommand(4000, 0.5, 1e-300),
    ActuatorCommand(4000, 0.5, 0.1, lockstep=False), ActuatorCommand(2**64, 0.5, 0.1),
    ActuatorCommand(np.int64(4000), 0.5, 0.1),
]


@pytest.mark.parametrize("index", range(len(UNUSUAL_COMMANDS)))
def test_unusual_commands_get_the_codecs_value_or_its_error(index):
    command = UNUSUAL_COMMANDS[index]
    link = SimWire()
    direct, direct_error = _outcome(link.actuator_command, command)
    by_codec, codec_error = _outcome(link.actuator_command_by_codec, command)
    assert direct_error == codec_error
    _same(direct, by_codec, "command")


def test_ordinary_frames_and_commands_take_the_direct_form():
    link = SimWire()
    link.sensor_frame(_frame())
    link.sensor_frame(_frame(imu_force=NAN3, air=False, nav=False))
    link.actuator_command(ActuatorCommand(4000, 0.6, 0.01))
    assert link.codec_frames == 0
    link.sensor_frame(_frame(act_sat=np.int64(3)))  # decided by the codec
    assert link.codec_frames == 1


def _readings(t_us=4000, **streams):
    """Ordinary readings (as the plant's sample_readings makes them); ``streams`` overrides."""
    values = dict(gyro=[0.0, 1e-3, 0.0], accel=[1.5, 0.0, -31.9],
                  air=[47.9, 2600.0, 85_010.0, 390.0],
                  nav=[7702.0, 0.0, -85_000.0, 7702.0, 0.0, -1.0, 0.02, 0.0, 1e-3, 0.0],
                  actuators=(0.1, 0.2, 0.1, 0.2, 0))
    values.update(streams)
    return SensorReadings(t_us, **values)


UNUSUAL_READINGS = [
    _readings(), _readings(air=None, nav=None), _readings(gyro=None), _readings(accel=None),
    _readings(gyro=None, accel=None, air=None, nav=None, actuators=None),
    _readings(accel=[math.nan, 0.0, 0.0]), _readings(accel=[-0.0, 1e-45, 1e-39]),
    _readings(air=[-5.0, 2600.0, math.nan, 390.0]), _readings(air=[47.9, math.inf, 0.0, 390.0]),
    _readings(accel=[BIG, 0.0, 0.0]), _readings(nav=[math.nan] + [0.0] * 9),
    _readings(nav=[0.0] * 6 + [math.pi] + [0.0] * 3), _readings(actuators=(0.1, BIG, 0, 0, 0)),
    _readings(actuators=(0.1, 0.2, 0.1, 0.2, 2**24)),
    _readings(actuators=(0.1, 0.2, 0.1, 0.2, np.int64(3))),
    _readings(t_us=2**64), _readings(t_us=-4),
]


@pytest.mark.parametrize("index", range(len(UNUSUAL_READINGS)))
def test_readings_get_the_codecs_frame_or_its_error(index):
    """The in-process flight's form (the plant's floats, no plant frame) gives what the
    codec gives for the frame of those readings, or its error."""
    readings = UNUSUAL_READINGS[index]
    link = SimWire()
    direct, direct_error = _outcome(link.sensor_frame_of_readings, readings)
    by_codec, codec_error = _outcome(link.sensor_frame_by_codec, readings_frame(readings))
    assert direct_error == codec_error
    _same(direct, by_codec, "frame")


def test_ordinary_readings_take_the_direct_form():
    link = SimWire()
    link.sensor_frame_of_readings(_readings())
    link.sensor_frame_of_readings(_readings(gyro=None, air=None, nav=None))
    assert link.codec_frames == 0
    link.sensor_frame_of_readings(_readings(actuators=(0.1, 0.2, 0.1, 0.2, np.int64(3))))
    assert link.codec_frames == 1


def test_the_short_path_gives_the_field_by_field_form():
    """SimWire._direct (short path for the common frame) equals _direct_general on random
    readings: streams present or not, NaN, inf, −0.0 and beyond-float32 values here and
    there, odd saturation values (each is either the same frame or None for both)."""
    rng = np.random.default_rng(11)
    specials = [math.nan, math.inf, -math.inf, -0.0, BIG, -BIG, 1e-45]
    base = _readings()
    short = 0
    for _ in range(3000):
        streams = {}
        for name in ("gyro", "accel", "air", "nav", "actuators"):
            value = list(getattr(base, name))
            if rng.random() < 0.2:
                streams[name] = None
                continue
            count = 5 if name == "actuators" else len(value)
            for i in range(4 if name == "actuators" else count):
                value[i] = float(value[i] * (1.0 + 0.1 * rng.standard_normal()))
                if rng.random() < 0.02:
                    value[i] = specials[rng.integers(len(specials))]
            if name == "actuators":
                value[4] = [0, 7, 2**24, -1, np.int64(1)][rng.integers(5)] \
                    if rng.random() < 0.1 else 3
                value = tuple(value)
            streams[name] = value
        readings = _readings(**streams)
        fast, general = SimWire._direct(*readings), SimWire._direct_general(*readings)
        _same(fast, general, "frame")
        short += readings.gyro is not None and readings.accel is not None and fast is not None
    assert short > 1000  # many frames with a full IMU went direct (most by the short path)


def _fields_exactly(obj, where="") -> None:
    """``obj``'s __dict__ holds exactly its dataclass fields, in order, recursively, and a
    copy through its constructor equals it."""
    if obj is None or not dataclasses.is_dataclass(obj):
        return
    names = [f.name for f in dataclasses.fields(obj)]
    assert list(vars(obj)) == names, where
    rebuilt = type(obj)(**{n: getattr(obj, n) for n in names})
    _same(rebuilt, obj, where)
    assert repr(rebuilt) == repr(obj)
    for n in names:
        _fields_exactly(getattr(obj, n), f"{where}.{n}")


def test_the_direct_forms_objects_are_their_constructors():
    """The frames and commands of the direct form (built by filling their __dict__,
    hil.sim_wire._built) are the objects their constructors build: the same fields, in
    order, nothing else, equal and with the same repr."""
    link = SimWire()
    for readings in (_readings(), _readings(air=None, nav=None, actuators=None)):
        frame = link.sensor_frame_of_readings(readings)
        _fields_exactly(frame, "frame")
        assert frame.imu is not None
    command = link.actuator_command(ActuatorCommand(4000, 0.6, 0.01, lockstep=False))
    _fields_exactly(command, "command")
    assert command.lockstep is False and command.t_us == 4000
    assert link.codec_frames == 0
