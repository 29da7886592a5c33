"""The ground station's telemetry log (``.tlog``): writer and reader. No sockets.

Why our own writer (DESIGN §3): pymavlink's ``setup_logfile()`` writes an empty file on UDP
links. The format is the one every MAVLink tool reads (QGroundControl, Mission Planner,
MAVProxy, pymavlink's ``mavlogdump.py``), docs/protocol.md §11. The file is a plain sequence
of records, nothing before the first and nothing between them::

    uint64, big-endian   wall-clock time the packet was read or sent, µs since the Unix epoch
    bytes                one MAVLink packet exactly as on the wire (MAVLink 2: header,
                         payload, CRC and, when signed, the 13-byte signature block)

One record per packet, in both directions (a datagram of several packets gives several
records). A packet's own ``time_usec`` fields carry simulation time; the record's timestamp
is the wall clock.

Durability: by default every record is handed to the operating system with one ``write`` as
soon as it is logged (the file is unbuffered), so a killed process loses at most the record
it was writing. With ``flush_interval_s`` (what ``hfv ground listen`` uses: one ``write`` per
record was a syscall per packet, 5–6 a frame) records are gathered in memory and handed to
the OS together, whole records only, at least every ``flush_interval_s`` seconds of wall
clock (checked on each record and by :meth:`TelemetryLog.flush_if_due`), when 64 KiB are
waiting, and at :meth:`TelemetryLog.close`. A process killed then (SIGKILL) loses at most the
last ``flush_interval_s`` of records; the file still ends on a record boundary, or, if the
kill fell inside a ``write``, with a cut record, and every record before is intact.
:func:`read_tlog` ignores such a cut final record; :class:`TelemetryLog` opened on an existing
file appends after its last complete record (cutting a partial one off) and refuses a file
that is not a tlog.
"""

from __future__ import annotations

import os
import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from hil import wire
from hil.wire import mavlink

#: Length of the timestamp that starts every record.
TIMESTAMP_LEN = 8
_TIMESTAMP = struct.Struct(">Q")
_V2_HEADER_LEN = mavlink.HEADER_LEN_V2  # magic included (10)
_V1_HEADER_LEN = mavlink.HEADER_LEN_V1  # magic included (6)
_CRC_LEN = 2
_SIGNATURE_BLOCK_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
_IFLAG_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
_UINT64_LIMIT = 2**64


class TlogError(ValueError):
    """A file, or a record, that is not a valid tlog."""


def wall_clock_us() -> int:
    """Now, in µs since the Unix epoch (the timestamp of a tlog record)."""
    return time.time_ns() // 1000


def packet_length(data: bytes | bytearray, offset: int = 0) -> int | None:
    """Total length of the MAVLink packet that starts at ``data[offset]``.

    None when ``data`` ends before the packet's header does (a cut packet). Raises
    :class:`TlogError` when the bytes there do not start a MAVLink 1 or 2 packet.
    """
    if offset >= len(data):
        return None
    magic = data[offset]
    if magic == mavlink.PROTOCOL_MARKER_V2:
        if len(data) - offset < 3:
            return None
        flags = data[offset + 2]
        if flags & ~_IFLAG_SIGNED:
            raise TlogError(f"unknown MAVLink 2 incompat flags {flags:#04x}")
        signature = _SIGNATURE_BLOCK_LEN if flags & _IFLAG_SIGNED else 0
        return _V2_HEADER_LEN + data[offset + 1] + _CRC_LEN + signature
    if magic == mavlink.PROTOCOL_MARKER_V1:
        if len(data) - offset < 2:
            return None
        return _V1_HEADER_LEN + data[offset + 1] + _CRC_LEN
    raise TlogError(f"byte {magic:#04x} does not start a MAVLink packet")


def _packet_bytes(packet) -> bytes:
    """The raw bytes of a message (``get_msgbuf()``) or of one packet given as bytes."""
    if isinstance(packet, bytes | bytearray | memoryview):
        raw = bytes(packet)
    else:
        buffer = packet.get_msgbuf() if hasattr(packet, "get_msgbuf") else None
        if not buffer:
            raise TlogError(f"{packet!r} has no packed bytes: log a message after it was "
                            "packed (sent) or decoded (received)")
        raw = bytes(buffer)
    length = packet_length(raw)
    if length is None or length != len(raw):
        raise TlogError(f"a record holds exactly one MAVLink packet; got {len(raw)} bytes "
                        f"for a packet of {length} bytes")
    return raw


def encode_record(packet, timestamp_us: int) -> bytes:
    """One tlog record: 8-byte big-endian ``timestamp_us``, then the packet's raw bytes.

    ``packet`` is a pymavlink message that has been packed or decoded (its ``get_msgbuf()``
    is what went over the wire) or the bytes of exactly one packet.
    """
    if isinstance(timestamp_us, bool) or not isinstance(timestamp_us, int):
        raise TypeError(f"timestamp_us must be an integer number of µs, got {timestamp_us!r}")
    if not 0 <= timestamp_us < _UINT64_LIMIT:
        raise TlogError(f"timestamp {timestamp_us} µs does not fit uint64")
    return _TIMESTAMP.pack(timestamp_us) + _packet_bytes(packet)


# --------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class TlogScan:
    """What a tlog holds: its complete records and how it ends.

    ``records``: (timestamp µs, message) pairs in file order. ``valid_bytes``: length of the
    prefix made of complete records. ``tail``: ``"none"`` (the file ends on a record
    boundary), ``"cut"`` (a final record was cut short: a killed writer).
    """

    records: list[tuple[int, mavlink.MAVLink_message]]
    valid_bytes: int
    tail: str


def _decoder() -> mavlink.MAVLink:
    # No key: pymavlink then neither checks nor refuses signatures, so signed packets read.
    return wire.new_mavlink(wire.GROUND)


def scan_tlog_bytes(data: bytes, source: str = "<bytes>") -> TlogScan:
    """Parse tlog bytes; raises :class:`TlogError` (naming the offset) on a bad record.

    A record cut short at the end of the data is reported in ``tail``, not raised: it is
    what a writer killed in the middle of a record leaves.
    """
    decoder = _decoder()
    records: list[tuple[int, mavlink.MAVLink_message]] = []
    offset = 0
    size = len(data)
    while offset < size:
        if size - offset < TIMESTAMP_LEN:
            return TlogScan(records, offset, "cut")
        (timestamp_us,) = _TIMESTAMP.unpack_from(data, offset)
        start = offset + TIMESTAMP_LEN
        try:
            length = packet_length(data, start)
        except TlogError as exc:
            raise TlogError(f"{source}: record at byte {offset}: {exc}") from None
        if length is None or start + length > size:
            return TlogScan(records, offset, "cut")
        packet = bytearray(data[start : start + length])
        try:
            msg = decoder.decode(packet)
        except Exception as exc:  # MAVError: bad CRC, unknown id, bad payload
            raise TlogError(f"{source}: record at byte {offset}: {exc}") from None
        msg._timestamp = timestamp_us * 1e-6  # as pymavlink's own tlog reader sets it
        records.append((timestamp_us, msg))
        offset = start + length
    return TlogScan(records, offset, "none")


def scan_tlog(path: str | os.PathLike) -> TlogScan:
    """:func:`scan_tlog_bytes` of the file at ``path``."""
    return scan_tlog_bytes(Path(path).read_bytes(), source=str(path))


def read_tlog(path: str | os.PathLike) -> list[tuple[int, mavlink.MAVLink_message]]:
    """Every record of a tlog as (timestamp in µs since the Unix epoch, message).

    Messages are decoded by pymavlink's MAVLink 2 ``common`` parser; signed packets are read
    (their signature is not checked: the reader has no key), and ``msg.get_msgbuf()`` gives
    back the exact bytes of the record. ``msg._timestamp`` is the timestamp in seconds, as
    ``mavutil`` sets it. A final record cut short (a killed writer) is left out; any other
    damage raises :class:`TlogError`.
    """
    return scan_tlog(path).records


def iter_messages(path: str | os.PathLike, types: set[str] | None = None
                  ) -> Iterator[tuple[int, mavlink.MAVLink_message]]:
    """The records of :func:`read_tlog` whose message type is in ``types`` (all if None)."""
    for timestamp_us, msg in read_tlog(path):
        if types is None or msg.get_type() in types:
            yield timestamp_us, msg


# --------------------------------------------------------------------------- who sends what

#: The sources, (system id, component id), of docs/protocol.md §2.
PLANT_SOURCE = (wire.PLANT.system_id, wire.PLANT.component_id)  # HIL side, forwarded
COMMAND_SOURCE = (wire.PLANT_COMMAND.system_id, wire.PLANT_COMMAND.component_id)
TRUTH_SOURCE = (wire.PLANT_TRUTH.system_id, wire.PLANT_TRUTH.component_id)
ONBOARD_SOURCE = (wire.ONBOARD.system_id, wire.ONBOARD.component_id)
GROUND_SOURCE = (wire.GROUND.system_id, wire.GROUND.component_id)

#: The plant's packets on the HIL link (§3, §4, §8): what the flight computer forwards to
#: the ground under the plant's HIL ids, and all the ground takes from (1, 25) on telemetry.
PLANT_HIL_TYPES = frozenset({"ODOMETRY", "ACTUATOR_OUTPUT_STATUS", "HIL_SENSOR", "HEARTBEAT",
                             "NAMED_VALUE_INT", "STATUSTEXT"})

#: Which source sends each message a reader of this project uses (docs/protocol.md §11):
#: a record of one of these types from any other source is refused by the readers.
READ_SOURCES = {
    "truth": TRUTH_SOURCE,  # DEBUG_FLOAT_ARRAY "truth", command link only
    "onboard": ONBOARD_SOURCE,  # DEBUG_FLOAT_ARRAY "onboard"
    "HIL_SENSOR": PLANT_SOURCE,
    "ODOMETRY": PLANT_SOURCE,
    "ACTUATOR_OUTPUT_STATUS": PLANT_SOURCE,
    "HIL_ACTUATOR_CONTROLS": ONBOARD_SOURCE,
    "COMMAND_ACK": COMMAND_SOURCE,  # the plant's command-link side (1, 27)
    "NAMED_VALUE_FLOAT": ONBOARD_SOURCE,
}

#: The latest simulation time a reader takes (µs, about 11.6 days): a ``time_usec`` beyond it
#: is out of range (a flight lasts minutes; a uint64 stamp can say 584 000 years).
MAX_SIM_TIME_US = 10**12


#: The largest magnitude a reader takes in a float field of a record, in wire units (m, m/s,
#: hPa, rad, dimensionless coefficients, bit masks < 2²⁴): far outside any flight, small
#: enough that squares and sums stay finite.
VALUE_LIMIT = 1e9
#: Float fields that may be NaN (docs/protocol.md §4, §7): ODOMETRY's unknown covariances;
#: in the "onboard" array the twin's 1σ before its first solve (26…37) and the solve time
#: when not measured (40). Any other NaN, an infinity or a value beyond VALUE_LIMIT is out
#: of range (a diverged plant's truth included: the readers count it and go on).
MAY_BE_NAN = {
    ("ODOMETRY", "pose_covariance"): None,  # None: every element
    ("ODOMETRY", "velocity_covariance"): None,
    ("onboard", "data"): frozenset({*range(26, 38), 40}),
}


def values_out_of_range(msg) -> bool:
    """True when a float field of ``msg`` is NaN (where :data:`MAY_BE_NAN` does not allow
    it), infinite or beyond :data:`VALUE_LIMIT`."""
    kind = read_kind(msg)
    for name in msg.get_fieldnames():
        value = getattr(msg, name, None)
        values = value if isinstance(value, list) else (value,)
        allowed = MAY_BE_NAN.get((kind, name), frozenset())
        for i, v in enumerate(values):
            if not isinstance(v, float):
                continue
            if v != v:  # NaN
                if allowed is not None and i not in allowed:
                    return True
            elif not -VALUE_LIMIT <= v <= VALUE_LIMIT:
                return True
    return False


def source_of(msg) -> tuple[int, int]:
    """(system id, component id) in the header of ``msg``."""
    return msg.get_srcSystem(), msg.get_srcComponent()


def read_kind(msg) -> str:
    """The key of :data:`READ_SOURCES` for ``msg`` (its type, or the name of a
    DEBUG_FLOAT_ARRAY)."""
    kind = msg.get_type()
    if kind == "DEBUG_FLOAT_ARRAY":
        name = msg.name
        return name if isinstance(name, str) else name.decode("ascii", "replace")
    return kind


def signing_link_id(msg) -> int | None:
    """The link id of a signed packet's signature block; None for an unsigned packet."""
    raw = msg.get_msgbuf()
    if raw is None or len(raw) < 3 or not raw[2] & _IFLAG_SIGNED:
        return None
    return raw[-_SIGNATURE_BLOCK_LEN]


def refusal_of(msg, check_source: bool = True) -> str | None:
    """Why a reader must not use ``msg``, or None when it comes from its expected source.

    ``"unexpected_source"``: a type of :data:`READ_SOURCES` from another source, or a signed
    truth record whose signature is not of the command link; ``"out_of_range"``: a
    ``time_usec`` beyond :data:`MAX_SIM_TIME_US`, or a float field out of range
    (:func:`values_out_of_range`). ``check_source`` False: the caller has checked the
    source itself (``hfv analyze`` reads another tool's log from that tool's ids)."""
    expected = READ_SOURCES.get(read_kind(msg)) if check_source else None
    if expected is not None and source_of(msg) != expected:
        return "unexpected_source"
    if read_kind(msg) == wire.TRUTH_NAME:
        link_id = signing_link_id(msg)
        if link_id is not None and link_id != wire.COMMAND_LINK_ID:
            return "unexpected_source"
    t_us = getattr(msg, "time_usec", 0)
    if not 0 <= t_us <= MAX_SIM_TIME_US or values_out_of_range(msg):
        return "out_of_range"
    return None


def forensic_path(path: str | os.PathLike) -> Path:
    """Where a writer of ``path`` keeps the packets it refused: ``NAME.refused.tlog`` beside
    ``NAME.tlog`` (docs/protocol.md §11). Never read by this project's readers."""
    path = Path(path)
    stem = path.name[: -len(".tlog")] if path.name.endswith(".tlog") else path.name
    return path.with_name(f"{stem}.refused.tlog")


# --------------------------------------------------------------------------- writing


#: A buffered log hands its records to the OS once this many bytes are waiting.
FLUSH_BYTES = 64 * 1024


class TelemetryLog:
    """Append-only tlog writer.

    ``TelemetryLog(path)`` opens (creating the file, or appending to an existing tlog after
    its last complete record); use it as a context manager or call :meth:`close`.
    An existing file that is not a tlog raises :class:`TlogError` and is left untouched,
    unless ``replace_non_tlog``: then it is emptied first. A non-empty file without one
    complete record is not a tlog (what a writer killed in its very first record leaves is
    lost with it: a few bytes).
    Every record reaches the OS as soon as it is written, unless ``flush_interval_s`` is
    given: then records wait in memory at most that long (wall clock; see the module's
    note on durability).
    """

    def __init__(self, path: str | os.PathLike, flush_interval_s: float | None = None,
                 replace_non_tlog: bool = False):
        if flush_interval_s is not None and not flush_interval_s >= 0:
            raise ValueError(f"flush_interval_s must be >= 0, got {flush_interval_s}")
        self.path = Path(path)
        self.records = 0  # records written by this object
        self.bytes_written = 0
        self.flush_interval_s = flush_interval_s
        self._pending = bytearray()  # whole records not yet handed to the OS
        self._flushed_s = time.monotonic()
        self._fh = None
        self._replace_non_tlog = replace_non_tlog
        self.open()

    def open(self) -> None:
        """Open for appending (idempotent). A cut final record left by a killed writer is
        cut off first, so that the new records stay aligned."""
        if self._fh is not None:
            return
        fh = open(self.path, "a+b", buffering=0)  # closed in close()
        try:
            fh.seek(0)
            existing = fh.read()
            if existing:
                try:
                    scan = scan_tlog_bytes(existing, source=str(self.path))
                    if not scan.records:
                        raise TlogError(f"{self.path}: {len(existing)} bytes without one "
                                        "complete record")
                except TlogError:
                    if not self._replace_non_tlog:
                        raise
                    scan = TlogScan([], 0, "cut")
                if scan.tail == "cut":
                    fh.truncate(scan.valid_bytes)
            fh.seek(0, os.SEEK_END)
        except BaseException:
            fh.close()
            raise
        self._fh = fh

    @property
    def closed(self) -> bool:
        return self._fh is None

    def write(self, packet, timestamp_us: int | None = None) -> None:
        """Log one packet (a packed or decoded message, or one packet's bytes).

        ``timestamp_us``: µs since the Unix epoch; None means now (:func:`wall_clock_us`).
        """
        if self._fh is None:
            raise ValueError(f"tlog {self.path} is closed")
        record = encode_record(packet, wall_clock_us() if timestamp_us is None else timestamp_us)
        self.records += 1
        self.bytes_written += len(record)
        if self.flush_interval_s is None:
            self._write_out(record)
            return
        self._pending += record
        if len(self._pending) >= FLUSH_BYTES:
            self.flush()
        else:
            self.flush_if_due()

    def _write_out(self, data) -> None:
        view = memoryview(data)
        while view:  # an unbuffered write may be partial
            written = self._fh.write(view)
            view = view[written:]

    def flush(self) -> None:
        """Hand every waiting record to the OS now (one ``write``)."""
        self._flushed_s = time.monotonic()
        if self._pending and self._fh is not None:
            data, self._pending = self._pending, bytearray()
            self._write_out(data)

    def flush_if_due(self, now_s: float | None = None) -> None:
        """:meth:`flush` if ``flush_interval_s`` has passed since the last one (``now_s``:
        ``time.monotonic()``, read here when None). The writer's loop calls it every turn,
        so a quiet link still reaches the disk in time."""
        if self._pending:
            now_s = time.monotonic() if now_s is None else now_s
            if now_s - self._flushed_s >= self.flush_interval_s:
                self.flush()

    def write_many(self, packets, timestamp_us: int | None = None) -> None:
        """Log several packets with one timestamp (one datagram's packets)."""
        stamp = wall_clock_us() if timestamp_us is None else timestamp_us
        for packet in packets:
            self.write(packet, stamp)

    def close(self) -> None:
        """Close the file (idempotent)."""
        if self._fh is not None:
            try:
                self.flush()
            finally:
                fh, self._fh = self._fh, None
                fh.close()

    def __enter__(self) -> TelemetryLog:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()
