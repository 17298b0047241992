"""A live conversation: incremental state -> the bundle's gate and behaviour model -> Decision.

``Session`` keeps a ``ConversationState`` (constant work per turn), so a decision costs one
standardisation of one row plus one gate and one behaviour-model pass, whatever the length of
the conversation. It uses exactly the encoder, standardiser and models of training
(``Bundle.predict``), so a live decision equals the offline one for the same turns.

Addressee resolution for an INDIVIDUAL decision (the model decides *whether* to address one
person; the session says *whom*):

0. for an Answer, the person whose question it answers (the asker of the pending question,
   the one the generator answers);
1. the most recent human in the last 6 turns who addressed the robot (someone who talks to the
   robot gets the reply) — for the other responsive acts (Acknowledgement, Follow-up) this is
   the person being answered;
2. otherwise the least-active human: fewest seconds spoken so far; ties go to the one who
   spoke least recently (never-spoken first), then slot order — which balances participation,
   as a moderator would.

An LLM generator may still re-resolve the individual from the list of speakers (paper Step 7).

Give the ``participants`` up front when they are known (the people in front of the robot): a
turn addressed to ALL adds its duration to the edges towards everyone in the conversation, so
a person who has not spoken yet must already be known for the live features to equal the
offline ones (which see the whole conversation). Their order does not matter: slots are
numbered by first appearance as offline (``ConversationState``), so ``humans``, the slot
names of explanations (``participant_names``) and the least-active tie-break follow whoever
actually spoke first.
"""

from __future__ import annotations

import contextlib
import dataclasses
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hibridge._text import canonical_name, homoglyph_note
from hibridge.data.schema import (
    DEFAULT_ROBOT,
    MAX_HUMANS,
    Turn,
    all_lookalike_message,
    estimated_duration,
    is_lookalike,
)
from hibridge.errors import BundleError, DataError
from hibridge.evaluation.metrics import joint_head_proba
from hibridge.features import N_FEATURES, SPEAKER_VALUES, WINDOW, ConversationState
from hibridge.taxonomy import ALL, FINE_ACTS, FINE_TO_LEAF, INDIVIDUAL, top_k

#: Times (seconds) must lie in [0, MAX_TIME] (covers epoch timestamps), on every way in.
MAX_TIME = 1e10

#: Serialises model calls across sessions sharing one bundle (torch / Pyro RNG state).
_PREDICT_LOCK = threading.RLock()
TOP_K = 3
#: Rows of every model pass: a single decision is padded to this many, so that the BLAS
#: kernels (which pick their blocking by the row count) compute a row the same way whether it
#: is alone or one of many sessions' rows predicted together (bitwise equal decisions).
MIN_BATCH_ROWS = 16
#: Most rows in one pass (a Bayesian model's "auto" sampler would switch from the per-row
#: local reparameterisation to shared weight draws for big batches).
MAX_BATCH_ROWS = 64
#: Largest difference between a row's batched and lone prediction that still counts as the
#: same (float rounding of a Bayesian model's sampled products; the deterministic nets: 0).
PROBE_TOLERANCE = 1e-7


@dataclass(frozen=True)
class Predicted:
    """A one-row ``BundlePrediction`` for one session's decision point, and the model time
    it took (a batch's time is shared by all its rows)."""

    prediction: Any
    model_ms: float


class Predictor:
    """Gate + behaviour predictions of one bundle for many rows at once (one per session):
    what lets the service run one batched model pass for all the turns that arrived together.

    A row's prediction is the same whatever else is in the batch: every pass has at least
    ``MIN_BATCH_ROWS`` rows (a lone row is repeated), and a model whose prediction of a row
    still depends on the batch (a Bayesian model drawing per-row noise, the local
    reparameterisation) is found by a probe when the predictor is made and is then called
    one row at a time, exactly as ``Bundle.predict`` of that row alone. The estimators'
    per-call thread bound (``threadpoolctl``, which rescans the loaded libraries on every
    call: ~3 ms) is replaced by one cheap ``torch.set_num_threads`` around the pass; the
    results are identical."""

    def __init__(self, bundle: Any):
        self.bundle, self.gate, self.model = bundle, bundle.gate, bundle.model
        self._gate, gate_threads = _unbounded(bundle.gate)
        self._model, model_threads = _unbounded(bundle.model)
        self._threads = min((t for t in (gate_threads, model_threads) if t), default=None)
        with _PREDICT_LOCK, _torch_threads(self._threads):
            #: per part: whether it is called with many (padded) rows at once
            self.batched = {part: self._probe(part) for part in ("gate", "model")}

    def _pass(self, part: str, X: np.ndarray, pad: bool) -> Any:
        n = len(X)
        if pad and n < MIN_BATCH_ROWS:
            X = np.concatenate([X, np.repeat(X[-1:], MIN_BATCH_ROWS - n, axis=0)])
        if part == "gate":
            return np.asarray(self._gate.p_speak(X), dtype=np.float64)[:n]
        return _rows(self._model.predict_uncertainty(X), slice(0, n))

    def _probe(self, part: str) -> bool:
        """Whether ``part`` predicts a row in a batch as it predicts it alone (one padded
        pass), at the largest and an odd pass size: bitwise for the deterministic nets, to
        float rounding (``PROBE_TOLERANCE``) for the Bayesian ones, whose local sampler draws
        each row's noise from that row's own generator. Then the service may batch it; a model
        whose rows depend on each other is called one row at a time. Probed on fixed made-up
        rows."""
        n_features = int(getattr(self._model, "n_features_in_", 0) or N_FEATURES)
        rows = np.random.default_rng(0).normal(size=(MAX_BATCH_ROWS, n_features))
        try:
            alone = [self._pass(part, rows[i:i + 1], True) for i in range(4)]
            outs = [self._chunks(part, r) for r in (rows, rows[:MIN_BATCH_ROWS + 7])]
        except Exception:  # noqa: BLE001 - a model that needs more than rows: one at a time
            return False
        return all(_same_row(part, out[i], a) for out in outs for i, a in enumerate(alone))

    def _chunks(self, part: str, X: np.ndarray) -> list[Any]:
        """One result per row of X, from padded passes of at most ``MAX_BATCH_ROWS`` rows."""
        res: list[Any] = []
        for start in range(0, len(X), MAX_BATCH_ROWS):
            part_rows = X[start:start + MAX_BATCH_ROWS]
            out = self._pass(part, part_rows, True)
            res += [out[i:i + 1] if part == "gate" else _rows(out, slice(i, i + 1))
                    for i in range(len(part_rows))]
        return res

    def _run(self, part: str, X: np.ndarray) -> list[Any]:
        if not self.batched[part]:  # exactly as a lone Bundle.predict of the row
            return [self._pass(part, X[i:i + 1], False) for i in range(len(X))]
        return self._chunks(part, X)

    def predict(self, X_raw: np.ndarray) -> list[Predicted]:
        """One ``Predicted`` per row of ``X_raw`` (n, 158), in order."""
        from hibridge.models.bundle import BundlePrediction

        X = np.asarray(X_raw, dtype=np.float64)
        if X.ndim != 2 or len(X) == 0:
            raise DataError(f"expected (n, features) rows to predict, got shape {X.shape}")
        t0 = time.perf_counter()
        with _PREDICT_LOCK, _torch_threads(self._threads):
            gate = self._run("gate", X)
            model = self._run("model", X)
        ms = (time.perf_counter() - t0) * 1000.0
        thr = float(self.bundle.threshold)
        return [Predicted(BundlePrediction(p, (p >= thr).astype(np.int64), m), ms)
                for p, m in zip(gate, model, strict=True)]


def predictor_for(bundle: Any) -> Predictor:
    """The bundle's shared :class:`Predictor` (kept on the bundle object; a new one when its
    gate or model was replaced since)."""
    with _PREDICT_LOCK:
        p = getattr(bundle, _PREDICTOR_ATTR, None)
        if isinstance(p, Predictor) and p.bundle is bundle and p.gate is bundle.gate and \
                p.model is bundle.model:
            return p
        p = Predictor(bundle)
        try:
            setattr(bundle, _PREDICTOR_ATTR, p)
        except (AttributeError, TypeError):  # a bundle-like object without a __dict__
            pass
        return p


_PREDICTOR_ATTR = "_hibridge_predictor"


def _unbounded(estimator: Any) -> tuple[Any, int | None]:
    """A shallow copy of ``estimator`` that skips its per-call thread bound, and the bound."""
    import copy

    threads = getattr(estimator, "n_threads_", None)
    if not hasattr(estimator, "n_threads"):
        return estimator, threads
    try:
        fast = copy.copy(estimator)
        fast.n_threads = None
    except Exception:  # noqa: BLE001 - an estimator we cannot copy keeps its own bound
        return estimator, None
    return fast, threads


@contextlib.contextmanager
def _torch_threads(n: int | None) -> Iterator[None]:
    if n is None:
        yield
        return
    import torch

    before = torch.get_num_threads()
    if before != n:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if before != n:
            torch.set_num_threads(before)


def _rows(pred: Any, rows: slice) -> Any:
    """The rows ``rows`` of a behaviour ``Prediction``."""
    return dataclasses.replace(
        pred, proba=pred.proba[rows], entropy=pred.entropy[rows],
        mutual_information=pred.mutual_information[rows],
        head_proba={k: v[rows] for k, v in pred.head_proba.items()},
        head_entropy={k: v[rows] for k, v in pred.head_entropy.items()},
        head_mutual_information={k: v[rows] for k, v in pred.head_mutual_information.items()})


def _same(a: Any, b: Any) -> bool:
    def eq(x: Any, y: Any) -> bool:
        x, y = np.asarray(x), np.asarray(y)
        return x.shape == y.shape and bool(np.all(np.abs(x - y) <= PROBE_TOLERANCE))

    return eq(a.proba, b.proba) and eq(a.entropy, b.entropy) and \
        eq(a.mutual_information, b.mutual_information) and \
        all(set(getattr(a, f)) == set(getattr(b, f)) and
            all(eq(getattr(a, f)[k], getattr(b, f)[k]) for k in getattr(a, f))
            for f in ("head_proba", "head_entropy", "head_mutual_information"))


def _same_row(part: str, a: Any, b: Any) -> bool:
    if part == "gate":
        return a.shape == b.shape and bool(np.all(np.abs(a - b) <= PROBE_TOLERANCE))
    return _same(a, b)


@dataclass(frozen=True)
class Decision:
    """What the robot decided after ``after_turn`` turns.

    ``top`` and ``ranking`` are (class, probability) sorted by probability (highest first);
    ``heads`` maps each head id of the hierarchy to {child label: conditional probability};
    ``behaviour`` = the argmax joint class, split into ``leaf`` and ``addressee_class``;
    ``addressee`` is ALL or the resolved person's name (``addressee_reason`` says which rule);
    ``latency_ms`` times features + standardisation + gate + behaviour model (for a batched
    prediction, the whole batch's model pass);
    ``explanation`` is the surrogate explanation (dict with ``text``) when the bundle has
    surrogates, else None."""

    after_turn: int
    p_speak: float
    speak: bool
    threshold: float
    top: tuple[tuple[str, float], ...]
    ranking: tuple[tuple[str, float], ...]
    entropy: float
    mutual_information: float
    heads: dict[str, dict[str, float]]
    head_entropy: dict[str, float]
    head_mutual_information: dict[str, float]
    behaviour: str
    leaf: str
    addressee_class: str
    addressee: str
    addressee_reason: str
    latency_ms: float
    explanation: dict[str, Any] | None = None
    explanation_ms: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe (plain floats, lists, dicts)."""
        return {
            "after_turn": self.after_turn, "p_speak": self.p_speak, "speak": self.speak,
            "threshold": self.threshold,
            "top": [{"class": c, "probability": p} for c, p in self.top],
            "ranking": [{"class": c, "probability": p} for c, p in self.ranking],
            "entropy": self.entropy, "mutual_information": self.mutual_information,
            "heads": self.heads, "head_entropy": self.head_entropy,
            "head_mutual_information": self.head_mutual_information,
            "behaviour": self.behaviour, "leaf": self.leaf,
            "addressee_class": self.addressee_class, "addressee": self.addressee,
            "addressee_reason": self.addressee_reason, "latency_ms": self.latency_ms,
            "explanation": self.explanation, "explanation_ms": self.explanation_ms,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Decision:
        """The inverse of :meth:`to_dict` (a stored decision, e.g. after a restart)."""
        def pairs(rows: Any) -> tuple[tuple[str, float], ...]:
            return tuple((str(r["class"]), float(r["probability"])) for r in rows)

        return cls(**{**d, "top": pairs(d["top"]), "ranking": pairs(d["ranking"])})


@dataclass
class _Activity:
    seconds: float = 0.0
    last_turn: int = -1


@dataclass(frozen=True)
class Explainers:
    """A bundle's explanations as a session loaded them: the surrogate trees and the two
    narrators (paper and person style), or ``reason`` why there are none. Sessions rebuilt
    from one (an undo, a refused step) share it instead of reading and checking the trees
    from disk again."""

    surrogates: Any = None
    narrator: Any = None
    person_narrator: Any = None
    reason: str | None = None  #: for anyone (a service's clients): no path of the disk
    detail: str | None = None  #: for the operator (the bundle's path), when it says more


@dataclass
class Session:
    """One live conversation with one bundle (see the module docstring).

    ``participants``: human names known in advance, in any order (others join as they speak,
    up to 3; slots go by first appearance). ``clock``: seconds (monotonic) for latencies and
    default timestamps.
    ``explain``: ``"auto"`` (explain when the bundle has fresh surrogates), True (require them)
    or False. ``started_at``: the clock reading at which the conversation started (default:
    now), so that a session rebuilt after a restart keeps its conversation clock.
    ``explainers``: the ``explainers`` of another session of this bundle with the same
    ``explain``, shared as they are (None: loaded from the bundle; then set)."""

    bundle: Any
    participants: Sequence[str] | None = None
    robot: str = DEFAULT_ROBOT
    clock: Callable[[], float] = time.perf_counter
    explain: bool | str = "auto"
    started_at: float | None = None
    #: refuse look-alikes of the robot's name and of ALL among the participants and in the
    #: turns observed; False only to rebuild a session stored before that check (its names
    #: as they were; new speakers still pass ``admit``)
    check_names: bool = True
    explainers: Explainers | None = field(default=None, repr=False, compare=False)
    state: ConversationState = field(init=False)
    transcript: list[Turn] = field(init=False, default_factory=list)
    last_decision: Decision | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        for attr in ("gate", "model", "predict"):
            if not hasattr(self.bundle, attr):
                raise BundleError(f"{self.bundle!r} is not a hibridge bundle (no .{attr}); "
                                  f"load one with hibridge.models.bundle.load_bundle")
        self.robot = canonical_name(self.robot)  # as every turn's speaker is read (observe)
        # every table reader refuses a robot named ALL ("speaker cannot be ALL") or a
        # look-alike of it: refused here as the participants are
        if not self.robot:
            raise DataError("the robot's name must be non-empty")
        if self.robot == ALL:
            raise DataError("the robot's name cannot be ALL (participant names cannot include "
                            "the robot or ALL)")
        if self.check_names and is_lookalike(self.robot, ALL):
            raise DataError(all_lookalike_message(self.robot))
        names = [canonical_name(str(p)) for p in (self.participants or ())]
        if any(not n for n in names) or len(set(names)) != len(names):
            raise DataError(f"participant names must be distinct and non-empty: {names}")
        if self.robot in names or ALL in names:
            raise DataError(f"participant names cannot include the robot ({self.robot!r}) "
                            f"or ALL")
        for n in names if self.check_names else ():
            self._refuse_lookalike(n)
        self.state = ConversationState(self.robot, names)
        self._activity: dict[str, _Activity] = {h: _Activity() for h in self.state.humans}
        self._lock = threading.RLock()
        self._t0 = self.clock() if self.started_at is None else float(self.started_at)
        if self.explainers is None:
            self.explainers = self._load_surrogates()
        self.predictor = predictor_for(self.bundle)

    # -- explanations -------------------------------------------------------------------

    def _load_surrogates(self) -> Explainers:
        """The explainers, or why there are none (``explain=True``: raised)."""
        if self.explain is False:
            return Explainers(reason="explanations are switched off")
        directory = getattr(self.bundle, "directory", None)
        from hibridge.explain import TemplateNarrator, load_surrogates
        from hibridge.explain.surrogates import check_fresh

        problem: str | None = None
        try:
            if directory is None or not (Path(directory) / "surrogates").is_dir():
                problem = ("the bundle has no surrogate trees; run `hibridge surrogates "
                           "BUNDLE DATA` to get explanations")
                raise BundleError(problem if directory is None else f"{directory}: {problem}")
            sur = load_surrogates(directory, self.bundle.hierarchy)
            if not check_fresh(sur, directory):
                problem = ("the bundle's surrogate trees are older than the model; run "
                           "`hibridge surrogates` again")
                raise BundleError(f"{directory}: {problem}")
        except BundleError as e:
            if self.explain is True:
                raise
            public = problem or ("the bundle's surrogate trees cannot be read; run "
                                 "`hibridge surrogates` again")
            return Explainers(reason=public, detail=str(e))
        return Explainers(sur, TemplateNarrator(style="paper"), TemplateNarrator())

    @property
    def explains(self) -> bool:
        """Whether decisions carry an explanation."""
        return self._explainers.surrogates is not None

    @property
    def explain_reason(self) -> str | None:
        """Why decisions carry no explanation (None when they do), for anyone: a service
        sends it to its clients, so it names no path of the server's disk."""
        return self._explainers.reason

    @property
    def explain_detail(self) -> str | None:
        """:attr:`explain_reason` for the operator: with the bundle's path and the file's
        problem where there is one."""
        return self._explainers.detail or self._explainers.reason

    @property
    def _explainers(self) -> Explainers:
        assert self.explainers is not None  # set by __post_init__
        return self.explainers

    # -- time and participants ----------------------------------------------------------

    def now(self) -> float:
        """Seconds since the session started (the conversation clock)."""
        return self.clock() - self._t0

    @property
    def origin(self) -> float:
        """The clock reading at which the conversation started (``started_at``, or the clock
        when the session was made): a rebuilt session started there keeps its clock."""
        return self._t0

    @property
    def humans(self) -> tuple[str, ...]:
        return self.state.humans

    @property
    def n_turns(self) -> int:
        return self.state.n_turns

    def _last_end(self) -> float:
        return self.transcript[-1].end if self.transcript else 0.0

    def times(self, text: str, start: float | None = None,
              end: float | None = None) -> tuple[float, float]:
        """A turn's times with the missing ones filled in: it starts now, never before the
        previous turn's end, and lasts the text-based estimate; a filled-in time is at most
        ``MAX_TIME``, as every time a session stores (a reply to a turn at the limit is placed
        at the limit, where a client's next turn can follow it)."""
        if start is None:
            start = min(max(self.now(), self._last_end()), MAX_TIME)
        if end is None:
            end = min(start + estimated_duration(text), MAX_TIME)
        return float(start), float(end)

    def make_turn(self, speaker: str, text: str, dialogue_act: str, addressee: str | None,
                  start: float | None = None, end: float | None = None) -> Turn:
        """A Turn numbered after the transcript, its missing times filled in (:meth:`times`)."""
        start, end = self.times(text, start, end)
        return Turn(self.n_turns, speaker, addressee, dialogue_act, start, end, text)

    # -- updates ------------------------------------------------------------------------

    def _refuse_lookalike(self, name: str) -> None:
        """A name that differs from the robot's or ALL only by case, spaces or letters of
        another script that look Latin (its message names them) would be a person of its own
        (a slot, edges), and the recorded table one that the table reader (``hibridge
        validate``) refuses: refused here as there."""
        if is_lookalike(name, self.robot):
            raise DataError(f"{name!r}{homoglyph_note(name)} is a look-alike of the robot "
                            f"{self.robot!r}; spell the robot's name as {self.robot!r}, or "
                            f"call the person otherwise (names are case-sensitive)")
        if is_lookalike(name, ALL):
            raise DataError(all_lookalike_message(name))

    def _check_room(self, new: Sequence[str]) -> None:
        if len(self.state.humans) + len(new) > MAX_HUMANS:
            raise DataError(
                f"{', '.join(sorted(new))} would make more than {MAX_HUMANS} people "
                f"(already {', '.join(self.state.humans)}); hibridge models groups of at "
                f"most {MAX_HUMANS} people plus the robot")

    def admit(self, speakers: Sequence[str]) -> None:
        """Refuse human ``speakers`` the session cannot take, before anything changes (a live
        utterance is checked when it is heard, not when its turn ends): the robot's name, ALL
        or a look-alike of either, or more than ``MAX_HUMANS`` people in all. Names are read
        in their one spelling (:func:`hibridge._text.canonical_name`), as ``observe`` keeps
        them."""
        with self._lock:
            new: list[str] = []
            for sp in map(canonical_name, speakers):
                if sp == self.robot:
                    raise DataError(f"{sp!r} is the robot's name; a human turn needs a human "
                                    f"speaker")
                if sp == ALL:
                    raise DataError("speaker cannot be ALL")
                if sp not in self.state.humans and sp not in new:
                    self._refuse_lookalike(sp)
                    new.append(sp)
            self._check_room(new)

    def observe(self, turn: Turn) -> None:
        """Add a finished turn (human or robot) to the state; constant work per turn. Its
        speaker and addressee are kept in their one spelling (``canonical_name``: stripped,
        NFC), as the participants are, so a replayed table or a stored session whose names
        are spelt otherwise (a decomposed "Zoë") still has one person per name."""
        speaker = canonical_name(turn.speaker)
        addressee = None if turn.addressee is None else canonical_name(turn.addressee)
        if (speaker, addressee) != (turn.speaker, turn.addressee):
            turn = dataclasses.replace(turn, speaker=speaker, addressee=addressee)
        if turn.dialogue_act not in FINE_ACTS:
            raise DataError(f"unknown dialogue act {turn.dialogue_act!r}; expected one of "
                            f"{', '.join(FINE_ACTS)}")
        if turn.end < turn.start:
            raise DataError(f"turn end {turn.end} < start {turn.start}")
        if turn.speaker == ALL:
            raise DataError("speaker cannot be ALL")
        if turn.addressee is not None and turn.addressee == turn.speaker:
            raise DataError(f"{turn.speaker!r} cannot address themself")
        if self.transcript and turn.start < self.transcript[-1].start:
            raise DataError(f"turn starts at {turn.start}, before the previous turn's start "
                            f"{self.transcript[-1].start}; turns must arrive in time order")
        with self._lock:
            known = set(self.state.humans) | {self.robot, ALL}
            new = {n for n in (turn.speaker, turn.addressee) if n is not None and n not in known}
            for n in sorted(new) if self.check_names else ():
                self._refuse_lookalike(n)
            self._check_room(sorted(new))
            self.state.update(turn)
            n = self.state.n_turns - 1
            if turn.speaker != self.robot:
                a = self._activity.setdefault(turn.speaker, _Activity())
                a.seconds += turn.duration
                a.last_turn = n
            for h in self.state.humans:
                self._activity.setdefault(h, _Activity())
            self.transcript.append(turn)

    def rebuilt(self, turns: Sequence[Turn], last_decision: Decision | None = None
                ) -> Session:
        """A new session of the same bundle, participants, robot, clock and origin that has
        seen ``turns`` (:meth:`replay`), sharing this one's loaded explanations instead of
        reading and checking the surrogate trees from disk again (an undo, a refused step)."""
        new = Session(self.bundle, list(self.participants or ()), robot=self.robot,
                      clock=self.clock, explain=self.explain, started_at=self.origin,
                      check_names=self.check_names, explainers=self.explainers)
        new.replay(turns, last_decision)
        return new

    def replay(self, turns: Sequence[Turn], last_decision: Decision | None = None) -> None:
        """Rebuild from stored turns (in order), e.g. after a restart: the state, and so the
        features, equal the ones of the session that saw them live."""
        for turn in turns:
            self.observe(turn)
        if last_decision is not None:
            self.last_decision = last_decision

    def robot_said(self, text: str, act: str, addressee: str, start: float | None = None,
                   end: float | None = None) -> Turn:
        """Feed the robot's own utterance back into the state (``act`` a fine act, or a leaf,
        mapped to its first fine act). Returns the Turn."""
        if act not in FINE_ACTS:
            fine = [a for a in FINE_ACTS if FINE_TO_LEAF[a] == act]
            if not fine:
                raise DataError(f"unknown dialogue act {act!r}")
            act = fine[0]
        with self._lock:
            turn = self.make_turn(self.robot, text, act, addressee, start, end)
            self.observe(turn)
        return turn

    # -- decisions ----------------------------------------------------------------------

    def resolve_addressee(self, leaf: str | None = None) -> tuple[str, str]:
        """(name, rule) of the individual the robot addresses when it performs ``leaf``
        (module docstring; None: the act is not known)."""
        from hibridge.runtime.addressee import resolve_individual

        act = self._activity
        return resolve_individual(self.transcript[-WINDOW:], self.state.humans, self.robot,
                                  {h: a.seconds for h, a in act.items()},
                                  {h: a.last_turn for h, a in act.items()}, leaf)

    def decision_row(self) -> np.ndarray:
        """The (1, 158) raw feature row of the current decision point (what :meth:`decide`
        predicts; a caller batching several sessions predicts it with ``predictor``)."""
        with self._lock:
            return self.state.features()[None, :]

    def decide(self, predicted: Predicted | None = None) -> Decision:
        """The decision for the current state (gate, behaviour model, addressee, latency).
        ``predicted``: this state's :meth:`decision_row` already predicted by
        ``self.predictor`` (with other sessions' rows); by default it is predicted here."""
        with self._lock:
            t_start = self.clock()
            x_raw = self.state.features()[None, :]
            given_ms = 0.0 if predicted is None else predicted.model_ms
            if predicted is None:
                predicted = self.predictor.predict(x_raw)[0]
            out = predicted.prediction
            pred = out.behaviour
            proba = np.asarray(pred.proba, dtype=np.float64)[0]
            classes = self.bundle.classes
            ranking = tuple(top_k(proba, classes)[0])
            behaviour = ranking[0][0]
            leaf, addr_class = behaviour.split("|", 1) if "|" in behaviour else (behaviour, "")
            h = self.bundle.hierarchy
            # p(child | head) implied by the joint, keyed by the bundle's hierarchy: a loaded
            # engine's head columns may follow another child order than that hierarchy's
            heads = {head: {h.nodes[c].label: float(p[0, i])
                            for i, c in enumerate(h.nodes[head].children)}
                     for head, p in joint_head_proba(proba[None, :], h, classes).items()}
            if addr_class == ALL:
                addressee, reason = ALL, "the model chose the whole group"
            elif addr_class == INDIVIDUAL and self.state.humans:
                addressee, reason = self.resolve_addressee(leaf)
            elif addr_class == INDIVIDUAL:
                addressee, reason = ALL, "nobody has joined yet, so the robot addresses everyone"
            else:  # a user hierarchy whose classes name participant slots (Leaf|part_2)
                names = self.participant_names()
                addressee = names.get(addr_class, addr_class)
                reason = f"named by the model's class ({addr_class})"
            latency = (self.clock() - t_start) * 1000.0 + given_ms
            explanation, expl_ms = None, None
            if self.explains:
                t1 = self.clock()
                explanation = self._explain(x_raw, addressee, reason, out)
                expl_ms = (self.clock() - t1) * 1000.0
            p_speak = float(out.p_speak[0])
            d = Decision(
                after_turn=self.state.n_turns, p_speak=p_speak, speak=bool(out.speak[0]),
                threshold=float(self.bundle.threshold), top=ranking[:TOP_K],
                ranking=ranking, entropy=float(pred.entropy[0]),
                mutual_information=float(pred.mutual_information[0]), heads=heads,
                head_entropy={k: float(v[0]) for k, v in pred.head_entropy.items()},
                head_mutual_information={k: float(v[0])
                                         for k, v in pred.head_mutual_information.items()},
                behaviour=behaviour, leaf=leaf, addressee_class=addr_class,
                addressee=addressee, addressee_reason=reason, latency_ms=latency,
                explanation=explanation, explanation_ms=expl_ms)
            self.last_decision = d
            return d

    def participant_names(self) -> dict[str, str]:
        """Feature slot -> name (``part_1`` -> the first human), as explanations use."""
        out = {SPEAKER_VALUES[0]: self.robot}
        for k, name in enumerate(self.state.humans, start=1):
            out[SPEAKER_VALUES[k]] = name
        return out

    def _explain(self, x_raw: np.ndarray, addressee: str, reason: str,
                 prediction: Any = None) -> dict[str, Any]:
        from hibridge.explain import contrast, explain_features

        names = self.participant_names()
        slot = next((s for s, n in names.items() if n == addressee and s != "ROBOT"), None)
        rule = reason if slot is not None else None
        speakers = [t.speaker for t in self.transcript[-WINDOW:]]
        with _PREDICT_LOCK:
            known = self.bundle if prediction is None else _Known(self.bundle, x_raw, prediction)
            ex = self._explainers
            expl = explain_features(x_raw[0], known, ex.surrogates,
                                    speaker_list=speakers, names=names,
                                    after_turn=self.state.n_turns, addressee_slot=slot,
                                    addressee_rule=rule)
        c = contrast(expl, ex.surrogates) if len(expl.decision.top) >= 2 else None
        narration = ex.narrator.narrate(expl, c)
        return {"text": narration.text, "source": narration.source,
                "person": ex.person_narrator.narrate(expl, c).text,
                "paths": expl.render_text(units=True),
                "gate_path": None if expl.gate_path is None
                else expl.gate_path.render_text(units=True)}

    def to_dict(self) -> dict[str, Any]:
        """Transcript + last decision (JSON-safe)."""
        with self._lock:
            return {
                "robot": self.robot, "participants": list(self.state.humans),
                "turns": [turn_to_dict(t) for t in self.transcript],
                "last_decision": None if self.last_decision is None
                else self.last_decision.to_dict(),
                "explanations": self.explains, "explain_reason": self.explain_reason,
            }


class _Known:
    """The bundle as the explainer sees it, with this decision point's gate and behaviour
    outputs already known: the explainer predicts the row again otherwise (measured: 14 of the
    15 ms an explanation took), and the explanation then shows exactly the decision's
    numbers. Other rows and attributes go to the bundle."""

    def __init__(self, bundle: Any, x_raw: np.ndarray, prediction: Any):
        self._bundle = bundle
        self.gate = _KnownPart(bundle.gate, x_raw, "p_speak", prediction.p_speak)
        self.model = _KnownPart(bundle.model, x_raw, "predict_uncertainty",
                                prediction.behaviour)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._bundle, name)


class _KnownPart:
    def __init__(self, part: Any, x_raw: np.ndarray, method: str, value: Any):
        self._part, self._x, self._method, self._value = part, x_raw, method, value

    def _known(self, X: Any) -> bool:
        X = np.asarray(X)
        return X.shape == self._x.shape and bool(np.array_equal(X, self._x))

    def __getattr__(self, name: str) -> Any:
        real = getattr(self._part, name)
        if name == "predict_proba" and self._method == "predict_uncertainty":
            return lambda X: self._value.proba if self._known(X) else real(X)
        if name != self._method:
            return real
        return lambda X: self._value if self._known(X) else real(X)


def turn_to_dict(t: Turn) -> dict[str, Any]:
    """A Turn as the canonical-table row (JSON-safe)."""
    return {"turn": t.turn, "speaker": t.speaker, "addressee": t.addressee,
            "dialogue_act": t.dialogue_act, "start": t.start, "end": t.end, "text": t.text}
