"""Fit measurements against the model: modal identification, FE model updating, MAC.

- :mod:`labstand.fit.modal_id`: LSCF stabilization chart, pole selection, LSFD residues, real mode
  shapes, peak picking, the stabilization-chart figure.
- :mod:`labstand.fit.update`: staged least-squares updating of named model parameters on FRFs (each
  point at its own tension, robust loss, exclusions, identifiability).
- :mod:`labstand.fit.frf_model`: the model FRFs and their analytic Jacobian the update uses.
- :mod:`labstand.fit.uncertainty`: conditional, model-form and bootstrap error bars.
- :mod:`labstand.fit.lsq`: the bounded Levenberg-Marquardt solver.
- :mod:`labstand.fit.frequencies`: fit to natural-frequency tables at several tensions (Table 2).
- :mod:`labstand.fit.archive_fit`: the same on one block of a session archive.
- :mod:`labstand.fit.mac`, :mod:`labstand.fit.parameters`: MAC and the parameter registry.
"""

from labstand.fit.archive_fit import ArchiveFit, fit_archive
from labstand.fit.frequencies import (FrequencyEntry, FrequencyFitResult, fit_frequency_table, paper_table,
                                      read_frequency_csv)
from labstand.fit.mac import mac_matrix, pair_modes
from labstand.fit.modal_id import (ModalIdentification, StabilityCriteria, StabilizationChart, identify_modes,
                                   identify_with_poles, lsfd, peak_pick, plot_stabilization, real_mode_shapes,
                                   select_poles, stabilization_chart)
from labstand.fit.parameters import PARAMETERS, parse_free
from labstand.fit.update import (BurstSpectra, FittedParameter, ModeComparison, PointFit, TensionPrior,
                                 UpdateResult, fit_frfs)

__all__ = [
    "ArchiveFit", "BurstSpectra", "FittedParameter", "FrequencyEntry", "FrequencyFitResult", "ModalIdentification",
    "ModeComparison", "PARAMETERS", "PointFit", "StabilityCriteria", "StabilizationChart", "TensionPrior", "UpdateResult",
    "fit_archive", "fit_frequency_table", "fit_frfs", "identify_modes", "identify_with_poles", "lsfd",
    "mac_matrix", "pair_modes", "paper_table", "parse_free", "peak_pick", "plot_stabilization",
    "read_frequency_csv", "real_mode_shapes", "select_poles", "stabilization_chart",
]
