"""Seeds: the range a user may give, and the form scikit-learn takes.

A user's seed is an integer in 0..2**32-1 (NumPy's legacy range, which scikit-learn's
``random_state`` requires). hibridge derives further seeds from it (``seed * 1000 + fold``
for a fold's models, one per ensemble member or tuning worker), which may pass that range;
:func:`sklearn_seed` folds a derived seed back into it wherever scikit-learn, NumPy's global
RNG or Optuna's sampler takes one.
``numpy.random.default_rng`` and torch take any non-negative seed as it is.
"""

from __future__ import annotations

import numbers
from typing import Any

#: The largest seed a user may give.
MAX_SEED = 2**32 - 1


def seed_problem(value: Any, maximum: int | None = MAX_SEED) -> str | None:
    """Why ``value`` is not a seed (None when it is one): a user's is at most ``maximum``; an
    estimator's may be a derived one (``maximum=None``), any non-negative integer."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        return f"must be an integer, got {value!r}"
    if value < 0:
        return f"must be 0 or more, got {value}"
    if maximum is not None and value > maximum:
        return f"must be at most {maximum} (2**32 - 1), got {value}"
    return None


def check_seed(seed: Any, what: str = "seed") -> int:
    """``seed`` if it is one (a derived one too), else a ConfigError saying why."""
    from hibridge.errors import ConfigError

    problem = seed_problem(seed, maximum=None)
    if problem is not None:
        raise ConfigError(f"{what} {problem}")
    return int(seed)


def sklearn_seed(seed: int) -> int:
    """``seed`` (any non-negative integer, a derived one too) as a ``random_state``."""
    return int(seed) % (MAX_SEED + 1)
