"""Fixed-step integration.

The plant integrates with classical fourth-order Runge-Kutta at h = 2 ms (500 Hz internal,
two sub-steps per 4 ms lockstep frame). Why that step:

* Stiffest dynamics: the second bending mode, ω2 = 54 rad/s (ASSUMED value, with ζ = 0.02),
  and the elevator servo, 1/τ_e = 50 rad/s. RK4's stability boundary on the imaginary axis
  is |λh| ≤ 2√2 ≈ 2.83 and on the real axis 2.79, so h ≤ 52 ms would be stable; accuracy
  is the binding constraint.
* RK4's relative error in a lightly damped oscillator is ≈ (ωh)⁴/120 per radian of phase
  (the amplitude error of the method's growth factor): at ωh = 54·0.002 = 0.108 that is
  1.1e-6 per radian, so over 10 s (540 rad of the second mode) the phase and amplitude of
  the mode are kept to better than 1e-3 relative. The rigid states are far slower
  (short period ≈ 1.7 rad/s).
* Halving the step must change the 10 s trajectory by less than the tolerance stated in
  ``tests/test_integrator.py``; that test is the check of this argument.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

#: Default integration step of the plant, s.
DEFAULT_STEP_S = 0.002


def rk4_step(f: Callable[[float, np.ndarray], np.ndarray], t: float, y: np.ndarray,
             dt: float) -> np.ndarray:
    """One classical RK4 step of y' = f(t, y). Returns a new array; ``y`` is not modified.

    The plant's fast form (:meth:`hil.plant.Plant._step_fast`) writes these same stage
    expressions out over its 12 floats, in the same order, so both give the same numbers."""
    k1 = f(t, y)
    k2 = f(t + 0.5 * dt, y + 0.5 * dt * k1)
    k3 = f(t + 0.5 * dt, y + 0.5 * dt * k2)
    k4 = f(t + dt, y + dt * k3)
    return y + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
