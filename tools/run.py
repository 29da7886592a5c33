"""``hfv run [SCENARIO] [--controller NAME | --compare] [--out DIR]``: the experiment end to end.

For each controller it starts the plant, the flight computer and the ground station as three
operating-system processes on 127.0.0.1 (lockstep MAVLink 2 over UDP), lets the ground station
inject the scenario's faults over the signed command link (each sent ahead with its activation
time, so the log holds each command and its COMMAND_ACK and the flight does not depend on
datagram timing), flies the scenario to its end and stops all three (also on Ctrl-C or when
one dies). Everything it reports is computed from the ground station's tlog afterwards:
``summary.json`` (the keys of ``hfv sim``) and figures like the paper's Figs 4–10;
``--compare`` adds a table and one overlay figure.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

from hil.link import create_key_file
from hil.mission import Mission
from hil.scenario import ScenarioError, load_scenario
from onboard.controllers import CONTROLLER_NAMES
from tools.demo import free_udp_port
from tools.logdata import read_run, summarise
from tools.sim import first_damage


class RunError(RuntimeError):
    pass


def _terminate(procs) -> None:
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()
    for proc in procs:
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def fly_one(scenario_ref: str, controller: str, out: Path, excitation_deg: float | None = None,
            twin_model: str | None = None, timeout_s: float = 1800.0) -> Path:
    """Fly one controller as three processes; return the tlog path."""
    scenario = load_scenario(scenario_ref)
    key = out / "command.key"
    if not key.exists():
        create_key_file(key)
    mission_file = out / "mission.json"
    mission_file.write_text(json.dumps(Mission.of(scenario).to_dict()))
    hil, cmd, tel, gcmd = (free_udp_port() for _ in range(4))
    tlog = out / f"{controller}.tlog"
    py = sys.executable
    ground = [py, "-m", "ground", "listen", "--out", str(tlog), "--key-file", str(key),
              "--plant", f"127.0.0.1:{cmd}", "--cmd-bind", f"127.0.0.1:{gcmd}",
              "--telemetry-bind", f"127.0.0.1:{tel}", "--scenario", scenario_ref,
              "--idle-timeout", "3", "--summary", str(out / f"{controller}.ground.json"),
              "--quiet"]
    plant = [py, "-m", "hil", "--scenario", scenario_ref, "--quiet",
             "--hil-bind", f"127.0.0.1:{hil}", "--cmd-bind", f"127.0.0.1:{cmd}",
             "--ground", f"127.0.0.1:{gcmd}", "--enable-injection", "--key-file", str(key),
             "--no-scenario-faults", "--summary", str(out / f"{controller}.plant.json")]
    onboard = [py, "-m", "onboard", "--quiet", "--plant", f"127.0.0.1:{hil}",
               "--ground", f"127.0.0.1:{tel}", "--mission", str(mission_file),
               "--controller", controller, "--idle-timeout", "2"]
    damage = first_damage(scenario)
    if controller == "oracle-mpsp":
        # the evaluation bound is handed the true post-fault model, by us, explicitly
        from hil.parameters import nominal

        aero = nominal().aero if damage is None else nominal().aero.scaled(damage[1])
        oracle = out / "oracle.json"
        oracle.write_text(json.dumps({"fault_time_s": damage[0] if damage else None,
                                      "aero": aero.as_array().tolist()}))
        onboard += ["--oracle", str(oracle)]
    if controller == "loe-ftc" and damage is not None:
        onboard += ["--loe-fault-time", str(damage[0])]
    if excitation_deg is not None:
        onboard += ["--excitation-deg", str(excitation_deg)]
    if twin_model is not None:
        onboard += ["--twin-model", twin_model]
    procs = []
    started = time.monotonic()
    try:
        procs.append(subprocess.Popen(ground))
        procs.append(subprocess.Popen(plant))
        time.sleep(0.5)
        procs.append(subprocess.Popen(onboard))
        last_note = 0.0
        while procs[1].poll() is None:
            for name, proc in (("ground station", procs[0]), ("flight computer", procs[2])):
                if proc.poll() is not None:
                    raise RunError(f"the {name} died (exit {proc.returncode}) mid-flight")
            elapsed = time.monotonic() - started
            if elapsed > timeout_s:
                raise RunError(f"{controller}: no end after {timeout_s:g} s")
            if elapsed - last_note >= 5.0:
                last_note = elapsed
                print(f"  {controller}: flying ({elapsed:.0f} s of wall time)", flush=True)
            time.sleep(0.2)
        if procs[1].returncode != 0:
            raise RunError(f"the plant exited with {procs[1].returncode}")
        for proc in (procs[2], procs[0]):
            proc.wait(timeout=30)
    finally:
        _terminate(procs)
    return tlog


def report(scenario_ref: str, controller: str, out: Path) -> dict:
    from tools.plots import plot_run

    scenario = load_scenario(scenario_ref)
    damage = first_damage(scenario)
    run = read_run(out / f"{controller}.tlog")
    summary = summarise(run, Mission.of(scenario), damage[0] if damage else None)
    summary = {"scenario": scenario.name, "controller": controller, **summary}
    figures = out / controller
    plot_run(run, Mission.of(scenario), figures, title=f"{scenario.name}: {controller}",
             fault_time_s=damage[0] if damage else None)
    (out / f"{controller}.summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def comparison_table(summaries: dict[str, dict]) -> str:
    def cell(s, phase, key):
        value = (s.get(phase) or {}).get(key, math.nan)
        return f"{value:.2f}"

    lines = ["| controller | h RMS before (m) | h RMS after (m) | h max after (m) | "
             "V RMS before (m/s) | V RMS after (m/s) | V max after (m/s) | MPSP p99 (ms) |",
             "|---|---|---|---|---|---|---|---|"]
    for name, s in summaries.items():
        lines.append(f"| {name} | {cell(s, 'before_fault', 'altitude_error_rms_m')} | "
                     f"{cell(s, 'after_fault', 'altitude_error_rms_m')} | "
                     f"{cell(s, 'after_fault', 'altitude_error_max_m')} | "
                     f"{cell(s, 'before_fault', 'speed_error_rms_mps')} | "
                     f"{cell(s, 'after_fault', 'speed_error_rms_mps')} | "
                     f"{cell(s, 'after_fault', 'speed_error_max_mps')} | "
                     f"{s['mpsp_solve_ms']['p99']:.2f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="hfv run", description=__doc__.splitlines()[0])
    p.add_argument("scenario", nargs="?", default="paper")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--controller", default="dt-mpsp", choices=CONTROLLER_NAMES)
    group.add_argument("--compare", action="store_true", help="fly all four controllers")
    p.add_argument("--out", default=None, help="run folder (default: a new one under runs/)")
    p.add_argument("--excitation-deg", type=float, default=None)
    p.add_argument("--twin-model", default=None)
    args = p.parse_args(argv)
    try:
        load_scenario(args.scenario)
    except ScenarioError as exc:
        print(f"hfv run: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Path("runs") / datetime.now().strftime(
        "%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    controllers = CONTROLLER_NAMES if args.compare else (args.controller,)
    summaries = {}
    try:
        for name in controllers:
            print(f"hfv run: {name} on '{args.scenario}' (plant + onboard + ground on "
                  f"127.0.0.1) ...", flush=True)
            fly_one(args.scenario, name, out, args.excitation_deg, args.twin_model)
            summaries[name] = report(args.scenario, name, out)
    except KeyboardInterrupt:
        print("hfv run: interrupted; processes stopped", file=sys.stderr)
        return 130
    except RunError as exc:
        print(f"hfv run: {exc}", file=sys.stderr)
        return 1
    table = comparison_table(summaries)
    (out / "summary.json").write_text(json.dumps(
        summaries if args.compare else summaries[controllers[0]], indent=2))
    if args.compare:
        from tools.plots import plot_compare

        scenario = load_scenario(args.scenario)
        damage = first_damage(scenario)
        runs = {n: read_run(out / f"{n}.tlog") for n in controllers}
        plot_compare(runs, Mission.of(scenario), out, fault_time_s=damage[0] if damage else None)
        (out / "compare.md").write_text(table + "\n")
    print("\n" + table)
    print(f"\nrun folder: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
