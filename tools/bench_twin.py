"""Benchmark of the digital twin (onboard/twin.py) in flight: solve and feed. Not a test.

It measures and prints; it asserts nothing. Times are per call (median, p90, p99, mean).

1. record: the paper's scenario flown in-process with dt-mpsp (``hfv.sim.simulate``, as
   ``hfv sim``), keeping what the flight computer hands its twin: the estimate and sensor frame
   of every trusted frame (the feed), the resets of untrusted frames, and the time of every
   50 Hz solve. Written to a pickle (``--record FILE`` to keep it, ``--replay FILE`` to reuse).
2. replay: a fresh ``FlightComputer`` is given the same frames in the same order;
   ``FlightComputer._feed_twin`` (centred Q̇, reconstruction, block average and
   ``DigitalTwin.add_sample``, 250 Hz) and ``DigitalTwin.solve`` (all three channels, 50 Hz) are
   timed call by call, in wall-clock time (``time.perf_counter``) and in this thread's CPU
   time (``time.thread_time``: what a loaded machine's preemptions do not inflate).
   "per channel" is the solve time / 3.
3. with ``--reference DIR`` (e.g. a checkout of an older commit,
   ``git worktree add /tmp/ref-twin e856f27``), the replay also runs on DIR's code in a
   subprocess, alternating with this tree's ``--rounds`` times, and the two replays'
   estimates are compared: bit for bit (every value, σ and flag of every solve), and, as the
   compiled twin agrees with the numpy one to rounding only, by the largest |Δθ|/σ and Δσ/σ
   and whether every informative flag and change report is the same.

    python tools/bench_twin.py                              # record + replay, this tree
    python tools/bench_twin.py --reference /tmp/ref-twin    # old vs new in one run
    python tools/bench_twin.py --json
"""

from __future__ import annotations

import argparse
import gc
import hashlib
import json
import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _use_root(root: Path) -> None:
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))


def record(path: Path) -> None:
    """Fly the paper scenario (dt-mpsp) and pickle what the twin was handed."""
    _use_root(ROOT)
    from hfv.sim import simulate
    from hil.scenario import load_scenario
    from onboard import flight_computer as fcm

    events: list = []
    feed, control = fcm.FlightComputer._feed_twin, fcm.FlightComputer._control

    def feed_rec(self, est, frame):
        events.append(("feed", est, frame))
        return feed(self, est, frame)

    def control_rec(self, est, trusted):
        if len(self.twin):
            events.append(("solve", est.t_us * 1e-6))
        return control(self, est, trusted)

    step = fcm.FlightComputer.step

    def step_rec(self, frame):
        n = len(events)
        answer = step(self, frame)
        if not any(e[0] == "feed" for e in events[n:]):  # untrusted: the feed was reset
            events.insert(n, ("reset",))
        return answer

    fcm.FlightComputer._feed_twin, fcm.FlightComputer._control = feed_rec, control_rec
    fcm.FlightComputer.step = step_rec
    try:
        simulate(load_scenario("paper"), "dt-mpsp")
    finally:
        fcm.FlightComputer._feed_twin, fcm.FlightComputer._control = feed, control
        fcm.FlightComputer.step = step
    path.write_bytes(pickle.dumps(events, protocol=pickle.HIGHEST_PROTOCOL))


def replay(path: Path, root: Path) -> dict:
    """Feed and solve a fresh flight computer's twin with the recorded events; time each."""
    _use_root(root)
    from hil.mission import Mission
    from hil.parameters import nominal
    from hil.scenario import load_scenario
    from onboard.flight_computer import FlightComputer, FlightComputerConfig

    events = pickle.loads(path.read_bytes())
    computer = FlightComputer(Mission.of(load_scenario("paper")), FlightComputerConfig(),
                              vehicle=nominal())
    feed_s, solve_s, feed_cpu, solve_cpu, solves = [], [], [], [], []
    digest = hashlib.sha256()
    clock, cpu = time.perf_counter, time.thread_time
    enabled = gc.isenabled()
    gc.disable()
    try:
        for event in events:
            if event[0] == "feed":
                c0, t0 = cpu(), clock()
                computer._feed_twin(event[1], event[2])
                t1, c1 = clock(), cpu()
                feed_s.append(t1 - t0)
                feed_cpu.append(c1 - c0)
            elif event[0] == "reset":
                computer._centre.reset()
                computer._block = []
            else:
                c0, t0 = cpu(), clock()
                est = computer.twin.solve(event[1])
                t1, c1 = clock(), cpu()
                solve_s.append(t1 - t0)
                solve_cpu.append(c1 - c0)
                names = sorted(est.values)
                solves.append(([est.values[n] for n in names], [est.sigmas[n] for n in names],
                               sorted(est.informative.items()), est.change_detected))
                digest.update(repr((est.t, sorted(est.values.items()),
                                    sorted(est.sigmas.items()),
                                    sorted(est.ls_sigmas.items()),
                                    sorted(est.informative.items()),
                                    sorted(est.variance_ratio.items()),
                                    sorted(est.min_information.items()),
                                    sorted(est.condition.items()),
                                    sorted(est.noise_sigma.items()),
                                    sorted(est.reasons.items()), est.samples_used,
                                    est.change_detected)).encode())
    finally:
        if enabled:
            gc.enable()
    changes = [(e.t_detected, e.t_onset, e.channel) for e in computer.twin.changes]
    digest.update(repr(changes).encode())
    return {"feed_s": feed_s, "solve_s": solve_s, "feed_cpu_s": feed_cpu,
            "solve_cpu_s": solve_cpu, "digest": digest.hexdigest(),
            "changes": changes, "solves": solves}


def _stats_us(samples_s) -> dict:
    import numpy as np

    a = np.asarray(samples_s, dtype=float) * 1e6
    p50, p90, p99 = np.percentile(a, [50, 90, 99])
    return {"median_us": float(p50), "p90_us": float(p90), "p99_us": float(p99),
            "max_us": float(a.max()), "mean_us": float(a.mean()), "n": int(a.size)}


def _agreement(this: list, reference: list) -> dict:
    """How far this tree's estimates are from the reference's, solve by solve: the largest
    |Δθ| in units of the reference's posterior σ, the largest relative Δσ, and whether every
    informative flag and change report is the same."""
    dtheta = dsigma = 0.0
    same = len(this) == len(reference)
    for (va, sa, fa, ca), (vb, sb, fb, cb) in zip(this, reference, strict=False):
        for x, y, s in zip(va, vb, sb, strict=True):
            dtheta = max(dtheta, abs(x - y) / s)
        for x, y in zip(sa, sb, strict=True):
            dsigma = max(dsigma, abs(x - y) / y)
        same = same and [list(f) for f in fa] == [list(f) for f in fb] and ca == cb
    return {"max_dtheta_over_sigma": dtheta, "max_sigma_rel": dsigma, "same_flags": same}


def _child(path: Path, root: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(root))
    out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--replay", str(path),
                          "--child", str(root)], env=env, check=True, capture_output=True,
                         text=True)
    return json.loads(out.stdout)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--record", type=Path, help="record the flight into FILE and keep it")
    parser.add_argument("--replay", type=Path, help="replay FILE (recorded before)")
    parser.add_argument("--reference", type=Path, help="also replay on the code in DIR")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--child", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child is not None:
        r = replay(args.replay, args.child)
        print(json.dumps(r))
        return 0
    _use_root(ROOT)
    from tools.bench_plant import machine

    tmp = None
    path = args.replay or args.record
    if path is None or not path.exists():
        if path is None:
            tmp = tempfile.NamedTemporaryFile(suffix=".pkl", delete=False)
            path = Path(tmp.name)
        record(path)
    trees = {"this": ROOT}
    if args.reference is not None:
        trees["reference"] = args.reference.resolve()
    runs: dict[str, list] = {k: [] for k in trees}
    load_before = os.getloadavg()
    for _ in range(args.rounds):
        for name, root in trees.items():
            runs[name].append(_child(path, root))
    load_after = os.getloadavg()
    if tmp is not None:
        path.unlink()
    result = {"machine": machine(), "load_average_before": [round(x, 2) for x in load_before],
              "load_average_after": [round(x, 2) for x in load_after], "rounds": args.rounds,
              "trees": {k: str(v) for k, v in trees.items()}}
    for name, rs in runs.items():
        result[name] = {"digest": rs[0]["digest"], "changes": rs[0]["changes"]}
        for clock, suffix in (("wall", ""), ("cpu", "_cpu")):
            solve = [s for r in rs for s in r["solve" + suffix + "_s"]]
            feed = [s for r in rs for s in r["feed" + suffix + "_s"]]
            result[name][clock] = {"solve": _stats_us(solve),
                                   "solve_per_channel": _stats_us([s / 3 for s in solve]),
                                   "feed_per_frame": _stats_us(feed)}
    if "reference" in runs:
        result["identical_estimates"] = result["this"]["digest"] == \
            result["reference"]["digest"]
        result["agreement"] = _agreement(runs["this"][0]["solves"],
                                         runs["reference"][0]["solves"])
        result["same_changes"] = result["this"]["changes"] == result["reference"]["changes"]
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"load average {result['load_average_before']} -> {result['load_average_after']}, "
          f"{args.rounds} rounds")
    print(f"{'clock':5s} {'tree':10s} {'part':18s} {'median µs':>10s} {'p90 µs':>9s} "
          f"{'p99 µs':>9s} {'mean µs':>9s} {'n':>7s}")
    for clock in ("wall", "cpu"):
        for name in runs:
            for part in ("solve", "solve_per_channel", "feed_per_frame"):
                s = result[name][clock][part]
                print(f"{clock:5s} {name:10s} {part:18s} {s['median_us']:10.1f} "
                      f"{s['p90_us']:9.1f} {s['p99_us']:9.1f} {s['mean_us']:9.1f} "
                      f"{s['n']:7d}")
    if "reference" in runs:
        a = result["agreement"]
        print(f"estimates bit-identical to the reference: {result['identical_estimates']}; "
              f"max |Δθ|/σ {a['max_dtheta_over_sigma']:.2g}, max σ rel. diff "
              f"{a['max_sigma_rel']:.2g}, informative flags and change reports identical: "
              f"{a['same_flags']}, same detected changes: {result['same_changes']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
