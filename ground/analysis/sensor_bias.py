"""Constant sensor biases that ``hfv analyze`` reports under ``sensors`` (issue 5).

Why not from the aerodynamic residual: a constant accelerometer bias b_z shifts the rebuilt C_L
by −m·cos α·b_z/(q̄S) (``ground.analysis.effects._bias_column``), which on these flights varies
by about 0.1 % of its mean (α within a few degrees, q̄ within 0.1 %): it is the intercept C_L^0
to 1e-3. Measured (docs/effects.md): with the estimator's bias correction switched off, a 1
ft/s² z bias moved C_L^0 by −0.0089 (predicted −0.0088) and the ``accel_bias_z`` candidate
scored F = 5.2 (6.3 on the same flight without bias): not separable, absorbed by C_L^0.

What does separate a constant bias from the aerodynamics is kinematic redundancy: the onboard
estimator (:class:`onboard.estimator.Estimator`) carries bias states for the accelerometer
(x, z; the flight-path filter compares the integrated specific force with the navigation
velocity and position) and for the pitch gyro (the pitch filter compares it with the bias-free
navigation pitch rate). The analysis already runs that estimator; here its bias states are
tested:

    b̂ = mean of the estimate over the analysed samples (t ≥ ``skip_s``, trusted frames),
    σ = the standard error of that mean by batch means: the samples cut into
        :data:`BATCHES` consecutive batches of equal length (1.2 s on a 15 s flight),
        σ = sd(batch means)/√BATCHES (sd with BATCHES − 1 degrees of freedom),
    statistic = (b̂/σ)², reported when above the threshold (the analysis' F threshold, 25).

Why batch means: the bias state's trajectory is strongly autocorrelated (a Kalman estimate
of a random walk: within a clean 12 s window it wanders by 0.016 m/s² RMS about its mean,
slowly), so the plain standard error of its mean (n = 3000 frames) would be far too small,
while the filter's own 1σ (``filter_sigma``: 0.029 m/s² for the accelerometer, 2.8e-5
rad/s for the gyro; the σ of this test until issue 14) is the random-walk-inflated
uncertainty of the *current* state, 10–100× the scatter of the mean. Batches of 1.2 s are
longer than the wander's correlation (its autocorrelation, seed 1: 0.58 at 0.25 s, 0.26
at 0.5 s, 0.04 at 1 s) and leave 9 degrees of freedom (P(|t₉| > 5) = 7e-4).
Measured on 16 clean small-step flights (seeds 1–16, truth from the plant's drawn turn-on
biases): σ_z 0.0017–0.0050 m/s² (the error b̂ − truth, 0.0013 m/s² RMS, is within 2σ on
every flight: the test stays conservative, about 2×), σ_x 0.0015–0.0046 m/s², σ_q
3.2e-6–6.0e-6 rad/s; the largest statistic 7.5 (z, seed 14). A 0.05 m/s² z bias (seed 1)
is found: b̂ 0.0505 ± 0.0033 m/s² (truth 0.0495 with the turn-on draw), statistic 240 (it
was 0.050 ± 0.029, statistic 3, never reported). The detection limit is 5σ ≈ 0.015 m/s²
(1.5 mg) for the accelerometer and ≈ 2.5e-5 rad/s (5 °/h) for the gyro. Units reported:
m/s² and rad/s (SI, as the wire). False-alarm rates on clean flights:
tools/false_positives.py ("sensors"), docs/effects.md.

Not covered: an air-data bias (the scenario has no air-data bias setting, and the in-process
test flights do not apply sensor faults): V and h come mostly from the navigation solution.
"""

from __future__ import annotations

import math

import numpy as np

from hil.units import M_PER_FT

#: (sensor, effect name, unit, SI factor) of each estimator bias state tested.
BIAS_STATES = (
    ("accelerometer", "accel_bias_x", "m/s²", M_PER_FT),
    ("accelerometer", "accel_bias_z", "m/s²", M_PER_FT),
    ("gyro", "gyro_bias_y", "rad/s", 1.0),
)


#: Batches of :func:`batch_means_sigma`.
BATCHES = 10
#: Shortest window tested, s (5 batches of the 1.2 s of a 15 s flight). Measured on the
#: 4.5 s segments before a fault at 7.5 s (60 flights, tools/false_positives.py --fault):
#: batches of 0.45 s, shorter than the state's correlation, gave a z statistic of 48.5
#: (seed 41) and 11–18 on 7 more flights; 4 batches of 1.1 s instead gave 30, 51 (gyro),
#: 28: too few degrees of freedom. On the 6.5 s segments after the fault the largest was
#: 14.9, on the 12 s clean windows 7.5. Shorter windows are listed untested.
MIN_WINDOW_S = 6.0


def batch_means_sigma(x: np.ndarray, batches: int = BATCHES) -> float:
    """Standard error of mean(x) for an autocorrelated series by batch means: x cut into
    ``batches`` consecutive batches of equal length (the last few samples dropped),
    sd(batch means, ddof 1)/√batches. NaN for fewer than 2 samples per batch."""
    x = np.asarray(x, float)
    size = len(x) // batches
    if batches < 2 or size < 2:
        return math.nan
    means = x[: size * batches].reshape(batches, size).mean(axis=1)
    return float(np.std(means, ddof=1) / math.sqrt(batches))


class BiasTracker:
    """Collects the estimator's bias states and their 1σ frame by frame."""

    def __init__(self) -> None:
        self.rows: list[tuple[float, ...]] = []

    def add(self, estimator, estimate) -> None:
        """Record one trusted frame (``estimator``: the :class:`Estimator` after its update,
        whose ``state`` holds the filter covariances; ``estimate``: its output)."""
        s = estimator.state
        self.rows.append((estimate.t_us * 1e-6,
                          float(estimate.accel_bias_b[0]), float(estimate.accel_bias_b[2]),
                          float(estimate.gyro_bias),
                          math.sqrt(max(float(s.path_P[3, 3]), 0.0)),
                          math.sqrt(max(float(s.path_P[4, 4]), 0.0)),
                          math.sqrt(max(float(s.pitch_P[3, 3]), 0.0))))

    def effects(self, skip_s: float, threshold: float,
                end_s: float = math.inf) -> tuple[dict, list[dict]]:
        """(``sensors`` entries that pass, every tested state with its statistic), over the
        samples with ``skip_s`` ≤ t ≤ ``end_s``."""
        a = np.array(self.rows, float).reshape(-1, 7)
        a = a[(a[:, 0] >= skip_s) & (a[:, 0] <= end_s)]
        found: dict = {}
        tested = []
        if not len(a):
            return found, tested
        window = float(a[-1, 0] - a[0, 0])
        for j, (sensor, name, unit, si) in enumerate(BIAS_STATES):
            b, sigma = float(a[:, 1 + j].mean()), batch_means_sigma(a[:, 1 + j])
            if window < MIN_WINDOW_S:
                sigma = math.nan
            stat = (b / sigma) ** 2 if sigma > 0 else 0.0  # NaN σ (too short): 0
            entry = {"effect": name, "coefficient": b * si, "sigma": sigma * si,
                     "statistic": stat, "threshold": threshold, "channel": "estimator",
                     "unit": unit, "filter_sigma": float(a[:, 4 + j].mean()) * si,
                     "sigma_method": f"batch means ({BATCHES} batches)"}
            if window < MIN_WINDOW_S:
                entry["untested"] = (f"window {window:.1f} s shorter than {MIN_WINDOW_S:g} s: "
                                     "too few batches for a σ")
            tested.append(entry)
            if stat > threshold:
                found.setdefault(sensor, {"added": []})["added"].append(entry)
        return found, tested
