"""Fly a scenario in one process and write the measured data to a tlog (test data for
``hfv analyze``).

The plant (:class:`hil.plant.Plant`) and the flight computer
(:class:`onboard.flight_computer.FlightComputer`) are those of ``hfv sim``; every lockstep
frame is packed by the plant's MAVLink codec (:class:`hil.link.MavCodec`, plant identity)
exactly as the plant packs it for UDP, and every answer by the flight computer's codec. The
tlog gets, per frame, the frame's packets (ODOMETRY, ACTUATOR_OUTPUT_STATUS, HIL_SENSOR) and
the HIL_ACTUATOR_CONTROLS answer: the records a ground station logs from the flight computer's
byte-for-byte forwarding (docs/protocol.md §7, §11). Differences from a three-process log,
none of which the analysis reads: the sequence numbers (the in-process plant sends no
HEARTBEAT/counters datagrams, so its counter advances differently), the record timestamps
(simulation time + a fixed epoch instead of the wall clock), and the absence of the onboard
telemetry and of the truth stream (a measured-data-only log; ``with_truth=True`` adds the
truth stream, which the analysis must ignore). Faults of the scenario are applied only
with ``faults=True``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from ground.telemetry_log import TelemetryLog
from hil import wire
from hil.link import MavCodec
from hil.mission import Mission
from hil.plant import Plant
from hil.scenario import load_scenario
from onboard.flight_computer import Excitation, FlightComputer, FlightComputerConfig

#: Record timestamps: simulation time + this (µs since the Unix epoch, 2024-01-01).
EPOCH_US = 1_704_067_200_000_000


def fly_to_tlog(scenario_ref, out: str | Path, controller: str = "nominal-mpsp",
                excitation_deg: float = 0.2, with_truth: bool = False,
                skip_types: tuple[str, ...] = (), faults: bool = False) -> Path:
    """Fly ``scenario_ref`` (name or TOML path) and write ``out`` (a tlog); return its path.

    ``skip_types``: message types left out of the log (to make deficient logs for tests).
    ``faults``: apply the scenario's ``[[faults]]``, scheduled over the wire as ``hfv sim``
    does (:func:`hfv.sim.schedule_faults_over_the_wire`); off by default (test flights).
    """
    scenario = load_scenario(scenario_ref)
    config = dataclasses.replace(FlightComputerConfig(), controller=controller,
                                 excitation=Excitation(excitation_deg))
    plant = Plant(scenario, apply_scheduled_faults=False)
    if faults:
        from hfv.sim import schedule_faults_over_the_wire

        schedule_faults_over_the_wire(plant, scenario)
    computer = FlightComputer(Mission.of(scenario), config, vehicle=plant.published)
    plant_codec, fc_codec = MavCodec(wire.PLANT), MavCodec(wire.ONBOARD)
    truth_codec = MavCodec(wire.PLANT_TRUTH) if with_truth else None
    out = Path(out)
    if out.exists():
        out.unlink()
    with TelemetryLog(out) as log:
        while not plant.finished:
            stamp = EPOCH_US + plant.t_us
            messages = wire.encode_sensor_frame(plant.sense())
            packets = [plant_codec.pack(m) for m in messages]
            frame = wire.decode_sensor_frame(fc_codec.unpack(b"".join(packets)))
            for m, p in zip(messages, packets, strict=True):
                if m.get_type() not in skip_types:
                    log.write(p, stamp)
            command = computer.step(frame)
            answer = fc_codec.pack(wire.encode_actuator_command(command))
            if "HIL_ACTUATOR_CONTROLS" not in skip_types:
                log.write(answer, stamp)
            if truth_codec is not None and plant.frame_index % 5 == 0:
                log.write(truth_codec.pack(wire.encode_truth(plant.truth())), stamp)
            plant.step(wire.decode_actuator_command(plant_codec.unpack(answer)[0]))
    return out


# ------------------------------------------------------------------ analysis test flights

#: The identification manoeuvre of the analysis test flights (issue 5): pull-up/push-over
#: altitude doublets, ±200 ft steps every 1.5 s from t = 3 s (net steps +200, then ∓400),
#: through a faster altitude reference model (ω = 0.5 rad/s, ζ = 0.9: ḧ_ref jumps by
#: ω²·Δh = 100 ft/s² at a 400 ft step), no main altitude step, +20 ft/s speed step.
#: Measured (seeds 1–20, nominal-mpsp, 0.2° multisine on top): α swings −1.2° … 3.5° (the
#: +200 ft step flight: 1.54° … 1.67°), no actuator limit hit. Chosen over ±150 ft every 2 s
#: (α −1.0° … 3.7°), which gave the same cubic-lift detection but 5 of 20 flights with a
#: spurious term without any hidden effect (seeds 1–20), against 1 of 20 (7 of 60 on
#: seeds 1–60), both with the Newey–West F at threshold 20; with the prewhitened F at 25:
#: 1 of 60 on seeds 1–60, 2 of 60 on seeds 61–120 (docs/effects.md).
IDENTIFICATION_MANOEUVRE = """altitude_step_ft = 0.0
speed_step_fps = 20.0
step_time_s = 0.0
altitude_steps = [[3.0, 200.0], [4.5, -400.0], [6.0, 400.0], [7.5, -400.0], [9.0, 400.0],
                  [10.5, -400.0], [12.0, 400.0], [13.5, -400.0]]
[commands.altitude_reference]
omega_rad_s = 0.5
zeta = 0.9
"""
#: The commands of the default analysis test flight: +200 ft, +20 ft/s (the +1000 ft step
#: sends the elevator to its limit).
SMALL_STEP = """altitude_step_ft = 200.0
speed_step_fps = 20.0
step_time_s = 0.0
"""

_ANALYSIS_FLIGHT = """name = "{name}"
seed = {seed}
duration_s = {duration_s}
[initial]
altitude_ft = 85000.0
speed_fps = 7702.08
trimmed = true
[commands]
{commands}
[sensors]
noise = true
{sensors}
[hidden_effects]
{effects}
"""


def analysis_flight_toml(seed: int, manoeuvre: bool = False, effects: dict | None = None,
                         imu: dict | None = None, name: str = "analysis_flight",
                         duration_s: float = 15.0) -> str:
    """The scenario text of an analysis test flight: 15 s from the paper's trim, the small
    step (:data:`SMALL_STEP`) or the identification manoeuvre
    (:data:`IDENTIFICATION_MANOEUVRE`), sensor noise on, ``effects`` as ``[hidden_effects]``
    and ``imu`` as ``[sensors.imu]`` overrides (file units, hil/scenario.py)."""
    def toml(v):
        return "[" + ", ".join(repr(float(x)) for x in v) + "]" if isinstance(
            v, list | tuple) else repr(float(v))

    sensors = ("[sensors.imu]\n" + "\n".join(f"{k} = {toml(v)}" for k, v in imu.items())
               if imu else "")
    return _ANALYSIS_FLIGHT.format(
        name=name, seed=int(seed), duration_s=float(duration_s),
        commands=IDENTIFICATION_MANOEUVRE if manoeuvre else SMALL_STEP, sensors=sensors,
        effects="\n".join(f"{k} = {float(v)!r}" for k, v in (effects or {}).items()))
