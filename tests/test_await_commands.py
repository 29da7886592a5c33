"""``hfv plant --await-commands N`` with ``hfv ground listen --release-at-start`` (what ``hfv
run`` does): the fault schedule is in the plant before frame 0, so a lockstep flight cannot
depend on when a command datagram arrives (docs/protocol.md §6; issue 12 §3: under load a
command released 2 s of simulation ahead arrived late and the fault applied at 7.26 s instead
of 6 s).
"""

import dataclasses
import time

import numpy as np
import pytest

from hil import wire
from hil.link import create_key_file
from tests.test_plant_process import PlantRun, _ground, _send_and_wait_ack

pytestmark = pytest.mark.loopback


def test_no_frame_flies_before_the_awaited_commands_then_the_fault_applies_on_time(tmp_path):
    """The command arrives 3 s of wall clock after a flight computer is there: a plain
    lockstep plant would have flown (and passed the fault's time) by then; this one waits,
    and applies the fault at exactly its activation time."""
    key_file = tmp_path / "command.key"
    key = create_key_file(key_file)
    run = PlantRun(tmp_path, "--duration", "1.0", "--no-scenario-faults", "--enable-injection",
                   "--key-file", str(key_file), "--await-commands", "1")
    try:
        with _ground(run, None) as stranger:  # a refused sender does not count
            result, _ = _send_and_wait_ack(stranger, wire.airframe_damage(0.6))
            assert result == wire.MAV_RESULT_DENIED
        time.sleep(3.0)
        assert not run.flying.is_set()  # no frame yet: the schedule is not in
        command = dataclasses.replace(wire.airframe_damage(0.6), activation_time_s=0.5)
        with _ground(run, key) as ground:
            result, _ = _send_and_wait_ack(ground, command)
        assert result == wire.MAV_RESULT_ACCEPTED
    finally:
        summary = run.finish()
    assert summary["counters"]["frames_sent"] == 250
    assert summary["counters"]["freewheel_frames"] == 0
    assert [(f["t_s"], f["unit"]) for f in summary["faults_applied"]] == [(0.5, "airframe")]
    assert np.isclose(summary["faults_applied"][0]["severity"], 0.6)


def test_without_the_awaited_commands_the_plant_flies_nothing_and_says_why(tmp_path):
    import json
    import subprocess
    import sys

    from hfv.demo import free_udp_port

    summary = tmp_path / "plant.json"
    out = subprocess.run(
        [sys.executable, "-m", "hil", "--quiet", "--duration", "1", "--connect-timeout", "1",
         "--hil-bind", f"127.0.0.1:{free_udp_port()}", "--cmd-bind",
         f"127.0.0.1:{free_udp_port()}", "--await-commands", "2", "--summary", str(summary)],
        capture_output=True, text=True, timeout=120)
    assert out.returncode == 3
    assert "0 of the 2 commands awaited" in out.stderr
    data = json.loads(summary.read_text())
    assert data["counters"]["frames_sent"] == 0 and "0 of the 2" in data["failure"]


def test_the_scheduler_can_release_its_whole_schedule_before_any_truth():
    from ground.schedule import InjectionScheduler, ScheduledInjection

    def at(command, t_s):  # as injections_from_scenario names each command's time
        return dataclasses.replace(command, activation_time_s=t_s)

    damage = ScheduledInjection(10_000_000, at(wire.airframe_damage(0.6), 10.0), "damage")
    clear = ScheduledInjection(20_000_000, at(wire.clear_faults(), 20.0), "clear")
    scheduler = InjectionScheduler((damage, clear))
    assert scheduler.messages_due(0.0) == []  # by default: 2 s of simulation before each
    scheduler.release_all()
    assert scheduler.upcoming == []
    [first] = scheduler.messages_due(0.0)  # still one at a time, in order
    assert first.param2 == wire.mavlink.FAILURE_TYPE_WRONG and first.param5 == 10.0
    scheduler.on_ack(wire.MAV_RESULT_ACCEPTED, 0.1)
    [second] = scheduler.messages_due(0.2)
    assert second.param5 == 20.0
    assert [i.released_us for i in scheduler.done] == [0]
