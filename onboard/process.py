"""``hfv onboard`` / ``python -m onboard``: the flight computer over UDP (docs/protocol.md).

The imperative shell around :class:`onboard.flight_computer.FlightComputer`. HIL link: it
sends HEARTBEAT to the plant (which learns its address from it), answers every sensor frame
with exactly one HIL_ACTUATOR_CONTROLS stamped with the frame's time, sent before the frame
is processed (it carries the command computed from the frames before: one frame of command
latency, docs/protocol.md §5). Telemetry link: it sends HEARTBEAT, its telemetry
(DEBUG_FLOAT_ARRAY "onboard", NAMED_VALUE_FLOAT of the twin) and forwards, unchanged, every
sensor packet it received and every command it sent, so the ground log holds the measured
data: one datagram per frame, after the frame's work. A frame that cannot be decoded is
answered all the same and adds nothing to the estimate (a logged hold), never a crash. It
never sees the plant's truth: it is given a mission (JSON, :class:`hil.mission.Mission`), not
a scenario.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import signal
import sys
import time
from pathlib import Path

from hil import wire
from hil.arguments import finite_number, positive_integer, writable_file
from hil.link import MavEndpoint, parse_address
from hil.mission import Mission
from hil.parameters import AeroCoefficients, nominal
from onboard.controllers import CONTROLLER_NAMES, make_controller
from onboard.flight_computer import FlightComputer, FlightComputerConfig, configure
from onboard.gcs import GcsService

FRAME_TYPES = ("HIL_SENSOR", "ODOMETRY", "ACTUATOR_OUTPUT_STATUS")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hfv onboard", description="HFV flight computer over UDP")
    p.add_argument("--plant", type=parse_address, default=(wire.DEFAULT_HOST, wire.HIL_PORT),
                   help="the plant's HIL link")
    p.add_argument("--bind", type=parse_address, default=(wire.DEFAULT_HOST, 0),
                   help="local address of the HIL link")
    p.add_argument("--ground", type=parse_address, default=(wire.DEFAULT_HOST, wire.TELEMETRY_PORT),
                   help="the ground station's telemetry port")
    p.add_argument("--mission", default=None,
                   help="mission JSON (hil.mission.Mission); default: the paper's commands")
    p.add_argument("--controller", default="dt-mpsp", choices=CONTROLLER_NAMES)
    p.add_argument("--oracle", default=None,
                   help="oracle-mpsp only: JSON {fault_time_s, aero: [12 coefficients]}, the "
                        "true post-fault model handed over by the evaluator")
    p.add_argument("--loe-fault-time", type=finite_number("--loe-fault-time", non_negative=True),
                   default=None,
                   help="loe-ftc only: when the fault is declared, s")
    p.add_argument("--twin-model", default=None, help="twin model structure file")
    p.add_argument("--excitation-deg", type=finite_number("--excitation-deg", non_negative=True),
                   default=None)
    p.add_argument("--idle-timeout", type=finite_number("--idle-timeout", positive=True),
                   default=5.0,
                   help="exit when no frame arrived for this long after the first, s")
    p.add_argument("--telemetry-every", type=positive_integer("--telemetry-every"), default=1,
                   help="send the onboard telemetry every N control updates")
    p.add_argument("--summary", type=writable_file("--summary"), default=None,
                   help="write the summary (counters, answer latency, frame work) here at exit")
    p.add_argument("--quiet", action="store_true")
    return p


def _controller(args, mission: Mission):
    kwargs = {"altitude_ft": mission.initial.altitude_ft, "speed_fps": mission.initial.speed_fps}
    vehicle = nominal()
    if args.controller == "oracle-mpsp":
        if not args.oracle:
            raise ValueError("oracle-mpsp needs --oracle FILE (the true post-fault model)")
        data = json.loads(Path(args.oracle).read_text())
        kwargs["true_vehicle"] = vehicle.with_aero(AeroCoefficients.from_array(data["aero"]))
        kwargs["fault_time_s"] = data.get("fault_time_s")
    if args.controller == "loe-ftc" and args.loe_fault_time is not None:
        kwargs["fault_time_s"] = args.loe_fault_time
    return make_controller(args.controller, vehicle, **kwargs)


class FrameTiming:
    """Wall-clock times of each frame in the process (``time.perf_counter``, s):

    * answer latency: from the poll that returned the frame to the answer handed to the OS
      (the flight computer's share of the plant's wait; it includes neither the two socket
      hops nor, for a frame that queued behind the previous frame's work, that wait: see
      ``queued``);
    * work: the frame's :meth:`FlightComputer.update` (estimator, twin, every 5th frame the
      twin solve and the MPSP), done after the answer;
    * queued: frames found already waiting when the previous frame's work ended (their
      answer waited for that work). In lockstep that is every frame whose predecessor's work
      outlasted the plant's step, which runs meanwhile; in realtime, a work longer than a
      frame period, or a process that did not get the CPU in time.
    """

    def __init__(self):
        self.answer_s: list[float] = []
        self.work_s: list[float] = []
        self.queued = 0

    def add(self, received: float, answered: float, done: float) -> None:
        self.answer_s.append(answered - received)
        self.work_s.append(done - answered)

    def summary(self) -> dict:
        from hil.evaluation import percentiles_ms

        return {"answer_latency_ms": percentiles_ms(self.answer_s),
                "frame_work_ms": percentiles_ms(self.work_s), "queued_frames": self.queued}


class OnboardProcess:
    def __init__(self, args: argparse.Namespace):
        mission = (Mission.from_dict(json.loads(Path(args.mission).read_text()))
                   if args.mission else Mission("paper", 30.0))
        config = FlightComputerConfig(controller=args.controller)
        config = configure(config, args.excitation_deg, args.twin_model)
        self.args = args
        self.computer = FlightComputer(mission, config, controller=_controller(args, mission),
                                       clock=time.perf_counter)
        self.hil = MavEndpoint(wire.ONBOARD, bind=args.bind, remote=args.plant,
                               link_id=wire.HIL_LINK_ID)
        self.telemetry = MavEndpoint(wire.ONBOARD, bind=(args.bind[0], 0), remote=args.ground,
                                     link_id=wire.TELEMETRY_LINK_ID)
        self.stop = False
        self.counts = {"frames": 0, "answers": 0, "bad_frames": 0, "telemetry": 0}
        self.timing = FrameTiming()
        self._updates_sent = 0
        self.gcs = GcsService(self.computer, args)  # the vehicle a GCS talks to (onboard/gcs.py)

    def _answer(self, pending: list, received: float) -> None:
        """One frame, in this order: (1) the answer to the plant, the command computed from
        the frames before this one (:meth:`FlightComputer.answer`), so that no estimator,
        twin or MPSP work can delay it; (2) the frame's work (:meth:`FlightComputer.update`),
        the 50 Hz twin solve and MPSP included; (3) one datagram to the ground: the frame's
        packets forwarded byte for byte, the answer, and the telemetry of this update.
        ``received``: ``time.perf_counter()`` when the poll returned the frame."""
        sensor = pending[-1]
        self.counts["frames"] += 1
        msg = wire.encode_actuator_command(self.computer.answer(int(sensor.time_usec)))
        self.hil.send(msg)
        answered = time.perf_counter()
        self.counts["answers"] += 1
        # forwarded unchanged (a datagram may hold several packets, docs/protocol.md §1)
        parts = [m.get_msgbuf() for m in pending]
        parts.append(msg.get_msgbuf())
        try:
            frame = wire.decode_sensor_frame(pending)
        except wire.WireError as exc:
            frame = None  # answered with the command in force all the same: a logged hold
            self.counts["bad_frames"] += 1
            parts += [self.telemetry.codec.pack(m)
                      for m in self.gcs.statustext(f"bad frame held: {exc}")]
        if frame is not None:
            self.computer.update(frame)
        done = time.perf_counter()
        self.timing.add(received, answered, done)
        updates = self.computer.counters.control_updates
        if self.computer.telemetry is not None and updates != self._updates_sent \
                and updates % self.args.telemetry_every == 0:
            self._updates_sent = updates
            t = self.computer.telemetry
            parts.append(self.telemetry.codec.pack(wire.encode_onboard(t)))
            if updates % 10 == 0:
                parts += [self.telemetry.codec.pack(m)
                          for m in wire.encode_onboard_named_values(t)]
            self.counts["telemetry"] += 1
        self.telemetry.send_raw(b"".join(parts))

    def run(self) -> None:
        pending: list = []
        last_frame = None
        while not self.stop:
            now = time.monotonic()
            # the HEARTBEAT first of all (the plant waits to hear it before frame 0)
            self._send_streams(self.gcs.due(now))
            if last_frame is not None and now - last_frame > self.args.idle_timeout:
                break
            # what is already waiting arrived during the last frame's work (or before): it
            # queued behind it; otherwise wait for the next datagram
            messages = self.hil.poll(0.0)
            queued = bool(messages) and last_frame is not None
            if not messages:
                messages = self.hil.poll(0.2)
            received = time.perf_counter()
            for msg in messages:
                if msg.get_type() not in FRAME_TYPES:
                    continue
                pending.append(msg)
                if msg.get_type() == "HIL_SENSOR":
                    self.timing.queued += queued
                    last_frame = time.monotonic()
                    self._answer(pending, received)
                    pending = []
                    received = time.perf_counter()  # the next frame of the batch waited
                    queued = True  # for this one's work
            # the ground station's requests and the GCS streams, never blocking
            for msg in self.telemetry.poll(0.0):
                self.telemetry.send_many(self.gcs.handle(msg))

    def _send_streams(self, messages: list) -> None:
        """The ground-station streams due (:meth:`GcsService.due`), one datagram. Its
        HEARTBEAT is also the HIL link's (the plant learns and keeps its peer from it): one
        packet, one sequence number of (1, 1), on both links, so the ground sees every number
        of this source (docs/protocol.md §2)."""
        if not messages:
            return
        packets = [self.telemetry.codec.pack(m) for m in messages]
        self.telemetry.send_raw(b"".join(packets))
        for msg, packet in zip(messages, packets):
            if msg.get_type() == "HEARTBEAT":
                self.hil.send_raw(packet)

    def summary(self) -> dict:
        c = self.computer.counters
        from hil.evaluation import percentiles_ms

        return {**self.counts, "control_updates": c.control_updates, "holds": c.holds,
                "mpsp_failures": c.mpsp_failures, "mpsp_solve_ms": percentiles_ms(c.solve_times_s),
                **self.timing.summary(),
                "hil_link": dataclasses.asdict(self.hil.counters),
                "gcs": dataclasses.asdict(self.gcs.counters)}

    def close(self) -> None:
        self.hil.close()
        self.telemetry.close()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        process = OnboardProcess(args)
    except (ValueError, OSError, KeyError) as exc:
        print(f"hfv onboard: {exc}", file=sys.stderr)
        return 2

    def _stop(signum, _frame):
        process.stop = True

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    try:
        process.run()
    finally:
        process.close()
    summary = process.summary()
    if args.summary:
        Path(args.summary).write_text(json.dumps(summary, indent=2))
    if not args.quiet:
        print(json.dumps(summary), file=sys.stderr)
    return 0
