"""Forces, moment and coefficient "measurements" from flight data (Zhang et al. 2024, §3.1).

The paper's Figure 1: the accelerometer gives the resultant (non-gravitational) force, the
attitude gives its direction relative to the velocity, the engine model gives the thrust, and
together they give lift, drag and pitching moment; dividing by q̄S (q̄Sc̄) gives the
coefficient values that the twin's least squares fits (§3.3, ϝ_L = 2L/(ρV²S) etc.).

Inputs (internal units: ft, slug, s, lbf, rad, per foot of span): α, h, V and Q̇ from the
estimator, the measured specific force f_b (body FRD, ft/s²) and the measured engine Φ. The
published model supplies m, Iyy, S, c̄, z_T, ρ(h) and the thrust fit T(α, Φ)
(:func:`hil.propulsion.thrust`): what a flight computer knows. The aerodynamic coefficients
of the model are *not* used: they are what is being measured.

Inverting the accelerometer model of :func:`hil.dynamics.specific_force_body`,

    m f_x = T + L sin α − D cos α,      m f_z = −(L cos α + D sin α),

(thrust along body x, lift normal to the velocity, drag against it) gives

    L = m (f_x sin α − f_z cos α) − T sin α,
    D = −m (f_x cos α + f_z sin α) + T cos α,

and the pitch equation Iyy Q̇ = z_T T + M_aero + ψ1 η̈1 + ψ2 η̈2 of eq. (1) gives

    M_aero = Iyy Q̇ − z_T T.

The flexible term ψ1η̈1 + ψ2η̈2 is unknown to the flight computer (the modal states are not
measured and the modal data are not public) and is dropped. It is small: on the paper scenario
flown by ``hfv.responder`` its share of Q̇ is 2.1e-4 rad/s² RMS (5.7e-4 at most), 0.3 % of the
RMS aerodynamic moment, below the Q̇ estimation error (6.5e-3 rad/s² RMS). Then, with
q̄ = ½ ρ(h) V²,

    C_L = L/(q̄ S),   C_D = D/(q̄ S),   C_M = M_aero/(q̄ S c̄).

Everything broadcasts over leading array axes (a whole data window in one call).
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np
from scipy import signal

from hil import atmosphere, propulsion
from hil.parameters import VehicleParameters, nominal

__all__ = ["AeroReconstruction", "CentredPitchAcceleration", "centred_qdot", "centred_qdot_weights",
           "reconstruct", "reconstruct_estimate", "reconstruct_scalar"]

#: Q̇ for the twin: a centred Savitzky–Golay differentiator of the estimated pitch rate over
#: 2·``QDOT_HALF_WINDOW`` + 1 frames, cubic (``QDOT_ORDER``). Our choice, measured on the
#: paper's flight (session-2 note of issue 3): the Kalman filter's own Q̇ is a causal estimate
#: whose error is not a pure lag; during the transient after the Table 1 fault it is
#: systematic (mean −1.9e-3 rad/s² over 10.0–10.5 s, +1.8e-3 over 10.5–11.5 s, i.e. ±1.6e-3 in
#: C_M), and a least-squares fit of C_M on 10–11.5 s with it misses the true after-fault
#: coefficients by 9.7 % NRMSE even with true α and δe as regressors; the centred derivative
#: has no phase lag, and the same fit reaches 1.7–3.2 %. The price: the twin's samples are
#: ``QDOT_HALF_WINDOW`` frames (40 ms at 250 Hz) old.
QDOT_HALF_WINDOW = 5
QDOT_ORDER = 2


def centred_qdot_weights(frame_s: float, half_window: int = QDOT_HALF_WINDOW,
                         order: int = QDOT_ORDER) -> np.ndarray:
    """Weights w (2·half_window + 1,) with Q̇(t_k) ≈ Σ_j w_j q(t_{k−half_window+j}), for
    samples ``frame_s`` apart (s): the least-squares polynomial of degree ``order`` through the
    window, differentiated at its centre (Savitzky–Golay)."""
    if half_window < 1 or not 1 <= order <= 2 * half_window:
        raise ValueError(f"centred Q̇ needs half_window >= 1 and 1 <= order <= 2·half_window, "
                         f"got {half_window}, {order}")
    if not frame_s > 0.0:
        raise ValueError(f"frame_s must be > 0, got {frame_s}")
    return signal.savgol_coeffs(2 * half_window + 1, order, deriv=1, delta=frame_s, use="dot")


def centred_qdot(t_us, q, half_window: int = QDOT_HALF_WINDOW,
                 order: int = QDOT_ORDER) -> np.ndarray:
    """The batch form of :class:`CentredPitchAcceleration` over a whole record: Q̇ (rad/s²) at
    every frame whose window of 2·half_window + 1 frames is contiguous and evenly spaced
    (frame times ``t_us`` in µs, pitch rates ``q`` in rad/s), NaN elsewhere. Equal to the
    streaming form frame by frame (tested)."""
    t_us = np.asarray(t_us, dtype=np.int64)
    q = np.asarray(q, dtype=float)
    out = np.full(q.shape, np.nan)
    c = CentredPitchAcceleration(half_window, order)
    for i, (t, v) in enumerate(zip(t_us.tolist(), q.tolist(), strict=True)):
        r = c.push(t, v, i)
        if r is not None:
            out[r[0]] = r[1]
    return out


class CentredPitchAcceleration:
    """Streaming centred Q̇: :meth:`push` a frame's time (µs), its pitch rate (rad/s) and any
    payload; once 2·half_window + 1 evenly spaced frames are held, it returns the payload of the
    centre frame and Q̇ there (rad/s²), else None. A gap or a change of spacing (more than
    1 µs) restarts the window, so the differentiator only ever sees contiguous frames."""

    def __init__(self, half_window: int = QDOT_HALF_WINDOW, order: int = QDOT_ORDER) -> None:
        centred_qdot_weights(1.0, half_window, order)  # validates
        self.half_window, self.order = half_window, order
        n = 2 * half_window + 1
        self._frames: collections.deque = collections.deque(maxlen=n)
        self._spacing_us: int | None = None
        self._weights: np.ndarray | None = None
        #: the window's pitch rates, each written at slot i and i + n so that the last n in
        #: time order are always the contiguous view [i + 1, i + 1 + n) (no array to build
        #: per frame); ``_count``: frames pushed since the last reset
        self._rates = np.zeros(2 * n)
        self._count = 0

    def reset(self) -> None:
        self._frames.clear()
        self._spacing_us = None
        self._count = 0

    def push(self, t_us: int, q: float, payload=None, smooth=None):
        """Returns (centre payload, Q̇ at the centre, ``smooth`` at the centre) or None;
        ``smooth`` (an array per frame, optional) is smoothed by the same polynomial fit
        (zero phase), e.g. the specific force."""
        if self._frames:
            spacing = t_us - self._frames[-1][0]
            if spacing <= 0 or (self._spacing_us is not None
                                and abs(spacing - self._spacing_us) > 1):
                self.reset()
            elif self._spacing_us is None:
                self._spacing_us = spacing
                self._weights = centred_qdot_weights(spacing * 1e-6, self.half_window,
                                                     self.order)
                self._smoothing = signal.savgol_coeffs(2 * self.half_window + 1, self.order,
                                                       use="dot")
        self._frames.append((t_us, q, payload, smooth))
        n = self._frames.maxlen
        slot = self._count % n
        self._rates[slot] = self._rates[slot + n] = q
        self._count += 1
        if len(self._frames) < n:
            return None
        # Q̇ = w · (q of the window, oldest first): the same 1-D dot as on a fresh array
        qdot = float(self._weights @ self._rates[slot + 1:slot + 1 + n])
        smoothed = None
        if smooth is not None:
            smoothed = self._smoothing @ np.array([f[3] for f in self._frames])
        return self._frames[self.half_window][2], qdot, smoothed


@dataclass(frozen=True)
class AeroReconstruction:
    """Reconstructed loads and coefficients (arrays of the broadcast shape, or floats).

    Units: q̄ lbf/ft²; T, L, D lbf/ft; moments lbf·ft/ft; coefficients dimensionless.
    ``moment`` is the total rigid pitching moment Iyy·Q̇ = z_T T + M_aero.
    """

    qbar: np.ndarray
    thrust: np.ndarray
    lift: np.ndarray
    drag: np.ndarray
    moment: np.ndarray
    aero_moment: np.ndarray
    cl: np.ndarray
    cd: np.ndarray
    cm: np.ndarray


def reconstruct(alpha, h, V, qdot, specific_force_b, phi,
                vehicle: VehicleParameters | None = None) -> AeroReconstruction:
    """L, D, M_aero and C_L, C_D, C_M from α (rad), h (ft), V (ft/s), Q̇ (rad/s²), the
    specific force f_b (..., 3) ft/s² (body FRD; f_y unused) and the engine Φ.

    ``vehicle`` defaults to the published model :func:`hil.parameters.nominal`; only its
    mass, geometry, atmosphere and thrust fit are used.
    """
    vehicle = vehicle if vehicle is not None else nominal()
    alpha = np.asarray(alpha, dtype=float)
    f = np.asarray(specific_force_b, dtype=float)
    if f.shape[-1:] != (3,):
        raise ValueError(f"specific_force_b must have a last axis of 3, got shape {f.shape}")
    fx, fz = f[..., 0], f[..., 2]
    m, iyy = vehicle.mass.mass, vehicle.mass.pitch_inertia
    geo = vehicle.geometry
    sin_a, cos_a = np.sin(alpha), np.cos(alpha)
    # q̄ = ½ ρ(h) V²
    qbar = 0.5 * np.asarray(atmosphere.density(h, vehicle.atmosphere)) * np.asarray(V, float)**2
    # T = T(α, Φ), published thrust fit
    thrust = np.asarray(propulsion.thrust(alpha, np.asarray(phi, dtype=float), vehicle.thrust))
    # L = m (f_x sin α − f_z cos α) − T sin α
    lift = m * (fx * sin_a - fz * cos_a) - thrust * sin_a
    # D = −m (f_x cos α + f_z sin α) + T cos α
    drag = -m * (fx * cos_a + fz * sin_a) + thrust * cos_a
    # Iyy Q̇ = z_T T + M_aero   (flexible ψ η̈ terms dropped)
    moment = iyy * np.asarray(qdot, dtype=float)
    aero_moment = moment - geo.thrust_moment_arm * thrust
    qs = qbar * geo.reference_area
    # C_L = L/(q̄S), C_D = D/(q̄S), C_M = M_aero/(q̄Sc̄)
    return AeroReconstruction(qbar=qbar, thrust=thrust, lift=lift, drag=drag, moment=moment,
                              aero_moment=aero_moment, cl=lift / qs, cd=drag / qs,
                              cm=aero_moment / (qs * geo.mean_chord))


def reconstruct_scalar(alpha: float, h: float, V: float, qdot: float, fx: float, fz: float,
                       phi: float, vehicle: VehicleParameters) -> tuple[float, float, float]:
    """(C_L, C_D, C_M) of :func:`reconstruct` for one sample in plain floats (f_x, f_z the body
    specific force, ft/s²): the same equations in the same IEEE operations, so the same bits
    (tested; ``math.sin``/``cos``/``exp`` agree with numpy's on this platform, and numpy's
    ``α**3`` is C ``pow`` as Python's). For the flight computer's 250 Hz feed, where the
    arrays cost more than the arithmetic."""
    m, iyy = vehicle.mass.mass, vehicle.mass.pitch_inertia
    geo, atm = vehicle.geometry, vehicle.atmosphere
    sin_a, cos_a = math.sin(alpha), math.cos(alpha)
    # q̄ = ½ ρ(h) V²,  ρ = ρ0 exp(−(h − h0)/hs)
    qbar = 0.5 * (atm.rho0 * math.exp(-(h - atm.h0) / atm.hs)) * (V * V)
    # T = T(α, Φ), published thrust fit (hil.propulsion.thrust)
    b = vehicle.thrust.beta
    thrust = ((b[0] * phi + b[1]) * alpha**3 + (b[2] * phi + b[3]) * (alpha * alpha)
              + (b[4] * phi + b[5]) * alpha + (b[6] * phi + b[7]))
    # L = m (f_x sin α − f_z cos α) − T sin α;  D = −m (f_x cos α + f_z sin α) + T cos α
    lift = m * (fx * sin_a - fz * cos_a) - thrust * sin_a
    drag = -m * (fx * cos_a + fz * sin_a) + thrust * cos_a
    # M_aero = Iyy Q̇ − z_T T
    aero_moment = iyy * qdot - geo.thrust_moment_arm * thrust
    qs = qbar * geo.reference_area
    return lift / qs, drag / qs, aero_moment / (qs * geo.mean_chord)


def reconstruct_estimate(estimate, vehicle: VehicleParameters | None = None,
                         specific_force_b=None, phi=None) -> AeroReconstruction:
    """:func:`reconstruct` at an :class:`onboard.estimator.Estimate`.

    By default the estimate's (smoothed, bias-corrected) specific force and its last accepted
    Φ are used; pass ``specific_force_b`` (e.g. the raw accelerometer sample) or ``phi`` to
    override them.
    """
    f = estimate.specific_force_b if specific_force_b is None else specific_force_b
    p = estimate.phi if phi is None else phi
    return reconstruct(estimate.alpha, estimate.h, estimate.V, estimate.qdot, f, p, vehicle)
