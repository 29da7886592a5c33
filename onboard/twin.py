"""The digital twin: online least-squares identification of the aerodynamic coefficients.

Implements the HFVDT of Zhang et al., Drones 8(9):460, 2024, §3.3 ("DT Algorithm for L, D,
M"): at each sample i the flight computer knows α_i, δe_i (rad) and the coefficients rebuilt
from the measured forces, ϝ_i = 2F_i/(ρ_i V_i² S) (C_L,i, C_D,i, C_M,i, dimensionless, noisy),
and fits ϝ_i = χ_iᵀ θ by least squares over a sliding window (1 s, as in §5 of the paper).

What this module adds to the paper, and why:

* **Model structure as data** (:class:`ModelStructure`): which regressors χ each channel has is
  a list of named :class:`Term` s from :data:`VOCABULARY`, readable from a TOML/JSON file
  (``onboard --twin-model FILE``). :meth:`ModelStructure.published` is eq. (3) of the paper.
* **Remark 2 of the paper** (in steady flight α and δe hardly move and the fit is singular) is
  handled by a Gaussian prior on θ: the published (wind-tunnel) coefficients, σ = 20 % of each
  (:attr:`TwinConfig.prior_relative_sigma`). The estimate is the posterior mean (regularised
  least squares), so weakly excited directions stay at the prior and well excited ones follow the
  data. Sensor noise on α and δe (0.01° assumed) is not excitation: its share of XᵀX is
  subtracted, and a direction counts only when the excitation in it is 10× that share (in
  information). Each channel reports whether its data are *informative* and why.
* **Memory across windows**: the prior of the window ending at t is the posterior of the
  disjoint window that ended at t − 1 s, forgetting (λ = 0.5 by default; the flight computer
  uses 0.7, ``onboard.flight_computer.CLOSED_LOOP_TWIN``) towards the published prior.
  The window stays 1 s (the paper's); older data count with weights λ, λ², … With the noise of
  the tests (σ_CL = 0.5 % of C_L) one second alone gives ≈ 2 % envelope error on C_L; two
  windows' worth bring it to ≈ 1 %.
* **Change detection**: a CUSUM of the normalised prediction errors of the current estimate on
  new samples. On an alarm the pre-change samples leave the window, the chain is cut, and the
  prior is widened (× :attr:`TwinConfig.relax_factor` = 5, i.e. σ = 100 % of the published
  value) around the last estimate: after a change the published values are known to be wrong.

Equations (per channel; X is N×p, row i = χ_iᵀ; y is N; prior N(m, Σ0 = L Lᵀ)):

* data-only least squares (the paper's):  θ_LS = (XᵀX)⁻¹Xᵀy, computed by SVD of the
  column-scaled X;  σ²_LS = ‖y − Xθ_LS‖²/(N − p);  Cov(θ_LS) = σ²_LS (XᵀX)⁻¹ (``ls_sigmas``).
* noise variance used by the twin:  σ̂² = (ν0 σ0² + ‖y − Xθ_LS‖²)/(ν0 + N − rank), a weak
  prior guess σ0 (:attr:`TwinConfig.noise_sigma`) worth ν0 = 10 samples plus the residual.
* regressor noise:  Σ_u = σ_α² J_αᵀJ_α + σ_δ² J_δᵀJ_δ, J = ∂X/∂α, ∂X/∂δe (so E[XᵀX] =
  X_trueᵀX_true + Σ_u).
* posterior, in whitened coordinates z = L⁻¹(θ − m):  F_c = Lᵀ(XᵀX − Σ_u)L/σ̂² = V diag(λ) Vᵀ;
  keep direction j if λ_j > 0 (beyond rounding: > p ε max|λ|) and λ_j ≥ γ v_jᵀ(LᵀΣ_uL/σ̂²)v_j,
  γ = 10;
  b = Lᵀ(Xᵀy − (XᵀX − Σ_u)m)/σ̂²;  E[z|y] = V_k diag(1/(1+λ_k)) V_kᵀ b;
  θ = m + L E[z|y];  P = L (I − V_k diag(λ_k/(1+λ_k)) V_kᵀ) Lᵀ.
  With Σ_u = 0 this is exactly θ = (Σ0⁻¹ + XᵀX/σ²)⁻¹(Σ0⁻¹m + Xᵀy/σ²), P = (Σ0⁻¹ + XᵀX/σ²)⁻¹.
* chained prior:  Λ = λ P_prev⁻¹ + (1 − λ) Σ_a⁻¹,  m = Λ⁻¹(λ P_prev⁻¹ θ_prev + (1 − λ) Σ_a⁻¹ m_a),
  Σ_a, m_a the anchor (published prior; the relaxed prior after a change).
* information measure:  ρ = tr(W P_ref)/tr(W Σ_ref),  W = GᵀG/M over a grid G of the flight
  envelope (:class:`Envelope`: α ∈ [0°, 6°], δe ∈ [−10°, 25°]), P_ref the posterior under the
  *reference* (published) prior from this window's data alone. ρ is the fraction of the prior's
  predictive variance of the coefficient over the envelope that the data leave: 1 = the data
  taught nothing, 0 = they determine the prediction. Informative when ρ ≤ ρ_max = 0.02
  (:attr:`TwinConfig.informative_ratio`): predictive σ ≤ 14 % of the prior's. Also reported:
  the smallest kept λ (0 when a direction is left to the prior) and the condition number of
  the column-normalised XᵀX.
* change detector, per channel, on each new sample before it enters the fit:
  z = (y − χᵀθ)/√(σ̂² + χᵀPχ + (θᵀJ_α)²σ_α² + (θᵀJ_δ)²σ_δ²);
  g ← max(0, g + min(z², c²) − 1 − k);  alarm when g > h, with k = 3, c = 6, h = 50:
  a single outlier (increment ≤ c² − 1 − k = 32) cannot raise an alarm; a persistent error of
  6σ or more alarms on its 2nd sample, of 3σ on its 11th (44 ms at 250 Hz); with no change
  E[increment] = −k and false alarms are negligible (none in the tests' 60 s of noisy flight).
  The onset is estimated as the last time g was 0 (Page); samples up to it are dropped. The
  detector is re-armed :attr:`TwinConfig.holdoff_s` = 0.25 s after an alarm and after start.

Units: α, δe in rad; coefficients dimensionless (per rad^n); extra signals as documented in
:data:`VOCABULARY`; t in s of simulation time, passed in (never read from a clock).
"""

from __future__ import annotations

import functools
import json
import math
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np

from hil.parameters import AeroCoefficients, nominal

#: The three channels, in this order everywhere.
CHANNELS: tuple[str, ...] = ("CL", "CD", "CM")

#: Longest elevator delay a :class:`ModelStructure` may declare, s (the flight computer keeps
#: this much elevator history; the analysis searches 4 … 100 ms).
MAX_ELEVATOR_DELAY_S = 0.2

#: File format tag of a serialised :class:`ModelStructure`.
STRUCTURE_FORMAT = "hfv-twin-structure"
STRUCTURE_VERSION = 1


# ----------------------------------------------------------------------------------------------
# Samples and the term vocabulary
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Samples:
    """Regressor data of n samples: α, δe (rad) and optional extra signals, each shape (n,).

    ``extra`` holds the signals that some terms need (see :data:`VOCABULARY`), e.g.
    ``{"qhat": Q·c̄/(2V), "mach": M}``. Scalars are accepted and become shape (1,).
    """

    alpha: np.ndarray
    elevator: np.ndarray
    extra: Mapping[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        alpha = np.atleast_1d(np.asarray(self.alpha, dtype=float))
        elevator = np.atleast_1d(np.asarray(self.elevator, dtype=float))
        if alpha.ndim != 1 or elevator.shape != alpha.shape:
            raise ValueError(f"alpha and elevator must be 1-D of one length, got {alpha.shape} "
                             f"and {elevator.shape}")
        extra = {}
        for name, values in self.extra.items():
            values = np.broadcast_to(np.atleast_1d(np.asarray(values, dtype=float)),
                                     alpha.shape).copy()
            extra[str(name)] = values
        object.__setattr__(self, "alpha", alpha)
        object.__setattr__(self, "elevator", elevator)
        object.__setattr__(self, "extra", extra)

    def __len__(self) -> int:
        return self.alpha.shape[0]

    def signal(self, name: str) -> np.ndarray:
        """An extra signal by name, with a clear error when it was not supplied."""
        try:
            return self.extra[name]
        except KeyError:
            raise KeyError(f"term needs the extra signal {name!r}, which these samples lack "
                           f"(they have {sorted(self.extra) or 'none'})") from None


@dataclass(frozen=True)
class TermSpec:
    """One entry of the vocabulary: what the regressor is, and its default prior σ.

    ``default_prior_sigma`` is used for a coefficient that is not one of the twelve published
    ones (whose prior comes from the published table); its prior mean is 0 unless the
    :class:`Term` says otherwise. Values are ours, chosen wide enough to hold the effects a
    slender HFV plausibly has (e.g. C_M,q ≈ −20, C_L^α³ ≈ 40 in ``hidden_effects.toml``).
    """

    description: str
    signals: tuple[str, ...]
    column: Callable[[Samples], np.ndarray]
    default_prior_sigma: float
    #: (∂column/∂α, ∂column/∂δe): how sensor noise on α, δe enters the regressor.
    partials: Callable[[Samples], tuple[np.ndarray, np.ndarray]] = (
        lambda s: (np.zeros_like(s.alpha), np.zeros_like(s.alpha)))
    #: The same for one sample in plain floats, ``(α, δe, extra) -> (column, ∂/∂α, ∂/∂δe)``,
    #: with the very operations of ``column``/``partials`` (so the same bits: numpy's
    #: ``a**2`` is ``a*a``, its ``a**3`` is C ``pow`` as Python's; tested). None: the
    #: one-sample path (:meth:`DigitalTwin.add_sample`) goes through the arrays.
    row: Callable[[float, float, Mapping[str, float]], tuple[float, float, float]] | None = None


def _extra_row(name: str) -> Callable[[float, float, Mapping[str, float]],
                                      tuple[float, float, float]]:
    return lambda a, d, extra: (float(extra[name]), 0.0, 0.0)


def _extra(name: str) -> Callable[[Samples], np.ndarray]:
    return lambda s: s.signal(name)


def _zero(s: Samples) -> np.ndarray:
    return np.zeros_like(s.alpha)


def _unit(s: Samples) -> np.ndarray:
    return np.ones_like(s.alpha)


#: The documented term vocabulary: name → regressor. α, δe in rad, Q in rad/s, V in ft/s.
#: Extra signals are taken as noise-free (only the noise of α and δe is modelled).
VOCABULARY: Mapping[str, TermSpec] = MappingProxyType({
    "one": TermSpec("1 (constant)", (), _unit, 0.05, lambda s: (_zero(s), _zero(s)),
                    lambda a, d, x: (1.0, 0.0, 0.0)),
    "alpha": TermSpec("α", (), lambda s: s.alpha, 1.0, lambda s: (_unit(s), _zero(s)),
                      lambda a, d, x: (a, 1.0, 0.0)),
    "alpha2": TermSpec("α²", (), lambda s: s.alpha**2, 5.0,
                       lambda s: (2.0 * s.alpha, _zero(s)),
                       lambda a, d, x: (a * a, 2.0 * a, 0.0)),
    "alpha3": TermSpec("α³", (), lambda s: s.alpha**3, 100.0,
                       lambda s: (3.0 * s.alpha**2, _zero(s)),
                       lambda a, d, x: (a**3, 3.0 * (a * a), 0.0)),
    "de": TermSpec("δe", (), lambda s: s.elevator, 1.0, lambda s: (_zero(s), _unit(s)),
                   lambda a, d, x: (d, 0.0, 1.0)),
    "de2": TermSpec("δe²", (), lambda s: s.elevator**2, 1.0,
                    lambda s: (_zero(s), 2.0 * s.elevator),
                    lambda a, d, x: (d * d, 0.0, 2.0 * d)),
    "de3": TermSpec("δe³", (), lambda s: s.elevator**3, 10.0,
                    lambda s: (_zero(s), 3.0 * s.elevator**2),
                    lambda a, d, x: (d**3, 0.0, 3.0 * (d * d))),
    "alpha_de": TermSpec("α·δe", (), lambda s: s.alpha * s.elevator, 10.0,
                         lambda s: (s.elevator.copy(), s.alpha.copy()),
                         lambda a, d, x: (a * d, d, a)),
    "qhat": TermSpec("q̂ = Q·c̄/(2V), extra signal 'qhat'", ("qhat",), _extra("qhat"), 100.0,
                     row=_extra_row("qhat")),
    "mach": TermSpec("Mach number, extra signal 'mach'", ("mach",), _extra("mach"), 0.01,
                     row=_extra_row("mach")),
    "qbar": TermSpec("dynamic pressure q̄ = ½ρV² in units of 1000 psf, extra signal 'qbar'",
                     ("qbar",), _extra("qbar"), 0.01, row=_extra_row("qbar")),
    "eta1": TermSpec("first bending mode η1, extra signal 'eta1'", ("eta1",), _extra("eta1"),
                     0.5, row=_extra_row("eta1")),
    "eta2": TermSpec("second bending mode η2, extra signal 'eta2'", ("eta2",), _extra("eta2"),
                     0.5, row=_extra_row("eta2")),
    "de_rate": TermSpec("δe rate, rad/s, extra signal 'de_rate' (a lag: δe(t−τ) ≈ δe − τ·δe')",
                        ("de_rate",), _extra("de_rate"), 0.05, row=_extra_row("de_rate")),
})


def _known_terms() -> str:
    return ", ".join(VOCABULARY)


@dataclass(frozen=True)
class Term:
    """A regressor of one channel, by vocabulary name, with an optional prior override.

    ``prior_mean``/``prior_sigma`` None: for a published coefficient the published value and
    ``TwinConfig.prior_relative_sigma`` × |value|; otherwise 0 and the vocabulary default.
    """

    name: str
    prior_mean: float | None = None
    prior_sigma: float | None = None

    def __post_init__(self) -> None:
        if self.name not in VOCABULARY:
            raise ValueError(f"unknown term name {self.name!r}: known terms are "
                             f"{_known_terms()}")
        if self.prior_sigma is not None and not self.prior_sigma > 0.0:
            raise ValueError(f"prior_sigma of term {self.name!r} must be > 0, "
                             f"got {self.prior_sigma}")

    @property
    def spec(self) -> TermSpec:
        return VOCABULARY[self.name]

    def column(self, samples: Samples) -> np.ndarray:
        """The regressor column of this term, shape (n,)."""
        return np.asarray(self.spec.column(samples), dtype=float)

    def partials(self, samples: Samples) -> tuple[np.ndarray, np.ndarray]:
        """(∂column/∂α, ∂column/∂δe), each shape (n,)."""
        da, de = self.spec.partials(samples)
        return np.asarray(da, dtype=float), np.asarray(de, dtype=float)

    def coefficient_name(self, channel: str) -> str:
        """``<channel>_<term>``, with ``one`` → ``0``: CL_alpha, CD_0, CM_de (= c_e), …"""
        return f"{channel}_{'0' if self.name == 'one' else self.name}"


def _terms(values) -> tuple[Term, ...]:
    out = []
    for v in values:
        out.append(v if isinstance(v, Term) else Term(str(v)))
    return tuple(out)


# ----------------------------------------------------------------------------------------------
# Model structure
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ModelStructure:
    """Which terms each channel has, in order. Adding a term is a new structure::

        s = ModelStructure.published()
        s3 = dataclasses.replace(s, CL=s.CL + (Term("alpha3"),))

    Term names are from :data:`VOCABULARY`; plain strings are accepted and converted.

    ``elevator_delay_s`` (s, 0 = none, at most :data:`MAX_ELEVATOR_DELAY_S`): the aerodynamics
    sees the elevator position τ late, δe_aero(t) = δe_servo(t − τ) (what ``hfv analyze``
    reports as ``elevator_delay``). The flight computer then feeds the twin δe(t − τ) in every
    δe term and predicts the state τ ahead through the elevator positions already on their way
    before it computes a command (``onboard.flight_computer``; a Smith-predictor-like delay
    compensation).
    """

    CL: tuple[Term, ...]
    CD: tuple[Term, ...]
    CM: tuple[Term, ...]
    elevator_delay_s: float = 0.0

    def __post_init__(self) -> None:
        tau = self.elevator_delay_s
        if isinstance(tau, bool) or not isinstance(tau, (int, float)) or not (
                math.isfinite(tau) and 0.0 <= tau <= MAX_ELEVATOR_DELAY_S):
            raise ValueError(f"elevator_delay_s must be a number of seconds in [0, "
                             f"{MAX_ELEVATOR_DELAY_S}], got {tau!r}")
        object.__setattr__(self, "elevator_delay_s", float(tau))
        for channel in CHANNELS:
            terms = _terms(getattr(self, channel))
            if not terms:
                raise ValueError(f"channel {channel} has no terms")
            names = [t.name for t in terms]
            dupes = sorted({n for n in names if names.count(n) > 1})
            if dupes:
                raise ValueError(f"channel {channel} lists term(s) {dupes} more than once")
            object.__setattr__(self, channel, terms)

    @classmethod
    def published(cls) -> ModelStructure:
        """Eq. (3) of the paper: C_L = [α, δe, 1], C_D = [α², α, δe², δe, 1],
        C_M = [α², α, δe, 1] (the CM ``de`` coefficient is c_e = CM_de)."""
        return cls(CL=_terms(("alpha", "de", "one")),
                   CD=_terms(("alpha2", "alpha", "de2", "de", "one")),
                   CM=_terms(("alpha2", "alpha", "de", "one")))

    def terms(self, channel: str) -> tuple[Term, ...]:
        if channel not in CHANNELS:
            raise ValueError(f"unknown channel {channel!r}: channels are {CHANNELS}")
        return getattr(self, channel)

    def coefficient_names(self, channel: str | None = None) -> tuple[str, ...]:
        """Coefficient names of one channel, or of all channels in CL, CD, CM order."""
        channels = CHANNELS if channel is None else (channel,)
        return tuple(t.coefficient_name(c) for c in channels for t in self.terms(c))

    def signals(self) -> tuple[str, ...]:
        """The extra signals (beyond α, δe) that the terms need."""
        return tuple(sorted({s for c in CHANNELS for t in self.terms(c) for s in t.spec.signals}))

    def is_published(self) -> bool:
        """True when the structure has exactly the twelve published coefficients."""
        return sorted(self.coefficient_names()) == sorted(AeroCoefficients.names())

    def regressors(self, channel: str, samples: Samples) -> np.ndarray:
        """The regressor matrix X of a channel, shape (n, p)."""
        return np.column_stack([t.column(samples) for t in self.terms(channel)])

    def regressor_partials(self, channel: str,
                           samples: Samples) -> tuple[np.ndarray, np.ndarray]:
        """(∂X/∂α, ∂X/∂δe) of a channel, each shape (n, p)."""
        parts = [t.partials(samples) for t in self.terms(channel)]
        return (np.column_stack([q[0] for q in parts]), np.column_stack([q[1] for q in parts]))

    def regressor_row(self, channel: str, alpha: float, elevator: float,
                      extra: Mapping[str, float] | None = None
                      ) -> tuple[list[float], list[float], list[float]] | None:
        """One sample's row of X, ∂X/∂α, ∂X/∂δe in plain floats (bit for bit row 0 of
        :meth:`regressors` and :meth:`regressor_partials` of that one sample; tested); None
        when a term has no float form (:attr:`TermSpec.row`)."""
        extra = {} if extra is None else extra
        x, ja, je = [], [], []
        for t in self.terms(channel):
            row = t.spec.row
            if row is None:
                return None
            v, da, de = row(alpha, elevator, extra)
            x.append(v)
            ja.append(da)
            je.append(de)
        return x, ja, je

    # --- serialisation -----------------------------------------------------------------------

    def to_dict(self) -> dict:
        """Plain data: ``{"format", "version", "CL": [names], ..., "prior": {coef: {...}}}``,
        and ``"elevator_delay_s"`` when it is not 0."""
        out: dict = {"format": STRUCTURE_FORMAT, "version": STRUCTURE_VERSION}
        if self.elevator_delay_s:
            out["elevator_delay_s"] = self.elevator_delay_s
        prior: dict = {}
        for c in CHANNELS:
            out[c] = [t.name for t in self.terms(c)]
            for t in self.terms(c):
                entry = {}
                if t.prior_mean is not None:
                    entry["mean"] = float(t.prior_mean)
                if t.prior_sigma is not None:
                    entry["sigma"] = float(t.prior_sigma)
                if entry:
                    prior[t.coefficient_name(c)] = entry
        if prior:
            out["prior"] = prior
        return out

    @classmethod
    def from_dict(cls, data: Mapping) -> ModelStructure:
        """Inverse of :meth:`to_dict`; refuses unknown keys, term names and prior entries."""
        allowed = {"format", "version", "prior", "elevator_delay_s", *CHANNELS}
        unknown = sorted(set(data) - allowed)
        if unknown:
            raise ValueError(f"unknown key(s) {unknown} in model structure: allowed are "
                             f"{sorted(allowed)}")
        if data.get("format", STRUCTURE_FORMAT) != STRUCTURE_FORMAT:
            raise ValueError(f"not a twin model structure: format = {data.get('format')!r}")
        if int(data.get("version", STRUCTURE_VERSION)) != STRUCTURE_VERSION:
            raise ValueError(f"unsupported structure version {data.get('version')!r}")
        missing = [c for c in CHANNELS if c not in data]
        if missing:
            raise ValueError(f"model structure lacks channel(s) {missing}")
        prior = dict(data.get("prior", {}))
        channels = {}
        for c in CHANNELS:
            names = data[c]
            if isinstance(names, str) or not isinstance(names, Sequence):
                raise ValueError(f"channel {c} must be a list of term names, got {names!r}")
            terms = []
            for name in names:
                if not isinstance(name, str):
                    raise ValueError(f"channel {c}: term names are strings, got {name!r}")
                if name not in VOCABULARY:
                    raise ValueError(f"unknown term name {name!r} in channel {c}: known terms "
                                     f"are {_known_terms()}")
                coef = Term(name).coefficient_name(c)
                entry = dict(prior.pop(coef, {}))
                bad = sorted(set(entry) - {"mean", "sigma"})
                if bad:
                    raise ValueError(f"prior of {coef}: unknown key(s) {bad} (mean, sigma)")
                terms.append(Term(name, entry.get("mean"), entry.get("sigma")))
            channels[c] = tuple(terms)
        if prior:
            raise ValueError(f"prior given for coefficient(s) {sorted(prior)} that the "
                             "structure does not have")
        return cls(**channels, elevator_delay_s=data.get("elevator_delay_s", 0.0))

    def to_toml(self) -> str:
        """TOML text (readable by :func:`tomllib.loads` and :meth:`from_toml`)."""
        d = self.to_dict()
        lines = ["# HFV digital-twin model structure (onboard/twin.py; onboard --twin-model FILE)",
                 f'format = "{d["format"]}"', f"version = {d['version']}"]
        if "elevator_delay_s" in d:
            lines.append(f"elevator_delay_s = {_toml_float(d['elevator_delay_s'])}  # s")
        for c in CHANNELS:
            lines.append(f"{c} = [{', '.join(json.dumps(n) for n in d[c])}]")
        for coef, entry in d.get("prior", {}).items():
            lines.append("")
            lines.append(f"[prior.{coef}]")
            lines.extend(f"{k} = {_toml_float(v)}" for k, v in entry.items())
        return "\n".join(lines) + "\n"

    @classmethod
    def from_toml(cls, text: str) -> ModelStructure:
        return cls.from_dict(tomllib.loads(text))

    def save(self, path: str | Path) -> None:
        """Write to ``path``: JSON if it ends in ``.json``, TOML otherwise."""
        path = Path(path)
        if path.suffix.lower() == ".json":
            path.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
        else:
            path.write_text(self.to_toml())

    @classmethod
    def load(cls, path: str | Path) -> ModelStructure:
        """Read a structure file (``.json`` as JSON, anything else as TOML), or a packaged one
        by name (``"pitch_damping"``: :data:`MODEL_DIR`). As for scenarios, a ``Path`` or a
        string with a path separator or ending in ``.toml``/``.json`` is a file, anything else
        a name; an unknown name raises ValueError listing the packaged ones."""
        path = model_path(path)
        text = path.read_text()
        try:
            data = json.loads(text) if path.suffix.lower() == ".json" else tomllib.loads(text)
        except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
            raise ValueError(f"{path}: not a readable model structure file: {exc}") from exc
        try:
            return cls.from_dict(data)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from exc


#: The model structures shipped with the package (``--twin-model NAME``): the ones the README
#: and docs/effects.md fly, written by ``hfv analyze --write-model``.
MODEL_DIR = Path(__file__).resolve().parent / "models"


def available_models() -> list[str]:
    """The names of the packaged model structures (files of :data:`MODEL_DIR`)."""
    return sorted(p.stem for p in MODEL_DIR.glob("*.toml"))


def model_path(path_or_name: str | Path) -> Path:
    """The file of a model structure given as a path or as a packaged model's name."""
    text = str(path_or_name)
    if (isinstance(path_or_name, Path) or "/" in text or "\\" in text
            or text.lower().endswith((".toml", ".json"))):
        return Path(path_or_name)
    path = MODEL_DIR / f"{text}.toml"
    if not path.is_file():
        raise ValueError(f"twin model {text!r}: no such packaged model; available: "
                         f"{', '.join(available_models())} (or give a file's path)")
    return path


def _toml_float(v: float) -> str:
    if math.isnan(v):
        return "nan"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return repr(float(v))


# ----------------------------------------------------------------------------------------------
# Prior and envelope
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Prior:
    """Gaussian prior of one channel's coefficients, N(mean, covariance), shape (p,), (p, p)."""

    mean: np.ndarray
    covariance: np.ndarray

    @classmethod
    def independent(cls, mean, sigma) -> Prior:
        """Independent coefficients: covariance diag(σ²)."""
        sigma = np.asarray(sigma, dtype=float)
        return cls(np.asarray(mean, dtype=float).copy(), np.diag(sigma**2))

    @property
    def sigma(self) -> np.ndarray:
        """Marginal standard deviations √diag(covariance)."""
        return np.sqrt(np.diag(self.covariance))


def prior_for(structure: ModelStructure, published: AeroCoefficients | None = None,
              relative_sigma: float = 0.2) -> dict[str, Prior]:
    """The prior of each channel.

    A published coefficient (one of the twelve :class:`AeroCoefficients` fields): mean = the
    published value, σ = ``relative_sigma`` × |value| (20 % by default: the order of
    wind-tunnel-to-flight differences). Any other coefficient: mean 0, σ = the vocabulary
    default. A :class:`Term` 's own ``prior_mean``/``prior_sigma`` override both.
    """
    published = nominal().aero if published is None else published
    table = dict(zip(AeroCoefficients.names(), published.as_array(), strict=True))
    out = {}
    for c in CHANNELS:
        mean, sigma = [], []
        for t in structure.terms(c):
            name = t.coefficient_name(c)
            if name in table:
                m, s = table[name], relative_sigma * abs(table[name])
            else:
                m, s = 0.0, t.spec.default_prior_sigma
            if t.prior_mean is not None:
                m = t.prior_mean
            if t.prior_sigma is not None:
                s = t.prior_sigma
            if not s > 0.0:
                raise ValueError(f"prior σ of {name} must be > 0 (give prior_sigma)")
            mean.append(m)
            sigma.append(s)
        out[c] = Prior.independent(mean, sigma)
    return out


#: Default ranges of the extra signals over the envelope (our choice): q̂ for |Q| ≤ 0.045 rad/s
#: at 7700 ft/s with c̄ = 17 ft; Mach of the paper's corridor; q̄/1000 psf around its 2000 psf
#: (85 000 ft, 7702 ft/s); bending modes; servo rates.
DEFAULT_EXTRA_RANGES: Mapping[str, tuple[float, float]] = {
    "qhat": (-5e-5, 5e-5), "mach": (6.0, 9.0), "qbar": (1.5, 2.5), "eta1": (-0.01, 0.01),
    "eta2": (-0.01, 0.01), "de_rate": (-0.5, 0.5),
}


@dataclass(frozen=True)
class Envelope:
    """The flight envelope over which predictions must hold (the information measure).

    α ∈ [0°, 6°], δe ∈ [−10°, 25°] by default (rad); extra signals over their range,
    independently of α, δe. A grid of ``n_alpha`` × ``n_elevator`` × 3 per extra signal.
    """

    alpha: tuple[float, float] = (0.0, math.radians(6.0))
    elevator: tuple[float, float] = (math.radians(-10.0), math.radians(25.0))
    extra: Mapping[str, tuple[float, float]] = field(
        default_factory=lambda: dict(DEFAULT_EXTRA_RANGES))
    n_alpha: int = 13
    n_elevator: int = 15

    def samples(self, signals: Sequence[str] = ()) -> Samples:
        """The envelope grid as :class:`Samples` (with the given extra signals)."""
        axes = [np.linspace(*self.alpha, self.n_alpha),
                np.linspace(*self.elevator, self.n_elevator)]
        for name in signals:
            if name not in self.extra:
                raise ValueError(f"envelope has no range for extra signal {name!r}")
            axes.append(np.linspace(*self.extra[name], 3))
        grid = [g.ravel() for g in np.meshgrid(*axes, indexing="ij")]
        return Samples(grid[0], grid[1], dict(zip(signals, grid[2:], strict=True)))


# ----------------------------------------------------------------------------------------------
# Pure least-squares functions (the functional core; DigitalTwin uses exactly these)
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LeastSquaresFit:
    """Data-only least squares θ_LS = argmin ‖y − Xθ‖² (the paper's DT algorithm)."""

    theta: np.ndarray  # (p,), minimum-norm (in column-scaled coordinates) when rank < p
    covariance: np.ndarray  # σ²_LS (XᵀX)⁻¹, (p, p); inf on the diagonal when rank < p
    sigma2: float  # σ²_LS = RSS/(N − rank), nan when N ≤ rank
    rss: float
    rank: int
    condition: float  # cond of the column-normalised XᵀX (= cond(X_scaled)²), inf if singular

    @property
    def sigmas(self) -> np.ndarray:
        """Standard error of each coefficient, √diag(σ² (XᵀX)⁻¹)."""
        return np.sqrt(np.diag(self.covariance))


def least_squares(x: np.ndarray, y: np.ndarray, rcond: float = 1e-10) -> LeastSquaresFit:
    """Least squares by SVD of X with unit-norm columns (cond(XᵀX) = cond(X)²).

    θ_LS = (XᵀX)⁻¹Xᵀy;  σ²_LS = ‖y − Xθ_LS‖²/(N − p);  Cov = σ²_LS (XᵀX)⁻¹.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    n, p = x.shape
    if n == 0:
        return LeastSquaresFit(np.zeros(p), np.diag(np.full(p, np.inf)), math.nan, 0.0, 0,
                               math.inf)
    scale = np.linalg.norm(x, axis=0)
    scale[scale == 0.0] = 1.0
    xs = x / scale
    u, sv, vt = np.linalg.svd(xs, full_matrices=False)
    keep = sv > rcond * sv[0] if sv[0] > 0 else np.zeros_like(sv, dtype=bool)
    rank = int(keep.sum())
    # θ_s = V S⁻¹ Uᵀ y over the kept singular values; θ = θ_s / scale
    coef = (u[:, keep].T @ y) / sv[keep]
    theta = (vt[keep].T @ coef) / scale
    resid = y - x @ theta
    rss = float(resid @ resid)
    dof = n - rank
    sigma2 = rss / dof if dof > 0 else math.nan
    if rank == p and sv.size == p:
        condition = float((sv[0] / sv[-1]) ** 2)
        # (XᵀX)⁻¹ = diag(1/scale) V S⁻² Vᵀ diag(1/scale)
        inv = (vt.T / sv**2) @ vt / np.outer(scale, scale)
        covariance = (sigma2 if dof > 0 else math.inf) * inv
    else:
        condition = math.inf
        covariance = np.diag(np.full(p, np.inf))
    return LeastSquaresFit(theta, covariance, sigma2, rss, rank, condition)


def regressor_noise(partials_alpha: np.ndarray, partials_elevator: np.ndarray,
                    sigma_alpha: float, sigma_elevator: float) -> np.ndarray:
    """Σ_u = Σ_i Cov(noise of row i): the part of XᵀX that sensor noise on α, δe adds.

    Row i of X seen with α + e_α, δe + e_δ (white, σ_α, σ_δ) is χ_i + J_α,i e_α + J_δ,i e_δ, so
    E[XᵀX] = X_trueᵀX_true + Σ_u with Σ_u = σ_α² J_αᵀJ_α + σ_δ² J_δᵀJ_δ (first order).
    """
    return (sigma_alpha**2 * (partials_alpha.T @ partials_alpha)
            + sigma_elevator**2 * (partials_elevator.T @ partials_elevator))


@dataclass(frozen=True, eq=False)
class WhitenedUpdate:
    """The data update of a window in the coordinates z = L⁻¹(θ − m) of a prior N(m, L Lᵀ).

    F_c = Lᵀ(XᵀX − Σ_u)L/σ² = V diag(λ) Vᵀ: the information of the data, less what sensor
    noise on the regressors fakes. Direction v_j counts only when λ_j > 0 and
    λ_j ≥ γ·v_jᵀ(LᵀΣ_uL/σ²)v_j (the excitation is γ times the noise in it); the others
    are left to the prior, so in steady flight (Remark 2) sensor jitter is not taken for data.
    """

    vectors: np.ndarray  # (p, k) kept directions
    values: np.ndarray  # (k,) their information λ
    all_values: np.ndarray  # (p,) information of every eigen-direction, 0 where dropped
    all_vectors: np.ndarray  # (p, p)

    @property
    def covariance(self) -> np.ndarray:
        """Cov(z | y) = I − V_k diag(λ/(1+λ)) V_kᵀ  (= (I + F_c)⁻¹ when every direction counts)."""
        v = self.vectors
        return np.eye(self.all_vectors.shape[0]) - (v * (self.values / (1.0 + self.values))) @ v.T

    def solve(self, b: np.ndarray) -> np.ndarray:
        """E[z | y] = V_k diag(1/(1+λ)) V_kᵀ b."""
        v = self.vectors
        return v @ ((v.T @ b) / (1.0 + self.values))


#: Machine epsilon of float64.
_EPS = float(np.finfo(float).eps)


def whitened_update(xtx: np.ndarray, chol: np.ndarray, noise_var: float,
                    noise_xtx: np.ndarray | None = None,
                    excitation_snr: float = 10.0) -> WhitenedUpdate:
    """Eigen-analysis of the data information in the whitened coordinates of ``chol`` (L)."""
    p = xtx.shape[0]
    f = chol.T @ xtx @ chol / noise_var
    fu = np.zeros((p, p)) if noise_xtx is None else chol.T @ noise_xtx @ chol / noise_var
    lam, vec = np.linalg.eigh(0.5 * (f - fu + (f - fu).T))
    fake = np.einsum("ij,ik,kj->j", vec, fu, vec)  # v_jᵀ F_u v_j
    # λ_j > 0 beyond rounding: LAPACK's eigenvalues are exact to ~p ε max|λ|, so below that a
    # sign is noise (a window of fewer samples than terms has such null directions)
    keep = (lam > p * _EPS * float(np.abs(lam).max())) & (lam >= excitation_snr * fake)
    all_values = np.where(keep, lam, 0.0)
    return WhitenedUpdate(vec[:, keep], lam[keep], all_values, vec)


def bayesian_least_squares(x: np.ndarray, y: np.ndarray, prior: Prior, noise_var: float,
                           noise_xtx: np.ndarray | None = None,
                           excitation_snr: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """Posterior mean and covariance of θ with prior N(m, Σ0) and noise variance σ².

    With Σ0 = L Lᵀ (Cholesky), z = L⁻¹(θ − m), F_c from :func:`whitened_update`:
    θ = m + L E[z|y],  E[z|y] = (I + F_c)⁻¹ b,  b = Lᵀ(Xᵀy − (XᵀX − Σ_u) m)/σ²,
    P = L Cov(z|y) Lᵀ,  restricted to the directions the data excite (see WhitenedUpdate).
    With Σ_u = 0 this is the textbook posterior θ = (Σ0⁻¹ + XᵀX/σ²)⁻¹(Σ0⁻¹m + Xᵀy/σ²),
    P = (Σ0⁻¹ + XᵀX/σ²)⁻¹; with Σ_u it is bias-compensated least squares (errors in α, δe).
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.shape[0] == 0:
        return prior.mean.copy(), prior.covariance.copy()
    chol = np.linalg.cholesky(prior.covariance)
    xtx = x.T @ x
    corrected = xtx if noise_xtx is None else xtx - noise_xtx
    update = whitened_update(xtx, chol, noise_var, noise_xtx, excitation_snr)
    b = chol.T @ (x.T @ y - corrected @ prior.mean) / noise_var
    theta = prior.mean + chol @ update.solve(b)
    covariance = chol @ update.covariance @ chol.T
    return theta, 0.5 * (covariance + covariance.T)


def _spd_inverse(a: np.ndarray) -> np.ndarray:
    """Inverse of a symmetric positive-definite matrix by Cholesky, returned symmetric."""
    inv_chol = np.linalg.inv(np.linalg.cholesky(a))
    return inv_chol.T @ inv_chol


def chained_prior(previous: Prior, anchor: Prior, memory: float) -> Prior:
    """The prior of a window from the posterior of an earlier, disjoint window.

    Information form, forgetting towards the anchor (the published or relaxed prior):
    Λ = λ P_prev⁻¹ + (1 − λ) Σ_a⁻¹,   m = Λ⁻¹ (λ P_prev⁻¹ θ_prev + (1 − λ) Σ_a⁻¹ m_a).
    λ = ``memory`` ∈ [0, 1): 0 is the anchor alone (the paper's window, regularised); with
    λ > 0 data of earlier windows count with weight λ, λ², … (about 1/(1 − λ) windows), and in
    directions no window informs the information stays that of the anchor (no wind-up).
    Computed in anchor-whitened coordinates (Σ_a = La Laᵀ) for conditioning.
    """
    if memory <= 0.0:
        return anchor
    la = np.linalg.cholesky(anchor.covariance)
    la_inv = np.linalg.inv(la)
    p_prev = la_inv @ previous.covariance @ la_inv.T  # whitened previous posterior
    d_prev = la_inv @ (previous.mean - anchor.mean)
    info_prev = _spd_inverse(p_prev)
    info = memory * info_prev + (1.0 - memory) * np.eye(la.shape[0])
    cov_w = _spd_inverse(info)
    mean_w = cov_w @ (memory * info_prev @ d_prev)
    covariance = la @ cov_w @ la.T
    return Prior(anchor.mean + la @ mean_w, 0.5 * (covariance + covariance.T))


@dataclass(frozen=True)
class Information:
    """How much the data of one channel tell, relative to the reference prior."""

    variance_ratio: float  # ρ = tr(W P_ref)/tr(W Σ_ref): envelope variance the data leave
    min_information: float  # smallest λ of F_c (0 for a direction left to the prior)
    weakest: np.ndarray  # unit vector (reference-whitened coordinates) of that direction,
    # its largest component positive
    directions: int  # how many of the p directions the data excite


def information(x: np.ndarray, noise_var: float, reference_sigma: np.ndarray,
                envelope_moment: np.ndarray, noise_xtx: np.ndarray | None = None,
                excitation_snr: float = 10.0) -> Information:
    """Information measures of a window; ``envelope_moment`` is W = GᵀG/M (p×p).

    ρ = tr(W P_ref)/tr(W Σ_ref), P_ref = D Cov(z|y) D the posterior under the reference
    prior N(·, D²) (D = diag(reference σ)). ρ does not depend on y, only on the design.
    """
    d = np.asarray(reference_sigma, dtype=float)
    x = np.asarray(x, dtype=float)
    update = whitened_update(x.T @ x, np.diag(d), noise_var, noise_xtx, excitation_snr)
    wd = envelope_moment * np.outer(d, d)  # D W D
    ratio = float(np.trace(wd @ update.covariance) / np.trace(wd))
    j = int(np.argmin(update.all_values))
    weakest = update.all_vectors[:, j]
    # an eigenvector's sign is arbitrary: report the one whose largest component is positive
    if weakest[int(np.argmax(np.abs(weakest)))] < 0.0:
        weakest = -weakest
    return Information(ratio, float(update.all_values[j]), weakest, int(update.values.size))


# ----------------------------------------------------------------------------------------------
# The hot path of DigitalTwin.solve: the functions above as compiled kernels (tests/test_twin.py
# checks that both give the same estimates: decisions identical, floats to rounding)
# ----------------------------------------------------------------------------------------------
#
# On 3×3 … 8×8 matrices and a 50-row window, numpy's per-call overhead (1–7 µs a call, ~70
# calls a channel) costs far more than the arithmetic. The kernels below do the very equations
# of least_squares, regressor_noise, whitened_update, bayesian_least_squares, information
# (:func:`_fit_kernel`, one call a channel) and chained_prior (:func:`_chain_kernel`) in
# numba, written out: loops for the small products, a Cholesky factor, a thin SVD (Householder
# QR then one-sided Jacobi) and a symmetric eigen-analysis (cyclic Jacobi), each backward
# stable as LAPACK's. The sums are taken in another order than numpy's BLAS and LAPACK's, so
# the results agree with the clear path to rounding, not bit for bit: the windows are
# ill-conditioned (cond of the scaled XᵀX up to 1e15 in flight), and what the data barely
# inform moves with rounding as the clear path itself does (tests/test_twin.py states the
# tolerances). A failure (a prior that is not positive definite, non-finite data) raises
# LinAlgError, and the solve then takes the clear path, which reports it as before.

try:
    from numba import njit
except ImportError:  # pragma: no cover - without numba the twin takes the clear path
    njit = None


def _congruence(c: np.ndarray, a: np.ndarray, scale: float) -> np.ndarray:
    """Cᵀ A C · scale, (p, p)."""
    p = a.shape[0]
    ac = np.zeros((p, p))
    for i in range(p):
        for k in range(p):
            aik = a[i, k]
            for j in range(p):
                ac[i, j] += aik * c[k, j]
    out = np.zeros((p, p))
    for i in range(p):
        for k in range(p):
            cki = c[k, i] * scale
            for j in range(p):
                out[i, j] += cki * ac[k, j]
    return out


def _eigh_kernel(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (ascending) and eigenvectors (columns) of a small symmetric matrix by
    cyclic Jacobi rotations (as accurate as LAPACK's eigh: each eigenvalue to ~ε‖A‖; on
    p ≤ 8 several times cheaper than the call into LAPACK)."""
    p = a.shape[0]
    d = a.copy()
    v = np.eye(p)
    for sweep in range(60):
        off = 0.0
        for i in range(p):
            for j in range(i + 1, p):
                off += abs(d[i, j])
        if off == 0.0:
            break
        for i in range(p):
            for j in range(i + 1, p):
                aij = d[i, j]
                g = 100.0 * abs(aij)
                if sweep > 3 and abs(d[i, i]) + g == abs(d[i, i]) \
                        and abs(d[j, j]) + g == abs(d[j, j]):
                    d[i, j] = d[j, i] = 0.0  # below the rounding of both diagonals
                    continue
                if aij == 0.0:
                    continue
                h = d[j, j] - d[i, i]
                if abs(h) + g == abs(h):
                    t = aij / h
                else:
                    theta = 0.5 * h / aij
                    t = 1.0 / (abs(theta) + math.sqrt(1.0 + theta * theta))
                    if theta < 0.0:
                        t = -t
                c = 1.0 / math.sqrt(1.0 + t * t)
                sn = t * c
                # rotate rows/columns i, j of d and columns i, j of v
                for k in range(p):
                    dki, dkj = d[k, i], d[k, j]
                    d[k, i] = c * dki - sn * dkj
                    d[k, j] = sn * dki + c * dkj
                for k in range(p):
                    dik, djk = d[i, k], d[j, k]
                    d[i, k] = c * dik - sn * djk
                    d[j, k] = sn * dik + c * djk
                d[i, j] = d[j, i] = 0.0
                for k in range(p):
                    vki, vkj = v[k, i], v[k, j]
                    v[k, i] = c * vki - sn * vkj
                    v[k, j] = sn * vki + c * vkj
    lam = np.empty(p)
    for i in range(p):
        lam[i] = d[i, i]
    order = np.argsort(lam)
    vec = np.empty((p, p))
    for j in range(p):
        for k in range(p):
            vec[k, j] = v[k, order[j]]
    return lam[order], vec


def _svd_kernel(xs: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The thin SVD xs = U S Vᵀ (n × p, n ≥ p) as (S descending, Vᵀ, Uᵀy): Householder QR
    xs = Q R (Qᵀ applied to y alongside), then one-sided Jacobi rotations on R until its
    columns are orthogonal to rounding (R = U_R S Vᵀ, U = Q U_R). Backward stable as LAPACK's
    SVD; on 50 × 5 a fraction of the call into it."""
    n, p = xs.shape
    r = np.empty((n, p + 1))  # [xs | y], reduced in place to [R | Qᵀy]
    for i in range(n):
        for j in range(p):
            r[i, j] = xs[i, j]
        r[i, p] = y[i]
    v = np.empty(n)
    for k in range(p):
        norm2 = 0.0
        for i in range(k, n):
            norm2 += r[i, k] * r[i, k]
        if norm2 == 0.0:
            continue
        alpha = -math.sqrt(norm2) if r[k, k] >= 0.0 else math.sqrt(norm2)
        vv = 0.0
        for i in range(k, n):
            v[i] = r[i, k]
        v[k] -= alpha
        for i in range(k, n):
            vv += v[i] * v[i]
        for j in range(k, p + 1):  # H = I − 2 v vᵀ/(vᵀv) on the remaining columns
            sj = 0.0
            for i in range(k, n):
                sj += v[i] * r[i, j]
            sj *= 2.0 / vv
            for i in range(k, n):
                r[i, j] -= sj * v[i]
    a = np.zeros((p, p))
    for i in range(p):
        for j in range(i, p):
            a[i, j] = r[i, j]
    vec = np.eye(p)
    for _sweep in range(60):
        rotated = False
        for i in range(p):
            for j in range(i + 1, p):
                al = be = ga = 0.0
                for k in range(p):
                    al += a[k, i] * a[k, i]
                    be += a[k, j] * a[k, j]
                    ga += a[k, i] * a[k, j]
                if ga == 0.0 or abs(ga) <= _EPS * math.sqrt(al * be):
                    continue
                rotated = True
                zeta = (be - al) / (2.0 * ga)
                t = 1.0 / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                if zeta < 0.0:
                    t = -t
                c = 1.0 / math.sqrt(1.0 + t * t)
                sn = c * t
                for k in range(p):
                    aki, akj = a[k, i], a[k, j]
                    a[k, i] = c * aki - sn * akj
                    a[k, j] = sn * aki + c * akj
                    vki, vkj = vec[k, i], vec[k, j]
                    vec[k, i] = c * vki - sn * vkj
                    vec[k, j] = sn * vki + c * vkj
        if not rotated:
            break
    sv = np.empty(p)
    uty = np.empty(p)
    for j in range(p):
        s2 = 0.0
        proj = 0.0
        for k in range(p):
            s2 += a[k, j] * a[k, j]
            proj += a[k, j] * r[k, p]
        sv[j] = math.sqrt(s2)
        uty[j] = proj / sv[j] if sv[j] > 0.0 else 0.0  # u_jᵀ y, u_j = Q a_j/σ_j
    order = np.argsort(-sv)
    vt = np.empty((p, p))
    for j in range(p):
        for k in range(p):
            vt[j, k] = vec[k, order[j]]
    return sv[order], vt, uty[order]


def _whitened_kernel(xtx: np.ndarray, noise_xtx: np.ndarray, chol: np.ndarray,
                     noise_var: float, excitation_snr: float):
    """:func:`whitened_update`: (λ, V, keep mask, Cov(z|y))."""
    p = xtx.shape[0]
    inv_var = 1.0 / noise_var
    f = _congruence(chol, xtx, inv_var)  # F = Lᵀ XᵀX L/σ²
    fu = _congruence(chol, noise_xtx, inv_var)  # F_u = Lᵀ Σ_u L/σ²
    d = np.empty((p, p))
    for i in range(p):
        for j in range(p):
            d[i, j] = 0.5 * ((f[i, j] - fu[i, j]) + (f[j, i] - fu[j, i]))
    lam, vec = _eigh_kernel(d)
    keep = np.zeros(p, dtype=np.bool_)
    tiny = 0.0  # λ_j > 0 beyond rounding (whitened_update)
    for j in range(p):
        tiny = max(tiny, abs(lam[j]))
    tiny *= p * _EPS
    cov_z = np.eye(p)
    for j in range(p):
        fake = 0.0  # v_jᵀ F_u v_j
        for i in range(p):
            s = 0.0
            for k in range(p):
                s += fu[i, k] * vec[k, j]
            fake += vec[i, j] * s
        keep[j] = lam[j] > tiny and lam[j] >= excitation_snr * fake
        if keep[j]:
            # Cov(z | y) = I − V_k diag(λ/(1+λ)) V_kᵀ
            w = lam[j] / (1.0 + lam[j])
            for a in range(p):
                for b in range(p):
                    cov_z[a, b] -= w * vec[a, j] * vec[b, j]
    return lam, vec, keep, cov_z


def _fit_kernel(x, y, ja, je, mean, prior_cov, ref_chol, wd, consts):
    """One channel of :meth:`DigitalTwin._fit_clear` (n ≥ 1). ``consts`` = (σ_α², σ_δ², γ,
    ν0 σ0², ν0, tr(W_D)). Returns θ, P, Vᵀ, S and scale of the SVD of the scaled X, the
    weakest direction, and (σ̂², RSS_LS, rank, N − rank, condition, ρ, min λ, directions,
    √diag P)."""
    n, p = x.shape
    sa2, se2, snr, noise_prior, nu0, trace_wd = (consts[0], consts[1], consts[2], consts[3],
                                                 consts[4], consts[5])
    # XᵀX, Xᵀy and Σ_u = σ_α² J_αᵀJ_α + σ_δ² J_δᵀJ_δ  (regressor_noise)
    xtx = np.zeros((p, p))
    jaa = np.zeros((p, p))
    jee = np.zeros((p, p))
    xty = np.zeros(p)
    for r in range(n):
        yr = y[r]
        for i in range(p):
            xi, ai, ei = x[r, i], ja[r, i], je[r, i]
            xty[i] += xi * yr
            for j in range(p):
                xtx[i, j] += xi * x[r, j]
                jaa[i, j] += ai * ja[r, j]
                jee[i, j] += ei * je[r, j]
    noise_xtx = sa2 * jaa + se2 * jee
    # --- least_squares: SVD of X with unit-norm columns
    scale = np.empty(p)
    for j in range(p):
        s = 0.0
        for r in range(n):
            s += x[r, j] * x[r, j]
        s = math.sqrt(s)
        scale[j] = 1.0 if s == 0.0 else s
    xs = np.empty((n, p))
    for r in range(n):
        for j in range(p):
            xs[r, j] = x[r, j] / scale[j]
    if n >= p:
        sv, vt, uty = _svd_kernel(xs, y)
    else:  # fewer samples than terms (after a change): the thin SVD's n values and vectors,
        # of X padded with zero rows (its other p − n singular values are 0 to rounding)
        pad, ypad = np.zeros((p, p)), np.zeros(p)
        pad[:n] = xs
        ypad[:n] = y
        sv, vt, uty = _svd_kernel(pad, ypad)
        sv, vt, uty = sv[:n].copy(), vt[:n].copy(), uty[:n].copy()
    k = sv.size
    rank = 0
    theta_ls = np.zeros(p)
    for j in range(k):
        if sv[0] > 0.0 and sv[j] > 1e-10 * sv[0]:  # keep σ_j > rcond σ_0
            rank += 1
            # θ = V S⁻¹ Uᵀ y / scale over the kept singular values
            coef = uty[j] / sv[j]
            for i in range(p):
                theta_ls[i] += vt[j, i] * coef
    rss = 0.0
    for r in range(n):
        e = y[r]
        for i in range(p):
            e -= x[r, i] * (theta_ls[i] / scale[i])
        rss += e * e
    dof = n - rank
    condition = (sv[0] / sv[k - 1]) ** 2 if rank == p and k == p else math.inf
    # σ̂² = (ν0 σ0² + RSS_LS)/(ν0 + N − rank)
    noise_var = (noise_prior + rss) / (nu0 + max(dof, 0))
    # --- bayesian_least_squares in the prior's whitened coordinates z = L⁻¹(θ − m)
    chol = _cholesky_kernel(prior_cov)
    lam, vec, keep, cov_z = _whitened_kernel(xtx, noise_xtx, chol, noise_var, snr)
    # b = Lᵀ(Xᵀy − (XᵀX − Σ_u)m)/σ̂²
    resid_m = np.empty(p)
    for i in range(p):
        s = xty[i]
        for j in range(p):
            s -= (xtx[i, j] - noise_xtx[i, j]) * mean[j]
        resid_m[i] = s
    b = np.zeros(p)
    for i in range(p):
        for kk in range(p):
            b[i] += chol[kk, i] * resid_m[kk]
        b[i] /= noise_var
    # E[z|y] = V_k diag(1/(1+λ)) V_kᵀ b;  θ = m + L E[z|y]
    z = np.zeros(p)
    for j in range(p):
        if keep[j]:
            vb = 0.0
            for i in range(p):
                vb += vec[i, j] * b[i]
            vb /= 1.0 + lam[j]
            for i in range(p):
                z[i] += vec[i, j] * vb
    theta = mean.copy()
    for i in range(p):
        for j in range(i + 1):
            theta[i] += chol[i, j] * z[j]
    # P = L Cov(z|y) Lᵀ, symmetrised
    lc = np.zeros((p, p))
    for i in range(p):
        for kk in range(i + 1):
            lik = chol[i, kk]
            for j in range(p):
                lc[i, j] += lik * cov_z[kk, j]
    cov = np.zeros((p, p))
    for i in range(p):
        for j in range(p):
            s = 0.0
            for kk in range(j + 1):
                s += lc[i, kk] * chol[j, kk]
            cov[i, j] = s
    cov = 0.5 * (cov + cov.T)
    # --- information: the update under the reference prior N(·, D²), D = diag(σ_ref);
    # ρ = tr(W_D Cov(z|y)_ref)/tr(W_D), the weakest direction
    lam_r, vec_r, keep_r, cov_r = _whitened_kernel(xtx, noise_xtx, ref_chol, noise_var, snr)
    tr = 0.0
    for i in range(p):
        for j in range(p):
            tr += wd[i, j] * cov_r[j, i]
    ratio = tr / trace_wd
    weakest_j, weakest_v, directions = 0, math.inf, 0
    for j in range(p):
        v = lam_r[j] if keep_r[j] else 0.0
        directions += 1 if keep_r[j] else 0
        if v < weakest_v:
            weakest_j, weakest_v = j, v
    weakest = vec_r[:, weakest_j].copy()
    big = 0  # the sign whose largest component is positive (information())
    for i in range(p):
        if abs(weakest[i]) > abs(weakest[big]):
            big = i
    if weakest[big] < 0.0:
        weakest = -weakest
    out = np.empty(8 + p)
    out[:8] = (noise_var, rss, float(rank), float(dof), condition, ratio, weakest_v,
               float(directions))
    for i in range(p):
        out[8 + i] = math.sqrt(cov[i, i])  # posterior σ
    return theta, cov, vt, sv, scale, weakest, out


def _cholesky_kernel(a: np.ndarray) -> np.ndarray:
    """Lower Cholesky factor of a symmetric positive-definite matrix (its lower triangle);
    LinAlgError when it is not positive definite (as np.linalg.cholesky)."""
    p = a.shape[0]
    chol = np.zeros((p, p))
    for j in range(p):
        s = a[j, j]
        for k in range(j):
            s -= chol[j, k] * chol[j, k]
        if not s > 0.0:
            raise np.linalg.LinAlgError("Matrix is not positive definite")
        d = math.sqrt(s)
        chol[j, j] = d
        for i in range(j + 1, p):
            s = a[i, j]
            for k in range(j):
                s -= chol[i, k] * chol[j, k]
            chol[i, j] = s / d
    return chol


def _lower_inverse_kernel(chol: np.ndarray) -> np.ndarray:
    """L⁻¹ of a lower-triangular L (forward substitution), lower-triangular."""
    p = chol.shape[0]
    inv = np.zeros((p, p))
    for j in range(p):
        inv[j, j] = 1.0 / chol[j, j]
        for i in range(j + 1, p):
            s = 0.0
            for k in range(j, i):
                s -= chol[i, k] * inv[k, j]
            inv[i, j] = s / chol[i, i]
    return inv


def _spd_inverse_kernel(a: np.ndarray) -> np.ndarray:
    """:func:`_spd_inverse`: A⁻¹ = L⁻ᵀ L⁻¹, symmetric."""
    p = a.shape[0]
    inv_chol = _lower_inverse_kernel(_cholesky_kernel(a))
    out = np.empty((p, p))
    for i in range(p):
        for j in range(i + 1):
            s = 0.0
            for k in range(i, p):  # (L⁻¹)_ki = 0 for k < i
                s += inv_chol[k, i] * inv_chol[k, j]
            out[i, j] = s
            out[j, i] = s
    return out


def _chain_kernel(prev_mean, prev_cov, anchor_mean, anchor_cov, memory):
    """:func:`chained_prior` (memory > 0): (mean, covariance)."""
    p = prev_mean.size
    la = _cholesky_kernel(anchor_cov)
    la_inv = _lower_inverse_kernel(la)
    # whitened previous posterior P_w = La⁻¹ P_prev La⁻ᵀ, d = La⁻¹(θ_prev − m_a)
    p_prev = _congruence(la_inv.T.copy(), prev_cov, 1.0)
    d_prev = np.zeros(p)
    for i in range(p):
        for k in range(i + 1):
            d_prev[i] += la_inv[i, k] * (prev_mean[k] - anchor_mean[k])
    # Λ = λ P_w⁻¹ + (1 − λ) I  (anchor-whitened);  m_w = Λ⁻¹ λ P_w⁻¹ d
    weighted = memory * _spd_inverse_kernel(p_prev)
    info = weighted.copy()
    for i in range(p):
        info[i, i] += 1.0 - memory
    cov_w = _spd_inverse_kernel(info)
    wdp = np.zeros(p)
    for i in range(p):
        for k in range(p):
            wdp[i] += weighted[i, k] * d_prev[k]
    mean_w = np.zeros(p)
    for i in range(p):
        for k in range(p):
            mean_w[i] += cov_w[i, k] * wdp[k]
    mean = anchor_mean.copy()
    for i in range(p):
        for k in range(i + 1):
            mean[i] += la[i, k] * mean_w[k]
    covariance = _congruence(la.T.copy(), cov_w, 1.0)  # La Cov_w Laᵀ
    return mean, 0.5 * (covariance + covariance.T)


if njit is not None:
    _congruence = njit(cache=True)(_congruence)
    _eigh_kernel = njit(cache=True)(_eigh_kernel)
    _svd_kernel = njit(cache=True)(_svd_kernel)
    _whitened_kernel = njit(cache=True)(_whitened_kernel)
    _fit_kernel = njit(cache=True)(_fit_kernel)
    _cholesky_kernel = njit(cache=True)(_cholesky_kernel)
    _lower_inverse_kernel = njit(cache=True)(_lower_inverse_kernel)
    _spd_inverse_kernel = njit(cache=True)(_spd_inverse_kernel)
    _chain_kernel = njit(cache=True)(_chain_kernel)


_warm = False


def _warm_up_kernels() -> None:
    """Call each kernel once on a small window (once a process): numba loads its compiled
    code (and its own modules, ~0.4 s of CPU) here, when a twin is built, rather than in the
    first 50 Hz solve of a flight."""
    global _warm
    if _warm or njit is None:
        return
    _warm = True
    x = np.linspace(0.5, 1.5, 12).reshape(4, 3)
    x[:, 2] = 1.0
    eye = np.eye(3)
    _fit_kernel(x, x[:, 0].copy(), x, x, np.zeros(3), eye, eye, eye,
                np.array([1e-8, 1e-8, 10.0, 1e-6, 10.0, 3.0]))
    _fit_kernel(x[:2].copy(), x[:2, 0].copy(), x[:2].copy(), x[:2].copy(), np.zeros(3), eye,
                eye, eye, np.array([1e-8, 1e-8, 10.0, 1e-6, 10.0, 3.0]))
    _chain_kernel(np.zeros(3), eye, np.zeros(3), eye, 0.5)


class _ChannelConstants:
    """What does not change between two solves of one channel: names, the reference prior's
    whitening D = diag(σ_ref), W_D = D W D and the kernel's constants."""

    def __init__(self, names: tuple[str, ...], reference: Prior, moment: np.ndarray,
                 config: TwinConfig, channel: str) -> None:
        self.names = names
        self.p = len(names)
        d = np.asarray(reference.sigma, dtype=float)
        self.ref_chol = np.diag(d)
        self.wd = moment * np.outer(d, d)  # D W D
        self.consts = np.array([config.alpha_noise**2, config.elevator_noise**2,
                                config.excitation_snr,
                                config.noise_prior_samples * config.noise_sigma[channel] ** 2,
                                config.noise_prior_samples, float(np.trace(self.wd))])
        self.inf_sigmas = [math.inf] * self.p


# ----------------------------------------------------------------------------------------------
# The estimate
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ChangeEvent:
    """A detected change of the vehicle: alarm time, estimated onset, channel, CUSUM value."""

    t_detected: float
    t_onset: float
    channel: str
    statistic: float


@dataclass(frozen=True, eq=False)
class TwinEstimate:
    """What the twin knows at time t. All mappings are keyed by coefficient name (``values``,
    ``sigmas``, ``ls_sigmas``) or by channel (the rest)."""

    t: float
    structure: ModelStructure
    values: Mapping[str, float]  # posterior mean of each coefficient
    sigmas: Mapping[str, float]  # posterior standard deviation
    ls_sigmas: Mapping[str, float]  # data-only standard error √diag(σ²_LS (XᵀX)⁻¹), inf if singular
    covariances: Mapping[str, np.ndarray]  # posterior covariance per channel (p×p)
    informative: Mapping[str, bool]
    reasons: Mapping[str, str]
    variance_ratio: Mapping[str, float]
    min_information: Mapping[str, float]
    condition: Mapping[str, float]
    noise_sigma: Mapping[str, float]  # √σ̂² used by the fit
    prior_relaxed: Mapping[str, bool]
    samples_used: int
    change_detected: bool  # a change was detected since the previous solve
    last_change: ChangeEvent | None

    @property
    def all_informative(self) -> bool:
        return all(self.informative.values())

    @property
    def aero(self) -> AeroCoefficients | None:
        """The estimate as the twelve published coefficients, for the published structure;
        None for any other structure (use :attr:`values` and :meth:`predict`)."""
        if not self.structure.is_published():
            return None
        return AeroCoefficients(**{n: self.values[n] for n in AeroCoefficients.names()})

    @property
    def base_aero(self) -> AeroCoefficients:
        """The published coefficients of the estimate; a published term the structure lacks
        is 0. With :class:`ModelIncrement` (the other terms) it is the whole model."""
        values = self.values
        return AeroCoefficients(*[values.get(n, 0.0) for n in _AERO_NAMES])

    def channel_values(self, channel: str) -> np.ndarray:
        """Coefficients of one channel in structure order, shape (p,)."""
        return np.array([self.values[n] for n in self.structure.coefficient_names(channel)])

    def predict_samples(self, samples: Samples) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Predicted (C_L, C_D, C_M) at the samples."""
        return tuple(self.structure.regressors(c, samples) @ self.channel_values(c)
                     for c in CHANNELS)

    def predict(self, alpha, elevator, extra: Mapping[str, np.ndarray] | None = None):
        """Predicted (C_L, C_D, C_M) at α, δe (rad; arrays of any one shape)."""
        alpha = np.asarray(alpha, dtype=float)
        elevator = np.broadcast_to(np.asarray(elevator, dtype=float), alpha.shape)
        shape = alpha.shape
        extra = {k: np.broadcast_to(np.asarray(v, dtype=float), shape).ravel()
                 for k, v in (extra or {}).items()}
        out = self.predict_samples(Samples(alpha.ravel(), elevator.ravel(), extra))
        return tuple(o.reshape(shape) for o in out)


#: Extra signals an augmented model may use in flight prediction (MPSP), from the rigid state.
FLYABLE_SIGNALS = ("qhat", "mach", "qbar")

#: The unit of the ``qbar`` term's signal: q̄ / QBAR_UNIT_PSF (so its coefficient is per 1000
#: psf, as in ground/analysis/effects.py).
QBAR_UNIT_PSF = 1000.0


#: AeroCoefficients' field names, in declaration order (its positional arguments)
_AERO_NAMES = AeroCoefficients.names()


@functools.lru_cache(maxsize=32)
def _increment_plan(structure: ModelStructure) -> tuple[tuple[int, Term, str], ...]:
    """(channel index, term, coefficient name) of the terms of ``structure`` beyond the
    published ones, in channel and structure order (:meth:`ModelIncrement.of`; cached per
    structure, which is frozen: the flight computer asks at every control update). Raises
    ValueError for a term that needs a signal the rigid state lacks."""
    published = ModelStructure.published()
    plan = []
    for i, c in enumerate(CHANNELS):
        base = {t.name for t in published.terms(c)}
        for t in structure.terms(c):
            if t.name in base:
                continue
            missing = set(t.spec.signals) - set(FLYABLE_SIGNALS)
            if missing:
                raise ValueError(f"term {t.name!r} needs {sorted(missing)}, which the "
                                 f"prediction model cannot compute")
            plan.append((i, t, t.coefficient_name(c)))
    return tuple(plan)


class ModelIncrement:
    """The terms of an augmented structure beyond the published ones, with the twin's
    coefficients, as coefficient increments of the rigid dynamics:
    ``(x, u) -> (ΔC_L, ΔC_D, ΔC_M)`` (the ``increments`` of :func:`hil.dynamics.derivative`),
    :meth:`jacobian`, their partials (∂ΔC/∂x (..., 3, 9), ∂ΔC/∂u (..., 3, 2)), and
    :meth:`scalar`, the same on Python floats for the MPSP's fast rollout. q̂ = Q·c̄/(2V), the
    Mach number V/a and q̄/1000 psf = ½ρ0 e^{−(h−h0)/hs} V²/1000 are computed from the state
    with the published geometry and atmosphere (isothermal: a is one number, so ∂M/∂h = 0).
    Build it with :meth:`of`."""

    def __init__(self, terms, vehicle) -> None:
        from hil import atmosphere

        self.terms = tuple(terms)  # (channel index, Term, coefficient)
        self.half_chord = 0.5 * float(vehicle.geometry.mean_chord)
        self.sound_speed = float(atmosphere.speed_of_sound(0.0, vehicle.atmosphere))
        atm = vehicle.atmosphere
        self.half_rho0 = 0.5 * float(atm.rho0) / QBAR_UNIT_PSF
        self.h0, self.hs = float(atm.h0), float(atm.hs)

    @classmethod
    def of(cls, estimate: TwinEstimate, vehicle) -> ModelIncrement | None:
        """The increment of ``estimate``'s structure beyond the published terms; None when it
        has none. Raises ValueError for a term that needs a signal the rigid state lacks."""
        plan = _increment_plan(estimate.structure)
        if not plan:
            return None
        values = estimate.values
        return cls([(i, t, float(values[name])) for i, t, name in plan], vehicle)

    def _samples(self, x, u):
        from hil.state import S, U

        x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        x = np.broadcast_to(x, shape + x.shape[-1:]).reshape(-1, x.shape[-1])
        u = np.broadcast_to(u, shape + u.shape[-1:]).reshape(-1, u.shape[-1])
        extra = {"qhat": x[:, S.Q] * self.half_chord / x[:, S.V],
                 "mach": x[:, S.V] / self.sound_speed,
                 "qbar": self._qbar(x[:, S.H], x[:, S.V])}
        return Samples(x[:, S.ALPHA], u[:, U.ELEVATOR], extra), x, shape

    def _qbar(self, h, v):
        """q̄ / 1000 psf at altitude ``h`` (ft) and speed ``v`` (ft/s)."""
        return self.half_rho0 * np.exp((self.h0 - h) / self.hs) * v * v

    def __call__(self, x, u):
        samples, _, shape = self._samples(x, u)
        out = [np.zeros(len(samples)) for _ in CHANNELS]
        for i, term, value in self.terms:
            out[i] = out[i] + value * term.column(samples)
        return tuple(o.reshape(shape) for o in out)

    def jacobian(self, x, u):
        """Analytic partials: ∂/∂α and ∂/∂δe from the vocabulary, and for q̂ ∂/∂Q = c̄/(2V),
        ∂/∂V = −q̂/V, for the Mach number ∂/∂V = 1/a, for q̄ ∂/∂h = −q̄/hs, ∂/∂V = 2q̄/V."""
        from hil.state import N_INPUTS, N_STATES, S, U

        samples, x2, shape = self._samples(x, u)
        n = len(samples)
        dx = np.zeros((n, 3, N_STATES))
        du = np.zeros((n, 3, N_INPUTS))
        for i, term, value in self.terms:
            if term.name == "qhat":
                dx[:, i, S.Q] += value * self.half_chord / x2[:, S.V]
                dx[:, i, S.V] -= value * samples.extra["qhat"] / x2[:, S.V]
            elif term.name == "mach":
                dx[:, i, S.V] += value / self.sound_speed
            elif term.name == "qbar":
                qb = samples.extra["qbar"]
                dx[:, i, S.H] -= value * qb / self.hs
                dx[:, i, S.V] += value * 2.0 * qb / x2[:, S.V]
            else:
                da, de = term.partials(samples)
                dx[:, i, S.ALPHA] += value * da
                du[:, i, U.ELEVATOR] += value * de
        return dx.reshape(shape + (3, N_STATES)), du.reshape(shape + (3, N_INPUTS))

    def scalar(self):
        """``f(h, v, alpha, q, de) -> (ΔC_L, ΔC_D, ΔC_M)`` on Python floats."""
        half_chord, inv_a = self.half_chord, 1.0 / self.sound_speed
        half_rho0, h0, inv_hs = self.half_rho0, self.h0, 1.0 / self.hs
        exp = math.exp
        columns = {"one": lambda a, d, s: 1.0, "alpha": lambda a, d, s: a,
                   "alpha2": lambda a, d, s: a * a, "alpha3": lambda a, d, s: a * a * a,
                   "de": lambda a, d, s: d, "de2": lambda a, d, s: d * d,
                   "de3": lambda a, d, s: d * d * d,
                   "alpha_de": lambda a, d, s: a * d,
                   "qhat": lambda a, d, s: s[0], "mach": lambda a, d, s: s[1],
                   "qbar": lambda a, d, s: s[2]}
        terms = [(i, columns[t.name], v) for i, t, v in self.terms]
        needs_qbar = any(t.name == "qbar" for _, t, _ in self.terms)

        def f(h, v, alpha, q, de):
            signals = (q * half_chord / v, v * inv_a,
                       half_rho0 * exp((h0 - h) * inv_hs) * v * v if needs_qbar else 0.0)
            out = [0.0, 0.0, 0.0]
            for i, col, value in terms:
                out[i] += value * col(alpha, de, signals)
            return out

        return f


# ----------------------------------------------------------------------------------------------
# The estimator
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TwinConfig:
    """Settings of the twin; every value is ours unless the paper gives it.

    * ``window_s``: data window, 1.0 s as in §5 of the paper.
    * ``prior_relative_sigma``: prior σ of a published coefficient, fraction of |value| (20 %).
    * ``relax_factor``: prior σ multiplier after a detected change (20 % → 100 %).
    * ``noise_sigma``: a-priori noise level of each measured coefficient, weighted as
      ``noise_prior_samples`` samples in σ̂² (the residual decides after a few samples).
    * ``alpha_noise``, ``elevator_noise``: white noise of the α and δe the twin is given
      (rad; 0.01° each: our assumption for the estimator's α and the servo's position
      sensor). Excitation below ``excitation_snr`` (10) times this noise, in information, is
      not counted (:class:`WhitenedUpdate`). 0 turns the correction off.
    * ``informative_ratio``: ρ_max; a channel is informative when ρ ≤ ρ_max = 0.02, i.e. the
      data leave at most 2 % of the reference prior's predictive variance over the envelope
      (predictive σ ≤ 14 % of the prior's, about 3 % of the coefficient for a 20 % prior).
    * ``cusum_k``, ``cusum_h``, ``cusum_clip``: change detector (module docstring).
    * ``holdoff_s``: the detector is disarmed this long after an alarm and after start.
    * ``memory``: λ of :func:`chained_prior`. The prior of the window ending at t is the
      posterior of the window that ended at t − ``window_s`` (disjoint data, none used twice),
      forgetting towards the anchor: data of older windows count λ, λ², … (0.5: about two
      windows). 0 gives the paper's plain 1 s window, regularised by the anchor alone.
    """

    window_s: float = 1.0
    prior_relative_sigma: float = 0.2
    relax_factor: float = 5.0
    noise_sigma: Mapping[str, float] = field(
        default_factory=lambda: {"CL": 1.5e-3, "CD": 1e-4, "CM": 2e-4})
    noise_prior_samples: float = 10.0
    alpha_noise: float = math.radians(0.01)
    elevator_noise: float = math.radians(0.01)
    excitation_snr: float = 10.0
    informative_ratio: float = 0.02
    cusum_k: float = 3.0
    cusum_h: float = 50.0
    cusum_clip: float = 6.0
    holdoff_s: float = 0.25
    memory: float = 0.5
    envelope: Envelope = field(default_factory=Envelope)

    def __post_init__(self) -> None:
        if not self.window_s > 0.0:
            raise ValueError(f"window_s must be > 0, got {self.window_s}")
        if not 0.0 <= self.memory < 1.0:
            raise ValueError(f"memory must be in [0, 1), got {self.memory}")
        if set(self.noise_sigma) != set(CHANNELS):
            raise ValueError(f"noise_sigma needs keys {CHANNELS}, got {sorted(self.noise_sigma)}")
        if self.relax_factor < 1.0:
            raise ValueError(f"relax_factor must be >= 1, got {self.relax_factor}")


class _Buffer:
    """Growable store of the window's rows: time, and per channel X, ∂X/∂α, ∂X/∂δe and y."""

    def __init__(self, widths: Mapping[str, int], capacity: int = 512) -> None:
        self.t = np.empty(capacity)
        self.blocks = {(c, k): np.empty((capacity, w)) for c, w in widths.items()
                       for k in ("x", "ja", "je")}
        self.blocks.update({(c, "y"): np.empty((capacity, 1)) for c in widths})
        self.start = 0
        self.end = 0

    def __len__(self) -> int:
        return self.end - self.start

    def append(self, t: np.ndarray, rows: Mapping[tuple[str, str], np.ndarray]) -> None:
        """Append n rows at times t (n,); ``rows[(channel, kind)]`` has shape (n, width)."""
        n = t.shape[0]
        if self.end + n > self.t.size:
            self._compact(n)
        self.t[self.end:self.end + n] = t
        for key, block in self.blocks.items():
            block[self.end:self.end + n] = rows[key]
        self.end += n

    def stage(self, t: float, rows: Mapping[tuple[str, str], Sequence[float]]) -> None:
        """Write one row (``rows[(channel, kind)]`` of its width) after the last, not yet in
        the window (:meth:`commit` takes it in)."""
        if self.end + 1 > self.t.size:
            self._compact(1)
        e = self.end
        self.t[e] = t
        for key, block in self.blocks.items():
            block[e] = rows[key]

    def commit(self) -> None:
        """Take the row written by :meth:`stage` into the window."""
        self.end += 1

    def _compact(self, extra: int) -> None:
        n = len(self)
        capacity = self.t.size
        while n + extra > capacity // 2:
            capacity *= 2
        s = slice(self.start, self.end)
        t = np.empty(capacity)
        t[:n] = self.t[s]
        self.t = t
        for key, block in self.blocks.items():
            new = np.empty((capacity, block.shape[1]))
            new[:n] = block[s]
            self.blocks[key] = new
        self.start, self.end = 0, n

    def drop_until(self, t: float) -> None:
        """Forget every row with time ≤ t (the times are non-decreasing: the first rows;
        = ``np.searchsorted(times, t, side="right")`` rows, stepped over one by one: a
        sample drops one row or none, where the search cost more than the loop)."""
        times, start, end = self.t, self.start, self.end
        if t != t:  # NaN sorts last: the search drops every row
            start = end
        while start < end and times[start] <= t:
            start += 1
        self.start = start

    def get(self, channel: str, kind: str) -> np.ndarray:
        block = self.blocks[(channel, kind)][self.start:self.end]
        return block[:, 0] if kind == "y" else block

    def channel(self, channel: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(X, y, ∂X/∂α, ∂X/∂δe) of one channel: ``get`` of each, in one call."""
        blocks, window = self.blocks, slice(self.start, self.end)
        return (blocks[(channel, "x")][window], blocks[(channel, "y")][window, 0],
                blocks[(channel, "ja")][window], blocks[(channel, "je")][window])


class _Deferred(Mapping):
    """A read-only mapping computed when first read, as ``make(*args)`` (a dict): what a
    50 Hz solve returns but the flight never reads (the reasons in words, the data-only σ)."""

    def __init__(self, make: Callable[..., dict], *args) -> None:
        self._make, self._args, self._data = make, args, None

    def _dict(self) -> dict:
        if self._data is None:
            self._data = self._make(*self._args)
            self._make = self._args = None
        return self._data

    def __getitem__(self, key):
        return self._dict()[key]

    def __iter__(self):
        return iter(self._dict())

    def __len__(self) -> int:
        return len(self._dict())

    def __repr__(self) -> str:
        return repr(self._dict())


def _reason_texts(args: Mapping[str, tuple]) -> dict[str, str]:
    """Channel → :func:`_reason_text` of its arguments."""
    return {c: _reason_text(*a) for c, a in args.items()}


def _ls_sigma_values(parts: Sequence[tuple]) -> dict[str, float]:
    """Coefficient → data-only σ, √diag(σ²_LS (XᵀX)⁻¹) (:attr:`LeastSquaresFit.sigmas`), from
    each channel's (names, σ list) or (names, Vᵀ, S, scale, σ²_LS) of the SVD of the scaled X:
    (XᵀX)⁻¹ = diag(1/scale) V S⁻² Vᵀ diag(1/scale)."""
    out = {}
    for names, *svd in parts:
        if len(svd) == 1:
            sd = svd[0]
        else:
            vt, sv, scale, sigma2 = svd
            inv = (vt.T / sv**2) @ vt / np.outer(scale, scale)
            sd = np.sqrt(np.diag(sigma2 * inv)).tolist()
        out.update(zip(names, sd, strict=True))
    return out


class DigitalTwin:
    """Sliding-window Bayesian least-squares twin with change detection.

    Use: ``twin.add(t, samples, cl, cd, cm)`` as data arrive (any rate, one or more samples;
    :meth:`add_sample` for one sample in plain floats), ``twin.solve()`` when a model is
    needed (e.g. 50 Hz), or ``twin.step(...)`` for both. The change detector runs in
    :meth:`add` against the latest :meth:`solve`.

    :meth:`solve` computes each channel with :meth:`_fit_fast`, the equations of the pure
    functions (:func:`least_squares`, :func:`bayesian_least_squares`, :func:`information`,
    :func:`chained_prior`) compiled by numba (:func:`_fit_kernel`, :func:`_chain_kernel`;
    tests/test_twin.py checks them against :meth:`_fit_clear`, which calls the functions
    themselves: the same decisions, the floats to rounding; ``_fast = False`` selects it, and
    it is the path when numba is not installed). The change detector runs on floats.

    Priors: the *reference* is the published prior (it defines the information measure);
    the *anchor* is what the chain forgets towards (the reference, or after a detected change
    the relaxed prior N(θ before the change, (relax_factor·σ_ref)²)); the prior *in force* is
    :func:`chained_prior` of the posterior one window earlier and the anchor.
    """

    def __init__(self, structure: ModelStructure | None = None,
                 published: AeroCoefficients | None = None,
                 config: TwinConfig | None = None) -> None:
        self.structure = ModelStructure.published() if structure is None else structure
        self.config = TwinConfig() if config is None else config
        self._reference = prior_for(self.structure, published, self.config.prior_relative_sigma)
        self._anchor = dict(self._reference)
        self._prior = dict(self._reference)
        self._relaxed = False
        env = self.config.envelope.samples(self.structure.signals())
        self._moment = {}
        for c in CHANNELS:
            g = self.structure.regressors(c, env)
            self._moment[c] = g.T @ g / g.shape[0]
        self._buffer = _Buffer({c: len(self.structure.terms(c)) for c in CHANNELS})
        self._noise_var = {c: self.config.noise_sigma[c] ** 2 for c in CHANNELS}
        # The latest solve, used by the change detector.
        self._theta = {c: self._prior[c].mean.copy() for c in CHANNELS}
        self._cov = {c: self._prior[c].covariance.copy() for c in CHANNELS}
        self._theta_f = {c: self._theta[c].tolist() for c in CHANNELS}  # the same, floats
        self._cov_f = {c: self._cov[c].tolist() for c in CHANNELS}
        self._cusum = {c: 0.0 for c in CHANNELS}
        self._last_zero = {c: -math.inf for c in CHANNELS}
        self._armed_at: float | None = None
        self._t_last: float = -math.inf
        self._changes: list[ChangeEvent] = []
        self._unreported = False
        self._candidates: list[tuple[float, dict[str, Prior]]] = []
        self._estimate: TwinEstimate | None = None
        # Hot path (the clear path's equations compiled, tested to rtol 1e-9): per-channel
        # constants, the float form of a sample's regressor row. Without numba: the clear path.
        self._fast = njit is not None
        if self._fast:
            _warm_up_kernels()
        self._constants = {c: _ChannelConstants(self.structure.coefficient_names(c),
                                                self._reference[c], self._moment[c],
                                                self.config, c) for c in CHANNELS}
        self._signals = self.structure.signals()
        self._term_names = {c: tuple(t.name for t in self.structure.terms(c)) for c in CHANNELS}
        self._has_rows = all(t.spec.row is not None for c in CHANNELS
                             for t in self.structure.terms(c))
        #: per channel, the float forms of its terms' regressor rows (TermSpec.row), in
        #: structure order: :meth:`add_sample`'s rows (= ModelStructure.regressor_row)
        self._row_forms = tuple((c, tuple(t.spec.row for t in self.structure.terms(c)))
                                for c in CHANNELS) if self._has_rows else ()

    # --- data in -----------------------------------------------------------------------------

    @property
    def changes(self) -> tuple[ChangeEvent, ...]:
        """Every change detected so far."""
        return tuple(self._changes)

    @property
    def estimate(self) -> TwinEstimate | None:
        """The latest :meth:`solve` result (None before the first)."""
        return self._estimate

    def prior(self, channel: str) -> Prior:
        """The prior in force for a channel (what :meth:`solve` combines with the window)."""
        return self._prior[channel]

    def __len__(self) -> int:
        """Samples now in the window."""
        return len(self._buffer)

    def add(self, t, samples: Samples, cl, cd, cm) -> tuple[ChangeEvent, ...]:
        """Add n samples at times t (s, shape (n,) or scalar, non-decreasing) with measured
        C_L, C_D, C_M. Runs the change detector on each; returns the changes it found."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        n = len(samples)
        if t.shape != (n,):
            raise ValueError(f"t has shape {t.shape}, samples have {n}")
        if n == 0:
            return ()
        if np.any(np.diff(t) < 0.0) or t[0] < self._t_last:
            raise ValueError("sample times must not decrease")
        rows = {}
        for c, v in zip(CHANNELS, (cl, cd, cm), strict=True):
            rows[(c, "x")] = self.structure.regressors(c, samples)
            rows[(c, "ja")], rows[(c, "je")] = self.structure.regressor_partials(c, samples)
            rows[(c, "y")] = np.broadcast_to(np.atleast_1d(np.asarray(v, dtype=float)),
                                             (n,)).reshape(n, 1)
        if self._armed_at is None:
            self._armed_at = float(t[0]) + self.config.holdoff_s
            self._last_zero = {c: float(t[0]) for c in CHANNELS}
        found = []
        first = 0
        for i in range(n):
            ti = float(t[i])
            if ti < self._armed_at:
                continue
            event = self._detect(ti, {key: r[i].tolist() for key, r in rows.items()})
            if event is not None:
                # Rows before i are pre-change or carry the change; keep them until the onset
                # cut: append them, then forget up to the onset.
                self._buffer.append(t[first:i], {k: r[first:i] for k, r in rows.items()})
                first = i
                found.append(event)
                self._on_change(event)
        self._buffer.append(t[first:], {k: r[first:] for k, r in rows.items()})
        self._t_last = float(t[-1])
        self._buffer.drop_until(self._t_last - self.config.window_s)
        return tuple(found)

    def add_sample(self, t: float, alpha: float, elevator: float, cl: float, cd: float,
                   cm: float, extra: Mapping[str, float] | None = None
                   ) -> tuple[ChangeEvent, ...]:
        """One sample in plain floats (α, δe rad; ``extra`` the structure's signals): the same
        as ``add(t, Samples(alpha, elevator, extra), cl, cd, cm)``, bit for bit (tested),
        without building arrays for it (the flight computer's 50 Hz feed)."""
        t = float(t)
        extra = {} if extra is None else extra
        if not self._has_rows:
            return self.add(t, Samples(alpha, elevator, extra), cl, cd, cm)
        if t < self._t_last:
            raise ValueError("sample times must not decrease")
        for name in self._signals:
            if name not in extra:
                raise KeyError(f"term needs the extra signal {name!r}, which these samples "
                               f"lack (they have {sorted(extra) or 'none'})")
        alpha, elevator = float(alpha), float(elevator)
        rows = {}
        for (c, forms), v in zip(self._row_forms, (cl, cd, cm), strict=True):
            # = self.structure.regressor_row(c, alpha, elevator, extra), as tuples
            x, ja, je = zip(*[row(alpha, elevator, extra) for row in forms], strict=True)
            rows[(c, "x")], rows[(c, "ja")], rows[(c, "je")] = x, ja, je
            rows[(c, "y")] = (float(v),)
        if self._armed_at is None:
            self._armed_at = t + self.config.holdoff_s
            self._last_zero = {c: t for c in CHANNELS}
        self._buffer.stage(t, rows)
        found = ()
        if t >= self._armed_at:
            event = self._detect(t, rows)
            if event is not None:
                found = (event,)
                self._on_change(event)
        self._buffer.commit()
        self._t_last = t
        self._buffer.drop_until(t - self.config.window_s)
        return found

    def _detect(self, t: float, row: Mapping[tuple[str, str], Sequence[float]]
                ) -> ChangeEvent | None:
        """One CUSUM step per channel on one sample's rows (lists of floats); returns an event
        for the first channel that alarms."""
        cfg = self.config
        event = None
        for c in CHANNELS:
            x, theta, cov = row[(c, "x")], self._theta_f[c], self._cov_f[c]
            # z = (y − χᵀθ)/√(σ̂² + χᵀPχ + (θᵀJ_α)²σ_α² + (θᵀJ_δ)²σ_δ²), on floats
            xpx = xt = at = et = 0.0
            for xi, ai, ei, ti, pi in zip(x, row[(c, "ja")], row[(c, "je")], theta, cov,
                                          strict=True):
                xp = 0.0
                for xj, pij in zip(x, pi, strict=True):
                    xp += xj * pij
                xpx += xp * xi
                xt += xi * ti
                at += ai * ti
                et += ei * ti
            var = (self._noise_var[c] + xpx + (at * cfg.alpha_noise) ** 2
                   + (et * cfg.elevator_noise) ** 2)
            z2 = (row[(c, "y")][0] - xt) ** 2 / var
            # g ← max(0, g + min(z², c²) − 1 − k)
            g = max(0.0, self._cusum[c] + min(z2, cfg.cusum_clip**2) - 1.0 - cfg.cusum_k)
            if g == 0.0:
                self._last_zero[c] = t
            self._cusum[c] = g
            if g > cfg.cusum_h and event is None:
                event = ChangeEvent(t, self._last_zero[c], c, g)
        return event

    def _on_change(self, event: ChangeEvent) -> None:
        """Forget the pre-change data, relax the prior around the latest estimate, re-arm later."""
        cfg = self.config
        self._changes.append(event)
        self._unreported = True
        self._buffer.drop_until(event.t_onset)
        self._relaxed = True
        for c in CHANNELS:
            # N(θ before the change, (relax_factor · σ_ref)²): centred on what we knew, wide.
            self._anchor[c] = Prior.independent(self._theta[c],
                                                cfg.relax_factor * self._reference[c].sigma)
            self._prior[c] = self._anchor[c]
            self._noise_var[c] = cfg.noise_sigma[c] ** 2
            self._cusum[c] = 0.0
            self._last_zero[c] = event.t_detected
        self._candidates.clear()
        self._armed_at = event.t_detected + cfg.holdoff_s

    # --- estimate out ------------------------------------------------------------------------

    def solve(self, t: float | None = None) -> TwinEstimate:
        """Fit every channel on the current window and return the estimate at time t
        (default: the time of the latest sample)."""
        cfg = self.config
        t = self._t_last if t is None else float(t)
        self._activate_candidate()
        values, sigmas, ls_parts, covs = {}, {}, [], {}
        informative, reasons, ratios, infos, conds, noise = {}, {}, {}, {}, {}, {}
        n = len(self._buffer)
        fit = self._fit_fast if self._fast and n > 0 else self._fit_clear
        for c in CHANNELS:
            names = self._constants[c].names
            p = len(names)
            theta, cov, noise_var, ls_sd, condition, info, sd = fit(c, n)
            ok = n > 0 and info.variance_ratio <= cfg.informative_ratio
            self._noise_var[c], self._theta[c], self._cov[c] = noise_var, theta, cov
            self._theta_f[c] = theta_f = theta.tolist()
            self._cov_f[c] = cov.tolist()
            values.update(zip(names, theta_f, strict=True))
            sigmas.update(zip(names, sd, strict=True))
            ls_parts.append((names, *ls_sd))
            covs[c] = cov
            informative[c] = ok
            reasons[c] = (self._term_names[c], cfg.informative_ratio, n, p, info, ok)
            ratios[c] = info.variance_ratio
            infos[c] = info.min_information
            conds[c] = condition
            noise[c] = math.sqrt(noise_var)
        fresh = not self._candidates or self._candidates[-1][0] < self._t_last
        if cfg.memory > 0.0 and n > 0 and fresh:
            # {c: Prior(θ_c, P_c)}, _filled
            self._candidates.append((self._t_last, {
                c: _filled(Prior, {"mean": self._theta[c], "covariance": self._cov[c]})
                for c in CHANNELS}))
        last = self._changes[-1] if self._changes else None
        # TwinEstimate(t=t, ...), its __dict__ filled at once (_estimate_of: the same object)
        self._estimate = _estimate_of({
            "t": t, "structure": self.structure, "values": values, "sigmas": sigmas,
            "ls_sigmas": _Deferred(_ls_sigma_values, ls_parts),
            "covariances": covs, "informative": informative,
            "reasons": _Deferred(_reason_texts, reasons),
            "variance_ratio": ratios, "min_information": infos, "condition": conds,
            "noise_sigma": noise, "prior_relaxed": {c: self._relaxed for c in CHANNELS},
            "samples_used": n, "change_detected": self._unreported, "last_change": last})
        self._unreported = False
        return self._estimate

    def _fit_clear(self, c: str, n: int):
        """One channel on the window by the pure functions: (θ, P, σ̂², data-only σ of each
        coefficient, condition, :class:`Information`, posterior σ)."""
        cfg = self.config
        x, y = self._buffer.get(c, "x"), self._buffer.get(c, "y")
        p = x.shape[1]
        noise_xtx = regressor_noise(self._buffer.get(c, "ja"), self._buffer.get(c, "je"),
                                    cfg.alpha_noise, cfg.elevator_noise)
        ls = least_squares(x, y)
        # σ̂² = (ν0 σ0² + RSS_LS)/(ν0 + N − rank)
        nu0 = cfg.noise_prior_samples
        noise_var = ((nu0 * cfg.noise_sigma[c] ** 2 + ls.rss)
                     / (nu0 + max(n - ls.rank, 0)))
        theta, cov = bayesian_least_squares(x, y, self._prior[c], noise_var, noise_xtx,
                                            cfg.excitation_snr)
        info = information(x, noise_var, self._reference[c].sigma, self._moment[c],
                           noise_xtx, cfg.excitation_snr)
        ls_sd = ls.sigmas if n > p else np.full(p, np.inf)
        return (theta, cov, noise_var, ([float(v) for v in ls_sd],), ls.condition, info,
                np.sqrt(cov.diagonal()).tolist())

    def _fit_fast(self, c: str, n: int):
        """:meth:`_fit_clear` for n > 0 by :func:`_fit_kernel` (the same equations, compiled;
        tested against the clear path to rtol 1e-9 with the same decisions); the clear path
        when LAPACK fails in it."""
        k = self._constants[c]
        prior = self._prior[c]
        try:
            theta, cov, vt, sv, scale, weakest, out = _fit_kernel(
                *self._buffer.channel(c), prior.mean, prior.covariance, k.ref_chol, k.wd,
                k.consts)
        except np.linalg.LinAlgError:
            return self._fit_clear(c, n)
        noise_var, rss, rank, dof, condition, ratio, min_info, directions, *sd = out.tolist()
        if rank == k.p and sv.size == k.p and n > k.p:
            # Cov_LS = σ²_LS (XᵀX)⁻¹, formed only if read (TwinEstimate.ls_sigmas)
            ls_sd = (vt, sv, scale, rss / dof)
        else:
            ls_sd = (k.inf_sigmas,)
        # Information(ratio, min_info, weakest, int(directions)), _filled
        info = _filled(Information, {"variance_ratio": ratio, "min_information": min_info,
                                     "weakest": weakest, "directions": int(directions)})
        return theta, cov, noise_var, ls_sd, condition, info, sd

    def step(self, t, samples: Samples, cl, cd, cm) -> TwinEstimate:
        """:meth:`add` then :meth:`solve`."""
        self.add(t, samples, cl, cd, cm)
        return self.solve()

    def _activate_candidate(self) -> None:
        """Chain: the prior in force becomes :func:`chained_prior` of the newest posterior whose
        window has wholly left the current one (solved at or before t_last − window_s)."""
        horizon = self._t_last - self.config.window_s
        ready = 0  # candidates are in time order (solve appends only newer ones)
        for tc, _ in self._candidates:
            if tc > horizon:
                break
            ready += 1
        if not ready:
            return
        _, posteriors = self._candidates[ready - 1]
        del self._candidates[:ready]
        for c in CHANNELS:
            if self._fast:
                self._prior[c] = self._chained_prior_fast(c, posteriors[c])
            else:
                self._prior[c] = chained_prior(posteriors[c], self._anchor[c],
                                               self.config.memory)

    def _chained_prior_fast(self, c: str, previous: Prior) -> Prior:
        """:func:`chained_prior` of ``previous`` and the channel's anchor by
        :func:`_chain_kernel` (tested against it to rtol 1e-9)."""
        memory = self.config.memory
        anchor = self._anchor[c]
        if memory <= 0.0:
            return anchor
        try:
            mean, covariance = _chain_kernel(previous.mean, previous.covariance, anchor.mean,
                                             anchor.covariance, memory)
        except np.linalg.LinAlgError:
            return chained_prior(previous, anchor, memory)
        return _filled(Prior, {"mean": mean, "covariance": covariance})  # Prior(mean, cov)


def _filled(cls, fields: dict):
    """``cls(**fields)`` for a frozen dataclass (no ``__post_init__``) given every field in
    order: the same object, built by filling its ``__dict__`` at once (the generated
    ``__init__`` sets each field through ``object.__setattr__``; a 50 Hz solve builds a
    TwinEstimate of 17 fields, an Information per channel, a Prior per channel and
    candidate). Tested against the constructors (tests/test_twin.py)."""
    obj = object.__new__(cls)
    object.__setattr__(obj, "__dict__", fields)
    return obj


def _estimate_of(fields: dict) -> TwinEstimate:
    """``TwinEstimate(**fields)`` (:func:`_filled`)."""
    return _filled(TwinEstimate, fields)


def _reason_text(names: Sequence[str], rho_max: float, n: int, p: int, info: Information,
                 ok: bool) -> str:
    """The reason string of a channel with terms ``names`` (TwinEstimate.reasons)."""
    if n == 0:
        return "not informative: no samples in the window (estimate = prior)"
    head = (f"envelope variance ratio {info.variance_ratio:.3g} "
            f"{'<=' if ok else '>'} {rho_max:g}")
    if ok:
        return f"informative: {head}"
    order = np.argsort(-np.abs(info.weakest))[:2]
    direction = ", ".join(f"{names[j]} ({info.weakest[j]:+.2f})" for j in order)
    tail = f"; only {n} samples for {p} terms" if n < p else ""
    return (f"not informative: {head}; the data excite {info.directions} of {p} "
            f"directions; weakest ~ {direction} (information {info.min_information:.3g})"
            f"{tail}")


__all__ = [
    "CHANNELS", "VOCABULARY", "ChangeEvent", "DigitalTwin", "Envelope", "Information",
    "LeastSquaresFit", "ModelStructure", "Prior", "Samples", "Term", "TermSpec", "TwinConfig",
    "TwinEstimate", "WhitenedUpdate", "bayesian_least_squares", "chained_prior", "information",
    "least_squares", "prior_for", "regressor_noise", "whitened_update",
]
