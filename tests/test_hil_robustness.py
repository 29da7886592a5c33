"""The HIL link against forged input, loss and restarts (issue 12), on real processes and
sockets over loopback: docs/protocol.md §5, §6 and §10.

* a flight computer driven by a test plant (real frames of :class:`hil.plant.Plant`, one
  datagram each, as the plant sends them) survives the issue's datagrams: a HIL_SENSOR
  stamped 2^64 − 1 µs from a foreign address, one stamped 11.996 s from its own plant, 50 stray
  ODOMETRY, a retransmitted frame; it forwards the plant's whole stream to the ground;
* lockstep through a lossy link (20 % loss, 2 % duplication, 2 % reordering, seeded) flies
  the same flight as ``hfv sim``, bit for bit;
* a killed flight computer is reported and a restarted one rejoins; a killed plant makes the
  flight computer and the ground station exit non-zero with a message.
"""

from __future__ import annotations

import dataclasses
import json
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from hfv.demo import free_udp_port
from hfv.sim import simulate
from hil import wire
from hil.link import MavEndpoint
from hil.mission import Mission
from hil.plant import Plant
from hil.scenario import load_scenario

pytestmark = pytest.mark.loopback

HANG_GUARD_S = 60.0  # wall-clock bound on any one wait: a hang guard, not a timing assert


def _scenario(duration_s: float):
    return dataclasses.replace(load_scenario("paper"), duration_s=duration_s)


def _onboard(plant_port: int, ground_port: int, tmp_path: Path, *extra: str,
             name: str = "onboard") -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "onboard", "--quiet", "--plant", f"127.0.0.1:{plant_port}",
         "--ground", f"127.0.0.1:{ground_port}", "--summary", str(tmp_path / f"{name}.json"),
         *extra], stderr=subprocess.PIPE, text=True)


def _stop(*procs) -> None:
    for proc in procs:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()


class TestPlant:
    """The plant's side of the HIL link, played by the test: the frames of a real
    :class:`Plant`, one datagram each, each waited for its answer; the answers stepped."""

    __test__ = False  # not a test class

    def __init__(self, duration_s: float):
        self.scenario = _scenario(duration_s)
        self.plant = Plant(self.scenario, apply_scheduled_faults=False)  # as hfv sim
        self.hil = MavEndpoint(wire.PLANT, bind=("127.0.0.1", 0))  # learns the FC's address
        self.answers: list = []

    def wait_for_heartbeat(self) -> None:
        deadline = time.monotonic() + HANG_GUARD_S
        while self.hil.remote is None:
            assert time.monotonic() < deadline, "the flight computer never said HEARTBEAT"
            self.hil.poll(0.1)

    def send_frame(self):
        frame = self.plant.sense()
        datagram = b"".join(self.hil.codec.pack(m) for m in wire.encode_sensor_frame(frame))
        self.hil.send_raw(datagram)
        return frame, datagram

    def answer_to(self, t_us: int):
        deadline = time.monotonic() + HANG_GUARD_S
        while time.monotonic() < deadline:
            for msg in self.hil.poll(0.05):
                if msg.get_type() == "HIL_ACTUATOR_CONTROLS" and msg.time_usec == t_us:
                    return msg
        raise AssertionError(f"no answer to the frame at {t_us} µs")

    def fly_one(self):
        frame, datagram = self.send_frame()
        answer = self.answer_to(frame.t_us)
        self.answers.append(answer)
        self.plant.step(wire.decode_actuator_command(answer))
        return frame, datagram, answer

    def end(self) -> None:
        over = wire.encode_heartbeat(wire.PLANT, system_status=wire.mavlink.MAV_STATE_POWEROFF)
        self.hil.send(over)

    def close(self) -> None:
        self.hil.close()


def _collect(endpoint: MavEndpoint, into: list, stop: threading.Event) -> threading.Thread:
    def run():
        while not stop.is_set():
            into.extend(endpoint.poll(0.05))

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


def test_forged_late_and_stray_frames_neither_crash_nor_freeze_the_flight_computer(tmp_path):
    """The issue's three datagrams, and a retransmission, during a 1.2 s flight flown by a
    test plant: the flight computer keeps flying the real frames, bit for bit as ``hfv sim``
    flies them, counts what it ignored, and forwards the plant's whole stream to the ground."""
    duration_s = 1.2
    mission = tmp_path / "mission.json"
    mission.write_text(json.dumps(Mission.of(_scenario(duration_s)).to_dict()))
    plant = TestPlant(duration_s)
    ground = MavEndpoint(wire.GROUND, bind=("127.0.0.1", 0))
    attacker = None
    seen: list = []
    stop = threading.Event()
    collector = _collect(ground, seen, stop)
    onboard = _onboard(plant.hil.port, ground.port, tmp_path, "--mission", str(mission),
                       "--idle-timeout", "5")
    sent_status: list[bytes] = []
    try:
        plant.wait_for_heartbeat()
        # the attacker aims at the flight computer, from another port
        attacker = MavEndpoint(wire.PLANT, bind=("127.0.0.1", 0), remote=plant.hil.remote)
        stray_odometry = None
        retransmitted = None
        while not plant.plant.finished:
            k = plant.plant.frame_index
            if k == 20:
                # (a) one HIL_SENSOR stamped 2^64 - 1 µs, from a foreign address
                attacker.send(wire.mavlink.MAVLink_hil_sensor_message(
                    2**64 - 1, 0.9, 0, -32.1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0))
            if k == 40:
                # (b) one HIL_SENSOR stamped 11.996 s, from the plant's own address
                plant.hil.send(wire.mavlink.MAVLink_hil_sensor_message(
                    11_996_000, 0.9, 0, -32.1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0))
            if k == 60 and stray_odometry is not None:
                # (c) 50 stray ODOMETRY datagrams: 25 foreign, 25 from the plant's address
                for i in range(50):
                    (attacker if i % 2 else plant.hil).send(stray_odometry)
            if k % 50 == 0:  # the plant's HEARTBEAT and counters, as it sends them
                status = [wire.encode_heartbeat(wire.PLANT),
                          wire.encode_named_int("ls_miss", 0, k * 4)]
                plant.hil.send_many(status)
                sent_status += [m.get_msgbuf() for m in status]
            frame, datagram, answer = plant.fly_one()
            if stray_odometry is None and frame.nav is not None:
                stray_odometry = wire.encode_odometry(frame.nav)
            if k == 80:
                # (d) the same frame again (a retransmission): the same answer, same bytes
                plant.hil.send_raw(datagram)
                again = plant.answer_to(frame.t_us)
                assert again.get_msgbuf() == answer.get_msgbuf()
                retransmitted = frame.t_us
        final_state = plant.plant.truth().state.tolist()
        # (e) a bad frame from the plant itself, at the next step: answered (a hold), said
        bad = wire.mavlink.MAVLink_hil_sensor_message(
            plant.plant.t_us, float("nan"), 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 0)
        plant.hil.send(bad)
        plant.answer_to(plant.plant.t_us)
        plant.end()
        _, err = onboard.communicate(timeout=HANG_GUARD_S)
        assert onboard.returncode == 0, err
        time.sleep(0.3)
    finally:
        stop.set()
        collector.join(5)
        _stop(onboard)
        for endpoint in (plant, ground, attacker):
            if endpoint is not None:
                endpoint.close()
    assert retransmitted is not None
    summary = json.loads((tmp_path / "onboard.json").read_text())
    assert summary["frames"] == summary["answers"] == 301
    assert summary["bad_frames"] == 1  # (e), held
    assert summary["control_updates"] == 60  # every 5th frame: the clock was never moved
    assert summary["bad_time"] == 1 and summary["retransmissions"] == 1
    assert summary["stray"] == 25
    assert summary["hil_link"]["foreign"] == 26
    # the flight is the one hfv sim flies
    assert final_state == simulate(_scenario(duration_s), "dt-mpsp")["final_state"]
    texts = [m.text for m in seen if m.get_type() == "STATUSTEXT"]
    assert any("bad frame held" in t for t in texts), texts
    assert any("ignored" in t for t in texts), texts  # (b), said to the ground
    # the ground got the plant's whole stream, byte for byte: HEARTBEAT and counters too
    forwarded = [bytes(m.get_msgbuf()) for m in seen if m.get_srcComponent()
                 == wire.PLANT.component_id and m.get_srcSystem() == wire.PLANT.system_id]
    for packet in sent_status:
        assert bytes(packet) in forwarded
    sensors = [m for m in seen if m.get_type() == "HIL_SENSOR"]
    assert len(sensors) == 301  # the retransmission is not forwarded twice


def test_the_flight_computer_exits_non_zero_when_its_plant_falls_silent(tmp_path):
    plant = TestPlant(10.0)
    ground = MavEndpoint(wire.GROUND, bind=("127.0.0.1", 0))
    onboard = _onboard(plant.hil.port, ground.port, tmp_path, "--idle-timeout", "1")
    try:
        plant.wait_for_heartbeat()
        for _ in range(25):
            plant.fly_one()
        _, err = onboard.communicate(timeout=HANG_GUARD_S)  # no end notice: silence
    finally:
        _stop(onboard)
        plant.close()
        ground.close()
    assert onboard.returncode == 3, err
    assert "the plant is lost" in err


# --------------------------------------------------------------------------- lossy link


class LossyShim:
    """A seeded lossy relay between the plant and the flight computer, for this test only
    (loopback): the flight computer is pointed at it, it forwards to the plant and back,
    dropping, duplicating and reordering (holding a datagram until after the next) datagrams
    in both directions."""

    def __init__(self, plant_port: int, loss: float, duplicate: float, reorder: float,
                 seed: int = 12):
        self.plant = ("127.0.0.1", plant_port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.rng = random.Random(seed)
        self.loss, self.duplicate, self.reorder = loss, duplicate, reorder
        self.counts = {"datagrams": 0, "dropped": 0, "duplicated": 0, "reordered": 0}
        self._held: dict = {}
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        onboard = None
        while not self._stop.is_set():
            try:
                data, source = self.sock.recvfrom(65_535)
            except TimeoutError:
                continue
            except OSError:
                return
            if source != self.plant:
                onboard = source
            target = onboard if source == self.plant else self.plant
            if target is None:
                continue
            self.counts["datagrams"] += 1
            draw = self.rng.random()
            if draw < self.loss:
                self.counts["dropped"] += 1
                continue
            copies = 2 if draw < self.loss + self.duplicate else 1
            self.counts["duplicated"] += copies - 1
            if self.rng.random() < self.reorder and target not in self._held:
                self._held[target] = data  # sent after the next datagram to the same side
                self.counts["reordered"] += 1
                continue
            for _ in range(copies):
                self.sock.sendto(data, target)
            held = self._held.pop(target, None)
            if held is not None:
                self.sock.sendto(held, target)

    def close(self) -> None:
        self._stop.set()
        self.thread.join(5)
        self.sock.close()


def _plant(tmp_path: Path, duration_s: float, *extra: str, name: str = "plant"):
    hil_port, cmd_port = free_udp_port(), free_udp_port()
    summary = tmp_path / f"{name}.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil", "--quiet", "--duration", str(duration_s),
         "--hil-bind", f"127.0.0.1:{hil_port}", "--cmd-bind", f"127.0.0.1:{cmd_port}",
         "--summary", str(summary), "--connect-timeout", "60", *extra],
        stderr=subprocess.PIPE, text=True)
    return proc, hil_port, cmd_port, summary


def test_lockstep_through_a_lossy_link_flies_the_clean_flight_bit_for_bit(tmp_path):
    """20 % loss, 2 % duplication, 2 % reordering, both ways: the plant retransmits each
    unanswered frame, the flight computer answers a retransmitted frame with the answer it
    gave, so the loss changes the wall time, not the trajectory (it used to abort the run)."""
    duration_s = 1.5
    proc, hil_port, _, summary_path = _plant(tmp_path, duration_s)
    shim = LossyShim(hil_port, loss=0.20, duplicate=0.02, reorder=0.02)
    ground = MavEndpoint(wire.GROUND, bind=("127.0.0.1", 0))
    onboard = _onboard(shim.port, ground.port, tmp_path, "--idle-timeout", "5")
    try:
        _, plant_err = proc.communicate(timeout=300)
        _, onboard_err = onboard.communicate(timeout=HANG_GUARD_S)
    finally:
        _stop(proc, onboard)
        shim.close()
        ground.close()
    assert proc.returncode == 0, plant_err
    assert onboard.returncode == 0, onboard_err
    summary = json.loads(summary_path.read_text())
    counters = summary["counters"]
    assert counters["answers"] == 375 and counters["missing"] == 0
    assert counters["retransmitted"] >= 20  # ~36 % of the frames lose a leg
    assert shim.counts["dropped"] >= 50
    onboard_summary = json.loads((tmp_path / "onboard.json").read_text())
    assert onboard_summary["frames"] == 375 and onboard_summary["retransmissions"] >= 10
    assert summary["final_state"] == simulate(_scenario(duration_s), "dt-mpsp")["final_state"]


# --------------------------------------------------------------------------- restarts


class _Lines:
    """A process's stderr lines as they come, with their arrival time."""

    def __init__(self, stream):
        self.lines: list[tuple[float, str]] = []
        self.thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self.thread.start()

    def _read(self, stream) -> None:
        for line in stream:
            self.lines.append((time.monotonic(), line.rstrip("\n")))

    def wait_for(self, text: str, timeout_s: float = HANG_GUARD_S) -> float:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for at, line in list(self.lines):
                if text in line:
                    return at
            time.sleep(0.02)
        raise AssertionError(f"no {text!r} in {self.lines}")


def test_a_killed_flight_computer_is_reported_and_a_restarted_one_rejoins(tmp_path):
    # the plant holds until the watchdog: leave a loaded machine time to start a new process
    proc, hil_port, cmd_port, summary_path = _plant(tmp_path, 20.0, "--watchdog", "120")
    ground = MavEndpoint(wire.GROUND, bind=("127.0.0.1", 0))
    plant_lines = _Lines(proc.stderr)
    seen: list = []
    stop = threading.Event()
    collector = _collect(ground, seen, stop)
    first = _onboard(hil_port, ground.port, tmp_path, "--idle-timeout", "5", name="first")
    second = None
    try:
        deadline = time.monotonic() + HANG_GUARD_S
        while sum(m.get_type() == "DEBUG_FLOAT_ARRAY" for m in seen) < 50:  # 1 s flown
            assert time.monotonic() < deadline and proc.poll() is None
            time.sleep(0.05)
        first.send_signal(signal.SIGKILL)
        first.wait()
        plant_lines.wait_for("flight computer lost")
        heard_before = len(seen)
        second = _onboard(hil_port, ground.port, tmp_path, "--idle-timeout", "5",
                          name="second")
        rejoined_at = plant_lines.wait_for("flight computer rejoined")
        _, onboard_err = second.communicate(timeout=HANG_GUARD_S * 2)
        proc.wait(timeout=HANG_GUARD_S)
    finally:
        stop.set()
        collector.join(5)
        _stop(proc, first, second)
        ground.close()
    assert proc.returncode == 0, plant_lines.lines
    assert second.returncode == 0, onboard_err
    summary = json.loads(summary_path.read_text())
    counters = summary["counters"]
    assert counters["peer_lost"] == 1 and counters["peer_rejoined"] == 1
    assert counters["missing"] == 0 and counters["answers"] == 5000
    # the second flight computer's first HEARTBEAT reached the ground when it started its
    # loop; the rejoin came after it (printed for the report, not asserted on wall time)
    new_heartbeats = [m for m in seen[heard_before:] if m.get_type() == "HEARTBEAT"
                      and m.get_srcSystem() == wire.ONBOARD.system_id
                      and m.get_srcComponent() == wire.ONBOARD.component_id]
    assert new_heartbeats
    print(f"rejoin: plant line at {rejoined_at:.3f}")


def test_a_killed_plant_makes_the_flight_computer_and_the_ground_exit_non_zero(tmp_path):
    ground_cmd, telemetry = free_udp_port(), free_udp_port()
    # a flight far longer than the test (killed once the log has grown): a 60 s lockstep flight
    # could end before a ground station slow to start under load had logged anything
    proc, hil_port, cmd_port, _ = _plant(tmp_path, 3600.0, "--ground", f"127.0.0.1:{ground_cmd}")
    tlog = tmp_path / "flight.tlog"
    ground = subprocess.Popen(
        [sys.executable, "-m", "ground", "listen", "--out", str(tlog), "--quiet",
         "--plant", f"127.0.0.1:{cmd_port}", "--cmd-bind", f"127.0.0.1:{ground_cmd}",
         "--telemetry-bind", f"127.0.0.1:{telemetry}", "--idle-timeout", "1"],
        stderr=subprocess.PIPE, text=True)
    onboard = _onboard(hil_port, telemetry, tmp_path, "--idle-timeout", "1")
    try:
        deadline = time.monotonic() + HANG_GUARD_S
        while not (tlog.exists() and tlog.stat().st_size > 50_000):
            assert time.monotonic() < deadline and proc.poll() is None
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        _, onboard_err = onboard.communicate(timeout=HANG_GUARD_S)
        _, ground_err = ground.communicate(timeout=HANG_GUARD_S)
    finally:
        _stop(proc, onboard, ground)
    assert onboard.returncode == 3 and "the plant is lost" in onboard_err
    assert ground.returncode == 3 and "the plant is lost" in ground_err


def test_a_plant_that_ends_normally_lets_both_exit_zero_at_once(tmp_path):
    ground_cmd, telemetry = free_udp_port(), free_udp_port()
    proc, hil_port, cmd_port, _ = _plant(tmp_path, 0.5, "--ground", f"127.0.0.1:{ground_cmd}")
    ground = subprocess.Popen(
        [sys.executable, "-m", "ground", "listen", "--out", str(tmp_path / "f.tlog"), "--quiet",
         "--plant", f"127.0.0.1:{cmd_port}", "--cmd-bind", f"127.0.0.1:{ground_cmd}",
         "--telemetry-bind", f"127.0.0.1:{telemetry}", "--idle-timeout", "30"],
        stderr=subprocess.PIPE, text=True)
    onboard = _onboard(hil_port, telemetry, tmp_path, "--idle-timeout", "30")
    try:
        proc.wait(timeout=HANG_GUARD_S)
        # far sooner than their 30 s idle timeouts: the plant said the flight is over
        _, onboard_err = onboard.communicate(timeout=20)
        _, ground_err = ground.communicate(timeout=20)
    finally:
        _stop(proc, onboard, ground)
    assert proc.returncode == 0
    assert onboard.returncode == 0, onboard_err
    assert ground.returncode == 0, ground_err
    summary = json.loads((tmp_path / "onboard.json").read_text())
    assert summary["plant_ended"]
