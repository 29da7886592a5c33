"""Bad command-line input is refused before anything flies (issue 12 point 5).

Each case goes through the real ``main(argv)`` of a shell (``hfv sim``, ``hfv run``, ``hfv
plant``, ``hfv onboard``, ``hfv ground``, ``hfv analyze``) with the part that would fly (or
analyse) replaced by one that fails the test: the refusal must come first, with exit 2, a
message naming the option or the field, and no file or folder written.
"""

from __future__ import annotations

import argparse

import pytest

import ground.analysis.analyze
import ground.station
import hfv.run
import hfv.sim
import hil.plant_process
import onboard.process
from hil.arguments import (
    ArgumentError,
    check_new_folder,
    check_writable_file,
    finite_number,
    positive_integer,
)

NEG_ALTITUDE = 'seed = 1\nduration_s = 2.0\n[initial]\naltitude_ft = -1000.0\n'
HUGE_ALTITUDE = 'seed = 1\nduration_s = 2.0\n[initial]\naltitude_ft = 1e9\n'


def _must_not_fly(*_args, **_kwargs):
    raise AssertionError("flew (or analysed) despite a bad input")


@pytest.fixture
def no_flight(monkeypatch):
    """Whatever would fly or analyse fails the test instead."""
    monkeypatch.setattr(hfv.sim, "simulate", _must_not_fly)
    monkeypatch.setattr(hfv.run, "fly_one", _must_not_fly)
    monkeypatch.setattr(hil.plant_process.PlantProcess, "run", _must_not_fly)
    monkeypatch.setattr(onboard.process.OnboardProcess, "run", _must_not_fly)
    monkeypatch.setattr(ground.station.GroundStation, "run", _must_not_fly)
    monkeypatch.setattr(ground.analysis.analyze, "analyze", _must_not_fly)


def _exit_code(main, argv) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # argparse's refusal
        return exc.code


def _files(path):
    return sorted(p.relative_to(path) for p in path.rglob("*"))


def _refused(main, argv, capsys, tmp_path, names):
    before = _files(tmp_path)
    code = _exit_code(main, argv)
    err = capsys.readouterr().err
    assert code == 2, err
    for name in names:
        assert name in err, err
    assert _files(tmp_path) == before, "something was written"
    return err


# Each case: (argv with {tmp} for the test's folder, fragments the message must contain).
# Files the cases need: {tmp}/neg.toml, {tmp}/huge.toml (scenarios), {tmp}/file (a file),
# {tmp}/bad_model.toml (not a model structure), {tmp}/folder (a folder).
SIM = {
    "duration -1 (exit 0, empty flight)": (["--duration", "-1"], ["--duration", "> 0"]),
    "duration 0 (exit 0, empty flight)": (["--duration", "0"], ["--duration", "> 0"]),
    "duration nan (traceback)": (["--duration", "nan"], ["--duration", "finite"]),
    "duration 1e300 (never ends)": (["--duration", "1e300"], ["--duration", "<= 86400"]),
    "start the throttle cannot hold": (["{tmp}/neg.toml"], ["[initial] altitude_ft", "Φ"]),
    "start with no trim (traceback)": (["{tmp}/huge.toml"], ["[initial] altitude_ft",
                                                             "no trim"]),
}
RUN = {
    "out is a file (traceback)": (["--out", "{tmp}/file"], ["--out", "not a folder"]),
    "out under a file": (["--out", "{tmp}/file/run"], ["--out", "not a folder"]),
    "twin model not a structure": (["--twin-model", "{tmp}/bad_model.toml", "--out",
                                    "{tmp}/run"], ["--twin-model", "bad_model.toml"]),
    "twin model missing": (["--twin-model", "{tmp}/missing.toml", "--out", "{tmp}/run"],
                           ["--twin-model", "missing.toml"]),
    "excitation nan (half-written folder)": (["--excitation-deg", "nan", "--out", "{tmp}/run"],
                                             ["--excitation-deg", "finite"]),
    "duration 1e300": (["--duration", "1e300", "--out", "{tmp}/run"], ["--duration", "86400"]),
    "start the throttle cannot hold": (["{tmp}/neg.toml", "--out", "{tmp}/run"],
                                       ["[initial] altitude_ft = -1000", "Φ = 8.76"]),
    "start with no trim (half-written folder)": (["{tmp}/huge.toml", "--out", "{tmp}/run"],
                                                 ["[initial] altitude_ft", "no trim"]),
}
_PLANT_BIND = ["--hil-bind", "127.0.0.1:0", "--cmd-bind", "127.0.0.1:0"]
PLANT = {
    "duration -1": (["--duration", "-1"], ["--duration"]),
    "duration 0": (["--duration", "0"], ["--duration"]),
    "duration nan": (["--duration", "nan"], ["--duration"]),
    "duration 1e300": (["--duration", "1e300"], ["--duration", "86400"]),
    "connect timeout -1": (["--connect-timeout", "-1"], ["--connect-timeout", ">= 0"]),
    "connect timeout nan": (["--connect-timeout", "nan"], ["--connect-timeout", "finite"]),
    "watchdog 1e300": (["--watchdog", "1e300"], ["--watchdog"]),
    "summary in a missing folder": (["--summary", "{tmp}/no/summary.json"],
                                    ["--summary", "does not exist"]),
    "summary is a folder": (["--summary", "{tmp}/folder"], ["--summary", "is a folder"]),
    "start the throttle cannot hold": (["--scenario", "{tmp}/neg.toml"],
                                       ["[initial] altitude_ft", "Φ = 8.76"]),
}
ONBOARD = {
    "idle timeout nan": (["--idle-timeout", "nan"], ["--idle-timeout", "finite"]),
    "idle timeout -1": (["--idle-timeout", "-1"], ["--idle-timeout", "> 0"]),
    "telemetry every 0 (ZeroDivisionError)": (["--telemetry-every", "0"],
                                              ["--telemetry-every", ">= 1"]),
    "telemetry every -2": (["--telemetry-every", "-2"], ["--telemetry-every"]),
    "loe fault time nan": (["--controller", "loe-ftc", "--loe-fault-time", "nan"],
                           ["--loe-fault-time"]),
    "summary in a missing folder": (["--summary", "{tmp}/no/summary.json"],
                                    ["--summary", "does not exist"]),
    "summary is a folder": (["--summary", "{tmp}/folder"], ["--summary", "is a folder"]),
}
GROUND = {
    "summary in a missing folder": (["listen", "--out", "{tmp}/g.tlog", "--summary",
                                     "{tmp}/no/summary.json"], ["--summary", "does not exist"]),
    "summary is a folder": (["listen", "--out", "{tmp}/g.tlog", "--summary", "{tmp}/folder"],
                            ["--summary", "is a folder"]),
}
ANALYZE = {
    "threshold nan": (["{tmp}/file", "--threshold", "nan"], ["--threshold", "finite"]),
    "threshold 0": (["{tmp}/file", "--threshold", "0"], ["--threshold", "> 0"]),
    "out is a file": (["{tmp}/file", "--out", "{tmp}/file"], ["--out", "not a folder"]),
    "write model in a missing folder": (["{tmp}/file", "--write-model", "{tmp}/no/m.toml"],
                                        ["--write-model", "does not exist"]),
}
CASES = ([("sim", hfv.sim.main, [], k, *v) for k, v in SIM.items()]
         + [("run", hfv.run.main, [], k, *v) for k, v in RUN.items()]
         + [("plant", hil.plant_process.main, _PLANT_BIND, k, *v) for k, v in PLANT.items()]
         + [("onboard", onboard.process.main, [], k, *v) for k, v in ONBOARD.items()]
         + [("ground", ground.station.main, [], k, *v) for k, v in GROUND.items()]
         + [("analyze", ground.analysis.analyze.main, [], k, *v) for k, v in ANALYZE.items()])


@pytest.fixture
def inputs(tmp_path):
    (tmp_path / "neg.toml").write_text(NEG_ALTITUDE)
    (tmp_path / "huge.toml").write_text(HUGE_ALTITUDE)
    (tmp_path / "file").write_text("not a folder\n")
    (tmp_path / "bad_model.toml").write_text("channels = [\n")
    (tmp_path / "folder").mkdir()
    return tmp_path


@pytest.mark.parametrize("command, main, extra, case, argv, names", CASES,
                         ids=[f"{c[0]}: {c[3]}" for c in CASES])
def test_bad_input_is_refused_before_flying(command, main, extra, case, argv, names,
                                            inputs, capsys, no_flight):
    argv = [a.replace("{tmp}", str(inputs)) for a in argv] + extra
    _refused(main, argv, capsys, inputs, names)


# ------------------------------------------------------------------ ground listen --out


@pytest.mark.loopback
@pytest.mark.parametrize("content", [b"my notes\n", b'{"a": 1}', b"12345678", b"\xfe\x01"],
                         ids=["text", "8-byte json", "8 bytes", "2 bytes"])
def test_listen_refuses_to_overwrite_a_file_that_is_not_a_tlog(tmp_path, capsys, content):
    """A short file was taken for a tlog whose first record was cut, and emptied."""
    path = tmp_path / "precious.txt"
    path.write_bytes(content)
    argv = ["listen", "--out", str(path), "--duration", "0.2", "--telemetry-bind",
            "127.0.0.1:0", "--plant", "127.0.0.1:9", "--quiet"]
    assert ground.station.main(argv) == 2
    err = capsys.readouterr().err
    assert "not a tlog" in err and "--force" in err, err
    assert path.read_bytes() == content
    # told to: it becomes a tlog (of the HEARTBEATs the station sent)
    assert ground.station.main(argv + ["--force"]) == 0
    from ground.telemetry_log import read_tlog

    assert read_tlog(path) and not path.read_bytes().startswith(content)


# ------------------------------------------------------------------ the checkers themselves


def test_number_checkers_name_the_option():
    parse = finite_number("--x", positive=True, maximum=10.0)
    assert parse("2.5") == 2.5 and parse("10") == 10.0
    for text, why in [("nan", "finite"), ("inf", "finite"), ("0", "> 0"), ("11", "<= 10"),
                      ("abc", "not a number")]:
        with pytest.raises(argparse.ArgumentTypeError, match=f"--x: .*{why}"):
            parse(text)
    count = positive_integer("--n")
    assert count("3") == 3
    for text in ("0", "-1", "1.5", "x"):
        with pytest.raises(argparse.ArgumentTypeError, match="--n"):
            count(text)


def test_path_checkers_create_nothing(tmp_path):
    assert check_writable_file("--s", tmp_path / "s.json") == tmp_path / "s.json"
    assert check_new_folder("--out", tmp_path / "a" / "b") == tmp_path / "a" / "b"
    assert check_new_folder("--out", tmp_path) == tmp_path
    (tmp_path / "f").write_text("x")
    for check, path in [(check_writable_file, tmp_path), (check_writable_file,
                        tmp_path / "no" / "s.json"), (check_new_folder, tmp_path / "f"),
                        (check_new_folder, tmp_path / "f" / "sub")]:
        with pytest.raises(ArgumentError, match="--"):
            check("--opt", path)
    assert _files(tmp_path) == [type(tmp_path)("f")]
