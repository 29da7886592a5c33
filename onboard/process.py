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
a scenario. Each ``--gcs udp:HOST:PORT`` adds a GCS link (:class:`GcsLink`, docs/protocol.md
§7): the ground-station streams and answers to that GCS, on that link's own counter.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import signal
import sys
import time
from pathlib import Path

from hil import wire
from hil.arguments import finite_number, positive_integer, writable_file
from hil.link import MavEndpoint, SequenceRegistry, parse_address
from hil.mission import Mission
from hil.pacing import RT_PRIORITY_MAX, IdleCollector, use_realtime_scheduling
from hil.parameters import AeroCoefficients, nominal
from onboard.controllers import CONTROLLER_NAMES, make_controller
from onboard.flight_computer import FlightComputer, FlightComputerConfig, configure
from onboard.gcs import GcsService

#: After the plant's end notice: how long the rest of its burst is read and forwarded, s.
END_LINGER_S = 0.1
FRAME_TYPES = ("HIL_SENSOR", "ODOMETRY", "ACTUATOR_OUTPUT_STATUS")


def gcs_address(text: str):
    """``udp:HOST:PORT`` (MAVProxy's spelling; ``udpout:`` too) or ``HOST:PORT`` → (host, port)
    of a GCS that listens there (``mavproxy.py --master udpin:HOST:PORT``)."""
    for prefix in ("udpout:", "udp:"):
        if str(text).startswith(prefix):
            text = str(text)[len(prefix):]
            break
    address = parse_address(text)
    if address[1] == 0:
        raise argparse.ArgumentTypeError(f"--gcs needs the GCS's port, got {text!r}")
    return address


#: NAMED_VALUE_FLOAT of the twin to a --gcs link: at most this often (wall clock, Hz).
GCS_NAMED_RATE_HZ = 4.0


class GcsLink:
    """One ground station attached with ``--gcs`` (docs/protocol.md §7): a socket of its own
    that sends to it and hears its requests. The flight computer's (1, 1) packets on it count
    on this link's own counter (as an autopilot numbers each MAVLink channel), since it gets a
    subset of the telemetry link: HEARTBEAT, the ground-station streams, the twin's
    NAMED_VALUE_FLOAT at :data:`GCS_NAMED_RATE_HZ`, STATUSTEXT and the answers to its
    requests; with ``everything`` also the plant's forwarded HIL stream (byte for byte, its
    every packet: no gap in (1, 25)), the answers and the onboard telemetry."""

    def __init__(self, address, bind_host: str, everything: bool):
        self.address = address
        self.everything = everything
        self.endpoint = MavEndpoint(wire.ONBOARD, bind=(bind_host, 0), remote=address,
                                    link_id=wire.TELEMETRY_LINK_ID, sequences=SequenceRegistry(),
                                    name=f"GCS link to {address[0]}:{address[1]}")
        self._parts: list[bytes] = []
        self.named_due = 0.0

    def own(self, messages) -> None:
        """Messages of the flight computer, packed on this link's counter (with the next
        :meth:`flush`)."""
        for m in messages:
            try:
                self._parts.append(self.endpoint.codec.pack(m))
            except wire.WireError:
                pass  # the telemetry link counted and said it (telemetry_dropped)

    def forwarded(self, raw: list[bytes]) -> None:
        if self.everything:
            self._parts += raw

    def flush(self) -> None:
        if self._parts:
            self.endpoint.send_raw(b"".join(self._parts))
            self._parts = []

    def close(self) -> None:
        self.endpoint.close()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hfv onboard", description="The flight computer: estimator, "
                                "digital twin and controller, flown over UDP (docs/protocol.md).")
    p.add_argument("--plant", type=parse_address, default=(wire.DEFAULT_HOST, wire.HIL_PORT),
                   help="the plant's HIL link")
    p.add_argument("--bind", type=parse_address, default=(wire.DEFAULT_HOST, 0),
                   help="local address of the HIL link")
    p.add_argument("--ground", type=parse_address, default=(wire.DEFAULT_HOST, wire.TELEMETRY_PORT),
                   help="the ground station's telemetry port")
    p.add_argument("--gcs", type=gcs_address, action="append", default=[], metavar="udp:HOST:PORT",
                   help="also send the ground-station streams to this GCS (MAVProxy, QGC) and "
                        "answer its requests; repeatable (docs/protocol.md §7)")
    p.add_argument("--gcs-all", action="store_true",
                   help="send the --gcs links everything the telemetry link carries, the 250 Hz "
                        "forwarded sensor stream included")
    p.add_argument("--mission", default=None,
                   help="mission JSON (hil.mission.Mission); default: the paper's commands")
    p.add_argument("--controller", default="dt-mpsp", choices=CONTROLLER_NAMES,
                   help="the flight computer's controller (default dt-mpsp)")
    p.add_argument("--oracle", default=None,
                   help="oracle-mpsp only: JSON {fault_time_s, aero: [12 coefficients]}, the "
                        "true post-fault model handed over by the evaluator")
    p.add_argument("--loe-fault-time", type=finite_number("--loe-fault-time", non_negative=True),
                   default=None,
                   help="loe-ftc only: when the fault is declared, s")
    p.add_argument("--twin-model", default=None, metavar="FILE|NAME",
                   help="twin model structure: a file (TOML/JSON) or a packaged model's "
                        "name (pitch_damping, elevator_delay)")
    p.add_argument("--excitation-deg", type=finite_number("--excitation-deg", non_negative=True),
                   default=None,
                   help="elevator multisine amplitude per component, degrees (default: the "
                        "flight computer's)")
    p.add_argument("--idle-timeout", type=finite_number("--idle-timeout", positive=True),
                   default=5.0,
                   help="exit when no frame arrived for this long after the first, s")
    p.add_argument("--telemetry-every", type=positive_integer("--telemetry-every"), default=1,
                   help="send the onboard telemetry every N control updates")
    p.add_argument("--rt-priority", type=positive_integer("--rt-priority", minimum=0,
                                                          maximum=RT_PRIORITY_MAX),
                   default=0, metavar="N",
                   help="run under real-time scheduling, SCHED_FIFO priority N (1-99; 0, the "
                        "default: off); needs CAP_SYS_NICE or an rtprio limit (ulimit -r), "
                        "else it says so and runs at normal priority")
    p.add_argument("--summary", type=writable_file("--summary"), default=None,
                   help="write the summary (counters, answer latency, frame work) here at exit")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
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
        from hil.evaluation import DurationStatistics

        # fixed memory (running statistics, not per-frame lists: issue 12 §5)
        self.answer_s = DurationStatistics()
        self.work_s = DurationStatistics()
        self.queued = 0

    def add(self, received: float, answered: float, done: float) -> None:
        self.answer_s.add(answered - received)
        self.work_s.add(done - answered)

    def summary(self) -> dict:
        from hil.evaluation import percentiles_ms

        return {"answer_latency_ms": percentiles_ms(self.answer_s),
                "frame_work_ms": percentiles_ms(self.work_s), "queued_frames": self.queued}


#: A frame is accepted when its time is the expected next step: more than the last accepted
#: frame's time and at most this many frame periods after it (the frames between were lost);
#: the same time is a retransmission (answered again, not processed again); anything else
#: (earlier, further ahead, 2^64 - 1 µs) is counted in ``bad_time`` and ignored.
MAX_FRAME_GAP = 250  # 1 s of 4 ms frames
#: ... unless that many frames in a row, each one period after the one before, all arrive
#: out of that bound from the plant: its clock jumped (a realtime link down for more than
#: MAX_FRAME_GAP frames), and the flight computer resynchronises on it (``resyncs``). Forward
#: only: the clock never goes back.
RESYNC_FRAMES = 25
#: Until the first frame arrives, HEARTBEAT goes to the plant this often (s; then 1 Hz), so a
#: restarted flight computer is heard as soon as the plant lets it rejoin.
FAST_HEARTBEAT_S = 0.1
#: Exit code when the plant fell silent without its end-of-flight notice (docs/protocol.md §6).
EXIT_PLANT_LOST = 3
#: STATUSTEXT notes sent to the ground for ignored frames, at most (the rest are counted).
MAX_NOTES = 10


class OnboardProcess:
    def __init__(self, args: argparse.Namespace):
        mission = (Mission.from_dict(json.loads(Path(args.mission).read_text()))
                   if args.mission else Mission("paper", 30.0))
        config = FlightComputerConfig(controller=args.controller)
        config = configure(config, args.excitation_deg, args.twin_model)
        self.args = args
        self.mission = mission
        self.computer = FlightComputer(mission, config, controller=_controller(args, mission),
                                       clock=time.perf_counter)
        self.period_us = config.frame_period_us
        self.duration_us = round(mission.duration_s * 1e6)
        # the HIL link's peer is the plant it was started with: datagrams from anywhere
        # else are counted (hil_link.foreign) and ignored
        self.hil = MavEndpoint(wire.ONBOARD, bind=args.bind, remote=args.plant,
                               link_id=wire.HIL_LINK_ID, peer_only=True, name="HIL link")
        self.telemetry = MavEndpoint(wire.ONBOARD, bind=(args.bind[0], 0), remote=args.ground,
                                     link_id=wire.TELEMETRY_LINK_ID, name="telemetry link")
        self.gcs_links = [GcsLink(a, args.bind[0], args.gcs_all) for a in args.gcs]
        self.stop = False
        self.counts = {"frames": 0, "answers": 0, "bad_frames": 0, "telemetry": 0,
                       "retransmissions": 0, "bad_time": 0, "lost_frames": 0, "resyncs": 0,
                       "stray": 0, "telemetry_dropped": 0}
        self.timing = FrameTiming()
        # the cyclic garbage collector runs after a frame's work, not in it (hil/pacing.py)
        self.collector = IdleCollector()
        self.scheduling = "normal (SCHED_OTHER)"  # --rt-priority: what was obtained
        self._updates_sent = 0
        self.gcs = GcsService(self.computer, args)  # the vehicle a GCS talks to (onboard/gcs.py)
        self._last_t_us: int | None = None  # the last frame processed
        self._last_answer: bytes | None = None  # its answer, as sent
        self._resync_t_us: int | None = None  # the last out-of-bound frame, and how many
        self._resync_run = 0  # in a row were each one period after the one before
        self._forward: list[bytes] = []  # the plant's other packets, for the ground
        self._notes = 0
        self._last_command = None  # the last command answered (an ActuatorCommand)
        self.plant_ended: str | None = None  # the plant's end-of-flight notice
        self.exit_reason: str | None = None

    def _note(self, text: str) -> None:
        """A STATUSTEXT to the ground (with the next datagram), at most MAX_NOTES."""
        if self._notes >= MAX_NOTES:
            return
        self._notes += 1
        self._forward += [self.telemetry.codec.pack(m) for m in wire.encode_statustext(text[:50])]
        for g in self.gcs_links:
            g.own(wire.encode_statustext(text[:50]))

    def _frame_time_ok(self, t_us: int) -> bool:
        """Is ``t_us`` the expected next step (docs/protocol.md §5)? Counts when not."""
        last = self._last_t_us
        if last is None:
            if 0 <= t_us <= self.duration_us:
                return True
        elif last < t_us <= last + MAX_FRAME_GAP * self.period_us:
            self.counts["lost_frames"] += (t_us - last) // self.period_us - 1
            self._resync_run = 0
            return True
        elif t_us > last:
            # out of bound ahead: a resynchronisation only after RESYNC_FRAMES in a row
            run = self._resync_t_us is not None and t_us == self._resync_t_us + self.period_us
            self._resync_run = self._resync_run + 1 if run else 1
            self._resync_t_us = t_us
            if self._resync_run >= RESYNC_FRAMES and t_us <= self.duration_us:
                self.counts["resyncs"] += 1
                self._resync_run = 0
                self._note(f"frame clock resynchronised at {t_us} us")
                return True
        self.counts["bad_time"] += 1
        expected = "any in the mission" if last is None else f"after {last}"
        self._note(f"frame at {t_us} us ignored: {expected}")
        return False

    def _answer(self, pending: list, received: float) -> None:
        """One frame, in this order: (1) the answer to the plant, the command computed from
        the frames before this one (:meth:`FlightComputer.answer`), so that no estimator,
        twin or MPSP work can delay it; (2) the frame's work (:meth:`FlightComputer.update`),
        the 50 Hz twin solve and MPSP included; (3) one datagram to the ground: the frame's
        packets forwarded byte for byte, the answer, and the telemetry of this update.
        ``received``: ``time.perf_counter()`` when the poll returned the frame.

        A frame whose time is the last one's is a retransmission: it is answered again with
        the same bytes and not processed again; a frame whose time is not the expected next
        step is counted and ignored (no answer, no effect on the clock)."""
        sensor = pending[-1]
        t_us = int(sensor.time_usec)
        if t_us == self._last_t_us:
            self.counts["retransmissions"] += 1
            self.hil.send_raw(self._last_answer)
            return
        if not self._frame_time_ok(t_us):
            return
        self._last_t_us = t_us
        # the frame's own messages: stamped with its time, one of each kind, the latest;
        # anything else that came before it (a stray ODOMETRY) is forwarded, not fused
        own: dict[str, object] = {}
        for m in pending[:-1]:
            if m.time_usec == t_us:
                own[m.get_type()] = m
        self.counts["stray"] += len(pending) - 1 - len(own)
        self.counts["frames"] += 1
        msg = self._encode_answer(self.computer.answer(t_us))
        self.hil.send(msg)
        self._last_answer = self.hil.last_datagram
        answered = time.perf_counter()
        self.counts["answers"] += 1
        # forwarded unchanged (a datagram may hold several packets, docs/protocol.md §1)
        parts, self._forward = self._forward, []
        parts += [m.get_msgbuf() for m in pending]
        parts.append(msg.get_msgbuf())
        for g in self.gcs_links:
            if g.everything:
                g.forwarded([m.get_msgbuf() for m in pending])
                g.own([self._encode_answer(self._last_command)])
        try:
            frame = wire.decode_sensor_frame([*own.values(), sensor])
        except wire.WireError as exc:
            frame = None  # answered with the command in force all the same: a logged hold
            self.counts["bad_frames"] += 1
            parts += [self.telemetry.codec.pack(m)
                      for m in self.gcs.statustext(f"bad frame held: {exc}")]
            for g in self.gcs_links:
                g.own(self.gcs.statustext(f"bad frame held: {exc}"))
        if frame is not None:
            self.computer.update(frame)
        done = time.perf_counter()
        self.timing.add(received, answered, done)
        updates = self.computer.counters.control_updates
        if self.computer.telemetry is not None and updates != self._updates_sent \
                and updates % self.args.telemetry_every == 0:
            self._updates_sent = updates
            parts += self._telemetry_packets(self.computer.telemetry, updates % 10 == 0)
            for g in self.gcs_links:
                if g.everything:  # what the telemetry link got, on this link's counter
                    g.own([wire.encode_onboard(self.computer.telemetry)])
                    if updates % 10 == 0:
                        g.own(wire.encode_onboard_named_values(self.computer.telemetry))
        self.telemetry.send_raw(b"".join(parts))
        for g in self.gcs_links:
            g.flush()

    def _encode_answer(self, command):
        """HIL_ACTUATOR_CONTROLS of ``command``; a command outside the channels' ranges is
        clamped into them (NaN: the last command answered, else 0), counted in
        ``answers_clamped`` and said in a STATUSTEXT: the frame is answered all the same."""
        try:
            msg = wire.encode_actuator_command(command)
        except wire.WireError as exc:
            self.counts["answers_clamped"] = self.counts.get("answers_clamped", 0) + 1
            self._note(f"answer clamped: {exc}")
            last = self._last_command
            phi = command.phi if math.isfinite(command.phi) else (last.phi if last else 0.0)
            de = (command.elevator if math.isfinite(command.elevator)
                  else (last.elevator if last else 0.0))
            command = dataclasses.replace(
                command, phi=min(max(phi, 0.0), wire.PHI_FULL_SCALE),
                elevator=min(max(de, -wire.ELEVATOR_FULL_SCALE), wire.ELEVATOR_FULL_SCALE))
            msg = wire.encode_actuator_command(command)
        self._last_command = command
        return msg

    def _telemetry_packets(self, t, named: bool) -> list[bytes]:
        """The packed telemetry of one update; a value outside its wire range drops the
        message (counted in ``telemetry_dropped``, said in a STATUSTEXT), never raises."""
        try:
            messages = [wire.encode_onboard(t)]
            if named:
                messages += wire.encode_onboard_named_values(t)
            packets = [self.telemetry.codec.pack(m) for m in messages]
        except wire.WireError as exc:
            self.counts["telemetry_dropped"] += 1
            return [self.telemetry.codec.pack(m)
                    for m in wire.encode_statustext(f"telemetry dropped: {exc}"[:50])]
        self.counts["telemetry"] += 1
        return packets

    def _from_plant(self, msg) -> None:
        """A packet of the plant that is not part of a frame: forwarded to the ground byte
        for byte; the plant's end-of-flight HEARTBEAT (MAV_STATE_POWEROFF) ends the run."""
        self._forward.append(msg.get_msgbuf())
        for g in self.gcs_links:
            g.forwarded([msg.get_msgbuf()])
        kind = msg.get_type()
        if kind == "HEARTBEAT" and msg.system_status == wire.mavlink.MAV_STATE_POWEROFF:
            self.plant_ended = "the plant ended the flight"
        elif kind == "STATUSTEXT" and self.plant_ended is None:
            text = msg.text.decode("ascii", "replace") if isinstance(msg.text, bytes) \
                else str(msg.text)
            if text.startswith("flight over"):
                self.plant_ended = text

    def run(self) -> int:
        """The loop, until the plant's end notice (0), SIGINT/SIGTERM (0), or no frame for
        ``--idle-timeout`` after the first (the plant lost: :data:`EXIT_PLANT_LOST`)."""
        self.collector.start()
        try:
            return self._loop()
        finally:
            self.collector.stop()

    def _loop(self) -> int:
        pending: list = []
        last_frame = None
        heartbeat_due = 0.0
        while not self.stop and self.plant_ended is None:
            now = time.monotonic()
            if now >= heartbeat_due:
                # the vehicle's HEARTBEAT (onboard/gcs.py): one packet, one sequence number of
                # (1, 1), on both links, so the ground sees every number of this source
                # (docs/protocol.md §2); every 0.1 s until the first frame (a rejoin, §6)
                packet = self.telemetry.codec.pack(self.gcs.heartbeat())
                self.hil.send_raw(packet)
                self.telemetry.send_raw(packet)
                for g in self.gcs_links:
                    g.own([self.gcs.heartbeat()])
                heartbeat_due = now + (1.0 if last_frame is not None else FAST_HEARTBEAT_S)
            self._send_streams(self.gcs.due(now))
            if last_frame is not None and now - last_frame > self.args.idle_timeout:
                self.exit_reason = (f"the plant is lost: no frame for "
                                    f"{self.args.idle_timeout:g} s and no end-of-flight notice")
                return EXIT_PLANT_LOST
            # what is already waiting arrived during the last frame's work (or before): it
            # queued behind it; otherwise wait for the next datagram
            messages = self.hil.poll(0.0)
            queued = bool(messages) and last_frame is not None
            if not messages:
                messages = self.hil.poll(0.2 if last_frame is not None else FAST_HEARTBEAT_S)
            received = time.perf_counter()
            for msg in messages:
                if msg.get_type() not in FRAME_TYPES:
                    self._from_plant(msg)
                    continue
                pending.append(msg)
                if msg.get_type() == "HIL_SENSOR":
                    self.timing.queued += queued
                    last_frame = time.monotonic()
                    self._answer(pending, received)
                    pending = []
                    received = time.perf_counter()  # the next frame of the batch waited
                    queued = True  # for this one's work
            if len(pending) > 8:  # frame parts with no HIL_SENSOR after them: strays
                self.counts["stray"] += len(pending)
                self._forward += [m.get_msgbuf() for m in pending]
                for g in self.gcs_links:
                    g.forwarded([m.get_msgbuf() for m in pending])
                pending = []
            if self._forward:
                self.telemetry.send_raw(b"".join(self._forward))
                self._forward = []
            # the ground station's requests, never blocking
            for msg in self.telemetry.poll(0.0):
                self.telemetry.send_many(self.gcs.handle(msg))
            self._serve_gcs_links(now)
            # the frames of this poll are answered and their work done: the next frame is
            # about a frame period away, the time to collect garbage (hil/pacing.py)
            self.collector.collect_if_due()
        if self.plant_ended is not None:
            self._forward_end_notices()
        return 0

    def _forward_end_notices(self, linger_s: float = END_LINGER_S) -> None:
        """The plant sends its end notice several times in a burst (docs/protocol.md §6);
        the first ends the loop. What is left of the burst is read for ``linger_s`` and
        forwarded, so the ground's log holds every packet of the plant's HIL stream (its
        per-source loss count stays 0 on a clean flight)."""
        deadline = time.monotonic() + linger_s
        while (remaining := deadline - time.monotonic()) > 0.0:
            for msg in self.hil.poll(remaining):
                if msg.get_type() not in FRAME_TYPES:
                    self._forward.append(msg.get_msgbuf())
                    for g in self.gcs_links:
                        g.forwarded([msg.get_msgbuf()])
        if self._forward:
            self.telemetry.send_raw(b"".join(self._forward))
            self._forward = []
        for g in self.gcs_links:
            g.flush()

    def _serve_gcs_links(self, now: float) -> None:
        """Each --gcs link: the twin's NAMED_VALUE_FLOAT when due, the answers to what it
        sent, then one datagram of what waits."""
        for g in self.gcs_links:
            t = self.computer.telemetry
            if t is not None and now >= g.named_due and not g.everything:
                g.named_due = now + 1.0 / GCS_NAMED_RATE_HZ
                try:
                    g.own(wire.encode_onboard_named_values(t))
                except wire.WireError:
                    pass  # counted on the telemetry link (telemetry_dropped)
            for msg in g.endpoint.poll(0.0):
                g.own(self.gcs.handle(msg))
            g.flush()

    def _send_streams(self, messages: list) -> None:
        """The ground-station streams due (:meth:`GcsService.due`) but the HEARTBEAT (sent
        by the loop on both links), as one datagram."""
        messages = [m for m in messages if m.get_type() != "HEARTBEAT"]
        if messages:
            self.telemetry.send_raw(b"".join(self.telemetry.codec.pack(m) for m in messages))
            for g in self.gcs_links:
                g.own(messages)

    def summary(self) -> dict:
        c = self.computer.counters
        from hil.evaluation import percentiles_ms

        return {**self.counts, "control_updates": c.control_updates, "holds": c.holds,
                "mpsp_failures": c.mpsp_failures, "mpsp_solve_ms": percentiles_ms(c.solve_times_s),
                **self.timing.summary(), "gc": self.collector.summary(),
                "scheduling": self.scheduling,
                "plant_ended": self.plant_ended,
                "exit_reason": self.exit_reason,
                "hil_link": dataclasses.asdict(self.hil.counters),
                "gcs": dataclasses.asdict(self.gcs.counters)}

    def close(self) -> None:
        self.hil.close()
        self.telemetry.close()
        for g in self.gcs_links:
            g.close()


def _ignore_stop_signals() -> None:
    """Once the loop has ended the process is stopping anyway: a SIGINT/SIGTERM now (``hfv
    run`` stopping its children after a Ctrl-C that reached them too) must not kill it with
    -N during its last writes or the interpreter's shutdown, where Python restores the
    default handlers (a handler set to SIG_IGN is kept)."""
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, signal.SIG_IGN)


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
    applied, process.scheduling = use_realtime_scheduling(args.rt_priority)
    if args.rt_priority and (not applied or not args.quiet):
        print(f"[onboard] --rt-priority {args.rt_priority}: {process.scheduling}",
              file=sys.stderr, flush=True)
    try:
        code = process.run()
    finally:
        process.close()
        _ignore_stop_signals()
    summary = process.summary()
    if args.summary:
        Path(args.summary).write_text(json.dumps(summary, indent=2))
    if process.exit_reason is not None:
        print(f"hfv onboard: {process.exit_reason}", file=sys.stderr, flush=True)
    if not args.quiet:
        print(json.dumps(summary), file=sys.stderr)
    return code
