"""hfv analyze (issue 5) on identification-manoeuvre flights, sensor biases, and the
false-positive rate over further seeds.

Flights: :func:`hfv.simlog.analysis_flight_toml` flown by :func:`hfv.simlog.fly_to_tlog`
(15 s, nominal-mpsp, 0.2° elevator multisine), either the small step of tests/test_analyze.py
(+200 ft, +20 ft/s) or the identification manoeuvre (:data:`hfv.simlog.IDENTIFICATION_
MANOEUVRE`: ±200 ft altitude doublets every 1.5 s through an ω = 0.5 rad/s reference model;
measured α −1.2° … 3.5°, against 1.54° … 1.67° on the small step). Every number below was
measured on these flights (docs/effects.md, "Measured").
"""

from __future__ import annotations

import json
import math
import tomllib

import numpy as np
import pytest

from ground.analysis import analyze
from hfv.simlog import analysis_flight_toml, fly_to_tlog
from hil.mission import Commands, Mission, ReferenceModel, reference_commands, step_response
from hil.scenario import ScenarioError, load_scenario, parse_scenario
from tools.false_positives import parse_seeds, summarise, upper_bound

#: Cubic lift of the manoeuvre flights, 1/rad³: the value of hil/scenarios/hidden_effects.toml
#: (physically plausible: ΔC_L = 40·α³ is 0.3 % of C_L at the 1.64° trim and 3.2 % of the
#: linear α-lift, 4.68·α, at the sweep's 3.5°: a mild positive curvature, the sign Newtonian
#: flow gives, C_N ∝ sin²α).
CL_ALPHA3 = 40.0


def _fly(tmp_path_factory, name, seed, manoeuvre=False, effects=None, imu=None):
    d = tmp_path_factory.mktemp(name)
    scenario = d / f"{name}.toml"
    scenario.write_text(analysis_flight_toml(seed, manoeuvre=manoeuvre, effects=effects,
                                             imu=imu, name=name))
    report, *_ = analyze.analyze(fly_to_tlog(scenario, d / f"{name}.tlog"))
    return report


def _added(report, channel):
    return [a["effect"] for a in report["channels"][channel]["added"]]


# ------------------------------------------------------------------ the manoeuvre setting


def _commands_toml(extra: str, duration_s: float = 15.0) -> dict:
    return tomllib.loads(f"seed = 1\nduration_s = {duration_s}\n[commands]\n{extra}\n")


def test_altitude_steps_add_step_responses_through_the_reference_model():
    s = parse_scenario(_commands_toml(
        "altitude_step_ft = 200.0\naltitude_steps = [[3.0, 150.0], [5, -300]]"))
    assert s.commands.altitude_steps == ((3.0, 150.0), (5.0, -300.0))
    w, z = s.commands.altitude_reference.omega_rad_s, s.commands.altitude_reference.zeta
    t = np.array([0.0, 2.9, 3.0, 4.0, 6.5, 14.0])
    r = reference_commands(s, t)
    want = [200.0 * step_response(w, z, t)[k] + 150.0 * step_response(w, z, t - 3.0)[k]
            - 300.0 * step_response(w, z, t - 5.0)[k] for k in range(3)]
    np.testing.assert_allclose(r.altitude_ft - s.initial.altitude_ft, want[0], rtol=0,
                               atol=1e-9)
    np.testing.assert_allclose(r.altitude_rate_fps, want[1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.altitude_accel_fps2, want[2], rtol=0, atol=1e-12)
    # ḧ_ref jumps by ω²·Δh at a step (0.2² × 150 = 6 ft/s² with the default ω = 0.2 rad/s)
    jump = (reference_commands(s, 3.0 + 1e-9).altitude_accel_fps2
            - reference_commands(s, 3.0 - 1e-9).altitude_accel_fps2)
    assert jump == pytest.approx(w * w * 150.0, rel=1e-6)


def test_default_commands_keep_the_single_step_reference_bit_for_bit():
    s = load_scenario("paper")
    assert s.commands.altitude_steps == ()
    c = s.commands
    t = np.linspace(0.0, 30.0, 301)
    sh = step_response(c.altitude_reference.omega_rad_s, c.altitude_reference.zeta,
                       t - c.step_time_s)
    r = reference_commands(s, t)
    # exactly the expression of the single-step reference (no added zero terms)
    assert np.array_equal(r.altitude_ft, s.initial.altitude_ft + c.altitude_step_ft * sh[0])
    assert np.array_equal(r.altitude_rate_fps, c.altitude_step_ft * sh[1])
    assert np.array_equal(r.altitude_accel_fps2, c.altitude_step_ft * sh[2])


def test_mission_with_altitude_steps_round_trips_through_json():
    s = parse_scenario(tomllib.loads(analysis_flight_toml(3, manoeuvre=True)))
    mission = Mission.of(s)
    text = json.dumps(mission.to_dict())
    back = Mission.from_dict(json.loads(text))
    assert back == mission
    assert back.commands.altitude_steps == ((3.0, 200.0), (4.5, -400.0), (6.0, 400.0),
                                            (7.5, -400.0), (9.0, 400.0), (10.5, -400.0),
                                            (12.0, 400.0), (13.5, -400.0))
    assert reference_commands(back, 8.0) == reference_commands(s, 8.0)
    # a mission file written before the setting existed still loads (no steps)
    old = mission.to_dict()
    del old["commands"]["altitude_steps"]
    assert Mission.from_dict(old).commands.altitude_steps == ()
    bad = mission.to_dict()
    bad["commands"]["altitude_steps"] = [[1.0, "x"]]
    with pytest.raises(ValueError, match="altitude_steps"):
        Mission.from_dict(bad)
    bad["commands"]["altitude_steps"] = [[1.0]]
    with pytest.raises(ValueError, match="altitude_steps"):
        Mission.from_dict(bad)


@pytest.mark.parametrize("value, message", [
    ('"steps"', "must be an array"),
    ("[[3.0]]", r"altitude_steps\[0\] must be a pair"),
    ("[[3.0, 1.0, 2.0]]", r"altitude_steps\[0\] must be a pair"),
    ('[[1.0, 2.0], [3.0, "up"]]', r"altitude_steps\[1\] must be a pair"),
    ("[[true, 2.0]]", r"altitude_steps\[0\] must be a pair"),
    ("[[nan, 2.0]]", "must be finite"),
    ("[[3.0, inf]]", "must be finite"),
    ("[[15.0, 100.0]]", r"time_s = 15.0 is outside the flight \[0, 15.0\)"),
    ("[[-1.0, 100.0]]", "outside the flight"),
    ("[" + ", ".join(["[1.0, 1.0]"] * 65) + "]", "at most 64"),
])
def test_bad_altitude_steps_are_refused_naming_the_field(value, message):
    with pytest.raises(ScenarioError, match=message):
        parse_scenario(_commands_toml(f"altitude_steps = {value}"), source="t.toml")


def test_commands_validate_altitude_steps_when_built_directly():
    with pytest.raises(ValueError, match="altitude_steps"):
        Commands(altitude_steps=[(1.0, 2.0)])  # a list, not a tuple
    with pytest.raises(ValueError, match=">= 0"):
        Commands(altitude_steps=((-1.0, 2.0),))
    assert Commands(altitude_steps=((1, 2.5),)).altitude_reference == ReferenceModel(0.2, 0.9)


# ------------------------------------------------------------------ cubic lift, manoeuvre


@pytest.mark.parametrize("seed", [
    1,
    pytest.param(2, marks=pytest.mark.xfail(
        strict=True, reason="measured (seed 2): alpha2 2.41 ± 0.15 (F 113) and qbar 0.128 "
        "(F 26) enter C_L instead of alpha3 (α², α·δe and α³ are nearly collinear in closed "
        "loop); alpha3 is found in C_L on 18 of 20 seeds (docs/effects.md)")),
    3,
])
def test_cubic_lift_found_on_the_identification_manoeuvre(tmp_path_factory, seed):
    report = _fly(tmp_path_factory, f"a3m{seed}", seed, manoeuvre=True,
                  effects={"CL_alpha3": CL_ALPHA3})
    cl = report["channels"]["CL"]
    assert _added(report, "CL") == ["alpha3"]
    a = cl["added"][0]
    # truth 40 /rad³; measured 42.6 ± 4.1 (seed 1), 42.2 ± 4.1 (seed 3); over seeds 1–20
    # the 18 alpha3 estimates were 41.2 ± 3.7 (mean ± SD), 33.1 … 48.2, 17 of 18 within the
    # tolerance of 20 %
    assert a["coefficient"] == pytest.approx(CL_ALPHA3, rel=0.20)
    assert a["statistic"] > a["threshold"] == 25.0  # measured F 226 (seed 1), 226 (3)
    # held-out C_L RMS: measured 2.28e-3 → 1.35e-3
    assert cl["heldout_rms_after"] < 0.8 * cl["heldout_rms_before"]
    # nothing elsewhere (measured best refused F: CD oscillator 4.4, CM alpha_de 5.5)
    assert _added(report, "CD") == [] and _added(report, "CM") == []
    assert report["sensors"] == {}
    assert "alpha3" in report["augmented_model"]["CL"]


@pytest.mark.parametrize("seed", [1, 2, 3, 19])
def test_identification_manoeuvre_without_effect_adds_nothing(tmp_path_factory, seed):
    report = _fly(tmp_path_factory, f"m{seed}", seed, manoeuvre=True)
    for c in ("CL", "CD", "CM"):
        assert _added(report, c) == [], (c, report["channels"][c]["added"])
        # the best refused candidate stays below the threshold (measured F, seeds 1/2/3/19:
        # CL de3 5.5 / oscillator 8.8 / qhat 13.3 / oscillator 3.3; CD oscillator 4.8 /
        # 6.4 / 10.7 / 4.9; CM oscillator 2.4 / oscillator 10.1 / oscillator 6.3 /
        # alpha_de 6.6). Seed 19 got alpha_de in C_M at F 26 with the colored-residual
        # F that the prewhitened F replaced (6.6 now).
        assert report["channels"][c]["refused"]["statistic"] < 25.0
    assert report["sensors"] == {}


# ------------------------------------------------------------------ sensor biases


@pytest.fixture(scope="module")
def biased_report(tmp_path_factory):
    # accelerometer z bias 1 ft/s² (0.3048 m/s², 31 mg: a degraded accelerometer; the data
    # sheet turn-on bias is 100 µg) and pitch-gyro bias 0.02 °/s (3.49e-4 rad/s), small step
    return _fly(tmp_path_factory, "bias", 1,
                imu={"accel_bias": [0.0, 0.0, 1.0], "gyro_bias_deg_s": [0.0, 0.02, 0.0]})


def test_accelerometer_and_gyro_bias_reported_under_sensors(biased_report):
    s = biased_report["sensors"]
    assert sorted(s) == ["accelerometer", "gyro"]
    [acc] = s["accelerometer"]["added"]
    assert acc["effect"] == "accel_bias_z" and acc["unit"] == "m/s²"
    # truth 0.3048 m/s² (+ a turn-on draw of σ 1e-3 m/s²); measured 0.3066 (± 0.0293, F 109
    # with the filter σ used before issue 14 §4; batch means give a σ about 10× smaller)
    assert acc["coefficient"] == pytest.approx(0.3048, abs=0.015)
    assert acc["statistic"] > acc["threshold"] == 25.0
    [gyro] = s["gyro"]["added"]
    assert gyro["effect"] == "gyro_bias_y" and gyro["unit"] == "rad/s"
    # truth 0.02 °/s = 3.491e-4 rad/s; measured 3.431e-4 ± 0.279e-4, F 151
    assert gyro["coefficient"] == pytest.approx(math.radians(0.02), abs=3e-5)
    assert gyro["statistic"] > 25.0
    # the x accelerometer has no configured bias: measured −0.0039 ± 0.0039 m/s² (batch
    # means, issue 14 §4; F 0.02 with the filter's σ of then)
    x = next(e for e in biased_report["sensor_bias_tests"] if e["effect"] == "accel_bias_x")
    assert abs(x["coefficient"]) < 0.01 and x["statistic"] < 5.0


def test_bias_is_removed_before_the_aerodynamics_and_adds_nothing_there(biased_report):
    # the estimator removed the bias, so nothing aerodynamic is added (the −m cos α/(q̄S)
    # candidate is offered to no channel: it is C_L^0 to 1e-3, measured F 2.8 here when it
    # was screened)
    for c in ("CL", "CD", "CM"):
        assert biased_report["channels"][c]["added"] == []
        assert "sensor_effects" not in biased_report["channels"][c]
    # C_L^0 of the declared fit is the published −0.018714 within 0.005 (measured −0.0184 on
    # this flight, −0.0150 on the same seed without bias); with the estimator's correction
    # switched off the 1 ft/s² bias moved it by −0.0089 to −0.0275 (−m cos α/(q̄S)·b = −0.0088)
    cl0 = biased_report["channels"]["CL"]["declared_coefficients"]["CL_0"]
    assert cl0 == pytest.approx(-0.018714, abs=0.005)


# ------------------------------------------------------------------ false positives


@pytest.mark.parametrize("seed", [4, 5, 6, 7, 8, 9, 29, 31])
def test_no_hidden_effect_nothing_added_further_seeds(tmp_path_factory, seed):
    report = _fly(tmp_path_factory, f"none{seed}", seed)
    for c in ("CL", "CD", "CM"):
        assert _added(report, c) == [], (c, report["channels"][c]["added"])
    assert report["sensors"] == {}


def test_false_positive_statistics():
    assert parse_seeds("3") == [1, 2, 3]
    assert parse_seeds("4-6,10") == [4, 5, 6, 10]
    for bad in ("0", "x", "5-2", "1,1", "-3"):
        with pytest.raises(ValueError, match="--seeds"):
            parse_seeds(bad)
    # Clopper–Pearson one-sided 95 %: 0 of n → 1 − 0.05^(1/n); 0 of 20 → 0.1391
    assert upper_bound(0, 20) == pytest.approx(1 - 0.05 ** (1 / 20), rel=1e-9)
    assert upper_bound(0, 20) == pytest.approx(0.1391, abs=1e-4)
    assert upper_bound(1, 20) == pytest.approx(0.2161, abs=1e-4)  # tables: 0.2161
    assert upper_bound(20, 20) == 1.0
    empty = {"CL": {"added": [], "sensor_effects": []}, "CD": {"added": [],
             "sensor_effects": []}, "CM": {"added": [], "sensor_effects": []}}
    rows = [{"seed": 1, "channels": empty, "sensors": {}},
            {"seed": 2, "channels": {**empty, "CD": {"added": [{"effect": "qhat"}],
                                                     "sensor_effects": []}}, "sensors": {}}]
    departed = {"seed": 39, "channels": {**empty, "CD": {"added": [{"effect": "de3"}],
                                                        "sensor_effects": []}},
                "sensors": {}, "departed": True}
    s = summarise([*rows, departed])
    assert s["flights"] == 2 and s["departed_seeds"] == [39]  # left out of the rates
    assert s["channels"]["CD"]["false_positives"] == 1 and s["channels"]["CL"]["rate"] == 0
    assert s["overall_per_flight"]["rate"] == 0.5
    assert s["per_channel_fit"] == {"false_positives": 1, "fits": 6, "rate": 1 / 6,
                                    "upper95": upper_bound(1, 6)}
    with pytest.raises(ValueError, match="departed"):
        summarise([departed])
    # the threshold's calibration: the largest first-screening F over the valid flights
    cal = [{**rows[0], "seed": k, "largest_first_screening": {"statistic": float(v)}}
           for k, v in enumerate([5, 10, 15, 22, 27, 31], start=10)]
    q = summarise([*cal, {**departed, "largest_first_screening": {"statistic": 99.0}}])
    f = q["largest_first_screening_F"]
    assert f["flights"] == 6 and f["max"] == 31.0 and f["median"] == 18.5
    assert f["above"] == {"20": 3, "25": 2, "30": 1}
    assert "largest_first_screening_F" not in s  # rows without it


def test_false_positives_refuses_a_log_directory_that_is_a_file(tmp_path, capsys):
    from tools.false_positives import main

    f = tmp_path / "not_a_dir"
    f.write_text("x")
    assert main(["--seeds", "1", "--logs", str(f)]) == 2
    assert "not a directory" in capsys.readouterr().err
