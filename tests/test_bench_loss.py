"""tools/bench_loss.py: hfv run's three processes with the lossy proxy on the HIL link."""

from __future__ import annotations

import tomllib

import pytest

import hfv.run as run
from hil.scenario import load_scenario
from tools.bench_loss import compare_to_clean, damage_scenario, fly, table


def test_damage_scenario_moves_the_fault_and_cuts_the_flight(tmp_path):
    path = damage_scenario("paper", 12.0, 6.0, tmp_path)
    scenario = load_scenario(path)
    assert scenario.duration_s == 12.0
    assert [(f.time_s, f.unit, f.type) for f in scenario.faults] == [(6.0, "airframe", "damage")]
    assert tomllib.loads(path.read_text())["faults"][0]["severity"] == 0.6
    # the paper's own damage (10 s) is dropped from a 5 s flight
    assert load_scenario(damage_scenario("paper", 5.0, None, tmp_path)).faults == ()


@pytest.mark.loopback
@pytest.mark.slow
def test_flight_through_the_proxy_is_hfv_runs_flight(tmp_path):
    """A clean proxy carries every HIL datagram both ways and changes nothing: the flight is
    hfv run's without the proxy, bit for bit; a lossy one drops what it says it drops."""
    scenario = damage_scenario("paper", 1.0, 0.5, tmp_path)
    rows = []
    for setting in (None, (0.0, 0.0, 0.0), (0.1, 0.0, 0.0)):
        rows.append(fly(scenario, "nominal-mpsp", tmp_path / f"setting{setting}", setting,
                        "lockstep", seed=3, only="down", max_hold_s=0.02, timeout_s=300.0))
    direct, clean, lossy = rows
    assert direct["completed"] and direct["proxy"] == {}
    assert run.Child.__name__ == "Child"  # the hook is undone
    assert clean["completed"] and clean["frames_sent"] == 250
    assert clean["missing"] == clean["freewheel_frames"] == 0
    down, up = clean["proxy"]["down"], clean["proxy"]["up"]
    assert down["received"] == down["forwarded"] >= 250  # frames (+ heartbeats, counters)
    assert up["received"] == up["forwarded"] >= 250  # answers (+ heartbeats)
    # only the plant -> flight computer direction impaired: lockstep sends each dropped frame
    # again (docs/protocol.md §6), so no frame goes unanswered and the flight is the clean one
    assert lossy["proxy"]["up"]["dropped"] == 0 < lossy["proxy"]["down"]["dropped"]
    assert lossy["missing"] == 0
    # every dropped frame was sent again (a dropped 1 Hz status datagram is not: at most 2)
    assert lossy["retransmitted"] >= lossy["proxy"]["down"]["dropped"] - 2
    compare_to_clean(rows)
    assert clean["same_as_clean"] is True and clean["final_state"] == direct["final_state"]
    assert lossy["same_as_clean"] is True and lossy["final_state"] == direct["final_state"]
    assert lossy["vs_clean"] is not None and "| 0.1 / 0 / 0 | lockstep |" in table(rows)
    assert "| no proxy | lockstep | yes |" in table(rows)
