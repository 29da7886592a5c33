"""The digital twin (onboard/twin.py): structure as data, least squares, prior, change detection.

Synthetic data used throughout (our choice, stated once here):

* α, δe like a manoeuvring flight: α = 2.75° + 1.25° sin(2πt/8 s) (1.5°…4°), δe = 14° + 4°
  sin(2πt/8 s + 0.3) (10°…18°, nearly collinear with α as in trimmed flight), plus a small
  multisine: three sines of 0.25° on α (1.3, 2.9, 4.7 Hz) and four of 0.4° on δe (0.7, 2.1,
  3.7, 5.3 Hz), independent of each other.
* measured coefficients = hil.aerodynamics of the true set + white noise: σ_CL = 0.5 % of
  |C_L| (≈ 1.4e-3 at trim), σ_CD = 1e-4, σ_CM = 2e-4; the α and δe handed to the twin carry
  white sensor noise of 0.01° each. 250 Hz; the twin solves at 50 Hz.
* the Table 1 fault: every coefficient × 0.6 from t = 10 s.
* NRMSE of a channel = RMS(predicted − true)/RMS(true) over a 25 × 36 grid of α ∈ [0°, 6°],
  δe ∈ [−10°, 25°].
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from hil import aerodynamics
from hil.parameters import AeroCoefficients, nominal
from onboard.twin import (
    CHANNELS,
    VOCABULARY,
    DigitalTwin,
    Information,
    ModelStructure,
    Prior,
    Samples,
    Term,
    TwinConfig,
    TwinEstimate,
    bayesian_least_squares,
    chained_prior,
    information,
    least_squares,
    prior_for,
    regressor_noise,
)

FS = 250.0
DEG = math.pi / 180.0
NOMINAL = nominal().aero
FAULTED = NOMINAL.scaled(0.6)
SENSOR_NOISE = 0.01 * DEG
ALPHA_SINES = ((1.3, 0.1), (2.9, 1.0), (4.7, 2.0))
ELEVATOR_SINES = ((0.7, 0.5), (2.1, 1.5), (3.7, 0.2), (5.3, 2.5))

GRID_A, GRID_E = np.meshgrid(np.linspace(0.0, 6.0, 25) * DEG, np.linspace(-10.0, 25.0, 36) * DEG)


def trajectory(t, alpha_amp_deg=0.25, elevator_amp_deg=0.4, manoeuvre=True):
    """True α, δe (rad) of the synthetic flight at times t."""
    if manoeuvre:
        alpha = (2.75 + 1.25 * np.sin(2 * np.pi * t / 8.0)) * DEG
        elevator = (14.0 + 4.0 * np.sin(2 * np.pi * t / 8.0 + 0.3)) * DEG
    else:
        alpha = np.full_like(t, 2.75 * DEG)
        elevator = np.full_like(t, 14.0 * DEG)
    for f, ph in ALPHA_SINES:
        alpha = alpha + alpha_amp_deg * DEG * np.sin(2 * np.pi * f * t + ph)
    for f, ph in ELEVATOR_SINES:
        elevator = elevator + elevator_amp_deg * DEG * np.sin(2 * np.pi * f * t + ph)
    return alpha, elevator


def measure(alpha, elevator, coefficients, rng, extra_cl=0.0):
    """Noisy measured (C_L, C_D, C_M) and the α, δe the twin sees (with sensor noise)."""
    cl, cd, cm = aerodynamics.coefficients(alpha, elevator, coefficients)
    cl = cl + extra_cl
    cl = cl + 0.005 * np.abs(cl) * rng.standard_normal(cl.shape)
    cd = cd + 1e-4 * rng.standard_normal(cd.shape)
    cm = cm + 2e-4 * rng.standard_normal(cm.shape)
    seen = Samples(alpha + SENSOR_NOISE * rng.standard_normal(alpha.shape),
                   elevator + SENSOR_NOISE * rng.standard_normal(alpha.shape))
    return seen, cl, cd, cm


def nrmse(estimate, truth: AeroCoefficients) -> np.ndarray:
    """NRMSE of (C_L, C_D, C_M) over the envelope grid."""
    true = aerodynamics.coefficients(GRID_A, GRID_E, truth)
    pred = estimate.predict(GRID_A, GRID_E)
    return np.array([math.sqrt(np.mean((p - q) ** 2) / np.mean(q**2))
                     for p, q in zip(pred, true, strict=True)])


def fly(seed=0, duration=14.0, fault_time=10.0, twin=None, **trajectory_kw):
    """The synthetic flight through the twin; returns the twin and [(t, estimate, truth)]."""
    rng = np.random.default_rng(seed)
    twin = DigitalTwin() if twin is None else twin
    t = np.arange(int(round(duration * FS))) / FS
    alpha, elevator = trajectory(t, **trajectory_kw)
    history = []
    for k in range(0, t.size, 5):  # 250 Hz data, solve at 50 Hz
        sl = slice(k, k + 5)
        truth = FAULTED if t[k] >= fault_time else NOMINAL
        parts = [measure(alpha[i:i + 1], elevator[i:i + 1],
                         FAULTED if t[i] >= fault_time else NOMINAL, rng)
                 for i in range(k, min(k + 5, t.size))]
        seen = Samples(np.concatenate([p[0].alpha for p in parts]),
                       np.concatenate([p[0].elevator for p in parts]))
        ys = [np.concatenate([p[j] for p in parts]) for j in (1, 2, 3)]
        twin.add(t[sl], seen, *ys)
        history.append((t[min(k + 4, t.size - 1)], twin.solve(), truth))
    return twin, history


def one_window(truth, seed=0, duration=1.0, config=None, **trajectory_kw):
    rng = np.random.default_rng(seed)
    t = np.arange(int(round(duration * FS))) / FS
    alpha, elevator = trajectory(t, **trajectory_kw)
    seen, cl, cd, cm = measure(alpha, elevator, truth, rng)
    twin = DigitalTwin(config=config)
    twin.add(t, seen, cl, cd, cm)
    return twin, twin.solve(), (seen, cl, cd, cm)


# --- model structure as data ------------------------------------------------------------------


def test_published_structure_is_eq3_and_maps_to_the_twelve_coefficients():
    s = ModelStructure.published()
    assert [t.name for t in s.CL] == ["alpha", "de", "one"]
    assert [t.name for t in s.CD] == ["alpha2", "alpha", "de2", "de", "one"]
    assert [t.name for t in s.CM] == ["alpha2", "alpha", "de", "one"]
    assert sorted(s.coefficient_names()) == sorted(AeroCoefficients.names())
    assert s.is_published()
    # X θ_published reproduces hil.aerodynamics exactly
    rng = np.random.default_rng(1)
    samples = Samples(rng.uniform(0, 0.1, 50), rng.uniform(-0.2, 0.4, 50))
    values = dict(zip(AeroCoefficients.names(), NOMINAL.as_array(), strict=True))
    expected = aerodynamics.coefficients(samples.alpha, samples.elevator, NOMINAL)
    for c, exp in zip(CHANNELS, expected, strict=True):
        theta = np.array([values[n] for n in s.coefficient_names(c)])
        np.testing.assert_allclose(s.regressors(c, samples) @ theta, exp, rtol=1e-13, atol=1e-15)


def test_regressor_partials_match_finite_differences():
    s = dataclasses.replace(ModelStructure.published(),
                            CL=ModelStructure.published().CL + (Term("alpha3"), Term("alpha_de"),
                                                               Term("de3")))
    base = Samples([0.03, 0.05], [0.2, -0.1])
    h = 1e-6
    up_a = Samples(base.alpha + h, base.elevator)
    up_e = Samples(base.alpha, base.elevator + h)
    for c in CHANNELS:
        ja, je = s.regressor_partials(c, base)
        x0 = s.regressors(c, base)
        np.testing.assert_allclose(ja, (s.regressors(c, up_a) - x0) / h, atol=1e-5)
        np.testing.assert_allclose(je, (s.regressors(c, up_e) - x0) / h, atol=1e-5)


def test_structure_round_trips_through_toml_and_json(tmp_path):
    published = ModelStructure.published()
    augmented = dataclasses.replace(
        published, CL=published.CL + (Term("alpha3", prior_sigma=50.0),),
        CM=published.CM + (Term("qhat", prior_mean=-10.0, prior_sigma=30.0),))
    for structure in (published, augmented):
        for name in ("model.toml", "model.json"):
            path = tmp_path / name
            structure.save(path)
            assert ModelStructure.load(path) == structure
    text = (tmp_path / "model.toml").read_text()
    data = tomllib.loads(text)
    assert data["CL"] == ["alpha", "de", "one", "alpha3"]
    assert data["prior"]["CM_qhat"] == {"mean": -10.0, "sigma": 30.0}
    assert json.loads((tmp_path / "model.json").read_text())["CM"][-1] == "qhat"
    assert augmented.coefficient_names("CL")[-1] == "CL_alpha3"
    assert augmented.signals() == ("qhat",)
    assert not augmented.is_published()


def test_an_elevator_delay_round_trips_and_is_left_out_when_zero(tmp_path):
    delayed = dataclasses.replace(ModelStructure.published(), elevator_delay_s=0.032)
    for name in ("model.toml", "model.json"):
        path = tmp_path / name
        delayed.save(path)
        assert ModelStructure.load(path).elevator_delay_s == 0.032
    assert tomllib.loads((tmp_path / "model.toml").read_text())["elevator_delay_s"] == 0.032
    assert "elevator_delay_s" not in ModelStructure.published().to_dict()
    assert ModelStructure.load(Path(__file__).parents[1] / "onboard/models/elevator_delay.toml") \
        .elevator_delay_s == 0.032


def test_the_model_file_example_of_the_docs_is_read_as_documented():
    import re

    text = (Path(__file__).parents[1] / "docs" / "effects.md").read_text()
    block = re.search(r"```toml\n(.*?)```", text, re.S).group(1)
    s = ModelStructure.from_toml(block)
    assert s.elevator_delay_s == 0.032
    assert [t.name for t in s.CM][-1] == "qhat"
    assert s.CM[-1].prior_mean == 0.0 and s.CM[-1].prior_sigma == 100.0


@pytest.mark.parametrize("value", [-0.001, math.nan, math.inf, 0.25, "0.03", True])
def test_a_bad_elevator_delay_is_refused_naming_the_field(tmp_path, value):
    data = {**ModelStructure.published().to_dict(), "elevator_delay_s": value}
    with pytest.raises(ValueError, match=r"elevator_delay_s must be a number of seconds in "
                                         r"\[0, 0.2\]"):
        ModelStructure.from_dict(data)


def test_unknown_term_names_are_refused_with_a_clear_message(tmp_path):
    with pytest.raises(ValueError, match=r"unknown term name 'alpha4'.*known terms are one, "
                                         r"alpha, alpha2"):
        Term("alpha4")
    path = tmp_path / "bad.toml"
    path.write_text('CL = ["alpha", "de", "one", "alfa3"]\nCD = ["one"]\nCM = ["one"]\n')
    with pytest.raises(ValueError, match=r"bad\.toml: unknown term name 'alfa3' in channel CL"):
        ModelStructure.load(path)
    path.write_text('CL = ["one"]\nCD = ["one"]\nCM = ["one"]\nCX = ["one"]\n')
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['CX'\]"):
        ModelStructure.load(path)
    path.write_text('CL = ["one"]\nCD = ["one"]\n')
    with pytest.raises(ValueError, match=r"lacks channel\(s\) \['CM'\]"):
        ModelStructure.load(path)
    path.write_text('CL = ["one"]\nCD = ["one"]\nCM = ["one"]\n[prior.CL_alpha3]\nsigma = 1.0\n')
    with pytest.raises(ValueError, match=r"prior given for coefficient\(s\) \['CL_alpha3'\]"):
        ModelStructure.load(path)
    with pytest.raises(ValueError, match="more than once"):
        ModelStructure(CL=("alpha", "alpha"), CD=("one",), CM=("one",))
    s = ModelStructure(CL=("alpha", "qhat"), CD=("one",), CM=("one",))
    with pytest.raises(KeyError, match="extra signal 'qhat'"):
        s.regressors("CL", Samples([0.1], [0.2]))


# --- least squares against closed forms -------------------------------------------------------


def test_exactly_determined_noise_free_least_squares_is_exact():
    s = ModelStructure.published()
    values = dict(zip(AeroCoefficients.names(), FAULTED.as_array(), strict=True))
    rng = np.random.default_rng(3)
    for c in CHANNELS:
        p = len(s.terms(c))
        samples = Samples(rng.uniform(0.0, 0.1, p), rng.uniform(-0.2, 0.4, p))
        x = s.regressors(c, samples)
        theta = np.array([values[n] for n in s.coefficient_names(c)])
        fit = least_squares(x, x @ theta)
        assert fit.rank == p
        np.testing.assert_allclose(fit.theta, theta, rtol=1e-9)
        # and the Bayesian fit with a vague prior and tiny noise is the same
        vague = Prior.independent(np.zeros(p), np.full(p, 1e3))
        post, _ = bayesian_least_squares(x, x @ theta, vague, 1e-20)
        np.testing.assert_allclose(post, theta, rtol=1e-6)


def test_bayesian_fit_is_the_textbook_posterior_without_regressor_noise():
    rng = np.random.default_rng(4)
    x = np.column_stack([rng.normal(size=40), rng.normal(size=40), np.ones(40)])
    y = x @ [1.0, -2.0, 0.5] + 0.1 * rng.normal(size=40)
    prior = Prior.independent([0.5, -1.0, 0.0], [0.3, 2.0, 0.1])
    theta, cov = bayesian_least_squares(x, y, prior, 0.01)
    # θ = (Σ0⁻¹ + XᵀX/σ²)⁻¹(Σ0⁻¹m + Xᵀy/σ²),  P = (Σ0⁻¹ + XᵀX/σ²)⁻¹
    s0_inv = np.linalg.inv(prior.covariance)
    precision = s0_inv + x.T @ x / 0.01
    np.testing.assert_allclose(cov, np.linalg.inv(precision), rtol=1e-10)
    np.testing.assert_allclose(theta, np.linalg.solve(precision, s0_inv @ prior.mean
                                                      + x.T @ y / 0.01), rtol=1e-10)


def test_least_squares_sigma_matches_monte_carlo():
    """σ² (XᵀX)⁻¹ with σ² from the residual against the spread of θ_LS over 2000 noise draws."""
    s = ModelStructure.published()
    t = np.arange(250) / FS
    alpha, elevator = trajectory(t)
    samples = Samples(alpha, elevator)
    rng = np.random.default_rng(5)
    noise = {"CL": 1.5e-3, "CD": 1e-4, "CM": 2e-4}
    for c, truth in zip(CHANNELS, aerodynamics.coefficients(alpha, elevator, NOMINAL),
                        strict=True):
        x = s.regressors(c, samples)
        fits = [least_squares(x, truth + noise[c] * rng.standard_normal(truth.shape))
                for _ in range(2000)]
        spread = np.std([f.theta for f in fits], axis=0)
        reported = np.mean([f.sigmas for f in fits], axis=0)
        np.testing.assert_allclose(reported, spread, rtol=0.10)
        assert np.mean([f.sigma2 for f in fits]) == pytest.approx(noise[c] ** 2, rel=0.02)


def test_posterior_covariance_is_calibrated_when_the_prior_is_right():
    """θ ~ prior, y = Xθ + noise: Cov(θ̂ − θ) over 3000 draws equals the reported P (±10 %),
    for a well and for a poorly excited design."""
    s = ModelStructure.published()
    prior = prior_for(s)["CM"]
    rng = np.random.default_rng(6)
    t = np.arange(250) / FS
    for amp in (0.25, 0.0):
        alpha, elevator = trajectory(t, amp, 1.6 * amp, manoeuvre=False)
        alpha = alpha + 1e-3 * np.sin(2 * np.pi * 0.5 * t)  # a trace of excitation
        x = s.regressors("CM", Samples(alpha, elevator))
        errors = []
        for _ in range(3000):
            theta = prior.mean + prior.sigma * rng.standard_normal(4)
            y = x @ theta + 2e-4 * rng.standard_normal(250)
            est, cov = bayesian_least_squares(x, y, prior, 4e-8)
            errors.append(est - theta)
        np.testing.assert_allclose(np.std(errors, axis=0), np.sqrt(np.diag(cov)), rtol=0.10)


def test_chained_prior_is_the_information_form_and_zero_memory_is_the_anchor():
    anchor = Prior.independent([1.0, 2.0], [0.5, 0.5])
    previous = Prior(np.array([1.2, 1.9]), np.array([[0.01, 0.004], [0.004, 0.02]]))
    assert chained_prior(previous, anchor, 0.0) is anchor
    out = chained_prior(previous, anchor, 0.5)
    info = 0.5 * np.linalg.inv(previous.covariance) + 0.5 * np.linalg.inv(anchor.covariance)
    np.testing.assert_allclose(np.linalg.inv(out.covariance), info, rtol=1e-10)
    np.testing.assert_allclose(
        out.mean, np.linalg.solve(info, 0.5 * np.linalg.inv(previous.covariance) @ previous.mean
                                  + 0.5 * np.linalg.inv(anchor.covariance) @ anchor.mean),
        rtol=1e-10)


def test_twin_solve_is_the_pure_functions_on_its_window():
    """The class is the pure functions plus bookkeeping (filterpy style)."""
    twin, est, (seen, cl, cd, cm) = one_window(NOMINAL, config=TwinConfig(cusum_h=math.inf))
    s = twin.structure
    cfg = twin.config
    for c, y in zip(CHANNELS, (cl, cd, cm), strict=True):
        x = s.regressors(c, seen)
        ja, je = s.regressor_partials(c, seen)
        nxx = regressor_noise(ja, je, cfg.alpha_noise, cfg.elevator_noise)
        ls = least_squares(x, y)
        noise_var = (10.0 * cfg.noise_sigma[c] ** 2 + ls.rss) / (10.0 + y.size - ls.rank)
        theta, cov = bayesian_least_squares(x, y, prior_for(s)[c], noise_var, nxx)
        np.testing.assert_allclose(est.channel_values(c), theta, rtol=1e-9)
        np.testing.assert_allclose(est.covariances[c], cov, rtol=1e-9, atol=1e-9 * cov.max())
        np.testing.assert_allclose([est.ls_sigmas[n] for n in s.coefficient_names(c)],
                                   ls.sigmas, rtol=1e-9)
        info = information(x, noise_var, prior_for(s)[c].sigma, twin._moment[c], nxx)
        assert est.variance_ratio[c] == pytest.approx(info.variance_ratio, rel=1e-9)


# --- Remark 2: informative or not -------------------------------------------------------------


def test_a_steady_window_stays_at_the_prior_and_is_flagged_not_informative():
    """α, δe constant up to 0.01° sensor noise (Remark 2): every coefficient stays within
    0.01 prior σ of the prior (measured ≤ 0.002 σ over 5 seeds), while the paper's plain
    least squares on the same window is garbage (≥ 9 prior σ off in every channel)."""
    twin, est, (seen, cl, cd, cm) = one_window(NOMINAL, alpha_amp_deg=0.0,
                                               elevator_amp_deg=0.0, manoeuvre=False)
    prior = prior_for(twin.structure)
    for c, y in zip(CHANNELS, (cl, cd, cm), strict=True):
        assert not est.informative[c], est.reasons[c]
        assert est.reasons[c].startswith("not informative: envelope variance ratio")
        assert est.variance_ratio[c] > 0.1
        moved = (est.channel_values(c) - prior[c].mean) / prior[c].sigma
        assert np.max(np.abs(moved)) < 0.01, (c, moved)
        # the paper's algorithm, θ = (XᵀX)⁻¹Xᵀy, on the same window
        plain = least_squares(twin.structure.regressors(c, seen), y).theta
        assert np.max(np.abs((plain - prior[c].mean) / prior[c].sigma)) > 5.0
    assert np.all(nrmse(est, NOMINAL) < 0.001)


def test_a_well_excited_window_moves_to_the_truth_and_is_flagged_informative():
    """One second of manoeuvre with the Table 1 coefficients, from the published prior (40 %
    wrong, 2 prior σ): the data win. Detector off, so this is the plain Bayesian update."""
    twin, est, _ = one_window(FAULTED, config=TwinConfig(cusum_h=math.inf), seed=7)
    assert all(est.informative.values()), est.reasons
    assert all(r.startswith("informative") for r in est.reasons.values())
    err = nrmse(est, FAULTED)
    assert np.all(err < 0.03), err
    prior_err = nrmse(DigitalTwin().solve(), FAULTED)
    assert np.all(prior_err > 0.3)  # the prior alone is 40 % off
    # the dominant coefficients individually (the α/α² split of C_M is not, in 1 s)
    for name in ("CL_alpha", "CL_de", "CD_de2", "CM_de"):
        assert est.values[name] == pytest.approx(getattr(FAULTED, name), rel=0.04)


def test_excitation_needed_to_be_informative():
    """Steady flight plus the multisine at scale a (three α sines of a, four δe sines of 1.6a;
    0.01° sensor noise on both): all three channels are informative from a = 0.04° (α RMS
    0.049°, δe RMS 0.09°, i.e. about 5× and 9× the sensor noise); none is at a ≤ 0.02°, where
    the excitation is under √10 × the noise and is not counted. C_L needs the most (its noise,
    0.5 % of C_L, is the largest relative to its sensitivity). Printed with -s."""
    results = {}
    for amp in (0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.1, 0.25):
        _, est, _ = one_window(NOMINAL, alpha_amp_deg=amp, elevator_amp_deg=1.6 * amp,
                               manoeuvre=False)
        results[amp] = est
        print(f"multisine {amp:4.2f} deg: variance ratio "
              + ", ".join(f"{c} {est.variance_ratio[c]:.4f}" for c in CHANNELS)
              + f"  informative {[est.informative[c] for c in CHANNELS]}")
    for amp in (0.0, 0.01, 0.02):
        assert not any(results[amp].informative.values()), amp
    for amp in (0.04, 0.05, 0.1, 0.25):
        assert all(results[amp].informative.values()), amp
    ratios = [max(results[a].variance_ratio.values()) for a in sorted(results)]
    assert ratios[-1] < ratios[4] < ratios[0]


# --- the paper's experiment: Table 1 before and after the fault ------------------------------


@pytest.fixture(scope="module")
def paper_flight():
    return fly(seed=0)


def test_twin_recovers_table1_before_and_after_the_fault(paper_flight):
    twin, history = paper_flight
    before = np.array([nrmse(e, truth) for t, e, truth in history if 1.0 <= t < 10.0])
    after = np.array([nrmse(e, truth) for t, e, truth in history if 11.5 <= t])
    at_115 = next(nrmse(e, truth) for t, e, truth in history if t >= 11.5)
    print(f"NRMSE max over [1, 10) s: {before.max(axis=0).round(4)}; at 11.5 s: "
          f"{at_115.round(4)}; max over [11.5, 14] s: {after.max(axis=0).round(4)}")
    assert np.all(before.max(axis=0) < 0.02)
    assert np.all(at_115 < 0.03)
    assert np.all(after.max(axis=0) < 0.03)
    assert all(all(e.informative.values()) for t, e, _ in history if 1.0 <= t < 10.0)
    assert all(all(e.informative.values()) for t, e, _ in history if 11.5 <= t)
    # Table 1 coefficient by coefficient: the dominant ones within 5 % (12 seeds: ≤ 3.1 %);
    # CD_alpha, CD_de and the α/α² split of C_M move the coefficients too little to be
    # identified one by one in 1 s (the envelope prediction above is what they affect).
    e95 = next(e for t, e, _ in history if t >= 9.5)
    e115 = next(e for t, e, _ in history if t >= 11.5)
    for name in ("CL_alpha", "CL_de", "CD_de2", "CM_0", "CM_de"):
        assert e95.values[name] == pytest.approx(getattr(NOMINAL, name), rel=0.05), name
        assert e115.values[name] == pytest.approx(getattr(FAULTED, name), rel=0.05), name


def test_the_fault_is_detected_at_once_and_the_old_data_forgotten(paper_flight):
    twin, history = paper_flight
    assert len(twin.changes) == 1  # no false alarm in 10 s of noisy manoeuvre
    event = twin.changes[0]
    print(f"change detected at {event.t_detected:.3f} s (onset {event.t_onset:.3f} s, "
          f"{event.channel})")
    assert 10.0 <= event.t_detected <= 10.02  # measured: 10.004 s, the 2nd faulty sample
    assert 9.99 <= event.t_onset < 10.0
    flagged = [e for t, e, _ in history if e.change_detected]
    assert len(flagged) == 1 and flagged[0].last_change == event
    after = [e for t, e, _ in history if t > event.t_detected]
    assert after[0].samples_used <= 5  # the pre-fault second has left the window
    assert all(e.prior_relaxed["CL"] for e in after)
    assert all(not e.prior_relaxed["CL"] for t, e, _ in history if t < 10.0)


@pytest.mark.slow
def test_no_false_alarm_in_a_minute_without_fault():
    twin, history = fly(seed=11, duration=60.0, fault_time=math.inf)
    assert twin.changes == ()
    worst = np.max([nrmse(e, NOMINAL) for t, e, _ in history[::10] if t >= 1.0], axis=0)
    assert np.all(worst < 0.02)


def test_a_poorly_excited_stretch_after_the_fault_keeps_the_learnt_model():
    """Manoeuvre until 13 s, steady (sensor noise only) afterwards: the chained prior keeps
    the post-fault model instead of falling back on the published one."""
    twin, _ = fly(seed=2, duration=13.0)
    rng = np.random.default_rng(12)
    t = 13.0 + np.arange(1, 751) / FS
    alpha, elevator = np.full(t.size, 3.0 * DEG), np.full(t.size, 15.0 * DEG)
    for k in range(0, t.size, 5):
        seen, cl, cd, cm = measure(alpha[k:k + 5], elevator[k:k + 5], FAULTED, rng)
        twin.add(t[k:k + 5], seen, cl, cd, cm)
        est = twin.solve()
    assert not any(est.informative.values())
    assert len(twin.changes) == 1
    assert np.all(nrmse(est, FAULTED) < 0.03)


# --- augmented structure ----------------------------------------------------------------------


def test_an_augmented_structure_identifies_the_extra_coefficient():
    """C_L has a cubic term (C_L^α³ = 40, as in hidden_effects.toml) that eq. (3) lacks. Over a
    10 s window of the manoeuvre (α 1.5°…4°), the CL structure with "alpha3" finds it."""
    rng = np.random.default_rng(8)
    t = np.arange(2500) / FS
    alpha, elevator = trajectory(t)
    seen, cl, cd, cm = measure(alpha, elevator, NOMINAL, rng, extra_cl=40.0 * alpha**3)
    published = ModelStructure.published()
    augmented = dataclasses.replace(published, CL=published.CL + (Term("alpha3"),))
    config = TwinConfig(window_s=10.0, cusum_h=math.inf)
    fits = {}
    for name, structure in (("published", published), ("augmented", augmented)):
        twin = DigitalTwin(structure, config=config)
        twin.add(t, seen, cl, cd, cm)
        fits[name] = twin.solve()
    est = fits["augmented"]
    assert est.aero is None and fits["published"].aero is not None
    assert est.values["CL_alpha3"] == pytest.approx(40.0, abs=3.0 * est.sigmas["CL_alpha3"])
    assert est.sigmas["CL_alpha3"] < 2.0  # measured 1.35 (6 seeds: 39.1 … 42.3)
    assert est.values["CL_alpha"] == pytest.approx(NOMINAL.CL_alpha, rel=0.01)
    assert est.noise_sigma["CL"] < fits["published"].noise_sigma["CL"]
    pred = est.predict(alpha, elevator)[0]
    truth = aerodynamics.lift_coefficient(alpha, elevator, NOMINAL) + 40.0 * alpha**3
    assert np.sqrt(np.mean((pred - truth) ** 2)) < 2e-4


def test_a_structure_with_an_extra_signal_identifies_pitch_damping():
    """C_M += C_M,q·q̂ with C_M,q = −20 (hidden_effects.toml), q̂ = Q·c̄/(2V) handed to the twin
    as an extra signal (a 0.3 Hz + 1.1 Hz pitch-rate wobble, |q̂| ≤ 3e-5); 10 s window."""
    rng = np.random.default_rng(9)
    t = np.arange(2500) / FS
    alpha, elevator = trajectory(t)
    qhat = 2e-5 * np.sin(2 * np.pi * 0.3 * t) + 1e-5 * np.sin(2 * np.pi * 1.1 * t + 1.0)
    seen, cl, cd, cm = measure(alpha, elevator, NOMINAL, rng)
    cm = cm - 20.0 * qhat
    seen = Samples(seen.alpha, seen.elevator, {"qhat": qhat})
    published = ModelStructure.published()
    structure = dataclasses.replace(published, CM=published.CM + (Term("qhat"),))
    twin = DigitalTwin(structure, config=TwinConfig(window_s=10.0, cusum_h=math.inf))
    twin.add(t, seen, cl, cd, cm)
    est = twin.solve()
    assert est.values["CM_qhat"] == pytest.approx(-20.0, abs=3.0 * est.sigmas["CM_qhat"])
    assert est.sigmas["CM_qhat"] < 2.0
    with pytest.raises(KeyError, match="qhat"):
        twin.add(10.0, Samples(0.05, 0.2), 0.3, 0.05, 0.0)


# --- plumbing ---------------------------------------------------------------------------------


def test_estimate_api_and_time_order():
    twin = DigitalTwin()
    est = twin.solve()
    assert est.samples_used == 0 and not any(est.informative.values())
    assert est.aero == NOMINAL
    cl, cd, cm = est.predict(GRID_A, GRID_E)
    assert cl.shape == GRID_A.shape
    np.testing.assert_allclose(cd, aerodynamics.drag_coefficient(GRID_A, GRID_E, NOMINAL))
    twin.add([0.0, 0.004], Samples([0.03, 0.03], [0.2, 0.2]), [0.3, 0.3], [0.05, 0.05],
             [0.0, 0.0])
    with pytest.raises(ValueError, match="must not decrease"):
        twin.add(0.002, Samples(0.03, 0.2), 0.3, 0.05, 0.0)
    with pytest.raises(ValueError, match="memory"):
        TwinConfig(memory=1.0)


# --- the hot path is the clear path, bit for bit ------------------------------------------------


def _estimate_record(est):
    """Everything an estimate says, for exact comparison."""
    return (est.t, dict(est.values), dict(est.sigmas), dict(est.ls_sigmas),
            {c: est.covariances[c].tolist() for c in CHANNELS}, dict(est.informative),
            dict(est.reasons), dict(est.variance_ratio), dict(est.min_information),
            dict(est.condition), dict(est.noise_sigma), dict(est.prior_relaxed),
            est.samples_used, est.change_detected, est.last_change)


def _assert_estimates_agree(a, b):
    """The compiled solve (a) against the clear one (b): every decision identical (flags,
    reasons, directions, changes), the floats to rounding. The windows are ill-conditioned
    (cond(XᵀX) of the scaled regressors up to 1e15 in flight), so what the data barely inform
    moves with the order of XᵀX's sums: the clear path given a Fortran-ordered X (another BLAS
    summation order) moves θ by 5e-7 of its σ and min λ by 7e-7 (measured; the compiled
    solve differs from it by 5e-8 σ on the published structure, 1.5e-6 on an 8-term one).
    Hence θ within 1e-5 σ, P within 1e-5 √(P_ii P_jj), σ and min λ to rtol 1e-5; the
    condition and the data-only σ to rtol 1e-9 + 8ε√condition; σ̂ and ρ to rtol 1e-9, 1e-7."""
    assert (a.t, dict(a.informative), dict(a.prior_relaxed), a.samples_used,
            a.change_detected, a.last_change) == (b.t, dict(b.informative),
                                                  dict(b.prior_relaxed), b.samples_used,
                                                  b.change_detected, b.last_change)
    for c in CHANNELS:
        ra, rb = a.reasons[c], b.reasons[c]
        if " excite " in rb:
            excited = int(rb.split(" excite ")[1].split(" of ")[0])
            if len(b.structure.terms(c)) - excited > 1:
                # several directions left to the prior (information 0): the weakest is any
                # vector of that subspace, which LAPACK picks by rounding
                ra, rb = (re.sub(r"weakest ~ .*? \(information", "weakest ~ (information", r)
                          for r in (ra, rb))
        assert ra == rb
    names = list(b.values)
    assert list(a.values) == names
    sigma = np.array([b.sigmas[n] for n in names])
    theta_a, theta_b = (np.array([e.values[n] for n in names]) for e in (a, b))
    assert np.all(np.abs(theta_a - theta_b) <= 1e-5 * sigma)
    np.testing.assert_allclose([a.sigmas[n] for n in names], sigma, rtol=1e-5)
    for c in CHANNELS:
        # the data-only least squares (SVD of the scaled X): its smallest singular value, so
        # the condition and the data-only σ, are exact to ~ε·√condition (LAPACK's or ours)
        rtol = 1e-9 + 8.0 * np.finfo(float).eps * math.sqrt(b.condition[c])
        if math.isfinite(b.condition[c]):
            assert a.condition[c] == pytest.approx(b.condition[c], rel=rtol)
        else:
            assert a.condition[c] == b.condition[c]
        own = b.structure.coefficient_names(c)
        np.testing.assert_allclose([a.ls_sigmas[n] for n in own],
                                   [b.ls_sigmas[n] for n in own], rtol=rtol)
        pa, pb = a.covariances[c], b.covariances[c]
        assert np.all(np.abs(pa - pb) <= 1e-5 * np.sqrt(np.outer(pb.diagonal(), pb.diagonal())))
        assert a.noise_sigma[c] == pytest.approx(b.noise_sigma[c], rel=1e-9)
        assert a.variance_ratio[c] == pytest.approx(b.variance_ratio[c], rel=1e-7)
        assert a.min_information[c] == pytest.approx(b.min_information[c], rel=1e-5)


def _fly_fast_and_clear(duration, **trajectory_kw):
    fast, clear = DigitalTwin(), DigitalTwin()
    clear._fast = False
    _, fast_history = fly(duration=duration, twin=fast, **trajectory_kw)
    _, clear_history = fly(duration=duration, twin=clear, **trajectory_kw)
    return fast, clear, fast_history, clear_history


@pytest.mark.parametrize("manoeuvre", [True, False])
def test_the_fast_solve_agrees_with_the_clear_solve(manoeuvre):
    """DigitalTwin's hot path (the compiled kernels, deferred strings) gives the estimate of
    the pure functions (_assert_estimates_agree), through a fault, a detected change and the
    chained priors, and in steady flight where directions are left to the prior."""
    fast, clear, fh, ch = _fly_fast_and_clear(11.5, manoeuvre=manoeuvre)
    assert fast._fast and not clear._fast
    assert len(fh) == len(ch) > 500
    for (_, a, _), (_, b, _) in zip(fh, ch, strict=True):
        _assert_estimates_agree(a, b)
    assert fast.changes == clear.changes
    if manoeuvre:
        assert fast.changes  # the fault was detected: the relaxed anchor was exercised
    for c in CHANNELS:
        sd = clear.prior(c).sigma
        assert np.all(np.abs(fast.prior(c).mean - clear.prior(c).mean) <= 1e-6 * sd)
        np.testing.assert_allclose(fast.prior(c).covariance, clear.prior(c).covariance,
                                   rtol=0, atol=1e-6 * sd.max() ** 2)


def test_the_fast_chained_prior_is_chained_prior():
    twin = DigitalTwin()
    rng = np.random.default_rng(4)
    for c in CHANNELS:
        p = len(twin.structure.terms(c))
        for _ in range(20):
            a = rng.standard_normal((p, 2 * p))
            cov = a @ a.T / (2 * p) * twin.prior(c).covariance.diagonal().mean()
            previous = Prior(twin.prior(c).mean + 0.1 * rng.standard_normal(p),
                             0.5 * (cov + cov.T))
            fast = twin._chained_prior_fast(c, previous)
            clear = chained_prior(previous, twin._anchor[c], twin.config.memory)
            sd = clear.sigma
            np.testing.assert_allclose(fast.mean, clear.mean, rtol=0, atol=1e-9 * sd.max())
            np.testing.assert_allclose(fast.covariance, clear.covariance, rtol=1e-9,
                                       atol=1e-12 * sd.max() ** 2)


#: A structure with every vocabulary term in some channel, for the one-sample path.
_EVERY_TERM = ModelStructure(
    CL=("alpha", "de", "one", "alpha3", "qhat", "eta1"),
    CD=("alpha2", "alpha", "de2", "de", "one", "de3", "mach", "eta2"),
    CM=("alpha2", "alpha", "de", "one", "alpha_de", "qbar", "de_rate"))


def test_every_vocabulary_term_has_a_float_row_equal_to_its_column():
    assert set(VOCABULARY) == {t.name for c in CHANNELS for t in _EVERY_TERM.terms(c)}
    rng = np.random.default_rng(5)
    signals = _EVERY_TERM.signals()
    for _ in range(200):
        a, d = rng.uniform(-0.3, 0.5), rng.uniform(-0.6, 0.6)
        extra = {s: float(rng.standard_normal()) for s in signals}
        samples = Samples(a, d, extra)
        for c in CHANNELS:
            x, ja, je = _EVERY_TERM.regressor_row(c, a, d, extra)
            pa, pe = _EVERY_TERM.regressor_partials(c, samples)
            assert x == _EVERY_TERM.regressors(c, samples)[0].tolist()
            assert ja == pa[0].tolist() and je == pe[0].tolist()


@pytest.mark.parametrize("structure", [None, _EVERY_TERM], ids=["published", "every_term"])
def test_add_sample_is_add_of_one_sample_bit_for_bit(structure):
    """The flight computer's one-sample path: the same window, detector and estimates as
    ``add(t, Samples(...))``, through the Table 1 fault; and the fast solve the clear one
    (twins[2], _assert_estimates_agree) on structures of up to 8 terms a channel, with extra
    signals."""
    config = TwinConfig(holdoff_s=1.0)
    twins = [DigitalTwin(structure, config=config) for _ in range(3)]
    twins[2]._fast = False
    rng = np.random.default_rng(6)
    t = np.arange(0, 12.0, 0.02)
    alpha, elevator = trajectory(t)
    signals = twins[0].structure.signals()
    for k, tk in enumerate(t):
        truth = FAULTED if tk >= 10.0 else NOMINAL
        seen, cl, cd, cm = measure(alpha[k:k + 1], elevator[k:k + 1], truth, rng)
        extra = {s: float(rng.uniform(-1e-3, 1e-3)) for s in signals}
        a, d = float(seen.alpha[0]), float(seen.elevator[0])
        y = (float(cl[0]), float(cd[0]), float(cm[0]))
        found = [twins[0].add(float(tk), Samples(a, d, extra), *y),
                 twins[1].add_sample(float(tk), a, d, *y, extra),
                 twins[2].add(float(tk), Samples(a, d, extra), *y)]
        assert found[0] == found[1] == found[2]
        if k % 2:
            estimates = [twin.solve() for twin in twins]
            assert _estimate_record(estimates[0]) == _estimate_record(estimates[1])
            _assert_estimates_agree(estimates[1], estimates[2])
    assert twins[0].changes and twins[0].changes == twins[1].changes
    for c in CHANNELS:
        for kind in ("x", "ja", "je", "y"):
            np.testing.assert_array_equal(twins[0]._buffer.get(c, kind),
                                          twins[1]._buffer.get(c, kind))
    with pytest.raises(ValueError, match="must not decrease"):
        twins[1].add_sample(1.0, 0.05, 0.2, 0.3, 0.05, 0.0, {s: 0.0 for s in signals})
    if signals:
        with pytest.raises(KeyError, match=signals[0]):
            twins[1].add_sample(20.0, 0.05, 0.2, 0.3, 0.05, 0.0)


def test_deferred_fields_read_like_dicts():
    twin, est, _ = one_window(NOMINAL)
    assert set(est.reasons) == set(CHANNELS) and len(est.reasons) == 3
    assert dict(est.reasons) == {c: est.reasons[c] for c in CHANNELS}
    assert set(est.ls_sigmas) == set(est.values)
    assert repr(est.reasons).startswith("{")


def test_the_windows_drop_is_the_sorted_search():
    """_Buffer.drop_until (stepping over the first rows) forgets what
    ``np.searchsorted(times, t, side="right")`` says: repeated times, cuts before, between,
    on and after the rows, ±inf and NaN."""
    from onboard.twin import _Buffer

    rng = np.random.default_rng(8)
    for _ in range(200):
        times = np.sort(rng.choice(np.arange(0.0, 3.0, 0.25), size=rng.integers(0, 12)))
        for cut in (-1.0, *times.tolist(), 0.3, 1.1, 5.0, math.inf, -math.inf, math.nan):
            buffer = _Buffer({"CL": 2}, capacity=16)
            buffer.append(times, {(c, k): np.zeros((times.size, 2 if k != "y" else 1))
                                  for c in ("CL",) for k in ("x", "ja", "je", "y")})
            buffer.drop_until(0.1)  # (a window that does not start at row 0)
            start = buffer.start
            buffer.drop_until(cut)
            kept = times[start:]
            assert buffer.start - start == int(np.searchsorted(kept, cut, side="right"))


def test_a_solves_estimate_is_the_constructors():
    """DigitalTwin.solve builds its TwinEstimate by filling __dict__ (twin._estimate_of):
    exactly the dataclass's fields, in order, and the constructor's object from them."""
    import dataclasses

    _, est, _ = one_window(NOMINAL)
    names = [f.name for f in dataclasses.fields(TwinEstimate)]
    assert list(vars(est)) == names
    rebuilt = TwinEstimate(**{n: getattr(est, n) for n in names})
    assert vars(rebuilt) == vars(est)
    assert est.base_aero == rebuilt.base_aero and est.all_informative == rebuilt.all_informative
    # the Information of each channel, the chained priors and the candidates (twin._filled)
    twin, _, _ = one_window(NOMINAL)
    for _ in range(3):
        twin._t_last += twin.config.window_s  # the candidates leave the window: chained
        twin.solve()
    infos = [part for entry in twin.estimate.reasons._args[0].values() for part in entry
             if isinstance(part, Information)]
    assert len(infos) == 3
    objects = [twin._prior[c] for c in CHANNELS] + infos
    objects += [prior for _, priors in twin._candidates for prior in priors.values()]
    for obj in objects:
        names = [f.name for f in dataclasses.fields(obj)]
        assert list(vars(obj)) == names, type(obj)
        rebuilt = type(obj)(**{n: getattr(obj, n) for n in names})
        assert repr(rebuilt) == repr(obj)
