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
    σ = mean of the filter's own 1σ of that state over the same samples,
    statistic = (b̂/σ)², reported when above the threshold (the analysis' F threshold, 25).

σ is the random-walk-inflated filter σ (0.096 ft/s² for the accelerometer, 2.8e-5 rad/s for
the gyro, measured), larger than the scatter of b̂, so the test is conservative: an
accelerometer bias is reported from 5σ = 0.48 ft/s² (0.15 m/s², 15 mg), a pitch-gyro bias
from 1.4e-4 rad/s (0.008 °/s). On flights without a configured bias the statistic was at
most 0.02 (accelerometer) and 0.05 (gyro). Units reported: m/s² and rad/s (SI, as the wire).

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
        for j, (sensor, name, unit, si) in enumerate(BIAS_STATES):
            b, sigma = float(a[:, 1 + j].mean()), float(a[:, 4 + j].mean())
            stat = (b / sigma) ** 2 if sigma > 0 else 0.0
            entry = {"effect": name, "coefficient": b * si, "sigma": sigma * si,
                     "statistic": stat, "threshold": threshold, "channel": "estimator",
                     "unit": unit}
            tested.append(entry)
            if stat > threshold:
                found.setdefault(sensor, {"added": []})["added"].append(entry)
        return found, tested
