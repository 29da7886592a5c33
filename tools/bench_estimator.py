"""Estimator cost per 4 ms frame: the recorded frames of one flight replayed through the
estimator of this checkout and, if given, a reference version of ``onboard/estimator.py``
(loaded under another module name), alternately in one run.

    python tools/bench_estimator.py                       # record (or reuse) frames, time
    python tools/bench_estimator.py --reference /tmp/ref-est/onboard/estimator.py
    python tools/bench_estimator.py --sim --reference /tmp/ref-est/onboard/estimator.py

The frames are the :class:`hil.measurements.SensorFrame` objects that the flight computer of
a ``hfv.sim.simulate`` flight (paper scenario, dt-mpsp) received, after the MAVLink codec;
they are pickled to ``--frames`` (default /tmp/hfv_estimator_frames.pkl) on the first run.
Each repetition replays the whole flight through a fresh :class:`onboard.estimator.Estimator`
and times every ``update`` call (CPU time, ``time.thread_time_ns``, so that other processes
on the 2 cores inflate it less than wall time), after a warm-up pass over the first 500
frames (imports, caches and the compiled kernels loaded or compiled); the figures are the median and
99th percentile over all frames of all repetitions, with the load average beside them. With a
reference, the estimates of both are compared field by field (bit-for-bit, and if they
differ, the largest relative difference).

With ``--sim`` the estimator is timed where it runs: whole ``hfv.sim.simulate`` flights
(paper, dt-mpsp), each version's :class:`Estimator` in turn put into the flight computer,
alternately, every ``update`` call timed in CPU time as above; the flights' summaries
(final state, tracking, twin) are compared between the versions. Between the other work
of a frame the estimator runs with colder caches than in the replay loop, so these figures
are higher.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import os
import pickle
import sys
import time

import numpy as np


def record_frames(path: str) -> list:
    """Fly the paper scenario (dt-mpsp) and keep every frame the estimator receives."""
    from hfv import sim
    from hil.scenario import load_scenario
    from onboard import estimator

    frames = []
    original = estimator.Estimator.update

    def update(self, frame):
        frames.append(frame)
        return original(self, frame)

    estimator.Estimator.update = update
    try:
        sim.simulate(load_scenario("paper"), "dt-mpsp")
    finally:
        estimator.Estimator.update = original
    with open(path, "wb") as f:
        pickle.dump(frames, f)
    return frames


def load_module(path: str, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def replay(module, frames) -> tuple[np.ndarray, list]:
    """(per-frame ns, estimates) of one pass over the flight."""
    est = module.Estimator()
    update = est.update
    clock = time.thread_time_ns  # CPU time of this thread: less sensitive to load
    times = np.empty(len(frames))
    out = []
    for i, frame in enumerate(frames):
        t0 = clock()
        e = update(frame)
        times[i] = clock() - t0
        out.append(e)
    return times, out


def fly(module) -> tuple[np.ndarray, dict]:
    """(per-frame ns of ``update``, summary) of one ``hfv sim`` flight with ``module``'s
    Estimator in the flight computer."""
    from hfv import sim
    from hil.scenario import load_scenario
    from onboard import flight_computer

    clock = time.thread_time_ns
    times = []

    class Timed(module.Estimator):
        def update(self, frame):
            t0 = clock()
            e = module.Estimator.update(self, frame)
            times.append(clock() - t0)
            return e

    original = flight_computer.Estimator
    flight_computer.Estimator = Timed
    try:
        summary = sim.simulate(load_scenario("paper"), "dt-mpsp")
    finally:
        flight_computer.Estimator = original
    return np.array(times, dtype=float), summary


def main_sim(versions: dict, repeats: int) -> None:
    print(f"hfv sim paper dt-mpsp, {repeats} flights per version; load average before "
          f"{os.getloadavg()}")
    times = {name: [] for name in versions}
    summaries = {}
    for _ in range(repeats):
        for name, module in versions.items():
            t, summary = fly(module)
            times[name].append(t)
            summaries[name] = summary
            print(f"  {name:>9}: loop {summary['wall_time_s']:.2f} s, estimator "
                  f"{t.mean() * 1e-3:.1f} us mean per frame; load {os.getloadavg()[0]:.2f}")
    for name, t in times.items():
        t = np.concatenate(t) * 1e-3
        print(f"{name:>9}: {np.median(t):7.1f} µs median, {np.percentile(t, 99):7.1f} µs p99, "
              f"{t.mean():7.1f} µs mean per frame (CPU time, in the flight)")
    if len(summaries) == 2:
        a, b = summaries.values()
        keys = [k for k in a if k not in ("wall_time_s", "cpu_time_s", "mpsp_solve_ms")]
        differing = [k for k in keys if a[k] != b.get(k)]
        print(f"flight summaries differing between the versions: {differing or 'none'}")
    print(f"load average after {os.getloadavg()}")


def same(a, b) -> bool:
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            if not np.array_equal(x, y):
                return False
        elif int(x) != int(y) if f.name == "flags" else x != y:
            return False
    return True


def deviation(a, b) -> tuple[float, bool]:
    """(largest |a − b| over the numeric fields, each relative to the field's largest
    magnitude (a covariance to its largest entry), and whether flags and time are equal)."""
    worst = 0.0
    for f in dataclasses.fields(a):
        if f.name in ("flags", "t_us"):
            continue
        x = np.asarray(getattr(a, f.name), dtype=float)
        y = np.asarray(getattr(b, f.name), dtype=float)
        scale = max(float(np.max(np.abs(x))), float(np.max(np.abs(y))), 1e-300)
        worst = max(worst, float(np.max(np.abs(x - y))) / scale)
    return worst, int(a.flags) == int(b.flags) and a.t_us == b.t_us


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", default="/tmp/hfv_estimator_frames.pkl")
    parser.add_argument("--reference", help="path of a reference onboard/estimator.py")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--sim", action="store_true",
                        help="time the estimator inside hfv sim flights instead")
    args = parser.parse_args()
    if args.sim:
        from onboard import estimator as current

        versions = {"current": current}
        if args.reference:
            versions = {"reference": load_module(args.reference, "estimator_reference"),
                        **versions}
        main_sim(versions, args.repeats)
        return

    if os.path.exists(args.frames):
        with open(args.frames, "rb") as f:
            frames = pickle.load(f)
    else:
        frames = record_frames(args.frames)
    from onboard import estimator as current

    versions = {"current": current}
    if args.reference:
        versions = {"reference": load_module(args.reference, "estimator_reference"), **versions}
    times = {name: [] for name in versions}
    outputs = {}
    for module in versions.values():  # warm-up: imports, caches, compiled kernels
        replay(module, frames[:500])
    print(f"{len(frames)} frames; load average before {os.getloadavg()}")
    for _ in range(args.repeats):
        for name, module in versions.items():
            t, out = replay(module, frames)
            times[name].append(t)
            outputs[name] = out
    # 250 Hz frames (IMU, actuators) and the 50 Hz ones that also carry nav and air data
    slow = np.array([f.nav is not None or f.air is not None for f in frames] * args.repeats)
    for name, t in times.items():
        t = np.concatenate(t) * 1e-3
        print(f"{name:>9}: {np.median(t):7.1f} µs median, {np.percentile(t, 99):7.1f} µs p99, "
              f"{t.mean():7.1f} µs mean per frame (250 Hz-only frames {np.median(t[~slow]):.1f}"
              f" median, {t[~slow].mean():.1f} mean; nav/air frames {np.median(t[slow]):.1f}"
              f" median, {t[slow].mean():.1f} mean)")
    if args.reference:
        pairs = zip(outputs["reference"], outputs["current"], strict=True)
        pairs = list(pairs)
        mismatch = sum(not same(a, b) for a, b in pairs)
        print(f"estimates differing from the reference: {mismatch} of {len(frames)}")
        if mismatch:
            devs = [deviation(a, b) for a, b in pairs]
            print(f"  largest relative difference {max(d for d, _ in devs):.2e}; "
                  f"frames whose flags or time differ: {sum(not ok for _, ok in devs)}")
    print(f"load average after {os.getloadavg()}")


if __name__ == "__main__":
    main()
