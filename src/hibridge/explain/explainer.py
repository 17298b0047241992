"""Build an :class:`~hibridge.explain.explanation.Explanation` for one decision point.

Follows the paper's Algorithm 1: speak probability from the gate, the behaviour model's joint
distribution, its argmax path through the hierarchy, and the surrogate paths of the heads along
that path (root first), combined into one explanation.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from hibridge.errors import BundleError, ConfigError, DataError
from hibridge.explain import _access
from hibridge.explain.explanation import Decision, Explanation
from hibridge.explain.paths import GATE, DecisionPath, extract_path
from hibridge.explain.surrogates import SurrogateSet, check_fresh, load_surrogates
from hibridge.features import FEATURE_INDEX, N_FEATURES, SPEAKER_VALUES, WINDOW, ConversationState
from hibridge.taxonomy import INDIVIDUAL, Hierarchy


def participant_names(conversation: Any, names: Sequence[str] | None = None) -> dict[str, str]:
    """Feature slot -> the name the user knows. Without ``names`` the data's own names are used
    (``Pat``, ``Com``); with ``names`` (e.g. ``["left", "right"]``) humans in slot order (first
    appearance) take them. The robot is always ``robot``."""
    humans = tuple(conversation.humans)
    out = {SPEAKER_VALUES[0]: "robot"}
    if names is not None:
        names = [n.strip() for n in names]
        if any(not n for n in names):
            raise ConfigError("--names must be a comma-separated list of non-empty names, "
                              "e.g. left,right")
        if len(set(names)) != len(names):
            raise ConfigError(f"--names repeats a name: {','.join(names)}")
        if len(names) != len(humans):  # a name too many would invent a person
            raise ConfigError(
                f"conversation {conversation.conversation_id!r} has {len(humans)} people "
                f"({', '.join(humans)}, in order of first appearance) but --names gives "
                f"{len(names)}; give one name per person")
        if len(names) > len(SPEAKER_VALUES) - 1:
            raise ConfigError(f"--names gives {len(names)} names; a conversation has at most "
                              f"{len(SPEAKER_VALUES) - 1} people")
        for k, n in enumerate(names, start=1):
            out[SPEAKER_VALUES[k]] = n
    else:
        for k, n in enumerate(humans, start=1):
            out[SPEAKER_VALUES[k]] = n
    return out


def explain_features(x_raw: np.ndarray, bundle: Any, surrogates: SurrogateSet, *,
                     k: int = 3, speaker_list: Sequence[str] = (),
                     names: Mapping[str, str] | None = None, conversation_id: str | None = None,
                     after_turn: int | None = None, addressee_slot: str | None = None,
                     addressee_rule: str | None = None) -> Explanation:
    """Explanation of one RAW feature vector ``x_raw`` (158,) for ``bundle``.

    ``addressee_slot``/``addressee_rule``: the person an INDIVIDUAL decision addresses, as the
    runtime resolves it (:func:`hibridge.runtime.addressee.resolve_individual`)."""
    x = np.asarray(x_raw, dtype=np.float64).reshape(-1)
    if x.shape[0] != N_FEATURES:
        raise DataError(f"expected {N_FEATURES} features, got {x.shape[0]}")
    X = x[None, :]
    h: Hierarchy = _access.hierarchy(bundle)
    if surrogates.hierarchy != h:
        raise BundleError(f"the surrogates were fitted for hierarchy {surrogates.hierarchy.name!r}"
                          f" but the model uses {h.name!r}; run hibridge surrogates again")
    pred = _access.behaviour_prediction(bundle, X)
    proba = np.asarray(pred.proba, dtype=np.float64)[0]
    order = np.argsort(-proba, kind="stable")
    top = tuple((h.classes[int(j)], float(proba[int(j)])) for j in order[:max(1, k)])
    chosen = h.classes[int(order[0])]
    if _access.has_gate(bundle):
        p_speak = float(_access.gate_probabilities(bundle, X)[0])
        thr = _access.gate_threshold(bundle)
    else:
        p_speak, thr = float("nan"), 0.5
    decision = Decision(p_speak=p_speak, speak=bool(p_speak >= thr), behaviour=chosen, top=top,
                        entropy=float(pred.entropy[0]),
                        mutual_information=float(pred.mutual_information[0]), threshold=thr)
    paths: list[DecisionPath] = []
    head_p: dict[str, dict[str, float]] = {}
    heads = _access.heads_from_joint(bundle, proba[None, :])
    for head, child in h.decisions(chosen):
        label = h.nodes[h.nodes[head].children[child]].label
        paths.append(extract_path(surrogates.tree(head), x, head=head, choice=label))
    for head in heads:
        if head in h.nodes:
            kids = h.nodes[head].children
            head_p[head] = {h.nodes[c].label: float(np.asarray(heads[head])[0, i])
                            for i, c in enumerate(kids)}
    gate_path = None
    if _access.has_gate(bundle) and GATE in surrogates.trees:
        gate_path = extract_path(surrogates.trees[GATE], x, head=GATE,
                                 choice="SPEAK" if decision.speak else "SILENT")
    expl = Explanation(decision=decision, structure=h.name, paths=tuple(paths),
                       speaker_list=tuple(speaker_list),
                       participant_names=dict(names or {SPEAKER_VALUES[0]: "robot"}),
                       gate_path=gate_path, conversation_id=conversation_id,
                       after_turn=after_turn,
                       extras={"head_proba": head_p,
                               "proba": {c: float(p) for c, p in zip(h.classes, proba,
                                                                      strict=True)},
                               "present": [float(x[FEATURE_INDEX[f"seq_chunk_present_{j}"]])
                                           for j in range(WINDOW)],
                               "x": [float(v) for v in x]})
    return _with_addressee(expl, addressee_slot, addressee_rule)


def _with_addressee(expl: Explanation, slot: str | None, rule: str | None) -> Explanation:
    """``expl`` naming the person resolved for it: as the addressee when its decision
    addresses one person, and for a runner-up that does (``individual_slot``)."""
    individual = expl.decision.behaviour.partition("|")[2] == INDIVIDUAL
    return dataclasses.replace(expl, extras={**expl.extras, "individual_slot": slot},
                               addressee_slot=slot if individual else None,
                               addressee_rule=rule if individual else None)


def resolve_point(conv: Any, after_turn: int, leaf: str | None = None
                  ) -> tuple[str, str, str]:
    """(name, feature slot, rule) of the person an INDIVIDUAL decision after ``after_turn``
    turns of ``conv`` addresses when the robot performs ``leaf``, by the live session's
    rule."""
    from hibridge.runtime.addressee import activity, resolve_individual

    turns = conv.turns[:after_turn]
    seconds, last = activity(turns, conv.robot)
    name, rule = resolve_individual(turns[-WINDOW:], conv.humans, conv.robot, seconds, last,
                                    leaf)
    return name, SPEAKER_VALUES[conv.slot_of(name)], rule


def explain_point(bundle: Any, dataset: Any, conversation_id: str, after_turn: int, *,
                  surrogates: SurrogateSet | None = None, names: Sequence[str] | None = None,
                  k: int = 3) -> Explanation:
    """Explain the decision of ``bundle`` after ``after_turn`` turns of a conversation.

    ``after_turn`` = t means the state after the first t turns (0 = before anyone spoke, T =
    after the last turn), the same numbering as the decision points."""
    conv = None
    for c in dataset:
        if c.conversation_id == conversation_id:
            conv = c
            break
    if conv is None:
        ids = [c.conversation_id for c in dataset]
        shown = ", ".join(ids[:10]) + (" ..." if len(ids) > 10 else "")
        raise DataError(f"unknown conversation {conversation_id!r}; the data has {len(ids)} "
                        f"conversations: {shown}")
    n = len(conv.turns)
    if not isinstance(after_turn, int) or not 0 <= after_turn <= n:
        raise DataError(f"--after-turn {after_turn} is out of range: conversation "
                        f"{conversation_id!r} has {n} turns, so it must be between 0 and {n}")
    if surrogates is None:
        directory = getattr(bundle, "directory", None)
        if directory is None:
            raise BundleError("the bundle has no directory to read surrogates from; run "
                              "hibridge surrogates first")
        surrogates = load_surrogates(directory, _access.hierarchy(bundle))
        if not check_fresh(surrogates, directory):
            raise BundleError(f"{directory}: the surrogate trees are older than the model "
                              f"(the bundle changed since); run `hibridge surrogates "
                              f"{directory} DATA` again")
    state = ConversationState(conv.robot, conv.humans)
    for t in conv.turns[:after_turn]:
        state.update(t)
    pnames = participant_names(conv, names)
    recent = conv.turns[max(0, after_turn - WINDOW):after_turn]
    speakers = [pnames.get(SPEAKER_VALUES[conv.slot_of(t.speaker)], t.speaker) for t in recent]
    expl = explain_features(state.features(), bundle, surrogates, k=k, speaker_list=speakers,
                            names=pnames, conversation_id=conversation_id,
                            after_turn=after_turn)
    if not conv.humans:
        return expl
    # resolved once, when the decision is known: the person depends on what the robot says
    # (an Answer goes to the asker), as the live session resolves it
    leaf, _, addressed = expl.decision.behaviour.partition("|")
    _, slot, rule = resolve_point(conv, after_turn, leaf if addressed == INDIVIDUAL else None)
    return _with_addressee(expl, slot, rule)
