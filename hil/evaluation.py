"""Evaluation against the plant's truth (tracking error, twin coefficient error), and the
bounded running statistics every process keeps of a flight (durations, errors).

:class:`TrackingStatistics` and :func:`coefficient_nrmse` are truth-side (the flight computer
never uses them). :class:`RunningStatistics` and :class:`DurationStatistics` are plain
arithmetic on a stream of numbers, used by the plant, the flight computer and ``hfv sim``
alike: their memory is fixed whatever the flight's length (issue 12 §5: a realtime hour
kept every frame's figures before, ~150 MB).

Units: errors are reported in SI with the unit in the key (``_m``, ``_mps``), durations in ms
(``_ms``), as the JSON summaries of ``hfv sim`` / ``hfv run``.

Running statistics
------------------
* count, mean and RMS: the sums Σx and Σx² are Neumaier-compensated (Neumaier 1974, the
  improved Kahan–Babuška sum): s ← s + x and c ← c + ((s − t) + x or (x − t) + s), the
  rounding error of each addition, so ``s + c`` is the sum to about one rounding whatever
  the count (it agrees with ``np.sqrt(np.mean(np.square(x)))`` to ~1e-16 relative, tested
  to 1e-14). ``s`` alone is the plain left-to-right sum: it is what ``np.mean(e**2,
  axis=0)`` of an (n, 2) array computes (numpy's pairwise summation runs only along a
  contiguous axis), kept as :attr:`RunningStatistics.rms_sequential` so the tracking
  figures stay those of the summaries before (bit for bit, tested).
* min, max and max |x|: exact.
* percentiles (:class:`DurationStatistics`): counts in a fixed histogram of log-spaced bins
  from 1 ns to 10⁶ s, each bin [a, a·R) with R = (1 + r)/(1 − r) and represented by
  2aR/(1 + R), so every value in it is within r = :data:`PERCENTILE_RESOLUTION` (0.5 %)
  relative of its representative. A percentile is numpy's "linear" one
  (``np.percentile``) taken on the representatives of the two order statistics around it,
  each clamped to [min, max]: within 0.5 % relative of ``np.percentile`` of the same
  values (tested); values below 1 ns (0, or a negative clock difference) are one bin
  represented by 0 (1 ns absolute), values from 10⁶ s up one bin represented by the max.
  About 3 500 counters (28 kB) per statistic.
"""

from __future__ import annotations

import math

import numpy as np

from hil import aerodynamics
from hil.mission import reference_commands
from hil.parameters import AeroCoefficients
from hil.state import S
from hil.units import M_PER_FT

#: The flight envelope over which the twin's coefficients are compared (issue 3):
#: α from 0° to 6°, δe from −10° to 25°, on a 25 × 36 grid.
ENVELOPE_ALPHA = np.radians(np.linspace(0.0, 6.0, 25))
ENVELOPE_ELEVATOR = np.radians(np.linspace(-10.0, 25.0, 36))

#: Relative resolution r of :class:`DurationStatistics`' percentiles (see the module
#: docstring): p50 and p99 are within 0.5 % of numpy's of the same values, the max exact.
PERCENTILE_RESOLUTION = 0.005
#: The histogram's range, s: below, one bin (represented by 0); from the top up, one bin
#: (represented by the exact max).
PERCENTILE_LOWEST_S = 1e-9
PERCENTILE_HIGHEST_S = 1e6
_RATIO = (1.0 + PERCENTILE_RESOLUTION) / (1.0 - PERCENTILE_RESOLUTION)
_LOG_RATIO = math.log(_RATIO)
#: regular bins 1.._BINS: [lowest·R^(k−1), lowest·R^k); 0 below them, _BINS + 1 above
_BINS = math.ceil(math.log(PERCENTILE_HIGHEST_S / PERCENTILE_LOWEST_S) / _LOG_RATIO)
#: values buffered before they are folded into the sums and the histogram (fixed memory)
_BUFFER = 1024


def _neumaier(s: float, c: float, x: np.ndarray) -> tuple[float, float]:
    """(s, c) after adding the values ``x`` in order, Neumaier's compensated sum: ``s`` the
    plain left-to-right sum (``np.cumsum``, sequential), ``c`` the sum of each addition's
    rounding error t = s + x: (s − t) + x if |s| ≥ |x| else (x − t) + s. A non-finite
    value makes ``s`` inf or nan, as numpy's sum (``c`` is then meaningless)."""
    partial = np.cumsum(np.concatenate(([s], x)))
    before, after = partial[:-1], partial[1:]
    if not math.isfinite(after[-1]):
        return float(after[-1]), 0.0
    error = np.where(np.abs(before) >= np.abs(x), (before - after) + x, (x - after) + before)
    return float(after[-1]), c + math.fsum(error.tolist())


def _compensated(s: float, c: float) -> float:
    return s + c if math.isfinite(s) else s


class RunningStatistics:
    """Count, mean, RMS, min, max and max |x| of a stream of numbers, in fixed memory (the
    module docstring gives the arithmetic). :meth:`add` one value or :meth:`extend` with an
    array. A nan or inf value makes the figures nan or inf, as numpy's would. Units: those
    of the values."""

    def __init__(self) -> None:
        self._count = 0  # values folded in (the buffered ones are not yet)
        self._sum = self._sum_c = 0.0  # Σx: sequential sum, compensation
        self._squares = self._squares_c = 0.0  # Σx²
        self._min, self._max, self._max_abs = math.inf, -math.inf, 0.0
        self._buffer = np.empty(_BUFFER)
        self._buffered = 0

    def add(self, value: float) -> None:
        self._buffer[self._buffered] = value
        self._buffered += 1
        if self._buffered == _BUFFER:
            self._flush()

    def extend(self, values) -> None:
        self._flush()
        self._fold(np.asarray(values, dtype=float).ravel())

    def _flush(self) -> None:
        if self._buffered:
            n, self._buffered = self._buffered, 0
            self._fold(self._buffer[:n])

    def _fold(self, x: np.ndarray) -> None:
        if x.size == 0:
            return
        self._count += int(x.size)
        self._sum, self._sum_c = _neumaier(self._sum, self._sum_c, x)
        self._squares, self._squares_c = _neumaier(self._squares, self._squares_c, x**2)
        # np.minimum / np.maximum: a nan stays nan, as in np.max
        self._min = float(np.minimum(self._min, np.min(x)))
        self._max = float(np.maximum(self._max, np.max(x)))
        self._max_abs = float(np.maximum(self._max_abs, np.max(np.abs(x))))
        self._histogram(x)

    @property
    def count(self) -> int:
        """The number of values added."""
        return self._count + self._buffered

    def _histogram(self, x: np.ndarray) -> None:
        """Hook for :class:`DurationStatistics`."""

    def _figure(self, value: float) -> float:
        self._flush()
        return value if self._count else math.nan

    @property
    def mean(self) -> float:
        """Σx / n (compensated); nan when empty."""
        self._flush()
        return _compensated(self._sum, self._sum_c) / self._count if self._count else math.nan

    @property
    def rms(self) -> float:
        """√(Σx² / n) (compensated); nan when empty."""
        self._flush()
        return math.sqrt(_compensated(self._squares, self._squares_c) / self._count) \
            if self._count else math.nan

    @property
    def rms_sequential(self) -> float:
        """√(Σx² / n) with Σ the plain left-to-right sum: ``np.sqrt(np.mean(e**2, axis=0))``
        of the column of an (n, k) array, bit for bit; nan when empty."""
        self._flush()
        return math.sqrt(self._squares / self._count) if self._count else math.nan

    @property
    def min(self) -> float:
        return self._figure(self._min)

    @property
    def max(self) -> float:
        return self._figure(self._max)

    @property
    def max_abs(self) -> float:
        return self._figure(self._max_abs)


class DurationStatistics(RunningStatistics):
    """:class:`RunningStatistics` of durations (s) with their percentiles from a fixed
    log-spaced histogram (resolution :data:`PERCENTILE_RESOLUTION`, module docstring)."""

    def __init__(self) -> None:
        super().__init__()
        self._counts = np.zeros(_BINS + 2, dtype=np.int64)

    def _histogram(self, x: np.ndarray) -> None:
        with np.errstate(divide="ignore", invalid="ignore"):
            k = np.floor(np.log(x / PERCENTILE_LOWEST_S) / _LOG_RATIO)
        # below the lowest: bin 0; nan and from the highest up: bin _BINS + 1
        regular = np.where(np.isnan(k), _BINS + 1.0, np.clip(k, 0.0, _BINS) + 1.0)
        index = np.where(x < PERCENTILE_LOWEST_S, 0.0, regular)
        self._counts += np.bincount(index.astype(np.int64), minlength=_BINS + 2)

    def _representative(self, rank: int, cumulative: np.ndarray) -> float:
        """The value standing for the ``rank``-th smallest (0-based), clamped to [min, max]:
        the exact min and max for the first and the last."""
        if rank == 0:
            return self._min
        if rank >= self._count - 1:
            return self._max
        k = int(np.searchsorted(cumulative, rank, side="right"))
        if k == 0:
            value = 0.0
        elif k > _BINS:
            value = self._max
        else:
            low = PERCENTILE_LOWEST_S * _RATIO ** (k - 1)
            value = 2.0 * low * _RATIO / (1.0 + _RATIO)
        return min(max(value, self._min), self._max)

    def percentile(self, q: float) -> float:
        """``np.percentile(values, q)`` (linear) within the resolution; nan when empty."""
        self._flush()
        if not self._count:
            return math.nan
        position = q / 100.0 * (self._count - 1)
        rank = math.floor(position)
        fraction = position - rank
        cumulative = np.cumsum(self._counts)
        low = self._representative(rank, cumulative)
        if fraction == 0.0:
            return low
        high = self._representative(rank + 1, cumulative)
        return low + fraction * (high - low)

    def percentiles_ms(self) -> dict[str, float]:
        """p50, p99 (within the resolution) and max (exact) in ms; nan when empty."""
        if not self.count:
            return {"p50": math.nan, "p99": math.nan, "max": math.nan}
        return {"p50": self.percentile(50) * 1e3, "p99": self.percentile(99) * 1e3,
                "max": self.max * 1e3}


class _PhaseErrors:
    """The errors of one phase: the last samples (t µs, h ft, V ft/s) until
    ``CHUNK`` of them are there, then altitude and speed error statistics."""

    CHUNK = 4096

    def __init__(self) -> None:
        self.t_us = np.empty(self.CHUNK, dtype=np.int64)
        self.h = np.empty(self.CHUNK)
        self.v = np.empty(self.CHUNK)
        self.pending = 0
        self.altitude = RunningStatistics()  # h − h_ref, ft
        self.speed = RunningStatistics()  # V − V_ref, ft/s


class TrackingStatistics:
    """Truth-side evaluation: altitude and speed error against the scenario's reference,
    before and after the first scheduled fault (RMS and max, ft and ft/s; also SI).

    Fixed memory (issue 12 §5): a sample is recorded (t, h, V) in a buffer of
    ``_PhaseErrors.CHUNK`` samples; when it is full, and at :meth:`summary`, the references
    are evaluated over the buffered samples at once (the same elementwise arithmetic as one
    :func:`hil.mission.reference_commands` call per sample, so the same figures; a test
    checks it) and the errors folded into :class:`RunningStatistics`. The RMS is
    :attr:`RunningStatistics.rms_sequential`, the arithmetic of the summaries before (so the
    same bits); the compensated one differs by at most a few units in the last place.
    """

    def __init__(self, scenario):
        self.scenario = scenario
        self.fault_us = min((round(f.time_s * 1e6) for f in scenario.faults), default=None)
        self._phases = {"before_fault": _PhaseErrors(), "after_fault": _PhaseErrors()}

    def add(self, plant) -> None:
        self.add_state(plant.t_us, plant.state)

    def add_state(self, t_us: int, x) -> None:
        """Add the true state ``x`` (9,) at simulation time ``t_us``."""
        phase = self._phases["after_fault" if self.fault_us is not None and t_us >= self.fault_us
                             else "before_fault"]
        i = phase.pending
        phase.t_us[i], phase.h[i], phase.v[i] = t_us, x[S.H], x[S.V]
        phase.pending = i + 1
        if phase.pending == phase.CHUNK:
            self._fold(phase)

    def _fold(self, phase: _PhaseErrors) -> None:
        n, phase.pending = phase.pending, 0
        if n == 0:
            return
        ref = reference_commands(self.scenario, phase.t_us[:n] * 1e-6)
        phase.altitude.extend(phase.h[:n] - ref.altitude_ft)
        phase.speed.extend(phase.v[:n] - ref.speed_fps)

    def summary(self) -> dict:
        out = {}
        for name, phase in self._phases.items():
            self._fold(phase)
            samples = phase.altitude.count
            if not samples:
                continue
            out[name] = {
                "altitude_error_rms_m": phase.altitude.rms_sequential * M_PER_FT,
                "altitude_error_max_m": phase.altitude.max_abs * M_PER_FT,
                "speed_error_rms_mps": phase.speed.rms_sequential * M_PER_FT,
                "speed_error_max_mps": phase.speed.max_abs * M_PER_FT,
                "samples": samples,
            }
        return out


def coefficient_nrmse(estimate, truth: AeroCoefficients,
                      extra: dict[str, float] | None = None) -> dict[str, float]:
    """Normalised RMS error of predicted C_L, C_D, C_M over the envelope grid.

    ``estimate`` is an :class:`AeroCoefficients` or anything with ``predict(alpha, elevator,
    extra) -> (CL, CD, CM)``; an augmented model's extra signals are held at the values in
    ``extra`` over the grid (e.g. q̂ = 0: the envelope is steady flight). NRMSE =
    RMS(predicted − true) / RMS(true) per channel.
    """
    a, d = np.meshgrid(ENVELOPE_ALPHA, ENVELOPE_ELEVATOR, indexing="ij")
    true = aerodynamics.coefficients(a, d, truth)
    if isinstance(estimate, AeroCoefficients):
        predicted = aerodynamics.coefficients(a, d, estimate)
    elif extra:
        predicted = estimate.predict(a, d, {k: np.full(a.shape, v) for k, v in extra.items()})
    else:
        predicted = estimate.predict(a, d)
    out = {}
    for name, p, t in zip(("CL", "CD", "CM"), predicted, true, strict=True):
        out[name] = float(math.sqrt(np.mean((p - t) ** 2)) / math.sqrt(np.mean(t**2)))
    return out


def percentiles_ms(samples_s) -> dict[str, float]:
    """p50, p99 and max of durations given in seconds, reported in ms: of a
    :class:`DurationStatistics` (p50 and p99 within :data:`PERCENTILE_RESOLUTION`, max
    exact), or exactly (``np.percentile``) of a sequence of seconds; nan when empty."""
    if isinstance(samples_s, DurationStatistics):
        return samples_s.percentiles_ms()
    if len(samples_s) == 0:
        return {"p50": math.nan, "p99": math.nan, "max": math.nan}
    v = np.asarray(samples_s) * 1e3
    return {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)),
            "max": float(np.max(v))}
