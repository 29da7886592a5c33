"""Benchmark of the plant: model cost, frame cost, and the loopback real-time factor.

A benchmark, not a test: it measures and prints figures, it asserts nothing about speed.
Every figure is timed with ``time.perf_counter`` over repeated samples; the tables give the
median and the 90th/99th percentiles (and the mean where a throughput follows from it).

1. model: ``hil.dynamics.derivative`` and ``hil.dynamics.jacobians`` on one state and
   batched over a 30-step horizon (x of shape (30, 9)); µs per call and per state; and
   ``hil.dynamics.derivative_scalar`` (the plant's float form) on one state.
2. forms: the plant frame in its clear form (``Plant(fast=False)``: numpy arrays, the
   reference), its float form (``Plant(compiled=False)``: Python floats) and its compiled
   form (the default: the RK4 frame in a numba kernel), side by side in one run: three
   plants fly the same commands, and every frame times ``sense()``, ``step(cmd)`` and
   ``truth()`` of each, in turn, so a change of load hits all alike; the final states are
   compared (they must be equal, bit for bit).
3. frame, in-process: ``Plant.sense()`` + ``Plant.step(cmd)`` (one 4 ms frame = 2 RK4
   sub-steps) flying the scenario closed-loop with the minimal responder's controller (its
   cost is not counted); then the wire encode of each recorded frame
   (``wire.encode_sensor_frame`` + ``MavCodec(wire.PLANT).pack``). Real-time factor =
   frame period / cost.
4. loopback, lockstep: the plant (``python -m hil``) and the minimal responder
   (``python -m hfv.responder``) as two processes over 127.0.0.1 at the default rates,
   launched by ``hfv.demo.fly``; the real-time factor and counters of the plant's summary.
5. loopback, realtime: the same with ``--realtime --speed 1``; worst lag behind the wall
   clock and missing answers.

    python tools/bench_plant.py            # readable tables
    python tools/bench_plant.py --json     # one JSON object on stdout
    python tools/bench_plant.py --forms-only   # section 2 alone (clear vs fast frame)
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import gc
import json
import math
import os
import platform
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path

# Runnable as ``python tools/bench_plant.py`` even without the editable install: put the
# repository root on the path, for this process and for the plant/responder processes.
ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
    os.environ["PYTHONPATH"] = os.pathsep.join(
        p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)

import numpy as np  # noqa: E402

from hfv.demo import fly  # noqa: E402
from hfv.responder import TrimHoldController  # noqa: E402
from hil import dynamics, trim, wire  # noqa: E402
from hil.link import MavCodec  # noqa: E402
from hil.parameters import nominal  # noqa: E402
from hil.plant import Plant  # noqa: E402
from hil.scenario import ScenarioError, load_scenario  # noqa: E402

HORIZON = 30  # MPSP horizon of the batched model evaluations
SAMPLE_TARGET_S = 0.005  # each micro-benchmark sample runs the call for about this long


# --------------------------------------------------------------------------- statistics


def stats(samples_us) -> dict:
    """Median, p90, p99, mean, min, max and count of samples (µs)."""
    a = np.asarray(samples_us, dtype=float)
    p50, p90, p99 = np.percentile(a, [50, 90, 99])
    return {"median_us": float(p50), "p90_us": float(p90), "p99_us": float(p99),
            "mean_us": float(a.mean()), "min_us": float(a.min()), "max_us": float(a.max()),
            "n": int(a.size)}


def scaled(s: dict, factor: float) -> dict:
    """The same statistics divided by ``factor`` (per state of a batch)."""
    return {k: (v / factor if k.endswith("_us") else v) for k, v in s.items()}


def per_call_us(fn, samples: int) -> dict:
    """µs per call of ``fn()``: ``samples`` samples, each of ``number`` calls (calibrated so a
    sample lasts about SAMPLE_TARGET_S), garbage collector off as in ``timeit``."""
    for _ in range(3):  # warm-up
        fn()
    number = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        if time.perf_counter() - t0 >= SAMPLE_TARGET_S or number >= 1 << 20:
            break
        number *= 2
    out = []
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        for _ in range(samples):
            t0 = time.perf_counter()
            for _ in range(number):
                fn()
            out.append((time.perf_counter() - t0) / number * 1e6)
    finally:
        if gc_was_enabled:
            gc.enable()
    result = stats(out)
    result["calls_per_sample"] = number
    return result


# --------------------------------------------------------------------------- machine


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


def machine() -> dict:
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        usable = os.cpu_count()
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        load = None
    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "cpu_usable": usable,
        "load_average": load,
        "python": f"{platform.python_implementation()} {platform.python_version()}",
        "numpy": np.__version__,
        "scipy": _version("scipy"),
        "pymavlink": _version("pymavlink"),
        "timer": "time.perf_counter",
        "timer_resolution_s": time.get_clock_info("perf_counter").resolution,
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


# --------------------------------------------------------------------------- 1. model


def bench_model(scenario, samples: int) -> dict:
    vehicle = nominal()
    start = scenario.initial
    result = trim.trim(start.altitude_ft, start.speed_fps, vehicle)
    if not result.success:
        raise RuntimeError(f"no trim at {start.altitude_ft} ft, {start.speed_fps} ft/s")
    x, u = result.state, result.inputs
    rng = np.random.default_rng(0)  # a horizon of distinct states near trim
    xs = x + 1e-3 * np.abs(x).clip(1e-3) * rng.standard_normal((HORIZON, x.size))
    us = u + 1e-3 * rng.standard_normal((HORIZON, u.size))
    model = dynamics.scalar_model(vehicle)
    xl, phi, de = x.tolist(), float(u[0]), float(u[1])
    k, out = dynamics.scalar_model_array(model), np.empty(x.size)
    dynamics.derivative_compiled(x, phi, de, k, out)  # loaded before it is timed
    cases = [
        ("derivative_compiled", 1, lambda: dynamics.derivative_compiled(x, phi, de, k, out)),
        ("derivative_scalar", 1, lambda: dynamics.derivative_scalar(xl, phi, de, model)),
        ("derivative", 1, lambda: dynamics.derivative(0.0, x, u, vehicle)),
        ("derivative", HORIZON, lambda: dynamics.derivative(0.0, xs, us, vehicle)),
        ("jacobians", 1, lambda: dynamics.jacobians(x, u, vehicle)),
        ("jacobians", HORIZON, lambda: dynamics.jacobians(xs, us, vehicle)),
    ]
    rows = []
    for name, batch, fn in cases:
        call = per_call_us(fn, samples)
        rows.append({"function": f"dynamics.{name}", "states": batch,
                     "shape": [batch, x.size] if batch > 1 else [x.size],
                     "per_call": call, "per_state": scaled(call, batch)})
    return {"rows": rows}


# --------------------------------------------------------------------------- 2. forms


def bench_forms(scenario, duration_s: float | None) -> dict:
    """Clear and fast plant frames side by side (see the module docstring, section 2)."""
    if duration_s is not None:
        scenario = dataclasses.replace(scenario, duration_s=duration_s)
    plants = {"clear": Plant(scenario, fast=False),
              "float": Plant(scenario, fast=True, compiled=False),
              "fast": Plant(scenario, fast=True)}
    controller = TrimHoldController(scenario)
    times = {form: {"sense": [], "step": [], "truth": []} for form in plants}
    clock = time.perf_counter
    fast = plants["fast"]
    while not fast.finished:
        frames = {}
        for form, plant in plants.items():
            t0 = clock()
            frames[form] = plant.sense()
            t1 = clock()
            plant.truth()
            t2 = clock()
            times[form]["sense"].append(t1 - t0)
            times[form]["truth"].append(t2 - t1)
        command = controller.command(frames["fast"])  # not timed
        for form, plant in plants.items():
            t0 = clock()
            plant.step(command)
            times[form]["step"].append(clock() - t0)
    out: dict = {"scenario": scenario.name, "sim_time_s": fast.t_us * 1e-6,
                 "frames": fast.frame_index,
                 "final_states_equal": bool(np.array_equal(plants["clear"]._y, fast._y)
                                            and np.array_equal(plants["float"]._y, fast._y))}
    for form, parts in times.items():
        per = {part: np.asarray(v) * 1e6 for part, v in parts.items()}
        total = per["sense"] + per["step"] + per["truth"]
        out[form] = {**{part: stats(v) for part, v in per.items()}, "frame": stats(total)}
    out["speed_up_median"] = {part: out["clear"][part]["median_us"] / out["fast"][part][
        "median_us"] for part in ("sense", "step", "truth", "frame")}
    out["speed_up_median_vs_float"] = {
        part: out["float"][part]["median_us"] / out["fast"][part]["median_us"]
        for part in ("sense", "step", "truth", "frame")}
    try:
        out["load_average"] = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        out["load_average"] = None
    return out


def print_forms(fo: dict) -> None:
    print(_head(f"2. plant frame, clear vs float vs compiled form, side by side: scenario "
                f"'{fo['scenario']}', {fo['sim_time_s']:g} s = {fo['frames']} frames; load "
                f"average after {fo['load_average']}"))
    for part, label in (("sense", "sense()"), ("step", "step(cmd)"), ("truth", "truth()"),
                        ("frame", "sense + step + truth")):
        print(_row(f"{label:<22} clear (numpy)", fo["clear"][part]))
        print(_row(f"{'':<22} float (Python)", fo["float"][part]))
        print(_row(f"{'':<22} compiled (numba)", fo["fast"][part]))
    speed = ", ".join(f"{k} ×{v:.1f}" for k, v in fo["speed_up_median"].items())
    vs_float = ", ".join(f"{k} ×{v:.1f}" for k, v in fo["speed_up_median_vs_float"].items())
    print(f"  speed-up of the medians, compiled against clear: {speed}; against float: "
          f"{vs_float}; final states equal: {fo['final_states_equal']}")


# --------------------------------------------------------------------------- 3. frames


def bench_frames(scenario, duration_s: float | None, wire_passes: int) -> tuple[dict, dict]:
    """Fly the scenario in-process; time sense and step of each frame, then the wire encode
    of each recorded frame. Returns (frame results, wire results)."""
    if duration_s is not None:
        scenario = dataclasses.replace(scenario, duration_s=duration_s)
    plant = Plant(scenario)
    controller = TrimHoldController(scenario)
    fault_us = min((round(f.time_s * 1e6) for f in scenario.faults), default=None)
    sense_us, step_us, after_fault, frames = [], [], [], []
    while not plant.finished:
        t0 = time.perf_counter()
        frame = plant.sense()
        t1 = time.perf_counter()
        command = controller.command(frame)  # not timed: the flight computer's cost
        after_fault.append(fault_us is not None and plant.t_us >= fault_us)
        t2 = time.perf_counter()
        plant.step(command)
        t3 = time.perf_counter()
        sense_us.append((t1 - t0) * 1e6)
        step_us.append((t3 - t2) * 1e6)
        frames.append(frame)
    sense_us, step_us = np.array(sense_us), np.array(step_us)
    after_fault = np.array(after_fault)
    total_us = sense_us + step_us
    period_us = plant.frame_period_us
    final = plant.state
    frame_result = {
        "scenario": scenario.name,
        "sim_time_s": plant.t_us * 1e-6,
        "frame_period_us": period_us,
        "substeps": plant.substeps,
        "integrator_step_s": plant.dt,
        "frames": int(total_us.size),
        "fault_at_s": None if fault_us is None else fault_us * 1e-6,
        "final_state_finite": bool(np.all(np.isfinite(final))),
        "sense": stats(sense_us),
        "step": stats(step_us),
        "frame": stats(total_us),
    }
    if fault_us is not None and after_fault.any() and (~after_fault).any():
        frame_result["frame_before_fault"] = stats(total_us[~after_fault])
        frame_result["frame_after_fault"] = stats(total_us[after_fault])
    frame_result["real_time_factor_median"] = period_us / frame_result["frame"]["median_us"]
    frame_result["real_time_factor_mean"] = period_us / frame_result["frame"]["mean_us"]

    codec = MavCodec(wire.PLANT)
    encode_us = np.empty((wire_passes, len(frames)))
    pack_us = np.empty_like(encode_us)
    nbytes = np.empty(len(frames))
    nmessages = np.empty(len(frames))
    for p in range(wire_passes):
        for i, frame in enumerate(frames):
            t0 = time.perf_counter()
            messages = wire.encode_sensor_frame(frame)
            t1 = time.perf_counter()
            packets = [codec.pack(m) for m in messages]
            t2 = time.perf_counter()
            encode_us[p, i] = (t1 - t0) * 1e6
            pack_us[p, i] = (t2 - t1) * 1e6
            nbytes[i] = sum(len(b) for b in packets)
            nmessages[i] = len(messages)
    wire_us = encode_us + pack_us
    plant_and_wire = total_us + np.median(wire_us, axis=0)  # per frame, as the plant loop
    wire_result = {
        "frames": len(frames),
        "passes": wire_passes,
        "messages_per_frame_mean": float(nmessages.mean()),
        "bytes_per_frame_mean": float(nbytes.mean()),
        "bytes_per_frame_max": int(nbytes.max()),
        "encode": stats(encode_us.ravel()),
        "pack": stats(pack_us.ravel()),
        "encode_and_pack": stats(wire_us.ravel()),
        "frame_and_wire": stats(plant_and_wire),
    }
    wire_result["real_time_factor_median"] = period_us / wire_result["frame_and_wire"][
        "median_us"]
    wire_result["real_time_factor_mean"] = period_us / wire_result["frame_and_wire"]["mean_us"]
    return frame_result, wire_result


# --------------------------------------------------------------------------- 3./4. loopback


def _run_capturing_stderr(fn):
    """Run ``fn()`` with file descriptor 2 (inherited by the child processes) sent to a
    temporary file; return (result, captured text). On error the text is written out."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            result = fn()
        except BaseException:
            sys.stderr.flush()
            os.dup2(saved, 2)
            tmp.seek(0)
            sys.stderr.write(tmp.read().decode(errors="replace"))
            raise
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
        tmp.seek(0)
        return result, tmp.read().decode(errors="replace")


def _responder_counts(text: str) -> dict | None:
    """The responder's JSON counts line (it prints one to stderr at exit)."""
    for line in reversed(text.splitlines()):
        line = line.strip()
        if line.startswith("{"):
            with contextlib.suppress(ValueError):
                counts = json.loads(line)
                if isinstance(counts, dict) and "answers" in counts:
                    return counts
    return None


def loopback_run(scenario: str, duration_s: float, realtime: bool = False,
                 speed: float = 1.0) -> dict:
    args = ["--quiet", "--duration", f"{duration_s:g}"]
    if realtime:
        args += ["--realtime", "--speed", f"{speed:g}"]
        timeout = 60.0 + 3.0 * duration_s / speed
    else:
        timeout = 60.0 + 20.0 * duration_s
    with tempfile.TemporaryDirectory(prefix="bench_plant_") as tmp:
        summary, text = _run_capturing_stderr(
            lambda: fly(scenario, Path(tmp), timeout_s=timeout, extra_plant_args=args))
    c = summary["counters"]
    responder = _responder_counts(text)
    out = {
        "mode": f"realtime x{speed:g}" if realtime else "lockstep",
        "sim_time_s": summary["sim_time_s"],
        "wall_time_s": summary["wall_time_s"],
        "real_time_factor": summary["real_time_factor"],
        "frames": summary["frames"],
        "answers": c["answers"],
        "missing": c["missing"],
        "late": c["late"],
        "rejected": c["rejected"],
        "freewheel_frames": c["freewheel_frames"],
        "worst_lag_s": c["worst_lag_s"],
        "hil_link_dropped": sum(summary["hil_link"].get(k, 0) for k in
                                ("malformed", "bad_crc", "unknown_message", "not_mavlink2")),
        "responder": None if responder is None else {
            k: responder[k] for k in ("frames", "answers", "bad_frames") if k in responder},
        "notes": summary.get("notes", []),
    }
    if realtime:
        # realtime x speed should take sim/speed of wall time; much less means the plant did
        # not wait for the wall clock (reported, not asserted: this is a benchmark)
        out["expected_wall_time_s"] = summary["sim_time_s"] / speed
        out["paced_by_wall_clock"] = bool(
            summary["wall_time_s"] >= 0.9 * out["expected_wall_time_s"])
    return out


def bench_loopback(scenario: str, duration_s: float, repeat: int) -> dict:
    runs = [loopback_run(scenario, duration_s) for _ in range(repeat)]
    rtf = [r["real_time_factor"] for r in runs]
    us_per_frame = [r["wall_time_s"] / r["frames"] * 1e6 for r in runs if r["frames"]]
    return {
        "scenario": scenario,
        "duration_s": duration_s,
        "repeat": repeat,
        "runs": runs,
        "real_time_factor_median": float(np.median(rtf)),
        "real_time_factor_min": float(np.min(rtf)),
        "real_time_factor_max": float(np.max(rtf)),
        "wall_us_per_frame_median": float(np.median(us_per_frame)) if us_per_frame else None,
    }


# --------------------------------------------------------------------------- report


def _row(label: str, s: dict, width: int = 44) -> str:
    return (f"  {label:<{width}}{s['median_us']:>10.1f}{s['p90_us']:>10.1f}"
            f"{s['p99_us']:>10.1f}{s['mean_us']:>10.1f}{s['n']:>8d}")


def _head(title: str, width: int = 44) -> str:
    return (f"\n{title}\n  {'µs':<{width}}{'median':>10}{'p90':>10}{'p99':>10}{'mean':>10}"
            f"{'n':>8}")


def print_report(r: dict) -> None:
    m = r["machine"]
    print("hfv plant benchmark")
    print(f"  machine   {m['platform']} ({m['machine']})")
    print(f"  cpu       {m['cpu']}; {m['cpu_count']} logical CPUs ({m['cpu_usable']} usable)"
          f"; load average {m['load_average']}")
    print(f"  software  {m['python']}, numpy {m['numpy']}, scipy {m['scipy']}, "
          f"pymavlink {m['pymavlink']}")
    print(f"  timer     {m['timer']} (resolution {m['timer_resolution_s']:.0e} s), "
          f"{m['date_utc']}")

    model = r["model"]
    print(_head(f"1. model evaluation (per call; {r['settings']['samples']} samples, "
                "gc off)"))
    for row in model["rows"]:
        shape = "x" + str(tuple(row["shape"])).replace(",)", ")")
        print(_row(f"{row['function']} {shape}", row["per_call"]))
    print("  per state:")
    for row in model["rows"]:
        if row["states"] > 1:
            print(_row(f"{row['function']} {HORIZON}-step horizon, / state", row["per_state"]))

    f, w = r["frame"], r["wire"]
    if "forms" in r:
        print_forms(r["forms"])

    print(_head(f"3. plant frame in-process: scenario '{f['scenario']}', "
                f"{f['sim_time_s']:g} s = {f['frames']} frames of {f['frame_period_us'] / 1e3:g}"
                f" ms ({f['substeps']} RK4 sub-steps of {f['integrator_step_s'] * 1e3:g} ms)"))
    print(_row("Plant.sense()", f["sense"]))
    print(_row("Plant.step(cmd)", f["step"]))
    print(_row("sense + step (one frame)", f["frame"]))
    if "frame_before_fault" in f:
        print(_row(f"  frames before the fault (t < {f['fault_at_s']:g} s)",
                   f["frame_before_fault"]))
        print(_row("  frames after the fault", f["frame_after_fault"]))
    print(_row("wire.encode_sensor_frame", w["encode"]))
    print(_row("MavCodec(PLANT).pack, all messages", w["pack"]))
    print(_row("encode + pack (one frame)", w["encode_and_pack"]))
    print(_row("sense + step + encode + pack", w["frame_and_wire"]))
    print(f"  wire: {w['messages_per_frame_mean']:.2f} messages, "
          f"{w['bytes_per_frame_mean']:.1f} bytes per frame on average "
          f"(max {w['bytes_per_frame_max']}); {w['passes']} encode passes over the frames")
    print(f"  in-process real-time factor (frame period / cost): plant frame "
          f"{f['real_time_factor_median']:.2f} (median), {f['real_time_factor_mean']:.2f} "
          f"(mean); with wire encode {w['real_time_factor_median']:.2f} (median), "
          f"{w['real_time_factor_mean']:.2f} (mean)")
    if not f["final_state_finite"]:
        print("  WARNING: the in-process flight diverged (non-finite state)")

    def loop_table(runs):
        print(f"  {'run':<5}{'mode':<14}{'sim s':>7}{'wall s':>8}{'RTF':>8}{'frames':>8}"
              f"{'answers':>9}{'missing':>9}{'late':>6}{'reject':>8}{'freewh':>8}"
              f"{'worst lag s':>13}")
        for i, run in enumerate(runs, 1):
            print(f"  {i:<5}{run['mode']:<14}{run['sim_time_s']:>7.2f}{run['wall_time_s']:>8.2f}"
                  f"{run['real_time_factor']:>8.2f}{run['frames']:>8d}{run['answers']:>9d}"
                  f"{run['missing']:>9d}{run['late']:>6d}{run['rejected']:>8d}"
                  f"{run['freewheel_frames']:>8d}{run['worst_lag_s']:>13.4f}")
        for run in runs:
            for note in run["notes"]:
                print(f"  note: {note}")

    lb = r.get("loopback")
    if lb is not None:
        print(f"\n4. plant + minimal responder as processes, lockstep MAVLink 2 over 127.0.0.1"
              f" (scenario '{lb['scenario']}', {lb['duration_s']:g} s, default rates)")
        loop_table(lb["runs"])
        spread = ("" if lb["repeat"] == 1 else
                  f" (min {lb['real_time_factor_min']:.2f}, max {lb['real_time_factor_max']:.2f}"
                  f", {lb['repeat']} runs)")
        print(f"  lockstep real-time factor {lb['real_time_factor_median']:.2f}{spread}; "
              f"{lb['wall_us_per_frame_median']:.0f} µs of wall time per frame (median run)")
        print("  (freewheel frames, before the first answer, are paced by the wall clock)")
    rt = r.get("realtime")
    if rt is not None:
        print(f"\n5. the same, realtime mode ({rt['mode']}, {rt['sim_time_s']:g} s)")
        loop_table([rt])
        if not rt["paced_by_wall_clock"]:
            print(f"  NOTE: {rt['sim_time_s']:g} s of simulation took {rt['wall_time_s']:.2f} s"
                  f" of wall time, not {rt['expected_wall_time_s']:.2f} s: the plant did not "
                  "pace its frames by the wall clock, so worst_lag_s says nothing here")


# --------------------------------------------------------------------------- main


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python tools/bench_plant.py",
                                description=__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--scenario", default="paper", help="scenario name or TOML path")
    p.add_argument("--duration", type=float, default=10.0,
                   help="simulated seconds of each lockstep loopback run (default 10)")
    p.add_argument("--repeat", type=int, default=1,
                   help="number of lockstep loopback runs (default 1)")
    p.add_argument("--realtime-duration", type=float, default=3.0,
                   help="simulated seconds of the realtime run at speed 1 (0: skip; default 3)")
    p.add_argument("--inprocess-duration", type=float, default=None,
                   help="simulated seconds flown in-process (default: the whole scenario)")
    p.add_argument("--samples", type=int, default=50,
                   help="samples per model micro-benchmark (default 50)")
    p.add_argument("--wire-passes", type=int, default=3,
                   help="encode passes over the recorded frames (default 3)")
    p.add_argument("--no-loopback", action="store_true",
                   help="skip the process benchmarks (4 and 5)")
    p.add_argument("--forms-only", action="store_true",
                   help="run section 2 alone (clear vs fast plant frame)")
    p.add_argument("--forms-duration", type=float, default=10.0,
                   help="simulated seconds of section 2 (default 10)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    for name in ("duration", "realtime_duration"):
        value = getattr(args, name)
        if not math.isfinite(value) or value < 0:
            raise SystemExit(f"bench_plant: --{name.replace('_', '-')} must be >= 0")
    if args.repeat < 1 or args.samples < 2 or args.wire_passes < 1:
        raise SystemExit("bench_plant: --repeat, --wire-passes must be >= 1, --samples >= 2")
    if args.inprocess_duration is not None and not args.inprocess_duration > 0:
        raise SystemExit("bench_plant: --inprocess-duration must be > 0")

    def progress(text: str) -> None:
        if not args.json:
            print(f"[bench] {text}", file=sys.stderr, flush=True)

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        raise SystemExit(f"bench_plant: {exc}") from None
    report: dict = {
        "machine": machine(),
        "settings": {"scenario": args.scenario, "duration_s": args.duration,
                     "repeat": args.repeat, "realtime_duration_s": args.realtime_duration,
                     "inprocess_duration_s": args.inprocess_duration or scenario.duration_s,
                     "samples": args.samples, "wire_passes": args.wire_passes,
                     "horizon": HORIZON},
    }
    if args.forms_only:
        forms = bench_forms(scenario, args.forms_duration)
        if args.json:
            print(json.dumps({"machine": report["machine"], "forms": forms}, indent=2))
        else:
            print_forms(forms)
        return 0
    progress("1/5 model evaluation ...")
    report["model"] = bench_model(scenario, args.samples)
    progress("2/5 plant frame, clear vs fast form ...")
    report["forms"] = bench_forms(scenario, args.forms_duration)
    progress("3/5 plant frames in-process ...")
    report["frame"], report["wire"] = bench_frames(scenario, args.inprocess_duration,
                                                   args.wire_passes)
    if not args.no_loopback and args.duration > 0:
        progress(f"4/5 lockstep loopback, {args.repeat} x {args.duration:g} s ...")
        report["loopback"] = bench_loopback(args.scenario, args.duration, args.repeat)
    if not args.no_loopback and args.realtime_duration > 0:
        progress(f"5/5 realtime loopback, {args.realtime_duration:g} s ...")
        report["realtime"] = loopback_run(args.scenario, args.realtime_duration,
                                          realtime=True, speed=1.0)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print_report(report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
