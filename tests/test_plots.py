"""Figures from a synthetic run: files are written, are PNGs, and empty onboard data is skipped."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ground.analysis.logdata import RunData
from ground.analysis.plots import plot_compare, plot_run, twin_and_truth_coefficients
from hil.mission import Mission, reference_commands
from hil.parameters import nominal
from hil.state import S

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
FAULT_S = 1.0


def _run(n: int = 300, duration: float = 3.0, onboard: bool = True, offset: float = 0.0
         ) -> tuple[RunData, Mission]:
    mission = Mission("synthetic", duration)
    t = np.linspace(0.0, duration, n)
    ref = reference_commands(mission, t)
    state = np.zeros((n, 9))
    state[:, S.H] = ref.altitude_ft + offset + 5.0 * np.sin(t)
    state[:, S.V] = ref.speed_fps - offset
    state[:, S.ALPHA] = np.radians(1.5) + 0.002 * np.sin(3 * t)
    state[:, S.THETA] = state[:, S.ALPHA] + 0.001 * t
    state[5, S.H] = np.nan  # a NaN must leave a gap, not an error
    inputs = np.column_stack([0.2 + 0.01 * t, np.radians(10.0) + 0.01 * np.cos(t)])
    aero0 = nominal().aero.as_array()
    truth_aero = np.where((t < FAULT_S)[:, None], aero0, 0.6 * aero0)
    if onboard:
        ot = t[::3]
        # the twin converges to the faulted set 0.5 s after the fault
        w = np.clip((ot - FAULT_S) / 0.5, 0.0, 1.0)[:, None]
        twin = (1 - w) * aero0 + w * 0.6 * aero0
        twin[2] = np.nan
        estimate = state[::3, :7].copy()
        solve, status = np.full(ot.size, 2.0), np.zeros(ot.size)
    else:
        ot, twin, estimate = np.empty(0), np.empty((0, 12)), np.empty((0, 7))
        solve, status = np.empty(0), np.empty(0)
    ct = t[::2]
    run = RunData(
        truth_t=t, truth_state=state, truth_inputs=inputs, truth_aero=truth_aero,
        onboard_t=ot, onboard_estimate=estimate, onboard_twin=twin,
        onboard_solve_ms=solve, onboard_status=status,
        command_t=ct, commands=inputs[::2] + 0.001, raw_alpha_t=t,
        raw_alpha=state[:, S.ALPHA])
    return run, mission


def _assert_png(path) -> None:
    assert path.exists(), path
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    assert len(data) > 10_000, f"{path.name} is only {len(data)} bytes"


def test_plot_run_writes_all_figures(tmp_path):
    run, mission = _run()
    paths = plot_run(run, mission, tmp_path / "figs", title="synthetic", fault_time_s=FAULT_S)
    names = {p.name for p in paths}
    assert names == {"twin_coefficients.png", "tracking.png", "states.png", "inputs.png"}
    for p in paths:
        _assert_png(p)


def test_twin_matches_truth_after_convergence():
    run, _ = _run()
    t, twin, truth = twin_and_truth_coefficients(run)
    before, after = t < FAULT_S, t > FAULT_S + 0.5
    ok = before & np.isfinite(twin[0])
    np.testing.assert_allclose(twin[:, ok], truth[:, ok])
    np.testing.assert_allclose(twin[:, after], truth[:, after])
    assert np.isnan(twin[:, 2]).all()


def test_empty_onboard_skips_twin_figure(tmp_path):
    run, mission = _run(onboard=False)
    paths = plot_run(run, mission, tmp_path)
    assert "twin_coefficients.png" not in {p.name for p in paths}
    assert not (tmp_path / "twin_coefficients.png").exists()
    assert len(paths) == 3
    for p in paths:
        _assert_png(p)


@pytest.mark.parametrize("fault", [FAULT_S, None])
def test_plot_compare(tmp_path, fault):
    a, mission = _run()
    b, _ = _run(offset=20.0)
    c = dataclasses.replace(_run(onboard=False)[0], truth_t=a.truth_t)
    path = plot_compare({"MPSP": a, "baseline": b, "no twin": c}, mission, tmp_path,
                        fault_time_s=fault)
    assert path.name == "compare.png"
    _assert_png(path)
