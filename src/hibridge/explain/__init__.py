"""hibridge.explain."""
