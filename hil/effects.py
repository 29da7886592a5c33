"""Effects the published model lacks: plant truth only.

The flight computer must never import this module (a test checks it). The magnitudes live
in scenario files (``[hidden_effects]``), not here: every default is zero, i.e. the plant is
exactly the published model unless a scenario says otherwise. They are the test data for the
residual analysis (DESIGN §5).

Added to the truth aerodynamics, with α, δe in rad, Q in rad/s, V in ft/s, c̄ in ft:

* ``CM_q``:  C_M += CM_q · Q·c̄/(2V)              (pitch damping, dimensionless)
* ``CL_alpha3``: C_L += CL_alpha3 · α³            (cubic lift, 1/rad³)
* ``CM_eta1``, ``CM_eta2``: C_M += CM_eta1·η1 + CM_eta2·η2  (elastic contribution, 1/[η])
* ``elevator_delay_s``: the aerodynamics sees δe(t − τ) while the servo reports δe(t)
  (a pure delay, s; realised on the integrator's grid, rounded to the nearest step).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass


@dataclass(frozen=True)
class HiddenEffects:
    CM_q: float = 0.0
    CL_alpha3: float = 0.0
    CM_eta1: float = 0.0
    CM_eta2: float = 0.0
    elevator_delay_s: float = 0.0

    def __post_init__(self) -> None:
        if self.elevator_delay_s < 0.0:
            raise ValueError(f"elevator_delay_s must be >= 0, got {self.elevator_delay_s}")

    @property
    def any(self) -> bool:
        """True when at least one effect is switched on."""
        return any(getattr(self, f.name) != 0.0 for f in dataclasses.fields(self))

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))


def increments(effects: HiddenEffects, geometry):
    """The coefficient increments of the aerodynamic effects, as the callable that
    :func:`hil.dynamics.derivative` takes: ``(x, u) -> (ΔC_L, ΔC_D, ΔC_M)``.

    Returns None when no aerodynamic effect is on (the delay is applied by the plant, not
    here). ``geometry`` is a :class:`hil.parameters.Geometry` (c̄ for the pitch damping).
    """
    from hil.state import S

    if not (effects.CM_q or effects.CL_alpha3 or effects.CM_eta1 or effects.CM_eta2):
        return None
    half_chord = 0.5 * geometry.mean_chord

    def delta(x, u):
        alpha = x[..., S.ALPHA]
        # ΔC_L = C_L^α³ α³
        dcl = effects.CL_alpha3 * alpha**3
        # ΔC_M = C_M,q Q c̄/(2V) + C_M^η1 η1 + C_M^η2 η2
        dcm = (effects.CM_q * x[..., S.Q] * half_chord / x[..., S.V]
               + effects.CM_eta1 * x[..., S.ETA1] + effects.CM_eta2 * x[..., S.ETA2])
        return dcl, 0.0 * alpha, dcm

    return delta


def increment_coefficients(effects: HiddenEffects) -> tuple[float, float, float, float] | None:
    """(CL_alpha3, CM_q, CM_eta1, CM_eta2): the aerodynamic effects as the constants of
    :func:`hil.dynamics.scalar_model` (the plant's fast form of :func:`increments`, same
    equations). None when no aerodynamic effect is on, as for :func:`increments`."""
    if not (effects.CM_q or effects.CL_alpha3 or effects.CM_eta1 or effects.CM_eta2):
        return None
    return (effects.CL_alpha3, effects.CM_q, effects.CM_eta1, effects.CM_eta2)
