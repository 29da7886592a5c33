"""The UDP edge (hil.link): delivery, counted rejection of damaged and forged input, signing,
replay rejection, key files. Socket tests use real 127.0.0.1 sockets on OS-chosen ports.
"""

from __future__ import annotations

import math
import os
import random
import socket
import stat
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil import link, wire
from hil.wire import mavlink

KEY = bytes(range(32))
OTHER_KEY = bytes(range(100, 132))


def poll_for(endpoint: link.MavEndpoint, count: int = 1, timeout_s: float = 2.0) -> list:
    """Poll until ``count`` messages arrived or the timeout passed."""
    messages: list = []
    deadline = time.monotonic() + timeout_s
    while len(messages) < count and time.monotonic() < deadline:
        messages += endpoint.poll(min(0.05, max(0.0, deadline - time.monotonic())))
    return messages


def settle(endpoint: link.MavEndpoint, datagrams: int, timeout_s: float = 2.0) -> list:
    """Poll until ``datagrams`` datagrams were seen (accepted or not)."""
    messages: list = []
    deadline = time.monotonic() + timeout_s
    while endpoint.counters.datagrams < datagrams and time.monotonic() < deadline:
        messages += endpoint.poll(0.05)
    return messages


@pytest.fixture
def raw_socket():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    yield sock
    sock.close()


def heartbeat_bytes(identity=wire.GROUND, key=None, link_id=0) -> bytes:
    return link.MavCodec(identity, key=key, link_id=link_id).pack(wire.encode_heartbeat(identity))


# ---------------------------------------------------------------------------------------------
# codec, no socket
# ---------------------------------------------------------------------------------------------


@settings(max_examples=500)
@given(st.binary(max_size=600))
def test_unpack_never_raises_on_arbitrary_bytes(data):
    codec = link.MavCodec(wire.PLANT)
    messages = codec.unpack(data)
    assert codec.counters.datagrams == 1
    assert codec.counters.received == len(messages)


@settings(max_examples=500)
@given(st.data())
def test_unpack_never_raises_on_damaged_packets(data):
    good = heartbeat_bytes() + link.MavCodec(wire.PLANT).pack(wire.encode_named_int("rx_bad", 3))
    damaged = bytearray(good)
    for _ in range(data.draw(st.integers(1, 4))):
        position = data.draw(st.integers(0, len(damaged) - 1))
        damaged[position] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(damaged)))
    for codec in (link.MavCodec(wire.PLANT), link.MavCodec(wire.PLANT, key=KEY)):
        codec.unpack(bytes(damaged[:cut]))  # must not raise


def test_unpack_classifies_each_kind_of_damage():
    codec = link.MavCodec(wire.PLANT)
    good = heartbeat_bytes()
    assert len(codec.unpack(good + good)) == 2  # several packets per datagram
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    assert codec.unpack(bytes(bad_crc)) == []
    assert codec.unpack(good[:-3]) == []  # truncated
    assert codec.unpack(b"\x00garbage") == []
    v1 = wire.encode_heartbeat(wire.GROUND).pack(wire.new_mavlink(wire.GROUND),
                                                 force_mavlink1=True)
    assert v1[0] == mavlink.PROTOCOL_MARKER_V1 and codec.unpack(v1) == []
    unknown = bytearray(good)
    unknown[7:10] = (0xF0, 0xFF, 0x00)  # message id 65520, not in common
    assert codec.unpack(bytes(unknown)) == []
    bad_flags = bytearray(good)
    bad_flags[2] = 0x80
    assert codec.unpack(bytes(bad_flags)) == []
    c = codec.counters
    assert (c.received, c.bad_crc, c.malformed, c.not_mavlink2, c.unknown_message) == (
        2, 1, 3, 1, 1)
    assert c.dropped == 6 and c.signing_rejected == 0


def test_pack_refuses_a_field_that_does_not_fit():
    bad = mavlink.MAVLink_named_value_int_message(0, b"x", 2**40)
    with pytest.raises(wire.WireError):
        link.MavCodec(wire.PLANT).pack(bad)


@pytest.mark.parametrize("reference", [False, True], ids=["fast", "reference"])
def test_pack_numbers_each_component_on_its_own_counter(reference):
    """Issue 13 §1: one sequence per (system, component), whatever codec packs it. On main
    (3234389) the plant's components 25 and 26 shared one counter per endpoint."""
    codec = link.MavCodec(wire.PLANT, reference=reference, sequences=link.SequenceRegistry())
    first = codec.pack(wire.encode_heartbeat(wire.PLANT))
    truth = codec.pack(wire.encode_named_int("n", 1), component_id=wire.PLANT_TRUTH.component_id)
    second = codec.pack(wire.encode_heartbeat(wire.PLANT))
    assert (first[4], truth[4], second[4]) == (0, 0, 1)  # seq: 25 → 0, 1; 26 → 0
    assert (first[5], first[6]) == (1, 25) and (truth[5], truth[6]) == (1, 26)
    assert codec.mav.srcComponent == 25


@pytest.mark.parametrize("reference", [False, True], ids=["fast", "reference"])
def test_codecs_of_one_process_share_the_counter_of_a_component(reference):
    """The plant's HIL and command endpoints both send as (1, 25): one counter, so the
    ground, which sees both streams, sees no gap; other components count on their own."""
    registry = link.SequenceRegistry()
    hil = link.MavCodec(wire.PLANT, reference=reference, sequences=registry)
    command = link.MavCodec(wire.PLANT, key=KEY, link_id=2, reference=reference,
                            sequences=registry)
    onboard = link.MavCodec(wire.ONBOARD, reference=reference, sequences=registry)
    seqs = [hil.pack(wire.encode_heartbeat(wire.PLANT))[4],
            command.pack(wire.encode_heartbeat(wire.PLANT))[4],
            command.pack(wire.encode_named_int("t", 0),
                         component_id=wire.PLANT_TRUTH.component_id)[4],
            onboard.pack(wire.encode_heartbeat(wire.ONBOARD))[4],
            hil.pack(wire.encode_heartbeat(wire.PLANT))[4]]
    assert seqs == [0, 1, 0, 0, 2]
    for _ in range(300):  # wraps at 256
        hil.pack(wire.encode_heartbeat(wire.PLANT))
    assert registry.peek(1, 25) == (3 + 300) % 256


def test_a_packet_that_cannot_be_packed_takes_no_sequence_number():
    registry = link.SequenceRegistry()
    codec = link.MavCodec(wire.PLANT, sequences=registry)
    with pytest.raises(wire.WireError):
        codec.pack(mavlink.MAVLink_named_value_int_message(0, b"x", 2**40))
    assert codec.pack(wire.encode_heartbeat(wire.PLANT))[4] == 0


def test_codecs_share_the_process_registry_by_default():
    a, b = link.MavCodec(wire.GROUND), link.MavCodec(wire.GROUND)
    first = a.pack(wire.encode_heartbeat(wire.GROUND))[4]
    assert b.pack(wire.encode_heartbeat(wire.GROUND))[4] == (first + 1) % 256


# ---------------------------------------------------------------------------------------------
# the fast path against pymavlink's own send/decode (reference=True): same bytes, same objects
# ---------------------------------------------------------------------------------------------

_INT_RANGES = {
    "uint8_t": (0, 2**8 - 1), "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1), "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1), "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1), "int64_t": (-(2**63), 2**63 - 1),
}


def _random_value(rng: random.Random, kind: str, zero: bool):
    if kind in ("float", "double"):
        if zero:
            return 0.0
        return rng.choice([rng.uniform(-1e6, 1e6), rng.gauss(0.0, 1.0), -0.0, math.nan,
                           math.inf, 1e-40, 3.4e38])
    low, high = _INT_RANGES[kind]
    return 0 if zero else rng.choice([low, high, rng.randint(low, high), 0])


def random_message(msg_class, rng: random.Random, zero_tail: float = 0.3):
    """A message of ``msg_class`` with random field values; each field is zero with
    probability ``zero_tail`` (so payloads end in zeros, which MAVLink 2 strips)."""
    return msg_class(*random_arguments(msg_class, rng, zero_tail))


def random_arguments(msg_class, rng: random.Random, zero_tail: float = 0.3) -> list:
    """Constructor arguments of ``msg_class`` (see :func:`random_message`)."""
    lengths = dict(zip(msg_class.ordered_fieldnames, msg_class.array_lengths, strict=True))
    args = []
    for name, kind in zip(msg_class.fieldnames, msg_class.fieldtypes, strict=True):
        length = lengths[name]
        zero = rng.random() < zero_tail
        if kind == "char":
            size = max(length, 1)
            text = bytes(rng.randint(1, 255) for _ in range(rng.randint(0, size)))
            args.append(b"" if zero else text)
        elif length:
            args.append([_random_value(rng, kind, zero or rng.random() < zero_tail)
                         for _ in range(length)])
        else:
            args.append(_random_value(rng, kind, zero))
    return args


def _codec_pair(identity=wire.PLANT, key=None, link_id=0):
    """A fast and a reference codec in the same state (signing clock pinned, far ahead of
    the wall clock, so both sign with the same timestamps)."""
    pair = (link.MavCodec(identity, key=key, link_id=link_id,
                          sequences=link.SequenceRegistry()),
            link.MavCodec(identity, key=key, link_id=link_id, reference=True,
                          sequences=link.SequenceRegistry()))
    ahead = link.signing_timestamp_now() + 10**12
    for codec in pair:
        codec.mav.signing.timestamp = ahead
    return pair


def message_state(msg) -> str:
    """Everything a pymavlink message object holds (fields, buffer, header), as text."""
    header = vars(msg.get_header()) if msg.get_header() is not None else None
    return repr(({k: v for k, v in vars(msg).items() if k != "_header"}, header))


def _all_message_classes():
    return sorted(mavlink.mavlink_map.values(), key=lambda c: c.id)


@pytest.mark.parametrize("key", [None, KEY], ids=["unsigned", "signed"])
def test_fast_pack_gives_pymavlink_bytes_for_every_message_of_the_dialect(key):
    rng = random.Random(11)
    fast, reference = _codec_pair(key=key, link_id=3)
    for msg_class in _all_message_classes():
        for trial in range(6):
            args = random_arguments(msg_class, rng, zero_tail=(0.0, 0.3, 1.0)[trial % 3])
            msg, twin = msg_class(*args), msg_class(*args)
            component = rng.choice([None, wire.PLANT_TRUTH.component_id])
            try:
                expected = reference.pack(twin, component)
            except wire.WireError:
                with pytest.raises(wire.WireError):  # e.g. a float field the struct refuses
                    fast.pack(msg, component)
                continue
            packet = fast.pack(msg, component)
            assert packet == expected, msg_class.msgname
            assert message_state(msg) == message_state(twin), msg_class.msgname
            assert msg.get_msgbuf() == bytearray(packet)
    assert fast.mav.seq == reference.mav.seq
    assert fast.mav.signing.timestamp == reference.mav.signing.timestamp
    assert fast.mav.total_bytes_sent == reference.mav.total_bytes_sent


@pytest.mark.parametrize("key", [None, KEY], ids=["unsigned", "signed"])
def test_fast_unpack_gives_pymavlink_objects_for_every_message_of_the_dialect(key):
    rng = random.Random(12)
    sender, _ = _codec_pair(wire.GROUND, key=key, link_id=2)  # the receivers' signing clock
    fast, reference = _codec_pair(key=key)
    for msg_class in _all_message_classes():
        for trial in range(4):
            try:
                packet = sender.pack(random_message(msg_class, rng, zero_tail=trial / 3))
            except wire.WireError:
                continue
            got, expected = fast.unpack(packet), reference.unpack(packet)
            assert [message_state(m) for m in got] == [message_state(m) for m in expected]
            assert len(got) == 1, msg_class.msgname
    assert fast.counters == reference.counters


def test_fast_unpack_of_a_signed_packet_on_an_unsigned_link_matches_pymavlink():
    packet = link.MavCodec(wire.GROUND, key=KEY, link_id=5).pack(wire.encode_named_int("s", 7))
    fast, reference = _codec_pair()
    (got,), (expected,) = fast.unpack(packet), reference.unpack(packet)
    assert message_state(got) == message_state(expected)
    assert fast.mav.signing.sig_count == reference.mav.signing.sig_count == 1


def _frame_messages(rng: random.Random) -> list:
    """(class, arguments) of the hot messages of a lockstep frame and of the command link,
    random values."""
    kinds = [mavlink.MAVLink_hil_sensor_message, mavlink.MAVLink_odometry_message,
             mavlink.MAVLink_actuator_output_status_message,
             mavlink.MAVLink_hil_actuator_controls_message,
             mavlink.MAVLink_debug_float_array_message, mavlink.MAVLink_command_long_message,
             mavlink.MAVLink_heartbeat_message, mavlink.MAVLink_named_value_int_message]
    chosen = [rng.choice(kinds) for _ in range(rng.randint(1, 4))]
    return [(kind, random_arguments(kind, rng)) for kind in chosen]


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), signed=st.booleans(), data=st.data())
def test_fast_and_reference_codecs_agree_on_damaged_datagrams(seed, signed, data):
    """Datagrams of frame messages, damaged or not, through both paths: the same accepted
    messages (byte for byte and field for field) and the same rejection counters."""
    rng = random.Random(seed)
    key = KEY if signed else None
    sender_fast, sender_reference = _codec_pair(wire.GROUND, key=key, link_id=1)
    fast, reference = _codec_pair(key=key)
    for _ in range(3):
        messages = _frame_messages(rng)
        datagram = b"".join(sender_fast.pack(kind(*args)) for kind, args in messages)
        assert datagram == b"".join(sender_reference.pack(kind(*args)) for kind, args in messages)
        damaged = bytearray(datagram)
        for _ in range(data.draw(st.integers(0, 3))):
            position = data.draw(st.integers(0, len(damaged) - 1))
            damaged[position] = data.draw(st.integers(0, 255))
        cut = data.draw(st.integers(0, len(damaged)))
        damaged = bytes(damaged[:cut])
        got, expected = fast.unpack(damaged), reference.unpack(damaged)
        assert [message_state(m) for m in got] == [message_state(m) for m in expected]
    assert fast.counters == reference.counters
    assert [r for r, _ in fast.take_refused()] == [r for r, _ in reference.take_refused()]


def test_fast_path_is_taken_for_the_messages_of_every_frame():
    """No silent fallback to the slow path (same bytes, but the speed would be gone)."""
    assert mavlink.mcrf4xx is not None  # fastcrc, which pymavlink 2.4.50 requires
    assert not link.MavCodec(wire.PLANT)._reference
    for msg_class in (mavlink.MAVLink_hil_sensor_message, mavlink.MAVLink_odometry_message,
                      mavlink.MAVLink_actuator_output_status_message,
                      mavlink.MAVLink_hil_actuator_controls_message,
                      mavlink.MAVLink_heartbeat_message, mavlink.MAVLink_command_long_message):
        layout = link._layout(msg_class)
        assert layout is not None and layout._plain_state is not None, msg_class.msgname


def test_fast_path_keeps_every_rejection_counter():
    """test_unpack_classifies_each_kind_of_damage on both paths, and the signed refusals."""
    for reference in (False, True):
        codec = link.MavCodec(wire.PLANT, reference=reference)
        good = heartbeat_bytes()
        bad_crc = bytearray(good)
        bad_crc[-1] ^= 0xFF
        unknown = bytearray(good)
        unknown[7:10] = (0xF0, 0xFF, 0x00)
        v1 = wire.encode_heartbeat(wire.GROUND).pack(wire.new_mavlink(wire.GROUND),
                                                     force_mavlink1=True)
        for datagram in (good + good, bytes(bad_crc), good[:-3], b"\x00garbage", v1,
                         bytes(unknown)):
            codec.unpack(datagram)
        c = codec.counters
        assert (c.received, c.bad_crc, c.malformed, c.not_mavlink2, c.unknown_message) == (
            2, 1, 2, 1, 1)
        signed = link.MavCodec(wire.PLANT, key=KEY, reference=reference)
        genuine = link.MavCodec(wire.GROUND, key=KEY, link_id=2)
        packet = genuine.pack(wire.encode_heartbeat(wire.GROUND))
        forged = link.MavCodec(wire.GROUND, key=OTHER_KEY, link_id=2).pack(
            wire.encode_heartbeat(wire.GROUND))
        for datagram in (packet, packet, forged, good):
            signed.unpack(datagram)
        c = signed.counters
        assert (c.received, c.replayed, c.bad_signature, c.unsigned_rejected) == (1, 1, 1, 1)
        assert [reason for reason, _ in signed.take_refused()] == [
            "replayed", "bad_signature", "unsigned"]


# ---------------------------------------------------------------------------------------------
# pymavlink's own signing behaviour (pinned: it is why MavCodec checks signatures first)
# ---------------------------------------------------------------------------------------------


def _pymavlink_receiver(key: bytes) -> mavlink.MAVLink:
    mav = wire.new_mavlink(wire.PLANT)
    mav.signing.secret_key = key
    mav.signing.timestamp = link.signing_timestamp_now()
    return mav


def test_pymavlink_raises_for_unsigned_forged_and_replayed():
    genuine = link.MavCodec(wire.GROUND, key=KEY, link_id=2)
    packet = genuine.pack(wire.encode_heartbeat(wire.GROUND))
    mav = _pymavlink_receiver(KEY)
    assert mav.decode(bytearray(packet)).get_signed()
    with pytest.raises(mavlink.MAVError, match="Invalid signature"):
        mav.decode(bytearray(packet))  # replay
    assert mav.signing.badsig_count == 1 and mav.signing.reject_count == 0
    with pytest.raises(mavlink.MAVError, match="Invalid signature"):
        mav.decode(bytearray(heartbeat_bytes()))  # unsigned, no allow_unsigned_callback
    assert mav.signing.unsigned_count == 0 and mav.signing.reject_count == 0


def test_pymavlink_alone_is_poisoned_by_a_forged_timestamp_but_mavcodec_is_not():
    forger = link.MavCodec(wire.GROUND, key=OTHER_KEY, link_id=2)
    forger.mav.signing.timestamp = link.signing_timestamp_now() + 10**9  # far in the future
    forged = forger.pack(wire.encode_heartbeat(wire.GROUND))
    genuine = link.MavCodec(wire.GROUND, key=KEY, link_id=2)
    real = genuine.pack(wire.encode_heartbeat(wire.GROUND))

    mav = _pymavlink_receiver(KEY)
    with pytest.raises(mavlink.MAVError):
        mav.decode(bytearray(forged))
    with pytest.raises(mavlink.MAVError):  # the genuine packet now looks old
        mav.decode(bytearray(real))

    codec = link.MavCodec(wire.PLANT, key=KEY, link_id=2)
    assert codec.unpack(forged) == []
    assert len(codec.unpack(real)) == 1
    assert (codec.counters.bad_signature, codec.counters.replayed) == (1, 0)


def test_signing_timestamp_follows_the_wall_clock():
    codec = link.MavCodec(wire.GROUND, key=KEY, link_id=2)
    codec.mav.signing.timestamp = 0
    before = link.signing_timestamp_now()
    packet = codec.pack(wire.encode_heartbeat(wire.GROUND))
    stamp = int.from_bytes(packet[-12:-6], "little")
    assert stamp >= before and packet[-13] == 2  # link id
    again = codec.pack(wire.encode_heartbeat(wire.GROUND))
    assert int.from_bytes(again[-12:-6], "little") > stamp


def test_bad_key_and_link_id_refused():
    with pytest.raises(ValueError):
        link.MavCodec(wire.PLANT, key=b"short")
    with pytest.raises(ValueError):
        link.MavCodec(wire.PLANT, key=KEY, link_id=256)


# ---------------------------------------------------------------------------------------------
# over loopback UDP
# ---------------------------------------------------------------------------------------------


@pytest.mark.loopback
def test_messages_delivered_and_peer_learned():
    with link.MavEndpoint(wire.PLANT) as plant, link.MavEndpoint(wire.ONBOARD) as onboard:
        assert plant.port != 0 and onboard.port != 0 and plant.port != onboard.port
        assert plant.remote is None
        assert plant.send(wire.encode_heartbeat(wire.PLANT)) is False  # no peer yet
        assert plant.counters.unsent_no_peer == 1
        with link.MavEndpoint(wire.ONBOARD, remote=plant.local_address) as fc:
            assert fc.send(wire.encode_heartbeat(wire.ONBOARD))
            (hb,) = poll_for(plant)
            assert hb.get_type() == "HEARTBEAT" and hb.get_srcComponent() == 1
            assert plant.remote == fc.local_address  # learned
            frame_messages = [wire.encode_named_int("a", 1), wire.encode_named_int("b", 2),
                              wire.encode_heartbeat(wire.PLANT)]
            assert plant.send_many(frame_messages)  # one datagram
            got = poll_for(fc, 3)
            assert [m.get_type() for m in got] == ["NAMED_VALUE_INT", "NAMED_VALUE_INT",
                                                  "HEARTBEAT"]
            first = got[0].get_seq()  # the process's counter of (1, 25): consecutive
            assert [m.get_seq() for m in got] == [first, (first + 1) % 256, (first + 2) % 256]
            assert fc.counters.datagrams == 1 and fc.counters.received == 3
            assert got[0].get_msgbuf() == frame_messages[0].get_msgbuf()  # raw bytes for tlog
        assert onboard.poll(0.0) == []


@pytest.mark.loopback
def test_garbage_is_counted_not_raised_and_good_message_still_arrives(raw_socket):
    rng = random.Random(20240915)
    with link.MavEndpoint(wire.PLANT) as plant:
        target = plant.local_address
        good = heartbeat_bytes()
        flipped_crc = bytearray(good)
        flipped_crc[-2] ^= 0x01
        datagrams = [
            bytes(rng.randrange(256) for _ in range(200)).replace(b"\xfd", b"\x00").replace(
                b"\xfe", b"\x00"),  # random bytes, no magic
            good[: len(good) // 2],  # truncated packet
            bytes(flipped_crc),  # flipped CRC byte
            b"",  # empty datagram
            bytes([0xFD]) + bytes(rng.randrange(256) for _ in range(40)),  # magic + noise
        ]
        for datagram in datagrams:
            raw_socket.sendto(datagram, target)
        raw_socket.sendto(good, target)
        messages = settle(plant, len(datagrams) + 1)
        assert [m.get_type() for m in messages] == ["HEARTBEAT"]
        c = plant.counters
        assert c.datagrams == len(datagrams) + 1 and c.received == 1
        assert c.bad_crc >= 1 and c.malformed >= 3
        assert c.dropped >= len(datagrams)  # every damaged datagram counted at least once
        assert plant.remote == raw_socket.getsockname()  # learned from the good one only


@pytest.mark.loopback
def test_signed_link_accepts_only_fresh_packets_signed_with_its_key(raw_socket):
    with link.MavEndpoint(wire.PLANT, key=KEY, link_id=wire.COMMAND_LINK_ID) as plant:
        target = plant.local_address
        # unsigned
        raw_socket.sendto(heartbeat_bytes(), target)
        # signed with another key
        raw_socket.sendto(heartbeat_bytes(key=OTHER_KEY, link_id=2), target)
        # correctly signed, then the same datagram again (replay)
        genuine = link.MavCodec(wire.GROUND, key=KEY, link_id=wire.COMMAND_LINK_ID)
        packet = genuine.pack(wire.encode_fault_command(wire.airframe_damage(0.6)))
        raw_socket.sendto(packet, target)
        raw_socket.sendto(packet, target)
        # a later genuine packet is still accepted
        raw_socket.sendto(genuine.pack(wire.encode_heartbeat(wire.GROUND)), target)
        messages = settle(plant, 5)
        assert [m.get_type() for m in messages] == ["COMMAND_LONG", "HEARTBEAT"]
        assert all(m.get_signed() and m.get_link_id() == 2 for m in messages)
        assert wire.fault_spec(wire.decode_fault_command(messages[0])).type == 4
        c = plant.counters
        assert (c.unsigned_rejected, c.bad_signature, c.replayed, c.received) == (1, 1, 1, 2)
        assert c.signing_rejected == 3


@pytest.mark.loopback
def test_signed_endpoints_talk_both_ways():
    with link.MavEndpoint(wire.PLANT, key=KEY, link_id=2) as plant, \
            link.MavEndpoint(wire.GROUND, key=KEY, link_id=2, remote=plant.local_address) as gcs:
        assert gcs.signed and plant.signed
        gcs.send(wire.encode_heartbeat(wire.GROUND))
        assert len(poll_for(plant)) == 1
        value = wire.encode_named_float("x", 1.0)
        assert plant.send(value, component_id=wire.PLANT_TRUTH.component_id)
        (got,) = poll_for(gcs)
        assert got.get_signed() and got.get_srcComponent() == 26
        assert (gcs.counters.signing_rejected, plant.counters.signing_rejected) == (0, 0)


@pytest.mark.loopback
def test_fixed_and_first_guess_remotes(raw_socket):
    guess = ("127.0.0.1", 9)  # discard port: nobody answers
    with link.MavEndpoint(wire.PLANT, remote=guess) as fixed, \
            link.MavEndpoint(wire.PLANT, remote=guess, learn_remote=True) as learning:
        for endpoint in (fixed, learning):
            assert endpoint.send(wire.encode_heartbeat(wire.PLANT))  # goes to the guess
            raw_socket.sendto(heartbeat_bytes(), endpoint.local_address)
            assert len(poll_for(endpoint)) == 1
        assert fixed.remote == guess
        assert learning.remote == raw_socket.getsockname()
        assert learning.counters.peer_changes == 1


@pytest.mark.loopback
def test_poll_after_close_returns_nothing():
    endpoint = link.MavEndpoint(wire.PLANT)
    endpoint.close()
    endpoint.close()
    assert endpoint.poll(0.01) == []
    assert endpoint.send_many([]) is True


# ---------------------------------------------------------------------------------------------
# key files
# ---------------------------------------------------------------------------------------------


def test_key_file_is_owner_only_and_round_trips(tmp_path):
    path = tmp_path / "command.key"
    key = link.create_key_file(path)
    assert len(key) == 32
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert link.load_key(path) == key
    with pytest.raises(FileExistsError):
        link.create_key_file(path)
    os.chmod(path, 0o644)
    with pytest.raises(PermissionError):
        link.load_key(path)
    assert link.create_key_file(path, KEY, overwrite=True) == KEY
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert link.load_key(path) == KEY


def test_key_file_with_wrong_content_is_refused(tmp_path):
    path = tmp_path / "bad.key"
    path.write_text("abcd\n")
    os.chmod(path, 0o600)
    with pytest.raises(ValueError, match="32"):
        link.load_key(path)
    path.write_text("not hex at all\n")
    with pytest.raises(ValueError, match="hexadecimal"):
        link.load_key(path)


# --------------------------------------------------------------------------- issue 12


def test_a_signed_packet_far_in_the_future_is_refused_and_does_not_lock_the_sender_out():
    """A correctly signed command stamped a day ahead used to be accepted and then to lock the
    real sender out as "replayed" until the clock caught up. Refused beyond
    FUTURE_TOLERANCE_S (counted in future_timestamp), the real sender goes on."""
    receiver = link.MavCodec(wire.PLANT, key=KEY, link_id=wire.COMMAND_LINK_ID)
    forger = link.MavCodec(wire.GROUND, key=KEY, link_id=wire.COMMAND_LINK_ID)
    real = link.MavCodec(wire.GROUND, key=KEY, link_id=wire.COMMAND_LINK_ID)
    command = lambda: wire.encode_fault_command(wire.airframe_damage(0.6))  # noqa: E731
    forger.mav.signing.timestamp = link.signing_timestamp_now() + 86_400 * 100_000  # +1 day
    assert receiver.unpack(forger.pack(command())) == []
    assert receiver.counters.future_timestamp == 1
    assert receiver.counters.signing_rejected == 1
    assert [reason for reason, _ in receiver.take_refused()] == ["future_timestamp"]
    for _ in range(3):
        assert [m.get_type() for m in receiver.unpack(real.pack(command()))] == ["COMMAND_LONG"]
    assert receiver.counters.replayed == 0
    # within the tolerance (a clock 30 s ahead) is accepted, as the signing guidance allows
    near = link.MavCodec(wire.GROUND, key=KEY, link_id=wire.COMMAND_LINK_ID)
    near.mav.signing.timestamp = link.signing_timestamp_now() + 30 * 100_000
    assert len(receiver.unpack(near.pack(command()))) == 1


def _send_from(sock: socket.socket, codec: link.MavCodec, msg, port: int) -> None:
    sock.sendto(codec.pack(msg), ("127.0.0.1", port))


def _poll_types(endpoint: link.MavEndpoint, timeout_s: float = 2.0) -> list[str]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = endpoint.poll(0.05)
        if got:
            return [m.get_type() for m in got]
    return []


def test_peer_only_endpoint_counts_and_ignores_foreign_datagrams():
    peer, stranger = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    try:
        for s in (peer, stranger):
            s.bind(("127.0.0.1", 0))
        codec = link.MavCodec(wire.PLANT)
        with link.MavEndpoint(wire.ONBOARD, remote=("localhost", peer.getsockname()[1]),
                              peer_only=True) as endpoint:
            _send_from(stranger, codec, wire.encode_heartbeat(wire.PLANT), endpoint.port)
            assert _poll_types(endpoint, 0.5) == []
            _send_from(peer, codec, wire.encode_heartbeat(wire.PLANT), endpoint.port)
            assert _poll_types(endpoint) == ["HEARTBEAT"]  # "localhost" is 127.0.0.1
            assert endpoint.counters.foreign == 1 and endpoint.counters.received == 1
            assert endpoint.remote == peer.getsockname()
    finally:
        peer.close()
        stranger.close()


def test_a_learned_peer_is_replaced_only_after_it_fell_silent():
    """The plant's HIL link: the first HEARTBEAT sender is the peer; another sender's
    HEARTBEAT is foreign while the peer is alive, and takes the link over once the peer has
    been silent for rejoin_after_s (a restarted flight computer)."""
    first, second = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    try:
        for s in (first, second):
            s.bind(("127.0.0.1", 0))
        codec = link.MavCodec(wire.ONBOARD)
        hb = lambda: wire.encode_heartbeat(wire.ONBOARD)  # noqa: E731
        with link.MavEndpoint(wire.PLANT, learn_remote=True, follow_peer=False,
                              peer_message="HEARTBEAT", peer_only=True,
                              rejoin_after_s=0.3) as endpoint:
            _send_from(first, codec, hb(), endpoint.port)
            assert _poll_types(endpoint) == ["HEARTBEAT"]
            assert endpoint.remote == first.getsockname()
            _send_from(second, codec, hb(), endpoint.port)
            assert _poll_types(endpoint, 0.1) == []
            assert endpoint.counters.foreign == 1 and endpoint.remote == first.getsockname()
            time.sleep(0.35)  # the peer is silent
            assert endpoint.peer_silent_s >= 0.3
            _send_from(second, codec, hb(), endpoint.port)
            assert _poll_types(endpoint) == ["HEARTBEAT"]
            assert endpoint.remote == second.getsockname()
            assert endpoint.counters.peer_changes == 1
            _send_from(first, codec, hb(), endpoint.port)  # the old peer is foreign now
            assert _poll_types(endpoint, 0.1) == []
            assert endpoint.counters.foreign == 2
    finally:
        first.close()
        second.close()
