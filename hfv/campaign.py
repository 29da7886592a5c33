"""``hfv campaign SPEC.toml``: fault campaigns, many in-process flights gathered in one table.

A campaign file names a base scenario (:mod:`hil.scenario`) and the axes to sweep. Every
flight is a pure function of its row (:func:`fly`): the base scenario's TOML with the row's
values put in, parsed by :func:`hil.scenario.parse_scenario` and flown by
:func:`hfv.sim.simulate`, the code of ``hfv sim`` (so the same numbers as ``hfv sim`` for that
scenario, seed and controller). The flights run on a local process pool (default, every core),
a Dask ``LocalCluster`` (``--scheduler local``) or an existing Dask cluster
(``--scheduler tcp://HOST:8786``); each result is cached as it arrives, by a hash of what
decides the flight (:func:`flight_key`), so a stopped campaign goes on where it was and more
seeds fly only the new flights. The table (one row per flight: the axes' values and the
``hfv sim --json`` figures, flattened) is written as Parquet and CSV, and
:mod:`hfv.campaign_report` turns it into a summary, ``report.md`` and figures.

Campaign file (every key; defaults in brackets)::

    [campaign]
    name = "severity"               # [file stem]
    description = "..."             # [""]
    base = "paper"                  # required: packaged scenario name, or a TOML path
                                    # (relative to this file)
    controller = "dt-mpsp"          # [dt-mpsp] when controller is not an axis
    twin_model = "pitch_damping"    # [none: the flight computer's] packaged name or file
    excitation_deg = 0.0            # [the flight computer's] elevator multisine, deg

    [set]                           # fixed changes to the base scenario (paths as in [axes])
    duration_s = 20.0

    [axes]                          # the grid: every combination, the first axis slowest
    controller = ["nominal-mpsp", "dt-mpsp", "loe-ftc", "oracle-mpsp"]
    "fault.severity" = { start = 0.4, stop = 1.0, step = 0.1 }   # a range, stop included
    "fault.time_s" = [5.0, 10.0, 15.0]                           # a list
    seed = { start = 1, stop = 10 }                              # step [1]

    [random]                        # optional: `samples` seeded draws of [random.axes], each
    samples = 20                    # flown at every point of the grid (so the grid's
    seed = 7                        # controllers share the same draws: paired flights)
    [random.axes]
    "fault.severity" = { uniform = [0.4, 1.0] }   # uniform in [lo, hi)
    seed = { integers = [1, 1000000] }            # an integer in [lo, hi], both included
    "fault.unit" = ["gyro", "accel"]              # one of the list, equally likely

What an axis (or a [set] key) may name:

* ``controller`` (:data:`onboard.controllers.CONTROLLER_NAMES`), ``twin_model`` (a packaged
  model's name or a file), ``excitation_deg``: the flight computer's options of ``hfv sim``;
* any key of the scenario file by its dotted path: ``seed`` (the noise seed), ``duration_s``,
  ``initial.altitude_ft`` (the start condition), ``commands.altitude_step_ft``,
  ``commands.altitude_reference.omega_rad_s``, ``sensors.noise``, ``sensors.imu.gyro_noise_deg_s``,
  ``actuators.elevator_rate_limit_deg_s``, ``hidden_effects.CM_q`` (hidden effects and their
  sizes), ...;
* ``fault.KEY``: a key of the base scenario's first ``[[faults]]`` table (``unit``, ``type``,
  ``severity``, ``time_s`` = onset, ``clear_time_s``, ``instance``: every fault of
  :mod:`hil.faults`, sensor faults included); ``faults.N.KEY`` the N-th (from 0); ``fault``
  with tables as values (``fault = [{unit = "gyro", type = "wrong", severity = 0.002}, ...]``)
  replaces the keys given of the first fault (a sweep over fault kinds).

A bad campaign file is refused before anything flies (exit 2) with a message naming the field:
an unknown key, a bad range, an unknown controller or model, or an axis value (or a
combination of them, named by the flight's row) that makes a scenario
:func:`hil.scenario.parse_scenario` refuses.

Output folder (``--out``, default ``runs/campaign-NAME``): ``flights/KEY.json`` (the cache, one
row per flight), ``flights.parquet`` and ``flights.csv`` (the table, in the campaign's order),
``summary.json``, ``report.md`` and ``figures/``, ``campaign.json`` (the run: flights, wall
time, flights per second, load average).
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import dataclasses
import hashlib
import itertools
import json
import math
import os
import sys
import time
import tomllib
import traceback
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

#: Exit codes: 0 the campaign flew (lost vehicles are results); 1 some flights raised an
#: error (their rows say which); 2 a bad campaign file or option; 130 stopped by Ctrl-C (the
#: flights done are cached: the same command goes on).
EXIT_OK, EXIT_FLIGHT_ERRORS, EXIT_BAD_SPEC, EXIT_INTERRUPTED = 0, 1, 2, 130

#: The flight computer's options an axis may name (the rest are scenario paths).
COMPUTER_AXES = ("controller", "twin_model", "excitation_deg")
#: Columns measured on the machine (wall clock, CPU): they differ from run to run; every other
#: column is a pure function of the flight's row, bit for bit on any scheduler.
MEASURED_COLUMNS = ("mpsp_solve_ms_p50", "mpsp_solve_ms_p99", "mpsp_solve_ms_max",
                    "wall_time_s", "cpu_time_s")
#: A flight whose worker process died this many times is recorded as an error (not cached:
#: a re-run tries again).
MAX_WORKER_DEATHS = 2
#: The code a flight's result depends on: its digest is part of every cache key, so a change
#: to the plant, the flight computer or the in-process flight re-flies the campaign (the
#: report, the campaign runner and the analysis are left out: changing them re-flies nothing).
FLIGHT_CODE = ("hil", "onboard", "ground/schedule.py", "ground/fault_commands.py",
               "hfv/sim.py")

ROOT = Path(__file__).resolve().parents[1]
#: The packaged campaign files (``hfv campaign NAME``).
CAMPAIGN_DIR = Path(__file__).resolve().parent / "campaigns"


class CampaignError(ValueError):
    """A campaign file that cannot be flown; the message names the field."""


# --------------------------------------------------------------------------- the spec


@dataclass(frozen=True)
class Flight:
    """One row of the campaign: what decides the flight, nothing else.

    ``scenario`` is the base scenario's TOML mapping with the row's values put in (plain
    dicts and lists: it pickles to any worker); ``axes`` the row's axis values by name."""

    index: int
    axes: tuple[tuple[str, object], ...]
    scenario: Mapping
    source: str
    controller: str
    twin_model: str | None
    excitation_deg: float | None
    key: str = ""


@dataclass(frozen=True)
class Campaign:
    name: str
    description: str
    source: Path
    axis_names: tuple[str, ...]
    flights: tuple[Flight, ...]


def _fail(source: str, message: str):
    raise CampaignError(f"campaign {source}: {message}")


def _scalar_ok(value) -> bool:
    return isinstance(value, bool | int | float | str) and not (
        isinstance(value, float) and not math.isfinite(value))


def _expand_values(source: str, where: str, raw, *, random: bool):
    """An axis' values: a list, a range table (grid) or a distribution (random)."""
    if isinstance(raw, list):
        if not raw:
            _fail(source, f"{where} is an empty list")
        for v in raw:
            if not (_scalar_ok(v) or isinstance(v, Mapping)):
                _fail(source, f"{where} value {v!r} must be a number, string, boolean or table")
        return ("choice", list(raw)) if random else list(raw)
    if not isinstance(raw, Mapping):
        _fail(source, f"{where} must be a list or a table ({{start, stop, step}}"
              f"{', {uniform = [lo, hi]} or {integers = [lo, hi]}' if random else ''}), "
              f"got {raw!r}")
    if random:
        if set(raw) == {"uniform"} or set(raw) == {"integers"}:
            kind = next(iter(raw))
            pair = raw[kind]
            if (not isinstance(pair, list) or len(pair) != 2
                    or any(isinstance(v, bool) or not isinstance(v, int | float) for v in pair)
                    or not all(math.isfinite(v) for v in pair) or not pair[0] <= pair[1]):
                _fail(source, f"{where} {kind} must be [lo, hi] with lo <= hi, got {pair!r}")
            if kind == "integers" and not all(isinstance(v, int) for v in pair):
                _fail(source, f"{where} integers must be two integers, got {pair!r}")
            return (kind, pair)
        _fail(source, f"{where} must be a list, {{uniform = [lo, hi]}} or "
              f"{{integers = [lo, hi]}}, got {dict(raw)!r}")
    unknown = set(raw) - {"start", "stop", "step"}
    if unknown or not {"start", "stop"} <= set(raw):
        _fail(source, f"{where} range must be {{start, stop[, step]}}, got {dict(raw)!r}")
    start, stop, step = raw["start"], raw["stop"], raw.get("step", 1)
    for name, v in (("start", start), ("stop", stop), ("step", step)):
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            _fail(source, f"{where} {name} must be a finite number, got {v!r}")
    if not step > 0 or stop < start:
        _fail(source, f"{where} needs step > 0 and stop >= start, got {dict(raw)!r}")
    count = math.floor((stop - start) / step * (1 + 1e-12) + 1e-9) + 1
    if count > 100_000:
        _fail(source, f"{where} has {count} values; at most 100000")
    if all(isinstance(v, int) for v in (start, stop, step)):
        return [start + i * step for i in range(count)]
    # start + i·step rounded to 12 significant digits: 0.4 + 3·0.1 is 0.7, not 0.7000000000000001
    return [float(f"{start + i * step:.12g}") for i in range(count)]


def _set_path(source: str, where: str, scenario: dict, path: str, value) -> None:
    """Put ``value`` at the dotted ``path`` of the scenario mapping (in place)."""
    parts = path.split(".")
    if parts[0] in ("fault", "faults"):
        faults = scenario.setdefault("faults", [])
        if not isinstance(faults, list):
            _fail(source, f"{where}: the base scenario's faults is not an array of tables")
        if parts[0] == "fault":
            index, rest = 0, parts[1:]
        else:
            if len(parts) < 2 or not parts[1].isdigit():
                _fail(source, f"{where}: faults.N.KEY needs a fault number N, got {path!r}")
            index, rest = int(parts[1]), parts[2:]
        if index > len(faults):
            _fail(source, f"{where}: the base scenario has {len(faults)} fault(s); "
                  f"{path!r} names fault {index} (from 0)")
        if index == len(faults):
            faults.append({})
        if not rest:
            if not isinstance(value, Mapping):
                _fail(source, f"{where}: {path} values must be tables of fault keys, got "
                      f"{value!r}")
            faults[index] = {**faults[index], **value}
            return
        if len(rest) != 1:
            _fail(source, f"{where}: {path!r}: a fault key has no sub-keys")
        faults[index][rest[0]] = value
        return
    table = scenario
    for part in parts[:-1]:
        table = table.setdefault(part, {})
        if not isinstance(table, dict):
            _fail(source, f"{where}: {path!r}: {part} is not a table in the base scenario")
    if isinstance(value, Mapping):
        _fail(source, f"{where}: {path} takes a number, string or boolean, got a table")
    table[parts[-1]] = value


def _computer(source: str, where: str, name: str, value, base_dir: Path):
    """Check and normalise a flight-computer option's value."""
    from onboard.controllers import CONTROLLER_NAMES

    if name == "controller":
        if value not in CONTROLLER_NAMES:
            _fail(source, f"{where}: unknown controller {value!r}; expected one of: "
                  f"{', '.join(CONTROLLER_NAMES)}")
        return value
    if name == "twin_model":
        if not isinstance(value, str):
            _fail(source, f"{where}: twin_model must be a model name or a file, got {value!r}")
        if not value:
            return None
        from onboard.twin import ModelStructure, available_models

        is_file = "/" in value or value.endswith((".toml", ".json"))
        resolved = str((base_dir / value).resolve()) if is_file else value
        if not is_file and value not in available_models():
            _fail(source, f"{where}: unknown twin model {value!r}; packaged: "
                  f"{', '.join(available_models())} (or give a file)")
        try:
            ModelStructure.load(resolved)
        except (ValueError, OSError) as exc:
            _fail(source, f"{where}: twin_model {value!r}: {exc}")
        return resolved
    if isinstance(value, bool) or not isinstance(value, int | float) or not (
            math.isfinite(value) and value >= 0):
        _fail(source, f"{where}: excitation_deg must be a finite number >= 0, got {value!r}")
    return float(value)


def _row_label(axes) -> str:
    return ", ".join(f"{k}={_plain(v)}" for k, v in axes)


def _plain(value):
    return json.dumps(value, sort_keys=True) if isinstance(value, Mapping) else value


def load_campaign(path: str | Path) -> Campaign:
    """Read and check a campaign file (or a packaged one by name: ``"severity"``); raises
    CampaignError naming the field. Every flight's scenario is parsed here, so nothing flies
    before the whole campaign is known good."""
    text = str(path)
    if not isinstance(path, Path) and "/" not in text and not text.endswith(".toml"):
        path = CAMPAIGN_DIR / f"{text}.toml"  # a packaged campaign by name
        if not path.is_file():
            names = ", ".join(sorted(p.stem for p in CAMPAIGN_DIR.glob("*.toml")))
            raise CampaignError(f"campaign {text!r}: no such packaged campaign; available: "
                                f"{names} (or give a TOML file)")
    path = Path(path)
    source = path.name
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        _fail(str(path), "file not found")
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        _fail(source, f"not valid TOML: {exc}")
    return parse_campaign(data, source=source, base_dir=path.resolve().parent,
                          default_name=path.stem, spec_path=path)


def parse_campaign(data: Mapping, source: str = "<mapping>", base_dir: Path | None = None,
                   default_name: str = "campaign", spec_path: Path | None = None) -> Campaign:
    from hil.scenario import SCENARIO_DIR, ScenarioError, available_scenarios

    base_dir = Path.cwd() if base_dir is None else base_dir
    unknown = set(data) - {"campaign", "set", "axes", "random"}
    if unknown:
        _fail(source, f"unknown table {sorted(unknown)[0]!r}; expected: campaign, set, axes, "
              "random")
    head = data.get("campaign")
    if not isinstance(head, Mapping):
        _fail(source, "missing [campaign] table (with base = SCENARIO)")
    allowed = ("name", "description", "base", *COMPUTER_AXES)
    for k in head:
        if k not in allowed:
            _fail(source, f"unknown key {k!r} in [campaign]; expected one of: "
                  f"{', '.join(allowed)}")
    for k in ("name", "description", "base"):
        if k in head and not isinstance(head[k], str):
            _fail(source, f"[campaign] {k} must be a string, got {head[k]!r}")
    if "base" not in head:
        _fail(source, "missing required key [campaign] base (a scenario name or TOML file)")
    base = head["base"]
    if "/" in base or base.endswith(".toml"):
        base_path = (base_dir / base).resolve()
    else:
        base_path = SCENARIO_DIR / f"{base}.toml"
        if not base_path.is_file():
            _fail(source, f"[campaign] base: no packaged scenario {base!r}; available: "
                  f"{', '.join(available_scenarios())} (or give a file)")
    try:
        base_data = tomllib.loads(base_path.read_text())
    except OSError as exc:
        _fail(source, f"[campaign] base: cannot read {base_path}: {exc}")
    except tomllib.TOMLDecodeError as exc:
        _fail(source, f"[campaign] base: {base_path.name} is not valid TOML: {exc}")
    base_data.setdefault("name", base_path.stem)
    defaults = {"controller": "dt-mpsp", "twin_model": None, "excitation_deg": None}
    for name in COMPUTER_AXES:
        if name in head:
            defaults[name] = _computer(source, f"[campaign] {name}", name, head[name], base_dir)

    fixed = data.get("set", {})
    if not isinstance(fixed, Mapping):
        _fail(source, "[set] must be a table of path = value")
    base_data = copy.deepcopy(base_data)
    for key, value in _flat_items(fixed):
        if key in COMPUTER_AXES:
            defaults[key] = _computer(source, f"[set] {key}", key, value, base_dir)
        else:
            _set_path(source, f"[set] {key}", base_data, key, value)

    grid_raw = data.get("axes", {})
    if not isinstance(grid_raw, Mapping):
        _fail(source, "[axes] must be a table of path = values")
    grid = {k: _expand_values(source, f"[axes] {k}", v, random=False)
            for k, v in _axis_items(grid_raw)}
    random_raw = data.get("random")
    draws: list[dict] = [{}]
    random_names: tuple[str, ...] = ()
    random_laws: dict = {}
    if random_raw is not None:
        draws, random_laws = _random_draws(source, random_raw)
        random_names = tuple(random_laws)
        overlap = set(random_names) & set(grid)
        if overlap:
            _fail(source, f"[random.axes] {sorted(overlap)[0]} is also in [axes]")
    axis_names = (*grid, *random_names)
    # the flight computer's options do not depend on the rest: each value is checked alone
    for table, laws in (("axes", {k: ("choice", v) for k, v in grid.items()}),
                        ("random.axes", random_laws)):
        for key, (kind, values) in laws.items():
            if key in COMPUTER_AXES:
                if kind != "choice":
                    _fail(source, f"[{table}] {key} must be a list of values")
                for value in values:
                    _computer(source, f"[{table}] {key} = {_plain(value)!r}", key, value,
                              base_dir)

    def scenario_of(values: Mapping, where: str) -> tuple[dict, dict]:
        scenario = copy.deepcopy(base_data)
        computer = dict(defaults)
        for key, value in values.items():
            if key in COMPUTER_AXES:
                computer[key] = _computer(source, where, key, value, base_dir)
            else:
                _set_path(source, where, scenario, key, value)
        return scenario, computer

    def parsed(values: Mapping, where: str):
        scenario, computer = scenario_of(values, where)
        try:
            return scenario, computer, parse_scenario_mapping(scenario, base_path.name)
        except ScenarioError as exc:
            # name the axis when its value alone (on the base) is refused for the same
            # reason; else the row, with every axis' value
            for key, value in values.items():
                alone = f"[{'random.axes' if key in random_names else 'axes'}] {key} = " \
                        f"{_plain(value)!r}"
                try:
                    parse_scenario_mapping(scenario_of({key: value}, alone)[0],
                                           base_path.name)
                except ScenarioError as alone_exc:
                    if str(alone_exc) == str(exc):
                        _fail(source, f"{alone}: {exc}")
            _fail(source, f"{where}: {exc}")

    digest = code_digest()
    flights = []
    combos = itertools.product(*grid.values()) if grid else [()]
    for combo in combos:
        for draw in draws:
            values = dict(zip(grid, combo, strict=True)) | draw
            axes = tuple((k, values[k]) for k in axis_names)
            where = f"flight {len(flights)} ({_row_label(axes)})"
            scenario, computer, parsed_scenario = parsed(values, where)
            flight = Flight(index=len(flights), axes=axes, scenario=scenario,
                            source=base_path.name, **computer)
            flights.append(dataclasses.replace(
                flight, key=flight_key(flight, digest, parsed_scenario)))
    if not flights:
        _fail(source, "the campaign has no flight")
    return Campaign(name=head.get("name", default_name), description=head.get("description", ""),
                    source=spec_path if spec_path is not None else Path(source),
                    axis_names=axis_names, flights=tuple(flights))


def _flat_items(table: Mapping, prefix: str = "") -> Iterator[tuple[str, object]]:
    """``{"initial": {"altitude_ft": 1}}`` and ``{"initial.altitude_ft": 1}`` alike: dotted
    keys (TOML's bare dotted keys arrive as nested tables; a quoted ``"fault.severity"`` is
    one key). A range or distribution table is a value, not a level."""
    for key, value in table.items():
        path = f"{prefix}{key}"
        if isinstance(value, Mapping) and value and not set(value) <= _RANGE_KEYS:
            yield from _flat_items(value, path + ".")
        else:
            yield path, value


_RANGE_KEYS = {"start", "stop", "step", "uniform", "integers"}


def _axis_items(table: Mapping) -> Iterator[tuple[str, object]]:
    return _flat_items(table)


def _random_draws(source: str, raw) -> tuple[list[dict], dict]:
    """``samples`` draws of [random.axes] (a numpy Generator seeded by [random] seed, the axes
    drawn in the file's order), and the axes' laws."""
    import numpy as np

    if not isinstance(raw, Mapping):
        _fail(source, "[random] must be a table")
    for k in raw:
        if k not in ("samples", "seed", "axes"):
            _fail(source, f"unknown key {k!r} in [random]; expected one of: samples, seed, axes")
    samples, seed = raw.get("samples"), raw.get("seed", 0)
    for name, v in (("samples", samples), ("seed", seed)):
        if isinstance(v, bool) or not isinstance(v, int) or v < (1 if name == "samples" else 0):
            _fail(source, f"[random] {name} must be an integer >= "
                  f"{1 if name == 'samples' else 0}, got {v!r}")
    axes_raw = raw.get("axes")
    if not isinstance(axes_raw, Mapping) or not axes_raw:
        _fail(source, "[random.axes] must be a table of path = distribution")
    laws = {k: _expand_values(source, f"[random.axes] {k}", v, random=True)
            for k, v in _axis_items(axes_raw)}
    rng = np.random.default_rng(seed)  # the sampling's own generator (not the noise seed)
    draws = []
    for _ in range(samples):
        draw = {}
        for key, (kind, arg) in laws.items():
            if kind == "choice":
                draw[key] = arg[int(rng.integers(len(arg)))]
            elif kind == "uniform":
                draw[key] = float(rng.uniform(arg[0], arg[1]))
            else:
                draw[key] = int(rng.integers(arg[0], arg[1], endpoint=True))
        draws.append(draw)
    return draws, laws


def parse_scenario_mapping(mapping: Mapping, source: str):
    """The :class:`hil.scenario.Scenario` of a flight's mapping (the scenario file's parser)."""
    from hil.scenario import parse_scenario

    return parse_scenario(mapping, source=source, name=str(mapping.get("name", source)))


# --------------------------------------------------------------------------- cache keys


def code_digest() -> str:
    """The project version and a digest of the code a flight runs (:data:`FLIGHT_CODE`)."""
    version = _project_version()
    h = hashlib.sha256(version.encode())
    for entry in FLIGHT_CODE:
        path = ROOT / entry
        files = sorted(path.rglob("*")) if path.is_dir() else [path]
        for f in files:
            if f.is_file() and f.suffix in (".py", ".toml"):
                h.update(str(f.relative_to(ROOT)).encode())
                h.update(f.read_bytes())
    return f"{version}+{h.hexdigest()[:16]}"


def _project_version() -> str:
    from importlib import metadata

    try:
        return metadata.version("hfv-twin")
    except metadata.PackageNotFoundError:
        return "source"


def flight_key(flight: Flight, digest: str, scenario=None) -> str:
    """The cache key: a hash of the flight's full parsed scenario (every number, as the plant
    gets it), the controller, the twin model (its file's bytes), the excitation and the code
    digest. Not the axes' names: the same flight in two campaigns is one cache entry."""
    if scenario is None:
        scenario = parse_scenario_mapping(flight.scenario, flight.source)
    scenario = dataclasses.replace(scenario, name="", description="")
    model = ""
    if flight.twin_model:
        from onboard.twin import model_path

        model = model_path(flight.twin_model).read_bytes().hex()
    text = json.dumps({"scenario": repr(scenario), "controller": flight.controller,
                       "twin_model": model, "excitation_deg": flight.excitation_deg,
                       "code": digest}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


# --------------------------------------------------------------------------- one flight


def fly(flight: Flight) -> dict:
    """Fly one row: :func:`hfv.sim.simulate` of its scenario and flight-computer options, as
    ``hfv sim SCENARIO --controller C [--twin-model M] [--excitation-deg X] --json`` does.
    Never raises for the flight's sake: an exception is a row with ``status = "error"`` and the
    error's text (a vehicle lost is ``status = "lost"`` with ``lost`` saying why)."""
    from hfv.sim import simulate
    from onboard.flight_computer import FlightComputerConfig, configure

    try:
        scenario = parse_scenario_mapping(flight.scenario, flight.source)
        config = configure(FlightComputerConfig(), flight.excitation_deg, flight.twin_model)
        result = simulate(scenario, flight.controller, config)
    except Exception as exc:  # the flight's failure is a value (a row), never a lost campaign
        return row_of(flight, None, error=_error_text(exc))
    return row_of(flight, result)


def _error_text(exc: BaseException) -> str:
    where = traceback.extract_tb(exc.__traceback__)
    last = f" ({Path(where[-1].filename).name}:{where[-1].lineno})" if where else ""
    return f"{type(exc).__name__}: {exc}{last}"


def _first_fault(flight: Flight):
    try:
        faults = parse_scenario_mapping(flight.scenario, flight.source).faults
    except Exception:
        return None
    return faults[0] if faults else None


#: hfv sim's figures of a phase (before_fault / after_fault), flattened as PHASE_KEY.
PHASE_KEYS = ("altitude_error_rms_m", "altitude_error_max_m", "speed_error_rms_mps",
              "speed_error_max_mps", "samples")
#: The final true state's columns (hil.state.S order; ft, ft/s, rad, rad/s, modal units).
FINAL_STATE_COLUMNS = ("final_h_ft", "final_v_fps", "final_alpha_rad", "final_theta_rad",
                       "final_q_rad_s", "final_eta1", "final_eta1_dot", "final_eta2",
                       "final_eta2_dot")


def row_of(flight: Flight, result: dict | None, error: str | None = None) -> dict:
    """The table's row of a flight: its axes, what it flew, and ``hfv sim --json``'s figures
    flattened (``after_fault.altitude_error_rms_m`` → ``after_fault_altitude_error_rms_m``).
    Every row has every column (nan / None where a figure does not exist)."""
    nan = math.nan
    row: dict = {"flight": flight.index, "key": flight.key}
    for name, value in flight.axes:
        row[name] = _plain(value)
    fault = _first_fault(flight)
    row.update({
        "scenario": str(flight.scenario.get("name", flight.source)),
        "controller": flight.controller,
        "twin_model": Path(flight.twin_model).stem if flight.twin_model else "",
        "seed": flight.scenario.get("seed"),
        "duration_s": float(flight.scenario.get("duration_s", nan)),
        "fault_unit": fault.unit if fault else None,
        "fault_type": fault.type if fault else None,
        "fault_severity": fault.severity if fault else nan,
        "fault_time_s": fault.time_s if fault else nan,
    })
    r = result or {}
    status = "error" if error else ("lost" if r.get("lost") else "ok")
    row.update({"status": status, "lost": r.get("lost"), "error": error,
                "sim_time_s": r.get("sim_time_s", nan)})
    for phase in ("before_fault", "after_fault"):
        figures = r.get(phase) or {}
        for k in PHASE_KEYS:
            v = figures.get(k)
            row[f"{phase}_{k}"] = (int(v) if v is not None else 0) if k == "samples" else (
                float(v) if v is not None else nan)
    for phase in ("before_fault", "after_fault"):
        nrmse = r.get(f"twin_nrmse_{phase}") or {}
        for c in ("CL", "CD", "CM"):
            row[f"twin_nrmse_{phase}_{c}"] = float(nrmse.get(c, nan))
    for k in ("estimator_alpha_error_rms_deg", "raw_alpha_error_rms_deg", "excitation_deg"):
        row[k] = float(r.get(k, nan))
    for k in ("control_updates", "holds", "mpsp_failures"):
        row[k] = r.get(k)
    changes = r.get("twin_changes") or []
    onset = fault.time_s if fault else None
    after = [c["t_detected_s"] for c in changes if onset is not None
             and c["t_detected_s"] >= onset]
    row.update({
        "twin_changes": json.dumps(changes),
        "twin_changes_count": len(changes) if result else None,
        # the twin's first change detected at or after the first fault's onset, s
        "detection_time_s": min(after) if after else nan,
        "detection_delay_s": min(after) - onset if after else nan,
        # changes detected before any fault: false alarms
        "false_detections": (sum(1 for c in changes if onset is None
                                 or c["t_detected_s"] < onset) if result else None),
    })
    final = r.get("final_state") or [nan] * len(FINAL_STATE_COLUMNS)
    row.update({k: float(v) for k, v in zip(FINAL_STATE_COLUMNS, final, strict=True)})
    solve = r.get("mpsp_solve_ms") or {}
    row.update({"mpsp_solve_ms_p50": float(solve.get("p50", nan)),
                "mpsp_solve_ms_p99": float(solve.get("p99", nan)),
                "mpsp_solve_ms_max": float(solve.get("max", nan)),
                "wall_time_s": float(r.get("wall_time_s", nan)),
                "cpu_time_s": float(r.get("cpu_time_s", nan))})
    return row


# --------------------------------------------------------------------------- the cache


class Cache:
    """One JSON file per flight (``flights/KEY.json``: the row without the campaign's axis
    columns), written whole (temporary file, then rename) by the process that gathers the
    results, so a Ctrl-C never leaves half a row and the workers need no shared disk."""

    def __init__(self, folder: Path):
        self.folder = Path(folder) / "flights"
        self.folder.mkdir(parents=True, exist_ok=True)

    def path(self, key: str) -> Path:
        return self.folder / f"{key}.json"

    def get(self, flight: Flight) -> dict | None:
        try:
            result = json.loads(self.path(flight.key).read_text())
        except (OSError, ValueError):
            return None
        # the row's position and axes are the campaign's, not the flight's
        row = _head(flight) | result
        return row if ROW_COLUMNS <= set(row) else None  # an entry of other code: fly again

    def put(self, flight: Flight, row: dict) -> None:
        # the flight's columns, not the campaign's (its row number, its axes' names): the
        # same flight in another campaign, with other axes, is the same entry
        result = {k: v for k, v in row.items() if k in ROW_COLUMNS and k != "flight"}
        tmp = self.path(flight.key).with_suffix(".tmp")
        tmp.write_text(json.dumps(result))
        os.replace(tmp, self.path(flight.key))


#: The columns of every row whatever the campaign's axes (its axes' columns come first).
ROW_COLUMNS = frozenset(row_of(Flight(index=0, axes=(), scenario={}, source="", controller="",
                                      twin_model=None, excitation_deg=None), None))


def _head(flight: Flight) -> dict:
    head = {"flight": flight.index, "key": flight.key}
    head.update({name: _plain(value) for name, value in flight.axes})
    return head


# --------------------------------------------------------------------------- execution


def run_flights(flights: list[Flight], scheduler: str | None, workers: int) -> Iterator[dict]:
    """Fly ``flights``; yield each row as it arrives (in any order). ``scheduler`` None: a
    local process pool; ``"local"``: a Dask LocalCluster; ``tcp://...``: that Dask cluster."""
    if not flights:
        return
    if scheduler is None:
        yield from _run_pool(flights, workers)
    else:
        yield from _run_dask(flights, scheduler, workers)


def _run_pool(flights: list[Flight], workers: int) -> Iterator[dict]:
    """The local pool: at most ``workers`` flights in flight at once. When a worker process
    dies (a crash, the OOM killer) the pool is replaced and the flights it was flying are
    flown again one at a time, so a flight that kills its worker again is known: after
    :data:`MAX_WORKER_DEATHS` deaths alone it is an error row (not cached)."""
    suspects: list[Flight] = []
    for flight, row in _pool_pass(flights, workers):
        if row is None:
            suspects.append(flight)
        else:
            yield row
    for flight in sorted(suspects, key=lambda f: f.index):
        for _death in range(MAX_WORKER_DEATHS):
            (_, row), = _pool_pass([flight], 1)
            if row is not None:
                yield row
                break
        else:
            yield row_of(flight, None, error=f"worker lost: the worker process died "
                         f"{MAX_WORKER_DEATHS} times flying it alone") | {"_retry": True}


def _pool_pass(flights: list[Flight], workers: int) -> Iterator[tuple[Flight, dict | None]]:
    """(flight, row) as they finish; (flight, None) for those a dead worker took along."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    # spawn: workers start clean (no copy of this process' threads, tqdm's included)
    context = multiprocessing.get_context("spawn")
    queue = list(reversed(flights))
    while queue:
        pool = ProcessPoolExecutor(max_workers=min(workers, len(queue)), mp_context=context,
                                   initializer=_worker_ignores_sigint)
        running: dict = {}
        broken = False
        try:
            while queue or running:
                while queue and len(running) < workers and not broken:
                    flight = queue.pop()
                    running[pool.submit(fly, flight)] = flight
                if not running:
                    break
                try:
                    done, _ = wait(running, return_when=FIRST_COMPLETED)
                except KeyboardInterrupt:
                    # Ctrl-C: nothing new starts; the flights in the air land and are kept
                    # (a second Ctrl-C stops at once)
                    queue.clear()
                    print("hfv campaign: stopping: the flights in progress finish first "
                          "(Ctrl-C again to stop at once)", file=sys.stderr)
                    try:
                        done, _ = wait(running)
                    except KeyboardInterrupt:
                        pool.shutdown(wait=False, cancel_futures=True)
                        raise
                    for future in done:
                        with contextlib.suppress(BrokenProcessPool):
                            yield running[future], future.result()
                    raise
                for future in done:
                    flight = running.pop(future)
                    try:
                        yield flight, future.result()
                    except BrokenProcessPool:
                        broken = True
                        yield flight, None
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
        if not broken:
            return


def _worker_ignores_sigint() -> None:
    """Ctrl-C is the campaign's (it stops submitting and keeps what is cached): the workers
    finish the flight they fly instead of dying with a traceback each."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _run_dask(flights: list[Flight], scheduler: str, workers: int) -> Iterator[dict]:
    from dask.distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler == "local":
        import logging

        # one thread per worker: a flight is Python bound (the GIL); closing the workers of a
        # loaded machine can take longer than the nanny's patience, which is no news
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=logging.ERROR)
        client = Client(cluster)
    else:
        client = Client(scheduler, timeout=30)
    try:
        # one task per flight, keyed by its cache key; Dask re-runs a task whose worker was
        # lost (up to distributed.scheduler.allowed-failures times) before KilledWorker
        futures = [client.submit(fly, f, key=f"hfv-flight-{f.key}-{f.index}", pure=False)
                   for f in flights]
        by_key = {fut.key: f for fut, f in zip(futures, flights, strict=True)}
        try:
            for future in as_completed(futures):
                try:
                    yield future.result()
                except Exception as exc:  # KilledWorker, lost connection: not cached
                    yield row_of(by_key[future.key], None,
                                 error=f"worker lost: {type(exc).__name__}: {exc}") | {
                                     "_retry": True}
        finally:
            client.cancel(futures)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


# --------------------------------------------------------------------------- the command


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hfv campaign",
        description="Fly a campaign of in-process flights (hfv sim's) over faults, seeds and "
        "controllers; one table (Parquet and CSV), a summary, report.md and figures. Results "
        "are cached per flight: the same command after a Ctrl-C goes on, with more seeds it "
        "flies only the new ones. Exit 0; 1 when some flights raised an error (their rows "
        "say which); 2 for a bad campaign file; 130 when stopped (the flights done are kept).")
    p.add_argument("spec", help="the campaign file (TOML), or a packaged campaign's name "
                   "(severity: hfv/campaigns/severity.toml)")
    p.add_argument("--out", default=None,
                   help="output folder, also the cache (default runs/campaign-NAME)")
    p.add_argument("--scheduler", default=None, metavar="local|tcp://HOST:8786",
                   help="run on Dask: 'local' starts a LocalCluster, an address uses that "
                        "cluster (its workers need this package installed); default: a "
                        "process pool on this machine")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes of the pool or the LocalCluster (default: every core)")
    p.add_argument("--estimate", action="store_true",
                   help="say how many flights and how long on this machine, and stop")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar (also without a terminal), summary only")
    return p


def missing_extras(scheduler: str | None) -> list[str]:
    """The packages of the ``campaign`` extra this campaign needs and cannot import: pyarrow
    for the table always, dask.distributed with a ``--scheduler``."""
    import importlib.util

    needed = ["pyarrow"] + (["dask.distributed"] if scheduler is not None else [])
    missing = []
    for name in needed:
        try:
            found = importlib.util.find_spec(name) is not None
        except ModuleNotFoundError:  # a parent package (dask) missing
            found = False
        if not found:
            missing.append(name)
    return missing


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.workers is not None and args.workers < 1:
        print("hfv campaign: --workers must be >= 1", file=sys.stderr)
        return EXIT_BAD_SPEC
    if args.scheduler is not None and not (args.scheduler == "local"
                                           or "://" in args.scheduler):
        print(f"hfv campaign: --scheduler must be 'local' or an address like "
              f"tcp://HOST:8786, got {args.scheduler!r}", file=sys.stderr)
        return EXIT_BAD_SPEC
    missing = missing_extras(args.scheduler)
    if missing:  # said before anything flies, not after the last flight
        print(f"hfv campaign: needs {', '.join(missing)}, not installed: pip install "
              "'hfv-twin[campaign]'", file=sys.stderr)
        return EXIT_BAD_SPEC
    try:
        campaign = load_campaign(args.spec)
    except CampaignError as exc:
        print(f"hfv campaign: {exc}", file=sys.stderr)
        return EXIT_BAD_SPEC
    workers = args.workers or os.cpu_count() or 1
    out = Path(args.out) if args.out else Path("runs") / f"campaign-{campaign.name}"
    cache = Cache(out)
    rows: dict[int, dict] = {}
    for flight in campaign.flights:
        row = cache.get(flight)
        if row is not None:
            rows[flight.index] = row
    todo = [f for f in campaign.flights if f.index not in rows]
    where = ("a process pool" if args.scheduler is None else
             "a Dask LocalCluster" if args.scheduler == "local" else args.scheduler)
    print(f"hfv campaign {campaign.name}: {len(campaign.flights)} flights "
          f"({len(rows)} cached, {len(todo)} to fly) on {where}"
          f"{'' if args.scheduler not in (None, 'local') else f' of {workers} workers'}; "
          f"out {out}", file=sys.stderr)
    if args.estimate:
        print(estimate(todo, workers, cache), file=sys.stderr)
        return EXIT_OK
    quiet = args.quiet or not sys.stderr.isatty()
    started, load0 = time.perf_counter(), os.getloadavg()
    interrupted = False
    flown = 0
    loads: list[float] = []  # the 1-minute load average as each flight lands
    try:
        for row in _with_progress(run_flights(todo, args.scheduler, workers), len(todo),
                                  quiet):
            retry = row.pop("_retry", False)
            if not retry:
                cache.put(campaign.flights[row["flight"]], row)
            rows[row["flight"]] = row
            flown += 1
            loads.append(os.getloadavg()[0])
    except KeyboardInterrupt:
        interrupted = True
    wall = time.perf_counter() - started
    table = [rows[i] for i in sorted(rows)]
    from hfv.campaign_report import write_outputs

    run = {"campaign": campaign.name, "spec": str(campaign.source),
           "flights": len(campaign.flights), "flown": flown,
           "cached": len(campaign.flights) - len(todo), "wall_time_s": wall,
           "flights_per_s": flown / wall if wall > 0 and flown else None,
           "scheduler": args.scheduler or "pool", "workers": workers,
           "loadavg_start": load0, "loadavg_end": os.getloadavg(),
           "loadavg_1min_mean": sum(loads) / len(loads) if loads else None,
           "cpu_count": os.cpu_count(), "interrupted": interrupted,
           "complete": len(table) == len(campaign.flights)}
    summary_text = write_outputs(out, campaign, table, run)
    print(summary_text)
    if interrupted:
        print(f"hfv campaign: stopped; {len(table)} of {len(campaign.flights)} flights are "
              f"cached in {out}: the same command goes on", file=sys.stderr)
        return EXIT_INTERRUPTED
    return EXIT_FLIGHT_ERRORS if any(r["status"] == "error" for r in table) else EXIT_OK


def _with_progress(rows: Iterator[dict], total: int, quiet: bool) -> Iterator[dict]:
    from tqdm import tqdm

    failed = lost = 0
    with tqdm(total=total, unit="flight", desc="flights", disable=quiet or total == 0,
              dynamic_ncols=True) as bar:
        for row in rows:
            failed += row["status"] == "error"
            lost += row["status"] == "lost"
            bar.set_postfix(failed=failed, lost=lost, refresh=False)
            bar.update(1)
            yield row


def estimate(todo: list[Flight], workers: int, cache: Cache | None = None) -> str:
    """How long ``todo`` takes here: the first flight to fly is flown and timed in this
    process (after a 0.2 s warm-up flight: the imports and the compiled kernels' loading, once
    per worker), and its time scaled by each flight's duration, divided among the workers (at
    most the cores). The timed flight goes into the cache: it is not flown again."""
    if not todo:
        return "estimate: nothing to fly (every flight is cached)"
    from hfv.sim import simulate
    from hil.scenario import load_scenario

    simulate(dataclasses.replace(load_scenario("paper"), duration_s=0.2), todo[0].controller)
    first = todo[0]
    t0 = time.perf_counter()
    row = fly(first)
    seconds_one = time.perf_counter() - t0
    if cache is not None and row["status"] != "error":
        cache.put(first, row)
    d_first = max(float(first.scenario.get("duration_s", 1.0)), 1e-9)
    total = sum(seconds_one * float(f.scenario.get("duration_s", 0.0)) / d_first for f in todo)
    parallel = max(1, min(workers, os.cpu_count() or 1))
    seconds = total / parallel
    load = os.getloadavg()
    note = f" (it failed: {row['error']})" if row["status"] == "error" else ""
    return (f"estimate: {len(todo)} flights; one {d_first:g} s flight ({first.controller}) took "
            f"{seconds_one:.2f} s here{note}; {total:.0f} s of flying on {parallel} workers "
            f"≈ {_duration(seconds)} ({len(todo) / seconds:.2f} flights/s) at load average "
            f"{load[0]:.1f} on {os.cpu_count()} cores (other work on the machine slows it)")


def _duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


if __name__ == "__main__":
    sys.exit(main())
