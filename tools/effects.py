"""The candidate-effect library and the stepwise selection of ``hfv analyze`` (DESIGN §5).

No I/O: arrays in, selection out. The vocabulary of effect names, what each regressor is and
the units of its coefficient are documented in docs/effects.md; :data:`CANDIDATES` is that
table in code.

Selection, per channel (C_L, C_D, C_M), on the training samples only:

1. fit the current model (the declared terms, then each added effect) by least squares;
2. for every candidate not yet in the model, the statistic of adding it: a partial F computed
   as a Wald statistic F = θ_c² / Var(θ_c), with Var from the *colored-residual* covariance
   (X'X)⁻¹ X'ΩX (X'X)⁻¹ (Newey–West, Bartlett weights over ``HAC_LAGS`` samples; Morelli's
   correction in SIDPAC): the residuals of a closed-loop flight are not white, and the plain
   partial F, which assumes they are, would add spurious terms. For two-column candidates
   (an oscillator) F is the Wald χ² over 2. For the elevator delay, F is the plain
   (RSS₀ − RSS_τ*)/s² at the best τ on the grid, scaled by Var_white/Var_colored of the
   Gauss–Newton sensitivity column ∂ŷ/∂τ;
3. among the candidates with F > ``F_THRESHOLD``, the one that lowers the predicted squared
   error PSE = RSS/N + σ²_max·p/N most (σ²_max: residual variance of the declared model) is
   added, if the PSE drops; otherwise selection stops. Then every remaining candidate is
   screened again against the new model.

Collinear candidates (a delay and q̂, q̂ and α̇ share most of their signal) are thus decided
by the criterion (the larger PSE drop among the supported), never by the order of the
library. Ranking by the corrected F instead was measured to pick α̇·c̄/(2V) over q̂ on a flight
with pure pitch damping (F 670 vs 575, although q̂ fits better: RSS 4.49e-3 vs 4.60e-3).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy import signal, stats

from onboard.twin import ModelStructure, Samples, Term

#: Partial-F threshold (colored-residual corrected). SIDPAC's default for stepwise regression
#: is F_in = 4 with white residuals; we use 20 on corrected F (p ≈ 1e-5 for one term).
F_THRESHOLD = 20.0
#: Lags of the Newey–West colored-residual covariance (samples at 50 Hz: 1 s).
HAC_LAGS = 50
#: Elevator delays tried, in frames of 4 ms (0…100 ms).
DELAY_FRAMES = tuple(range(1, 26))
FRAME_S = 0.004
#: Band searched for a structural-mode peak in the residual spectrum, Hz (above the
#: short-period and excitation band, below the 50 Hz Nyquist's 25 Hz).
OSCILLATOR_BAND_HZ = (1.5, 20.0)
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
    VOCABULARY name the effect maps to, or None. ``channels``: where it is offered."""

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
    Candidate("qbar", "term", "dynamic pressure q̄ / 1000 psf", "per 1000 psf",
              column=lambda d, s: d["qbar"] / 1000.0),
    Candidate("elevator_delay", "delay", "δe-terms at δe(t − τ)", "s", twin_term="de_rate"),
    Candidate("oscillator", "oscillator", "a·sin(2πft) + b·cos(2πft) at a residual peak",
              "amplitude (coefficient units)"),
    Candidate("accel_bias_z", "bias", "accelerometer z bias: −m cos α/(q̄S) in C_L", "m/s²",
              channels=("CL",), column=_bias_column, sensor="accelerometer", scale=FT_TO_M),
    Candidate("accel_bias_x", "bias", "accelerometer x bias: −m cos α/(q̄S) in C_D", "m/s²",
              channels=("CD",), column=_bias_column, sensor="accelerometer", scale=FT_TO_M),
)
BY_NAME = {c.name: c for c in CANDIDATES}
DE_TERMS = ("de", "de2", "de3", "alpha_de")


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
    inv = np.linalg.pinv(x.T @ x, rcond=1e-12)
    return (inv @ omega @ inv) / np.outer(scale, scale)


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
    delay_frames: int = 0
    columns: list[str] = field(default_factory=list)  # added linear/bias candidates
    oscillators: list[float] = field(default_factory=list)  # frequencies, Hz

    def samples(self, data, delay_frames=None) -> Samples:
        m = self.delay_frames if delay_frames is None else delay_frames
        return Samples(data["alpha"], data["elevator_delayed"][m],
                       {"qhat": data["qhat"], "mach": data["mach"]})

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
    names = list(model.declared)
    g = np.zeros(len(s))
    for j, n in enumerate(names):
        if n in DE_TERMS or n in ("de",):
            g -= theta[j] * Term(n).partials(s)[1] * data["elevator_rate_delayed"][m]
    return g


def _screen(model: ChannelModel, data, train, sigma2_max, exclude=()) -> list[dict]:
    """Statistic of every candidate not in the model, against the current model."""
    y = data[model.channel][train]
    x0 = model.matrix(data)[train]
    _, r0, rss0 = _lstsq(x0, y)
    n, p = x0.shape
    out = []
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
            theta, r, rss = _lstsq(x, y)
            var = hac_covariance(x, r)[-1, -1]
            f = theta[-1] ** 2 / var if var > 0 else 0.0
            out.append({"name": cand.name, "F": float(f), "rss": rss, "p": p + 1,
                        "apply": lambda m, c=cand.name: m.columns.append(c)})
        elif cand.kind == "delay":
            if model.delay_frames or not any(t in DE_TERMS for t in model.declared):
                continue
            best = None
            for m in DELAY_FRAMES:
                _, r, rss = _lstsq(model.matrix(data, delay_frames=m)[train], y)
                if best is None or rss < best[1]:
                    best = (m, rss)
            m, rss = best
            x = model.matrix(data, delay_frames=m)[train]
            theta, r, _ = _lstsq(x, y)
            g = _delay_sensitivity(model, data, theta, m)[train]
            xa = np.column_stack([x, g])
            _, ra, _ = _lstsq(xa, y)
            sc = np.linalg.norm(xa, axis=0)
            sc[sc == 0.0] = 1.0
            white = ((ra @ ra) / max(n - p - 1, 1)
                     * np.linalg.pinv((xa / sc).T @ (xa / sc), rcond=1e-12)[-1, -1] / sc[-1]**2)
            colored = hac_covariance(xa, ra)[-1, -1]
            kappa = min(1.0, white / colored) if colored > 0 else 1.0
            f = (rss0 - rss) / (rss / max(n - p - 1, 1)) * kappa
            out.append({"name": cand.name, "F": float(f), "rss": rss, "p": p + 1,
                        "apply": lambda mod, m=m: setattr(mod, "delay_frames", m),
                        "tau": m * FRAME_S})
        elif cand.kind == "oscillator":
            fr = _peak_frequency(data, model, r0, train)
            if fr is None:
                continue
            x = model.matrix(data, oscillators=(fr,))[train]
            theta, r, rss = _lstsq(x, y)
            cov = hac_covariance(x, r)[-2:, -2:]
            try:
                f = float(theta[-2:] @ np.linalg.solve(cov, theta[-2:])) / 2.0
            except np.linalg.LinAlgError:
                continue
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
    """Stepwise selection of one channel (module docstring)."""
    y_all = data[channel]
    y = y_all[train]
    test = ~train
    model = ChannelModel(channel, tuple(declared))
    x0 = model.matrix(data)
    theta0, r0, rss0 = _lstsq(x0[train], y)
    n = len(y)
    sigma2_max = rss0 / max(n - x0.shape[1], 1)
    pse = rss0 / n + sigma2_max * x0.shape[1] / n
    added: list[Added] = []
    refused = None
    for _ in range(max_terms):
        screened = _screen(model, data, train, sigma2_max, exclude)
        if not screened:
            break
        # among the candidates the data support (F above the threshold), the one that
        # lowers the PSE most; if none passes, the largest F is reported as refused
        passing = [c for c in screened if c["F"] > threshold]
        best = (min(passing, key=lambda c: c["pse"]) if passing
                else max(screened, key=lambda c: c["F"]))
        if best["F"] <= threshold or best["pse"] >= pse:
            refused = {"effect": best["name"], "statistic": best["F"], "threshold": threshold,
                       "pse_drop": pse - best["pse"],
                       "reason": ("F below threshold" if best["F"] <= threshold
                                  else "PSE does not drop")}
            break
        best["apply"](model)
        pse = best["pse"]
        extra = {}
        if "frequency_hz" in best:
            extra["frequency_hz"] = best["frequency_hz"]
        added.append(Added(best["name"], best["F"], threshold, extra=extra))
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
    return ChannelResult(channel, model, added, refused, theta0, theta1, res0, res1, summary)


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
            a.coefficient = model.delay_frames * FRAME_S
            g = _delay_sensitivity(model, data, theta, model.delay_frames)[train]
            xa = np.column_stack([x, g])
            _, ra, _ = _lstsq(xa, y)
            a.sigma = float(math.sqrt(max(hac_covariance(xa, ra)[-1, -1], 0.0)))
            a.extra["grid_step_s"] = FRAME_S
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
    for channel, res in results.items():
        terms = list(declared.terms(channel))
        names = {t.name for t in terms}
        for a in res.added:
            cand = BY_NAME[a.effect]
            term = cand.twin_term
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
    return dataclasses.replace(declared, **changes), notes
