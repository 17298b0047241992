"""The robot's policy: a stochastic function of the raw 158-feature state ONLY.

``p(speak | x)`` is a logistic function and ``p(joint class | x)`` a softmax, both over hand-set
weights on interpretable functions of ``x`` (``policy_features``), one weight set per scenario.
Because the policy reads nothing but the features, the exact probabilities at every decision
point are known (the *truth*, see ``hibridge.simulation.truth``).

The ``mall``, ``clinic`` and ``moderator`` policies weigh only those 19 simple functions, which
are (nearly) linear in the inputs the default networks take, so a linear model of those inputs
is close to their true model. The ``tutor`` policy also weighs
``INTERACTION_FEATURES``: products of what the last turn was and whom it addressed, and what
the robot did two or three turns ago. A model must combine features to follow it.

The ``guide`` policy is of another family, a decision list (:class:`RulePolicy`): the first
rule whose condition holds sets p(speak) and the class distribution, so the policy is
piecewise constant, with steps at thresholds of continuous inputs (a pause, a participation
imbalance), where every other policy is smooth. It is held out: no default was chosen on it
(``benchmarks/defaults.py`` runs it only for the final check).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hibridge.errors import ConfigError
from hibridge.features import FEATURE_INDEX
from hibridge.simulation.scenarios import SCENARIOS
from hibridge.taxonomy import FINE_ACTS, FINE_TO_LEAF, JOINT_CLASSES

_QUESTION_ACTS = tuple(a for a in FINE_ACTS if FINE_TO_LEAF[a] == "Question")
_ANSWER_ACTS = tuple(a for a in FINE_ACTS if FINE_TO_LEAF[a] == "Answer")
_ACK_ACTS = tuple(a for a in FINE_ACTS if FINE_TO_LEAF[a] == "Acknowledgement")


def _cols(*names: str) -> np.ndarray:
    return np.array([FEATURE_INDEX[n] for n in names], dtype=np.int64)


_LAST = 5
_C_PRESENT = _cols(*(f"seq_chunk_present_{k}" for k in range(6)))
_C_ROBOT_SPOKE = _cols(*(f"seq_chunk_speaker_{k}_ROBOT" for k in range(6)))
_C_Q5 = _cols(*(f"seq_chunk_utterance_type_{_LAST}_{a}" for a in _QUESTION_ACTS))
_C_Q4 = _cols(*(f"seq_chunk_utterance_type_4_{a}" for a in _QUESTION_ACTS))
_C_ANS5 = _cols(*(f"seq_chunk_utterance_type_{_LAST}_{a}" for a in _ANSWER_ACTS))
_C_ACK5 = _cols(*(f"seq_chunk_utterance_type_{_LAST}_{a}" for a in _ACK_ACTS))
_C_TO_HUMAN5 = _cols(*(f"seq_chunk_addressee_{_LAST}_part_{k}" for k in (1, 2, 3)))
_C_OUT_H = _cols(*(f"global_out_degree_{k}" for k in (1, 2, 3)))
_C_OUT = _cols(*(f"global_out_degree_{k}" for k in range(4)))
_I = FEATURE_INDEX

#: Names of the policy's inputs, all functions of the raw feature vector only.
POLICY_FEATURES: tuple[str, ...] = (
    "bias",          # 1
    "start",         # no turn yet
    "early",         # share of the 6 window positions still empty
    "to_robot",      # the last turn addressed the robot
    "to_all",        # ... addressed the whole group
    "to_human",      # ... addressed one human
    "by_robot",      # the robot spoke the last turn
    "question",      # the last act is a question (Question leaf)
    "answer",        # ... an answer
    "ack",           # ... an acknowledgement (opinion / comment)
    "statement",     # ... a statement
    "followup",      # ... a follow-up
    "robot_asked",   # the robot asked a question one turn earlier (last turn = the reply)
    "robot_share",   # robot's share of all seconds spoken
    "imbalance",     # (most - least active human seconds) / (human seconds + 1)
    "pause",         # silence before the last turn, min(s, 3) / 3
    "long_turn",     # duration of the last turn, min(d, 10) / 10
    "robot_recent",  # robot turns among the window positions / 6
    "elapsed",       # seconds spoken so far, min(t / 120, 1)
)
_PF = {n: i for i, n in enumerate(POLICY_FEATURES)}

#: Inputs of the ``tutor`` policy beyond ``POLICY_FEATURES`` (appended after them): products
#: of features and facts about older window turns.
INTERACTION_FEATURES: tuple[str, ...] = (
    "asked_robot",     # question x to_robot: a person asked the robot
    "asked_peer",      # question x to_human: a person asked another person
    "answered_robot",  # robot_asked x answer: the reply to the robot's question is an answer
    "unanswered",      # the robot asked a question three turns ago; the two turns since were
                       # humans' and neither addressed the robot
    "robot_named",     # the robot addressed one person two or three turns ago
    "quiet_warm",      # imbalance x elapsed: one person quiet once the talk has warmed up
    "long_answer",     # answer x long_turn
)
_PF.update({n: len(POLICY_FEATURES) + i for i, n in enumerate(INTERACTION_FEATURES)})
_C_Q3 = _cols(*(f"seq_chunk_utterance_type_3_{a}" for a in _QUESTION_ACTS))
_C_TO_HUMAN = {k: _cols(*(f"seq_chunk_addressee_{k}_part_{j}" for j in (1, 2, 3)))
               for k in (3, 4)}


def policy_features(X: np.ndarray) -> np.ndarray:
    """(n, len(POLICY_FEATURES)) interpretable inputs of the robot policy from raw (n, 158)."""
    X = np.atleast_2d(np.asarray(X, dtype=np.float64))
    n = X.shape[0]
    out = np.empty((n, len(POLICY_FEATURES)))
    present = X[:, _C_PRESENT]
    out[:, 0] = 1.0
    out[:, 1] = 1.0 - present[:, _LAST]
    out[:, 2] = 1.0 - present.mean(axis=1)
    out[:, 3] = X[:, _I[f"seq_chunk_addressee_{_LAST}_ROBOT"]]
    out[:, 4] = X[:, _I[f"seq_chunk_addressee_{_LAST}_ALL"]]
    out[:, 5] = X[:, _C_TO_HUMAN5].sum(axis=1)
    out[:, 6] = X[:, _I[f"seq_chunk_speaker_{_LAST}_ROBOT"]]
    out[:, 7] = X[:, _C_Q5].sum(axis=1)
    out[:, 8] = X[:, _C_ANS5].sum(axis=1)
    out[:, 9] = X[:, _C_ACK5].sum(axis=1)
    out[:, 10] = X[:, _I[f"seq_chunk_utterance_type_{_LAST}_Statement"]]
    out[:, 11] = X[:, _I[f"seq_chunk_utterance_type_{_LAST}_Follow Up"]]
    out[:, 12] = X[:, _I["seq_chunk_speaker_4_ROBOT"]] * X[:, _C_Q4].sum(axis=1)
    total = X[:, _C_OUT].sum(axis=1)
    out[:, 13] = np.divide(X[:, _I["global_out_degree_0"]], total,
                           out=np.zeros(n), where=total > 0)
    oh = X[:, _C_OUT_H]
    active = oh > 0
    hi = np.where(active, oh, -np.inf).max(axis=1)
    lo = np.where(active, oh, np.inf).min(axis=1)
    spread = np.where(active.sum(axis=1) >= 2, hi - lo, 0.0)
    out[:, 14] = spread / (oh.sum(axis=1) + 1.0)
    out[:, 15] = np.minimum(X[:, _I[f"seq_chunk_silence_{_LAST}"]], 3.0) / 3.0
    out[:, 16] = np.minimum(X[:, _I[f"seq_chunk_duration_{_LAST}"]], 10.0) / 10.0
    out[:, 17] = X[:, _C_ROBOT_SPOKE].sum(axis=1) / 6.0
    out[:, 18] = np.minimum(total / 120.0, 1.0)
    return out


def interaction_features(X: np.ndarray, phi: np.ndarray | None = None) -> np.ndarray:
    """(n, len(INTERACTION_FEATURES)) from raw (n, 158) and their ``policy_features``."""
    X = np.atleast_2d(np.asarray(X, dtype=np.float64))
    phi = policy_features(X) if phi is None else phi
    f = {n: phi[:, i] for n, i in _PF.items() if i < len(POLICY_FEATURES)}
    robot = {k: X[:, _I[f"seq_chunk_speaker_{k}_ROBOT"]] for k in (3, 4, 5)}
    human = {k: X[:, _I[f"seq_chunk_present_{k}"]] * (1.0 - robot[k]) for k in (4, 5)}
    unanswered = (robot[3] * X[:, _C_Q3].sum(axis=1) * human[4] * human[5]
                  * (1.0 - X[:, _I["seq_chunk_addressee_4_ROBOT"]]) * (1.0 - f["to_robot"]))
    named = np.maximum(robot[3] * X[:, _C_TO_HUMAN[3]].sum(axis=1),
                       robot[4] * X[:, _C_TO_HUMAN[4]].sum(axis=1))
    return np.stack([f["question"] * f["to_robot"], f["question"] * f["to_human"],
                     f["robot_asked"] * f["answer"], unanswered, named,
                     f["imbalance"] * f["elapsed"], f["answer"] * f["long_turn"]], axis=1)


_R = {k: int(v) for k, v in FEATURE_INDEX.items()}
_RQ5, _RQ4 = _C_Q5.tolist(), _C_Q4.tolist()
_RANS5, _RACK5, _RTOH5 = _C_ANS5.tolist(), _C_ACK5.tolist(), _C_TO_HUMAN5.tolist()
_RPRES, _RROBOT = _C_PRESENT.tolist(), _C_ROBOT_SPOKE.tolist()


def _policy_features_row(x: np.ndarray) -> list[float]:
    """``policy_features`` of ONE raw state in plain Python (the simulator's hot path; the
    test suite checks it against the vectorised reference)."""
    v = x.tolist()
    out0 = [1.0, 1.0 - v[_RPRES[-1]], 1.0 - sum(v[i] for i in _RPRES) / 6.0,
            v[_R[f"seq_chunk_addressee_{_LAST}_ROBOT"]], v[_R[f"seq_chunk_addressee_{_LAST}_ALL"]],
            sum(v[i] for i in _RTOH5), v[_R[f"seq_chunk_speaker_{_LAST}_ROBOT"]],
            sum(v[i] for i in _RQ5), sum(v[i] for i in _RANS5), sum(v[i] for i in _RACK5),
            v[_R[f"seq_chunk_utterance_type_{_LAST}_Statement"]],
            v[_R[f"seq_chunk_utterance_type_{_LAST}_Follow Up"]],
            v[_R["seq_chunk_speaker_4_ROBOT"]] * sum(v[i] for i in _RQ4)]
    oh = [v[_R[f"global_out_degree_{k}"]] for k in (1, 2, 3)]
    total = v[_R["global_out_degree_0"]] + oh[0] + oh[1] + oh[2]
    active = [o for o in oh if o > 0]
    spread = max(active) - min(active) if len(active) >= 2 else 0.0
    return [*out0,
            v[_R["global_out_degree_0"]] / total if total > 0 else 0.0,
            spread / (oh[0] + oh[1] + oh[2] + 1.0),
            min(v[_R[f"seq_chunk_silence_{_LAST}"]], 3.0) / 3.0,
            min(v[_R[f"seq_chunk_duration_{_LAST}"]], 10.0) / 10.0,
            sum(v[i] for i in _RROBOT) / 6.0,
            min(total / 120.0, 1.0)]


_RQ3 = _C_Q3.tolist()
_RTOH = {k: c.tolist() for k, c in _C_TO_HUMAN.items()}
_RROBOT_AT = {k: _R[f"seq_chunk_speaker_{k}_ROBOT"] for k in (3, 4, 5)}
_RPRES_AT = {k: _R[f"seq_chunk_present_{k}"] for k in (4, 5)}
_RTO_ROBOT4 = _R["seq_chunk_addressee_4_ROBOT"]


def _interaction_row(x: np.ndarray, phi: list[float]) -> list[float]:
    """``interaction_features`` of ONE raw state in plain Python (tested against it)."""
    v = x.tolist()
    q, to_robot, answer = phi[_PF["question"]], phi[_PF["to_robot"]], phi[_PF["answer"]]
    robot = {k: v[i] for k, i in _RROBOT_AT.items()}
    human = {k: v[i] * (1.0 - robot[k]) for k, i in _RPRES_AT.items()}
    unanswered = (robot[3] * sum(v[i] for i in _RQ3) * human[4] * human[5]
                  * (1.0 - v[_RTO_ROBOT4]) * (1.0 - to_robot))
    named = max(robot[3] * sum(v[i] for i in _RTOH[3]), robot[4] * sum(v[i] for i in _RTOH[4]))
    return [q * to_robot, q * phi[_PF["to_human"]], phi[_PF["robot_asked"]] * answer,
            unanswered, named, phi[_PF["imbalance"]] * phi[_PF["elapsed"]],
            answer * phi[_PF["long_turn"]]]


def _features(X: np.ndarray, interactions: bool) -> np.ndarray:
    """``policy_features`` of raw states X, and ``interaction_features`` after them if asked."""
    phi = policy_features(X)
    return np.hstack([phi, interaction_features(X, phi)]) if interactions else phi


@dataclass(frozen=True)
class Policy:
    """Hand-set logistic speak gate and softmax over the 10 joint classes. With
    ``interactions`` the weights also cover ``INTERACTION_FEATURES`` (after the others)."""

    speak_w: np.ndarray      # (F,)
    class_w: np.ndarray      # (10, F)
    sharpness: float = 1.0   # multiplies the class logits (tunes the Bayes-optimal Hit@1)

    @property
    def interactions(self) -> bool:
        """Whether the weights cover ``INTERACTION_FEATURES`` too (F = 19 + 7, else 19)."""
        return self.speak_w.shape[0] > len(POLICY_FEATURES)

    def features(self, X: np.ndarray) -> np.ndarray:
        """The inputs the weights apply to, (n, F), for raw states X."""
        return _features(X, self.interactions)

    def probabilities(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact ``p(speak | x)`` (n,) and ``p(joint class | x)`` (n, 10) for raw states X."""
        phi = self.features(X)
        p_speak = 1.0 / (1.0 + np.exp(-(phi @ self.speak_w)))
        logits = self.sharpness * (phi @ self.class_w.T)
        logits -= logits.max(axis=1, keepdims=True)
        e = np.exp(logits)
        return p_speak, e / e.sum(axis=1, keepdims=True)

    def row(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """``probabilities`` of one raw state, fast (the simulator calls it every turn)."""
        row = _policy_features_row(x)
        if self.interactions:
            row += _interaction_row(x, row)
        phi = np.array(row)
        p_speak = 1.0 / (1.0 + float(np.exp(-(phi @ self.speak_w))))
        logits = self.sharpness * (self.class_w @ phi)
        e = np.exp(logits - logits.max())
        return p_speak, e / e.sum()


#: A rule's condition: the policy's inputs by name (arrays of a batch, or one state's floats)
#: to whether the rule applies (a boolean array, or a bool).
Condition = Callable[[Mapping[str, Any]], Any]


@dataclass(frozen=True)
class Rule:
    """One line of a decision list: where ``when`` holds, the robot speaks with probability
    ``speak`` and chooses among the joint classes in proportion to ``classes`` (by name)."""

    when: Condition
    speak: float
    classes: Mapping[str, float]


#: Every class keeps this share of a rule's distribution, spread evenly (no class impossible).
RULE_FLOOR = 0.04


@dataclass(frozen=True)
class RulePolicy:
    """A decision list over ``POLICY_FEATURES`` and ``INTERACTION_FEATURES``: the first rule
    that holds decides (the last must always hold). Same interface as :class:`Policy`."""

    rules: tuple[Rule, ...]
    #: p(speak) (R,) and p(joint class) (R, 10) of each rule, made once from ``rules``
    speak: np.ndarray = field(init=False, repr=False, compare=False)
    classes: np.ndarray = field(init=False, repr=False, compare=False)

    #: the rules read the interaction features too (the same attribute as a Policy's)
    interactions = True

    def __post_init__(self) -> None:
        for rule in self.rules:
            unknown = set(rule.classes) - set(JOINT_CLASSES)
            if unknown or not 0.0 <= rule.speak <= 1.0:
                raise ConfigError(f"bad rule: classes {sorted(unknown)}, speak {rule.speak}")
        w = np.array([[r.classes.get(c, 0.0) for c in JOINT_CLASSES] for r in self.rules])
        w = w / w.sum(axis=1, keepdims=True)
        object.__setattr__(self, "speak", np.array([r.speak for r in self.rules]))
        object.__setattr__(self, "classes",
                           (1.0 - RULE_FLOOR) * w + RULE_FLOOR / len(JOINT_CLASSES))

    def features(self, X: np.ndarray) -> np.ndarray:
        """The inputs the rules read, (n, 26), for raw states X."""
        return _features(X, self.interactions)

    def probabilities(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact ``p(speak | x)`` (n,) and ``p(joint class | x)`` (n, 10) for raw states X."""
        phi = self.features(X)
        named = {k: phi[:, i] for k, i in _PF.items()}
        which = np.full(phi.shape[0], -1)
        for i, rule in enumerate(self.rules):
            hold = np.broadcast_to(np.asarray(rule.when(named), dtype=bool), which.shape)
            which[(which < 0) & hold] = i
        if (which < 0).any():
            raise ConfigError("the decision list's last rule must always hold")
        return self.speak[which], self.classes[which]

    def row(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """``probabilities`` of one raw state (the simulator calls it every turn): the rules
        are read in order until one holds."""
        row = _policy_features_row(x)
        row += _interaction_row(x, row)
        named = {k: row[i] for k, i in _PF.items()}
        for i, rule in enumerate(self.rules):
            if rule.when(named):
                return float(self.speak[i]), self.classes[i]
        raise ConfigError("the decision list's last rule must always hold")


def _vec(weights: Mapping[str, float], interactions: bool = False) -> np.ndarray:
    v = np.zeros(len(POLICY_FEATURES) + (len(INTERACTION_FEATURES) if interactions else 0))
    for k, w in weights.items():
        v[_PF[k]] = w
    return v


def _policy(speak: Mapping[str, float], classes: Mapping[str, Mapping[str, float]],
            sharpness: float, interactions: bool = False) -> Policy:
    assert set(classes) == set(JOINT_CLASSES)
    return Policy(_vec(speak, interactions),
                  np.stack([_vec(classes[c], interactions) for c in JOINT_CLASSES]), sharpness)


_MALL = _policy(
    speak={"bias": -1.0, "start": 3.0, "to_robot": 2.4, "to_all": 1.0, "to_human": -1.3,
           "by_robot": -2.2, "question": 0.6, "answer": 0.6, "robot_asked": 0.5, "pause": 1.0,
           "robot_share": -1.5, "robot_recent": -0.5},
    classes={
        "Question|ALL": {"bias": 0.5, "start": 2.0, "early": 0.5, "to_all": 0.3, "ack": 0.9,
                         "statement": 0.5, "question": -1.6, "answer": -0.3},
        "Question|INDIVIDUAL": {"bias": 0.1, "imbalance": 2.5, "ack": 0.6, "by_robot": 0.6,
                                "question": -1.6, "to_human": 0.4},
        "Statement|ALL": {"bias": 0.2, "start": 1.2, "by_robot": 1.0, "ack": 0.6,
                          "elapsed": 0.8, "question": -1.0, "statement": 0.4},
        "Statement|INDIVIDUAL": {"bias": -0.2, "question": 0.7, "to_robot": 0.4,
                                 "followup": 0.8, "long_turn": 0.8},
        "Acknowledgement|ALL": {"bias": -0.7, "to_all": 1.2, "answer": 1.0,
                                "robot_asked": 0.7},
        "Acknowledgement|INDIVIDUAL": {"bias": -0.3, "answer": 1.5, "to_robot": 0.5,
                                       "robot_asked": 0.9, "ack": 0.4},
        "Follow-up|ALL": {"bias": -0.7, "to_all": 1.0, "ack": 1.2, "robot_asked": 0.4},
        "Follow-up|INDIVIDUAL": {"bias": -0.6, "ack": 1.0, "answer": 0.7, "to_robot": 0.5,
                                 "long_turn": 0.5},
        "Answer|ALL": {"bias": -1.6, "question": 2.6, "to_all": 1.6, "to_robot": -0.4},
        "Answer|INDIVIDUAL": {"bias": -1.5, "question": 2.6, "to_robot": 1.5},
    },
    sharpness=1.6,
)

_CLINIC = _policy(
    speak={"bias": -1.6, "start": 2.5, "to_robot": 3.0, "to_all": 0.4, "to_human": -1.5,
           "by_robot": -2.0, "question": 1.0, "pause": 0.8, "robot_share": -0.8},
    classes={
        "Question|ALL": {"bias": -0.8, "start": 1.5, "pause": 0.6, "ack": 0.4},
        "Question|INDIVIDUAL": {"bias": -0.6, "followup": 0.8, "ack": 0.5, "imbalance": 0.8},
        "Statement|ALL": {"bias": -0.3, "start": 1.8, "by_robot": 0.8, "statement": 0.3},
        "Statement|INDIVIDUAL": {"bias": -0.2, "question": 0.8, "to_robot": 0.6,
                                 "long_turn": 0.6},
        "Acknowledgement|ALL": {"bias": -1.5, "to_all": 1.0, "ack": 0.8},
        "Acknowledgement|INDIVIDUAL": {"bias": -0.6, "ack": 1.0, "answer": 1.2,
                                       "robot_asked": 0.8},
        "Follow-up|ALL": {"bias": -2.0, "to_all": 0.8, "answer": 0.6},
        "Follow-up|INDIVIDUAL": {"bias": -1.0, "answer": 1.0, "robot_asked": 1.0},
        "Answer|ALL": {"bias": -1.0, "question": 2.4, "to_all": 1.8, "to_robot": -0.5},
        "Answer|INDIVIDUAL": {"bias": -0.2, "question": 2.8, "to_robot": 1.5},
    },
    sharpness=1.4,
)

_MODERATOR = _policy(
    speak={"bias": -1.4, "start": 3.0, "to_robot": 2.2, "to_all": 0.6, "to_human": -1.0,
           "by_robot": -2.4, "pause": 1.4, "imbalance": 2.0, "robot_share": -2.0,
           "question": 0.3, "long_turn": 0.6},
    classes={
        "Question|ALL": {"bias": 0.6, "start": 1.6, "pause": 0.8, "ack": 0.6, "statement": 0.4},
        "Question|INDIVIDUAL": {"bias": 0.2, "imbalance": 3.5, "to_human": 0.5,
                                "question": -0.8},
        "Statement|ALL": {"bias": 0.3, "start": 2.0, "elapsed": 1.2, "long_turn": 0.6,
                          "question": -1.0},
        "Statement|INDIVIDUAL": {"bias": -0.8, "to_robot": 0.6, "statement": 0.5},
        "Acknowledgement|ALL": {"bias": -0.4, "to_all": 1.2, "ack": 0.6, "robot_asked": 0.6},
        "Acknowledgement|INDIVIDUAL": {"bias": -0.2, "answer": 1.2, "robot_asked": 1.0,
                                       "to_robot": 0.4},
        "Follow-up|ALL": {"bias": -0.6, "ack": 0.8, "to_all": 0.6, "long_turn": 0.8},
        "Follow-up|INDIVIDUAL": {"bias": -0.4, "answer": 0.8, "to_robot": 0.6,
                                 "robot_asked": 0.6},
        "Answer|ALL": {"bias": -1.6, "question": 2.2, "to_all": 1.4},
        "Answer|INDIVIDUAL": {"bias": -1.2, "question": 2.4, "to_robot": 1.6},
    },
    sharpness=1.5,
)

# A tutor with a study group: it answers a question put to it (and not one the students put
# to each other), acknowledges a short answer to its own question and follows up a long one,
# explains when its question got no reply, invites a quiet student once the session has
# warmed up, and does not single out one student twice in a row.
_TUTOR = _policy(
    speak={"bias": -1.2, "start": 3.0, "to_robot": 1.6, "asked_robot": 1.2, "to_all": 0.4,
           "to_human": -0.6, "asked_peer": -1.2, "by_robot": -2.4, "unanswered": 1.8,
           "pause": 1.2, "robot_share": -1.5, "quiet_warm": 1.5},
    classes={
        "Question|ALL": {"bias": 0.3, "start": 1.5, "robot_named": 1.4, "ack": 0.4,
                         "question": -1.2},
        "Question|INDIVIDUAL": {"bias": -0.4, "quiet_warm": 4.0, "robot_named": -1.6,
                                "answered_robot": 0.4},
        "Statement|ALL": {"bias": -0.2, "start": 1.0, "unanswered": 2.6, "elapsed": 0.4,
                          "question": -1.0},
        "Statement|INDIVIDUAL": {"bias": -1.2, "asked_peer": 1.8, "followup": 0.6},
        "Acknowledgement|ALL": {"bias": -1.0, "to_all": 0.8, "ack": 0.6},
        "Acknowledgement|INDIVIDUAL": {"bias": -0.8, "answered_robot": 2.6, "long_answer": -2.0},
        "Follow-up|ALL": {"bias": -1.2, "unanswered": 1.2, "ack": 0.5},
        "Follow-up|INDIVIDUAL": {"bias": -1.4, "answered_robot": 0.6, "long_answer": 2.6},
        "Answer|ALL": {"bias": -2.0, "question": 0.8, "to_all": 0.6, "asked_robot": 0.4},
        "Answer|INDIVIDUAL": {"bias": -1.8, "question": 0.4, "asked_robot": 3.2},
    },
    sharpness=1.5, interactions=True,
)


# A museum guide with a visiting group, as a decision list: it answers what it is asked,
# acknowledges (or, after a long reply, follows up) answers to its own questions, explains
# again when its question got no reply, asks a quiet visitor once the group has talked a while
# (sooner after a pause), fills a long pause, and otherwise tells the group about the exhibit
# when it has not spoken for a while. The thresholds make the policy a step function.
_GUIDE = RulePolicy((
    Rule(lambda f: f["start"] > 0, 0.9,
         {"Statement|ALL": 5, "Question|ALL": 3, "Question|INDIVIDUAL": 1}),
    Rule(lambda f: f["asked_robot"] > 0, 0.92,
         {"Answer|INDIVIDUAL": 7, "Answer|ALL": 1.5, "Statement|INDIVIDUAL": 1}),
    Rule(lambda f: (f["question"] > 0) & (f["to_all"] > 0), 0.55,
         {"Answer|ALL": 6, "Statement|ALL": 2, "Question|ALL": 1}),
    Rule(lambda f: f["by_robot"] > 0, 0.06,
         {"Statement|ALL": 4, "Follow-up|ALL": 2, "Question|ALL": 2}),
    Rule(lambda f: f["asked_peer"] > 0, 0.08, {"Statement|ALL": 3, "Acknowledgement|ALL": 2}),
    Rule(lambda f: (f["answered_robot"] > 0) & (f["long_turn"] >= 0.25), 0.75,
         {"Follow-up|INDIVIDUAL": 6, "Acknowledgement|INDIVIDUAL": 3, "Question|INDIVIDUAL": 1}),
    Rule(lambda f: f["answered_robot"] > 0, 0.8,
         {"Acknowledgement|INDIVIDUAL": 6, "Acknowledgement|ALL": 2, "Follow-up|INDIVIDUAL": 1.5}),
    Rule(lambda f: f["unanswered"] > 0, 0.7,
         {"Statement|ALL": 4, "Question|INDIVIDUAL": 3, "Follow-up|ALL": 2}),
    Rule(lambda f: (f["imbalance"] > 0.35) & (f["elapsed"] > 0.4) & (f["pause"] > 0.33), 0.65,
         {"Question|INDIVIDUAL": 7, "Question|ALL": 1, "Statement|INDIVIDUAL": 1}),
    Rule(lambda f: (f["imbalance"] > 0.35) & (f["elapsed"] > 0.4), 0.3,
         {"Question|INDIVIDUAL": 7, "Question|ALL": 1, "Statement|INDIVIDUAL": 1}),
    Rule(lambda f: f["pause"] > 0.5, 0.6,
         {"Question|ALL": 4, "Statement|ALL": 4, "Follow-up|ALL": 1}),
    Rule(lambda f: ((f["ack"] > 0) | (f["statement"] > 0)) & (f["to_robot"] > 0), 0.6,
         {"Acknowledgement|INDIVIDUAL": 3, "Statement|INDIVIDUAL": 3, "Follow-up|INDIVIDUAL": 2}),
    Rule(lambda f: (f["robot_recent"] < 0.2) & (f["elapsed"] > 0.25), 0.35,
         {"Statement|ALL": 5, "Question|ALL": 2, "Acknowledgement|ALL": 1}),
    Rule(lambda f: True, 0.18,
         {"Acknowledgement|ALL": 3, "Statement|ALL": 3, "Question|ALL": 2, "Follow-up|ALL": 1}),
))

POLICIES: dict[str, Policy | RulePolicy] = {"mall": _MALL, "clinic": _CLINIC,
                                            "moderator": _MODERATOR, "tutor": _TUTOR,
                                            "guide": _GUIDE}


def scenario_policy(name: str) -> Policy | RulePolicy:
    """The policy of scenario ``name``; a clear ``ConfigError`` for an unknown name."""
    if name not in POLICIES:
        raise ConfigError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}")
    return POLICIES[name]


def policy_probabilities(scenario: str, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The exact robot policy of ``scenario`` at raw states X: (p_speak (n,), p_class (n, 10))."""
    return scenario_policy(scenario).probabilities(X)
