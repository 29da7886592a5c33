"""hfv campaign (issue 15): the campaign file, flights as pure functions of their row, the cache,
the pool and Dask's LocalCluster giving one table, failed flights as rows, the statistics.

Flights of 1-2 s (the Table 1 damage moved to 1 s) keep the campaigns short.
"""

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from hfv import campaign as hc
from hfv.campaign import MEASURED_COLUMNS, CampaignError, load_campaign, parse_campaign
from hfv.campaign_report import paired_differences, read_table, summarise, t_interval
from hil.scenario import SCENARIO_DIR

SHORT = """
[campaign]
name = "short"
base = "paper"
[set]
duration_s = 2.0
"fault.time_s" = 1.0
[axes]
controller = ["dt-mpsp", "loe-ftc"]
seed = {SEEDS}
"""


def _spec(tmp_path, text, name="spec.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def _deterministic(rows):
    """The rows without what the machine measured (wall clock, CPU, solve times)."""
    return json.dumps([{k: v for k, v in r.items() if k not in MEASURED_COLUMNS}
                       for r in rows])


# --------------------------------------------------------------------------- the spec


def test_grid_crosses_the_axes_in_order_with_ranges_of_clean_values(tmp_path):
    spec = _spec(tmp_path, """
[campaign]
base = "paper"
[axes]
controller = ["dt-mpsp", "nominal-mpsp"]
"fault.severity" = { start = 0.4, stop = 1.0, step = 0.1 }
seed = { start = 1, stop = 3 }
""")
    c = load_campaign(spec)
    assert len(c.flights) == 2 * 7 * 3
    assert c.axis_names == ("controller", "fault.severity", "seed")
    severities = [dict(f.axes)["fault.severity"] for f in c.flights[:21:3]]
    assert severities == [0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]
    first, last = c.flights[0], c.flights[-1]
    assert dict(first.axes) == {"controller": "dt-mpsp", "fault.severity": 0.4, "seed": 1}
    assert first.scenario["faults"][0]["severity"] == 0.4 and first.scenario["seed"] == 1
    assert last.controller == "nominal-mpsp" and last.scenario["seed"] == 3
    assert len({f.key for f in c.flights}) == len(c.flights)  # every flight its own key


def test_bare_dotted_keys_are_the_quoted_ones_and_sensor_faults_and_effects_are_axes(tmp_path):
    a = load_campaign(_spec(tmp_path, """
[campaign]
base = "paper"
[axes]
fault.unit = ["gyro"]
fault.type = ["wrong"]
fault.severity = [0.002]
hidden_effects.CM_q = [0.0, -2.0]
initial.altitude_ft = [85000.0]
""", "a.toml"))
    b = load_campaign(_spec(tmp_path, """
[campaign]
base = "paper"
[axes]
"fault" = [{ unit = "gyro", type = "wrong", severity = 0.002 }]
"hidden_effects.CM_q" = [0.0, -2.0]
"initial.altitude_ft" = [85000.0]
""", "b.toml"))
    assert [f.key for f in a.flights] == [f.key for f in b.flights]
    assert a.flights[1].scenario["hidden_effects"]["CM_q"] == -2.0
    assert a.flights[0].scenario["faults"][0]["unit"] == "gyro"


def test_random_sampling_is_seeded_and_paired_across_the_grid(tmp_path):
    text = """
[campaign]
base = "paper"
[axes]
controller = ["dt-mpsp", "loe-ftc"]
[random]
samples = 5
seed = 11
[random.axes]
"fault.severity" = { uniform = [0.4, 1.0] }
seed = { integers = [1, 1000] }
"fault.time_s" = [5.0, 10.0]
"""
    one, two = load_campaign(_spec(tmp_path, text)), load_campaign(_spec(tmp_path, text))
    assert [f.key for f in one.flights] == [f.key for f in two.flights]  # seeded
    assert len(one.flights) == 10
    draws = [dict(f.axes) for f in one.flights]
    for d, e in zip(draws[:5], draws[5:], strict=True):  # the two controllers, same draws
        assert {k: v for k, v in d.items() if k != "controller"} == {
            k: v for k, v in e.items() if k != "controller"}
    assert all(0.4 <= d["fault.severity"] < 1.0 and 1 <= d["seed"] <= 1000 for d in draws)
    assert len({d["seed"] for d in draws[:5]}) > 1


@pytest.mark.parametrize(("text", "message"), [
    ("[campaign]\nbase = 'paper'\n[axis]\nseed = [1]\n", "unknown table 'axis'"),
    ("[campaign]\n[axes]\nseed = [1]\n", r"missing required key \[campaign\] base"),
    ("[campaign]\nbase = 'nowhere'\n", r"\[campaign\] base: no packaged scenario 'nowhere'"),
    ("[campaign]\nbase = 'paper'\n[axes]\ncontroller = ['dt-mpsp', 'pid']\n",
     r"\[axes\] controller = 'pid'.*unknown controller 'pid'"),
    ("[campaign]\nbase = 'paper'\n[axes]\n'fault.severity' = [0.6, 2.5]\n",
     r"\[axes\] fault.severity = 2.5.*\[\[faults\]\] #1 severity .* must be in \(0, 2\]"),
    ("[campaign]\nbase = 'paper'\n[axes]\n'initial.altitud_ft' = [85000.0]\n",
     r"\[axes\] initial.altitud_ft = 85000.0.*unknown key 'altitud_ft' in \[initial\]"),
    ("[campaign]\nbase = 'paper'\n[axes]\nseed = { start = 3, stop = 1 }\n",
     r"\[axes\] seed needs step > 0 and stop >= start"),
    ("[campaign]\nbase = 'paper'\n[axes]\nseed = []\n", r"\[axes\] seed is an empty list"),
    ("[campaign]\nbase = 'paper'\n[axes]\ntwin_model = ['no_such_model']\n",
     r"\[axes\] twin_model = 'no_such_model'.*unknown twin model"),
    ("[campaign]\nbase = 'paper'\n[axes]\n'fault.unit' = ['engine']\n",
     r"\[axes\] fault.unit = 'engine'.*fault engine/damage does not exist"),
    ("[campaign]\nbase = 'paper'\n[random]\nsamples = 0\n[random.axes]\nseed = [1]\n",
     r"\[random\] samples must be an integer >= 1"),
    ("[campaign]\nbase = 'paper'\n[random]\nsamples = 2\n[random.axes]\n"
     "seed = { uniform = [2, 1] }\n", r"\[random.axes\] seed uniform must be \[lo, hi\]"),
    # each value alone is fine, the combination is not: the flight's row is named
    ("[campaign]\nbase = 'paper'\n[axes]\nduration_s = [30.0, 8.0]\n"
     "'fault.time_s' = [5.0, 9.0]\n",
     r"flight 3 \(duration_s=8.0, fault.time_s=9.0\).*time_s = 9.0 is outside the flight"),
])
def test_a_bad_spec_is_refused_naming_the_field(tmp_path, text, message):
    with pytest.raises(CampaignError, match=message):
        load_campaign(_spec(tmp_path, text))


def test_the_command_refuses_a_bad_spec_before_anything_flies(tmp_path, capsys):
    spec = _spec(tmp_path, "[campaign]\nbase = 'paper'\n[axes]\ncontroller = ['dt-mpc']\n")
    out = tmp_path / "out"
    assert hc.main([str(spec), "--out", str(out)]) == hc.EXIT_BAD_SPEC
    assert "unknown controller 'dt-mpc'" in capsys.readouterr().err
    assert not out.exists()
    from hfv.cli import main as hfv_main

    assert hfv_main(["campaign", str(spec), "--out", str(out)]) == hc.EXIT_BAD_SPEC


def test_the_shipped_campaign_is_table_1_severities_onsets_seeds_and_controllers():
    c = load_campaign("severity")
    axes = [dict(f.axes) for f in c.flights]
    assert sorted({a["fault.severity"] for a in axes}) == [0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]
    assert {a["controller"] for a in axes} == {"dt-mpsp", "nominal-mpsp", "loe-ftc",
                                               "oracle-mpsp"}
    assert sorted({a["seed"] for a in axes}) == list(range(1, 11))
    assert len({a["fault.time_s"] for a in axes}) >= 3
    assert len(c.flights) == 7 * 3 * 10 * 4
    assert c.axis_names[0] == "seed"  # seed by seed: a stopped run holds whole seeds
    assert all(f.scenario["faults"][0]["unit"] == "airframe" for f in c.flights)


def test_the_wheel_ships_the_campaigns_and_the_command_has_plain_help(tmp_path):
    from test_newcomer import _built_files, _sections, _undocumented

    assert {"hfv/campaign.py", "hfv/campaign_report.py",
            "hfv/campaigns/severity.toml"} <= _built_files(tmp_path)
    done = subprocess.run([sys.executable, "-m", "hfv", "campaign", "--help"],
                          capture_output=True, text=True, timeout=120, check=True)
    description, sections = _sections(done.stdout)
    assert description.rstrip().endswith(".") and "``" not in done.stdout
    assert all(_undocumented(lines) == [] for lines in sections)


# --------------------------------------------------------------------------- flights


@pytest.fixture(scope="module")
def pool_run(tmp_path_factory):
    """4 flights of 2 s (2 controllers x 2 seeds) on the process pool."""
    folder = tmp_path_factory.mktemp("pool")
    spec = _spec(folder, SHORT.replace("{SEEDS}", "[1, 2]"))
    out = folder / "out"
    assert hc.main([str(spec), "--out", str(out), "--workers", "2", "--quiet"]) == hc.EXIT_OK
    return spec, out, read_table(out / "flights.parquet")


def test_a_row_is_the_flight_of_hfv_sim_for_that_scenario_and_seed(pool_run, tmp_path):
    _, _, rows = pool_run
    row = next(r for r in rows if r["controller"] == "loe-ftc" and r["seed"] == 2)
    text = (SCENARIO_DIR / "paper.toml").read_text()
    text = text.replace("seed = 1", "seed = 2").replace("duration_s = 30.0", "duration_s = 2.0")
    text = text.replace("time_s = 10.0", "time_s = 1.0")
    (tmp_path / "row.toml").write_text(text)
    done = subprocess.run([sys.executable, "-m", "hfv", "sim", str(tmp_path / "row.toml"),
                           "--controller", "loe-ftc", "--json"], capture_output=True,
                          text=True, timeout=300, check=True)
    sim = json.loads(done.stdout)
    assert [row[k] for k in hc.FINAL_STATE_COLUMNS] == sim["final_state"]
    for phase in ("before_fault", "after_fault"):
        for k, v in sim[phase].items():
            assert row[f"{phase}_{k}"] == v
        for c, v in (sim[f"twin_nrmse_{phase}"] or {}).items():
            assert row[f"twin_nrmse_{phase}_{c}"] == v
    assert json.loads(row["twin_changes"]) == sim["twin_changes"]
    for k in ("control_updates", "holds", "mpsp_failures", "sim_time_s", "lost",
              "estimator_alpha_error_rms_deg", "raw_alpha_error_rms_deg"):
        assert row[k] == sim[k], k
    assert row["status"] == "ok" and row["fault_time_s"] == 1.0 and row["fault_severity"] == 0.6


@pytest.mark.loopback
def test_the_pool_and_a_dask_local_cluster_give_the_same_table(pool_run, tmp_path):
    spec, _, pool_rows = pool_run
    out = tmp_path / "dask"
    assert hc.main([str(spec), "--out", str(out), "--workers", "2", "--scheduler", "local",
                    "--quiet"]) == hc.EXIT_OK
    dask_rows = read_table(out / "flights.parquet")
    assert len(dask_rows) == 4
    assert _deterministic(dask_rows) == _deterministic(pool_rows)
    assert (out / "flights.csv").read_text().count("\n") == 5  # header + 4 rows


@pytest.mark.loopback
def test_an_existing_dask_cluster_by_its_address_gives_the_same_table(pool_run, tmp_path):
    from dask.distributed import LocalCluster

    spec, _, pool_rows = pool_run
    out = tmp_path / "tcp"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://")
        assert hc.main([str(spec), "--out", str(out), "--scheduler",
                        cluster.scheduler_address, "--quiet"]) == hc.EXIT_OK
    assert _deterministic(read_table(out / "flights.parquet")) == _deterministic(pool_rows)
    assert json.loads((out / "campaign.json").read_text())["scheduler"].startswith("tcp://")


def test_the_outputs_are_written(pool_run):
    _, out, rows = pool_run
    assert [r["flight"] for r in rows] == [0, 1, 2, 3]
    assert {r["status"] for r in rows} == {"ok"}
    run = json.loads((out / "campaign.json").read_text())
    assert run["flown"] == 4 and run["complete"] and run["flights_per_s"] > 0
    report = (out / "report.md").read_text()
    assert "Paired differences against dt-mpsp" in report and "loe-ftc" in report
    assert (out / "figures" / "error_vs_severity.png").stat().st_size > 0


def test_more_seeds_fly_only_the_new_flights(pool_run, tmp_path):
    spec, out, rows = pool_run
    import shutil

    mine = tmp_path / "out"
    shutil.copytree(out / "flights", mine / "flights")
    more = _spec(tmp_path, SHORT.replace("{SEEDS}", "[1, 2, 3]"))
    assert hc.main([str(more), "--out", str(mine), "--workers", "2", "--quiet"]) == hc.EXIT_OK
    run = json.loads((mine / "campaign.json").read_text())
    assert (run["flights"], run["cached"], run["flown"]) == (6, 4, 2)
    again = read_table(mine / "flights.parquet")
    old = {(r["controller"], r["seed"]): r for r in rows}
    # the cached rows come back as they were (measured columns included: not flown again)
    for r in again:
        if (r["controller"], r["seed"]) in old:
            assert json.dumps(r) == json.dumps(old[(r["controller"], r["seed"])] | {
                "flight": r["flight"]})


@pytest.mark.loopback
def test_ctrl_c_keeps_the_flights_done_and_in_progress_and_a_rerun_goes_on(tmp_path):
    import os
    import signal
    import time

    # 20 flights: enough left to fly when the first lands that the Ctrl-C cannot come after
    # the last (with 6, a loaded machine once let the campaign end first: exit 0)
    spec = _spec(tmp_path, SHORT.replace("{SEEDS}", str(list(range(1, 11)))).replace(
        "2.0", "1.0").replace('"fault.time_s" = 1.0', '"fault.time_s" = 0.5'))
    out = tmp_path / "out"
    # as from a terminal: SIGINT at its default (a pytest-xdist worker ignores it, and a child
    # started with SIGINT ignored keeps ignoring it: Python then installs no Ctrl-C handler)
    child = subprocess.Popen([sys.executable, "-m", "hfv", "campaign", str(spec), "--out",
                              str(out), "--workers", "2", "--quiet"], start_new_session=True,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 300  # a hang guard only
    while not list((out / "flights").glob("*.json")) and time.monotonic() < deadline:
        time.sleep(0.1)
    os.killpg(child.pid, signal.SIGINT)  # Ctrl-C at a terminal: the whole process group
    _, err = child.communicate(timeout=300)
    assert child.returncode == hc.EXIT_INTERRUPTED, err
    assert "the same command goes on" in err and "Traceback" not in err
    cached = len(list((out / "flights").glob("*.json")))
    assert 1 <= cached < 20
    run = json.loads((out / "campaign.json").read_text())
    assert run["interrupted"] and run["flown"] == cached  # what landed is kept
    assert hc.main([str(spec), "--out", str(out), "--workers", "2", "--quiet"]) == hc.EXIT_OK
    run = json.loads((out / "campaign.json").read_text())
    assert (run["cached"], run["flown"], run["complete"]) == (cached, 20 - cached, True)


def test_a_failing_flight_and_a_lost_vehicle_are_rows_and_the_others_fly(tmp_path):
    c = load_campaign(_spec(tmp_path, SHORT.replace("{SEEDS}", "[1]").replace(
        "2.0", "1.0").replace('"fault.time_s" = 1.0', '"fault.time_s" = 0.5')))
    good = c.flights[0]
    broken = dict(good.scenario)
    del broken["seed"]  # past the campaign's checks: fly() must turn it into a row
    bad = dataclasses.replace(good, index=1, scenario=broken, key="bad")
    # the elevator loses all effectiveness: nominal-mpsp loses the vehicle (test_newcomer)
    lost = load_campaign(_spec(tmp_path, """
[campaign]
base = "paper"
controller = "nominal-mpsp"
[set]
duration_s = 10.0
fault = { unit = "elevator", type = "loss_of_effectiveness", severity = 0.0, time_s = 1.0 }
""", "lost.toml")).flights[0]
    lost = dataclasses.replace(lost, index=2)
    rows = sorted(hc.run_flights([good, bad, lost], None, 2), key=lambda r: r["flight"])
    assert [r["status"] for r in rows] == ["ok", "error", "lost"]
    assert "missing required key seed" in rows[1]["error"]
    assert math.isnan(rows[1]["after_fault_altitude_error_rms_m"])
    assert rows[2]["lost"].startswith("alpha") and 1.0 < rows[2]["sim_time_s"] < 10.0
    assert rows[2]["fault_type"] == "loss_of_effectiveness" and rows[2]["error"] is None
    from hfv.campaign_report import write_table

    write_table(rows, tmp_path)  # a table with an error row is a table
    assert [r["status"] for r in read_table(tmp_path / "flights.parquet")] == [
        "ok", "error", "lost"]
    summary = summarise(rows, ("controller", "seed"))
    assert summary["controllers"]["nominal-mpsp"]["fraction_lost"] == 1.0
    assert summary["controllers"]["dt-mpsp"]["errors"] == 1


class _KillsItsWorker:
    """Unpickled in a worker, it ends that process at once (as a crash or the OOM killer)."""

    def __reduce__(self):
        import os

        return (os._exit, (9,))


def test_a_flight_that_kills_its_worker_is_an_error_row_and_the_others_fly(tmp_path):
    c = load_campaign(_spec(tmp_path, SHORT.replace("{SEEDS}", "[1, 2]").replace(
        "2.0", "1.0").replace('"fault.time_s" = 1.0', '"fault.time_s" = 0.5')))
    good = list(c.flights[:3])
    killer = dataclasses.replace(good[0], index=3, key="killer",
                                 scenario=dict(good[0].scenario, seed=_KillsItsWorker()))
    rows = sorted(hc.run_flights([*good, killer], None, 2), key=lambda r: r["flight"])
    assert [r["status"] for r in rows] == ["ok", "ok", "ok", "error"]
    assert rows[3]["error"].startswith("worker lost") and rows[3]["_retry"]  # not cached
    assert not any("_retry" in r for r in rows[:3])


def test_the_estimate_says_how_many_and_how_long_and_caches_the_timed_flight(tmp_path,
                                                                             capsys):
    spec = _spec(tmp_path, SHORT.replace("{SEEDS}", "[1]").replace("2.0", "1.0").replace(
        '"fault.time_s" = 1.0', '"fault.time_s" = 0.5'))
    out = tmp_path / "out"
    assert hc.main([str(spec), "--out", str(out), "--estimate"]) == hc.EXIT_OK
    err = capsys.readouterr().err
    assert "2 flights (0 cached, 2 to fly)" in err and "estimate: 2 flights" in err
    assert "flights/s" in err and "load average" in err
    assert len(list((out / "flights").glob("*.json"))) == 1
    assert not (out / "flights.parquet").exists()


# --------------------------------------------------------------------------- statistics


def _row(controller, seed, error, status="ok", severity=0.6, onset=10.0, delay=0.1):
    return {"controller": controller, "seed": seed, "status": status,
            "after_fault_altitude_error_rms_m": error, "fault_unit": "airframe",
            "fault_severity": severity, "fault_time_s": onset, "detection_delay_s": delay,
            "false_detections": 0}


def test_paired_differences_and_their_t_interval_match_a_hand_computation():
    base = [1.0, 2.0, 3.0, 4.0, 5.0]
    other = [2.0, 4.0, 6.0, 10.0, 50.0]  # the last pair: the baseline was lost, left out
    rows = [_row("dt-mpsp", s, e, "lost" if s == 4 else "ok") for s, e in enumerate(base)]
    rows += [_row("nominal-mpsp", s, e) for s, e in enumerate(other)]
    d = paired_differences(rows, ("controller", "seed"), "dt-mpsp")["nominal-mpsp"]
    # by hand: d = 1, 2, 3, 6; mean 3; s = sqrt((4 + 1 + 0 + 9) / 3) = 2.1602469;
    # t_{0.975, 3} = 3.1824463; half width 3.1824463 * 2.1602469 / 2 = 3.4374350
    assert d["n"] == 4 and d["left_out"] == 1
    assert d["mean"] == pytest.approx(3.0)
    assert d["low"] == pytest.approx(3.0 - 3.4374350, abs=1e-6)
    assert d["high"] == pytest.approx(3.0 + 3.4374350, abs=1e-6)
    assert d["median"] == pytest.approx(2.5) and d["baseline_better"] == 1.0
    assert t_interval([2.0])["n"] == 1 and math.isnan(t_interval([2.0])["low"])


def test_the_summary_bands_and_lost_fractions_per_controller_and_severity():
    rows = [_row("dt-mpsp", s, float(s), severity=0.4 if s < 10 else 0.6) for s in range(20)]
    rows += [_row("dt-mpsp", 99, math.nan, "lost", severity=0.4),
             _row("dt-mpsp", 98, math.nan, "error", severity=0.4)]
    summary = summarise(rows, ("controller", "seed"))
    f = summary["controllers"]["dt-mpsp"]
    assert (f["flights"], f["lost"], f["errors"]) == (22, 1, 1)
    assert f["fraction_lost"] == pytest.approx(1 / 21)  # of the flights without an error
    band = f["after_fault_altitude_error_rms_m"]
    assert band["n"] == 20 and band["median"] == pytest.approx(9.5)
    assert band["p5"] == pytest.approx(0.95) and band["p95"] == pytest.approx(18.05)
    low = f["by_severity"][0]
    assert low["value"] == 0.4 and low["flights"] == 11
    assert low["fraction_lost"] == pytest.approx(1 / 11)
    assert low["after_fault_altitude_error_rms_m"]["median"] == pytest.approx(4.5)


def test_a_cached_flight_is_found_by_a_campaign_with_other_axes(tmp_path):
    with_axes = load_campaign(_spec(tmp_path, SHORT.replace("{SEEDS}", "[1]"), "a.toml"))
    without = load_campaign(_spec(tmp_path, """
[campaign]
base = "paper"
controller = "loe-ftc"
[set]
duration_s = 2.0
"fault.time_s" = 1.0
seed = 1
[axes]
"fault.severity" = [0.6]
""", "b.toml"))
    flown, other = with_axes.flights[1], without.flights[0]
    assert flown.controller == other.controller == "loe-ftc" and flown.key == other.key
    fake = hc.row_of(flown, {"lost": None, "sim_time_s": 2.0})
    cache = hc.Cache(tmp_path / "out")
    cache.put(flown, fake)
    row = cache.get(other)
    assert row["controller"] == "loe-ftc" and row["seed"] == 1 and row["fault.severity"] == 0.6
    assert "flight" in row and set(row) == hc.ROW_COLUMNS | {"fault.severity"}
    assert row["sim_time_s"] == 2.0


def test_the_cache_key_follows_what_decides_the_flight(tmp_path):
    c = load_campaign(_spec(tmp_path, SHORT.replace("{SEEDS}", "[1, 1]")))
    assert c.flights[0].key == c.flights[1].key  # the same flight twice: one entry
    digest = hc.code_digest()
    f = c.flights[0]
    other = dataclasses.replace(f, scenario=dict(f.scenario, seed=5))
    assert hc.flight_key(other, digest) != f.key
    assert hc.flight_key(f, digest + "x") != f.key  # another code version re-flies
    assert hc.flight_key(f, digest) == f.key
    assert Path(hc.ROOT / "hfv" / "sim.py").is_file()
    assert parse_campaign({"campaign": {"base": "paper"}}).flights[0].key == hc.flight_key(
        parse_campaign({"campaign": {"base": "paper"}}).flights[0], digest)


def test_a_missing_extra_is_said_before_anything_flies(monkeypatch, capsys, tmp_path):
    import importlib.util

    from hfv import campaign

    real = importlib.util.find_spec

    def without(name, *a, **k):
        if name.startswith(("pyarrow", "dask")):
            return None
        return real(name, *a, **k)

    monkeypatch.setattr(importlib.util, "find_spec", without)
    assert campaign.missing_extras(None) == ["pyarrow"]
    assert campaign.missing_extras("local") == ["pyarrow", "dask.distributed"]
    assert campaign.main(["severity", "--out", str(tmp_path / "c")]) == 2
    assert "pip install 'hfv-twin[campaign]'" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()
