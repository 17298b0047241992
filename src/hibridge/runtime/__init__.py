"""hibridge.runtime."""
