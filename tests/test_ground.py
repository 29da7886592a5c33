"""The ground station (ground/): the tlog, fault names, schedules, status, and the three
``hfv ground`` actions against a real plant process over loopback UDP.

Pure tests first (no socket, no process); the ``loopback`` ones start the plant
(``python -m hil``) and ``hfv ground`` as subprocesses on OS-chosen ports.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import socket
import stat
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from ground import station
from ground.fault_commands import (
    AcknowledgedFaults,
    FaultArgumentError,
    fault_command,
    fault_label,
)
from ground.schedule import (
    CommandExchange,
    InjectionScheduler,
    ScheduledInjection,
    injections_from_scenario,
)
from ground.status import SequenceTracker, StationStatus
from ground.telemetry_link import TelemetryLink
from ground.telemetry_log import (
    TelemetryLog,
    TlogError,
    encode_record,
    iter_messages,
    read_tlog,
    scan_tlog,
)
from hfv.demo import free_udp_port
from hil import wire
from hil.link import MavCodec, MavEndpoint, SequenceRegistry, create_key_file, load_key
from hil.measurements import TruthSample
from hil.parameters import nominal
from hil.scenario import load_scenario, parse_scenario
from hil.units import hpa_to_psf

ROOT = Path(__file__).resolve().parents[1]
KEY = bytes(range(32))
NOMINAL_AERO = nominal().aero.as_array()
TS0 = 1_700_000_000_123_456  # µs since the epoch, 2023-11-14


def _packed(msg, key: bytes | None = None, identity=wire.PLANT, component_id=None):
    """``msg`` after packing (its get_msgbuf() is the wire bytes)."""
    MavCodec(identity, key=key, link_id=wire.COMMAND_LINK_ID).pack(msg, component_id)
    return msg


def _truth(t_us: int, factor: float = 1.0, h_ft: float = 85_000.0,
           v_fps: float = 7702.08) -> TruthSample:
    state = np.zeros(9)
    state[0], state[1] = h_ft, v_fps
    return TruthSample(t_us=t_us, state=state, inputs=np.array([0.27, 0.2]),
                       aero=factor * NOMINAL_AERO, extra=np.zeros(5))


def _mavlogdump() -> Path:
    candidates = [Path(sys.executable).parent / "mavlogdump.py"]
    found = shutil.which("mavlogdump.py")
    if found:
        candidates.append(Path(found))
    for path in candidates:
        if path.is_file():
            return path
    pytest.skip("pymavlink's mavlogdump.py is not installed next to this Python")


def _hfv() -> list[str]:
    script = Path(sys.executable).parent / "hfv"
    return [str(script)] if script.is_file() else [sys.executable, "-m", "hfv.cli"]


def _ground(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([*_hfv(), "ground", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


# ---------------------------------------------------------------------------------------------
# tlog writer and reader
# ---------------------------------------------------------------------------------------------


def test_record_is_big_endian_wall_clock_us_then_the_raw_packet(tmp_path):
    msg = _packed(wire.encode_heartbeat(wire.GROUND), identity=wire.GROUND)
    raw = bytes(msg.get_msgbuf())
    path = tmp_path / "one.tlog"
    with TelemetryLog(path) as log:
        log.write(msg, 0x0102030405060708)
        log.write(raw, TS0)  # the same packet given as bytes
    data = path.read_bytes()
    assert data[:8] == bytes([1, 2, 3, 4, 5, 6, 7, 8])  # big-endian, most significant first
    assert data[8:8 + len(raw)] == raw and raw[0] == 0xFD  # MAVLink 2, as on the wire
    assert data[8 + len(raw):16 + len(raw)] == TS0.to_bytes(8, "big")
    assert data[16 + len(raw):] == raw
    assert len(data) == 2 * (8 + len(raw))


def test_default_timestamp_is_the_wall_clock_in_us(tmp_path):
    path = tmp_path / "now.tlog"
    before = time.time_ns() // 1000
    with TelemetryLog(path) as log:
        log.write(_packed(wire.encode_heartbeat(wire.GROUND)))
    after = time.time_ns() // 1000
    [(stamp, _)] = read_tlog(path)
    assert before <= stamp <= after


def test_read_tlog_gives_back_every_record_signed_ones_included(tmp_path):
    unsigned = _packed(wire.encode_heartbeat(wire.GROUND), identity=wire.GROUND)
    ack = _packed(wire.encode_command_ack(420, wire.MAV_RESULT_DENIED, 255, 190), key=KEY)
    truth = _packed(wire.encode_truth(_truth(1_000_000, 0.6)), key=KEY,
                    component_id=wire.PLANT_TRUTH.component_id)
    path = tmp_path / "mixed.tlog"
    with TelemetryLog(path) as log:
        for i, msg in enumerate((unsigned, ack, truth)):
            log.write(msg, TS0 + i)
    records = read_tlog(path)
    assert [t for t, _ in records] == [TS0, TS0 + 1, TS0 + 2]
    assert [m.get_type() for _, m in records] == ["HEARTBEAT", "COMMAND_ACK",
                                                 "DEBUG_FLOAT_ARRAY"]
    signed_flags = [bool(m.get_msgbuf()[2] & wire.mavlink.MAVLINK_IFLAG_SIGNED)
                    for _, m in records]
    assert signed_flags == [False, True, True]
    for (_, read), written in zip(records, (unsigned, ack, truth), strict=True):
        assert bytes(read.get_msgbuf()) == bytes(written.get_msgbuf())
    assert records[1][1].result == wire.MAV_RESULT_DENIED
    np.testing.assert_allclose(wire.decode_truth(records[2][1]).aero, 0.6 * NOMINAL_AERO,
                               rtol=1e-6)
    assert records[2][1].get_srcComponent() == wire.PLANT_TRUTH.component_id
    assert records[0][1]._timestamp == pytest.approx(TS0 * 1e-6)
    assert [t for t, _ in iter_messages(path, {"COMMAND_ACK"})] == [TS0 + 1]


def test_pymavlink_reads_the_tlog_too(tmp_path):
    """pymavlink's own tlog reader (mavutil) sees the same messages and timestamps."""
    from pymavlink import mavutil

    path = tmp_path / "mavutil.tlog"
    with TelemetryLog(path) as log:
        log.write(_packed(wire.encode_heartbeat(wire.GROUND), identity=wire.GROUND), TS0)
        log.write(_packed(wire.encode_command_ack(420, 0, 255, 190), key=KEY), TS0 + 20_000)
    reader = mavutil.mavlink_connection(str(path))
    seen = []
    while (msg := reader.recv_match()) is not None:
        seen.append((msg.get_type(), round(msg._timestamp * 1e6)))
    reader.close()
    assert seen == [("HEARTBEAT", TS0), ("COMMAND_ACK", TS0 + 20_000)]


@pytest.mark.loopback
def test_mavlogdump_reads_the_tlog_signed_packets_included(tmp_path):
    path = tmp_path / "acks.tlog"
    with TelemetryLog(path) as log:
        log.write(_packed(wire.encode_heartbeat(wire.GROUND), identity=wire.GROUND), TS0)
        log.write(_packed(wire.encode_command_ack(420, wire.MAV_RESULT_DENIED, 255, 190),
                          key=KEY), TS0 + 1000)
        log.write(_packed(wire.encode_command_ack(420, wire.MAV_RESULT_ACCEPTED, 255, 190)),
                  TS0 + 2000)
    dump = _mavlogdump()
    out = subprocess.run([sys.executable, str(dump), "--types", "COMMAND_ACK", str(path)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    lines = [line for line in out.stdout.splitlines() if "COMMAND_ACK" in line]
    assert len(lines) == 2
    assert "result : 2" in lines[0] and "result : 0" in lines[1]
    assert all("command : 420" in line for line in lines)
    out = subprocess.run([sys.executable, str(dump), "--format", "json", str(path)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    records = [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]
    assert [r["meta"]["type"] for r in records] == ["HEARTBEAT", "COMMAND_ACK", "COMMAND_ACK"]
    assert [round(r["meta"]["timestamp"] * 1e6) for r in records] == [TS0, TS0 + 1000,
                                                                       TS0 + 2000]


def test_a_writer_never_closed_loses_nothing_and_a_cut_record_is_dropped(tmp_path):
    path = tmp_path / "killed.tlog"
    log = TelemetryLog(path)  # never closed: what a killed process leaves
    messages = [_packed(wire.encode_named_int("rx_bad", i)) for i in range(3)]
    for i, msg in enumerate(messages):
        log.write(msg, TS0 + i)
    assert [t for t, _ in read_tlog(path)] == [TS0, TS0 + 1, TS0 + 2]  # already on disk
    # a process killed in the middle of a record leaves part of it
    partial = encode_record(_packed(wire.encode_named_int("rx_bad", 9)), TS0 + 3)
    with open(path, "ab") as fh:
        fh.write(partial[:13])
    scan = scan_tlog(path)
    assert scan.tail == "cut" and [t for t, _ in scan.records] == [TS0, TS0 + 1, TS0 + 2]
    # a new writer appends after the last complete record, so the file stays readable
    with TelemetryLog(path) as again:
        again.write(_packed(wire.encode_named_int("rx_bad", 4)), TS0 + 4)
    records = read_tlog(path)
    assert [t for t, _ in records] == [TS0, TS0 + 1, TS0 + 2, TS0 + 4]
    assert [m.value for _, m in records] == [0, 1, 2, 4]
    assert scan_tlog(path).tail == "none"


_WRITER = textwrap.dedent("""
    import sys
    from ground.telemetry_log import TelemetryLog
    from hil import wire
    from hil.link import MavCodec
    codec = MavCodec(wire.PLANT)
    log = TelemetryLog(sys.argv[1])
    i = 0
    while True:
        msg = wire.encode_named_int("n", i % 1000)
        codec.pack(msg)
        log.write(msg, 1_700_000_000_000_000 + i)
        if i == 200:
            print("ready", flush=True)
        i += 1
""")


@pytest.mark.loopback
def test_a_killed_writer_process_loses_at_most_its_last_record(tmp_path):
    path = tmp_path / "sigkill.tlog"
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(path)], cwd=ROOT,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    scan = scan_tlog(path)
    stamps = [t - 1_700_000_000_000_000 for t, _ in scan.records]
    assert len(stamps) > 200 and stamps == list(range(len(stamps)))  # no gap, no damage
    assert scan.tail in ("none", "cut")
    assert path.stat().st_size - scan.valid_bytes < 8 + 280  # at most one record's worth


def test_a_buffered_log_reaches_the_os_on_flush_on_its_interval_and_at_close(tmp_path):
    path = tmp_path / "buffered.tlog"
    log = TelemetryLog(path, flush_interval_s=3600.0)
    messages = [_packed(wire.encode_named_int("rx_bad", i)) for i in range(4)]
    for i, msg in enumerate(messages[:3]):
        log.write(msg, TS0 + i)
    assert read_tlog(path) == [] and log.records == 3  # waiting in memory
    log.flush_if_due()  # not due for an hour
    assert read_tlog(path) == []
    log.flush_if_due(time.monotonic() + 3600.0)
    assert [t for t, _ in read_tlog(path)] == [TS0, TS0 + 1, TS0 + 2]
    log.write(messages[3], TS0 + 3)
    log.close()  # flushes
    assert [m.value for _, m in read_tlog(path)] == [0, 1, 2, 3]
    assert scan_tlog(path).tail == "none"
    with pytest.raises(ValueError):
        TelemetryLog(tmp_path / "x.tlog", flush_interval_s=-1.0)


_BUFFERED_WRITER = _WRITER.replace("TelemetryLog(sys.argv[1])",
                                   "TelemetryLog(sys.argv[1], flush_interval_s=0.01)").replace(
    'print("ready", flush=True)', 'log.flush(); print("ready", flush=True)')


@pytest.mark.loopback
def test_a_killed_buffered_writer_leaves_a_log_readable_to_its_last_record(tmp_path):
    """What ``hfv ground listen`` writes (records handed to the OS every 0.2 s): killed by
    SIGKILL, it loses what was waiting, never a record in the middle, and the file reads (with
    pymavlink's own tool too) up to its last complete record."""
    assert _BUFFERED_WRITER != _WRITER
    path = tmp_path / "sigkill-buffered.tlog"
    proc = subprocess.Popen([sys.executable, "-c", _BUFFERED_WRITER, str(path)], cwd=ROOT,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(0.1)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    scan = scan_tlog(path)
    stamps = [t - 1_700_000_000_000_000 for t, _ in scan.records]
    assert len(stamps) > 200 and stamps == list(range(len(stamps)))  # no gap, no damage
    assert scan.tail in ("none", "cut")
    dump = subprocess.run([sys.executable, str(_mavlogdump()), "--types", "NAMED_VALUE_INT",
                           str(path)], capture_output=True, text=True, timeout=120)
    assert dump.returncode == 0
    assert dump.stdout.count("NAMED_VALUE_INT") >= len(stamps) - 1


def test_tlog_refuses_to_append_to_a_file_that_is_not_a_tlog(tmp_path):
    path = tmp_path / "notes.txt"
    path.write_text("my flight notes, not a log\n")
    with pytest.raises(TlogError):
        TelemetryLog(path)
    assert path.read_text() == "my flight notes, not a log\n"


def test_records_are_checked(tmp_path):
    one = bytes(_packed(wire.encode_heartbeat(wire.GROUND)).get_msgbuf())
    with pytest.raises(TlogError):
        encode_record(one + one, TS0)  # a record holds one packet
    with pytest.raises(TlogError):
        encode_record(one[:-1], TS0)
    with pytest.raises(TlogError):
        encode_record(one, -1)
    with pytest.raises(TlogError):
        encode_record(wire.encode_heartbeat(wire.GROUND), TS0)  # never packed
    log = TelemetryLog(tmp_path / "closed.tlog")
    log.close()
    with pytest.raises(ValueError):
        log.write(one, TS0)


# ---------------------------------------------------------------------------------------------
# fault names, schedules, exchanges
# ---------------------------------------------------------------------------------------------


def test_fault_names_give_the_contract_commands():
    assert fault_command("airframe", "damage", 0.6) == wire.airframe_damage(0.6)
    assert fault_command("elevator", "loe", 0.6) == wire.elevator_loss_of_effectiveness(0.6)
    assert fault_command("Elevator", "loss-of-effectiveness", 0.6) == \
        wire.elevator_loss_of_effectiveness(0.6)
    assert fault_command("airframe", "ok") == fault_command("elevator", "ok") == \
        wire.clear_faults()
    stuck = fault_command("elevator", "stuck")
    assert (stuck.unit, stuck.type) == (wire.mavlink.FAILURE_UNIT_SYSTEM_SERVO,
                                        wire.mavlink.FAILURE_TYPE_STUCK)
    gyro = wire.encode_fault_command(fault_command("gyro", "wrong", 0.002))
    assert (gyro.param1, gyro.param2, gyro.param3) == (0.0, 4.0, 0.0)
    assert gyro.param4 == pytest.approx(0.002)
    # severities are typed in SI: 1 hPa on the static pressure, carried as 1 hPa on the wire
    baro = fault_command("baro", "wrong", 1.0)
    assert baro.unit == wire.mavlink.FAILURE_UNIT_SENSOR_BARO
    assert baro.severity == pytest.approx(hpa_to_psf(1.0))
    assert wire.encode_fault_command(baro).param4 == pytest.approx(1.0)
    assert fault_command("gps", "off").unit == wire.mavlink.FAILURE_UNIT_SENSOR_GPS
    assert fault_label(fault_command("airframe", "ok")) == "airframe+elevator ok"
    # the form `hfv ground inject ok UNIT` clears too
    assert fault_command("ok", "gyro") == fault_command("gyro", "ok")
    assert fault_label(fault_command("gyro", "wrong", 0.002)) == "gyro wrong 0.002 rad/s"


@pytest.mark.parametrize("unit, kind, severity, instance, expected", [
    ("damage", "airframe", 0.6, 0, "airframe damage"),
    ("wing", "damage", 0.6, 0, "units: airframe"),
    ("gyro", "wobble", None, 0, "types: ok, off"),
    ("airframe", "damage", None, 0, "needs a severity"),
    ("airframe", "damage", 3.0, 0, "(0, 2]"),
    ("elevator", "stuck", 0.5, 0, "takes no severity"),
    ("gyro", "slow", 2.5, 0, "integer"),
    ("gyro", "off", None, 256, "0..255"),
    ("actuator_position", "off", None, 0, "scenario files"),
])
def test_bad_fault_arguments_say_what_is_wrong(unit, kind, severity, instance, expected):
    with pytest.raises(FaultArgumentError) as info:
        fault_command(unit, kind, severity, instance)
    assert expected in str(info.value)


def test_paper_scenario_schedules_the_table_1_damage_at_10_s():
    [item] = injections_from_scenario(load_scenario("paper"))
    assert item.time_us == 10_000_000
    assert item.command == dataclasses.replace(wire.airframe_damage(0.6), activation_time_s=10.0)


def test_scenario_schedule_has_the_faults_and_their_clears_in_time_order():
    schedule = injections_from_scenario(load_scenario("sensor_faults"))
    times = [s.time_us for s in schedule]
    assert times == sorted(times)
    labels = [(s.time_us / 1e6, s.label) for s in schedule]
    assert labels[:3] == [(5.0, "gyro wrong 0.002 rad/s"), (8.0, "gyro ok"),
                          (10.0, "airframe damage 0.6")]
    # the file's severities are internal units: 0.5 psf on the static pressure is sent in hPa
    baro = next(s for s in schedule if s.time_us == 21_000_000)
    assert baro.command.severity == 0.5
    assert wire.encode_fault_command(baro.command).param4 == pytest.approx(0.5 / hpa_to_psf(1))


def test_a_scenario_fault_without_a_wire_command_is_refused():
    scenario = parse_scenario({"seed": 1, "duration_s": 5.0, "faults": [
        {"time_s": 1.0, "unit": "actuator_position", "type": "off"}]})
    with pytest.raises(FaultArgumentError, match="actuator_position"):
        injections_from_scenario(scenario)


def test_command_exchange_resends_with_incremented_confirmation_until_answered():
    exchange = CommandExchange(wire.airframe_damage(0.6), resend_s=1.0, timeout_s=5.0)
    first = exchange.message_due(100.0)
    assert first.command == wire.MAV_CMD_INJECT_FAILURE and first.confirmation == 0
    assert exchange.message_due(100.5) is None
    assert exchange.message_due(101.0).confirmation == 1
    assert exchange.message_due(102.0).confirmation == 2
    exchange.answer(wire.MAV_RESULT_ACCEPTED, 102.1)
    assert exchange.done and exchange.accepted and exchange.message_due(103.0) is None
    assert exchange.outcome_text() == "ACCEPTED" and exchange.sends == 3


def test_command_exchange_times_out_and_names_an_unauthenticated_denial():
    lost = CommandExchange(wire.airframe_damage(0.6), resend_s=1.0, timeout_s=2.0)
    assert lost.message_due(0.0) is not None
    assert not lost.expired(1.9) and lost.expired(2.0) and lost.message_due(2.0) is None
    assert lost.outcome_text() == "timed out" and not lost.accepted
    wrong_key = CommandExchange(wire.airframe_damage(0.6))
    wrong_key.message_due(0.0)
    wrong_key.answer(wire.MAV_RESULT_DENIED, 0.1, authenticated=False,
                     refused_reason="bad_signature")
    assert wrong_key.outcome_text() == "DENIED (answer not authenticated: wrong key?)"
    forged_ok = CommandExchange(wire.airframe_damage(0.6))
    forged_ok.message_due(0.0)
    forged_ok.answer(wire.MAV_RESULT_ACCEPTED, 0.1, authenticated=False,
                     refused_reason="bad_signature")
    assert not forged_ok.accepted  # an answer we cannot authenticate proves nothing


def test_scheduler_releases_on_simulation_time_and_brackets_the_applying_frame():
    damage = ScheduledInjection(1_000_000, wire.airframe_damage(0.6), "airframe damage 0.6")
    clear = ScheduledInjection(1_000_000, wire.clear_faults(), "airframe+elevator ok")
    scheduler = InjectionScheduler((damage, clear), lead_us=0, resend_s=1.0, timeout_s=5.0)
    scheduler.on_truth(980_000)
    assert scheduler.messages_due(0.0) == []  # not yet: simulation time, not wall time
    scheduler.on_truth(1_000_000)
    [msg] = scheduler.messages_due(0.1)
    assert msg.param2 == wire.mavlink.FAILURE_TYPE_WRONG
    assert scheduler.messages_due(0.2) == []  # one command in flight at a time
    [again] = scheduler.messages_due(1.1)  # no answer yet: resent
    assert again.confirmation == 1
    scheduler.on_truth(1_020_000)
    answered = scheduler.on_ack(wire.MAV_RESULT_ACCEPTED, 1.2)
    assert answered.scheduled is damage and answered.truth_before_ack_us == 1_020_000
    assert scheduler.on_truth(1_040_000) == [answered]
    assert answered.truth_after_ack_us == 1_040_000
    [msg] = scheduler.messages_due(1.3)
    assert msg.param2 == wire.mavlink.FAILURE_TYPE_OK
    # the answer to the damage's second send is absorbed, not taken for the clear's
    assert scheduler.on_ack(wire.MAV_RESULT_ACCEPTED, 1.31) is None
    assert scheduler.current is not None and scheduler.current.scheduled is clear
    assert scheduler.on_ack(wire.MAV_RESULT_DENIED, 1.32).scheduled is clear
    assert scheduler.finished and scheduler.unexpected_acks == 0
    assert [i.as_dict()["result"] for i in scheduler.done] == ["ACCEPTED", "DENIED"]
    assert scheduler.on_ack(wire.MAV_RESULT_ACCEPTED, 2.0) is None
    assert scheduler.unexpected_acks == 1


# ---------------------------------------------------------------------------------------------
# status
# ---------------------------------------------------------------------------------------------


def test_sequence_gaps_count_lost_packets_per_source_across_the_wrap():
    tracker = SequenceTracker()
    for seq in (250, 251, 253, 255, 1, 2):
        tracker.observe((1, 25), seq)
    assert tracker.lost((1, 25)) == 3  # 252, 254, 0
    tracker.observe((1, 26), 7)  # sources are separate
    assert tracker.lost((1, 26)) == 0
    tracker.observe((1, 25), 2)
    assert tracker.as_dict()["1/25"] == {"received": 7, "lost": 3, "reordered": 0,
                                         "duplicates": 1}


def test_sequence_tracker_takes_late_packets_as_reordered_not_lost():
    """Issue 13 §1: a source whose packets a network reordered (as the plant's (1, 25) was,
    before it had one path only) arrives out of order: no loss."""
    tracker = SequenceTracker()
    order = [0, 1, 2, 13, 14, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 15]
    for lap in range(3):  # across the wrap
        for seq in order:
            tracker.observe((1, 25), (seq + 16 * lap + 250) % 256)
    assert tracker.as_dict()["1/25"] == {"received": 48, "lost": 0, "reordered": 30,
                                         "duplicates": 0}
    for seq in range(100):  # a gap is a loss once the newest is REORDER_WINDOW past it
        if seq % 10:
            tracker.observe((1, 1), seq)
    assert tracker.lost((1, 1)) == 9 and tracker.lost_total == 9  # 10, 20, …, 90


def test_acknowledged_faults_follow_the_plant_rules():
    faults = AcknowledgedFaults()
    faults = faults.apply(wire.airframe_damage(0.6))
    faults = faults.apply(wire.elevator_loss_of_effectiveness(0.5))
    faults = faults.apply(fault_command("gyro", "wrong", 0.002))
    faults = faults.apply(fault_command("gyro", "off"))  # replaces the gyro's fault
    assert faults.active == ["airframe damage 0.6", "elevator loss_of_effectiveness 0.5",
                             "gyro off"]
    faults = faults.apply(fault_command("airframe", "ok"))  # SYSTEM_SERVO/OK clears both
    assert faults.active == ["gyro off"]
    assert faults.apply(fault_command("gyro", "ok")).active == []


def test_status_shows_truth_against_the_commands_and_the_links():
    status = StationStatus(load_scenario("paper"))
    codec = MavCodec(wire.PLANT, sequences=SequenceRegistry())
    messages = [wire.encode_truth(_truth(12_000_000, 0.6, h_ft=85_400.0)),
                wire.encode_named_int("cmd_ok", 1, 12_000), wire.encode_named_int("sig_rej", 2),
                *wire.encode_statustext("SYSTEM_SERVO/WRONG#0 0.6")]
    for msg in messages:
        codec.pack(msg)
        status.on_received("command", msg, now_s=50.0)
    status.on_fault_accepted(wire.airframe_damage(0.6))
    assert status.sim_time_s == 12.0
    assert status.aero_factor == pytest.approx(0.6, rel=1e-6)
    assert status.plant_counters == {"cmd_ok": 1, "sig_rej": 2}
    h_cmd, v_cmd = status.commands_at(12.0)
    assert 85_000 < h_cmd < 86_000 and 7702.08 < v_cmd < 7802.08
    block = "\n".join(status.render_block(51.0))
    assert "sim t    12.000 s" in block and "plant heard 1.0 s ago" in block
    assert f"cmd {h_cmd * 0.3048:.1f}" in block and "aero ×0.600" in block
    assert "airframe damage 0.6" in block and "cmd_ok 1" in block
    assert "SYSTEM_SERVO/WRONG#0 0.6" in block
    assert "units SI (m, m/s; the wire's)" in block  # SI by default, as on the wire
    assert f"h    26029.9 m (cmd {h_cmd * 0.3048:.1f}, err {(85_400.0 - h_cmd) * 0.3048:+.1f})" \
        in block
    line = status.render_line(51.0)
    assert line.startswith("t=12.000s h=26029.9m(") and "com rx=4 " in line
    assert "lost=0 units=SI" in line
    status.units = "ft"
    assert status.render_line(51.0).startswith(f"t=12.000s h=85400.0ft({85_400.0 - h_cmd:+.1f})")
    assert "units ft (ft, ft/s; the model's; the wire is SI)" in "\n".join(
        status.render_block(51.0))
    assert f"h    85400.0 ft (cmd {h_cmd:.1f}" in "\n".join(status.render_block(51.0))
    with pytest.raises(ValueError, match="units must be one of si, ft"):
        StationStatus(units="furlong")
    codec.pack(wire.encode_heartbeat(wire.PLANT))  # one packet the station never saw
    late = wire.encode_heartbeat(wire.PLANT)
    codec.pack(late)
    status.on_received("command", late, now_s=52.0)
    assert status.sequences.lost((1, 25)) == 1


def test_status_uses_the_flight_computers_odometry_when_it_sends_one():
    from hil.measurements import NavSample

    status = StationStatus()
    nav = NavSample(t_us=2_000_000, position_ned=np.array([1000.0, 0.0, -85_010.0]),
                    velocity_ned=np.array([7702.0, 0.0, -3.0]), pitch=0.03,
                    rate_b=np.zeros(3))
    msg = wire.encode_odometry(nav)
    MavCodec(wire.ONBOARD).pack(msg)
    status.on_received("telemetry", msg, now_s=1.0)
    assert status.onboard.altitude_ft == pytest.approx(85_010.0, abs=0.01)
    assert status.onboard.speed_fps == pytest.approx(np.hypot(7702.0, 3.0), abs=1e-3)
    assert any(line.startswith("onboard  h") for line in status.render_block(1.0))


# ---------------------------------------------------------------------------------------------
# command line, in process
# ---------------------------------------------------------------------------------------------


def test_inject_refuses_bad_arguments_with_exit_2(capsys):
    assert station.main(["inject", "damage", "airframe", "--severity", "0.6"]) == \
        station.EXIT_USAGE
    assert "`airframe damage`" in capsys.readouterr().err
    assert station.main(["inject", "airframe", "damage"]) == station.EXIT_USAGE
    assert "needs a severity" in capsys.readouterr().err
    assert station.main(["inject", "airframe", "damage", "--severity", "2.5"]) == 2
    for argv in (["inject", "gyro", "off", "--severity", "nan"],
                 ["inject", "gyro", "off", "--plant", "localhost"],
                 ["inject", "gyro", "off", "--instance", "300"],
                 ["listen"]):
        with pytest.raises(SystemExit) as info:
            station.main(argv)
        assert info.value.code == 2


def test_inject_with_an_unreadable_key_file_exits_2(tmp_path, capsys):
    key_file = tmp_path / "open.key"
    key_file.write_text(KEY.hex() + "\n")
    key_file.chmod(0o644)
    assert station.main(["inject", "gyro", "off", "--key-file", str(key_file)]) == 2
    assert "chmod 600" in capsys.readouterr().err


@pytest.mark.loopback
def test_inject_resends_with_incremented_confirmation_then_times_out(tmp_path, capsys):
    """A plant that never answers: the command is repeated, then the result is 'timed out'
    (exit 3), and every send is in the tlog. About 10 sends are due in the 1.05 s; at least 5
    must be there (the margin is for a loaded machine, where the suite runs on every core)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind(("127.0.0.1", 0))
        port = silent.getsockname()[1]
        log = tmp_path / "unanswered.tlog"
        code = station.main(["inject", "elevator", "stuck", "--plant", f"127.0.0.1:{port}",
                             "--timeout", "1.05", "--resend", "0.1", "--log", str(log)])
        silent.settimeout(1.0)
        heard = MavCodec(wire.PLANT).unpack(silent.recv(1000))
    assert code == station.EXIT_TIMEOUT
    assert capsys.readouterr().out.strip().startswith("elevator stuck: timed out after")
    sent = [m for _, m in read_tlog(log)]
    assert [m.get_type() for m in sent] == ["COMMAND_LONG"] * len(sent)
    assert [m.confirmation for m in sent] == list(range(len(sent))) and len(sent) >= 5
    assert heard[0].command == wire.MAV_CMD_INJECT_FAILURE


@pytest.mark.loopback
def test_keygen_writes_an_owner_only_key_and_refuses_to_overwrite(tmp_path):
    path = tmp_path / "command.key"
    out = _ground("keygen", str(path))
    assert out.returncode == 0, out.stderr
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    key = load_key(path)
    assert len(key) == 32 and key.hex() not in out.stdout  # the key is never printed
    out = _ground("keygen", str(path))
    assert out.returncode == 2 and "--force" in out.stderr
    assert load_key(path) == key
    out = _ground("keygen", str(path), "--force")
    assert out.returncode == 0 and load_key(path) != key
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600


# ---------------------------------------------------------------------------------------------
# end to end with a real plant
# ---------------------------------------------------------------------------------------------


class Plant:
    """A plant subprocess with a signing key and fault injection enabled, the scenario's own
    faults off. ``lockstep`` False: it freewheels at real time (no flight computer); True:
    it waits for the flight computer, which :meth:`start_flight_computer` runs in a thread."""

    def __init__(self, tmp_path: Path, key_file: Path, *args: str, scenario: str = "paper",
                 lockstep: bool = False, duration: float = 30.0):
        self.cmd_port, self.hil_port = free_udp_port(), free_udp_port()
        self.scenario = scenario
        self.summary_path = tmp_path / f"plant-{self.cmd_port}.json"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "hil", "--scenario", scenario, "--quiet",
             "--enable-injection", "--key-file", str(key_file), "--no-scenario-faults",
             "--hil-bind", f"127.0.0.1:{self.hil_port}",
             "--cmd-bind", f"127.0.0.1:{self.cmd_port}", "--duration", str(duration),
             "--connect-timeout", "30" if lockstep else "0.1",
             "--summary", str(self.summary_path), *args],
            stderr=subprocess.PIPE, text=True, cwd=ROOT)
        self._stop = threading.Event()
        self.thread = None
        self.endpoint = None

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.cmd_port}"

    def start_flight_computer(self, delay_s: float = 0.001) -> None:
        from hfv.responder import TrimHoldController, serve

        controller = TrimHoldController(load_scenario(self.scenario))
        inner = controller.command

        def slow(frame):
            time.sleep(delay_s)  # keep the flight slow enough to talk to, as in the plant tests
            return inner(frame)

        controller.command = slow
        self.endpoint = MavEndpoint(wire.ONBOARD, bind=("127.0.0.1", 0),
                                    remote=("127.0.0.1", self.hil_port))
        self.thread = threading.Thread(target=serve, args=(controller, self.endpoint),
                                       kwargs={"stop": self._stop.is_set,
                                               "idle_timeout_s": 2.0}, daemon=True)
        self.thread.start()

    def finish(self, terminate: bool = True, timeout: float = 120.0) -> dict:
        try:
            if terminate:
                self.proc.terminate()
            _, err = self.proc.communicate(timeout=timeout)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
            self._stop.set()
            if self.thread is not None:
                self.thread.join(timeout=10)
                self.endpoint.close()
        assert self.proc.returncode == 0, err
        return json.loads(self.summary_path.read_text())


def _listen(out: Path, plant: Plant, *args: str) -> subprocess.Popen:
    return subprocess.Popen([*_hfv(), "ground", "listen", "--out", str(out), "--plant",
                             plant.address, "--telemetry-bind", "127.0.0.1:0", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT)


def _wait_for(predicate, timeout_s: float = 20.0, what: str = "condition"):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def _records(path: Path, kind: str | None = None) -> list:
    if not path.exists():
        return []
    return [(t, m) for t, m in read_tlog(path) if kind is None or m.get_type() == kind]


def _truths(path: Path) -> list[TruthSample]:
    return [wire.decode_truth(m) for _, m in _records(path, "DEBUG_FLOAT_ARRAY")]


def _stop(proc: subprocess.Popen) -> tuple[str, str]:
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    return out, err


@pytest.mark.loopback
def test_inject_accepted_with_the_key_denied_without_and_all_in_the_tlogs(tmp_path):
    key_file, wrong_key_file = tmp_path / "command.key", tmp_path / "other.key"
    create_key_file(key_file)
    create_key_file(wrong_key_file)
    plant = Plant(tmp_path, key_file)
    listen_log, inject_log = tmp_path / "listen.tlog", tmp_path / "inject.tlog"
    listen_summary = tmp_path / "listen.json"
    listener = _listen(listen_log, plant, "--key-file", str(key_file), "--summary",
                       str(listen_summary), "--status", "--reference", "paper")
    try:
        _wait_for(lambda: _truths(listen_log), what="the truth stream in the listen tlog")
        # without the key: the plant refuses the unsigned command and says so, DENIED
        denied = _ground("inject", "airframe", "damage", "--severity", "0.6",
                         "--plant", plant.address, "--log", str(inject_log))
        assert denied.returncode == 1, denied.stderr
        assert denied.stdout.startswith("airframe damage 0.6: DENIED")
        assert "untrusted sender (unsigned)" in denied.stdout
        # a wrong key: the plant's DENIED is signed with the real key, which we cannot check
        wrong = _ground("inject", "airframe", "damage", "--severity", "0.6", "--key-file",
                        str(wrong_key_file), "--plant", plant.address, "--log",
                        str(inject_log))
        assert wrong.returncode == 1, wrong.stderr
        assert "DENIED (answer not authenticated: wrong key?)" in wrong.stdout
        assert all(t.aero == pytest.approx(NOMINAL_AERO) for t in _truths(listen_log))
        # with the key: accepted and applied
        accepted = _ground("inject", "airframe", "damage", "--severity", "0.6",
                           "--key-file", str(key_file), "--plant", plant.address,
                           "--log", str(inject_log))
        assert accepted.returncode == 0, accepted.stdout + accepted.stderr
        assert accepted.stdout.startswith("airframe damage 0.6: ACCEPTED")
        injected_at = time.time_ns() // 1000

        def damaged():
            """The truth samples the listener logged after the injection (the plant sent its
            stream to the injecting process until the listener reclaimed the link)."""
            return [wire.decode_truth(m) for stamp, m in
                    _records(listen_log, "DEBUG_FLOAT_ARRAY") if stamp > injected_at]

        later = _wait_for(damaged, what="the truth stream after the injection")
        for truth in later:
            np.testing.assert_allclose(truth.aero, 0.6 * NOMINAL_AERO, rtol=1e-6)

        def counters():
            values = {m.name: m.value for _, m in _records(listen_log, "NAMED_VALUE_INT")}
            return values if values.get("cmd_ok") == 1 and values.get("cmd_deny") == 2 else None

        _wait_for(counters, what="the plant's counters to show 1 accepted and 2 denied")
    finally:
        out, err = _stop(listener)
        summary = plant.finish()
    assert [f["unit"] for f in summary["faults_applied"]] == ["airframe"]
    assert summary["counters"]["commands_denied"] == 2
    # inject --log: every command sent and every answer it accepted, signed ones included;
    # the answer the wrong key could not authenticate is in the forensic tlog beside it
    acks = [m for _, m in _records(inject_log, "COMMAND_ACK")]
    assert [a.result for a in acks] == [wire.MAV_RESULT_DENIED, wire.MAV_RESULT_ACCEPTED]
    assert all(a.get_msgbuf()[2] & wire.mavlink.MAVLINK_IFLAG_SIGNED for a in acks)
    refused = [m for _, m in _records(tmp_path / "inject.refused.tlog", "COMMAND_ACK")]
    assert [a.result for a in refused] == [wire.MAV_RESULT_DENIED]
    commands = [m for _, m in _records(inject_log, "COMMAND_LONG")]
    assert [bool(c.get_msgbuf()[2] & 1) for c in commands] == [False, True, True]
    dump = subprocess.run([sys.executable, str(_mavlogdump()), "--types", "COMMAND_ACK",
                           str(inject_log)], capture_output=True, text=True, timeout=60)
    assert dump.returncode == 0, dump.stderr
    lines = [line for line in dump.stdout.splitlines() if "COMMAND_ACK" in line]
    assert ["result : 2" in x for x in lines] == [True, False]
    assert "result : 0" in lines[1]
    # listen's tlog holds both directions: the plant's stream and our signed HEARTBEATs
    records = _records(listen_log)
    ours = [m for _, m in records if m.get_srcSystem() == wire.GROUND.system_id]
    assert ours and all(m.get_type() == "HEARTBEAT" and m.get_msgbuf()[2] & 1 for m in ours)
    kinds = {m.get_type() for _, m in records}
    assert {"HEARTBEAT", "DEBUG_FLOAT_ARRAY", "NAMED_VALUE_INT"} <= kinds
    stamps = [t for t, _ in records]
    assert abs(stamps[-1] / 1e6 - time.time()) < 120  # wall clock, µs since the epoch
    result = json.loads(listen_summary.read_text())
    assert result["records"] == len(records)
    assert result["plant_counters"]["cmd_ok"] == 1
    assert result["aero_factor"] == pytest.approx(0.6, rel=1e-5)
    assert result["links"]["command"]["endpoint"]["bad_signature"] == 0
    assert f"tlog {listen_log}: {len(records)} records" in err


@pytest.mark.loopback
def test_listen_injects_a_scenarios_faults_at_their_simulation_times(tmp_path):
    key_file = tmp_path / "command.key"
    create_key_file(key_file)
    scenario = tmp_path / "early.toml"
    scenario.write_text((ROOT / "hil/scenarios/paper.toml").read_text().replace(
        "time_s = 10.0", "time_s = 1.0") + textwrap.dedent("""
        [[faults]]
        time_s = 0.51
        unit = "gyro"
        type = "wrong"
        severity = 0.002
        clear_time_s = 1.5
        """))
    # --ground: the plant sends its stream to the ground from frame 0 on, even if it has not
    # yet heard the ground's first HEARTBEAT (it may still be starting when that one is sent)
    port = free_udp_port()
    plant = Plant(tmp_path, key_file, "--ground", f"127.0.0.1:{port}", scenario=str(scenario),
                  lockstep=True, duration=2.5)
    log, summary_path = tmp_path / "scheduled.tlog", tmp_path / "ground.json"
    listener = _listen(log, plant, "--key-file", str(key_file), "--scenario", str(scenario),
                       "--summary", str(summary_path), "--idle-timeout", "1.5",
                       "--cmd-bind", f"127.0.0.1:{port}")
    try:
        # the plant waits for its flight computer: start it once the ground listens
        _wait_for(lambda: _records(log, "HEARTBEAT"), what="the ground's first HEARTBEAT")
        plant.start_flight_computer()
        out, err = listener.communicate(timeout=120)  # ends 1.5 s after the plant's last packet
        assert listener.returncode == 0, err
        result = plant.finish(terminate=False)
    finally:
        if listener.poll() is None:
            listener.kill()
        if plant.proc.poll() is None:
            plant.finish()
    applied = [(f["t_s"], f["unit"], f["type"]) for f in result["faults_applied"]]
    assert [a[1:] for a in applied] == [("gyro", "wrong"), ("airframe", "damage"),
                                        ("gyro", "ok")]
    ground = json.loads(summary_path.read_text())
    injections = ground["injections"]
    assert [i["result"] for i in injections] == ["ACCEPTED"] * 3
    for (t_applied, _, _), injection in zip(applied, injections, strict=True):
        # never early; bracketed by the truth stream; late by a few 4 ms frames at most
        # sent ahead with its activation time (param5): applied at the first 4 ms frame at
        # or after it, whenever the datagram arrived
        assert 0.0 <= t_applied - injection["time_s"] < 0.004, (injections, err)
    assert ground["faults_acknowledged"] == ["airframe damage 0.6"]
    assert "accepted for sim t =" in err
    # the truth in the tlog shows the damage from the frame that applied it on
    truths = _truths(log)
    damage_t = applied[1][0]
    for truth in truths:
        factor = 0.6 if truth.t_us / 1e6 >= damage_t else 1.0
        np.testing.assert_allclose(truth.aero, factor * NOMINAL_AERO, rtol=1e-6)
    acks = [m.result for _, m in _records(log, "COMMAND_ACK")]
    assert acks == [wire.MAV_RESULT_ACCEPTED] * 3


@pytest.mark.loopback
def test_listen_without_the_key_is_denied_and_the_denial_is_in_its_tlog(tmp_path):
    """A ground station without the key: the plant never trusts it (so it sends it no
    stream), answers its scheduled command DENIED, and applies nothing."""
    key_file = tmp_path / "command.key"
    create_key_file(key_file)
    scenario = tmp_path / "soon.toml"
    scenario.write_text((ROOT / "hil/scenarios/paper.toml").read_text().replace(
        "time_s = 10.0", "time_s = 0.0"))
    log, summary_path = tmp_path / "stranger.tlog", tmp_path / "stranger.json"
    # the plant never learns an unsigned ground's address, so it would send it nothing:
    # give the plant our address with --ground instead, as an operator would
    port = free_udp_port()
    plant = Plant(tmp_path, key_file, "--ground", f"127.0.0.1:{port}", scenario=str(scenario))
    listener = _listen(log, plant, "--cmd-bind", f"127.0.0.1:{port}", "--scenario",
                       str(scenario), "--summary", str(summary_path))
    try:
        _wait_for(lambda: _records(log, "COMMAND_ACK"), what="the plant's answer")
        time.sleep(0.3)
    finally:
        _out, err = _stop(listener)
        result = plant.finish()
    assert result["faults_applied"] == []
    [(_, ack)] = _records(log, "COMMAND_ACK")
    assert ack.result == wire.MAV_RESULT_DENIED and ack.command == wire.MAV_CMD_INJECT_FAILURE
    texts = [m.text for _, m in _records(log, "STATUSTEXT")]
    assert texts == ["untrusted sender (unsigned)"]
    [sent] = [m for _, m in _records(log, "COMMAND_LONG")]
    assert not sent.get_msgbuf()[2] & 1  # we had no key: unsigned
    ground = json.loads(summary_path.read_text())
    assert [i["outcome"] for i in ground["injections"]] == ["DENIED"]
    assert ground["faults_acknowledged"] == []
    assert "-> DENIED" in err and "without --key-file" in err
    assert result["command_link"]["unsigned_rejected"] >= 1


@pytest.mark.loopback
def test_listen_logs_the_telemetry_link_both_ways(tmp_path):
    """The flight computer's side (a stand-in here): what it sends is logged and shown, and
    once it is heard the ground sends it a HEARTBEAT, logged too."""
    from hil.measurements import NavSample

    telemetry_port = free_udp_port()
    log, summary_path = tmp_path / "telemetry.tlog", tmp_path / "telemetry.json"
    listener = subprocess.Popen(
        [*_hfv(), "ground", "listen", "--out", str(log), "--plant", "127.0.0.1:9",
         "--telemetry-bind", f"127.0.0.1:{telemetry_port}", "--summary", str(summary_path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    nav = NavSample(t_us=4_000_000, position_ned=np.array([0.0, 0.0, -85_100.0]),
                    velocity_ned=np.array([7710.0, 0.0, 0.0]), pitch=0.03, rate_b=np.zeros(3))
    heard = []
    try:
        with MavEndpoint(wire.ONBOARD, bind=("127.0.0.1", 0),
                         remote=("127.0.0.1", telemetry_port),
                         link_id=wire.TELEMETRY_LINK_ID) as onboard:
            _wait_for(lambda: _records(log, "HEARTBEAT"), what="the ground to start")
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline and not heard:
                onboard.send_many([wire.encode_heartbeat(wire.ONBOARD), wire.encode_odometry(nav),
                                   wire.encode_named_float("mpsp_ms", 2.5, 4000)])
                heard = [m for m in onboard.poll(0.3) if m.get_type() == "HEARTBEAT"]
    finally:
        _out, err = _stop(listener)
    assert heard and heard[0].get_srcSystem() == wire.GROUND.system_id
    assert heard[0].type == wire.mavlink.MAV_TYPE_GCS
    records = _records(log)
    from_onboard = [m.get_type() for _, m in records
                    if (m.get_srcSystem(), m.get_srcComponent()) == (1, 1)]
    assert {"HEARTBEAT", "ODOMETRY", "NAMED_VALUE_FLOAT"} <= set(from_onboard)
    # ours: HEARTBEATs on both links (the tlog does not say which link a record is from)
    ours = [m.get_type() for _, m in records if m.get_srcSystem() == wire.GROUND.system_id]
    summary = json.loads(summary_path.read_text())
    telemetry = summary["links"]["telemetry"]
    assert telemetry["received"] == len(from_onboard) and telemetry["sent"] >= 1
    assert ours == ["HEARTBEAT"] * (telemetry["sent"] + summary["links"]["command"]["sent"])
    assert telemetry["by_type"]["ODOMETRY"] >= 1 and summary["sources"]["1/1"]["lost"] == 0


def test_scheduler_sends_ahead_with_the_activation_time():
    damage = ScheduledInjection(
        10_000_000, dataclasses.replace(wire.airframe_damage(0.6), activation_time_s=10.0),
        "airframe damage 0.6")
    scheduler = InjectionScheduler((damage,))
    scheduler.on_truth(7_980_000)
    assert scheduler.messages_due(0.0) == []
    scheduler.on_truth(8_000_000)  # 2 s of simulation time ahead
    [msg] = scheduler.messages_due(0.1)
    assert msg.param5 == pytest.approx(10.0)


def test_sequence_tracker_takes_packets_overtaken_by_the_first_one_heard_as_reordered():
    tracker = SequenceTracker()
    for seq in (13, 14, 0, 1, 2, 15):  # the command link's status came before the frame
        tracker.observe((1, 25), seq)
    assert tracker.as_dict()["1/25"] == {"received": 6, "lost": 10, "reordered": 3,
                                         "duplicates": 0}  # 3…12 never came


# ---------------------------------------------------------------------------------------------
# what the ground accepts on its unsigned telemetry port (issue 12 §2)
# ---------------------------------------------------------------------------------------------


def _drain(link: TelemetryLink, now_s: float, want: int) -> tuple[list, list]:
    accepted, refused = [], []
    deadline = time.monotonic() + 10
    while len(accepted) + len(refused) < want and time.monotonic() < deadline:
        a, r = link.poll(0.05, now_s)
        accepted += a
        refused += r
    return accepted, refused


@pytest.mark.loopback
def test_telemetry_port_accepts_only_the_flight_computers_address_and_sources():
    """On main (3234389) the ground took any datagram on its telemetry port into its tlog:
    a foreign sender's forged (1, 26) truth went into the log that the reports read."""
    link = TelemetryLink(("127.0.0.1", 0), peer_silence_s=2.0)
    to_ground = ("127.0.0.1", link.port)
    onboard = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    foreign = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    registry = SequenceRegistry()
    fc = MavCodec(wire.ONBOARD, sequences=registry)
    plant = MavCodec(wire.PLANT, sequences=registry)
    try:
        onboard.bind(("127.0.0.1", 0))
        foreign.bind(("127.0.0.1", 0))
        # before any flight computer: refused, even with the plant's ids
        foreign.sendto(plant.pack(wire.encode_named_int("x", 1)), to_ground)
        accepted, refused = _drain(link, 0.0, 1)
        assert accepted == [] and [r[0] for r in refused] == ["no_peer"]
        # the flight computer's HEARTBEAT makes its address the peer
        onboard.sendto(fc.pack(wire.encode_heartbeat(wire.ONBOARD)), to_ground)
        accepted, refused = _drain(link, 1.0, 1)
        assert [m.get_type() for m in accepted] == ["HEARTBEAT"] and refused == []
        assert link.remote == onboard.getsockname()
        # a foreign address: refused whatever it claims, a HEARTBEAT of (1, 1) included
        forged = [fc.pack(wire.encode_heartbeat(wire.ONBOARD)),
                  MavCodec(wire.PLANT_TRUTH, sequences=registry).pack(
                      wire.encode_truth(_truth(1_000_000, 0.1, h_ft=0.0))),
                  plant.pack(wire.encode_named_int("rx_bad", 7))]
        foreign.sendto(b"".join(forged), to_ground)
        accepted, refused = _drain(link, 1.5, 3)
        assert accepted == [] and [r[0] for r in refused] == ["foreign_address"] * 3
        assert refused[0][2] == foreign.getsockname()
        # from the flight computer: its own ids and the plant's forwarded HIL packets only
        truth = MavCodec(wire.PLANT_TRUTH, sequences=registry).pack(
            wire.encode_truth(_truth(1_000_000)))
        ack = plant.pack(wire.encode_command_ack(wire.MAV_CMD_INJECT_FAILURE,
                                                 wire.MAV_RESULT_ACCEPTED, 255, 190))
        onboard.sendto(b"".join([plant.pack(wire.encode_named_int("rx_bad", 0)), truth, ack,
                                 fc.pack(wire.encode_named_float("mpsp_ms", 1.0, 0))]),
                       to_ground)
        accepted, refused = _drain(link, 1.6, 4)
        assert [(m.get_type(), m.get_srcComponent()) for m in accepted] == [
            ("NAMED_VALUE_INT", 25), ("NAMED_VALUE_FLOAT", 1)]
        assert [(r[0], r[1].get_type()) for r in refused] == [
            ("unexpected_source", "DEBUG_FLOAT_ARRAY"), ("unexpected_source", "COMMAND_ACK")]
        assert link.refused_counts == {"no_peer": 1, "foreign_address": 3,
                                       "unexpected_source": 2}
        assert link.counters.received == 3  # HEARTBEAT, NAMED_VALUE_INT, NAMED_VALUE_FLOAT
        # a restarted flight computer (new address) is followed once the old one is silent
        foreign.sendto(fc.pack(wire.encode_heartbeat(wire.ONBOARD)), to_ground)
        accepted, refused = _drain(link, 1.6 + 2.0, 1)
        assert [m.get_type() for m in accepted] == ["HEARTBEAT"]
        assert link.remote == foreign.getsockname() and link.counters.peer_changes == 1
        assert link.send(wire.encode_heartbeat(wire.GROUND))
        assert foreign.recvfrom(1000)[0][5:7] == bytes([255, 190])
    finally:
        onboard.close()
        foreign.close()
        link.close()


# ---------------------------------------------------------------------------------------------
# a real `hfv run` flight: loss per source, and forging both ways (issue 12 §2, §4; 13 §1)
# ---------------------------------------------------------------------------------------------

SHORT_FLIGHT = """
name = "short"
seed = 3
duration_s = 5.0
[[faults]]
time_s = 3.5
unit = "airframe"
type = "damage"
severity = 0.6
"""
FORGED_ALTITUDE_M = -1e5
OTHER_KEY = bytes(range(100, 132))


def _fly(tmp_path: Path, name: str, during=None) -> Path:
    """One `hfv run` flight of SHORT_FLIGHT (hfv.run.fly_one) in ``tmp_path/name``;
    ``during(ports, out)`` runs in a thread while it flies, with the ports fly_one chose
    (hil, plant command, ground telemetry, ground command)."""
    from hfv import run as run_module

    out = tmp_path / name
    out.mkdir()
    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT_FLIGHT)
    ports: list[int] = []
    real_free_port = run_module.free_udp_port

    def recording() -> int:
        ports.append(real_free_port())
        return ports[-1]

    thread = None
    if during is not None:
        thread = threading.Thread(target=lambda: during(ports, out), daemon=True)
    original = run_module.free_udp_port
    run_module.free_udp_port = recording
    try:
        if thread is not None:
            thread.start()
        tlog = run_module.fly_one(str(scenario), "dt-mpsp", out, quiet=True)
    finally:
        run_module.free_udp_port = original
        if thread is not None:
            thread.join(timeout=60)
    return tlog


@pytest.fixture(scope="module")
def clean_flight(tmp_path_factory) -> Path:
    return _fly(tmp_path_factory.mktemp("clean_flight"), "clean")


def _mavloss(tlog: Path, source: tuple[int, int]) -> tuple[int, int]:
    """(packets, lost) of one source, as pymavlink's own mavloss.py counts them."""
    script = Path(sys.executable).parent / "mavloss.py"
    out = subprocess.run([sys.executable, str(script), "--sysid", str(source[0]), "--compid",
                          str(source[1]), str(tlog)], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    total = [line for line in out.stdout.splitlines() if line.startswith("Total")][-1]
    packets, lost = (int(x) for x in
                     __import__("re").findall(r"(\d+) packets, (\d+) lost", total)[0])
    return packets, lost


@pytest.mark.loopback
@pytest.mark.slow
def test_a_clean_flight_counts_no_loss_per_source(clean_flight):
    """On main (3234389) the ground reported ~839 000 packets lost and mavloss.py 93 % on a
    clean flight: components shared counters and every endpoint numbered from 0."""
    ground = json.loads((clean_flight.parent / "dt-mpsp.ground.json").read_text())
    sources = ground["sources"]
    assert sources["1/1"]["lost"] == 0 and sources["1/1"]["received"] > 1000
    assert sources["1/26"]["lost"] == 0 and sources["1/26"]["received"] == 250  # 50 Hz, 5 s
    assert ground["sequence_duplicates"] == 0
    for source in ((1, 1), (1, 26), (255, 190)):
        packets, lost = _mavloss(clean_flight, source)
        assert packets > 0 and lost == 0, source
    # The plant's HIL side (1, 25) reaches the ground forwarded by the flight computer (every
    # packet of it, docs/protocol.md §5), its command-link side (1, 27) on the command link:
    # one path each (issue 13 §1), so the tlog, written in arrival order, holds each source in
    # sequence order and mavloss.py, which reads in file order, counts none lost.
    packets, mavloss_lost = _mavloss(clean_flight, (1, 25))
    assert packets > 1000
    assert sources["1/25"]["lost"] == mavloss_lost == 0
    assert sources["1/25"]["duplicates"] == sources["1/25"]["reordered"] == 0
    packets, mavloss_lost = _mavloss(clean_flight, (1, 27))
    assert packets >= 5 * 10  # 1 Hz HEARTBEAT + 9 counters, 5 s
    assert sources["1/27"]["lost"] == mavloss_lost == 0
    assert sources["1/27"]["duplicates"] == sources["1/27"]["reordered"] == 0


def _documented_mavgraph_command() -> list[str]:
    """The mavgraph.py command of docs/protocol.md §7, as argv (MPLBACKEND=Agg dropped)."""
    import shlex

    text = (Path(__file__).parent.parent / "docs" / "protocol.md").read_text()
    lines = [line for line in text.splitlines() if "mavgraph.py --condition" in line]
    assert len(lines) == 1, lines
    argv = shlex.split(lines[0])
    assert argv[0] == "MPLBACKEND=Agg" and argv[1] == "mavgraph.py"
    return argv[1:]


def _red_pixels(png: Path) -> int:
    """Pixels of mavgraph's first line colour (red) in ``png``: 0 for a plot without data."""
    import matplotlib.image

    image = matplotlib.image.imread(png)
    return int(((image[..., 0] > 0.8) & (image[..., 1] < 0.3) & (image[..., 2] < 0.3)).sum())


@pytest.mark.loopback
@pytest.mark.slow
def test_the_documented_mavgraph_command_plots_a_coefficient_of_a_real_tlog(clean_flight,
                                                                            tmp_path):
    """issue 13 §4: docs/protocol.md §7's mavgraph example plots the twin's CL_a from a run's
    tlog (on main 56f8888 it said ``NAMED_VALUE_FLOAT[CL_a].value``, which matches nothing in
    a tlog: an empty plot). The line is there: red pixels, and as many as the condition
    selects points; the same command with a name that matches nothing draws none."""
    argv = _documented_mavgraph_command()
    script = Path(sys.executable).parent / argv[0]
    env = {**os.environ, "MPLBACKEND": "Agg"}

    def plot(args: list[str], out: Path) -> int:
        args = [str(out) if a == "cl_a.png" else str(clean_flight) if a == "flight.tlog"
                else a for a in args]
        done = subprocess.run([sys.executable, str(script), *args], capture_output=True,
                              text=True, timeout=300, env=env, cwd=tmp_path)
        assert done.returncode == 0, done.stderr
        return _red_pixels(out)

    assert plot(argv[1:], tmp_path / "cl_a.png") > 1000
    nothing = [a.replace('"CL_a"', '"no_such"') for a in argv[1:]]
    assert plot(nothing, tmp_path / "none.png") == 0
    points = sum(1 for _, m in iter_messages(clean_flight, {"NAMED_VALUE_FLOAT"})
                 if m.name == "CL_a")
    assert points > 10  # 5 Hz over the 5 s flight


def _forger(ports: list[int], out: Path) -> None:
    """Forge both ways while the flight flies: wrong-key truth on the ground's command port,
    unsigned datagrams with the flight computer's and the plant's ids on its telemetry port
    from a foreign address. Starts once the flight computer's telemetry is in the tlog (a
    sender that beats the flight computer to the telemetry port is taken for it: the
    documented limit of an unsigned link)."""
    deadline = time.monotonic() + 120
    while len(ports) < 4 and time.monotonic() < deadline:
        time.sleep(0.01)
    tel, gcmd = ports[2], ports[3]
    tlog = out / "dt-mpsp.tlog"

    def onboard_heard():
        try:
            return any(m.get_srcComponent() == 1 for _, m in read_tlog(tlog))
        except (OSError, ValueError):
            return False

    while not onboard_heard() and time.monotonic() < deadline:
        time.sleep(0.05)
    registry = SequenceRegistry()
    wrong_key = MavCodec(wire.PLANT_TRUTH, key=OTHER_KEY, link_id=wire.COMMAND_LINK_ID,
                         sequences=registry)
    truth, onboard = MavCodec(wire.PLANT_TRUTH, sequences=registry), MavCodec(
        wire.ONBOARD, sequences=registry)
    plant = MavCodec(wire.PLANT, sequences=registry)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for k in range(50):
            t_us = 3_510_000 + 20_000 * k  # between the real samples: they cannot mask it
            fake = _truth(t_us, 0.1, h_ft=FORGED_ALTITUDE_M / 0.3048)
            sock.sendto(wrong_key.pack(wire.encode_truth(fake)), ("127.0.0.1", gcmd))
            sock.sendto(b"".join([
                onboard.pack(wire.encode_heartbeat(wire.ONBOARD)),
                truth.pack(wire.encode_truth(fake)),
                plant.pack(wire.encode_named_int("cmd_ok", 99)),
                onboard.pack(wire.encode_named_float("CL_a", 1e30, t_us // 1000))]),
                ("127.0.0.1", tel))
            time.sleep(0.02)


def _figures(summary: dict) -> str:
    """A summary from the log without what depends on the wall clock, as text."""
    return json.dumps({k: v for k, v in summary.items() if k != "mpsp_solve_ms"},
                      sort_keys=True)


@pytest.mark.loopback
@pytest.mark.slow
def test_forging_both_ways_leaves_the_summary_unchanged(clean_flight, tmp_path):
    """On main (3234389): 50 wrong-key truth packets, refused and counted, still went into
    the tlog and moved the reported after-fault altitude RMS from 0.63 m to 189 m (this
    test's forgeries, run against main's code: 1.76 m → 79 670 m)."""
    from ground.analysis.report import report_log

    forged_tlog = _fly(tmp_path, "forged", during=_forger)
    scenario = str(tmp_path / "short.toml")
    clean, forged = (report_log(t, scenario, None) for t in (clean_flight, forged_tlog))
    assert _figures(forged) == _figures(clean)
    assert forged["log_records_refused"] == {}  # the ground kept the forgeries out
    ground = json.loads((forged_tlog.parent / "dt-mpsp.ground.json").read_text())
    refused = ground["refused"]
    assert refused["by_reason"]["command/bad_signature"] >= 1
    assert refused["by_reason"]["telemetry/foreign_address"] == 4 * 50
    assert ground["links"]["command"]["endpoint"]["bad_signature"] == 50
    # the main tlog holds none of it; the forensic tlog beside it holds the forgeries
    assert all(wire.decode_truth(m).state[0] > 80_000 for _, m in read_tlog(forged_tlog)
               if m.get_type() == "DEBUG_FLOAT_ARRAY" and m.name == wire.TRUTH_NAME)
    assert not any(m.get_type() == "NAMED_VALUE_INT" and m.value == 99
                   for _, m in read_tlog(forged_tlog))
    kept = read_tlog(refused["tlog"])
    assert Path(refused["tlog"]) == forged_tlog.with_name("dt-mpsp.refused.tlog")
    assert len(kept) == refused["records"] >= 200
    assert ground["sources"]["1/1"]["lost"] == 0 and ground["sources"]["1/26"]["lost"] == 0
    # stock mavlogdump reads both
    for path in (forged_tlog, Path(refused["tlog"])):
        dump = subprocess.run([sys.executable, str(_mavlogdump()), "--types", "HEARTBEAT",
                               str(path)], capture_output=True, text=True, timeout=300)
        assert dump.returncode == 0 and "HEARTBEAT" in dump.stdout, dump.stderr


def _shim(listen: socket.socket, to: tuple[str, int], drop: set[int], count: int) -> None:
    """Forward ``count`` datagrams from ``listen`` to ``to``, dropping those whose index
    (0-based) is in ``drop``."""
    listen.settimeout(30)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as out:
        for index in range(count):
            datagram, _ = listen.recvfrom(65_535)
            if index not in drop:
                out.sendto(datagram, to)


@pytest.mark.loopback
def test_datagrams_dropped_on_the_way_are_counted_lost_per_source(tmp_path):
    """A shim between a flight computer stand-in and the ground drops 7 of 200 datagrams,
    each holding one forwarded plant packet (1, 25) and two of the computer's own (1, 1):
    the ground counts exactly 7 and 14 lost, and so does pymavlink's mavloss.py on its tlog.
    On main (3234389) the two sources shared one count per system."""
    telemetry_port = free_udp_port()
    log, summary_path = tmp_path / "dropped.tlog", tmp_path / "dropped.json"
    listener = subprocess.Popen(
        [*_hfv(), "ground", "listen", "--out", str(log), "--plant", "127.0.0.1:9",
         "--telemetry-bind", f"127.0.0.1:{telemetry_port}", "--summary", str(summary_path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    count, drop = 201, {3, 4, 50, 51, 52, 120, 199}  # datagram 0: the HEARTBEAT
    shim_socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    shim_socket.bind(("127.0.0.1", 0))
    shim = threading.Thread(target=_shim, args=(shim_socket, ("127.0.0.1", telemetry_port),
                                                drop, count), daemon=True)
    shim.start()
    registry = SequenceRegistry()
    plant, onboard = MavCodec(wire.PLANT, sequences=registry), MavCodec(wire.ONBOARD,
                                                                         sequences=registry)
    try:
        _wait_for(lambda: _records(log, "HEARTBEAT"), what="the ground to start")
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
            sender.sendto(onboard.pack(wire.encode_heartbeat(wire.ONBOARD)),
                          shim_socket.getsockname())
            time.sleep(0.2)  # the ground learns the flight computer before its frames
            for k in range(1, count):
                sender.sendto(b"".join([
                    plant.pack(wire.encode_named_int("rx_bad", 0, k)),
                    onboard.pack(wire.encode_named_float("mpsp_ms", 0.5, k)),
                    onboard.pack(wire.encode_named_float("fc_status", 0.0, k))]),
                    shim_socket.getsockname())
                time.sleep(0.002)
        shim.join(timeout=60)
        _wait_for(lambda: len(_records(log, "NAMED_VALUE_FLOAT")) >= 2 * (count - 1 - len(drop)),
                  what="every datagram the shim passed in the tlog")
    finally:
        _stop(listener)
        shim_socket.close()
    sources = json.loads(summary_path.read_text())["sources"]
    assert sources["1/25"] == {"received": count - 1 - len(drop), "lost": len(drop),
                               "reordered": 0, "duplicates": 0}
    assert sources["1/1"]["lost"] == 2 * len(drop)
    assert _mavloss(log, (1, 25))[1] == len(drop)
    assert _mavloss(log, (1, 1))[1] == 2 * len(drop)


def test_status_keeps_the_plants_forwarded_counters_out_of_the_computers_values():
    status = StationStatus()
    registry = SequenceRegistry()
    forwarded = wire.encode_named_int("rx_bad", 3)
    MavCodec(wire.PLANT, sequences=registry).pack(forwarded)
    own = wire.encode_named_float("mpsp_ms", 0.4, 0)
    MavCodec(wire.ONBOARD, sequences=registry).pack(own)
    for msg in (forwarded, own):
        status.on_received("telemetry", msg, now_s=1.0)
    assert status.onboard.values == {"mpsp_ms": pytest.approx(0.4)}
    assert status.sequences.as_dict().keys() == {"1/1", "1/25"}
