"""State and input index maps. States are 1-D float arrays of shape (9,), inputs (2,).

Batched arrays put the index on the last axis: shape (..., 9) and (..., 2).
Units are internal (ft, s, rad).
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np


class S(IntEnum):
    """Indices of the nine states of eq. (1) of Zhang et al. 2024."""

    H = 0  # altitude h, ft
    V = 1  # speed V, ft/s
    ALPHA = 2  # angle of attack α, rad
    THETA = 3  # pitch angle θ, rad
    Q = 4  # pitch rate Q, rad/s
    ETA1 = 5  # first bending mode η1
    ETA1_DOT = 6  # η̇1, 1/s·[η]
    ETA2 = 7  # second bending mode η2
    ETA2_DOT = 8  # η̇2


class U(IntEnum):
    """Indices of the two inputs."""

    PHI = 0  # fuel-to-air equivalence ratio Φ, dimensionless
    ELEVATOR = 1  # elevator deflection δe, rad


N_STATES = len(S)
N_INPUTS = len(U)

STATE_UNITS = {
    S.H: "ft",
    S.V: "ft/s",
    S.ALPHA: "rad",
    S.THETA: "rad",
    S.Q: "rad/s",
    S.ETA1: "eta",
    S.ETA1_DOT: "eta/s",
    S.ETA2: "eta",
    S.ETA2_DOT: "eta/s",
}


def check_state(x, name: str = "x") -> np.ndarray:
    """Return ``x`` as a float array of shape (9,), or raise ValueError naming the problem."""
    x = np.asarray(x, dtype=float)
    if x.shape != (N_STATES,):
        raise ValueError(f"{name} must have shape ({N_STATES},), got {x.shape}")
    return x


def check_input(u, name: str = "u") -> np.ndarray:
    """Return ``u`` as a float array of shape (2,), or raise ValueError."""
    u = np.asarray(u, dtype=float)
    if u.shape != (N_INPUTS,):
        raise ValueError(f"{name} must have shape ({N_INPUTS},), got {u.shape}")
    return u


def state_view(x) -> dict[str, float]:
    """Readable view of a state for logs: name → value (internal units)."""
    x = check_state(x)
    return {s.name.lower(): float(x[s]) for s in S}
