"""``hfv ground`` / ``python -m ground``: the ground station (docs/protocol.md §2, §8, §11).

The imperative shell around :mod:`ground.status`, :mod:`ground.schedule`,
:mod:`ground.fault_commands` and :mod:`ground.telemetry_log`: sockets, wall clock, argv,
signals and the terminal live here. Three actions:

``listen``
    Joins the plant's command link (a HEARTBEAT to the plant's command port every second,
    signed with ``--key-file`` when given, so the plant learns where to send its truth
    stream, counters and answers) and binds the telemetry port (default 14550) for the
    flight computer. Every packet sent and every packet accepted on either link goes to the
    tlog ``--out``; what is refused (by our signing check on the command link, by the
    telemetry port's rule of :mod:`ground.telemetry_link`, or from a source that does not
    send on that link) goes to the forensic tlog ``NAME.refused.tlog`` beside it, never to
    the main one, and is counted by reason (docs/protocol.md §11). ``--status`` shows a
    live status; ``--scenario`` injects the scenario's faults over the signed link at
    their simulation times (see :mod:`ground.schedule` for the timing and its precision).
    Stops on SIGINT/SIGTERM, after ``--duration`` wall-clock seconds, or after
    ``--idle-timeout`` seconds without a packet from the plant once it was heard.

``inject UNIT TYPE``
    Sends one MAV_CMD_INJECT_FAILURE (signed with ``--key-file``) and repeats it, with
    ``confirmation`` incremented, until a COMMAND_ACK arrives or ``--timeout`` passes; prints
    ACCEPTED / DENIED / UNSUPPORTED / timed out. Exit 0 only when accepted.

``keygen FILE``
    Writes a new 32-byte signing key, readable by its owner only (mode 0600): random, or
    with ``--passphrase`` (prompt) / ``--passphrase-file`` SHA-256 of a passphrase, the key
    MAVProxy's ``signing setup PASSPHRASE`` and QGroundControl use.

Exit codes: 0 done (inject: ACCEPTED); 1 inject answered DENIED, UNSUPPORTED or otherwise
not accepted, or its answer could not be authenticated; 2 bad arguments or cannot start
(bad key file, address in use, unreadable scenario, a file that is not a tlog, keygen on an
existing file without ``--force``); 3 inject got no answer within ``--timeout``.

Note on sharing the command link: the plant sends its stream to the sender of the latest
accepted packet, so ``hfv ground inject`` with the right key takes the stream from a
running ``listen`` until that one's next HEARTBEAT. ``listen`` therefore sends an extra
HEARTBEAT whenever the plant, once heard, has been silent for 0.25 s; the gap shows as
lost packets on its command link.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import signal
import sys
import time
from dataclasses import asdict
from pathlib import Path

from ground.fault_commands import FaultArgumentError, fault_command, fault_label, fault_table_text
from ground.schedule import CommandExchange, InjectionScheduler, injections_from_scenario
from ground.status import StationStatus, StatusTextAssembler
from ground.telemetry_link import TelemetryLink
from ground.telemetry_log import (
    COMMAND_SOURCE,
    TRUTH_SOURCE,
    TelemetryLog,
    TlogError,
    forensic_path,
    source_of,
    wall_clock_us,
)
from hil import wire
from hil.arguments import finite_number, writable_file
from hil.link import (
    MavEndpoint,
    create_key_file,
    load_key,
    load_passphrase,
    parse_address,
    passphrase_key,
)

EXIT_OK = 0
EXIT_NOT_ACCEPTED = 1
EXIT_USAGE = 2
EXIT_TIMEOUT = 3

#: Wall-clock seconds between the ground's regular HEARTBEATs (docs/protocol.md §3).
HEARTBEAT_PERIOD_S = 1.0 / wire.HEARTBEAT_RATE_HZ
#: ``listen`` reclaims the command link with an extra HEARTBEAT after this much silence
#: from a plant it was hearing (another ground process may have taken the stream) …
RECLAIM_SILENCE_S = 0.25
#: … but not once the plant has been silent this long (it has probably stopped).
RECLAIM_GIVE_UP_S = 5.0
#: How long ``listen`` waits on the command link per loop turn (its reaction time).
POLL_S = 0.005
#: ``listen`` hands its tlog records to the OS at least this often (wall clock, s): one
#: ``write`` per record cost a syscall per packet. A station killed by SIGKILL loses at most
#: this much of its log, which still reads to its last record (ground/telemetry_log.py).
TLOG_FLUSH_S = 0.2
#: ``--progress``: the progress file is rewritten this often (wall clock, s).
PROGRESS_PERIOD_S = 0.5


class StartError(Exception):
    """The station cannot start (exit 2); the message says why."""


# --------------------------------------------------------------------------- argv


def _instance(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"instance: {text!r} is not an integer") from None
    if not 0 <= value <= 255:
        raise argparse.ArgumentTypeError(f"instance must be 0..255, got {value}")
    return value


_PLANT_DEFAULT = f"{wire.DEFAULT_HOST}:{wire.COMMAND_PORT}"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hfv ground", description="The ground station: a tlog of both "
        "links, live status and signed fault injection (docs/protocol.md).")
    sub = parser.add_subparsers(dest="action", required=True, metavar="{listen,inject,keygen}")

    p = sub.add_parser(
        "listen", help="log both links to a tlog, show status, inject a scenario's faults",
        description="Join the plant's command link and the flight computer's telemetry link; "
        "log every packet to a tlog.")
    p.add_argument("--out", required=True, metavar="FILE.tlog", type=writable_file("--out"),
                   help="tlog to write (appended to when it exists; an existing file that is "
                   "not a tlog is refused, unless --force)")
    p.add_argument("--force", action="store_true",
                   help="replace an existing --out that is not a tlog")
    p.add_argument("--key-file", default=None, metavar="K",
                   help="command-link signing key (without it the command link is unsigned)")
    p.add_argument("--plant", type=parse_address, default=_PLANT_DEFAULT, metavar="HOST:PORT",
                   help="the plant's command link (default %(default)s)")
    p.add_argument("--cmd-bind", type=parse_address, default=f"{wire.DEFAULT_HOST}:0",
                   metavar="HOST:PORT", help="local address of our command-link socket "
                   "(default: port chosen by the OS; fix it to give the plant --ground)")
    p.add_argument("--telemetry-bind", type=parse_address,
                   default=f"{wire.DEFAULT_HOST}:{wire.TELEMETRY_PORT}", metavar="HOST:PORT",
                   help="telemetry link: where the flight computer sends (default %(default)s)")
    p.add_argument("--duration", type=finite_number("--duration", positive=True), default=None,
                   metavar="S", help="stop after S wall-clock seconds (default: run until "
                   "SIGINT/SIGTERM)")
    p.add_argument("--idle-timeout", type=finite_number("--idle-timeout", positive=True),
                   default=None, metavar="S",
                   help="stop once the plant, after being heard, is silent for S seconds")
    p.add_argument("--status", action="store_true",
                   help="live status on stderr (a refreshing block on a terminal, else one "
                   "line per second)")
    p.add_argument("--scenario", default=None, metavar="NAME_OR_PATH",
                   help="inject this scenario's faults at their simulation times (run the "
                   "plant with --no-scenario-faults) and show its commands")
    p.add_argument("--units", choices=("si", "ft"), default="si",
                   help="units of the live status: si (m, m/s: the wire's, default) or ft "
                   "(ft, ft/s: the model's and the scenarios')")
    p.add_argument("--reference", default=None, metavar="NAME_OR_PATH",
                   help="scenario whose altitude and speed commands the status compares "
                   "with (default: --scenario)")
    p.add_argument("--ack-timeout", type=finite_number("--ack-timeout", positive=True), default=5.0,
                   metavar="S", help="give a scheduled command up after S s without answer")
    p.add_argument("--resend", type=finite_number("--resend", positive=True), default=1.0,
                   metavar="S", help="repeat an unanswered command every S s (default 1)")
    p.add_argument("--release-at-start", action="store_true",
                   help="send the whole fault schedule at start, before the first frame, "
                        "instead of 2 s of simulation time before each fault (with the plant's "
                        "--await-commands, as hfv run does: the flight then cannot depend on "
                        "when a command arrives)")
    p.add_argument("--summary", type=writable_file("--summary"), default=None, metavar="PATH",
                   help="write a JSON summary here at exit")
    p.add_argument("--progress", type=writable_file("--progress"), default=None, metavar="PATH",
                   help="keep the flight's progress in this JSON file (simulation time heard "
                   "from the plant, faults in force; rewritten every 0.5 s; hfv run draws its "
                   "progress bar from it)")
    p.add_argument("--quiet", action="store_true", help="no log lines on stderr")
    p.set_defaults(func=listen)

    p = sub.add_parser(
        "inject", help="send one signed MAV_CMD_INJECT_FAILURE and report the answer",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Inject (or clear) one fault: UNIT TYPE in the plant's vocabulary, "
        "severity in SI (docs/protocol.md, fault mapping). Clears are `UNIT ok`; "
        "`airframe ok` and `elevator ok` both clear the airframe damage and every elevator "
        "fault (SYSTEM_SERVO/OK).",
        epilog="faults (UNIT TYPE):\n" + fault_table_text()
        + "\naliases: baro = air_data, gps/nav = navigation, loe = loss_of_effectiveness\n"
        "exit: 0 ACCEPTED, 1 DENIED/UNSUPPORTED/not authenticated, 2 bad arguments, "
        "3 no answer")
    p.add_argument("unit", metavar="UNIT", help="airframe, elevator, gyro, accel, air_data, "
                   "navigation")
    p.add_argument("type", metavar="TYPE", help="damage, loss_of_effectiveness (loe), stuck, "
                   "off, garbage, wrong, slow, delayed, intermittent, ok")
    p.add_argument("--severity", type=finite_number("--severity"), default=None, metavar="X",
                   help="param4, SI unit of the fault (see below)")
    p.add_argument("--instance", type=_instance, default=wire.FAULT_INSTANCE, metavar="N",
                   help="param3 (default 0 = all; the plant supports only 0)")
    keys = p.add_mutually_exclusive_group()
    keys.add_argument("--key-file", default=None, metavar="K", help="command-link signing key")
    _passphrase_options(keys, "sign with the key of a passphrase")
    p.add_argument("--plant", type=parse_address, default=_PLANT_DEFAULT, metavar="HOST:PORT",
                   help="the plant's command link (default %(default)s)")
    p.add_argument("--bind", type=parse_address, default=f"{wire.DEFAULT_HOST}:0",
                   metavar="HOST:PORT",
                   help="local address (default: port chosen by the OS)")
    p.add_argument("--timeout", type=finite_number("--timeout", non_negative=True), default=5.0,
                   metavar="S", help="give up after S s without an answer (default 5)")
    p.add_argument("--resend", type=finite_number("--resend", positive=True), default=1.0,
                   metavar="S", help="repeat the command every S s until answered")
    p.add_argument("--log", type=writable_file("--log"), default=None, metavar="FILE.tlog",
                   help="append every packet sent and accepted to this tlog (refused ones "
                   "to FILE.refused.tlog)")
    p.set_defaults(func=inject)

    p = sub.add_parser("keygen", help="create a signing key file (mode 0600)",
                       description="Create a 32-byte signing key file for the command link "
                       "(mode 0600): random, or the SHA-256 of a passphrase.")
    p.add_argument("file", metavar="FILE", help="the key file to create")
    p.add_argument("--force", action="store_true", help="overwrite an existing file")
    _passphrase_options(p.add_mutually_exclusive_group(),
                        "the key of a passphrase instead of a random one")
    p.set_defaults(func=keygen)
    return parser


def _passphrase_options(group, purpose: str) -> None:
    """--passphrase (asked at a prompt, never on the command line) and --passphrase-file.
    The key is SHA-256 of the passphrase, as MAVProxy's ``signing setup PASSPHRASE`` and
    QGroundControl derive it (hil.link.passphrase_key, docs/protocol.md §9)."""
    group.add_argument("--passphrase", action="store_true",
                       help=f"{purpose}, asked at a prompt (SHA-256 of it, as MAVProxy and "
                            "QGroundControl derive the key)")
    group.add_argument("--passphrase-file", default=None, metavar="P",
                       help=f"{purpose}, read from the first line of P (mode 0600)")


def _passphrase_key(args: argparse.Namespace, confirm: bool = False) -> bytes | None:
    """The key of ``--passphrase`` (prompt) or ``--passphrase-file``; None without them."""
    try:
        if getattr(args, "passphrase_file", None):
            return passphrase_key(load_passphrase(args.passphrase_file))
        if getattr(args, "passphrase", False):
            import getpass

            phrase = getpass.getpass("signing passphrase: ")
            if confirm and getpass.getpass("again: ") != phrase:
                raise ValueError("the two passphrases differ")
            return passphrase_key(phrase)
    except (OSError, ValueError, EOFError) as exc:
        raise StartError(f"cannot use the passphrase: {exc}") from None
    return None


# --------------------------------------------------------------------------- shared edges


def _load_key(path: str | None) -> bytes | None:
    if path is None:
        return None
    try:
        return load_key(path)
    except (OSError, ValueError) as exc:
        raise StartError(f"cannot use key file: {exc}") from None


def _open_tlog(path: str | None, flush_interval_s: float | None = None,
               replace: bool | None = None) -> TelemetryLog | None:
    """The tlog at ``path``; ``replace`` (listen's --force; None: no such option) empties an
    existing file that is not a tlog."""
    if path is None:
        return None
    try:
        return TelemetryLog(path, flush_interval_s=flush_interval_s, replace_non_tlog=bool(replace))
    except TlogError as exc:
        hint = " (--force replaces it)" if replace is False else ""
        raise StartError(f"cannot open the tlog: {exc}: not a tlog, left untouched{hint}"
                         ) from None
    except OSError as exc:
        raise StartError(f"cannot open the tlog: {exc}") from None


#: The forensic tlog keeps at most this many refused packets (the rest are only counted), so
#: a flood of forged datagrams cannot fill the disk.
FORENSIC_MAX_RECORDS = 100_000
#: Sender addresses counted one by one in the summary; the rest are counted together.
FORENSIC_MAX_ADDRESSES = 16


class ForensicLog:
    """What a station refused: the packets in ``NAME.refused.tlog`` (created on the first
    one), counted by reason and by sender address. Never read as flight data."""

    def __init__(self, main_path: str | Path | None):
        self.path = None if main_path is None else forensic_path(main_path)
        self.by_reason: dict[str, int] = {}
        self.by_address: dict[str, int] = {}
        self._log: TelemetryLog | None = None
        self.records = 0
        self.write_error: str | None = None  # the forensic tlog could not be written

    def write(self, link: str, reason: str, msg, address, stamp: int) -> None:
        key = f"{link}/{reason}"
        self.by_reason[key] = self.by_reason.get(key, 0) + 1
        if address is not None:
            where = f"{address[0]}:{address[1]}"
            if where not in self.by_address and len(self.by_address) >= FORENSIC_MAX_ADDRESSES:
                where = "other"
            self.by_address[where] = self.by_address.get(where, 0) + 1
        if self.path is None or self.records >= FORENSIC_MAX_RECORDS:
            return
        try:
            if self._log is None:
                self._log = TelemetryLog(self.path, flush_interval_s=TLOG_FLUSH_S)
            self._log.write(msg, stamp)
            self.records += 1
        except (OSError, TlogError) as exc:  # counted all the same; the flight goes on
            self.write_error = str(exc)
            self.records = FORENSIC_MAX_RECORDS

    def flush_if_due(self) -> None:
        if self._log is not None:
            self._log.flush_if_due()

    def as_dict(self) -> dict:
        return {"tlog": str(self.path) if self._log is not None else None,
                "records": self.records, "by_reason": dict(self.by_reason),
                "by_address": dict(self.by_address), "write_error": self.write_error}

    def close(self) -> None:
        if self._log is not None:
            self._log.close()


def command_refusal(msg) -> str | None:
    """Why a packet accepted by the command link's signing check is still refused: only the
    plant's command-link side (1, 27) and its truth component (1, 26, DEBUG_FLOAT_ARRAY
    "truth") send there (the plant's HIL side (1, 25) reaches the ground forwarded, on the
    telemetry link only)."""
    source = source_of(msg)
    if source == COMMAND_SOURCE:
        return None
    if (source == TRUTH_SOURCE and msg.get_type() == "DEBUG_FLOAT_ARRAY"
            and msg.name == wire.TRUTH_NAME):
        return None
    return "unexpected_source"


def _endpoint(bind, what: str, **kwargs) -> MavEndpoint:
    try:
        return MavEndpoint(wire.GROUND, bind=bind, name=what, **kwargs)
    except OSError as exc:  # hil.link.BindError: names the link and the address
        raise StartError(str(exc)) from None


def _is_fault_ack(msg) -> bool:
    return msg.get_type() == "COMMAND_ACK" and msg.command == wire.MAV_CMD_INJECT_FAILURE


class _Stop:
    """SIGINT/SIGTERM set :attr:`requested`; the old handlers come back on :meth:`restore`."""

    def __init__(self) -> None:
        self.requested = False
        self._old = {}
        for signum in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[signum] = signal.signal(signum, self._handle)
            except ValueError:  # not the main thread (tests): no signal handling
                pass

    def _handle(self, _signum, _frame) -> None:
        self.requested = True

    def restore(self) -> None:
        for signum, handler in self._old.items():
            signal.signal(signum, handler)


class StatusDisplay:
    """Log lines and the live status on one stream (stderr).

    On a terminal the status is a block redrawn in place (log lines are printed above it);
    elsewhere it is one line per ``line_period_s``.
    """

    def __init__(self, stream, status: bool, quiet: bool, line_period_s: float = 1.0):
        self.stream = stream
        self.status = status
        self.quiet = quiet
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.period_s = 0.2 if self.tty else line_period_s
        self._shown = 0
        self._lines: list[str] = []
        self._next_s = 0.0

    def _erase(self) -> None:
        if self._shown:
            self.stream.write(f"\x1b[{self._shown}F\x1b[J")
            self._shown = 0

    def log(self, text: str) -> None:
        if self.quiet:
            return
        self._erase()
        self.stream.write(text + "\n")
        self._draw()

    def _draw(self) -> None:
        if self.tty and self._lines:
            self.stream.write("".join(line + "\n" for line in self._lines))
            self._shown = len(self._lines)
        self.stream.flush()

    def due(self, now_s: float) -> bool:
        return self.status and now_s >= self._next_s

    def show(self, now_s: float, block: list[str], line: str) -> None:
        self._next_s = now_s + self.period_s
        if self.tty:
            self._erase()
            self._lines = block
            self._draw()
        else:
            self.stream.write(line + "\n")
            self.stream.flush()

    def finish(self) -> None:
        """Leave the last block on screen, below which normal output continues."""
        self._shown = 0
        self._lines = []


# --------------------------------------------------------------------------- listen


class GroundStation:
    """The running ``listen``: two endpoints, the tlog, the status and the scheduler."""

    def __init__(self, args: argparse.Namespace, display: StatusDisplay):
        from hil.scenario import ScenarioError, load_scenario

        self.args = args
        self.display = display
        key = _load_key(args.key_file)
        try:
            scenario = load_scenario(args.scenario) if args.scenario else None
            reference = args.reference or args.scenario
            mission = (scenario if reference == args.scenario else load_scenario(reference)
                       ) if reference else None
        except ScenarioError as exc:
            raise StartError(str(exc)) from None
        try:
            schedule = injections_from_scenario(scenario) if scenario else ()
        except FaultArgumentError as exc:
            raise StartError(f"scenario {args.scenario}: {exc}") from None
        self.scheduler = InjectionScheduler(schedule, resend_s=args.resend,
                                            timeout_s=args.ack_timeout)
        # --release-at-start: the whole schedule once the plant is first heard (before frame
        # 0: the plant sends HEARTBEAT on the command link while it waits, protocol §6)
        self._release_at_start = bool(args.release_at_start)
        self.status = StationStatus(mission, units=args.units)
        self.stop = False
        self.tlog = _open_tlog(args.out, flush_interval_s=TLOG_FLUSH_S, replace=args.force)
        self.forensic = ForensicLog(args.out)
        self.command = self.telemetry = None
        try:
            # the plant's address is fixed: nobody else may redirect our commands
            self.command = _endpoint(args.cmd_bind, "command link", remote=args.plant, key=key,
                                     link_id=wire.COMMAND_LINK_ID)
            # the flight computer is learned from its HEARTBEAT; datagrams from elsewhere are
            # refused (ground/telemetry_link.py)
            try:
                self.telemetry = TelemetryLink(args.telemetry_bind, wire.TELEMETRY_LINK_ID)
            except OSError as exc:  # hil.link.BindError: names the link and the address
                raise StartError(str(exc)) from None
        except BaseException:
            self.close()
            raise
        self._last_heartbeat_s = -math.inf
        self._last_answered = None  # the injection whose STATUSTEXT is still to come
        self._answer_texts = StatusTextAssembler()
        self.plant_ended_s: float | None = None  # when the plant's end notice came
        self.plant_lost = False  # the plant fell silent without it
        self.started_s = time.monotonic()
        self._progress_due_s = self.started_s
        if schedule and not self.command.signed:
            display.log("[ground] warning: --scenario without --key-file: the plant denies "
                        "unsigned fault commands")
        if any(s.command.unit == wire.mavlink.FAILURE_UNIT_SYSTEM_SERVO
               and s.command.type == wire.mavlink.FAILURE_TYPE_OK for s in schedule):
            display.log("[ground] note: a scheduled airframe/elevator clear is SYSTEM_SERVO/OK, "
                        "which clears the airframe damage and every elevator fault together")

    # ---------------------------------------------------------------- sending
    def _send(self, link: str, msg) -> bool:
        endpoint = self.command if link == "command" else self.telemetry
        if not endpoint.send(msg):
            return False
        self.tlog.write(msg)
        self.status.on_sent(link, msg)
        return True

    def _heartbeats(self, now_s: float) -> None:
        regular = now_s - self._last_heartbeat_s >= HEARTBEAT_PERIOD_S
        heard = self.status.links["command"].last_received_s
        reclaim = (heard is not None
                   and RECLAIM_SILENCE_S <= now_s - heard < RECLAIM_GIVE_UP_S
                   and now_s - self._last_heartbeat_s >= RECLAIM_SILENCE_S)
        if not (regular or reclaim):
            return
        self._last_heartbeat_s = now_s
        self._send("command", wire.encode_heartbeat(wire.GROUND))
        if regular and self.telemetry.remote is not None:
            self._send("telemetry", wire.encode_heartbeat(wire.GROUND))

    # ---------------------------------------------------------------- receiving
    def _read(self, link: str, timeout_s: float) -> None:
        """Read one link: accepted packets to the tlog and the status, refused ones to the
        forensic tlog (docs/protocol.md §11)."""
        if link == "command":
            received = self.command.poll(timeout_s)
            refused = self.command.take_refused()
            messages = []
            for msg in received:
                reason = command_refusal(msg)
                if reason is None:
                    messages.append(msg)
                else:  # accepted by signing, but from a source that does not send here
                    self.command.counters.received -= 1
                    refused.append((reason, msg, None))
        else:
            messages, refused = self.telemetry.poll(timeout_s, time.monotonic())
        if not messages and not refused:
            return
        stamp, now_s = wall_clock_us(), time.monotonic()
        for msg in messages:
            self.tlog.write(msg, stamp)  # in arrival order: each source comes by one path
            self.status.on_received(link, msg, now_s)
            if link == "command":
                self._on_plant_message(msg, now_s)
        for reason, msg, address in refused:
            self.forensic.write(link, reason, msg, address, stamp)
            self.status.on_received(link, msg, now_s, accepted=False)
            if link == "command" and _is_fault_ack(msg) and source_of(msg) == COMMAND_SOURCE:
                self._on_ack(msg, now_s, False, reason)

    def _on_plant_message(self, msg, now_s: float) -> None:
        kind = msg.get_type()
        if self._release_at_start:
            self._release_at_start = False
            self.scheduler.release_all()
        if kind == "DEBUG_FLOAT_ARRAY" and msg.name == wire.TRUTH_NAME:
            for injection in self.scheduler.on_truth(int(msg.time_usec)):
                self._report_applied(injection)
        elif _is_fault_ack(msg):
            self._on_ack(msg, now_s, True, None)
        elif kind == "HEARTBEAT" and msg.system_status == wire.mavlink.MAV_STATE_POWEROFF:
            self.plant_ended_s = self.plant_ended_s or now_s  # the flight is over
        elif kind == "STATUSTEXT" and self._last_answered is not None:
            text = self._answer_texts.add(msg)  # a long text comes in chunks (protocol §8)
            if text is not None:
                self._last_answered.text = text
                self._last_answered = None

    def _on_ack(self, msg, now_s: float, authenticated: bool, reason: str | None) -> None:
        injection = self.scheduler.on_ack(int(msg.result), now_s, authenticated, reason)
        if injection is None:
            return
        self._last_answered = injection
        exchange = injection.exchange
        if exchange.accepted:
            self.status.on_fault_accepted(exchange.command)
        due_s, released_s = injection.scheduled.time_us / 1e6, injection.released_us / 1e6
        late = (f"; released late: first truth heard at {released_s:.3f} s"
                if injection.released_us - injection.scheduled.time_us >= 20_000 else "")
        self.display.log(f"[ground] {injection.scheduled.label} due at sim t={due_s:.3f} s, sent "
                         f"at {released_s:.3f} s -> {exchange.outcome_text()} after "
                         f"{exchange.sends} send(s){late}")

    def _report_applied(self, injection) -> None:
        if not injection.exchange.accepted:
            return
        due = injection.scheduled.time_us / 1e6
        self.display.log(f"[ground] {injection.scheduled.label} accepted for sim t = "
                         f"{due:.3f} s (activation time in param5; the plant applies it at "
                         "the first frame at or after it)")

    # ---------------------------------------------------------------- loop
    def link_counters(self) -> dict:
        return {"command": self.command.counters, "telemetry": self.telemetry.counters}

    def run(self, stop: _Stop) -> None:
        args = self.args
        while not (self.stop or stop.requested):
            now_s = time.monotonic()
            if args.duration is not None and now_s - self.started_s >= args.duration:
                break
            heard = self.status.links["command"].last_received_s
            if self.plant_ended_s is not None and now_s - self.plant_ended_s >= 0.5:
                break  # the plant's end notice, and the flight computer's last datagrams
            if (args.idle_timeout is not None and heard is not None
                    and now_s - heard >= args.idle_timeout):
                self.plant_lost = True  # silent without its end notice (protocol §6)
                break
            self._heartbeats(now_s)
            for msg in self.scheduler.messages_due(now_s):
                self._send("command", msg)
            self._read("command", POLL_S)
            self._read("telemetry", 0.0)
            self.tlog.flush_if_due()
            self.forensic.flush_if_due()
            if args.progress is not None and now_s >= self._progress_due_s:
                self._progress_due_s = now_s + PROGRESS_PERIOD_S
                self.write_progress()
            if self.display.due(now_s):
                counters = self.link_counters()
                self.display.show(now_s, self.status.render_block(
                    now_s, counters, self.scheduler.upcoming), self.status.render_line(
                    now_s, counters))

    def write_progress(self) -> None:
        """The progress file (``--progress``): written whole to a temporary file and renamed,
        so a reader never sees half of it."""
        path = Path(self.args.progress)
        tmp = path.with_name(path.name + ".tmp")
        try:
            tmp.write_text(json.dumps({"sim_time_s": self.status.sim_time_s,
                                       "wall_time_s": time.monotonic() - self.started_s,
                                       "faults_in_force": self.status.faults.active}))
            tmp.replace(path)
        except OSError as exc:  # the log matters more: say so once, go on without it
            self.display.log(f"[ground] --progress {path}: {exc}; no more progress written")
            self.args.progress = None

    def summary(self) -> dict:
        status, scheduler = self.status, self.scheduler
        injections = list(scheduler.done)
        if scheduler.current is not None:
            injections.append(scheduler.current)
        return {
            "tlog": str(self.args.out),
            "records": self.tlog.records if self.tlog else 0,
            "wall_time_s": time.monotonic() - self.started_s,
            "sim_time_s": status.sim_time_s,
            "links": {name: {**status.links[name].as_dict(),
                             "endpoint": asdict(counters)}
                      for name, counters in self.link_counters().items()},
            "sources": status.sequences.as_dict(),
            "lost": status.sequences.lost_total,
            "sequence_duplicates": status.sequences.duplicates_total,
            "refused": {**self.forensic.as_dict(),
                        "telemetry_rule": dict(self.telemetry.refused_counts)},
            "plant_counters": dict(status.plant_counters),
            "plant_text": status.plant_text,
            "aero_factor": status.aero_factor,
            "faults_acknowledged": status.faults.active,
            "injections": [i.as_dict() for i in injections],
            "not_sent": [{"label": s.label, "time_s": s.time_us / 1e6}
                         for s in scheduler.upcoming],
            "unexpected_acks": scheduler.unexpected_acks,
        }

    def close(self) -> None:
        for endpoint in (self.command, self.telemetry):
            if endpoint is not None:
                endpoint.close()
        if self.tlog is not None:
            self.tlog.close()
        self.forensic.close()


def listen(args: argparse.Namespace) -> int:
    display = StatusDisplay(sys.stderr, status=args.status, quiet=args.quiet)
    try:
        station = GroundStation(args, display)
    except StartError as exc:
        print(f"hfv ground listen: {exc}", file=sys.stderr)
        return EXIT_USAGE
    stop = _Stop()
    try:
        display.log(f"[ground] command link {station.command.local_address[0]}:"
                    f"{station.command.port} -> plant {args.plant[0]}:{args.plant[1]} "
                    f"({'signed' if station.command.signed else 'unsigned'}), telemetry on "
                    f"{args.telemetry_bind[0]}:{station.telemetry.port}, tlog {args.out}"
                    + (f", {len(station.scheduler.schedule)} scheduled fault command(s)"
                       if station.scheduler.schedule else ""))
        station.run(stop)
    finally:
        stop.restore()
        for signum in (signal.SIGINT, signal.SIGTERM):  # stopping anyway: not -N (hfv run)
            with contextlib.suppress(ValueError):  # not the main thread (tests)
                signal.signal(signum, signal.SIG_IGN)
        station.close()
        display.finish()
    summary = station.summary()
    if args.progress is not None:
        station.write_progress()  # the last sim time heard
    if args.summary:
        Path(args.summary).write_text(json.dumps(summary, indent=2))
    display.log("[ground] " + station.status.render_line(time.monotonic(),
                                                           station.link_counters())
                + f" | tlog {args.out}: {summary['records']} records")
    if station.plant_lost:
        print(f"hfv ground listen: the plant is lost: nothing heard for {args.idle_timeout:g} s "
              "and no end-of-flight notice", file=sys.stderr)
        return EXIT_TIMEOUT
    return EXIT_OK


# --------------------------------------------------------------------------- inject


def inject(args: argparse.Namespace) -> int:
    try:
        command = fault_command(args.unit, args.type, args.severity, args.instance)
    except FaultArgumentError as exc:
        print(f"hfv ground inject: {exc}", file=sys.stderr)
        return EXIT_USAGE
    label = fault_label(command)
    tlog = endpoint = None
    forensic = ForensicLog(args.log)
    stop = _Stop()
    try:
        key = _load_key(args.key_file) or _passphrase_key(args)
        tlog = _open_tlog(args.log)
        endpoint = _endpoint(args.bind, "command link", remote=args.plant, key=key,
                             link_id=wire.COMMAND_LINK_ID)
        exchange = CommandExchange(command, resend_s=args.resend, timeout_s=args.timeout)
        text = None
        texts = StatusTextAssembler()  # a long answer text comes in chunks (protocol §8)
        linger_until = None  # after the answer, wait briefly for the plant's STATUSTEXT
        while not stop.requested:
            now_s = time.monotonic()
            if exchange.done:
                if text is not None or now_s >= linger_until:
                    break
            elif exchange.expired(now_s):
                break
            msg = exchange.message_due(now_s)
            if msg is not None and endpoint.send(msg) and tlog is not None:
                tlog.write(msg)
            received = [(m, True, None) for m in endpoint.poll(0.02)]
            received += [(m, False, reason) for reason, m, _ in endpoint.take_refused()]
            stamp = wall_clock_us()
            for m, accepted, reason in received:
                if tlog is not None and accepted:
                    tlog.write(m, stamp)
                elif tlog is not None:  # refused: the forensic tlog, never the main one
                    forensic.write("command", reason, m, None, stamp)
                if _is_fault_ack(m) and not exchange.done:
                    exchange.answer(int(m.result), time.monotonic(), accepted, reason)
                    linger_until = time.monotonic() + 0.3
                elif m.get_type() == "STATUSTEXT" and exchange.done and text is None:
                    whole = texts.add(m)
                    if whole is not None:
                        text = whole if accepted else f"unauthenticated: {whole}"
    except StartError as exc:
        print(f"hfv ground inject: {exc}", file=sys.stderr)
        return EXIT_USAGE
    finally:
        stop.restore()
        if endpoint is not None:
            endpoint.close()
        if tlog is not None:
            tlog.close()
        forensic.close()
    outcome = exchange.outcome_text()
    if exchange.result is None and stop.requested:
        outcome = "interrupted"
    line = f"{label}: {outcome}"
    if exchange.sends > 1:
        line += f" after {exchange.sends} sends"
    if text:
        line += f" (plant: {text})"
    print(line, flush=True)
    if exchange.accepted:
        return EXIT_OK
    return EXIT_TIMEOUT if exchange.result is None else EXIT_NOT_ACCEPTED


# --------------------------------------------------------------------------- keygen


def keygen(args: argparse.Namespace) -> int:
    path = Path(args.file)
    try:
        key = _passphrase_key(args, confirm=True)
        create_key_file(path, key, overwrite=args.force)
    except StartError as exc:
        print(f"hfv ground keygen: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except FileExistsError:
        print(f"hfv ground keygen: {path} exists; use --force to replace it", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:
        print(f"hfv ground keygen: cannot write {path}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    made = "the key of the passphrase" if key is not None else "a new 32-byte signing key"
    print(f"wrote {made} to {path} (mode 0600); give the same file to the plant "
          "(--key-file) and to the ground station"
          + ("; MAVProxy: signing key PASSPHRASE" if key is not None else ""))
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)
