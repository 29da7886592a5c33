"""Evaluation against the plant's truth: tracking error, twin coefficient error.

Truth-side (the flight computer never imports this). Units: errors are reported in SI with
the unit in the key (``_m``, ``_mps``), as the JSON summaries of ``hfv sim`` / ``hfv run``.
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


class TrackingStatistics:
    """Truth-side evaluation: altitude and speed error against the scenario's reference,
    before and after the first scheduled fault (RMS and max, ft and ft/s; also SI).

    Adding a sample only records (t, h, V): the references are evaluated in
    :meth:`summary`, over all the samples at once (the same elementwise arithmetic as one
    :func:`hil.mission.reference_commands` call per sample, so the same figures; a test
    checks it), because the plant process adds a sample on every 4 ms frame.
    """

    def __init__(self, scenario):
        self.scenario = scenario
        self.fault_us = min((round(f.time_s * 1e6) for f in scenario.faults), default=None)
        self._samples: dict[str, list[tuple[int, float, float]]] = {"before_fault": [],
                                                                    "after_fault": []}

    def add(self, plant) -> None:
        self.add_state(plant.t_us, plant.state)

    def add_state(self, t_us: int, x) -> None:
        """Add the true state ``x`` (9,) at simulation time ``t_us``."""
        phase = ("after_fault" if self.fault_us is not None and t_us >= self.fault_us
                 else "before_fault")
        self._samples[phase].append((t_us, x[S.H], x[S.V]))

    def errors(self, phase: str) -> np.ndarray:
        """(n, 2) altitude and speed errors h − h_ref (ft), V − V_ref (ft/s) of a phase."""
        samples = self._samples[phase]
        if not samples:
            return np.zeros((0, 2))
        t_us, h, v = (np.array(column) for column in zip(*samples, strict=True))
        ref = reference_commands(self.scenario, t_us * 1e-6)
        return np.stack([h - ref.altitude_ft, v - ref.speed_fps], axis=-1)

    def summary(self) -> dict:
        out = {}
        for phase, samples in self._samples.items():
            if not samples:
                continue
            e = self.errors(phase)
            rms, worst = np.sqrt(np.mean(e**2, axis=0)), np.max(np.abs(e), axis=0)
            out[phase] = {
                "altitude_error_rms_m": float(rms[0] * M_PER_FT),
                "altitude_error_max_m": float(worst[0] * M_PER_FT),
                "speed_error_rms_mps": float(rms[1] * M_PER_FT),
                "speed_error_max_mps": float(worst[1] * M_PER_FT),
                "samples": len(samples),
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
    """p50, p99 and max of durations given in seconds, reported in ms."""
    if len(samples_s) == 0:
        return {"p50": math.nan, "p99": math.nan, "max": math.nan}
    v = np.asarray(samples_s) * 1e3
    return {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)),
            "max": float(np.max(v))}
