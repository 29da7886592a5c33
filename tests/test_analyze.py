"""hfv analyze (issue 5): from the residual to the missing effect, on in-process flights.

Flights are made by :func:`hfv.simlog.fly_to_tlog` (Plant + FlightComputer in one process,
the measured packets written as the ground station logs them; see its docstring), 15 s of the
paper's start with a small climb (+200 ft, +20 ft/s: the +1000 ft step sends the elevator to
its limit and, with a 30 ms delay or C_L^α³ = 400, makes nominal-mpsp depart) and a 0.2° per
component elevator multisine. One hidden effect per flight, sized to be identifiable
(measured: CM_q = −1000 gives ΔC_M ≈ 1e-3 RMS against a C_M residual of 1.5e-3 RMS, F 1652;
the 30 ms delay gives F 1160, summed over C_L, C_D and C_M).
"""

from __future__ import annotations

import json

import pytest

from ground.analysis import analyze
from ground.telemetry_log import TelemetryLog, read_tlog
from hfv.simlog import fly_to_tlog
from onboard.twin import ModelStructure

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
    # truth −1000; measured −986 ± 24 (−1011 ± 42 with the filter's lagging Q̇ before
    # issue 14.1): tolerance 10 % and 3σ
    assert a["coefficient"] == pytest.approx(-1000.0, rel=0.10)
    assert abs(a["coefficient"] + 1000.0) < 3 * a["sigma"] + 50
    assert a["statistic"] > a["threshold"] == 25.0  # measured F 1652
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
    # truth 0.030 s; measured 0.02825 ± 0.0019 s (between frames; 0.032 on the 4 ms grid
    # before issue 14.2), one τ for C_L, C_D, C_M
    assert a["coefficient"] == pytest.approx(0.030, abs=0.006)
    assert cl["heldout_rms_after"] < cl["heldout_rms_before"]
    # the shared τ also enters C_M (measured: no spurious q̂ after it)
    assert _added(report, "CM") == ["elevator_delay"]
    assert report["channels"]["CM"]["added"][0]["coefficient"] == a["coefficient"]
    # the diagnosis against the whole library: the delay leads the first screening
    top = cl["screening"][0]
    assert top["effect"] == "elevator_delay" and top["statistic"] == a["statistic"]
    assert top["tau_s"] == a["coefficient"]
    assert {r["effect"] for r in cl["screening"]} >= {"alpha3", "qhat", "mach", "qbar", "de2"}
    # q̂ alone is supported too (measured F 40 in C_L, 48 in C_M, collinear with the delay);
    # the criterion takes the delay and q̂ does not enter after it
    assert cl["screening"][1]["effect"] == "qhat" and cl["screening"][1]["statistic"] > 25.0
    assert all(r["statistic"] < 25.0 for r in cl["screening"][2:])
    for key in ("spectral_peak_before", "spectral_peak_after"):
        peak = cl[key]
        assert 1.5 <= peak["frequency_hz"] <= 20.0 and peak["ratio"] >= 1.0
    # the augmented model carries the τ (the flight computer flies it:
    # tests/test_elevator_delay_flown.py), not a δe-rate term
    assert report["augmented_model"]["elevator_delay_s"] == a["coefficient"]
    assert not any("elevator_delay" in n for n in report["model_notes"])
    assert report["augmented_model"]["CL"] == ["alpha", "de", "one"]


def test_a_declared_delay_is_taken_into_account_and_nothing_is_added(delay_log, tmp_path):
    """Re-analysing with the augmented model (--model FILE with elevator_delay_s): δe enters
    τ late, nothing more is found, and the residual is the augmented one of the first pass."""
    first, *_ = analyze.analyze(delay_log)
    model = tmp_path / "augmented.toml"
    ModelStructure.from_dict(first["augmented_model"]).save(model)
    second, *_ = analyze.analyze(delay_log, ModelStructure.load(model))
    for c in ("CL", "CD", "CM"):
        assert _added(second, c) == [], (c, second["channels"][c]["added"])
        assert second["channels"][c]["residual_rms_before"] == pytest.approx(
            first["channels"][c]["residual_rms_after"], rel=1e-9)
    assert second["augmented_model"]["elevator_delay_s"] == first["augmented_model"][
        "elevator_delay_s"]


def test_a_window_restricts_the_analysis_to_part_of_the_log(delay_log, capsys):
    """--window START:END (e.g. one side of a fault): only those samples are analysed."""
    whole, *_ = analyze.analyze(delay_log)
    part, *_ = analyze.analyze(delay_log, window=analyze.parse_window("3:9"))
    assert part["window_s"] == [3.0, 9.0] and whole["window_s"] == [3.0, None]
    # 50 samples per second over 6 s, fewer than over 3…15 s
    assert 280 <= part["samples"] <= 300 < whole["samples"]
    assert _added(part, "CL") == ["elevator_delay"]  # the delay is there on that part too
    assert analyze.main([str(delay_log), "--window", "3:9", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["window_s"] == [3.0, 9.0]


@pytest.mark.parametrize("window, message", [
    ("9:3", "0 <= START < END"), ("-1:5", "0 <= START < END"), ("3", "START:END"),
    ("a:b", "START:END"), ("3:3.5", "at least 100 needed"), ("nan:5", "0 <= START < END"),
])
def test_a_bad_window_is_refused_with_a_message(delay_log, capsys, window, message):
    assert analyze.main([str(delay_log), f"--window={window}"]) == 2
    err = capsys.readouterr().err
    assert message in err


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_no_hidden_effect_nothing_added(tmp_path_factory, seed):
    report, *_ = analyze.analyze(_flight(tmp_path_factory, f"none{seed}", seed=seed))
    for c in ("CL", "CD", "CM"):
        assert report["channels"][c]["added"] == [], (c, report["channels"][c]["added"])
        e = report["channels"][c]
        assert e["residual_rms_after"] == e["residual_rms_before"]
    assert report["sensors"] == {}


def test_elastic_moment_found_as_modal_coordinate(tmp_path_factory):
    """C_M += C_M,η1·η1 with C_M,η1 = 0.5 (ten times hidden_effects.toml's 0.05, sized to be
    identifiable like C_M,q = −1000): η̂1 rebuilt through the published mode from α and Q̇
    (ground.analysis.effects.modal_coordinate) enters C_M alone. Measured (seeds 1–4): 0.56 ± 0.07,
    0.64 ± 0.15, 0.51 ± 0.06, 0.64 ± 0.07 (F 131, 92, 47, 77 against the threshold of 25;
    0.65, 0.66, 0.52, 0.54 at F 28–40 with the filter's lagging Q̇ before issue 14.1)."""
    report, *_ = analyze.analyze(_flight(tmp_path_factory, "eta", CM_eta1=0.5))
    assert _added(report, "CM") == ["eta1"]
    a = report["channels"]["CM"]["added"][0]
    # truth 0.5; tolerance 40 % and 3σ (the measured spread over seeds 1–4 is +4 … +32 %)
    assert a["coefficient"] == pytest.approx(0.5, rel=0.4)
    assert abs(a["coefficient"] - 0.5) < 3 * a["sigma"]
    cm = report["channels"]["CM"]
    assert cm["heldout_rms_after"] < cm["heldout_rms_before"]
    assert _added(report, "CL") == [] and _added(report, "CD") == []
    # the flight computer has no η1 to feed the twin: said, and left out
    assert any("eta1" in n and "left out" in n for n in report["model_notes"])


@pytest.mark.xfail(strict=True, reason="measured: CM_eta1 = 5 (aerodynamic stiffness 577 s^-2 "
                   "> structural 441 s^-2, mode 1 moves from 3.34 to ~5.1 Hz; -1.13 Qdot of "
                   "quasi-static elastic moment against 0.87 Qdot of inertia) is found as "
                   "qhat -583 + mach 0.64 in CM (RSS 4.33e-3); eta1 enters first (F 584, "
                   "4.50 alone, RSS 4.67e-3) and leaves: the 1.5 Hz low-pass of its input "
                   "drops the 1-4 Hz content of eta1 (7 % of it, x5 in C_M); the truth eta1 "
                   "gives RSS 4.0e-3")
def test_large_elastic_moment_found_as_modal_coordinate(tmp_path_factory):
    report, *_ = analyze.analyze(_flight(tmp_path_factory, "eta5", CM_eta1=5.0))
    assert _added(report, "CM") == ["eta1"]


def test_two_effects_both_found(tmp_path_factory):
    """Delay 30 ms + C_M,q = −1000 (seed 3): q̂ in C_L competes with the delay; the joint τ
    (one for C_L, C_D, C_M), the re-profiled τ and the backward/exchange steps decide."""
    report, *_ = analyze.analyze(_flight(tmp_path_factory, "both", seed=3,
                                         elevator_delay_s=0.03, CM_q=-1000.0))
    assert _added(report, "CL") == ["elevator_delay"]
    assert sorted(_added(report, "CM")) == ["elevator_delay", "qhat"]
    taus = {c: a["coefficient"] for c in ("CL", "CD", "CM")
            for a in report["channels"][c]["added"] if a["effect"] == "elevator_delay"}
    assert len(set(taus.values())) == 1  # one τ, shared
    # truth 0.030 s; measured 0.0212 ± 0.0026 s (0.024 on the 4 ms grid before issue 14.2):
    # on this 15 s, 0.2° flight the two are collinear in C_M, and C_L alone gives
    # 0.0217 ± 0.0030 s; tolerance 10 ms. The 40 s, 5° flight of the same seed gives
    # 0.03008 ± 0.00012 s and C_M,q −991 ± 3 (docs/effects.md)
    assert taus["CL"] == pytest.approx(0.030, abs=0.010)
    cmq = next(a for a in report["channels"]["CM"]["added"] if a["effect"] == "qhat")
    # truth −1000; measured −836 ± 42 (−899 ± 40 before): tolerance 20 %
    assert cmq["coefficient"] == pytest.approx(-1000.0, rel=0.20)
    for c in ("CL", "CM"):
        e = report["channels"][c]
        assert e["heldout_rms_after"] < e["heldout_rms_before"]


def test_log_without_odometry_gets_a_clear_error(cmq_log, tmp_path, capsys):
    cut = tmp_path / "no_odometry.tlog"
    with TelemetryLog(cut) as log:
        for stamp, msg in read_tlog(cmq_log):
            if msg.get_type() != "ODOMETRY":
                log.write(msg.get_msgbuf(), stamp)
    assert analyze.main([str(cut)]) == 2
    err = capsys.readouterr().err
    assert "lacks" in err and "ODOMETRY" in err


def _rewrite_as_another_source(src, dst, mutate=None):
    """The measured messages of ``src`` as another MAVLink 2 tool would log them: its own
    system/component ids and sequence numbers (unsigned, fresh pymavlink encoder), written
    with plain file writes in the tlog format (8-byte big-endian µs stamp + packet), the
    messages of a frame in reverse order, a HEARTBEAT of an unrelated system among them, and
    nothing of our truth or onboard streams."""
    import struct

    from hil.wire import mavlink

    mav = mavlink.MAVLink(None, srcSystem=42, srcComponent=158)
    other = mavlink.MAVLink(None, srcSystem=9, srcComponent=1)
    frame = []
    with open(dst, "wb") as out:
        def flush():
            for stamp, msg in reversed(frame):
                out.write(struct.pack(">Q", stamp) + msg.pack(mav))
            frame.clear()

        for stamp, msg in read_tlog(src):
            if msg.get_type() not in analyze.MEASURED_TYPES:
                continue
            if frame and msg.time_usec != frame[0][1].time_usec:
                flush()
                hb = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
                out.write(struct.pack(">Q", stamp) + hb.pack(other))
            copy = type(msg)(*[getattr(msg, f) for f in msg.fieldnames])
            if mutate is not None:
                mutate(copy)
            frame.append((stamp, copy))
        flush()
    return dst


def test_a_log_from_another_source_gives_the_same_analysis(cmq_log, tmp_path):
    ours, *_ = analyze.analyze(cmq_log)
    theirs, *_ = analyze.analyze(_rewrite_as_another_source(cmq_log, tmp_path / "other.tlog"))
    assert theirs["frames"] == ours["frames"] and theirs["bad_frames"] == 0
    for c in ("CL", "CD", "CM"):
        assert theirs["channels"][c]["added"] == ours["channels"][c]["added"]
        assert theirs["channels"][c]["residual_rms_after"] == ours["channels"][c][
            "residual_rms_after"]
    assert _added(theirs, "CM") == ["qhat"]


def test_a_log_without_a_needed_sensor_field_gets_a_clear_error(cmq_log, tmp_path, capsys):
    """HIL_SENSOR without the x accelerometer (its fields_updated bit 0 clear)."""
    def no_xacc(msg):
        if msg.get_type() == "HIL_SENSOR":
            msg.fields_updated &= ~1

    cut = _rewrite_as_another_source(cmq_log, tmp_path / "no_xacc.tlog", no_xacc)
    assert analyze.main([str(cut)]) == 2
    err = capsys.readouterr().err
    assert "lacks" in err and "HIL_SENSOR.xacc" in err and "zacc" not in err


def test_colored_residual_variance_survives_a_nearly_collinear_design():
    """A candidate nearly collinear with the model (cond(X) ≈ 1e7) must get a large variance,
    not the zero a pseudo-inverse gives (which made F huge: C_D δe³ at F 8298 with a
    white-noise F of 1.55). Reference: Frisch–Waugh, Var θ_3 = σ²/‖x_3 − P x_3‖² for white e
    (the lag-0 sandwich equals it up to sampling error)."""
    import numpy as np

    from ground.analysis.effects import hac_covariance

    rng = np.random.default_rng(5)
    n = 4000
    u = rng.normal(size=n)
    x = np.column_stack([np.ones(n), u, u + 1e-6 * rng.normal(size=n)])
    e = rng.normal(scale=0.01, size=n)
    others = x[:, :2]
    r3 = x[:, 2] - others @ np.linalg.lstsq(others, x[:, 2], rcond=None)[0]
    reference = 0.01**2 / float(r3 @ r3)
    var = hac_covariance(x, e, lags=0)[2, 2]
    assert 0.8 * reference < var < 1.25 * reference


def test_modal_coordinate_matches_the_mode_in_closed_form():
    """Constant α, Q̇ = 0: η1 = N1(α)/ω1² (the quasi-static limit); a Q̇ sine well below the
    mode: η1 ≈ −ψ1 Q̇/ω1² (gain error (ω/ω1)² ≈ 0.2 % at 1 rad/s)."""
    import numpy as np

    from ground.analysis.effects import modal_coordinate
    from hil.parameters import nominal

    v = nominal()
    fl = v.flex
    t = np.arange(0.0, 20.0, 0.004)
    alpha = np.full(t.shape, 0.03)
    eta = modal_coordinate(t, alpha, np.zeros_like(t), v)
    assert eta == pytest.approx((fl.N1_alpha * 0.03 + fl.N1_0) / fl.omega1**2, rel=1e-9)
    qdot = 0.01 * np.sin(1.0 * t)
    eta = modal_coordinate(t, np.zeros_like(t), qdot, v, lowpass_hz=0.0)
    quasi = (fl.N1_0 - fl.psi1 * qdot) / fl.omega1**2
    late = t > 10.0  # the start transient has decayed (ζω = 0.42 s⁻¹)
    assert np.max(np.abs(eta[late] - quasi[late])) < 0.01 * np.max(np.abs(quasi - quasi.mean()))
