"""Scenario simulator: synthetic group-robot conversations with a KNOWN robot policy.

Three scenarios modelled on the paper's datasets (Sec. 5.1): ``mall`` (an entertainer robot in a
shopping mall: quizzes, jokes, directions, small talk; 2-3 people), ``clinic`` (an information
robot in a memory clinic, mostly answering; 2 people) and ``moderator`` (a robot moderating a
group negotiation about subletting rooms: initiative, balancing participation; 2-3 people).

The robot's policy is stochastic and depends ONLY on the raw 158-feature state ``x`` of the
conversation so far (computed with ``ConversationState``): ``p(speak | x)`` is a logistic
function and ``p(joint class | x)`` a softmax, both over hand-set weights on interpretable
functions of ``x`` (``policy_features``). So for every decision point the exact probabilities
are known, written as the *truth*, and the Bayes-optimal Hit@k of a dataset can be computed
(``bayes_optimal_hits``). The humans' turns follow scenario logic with hidden state; the fine act
inside the robot's chosen leaf and the person addressed by an INDIVIDUAL behaviour follow fixed
rules. Everything is drawn from one ``numpy.random.Generator``: a seed fixes the output bytes.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hibridge._atomic import atomic_open
from hibridge.data.schema import DEFAULT_ROBOT, Conversation, Dataset, Turn
from hibridge.errors import ConfigError, DataError, Problem
from hibridge.features import FEATURE_INDEX, ConversationState, decision_points
from hibridge.progress import ProgressCallback
from hibridge.taxonomy import ALL, FINE_ACTS, FINE_TO_LEAF, JOINT_CLASSES, LEAVES

SCENARIOS: tuple[str, ...] = ("mall", "clinic", "moderator")

# --------------------------------------------------------------------------------------
# The robot policy: interpretable functions of the raw 158 features
# --------------------------------------------------------------------------------------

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


@dataclass(frozen=True)
class Policy:
    """Hand-set logistic speak gate and softmax over the 10 joint classes."""

    speak_w: np.ndarray      # (F,)
    class_w: np.ndarray      # (10, F)
    sharpness: float = 1.0   # multiplies the class logits (tunes the Bayes-optimal Hit@1)

    def probabilities(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact ``p(speak | x)`` (n,) and ``p(joint class | x)`` (n, 10) for raw states X."""
        phi = policy_features(X)
        p_speak = 1.0 / (1.0 + np.exp(-(phi @ self.speak_w)))
        logits = self.sharpness * (phi @ self.class_w.T)
        logits -= logits.max(axis=1, keepdims=True)
        e = np.exp(logits)
        return p_speak, e / e.sum(axis=1, keepdims=True)

    def row(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """``probabilities`` of one raw state, fast (the simulator calls it every turn)."""
        phi = np.array(_policy_features_row(x))
        p_speak = 1.0 / (1.0 + float(np.exp(-(phi @ self.speak_w))))
        logits = self.sharpness * (self.class_w @ phi)
        e = np.exp(logits - logits.max())
        return p_speak, e / e.sum()


def _vec(weights: Mapping[str, float]) -> np.ndarray:
    v = np.zeros(len(POLICY_FEATURES))
    for k, w in weights.items():
        v[_PF[k]] = w
    return v


def _policy(speak: Mapping[str, float], classes: Mapping[str, Mapping[str, float]],
            sharpness: float) -> Policy:
    assert set(classes) == set(JOINT_CLASSES)
    return Policy(_vec(speak), np.stack([_vec(classes[c]) for c in JOINT_CLASSES]), sharpness)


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

POLICIES: dict[str, Policy] = {"mall": _MALL, "clinic": _CLINIC, "moderator": _MODERATOR}


def policy_probabilities(scenario: str, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The exact robot policy of ``scenario`` at raw states X: (p_speak (n,), p_class (n, 10))."""
    return _scenario(scenario).probabilities(X)


# --------------------------------------------------------------------------------------
# Scenario content: names, group sizes, lengths, human behaviour and utterance templates
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Scenario:
    names: tuple[str, ...]
    group_sizes: tuple[int, ...]
    length: tuple[int, int]              # turns, inclusive range
    robot_acts: dict[str, dict[str, float]]   # leaf -> fine act -> weight
    templates: dict[str, tuple[str, ...]]     # "robot:<act>" / "human:<act>" -> templates
    fills: dict[str, tuple[str, ...]]
    human_to_robot: float                # p(a human's initiative addresses the robot)
    least_active: float                  # p(robot's INDIVIDUAL addressee = least active)


_MALL_FILLS = {
    "shop": ("pharmacy", "bookshop", "food court", "cinema", "shoe shop", "supermarket",
             "electronics store", "toy shop", "bakery", "bank"),
    "floor": ("ground", "first", "second", "third"),
    "place": ("escalators", "main entrance", "fountain", "car park lift", "information desk"),
    "country": ("Portugal", "Japan", "Kenya", "Canada", "Norway", "Peru", "Egypt"),
    "thing": ("the weather", "the weekend", "the new cinema", "shopping", "football"),
}
_CLINIC_FILLS = {
    "place": ("radiology department", "waiting room", "pharmacy", "cafeteria", "toilets",
              "reception", "memory assessment room", "blood test room"),
    "person": ("the doctor", "the nurse", "Dr. Rossi", "the psychologist", "the receptionist"),
    "time": ("ten minutes", "half an hour", "twenty minutes", "an hour"),
    "floor": ("ground", "first", "second"),
    "thing": ("the appointment", "the memory test", "the parking ticket", "the blood test"),
}
_MOD_FILLS = {
    "room": ("the big room", "the small room", "the room with the balcony",
             "the room next to the kitchen"),
    "price": ("300", "350", "400", "450", "500", "550"),
    "item": ("the rent", "the cleaning rota", "the deposit", "the bills", "the balcony"),
    "person": ("a student", "a nurse", "a young couple", "a musician"),
}

_MALL_TEMPLATES: dict[str, tuple[str, ...]] = {
    "robot:Factual Question": ("Quiz time! What is the capital of {country}?",
                               "Here is a quiz: which country has more lakes, {country} or "
                               "Canada?", "Do you know on which floor the {shop} is?"),
    "robot:Opinion Question": ("What do you think about {thing}?",
                               "Which do you prefer, the {shop} or the {shop2}?"),
    "robot:Offer": ("Would you like to hear a joke?", "Shall I tell you today's news?",
                    "Do you want me to show you the way to the {shop}?"),
    "robot:Small Talk": ("How is your day going?", "Are you enjoying your visit to the mall?",
                         "Hello there! Nice to see you."),
    "robot:Statement": ("Here is a joke: why did the robot go shopping? It needed new bytes.",
                        "Today the {shop} has a special offer on everything.",
                        "I am the mall robot, I can give directions, quizzes and jokes."),
    "robot:Opinion": ("I love that answer!", "That sounds like a great idea.",
                      "I think the {shop} is the best place in the mall."),
    "robot:Comment": ("Okay.", "Interesting.", "I see, thank you."),
    "robot:Follow Up": ("Can you tell me more about that?", "Why do you say that?",
                        "And what about you?"),
    "robot:Positive Answer": ("Yes, that is correct!", "Yes, the {shop} is open today."),
    "robot:Negative Answer": ("No, sorry, that is not right.", "No, the {shop} is closed."),
    "robot:Other Answer": ("The {shop} is on the {floor} floor, next to the {place}.",
                           "Go past the {place} and the {shop} is on your left.",
                           "The answer was {country}."),
    "human:Factual Question": ("Where is the {shop}?", "Which floor is the {shop} on?",
                               "Is the {shop} in this mall?"),
    "human:Opinion Question": ("What do you think about {thing}?", "Do you like it here?"),
    "human:Offer": ("Shall we go to the {shop} after this?", "Do you want a coffee?"),
    "human:Small Talk": ("Hello robot!", "Hi, what is your name?", "Nice weather today."),
    "human:Statement": ("We are looking for a present.", "I came here for the {shop}.",
                        "I have been to {country} once."),
    "human:Opinion": ("I think that is funny.", "That was a good one.", "I do not agree."),
    "human:Comment": ("Okay.", "Ha ha.", "Right.", "Oh, I see."),
    "human:Follow Up": ("And how do I get there?", "What else can you do?",
                        "Can you say that again?"),
    "human:Positive Answer": ("Yes!", "Yes, please.", "Sure, go ahead."),
    "human:Negative Answer": ("No.", "No, thank you.", "Not really."),
    "human:Other Answer": ("I think it is {country}.", "Maybe the {shop}?", "I do not know."),
}
_CLINIC_TEMPLATES: dict[str, tuple[str, ...]] = {
    "robot:Factual Question": ("Do you have your appointment letter with you?",
                               "What time is your appointment?"),
    "robot:Opinion Question": ("How are you feeling today?", "Was the waiting time okay?"),
    "robot:Offer": ("Would you like me to call {person}?",
                    "Shall I show you where the {place} is?"),
    "robot:Small Talk": ("Good morning, welcome to the memory clinic.",
                         "Hello, I am the clinic robot."),
    "robot:Statement": ("{person} will see you in about {time}.",
                        "Please remember to bring {thing} next time.",
                        "I can answer questions about the clinic and your appointment."),
    "robot:Opinion": ("That is a good question.", "I am glad to hear that."),
    "robot:Comment": ("Okay.", "I understand.", "Thank you."),
    "robot:Follow Up": ("Is there anything else I can help you with?",
                        "Did you find the {place}?"),
    "robot:Positive Answer": ("Yes, {person} is here today.", "Yes, you can wait here."),
    "robot:Negative Answer": ("No, the {place} is closed at the moment.",
                              "No, you do not need to pay for {thing}."),
    "robot:Other Answer": ("The {place} is on the {floor} floor.",
                           "It takes about {time}.", "{person} is in room twelve."),
    "human:Factual Question": ("Where is the {place}?", "How long will we wait?",
                               "When do we see {person}?", "Do I need {thing}?"),
    "human:Opinion Question": ("Do you think it will take long?", "Is it a good idea to wait?"),
    "human:Offer": ("Shall I get you a coffee?", "Do you want to sit down?"),
    "human:Small Talk": ("Hello.", "Good morning.", "It is busy today."),
    "human:Statement": ("We have an appointment with {person}.", "My mother is here for "
                        "{thing}.", "We came by bus."),
    "human:Opinion": ("That is very helpful.", "I think we are early."),
    "human:Comment": ("Okay.", "Thank you.", "Right."),
    "human:Follow Up": ("And after that?", "Sorry, which floor?", "What do we do next?"),
    "human:Positive Answer": ("Yes.", "Yes, I have it here."),
    "human:Negative Answer": ("No.", "No, I forgot it."),
    "human:Other Answer": ("At ten o'clock.", "I am not sure.", "About {time}."),
}
_MOD_TEMPLATES: dict[str, tuple[str, ...]] = {
    "robot:Factual Question": ("How much should we ask for {room}?",
                               "Who should take care of {item}?"),
    "robot:Opinion Question": ("What does everyone think about renting {room} to {person}?",
                               "Do you agree with that price?", "What is your view on {item}?"),
    "robot:Offer": ("Shall we move on to {item}?", "Would you like me to summarise?"),
    "robot:Small Talk": ("Welcome everyone, let us get started.", "Hello, nice to meet you."),
    "robot:Statement": ("Let me summarise: {room} goes for {price} euros.",
                        "We still have to decide about {item}.",
                        "Your task is to agree how and at what price to sublet the rooms."),
    "robot:Opinion": ("That sounds like a fair compromise.", "Good point."),
    "robot:Comment": ("Okay.", "Thank you for sharing.", "I see."),
    "robot:Follow Up": ("Can you explain why?", "And what would you offer instead?"),
    "robot:Positive Answer": ("Yes, that is allowed.", "Yes, we agreed on that."),
    "robot:Negative Answer": ("No, that was not decided yet.", "No, the rules do not allow it."),
    "robot:Other Answer": ("The budget is {price} euros per month.",
                           "You have ten minutes left."),
    "human:Factual Question": ("How much is {room}?", "Who pays for {item}?"),
    "human:Opinion Question": ("What do you think about {price} euros?",
                               "Should we give {room} to {person}?"),
    "human:Offer": ("I can take care of {item}.", "What if we ask {price} for {room}?"),
    "human:Small Talk": ("Hi everyone.", "This is fun."),
    "human:Statement": ("I think {room} is worth at least {price} euros.",
                        "{person} would be a good tenant.", "We need to split {item} fairly."),
    "human:Opinion": ("I like that idea.", "That is too expensive.", "That seems fair."),
    "human:Comment": ("Okay.", "Hmm.", "Right."),
    "human:Follow Up": ("Why {price}?", "And what about {item}?"),
    "human:Positive Answer": ("Yes, I agree.", "Yes, fine by me."),
    "human:Negative Answer": ("No, I do not agree.", "No, that is too much."),
    "human:Other Answer": ("Maybe {price} euros.", "I am not sure yet."),
}

_NAMES = ("Alice", "Bruno", "Chiara", "Daniel", "Elena", "Farid", "Greta", "Hugo", "Ines",
          "Jonas", "Kai", "Lucia", "Marco", "Nadia", "Omar", "Paula", "Quentin", "Rosa",
          "Sven", "Tariq")

_SCENARIOS: dict[str, _Scenario] = {
    "mall": _Scenario(
        _NAMES, (2, 3), (20, 60),
        robot_acts={"Question": {"Factual Question": 0.45, "Opinion Question": 0.2,
                                 "Offer": 0.15, "Small Talk": 0.2},
                    "Acknowledgement": {"Opinion": 0.45, "Comment": 0.55},
                    "Answer": {"Positive Answer": 0.3, "Negative Answer": 0.15,
                               "Other Answer": 0.55}},
        templates=_MALL_TEMPLATES, fills=_MALL_FILLS, human_to_robot=0.75, least_active=0.3),
    "clinic": _Scenario(
        _NAMES, (2,), (16, 40),
        robot_acts={"Question": {"Factual Question": 0.35, "Opinion Question": 0.25,
                                 "Offer": 0.3, "Small Talk": 0.1},
                    "Acknowledgement": {"Opinion": 0.3, "Comment": 0.7},
                    "Answer": {"Positive Answer": 0.3, "Negative Answer": 0.15,
                               "Other Answer": 0.55}},
        templates=_CLINIC_TEMPLATES, fills=_CLINIC_FILLS, human_to_robot=0.85,
        least_active=0.2),
    "moderator": _Scenario(
        _NAMES, (2, 3), (30, 70),
        robot_acts={"Question": {"Factual Question": 0.25, "Opinion Question": 0.55,
                                 "Offer": 0.15, "Small Talk": 0.05},
                    "Acknowledgement": {"Opinion": 0.5, "Comment": 0.5},
                    "Answer": {"Positive Answer": 0.35, "Negative Answer": 0.25,
                               "Other Answer": 0.4}},
        templates=_MOD_TEMPLATES, fills=_MOD_FILLS, human_to_robot=0.3, least_active=0.75),
}

#: Human act distributions by context (what the last turn was), per scenario.
_HUMAN_ACTS: dict[str, dict[str, dict[str, float]]] = {
    "mall": {
        "start": {"Small Talk": 0.5, "Factual Question": 0.4, "Statement": 0.1},
        "asked": {"Positive Answer": 0.3, "Negative Answer": 0.15, "Other Answer": 0.4,
                  "Opinion": 0.15},
        "robot_statement": {"Comment": 0.3, "Opinion": 0.2, "Factual Question": 0.25,
                            "Follow Up": 0.1, "Small Talk": 0.15},
        "robot_answer": {"Comment": 0.35, "Follow Up": 0.25, "Factual Question": 0.25,
                         "Positive Answer": 0.15},
        "robot_other": {"Other Answer": 0.3, "Opinion": 0.3, "Statement": 0.2,
                        "Factual Question": 0.2},
        "human": {"Comment": 0.2, "Opinion": 0.2, "Factual Question": 0.3,
                  "Opinion Question": 0.1, "Small Talk": 0.1, "Statement": 0.1},
    },
    "clinic": {
        "start": {"Small Talk": 0.4, "Factual Question": 0.5, "Statement": 0.1},
        "asked": {"Positive Answer": 0.35, "Negative Answer": 0.2, "Other Answer": 0.45},
        "robot_statement": {"Comment": 0.3, "Factual Question": 0.5, "Follow Up": 0.2},
        "robot_answer": {"Comment": 0.3, "Follow Up": 0.3, "Factual Question": 0.4},
        "robot_other": {"Other Answer": 0.3, "Factual Question": 0.5, "Comment": 0.2},
        "human": {"Factual Question": 0.45, "Opinion Question": 0.1, "Comment": 0.15,
                  "Statement": 0.2, "Opinion": 0.1},
    },
    "moderator": {
        "start": {"Small Talk": 0.6, "Statement": 0.4},
        "asked": {"Opinion": 0.35, "Positive Answer": 0.2, "Negative Answer": 0.2,
                  "Other Answer": 0.25},
        "robot_statement": {"Opinion": 0.35, "Statement": 0.35, "Offer": 0.15,
                            "Comment": 0.15},
        "robot_answer": {"Comment": 0.4, "Statement": 0.3, "Opinion": 0.3},
        "robot_other": {"Statement": 0.4, "Opinion": 0.4, "Offer": 0.2},
        "human": {"Opinion": 0.25, "Statement": 0.25, "Offer": 0.15, "Opinion Question": 0.1,
                  "Positive Answer": 0.1, "Negative Answer": 0.1, "Comment": 0.05},
    },
}


#: Replies to offers and small talk (any scenario), instead of the generic "asked" table.
_REPLIES: dict[str, dict[str, float]] = {
    "Offer": {"Positive Answer": 0.6, "Negative Answer": 0.3, "Comment": 0.1},
    "Small Talk": {"Small Talk": 0.35, "Other Answer": 0.25, "Positive Answer": 0.15,
                   "Comment": 0.25},
}


def _scenario(name: str) -> Policy:
    if name not in POLICIES:
        raise ConfigError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}")
    return POLICIES[name]


# --------------------------------------------------------------------------------------
# Generation
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TruthRow:
    """Exact robot policy at one decision point, plus what was sampled there."""

    conversation_id: str
    after_turn: int
    p_speak: float
    p_behaviour: tuple[float, ...]   # over JOINT_CLASSES, in order; sums to 1
    speak: int                        # sampled: 1 = the robot spoke turn ``after_turn``
    behaviour: int                    # sampled joint class index, -1 if silent

    def to_json(self) -> dict[str, Any]:
        return {"conversation_id": self.conversation_id, "after_turn": self.after_turn,
                "p_speak": self.p_speak,
                "p_behaviour": dict(zip(JOINT_CLASSES, self.p_behaviour, strict=True)),
                "speak": self.speak, "behaviour": self.behaviour}


def _sample(rng: np.random.Generator, p: Sequence[float]) -> int:
    """Index drawn with probabilities proportional to ``p`` (one uniform draw)."""
    r = rng.random() * sum(p)
    acc = 0.0
    for i, w in enumerate(p):
        acc += w
        if r < acc:
            return i
    return max(i for i, w in enumerate(p) if w > 0)


def _choice(rng: np.random.Generator, weights: Mapping[str, float]) -> str:
    keys = list(weights)
    return keys[_sample(rng, list(weights.values()))]


def _pick(rng: np.random.Generator, seq: Sequence[str]) -> str:
    return seq[int(rng.integers(len(seq)))]


class _Fills(dict):  # type: ignore[type-arg]
    """Template slots drawn on first use (``{shop}``, and ``{shop2}`` for a second draw)."""

    def __init__(self, fills: Mapping[str, Sequence[str]], rng: np.random.Generator) -> None:
        super().__init__()
        self._fills, self._rng = fills, rng

    def __missing__(self, key: str) -> str:
        value = _pick(self._rng, self._fills[key.rstrip("2")])
        self[key] = value
        return value


def _text(scn: _Scenario, who: str, act: str, rng: np.random.Generator,
          name: str | None) -> str:
    tpl = _pick(rng, scn.templates[f"{who}:{act}"])
    text = tpl.format_map(_Fills(scn.fills, rng))
    if name is not None and who == "robot" and rng.random() < 0.5:
        text = f"{name}, {text[0].lower()}{text[1:]}"
    return text


def _duration(text: str, rng: np.random.Generator, robot: bool) -> float:
    words = len(text.split())
    rate = 2.3 if robot else float(np.clip(rng.normal(2.6, 0.35), 1.5, 4.0))
    noise = float(rng.lognormal(0.0, 0.05 if robot else 0.2))
    return max(0.3, words / rate * noise)


def _gap(rng: np.random.Generator, robot: bool) -> float:
    if robot:
        return float(rng.uniform(0.2, 1.2)) + (float(rng.exponential(1.0))
                                                if rng.random() < 0.1 else 0.0)
    if rng.random() < 0.12:
        return -float(rng.uniform(0.05, 0.6))        # overlap: starts before the last ended
    return float(rng.lognormal(np.log(0.4), 0.7))


@dataclass
class _Ctx:
    humans: list[str]                 # in planned slot order
    appeared: int = 0                 # humans[:appeared] have taken part
    last: Turn | None = None
    talk: np.ndarray | None = None    # seconds spoken per human

    def mark(self, name: str | None) -> None:
        if name is not None and name in self.humans[self.appeared:]:
            # slot order = first appearance, so only the next newcomer may appear
            assert name == self.humans[self.appeared], (name, self.humans, self.appeared)
            self.appeared += 1


def _robot_addressee(scn: _Scenario, ctx: _Ctx, rng: np.random.Generator) -> str:
    if ctx.appeared == 0:
        return ctx.humans[0]
    present = ctx.humans[:ctx.appeared]
    last = ctx.last
    if rng.random() < scn.least_active or last is None or last.speaker not in present:
        assert ctx.talk is not None
        talk = ctx.talk[:ctx.appeared]
        if ctx.appeared < len(ctx.humans) and rng.random() < 0.5:
            return ctx.humans[ctx.appeared]            # invite the newcomer
        return present[int(np.argmin(talk))]
    return last.speaker


def _human_move(scenario: str, scn: _Scenario, ctx: _Ctx, rng: np.random.Generator,
                must_join: bool) -> tuple[str, str | None, str]:
    last = ctx.last
    present = ctx.humans[:ctx.appeared]
    newcomer = ctx.humans[ctx.appeared] if ctx.appeared < len(ctx.humans) else None
    # who speaks
    if newcomer is not None and (not present or must_join or rng.random() < 0.3):
        speaker = newcomer
    elif last is not None and last.addressee in present and rng.random() < 0.85:
        speaker = last.addressee
    elif last is not None and last.speaker in present and len(present) > 1 \
            and rng.random() < 0.6:
        speaker = _pick(rng, [p for p in present if p != last.speaker])
    else:
        speaker = _pick(rng, present)
    # what
    acts = _HUMAN_ACTS[scenario]
    if last is None:
        ctx_key = "start"
    elif FINE_TO_LEAF[last.dialogue_act] == "Question" and last.addressee in (speaker, ALL):
        ctx_key = "asked"
    elif last.speaker == DEFAULT_ROBOT:
        leaf = FINE_TO_LEAF[last.dialogue_act]
        ctx_key = {"Statement": "robot_statement", "Answer": "robot_answer"}.get(
            leaf, "robot_other")
    else:
        ctx_key = "human"
    table = acts[ctx_key]
    if ctx_key == "asked" and last is not None and last.dialogue_act in _REPLIES:
        table = _REPLIES[last.dialogue_act]       # yes/no to an offer, chat back to small talk
    act = _choice(rng, table)
    # to whom
    others = [p for p in present if p != speaker]
    if rng.random() < 0.04:
        addressee: str | None = None
    elif ctx_key == "asked" and last is not None:
        addressee = last.speaker if rng.random() < 0.8 else ALL
    elif FINE_TO_LEAF[act] == "Question":
        r = rng.random()
        addressee = (DEFAULT_ROBOT if r < scn.human_to_robot or not others
                     else ALL if r < scn.human_to_robot + 0.15 else _pick(rng, others))
    else:
        r = rng.random()
        if last is not None and last.speaker != speaker and r < 0.55:
            addressee = last.speaker
        elif r < 0.75:
            addressee = ALL
        elif others and r < 0.9:
            addressee = _pick(rng, others)
        else:
            addressee = DEFAULT_ROBOT
    if addressee == speaker:
        addressee = DEFAULT_ROBOT
    return speaker, addressee, act


def _conversation(scenario: str, index: int, rng: np.random.Generator,
                  ) -> tuple[Conversation, list[TruthRow]]:
    scn = _SCENARIOS[scenario]
    policy = POLICIES[scenario]
    cid = f"{scenario}-{index:05d}"
    size = int(scn.group_sizes[int(rng.integers(len(scn.group_sizes)))])
    humans = [str(n) for n in rng.choice(scn.names, size=size, replace=False)]
    length = int(rng.integers(scn.length[0], scn.length[1] + 1))
    ctx = _Ctx(humans, talk=np.zeros(size))
    state = ConversationState(DEFAULT_ROBOT, humans)
    turns: list[Turn] = []
    truth: list[TruthRow] = []
    clock = 0.0
    t = 0
    while t < length or ctx.appeared < size:
        x = state.features()
        p_speak, p_class = policy.row(x)
        if rng.random() < p_speak:
            probs = p_class.tolist()
            b = _sample(rng, probs)
            leaf, addr_class = JOINT_CLASSES[b].split("|")
            acts = scn.robot_acts[leaf] if leaf in scn.robot_acts else {LEAF_ACT[leaf]: 1.0}
            act = _choice(rng, acts)
            addressee = ALL if addr_class == ALL else _robot_addressee(scn, ctx, rng)
            speaker = DEFAULT_ROBOT
            text = _text(scn, "robot", act, rng, None if addressee == ALL else addressee)
            truth.append(TruthRow(cid, t, p_speak, tuple(probs), 1, b))
        else:
            speaker, addressee, act = _human_move(scenario, scn, ctx, rng,
                                                  must_join=t >= length - 2)
            text = _text(scn, "human", act, rng, None)
            truth.append(TruthRow(cid, t, p_speak, tuple(p_class.tolist()), 0, -1))
        robot = speaker == DEFAULT_ROBOT
        ctx.mark(speaker)
        ctx.mark(addressee)
        # an overlap starts before the previous turn ends, never before it starts
        start = round(max(turns[-1].start, clock + _gap(rng, robot)), 3) if turns else 0.0
        end = round(start + _duration(text, rng, robot), 3)
        turn = Turn(t, speaker, addressee, act, start, end, text)
        if not robot:
            ctx.talk[humans.index(speaker)] += turn.duration  # type: ignore[index]
        state.update(turn)
        turns.append(turn)
        ctx.last = turn
        clock = max(clock, end)
        t += 1
    conv = Conversation(cid, turns, DEFAULT_ROBOT, timing="recorded")
    assert conv.humans == tuple(humans), (conv.humans, humans)
    return conv, truth


#: Fine act of the single-act leaves.
LEAF_ACT: dict[str, str] = {"Statement": "Statement", "Follow-up": "Follow Up"}
assert set(LEAF_ACT) | {"Question", "Acknowledgement", "Answer"} == set(LEAVES)


def simulate(scenario: str, n_conversations: int, seed: int = 0,
             progress: ProgressCallback | None = None) -> tuple[Dataset, list[TruthRow]]:
    """Generate ``n_conversations`` of ``scenario`` and the exact policy at every decision
    point. A fixed seed gives identical conversations and truth."""
    _scenario(scenario)
    if n_conversations < 1:
        raise ConfigError("--conversations must be at least 1")
    rng = np.random.default_rng(seed)
    convs: list[Conversation] = []
    truth: list[TruthRow] = []
    for i in range(n_conversations):
        conv, rows = _conversation(scenario, i, rng)
        convs.append(conv)
        truth.extend(rows)
        if progress is not None:
            progress("simulate", i + 1, n_conversations)
    notes = [f"simulated by hibridge: scenario={scenario}, conversations={n_conversations}, "
             f"seed={seed}; the robot policy depends only on the 158 features"]
    return Dataset(convs, name=f"sim-{scenario}", source="hibridge simulate", notes=notes), truth


# --------------------------------------------------------------------------------------
# Truth files and the Bayes-optimal Hit@k
# --------------------------------------------------------------------------------------


def write_truth(rows: Iterable[TruthRow], path: str | os.PathLike[str]) -> None:
    """Write truth rows as JSONL (one decision point per line), atomically."""
    with atomic_open(path, "w", newline="\n") as fh:
        for r in rows:
            fh.write(json.dumps(r.to_json(), ensure_ascii=False) + "\n")


def read_truth(path: str | os.PathLike[str]) -> list[TruthRow]:
    """Read a truth JSONL; ``p_behaviour`` may be a dict by class name or a list in
    JOINT_CLASSES order; ``speak``/``behaviour`` are optional (-1 when absent)."""
    file = str(path)
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        raise DataError(Problem(file, None, "truth file not found")) from None
    except UnicodeDecodeError as e:
        raise DataError(Problem(file, None, f"not UTF-8 text ({e.reason})")) from None
    rows: list[TruthRow] = []
    problems: list[Problem] = []
    for ln, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            d = json.loads(line)
            pb = d["p_behaviour"]
            if isinstance(pb, Mapping):
                missing = [c for c in JOINT_CLASSES if c not in pb]
                if missing or len(pb) != len(JOINT_CLASSES):
                    raise ValueError(f"p_behaviour must have the 10 classes {list(JOINT_CLASSES)}")
                probs = tuple(float(pb[c]) for c in JOINT_CLASSES)
            else:
                probs = tuple(float(v) for v in pb)
                if len(probs) != len(JOINT_CLASSES):
                    raise ValueError("p_behaviour must list 10 probabilities")
            p_speak = float(d["p_speak"])
            if not 0.0 <= p_speak <= 1.0 or min(probs) < 0 or abs(sum(probs) - 1.0) > 1e-6:
                raise ValueError("probabilities must lie in [0, 1] and p_behaviour sum to 1")
            rows.append(TruthRow(str(d["conversation_id"]), int(d["after_turn"]), p_speak,
                                 probs, int(d.get("speak", -1)), int(d.get("behaviour", -1))))
        except (ValueError, KeyError, TypeError) as e:
            msg = f"missing field {e}" if isinstance(e, KeyError) else str(e)
            problems.append(Problem(file, ln, f"bad truth row: {msg}"))
    if problems:
        raise DataError(problems)
    if not rows:
        raise DataError(Problem(file, None, "truth file is empty"))
    return rows


def bayes_optimal_hits(truth: str | os.PathLike[str] | Sequence[TruthRow],
                       dataset: Dataset | None = None,
                       ks: Sequence[int] = (1, 3, 5)) -> dict[str, float]:
    """Expected Hit@k of the Bayes-optimal predictor (rank classes by the true policy) over
    the decision points where the robot speaks: the mean of the sum of the k largest true
    probabilities. With ``dataset``, the speak/behaviour labels come from it (every decision
    point must have a truth row) and the empirical Hit@k of the true ranking against the
    sampled labels is added as ``empirical_hit@k``."""
    rows = read_truth(truth) if isinstance(truth, (str, os.PathLike)) else list(truth)
    if not rows:
        raise DataError("no truth rows")
    P = np.array([r.p_behaviour for r in rows], dtype=np.float64)
    if dataset is not None:
        index = {(r.conversation_id, r.after_turn): i for i, r in enumerate(rows)}
        dp = decision_points(dataset)
        try:
            pick = np.array([index[(str(c), int(a))]
                             for c, a in zip(dp.conversation_id, dp.after_turn, strict=True)],
                            dtype=np.int64)
        except KeyError as e:
            raise DataError(f"the truth has no row for decision point {e.args[0]}; "
                            "was it written for this dataset?") from None
        P, speak, behaviour = P[pick], dp.speak, dp.behaviour
    else:
        speak = np.array([r.speak for r in rows])
        behaviour = np.array([r.behaviour for r in rows])
        if np.any(speak < 0):
            raise DataError("the truth rows carry no sampled labels; pass the dataset too")
    mask = (speak == 1) & (behaviour >= 0) if dataset is not None else speak == 1
    if not mask.any():
        raise DataError("the robot never speaks in these decision points")
    Ps = P[mask]
    order = np.argsort(-Ps, axis=1, kind="stable")
    sorted_p = np.take_along_axis(Ps, order, axis=1)
    out: dict[str, float] = {}
    for k in ks:
        out[f"hit@{k}"] = float(sorted_p[:, :k].sum(axis=1).mean())
    if dataset is not None:
        labels = behaviour[mask]
        for k in ks:
            out[f"empirical_hit@{k}"] = float(
                (order[:, :k] == labels[:, None]).any(axis=1).mean())
    return out
