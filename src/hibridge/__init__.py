"""hibridge: group-robot dialogue management (HiBRIDGE).

The Python API in one line each (imported on first use, so ``import hibridge`` stays light):
``hibridge.behaviour_frame(table)`` / ``hibridge.gate_frame(table)`` -> ``(X, y, groups)``;
``hibridge.make_estimator(name, **hyperparameters)``; ``hibridge.load_estimator(dir)``.
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"

_API = ("behaviour_frame", "gate_frame", "decision_batch", "make_estimator", "load_estimator",
        "register_estimator", "fit_and_score")


def __getattr__(name: str) -> Any:
    if name in _API:
        from hibridge import estimators

        return getattr(estimators, name)
    raise AttributeError(f"module 'hibridge' has no attribute {name!r}")


__all__ = ["__version__", *_API]
