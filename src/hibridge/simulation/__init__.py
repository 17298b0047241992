"""Scenario simulator: synthetic group-robot conversations with a KNOWN robot policy.

It sits above ``hibridge.features`` (the robot's policy reads the 158 features of the
conversation so far, computed with ``ConversationState``) and below the models. One module a
concern: ``scenarios`` (the content of the five scenarios), ``policy`` (the feature-only robot
policy), ``generator`` (``simulate``: humans with hidden state, the robot sampling its policy)
and ``truth`` (the exact policy at every decision point and the Bayes-optimal Hit@k).
"""

from hibridge.simulation.generator import simulate
from hibridge.simulation.policy import (
    INTERACTION_FEATURES,
    POLICIES,
    POLICY_FEATURES,
    Policy,
    Rule,
    RulePolicy,
    policy_features,
    policy_probabilities,
    scenario_policy,
)
from hibridge.simulation.scenarios import HELD_OUT, LEAF_ACT, SCENARIOS
from hibridge.simulation.truth import TruthRow, bayes_optimal_hits, read_truth, write_truth

__all__ = [
    "HELD_OUT", "INTERACTION_FEATURES", "LEAF_ACT", "POLICIES", "POLICY_FEATURES", "SCENARIOS",
    "Policy", "Rule", "RulePolicy", "TruthRow", "bayes_optimal_hits", "policy_features",
    "policy_probabilities", "read_truth", "scenario_policy", "simulate", "write_truth",
]
