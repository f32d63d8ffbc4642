"""The paper's measured frequencies (Table 2 and the 10.5 N peaks) and their comparison with the model."""

from __future__ import annotations

import csv
from dataclasses import dataclass, replace
from importlib import resources

from labstand.model.design import StripDesign
from labstand.model.strip import StripModel

#: The paper's own worst model error in Table 2 [%].
PAPER_WORST_ERROR_PCT = 6.5


@dataclass(frozen=True)
class FrequencyRow:
    tension_N: float
    mode: int
    experiment_Hz: float
    paper_model_Hz: float | None
    model_Hz: float | None = None

    @property
    def error_pct(self) -> float | None:
        """(experiment - model)/experiment in percent, the paper's sign (negative = model high)."""
        if self.model_Hz is None:
            return None
        return 100.0 * (self.experiment_Hz - self.model_Hz) / self.experiment_Hz

    def as_dict(self) -> dict:
        """JSON form, in the names every command uses: ``frequency_Hz`` is the measured one."""
        return {"tension_N": self.tension_N, "mode": self.mode, "frequency_Hz": self.experiment_Hz,
                "paper_model_frequency_Hz": self.paper_model_Hz, "model_frequency_Hz": self.model_Hz,
                "error_pct": self.error_pct}


def paper_frequencies() -> list[FrequencyRow]:
    """Rows of Table 2 plus the 10.5 N measured peaks, from the packaged CSV."""
    text = resources.files("labstand.data").joinpath("table2_paper.csv").read_text()
    lines = [line for line in text.splitlines() if line and not line.startswith("#")]
    rows = []
    for rec in csv.DictReader(lines):
        paper = rec["paper_model_Hz"].strip()
        rows.append(FrequencyRow(tension_N=float(rec["tension_N"]), mode=int(rec["mode"]),
                                 experiment_Hz=float(rec["experiment_Hz"]),
                                 paper_model_Hz=float(paper) if paper else None))
    return rows


def table2(design: StripDesign | None = None, n_elements: int = 256) -> list[FrequencyRow]:
    """Table 2 with this model's frequencies at every tension."""
    design = design or StripDesign()
    rows = paper_frequencies()
    out = []
    for tension in sorted({r.tension_N for r in rows}):
        mine = [r for r in rows if r.tension_N == tension]
        model = StripModel(design.with_tension(tension), n_elements)
        f = model.modes(max(r.mode for r in mine)).frequencies_Hz
        out.extend(replace(r, model_Hz=float(f[r.mode - 1])) for r in mine)
    return out
