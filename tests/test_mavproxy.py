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

from hfv.demo import free_udp_port

pytestmark = pytest.mark.loopback

MAVPROXY = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent)) or shutil.which(
    "mavproxy.py")
HANG_GUARD_S = 90.0


class MavProxy:
    """mavproxy.py --master MASTER (default udpin:127.0.0.1:PORT: it listens), commands on
    stdin, lines from stdout."""

    def __init__(self, port: int, cwd: Path, master: str = "udpin"):
        # its state files stay in the test's folder; MAVLINK20: MAVProxy signs only a
        # MAVLink 2 link, and the plant says nothing before a flight computer is heard
        env = {**os.environ, "HOME": str(cwd), "MAVLINK20": "1"}
        self.proc = subprocess.Popen(
            [MAVPROXY, "--master", f"{master}:127.0.0.1:{port}", "--no-state"],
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

    def collect(self, duration_s: float) -> None:
        """Collect what MAVProxy prints for ``duration_s`` (a pause, never an assert)."""
        end = time.monotonic() + duration_s
        while (left := end - time.monotonic()) > 0:
            try:
                line = self._queue.get(timeout=min(left, 0.5))
            except queue.Empty:
                continue
            if line is None:
                return
            self.lines.append(line)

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
    to outlast the test, which stops it) and the flight computer, with a GCS link to
    MAVProxy's port (``--gcs``: the ground-station streams at their rates). Not its telemetry
    link: that carries the forwarded 250 Hz sensor stream, many times faster than real time in
    lockstep, and a MAVProxy slowed by a loaded machine then loses datagrams in its socket
    buffer, a PARAM_VALUE among them (seen: the test failed 2 runs in 3 under load)."""
    hil_port, cmd_port = free_udp_port(), free_udp_port()
    plant = subprocess.Popen(
        [sys.executable, "-m", "hil", "--quiet", "--no-scenario-faults", "--duration", "600",
         "--hil-bind", f"127.0.0.1:{hil_port}", "--cmd-bind", f"127.0.0.1:{cmd_port}",
         "--connect-timeout", "60"], stderr=subprocess.DEVNULL)
    summary = tmp_path / "onboard.json"
    onboard = subprocess.Popen(
        [sys.executable, "-m", "onboard", "--quiet", "--idle-timeout", "3",
         "--controller", "nominal-mpsp", "--plant", f"127.0.0.1:{hil_port}",
         "--ground", f"127.0.0.1:{free_udp_port()}", "--gcs", f"udp:127.0.0.1:{gcs_port}",
         "--summary", str(summary)])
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


def _count(lines: list[str], pattern: str) -> int:
    regex = re.compile(pattern)
    return sum(1 for line in lines if regex.search(line))


@pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy is not installed (pip install .[test])")
def test_mavproxy_signs_with_a_passphrase_the_plant_keyed_with_it_accepts(tmp_path):
    """issue 13 §3: ``hfv ground keygen --passphrase-file`` gives the plant the key MAVProxy's
    ``signing setup PASSPHRASE`` derives (SHA-256); a fault command MAVProxy signs with it is
    ACCEPTED and applied; signed with another passphrase it is DENIED and counted."""
    phrase_file, key_file = tmp_path / "passphrase", tmp_path / "command.key"
    phrase_file.write_text("correct-horse-battery-staple\n")
    phrase_file.chmod(0o600)
    subprocess.run([sys.executable, "-m", "ground", "keygen", str(key_file),
                    "--passphrase-file", str(phrase_file)], check=True, timeout=60,
                   capture_output=True)
    cmd_port = free_udp_port()
    summary_path = tmp_path / "plant.json"
    # no flight computer: while it waits for one, the plant serves its command link
    plant = subprocess.Popen(
        [sys.executable, "-m", "hil", "--quiet", "--key-file", str(key_file),
         "--enable-injection", "--no-scenario-faults", "--connect-timeout", "300",
         "--hil-bind", "127.0.0.1:0", "--cmd-bind", f"127.0.0.1:{cmd_port}",
         "--summary", str(summary_path)], stderr=subprocess.DEVNULL)
    mavproxy = MavProxy(cmd_port, tmp_path, master="udpout")  # it sends to the plant
    try:
        mavproxy.send("signing setup correct-horse-battery-staple")
        damage = "long INJECT_FAILURE 102 4 0 0.6"  # SYSTEM_SERVO/WRONG: airframe damage 0.6
        deadline = time.monotonic() + HANG_GUARD_S  # hang guard: the plant may still start
        while time.monotonic() < deadline and not _count(mavproxy.lines,
                                                         r"INJECT_FAILURE: ACCEPTED"):
            mavproxy.send(damage)  # (until the plant, maybe still starting, answers)
            mavproxy.collect(2.0)
        mavproxy.wait_for(r"INJECT_FAILURE: ACCEPTED")
        mavproxy.send("signing key a-wrong-passphrase")
        mark = len(mavproxy.lines)
        for _ in range(3):
            mavproxy.send(damage)
        # (MAVProxy shows the plant's answer although its signature is not made with its
        # key: MAVProxy's allow_unsigned setting is on by default)
        mavproxy.wait_for(r"INJECT_FAILURE: DENIED", since=mark)
        mavproxy.wait_for(r"untrusted sender \(bad_signature\)", since=mark)
        mavproxy.send("signing key correct-horse-battery-staple")
        mark = len(mavproxy.lines)
        mavproxy.send("long INJECT_FAILURE 102 0 0 0")  # SYSTEM_SERVO/OK: clear it again
        mavproxy.wait_for(r"INJECT_FAILURE: ACCEPTED", since=mark)
        # and our own ground station, keyed by the same passphrase file
        inject = subprocess.run(
            [sys.executable, "-m", "ground", "inject", "elevator", "loe", "--severity", "0.6",
             "--plant", f"127.0.0.1:{cmd_port}", "--passphrase-file", str(phrase_file),
             "--timeout", "30"], capture_output=True, text=True, timeout=120)
        assert inject.returncode == 0 and "ACCEPTED" in inject.stdout, inject
    finally:
        mavproxy.close()
        _stop(plant)
    summary = json.loads(summary_path.read_text())
    assert summary["counters"]["commands_accepted"] >= 2
    assert summary["counters"]["commands_denied"] >= 3  # the wrong passphrase, each time
    assert summary["command_link"]["bad_signature"] >= 3
    assert {"airframe", "elevator"} <= {f["unit"] for f in summary["faults_applied"]}


def _link_loss(mavproxy: MavProxy) -> tuple[int, int]:
    """(packets, lost) of MAVProxy's ``link`` command: "link 1 OK (N packets, …, L lost, …)"."""
    mark = len(mavproxy.lines)
    mavproxy.send("link")
    line = mavproxy.wait_for(r"link \d+ .*packets.* lost", since=mark)
    packets, lost = re.search(r"\((\d+) packets.*?(\d+) lost", line).groups()
    return int(packets), int(lost)


@pytest.mark.slow
@pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy is not installed (pip install .[test])")
@pytest.mark.parametrize("everything, speed", [(False, 1.0), (True, 0.25)],
                         ids=["gcs", "gcs-all"])
def test_mavproxy_attached_with_hfv_run_gcs_sees_the_vehicle_and_counts_no_loss(
        tmp_path, everything, speed):
    """issue 13 §4 (and §1): ``hfv run --gcs udp:HOST:PORT`` serves a stock MAVProxy that
    listens there: it detects the vehicle, its mode and ATTITUDE, and its ``link`` counts no
    packet lost: the flight computer's (1, 1) numbers its packets on that link's own counter,
    and with ``--gcs-all`` the plant's forwarded HIL stream (1, 25) comes without a gap (on
    main 56f8888 the plant numbered its command-link packets on the same counter: `link`
    counted them lost). ``hfv run`` prints the addresses it uses. Realtime, 40 s of wall
    clock; with ``--gcs-all`` at a quarter of real time (~1300 packets/s would be more than
    MAVProxy, in Python on a loaded test machine, reads: the kernel would drop them)."""
    gcs_port = free_udp_port()
    mavproxy = MavProxy(gcs_port, tmp_path)
    run = subprocess.Popen(
        [sys.executable, "-m", "hfv.cli", "run", "--out", str(tmp_path / "run"),
         "--realtime", "--speed", repr(speed), "--duration", repr(40 * speed),
         "--gcs", f"udp:127.0.0.1:{gcs_port}",
         *(["--gcs-all"] if everything else [])],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path)
    try:
        mavproxy.wait_for(r"Detected vehicle 1:1")
        mavproxy.wait_for(r"Mode\(102\)")  # dt-mpsp
        mark = len(mavproxy.lines)
        mavproxy.send("status ATTITUDE")
        attitude = _fields(mavproxy.wait_for(r"ATTITUDE \{", since=mark))
        assert abs(attitude["pitch"]) < 0.5
        # the vehicle is detected from its HEARTBEAT before the flight starts: ask again until
        # the flight's streams are there (a hang guard, not a timed assert)
        types = ("NAMED_VALUE_FLOAT", "VFR_HUD", "GLOBAL_POSITION_INT", "SYS_STATUS")
        types += ("HIL_SENSOR", "ODOMETRY") if everything else ()
        deadline = time.monotonic() + HANG_GUARD_S
        while True:
            mark = len(mavproxy.lines)
            mavproxy.send("status")
            mavproxy.collect(2.0)
            missing = [name for name in types if not any(
                re.search(rf"\b{name}\b", line) for line in mavproxy.lines[mark:])]
            if not missing:
                break
            assert time.monotonic() < deadline, (missing, mavproxy.lines[-40:])
        mavproxy.collect(3.0)
        packets, lost = _link_loss(mavproxy)
        assert packets > (500 if everything else 50) and lost == 0, mavproxy.lines[-40:]
        if not everything:  # the 250 Hz stream stays off a GCS link unless asked for
            assert not any(re.search(r"\bHIL_SENSOR\b", line) for line in mavproxy.lines)
    finally:
        mavproxy.close()
        try:
            output, _ = run.communicate(timeout=300)
        except subprocess.TimeoutExpired:
            run.terminate()
            output, _ = run.communicate(timeout=60)
    assert re.search(rf"GCS udp:127\.0\.0\.1:{gcs_port}", output), output
    assert re.search(r"plant HIL udp:127\.0\.0\.1:\d+, plant command udp:127\.0\.0\.1:\d+, "
                     r"ground telemetry udp:127\.0\.0\.1:\d+", output), output


@pytest.mark.slow
@pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy is not installed (pip install .[test])")
def test_the_by_hand_recipe_with_mavproxy_out_puts_the_telemetry_in_the_tlog(tmp_path):
    """issue 13 §4: docs/protocol.md §7's by-hand recipe (ground on another telemetry port,
    MAVProxy listening on the flight computer's and forwarding with --out to the ground, the
    plant in realtime) gives the ground's tlog the telemetry: the flight computer's (1, 1)
    and the plant's forwarded HIL stream (1, 25), through MAVProxy's socket. (The recipe of
    main 56f8888 had no --out: no telemetry in the tlog.) Ports chosen by the OS."""
    from ground.telemetry_log import iter_messages

    hil, cmd, mavproxy_port, telemetry, ground_cmd = (free_udp_port() for _ in range(5))
    key, tlog = tmp_path / "command.key", tmp_path / "flight.tlog"
    subprocess.run([sys.executable, "-m", "ground", "keygen", str(key)], check=True,
                   timeout=60, capture_output=True)
    ground = subprocess.Popen(
        [sys.executable, "-m", "ground", "listen", "--out", str(tlog), "--key-file", str(key),
         "--telemetry-bind", f"127.0.0.1:{telemetry}", "--plant", f"127.0.0.1:{cmd}",
         "--cmd-bind", f"127.0.0.1:{ground_cmd}", "--idle-timeout", "3", "--quiet",
         "--summary", str(tmp_path / "ground.json")])
    env = {**os.environ, "HOME": str(tmp_path), "MAVLINK20": "1"}
    mavproxy = subprocess.Popen(
        [MAVPROXY, "--master", f"udpin:127.0.0.1:{mavproxy_port}",
         "--out", f"udp:127.0.0.1:{telemetry}", "--no-state"], stdin=subprocess.PIPE,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path, env=env)
    plant = subprocess.Popen(
        [sys.executable, "-m", "hil", "--key-file", str(key), "--enable-injection",
         "--realtime", "--duration", "4", "--quiet", "--hil-bind", f"127.0.0.1:{hil}",
         "--cmd-bind", f"127.0.0.1:{cmd}", "--connect-timeout", "120"],
        stderr=subprocess.DEVNULL)
    onboard = subprocess.Popen(
        [sys.executable, "-m", "onboard", "--quiet", "--idle-timeout", "3",
         "--plant", f"127.0.0.1:{hil}", "--ground", f"127.0.0.1:{mavproxy_port}"])
    try:
        for p in (plant, onboard):
            p.wait(timeout=300)
        ground.wait(timeout=120)
    finally:
        _stop(plant, onboard, ground)
        mavproxy.kill()
        mavproxy.wait(timeout=30)
    sources = json.loads((tmp_path / "ground.json").read_text())["sources"]
    assert sources["1/1"]["received"] > 100 and sources["1/25"]["received"] > 100
    kinds = {(m.get_srcComponent(), m.get_type()) for _, m in iter_messages(tlog)}
    assert {(1, "NAMED_VALUE_FLOAT"), (1, "HIL_ACTUATOR_CONTROLS"), (25, "HIL_SENSOR"),
            (27, "HEARTBEAT")} <= kinds
