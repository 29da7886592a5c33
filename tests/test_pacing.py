"""hil/pacing.py: garbage collection in the loop's idle time, the lag histogram, and the
opt-in real-time scheduling (its fallback tested with a stand-in ``os.sched_setscheduler``)."""

from __future__ import annotations

import gc
import math
import os
import weakref

import pytest

from hil.pacing import LAG_EDGES_MS, IdleCollector, LagHistogram, use_realtime_scheduling


class _Node:
    def __init__(self):
        self.other = self


@pytest.fixture
def clean_gc():
    """Leave the interpreter's collector as the test found it."""
    was_enabled, threshold = gc.isenabled(), gc.get_threshold()
    assert gc.get_freeze_count() == 0
    yield
    gc.unfreeze()
    gc.set_threshold(*threshold)
    if was_enabled:
        gc.enable()


def test_start_freezes_and_disables_stop_restores(clean_gc):
    gc.enable()
    collector = IdleCollector()
    collector.start()
    assert not gc.isenabled()
    assert gc.get_freeze_count() > 0
    assert collector.summary()["frozen_objects"] == gc.get_freeze_count()
    collector.stop()
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_a_cycle_made_in_the_loop_is_collected_at_idle_time_not_before(clean_gc):
    gc.set_threshold(50, 10, 10)
    collector = IdleCollector()
    collector.start()
    try:
        cycle = _Node()
        alive = weakref.ref(cycle)
        del cycle
        for _ in range(200):  # past the threshold: the automatic collector would have run
            _Node()
        assert alive() is not None  # not collected in the "frame's work"
        assert collector.due_generation() == 0
        assert collector.collect_if_due() == 0
        assert alive() is None
        assert collector.collect_if_due() is None  # nothing due any more
    finally:
        collector.stop()
    summary = collector.summary()
    assert summary["idle_collections"] == [1, 0, 0]
    assert summary["other_collections"] == [0, 0, 0]  # no automatic one while it ran
    assert summary["longest_collection_ms"] >= 0.0


def test_the_oldest_generation_due_is_collected(clean_gc):
    gc.set_threshold(5, 1, 1)
    collector = IdleCollector()
    collector.start()
    try:
        generations = []
        for _ in range(12):
            for _ in range(20):
                _Node()
            generations.append(collector.collect_if_due())
    finally:
        collector.stop()
    # as the interpreter does (thresholds 5 / 1 / 1): gen 1 once more than 1 gen-0
    # collection ran since the last gen 1, gen 2 once more than 1 gen-1 collection since
    assert generations[:7] == [0, 0, 1, 0, 0, 1, 2]
    assert collector.summary()["idle_collections"] == [
        generations.count(0), generations.count(1), generations.count(2)]


def test_someone_elses_freeze_is_not_undone(clean_gc):
    gc.freeze()
    frozen = gc.get_freeze_count()
    collector = IdleCollector()
    collector.start()
    collector.stop()
    assert gc.get_freeze_count() >= frozen // 2


def test_a_disabled_collector_changes_nothing(clean_gc):
    gc.enable()
    collector = IdleCollector(enabled=False)
    collector.start()
    assert gc.isenabled() and gc.get_freeze_count() == 0
    assert collector.collect_if_due() is None
    collector.stop()
    assert collector.summary()["idle_collections"] == [0, 0, 0]


def test_lag_histogram_bins():
    h = LagHistogram()
    for lag_s in (0.0, -1e-6, 0.00009, 0.0001, 0.0035, 0.004, 0.0099, 0.01, 1.0, math.nan):
        h.add(lag_s)
    counts = h.as_dict()
    assert list(counts) == [f"<{e:g}" for e in LAG_EDGES_MS] + [">=10"]
    assert counts["<0.1"] == 3 and counts["<0.25"] == 1  # a negative lag: in the first bin
    assert counts["<4"] == 1 and counts["<6"] == 1 and counts["<10"] == 1
    assert counts[">=10"] == 3  # 10 ms, 1 s and nan
    assert sum(counts.values()) == 10


def test_realtime_scheduling_off_by_default_changes_nothing(monkeypatch):
    calls = []
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: calls.append(a), raising=False)
    assert use_realtime_scheduling(0) == (False, "normal (SCHED_OTHER)")
    assert calls == []


def test_realtime_scheduling_asks_for_fifo_reset_on_fork(monkeypatch):
    calls = []
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: calls.append(a), raising=False)
    monkeypatch.setattr(os, "SCHED_FIFO", 1, raising=False)
    monkeypatch.setattr(os, "SCHED_RESET_ON_FORK", 0x40000000, raising=False)
    assert use_realtime_scheduling(10) == (True, "SCHED_FIFO 10")
    (pid, policy, param), = calls
    assert pid == 0 and policy == 1 | 0x40000000 and param.sched_priority == 10


def test_realtime_scheduling_not_permitted_falls_back_with_a_message(monkeypatch):
    def refuse(*_):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse, raising=False)
    monkeypatch.setattr(os, "SCHED_FIFO", 1, raising=False)
    applied, text = use_realtime_scheduling(10)
    assert not applied and text.startswith("normal: SCHED_FIFO 10 not permitted")
    assert "ulimit -r" in text


def test_realtime_scheduling_unavailable_falls_back_with_a_message(monkeypatch):
    monkeypatch.delattr(os, "sched_setscheduler", raising=False)
    applied, text = use_realtime_scheduling(5)
    assert not applied and "not available" in text


def test_hfv_run_refuses_rt_priority_without_realtime(capsys):
    """In lockstep the plant and the flight computer run flat out: under SCHED_FIFO they
    would leave the ground station only what they do not use (docs/protocol.md §5)."""
    from hfv.run import main

    with pytest.raises(SystemExit) as stopped:
        main(["paper", "--rt-priority", "5"])
    assert stopped.value.code == 2
    assert "--rt-priority needs --realtime" in capsys.readouterr().err
