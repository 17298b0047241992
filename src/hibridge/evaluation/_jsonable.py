"""Moved: the JSON-safe helpers are ``hibridge._json`` (one for the whole package); this
module only re-exports them for code that still imports it from here."""

from hibridge._json import finite_or_none, jsonable, nan_if_none

__all__ = ["finite_or_none", "jsonable", "nan_if_none"]
