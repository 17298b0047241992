"""hibridge.evaluation."""
