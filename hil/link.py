"""The UDP edge of every process: one MAVLink 2 endpoint over one UDP socket.

:class:`MavEndpoint` binds a UDP socket and owns one :class:`MavCodec`, which owns one
pymavlink ``MAVLink`` object created for MAVLink 2 from the start (DESIGN §3: a parser that
starts in MAVLink 1 and switches makes a new object and silently drops the signing key).
The same object packs outgoing messages (sequence numbers, ids, signature) and checks incoming
ones, so the signing timestamps of both directions live in one place.

Receiving never raises. Each datagram is parsed on its own (a truncated packet cannot corrupt
the next datagram); every packet that is not accepted is dropped and counted in
:class:`LinkCounters`. Checks, in order, per packet:

1. framing (MAVLink 2 magic 0xFD, known incompat flags, complete length) — else ``malformed``
   and the rest of the datagram is dropped; a MAVLink 1 packet (0xFE) → ``not_mavlink2``;
2. message id known to the ``common`` dialect — else ``unknown_message``;
3. CRC (with the message's CRC_EXTRA) — else ``bad_crc``;
4. on a signed link: signature present — else ``unsigned_rejected``; signature valid for our
   key — else ``bad_signature``; timestamp newer than the last accepted one of the same
   (link id, system, component) stream, and for a new stream not more than 60 s older than
   our own timestamp — else ``replayed``; not more than 60 s (:data:`FUTURE_TOLERANCE_S`)
   ahead of our wall clock — else ``future_timestamp``;
5. payload decodes — else ``malformed``.

How pymavlink 2.4.50 signing behaves (read in ``dialects/v20/common.py``), and why step 4 is
done partly here: ``MAVLink.decode`` raises ``MAVError("Invalid signature")`` for an unsigned
packet (when ``signing.allow_unsigned_callback`` is None; ``reject_count``/``unsigned_count``
move only when a callback is set), for a bad signature and for a replay alike, and counts the
last two together in ``signing.badsig_count``. Its ``check_signature`` records the packet's
timestamp for the stream *before* it compares the signature, so one forged packet with a large
timestamp would make every later genuine packet of that stream look replayed. We therefore
verify the signature (SHA-256 of key + packet, first 6 bytes, as the MAVLink 2 spec defines it)
before handing the packet to pymavlink; a packet that passes our check and is then refused by
pymavlink (``badsig_count`` moved) is a replay. ``sign_packet`` adds 1 to
``signing.timestamp`` per packet and never follows the clock; :meth:`MavCodec.pack` raises it
to the wall clock (10 µs units since 2015-01-01) before each send, as the spec asks.
"""

from __future__ import annotations

import dataclasses
import hashlib
import hmac
import operator
import os
import secrets
import selectors
import socket
import stat
import struct
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from hil import wire
from hil.wire import mavlink

#: MAVLink 2 signing key length, bytes.
SIGNING_KEY_LEN = 32
#: Start of the MAVLink 2 signing time base: 2015-01-01T00:00:00Z, Unix seconds.
SIGNING_EPOCH_UNIX_S = 1_420_070_400
_SIGNATURE_BLOCK_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN  # link id 1 + timestamp 6 + sig 6
_SIGNATURE_LEN = 6
_HEADER_LEN_V1 = mavlink.HEADER_LEN_V1
_HEADER_LEN_V2 = mavlink.HEADER_LEN_V2
_CRC_LEN = 2
_IFLAG_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
_MAX_DATAGRAM = 65_535
_RECEIVE_BUFFER_BYTES = 1 << 20
#: Refused packets kept between two :meth:`MavCodec.take_refused` calls (the rest are only
#: counted), so a flood of forged packets cannot grow memory.
MAX_REFUSED_KEPT = 64
#: A correctly signed packet whose timestamp is further ahead of our wall clock than this is
#: refused (``future_timestamp``), s. Two hosts' clocks may differ by this much.
FUTURE_TOLERANCE_S = 60


class SequenceRegistry:
    """The MAVLink sequence number of each source (system id, component id) of a process.

    MAVLink numbers the packets of each component on one 8-bit counter, whatever link they
    leave on, and a receiver counts loss per (system, component) source (pymavlink's
    ``mavutil`` and ``mavloss.py`` do). Every :class:`MavCodec` of a process therefore takes
    its numbers here (:data:`SEQUENCES`), one counter per (system, component): the plant's
    HIL side (component 25), its truth stream (26) and its command-link side (27) count
    separately, and the flight computer's HIL and telemetry endpoints share the counter of
    (1, 1) (docs/protocol.md §2, "Sequence numbers"). A test gives a codec its own registry
    to start from 0.
    """

    def __init__(self) -> None:
        self._next: dict[tuple[int, int], int] = {}

    def peek(self, system_id: int, component_id: int) -> int:
        """The number the next packet of (system, component) will carry."""
        return self._next.get((system_id, component_id), 0)

    def take(self, system_id: int, component_id: int) -> int:
        """The number of the packet being packed now; advances the counter (mod 256)."""
        key = (system_id, component_id)
        seq = self._next.get(key, 0)
        self._next[key] = (seq + 1) % 256
        return seq

    def set_next(self, system_id: int, component_id: int, seq: int) -> None:
        """Set the next number (after pymavlink's own ``send`` advanced its counter)."""
        self._next[(system_id, component_id)] = int(seq) % 256


#: The process's sequence counters, shared by every codec that is not given its own.
SEQUENCES = SequenceRegistry()


def _checked_key(key: bytes) -> bytes:
    key = bytes(key)
    if len(key) != SIGNING_KEY_LEN:
        raise ValueError(f"a MAVLink 2 signing key has {SIGNING_KEY_LEN} bytes, got {len(key)}")
    return key


def signing_timestamp_now() -> int:
    """The MAVLink 2 signing timestamp for the current wall clock: 10 µs units since 2015."""
    return int(max(time.time() - SIGNING_EPOCH_UNIX_S, 0.0) * 100_000)


@dataclass
class LinkCounters:
    """What one endpoint saw and did. Every rejected packet lands in exactly one counter."""

    datagrams: int = 0  # datagrams received, whatever they held
    received: int = 0  # messages accepted (returned by poll)
    malformed: int = 0  # garbage, bad framing, truncation, unknown incompat flags, bad payload
    bad_crc: int = 0  # CRC mismatch
    unknown_message: int = 0  # message id not in the common dialect
    not_mavlink2: int = 0  # MAVLink 1 packets (this system speaks MAVLink 2 only)
    unsigned_rejected: int = 0  # unsigned packets on a signed link
    bad_signature: int = 0  # signature not made with our key (or the packet was altered)
    replayed: int = 0  # correctly signed, but its timestamp is not newer (replay or stale)
    receive_errors: int = 0  # socket errors while receiving
    sent: int = 0  # messages sent
    unsent_no_peer: int = 0  # messages not sent because no remote address is known yet
    send_errors: int = 0  # messages not sent because of a socket error
    peer_changes: int = 0  # times a learned remote address changed
    foreign: int = 0  # accepted packets from an address other than the peer (ignored)
    future_timestamp: int = 0  # correctly signed, timestamp too far ahead of our clock

    @property
    def dropped(self) -> int:
        """Packets dropped as damaged or foreign (the plant's ``rx_bad``)."""
        return self.malformed + self.bad_crc + self.unknown_message + self.not_mavlink2

    @property
    def signing_rejected(self) -> int:
        """Packets rejected by signing (the plant's ``sig_rej``)."""
        return self.unsigned_rejected + self.bad_signature + self.replayed + self.future_timestamp

    def snapshot(self) -> LinkCounters:
        """A copy, for logs and for differences between two moments."""
        return dataclasses.replace(self)


class MavCodec:
    """MAVLink 2 packing and checked unpacking of datagrams, optionally signed. No socket.

    ``identity`` gives the source system/component of packed messages. With ``key`` (32
    bytes) every outgoing packet is signed with ``link_id`` and every incoming packet must be
    signed with the same key and carry a fresh timestamp.

    Two paths give the same bytes and the same message objects (``tests/test_link.py``
    checks both on every message type of the dialect, signed and unsigned):

    * ``reference=True``: every packet goes through pymavlink's own ``MAVLink.send`` and
      ``MAVLink.decode`` (the clear form, and the baseline of ``tools/bench_codec.py``);
    * the default fast path: the payload is still packed and unpacked by the message class's
      own pymavlink ``struct`` (``msg.unpacker``) and CRC_EXTRA, but the header, the CRC
      (``fastcrc``'s CRC-16/MCRF4XX, the function pymavlink itself uses) and the signature are
      put together here in one pass, without pymavlink's per-packet ``MAVLink_header`` and
      ``x25crc`` objects, its byte-by-byte trailing-zero loop and its repeated
      ``bytearray`` copies. On a signed link, received packets still go through pymavlink's
      ``decode`` (it owns the replay timestamps of each stream).
    """

    def __init__(self, identity: wire.Identity, key: bytes | None = None, link_id: int = 0,
                 reference: bool = False, sequences: SequenceRegistry | None = None):
        self._identity = identity
        #: where packed packets take their sequence numbers: per (system, component), shared
        #: by the process's codecs (:data:`SEQUENCES`) unless a registry is given
        self._sequences = SEQUENCES if sequences is None else sequences
        self._reference = bool(reference) or _mcrf4xx is None  # no fastcrc: pymavlink
        self._mav = wire.new_mavlink(identity)
        self._mav.file = _Outbox()
        self._key: bytes | None = None
        self.counters = LinkCounters()
        #: Packets refused by signing, decoded without the key so the receiver can answer
        #: them (the plant DENIES a refused fault command): (reason, message), oldest first,
        #: at most :data:`MAX_REFUSED_KEPT`; :meth:`take_refused` empties it.
        self.refused: list[tuple[str, mavlink.MAVLink_message]] = []
        self._plain = wire.new_mavlink(identity)  # no key: reads refused packets, never accepts
        if key is not None:
            key = _checked_key(key)
            if not 0 <= link_id <= 255:
                raise ValueError(f"signing link id must be 0..255, got {link_id}")
            self._key = key
            signing = self._mav.signing
            signing.secret_key = key
            signing.sign_outgoing = True
            signing.link_id = link_id
            signing.timestamp = signing_timestamp_now()
            signing.allow_unsigned_callback = None  # unsigned packets are never accepted

    @property
    def mav(self) -> mavlink.MAVLink:
        """The one pymavlink object of this codec (do not replace its ``signing``)."""
        return self._mav

    @property
    def identity(self) -> wire.Identity:
        return self._identity

    @property
    def signed(self) -> bool:
        """True when a signing key is set."""
        return self._key is not None

    def pack(self, msg: mavlink.MAVLink_message, component_id: int | None = None) -> bytes:
        """Pack ``msg`` (the next sequence number of the (system, component) it is sent as,
        :class:`SequenceRegistry`; our system id, ``component_id`` or ours; signed when
        keyed). After this, ``msg.get_msgbuf()`` holds the same bytes (for the tlog).

        Raises :class:`hil.wire.WireError` if a field does not fit its type.
        """
        if self._key is not None:
            signing = self._mav.signing
            signing.timestamp = max(signing.timestamp, signing_timestamp_now())
        layout = None if self._reference else _layout(type(msg))
        if layout is None or self._mav.send_callback is not None:
            return self._pack_with_pymavlink(msg, component_id)
        try:
            payload = layout.pack_payload(msg)
        except Exception as error:  # struct.error, IndexError, ...: a field does not fit
            raise wire.WireError(f"cannot pack {msg.get_type()}: {error}") from error
        return self._frame(msg, payload, layout.crc_extra,
                           self._mav.srcComponent if component_id is None else component_id)

    def _frame(self, msg: mavlink.MAVLink_message, payload: bytes, crc_extra: bytes,
               component_id: int) -> bytes:
        """Header + payload + CRC (+ signature) of ``msg``, byte for byte what pymavlink's
        ``MAVLink_message._pack`` and ``sign_packet`` make; the pymavlink bookkeeping of
        ``MAVLink.send`` (sequence number, totals) and of the message (``get_msgbuf()``,
        header, CRC) is done the same way."""
        mav = self._mav
        signing = mav.signing
        # MAVLink 2 drops the payload's trailing zero bytes, keeping at least one byte.
        stripped = payload.rstrip(b"\x00") or payload[:1]
        incompat_flags = _IFLAG_SIGNED if signing.sign_outgoing else 0
        msg_id = msg._header.msgId
        seq = self._sequences.take(mav.srcSystem, component_id)
        length = len(stripped)
        body = _HEADER_V2.pack(mavlink.PROTOCOL_MARKER_V2, length, incompat_flags, 0, seq,
                               mav.srcSystem, component_id, msg_id & 0xFFFF, msg_id >> 16)
        body += stripped
        # CRC-16/MCRF4XX over the header after the magic byte, the payload, then CRC_EXTRA.
        crc = _mcrf4xx(crc_extra, _mcrf4xx(body[1:], 0xFFFF))
        packet = body + _CRC.pack(crc)
        if incompat_flags:
            # signature block: link id, 48-bit timestamp (10 µs units), then the first 6 bytes
            # of SHA-256(secret key + packet up to and including the timestamp).
            packet += _SIGNATURE_HEAD.pack(signing.link_id, signing.timestamp)[:7]
            packet += hashlib.sha256(signing.secret_key + packet).digest()[:_SIGNATURE_LEN]
            signing.timestamp += 1
        msg._payload = stripped
        msg._header = mavlink.MAVLink_header(msg_id, incompat_flags, 0, length, seq,
                                             mav.srcSystem, component_id)
        msg._msgbuf = bytearray(packet)
        msg._crc = crc
        mav.seq = (seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(packet)
        return packet

    def _pack_with_pymavlink(self, msg: mavlink.MAVLink_message,
                             component_id: int | None) -> bytes:
        """The reference path: pymavlink's ``MAVLink.send`` (its counter set from, and given
        back to, the registry's counter of the component sent as)."""
        mav = self._mav
        saved_component = mav.srcComponent
        source = (mav.srcSystem, saved_component if component_id is None else component_id)
        mav.srcComponent = source[1]
        mav.seq = self._sequences.peek(*source)
        try:
            mav.send(msg)  # packs, signs, writes to the outbox, advances seq
        except Exception as error:  # struct.error, OverflowError, ...: a field does not fit
            raise wire.WireError(f"cannot pack {msg.get_type()}: {error}") from error
        finally:
            mav.srcComponent = saved_component
        self._sequences.set_next(*source, mav.seq)
        return self._mav.file.take()

    def unpack(self, datagram: bytes) -> list[mavlink.MAVLink_message]:
        """Every accepted message of one datagram, in order. Never raises; counts the rest."""
        counters = self.counters
        counters.datagrams += 1
        data = bytes(datagram)
        messages: list[mavlink.MAVLink_message] = []
        if not data:
            counters.malformed += 1
            return messages
        index = 0
        while index < len(data):
            remaining = len(data) - index
            magic = data[index]
            if magic == mavlink.PROTOCOL_MARKER_V2:
                if remaining < _HEADER_LEN_V2 + _CRC_LEN:
                    counters.malformed += 1
                    break
                payload_len = data[index + 1]
                incompat_flags = data[index + 2]
                if incompat_flags & ~_IFLAG_SIGNED:
                    counters.malformed += 1
                    break
                total = _HEADER_LEN_V2 + payload_len + _CRC_LEN
                if incompat_flags & _IFLAG_SIGNED:
                    total += _SIGNATURE_BLOCK_LEN
                if total > remaining:
                    counters.malformed += 1
                    break
                msg = self._accept(data[index : index + total], payload_len, incompat_flags)
                index += total
                if msg is not None:
                    messages.append(msg)
            elif magic == mavlink.PROTOCOL_MARKER_V1:
                if remaining < _HEADER_LEN_V1 + _CRC_LEN:
                    counters.malformed += 1
                    break
                total = _HEADER_LEN_V1 + data[index + 1] + _CRC_LEN
                if total > remaining:
                    counters.malformed += 1
                    break
                counters.not_mavlink2 += 1
                index += total
            else:
                counters.malformed += 1
                break
        return messages

    def _accept(
        self, packet: bytes, payload_len: int, incompat_flags: int
    ) -> mavlink.MAVLink_message | None:
        """Check and decode one framed MAVLink 2 packet; None (and counted) when refused."""
        if self._reference:
            return self._accept_with_pymavlink(packet, payload_len, incompat_flags)
        counters = self.counters
        msg_id = packet[7] | packet[8] << 8 | packet[9] << 16
        msg_class = mavlink.mavlink_map.get(msg_id)
        if msg_class is None:
            counters.unknown_message += 1
            return None
        layout = _layout(msg_class)
        crc_end = _HEADER_LEN_V2 + payload_len
        crc = packet[crc_end] | packet[crc_end + 1] << 8
        if _mcrf4xx(layout.crc_extra, _mcrf4xx(packet[1:crc_end], 0xFFFF)) != crc:
            counters.bad_crc += 1
            return None
        if self._key is not None:
            if self._signature_refused(packet, incompat_flags) or self._too_far_ahead(packet):
                return None
            return self._decode_with_pymavlink(packet)  # replay check: pymavlink's streams
        if incompat_flags & _IFLAG_SIGNED:
            self._mav.signing.sig_count += 1  # as pymavlink's decode counts them
        try:
            msg = layout.decode(packet, payload_len, incompat_flags, crc)
        except Exception:  # a constructor refusing the values: network input never raises
            counters.malformed += 1
            return None
        counters.received += 1
        return msg

    def _signature_refused(self, packet: bytes, incompat_flags: int) -> bool:
        """On a signed link: True (counted, kept) when ``packet`` is unsigned or not signed
        with our key."""
        if not incompat_flags & _IFLAG_SIGNED:
            self.counters.unsigned_rejected += 1
            self._keep_refused("unsigned", packet)
            return True
        expected = hashlib.sha256(self._key + packet[:-_SIGNATURE_LEN]).digest()
        if not hmac.compare_digest(expected[:_SIGNATURE_LEN], packet[-_SIGNATURE_LEN:]):
            self.counters.bad_signature += 1
            self._keep_refused("bad_signature", packet)
            return True
        return False

    def _too_far_ahead(self, packet: bytes) -> bool:
        """On a signed link, for a packet whose signature we verified: True (counted, kept)
        when its timestamp is more than :data:`FUTURE_TOLERANCE_S` ahead of our clock (the
        wall clock, or our own signing timestamp if that is ahead).
        pymavlink would accept it, record it as its stream's newest timestamp and then refuse
        the sender's real packets as replayed until the clock caught up (and raise our own
        sending timestamp); the MAVLink signing guidance lets a receiver refuse such a
        timestamp."""
        timestamp = int.from_bytes(packet[-12:-6], "little")
        # our clock: the wall clock, or our signing timestamp when it is ahead (it moves
        # only with the wall clock and with packets accepted here)
        ours = max(signing_timestamp_now(), self._mav.signing.timestamp)
        if timestamp <= ours + FUTURE_TOLERANCE_S * 100_000:
            return False
        self.counters.future_timestamp += 1
        self._keep_refused("future_timestamp", packet)
        return True

    def _decode_with_pymavlink(self, packet: bytes) -> mavlink.MAVLink_message | None:
        """pymavlink's ``decode`` of a framed packet whose CRC (and signature) we checked."""
        counters = self.counters
        badsig_before = self._mav.signing.badsig_count
        try:
            msg = self._mav.decode(bytearray(packet))
        except Exception:  # MAVError (or anything else): network input must never raise
            if self._mav.signing.badsig_count > badsig_before:
                counters.replayed += 1  # signature verified above: only the timestamp failed
                self._keep_refused("replayed", packet)
            else:
                counters.malformed += 1
            return None
        counters.received += 1
        return msg

    def _accept_with_pymavlink(
        self, packet: bytes, payload_len: int, incompat_flags: int
    ) -> mavlink.MAVLink_message | None:
        """The reference path of :meth:`_accept`: pymavlink's ``x25crc`` and ``decode``."""
        counters = self.counters
        msg_id = packet[7] | packet[8] << 8 | packet[9] << 16
        msg_class = mavlink.mavlink_map.get(msg_id)
        if msg_class is None:
            counters.unknown_message += 1
            return None
        crc_end = _HEADER_LEN_V2 + payload_len
        crc = mavlink.x25crc(packet[1:crc_end])
        crc.accumulate(bytes([msg_class.crc_extra]))
        if crc.crc != packet[crc_end] | packet[crc_end + 1] << 8:
            counters.bad_crc += 1
            return None
        if self._key is not None and (self._signature_refused(packet, incompat_flags)
                                      or self._too_far_ahead(packet)):
            return None
        return self._decode_with_pymavlink(packet)

    def _keep_refused(self, reason: str, packet: bytes) -> None:
        if len(self.refused) >= MAX_REFUSED_KEPT:
            return
        try:
            msg = self._plain.decode(bytearray(packet))
        except Exception:  # undecodable: counted already, nothing to answer
            return
        self.refused.append((reason, msg))

    def take_refused(self) -> list[tuple[str, mavlink.MAVLink_message]]:
        """The packets refused by signing since the last call (see :attr:`refused`)."""
        refused, self.refused = self.refused, []
        return refused


# ---------------------------------------------------------------------------------------------
# Fast path: one message class's payload layout, taken from pymavlink's generated class
# ---------------------------------------------------------------------------------------------

_mcrf4xx = mavlink.mcrf4xx  # fastcrc's CRC-16/MCRF4XX, or None without fastcrc
_HEADER_V2 = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sys, comp, id
_CRC = struct.Struct("<H")
_SIGNATURE_HEAD = struct.Struct("<BQ")  # link id, timestamp (the first 7 bytes are sent)
_PAYLOAD_OFFSET_AS_PYMAVLINK = 6  # pymavlink's decode keeps msgbuf[6:-crc] as "_payload"


class _Layout:
    """How pymavlink packs and unpacks one message class, as plain functions.

    Built from the class's own generated description (``ordered_fieldnames``,
    ``array_lengths``, ``fieldtypes``, ``orders``, ``lengths``, ``unpacker``, ``crc_extra``)
    following pymavlink 2.4.50's generator: ``pack`` passes the fields in wire order with
    every non-char array expanded element by element; ``decode`` zero-pads the payload to the
    struct size, unpacks it and regroups the fields in declaration order (arrays as lists,
    char arrays as bytes without trailing NULs).
    """

    def __init__(self, msg_class: type) -> None:
        self.msg_class = msg_class
        self.crc_extra = bytes((msg_class.crc_extra,))
        self.unpacker = msg_class.unpacker
        # array_lengths follow ordered_fieldnames (wire order), fieldtypes follow fieldnames
        array_lengths = dict(zip(msg_class.ordered_fieldnames, msg_class.array_lengths,
                                 strict=True))
        types = dict(zip(msg_class.fieldnames, msg_class.fieldtypes, strict=True))
        # A char field whose text the class decodes keeps its raw bytes in ``_<name>_raw``
        # (PARAM_SET.param_id, ...); its ``pack`` sends those.
        reads = set(msg_class.pack.__code__.co_names)
        self._steps = tuple(
            (f"_{name}_raw" if f"_{name}_raw" in reads else name,
             array_lengths[name] if types[name] != "char" else 0)
            for name in msg_class.ordered_fieldnames
        )
        #: the attributes the generated ``pack`` reads are exactly these (else: pymavlink)
        self.matches_pymavlink = {name for name, _ in self._steps} == reads - {
            "_pack", "crc_extra", "unpacker", "pack"}
        if any(length for _, length in self._steps):
            self.pack_payload = self._pack_with_arrays
        else:
            fields = operator.attrgetter(*(name for name, _ in self._steps))
            pack = self.unpacker.pack
            if len(self._steps) == 1:
                self.pack_payload = lambda msg: pack(fields(msg))
            else:
                self.pack_payload = lambda msg: pack(*fields(msg))
        orders, lengths = msg_class.orders, msg_class.lengths
        self._no_arrays = sum(lengths) == len(lengths)
        self._reorder = operator.itemgetter(*orders) if len(orders) > 1 else None
        # (first struct item, item count) of each constructor argument, in declaration order
        self._groups = tuple((sum(lengths[:order]), lengths[order]) for order in orders)
        self._has_char = "char" in msg_class.fieldtypes
        self._plain_state = _plain_constructor_state(msg_class)

    def _pack_with_arrays(self, msg) -> bytes:
        args: list = []
        for name, length in self._steps:
            value = getattr(msg, name)
            if length:
                chunk = value[:length]
                if len(chunk) != length:  # pymavlink indexes value[0..length-1]
                    raise IndexError(f"{name} has {len(chunk)} elements, needs {length}")
                args += chunk
            else:
                args.append(value)
        return self.unpacker.pack(*args)

    def fields(self, payload: bytes) -> list:
        """The constructor arguments of a payload (shorter payloads zero-padded)."""
        size = self.unpacker.size
        if len(payload) < size:
            payload = payload + bytes(size - len(payload))
        elif len(payload) > size:
            payload = payload[:size]
        items = self.unpacker.unpack(payload)
        if self._no_arrays:
            values = list(self._reorder(items)) if self._reorder is not None else list(items)
        else:
            values = []
            for start, count in self._groups:
                first = items[start]
                if count == 1 or isinstance(first, bytes):
                    values.append(first)
                else:
                    values.append(list(items[start : start + count]))
        if self._has_char:
            for i, value in enumerate(values):
                if isinstance(value, bytes):
                    values[i] = value.rstrip(b"\x00")
        return values

    def decode(self, packet: bytes, payload_len: int, incompat_flags: int,
               crc: int) -> mavlink.MAVLink_message:
        """The message object pymavlink's ``MAVLink.decode`` makes of a framed, CRC-checked
        packet on a link without a key."""
        signature_len = _SIGNATURE_BLOCK_LEN if incompat_flags & _IFLAG_SIGNED else 0
        values = self.fields(packet[_HEADER_LEN_V2 : _HEADER_LEN_V2 + payload_len])
        if self._plain_state is None:
            msg = self.msg_class(*values)
        else:  # what the generated constructor would do, without its two throw-away objects
            msg = object.__new__(self.msg_class)
            state = msg.__dict__
            state.update(self._plain_state)
            state.update(zip(self.msg_class.fieldnames, values))  # noqa: B905 (checked)
        msgbuf = bytearray(packet)
        msg._signed = False
        msg._msgbuf = msgbuf
        msg._payload = msgbuf[_PAYLOAD_OFFSET_AS_PYMAVLINK : -(_CRC_LEN + signature_len)]
        msg._crc = crc
        msg._header = mavlink.MAVLink_header(
            packet[7] | packet[8] << 8 | packet[9] << 16, incompat_flags, packet[3],
            payload_len, packet[4], packet[5], packet[6])
        return msg


def _plain_constructor_state(msg_class: type) -> dict | None:
    """The attributes pymavlink's generated constructor sets besides the fields (in its
    order, with its values), when that constructor does nothing but store its arguments
    under the field names after ``MAVLink_message.__init__``; else None (then the decoder
    calls the constructor). Checked on a probe instance built with marker arguments."""
    markers = [object() for _ in msg_class.fieldnames]
    try:
        probe = msg_class(*markers)
    except Exception:  # a constructor that works on its arguments (PARAM_SET's text, ...)
        return None
    state = vars(probe)
    names = list(state)
    fields = list(msg_class.fieldnames)
    if names[len(names) - len(fields):] != fields or any(
            state[name] is not marker for name, marker in zip(fields, markers, strict=True)):
        return None
    plain = {name: state[name] for name in names[: len(names) - len(fields)]}
    replaced = {"_header", "_msgbuf", "_payload", "_crc", "_signed"}  # set by the decoder
    for name, value in plain.items():
        if name in fields or not (
                name in replaced or value is None or type(value) in (bool, int, str)
                or value is msg_class.fieldnames):  # shared, as the constructor shares them
            return None
    return plain


_LAYOUTS: dict[type, _Layout | None] = {}


def _layout(msg_class: type) -> _Layout | None:
    """The fast-path layout of a dialect message class; None (use pymavlink) for any other
    class, or when pymavlink has no ``fastcrc``."""
    layout = _LAYOUTS.get(msg_class, False)
    if layout is False:
        known = (_mcrf4xx is not None
                 and mavlink.mavlink_map.get(getattr(msg_class, "id", None)) is msg_class)
        layout = _Layout(msg_class) if known else None
        if layout is not None and not layout.matches_pymavlink:
            layout = None
        _LAYOUTS[msg_class] = layout
    return layout


class _Outbox:
    """The 'file' pymavlink writes packed bytes to; :meth:`MavCodec.pack` takes them out."""

    def __init__(self) -> None:
        self._chunks: list[bytes] = []

    def write(self, data: bytes) -> None:
        self._chunks.append(bytes(data))

    def take(self) -> bytes:
        data = b"".join(self._chunks)
        self._chunks.clear()
        return data


Address = tuple[str, int]


class MavEndpoint:
    """A MAVLink 2 endpoint over one UDP socket.

    ``bind`` is the local (host, port); port 0 lets the OS choose (see :attr:`port`).
    ``remote`` is the peer address. With ``learn_remote`` the peer is learned from datagrams:
    the source of the latest datagram that held at least one accepted message (so damaged,
    unsigned or forged packets cannot redirect the link, and a restarted peer is followed).
    ``learn_remote`` defaults to ``remote is None``: a given remote is fixed, unless
    ``learn_remote=True`` makes it only the first guess. With ``follow_peer=False`` the first
    peer heard is kept for good (the unsigned HIL link: a stray packet from another sender
    must not redirect the lockstep frames). With ``peer_message`` (a message type, e.g.
    ``"HEARTBEAT"``) only a datagram holding such a message teaches the peer. Until a peer is
    known, :meth:`send` drops and counts (``unsent_no_peer``).

    ``peer_only`` (the HIL link): once a peer is known (given or learned), datagrams from any
    other address are ignored: their accepted packets are counted in ``foreign`` and not
    returned. ``rejoin_after_s`` (with ``follow_peer=False``): a ``peer_message`` datagram
    from a new address replaces the peer when the peer has sent nothing accepted for at
    least that long (a restarted flight computer rejoins; a stray sender cannot take a live
    link over). :attr:`peer_silent_s` says how long the peer has been silent.

    ``key`` (32 bytes, see :func:`load_key`) makes the link signed (outgoing signed with
    ``link_id``; incoming must be signed, fresh and made with the same key).
    """

    def __init__(
        self,
        identity: wire.Identity,
        bind: Address = (wire.DEFAULT_HOST, 0),
        remote: Address | None = None,
        key: bytes | None = None,
        link_id: int = 0,
        learn_remote: bool | None = None,
        follow_peer: bool = True,
        peer_message: str | None = None,
        peer_only: bool = False,
        rejoin_after_s: float | None = None,
        sequences: SequenceRegistry | None = None,
        name: str = "link",
    ):
        # sequences: the process's registry (SEQUENCES) unless the link numbers on its own
        # (a GCS link of the flight computer, onboard/process.py)
        self._codec = MavCodec(identity, key=key, link_id=link_id, sequences=sequences)
        if remote is not None and peer_only:
            remote = _numeric_address(remote)  # compared with recvfrom's addresses
        self._remote: Address | None = tuple(remote) if remote is not None else None
        self._peer_only = peer_only
        self._rejoin_after_s = rejoin_after_s
        self._peer_heard_at: float | None = None  # time.monotonic() of the peer's last packet
        self._remote_fixed = not (remote is None if learn_remote is None else learn_remote)
        self._follow_peer = follow_peer
        self._peer_message = peer_message
        self._peer_heard = False
        self._sock, self._selector = open_udp_socket(name, bind)
        self._closed = False
        self._refused: list[tuple[str, mavlink.MAVLink_message, Address]] = []
        #: The bytes of the last datagram :meth:`send_many` packed (the plant retransmits a
        #: lockstep frame with them, unchanged, through :meth:`send_raw`).
        self.last_datagram: bytes | None = None

    # -- properties ---------------------------------------------------------------------------

    @property
    def local_address(self) -> Address:
        """The bound (host, port)."""
        return self._sock.getsockname()[:2]

    @property
    def port(self) -> int:
        """The bound port (the OS's choice when bound to port 0)."""
        return self.local_address[1]

    @property
    def remote(self) -> Address | None:
        """Where :meth:`send` sends: fixed, learned, or None (not known yet)."""
        return self._remote

    @property
    def counters(self) -> LinkCounters:
        return self._codec.counters

    @property
    def peer_silent_s(self) -> float | None:
        """Wall-clock seconds since the peer's last accepted packet; None if never heard."""
        if self._peer_heard_at is None:
            return None
        return time.monotonic() - self._peer_heard_at

    @property
    def codec(self) -> MavCodec:
        return self._codec

    @property
    def mav(self) -> mavlink.MAVLink:
        """The endpoint's one pymavlink object."""
        return self._codec.mav

    @property
    def signed(self) -> bool:
        return self._codec.signed

    # -- sending ------------------------------------------------------------------------------

    def send(self, msg: mavlink.MAVLink_message, component_id: int | None = None) -> bool:
        """Send one message in one datagram. True if handed to the OS, False if dropped
        (no peer yet, socket error; counted). ``component_id`` overrides our component (the
        plant's truth stream uses :data:`hil.wire.PLANT_TRUTH`)."""
        return self.send_many([msg], component_id=component_id)

    def send_many(
        self, messages: Iterable[mavlink.MAVLink_message], component_id: int | None = None
    ) -> bool:
        """Send several messages as one datagram, in order (a lockstep frame is one datagram).

        Raises :class:`hil.wire.WireError` only if a message cannot be packed (a bug of the
        caller); network problems are counted and return False.
        """
        messages = list(messages)
        if not messages:
            return True
        if self._remote is None:
            self.counters.unsent_no_peer += len(messages)
            return False
        datagram = b"".join(self._codec.pack(msg, component_id) for msg in messages)
        self.last_datagram = datagram
        try:
            self._sock.sendto(datagram, self._remote)
        except OSError:
            self.counters.send_errors += len(messages)
            return False
        self.counters.sent += len(messages)
        return True

    # -- receiving ----------------------------------------------------------------------------

    def poll(self, timeout_s: float = 0.0, max_datagrams: int = 10_000) -> list:
        """Messages from every datagram that has arrived, in arrival order. Never raises.

        Waits up to ``timeout_s`` (wall clock) for the first datagram, then takes what is
        already queued (at most ``max_datagrams``) without waiting further. May return an
        empty list before the timeout when only refused packets arrived.
        """
        messages: list = []
        if self._closed:
            return messages
        try:
            ready = self._selector.select(max(0.0, float(timeout_s)))
        except (OSError, ValueError):
            self.counters.receive_errors += 1
            return messages
        if not ready:
            return messages
        for _ in range(max_datagrams):
            try:
                datagram, address = self._sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.counters.receive_errors += 1
                continue
            accepted = self._codec.unpack(datagram)
            for reason, msg in self._codec.take_refused():
                if len(self._refused) < MAX_REFUSED_KEPT:
                    self._refused.append((reason, msg, address[:2]))
            if not accepted:
                continue
            address = address[:2]
            teaches = self._peer_message is None or any(
                m.get_type() == self._peer_message for m in accepted)
            if self._peer_only and self._remote is not None and address != self._remote \
                    and not (teaches and self._may_switch()):
                self.counters.foreign += len(accepted)
                self.counters.received -= len(accepted)  # each packet in one counter
                continue
            if teaches:
                self._learn(address)
            if address == self._remote:
                self._peer_heard_at = time.monotonic()
            messages.extend(accepted)
        return messages

    def _may_switch(self) -> bool:
        """May a ``peer_message`` from a new address replace the peer now?"""
        if self._remote_fixed:
            return False
        if not self._peer_heard or self._follow_peer:
            return True
        silent = self.peer_silent_s
        return (self._rejoin_after_s is not None
                and (silent is None or silent >= self._rejoin_after_s))

    def take_refused(self) -> list[tuple[str, mavlink.MAVLink_message, Address]]:
        """Packets refused by signing since the last call: (reason, message decoded without
        the key, sender address). Counted already; returned so the receiver can answer them
        (the plant DENIES a refused fault command). Never used as accepted input."""
        refused, self._refused = self._refused, []
        return refused

    def send_raw(self, data: bytes) -> bool:
        """Send already-packed bytes to the peer unchanged (forwarding received packets with
        their original ids, sequence numbers and signatures). Counted like :meth:`send`."""
        if self._remote is None:
            self.counters.unsent_no_peer += 1
            return False
        try:
            self._sock.sendto(bytes(data), self._remote)
        except OSError:
            self.counters.send_errors += 1
            return False
        self.counters.sent += 1
        return True

    def send_to(self, msg: mavlink.MAVLink_message, address: Address,
                component_id: int | None = None) -> bool:
        """Send one message to ``address`` (not the peer): the answer to a refused packet."""
        datagram = self._codec.pack(msg, component_id)
        try:
            self._sock.sendto(datagram, tuple(address))
        except OSError:
            self.counters.send_errors += 1
            return False
        self.counters.sent += 1
        return True

    def _learn(self, address: Address) -> None:
        if self._remote_fixed or self._remote == address:
            self._peer_heard = True
            return
        if self._peer_heard and not self._follow_peer and not self._may_switch():
            return
        self._peer_heard = True
        if self._remote is not None:
            self.counters.peer_changes += 1
        self._remote = address

    # -- lifetime -----------------------------------------------------------------------------

    def close(self) -> None:
        """Close the socket (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._selector.close()
        finally:
            self._sock.close()

    def __enter__(self) -> MavEndpoint:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


class BindError(OSError):
    """A link's socket could not be bound; its message names the link and the address
    (``the HIL link cannot bind 127.0.0.1:14560: address already in use``)."""

    def __str__(self) -> str:
        return str(self.strerror)


def open_udp_socket(link: str, bind: Address) -> tuple[socket.socket, selectors.BaseSelector]:
    """A non-blocking UDP socket bound to ``bind`` (a 1 MiB receive buffer where the OS
    allows it) and a selector reading it; :class:`BindError` naming ``link`` if it cannot
    bind. Every endpoint of this project opens its socket here."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        try:
            sock.bind(tuple(bind))
        except OSError as exc:
            raise bind_error(link, bind, exc) from None
        sock.setblocking(False)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RECEIVE_BUFFER_BYTES)
        except OSError:
            pass  # a smaller buffer still works
        selector = selectors.DefaultSelector()
        selector.register(sock, selectors.EVENT_READ)
    except BaseException:
        sock.close()
        raise
    return sock, selector


def bind_error(link: str, address: Address, exc: OSError) -> BindError:
    """The :class:`BindError` of ``link`` (``"HIL link"``, ``"command link"``…) that failed to
    bind ``address`` with ``exc``."""
    reason = exc.strerror or str(exc)
    reason = reason[:1].lower() + reason[1:]
    host, port = tuple(address)[:2]
    return BindError(exc.errno, f"the {link} cannot bind {host}:{port}: {reason}")


def _numeric_address(address: Address) -> Address:
    """(host, port) with the host as the IPv4 address ``recvfrom`` reports
    (``localhost`` → ``127.0.0.1``); unchanged when it cannot be resolved."""
    host, port = address
    try:
        return (socket.gethostbyname(host), int(port))
    except OSError:
        return (host, int(port))


def parse_address(text: str) -> Address:
    """``HOST:PORT`` (``:PORT`` means the default host) → (host, port), for argparse ``type=``.

    Raises ``argparse.ArgumentTypeError`` with a clear message for a malformed address or a
    port outside 0..65535 (0: let the OS choose)."""
    import argparse

    host, _, port = str(text).rpartition(":")
    try:
        number = int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"address must be HOST:PORT, got {text!r}") from None
    if not 0 <= number <= 65535:
        raise argparse.ArgumentTypeError(f"port must be 0..65535, got {number}")
    return (host or wire.DEFAULT_HOST, number)


# ---------------------------------------------------------------------------------------------
# Key files
# ---------------------------------------------------------------------------------------------


def create_key_file(path: str | os.PathLike, key: bytes | None = None,
                    overwrite: bool = False) -> bytes:
    """Write a signing key file readable by its owner only (mode 0600) and return the key.

    The file holds the 32-byte key as 64 hexadecimal characters and a newline. ``key`` None
    draws a new random key (``secrets``). An existing file is refused unless ``overwrite``.
    """
    key = secrets.token_bytes(SIGNING_KEY_LEN) if key is None else _checked_key(key)
    flags = os.O_WRONLY | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0)
    flags |= os.O_TRUNC if overwrite else os.O_EXCL
    fd = os.open(path, flags, 0o600)
    try:
        os.fchmod(fd, 0o600)  # also when overwriting a file that had a wider mode
        data = (key.hex() + "\n").encode("ascii")
        while data:
            data = data[os.write(fd, data):]
    finally:
        os.close(fd)
    return key


def load_key(path: str | os.PathLike) -> bytes:
    """Read a key file written by :func:`create_key_file`.

    Refuses (PermissionError) a file that group or others may access, and (ValueError) one
    that does not hold exactly 32 bytes in hexadecimal.
    """
    mode = stat.S_IMODE(os.stat(path).st_mode)
    if mode & 0o077:
        raise PermissionError(
            f"signing key file {path} has mode {mode:#o}; it must be accessible by its owner "
            "only (chmod 600)"
        )
    text = Path(path).read_text(encoding="ascii").strip()
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise ValueError(f"signing key file {path} does not hold hexadecimal text") from None
    if len(key) != SIGNING_KEY_LEN:
        raise ValueError(
            f"signing key file {path} holds {len(key)} bytes; a key has {SIGNING_KEY_LEN}"
        )
    return key


def passphrase_key(passphrase: str) -> bytes:
    """The 32-byte signing key of a passphrase: SHA-256 of its bytes, as MAVProxy derives it
    (``signing setup|key PASSPHRASE``: ``MAVProxy/modules/mavproxy_signing.py``
    ``passphrase_to_key``, SHA-256 of the ASCII passphrase, checked in MAVProxy 1.8.75) and
    QGroundControl (SHA-256 of its UTF-8 bytes). An ASCII passphrase gives the same key in
    all three; MAVProxy cannot take a non-ASCII one. Raises ValueError on an empty one."""
    if not passphrase:
        raise ValueError("the passphrase is empty")
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def load_passphrase(path: str | os.PathLike) -> str:
    """A passphrase file's first line, without its line end (spaces inside are kept). Like a
    key file it must be accessible by its owner only (PermissionError otherwise); an empty
    passphrase is refused (ValueError)."""
    mode = stat.S_IMODE(os.stat(path).st_mode)
    if mode & 0o077:
        raise PermissionError(
            f"passphrase file {path} has mode {mode:#o}; it must be accessible by its owner "
            "only (chmod 600)"
        )
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    if not lines or not lines[0]:
        raise ValueError(f"passphrase file {path} holds no passphrase on its first line")
    return lines[0]
