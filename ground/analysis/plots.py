"""Figures of a run, drawn from the log (:class:`ground.analysis.logdata.RunData`), like
paper Figs 4-10.

* :func:`plot_run` writes ``twin_coefficients.png`` (Figs 4-6: twin C_L, C_D, C_M against
  truth), ``tracking.png`` (Figs 7-8: altitude and speed against their references, with the
  errors), ``states.png`` (α and θ) and ``inputs.png`` (Φ and δe).
* :func:`plot_compare` writes ``compare.png``: altitude and speed error of several runs
  (one per controller) overlaid.

Matplotlib with the Agg backend only (no display). NaN samples leave gaps in the lines.
Arrays are in internal units (ft, ft/s, rad); angles are drawn in degrees.
"""

from __future__ import annotations

import logging
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ground.analysis.logdata import RunData  # noqa: E402
from hil.aerodynamics import coefficients  # noqa: E402
from hil.mission import reference_commands  # noqa: E402
from hil.parameters import AeroCoefficients  # noqa: E402
from hil.state import S, U  # noqa: E402

log = logging.getLogger(__name__)

#: An onboard sample is compared with the truth sample nearest in time only if it is at most
#: this far away (s); otherwise the point is left out (NaN), as in
#: :func:`ground.analysis.logdata.summarise`.
MATCH_TOLERANCE_S = 0.05

DPI = 120
_FAULT_STYLE = {"color": "tab:red", "linestyle": "--", "linewidth": 1.0}


def plot_run(run: RunData, mission, out_dir, title: str = "", *,
             fault_time_s: float | None = None) -> list[Path]:
    """Write the per-run figures into ``out_dir`` (created if needed); return their paths.

    The twin figure is skipped (and a note logged) when the run has no onboard samples or
    no onboard sample lies within :data:`MATCH_TOLERANCE_S` of a truth sample.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    twin = _plot_twin_coefficients(run, out / "twin_coefficients.png", title, fault_time_s)
    if twin is not None:
        written.append(twin)
    written.append(_plot_tracking(run, mission, out / "tracking.png", title, fault_time_s))
    written.append(_plot_states(run, out / "states.png", title, fault_time_s))
    written.append(_plot_inputs(run, out / "inputs.png", title, fault_time_s))
    return written


def plot_compare(runs: dict[str, RunData], mission, out_dir,
                 fault_time_s: float | None = None) -> Path:
    """Write ``compare.png``: altitude and speed error vs time, one line per run (controller)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fig, (ax_h, ax_v) = plt.subplots(2, 1, sharex=True, figsize=(8, 6), layout="constrained")
    for label, run in runs.items():
        t, h_err, v_err = _tracking_errors(run, mission)
        ax_h.plot(t, h_err, linewidth=1.2, label=label)
        ax_v.plot(t, v_err, linewidth=1.2, label=label)
    for ax in (ax_h, ax_v):
        ax.axhline(0.0, color="0.6", linewidth=0.8)
        _mark_fault(ax, fault_time_s)
        ax.grid(True, alpha=0.3)
    ax_h.set_ylabel("altitude error h − h_ref (ft)")
    ax_v.set_ylabel("speed error V − V_ref (ft/s)")
    ax_v.set_xlabel("time (s)")
    if runs:
        ax_h.legend(loc="best", fontsize="small")
    fig.suptitle(_title("Tracking error by controller", getattr(mission, "name", "")))
    return _save(fig, out / "compare.png")


# --------------------------------------------------------------------------- per-run figures


def twin_and_truth_coefficients(run: RunData):
    """(t, twin (3, n), truth (3, n)): C_L, C_D, C_M of the twin and of the truth.

    Both are evaluated at the true (α, δe) of the truth sample nearest each onboard sample;
    samples with no truth within :data:`MATCH_TOLERANCE_S` are NaN.
    """
    t = np.asarray(run.onboard_t, dtype=float).reshape(-1)
    n = t.size
    nan = np.full((3, n), np.nan)
    if n == 0 or run.truth_t.size == 0:
        return t, nan, nan.copy()
    j, ok = _nearest(np.asarray(run.truth_t, dtype=float), t)
    alpha = np.where(ok, run.truth_state[j, S.ALPHA], np.nan)
    elevator = np.where(ok, run.truth_inputs[j, U.ELEVATOR], np.nan)
    twin_c = AeroCoefficients(*np.asarray(run.onboard_twin, dtype=float).reshape(n, 12).T)
    truth_c = AeroCoefficients(*np.asarray(run.truth_aero, dtype=float)[j].T)
    return (t, np.array(coefficients(alpha, elevator, twin_c)),
            np.array(coefficients(alpha, elevator, truth_c)))


def _plot_twin_coefficients(run, path, title, fault_time_s) -> Path | None:
    t, twin, truth = twin_and_truth_coefficients(run)
    if t.size == 0 or not np.isfinite(truth).any():
        log.warning("no onboard twin samples matched to truth; %s not written", path.name)
        return None
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 8), layout="constrained")
    for ax, name, tw, tr in zip(axes, ("C_L", "C_D", "C_M"), twin, truth, strict=True):
        ax.plot(t, tr, color="k", linestyle=":", linewidth=1.6, label=f"truth {name}")
        ax.plot(t, tw, color="tab:blue", linestyle="-", linewidth=1.2, label=f"twin {name}")
        ax.set_ylabel(f"${name[0]}_{name[2]}$ (–)")
        _mark_fault(ax, fault_time_s)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(_title("Twin coefficients at true (α, δe) vs truth", title))
    return _save(fig, path)


def _plot_tracking(run, mission, path, title, fault_time_s) -> Path:
    t = np.asarray(run.truth_t, dtype=float)
    x = _state(run)
    ref = reference_commands(mission, t)
    h_ref = np.asarray(ref.altitude_ft, dtype=float)
    v_ref = np.asarray(ref.speed_fps, dtype=float)
    fig, axes = plt.subplots(4, 1, sharex=True, figsize=(8, 10), layout="constrained",
                             gridspec_kw={"height_ratios": [2, 1, 2, 1]})
    rows = ((x[:, S.H], h_ref, "altitude h (ft)", "h − h_ref (ft)", "h"),
            (x[:, S.V], v_ref, "speed V (ft/s)", "V − V_ref (ft/s)", "V"))
    for (val, refv, label, err_label, sym), ax, ax_e in zip(rows, axes[::2], axes[1::2],
                                                            strict=True):
        ax.plot(t, refv, color="k", linestyle=":", linewidth=1.6, label=f"{sym}_ref")
        ax.plot(t, val, color="tab:blue", linewidth=1.2, label=sym)
        ax.set_ylabel(label)
        ax.legend(loc="best", fontsize="small")
        ax_e.plot(t, val - refv, color="tab:orange", linewidth=1.2)
        ax_e.axhline(0.0, color="0.6", linewidth=0.8)
        ax_e.set_ylabel(err_label)
        for a in (ax, ax_e):
            _mark_fault(a, fault_time_s)
            a.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(_title("Altitude and speed tracking", title))
    return _save(fig, path)


def _plot_states(run, path, title, fault_time_s) -> Path:
    t = np.asarray(run.truth_t, dtype=float)
    x = _state(run)
    fig, (ax_a, ax_t) = plt.subplots(2, 1, sharex=True, figsize=(8, 6), layout="constrained")
    ax_a.plot(t, np.degrees(x[:, S.ALPHA]), color="tab:blue", linewidth=1.2, label="α (truth)")
    ax_t.plot(t, np.degrees(x[:, S.THETA]), color="tab:green", linewidth=1.2, label="θ (truth)")
    ax_a.set_ylabel("angle of attack α (deg)")
    ax_t.set_ylabel("pitch angle θ (deg)")
    ax_t.set_xlabel("time (s)")
    for ax in (ax_a, ax_t):
        _mark_fault(ax, fault_time_s)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    fig.suptitle(_title("Angle of attack and pitch angle", title))
    return _save(fig, path)


def _plot_inputs(run, path, title, fault_time_s) -> Path:
    t = np.asarray(run.truth_t, dtype=float)
    seen = np.asarray(run.truth_inputs, dtype=float).reshape(-1, 2)
    ct = np.asarray(run.command_t, dtype=float).reshape(-1)
    cmd = np.asarray(run.commands, dtype=float).reshape(-1, 2)
    fig, (ax_p, ax_e) = plt.subplots(2, 1, sharex=True, figsize=(8, 6), layout="constrained")
    for ax, k, scale, sym in ((ax_p, U.PHI, 1.0, "Φ"), (ax_e, U.ELEVATOR, np.degrees(1.0), "δe")):
        if ct.size:
            ax.step(ct, cmd[:, k] * scale, where="post", color="tab:blue", linewidth=1.2,
                    label=f"{sym} commanded")
        if t.size:
            ax.plot(t, seen[:, k] * scale, color="k", linestyle=":", linewidth=1.6,
                    label=f"{sym} at the aerodynamics")
        _mark_fault(ax, fault_time_s)
        ax.grid(True, alpha=0.3)
        if ct.size or t.size:
            ax.legend(loc="best", fontsize="small")
    ax_p.set_ylabel("equivalence ratio Φ (–)")
    ax_e.set_ylabel("elevator δe (deg)")
    ax_e.set_xlabel("time (s)")
    fig.suptitle(_title("Inputs: fuel equivalence ratio and elevator", title))
    return _save(fig, path)


# --------------------------------------------------------------------------- helpers


def _state(run) -> np.ndarray:
    return np.asarray(run.truth_state, dtype=float).reshape(-1, 9)


def _tracking_errors(run, mission):
    t = np.asarray(run.truth_t, dtype=float)
    x = _state(run)
    ref = reference_commands(mission, t)
    return t, x[:, S.H] - ref.altitude_ft, x[:, S.V] - ref.speed_fps


def _nearest(times: np.ndarray, query: np.ndarray):
    """Index into ``times`` (any order) of the nearest to each ``query``, and whether it is
    within :data:`MATCH_TOLERANCE_S`."""
    order = np.argsort(times, kind="stable")
    ts = times[order]
    i = np.clip(np.searchsorted(ts, query), 1, max(ts.size - 1, 1))
    lo = np.clip(i - 1, 0, ts.size - 1)
    hi = np.clip(i, 0, ts.size - 1)
    with np.errstate(invalid="ignore"):
        pick = np.where(np.abs(ts[hi] - query) < np.abs(ts[lo] - query), hi, lo)
        ok = np.abs(ts[pick] - query) <= MATCH_TOLERANCE_S
    return order[pick], ok


def _mark_fault(ax, fault_time_s) -> None:
    if fault_time_s is not None and np.isfinite(fault_time_s):
        ax.axvline(fault_time_s, **_FAULT_STYLE, label="_fault")
        ax.annotate("fault", xy=(fault_time_s, 1.0), xycoords=("data", "axes fraction"),
                    xytext=(3, -10), textcoords="offset points", color="tab:red",
                    fontsize="small")


def _title(what: str, title: str) -> str:
    return f"{title} — {what}" if title else what


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path
