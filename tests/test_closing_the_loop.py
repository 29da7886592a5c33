"""Closing the loop (issue 5): the model ``hfv analyze --write-model`` wrote, flown by
``hfv sim`` on the scenario that holds the effect, against the declared model. These are the
README's three closing-the-loop tables (dt-mpsp, seed 1), one flight per row. Measured with
the one-frame command latency of issue 11 (``python tools/readme_figures.py``):

* ``pitch_damping`` (C_M,q = −1000), ``onboard/models/pitch_damping.toml`` (+ q̂ in C_M; the
  analysis finds −996.5 ± 6.9, F 44 923, since issue 14; −979 ± 11 before). Measured:
  altitude RMS after the fault 2.35 m → 0.82 m; twin C_M error before the fault 10.5 % →
  0.69 %, 1.5 s after it 82.1 % → 11.3 %; false change alarms 2 (3.16 s, 13.28 s) → 0.
* ``hidden_effects`` (the shipped scenario: C_M,q = −20, C_L^α³ = 40, C_M,η1 = 0.05 and a
  30 ms delay, 30 s): ``hfv analyze`` finds only the delay (τ = 0.03029 ± 0.00019 s, F 4052,
  between frames since issue 14; 0.032 s, F 4948 on the 4 ms grid before), so its model is
  ``onboard/models/elevator_delay.toml`` (which still declares the grid's 0.032 s).
  Measured: altitude RMS before the fault 9.39 m → 1.32 m, after it 0.72 m → 0.54 m; twin
  C_D error before the fault 41.3 % → 0.5 %; the false alarm at 5.48 s gone.
* ``elevator_delay`` (30 ms), ``onboard/models/elevator_delay.toml`` (τ = 0.032 s; the
  analysis now finds 0.030365 ± 0.00035 s, F 2862, and nothing else). Measured:
  altitude RMS before the fault 6.34 m → 1.40 m, after it 18.0 m → 0.95 m (the declared
  model nearly loses the vehicle after the fault: speed RMS 124 m/s, one MPSP failure); the
  twin's envelope error before the fault, worst channel, 3.4 % → 0.50 %.
"""

from pathlib import Path

import pytest

from hfv.sim import simulate
from hil.scenario import load_scenario
from onboard.flight_computer import FlightComputerConfig, configure

pytestmark = pytest.mark.slow

MODELS = Path(__file__).resolve().parents[1] / "onboard" / "models"


def _declared_and_augmented(scenario_name, model_name=None):
    scenario = load_scenario(scenario_name)
    declared = simulate(scenario, "dt-mpsp")
    augmented = simulate(scenario, "dt-mpsp", configure(
        FlightComputerConfig(), twin_model=str(MODELS / f"{model_name or scenario_name}.toml")))
    return declared, augmented


def _false_alarms(result, fault_s=10.0):
    return [e for e in result["twin_changes"] if not fault_s <= e["t_detected_s"] < fault_s + 1]


def test_flying_the_found_pitch_damping_recovers_the_twin_and_the_tracking():
    declared, augmented = _declared_and_augmented("pitch_damping")
    h_after = [r["after_fault"]["altitude_error_rms_m"] for r in (declared, augmented)]
    assert h_after[1] < h_after[0] / 2.0  # measured 2.35 → 0.82 m
    cm_before = [r["twin_nrmse_before_fault"]["CM"] for r in (declared, augmented)]
    assert cm_before[0] > 0.08 and cm_before[1] < 0.02  # measured 10.5 % → 0.69 %
    cm_after = [r["twin_nrmse_after_fault"]["CM"] for r in (declared, augmented)]
    assert cm_after[1] < cm_after[0] / 3.0  # measured 82.1 % → 11.3 %
    assert len(_false_alarms(declared)) >= 1 and _false_alarms(augmented) == []
    for r in (declared, augmented):
        assert r["holds"] == 0 and r["mpsp_failures"] == 0


def test_flying_the_found_delay_recovers_the_tracking_and_the_twin():
    declared, augmented = _declared_and_augmented("elevator_delay")
    h_before = [r["before_fault"]["altitude_error_rms_m"] for r in (declared, augmented)]
    h_after = [r["after_fault"]["altitude_error_rms_m"] for r in (declared, augmented)]
    # measured 6.34 → 1.40 m before the fault (1.33 m on the paper's flight without a delay),
    # 18.0 → 0.95 m after it
    assert h_before[0] > 3.0 * h_before[1] and h_before[1] < 3.0
    assert h_after[1] < h_after[0] / 3.0
    # twin envelope error before the fault, worst channel: measured 3.4 % → 0.50 %
    worst = [max(r["twin_nrmse_before_fault"].values()) for r in (declared, augmented)]
    assert worst[0] > 0.025 and worst[1] < 0.01
    assert len(_false_alarms(declared)) >= 1 and _false_alarms(augmented) == []  # 13.26 s → none
    assert declared["holds"] == 0 and declared["mpsp_failures"] <= 2  # measured 1
    assert augmented["holds"] == 0 and augmented["mpsp_failures"] == 0


def test_the_shipped_hidden_effects_scenario_flies_better_with_the_found_delay():
    """The analysis of a hidden_effects flight writes the elevator_delay model (the other
    effects are too small to be found: tests/test_analyze*.py size them up)."""
    declared, augmented = _declared_and_augmented("hidden_effects", "elevator_delay")
    h_before = [r["before_fault"]["altitude_error_rms_m"] for r in (declared, augmented)]
    h_after = [r["after_fault"]["altitude_error_rms_m"] for r in (declared, augmented)]
    assert h_before[1] < h_before[0] / 3.0  # measured 9.39 → 1.32 m
    assert h_after[1] < h_after[0]  # measured 0.72 → 0.54 m
    cd_before = [r["twin_nrmse_before_fault"]["CD"] for r in (declared, augmented)]
    assert cd_before[0] > 0.10 and cd_before[1] < 0.02  # measured 41.3 % → 0.5 %
    assert len(_false_alarms(declared)) >= 1 and _false_alarms(augmented) == []
