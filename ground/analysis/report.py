"""``hfv report LOG.tlog``: the summary (the keys of ``hfv sim``) and the figures of a logged
flight, computed from its tlog alone plus the scenario's mission (references, fault time).
``hfv run`` calls :func:`report_log` on each flight's tlog after the flight."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ground.analysis.logdata import read_run, summarise
from hil.mission import Mission
from hil.scenario import ScenarioError, first_damage, load_scenario


def report_log(tlog: Path, scenario_ref: str, figures: Path | None, title: str = "") -> dict:
    """Summary (the keys of ``hfv sim``) and, if ``figures``, the figures of one logged flight,
    computed from the tlog alone plus the scenario's mission (references, fault time)."""
    from ground.analysis.plots import plot_run

    scenario = load_scenario(scenario_ref)
    damage = first_damage(scenario)
    run = read_run(tlog)
    summary = summarise(run, Mission.of(scenario), damage[0] if damage else None)
    if figures is not None:
        plot_run(run, Mission.of(scenario), figures, title=title or scenario.name,
                 fault_time_s=damage[0] if damage else None)
    return {"scenario": scenario.name, **summary}


def report_main(argv: list[str] | None = None) -> int:
    """``hfv report LOG.tlog [--scenario S] [--out DIR] [--json]``: summarise and plot a log
    written by ``hfv ground listen`` again, without rerunning the flight."""
    p = argparse.ArgumentParser(prog="hfv report", description="Summarise and plot a log "
                                "written by hfv ground listen again, without rerunning the "
                                "flight.")
    p.add_argument("tlog", type=Path, help="the flight's tlog")
    p.add_argument("--scenario", default="paper",
                   help="the scenario flown (for the references and the fault time)")
    p.add_argument("--out", type=Path, default=None, help="write the figures here")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    try:
        summary = report_log(args.tlog, args.scenario, args.out)
    except (ScenarioError, ValueError, OSError) as exc:
        print(f"hfv report: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(summary) if args.json else json.dumps(summary, indent=2))
    return 0
