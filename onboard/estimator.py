"""Onboard state estimator: multi-rate sensor fusion with innovation gating (filterpy).

The flight computer receives :class:`hil.measurements.SensorFrame` objects (IMU every 4 ms
frame, air data and navigation at 50 Hz, actuator positions at 250 Hz; a stream that is not
due is ``None``, a missing channel is NaN) and needs, with covariances, the states of the
twin (§3.1 of Zhang et al. 2024: α, h, V, Q̇, the specific force) and of the MPSP controller
(h, V, α, θ, Q). Internal units: ft, slug, s, lbf, rad.

Filter choice: three decoupled **linear** Kalman filters on kinematic models with
filterpy's ``predict``/``update`` equations (Joseph-form update), predicted on every frame
with dt taken from the frame time stamps. :func:`gated_update` is the clear form (the gate,
then filterpy's ``update``); :func:`step` runs the same equations in compiled kernels (numba,
cached on disk; see "fast update" below: the gate's y, S and S⁻¹ serve the update), equal
to filterpy's numbers to rounding (tests/test_estimator.py compares them with filterpy's
``predict`` and ``update`` at rtol 1e-12). The flight-path filter's time update is
filterpy's own ``predict``:

* **pitch filter** x = [θ, Q, Q̇, b_q] (white-jerk triple integrator plus a random-walk gyro
  bias), measured by the gyro q (250 Hz: Q + b_q), the navigation pitch θ and the navigation
  pitch rate Q (50 Hz, the latter bias-free, which makes b_q observable);
* **specific-force filter** x = [f_x, f_y, f_z, ḟ_x, ḟ_y, ḟ_z] (white-jerk double integrator
  per body axis), measured by the accelerometer;
* **flight-path filter** x = [h, ḣ, v_N, b_fx, b_fz], driven by the NED acceleration that the
  (smoothed) specific force and θ give, a = R(θ)·(f − b_f) + g, an inertial-navigation style
  complementary filter, and measured by the navigation position (h = −z) and velocity
  (ḣ = −v_D, v_N) and by the air data (pressure altitude; airspeed from pitot/static/T).
  Then V = |(v_N, ḣ)|, γ = atan2(ḣ, v_N), α = θ − γ.

Why linear and not an EKF or UKF: with θ (from the pitch filter) and the measured specific
force taken as known inputs, every model and every measurement is linear in the states except
the air-data airspeed |v|, which is linearised about the prediction (exact at the prediction,
an EKF update for that one row; its curvature error is ~(σ_v/V)² ≈ 1e-9). An EKF or UKF on
the full nonlinear model of eq. (1) would need the aerodynamic coefficients, which are exactly
what the Table 1 fault changes and what the twin identifies: a filter that assumed them would
be wrong after the fault and would feed the twin its own prior. The kinematic filters need
only the accelerometer, which measures the true forces whatever the fault. A UKF would cost
about ten times as much per frame for no measurable gain on these (almost) linear models.

Decoupling (three small filters instead of one 15-state filter) keeps the cost small. The
class :class:`Estimator` runs :func:`step`'s logic for one frame in two compiled kernels on
an array-backed state (see "compiled frame" below; bit for bit :func:`step`'s numbers, the
rare branches handed to :func:`step` itself): about 31 µs median, 37 µs mean per 4 ms frame
on the loaded 2-core machine, against 73/88 µs for :func:`step` in the same run
(``python tools/bench_estimator.py --reference``; 180/235 µs earlier with numpy's products,
whose per-call overhead on these 4–6 element arrays dominated: ~70 calls a frame). What
remains is filterpy's predict (~8 µs), two kernel calls and the :class:`Estimate`. The one
coupling neglected in the
covariances is the θ error inside the flight-path input (g·σ_θ ≈ 6e-4 ft/s², 0.2 % of the
accelerometer noise); the output covariance treats the pitch and flight-path filters as
independent.

Fault handling (the plant's :class:`hil.sensors.SensorFault` types, seen from the outside):

* **NaN channels** are missing: an update uses the finite channels only; no NaN ever reaches
  a filter, and an :class:`Estimate` is always finite.
* **Chi-square gate**: every measurement group (gyro q; nav pitch; nav rate; nav position;
  nav velocity; pressure altitude; airspeed; accelerometer) is tested before its update on the
  normalised innovation squared ν = yᵀS⁻¹y, S = HPHᵀ + R, against the χ²(dof) quantile
  ``gate_probability`` (0.9999: one false rejection per 10⁴ healthy samples). A rejected group
  does not update; its stream's ``*_REJECTED`` bit is set until its next sample.
* **Probation**: after a rejection a group must pass the gate ``probation_samples`` times in a
  row before it is used again. Without it a sensor biased by about the gate width (a gyro off
  by 0.002 rad/s, 10 σ of its noise but only ~5 σ of the innovation between nav samples)
  slips in on a lucky sample, pulls the estimate, and the healthy sensors are then the ones
  refused. A biased
  sensor (WRONG) or garbage (GARBAGE) fails the gate on the first sample whose error exceeds
  about 4σ of the innovation; a smaller bias is absorbed by the bias states (gyro, accel) and
  flagged by ``GYRO_BIAS``/``ACCEL_BIAS`` when it passes ``*_bias_limit``.
* **Stuck detector**: a stream whose channel vector repeats bit-for-bit ``stuck_repeats``
  times in a row (once, by default: impossible with healthy noisy sensors) is flagged
  ``*_STUCK`` and its samples are rejected until it changes. (With ideal, noise-free sensors
  in steady flight a value can repeat legitimately: set ``stuck_repeats = 0`` to switch the
  detector off.)
* **Re-acquisition**: real forces can step (the Table 1 damage changes the lift by 40 % from
  one frame to the next), so ``accel_reacquire_samples`` consecutive rejected accelerometer
  samples that agree with each other (each within the gate of their mean) re-initialise the
  specific-force filter on their mean (``ACCEL_REACQUIRED``). Garbage never agrees with
  itself; a bias step is then caught by the flight-path filter's bias states. The pitch rate
  is continuous, but Q̇ can rise faster than the pitch filter's jerk model predicts (the
  elevator going to its limit at the start of a climb): the gyro then fails its gate, the
  prediction falls further behind, and the nav rate fails too, for good (a gate lock-out,
  measured on small-step seed 39 and on the `hidden_effects` scenario, where it lost the
  vehicle, and for 0.16 s at the start of the paper's flight, which resolved itself). So
  ``pitch_reacquire_nav_samples`` consecutive nav samples at which both rate sensors are
  refused while they agree with each other (gyro − b̂_q against the nav rate, within the
  consistency test's gate) re-initialise θ and Q on the nav pitch and rate
  (``PITCH_REACQUIRED``). A biased gyro disagrees with the nav rate and is left to
  the gate and the consistency test below.
* **Stale streams**: a stream with no finite sample for longer than its ``*_stale_s`` is
  flagged ``STREAM_STALE_*`` (its REJECTED/STUCK bits are cleared: there is nothing to judge);
  the filters coast on prediction (covariance growing) and take the stream back, through the
  gate widened by that growth, when it returns. Without a usable accelerometer the flight-path
  filter holds the last specific force and runs on ``acceleration_psd_coasting``, so that the
  navigation velocity (not the stale input) carries it and is not gated out.
* **Actuator positions** are not filtered (their noise is 0.02° and the twin wants them
  undelayed): a reading is rejected when it is stuck or moved faster than the servo can move
  (``elevator_rate_limit``, ``phi_rate_limit``) since the last accepted one; the last accepted
  value is held.

The estimator takes no command: it uses the measured actuator positions instead, which is
what the aerodynamics actually sees. It is a pure function :func:`step` of
(:class:`EstimatorState`, frame, :class:`EstimatorConfig`) with a class wrapper
:class:`Estimator`, after filterpy's habit (the wrapper computes the same numbers in the
compiled frame path; its ``state`` is a snapshot of its arrays); :func:`raw_alpha` and
friends give what the raw sensors say without filtering, for comparison.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field
from enum import IntEnum, IntFlag
from typing import NamedTuple

import numpy as np
from filterpy.kalman import predict as kf_predict
from filterpy.kalman import update as kf_update
from numba import njit
from scipy.stats import chi2

from hil import atmosphere
from hil.measurements import AirDataSample, NavSample, SensorFrame
from hil.parameters import GAMMA_AIR, GAS_CONSTANT_AIR, AtmosphereParameters
from hil.state import N_STATES, S

__all__ = [
    "E",
    "Estimate",
    "EstimateFlag",
    "Estimator",
    "EstimatorConfig",
    "EstimatorState",
    "GatedUpdate",
    "StreamStatus",
    "UpdateStatus",
    "airspeed_from_air_data",
    "flight_path_model",
    "gated_update",
    "initial_state",
    "ned_acceleration",
    "pitch_model",
    "raw_altitude",
    "raw_alpha",
    "raw_gamma",
    "raw_qdot",
    "raw_speed",
    "specific_force_model",
    "step",
]


# --------------------------------------------------------------------------- flags, indices


class EstimateFlag(IntFlag):
    """Bits of :attr:`Estimate.flags`. A stream's bits describe its most recent sample.

    * ``*_REJECTED``: the last sample of the stream (or one of its measurement groups: nav
      pitch, rate, position, velocity; pressure altitude, airspeed) failed the χ² gate, was
      stuck, or (actuators) moved faster than the servo can; it was not used.
    * ``*_STUCK``: the stream repeated the same values ``stuck_repeats`` times (implies
      REJECTED).
    * ``STREAM_STALE_*``: no finite sample for longer than the stream's timeout; the filters
      coast. REJECTED and STUCK of a stale stream are cleared.
    * ``ACCEL_REACQUIRED``: on this frame the specific-force filter was re-initialised on a
      consistent step of the accelerometer (a real force step, e.g. the Table 1 damage).
    * ``GYRO_BIAS``, ``ACCEL_BIAS``: the estimated bias exceeds its configured limit (a
      slowly biased sensor; it is being estimated and removed).
    * ``INITIALISING``: the filters have not yet converged from their prior (σ_θ, σ_h, σ_v or
      σ_f has never been below :attr:`EstimatorConfig.initialised_sigma`); the values are not
      to be trusted. Latched: once converged it is not set again.
    * ``OUT_OF_ORDER``: the frame was older than the last one and was ignored.
    * ``PITCH_REACQUIRED``: on this frame the pitch filter was re-initialised on the
      navigation pitch and rate: the nav rate agreed with the gyro while the filter's gates
      refused both (a gate lock-out).
    """

    GYRO_REJECTED = 1 << 0
    ACCEL_REJECTED = 1 << 1
    NAV_REJECTED = 1 << 2
    AIR_DATA_REJECTED = 1 << 3
    ACTUATOR_REJECTED = 1 << 4
    GYRO_STUCK = 1 << 5
    ACCEL_STUCK = 1 << 6
    NAV_STUCK = 1 << 7
    AIR_DATA_STUCK = 1 << 8
    ACTUATOR_STUCK = 1 << 9
    STREAM_STALE_GYRO = 1 << 10
    STREAM_STALE_ACCEL = 1 << 11
    STREAM_STALE_NAV = 1 << 12
    STREAM_STALE_AIR_DATA = 1 << 13
    STREAM_STALE_ACTUATOR = 1 << 14
    ACCEL_REACQUIRED = 1 << 15
    GYRO_BIAS = 1 << 16
    ACCEL_BIAS = 1 << 17
    INITIALISING = 1 << 18
    OUT_OF_ORDER = 1 << 19
    PITCH_REACQUIRED = 1 << 20

    NONE = 0


class E(IntEnum):
    """Index map of :attr:`Estimate.covariance` and :attr:`Estimate.sigma`."""

    H = 0  # altitude, ft
    V = 1  # speed, ft/s
    ALPHA = 2  # angle of attack, rad
    THETA = 3  # pitch, rad
    Q = 4  # pitch rate, rad/s
    QDOT = 5  # pitch acceleration, rad/s²
    GAMMA = 6  # flight-path angle, rad


N_ESTIMATES = len(E)


class _Stream(IntEnum):
    GYRO = 0
    ACCEL = 1
    NAV = 2
    AIR = 3
    ACTUATOR = 4


class _Group(IntEnum):
    """Measurement groups, each gated (and on probation) on its own."""

    GYRO = 0
    NAV_PITCH = 1
    NAV_RATE = 2
    NAV_POSITION = 3
    NAV_VELOCITY = 4
    PRESSURE_ALTITUDE = 5
    AIRSPEED = 6
    ACCEL = 7


#: The stream and group indices as plain ints for the per-frame path (:func:`step`): an
#: IntEnum member costs ~0.1 µs a lookup and again as a list index, some 25 times a frame.
_GYRO_STREAM, _ACCEL_STREAM, _NAV_STREAM, _AIR_STREAM, _ACTUATOR_STREAM = map(int, _Stream)
(_GYRO_GROUP, _NAV_PITCH_GROUP, _NAV_RATE_GROUP, _NAV_POSITION_GROUP, _NAV_VELOCITY_GROUP,
 _PRESSURE_ALTITUDE_GROUP, _AIRSPEED_GROUP, _ACCEL_GROUP) = map(int, _Group)

_REJECTED = (EstimateFlag.GYRO_REJECTED, EstimateFlag.ACCEL_REJECTED, EstimateFlag.NAV_REJECTED,
             EstimateFlag.AIR_DATA_REJECTED, EstimateFlag.ACTUATOR_REJECTED)
_STUCK = (EstimateFlag.GYRO_STUCK, EstimateFlag.ACCEL_STUCK, EstimateFlag.NAV_STUCK,
          EstimateFlag.AIR_DATA_STUCK, EstimateFlag.ACTUATOR_STUCK)
_STALE = (EstimateFlag.STREAM_STALE_GYRO, EstimateFlag.STREAM_STALE_ACCEL,
          EstimateFlag.STREAM_STALE_NAV, EstimateFlag.STREAM_STALE_AIR_DATA,
          EstimateFlag.STREAM_STALE_ACTUATOR)


# --------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class EstimatorConfig:
    """Tuning of the estimator. Internal units; σ are 1σ per sample, PSD are one-sided
    spectral densities of continuous white noise.

    Measurement noise: the sensor data-sheet figures the flight computer is configured with
    (they match the plant's ASSUMED sensor suite; :mod:`hil.sensors` is plant truth and is
    not imported). Process noise: chosen on the paper scenario (+1000 ft, +100 ft/s, Table 1
    damage at 10 s, flown by ``hfv.responder``) so that the estimates follow the manoeuvre
    and the fault step without visible lag; tests/test_estimator.py measures the result.
    """

    # -- pitch filter [θ, Q, Q̇, b_q]
    #: PSD of the white jerk d(Q̇)/dt, rad²/s⁵. Larger: Q̇ follows elevator moves faster but
    #: is noisier (0.05: Q̇ error 0.011 rad/s² RMS; 0.003: 0.0045 but 15 ms of lag at 2 Hz).
    #: At 0.01 the Q̇ estimate is flat to 2 Hz with 8° of phase (11 ms), takes the 0.025 rad/s²
    #: step of the Table 1 damage within 20 ms, and its error RMS is ~10× below the
    #: differenced gyro's. Q̇ content above ~4 Hz (elevator chatter) is below the gyro noise and
    #: is not recovered: a twin regressing on it should low-pass its regressors alike.
    pitch_jerk_psd: float = 0.01
    #: PSD of the gyro bias random walk, rad²/s³ (a drift of 1e-4 rad/s in 10 s). b_q then
    #: averages gyro − nav rate over ~1 s (σ ≈ 1e-5 rad/s), so θ drifts little when the nav
    #: is lost. Bias *steps* are for the gate and the consistency test below: over gyro WRONG
    #: faults of 2e-4 … 5e-3 rad/s (4 noise seeds) the α error stays below 1.5e-4 rad (worst
    #: near 1e-3 rad/s; 4.4e-5 from 2e-3 rad/s up, refused from the first sample). A larger
    #: PSD (1e-7) absorbs steps faster (α < 9e-5 there) but makes b_q wander by ~1e-4 rad/s,
    #: which tilts θ by 2e-4 rad in 0.8 s of stuck navigation and costs 14 % of α RMS in
    #: clean flight.
    gyro_bias_psd: float = 1.0e-9
    gyro_noise: float = 2.0e-4  # rad/s per 250 Hz sample
    nav_pitch_noise: float = 1.0e-4  # rad
    nav_rate_noise: float = 2.0e-4  # rad/s
    # -- specific-force filter [f, ḟ] per body axis
    #: PSD of the white jerk of the specific force, (ft/s²)²/s³: bandwidth
    #: ω ≈ (q/(σ²·dt))^¼ ≈ 47 rad/s (7 Hz); halves the accelerometer noise on f_x. f_z has
    #: real fast content (elevator chatter through C_L^δe) and is smoothed less.
    specific_force_jerk_psd: float = 2000.0
    accel_noise: float = 0.32  # ft/s² per 250 Hz sample (0.01 g)
    # -- flight-path filter [h, ḣ, v_N, b_fx, b_fz]
    #: PSD of the acceleration error driving ḣ and v_N, (ft/s²)²/s: the smoothed
    #: accelerometer's noise (~0.1 ft/s² at 250 Hz) with a margin for the θ error.
    acceleration_psd: float = 1.0e-4
    #: PSD of the accelerometer bias random walk, (ft/s²)²/s: a 1 ft/s² bias step (WRONG
    #: fault) is flagged (0.3 ft/s² learnt) within about 0.7 s; smaller values learn slower,
    #: larger ones cost γ accuracy.
    accel_bias_psd: float = 1.0e-2
    #: PSD of the acceleration error while the accelerometer is not used (missing, stuck,
    #: rejected): the specific force is held, and the manoeuvre changes it by up to
    #: ~15 ft/s² per second; 1 (ft/s²)²/s lets the navigation velocity carry the filter.
    acceleration_psd_coasting: float = 1.0
    nav_position_noise: float = 3.0  # ft
    nav_velocity_noise: float = 0.3  # ft/s
    #: Pressure altitude σ, ft: hs · σ_p/p = 21 358.8 ft × 5e-4.
    pressure_altitude_noise: float = 11.0
    #: Airspeed σ relative to V: ½σ_T/T (0.9 °R of 400 °R) and ½σ_qc/qc, ≈ 1.2e-3 (9 ft/s).
    airspeed_noise_rel: float = 1.2e-3
    # -- gating and fault detection
    #: Probability that a healthy measurement passes the χ² gate.
    gate_probability: float = 0.9999
    #: After a rejection, a measurement group needs this many consecutive gate passes before
    #: it is used again (so that a biased sensor whose error is near the gate cannot slip in
    #: once, pull the estimate and lock the healthy sensors out).
    probation_samples: int = 5
    #: Gyro/nav-rate consistency test: the mean of the last n residuals gyro q − b̂_q − nav q
    #: (at the 50 Hz nav samples, 0.2 s for n = 10) beyond its gate refuses the gyro. It
    #: catches the bias steps the per-sample gate misses: a gyro off by 0.001 rad/s (5σ of
    #: its noise, ~3σ of the innovation) passes the gate on most samples and, without this
    #: test, drags α by up to 7.6e-4 rad (1.5e-4 with it); a bias below ~5e-4 rad/s is left
    #: to the gate and the b_q state. After the fault clears, the window takes ~0.15 s to
    #: flush before the gyro is used again.
    rate_consistency_samples: int = 10
    #: Probability that a healthy gyro passes the consistency test (tested at every nav
    #: sample on overlapping windows, so stricter than the per-sample gate: 4.9σ).
    rate_consistency_probability: float = 0.999999
    #: Residuals larger than this (rad/s, 50σ) are garbage on one side or the other and are
    #: left out of the consistency test (the χ² gates refuse such samples anyway). The nav
    #: rate is the reference: in this sensor suite it is bias-free.
    rate_consistency_limit: float = 0.014
    #: Exact repeats of a stream's values that flag it stuck (0 switches the detector off).
    #: With noise on (and float32 on the wire) a healthy sensor never repeats a value, so the
    #: first repeat suffices: a STUCK fault is caught on its first sample, before a stale value
    #: (20 ms old for the navigation) can pull a bias estimate.
    stuck_repeats: int = 1
    #: Consecutive mutually consistent rejected accelerometer samples that re-initialise the
    #: specific-force filter (a real force step). 3 samples = 12 ms.
    accel_reacquire_samples: int = 3
    #: Consecutive navigation samples (50 Hz) at which the pitch filter refused both rate
    #: sensors (the nav rate, and the latest gyro sample by its gate) while gyro − b̂_q and
    #: the nav rate agreed (within the consistency test's gate, 4.9σ): they re-initialise
    #: the pitch filter on the nav pitch and rate. A lock-out: the prediction fell behind a
    #: fast pitch manoeuvre, and every rate measurement then failed its gate. Measured on
    #: small-step seed 39 (nominal-mpsp): Q̇ reached 0.15 rad/s² within 0.1 s of the start,
    #: the filter lost the pitch motion for good, and the vehicle tumbled; on the shipped
    #: `hidden_effects` scenario (`hfv sim`, dt-mpsp) the same lock-out from 0.2 s lost the
    #: vehicle (α error 375° RMS). A biased gyro disagrees with the nav rate, garbage with
    #: itself: neither re-initialises. 2 samples = 20 ms: waiting longer was measured to be
    #: too late (10 samples: hidden_effects re-acquired at 0.34 s, already departing, and
    #: tumbled). The paper's flight (seed 1) has a lock-out at 0.16 s that used to resolve
    #: itself by 0.32 s with an α error of 0.07°; it is now re-acquired at 0.18 s (0.005°).
    #: 0 switches the rule off.
    pitch_reacquire_nav_samples: int = 2
    gyro_bias_limit: float = 5.0e-4  # rad/s: GYRO_BIAS above this estimated bias
    accel_bias_limit: float = 0.3  # ft/s²: ACCEL_BIAS above this estimated bias
    elevator_rate_limit: float = math.radians(150.0)  # rad/s, plausibility (servo: 100 °/s)
    phi_rate_limit: float = 15.0  # 1/s, plausibility (Φ lag 0.1 s over a 1.2 range)
    elevator_noise: float = math.radians(0.02)  # rad
    phi_noise: float = 1.0e-3
    # -- stale timeouts, s (several sample periods: a SLOW gyro at 50 Hz is not stale)
    imu_stale_s: float = 0.05
    nav_stale_s: float = 0.1
    air_data_stale_s: float = 0.1
    actuator_stale_s: float = 0.05
    # -- priors (x = 0 with these σ until the first measurements arrive)
    prior_theta: float = 0.5  # rad
    prior_q: float = 0.5  # rad/s
    prior_qdot: float = 0.5  # rad/s²
    prior_gyro_bias: float = 1.0e-4  # rad/s (data sheet: 5e-6 turn-on)
    prior_altitude: float = 1.0e5  # ft
    prior_velocity: float = 1.0e4  # ft/s
    prior_accel_bias: float = 0.03  # ft/s² (data sheet: 3e-3 turn-on)
    prior_specific_force: float = 100.0  # ft/s²
    prior_specific_force_rate: float = 100.0  # ft/s³
    #: INITIALISING until σ_θ (rad), σ_h (ft), σ_v (ft/s) and σ_f (ft/s²) are below these.
    initialised_sigma: tuple[float, float, float, float] = (1.0e-2, 1.0e3, 1.0e2, 10.0)
    #: Published atmosphere (gravity, isothermal temperature for air data) [P07].
    atmosphere: AtmosphereParameters = field(default_factory=AtmosphereParameters)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) and not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"EstimatorConfig.{f.name} must be finite and >= 0, "
                                 f"got {value!r}")
        for name in ("gate_probability", "rate_consistency_probability"):
            if not 0.0 < getattr(self, name) < 1.0:
                raise ValueError(f"EstimatorConfig.{name} must be in (0, 1), "
                                 f"got {getattr(self, name)}")
        if self.stuck_repeats < 0 or self.accel_reacquire_samples < 1 \
                or self.probation_samples < 1 or self.rate_consistency_samples < 3:
            raise ValueError("EstimatorConfig: stuck_repeats >= 0, accel_reacquire_samples >= 1,"
                             " probation_samples >= 1 and rate_consistency_samples >= 3 are"
                             " required")

    @property
    def gravity(self) -> float:
        """g, ft/s² (published model)."""
        return self.atmosphere.gravity

    def gate(self, dof: int) -> float:
        """χ² threshold for a measurement of ``dof`` components."""
        return _chi2_threshold(self.gate_probability, dof)


@functools.lru_cache(maxsize=64)
def _chi2_threshold(probability: float, dof: int) -> float:
    return float(chi2.ppf(probability, dof))


# --------------------------------------------------------------------------- models


def pitch_model(dt: float, config: EstimatorConfig) -> tuple[np.ndarray, np.ndarray]:
    """(F, Q) of the pitch filter x = [θ, Q, Q̇, b_q] over ``dt`` s.

    θ̇ = Q, Q̇̇ = w (white jerk, PSD q_j), ḃ_q = w_b (PSD q_b). Exact discretisation:
    F = [[1, dt, dt²/2, 0], [0, 1, dt, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
    Q = q_j·[[dt⁵/20, dt⁴/8, dt³/6], [dt⁴/8, dt³/3, dt²/2], [dt³/6, dt²/2, dt]] ⊕ q_b·dt.
    """
    F = np.eye(4)
    F[0, 1], F[0, 2], F[1, 2] = dt, 0.5 * dt * dt, dt
    Q = np.zeros((4, 4))
    Q[:3, :3] = config.pitch_jerk_psd * _white_jerk(dt)
    Q[3, 3] = config.gyro_bias_psd * dt
    return F, Q


@functools.lru_cache(maxsize=16)
def _constant_models(dt: float, config: EstimatorConfig):
    """(pitch F, Q, specific-force F, Q) for one dt, cached (read-only arrays): the frame
    period is almost always the same."""
    models = (*pitch_model(dt, config), *specific_force_model(dt, config))
    for m in models:
        m.setflags(write=False)
    return models


def _white_jerk(dt: float) -> np.ndarray:
    """Covariance of [p, ṗ, p̈] after dt of unit-PSD white jerk (continuous white noise)."""
    d2, d3 = dt * dt, dt * dt * dt
    return np.array([[d3 * d2 / 20.0, d2 * d2 / 8.0, d3 / 6.0],
                     [d2 * d2 / 8.0, d3 / 3.0, d2 / 2.0],
                     [d3 / 6.0, d2 / 2.0, dt]])


def _white_acceleration(dt: float) -> np.ndarray:
    """Covariance of [p, ṗ] after dt of unit-PSD white acceleration."""
    return np.array([[dt**3 / 3.0, dt * dt / 2.0], [dt * dt / 2.0, dt]])


def specific_force_model(dt: float, config: EstimatorConfig) -> tuple[np.ndarray, np.ndarray]:
    """(F, Q) of the specific-force filter x = [f_x, f_y, f_z, ḟ_x, ḟ_y, ḟ_z] over ``dt``.

    Per axis f̈ = w (white jerk of PSD q_f): F = [[1, dt], [0, 1]],
    Q = q_f·[[dt³/3, dt²/2], [dt²/2, dt]], the three axes independent.
    """
    F = np.kron(np.array([[1.0, dt], [0.0, 1.0]]), np.eye(3))
    Q = np.kron(config.specific_force_jerk_psd * _white_acceleration(dt), np.eye(3))
    return F, Q


def ned_acceleration(specific_force_b, theta: float, gravity: float) -> np.ndarray:
    """(ḧ, v̇_N), ft/s², from the body specific force (f_x, ·, f_z) and the pitch θ.

    Flat earth, longitudinal: a_N = f_x cosθ + f_z sinθ, a_D = −f_x sinθ + f_z cosθ + g,
    ḧ = −a_D.
    """
    fx, fz = specific_force_b[0], specific_force_b[2]
    s, c = math.sin(theta), math.cos(theta)
    return np.array([fx * s - fz * c - gravity, fx * c + fz * s])


def _ned_acceleration(specific_force_b: np.ndarray, theta: float,
                      gravity: float) -> tuple[float, float]:
    """:func:`ned_acceleration` as two floats (the same operations)."""
    f = specific_force_b.tolist()  # (one list, not a slice and a list)
    fx, fz = f[0], f[2]
    s, c = math.sin(theta), math.cos(theta)
    return fx * s - fz * c - gravity, fx * c + fz * s


def flight_path_model(dt: float, theta: float, config: EstimatorConfig,
                      acceleration_psd: float | None = None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(F, B, Q) of the flight-path filter x = [h, ḣ, v_N, b_fx, b_fz] over ``dt``.

    Input u = (ḧ_m, v̇_N,m) = :func:`ned_acceleration` of the measured (biased) specific force.
    The accelerometer bias b_f (body x, z) enters as
    ḧ = ḧ_m − b_fx sinθ + b_fz cosθ,  v̇_N = v̇_N,m − b_fx cosθ − b_fz sinθ,
    so h' = h + ḣ dt + ½dt² ḧ, ḣ' = ḣ + dt ḧ, v_N' = v_N + dt v̇_N, b' = b.
    Q: white acceleration error (PSD q_a, ``acceleration_psd`` or the config's) on [h, ḣ]
    and on v_N; random-walk bias (PSD q_b).
    """
    q_a = config.acceleration_psd if acceleration_psd is None else acceleration_psd
    s, c = math.sin(theta), math.cos(theta)
    half = 0.5 * dt * dt
    F = np.eye(5)
    F[0, 1] = dt
    # ∂ḧ/∂b = (−sinθ, cosθ), ∂v̇_N/∂b = (−cosθ, −sinθ)
    F[0, 3], F[0, 4] = -half * s, half * c
    F[1, 3], F[1, 4] = -dt * s, dt * c
    F[2, 3], F[2, 4] = -dt * c, -dt * s
    B = np.zeros((5, 2))
    B[0, 0], B[1, 0], B[2, 1] = half, dt, dt
    Q = np.zeros((5, 5))
    Q[:2, :2] = q_a * _white_acceleration(dt)
    Q[2, 2] = q_a * dt
    Q[3, 3] = Q[4, 4] = config.accel_bias_psd * dt
    return F, B, Q


# Measurement rows (constant).
_H_GYRO = np.array([[0.0, 1.0, 0.0, 1.0]])  # gyro q = Q + b_q
_H_NAV_PITCH = np.array([[1.0, 0.0, 0.0, 0.0]])
_H_NAV_RATE = np.array([[0.0, 1.0, 0.0, 0.0]])
_H_ALTITUDE = np.array([[1.0, 0.0, 0.0, 0.0, 0.0]])  # nav −z and pressure altitude
_H_VELOCITY = np.array([[0.0, 1.0, 0.0, 0.0, 0.0],  # ḣ = −v_D
                        [0.0, 0.0, 1.0, 0.0, 0.0]])  # v_N
_H_ACCEL = np.hstack([np.eye(3), np.zeros((3, 3))])
_I2, _I3 = np.eye(2), np.eye(3)


class _Constants:
    """What :func:`step` derives from one configuration, computed once per configuration
    (noise covariances, models, the lock-out limit, stale timeouts): the hot path then
    neither hashes the configuration (an ``lru_cache`` key of ~50 fields) nor rebuilds
    constant arrays."""

    def __init__(self, c: EstimatorConfig):
        self.config = c
        #: |gyro − b̂_q − nav q| agreement limit of the pitch lock-out test
        self.agree_limit = math.sqrt(_chi2_threshold(c.rate_consistency_probability, 1)
                                     * (c.gyro_noise**2 + c.nav_rate_noise**2))
        # R as (m, m) arrays, the fast update's input
        self.gyro_R = np.array([[c.gyro_noise**2]])
        self.nav_pitch_R = np.array([[c.nav_pitch_noise**2]])
        self.nav_rate_R = np.array([[c.nav_rate_noise**2]])
        self.nav_position_R = np.array([[c.nav_position_noise**2]])
        self.pressure_altitude_R = np.array([[c.pressure_altitude_noise**2]])
        self.accel_R = _I3 * c.accel_noise**2
        self.velocity_R = _I2 * c.nav_velocity_noise**2
        #: actuator plausibility noise allowance √χ²₁(p)·√2·σ (elevator, Φ)
        gate_sigma = math.sqrt(c.gate(1))
        self.actuator_noise_gates = (gate_sigma * math.sqrt(2.0) * c.elevator_noise,
                                     gate_sigma * math.sqrt(2.0) * c.phi_noise)
        #: the χ² gates by number of finite channels (the fast update's input)
        self.thresholds = _thresholds(c.gate_probability)
        #: stale timeouts per stream (_Stream order), µs
        self.stale_us = tuple(s * 1e6 for s in (c.imu_stale_s, c.imu_stale_s, c.nav_stale_s,
                                                c.air_data_stale_s, c.actuator_stale_s))
        for m in (self.gyro_R, self.nav_pitch_R, self.nav_rate_R, self.nav_position_R,
                  self.pressure_altitude_R, self.accel_R, self.velocity_R):
            m.setflags(write=False)
        self._models: dict[float, tuple] = {}
        self._path: dict[tuple[float, float], tuple] = {}

    def models(self, dt: float):
        """(pitch F, Q, specific-force F, Q) of :func:`_constant_models` for ``dt``."""
        m = self._models.get(dt)
        if m is None:
            if len(self._models) >= 16:  # bounded, as the lru_cache (jittered time stamps)
                self._models.clear()
            m = self._models[dt] = _constant_models(dt, self.config)
        return m

    def flight_path_model(self, dt: float, theta: float, psd: float):
        """:func:`flight_path_model` (the same numbers): B, Q and the θ-free entries of F
        cached per (dt, PSD), the θ entries set on a copy."""
        key = (dt, psd)
        cached = self._path.get(key)
        if cached is None:
            if len(self._path) >= 16:
                self._path.clear()
            F, B, Q = flight_path_model(dt, 0.0, self.config, psd)
            for m in (F, B, Q):
                m.setflags(write=False)
            cached = self._path[key] = (F, B, Q, 0.5 * dt * dt)
        F0, B, Q, half = cached
        s, c = math.sin(theta), math.cos(theta)
        F = F0.copy()
        F[0, 3], F[0, 4] = -half * s, half * c
        F[1, 3], F[1, 4] = -dt * s, dt * c
        F[2, 3], F[2, 4] = -dt * c, -dt * s
        return F, B, Q


_CONSTANTS: dict[int, _Constants] = {}


@functools.lru_cache(maxsize=1)
def _default_config() -> EstimatorConfig:
    return EstimatorConfig()


def _constants(c: EstimatorConfig) -> _Constants:
    """The :class:`_Constants` of ``c`` (by identity; a few configurations per process)."""
    k = _CONSTANTS.get(id(c))
    if k is None or k.config is not c:
        if len(_CONSTANTS) > 64:
            _CONSTANTS.clear()
        k = _CONSTANTS[id(c)] = _Constants(c)
    return k


# --------------------------------------------------------------------------- gated update


class UpdateStatus(IntEnum):
    MISSING = 0  # no finite channel: nothing done
    ACCEPTED = 1
    REJECTED = 2  # failed the χ² gate
    PROBATION = 3  # passed the gate but not applied (``probation=True``)


_REFUSED = (UpdateStatus.REJECTED, UpdateStatus.PROBATION)  # not applied
_MISSING, _ACCEPTED, _REJECTED_STATUS = (UpdateStatus.MISSING, UpdateStatus.ACCEPTED,
                                         UpdateStatus.REJECTED)  # (module lookups: step)


class GatedUpdate(NamedTuple):
    x: np.ndarray
    P: np.ndarray
    nis: float  # normalised innovation squared yᵀS⁻¹y (nan when missing)
    status: UpdateStatus


def gated_update(x, P, z, H, R, probability: float = 0.9999,
                 probation: bool = False) -> GatedUpdate:
    """Kalman update of (x, P) by z = Hx + v, v ~ N(0, R), if it passes the χ² gate.

    Non-finite channels of z are dropped (with their rows of H and R). With y = z − Hx and
    S = HPHᵀ + R, the update (filterpy, Joseph form) is made when ν = yᵀS⁻¹y ≤ χ²_dof(p);
    otherwise (x, P) are returned unchanged. P is symmetrised. With ``probation`` a passing
    measurement is only tested, not applied (status PROBATION).
    """
    z = np.atleast_1d(np.asarray(z, dtype=float))
    H = np.atleast_2d(H)
    R = np.atleast_2d(R)
    finite = np.isfinite(z)
    if not finite.any():
        return GatedUpdate(x, P, math.nan, UpdateStatus.MISSING)
    if not finite.all():
        z, H, R = z[finite], H[finite], R[np.ix_(finite, finite)]
    # y = z − Hx,  S = H P Hᵀ + R,  ν = yᵀ S⁻¹ y
    y = z - H @ x
    Smat = H @ P @ H.T + R
    nis = float(y[0] * y[0] / Smat[0, 0]) if z.size == 1 else float(y @ np.linalg.solve(Smat, y))
    if not nis <= _chi2_threshold(probability, int(z.size)):
        return GatedUpdate(x, P, nis, UpdateStatus.REJECTED)
    if probation:
        return GatedUpdate(x, P, nis, UpdateStatus.PROBATION)
    x, P = kf_update(x, P, z, R, H)
    return GatedUpdate(x, 0.5 * (P + P.T), nis, UpdateStatus.ACCEPTED)


# --------------------------------------------------------------------------- fast update
#
# The hot path of :func:`step`. :func:`gated_update` computes y and S for the gate, then
# filterpy's ``update`` computes them again and inverts S; here the same equations are one
# compiled kernel (numba, cached on disk) that computes each quantity once:
#
#   y = z − Hx,  S = HPHᵀ + R,  ν = yᵀS⁻¹y  (gate: ν ≤ χ²_dof(p)),
#   K = PHᵀS⁻¹,  x' = x + Ky,  P' = (I − KH)P(I − KH)ᵀ + KRKᵀ  (Joseph form),  ½(P' + P'ᵀ),
#
# with the non-finite channels of z dropped (their rows of H, rows and columns of R), as
# :func:`gated_update` does. The loops sum in their own order where numpy/BLAS uses fused
# multiply-adds, so the numbers agree with filterpy's to rounding, not bit for bit
# (tests/test_estimator.py: rtol 1e-12 of the sums' term sizes against :func:`gated_update`
# on random and recorded inputs, every status). S⁻¹ is Gauss-Jordan with partial pivoting
# (S is at most 3×3 here). The ~70 small numpy calls a frame this replaces (the update, the
# pitch and specific-force predict, the symmetrisation, the output covariance) were most of
# the estimator's 180 µs a frame; a kernel call costs ~2 µs of dispatch (7–11 arguments),
# hence the fused forms (predict + update, two updates in a row) on the per-frame path.

#: status codes of the kernels (:class:`UpdateStatus` values)
_STATUS = (UpdateStatus.MISSING, UpdateStatus.ACCEPTED, UpdateStatus.REJECTED,
           UpdateStatus.PROBATION)


@njit(cache=True)
def _gated_update_kernel(x, P, z, H, R, thresholds, probation):  # pragma: no cover (compiled)
    """(status, ν, x', P') of the gated Joseph update above; x', P' are x, P unless accepted.
    ``thresholds[m]`` is the gate for m finite channels."""
    n, m = x.shape[0], z.shape[0]
    rows = np.empty(m, np.int64)
    mf = 0
    for a in range(m):
        if np.isfinite(z[a]):
            rows[mf] = a
            mf += 1
    if mf == 0:
        return 0, np.nan, x, P
    if mf >= thresholds.shape[0]:
        raise ValueError("more measurement channels than gate thresholds")
    # y = z − Hx,  PHᵀ (n×m),  S = H(PHᵀ) + R
    y = np.empty(mf)
    PHt = np.zeros((n, mf))
    for a in range(mf):
        ra = rows[a]
        hx = 0.0
        for j in range(n):
            hx += H[ra, j] * x[j]
        y[a] = z[ra] - hx
        for i in range(n):
            s = 0.0
            for j in range(n):
                s += P[i, j] * H[ra, j]
            PHt[i, a] = s
    S = np.empty((mf, mf))
    for a in range(mf):
        for b in range(mf):
            s = R[rows[a], rows[b]]
            for i in range(n):
                s += H[rows[a], i] * PHt[i, b]
            S[a, b] = s
    # S⁻¹ (Gauss-Jordan, partial pivoting)
    A = S.copy()
    Si = np.eye(mf)
    for col in range(mf):
        pivot = col
        for r in range(col + 1, mf):
            if abs(A[r, col]) > abs(A[pivot, col]):
                pivot = r
        if pivot != col:
            for j in range(mf):
                A[col, j], A[pivot, j] = A[pivot, j], A[col, j]
                Si[col, j], Si[pivot, j] = Si[pivot, j], Si[col, j]
        inv = 1.0 / A[col, col]
        for j in range(mf):
            A[col, j] *= inv
            Si[col, j] *= inv
        for r in range(mf):
            if r != col:
                f = A[r, col]
                if f != 0.0:
                    for j in range(mf):
                        A[r, j] -= f * A[col, j]
                        Si[r, j] -= f * Si[col, j]
    # ν = yᵀ S⁻¹ y
    nis = 0.0
    for a in range(mf):
        s = 0.0
        for b in range(mf):
            s += Si[a, b] * y[b]
        nis += y[a] * s
    if not nis <= thresholds[mf]:
        return 2, nis, x, P
    if probation:
        return 3, nis, x, P
    # K = PHᵀ S⁻¹,  x' = x + K y
    K = np.empty((n, mf))
    xn = np.empty(n)
    for i in range(n):
        for b in range(mf):
            s = 0.0
            for a in range(mf):
                s += PHt[i, a] * Si[a, b]
            K[i, b] = s
        s = x[i]
        for b in range(mf):
            s += K[i, b] * y[b]
        xn[i] = s
    # I − KH
    IKH = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            s = 1.0 if i == j else 0.0
            for a in range(mf):
                s -= K[i, a] * H[rows[a], j]
            IKH[i, j] = s
    # (I − KH) P
    T = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            s = 0.0
            for l in range(n):
                s += IKH[i, l] * P[l, j]
            T[i, j] = s
    # KR (n×m)
    KR = np.empty((n, mf))
    for i in range(n):
        for b in range(mf):
            s = 0.0
            for a in range(mf):
                s += K[i, a] * R[rows[a], rows[b]]
            KR[i, b] = s
    # P' = T (I − KH)ᵀ + (KR) Kᵀ, symmetrised
    Pn = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            s = 0.0
            for l in range(n):
                s += T[i, l] * IKH[j, l]
            for a in range(mf):
                s += KR[i, a] * K[j, a]
            Pn[i, j] = s
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (Pn[i, j] + Pn[j, i])
            Pn[i, j] = v
            Pn[j, i] = v
    return 1, nis, xn, Pn


@functools.lru_cache(maxsize=16)
def _thresholds(probability: float) -> np.ndarray:
    """[nan, χ²₁(p), …, χ²₆(p)]: the gate by number of finite channels (kernel input)."""
    t = np.array([math.nan] + [_chi2_threshold(probability, m) for m in range(1, 7)])
    t.setflags(write=False)
    return t


def _vector(z) -> np.ndarray:
    """A measurement (a float or a sequence of channels) as the kernel's 1-D float array."""
    if isinstance(z, float):
        return np.array((z,))
    if type(z) is np.ndarray and z.ndim == 1 and z.dtype == np.float64:
        return z
    return np.atleast_1d(np.asarray(z, dtype=float)).ravel()


def _fast_gated_update(x, P, z, H, R, probability: float = 0.9999,
                       probation: bool = False) -> GatedUpdate:
    """:func:`gated_update` (same arguments, same equations) in the compiled kernel: z a
    float or a vector of at most 6 channels, H (m, n), R a float (m = 1) or (m, m)."""
    z = _vector(z)
    if not isinstance(R, np.ndarray) or R.ndim != 2:
        R = np.atleast_2d(np.asarray(R, dtype=float))
    if H.ndim != 2:
        H = np.atleast_2d(H)
    status, nis, xn, Pn = _gated_update_kernel(x, P, z, H, R, _thresholds(probability),
                                               probation)
    if status == 1:
        return GatedUpdate(xn, Pn, nis, UpdateStatus.ACCEPTED)
    return GatedUpdate(x, P, nis, _STATUS[status])


def _fast_predict(x, P, F, Q, u=None, B=None):
    """filterpy's ``predict`` (x' = Fx + Bu, P' = FPFᵀ + Q), then ½(P' + P'ᵀ). filterpy does
    the time update itself (issue 11 keeps the cleaning in filterpy; it costs 2-3 µs a call);
    the measurement update is the compiled form of :func:`gated_update`."""
    if u is None:
        x, P = kf_predict(x, P, F, Q)
    else:
        x, P = kf_predict(x, P, F, Q, u=u, B=B)
    return x, _symmetrised(P)


@njit(cache=True)
def _compiled_predict(x, P, F, Q):  # pragma: no cover (compiled)
    """filterpy's ``predict`` without an input, x' = Fx, P' = FPFᵀ + Q, then ½(P' + P'ᵀ),
    compiled (the same equations; sums in loop order, so equal to filterpy's to rounding:
    tested at rtol 1e-12). For the pitch and specific-force filters, whose models are
    constant: filterpy's own predict costs ~15 µs a call on the loaded 2-core machine (7
    numpy calls), this ~1.5 µs. The flight-path filter keeps filterpy's predict."""
    n = x.shape[0]
    xn = np.empty(n)
    FP = np.empty((n, n))
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += F[i, j] * x[j]
        xn[i] = s
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += F[i, k] * P[k, j]
            FP[i, j] = s
    Pn = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += FP[i, k] * F[j, k]
            Pn[i, j] = s + Q[i, j]
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (Pn[i, j] + Pn[j, i])
            Pn[i, j] = v
            Pn[j, i] = v
    return xn, Pn


@njit(cache=True)
def _predict_gated_update_kernel(x, P, F, Q, z, H, R, thresholds,
                                 probation):  # pragma: no cover (compiled)
    """:func:`_compiled_predict` then :func:`_gated_update_kernel` in one call (one dispatch
    and no boxing of the predicted arrays: ~2 µs a frame per filter); x', P' are the
    predicted ones unless the update is applied."""
    xp, Pp = _compiled_predict(x, P, F, Q)
    return _gated_update_kernel(xp, Pp, z, H, R, thresholds, probation)


@njit(cache=True)
def _two_gated_updates_kernel(x, P, z1, H1, R1, probation1, z2, H2, R2, probation2,
                              thresholds):  # pragma: no cover (compiled)
    """Two :func:`_gated_update_kernel` in a row (the second on the first's result) in one
    call: (status1, status2, x', P')."""
    code1, _, x1, P1 = _gated_update_kernel(x, P, z1, H1, R1, thresholds, probation1)
    code2, _, x2, P2 = _gated_update_kernel(x1, P1, z2, H2, R2, thresholds, probation2)
    return code1, code2, x2, P2


@njit(cache=True)
def _symmetrised(P):  # pragma: no cover (compiled)
    """½(P + Pᵀ) (a new array; exactly symmetric, P_ij + P_ji = P_ji + P_ij)."""
    n = P.shape[0]
    S = np.empty((n, n))
    for i in range(n):
        S[i, i] = P[i, i]  # ½(P_ii + P_ii) = P_ii exactly
        for j in range(i + 1, n):
            v = 0.5 * (P[i, j] + P[j, i])
            S[i, j] = v
            S[j, i] = v
    return S


# --------------------------------------------------------------------------- air data


#: p_t/p ÷ M² of the Rayleigh pitot formula as M → ∞ (γ = 1.4):
#: ((γ+1)²/(4γ))^(γ/(γ−1))·2γ/(γ+1) = 1.2875, the seed M = √(p_t/p ÷ this) of the Newton
#: iteration when no prediction is at hand (1.839 before issue 14.7: the limit of p_t/q̄).
PITOT_RATIO_PER_MACH2 = (((GAMMA_AIR + 1.0) ** 2 / (4.0 * GAMMA_AIR)) ** (
    GAMMA_AIR / (GAMMA_AIR - 1.0)) * 2.0 * GAMMA_AIR / (GAMMA_AIR + 1.0))


def airspeed_from_air_data(air: AirDataSample, atm: AtmosphereParameters,
                           mach_guess: float | None = None, iterations: int = 6) -> float:
    """True airspeed V = M·a(T), ft/s, from static p, pitot − static q_c and temperature T.

    M solves pitot_pressure(M, p) = p + q_c (Rayleigh pitot formula for M > 1,
    :func:`hil.atmosphere.pitot_pressure`) by Newton's method from ``mach_guess`` (the
    predicted Mach); a = √(γ R T) with the measured T (the published isothermal T if that is
    not finite). Returns nan for non-physical input (p ≤ 0, q_c ≤ 0, non-finite).
    """
    p, qc = air.static_pressure, air.pitot_minus_static
    if not (math.isfinite(p) and math.isfinite(qc) and p > 0.0 and qc > 0.0):
        return math.nan
    temperature = air.temperature
    if not (math.isfinite(temperature) and temperature > 0.0):
        temperature = atm.temperature
    ratio = (p + qc) / p
    if mach_guess is None or not (math.isfinite(mach_guess) and mach_guess > 1.0):
        # hypersonic limit of the Rayleigh formula: p_t/p ≈ 1.2875·M² (γ = 1.4)
        mach_guess = max(math.sqrt(ratio / PITOT_RATIO_PER_MACH2), 1.0)
    m, code = _mach_newton(ratio, float(mach_guess), iterations)
    if code == 1:
        return math.nan
    if code == 2:
        # subsonic or diverging: fall back to the exact (slow) inverse
        m = float(atmosphere.mach_from_pitot(p + qc, p))
    return m * math.sqrt(GAMMA_AIR * GAS_CONSTANT_AIR * temperature)


@njit(cache=True)
def _mach_newton(ratio, m, iterations):  # pragma: no cover (compiled)
    """Newton on r(M) = p_t(M)/p − ratio from M = m with a central-difference slope
    (:func:`_pitot_ratio`, compiled): (M, 0), or (nan, 1) for a slope that is not finite
    and positive, or (m, 2) when a step goes subsonic or diverges (the caller then takes
    the exact inverse). Compiled: ~7 µs a sample in Python on the loaded machine."""
    for _ in range(iterations):
        dm = 1e-6 * m
        r0 = _pitot_ratio_compiled(m) - ratio
        slope = (_pitot_ratio_compiled(m + dm) - _pitot_ratio_compiled(m - dm)) / (2.0 * dm)
        if not (np.isfinite(slope) and slope > 0.0):
            return np.nan, 1
        m_next = m - r0 / slope
        if m_next <= 1.0 or not np.isfinite(m_next):
            return m, 2
        if abs(m_next - m) < 1e-12 * m:
            return m_next, 0
        m = m_next
    return m, 0


def _pitot_ratio(mach_number: float) -> float:
    """p_t/p of :func:`hil.atmosphere.pitot_pressure` (``pitot_pressure(M, 1.0)``) in plain
    floats, the same operations in the same order (the same numbers: tested), for the Newton
    iteration above: its numpy form on 0-d arrays costs ~20× more.

    Rayleigh pitot formula for M > 1 (NACA 1135 eq. 100),
    p_t/p = ((γ+1)²M²/(4γM² − 2(γ−1)))^(γ/(γ−1)) · (2γM² − (γ−1))/(γ+1);
    isentropic below (eq. 44), p0/p = (1 + (γ−1)/2·M²)^(γ/(γ−1)).
    """
    g = GAMMA_AIR
    e = g / (g - 1.0)
    m2 = mach_number * mach_number
    if mach_number > 1.0:
        return ((g + 1.0) ** 2 * m2 / (4.0 * g * m2 - 2.0 * (g - 1.0))) ** e * (
            (2.0 * g * m2 - (g - 1.0)) / (g + 1.0))
    return (1.0 + 0.5 * (g - 1.0) * m2) ** e


#: :func:`_pitot_ratio` compiled, for :func:`_mach_newton` (tested against the Python form)
_pitot_ratio_compiled = njit(cache=True)(_pitot_ratio)


# --------------------------------------------------------------------------- raw estimates


def raw_altitude(frame: SensorFrame) -> float:
    """h = −z of the navigation position, ft (nan without a nav sample)."""
    return math.nan if frame.nav is None else float(-frame.nav.position_ned[2])


def raw_speed(frame: SensorFrame) -> float:
    """V = |(v_N, v_D)| of the navigation velocity, ft/s (nan without a nav sample)."""
    if frame.nav is None:
        return math.nan
    v = frame.nav.velocity_ned
    return float(math.hypot(v[0], v[2]))


def raw_gamma(frame: SensorFrame) -> float:
    """γ = atan2(−v_D, v_N) of the navigation velocity, rad (nan without a nav sample)."""
    if frame.nav is None:
        return math.nan
    v = frame.nav.velocity_ned
    return float(math.atan2(-v[2], v[0]))


def raw_alpha(frame: SensorFrame) -> float:
    """α = θ_nav − γ_nav from one navigation sample, unfiltered, rad (nan without nav)."""
    if frame.nav is None:
        return math.nan
    return float(frame.nav.pitch - raw_gamma(frame))


def raw_qdot(previous: SensorFrame | None, frame: SensorFrame) -> float:
    """Q̇ by differencing the gyro: (q_k − q_{k−1})/(t_k − t_{k−1}), rad/s² (nan if missing)."""
    if previous is None or previous.imu is None or frame.imu is None:
        return math.nan
    dt = (frame.t_us - previous.t_us) * 1e-6
    if dt <= 0.0:
        return math.nan
    return float((frame.imu.rate_b[1] - previous.imu.rate_b[1]) / dt)


# --------------------------------------------------------------------------- state


def _frozen(cls, **values):
    """``cls(**values)`` for a frozen dataclass given every field: the same object, built by
    filling its ``__dict__`` at once (the generated ``__init__`` sets each field through
    ``object.__setattr__``: ~3.8 µs for the 23 fields of :class:`EstimatorState` against
    ~0.4 µs). Used on the per-frame path only; tests/test_estimator.py checks it equals the
    constructor."""
    obj = object.__new__(cls)
    object.__setattr__(obj, "__dict__", values)  # the fresh kwargs dict, not copied
    return obj


@dataclass(frozen=True)
class StreamStatus:
    """Bookkeeping of one input stream (for stuck/stale detection and the flags)."""

    last_t_us: int | None = None  # time of the last sample with a finite channel
    last_value: tuple[float, ...] | None = None  # its channel values (stuck detector)
    repeats: int = 0  # exact repeats of last_value in a row
    rejected: bool = False  # last sample (or one of its groups) not used
    stuck: bool = False


@dataclass(frozen=True)
class EstimatorState:
    """Everything the estimator carries between frames (immutable; :func:`step` returns a new
    one). Filter states and covariances use the layouts of :func:`pitch_model`,
    :func:`flight_path_model` and :func:`specific_force_model`."""

    t_us: int | None
    first_t_us: int | None
    pitch_x: np.ndarray
    pitch_P: np.ndarray
    path_x: np.ndarray
    path_P: np.ndarray
    force_x: np.ndarray
    force_P: np.ndarray
    acceleration: np.ndarray  # (ḧ_m, v̇_N,m) input at t_us (zero before the first accel)
    streams: tuple[StreamStatus, ...]
    streaks: tuple[int, ...]  # per _Group: consecutive gate passes (probation counter)
    accel_candidates: tuple[np.ndarray, ...] = ()  # consecutive rejected accel samples
    accel_used_t_us: int | None = None  # last frame whose accelerometer sample was used
    rate_residuals: tuple[float, ...] = ()  # recent gyro q − b̂_q − nav q (consistency test)
    gyro_inconsistent: bool = False  # the consistency test refuses the gyro
    initialised: bool = False  # every σ has once been below EstimatorConfig.initialised_sigma
    elevator: float = 0.0  # last accepted actuator positions
    phi: float = 0.0
    actuator_t_us: int | None = None  # time of the last accepted actuator reading
    reacquired: bool = False
    gyro_refused: int = 0  # consecutive gyro samples refused by the gate (not by consistency)
    pitch_lost: int = 0  # consecutive nav samples: nav rate and gyro refused, and agreeing
    pitch_reacquired: bool = False


def initial_state(config: EstimatorConfig | None = None) -> EstimatorState:
    """The prior: zero states with the configured prior σ (see :class:`EstimatorConfig`)."""
    c = config if config is not None else EstimatorConfig()
    return EstimatorState(
        t_us=None,
        first_t_us=None,
        pitch_x=np.zeros(4),
        pitch_P=np.diag(np.array([c.prior_theta, c.prior_q, c.prior_qdot,
                                  c.prior_gyro_bias]) ** 2),
        path_x=np.zeros(5),
        path_P=np.diag(np.array([c.prior_altitude, c.prior_velocity, c.prior_velocity,
                                 c.prior_accel_bias, c.prior_accel_bias]) ** 2),
        force_x=np.zeros(6),
        force_P=np.diag(np.array([c.prior_specific_force] * 3
                                 + [c.prior_specific_force_rate] * 3) ** 2),
        acceleration=np.zeros(2),
        streams=tuple(StreamStatus() for _ in _Stream),
        streaks=tuple(c.probation_samples for _ in _Group),
    )


# --------------------------------------------------------------------------- the estimate


@dataclass(frozen=True)
class Estimate:
    """The estimator's output for one frame. Internal units; always finite.

    ``covariance`` (7, 7) is over [h, V, α, θ, Q, Q̇, γ] (index map :class:`E`), from the
    filter covariances through the first-order Jacobians of V = |v|, γ = atan2(ḣ, v_N),
    α = θ − γ (pitch and flight-path filters taken as independent). ``specific_force_b`` is the
    smoothed accelerometer minus its estimated bias (body FRD, ft/s²); ``elevator`` and ``phi``
    the last accepted actuator positions (0 before any). ``flags``: :class:`EstimateFlag`.
    """

    t_us: int
    h: float  # ft
    V: float  # ft/s
    alpha: float  # rad
    theta: float  # rad
    q: float  # rad/s
    qdot: float  # rad/s²
    gamma: float  # rad
    hdot: float  # ft/s
    specific_force_b: np.ndarray  # (3,), ft/s²
    elevator: float  # rad
    phi: float
    covariance: np.ndarray  # (7, 7)
    flags: EstimateFlag
    gyro_bias: float = 0.0  # rad/s, estimated q-gyro bias
    accel_bias_b: np.ndarray = field(default_factory=lambda: np.zeros(3))  # ft/s², estimated

    @property
    def sigma(self) -> np.ndarray:
        """1σ of [h, V, α, θ, Q, Q̇, γ] (index map :class:`E`)."""
        return np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))

    @property
    def rigid_state(self) -> np.ndarray:
        """[h, V, α, θ, Q] (the first five entries of :class:`hil.state.S`), shape (5,)."""
        return np.array([self.h, self.V, self.alpha, self.theta, self.q])

    @property
    def full_state(self) -> np.ndarray:
        """Full (9,) state of :class:`hil.state.S`; the elastic states are not observed by
        these sensors and are returned as 0."""
        x = np.zeros(N_STATES)
        x[S.H], x[S.V], x[S.ALPHA], x[S.THETA], x[S.Q] = self.rigid_state
        return x

    def has(self, flag: EstimateFlag) -> bool:
        """True when every bit of ``flag`` is set."""
        return (self.flags & flag) == flag


# --------------------------------------------------------------------------- one frame


def _channels_equal(a: tuple[float, ...], b: tuple[float, ...] | None) -> bool:
    """The same values (== per channel, as ``np.array_equal``), NaN in the same channels.
    Floats compared one by one: on 2–10 channels np.array_equal costs ~20× more."""
    if b is None or len(a) != len(b):
        return False
    for u, v in zip(a, b, strict=True):
        if u != v and not (u != u and v != v):
            return False
    return True


def _floats(values) -> tuple[float, ...]:
    """A channel vector (array or sequence) as a tuple of Python floats."""
    if isinstance(values, np.ndarray) and values.ndim == 1 and values.dtype.kind == "f":
        return tuple(values.tolist())
    return tuple(float(v) for v in np.ravel(values))


def _observe(status: StreamStatus, t_us: int, values: tuple[float, ...] | None,
             config: EstimatorConfig) -> StreamStatus:
    """Record a sample's arrival (values None or all NaN: nothing arrived) and check stuck."""
    if values is None:
        return status
    total = sum(values)
    if total - total == 0.0:
        # every channel finite (the usual case): == per channel is the tuples' ==
        equal = values == status.last_value
    else:
        for v in values:
            if math.isfinite(v):
                break
        else:
            return status
        equal = _channels_equal(values, status.last_value)
    repeats = status.repeats + 1 if equal else 0
    stuck = config.stuck_repeats > 0 and repeats >= config.stuck_repeats
    return _frozen(StreamStatus, last_t_us=t_us, last_value=values, repeats=repeats,
                   rejected=stuck, stuck=stuck)


def _with_rejected(status: StreamStatus, rejected: bool) -> StreamStatus:
    """``dataclasses.replace(status, rejected=rejected)``, at a quarter of its cost (and
    ``status`` itself when nothing changes: frozen, so it may be shared)."""
    if status.rejected == rejected:
        return status
    return _frozen(StreamStatus, last_t_us=status.last_t_us, last_value=status.last_value,
                   repeats=status.repeats, rejected=rejected, stuck=status.stuck)


def step(state: EstimatorState, frame: SensorFrame,
         config: EstimatorConfig | None = None) -> tuple[EstimatorState, Estimate]:
    """Fuse one sensor frame: predict every filter to ``frame.t_us``, gate and apply each
    fresh measurement, and return the new state and its :class:`Estimate`. Pure.

    Order within a frame: pitch filter (gyro, nav pitch, nav rate), specific-force filter
    (accelerometer), flight-path filter (predicted with the trapezoidal mean of the previous
    and the new NED acceleration; nav position and velocity, pressure altitude, airspeed),
    actuator positions. A frame older than the previous one is ignored (``OUT_OF_ORDER``).
    """
    c = config if config is not None else _default_config()
    k = _constants(c)
    t = int(frame.t_us)
    if state.t_us is not None and t < state.t_us:
        return state, _estimate(state, c, extra=EstimateFlag.OUT_OF_ORDER, t_us=state.t_us)
    dt = 0.0 if state.t_us is None else (t - state.t_us) * 1e-6
    first = state.first_t_us if state.first_t_us is not None else t
    streams = list(state.streams)
    streaks = list(state.streaks)

    def gate(group: _Group, x, P, z, H, R, F=None, Q=None) -> GatedUpdate:
        """χ² gate with probation: after a rejection, ``probation_samples`` consecutive
        passes are needed before the group's measurements are used again. With F and Q,
        (x, P) are predicted first (:func:`_compiled_predict`) in the same kernel call; the
        result's x, P are then the predicted ones unless the update was applied."""
        passes = streaks[group]
        # _fast_gated_update's kernel, called directly (z a float or a vector, R (m, m))
        if F is None:
            code, nis, x, P = _gated_update_kernel(
                x, P, _vector(z), H, R, k.thresholds,
                passes + 1 < c.probation_samples)
        else:
            code, nis, x, P = _predict_gated_update_kernel(
                x, P, F, Q, _vector(z), H, R,
                k.thresholds, passes + 1 < c.probation_samples)
        if code == 2:  # REJECTED
            streaks[group] = 0
        elif code:  # ACCEPTED or PROBATION
            streaks[group] = min(passes + 1, c.probation_samples)
        return GatedUpdate(x, P, nis, _STATUS[code])

    def gate2(group1: _Group, z1, H1, R1, group2: _Group, z2, H2, R2, x, P):
        """:func:`gate` of group1, then of group2 on its result, in one kernel call:
        (status1, status2, x, P)."""
        passes1, passes2 = streaks[group1], streaks[group2]
        code1, code2, x, P = _two_gated_updates_kernel(
            x, P, _vector(z1), H1, R1, passes1 + 1 < c.probation_samples,
            _vector(z2), H2, R2, passes2 + 1 < c.probation_samples, k.thresholds)
        for group, code, passes in ((group1, code1, passes1), (group2, code2, passes2)):
            if code == 2:  # REJECTED
                streaks[group] = 0
            elif code:  # ACCEPTED or PROBATION
                streaks[group] = min(passes + 1, c.probation_samples)
        return _STATUS[code1], _STATUS[code2], x, P

    def refused(r: GatedUpdate) -> bool:
        return r.status in _REFUSED

    # ---------------------------------------------------------------- pitch filter
    px, pP = state.pitch_x, state.pitch_P
    theta_before = float(px[0])
    imu = frame.imu
    gyro = None if imu is None else _floats(imu.rate_b)
    streams[_GYRO_STREAM] = status = _observe(streams[_GYRO_STREAM], t, gyro, c)
    gyro_usable = status.last_t_us == t and not status.stuck
    gyro_gated = gyro_usable and not state.gyro_inconsistent
    F_pitch = Q_pitch = F_force = Q_force = None  # no time update on the first frame
    if dt > 0.0:
        F_pitch, Q_pitch, F_force, Q_force = k.models(dt)
        if not gyro_gated:  # else predicted inside the gyro's gate
            px, pP = _compiled_predict(px, pP, F_pitch, Q_pitch)
    if gyro_usable and state.gyro_inconsistent:
        streaks[_GYRO_GROUP] = 0  # refused: on probation once consistent again
        streams[_GYRO_STREAM] = _with_rejected(status, True)
    elif gyro_usable:
        r = gate(_GYRO_GROUP, px, pP, gyro[1], _H_GYRO, k.gyro_R, F_pitch, Q_pitch)
        px, pP = r.x, r.P
        streams[_GYRO_STREAM] = _with_rejected(status, refused(r))
    gyro_refused = state.gyro_refused
    if gyro_usable:
        gyro_refused = (gyro_refused + 1 if streams[_GYRO_STREAM].rejected
                        and not state.gyro_inconsistent else 0)
    pitch_lost, pitch_reacquired = state.pitch_lost, False

    residuals, gyro_inconsistent = state.rate_residuals, state.gyro_inconsistent
    nav = frame.nav
    nav_values = None if nav is None else _nav_vector(nav)
    streams[_NAV_STREAM] = nav_status = _observe(streams[_NAV_STREAM], t, nav_values, c)
    nav_usable = nav_status.last_t_us == t and not nav_status.stuck
    nav_rejected = False
    if nav_usable:
        # nav pitch, then nav rate
        pitch_status, rate_status, px, pP = gate2(
            _NAV_PITCH_GROUP, nav.pitch, _H_NAV_PITCH, k.nav_pitch_R,
            _NAV_RATE_GROUP, nav.rate_b[1], _H_NAV_RATE, k.nav_rate_R, px, pP)
        rate_refused = rate_status in _REFUSED
        nav_rejected = pitch_status in _REFUSED or rate_refused
        # lock-out: both rate sensors refused while they agree with each other
        agree = (gyro_usable and math.isfinite(nav.pitch) and math.isfinite(nav.rate_b[1])
                 and abs(gyro[1] - px[3] - nav.rate_b[1]) <= k.agree_limit)
        pitch_lost = pitch_lost + 1 if (rate_refused and gyro_refused > 0 and agree) else 0
        if c.pitch_reacquire_nav_samples and pitch_lost >= c.pitch_reacquire_nav_samples:
            px, pP = _reacquire_pitch(px, pP, nav, c)
            for g in (_GYRO_GROUP, _NAV_PITCH_GROUP, _NAV_RATE_GROUP):
                streaks[g] = c.probation_samples
            pitch_lost, gyro_refused, pitch_reacquired = 0, 0, True
        # gyro q − b̂_q − nav q: zero mean unless the gyro carries a bias step. Taken on the
        # raw samples, whatever the filter's gates say (a biased gyro that slipped through
        # its gate must not starve the test); gross values (garbage) are left to the gates.
        residual = gyro[1] - px[3] - nav.rate_b[1] if gyro_usable else math.nan
        if abs(residual) <= c.rate_consistency_limit:
            residuals = (*residuals, float(residual))[-c.rate_consistency_samples:]
            gyro_inconsistent = _rates_inconsistent(residuals, float(pP[3, 3]), c)
    elif t - (nav_status.last_t_us if nav_status.last_t_us is not None else first) \
            > c.nav_stale_s * 1e6:
        # no reference left to be inconsistent with: the gyro is judged by its gate alone
        residuals, gyro_inconsistent = (), False

    # ---------------------------------------------------------------- specific force
    fx, fP = state.force_x, state.force_P
    accel = None if imu is None else np.asarray(imu.specific_force_b, dtype=float)
    streams[_ACCEL_STREAM] = status = _observe(
        streams[_ACCEL_STREAM], t, None if accel is None else _floats(accel), c)
    accel_gated = status.last_t_us == t and not status.stuck
    if dt > 0.0 and not accel_gated:  # else predicted inside the accelerometer's gate
        fx, fP = _compiled_predict(fx, fP, F_force, Q_force)
    candidates = state.accel_candidates
    reacquired = False
    accel_used_t = state.accel_used_t_us
    if accel_gated:
        r = gate(_ACCEL_GROUP, fx, fP, accel, _H_ACCEL, k.accel_R, F_force, Q_force)
        fx, fP = r.x, r.P
        if r.status is _REJECTED_STATUS:
            candidates = (*candidates, accel)[-c.accel_reacquire_samples:]
            if len(candidates) == c.accel_reacquire_samples and _consistent(candidates, c):
                fx, fP = _reacquire(candidates, fx, fP, c)
                candidates, reacquired = (), True
                streaks[_ACCEL_GROUP] = c.probation_samples
        else:
            candidates = ()
        used = reacquired or r.status is _ACCEPTED
        if used:
            accel_used_t = t
        streams[_ACCEL_STREAM] = _with_rejected(status, not used
                                                and r.status is not _MISSING)
    elif status.stuck:
        candidates = ()
    accel_age = t - (accel_used_t if accel_used_t is not None else first)
    if accel_age > c.imu_stale_s * 1e6:
        # coasting without an accelerometer: hold the last level rather than extrapolate it
        fx = fx.copy()
        fx[3:] = 0.0

    # ---------------------------------------------------------------- flight path
    hx, hP = state.path_x, state.path_P
    theta = float(px[0])
    a_h, a_n = _ned_acceleration(fx, theta, c.gravity)
    acceleration = np.array((a_h, a_n))
    if dt > 0.0:
        # trapezoidal input over the frame, θ at mid-interval for the bias coupling; without
        # a fresh accelerometer sample the input is a held value: coasting process noise
        psd = c.acceleration_psd if accel_age == 0 else c.acceleration_psd_coasting
        u0, u1 = state.acceleration.tolist()
        u = np.array((0.5 * (u0 + a_h), 0.5 * (u1 + a_n)))  # ½(a(t − dt) + a(t))
        F, B, Q = k.flight_path_model(dt, 0.5 * (theta_before + theta), psd)
        hx, hP = _fast_predict(hx, hP, F, Q, u=u, B=B)
    if nav_usable:
        # nav altitude h = −z, then velocity (ḣ, v_N) = (−v_D, v_N)
        position_status, velocity_status, hx, hP = gate2(
            _NAV_POSITION_GROUP, -nav.position_ned[2], _H_ALTITUDE, k.nav_position_R,
            _NAV_VELOCITY_GROUP, np.array([-nav.velocity_ned[2], nav.velocity_ned[0]]),
            _H_VELOCITY, k.velocity_R, hx, hP)
        nav_rejected |= position_status in _REFUSED or velocity_status in _REFUSED
    if nav_status.last_t_us == t:
        streams[_NAV_STREAM] = _with_rejected(nav_status, nav_rejected or nav_status.stuck)

    air = frame.air
    air_values = None if air is None else (
        float(air.static_pressure), float(air.pitot_minus_static), float(air.temperature))
    streams[_AIR_STREAM] = status = _observe(streams[_AIR_STREAM], t, air_values, c)
    if status.last_t_us == t and not status.stuck:
        r = gate(_PRESSURE_ALTITUDE_GROUP, hx, hP, air.pressure_altitude, _H_ALTITUDE,
                 k.pressure_altitude_R)
        hx, hP = r.x, r.P
        air_rejected = refused(r)
        z, H, R = _airspeed_measurement(hx, hP, air, c)
        if H is None:
            hx, hP = _airspeed_first_fix(hx, hP, z, R, c)
        else:
            r = gate(_AIRSPEED_GROUP, hx, hP, z, H, np.array(((R,),)))
            hx, hP = r.x, r.P
            air_rejected |= refused(r)
        streams[_AIR_STREAM] = _with_rejected(status, air_rejected)

    # ---------------------------------------------------------------- actuators
    elevator, phi, actuator_t = state.elevator, state.phi, state.actuator_t_us
    act = frame.actuators
    act_values = None if act is None else (float(act.elevator), float(act.phi))
    streams[_ACTUATOR_STREAM] = status = _observe(streams[_ACTUATOR_STREAM], t, act_values, c)
    if status.last_t_us == t and not status.stuck:
        elevator, phi, actuator_t, rejected = _actuator_update(
            act_values, elevator, phi, actuator_t, t, c, k)
        streams[_ACTUATOR_STREAM] = _with_rejected(status, rejected)

    new = _frozen(
        EstimatorState, t_us=t, first_t_us=first, pitch_x=px, pitch_P=pP, path_x=hx, path_P=hP,
        force_x=fx, force_P=fP, acceleration=acceleration, streams=tuple(streams),
        streaks=tuple(streaks), accel_candidates=candidates, accel_used_t_us=accel_used_t,
        rate_residuals=residuals, gyro_inconsistent=gyro_inconsistent,
        elevator=elevator, phi=phi, actuator_t_us=actuator_t, reacquired=reacquired,
        gyro_refused=gyro_refused, pitch_lost=pitch_lost, pitch_reacquired=pitch_reacquired,
        initialised=state.initialised or _converged(px, pP, hx, hP, fP, c))
    return new, _estimate(new, c, k=k)


def _converged(px, pP, hx, hP, fP, c: EstimatorConfig) -> bool:
    """σ_θ, σ_h, σ_V (of the larger velocity component) and σ_f below their thresholds."""
    s_theta, s_h, s_v, s_f = c.initialised_sigma
    return bool(pP[0, 0] <= s_theta**2 and hP[0, 0] <= s_h**2
                and max(hP[1, 1], hP[2, 2]) <= s_v**2 and max(fP[0, 0], fP[2, 2]) <= s_f**2)


def _nav_vector(nav: NavSample) -> tuple[float, ...]:
    """The navigation channels (position, velocity, pitch, rates) for the stuck detector."""
    return (*_floats(nav.position_ned), *_floats(nav.velocity_ned), float(nav.pitch),
            *_floats(nav.rate_b))


def _rates_inconsistent(residuals: tuple[float, ...], bias_variance: float,
                        c: EstimatorConfig) -> bool:
    """Mean of the last gyro − b̂_q − nav rate residuals beyond the gate: a gyro bias step.

    With n residuals of σ² = σ_gyro² + σ_nav,rate² each and the bias estimate's own variance
    P_bb, the mean has variance σ²/n + P_bb; the test is |mean| > √χ²₁(p) times its σ
    (4.9σ at p = 0.999999), from 3 residuals on.
    """
    n = len(residuals)
    if n < 3:
        return False
    sigma = math.sqrt((c.gyro_noise**2 + c.nav_rate_noise**2) / n + bias_variance)
    k = math.sqrt(_chi2_threshold(c.rate_consistency_probability, 1))
    return abs(sum(residuals) / n) > k * sigma


def _consistent(samples: tuple[np.ndarray, ...], c: EstimatorConfig) -> bool:
    """Every sample within the χ² gate of the samples' mean (finite channels only)."""
    stack = np.array(samples)
    if not np.isfinite(stack).all():
        return False
    mean = stack.mean(axis=0)
    # ν_i = |f_i − f̄|²/σ² per sample, 3 dof
    nis = np.sum((stack - mean) ** 2, axis=1) / c.accel_noise**2
    return bool(np.all(nis <= c.gate(3)))


def _reacquire(samples, fx, fP, c: EstimatorConfig):
    """Re-initialise the specific-force filter on the mean of consistent samples."""
    n = len(samples)
    fx = fx.copy()
    fx[:3] = np.mean(np.array(samples), axis=0)
    fx[3:] = 0.0
    fP = fP.copy()
    fP[:3, :] = 0.0
    fP[:, :3] = 0.0
    # the mean of n samples has variance σ²/n; the rate restarts from its prior
    fP[:3, :3] = np.eye(3) * c.accel_noise**2 / n
    return fx, fP


def _reacquire_pitch(px, pP, nav, c: EstimatorConfig):
    """Re-initialise θ and Q on the navigation pitch and rate (their σ), Q̇ kept with its
    prior σ (the next gyro samples pin it down), the gyro bias kept with its variance."""
    px = px.copy()
    px[0], px[1] = float(nav.pitch), float(nav.rate_b[1])
    bias_var = float(pP[3, 3])
    pP = np.diag([c.nav_pitch_noise**2, c.nav_rate_noise**2, c.prior_qdot**2, bias_var])
    return px, pP


def _airspeed_measurement(hx, hP, air: AirDataSample, c: EstimatorConfig):
    """(z, H, R) of the air-data airspeed for the flight-path filter, linearised (EKF row).

    V = √(ḣ² + v_N²): H = [0, ḣ/V̂, v_N/V̂, 0, 0], exact at the prediction (H x̂ = V̂).
    H is None when the predicted speed is not known yet (σ_V > V̂/10): then z may serve as a
    first fix (:func:`_airspeed_first_fix`). z is nan when the air data give no airspeed.
    """
    speed = math.hypot(hx[1], hx[2])
    sound = math.sqrt(GAMMA_AIR * GAS_CONSTANT_AIR * c.atmosphere.temperature)
    v_air = airspeed_from_air_data(air, c.atmosphere, speed / sound if speed > 0.0 else None)
    R = (c.airspeed_noise_rel * v_air) ** 2 if math.isfinite(v_air) else 1.0
    if speed > 0.0 and math.sqrt(hP[1, 1] + hP[2, 2]) < 0.1 * speed:
        return v_air, np.array([[0.0, hx[1] / speed, hx[2] / speed, 0.0, 0.0]]), R
    return v_air, None, R


def _airspeed_first_fix(hx, hP, v_air: float, R: float, c: EstimatorConfig):
    """Initialise v_N from the airspeed when the velocity is still at its prior (no
    navigation yet; level flight assumed)."""
    if not (math.isfinite(v_air) and math.sqrt(hP[2, 2]) >= 0.5 * c.prior_velocity):
        return hx, hP
    hx, hP = hx.copy(), hP.copy()
    hx[2] = v_air
    hP[2, :], hP[:, 2] = 0.0, 0.0
    hP[2, 2] = R
    return hx, hP


def _actuator_update(values, elevator, phi, actuator_t, t, c: EstimatorConfig,
                     k: _Constants | None = None):
    """Accept actuator positions that moved no faster than the servo can (plus noise)."""
    de, ph = float(values[0]), float(values[1])
    if not (math.isfinite(de) and math.isfinite(ph)):
        # one channel missing: keep the other (treated as its own check below)
        de = de if math.isfinite(de) else elevator
        ph = ph if math.isfinite(ph) else phi
    if actuator_t is None:
        return de, ph, t, False
    elapsed = (t - actuator_t) * 1e-6
    # the gate in σ of the difference of two readings: √χ²₁(p)·√2·σ (per configuration)
    noise_de, noise_phi = (k if k is not None else _constants(c)).actuator_noise_gates
    ok_de = abs(de - elevator) <= c.elevator_rate_limit * elapsed + noise_de
    ok_phi = abs(ph - phi) <= c.phi_rate_limit * elapsed + noise_phi
    if ok_de and ok_phi:
        return de, ph, t, False
    return elevator, phi, actuator_t, True


def _estimate(state: EstimatorState, c: EstimatorConfig, extra: EstimateFlag = EstimateFlag.NONE,
              t_us: int | None = None, k: _Constants | None = None) -> Estimate:
    """Assemble the :class:`Estimate` (outputs, their covariance and the flags)."""
    theta, q, qdot, bq = state.pitch_x.tolist()
    h, hdot, vn, bx, bz = state.path_x.tolist()
    speed = math.hypot(hdot, vn)
    gamma = math.atan2(hdot, vn) if speed > 0.0 else 0.0
    # J: d[h, V, α, θ, Q, Q̇, γ]/d[θ, Q, Q̇, b_q, h, ḣ, v_N, b_x, b_z]
    v2 = max(speed * speed, 1e-12)
    dg_hdot, dg_vn = vn / v2, -hdot / v2  # ∂γ/∂(ḣ, v_N)
    ds = max(speed, 1e-6)
    dv_hdot, dv_vn = hdot / ds, vn / ds  # ∂V/∂(ḣ, v_N)
    # J = _J_CONSTANT with J[V, (ḣ, v_N)] = ∂V/∂(ḣ, v_N), J[γ, ·] = ∂γ/∂(ḣ, v_N) = −J[α, ·];
    # covariance ½(J P Jᵀ + (J P Jᵀ)ᵀ) with P = pitch_P ⊕ path_P (compiled, as the update)
    cov = _output_covariance(_J_CONSTANT, state.pitch_P, state.path_P, dv_hdot, dv_vn,
                             dg_hdot, dg_vn)

    t = state.t_us if t_us is None else t_us
    flags = int(extra)  # int bits, one EstimateFlag at the end (IntFlag | costs ~1 µs)
    if t is not None:
        first = state.first_t_us if state.first_t_us is not None else t
        stale_us = (k if k is not None else _constants(c)).stale_us
        for i, status in enumerate(state.streams):
            last = status.last_t_us if status.last_t_us is not None else first
            if t - last > stale_us[i]:
                flags |= _STALE_BITS[i]
                continue
            if status.rejected:
                flags |= _REJECTED_BITS[i]
            if status.stuck:
                flags |= _STUCK_BITS[i]
    if state.reacquired:
        flags |= _ACCEL_REACQUIRED_BIT
    if state.pitch_reacquired:
        flags |= _PITCH_REACQUIRED_BIT
    if abs(bq) > c.gyro_bias_limit:
        flags |= _GYRO_BIAS_BIT
    if math.hypot(bx, bz) > c.accel_bias_limit:
        flags |= _ACCEL_BIAS_BIT
    if not state.initialised:
        flags |= _INITIALISING_BIT
    f_x, f_y, f_z = state.force_x.tolist()[:3]
    bias = np.array((bx, 0.0, bz))
    flag = _FLAGS.get(flags)
    if flag is None:
        flag = _FLAGS[flags] = EstimateFlag(flags)
    return _frozen(
        Estimate, t_us=int(t if t is not None else 0), h=h, V=speed, alpha=theta - gamma,
        theta=theta, q=q, qdot=qdot, gamma=gamma, hdot=hdot,
        specific_force_b=np.array((f_x - bx, f_y - 0.0, f_z - bz)),  # f − b, as numpy's
        elevator=state.elevator, phi=state.phi,
        covariance=cov, flags=flag, gyro_bias=bq, accel_bias_b=bias)


#: EstimateFlag of an int (the IntFlag constructor costs ~0.5 µs; 2²¹ values at most)
_FLAGS: dict[int, EstimateFlag] = {}


@njit(cache=True)
def _output_covariance(J0, pitch_P, path_P, dv_hdot, dv_vn, dg_hdot, dg_vn):  # pragma: no cover
    """J P Jᵀ of :func:`_estimate`, symmetrised: J (7×9) = J0 (``_J_CONSTANT``: the h, α, θ,
    Q, Q̇ entries) with the speed and flight-path entries in the (ḣ, v_N) columns 5, 6;
    P = pitch_P ⊕ path_P (9×9, the filters independent)."""
    J = J0.copy()
    J[1, 5], J[1, 6] = dv_hdot, dv_vn  # E.V
    J[2, 5], J[2, 6] = -dg_hdot, -dg_vn  # E.ALPHA
    J[6, 5], J[6, 6] = dg_hdot, dg_vn  # E.GAMMA
    P = np.zeros((9, 9))
    P[:4, :4] = pitch_P
    P[4:, 4:] = path_P
    JP = np.zeros((7, 9))
    for i in range(7):
        for k in range(9):
            a = J[i, k]
            if a != 0.0:
                for j in range(9):
                    JP[i, j] += a * P[k, j]
    cov = np.empty((7, 7))
    for i in range(7):
        for j in range(i, 7):
            s = 0.0
            t = 0.0
            for k in range(9):
                s += JP[i, k] * J[j, k]
                t += JP[j, k] * J[i, k]
            v = 0.5 * (s + t)
            cov[i, j] = v
            cov[j, i] = v
    return cov


#: The constant entries of the output Jacobian of :func:`_estimate` (h, α, θ, Q, Q̇).
_J_CONSTANT = np.zeros((N_ESTIMATES, 9))
_J_CONSTANT[E.H, 4] = _J_CONSTANT[E.ALPHA, 0] = _J_CONSTANT[E.THETA, 0] = 1.0
_J_CONSTANT[E.Q, 1] = _J_CONSTANT[E.QDOT, 2] = 1.0
_J_CONSTANT.setflags(write=False)
_STALE_BITS = tuple(int(f) for f in _STALE)
_REJECTED_BITS = tuple(int(f) for f in _REJECTED)
_STUCK_BITS = tuple(int(f) for f in _STUCK)
_ACCEL_REACQUIRED_BIT = int(EstimateFlag.ACCEL_REACQUIRED)
_PITCH_REACQUIRED_BIT = int(EstimateFlag.PITCH_REACQUIRED)
_GYRO_BIAS_BIT = int(EstimateFlag.GYRO_BIAS)
_ACCEL_BIAS_BIT = int(EstimateFlag.ACCEL_BIAS)
_INITIALISING_BIT = int(EstimateFlag.INITIALISING)


# --------------------------------------------------------------------------- compiled frame
#
# The per-frame path of :class:`Estimator`: :func:`step`'s logic for one frame in two compiled
# kernels on a mutable, array-backed state, with filterpy's ``predict`` of the flight-path
# filter called between them (issue 11: the time update stays filterpy's). The kernels do
# the same operations in the same order as :func:`step` (the same update kernels; the
# trigonometry from the same libm; ``math.hypot`` as CPython 3.11 computes it,
# :func:`_py_hypot`; x**2 of data through libm's ``pow`` as CPython does), so the estimates
# are bit for bit those of :func:`step` (tests/test_estimator.py compares them on the paper
# flight and on faulted and holed flights). The kernels handle the common frame; a frame that
# meets one of the rare branches (the first frame, out of order or repeated time, a
# non-finite channel, the accelerometer's re-acquisition test (its candidates complete), a
# pitch re-acquisition, a stale accelerometer, an airspeed first fix or a subsonic Mach
# inverse) makes the kernel return -1 before anything is committed (it writes into the
# second buffer only), and :func:`step` itself runs that frame on the frozen state.
# One frame then costs two kernel calls, filterpy's predict and the Estimate: ~4 kernel
# calls, ~8 boxed arrays and ~40 Python-level lines fewer than :func:`step`.

# float state layout (X): filter states and covariances (row-major), NED acceleration
# input, actuator positions, per-stream last values (10 channels max), rate residuals
_PX, _PP, _FX, _FP, _ACC, _ELEV, _PHI, _LV, _RES = 0, 4, 20, 26, 62, 64, 65, 66, 116
# int state layout (I): times (with has-flags for None), streaks, per-stream status,
# counters and booleans; _NAVREJ carries the nav rejection from kernel A to kernel B
(_T, _HAS_T, _FIRST, _HAS_FIRST, _AUSED, _HAS_AUSED, _ACT_T, _HAS_ACT_T) = range(8)
_STREAK, _SLAST, _SHAS, _SREP, _SREJ, _SSTUCK, _SNVAL = 8, 16, 21, 26, 31, 36, 41
(_GINC, _INIT, _REACQ, _GREF, _PLOST, _PREACQ, _NRES, _NCAND, _NAVREJ) = range(46, 55)
_NI = 55
# frame input layout (inp): gyro, accel, nav (position, velocity, pitch, rate), air
# (static, pitot − static, temperature, pressure altitude), actuators (δe, Φ)
_IN_GYRO, _IN_ACCEL, _IN_NAV, _IN_AIR, _IN_ACT, _N_IN = 0, 3, 6, 16, 20, 22
_STREAM_SLICES = ((_IN_GYRO, 3), (_IN_ACCEL, 3), (_IN_NAV, 10), (_IN_AIR, 3), (_IN_ACT, 2))
# constants layout (C), filled by _fast_constants
(_C_PROBATION, _C_STUCK, _C_AGREE, _C_RLIMIT, _C_RCS, _C_GN2, _C_KCONS, _C_PREACQ,
 _C_NAV_STALE, _C_IMU_STALE, _C_G, _C_SOUND, _C_TEMP, _C_AIR_REL, _C_TWO, _C_ELEV_RATE,
 _C_PHI_RATE, _C_NOISE_DE, _C_NOISE_PHI) = range(19)
_C_INIT_SIG, _C_STALE, _C_GBIAS, _C_ABIAS, _C_GAMMA, _C_GAS, _C_THR = 19, 23, 28, 29, 30, 31, 32
(_C_GYRO_R, _C_NPITCH_R, _C_NRATE_R, _C_NPOS_R, _C_PALT_R, _C_ACCEL_R, _C_VEL_R,
 _C_NREACQ) = range(39, 47)
_N_C = 47


def _fast_constants(c: EstimatorConfig, k: _Constants) -> np.ndarray:
    """The configuration numbers the kernels use, computed in Python as :func:`step` does."""
    C = np.zeros(_N_C)
    C[_C_PROBATION], C[_C_STUCK] = c.probation_samples, c.stuck_repeats
    C[_C_AGREE], C[_C_RLIMIT] = k.agree_limit, c.rate_consistency_limit
    C[_C_RCS] = c.rate_consistency_samples
    C[_C_GN2] = c.gyro_noise**2 + c.nav_rate_noise**2
    C[_C_KCONS] = math.sqrt(_chi2_threshold(c.rate_consistency_probability, 1))
    C[_C_PREACQ] = c.pitch_reacquire_nav_samples
    C[_C_NAV_STALE], C[_C_IMU_STALE] = c.nav_stale_s * 1e6, c.imu_stale_s * 1e6
    C[_C_G] = c.gravity
    C[_C_SOUND] = math.sqrt(GAMMA_AIR * GAS_CONSTANT_AIR * c.atmosphere.temperature)
    C[_C_TEMP], C[_C_AIR_REL], C[_C_TWO] = c.atmosphere.temperature, c.airspeed_noise_rel, 2.0
    C[_C_ELEV_RATE], C[_C_PHI_RATE] = c.elevator_rate_limit, c.phi_rate_limit
    C[_C_NOISE_DE], C[_C_NOISE_PHI] = k.actuator_noise_gates
    s_theta, s_h, s_v, s_f = c.initialised_sigma
    C[_C_INIT_SIG:_C_INIT_SIG + 4] = (s_theta**2, s_h**2, s_v**2, s_f**2)
    C[_C_STALE:_C_STALE + 5] = k.stale_us
    C[_C_GBIAS], C[_C_ABIAS] = c.gyro_bias_limit, c.accel_bias_limit
    C[_C_GAMMA], C[_C_GAS] = GAMMA_AIR, GAS_CONSTANT_AIR
    C[_C_THR:_C_THR + 7] = k.thresholds
    C[_C_GYRO_R], C[_C_NPITCH_R], C[_C_NRATE_R] = (k.gyro_R[0, 0], k.nav_pitch_R[0, 0],
                                                   k.nav_rate_R[0, 0])
    C[_C_NPOS_R], C[_C_PALT_R] = k.nav_position_R[0, 0], k.pressure_altitude_R[0, 0]
    C[_C_ACCEL_R], C[_C_VEL_R] = k.accel_R[0, 0], k.velocity_R[0, 0]
    C[_C_NREACQ] = c.accel_reacquire_samples
    C.setflags(write=False)
    return C


@njit(cache=True)
def _dl_mul(x, y):  # pragma: no cover (compiled)
    """x·y as hi + lo (Dekker's product with Veltkamp's split), as CPython 3.11's dl_mul."""
    t = x * 134217729.0
    xh = t - (t - x)
    xl = x - xh
    t = y * 134217729.0
    yh = t - (t - y)
    yl = y - yh
    p = xh * yh
    q = xh * yl + xl * yh
    z = p + q
    return z, p - z + q + xl * yl


@njit(cache=True)
def _py_hypot(a, b):  # pragma: no cover (compiled)
    """``math.hypot(a, b)`` bit for bit: CPython 3.11's vector_norm (libm's hypot, which
    numba calls, differs from it in the last bit on ~0.5 % of inputs; tested)."""
    a = abs(a)
    b = abs(b)
    if math.isinf(a) or math.isinf(b):
        return math.inf
    if math.isnan(a) or math.isnan(b):
        return math.nan
    mx = a if a >= b else b
    if mx == 0.0:
        return mx
    _, e = math.frexp(mx)
    unit = 1.0
    if e < -1023:  # subnormal: scaled to normals first, as CPython does
        unit = 2.2250738585072014e-308  # DBL_MIN
        a, b, mx = a / unit, b / unit, mx / unit
        _, e = math.frexp(mx)
    scale = math.ldexp(1.0, -e)
    csum, frac1, frac2 = 1.0, 0.0, 0.0
    for x in (a, b):
        x *= scale
        hi, lo = _dl_mul(x, x)
        s = csum + hi
        frac2 += (csum - s) + hi
        csum = s
        frac1 += lo
    h = math.sqrt(csum - 1.0 + (frac1 + frac2))
    hi, lo = _dl_mul(-h, h)
    s = csum + hi
    frac2 += (csum - s) + hi
    csum = s
    frac1 += lo
    h += (csum - 1.0 + (frac1 + frac2)) / (2.0 * h)
    return unit * (h / scale)


@njit(cache=True)
def _observe_k(I, X, s, t, inp, start, n, stuck_repeats):  # pragma: no cover (compiled)
    """:func:`_observe` of stream s (channels finite: checked by the caller)."""
    equal = I[_SNVAL + s] == n
    if equal:
        for i in range(n):
            if inp[start + i] != X[_LV + 10 * s + i]:
                equal = False
                break
    repeats = I[_SREP + s] + 1 if equal else 0
    stuck = stuck_repeats > 0 and repeats >= stuck_repeats
    I[_SLAST + s], I[_SHAS + s], I[_SNVAL + s], I[_SREP + s] = t, 1, n, repeats
    I[_SREJ + s] = I[_SSTUCK + s] = 1 if stuck else 0
    for i in range(n):
        X[_LV + 10 * s + i] = inp[start + i]


@njit(cache=True)
def _finite(inp, start, n):  # pragma: no cover (compiled)
    for i in range(n):
        if not np.isfinite(inp[start + i]):
            return False
    return True


@njit(cache=True)
def _streak(I, group, code, passes, probation):  # pragma: no cover (compiled)
    if code == 2:
        I[_STREAK + group] = 0
    elif code != 0:
        I[_STREAK + group] = min(passes + 1, probation)


@njit(cache=True)
def _r1(v):  # pragma: no cover (compiled)
    R = np.empty((1, 1))
    R[0, 0] = v
    return R


@njit(cache=True)
def _z1(v):  # pragma: no cover (compiled)
    z = np.empty(1)
    z[0] = v
    return z


@njit(cache=True)
def _frame_a_body(X0, I0, X, I, inp, has, M, C, F, u):  # pragma: no cover (compiled)
    """The pitch and specific-force parts of :func:`step` for one frame (state X0, I0 copied
    into X, I and updated there), and the flight-path model's F and u for filterpy's
    predict. Returns 0 (predict with acceleration_psd), 1 (with the coasting PSD) or -1
    (a rare branch: the caller runs :func:`step`)."""
    X[:] = X0
    I[:] = I0
    t = has[0]
    probation = int(C[_C_PROBATION])
    stuck_repeats = int(C[_C_STUCK])
    thr = C[_C_THR:_C_THR + 7]
    first = I[_FIRST] if I[_HAS_FIRST] else t
    Fp, Qp = M[0:16].reshape((4, 4)), M[16:32].reshape((4, 4))
    Ff, Qf = M[32:68].reshape((6, 6)), M[68:104].reshape((6, 6))
    # ---------------------------------------------------------------- pitch filter
    px, pP = X0[_PX:_PX + 4].copy(), X0[_PP:_PP + 16].copy().reshape((4, 4))
    theta_before = px[0]
    ginc = I0[_GINC] != 0
    gyro_usable = False
    if has[1]:
        if not _finite(inp, _IN_GYRO, 3):
            return -1
        _observe_k(I, X, 0, t, inp, _IN_GYRO, 3, stuck_repeats)
        gyro_usable = I[_SSTUCK + 0] == 0
    gyro_gated = gyro_usable and not ginc
    if not gyro_gated:
        px, pP = _compiled_predict(px, pP, Fp, Qp)
    g1 = inp[_IN_GYRO + 1]
    if gyro_usable and ginc:
        I[_STREAK + 0] = 0
        I[_SREJ + 0] = 1
    elif gyro_usable:
        passes = I[_STREAK + 0]
        code, _, px, pP = _predict_gated_update_kernel(
            px, pP, Fp, Qp, _z1(g1), _H_GYRO, _r1(C[_C_GYRO_R]), thr, passes + 1 < probation)
        _streak(I, 0, code, passes, probation)
        I[_SREJ + 0] = 1 if (code == 2 or code == 3) else 0
    gyro_refused = I0[_GREF]
    if gyro_usable:
        gyro_refused = gyro_refused + 1 if (I[_SREJ + 0] != 0 and not ginc) else 0
    pitch_lost = I0[_PLOST]
    nres = I0[_NRES]
    gyro_inconsistent = ginc
    nav_usable = False
    nav_rejected = False
    if has[2]:
        if not _finite(inp, _IN_NAV, 10):
            return -1
        _observe_k(I, X, 2, t, inp, _IN_NAV, 10, stuck_repeats)
        nav_usable = I[_SSTUCK + 2] == 0
    if nav_usable:
        n_pitch, n_rate = inp[_IN_NAV + 6], inp[_IN_NAV + 8]
        passes1, passes2 = I[_STREAK + 1], I[_STREAK + 2]
        code1, code2, px, pP = _two_gated_updates_kernel(
            px, pP, _z1(n_pitch), _H_NAV_PITCH, _r1(C[_C_NPITCH_R]), passes1 + 1 < probation,
            _z1(n_rate), _H_NAV_RATE, _r1(C[_C_NRATE_R]), passes2 + 1 < probation, thr)
        _streak(I, 1, code1, passes1, probation)
        _streak(I, 2, code2, passes2, probation)
        rate_refused = code2 == 2 or code2 == 3
        nav_rejected = code1 == 2 or code1 == 3 or rate_refused
        agree = gyro_usable and abs(g1 - px[3] - n_rate) <= C[_C_AGREE]
        pitch_lost = pitch_lost + 1 if (rate_refused and gyro_refused > 0 and agree) else 0
        if C[_C_PREACQ] != 0.0 and pitch_lost >= C[_C_PREACQ]:
            return -1
        residual = g1 - px[3] - n_rate if gyro_usable else np.nan
        if abs(residual) <= C[_C_RLIMIT]:
            rcs = int(C[_C_RCS])
            if nres < rcs:
                X[_RES + nres] = residual
                nres += 1
            else:
                for i in range(rcs - 1):
                    X[_RES + i] = X[_RES + i + 1]
                X[_RES + rcs - 1] = residual
            gyro_inconsistent = False
            if nres >= 3:
                total = 0.0
                for i in range(nres):
                    total += X[_RES + i]
                sigma = math.sqrt(C[_C_GN2] / nres + pP[3, 3])
                gyro_inconsistent = abs(total / nres) > C[_C_KCONS] * sigma
    else:
        last = I[_SLAST + 2] if I[_SHAS + 2] else first
        if t - last > C[_C_NAV_STALE]:
            nres, gyro_inconsistent = 0, False
    # ---------------------------------------------------------------- specific force
    fx, fP = X0[_FX:_FX + 6].copy(), X0[_FP:_FP + 36].copy().reshape((6, 6))
    accel_gated = False
    if has[1]:
        if not _finite(inp, _IN_ACCEL, 3):
            return -1
        _observe_k(I, X, 1, t, inp, _IN_ACCEL, 3, stuck_repeats)
        accel_gated = I[_SSTUCK + 1] == 0
    if not accel_gated:
        fx, fP = _compiled_predict(fx, fP, Ff, Qf)
    if accel_gated:
        passes = I[_STREAK + 7]
        Ra = np.zeros((3, 3))
        for i in range(3):
            Ra[i, i] = C[_C_ACCEL_R]
        code, _, fx, fP = _predict_gated_update_kernel(
            fx, fP, Ff, Qf, inp[_IN_ACCEL:_IN_ACCEL + 3].copy(), _H_ACCEL, Ra, thr,
            passes + 1 < probation)
        _streak(I, 7, code, passes, probation)
        if code == 2:  # rejected: a re-acquisition candidate
            n_cand, n_max = I[_NCAND], int(C[_C_NREACQ])
            cand = X[_RES + int(C[_C_RCS]):]
            if n_cand + 1 >= n_max:
                return -1  # the candidates' consistency test and re-acquisition: step's
            for i in range(3):
                cand[3 * n_cand + i] = inp[_IN_ACCEL + i]
            I[_NCAND] = n_cand + 1
        else:
            I[_NCAND] = 0
        if code == 1:
            I[_AUSED], I[_HAS_AUSED] = t, 1
        I[_SREJ + 1] = 1 if (code != 1 and code != 0) else 0
    elif has[1] and I[_SSTUCK + 1] != 0:
        I[_NCAND] = 0
    accel_age = t - (I[_AUSED] if I[_HAS_AUSED] else first)
    if accel_age > C[_C_IMU_STALE]:
        return -1
    # ---------------------------------------------------------------- flight-path model
    theta = px[0]
    s, c = math.sin(theta), math.cos(theta)
    a_h = fx[0] * s - fx[2] * c - C[_C_G]
    a_n = fx[0] * c + fx[2] * s
    u[0] = 0.5 * (X0[_ACC] + a_h)
    u[1] = 0.5 * (X0[_ACC + 1] + a_n)
    X[_ACC], X[_ACC + 1] = a_h, a_n
    dt, half = M[129], M[130]
    F[:, :] = M[104:129].reshape((5, 5))
    mid = 0.5 * (theta_before + theta)
    s, c = math.sin(mid), math.cos(mid)
    F[0, 3], F[0, 4] = -half * s, half * c
    F[1, 3], F[1, 4] = -dt * s, dt * c
    F[2, 3], F[2, 4] = -dt * c, -dt * s
    # commit the pitch and force filters into X, I
    X[_PX:_PX + 4] = px
    X[_PP:_PP + 16] = pP.ravel()
    X[_FX:_FX + 6] = fx
    X[_FP:_FP + 36] = fP.ravel()
    I[_GREF], I[_PLOST], I[_PREACQ], I[_REACQ] = gyro_refused, pitch_lost, 0, 0
    I[_NRES], I[_GINC] = nres, 1 if gyro_inconsistent else 0
    I[_NAVREJ] = 1 if nav_rejected else 0
    I[_T], I[_HAS_T] = t, 1
    return 0 if accel_age == 0 else 1


@njit(cache=True)
def _frame_b_body(X, I, inp, has, C, hxp, hPp, hx_out, hP_out, sc,
                  buf):  # pragma: no cover (compiled)
    """The flight-path updates, the actuators and :func:`_estimate` of one frame, after
    filterpy's predict (hxp, hPp); writes the path state into hx_out, hP_out, the estimate's
    scalars into sc and its covariance, specific force and bias into buf. Returns 0, or -1
    for a rare branch (nothing of X, I is then used)."""
    t = has[0]
    probation = int(C[_C_PROBATION])
    stuck_repeats = int(C[_C_STUCK])
    thr = C[_C_THR:_C_THR + 7]
    hx = hxp.copy()
    hP = _symmetrised(hPp)
    nav_rejected = I[_NAVREJ] != 0
    if has[2] and I[_SSTUCK + 2] == 0:
        passes1, passes2 = I[_STREAK + 3], I[_STREAK + 4]
        zv = np.empty(2)
        zv[0], zv[1] = -inp[_IN_NAV + 5], inp[_IN_NAV + 3]
        Rv = np.zeros((2, 2))
        Rv[0, 0] = Rv[1, 1] = C[_C_VEL_R]
        code1, code2, hx, hP = _two_gated_updates_kernel(
            hx, hP, _z1(-inp[_IN_NAV + 2]), _H_ALTITUDE, _r1(C[_C_NPOS_R]),
            passes1 + 1 < probation, zv, _H_VELOCITY, Rv, passes2 + 1 < probation, thr)
        _streak(I, 3, code1, passes1, probation)
        _streak(I, 4, code2, passes2, probation)
        nav_rejected = nav_rejected or code1 == 2 or code1 == 3 or code2 == 2 or code2 == 3
    if has[2]:
        I[_SREJ + 2] = 1 if (nav_rejected or I[_SSTUCK + 2] != 0) else 0
    # ---------------------------------------------------------------- air data
    if has[3]:
        if not _finite(inp, _IN_AIR, 4):
            return -1
        _observe_k(I, X, 3, t, inp, _IN_AIR, 3, stuck_repeats)
        if I[_SSTUCK + 3] == 0:
            passes = I[_STREAK + 5]
            code, _, hx, hP = _gated_update_kernel(
                hx, hP, _z1(inp[_IN_AIR + 3]), _H_ALTITUDE, _r1(C[_C_PALT_R]), thr,
                passes + 1 < probation)
            _streak(I, 5, code, passes, probation)
            air_rejected = code == 2 or code == 3
            # _airspeed_measurement and airspeed_from_air_data
            speed = _py_hypot(hx[1], hx[2])
            p, qc, temperature = inp[_IN_AIR], inp[_IN_AIR + 1], inp[_IN_AIR + 2]
            if not (p > 0.0 and qc > 0.0):
                return -1
            if not temperature > 0.0:
                temperature = C[_C_TEMP]
            ratio = (p + qc) / p
            guess = speed / C[_C_SOUND] if speed > 0.0 else np.nan
            if not (np.isfinite(guess) and guess > 1.0):
                guess = max(math.sqrt(ratio / PITOT_RATIO_PER_MACH2), 1.0)
            m, mcode = _mach_newton(ratio, guess, 6)
            if mcode != 0:
                return -1
            v_air = m * math.sqrt(C[_C_GAMMA] * C[_C_GAS] * temperature)
            if not np.isfinite(v_air):
                return -1
            R = (C[_C_AIR_REL] * v_air) ** C[_C_TWO]  # libm pow, as Python's x**2
            if not (speed > 0.0 and math.sqrt(hP[1, 1] + hP[2, 2]) < 0.1 * speed):
                return -1  # first fix: step's path
            H = np.zeros((1, 5))
            H[0, 1], H[0, 2] = hx[1] / speed, hx[2] / speed
            passes = I[_STREAK + 6]
            code, _, hx, hP = _gated_update_kernel(hx, hP, _z1(v_air), H, _r1(R), thr,
                                                   passes + 1 < probation)
            _streak(I, 6, code, passes, probation)
            air_rejected = air_rejected or code == 2 or code == 3
            I[_SREJ + 3] = 1 if air_rejected else 0
    # ---------------------------------------------------------------- actuators
    if has[4]:
        if not _finite(inp, _IN_ACT, 2):
            return -1
        _observe_k(I, X, 4, t, inp, _IN_ACT, 2, stuck_repeats)
        if I[_SSTUCK + 4] == 0:
            de, ph = inp[_IN_ACT], inp[_IN_ACT + 1]
            if I[_HAS_ACT_T] == 0:
                X[_ELEV], X[_PHI], I[_ACT_T], I[_HAS_ACT_T] = de, ph, t, 1
                I[_SREJ + 4] = 0
            else:
                elapsed = (t - I[_ACT_T]) * 1e-6
                ok_de = abs(de - X[_ELEV]) <= C[_C_ELEV_RATE] * elapsed + C[_C_NOISE_DE]
                ok_phi = abs(ph - X[_PHI]) <= C[_C_PHI_RATE] * elapsed + C[_C_NOISE_PHI]
                if ok_de and ok_phi:
                    X[_ELEV], X[_PHI], I[_ACT_T] = de, ph, t
                    I[_SREJ + 4] = 0
                else:
                    I[_SREJ + 4] = 1
    hx_out[:] = hx
    hP_out[:, :] = hP
    # ---------------------------------------------------------------- convergence, estimate
    pP = X[_PP:_PP + 16].reshape((4, 4))
    fP = X[_FP:_FP + 36].reshape((6, 6))
    if I[_INIT] == 0:
        if (pP[0, 0] <= C[_C_INIT_SIG] and hP[0, 0] <= C[_C_INIT_SIG + 1]
                and max(hP[1, 1], hP[2, 2]) <= C[_C_INIT_SIG + 2]
                and max(fP[0, 0], fP[2, 2]) <= C[_C_INIT_SIG + 3]):
            I[_INIT] = 1
    theta, q, qdot, bq = X[_PX], X[_PX + 1], X[_PX + 2], X[_PX + 3]
    h, hdot, vn, bx, bz = hx[0], hx[1], hx[2], hx[3], hx[4]
    speed = _py_hypot(hdot, vn)
    gamma = math.atan2(hdot, vn) if speed > 0.0 else 0.0
    v2 = max(speed * speed, 1e-12)
    dg_hdot, dg_vn = vn / v2, -hdot / v2
    ds = max(speed, 1e-6)
    cov = _output_covariance(_J_CONSTANT, pP, hP, hdot / ds, vn / ds, dg_hdot, dg_vn)
    buf[:49] = cov.ravel()
    first = I[_FIRST] if I[_HAS_FIRST] else t
    flags = 0
    for i in range(5):
        last = I[_SLAST + i] if I[_SHAS + i] else first
        if t - last > C[_C_STALE + i]:
            flags |= 1 << (10 + i)
            continue
        if I[_SREJ + i]:
            flags |= 1 << i
        if I[_SSTUCK + i]:
            flags |= 1 << (5 + i)
    if abs(bq) > C[_C_GBIAS]:
        flags |= 1 << 16
    if _py_hypot(bx, bz) > C[_C_ABIAS]:
        flags |= 1 << 17
    if I[_INIT] == 0:
        flags |= 1 << 18
    buf[49], buf[50], buf[51] = X[_FX] - bx, X[_FX + 1] - 0.0, X[_FX + 2] - bz
    buf[52], buf[53], buf[54] = bx, 0.0, bz
    sc[0], sc[1], sc[2], sc[3], sc[4], sc[5] = h, speed, theta - gamma, theta, q, qdot
    sc[6], sc[7], sc[8], sc[9], sc[10], sc[11] = gamma, hdot, X[_ELEV], X[_PHI], bq, flags
    return 0


# The kernels' arguments, packed: a numba call costs ~0.4 µs per array argument (typing and
# unboxing; 21 arrays a frame otherwise), so every persistent array is a view of one float
# workspace W or one int workspace J, whose header gives the offsets (J[0]: the current
# state buffer, 0 or 1).
(_J_CUR, _J_NX, _J_INP, _J_C, _J_M, _J_F, _J_U, _J_HX, _J_HP, _J_SC) = range(10)
_J_I, _N_M = 16, 131  # J: the two int state buffers from _J_I, then the has-flags


@njit(cache=True)
def _frame_a(W, J):  # pragma: no cover (compiled)
    """:func:`_frame_a_body` on the views of the workspaces."""
    cur, nx = J[_J_CUR], J[_J_NX]
    nxt = 1 - cur
    return _frame_a_body(
        W[cur * nx:cur * nx + nx], J[_J_I + cur * _NI:_J_I + cur * _NI + _NI],
        W[nxt * nx:nxt * nx + nx], J[_J_I + nxt * _NI:_J_I + nxt * _NI + _NI],
        W[J[_J_INP]:J[_J_INP] + _N_IN], J[_J_I + 2 * _NI:_J_I + 2 * _NI + 5],
        W[J[_J_M]:J[_J_M] + _N_M], W[J[_J_C]:J[_J_C] + _N_C],
        W[J[_J_F]:J[_J_F] + 25].reshape((5, 5)), W[J[_J_U]:J[_J_U] + 2])


@njit(cache=True)
def _frame_b(W, J, hxp, hPp, buf):  # pragma: no cover (compiled)
    """:func:`_frame_b_body` on the views of the workspaces (the next buffers)."""
    nx = J[_J_NX]
    nxt = 1 - J[_J_CUR]
    hx = J[_J_HX] + 5 * nxt
    hP = J[_J_HP] + 25 * nxt
    return _frame_b_body(
        W[nxt * nx:nxt * nx + nx], J[_J_I + nxt * _NI:_J_I + nxt * _NI + _NI],
        W[J[_J_INP]:J[_J_INP] + _N_IN], J[_J_I + 2 * _NI:_J_I + 2 * _NI + 5],
        W[J[_J_C]:J[_J_C] + _N_C], hxp, hPp, W[hx:hx + 5], W[hP:hP + 25].reshape((5, 5)),
        W[J[_J_SC]:J[_J_SC] + 12], buf)


class _FastPath:
    """The array-backed state of :class:`Estimator` and the calls of one frame (see above)."""

    def __init__(self, config: EstimatorConfig):
        self.config = config
        self.k = _constants(config)
        # ... the rate residuals, then the accelerometer re-acquisition candidates
        self.n_res, self.n_cand = config.rate_consistency_samples, config.accel_reacquire_samples
        n_x = _RES + self.n_res + 3 * self.n_cand
        n_x += n_x % 2  # (every view 16-byte aligned, as a fresh array)
        offsets = {}
        size = 2 * n_x
        for name, n in (("inp", _N_IN), ("C", _N_C), ("M", _N_M), ("F", 25), ("u", 2),
                        ("hx", 10), ("hP", 50), ("sc", 12)):
            offsets[name] = size
            size += n + n % 2
        self.W = W = np.zeros(size)
        self.J = J = np.zeros(_J_I + 2 * _NI + 5, np.int64)
        J[_J_NX] = n_x
        for slot, name in ((_J_INP, "inp"), (_J_C, "C"), (_J_M, "M"), (_J_F, "F"),
                           (_J_U, "u"), (_J_HX, "hx"), (_J_HP, "hP"), (_J_SC, "sc")):
            J[slot] = offsets[name]

        def view(name, n):
            return W[offsets[name]:offsets[name] + n]

        self.X = [W[:n_x], W[n_x:2 * n_x]]  # current and next (swapped per frame)
        self.I = [J[_J_I:_J_I + _NI], J[_J_I + _NI:_J_I + 2 * _NI]]
        self.hx = [view("hx", 10)[:5], view("hx", 10)[5:]]
        self.hP = [view("hP", 50)[:25].reshape(5, 5), view("hP", 50)[25:].reshape(5, 5)]
        self.cur = 0
        self.t_us: int | None = None
        self.inp = view("inp", _N_IN)
        self.has = J[_J_I + 2 * _NI:]
        self.C = view("C", _N_C)
        self.C[:] = _fast_constants(config, self.k)
        self.M = view("M", _N_M)
        self.F = view("F", 25).reshape(5, 5)
        self.u = view("u", 2)
        self.sc = view("sc", 12)
        self._models: dict[float, tuple] = {}
        self._dt: float | None = None  # the dt whose model is in M
        self._paths: dict = {}

    def model(self, dt: float):
        """(M, {0: (Q, B), 1: (Q, B)}) for ``dt``: the pitch and force models of
        :meth:`_Constants.models`, the θ-free flight-path F and its B, Q per PSD."""
        m = self._models.get(dt)
        if m is None:
            if len(self._models) >= 16:
                self._models.clear()
            c = self.config
            Fp, Qp, Ff, Qf = self.k.models(dt)
            paths = {}
            for code, psd in ((0, c.acceleration_psd), (1, c.acceleration_psd_coasting)):
                F0, B, Q = self.k.flight_path_model(dt, 0.0, psd)
                paths[code] = (Q, B)
            F0, _, _ = flight_path_model(dt, 0.0, c, c.acceleration_psd)
            M = np.concatenate([Fp.ravel(), Qp.ravel(), Ff.ravel(), Qf.ravel(), F0.ravel(),
                                [dt, 0.5 * dt * dt]])
            m = self._models[dt] = (M, paths)
        return m

    # -- conversions (the frozen EstimatorState of step and back)
    def thaw(self, s: EstimatorState) -> None:
        X, I = self.X[self.cur], self.I[self.cur]
        X[:] = 0.0
        I[:] = 0
        X[_PX:_PX + 4], X[_PP:_PP + 16] = s.pitch_x, s.pitch_P.ravel()
        X[_FX:_FX + 6], X[_FP:_FP + 36] = s.force_x, s.force_P.ravel()
        self.hx[self.cur][:], self.hP[self.cur][:, :] = s.path_x, s.path_P
        X[_ACC:_ACC + 2] = s.acceleration
        X[_ELEV], X[_PHI] = s.elevator, s.phi
        X[_RES:_RES + len(s.rate_residuals)] = s.rate_residuals
        for slot, has, value in ((_T, _HAS_T, s.t_us), (_FIRST, _HAS_FIRST, s.first_t_us),
                                 (_AUSED, _HAS_AUSED, s.accel_used_t_us),
                                 (_ACT_T, _HAS_ACT_T, s.actuator_t_us)):
            I[slot], I[has] = (0, 0) if value is None else (value, 1)
        I[_STREAK:_STREAK + 8] = s.streaks
        for i, st in enumerate(s.streams):
            I[_SLAST + i], I[_SHAS + i] = (0, 0) if st.last_t_us is None else (st.last_t_us, 1)
            I[_SREP + i], I[_SREJ + i], I[_SSTUCK + i] = st.repeats, st.rejected, st.stuck
            if st.last_value is None:
                I[_SNVAL + i] = -1
            else:
                I[_SNVAL + i] = len(st.last_value)
                X[_LV + 10 * i:_LV + 10 * i + len(st.last_value)] = st.last_value
        I[_GINC], I[_INIT], I[_REACQ] = s.gyro_inconsistent, s.initialised, s.reacquired
        I[_GREF], I[_PLOST], I[_PREACQ] = s.gyro_refused, s.pitch_lost, s.pitch_reacquired
        I[_NRES], I[_NCAND] = len(s.rate_residuals), len(s.accel_candidates)
        start = _RES + self.n_res
        for i, candidate in enumerate(s.accel_candidates):
            X[start + 3 * i:start + 3 * i + 3] = candidate
        self.t_us = s.t_us

    def freeze(self) -> EstimatorState:
        X, I = self.X[self.cur], self.I[self.cur].tolist()

        start = _RES + self.n_res

        def opt(slot, has):
            return I[slot] if I[has] else None

        streams = []
        for i in range(5):
            n = I[_SNVAL + i]
            streams.append(StreamStatus(
                last_t_us=opt(_SLAST + i, _SHAS + i),
                last_value=None if n < 0 else tuple(X[_LV + 10 * i:_LV + 10 * i + n].tolist()),
                repeats=I[_SREP + i], rejected=bool(I[_SREJ + i]), stuck=bool(I[_SSTUCK + i])))
        return EstimatorState(
            t_us=opt(_T, _HAS_T), first_t_us=opt(_FIRST, _HAS_FIRST),
            pitch_x=X[_PX:_PX + 4].copy(), pitch_P=X[_PP:_PP + 16].reshape(4, 4).copy(),
            path_x=self.hx[self.cur].copy(), path_P=self.hP[self.cur].copy(),
            force_x=X[_FX:_FX + 6].copy(), force_P=X[_FP:_FP + 36].reshape(6, 6).copy(),
            acceleration=X[_ACC:_ACC + 2].copy(), streams=tuple(streams),
            streaks=tuple(I[_STREAK:_STREAK + 8]),
            accel_candidates=tuple(X[start + 3 * i:start + 3 * i + 3].copy()
                                   for i in range(I[_NCAND])),
            accel_used_t_us=opt(_AUSED, _HAS_AUSED),
            rate_residuals=tuple(X[_RES:_RES + I[_NRES]].tolist()),
            gyro_inconsistent=bool(I[_GINC]), initialised=bool(I[_INIT]),
            elevator=float(X[_ELEV]), phi=float(X[_PHI]), actuator_t_us=opt(_ACT_T, _HAS_ACT_T),
            reacquired=bool(I[_REACQ]), gyro_refused=I[_GREF], pitch_lost=I[_PLOST],
            pitch_reacquired=bool(I[_PREACQ]))

    def update(self, frame: SensorFrame) -> Estimate | None:
        """The estimate of ``frame`` by the kernels, or None when :func:`step` must run it
        (the state is then unchanged)."""
        t = int(frame.t_us)
        if self.t_us is None or t <= self.t_us:
            return None
        inp, has = self.inp, self.has
        has[0] = t
        imu, nav, air, act = frame.imu, frame.nav, frame.air, frame.actuators
        if imu is None:
            has[1] = 0
        else:
            has[1] = 1
            inp[0:3] = imu.rate_b
            inp[3:6] = imu.specific_force_b
        if nav is None:
            has[2] = 0
        else:
            has[2] = 1
            inp[6:9] = nav.position_ned
            inp[9:12] = nav.velocity_ned
            inp[12] = nav.pitch
            inp[13:16] = nav.rate_b
        if air is None:
            has[3] = 0
        else:
            p, qc, temp = air.static_pressure, air.pitot_minus_static, air.temperature
            if not (isinstance(p, float) and isinstance(qc, float) and isinstance(temp, float)):
                return None  # (airspeed_from_air_data computes in the values' own type)
            has[3] = 1
            inp[16], inp[17], inp[18], inp[19] = p, qc, temp, air.pressure_altitude
        if act is None:
            has[4] = 0
        else:
            has[4] = 1
            inp[20], inp[21] = act.elevator, act.phi
        dt = (t - self.t_us) * 1e-6
        if dt != self._dt:
            M, self._paths = self.model(dt)
            self.M[:] = M
            self._dt = dt
        cur = self.cur
        code = _frame_a(self.W, self.J)
        if code < 0:
            return None
        Q, B = self._paths[code]
        hx, hP = kf_predict(self.hx[cur], self.hP[cur], self.F, Q, u=self.u, B=B)
        buf = np.empty(55)
        if _frame_b(self.W, self.J, hx, hP, buf):
            return None
        self.cur = self.J[_J_CUR] = 1 - cur
        sc = self.sc
        self.t_us = t
        h, V, alpha, theta, q, qdot, gamma, hdot, elevator, phi, bq, bits = sc.tolist()
        bits = int(bits)
        flag = _FLAGS.get(bits)
        if flag is None:
            flag = _FLAGS[bits] = EstimateFlag(bits)
        return _frozen(
            Estimate, t_us=t, h=h, V=V, alpha=alpha, theta=theta, q=q, qdot=qdot, gamma=gamma,
            hdot=hdot, specific_force_b=buf[49:52], elevator=elevator, phi=phi,
            covariance=buf[:49].reshape(7, 7), flags=flag, gyro_bias=bq,
            accel_bias_b=buf[52:55])


# --------------------------------------------------------------------------- class wrapper


_kernels_loaded = False


def _load_kernels() -> None:
    """Call each compiled kernel once on small arrays of the kinds :func:`step` passes
    (writeable or read-only, as the signatures numba records in a flight): numba loads each
    kernel's code from its on-disk cache at its first call (~7 kernels, ~45 ms measured in the
    first two frames of a flight), so it is done here, once a process, when an estimator is
    built, rather than in the frames of a flight (in realtime it made the first frames' answers
    late)."""
    global _kernels_loaded
    if _kernels_loaded:
        return
    _kernels_loaded = True

    def ro(a):
        a = np.array(a, dtype=float)
        a.setflags(write=False)
        return a

    x, P, z, H = np.zeros(2), np.eye(2), np.zeros(1), np.array([[1.0, 0.0]])
    thresholds = ro([0.0, 9.0, 12.0])
    for R in (ro([[1.0]]), np.array([[1.0]])):
        _gated_update_kernel(x, P, z, H, R, thresholds, False)
    _predict_gated_update_kernel(x, P, ro(np.eye(2)), ro(np.eye(2)), z, H, ro([[1.0]]),
                                 thresholds, False)
    _compiled_predict(x, P, ro(np.eye(2)), ro(np.eye(2)))
    _two_gated_updates_kernel(x, P, z, H, ro([[1.0]]), False, z, H, ro([[1.0]]), False,
                              thresholds)
    _symmetrised(np.eye(2))
    _mach_newton(20.0, 5.0, 2)
    _output_covariance(_J_CONSTANT, np.eye(4), np.eye(5), 0.0, 0.0, 0.0, 0.0)
    # the frame kernels, with the argument kinds of _FastPath.update (an empty frame)
    fast = _FastPath(_default_config())
    fast.M[:] = fast.model(0.004)[0]
    fast.has[0] = 4000
    _frame_a(fast.W, fast.J)
    _frame_b(fast.W, fast.J, np.zeros(5), np.eye(5), np.empty(55))


class Estimator:
    """Stateful wrapper of :func:`step`: ``estimate = estimator.update(frame)``, computed by
    the compiled frame path (:class:`_FastPath`; :func:`step` for its rare branches)."""

    def __init__(self, config: EstimatorConfig | None = None):
        _load_kernels()
        self.config = config if config is not None else EstimatorConfig()
        self._fast = _FastPath(self.config)
        self.state = initial_state(self.config)
        self.estimate: Estimate | None = None

    @property
    def state(self) -> EstimatorState:
        """The :class:`EstimatorState` after the last frame (built from the compiled path's
        arrays on each access: a snapshot, not a live view)."""
        return self._fast.freeze()

    @state.setter
    def state(self, state: EstimatorState) -> None:
        self._fast.thaw(state)

    def update(self, frame: SensorFrame) -> Estimate:
        """Fuse one frame and return the estimate at its time: :func:`step`'s numbers, by
        the compiled frame path, or by :func:`step` itself for the rare branches."""
        estimate = self._fast.update(frame)
        if estimate is None:
            self.state, estimate = step(self.state, frame, self.config)
        self.estimate = estimate
        return estimate

    def reset(self) -> None:
        """Back to the prior."""
        self.state = initial_state(self.config)
        self.estimate = None
