"""``hfv run`` end to end: three real processes, faults injected by the ground station."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ground.analysis.logdata import read_run
from hfv.run import fly_one, report
from hfv.sim import simulate
from hil import wire
from hil.parameters import nominal
from hil.scenario import load_scenario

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
    # the log is summarised and plotted again later, without rerunning
    again = subprocess.run([sys.executable, "-m", "hfv.cli", "report", str(tlog), "--scenario",
                            str(path), "--json", "--out", str(tmp_path / "again")],
                           capture_output=True, text=True, timeout=300, check=True)
    assert json.loads(again.stdout)["after_fault"] == summary["after_fault"]
    assert (tmp_path / "again" / "tracking.png").exists()


# --------------------------------------------------------------------------- clean stop

LONG = """
name = "long"
seed = 4
duration_s = 60.0
"""


def _alive(pid: int) -> bool:
    """Whether ``pid`` is a live process. A zombie (ended, not yet reaped by its parent, which
    is not us) counts as gone."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return not Path("/proc").is_dir()
    return state not in ("Z", "X")


def _start_run(tmp_path: Path, text: str, *extra: str,
               new_session: bool = False) -> tuple[subprocess.Popen, Path]:
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "hfv.cli", "run", str(path), "--out",
                             str(out), *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=new_session)
    return proc, out


def _wait_mid_flight(proc: subprocess.Popen, out: Path, timeout_s: float = 60.0) -> dict:
    """The pids of the three children, once the flight is under way (the ground station's
    tlog is growing with the plant's truth stream)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        try:
            pids = json.loads((out / "pids.json").read_text())
        except (OSError, ValueError):
            pids = {}
        tlog = out / "dt-mpsp.tlog"
        if "onboard" in pids and tlog.exists() and tlog.stat().st_size > 50_000:
            return pids
        time.sleep(0.1)
    proc.kill()
    raise AssertionError(f"no flight under way after {timeout_s} s: {proc.communicate()}")


def _assert_all_gone(pids: dict, within_s: float = 0.0) -> None:
    children = {name: pids[name] for name in ("plant", "onboard", "ground")}
    deadline = time.monotonic() + within_s
    while True:
        left = {name: pid for name, pid in children.items() if _alive(pid)}
        if not left or time.monotonic() >= deadline:
            break
        time.sleep(0.1)
    for pid in left.values():  # do not leave them behind for the next test either
        os.kill(pid, signal.SIGKILL)
    assert not left, f"left behind: {left}"


@pytest.mark.loopback
@pytest.mark.parametrize("victim, message", [("onboard", "the flight computer died"),
                                             ("ground", "the ground station died"),
                                             ("plant", "the plant exited with -9")])
def test_a_process_dying_mid_flight_stops_the_others_and_fails(tmp_path, victim, message):
    proc, out = _start_run(tmp_path, LONG)
    try:
        pids = _wait_mid_flight(proc, out)
        os.kill(pids[victim], signal.SIGKILL)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 1
    assert message in stderr
    _assert_all_gone(pids)
    final = json.loads((out / "pids.json").read_text())["processes"]
    assert final[victim]["exit_code"] == -signal.SIGKILL
    assert all(p["exit_code"] is not None for p in final.values())


@pytest.mark.loopback
def test_sigint_mid_flight_stops_all_three_and_exits_130(tmp_path):
    proc, out = _start_run(tmp_path, LONG)
    try:
        pids = _wait_mid_flight(proc, out)
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130
    assert "interrupted by SIGINT" in stderr
    _assert_all_gone(pids)
    final = json.loads((out / "pids.json").read_text())["processes"]
    # SIGTERM was enough: each child stopped cleanly (exit 0), none was killed
    assert {name: p["exit_code"] for name, p in final.items()} == {
        "plant": 0, "onboard": 0, "ground": 0}
    # the plant stopped early and still wrote its summary
    assert json.loads((out / "dt-mpsp.plant.json").read_text())["sim_time_s"] < 60.0


@pytest.mark.loopback
def test_ctrl_c_on_the_terminal_records_every_child_as_stopped_cleanly(tmp_path):
    """Ctrl-C in a terminal sends SIGINT to the whole process group: each child stops on
    its own while hfv run sends SIGTERM to those still running. A child that had already
    left its loop (interpreter shutdown, when Python restores the default handlers) used to
    die of that SIGTERM and be recorded as -15 in pids.json."""
    proc, out = _start_run(tmp_path, LONG, new_session=True)
    try:
        pids = _wait_mid_flight(proc, out)
        os.killpg(proc.pid, signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, stderr
    _assert_all_gone(pids)
    final = json.loads((out / "pids.json").read_text())["processes"]
    assert {name: p["exit_code"] for name, p in final.items()} == {
        "plant": 0, "onboard": 0, "ground": 0}, stderr


@pytest.mark.loopback
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_children_stop_even_when_hfv_run_is_killed(tmp_path):
    proc, out = _start_run(tmp_path, LONG)
    try:
        pids = _wait_mid_flight(proc, out)
        proc.kill()
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    _assert_all_gone(pids, within_s=15.0)


# --------------------------------------------------------------------------- realtime


@pytest.mark.loopback
def test_realtime_keeps_pace_with_the_wall_clock_and_reports_its_lag(tmp_path):
    speed, duration = 2.0, 2.0
    # the scenario's 5 s cut to 2 s by --duration (the fault at 1.5 s still flown)
    proc, out = _start_run(tmp_path, SCENARIO.replace("time_s = 3.5", "time_s = 1.5"),
                           "--realtime", "--speed", str(speed), "--duration", str(duration))
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr
    assert "worst lag" in stdout
    plant = json.loads((out / "dt-mpsp.plant.json").read_text())
    realtime = json.loads((out / "summary.json").read_text())["realtime"]
    assert set(realtime) >= {"speed", "worst_lag_s", "missing_answers"}
    assert realtime["speed"] == speed
    assert realtime["worst_lag_s"] == plant["counters"]["worst_lag_s"] >= 0.0
    assert realtime["missing_answers"] == plant["counters"]["missing"]
    assert realtime["lag_ms"] == plant["lag_ms"]
    # the flight computer's side: its answer latency and its work per frame
    assert set(realtime["answer_latency_ms"]) == set(realtime["frame_work_ms"]) == {
        "p50", "p99", "max"}
    assert "answer wait" in stdout
    # paced by the wall clock: never ahead of it (how far behind depends on the machine): the
    # last frame, at duration − 4 ms, is sent no earlier than that over the speed
    assert plant["sim_time_s"] == pytest.approx(duration)
    assert plant["wall_time_s"] >= (duration - 0.004) / speed
    assert json.loads((out / "dt-mpsp.summary.json").read_text())["realtime"] == realtime
