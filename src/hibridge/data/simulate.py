"""Moved: the simulator is the package ``hibridge.simulation`` (it sits above ``features``).

This module only re-exports its public names so that ``from hibridge.data.simulate import
simulate`` keeps working; new code imports from ``hibridge.simulation``.
"""

from hibridge.simulation import (
    LEAF_ACT,
    POLICIES,
    POLICY_FEATURES,
    SCENARIOS,
    Policy,
    TruthRow,
    bayes_optimal_hits,
    policy_features,
    policy_probabilities,
    read_truth,
    simulate,
    write_truth,
)

__all__ = [
    "LEAF_ACT", "POLICIES", "POLICY_FEATURES", "SCENARIOS", "Policy", "TruthRow",
    "bayes_optimal_hits", "policy_features", "policy_probabilities", "read_truth",
    "simulate", "write_truth",
]
