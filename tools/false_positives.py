"""False-positive rate of ``hfv analyze`` on flights with no hidden effect (issue 5).

    python tools/false_positives.py --seeds 1-20 [--manoeuvre] [--jobs 2] [--json] [--logs DIR]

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


def fly_and_analyze(seed: int, manoeuvre: bool = False, logs: str | None = None) -> dict:
    """One seed: fly, analyse, return what was added per channel and under sensors.

    ``logs``: a directory where the flight's tlog is kept (``fp{seed}.tlog``, or
    ``fp{seed}_manoeuvre.tlog``) and, if it is already there, read instead of flying again."""
    from ground.analysis import analyze
    from hfv.simlog import analysis_flight_toml, fly_to_tlog

    stem = f"fp{seed}_manoeuvre" if manoeuvre else f"fp{seed}"
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(logs) / f"{stem}.tlog" if logs is not None else None
        if log is None or not log.exists():
            scenario = Path(tmp) / f"{stem}.toml"
            scenario.write_text(analysis_flight_toml(seed, manoeuvre=manoeuvre,
                                                     name=f"false_positive_{seed}"))
            flown = fly_to_tlog(scenario, Path(tmp) / f"{stem}.tlog")
            if log is None:
                log = flown
            else:  # only a finished flight lands in the directory
                shutil.move(str(flown), str(log))
        report, _, data, _ = analyze.analyze(log)
    alpha = [math.degrees(float(data["alpha"].min())), math.degrees(float(data["alpha"].max()))]
    row = {"seed": seed, "channels": {}, "sensors": report["sensors"], "alpha_deg": alpha,
           "departed": not VALID_ALPHA_DEG[0] <= alpha[0] <= alpha[1] <= VALID_ALPHA_DEG[1],
           "saturated_samples": data["saturated_samples"],
           "largest_first_screening": largest_first_screening(report)}
    for c in CHANNELS:
        e = report["channels"][c]
        row["channels"][c] = {
            "added": [{"effect": a["effect"], "coefficient": a["coefficient"],
                       "sigma": a["sigma"], "statistic": a["statistic"]} for a in e["added"]],
            "sensor_effects": e.get("sensor_effects", []),
            "refused": (None if not e.get("refused") else
                        {"effect": e["refused"]["effect"],
                         "statistic": e["refused"]["statistic"]}),
        }
    return row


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
    largest = [r["largest_first_screening"]["statistic"] for r in rows
               if r.get("largest_first_screening")]
    if largest:
        q = np.percentile(largest, [50, 90, 95, 99])
        out["largest_first_screening_F"] = {
            "flights": len(largest), "median": float(q[0]), "p90": float(q[1]),
            "p95": float(q[2]), "p99": float(q[3]), "max": float(max(largest)),
            "above": {f"{t:g}": sum(1 for v in largest if v > t) for t in CALIBRATION_LEVELS}}
    return out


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
        if args.logs is not None:
            if Path(args.logs).exists() and not Path(args.logs).is_dir():
                raise ValueError(f"--logs: {args.logs} exists and is not a directory")
            Path(args.logs).mkdir(parents=True, exist_ok=True)
    except (ValueError, OSError) as exc:
        print(f"false_positives.py: {exc}", file=sys.stderr)
        return 2
    if args.jobs == 1:
        rows = [fly_and_analyze(s, args.manoeuvre, args.logs) for s in seeds]
    else:
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            rows = list(pool.map(fly_and_analyze, seeds, [args.manoeuvre] * len(seeds),
                                 [args.logs] * len(seeds)))
    summary = summarise(rows)
    if args.json:
        print(json.dumps({"manoeuvre": args.manoeuvre, "seeds": seeds, "flights": rows,
                          "summary": summary}))
    else:
        print_table(rows, summary, args.manoeuvre)
    return 0


if __name__ == "__main__":
    sys.exit(main())
