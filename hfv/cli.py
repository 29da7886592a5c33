"""The ``hfv`` command: one console script, one subcommand per job.

Subcommands import their modules lazily so that ``hfv trim`` does not load the MAVLink stack.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from hil.arguments import finite_number


def _cmd_trim(args: argparse.Namespace) -> int:
    from hil import trim
    from hil.parameters import nominal

    vehicle = nominal()
    if args.aero_scale != 1.0:
        vehicle = vehicle.with_aero(vehicle.aero.scaled(args.aero_scale))
    result = trim.trim(args.altitude_ft, args.speed_fps, vehicle,
                       flight_path_angle=math.radians(args.gamma_deg))
    summary = result.as_dict()
    summary["aero_scale"] = args.aero_scale
    if args.json:
        print(json.dumps(summary))
    else:
        for key, value in summary.items():
            print(f"{key:>18}: {value}")
    return 0 if result.success else 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hfv", description="A MAVLink HIL emulator of a hypersonic vehicle flown by a "
        "digital-twin fault-tolerant controller: one command, one subcommand per job "
        "(hfv SUBCOMMAND --help for its options).")
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}",
                        help="print the installed version and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="SUBCOMMAND",
                                help="one of these, each with its own --help")

    p = sub.add_parser("trim", help="trim the published model (internal units in, JSON out)",
                       description="Trim the published model (Parker et al. 2007) in steady "
                       "flight: angle of attack, fuel-air ratio Φ, elevator and thrust (and "
                       "the flexible modes) at the given altitude and speed, in the model's "
                       "units (ft, ft/s).")
    p.add_argument("--altitude-ft", type=finite_number("altitude"), default=85_000.0,
                   help="altitude, ft (default 85000, the paper's)")
    p.add_argument("--speed-fps", type=finite_number("speed"), default=7702.08,
                   help="airspeed, ft/s (default 7702.08, the paper's)")
    p.add_argument("--gamma-deg", type=finite_number("gamma"), default=0.0,
                   help="flight-path angle, degrees (default 0, level)")
    p.add_argument("--aero-scale", type=finite_number("aero-scale"), default=1.0,
                   help="multiply every aerodynamic coefficient (Table 1 fault: 0.6)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_trim)

    p = sub.add_parser("plant", help="run the plant emulator over UDP (see docs/protocol.md)")
    p.set_defaults(func=lambda a: _delegate("hil.plant_process", a))

    p = sub.add_parser("ground", help="ground station: tlog, live status, signed fault injection")
    p.set_defaults(func=lambda a: _delegate("ground.station", a))

    p = sub.add_parser("demo", help="fly the paper's scenario in the plant alone and summarise")
    p.set_defaults(func=lambda a: _delegate("hfv.demo", a))

    p = sub.add_parser("onboard", help="the flight computer over UDP (see docs/protocol.md)")
    p.set_defaults(func=lambda a: _delegate("onboard.process", a))

    p = sub.add_parser("run", help="the experiment: plant, onboard and ground as processes")
    p.set_defaults(func=lambda a: _delegate("hfv.run", a))

    p = sub.add_parser("report", help="summarise and plot a logged flight again, from its tlog")
    p.set_defaults(func=lambda a: _delegate_to("ground.analysis.report", "report_main", a))

    p = sub.add_parser("sim", help="plant + flight computer in one process, JSON summary")
    p.set_defaults(func=lambda a: _delegate("hfv.sim", a))

    p = sub.add_parser("campaign", help="fly a fault campaign (faults x seeds x controllers): "
                       "table, summary, report")
    p.set_defaults(func=lambda a: _delegate("hfv.campaign", a))

    p = sub.add_parser("analyze", help="from a tlog's residuals to the effects the model lacks")
    p.set_defaults(func=lambda a: _delegate("ground.analysis.analyze", a))
    return parser


#: Subcommands that parse their own options (everything after the name is theirs).
DELEGATED = ("plant", "onboard", "ground", "demo", "sim", "run", "report", "analyze",
             "campaign")


def _version() -> str:
    """The installed distribution's version (pyproject's), or a note when not installed."""
    from importlib import metadata

    try:
        return metadata.version("hfv-twin")
    except metadata.PackageNotFoundError:
        return "(not installed: run from a source tree)"


def _delegate(module: str, args: argparse.Namespace) -> int:
    return _delegate_to(module, "main", args)


def _delegate_to(module: str, function: str, args: argparse.Namespace) -> int:
    import importlib

    return getattr(importlib.import_module(module), function)(args.rest)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser()
    # plant/ground/demo take their own options: hand everything after the subcommand to them
    if argv and argv[0] in DELEGATED:
        args = parser.parse_args(argv[:1])
        args.rest = argv[1:]
    else:
        args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
