"""The candidate-effect library and the stepwise selection of ``hfv analyze`` (DESIGN §5).

No I/O: arrays in, selection out. The vocabulary of effect names, what each regressor is and
the units of its coefficient are documented in docs/effects.md; :data:`CANDIDATES` is that
table in code.

Selection, per channel (C_L, C_D, C_M), on the training samples only:

1. fit the current model (the declared terms, then each added effect) by least squares;
2. for every candidate not yet in the model, the statistic of adding it: the partial F of
   the model with it against the model without it, computed after prewhitening both by an
   autoregressive model of the residual (feasible generalised least squares,
   :func:`prewhitened_f`; the AR order by BIC, at most ``AR_MAX_ORDER``, fitted within the
   training runs under the alternative). The residuals of a closed-loop flight are colored
   (C_M's is blue from the differentiated Q̇, C_D's red); the plain partial F, which
   assumes they are white, rejected 46 % at its 5 % level on synthetic AR noise of that
   kind (tests/test_prewhitening.py; the prewhitened F 4.75 %). For an oscillator (two
   columns) F is over 2. The
   elevator delay is one property of the actuator, screened jointly over every channel
   with a δe term: one τ on the grid, minimising Σ_c RSS_c(τ)/s²_c (each channel's own
   residual variance), F = Σ_c F_c, F_c the prewhitened F of the delayed model against
   the undelayed one in channel c; it is reported in each of those channels with the same
   τ. The coefficients and their σ are those of ordinary least squares, σ from the
   colored-residual covariance (X'X)⁻¹ X'ΩX (X'X)⁻¹ (Newey–West, Bartlett weights over
   ``HAC_LAGS`` samples; Morelli's correction in SIDPAC);
3. all channels compete on one scale: among the candidates with F > ``F_THRESHOLD``, the one
   that lowers Σ_c PSE_c/σ²_max,c most (PSE = RSS/N + σ²_max·p/N, σ²_max: residual variance
   of the channel's declared model; the shared τ is one parameter) is added, if that drops;
   otherwise selection stops. τ is profiled again after every step (a nonlinear
   parameter), and an earlier effect whose current statistic is no longer above the
   threshold is taken out (backward step). Then every remaining candidate is screened again;
4. exchange: each added effect is dropped in turn and the selection rerun without it; the
   result replaces the model if its criterion Σ_c RSS_c/(N σ²_max,c) + p/N is lower.

Collinear candidates (a delay and q̂, q̂ and α̇ share most of their signal) are thus decided
by the criterion, never by the order of the library or of entry. Measured with the earlier
Newey–West F (delay 30 ms + C_M,q = −1000, seed 3): forward alone took q̂ in C_L (F 51)
before the delay, whose C_M evidence was negative (χ² −12) until q̂ entered C_M; the
exchange step gives the delay in C_L, C_D, C_M (0.024 s) and q̂ −899 in C_M (the same with
the prewhitened F). Ranking by the Newey–West F instead was measured to pick α̇·c̄/(2V)
over q̂ on a flight with pure pitch damping (F 670 vs 575, although q̂ fits better: RSS
4.49e-3 vs 4.60e-3).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy import linalg, signal, stats

from onboard.twin import MAX_ELEVATOR_DELAY_S, ModelStructure, Samples, Term

#: Threshold of the prewhitened partial F, calibrated on flights without a hidden effect:
#: the 99th percentile of the largest F of any candidate, first screening, per flight (the
#: family-wise statistic, over every channel, the delay grid and the oscillator's frequency
#: search), over 120 no-effect flights (tools/false_positives.py, seeds 1–60, small step and
#: manoeuvre): median 9.0, 90 % 16.6, 95 % 20.8, largest 28.2, 1 of 120 above 25. The
#: nominal F(1, 400) of one test would put p ≈ 1e-6 here; our reading of the heavier tail
#: (not measured): slow estimation errors of a 12 s flight, which a noise model fitted on
#: 2 s runs cannot tell from a slow regressor. SIDPAC's default F_in is 4 with white
#: residuals. Validation on seeds 61–120:
#: docs/effects.md "False positives".
F_THRESHOLD = 25.0
#: Lags of the Newey–West colored-residual covariance (samples at 50 Hz: 1 s).
HAC_LAGS = 50
#: The unit of ``ChannelModel.delay_frames``, s (the plant's 4 ms frame). The delay is a
#: continuous parameter (issue 14.2): its start is the best of the whole frames
#: :data:`DELAY_FRAMES`, refined between frames by a bounded 1-D minimisation
#: (:func:`_minimise_delay`), δe taken between frames by a spline (analyze.DelayedElevator).
FRAME_S = 0.004
#: Whole-frame starts of the delay search, frames of ``FRAME_S`` (4 … 100 ms).
DELAY_FRAMES = tuple(range(1, 26))
#: The largest delay searched, s.
MAX_DELAY_S = max(DELAY_FRAMES) * FRAME_S
#: The shortest delay fitted, frames (1 ms; 0 means no delay).
MIN_DELAY_FRAMES = 0.25
#: Tolerance of the delay's minimisation, frames (0.4 µs, far below any σ measured).
DELAY_XTOL_FRAMES = 1e-4
#: Band searched for a structural-mode peak in the residual spectrum, Hz (above the
#: short-period and excitation band, below the 50 Hz Nyquist's 25 Hz).
OSCILLATOR_BAND_HZ = (1.5, 20.0)
#: Zero-phase low-pass (Hz, 4th-order Butterworth, forward and back) of the input of the
#: rebuilt modal coordinate (:func:`modal_coordinate`): the lightly damped mode amplifies the
#: noise of the estimated Q̇ near its frequency (measured, C_M,η1 = 5: 2.16 ± 0.39 unfiltered,
#: 4.59 ± 0.16 at 1 Hz, 4.50 ± 0.16 at 1.5 Hz); 1.5 Hz was kept for C_M,η1 = 0.5, where the
#: held-out C_M error fell on seeds 1–4 (at 1 Hz it rose on seed 4). Below it the elastic
#: moment is quasi-static and carries most of its signal (docs/effects.md "Elastic-mode
#: moment").
MODAL_LOWPASS_HZ = 1.5
#: Largest order of the autoregressive noise model with which the residual is prewhitened
#: before a candidate is tested (:func:`prewhitened_f`), samples at 50 Hz (0.2 s).
AR_MAX_ORDER = 10
#: Welch segment length, samples.
WELCH_NPERSEG = 256
#: Ljung–Box lags.
WHITENESS_LAGS = 20
#: Candidates left out of the default screening (``select(..., exclude=())`` enables them):
#: α̇·c̄/(2V) was measured to enter together with q̂ with large opposite coefficients
#: (≈ −γ̇, an artefact of this α̇, the gradient of the averaged α) on flights with pitch
#: damping or an elevator delay, and to move the q̂ estimate from −1015 to −6921 (truth −1000).
DEFAULT_EXCLUDED = ("alphadot_hat",)


@dataclass(frozen=True)
class Candidate:
    """One kind of effect. ``kind``: 'term' (one linear regressor), 'delay', 'oscillator',
    'bias' (a sensor bias, reported under ``sensors``). ``twin_term``: the onboard.twin
    VOCABULARY name the effect maps to, or None (a 'delay' becomes the structure's
    ``elevator_delay_s`` instead). ``channels``: where it is offered."""

    name: str
    kind: str
    description: str
    unit: str
    channels: tuple[str, ...] = ("CL", "CD", "CM")
    twin_term: str | None = None
    column: Callable | None = None  # (data, samples) -> (n,)
    sensor: str | None = None
    scale: float = 1.0  # coefficient as reported = scale × coefficient of the column


def _term_column(name):
    return lambda data, s: Term(name).column(s)


def _bias_column(data, s):
    # a specific-force bias b (ft/s²) shifts C_L by −m b_z cos α/(q̄S), C_D by −m b_x cos α/(q̄S)
    return -data["mass"] * np.cos(s.alpha) / (data["qbar"] * data["area"])


FT_TO_M = 0.3048

CANDIDATES: tuple[Candidate, ...] = (
    Candidate("one", "term", "constant", "–", twin_term="one", column=_term_column("one")),
    Candidate("alpha", "term", "α", "1/rad", twin_term="alpha", column=_term_column("alpha")),
    Candidate("alpha2", "term", "α²", "1/rad²", twin_term="alpha2",
              column=_term_column("alpha2")),
    Candidate("alpha3", "term", "α³", "1/rad³", twin_term="alpha3",
              column=_term_column("alpha3")),
    Candidate("de", "term", "δe", "1/rad", twin_term="de", column=_term_column("de")),
    Candidate("de2", "term", "δe²", "1/rad²", twin_term="de2", column=_term_column("de2")),
    Candidate("de3", "term", "δe³", "1/rad³", twin_term="de3", column=_term_column("de3")),
    Candidate("alpha_de", "term", "α·δe", "1/rad²", twin_term="alpha_de",
              column=_term_column("alpha_de")),
    Candidate("qhat", "term", "q̂ = Q·c̄/(2V)", "–", twin_term="qhat",
              column=lambda d, s: d["qhat"]),
    Candidate("alphadot_hat", "term", "α̇·c̄/(2V)", "–",
              column=lambda d, s: d["alphadot_hat"]),
    Candidate("mach", "term", "Mach number", "–", twin_term="mach",
              column=lambda d, s: d["mach"]),
    Candidate("qbar", "term", "dynamic pressure q̄ / 1000 psf", "per 1000 psf", twin_term="qbar",
              column=lambda d, s: d["qbar"] / 1000.0),
    Candidate("eta1", "term", "η̂1: first bending mode rebuilt from α, Q̇ (modal_coordinate)",
              "1/[η]", channels=("CM",), column=lambda d, s: d["eta1_hat"]),
    Candidate("elevator_delay", "delay", "δe-terms at δe(t − τ)", "s"),
    Candidate("oscillator", "oscillator", "a·sin(2πft) + b·cos(2πft) at a residual peak",
              "amplitude (coefficient units)"),
    # Accelerometer biases in the aerodynamic residual: kept in the vocabulary but offered to
    # no channel (channels=()): measured not separable from C^0 (the column varies by 1e-3 of
    # its mean; a 1 ft/s² z bias left in C_L scored F 5.2, 6.3 without it) and numerically
    # ill-posed next to `qbar` (1/q̄ ≈ linear in q̄: F 4.3e5 on a cubic-lift flight, refused
    # only by the PSE). Constant sensor biases are tested on the estimator's bias states
    # instead (ground/analysis/sensor_bias.py, docs/effects.md "Sensor biases").
    Candidate("accel_bias_z", "bias", "accelerometer z bias: −m cos α/(q̄S) in C_L", "m/s²",
              channels=(), column=_bias_column, sensor="accelerometer", scale=FT_TO_M),
    Candidate("accel_bias_x", "bias", "accelerometer x bias: −m cos α/(q̄S) in C_D", "m/s²",
              channels=(), column=_bias_column, sensor="accelerometer", scale=FT_TO_M),
)
BY_NAME = {c.name: c for c in CANDIDATES}
DE_TERMS = ("de", "de2", "de3", "alpha_de")


def modal_coordinate(t, alpha, qdot, vehicle, lowpass_hz: float = MODAL_LOWPASS_HZ):
    """η1 rebuilt from measured data through the published first bending mode.

    Eliminating the aerodynamic moment between the ψ-coupled equations (hil.dynamics) gives,
    exactly for any moment (so for any hidden term in it, and with the coupling to mode 2
    left in ψ1ψ2/Iyy·η̈2, neglected here: 1.6 % of the pitch coupling, assumed values):

        (1 − ψ1²/Iyy) η̈1 + 2ζ1ω1 η̇1 + ω1² η1 = N1(α) − ψ1 Q̇

    driven here by the estimated α and Q̇ (``t`` s, ``alpha`` rad, ``qdot`` rad/s², one per
    frame), low-passed at ``lowpass_hz`` (zero phase), and integrated from rest at the
    quasi-static value on a uniform grid of the median frame spacing. Returns η1 per frame
    ([η] of hil.parameters.FlexibleModes, whose values are ASSUMED)."""
    t = np.asarray(t, float)
    fl, iyy = vehicle.flex, vehicle.mass.pitch_inertia
    u = (fl.N1_alpha2 * np.asarray(alpha) ** 2 + fl.N1_alpha * np.asarray(alpha) + fl.N1_0
         - fl.psi1 * np.asarray(qdot))
    dt = float(np.median(np.diff(t)))
    grid = t[0] + dt * np.arange(int(round((t[-1] - t[0]) / dt)) + 1)
    ug = np.interp(grid, t, u)
    if lowpass_hz:
        b, a = signal.butter(4, lowpass_hz, fs=1.0 / dt)
        ug = signal.filtfilt(b, a, ug)
    m = 1.0 - fl.psi1**2 / iyy
    num, den, _ = signal.cont2discrete(([1.0], [m, 2 * fl.zeta1 * fl.omega1, fl.omega1**2]),
                                       dt, method="bilinear")
    num = np.ravel(num)
    eta0 = ug[0] / fl.omega1**2
    zi = signal.lfiltic(num, den, [eta0, eta0], [ug[0], ug[0]])
    eta, _ = signal.lfilter(num, den, ug, zi=zi)
    return np.interp(t, grid, eta)


# ------------------------------------------------------------------------------ statistics


def hac_covariance(x: np.ndarray, e: np.ndarray, lags: int = HAC_LAGS) -> np.ndarray:
    """(X'X)⁻¹ Ω (X'X)⁻¹, Ω = Σ_l w_l Σ_t x_t e_t e_{t−l} x_{t−l}', Bartlett w_l = 1 − l/(L+1)."""
    scale = np.linalg.norm(x, axis=0)
    scale[scale == 0.0] = 1.0
    x = x / scale  # unit-norm columns: α³ next to 1 would otherwise be lost to round-off
    xe = x * e[:, None]
    omega = xe.T @ xe
    for lag in range(1, min(lags, len(e) - 1) + 1):
        w = 1.0 - lag / (lags + 1.0)
        g = xe[lag:].T @ xe[:-lag]
        omega += w * (g + g.T)
    # (X'X)⁻¹ = R⁻¹R⁻ᵀ from X = QR. Not a pseudo-inverse: pinv drops nearly collinear
    # directions and gives them zero variance, i.e. a huge F (measured: C_D δe³ with δe
    # spanning 1°, F 8298 against a white-noise F of 1.55). A numerically singular design
    # gives infinite variances instead, so its candidate is refused.
    r = np.linalg.qr(x, mode="r")
    d = np.abs(np.diag(r))
    if d.size == 0 or d.min() <= 1e-10 * d.max():
        return np.full((x.shape[1], x.shape[1]), np.inf)
    r_inv = linalg.solve_triangular(r, np.eye(r.shape[0]))
    inv = r_inv @ r_inv.T
    return (inv @ omega @ inv) / np.outer(scale, scale)


def training_segments(t: np.ndarray) -> list[slice]:
    """Runs of evenly spaced samples in ``t`` (the training samples: gaps where blocks are
    held out or saturated): a break wherever the spacing exceeds 1.5 × the median."""
    t = np.asarray(t, float)
    if len(t) < 2:
        return [slice(0, len(t))]
    breaks = np.flatnonzero(np.diff(t) > 1.5 * float(np.median(np.diff(t)))) + 1
    edges = [0, *breaks.tolist(), len(t)]
    return [slice(a, b) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]


def _lagged(v: np.ndarray, segments: list[slice], order: int):
    """Rows k ≥ ``order`` of every segment: (v_k, [v_{k−1} … v_{k−order}])."""
    start = order
    cur, lags = [], []
    for seg in segments:
        x = v[seg]
        if len(x) <= start:
            continue
        cur.append(x[start:])
        lags.append(np.stack([x[start - j: len(x) - j] for j in range(1, order + 1)], axis=1)
                    if order else np.zeros((len(x) - start, 0) + x.shape[1:]))
    if not cur:
        return np.zeros((0,) + v.shape[1:]), np.zeros((0, order) + v.shape[1:])
    return np.concatenate(cur), np.concatenate(lags)


def ar_noise_model(r: np.ndarray, segments: list[slice],
                   max_order: int = AR_MAX_ORDER) -> np.ndarray:
    """Coefficients a of the autoregressive model r_k = Σ_j a_j r_{k−j} + w_k of a residual,
    by least squares within the segments, the order 0…``max_order`` by BIC (every order
    scored on the same rows, k ≥ ``max_order`` of each segment)."""
    r = np.asarray(r, float)
    y, lags = _lagged(r, segments, max_order)
    n = len(y)
    if n <= 2 * max_order + 1:
        return np.zeros(0)
    best = (n * math.log(max(float(y @ y), 1e-300) / n), np.zeros(0))
    for p in range(1, max_order + 1):
        a, *_ = np.linalg.lstsq(lags[:, :p], y, rcond=None)
        w = y - lags[:, :p] @ a
        bic = n * math.log(max(float(w @ w), 1e-300) / n) + p * math.log(n)
        if bic < best[0]:
            best = (bic, a)
    return best[1]


def prewhiten(v: np.ndarray, segments: list[slice], a: np.ndarray) -> np.ndarray:
    """v_k − Σ_j a_j v_{k−j} within every segment (its first len(a) samples dropped); ``v``
    a vector or a matrix of columns."""
    v = np.asarray(v, float)
    cur, lags = _lagged(v, segments, len(a))
    if len(a) == 0:
        return cur
    return cur - np.tensordot(lags, a, axes=([1], [0]))


def prewhitened_f(x0: np.ndarray, x1: np.ndarray, y: np.ndarray, segments: list[slice],
                  df: int) -> float:
    """The statistic with which an effect enters: the F of model ``x1`` against model ``x0``
    (``df`` parameters more; for the delay, x1 is x0 at the delayed δe), computed after
    prewhitening y and both designs with the AR noise model of x1's residual (feasible
    generalised least squares, Cochrane–Orcutt):

        F = (RSS_w(x0) − RSS_w(x1)) / (df · RSS_w(x1)/(n_w − p1))

    The noise model is fitted under the alternative, so that the effect tested is not taken
    for colored noise; with it, the residuals are white and the F is referred to F(df, ·)."""
    _, r1, _ = _lstsq(x1, y)
    a = ar_noise_model(r1, segments)
    yw = prewhiten(y, segments, a)
    rss0 = _lstsq(prewhiten(x0, segments, a), yw)[2]
    x1w = prewhiten(x1, segments, a)
    rss1 = _lstsq(x1w, yw)[2]
    dof = len(yw) - x1w.shape[1]
    if dof <= 0 or rss1 <= 0.0:
        return 0.0
    return float((rss0 - rss1) / (df * rss1 / dof))


def ljung_box_p(e: np.ndarray, lags: int = WHITENESS_LAGS) -> float:
    """p-value of the Ljung–Box test of whiteness (small p: not white)."""
    e = np.asarray(e, float) - np.mean(e)
    n = len(e)
    denom = float(e @ e)
    if n <= lags + 1 or denom == 0.0:
        return math.nan
    r = np.array([float(e[k:] @ e[:-k]) / denom for k in range(1, lags + 1)])
    q = n * (n + 2) * float(np.sum(r**2 / (n - np.arange(1, lags + 1))))
    return float(stats.chi2.sf(q, lags))


def spectrum(e: np.ndarray, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """Welch power spectral density of a residual: (f Hz, PSD)."""
    nper = min(WELCH_NPERSEG, len(e))
    return signal.welch(np.asarray(e, float) - np.mean(e), fs=fs, nperseg=nper)


def _lstsq(x, y):
    theta, *_ = np.linalg.lstsq(x, y, rcond=None)
    r = y - x @ theta
    return theta, r, float(r @ r)


# ------------------------------------------------------------------------------ model state


@dataclass
class Added:
    effect: str
    statistic: float
    threshold: float
    coefficient: float = math.nan
    sigma: float = math.nan
    extra: dict = field(default_factory=dict)  # frequency_hz for an oscillator, …

    def as_dict(self) -> dict:
        out = {"effect": self.effect, "coefficient": self.coefficient, "sigma": self.sigma,
               "statistic": self.statistic, "threshold": self.threshold}
        out.update(self.extra)
        return out


@dataclass
class ChannelModel:
    """Declared terms + added effects of one channel; builds its regressor matrix."""

    channel: str
    declared: tuple[str, ...]
    delay_frames: float = 0.0  # the elevator delay, in (fractional) frames of FRAME_S; 0: none
    columns: list[str] = field(default_factory=list)  # added linear/bias candidates
    oscillators: list[float] = field(default_factory=list)  # frequencies, Hz

    def samples(self, data, delay_frames=None) -> Samples:
        m = self.delay_frames if delay_frames is None else delay_frames
        return Samples(data["alpha"], data["elevator_delayed"][m],
                       {"qhat": data["qhat"], "mach": data["mach"],
                        "qbar": data["qbar"] / 1000.0})

    def matrix(self, data, delay_frames=None, extra_columns=(), oscillators=()) -> np.ndarray:
        s = self.samples(data, delay_frames)
        cols = [Term(n).column(s) for n in self.declared]
        cols += [BY_NAME[n].column(data, s) for n in (*self.columns, *extra_columns)]
        for f in (*self.oscillators, *oscillators):
            w = 2 * math.pi * f * data["t"]
            cols += [np.sin(w), np.cos(w)]
        return np.column_stack(cols)

    @property
    def n_params(self) -> int:
        return len(self.declared) + len(self.columns) + 2 * len(self.oscillators) + (
            1 if self.delay_frames else 0)


def _delay_sensitivity(model: ChannelModel, data, theta, m) -> np.ndarray:
    """∂ŷ/∂τ at delay m frames: −Σ_j θ_j ∂col_j/∂δe · δė(t − τ)."""
    s = model.samples(data, m)
    names = [*model.declared, *model.columns]
    g = np.zeros(len(s))
    for j, n in enumerate(names):
        if n in DE_TERMS:
            g -= theta[j] * Term(n).partials(s)[1] * data["elevator_rate_delayed"][m]
    return g


def _has_de(model: ChannelModel) -> bool:
    return any(t in DE_TERMS for t in (*model.declared, *model.columns))


def _delay_evidence(model: ChannelModel, data, train, m) -> dict:
    """One channel's evidence for a delay of m frames: the RSS without and with it, F: the
    prewhitened F of the delayed model against the undelayed one (:func:`prewhitened_f`),
    and σ of τ from the colored-residual variance of the sensitivity column."""
    y = data[model.channel][train]
    x0 = model.matrix(data)[train]
    _, _, rss0 = _lstsq(x0, y)
    x = model.matrix(data, delay_frames=m)[train]
    theta, _, rss = _lstsq(x, y)
    g = _delay_sensitivity(model, data, theta, m)[train]
    xa = np.column_stack([x, g])
    _, ra, _ = _lstsq(xa, y)
    colored = hac_covariance(xa, ra)[-1, -1]
    f = prewhitened_f(x0, x, y, training_segments(data["t"][train]), 1)
    return {"rss0": rss0, "rss": rss, "F": f, "sigma": float(math.sqrt(max(colored, 0.0)))}


def _screen_delay(models: dict, data, train, sigma2_max: dict) -> dict | None:
    """The elevator delay, screened jointly: one τ for every channel with a δe term (it is a
    property of the actuator), τ* minimising Σ_c RSS_c(τ)/s²_c (s²_c: each channel's own
    residual variance), evidence F = Σ_c F_c at τ* (:func:`_delay_evidence`), one
    parameter in all."""
    chans = [c for c, mod in models.items() if _has_de(mod)]
    if not chans or any(models[c].delay_frames for c in chans):
        return None
    weights = {}
    for c in chans:
        mod = models[c]
        x0 = mod.matrix(data)[train]
        _, _, rss0 = _lstsq(x0, data[c][train])
        weights[c] = max(len(x0) - x0.shape[1], 1) / rss0

    def cost(m):
        return sum(_lstsq(models[c].matrix(data, delay_frames=m)[train], data[c][train])[2]
                   * weights[c] for c in chans)

    m = _minimise_delay(cost)
    per = {c: _delay_evidence(models[c], data, train, m) for c in chans}
    n = int(train.sum())
    drop = sum((e["rss0"] - e["rss"]) / (n * sigma2_max[c]) for c, e in per.items()) - 1.0 / n
    return {"name": "elevator_delay", "F": float(sum(e["F"] for e in per.values())),
            "m": m, "tau": m * FRAME_S, "channels": per, "drop": float(drop)}


def _minimise_delay(cost: Callable[[float], float]) -> float:
    """The delay (frames of ``FRAME_S``, real) minimising ``cost``: the best whole frame of
    :data:`DELAY_FRAMES` (a coarse search: the residual is not convex over 0…100 ms), then
    a bounded minimisation (Brent) within one frame either side of it, never below
    ``MIN_DELAY_FRAMES`` (0 is "no delay") nor above the last frame."""
    from scipy.optimize import minimize_scalar

    best = min(DELAY_FRAMES, key=cost)
    lo = max(best - 1.0, MIN_DELAY_FRAMES)
    hi = min(best + 1.0, float(max(DELAY_FRAMES)))
    r = minimize_scalar(cost, bounds=(lo, hi), method="bounded",
                        options={"xatol": DELAY_XTOL_FRAMES})
    # on the µs grid (far below any σ measured), so that the τ reported, the τ an augmented
    # model declares (rounded to the µs) and the τ fitted are the same number
    m = round(float(r.x) * FRAME_S, 6) / FRAME_S
    return m if cost(m) <= cost(best) else float(best)


def joint_delay_sigma(models: dict, data, train, weights: dict) -> float:
    """1σ (s) of the one delay shared by ``models`` (channel → :class:`ChannelModel` with
    its ``delay_frames`` set), fitted by minimising Σ_c w_c RSS_c(τ) (``weights`` w_c):
    the sandwich of the profile likelihood. Per channel, g̃_c is the delay's sensitivity
    ∂ŷ_c/∂τ made orthogonal to the channel's other columns, e_c its residual; the
    curvature is H = Σ_c w_c g̃_c'g̃_c (Gauss–Newton) and the score Σ_t u_t,
    u_t = Σ_c w_c g̃_c,t e_c,t, whose variance is taken colored (Newey–West over
    ``HAC_LAGS``, the channels' cross-correlation included): Var τ̂ = Var(Σ u)/H². With
    white, independent channels and w_c = 1/σ²_c this is 1/Σ_c (g̃_c'g̃_c/σ²_c)."""
    u = 0.0
    h = 0.0
    for c, mod in models.items():
        x = mod.matrix(data)[train]
        y = data[c][train]
        theta, e, _ = _lstsq(x, y)
        g = _delay_sensitivity(mod, data, theta, mod.delay_frames)[train]
        g = g - x @ _lstsq(x, g)[0]
        u = u + weights[c] * g * e
        h += weights[c] * float(g @ g)
    if not h > 0.0:
        return math.nan
    u = np.asarray(u, float)[:, None]
    var = hac_covariance(np.ones_like(u), u[:, 0])[0, 0] * len(u) ** 2
    return float(math.sqrt(max(var, 0.0)) / h)


def _screen(model: ChannelModel, data, train, sigma2_max, exclude=()) -> list[dict]:
    """Statistic of every candidate not in the model, against the current model."""
    y = data[model.channel][train]
    x0 = model.matrix(data)[train]
    _, r0, rss0 = _lstsq(x0, y)
    n, p = x0.shape
    out = []
    segs = training_segments(data["t"][train])
    used = set(model.declared) | set(model.columns)
    for cand in CANDIDATES:
        if model.channel not in cand.channels or cand.name in exclude:
            continue
        if cand.kind in ("term", "bias"):
            if cand.name in used:
                continue
            x = model.matrix(data, extra_columns=(cand.name,))[train]
            if np.linalg.matrix_rank(x) <= p:
                continue
            _, _, rss = _lstsq(x, y)
            f = prewhitened_f(x0, x, y, segs, 1)
            out.append({"name": cand.name, "F": f, "rss": rss, "p": p + 1,
                        "apply": lambda m, c=cand.name: m.columns.append(c)})
        elif cand.kind == "delay":
            continue  # screened jointly over the channels: _screen_delay
        elif cand.kind == "oscillator":
            fr = _peak_frequency(data, model, r0, train)
            if fr is None:
                continue
            x = model.matrix(data, oscillators=(fr,))[train]
            _, _, rss = _lstsq(x, y)
            f = prewhitened_f(x0, x, y, segs, 2)
            out.append({"name": cand.name, "F": f, "rss": rss, "p": p + 2,
                        "apply": lambda m, fr=fr: m.oscillators.append(fr),
                        "frequency_hz": fr})
    for c in out:
        c["pse"] = c["rss"] / n + sigma2_max * c["p"] / n
    return out


def _peak_frequency(data, model, r_train, train) -> float | None:
    """Frequency of the largest residual-spectrum peak in the oscillator band, refined by
    maximising the fit of a sin/cos pair on a fine grid around it."""
    fs = data["fs"]
    f, pxx = spectrum(r_train, fs)
    band = (f >= OSCILLATOR_BAND_HZ[0]) & (f <= OSCILLATOR_BAND_HZ[1])
    if not band.any():
        return None
    f0 = float(f[band][np.argmax(pxx[band])])
    df = f[1] - f[0]
    t = data["t"][train]
    best = None
    for fr in np.linspace(f0 - df, f0 + df, 41):
        if fr <= 0:
            continue
        w = 2 * math.pi * fr * t
        xs = np.column_stack([np.sin(w), np.cos(w)])
        _, _, rss = _lstsq(xs, r_train)
        if best is None or rss < best[1]:
            best = (float(fr), rss)
    return best[0] if best else None


@dataclass
class ChannelResult:
    channel: str
    model: ChannelModel
    added: list[Added]
    refused: dict | None  # the best candidate that was refused, and why
    theta_before: np.ndarray
    theta_after: np.ndarray
    residual_before: np.ndarray  # all samples
    residual_after: np.ndarray
    summary: dict


def select(channel: str, declared: tuple[str, ...], data: dict, train: np.ndarray,
           threshold: float = F_THRESHOLD, max_terms: int = 6,
           exclude: tuple[str, ...] = DEFAULT_EXCLUDED) -> ChannelResult:
    """Stepwise selection of one channel alone (module docstring)."""
    return select_channels({channel: tuple(declared)}, data, train, threshold, max_terms,
                           exclude)[channel]


def _declared_fits(declared: dict[str, tuple[str, ...]], data: dict, train: np.ndarray):
    """Per channel, the declared model fitted on the training samples: ({c: (X over all
    samples, θ, RSS)}, {c: σ²_max = RSS/(N − p)})."""
    n = int(train.sum())
    start, sigma2_max = {}, {}
    for c, d in declared.items():
        x0 = ChannelModel(c, tuple(d)).matrix(data)
        theta0, _, rss0 = _lstsq(x0[train], data[c][train])
        sigma2_max[c] = rss0 / max(n - x0.shape[1], 1)
        start[c] = (x0, theta0, rss0)
    return start, sigma2_max


def select_channels(declared: dict[str, tuple[str, ...]], data: dict, train: np.ndarray,
                    threshold: float = F_THRESHOLD, max_terms: int = 6,
                    exclude: tuple[str, ...] = DEFAULT_EXCLUDED) -> dict[str, ChannelResult]:
    """Stepwise selection of several channels together (module docstring).

    Every channel's candidates and the joint elevator delay compete on one scale: the drop
    of Σ_c PSE_c/σ²_max,c (each channel's PSE in units of its own declared-model residual
    variance), so a per-channel term and the one shared τ are compared by their evidence.
    """
    test = ~train
    n = int(train.sum())
    start, sigma2_max = _declared_fits(declared, data, train)
    exclude = tuple(exclude)

    def key(action):
        return ("*", "elevator_delay") if action["name"] == "elevator_delay" \
            else (action["channel"], action["name"])

    def forward(actions=(), banned=frozenset()):
        """Replay ``actions``, then add effects while one is supported and lowers the PSE."""
        models = {c: ChannelModel(c, tuple(d)) for c, d in declared.items()}
        added: dict[str, list[Added]] = {c: [] for c in models}
        pse = {}

        def set_pse(c):
            x = models[c].matrix(data)[train]
            _, _, rss = _lstsq(x, data[c][train])
            pse[c] = rss / n + sigma2_max[c] * models[c].n_params / n

        def candidates(c):
            if len(added[c]) >= max_terms:
                return []
            out = [cand for cand in _screen(models[c], data, train, sigma2_max[c], exclude)
                   if (c, cand["name"]) not in banned]
            for cand in out:
                cand["channel"] = c
                cand["drop"] = (pse[c] - cand["pse"]) / sigma2_max[c]
            return out

        def joint_delay():
            if "elevator_delay" in exclude or ("*", "elevator_delay") in banned:
                return None
            d = _screen_delay(models, data, train, sigma2_max)
            if d is not None and any(len(added[c]) >= max_terms for c in d["channels"]):
                return None
            return d

        def refit_delay():
            # τ is a nonlinear parameter: profiled again over the grid after every step
            chans = [c for c, mod in models.items() if mod.delay_frames]
            if not chans:
                return
            def cost(m):
                return sum(_lstsq(models[c].matrix(data, delay_frames=m)[train],
                                  data[c][train])[2] / sigma2_max[c] for c in chans)
            m = _minimise_delay(cost)
            for c in chans:
                models[c].delay_frames = m
                set_pse(c)

        def weakest():
            """The added effect with the lowest current statistic, and that statistic."""
            out = None
            for action in done:
                if action["name"] == "elevator_delay":
                    m = next(mod.delay_frames for mod in models.values() if mod.delay_frames)
                    f = 0.0
                    for c in action["channels"]:
                        mod = models[c]
                        mod.delay_frames = 0
                        f += _delay_evidence(mod, data, train, m)["F"]
                        mod.delay_frames = m
                elif action["name"] in models[action["channel"]].columns:
                    mod = models[action["channel"]]
                    x = mod.matrix(data)[train]
                    j = len(mod.declared) + mod.columns.index(action["name"])
                    f = prewhitened_f(np.delete(x, j, axis=1), x, data[mod.channel][train],
                                      training_segments(data["t"][train]), 1)
                else:
                    continue
                if out is None or f < out[1]:
                    out = (action, float(f))
            return out

        def apply(best):
            if best["name"] == "elevator_delay":
                for c, e in best["channels"].items():
                    models[c].delay_frames = best["m"]
                    added[c].append(Added("elevator_delay", best["F"], threshold, extra={
                        "channel_statistic": e["F"], "joint_channels": list(best["channels"])}))
                    set_pse(c)
                return list(best["channels"])
            c = best["channel"]
            best["apply"](models[c])
            extra = {"frequency_hz": best["frequency_hz"]} if "frequency_hz" in best else {}
            added[c].append(Added(best["name"], best["F"], threshold, extra=extra))
            set_pse(c)
            return [c]

        for c in models:
            set_pse(c)
        for best in actions:
            apply(best)
        refit_delay()
        done = list(actions)
        screened = {c: candidates(c) for c in models}
        delay = joint_delay()
        while True:
            pool = [cand for c in models for cand in screened[c]]
            if delay is not None:
                pool.append(delay)
            passing = [cand for cand in pool if cand["F"] > threshold and cand["drop"] > 0]
            if not passing:
                break
            best = max(passing, key=lambda cand: cand["drop"])
            apply(best)
            refit_delay()
            done.append(best)
            # backward step: an effect that entered earlier and no longer passes leaves
            weak = weakest()
            if weak is not None and weak[1] <= threshold and weak[0] is not best:
                done.remove(weak[0])
                return forward(tuple(done), banned | {key(weak[0])})
            screened = {c: candidates(c) for c in models}
            delay = joint_delay()
        # the criterion of the whole model: Σ_c RSS_c/(n σ²_max,c) + (parameters)/n, the
        # shared τ counted once
        crit = 0.0
        for c, mod in models.items():
            x = mod.matrix(data)[train]
            _, _, rss = _lstsq(x, data[c][train])
            crit += rss / (n * sigma2_max[c]) + (mod.n_params - (1 if mod.delay_frames else 0)) / n
        crit += (1.0 / n) if any(mod.delay_frames for mod in models.values()) else 0.0
        return {"models": models, "added": added, "screened": screened, "delay": delay,
                "actions": done, "criterion": crit}

    # forward selection, then exchange: drop each added effect in turn, select again without
    # it, and keep the result if the whole-model criterion is lower (collinear candidates,
    # e.g. q̂ in C_L entered first in place of the shared delay, are decided by the criterion,
    # not by which one happened to enter first)
    state = forward()
    for _ in range(2 * max_terms):
        better = None
        for i, action in enumerate(state["actions"]):
            trial = forward(tuple(state["actions"][:i]), frozenset({key(action)}))
            if trial["criterion"] < state["criterion"] - 1e-12 and (
                    better is None or trial["criterion"] < better["criterion"]):
                better = trial
        if better is None:
            break
        state = forward(tuple(better["actions"]))  # re-admit the dropped effect if supported
        if state["criterion"] > better["criterion"]:
            state = better
    models, added = state["models"], state["added"]
    screened, delay = state["screened"], state["delay"]
    refused: dict[str, dict | None] = dict.fromkeys(models)
    results = {}
    for c, mod in models.items():
        # the best candidate that did not enter, and why
        pool = list(screened[c])
        if delay is not None and c in delay["channels"]:
            pool.append(delay)
        if pool and len(added[c]) < max_terms:
            r = max(pool, key=lambda cand: cand["F"])
            refused[c] = {"effect": r["name"], "statistic": r["F"], "threshold": threshold,
                          "pse_drop": r["drop"] * sigma2_max[c],
                          "reason": ("F below threshold" if r["F"] <= threshold
                                     else "PSE does not drop")}
        results[c] = _result(mod, data, train, test, start[c], added[c], refused[c])
    # the joint τ: its σ from the curvature of the joint criterion it minimises (the
    # sandwich of joint_delay_sigma, the channels' colored and cross-correlated residuals
    # included), reported in each channel; channel_sigma: the channel's own
    delays = [a for c in results for a in results[c].added if a.effect == "elevator_delay"]
    joint = {c: mod for c, mod in models.items() if mod.delay_frames}
    sigma = joint_delay_sigma(joint, data, train,
                              {c: 1.0 / sigma2_max[c] for c in joint}) if joint else math.nan
    for a in delays:
        a.extra["channel_sigma"] = a.sigma
        a.sigma = sigma
    return results


def _result(model, data, train, test, start, added, refused) -> ChannelResult:
    x0, theta0, rss0 = start
    y_all = data[model.channel]
    y = y_all[train]
    x1 = model.matrix(data)
    theta1, r1, rss1 = _lstsq(x1[train], y)
    _fill_coefficients(model, data, train, theta1, added)
    res0 = y_all - x0 @ theta0
    res1 = y_all - x1 @ theta1
    tss = float(np.sum((y - y.mean()) ** 2))
    summary = {
        "n_train": int(train.sum()), "n_heldout": int(test.sum()),
        "residual_rms_before": _rms(res0[train]), "residual_rms_after": _rms(res1[train]),
        "heldout_rms_before": _rms(res0[test]), "heldout_rms_after": _rms(res1[test]),
        "r2_before": 1 - rss0 / tss if tss > 0 else math.nan,
        "r2_after": 1 - rss1 / tss if tss > 0 else math.nan,
        "whiteness_p_before": ljung_box_p(res0), "whiteness_p_after": ljung_box_p(res1),
    }
    return ChannelResult(model.channel, model, added, refused, theta0, theta1, res0, res1,
                         summary)


def spectral_peak(e: np.ndarray, fs: float) -> dict:
    """The largest Welch peak of a residual in the oscillator band (a structural mode shows
    here): {"frequency_hz", "ratio"}, ratio = its PSD over the band's median PSD."""
    f, pxx = spectrum(e, fs)
    band = (f >= OSCILLATOR_BAND_HZ[0]) & (f <= OSCILLATOR_BAND_HZ[1])
    if not band.any():
        return {"frequency_hz": math.nan, "ratio": math.nan}
    i = int(np.argmax(pxx[band]))
    median = float(np.median(pxx[band]))
    return {"frequency_hz": float(f[band][i]),
            "ratio": float(pxx[band][i] / median) if median > 0 else math.nan}


def first_screening(declared: dict[str, tuple[str, ...]], data: dict, train: np.ndarray,
                    exclude: tuple[str, ...] = DEFAULT_EXCLUDED) -> dict[str, list[dict]]:
    """Every candidate's statistic against the declared model, per channel, largest first:
    the residual's correlation with the whole library (what the first selection step sees).
    Entries {"effect", "statistic"} (+ "frequency_hz" for the oscillator); the joint delay is
    listed in each channel it spans, with the joint F and "tau_s"."""
    models = {c: ChannelModel(c, tuple(d)) for c, d in declared.items()}
    _, sigma2_max = _declared_fits(declared, data, train)
    out = {}
    for c, mod in models.items():
        rows = []
        for cand in _screen(mod, data, train, sigma2_max[c], exclude):
            row = {"effect": cand["name"], "statistic": float(cand["F"])}
            if "frequency_hz" in cand:
                row["frequency_hz"] = cand["frequency_hz"]
            rows.append(row)
        out[c] = rows
    if "elevator_delay" not in exclude:
        delay = _screen_delay(models, data, train, sigma2_max)
        if delay is not None:
            for c in delay["channels"]:
                out[c].append({"effect": "elevator_delay", "statistic": delay["F"],
                               "tau_s": delay["tau"]})
    for rows in out.values():
        rows.sort(key=lambda r: -r["statistic"])
    return out


def _fill_coefficients(model: ChannelModel, data, train, theta, added: list[Added]) -> None:
    """Coefficient and colored-residual σ of each added effect, from the final fit."""
    x = model.matrix(data)[train]
    y = data[model.channel][train]
    _, r, _ = _lstsq(x, y)
    cov = hac_covariance(x, r)
    k = len(model.declared)
    index = {}
    for name in model.columns:
        index[name] = k
        k += 1
    osc = {}
    for fr in model.oscillators:
        osc[fr] = (k, k + 1)
        k += 2
    for a in added:
        cand = BY_NAME[a.effect]
        if a.effect in index:
            j = index[a.effect]
            a.coefficient = float(theta[j]) * cand.scale
            a.sigma = float(math.sqrt(max(cov[j, j], 0.0))) * cand.scale
        elif cand.kind == "delay":
            a.coefficient = round(model.delay_frames * FRAME_S, 6)  # s, on the µs grid
            g = _delay_sensitivity(model, data, theta, model.delay_frames)[train]
            xa = np.column_stack([x, g])
            _, ra, _ = _lstsq(xa, y)
            a.sigma = float(math.sqrt(max(hac_covariance(xa, ra)[-1, -1], 0.0)))
        elif cand.kind == "oscillator":
            fr = a.extra["frequency_hz"]
            i, j = osc[fr]
            amp = math.hypot(theta[i], theta[j])
            # σ of the amplitude by the delta method
            gvec = np.array([theta[i], theta[j]]) / amp if amp > 0 else np.zeros(2)
            sub = cov[np.ix_([i, j], [i, j])]
            a.coefficient = float(amp)
            a.sigma = float(math.sqrt(max(gvec @ sub @ gvec, 0.0)))


def _rms(v) -> float:
    v = np.asarray(v, float)
    return float(np.sqrt(np.mean(v**2))) if v.size else math.nan


def augmented_structure(declared: ModelStructure, results: dict[str, ChannelResult],
                        supplied_signals: tuple[str, ...]) -> tuple[ModelStructure, list[str]]:
    """The declared structure plus every added effect that has a twin term the flight
    computer can feed; and notes on the effects left out."""
    import dataclasses

    notes = []
    changes = {}
    delay = declared.elevator_delay_s
    for channel, res in results.items():
        terms = list(declared.terms(channel))
        names = {t.name for t in terms}
        for a in res.added:
            cand = BY_NAME[a.effect]
            term = cand.twin_term
            if cand.kind == "delay":
                # one τ for every channel (an actuator property): on top of a declared one
                delay = declared.elevator_delay_s + a.coefficient
                continue
            if cand.kind == "bias":
                notes.append(f"{channel}: {a.effect} is a sensor effect, not a twin term; "
                             "left out")
                continue
            if term is None:
                notes.append(f"{channel}: {a.effect} has no onboard.twin term; left out")
                continue
            from onboard.twin import VOCABULARY

            missing = set(VOCABULARY[term].signals) - set(supplied_signals)
            if missing:
                notes.append(f"{channel}: {a.effect} maps to twin term {term!r}, which needs "
                             f"signal(s) {sorted(missing)} the flight computer does not supply "
                             f"(it supplies {list(supplied_signals)}); left out")
                continue
            if term not in names:
                terms.append(Term(term))
                names.add(term)
        changes[channel] = tuple(terms)
    if delay > MAX_ELEVATOR_DELAY_S:
        notes.append(f"elevator_delay: {delay:g} s is beyond the {MAX_ELEVATOR_DELAY_S:g} s a "
                     f"twin model may declare; left out")
        delay = declared.elevator_delay_s
    return dataclasses.replace(declared, **changes, elevator_delay_s=round(delay, 6)), notes


# ------------------------------------------------------------------ near-collinear terms

#: A runner-up r is reported next to an added term w when, put in w's place, it reaches
#: this fraction of w's F: it explains the residual almost as well. Measured on the cubic-
#: lift manoeuvre flights (C_L α³ = 40, seeds 1, 2, 15): seed 2 added α² (F 111.9) with α³
#: at 92.2 (0.82), seed 15 α·δe (304.6) with α³ at 266.5 (0.87): both wrong picks, both
#: flagged; seed 1 α³ (263.7, right) with α·δe at 132.3 (0.50): not flagged. The F margin
#: F_w − F_r (the likelihood-ratio evidence for w over r, the two models having the same
#: number of parameters) is reported too: 19.7 and 38 on the wrong picks, 131 on seed 1.
NEAR_F_RATIO = 0.8


def near_alternatives(results: dict[str, ChannelResult], data: dict, train: np.ndarray,
                      ratio: float = NEAR_F_RATIO,
                      exclude: tuple[str, ...] = DEFAULT_EXCLUDED) -> dict[str, list[dict]]:
    """Per channel, the added linear terms that a near-collinear runner-up could replace
    (issue 14 §3: over a narrow α range α², α³ and α·δe are nearly interchangeable).

    For each added term w (kind 'term'), in the model it entered, B = the declared terms,
    the terms added before it and the final delay and oscillators, every other linear
    candidate r offered in that channel and not in the final model is put in w's place and
    scored as w is: F_w = the prewhitened F of B + w against B, F_r that of B + r against
    B (:func:`prewhitened_f`, on the training samples). The best r is reported when
    F_r ≥ ``ratio`` · F_w (:data:`NEAR_F_RATIO`), with both fits (coefficient,
    colored-residual σ and F of w in B + w and of r in B + r, in the coefficient units of
    each), the ratio and the margin F_w − F_r, and ρ, the correlation of the two columns
    after projecting out B (|ρ| near 1: collinear given the rest)."""
    out: dict[str, list[dict]] = {}
    y_all = {c: data[c] for c in results}
    segs = training_segments(data["t"][train])
    for c, res in results.items():
        model = res.model
        entries = []
        for a in res.added:
            cand = BY_NAME[a.effect]
            if cand.kind != "term" or a.effect not in model.columns:
                continue
            before = [b.effect for b in res.added[:res.added.index(a)]]
            rest = ChannelModel(c, model.declared, model.delay_frames,
                                [n for n in model.columns if n in before],
                                list(model.oscillators))
            x_rest = rest.matrix(data)[train]
            y = y_all[c][train]
            x_full = rest.matrix(data, extra_columns=(a.effect,))[train]
            f_w = prewhitened_f(x_rest, x_full, y, segs, 1)
            used = set(model.declared) | set(model.columns)
            best = None
            for other in CANDIDATES:
                if (other.kind != "term" or c not in other.channels or other.name in used
                        or other.name in exclude):
                    continue
                x_alt = rest.matrix(data, extra_columns=(other.name,))[train]
                if np.linalg.matrix_rank(x_alt) <= x_rest.shape[1]:
                    continue
                f_r = prewhitened_f(x_rest, x_alt, y, segs, 1)
                if best is None or f_r > best[1]:
                    best = (other, f_r, x_alt)
            if best is None:
                continue
            other, f_r, x_alt = best
            if not f_r >= ratio * f_w:
                continue
            theta, r, _ = _lstsq(x_alt, y)
            sigma = math.sqrt(max(hac_covariance(x_alt, r)[-1, -1], 0.0))
            theta_w, r_w, _ = _lstsq(x_full, y)
            sigma_w = math.sqrt(max(hac_covariance(x_full, r_w)[-1, -1], 0.0))
            q, _ = np.linalg.qr(x_rest)
            u = x_full[:, -1] - q @ (q.T @ x_full[:, -1])
            v = x_alt[:, -1] - q @ (q.T @ x_alt[:, -1])
            denom = float(np.linalg.norm(u) * np.linalg.norm(v))
            entries.append({
                "effect": a.effect, "coefficient": float(theta_w[-1]) * cand.scale,
                "sigma": float(sigma_w) * cand.scale, "statistic": float(f_w),
                "unit": cand.unit,
                "runner_up": {"effect": other.name,
                              "coefficient": float(theta[-1]) * other.scale,
                              "sigma": float(sigma) * other.scale, "statistic": float(f_r),
                              "unit": other.unit},
                "f_ratio": float(f_r / f_w) if f_w > 0 else math.inf,
                "f_margin": float(f_w - f_r),
                "correlation": float(u @ v / denom) if denom > 0 else math.nan,
                "criterion": f"runner-up F >= {ratio:g} x F"})
        if entries:
            out[c] = entries
    return out
