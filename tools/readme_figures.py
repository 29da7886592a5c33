"""Re-measure the README's closed-loop figures in one go (workshop: prints, asserts nothing).

Every figure comes from the same calls a user makes: ``hfv.sim.simulate`` (``hfv sim``) for
the flights, ``hfv.simlog.fly_to_tlog`` + ``ground.analysis.analyze.analyze`` (``hfv analyze``) for
the analyses. The flights are independent, so they run on a process pool (``--jobs``). The
three-process table of ``make run`` is not flown here: ``hfv sim`` and ``hfv run`` fly the
same trajectory (tests/test_run.py), only the MPSP solve times differ; run ``hfv run
--compare`` for those.

    python tools/readme_figures.py --jobs 2 > figures.txt
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "onboard" / "models"


def _flight(key):
    """One ``hfv sim`` flight: key = (scenario, controller, seed or None, model file or None)."""
    from hfv.sim import simulate
    from hil.scenario import load_scenario
    from onboard.flight_computer import FlightComputerConfig, configure

    scenario_name, controller, seed, model = key
    scenario = load_scenario(scenario_name)
    if seed is not None:
        scenario = dataclasses.replace(scenario, seed=seed)
    config = configure(FlightComputerConfig(), twin_model=str(MODELS / model) if model else None)
    return key, simulate(scenario, controller, config)


def _analysis(scenario_name):
    """``hfv analyze`` of a dt-mpsp flight of ``scenario_name`` (0.2° multisine)."""
    from ground.analysis import analyze
    from hfv.simlog import fly_to_tlog

    with tempfile.TemporaryDirectory() as d:
        log = fly_to_tlog(scenario_name, Path(d) / "flight.tlog", controller="dt-mpsp")
        report, *_ = analyze.analyze(log)
    out = {}
    for c, e in report["channels"].items():
        out[c] = {"added": [(a["effect"], a["coefficient"], a["sigma"], a["statistic"],
                             a.get("frequency_hz")) for a in e["added"]],
                  "heldout": (e["heldout_rms_before"], e["heldout_rms_after"])}
    return scenario_name, out


def _pct(d):
    return " / ".join(f"{100 * d[c]:.2f} %" for c in ("CL", "CD", "CM")) if d else "-"


def _row(r):
    b, a = r["before_fault"], r["after_fault"]
    alarms = [f"{e['t_detected_s']:.2f} s" for e in r["twin_changes"]
              if not 10.0 <= e["t_detected_s"] < 11.0]
    return (f"h RMS before/after {b['altitude_error_rms_m']:.2f} / {a['altitude_error_rms_m']:.2f}"
            f" m, h max after {a['altitude_error_max_m']:.2f} m; V RMS before/after "
            f"{b['speed_error_rms_mps']:.2f} / {a['speed_error_rms_mps']:.2f} m/s, V max after "
            f"{a['speed_error_max_mps']:.2f}; twin before {_pct(r['twin_nrmse_before_fault'])};"
            f" after {_pct(r['twin_nrmse_after_fault'])}; false alarms {len(alarms)} {alarms};"
            f" changes {[(e['t_detected_s'], e['channel']) for e in r['twin_changes']]};"
            f" holds {r['holds']}, MPSP failures {r['mpsp_failures']}; MPSP p50/p99 "
            f"{r['mpsp_solve_ms']['p50']:.2f}/{r['mpsp_solve_ms']['p99']:.2f} ms")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    args = p.parse_args(argv)
    flights = [("paper", c, None, None)
               for c in ("nominal-mpsp", "dt-mpsp", "loe-ftc", "oracle-mpsp")]
    flights += [("paper", "dt-mpsp", s, None) for s in (2, 3, 4, 5)]
    flights += [("pitch_damping", "dt-mpsp", None, m) for m in (None, "pitch_damping.toml")]
    flights += [("elevator_delay", "dt-mpsp", s, m) for s in (None, 2, 3)
                for m in (None, "elevator_delay.toml")]
    flights += [("elevator_delay", "oracle-mpsp", None, m) for m in (None, "elevator_delay.toml")]
    flights += [("hidden_effects", "dt-mpsp", None, m) for m in (None, "elevator_delay.toml")]
    analyses = ["pitch_damping", "elevator_delay", "hidden_effects"]
    print(f"load average at start: {os.getloadavg()}", flush=True)
    with concurrent.futures.ProcessPoolExecutor(args.jobs) as pool:
        done = list(pool.map(_flight, flights))
        found = list(pool.map(_analysis, analyses))
    for key, r in done:
        print(f"{key}: {_row(r)}")
    for name, out in found:
        print(f"analyze {name}: {out}")
    print(f"load average at end: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
