"""Closing the loop (issue 5): the model ``hfv analyze --write-model`` wrote, flown by
``hfv sim`` on the scenario that holds the effect, against the declared model. These are the
README's three closing-the-loop tables (dt-mpsp, seed 1), one flight per row.

* ``pitch_damping`` (C_M,q = −1000), ``docs/models/pitch_damping.toml`` (+ q̂ in C_M). Measured:
  altitude RMS after the fault 2.10 m → 0.82 m; twin C_M error before the fault 12.9 % →
  0.42 %, 1.5 s after it 83.5 % → 11.5 %; false change alarms 2 (3.26 s, 13.26 s) → 0.
* ``hidden_effects`` (the shipped scenario: C_M,q = −20, C_L^α³ = 40, C_M,η1 = 0.05 and a
  30 ms delay, 30 s): ``hfv analyze`` finds only the delay (τ = 0.032 s, F 4239), so its
  model is ``docs/models/elevator_delay.toml``. Measured: altitude RMS before the fault
  8.97 m → 1.39 m, after it 0.69 m → 0.51 m; twin C_D error before the fault 31.2 % → 0.3 %;
  the false alarm at 5.46 s gone.
* ``elevator_delay`` (30 ms), ``docs/models/elevator_delay.toml`` (τ = 0.032 s). Measured:
  altitude RMS before the fault 39.4 m → 1.44 m, after it 5.47 m → 0.90 m; the twin's envelope
  error before the fault C_L/C_D/C_M 1.1/16.7/12.8 % → 0.34/0.22/0.76 %.
"""

from pathlib import Path

import pytest

from hil.scenario import load_scenario
from onboard.flight_computer import FlightComputerConfig, configure
from tools.sim import simulate

pytestmark = pytest.mark.slow

MODELS = Path(__file__).resolve().parents[1] / "docs" / "models"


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
    assert h_after[1] < h_after[0] / 2.0  # measured 2.10 → 0.82 m
    cm_before = [r["twin_nrmse_before_fault"]["CM"] for r in (declared, augmented)]
    assert cm_before[0] > 0.08 and cm_before[1] < 0.02  # measured 12.9 % → 0.42 %
    cm_after = [r["twin_nrmse_after_fault"]["CM"] for r in (declared, augmented)]
    assert cm_after[1] < cm_after[0] / 3.0  # measured 83.5 % → 11.5 %
    assert len(_false_alarms(declared)) >= 1 and _false_alarms(augmented) == []
    for r in (declared, augmented):
        assert r["holds"] == 0 and r["mpsp_failures"] == 0


def test_flying_the_found_delay_recovers_the_tracking_and_the_twin():
    declared, augmented = _declared_and_augmented("elevator_delay")
    h_before = [r["before_fault"]["altitude_error_rms_m"] for r in (declared, augmented)]
    h_after = [r["after_fault"]["altitude_error_rms_m"] for r in (declared, augmented)]
    # measured 39.4 → 1.44 m before the fault (1.41 m on the paper's flight without a delay),
    # 5.47 → 0.90 m after it
    assert h_before[0] > 20.0 and h_before[1] < 3.0
    assert h_after[1] < h_after[0] / 3.0
    # twin envelope error before the fault, worst channel: measured 16.7 % → 0.76 %
    worst = [max(r["twin_nrmse_before_fault"].values()) for r in (declared, augmented)]
    assert worst[0] > 0.10 and worst[1] < 0.02
    assert len(_false_alarms(declared)) >= 1 and _false_alarms(augmented) == []  # 3.18 s → none
    for r in (declared, augmented):
        assert r["holds"] == 0 and r["mpsp_failures"] == 0


def test_the_shipped_hidden_effects_scenario_flies_better_with_the_found_delay():
    """The analysis of a hidden_effects flight writes the elevator_delay model (the other
    effects are too small to be found: tests/test_analyze*.py size them up)."""
    declared, augmented = _declared_and_augmented("hidden_effects", "elevator_delay")
    h_before = [r["before_fault"]["altitude_error_rms_m"] for r in (declared, augmented)]
    h_after = [r["after_fault"]["altitude_error_rms_m"] for r in (declared, augmented)]
    assert h_before[1] < h_before[0] / 3.0  # measured 8.97 → 1.39 m
    assert h_after[1] < h_after[0]  # measured 0.69 → 0.51 m
    cd_before = [r["twin_nrmse_before_fault"]["CD"] for r in (declared, augmented)]
    assert cd_before[0] > 0.10 and cd_before[1] < 0.02  # measured 31.2 % → 0.3 %
    assert len(_false_alarms(declared)) >= 1 and _false_alarms(augmented) == []
