"""Vehicle parameters: frozen dataclasses grouped by physics, with provenance.

Units: internal (ft, slug, s, lbf, rad), per foot of span: the model is the 2-D
longitudinal flexible air-breathing HFV of Parker, Serrani, Yurkovich, Bolender & Doman,
"Control-oriented modeling of an air-breathing hypersonic vehicle", JGCD 30(3), 2007, as
used by Fiorentini et al., JGCD 32(2), 2009, and by Zhang et al., Drones 8(9):460, 2024
(the paper this project implements, eqs. (1)-(3)).

Provenance keys used below:

* ``[P07]`` Parker et al. 2007 / Fiorentini et al. 2009, as reproduced by three independent
  public implementations; signs settled by a trim solve (``../shared/DESIGN.md`` §2).
* ``[Z24]`` Zhang et al. 2024, Table 1 (the after-fault coefficients are 0.6 × before).
* ``ASSUMED`` no public source could be reached; the value is ours and documented as such.

A fault or an identified coefficient set is a *new* object (``dataclasses.replace``), never an
in-place change.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

#: Specific gas constant of air, ft·lbf/(slug·°R) (= 287.05 J/(kg·K)). Standard value.
GAS_CONSTANT_AIR = 1716.49
#: Ratio of specific heats of air (calorically perfect gas; assumed constant).
GAMMA_AIR = 1.4


@dataclass(frozen=True)
class MassProperties:
    """Mass and pitch inertia per foot of span [P07]."""

    mass: float = 300.0  # slug/ft. 147.9 appears in some papers but gives an inconsistent trim.
    pitch_inertia: float = 5.0e5  # slug·ft²/ft


@dataclass(frozen=True)
class Geometry:
    """Reference geometry per foot of span [P07]."""

    reference_area: float = 17.0  # S, ft²/ft
    mean_chord: float = 17.0  # c̄, ft
    thrust_moment_arm: float = 8.36  # z_T, ft


@dataclass(frozen=True)
class AtmosphereParameters:
    """Exponential atmosphere ρ = ρ0 exp(−(h − h0)/hs) [P07].

    The published model gives density only. For air data we assume the atmosphere is the
    isothermal one that this density law implies (hydrostatic, p = ρ R T with hs = R T/g):
    T = g·hs/R ≈ 400.3 °R (222.4 K) and p = ρ·g·hs (≈ 46.3 psf, 2218 Pa at h0; the 1976
    standard atmosphere gives 2216 Pa at 85 000 ft). ASSUMED, stated here.
    """

    rho0: float = 6.7429e-5  # slug/ft³ at h0
    h0: float = 85_000.0  # ft
    hs: float = 21_358.8  # ft, density scale height
    gravity: float = 32.17  # ft/s²

    @property
    def temperature(self) -> float:
        """Isothermal static temperature implied by the scale height, °R (ASSUMED model)."""
        return self.gravity * self.hs / GAS_CONSTANT_AIR


@dataclass(frozen=True)
class AeroCoefficients:
    """The twelve aerodynamic coefficients of the published model [P07], eq. (3) of [Z24].

    C_L = CL_alpha·α + CL_de·δe + CL_0
    C_D = CD_alpha2·α² + CD_alpha·α + CD_de2·δe² + CD_de·δe + CD_0
    C_M = CM_alpha2·α² + CM_alpha·α + CM_0 + CM_de·δe     (CM_de is c_e)
    α and δe in rad. Signs: C_L^0 < 0 (the paper drops it), C_D^α < 0, c_e < 0.
    """

    CL_alpha: float = 4.6773
    CL_de: float = 0.76224
    CL_0: float = -0.018714
    CD_alpha2: float = 5.8224
    CD_alpha: float = -0.045315
    CD_de2: float = 0.81993
    CD_de: float = 2.7699e-4
    CD_0: float = 0.010131
    CM_alpha2: float = 6.2926
    CM_alpha: float = 2.1335
    CM_0: float = 0.18979
    CM_de: float = -1.2897

    def scaled(self, factor: float) -> AeroCoefficients:
        """Every coefficient × ``factor`` (the Table 1 fault of [Z24] is factor 0.6)."""
        return AeroCoefficients(*(factor * v for v in self.as_array()))

    def as_array(self) -> np.ndarray:
        """Coefficients in declaration order, shape (12,)."""
        return np.array([getattr(self, f.name) for f in dataclasses.fields(self)])

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """Field names in declaration order (the order of :meth:`as_array`)."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_array(cls, values) -> AeroCoefficients:
        """Inverse of :meth:`as_array`."""
        values = np.asarray(values, dtype=float)
        if values.shape != (12,):
            raise ValueError(f"AeroCoefficients needs 12 values, got shape {values.shape}")
        return cls(*(float(v) for v in values))


@dataclass(frozen=True)
class ThrustFit:
    """Thrust per foot of span T = C_T^α³ α³ + C_T^α² α² + C_T^α α + C_T^0 [P07].

    C_T^α³ = β1Φ+β2, C_T^α² = β3Φ+β4, C_T^α = β5Φ+β6, C_T^0 = β7Φ+β8; lbf/ft per rad^n.
    """

    beta: tuple[float, ...] = (
        -3.7693e5,
        -3.7225e4,
        2.6814e4,
        -1.7277e4,
        3.5542e4,
        -2.4216e3,
        6.3785e3,
        -1.0090e2,
    )

    def __post_init__(self) -> None:
        if len(self.beta) != 8:
            raise ValueError(f"ThrustFit needs 8 β values, got {len(self.beta)}")


@dataclass(frozen=True)
class FlexibleModes:
    """First two bending modes, ψ-coupled form of eq. (1) of [Z24].

    ALL VALUES ASSUMED. No public source we could reach gives ψ1, ψ2, ω1, ω2, ζ1, ζ2 or the
    N1/N2 coefficients of this model. We chose: light structural damping ζ = 0.02, mode
    frequencies ω1 = 21 rad/s and ω2 = 54 rad/s (DESIGN §2), and couplings small enough that
    the rigid trim is kept exactly (at equilibrium η̈ = 0, so Q̇ = M/Iyy) and the modes perturb
    the pitch rate only slightly (ψ1ψ2/Iyy = 0.016).

    Generalised forces (per unit generalised mass, 1/s² · [η]):
      N1 = N1_alpha2·α² + N1_alpha·α + N1_0
      N2 = N2_alpha2·α² + N2_alpha·α + N2_de·δe + N2_0
    η1, η2 are modal coordinates, ft·slug^½ per ft of span as in [P07]; ψ in slug^½·ft.
    """

    zeta1: float = 0.02
    zeta2: float = 0.02
    omega1: float = 21.0  # rad/s
    omega2: float = 54.0  # rad/s
    psi1: float = 100.0
    psi2: float = 80.0
    N1_alpha2: float = 0.0
    N1_alpha: float = 40.0
    N1_0: float = 0.5
    N2_alpha2: float = 0.0
    N2_alpha: float = 30.0
    N2_de: float = 20.0
    N2_0: float = 0.3


@dataclass(frozen=True)
class VehicleParameters:
    """Everything the published model needs. ``nominal()`` is what a flight computer knows."""

    mass: MassProperties = field(default_factory=MassProperties)
    geometry: Geometry = field(default_factory=Geometry)
    atmosphere: AtmosphereParameters = field(default_factory=AtmosphereParameters)
    aero: AeroCoefficients = field(default_factory=AeroCoefficients)
    thrust: ThrustFit = field(default_factory=ThrustFit)
    flex: FlexibleModes = field(default_factory=FlexibleModes)

    def with_aero(self, aero: AeroCoefficients) -> VehicleParameters:
        """A copy with another coefficient set (fault, or the twin's identified set)."""
        return dataclasses.replace(self, aero=aero)


def nominal() -> VehicleParameters:
    """The published (wind-tunnel) vehicle."""
    return VehicleParameters()
