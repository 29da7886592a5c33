"""The statistic with which ``hfv analyze`` adds an effect: the F after prewhitening with an
autoregressive noise model (ground.analysis.effects.prewhitened_f), against closed-form references.

No flights: synthetic series whose truth is known. The training samples of an analysis come
in runs of 2 s (every third 1 s block is held out), so the series here come in runs too.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from ground.analysis.effects import (
    ar_noise_model,
    prewhiten,
    prewhitened_f,
    training_segments,
)


def _ar(rng, n, coeffs, scale=1.0):
    """An AR process x_k = Σ a_j x_{k−j} + w_k, started far enough back to be stationary."""
    p = len(coeffs)
    w = rng.normal(scale=scale, size=n + 500)
    x = np.zeros(n + 500)
    for k in range(p, n + 500):
        x[k] = sum(coeffs[j] * x[k - 1 - j] for j in range(p)) + w[k]
    return x[500:]


def test_training_segments_break_at_gaps():
    t = np.concatenate([np.arange(0.0, 2.0, 0.02), np.arange(3.0, 5.0, 0.02),
                        np.arange(6.0, 6.5, 0.02)])
    segs = training_segments(t)
    assert [(s.start, s.stop) for s in segs] == [(0, 100), (100, 200), (200, 225)]
    assert training_segments(np.arange(0.0, 1.0, 0.02)) == [slice(0, 50)]


def test_ar_noise_model_recovers_an_ar2_process():
    """a = (0.5, −0.3) from 4 runs of 2000 samples: least-squares σ ≈ √((1 − a2²)/n) ≈ 0.011
    per coefficient; tolerance 4σ (measured 0.520, −0.297). BIC picks order 2 (an order-3
    term would be 0 ± 0.011)."""
    rng = np.random.default_rng(11)
    runs = [_ar(rng, 2000, (0.5, -0.3)) for _ in range(4)]
    x = np.concatenate(runs)
    segs = training_segments(np.concatenate([np.arange(2000) * 0.02 + 100.0 * i
                                             for i in range(4)]))
    a = ar_noise_model(x, segs)
    assert len(a) == 2
    assert a == pytest.approx([0.5, -0.3], abs=0.045)
    # prewhitening with the true model leaves the innovations: white, unit variance
    w = prewhiten(x, segs, np.array([0.5, -0.3]))
    assert len(w) == len(x) - 4 * 2
    assert np.var(w) == pytest.approx(1.0, rel=0.05)
    assert abs(np.corrcoef(w[1:], w[:-1])[0, 1]) < 0.05


def test_prewhitened_f_is_an_f_distribution_where_the_plain_f_is_not():
    """Null: y = 1 + 2 u + AR(1) noise (φ = 0.8), and a candidate c, a slow AR(1) (φ = 0.97)
    independent of y; 4 runs of 100 samples (as an analysis' training data). The plain partial
    F assumes white residuals and rejects far more often than its 5 % (measured 46.5 %); the
    prewhitened F, referred to F(1, n_w − 3), must reject 5 % within the binomial 3σ of 400
    draws, 1.7 … 8.3 % (measured 4.75 %)."""
    rng = np.random.default_rng(3)
    segs = training_segments(np.concatenate([np.arange(100) * 0.02 + 3.0 * i
                                             for i in range(4)]))
    draws, plain_rej, white_rej = 400, 0, 0
    for _ in range(draws):
        u = np.concatenate([_ar(rng, 100, (0.9,)) for _ in range(4)])
        c = np.concatenate([_ar(rng, 100, (0.97,)) for _ in range(4)])
        e = np.concatenate([_ar(rng, 100, (0.8,), scale=0.1) for _ in range(4)])
        y = 1.0 + 2.0 * u + e
        x0 = np.column_stack([np.ones(400), u])
        x1 = np.column_stack([x0, c])
        f = prewhitened_f(x0, x1, y, segs, 1)
        n_w = 400 - 4 * len(ar_noise_model(y - x1 @ np.linalg.lstsq(x1, y, rcond=None)[0],
                                           segs))
        white_rej += f > stats.f.ppf(0.95, 1, n_w - 3)
        r0 = y - x0 @ np.linalg.lstsq(x0, y, rcond=None)[0]
        r1 = y - x1 @ np.linalg.lstsq(x1, y, rcond=None)[0]
        plain = (r0 @ r0 - r1 @ r1) / (r1 @ r1 / (400 - 3))
        plain_rej += plain > stats.f.ppf(0.95, 1, 397)
    assert plain_rej / draws > 0.25  # the colored residual fools the plain F
    assert 0.017 <= white_rej / draws <= 0.083


def test_prewhitened_f_finds_a_real_effect():
    """Alternative: the same design with 0.02·c in y (c of unit scale): the effect is found
    on every one of 50 draws at F > 25 (the analysis' threshold; measured minimum F 74,
    median 150)."""
    rng = np.random.default_rng(4)
    segs = training_segments(np.concatenate([np.arange(100) * 0.02 + 3.0 * i
                                             for i in range(4)]))
    for _ in range(50):
        u = np.concatenate([_ar(rng, 100, (0.9,)) for _ in range(4)])
        c = np.concatenate([_ar(rng, 100, (0.97,), scale=0.25) for _ in range(4)])
        e = np.concatenate([_ar(rng, 100, (0.8,), scale=0.01) for _ in range(4)])
        y = 1.0 + 2.0 * u + 0.02 * c + e
        x0 = np.column_stack([np.ones(400), u])
        assert prewhitened_f(x0, np.column_stack([x0, c]), y, segs, 1) > 25.0
