"""The four controllers in the fast simulation of the paper's experiment (issue 3 targets).

One 30 s flight per controller (sensor noise on, Table 1 damage at 10 s), computed once.
Figures measured (seed 1, with the twin's centred Q̇ of onboard.reconstruction, the
estimator's pitch re-acquisition and the twin's memory λ = 0.7): dt-mpsp after-fault altitude
RMS 0.51 m, oracle 0.47 m, nominal 5.50 m, LOE-FTC 13.4 m; twin NRMSE before the fault
0.23 % / 0.62 % / 0.98 %, 1.5 s after it 0.78 % / 1.98 % / 1.28 % (C_L / C_D / C_M; with the
Kalman filter's causal Q̇ C_M was 7.7 %); estimator α error 6× below the raw sensors'.
"""

import json
import subprocess
import sys

import pytest

from hfv.sim import simulate
from hil.scenario import load_scenario
from onboard.controllers import CONTROLLER_NAMES

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def flights():
    scenario = load_scenario("paper")
    return {name: simulate(scenario, name) for name in CONTROLLER_NAMES}


def _h_after(summary):
    return summary["after_fault"]["altitude_error_rms_m"]


def test_dt_mpsp_is_within_20_percent_of_the_oracle_and_beats_the_others(flights):
    dt, oracle = _h_after(flights["dt-mpsp"]), _h_after(flights["oracle-mpsp"])
    assert dt <= 1.2 * oracle
    assert dt < 0.5 * _h_after(flights["nominal-mpsp"])
    assert dt < 0.5 * _h_after(flights["loe-ftc"])


def test_twin_accuracy_before_the_fault_meets_the_target(flights):
    nrmse = flights["dt-mpsp"]["twin_nrmse_before_fault"]
    assert nrmse["CL"] < 0.02 and nrmse["CD"] < 0.02 and nrmse["CM"] < 0.02


def test_twin_accuracy_after_the_fault_meets_the_target(flights):
    nrmse = flights["dt-mpsp"]["twin_nrmse_after_fault"]
    assert nrmse["CL"] < 0.03 and nrmse["CD"] < 0.03 and nrmse["CM"] < 0.03


def test_twin_detects_the_fault_and_nothing_else(flights):
    changes = flights["dt-mpsp"]["twin_changes"]
    assert len(changes) == 1 and 10.0 <= changes[0]["t_detected_s"] < 10.3


def test_estimator_alpha_is_three_times_better_than_the_raw_sensors(flights):
    for summary in flights.values():
        assert summary["estimator_alpha_error_rms_deg"] * 3 < summary["raw_alpha_error_rms_deg"]


def test_every_controller_flies_without_holds_or_failures(flights):
    for name, summary in flights.items():
        assert summary["holds"] == 0, name
        assert summary["mpsp_failures"] == 0, name
        assert summary["before_fault"]["altitude_error_rms_m"] < 2.0, name


def test_hfv_sim_cli_prints_the_summary_keys():
    out = subprocess.run([sys.executable, "-m", "hfv.cli", "sim", "--duration", "0.5",
                          "--json"], capture_output=True, text=True, timeout=300, check=True)
    summary = json.loads(out.stdout)
    for key in ("before_fault", "after_fault", "twin_nrmse_after_fault", "mpsp_solve_ms",
                "estimator_alpha_error_rms_deg", "raw_alpha_error_rms_deg", "wall_time_s",
                "cpu_time_s"):
        assert key in summary
    assert summary["cpu_time_s"] >= 0.0  # the loop's CPU time (tools/bench_sim.py)
    bad = subprocess.run([sys.executable, "-m", "hfv.cli", "sim", "--controller", "pid"],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "dt-mpsp" in bad.stderr


def test_an_augmented_twin_model_flies_and_is_evaluated(tmp_path):
    """hfv sim --twin-model with an extra C_M term (q̂): the twin identifies it and the
    envelope comparison holds q̂ at 0 (steady flight) instead of failing."""
    import dataclasses
    import math

    from onboard.flight_computer import FlightComputerConfig, configure

    model = tmp_path / "augmented.toml"
    model.write_text('CL = ["alpha", "de", "one"]\n'
                     'CD = ["alpha2", "alpha", "de2", "de", "one"]\n'
                     'CM = ["alpha2", "alpha", "de", "one", "qhat"]\n')
    scenario = dataclasses.replace(load_scenario("paper"), duration_s=11.6)
    result = simulate(scenario, "dt-mpsp", configure(FlightComputerConfig(), twin_model=model))
    for phase in ("twin_nrmse_before_fault", "twin_nrmse_after_fault"):
        assert all(math.isfinite(v) for v in result[phase].values())
    assert result["twin_nrmse_before_fault"]["CL"] < 0.02


def test_hidden_effects_scenario_is_flown_not_lost():
    """The shipped ``hidden_effects`` scenario (the paper's flight on a plant with effects the
    published model lacks; dt-mpsp). Before the estimator's pitch re-acquisition, a gate
    lock-out of the pitch filter at 0.2 s lost the vehicle: measured α error 375° RMS,
    altitude error 18 km RMS after the fault. Measured with it: α error 0.0011° RMS, altitude
    RMS after the fault 0.69 m; the twin alarms at 5.46 s (a false alarm: the hidden effects
    are a model error from the start) and at 10.32 s for the damage."""
    summary = simulate(load_scenario("hidden_effects"), "dt-mpsp")
    assert summary["estimator_alpha_error_rms_deg"] < 0.01
    assert summary["after_fault"]["altitude_error_rms_m"] < 2.0
    assert len(summary["twin_changes"]) >= 1



def test_the_loop_runs_with_the_setup_objects_frozen_and_unfreezes_after():
    """The cyclic collector skips the set-up's objects during the loop (hfv.sim
    setup_objects_frozen: a full collection over them cost 60-150 ms a flight) and every
    object is back in its reach after the flight; a caller's own freeze is left alone."""
    import dataclasses
    import gc

    from hil.sim_wire import SimWire

    class Recording(SimWire):
        def __init__(self):
            super().__init__()
            self.freeze_counts = set()

        def sensor_frame_of_readings(self, readings):
            self.freeze_counts.add(gc.get_freeze_count())
            return super().sensor_frame_of_readings(readings)

    scenario = dataclasses.replace(load_scenario("paper"), duration_s=0.1, faults=())
    assert gc.get_freeze_count() == 0
    link = Recording()
    simulate(scenario, "nominal-mpsp", link=link)
    assert min(link.freeze_counts) > 10_000  # the set-up (modules, plant, computer) frozen
    assert gc.get_freeze_count() == 0
    gc.freeze()  # someone else's freeze: not undone by the flight
    try:
        frozen = gc.get_freeze_count()
        simulate(scenario, "nominal-mpsp", link=Recording())
        assert gc.get_freeze_count() > frozen // 2  # (not unfrozen; a few freed)
    finally:
        gc.unfreeze()


def test_bench_sim_takes_one_reference_either_a_revision_or_a_checkout(capsys):
    """tools/bench_sim.py --ref-tree PATH (an existing checkout, its numba cache compiled
    once) or --ref REV (a temporary worktree), not both: refused before any flight."""
    import pytest

    from tools import bench_sim

    with pytest.raises(SystemExit) as exit_info:
        bench_sim.main(["--ref", "HEAD", "--ref-tree", "/nonexistent"])
    assert exit_info.value.code == 2
    assert "--ref and --ref-tree: one of them" in capsys.readouterr().err
