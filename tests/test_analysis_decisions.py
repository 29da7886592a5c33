"""What ``hfv analyze`` decides and reports (issue 14 points 3–6): logs that hold only
measurements (and the refusal of those it cannot read), faulted flights (change detection
and segments), the accelerometer-bias test's σ, and near-collinear candidates.

Flights: :func:`hfv.simlog.analysis_flight_toml` flown by :func:`hfv.simlog.fly_to_tlog`
(15 s, nominal-mpsp, 0.2° elevator multisine). A measurements-only log is made from one by
rewriting its records with pymavlink as another source would send them: ODOMETRY velocity in
the body frame FRD (``child_frame_id`` BODY_FRD), ACTUATOR_OUTPUT_STATUS with the measured
positions only (``active`` = channels 0, 1; no command, no saturation mask).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from ground.analysis import analyze, segments
from ground.telemetry_log import TelemetryLog, read_tlog
from hfv.simlog import analysis_flight_toml, fly_to_tlog
from hil import wire
from hil.link import MavCodec, SequenceRegistry

mavlink = wire.mavlink


def _fly(folder: Path, name: str, seed: int = 1, extra: str = "", faults: bool = False,
         **kwargs) -> Path:
    scenario = folder / f"{name}.toml"
    scenario.write_text(analysis_flight_toml(seed, name=name, **kwargs) + extra)
    return fly_to_tlog(scenario, folder / f"{name}.tlog", faults=faults)


@pytest.fixture(scope="module")
def clean_log(tmp_path_factory) -> Path:
    return _fly(tmp_path_factory.mktemp("decisions"), "clean", seed=1)


# ------------------------------------------------------------ measurements-only logs (5)


def _ned_to_body(q, v_ned):
    """v_b = Rᵀ(q)·v_ned (the inverse of wire.body_to_ned)."""
    basis = np.array([wire.body_to_ned(q, e) for e in np.eye(3)]).T  # columns R·e_i = R
    return basis.T @ np.asarray(v_ned, float)


def rewrite(log: Path, out: Path, odometry_frame: int | None = mavlink.MAV_FRAME_BODY_FRD,
            positions_only: bool = True, active: int | None = None) -> Path:
    """``log`` as a source that sends only measurements would write it: ODOMETRY velocity in
    ``odometry_frame`` (rotated from NED into the body frame when it is a body frame; None:
    unchanged), ACTUATOR_OUTPUT_STATUS with only δe and Φ (commands and mask zeroed, ``active``
    = 0b11, or ``active`` if given). Re-packed from the same source (the plant's identity)."""
    codec = MavCodec(wire.PLANT, sequences=SequenceRegistry())
    with TelemetryLog(out) as new:
        for stamp, msg in read_tlog(log):
            kind = msg.get_type()
            if kind == "ODOMETRY" and odometry_frame is not None:
                v = [msg.vx, msg.vy, msg.vz]
                if odometry_frame in wire.BODY_VELOCITY_FRAMES:
                    v = _ned_to_body(msg.q, v).tolist()
                msg = mavlink.MAVLink_odometry_message(
                    msg.time_usec, msg.frame_id, odometry_frame, msg.x, msg.y, msg.z, msg.q,
                    *v, msg.rollspeed, msg.pitchspeed, msg.yawspeed, msg.pose_covariance,
                    msg.velocity_covariance, msg.reset_counter, msg.estimator_type,
                    msg.quality)
            elif kind == "ACTUATOR_OUTPUT_STATUS" and positions_only:
                values = [0.0] * 32
                values[:2] = msg.actuator[:2]
                msg = mavlink.MAVLink_actuator_output_status_message(
                    msg.time_usec, 0b11 if active is None else active, values)
            elif kind in ("HIL_SENSOR", "HIL_ACTUATOR_CONTROLS", "ODOMETRY",
                          "ACTUATOR_OUTPUT_STATUS"):
                new.write(msg.get_msgbuf(), stamp)  # untouched: the original bytes
                continue
            else:
                continue
            new.write(codec.pack(msg), stamp)
    return out


def test_body_to_ned_of_a_pitch_quaternion():
    theta = math.radians(5.0)
    v = wire.body_to_ned(wire.pitch_quaternion(theta), [100.0, 0.0, 2.0])
    assert v == pytest.approx([100 * math.cos(theta) + 2 * math.sin(theta), 0.0,
                               -100 * math.sin(theta) + 2 * math.cos(theta)], rel=1e-12)


def test_measurement_only_decoding_equals_the_default_on_this_projects_frames(clean_log):
    """A frame of this project's plant decodes to the same SensorFrame either way (the
    flight computer keeps the default decoder)."""
    records = [m for _, m in read_tlog(clean_log)][:400]
    frames = {}
    for m in records:
        if m.get_type() in ("HIL_SENSOR", "ODOMETRY", "ACTUATOR_OUTPUT_STATUS"):
            frames.setdefault(int(m.time_usec), []).append(m)
    assert len(frames) > 50
    for group in frames.values():
        a = wire.decode_sensor_frame(group)
        b = wire.decode_sensor_frame(group, measurements_only=True)
        assert repr(a) == repr(b)


def test_the_default_decoder_still_refuses_body_velocity_and_positions_only(clean_log):
    msg = next(m for _, m in read_tlog(clean_log) if m.get_type() == "ACTUATOR_OUTPUT_STATUS")
    positions = mavlink.MAVLink_actuator_output_status_message(msg.time_usec, 0b11,
                                                               list(msg.actuator))
    with pytest.raises(wire.WrongMessageError):
        wire.decode_actuator_status(positions)
    sample = wire.decode_actuator_positions(positions)
    assert sample.saturation is None and math.isnan(sample.elevator_command)
    assert sample.elevator == msg.actuator[0]


@pytest.fixture(scope="module")
def measured_only_log(clean_log, tmp_path_factory) -> Path:
    return rewrite(clean_log, tmp_path_factory.mktemp("measured") / "measured.tlog")


def test_a_log_of_measurements_only_is_analysed_like_the_full_log(clean_log, measured_only_log):
    full, *_ = analyze.analyze(clean_log)
    measured, _, data, _ = analyze.analyze(measured_only_log)
    assert measured["bad_frames"] == 0 and measured["decode_failures"] == {}
    assert measured["frames"] == full["frames"]
    assert measured["saturation_inferred_frames"] == measured["frames"]
    assert full["saturation_inferred_frames"] == 0
    # the same samples (no limit hit on this flight, by the mask or by the positions)
    assert measured["samples"] == full["samples"]
    for c in ("CL", "CD", "CM"):
        a, b = full["channels"][c], measured["channels"][c]
        assert b["added"] == a["added"] == []
        # the body velocity rotated back differs from the NED one by float32 rounding: the
        # same fit (measured: residual RMS equal to 1e-5; C_D's α², α, nearly collinear
        # over the 0.1° α range, move by 0.5 %, every other coefficient by < 1e-4)
        assert b["residual_rms_before"] == pytest.approx(a["residual_rms_before"], rel=1e-4)
        for name, value in a["declared_coefficients"].items():
            assert b["declared_coefficients"][name] == pytest.approx(value, rel=1e-2)


def test_saturation_is_inferred_from_the_positions_at_the_limits():
    from hil.measurements import ActuatorSample, ActuatorSaturation, SensorFrame

    limit = math.radians(30.0)
    positions = [(0.0, 0.5), (limit - math.radians(0.05), 0.5), (0.1, 0.5),
                 (0.1 + math.radians(0.4), 0.5), (0.1 + math.radians(0.4), 1.2),
                 (0.1 + math.radians(0.4), 0.5)]
    frames = [SensorFrame(t_us=4000 * k, actuators=ActuatorSample(
        4000 * k, de, phi, math.nan, math.nan, saturation=None))
        for k, (de, phi) in enumerate(positions)]
    out, inferred = analyze.infer_saturation(frames)
    assert inferred == len(frames)
    bits = [f.actuators.saturation for f in out]
    s = ActuatorSaturation
    assert bits[0] == 0
    assert bits[1] & s.ELEVATOR_POSITION
    assert bits[2] & s.ELEVATOR_RATE  # 30° in 4 ms
    assert bits[3] == s.ELEVATOR_RATE  # 0.4° in 4 ms = 100 °/s
    assert bits[4] == s.PHI_POSITION
    assert bits[5] == 0
    # a mask that is there is kept
    kept, n = analyze.infer_saturation([SensorFrame(t_us=0, actuators=ActuatorSample(
        0, limit, 0.5, limit, 0.5, saturation=0))])
    assert n == 0 and kept[0].actuators.saturation == 0


def test_refusal_says_how_many_frames_failed_on_which_field_and_why(clean_log, tmp_path):
    bad = rewrite(clean_log, tmp_path / "local_frd.tlog",
                  odometry_frame=mavlink.MAV_FRAME_LOCAL_FRD, positions_only=False)
    n_frames = sum(1 for _, m in read_tlog(clean_log) if m.get_type() == "HIL_SENSOR")
    n_odometry = sum(1 for _, m in read_tlog(clean_log) if m.get_type() == "ODOMETRY")
    with pytest.raises(analyze.AnalysisInputError) as info:
        analyze.analyze(bad)
    text = str(info.value)
    # the frames with an ODOMETRY fail; those without one decode but are never trusted
    assert "only 0 trusted frames in the log" in text
    assert f"{n_odometry} of {n_frames} frames failed to decode" in text
    assert f"{n_odometry} × WrongMessageError: ODOMETRY.child_frame_id = 20 (LOCAL_FRD)" in text
    assert "the velocity must be in LOCAL_NED (1) or a body frame" in text
    bad = rewrite(clean_log, tmp_path / "no_phi.tlog", odometry_frame=None, active=0b1)
    with pytest.raises(analyze.AnalysisInputError) as info:
        analyze.analyze(bad)
    text = str(info.value)
    assert "ACTUATOR_OUTPUT_STATUS.active = 0x1: the measured positions" in text
    assert "frames failed to decode" in text


def test_refusal_from_the_command_line_exit_2(clean_log, tmp_path, capsys):
    bad = rewrite(clean_log, tmp_path / "local_frd.tlog",
                  odometry_frame=mavlink.MAV_FRAME_LOCAL_FRD, positions_only=False)
    assert analyze.main([str(bad)]) == 2
    err = capsys.readouterr().err
    assert "frames failed to decode" in err and "ODOMETRY.child_frame_id" in err


# ------------------------------------------------------------------ faulted flights (6)

#: The Table 1 damage (hil/scenarios/paper.toml) in the middle of a 15 s analysis flight.
FAULT_S = 7.5
FAULT = f"""
[[faults]]
time_s = {FAULT_S}
unit = "airframe"
type = "damage"
severity = 0.6
"""


@pytest.fixture(scope="module")
def faulted(tmp_path_factory):
    log = _fly(tmp_path_factory.mktemp("faulted"), "faulted", seed=1, extra=FAULT, faults=True)
    return analyze.analyze(log)[0]


def test_a_change_of_the_coefficients_is_found_at_the_fault(faulted):
    """Measured (seed 1): one change at 7.508 s (7.516 s before the timing of issue 14 §1),
    Σ_c F 4.5e4 (C_L 4.2e4, C_D 833, C_M 1851) against the threshold 60; the same flight
    without the fault: largest 10.6."""
    changes = faulted["change_points"]
    assert len(changes) == 1
    assert changes[0]["t_s"] == pytest.approx(FAULT_S, abs=0.1)
    assert changes[0]["statistic"] > 10 * segments.CHANGE_THRESHOLD
    assert all(v > segments.CHANGE_THRESHOLD for v in changes[0]["channel_statistic"].values())
    assert faulted["model_notes"][0].startswith(
        f"the coefficients change at {changes[0]['t_s']:.2f} s")


def test_a_faulted_log_is_analysed_in_its_segments(faulted):
    """The whole-log fit adds spurious terms (measured, seed 1: C_D `qhat`, C_M `eta1`,
    `mach`, `de2`); each side of the fault alone adds nothing."""
    assert sum(len(e["added"]) for e in faulted["channels"].values()) > 0  # the whole log
    before, after = faulted["segments"]
    assert before["window_s"][0] == analyze.SKIP_S
    assert before["window_s"][1] == pytest.approx(faulted["change_points"][0]["t_s"], abs=1e-3)
    assert after["window_s"][0] == pytest.approx(
        faulted["change_points"][0]["t_s"] + segments.SETTLE_S)
    assert after["window_s"][1] is None
    for part in (before, after):
        assert part["samples"] >= analyze.MIN_SAMPLES
        for c in ("CL", "CD", "CM"):
            assert part["channels"][c]["added"] == [], (part["window_s"], c)
        assert part["sensors"] == {}
    # the damage: every coefficient × 0.6 (measured: C_L_alpha after/before 0.621)
    ratio = (after["channels"]["CL"]["declared_coefficients"]["CL_alpha"]
             / before["channels"]["CL"]["declared_coefficients"]["CL_alpha"])
    assert ratio == pytest.approx(0.6, rel=0.05)


def test_no_change_and_no_segments_on_a_clean_flight(clean_log):
    report, *_ = analyze.analyze(clean_log)
    assert report["change_points"] == [] and "segments" not in report
    assert report["largest_change"]["statistic"] < segments.CHANGE_THRESHOLD


def test_segments_are_printed_and_can_be_switched_off(faulted, tmp_path, capsys):
    import io

    out = io.StringIO()
    analyze.print_report(faulted, out)
    text = out.getvalue()
    t_change = faulted["change_points"][0]["t_s"]  # 7.508 s (seed 1)
    assert "changes of the coefficients" in text and f"{t_change:.2f} s (F " in text
    assert f"=== segment 1: 3 s to {t_change:g} s" in text
    assert f"=== segment 2: {t_change + segments.SETTLE_S:g} s to the end" in text
    report = analyze._clean(faulted)
    assert report["segments"][1]["window_s"][1] is None


def test_segment_windows():
    change = segments.Change(7.5, 100.0, 60.0, {})
    assert segments.segments([change], 3.0, math.inf) == [(3.0, 7.5 - 1e-6),
                                                          (7.5 + segments.SETTLE_S, math.inf)]
    assert segments.segments([], 3.0, 9.0) == [(3.0, 9.0)]


def test_false_positives_summarises_faulted_flights():
    from tools.false_positives import summarise_faulted

    def fit(added=()):
        return {"channels": {c: {"added": [{"effect": a, "statistic": 30.0} for a in added
                                           if c == "CD"], "sensor_effects": []}
                             for c in ("CL", "CD", "CM")},
                "sensors": {}, "largest_first_screening": {"statistic": 30.0}}

    rows = [{"seed": 1, **fit(["mach"]), "fault_s": 7.5, "change_points": [7.52],
             "segments": [fit(), fit(["mach"])], "after_fault": fit(["mach"])},
            {"seed": 2, **fit(), "fault_s": 7.5, "change_points": [7.5, 12.0],
             "segments": [fit(), fit(), fit()], "after_fault": fit()},
            {"seed": 3, **fit(), "fault_s": 7.5, "change_points": [], "after_fault": None}]
    s = summarise_faulted(rows)
    assert s["fault_found"]["flights"] == 2 and s["fault_missed_seeds"] == [3]
    assert s["extra_change_points"] == 1
    assert s["after_fault"]["overall_per_flight"]["false_positives"] == 1
    assert s["after_fault"]["flights"] == 2
    assert s["before_fault"]["overall_per_flight"]["false_positives"] == 0
    assert s["whole_log"]["flights"] == 3


@pytest.mark.slow
def test_the_paper_flight_change_found_and_segments_clean(tmp_path):
    """The `paper` scenario (30 s, +1000 ft climb, Table 1 damage at 10 s): the whole log
    gets spurious terms (measured: 7, `mach` in all three channels, α³ in C_D and C_M,
    η̂1 and δe² in C_M), the change is found at 10.01 s (F 1.2e5) and the segment after it
    adds nothing. The segment before it (3–10 s, the climb's start) adds `mach` in C_L at F
    31.6 since the timing of issue 14 §1 (nothing before): at most that one term."""
    report, *_ = analyze.analyze(fly_to_tlog("paper", tmp_path / "paper.tlog", faults=True))
    assert sum(len(e["added"]) for e in report["channels"].values()) >= 3
    assert [round(c["t_s"], 1) for c in report["change_points"]] == [10.0]
    before, after = report["segments"]
    assert all(after["channels"][c]["added"] == [] for c in ("CL", "CD", "CM"))
    assert sum(len(before["channels"][c]["added"]) for c in ("CL", "CD", "CM")) <= 1


# ------------------------------------------------------- the accelerometer-bias test (4)


def test_batch_means_sigma_is_the_scatter_of_the_mean_of_an_autocorrelated_series():
    """AR(1) series, φ = 0.99 (a correlation time of 100 samples, as the bias state's 0.4 s
    in 4 ms frames), n = 3000: the batch-means σ against the spread of the means over 400
    series, and the naive σ/√n, 7× too small."""
    from ground.analysis.sensor_bias import batch_means_sigma

    rng = np.random.default_rng(7)
    phi, n = 0.99, 3000
    means, sigmas = [], []
    for _ in range(400):
        w = rng.standard_normal(n + 500)
        x = np.empty_like(w)
        x[0] = w[0]
        for k in range(1, len(w)):
            x[k] = phi * x[k - 1] + w[k]
        x = x[500:]
        means.append(x.mean())
        sigmas.append(batch_means_sigma(x))
    spread = float(np.std(means))
    assert float(np.median(sigmas)) == pytest.approx(spread, rel=0.3)
    assert float(np.std(x) / math.sqrt(n)) < spread / 4
    assert math.isnan(batch_means_sigma(np.ones(5)))


@pytest.fixture(scope="module")
def small_bias(tmp_path_factory):
    """A z accelerometer bias of 0.05 m/s² (5 mg; file units ft/s²) on the seed-1 flight."""
    log = _fly(tmp_path_factory.mktemp("small_bias"), "small_bias", seed=1,
               imu={"accel_bias": [0.0, 0.0, 0.05 / 0.3048]})
    return analyze.analyze(log)[0]


def test_a_small_accelerometer_bias_is_found(small_bias):
    """Measured: b̂ 0.0505 ± 0.0033 m/s² (batch means), statistic 240; truth 0.0495 (0.05 +
    the seed's turn-on draw −0.0005); with the filter's σ (0.029) it was statistic 3."""
    [acc] = small_bias["sensors"]["accelerometer"]["added"]
    assert acc["effect"] == "accel_bias_z" and acc["unit"] == "m/s²"
    assert acc["coefficient"] == pytest.approx(0.0495, abs=0.005)
    assert acc["sigma"] < 0.01 < acc["filter_sigma"]
    assert acc["statistic"] > 4 * acc["threshold"]
    assert "gyro" not in small_bias["sensors"]
    for c in ("CL", "CD", "CM"):
        assert small_bias["channels"][c]["added"] == []


def test_no_bias_reported_on_the_clean_flight(clean_log):
    """Measured (seed 1): statistics x 1.0, z 0.0, q 1.7; 16 clean flights: at most 7.5."""
    report, *_ = analyze.analyze(clean_log)
    assert report["sensors"] == {}
    for e in report["sensor_bias_tests"]:
        assert e["statistic"] < 5.0, e
        assert e["sigma"] < e["filter_sigma"] / 3


# ------------------------------------------------------------ near-collinear candidates (3)


def _cubic_lift(tmp_path_factory, seed):
    """The identification manoeuvre with C_L α³ = 40 (tests/test_analyze_flights.py)."""
    log = _fly(tmp_path_factory.mktemp(f"cubic{seed}"), f"cubic{seed}", seed=seed,
               manoeuvre=True, effects={"CL_alpha3": 40.0})
    return analyze.analyze(log)[0]


@pytest.mark.slow
def test_a_near_collinear_runner_up_is_reported_with_both_fits(tmp_path_factory, capsys):
    """Seed 2 adds α² (F 38.3, 2.52 ± 0.26 in the model it entered) where the truth is α³;
    α³ in its place scores 31.1 (81 %), 38.67 ± 4.2 (truth 40), the columns' correlation
    given the declared model 0.88."""
    from ground.analysis.effects import NEAR_F_RATIO

    report = _cubic_lift(tmp_path_factory, 2)
    cl = report["channels"]["CL"]
    near = {n["effect"]: n for n in cl["near_alternatives"]}
    assert "alpha2" in [a["effect"] for a in cl["added"]]
    n = near["alpha2"]
    assert n["runner_up"]["effect"] == "alpha3"
    assert n["runner_up"]["statistic"] >= NEAR_F_RATIO * n["statistic"]
    assert n["runner_up"]["coefficient"] == pytest.approx(40.0, rel=0.2)
    assert n["runner_up"]["sigma"] > 0 and n["sigma"] > 0
    assert n["runner_up"]["unit"] == "1/rad³" and n["unit"] == "1/rad²"
    assert 0.8 < abs(n["correlation"]) < 1.0
    for c in ("CD", "CM"):
        assert report["channels"][c]["near_alternatives"] == []
    out = __import__("io").StringIO()
    analyze.print_report(analyze._clean(report), out)
    assert "~ alpha2 or alpha3: nearly interchangeable here" in out.getvalue()
    assert f"alpha3 {n['runner_up']['coefficient']:.2f}" in out.getvalue()  # 38.67 ± 4.2


@pytest.mark.slow
def test_a_clear_winner_gets_no_runner_up(tmp_path_factory):
    """Seed 1 adds α³ (F 263.7, right); the best alternative, α·δe, scores 132.3 (50 %)."""
    report = _cubic_lift(tmp_path_factory, 1)
    cl = report["channels"]["CL"]
    assert [a["effect"] for a in cl["added"]] == ["alpha3"]
    assert cl["near_alternatives"] == []


def test_bias_test_is_not_made_on_a_short_window():
    """A window shorter than MIN_WINDOW_S is listed untested (statistic 0, σ NaN), even with
    a large bias: its batch means have too few degrees of freedom."""
    from ground.analysis.sensor_bias import MIN_WINDOW_S, BiasTracker

    tracker = BiasTracker()
    t = np.arange(0.0, MIN_WINDOW_S - 1.0, 0.004)
    rng = np.random.default_rng(3)
    tracker.rows = [(tk, 0.0, 1.0 + 0.01 * rng.standard_normal(), 0.0, 0.1, 0.1, 1e-5)
                    for tk in t]
    found, tested = tracker.effects(0.0, 25.0)
    assert found == {}
    assert all("untested" in e and e["statistic"] == 0.0 for e in tested)
    t = np.arange(0.0, MIN_WINDOW_S + 1.0, 0.004)
    tracker.rows = [(tk, 0.0, 1.0 + 0.01 * rng.standard_normal(), 0.0, 0.1, 0.1, 1e-5)
                    for tk in t]
    found, tested = tracker.effects(0.0, 25.0)
    assert "accelerometer" in found and "untested" not in tested[1]


# ------------------------------------------------------------ progress (issue 13 §5)

def test_hfv_analyze_shows_its_progress_on_a_terminal_only(clean_log, monkeypatch):
    import io

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    screen = Terminal()
    monkeypatch.setattr(sys, "stderr", screen)
    analyze.analyze(clean_log, quiet=False)
    text = screen.getvalue()
    assert "hfv analyze: estimating: sim 0.0 of 15.0 s   0%" in text
    assert "hfv analyze: fitting: 2 of 2 fits 100%" in text and "left" in text
    screen.truncate(0)
    analyze.analyze(clean_log)  # a library call: quiet unless asked
    assert screen.getvalue() == ""
