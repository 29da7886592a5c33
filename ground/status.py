"""What the ground station knows, and the text of its live status. No sockets, no clock.

:class:`StationStatus` is fed every message the station reads or sends (with the wall-clock
time, from the caller) and renders a compact status block or one line:

* simulation time, altitude and speed from the plant's truth stream (command link), and
  from the flight computer's ODOMETRY on the telemetry link once it sends one (the content
  of that link is still to be defined, docs/protocol.md §7), each against the commanded
  altitude and speed when a mission (scenario) is known;
* the faults in force as the plant's answers acknowledged them, and the airframe factor
  the truth shows;
* link health per link: packets received, sent, refused (by signing, or by the telemetry
  port's rule, ground/telemetry_link.py), and rejected (the endpoint's
  :class:`hil.link.LinkCounters`: damaged or foreign packets);
* loss per source (system id, component id) from the MAVLink sequence numbers of the
  accepted packets (:class:`SequenceTracker`, docs/protocol.md §2);
* the plant's own counters (its NAMED_VALUE_INT, docs/protocol.md §8) and its last text.

Sequence numbers: every source numbers its packets on its own counter, shared by all the
links it sends on, and packets forwarded by the flight computer keep their source's number.
Each source reaches the station by one path (the plant's HIL side (1, 25) through the flight
computer, its command-link side (1, 27) directly), but a network may still reorder or
duplicate packets: the tracker takes a number up to :data:`REORDER_WINDOW` behind the newest as late
(reordered) or, if it had arrived, a duplicate. A number missing once the newest is
``REORDER_WINDOW`` ahead, or still missing at the end, is lost: a packet lost on the way, or
one the sender addressed elsewhere (the plant's answers to another sender, or its stream
while another ground process held the link). Refused packets never move the count.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np

from ground.fault_commands import AcknowledgedFaults, fault_label
from hil import wire
from hil.measurements import TruthSample
from hil.mission import reference_commands
from hil.parameters import nominal

LINKS = ("command", "telemetry")


#: How far (in sequence numbers) behind a source's newest packet a late packet is still
#: taken as reordered; 8-bit numbers leave 256 − this for gaps (a run of more lost packets
#: in a row is undercounted by a multiple of 256).
REORDER_WINDOW = 64


class _SourceSequence:
    """The sequence numbers of one source, unwrapped (0, 1, …, 255, 256, …)."""

    __slots__ = ("first", "newest", "missing", "order", "received", "lost", "reordered",
                 "duplicates")

    def __init__(self, seq: int) -> None:
        self.first = seq  # the oldest number known of this source
        self.newest = seq
        self.missing: set[int] = set()
        self.order: deque[int] = deque()  # the missing numbers, oldest first
        self.received = 1
        self.lost = 0  # missing for good (REORDER_WINDOW behind the newest)
        self.reordered = 0
        self.duplicates = 0

    def observe(self, seq: int) -> None:
        self.received += 1
        ahead = (seq - self.newest - 1) % 256
        if ahead < 256 - REORDER_WINDOW:  # the next number, or a gap before it
            unwrapped = self.newest + 1 + ahead
            for number in range(self.newest + 1, unwrapped):
                self.missing.add(number)
                self.order.append(number)
            self.newest = unwrapped
            horizon = unwrapped - REORDER_WINDOW
            while self.order and self.order[0] <= horizon:
                number = self.order.popleft()
                if number in self.missing:
                    self.missing.discard(number)
                    self.lost += 1
            return
        unwrapped = self.newest + 1 + ahead - 256  # behind the newest
        if unwrapped in self.missing:
            self.missing.discard(unwrapped)
            self.reordered += 1
        elif unwrapped < self.first:  # sent before the first one heard, overtaken by it
            for number in range(self.first - 1, unwrapped, -1):
                self.missing.add(number)
                self.order.appendleft(number)
            self.first = unwrapped
            self.reordered += 1
        else:
            self.duplicates += 1

    def as_dict(self) -> dict:
        return {"received": self.received, "lost": self.lost + len(self.missing),
                "reordered": self.reordered, "duplicates": self.duplicates}


class SequenceTracker:
    """Lost, reordered and duplicated packets per source (system id, component id)."""

    def __init__(self) -> None:
        self._sources: dict[tuple[int, int], _SourceSequence] = {}

    def observe(self, source: tuple[int, int], seq: int) -> None:
        """Record packet ``seq`` (0…255) of ``source``."""
        state = self._sources.get(source)
        if state is None:
            self._sources[source] = _SourceSequence(int(seq))
        else:
            state.observe(int(seq))

    def lost(self, source: tuple[int, int]) -> int:
        """Packets of ``source`` missing so far (those still inside the reorder window
        included: at the end of a flight, every gap is a loss)."""
        state = self._sources.get(source)
        return 0 if state is None else state.lost + len(state.missing)

    @property
    def lost_total(self) -> int:
        return sum(self.lost(source) for source in self._sources)

    @property
    def duplicates_total(self) -> int:
        return sum(state.duplicates for state in self._sources.values())

    def as_dict(self) -> dict:
        """``{"SYS/COMP": {received, lost, reordered, duplicates}}``, sources in order."""
        return {f"{s}/{c}": self._sources[(s, c)].as_dict() for s, c in sorted(self._sources)}


@dataclass
class LinkStatistics:
    """Counts of one link as the station saw it."""

    received: int = 0  # accepted
    refused: int = 0  # refused (signing, telemetry rule, source): forensic tlog, never input
    sent: int = 0
    last_received_s: float | None = None  # an accepted packet
    by_type: Counter = field(default_factory=Counter)  # accepted packets

    def as_dict(self) -> dict:
        return {"received": self.received, "refused": self.refused, "sent": self.sent,
                "by_type": dict(self.by_type)}


@dataclass
class OnboardView:
    """What the flight computer's telemetry said last."""

    heartbeat_s: float | None = None
    altitude_ft: float | None = None  # from ODOMETRY, if it sends one
    speed_fps: float | None = None
    t_us: int | None = None
    values: dict[str, float] = field(default_factory=dict)  # NAMED_VALUE_FLOAT / _INT


class StatusTextAssembler:
    """Long STATUSTEXTs put back together from their chunks (MAVLink 2 ``id``/``chunk_seq``).

    ``id`` 0 is a whole text. Other ids collect chunks per (sender, id) until one holding a
    null character (shorter than 50 bytes) ends the text; a chunk that never came is shown as
    "…". At most :attr:`PENDING` unfinished texts are kept: the oldest is then given out as
    it is, so a lost last chunk cannot hold text (or memory) back for ever."""

    PENDING = 8

    def __init__(self) -> None:
        self._parts: dict[tuple, dict[int, str]] = {}

    @staticmethod
    def _joined(parts: dict[int, str]) -> str:
        return "".join(parts.get(i, "…") for i in range(max(parts) + 1))

    def add(self, msg) -> str | None:
        """The whole text this chunk completes, or None while chunks are missing."""
        text = str(msg.text)
        text_id = int(getattr(msg, "id", 0) or 0)
        if text_id == 0:
            return text
        key = (msg.get_srcSystem(), msg.get_srcComponent(), text_id)
        parts = self._parts.setdefault(key, {})
        parts[int(getattr(msg, "chunk_seq", 0) or 0)] = text
        if len(text.encode("ascii", errors="replace")) < wire.STATUSTEXT_LEN:
            return self._joined(self._parts.pop(key))
        if len(self._parts) > self.PENDING:
            return self._joined(self._parts.pop(next(iter(self._parts))))
        return None


#: The unit systems of the live status: (name shown, altitude unit, speed unit, factor from
#: the model's ft and ft/s). SI is the wire's (docs/protocol.md §2); ft is the model's
#: (Parker et al. 2007) and the scenarios'.
UNIT_SYSTEMS = {
    "si": ("SI", "m", "m/s", 0.3048),  # exact: 1 ft = 0.3048 m by definition
    "ft": ("ft", "ft", "ft/s", 1.0),
}


class StationStatus:
    """The ground station's picture of the flight, updated message by message.

    ``mission`` (a :class:`hil.mission.Mission` or a scenario) gives the commanded altitude
    and speed at each simulation time; None when unknown.
    """

    def __init__(self, mission=None, units: str = "si"):
        if units not in UNIT_SYSTEMS:
            raise ValueError(f"units must be one of {', '.join(UNIT_SYSTEMS)}, got {units!r}")
        self.mission = mission
        self.units = units
        self.links = {name: LinkStatistics() for name in LINKS}
        self.sequences = SequenceTracker()
        self.truth: TruthSample | None = None
        self.truth_s: float | None = None
        self.bad_truth = 0
        self.plant_heartbeat_s: float | None = None
        self.plant_counters: dict[str, int] = {}
        self.plant_text: str | None = None
        self._texts = StatusTextAssembler()
        self.onboard = OnboardView()
        self.faults = AcknowledgedFaults()  # in force
        #: accepted ahead of their activation time, not yet in force: (time s, command)
        self.scheduled_faults: list[tuple[float, wire.FaultCommand]] = []
        self.notes: list[str] = []
        self._nominal_aero = nominal().aero.as_array()

    # ------------------------------------------------------------------ input
    def on_sent(self, link: str, msg) -> None:
        self.links[link].sent += 1

    def on_received(self, link: str, msg, now_s: float, accepted: bool = True) -> None:
        """One message read on ``link``. ``accepted`` False: refused (only counted: neither
        its content nor its sequence number is used, and it does not count as hearing the
        sender)."""
        stats = self.links[link]
        if not accepted:
            stats.refused += 1
            return
        kind = msg.get_type()
        stats.by_type[kind] += 1
        stats.last_received_s = now_s
        stats.received += 1
        self.sequences.observe((msg.get_srcSystem(), msg.get_srcComponent()), msg.get_seq())
        if link == "command":
            self._on_plant(msg, kind, now_s)
        else:
            self._on_onboard(msg, kind, now_s)

    def _on_plant(self, msg, kind: str, now_s: float) -> None:
        if kind == "DEBUG_FLOAT_ARRAY":
            try:
                self.truth = wire.decode_truth(msg)
            except wire.WireError:
                self.bad_truth += 1
                return
            self.truth_s = now_s
            self._faults_due(self.truth.t_us / 1e6)
        elif kind == "HEARTBEAT":
            self.plant_heartbeat_s = now_s
        elif kind == "NAMED_VALUE_INT":
            name, value = wire.decode_named_value(msg)
            self.plant_counters[name] = value
        elif kind == "STATUSTEXT":
            text = self._texts.add(msg)
            if text is not None:
                self.plant_text = text

    def _on_onboard(self, msg, kind: str, now_s: float) -> None:
        view = self.onboard
        own = msg.get_srcComponent() == wire.ONBOARD.component_id
        if kind != "ODOMETRY" and not own:
            return  # the plant's forwarded HIL-link HEARTBEAT and counters are not the computer's
        if kind == "HEARTBEAT":
            view.heartbeat_s = now_s
        elif kind == "ODOMETRY":
            try:
                nav = wire.decode_odometry(msg)
            except wire.WireError:
                return
            view.altitude_ft = float(-nav.position_ned[2])
            view.speed_fps = float(math.hypot(nav.velocity_ned[0], nav.velocity_ned[2]))
            view.t_us = nav.t_us
        elif kind in ("NAMED_VALUE_FLOAT", "NAMED_VALUE_INT"):
            name, value = wire.decode_named_value(msg)
            view.values[name] = value

    def on_fault_accepted(self, command: wire.FaultCommand) -> None:
        """An ACCEPTED command: in force at once, or, named with a later activation time
        (param5), scheduled until the truth stream reaches that time."""
        t_s = self.sim_time_s
        if command.activation_time_s > 0 and (t_s is None or command.activation_time_s > t_s):
            self.scheduled_faults.append((command.activation_time_s, command))
            self.scheduled_faults.sort(key=lambda item: item[0])
        else:
            self.faults = self.faults.apply(command)

    def _faults_due(self, t_s: float) -> None:
        while self.scheduled_faults and self.scheduled_faults[0][0] <= t_s:
            _, command = self.scheduled_faults.pop(0)
            self.faults = self.faults.apply(command)

    @property
    def scheduled_labels(self) -> list[str]:
        """The accepted faults not yet in force, as "label at T s"."""
        return [f"{fault_label(c)} at {t:.3f} s" for t, c in self.scheduled_faults]

    # ------------------------------------------------------------------ derived values
    @property
    def sim_time_s(self) -> float | None:
        return None if self.truth is None else self.truth.t_us / 1e6

    def commands_at(self, t_s: float | None) -> tuple[float, float] | None:
        """(commanded altitude ft, commanded speed ft/s) at ``t_s``, if a mission is known."""
        if self.mission is None or t_s is None:
            return None
        ref = reference_commands(self.mission, t_s)
        return float(ref.altitude_ft), float(ref.speed_fps)

    @property
    def aero_factor(self) -> float | None:
        """The factor the truth's aerodynamic coefficients carry against the published
        ones, when they all carry the same (airframe damage); NaN when they differ."""
        if self.truth is None:
            return None
        ratios = np.asarray(self.truth.aero) / self._nominal_aero
        if np.allclose(ratios, ratios[0], rtol=1e-5):
            return float(ratios[0])
        return math.nan

    # ------------------------------------------------------------------ text
    def _vehicle_text(self, altitude_ft, speed_fps, t_s) -> str:
        _, h_unit, v_unit, k = UNIT_SYSTEMS[self.units]
        h, v = altitude_ft * k, speed_fps * k
        commands = self.commands_at(t_s)
        if commands is None:
            return f"h {h:10.1f} {h_unit}  V {v:8.2f} {v_unit}"
        h_cmd, v_cmd = commands[0] * k, commands[1] * k
        return (f"h {h:10.1f} {h_unit} (cmd {h_cmd:.1f}, err {h - h_cmd:+.1f})  "
                f"V {v:8.2f} {v_unit} (cmd {v_cmd:.2f}, err {v - v_cmd:+.2f})")

    @property
    def units_text(self) -> str:
        """Which unit system the status uses, e.g. "units SI (m, m/s; the wire's)"."""
        name, h_unit, v_unit, _ = UNIT_SYSTEMS[self.units]
        whose = "the wire's" if self.units == "si" else "the model's; the wire is SI"
        return f"units {name} ({h_unit}, {v_unit}; {whose})"

    def _link_text(self, name: str, counters) -> str:
        s = self.links[name]
        text = f"{name} rx {s.received}"
        if s.refused:
            text += f" (refused {s.refused})"
        text += f" tx {s.sent}"
        if counters is not None:
            text += f" rejected {counters.dropped}"
            if counters.signing_rejected:
                text += f"+{counters.signing_rejected} by signing"
        return text

    @staticmethod
    def _age(now_s: float, then_s: float | None) -> str:
        return "never" if then_s is None else f"{now_s - then_s:.1f} s ago"

    def render_block(self, now_s: float, link_counters: dict | None = None,
                     upcoming: list | None = None) -> list[str]:
        """The status as a few lines. ``link_counters``: link name → LinkCounters;
        ``upcoming``: scheduled injections not yet sent."""
        link_counters = link_counters or {}
        lines = []
        t_s = self.sim_time_s
        sim = "sim t     -    " if t_s is None else f"sim t {t_s:9.3f} s"
        plant = self._age(now_s, self.links["command"].last_received_s)
        onboard = self._age(now_s, self.links["telemetry"].last_received_s)
        lines.append(f"{sim} | plant heard {plant} | onboard heard {onboard} | "
                     f"{self.units_text}")
        if self.truth is not None:
            factor = self.aero_factor
            aero = ("aero ≠ published" if factor is not None and math.isnan(factor)
                    else f"aero ×{factor:.3f}")
            vehicle = self._vehicle_text(self.truth.state[0], self.truth.state[1], t_s)
            lines.append(f"truth    {vehicle}  {aero}")
        else:
            lines.append("truth    (no truth stream yet)")
        ob = self.onboard
        if ob.altitude_ft is not None:
            vehicle = self._vehicle_text(ob.altitude_ft, ob.speed_fps, ob.t_us / 1e6)
            lines.append(f"onboard  {vehicle}")
        faults = ", ".join(self.faults.active) or "none acknowledged"
        line = f"faults   in force: {faults}"
        if self.scheduled_faults:
            line += f" | scheduled: {', '.join(self.scheduled_labels)}"
        if upcoming:
            nxt = upcoming[0]
            line += f" | next: {nxt.label} at {nxt.time_us / 1e6:.3f} s"
        lines.append(line)
        lines.append("links    " + " | ".join(self._link_text(n, link_counters.get(n))
                                              for n in LINKS))
        sources = self.sequences.as_dict()
        if sources:
            lines.append("lost     " + " ".join(f"{k} {v['lost']}" for k, v in sources.items()))
        if self.plant_counters:
            lines.append("plant    " + " ".join(f"{k} {v}" for k, v in self.plant_counters.items()))
        if self.plant_text:
            lines.append(f"text     {self.plant_text}")
        return lines

    def render_line(self, now_s: float, link_counters: dict | None = None) -> str:
        """The status as one line (for logs and non-terminal output)."""
        link_counters = link_counters or {}
        parts = []
        t_s = self.sim_time_s
        parts.append("t=-" if t_s is None else f"t={t_s:.3f}s")
        if self.truth is not None:
            _, h_unit, v_unit, k = UNIT_SYSTEMS[self.units]
            h, v = float(self.truth.state[0]) * k, float(self.truth.state[1]) * k
            commands = self.commands_at(t_s)
            if commands is None:
                parts.append(f"h={h:.1f}{h_unit} V={v:.2f}{v_unit}")
            else:
                parts.append(f"h={h:.1f}{h_unit}({h - commands[0] * k:+.1f}) "
                             f"V={v:.2f}{v_unit}({v - commands[1] * k:+.2f})")
        parts.append(f"faults=[{', '.join(self.faults.active)}]")
        if self.scheduled_faults:
            parts.append(f"scheduled=[{', '.join(self.scheduled_labels)}]")
        for name in LINKS:
            s, c = self.links[name], link_counters.get(name)
            rejected = 0 if c is None else c.dropped + c.signing_rejected
            parts.append(f"{name[:3]} rx={s.received} rej={rejected} ref={s.refused}")
        parts.append(f"lost={self.sequences.lost_total}")
        parts.append(f"units={UNIT_SYSTEMS[self.units][0]}")
        if self.plant_counters:
            keys = ("cmd_ok", "cmd_deny", "sig_rej", "ls_miss")
            parts.append(" ".join(f"{k}={self.plant_counters[k]}" for k in keys
                                  if k in self.plant_counters))
        return " ".join(parts)
