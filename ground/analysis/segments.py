"""Changes of the coefficients in a log, and the segments between them (issue 14 §6).

A fault (the paper's Table 1 damage scales every aerodynamic coefficient by 0.6) changes the
coefficients in the middle of a log. Fitted to the whole log, one set of coefficients cannot
explain both sides, and the selection fills the difference with terms that are not there
(measured on the `paper` flight before this module: 7 terms, C_M α·δe F 381, `mach` in C_L
and C_D). The flight computer's twin sees the change online (onboard/twin.py, its change
detector); offline the whole log is at hand, and the test here is a change point of the
declared model's coefficients:

* for a break at sample b and each channel c with declared design X (n × k), the model
  with every coefficient allowed to step at b, X_b = [X, X·1{t ≥ t_b}], against X; the
  statistic is the prewhitened partial F (ground.analysis.effects.prewhitened_f: AR noise
  model of X_b's residual, F with k numerator degrees of freedom: a Chow test under colored
  noise), F_c(b);
* the channels together (a fault changes them all): F(b) = Σ_c F_c(b);
* the break: argmax of F(b) over breaks on a :data:`SEARCH_STEP_S` grid, at least
  :data:`MIN_SEGMENT_S` from either end, refined sample by sample around the best;
* a change is reported when max F(b) exceeds :data:`CHANGE_THRESHOLD`, calibrated on flights
  without a change (docs/effects.md, "Logs with a fault": the largest F(b) of clean flights
  against that of faulted ones);
* binary segmentation: each side of a reported change is searched again, down to segments of
  2 × :data:`MIN_SEGMENT_S`.

A sup-F over breaks is not F-distributed (Andrews 1993): the threshold is empirical, like the
selection's.

The segments handed to the analysis (:func:`segments`) start :data:`SETTLE_S` after a change:
the estimator and the closed loop take that long to settle on the new coefficients (the
rebuilt coefficients carry the transient of the loads, not a model).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ground.analysis.effects import ChannelModel, prewhitened_f, training_segments

#: Shortest segment on either side of a break, s (100 samples at 50 Hz: the analysis'
#: minimum, ground.analysis.analyze.MIN_SAMPLES).
MIN_SEGMENT_S = 2.0
#: Grid of the first search for the break, s; refined to one sample around the best.
SEARCH_STEP_S = 0.2
#: Σ_c F_c(b) above which a change is reported. Measured (tools/false_positives.py, seeds
#: 1–60): the largest break statistic per clean flight, median 9.5 / max 21.4 (small step),
#: 24.9 / 39.8 (identification manoeuvre), 0 of 120 above 60; with the Table 1 damage at
#: 7.5 s, at least 36 517 (60 of 60 found at 7.516 s, no other change).
CHANGE_THRESHOLD = 60.0
#: Time left out after a change before the next segment's analysis starts, s. Measured on
#: 60 small-step flights with the Table 1 damage at 7.5 s (tools/false_positives.py
#: --fault 7.5): with 0.5 s the segment after the fault got a term on 5 flights (C_L q̄,
#: `mach`; C_D α·δe, q̄; F 25–30); with 1.0 s none of those 5 (docs/effects.md).
SETTLE_S = 1.0
#: Most changes reported in one log.
MAX_CHANGES = 3


@dataclass(frozen=True)
class Change:
    """One change point: its time (s of log time), the joint statistic and each channel's."""

    t_s: float
    statistic: float
    threshold: float
    channel_statistic: dict

    def as_dict(self) -> dict:
        return {"t_s": self.t_s, "statistic": self.statistic, "threshold": self.threshold,
                "channel_statistic": dict(self.channel_statistic)}


def break_statistic(declared: dict[str, tuple[str, ...]], data: dict, rows: np.ndarray,
                    b: int) -> dict[str, float]:
    """F_c(b) of every channel over the samples ``rows`` (indices into ``data``), the break
    before row position ``b`` (module docstring)."""
    t = data["t"][rows]
    segs = training_segments(t)
    after = (np.arange(len(rows)) >= b).astype(float)[:, None]
    out = {}
    for c, terms in declared.items():
        x0 = ChannelModel(c, tuple(terms)).matrix(data)[rows]
        x1 = np.column_stack([x0, x0 * after])
        out[c] = prewhitened_f(x0, x1, data[c][rows], segs, x0.shape[1])
    return out


def _best_break(declared, data, rows: np.ndarray) -> tuple[int, dict] | None:
    t = data["t"][rows]
    lo, hi = t[0] + MIN_SEGMENT_S, t[-1] - MIN_SEGMENT_S
    if hi <= lo:
        return None
    grid = np.arange(lo, hi + 1e-9, SEARCH_STEP_S)
    candidates = np.unique(np.searchsorted(t, grid))

    def score(b):
        f = break_statistic(declared, data, rows, int(b))
        return sum(f.values()), f

    scored = [(score(b), int(b)) for b in candidates]
    (_, _), best = max(scored, key=lambda s: s[0][0])
    step = max(1, int(round(SEARCH_STEP_S * data["fs"])))
    near = [b for b in range(best - step, best + step + 1)
            if lo <= t[min(max(b, 0), len(t) - 1)] <= hi]
    refined = [(score(b), b) for b in near] + scored
    (total, per_channel), b = max(refined, key=lambda s: s[0][0])
    return b, per_channel


def detect_changes(declared: dict[str, tuple[str, ...]], data: dict,
                   threshold: float = CHANGE_THRESHOLD) -> tuple[list[Change], dict | None]:
    """(the changes found, in time order; the largest break statistic of the whole log,
    reported or not: {"t_s", "statistic", "channel_statistic"}) by binary segmentation."""
    found: list[Change] = []
    largest = None
    pending = [np.arange(len(data["t"]))]
    while pending and len(found) < MAX_CHANGES:
        rows = pending.pop()
        best = _best_break(declared, data, rows)
        if best is None:
            continue
        b, per_channel = best
        total = float(sum(per_channel.values()))
        t_b = float(data["t"][rows[b]])
        if largest is None:
            largest = {"t_s": t_b, "statistic": total,
                       "channel_statistic": {c: float(v) for c, v in per_channel.items()}}
        if total > threshold:
            found.append(Change(t_b, total, threshold,
                                {c: float(v) for c, v in per_channel.items()}))
            pending += [rows[:b], rows[b:]]
    return sorted(found, key=lambda c: c.t_s), largest


def segments(changes: list[Change], start_s: float, end_s: float) -> list[tuple[float, float]]:
    """The (start, end) windows, s of log time, between the changes: each segment after a
    change starts :data:`SETTLE_S` after it; the last one ends at ``end_s``."""
    edges = [start_s] + [c.t_s for c in changes] + [end_s]
    out = []
    for k in range(len(edges) - 1):
        a = edges[k] + (SETTLE_S if k > 0 else 0.0)
        b = edges[k + 1] - (1e-6 if k + 1 < len(edges) - 1 else 0.0)
        out.append((a, b if math.isfinite(b) else math.inf))
    return out
