"""The log readers take only accepted records from their expected sources (issue 12 §2).

A flight's log is written in process (``hfv.simlog``: the plant's and the flight
computer's packets as the ground logs them, truth included), then forged records are
appended: from the wrong source, with values out of range, with a time a uint64 allows and
no flight reaches. The readers (``ground.analysis.logdata`` for the summary, report and plots;
``ground.analysis.analyze`` for ``hfv analyze``) must give the same figures as on the clean log and
count each forged record by reason, never raise.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from ground.analysis import analyze
from ground.analysis.logdata import read_run, summarise
from ground.telemetry_log import MAX_SIM_TIME_US, TelemetryLog
from hfv.simlog import EPOCH_US, fly_to_tlog
from hil import wire
from hil.link import MavCodec, SequenceRegistry
from hil.measurements import ActuatorCommand
from hil.mission import Mission
from hil.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
KEY = bytes(range(32))
SCENARIO = """
name = "reader_flight"
seed = 2
duration_s = 4.0
[sensors]
noise = true
"""
FAULT_TIME_S = 2.0


@pytest.fixture(scope="module")
def clean_log(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("logdata")
    scenario = folder / "reader.toml"
    scenario.write_text(SCENARIO)
    return fly_to_tlog(str(scenario), folder / "clean.tlog", controller="dt-mpsp",
                       with_truth=True)


def _mission():
    return Mission.of(load_scenario("paper"))


def _figures(summary: dict) -> str:
    """A summary without its count of refused records, as text (NaN equals NaN there)."""
    return json.dumps({k: v for k, v in summary.items() if k != "log_records_refused"},
                      sort_keys=True)


def _summary(path) -> str:
    return _figures(summarise(read_run(path), _mission(), FAULT_TIME_S))


def _truth_message(t_us: int, h_m: float = 25_908.0, fill: float = 0.5):
    data = [fill] * 58
    data[0] = h_m
    data[wire.TRUTH_N_EXTRA] = 0.0
    return wire.mavlink.MAVLink_debug_float_array_message(t_us, b"truth", wire.TRUTH_ARRAY_ID,
                                                          data)


def _onboard_message(t_us: int, flags: float = 0.0, fill: float = 0.1):
    data = [fill] * 58
    data[43] = flags
    return wire.mavlink.MAVLink_debug_float_array_message(t_us, b"onboard",
                                                          wire.ONBOARD_ARRAY_ID, data)


def _forge(clean: Path, out: Path, packets: list[bytes]) -> Path:
    out.write_bytes(clean.read_bytes())
    with TelemetryLog(out) as log:
        for k, packet in enumerate(packets):
            log.write(packet, EPOCH_US + 1_000_000 + k)
    return out


def _codec(identity, **kwargs) -> MavCodec:
    return MavCodec(identity, sequences=SequenceRegistry(), **kwargs)


def test_forged_and_absurd_records_are_counted_and_change_nothing(clean_log, tmp_path):
    """On main (3234389), read_run took truth, telemetry and commands from any record: the
    first forged truth below moved the after-fault altitude RMS, and the onboard record with
    an infinite flag word raised OverflowError out of ``hfv report``."""
    wrong_plant = _codec(wire.PLANT)  # (1, 25): not the truth component
    truth = _codec(wire.PLANT_TRUTH)
    signed_on_telemetry = _codec(wire.PLANT_TRUTH, key=KEY, link_id=wire.TELEMETRY_LINK_ID)
    onboard = _codec(wire.ONBOARD)
    stranger = _codec(wire.Identity(7, 1, 0, 0))
    command = wire.encode_actuator_command(ActuatorCommand(t_us=2_000_000, phi=0.9,
                                                           elevator=0.3))
    packets = [
        # from the wrong source: a crashing truth from (1, 25), onboard and ack from a stranger
        wrong_plant.pack(_truth_message(2_500_000, h_m=-1e5)),
        stranger.pack(_onboard_message(2_500_000)),
        onboard.pack(wire.encode_command_ack(wire.MAV_CMD_INJECT_FAILURE,
                                             wire.MAV_RESULT_DENIED, 255, 190)),
        signed_on_telemetry.pack(_truth_message(2_520_000, h_m=0.0)),  # not the command link
        # out of range: NaN, inf, huge, a uint64 time no flight reaches
        truth.pack(_truth_message(2_540_000, h_m=math.nan)),
        truth.pack(_truth_message(2_560_000, h_m=math.inf)),
        truth.pack(_truth_message(2_580_000, h_m=3e38)),
        truth.pack(_truth_message(2**64 - 1)),
        onboard.pack(_onboard_message(2_600_000, flags=math.inf)),  # OverflowError on main
        onboard.pack(_onboard_message(2_620_000, flags=math.nan)),
        onboard.pack(_onboard_message(2**64 - 1)),
    ]
    packets.append(wrong_plant.pack(command))  # a command from (1, 25), not the computer
    forged = _forge(clean_log, tmp_path / "forged.tlog", packets)
    run = read_run(forged)
    assert run.refused == {"out_of_range": 7,
                           "unexpected_source": 5}
    assert _summary(forged) == _summary(clean_log)
    assert read_run(clean_log).refused == {}
    # hfv report gives the same summary, with the count, and exits 0
    report = subprocess.run([sys.executable, "-m", "hfv.cli", "report", str(forged),
                             "--scenario", "paper", "--json"], capture_output=True, text=True,
                            timeout=300, cwd=ROOT)
    assert report.returncode == 0, report.stderr
    result = json.loads(report.stdout)
    assert result["log_records_refused"] == run.refused
    clean = summarise(read_run(clean_log), _mission(), 10.0)  # the paper's fault time
    assert _figures({k: result[k] for k in clean}) == _figures(clean)


def test_unsigned_truth_in_a_signed_log_is_refused(clean_log, tmp_path):
    """The plant signs its truth on a keyed command link: in a log whose truth is signed, an
    unsigned truth record is not the plant's."""
    signed = _codec(wire.PLANT_TRUTH, key=KEY, link_id=wire.COMMAND_LINK_ID)
    unsigned = _codec(wire.PLANT_TRUTH)
    clean = tmp_path / "signed.tlog"
    with TelemetryLog(clean) as log:
        for k in range(10):
            log.write(signed.pack(_truth_message(k * 20_000, h_m=25_908.0 + k)), EPOCH_US + k)
    forged = _forge(clean, tmp_path / "mixed.tlog",
                    [unsigned.pack(_truth_message(k * 20_000 + 10_000, h_m=0.0))
                     for k in range(3)])
    run = read_run(forged)
    assert run.refused == {"unsigned_truth_in_signed_log": 3}
    assert run.truth_t.size == 10 and run.truth_state[:, 0].min() > 80_000  # ft


def test_a_log_with_only_forged_truth_is_refused_with_a_message(tmp_path):
    path = tmp_path / "only_forged.tlog"
    with TelemetryLog(path) as log:
        log.write(_codec(wire.PLANT).pack(_truth_message(0)), EPOCH_US)
    with pytest.raises(ValueError, match="unexpected_source"):
        read_run(path)


def test_analyze_reads_measured_data_only_from_the_plant(clean_log, tmp_path):
    """Measured frames from another source (a HIL_SENSOR from (1, 1)), stamped beyond any
    flight, or with a huge or NaN value (between the real frames, where they would make
    frames of their own) are counted, not analysed."""
    frames, bad, counts = analyze.read_frames(clean_log)
    assert counts["refused"] == {} and bad == 0
    real = next(m for _, m in analyze.iter_messages(clean_log, {"HIL_SENSOR"}))
    fake = wire.mavlink.MAVLink_hil_sensor_message(
        real.time_usec + 2_000, 1e30, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x3F, 0)
    late = wire.mavlink.MAVLink_hil_sensor_message(
        MAX_SIM_TIME_US + 1, 0, 0, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x3F, 0)
    huge = wire.mavlink.MAVLink_hil_sensor_message(
        real.time_usec + 6_000, 3e38, 0, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x3F, 0)
    nan = wire.mavlink.MAVLink_hil_sensor_message(
        real.time_usec + 10_000, math.nan, 0, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x3F, 0)
    plant = _codec(wire.PLANT)
    forged = _forge(clean_log, tmp_path / "measured.tlog",
                    [_codec(wire.ONBOARD).pack(fake), plant.pack(late), plant.pack(huge),
                     plant.pack(nan)])
    forged_frames, forged_bad, forged_counts = analyze.read_frames(forged)
    assert forged_counts["refused"] == {"unexpected_source": 1, "out_of_range": 3}
    assert forged_bad == 0 and len(forged_frames) == len(frames)
    assert [f.t_us for f in forged_frames] == [f.t_us for f in frames]
