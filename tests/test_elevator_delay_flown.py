"""An elevator delay found by ``hfv analyze`` flies (issue 5, closing the loop).

A twin model with ``elevator_delay_s = τ`` (``onboard/models/elevator_delay.toml``, τ = 0.032 s as
the analysis finds it on a flight of ``hil/scenarios/elevator_delay.toml``, whose plant has
30 ms) makes the flight computer (a) feed the twin δe(t − τ) and (b) compute each command for
the state predicted τ ahead through the elevator positions already on their way.

The flights with and without it: tests/test_closing_the_loop.py.
"""

import dataclasses

import pytest

from hil.mission import Mission
from hil.plant import Plant
from hil.scenario import load_scenario
from onboard.flight_computer import FlightComputer, FlightComputerConfig
from onboard.twin import ModelStructure


def test_the_twin_sees_the_elevator_tau_late_and_the_commands_are_computed_tau_ahead():
    scenario = load_scenario("elevator_delay")
    structure = dataclasses.replace(ModelStructure.published(), elevator_delay_s=0.032)
    plant = Plant(scenario, apply_scheduled_faults=False)
    computer = FlightComputer(Mission.of(scenario),
                              FlightComputerConfig(structure=structure),
                              vehicle=plant.published)
    seen = {}
    infos = []
    for _ in range(400):  # 1.6 s
        command = computer.step(plant.sense())
        est = computer.estimate
        seen[est.t_us] = est.elevator
        if computer._last_info:
            infos.append(computer._last_info.get("predicted_ahead_s"))
        plant.step(command)
    t_now = est.t_us
    # δe for the twin: the servo position 32 ms (8 frames) earlier
    assert computer._delayed_elevator(t_now) == seen[t_now - 32_000]
    assert computer._delayed_elevator(min(seen)) is None  # not known yet at the start
    committed = computer._committed(t_now)
    assert committed.elevators == tuple(seen[t_now - 32_000 + 4_000 * i] for i in range(8))
    assert committed.step_s == pytest.approx(0.004) and committed.duration_s == pytest.approx(
        0.032)
    # once the history reaches back, every command is computed 32 ms ahead
    assert infos[-1] == pytest.approx(0.032)
    # an out-of-order frame (older than the last) neither enters nor wipes the history
    late = dataclasses.replace(plant.sense(), t_us=t_now - 8_000)
    computer.step(late)
    assert computer._committed(t_now) == committed
    # without a delay in the model, nothing of this
    plain = FlightComputer(Mission.of(scenario), FlightComputerConfig(),
                           vehicle=plant.published)
    assert plain._committed(t_now) is None
