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
