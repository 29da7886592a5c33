"""``hfv plant`` / ``python -m hil``: the plant emulator over UDP (docs/protocol.md).

The imperative shell around :class:`hil.plant.Plant`: sockets, wall clock, argv and MAVLink
live here and in :mod:`hil.link` / :mod:`hil.wire`. The loop has the house shape: read what
arrived, decode, hand to the core, step, encode, send, log; SIGINT/SIGTERM stop it cleanly;
sockets close in ``finally``.

Lockstep (default), as PX4 does it: the plant sends the sensor frame at simulation time t;
the flight computer answers with exactly one HIL_ACTUATOR_CONTROLS stamped t; then the
plant steps. Before frame 0 the plant waits (up to ``--connect-timeout``) to hear the flight
computer; once heard, every frame waits for its answer as long as it takes: the same frame
(the same bytes) is retransmitted every ``--retransmit-after`` seconds (0.025) without an answer
(loss changes the wall time, not the flight), and a watchdog (``--watchdog``, 10 s without an
answer) ends the flight with its reason and exit code 3. The HIL link has one peer: the
sender of the first HEARTBEAT; datagrams from anywhere else are counted (``foreign``) and
ignored; a new HEARTBEAT sender replaces the peer only after the peer has been silent for
:data:`PEER_LOST_S` (a restarted flight computer rejoins). A peer silent that long is
reported at once (stderr and STATUSTEXT). If no flight computer was heard, the plant
freewheels (paced by the wall clock, holding the trim command) until the first answer, then
locksteps. ``--realtime`` paces frames by the wall clock (× ``--speed``): each frame waits
for its own answer only until the next frame is due; without it (a missing answer) the plant
flies the newest late answer received, or holds the last command. At its end the plant tells
its peers the flight is over (HEARTBEAT with system_status MAV_STATE_POWEROFF and a
STATUSTEXT, docs/protocol.md §6). A vehicle lost (its state non-finite or outside the
envelope of :func:`hil.plant.loss_of_vehicle`) ends the flight there too, with exit code 3,
a STATUSTEXT and the reason in the end notice and the summary (``lost``).
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import signal
import sys
import time
from dataclasses import asdict, dataclass, field

from hil import wire
from hil.arguments import finite_number, positive_integer, writable_file
from hil.evaluation import DurationStatistics, TrackingStatistics, percentiles_ms
from hil.faults import UnsupportedFault
from hil.link import MavEndpoint, load_key, parse_address
from hil.pacing import RT_PRIORITY_MAX, IdleCollector, LagHistogram, use_realtime_scheduling
from hil.plant import Plant, PlantError
from hil.scenario import MAX_DURATION_S, ScenarioError, load_scenario


@dataclass
class LoopCounters:
    """What the plant loop counted (all also sent as NAMED_VALUE_INT, docs/protocol.md)."""

    frames_sent: int = 0
    answers: int = 0  # on-time answers used
    late: int = 0  # answers stamped with an earlier frame (ignored)
    missing: int = 0  # frames stepped without an answer after lockstep began
    rejected: int = 0  # decodable messages refused (NaN / out-of-range controls, bad time)
    freewheel_frames: int = 0  # frames stepped before the first answer
    commands_accepted: int = 0
    commands_denied: int = 0
    commands_unsupported: int = 0
    retransmitted: int = 0  # lockstep frames sent again for want of an answer
    duplicate_answers: int = 0  # further answers to a frame that was sent again (ignored)
    encode_errors: int = 0  # messages the plant could not encode (dropped)
    peer_lost: int = 0  # times the flight computer fell silent for PEER_LOST_S
    peer_rejoined: int = 0  # times a (restarted) flight computer took the link over
    worst_lag_s: float = 0.0  # realtime mode: how far behind the wall clock the loop fell
    notes: list[str] = field(default_factory=list)


#: The flight computer is reported lost after this long without a packet from it, and only
#: then may a new HEARTBEAT sender take the HIL link over (wall clock, s).
PEER_LOST_S = 1.0
#: Exit code of a flight ended early by the plant itself (the watchdog, an unencodable frame).
EXIT_FLIGHT_ABORTED = 3
#: How many times the end-of-flight notice is sent (a lossy link may drop one).
END_NOTICE_REPEATS = 5
#: Before frame 0, the plant's HEARTBEAT on the command link every this many s (wall clock).
WAIT_HEARTBEAT_S = 0.25


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hfv plant", description="The plant emulator: the "
                                "vehicle, its sensors and faults, flown over UDP "
                                "(docs/protocol.md).")
    p.add_argument("--scenario", default="paper", help="scenario name or TOML path")
    p.add_argument("--hil-bind", type=parse_address, default=(wire.DEFAULT_HOST, wire.HIL_PORT),
                   help="HIL link: local address of the plant (port 0: let the OS choose)")
    p.add_argument("--onboard", type=parse_address, default=None,
                   help="HIL link: where sensor frames go until the flight computer is heard "
                        "(default: wait to hear it)")
    p.add_argument("--cmd-bind", type=parse_address, default=(wire.DEFAULT_HOST, wire.COMMAND_PORT),
                   help="command link: local address (fault injection, truth stream)")
    p.add_argument("--ground", type=parse_address, default=None,
                   help="command link: where truth goes before the ground station is heard")
    p.add_argument("--key-file", default=None, help="32-byte signing key of the command link")
    p.add_argument("--enable-injection", action="store_true",
                   help="accept MAV_CMD_INJECT_FAILURE (denied otherwise)")
    p.add_argument("--no-scenario-faults", action="store_true",
                   help="do not apply the scenario's scheduled faults (the ground injects them)")
    p.add_argument("--realtime", action="store_true", help="pace by the wall clock")
    p.add_argument("--speed", type=finite_number("--speed", positive=True), default=1.0,
                   help="realtime speed factor")
    p.add_argument("--rt-priority", type=positive_integer("--rt-priority", minimum=0,
                                                          maximum=RT_PRIORITY_MAX),
                   default=0, metavar="N",
                   help="run under real-time scheduling, SCHED_FIFO priority N (1-99; 0, the "
                        "default: off); needs CAP_SYS_NICE or an rtprio limit (ulimit -r), "
                        "else the plant says so and runs at normal priority")
    p.add_argument("--retransmit-after", type=finite_number("--retransmit-after", positive=True),
                   default=0.025,
                   help="lockstep: send the frame again after this many seconds without its "
                        "answer")
    p.add_argument("--watchdog", "--lockstep-timeout", dest="watchdog",
                   type=finite_number("--watchdog", positive=True, maximum=MAX_DURATION_S),
                   default=10.0,
                   help="lockstep: end the flight (exit 3) after this many seconds without an "
                        "answer to a frame (--lockstep-timeout: its former name)")
    p.add_argument("--await-commands", type=positive_integer("--await-commands", minimum=0),
                   default=0, metavar="N",
                   help="before frame 0, also wait (within --connect-timeout) until N commands "
                        "have been answered on the command link: hfv run sends its whole fault "
                        "schedule at start, so the flight does not depend on when it arrives")
    p.add_argument("--connect-timeout", type=finite_number("--connect-timeout",
                                                           non_negative=True), default=60.0,
                   help="seconds to wait to hear the flight computer before freewheeling")
    p.add_argument("--duration", type=finite_number("--duration", positive=True,
                                                    maximum=MAX_DURATION_S),
                   default=None,
                   help="simulated seconds to fly, s (default: the scenario's duration; at most "
                        "one day)")
    p.add_argument("--summary", type=writable_file("--summary"), default=None,
                   help="write a JSON summary here at exit")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    return p


class PlantProcess:
    """The running plant: one :class:`Plant`, the HIL endpoint and the command endpoint."""

    def __init__(self, args: argparse.Namespace):
        scenario = load_scenario(args.scenario)
        if args.duration is not None:
            import dataclasses

            scenario = dataclasses.replace(scenario, duration_s=args.duration)
        self.args = args
        self.plant = Plant(scenario, apply_scheduled_faults=not args.no_scenario_faults)
        if not (math.isfinite(args.speed) and args.speed > 0):
            raise ValueError(f"--speed must be a positive number, got {args.speed}")
        if not (math.isfinite(args.watchdog) and args.watchdog > 0):
            raise ValueError(f"--watchdog must be a positive number of s, got {args.watchdog}")
        if not (math.isfinite(args.retransmit_after) and args.retransmit_after > 0):
            raise ValueError("--retransmit-after must be a positive number of s, got "
                             f"{args.retransmit_after}")
        if args.enable_injection and not args.key_file:
            raise ValueError("--enable-injection needs --key-file: the command link is signed")
        key = load_key(args.key_file) if args.key_file else None
        # The HIL link is unsigned: its peer is the sender of the first HEARTBEAT, replaced by
        # a new HEARTBEAT sender only once it has been silent for PEER_LOST_S; everything
        # from other addresses is counted as foreign and ignored.
        self.hil = MavEndpoint(wire.PLANT, bind=args.hil_bind, remote=args.onboard,
                               learn_remote=True, follow_peer=False, peer_message="HEARTBEAT",
                               link_id=wire.HIL_LINK_ID, peer_only=True,
                               rejoin_after_s=PEER_LOST_S, name="HIL link")
        # the command link's packets are (1, 27), its own component: each (system, component)
        # reaches the ground by one path (docs/protocol.md §2)
        self.cmd = MavEndpoint(wire.PLANT_COMMAND, bind=args.cmd_bind, remote=args.ground, key=key,
                               learn_remote=True, link_id=wire.COMMAND_LINK_ID,
                               name="command link")
        self.counters = LoopCounters()
        self.tracking = TrackingStatistics(scenario)
        self.wall_s = 0.0
        self._inbox: list = []
        self._latest_late = None  # realtime: the newest late answer not yet flown
        # fixed memory (running statistics, not per-frame lists: issue 12 §5)
        self._lags_s = DurationStatistics()  # paced frames: how late each went out, s
        self._waits_s = DurationStatistics()  # answered frames: frame sent → answer taken, s
        self._lag_histogram = LagHistogram()  # paced frames: how many went out how late
        # the cyclic garbage collector runs where the loop waits anyway (hil/pacing.py)
        self.collector = IdleCollector()
        self.scheduling = "normal (SCHED_OTHER)"  # --rt-priority: what was obtained
        self.stop = False
        self.failure: str | None = None  # why the plant ended the flight early
        self._trusted_commands = 0
        self.lockstep_started = False
        self._peer_is_lost = False
        self._peer_changes_seen = 0
        #: the times of the last frames sent again: a second answer to one is a duplicate
        self._retransmitted_t_us: collections.deque[int] = collections.deque(maxlen=8)
        self._last_status_us = -10**9
        self._text_id = 0  # STATUSTEXT id of the last chunked text (1..65535)
        self._unhandled: set[int] = set()  # command ids answered UNSUPPORTED (explained once)
        self._truth_every = max(1, round(1e6 / wire.TRUTH_RATE_HZ / self.plant.frame_period_us))

    # ---------------------------------------------------------------- command link
    def _service_command_link(self) -> None:
        for msg in self.cmd.poll(0.0):
            if msg.get_type() == "COMMAND_LONG":
                self._trusted_commands += 1  # passed signing: counts for --await-commands
                self._handle_command(msg, None)
        # Commands refused by signing (unsigned, wrong key, replayed) are never applied: the
        # sender is not trusted. They are answered DENIED, so the sender's log shows it.
        for reason, msg, address in self.cmd.take_refused():
            if msg.get_type() == "COMMAND_LONG":
                self._reply(msg, wire.MAV_RESULT_DENIED, f"untrusted sender ({reason})", address)

    def _handle_command(self, msg, address) -> None:
        if msg.command != wire.MAV_CMD_INJECT_FAILURE:
            # acked every time, explained once per command id (a GCS may repeat it each second)
            explain = msg.command not in self._unhandled
            self._unhandled.add(msg.command)
            self._reply(msg, wire.MAV_RESULT_UNSUPPORTED, f"command {msg.command} not handled",
                        address, explain)
            return
        if not self.args.enable_injection:
            self._reply(msg, wire.MAV_RESULT_DENIED, "fault injection is not enabled", address)
            return
        try:
            fault = wire.decode_fault_command(msg)
        except wire.WireError as exc:
            self._reply(msg, wire.MAV_RESULT_DENIED, f"invalid parameters: {exc}", address)
            return
        try:
            actions = wire.plant_fault_actions(fault)
            state = self.plant.faults
            for unit, type_, severity in actions:
                state = state.apply(unit, type_, severity)  # all or nothing
        except (wire.WireError, UnsupportedFault) as exc:
            self._reply(msg, wire.MAV_RESULT_UNSUPPORTED, str(exc), address)
            return
        activation_us = round(fault.activation_time_s * 1e6)
        if activation_us > self.plant.t_us:
            for unit, type_, severity in actions:
                self.plant.schedule(activation_us, unit, type_, severity)
            self._reply(msg, wire.MAV_RESULT_ACCEPTED,
                        f"{wire.fault_name(fault)} at {fault.activation_time_s:g} s", address)
            return
        for unit, type_, severity in actions:
            self.plant.inject(unit, type_, severity)
        late = (f" (late: due {fault.activation_time_s:g} s)" if activation_us > 0
                and activation_us < self.plant.t_us else "")
        self._reply(msg, wire.MAV_RESULT_ACCEPTED, wire.fault_name(fault) + late, address)

    def _reply(self, msg, result: int, text: str, address, explain: bool = True) -> None:
        name = {wire.MAV_RESULT_ACCEPTED: "commands_accepted", wire.MAV_RESULT_DENIED:
                "commands_denied"}.get(result, "commands_unsupported")
        setattr(self.counters, name, getattr(self.counters, name) + 1)
        ack = wire.encode_command_ack(msg.command, result, msg.get_srcSystem(),
                                      msg.get_srcComponent())
        self._text_id = self._text_id % 0xFFFF + 1
        texts = wire.encode_statustext(text, text_id=self._text_id) if explain else []
        if address is None:
            self.cmd.send_many([ack, *texts])
        else:
            for out in (ack, *texts):
                self.cmd.send_to(out, address)
        if not self.args.quiet:
            print(f"[plant] t={self.plant.t_us / 1e6:.3f}s command: {text} -> "
                  f"{name.removeprefix('commands_')}", file=sys.stderr)

    # ---------------------------------------------------------------- status
    def _send_status(self) -> None:
        if self.plant.t_us - self._last_status_us < 1_000_000:
            return
        self._last_status_us = self.plant.t_us
        boot_ms = self.plant.t_us // 1000  # simulation time, as docs/protocol.md says
        messages = [wire.encode_heartbeat(wire.PLANT)]
        # counters beyond int32 are sent saturated (they cannot be, in any real flight)
        messages += [wire.encode_named_int(name, min(value, 2**31 - 1), boot_ms)
                     for name, value in self.status_values().items()]
        self.hil.send_many(messages)
        self.cmd.send_many(messages)

    def _event(self, text: str) -> None:
        """An event of the HIL link: on stderr (even with --quiet) and as a STATUSTEXT to
        the ground, at once."""
        self._note(text, always=True)
        self.cmd.send_many(wire.encode_statustext(text[:50]))

    def _watch_peer(self) -> None:
        """Report at once a flight computer that fell silent, came back, or was replaced."""
        changes = self.hil.counters.peer_changes
        if changes != self._peer_changes_seen:
            self._peer_changes_seen = changes
            self._peer_is_lost = False
            self.counters.peer_rejoined += 1
            host, port = self.hil.remote
            self._event(f"flight computer rejoined from {host}:{port} at t="
                        f"{self.plant.t_us / 1e6:.3f}s")
            return
        silent = self.hil.peer_silent_s
        if silent is None:
            return
        if not self._peer_is_lost and silent >= PEER_LOST_S:
            self._peer_is_lost = True
            self.counters.peer_lost += 1
            how = ("freewheeling on the last command" if self.args.realtime
                   else "holding, retransmitting the frame")
            self._event(f"flight computer lost at t={self.plant.t_us / 1e6:.3f}s "
                        f"(silent {silent:.1f}s): {how}")
        elif self._peer_is_lost and silent < PEER_LOST_S:
            self._peer_is_lost = False
            self._event(f"flight computer heard again at t={self.plant.t_us / 1e6:.3f}s")

    def _send_end_notice(self) -> None:
        """Tell the flight computer and the ground that the flight is over (docs/protocol.md
        §6): HEARTBEAT with system_status MAV_STATE_POWEROFF and a STATUSTEXT, a few times."""
        reason = self.failure or ("stopped" if self.stop else "complete")
        text = f"flight over at t={self.plant.t_us / 1e6:.3f}s: {reason}"
        over = wire.encode_heartbeat(wire.PLANT, system_status=wire.mavlink.MAV_STATE_POWEROFF)
        messages = [over, *wire.encode_statustext(text[:50])]
        for _ in range(END_NOTICE_REPEATS):
            self.hil.send_many(messages)
            self.cmd.send_many(messages)

    def status_values(self) -> dict[str, int]:
        """The plant's counters under their wire names (wire.PLANT_COUNTERS)."""
        c, h, k = self.counters, self.hil.counters, self.cmd.counters
        return {
            "rx_bad": h.dropped + k.dropped,
            "rx_reject": c.rejected,
            "ls_late": c.late,
            "ls_miss": c.missing,
            "sig_rej": k.signing_rejected,
            "cmd_ok": c.commands_accepted,
            "cmd_deny": c.commands_denied,
            "cmd_unsup": c.commands_unsupported,
            "tx_drop": h.unsent_no_peer + h.send_errors + k.send_errors,
        }

    # ---------------------------------------------------------------- HIL link
    def _accept(self, msg, frame_t_us: int):
        """Decode one HIL-link message; returns the ActuatorCommand answering this frame."""
        if msg.get_type() != "HIL_ACTUATOR_CONTROLS":
            return None
        try:
            command = wire.decode_actuator_command(msg)
        except wire.WireError as exc:
            self.counters.rejected += 1
            self._note(f"rejected HIL_ACTUATOR_CONTROLS: {exc}")
            return None
        if command.t_us < frame_t_us and command.t_us in self._retransmitted_t_us:
            self.counters.duplicate_answers += 1  # the answer to a frame sent again
            return None
        if command.t_us < frame_t_us:
            self.counters.late += 1
            if self._latest_late is None or command.t_us > self._latest_late.t_us:
                self._latest_late = command  # realtime flies the latest command there is
            return None
        if command.t_us > frame_t_us:
            self.counters.rejected += 1
            self._note(f"answer stamped {command.t_us} µs is ahead of the frame {frame_t_us} µs")
            return None
        return command

    def _note(self, text: str, always: bool = False) -> None:
        if len(self.counters.notes) < 20:
            self.counters.notes.append(text)
        if always or not self.args.quiet:
            print(f"[plant] {text}", file=sys.stderr, flush=True)

    def _wait_answer(self, frame_t_us: int, deadline: float):
        """The answer to the frame at ``frame_t_us``, or None by ``deadline``. Messages read
        after the answer stay in the inbox for the next frame, so each is counted once."""
        looked = False
        while not self.stop:
            while self._inbox:
                command = self._accept(self._inbox.pop(0), frame_t_us)
                if command is not None:
                    return command
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                if looked:
                    return None
                # past the deadline (or behind the wall clock): still take, once, what has
                # already arrived, without waiting
                looked = True
                self._inbox.extend(self.hil.poll(0.0))
                continue
            self._inbox.extend(self.hil.poll(remaining))
        return None

    def _wait_for_flight_computer(self) -> None:
        """Before frame 0: wait until the flight computer is heard (any accepted message on
        the HIL link; its HEARTBEAT teaches the address), so that the flight does not depend on how
        long the other process took to start. A flight computer heard is in lockstep from
        frame 0. If none is heard within ``--connect-timeout``, the plant freewheels (paced by
        the wall clock, holding the trim command) until the first answer."""
        deadline = time.monotonic() + self.args.connect_timeout
        heard = False
        heartbeat_due = 0.0
        while (not heard or not self._commands_in()) and not self.stop \
                and time.monotonic() < deadline:
            if time.monotonic() >= heartbeat_due:
                # the ground station learns we are up (it releases its fault schedule then);
                # every 0.25 s, well inside a ground station's --idle-timeout (1 s in tests)
                heartbeat_due = time.monotonic() + WAIT_HEARTBEAT_S
                self.cmd.send(wire.encode_heartbeat(wire.PLANT))
            for msg in self.hil.poll(0.05):
                heard = heard or msg.get_type() == "HEARTBEAT"
                self._accept(msg, -1)  # an answer before frame 0 is counted, never used
            self._service_command_link()
        self.lockstep_started = heard and not self.args.realtime
        if not self._commands_in() and not self.stop:
            self.failure = (f"{self._commands_answered()} of the {self.args.await_commands} "
                            f"commands awaited arrived within {self.args.connect_timeout:g} s")
        elif not heard and not self.stop:
            self._note(f"no flight computer heard in {self.args.connect_timeout:g} s: "
                       "freewheeling until the first answer")

    def _commands_answered(self) -> int:
        """Commands from a trusted sender (signing passed) answered so far: a refused
        sender's cannot count towards ``--await-commands``."""
        return self._trusted_commands

    def _commands_in(self) -> bool:
        """``--await-commands N``: have N commands been answered (accepted or not) before
        frame 0? Then the flight cannot depend on when a command arrives (docs/protocol.md
        §6): ``hfv run`` has the ground station send its whole fault schedule at start."""
        return self._commands_answered() >= self.args.await_commands

    def _lockstep_answer(self, frame_t_us: int, datagram: bytes | None, sent: float):
        """Lockstep: the answer to the frame at ``frame_t_us``, waited for as long as it
        takes. Without an answer for ``--retransmit-after`` the same frame (``datagram``, the
        same bytes) is sent again; after ``--watchdog`` s without one, the flight ends
        (:attr:`failure`, None returned). None too on SIGINT/SIGTERM."""
        args = self.args
        watchdog_at = sent + args.watchdog
        resend_at = sent + args.retransmit_after
        while not self.stop:
            command = self._wait_answer(frame_t_us, min(resend_at, watchdog_at))
            if command is not None:
                return command
            self._watch_peer()
            self._service_command_link()
            now = time.monotonic()
            if now >= watchdog_at:
                self.failure = (f"watchdog: no answer to the frame at t={frame_t_us / 1e6:.3f}s "
                                f"for {args.watchdog:g}s")
                return None
            if now >= resend_at:
                if datagram is not None and self.hil.send_raw(datagram):
                    self.counters.retransmitted += 1
                    self._retransmitted_t_us.append(frame_t_us)
                resend_at = now + args.retransmit_after
        return None

    def _encoded(self, encode, *values):
        """``encode(*values)``, or None (counted, noted) when a value is outside its wire
        range: the message is dropped, the loop goes on."""
        try:
            return encode(*values)
        except wire.WireError as exc:
            self.counters.encode_errors += 1
            self._note(f"t={self.plant.t_us / 1e6:.3f}s: message dropped: {exc}")
            return None

    def run(self) -> int:
        self._wait_for_flight_computer()
        if self.failure is not None:  # --await-commands not met: no frame flown
            self._note(f"flight not started: {self.failure}", always=True)
            self._send_end_notice()
            return EXIT_FLIGHT_ABORTED
        self.collector.start()
        try:
            self._fly()
        finally:
            self.collector.stop()
        if self.plant.lost is not None and self.failure is None:
            self._declare_lost()
        if self.failure is not None:
            self._note(f"flight ended early: {self.failure}", always=True)
        self._send_end_notice()
        return 0 if self.failure is None else EXIT_FLIGHT_ABORTED

    def _fly(self) -> None:
        """The frames, from frame 0 to the end of the flight (or its early end)."""
        args, plant = self.args, self.plant
        self._peer_changes_seen = self.hil.counters.peer_changes
        wall0 = time.monotonic()
        sim0_us = plant.t_us
        period_s = plant.frame_period_us * 1e-6
        while not self.stop and not plant.finished:
            frame = plant.sense()
            paced = args.realtime or not self.lockstep_started
            if paced:
                # paced by the wall clock: frame k is sent at wall0 + t_k/speed (the plant
                # stepped and sensed it in the time left after the last answer) and its
                # answer is awaited until the next frame's time; the lag is how late the
                # frame went out
                speed = args.speed if args.realtime else 1.0
                sent_due = wall0 + (frame.t_us - sim0_us) * 1e-6 / speed
                self.collector.collect_if_due()  # in the time left before the frame is due
                remaining = sent_due - time.monotonic()
                if remaining > 0.0:
                    time.sleep(remaining)
                lag = time.monotonic() - sent_due
                self._lags_s.add(lag)
                self._lag_histogram.add(lag)
                self.counters.worst_lag_s = max(self.counters.worst_lag_s, lag)
            messages = self._encoded(wire.encode_sensor_frame, frame)
            if messages is None:
                self.failure = f"the frame at t={frame.t_us / 1e6:.3f}s cannot be encoded"
                break
            self.hil.last_datagram = None
            self.hil.send_many(messages)
            datagram = self.hil.last_datagram
            sent = time.monotonic()
            self.counters.frames_sent += 1
            if plant.frame_index % self._truth_every == 0:
                truth = self._encoded(wire.encode_truth, plant.truth())
                if truth is not None:
                    self.cmd.send(truth, component_id=wire.PLANT_TRUTH.component_id)
                # the tracking error at the truth stream's rate (50 Hz), as hfv sim takes it
                self.tracking.add_state(plant.t_us, plant.state)
            self._service_command_link()
            self._send_status()
            if paced:
                command = self._wait_answer(frame.t_us, sent_due + period_s / speed)
                if command is not None:
                    self.counters.answers += 1
                    self._waits_s.add(time.monotonic() - sent)
                    if not args.realtime:
                        self.lockstep_started = True
                elif self.lockstep_started or args.realtime:
                    self.counters.missing += 1
                    if args.realtime and self._latest_late is not None:
                        # realtime: no answer for this frame in time, so fly the newest
                        # (late) command received, as a real-time HIL loop does
                        command, self._latest_late = self._latest_late, None
                else:
                    self.counters.freewheel_frames += 1
                self._watch_peer()
            else:
                # while the flight computer answers: the time to collect garbage
                self.collector.collect_if_due()
                command = self._lockstep_answer(frame.t_us, datagram, sent)
                if command is None:
                    break  # the watchdog, or a signal: the frame is not stepped
                self.counters.answers += 1
                self._waits_s.add(time.monotonic() - sent)
                if self._peer_is_lost or self.hil.counters.peer_changes != self._peer_changes_seen:
                    self._watch_peer()
            plant.step(command)
        self.wall_s = time.monotonic() - wall0

    def _declare_lost(self) -> None:
        """The vehicle left the envelope of :func:`hil.plant.loss_of_vehicle`: the flight
        ends (exit 3). The lost state goes out on the truth stream (when it is finite, as the
        wire requires), a STATUSTEXT says so at once, and the end notice gives the reason."""
        plant = self.plant
        self.failure = f"vehicle lost: {plant.lost}"
        truth = plant.truth()
        if all(math.isfinite(v) for v in truth.state.tolist()):
            encoded = self._encoded(wire.encode_truth, truth)
            if encoded is not None:
                self.cmd.send(encoded, component_id=wire.PLANT_TRUTH.component_id)
        self._event(f"lost at t={plant.t_us / 1e6:.3f}s: {plant.lost}")  # within 50 bytes

    def summary(self) -> dict:
        plant = self.plant
        sim_s = plant.t_us * 1e-6
        return {
            "scenario": plant.scenario.name,
            "sim_time_s": sim_s,
            "wall_time_s": self.wall_s,
            "real_time_factor": sim_s / self.wall_s if self.wall_s > 0 else math.inf,
            "frames": plant.counters.frames,
            "counters": {k: v for k, v in asdict(self.counters).items() if k != "notes"},
            # wall clock: frame sent → its answer taken (every answered frame), and how late
            # each paced frame went out (realtime and freewheel), ms
            "answer_wait_ms": percentiles_ms(self._waits_s),
            "lag_ms": percentiles_ms(self._lags_s),
            "lag_histogram": self._lag_histogram.as_dict(),
            "gc": self.collector.summary(),
            "scheduling": self.scheduling,
            "notes": self.counters.notes,
            "failure": self.failure,  # why the plant ended the flight early; None: it did not
            "lost": plant.lost,  # why the vehicle was lost (hil.plant.loss_of_vehicle), or None
            "hil_link": asdict(self.hil.counters),
            "command_link": asdict(self.cmd.counters),
            "faults_applied": [
                {"t_s": t / 1e6, "unit": u, "type": ty, "severity": s}
                for t, u, ty, s in plant.fault_log
            ],
            "tracking": self.tracking.summary(),
            "final_state": plant.truth().state.tolist(),
        }

    def close(self) -> None:
        self.hil.close()
        self.cmd.close()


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
        process = PlantProcess(args)
    except (ScenarioError, PlantError, OSError, ValueError) as exc:
        print(f"hfv plant: {exc}", file=sys.stderr)
        return 2

    def _stop(signum, _frame):
        process.stop = True

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    applied, process.scheduling = use_realtime_scheduling(args.rt_priority)
    if args.rt_priority and (not applied or not args.quiet):
        print(f"[plant] --rt-priority {args.rt_priority}: {process.scheduling}", file=sys.stderr)
    try:
        if not args.quiet:
            print(f"[plant] HIL link on {args.hil_bind[0]}:{process.hil.port}, command link on "
                  f"{args.cmd_bind[0]}:{process.cmd.port}, scenario {process.plant.scenario.name}"
                  f", {f'realtime x{args.speed:g}' if args.realtime else 'lockstep'}",
                  file=sys.stderr)
        code = process.run()
    finally:
        process.close()
        _ignore_stop_signals()
    summary = process.summary()
    if args.summary:
        with open(args.summary, "w") as fh:
            json.dump(summary, fh, indent=2)
    if not args.quiet:
        print(json.dumps({k: summary[k] for k in ("sim_time_s", "wall_time_s",
                                                  "real_time_factor", "counters")}),
              file=sys.stderr)
    return code
