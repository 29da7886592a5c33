"""The plant as a real process over loopback UDP, driven by a minimal test responder.

The plant runs in a subprocess (``python -m hil``); the responder and the test's ground
endpoint run in this process on their own OS-chosen ports, so tests can run in parallel.
"""

from __future__ import annotations

import json
import random
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from hfv.demo import free_udp_port
from hfv.responder import TrimHoldController, serve
from hil import wire
from hil.link import MavCodec, MavEndpoint, create_key_file
from hil.plant import Plant
from hil.scenario import load_scenario

pytestmark = pytest.mark.loopback


class PlantRun:
    """A plant subprocess plus a responder thread."""

    def __init__(self, tmp_path: Path, *plant_args: str, scenario: str = "paper",
                 delay_s: tuple[float, float] | None = None, answer: bool = True):
        self.hil_port, self.cmd_port = free_udp_port(), free_udp_port()
        self.summary_path = tmp_path / f"summary-{self.hil_port}.json"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "hil", "--scenario", scenario, "--quiet",
             "--hil-bind", f"127.0.0.1:{self.hil_port}",
             "--cmd-bind", f"127.0.0.1:{self.cmd_port}", "--summary", str(self.summary_path),
             "--connect-timeout", "20", *plant_args],
            stderr=subprocess.PIPE, text=True)
        controller = TrimHoldController(load_scenario(scenario))
        if delay_s is not None:
            rng = random.Random(5)
            inner = controller.command

            def slow(frame, inner=inner):
                time.sleep(rng.uniform(*delay_s))
                return inner(frame)

            controller.command = slow
        self.flying = threading.Event()  # set at the first frame answered
        inner_command = controller.command

        def command(frame, inner=inner_command):
            self.flying.set()
            return inner(frame)

        controller.command = command
        self.endpoint = MavEndpoint(wire.ONBOARD, bind=("127.0.0.1", 0),
                                    remote=("127.0.0.1", self.hil_port))
        self._stop = threading.Event()
        self.counts: dict = {}
        self.thread = threading.Thread(
            target=lambda: self.counts.update(serve(controller, self.endpoint,
                                                    stop=self._stop.is_set,
                                                    idle_timeout_s=2.0, answer=answer)),
            daemon=True)
        self.thread.start()

    def finish(self, timeout: float = 120.0) -> dict:
        try:
            _, err = self.proc.communicate(timeout=timeout)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
            self._stop.set()
            self.thread.join(timeout=10)
            self.endpoint.close()
        assert self.proc.returncode == 0, err
        return json.loads(self.summary_path.read_text())


def test_n_sensor_frames_give_n_steps(tmp_path):
    run = PlantRun(tmp_path, "--duration", "0.4")
    summary = run.finish()
    assert summary["frames"] == 100
    assert summary["counters"]["frames_sent"] == 100
    assert summary["counters"]["answers"] == 100
    assert summary["counters"]["missing"] == 0 and summary["counters"]["late"] == 0
    assert run.counts["frames"] == 100 and run.counts["answers"] == 100
    assert summary["sim_time_s"] == pytest.approx(0.4)


def _in_process_flight(duration_s: float) -> np.ndarray:
    """The same flight without sockets: the same codec on both sides, the same controller."""
    import dataclasses

    scenario = dataclasses.replace(load_scenario("paper"), duration_s=duration_s)
    plant, controller = Plant(scenario), TrimHoldController(scenario)
    plant_codec, fc_codec = MavCodec(wire.PLANT), MavCodec(wire.ONBOARD)
    while not plant.finished:
        datagram = b"".join(plant_codec.pack(m) for m in wire.encode_sensor_frame(plant.sense()))
        frame = wire.decode_sensor_frame(fc_codec.unpack(datagram))
        answer = fc_codec.pack(wire.encode_actuator_command(controller.command(frame)))
        plant.step(wire.decode_actuator_command(plant_codec.unpack(answer)[0]))
    return plant.truth().state


def test_lockstep_gives_the_same_flight_at_any_speed(tmp_path):
    """A fast and a slow (0-6 ms per answer, beyond the 4 ms frame) flight computer fly the
    same trajectory, bit for bit, and the same as the flight without sockets."""
    fast = PlantRun(tmp_path, "--duration", "1.2").finish()
    slow = PlantRun(tmp_path, "--duration", "1.2", delay_s=(0.0, 0.006)).finish()
    assert fast["counters"]["answers"] == slow["counters"]["answers"] == 300
    assert slow["wall_time_s"] > fast["wall_time_s"]
    assert fast["final_state"] == slow["final_state"]
    np.testing.assert_array_equal(np.array(fast["final_state"]), _in_process_flight(1.2))


def test_lockstep_without_answers_retransmits_then_the_watchdog_ends_the_flight(tmp_path):
    """Lockstep never steps a frame without its answer: the frame is sent again (the same
    bytes) every --retransmit-after, and the watchdog ends the flight with its reason and
    exit 3 (it used to freewheel: a missing answer per --lockstep-timeout)."""
    run = PlantRun(tmp_path, "--duration", "0.2", "--watchdog", "0.5",
                   "--retransmit-after", "0.02", answer=False)
    try:
        _, err = run.proc.communicate(timeout=120)
    finally:
        run._stop.set()
        run.thread.join(timeout=10)
        run.endpoint.close()
    assert run.proc.returncode == 3, err
    assert "watchdog: no answer to the frame at t=0.000s" in err
    summary = json.loads(run.summary_path.read_text())
    assert summary["frames"] == 0 and summary["counters"]["missing"] == 0
    assert summary["counters"]["retransmitted"] >= 5
    assert summary["failure"].startswith("watchdog")
    assert run.counts["frames"] >= 6  # the responder saw the frame and its retransmissions


def test_realtime_without_answers_counts_them_missing_and_goes_on(tmp_path):
    run = PlantRun(tmp_path, "--duration", "0.2", "--realtime", answer=False)
    summary = run.finish()
    assert summary["frames"] == 50
    assert summary["counters"]["missing"] == 50
    assert summary["counters"]["answers"] == 0


def test_garbage_and_bad_controls_are_survived_and_counted(tmp_path):
    # ~1 ms per answer: a 2 s flight lasts 2 s or more of wall time, long enough to attack
    run = PlantRun(tmp_path, "--duration", "2.0", delay_s=(0.001, 0.001))
    rng = np.random.default_rng(0)
    good = MavCodec(wire.ONBOARD)
    bad_controls = wire.mavlink.MAVLink_hil_actuator_controls_message(
        0, [float("nan")] + [0.0] * 15, 0, 1)
    with MavEndpoint(wire.ONBOARD, bind=("127.0.0.1", 0),
                     remote=("127.0.0.1", run.hil_port)) as attacker:
        assert run.flying.wait(60)  # the plant is bound and flying
        raw = attacker._sock  # the test sends raw bytes: garbage, truncated, bad CRC
        packet = bytearray(good.pack(wire.encode_heartbeat(wire.ONBOARD)))
        packet[-1] ^= 0xFF
        for datagram in (bytes(rng.integers(0, 256, 40, dtype=np.uint8)), b"\xfd\x09",
                         bytes(packet)):
            raw.sendto(datagram, ("127.0.0.1", run.hil_port))
        attacker.send(bad_controls)  # from a foreign address: ignored, counted
        # the same from the flight computer's own address: refused by the decoder
        run.endpoint._sock.sendto(good.pack(bad_controls), ("127.0.0.1", run.hil_port))
        summary = run.finish()
    assert summary["frames"] == 500 and summary["counters"]["missing"] == 0
    assert summary["counters"]["answers"] == 500
    assert summary["hil_link"]["malformed"] >= 2
    assert summary["hil_link"]["bad_crc"] >= 1
    assert summary["hil_link"]["foreign"] == 1  # the attacker's NaN control
    assert summary["counters"]["rejected"] >= 1  # the peer's NaN control


def _ground(run: PlantRun, key: bytes | None) -> MavEndpoint:
    return MavEndpoint(wire.GROUND, bind=("127.0.0.1", 0), remote=("127.0.0.1", run.cmd_port),
                       key=key, link_id=wire.COMMAND_LINK_ID)


def _send_and_wait_ack(ground: MavEndpoint, command, timeout_s: float = 10.0):
    """Send until acknowledged (the plant may still be starting: UDP loses the first ones)."""
    deadline = time.monotonic() + timeout_s
    truths = []
    resend = 0.0
    while time.monotonic() < deadline:
        if time.monotonic() >= resend:
            ground.send(wire.encode_fault_command(command))
            resend = time.monotonic() + 0.5
        for msg in ground.poll(0.1):
            if msg.get_type() == "COMMAND_ACK":
                return wire.decode_command_ack(msg)[1], truths
            if msg.get_type() == "DEBUG_FLOAT_ARRAY":
                truths.append(wire.decode_truth(msg))
    return None, truths


def test_unsigned_command_denied_signed_accepted_and_applied(tmp_path):
    key_file = tmp_path / "command.key"
    key = create_key_file(key_file)
    run = PlantRun(tmp_path, "--duration", "12", "--scenario", "paper", "--no-scenario-faults",
                   "--enable-injection", "--key-file", str(key_file),
                   delay_s=(0.001, 0.001))  # keep the flight slow enough to talk to
    try:
        with _ground(run, None) as stranger:
            result, _ = _send_and_wait_ack(stranger, wire.airframe_damage(0.6))
            assert result == wire.MAV_RESULT_DENIED
        with _ground(run, bytes(32)) as wrong_key:
            # the plant signs its DENIED with the real key, so this endpoint refuses it as
            # a bad signature (it cannot trust the plant either); it can still read it
            wrong_key.send(wire.encode_fault_command(wire.airframe_damage(0.6)))
            deadline, refused = time.monotonic() + 10, []
            while time.monotonic() < deadline and not refused:
                wrong_key.poll(0.2)
                refused = [m for _, m, _ in wrong_key.take_refused()
                           if m.get_type() == "COMMAND_ACK"]
            assert refused and refused[0].result == wire.MAV_RESULT_DENIED
        with _ground(run, key) as ground:
            result, truths = _send_and_wait_ack(ground, wire.airframe_damage(0.6))
            assert result == wire.MAV_RESULT_ACCEPTED
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline:
                for msg in ground.poll(0.1):
                    if msg.get_type() == "DEBUG_FLOAT_ARRAY":
                        truths.append(wire.decode_truth(msg))
                if truths and np.allclose(truths[-1].aero, 0.6 * truths[0].aero, rtol=1e-6):
                    break
            from hil.parameters import nominal

            np.testing.assert_allclose(truths[-1].aero, 0.6 * nominal().aero.as_array(),
                                       rtol=1e-6)
    finally:
        run.proc.terminate()
        summary = run.finish()
    c = summary["counters"]
    assert c["commands_accepted"] == 1 and c["commands_denied"] == 2
    assert summary["command_link"]["unsigned_rejected"] >= 1
    assert summary["command_link"]["bad_signature"] >= 1
    assert [f["unit"] for f in summary["faults_applied"]] == ["airframe"]


def test_injection_disabled_is_denied(tmp_path):
    key_file = tmp_path / "command.key"
    key = create_key_file(key_file)
    run = PlantRun(tmp_path, "--duration", "8", "--key-file", str(key_file),
                   "--no-scenario-faults", delay_s=(0.001, 0.001))
    try:
        with _ground(run, key) as ground:
            result, _ = _send_and_wait_ack(ground, wire.airframe_damage(0.6))
        assert result == wire.MAV_RESULT_DENIED
    finally:
        run.proc.terminate()
        summary = run.finish()
    assert summary["faults_applied"] == []


def test_injection_without_key_refuses_to_start(tmp_path):
    out = subprocess.run([sys.executable, "-m", "hil", "--enable-injection",
                          "--hil-bind", "127.0.0.1:0", "--cmd-bind", "127.0.0.1:0"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "--key-file" in out.stderr


def test_bad_scenario_is_refused_with_the_field_named(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("seed = 1\nduration_s = -3\n")
    out = subprocess.run([sys.executable, "-m", "hil", "--scenario", str(bad)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "duration_s" in out.stderr


def test_realtime_mode_paces_by_the_wall_clock(tmp_path):
    """At speed 2, 1 s of flight cannot take less than 0.498 s of wall time (its last frame,
    at 0.996 s, is sent no earlier than 0.498 s after frame 0); the plant reports how far behind
    the wall clock it fell (a figure, not an assertion on speed)."""
    summary = PlantRun(tmp_path, "--duration", "1.0", "--realtime", "--speed", "2").finish()
    assert summary["frames"] == 250
    assert summary["wall_time_s"] >= 249 * 0.004 / 2
    assert summary["counters"]["freewheel_frames"] == 0
    assert summary["counters"]["answers"] + summary["counters"]["missing"] == 250
    assert summary["counters"]["worst_lag_s"] >= 0.0
    # every paced frame's lag is reported, the worst being worst_lag_s
    assert summary["lag_ms"]["max"] == pytest.approx(summary["counters"]["worst_lag_s"] * 1e3)
    assert 0.0 <= summary["lag_ms"]["p50"] <= summary["lag_ms"]["max"]
    # ... and counted by how late it went out (hil.pacing.LagHistogram)
    assert sum(summary["lag_histogram"].values()) == 250
    # the cyclic garbage collector ran only in the loop's idle time (hil.pacing)
    assert summary["gc"]["other_collections"] == [0, 0, 0]
    assert summary["gc"]["frozen_objects"] > 0
    if summary["counters"]["answers"]:
        assert set(summary["answer_wait_ms"]) == {"p50", "p99", "max"}
    # the tracking error is sampled at the truth stream's 50 Hz, as hfv sim samples it
    assert sum(p["samples"] for p in summary["tracking"].values()) == 50


def test_bad_speed_is_refused(tmp_path):
    out = subprocess.run([sys.executable, "-m", "hil", "--realtime", "--speed", "0",
                          "--hil-bind", "127.0.0.1:0", "--cmd-bind", "127.0.0.1:0"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "--speed" in out.stderr


def test_unhandled_commands_are_acked_each_time_explained_once_and_long_text_is_chunked(
        tmp_path):
    """A GCS repeating a command the plant does not handle gets its UNSUPPORTED every time and
    one STATUSTEXT, not one per request; a reason over 50 bytes arrives whole, in chunks."""
    key_file = tmp_path / "command.key"
    key = create_key_file(key_file)
    run = PlantRun(tmp_path, "--duration", "8", "--key-file", str(key_file),
                   "--enable-injection", "--no-scenario-faults", delay_s=(0.001, 0.001))
    mavlink = wire.mavlink
    request = mavlink.MAVLink_command_long_message(
        1, 25, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
    invalid = mavlink.MAVLink_command_long_message(  # unit 7.5: not an integer
        1, 25, wire.MAV_CMD_INJECT_FAILURE, 0, 7.5, 0, 0, 0, 0, 0, 0)
    acks, texts = [], []
    try:
        with _ground(run, key) as ground:
            deadline = time.monotonic() + 60  # hang guard: resend until the plant listens
            while time.monotonic() < deadline and not acks:
                ground.send(request)
                for msg in ground.poll(0.5):
                    if msg.get_type() == "COMMAND_ACK":
                        acks.append(msg.result)
                    elif msg.get_type() == "STATUSTEXT":
                        texts.append(msg)
            for _ in range(2):
                ground.send(request)
            ground.send(invalid)
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and wire.MAV_RESULT_DENIED not in acks:
                for msg in ground.poll(0.2):
                    if msg.get_type() == "COMMAND_ACK":
                        acks.append(msg.result)
                    elif msg.get_type() == "STATUSTEXT":
                        texts.append(msg)
            for msg in ground.poll(0.5):  # the last chunks, if not in the ACK's datagram
                if msg.get_type() == "STATUSTEXT":
                    texts.append(msg)
    finally:
        run.proc.terminate()
        run.finish()
    assert acks[:-1] == [wire.MAV_RESULT_UNSUPPORTED] * (len(acks) - 1)
    assert len(acks) >= 4 and acks[-1] == wire.MAV_RESULT_DENIED
    unhandled = [m for m in texts if "not handled" in m.text]
    assert len(unhandled) == 1
    chunks = [m for m in texts if m.id != 0]
    assert len(chunks) >= 2 and {m.id for m in chunks} == {chunks[0].id}
    assert [m.chunk_seq for m in chunks] == list(range(len(chunks)))
    whole = "".join(m.text for m in chunks)
    assert whole.startswith("invalid parameters:") and len(whole) > 50


def test_rt_priority_runs_under_sched_fifo_or_says_why_not(tmp_path):
    """--rt-priority N: SCHED_FIFO N when permitted; otherwise the plant says so (stderr,
    even with --quiet, and the summary's ``scheduling``) and flies at normal priority."""
    run = PlantRun(tmp_path, "--duration", "0.2", "--rt-priority", "1")
    _, err = run.proc.communicate(timeout=120)
    run._stop.set()
    run.thread.join(timeout=10)
    run.endpoint.close()
    assert run.proc.returncode == 0, err
    summary = json.loads(run.summary_path.read_text())
    assert summary["frames"] == 50
    assert summary["scheduling"] == "SCHED_FIFO 1" or (
        summary["scheduling"].startswith("normal:") and "--rt-priority 1: normal:" in err)


def test_default_scheduling_is_normal_and_a_bad_rt_priority_is_refused(tmp_path):
    summary = PlantRun(tmp_path, "--duration", "0.1").finish()
    assert summary["scheduling"] == "normal (SCHED_OTHER)"
    out = subprocess.run([sys.executable, "-m", "hil", "--rt-priority", "100"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "--rt-priority" in out.stderr
