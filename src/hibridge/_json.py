"""The one JSON-safe conversion of the package: results (dataclasses, numpy scalars/arrays,
NaN) into strict JSON values, and back (None -> NaN). Neutral (no hibridge imports), so every
layer can use it."""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Mapping
from typing import Any

import numpy as np


def jsonable(obj: Any) -> Any:
    """A JSON-safe copy of ``obj``: NaN/inf -> None, numpy -> Python, dataclasses -> dicts,
    tuples -> lists. ``json.dumps(jsonable(x), allow_nan=False)`` never fails."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        if hasattr(obj, "to_dict"):
            return jsonable(obj.to_dict())
        return {f.name: jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        return [jsonable(v) for v in obj.tolist()]
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return finite_or_none(obj)
    return obj


def plain(obj: Any) -> Any:
    """``obj`` with NumPy scalars and arrays as Python values, mappings (string keys) and
    sequences (as lists) converted inside; a float stays itself (``json.dumps`` writes inf and
    NaN as Infinity/NaN and reads them back), unlike :func:`jsonable`."""
    if isinstance(obj, Mapping):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def finite_or_none(v: Any) -> float | None:
    """``v`` as a float, or None when it is missing, not a number, NaN or infinite."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def nan_if_none(v: Any) -> float:
    """Inverse of the NaN -> None mapping for numbers read back from JSON."""
    return float("nan") if v is None else float(v)


def digit_limit_problem(e: BaseException) -> str | None:
    """"a number has more than N digits" when ``json.loads`` refused a text for Python's
    limit on the digits of an integer (its own message advises ``sys.set_int_max_str_digits``,
    which a user of hibridge cannot act on), else None."""
    if isinstance(e, ValueError) and "integer string conversion" in str(e):
        return f"a number has more than {sys.get_int_max_str_digits()} digits"
    return None
