"""A newcomer's first hour (issue 13 §5): what a user meets before reading the code.

A ``hfv run`` started in a folder of one's own, the model files of the README from a wheel,
``--version`` and help texts, a port already in use, a flight that diverges.
"""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: ``hfv`` as a user runs it: ``-P`` keeps the test's own folder off the launcher's path, as
#: the console script's does (its first entry is the venv's bin folder, not the cwd).
HFV = [sys.executable, "-P", "-m", "hfv.cli"]

SHORT = """
name = "short"
seed = 2
duration_s = 0.5
"""


def _hfv(*args: str, cwd: Path | None = None, timeout: float = 600.0,
         check: bool = False) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    return subprocess.run([*HFV, *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout, check=check)


# --------------------------------------------------------------------------- §5.1 shadowing

@pytest.mark.loopback
@pytest.mark.slow
def test_hfv_run_from_a_folder_with_its_own_ground_package_still_flies(tmp_path):
    # a user's own packages named like ours, in the folder where hfv run is started
    for name in ("ground", "hil", "onboard"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "__init__.py").write_text(
            f"raise SystemExit('the user own {name} package was run')\n")
        (tmp_path / name / "__main__.py").write_text("raise SystemExit(9)\n")
    (tmp_path / "short.toml").write_text(SHORT)
    done = _hfv("run", "short.toml", "--out", "flight", "--duration", "0.5", "--controller",
                "nominal-mpsp", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    plant = json.loads((tmp_path / "flight" / "nominal-mpsp.plant.json").read_text())
    assert plant["sim_time_s"] == pytest.approx(0.5)
    assert "own" not in done.stderr
    # §5 progress: the ground station's progress file, from which hfv run draws its bar,
    # ends at the truth stream's last sample (50 Hz: within 20 ms of the end); no bar (no
    # carriage return) when not on a terminal
    progress = json.loads((tmp_path / "flight" / "nominal-mpsp.progress.json").read_text())
    assert 0.5 - 0.021 <= progress["sim_time_s"] <= 0.5
    assert progress["faults_in_force"] == []
    assert "\r" not in done.stdout + done.stderr


# --------------------------------------------------------------------------- §5 progress

class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_hfv_sim_reports_its_progress_every_second_and_flies_the_same(tmp_path):
    import dataclasses

    from hfv.sim import simulate
    from hil.scenario import load_scenario

    scenario = dataclasses.replace(load_scenario("paper"), duration_s=2.5)
    seen: list[float] = []
    flown = simulate(scenario, "nominal-mpsp", progress=seen.append)
    assert seen == pytest.approx([0.0, 1.0, 2.0, 2.5])
    assert simulate(scenario, "nominal-mpsp")["final_state"] == flown["final_state"]


def test_a_progress_bar_shows_sim_time_percentage_and_time_left_on_a_terminal_only():
    from hil.progress import SimTimeBar

    screen = _Terminal()
    with SimTimeBar(6.0, "dt-mpsp", stream=screen, mininterval_s=0.0) as bar:
        assert bar.shown
        for frame in range(1501):  # a 6 s flight, frame by frame
            bar.at(frame * 0.004)
    text = screen.getvalue()
    assert "dt-mpsp: sim 0.0 of 6.0 s   0%" in text and "left" in text
    assert "sim 6.0 of 6.0 s 100%" in text
    assert text.count("\r") < 40  # updated every 0.25 s of sim time, not on every frame
    for quiet, stream in ((True, _Terminal()), (False, io.StringIO())):  # --quiet; a pipe
        with SimTimeBar(6.0, "x", quiet=quiet, stream=stream) as bar:
            bar.at(3.0)
        assert not bar.shown and stream.getvalue() == ""


# --------------------------------------------------------------------------- §5.2 model files

def test_a_twin_model_is_given_by_name_or_by_path_and_an_unknown_name_is_refused(tmp_path):
    from onboard.flight_computer import FlightComputerConfig, configure
    from onboard.twin import MODEL_DIR, ModelStructure, available_models

    assert available_models() == ["elevator_delay", "pitch_damping"]
    by_name = configure(FlightComputerConfig(), twin_model="pitch_damping").structure
    by_path = configure(FlightComputerConfig(),
                        twin_model=str(MODEL_DIR / "pitch_damping.toml")).structure
    assert by_name == by_path and "qhat" in [term.name for term in by_name.CM]
    # a file of one's own, in the current folder, named without a separator
    (tmp_path / "mine.toml").write_text((MODEL_DIR / "elevator_delay.toml").read_text())
    cwd = os.getcwd()
    try:
        os.chdir(tmp_path)
        assert ModelStructure.load("mine.toml").elevator_delay_s == pytest.approx(0.032)
    finally:
        os.chdir(cwd)
    with pytest.raises(ValueError, match="no such packaged model; available: elevator_delay, "
                                         "pitch_damping"):
        configure(FlightComputerConfig(), twin_model="pitch_dampin")


@pytest.mark.parametrize("command", [
    ["sim", "--twin-model", "nosuch", "--duration", "0.1"],
    ["run", "--twin-model", "nosuch", "--duration", "0.1"],
    ["onboard", "--twin-model", "nosuch"],
    ["analyze", "missing.tlog", "--model", "nosuch"],
])
def test_every_command_taking_a_model_refuses_an_unknown_name_listing_the_shipped_ones(
        command, tmp_path):
    done = _hfv(*command, cwd=tmp_path, timeout=300)
    assert done.returncode == 2, done.stderr
    assert "'nosuch'" in done.stderr and "elevator_delay, pitch_damping" in done.stderr
    assert "Traceback" not in done.stderr


def test_hfv_sim_flies_a_packaged_twin_model_by_name(tmp_path):
    (tmp_path / "short.toml").write_text(SHORT)
    done = _hfv("sim", "short.toml", "--twin-model", "elevator_delay", "--json", cwd=tmp_path,
                timeout=300)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["final_state"]


def _built_files(tmp_path: Path) -> set[str]:
    """The files a wheel of this tree holds. With a wheel builder in the venv (``wheel`` or
    setuptools >= 70.1), a wheel is built (``pip wheel --no-build-isolation``, no network) and
    its file list read; else setuptools' ``build_py``, the step of ``bdist_wheel`` that
    collects the packages and their package data from pyproject.toml, is run on a copy of the
    tree (not to leave build files in it) and the files it collected are listed."""
    import importlib.util
    import shutil
    import zipfile

    import setuptools

    version = tuple(int(p) for p in setuptools.__version__.split(".")[:2])
    if importlib.util.find_spec("wheel") is not None or version >= (70, 1):
        subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps",
                        "--no-build-isolation", "--no-index", "-q", "-w", str(tmp_path / "w")],
                       capture_output=True, text=True, timeout=600, check=True, cwd=tmp_path)
        (wheel,) = (tmp_path / "w").glob("hfv_twin-*.whl")
        return set(zipfile.ZipFile(wheel).namelist())
    src = tmp_path / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        ".git", "__pycache__", "*.egg-info", "build", "runs", ".venv", "tests", "*.tlog"))
    subprocess.run([sys.executable, "-c", "from setuptools import setup; setup()", "-q",
                    "build_py", "--build-lib", str(tmp_path / "lib")], cwd=src,
                   capture_output=True, text=True, timeout=600, check=True)
    return {p.relative_to(tmp_path / "lib").as_posix()
            for p in (tmp_path / "lib").rglob("*") if p.is_file()}


def test_the_wheel_ships_the_model_files_and_the_scenarios(tmp_path):
    names = _built_files(tmp_path)
    assert {"onboard/models/pitch_damping.toml", "onboard/models/elevator_delay.toml",
            "hil/scenarios/paper.toml", "onboard/twin.py"} <= names


@pytest.mark.loopback
@pytest.mark.slow
def test_a_wheel_installed_in_a_fresh_venv_flies_reports_and_analyses(tmp_path):
    """§5 "done when": the wheel of this tree, installed (no source tree on the path) into a
    new venv, runs hfv sim with a packaged model by name, hfv run as three processes, hfv
    report and hfv analyze, started from an empty folder. The dependencies come from this
    venv through a path file; numba's JIT is off so that the new venv does not
    compile the kernels again (their plain-Python forms are what numba compiles)."""
    import venv

    wheels = tmp_path / "w"
    # built as pip builds it for a user (in build isolation, with pyproject's setuptools)
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "-q", "-w",
                    str(wheels)], check=True, capture_output=True, timeout=600)
    (wheel,) = wheels.glob("hfv_twin-*.whl")
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    (site,) = (env_dir / "lib").glob("python3.*/site-packages")
    import numpy

    (site / "deps.pth").write_text(str(Path(numpy.__file__).parents[1]) + "\n")
    python = env_dir / "bin" / "python"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["NUMBA_DISABLE_JIT"] = "1"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install",
                    "--no-deps", "-q", str(wheel)], check=True, capture_output=True, env=env,
                   timeout=600)
    user = tmp_path / "user"
    user.mkdir()

    def hfv(*args):
        return subprocess.run([str(env_dir / "bin" / "hfv"), *args], cwd=user, env=env,
                              capture_output=True, text=True, timeout=900)

    where = subprocess.run([str(python), "-c", "import hil, hfv, ground.analysis; "
                            "print(hil.__file__, hfv.__file__)"], cwd=user, env=env,
                           capture_output=True, text=True, check=True).stdout
    assert str(ROOT) not in where and str(site) in where
    assert hfv("--version").stdout.strip() == "hfv 0.1.0"
    flown = hfv("sim", "--duration", "0.4", "--twin-model", "pitch_damping", "--json")
    assert flown.returncode == 0, flown.stderr
    result = json.loads(flown.stdout)
    assert result["lost"] is None and result["sim_time_s"] == pytest.approx(0.4)
    run = hfv("run", "--duration", "0.4", "--controller", "nominal-mpsp", "--out", "flight",
              "--quiet")
    assert run.returncode == 0, run.stderr
    tlog = user / "flight" / "nominal-mpsp.tlog"
    report = hfv("report", str(tlog), "--json")
    assert report.returncode == 0 and json.loads(report.stdout)["before_fault"]["samples"] > 0
    analysed = hfv("analyze", str(tlog))  # refused (too short), with a message, not a crash
    assert analysed.returncode == 2 and "100 frames decoded: at least 500 are needed (the log " \
        "is 100 frames long: none failed to decode)" in analysed.stderr
    assert "Traceback" not in run.stderr + report.stderr + analysed.stderr


def test_the_wheel_ships_what_hfv_runs_and_not_the_workshop(tmp_path):
    """What the ``hfv`` command runs is in the packages (hfv, ground.analysis); the workshop
    (tools/: benchmarks, calibration) is not installed, so no top-level ``tools`` package."""
    names = _built_files(tmp_path)
    assert {"hfv/cli.py", "hfv/run.py", "hfv/sim.py", "hfv/demo.py", "hfv/responder.py",
            "ground/analysis/analyze.py", "ground/analysis/report.py",
            "ground/analysis/effects.py"} <= names
    assert not {n for n in names if n.startswith("tools/")}


# --------------------------------------------------------------------------- §5.3 help texts

SUBCOMMANDS = [(), ("trim",), ("plant",), ("ground",), ("ground", "listen"), ("ground", "inject"),
               ("ground", "keygen"), ("demo",), ("onboard",), ("run",), ("report",), ("sim",),
               ("analyze",), ("campaign",)]


def _sections(text: str) -> tuple[str, list[list[str]]]:
    """The description paragraph of an argparse help text, and the lines of its argument
    sections ("positional arguments:", "options:")."""
    paragraphs = [p for p in text.split("\n\n") if p.strip()]
    rest = paragraphs[1:]
    description = "" if not rest or rest[0].rstrip().endswith(("arguments:", "options:")) or \
        rest[0].startswith(("positional arguments:", "options:")) else rest[0]
    sections = [p.splitlines()[1:] for p in rest
                if p.startswith(("positional arguments:", "options:"))]
    return description, sections


def _undocumented(lines: list[str]) -> list[str]:
    """The arguments of an argparse section printed without a help text."""
    missing = []
    for i, line in enumerate(lines):
        entry = line[2:] if line.startswith("  ") and not line.startswith("   ") else None
        if entry is None or entry.startswith("{") or entry.startswith("-h, --help"):
            continue
        has_text = "  " in entry.strip()
        continued = i + 1 < len(lines) and lines[i + 1].startswith(" " * 6)
        if not (has_text or continued):
            missing.append(entry.strip())
    return missing


@pytest.mark.parametrize("command", SUBCOMMANDS, ids=lambda c: " ".join(c) or "hfv")
def test_every_help_text_is_plain_complete_and_documents_every_option(command):
    done = _hfv(*command, "--help", timeout=120)
    assert done.returncode == 0, done.stderr
    text = done.stdout
    assert "``" not in text and ":class:" not in text and ":func:" not in text
    assert ":mod:" not in text and ":data:" not in text
    assert "issue" not in text.lower()
    description, sections = _sections(text)
    if command != ("ground", "inject"):  # its description is a paragraph and a fault table
        assert description, f"hfv {' '.join(command)}: no description"
        last = description.rstrip()
        assert last.endswith(".") and description[0].isupper(), last
    for lines in sections:
        assert _undocumented(lines) == [], lines


def test_hfv_version_is_the_installed_projects():
    from importlib import metadata

    done = _hfv("--version", timeout=60)
    assert done.returncode == 0
    assert done.stdout.strip() == f"hfv {metadata.version('hfv-twin')}"


def test_the_duration_option_reads_alike_in_sim_run_and_plant():
    helps = []
    for command in ("sim", "run", "plant"):
        text = " ".join(_hfv(command, "--help", timeout=120).stdout.split())
        start = text.index("--duration DURATION ") + len("--duration DURATION ")
        helps.append(text[start:text.index(")", start) + 1])
    assert len(set(helps)) == 1 and "at most one day" in helps[0], helps


# --------------------------------------------------------------------------- §5.4 busy ports

@pytest.mark.loopback
@pytest.mark.parametrize("command, option, link", [
    (["plant"], "--hil-bind", "HIL link"),
    (["plant", "--hil-bind", "127.0.0.1:0"], "--cmd-bind", "command link"),
    (["onboard"], "--bind", "HIL link"),
    (["ground", "listen", "--out", "x.tlog"], "--cmd-bind", "command link"),
    (["ground", "listen", "--out", "x.tlog"], "--telemetry-bind", "telemetry link"),
    (["ground", "inject", "airframe", "ok", "--plant", "127.0.0.1:9"], "--bind", "command link"),
], ids=lambda v: v if isinstance(v, str) else None)
def test_a_port_already_in_use_names_the_link_and_the_address(command, option, link, tmp_path):
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        done = _hfv(*command, option, f"127.0.0.1:{port}", cwd=tmp_path, timeout=120)
    name = " ".join(["hfv", *[c for c in command[:2] if not c.startswith("-")]])
    if command[0] != "ground":
        name = f"hfv {command[0]}"
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines()[-1] == (
        f"{name}: the {link} cannot bind 127.0.0.1:{port}: address already in use")
    assert "Traceback" not in done.stderr


# --------------------------------------------------------------------------- §5.5 a lost vehicle

#: The elevator's effectiveness to nothing at 1 s: the open-loop unstable short period
#: (DESIGN §2, poles near +1.7 rad/s) diverges, α passes 90° soon after.
NO_ELEVATOR = """
name = "no_elevator"
seed = 1
duration_s = 10.0
[[faults]]
time_s = 1.0
unit = "elevator"
type = "loss_of_effectiveness"
severity = 0.0
"""


def test_the_envelope_of_a_lost_vehicle():
    import math

    from hil.plant import loss_of_vehicle

    trim = [85_000.0, 7702.08, math.radians(1.6), math.radians(1.6), 0.0, 0.0, 0.0, 0.0, 0.0]
    assert loss_of_vehicle(trim) is None
    for index, value, reason in [(0, -1.0, "altitude -1 ft < 0 ft"),
                                 (1, 999.0, "speed 999 ft/s < 1000 ft/s"),
                                 (1, -90_363.0, "speed -90363 ft/s < 1000 ft/s"),
                                 (1, 2.1e4, "speed 21000 ft/s > 20000 ft/s"),
                                 (2, math.radians(-91.0), "alpha -91.0 deg beyond 90 deg"),
                                 (1, math.nan, "non-finite state (V)"),
                                 (4, math.inf, "non-finite state (Q)")]:
        state = list(trim)
        state[index] = value
        assert loss_of_vehicle(state) == reason


def test_a_plant_driven_hard_over_declares_the_vehicle_lost_and_stops():
    from hil.measurements import ActuatorCommand
    from hil.plant import Plant
    from hil.scenario import load_scenario

    plant = Plant(load_scenario("paper"))
    hard_over = ActuatorCommand(t_us=0, phi=0.27, elevator=-0.5)  # rad, beyond the ±30° limit
    while not plant.finished:
        plant.step(hard_over)
    assert plant.lost is not None and plant.lost.startswith("alpha")
    assert plant.t_us < 30_000_000  # ended at the loss, not at the scenario's end
    lost_at = plant.t_us
    assert plant.finished and plant.t_us == lost_at


def test_hfv_sim_of_a_diverging_flight_ends_with_the_reason_and_exit_3(tmp_path):
    (tmp_path / "no_elevator.toml").write_text(NO_ELEVATOR)
    done = _hfv("sim", "no_elevator.toml", "--controller", "nominal-mpsp", "--json",
                cwd=tmp_path, timeout=300)
    assert done.returncode == 3, done.stderr
    result = json.loads(done.stdout)
    assert result["lost"].startswith("alpha") and 1.0 < result["sim_time_s"] < 10.0
    assert "Traceback" not in done.stderr and "vehicle lost at t=" in done.stderr


@pytest.mark.loopback
@pytest.mark.slow
def test_a_diverging_three_process_flight_ends_cleanly_with_the_reason(tmp_path):
    (tmp_path / "no_elevator.toml").write_text(NO_ELEVATOR)
    done = _hfv("run", "no_elevator.toml", "--controller", "nominal-mpsp", "--out", "flight",
                cwd=tmp_path)
    assert "Traceback" not in done.stderr and "NonFiniteError" not in done.stderr
    assert done.returncode == 3 and "nominal-mpsp: vehicle lost at t=" in done.stderr
    flight = tmp_path / "flight"
    plant = json.loads((flight / "nominal-mpsp.plant.json").read_text())
    assert plant["lost"].startswith("alpha")
    assert plant["failure"] == f"vehicle lost: {plant['lost']}"
    assert f"vehicle lost at t={plant['sim_time_s']:.3f}s: {plant['lost']}" in done.stderr
    # a lost flight is reported like any other: its summary (with why) and its figures
    summary = json.loads((flight / "summary.json").read_text())
    assert summary["lost"] == plant["lost"] and summary["sim_time_s"] == plant["sim_time_s"]
    assert summary["before_fault"]["altitude_error_rms_m"] > 0
    assert list((flight / "nominal-mpsp").glob("*.png"))
    assert "| nominal-mpsp |" in done.stdout
    in_process = json.loads(_hfv("sim", "no_elevator.toml", "--controller", "nominal-mpsp",
                                 "--json", cwd=tmp_path, timeout=300).stdout)
    assert plant["sim_time_s"] == in_process["sim_time_s"] and plant["lost"] == in_process["lost"]
    # the ground station logged the plant's STATUSTEXT and its end notice, and ended cleanly
    tlog = (flight / "nominal-mpsp.tlog").read_bytes()
    assert b"lost at t=" in tlog
    pids = json.loads((flight / "pids.json").read_text())
    assert [pids["processes"][name]["exit_code"] for name in ("ground", "onboard")] == [0, 0]


# --------------------------------------------------------------------------- §5.6 injection times

def _truth_message(t_us: int):
    import dataclasses

    from hil import wire
    from hil.link import MavCodec
    from hil.plant import Plant
    from hil.scenario import load_scenario

    truth = dataclasses.replace(Plant(load_scenario("paper")).truth(), t_us=t_us)
    datagram = MavCodec(wire.PLANT).pack(wire.encode_truth(truth))
    return MavCodec(wire.GROUND).unpack(datagram)[0]


def test_the_injection_record_says_when_scheduled_acknowledged_and_applied():
    from ground.schedule import InjectionScheduler, injections_from_scenario
    from hil import wire
    from hil.scenario import load_scenario

    scheduler = InjectionScheduler(injections_from_scenario(load_scenario("paper")))
    scheduler.on_truth(7_980_000)
    assert scheduler.messages_due(0.0) == []
    scheduler.on_truth(8_000_000)  # 2 s ahead of the damage at 10 s: sent now
    assert len(scheduler.messages_due(0.0)) == 1
    injection = scheduler.on_ack(wire.MAV_RESULT_ACCEPTED, 0.01)
    injection.text = "airframe damage at 10 s"
    scheduler.on_truth(8_020_000)
    record = injection.as_dict()
    assert record["time_s"] == 10.0 and record["released_at_sim_s"] == 8.0
    assert record["acknowledged_at_sim_s"] == 8.0
    assert record["acknowledged_before_sim_s"] == 8.02
    assert record["applied_at_sim_s"] == 10.0
    assert record["applied_after_sim_s"] is None and record["applied_before_sim_s"] is None


def test_an_injection_applied_on_arrival_gives_the_interval_of_its_frame():
    import dataclasses

    from ground.schedule import InjectionScheduler, injections_from_scenario
    from hil import wire
    from hil.scenario import load_scenario

    (item,) = injections_from_scenario(load_scenario("paper"))
    now = dataclasses.replace(item, command=dataclasses.replace(item.command,
                                                                activation_time_s=0.0))
    scheduler = InjectionScheduler((now,))
    scheduler.on_truth(10_000_000)
    scheduler.messages_due(0.0)
    injection = scheduler.on_ack(wire.MAV_RESULT_ACCEPTED, 0.01)
    scheduler.on_truth(10_020_000)
    record = injection.as_dict()
    assert record["applied_at_sim_s"] is None
    assert (record["applied_after_sim_s"], record["applied_before_sim_s"]) == (10.0, 10.02)


def test_the_live_status_tells_a_scheduled_fault_from_one_in_force():
    from ground.schedule import injections_from_scenario
    from ground.status import StationStatus
    from hil.scenario import load_scenario

    (item,) = injections_from_scenario(load_scenario("paper"))
    status = StationStatus()
    status.on_received("command", _truth_message(8_000_000), 1.0)
    status.on_fault_accepted(item.command)  # accepted at 8 s for 10 s
    assert status.faults.active == []
    assert "scheduled=[airframe damage" in status.render_line(1.0)
    assert "at 10.000 s" in status.render_line(1.0)
    assert "in force: none acknowledged | scheduled: airframe damage" in "\n".join(
        status.render_block(1.0))
    status.on_received("command", _truth_message(9_980_000), 2.0)
    assert status.faults.active == []
    status.on_received("command", _truth_message(10_000_000), 3.0)
    assert status.faults.active == [item.label] and status.scheduled_faults == []
    assert "scheduled" not in status.render_line(3.0)
