"""The air around the strip: the mass it carries and the damping it adds, by wavenumber.

A thin ribbon of width b moving normal to itself drags air with it. Its hydrodynamic load per unit
length, for a deflection varying along the strip as sin(k x) at angular frequency omega, is

    f = -(pi rho b^2 / 4) Gamma(kappa, Re) w'',   kappa = k b,   Re = rho omega b^2 / (4 mu),

so the added mass per length is (pi rho b^2/4) Re(Gamma) and the damping per length
(pi rho b^2/4) omega Im(Gamma) (a load in phase with the velocity). Two published results give Gamma:

- **Sader (1998)**, J. Appl. Phys. 84, 64-76, Eqs. (18)-(22): the 2-D ribbon (kappa -> 0) in a viscous
  fluid, Gamma_2D(Re) = Omega(Re) Gamma_circ(Re) (the circular cylinder's exact Stokes-layer result times
  Sader's rational correction for a thin blade, accurate to 0.1 % for 1e-6 <= Re <= 1e4; above, the
  ribbon's boundary-layer term Gamma - 1 keeps its Re = 1e4 ratio to the cylinder's). Gamma_2D -> 1 as Re -> infinity: the potential-flow added
  mass rho pi b^2 / 4; its imaginary part is the Stokes-layer damping ~ Re^-1/2.
- **Van Eysden and Sader (2006)**, J. Appl. Phys. 100, 114916, the flexural mode of a ribbon in an
  inviscid fluid for any kappa, by their rational fit to the exact 3-D result (quoted again in their
  2007 paper, J. Appl. Phys. 101, 044908):
  Gamma_3D(kappa) = (1 + 0.74273 kappa + 0.14862 kappa^2) / (1 + 0.74273 kappa + 0.35004 kappa^2 +
  0.058364 kappa^3). It is 1 at kappa = 0 (the 2-D value) and (8/pi)/kappa for kappa >> 1, i.e.
  (pi rho b^2/4)(8/pi)/(k b) = 2 rho b / k per length: rho/k per unit area on each face, the added mass
  of a plate wave in an unbounded fluid.

labstand uses Gamma = Gamma_3D(kappa) Gamma_2D(Re), which is exact in both limits (kappa -> 0 with
viscosity; Re -> infinity at any kappa); in between it scales the viscous part (5-7 % of Gamma at the
strip's Reynolds numbers, 3e3-2e4) by the 3-D reduction, an approximation of that small part only.

**Acoustic radiation** is left out, and :func:`dipole_radiation_damping_ratio` says why: every mode of
the strip is subsonic (its bending/string waves travel at ~90 m/s, far below 343 m/s), so an unbounded
ribbon radiates nothing and the finite strip radiates only as a compact dipole: < 0.5 % of the viscous
damping for modes 1-5 (0.3 % for mode 3, 0.14 % for mode 2, less for the others).

**In the model** the air's operator is diagonal in the strip's sine functions sin(n pi x / L) (the
pinned strip's natural wavenumbers, k_n = n pi / L): on the FE basis it is

    M_air = m_inf M1 + (2/L) G^T diag(m_n - m_inf) G,   G[n, j] = int_0^L phi_j sin(k_n x) dx,

with m_n the added mass per length at k_n (and the same for the damping c_n), m_inf that of the last
sine kept (wavenumbers above it get m_inf, far above the band). The frequency in Re is that of the
bare strip's own wave at k_n (omega^2 (rho A + m_n) = T k^2 + EI k^4), so the model stays linear and
time-invariant: the viscous damping's sqrt(omega) dependence becomes a dependence on the wavenumber.
The patch region (same width) is loaded in the same way. ``density_kg_m3 = 0`` is a vacuum.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
from numpy.polynomial.polynomial import polyval
from scipy.special import kve

#: Speed of sound in air at 20 degC, m/s.
SOUND_SPEED_M_S = 343.0
#: Sine functions resolved exactly by the air operator (k up to 24 pi / L, kappa 6.6 for the strip; 32 or
#: 64 terms move modes 1-12 by < 1e-5).
AIR_SINE_TERMS = 24

#: Upper end of the Reynolds numbers Sader's correction was fitted over; above, the ribbon's boundary-layer
#: term keeps its ratio there to the cylinder's exact one (the rational fit itself turns unphysical by
#: Re ~ 1e8), so Gamma -> 1 like Re^-1/2.
SADER_MAX_REYNOLDS = 1e4

_SADER_RE_NUM = (0.91324, -0.48274, 0.46842, -0.12886, 0.044055, -0.0035117, 0.00069085)
_SADER_RE_DEN = (1.0, -0.56964, 0.48690, -0.13444, 0.045155, -0.0035862, 0.00069085)
_SADER_IM_NUM = (-0.024134, -0.029256, 0.016294, -0.00010961, 0.000064577, -0.000044510)
_SADER_IM_DEN = (1.0, -0.59702, 0.55182, -0.18357, 0.079156, -0.014369, 0.0028361)


def ribbon_hydrodynamic_function(reynolds) -> np.ndarray:
    """Sader's (1998) Gamma of a thin 2-D ribbon in a viscous fluid (complex; Im > 0 dissipates).

    Parameters
    ----------
    reynolds : array_like
        Re = rho omega b^2 / (4 mu), > 0.
    """
    re = np.asarray(reynolds, dtype=float)
    if np.any(~np.isfinite(re)) or np.any(re <= 0):
        raise ValueError(f"Reynolds numbers must be finite and > 0, got {re}")
    fitted = _sader(np.minimum(re, SADER_MAX_REYNOLDS))
    # above the fit's range the ribbon's boundary-layer term keeps its ratio to the cylinder's at the edge
    beyond = 1.0 + _BOUNDARY_LAYER_RATIO * (_circular(re) - 1.0)
    return np.where(re > SADER_MAX_REYNOLDS, beyond, fitted)


def _circular(re: np.ndarray) -> np.ndarray:
    """The circular cylinder's exact Gamma (Stokes 1851; Sader 1998 Eq. 18)."""
    root = np.sqrt(1j * re)
    z = -1j * root
    return 1.0 + 4j * kve(1, z) / (root * kve(0, z))   # kve: the exp scaling cancels in the ratio


def _sader(re: np.ndarray) -> np.ndarray:
    """Omega(Re) Gamma_circ(Re) with Sader's rational Omega (Eqs. 21-22), for Re <= 1e4."""
    tau = np.log10(re)
    omega = (polyval(tau, _SADER_RE_NUM) / polyval(tau, _SADER_RE_DEN)
             + 1j * polyval(tau, _SADER_IM_NUM) / polyval(tau, _SADER_IM_DEN))
    return omega * _circular(re)


#: (Gamma_2D - 1) / (Gamma_circ - 1) at Re = SADER_MAX_REYNOLDS, held above it.
_BOUNDARY_LAYER_RATIO = complex((_sader(np.array(SADER_MAX_REYNOLDS)) - 1.0)
                                / (_circular(np.array(SADER_MAX_REYNOLDS)) - 1.0))


def flexural_inviscid_factor(kappa) -> np.ndarray:
    """Van Eysden and Sader's (2006) inviscid Gamma_3D(kappa) of a ribbon bending with wavenumber k,
    kappa = k b (1 at kappa = 0; (8/pi)/kappa for kappa >> 1)."""
    k = np.asarray(kappa, dtype=float)
    if np.any(~np.isfinite(k)) or np.any(k < 0):
        raise ValueError(f"kappa must be finite and >= 0, got {k}")
    return (1.0 + 0.74273 * k + 0.14862 * k ** 2) / (1.0 + 0.74273 * k + 0.35004 * k ** 2 + 0.058364 * k ** 3)


def hydrodynamic_function(kappa, reynolds) -> np.ndarray:
    """Gamma(kappa, Re) = Gamma_3D(kappa) Gamma_2D(Re) (see the module docstring)."""
    return flexural_inviscid_factor(kappa) * ribbon_hydrodynamic_function(reynolds)


@dataclass(frozen=True)
class AirLoad:
    """Added mass and damping per unit length of the strip at wavenumbers ``wavenumbers_1_m``.

    Attributes
    ----------
    wavenumbers_1_m : (n,) k_n [1/m]
    frequencies_Hz : (n,) the bare strip's frequency at k_n (what Re is evaluated at) [Hz]
    added_mass_kg_m : (n,) m_n [kg/m]
    damping_Ns_m2 : (n,) c_n [N s/m^2]
    two_d_mass_kg_m : rho pi b^2 / 4, the 2-D inviscid value [kg/m]
    """

    wavenumbers_1_m: np.ndarray
    frequencies_Hz: np.ndarray
    added_mass_kg_m: np.ndarray
    damping_Ns_m2: np.ndarray
    two_d_mass_kg_m: float


_LOAD_CACHE: OrderedDict[tuple, AirLoad] = OrderedDict()
_LOAD_CACHE_SIZE = 16


def air_load(*, density_kg_m3: float, viscosity_Pa_s: float, width_m: float, mass_per_length_kg_m: float,
             tension_N: float, bending_stiffness_Nm2: float, wavenumbers_1_m: np.ndarray,
             tolerance: float = 1e-12, max_iterations: int = 20) -> AirLoad:
    """m_n and c_n of a ribbon at wavenumbers k_n, each at the frequency the bare strip has there.

    omega_n solves omega^2 (rho A + m(k_n, omega)) = T k_n^2 + EI k_n^4 (a fixed point: m depends on
    omega only through the small viscous part, so it converges fast: iterated to ``tolerance``).

    The last few loads are kept (their arrays read-only): a fit asks for the same tension again and
    again (the patch position's numerical derivative, the tension's own derivatives), and the load
    depends on nothing a fit moves but the tension.
    """
    k = np.asarray(wavenumbers_1_m, dtype=float)
    key = (float(density_kg_m3), float(viscosity_Pa_s), float(width_m), float(mass_per_length_kg_m),
           float(tension_N), float(bending_stiffness_Nm2), k.tobytes(), float(tolerance), int(max_iterations))
    hit = _LOAD_CACHE.get(key)
    if hit is not None:
        _LOAD_CACHE.move_to_end(key)
        return hit
    load = _air_load(density_kg_m3, viscosity_Pa_s, width_m, mass_per_length_kg_m, tension_N,
                     bending_stiffness_Nm2, k.copy(), tolerance, max_iterations)
    for array in (load.wavenumbers_1_m, load.frequencies_Hz, load.added_mass_kg_m, load.damping_Ns_m2):
        array.flags.writeable = False
    _LOAD_CACHE[key] = load
    while len(_LOAD_CACHE) > _LOAD_CACHE_SIZE:
        _LOAD_CACHE.popitem(last=False)
    return load


def _air_load(density_kg_m3: float, viscosity_Pa_s: float, width_m: float, mass_per_length_kg_m: float,
              tension_N: float, bending_stiffness_Nm2: float, k: np.ndarray, tolerance: float,
              max_iterations: int) -> AirLoad:
    two_d = math.pi * density_kg_m3 * width_m ** 2 / 4.0
    if density_kg_m3 == 0.0:
        zero = np.zeros_like(k)
        omega = np.sqrt((tension_N * k ** 2 + bending_stiffness_Nm2 * k ** 4) / mass_per_length_kg_m)
        return AirLoad(k, omega / (2 * math.pi), zero, zero.copy(), 0.0)
    stiffness = np.maximum(tension_N * k ** 2 + bending_stiffness_Nm2 * k ** 4, 1e-300)
    mass = np.full_like(k, two_d)
    inviscid = flexural_inviscid_factor(k * width_m)
    for _ in range(max_iterations):
        omega = np.sqrt(stiffness / (mass_per_length_kg_m + mass))
        gamma = inviscid * ribbon_hydrodynamic_function(density_kg_m3 * omega * width_m ** 2 / (4.0 * viscosity_Pa_s))
        previous, mass = mass, two_d * gamma.real
        if np.all(np.abs(mass - previous) <= tolerance * np.abs(mass)):
            break
    return AirLoad(wavenumbers_1_m=k, frequencies_Hz=omega / (2 * math.pi), added_mass_kg_m=mass,
                   damping_Ns_m2=two_d * omega * gamma.imag, two_d_mass_kg_m=two_d)


def dipole_radiation_damping_ratio(*, density_kg_m3: float, sound_speed_m_s: float, frequency_Hz: float,
                                   net_added_mass_kg: float, modal_mass_kg: float) -> float:
    """Damping ratio a mode gets from radiating sound as a compact dipole (an upper bound here).

    A body much smaller than the wavelength that pushes a net force F cos(omega t) on the air is an
    acoustic dipole: far-field pressure p = k F cos(theta) / (4 pi r), so it radiates the mean power
    W = k^2 F^2 / (24 pi rho c) (the point-force field, e.g. Howe, *Acoustics of Fluid-Structure
    Interactions*, 1998). With F = omega^2 m_net q for a modal amplitude q, m_net = int m_a(x) phi(x) dx the
    air's net added mass in the mode, against the mean power zeta omega^3 M q^2 a damping ratio dissipates:
    zeta = k^2 omega m_net^2 / (24 pi rho c M).
    """
    if density_kg_m3 == 0.0:
        return 0.0
    omega = 2 * math.pi * frequency_Hz
    k = omega / sound_speed_m_s
    return k ** 2 * omega * net_added_mass_kg ** 2 / (24 * math.pi * density_kg_m3 * sound_speed_m_s * modal_mass_kg)
