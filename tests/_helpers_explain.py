"""A tiny stand-in behaviour model and gate for the explanation tests (no training needed).

Each head's conditional probabilities are a softmax of a fixed linear function of a few
features, so the network is a smooth, known function that shallow trees can imitate.
"""

from __future__ import annotations

import numpy as np

from hibridge.features import FEATURE_INDEX, N_FEATURES
from hibridge.models.base import BehaviourModel, Prediction, entropy
from hibridge.taxonomy import Hierarchy, builtin_hierarchy

#: The slot names of the stand-in conversations (the robot and two people).
NAMES = {"ROBOT": "robot", "part_1": "left", "part_2": "right"}

#: The features the stand-in heads look at (one-hots and numerics).
USED = ("seq_chunk_speaker_5_part_1", "seq_chunk_addressee_5_ROBOT",
        "seq_chunk_utterance_type_5_Factual Question", "global_in_degree_0",
        "seq_chunk_duration_5")


class StubModel(BehaviourModel):
    """Deterministic stand-in with the BehaviourModel interface."""

    def __init__(self, structure: str | Hierarchy = "addressee-first", seed: int = 0,
                 sharpness: float = 4.0):
        self.hierarchy = (builtin_hierarchy(structure) if isinstance(structure, str)
                          else structure)
        self.name = f"stub-{self.hierarchy.name}"
        rng = np.random.default_rng(seed)
        cols = [FEATURE_INDEX[f] for f in USED]
        self.W: dict[str, np.ndarray] = {}
        for head in self.hierarchy.internal_nodes:
            k = len(self.hierarchy.nodes[head].children)
            w = np.zeros((N_FEATURES, k))
            w[cols] = rng.normal(scale=sharpness, size=(len(cols), k))
            self.W[head] = w

    def fit(self, X, y, *, X_val=None, y_val=None, progress=None):  # noqa: ANN001
        return self

    def head_proba(self, X: np.ndarray) -> dict[str, np.ndarray]:
        out = {}
        for head, w in self.W.items():
            z = np.asarray(X, dtype=np.float64) @ w
            z -= z.max(axis=1, keepdims=True)
            e = np.exp(z)
            out[head] = e / e.sum(axis=1, keepdims=True)
        return out

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        heads = self.head_proba(X)
        h = self.hierarchy
        p = np.ones((len(X), len(h.classes)))
        for ci, c in enumerate(h.classes):
            for head, child in h.decisions(c):
                p[:, ci] *= heads[head][:, child]
        return p

    def predict(self, X: np.ndarray) -> Prediction:
        pred = super().predict(X)
        pred.mutual_information = 0.05 * entropy(pred.proba)
        return pred

    def save(self, directory) -> None:  # noqa: ANN001
        raise RuntimeError("the test stand-in is never saved")

    @classmethod
    def load(cls, directory):  # noqa: ANN001, ANN206
        raise RuntimeError("the test stand-in is never loaded")


class StubGate:
    """p(speak) = sigmoid of the robot-addressed flag and the last speaker."""

    threshold = 0.5

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        z = (3.0 * X[:, FEATURE_INDEX["seq_chunk_addressee_5_ROBOT"]]
             - 2.0 * X[:, FEATURE_INDEX["seq_chunk_speaker_5_ROBOT"]] - 0.5)
        return 1.0 / (1.0 + np.exp(-z))


def synthetic_X(n: int = 600, seed: int = 0) -> np.ndarray:
    """Standardised-looking features: one-hots 0/1, numerics ~ N(0, 1)."""
    from hibridge.features import NUMERIC_INDEX

    rng = np.random.default_rng(seed)
    X = (rng.random((n, N_FEATURES)) < 0.3).astype(np.float32)
    X[:, NUMERIC_INDEX] = rng.normal(size=(n, len(NUMERIC_INDEX))).astype(np.float32)
    return X


class IdentityStandardizer:
    """The stand-in's features are already model units: standardisation does nothing."""

    def transform(self, X: np.ndarray) -> np.ndarray:
        return np.asarray(X, dtype=np.float32)


class _StubEstimator:
    """The estimator face (raw rows in, ``predict_uncertainty``) of a stand-in model."""

    def __init__(self, model: StubModel):
        self.engine = model
        self.hierarchy = model.hierarchy
        self.classes = model.classes
        self.classes_ = np.asarray(model.classes, dtype=object)

    def predict_uncertainty(self, X: np.ndarray) -> Prediction:
        return self.engine.predict(X)

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        return self.engine.predict(X).proba


class _StubGateEstimator:
    """The estimator face of a stand-in gate: ``p_speak`` and ``threshold``."""

    def __init__(self, gate: StubGate):
        self.engine = gate
        self.threshold = gate.threshold

    def p_speak(self, X: np.ndarray) -> np.ndarray:
        return self.engine.predict_proba(X)


class StubBundle:
    """A bundle-shaped holder of a stand-in model and gate (what hibridge.explain._access
    reads: estimators on raw rows)."""

    def __init__(self, model: StubModel, gate: StubGate | None = None):
        self.model = _StubEstimator(model)
        self.gate = None if gate is None else _StubGateEstimator(gate)
        self.directory = None

    @property
    def hierarchy(self):  # noqa: ANN201
        return self.model.hierarchy

    @property
    def classes(self) -> tuple[str, ...]:
        return tuple(self.model.classes)


def check_faithful(bundle, dataset, surrogates, points, names=None) -> dict[str, int]:  # noqa: ANN001
    """Explain every (conversation_id, after_turn) of ``points`` and check it against the model
    and the data; returns counts and raises AssertionError on the first unfaithful one.

    Checked: the stated decision is the network's argmax joint class and the gate's decision;
    an INDIVIDUAL explanation names the person a live ``Session`` replaying the same turns
    addresses, in its Who paragraph; every stated fact's conditions hold on the point's raw
    features; no shown path ends in another class than the network's choice at its head; the
    contrast with the runner-up is consistent over the whole hierarchy
    (:func:`check_contrast`)."""
    from hibridge.explain import TemplateNarrator, contrast, explain_point
    from hibridge.features import ConversationState
    from hibridge.runtime.session import Session
    from hibridge.taxonomy import INDIVIDUAL

    person, paper = TemplateNarrator(), TemplateNarrator(style="paper")
    by_id = {c.conversation_id: c for c in dataset}
    counts = {"decisions": 0, "individual": 0, "named": 0, "facts": 0, "disagreeing_heads": 0}
    for cid, t in points:
        conv = by_id[cid]
        state = ConversationState(conv.robot, conv.humans)
        for turn in conv.turns[:t]:
            state.update(turn)
        x = state.features()
        out = bundle.predict(x[None, :])
        best = bundle.model.classes[int(np.argmax(out.behaviour.proba[0]))]
        e = explain_point(bundle, dataset, cid, t, surrogates=surrogates, names=names)
        c = contrast(e, surrogates)
        kind = check_contrast(c, e, surrogates)
        counts[kind] = counts.get(kind, 0) + 1
        session = Session(bundle, conv.humans, robot=conv.robot, explain=False)
        for turn in conv.turns[:t]:
            session.observe(turn)
        live = session.decide()
        for narrator in (person, paper):
            n = narrator.narrate(e, c)
            where = f"{cid} after turn {t} ({narrator.style}): {n.text}"
            assert n.stated["behaviour"] == best == live.behaviour, where
            assert n.stated["speak"] == bool(out.speak[0]) == live.speak, where
            for f in n.facts:
                said = f.text in n.text or (f.text[:1].upper() + f.text[1:]) in n.text
                assert said, (f.text, where)
                for cond in f.conditions:
                    assert cond.holds(x), (f.text, cond, where)
            if best.endswith("|" + INDIVIDUAL):
                who = e.participant_names[e.addressee_slot]
                live_name = e.participant_names[f"part_{conv.humans.index(live.addressee) + 1}"]
                assert n.stated["addressee"] == who == live_name, where
                first = n.text.split("What?")[0] if narrator is person else \
                    n.text.split("\n\n")[0]
                assert who in first, where
        for p in e.paths:
            assert p.leaf < 0 or p.leaf_class == p.predicted, p
            counts["disagreeing_heads"] += int(not p.agrees)
        counts["decisions"] += 1
        counts["facts"] += len(person.narrate(e, c).facts)
        if best.endswith("|" + INDIVIDUAL):
            counts["individual"] += 1
            counts["named"] += 1
    return counts


def just_past(threshold: float, left: bool) -> float:
    """The float32 value nearest ``threshold`` on the ``left`` (<=) or right (>) side of it:
    a stated condition applied with the smallest change (the trees compare float32 values)."""
    t = np.float32(threshold)
    if left:
        return float(t if float(t) <= threshold else np.nextafter(t, np.float32(-np.inf)))
    return float(t if float(t) > threshold else np.nextafter(t, np.float32(np.inf)))


def apply_contrast(c, surrogates, x: np.ndarray) -> np.ndarray:  # noqa: ANN001
    """The point's row of tree inputs with each of the contrast's conditions applied (the
    value moved just past the threshold in the needed direction)."""
    tree = surrogates.tree(surrogates.heads[0])
    xi = np.array(tree.inputs(np.asarray(x, dtype=np.float64)), dtype=np.float64)
    for s in c.splits:
        xi[tree.feature_names.index(s.step.feature)] = just_past(s.step.threshold,
                                                                 s.needed == "left")
    return xi


def check_contrast(c, e, surrogates) -> str:  # noqa: ANN001
    """Check one contrast against the trees and return its kind (``contrast_changes``,
    ``contrast_already``, ``contrast_unreachable``): applying the stated conditions to the
    point's tree inputs and following all head trees from the root reaches exactly the
    alternative, with at most one condition per feature, each one the point fails now and
    each at a node of a head on the alternative's path; a contrast without a way there states
    no conditions and says so (its own text, the person text's runner-up paragraph)."""
    from hibridge.explain import TemplateNarrator

    h = surrogates.hierarchy
    x = np.asarray(e.extras["x"], dtype=np.float64)
    where = f"{e.conversation_id} after turn {e.after_turn}: {c.render_text()}"
    path_heads = [head for head, _ in h.decisions(c.alternative)]
    if c.target_leaf is None:
        assert not c.splits and not c.target_leaves, where
        text = TemplateNarrator().narrate(e, c).text
        runner = text[text.index("Why not the runner-up?"):] if "Why not the runner-up?" in \
            text else ""
        assert "would have chosen" not in runner, where
        if c.alternative == e.decision.top[1][0]:
            assert "No change of the situation" in runner, where
        said = c.narrate(e.participant_names)
        assert "would have chosen" not in said and "No change of the situation" in said, where
        return "contrast_unreachable"
    assert [hd for hd, _ in c.target_leaves] == path_heads, where
    features = [s.step.feature for s in c.splits]
    assert len(features) == len(set(features)), where
    for s in c.splits:
        assert s.head in path_heads, where
        assert s.step.went_left != (s.needed == "left"), where  # the point fails it now
    xi = apply_contrast(c, surrogates, x)
    reached = h.classes[int(surrogates.follow(xi[None, :])[0])]
    assert reached == c.alternative, (reached, where)
    for head, leaf in c.target_leaves:
        assert surrogates.tree(head).node_path(xi)[-1] == leaf, where
    return "contrast_changes" if c.splits else "contrast_already"


def sample_points(dataset, n: int, seed: int = 0) -> list[tuple[str, int]]:  # noqa: ANN001
    """``n`` seeded decision points (conversation_id, after_turn) where the robot speaks next
    (the decisions a behaviour explanation is about), or any point if there are too few."""
    rng = np.random.default_rng(seed)
    speak = [(c.conversation_id, i) for c in dataset for i, t in enumerate(c.turns)
             if t.speaker == c.robot]
    pool = speak if len(speak) >= n else [(c.conversation_id, i) for c in dataset
                                          for i in range(len(c.turns) + 1)]
    pick = rng.choice(len(pool), size=min(n, len(pool)), replace=False)
    return [pool[int(i)] for i in sorted(pick)]


def resign(doc: dict) -> dict:
    """An edited manifest with its own checksum made anew (a crafted file, not a damaged
    one): what the other checks of ``load_surrogates`` are for."""
    from hibridge.explain.surrogates import MANIFEST_SHA
    from hibridge.models.persistence import sha256_json

    body = {k: v for k, v in doc.items() if k != MANIFEST_SHA}
    return {**body, MANIFEST_SHA: sha256_json(body)}
