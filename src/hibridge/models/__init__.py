"""hibridge.models."""
