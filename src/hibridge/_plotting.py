"""Axis limits shared by the report's plots and the surrogates' fidelity curve."""

from __future__ import annotations

import math

#: The grid axis limits snap to.
STEP = 0.05


def step_below(x: float, step: float = STEP) -> float:
    """One grid step below ``x`` floored to the grid (0.781 -> 0.70; 0.90 -> 0.85), so the
    lowest value never sits on the frame."""
    return round(math.floor(x / step + 1e-9) * step - step, 12)


def step_above(x: float, step: float = STEP) -> float:
    """One grid step above ``x`` ceiled to the grid (0.71 -> 0.80; 0.40 -> 0.45)."""
    return round(math.ceil(x / step - 1e-9) * step + step, 12)
