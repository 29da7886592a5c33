"""A stock ground station on the flight computer's telemetry link: headless MAVProxy 1.8.75
(a test extra) attached to a real plant + flight computer over loopback UDP (issue 13 §2).

MAVProxy reads its commands from stdin (a pipe: no terminal, no console, no map) and prints
what it sees on stdout; a reader thread collects the lines. Every wait is a hang guard with
a generous bound; the assertions are on what MAVProxy printed, not on when.
"""

from __future__ import annotations

import json
import os
import queue
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tools.demo import free_udp_port

pytestmark = pytest.mark.loopback

MAVPROXY = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent)) or shutil.which(
    "mavproxy.py")
HANG_GUARD_S = 90.0


class MavProxy:
    """mavproxy.py --master udpin:127.0.0.1:PORT, commands on stdin, lines from stdout."""

    def __init__(self, port: int, cwd: Path, *extra: str):
        env = {**os.environ, "HOME": str(cwd)}  # its state files stay in the test's folder
        self.proc = subprocess.Popen(
            [MAVPROXY, "--master", f"udpin:127.0.0.1:{port}", "--no-state", *extra],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, cwd=cwd, env=env, bufsize=1)
        self.lines: list[str] = []
        self._queue: queue.Queue = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self._queue.put(line.rstrip("\n"))
        self._queue.put(None)

    def send(self, command: str) -> None:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def wait_for(self, pattern: str, since: int = 0, timeout_s: float = HANG_GUARD_S) -> str:
        """The first line (from index ``since``) matching ``pattern``; fails after the hang
        guard with everything MAVProxy printed."""
        regex = re.compile(pattern)
        for line in self.lines[since:]:
            if regex.search(line):
                return line
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self._queue.get(timeout=0.5)
            except queue.Empty:
                continue
            if line is None:
                break
            self.lines.append(line)
            if regex.search(line):
                return line
        pytest.fail(f"MAVProxy never printed /{pattern}/:\n" + "\n".join(self.lines[-80:]))

    def close(self) -> None:
        try:
            if self.proc.poll() is None:
                self.send("exit")
                self.proc.wait(timeout=15)
        except (OSError, subprocess.TimeoutExpired, ValueError):
            pass
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait(timeout=10)


def _flight(tmp_path: Path, gcs_port: int):
    """A lockstep plant (the flight of ``hfv sim``, whatever the machine's load; long enough
    to outlast the test, which stops it) and the flight computer, its telemetry link pointed
    at MAVProxy's port."""
    hil_port, cmd_port = free_udp_port(), free_udp_port()
    plant = subprocess.Popen(
        [sys.executable, "-m", "hil", "--quiet", "--no-scenario-faults", "--duration", "600",
         "--hil-bind", f"127.0.0.1:{hil_port}", "--cmd-bind", f"127.0.0.1:{cmd_port}",
         "--connect-timeout", "60"], stderr=subprocess.DEVNULL)
    summary = tmp_path / "onboard.json"
    onboard = subprocess.Popen(
        [sys.executable, "-m", "onboard", "--quiet", "--idle-timeout", "3",
         "--controller", "nominal-mpsp", "--plant", f"127.0.0.1:{hil_port}",
         "--ground", f"127.0.0.1:{gcs_port}", "--summary", str(summary)])
    return plant, onboard, summary


def _stop(*procs) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=10)


def _fields(line: str) -> dict[str, float]:
    return {k: float(v) for k, v in re.findall(r"(\w+) : (-?[\d.e+-]+)", line)}


@pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy is not installed (pip install .[test])")
def test_mavproxy_sees_the_vehicle_its_streams_parameters_and_ftp_answers(tmp_path):
    gcs_port = free_udp_port()
    mavproxy = MavProxy(gcs_port, tmp_path)
    plant, onboard, summary_path = _flight(tmp_path, gcs_port)
    try:
        mavproxy.wait_for(r"Detected vehicle 1:1")
        # the mode: custom_mode 101 of nominal-mpsp, armed once the plant's frames arrive
        mavproxy.wait_for(r"Mode\(101\)")
        mavproxy.wait_for(r"^ARMED|[^S]ARMED")
        # MAVProxy's parameter download tries MAVFTP first (@PARAM/param.pck): NAKed, it
        # falls back to PARAM_REQUEST_LIST and finishes
        received = mavproxy.wait_for(r"Received \d+ parameters")
        assert "(ftp)" not in received
        mark = len(mavproxy.lines)
        mavproxy.send("param show *")
        mavproxy.wait_for(r"\bTWIN_MEMORY\s+0\.(7|69999)", since=mark)  # float32 of 0.7
        for name in ("FC_CONTROLLER", "EXC_AMP_DEG", "TELEM_EVERY", "START_LAT_DEG"):
            mavproxy.wait_for(rf"\b{name}\s", since=mark)
        # a safe PARAM_SET is honoured, an unsafe one refused with the reason
        mark = len(mavproxy.lines)
        mavproxy.send("param set TELEM_EVERY 2")
        mavproxy.send("param set TWIN_MEMORY 0.5")
        mavproxy.wait_for(r"TWIN_MEMORY refused", since=mark)
        mark = len(mavproxy.lines)
        mavproxy.send("param fetch TELEM_EVERY")
        mavproxy.wait_for(r"TELEM_EVERY\s*=?\s*2", since=mark)
        # status lists the HUD's streams, with the estimate in SI units
        mark = len(mavproxy.lines)
        mavproxy.send("status ATTITUDE")
        attitude = _fields(mavproxy.wait_for(r"ATTITUDE \{", since=mark))
        mavproxy.send("status VFR_HUD")
        hud = _fields(mavproxy.wait_for(r"VFR_HUD \{", since=mark))
        assert attitude["roll"] == 0.0 and abs(attitude["pitch"]) < 0.5  # rad
        assert 25_000 < hud["alt"] < 27_500  # m: 85 000 ft ± the commanded step
        assert 2200 < hud["airspeed"] < 2500  # m/s: 7702 ft/s
        mark = len(mavproxy.lines)
        mavproxy.send("status")
        for name in ("ATTITUDE", "VFR_HUD", "GLOBAL_POSITION_INT", "SYS_STATUS", "HEARTBEAT"):
            mavproxy.wait_for(rf"\b{name}\b", since=mark)
        # COMMAND_LONG: REQUEST_MESSAGE accepted, anything else unsupported, never silence
        # (MAVProxy does not print the ACKs of REQUEST_MESSAGE: the message it asked for shows)
        mark = len(mavproxy.lines)
        mavproxy.send("long REQUEST_MESSAGE 148")
        time.sleep(1.0)  # (not a timed assert: the next line waits as long as it must)
        mavproxy.send("status AUTOPILOT_VERSION")
        mavproxy.wait_for(r"AUTOPILOT_VERSION \{", since=mark)
        mavproxy.send("long REQUEST_AUTOPILOT_CAPABILITIES 1")
        mavproxy.wait_for(r"REQUEST_AUTOPILOT_CAPABILITIES: ACCEPTED", since=mark)
        mavproxy.send("long DO_SET_MODE 1 2")
        mavproxy.wait_for(r"DO_SET_MODE.*UNSUPPORTED", since=mark)
        # MAVFTP: a listing and a download end with the server's NAK, not a timeout
        mark = len(mavproxy.lines)
        mavproxy.send("ftp list /")
        mavproxy.wait_for(r"LIST: .*opcode:129", since=mark)
        mavproxy.send("ftp get /nothing.txt -")
        mavproxy.wait_for(r"ftp open failed", since=mark)
        assert not any("timed out" in line for line in mavproxy.lines)
    finally:
        mavproxy.close()
        _stop(plant, onboard)
    gcs = json.loads(summary_path.read_text())["gcs"]
    # (MAVProxy repeats a PARAM_SET until the value it reads back agrees, or gives up)
    assert gcs["param_requests"] >= 2 and gcs["param_sets"] >= 2 and gcs["param_refused"] >= 1
    assert gcs["ftp_requests"] >= 3 and gcs["commands"] >= 2
