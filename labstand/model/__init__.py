"""Finite-element model of the tensioned strip with its PZT bimorph.

>>> from labstand.model import StripModel, StripDesign
>>> StripModel(StripDesign(tension_N=10.5), n_elements=256).modes(3).frequencies_Hz  # doctest: +SKIP
"""

from labstand.model.design import PatchDesign, StripDesign, string_frequencies_Hz
from labstand.model.strip import DEFAULT_AMPLIFIER_GAIN, ModalResult, StateSpace, StripModel

__all__ = ["DEFAULT_AMPLIFIER_GAIN", "ModalResult", "PatchDesign", "StateSpace", "StripDesign",
           "StripModel", "string_frequencies_Hz"]
