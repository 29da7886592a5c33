"""hfv analyze (issue 5): from the residual to the missing effect, on in-process flights.

Flights are made by :func:`tools.simlog.fly_to_tlog` (Plant + FlightComputer in one process,
the measured packets written as the ground station logs them; see its docstring), 15 s of the
paper's start with a small climb (+200 ft, +20 ft/s: the +1000 ft step sends the elevator to
its limit and, with a 30 ms delay or C_L^α³ = 400, makes nominal-mpsp depart) and a 0.2° per
component elevator multisine. One hidden effect per flight, sized to be identifiable
(measured: CM_q = −1000 gives ΔC_M ≈ 1e-3 RMS against a C_M residual of 3.5e-3 RMS, F ≈ 575;
the 30 ms delay gives F ≈ 77 in C_L).
"""

from __future__ import annotations

import json

import pytest

from ground.telemetry_log import TelemetryLog, read_tlog
from tools import analyze
from tools.simlog import fly_to_tlog

BASE = """name = "analyze_test"
seed = {seed}
duration_s = 15.0
[initial]
altitude_ft = 85000.0
speed_fps = 7702.08
trimmed = true
[commands]
altitude_step_ft = 200.0
speed_step_fps = 20.0
step_time_s = 0.0
[sensors]
noise = true
[hidden_effects]
{effects}
"""


def _flight(tmp_path_factory, name, seed=1, **effects):
    d = tmp_path_factory.mktemp(name)
    scenario = d / f"{name}.toml"
    scenario.write_text(BASE.format(seed=seed, effects="\n".join(
        f"{k} = {v}" for k, v in effects.items())))
    return fly_to_tlog(scenario, d / f"{name}.tlog")


@pytest.fixture(scope="module")
def cmq_log(tmp_path_factory):
    return _flight(tmp_path_factory, "cmq", CM_q=-1000.0)


@pytest.fixture(scope="module")
def delay_log(tmp_path_factory):
    return _flight(tmp_path_factory, "delay", elevator_delay_s=0.03)


def _added(report, channel):
    return [a["effect"] for a in report["channels"][channel]["added"]]


def test_pitch_damping_found_in_cm_with_its_coefficient(cmq_log, tmp_path, capsys):
    model = tmp_path / "augmented.toml"
    assert analyze.main([str(cmq_log), "--json", "--write-model", str(model),
                         "--out", str(tmp_path / "fig")]) == 0
    report = json.loads(capsys.readouterr().out)
    cm = report["channels"]["CM"]
    assert _added(report, "CM") == ["qhat"]
    a = cm["added"][0]
    # truth −1000; measured −1015 ± 42: tolerance 10 % and 3σ
    assert a["coefficient"] == pytest.approx(-1000.0, rel=0.10)
    assert abs(a["coefficient"] + 1000.0) < 3 * a["sigma"] + 50
    assert a["statistic"] > a["threshold"] == 20.0
    assert cm["heldout_rms_after"] < cm["heldout_rms_before"]
    assert _added(report, "CL") == [] and _added(report, "CD") == []
    # the augmented model flies: the twin accepts it
    from onboard.twin import ModelStructure

    s = ModelStructure.load(model)
    assert [t.name for t in s.CM] == ["alpha2", "alpha", "de", "one", "qhat"]
    for f in ("residuals.png", "spectrum.png", "fit.png", "analysis.json"):
        assert (tmp_path / "fig" / f).exists()


def test_elevator_delay_found_in_cl_in_seconds(delay_log):
    report, *_ = analyze.analyze(delay_log)
    cl = report["channels"]["CL"]
    assert _added(report, "CL") == ["elevator_delay"]
    a = cl["added"][0]
    # truth 0.030 s; measured 0.028 ± 0.003 (grid step 4 ms)
    assert a["coefficient"] == pytest.approx(0.030, abs=0.006)
    assert cl["heldout_rms_after"] < cl["heldout_rms_before"]
    # the delay has no twin term the flight computer can feed: said, and left out
    assert any("elevator_delay" in n and "left out" in n for n in report["model_notes"])
    assert "de_rate" not in report["augmented_model"]["CL"]


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_no_hidden_effect_nothing_added(tmp_path_factory, seed):
    report, *_ = analyze.analyze(_flight(tmp_path_factory, f"none{seed}", seed=seed))
    for c in ("CL", "CD", "CM"):
        assert report["channels"][c]["added"] == [], (c, report["channels"][c]["added"])
        e = report["channels"][c]
        assert e["residual_rms_after"] == e["residual_rms_before"]
    assert report["sensors"] == {}


@pytest.mark.xfail(strict=True, reason="measured: C_L^α³ = 400 on this flight (α moves "
                   "< 0.1°) is not identifiable; best α³ F ≈ 7 < 20. Needs a wider α sweep.")
def test_cubic_lift_found(tmp_path_factory):
    report, *_ = analyze.analyze(_flight(tmp_path_factory, "a3", CL_alpha3=400.0))
    assert "alpha3" in _added(report, "CL")


@pytest.mark.xfail(strict=True, reason="measured: CM_eta1 = 5 shows as its quasi-static part "
                   "(qhat, mach added, held-out C_M RMS 6.96e-3 -> 4.14e-3), no residual "
                   "peak at the bending mode passes F > 20 (oscillator F ≈ 16)")
def test_elastic_moment_found_as_oscillator(tmp_path_factory):
    report, *_ = analyze.analyze(_flight(tmp_path_factory, "eta", CM_eta1=5.0))
    assert "oscillator" in _added(report, "CM")


@pytest.mark.xfail(strict=True, reason="measured (seed 3): with delay + CM_q together the "
                   "delay is taken as qhat in C_L (F 45) and CM_q is found at -338 (truth "
                   "-1000): the two collinear effects are not yet separated")
def test_two_effects_both_found(tmp_path_factory):
    report, *_ = analyze.analyze(_flight(tmp_path_factory, "both", seed=3,
                                         elevator_delay_s=0.03, CM_q=-1000.0))
    assert "elevator_delay" in _added(report, "CL")
    assert "qhat" in _added(report, "CM")


def test_log_without_odometry_gets_a_clear_error(cmq_log, tmp_path, capsys):
    cut = tmp_path / "no_odometry.tlog"
    with TelemetryLog(cut) as log:
        for stamp, msg in read_tlog(cmq_log):
            if msg.get_type() != "ODOMETRY":
                log.write(msg.get_msgbuf(), stamp)
    assert analyze.main([str(cut)]) == 2
    err = capsys.readouterr().err
    assert "lacks" in err and "ODOMETRY" in err
