"""``hfv run`` end to end: three real processes, faults injected by the ground station."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hil import wire
from hil.parameters import nominal
from hil.scenario import load_scenario
from tools.logdata import read_run
from tools.run import fly_one, report
from tools.sim import simulate

pytestmark = [pytest.mark.loopback, pytest.mark.slow]

SCENARIO = """
name = "short"
seed = 3
duration_s = 5.0
[[faults]]
time_s = 3.5
unit = "airframe"
type = "damage"
severity = 0.6
"""


def test_three_processes_fly_the_sim_trajectory_and_log_the_injected_fault(tmp_path):
    path = tmp_path / "short.toml"
    path.write_text(SCENARIO)
    tlog = fly_one(str(path), "dt-mpsp", tmp_path)
    summary = report(str(path), "dt-mpsp", tmp_path)
    plant = json.loads((tmp_path / "dt-mpsp.plant.json").read_text())
    # the ground injected the damage over the signed link: ACCEPTED, applied at 3.5 s exactly
    assert [f["t_s"] for f in plant["faults_applied"]] == [3.5]
    assert plant["counters"]["commands_accepted"] == 1
    assert summary["fault_acks"] == [{"command": 420, "result": wire.MAV_RESULT_ACCEPTED}]
    # the same flight as hfv sim, where the plant applies the fault itself
    in_process = simulate(load_scenario(path), "dt-mpsp")
    assert plant["final_state"] == in_process["final_state"]
    # the truth and the twin in the log see the damage
    run = read_run(tlog)
    after = run.truth_t >= 3.5
    np.testing.assert_allclose(run.truth_aero[after][0], 0.6 * nominal().aero.as_array(),
                               rtol=1e-6)
    late = run.onboard_t > 4.9
    assert run.onboard_twin[late][-1][0] < 0.8 * nominal().aero.CL_alpha
    # pymavlink's own tool reads the log
    dump = subprocess.run([sys.executable, str(Path(sys.executable).parent / "mavlogdump.py"),
                           "--types", "COMMAND_ACK", str(tlog)],
                          capture_output=True, text=True, timeout=120)
    assert dump.returncode == 0 and "COMMAND_ACK" in dump.stdout
    for name in ("tracking.png", "twin_coefficients.png", "inputs.png", "states.png"):
        assert (tmp_path / "dt-mpsp" / name).stat().st_size > 10_000
