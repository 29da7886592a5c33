"""Timing in the residual analysis (issue 14, points 1, 2 and 7).

Flights: 40 s of the small step of tests/test_analyze.py (+200 ft, +20 ft/s, nominal-mpsp,
:func:`hfv.simlog.analysis_flight_toml`) with a 5° per component elevator multisine, the
kind of flight on which the issue found the bias: a large excitation makes a 1 ms timing
error worth many σ (about 18 in C_M,q per ms of mismatch between C_M and its regressors).

1. C_M and its regressors are averages over the same interval by construction
   (ground.analysis.analyze.prepare: Q̇ the centred difference of the estimated pitch rate,
   every signal at its own frame, one zero-phase low-pass for all): a clean flight fits
   C_M,q ≈ 0 within its σ, a pitch damping of −1000 comes out right.
2. The elevator delay is a continuous parameter (δe between frames by a spline, a bounded
   1-D minimisation), its σ from the curvature of the joint criterion with a colored score
   variance (ground.analysis.effects.joint_delay_sigma).
7. The estimator's Mach seed is the hypersonic limit of the Rayleigh pitot formula.

Measured at the base commit (924b48b), on these flights: clean C_M,q +45.0 ± 3.4 (F 342, a
false addition), τ 0.032 s for 30 ms and 0.012 s for 10 ms (the 4 ms grid).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ground.analysis import analyze, effects
from hfv.simlog import analysis_flight_toml, fly_to_tlog
from hil import atmosphere
from hil.measurements import AirDataSample
from hil.parameters import GAMMA_AIR, GAS_CONSTANT_AIR, nominal
from onboard.twin import CHANNELS, ModelStructure

EXCITATION_DEG = 5.0
DURATION_S = 40.0


def _log(tmp_path_factory, name, seed=1, **effects_):
    d = tmp_path_factory.mktemp(name)
    scenario = d / f"{name}.toml"
    scenario.write_text(analysis_flight_toml(seed, effects=effects_, name=name,
                                             duration_s=DURATION_S))
    return fly_to_tlog(scenario, d / f"{name}.tlog", excitation_deg=EXCITATION_DEG)


@pytest.fixture(scope="module")
def clean_log(tmp_path_factory):
    return _log(tmp_path_factory, "clean")


def _added(report, channel):
    return [a["effect"] for a in report["channels"][channel]["added"]]


def _forced_cm_q(log):
    """C_M,q fitted with the declared C_M model, its colored-residual σ and prewhitened F."""
    frames, _, _ = analyze.read_frames(log)
    data = analyze.prepare(frames)
    train = analyze.heldout_mask(data["t"])
    declared = tuple(t.name for t in ModelStructure.published().terms("CM"))
    x0 = effects.ChannelModel("CM", declared).matrix(data)[train]
    x1 = effects.ChannelModel("CM", declared, columns=["qhat"]).matrix(data)[train]
    y = data["CM"][train]
    theta, r, _ = effects._lstsq(x1, y)
    sigma = math.sqrt(effects.hac_covariance(x1, r)[-1, -1])
    f = effects.prewhitened_f(x0, x1, y, effects.training_segments(data["t"][train]), 1)
    return float(theta[-1]), sigma, f


@pytest.mark.slow
def test_a_clean_flight_with_a_large_multisine_fits_no_pitch_damping(clean_log):
    """Measured: C_M,q −0.9 ± 1.6 (seed 1; −0.1 ± 1.5 on seed 2); +45.0 ± 3.4 at 924b48b."""
    cmq, sigma, f = _forced_cm_q(clean_log)
    assert abs(cmq) < 3.0 * sigma and sigma < 5.0
    assert f < 25.0
    report, *_ = analyze.analyze(clean_log)
    for c in CHANNELS:
        assert _added(report, c) == [], (c, report["channels"][c]["added"])


@pytest.mark.slow
def test_a_known_pitch_damping_is_recovered(tmp_path_factory):
    """C_M,q = −1000: measured −1004.4 ± 1.2. The 0.4 % left is not timing: it is the same
    with the gyro (less its bias) in place of the filter's pitch rate (−1004.5 ± 1.1), and a
    clean flight gives 0 within 1σ; at 924b48b the issue measured 11 % small."""
    report, *_ = analyze.analyze(_log(tmp_path_factory, "cmq", CM_q=-1000.0))
    assert _added(report, "CM") == ["qhat"]
    a = report["channels"]["CM"]["added"][0]
    assert a["coefficient"] == pytest.approx(-1000.0, rel=0.01)
    assert abs(a["coefficient"] + 1000.0) < 5.0 * a["sigma"]
    assert _added(report, "CL") == [] and _added(report, "CD") == []


def _delay(report):
    taus = {(a["coefficient"], a["sigma"]) for c in CHANNELS
            for a in report["channels"][c]["added"] if a["effect"] == "elevator_delay"}
    assert len(taus) == 1  # one τ, one σ, reported in every channel with a δe term
    return taus.pop()


# The plant realises the hidden delay on its 2 ms integration grid and holds each delayed
# value over a sub-step (hil/plant.py): the sampled accelerometer sees δe(t − τ) exactly,
# the motion (C_M, from Q̇) the held staircase, τ + 1 ms on average. Measured per channel
# alone (30 ms): C_L 29.84 ± 0.10, C_D 29.45 ± 0.20, C_M 31.07 ± 0.06 ms; (10 ms) 9.88 ±
# 0.11, 9.31 ± 0.22, 10.99 ± 0.07 ms; on clean flights every channel 0 within 0.6 ms (3σ).
# The joint τ lies between them; the test takes the nominal τ, within 1 ms and 3σ.


@pytest.mark.slow
@pytest.mark.parametrize("delay_s", [0.03, 0.01])
def test_an_elevator_delay_is_recovered_between_frames(tmp_path_factory, delay_s):
    """Measured: 0.030090 ± 0.000072 s (30 ms), 0.009819 ± 0.000097 s (10 ms); 0.032 and
    0.012 at 924b48b, on the 4 ms grid."""
    report, *_ = analyze.analyze(_log(tmp_path_factory, f"delay{delay_s * 1e3:.0f}",
                                      elevator_delay_s=delay_s))
    tau, sigma = _delay(report)
    assert abs(tau - delay_s) < 1e-3
    assert abs(tau - delay_s) < 3.0 * sigma
    assert 0.0 < sigma < 5e-4
    assert report["augmented_model"]["elevator_delay_s"] == tau
    if delay_s == 0.03:  # nothing besides the delay (10 ms: the xfail below)
        for c in CHANNELS:
            assert _added(report, c) == ["elevator_delay"], (c, _added(report, c))


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="the plant's hold of the delayed δe over its 2 ms "
                   "sub-steps (hil/plant.py): C_M sees the delay 1.2 ms later than C_L and "
                   "C_D, so with the one joint τ (9.82 ms) q̂ enters C_M, 19.7 ± 3.2 (F 84); "
                   "with C_M's own τ (11.0 ms) q̂ is 1.5 ± 2.1 (F 0.4)")
def test_a_10_ms_delay_adds_nothing_else(tmp_path_factory):
    report, *_ = analyze.analyze(_log(tmp_path_factory, "delay10only",
                                      elevator_delay_s=0.01))
    for c in CHANNELS:
        assert _added(report, c) == ["elevator_delay"], (c, _added(report, c))


def test_the_joint_delay_sigma_is_the_fisher_information_on_white_independent_channels():
    """With white residuals and w_c = 1/σ²_c the sandwich is 1/Σ_c g̃_c'g̃_c/σ²_c; on a
    synthetic δe and two channels with a 21.3 ms delay (between frames), the minimisation
    finds τ within 3σ of it (the profile likelihood's curvature)."""
    from ground.analysis.analyze import DelayedElevator

    rng = np.random.default_rng(3)
    frame_s = effects.FRAME_S
    t = np.arange(0.0, 40.0, frame_s)
    de = 0.05 * sum(np.sin(2 * np.pi * f * t + p) for f, p in ((0.3, 0.1), (0.7, 1.0),
                                                                 (1.3, 2.0), (2.1, 0.5)))
    n_blocks = (len(t) - 40) // 5
    used = t[40:40 + 5 * n_blocks]
    keep = np.ones(n_blocks, bool)
    delayed = DelayedElevator(t, de, used, keep)
    truth = DelayedElevator(t + 0.0213, de, used, keep)[0.0]  # δe(t − 21.3 ms)
    alpha = 0.02 + 0.3 * delayed[0.0]
    noise = {"CL": 2e-3, "CM": 1e-3}
    data = {"t": used.reshape(-1, 5).mean(axis=1), "alpha": alpha, "qhat": 0 * alpha,
            "mach": 0 * alpha + 7.0, "qbar": 0 * alpha + 2000.0,
            "elevator_delayed": delayed, "elevator_rate_delayed": delayed.rates}
    data["CL"] = 0.1 + 4.0 * alpha + 0.8 * truth + rng.normal(0, noise["CL"], len(alpha))
    data["CM"] = 0.01 - 0.5 * alpha - 0.9 * truth + rng.normal(0, noise["CM"], len(alpha))
    train = np.ones(len(alpha), bool)
    models = {c: effects.ChannelModel(c, ("alpha", "de", "one")) for c in noise}
    weights = {c: 1.0 / noise[c] ** 2 for c in noise}

    def cost(m):
        return sum(effects._lstsq(models[c].matrix(data, delay_frames=m)[train],
                                  data[c][train])[2] * weights[c] for c in noise)

    m = effects._minimise_delay(cost)
    for mod in models.values():
        mod.delay_frames = m
    sigma = effects.joint_delay_sigma(models, data, train, weights)
    fisher = 0.0
    for c, mod in models.items():
        x = mod.matrix(data)[train]
        theta = effects._lstsq(x, data[c][train])[0]
        g = effects._delay_sensitivity(mod, data, theta, m)[train]
        g = g - x @ effects._lstsq(x, g)[0]
        fisher += float(g @ g) / noise[c] ** 2
    assert sigma == pytest.approx(1.0 / math.sqrt(fisher), rel=0.35)  # HAC vs white
    assert abs(m * frame_s - 0.0213) < 3.0 * sigma
    assert m != round(m)  # between frames


# ---------------------------------------------------------------- 7. the estimator's Mach seed


@pytest.mark.parametrize("mach", [3.0, 5.0, 7.0, 10.0, 15.0])
def test_the_mach_seed_is_the_hypersonic_limit_of_the_rayleigh_pitot_formula(mach):
    """p_t/p → 1.2875·M² as M → ∞ (Rayleigh pitot formula, γ = 1.4; 1.839 is the limit of
    p_t/q̄). The seed √((p_t/p)/1.2875) is then M to its accuracy, the next term of the
    expansion: 1 + 0.18/M² (measured 1.0050 at M 6, 1.0028 at M 8)."""
    from onboard.estimator import PITOT_RATIO_PER_MACH2, airspeed_from_air_data

    g = GAMMA_AIR
    limit = ((g + 1) ** 2 / (4 * g)) ** (g / (g - 1)) * 2 * g / (g + 1)
    assert PITOT_RATIO_PER_MACH2 == pytest.approx(1.2875, abs=1e-4)
    assert PITOT_RATIO_PER_MACH2 == pytest.approx(limit, rel=1e-15)
    atm = nominal().atmosphere
    p, temperature = 50.0, atm.temperature
    qc = float(atmosphere.pitot_pressure(mach, p)) - p
    air = AirDataSample(t_us=0, static_pressure=p, pitot_minus_static=qc,
                        pressure_altitude=math.nan, temperature=temperature)
    # no Newton step: the seed itself (V = M_seed·a)
    seed = airspeed_from_air_data(air, atm, None, iterations=0) / math.sqrt(
        g * GAS_CONSTANT_AIR * temperature)
    assert abs(seed / mach - 1.0) < 0.2 / mach**2
    # and the iteration from it converges to M
    v = airspeed_from_air_data(air, atm, None)
    assert v / math.sqrt(g * GAS_CONSTANT_AIR * temperature) == pytest.approx(mach, rel=1e-9)
