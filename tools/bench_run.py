"""Benchmark of the three-process loop: ``hfv run``'s plant, flight computer and ground station.

A benchmark, not a test: it measures and prints figures, it asserts nothing about speed.
It flies one controller (default ``dt-mpsp``) on a scenario (default ``paper``) cut to
``--duration`` seconds of simulation (faults scheduled at or after the end are dropped), as
``hfv run`` does it: three processes, lockstep MAVLink 2 over 127.0.0.1 at the default
rates (plant frames at 250 Hz, ``hfv.run.fly_one``). It reports

1. the lockstep real-time factor: simulated time / wall time of the plant's loop, from
   frame 0 to the end (the plant's ``--summary``), and its answer counters;
2. where the time goes, per process (plant, onboard, ground): CPU seconds (user + system, all
   threads) and their share of the wall time,

   - over the flight, the plant's loop from frame 0 to its end: CPU read from
     ``/proc/<pid>/stat`` (utime + stime, clock ticks), sampled every ``--poll`` s and
     interpolated at the two ends of the flight. The end is when the plant wrote its summary
     (the file's modification time, right after its loop); the start is that minus the
     loop's wall time;
   - over each process's whole life, start-up (imports, trim, the wait for the others) and
     shut-down (the idle timeouts of the onboard, 2 s, and ground, 3 s) included: exact CPU
     times from ``os.wait4`` when ``fly_one`` reaps the process.

   A share above 100 % means more than one core busy (threads); the machine's number of
   cores bounds the sum;
3. ``hfv run --realtime --speed 1`` (the plant paced by the wall clock) on the scenario
   stretched or cut to ``--realtime-duration`` seconds (default 60; 0 skips it): the frames
   flown without an answer in time (``ls_miss``), the worst lag of a frame behind the wall
   clock and the lag's p50/p99, the plant's wait from a frame sent to its answer taken, and
   the flight computer's side: its answer latency (poll return → answer sent) and its work
   per frame (estimator, twin, the 50 Hz twin solve and MPSP, all done after the answer),
   plus the frames that queued behind the previous frame's work; the paced frames counted
   by lag (ms bins), the garbage collections of the plant and the flight computer (all in
   their idle time: ``hil/pacing.py``) and their scheduling. ``--realtime-repeat N`` flies
   it N times (a missed frame is rare: one flight says little), each with its load
   average; ``--rt-priority N`` flies it with the plant and the flight computer under
   SCHED_FIFO priority N (``hfv run --rt-priority``; needs CAP_SYS_NICE or ``ulimit -r``).

The load average (``os.getloadavg()``) is printed before each part and at the end.

    python tools/bench_run.py                  # readable tables
    python tools/bench_run.py --json           # one JSON object on stdout
    python tools/bench_run.py --duration 30 --controller nominal-mpsp
    python tools/bench_run.py --realtime-duration 0   # lockstep only
    python tools/bench_run.py --duration 30 --realtime-repeat 3
    python tools/bench_run.py --duration 30 --realtime-repeat 3 --rt-priority 10
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import os
import sys
import tempfile
import time
import tomllib
from pathlib import Path

# Runnable as ``python tools/bench_run.py`` even without the editable install: put the
# repository root on the path, for this process and for the three child processes.
ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
    os.environ["PYTHONPATH"] = os.pathsep.join(
        p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)

from hfv.run import RunError, fly_one, realtime_report  # noqa: E402
from hil.scenario import ScenarioError, available_scenarios, load_scenario  # noqa: E402
from onboard.controllers import CONTROLLER_NAMES  # noqa: E402
from tools.bench_plant import machine  # noqa: E402

NAMES = ("plant", "onboard", "ground")
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


# --------------------------------------------------------------------------- scenario


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string is a TOML basic string
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")


def _toml(data: dict, prefix: str = "") -> str:
    """A minimal TOML writer for scenario files: scalars, arrays, tables, arrays of tables."""
    def is_table_array(v):
        return isinstance(v, list) and v and all(isinstance(x, dict) for x in v)

    lines = [f"{k} = {_toml_value(v)}" for k, v in data.items()
             if not isinstance(v, dict) and not is_table_array(v)]
    for k, v in data.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            lines += ["", f"[{name}]", _toml(v, name + ".")]
        elif is_table_array(v):
            for item in v:
                lines += ["", f"[[{name}]]", _toml(item, name + ".")]
    return "\n".join(line for line in lines if line is not None)


def cut_scenario(ref: str, duration_s: float, folder: Path) -> tuple[Path, int]:
    """A copy of scenario ``ref`` lasting ``duration_s``, without the faults scheduled at or
    after its end (or cleared after it); returns (path, number of faults dropped)."""
    source = (Path(__file__).resolve().parents[1] / "hil" / "scenarios" / f"{ref}.toml"
              if ref in available_scenarios() else Path(ref))
    data = tomllib.loads(source.read_text())
    data["duration_s"] = float(duration_s)
    faults = data.get("faults", [])
    kept = [f for f in faults
            if f.get("time_s", math.inf) < duration_s
            and f.get("clear_time_s", -math.inf) <= duration_s]
    if faults:
        data["faults"] = kept
        if not kept:
            del data["faults"]
    path = folder / f"{data.get('name', 'scenario')}-{duration_s:g}s.toml"
    path.write_text(_toml(data) + "\n")
    load_scenario(path)  # refuse a bad cut here, with the scenario's own message
    return path, len(faults) - len(kept)


# --------------------------------------------------------------------------- CPU sampling


def proc_cpu_s(pid: int) -> float | None:
    """utime + stime of a process (all its threads), s, from /proc/<pid>/stat; None when
    it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text.rsplit(")", 1)[1].split()  # after "pid (comm)": state is field 3
    if fields[0] in ("Z", "X"):  # ended: its times are about to be taken by wait4
        return None
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS  # fields 14 and 15 of stat(5)


class Sampler:
    """``fly_one``'s monitor: one (time.monotonic(), CPU s) sample per process and turn."""

    def __init__(self):
        self.samples: dict[str, list[tuple[float, float]]] = {n: [] for n in NAMES}

    def __call__(self, pids: dict[str, int]) -> None:
        for name, pid in pids.items():
            t = time.monotonic()
            cpu = proc_cpu_s(pid)
            if cpu is not None:
                self.samples[name].append((t, cpu))

    def series(self, name: str, stats: dict) -> list[tuple[float, float]]:
        """The samples, with CPU 0 at the start and the exact total (wait4) at the end."""
        points = [(stats["started_s"], 0.0), *self.samples[name]]
        if stats.get("cpu_s") is not None and stats.get("ended_s") is not None:
            points.append((stats["ended_s"], stats["cpu_s"]))
        return points


def cpu_at(series: list[tuple[float, float]], t: float) -> float:
    """CPU seconds at time ``t``, linear between the samples around it."""
    times = [p[0] for p in series]
    i = bisect.bisect_left(times, t)
    if i == 0:
        return series[0][1]
    if i >= len(series):
        return series[-1][1]
    (t0, c0), (t1, c1) = series[i - 1], series[i]
    return c0 if t1 <= t0 else c0 + (c1 - c0) * (t - t0) / (t1 - t0)


def gap_around(series: list[tuple[float, float]], t: float) -> float:
    """Length of the sampling interval that holds ``t`` (the interpolation's reach), s."""
    times = [p[0] for p in series]
    i = bisect.bisect_left(times, t)
    if i == 0 or i >= len(series):
        return math.inf
    return times[i] - times[i - 1]


# --------------------------------------------------------------------------- benchmark


def load_average() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def bench(scenario: str, controller: str, duration_s: float, poll_s: float,
          realtime: bool = False, ground_niceness: int | None = None,
          rt_priority: int = 0) -> dict:
    load_before = load_average()
    with tempfile.TemporaryDirectory(prefix="bench_run_") as tmp:
        folder = Path(tmp)
        path, dropped = cut_scenario(scenario, duration_s, folder)
        sampler = Sampler()
        processes: dict = {}
        # wall clock (file times) to monotonic: the offset, taken around a monotonic reading
        offset = time.time() - time.monotonic()
        fly_one(str(path), controller, folder, processes=processes, monitor=sampler,
                poll_s=poll_s, quiet=True, timeout_s=120.0 + 50.0 * duration_s,
                realtime=realtime, speed=1.0, ground_niceness=ground_niceness,
                rt_priority=rt_priority)
        summary_file = folder / f"{controller}.plant.json"
        plant = json.loads(summary_file.read_text())
        onboard_file = folder / f"{controller}.onboard.json"
        onboard = json.loads(onboard_file.read_text()) if onboard_file.exists() else {}
        written = summary_file.stat().st_mtime_ns * 1e-9 - offset
        paced = realtime_report(folder, controller, 1.0)
    flight_wall = plant["wall_time_s"]
    end = min(written, processes["plant"]["ended_s"])
    start = end - flight_wall
    rows = {}
    for name in NAMES:
        stats = processes[name]
        series = sampler.series(name, stats)
        cpu_flight = cpu_at(series, end) - cpu_at(series, start)
        life = stats["ended_s"] - stats["started_s"]
        rows[name] = {
            "pid": stats["pid"],
            "exit_code": stats["exit_code"],
            "flight_cpu_s": cpu_flight,
            "flight_share_of_wall": cpu_flight / flight_wall if flight_wall > 0 else math.nan,
            "flight_cpu_s_per_frame_us": cpu_flight / plant["frames"] * 1e6
            if plant["frames"] else math.nan,
            "startup_cpu_s": cpu_at(series, start),
            "lifetime_s": life,
            "lifetime_cpu_user_s": stats.get("cpu_user_s"),
            "lifetime_cpu_sys_s": stats.get("cpu_sys_s"),
            "lifetime_cpu_s": stats.get("cpu_s"),
            "lifetime_share_of_wall": (stats["cpu_s"] / life
                                       if stats.get("cpu_s") is not None and life > 0
                                       else math.nan),
            "max_rss_mb": stats.get("max_rss_mb"),
            "samples": len(sampler.samples[name]),
            "sampling_gap_at_ends_s": max(gap_around(series, start), gap_around(series, end)),
        }
    total_flight_cpu = sum(r["flight_cpu_s"] for r in rows.values())
    c = plant["counters"]
    return {
        "scenario": scenario,
        "controller": controller,
        "duration_s": duration_s,
        "faults_dropped": dropped,
        "faults_applied": plant["faults_applied"],
        "mode": "realtime x1" if realtime else "lockstep",
        "load_average_before": load_before,
        "load_average_after": load_average(),
        "realtime": paced if realtime else None,
        "answer_wait_ms": paced.get("answer_wait_ms"),
        "onboard_answer_latency_ms": paced.get("answer_latency_ms"),
        "onboard_frame_work_ms": paced.get("frame_work_ms"),
        "onboard_queued_frames": paced.get("queued_frames"),
        # how many paced frames went out how late (ms bins), the garbage collections of the
        # plant and the flight computer (hil/pacing.py) and their scheduling (--rt-priority)
        "lag_histogram": plant.get("lag_histogram"),
        "gc": {"plant": plant.get("gc"), "onboard": onboard.get("gc")},
        "scheduling": {"plant": plant.get("scheduling"), "onboard": onboard.get("scheduling")},
        "sim_time_s": plant["sim_time_s"],
        "wall_time_s": flight_wall,
        "real_time_factor": plant["real_time_factor"],
        "frames": plant["frames"],
        "wall_us_per_frame": flight_wall / plant["frames"] * 1e6 if plant["frames"] else None,
        "answers": c["answers"],
        "missing": c["missing"],
        "late": c["late"],
        "rejected": c["rejected"],
        "poll_s": poll_s,
        "clock_ticks_per_s": CLOCK_TICKS,
        "processes": rows,
        "flight_cpu_s_total": total_flight_cpu,
        "flight_share_of_wall_total": total_flight_cpu / flight_wall if flight_wall > 0
        else math.nan,
        "flight_idle_share_of_wall": max(0.0, 1.0 - total_flight_cpu / flight_wall)
        if flight_wall > 0 else math.nan,
    }


# --------------------------------------------------------------------------- report


def print_report(r: dict) -> None:
    m, b = r["machine"], r["loop"]
    print("hfv run benchmark: plant + flight computer + ground station as three processes")
    print(f"  machine   {m['platform']} ({m['machine']})")
    print(f"  cpu       {m['cpu']}; {m['cpu_count']} logical CPUs ({m['cpu_usable']} usable)"
          f"; load average {m['load_average']}")
    print(f"  software  {m['python']}, numpy {m['numpy']}, scipy {m['scipy']}, "
          f"pymavlink {m['pymavlink']}; {m['date_utc']}")
    dropped = (f"; {b['faults_dropped']} fault(s) at or after the end dropped"
               if b["faults_dropped"] else "")
    applied = ", ".join(f"{f['unit']} {f['type']} at {f['t_s']:g} s"
                        for f in b["faults_applied"]) or "none"
    print(f"\n1. lockstep MAVLink 2 over 127.0.0.1, default rates: scenario '{b['scenario']}' "
          f"cut to {b['duration_s']:g} s{dropped}; controller {b['controller']}; "
          f"faults applied: {applied}")
    print(f"  {b['sim_time_s']:.2f} s of simulation in {b['wall_time_s']:.2f} s of wall time "
          f"(plant loop, frame 0 to end): real-time factor {b['real_time_factor']:.2f}; "
          f"{b['wall_us_per_frame']:.0f} µs of wall time per 4 ms frame")
    print(f"  frames {b['frames']}, answers {b['answers']}, missing {b['missing']}, "
          f"late {b['late']}, rejected {b['rejected']}; load average before "
          f"{b['load_average_before']}, after {b['load_average_after']}")
    _print_latencies(b)
    during = f"--- during the flight ({b['wall_time_s']:.2f} s) ---"
    print(f"\n2. CPU time (user + system, all threads) per process; share = CPU s / wall s"
          f"\n  {'':<9}{during:>29}   {'------------- whole life -------------':>49}")
    print(f"  {'process':<9}{'CPU s':>9}{'share':>9}{'µs/frame':>11}   {'start-up':>9}"
          f"{'life s':>8}{'user s':>8}{'sys s':>8}{'share':>8}{'RSS MB':>8}")
    for name, p in b["processes"].items():
        print(f"  {name:<9}{p['flight_cpu_s']:>9.2f}{p['flight_share_of_wall']:>9.1%}"
              f"{p['flight_cpu_s_per_frame_us']:>11.0f}   {p['startup_cpu_s']:>9.2f}"
              f"{p['lifetime_s']:>8.2f}{p['lifetime_cpu_user_s']:>8.2f}"
              f"{p['lifetime_cpu_sys_s']:>8.2f}{p['lifetime_share_of_wall']:>8.1%}"
              f"{p['max_rss_mb']:>8.0f}")
    print(f"  {'all three':<9}{b['flight_cpu_s_total']:>9.2f}"
          f"{b['flight_share_of_wall_total']:>9.1%}")
    gap = max(p["sampling_gap_at_ends_s"] for p in b["processes"].values())
    print(f"  during the flight: /proc/<pid>/stat sampled every {b['poll_s']:g} s "
          f"(ticks of {1 / b['clock_ticks_per_s'] * 1e3:g} ms), interpolated at the flight's "
          f"ends (widest sampling gap there {gap * 1e3:.0f} ms); whole life: os.wait4 at exit."
          f"\n  start-up = CPU before frame 0 (imports, trim, waiting for the others); the "
          f"whole life includes it and the idle timeouts at the end (onboard 2 s, ground 3 s)")


def _ms(p: dict | None) -> str:
    if not p:
        return "n/a"
    return f"p50 {p['p50']:.3f} / p99 {p['p99']:.3f} / max {p['max']:.3f} ms"


def _print_latencies(b: dict) -> None:
    print(f"  plant: frame sent -> its answer taken   {_ms(b['answer_wait_ms'])}")
    print(f"  onboard: poll return -> answer sent      {_ms(b['onboard_answer_latency_ms'])}")
    print(f"  onboard: frame work after the answer     {_ms(b['onboard_frame_work_ms'])}; "
          f"frames queued behind the previous frame's work: {b['onboard_queued_frames']}")


def print_realtime(b: dict) -> None:
    rt = b["realtime"]
    dropped = (f"; {b['faults_dropped']} fault(s) at or after the end dropped"
               if b["faults_dropped"] else "")
    print(f"\n3. hfv run --realtime --speed 1: scenario '{b['scenario']}' set to "
          f"{b['duration_s']:g} s{dropped}; controller {b['controller']}; load average before "
          f"{b['load_average_before']}, after {b['load_average_after']}")
    print(f"  {rt['sim_time_s']:.2f} s of simulation in {rt['wall_time_s']:.2f} s of wall time; "
          f"missed frames (no answer by the next frame's time) {rt['missing_answers']} of "
          f"{rt['frames']}, late answers {rt['late_answers']}")
    print(f"  worst lag of a frame behind the wall clock {rt['worst_lag_s'] * 1e3:.3f} ms; "
          f"lag {_ms(rt.get('lag_ms'))}")
    if b.get("lag_histogram"):
        print("  frames by lag, ms: " + ", ".join(f"{k} {v}"
                                                   for k, v in b["lag_histogram"].items()))
    _print_latencies(b)
    for name in ("plant", "onboard"):
        g = (b.get("gc") or {}).get(name)
        if g:
            print(f"  {name}: scheduling {b['scheduling'][name]}; garbage collections in idle "
                  f"time by generation {g['idle_collections']}, the longest "
                  f"{g['longest_collection_ms']:.2f} ms, elsewhere {g['other_collections']}")
    print("  CPU during the flight: " + ", ".join(
        f"{name} {p['flight_share_of_wall']:.0%} ({p['flight_cpu_s_per_frame_us']:.0f} µs/frame)"
        for name, p in b["processes"].items()))


def _run_line(b: dict) -> dict:
    """One realtime flight in a line: missed frames, worst lag, load averages."""
    rt = b["realtime"]
    return {"missed": rt["missing_answers"], "frames": rt["frames"],
            "worst_lag_ms": rt["worst_lag_s"] * 1e3, "scheduling": b.get("scheduling"),
            "load_average_before": b["load_average_before"],
            "load_average_after": b["load_average_after"]}


# --------------------------------------------------------------------------- main


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python tools/bench_run.py",
                                description=__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--scenario", default="paper", help="scenario name or TOML path")
    p.add_argument("--controller", default="dt-mpsp", choices=CONTROLLER_NAMES)
    p.add_argument("--duration", type=float, default=10.0,
                   help="simulated seconds of the flight (default 10)")
    p.add_argument("--realtime-duration", type=float, default=60.0,
                   help="simulated seconds of the realtime x1 flight (default 60; 0: skip)")
    p.add_argument("--realtime-repeat", type=int, default=1, metavar="N",
                   help="fly the realtime x1 flight N times (default 1)")
    p.add_argument("--rt-priority", type=int, choices=range(100), default=0, metavar="N",
                   help="realtime flight: plant and flight computer under SCHED_FIFO "
                        "priority N (1-99; default 0: off)")
    p.add_argument("--ground-niceness", type=int, default=None,
                   help="how much nicer the ground station runs (default: hfv run's, "
                        "hfv.run.REALTIME_GROUND_NICENESS in realtime, 0 in lockstep)")
    p.add_argument("--poll", type=float, default=0.05,
                   help="seconds between /proc samples of the children (default 0.05)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not (math.isfinite(args.duration) and args.duration > 0):
        raise SystemExit("bench_run: --duration must be > 0")
    if not (math.isfinite(args.poll) and args.poll > 0):
        raise SystemExit("bench_run: --poll must be > 0")
    if not Path("/proc/self/stat").exists():
        raise SystemExit("bench_run: needs /proc (Linux) to sample the children's CPU time")
    if not args.json:
        print(f"[bench] flying {args.duration:g} s of '{args.scenario}' with {args.controller}"
              " as three processes ...", file=sys.stderr, flush=True)
    if not (math.isfinite(args.realtime_duration) and args.realtime_duration >= 0):
        raise SystemExit("bench_run: --realtime-duration must be >= 0")
    if args.realtime_repeat < 1:
        raise SystemExit("bench_run: --realtime-repeat must be >= 1")
    try:
        loop = bench(args.scenario, args.controller, args.duration, args.poll)
        realtime = None
        repeats = []
        for i in range(args.realtime_repeat if args.realtime_duration > 0 else 0):
            if not args.json:
                print(f"[bench] flying {args.realtime_duration:g} s of '{args.scenario}' with "
                      f"{args.controller}, realtime x1 ({i + 1} of {args.realtime_repeat}) ...",
                      file=sys.stderr, flush=True)
            repeats.append(bench(args.scenario, args.controller, args.realtime_duration,
                                 args.poll, realtime=True, ground_niceness=args.ground_niceness,
                                 rt_priority=args.rt_priority))
        realtime = repeats[0] if repeats else None
    except (ScenarioError, RunError, OSError) as exc:
        raise SystemExit(f"bench_run: {exc}") from None
    report = {"machine": machine(),
              "settings": {"scenario": args.scenario, "controller": args.controller,
                           "duration_s": args.duration, "poll_s": args.poll,
                           "realtime_duration_s": args.realtime_duration,
                           "realtime_repeat": args.realtime_repeat,
                           "rt_priority": args.rt_priority},
              "loop": loop, "realtime": realtime, "realtime_runs": [_run_line(r) for r in repeats],
              "load_average_end": load_average()}
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print_report(report)
        for r in repeats:
            print_realtime(r)
        if len(repeats) > 1:
            print(f"\nrealtime x1, {len(repeats)} flights:")
            for line in report["realtime_runs"]:
                print(f"  missed {line['missed']} of {line['frames']}, worst lag "
                      f"{line['worst_lag_ms']:.2f} ms; load average before "
                      f"{line['load_average_before']}, after {line['load_average_after']}")
        print(f"\nload average at the end {report['load_average_end']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
