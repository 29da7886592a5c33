"""Evaluation helpers against closed forms."""

import numpy as np
import pytest

from hil.evaluation import TrackingStatistics, coefficient_nrmse, percentiles_ms
from hil.parameters import nominal
from hil.scenario import load_scenario, reference_commands
from hil.state import S


def test_nrmse_of_a_scaled_coefficient_set_is_the_scale_error():
    """Every coefficient × k predicts k·C exactly, so NRMSE = |1 − k| on every channel."""
    truth = nominal().aero
    for k in (0.6, 1.1):
        for value in coefficient_nrmse(truth.scaled(k), truth).values():
            assert value == pytest.approx(abs(1 - k), rel=1e-12)
    assert coefficient_nrmse(truth, truth) == {"CL": 0.0, "CD": 0.0, "CM": 0.0}


def test_tracking_statistics_split_at_the_fault_and_convert_to_si():
    scenario = load_scenario("paper")
    stats = TrackingStatistics(scenario)
    for t_us in (0, 5_000_000, 10_000_000, 20_000_000):
        ref = reference_commands(scenario, t_us * 1e-6)
        x = np.zeros(9)
        x[S.H], x[S.V] = ref.altitude_ft + 10.0, ref.speed_fps - 2.0  # 10 ft high, 2 ft/s slow
        stats.add_state(t_us, x)
    summary = stats.summary()
    assert summary["before_fault"]["samples"] == 2 and summary["after_fault"]["samples"] == 2
    assert summary["after_fault"]["altitude_error_rms_m"] == pytest.approx(3.048)
    assert summary["before_fault"]["speed_error_max_mps"] == pytest.approx(0.6096)


def test_percentiles_in_ms():
    p = percentiles_ms(np.arange(1, 101) * 1e-3)
    assert p["p50"] == pytest.approx(50.5) and p["max"] == pytest.approx(100.0)


def test_tracking_summary_equals_the_per_sample_reference():
    """Evaluating the references over all samples at once gives the figures of one
    reference_commands call per sample, exactly."""
    import math

    from hil.units import M_PER_FT

    scenario = load_scenario("paper")
    stats = TrackingStatistics(scenario)
    rng = np.random.default_rng(4)
    per_sample = {"before_fault": [], "after_fault": []}
    for t_us in range(0, 30_000_000, 4000 * 5):
        x = np.zeros(9)
        x[S.H], x[S.V] = 85_000.0 + rng.normal(0, 500.0), 7702.08 + rng.normal(0, 50.0)
        stats.add_state(t_us, x)
        ref = reference_commands(scenario, t_us * 1e-6)
        phase = "after_fault" if t_us >= stats.fault_us else "before_fault"
        per_sample[phase].append((x[S.H] - ref.altitude_ft, x[S.V] - ref.speed_fps))
    summary = stats.summary()
    for phase, errors in per_sample.items():
        e = np.asarray(errors)
        rms = np.sqrt(np.mean(e**2, axis=0))
        assert summary[phase]["altitude_error_rms_m"] == float(rms[0] * M_PER_FT)
        assert summary[phase]["speed_error_max_mps"] == float(
            np.max(np.abs(e), axis=0)[1] * M_PER_FT)
        assert summary[phase]["samples"] == len(errors)
    assert not math.isnan(summary["after_fault"]["altitude_error_rms_m"])


# ---------------------------------------------------------------- running statistics
# (issue 12 §5: the summaries' figures in fixed memory, whatever the flight's length)

import math  # noqa: E402
import threading  # noqa: E402
import tracemalloc  # noqa: E402
from collections import deque  # noqa: E402

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from hil.evaluation import (  # noqa: E402
    PERCENTILE_LOWEST_S,
    PERCENTILE_RESOLUTION,
    DurationStatistics,
    RunningStatistics,
)


def _fed(values, statistics=None, split: int | None = None):
    """``statistics`` fed ``values``: one by one up to ``split``, the rest at once."""
    statistics = statistics if statistics is not None else DurationStatistics()
    split = len(values) // 2 if split is None else split
    for v in values[:split]:
        statistics.add(float(v))
    statistics.extend(values[split:])
    return statistics


@pytest.mark.parametrize("n", [1, 2, 7, 8, 1023, 1024, 1025, 5000, 200_000])
def test_running_statistics_match_numpy(n):
    """Mean and RMS (compensated) to 1e-14 relative of numpy's (pairwise) figures; min, max,
    max |x| and the count exact; across the 1024-value buffer's boundaries."""
    rng = np.random.default_rng(n)
    x = rng.normal(0.3, 1.0, n) * 10.0 ** rng.uniform(-3, 3, n)
    s = _fed(x, RunningStatistics())
    assert s.count == n
    assert s.rms == pytest.approx(float(np.sqrt(np.mean(np.square(x)))), rel=1e-14, abs=0)
    assert s.mean == pytest.approx(float(np.mean(x)), rel=1e-14, abs=1e-14 * s.rms)
    assert (s.min, s.max, s.max_abs) == (x.min(), x.max(), np.abs(x).max())
    # the uncompensated RMS is numpy's axis-0 arithmetic (a sequential sum), bit for bit
    both = np.stack([x, -x], axis=-1)
    assert s.rms_sequential == float(np.sqrt(np.mean(both**2, axis=0))[0])


def test_compensated_rms_beats_the_sequential_sum():
    """One 1e8 then 200 000 ones: the sequential sum of squares drops every 1 (1e16 + 1
    rounds to 1e16), the compensated one keeps them (math.fsum is the exact sum)."""
    x = np.concatenate([[1e8], np.full(200_000, 1.0)])
    s = _fed(x, RunningStatistics())
    exact = math.sqrt(math.fsum((x**2).tolist()) / x.size)
    assert s.rms == pytest.approx(exact, rel=1e-15)
    assert abs(s.rms / exact - 1) <= abs(s.rms_sequential / exact - 1)


def test_empty_and_non_finite_statistics_are_nan_as_numpy():
    empty = DurationStatistics()
    assert math.isnan(empty.rms) and math.isnan(empty.max) and empty.count == 0
    assert all(math.isnan(v) for v in empty.percentiles_ms().values())
    with_nan = _fed(np.array([1e-3, np.nan, 2e-3]))
    assert math.isnan(with_nan.rms_sequential) and math.isnan(with_nan.max)
    assert math.isnan(with_nan.percentiles_ms()["max"])
    with_inf = _fed(np.array([1.0, np.inf]), RunningStatistics())
    assert with_inf.rms == math.inf == with_inf.max


def _within_resolution(estimate: float, exact: float) -> bool:
    """The documented resolution: 0.5 % relative above 1 ns, 1 ns absolute below."""
    return abs(estimate - exact) <= (PERCENTILE_RESOLUTION * abs(exact) * (1 + 1e-9)
                                     + (PERCENTILE_LOWEST_S if abs(exact) < 1e-8 else 0.0))


@pytest.mark.parametrize("n", [1, 2, 3, 10, 1024, 1025, 100_000])
def test_percentiles_within_the_resolution_of_numpy(n):
    rng = np.random.default_rng(100 + n)
    x = rng.lognormal(np.log(2e-4), 2.0, n)  # durations from ns to s
    s = _fed(x)
    for q in (0, 1, 25, 50, 90, 99, 99.9, 100):
        assert _within_resolution(s.percentile(q), float(np.percentile(x, q))), q
    p = s.percentiles_ms()
    assert p["max"] == float(np.max(x * 1e3))  # the max exact
    exact = percentiles_ms(x)
    for key in ("p50", "p99"):
        assert _within_resolution(p[key] * 1e-3, exact[key] * 1e-3)
    assert percentiles_ms(s) == p


@settings(max_examples=60, deadline=None)
@given(st.lists(st.one_of(st.floats(1e-12, 9.9e5), st.just(0.0)), min_size=1, max_size=3000),
       st.sampled_from([0.0, 1.0, 10.0, 50.0, 99.0, 100.0]))
def test_percentiles_within_the_resolution_property(values, q):
    """Any durations of the histogram's range (0, and 1 ps to 11 days), any count."""
    x = np.array(values)
    s = _fed(x)
    assert _within_resolution(s.percentile(q), float(np.percentile(x, q)))
    assert s.max == x.max() and s.count == x.size


def test_tracking_summary_is_the_old_arithmetic_across_chunks():
    """Over more samples than one buffered chunk (4096), the summary is still exactly the
    old one over all the samples: references evaluated at once, np.mean(e**2, axis=0)."""
    from hil.units import M_PER_FT

    scenario = load_scenario("paper")
    stats = TrackingStatistics(scenario)
    rng = np.random.default_rng(7)
    t_us = np.arange(0, 300_000_000, 20_000)  # 15 000 samples, 50 Hz
    h = 85_000.0 + rng.normal(0, 300.0, t_us.size)
    v = 7702.08 + rng.normal(0, 30.0, t_us.size)
    for t, hi, vi in zip(t_us.tolist(), h, v, strict=True):
        x = np.zeros(9)
        x[S.H], x[S.V] = hi, vi
        stats.add_state(t, x)
    summary = stats.summary()
    for phase, mask in (("before_fault", t_us < stats.fault_us),
                        ("after_fault", t_us >= stats.fault_us)):
        ref = reference_commands(scenario, t_us[mask] * 1e-6)
        e = np.stack([h[mask] - ref.altitude_ft, v[mask] - ref.speed_fps], axis=-1)
        rms, worst = np.sqrt(np.mean(e**2, axis=0)), np.max(np.abs(e), axis=0)
        assert summary[phase] == {
            "altitude_error_rms_m": float(rms[0] * M_PER_FT),
            "altitude_error_max_m": float(worst[0] * M_PER_FT),
            "speed_error_rms_mps": float(rms[1] * M_PER_FT),
            "speed_error_max_mps": float(worst[1] * M_PER_FT),
            "samples": int(mask.sum()),
        }
    assert stats.summary() == summary  # summary folds the buffered samples: idempotent


def _retained_bytes(frames: int) -> int:
    """Bytes still allocated after the per-frame statistics of a ``frames``-frame flight
    (the plant's 50 Hz tracking samples, the flight computer's answer and work timing)."""
    from onboard.process import FrameTiming

    scenario = load_scenario("paper")
    x = np.zeros(9)
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        tracking, timing = TrackingStatistics(scenario), FrameTiming()
        for k in range(frames):
            timing.add(k * 4e-3, k * 4e-3 + 1e-4, k * 4e-3 + 2e-3)
            if k % 5 == 0:
                x[S.H] = 85_000.0 + k * 1e-3
                tracking.add_state(k * 4000, x)
        tracking.summary(), timing.summary()
        return tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()


def test_per_frame_statistics_do_not_grow_with_the_flight():
    """45 000 more frames (3 simulated minutes) retain no more memory: at 56f8888 they
    kept every frame (≈ 4 MB here)."""
    assert _retained_bytes(50_000) - _retained_bytes(5_000) < 20_000


def _container_sizes(root, name: str = "", depth: int = 4, seen=None) -> dict[str, int]:
    """len() of every list, dict, set and unbounded deque reachable from ``root`` through
    the attributes of this project's objects (numpy arrays are fixed-size: skipped)."""
    seen = set() if seen is None else seen
    if id(root) in seen or depth < 0:
        return {}
    seen.add(id(root))
    sizes: dict[str, int] = {}
    if isinstance(root, (list, dict, set)) or (isinstance(root, deque) and root.maxlen is None):
        sizes[name] = len(root)
        items = root.values() if isinstance(root, dict) else root
        for i, item in enumerate(list(items)[:50]):
            sizes.update(_container_sizes(item, f"{name}[{i}]", depth - 1, seen))
        return sizes
    module = type(root).__module__ or ""
    if module.split(".")[0] not in ("hil", "onboard", "ground"):
        return sizes
    attributes = dict(getattr(root, "__dict__", {}))
    for slot in getattr(type(root), "__slots__", ()):
        if hasattr(root, slot):
            attributes[slot] = getattr(root, slot)
    for key, value in attributes.items():
        sizes.update(_container_sizes(value, f"{name}.{key}", depth - 1, seen))
    return sizes


def _plant_flight(duration_s: float) -> dict[str, int]:
    """A lockstep PlantProcess (in this process, loopback UDP) flown by the test responder;
    the sizes of its containers after the flight."""
    from hfv.responder import TrimHoldController, serve
    from hil import wire
    from hil.link import MavEndpoint
    from hil.plant_process import PlantProcess, build_parser

    args = build_parser().parse_args(
        ["--hil-bind", "127.0.0.1:0", "--cmd-bind", "127.0.0.1:0", "--quiet",
         "--duration", str(duration_s), "--connect-timeout", "20"])
    process = PlantProcess(args)
    endpoint = MavEndpoint(wire.ONBOARD, bind=("127.0.0.1", 0),
                           remote=("127.0.0.1", process.hil.port))
    stop = threading.Event()
    responder = threading.Thread(target=serve, daemon=True, kwargs=dict(
        controller=TrimHoldController(load_scenario("paper")), endpoint=endpoint,
        stop=stop.is_set, idle_timeout_s=5.0))
    responder.start()
    try:
        assert process.run() == 0
        summary = process.summary()
    finally:
        stop.set()
        responder.join(timeout=10)
        endpoint.close()
        process.close()
    assert summary["counters"]["answers"] == summary["frames"] == round(duration_s * 250)
    assert summary["answer_wait_ms"]["max"] > 0 and summary["tracking"]["before_fault"]
    return _container_sizes(process, "plant")


def _grown(short: dict[str, int], long: dict[str, int]) -> dict[str, tuple]:
    """The containers longer after the longer flight, beyond a small fixed size (64: e.g.
    the twin's pending posteriors, one per solve over its 1 s window, are 50 at most)."""
    return {k: (short.get(k), n) for k, n in long.items() if n > short.get(k, 0) and n > 64}


def test_the_plant_process_holds_nothing_per_frame():
    """Twice the flight, the same containers: nothing in the plant process grows with the
    number of frames (at 56f8888 the answer waits and the tracking samples did)."""
    assert not _grown(_plant_flight(1.0), _plant_flight(2.0))


def _flight_computer_flight(duration_s: float) -> dict[str, int]:
    """The flight computer (dt-mpsp) flying the plant in process, as ``hfv sim`` does; the
    sizes of its containers after the flight."""
    import dataclasses
    import time

    from hfv.sim import build_controller
    from hil.mission import Mission
    from hil.plant import Plant
    from onboard.flight_computer import FlightComputer, FlightComputerConfig

    scenario = dataclasses.replace(load_scenario("paper"), duration_s=duration_s)
    plant = Plant(scenario)
    computer = FlightComputer(Mission.of(scenario), FlightComputerConfig(),
                              controller=build_controller("dt-mpsp", scenario, plant.published),
                              vehicle=plant.published, clock=time.perf_counter)
    while not plant.finished:
        frame = plant.sense()
        command = computer.answer(frame.t_us)
        computer.update(frame)
        plant.step(command)
    assert computer.counters.control_updates >= 50 * duration_s - 1
    assert computer.counters.solve_times_s.count == computer.counters.control_updates
    return _container_sizes(computer, "computer", depth=6)


def test_the_flight_computer_holds_nothing_per_frame():
    """The same for the flight computer: at 56f8888 it kept every solve time."""
    assert not _grown(_flight_computer_flight(2.0), _flight_computer_flight(4.0))
