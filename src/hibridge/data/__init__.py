"""hibridge.data."""
