"""Benchmark of MPSP (onboard/mpsp.py): the cost of one warm-started update. Not a test.

It measures and prints; it asserts nothing. Times are ``time.perf_counter`` wall-clock
intervals; tables give the median, p90, p99 and max.

1. parts: the pieces of one update on a 30-step horizon, µs per call: the float RK4
   propagation, the same propagation through ``hil.dynamics.derivative`` step by step (what
   DESIGN §2 measured at 28 ms for a whole update), the continuous Jacobians of all 30 × 4
   RK4 stages in ONE batched ``hil.dynamics.jacobians`` call, the discrete Jacobians (chain
   rule through RK4), the backward recursion of the sensitivities, the static update; and
   the flight computer's elevator-delay compensation (the state predicted 32 ms ahead).
2. at trim: ``Mpsp.solve`` warm-started from its previous plan shifted by one 20 ms control
   period, constant reference (one iteration, 30 steps, control points at 2 and 3 s), with
   and without the verifying second propagation (``MpspConfig.verify``), and with an
   augmented twin model (the pitch-damping term that ``hfv analyze`` found, as a
   ``ModelIncrement``).
3. in flight: the paper's scenario in-process (true states, sensors off; the 20 s flight with
   the Table 1 damage at 10 s), one ``Controller.command`` every 20 ms for nominal-mpsp and
   oracle-mpsp; the time of each solve, over the whole flight, the commanded step (0–2 s,
   where the bounds make the problem infeasible and the constraints are relaxed), steady
   tracking (3–9.5 s) and around the fault (9.5–12.5 s). The plant's own cost is not counted.

The control period is 20 ms; DESIGN §2 reports 2.4 ms for a batched numpy MPSP update and
13 ms median / 37 ms worst for CasADi + IPOPT.

    python tools/bench_mpsp.py            # readable tables
    python tools/bench_mpsp.py --json     # one JSON object on stdout
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from hil import trim  # noqa: E402
from hil.measurements import ActuatorCommand  # noqa: E402
from hil.mission import Mission  # noqa: E402
from hil.parameters import nominal  # noqa: E402
from hil.plant import Plant  # noqa: E402
from hil.scenario import load_scenario  # noqa: E402
from hil.sensors import SensorConfig  # noqa: E402
from onboard import mpsp  # noqa: E402
from onboard.controllers import make_controller  # noqa: E402
from onboard.twin import ModelIncrement, Term  # noqa: E402
from tools.bench_plant import machine  # noqa: E402

CONTROL_PERIOD_S = 0.02
PLANT_FRAMES_PER_COMMAND = 5
DESIGN_BATCHED_MS = 2.4
DESIGN_STEP_BY_STEP_MS = 28.0


def stats_ms(samples_s) -> dict:
    a = np.asarray(samples_s, dtype=float) * 1e3
    p50, p90, p99 = np.percentile(a, [50, 90, 99])
    return {"median_ms": float(p50), "p90_ms": float(p90), "p99_ms": float(p99),
            "max_ms": float(a.max()), "mean_ms": float(a.mean()), "n": int(a.size)}


def per_call_us(fn, repeats: int) -> dict:
    for _ in range(3):
        fn()
    out = []
    enabled = gc.isenabled()
    gc.disable()
    try:
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            out.append(time.perf_counter() - t0)
    finally:
        if enabled:
            gc.enable()
    s = stats_ms(out)
    return {"median_us": s["median_ms"] * 1e3, "p99_us": s["p99_ms"] * 1e3, "n": s["n"]}


# --------------------------------------------------------------------------- 1. parts


def bench_parts(repeats: int) -> dict:
    vehicle = nominal()
    point = trim.trim(85_000.0, 7702.08, vehicle)
    loop = mpsp.design_inner_loop(vehicle)
    model = mpsp.StabilisedModel(vehicle, loop)
    rng = np.random.default_rng(0)
    controls = np.tile(point.inputs, (mpsp.DEFAULT_STEPS, 1)) \
        + 1e-3 * rng.standard_normal((mpsp.DEFAULT_STEPS, 2))
    x0 = point.state[:5]
    pred = model.propagate(x0, controls)
    phi, gamma = model.discrete_jacobians(pred, controls)
    solver = mpsp.Mpsp(loop, point.inputs)
    paths = solver.path_constraints(loop)
    outputs = [(k, mpsp.OUTPUT_MATRIX) for k in mpsp.DEFAULT_CONTROL_POINTS]
    outputs += [(k, np.array([p.state_row for p in paths])) for k in range(1, 30)]
    sens = mpsp.sensitivities(phi, gamma, outputs).reshape(-1, 60)
    g = sens[:4]
    residual = g @ controls.ravel()
    winv = np.tile([0.05**2, math.radians(0.5) ** 2], 30)
    lower, upper = np.tile([0.0, -0.52], 30), np.tile([1.2, 0.52], 30)
    rows = {
        "propagate (float RK4, 30 steps)": lambda: model.propagate(x0, controls),
        "propagate through hil.dynamics.derivative, step by step":
            lambda: model.propagate_numpy(x0, controls),
        "continuous Jacobians, 30x4 stages, one batched call":
            lambda: model.jacobians(pred.stages, controls[:, None, :]),
        "discrete Jacobians (incl. the batched call)":
            lambda: model.discrete_jacobians(pred, controls),
        "backward recursion (2 control points + 29 path rows)":
            lambda: mpsp.sensitivities(phi, gamma, outputs),
        "static update (A_lambda, lambda, eq. 32, bounds)":
            lambda: mpsp.static_update(g, residual, np.tile(point.inputs, 30), winv,
                                       lower, upper),
        "delay compensation: 32 ms ahead (8 RK4 steps of 4 ms)":
            lambda: mpsp.predict_through_committed(x0, vehicle, 0.004,
                                                   [point.inputs[1]] * 8, [point.inputs[0]] * 8),
    }
    out = {}
    for name, fn in rows.items():
        n = max(20, repeats // 20) if "hil.dynamics.derivative" in name else repeats
        out[name] = per_call_us(fn, n)
    return out


# --------------------------------------------------------------------------- 2. at trim


def bench_trim(repeats: int) -> dict:
    vehicle = nominal()
    point = trim.trim(85_000.0, 7702.08, vehicle)
    loop = mpsp.design_inner_loop(vehicle)
    reference = np.array([85_000.0, 7702.08])
    # an augmented twin model: C_M += C_M,q q̂ with the value hfv analyze found on the
    # pitch_damping flight (docs/models/pitch_damping.toml: −957 from its analysis in session 2,
    # −964 ± 13 now; the benchmark keeps −957)
    damping = ModelIncrement([(2, Term("qhat"), -957.0)], vehicle)
    out = {}
    for label, verify, increment in (("update", False, None), ("verify", True, None),
                                     ("update, augmented model (+ C_M,q q̂)", False, damping)):
        solver = mpsp.Mpsp(loop, point.inputs, mpsp.MpspConfig(verify=verify))
        solver.solve(point.state, 0.0, reference, vehicle, increment=increment)  # cold start
        samples = []
        t = 0.0
        enabled = gc.isenabled()
        gc.disable()
        try:
            for _ in range(repeats):
                t += CONTROL_PERIOD_S
                t0 = time.perf_counter()
                result = solver.solve(point.state, t, reference, vehicle, increment=increment)
                samples.append(time.perf_counter() - t0)
                if not result.success or result.iterations != 1:
                    raise RuntimeError(f"unexpected solve at trim: {result.message}")
        finally:
            if enabled:
                gc.enable()
        out[label] = stats_ms(samples)
    return out


# --------------------------------------------------------------------------- 3. in flight


def bench_flight(duration_s: float) -> dict:
    base = load_scenario("paper")
    scenario = dataclasses.replace(base, sensors=SensorConfig(enabled=False),
                                   duration_s=duration_s)
    mission = Mission.of(scenario)
    fault_s = min((f.time_s for f in scenario.faults), default=None)
    published = nominal()
    damaged = published.with_aero(published.aero.scaled(0.6))
    windows = {"all": (0.0, math.inf), "commanded step 0-2 s": (0.0, 2.0),
               "steady 3-9.5 s": (3.0, 9.5), "around the fault 9.5-12.5 s": (9.5, 12.5)}
    out = {}
    for name in ("nominal-mpsp", "oracle-mpsp"):
        kwargs = {"true_vehicle": damaged, "fault_time_s": fault_s} \
            if name == "oracle-mpsp" else {}
        controller = make_controller(name, **kwargs)
        plant = Plant(scenario)
        times, samples, relaxed, failures, iterations = [], [], 0, 0, []
        while not plant.finished:
            t = plant.t_us * 1e-6
            x = plant.state
            t0 = time.perf_counter()
            phi, elevator, info = controller.command(x, t, mission)
            samples.append(time.perf_counter() - t0)
            times.append(t)
            relaxed += info["relaxed"]
            failures += not info["success"]
            iterations.append(info["iterations"])
            for _ in range(PLANT_FRAMES_PER_COMMAND):
                plant.step(ActuatorCommand(plant.t_us, phi, elevator))
        times, samples = np.array(times), np.array(samples)
        row = {w: stats_ms(samples[(times >= lo) & (times < hi)])
               for w, (lo, hi) in windows.items() if np.any((times >= lo) & (times < hi))}
        row["relaxed_solves"] = int(relaxed)
        row["failed_solves"] = int(failures)
        row["cold_start_ms"] = float(samples[0] * 1e3)
        row["over_control_period"] = int(np.sum(samples > CONTROL_PERIOD_S))
        out[name] = row
    return out


# --------------------------------------------------------------------------- main


def _print(result: dict) -> None:
    m = result["machine"]
    print(f"MPSP benchmark  ({m['cpu']}, {m['cpu_count']} CPUs, load {m['load_average']}, "
          f"Python {m['python']}, numpy {m['numpy']})")
    print("\n1. parts of one update (30 steps), µs per call")
    for name, s in result["parts"].items():
        print(f"   {name:58s} median {s['median_us']:8.1f}   p99 {s['p99_us']:8.1f}")
    print("\n2. one warm-started update at trim (1 iteration, 30 steps), ms")
    for name, s in result["trim"].items():
        label = {"update": "update (one propagation)",
                 "verify": "update + verifying propagation"}.get(name, name)
        print(f"   {label:40s} median {s['median_ms']:6.3f}  p90 {s['p90_ms']:6.3f}  "
              f"p99 {s['p99_ms']:6.3f}  max {s['max_ms']:6.3f}  (n={s['n']})")
    print("\n3. in flight (paper scenario, true states, 20 ms period), ms per solve")
    for name, row in result["flight"].items():
        print(f"   {name}: cold start {row['cold_start_ms']:.2f} ms, "
              f"{row['relaxed_solves']} relaxed, {row['failed_solves']} failed, "
              f"{row['over_control_period']} over 20 ms")
        for window, s in row.items():
            if isinstance(s, dict):
                print(f"     {window:28s} median {s['median_ms']:6.3f}  p90 {s['p90_ms']:6.3f}"
                      f"  p99 {s['p99_ms']:6.3f}  max {s['max_ms']:6.3f}  (n={s['n']})")
    print(f"\nreference (DESIGN §2): batched numpy MPSP {DESIGN_BATCHED_MS} ms, step-by-step "
          f"{DESIGN_STEP_BY_STEP_MS} ms; control period {CONTROL_PERIOD_S * 1e3:.0f} ms")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python tools/bench_mpsp.py",
                                     description="cost of one warm-started MPSP update")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--repeats", type=int, default=2000,
                        help="samples of each micro-benchmark and of the trim solve")
    parser.add_argument("--duration", type=float, default=20.0,
                        help="flight length, s (the fault is at 10 s)")
    args = parser.parse_args(argv)
    result = {"machine": machine(), "parts": bench_parts(args.repeats),
              "trim": bench_trim(args.repeats), "flight": bench_flight(args.duration),
              "design_reference_ms": {"batched_numpy": DESIGN_BATCHED_MS,
                                      "step_by_step_numpy": DESIGN_STEP_BY_STEP_MS,
                                      "control_period": CONTROL_PERIOD_S * 1e3}}
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        _print(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
