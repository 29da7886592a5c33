"""The ground station's end of the telemetry link: what it accepts on an unsigned port.

The telemetry link (docs/protocol.md §7) is unsigned, so any local process can send
datagrams to the ground's telemetry port with any ids. The ground accepts (docs/protocol.md
§11, "What the ground accepts"):

* datagrams from **its flight computer's address** only: the source of the first datagram
  that holds a HEARTBEAT from the flight computer's ids (1, 1). A datagram from another
  address is refused (``foreign_address``; before a flight computer is heard:
  ``no_peer``). Another address becomes the flight computer (a restarted one, which binds a
  new port) only by sending such a HEARTBEAT after the current one has been silent for
  :data:`PEER_SILENCE_S` (``peer_changes`` counts it);
* from that address, packets of the flight computer's own ids (1, 1), and the plant's HIL
  packets it forwards under the plant's ids (1, 25), of the types the plant sends on the HIL
  link (:data:`ground.telemetry_log.PLANT_HIL_TYPES`). Any other source (the truth
  component (1, 26) and the plant's command-link side (1, 27), which only the signed command
  link carries, the ground's own ids, a third system) is refused (``unexpected_source``).

Refused packets are counted by reason and handed back with their sender's address; the
station writes them to its forensic tlog, never to its main tlog. Damaged packets are
counted by the codec (:class:`hil.link.LinkCounters`) as on every endpoint.
"""

from __future__ import annotations

from collections import Counter

from ground.telemetry_log import ONBOARD_SOURCE, PLANT_HIL_TYPES, PLANT_SOURCE, source_of
from hil import wire
from hil.link import LinkCounters, MavCodec, open_udp_socket

#: A new address becomes the flight computer only after the current one has been silent
#: this long (wall clock, s): a restarted flight computer is followed, a stray sender cannot
#: take the link from a flight computer that is running.
PEER_SILENCE_S = 2.0
_MAX_DATAGRAM = 65_535

Address = tuple[str, int]


def telemetry_refusal(msg) -> str | None:
    """Why a packet from the flight computer's address is refused, or None (accepted)."""
    source = source_of(msg)
    if source == ONBOARD_SOURCE:
        return None
    if source == PLANT_SOURCE and msg.get_type() in PLANT_HIL_TYPES:
        return None
    return "unexpected_source"


def _is_peer_heartbeat(msg) -> bool:
    return msg.get_type() == "HEARTBEAT" and source_of(msg) == ONBOARD_SOURCE


class TelemetryLink:
    """One UDP socket bound to ``bind``, a :class:`hil.link.MavCodec` of the ground, and the
    acceptance rule above. :meth:`poll` returns the accepted messages and the refused ones;
    :meth:`send` sends to the flight computer once it is known."""

    def __init__(self, bind: Address, link_id: int = wire.TELEMETRY_LINK_ID,
                 peer_silence_s: float = PEER_SILENCE_S):
        self._codec = MavCodec(wire.GROUND, link_id=link_id)
        self.peer_silence_s = float(peer_silence_s)
        self.remote: Address | None = None  # the flight computer's address, once heard
        self._peer_heard_s: float | None = None
        #: packets refused by this link's rule, by reason (damaged ones: :attr:`counters`)
        self.refused_counts: Counter = Counter()
        self._sock, self._selector = open_udp_socket("telemetry link", bind)
        self._closed = False

    @property
    def counters(self) -> LinkCounters:
        return self._codec.counters

    @property
    def local_address(self) -> Address:
        return self._sock.getsockname()[:2]

    @property
    def port(self) -> int:
        return self.local_address[1]

    @property
    def signed(self) -> bool:
        return False

    # ---------------------------------------------------------------- receiving
    def poll(self, timeout_s: float, now_s: float, max_datagrams: int = 10_000
             ) -> tuple[list, list[tuple[str, object, Address]]]:
        """(accepted messages, [(reason, message, sender address)] refused), from every
        datagram that has arrived (waiting up to ``timeout_s`` for the first). ``now_s``:
        ``time.monotonic()``, for the peer rule. Never raises."""
        accepted: list = []
        refused: list[tuple[str, object, Address]] = []
        if self._closed:
            return accepted, refused
        try:
            ready = self._selector.select(max(0.0, float(timeout_s)))
        except (OSError, ValueError):
            self.counters.receive_errors += 1
            return accepted, refused
        if not ready:
            return accepted, refused
        for _ in range(max_datagrams):
            try:
                datagram, address = self._sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.counters.receive_errors += 1
                continue
            self._take(self._codec.unpack(datagram), address[:2], now_s, accepted, refused)
        return accepted, refused

    def _take(self, messages: list, address: Address, now_s: float, accepted: list,
              refused: list) -> None:
        counters = self.counters
        if address != self.remote:
            silent = (self._peer_heard_s is None
                      or now_s - self._peer_heard_s >= self.peer_silence_s)
            if silent and any(_is_peer_heartbeat(m) for m in messages):
                if self.remote is not None:
                    counters.peer_changes += 1
                self.remote = address
            else:
                reason = "no_peer" if self.remote is None else "foreign_address"
                for msg in messages:
                    self._refuse(reason, msg, address, refused)
                return
        heard = False
        for msg in messages:
            reason = telemetry_refusal(msg)
            if reason is None:
                accepted.append(msg)
                heard = True
            else:
                self._refuse(reason, msg, address, refused)
        if heard:
            self._peer_heard_s = now_s

    def _refuse(self, reason: str, msg, address: Address, refused: list) -> None:
        # the codec counted it as received: move it to the refusals
        self.counters.received -= 1
        self.refused_counts[reason] += 1
        refused.append((reason, msg, address))

    # ---------------------------------------------------------------- sending
    def send(self, msg) -> bool:
        """Send one message to the flight computer; False (counted) when none is known yet
        or the socket refused."""
        if self.remote is None:
            self.counters.unsent_no_peer += 1
            return False
        datagram = self._codec.pack(msg)
        try:
            self._sock.sendto(datagram, self.remote)
        except OSError:
            self.counters.send_errors += 1
            return False
        self.counters.sent += 1
        return True

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._selector.close()
        finally:
            self._sock.close()
