"""The strip design as data: Table 1 of the paper, the bimorph, damping and the actuator.

Every value is overridable with :func:`dataclasses.replace`; all values are SI.

Sign convention: ``tension_N`` is positive in tension. The paper's axial load P(x) is positive in
compression (Eq. 1), so P = -T and the paper's A22 - A11 is our bending + tension stiffness.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from labstand.errors import ConfigError

#: Density of the lab's air (20 degC, 1 atm), kg/m^3 (the air model: labstand.model.air).
AIR_DENSITY_KG_M3 = 1.2
#: Dynamic viscosity of air at 20 degC, Pa s.
AIR_VISCOSITY_PA_S = 1.81e-5

#: Loss factor (tan delta) of Kapton HN at room temperature: ~0.01, polyimide film between its gamma
#: (about -100 degC) and beta (above 100 degC) relaxations. It hardly matters: the tensioned strip
#: stores its energy in tension, which a Kelvin-Voigt term on bending does not dissipate.
KAPTON_LOSS_FACTOR = 0.01
#: Loss factor of the PZT bimorph, 1/Q_m with the mechanical quality factor Q_m ~ 30 of soft PZT-5H
#: ceramics such as the paper's "H4" (Piezo Systems PSI-5H4E) wafers (CTS 3203 PZT-5H: Q_m = 30), so
#: 0.033; bonded bimorphs lie at 0.01-0.03.
PZT_LOSS_FACTOR = 0.03
#: The Kelvin-Voigt loss factor beta omega / E grows with frequency; beta is set so that it equals the
#: material's loss factor at the top of the measured band (325 Hz) and stays below it inside the band.
KV_REFERENCE_FREQUENCY_HZ = 325.0


def kelvin_voigt_from_loss_factor(loss_factor: float, modulus_Pa: float,
                                  frequency_Hz: float = KV_REFERENCE_FREQUENCY_HZ) -> float:
    """beta [Pa s] whose loss factor beta omega / E equals ``loss_factor`` at ``frequency_Hz``."""
    return loss_factor * modulus_Pa / (2.0 * math.pi * frequency_Hz)


@dataclass(frozen=True)
class PatchDesign:
    """The PZT bimorph, modelled as one body bonded on the strip (Table 1, H4 PZT wafer).

    Attributes
    ----------
    leading_edge_m
        Distance of the patch edge nearest the left grip from the left grip [m]. The paper does not
        give it; 16 mm reproduces the measured 10.5 N frequencies (DESIGN.md section 5).
    kv_damping_Pa_s
        Kelvin-Voigt coefficient beta of the patch [Pa s] (not in the paper): PZT_LOSS_FACTOR at
        KV_REFERENCE_FREQUENCY_HZ (4.2e4 Pa s). Fitting is meant to identify it.
    mass_scale, stiffness_scale, actuator_scale
        Dimensionless factors on the patch's mass per length, bending stiffness and moment per volt,
        exposed so model updating can identify them. 1.0 means Table 1 as given.
    lead_wire_stiffness_N_m
        Transverse stiffness [N/m] of the bimorph's lead wires, a spring from the patch's centre to the
        frame. The paper's bimorph has two (one on copper tape on one face, one soldered to the other,
        "Experimental setup"); it gives no value. Default 0 (a free patch). A spring that does not
        depend on the tension is what Table 2's mode 1 asks for (its f1^2 = 409 (T + 2.5 N) Hz^2): the
        frequency-table fit finds 48-58 N/m (80 N/m with the patch's bending stiffness free too), what
        ~1 cm of free 30 AWG copper wire gives as a cantilever (3 E I / l^3 = 3 x 117 GPa x 1.9e-16 m^4 /
        l^3: 80 N/m at l = 9.4 mm, 50 N/m at 11 mm). Where along the patch the wires leave it
        is not known either; the centre is assumed (see the README's Table 2 section).
    """

    length_m: float = 0.038
    width_m: float = 0.019
    thickness_m: float = 533.4e-6
    modulus_Pa: float = 2.86e9
    density_kg_m3: float = 5300.0
    d31_m_per_V: float = 4.2e-12
    poisson_ratio: float = 0.31
    leading_edge_m: float = 0.016
    kv_damping_Pa_s: float = kelvin_voigt_from_loss_factor(PZT_LOSS_FACTOR, 2.86e9)
    mass_scale: float = 1.0
    stiffness_scale: float = 1.0
    actuator_scale: float = 1.0
    lead_wire_stiffness_N_m: float = 0.0

    @property
    def lead_wire_x_m(self) -> float:
        """Where the lead wires' spring acts: the patch's centre [m]."""
        return self.leading_edge_m + 0.5 * self.length_m

    @property
    def trailing_edge_m(self) -> float:
        return self.leading_edge_m + self.length_m

    @property
    def second_moment_m4(self) -> float:
        return self.width_m * self.thickness_m ** 3 / 12.0

    @property
    def mass_per_length_kg_m(self) -> float:
        return self.mass_scale * self.density_kg_m3 * self.width_m * self.thickness_m

    @property
    def bending_stiffness_Nm2(self) -> float:
        return self.stiffness_scale * self.modulus_Pa * self.second_moment_m4

    @property
    def kv_bending_Nm2s(self) -> float:
        """beta*I of the patch [N m^2 s]: the Kelvin-Voigt analogue of EI."""
        return self.stiffness_scale * self.kv_damping_Pa_s * self.second_moment_m4

    @property
    def moment_per_volt_Nm_per_V(self) -> float:
        r"""Actuator moment per volt kappa [N m / V] of the series bimorph, blocked about its mid-plane.

        Two wafers of thickness t/2 poled in opposite directions, driven across the whole thickness t,
        each see the field V/t and strain freely by +-d31 V/t. Blocked, the stress is
        -+E_pzt d31 V/t in each half, and its moment about the mid-plane is

        .. math:: \kappa = 2\,E_{pzt} b \frac{d_{31}}{t} \int_0^{t/2} z\,dz = \tfrac14 E_{pzt} b\, d_{31}\, t

        (the classical induced-strain moment of Crawley and de Luis 1987 / Smits et al. 1991, with the
        thin Kapton strip neglected next to the 10x thicker patch). With Table 1's values this is
        3.04e-8 N m/V: small, because Table 1's d31 and E_pzt are far below PZT-5H data.
        ``actuator_scale`` multiplies it for fitting; it is never tuned silently.
        """
        return (self.actuator_scale * 0.25 * self.modulus_Pa * self.width_m * self.d31_m_per_V
                * self.thickness_m)


@dataclass(frozen=True)
class StripDesign:
    """The Kapton HN strip under tension with its optional bimorph (Table 1).

    Attributes
    ----------
    tension_N
        Axial tension [N], positive = tensile.
    air_density_kg_m3
        Density of the air around the strip [kg/m^3]; 0 is a vacuum. The air's added mass and
        damping come from :mod:`labstand.model.air` (wavenumber- and Reynolds-dependent).
    air_viscosity_Pa_s
        Dynamic viscosity of that air [Pa s] (its Stokes-layer damping).
    air_damping_Ns_m2
        An extra viscous damping gamma on the transverse velocity [N s / m^2], Eq. 12's term.
        Default 0: the air model now supplies the air's damping, and gamma is what the paper used in
        its place (its 0.02 N s/m^2 is the Stokes-layer damping of this ribbon in air at 220-290 Hz,
        0.018-0.021 N s/m^2 by Sader's formula; the paper's model is ``air_density_kg_m3=0,
        air_damping_Ns_m2=0.02``). In a vacuum leave it 0.
    kv_damping_Pa_s
        Kelvin-Voigt coefficient beta of the bare strip [Pa s] (not in the paper): KAPTON_LOSS_FACTOR
        at KV_REFERENCE_FREQUENCY_HZ (1.1e3 Pa s). Much larger values over-damp the ~70 um bending
        layers beside the patch (zeta = beta omega/2E for bending).
    patch
        The bimorph, or None for the bare strip.
    """

    length_m: float = 0.218
    width_m: float = 0.019
    thickness_m: float = 51e-6
    modulus_Pa: float = 230e6
    density_kg_m3: float = 1400.0
    poisson_ratio: float = 0.34
    tension_N: float = 10.5
    air_density_kg_m3: float = AIR_DENSITY_KG_M3
    air_viscosity_Pa_s: float = AIR_VISCOSITY_PA_S
    air_damping_Ns_m2: float = 0.0
    kv_damping_Pa_s: float = kelvin_voigt_from_loss_factor(KAPTON_LOSS_FACTOR, 230e6)
    patch: PatchDesign | None = field(default_factory=PatchDesign)

    def __post_init__(self) -> None:
        positive = ("length_m", "width_m", "thickness_m", "modulus_Pa", "density_kg_m3")
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError("must be a positive finite number", key=name, value=value,
                                  allowed="> 0")
        for name in ("air_damping_Ns_m2", "kv_damping_Pa_s", "air_density_kg_m3"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError("must be non-negative", key=name, value=value, allowed=">= 0")
        if not (math.isfinite(self.air_viscosity_Pa_s) and self.air_viscosity_Pa_s > 0):
            raise ConfigError("must be a positive finite number", key="air_viscosity_Pa_s",
                              value=self.air_viscosity_Pa_s, allowed="> 0 Pa s")
        if not math.isfinite(self.tension_N):
            raise ConfigError("must be finite", key="tension_N", value=self.tension_N)
        if self.patch is not None:
            p = self.patch
            if not (0.0 <= p.leading_edge_m and p.trailing_edge_m <= self.length_m):
                raise ConfigError(
                    "patch must lie on the strip", key="patch.leading_edge_m",
                    value=p.leading_edge_m,
                    allowed=f"0 .. {self.length_m - p.length_m:.4f} m (strip length minus patch length)")
            for name in ("length_m", "width_m", "thickness_m", "modulus_Pa", "density_kg_m3",
                         "mass_scale", "stiffness_scale"):
                value = getattr(p, name)
                if not (math.isfinite(value) and value > 0):
                    raise ConfigError("must be a positive finite number", key=f"patch.{name}",
                                      value=value, allowed="> 0")
            for name in ("kv_damping_Pa_s", "lead_wire_stiffness_N_m"):
                value = getattr(p, name)
                if not (math.isfinite(value) and value >= 0):
                    raise ConfigError("must be non-negative", key=f"patch.{name}", value=value, allowed=">= 0")

    @property
    def second_moment_m4(self) -> float:
        return self.width_m * self.thickness_m ** 3 / 12.0

    @property
    def mass_per_length_kg_m(self) -> float:
        return self.density_kg_m3 * self.width_m * self.thickness_m

    @property
    def bending_stiffness_Nm2(self) -> float:
        return self.modulus_Pa * self.second_moment_m4

    @property
    def kv_bending_Nm2s(self) -> float:
        return self.kv_damping_Pa_s * self.second_moment_m4

    def without_patch(self) -> "StripDesign":
        return replace(self, patch=None)

    def with_tension(self, tension_N: float) -> "StripDesign":
        return replace(self, tension_N=float(tension_N))

    def in_vacuum(self) -> "StripDesign":
        """The same strip with no air at all (no added mass, no air damping, gamma 0)."""
        return replace(self, air_density_kg_m3=0.0, air_damping_Ns_m2=0.0)

    def section_breaks_m(self) -> tuple[float, ...]:
        """Positions where the coefficients jump (the patch edges), for exact quadrature."""
        if self.patch is None:
            return ()
        return (self.patch.leading_edge_m, self.patch.trailing_edge_m)

    def coefficients(self, x_m):
        """Piecewise-constant section properties at x (arrays shaped like x).

        Returns
        -------
        dict of arrays: ``rhoA`` [kg/m], ``EI`` [N m^2], ``betaI`` [N m^2 s].
        The bimorph adds its own mass and bending stiffness over the patch (one body bonded on the
        strip; the neutral-axis shift is negligible because E*t of the patch is 130x the strip's).
        """
        import numpy as np

        x = np.asarray(x_m, dtype=float)
        rhoA = np.full_like(x, self.mass_per_length_kg_m)
        EI = np.full_like(x, self.bending_stiffness_Nm2)
        betaI = np.full_like(x, self.kv_bending_Nm2s)
        if self.patch is not None:
            p = self.patch
            on = (x >= p.leading_edge_m) & (x <= p.trailing_edge_m)
            rhoA = rhoA + on * p.mass_per_length_kg_m
            EI = EI + on * p.bending_stiffness_Nm2
            betaI = betaI + on * p.kv_bending_Nm2s
        return {"rhoA": rhoA, "EI": EI, "betaI": betaI}


def string_frequencies_Hz(design: StripDesign, n_modes: int):
    """Closed form of the uniform pinned beam under tension (the patch ignored) [Hz].

    f_n = 1/(2 pi) sqrt((EI (n pi/L)^4 + T (n pi/L)^2) / rhoA)
    """
    import numpy as np

    k = np.arange(1, n_modes + 1) * np.pi / design.length_m
    omega2 = (design.bending_stiffness_Nm2 * k ** 4 + design.tension_N * k ** 2) / design.mass_per_length_kg_m
    return np.sqrt(omega2) / (2 * np.pi)
