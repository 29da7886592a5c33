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
truth stream, which the analysis must ignore). Faults of the scenario are not applied.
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
                skip_types: tuple[str, ...] = ()) -> Path:
    """Fly ``scenario_ref`` (name or TOML path) and write ``out`` (a tlog); return its path.

    ``skip_types``: message types left out of the log (to make deficient logs for tests).
    """
    scenario = load_scenario(scenario_ref)
    config = dataclasses.replace(FlightComputerConfig(), controller=controller,
                                 excitation=Excitation(excitation_deg))
    plant = Plant(scenario, apply_scheduled_faults=False)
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
