"""``hfv demo``: the plant flown by a minimal LQR flight computer, two processes.

Starts the plant (``python -m hil``) and the minimal flight computer
(``python -m hfv.responder``) as two operating-system processes on 127.0.0.1, lockstep
MAVLink 2 over UDP, flies the scenario to its end, and prints the plant's summary.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def free_udp_port() -> int:
    """A UDP port that is free now on 127.0.0.1 (the OS's choice)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def fly(scenario: str, out_dir: Path, timeout_s: float = 600.0, extra_plant_args=()) -> dict:
    """Run plant + responder processes; return the plant's summary dict."""
    hil_port, cmd_port = free_udp_port(), free_udp_port()
    summary_path = out_dir / "plant_summary.json"
    from hfv.run import child_command, child_environment  # here: hfv.run imports us

    plant_cmd = [*child_command("hil"), "--scenario", scenario,
                 "--hil-bind", f"127.0.0.1:{hil_port}", "--cmd-bind", f"127.0.0.1:{cmd_port}",
                 "--summary", str(summary_path), *extra_plant_args]
    responder_cmd = [*child_command("hfv.responder"), "--scenario", scenario,
                     "--plant", f"127.0.0.1:{hil_port}", "--idle-timeout", "3"]
    plant = subprocess.Popen(plant_cmd, env=child_environment())
    responder = None
    try:
        time.sleep(0.3)  # let the plant bind before the responder's first heartbeat
        responder = subprocess.Popen(responder_cmd, env=child_environment())
        plant.wait(timeout=timeout_s)
        responder.wait(timeout=30)
    finally:
        for proc in (responder, plant):
            if proc is not None and proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    proc.kill()
    if plant.returncode != 0:
        raise RuntimeError(f"plant exited with {plant.returncode}")
    return json.loads(summary_path.read_text())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="hfv demo", description="The plant flown by a minimal LQR flight computer (two "
        "processes over UDP, lockstep); prints the plant's summary.")
    parser.add_argument("--scenario", default="paper", help="scenario name or TOML path")
    args = parser.parse_args(argv)
    print(f"hfv demo: plant + minimal LQR flight computer, scenario '{args.scenario}', "
          "lockstep MAVLink 2 over 127.0.0.1 ...", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        summary = fly(args.scenario, Path(tmp), extra_plant_args=["--quiet"])
    c = summary["counters"]
    print(f"\nflew {summary['sim_time_s']:.1f} s of simulation in {summary['wall_time_s']:.1f} s "
          f"(real-time factor {summary['real_time_factor']:.1f}), {summary['frames']} frames")
    print(f"lockstep: {c['answers']} answers, {c['missing']} missing, {c['late']} late, "
          f"{c['rejected']} rejected, {c['freewheel_frames']} freewheel frames")
    for f in summary["faults_applied"]:
        print(f"fault applied at t = {f['t_s']:.3f} s: {f['unit']} {f['type']} {f['severity']:g}")
    print("\ntracking error of the minimal flight computer (not the paper's method):")
    print(f"{'phase':<14}{'h RMS m':>10}{'h max m':>10}{'V RMS m/s':>11}{'V max m/s':>11}")
    for phase, t in summary["tracking"].items():
        print(f"{phase:<14}{t['altitude_error_rms_m']:>10.2f}{t['altitude_error_max_m']:>10.2f}"
              f"{t['speed_error_rms_mps']:>11.2f}{t['speed_error_max_mps']:>11.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
