"""Benchmark of ``hfv sim``: the in-process flight's real-time factor and where a frame goes.

A benchmark, not a test: it measures and prints figures, it asserts nothing about speed.
It flies a scenario (default ``paper``, 30 s) with one controller (default ``dt-mpsp``) by
:func:`hfv.sim.simulate`, exactly as ``hfv sim`` does, ``--repeats`` times, and reports

1. the loop's wall time (``wall_time_s`` of the summary: from the first frame to the last,
   start-up excluded) and the real-time factor = simulated time / loop time, median over the
   repeats; beside it the process's CPU time over the whole ``simulate`` call (start-up
   included, measured here so that every revision is measured alike: on a loaded machine it
   moves far less than the wall time) and, where the tree reports it, the loop's own CPU
   time (``cpu_time_s`` of the summary);
2. where a frame's CPU goes, µs per 4 ms frame (total over the flight / frames), from one
   extra instrumented flight: each named part's method is wrapped by a ``perf_counter``
   timer (the wrapper costs about 0.3 µs a call, so these sum to a little more than the
   loop). The parts do not nest: "twin feed" is the flight computer's reconstruction and
   ``DigitalTwin.add``, "twin solve" the 50 Hz solve, "MPSP" the controller's command;
   "rest of the loop" is the instrumented flight's loop time per frame less the parts.

``--ref REV`` measures the same thing on another revision in the same run (a temporary
``git worktree`` of REV, imported in a child process), alternating the two flight by flight
so both see the same machine load, and prints the ratio; ``--ref-tree PATH`` does the same
with an existing checkout (whose numba cache is compiled once, not in every run). The load
average is printed beside every figure: this machine is shared, so compare figures of one
run.

    python tools/bench_sim.py                       # this tree
    python tools/bench_sim.py --ref e856f27         # this tree against an older revision
    python tools/bench_sim.py --ref-tree /tmp/ref   # against a checkout already compiled
    python tools/bench_sim.py --json --repeats 5
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: (module, class, method, part name): the methods timed in the instrumented flight.
#: A method missing in a revision is skipped (older and newer trees differ).
PARTS = (
    ("hil.plant", "Plant", "step", "plant step"),
    ("hil.plant", "Plant", "sense", "plant sense"),
    ("hil.plant", "Plant", "sense_readings", "plant sense"),  # (hfv sim's form, later trees)
    ("hil.plant", "Plant", "truth", "plant truth"),
    ("onboard.estimator", "Estimator", "update", "estimator"),
    ("onboard.flight_computer", "FlightComputer", "_feed_twin", "twin feed"),
    ("onboard.twin", "DigitalTwin", "solve", "twin solve"),
    ("onboard.controllers", "Controller", "command", "MPSP (controller command)"),
    ("hil.link", "MavCodec", "pack", "MAVLink pack"),
    ("hil.link", "MavCodec", "unpack", "MAVLink unpack"),
    ("hil.sim_wire", "SimWire", "sensor_frame", "sim wire: sensor frame"),
    ("hil.sim_wire", "SimWire", "sensor_frame_of_readings", "sim wire: sensor frame"),
    ("hil.sim_wire", "SimWire", "actuator_command", "sim wire: command"),
)


def _worker(root: str, scenario_name: str, controller: str, profile: bool) -> dict:
    """One flight in this process, imported from ``root``; its figures as a dict."""
    sys.path.insert(0, root)
    import importlib

    # the in-process flight is hfv/sim.py since the CLI left tools/ (issue 13), tools/sim.py
    # in older trees: the reference's own, never this tree's
    module = "hfv.sim" if os.path.exists(os.path.join(root, "hfv", "sim.py")) else "tools.sim"
    simulate = importlib.import_module(module).simulate
    from hil.scenario import load_scenario

    totals: dict[str, float] = {}
    calls: dict[str, int] = {}
    if profile:
        for module, cls, method, name in PARTS:
            try:
                klass = getattr(importlib.import_module(module), cls, None)
            except ImportError:  # a module this revision does not have
                klass = None
            fn = getattr(klass, method, None) if klass is not None else None
            if fn is None:
                continue
            totals[name], calls[name] = 0.0, 0

            def timed(*args, _fn=fn, _name=name, **kwargs):
                t0 = time.perf_counter()
                try:
                    return _fn(*args, **kwargs)
                finally:
                    totals[_name] += time.perf_counter() - t0
                    calls[_name] += 1

            setattr(klass, method, timed)
    scenario = load_scenario(scenario_name)
    cpu0 = time.process_time()
    result = simulate(scenario, controller)
    call_cpu = time.process_time() - cpu0
    frames = round(result["sim_time_s"] / 0.004)
    out = {"wall_time_s": result["wall_time_s"], "cpu_time_s": result.get("cpu_time_s"),
           "call_cpu_time_s": call_cpu,
           "sim_time_s": result["sim_time_s"],
           "frames": frames, "after_fault": result.get("after_fault"),
           "mpsp_solve_ms": result["mpsp_solve_ms"], "load": os.getloadavg()[0]}
    if profile:
        out["parts_us_per_frame"] = {n: totals[n] / frames * 1e6 for n in totals}
        # what the loop spends outside the timed parts (hfv/sim.py itself, the flight
        # computer's own code, the timers' ~0.3 µs a call): the instrumented loop time less
        # the parts
        out["parts_us_per_frame"]["rest of the loop"] = (
            result["wall_time_s"] / frames * 1e6 - sum(out["parts_us_per_frame"].values()))
        out["calls"] = calls
    return out


def _run_child(root: Path, args, profile: bool) -> dict:
    code = ("import json, sys; sys.path.insert(0, sys.argv[1]); "
            "from tools_bench_sim_worker import _worker; "
            "print(json.dumps(_worker(sys.argv[1], sys.argv[2], sys.argv[3], "
            "sys.argv[4] == '1')))")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(root), str(_worker_dir())]))
    out = subprocess.run([sys.executable, "-c", code, str(root), args.scenario, args.controller,
                          "1" if profile else "0"], capture_output=True, text=True, env=env,
                         cwd=root, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"flight on {root} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


_WORKER_DIR: Path | None = None


def _worker_dir() -> Path:
    """A folder holding this file's worker under a name no revision has (so the child imports
    the worker from here and the project from the revision under test)."""
    global _WORKER_DIR
    if _WORKER_DIR is None:
        _WORKER_DIR = Path(tempfile.mkdtemp(prefix="bench_sim_"))
        (_WORKER_DIR / "tools_bench_sim_worker.py").write_text(Path(__file__).read_text())
    return _WORKER_DIR


@contextlib.contextmanager
def _revision(rev: str):
    """A temporary git worktree of ``rev``, removed afterwards."""
    path = Path(tempfile.mkdtemp(prefix="bench_ref_"))
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(path), rev],
                   check=True)
    try:
        yield path
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(path)],
                       check=False)


def _summary(runs: list[dict]) -> dict:
    walls = [r["wall_time_s"] for r in runs]
    wall = statistics.median(walls)
    cpus = [r["cpu_time_s"] for r in runs if r.get("cpu_time_s") is not None]
    return {"wall_time_s_median": wall, "wall_time_s_all": walls,
            "cpu_time_s_median": statistics.median(cpus) if cpus else None,
            "cpu_time_s_all": cpus,
            "call_cpu_time_s_median": statistics.median(r["call_cpu_time_s"] for r in runs),
            "real_time_factor": runs[0]["sim_time_s"] / wall,
            "load_during": [round(r["load"], 2) for r in runs],
            "mpsp_solve_ms": runs[-1]["mpsp_solve_ms"],
            "altitude_rms_after_m": (runs[-1]["after_fault"] or {}).get("altitude_error_rms_m")}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="paper")
    p.add_argument("--controller", default="dt-mpsp")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--ref", default=None, help="also measure this git revision, alternating")
    p.add_argument("--ref-tree", default=None, metavar="PATH",
                   help="also measure this existing checkout (e.g. a git worktree whose numba "
                        "cache is already compiled, so the run pays no compile), alternating")
    p.add_argument("--no-parts", action="store_true", help="skip the instrumented flight")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    if args.repeats < 1:
        p.error("--repeats must be >= 1")
    if args.ref and args.ref_tree:
        p.error("--ref and --ref-tree: one of them")

    trees = {"this tree": ROOT}
    with contextlib.ExitStack() as stack:
        if args.ref:
            trees[f"ref {args.ref}"] = stack.enter_context(_revision(args.ref))
        elif args.ref_tree:
            trees[f"ref {Path(args.ref_tree).name}"] = Path(args.ref_tree).resolve()
        runs: dict[str, list[dict]] = {k: [] for k in trees}
        parts: dict[str, dict] = {}
        load_start = os.getloadavg()
        for _ in range(args.repeats):
            for name, root in trees.items():
                runs[name].append(_run_child(root, args, profile=False))
        if not args.no_parts:
            for name, root in trees.items():
                parts[name] = _run_child(root, args, profile=True)
        load_end = os.getloadavg()
    result = {"scenario": args.scenario, "controller": args.controller,
              "repeats": args.repeats, "cpus": os.cpu_count(),
              "load_average_start": load_start, "load_average_end": load_end,
              "trees": {k: _summary(v) for k, v in runs.items()},
              "parts_us_per_frame": {k: v["parts_us_per_frame"] for k, v in parts.items()}}
    if args.ref or args.ref_tree:
        a, b = (result["trees"][k]["wall_time_s_median"] for k in trees)
        result["speedup_vs_ref"] = b / a
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    print(f"hfv sim {args.scenario} --controller {args.controller}: {args.repeats} flights "
          f"per tree; {os.cpu_count()} CPUs; load average {load_start[0]:.2f} at start, "
          f"{load_end[0]:.2f} at end")
    print(f"{'tree':<22} {'loop time (s)':>14} {'real-time factor':>17} {'loop CPU (s)':>13}"
          f" {'call CPU (s)':>13} {'MPSP p50/p99 (ms)':>19} {'h RMS after (m)':>16}")
    for name, s in result["trees"].items():
        m = s["mpsp_solve_ms"]
        cpu = s["cpu_time_s_median"]
        cpu_text = f"{cpu:>13.2f}" if cpu is not None else f"{'n/a':>13}"
        print(f"{name:<22} {s['wall_time_s_median']:>14.2f} {s['real_time_factor']:>16.1f}x"
              f" {cpu_text} {s['call_cpu_time_s_median']:>13.2f} {m['p50']:>9.3f}/{m['p99']:<9.3f}"
              f" {s['altitude_rms_after_m']:>16.4f}")
    if args.ref or args.ref_tree:
        print(f"speed-up against {args.ref or args.ref_tree}: {result['speedup_vs_ref']:.1f}x")
    if parts:
        names = list(dict.fromkeys(n for v in result["parts_us_per_frame"].values() for n in v))
        print("\nµs per 4 ms frame (one instrumented flight per tree)")
        print(f"{'part':<28}" + "".join(f"{k:>18}" for k in parts))
        for n in names:
            print(f"{n:<28}" + "".join(
                f"{result['parts_us_per_frame'][k].get(n, float('nan')):>18.0f}" for k in parts))
    return 0


if __name__ == "__main__":
    sys.exit(main())
