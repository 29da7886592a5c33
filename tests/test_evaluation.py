"""Evaluation helpers against closed forms."""

import numpy as np
import pytest

from hil.evaluation import TrackingStatistics, coefficient_nrmse, percentiles_ms
from hil.parameters import nominal
from hil.scenario import load_scenario, reference_commands
from hil.state import S


def test_nrmse_of_a_scaled_coefficient_set_is_the_scale_error():
    """Every coefficient × k predicts k·C exactly, so NRMSE = |1 − k| on every channel."""
    truth = nominal().aero
    for k in (0.6, 1.1):
        for value in coefficient_nrmse(truth.scaled(k), truth).values():
            assert value == pytest.approx(abs(1 - k), rel=1e-12)
    assert coefficient_nrmse(truth, truth) == {"CL": 0.0, "CD": 0.0, "CM": 0.0}


def test_tracking_statistics_split_at_the_fault_and_convert_to_si():
    scenario = load_scenario("paper")
    stats = TrackingStatistics(scenario)
    for t_us in (0, 5_000_000, 10_000_000, 20_000_000):
        ref = reference_commands(scenario, t_us * 1e-6)
        x = np.zeros(9)
        x[S.H], x[S.V] = ref.altitude_ft + 10.0, ref.speed_fps - 2.0  # 10 ft high, 2 ft/s slow
        stats.add_state(t_us, x)
    summary = stats.summary()
    assert summary["before_fault"]["samples"] == 2 and summary["after_fault"]["samples"] == 2
    assert summary["after_fault"]["altitude_error_rms_m"] == pytest.approx(3.048)
    assert summary["before_fault"]["speed_error_max_mps"] == pytest.approx(0.6096)


def test_percentiles_in_ms():
    p = percentiles_ms(np.arange(1, 101) * 1e-3)
    assert p["p50"] == pytest.approx(50.5) and p["max"] == pytest.approx(100.0)


def test_tracking_summary_equals_the_per_sample_reference():
    """Evaluating the references over all samples at once gives the figures of one
    reference_commands call per sample, exactly."""
    import math

    from hil.units import M_PER_FT

    scenario = load_scenario("paper")
    stats = TrackingStatistics(scenario)
    rng = np.random.default_rng(4)
    per_sample = {"before_fault": [], "after_fault": []}
    for t_us in range(0, 30_000_000, 4000 * 5):
        x = np.zeros(9)
        x[S.H], x[S.V] = 85_000.0 + rng.normal(0, 500.0), 7702.08 + rng.normal(0, 50.0)
        stats.add_state(t_us, x)
        ref = reference_commands(scenario, t_us * 1e-6)
        phase = "after_fault" if t_us >= stats.fault_us else "before_fault"
        per_sample[phase].append((x[S.H] - ref.altitude_ft, x[S.V] - ref.speed_fps))
    summary = stats.summary()
    for phase, errors in per_sample.items():
        e = np.asarray(errors)
        rms = np.sqrt(np.mean(e**2, axis=0))
        assert summary[phase]["altitude_error_rms_m"] == float(rms[0] * M_PER_FT)
        assert summary[phase]["speed_error_max_mps"] == float(
            np.max(np.abs(e), axis=0)[1] * M_PER_FT)
        assert summary[phase]["samples"] == len(errors)
    assert not math.isnan(summary["after_fault"]["altitude_error_rms_m"])
