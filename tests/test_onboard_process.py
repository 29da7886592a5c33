"""The flight computer as a real process over loopback UDP, and its core on bad input."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import time

import numpy as np
import pytest

from hfv.demo import free_udp_port
from hfv.sim import simulate
from hil import wire
from hil.link import MavEndpoint
from hil.measurements import ImuSample, SensorFrame
from hil.mission import Mission
from hil.scenario import load_scenario
from onboard.flight_computer import STATUS_HOLD, FlightComputer

pytestmark = pytest.mark.loopback


def _run_pair(tmp_path, duration: float, onboard_args=(), ground_port=None):
    hil_port, cmd_port, onboard_port = free_udp_port(), free_udp_port(), free_udp_port()
    ground_port = ground_port or free_udp_port()
    summary = tmp_path / f"plant-{hil_port}.json"
    plant = subprocess.Popen([sys.executable, "-m", "hil", "--quiet", "--duration", str(duration),
                              "--hil-bind", f"127.0.0.1:{hil_port}",
                              "--cmd-bind", f"127.0.0.1:{cmd_port}", "--summary", str(summary),
                              "--connect-timeout", "30"])
    onboard = subprocess.Popen([sys.executable, "-m", "onboard", "--idle-timeout", "2",
                                "--plant", f"127.0.0.1:{hil_port}",
                                "--bind", f"127.0.0.1:{onboard_port}",
                                "--ground", f"127.0.0.1:{ground_port}", *onboard_args],
                               stderr=subprocess.PIPE, text=True)
    return plant, onboard, summary, onboard_port


def _finish(plant, onboard, summary_path):
    try:
        assert plant.wait(timeout=300) == 0
        _, err = onboard.communicate(timeout=60)
    finally:
        for p in (plant, onboard):
            if p.poll() is None:
                p.kill()
    assert onboard.returncode == 0, err
    return json.loads(summary_path.read_text()), json.loads(err.strip().splitlines()[-1])


def test_lockstep_over_udp_flies_the_same_trajectory_as_hfv_sim(tmp_path):
    plant, onboard, path, _ = _run_pair(tmp_path, 1.5)
    summary, onboard_summary = _finish(plant, onboard, path)
    assert summary["counters"]["answers"] == 375 and onboard_summary["bad_frames"] == 0
    scenario = dataclasses.replace(load_scenario("paper"), duration_s=1.5)
    in_process = simulate(scenario, "dt-mpsp")
    assert summary["final_state"] == in_process["final_state"]


def test_telemetry_reaches_the_ground_and_a_foreign_bad_frame_is_ignored(tmp_path):
    """A frame from another address than its plant's is never answered nor fused (counted
    in foreign; a bad frame from the plant itself is held: test_hil_robustness.py)."""
    ground_port = free_udp_port()
    with MavEndpoint(wire.GROUND, bind=("127.0.0.1", ground_port)) as ground:
        plant, onboard, path, onboard_port = _run_pair(tmp_path, 2.0, ground_port=ground_port)
        seen: dict[str, int] = {}
        # a frame with a NaN in a field marked fresh, from a foreign address
        bad = wire.mavlink.MAVLink_hil_sensor_message(
            4_000, float("nan"), 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 0)
        with MavEndpoint(wire.PLANT, bind=("127.0.0.1", 0),
                         remote=("127.0.0.1", onboard_port)) as attacker:
            deadline = time.monotonic() + 60
            while plant.poll() is None and time.monotonic() < deadline:
                for msg in ground.poll(0.1):
                    seen[msg.get_type()] = seen.get(msg.get_type(), 0) + 1
                    if msg.get_type() == "DEBUG_FLOAT_ARRAY" and "bad" not in seen:
                        attacker.send(bad)
                        seen["bad"] = 1
        summary, onboard_summary = _finish(plant, onboard, path)
    assert seen.get("HEARTBEAT", 0) >= 1
    assert seen.get("DEBUG_FLOAT_ARRAY", 0) >= 50  # "onboard" telemetry at 50 Hz
    assert seen.get("NAMED_VALUE_FLOAT", 0) >= 14  # the twin's coefficients for stock GCSs
    assert seen.get("HIL_SENSOR", 0) >= 400  # forwarded measured data
    assert seen.get("HIL_ACTUATOR_CONTROLS", 0) >= 400  # and the commands
    assert onboard_summary["bad_frames"] == 0 and onboard_summary["hil_link"]["foreign"] >= 1
    assert summary["counters"]["missing"] == 0


def test_onboard_refuses_a_bad_configuration(tmp_path):
    out = subprocess.run([sys.executable, "-m", "onboard", "--controller", "oracle-mpsp"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "--oracle" in out.stderr
    bad = tmp_path / "mission.json"
    bad.write_text(json.dumps({"name": "x", "duration_s": 1.0}))
    out = subprocess.run([sys.executable, "-m", "onboard", "--mission", str(bad)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "mission" in out.stderr


def test_core_holds_its_command_when_navigation_stops():
    """Missing streams: without navigation the estimate goes stale and the flight computer
    holds its last command and says so."""
    computer = FlightComputer(Mission("paper", 30.0))
    imu = lambda t: ImuSample(t, np.array([0.92, 0.0, -32.15]), np.zeros(3))  # noqa: E731
    statuses = []
    for k in range(200):
        t = k * 4000
        statuses.append(computer.step(SensorFrame(t_us=t, imu=imu(t))))
    assert computer.telemetry.status & STATUS_HOLD
    assert computer.counters.holds > 0
    phi, de = computer.command
    assert np.isfinite(phi) and np.isfinite(de)


def test_each_answer_is_the_command_of_the_frames_before_it_one_frame_of_latency():
    """The answer to a frame is computed before the frame is looked at (docs/protocol.md §5,
    command latency): it is the command left by the updates of the frames before it, so a
    command computed at a control frame is first answered to the next frame; step() is
    answer() then update(), the process's order; planning one frame ahead is an option."""
    from hil.plant import Plant

    scenario = dataclasses.replace(load_scenario("paper"), duration_s=0.2)
    plant = Plant(scenario, apply_scheduled_faults=False)
    computer = FlightComputer(Mission.of(scenario), vehicle=plant.published)
    twin = FlightComputer(Mission.of(scenario), vehicle=plant.published)
    changed_after_update = []
    while not plant.finished:
        frame = wire.decode_sensor_frame(wire.encode_sensor_frame(plant.sense()))
        in_force = computer.command
        answer = computer.answer(frame.t_us)
        assert (answer.t_us, answer.phi, answer.elevator) == (frame.t_us, *in_force)
        updates = computer.counters.control_updates
        computer.update(frame)
        if computer.counters.control_updates > updates:  # a control frame: k mod 5 = 0
            assert frame.t_us % 20_000 == 0
            changed_after_update.append(computer.command != in_force)
            assert computer._last_info["predicted_ahead_s"] == 0.0  # planned from now
        assert twin.step(frame) == answer  # the in-process sequence is the same
        plant.step(answer)
    assert computer.counters.control_updates == 10 and any(changed_after_update)
    # with the compensation, the controller plans one frame ahead
    ahead = FlightComputer(Mission.of(scenario), dataclasses.replace(
        computer.config, compensate_latency=True), vehicle=plant.published)
    ahead.step(wire.decode_sensor_frame(wire.encode_sensor_frame(
        Plant(scenario, apply_scheduled_faults=False).sense())))
    assert ahead._last_info["predicted_ahead_s"] == pytest.approx(0.004)


def test_the_onboard_summary_reports_answer_latency_and_frame_work(tmp_path):
    out = tmp_path / "onboard.json"
    plant, onboard, path, _ = _run_pair(tmp_path, 0.5, onboard_args=("--summary", str(out)))
    summary, onboard_summary = _finish(plant, onboard, path)
    written = json.loads(out.read_text())
    assert written["answers"] == summary["counters"]["answers"] == 125
    for key in ("answer_latency_ms", "frame_work_ms"):
        assert set(written[key]) == {"p50", "p99", "max"}
        assert 0.0 <= written[key]["p50"] <= written[key]["max"]
    assert written["queued_frames"] >= 0
    # the cyclic garbage collector ran only after a frame's work (hil.pacing)
    assert written["gc"]["other_collections"] == [0, 0, 0]
    assert written["gc"]["frozen_objects"] > 0
    assert len(written["gc"]["idle_collections"]) == 3
    assert written["scheduling"] == "normal (SCHED_OTHER)"  # --rt-priority: off by default
    assert set(summary["answer_wait_ms"]) == {"p50", "p99", "max"}


def test_telemetry_describes_the_last_control_update_when_read_later():
    """The telemetry is built when read (not at every control update), from what the last
    control update left: read frames later, it still carries that update's time, estimate
    and status, and it is the same object on every read until the next control update."""
    from hil.plant import Plant

    scenario = dataclasses.replace(load_scenario("paper"), duration_s=0.2)
    plant = Plant(scenario, apply_scheduled_faults=False)
    computer = FlightComputer(Mission.of(scenario), vehicle=plant.published)
    assert computer.telemetry is None
    control_estimate = None
    while not plant.finished:
        frame = wire.decode_sensor_frame(wire.encode_sensor_frame(plant.sense()))
        updates = computer.counters.control_updates
        plant.step(computer.step(frame))
        if computer.counters.control_updates != updates:
            control_estimate = computer.estimate
    assert computer._telemetry is None  # not built by the updates
    telemetry = computer.telemetry
    assert telemetry is computer.telemetry
    assert telemetry.t_us == control_estimate.t_us != computer.estimate.t_us
    assert telemetry.estimate[0] == control_estimate.h
    assert telemetry.status == computer._status


def test_onboard_refuses_a_bad_rt_priority():
    out = subprocess.run([sys.executable, "-m", "onboard", "--rt-priority", "-1"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "--rt-priority" in out.stderr
