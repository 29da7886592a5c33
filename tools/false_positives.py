"""False-positive rate of ``hfv analyze`` on flights with no hidden effect (issue 5).

    python tools/false_positives.py --seeds 1-20 [--manoeuvre] [--fault T] [--jobs 2] [--json]
                                    [--logs DIR]

Flies every seed with :func:`hfv.simlog.fly_to_tlog` (Plant + FlightComputer in one process,
nominal-mpsp, 0.2° elevator multisine; the scenario of
:func:`hfv.simlog.analysis_flight_toml`: 15 s, +200 ft/+20 ft/s, or with ``--manoeuvre``
the identification doublets), with **no** hidden effect and no sensor bias beyond the drawn
turn-on biases, analyses each log with :func:`ground.analysis.analyze.analyze` (default
threshold), and counts additions. Anything added is a false positive. A flight whose analysed
α leaves
:data:`VALID_ALPHA_DEG` has departed (a controller failure, not a test of the analysis): it is
listed, and left out of the rates.

Rates, with the exact (Clopper–Pearson) one-sided 95 % upper bound of a binomial proportion,
u = Beta⁻¹(0.95; k + 1, n − k) (for k = 0: 1 − 0.05^(1/n), ≈ 3/n):

* per channel (CL, CD, CM): flights whose channel got at least one effect, out of n flights;
* sensors: flights with an entry under ``sensors``;
* overall (per flight): flights with anything added anywhere, out of n;
* per channel fit: channel fits with anything added, out of 3n.

Also, per flight, the largest F of any candidate at the first screening (every channel, the
joint delay, the oscillator's frequency search: the family-wise statistic), and over the
flights its median, 90/95/99th percentiles, maximum and how many flights exceed F 20, 25, 30:
the distribution on which ``ground.analysis.effects.F_THRESHOLD`` is calibrated.

Also the changes of the coefficients reported on these flights without a change
(ground.analysis.segments: flights with a change point, and the largest break statistic).

``--fault T``: every flight gets the Table 1 damage (aero × 0.6) at T s instead; reported:
how often the change is found (a change point within 0.5 s of T), other change points, and
the rates above for the segment after the fault, the one before it and the whole log
(:func:`summarise_faulted`).

Prints a table (one row per seed: what was added, F of the best refused candidate) and the
rates; ``--json`` prints one object instead. Exit 0 (the rate is a measurement, not a test).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the project importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
from scipy import stats  # noqa: E402

CHANNELS = ("CL", "CD", "CM")
#: A flight whose analysed α leaves this range (deg) has departed (trim 1.64°; the test
#: flights stay within −1.2° … 3.5°): it is no test of the analysis and is counted apart.
#: Measured before the estimator's pitch re-acquisition (onboard.estimator,
#: ``pitch_reacquire_nav_samples``): small-step seed 39 tumbled (α −195° … −8.6°, δe at its
#: −30° limit) with
#: nominal-mpsp and no hidden effect.
VALID_ALPHA_DEG = (-10.0, 15.0)
#: F levels at which the count of flights whose largest first-screening F exceeds them is
#: reported.
CALIBRATION_LEVELS = (20.0, 25.0, 30.0)


def parse_seeds(text: str) -> list[int]:
    """``"20"`` → 1…20; ``"4-9"`` → 4…9; ``"1,5,7"``; combinations ``"1-3,10"``."""
    text = text.strip()
    if text.isdigit():
        n = int(text)
        if n < 1:
            raise ValueError(f"--seeds: need at least one seed, got {text!r}")
        return list(range(1, n + 1))
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        try:
            if "-" in part:
                a, b = (int(x) for x in part.split("-", 1))
                if a < 0 or b < a:
                    raise ValueError
                seeds.extend(range(a, b + 1))
            else:
                v = int(part)
                if v < 0:
                    raise ValueError
                seeds.append(v)
        except ValueError:
            raise ValueError(f"--seeds: {part!r} is not a seed (integer >= 0) or a range "
                             f"A-B (0 <= A <= B); use e.g. 20, 4-23 or 1,5,7") from None
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds: a seed is repeated in {text!r}")
    return seeds


def upper_bound(k: int, n: int, confidence: float = 0.95) -> float:
    """Clopper–Pearson one-sided upper bound of a binomial proportion (k of n)."""
    if n <= 0:
        raise ValueError("upper_bound: n must be > 0")
    if k >= n:
        return 1.0
    return float(stats.beta.ppf(confidence, k + 1, n - k))


#: The fault of ``--fault``: the paper's Table 1 airframe damage (every aerodynamic
#: coefficient × 0.6), as in hil/scenarios/paper.toml.
FAULT_TOML = """
[[faults]]
time_s = {time_s!r}
unit = "airframe"
type = "damage"
severity = 0.6
"""
#: A change point within this of the fault time (s) is the fault found.
FAULT_FOUND_WITHIN_S = 0.5


def fly_and_analyze(seed: int, manoeuvre: bool = False, logs: str | None = None,
                    fault_s: float | None = None) -> dict:
    """One seed: fly, analyse, return what was added per channel and under sensors.

    ``logs``: a directory where the flight's tlog is kept (``fp{seed}.tlog``, or
    ``fp{seed}_manoeuvre.tlog``; ``…_fault{T}`` with a fault) and, if it is already there,
    read instead of flying again. ``fault_s``: the Table 1 damage at that time
    (:data:`FAULT_TOML`); the row then has the change points found and the analysis of
    each segment (``segments``), and ``after_fault`` the segment after the fault in the
    form of a clean flight's row (None when no change was found near the fault)."""
    from ground.analysis import analyze
    from hfv.simlog import analysis_flight_toml, fly_to_tlog

    stem = f"fp{seed}_manoeuvre" if manoeuvre else f"fp{seed}"
    if fault_s is not None:
        stem += f"_fault{fault_s:g}"
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(logs) / f"{stem}.tlog" if logs is not None else None
        if log is None or not log.exists():
            scenario = Path(tmp) / f"{stem}.toml"
            text = analysis_flight_toml(seed, manoeuvre=manoeuvre, name=f"false_positive_{seed}")
            if fault_s is not None:
                text += FAULT_TOML.format(time_s=float(fault_s))
            scenario.write_text(text)
            flown = fly_to_tlog(scenario, Path(tmp) / f"{stem}.tlog",
                                faults=fault_s is not None)
            if log is None:
                log = flown
            else:  # only a finished flight lands in the directory
                shutil.move(str(flown), str(log))
        report, _, data, _ = analyze.analyze(log)
    alpha = [math.degrees(float(data["alpha"].min())), math.degrees(float(data["alpha"].max()))]
    row = {"seed": seed, **_fit_row(report), "alpha_deg": alpha,
           "departed": not VALID_ALPHA_DEG[0] <= alpha[0] <= alpha[1] <= VALID_ALPHA_DEG[1],
           "saturated_samples": data["saturated_samples"],
           "change_points": [c["t_s"] for c in report["change_points"]],
           "largest_change": report["largest_change"]}
    if fault_s is not None:
        row["fault_s"] = float(fault_s)
        row["segments"] = [{"window_s": p["window_s"], **({"skipped": p["skipped"]}
                            if "skipped" in p else _fit_row(p))}
                           for p in report.get("segments", [])]
        near = [k for k, t in enumerate(row["change_points"])
                if abs(t - fault_s) <= FAULT_FOUND_WITHIN_S]
        after = row["segments"][near[0] + 1] if near and row["segments"] else None
        row["after_fault"] = after if after is not None and "skipped" not in after else None
    return row


def _fit_row(report: dict) -> dict:
    """What was added per channel and under sensors in one fit (a report or a segment)."""
    out = {"channels": {}, "sensors": report["sensors"],
           "largest_first_screening": largest_first_screening(report)}
    for c in CHANNELS:
        e = report["channels"][c]
        out["channels"][c] = {
            "added": [{"effect": a["effect"], "coefficient": a["coefficient"],
                       "sigma": a["sigma"], "statistic": a["statistic"]} for a in e["added"]],
            "sensor_effects": e.get("sensor_effects", []),
            "refused": (None if not e.get("refused") else
                        {"effect": e["refused"]["effect"],
                         "statistic": e["refused"]["statistic"]}),
        }
    return out


def largest_first_screening(report: dict) -> dict:
    """The family-wise null statistic of one flight: the largest F of any candidate against
    the declared model (every channel, the joint delay, the oscillator's frequency search),
    from the report's first screening (``screening``, ground.analysis.effects.first_screening). The
    threshold is calibrated on its distribution over flights without an effect."""
    channel, best = max(((c, row) for c in CHANNELS for row in report["channels"][c]["screening"]),
                        key=lambda cr: cr[1]["statistic"])
    return {"channel": channel, "effect": best["effect"], "statistic": float(best["statistic"])}


def summarise(rows: list[dict]) -> dict:
    """Rates over the flights that did not depart (``departed`` rows are listed apart)."""
    departed = [r["seed"] for r in rows if r.get("departed")]
    rows = [r for r in rows if not r.get("departed")]
    n = len(rows)
    if n == 0:
        raise ValueError("every flight departed: no false-positive rate")
    out = {"flights": n, "departed_seeds": departed, "channels": {}}
    fits = 0
    for c in CHANNELS:
        k = sum(1 for r in rows if r["channels"][c]["added"] or r["channels"][c]["sensor_effects"])
        fits += k
        out["channels"][c] = {"false_positives": k, "rate": k / n, "upper95": upper_bound(k, n)}
    k = sum(1 for r in rows if r["sensors"])
    out["sensors"] = {"false_positives": k, "rate": k / n, "upper95": upper_bound(k, n)}
    k = sum(1 for r in rows if r["sensors"] or any(
        r["channels"][c]["added"] or r["channels"][c]["sensor_effects"] for c in CHANNELS))
    out["overall_per_flight"] = {"false_positives": k, "rate": k / n,
                                 "upper95": upper_bound(k, n)}
    out["per_channel_fit"] = {"false_positives": fits, "fits": 3 * n, "rate": fits / (3 * n),
                              "upper95": upper_bound(fits, 3 * n)}
    changes = [r for r in rows if "change_points" in r]
    if changes and not any("fault_s" in r for r in rows):
        k = sum(1 for r in changes if r["change_points"])
        largest_change = [r["largest_change"]["statistic"] for r in changes
                          if r.get("largest_change")]
        out["change_false_alarms"] = {
            "flights": len(changes), "false_alarms": k, "rate": k / len(changes),
            "upper95": upper_bound(k, len(changes)),
            "largest_statistic_max": max(largest_change) if largest_change else None,
            "largest_statistic_median": (float(np.median(largest_change))
                                         if largest_change else None)}
    largest = [r["largest_first_screening"]["statistic"] for r in rows
               if r.get("largest_first_screening")]
    if largest:
        q = np.percentile(largest, [50, 90, 95, 99])
        out["largest_first_screening_F"] = {
            "flights": len(largest), "median": float(q[0]), "p90": float(q[1]),
            "p95": float(q[2]), "p99": float(q[3]), "max": float(max(largest)),
            "above": {f"{t:g}": sum(1 for v in largest if v > t) for t in CALIBRATION_LEVELS}}
    return out


def summarise_faulted(rows: list[dict]) -> dict:
    """Faulted flights (``--fault``): the change found (a change point within
    :data:`FAULT_FOUND_WITHIN_S` of the fault), other change points, and the false-addition
    rates of the segment after the fault and of the one before it, as :func:`summarise`
    counts them on clean flights (the flights whose fault was not found are left out of
    those rates and listed)."""
    departed = [r["seed"] for r in rows if r.get("departed")]
    rows = [r for r in rows if not r.get("departed")]
    if not rows:
        raise ValueError("every flight departed: no false-positive rate")
    found = [r for r in rows if r["after_fault"] is not None]
    out = {"flights": len(rows), "departed_seeds": departed,
           "fault_found": {"flights": len(found), "rate": len(found) / len(rows)},
           "fault_missed_seeds": [r["seed"] for r in rows if r["after_fault"] is None],
           "extra_change_points": sum(
               sum(1 for t in r["change_points"]
                   if abs(t - r["fault_s"]) > FAULT_FOUND_WITHIN_S) for r in rows),
           "change_times_s": [t for r in rows for t in r["change_points"]]}
    if found:
        out["after_fault"] = summarise([{**r["after_fault"], "seed": r["seed"]}
                                        for r in found])
        before = [{**r["segments"][0], "seed": r["seed"]} for r in found
                  if "skipped" not in r["segments"][0]]
        if before:
            out["before_fault"] = summarise(before)
    whole = [{k: r[k] for k in ("seed", "channels", "sensors", "largest_first_screening")}
             for r in rows]
    out["whole_log"] = summarise(whole)
    return out


def print_faulted(rows: list[dict], summary: dict, manoeuvre: bool, out=sys.stdout) -> None:
    p = lambda *a: print(*a, file=out)  # noqa: E731
    flight = "identification doublets" if manoeuvre else "+200 ft / +20 ft/s step"
    p(f"hfv analyze on faulted flights: {len(rows)} flights (15 s, {flight}, 0.2° multisine, "
      f"nominal-mpsp), Table 1 damage at {rows[0]['fault_s']:g} s")
    p(f"{'seed':>5} | {'change points (s)':<18} | whole log added | after the fault added")
    for r in rows:
        def added(fit):
            if fit is None:
                return "(no segment)"
            items = [f"{c} {a['effect']} F{a['statistic']:.0f}" for c in CHANNELS
                     for a in fit["channels"][c]["added"]]
            return ", ".join(items + sorted(fit["sensors"])) or "-"
        times = ", ".join(f"{t:.2f}" for t in r["change_points"]) or "none"
        p(f"{r['seed']:>5} | {times:<18} | {added(r):<40} | {added(r['after_fault'])}")
    s = summary
    p("")
    p(f"fault found (a change point within {FAULT_FOUND_WITHIN_S:g} s): "
      f"{s['fault_found']['flights']}/{s['flights']}; missed: {s['fault_missed_seeds']}; "
      f"other change points: {s['extra_change_points']}")
    for name in ("after_fault", "before_fault", "whole_log"):
        part = s.get(name)
        if part is None:
            continue
        o = part["overall_per_flight"]
        f = part["per_channel_fit"]
        ch = " / ".join(str(part["channels"][c]["false_positives"]) for c in CHANNELS)
        p(f"{name.replace('_', ' ')}: flights with an addition {o['false_positives']}/"
          f"{part['flights']} (rate {o['rate']:.3f}, 95 % upper bound {o['upper95']:.3f}); "
          f"CL / CD / CM {ch}; channel fits {f['false_positives']}/{f['fits']} "
          f"(upper bound {f['upper95']:.4f}); sensors {part['sensors']['false_positives']}")


def print_table(rows: list[dict], summary: dict, manoeuvre: bool, out=sys.stdout) -> None:
    p = lambda *a: print(*a, file=out)  # noqa: E731
    flight = "identification doublets" if manoeuvre else "+200 ft / +20 ft/s step"
    p(f"hfv analyze false positives: {len(rows)} flights with no hidden effect "
      f"(15 s, {flight}, 0.2° multisine, nominal-mpsp)")
    p(f"{'seed':>5} | " + " | ".join(f"{c + ' added (best refused F)':<34}" for c in CHANNELS))
    for r in rows:
        cells = []
        for c in CHANNELS:
            e = r["channels"][c]
            added = ", ".join(f"{a['effect']} F{a['statistic']:.0f}" for a in e["added"])
            added = added or "-"
            ref = e["refused"]
            cells.append(f"{added} ({ref['effect']} {ref['statistic']:.1f})" if ref
                         else added)
        p(f"{r['seed']:>5} | " + " | ".join(f"{x:<34}" for x in cells)
          + (f" | sensors {sorted(r['sensors'])}" if r["sensors"] else "")
          + (f" | DEPARTED (α {r['alpha_deg'][0]:.0f}° … {r['alpha_deg'][1]:.0f}°)"
             if r.get("departed") else ""))
    p("")
    if summary["departed_seeds"]:
        p(f"departed (α outside {VALID_ALPHA_DEG[0]:g}° … {VALID_ALPHA_DEG[1]:g}°), left out "
          f"of the rates: seeds {summary['departed_seeds']}")
    p(f"rates over the {summary['flights']} flights that did not depart:")
    for c in CHANNELS:
        s = summary["channels"][c]
        p(f"{c}: {s['false_positives']}/{summary['flights']} flights, rate {s['rate']:.3f}, "
          f"95 % upper bound {s['upper95']:.3f}")
    s = summary["sensors"]
    p(f"sensors: {s['false_positives']}/{summary['flights']} flights, rate {s['rate']:.3f}, "
      f"95 % upper bound {s['upper95']:.3f}")
    s = summary["overall_per_flight"]
    p(f"overall (flights with anything added): {s['false_positives']}/{summary['flights']}, "
      f"rate {s['rate']:.3f}, 95 % upper bound {s['upper95']:.3f}")
    s = summary["per_channel_fit"]
    p(f"per channel fit: {s['false_positives']}/{s['fits']}, rate {s['rate']:.4f}, "
      f"95 % upper bound {s['upper95']:.4f}")
    s = summary.get("change_false_alarms")
    if s:
        from ground.analysis import segments

        p(f"changes of the coefficients reported (threshold {segments.CHANGE_THRESHOLD:g}): "
          f"{s['false_alarms']}/{s['flights']} flights, 95 % upper bound {s['upper95']:.3f}; "
          f"largest break statistic per flight: median {s['largest_statistic_median']:.1f}, "
          f"max {s['largest_statistic_max']:.1f}")
    s = summary.get("largest_first_screening_F")
    if s:
        from ground.analysis import effects

        above = ", ".join(f"{k}: {v}" for k, v in s["above"].items())
        p(f"largest first-screening F per flight (the threshold's calibration; threshold "
          f"{effects.F_THRESHOLD:g}): median {s['median']:.1f}, 90 % {s['p90']:.1f}, "
          f"95 % {s['p95']:.1f}, 99 % {s['p99']:.1f}, max {s['max']:.1f}; "
          f"flights above F {above} (of {s['flights']})")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="false_positives.py", description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="20",
                   help="N (seeds 1…N), a range A-B, or a list 1,5,7 (default 20)")
    p.add_argument("--manoeuvre", action="store_true",
                   help="fly the identification doublets instead of the small step")
    p.add_argument("--jobs", type=int, default=1, help="flights in parallel (default 1)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--fault", type=float, default=None, metavar="T",
                   help="fly the Table 1 damage (aero x0.6) at T s and measure the change "
                        "detection and the false additions after the fault (each segment "
                        "is analysed on its own; e.g. --fault 7.5)")
    p.add_argument("--logs", metavar="DIR",
                   help="keep the flights' tlogs in DIR and reuse those already there "
                        "(re-analysis without flying again)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        seeds = parse_seeds(args.seeds)
        if args.jobs < 1:
            raise ValueError(f"--jobs must be >= 1, got {args.jobs}")
        if args.fault is not None and not 3.0 + 2.0 < args.fault < 15.0 - 2.5:
            raise ValueError(f"--fault must leave 2 s of flight before it (after the 3 s "
                             f"start-up) and 2.5 s after it (15 s flights): 5 < T < 12.5, "
                             f"got {args.fault:g}")
        if args.logs is not None:
            if Path(args.logs).exists() and not Path(args.logs).is_dir():
                raise ValueError(f"--logs: {args.logs} exists and is not a directory")
            Path(args.logs).mkdir(parents=True, exist_ok=True)
    except (ValueError, OSError) as exc:
        print(f"false_positives.py: {exc}", file=sys.stderr)
        return 2
    n = len(seeds)
    if args.jobs == 1:
        rows = [fly_and_analyze(s, args.manoeuvre, args.logs, args.fault) for s in seeds]
    else:
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            rows = list(pool.map(fly_and_analyze, seeds, [args.manoeuvre] * n,
                                 [args.logs] * n, [args.fault] * n))
    summary = summarise_faulted(rows) if args.fault is not None else summarise(rows)
    if args.json:
        print(json.dumps({"manoeuvre": args.manoeuvre, "fault_s": args.fault, "seeds": seeds,
                          "flights": rows, "summary": summary}))
    elif args.fault is not None:
        print_faulted(rows, summary, args.manoeuvre)
    else:
        print_table(rows, summary, args.manoeuvre)
    return 0


if __name__ == "__main__":
    sys.exit(main())
