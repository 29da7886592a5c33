"""Benchmark of a lossy HIL link: ``hfv run``'s three processes with the lossy proxy
(``tools/lossy_proxy.py``) between the plant and the flight computer (issue 12 point 3).

A benchmark, not a test: it measures and prints figures, it asserts nothing. For each
setting (loss, duplication, reordering probability, per datagram and per direction) and each
mode (lockstep, realtime x1) it flies one 12 s flight of the paper's scenario with the Table 1
airframe damage moved to t = 6 s (``--duration``, ``--fault-time``), exactly as ``hfv run``
flies it (``hfv.run.fly_one``: plant, flight computer and ground station as three processes,
the damage injected by the ground station over the signed command link), except that the
flight computer is given the proxy's address as its plant::

    flight computer --plant 127.0.0.1:P  <->  proxy 127.0.0.1:P  <->  plant --hil-bind

Both directions of the HIL link are impaired alike (``--only up|down`` for one), each with its
own seeded generator (``--seed``); the command link (ground <-> plant) and the telemetry link
(flight computer -> ground) are not. The proxy holds a reordered datagram behind the next one
of its direction for at most ``--max-hold-ms`` (20 ms): in lockstep the next datagram usually
waits for this one's answer, so there a reordering is a 20 ms delay.

How the proxy is inserted without touching ``hfv/run.py``: while a flight is flown,
``hfv.run.Child`` (the class ``fly_one`` starts each child with) is replaced by a subclass
that starts a :class:`LossyProxy` towards the plant's ``--hil-bind`` port when the plant is
started, and rewrites the flight computer's ``--plant`` to the proxy's address. Everything else
(arguments, the order and the supervision of the processes, timeouts, cleanup) is ``hfv
run``'s own, so this benchmark follows ``hfv run`` as it changes.

Each mode is also flown without the proxy (``hfv run`` itself; ``--no-direct`` skips it): the
proxy's own cost, and the reference the lockstep flights are compared with bit for bit. The
proxy is one more hop to schedule (a thread of this process): on a machine loaded well beyond
its cores, realtime flights through it miss more answers than without it even at 0 % loss, so
compare realtime rows only with the clean proxied row of the same run and load.

Printed per flight: the setting and mode; completed? (``fly_one`` returned and the plant flew
the whole duration; else the reason); the simulated time flown; the altitude RMS after the
fault from the plant's own truth-side figure (``tracking`` in its ``--summary``; the same
samples as ``hfv sim``) and its ratio to the clean flight of the same mode; whether the final
state is bit-identical to the clean lockstep flight's (the flight of ``hfv sim``; lockstep's
goal at any loss); when the plant applied the damage (a command that arrives after its
activation time is applied late: then the flight differs whatever the link); the plant's
counters of frames without an answer (``missing``), late answers and frames flown before any
answer (``freewheel``: the plant did not hear the flight computer); retransmissions when the
plant reports them (any counter whose name holds ``retrans``: the lockstep resends); the flight
computer's bad frames and MPSP failures; the proxy's drops per direction (down: plant ->
flight computer); the plant loop's wall time and the whole flight's (start-up and idle
timeouts included); the load average (1 min) after it.

    python tools/bench_loss.py                         # the default table (about 5 min today)
    python tools/bench_loss.py --setting 0.2,0.02,0.02 --mode lockstep
    python tools/bench_loss.py --json --out runs/loss  # keep the run folders, JSON on stdout
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

# Runnable as ``python tools/bench_loss.py`` without the editable install: the repository
# root on the path, for this process and for the three child processes.
ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
    os.environ["PYTHONPATH"] = os.pathsep.join(
        p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)

import hfv.run as run  # noqa: E402
from hil.scenario import ScenarioError, available_scenarios, load_scenario  # noqa: E402
from onboard.controllers import CONTROLLER_NAMES  # noqa: E402
from tools.bench_run import _toml, load_average  # noqa: E402
from tools.lossy_proxy import (  # noqa: E402
    DEFAULT_MAX_HOLD_S,
    Impairments,
    LossyProxy,
    parse_address,
)

#: (loss, duplication, reordering) flown by default: clean, issue 12's 5 % and 20 % + 2 % + 2 %.
DEFAULT_SETTINGS = ((0.0, 0.0, 0.0), (0.05, 0.0, 0.0), (0.2, 0.02, 0.02))
MODES = ("lockstep", "realtime")


# --------------------------------------------------------------------------- scenario


def damage_scenario(ref: str, duration_s: float, fault_time_s: float | None,
                    folder: Path) -> Path:
    """A copy of scenario ``ref`` lasting ``duration_s`` with its first airframe damage at
    ``fault_time_s`` (None: the scenario's own faults, those after the end dropped)."""
    source = (ROOT / "hil" / "scenarios" / f"{ref}.toml" if ref in available_scenarios()
              else Path(ref))
    data = tomllib.loads(source.read_text())
    data["duration_s"] = float(duration_s)
    faults = data.get("faults", [])
    if fault_time_s is not None:
        damage = [f for f in faults if f.get("unit") == "airframe" and f.get("type") == "damage"]
        if not damage:
            raise ScenarioError(f"{ref}: no airframe damage to move to {fault_time_s:g} s")
        damage[0]["time_s"] = float(fault_time_s)
    kept = [f for f in faults if f.get("time_s", math.inf) < duration_s]
    if kept:
        data["faults"] = kept
    else:
        data.pop("faults", None)
    name = data.get("name", "scenario")
    path = folder / f"{name}-{duration_s:g}s-fault{fault_time_s}.toml"
    path.write_text(_toml(data) + "\n")
    load_scenario(path)  # refuse a bad copy here, with the scenario's own message
    return path


# --------------------------------------------------------------------------- the proxy hook


def _option(argv: list[str], name: str) -> int:
    try:
        return argv.index(name) + 1
    except ValueError:
        raise run.RunError(f"bench_loss: hfv run's {name} option not found in {argv}; "
                           "hfv/run.py changed, update tools/bench_loss.py") from None


@contextlib.contextmanager
def proxied_hil_link(make_proxy):
    """While in the block, ``hfv.run.fly_one`` starts a proxy (``make_proxy(upstream)``)
    towards the plant's HIL port and points the flight computer at it. Yields a dict that
    holds ``proxy`` once started and ``counters`` (its final counters) after the block."""
    original = run.Child
    state: dict = {}

    class ProxiedChild(original):
        def __init__(self, name: str, argv: list[str], *args, **kwargs):
            argv = list(argv)
            if name == "plant":
                state["proxy"] = make_proxy(parse_address(argv[_option(argv, "--hil-bind")],
                                                          "plant --hil-bind")).start()
            elif name == "onboard":
                if "proxy" not in state:
                    raise run.RunError("bench_loss: the flight computer started before the "
                                       "plant; no proxy to point it at")
                host, port = state["proxy"].address
                argv[_option(argv, "--plant")] = f"{host}:{port}"
            super().__init__(name, argv, *args, **kwargs)

    run.Child = ProxiedChild
    try:
        yield state
    finally:
        run.Child = original
        if "proxy" in state:
            state["counters"] = state["proxy"].stop()


# --------------------------------------------------------------------------- one flight


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def fly(scenario: Path, controller: str, out: Path,
        setting: tuple[float, float, float] | None, mode: str, *, seed: int,
        only: str | None, max_hold_s: float, timeout_s: float) -> dict:
    """One flight; ``setting`` (loss, dup, reorder), or None: no proxy at all (``hfv run``
    itself, the baseline of the proxy's own cost)."""
    loss, dup, reorder = setting or (None, None, None)
    impaired = Impairments(*(setting or (0.0, 0.0, 0.0)))
    clean = Impairments()
    forward = clean if only == "down" else impaired  # up: flight computer -> plant
    backward = clean if only == "up" else impaired

    def make_proxy(upstream):
        return LossyProxy(upstream, forward=forward, backward=backward, seed=seed,
                          max_hold_s=max_hold_s)

    out.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    error = None
    hook = proxied_hil_link(make_proxy) if setting is not None else contextlib.nullcontext({})
    with hook as state:
        try:
            run.fly_one(str(scenario), controller, out, realtime=mode == "realtime",
                        timeout_s=timeout_s, quiet=True)
        except run.RunError as exc:
            error = str(exc)
    wall_s = time.monotonic() - started
    duration_s = load_scenario(scenario).duration_s
    plant = _read_json(out / f"{controller}.plant.json") or {}
    onboard = _read_json(out / f"{controller}.onboard.json") or {}
    counters = plant.get("counters", {})
    sim_s = plant.get("sim_time_s")
    flown_all = sim_s is not None and sim_s >= duration_s - 0.004 - 1e-9
    after = (plant.get("tracking") or {}).get("after_fault") or {}
    proxy = state.get("counters", {})
    return {
        "loss": loss, "dup": dup, "reorder": reorder, "mode": mode,
        "completed": error is None and flown_all,
        "reason": error or (None if flown_all else f"flew {sim_s} of {duration_s:g} s"),
        "sim_time_s": sim_s,
        "altitude_rms_after_m": after.get("altitude_error_rms_m"),
        "final_state": plant.get("final_state"),
        "frames_sent": counters.get("frames_sent"),
        "missing": counters.get("missing"), "late": counters.get("late"),
        "freewheel_frames": counters.get("freewheel_frames"),
        "rejected": counters.get("rejected"),
        "retransmitted": sum(v for k, v in counters.items() if "retrans" in k) if any(
            "retrans" in k for k in counters) else None,
        "onboard_frames": onboard.get("frames"), "onboard_bad_frames": onboard.get("bad_frames"),
        "mpsp_failures": onboard.get("mpsp_failures"),
        # when the plant applied each fault (the ground sends it 2 s of simulation ahead; on
        # a loaded machine it can arrive after its time, and then it is applied late)
        "faults_applied_s": [f["t_s"] for f in plant.get("faults_applied", [])],
        "proxy": proxy,
        "plant_loop_wall_s": plant.get("wall_time_s"),
        "wall_s": wall_s,
        "load_average": load_average(),
    }


# --------------------------------------------------------------------------- the table


def _f(value, fmt: str = ".2f", missing: str = "-") -> str:
    return missing if value is None else format(value, fmt)


def compare_to_clean(rows: list[dict]) -> None:
    """Add ``vs_clean``: the altitude RMS after the fault over the clean flight's of the same
    mode (through the proxy set to 0 / 0 / 0, else without it); and ``same_as_clean``: the
    final state bit for bit the lockstep flight's without the proxy (else through the clean
    proxy), the flight ``hfv sim`` flies, when those flights are in ``rows``."""
    def clean(mode, setting=(0.0, 0.0, 0.0)):
        wanted = (None, None, None) if setting is None else setting
        found = next((r for r in rows if r["mode"] == mode
                      and (r["loss"], r["dup"], r["reorder"]) == wanted), None)
        if found is None and setting is not None:
            return clean(mode, None)
        return found

    reference = clean("lockstep", None) or clean("lockstep")  # hfv run itself, when flown
    for row in rows:
        row["vs_clean"] = row["same_as_clean"] = None
        same_mode = clean(row["mode"])
        if same_mode is not None:
            a, b = row["altitude_rms_after_m"], same_mode["altitude_rms_after_m"]
            if a is not None and b:
                row["vs_clean"] = a / b
        if reference is not None and row is not reference and reference["completed"]:
            row["same_as_clean"] = (row["completed"]
                                    and row["final_state"] == reference["final_state"])


def table(rows: list[dict]) -> str:
    lines = ["| loss / dup / reorder | mode | completed | sim s flown | h RMS after fault (m) | "
             "× clean | = clean lockstep (bit for bit) | damage applied at (s) | "
             "frames without answer / late / freewheel | retransmitted | "
             "bad frames / MPSP failures (onboard) | proxy drops down / up | "
             "wall s (loop / total) | load 1 min |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        proxy = r["proxy"] or {}
        drops = (f"{(proxy.get('down') or {}).get('dropped', '-')} / "
                 f"{(proxy.get('up') or {}).get('dropped', '-')}")
        done = "yes" if r["completed"] else f"NO ({r['reason']})"
        label = ("no proxy" if r["loss"] is None
                 else f"{r['loss']:g} / {r['dup']:g} / {r['reorder']:g}")
        label += f" #{r['repeat']}" if r.get("repeat", 1) > 1 else ""
        same = "-" if r["same_as_clean"] is None else ("yes" if r["same_as_clean"] else "no")
        lines.append(
            f"| {label} | {r['mode']} | {done} | "
            f"{_f(r['sim_time_s'], '.3f')} | {_f(r['altitude_rms_after_m'])} | "
            f"{_f(r['vs_clean'], '.3g')} | {same} | "
            f"{', '.join(f'{t:g}' for t in r['faults_applied_s']) or '-'} | "
            f"{_f(r['missing'], 'd')} / {_f(r['late'], 'd')} / "
            f"{_f(r['freewheel_frames'], 'd')} | "
            f"{_f(r['retransmitted'], 'd', 'n/a')} | {_f(r['onboard_bad_frames'], 'd')} / "
            f"{_f(r['mpsp_failures'], 'd')} | "
            f"{drops} | {_f(r['plant_loop_wall_s'], '.1f')} / {r['wall_s']:.1f} | "
            f"{_f((r['load_average'] or [None])[0])} |")
    return "\n".join(lines)


def warm_up(controller: str) -> None:
    """One short ``hfv sim`` of the controller in a child process, so the numba kernels are
    compiled into their on-disk cache before the first flight (in a fresh checkout the
    flight computer would otherwise spend ~50 s of CPU compiling, and the plant, not hearing
    it within its 60 s connect timeout, would freewheel: a start-up artefact, not the link's)."""
    subprocess.run([sys.executable, "-m", "hfv.cli", "sim", "--controller", controller,
                    "--duration", "0.2", "--json"], check=True, stdout=subprocess.DEVNULL,
                   cwd=ROOT)


def parse_setting(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"expected LOSS,DUP,REORDER, got {text!r}")
    try:
        Impairments(*values)  # probabilities in [0, 1]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: {exc}") from None
    return values


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench_loss", description=__doc__.split("\n")[0])
    p.add_argument("--scenario", default="paper")
    p.add_argument("--controller", default="dt-mpsp", choices=CONTROLLER_NAMES)
    p.add_argument("--duration", type=float, default=12.0, help="simulated s (default 12)")
    p.add_argument("--fault-time", type=float, default=6.0,
                   help="move the airframe damage to this time, s (negative: the scenario's)")
    p.add_argument("--setting", type=parse_setting, action="append", default=None,
                   metavar="LOSS,DUP,REORDER",
                   help="repeatable; default 0,0,0 0.05,0,0 0.2,0.02,0.02")
    p.add_argument("--mode", choices=MODES, action="append", default=None,
                   help="repeatable; default both")
    p.add_argument("--repeat", type=int, default=1,
                   help="fly each setting and mode this many times, with the same proxy seed "
                        "(realtime varies with the machine's load)")
    p.add_argument("--no-direct", action="store_true",
                   help="skip the flights without the proxy (hfv run itself, per mode)")
    p.add_argument("--only", choices=("up", "down"), default=None,
                   help="impair one direction only (up: flight computer -> plant)")
    p.add_argument("--seed", type=int, default=1, help="the proxy's seed")
    p.add_argument("--max-hold-ms", type=float, default=DEFAULT_MAX_HOLD_S * 1e3)
    p.add_argument("--timeout", type=float, default=600.0,
                   help="wall-clock s after which a flight is abandoned (hfv run's timeout)")
    p.add_argument("--out", type=Path, default=None, help="keep the run folders here")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--no-warm-up", action="store_true",
                   help="skip the short hfv sim that compiles the numba kernels first")
    args = p.parse_args(argv)
    if args.repeat < 1:
        p.error(f"--repeat must be >= 1, got {args.repeat}")
    if not (math.isfinite(args.duration) and args.duration > 0):
        p.error(f"--duration must be a positive number, got {args.duration}")
    if not math.isfinite(args.fault_time):
        p.error(f"--fault-time must be a number, got {args.fault_time}")
    settings = args.setting or list(DEFAULT_SETTINGS)
    if not args.no_direct:
        settings = [None, *settings]
    modes = args.mode or list(MODES)
    folder = args.out or Path(tempfile.mkdtemp(prefix="bench_loss_"))
    folder.mkdir(parents=True, exist_ok=True)
    rows = []
    try:
        fault = None if args.fault_time < 0 else args.fault_time
        scenario = damage_scenario(args.scenario, args.duration, fault, folder)
        faults = ", ".join(f"{f.unit} {f.type} at {f.time_s:g} s"
                           for f in load_scenario(scenario).faults) or "no fault"
        if not args.no_warm_up:
            warm_up(args.controller)
        load_start = load_average()
        for mode in modes:
            for setting, repeat in ((s, k) for s in settings for k in range(args.repeat)):
                name = (f"{mode}-direct" if setting is None else
                        f"{mode}-loss{setting[0]:g}-dup{setting[1]:g}-reorder{setting[2]:g}")
                name += f"-{repeat + 1}" if args.repeat > 1 else ""
                if not args.json:
                    print(f"bench_loss: {name} ...", file=sys.stderr, flush=True)
                rows.append(fly(scenario, args.controller, folder / name, setting, mode,
                                seed=args.seed, only=args.only,
                                max_hold_s=args.max_hold_ms / 1e3, timeout_s=args.timeout))
                rows[-1]["repeat"] = repeat + 1
                if not args.json:
                    r = rows[-1]
                    print(f"  completed {r['completed']} ({r['reason'] or 'ok'}), "
                          f"{r['wall_s']:.1f} s wall, load {r['load_average']}",
                          file=sys.stderr, flush=True)
    except (ScenarioError, ValueError, subprocess.CalledProcessError) as exc:
        print(f"bench_loss: {exc}", file=sys.stderr)
        return 2
    except run.Interrupted:
        print("bench_loss: interrupted", file=sys.stderr)
        return 130
    finally:
        if args.out is None:
            shutil.rmtree(folder, ignore_errors=True)
    compare_to_clean(rows)
    header = {"scenario": args.scenario, "controller": args.controller,
              "duration_s": args.duration, "fault_time_s": fault, "seed": args.seed,
              "only": args.only, "max_hold_ms": args.max_hold_ms,
              "load_average_start": load_start, "load_average_end": load_average()}
    if args.json:
        for r in rows:
            r.pop("final_state")
        print(json.dumps({**header, "flights": rows}, indent=2))
    else:
        print(f"{args.scenario} cut to {args.duration:g} s, {faults}, {args.controller}, "
              f"proxy seed {args.seed}, both directions"
              f"{'' if args.only is None else ' but only ' + args.only} impaired; load "
              f"average {load_start} -> {header['load_average_end']}\n")
        print(table(rows))
        late = [r for r in rows if r["completed"] and fault is not None
                and any(abs(t - fault) > 1e-6 for t in r["faults_applied_s"])]
        if late:
            print(f"\nnote: in {len(late)} flight(s) the damage was applied after {fault:g} s: "
                  "the ground station's command (sent 2 s of simulation ahead) arrived late, so "
                  "those flights are not comparable bit for bit")
    return 0


if __name__ == "__main__":
    sys.exit(main())
