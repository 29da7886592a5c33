"""``hfv sim [SCENARIO] --controller NAME --json``: plant and flight computer in one process.

The same plant (:class:`hil.plant.Plant`), the same flight-computer core
(:class:`onboard.flight_computer.FlightComputer`) and the same scenario as the three-process
run, without sockets, as fast as the machine allows. The measured values and the answers
reach the other side as the MAVLink codec over UDP delivers them (:class:`hil.sim_wire.SimWire`:
the wire's unit conversions and float32 fields, bit for bit what ``MavCodec`` pack + unpack
give, without building the bytes), so both paths see the same numbers. Evaluation against
truth happens here, outside the flight computer.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import gc
import json
import math
import sys
import time

import numpy as np

from hil import wire
from hil.arguments import finite_number
from hil.evaluation import TrackingStatistics, coefficient_nrmse, percentiles_ms
from hil.link import MavCodec
from hil.mission import Mission
from hil.plant import Plant
from hil.progress import SimTimeBar
from hil.scenario import MAX_DURATION_S, Scenario, ScenarioError, first_damage, load_scenario
from hil.sim_wire import SimWire
from hil.state import S
from onboard.controllers import CONTROLLER_NAMES, make_controller
from onboard.estimator import raw_alpha
from onboard.flight_computer import FlightComputer, FlightComputerConfig, configure

#: Exit code of a flight that ended with the vehicle lost (as ``hfv plant``'s for a flight
#: it ended early, hil.plant_process.EXIT_FLIGHT_ABORTED).
EXIT_VEHICLE_LOST = 3
#: The twin's coefficient error is taken this long after the fault (issue 3).
NRMSE_DELAY_S = 1.5


#: Freeze the set-up's objects for the loop (:func:`setup_objects_frozen`).
FREEZE_SETUP = True


@contextlib.contextmanager
def setup_objects_frozen():
    """The objects alive now (the plant, the flight computer, the compiled kernels, the
    modules: ~150 000) moved out of the cyclic collector's reach for the ``with`` body
    (``gc.freeze``), and back at its end (``gc.unfreeze``). The loop allocates all the time,
    so the collector runs; a full collection over the set-up's objects took 60–150 ms of a
    2.4–2.6 s flight (measured with ``gc.callbacks``), which it no longer traverses. Nothing
    is collected differently: an object of the set-up that became garbage in the loop is
    collected after it. Does nothing when something else has already frozen objects."""
    if not FREEZE_SETUP or gc.get_freeze_count():
        yield
        return
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def build_controller(name: str, scenario: Scenario, vehicle):
    """The named controller; the oracle is handed the scenario's true post-fault model."""
    kwargs = {"altitude_ft": scenario.initial.altitude_ft,
              "speed_fps": scenario.initial.speed_fps}
    damage = first_damage(scenario)
    if name == "oracle-mpsp":
        if damage is None:
            kwargs["true_vehicle"] = vehicle
        else:
            kwargs["true_vehicle"] = vehicle.with_aero(vehicle.aero.scaled(damage[1]))
            kwargs["fault_time_s"] = damage[0]
    elif name == "loe-ftc" and damage is not None:
        kwargs["fault_time_s"] = damage[0]
    return make_controller(name, vehicle, **kwargs)


def schedule_faults_over_the_wire(plant: Plant, scenario: Scenario) -> None:
    """Schedule the scenario's faults as ``hfv run`` does: each as the ground station's
    MAV_CMD_INJECT_FAILURE, packed and parsed back (so the severity carries the float32 of
    param4, exactly as over UDP), applied at its activation time."""
    from ground.schedule import injections_from_scenario

    ground, plant_codec = MavCodec(wire.GROUND), MavCodec(wire.PLANT)
    for item in injections_from_scenario(scenario):
        datagram = ground.pack(wire.encode_fault_command(item.command))
        command = wire.decode_fault_command(plant_codec.unpack(datagram)[0])
        for unit, type_, severity in wire.plant_fault_actions(command):
            plant.schedule(round(command.activation_time_s * 1e6), unit, type_, severity)


def simulate(scenario: Scenario, controller: str = "dt-mpsp",
             config: FlightComputerConfig | None = None, record: bool = False,
             link: SimWire | None = None, progress=None) -> dict:
    """Fly ``scenario``; return the summary dict (and the time histories if ``record``).

    ``link`` carries the frames and the answers (default: a new :class:`SimWire`);
    ``progress``, if given, is called with the sim time (s) every 250 frames (1 s) and at the
    end (a :meth:`hil.progress.SimTimeBar.at`)."""
    config = config if config is not None else FlightComputerConfig()
    config = dataclasses.replace(config, controller=controller)
    plant = Plant(scenario, apply_scheduled_faults=False)
    schedule_faults_over_the_wire(plant, scenario)
    computer = FlightComputer(Mission.of(scenario), config,
                              controller=build_controller(controller, scenario,
                                                          plant.published),
                              vehicle=plant.published, clock=time.perf_counter)
    link = SimWire() if link is None else link
    tracking = TrackingStatistics(scenario)
    damage = first_damage(scenario)
    nrmse_time_us = round((damage[0] + NRMSE_DELAY_S) * 1e6) if damage else None
    before_time_us = round(damage[0] * 1e6) - plant.frame_period_us if damage else None
    nrmse_after = nrmse_before = None
    alpha_err, raw_alpha_err = [], []
    history: dict[str, list] = {k: [] for k in ("t", "truth", "command", "twin", "aero")}
    alpha_index = int(S.ALPHA)
    comparisons = {t for t in (nrmse_time_us, before_time_us) if t is not None}
    with setup_objects_frozen():  # the collector skips the set-up's objects (module doc)
        wall0, cpu0 = time.perf_counter(), time.process_time()
        while not plant.finished:
            # = link.sensor_frame(plant.sense()), from the floats (no plant-side frame objects)
            frame = link.sensor_frame_of_readings(plant.sense_readings())
            t_us = frame.t_us  # = plant.t_us
            # the flight computer process's order: the answer (the command computed from the
            # frames before this one) first, then the frame's work (docs/protocol.md §5)
            command = computer.answer(t_us)
            answer = link.actuator_command(command)  # as the plant decodes it
            computer.update(frame)
            est = computer.estimate
            if est is not None and t_us >= 1_000_000:  # after the filter's start-up
                alpha = plant.true_value(alpha_index)  # truth: α, rad
                alpha_err.append(est.alpha - alpha)
                if frame.nav is not None:
                    raw_alpha_err.append(raw_alpha(frame) - alpha)
            if plant.frame_index % 5 == 0:
                if progress is not None and plant.frame_index % 250 == 0:
                    progress(t_us * 1e-6)
                if record:
                    truth = plant.truth()
                    tracking.add_state(t_us, truth.state)
                    history["t"].append(t_us * 1e-6)
                    history["truth"].append(truth.state.tolist())
                    history["command"].append([command.phi, command.elevator])
                    tw = computer.telemetry
                    history["twin"].append(tw.twin.tolist() if tw is not None else None)
                    history["aero"].append(truth.aero.tolist())
                else:
                    tracking.add_state(t_us, plant.state)
            if t_us in comparisons and computer.twin.estimate is not None:
                nrmse = coefficient_nrmse(computer.twin.estimate, plant.vehicle.aero,
                                          envelope_signals(computer))
                if t_us == nrmse_time_us:
                    nrmse_after = nrmse
                else:
                    nrmse_before = nrmse
            plant.step(answer)
        wall = time.perf_counter() - wall0
        cpu = time.process_time() - cpu0  # this process's CPU in the loop (less load-dependent)
    if progress is not None:
        progress(plant.t_us * 1e-6)
    summary = tracking.summary()
    c = computer.counters
    out = {
        "scenario": scenario.name,
        "controller": controller,
        "before_fault": summary.get("before_fault"),
        "after_fault": summary.get("after_fault"),
        "twin_nrmse_before_fault": nrmse_before,
        "twin_nrmse_after_fault": nrmse_after,
        "mpsp_solve_ms": percentiles_ms(c.solve_times_s),
        "estimator_alpha_error_rms_deg": _rms_deg(alpha_err),
        "raw_alpha_error_rms_deg": _rms_deg(raw_alpha_err),
        "excitation_deg": config.excitation.amplitude_deg,
        "control_updates": c.control_updates,
        "holds": c.holds,
        "mpsp_failures": c.mpsp_failures,
        "twin_changes": [{"t_detected_s": e.t_detected, "t_onset_s": e.t_onset,
                          "channel": e.channel} for e in computer.twin.changes],
        "sim_time_s": plant.t_us * 1e-6,
        # why the vehicle was lost and the flight ended there (hil.plant.loss_of_vehicle);
        # None: it flew the whole scenario
        "lost": plant.lost,
        "wall_time_s": wall,
        "cpu_time_s": cpu,
        "final_state": plant.truth().state.tolist(),
    }
    if record:
        out["history"] = history
    return out


def envelope_signals(computer: FlightComputer) -> dict[str, float]:
    """The extra twin signals held constant over the comparison envelope: q̂ = 0 (steady
    flight), the Mach number and q̄/1000 psf of the current estimate."""
    signals = computer.config.structure.signals()
    est = computer.estimate
    values = {}
    if "qhat" in signals:
        values["qhat"] = 0.0
    if "mach" in signals and est is not None:
        from hil.atmosphere import speed_of_sound

        values["mach"] = est.V / speed_of_sound(est.h, computer.published.atmosphere)
    if "qbar" in signals and est is not None:
        from hil.atmosphere import density
        from onboard.twin import QBAR_UNIT_PSF

        values["qbar"] = (0.5 * density(est.h, computer.published.atmosphere) * est.V**2
                          / QBAR_UNIT_PSF)
    return values


def _rms_deg(values) -> float:
    if not values:
        return math.nan
    return math.degrees(float(np.sqrt(np.mean(np.square(values)))))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hfv sim", description="The plant and the flight "
                                "computer in one process, without sockets, as fast as the "
                                "machine allows: the flight of hfv run, bit for bit. Exit 0; 2 "
                                "for bad options; 3 when the vehicle was lost (the JSON's "
                                "lost says why).")
    p.add_argument("scenario", nargs="?", default="paper", help="scenario name or TOML path")
    p.add_argument("--controller", default="dt-mpsp", choices=CONTROLLER_NAMES,
                   help="the flight computer's controller (default dt-mpsp)")
    p.add_argument("--excitation-deg", type=finite_number("--excitation-deg", non_negative=True),
                   default=None,
                   help="elevator multisine amplitude per component, degrees (default: the "
                        "flight computer's)")
    p.add_argument("--twin-model", default=None, metavar="FILE|NAME",
                   help="twin model structure: a file (TOML/JSON) or a packaged model's "
                        "name (pitch_damping, elevator_delay)")
    p.add_argument("--duration", type=finite_number("--duration", positive=True,
                                                    maximum=MAX_DURATION_S),
                   default=None,
                   help="simulated seconds to fly, s (default: the scenario's duration; at most "
                        "one day)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar (one is drawn on stderr only on a terminal)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        scenario = load_scenario(args.scenario)
        if args.duration is not None:
            scenario = dataclasses.replace(scenario, duration_s=args.duration)
        config = FlightComputerConfig()
        config = configure(config, args.excitation_deg, args.twin_model)
    except (ScenarioError, ValueError, OSError) as exc:
        print(f"hfv sim: {exc}", file=sys.stderr)
        return 2
    with SimTimeBar(scenario.duration_s, "hfv sim", quiet=args.quiet) as bar:
        result = simulate(scenario, args.controller, config,
                          progress=bar.at if bar.shown else None)
    if args.json:
        print(json.dumps(result))
    else:
        print(json.dumps(result, indent=2))
    if result["lost"] is not None:
        print(f"hfv sim: vehicle lost at t={result['sim_time_s']:.3f}s: {result['lost']}",
              file=sys.stderr)
        return EXIT_VEHICLE_LOST
    return 0


if __name__ == "__main__":
    sys.exit(main())
