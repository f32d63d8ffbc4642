"""The model parameters that fitting may free, by name, and their mapping to a search vector.

Each parameter knows how to read and write itself on a :class:`~labstand.model.StripDesign`, its
unit, its default bounds and its transform: positive scale and damping factors are searched in
``log`` (so a step means the same relative change at any value, and bounds stay positive);
tension and patch position are searched linearly, in units of a typical step (``scale``) so all
search variables are of order one.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from labstand.errors import ConfigError
from labstand.model.assembly import StripParts, air_tension_derivative
from labstand.model.design import StripDesign
from labstand.model.sensitivity import ModelDerivative


def _need_patch(design: StripDesign, name: str) -> None:
    if design.patch is None:
        raise ConfigError("the design has no patch, so this parameter cannot be fitted", key=name,
                          allowed="a design with a patch, or leave the parameter fixed")


def _patch_get(attr: str) -> Callable[[StripDesign], float]:
    def get(design: StripDesign) -> float:
        _need_patch(design, attr)
        return float(getattr(design.patch, attr))
    return get


def _patch_set(attr: str) -> Callable[[StripDesign, float], StripDesign]:
    def set_(design: StripDesign, value: float) -> StripDesign:
        _need_patch(design, attr)
        return replace(design, patch=replace(design.patch, **{attr: float(value)}))
    return set_


def _kv_scale_set(design: StripDesign, value: float) -> StripDesign:
    """Multiply the strip's and the patch's Kelvin-Voigt coefficients by ``value``."""
    out = replace(design, kv_damping_Pa_s=design.kv_damping_Pa_s * value)
    if design.patch is not None:
        out = replace(out, patch=replace(design.patch, kv_damping_Pa_s=design.patch.kv_damping_Pa_s * value))
    return out


@dataclass(frozen=True)
class Parameter:
    """One fittable parameter.

    Attributes
    ----------
    name : canonical name (with unit suffix where it has one)
    unit : unit text for reports ('' for dimensionless)
    log : search in log(value) if True, else in value / scale
    scale : typical step of a linear parameter [its unit]
    bounds : default (lower, upper) [its unit]
    modal : whether it changes natural frequencies or damping (actuator gain does not)
    relative : True for factors applied on top of the design (value 1 = design as given)
    span : a plausible change of the parameter (its unit for linear ones, a factor for log ones):
        the data must pin it down to better than half this, one sigma, or it is not identifiable
    derivative : the derivative of the model's matrices with respect to the search variable, from
        the assembled parts (the matrices are linear in every value but the patch position, whose
        mesh moves with it; None: differentiate the assembly numerically)
    """

    name: str
    unit: str
    log: bool
    scale: float
    bounds: tuple[float, float]
    modal: bool
    get: Callable[[StripDesign], float]
    set: Callable[[StripDesign, float], StripDesign]
    description: str
    relative: bool = False
    span: float = 2.0
    derivative: Callable[[StripDesign, StripParts], ModelDerivative] | None = None

    def span_in_search_units(self) -> float:
        return math.log(self.span) if self.log else self.span / self.scale


TENSION_STEP_N = 0.1
#: The lead wires' search step, N/m (Table 2's fit finds ~80 N/m).
LEAD_WIRE_STEP_N_M = 10.0


def tension_derivative(design: StripDesign, parts: StripParts, step_N: float = 1.0, order: int = 1) -> ModelDerivative:
    """The model's derivative per ``step_N`` of tension (``order`` 2: the second per step_N^2): the
    tension stiffness, and the air's weak dependence on the tension (its Reynolds numbers are the bare
    strip's wave frequencies'). The stiffness is linear in T, so its second derivative is zero."""
    air = air_tension_derivative(design, parts.mesh, order)
    stiffness = step_N * parts.tension_unit if order == 1 else None
    if air is None:
        return ModelDerivative(stiffness=stiffness)
    step_N = step_N ** order
    dm, dc, dwm, dwc = air
    return ModelDerivative(stiffness=stiffness, mass=(step_N * dm) * parts.air,
                           damping=(step_N * dc) * parts.air, air_mass_weights=step_N * dwm,
                           air_damping_weights=step_N * dwc)


PARAMETERS: dict[str, Parameter] = {p.name: p for p in (
    Parameter("tension_N", "N", False, TENSION_STEP_N, (0.5, 60.0), True,
              lambda d: d.tension_N, lambda d, v: d.with_tension(v), "strip tension", span=1.0,
              derivative=lambda d, p: tension_derivative(d, p, TENSION_STEP_N)),
    Parameter("patch_position_m", "m", False, 1e-3, (0.0, 0.18), True,
              _patch_get("leading_edge_m"), _patch_set("leading_edge_m"),
              "distance of the patch's leading edge from the left grip", span=2e-3),
    Parameter("patch_mass_scale", "", True, 1.0, (0.2, 5.0), True,
              _patch_get("mass_scale"), _patch_set("mass_scale"), "factor on the patch mass per length",
              derivative=lambda d, p: ModelDerivative(mass=p.mass_patch)),
    Parameter("patch_stiffness_scale", "", True, 1.0, (0.02, 50.0), True,
              _patch_get("stiffness_scale"), _patch_set("stiffness_scale"),
              "factor on the patch bending stiffness (and on its Kelvin-Voigt term, which scales with it)",
              derivative=lambda d, p: ModelDerivative(stiffness=p.bending_patch, damping=p.kv_patch)),
    Parameter("lead_wire_stiffness_N_m", "N/m", False, LEAD_WIRE_STEP_N_M, (0.0, 1000.0), True,
              _patch_get("lead_wire_stiffness_N_m"), _patch_set("lead_wire_stiffness_N_m"),
              "transverse stiffness of the bimorph's lead wires, a spring at the patch's centre", span=50.0,
              derivative=lambda d, p: ModelDerivative(stiffness=LEAD_WIRE_STEP_N_M * p.lead_wire_unit)),
    Parameter("kv_strip_Pa_s", "Pa s", True, 1.0, (1.0, 1e6), True,
              lambda d: d.kv_damping_Pa_s, lambda d, v: replace(d, kv_damping_Pa_s=float(v)),
              "Kelvin-Voigt coefficient of the bare strip",
              derivative=lambda d, p: ModelDerivative(damping=p.kv_strip)),
    Parameter("kv_patch_Pa_s", "Pa s", True, 1.0, (1e2, 1e9), True,
              _patch_get("kv_damping_Pa_s"), _patch_set("kv_damping_Pa_s"),
              "Kelvin-Voigt coefficient of the patch",
              derivative=lambda d, p: ModelDerivative(damping=p.kv_patch)),
    Parameter("kv_scale", "", True, 1.0, (1e-2, 1e2), True,
              lambda d: 1.0, _kv_scale_set, "factor on both Kelvin-Voigt coefficients", relative=True,
              derivative=lambda d, p: ModelDerivative(damping=p.kelvin_voigt)),
    Parameter("air_damping_Ns_m2", "N s/m^2", True, 1.0, (1e-5, 10.0), True,
              lambda d: d.air_damping_Ns_m2, lambda d, v: replace(d, air_damping_Ns_m2=float(v)),
              "viscous air damping gamma",
              derivative=lambda d, p: ModelDerivative(damping=p.air_damping_Ns_m2 * p.air)),
    Parameter("actuator_scale", "", True, 1.0, (1e-3, 1e3), False,
              _patch_get("actuator_scale"), _patch_set("actuator_scale"),
              "factor on the bimorph moment per volt (absorbs drive-chain gain errors)",
              derivative=lambda d, p: ModelDerivative(actuator=p.actuator)),
)}

#: Short names accepted on the command line and in configs.
ALIASES: dict[str, str] = {
    "tension": "tension_N", "patch_position": "patch_position_m", "leading_edge": "patch_position_m",
    "patch_mass": "patch_mass_scale", "patch_stiffness": "patch_stiffness_scale",
    "kv_strip": "kv_strip_Pa_s", "kv_patch": "kv_patch_Pa_s", "kv_damping": "kv_scale", "kv": "kv_scale",
    "air_damping": "air_damping_Ns_m2", "actuator": "actuator_scale",
    "lead_wire_stiffness": "lead_wire_stiffness_N_m", "lead_wire": "lead_wire_stiffness_N_m",
}

_EXCLUSIVE = (("kv_scale", "kv_strip_Pa_s"), ("kv_scale", "kv_patch_Pa_s"))


def canonical_name(name: str) -> str:
    """Canonical parameter name for a name or alias; ConfigError naming the allowed ones."""
    key = name.strip()
    key = ALIASES.get(key, key)
    if key not in PARAMETERS:
        raise ConfigError("unknown fit parameter", key="free", value=name,
                          allowed=", ".join(list(PARAMETERS) + sorted(ALIASES)))
    return key


def parse_free(names: str | Iterable[str]) -> tuple[str, ...]:
    """Canonical, de-duplicated names from ``'a,b,c'`` or a sequence; checks exclusive pairs."""
    items = names.split(",") if isinstance(names, str) else list(names)
    out: list[str] = []
    for item in items:
        if not str(item).strip():
            continue
        key = canonical_name(str(item))
        if key not in out:
            out.append(key)
    if not out:
        raise ConfigError("no parameter to fit", key="free", value=names,
                          allowed=", ".join(PARAMETERS))
    for a, b in _EXCLUSIVE:
        if a in out and b in out:
            raise ConfigError(f"'{a}' and '{b}' cannot both be free (they move the same damping)",
                              key="free", value=",".join(out), allowed=f"one of {a}, {b}")
    return tuple(out)


class ParameterVector:
    """Maps free parameters of a base design to an order-one search vector and back.

    Parameters
    ----------
    base : the design the free parameters start from (fixed ones keep its values)
    free : canonical names
    bounds : optional {name: (lower, upper)} overriding the defaults [parameter unit]
    """

    def __init__(self, base: StripDesign, free: Sequence[str],
                 bounds: Mapping[str, tuple[float, float]] | None = None) -> None:
        self.base = base
        self.free = tuple(free)
        self.params = [PARAMETERS[n] for n in self.free]
        given = {canonical_name(k): v for k, v in (bounds or {}).items()}
        self.bounds_phys: list[tuple[float, float]] = []
        for p in self.params:
            lo, hi = given.get(p.name, p.bounds)
            if p.name == "patch_position_m" and base.patch is not None:
                hi = min(hi, base.length_m - base.patch.length_m)
            if not (lo < hi) or (p.log and lo <= 0):
                raise ConfigError("bounds must be increasing (and positive for scale/damping parameters)",
                                  key=f"bounds.{p.name}", value=(lo, hi))
            self.bounds_phys.append((float(lo), float(hi)))
        self.initial = np.array([p.get(base) for p in self.params], dtype=float)
        for p, v, (lo, hi) in zip(self.params, self.initial, self.bounds_phys):
            if not lo <= v <= hi:
                raise ConfigError("starting value lies outside the bounds", key=f"bounds.{p.name}",
                                  value=v, allowed=f"{lo:g} .. {hi:g} {p.unit}")

    def to_vector(self, values: Sequence[float]) -> np.ndarray:
        """Physical values -> search vector."""
        return np.array([math.log(v) if p.log else v / p.scale for p, v in zip(self.params, values)])

    def to_values(self, theta: Sequence[float]) -> np.ndarray:
        """Search vector -> physical values."""
        return np.array([math.exp(t) if p.log else t * p.scale for p, t in zip(self.params, theta)])

    def bounds_vector(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = zip(*self.bounds_phys) if self.params else ((), ())
        return self.to_vector(lo), self.to_vector(hi)

    def design(self, theta: Sequence[float]) -> StripDesign:
        """The base design with the free parameters set from a search vector."""
        design = self.base
        for p, v in zip(self.params, self.to_values(theta)):
            design = p.set(design, v)
        return design

    def to_values_one(self, k: int, t: float) -> float:
        """Search variable -> physical value of parameter ``k``."""
        p = self.params[k]
        return math.exp(t) if p.log else t * p.scale

    def std_one(self, k: int, t: float, std_t: float) -> float:
        """One-sigma of parameter ``k``'s physical value from that of its search variable (delta method)."""
        p = self.params[k]
        return self.to_values_one(k, t) * std_t if p.log else p.scale * std_t

    def std_values(self, theta: np.ndarray, cov_theta: np.ndarray) -> np.ndarray:
        """One-sigma uncertainty of each physical value from the search-vector covariance (delta method)."""
        var = np.clip(np.diag(cov_theta), 0.0, None)
        values = self.to_values(theta)
        return np.array([v * math.sqrt(s) if p.log else p.scale * math.sqrt(s)
                         for p, v, s in zip(self.params, values, var)])
