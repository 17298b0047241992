"""hibridge.baselines."""
