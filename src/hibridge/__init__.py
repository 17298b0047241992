"""hibridge: group-robot dialogue management (HiBRIDGE)."""
__version__ = "0.1.0"
