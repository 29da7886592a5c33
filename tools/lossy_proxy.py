"""A lossy UDP proxy, loopback only and bounded: a bad link between two processes of the
project, with seeded, counted impairments (issue 12 point 3's measuring tool).

Where it sits: between the plant's HIL socket and the flight computer, in place of the
plant's address::

    flight computer  --(client)-->  proxy 127.0.0.1:P  --(upstream)-->  plant --hil-bind
                     <------------                     <--------------

The flight computer is given ``--plant 127.0.0.1:P``; the proxy forwards each datagram it
receives from a client to the fixed upstream address, and each datagram from the upstream
address back to the client that sent the latest datagram (the "last client"). Datagrams from
any other source on the upstream side are counted (``foreign``) and dropped; replies that
arrive before any client was heard are counted (``no_client``) and dropped.

Each direction ("up": client -> upstream, "down": upstream -> client) has its own
:class:`Impairments` and its own random generator (``numpy.random.Generator``, from
``SeedSequence(seed).spawn(2)``: direction up is child 0, down child 1). For every datagram
received, three uniform numbers are drawn in a fixed order, whatever their outcome, so the
decisions depend only on the seed and on the datagram's rank in its direction:

1. u_loss < loss: the datagram is **dropped** (``dropped``); nothing else happens to it;
2. u_dup < duplicate: it is sent twice, the copy right after it (``duplicated``);
3. u_reorder < reorder, and no datagram of this direction is held already: it is **held
   back** and sent right after the next datagram of its direction (``reordered``), or, if no
   next one comes within ``max_hold_s``, alone at that age (``held_expired``: delayed, not
   reordered). At most one datagram (with its copy) is held per direction.

Then it waits ``delay_s`` + U(0, ``jitter_s``) (wall clock; jitter alone may reorder too,
those are not counted as ``reordered``). Nothing grows without bound: a direction holds at
most ``max_queue`` datagrams waiting for their time (more are dropped and counted,
``overflow``) and the held one for at most ``max_hold_s``.

Counters per direction (``counters()``): ``received``, ``forwarded`` (datagrams sent, copies
included), ``dropped``, ``duplicated``, ``reordered``, ``held_expired``, ``overflow``,
``send_errors``, ``no_client`` (down only), ``foreign`` (down only) and ``pending`` (queued
or held now). They always satisfy

    received + duplicated = forwarded + dropped + overflow + send_errors + no_client + pending

so with no duplication, once nothing is pending, ``dropped + forwarded = received`` (less
overflow and errors).

The decisions are a pure object (:class:`ImpairedDirection`: datagrams and the time in,
datagrams out, no socket, no clock) driven by a background thread (:class:`LossyProxy`,
``start()``/``stop()`` or a ``with`` block) or by the command line::

    python tools/lossy_proxy.py --listen 127.0.0.1:0 --upstream 127.0.0.1:14560 \\
        --loss 0.2 --dup 0.02 --reorder 0.02 --seed 1

which prints ``listening on 127.0.0.1:P -> upstream 127.0.0.1:14560`` and, at exit (SIGINT,
SIGTERM or ``--duration``), its counters as one JSON object on stdout. Exit 2 for bad
arguments (a non-loopback address among them).

Only loopback addresses (127.0.0.0/8, ``localhost``) are accepted, on both sides: this
is a test instrument for one machine, not a relay.
"""

from __future__ import annotations

import argparse
import dataclasses
import heapq
import ipaddress
import json
import math
import selectors
import signal
import socket
import sys
import threading
import time

import numpy as np

#: Largest UDP payload read (bytes): any datagram fits.
MAX_DATAGRAM = 65535
#: Default bound on the datagrams a direction keeps waiting for their send time.
DEFAULT_MAX_QUEUE = 1024
#: Default age (s, wall clock) after which a held-back datagram is sent alone. Short on
#: purpose: in lockstep the next datagram of a direction often waits for this one's answer.
DEFAULT_MAX_HOLD_S = 0.02
#: Longest wait (s) of the proxy's loop, so ``stop()`` is noticed quickly.
POLL_S = 0.05

DIRECTIONS = ("up", "down")


# --------------------------------------------------------------------------- the pure core


@dataclasses.dataclass(frozen=True)
class Impairments:
    """What one direction of the link does to each datagram (probabilities in [0, 1],
    delays in s of wall clock, >= 0)."""

    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0

    def __post_init__(self):
        for name in ("loss", "duplicate", "reorder"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
                raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}")
        for name in ("delay_s", "jitter_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")


@dataclasses.dataclass(frozen=True)
class Decision:
    """The fate of one datagram, drawn before anything is done with it."""

    drop: bool
    duplicate: bool
    hold: bool  # wanted; granted only when nothing is held already
    delay_s: float


def decide(rng: np.random.Generator, impairments: Impairments) -> Decision:
    """Draw one datagram's fate: always four uniforms, in this order (loss, duplicate,
    reorder, jitter), so the n-th decision depends only on the generator's seed and n."""
    u_loss, u_dup, u_reorder, u_jitter = rng.random(4)
    return Decision(drop=bool(u_loss < impairments.loss),
                    duplicate=bool(u_dup < impairments.duplicate),
                    hold=bool(u_reorder < impairments.reorder),
                    delay_s=impairments.delay_s + impairments.jitter_s * float(u_jitter))


def empty_counters(direction: str) -> dict[str, int]:
    counters = dict.fromkeys(("received", "forwarded", "dropped", "duplicated", "reordered",
                              "held_expired", "overflow", "send_errors"), 0)
    if direction == "down":
        counters.update(no_client=0, foreign=0)
    return counters


class ImpairedDirection:
    """One direction of the link: datagrams and the time in, datagrams to send out.

    No socket and no clock: ``now`` (s, any monotonic origin) is passed in, so a test can
    drive it exactly. ``push`` takes a received datagram; ``pop_due(now)`` returns those
    whose send time has come, in send order; ``next_due()`` is when the next one will be
    (None if nothing waits). The caller reports each send's outcome (``sent``,
    ``send_failed``, ``no_client``) so the counters add up."""

    def __init__(self, impairments: Impairments, rng: np.random.Generator, *,
                 max_queue: int = DEFAULT_MAX_QUEUE, max_hold_s: float = DEFAULT_MAX_HOLD_S,
                 direction: str = "up"):
        if not (isinstance(max_queue, int) and max_queue >= 1):
            raise ValueError(f"max_queue must be an integer >= 1, got {max_queue!r}")
        if not (math.isfinite(max_hold_s) and max_hold_s > 0):
            raise ValueError(f"max_hold_s must be a finite number > 0, got {max_hold_s!r}")
        self.impairments, self.rng = impairments, rng
        self.max_queue, self.max_hold_s = max_queue, float(max_hold_s)
        self.counters = empty_counters(direction)
        # (send time, sequence number, datagram); the sequence keeps FIFO order on ties
        self._queue: list[tuple[float, int, bytes]] = []
        self._sequence = 0
        # the held-back datagram: (release time by age, its copies)
        self._held: tuple[float, list[bytes]] | None = None

    @property
    def pending(self) -> int:
        return len(self._queue) + (len(self._held[1]) if self._held else 0)

    def _enqueue(self, datagram: bytes, due: float) -> None:
        if len(self._queue) >= self.max_queue:
            self.counters["overflow"] += 1
            return
        heapq.heappush(self._queue, (due, self._sequence, datagram))
        self._sequence += 1

    def push(self, datagram: bytes, now: float) -> Decision:
        """Take one received datagram; returns what was decided for it."""
        self.counters["received"] += 1
        decision = decide(self.rng, self.impairments)
        if decision.drop:
            self.counters["dropped"] += 1
            return decision
        copies = [datagram, datagram] if decision.duplicate else [datagram]
        self.counters["duplicated"] += len(copies) - 1
        if decision.hold and self._held is None:
            self._held = (now + self.max_hold_s, copies)
            return decision
        due = now + decision.delay_s
        for copy in copies:
            self._enqueue(copy, due)
        if self._held is not None:  # the held one goes right after this one
            _, held = self._held
            self._held = None
            self.counters["reordered"] += 1
            for copy in held:
                self._enqueue(copy, due)
        return decision

    def next_due(self) -> float | None:
        times = [self._queue[0][0]] if self._queue else []
        if self._held is not None:
            times.append(self._held[0])
        return min(times) if times else None

    def pop_due(self, now: float) -> list[bytes]:
        if self._held is not None and self._held[0] <= now:
            release, held = self._held
            self._held = None
            self.counters["held_expired"] += 1
            for copy in held:
                self._enqueue(copy, release)
        out = []
        while self._queue and self._queue[0][0] <= now:
            out.append(heapq.heappop(self._queue)[2])
        return out

    def discard_pending(self) -> int:
        """Forget what waits (at stop); returns how many datagrams that was."""
        count = self.pending
        self._queue.clear()
        self._held = None
        return count


# --------------------------------------------------------------------------- addresses


def loopback_address(address: tuple[str, int], what: str) -> tuple[str, int]:
    """``(host, port)`` checked to be an IPv4 loopback address (127.0.0.0/8 or localhost)
    with a port in 0..65535; ValueError with a clear message otherwise."""
    try:
        host, port = address
    except (TypeError, ValueError):
        raise ValueError(f"{what}: expected (host, port), got {address!r}") from None
    host = "127.0.0.1" if host in ("", "localhost") else str(host)
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        raise ValueError(f"{what}: {host!r} is not an IP address; the lossy proxy is "
                         "loopback only (127.0.0.0/8 or localhost)") from None
    if not (ip.version == 4 and ip.is_loopback):
        raise ValueError(f"{what}: {host} is not a loopback address; the lossy proxy is "
                         "loopback only (127.0.0.0/8 or localhost)")
    if not (isinstance(port, int) and 0 <= port <= 65535):
        raise ValueError(f"{what}: port must be an integer in 0..65535, got {port!r}")
    return host, port


def parse_address(text: str, what: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep:
        raise ValueError(f"{what}: expected HOST:PORT, got {text!r}")
    try:
        port_number = int(port)
    except ValueError:
        raise ValueError(f"{what}: bad port in {text!r}") from None
    return loopback_address((host, port_number), what)


# --------------------------------------------------------------------------- the shell


class LossyProxy:
    """The proxy as a background thread. ``forward`` impairs client -> upstream ("up"),
    ``backward`` upstream -> client ("down"; default: the same as ``forward``).

    ``address`` (after ``start()``, or at once: the socket is bound in ``__init__``) is the
    address clients send to. ``counters()`` is a consistent snapshot at any time."""

    def __init__(self, upstream: tuple[str, int], *,
                 listen: tuple[str, int] = ("127.0.0.1", 0),
                 forward: Impairments = Impairments(),
                 backward: Impairments | None = None, seed: int | None = None,
                 max_queue: int = DEFAULT_MAX_QUEUE,
                 max_hold_s: float = DEFAULT_MAX_HOLD_S):
        self.upstream = loopback_address(upstream, "upstream")
        if self.upstream[1] == 0:
            raise ValueError("upstream: port 0 is not an address to send to")
        listen = loopback_address(listen, "listen")
        up_rng, down_rng = (np.random.default_rng(s)
                            for s in np.random.SeedSequence(seed).spawn(2))
        self.seed = seed
        self.directions = {
            "up": ImpairedDirection(forward, up_rng, max_queue=max_queue,
                                    max_hold_s=max_hold_s, direction="up"),
            "down": ImpairedDirection(forward if backward is None else backward, down_rng,
                                      max_queue=max_queue, max_hold_s=max_hold_s,
                                      direction="down")}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.client: tuple[str, int] | None = None
        self.error: BaseException | None = None
        self._listen = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._listen.bind(listen)
            self._out.bind(("127.0.0.1", 0))
        except OSError:
            self._listen.close()
            self._out.close()
            raise
        for s in (self._listen, self._out):
            s.setblocking(False)

    @property
    def address(self) -> tuple[str, int]:
        return self._listen.getsockname()

    def counters(self) -> dict:
        """``{"up": {...}, "down": {...}}``: a snapshot taken under the loop's lock."""
        with self._lock:
            return {name: {**d.counters, "pending": d.pending}
                    for name, d in self.directions.items()}

    # ---- lifetime

    def start(self) -> LossyProxy:
        if self._thread is not None:
            raise RuntimeError("the proxy is already started")
        self._thread = threading.Thread(target=self._run, name="lossy-proxy", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> dict:
        """Stop the thread, close the sockets; returns the final counters (what was still
        waiting is discarded and left in ``pending``)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self._listen.close()
        self._out.close()
        return self.counters()

    def __enter__(self) -> LossyProxy:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # ---- the loop

    def _run(self) -> None:
        selector = selectors.DefaultSelector()
        selector.register(self._listen, selectors.EVENT_READ, "up")
        selector.register(self._out, selectors.EVENT_READ, "down")
        try:
            while not self._stop.is_set():
                with self._lock:
                    dues = [d.next_due() for d in self.directions.values()]
                dues = [t for t in dues if t is not None]
                wait = POLL_S if not dues else min(POLL_S, max(0.0, min(dues)
                                                                - time.monotonic()))
                events = selector.select(wait)
                with self._lock:
                    for key, _ in events:
                        self._receive(key.fileobj, key.data)
                    self._send_due(time.monotonic())
        except BaseException as exc:  # noqa: BLE001 - kept for the owner, then re-raised
            self.error = exc
            raise
        finally:
            selector.close()

    def _receive(self, sock: socket.socket, direction: str) -> None:
        """Read everything waiting on ``sock`` (bounded by what the kernel holds)."""
        impaired = self.directions[direction]
        while True:
            try:
                data, source = sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # an ICMP error reported on the socket: nothing was read
                continue
            if direction == "up":
                self.client = source
            elif source[:2] != self.upstream:
                impaired.counters["foreign"] += 1
                continue
            impaired.push(data, time.monotonic())

    def _send_due(self, now: float) -> None:
        for direction, impaired in self.directions.items():
            for data in impaired.pop_due(now):
                if direction == "up":
                    sock, target = self._out, self.upstream
                else:
                    sock, target = self._listen, self.client
                    if target is None:
                        impaired.counters["no_client"] += 1
                        continue
                try:
                    sock.sendto(data, target)
                except OSError:  # a full buffer or an ICMP error: counted, not retried
                    impaired.counters["send_errors"] += 1
                else:
                    impaired.counters["forwarded"] += 1


# --------------------------------------------------------------------------- command line


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="lossy_proxy", description="a lossy UDP proxy, loopback only and bounded: "
        "forwards datagrams from clients to --upstream and the replies back to the last "
        "client, dropping, duplicating, reordering and delaying them (seeded), and prints "
        "its counters as JSON at exit")
    p.add_argument("--listen", default="127.0.0.1:0",
                   help="local address clients send to (port 0: the OS chooses)")
    p.add_argument("--upstream", required=True, help="where client datagrams go (HOST:PORT)")
    p.add_argument("--loss", type=float, default=0.0, help="drop probability per datagram")
    p.add_argument("--dup", type=float, default=0.0, help="duplication probability")
    p.add_argument("--reorder", type=float, default=0.0,
                   help="probability to hold a datagram back behind the next one")
    p.add_argument("--delay-ms", type=float, default=0.0, help="fixed delay, ms")
    p.add_argument("--jitter-ms", type=float, default=0.0, help="extra delay U(0, J), ms")
    p.add_argument("--only", choices=("up", "down"), default=None,
                   help="impair one direction only (up: client -> upstream)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--max-queue", type=int, default=DEFAULT_MAX_QUEUE)
    p.add_argument("--max-hold-ms", type=float, default=DEFAULT_MAX_HOLD_S * 1e3)
    p.add_argument("--duration", type=float, default=None,
                   help="stop after this many seconds (default: on SIGINT/SIGTERM)")
    args = p.parse_args(argv)
    try:
        impairments = Impairments(loss=args.loss, duplicate=args.dup, reorder=args.reorder,
                                  delay_s=args.delay_ms / 1e3, jitter_s=args.jitter_ms / 1e3)
        clean = Impairments()
        forward = clean if args.only == "down" else impairments
        backward = clean if args.only == "up" else impairments
        if args.duration is not None and not (math.isfinite(args.duration)
                                              and args.duration > 0):
            raise ValueError(f"--duration must be a positive number, got {args.duration}")
        proxy = LossyProxy(parse_address(args.upstream, "--upstream"),
                           listen=parse_address(args.listen, "--listen"), forward=forward,
                           backward=backward, seed=args.seed, max_queue=args.max_queue,
                           max_hold_s=args.max_hold_ms / 1e3)
    except (ValueError, OSError) as exc:
        print(f"lossy_proxy: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def on_signal(_signum, _frame):
        stop.set()

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, on_signal)
    host, port = proxy.address
    with proxy:
        print(f"listening on {host}:{port} -> upstream {proxy.upstream[0]}:"
              f"{proxy.upstream[1]}", flush=True)
        deadline = math.inf if args.duration is None else time.monotonic() + args.duration
        while not stop.is_set() and time.monotonic() < deadline and proxy.error is None:
            stop.wait(min(0.2, max(0.0, deadline - time.monotonic())))
    print(json.dumps({"seed": args.seed, **proxy.counters()}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
