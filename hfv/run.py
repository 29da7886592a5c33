"""``hfv run [SCENARIO] [--controller NAME | --compare] [--out DIR] [--realtime [--speed X]]``:
the experiment end to end.

For each controller it starts the plant, the flight computer and the ground station as three
operating-system processes on 127.0.0.1 (lockstep MAVLink 2 over UDP), lets the ground station
inject the scenario's faults over the signed command link (each sent ahead with its activation
time, so the log holds each command and its COMMAND_ACK and the flight does not depend on
datagram timing), flies the scenario to its end and stops all three (also on Ctrl-C or when one
dies; the children's pids are in ``pids.json`` of the run folder, and on Linux a child also
gets SIGTERM if ``hfv run`` itself is killed). Exit 0; 1 when a process failed; 2 for a bad
scenario; 3 when the plant declared the vehicle lost (the flight is still reported, with
``lost`` saying why, as ``hfv sim``'s); 128 + N on signal N (130 on Ctrl-C). In lockstep (the
default) the flight is the same as ``hfv sim``'s; ``--realtime --speed X`` has the plant pace
it by the wall clock, and the worst lag behind it and the missing answers are printed and put
in ``summary.json`` (``realtime``). Everything it reports is computed from the ground station's
tlog afterwards: ``summary.json`` (the keys of ``hfv sim``) and figures like the paper's Figs
4–10; ``--compare`` adds a table and one overlay figure.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from datetime import datetime
from pathlib import Path

from ground.analysis.logdata import read_run
from ground.analysis.report import report_log
from ground.schedule import injections_from_scenario
from hfv.demo import free_udp_port
from hil.arguments import ArgumentError, check_new_folder, finite_number, positive_integer
from hil.link import create_key_file
from hil.mission import Mission
from hil.pacing import RT_PRIORITY_MAX
from hil.plant_process import EXIT_FLIGHT_ABORTED as EXIT_VEHICLE_LOST
from hil.progress import SimTimeBar
from hil.scenario import MAX_DURATION_S, ScenarioError, first_damage, load_scenario
from onboard.controllers import CONTROLLER_NAMES
from onboard.process import gcs_address


class RunError(RuntimeError):
    pass


class VehicleLost(RunError):
    """The plant declared the vehicle lost and ended the flight (exit 3, docs/protocol.md
    §6); the three processes stopped cleanly and the tlog holds the flight to that point."""

    def __init__(self, controller: str, reason: str, sim_time_s: float | None):
        super().__init__(f"{controller}: vehicle lost at t={sim_time_s:.3f}s: {reason}"
                         if sim_time_s is not None else f"{controller}: vehicle lost: {reason}")
        self.reason = reason
        self.sim_time_s = sim_time_s


class Interrupted(Exception):
    """``hfv run`` got SIGINT or SIGTERM while flying; the three processes were stopped."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


#: Wall-clock seconds a process gets to stop on SIGTERM before it is killed.
STOP_GRACE_S = 5.0
#: Wall-clock seconds the flight computer and the ground station get to stop on their own
#: once the plant has finished (at once on its end notice; else on their idle timeouts, 2 s
#: and 3 s, exit 3: docs/protocol.md §6).
END_GRACE_S = 30.0
#: Realtime: how much nicer (``os.nice``) the ground station runs than the plant and the
#: flight computer, the two on the 4 ms answer path. 0: the same. A niceness of 10 was tried
#: (tools/bench_run.py --ground-niceness N measures it): under a load of 6 on two cores the
#: ground station then got so little CPU that it did not stop within 30 s of the flight's end,
#: and it must keep up with 1000 packets a second or its socket buffer overflows.
REALTIME_GROUND_NICENESS = 0
#: The children, under their names in ``pids.json`` and their names in messages.
LABELS = {"ground": "ground station", "plant": "plant", "onboard": "flight computer"}


def _die_with_parent(niceness: int = 0):
    """A ``preexec_fn`` that makes the child receive SIGTERM when ``hfv run`` dies, even by
    SIGKILL (Linux ``PR_SET_PDEATHSIG``); None elsewhere. Every child stops cleanly on
    SIGTERM, so not even a killed ``hfv run`` leaves a process behind. ``niceness`` > 0
    lowers the child's scheduling priority by that much (``os.nice``; lowering needs no
    privilege)."""
    if not sys.platform.startswith("linux"):
        return (lambda: os.nice(niceness)) if niceness > 0 else None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return (lambda: os.nice(niceness)) if niceness > 0 else None
    parent = os.getpid()
    pr_set_pdeathsig = 1

    def set_pdeathsig() -> None:
        prctl(pr_set_pdeathsig, int(signal.SIGTERM), 0, 0, 0)
        if niceness > 0:
            os.nice(niceness)
        if os.getppid() != parent:  # the parent died before prctl: act as it would have
            os.kill(os.getpid(), signal.SIGTERM)

    return set_pdeathsig


def child_command(module: str) -> list[str]:
    """The command line that runs ``python -m module`` as a child of the launcher.

    ``-P`` (Python 3.11) keeps the current directory (and a script's folder) off the child's
    ``sys.path``: a user's own ``ground/`` or ``hil/`` folder where ``hfv run`` is started
    cannot be run instead of the installed packages. ``PYTHONPATH`` is not affected by ``-P``
    and still comes first, so a development tree given there is what the children run."""
    return [sys.executable, "-P", "-m", module]


def child_environment() -> dict[str, str]:
    """The launcher's environment for its children. When the launcher itself found ``hil``
    only through the implicit first entry of its ``sys.path`` (``python -m hfv.cli`` in a
    source tree, not installed, no ``PYTHONPATH``), that folder, which ``-P`` takes away from
    the children, is appended to their ``PYTHONPATH``: they run the code the launcher runs."""
    import hil

    env = dict(os.environ)
    root = Path(hil.__file__).resolve().parent.parent
    first = Path(sys.path[0] or os.getcwd()).resolve() if sys.path else None
    given = [Path(p).resolve() for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    if first == root and root not in given:
        env["PYTHONPATH"] = os.pathsep.join([*(str(p) for p in given), str(root)])
    return env


def _plant_failure(summary_path: Path) -> str:
    """``": REASON"`` of a plant that ended its flight early (its summary's ``failure``:
    the watchdog, a vehicle lost), or ``""``."""
    try:
        failure = json.loads(summary_path.read_text()).get("failure")
    except (OSError, ValueError, AttributeError):
        return ""
    return f": {failure}" if failure else ""


class Child:
    """One child process. It is reaped with ``os.wait4``, which also gives its resource usage
    (CPU user and system time of all its threads, peak RSS) at exit."""

    def __init__(self, name: str, argv: list[str], niceness: int = 0):
        self.name, self.label = name, LABELS.get(name, name)
        self.started = time.monotonic()
        self.proc = subprocess.Popen(argv, preexec_fn=_die_with_parent(niceness),
                                     env=child_environment())
        self.pid = self.proc.pid
        self.ended: float | None = None
        self.rusage = None

    @property
    def returncode(self) -> int | None:
        return self.proc.returncode

    def poll(self, block: bool = False) -> int | None:
        """The exit code (``-N`` for signal N) once the child has ended and is reaped."""
        if self.proc.returncode is None:
            try:
                pid, status, usage = os.wait4(self.pid, 0 if block else os.WNOHANG)
            except ChildProcessError:  # reaped elsewhere; no usage then
                self.proc.poll()
                if self.proc.returncode is not None and self.ended is None:
                    self.ended = time.monotonic()
                return self.proc.returncode
            if pid:
                self.ended = time.monotonic()
                self.rusage = usage
                self.proc.returncode = os.waitstatus_to_exitcode(status)
        return self.proc.returncode

    def wait(self, timeout_s: float, check=None) -> int | None:
        """Poll until the child ends or ``timeout_s`` passes (None then); ``check()`` is
        called each turn (it may raise)."""
        deadline = time.monotonic() + timeout_s
        while self.poll() is None:
            if check is not None:
                check()
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.02)
        return self.returncode

    def stats(self, t0: float) -> dict:
        out = {"pid": self.pid, "exit_code": self.returncode,
               "started_s": self.started - t0,
               "ended_s": None if self.ended is None else self.ended - t0}
        if self.rusage is not None:
            out.update(cpu_user_s=self.rusage.ru_utime, cpu_sys_s=self.rusage.ru_stime,
                       cpu_s=self.rusage.ru_utime + self.rusage.ru_stime,
                       max_rss_mb=self.rusage.ru_maxrss / 1024.0)
        return out


def _terminate(children, grace_s: float = STOP_GRACE_S) -> list[str]:
    """SIGTERM to every child still running, SIGKILL to those still running ``grace_s``
    later; all are reaped. Returns the names of those that had to be killed."""
    running = [c for c in children if c.poll() is None]
    for child in running:
        with contextlib.suppress(ProcessLookupError):
            child.proc.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    killed = []
    for child in running:
        if child.wait(max(0.0, deadline - time.monotonic())) is None:
            with contextlib.suppress(ProcessLookupError):
                child.proc.kill()
            child.poll(block=True)
            killed.append(child.label)
    return killed


@contextlib.contextmanager
def _signals_caught():
    """While flying, SIGINT and SIGTERM only set a flag (a list of signal numbers), checked
    by the loop: an interrupt cannot fall between starting a process and recording it, nor
    into the cleanup."""
    caught: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield caught
        return

    def handler(signum, _frame):
        caught.append(signum)

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield caught
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def _write_json(path: Path, data) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)  # readers never see half a file


def _plant_lost(summary_path: Path) -> tuple[str, float | None] | None:
    """(reason, sim time s) of a vehicle the plant declared lost (its summary's ``lost``), or
    None (another failure, or no summary)."""
    try:
        plant = json.loads(summary_path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(plant, dict) or not plant.get("lost"):
        return None
    return str(plant["lost"]), plant.get("sim_time_s")


def _sim_time(progress: Path) -> float:
    """The simulation time in the ground station's progress file (0 until it has one)."""
    try:
        return float(json.loads(progress.read_text()).get("sim_time_s") or 0.0)
    except (OSError, ValueError, TypeError):
        return 0.0


def fly_one(scenario_ref: str, controller: str, out: Path, excitation_deg: float | None = None,
            twin_model: str | None = None, timeout_s: float = 1800.0, *,
            realtime: bool = False, speed: float = 1.0, duration_s: float | None = None,
            processes: dict | None = None, monitor=None, poll_s: float = 0.2,
            quiet: bool = False, ground_niceness: int | None = None,
            gcs: tuple = (), gcs_all: bool = False, rt_priority: int = 0) -> Path:
    """Fly one controller as three processes; return the tlog path.

    The child pids are in ``out/pids.json`` from the moment each starts (with, at the end,
    each one's exit code and CPU time). Whatever happens (normal end, a process dying, the
    timeout, SIGINT/SIGTERM: :class:`Interrupted`), all three are stopped and reaped before
    this returns or raises. ``realtime``/``speed`` run the plant paced by the wall clock;
    ``duration_s`` overrides the scenario's duration (the mission handed to the flight
    computer too).
    ``processes``, when given, is filled with each child's pid, exit code, start and end
    (``time.monotonic()``; in ``pids.json``: s after launch) and CPU times (``os.wait4``);
    ``monitor(pids)``, when given, is called every turn of the watch loop (every ``poll_s``
    s) with ``{name: pid}`` of the running children. ``ground_niceness``: how much lower the
    ground station's scheduling priority is (default :data:`REALTIME_GROUND_NICENESS` in
    realtime, 0 in lockstep). ``gcs``: (host, port) of ground stations the flight computer
    also serves (``hfv onboard --gcs``; ``gcs_all``: the 250 Hz stream too). ``rt_priority``:
    the plant and the flight computer under SCHED_FIFO at that priority (``--rt-priority``)."""
    if not (math.isfinite(speed) and speed > 0):
        raise RunError(f"--speed must be a positive number, got {speed}")
    scenario = load_scenario(scenario_ref)
    if duration_s is not None:
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise RunError(f"--duration must be a positive number, got {duration_s}")
        scenario = dataclasses.replace(scenario, duration_s=float(duration_s))
    key = out / "command.key"
    if not key.exists():
        create_key_file(key)
    mission_file = out / "mission.json"
    mission_file.write_text(json.dumps(Mission.of(scenario).to_dict()))
    hil, cmd, tel, gcmd = (free_udp_port() for _ in range(4))
    tlog = out / f"{controller}.tlog"
    ground = [*child_command("ground"), "listen", "--out", str(tlog), "--key-file", str(key),
              "--plant", f"127.0.0.1:{cmd}", "--cmd-bind", f"127.0.0.1:{gcmd}",
              "--telemetry-bind", f"127.0.0.1:{tel}", "--scenario", scenario_ref,
              "--idle-timeout", "3", "--summary", str(out / f"{controller}.ground.json"),
              "--release-at-start", "--progress", str(out / f"{controller}.progress.json"),
              "--quiet"]
    plant = [*child_command("hil"), "--scenario", scenario_ref, "--quiet",
             "--hil-bind", f"127.0.0.1:{hil}", "--cmd-bind", f"127.0.0.1:{cmd}",
             "--ground", f"127.0.0.1:{gcmd}", "--enable-injection", "--key-file", str(key),
             "--no-scenario-faults", "--summary", str(out / f"{controller}.plant.json"),
             # the ground sends the whole fault schedule at start and the plant flies frame 0
             # only once it has it: the flight cannot depend on when a command arrives
             "--await-commands", str(len(injections_from_scenario(load_scenario(scenario_ref))))]
    if realtime:
        plant += ["--realtime", "--speed", repr(float(speed))]
    if duration_s is not None:
        plant += ["--duration", repr(float(duration_s))]
    onboard = [*child_command("onboard"), "--quiet", "--plant", f"127.0.0.1:{hil}",
               "--ground", f"127.0.0.1:{tel}", "--mission", str(mission_file),
               "--controller", controller, "--idle-timeout", "2",
               "--summary", str(out / f"{controller}.onboard.json")]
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
    for host, port in gcs:
        onboard += ["--gcs", f"udp:{host}:{port}"]
    if gcs_all:
        onboard += ["--gcs-all"]
    if rt_priority:
        plant += ["--rt-priority", str(rt_priority)]
        onboard += ["--rt-priority", str(rt_priority)]
    if not quiet:
        print(f"  addresses: plant HIL udp:127.0.0.1:{hil}, plant command udp:127.0.0.1:{cmd}, "
              f"ground telemetry udp:127.0.0.1:{tel}, ground command udp:127.0.0.1:{gcmd}"
              + "".join(f", GCS udp:{h}:{p}" for h, p in gcs), flush=True)
    if excitation_deg is not None:
        onboard += ["--excitation-deg", str(excitation_deg)]
    if twin_model is not None:
        onboard += ["--twin-model", twin_model]

    children: dict[str, Child] = {}
    pids_file = out / "pids.json"
    launched = time.monotonic()

    def record(final: bool = False) -> None:
        data = {"controller": controller, "hfv_run": os.getpid(),
                **{name: c.pid for name, c in children.items()}}
        if final:
            data["processes"] = {name: c.stats(launched) for name, c in children.items()}
        _write_json(pids_file, data)

    with _signals_caught() as caught:

        def check() -> None:
            """Raise on a signal, a dead ground station or flight computer, or the timeout;
            report progress; call the monitor."""
            if caught:
                raise Interrupted(caught[0])
            for name in ("ground", "onboard"):
                child = children.get(name)
                # exit 0 is their end on the plant's end-of-flight notice, which may come
                # before the plant process itself has exited (docs/protocol.md §6)
                if child is not None and child.poll() not in (None, 0) and plant_running():
                    raise RunError(f"the {child.label} died (exit {child.returncode}) "
                                   "mid-flight")
            if monitor is not None:
                monitor({n: c.pid for n, c in children.items() if c.returncode is None})

        def plant_running() -> bool:
            return "plant" in children and children["plant"].poll() is None

        try:
            if ground_niceness is None:
                ground_niceness = REALTIME_GROUND_NICENESS if realtime else 0
            for name, argv, niceness in (("ground", ground, ground_niceness),
                                         ("plant", plant, 0)):
                children[name] = Child(name, argv, niceness)
                record()
            deadline = time.monotonic() + 0.5
            while time.monotonic() < deadline:
                check()
                if not plant_running():
                    break
                time.sleep(0.05)
            if plant_running():
                children["onboard"] = Child("onboard", onboard)
                record()
            last_note = 0.0
            # a progress bar on a terminal (sim time from the ground's progress file), else a
            # note every 5 s for logs
            bar = SimTimeBar(scenario.duration_s, f"  {controller}", quiet=quiet)
            with bar:
                while plant_running():
                    check()
                    elapsed = time.monotonic() - launched
                    if elapsed > timeout_s:
                        raise RunError(f"{controller}: no end after {timeout_s:g} s")
                    if bar.shown:
                        bar.at(_sim_time(out / f"{controller}.progress.json"))
                    elif not quiet and elapsed - last_note >= 5.0:
                        last_note = elapsed
                        print(f"  {controller}: flying ({elapsed:.0f} s of wall time)",
                              flush=True)
                    time.sleep(poll_s)
                if children["plant"].returncode == 0:
                    bar.at(scenario.duration_s)  # the truth stream ends up to 20 ms short
            check()
            lost = None
            if children["plant"].returncode == EXIT_VEHICLE_LOST:
                lost = _plant_lost(out / f"{controller}.plant.json")
            if children["plant"].returncode != 0 and lost is None:
                raise RunError(f"the plant exited with {children['plant'].returncode}"
                               + _plant_failure(out / f"{controller}.plant.json"))
            # the flight computer and the ground station end on the plant's end notice
            for name in ("onboard", "ground"):
                child = children.get(name)
                if child is None:
                    continue
                code = child.wait(END_GRACE_S, check)
                if code is None:
                    raise RunError(f"the {child.label} did not stop within {END_GRACE_S:g} s "
                                   "of the end of the flight")
                if code != 0:
                    raise RunError(f"the {child.label} exited with {code}")
        finally:
            killed = _terminate(children.values())
            if killed:
                print(f"hfv run: {', '.join(killed)} did not stop on SIGTERM within "
                      f"{STOP_GRACE_S:g} s; killed", file=sys.stderr)
            record(final=True)
            if processes is not None:
                processes.update({name: c.stats(0.0) for name, c in children.items()})
        if caught:  # a signal during the cleanup itself
            raise Interrupted(caught[0])
    if lost is not None:  # the flight is over and logged: hfv run reports it, then exits 3
        raise VehicleLost(controller, *lost)
    return tlog


def realtime_report(out: Path, controller: str, speed: float) -> dict:
    """How a realtime flight kept pace, from the plant's summary."""
    plant = json.loads((out / f"{controller}.plant.json").read_text())
    counters = plant["counters"]
    report = {"speed": speed, "worst_lag_s": counters["worst_lag_s"],
              "missing_answers": counters["missing"], "late_answers": counters["late"],
              "frames": counters["frames_sent"], "sim_time_s": plant["sim_time_s"],
              "wall_time_s": plant["wall_time_s"],
              "lag_ms": plant.get("lag_ms"), "answer_wait_ms": plant.get("answer_wait_ms")}
    onboard = out / f"{controller}.onboard.json"
    if onboard.exists():  # the flight computer's side: answer latency, work per frame
        data = json.loads(onboard.read_text())
        report.update({k: data.get(k) for k in ("answer_latency_ms", "frame_work_ms",
                                                "queued_frames")})
    return report


def report(scenario_ref: str, controller: str, out: Path,
           realtime_speed: float | None = None) -> dict:
    """Summary and figures from the tlog; with ``realtime_speed``, the summary also has
    ``realtime`` (:func:`realtime_report`, from the plant's summary)."""
    scenario = load_scenario(scenario_ref)
    summary = report_log(out / f"{controller}.tlog", scenario_ref, out / controller,
                         title=f"{scenario.name}: {controller}")
    summary = {"scenario": summary.pop("scenario"), "controller": controller, **summary}
    lost = _plant_lost(out / f"{controller}.plant.json")  # as hfv sim's "lost": why, or None
    summary["lost"] = None if lost is None else lost[0]
    summary["sim_time_s"] = None if lost is None else lost[1]
    if realtime_speed is not None:
        summary["realtime"] = realtime_report(out, controller, realtime_speed)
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


def _check_flight_computer_options(excitation_deg: float | None, twin_model: str | None) -> None:
    """The flight computer's options as it will read them (ValueError/OSError naming them)."""
    from onboard.flight_computer import FlightComputerConfig, configure

    try:
        configure(FlightComputerConfig(), excitation_deg, twin_model)
    except (ValueError, OSError) as exc:
        raise ArgumentError(f"--twin-model {twin_model}: {exc}" if twin_model and
                            "--excitation-deg" not in str(exc) else str(exc)) from None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="hfv run", description="The experiment end to end: plant, "
                                "flight computer and ground station as three processes, the "
                                "faults injected by the ground station; a summary and figures "
                                "from its tlog.")
    p.add_argument("scenario", nargs="?", default="paper", help="scenario name or TOML path")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--controller", default="dt-mpsp", choices=CONTROLLER_NAMES,
                       help="the flight computer's controller (default dt-mpsp)")
    group.add_argument("--compare", action="store_true", help="fly all four controllers")
    p.add_argument("--out", default=None, help="run folder (default: a new one under runs/)")
    p.add_argument("--excitation-deg", type=finite_number("--excitation-deg", non_negative=True),
                   default=None,
                   help="elevator multisine amplitude per component, degrees (default: the "
                        "flight computer's)")
    p.add_argument("--twin-model", default=None, metavar="FILE|NAME",
                   help="twin model structure: a file (TOML/JSON) or a packaged model's "
                        "name (pitch_damping, elevator_delay)")
    p.add_argument("--realtime", action="store_true",
                   help="the plant paces the flight by the wall clock (no lockstep); the worst "
                        "lag behind it and the missing answers are reported")
    p.add_argument("--speed", type=finite_number("--speed", positive=True), default=1.0,
                   help="with --realtime: speed factor, 2 flies twice as fast as real time")
    p.add_argument("--duration", type=finite_number("--duration", positive=True,
                                                    maximum=MAX_DURATION_S), default=None,
                   help="simulated seconds to fly, s (default: the scenario's duration; at most "
                        "one day)")
    p.add_argument("--gcs", type=gcs_address, action="append", default=[], metavar="udp:HOST:PORT",
                   help="also send the flight computer's ground-station streams to this GCS "
                        "(e.g. mavproxy.py --master udpin:HOST:PORT) and answer it; repeatable")
    p.add_argument("--gcs-all", action="store_true",
                   help="with --gcs: the 250 Hz forwarded sensor stream too")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar and no progress notes (a bar is drawn only on a "
                        "terminal; elsewhere a note every 5 s)")
    p.add_argument("--rt-priority", type=positive_integer("--rt-priority", minimum=0,
                                                          maximum=RT_PRIORITY_MAX),
                   default=0, metavar="N",
                   help="plant and flight computer under SCHED_FIFO priority N (1-99; 0: off)")
    args = p.parse_args(argv)
    if args.gcs_all and not args.gcs:
        p.error("--gcs-all needs --gcs")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        p.error(f"--duration must be a positive number, got {args.duration}")
    if not (math.isfinite(args.speed) and args.speed > 0):
        p.error(f"--speed must be a positive number, got {args.speed}")
    if args.speed != 1.0 and not args.realtime:
        p.error("--speed needs --realtime (lockstep runs as fast as it can)")
    if args.rt_priority and not args.realtime:
        p.error("--rt-priority needs --realtime (lockstep has no deadline to keep)")
    out = Path(args.out) if args.out else Path("runs") / datetime.now().strftime(
        "%Y%m%d-%H%M%S")
    try:  # everything checked before the run folder exists or a child starts
        load_scenario(args.scenario)
        _check_flight_computer_options(args.excitation_deg, args.twin_model)
        check_new_folder("--out", out)
    except (ScenarioError, ArgumentError, ValueError, OSError) as exc:
        print(f"hfv run: {exc}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    controllers = CONTROLLER_NAMES if args.compare else (args.controller,)
    summaries = {}
    lost = []
    try:
        for name in controllers:
            mode = f"realtime x{args.speed:g}" if args.realtime else "lockstep"
            print(f"hfv run: {name} on '{args.scenario}' (plant + onboard + ground on "
                  f"127.0.0.1, {mode}) ...", flush=True)
            try:
                fly_one(args.scenario, name, out, args.excitation_deg, args.twin_model,
                        realtime=args.realtime, speed=args.speed, duration_s=args.duration,
                        gcs=tuple(args.gcs), gcs_all=args.gcs_all, quiet=args.quiet,
                        rt_priority=args.rt_priority)
            except VehicleLost as exc:  # a flight to report like any other, then exit 3
                print(f"hfv run: {exc}", file=sys.stderr, flush=True)
                lost.append(name)
            summaries[name] = report(args.scenario, name, out,
                                     realtime_speed=args.speed if args.realtime else None)
            if args.realtime:
                rt = summaries[name]["realtime"]
                print(f"  {name}: realtime x{rt['speed']:g}: worst lag behind the wall clock "
                      f"{rt['worst_lag_s'] * 1e3:.1f} ms; {rt['missing_answers']} of "
                      f"{rt['frames']} frames without an answer in time "
                      f"({rt['late_answers']} late); {rt['sim_time_s']:g} s of flight in "
                      f"{rt['wall_time_s']:.2f} s", flush=True)
                wait = rt.get("answer_wait_ms") or {}
                if wait:
                    print(f"  {name}: answer wait (frame sent -> answer taken) p50 "
                          f"{wait['p50']:.2f} ms, p99 {wait['p99']:.2f} ms, max "
                          f"{wait['max']:.2f} ms", flush=True)
                if rt["missing_answers"] > 0.01 * rt["frames"]:
                    print(f"  {name}: WARNING: {rt['missing_answers'] / rt['frames']:.0%} of "
                          "the frames were flown on a held command: the flight computer (or "
                          f"the plant) did not keep up at x{rt['speed']:g} on this machine",
                          flush=True)
    except Interrupted as exc:
        print(f"hfv run: interrupted by {exc}; plant, flight computer and ground station "
              "stopped", file=sys.stderr)
        return 128 + exc.signum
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
        from ground.analysis.plots import plot_compare

        scenario = load_scenario(args.scenario)
        damage = first_damage(scenario)
        runs = {n: read_run(out / f"{n}.tlog") for n in controllers}
        plot_compare(runs, Mission.of(scenario), out, fault_time_s=damage[0] if damage else None)
        (out / "compare.md").write_text(table + "\n")
    print("\n" + table)
    print(f"\nrun folder: {out}")
    if lost:
        print(f"hfv run: vehicle lost with {', '.join(lost)} (summary.json: lost)",
              file=sys.stderr)
        return EXIT_VEHICLE_LOST
    return 0


if __name__ == "__main__":
    sys.exit(main())
