"""The tension a block was measured at, as the report's and the live view's FE models use it."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np


def mean_tension_N(summaries: Sequence[Mapping[str, Any]], nominal_N: float) -> float:
    """Mean of the points' finite load-cell readings (before and after each point) [N], else ``nominal_N``.

    The strip's true tension, not the block's nominal, decides where its resonances are.
    """
    readings = [float(s[k]) for s in summaries for k in ("tension_before_N", "tension_after_N")
                if isinstance(s.get(k), (int, float)) and math.isfinite(float(s[k]))]
    return float(np.mean(readings)) if readings else float(nominal_N)
