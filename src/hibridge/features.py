"""The 158-feature conversation state (paper Sec. 4.1, Appendix A; DESIGN.md "Features").

Column names and order are part of every file format (features CSV, bundles, surrogates).
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hibridge._atomic import atomic_open
from hibridge.data.schema import DEFAULT_ROBOT, MAX_HUMANS, Conversation, Dataset, Turn
from hibridge.errors import BundleError, ConfigError, DataError
from hibridge.progress import ProgressCallback
from hibridge.taxonomy import ALL, FINE_ACTS, FINE_TO_LEAF, JOINT_CLASSES, behaviour_index

#: Window of the most recent turns (position 0 = oldest, WINDOW-1 = most recent).
WINDOW = 6
#: Participant slots: 0 = robot, 1..3 = humans by first appearance.
N_SLOTS = 4
SPEAKER_VALUES: tuple[str, ...] = ("ROBOT", "part_1", "part_2", "part_3")
ADDRESSEE_VALUES: tuple[str, ...] = ("ROBOT", "part_1", "part_2", "part_3", "ALL")


def _names() -> tuple[str, ...]:
    out: list[str] = []
    for k in range(WINDOW):
        out += [f"seq_chunk_speaker_{k}_{v}" for v in SPEAKER_VALUES]
        out += [f"seq_chunk_addressee_{k}_{v}" for v in ADDRESSEE_VALUES]
        out += [f"seq_chunk_utterance_type_{k}_{a}" for a in FINE_ACTS]
        out += [f"seq_chunk_present_{k}", f"seq_chunk_duration_{k}", f"seq_chunk_silence_{k}"]
    out += [f"global_time_edge_{i}_{j}" for i in range(N_SLOTS) for j in range(N_SLOTS) if i != j]
    out += [f"global_in_degree_{i}" for i in range(N_SLOTS)]
    out += [f"global_out_degree_{i}" for i in range(N_SLOTS)]
    return tuple(out)


#: The 158 feature names in their fixed order.
FEATURE_NAMES: tuple[str, ...] = _names()
N_FEATURES = len(FEATURE_NAMES)
FEATURE_INDEX: dict[str, int] = {n: i for i, n in enumerate(FEATURE_NAMES)}
#: Numeric (standardised) columns: durations, silences and the interaction graph (32 columns);
#: all others are one-hot / binary and are never standardised.
NUMERIC_FEATURES: tuple[str, ...] = tuple(
    n for n in FEATURE_NAMES
    if n.startswith(("seq_chunk_duration_", "seq_chunk_silence_", "global_"))
)
assert N_FEATURES == 158, N_FEATURES


# --------------------------------------------------------------------------------------
# Layout of one window position (23 columns) and of the graph block (20 columns)
# --------------------------------------------------------------------------------------

#: Columns per window position: 4 speaker + 5 addressee + 11 act + present + duration + silence.
POSITION_WIDTH = len(SPEAKER_VALUES) + len(ADDRESSEE_VALUES) + len(FINE_ACTS) + 3
_OFF_SPEAKER = 0
_OFF_ADDRESSEE = len(SPEAKER_VALUES)
_OFF_ACT = _OFF_ADDRESSEE + len(ADDRESSEE_VALUES)
_OFF_PRESENT = _OFF_ACT + len(FINE_ACTS)
_OFF_DURATION = _OFF_PRESENT + 1
_OFF_SILENCE = _OFF_PRESENT + 2
#: Addressee one-hot index of ALL (after the 4 participant slots).
_ADDR_ALL = N_SLOTS
WINDOW_WIDTH = WINDOW * POSITION_WIDTH
_GRAPH_START = WINDOW_WIDTH
#: Ordered (i, j) pairs of the 12 edge columns.
EDGES: tuple[tuple[int, int], ...] = tuple(
    (i, j) for i in range(N_SLOTS) for j in range(N_SLOTS) if i != j)
_EDGE_COL = np.full((N_SLOTS, N_SLOTS), -1, dtype=np.int64)
for _e, (_i, _j) in enumerate(EDGES):
    _EDGE_COL[_i, _j] = _GRAPH_START + _e
_IN_START = _GRAPH_START + len(EDGES)
_OUT_START = _IN_START + N_SLOTS
_ACT_INDEX: dict[str, int] = {a: i for i, a in enumerate(FINE_ACTS)}

assert FEATURE_NAMES[_OFF_PRESENT] == "seq_chunk_present_0"
assert FEATURE_NAMES[_EDGE_COL[0, 1]] == "global_time_edge_0_1"
assert FEATURE_NAMES[_IN_START] == "global_in_degree_0"
assert FEATURE_NAMES[_OUT_START] == "global_out_degree_0"


def _human_permutation(order: Sequence[int]) -> np.ndarray:
    """Column index array that relabels human slot s as ``order[s - 1]`` (robot fixed)."""
    slot = (0, *order)
    idx = np.arange(N_FEATURES)
    for k in range(WINDOW):
        base = k * POSITION_WIDTH
        for s in range(1, N_SLOTS):
            idx[base + _OFF_SPEAKER + slot[s]] = base + _OFF_SPEAKER + s
            idx[base + _OFF_ADDRESSEE + slot[s]] = base + _OFF_ADDRESSEE + s
    for i in range(N_SLOTS):
        for j in range(N_SLOTS):
            if i != j:
                idx[_EDGE_COL[slot[i], slot[j]]] = _EDGE_COL[i, j]
        idx[_IN_START + slot[i]] = _IN_START + i
        idx[_OUT_START + slot[i]] = _OUT_START + i
    return idx


_HUMAN_ORDERS: tuple[tuple[int, int, int], ...] = (
    (1, 2, 3), (1, 3, 2), (2, 1, 3), (2, 3, 1), (3, 1, 2), (3, 2, 1))
#: The 6 relabellings of the three human slots (the identity first), as column index arrays:
#: ``X[:, HUMAN_PERMUTATIONS[k]]`` is the same situation with the humans renumbered. The joint
#: behaviour labels (act x group/individual) do not depend on the numbering.
HUMAN_PERMUTATIONS: tuple[np.ndarray, ...] = tuple(_human_permutation(o) for o in _HUMAN_ORDERS)
#: The same arrays by relabelling: ``order[s - 1]`` is the new slot of human slot s.
_RELABEL: dict[tuple[int, ...], np.ndarray] = dict(zip(_HUMAN_ORDERS, HUMAN_PERMUTATIONS,
                                                       strict=True))


# --------------------------------------------------------------------------------------
# Participation summaries (not in the paper): who has held the floor, who was spoken to
# --------------------------------------------------------------------------------------

#: Functions of the graph block that a small network cannot form from a few hundred turns:
#: each slot's share of the seconds spoken and of the seconds addressed so far, the humans'
#: shares of the seconds spoken sorted (largest first, 0 for humans who have not spoken),
#: how many humans have spoken, the spread between the most and the least active of them
#: ((most - least seconds) / (human seconds + 1)), and the seconds spoken in all. Balanced
#: participation is what group-robot interaction is most often about, and these read it
#: whatever the slot numbering. Shares and the spread are fractions, the rest counts/seconds.
PARTICIPATION_FEATURES: tuple[str, ...] = (
    *(f"share_spoken_{k}" for k in range(N_SLOTS)),
    *(f"share_addressed_{k}" for k in range(N_SLOTS)),
    "human_share_first", "human_share_second", "human_share_third",
    "humans_spoken", "human_spread", "seconds_spoken",
)
N_PARTICIPATION = len(PARTICIPATION_FEATURES)

# --------------------------------------------------------------------------------------
# Grouped flags (not in the paper): one-hot columns of a window turn OR-ed into what they mean
# --------------------------------------------------------------------------------------

#: Window positions (the most recent turns) that get grouped flags, and the dialogue-act
#: leaves that group several fine acts.
GROUP_POSITIONS: tuple[int, ...] = (WINDOW - 3, WINDOW - 2, WINDOW - 1)
GROUP_LEAVES: tuple[str, ...] = ("Question", "Answer", "Acknowledgement")
#: Flags that OR one-hot columns of one window position: a person (any human slot) spoke /
#: was addressed, the act belongs to a leaf of several fine acts. A network trained with the
#: humans renumbered sees every slot alike, and a tree on the slot columns needs up to three
#: splits to follow that; the fine acts of one leaf mostly mean the same for the next turn.
#: Each is the sum of its raw columns (:data:`GROUP_COLUMNS`).
GROUP_FEATURES: tuple[str, ...] = tuple(
    name for k in GROUP_POSITIONS
    for name in (f"group_speaker_human_{k}", f"group_addressee_human_{k}",
                 *(f"group_act_{k}_{leaf}" for leaf in GROUP_LEAVES)))
GROUP_COLUMNS: dict[str, tuple[str, ...]] = {}
for _k in GROUP_POSITIONS:
    GROUP_COLUMNS[f"group_speaker_human_{_k}"] = tuple(
        f"seq_chunk_speaker_{_k}_{s}" for s in SPEAKER_VALUES[1:])
    GROUP_COLUMNS[f"group_addressee_human_{_k}"] = tuple(
        f"seq_chunk_addressee_{_k}_{s}" for s in SPEAKER_VALUES[1:])
    for _leaf in GROUP_LEAVES:
        GROUP_COLUMNS[f"group_act_{_k}_{_leaf}"] = tuple(
            f"seq_chunk_utterance_type_{_k}_{a}" for a, lf in FINE_TO_LEAF.items()
            if lf == _leaf)
#: The grouped flags of the last turn only: the extra inputs of ``last_turn`` models.
LAST_TURN_FEATURES: tuple[str, ...] = tuple(
    n for n in GROUP_FEATURES if n.startswith((f"group_speaker_human_{WINDOW - 1}",
                                               f"group_addressee_human_{WINDOW - 1}",
                                               f"group_act_{WINDOW - 1}_")))
N_LAST_TURN = len(LAST_TURN_FEATURES)
_GROUP_IDX: dict[str, np.ndarray] = {
    n: np.array([FEATURE_INDEX[c] for c in GROUP_COLUMNS[n]], dtype=np.int64)
    for n in GROUP_FEATURES}


def grouped_flags(X: np.ndarray, names: Sequence[str] = GROUP_FEATURES) -> np.ndarray:
    """(n, len(names)) grouped flags (:data:`GROUP_FEATURES`) of raw (n, 158) features."""
    X = _check_matrix(X)
    if not len(names):
        return np.zeros((len(X), 0))
    try:
        return np.stack([X[:, _GROUP_IDX[n]].sum(axis=1) for n in names], axis=1)
    except KeyError as e:
        raise ConfigError(f"{e.args[0]!r} is not a grouped flag; expected one of "
                          f"{', '.join(GROUP_FEATURES)}") from None


def participation_features(X: np.ndarray) -> np.ndarray:
    """(n, ``N_PARTICIPATION``) participation summaries of raw (n, 158) features."""
    X = _check_matrix(X)
    # seconds are never negative; perturbed points (explanations' distillation) may be
    spoken = np.clip(X[:, _OUT_START:_OUT_START + N_SLOTS], 0.0, None)
    addressed = np.clip(X[:, _IN_START:_IN_START + N_SLOTS], 0.0, None)
    total = spoken.sum(axis=1, keepdims=True)
    total_in = addressed.sum(axis=1, keepdims=True)
    share = np.divide(spoken, total, out=np.zeros_like(spoken), where=total > 0)
    share_in = np.divide(addressed, total_in, out=np.zeros_like(addressed), where=total_in > 0)
    human = spoken[:, 1:]
    active = human > 0
    n_active = active.sum(axis=1)
    most = human.max(axis=1)
    least = np.where(active, human, np.inf).min(axis=1)
    spread = np.where(n_active >= 2, most - np.where(np.isfinite(least), least, 0.0), 0.0)
    ranked = -np.sort(-share[:, 1:], axis=1)
    return np.hstack([share, share_in, ranked, n_active[:, None].astype(np.float64),
                      (spread / (human.sum(axis=1) + 1.0))[:, None], total])


#: Columns of ``participation_features`` that the standardiser takes the log1p of first
#: (seconds grow with the conversation; their log does not swamp the other inputs).
_PARTICIPATION_LOG = np.array([n == "seconds_spoken" for n in PARTICIPATION_FEATURES])


def _too_many_humans(names: Sequence[str], where: str) -> DataError:
    return DataError(
        f"{where} has more than {MAX_HUMANS} humans ({', '.join(names)}); hibridge models "
        f"groups of at most {MAX_HUMANS} people plus the robot")


def _act_index(act: str, where: str) -> int:
    try:
        return _ACT_INDEX[act]
    except KeyError:
        raise DataError(
            f"{where}: unknown dialogue act {act!r}; expected one of {', '.join(FINE_ACTS)}"
        ) from None


# --------------------------------------------------------------------------------------
# Incremental state (live robot, simulator)
# --------------------------------------------------------------------------------------


class ConversationState:
    """Incremental 158-feature state after the turns seen so far.

    Constant work per turn: the window is shifted in place inside one preallocated vector
    and the interaction graph is kept as running totals, so a live robot (and the simulator)
    never re-scans the history. ``features()`` returns the RAW (unstandardised) vector.

    ``participants``: humans known in advance, in any order. They are in the conversation
    from the start (a turn to ALL feeds edges towards them before they speak, as the batch
    encoder does for everyone of a conversation), but slots are numbered as offline, by first
    appearance (speaker before addressee): the people seen so far hold slots 1.. in that
    order and the ones not seen yet follow in the given order. A person who appears out of
    that order takes the next slot, and the state is relabelled (``HUMAN_PERMUTATIONS``), so
    the rows equal ``FeatureEncoder``'s whatever order the participants were given in.
    """

    def __init__(self, robot: str = DEFAULT_ROBOT,
                 participants: Sequence[str] | None = None) -> None:
        self.robot = robot
        self.n_turns = 0
        self._slots: dict[str, int] = {robot: 0}
        self._humans: list[str] = []
        #: humans who have appeared in a turn: they hold slots 1.._seen
        self._seen = 0
        for name in participants or ():
            self._add_human(name)
        self._x = np.zeros(N_FEATURES, dtype=np.float64)
        self._prev_end: float | None = None

    # -- participants -------------------------------------------------------------------

    def _add_human(self, name: str) -> int:
        if name == ALL:
            raise DataError("ALL cannot be a participant name")
        if name in self._slots:
            return self._slots[name]
        if len(self._humans) == MAX_HUMANS:
            raise _too_many_humans([*self._humans, name], "the conversation")
        self._humans.append(name)
        self._slots[name] = len(self._humans)
        return len(self._humans)

    def _appear(self, name: str) -> int:
        """The slot of ``name`` in the turn being added: a human's first appearance takes
        the next slot by first appearance, relabelling the state when ``name`` held a later
        one (known in advance, or just added)."""
        slot = self._slots.get(name)
        if slot is None:
            slot = self._add_human(name)
        if slot <= self._seen:  # the robot (0) or a human seen before
            return slot
        target = self._seen + 1
        if slot != target:
            # ``name`` moves to ``target``, the unseen humans in between one slot up: their
            # columns (edges from turns to ALL only) are then where the batch encoder has them
            order = tuple(target if k == slot else k + 1 if target <= k < slot else k
                          for k in range(1, N_SLOTS))
            self._x[:] = self._x[_RELABEL[order]]
            self._humans.insert(target - 1, self._humans.pop(slot - 1))
            for k, h in enumerate(self._humans, start=1):
                self._slots[h] = k
        self._seen = target
        return target

    @property
    def floor_free_at(self) -> float | None:
        """The latest end of any turn so far (when the floor became free); None before the
        first turn."""
        return self._prev_end

    @property
    def humans(self) -> tuple[str, ...]:
        """Known humans in slot order: the ones seen so far by first appearance, then the
        ones known in advance who have not appeared yet (their slots may still change)."""
        return tuple(self._humans)

    def slot_of(self, name: str) -> int:
        """Participant slot of ``name`` (0 = robot, 1..3 = humans by first appearance; a
        person known in advance who has not appeared yet holds a provisional later slot)."""
        try:
            return self._slots[name]
        except KeyError:
            raise DataError(f"{name!r} has not taken part in the conversation yet") from None

    # -- updates ------------------------------------------------------------------------

    def update(self, turn: Turn) -> None:
        """Add one finished turn to the state. Raises DataError on a 4th human or bad act,
        and then the state is as it was."""
        slots = self._slots
        act = _act_index(turn.dialogue_act, f"turn {turn.turn}")
        addr = turn.addressee
        new = [n for n in dict.fromkeys((turn.speaker, addr))
               if n is not None and n != ALL and n not in slots]
        if turn.speaker == ALL:
            raise DataError("ALL cannot be a participant name")
        if len(self._humans) + len(new) > MAX_HUMANS:
            raise _too_many_humans([*self._humans, *new], "the conversation")
        s = self._appear(turn.speaker)
        if addr is None:
            a = -1
        elif addr == ALL:
            a = _ADDR_ALL
        else:
            a = self._appear(addr)
        start, end = turn.start, turn.end
        duration = end - start
        prev = self._prev_end
        # the silence before a turn: since the floor was last free, i.e. since the latest end
        # of any earlier turn (a short turn inside a long one does not free the floor)
        silence = 0.0 if prev is None else max(0.0, start - prev)
        self._prev_end = end if prev is None else max(prev, end)

        x = self._x
        last = WINDOW_WIDTH - POSITION_WIDTH
        x[:last] = x[POSITION_WIDTH:WINDOW_WIDTH]
        x[last:WINDOW_WIDTH] = 0.0
        x[last + _OFF_SPEAKER + s] = 1.0
        if a >= 0:
            x[last + _OFF_ADDRESSEE + a] = 1.0
        x[last + _OFF_ACT + act] = 1.0
        x[last + _OFF_PRESENT] = 1.0
        x[last + _OFF_DURATION] = duration
        x[last + _OFF_SILENCE] = silence

        x[_OUT_START + s] += duration
        if a == _ADDR_ALL:
            for j in range(len(self._humans) + 1):
                if j != s:
                    x[_EDGE_COL[s, j]] += duration
                    x[_IN_START + j] += duration
        elif a >= 0 and a != s:
            x[_EDGE_COL[s, a]] += duration
            x[_IN_START + a] += duration
        self.n_turns += 1

    def features(self) -> np.ndarray:
        """(158,) float64 raw feature vector of the current state (a copy)."""
        return self._x.copy()

    def features_into(self, out: np.ndarray) -> None:
        """Write the current raw feature vector into ``out`` (no allocation)."""
        out[:] = self._x


# --------------------------------------------------------------------------------------
# Batch encoder (training data): vectorised, independent of ConversationState
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class _Columns:
    speaker: np.ndarray     # (T,) slot
    addressee: np.ndarray   # (T,) slot, 4 = ALL, -1 unknown
    act: np.ndarray         # (T,)
    duration: np.ndarray    # (T,)
    silence: np.ndarray     # (T,)
    n_known: int            # robot + humans


def _columns(conv: Conversation) -> _Columns:
    humans = conv.humans
    if len(humans) > MAX_HUMANS:
        raise _too_many_humans(humans, f"conversation {conv.conversation_id!r}")
    slot = {conv.robot: 0, **{h: i + 1 for i, h in enumerate(humans)}, ALL: _ADDR_ALL}
    turns = conv.turns
    where = f"conversation {conv.conversation_id!r}"
    speaker = np.fromiter((slot[t.speaker] for t in turns), dtype=np.int64, count=len(turns))
    addressee = np.fromiter(
        (-1 if t.addressee is None else slot[t.addressee] for t in turns),
        dtype=np.int64, count=len(turns))
    act = np.fromiter((_act_index(t.dialogue_act, where) for t in turns), dtype=np.int64,
                      count=len(turns))
    start = np.fromiter((t.start for t in turns), dtype=np.float64, count=len(turns))
    end = np.fromiter((t.end for t in turns), dtype=np.float64, count=len(turns))
    duration = end - start
    return _Columns(speaker, addressee, act, duration, silences(start, end), len(humans) + 1)


def silences(start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """The silence before each turn: ``max(0, start - the latest end of every earlier
    turn)``, 0 for the first. With overlapping speech (a short turn inside a long one) the
    floor is free only once the long turn ends, so the gap to the previous turn's end alone
    would count seconds in which someone was still speaking."""
    start = np.asarray(start, dtype=np.float64)
    out = np.zeros(len(start))
    if len(start) > 1:
        out[1:] = np.maximum(0.0, start[1:] - np.maximum.accumulate(
            np.asarray(end, dtype=np.float64))[:-1])
    return out


class FeatureEncoder:
    """Vectorised batch featuriser: one numpy pass per conversation.

    Deliberately a separate code path from ``ConversationState`` (one-hot matrix + sliding
    window view + cumulative sums), so the test "incremental == batch" checks something.
    """

    def encode_conversation(self, conv: Conversation,
                            out: np.ndarray | None = None) -> np.ndarray:
        """(len(conv), 158) raw features; row t = state after the first t turns.
        ``out``: an optional zero-filled (len(conv), 158) float64 array to fill in place."""
        c = _columns(conv)
        n = len(conv.turns)
        if out is None:
            out = np.zeros((n, N_FEATURES), dtype=np.float64)
        elif out.shape != (n, N_FEATURES):
            raise ValueError(f"out must have shape {(n, N_FEATURES)}, not {out.shape}")
        if n == 0:
            return out
        rows = np.zeros((n + WINDOW, POSITION_WIDTH), dtype=np.float64)
        r = np.arange(WINDOW, n + WINDOW)
        rows[r, _OFF_SPEAKER + c.speaker] = 1.0
        known = c.addressee >= 0
        rows[r[known], _OFF_ADDRESSEE + c.addressee[known]] = 1.0
        rows[r, _OFF_ACT + c.act] = 1.0
        rows[r, _OFF_PRESENT] = 1.0
        rows[r, _OFF_DURATION] = c.duration
        rows[r, _OFF_SILENCE] = c.silence
        # Row t of the output holds turns t-6 .. t-1 = rows[t : t+6] of the padded matrix.
        win = np.lib.stride_tricks.sliding_window_view(rows, WINDOW, axis=0)  # (n+1, 23, 6)
        out[:, :WINDOW_WIDTH] = win[:n].transpose(0, 2, 1).reshape(n, WINDOW_WIDTH)

        # Per-turn graph contributions, then running totals shifted by one turn.
        contrib = np.zeros((n, N_FEATURES - WINDOW_WIDTH), dtype=np.float64)
        idx = np.arange(n)
        contrib[idx, _OUT_START - _GRAPH_START + c.speaker] = c.duration
        to_all = c.addressee == _ADDR_ALL
        for j in range(c.n_known):
            m = to_all & (c.speaker != j)
            cols = _EDGE_COL[c.speaker[m], j] - _GRAPH_START
            contrib[idx[m], cols] = c.duration[m]
            contrib[idx[m], _IN_START - _GRAPH_START + j] = c.duration[m]
        single = known & ~to_all & (c.addressee != c.speaker)
        cols = _EDGE_COL[c.speaker[single], c.addressee[single]] - _GRAPH_START
        contrib[idx[single], cols] = c.duration[single]
        contrib[idx[single], _IN_START - _GRAPH_START + c.addressee[single]] = c.duration[single]
        if n > 1:
            out[1:, _GRAPH_START:] = np.cumsum(contrib[:-1], axis=0)
        return out


# --------------------------------------------------------------------------------------
# Decision points
# --------------------------------------------------------------------------------------


@dataclass
class DecisionPoints:
    """Every moment a dialogue manager decides: the state after t turns and what followed."""

    X: np.ndarray                #: (n, 158) float64 raw features
    speak: np.ndarray            #: (n,) int64, 1 = the next turn is the robot's
    behaviour: np.ndarray        #: (n,) int64 index into JOINT_CLASSES, -1 = none
    conversation_id: np.ndarray  #: (n,) object (str)
    after_turn: np.ndarray       #: (n,) int64, number of turns seen

    def __len__(self) -> int:
        return int(self.speak.shape[0])

    def subset(self, idx: np.ndarray | Sequence[int] | slice) -> DecisionPoints:
        """Rows ``idx`` (indices, boolean mask or slice) as a new DecisionPoints."""
        if not isinstance(idx, slice):
            idx = np.asarray(idx)
        return DecisionPoints(self.X[idx], self.speak[idx], self.behaviour[idx],
                              self.conversation_id[idx], self.after_turn[idx])

    @property
    def behaviour_mask(self) -> np.ndarray:
        """Rows with a behaviour label (the robot speaks next and its addressee is known)."""
        return self.behaviour >= 0

    def behaviour_label(self, i: int) -> str:
        """``"Leaf|ALL"`` / ``"Leaf|INDIVIDUAL"``, or ``""`` when row ``i`` has none."""
        b = int(self.behaviour[i])
        return JOINT_CLASSES[b] if b >= 0 else ""

    @classmethod
    def empty(cls) -> DecisionPoints:
        return cls(np.zeros((0, N_FEATURES)), np.zeros(0, dtype=np.int64),
                   np.zeros(0, dtype=np.int64), np.zeros(0, dtype=object),
                   np.zeros(0, dtype=np.int64))

    @classmethod
    def concatenate(cls, parts: Sequence[DecisionPoints]) -> DecisionPoints:
        if not parts:
            return cls.empty()
        return cls(np.concatenate([p.X for p in parts]),
                   np.concatenate([p.speak for p in parts]),
                   np.concatenate([p.behaviour for p in parts]),
                   np.concatenate([p.conversation_id for p in parts]),
                   np.concatenate([p.after_turn for p in parts]))


def turn_labels(conv: Conversation) -> tuple[np.ndarray, np.ndarray]:
    """(speak, behaviour) label of every turn: speak = the robot spoke it; behaviour = its
    joint class when the robot spoke it to a known addressee, else -1."""
    n = len(conv.turns)
    speak = np.zeros(n, dtype=np.int64)
    behaviour = np.full(n, -1, dtype=np.int64)
    for i, t in enumerate(conv.turns):
        if t.speaker == conv.robot:
            speak[i] = 1
            if t.addressee is not None:
                behaviour[i] = behaviour_index(t.dialogue_act, t.addressee == ALL)
    return speak, behaviour


def decision_points(data: Dataset | Iterable[Conversation],
                    progress: ProgressCallback | None = None) -> DecisionPoints:
    """All decision points of a dataset: for a conversation of T turns, point t = 0..T-1 is
    the state after t turns, labelled with what turn t was."""
    convs = list(data)
    enc = FeatureEncoder()
    X = np.zeros((sum(len(c) for c in convs), N_FEATURES), dtype=np.float64)
    speak = np.zeros(X.shape[0], dtype=np.int64)
    behaviour = np.full(X.shape[0], -1, dtype=np.int64)
    cid = np.empty(X.shape[0], dtype=object)
    after = np.zeros(X.shape[0], dtype=np.int64)
    row = 0
    for k, conv in enumerate(convs):
        n = len(conv)
        enc.encode_conversation(conv, out=X[row:row + n])
        speak[row:row + n], behaviour[row:row + n] = turn_labels(conv)
        cid[row:row + n] = conv.conversation_id
        after[row:row + n] = np.arange(n)
        row += n
        if progress is not None:
            progress("features", k + 1, len(convs))
    return DecisionPoints(X, speak, behaviour, cid, after)


# --------------------------------------------------------------------------------------
# Standardisation (training rows only)
# --------------------------------------------------------------------------------------

NUMERIC_INDEX: np.ndarray = np.array([FEATURE_INDEX[n] for n in NUMERIC_FEATURES], dtype=np.int64)
#: For each numeric column, the column of its window position's ``present`` flag, or -1 for
#: graph columns (always present).
_NUMERIC_PRESENT: np.ndarray = np.array(
    [FEATURE_INDEX[f"seq_chunk_present_{n.rsplit('_', 1)[1]}"] if n.startswith("seq_chunk_")
     else -1 for n in NUMERIC_FEATURES], dtype=np.int64)
_STANDARDIZER_VERSION = 4


def recency_weights(recency: float) -> np.ndarray:
    """(158,) input weights: ``recency**k`` for the columns of the window turn k positions
    before the last one (position 5), 1 for the graph columns. Multiplying standardised inputs
    by them is the same as a prior whose scale on the first-layer weights reading older turns
    shrinks geometrically: with a few hundred labelled turns, the model then needs evidence
    before it relies on turns long past."""
    w = np.ones(N_FEATURES)
    for k in range(WINDOW):
        w[k * POSITION_WIDTH:(k + 1) * POSITION_WIDTH] = float(recency) ** (WINDOW - 1 - k)
    return w


def _check_matrix(X: np.ndarray) -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != N_FEATURES:
        raise DataError(f"expected a feature matrix of shape (n, {N_FEATURES}), got {X.shape}")
    return X


class Standardizer:
    """z-scores of the 32 numeric columns with statistics of the TRAINING rows only.

    Window columns use only rows where that position is present (padding must not drag the
    mean to 0), and missing positions stay exactly 0 after transform, as DESIGN.md requires.
    One-hot / binary columns pass through unchanged. With ``recency`` r < 1 every column of the
    window turn k positions before the last one is then multiplied by r**k (see
    ``recency_weights``). With ``log_seconds`` the numeric columns (all seconds, heavy-tailed:
    a 40 s monologue is not ten times as telling as a 4 s turn) are z-scored after a log1p.
    With ``participation`` the output gets the ``N_PARTICIPATION`` participation summaries
    appended, and with ``last_turn`` the ``N_LAST_TURN`` grouped flags of the last turn
    (:data:`LAST_TURN_FEATURES`), both z-scored too (``seconds_spoken`` after a log1p).
    """

    def __init__(self, recency: float = 1.0, participation: bool = False,
                 log_seconds: bool = False, last_turn: bool = False) -> None:
        if not 0.0 < float(recency) <= 1.0:
            raise ConfigError(f"recency must be in (0, 1], got {recency!r}")
        self.recency = float(recency)
        self.participation = bool(participation)
        self.log_seconds = bool(log_seconds)
        self.last_turn = bool(last_turn)
        self._weights = recency_weights(self.recency) if self.recency != 1.0 else None
        self.mean_: np.ndarray | None = None
        self.std_: np.ndarray | None = None
        self.participation_mean_: np.ndarray | None = None
        self.participation_std_: np.ndarray | None = None
        self.last_turn_mean_: np.ndarray | None = None
        self.last_turn_std_: np.ndarray | None = None

    @property
    def n_outputs(self) -> int:
        """Columns of ``transform``'s output (the model's inputs)."""
        return N_FEATURES + (N_PARTICIPATION if self.participation else 0) \
            + (N_LAST_TURN if self.last_turn else 0)

    @property
    def output_names(self) -> tuple[str, ...]:
        """Names of ``transform``'s output columns, in order."""
        return (*FEATURE_NAMES, *(PARTICIPATION_FEATURES if self.participation else ()),
                *(LAST_TURN_FEATURES if self.last_turn else ()))

    @staticmethod
    def _participation_raw(X: np.ndarray) -> np.ndarray:
        B = participation_features(X)
        B[:, _PARTICIPATION_LOG] = np.log1p(B[:, _PARTICIPATION_LOG])
        return B

    def _numeric_raw(self, X: np.ndarray) -> np.ndarray:
        V = X[:, NUMERIC_INDEX]
        # seconds are never negative; perturbed points (explanations' distillation) may be
        return np.log1p(np.clip(V, 0.0, None)) if self.log_seconds else V

    @staticmethod
    def _block_stats(B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        std = B.std(axis=0)
        return B.mean(axis=0), np.where((std > 0) & np.isfinite(std), std, 1.0)

    def fit(self, X: np.ndarray) -> Standardizer:
        """Learn mean and std (ddof=0; a constant column gets std 1)."""
        X = _check_matrix(X)
        V = self._numeric_raw(X)
        mean = np.zeros(len(NUMERIC_INDEX))
        std = np.ones(len(NUMERIC_INDEX))
        for k, pres in enumerate(_NUMERIC_PRESENT):
            v = V[:, k] if pres < 0 else V[X[:, pres] > 0.5, k]
            if v.size:
                mean[k] = v.mean()
                s = v.std()
                std[k] = s if s > 0 and np.isfinite(s) else 1.0
        self.mean_, self.std_ = mean, std
        if self.participation:
            self.participation_mean_, self.participation_std_ = self._block_stats(
                self._participation_raw(X))
        if self.last_turn:
            self.last_turn_mean_, self.last_turn_std_ = self._block_stats(
                grouped_flags(X, LAST_TURN_FEATURES))
        return self

    def _fitted(self) -> tuple[np.ndarray, np.ndarray]:
        if self.mean_ is None or self.std_ is None or (self.participation and (
                self.participation_mean_ is None or self.participation_std_ is None)) or (
                self.last_turn and (self.last_turn_mean_ is None or self.last_turn_std_ is None)):
            raise ConfigError("the Standardizer is not fitted; call fit(X_train) first")
        return self.mean_, self.std_

    def transform(self, X: np.ndarray) -> np.ndarray:
        """float32 copy with numeric columns standardised; missing window positions -> 0."""
        mean, std = self._fitted()
        X = _check_matrix(X)
        out = X.astype(np.float32, copy=True)
        z = (self._numeric_raw(X) - mean) / std
        win = _NUMERIC_PRESENT >= 0
        z[:, win] = np.where(X[:, _NUMERIC_PRESENT[win]] > 0.5, z[:, win], 0.0)
        out[:, NUMERIC_INDEX] = z
        if self._weights is not None:
            out *= self._weights[None, :]
        blocks = [out]
        if self.participation:
            blocks.append(((self._participation_raw(X) - self.participation_mean_)
                           / self.participation_std_).astype(np.float32))  # type: ignore[operator]
        if self.last_turn:
            blocks.append(((grouped_flags(X, LAST_TURN_FEATURES) - self.last_turn_mean_)
                           / self.last_turn_std_).astype(np.float32))  # type: ignore[operator]
        return np.hstack(blocks) if len(blocks) > 1 else out

    def fit_transform(self, X: np.ndarray) -> np.ndarray:
        return self.fit(X).transform(X)

    def inverse_numeric(self, name: str, value: float) -> float:
        """A standardised value of numeric column ``name`` back in seconds (explanations)."""
        mean, std = self._fitted()
        try:
            k = NUMERIC_FEATURES.index(name)
        except ValueError:
            raise ConfigError(f"{name!r} is not a numeric feature") from None
        v = float(value) * float(std[k]) + float(mean[k])
        return float(np.expm1(v)) if self.log_seconds else v

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe description (floats as Python floats; exact round trip via repr)."""
        mean, std = self._fitted()
        d: dict[str, Any] = {"format": "hibridge-standardizer", "version": 1,
                             "columns": list(NUMERIC_FEATURES),
                             "mean": [float(v) for v in mean], "std": [float(v) for v in std]}
        # the version is the lowest that holds what is on, so older readers refuse only what
        # they cannot apply: 2 = recency, 3 = participation, 4 = log seconds / last turn
        if self.recency != 1.0:
            d.update(version=2, recency=self.recency)
        if self.participation:
            d.update(version=3, recency=self.recency, participation={
                "columns": list(PARTICIPATION_FEATURES),
                "mean": [float(v) for v in self.participation_mean_],  # type: ignore[union-attr]
                "std": [float(v) for v in self.participation_std_]})  # type: ignore[union-attr]
        if self.log_seconds:
            d.update(version=4, recency=self.recency, log_seconds=True)
        if self.last_turn:
            d.update(version=4, recency=self.recency, last_turn={
                "columns": list(LAST_TURN_FEATURES),
                "mean": [float(v) for v in self.last_turn_mean_],  # type: ignore[union-attr]
                "std": [float(v) for v in self.last_turn_std_]})  # type: ignore[union-attr]
        return d

    @staticmethod
    def _block_from_dict(part: Mapping[str, Any], columns: tuple[str, ...], what: str
                         ) -> tuple[np.ndarray, np.ndarray]:
        if list(part["columns"]) != list(columns):
            raise BundleError(f"standardizer {what} columns do not match this hibridge's")
        bmean = np.asarray(part["mean"], dtype=np.float64)
        bstd = np.asarray(part["std"], dtype=np.float64)
        if bmean.shape != (len(columns),) or bstd.shape != bmean.shape or \
                not np.all(np.isfinite(bmean)) or not np.all(bstd > 0):
            raise BundleError(f"bad standardizer description: {what} mean/std must be "
                              f"{len(columns)} finite numbers with std > 0")
        return bmean, bstd

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Standardizer:
        """Rebuild a fitted Standardizer; a foreign or damaged description is a BundleError."""
        try:
            if d.get("format") != "hibridge-standardizer":
                raise BundleError("not a hibridge standardizer description")
            if d.get("version") not in range(1, _STANDARDIZER_VERSION + 1):
                raise BundleError(f"unsupported standardizer version {d.get('version')!r} "
                                  f"(this hibridge reads versions 1 to {_STANDARDIZER_VERSION})")
            if list(d["columns"]) != list(NUMERIC_FEATURES):
                raise BundleError("standardizer columns do not match this hibridge's features")
            mean = np.asarray(d["mean"], dtype=np.float64)
            std = np.asarray(d["std"], dtype=np.float64)
            recency = float(d.get("recency", 1.0))
            log_seconds = d.get("log_seconds", False)
            if not isinstance(log_seconds, bool):
                raise BundleError(f"bad standardizer description: log_seconds must be true or "
                                  f"false, got {log_seconds!r}")
            part, last = d.get("participation"), d.get("last_turn")
            blocks = {
                "participation": None if part is None else cls._block_from_dict(
                    part, PARTICIPATION_FEATURES, "participation"),
                "last_turn": None if last is None else cls._block_from_dict(
                    last, LAST_TURN_FEATURES, "last-turn")}
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise BundleError(f"bad standardizer description: {e}") from e
        if mean.shape != (len(NUMERIC_FEATURES),) or std.shape != mean.shape or \
                not np.all(np.isfinite(mean)) or not np.all(std > 0):
            raise BundleError("bad standardizer description: mean/std must be 32 finite "
                              "numbers with std > 0")
        if not 0.0 < recency <= 1.0:
            raise BundleError(f"bad standardizer description: recency {recency!r} is not in "
                              "(0, 1]")
        s = cls(recency, participation=part is not None, log_seconds=log_seconds,
                last_turn=last is not None)
        s.mean_, s.std_ = mean, std
        if blocks["participation"] is not None:
            s.participation_mean_, s.participation_std_ = blocks["participation"]
        if blocks["last_turn"] is not None:
            s.last_turn_mean_, s.last_turn_std_ = blocks["last_turn"]
        return s


# --------------------------------------------------------------------------------------
# Feature table (``hibridge features``)
# --------------------------------------------------------------------------------------

#: Leading columns of a feature table, before the 158 features.
TABLE_KEY_COLUMNS: tuple[str, ...] = ("conversation_id", "after_turn", "speak", "behaviour")


def write_feature_table(dp: DecisionPoints, path: str | os.PathLike[str],
                        standardizer: Standardizer | None = None,
                        progress: ProgressCallback | None = None) -> None:
    """Write one CSV row per decision point: ``TABLE_KEY_COLUMNS`` then the 158 features
    (then the inputs a ``standardizer`` adds, by its ``output_names``).

    Raw values (``standardizer=None``) are written as the shortest exact float repr; standardised
    float32 values with 9 significant digits (an exact float32 round trip). Atomic: a failure
    leaves no file behind.
    """
    X = dp.X if standardizer is None else standardizer.transform(dp.X)
    n = len(dp)
    names = FEATURE_NAMES if standardizer is None else standardizer.output_names
    fmt = ",".join(["%.9g"] * len(names))
    step = max(1, n // 100)
    with atomic_open(path, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow((*TABLE_KEY_COLUMNS, *names))
        for i in range(n):
            row = X[i]
            values = ",".join(map(repr, row.tolist())) if standardizer is None \
                else fmt % tuple(row.tolist())
            key = io.StringIO()
            csv.writer(key, lineterminator="").writerow(
                (dp.conversation_id[i], int(dp.after_turn[i]), int(dp.speak[i]),
                 dp.behaviour_label(i)))
            fh.write(key.getvalue() + "," + values + "\n")
            if progress is not None and ((i + 1) % step == 0 or i + 1 == n):
                progress("writing", i + 1, n)
