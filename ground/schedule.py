"""Fault commands over time: one command until it is answered, and a scenario's schedule.

Pure: callers pass the wall-clock time (``now_s``, any monotonic seconds) and the simulation
time (``t_us``, from the plant's truth stream); nothing here reads a clock or a socket.

**Timing of scheduled injections.** A scenario fault at simulation time T is released by
the first truth sample (DEBUG_FLOAT_ARRAY "truth", sent right after its frame is sensed, on
every 5th frame: 50 Hz of simulation time) whose ``time_usec`` is ≥ T, and sent at once. The
plant reads its command link once per frame, just after sending that frame's truth, and
applies a command during the frame in which it reads it. Hence:

* never early: the frame that applies the fault is at or after the releasing truth, ≥ T;
* late by the wait for that truth (0 to 20 ms of simulation time; 0 when T is a multiple of
  20 ms), plus the frames the plant steps while the command travels: (the ground's reaction,
  ≤ 5 ms of polling plus decoding, and the UDP latency) × the plant's speed in simulation
  seconds per wall-clock second, in whole 4 ms frames. Measured on one machine, with the
  plant freewheeling at real time and in lockstep at 1.4-2.2 times real time: 0 or 1 frame
  (the answer came back 0.4-10 ms of wall time after the command was sent). A faster plant
  is later by proportionally more frames.
  A fault due before the ground first hears the truth is sent on the first truth heard.

The answer brackets the frame that applied it: the plant sends a frame's truth before it
reads commands and answers a command as it reads it, so that frame lies in [last truth
before the COMMAND_ACK, first truth after it): at most 20 ms, recorded in
:class:`Injection` and reported. When exact times matter, let the plant apply the
scenario's faults itself (it applies them at the first frame ≥ T, before sensing it).
"""

from __future__ import annotations

import dataclasses
from collections import deque
from dataclasses import dataclass, field

from ground.fault_commands import fault_label, scenario_fault_command
from hil import wire

#: COMMAND_LONG.confirmation is a uint8: retries count 0, 1, … and stay at 255.
_MAX_CONFIRMATION = 255
RESULT_NAMES = {wire.MAV_RESULT_ACCEPTED: "ACCEPTED", wire.MAV_RESULT_DENIED: "DENIED",
                wire.MAV_RESULT_UNSUPPORTED: "UNSUPPORTED"}


def result_name(result: int | None) -> str:
    """MAV_RESULT as text (``None``: no answer)."""
    if result is None:
        return "timed out"
    entry = wire.mavlink.enums["MAV_RESULT"].get(result)
    return RESULT_NAMES.get(result) or (entry.name.removeprefix("MAV_RESULT_") if entry
                                        else f"result {result}")


class CommandExchange:
    """One fault command until it is answered or given up.

    :meth:`message_due` gives the COMMAND_LONG to send now, if any: at once, then again
    every ``resend_s`` with ``confirmation`` incremented (0, 1, 2, …), until :meth:`answer`
    is called or ``timeout_s`` has passed since the first send.
    """

    def __init__(self, command: wire.FaultCommand, resend_s: float = 1.0,
                 timeout_s: float = 5.0):
        if not resend_s > 0 or not timeout_s >= 0:
            raise ValueError("resend_s must be > 0 and timeout_s >= 0")
        wire.encode_fault_command(command)  # refuse a command that cannot be sent, now
        self.command = command
        self.resend_s = float(resend_s)
        self.timeout_s = float(timeout_s)
        self.sends = 0
        self.first_send_s: float | None = None
        self._next_send_s: float | None = None
        self.result: int | None = None
        self.answered_s: float | None = None
        self.authenticated = True  # the answer passed our signing check
        self.refused_reason: str | None = None  # why our check refused the answer

    @property
    def done(self) -> bool:
        return self.answered_s is not None

    def expired(self, now_s: float) -> bool:
        """True when no answer came within ``timeout_s`` of the first send."""
        return (not self.done and self.first_send_s is not None
                and now_s - self.first_send_s >= self.timeout_s)

    def message_due(self, now_s: float):
        """The COMMAND_LONG to send now (a new object each time), or None."""
        if self.done or self.expired(now_s):
            return None
        if self._next_send_s is not None and now_s < self._next_send_s:
            return None
        msg = wire.encode_fault_command(self.command)
        msg.confirmation = min(self.sends, _MAX_CONFIRMATION)
        if self.first_send_s is None:
            self.first_send_s = now_s
        self.sends += 1
        self._next_send_s = now_s + self.resend_s
        return msg

    def answer(self, result: int, now_s: float, authenticated: bool = True,
               refused_reason: str | None = None) -> None:
        """Record the COMMAND_ACK's result (the first answer counts)."""
        if self.done:
            return
        self.result = int(result)
        self.answered_s = now_s
        self.authenticated = authenticated
        self.refused_reason = refused_reason

    def outcome_text(self) -> str:
        """ACCEPTED / DENIED / UNSUPPORTED / timed out, with why an answer is not trusted."""
        text = result_name(self.result)
        if self.result is not None and not self.authenticated:
            why = {"bad_signature": "answer not authenticated: wrong key?",
                   "unsigned": "answer not signed: does the plant have a key?",
                   "replayed": "answer replayed or stale"}.get(self.refused_reason,
                                                             "answer not authenticated")
            text += f" ({why})"
        return text

    @property
    def accepted(self) -> bool:
        return self.authenticated and self.result == wire.MAV_RESULT_ACCEPTED


# --------------------------------------------------------------------------- schedules


@dataclass(frozen=True)
class ScheduledInjection:
    """A fault command due at simulation time ``time_us``."""

    time_us: int
    command: wire.FaultCommand
    label: str


def injections_from_scenario(scenario) -> tuple[ScheduledInjection, ...]:
    """A scenario's ``[[faults]]`` and their clears (``clear_time_s``) as fault commands,
    in the order the plant itself would apply them (by time; file order for equal times).

    Severities are the file's internal units. Raises
    :class:`ground.fault_commands.FaultArgumentError` for a fault with no wire command.
    Note: the clear of an ``airframe`` or ``elevator`` fault is SYSTEM_SERVO/OK, which clears
    both (the plant alone would clear only the one unit).
    """
    items = []
    for fault in scenario.faults:
        command = dataclasses.replace(
            scenario_fault_command(fault.unit, fault.type, fault.severity, fault.instance),
            activation_time_s=fault.time_s)
        items.append(ScheduledInjection(round(fault.time_s * 1e6), command,
                                        fault_label(command)))
        if fault.clear_time_s is not None:
            clear = dataclasses.replace(
                scenario_fault_command(fault.unit, "ok", 0.0, fault.instance),
                activation_time_s=fault.clear_time_s)
            items.append(ScheduledInjection(round(fault.clear_time_s * 1e6), clear,
                                            fault_label(clear)))
    return tuple(sorted(items, key=lambda item: item.time_us))


@dataclass(eq=False)
class Injection:
    """The record of one scheduled injection: when it was due, sent, answered, applied."""

    scheduled: ScheduledInjection
    exchange: CommandExchange
    released_us: int  # simulation time of the truth that released it
    truth_before_ack_us: int | None = None  # the frame that applied it is ≥ this …
    truth_after_ack_us: int | None = None  # … and < this
    text: str | None = None  # the plant's STATUSTEXT after the answer

    def as_dict(self) -> dict:
        ex = self.exchange
        return {
            "label": self.scheduled.label,
            "fault": wire.fault_name(self.scheduled.command),
            "time_s": self.scheduled.time_us / 1e6,
            "released_at_sim_s": self.released_us / 1e6,
            "sends": ex.sends,
            "result": result_name(ex.result),
            "outcome": ex.outcome_text(),
            "authenticated": ex.authenticated,
            "answer_wall_delay_s": (None if ex.answered_s is None or ex.first_send_s is None
                                    else ex.answered_s - ex.first_send_s),
            # the plant answered during a frame in [acknowledged_at, acknowledged_before):
            # the last truth sample before the COMMAND_ACK and the first after it
            "acknowledged_at_sim_s": _seconds(self.truth_before_ack_us),
            "acknowledged_before_sim_s": _seconds(self.truth_after_ack_us),
            **self.applied(),
            "text": self.text,
        }

    def applied(self) -> dict:
        """When the fault took effect, in simulation seconds. Accepted ahead of its activation
        time (param5): ``applied_at_sim_s`` = that time (the plant applies it at the first
        frame at or after it, §8). Accepted with no activation time, or after it ("late" in
        the plant's text): applied on arrival, in the frame of the answer, so only the
        interval ``applied_after_sim_s`` … ``applied_before_sim_s`` is known. All None when
        it was not accepted."""
        ex = self.exchange
        out = {"applied_at_sim_s": None, "applied_after_sim_s": None,
               "applied_before_sim_s": None}
        if not ex.accepted:
            return out
        activation_s = ex.command.activation_time_s
        late = self.text is not None and "late" in self.text
        if activation_s > 0 and not late and (self.truth_before_ack_us is None
                                             or self.truth_before_ack_us < activation_s * 1e6):
            out["applied_at_sim_s"] = activation_s
        else:
            out["applied_after_sim_s"] = _seconds(self.truth_before_ack_us)
            out["applied_before_sim_s"] = _seconds(self.truth_after_ack_us)
        return out


def _seconds(t_us: int | None) -> float | None:
    return None if t_us is None else t_us / 1e6


@dataclass
class InjectionScheduler:
    """Sends a schedule's commands at their simulation times, one at a time.

    Feed it the truth stream's times (:meth:`on_truth`), the COMMAND_ACKs (:meth:`on_ack`)
    and the clock (:meth:`messages_due`). Commands are sent in order, the next only once the
    previous one is answered or given up, because a COMMAND_ACK does not say which command
    it answers. Every COMMAND_LONG the plant reads gets one answer, so after a command sent
    n times and answered once, the n − 1 answers still to come are absorbed
    (``stale_acks``), not taken for the next command's.
    """

    schedule: tuple[ScheduledInjection, ...]
    lead_us: int = 2_000_000
    resend_s: float = 1.0
    timeout_s: float = 5.0
    last_truth_us: int | None = None
    done: list[Injection] = field(default_factory=list)
    current: Injection | None = None
    unexpected_acks: int = 0
    stale_acks: int = 0
    _pending: deque = field(default_factory=deque)
    _next: int = 0
    _awaiting_truth: list[Injection] = field(default_factory=list)

    def on_truth(self, t_us: int) -> list[Injection]:
        """A truth sample at simulation time ``t_us``; returns the injections whose applied
        interval this sample closes. A command is released ``lead_us`` of simulation time
        before it is due; it names its activation time (param5), so the plant applies it
        at exactly that frame whenever the datagram arrived."""
        self.last_truth_us = t_us
        while (self._next < len(self.schedule)
               and self.schedule[self._next].time_us - self.lead_us <= t_us):
            self._pending.append((self.schedule[self._next], t_us))
            self._next += 1
        closed = [i for i in self._awaiting_truth if t_us > (i.truth_before_ack_us or -1)]
        for injection in closed:
            injection.truth_after_ack_us = t_us
        self._awaiting_truth = [i for i in self._awaiting_truth if i not in closed]
        return closed

    def release_all(self, t_us: int = 0) -> None:
        """Release every command not yet released now, at simulation time ``t_us`` (``hfv
        run``: the whole schedule before frame 0, with the plant's ``--await-commands``, so
        that the flight does not depend on when a datagram arrives; each command names its
        activation time, docs/protocol.md §6)."""
        while self._next < len(self.schedule):
            self._pending.append((self.schedule[self._next], t_us))
            self._next += 1

    def messages_due(self, now_s: float) -> list:
        """The COMMAND_LONG messages to send now (0 or 1)."""
        if self.current is not None and self.current.exchange.expired(now_s):
            self.stale_acks += self.current.exchange.sends
            self.done.append(self.current)
            self.current = None
        if self.current is None and self._pending:
            scheduled, released_us = self._pending.popleft()
            self.current = Injection(scheduled, CommandExchange(
                scheduled.command, self.resend_s, self.timeout_s), released_us)
        if self.current is None:
            return []
        msg = self.current.exchange.message_due(now_s)
        return [] if msg is None else [msg]

    def on_ack(self, result: int, now_s: float, authenticated: bool = True,
               refused_reason: str | None = None) -> Injection | None:
        """A COMMAND_ACK for MAV_CMD_INJECT_FAILURE; returns the injection it answers."""
        if self.stale_acks > 0:
            self.stale_acks -= 1
            return None
        if self.current is None:
            self.unexpected_acks += 1
            return None
        injection, self.current = self.current, None
        injection.exchange.answer(result, now_s, authenticated, refused_reason)
        injection.truth_before_ack_us = self.last_truth_us
        self.stale_acks += injection.exchange.sends - 1
        self.done.append(injection)
        self._awaiting_truth.append(injection)
        return injection

    @property
    def upcoming(self) -> list[ScheduledInjection]:
        """Scheduled injections not yet released."""
        return list(self.schedule[self._next:])

    @property
    def finished(self) -> bool:
        return self._next >= len(self.schedule) and not self._pending and self.current is None
