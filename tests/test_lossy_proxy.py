"""tools/lossy_proxy.py: the seeded, bounded, loopback-only lossy UDP proxy (issue 12 §3).

Real UDP sockets on 127.0.0.1 with OS-chosen ports; no timed asserts: waits are hang guards
(generous), and the asserts are on counts."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tools.lossy_proxy import (
    ImpairedDirection,
    Impairments,
    LossyProxy,
    decide,
    loopback_address,
    main,
)

ROOT = Path(__file__).resolve().parents[1]
GUARD_S = 20.0  # hang guard of every wait, wall clock; never an assert on time


def udp_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def wait_until(predicate, what: str, guard_s: float = GUARD_S) -> None:
    deadline = time.monotonic() + guard_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"hang guard: {what} not seen within {guard_s:g} s")
        time.sleep(0.002)


def drain(sock: socket.socket, into: list[int]) -> None:
    """Read every datagram waiting on ``sock`` (numbered: 4-byte big-endian) into ``into``."""
    sock.setblocking(False)
    while True:
        try:
            data = sock.recv(65535)
        except BlockingIOError:
            return
        into.append(int.from_bytes(data[:4], "big"))


def invariant_holds(c: dict) -> bool:
    """received + duplicated = forwarded + dropped + overflow + errors + no_client + pending"""
    return (c["received"] + c["duplicated"]
            == c["forwarded"] + c["dropped"] + c["overflow"] + c["send_errors"]
            + c.get("no_client", 0) + c["pending"])


def send_numbered(proxy: LossyProxy, count: int, sink: socket.socket, batch: int = 50):
    """Send datagrams 0..count-1 from a client to the proxy in batches (each batch waited
    for, so no kernel buffer overflows on a loaded machine); returns what the sink read."""
    client = udp_socket()
    seen: list[int] = []
    try:
        for start in range(0, count, batch):
            for i in range(start, min(count, start + batch)):
                client.sendto(i.to_bytes(4, "big") + b"x" * 20, proxy.address)
            sent = min(count, start + batch)
            wait_until(lambda sent=sent: proxy.counters()["up"]["received"] >= sent,
                       f"the proxy receiving {sent} datagrams")
            drain(sink, seen)
    finally:
        client.close()
    return seen


# --------------------------------------------------------------------------- pure core


def test_decisions_depend_only_on_seed_and_rank():
    imp = Impairments(loss=0.3, duplicate=0.2, reorder=0.1, delay_s=0.001, jitter_s=0.002)
    a = [decide(np.random.default_rng(7), imp) for _ in range(1)]
    rng1, rng2 = np.random.default_rng(7), np.random.default_rng(7)
    first = [decide(rng1, imp) for _ in range(200)]
    second = [decide(rng2, imp) for _ in range(200)]
    assert first == second and first[0] == a[0]
    assert 0.001 <= min(d.delay_s for d in first) <= max(d.delay_s for d in first) <= 0.003


def test_core_counts_add_up_and_hold_is_bounded():
    imp = Impairments(loss=0.2, duplicate=0.1, reorder=0.2, jitter_s=0.003)
    d = ImpairedDirection(imp, np.random.default_rng(1), max_queue=16, max_hold_s=0.01)
    out = []
    for k in range(2000):
        d.push(k.to_bytes(4, "big"), now=k * 0.004)
        out += d.pop_due(k * 0.004)
        assert d.pending <= 16 + 2  # the queue and the held datagram with its copy
        c = {**d.counters, "forwarded": len(out), "pending": d.pending}
        assert invariant_holds(c)
    out += d.pop_due(1e9)
    assert d.pending == 0
    c = d.counters
    assert c["received"] == 2000 and c["dropped"] + len(out) == 2000 + c["duplicated"]
    assert c["reordered"] > 0 and c["duplicated"] > 0 and c["dropped"] > 0


def test_bad_impairments_refused():
    for kwargs in ({"loss": 1.5}, {"duplicate": -0.1}, {"reorder": float("nan")},
                   {"delay_s": -1.0}, {"jitter_s": float("inf")}):
        with pytest.raises(ValueError):
            Impairments(**kwargs)


# --------------------------------------------------------------------------- sockets

@pytest.mark.loopback
def test_no_impairment_passes_everything_in_order_both_ways():
    upstream, client = udp_socket(), udp_socket()
    upstream.settimeout(GUARD_S)
    client.settimeout(GUARD_S)
    try:
        with LossyProxy(upstream.getsockname(), seed=1) as proxy:
            for i in range(300):  # lockstep, as plant and flight computer talk
                client.sendto(i.to_bytes(4, "big"), proxy.address)
                data, source = upstream.recvfrom(100)
                assert int.from_bytes(data, "big") == i
                upstream.sendto(b"re" + data, source)
                reply, reply_source = client.recvfrom(100)
                assert reply == b"re" + data and reply_source == proxy.address
            counters = proxy.counters()
    finally:
        upstream.close()
        client.close()
    for direction in ("up", "down"):
        c = counters[direction]
        assert c["received"] == c["forwarded"] == 300
        assert c["dropped"] == c["duplicated"] == c["reordered"] == c["overflow"] == 0


def _lossy_run(seed: int, count: int = 400):
    sink = udp_socket()
    imp = Impairments(loss=0.2, duplicate=0.05, reorder=0.05)
    try:
        proxy = LossyProxy(sink.getsockname(), forward=imp, seed=seed, max_hold_s=3600.0)
        with proxy:
            seen = send_numbered(proxy, count, sink)
            counters = proxy.counters()
            wait_until(lambda: not drain(sink, seen) and len(seen) >= counters["up"]["forwarded"],
                       "the sink reading every forwarded datagram")
        return counters, seen
    finally:
        sink.close()


@pytest.mark.loopback
def test_seeded_counts_are_exact_reproducible_and_add_up():
    first, seen = _lossy_run(seed=11)
    second, _ = _lossy_run(seed=11)
    assert first == second
    up = first["up"]
    assert up["received"] == 400 and invariant_holds(up)
    assert len(seen) == up["forwarded"]  # what the proxy says it sent is what came out
    assert 40 <= up["dropped"] <= 120  # 20 % of 400 (binomial sd 8): a bound on counts
    # the same seed replayed through the pure core gives the same counts
    replay = ImpairedDirection(Impairments(loss=0.2, duplicate=0.05, reorder=0.05),
                               np.random.default_rng(np.random.SeedSequence(11).spawn(2)[0]),
                               max_hold_s=3600.0)
    for k in range(400):
        replay.push(k.to_bytes(4, "big"), now=0.0)
    assert len(replay.pop_due(0.0)) == up["forwarded"]
    assert {**replay.counters, "pending": replay.pending, "forwarded": up["forwarded"]} == up
    # a duplicated-or-not, kept-or-dropped datagram shows up as the proxy says
    assert set(seen) <= set(range(400)) and len(set(seen)) == 400 - up["dropped"] - (
        1 if up["pending"] else 0)


@pytest.mark.loopback
def test_duplication_and_reordering_observed_as_counted():
    sink = udp_socket()
    imp = Impairments(duplicate=0.1, reorder=0.1)
    try:
        with LossyProxy(sink.getsockname(), forward=imp, seed=5, max_hold_s=0.2) as proxy:
            seen = send_numbered(proxy, 300, sink)
            wait_until(lambda: proxy.counters()["up"]["pending"] == 0 and not drain(sink, seen)
                       and len(seen) == proxy.counters()["up"]["forwarded"],
                       "every datagram through")
            up = proxy.counters()["up"]
    finally:
        sink.close()
    assert up["received"] == 300 and up["dropped"] == 0 and invariant_holds(up)
    assert up["duplicated"] > 0 and up["reordered"] > 0
    assert len(seen) == 300 + up["duplicated"]
    assert sum(seen.count(i) - 1 for i in set(seen)) == up["duplicated"]
    assert sorted(set(seen)) == list(range(300))
    # a held datagram comes out right after the next one: one step back per reordering
    steps_back = sum(1 for a, b in zip(seen, seen[1:], strict=False) if b < a)
    assert steps_back == up["reordered"]


@pytest.mark.loopback
def test_queue_and_hold_are_bounded():
    sink = udp_socket()
    try:
        slow = Impairments(delay_s=3600.0)
        with LossyProxy(sink.getsockname(), forward=slow, seed=1, max_queue=8) as proxy:
            send_numbered(proxy, 40, sink, batch=10)
            up = proxy.counters()["up"]
        assert up["pending"] == 8 and up["overflow"] == 32 and up["forwarded"] == 0
        assert invariant_holds(up)
        # every datagram wants to be held: the first is, and is released by the second
        # (one at a time is held); a datagram with no next one goes alone at max_hold_s
        held = Impairments(reorder=1.0)
        with LossyProxy(sink.getsockname(), forward=held, seed=1, max_hold_s=3600) as proxy:
            seen = send_numbered(proxy, 2, sink, batch=2)
            wait_until(lambda: not drain(sink, seen) and len(seen) == 2, "both datagrams")
            up = proxy.counters()["up"]
            assert seen == [1, 0] and up["reordered"] == 1 and up["held_expired"] == 0
        with LossyProxy(sink.getsockname(), forward=held, seed=1, max_hold_s=0.05) as proxy:
            seen = send_numbered(proxy, 1, sink)
            wait_until(lambda: not drain(sink, seen) and len(seen) == 1, "the held datagram")
            up = proxy.counters()["up"]
            assert up["held_expired"] == 1 and up["pending"] == 0 and invariant_holds(up)
    finally:
        sink.close()


@pytest.mark.loopback
def test_replies_only_from_upstream_and_to_the_last_client():
    upstream, client, stranger = udp_socket(), udp_socket(), udp_socket()
    for s in (upstream, client):
        s.settimeout(GUARD_S)
    try:
        with LossyProxy(upstream.getsockname(), seed=1) as proxy:
            client.sendto(b"hello", proxy.address)
            data, out_address = upstream.recvfrom(100)
            stranger.sendto(b"forged", out_address)  # not from upstream: refused
            upstream.sendto(b"reply", out_address)
            assert client.recvfrom(100)[0] == b"reply"
            wait_until(lambda: proxy.counters()["down"]["foreign"] == 1, "the forged datagram")
            assert proxy.counters()["down"]["forwarded"] == 1
    finally:
        for s in (upstream, client, stranger):
            s.close()


def test_non_loopback_addresses_refused(capsys):
    for bad in (("0.0.0.0", 0), ("192.168.1.10", 0), ("8.8.8.8", 53), ("example.com", 1),
                ("::1", 1), ("127.0.0.1", 70000)):
        with pytest.raises(ValueError, match="loopback|port"):
            loopback_address(bad, "listen")
    with pytest.raises(ValueError, match="loopback only"):
        LossyProxy(("127.0.0.1", 9), listen=("0.0.0.0", 0))
    with pytest.raises(ValueError, match="loopback only"):
        LossyProxy(("10.0.0.1", 9))
    assert loopback_address(("localhost", 5), "x") == ("127.0.0.1", 5)
    assert main(["--upstream", "10.1.2.3:14560"]) == 2
    assert "not a loopback address" in capsys.readouterr().err
    assert main(["--listen", "0.0.0.0:0", "--upstream", "127.0.0.1:9"]) == 2
    assert main(["--upstream", "127.0.0.1:9", "--loss", "2"]) == 2


@pytest.mark.loopback
def test_command_line_prints_address_and_counters():
    sink = udp_socket()
    client = udp_socket()
    sink.settimeout(GUARD_S)
    port = sink.getsockname()[1]
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "tools" / "lossy_proxy.py"), "--listen", "127.0.0.1:0",
         "--upstream", f"127.0.0.1:{port}", "--loss", "0", "--seed", "1"],
        stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        line = proc.stdout.readline()
        assert line.startswith("listening on 127.0.0.1:"), line
        host_port = line.split()[2]
        address = (host_port.rsplit(":", 1)[0], int(host_port.rsplit(":", 1)[1]))
        for i in range(5):
            client.sendto(bytes([i]), address)
            assert sink.recvfrom(10)[0] == bytes([i])
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=GUARD_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        sink.close()
        client.close()
    assert proc.returncode == 0
    counters = json.loads(out.strip().splitlines()[-1])
    assert counters["seed"] == 1
    assert counters["up"]["received"] == counters["up"]["forwarded"] == 5
