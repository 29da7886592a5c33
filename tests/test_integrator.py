"""Integrator step-size argument of hil.integrator, checked by halving the step."""

import numpy as np

from hil import dynamics, integrator, trim
from hil.parameters import nominal
from hil.state import S


def _fly(dt: float, duration: float = 10.0) -> np.ndarray:
    """Open-loop 10 s from trim with an elevator doublet that excites both bending modes.

    The short period is unstable, so the doublet is small and the comparison is of two
    integrations of the same (diverging) solution.
    """
    v = nominal()
    r = trim.trim(85_000.0, 7702.08, v)
    x = r.state.copy()
    n = int(round(duration / dt))
    for k in range(n):
        t = k * dt
        u = r.inputs.copy()
        u[1] += np.radians(0.5) * (1.0 if 1.0 <= t < 1.5 else -1.0 if 1.5 <= t < 2.0 else 0.0)
        x = integrator.rk4_step(lambda t_, y, u=u: dynamics.derivative(t_, y, u, v), t, x, dt)
    return x


def test_halving_the_step_changes_the_10s_trajectory_less_than_tolerance():
    coarse = _fly(integrator.DEFAULT_STEP_S)
    fine = _fly(integrator.DEFAULT_STEP_S / 2)
    # Stated tolerance: 1e-6 of the scale of each state (ft, ft/s, rad, η).
    scale = np.array([1e3, 1e2, 1e-1, 1e-1, 1e-1, 1e-2, 1e-1, 1e-2, 1e-1])
    err = np.abs(coarse - fine) / scale
    assert err.max() < 1e-6, dict(zip([s.name for s in S], err, strict=True))
